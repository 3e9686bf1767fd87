"""``ankle report DIR``: rebuild figures and report.md of a stored run (solves nothing)."""

from __future__ import annotations

import argparse

from experiments.commands._args import add_quiet, console


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="rebuild the figures and report of a stored run",
        description="Rebuild figures/ and report.md from a run directory without solving "
        "anything. On a terminal a bar counts the figures; stderr gets one line per phase "
        "with its elapsed time.",
    )
    p.add_argument("run_dir", help="a directory written by 'ankle run'")
    add_quiet(p, "the path of report.md")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from experiments.report import build_report
    from experiments.store import RunStore

    with console(args) as con:
        store = RunStore.open(args.run_dir)
        # a case or an analysis file that is not what the run committed is refused, not drawn
        store.verify()
        path = build_report(store, log=con.log, on_progress=con)
    print(path if args.quiet else f"report: {path}")
    return 0
