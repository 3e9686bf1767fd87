"""Push the MuJoCo robot (real foot contact, series elastic ankle) once under the regulator (14).

Usage: python examples/mujoco_push.py [--impulse P] [--gamma G] [--rigid]
(needs the ``sim`` extra: ``pip install -e ".[sim]"``).
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--impulse", type=float, default=10.0, help="push at the CoM [N·s] (default 10)"
    )
    ap.add_argument(
        "--gamma",
        type=float,
        default=700.0,
        help="Table II gains of this γ (0, 100, 400 or 700; default 700)",
    )
    ap.add_argument("--rigid", action="store_true", help="a rigid ankle instead of the elastic one")
    ap.add_argument("--seconds", type=float, default=3.0, help="simulated time [s] (default 3)")
    args = ap.parse_args(argv)

    import sim  # MuJoCo is imported here, so that --help works without it

    r = sim.validate(
        "regulator",
        impulse=args.impulse,
        gamma=args.gamma,
        elastic=not args.rigid,
        duration=args.seconds,
        record=False,
    )
    print(
        f"{r.controller}: push {r.impulse:g} N·s (equivalent q̇0 = {r.equivalent_qdot0:.3g} "
        f"rad/s), {'survived' if r.survived else 'FELL'}: {r.reason}"
    )
    print(
        f"  max |q| = {r.max_deviation:.4g} rad, peak link torque = {r.peak_torque_link:.4g} "
        f"N·m, peak link power = {r.peak_power_link:.4g} W, CoP in "
        f"[{r.min_cop:.3g}, {r.max_cop:.3g}] m, {r.switches} switch(es)"
    )
    return 0 if r.survived and not r.diverged else 1


if __name__ == "__main__":
    sys.exit(main())
