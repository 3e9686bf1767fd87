"""``ankle simulate``: the pendulum in closed loop under the switched law (14) or the LQR."""

from __future__ import annotations

import argparse
import json

from experiments.commands.fit import _finite
from fitting import PAPER_TABLE_II, Pulse, SwitchedGains, simulate
from ocp.model import PendulumModel


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate the closed loop of (14) and report torque, power, settling, tipping",
        description="Simulate the inverted pendulum after an impact under the switched "
        "compliance law (14) (or the LQR of eq. 6) with the switch as a velocity zero-crossing "
        "event, and print the metrics of the run.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--gains", type=float, nargs=4, metavar=("K1", "D1", "K2", "D2"),
                     help="gains of (14) [N·m/rad, N·m·s/rad]")
    src.add_argument("--lqr", action="store_true", help="the LQR gains of eq. (6) (gamma = 0)")
    src.add_argument("--paper-gains", type=int, metavar="GAMMA",
                     help=f"a row of Table II: one of {sorted(PAPER_TABLE_II)}")
    p.add_argument("--qdot0", type=float, default=0.0, help="initial velocity [rad/s]")
    p.add_argument("--pulse", type=float, nargs=2, metavar=("FORCE", "DURATION"),
                   help="rectangular force pulse at t = 0 [N] [s]")
    p.add_argument("--saturate", action="store_true", help="clip the torque to the foot (11)")
    p.add_argument("--nonlinear", action="store_true", help="sin q gravity (eq. 1)")
    p.add_argument("--noise", type=float, default=0.0, metavar="SIGMA",
                   help="std of the velocity-measurement noise [rad/s]")
    p.add_argument("--noise-rate", type=float, default=1000.0, help="noise sample rate [Hz]")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    p.add_argument("--delay", type=float, default=0.0, help="feedback delay [s]")
    p.add_argument("--horizon", type=float, default=20.0, help="length of the run [s]")
    p.add_argument("--gamma", type=float, default=0.0, help="gamma of the J2 cost reported")
    p.add_argument("--delta", type=float, default=0.0, help="delta of the J2 cost reported")
    p.add_argument("--hysteresis", type=float, default=0.0, metavar="H",
                   help="switch only when qdot crosses -H / +H [rad/s] (default 0: sign of qdot)")
    p.add_argument("--dwell", type=float, default=0.0, metavar="T",
                   help="minimum time between two switches [s] (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _gains(args: argparse.Namespace, model: PendulumModel) -> SwitchedGains:
    if args.lqr:
        return SwitchedGains.from_lqr(model, args.delta)
    if args.paper_gains is not None:
        if args.paper_gains not in PAPER_TABLE_II:
            raise ValueError(f"--paper-gains must be one of {sorted(PAPER_TABLE_II)} (the rows "
                             f"Table II gives), got {args.paper_gains}")
        return PAPER_TABLE_II[args.paper_gains]
    return SwitchedGains(*args.gains)


def run(args: argparse.Namespace) -> int:
    model = PendulumModel()
    gains = _gains(args, model)
    pulse = None if args.pulse is None else Pulse(force=args.pulse[0], duration=args.pulse[1])
    res = simulate(
        model, gains, qdot0=args.qdot0, pulse=pulse, seed=args.seed,
        saturate=args.saturate, nonlinear=args.nonlinear, noise=args.noise,
        noise_rate=args.noise_rate, delay=args.delay, horizon=args.horizon,
        gamma=args.gamma, delta=args.delta, hysteresis=args.hysteresis, dwell=args.dwell,
    )
    out = res.summary()
    if args.json:
        print(json.dumps(_finite(out)))
        return 0
    m = res.metrics
    print(f"closed loop of (14) with K1, D1, K2, D2 = "
          f"{', '.join(f'{v:.4g}' for v in gains.as_tuple())}: {res.status.value} ({res.message})")
    print(f"  peak torque    {m.peak_torque:10.4f} N·m   (x_cop in [{m.min_x_cop:.4f}, "
          f"{m.max_x_cop:.4f}] m, foot [-{model.d2}, {model.d1}])")
    print(f"  peak power     {m.peak_power:10.4f} W")
    print(f"  settling time  {m.settling_time:10.4f} s    (2 % band of the peaks)")
    print(f"  max x_com      {m.max_x_com:10.4f} m")
    print(f"  J2 cost        {m.cost:10.6g}       (gamma = {args.gamma:g}, delta = {args.delta:g})")
    print(f"  switches       {m.n_switches:10d}       ({res.rule.describe()})")
    print(f"  tipped         {'yes' if m.tipped else 'no':>10}")
    return 0
