"""One forked helper process that runs calls for ``ankle run`` next to the main process.

Forked when the run starts, the helper imports the certificate stack (cvxpy, Clarabel)
while the main process sweeps, then certifies while the main process simulates: on a
2-core machine that work costs no wall time. :class:`Helper` sends each call (a picklable
function and its arguments) down a pipe and returns its result, or raises its exception
with a note; where ``fork`` is not available, or after the helper has died, the calls run in
this process, so the numbers never depend on it.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

__all__ = ["Helper", "warm_certificates"]

_LOG = logging.getLogger(__name__)


def warm_certificates() -> None:
    """Import what the certificates use (cvxpy, Clarabel, the LMIs and the dwell-time LMI)."""
    import stability._dwell
    import stability.certificate  # noqa: F401 - both imported for their side effect


def _picklable(exc: BaseException) -> BaseException:
    """``exc`` if it survives pickling (to cross to the parent), else a RuntimeError of it."""
    import pickle

    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def exit_with_parent(period: float = 0.2) -> None:
    """In a forked helper: end this process once the process that forked it is gone (killed,
    SIGKILL included), checked every ``period`` s.

    A helper blocked on its pipe or on an event would otherwise live on for good, with its
    imports' memory: the end of the pipe that should close with the parent may be held open
    by its sibling helper, which was forked after it and inherited it. The parent's pid is
    what does not depend on who holds which descriptor (an orphan is adopted by another).
    """
    # the pid recorded at the fork: the parent may already be gone when this runs
    started_by = multiprocessing.parent_process()
    parent = os.getppid() if started_by is None else started_by.pid

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(period)
        os._exit(1)

    threading.Thread(target=watch, name="ankle-parent-watch", daemon=True).start()


def _serve(conn, warm: Callable[[], None] | None) -> None:
    """The helper's loop: run each call received, send back its result or exception."""
    # Ctrl-C is the parent's to handle: it ends this process when it stops the run
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_with_parent()
    try:
        if warm is not None:
            warm()
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                return
            if msg is None:
                return
            fn, args = msg
            try:
                out = ("ok", fn(*args))
            except BaseException as exc:  # sent to the parent, which raises it
                out = ("error", _picklable(exc), traceback.format_exc())
            conn.send(out)
    finally:
        conn.close()


class Helper:
    """A forked process that runs calls in the order they are sent (see the module doc).

    Parameters
    ----------
    warm : callable, optional
        Run first in the helper (e.g. :func:`warm_certificates`), while this process goes on.
    """

    def __init__(self, warm: Callable[[], None] | None = None) -> None:
        self._proc = None
        self._conn = None
        self._pending: list[tuple[Callable, tuple]] = []
        if "fork" in multiprocessing.get_all_start_methods():
            ctx = multiprocessing.get_context("fork")
            mine, theirs = ctx.Pipe(duplex=True)
            self._proc = ctx.Process(
                target=_serve, args=(theirs, warm), name="ankle-helper", daemon=True
            )
            self._proc.start()
            theirs.close()
            self._conn = mine

    @property
    def alive(self) -> bool:
        return self._conn is not None

    def submit(self, fn: Callable, *args: Any) -> None:
        """Send ``fn(*args)`` to the helper (queued here if there is none)."""
        if self._conn is not None:
            try:
                self._conn.send((fn, args))
                self._pending.append((fn, args))
                return
            except (BrokenPipeError, OSError):
                self._lost()
        self._pending.append((fn, args))

    def result(self) -> Any:
        """The result of the oldest call submitted and not yet collected.

        Raises
        ------
        Exception
            What the call raised (with a note that it ran in the helper).
        """
        fn, args = self._pending.pop(0)
        if self._conn is None:
            return fn(*args)
        try:
            msg = self._conn.recv()
        except (EOFError, OSError):
            # the helper died (killed, out of memory): this call and the rest run here
            self._lost()
            return fn(*args)
        if msg[0] == "ok":
            return msg[1]
        _, exc, tb = msg
        exc.add_note(f"in {getattr(fn, '__name__', fn)} (run by the helper process):\n{tb}")
        raise exc

    def _lost(self) -> None:
        code = self._proc.exitcode if self._proc is not None else None
        _LOG.warning("the helper process ended (exit code %s); continuing in this one", code)
        self.close()

    def close(self) -> None:
        """End the helper (at once: a call still running is abandoned)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._proc is not None:
            if self._proc.is_alive():
                self._proc.terminate()
            self._proc.join()
            self._proc = None
