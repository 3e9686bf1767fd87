"""Speed of the direct J2 solver against a hand-written CasADi Opti of the same NLP, one process.

Run: ``python benchmarks/bench_ocp.py [--repeat N] [--pool]`` (from the repository root)

Prints CPU-time medians (``time.process_time``) of
- the build of the parametric NLP (ours: ``DirectSolver``; the Opti: ``OptiTranscription`` of
  ``bench_tools``, the same transcription written directly in ``casadi.Opti``);
- a cold solve from the LQR guess (γ = 300; ours also the median over γ = 100…700) and a
  warm-started solve from a neighbouring γ (Δγ = 10…100; ours also Δγ = 1…2); ours with
  every quality gate (re-integration, cost, Hamiltonian, refinement), the Opti without any;
- the paper's 48-solve sweep (γ = 0…700 step 100, q̇0 = ±0.9, ±0.8, ±0.5), build included,
  warm-started continuation in γ, serial;
and the ratio ours / Opti of each. The Opti's build excludes its ``nlpsol`` (CasADi creates
it at the first solve: in its cold solve and its sweep). Ours is also timed with its Newton fast
path off (``Collocation(newton_fast_path=False)``: IPOPT solves every point), and the share of
the warm solves and of the sweep's solves the fast path produced is printed; for the cold
solves, which solver answered (``ipm``: the interior point of ``ocp._ipm``) and its iterations
(interior-point iterations plus Newton steps). ``--scaling`` adds
our build at N = 50…1600 (the NLP, its Hessian and the warm IPOPT instance); ``--pool`` the
sweep through the sweep engine on two worker processes (wall time, worker start included);
``--chain`` our CPU time per solve along one δ of the dense sweep of ``bench_sweep.py`` (the
401 distinct γ q̇0² of its grid at q̇0 = 1, increasing, each warm-started from the previous
one, as the sweep engine's similarity plan solves them in one process).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_tools, when run as a script

from bench_tools import GAMMAS, QDOT0, OptiTranscription

from ocp import Collocation, DirectSolver, PendulumModel, SolveStatus

#: γ of the cold-solve row over the paper's range (q̇0 = 0.9, from the LQR guess)
COLD_GAMMAS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0)


def _cpu(fn) -> tuple[float, object]:
    t0 = time.process_time()
    out = fn()
    return time.process_time() - t0, out


def _bench_ours(model, method, repeat: int) -> dict[str, float | str]:
    med = statistics.median
    builds = [_cpu(lambda: DirectSolver(model, method))[0] for _ in range(repeat)]
    solver = DirectSolver(model, method)
    prev = solver.solve(300.0, 0.9)  # also builds the refinement-gate mesh
    assert prev.status is SolveStatus.OPTIMAL, prev.message
    cold, warm, warm_solve, warm_newton, warm_1 = [], [], [], 0, []
    for k in range(3 * repeat):
        t, r = _cpu(lambda k=k: solver.solve(300.0 + k, 0.9))
        assert r.status is SolveStatus.OPTIMAL, r.message
        cold.append(t)
    cold_iters, cold_solver = r.stats.iterations, r.stats.solver
    # the cold solve over the paper's range of γ: the median over γ of each γ's median
    cold_range, range_iters, range_solvers = [], [], set()
    for g in COLD_GAMMAS:
        times = []
        for k in range(repeat):
            t, r = _cpu(lambda g=g, k=k: solver.solve(g + 0.1 * k, 0.9))
            assert r.status is SolveStatus.OPTIMAL, r.message
            times.append(t)
        cold_range.append(med(times))
        range_iters.append(r.stats.iterations)
        range_solvers.add(r.stats.solver)
    for k in range(10 * repeat):
        t, r = _cpu(lambda k=k: solver.solve(300.0 + 10.0 * (k % 10 + 1), 0.9, warm_start=prev))
        assert r.status is SolveStatus.OPTIMAL, r.message
        warm.append(t)
        warm_solve.append(r.stats.solve_time_s)
        warm_newton += r.stats.solver == "newton"
    for k in range(10 * repeat):
        t, r = _cpu(lambda k=k: solver.solve(300.0 + (k % 2 + 1), 0.9, warm_start=prev))
        assert r.status is SolveStatus.OPTIMAL, r.message
        warm_1.append(t)
    sweeps, sweep_newton = [], 0
    for _ in range(repeat):
        t, res = _cpu(lambda: DirectSolver(model, method).sweep(GAMMAS, QDOT0))
        assert all(r.ok for r in res), [r.message for r in res if not r.ok]
        sweeps.append(t)
        sweep_newton = sum(r.stats.solver == "newton" for r in res)
    return {
        "build": med(builds),
        "cold": med(cold),
        "cold_range": med(cold_range),
        "iters_cold": float(cold_iters),
        "cold_solver": cold_solver,
        "range_iters": f"{min(range_iters)}-{max(range_iters)}",
        "range_solvers": "/".join(sorted(range_solvers)),
        "warm": med(warm),
        "warm_1": med(warm_1),
        "warm_solve": med(warm_solve),
        "sweep": med(sweeps),
        "iters_warm": float(r.stats.iterations),
        "warm_newton": warm_newton / len(warm),
        "sweep_newton": sweep_newton / len(res),
    }


def _bench_opti(model, N: int, repeat: int) -> dict[str, float]:
    med = statistics.median
    builds = [_cpu(lambda: OptiTranscription(model, N))[0] for _ in range(repeat)]
    opti = OptiTranscription(model, N)
    opti.solve(300.0, 0.9)
    cold, warm = [], []
    for k in range(3 * repeat):
        opti.prev = opti.first = None  # from the LQR guess and its duals
        t, r = _cpu(lambda k=k: opti.solve(300.0 + k, 0.9))
        assert r.ok, r.status
        cold.append(t)
    opti.solve(300.0, 0.9)
    base = opti.prev  # each warm solve starts from the γ = 300 solution, as ours does
    for k in range(10 * repeat):
        opti.prev = base
        t, r = _cpu(lambda k=k: opti.solve(300.0 + 10.0 * (k % 10 + 1), 0.9))
        assert r.ok, r.status
        warm.append(t)
    sweeps = []
    for _ in range(repeat):
        t, res = _cpu(lambda: OptiTranscription(model, N).sweep(GAMMAS, QDOT0))
        assert all(r.ok for r in res), [r.status for r in res if not r.ok]
        sweeps.append(t)
    return {"build": med(builds), "cold": med(cold), "warm": med(warm), "sweep": med(sweeps)}


def _pooled(repeat: int) -> float:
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
    walls = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run_sweep(cfg, RunStore.create(f"{tmp}/run", cfg), progress=False)
            walls.append(time.perf_counter() - t0)
    return statistics.median(walls)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="repetitions of each timing")
    ap.add_argument("--pool", action="store_true", help="also the 2-process sweep engine")
    ap.add_argument("--scaling", action="store_true", help="also our build at N = 50..1600")
    ap.add_argument(
        "--chain", action="store_true", help="also our warm solves along one δ of the dense sweep"
    )
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {args.repeat}")
    model, method = PendulumModel(), Collocation()
    ours = _bench_ours(model, method, args.repeat)
    ipopt = _bench_ours(model, replace(method, newton_fast_path=False), args.repeat)
    opti = _bench_opti(model, method.intervals, args.repeat)

    print(f"mesh: {method.describe()}; CPU-time medians; ours with every gate, the Opti none")
    print(f"{'':28s}{'ours':>10s}{'IPOPT only':>11s}{'Opti':>10s}{'ours/Opti':>11s}")
    rows = [
        ("build parametric NLP [ms]", "build", 1e3),
        ("cold solve [ms]", "cold", 1e3),
        ("cold, median γ=100..700 [ms]", "cold_range", 1e3),
        ("warm solve [ms]", "warm", 1e3),
        ("warm solve dgamma=1 [ms]", "warm_1", 1e3),
        ("48-case sweep incl build [s]", "sweep", 1.0),
    ]
    for label, key, f in rows:
        a, b = ours[key] * f, ipopt[key] * f
        if key in opti:
            c = opti[key] * f
            print(f"{label:28s}{a:10.2f}{b:11.2f}{c:10.2f}{a / c:10.2f}x")
        else:
            print(f"{label:28s}{a:10.2f}{b:11.2f}{'-':>10s}{'-':>11s}")
    for name, res in (("ours", ours), ("IPOPT only", ipopt)):
        print(
            f"  {name} cold: γ=300 by {res['cold_solver']}, {res['iters_cold']:.0f} iterations; "
            f"γ=100..700 by {res['range_solvers']}, {res['range_iters']} iterations"
        )
    print(
        f"  ours warm: solve {1e3 * ours['warm_solve']:.2f} ms (wall) of "
        f"{1e3 * ours['warm']:.2f} ms, {ours['iters_warm']:.0f} iterations; Newton fast path "
        f"{100 * ours['warm_newton']:.0f}% of the warm solves, "
        f"{100 * ours['sweep_newton']:.0f}% of the sweep's"
    )
    if args.scaling:
        import resource

        for N in (50, 100, 200, 400, 800, 1600):
            t, _ = _cpu(lambda N=N: DirectSolver(model, Collocation(intervals=N)))
            rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            print(f"build N={N:5d}: {t:7.3f} s CPU   (peak RSS of the process {rss:.0f} MB)")
    if args.pool:
        print(f"48-case sweep, sweep engine on 2 processes: {_pooled(args.repeat):.2f} s (wall)")
    if args.chain:
        per, n, newton = _chain(model, method)
        print(
            f"dense-sweep chain (delta = 0): {n} solves, {1e3 * per:.2f} ms CPU per solve, "
            f"Newton fast path {100 * newton:.0f}%"
        )


def _chain(model, method) -> tuple[float, int, float]:
    """CPU time per solve of the dense sweep's chain at δ = 0, the share by the fast path."""
    from bench_sweep import GAMMAS as DENSE_GAMMAS
    from bench_sweep import QDOT0 as DENSE_QDOT0

    from ocp._similarity import similarity_targets

    cases = [(g, v) for g in DENSE_GAMMAS for v in DENSE_QDOT0]
    targets = [g for g, _ in similarity_targets(cases, 1.0)]
    solver = DirectSolver(model, method)
    prev, newton = None, 0
    t0 = time.process_time()
    for g in targets:
        r = solver.solve(g, 1.0, warm_start=prev)
        assert r.status is SolveStatus.OPTIMAL, r.message
        newton += r.stats.solver == "newton"
        prev = r
    return (time.process_time() - t0) / len(targets), len(targets), newton / len(targets)


if __name__ == "__main__":
    main()
