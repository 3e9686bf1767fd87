"""Speed of the sweep engine: the exact similarity reduction, serial against a process pool.

Run: ``python benchmarks/bench_sweep.py [--deltas K] [--direct-qdot0 M] [--skip-pool]
[--pool-only] [--break-even-only]`` (from the repository root)

Prints, all measured in this one process (and its workers):

- the dense sweep γ × q̇0 × δ without box (25 γ = 0…1200, 40 q̇0 = ±0.05…±1, K of the 10 δ =
  0…0.9; K = 10 is 10,000 cases) with the similarity reduction, serial and on a 2-worker pool:
  wall time, CPU time of the driver (without this script's polling of ``/proc``) and of each
  child (the workers, then the forkserver), peak RSS of every process, and the number of
  distinct solves the plan needs;
- the same cases solved directly (``executor.similarity: false``) on a subset, M impacts of
  one δ (100 cases for M = 4), and the per-case ratio against the reduction;
- the break-even of the pool: the paper's chains of 8 solves, 2, 4 and 6 of them, and the
  dense grid's chains of 401 solves, 2 and 4 of them, serial and on 2 workers (the default
  ``worker_count`` chooses between them from these numbers).

Each sweep is a full ``run_sweep`` into a fresh run store in a temporary directory (cases
encoded, checksummed and committed), as ``ankle run`` does it.
"""

from __future__ import annotations

import argparse
import os

# as the ankle CLI does (experiments.cli.main), before numpy is loaded: the workers inherit it
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import statistics
import tempfile
import threading
import time
from pathlib import Path

from experiments.config import parse_config
from experiments.store import RunStore
from experiments.sweep import plan, run_sweep, worker_count

GAMMAS = [50.0 * i for i in range(25)]
QDOT0 = [s * round(0.05 * j, 2) for j in range(1, 21) for s in (1, -1)]
DELTAS = [round(0.1 * k, 1) for k in range(10)]
_TICK = os.sysconf("SC_CLK_TCK")


class ProcessWatch:
    """Peak RSS (``VmHWM``) and CPU time of this process and its descendants (pool workers are
    children of the forkserver, a child of this process), polled from ``/proc``.

    A worker's CPU is read at the last poll before it exits (up to one poll interval lost).
    The polling thread's own CPU time is ``own_cpu`` (it runs in the driver process).
    """

    def __init__(self, interval: float = 0.5):
        self.interval = interval
        self.own_cpu = 0.0
        self.seen: dict[int, tuple[str, float, float]] = {}  # pid -> (name, peak MB, cpu s)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> ProcessWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _descendants(self) -> list[int]:
        parent: dict[int, int] = {}
        for d in os.listdir("/proc"):
            if d.isdigit():
                try:
                    stat = Path(f"/proc/{d}/stat").read_text()
                    parent[int(d)] = int(stat.rsplit(")", 1)[1].split()[1])
                except (OSError, IndexError, ValueError):
                    continue
        out, frontier = [], [os.getpid()]
        while frontier:
            p = frontier.pop()
            kids = [c for c, pp in parent.items() if pp == p]
            out += kids
            frontier += kids
        return out

    def _sample(self) -> None:
        for pid in self._descendants():
            try:
                status = Path(f"/proc/{pid}/status").read_text()
                stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            hwm = next((ln for ln in status.splitlines() if ln.startswith("VmHWM")), None)
            if hwm is None:
                continue
            mb = int(hwm.split()[1]) / 1024
            cpu = (int(stat[11]) + int(stat[12])) / _TICK
            name = status.splitlines()[0].split(None, 1)[1]
            old = self.seen.get(pid, (name, 0.0, 0.0))
            self.seen[pid] = (name, max(old[1], mb), max(old[2], cpu))

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self._sample()
        self.own_cpu = time.thread_time()

    def children_cpu(self) -> float:
        return sum(c for _, _, c in self.seen.values())

    def worker_peaks(self) -> list[float]:
        return sorted((mb for _, mb, _ in self.seen.values()), reverse=True)

    def cpu_by_process(self) -> list[float]:
        """CPU seconds of each descendant, largest first (the workers, then the forkserver)."""
        return sorted((c for _, _, c in self.seen.values()), reverse=True)


