"""Speed and memory of box-constrained direct solves (torque limits (11) active).

Run: ``python benchmarks/bench_box.py [--passes N]`` (from the repository root)

Solves twelve boxed cases (γ = 0, 300; q̇0 = -0.5, -0.4, -0.3, 0.9, 1.0, 1.1; δ = 0.5), each
with its saturation switches put on mesh edges and every quality gate, on one solver, ``passes``
times. Prints per pass the median and largest CPU time of one solve, the median iterations
(IPOPT's and Newton's steps), the meshes and compiled NLPs the solver holds, and the process's
peak RSS. The first pass compiles one NLP per mesh structure it meets; later passes only set
numbers (a moved edge is a new width parameter). Then spot checks: γ = 0, 300, 700 at
q̇0 = 0.9 and -0.5, each solved cold on the same solver, and a warm-started sweep over
γ = 0…700 step 100 at q̇0 = -0.5 (CPU per solve, and how many of its warm-started solves
Newton took from the neighbour instead of IPOPT on the first mesh).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

from ocp import DirectSolver, PendulumModel

CASES = [(g, v) for g in (0.0, 300.0) for v in (-0.5, -0.4, -0.3, 0.9, 1.0, 1.1)]
DELTA = 0.5
SPOT_GAMMAS = (0.0, 300.0, 700.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=2, help="passes over the twelve cases")
    args = ap.parse_args()
    solver = DirectSolver(PendulumModel(), box=True)
    for k in range(args.passes):
        cpu, iters = [], []
        for gamma, qdot0 in CASES:
            t0 = time.process_time()
            r = solver.solve(gamma, qdot0, DELTA)
            cpu.append(time.process_time() - t0)
            iters.append(r.stats.iterations)
            assert r.ok, r.message
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux
        print(
            f"pass {k}: CPU per box solve median {statistics.median(cpu) * 1e3:.0f} ms, "
            f"max {max(cpu) * 1e3:.0f} ms, total {sum(cpu):.1f} s; median iterations "
            f"{statistics.median(iters):.0f}; meshes {len(solver._tr)}, "
            f"compiled NLPs {len(solver._nlps)}; peak RSS {rss:.0f} MB"
        )
    spots = []
    for gamma in SPOT_GAMMAS:
        for qdot0 in (0.9, -0.5):
            t0 = time.process_time()
            r = solver.solve(gamma, qdot0, DELTA)
            spots.append(f"γ={gamma:g} q̇0={qdot0:+g}: {(time.process_time() - t0) * 1e3:.0f} ms")
            assert r.ok, r.message
    print("spot checks (cold): " + ", ".join(spots))
    prev, cpu, by_newton = None, [], 0
    for gamma in range(0, 701, 100):
        t0 = time.process_time()
        prev = solver.solve(float(gamma), -0.5, DELTA, warm_start=prev)
        cpu.append(time.process_time() - t0)
        assert prev.ok, prev.message
        by_newton += prev.stats.solver == "newton"
    print(
        f"warm-started sweep γ = 0…700 at q̇0 = -0.5: median {statistics.median(cpu) * 1e3:.0f} ms, "
        f"max {max(cpu) * 1e3:.0f} ms; first mesh by Newton from the neighbour "
        f"{by_newton}/{len(cpu) - 1}; peak RSS "
        f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB"
    )


if __name__ == "__main__":
    main()
