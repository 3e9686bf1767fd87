"""``ankle fit``: solve J2 for one or several impacts and fit the switched law (14)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import TYPE_CHECKING

from experiments.commands._args import (
    add_quiet,
    check_delta,
    check_gamma,
    check_qdot0,
    console,
    real,
)
from experiments.commands._series import jsonable

if TYPE_CHECKING:
    from ocp.model import PendulumModel

EXIT_SOLVER = 1


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "fit",
        help="fit K1, D1, K2, D2 of (14) to the optimal control of J2",
        description="Solve the unconstrained J2 problem (eq. 8) for each --qdot0 with the direct "
        "collocation solver and fit the switched compliance law (14) to the optimal torque by "
        "least squares in time (Table II fits --qdot0 0.9 --qdot0 -0.9).",
    )
    p.add_argument("--gamma", type=real, required=True, help="power weight gamma >= 0")
    p.add_argument(
        "--qdot0",
        type=real,
        action="append",
        required=True,
        help="initial velocity [rad/s], nonzero; repeat to fit several together",
    )
    p.add_argument("--delta", type=real, default=0.0, help="x_com weight delta > -1 (default 0)")
    p.add_argument(
        "--method",
        choices=("torque", "trajectory"),
        default="torque",
        help="least squares on the torque (default) or closed-loop trajectory matching",
    )
    p.add_argument(
        "--quadrature",
        choices=("collocation", "dense"),
        default="collocation",
        help="integrate with the collocation quadrature (default) or a dense rule",
    )
    p.add_argument(
        "--band",
        action="store_true",
        help="add the sensitivity bands of the gains (nodal sampling, switch window, "
        "horizon, pooled impacts)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_quiet(p, "the fit (the table, or the JSON)")
    p.set_defaults(func=run)


def make_solver(model: PendulumModel):
    """The direct collocation solver (``ocp.collocation``), or ``None`` if it is not available."""
    try:
        from ocp.collocation import Collocation, DirectSolver
    except ImportError:
        return None
    return DirectSolver(model, Collocation())


def solve_counted(solver, gamma: float, qdot0s, delta: float, con, phase: str = "solves") -> list:
    """Solve J2 for each impact, counted by ``con`` (a :class:`experiments.progress.Console`),
    and log one line with the number of optimal solves and the elapsed time."""
    from experiments.progress import counted

    t0 = time.perf_counter()
    results = [
        solver.solve(gamma=gamma, qdot0=float(v), delta=delta) for v in counted(qdot0s, phase, con)
    ]
    con.log(
        f"{phase}: {sum(r.ok for r in results)} of {len(results)} optimal "
        f"({time.perf_counter() - t0:.1f} s)"
    )
    return results


def _validate(args: argparse.Namespace) -> None:
    check_gamma(args.gamma)
    check_delta(args.delta)
    for v in args.qdot0:
        check_qdot0(v)


def run(args: argparse.Namespace) -> int:
    # imported here, so that 'ankle fit --help' does not wait for NumPy and SciPy
    from fitting import fit_regulator, fit_trajectory
    from ocp.model import PendulumModel

    _validate(args)
    model = PendulumModel()
    solver = make_solver(model)
    if solver is None:
        print(
            "ankle fit: error: the direct solver ocp.collocation.DirectSolver is not available "
            "in this installation",
            file=sys.stderr,
        )
        return EXIT_SOLVER
    with console(args) as con:
        results = solve_counted(solver, args.gamma, args.qdot0, args.delta, con)
        fitter = fit_regulator if args.method == "torque" else fit_trajectory
        fit = fitter(results, quadrature=args.quadrature) if all(r.ok for r in results) else None
        bands = None
        if fit is not None and getattr(args, "band", False):
            from fitting import sensitivity_bands

            t0 = time.perf_counter()
            bands = sensitivity_bands(results)
            con.log(f"bands: {len(bands.bands)} ({time.perf_counter() - t0:.1f} s)")
    for v, r in zip(args.qdot0, results, strict=True):
        if not r.ok:
            print(
                f"ankle fit: error: no optimal trajectory for qdot0 = {v:g}: "
                f"{r.status.value}: {r.message}",
                file=sys.stderr,
            )
            return EXIT_SOLVER
    assert fit is not None  # every solve is optimal
    if args.json:
        out = fit.summary()
        if bands is not None:
            out["bands"] = bands.summary()["bands"]
        print(json.dumps(jsonable(out), allow_nan=False))
        return _check_fit(fit)
    print(
        f"fit of (14) to u* of J2: gamma = {fit.gamma:g}, delta = {fit.delta:g}, "
        f"qdot0 = {', '.join(f'{v:g}' for v in fit.qdot0)} ({fit.method}, {fit.quadrature})"
    )
    print(
        f"{'phase':<6} {'K [N·m/rad]':>12} {'D [N·m·s/rad]':>14} {'rms [N·m]':>10} {'R2':>8} "
        f"{'span [s]':>16}"
    )
    for p in (fit.phase1, fit.phase2):
        print(
            f"{p.phase:<6} {p.K:12.4f} {p.D:14.4f} {p.rms_residual:10.4f} {p.r_squared:8.5f} "
            f"{p.t_span[0]:7.3f}..{p.t_span[1]:<7.3f}"
        )
    print(
        f"torque rms residual {fit.rms_residual:.4g} N·m; closed-loop state mismatch "
        f"{fit.trajectory_rms:.3g} (relative)"
    )
    if bands is not None:
        for b in bands.bands.values():
            print(
                f"band {b.name}: [{b.low:.4g}, {b.high:.4g}], closed-loop cost at the ends "
                f"{100 * b.cost_low:+.3f}% / {100 * b.cost_high:+.3f}%"
                f"{' (harmless)' if b.harmless else ''}"
            )
    return _check_fit(fit)


def _check_fit(fit) -> int:
    """Exit code of a fit: a law that does not stabilise or track is not a result."""
    if fit.ok:
        return 0
    print(
        f"ankle fit: warning: the fitted law is {fit.status.value}: {fit.reason}", file=sys.stderr
    )
    return EXIT_SOLVER
