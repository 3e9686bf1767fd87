"""``ankle solve``: one J2 solve by direct collocation (and, optionally, the indirect check).

The exit code is 0 for an optimal solution and 1 for any other answer (an impact beyond the
capture bound with ``--box`` is ``unrecoverable``, as in ``ankle run``; a solver failure or a
failed quality gate is reported with its status). ``--out FILE.npz|FILE.csv`` writes the
trajectory, ``--plot FILE.png|.pdf|.svg`` draws it, ``--json --series`` adds it to the JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from experiments.commands._args import (
    GAMMA_MAX,
    INTERVALS_MAX,
    QDOT0_MAX,
    QDOT0_MIN,
    SOLVE_HORIZON,
    bounded,
    check_delta,
    check_gamma,
    check_qdot0,
    integer,
    output_path,
    real,
)
from experiments.commands._series import (
    PLOT_SUFFIXES,
    SERIES_SUFFIXES,
    jsonable,
    plot_series,
    series_json,
    write_series,
)

EXIT_OPTIMAL = 0
EXIT_NOT_OPTIMAL = 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "solve",
        help="solve J2 (eq. 8) for one impact",
        description="Solve the optimal low-peak-power problem J2 (eq. 8) by direct collocation. "
        "Exit code 0: optimal; 1: any other answer (unrecoverable, solver failure, "
        "failed quality gate); 2: bad input.",
    )
    lo_T, hi_T = SOLVE_HORIZON
    p.add_argument(
        "--gamma", type=real, required=True, help=f"power weight, 0 <= gamma <= {GAMMA_MAX:g}"
    )
    p.add_argument(
        "--qdot0",
        type=real,
        required=True,
        help=f"initial velocity [rad/s], {QDOT0_MIN:g} <= |qdot0| <= {QDOT0_MAX:g}",
    )
    p.add_argument("--delta", type=real, default=0.0, help="x_com weight, > -1 (default 0)")
    p.add_argument("--box", action="store_true", help="torque limits -mg*d2 <= u <= mg*d1 (11)")
    p.add_argument("--nonlinear", action="store_true", help="sin(q) dynamics (1)")
    p.add_argument(
        "--horizon",
        type=real,
        default=5.0,
        help=f"finite horizon T [s], {lo_T:g} <= T <= {hi_T:g} (default 5)",
    )
    p.add_argument(
        "--intervals",
        type=integer,
        default=30,
        help=f"mesh intervals, 2 to {INTERVALS_MAX} (default 30)",
    )
    p.add_argument(
        "--degree", type=integer, default=5, help="collocation degree, 1 to 9 (default 5)"
    )
    p.add_argument("--scheme", choices=("radau", "legendre"), default="radau")
    p.add_argument(
        "--cross-check",
        action="store_true",
        help="also solve the indirect (Pontryagin) BVP and report the distance",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--series",
        action="store_true",
        help="with --json: include the time series t, q, qdot, u, x_cop, power and "
        "the costates lambda_q, lambda_qdot",
    )
    p.add_argument(
        "--out", metavar="FILE", help="write the trajectory to FILE (.npz or .csv, by its suffix)"
    )
    p.add_argument("--plot", metavar="FILE", help="plot the trajectory to FILE (.png, .pdf, .svg)")
    p.set_defaults(func=run)


def _validate(args: argparse.Namespace) -> None:
    """Refuse what the solver cannot answer for before anything is built (one line each)."""
    check_gamma(args.gamma)
    check_qdot0(args.qdot0)
    check_delta(args.delta)
    bounded("--horizon", args.horizon, *SOLVE_HORIZON, unit="s")
    for name, lo, hi in (("intervals", 2, INTERVALS_MAX), ("degree", 1, 9)):
        v = getattr(args, name)
        if not lo <= v <= hi:
            raise ValueError(f"--{name} must be an integer from {lo} to {hi}, got {v}")
    if args.series and not args.json:
        raise ValueError("--series adds the time series to the JSON output: give --json too")
    args.out = output_path("--out", args.out, SERIES_SUFFIXES)
    args.plot = output_path("--plot", args.plot, PLOT_SUFFIXES)


def _series(res) -> dict[str, Any]:
    """The trajectory of a solve: columns of equal length, SI units."""
    return {
        "t": res.t,
        "q": res.x[:, 0],
        "qdot": res.x[:, 1],
        "u": res.u,
        "x_cop": res.x_cop,
        "power": res.x[:, 1] * res.u,
        "lambda_q": res.costates[:, 0],
        "lambda_qdot": res.costates[:, 1],
    }


def run(args: argparse.Namespace) -> int:
    _validate(args)
    from ocp import Collocation, DirectSolver, PendulumModel

    model = PendulumModel()
    method = Collocation(
        scheme=args.scheme, degree=args.degree, intervals=args.intervals, horizon=args.horizon
    )
    solver = DirectSolver(model, method, box=args.box, nonlinear=args.nonlinear)
    res = solver.solve(args.gamma, args.qdot0, args.delta)
    out = jsonable(res.summary())  # strict JSON: no answer is "nan" (ocp.to_jsonable)
    if args.cross_check and res.ok:
        from ocp.indirect import cross_check

        cc = cross_check(res)
        out["cross_check"] = {
            "agree": cc.agree,
            "cost_rel_diff": jsonable(cc.cost_rel_diff),
            "control_max_diff": jsonable(cc.control_max_diff),
            "message": cc.message,
            "indirect_status": cc.indirect.status.value,
        }
    has_path = bool(res.t.size)
    if has_path:
        _warn_off_foot(res, model)
    series = _series(res) if has_path else None
    meta = {
        k: out[k]
        for k in (
            "status",
            "message",
            "gamma",
            "qdot0",
            "delta",
            "box",
            "nonlinear",
            "cost",
            "peak_torque",
            "peak_power",
            "mesh",
        )
    }
    for path, kind in ((args.out, "trajectory"), (args.plot, "plot")):
        if path is None:
            continue
        if series is None:
            print(
                f"ankle solve: no {kind} written to {str(path)!r}: the solve has no "
                f"trajectory (status {res.status.value})",
                file=sys.stderr,
            )
        elif kind == "trajectory":
            write_series(path, series, meta)
        else:
            plot_series(
                path,
                series,
                title=f"J2, gamma = {args.gamma:g}, qdot0 = "
                f"{args.qdot0:g} rad/s ({res.status.value})",
                foot=(-model.d2, model.d1),
            )
    if args.json:
        if args.series:
            out["series"] = None if series is None else series_json(series)
        print(json.dumps(out, allow_nan=False))
    else:
        print(f"status       {out['status']}: {res.message}")
        if has_path:
            t = res.cost_terms
            print(
                f"J2           {res.cost:.10g}  (cop {t.cop:.6g}, com {t.com:.6g}, "
                f"power {t.power:.6g})"
            )
            print(
                f"peak torque  {res.peak_torque:.4f} N·m   (x_cop in [{res.x_cop.min():.4f}, "
                f"{res.x_cop.max():.4f}] m, foot [-{model.d2:g}, {model.d1:g}] m)"
            )
            print(f"peak power   {res.peak_power:.4f} W")
            print(f"t_switch     {res.t_switch:.5f} s")
            print(
                f"solver       {res.stats.iterations} {_solver_name(res.stats.solver)} "
                "iterations, "
                f"{1e3 * res.stats.solve_time_s:.1f} ms solve, "
                f"{1e3 * res.stats.check_time_s:.1f} ms checks, mesh {res.stats.mesh}"
            )
        if "cross_check" in out:
            print(f"indirect     {out['cross_check']['message']}")
    return EXIT_OPTIMAL if res.status.value == "optimal" else EXIT_NOT_OPTIMAL


def _solver_name(solver: str) -> str:
    """How the text output names the solver that produced the point (``SolveStats.solver``)."""
    return {"ipopt": "IPOPT", "newton": "Newton", "": "solver"}.get(solver, solver)


def _warn_off_foot(res, model) -> None:
    """The unconstrained optimum may need a centre of pressure outside the foot (11): say so,
    since such a torque cannot be applied without tipping."""
    lo, hi = float(res.x_cop.min()), float(res.x_cop.max())
    tol = 1e-9 * (model.d1 + model.d2)  # the box bound itself is reached to solver precision
    if hi > model.d1 + tol or lo < -model.d2 - tol:
        edge = (
            f"beyond the toe (d1 = {model.d1:g} m)"
            if hi > model.d1 + tol
            else f"beyond the heel (d2 = {model.d2:g} m)"
        )
        print(
            f"ankle solve: warning: x_cop reaches [{lo:.4f}, {hi:.4f}] m, {edge}: the foot "
            "would tip; --box imposes the torque limits (11)",
            file=sys.stderr,
        )
