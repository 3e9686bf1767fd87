"""Every benchmark of the J2 solvers against the alternatives, written to one folder.

Run: ``python benchmarks/run_all.py --out benchmarks/out [--quick] [--repeat R]``

Writes ``RESULTS.md`` (the tool table, accuracy per unit time, scaling in N and in the number
of cases, the LMI certificates; date, machine, library versions) and ``pareto.png``.
``--quick`` runs a reduced version (fewer γ, meshes and repetitions) in under a minute on an
idle 2-core machine; it is what ``tests/test_benchmarks.py`` runs.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import statistics
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_tools as bt

from fitting import fit_regulator
from ocp import PendulumModel

_GAUSS6 = np.polynomial.legendre.leggauss(6)


def fit_gains(cases: list[bt.CaseResult], T: float = bt.HORIZON, step: float = 0.005):
    """(K1, D1, K2, D2) of (14) by least squares in time on the torque, both phases split at
    each trajectory's switch, 6-point Gauss rule on panels of ``step`` (the definition of
    ``fitting.fit_regulator(quadrature="dense")``, applied to any tool's trajectory)."""
    A = [np.zeros((2, 2)), np.zeros((2, 2))]
    b = [np.zeros(2), np.zeros(2)]
    xg, wg = _GAUSS6
    for c in cases:
        ts = c.t_switch
        for ph, (a, e) in enumerate(((0.0, ts), (ts, T))):
            n = max(1, math.ceil((e - a) / step))
            edges = np.linspace(a, e, n + 1)
            h = np.diff(edges)
            t = (edges[:-1, None] + 0.5 * h[:, None] * (xg[None, :] + 1.0)).ravel()
            w = (0.5 * h[:, None] * wg[None, :]).ravel()
            x, u = c.traj(t)
            A[ph] += (x * w[:, None]).T @ x
            b[ph] += (x * w[:, None]).T @ u
    k1, d1 = np.linalg.solve(A[0], b[0])
    k2, d2 = np.linalg.solve(A[1], b[1])
    return np.array([k1, d1, k2, d2])


def reference_gains(ref: dict, gammas) -> dict[float, np.ndarray]:
    out = {}
    for g in gammas:
        f = fit_regulator([ref[(g, 0.9)], ref[(g, -0.9)]], quadrature="dense")
        out[g] = np.array([f.gains.K1, f.gains.D1, f.gains.K2, f.gains.D2])
    return out


def gain_error(cases: list[bt.CaseResult], gref: dict[float, np.ndarray]) -> float:
    if not all(c.ok for c in cases):
        return math.inf
    err = 0.0
    for g, G in gref.items():
        pair = [c for c in cases if c.gamma == g and abs(c.qdot0) == 0.9]
        err = max(err, float(np.max(np.abs(fit_gains(pair) - G) / np.abs(G))))
    return err


def pareto(model, quick: bool, with_rockit: bool, gammas, ref: dict):
    """Error in J and in the fitted gains against CPU time per case, per tool and mesh
    (q̇0 = ±0.9; ``ref`` holds the reference of these cases, on 4x the finest matched mesh)."""
    qd = [0.9, -0.9]
    gref = reference_gains(ref, gammas)
    fam: dict[str, list] = {
        "ours": [(N, lambda m, N=N: bt.Ours(m, N)) for N in ((12,) if quick else (12, 25, 50))],
        "opti": [
            (N, lambda m, N=N: bt.OptiTranscription(m, N))
            for N in ((6, 12, 25) if quick else (6, 12, 25, 50))
        ],
        "bvp": [
            (tol, lambda m, tol=tol: bt.Indirect(m, tol))
            for tol in ((1e-6,) if quick else (1e-4, 1e-6, 1e-8))
        ],
    }
    if with_rockit and not quick:  # rockit's build alone is ~1 s: its N = 50 point is above
        fam["rockit"] = [(N, lambda m, N=N: bt.RockitMatched(m, N)) for N in (12, 25)]
        fam["rockit-std"] = [
            (N, lambda m, N=N: bt.RockitStandard(m, N)) for N in (50, 100, 200, 400)
        ]
    rows = []
    for name, items in fam.items():
        for knob, factory in items:
            run = bt.run_tool(name, factory, model, gammas, qd)
            n = len(run.cases)
            rows.append(
                {
                    "tool": name,
                    "mesh": knob,
                    "cpu_per_case": run.sweep_cpu / n,
                    "build_cpu": run.build_cpu,
                    "J_err": bt.max_rel_error(run.cases, ref),
                    "gain_err": gain_error(run.cases, gref),
                }
            )
    return rows


