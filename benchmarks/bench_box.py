"""Speed and memory of box-constrained direct solves (torque limits (11) active).

Run: ``python benchmarks/bench_box.py [--passes N]`` (from the repository root)

Solves twelve boxed cases (γ = 0, 300; q̇0 = -0.5, -0.4, -0.3, 0.9, 1.0, 1.1; δ = 0.5), each
with its saturation switches put on mesh edges and every quality gate, on one solver, ``passes``
times. Prints per pass the median and largest CPU time of one solve, the meshes and compiled
NLPs the solver holds, and the process's peak RSS. The first pass compiles one NLP per mesh
structure it meets; later passes only set numbers (a moved edge is a new width parameter).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

from ocp import DirectSolver, PendulumModel

CASES = [(g, v) for g in (0.0, 300.0) for v in (-0.5, -0.4, -0.3, 0.9, 1.0, 1.1)]
DELTA = 0.5


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=2, help="passes over the twelve cases")
    args = ap.parse_args()
    solver = DirectSolver(PendulumModel(), box=True)
    for k in range(args.passes):
        cpu = []
        for gamma, qdot0 in CASES:
            t0 = time.process_time()
            r = solver.solve(gamma, qdot0, DELTA)
            cpu.append(time.process_time() - t0)
            assert r.ok, r.message
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux
        print(
            f"pass {k}: CPU per box solve median {statistics.median(cpu) * 1e3:.0f} ms, "
            f"max {max(cpu) * 1e3:.0f} ms, total {sum(cpu):.1f} s; meshes {len(solver._tr)}, "
            f"compiled NLPs {len(solver._nlps)}; peak RSS {rss:.0f} MB"
        )


if __name__ == "__main__":
    main()
