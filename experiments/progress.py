"""Progress of the long phases of the ``ankle`` commands, on stderr (import-light: no NumPy).

The computing functions take an ``on_progress`` callable and call it as
``on_progress(phase, done, total)``: with ``done = 0`` when a phase starts and after each item
(a fit, a gain set, a MuJoCo job, a figure). The default, :func:`no_progress`, does nothing, so a
library call is silent. :class:`Console` is what the command line passes:

- on a terminal, a transient bar per phase with its count (``certificates fitted 3/8``);
- on a pipe, a file or in CI (stderr is not a terminal), no bar: only the one line per phase
  with its elapsed time that the commands log;
- with ``--quiet``, nothing at all (errors and warnings still reach stderr).

The environment variable ``ANKLE_PROGRESS`` overrides the terminal check: ``1`` draws the bars
whatever stderr is, ``0`` never draws them.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import IO, Any, TypeVar

__all__ = ["ENV_VAR", "Console", "OnProgress", "bars_enabled", "counted", "no_progress"]

#: environment variable that forces the bars on (``1``) or off (``0``)
ENV_VAR = "ANKLE_PROGRESS"

#: ``on_progress(phase, done, total)``
OnProgress = Callable[[str, int, int], None]

T = TypeVar("T")

_ON = ("1", "true", "yes", "on")
_OFF = ("0", "false", "no", "off")


def no_progress(phase: str, done: int, total: int) -> None:
    """The default ``on_progress``: report nothing."""


def counted(items: Iterable[T], phase: str, on_progress: OnProgress) -> Iterator[T]:
    """Yield ``items``, reporting ``on_progress(phase, done, total)`` before the first and
    after each one.

    Examples
    --------
    >>> seen = []
    >>> [x * x for x in counted([1, 2], "squares", lambda *a: seen.append(a))]
    [1, 4]
    >>> seen
    [('squares', 0, 2), ('squares', 1, 2), ('squares', 2, 2)]
    """
    items = list(items)
    for i, item in enumerate(items):
        on_progress(phase, i, len(items))
        yield item
    on_progress(phase, len(items), len(items))


def bars_enabled(stream: IO[str] | None = None) -> bool:
    """Whether progress bars are drawn on ``stream`` (default ``sys.stderr``).

    ``ANKLE_PROGRESS=1`` or ``0`` decides; otherwise bars are drawn when the stream is a
    terminal and the ``CI`` variable is unset (a CI log keeps every redraw).

    Raises
    ------
    ValueError
        If ``ANKLE_PROGRESS`` is set to anything else than 1/0 (true/false, yes/no, on/off).
    """
    value = os.environ.get(ENV_VAR, "").strip().lower()
    if value in _ON:
        return True
    if value in _OFF:
        return False
    if value:
        raise ValueError(
            f"{ENV_VAR} must be 1 (draw progress bars) or 0 (never), got {os.environ[ENV_VAR]!r}"
        )
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    return bool(isatty is not None and isatty()) and not os.environ.get("CI")


class Console:
    """Phase lines and progress bars of one command on stderr.

    Call the instance as ``on_progress``; pass :meth:`log` as the ``log`` of the pipeline
    functions. A bar is drawn only while its phase runs (it is cleared when the phase ends or a
    line is logged), so a terminal keeps only the phase lines.

    Parameters
    ----------
    quiet : bool
        Neither bars nor lines.
    bars : bool, optional
        Draw bars; default :func:`bars_enabled` of ``stream``.
    stream : file, optional
        Default ``sys.stderr`` (looked up at each write, so that a redirection applies).

    Examples
    --------
    >>> import io
    >>> out = io.StringIO()
    >>> with Console(stream=out) as console:
    ...     for i in range(3):
    ...         console("fits", i, 3)
    ...     console.log("fits: 3/3 ok (0.1 s)")
    >>> out.getvalue()
    'fits: 3/3 ok (0.1 s)\\n'
    """

    def __init__(
        self, *, quiet: bool = False, bars: bool | None = None, stream: IO[str] | None = None
    ) -> None:
        self.quiet = bool(quiet)
        self._stream = stream
        self.bars = False if self.quiet else (bars_enabled(stream) if bars is None else bars)
        self._bar: Any = None
        self._phase: str | None = None

    @property
    def stream(self) -> IO[str]:
        return sys.stderr if self._stream is None else self._stream

    def log(self, msg: str) -> None:
        """Write one line (nothing if quiet), after clearing the bar of the running phase."""
        if self.quiet:
            return
        self.close()
        print(msg, file=self.stream, flush=True)

    def __call__(self, phase: str, done: int, total: int) -> None:
        if not self.bars or total <= 0:
            return
        if self._bar is None or phase != self._phase:
            from tqdm import tqdm

            self.close()
            self._phase = phase
            self._bar = tqdm(
                total=total,
                desc=phase,
                file=self.stream,
                leave=False,
                dynamic_ncols=True,
                mininterval=0.1,
                bar_format="{desc} {n_fmt}/{total_fmt} |{bar}| {elapsed}<{remaining}",
            )
        bar = self._bar
        if total != bar.total:
            bar.total = total
        bar.update(done - bar.n)
        if done >= total:
            self.close()

    def close(self) -> None:
        """Clear the bar of the running phase, if any."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
            self._phase = None

    def __enter__(self) -> Console:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
