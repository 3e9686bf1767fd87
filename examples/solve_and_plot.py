"""Solve J2 (eq. 8) for one impact and plot the optimal angle, torque and power.

Usage: python examples/solve_and_plot.py [OUT.png] [--gamma G] [--qdot0 V]
(the PNG goes to a temporary directory when no path is given).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no window
import matplotlib.pyplot as plt

from ocp import PendulumModel
from ocp.collocation import Collocation, DirectSolver


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", help="PNG path (default: a temporary directory)")
    ap.add_argument("--gamma", type=float, default=300.0, help="power weight (default 300)")
    ap.add_argument("--qdot0", type=float, default=0.9, help="impact [rad/s] (default 0.9)")
    args = ap.parse_args(argv)

    model = PendulumModel()  # Table I
    result = DirectSolver(model, Collocation()).solve(gamma=args.gamma, qdot0=args.qdot0)
    # every solve reports a status: plot only an optimum
    print(
        f"status: {result.status.value}; J2 = {result.cost:.6g}, peak |u| = "
        f"{result.peak_torque:.4g} N·m, peak |q̇ u| = {result.peak_power:.4g} W"
    )
    if not result.ok:
        print(f"no optimal trajectory: {result.message}", file=sys.stderr)
        return 1

    q, qdot = result.x[:, 0], result.x[:, 1]
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(6, 6))
    axes[0].plot(result.t, q)
    axes[0].set_ylabel("q [rad]")
    axes[1].plot(result.t, result.u)
    axes[1].set_ylabel("u [N·m]")
    axes[2].plot(result.t, qdot * result.u)
    axes[2].set_ylabel("q̇ u [W]")
    axes[2].set_xlabel("t [s]")
    axes[0].set_title(f"J2 optimum, γ = {args.gamma:g}, q̇0 = {args.qdot0:g} rad/s")
    fig.tight_layout()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp()) / "j2.png"
    fig.savefig(out, dpi=100)
    plt.close(fig)
    print(f"plot: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
