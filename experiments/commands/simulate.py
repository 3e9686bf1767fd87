"""``ankle simulate``: the pendulum in closed loop under the switched law (14) or the LQR.

The exit code is 0 when the run went to its end, whether or not the robot tipped or fell on the
way (that is the answer), and 1 when there is nothing to simulate (an initial state outside the
capture interval of the torque limits: "unrecoverable", as in ``ankle solve``) or the integrator
gave up. ``--out FILE.npz|FILE.csv``, ``--plot FILE.png|.pdf|.svg`` and ``--json --series`` give
the time series.
"""

from __future__ import annotations

import argparse
import json
import sys

from experiments.commands._args import (
    FORCE_MAX,
    GAIN_MAX,
    QDOT0_MAX,
    QDOT0_MIN,
    SEGMENTS_MAX,
    SIM_HORIZON_MAX,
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

EXIT_DONE = 0
EXIT_NO_RUN = 1
#: rows of Table II (kept here so that the parser does not import the fitting package;
#: a test checks it against fitting.PAPER_TABLE_II)
PAPER_GAMMAS = (0, 100, 400, 700)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate the closed loop of (14) and report torque, power, settling, tipping",
        description="Simulate the inverted pendulum after an impact under the switched "
        "compliance law (14) (or the LQR of eq. 6) with the switch as a velocity zero-crossing "
        "event, and print the metrics of the run. Exit code 0: the run went to its end (tipped "
        "or not); 1: initial state not capturable, or the integrator failed; 2: bad input.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--gains",
        type=real,
        nargs=4,
        metavar=("K1", "D1", "K2", "D2"),
        help="gains of (14) [N·m/rad, N·m·s/rad]",
    )
    src.add_argument("--lqr", action="store_true", help="the LQR gains of eq. (6) (gamma = 0)")
    src.add_argument(
        "--paper-gains",
        type=integer,
        metavar="GAMMA",
        help=f"a row of Table II: one of {list(PAPER_GAMMAS)}",
    )
    p.add_argument(
        "--qdot0",
        type=real,
        default=0.0,
        help=f"initial velocity [rad/s], 0 (with --pulse) or {QDOT0_MIN:g} <= |qdot0| "
        f"<= {QDOT0_MAX:g}",
    )
    p.add_argument(
        "--pulse",
        type=real,
        nargs=2,
        metavar=("FORCE", "DURATION"),
        help="rectangular force pulse at t = 0 [N] [s]",
    )
    p.add_argument("--saturate", action="store_true", help="clip the torque to the foot (11)")
    p.add_argument("--nonlinear", action="store_true", help="sin q gravity (eq. 1)")
    p.add_argument(
        "--noise",
        type=real,
        default=0.0,
        metavar="SIGMA",
        help="std of the velocity-measurement noise [rad/s]",
    )
    p.add_argument("--noise-rate", type=real, default=1000.0, help="noise sample rate [Hz]")
    p.add_argument("--seed", type=integer, default=0, help="seed of the noise (default 0)")
    p.add_argument("--delay", type=real, default=0.0, help="feedback delay [s]")
    p.add_argument(
        "--horizon",
        type=real,
        default=20.0,
        help=f"length of the run [s], at most {SIM_HORIZON_MAX:g}",
    )
    p.add_argument("--gamma", type=real, default=0.0, help="gamma of the J2 cost reported")
    p.add_argument("--delta", type=real, default=0.0, help="delta of the J2 cost reported")
    p.add_argument(
        "--hysteresis",
        type=real,
        default=0.0,
        metavar="H",
        help="switch only when qdot crosses -H / +H [rad/s] (default 0: sign of qdot)",
    )
    p.add_argument(
        "--dwell",
        type=real,
        default=0.0,
        metavar="T",
        help="minimum time between two switches [s] (default 0)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--series",
        action="store_true",
        help="with --json: include the time series t, q, qdot, u, x_cop, power, "
        "phase, qdot_measured",
    )
    p.add_argument(
        "--out", metavar="FILE", help="write the time series to FILE (.npz or .csv, by its suffix)"
    )
    p.add_argument("--plot", metavar="FILE", help="plot the run to FILE (.png, .pdf, .svg)")
    p.set_defaults(func=run)


