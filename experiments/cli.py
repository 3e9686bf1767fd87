"""The ``ankle`` command line.

Each sub-command lives in ``experiments/commands/<name>.py`` with ``register(subparsers)`` and
``run(args) -> int``. Only the module of the command being run is imported (``ankle --help``
lists the commands from :data:`experiments.commands.SUMMARIES`), so that help and argument errors
do not wait for CasADi, SciPy and cvxpy.

Errors and exit codes are the same for every command (see :data:`EPILOG`): a bad argument or an
invalid value prints one line ``ankle <cmd>: error: ...`` and exits with code 2; a ``ValueError``
raised by a command is reported the same way. Ctrl-C prints one line and exits with code 130: a
command that has something to say (what was saved, how to resume) either prints it and returns
:data:`EXIT_INTERRUPTED`, or raises ``KeyboardInterrupt(message)``, which is printed as
``ankle <cmd>: interrupted: message``. A closed pipe (``ankle ... | head``) ends quietly.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from experiments.commands import COMMANDS, SUMMARIES

EXIT_OK = 0
#: an answer that is not an optimum (unrecoverable impact, solver failure, failed expectation)
EXIT_NOT_OPTIMAL = 1
EXIT_BAD_INPUT = 2
#: 128 + SIGINT, what a shell reports for a process ended by Ctrl-C
EXIT_INTERRUPTED = 130
#: 128 + SIGPIPE, what a shell reports for a process ended by a closed pipe
EXIT_BROKEN_PIPE = 141

DESCRIPTION = (
    "ankle-compliance: power-efficient ankle balance controllers (J2 solves, regulator "
    "fits, closed-loop simulations, stability certificates)"
)
EPILOG = """\
exit codes (every command):
  0    done: every solve optimal, every expectation held (simulate: the run reached its
       end, whether or not the robot tipped; certify: "not certified" is an answer too)
  1    an answer that is not an optimum: an impact beyond the capture bound of the torque
       limits ("unrecoverable" in 'solve' and 'run', "not capturable" in 'simulate'), a
       solver or integrator failure, a failed expectation
  2    bad input: one line on stderr naming the argument, the value and what is allowed
  130  interrupted (Ctrl-C; a solve in progress finishes first, a second Ctrl-C ends
       at once)

