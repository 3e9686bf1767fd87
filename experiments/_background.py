"""One helper process for the independent parts of ``ankle run`` (analysis and figures).

After the fits, the recoverable-impact table does not depend on the certificates, the closed
loop or the switching study, and half of the figures do not depend on the other half: on a
machine with two cores, the helper process computes one while this process computes the other.
The numbers and files are the same as in one process (each part is a pure function of the store
and the config); only the wall time changes.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

__all__ = ["Background"]


def _ignore_sigint() -> None:
    # Ctrl-C is the driver's to handle; it stops this process on its way out
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class Background:
    """A single helper process, started on first use; without ``enabled``, :meth:`submit`
    runs the function at once in this process.

    Use as a context manager: on exit the helper is shut down, and terminated at once if the
    block raised (Ctrl-C, an error).
    """

    def __init__(self, enabled: bool):
        self.enabled = bool(enabled) and (os.cpu_count() or 1) > 1
        self._pool: ProcessPoolExecutor | None = None

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """``fn(*args)`` in the helper process (``fn`` a module-level function, the arguments
        and the result picklable), or here and now when not enabled."""
        if not self.enabled:
            fut: Future = Future()
            try:
                fut.set_result(fn(*args))
            except Exception as exc:
                fut.set_exception(exc)
            return fut
        if self._pool is None:
            # forkserver, as the sweep's workers: no inherited threads or CasADi state
            self._pool = ProcessPoolExecutor(
                max_workers=1, mp_context=get_context("forkserver"), initializer=_ignore_sigint
            )
        return self._pool.submit(fn, *args)

    def __enter__(self) -> Background:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if exc_type is None:
            pool.shutdown(wait=True)
            return
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.terminate()
        for p in procs:
            p.join(timeout=5)