def _validate(args: argparse.Namespace) -> None:
    """Refuse, before integrating, what would not give a finite run (one line each)."""
    T = bounded("--horizon", args.horizon, 0.01, SIM_HORIZON_MAX, unit="s")
    if args.gains is not None:
        for name, v in zip(("K1", "D1", "K2", "D2"), args.gains, strict=True):
            bounded(f"--gains {name}", v, -GAIN_MAX, GAIN_MAX)
    if args.paper_gains is not None and args.paper_gains not in PAPER_GAMMAS:
        raise ValueError(
            f"--paper-gains must be one of {list(PAPER_GAMMAS)} (the rows "
            f"Table II gives), got {args.paper_gains}"
        )
    if args.pulse is not None:
        bounded("--pulse FORCE", args.pulse[0], -FORCE_MAX, FORCE_MAX, unit="N")
        bounded(
            "--pulse DURATION", args.pulse[1], 1e-6, T, unit="s", why="from 1 µs to the horizon"
        )
    pulse_force = 0.0 if args.pulse is None else args.pulse[0]
    if args.qdot0 == 0.0 and pulse_force == 0.0:
        raise ValueError(
            "no impact: give --qdot0 != 0 or a --pulse with FORCE != 0 (the sign "
            "of the impact defines the phases of (14))"
        )
    check_qdot0(args.qdot0, zero_ok=True)
    bounded("--noise", args.noise, 0.0, 10.0, unit="rad/s")
    rate = bounded("--noise-rate", args.noise_rate, 0.0, 1e5, lo_open=True, unit="Hz")
    if args.noise > 0 and T * rate > SEGMENTS_MAX:
        raise ValueError(
            f"--noise-rate times --horizon must be at most {SEGMENTS_MAX} noise "
            f"samples, got {rate:g} Hz * {T:g} s = {rate * T:g}"
        )
    if not 0 <= args.seed < 2**63:
        raise ValueError(f"--seed must be an integer from 0 to 2**63 - 1, got {args.seed}")
    delay = bounded("--delay", args.delay, 0.0, T, unit="s", why="at most the horizon")
    if 0 < delay < T / SEGMENTS_MAX:
        raise ValueError(
            f"--delay must be 0 or >= horizon / {SEGMENTS_MAX} = "
            f"{T / SEGMENTS_MAX:g} s (one integration step per delay), got "
            f"{delay:g}"
        )
    bounded("--hysteresis", args.hysteresis, 0.0, 10.0, unit="rad/s")
    bounded("--dwell", args.dwell, 0.0, T, unit="s", why="at most the horizon")
    check_gamma(args.gamma)
    check_delta(args.delta)
    if args.series and not args.json:
        raise ValueError("--series adds the time series to the JSON output: give --json too")
    args.out = output_path("--out", args.out, SERIES_SUFFIXES)
    args.plot = output_path("--plot", args.plot, PLOT_SUFFIXES)


def _gains(args: argparse.Namespace, model):
    from fitting import PAPER_TABLE_II, SwitchedGains

    if args.lqr:
        return SwitchedGains.from_lqr(model, args.delta)
    if args.paper_gains is not None:
        return PAPER_TABLE_II[args.paper_gains]
    return SwitchedGains(*args.gains)


def _series(res, model) -> dict:
    return {
        "t": res.t,
        "q": res.x[:, 0],
        "qdot": res.x[:, 1],
        "u": res.u,
        "x_cop": res.u / model.mg,
        "power": res.x[:, 1] * res.u,
        "phase": res.phase,
        "qdot_measured": res.qdot_measured,
    }