'ankle COMMAND --help' describes a command."""

# argparse takes "-inf", "-1e-3" or "-nan" for option names (its own pattern knows only "-1"
# and "-.5"); every option value may be a negative number, so accept them all as values and let
# the commands reject them with the argument's name.
_NEGATIVE_NUMBER = re.compile(
    r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE
)


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are a single line (no usage dump) and exit code 2."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {' '.join(message.split())}\n")


def project_version() -> str:
    """``ankle-compliance X.Y.Z``, plus the git commit when the package runs from a git checkout.

    The checkout is the directory that holds the ``experiments`` package being run (not the
    working directory), and only if it is the top of its own git work tree, so that an installed
    copy inside somebody else's repository does not report that repository's commit.
    """
    from importlib.metadata import PackageNotFoundError, version

    try:
        text = f"ankle-compliance {version('ankle-compliance')}"
    except PackageNotFoundError:
        text = "ankle-compliance (version unknown: not installed)"
    root = _package_root()
    state = _git_commit(root, short=True)
    if state is None:
        return text
    commit, dirty = state
    return f"{text} (git {commit}{' with uncommitted changes' if dirty else ''}, {root})"


def _package_root() -> Path:
    return Path(__file__).resolve().parent.parent


def package_commit() -> tuple[str, bool] | None:
    """The git commit (full hash) of the checkout this package runs from, and whether tracked
    files have uncommitted changes; ``None`` outside a checkout.

    As in :func:`project_version`: the checkout is the directory holding the ``experiments``
    package, and only if it is the top of its own git work tree.
    """
    return _git_commit(_package_root(), short=False)


def _git_commit(root: Path, short: bool) -> tuple[str, bool] | None:
    if not (root / ".git").exists():
        return None
    env = {k: v for k, v in os.environ.items() if not k.startswith("GIT_")}

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(root), *args],
            capture_output=True,
            text=True,
            check=True,
            timeout=5,
            env=env,
        ).stdout.strip()

    try:
        if Path(git("rev-parse", "--show-toplevel")).resolve() != root:
            return None
        commit = git("rev-parse", "--short=12" if short else "--verify", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    return commit, bool(dirty)


class _Version(argparse.Action):
    """``--version``, computed only when asked for (it may run git)."""

    def __init__(
        self,
        option_strings,
        dest=argparse.SUPPRESS,
        default=argparse.SUPPRESS,
        help="print the version (and git commit) and exit",
    ):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(project_version())
        parser.exit()


def build_parser(command: str | None = "*") -> argparse.ArgumentParser:
    """The ``ankle`` parser.

    Parameters
    ----------
    command : str or None
        The sub-command whose full parser is built (its module is imported); the others are
        listed by their one-line summary only. ``"*"`` (default) builds every sub-command,
        ``None`` none.
    """
    parser = _Parser(
        prog="ankle",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        if command in ("*", name) or name not in SUMMARIES:
            importlib.import_module(f"experiments.commands.{name}").register(sub)
        else:
            sub.add_parser(name, help=SUMMARIES[name], add_help=False)
    return parser


def _command_of(argv: Sequence[str]) -> str | None:
    """The sub-command named in ``argv``: the first word that is not an option (``ankle`` itself
    has no option that takes a value)."""
    for word in argv:
        if word == "--":
            continue
        if not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def _stray_option(argv: Sequence[str]) -> str | None:
    """An option given before any command (``ankle --gamma 1``), else ``None``."""
    for word in argv:
        if not word.startswith("-"):
            return None
        if word.split("=", 1)[0] not in ("-h", "--help", "--version"):
            return word
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ankle`` console script; returns the exit code."""
    script = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    command = _command_of(argv)
    # Every matrix of the toolkit is small (2x2 to a sparse NLP of a few thousand unknowns):
    # BLAS threads gain nothing there and spin against the run's other processes (its pool
    # workers, its figure helper). Read when numpy loads, which is after this; a value the
    # user set is kept.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    try:
        return _main(argv, command)
    finally:
        if script:
            # The answer is out: a Ctrl-C during interpreter shutdown (worker pools, atexit)
            # must not turn a finished command into a killed one.
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def _main(argv: list[str], command: str | None) -> int:
    try:
        try:
            parser = build_parser(command)
            if not argv:
                parser.print_usage(sys.stderr)
                print("ankle: error: give a COMMAND ('ankle --help' lists them)", file=sys.stderr)
                return EXIT_BAD_INPUT
            stray = _stray_option(argv)
            if stray:
                parser.error(
                    f"unknown option {stray}: options of a command go after it, "
                    "e.g. 'ankle solve --gamma 300 --qdot0 0.9'"
                )
            args = parser.parse_args(argv)
            with _Interrupts(command):
                code = int(args.func(args) or 0)
            sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
            return code
        except ValueError as exc:
            # Invalid values that argparse cannot see (gamma < 0, delta <= -1, ...).
            print(f"ankle {command}: error: {' '.join(str(exc).split())}", file=sys.stderr)
            return EXIT_BAD_INPUT
        except KeyboardInterrupt as exc:
            detail = " ".join(" ".join(map(str, exc.args)).split())
            print(
                f"ankle{' ' + command if command else ''}: interrupted"
                + (f": {detail}" if detail else ""),
                file=sys.stderr,
            )
            return EXIT_INTERRUPTED
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_BROKEN_PIPE


