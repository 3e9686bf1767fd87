"""``ankle report DIR``: rebuild figures and report.md of a stored run (solves nothing)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="rebuild the figures and report of a stored run",
        description="Rebuild figures/ and report.md from a run directory without solving anything.",
    )
    p.add_argument("run_dir", help="a directory written by 'ankle run'")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from experiments.report import build_report
    from experiments.store import RunStore

    store = RunStore.open(args.run_dir)
    # a case or an analysis file that is not what the run committed is refused, not drawn
    store.verify()
    path = build_report(store, log=lambda m: None)
    print(f"report: {path}")
    return 0