def run(args: argparse.Namespace) -> int:
    _validate(args)
    from fitting import Pulse, SimStatus, simulate
    from ocp.model import PendulumModel

    model = PendulumModel()
    gains = _gains(args, model)
    pulse = None if args.pulse is None else Pulse(force=args.pulse[0], duration=args.pulse[1])
    res = simulate(
        model,
        gains,
        qdot0=args.qdot0,
        pulse=pulse,
        seed=args.seed,
        saturate=args.saturate,
        nonlinear=args.nonlinear,
        noise=args.noise,
        noise_rate=args.noise_rate,
        delay=args.delay,
        horizon=args.horizon,
        gamma=args.gamma,
        delta=args.delta,
        hysteresis=args.hysteresis,
        dwell=args.dwell,
    )
    # The capture test runs before the first step: a fall at t = 0 means no admissible torque
    # can bring this initial state back, and the "metrics" of the single point mean nothing.
    not_capturable = res.status is SimStatus.FELL and float(res.t[-1]) == 0.0
    out = jsonable(res.summary())
    out["capturable"] = not not_capturable
    if not_capturable:
        lo, hi = model.capture_bounds()
        out["message"] = (
            f"initial state not capturable: with the torque limits (11) only "
            f"{lo:.4f} < qdot0 < {hi:.4f} rad/s can be brought back (the "
            f"divergent component q + qdot/omega must stay in [-d2/l, d1/l])"
        )
        for key in (
            "peak_torque",
            "peak_power",
            "settling_time",
            "max_x_com",
            "max_x_cop",
            "min_x_cop",
            "cost",
            "cost_tail",
            "gap",
        ):
            out[key] = "nan"  # no measurement, in the JSON spelling of NaN (ocp.to_jsonable)
    series = None if not_capturable else _series(res, model)
    meta = {
        k: out[k]
        for k in (
            "status",
            "message",
            "gains",
            "qdot0",
            "pulse",
            "seed",
            "peak_torque",
            "peak_power",
            "tipped",
        )
    }
    for path, kind in ((args.out, "time series"), (args.plot, "plot")):
        if path is None:
            continue
        if series is None:
            print(
                f"ankle simulate: no {kind} written to {str(path)!r}: {out['message']}",
                file=sys.stderr,
            )
        elif path is args.out:
            write_series(path, series, meta)
        else:
            plot_series(
                path,
                series,
                title=f"closed loop of (14), qdot0 = {args.qdot0:g} rad/s ({res.status.value})",
                foot=(-model.d2, model.d1),
            )
    truncated = res.status in (SimStatus.FAILED, SimStatus.MAX_SWITCHES)
    code = EXIT_NO_RUN if not_capturable or truncated else EXIT_DONE
    if args.json:
        if args.series:
            out["series"] = None if series is None else series_json(series)
        print(json.dumps(out, allow_nan=False))
        return code
    print(
        f"closed loop of (14) with K1, D1, K2, D2 = "
        f"{', '.join(f'{v:.4g}' for v in gains.as_tuple())}: {res.status.value} "
        f"({out['message']})"
    )
    if not_capturable:
        return code
    m = res.metrics
    print(
        f"  peak torque    {m.peak_torque:10.4f} N·m   (x_cop in [{m.min_x_cop:.4f}, "
        f"{m.max_x_cop:.4f}] m, foot [-{model.d2:g}, {model.d1:g}] m)"
    )
    print(f"  peak power     {m.peak_power:10.4f} W")
    print(f"  settling time  {m.settling_time:10.4f} s    (2 % band of the peaks)")
    print(f"  max x_com      {m.max_x_com:10.4f} m")
    print(f"  J2 cost        {m.cost:10.6g}       (gamma = {args.gamma:g}, delta = {args.delta:g})")
    print(f"  switches       {m.n_switches:10d}       ({res.rule.describe()})")
    print(f"  tipped         {'yes' if m.tipped else 'no':>10}")
    return code