def plot_pareto(rows, path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, key, lab in (
        (axes[0], "J_err", "max |ΔJ|/J"),
        (axes[1], "gain_err", "max relative gain error"),
    ):
        for tool in dict.fromkeys(r["tool"] for r in rows):
            rs = [r for r in rows if r["tool"] == tool and math.isfinite(r[key])]
            if not rs:
                continue
            x = [1e3 * r["cpu_per_case"] for r in rs]
            y = [max(r[key], 1e-16) for r in rs]
            ax.loglog(x, y, "o-", label=tool)
            for xi, yi, r in zip(x, y, rs, strict=True):
                ax.annotate(
                    f"{r['mesh']:g}",
                    (xi, yi),
                    fontsize=7,
                    xytext=(3, 3),
                    textcoords="offset points",
                )
        ax.set_xlabel("CPU time per case [ms] (sweep, warm-started)")
        ax.set_ylabel(lab)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("J2 on q̇0 = ±0.9: accuracy against CPU time (labels: N, or solve_bvp tol)")
    fig.savefig(path, dpi=80)
    plt.close(fig)


def scaling_N(model, quick: bool):
    """Build and warm solve (γ = 300 → 310, q̇0 = 0.9) against N, ours and the Opti baseline."""
    Ns = (50, 100) if quick else (50, 100, 200, 400, 800, 1600)
    rows = []
    for N in Ns:
        ours, bc, _ = bt.timed(lambda N=N: bt.Ours(model, N))
        prev = ours.solver.solve(300.0, 0.9)
        ws, ipo = [], []
        for k in range(3):
            r, c, _ = bt.timed(
                lambda k=k, s=ours.solver, p=prev: s.solve(310.0 + k, 0.9, warm_start=p)
            )
            ws.append(c)
            ipo.append(r.stats.solve_time_s)
        opti, oc, _ = bt.timed(lambda N=N: bt.OptiTranscription(model, N))
        opti.solve(300.0, 0.9, chain_start=True)
        opti.solve(305.0, 0.9)  # not timed: Opti assembles the NLP in its first solves
        ow = []
        for k in range(3):
            _, c, _ = bt.timed(lambda k=k, o=opti: o.solve(310.0 + k, 0.9))
            ow.append(c)
        med = statistics.median
        rows.append(
            {
                "N": N,
                "ours_build": bc,
                "ours_warm": med(ws),
                "ours_ipopt": med(ipo),
                "opti_build": oc,
                "opti_warm": med(ow),
            }
        )
    return rows


def lmi_bench(model, gain_sets: list[np.ndarray], repeat: int):
    """Certify gain sets with the LMI problems built once (cvxpy Parameters) or rebuilt."""
    from stability import (
        ParameterDependentLMI,
        PiecewiseQuadraticLMI,
        QuadraticStabilityLMI,
        SwitchedLoop,
    )

    loops = [SwitchedLoop.from_gains(*g, model=model) for g in gain_sets]
    classes = (QuadraticStabilityLMI, ParameterDependentLMI, PiecewiseQuadraticLMI)
    reuse, rebuild = [], []
    for _ in range(repeat):  # interleaved

        def once():
            probs = [c() for c in classes]
            return [[p.solve(lp).certified for p in probs] for lp in loops]

        a, c1, _ = bt.timed(once)
        reuse.append(c1)
        b, c2, _ = bt.timed(lambda: [[c().solve(lp).certified for c in classes] for lp in loops])
        rebuild.append(c2)
        if a != b:
            raise RuntimeError("built-once and rebuilt LMIs disagree")
    return {
        "n": len(loops),
        "reuse": statistics.median(reuse),
        "rebuild": statistics.median(rebuild),
        "verdicts": a,
    }


def machine() -> dict[str, str]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import casadi
    import cvxpy
    import scipy

    return {
        "nproc": str(os.cpu_count()),
        "load": ", ".join(f"{x:.2f}" for x in os.getloadavg()),
        "cpu": cpu,
        "python": platform.python_version(),
        "casadi": casadi.__version__,
        "scipy": scipy.__version__,
        "numpy": np.__version__,
        "cvxpy": cvxpy.__version__,
        "rockit": bt.rockit_version() or "not importable",
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--quick", action="store_true", help="reduced run (< 60 s idle)")
    ap.add_argument("--repeat", type=int, default=None, help="interleaved repetitions")
    args = ap.parse_args(argv)
    if args.repeat is not None and args.repeat < 1:
        print(f"--repeat must be >= 1, got {args.repeat}", file=sys.stderr)
        return 2
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    model = PendulumModel()
    ver = bt.rockit_version()
    rockit_ok = ver is not None
    msg = "" if rockit_ok else "rockit is not importable (pip install '.[bench]'): skipped"
    if msg:
        print(msg)
    repeat = args.repeat or (1 if args.quick else 3)
    # quick: the first three γ of the sweep (continuation steps as in the full one), ±0.9
    gammas = bt.GAMMAS[:3] if args.quick else bt.GAMMAS
    qdot0s = [0.9, -0.9] if args.quick else bt.QDOT0
    runs, ref, matched = bt.compare(
        model, 50, repeat, gammas=gammas, qdot0s=qdot0s, with_rockit=rockit_ok
    )
    n_cases = len(gammas) * len(qdot0s)
    tab = bt.table(runs, ref, matched)
    errors = {k: max(bt.max_rel_error(r.cases, ref) for r in v) for k, v in runs.items()}
    rows = pareto(model, args.quick, rockit_ok, gammas, ref)
    plot_pareto(rows, out / "pareto.png")
    sc = scaling_N(model, args.quick)
    ours = runs["ours"]
    build = statistics.median(r.build_cpu for r in ours)
    per = statistics.median(r.sweep_cpu for r in ours) / n_cases
    gain_sets = [
        fit_gains([c for c in ours[0].cases if c.gamma == g and abs(c.qdot0) == 0.9])
        for g in gammas
    ]
    lmi = lmi_bench(model, gain_sets, repeat)

    m = machine()
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    md = [
        f"# Benchmarks{' (quick mode)' if args.quick else ''}",
        "",
        f"{now}; `nproc` = {m['nproc']}, {m['cpu']}; Python {m['python']}, CasADi "
        f"{m['casadi']}, SciPy {m['scipy']}, NumPy {m['numpy']}, cvxpy {m['cvxpy']}, "
        f"rockit {m['rockit']}.",
        "",
        f"Load average (1, 5, 15 min) when this was written: {m['load']} (this run alone keeps "
        "about one core busy; more means other jobs shared the machine and the wall times are "
        "inflated). CPU times (`time.process_time`) are less affected, and the tools were "
        "interleaved (every tool once per repetition) so that ratios stay fair.",
        "",
    ]
    if msg:
        md += [msg, ""]
    md += [
        f"## The sweep: {n_cases} cases (γ = {', '.join(f'{g:g}' for g in gammas)}; q̇0 = "
        f"{', '.join(f'{v:g}' for v in qdot0s)}), N = 50, median of {repeat}",
        "",
        "CPU seconds, wall seconds in parentheses. Build = constructing the tool (for Opti "
        "the NLP is assembled lazily inside the first solve, so it is in the sweep time). "
        f"Reference: ours on N = 200 (every gate passed). A ratio counts only where "
        f"max |ΔJ|/J <= {bt.MATCH_TOL:g}; `ours` runs every quality gate (re-integration, "
        "cost, Hamiltonian, and J of the NLP on 2N intervals, by Newton on its KKT "
        "system), the baselines none.",
        "",
        tab,
        "",
        "## Accuracy per unit time (q̇0 = ±0.9)",
        "",
        "![pareto](pareto.png)",
        "",
        "| tool | N or tol | CPU ms/case | build s | max \\|ΔJ\\|/J | max gain error |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {r['tool']} | {r['mesh']:g} | {1e3 * r['cpu_per_case']:.1f} | "
            f"{r['build_cpu']:.3f} | {r['J_err']:.1e} | {r['gain_err']:.1e} |"
        )
    md += [
        "",
        "Gains: K1, D1, K2, D2 fitted on ±0.9 by least squares in time (dense 6-point "
        "Gauss rule), relative to the fit of the reference.",
        "",
        "## Scaling with the number of intervals N (γ = 310, q̇0 = 0.9, warm, median of 3)",
        "",
        "| N | ours build s | ours warm solve s (gates) | ours IPOPT s (wall) | "
        "opti build s | opti warm solve s |",
        "|---|---|---|---|---|---|",
    ]
    for r in sc:
        md.append(
            f"| {r['N']} | {r['ours_build']:.3f} | {r['ours_warm']:.3f} | "
            f"{r['ours_ipopt']:.3f} | {r['opti_build']:.3f} | {r['opti_warm']:.3f} |"
        )
    md += [
        "",
        "## Scaling with the number of cases (ours, N = 50)",
        "",
        f"Measured: build {build:.3f} s CPU, {1e3 * per:.1f} ms CPU per warm-started case "
        f"(the {n_cases}-case sweep). Above that, **extrapolated** linearly as "
        "build + n × per-case (continuation chains of 8 γ each; serial):",
        "",
        "| cases | CPU s | |",
        "|---|---|---|",
    ]
    for n in (12, 48, 192, 1000, 10_000):
        kind = "measured" if n == n_cases else "extrapolated"  # only n_cases is measured
        md.append(f"| {n} | {build + n * per:.1f} | {kind} |")
    md += [
        "",
        f"## LMI certificates ({lmi['n']} gain sets × quadratic, parameter-dependent, "
        "piecewise-quadratic)",
        "",
        f"Problems built once (cvxpy Parameters, DPP): {lmi['reuse']:.2f} s CPU; rebuilt "
        f"for every gain set: {lmi['rebuild']:.2f} s CPU (ratio "
        f"{lmi['rebuild'] / lmi['reuse']:.2f}); the verdicts agree.",
        "",
    ]
    (out / "RESULTS.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    summary = {
        "errors": errors,
        "pareto": rows,
        "matched": matched,
        "rockit": rockit_ok,
        "lmi_verdicts": lmi["verdicts"],
    }
    (out / "summary.json").write_text(json.dumps(summary, default=float, indent=1))
    print((out / "RESULTS.md").read_text(encoding="utf-8"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
