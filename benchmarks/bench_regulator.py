"""Speed of ``Regulator.torque`` for a 1 kHz loop, with a baseline run in the same process.

Run: ``python benchmarks/bench_regulator.py [--n N] [--repeat R]`` (from the repository root)

Prints the median time per call of ``Regulator.torque`` (hysteresis, dwell and saturation on;
the measured velocity flips sign every call, the worst case for the switching logic) against
the bare law ``K q + D qdot`` written inline, and the memory left allocated after ``N`` calls
(tracemalloc). A 1 kHz loop has 1000 µs per sample.
"""

from __future__ import annotations

import argparse
import statistics
import time
import tracemalloc

from fitting import PAPER_TABLE_II, Regulator, SwitchingRule
from ocp.model import PendulumModel


def _time(fn, n: int, repeat: int) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        out.append((time.perf_counter() - t0) / n)
    return statistics.median(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="calls per timing")
    ap.add_argument("--repeat", type=int, default=5, help="repetitions of each timing")
    args = ap.parse_args()
    g = PAPER_TABLE_II[700]
    reg = Regulator.from_model(g, PendulumModel(), rule=SwitchingRule(0.01, 0.005), dt=1e-3)
    reg.reset(qdot0=0.9)

    def regulator(n: int) -> None:
        torque = reg.torque
        for k in range(n):
            torque(0.01, 0.02 if k & 1 else -0.02)

    def inline(n: int) -> None:
        K, D = g.K2, g.D2
        for k in range(n):
            u = K * 0.01 + D * (0.02 if k & 1 else -0.02)
            u = min(max(u, -7.28), 18.6)

    t_reg = _time(regulator, args.n, args.repeat)
    t_inl = _time(inline, args.n, args.repeat)
    tracemalloc.start()
    regulator(10_000)
    current, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(f"Regulator.torque   {t_reg * 1e6:8.3f} µs/call")
    print(f"inline K q + D qd  {t_inl * 1e6:8.3f} µs/call  (baseline)")
    print(f"memory held after 10 000 calls: {current} B")


if __name__ == "__main__":
    main()