class _Interrupts:
    """Ctrl-C raises ``KeyboardInterrupt`` in Python code only, never inside a CasADi call.

    IPOPT, run by CasADi, checks for signals between iterations, turns a ``KeyboardInterrupt``
    into a warning on stderr and returns "NonIpopt_Exception_Thrown": a solve that looks failed
    and a command that goes on. So a Ctrl-C that arrives while CasADi is running is held back,
    and raised by a short timer as soon as Python code runs again (the current NLP finishes
    first; its iterations are bounded by ``max_iter``). A second Ctrl-C in the meantime ends
    the process at once (killed by SIGINT, which a shell reports as 130).

    Python's own SIGINT handler runs only between bytecodes: during a long CasADi call that never
    checks for signals (building a large NLP), every Ctrl-C is merely counted at the C level and
    two of them reach Python as one. A watcher thread therefore reads the signals from a wakeup
    file descriptor as they arrive; a second Ctrl-C that Python has not handled within
    ``GRACE_S`` ends the process with the usual line and 130.
    """

    PERIOD_S = 0.05
    GRACE_S = 0.3

    def __init__(self, command: str | None = None) -> None:
        self.command = command
        self.pending = False
        self.active = False
        self.received = 0  # SIGINTs seen by the watcher
        self.handled = 0  # of those, how many the Python handler has seen
        self._wake: tuple[int, int] | None = None

    def __enter__(self) -> _Interrupts:
        self.active = threading.current_thread() is threading.main_thread() and hasattr(
            signal, "setitimer"
        )
        if self.active:
            self._old_int = signal.signal(signal.SIGINT, self._on_sigint)
            self._old_alarm = signal.signal(signal.SIGALRM, self._on_alarm)
            self._start_watcher()
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self.active:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, self._old_alarm)
            signal.signal(signal.SIGINT, self._old_int)
            self._stop_watcher()
        if self.pending and exc_type is None:
            self.pending = False
            raise KeyboardInterrupt
        return False

    @staticmethod
    def _in_casadi(frame) -> bool:
        """Whether the innermost Python frame is CasADi's wrapper calling into its C++ code.

        Frames of these handlers are skipped: a SIGALRM can be handled at the first bytecode
        of a handler that CasADi itself called (through ``PyErr_CheckSignals``), and an
        exception raised there would reach IPOPT, which swallows it.
        """
        while frame is not None and frame.f_code in _HANDLER_CODES:
            frame = frame.f_back
        mod = sys.modules.get("casadi")
        if frame is None or mod is None or not getattr(mod, "__file__", None):
            return False
        return frame.f_code.co_filename.startswith(os.path.dirname(mod.__file__))

    def _start_watcher(self) -> None:
        r, w = os.pipe()
        os.set_blocking(w, False)
        try:
            self._old_wake = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        except ValueError:  # not the main thread of the main interpreter
            os.close(r)
            os.close(w)
            return
        self._wake = (r, w)
        self._watcher = threading.Thread(target=self._watch, args=(r,), daemon=True)
        self._watcher.start()

    def _stop_watcher(self) -> None:
        if self._wake is None:
            return
        r, w = self._wake
        signal.set_wakeup_fd(self._old_wake)
        os.write(w, bytes([_WATCH_STOP]))
        self._watcher.join(timeout=1.0)
        os.close(w)
        os.close(r)
        self._wake = None

    def _watch(self, fd: int) -> None:
        """Count the SIGINTs as they arrive; end the process on an unhandled second one."""
        while True:
            data = os.read(fd, 256)
            if not data or _WATCH_STOP in data:
                return
            self.received += data.count(bytes([signal.SIGINT]))
            sweep = sys.modules.get("experiments.sweep")
            if self.received - self.handled < 2 or getattr(sweep, "_ACTIVE_INTERRUPT", None):
                continue  # one Ctrl-C, or a sweep, which holds and commits on its own
            deadline = time.monotonic() + self.GRACE_S
            while time.monotonic() < deadline and self.received - self.handled >= 2:
                time.sleep(0.01)
            if self.received - self.handled >= 2:
                name = f"ankle {self.command}" if self.command else "ankle"
                try:
                    print(f"{name}: interrupted", file=sys.stderr, flush=True)
                finally:
                    os._exit(EXIT_INTERRUPTED)

    def _on_sigint(self, signum, frame) -> None:
        self.handled = self.received  # every SIGINT the watcher has counted so far
        if self._in_casadi(frame):
            self.pending = True
            # A second Ctrl-C must work even where CasADi holds the interpreter without
            # checking for signals (building an NLP can take minutes): the operating system's
            # default action ends the process then (a shell reports 130).
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            signal.setitimer(signal.ITIMER_REAL, self.PERIOD_S, self.PERIOD_S)
            return
        raise KeyboardInterrupt

    def _on_alarm(self, signum, frame) -> None:
        if not self.pending or self._in_casadi(frame):
            return
        self.pending = False
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGINT, self._on_sigint)
        raise KeyboardInterrupt


#: byte written to the watcher's pipe to end it (signal numbers are below 65)
_WATCH_STOP = 0xFF

_HANDLER_CODES = frozenset(
    f.__code__ for f in (_Interrupts._on_sigint, _Interrupts._on_alarm, _Interrupts._in_casadi)
)


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout without a file descriptor (captured)
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
