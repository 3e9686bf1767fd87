"""The regulator (14) as a robot runs it: a 1 kHz loop against the pendulum, then export/load.

Usage: python examples/robot_regulator.py [OUT.yaml] [--qdot0 V] [--seconds T]

The loop samples q and q̇ every millisecond, asks the regulator for a torque, holds it for the
period (zero-order hold) and integrates the nonlinear pendulum (1) with RK4 over the period.
The regulator is then written to the document that ``ankle export`` writes, loaded back, and
replayed: the loaded copy must give the very same torques.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from fitting import PAPER_TABLE_II, Regulator, SwitchingRule
from ocp import PendulumModel

DT = 1e-3  # 1 kHz control period [s]


def run_loop(reg: Regulator, model: PendulumModel, qdot0: float, seconds: float) -> np.ndarray:
    """Rows ``(t, q, qdot, u)`` of the sampled closed loop after an impact ``qdot0``."""
    reg.reset()  # the impact is detected from the measured velocity
    x = np.array([0.0, qdot0])
    rows = []
    for k in range(round(seconds / DT)):
        u = reg.torque(float(x[0]), float(x[1]))
        rows.append((k * DT, x[0], x[1], u))

        def f(s: np.ndarray, u: float = u) -> np.ndarray:
            return model.dynamics(s, u, nonlinear=True)

        k1 = f(x)
        k2 = f(x + 0.5 * DT * k1)
        k3 = f(x + 0.5 * DT * k2)
        k4 = f(x + DT * k3)
        x = x + DT / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", help="export path, .yaml or .json (default: temporary)")
    ap.add_argument("--qdot0", type=float, default=0.9, help="impact [rad/s] (default 0.9)")
    ap.add_argument("--seconds", type=float, default=5.0, help="loop length [s] (default 5)")
    args = ap.parse_args(argv)

    model = PendulumModel()
    reg = Regulator.from_model(
        PAPER_TABLE_II[700],
        model,  # saturated to the foot (11)
        rule=SwitchingRule(hysteresis=0.01, dwell=0.02),
        dt=DT,
    )
    log = run_loop(reg, model, args.qdot0, args.seconds)
    q, u = log[:, 1], log[:, 3]
    print(
        f"{len(log)} samples at {1 / DT:g} Hz: peak |q| = {np.abs(q).max():.4g} rad, "
        f"peak |u| = {np.abs(u).max():.4g} N·m, final |q| = {abs(q[-1]):.2e} rad, "
        f"{reg.n_switches} switch(es)"
    )

    out = Path(args.out) if args.out else Path(tempfile.mkdtemp()) / "regulator.yaml"
    reg.save(out)
    loaded = Regulator.load(out, dt=DT)
    again = run_loop(loaded, model, args.qdot0, args.seconds)
    same = bool(np.array_equal(again, log))
    print(
        f"exported to {out}; the loaded regulator replays the loop "
        f"{'identically' if same else 'DIFFERENTLY'}"
    )
    # the phase-2 gains of γ = 700 return slowly: 5 s bring q within a few % of its peak
    upright = math.isfinite(q[-1]) and abs(q[-1]) < 0.05 * np.abs(q).max()
    if not upright:
        print("the pendulum did not settle to within 5 % of its peak angle", file=sys.stderr)
    return 0 if same and upright else 1


if __name__ == "__main__":
    sys.exit(main())
