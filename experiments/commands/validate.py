"""``ankle validate``: one impact on the MuJoCo model of COMAN under a controller."""

from __future__ import annotations

import argparse
import json
import sys
import time
from functools import partial

from experiments.commands._args import (
    GAIN_MAX,
    SIM_HORIZON_MAX,
    add_quiet,
    bounded,
    check_gamma,
    console,
    integer,
    magnitude,
    real,
)
from experiments.commands._series import jsonable

EXIT_BAD_INPUT = 2
#: |impulse| [N·s]: the impacts QDOT0_MIN..QDOT0_MAX of the solver (1e-6..10 rad/s) at Table I's
#: 0.1188 rad/s per N·s, rounded inward; the backward and forward capture bounds are 4.9 and 12.5
IMPULSE_RANGE = (1e-5, 80.0)
#: one control period of the 1 kHz loop [s]: a shorter run has no sample
DURATION_MIN = 1e-3
#: velocity noise and hysteresis band [rad/s]: ten times the paper's largest impact
NOISE_MAX = 10.0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "validate",
        help="push the MuJoCo robot (foot contact, rigid or elastic ankle) under a controller",
        description="Simulate one impact (a 10 ms horizontal pulse at the CoM height) on the "
        "MuJoCo model of the COMAN lower body standing on a foot with real contact, under the "
        "LQR, the switched regulator (14) or the optimal torque u*(t) replayed open loop, with "
        "the controller at 1 kHz on the joint sensors. Exit 0 whenever the run completes, fallen "
        "or not (read 'survived'); 2 on bad input or without MuJoCo. On a terminal a bar "
        "counts the control periods; stderr gets one line with the elapsed time.",
    )
    p.add_argument(
        "--controller",
        choices=("lqr", "regulator", "optimal"),
        required=True,
        help="lqr (eq. 6), regulator (14) or optimal (u* of J2, open loop)",
    )
    p.add_argument(
        "--gamma",
        type=real,
        default=0.0,
        help="power weight of J2 for regulator (Table II fit at ±0.9) and optimal",
    )
    p.add_argument(
        "--gains",
        type=real,
        nargs=4,
        metavar=("K1", "D1", "K2", "D2"),
        help="gains of (14) for the regulator instead of the Table II fit",
    )
    p.add_argument(
        "--impulse",
        type=real,
        required=True,
        help=f"impulse of the push at the CoM [N·s], positive forward, "
        f"{IMPULSE_RANGE[0]:g} <= |impulse| <= {IMPULSE_RANGE[1]:g}",
    )
    ank = p.add_mutually_exclusive_group()
    ank.add_argument(
        "--elastic",
        dest="elastic",
        action="store_true",
        default=True,
        help="series elastic ankle, K_p = 400 N·m/rad, D_p = 2.5 N·m·s/rad (default)",
    )
    ank.add_argument("--rigid", dest="elastic", action="store_false", help="rigid ankle")
    p.add_argument(
        "--saturate",
        action="store_true",
        help="clip the torque to the foot, [-m g d2, m g d1] (11)",
    )
    p.add_argument(
        "--noise",
        type=real,
        default=0.0,
        metavar="SIGMA",
        help="std of the velocity-measurement noise [rad/s]",
    )
    p.add_argument("--delay", type=real, default=0.0, help="feedback delay [s]")
    p.add_argument(
        "--duration",
        type=real,
        default=5.0,
        help=f"length of the run [s], at most {SIM_HORIZON_MAX:g}",
    )
    p.add_argument("--seed", type=integer, default=0, help="seed of the noise (default 0)")
    p.add_argument(
        "--hysteresis",
        type=real,
        default=0.0,
        metavar="H",
        help="regulator: switch only when qdot crosses -H / +H [rad/s] (default 0: sign of qdot)",
    )
    p.add_argument(
        "--dwell",
        type=real,
        default=0.0,
        metavar="T",
        help="regulator: minimum time between two switches [s] (default 0)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_quiet(p, "the result (the text, or the JSON)")
    p.set_defaults(func=run)


def _validate(args: argparse.Namespace) -> None:
    """Refuse, before MuJoCo runs, what would not give a finite run (one line each)."""
    T = bounded(
        "--duration",
        args.duration,
        DURATION_MIN,
        SIM_HORIZON_MAX,
        unit="s",
        why="from one control period",
    )
    if args.impulse == 0.0:
        raise ValueError("--impulse must be nonzero: its sign defines the phases of (14)")
    magnitude(
        "--impulse",
        args.impulse,
        *IMPULSE_RANGE,
        unit="N·s",
        why="the capture bounds of Table I are -4.9 and 12.5 N·s",
    )
    check_gamma(args.gamma)
    if args.gains is not None:
        if args.controller != "regulator":
            raise ValueError(
                f"--gains applies to --controller regulator only, not {args.controller!r}"
            )
        for name, v in zip(("K1", "D1", "K2", "D2"), args.gains, strict=True):
            bounded(f"--gains {name}", v, -GAIN_MAX, GAIN_MAX)
    bounded("--noise", args.noise, 0.0, NOISE_MAX, unit="rad/s")
    bounded("--delay", args.delay, 0.0, T, unit="s", why="at most the duration")
    if not 0 <= args.seed < 2**63:
        raise ValueError(f"--seed must be an integer from 0 to 2**63 - 1, got {args.seed}")
    bounded("--hysteresis", args.hysteresis, 0.0, NOISE_MAX, unit="rad/s")
    bounded("--dwell", args.dwell, 0.0, T, unit="s", why="at most the duration")
    if (args.hysteresis != 0.0 or args.dwell != 0.0) and args.controller != "regulator":
        raise ValueError(
            f"--hysteresis and --dwell apply to --controller regulator only, not "
            f"{args.controller!r}"
        )


def run(args: argparse.Namespace) -> int:
    _validate(args)
    try:
        import sim
    except ImportError as exc:  # pragma: no cover - sim itself imports without MuJoCo
        print(f"ankle validate: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    rule = (
        {}
        if args.controller != "regulator"
        else {"hysteresis": args.hysteresis, "dwell": args.dwell}
    )
    con = console(args)
    t0 = time.perf_counter()
    try:
        with con:
            res = sim.validate(
                args.controller,
                impulse=args.impulse,
                elastic=args.elastic,
                saturate=args.saturate,
                noise=args.noise,
                delay=args.delay,
                duration=args.duration,
                seed=args.seed,
                record=False,
                gamma=args.gamma,
                gains=None if args.gains is None else tuple(args.gains),
                on_progress=partial(con, "control periods"),
                **rule,
            )
    except sim.MissingExtra as exc:
        print(f"ankle validate: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    con.log(f"simulation: {res.duration:g} s of robot time ({time.perf_counter() - t0:.1f} s)")
    out = res.to_dict()
    if args.controller == "regulator":
        out["hysteresis"], out["dwell"] = args.hysteresis, args.dwell
    if args.json:
        print(json.dumps(jsonable(out), allow_nan=False))
        return 0
    ankle = "elastic" if res.elastic else "rigid"
    print(
        f"{res.controller} on the {ankle} ankle, impulse {res.impulse:g} N·s "
        f"(qdot0 = {res.equivalent_qdot0:.4g} rad/s): "
        f"{'survived' if res.survived else 'FELL'} ({res.reason})"
    )
    print(
        f"  peak torque    motor {res.peak_torque_motor:9.4f}  link {res.peak_torque_link:9.4f} N·m"
    )
    print(f"  peak power     motor {res.peak_power_motor:9.4f}  link {res.peak_power_link:9.4f} W")
    print(f"  contact CoP    [{res.min_cop:.4f}, {res.max_cop:.4f}] m (foot [-0.045, 0.115])")
    print(f"  settling time  {res.settling_time:9.4f} s (2 % band of the peaks)")
    rule = ""
    if args.controller == "regulator":
        parts = [f"hysteresis {args.hysteresis:g} rad/s"] if args.hysteresis else []
        parts += [f"dwell {args.dwell:g} s"] if args.dwell else []
        rule = f" ({', '.join(parts) or 'sign of qdot'})"
    print(f"  switches       {res.switches:9d}{rule}")
    print(f"  foot rotation  {res.foot_lift:9.4g} rad; max |q| {res.max_deviation:.4g} rad")
    return 0
