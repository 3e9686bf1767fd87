"""Speed of the direct J2 solver (build, warm, cold, sweep), with baselines run in one process.

Run: ``python benchmarks/bench_ocp.py [--repeat N]`` (from the repository root)

Prints
- the build time of the parametric NLP (target < 1 s) against rebuilding it for every solve;
- the median warm-started solve (IPOPT alone and with every quality gate; target < 20 ms)
  against a cold solve from the LQR guess;
- the paper's 48-solve sweep (γ = 0…700 step 100, q̇0 = ±0.5, ±0.8, ±0.9), construction
  included (target < 3 s), against the same sweep with one NLP build per solve.
"""

from __future__ import annotations

import argparse
import statistics
import time

from ocp import Collocation, DirectSolver, PendulumModel, SolveStatus

GAMMAS = list(range(0, 701, 100))
QDOT0 = [0.9, -0.9, 0.8, -0.8, 0.5, -0.5]


def _sweep(solver: DirectSolver) -> list:
    return solver.sweep(GAMMAS, QDOT0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="repetitions of each timing")
    args = ap.parse_args()
    model, method = PendulumModel(), Collocation()

    builds = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        solver = DirectSolver(model, method)
        builds.append(time.perf_counter() - t0)
    build = statistics.median(builds)

    # warm-started solves: neighbouring γ, as in a sweep
    solver.solve(300.0, 0.9)  # first solve also builds the refinement-gate mesh
    prev = solver.solve(300.0, 0.9)
    warm_total, warm_ipopt, cold_total = [], [], []
    for k in range(10 * args.repeat):
        g = 300.0 + 10.0 * (k % 10 + 1)
        t0 = time.perf_counter()
        r = solver.solve(g, 0.9, warm_start=prev)
        warm_total.append(time.perf_counter() - t0)
        warm_ipopt.append(r.stats.solve_time_s)
        assert r.status is SolveStatus.OPTIMAL, r.message
    for k in range(args.repeat):
        t0 = time.perf_counter()
        r = solver.solve(300.0 + k, 0.9)
        cold_total.append(time.perf_counter() - t0)

    sweeps, naive = [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = _sweep(DirectSolver(model, method))
        sweeps.append(time.perf_counter() - t0)
        assert all(r.ok for r in res), [r.message for r in res if not r.ok]
    # baseline: a fresh build for every case (what a script calling solve_j2 in a loop does)
    # (one q̇0 of the six, scaled by 6: the full baseline takes minutes)
    t0 = time.perf_counter()
    for g in GAMMAS:
        DirectSolver(model, method).solve(g, QDOT0[0])
    naive.append((time.perf_counter() - t0) * len(QDOT0))

    # the same sweep through the sweep engine on a 2-process pool (spawn and imports included)
    import tempfile

    from experiments.config import parse_config
    from experiments.store import RunStore
    from experiments.sweep import run_sweep

    cfg = parse_config(
        {
            "name": "bench",
            "sweep": {"gamma": GAMMAS, "qdot0": QDOT0},
            "executor": {"kind": "process", "workers": 2},
        }
    )
    pooled = []
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run_sweep(cfg, RunStore.create(f"{tmp}/run", cfg), progress=False)
            pooled.append(time.perf_counter() - t0)

    med = statistics.median
    print(f"mesh: {method.describe()}")
    print(f"build parametric NLP      {1e3 * build:8.1f} ms   (target < 1000 ms)")
    print(
        f"warm solve, IPOPT only    {1e3 * med(warm_ipopt):8.1f} ms   (median of {len(warm_ipopt)})"
    )
    print(f"warm solve, with gates    {1e3 * med(warm_total):8.1f} ms   (target < 20 ms)")
    print(
        f"cold solve, with gates    {1e3 * med(cold_total):8.1f} ms   "
        f"ratio cold/warm {med(cold_total) / med(warm_total):5.1f}x"
    )
    print(f"48-solve sweep incl build {med(sweeps):8.2f} s    (target < 3 s)")
    print(
        f"  on 2 worker processes   {med(pooled):8.2f} s    (sweep engine, worker start "
        f"included; ratio {med(sweeps) / med(pooled):4.2f}x)"
    )
    print(
        f"  rebuild per solve       {naive[0]:8.2f} s    (extrapolated from 8 solves) "
        f"ratio naive/sweep {naive[0] / med(sweeps):5.1f}x"
    )


if __name__ == "__main__":
    main()