def _self_peak_mb() -> float:
    for ln in Path("/proc/self/status").read_text().splitlines():
        if ln.startswith("VmHWM"):
            return int(ln.split()[1]) / 1024
    return float("nan")


def _config(gammas, qdot0s, deltas, *, similarity: bool, kind: str, workers: int):
    return parse_config(
        {
            "name": "bench-sweep",
            "ocp": {"intervals": 50, "degree": 5},
            "sweep": {"gamma": list(gammas), "qdot0": list(qdot0s), "delta": list(deltas)},
            "executor": {"kind": kind, "workers": workers, "similarity": similarity},
        }
    )


def timed_sweep(cfg, root: Path) -> dict:
    """One ``run_sweep`` of ``cfg`` into a new store under ``root``: wall, CPU, peak RSS."""
    out = root / f"run-{time.monotonic_ns()}"
    c0 = time.process_time()
    with ProcessWatch() as watch:
        t0 = time.perf_counter()
        with RunStore.create(out, cfg) as store:
            counts = run_sweep(cfg, store, progress=False)
        wall = time.perf_counter() - t0
    driver_cpu = time.process_time() - c0 - watch.own_cpu
    assert counts["failed"] == 0, counts
    assert counts["solved"] == len(RunStore.open(out).completed())  # every case is stored
    return {
        "cases": counts["solved"],
        "solves": sum(_solves(c) for c in plan(cfg)),
        "wall": wall,
        "cpu": driver_cpu + watch.children_cpu(),
        "driver_cpu": driver_cpu,
        "driver_mb": _self_peak_mb(),
        "worker_mb": watch.worker_peaks(),
        "children_cpu": watch.cpu_by_process(),
    }


def _solves(chain) -> int:
    return getattr(chain, "solves", None) or len(chain.gammas)


def _row(label: str, r: dict, ref: dict | None = None) -> str:
    """One line; the ratios are per case against ``ref`` (wall, CPU)."""
    per = 1e3 * r["cpu"] / r["cases"]
    workers = ", ".join(f"{mb:.0f}" for mb in r["worker_mb"][:3]) or "-"
    cpus = ", ".join(f"{c:.1f}" for c in r["children_cpu"][:3]) or "-"
    ratio = ""
    if ref:
        rw = (ref["wall"] / ref["cases"]) / (r["wall"] / r["cases"])
        rc = (ref["cpu"] / ref["cases"]) / (r["cpu"] / r["cases"])
        ratio = f"  {rw:.1f}x wall, {rc:.1f}x CPU per case vs direct"
    return (
        f"{label:<40} {r['cases']:>6} cases ({r['solves']} solves) {r['wall']:7.1f} s wall "
        f"{r['cpu']:7.1f} s CPU, {r['driver_cpu']:.1f} of it the driver's "
        f"({per:5.1f} ms CPU/case); peak RSS driver {r['driver_mb']:.0f} MB, "
        f"children {workers} MB, children CPU {cpus} s{ratio}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--deltas", type=int, default=10, help="how many of the 10 δ (10: 10k cases)")
    ap.add_argument(
        "--direct-qdot0", type=int, default=4, help="impacts of the direct subset (one δ)"
    )
    ap.add_argument("--skip-pool", action="store_true", help="serial runs only")
    ap.add_argument(
        "--pool-only", action="store_true", help="only the dense grid on the 2-worker pool"
    )
    ap.add_argument(
        "--break-even-only", action="store_true", help="only the serial-vs-pool comparison"
    )
    ap.add_argument("--repeat", type=int, default=1, help="repetitions of the break-even runs")
    args = ap.parse_args()
    deltas = DELTAS[: args.deltas]
    print(
        f"CPU cores: {os.cpu_count()}; dense grid {len(GAMMAS)} γ × {len(QDOT0)} q̇0 × "
        f"{len(deltas)} δ = {len(GAMMAS) * len(QDOT0) * len(deltas)} cases, N = 50, d = 5"
    )
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        root = Path(tmp)
        if args.pool_only:
            pool = timed_sweep(
                _config(GAMMAS, QDOT0, deltas, similarity=True, kind="process", workers=2), root
            )
            print(_row("similarity, 2-worker pool (dense grid)", pool))
            return
        if args.break_even_only:
            break_even(root, args.repeat)
            return
        sub_q = QDOT0[: args.direct_qdot0]
        direct = timed_sweep(
            _config(GAMMAS, sub_q, deltas[:1], similarity=False, kind="serial", workers=1), root
        )
        print(_row("direct, serial (subset)", direct))
        sim_sub = timed_sweep(
            _config(GAMMAS, sub_q, deltas[:1], similarity=True, kind="serial", workers=1), root
        )
        print(_row("similarity, serial (same subset)", sim_sub, direct))
        sim = timed_sweep(
            _config(GAMMAS, QDOT0, deltas, similarity=True, kind="serial", workers=1), root
        )
        print(_row("similarity, serial (dense grid)", sim, direct))
        if not args.skip_pool:
            pool = timed_sweep(
                _config(GAMMAS, QDOT0, deltas, similarity=True, kind="process", workers=2), root
            )
            print(_row("similarity, 2-worker pool (dense grid)", pool, direct))
            print(f"pool / serial wall on the dense grid: {pool['wall'] / sim['wall']:.2f}")
        n_all = len(GAMMAS) * len(QDOT0) * len(deltas)
        direct_s = n_all * direct["wall"] / direct["cases"]
        direct_c = n_all * direct["cpu"] / direct["cases"]
        print(
            f"direct solves extrapolated to the dense grid: {direct_s:.0f} s wall, "
            f"{direct_c:.0f} s CPU serial (per-case times of the subset)"
        )

        break_even(root, args.repeat)


