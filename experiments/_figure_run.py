"""Figures drawn by this process together with one forked helper process.

Importing this module loads no matplotlib: :class:`FigureRun` can fork its helper at the start
of a run, and the helper imports matplotlib and the figures (:mod:`experiments.figures`)
while this process sweeps. Each figure is drawn by :func:`experiments.figures._draw`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from experiments._helper import _picklable, exit_with_parent
from experiments.progress import OnProgress, no_progress

if TYPE_CHECKING:
    from experiments.store import RunStore

__all__ = ["CASES_ONLY", "FIGURE_NAMES", "FigureOutcome", "FigureRun"]

_LOG = logging.getLogger("experiments.figures")

#: the figures of :mod:`experiments.figures` (the keys of its ``FIGURE_FUNCTIONS``)
FIGURE_NAMES = ("fig3", "fig4", "fig5", "fig6", "fig7", "fig8", "fig9", "fig10", "fig11")
#: the figures drawn from the sweep's cases alone (no fits, closed loop or Fig. 3 data)
CASES_ONLY = frozenset({"fig4", "fig5", "fig6", "fig7"})

Log = Callable[[str], None]


@dataclass(frozen=True)
class FigureOutcome:
    """What :func:`make_figures` did with one figure.

    Attributes
    ----------
    name : str
        ``"fig3"`` … ``"fig11"``.
    paths : tuple of Path
        The PNG and the PDF written (empty if skipped).
    skipped : str or None
        Why the figure was not drawn (``None`` if it was).
    """

    name: str
    paths: tuple[Path, ...] = ()
    skipped: str | None = None

    @property
    def written(self) -> bool:
        return self.skipped is None


def _check_names(store: RunStore, names: Iterable[str] | None) -> list[str]:
    names = list(store.config.figures if names is None else names)
    unknown = [n for n in names if n not in FIGURE_NAMES]
    if unknown:
        raise ValueError(f"unknown figure name(s) {unknown}; allowed: {list(FIGURE_NAMES)}")
    return names


def _can_fork() -> bool:
    import multiprocessing

    return "fork" in multiprocessing.get_all_start_methods()


def _draw(store: RunStore, name: str, log: Log) -> FigureOutcome:
    from experiments.figures import _draw

    return _draw(store, name, log)


def _warm() -> None:
    """Import the figures and draw a small one to PNG and PDF, once: matplotlib, its fonts,
    the PDF backend and its font subsetter are loaded before the first figure."""
    import io

    from experiments.figures import _new_figure

    fig = _new_figure((2.0, 1.5))
    ax = fig.add_subplot()
    ax.plot([0.0, 1.0], [0.0, 1.0], label="γ q̇0 −1")
    ax.set_xlabel("time [s]")
    ax.legend()
    for fmt in ("png", "pdf"):
        fig.savefig(io.BytesIO(), format=fmt, dpi=72)


class FigureRun:
    """Figures drawn by this process together with one forked helper process.

    :meth:`start` forks the helper, which starts drawing at once (while this process does
    other work, e.g. the rest of the analysis); :meth:`finish` joins in and returns the
    outcomes. Each process takes the next figure not yet taken, so the two share the work
    whatever each figure costs. The helper sends each outcome, its notes and its warnings
    back as it finishes; an exception raised while drawing is raised again here, with the
    figure's name in a note. Without ``fork`` (or with ``parallel=False``, or one figure)
    everything is drawn by :meth:`finish` in this process.

    :meth:`fork` forks the helper earlier, before the data is in the store: it imports and
    warms matplotlib, then waits; after :meth:`cases_ready` it draws the figures of the
    sweep's cases alone (:data:`CASES_ONLY`, taken first), after :meth:`start` the rest. An
    early helper reads the run directory through a store of its own
    (:meth:`RunStore.open`), opened once the cases are committed.

    Parameters
    ----------
    store : RunStore
        The run directory; everything the figures read must be in it before :meth:`start`.
    names : iterable of str, optional
        Figures to draw; default ``store.config.figures``.
    log : callable, optional
        Receives one line per skipped figure or missing curve (default: the logger of
        :mod:`experiments.figures`).
    parallel : bool
        Fork the helper process.

    Raises
    ------
    ValueError
        If a name is not one of ``fig3`` … ``fig11``.
    """

    def __init__(
        self,
        store: RunStore,
        names: Iterable[str] | None = None,
        *,
        log: Log | None = None,
        parallel: bool = True,
    ) -> None:
        import multiprocessing

        self.store = store
        self.names = _check_names(store, names)
        self.log = log or _LOG.warning
        self._parallel = parallel and len(self.names) > 1 and _can_fork()
        ctx = multiprocessing.get_context("fork" if self._parallel else None)
        # the order of drawing: the sweep's figures first, which an early helper can draw
        # while the analysis computes what the others show
        self._order = sorted(self.names, key=lambda n: n not in CASES_ONLY)
        self._next = ctx.Value("i", 0)
        #: set when the cases are committed, and when everything the figures read is written
        self._ready = (ctx.Event(), ctx.Event())
        self._ctx = ctx
        self._early = False
        self._proc = None
        self._conn = None
        self._outcomes: dict[str, FigureOutcome] = {}
        self._helper_done = False
        self._helper_name: str | None = None

    def _take(self) -> str | None:
        with self._next.get_lock():
            i = self._next.value
            if i >= len(self._order):
                return None
            self._next.value = i + 1
        return self._order[i]

    def fork(self) -> FigureRun:
        """Fork the helper now, before the figures' data is in the store (nothing happens
        without ``fork``); it draws once :meth:`cases_ready` and :meth:`start` say so.
        Returns ``self``."""
        if self._parallel and self._proc is None:
            self._early = True
            self._spawn()
        return self

    def cases_ready(self) -> None:
        """The sweep's cases are committed: the helper may draw :data:`CASES_ONLY`."""
        self._ready[0].set()

    def start(self) -> FigureRun:
        """Everything the figures read is in the store: fork the helper, or let the early
        one draw every figure (nothing happens without ``fork``); returns ``self``."""
        for ready in self._ready:
            ready.set()
        if self._parallel and self._proc is None:
            self._spawn()
        return self

    def _spawn(self) -> None:
        recv, send = self._ctx.Pipe(duplex=False)
        self._proc = self._ctx.Process(
            target=self._helper, args=(send,), name="ankle-figures", daemon=True
        )
        self._proc.start()
        send.close()
        self._conn = recv

    def _helper(self, conn) -> None:
        """The helper process: draw figures until none is left, sending each outcome."""
        import signal
        import traceback
        import warnings

        # Ctrl-C is the parent's to handle: it ends this process when it stops the run
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        exit_with_parent()
        try:
            if self._early:
                try:
                    _warm()
                except Exception:  # only a head start: a real fault shows in the first figure
                    _LOG.debug("warming the figure helper failed", exc_info=True)
            store = None
            while (name := self._take()) is not None:
                self._ready[0 if name in CASES_ONLY else 1].wait()
                conn.send(("drawing", name))
                notes: list[str] = []
                with warnings.catch_warnings(record=True) as caught:
                    try:
                        if store is None:  # its errors are this figure's, with its name
                            store = self._own_store() if self._early else self.store
                        outcome = _draw(store, name, notes.append)
                    except BaseException as exc:  # sent to the parent, which raises it
                        conn.send(("error", name, _picklable(exc), traceback.format_exc(), notes))
                        return
                found = [(str(w.message), w.category) for w in caught]
                conn.send(("ok", name, outcome, notes, found))
            conn.send(("done",))
        finally:
            conn.close()

    def _own_store(self) -> RunStore:
        # the store forked with this process may hold what it read before the sweep
        from experiments.store import RunStore

        return RunStore.open(self.store.root)

    def _receive(self, block: bool) -> None:
        """Handle the helper's messages (all that are waiting; with ``block``, to its end)."""
        import warnings

        while self._conn is not None and not self._helper_done:
            if not block and not self._conn.poll():
                return
            try:
                msg = self._conn.recv()
            except EOFError:
                code = self._proc.exitcode if self._proc is not None else None
                self._helper_done = True
                raise RuntimeError(
                    f"the figure helper process ended (exit code {code}) while drawing "
                    f"{self._helper_name}"
                ) from None
            if msg[0] == "drawing":
                self._helper_name = msg[1]
            elif msg[0] == "done":
                self._helper_done = True
            elif msg[0] == "ok":
                _, name, outcome, notes, found = msg
                for line in notes:
                    self.log(line)
                for text, category in found:
                    warnings.warn(text, category, stacklevel=3)
                self._outcomes[name] = outcome
            else:
                _, name, exc, tb, notes = msg
                for line in notes:
                    self.log(line)
                self._helper_done = True
                exc.add_note(f"while drawing {name} (in the figure helper process):\n{tb}")
                raise exc

    def finish(self, on_progress: OnProgress = no_progress) -> dict[str, FigureOutcome]:
        """Draw the figures left, wait for the helper, and return the outcomes.

        ``on_progress("figures", done, total)`` counts the figures written by either process.

        Returns
        -------
        dict
            Name -> :class:`FigureOutcome`, for every requested figure, in the requested order.
        """
        total = len(self.names)
        try:
            self.draw(on_progress)
            self._receive(block=True)
            on_progress("figures", len(self._outcomes), total)
        finally:
            self.cancel()
        return {n: self._outcomes[n] for n in self.names}

    def draw(self, on_progress: OnProgress = no_progress) -> None:
        """Draw figures in this process until none is left to take, without waiting for the
        helper (which may still be drawing its last one); :meth:`finish` collects them all.

        Everything the figures read must be in the store.
        ``on_progress("figures", done, total)`` as in :meth:`finish`. An exception raised
        while drawing ends the helper too.
        """
        total = len(self.names)
        for ready in self._ready:  # an early helper draws every figure from now on too
            ready.set()
        try:
            on_progress("figures", len(self._outcomes), total)
            while (name := self._take()) is not None:
                try:
                    self._outcomes[name] = _draw(self.store, name, self.log)
                except Exception as exc:
                    exc.add_note(f"while drawing {name}")
                    raise
                self._receive(block=False)
                on_progress("figures", len(self._outcomes), total)
        except BaseException:
            self.cancel()
            raise

    def cancel(self) -> None:
        """End the helper process (if running) and release its pipe."""
        if self._proc is not None:
            if self._proc.is_alive() and not self._helper_done:
                self._proc.terminate()
            self._proc.join()
            self._proc = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None
