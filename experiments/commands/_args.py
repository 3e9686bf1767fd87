"""Argument types and range checks shared by the ``ankle`` commands (import-light: no NumPy).

A value the solvers cannot answer for is refused before anything is built, with one line that
names the option, the value and the allowed range. The bounds are where the numerics stop being
trustworthy or a run stops being finite, far outside the physics of the paper (Table I, impacts
of |qdot0| < 1 rad/s, gamma up to 700, horizons of a few seconds).
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from experiments.progress import Console

#: largest power weight: beyond ~1e6 the direct solve no longer passes its own quality gates
#: at Table I (0..700 in the paper)
GAMMA_MAX = 1e6
#: smallest impact: J2 scales the cost by the LQR cost ~ qdot0², which at 1e-9 rad/s is ~1e-21
#: and IPOPT's absolute tolerances no longer resolve the problem
QDOT0_MIN = 1e-6
#: largest impact, about 7 times the forward capture bound of Table I (1.48 rad/s): the pendulum
#: model itself means nothing there, and the quality gates of the direct solve start failing
QDOT0_MAX = 10.0
#: the horizon of a direct solve [s]: the mesh is graded for transients of a few seconds; the
#: solutions fail their quality gates from ~100 s on, and IPOPT stops converging near 500 s
SOLVE_HORIZON = (0.1, 50.0)
#: collocation intervals of one solve from the command line (the NLP grows linearly)
INTERVALS_MAX = 2000
#: length of a closed-loop simulation [s] (sampled at 1 kHz: 10^6 output points at most)
SIM_HORIZON_MAX = 1000.0
#: integration segments a simulation may need (noise samples, delay steps): beyond this a run
#: takes hours
SEGMENTS_MAX = 200_000
#: gains of (14): |K| [N·m/rad] and |D| [N·m·s/rad]; Table II is ~100 and ~10, and beyond this
#: the closed loop is too stiff for the explicit integrator to finish
GAIN_MAX = 1e5
#: external force of a pulse [N], ~500 times the body weight of Table I
FORCE_MAX = 1e5


def real(text: str) -> float:
    """An argparse ``type``: any real number, including ``inf``, ``-inf`` and ``nan`` (the range
    is checked by :func:`bounded` so that the message names the option)."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def integer(text: str) -> int:
    """An argparse ``type``: a whole number (``1e3`` accepted if it is integral)."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not value.is_integer():
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}")
    return int(value)


def _num(x: float) -> str:
    return f"{x:g}"


def bounded(
    option: str,
    value: float,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    unit: str = "",
    why: str = "",
) -> float:
    """Return ``value`` if it is finite and in the range, else raise ``ValueError`` naming
    ``option`` (``--gamma``), the range and the value."""
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {_num(lo)}")
    if hi is not None:
        parts.append(f"<= {_num(hi)}")
    ok = (
        math.isfinite(value)
        and (lo is None or (value > lo if lo_open else value >= lo))
        and (hi is None or value <= hi)
    )
    if not ok:
        allowed = " and ".join(parts) if parts else "finite"
        raise ValueError(
            f"{option} must be {allowed}{' ' + unit if unit else ''}"
            f"{f' ({why})' if why else ''}, got {_num(value)}"
        )
    return float(value)


def magnitude(
    option: str, value: float, lo: float, hi: float, *, unit: str = "", why: str = ""
) -> float:
    """Return ``value`` if ``lo <= |value| <= hi``, else raise ``ValueError`` naming ``option``."""
    if not (math.isfinite(value) and lo <= abs(value) <= hi):
        raise ValueError(
            f"{option} must satisfy {_num(lo)} <= |{option.lstrip('-')}| <= "
            f"{_num(hi)}{' ' + unit if unit else ''}{f' ({why})' if why else ''}, "
            f"got {_num(value)}"
        )
    return float(value)


def check_gamma(value: float) -> float:
    return bounded(
        "--gamma", value, 0.0, GAMMA_MAX, why="the power weight of J2; the paper uses 0 to 700"
    )


def check_delta(value: float) -> float:
    return bounded(
        "--delta",
        value,
        -1.0,
        1e6,
        lo_open=True,
        why="eq. 4 has no stabilising solution for delta <= -1",
    )


def check_qdot0(value: float, *, zero_ok: bool = False) -> float:
    """An impact [rad/s]: nonzero (its sign defines the phases of (14)) unless ``zero_ok``."""
    if zero_ok and value == 0.0:
        return 0.0
    if value == 0.0:
        raise ValueError("--qdot0 must be nonzero: its sign defines the phases of (14)")
    return magnitude(
        "--qdot0",
        value,
        QDOT0_MIN,
        QDOT0_MAX,
        unit="rad/s",
        why="the forward capture bound of Table I is 1.48 rad/s",
    )


# -- verbosity ---------------------------------------------------------------------------------
def add_quiet(parser: argparse.ArgumentParser, answer: str) -> argparse.Action:
    """Add ``--quiet`` to a long command: no progress bars and no phase lines on stderr, and
    stdout only ``answer`` (errors and warnings still go to stderr)."""
    return parser.add_argument(
        "--quiet",
        action="store_true",
        help=f"no progress bars and no phase lines; stdout is only {answer} (errors and "
        "warnings still go to stderr)",
    )


def console(args: argparse.Namespace) -> Console:
    """The :class:`experiments.progress.Console` of a command's ``--quiet``.

    Raises
    ------
    ValueError
        If ``ANKLE_PROGRESS`` is set to something else than 1 or 0.
    """
    from experiments.progress import Console

    return Console(quiet=getattr(args, "quiet", False))


# -- output files ------------------------------------------------------------------------------
def output_path(option: str, text: str | None, suffixes: tuple[str, ...]) -> Path | None:
    """Check, before any work is done, that ``text`` names a new or regular file with one of
    ``suffixes`` in an existing, writable directory; ``None`` passes through.

    Raises
    ------
    ValueError
        Naming ``option``, the path and what is wrong with it.
    """
    if text is None:
        return None
    allowed = ", ".join(suffixes)
    if not text.strip():
        raise ValueError(f"{option} must name a file ending in {allowed}, got {text!r}")
    if text.endswith(("/", os.sep)):  # Path() would drop the slash and take it for a file
        raise ValueError(f"{option} {text!r} names a directory, not a file")
    path = Path(text)
    parent = path.parent
    try:
        if path.exists() and not path.is_file():
            raise ValueError(f"{option} {text!r} exists and is not a regular file")
        if path.suffix.lower() not in suffixes:
            raise ValueError(f"{option} must end in {allowed}, got {text!r}")
        if not parent.is_dir():
            raise ValueError(f"{option} {text!r}: directory {str(parent)!r} does not exist")
        name_max = os.pathconf(parent, "PC_NAME_MAX")
    except OSError as exc:  # a component too long, a loop of links, ...
        raise ValueError(f"{option} {text!r}: {exc.strerror}") from None
    if len(os.fsencode(path.name)) > name_max:
        raise ValueError(f"{option} {text!r}: file name too long (more than {name_max} bytes)")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ValueError(f"{option} {text!r}: not writable")
    return path


def write_atomically(path: Path, write, *, binary: bool = True) -> None:
    """Write ``path`` through ``write(file)`` into a temporary file of the same directory, then
    rename it: an error or Ctrl-C leaves no partial file behind."""
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        text = {} if binary else {"encoding": "utf-8", "newline": ""}
        with os.fdopen(fd, "wb" if binary else "w", **text) as f:
            write(f)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
