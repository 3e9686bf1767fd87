"""Speed of ``ankle run paper`` as a user runs it: the whole process, wall and CPU time.

Run: ``python benchmarks/bench_paper.py [--repeat N] [--baseline DIR] [--skip-lmi]``
(from the repository root)

Prints:

- ``ankle run paper --out <tmp> --quiet`` in a fresh process, ``N`` times (default 3): wall
  time and CPU time (user + system of the process and every child it waited for, from
  ``os.wait4``), min and median. With ``--baseline DIR`` (a checkout of another commit, e.g.
  ``git worktree add /tmp/base main``) the same runs of that checkout, interleaved with ours
  so that both see the same load on a shared machine, and whether the two ``report.md`` agree
  (the lines that name the run directory, the commit and the time are left out) and the two
  ``certificates.json``, ``recovery.json``, ``fits.json`` and ``switching.json`` are identical;
- the certificates of the paper's sweep (the 8 fitted gain sets of Table II and the 4 printed
  ones, every certificate of :meth:`stability.Certifier.certify`), with one
  :class:`stability.Certifier` whose parametrised LMIs are built once and re-solved, against a
  new certifier (LMIs built and canonicalised again) for every gain set.

The wall time of a run depends on the load of the machine; only runs interleaved in one
invocation compare.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: the analysis files of a run, which two runs of the same numbers write byte for byte
NUMBER_FILES = ("certificates.json", "recovery.json", "fits.json", "switching.json")
#: report lines that differ between two runs of the same numbers
_VOLATILE = ("Run directory:", "| created |", "| git commit |", "| platform |")


def run_once(checkout: Path, out: Path) -> tuple[float, float]:
    """One ``ankle run paper`` of ``checkout`` into ``out``: (wall, cpu) [s]."""
    env = dict(os.environ, PYTHONPATH=str(checkout), MPLBACKEND="Agg")
    cmd = [sys.executable, "-m", "experiments.cli", "run", "paper", "--out", str(out), "--quiet"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=checkout, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)  # fmt: skip
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode() if proc.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"ankle run paper failed in {checkout}: {err}")
    return wall, usage.ru_utime + usage.ru_stime


def report_lines(run_dir: Path) -> list[str]:
    text = (run_dir / "report.md").read_text()
    return [ln for ln in text.splitlines() if not ln.startswith(_VOLATILE)]


def _summary(name: str, xs: list[tuple[float, float]]) -> str:
    walls, cpus = [w for w, _ in xs], [c for _, c in xs]
    return (
        f"{name:10s} wall min {min(walls):6.2f} s  median {statistics.median(walls):6.2f} s"
        f"   cpu min {min(cpus):6.2f} s  median {statistics.median(cpus):6.2f} s"
        f"   ({len(xs)} runs)"
    )


def bench_runs(repeat: int, baseline: Path | None) -> None:
    checkouts = {"this": ROOT} | ({"baseline": baseline} if baseline else {})
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in checkouts}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeat):
            for name, path in checkouts.items():
                times[name].append(run_once(path, Path(tmp) / f"{name}-{i}"))
        for name in checkouts:
            print(_summary(name, times[name]))
        if baseline:
            same = report_lines(Path(tmp) / "this-0") == report_lines(Path(tmp) / "baseline-0")
            print(f"report.md of both: {'identical' if same else 'DIFFERENT'}")
            for name in NUMBER_FILES:
                a, b = (Path(tmp) / f"{k}-0" / name for k in ("this", "baseline"))
                same = a.is_file() and b.is_file() and a.read_bytes() == b.read_bytes()
                print(f"{name} of both: {'identical' if same else 'DIFFERENT'}")


def bench_lmi(repeat: int) -> None:
    from fitting import PAPER_TABLE_II
    from stability import Certifier, certify_gain_sets

    fitted = {  # Table II recomputed by the paper run (γ = 0 … 700)
        0: (110.0682, 25.0965, 110.0682, 25.0965),
        100: (115.3996, 10.2699, 77.0381, 18.8252),
        200: (113.0719, 9.9849, 67.6156, 13.9665),
        300: (111.7317, 9.8918, 63.5968, 11.2272),
        400: (110.8034, 9.8495, 61.4451, 9.5058),
        500: (110.1013, 9.8277, 60.1247, 8.3222),
        600: (109.5413, 9.8159, 59.2390, 7.4547),
        700: (109.0785, 9.8094, 58.6066, 6.7885),
    }
    printed = {f"paper {g:g}": (v.K1, v.D1, v.K2, v.D2) for g, v in PAPER_TABLE_II.items()}
    sets = [fitted, printed]
    n = sum(len(s) for s in sets)
    Certifier().certify(fitted[0])  # imports and first-call caches out of the timings

    def once() -> float:
        t0 = time.process_time()
        c = Certifier()
        for s in sets:
            certify_gain_sets(s, certifier=c)
        return time.process_time() - t0

    def rebuilt() -> float:
        t0 = time.process_time()
        for s in sets:
            for k, g in s.items():
                certify_gain_sets({k: g}, certifier=Certifier())
        return time.process_time() - t0

    a = min(once() for _ in range(repeat))
    b = min(rebuilt() for _ in range(repeat))
    print(
        f"certificates of {n} gain sets (CPU, min of {repeat}): LMIs built once "
        f"{a:.3f} s ({1e3 * a / n:.1f} ms per set), rebuilt per set {b:.3f} s "
        f"({1e3 * b / n:.1f} ms per set), x{b / a:.2f}"
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline", type=Path, help="checkout of the commit to compare with")
    ap.add_argument("--skip-lmi", action="store_true")
    ap.add_argument("--skip-runs", action="store_true")
    args = ap.parse_args(argv)
    if not args.skip_runs:
        bench_runs(args.repeat, args.baseline)
    if not args.skip_lmi:
        bench_lmi(args.repeat)


if __name__ == "__main__":
    main()
