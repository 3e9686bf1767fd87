"""``ankle run CONFIG [--out DIR] [--resume]``: run an experiment into a run directory."""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
import time
from pathlib import Path

from experiments.commands._args import console

EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports it


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run an experiment config (sweep, fits, certificates, figures, report)",
        description="Run an experiment config into a run directory (see experiments.store). "
        "Ctrl-C stops it within about a second and keeps every case solved so far. On a "
        "terminal each phase (cases, fits, certificates, closed loop, validation jobs, "
        "figures) shows a bar with its count; stderr gets one line per phase with its "
        "elapsed time (ANKLE_PROGRESS=1 or 0 forces the bars on or off).",
    )
    p.add_argument(
        "config",
        help="experiment config: a YAML file, or the name of a packaged "
        "one ('ankle configs' lists them)",
    )
    p.add_argument("--out", help="run directory (default runs/<config name>-<date>-<time>)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run: compute the missing cases and those whose "
        "file does not verify",
    )
    p.add_argument(
        "--retry-failed",
        action="store_true",
        help="with --resume: also compute again the cases that are not optimal",
    )
    p.add_argument("--workers", type=int, help="override executor.workers")
    p.add_argument(
        "--address",
        help="Dask scheduler address, e.g. tcp://HOST:8786 (implies executor kind "
        "dask; not part of the config hash, so a run can be resumed locally)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="run a sweep of more cases than experiments.sweep.MAX_CASES (a guard "
        "against a mistyped axis)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip figures and report")
    verbosity = p.add_mutually_exclusive_group()
    verbosity.add_argument(
        "--quiet",
        action="store_true",
        help="no progress bars and no phase lines; stdout is only the run "
        "directory's path (errors and warnings still go to stderr)",
    )
    verbosity.add_argument(
        "--verbose",
        action="store_true",
        help="debug logging (each committed case, executor events)",
    )
    p.set_defaults(func=run)


def _resume_command(args: argparse.Namespace, out: Path) -> str:
    cmd = ["ankle", "run", args.config, "--out", str(out), "--resume"]
    if args.retry_failed:
        cmd.append("--retry-failed")
    if args.workers is not None:
        cmd += ["--workers", str(args.workers)]
    if args.address:
        cmd += ["--address", args.address]
    for flag in ("force", "no_figures", "quiet", "verbose"):
        if getattr(args, flag):
            cmd.append("--" + flag.replace("_", "-"))
    return shlex.join(cmd)


def _saved(cfg, out: Path) -> tuple[int, int]:
    """Cases the run directory holds (by its manifest) and cases of the config."""
    from experiments.store import RunStore
    from experiments.sweep import count_cases

    try:
        saved = RunStore.open(out).count_committed()
    except ValueError:  # not a run directory yet
        saved = 0
    return saved, count_cases(cfg)


def _check_args(args: argparse.Namespace) -> None:
    """Reject inconsistent options before anything runs (one-line ``ValueError``)."""
    from experiments.sweep import check_address

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.address is not None:
        check_address(args.address, "--address")
    if args.retry_failed and not args.resume:
        raise ValueError(
            "--retry-failed needs --resume (it recomputes the failed cases of an existing run)"
        )


def _print_summary(summary, no_figures: bool, quiet: bool = False) -> int:
    """Print what the run did to stdout; the exit code (1 if a case or expectation failed).

    With ``quiet``, only the run directory's path: the one line a script needs, the exit code
    carries the verdict.
    """
    code = 0 if not summary.failed_cases and summary.expectations_passed is not False else 1
    if quiet:
        print(summary.out)
        return code
    print(f"run directory: {summary.out}")
    print(
        f"cases: {summary.cases['total']} ({summary.cases['solved']} computed now, "
        f"{summary.cases['skipped']} from before), {len(summary.failed_cases)} not optimal"
    )
    if summary.failed_cases:
        print("not optimal: " + ", ".join(summary.failed_cases))
    if summary.expectations_passed is not None:
        print(
            "certificate expectations: "
            + ("passed" if summary.expectations_passed else "FAILED (see report.md)")
        )
    print(f"time: {summary.seconds:.1f} s")
    if not no_figures:
        print(f"report: {Path(summary.out) / 'report.md'}")
    return code


def run(args: argparse.Namespace) -> int:
    # imported here, so that 'ankle run --help' does not wait for CasADi, SciPy and pydantic
    from experiments.config import load_config
    from experiments.pipeline import run_experiment
    from experiments.store import RunExistsError
    from experiments.sweep import SweepError, SweepInterrupted

    cfg = load_config(args.config)
    _check_args(args)
    if args.verbose:
        logging.basicConfig(
            level=logging.DEBUG,
            stream=sys.stderr,
            format="%(asctime)s %(name)s %(levelname)s: %(message)s",
        )
    out = (
        Path(args.out)
        if args.out
        else Path("runs") / f"{cfg.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    )

    con = console(args)
    try:
        with con:
            summary = run_experiment(
                cfg,
                str(out),
                resume=args.resume,
                workers=args.workers,
                address=args.address or None,
                progress=con.bars,
                figures=not args.no_figures,
                retry_failed=args.retry_failed,
                force=args.force,
                log=con.log,
                on_progress=con,
            )
    except RunExistsError as exc:
        raise ValueError(str(exc)) from None
    except KeyboardInterrupt as exc:
        saved, total = (
            (exc.saved, exc.total) if isinstance(exc, SweepInterrupted) else _saved(cfg, out)
        )
        print(
            f"ankle run: interrupted; {saved} of {total} cases are saved in {out}; "
            f"resume with: {_resume_command(args, out)}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    except SweepError as exc:
        saved, total = _saved(cfg, out)
        print(
            f"ankle run: error: {exc}; {saved} of {total} cases are saved in {out}; resume "
            f"with: {_resume_command(args, out)}",
            file=sys.stderr,
        )
        return 1
    return _print_summary(summary, args.no_figures, args.quiet)