def _walls(cfgs: dict[str, object], root: Path, repeat: int) -> dict[str, float]:
    """Median wall time of ``timed_sweep`` of each config, the pool forced where asked."""
    import experiments.sweep as sweep

    walls = {}
    for kind, cfg in cfgs.items():
        old = sweep.POOL_BREAK_EVEN_SOLVES
        if kind == "process":
            sweep.POOL_BREAK_EVEN_SOLVES = -(10**9)  # the pool, whatever worker_count chooses
        try:
            walls[kind] = statistics.median(timed_sweep(cfg, root)["wall"] for _ in range(repeat))
        finally:
            sweep.POOL_BREAK_EVEN_SOLVES = old
    return walls


def break_even(root: Path, repeat: int) -> None:
    """Serial against a 2-worker pool: the paper's short direct chains (2, 4, 6 chains of 8
    solves) and the dense grid's long similarity chains (2 and 4 δ, a chain of 401 solves
    each), and what ``worker_count`` chooses for each."""
    print("\nbreak-even of the pool (paper chains: 8 γ = 0…700, direct, N = 50)")
    paper_g = [100.0 * i for i in range(8)]
    paper_q = [0.9, -0.9, 0.8, -0.8, 0.5, -0.5]
    runs = [
        (f"{k} paper chains", [8] * k, paper_g, paper_q[:k], [0.0], False) for k in (2, 4, 6)
    ] + [(f"{k} dense chains", [401] * k, GAMMAS, QDOT0, DELTAS[:k], True) for k in (2, 4)]
    for label, solves, gs, qs, ds, similarity in runs:
        cfgs = {
            kind: _config(gs, qs, ds, similarity=similarity, kind=kind, workers=workers)
            for kind, workers in (("serial", 1), ("process", 2))
        }
        walls = _walls(cfgs, root, repeat)
        print(
            f"  {label} ({sum(solves)} solves): serial {walls['serial']:.2f} s, pool "
            f"{walls['process']:.2f} s, pool/serial {walls['process'] / walls['serial']:.2f};"
            f" worker_count chooses {worker_count(solves, 2)}",
            flush=True,
        )


if __name__ == "__main__":
    main()
