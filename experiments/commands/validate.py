"""``ankle validate``: one impact on the MuJoCo model of COMAN under a controller."""

from __future__ import annotations

import argparse
import json
import sys

from experiments.commands._series import jsonable

EXIT_BAD_INPUT = 2


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "validate",
        help="push the MuJoCo robot (foot contact, rigid or elastic ankle) under a controller",
        description="Simulate one impact (a 10 ms horizontal pulse at the CoM height) on the "
        "MuJoCo model of the COMAN lower body standing on a foot with real contact, under the "
        "LQR, the switched regulator (14) or the optimal torque u*(t) replayed open loop, with "
        "the controller at 1 kHz on the joint sensors. Exit 0 whenever the run completes, fallen "
        "or not (read 'survived'); 2 on bad input or without MuJoCo.",
    )
    p.add_argument("--controller", choices=("lqr", "regulator", "optimal"), required=True,
                   help="lqr (eq. 6), regulator (14) or optimal (u* of J2, open loop)")
    p.add_argument("--gamma", type=float, default=0.0,
                   help="power weight of J2 for regulator (Table II fit at ±0.9) and optimal")
    p.add_argument("--gains", type=float, nargs=4, metavar=("K1", "D1", "K2", "D2"),
                   help="gains of (14) for the regulator instead of the Table II fit")
    p.add_argument("--impulse", type=float, required=True,
                   help="impulse of the push at the CoM [N·s], nonzero, positive forward")
    ank = p.add_mutually_exclusive_group()
    ank.add_argument("--elastic", dest="elastic", action="store_true", default=True,
                     help="series elastic ankle, K_p = 400 N·m/rad, D_p = 2.5 N·m·s/rad "
                     "(default)")
    ank.add_argument("--rigid", dest="elastic", action="store_false", help="rigid ankle")
    p.add_argument("--saturate", action="store_true",
                   help="clip the torque to the foot, [-m g d2, m g d1] (11)")
    p.add_argument("--noise", type=float, default=0.0, metavar="SIGMA",
                   help="std of the velocity-measurement noise [rad/s]")
    p.add_argument("--delay", type=float, default=0.0, help="feedback delay [s]")
    p.add_argument("--duration", type=float, default=5.0, help="length of the run [s]")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        import sim
    except ImportError as exc:  # pragma: no cover - sim itself imports without MuJoCo
        print(f"ankle validate: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.gains is not None and args.controller != "regulator":
        raise ValueError(f"--gains applies to --controller regulator only, not "
                         f"{args.controller!r}")
    try:
        res = sim.validate(
            args.controller, impulse=args.impulse, elastic=args.elastic,
            saturate=args.saturate, noise=args.noise, delay=args.delay,
            duration=args.duration, seed=args.seed, record=False,
            gamma=args.gamma, gains=None if args.gains is None else tuple(args.gains),
        )
    except sim.MissingExtra as exc:
        print(f"ankle validate: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    out = res.to_dict()
    if args.json:
        print(json.dumps(jsonable(out), allow_nan=False))
        return 0
    ankle = "elastic" if res.elastic else "rigid"
    print(f"{res.controller} on the {ankle} ankle, impulse {res.impulse:g} N·s "
          f"(qdot0 = {res.equivalent_qdot0:.4g} rad/s): "
          f"{'survived' if res.survived else 'FELL'} ({res.reason})")
    print(f"  peak torque    motor {res.peak_torque_motor:9.4f}  link {res.peak_torque_link:9.4f}"
          f" N·m")
    print(f"  peak power     motor {res.peak_power_motor:9.4f}  link {res.peak_power_link:9.4f} W")
    print(f"  contact CoP    [{res.min_cop:.4f}, {res.max_cop:.4f}] m (foot [-0.045, 0.115])")
    print(f"  settling time  {res.settling_time:9.4f} s (2 % band of the peaks)")
    print(f"  switches       {res.switches:9d}")
    print(f"  foot rotation  {res.foot_lift:9.4g} rad; max |q| {res.max_deviation:.4g} rad")
    return 0
