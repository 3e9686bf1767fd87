"""A γ sweep from Python: J2 and the peak power of the optimum for each power weight.

Usage: python examples/gamma_sweep.py [--qdot0 V] [GAMMA ...]   (default γ = 0 100 300 700)

DirectSolver.sweep solves the grid in continuation order (each γ warm-started from the
previous one), which is how a run's sweep is solved too.
"""

from __future__ import annotations

import argparse
import sys

from ocp import PendulumModel
from ocp.collocation import Collocation, DirectSolver


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("gamma", nargs="*", type=float, default=[0.0, 100.0, 300.0, 700.0])
    ap.add_argument("--qdot0", type=float, default=0.9, help="impact [rad/s] (default 0.9)")
    args = ap.parse_args(argv)

    solver = DirectSolver(PendulumModel(), Collocation())
    results = solver.sweep(args.gamma, [args.qdot0])
    print(f"{'gamma':>8} {'status':>10} {'J2':>12} {'peak power [W]':>15}")
    for g, r in zip(args.gamma, results, strict=True):
        print(f"{g:8g} {r.status.value:>10} {r.cost:12.6g} {r.peak_power:15.5g}")
    failed = [g for g, r in zip(args.gamma, results, strict=True) if not r.ok]
    if failed:
        print(f"not optimal at gamma = {', '.join(f'{g:g}' for g in failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
