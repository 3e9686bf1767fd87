"""``ankle design``: gains of (14) that minimise the closed-loop J2, started from the regression."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import TYPE_CHECKING

from experiments.commands._args import add_quiet, console
from experiments.commands._series import jsonable
from experiments.commands.fit import make_solver, solve_counted

if TYPE_CHECKING:
    from fitting import DesignConstraints
    from ocp.model import PendulumModel

EXIT_SOLVER = 1


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "design",
        help="closed-loop-optimal K1, D1, K2, D2 of (14) (minimise the J2 of the law itself)",
        description="Solve J2 (eq. 8) for each --qdot0, fit (14) to the optimal torque (the "
        "regression of Table II), then minimise the weighted closed-loop J2 of (14) over the "
        "four gains with IPOPT from that fit; the result is verified by simulation, never worse "
        "than the fit, and certified.",
    )
    p.add_argument("--gamma", type=float, required=True, help="power weight gamma >= 0")
    p.add_argument(
        "--qdot0",
        type=float,
        action="append",
        required=True,
        help="impact [rad/s], nonzero; repeat for a set of impacts",
    )
    p.add_argument(
        "--weights",
        type=float,
        nargs="+",
        action="extend",
        help="weight of each impact's J2 (default 1 each)",
    )
    p.add_argument("--delta", type=float, default=0.0, help="x_com weight delta > -1 (default 0)")
    p.add_argument(
        "--saturate",
        action="store_true",
        help="clip the torque to the foot (11); optimal_cost is then the box J2*",
    )
    p.add_argument("--nonlinear", action="store_true", help="sin q gravity (eq. 1)")
    p.add_argument(
        "--max-cop", metavar="X", help="bound |x_cop| <= X [m], or 'foot' for -d2 <= x_cop <= d1"
    )
    p.add_argument("--max-power", type=float, metavar="P", help="bound |qdot u| <= P [W]")
    p.add_argument("--max-torque", type=float, metavar="T", help="bound |u| <= T [N·m]")
    p.add_argument(
        "--band", action="store_true", help="add the sensitivity bands of the regression fit"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_quiet(p, "the design (the table, or the JSON)")
    p.set_defaults(func=run)


def _constraints(args: argparse.Namespace, model: PendulumModel) -> DesignConstraints:
    from fitting import DesignConstraints
    from ocp.model import check_finite

    cop = None
    if args.max_cop is not None:
        if args.max_cop.strip().lower() == "foot":
            cop = (-model.d2, model.d1)
        else:
            try:
                x = float(args.max_cop)
            except ValueError:
                raise ValueError(
                    f"--max-cop must be a number [m] or 'foot', got {args.max_cop!r}"
                ) from None
            x = check_finite("--max-cop", x)
            if x <= 0:
                raise ValueError(f"--max-cop must be > 0 m, got {x:g}")
            cop = (-x, x)
    for flag, v in (("--max-power", args.max_power), ("--max-torque", args.max_torque)):
        if v is not None and not check_finite(flag, v) > 0:
            raise ValueError(f"{flag} must be > 0, got {v:g}")
    return DesignConstraints(cop=cop, max_power=args.max_power, max_torque=args.max_torque)


def run(args: argparse.Namespace) -> int:
    # imported here, so that 'ankle design --help' does not wait for NumPy and SciPy
    from fitting import check_impacts, design_gains, fit_regulator
    from ocp.model import PendulumModel, check_delta, check_finite

    gamma = check_finite("--gamma", args.gamma)
    if gamma < 0:
        raise ValueError(f"--gamma must be >= 0, got {gamma:g}")
    check_delta(args.delta)
    model = PendulumModel()
    constraints = _constraints(args, model)
    try:
        qdot0, weights = check_impacts(
            model, args.qdot0, weights=args.weights, saturate=args.saturate, constraints=constraints
        )
    except ValueError as exc:
        raise ValueError(f"--qdot0/--weights: {exc}") from None
    solver = make_solver(model) if not args.nonlinear else _nonlinear_solver(model)
    if solver is None:
        print(
            "ankle design: error: the direct solver ocp.collocation.DirectSolver is not "
            "available in this installation",
            file=sys.stderr,
        )
        return EXIT_SOLVER
    with console(args) as con:
        results = _solve_all(solver, gamma, qdot0, args.delta, con)
        if results is None:
            return EXIT_SOLVER
        fit = fit_regulator(results)
        optimal = results
        if args.saturate:
            from ocp.collocation import Collocation, DirectSolver

            box = DirectSolver(model, Collocation(), box=True, nonlinear=args.nonlinear)
            optimal = _solve_all(box, gamma, qdot0, args.delta, con, "box solves")
            if optimal is None:
                return EXIT_SOLVER
        t0 = time.perf_counter()
        d = design_gains(
            model,
            fit.gains,
            gamma=gamma,
            qdot0=qdot0,
            weights=weights,
            delta=args.delta,
            saturate=args.saturate,
            nonlinear=args.nonlinear,
            constraints=constraints,
            optimal_costs=[r.cost for r in optimal],
        )
        con.log(f"design: {d.status.value} ({time.perf_counter() - t0:.1f} s)")
        out = d.summary()
        if args.band:
            from fitting import sensitivity_bands

            t0 = time.perf_counter()
            out["bands"] = sensitivity_bands(results).summary()["bands"]
            con.log(f"bands: {len(out['bands'])} ({time.perf_counter() - t0:.1f} s)")
    if args.json:
        print(json.dumps(jsonable(out), allow_nan=False))
    else:
        _print(d, out)
    if not d.ok:
        print(f"ankle design: warning: {d.status.value}: {d.message}", file=sys.stderr)
        return EXIT_SOLVER
    return 0


def _nonlinear_solver(model: PendulumModel):
    try:
        from ocp.collocation import Collocation, DirectSolver
    except ImportError:
        return None
    return DirectSolver(model, Collocation(), nonlinear=True)


def _solve_all(solver, gamma, qdot0, delta, con, phase: str = "solves"):
    results = solve_counted(solver, gamma, qdot0, delta, con, phase)
    for v, r in zip(qdot0, results, strict=True):
        if not r.ok:
            print(
                f"ankle design: error: no optimal trajectory for qdot0 = {v:g}: "
                f"{r.status.value}: {r.message}",
                file=sys.stderr,
            )
            return None
    return results


def _print(d, out: dict) -> None:
    print(
        f"closed-loop design of (14): gamma = {d.gamma:g}, delta = {d.delta:g}, "
        f"qdot0 = {', '.join(f'{i.qdot0:g}' for i in d.impacts)}"
        f"{', saturated' if d.saturate else ''}{', nonlinear' if d.nonlinear else ''}"
    )
    print(f"{'':<12} {'K1':>9} {'D1':>9} {'K2':>9} {'D2':>9} {'cost':>12} {'vs J2*':>9}")
    for name, g, c in (("regression", d.initial, d.initial_cost), ("designed", d.gains, d.cost)):
        gap = c / d.optimal_cost - 1.0
        print(
            f"{name:<12} "
            + " ".join(f"{v:9.4f}" for v in g.as_tuple())
            + f" {c:12.8g} {100 * gap:+8.3f}%"
        )
    print(f"J2* (sum over impacts) {d.optimal_cost:.8g}; status {d.status.value}: {d.message}")
    if "certificates" in out:
        print("certificates: " + ", ".join(f"{k} {v}" for k, v in out["certificates"].items()))
    if "bands" in out:
        print(
            "bands of the regression: "
            + ", ".join(f"{k} [{lo:.4g}, {hi:.4g}]" for k, (lo, hi) in out["bands"].items())
        )
