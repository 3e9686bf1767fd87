"""The sweep engine: cases ordered for continuation, run on a process pool or a Dask cluster.

The cases of a config are the product of its axes. Cases that differ only in γ form a *chain*
(same model, δ and q̇0), solved in increasing γ, each warm-started from the previous one: a chain
is the unit of work sent to a worker. A chain is deterministic — the same chain gives the same
numbers on any worker — so results do not depend on the executor, and a resumed run re-runs an
incomplete chain from its start and commits only the cases that are missing. A worker of the
process pool writes each case file into the run's cases directory under a temporary name as
soon as it is solved and sends its name and checksum to the driver (a Dask worker, maybe on
another machine, sends the file's bytes), in batches of what it solved within a few tens of
milliseconds; the driver commits the cases in groups of what arrived within a fraction of a
second (:meth:`RunStore.commit_many`: flushed, recorded, then named).

CasADi's MUMPS is not thread-safe, hence processes (from a ``forkserver``) and not threads.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import logging
import multiprocessing
import os
import queue
import signal
import sys
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any

import numpy as np
from tqdm import tqdm

from experiments.config import ExperimentConfig
from experiments.store import RunStore, StagedCase, encode_case, stage_case

__all__ = [
    "MAX_CASES",
    "Chain",
    "SimilarChain",
    "SweepError",
    "SweepInterrupted",
    "case_id",
    "check_address",
    "count_cases",
    "estimate_seconds",
    "plan",
    "run_chain",
    "run_sweep",
    "similarity_enabled",
    "usable_cpus",
    "worker_count",
]

logger = logging.getLogger(__name__)

#: samples of the dense trajectory stored with each case (for figures)
DENSE_SAMPLES = 2001


def _exact(x: float) -> str:
    """Shortest text that round-trips the float (so two different values never share an id)."""
    r = repr(float(x))
    return r[:-2] if r.endswith(".0") else r


def case_id(gamma: float, qdot0: float, delta: float, model: dict[str, float]) -> str:
    """A readable, unique id of a case (a hash of the model overrides, if any)."""
    base = f"g{_exact(gamma)}_v{'+' if qdot0 >= 0 else ''}{_exact(qdot0)}_d{_exact(delta)}"
    if model:
        blob = json.dumps(model, sort_keys=True).encode()
        base += "_m" + hashlib.sha1(blob).hexdigest()[:8]
    return base.replace(".", "p")


@dataclass(frozen=True)
class Chain:
    """Cases that share model, δ and q̇0, solved in increasing γ (continuation)."""

    model: tuple[tuple[str, float], ...]
    delta: float
    qdot0: float
    gammas: tuple[float, ...]
    ocp: tuple[tuple[str, Any], ...]

    @property
    def case_ids(self) -> list[str]:
        return [case_id(g, self.qdot0, self.delta, dict(self.model)) for g in self.gammas]

    def spec(self) -> dict:
        """A plain, picklable description for the worker."""
        return {
            "model": dict(self.model),
            "delta": self.delta,
            "qdot0": self.qdot0,
            "gammas": list(self.gammas),
            "ocp": dict(self.ocp),
        }


@dataclass(frozen=True)
class SimilarChain:
    """Cases of one model and δ answered by one continuation chain at a reference impact.

    Without box constraints and with the linear model, ``x -> r x`` maps the solution of
    ``(γ r², qdot_ref)`` exactly onto that of ``(γ, r qdot_ref)`` (see :mod:`ocp._similarity`):
    the chain solves the distinct ``γ r²`` at ``qdot_ref`` in increasing order, each
    warm-started from the previous one, and derives every case from its reference.
    """

    model: tuple[tuple[str, float], ...]
    delta: float
    qdot_ref: float
    #: ``(γ_ref, ((γ, qdot0), ...))`` in increasing ``γ_ref``
    targets: tuple[tuple[float, tuple[tuple[float, float], ...]], ...]
    ocp: tuple[tuple[str, Any], ...]

    @property
    def case_ids(self) -> list[str]:
        m = dict(self.model)
        return [case_id(g, v, self.delta, m) for _, cases in self.targets for g, v in cases]

    @property
    def solves(self) -> int:
        """Solves the chain needs (one per distinct reference γ)."""
        return len(self.targets)

    def spec(self) -> dict:
        """A plain, picklable description for the worker."""
        return {
            "kind": "similarity",
            "model": dict(self.model),
            "delta": self.delta,
            "qdot_ref": self.qdot_ref,
            "targets": [[g_ref, [list(c) for c in cases]] for g_ref, cases in self.targets],
            "ocp": dict(self.ocp),
        }


def similarity_enabled(config: ExperimentConfig) -> bool:
    """Whether the sweep of ``config`` derives cases by similarity: ``executor.similarity``
    and a problem for which the map is exact (linear model, no box)."""
    return bool(config.executor.similarity and not config.ocp.box and not config.ocp.nonlinear)


def _similar_chain(chains: list[Chain]) -> list[Chain | SimilarChain]:
    """The chains of one model and δ as one :class:`SimilarChain`, or unchanged when that
    would save no solve (:func:`ocp._similarity.similarity_targets` plans it)."""
    from ocp._similarity import reference_impact, similarity_targets

    qdot_ref = reference_impact(c.qdot0 for c in chains)
    targets = similarity_targets(((g, c.qdot0) for c in chains for g in c.gammas), qdot_ref)
    if len(targets) == sum(len(c.gammas) for c in chains):
        return list(chains)
    c0 = chains[0]
    return [SimilarChain(c0.model, c0.delta, qdot_ref, targets, c0.ocp)]


def plan(config: ExperimentConfig) -> list[Chain | SimilarChain]:
    """The chains of a config, longest first.

    With :func:`similarity_enabled`, the chains of one model and δ are merged into one
    :class:`SimilarChain`.
    """
    sw = config.sweep
    names = list(sw.model)
    model_grid = [
        dict(zip(names, vals, strict=True))
        for vals in itertools.product(*(sw.model[n] for n in names))
    ] or [{}]
    ocp = tuple(sorted(config.ocp.model_dump().items()))
    gammas = tuple(sorted(set(sw.gamma)))
    chains: list[Chain] = []
    for overrides in model_grid:
        model = dict(config.model)
        model.update(overrides)
        for delta in sw.delta:
            for qdot0 in sw.qdot0:
                chains.append(Chain(tuple(sorted(model.items())), delta, qdot0, gammas, ocp))
    ids = [i for c in chains for i in c.case_ids]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"the sweep has repeated cases {dup[:5]}: remove duplicate axis values")
    if not similarity_enabled(config):
        return chains
    groups: dict[tuple, list[Chain]] = {}
    for c in chains:
        groups.setdefault((c.model, c.delta), []).append(c)
    merged = [c for g in groups.values() for c in _similar_chain(g)]
    return sorted(merged, key=_solves, reverse=True)


def _solves(chain: Chain | SimilarChain) -> int:
    return chain.solves if isinstance(chain, SimilarChain) else len(chain.gammas)


# ---------------------------------------------------------------------------------------------
# Worker side
# ---------------------------------------------------------------------------------------------
_SOLVERS: dict[str, Any] = {}


def solver_for(model: dict, ocp: dict):
    """One parametric NLP per (model, method, constraints) per worker process."""
    key = json.dumps([model, ocp], sort_keys=True)
    if key not in _SOLVERS:
        from ocp import Collocation, DirectSolver, PendulumModel

        method = Collocation.from_settings(ocp)
        _SOLVERS[key] = DirectSolver(
            PendulumModel().with_params(**model), method, box=ocp["box"], nonlinear=ocp["nonlinear"]
        )
    return _SOLVERS[key]


def _dense(res) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, x, u)`` of ``res`` at :data:`DENSE_SAMPLES` times over its horizon."""
    td = np.linspace(0.0, res.horizon, DENSE_SAMPLES)
    xd, ud = res(td)
    return td, xd, ud


def _case_payload(
    res, cid: str, model: dict, dense: tuple[np.ndarray, ...] | None = None
) -> tuple[str, dict, dict[str, np.ndarray]]:
    """The row (table columns plus, under ``result``, the whole result's JSON part) and the
    arrays (the result's, plus a dense sampling for the figures: ``dense``, or
    :func:`_dense` of ``res``) of one case."""
    meta, arrays = res.to_payload()
    p, st = res.problem, res.stats
    row = {
        "case_id": cid,
        "gamma": p.gamma,
        "qdot0": p.qdot0,
        "delta": p.delta,
        "model": model,
        "status": res.status.value,
        "message": res.message,
        "cost": res.cost,
        "cost_cop": res.cost_terms.cop,
        "cost_com": res.cost_terms.com,
        "cost_power": res.cost_terms.power,
        "peak_torque": res.peak_torque,
        "peak_power": res.peak_power,
        "t_switch": res.t_switch,
        "iterations": st.iterations,
        "solve_time_s": st.solve_time_s,
        "check_time_s": st.check_time_s,
        "refinements": st.refinements,
        "mesh": st.mesh,
        "horizon": st.horizon,
        "gates": [
            {"name": g.name, "value": g.value, "tol": g.tol, "passed": g.passed} for g in res.gates
        ],
        "result": meta,
    }
    if res.t.size:
        td, xd, ud = _dense(res) if dense is None else dense
        arrays.update(t_dense=td, x_dense=xd, u_dense=ud)
    return cid, row, arrays


#: how IPOPT reports a stop requested by an interrupt (CasADi turns Ctrl-C into it)
_USER_STOP = "User_Requested_Stop"
#: true while this process is inside CasADi (building a solver or solving)
_IN_NATIVE = False


#: the Ctrl-C handler of a sweep running in this process, if any
_ACTIVE_INTERRUPT: Any = None


@contextlib.contextmanager
def _native() -> Iterator[None]:
    global _IN_NATIVE
    outer, _IN_NATIVE = _IN_NATIVE, True
    try:
        yield
    finally:
        _IN_NATIVE = outer
    if not outer and _ACTIVE_INTERRUPT is not None:
        _ACTIVE_INTERRUPT.check()  # a Ctrl-C held during the call takes effect now


def run_chain(spec: dict, skip: tuple[str, ...] = ()) -> Iterator[tuple[str, dict, dict]]:
    """Solve one chain, yielding each case as soon as it is solved (worker entry point).

    A failing case is recorded, not raised.

    Parameters
    ----------
    spec : dict
        :meth:`Chain.spec`.
    skip : tuple of str
        Case ids already committed: solved again for the warm start of the next γ (so the
        chain's numbers are the same as in an uninterrupted run) but not yielded.

    Yields
    ------
    tuple
        ``(case_id, row, arrays)`` of every case not in ``skip``, in increasing γ.
    """
    if spec.get("kind") == "similarity":
        yield from _run_similar_chain(spec, skip)
        return
    model, ocp, delta, qdot0 = spec["model"], spec["ocp"], spec["delta"], spec["qdot0"]
    prev = None
    try:
        with _native():
            solver = solver_for(model, ocp)
    except Exception as exc:  # a bad model in a sweep axis: every case of the chain fails
        msg = f"building the solver failed: {type(exc).__name__}: {exc}"
        for g in spec["gammas"]:
            cid = case_id(g, qdot0, delta, model)
            if cid not in skip:
                yield cid, _error_row(cid, g, qdot0, delta, model, msg), {}
        return
    for g in spec["gammas"]:
        cid = case_id(g, qdot0, delta, model)
        try:
            with _native():
                res = solver.solve(g, qdot0, delta, warm_start=prev)
        except Exception as exc:
            if cid not in skip:
                msg = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"
                yield cid, _error_row(cid, g, qdot0, delta, model, msg), {}
            continue
        if _USER_STOP in (res.message or ""):
            # IPOPT stopped by an interrupt that reached it: no answer, never a failed case
            raise KeyboardInterrupt
        if res.ok:
            prev = res
        if cid not in skip:
            yield _case_payload(res, cid, model)


def _run_similar_chain(spec: dict, skip: tuple[str, ...]) -> Iterator[tuple[str, dict, dict]]:
    """:func:`run_chain` of a :meth:`SimilarChain.spec`: solve each reference γ at the
    reference impact, derive its cases by the similarity map.

    A reference that is not optimal is not used: its cases are solved directly (warm-started
    from the last optimal reference), so the reduction never turns a case that a direct solve
    answers into a failure.
    """
    model, ocp, delta, qref = spec["model"], spec["ocp"], spec["delta"], spec["qdot_ref"]
    try:
        with _native():
            solver = solver_for(model, ocp)
    except Exception as exc:  # a bad model in a sweep axis: every case of the chain fails
        msg = f"building the solver failed: {type(exc).__name__}: {exc}"
        for _, cases in spec["targets"]:
            for g, v in cases:
                cid = case_id(g, v, delta, model)
                if cid not in skip:
                    yield cid, _error_row(cid, g, v, delta, model, msg), {}
        return
    prev = None
    for g_ref, cases in spec["targets"]:
        try:
            with _native():
                ref = solver.solve(g_ref, qref, delta, warm_start=prev)
        except Exception:
            ref = None  # each case is then solved directly, and reports its own error
        _check_user_stop(ref)
        if ref is not None and ref.ok:
            prev = ref
        else:
            ref = None
        ref_dense = None  # the reference's dense sampling, mapped onto each case of it
        for g, v in cases:
            cid = case_id(g, v, delta, model)
            if cid not in skip:
                if ref is not None and ref_dense is None:
                    ref_dense = _dense(ref)
                yield _similar_case(solver, ref, prev, (g, v, delta), cid, model, ref_dense)


def _check_user_stop(res) -> None:
    if res is not None and _USER_STOP in (res.message or ""):
        # IPOPT stopped by an interrupt that reached it: no answer, never a failed case
        raise KeyboardInterrupt


def _similar_case(
    solver,
    ref,
    prev,
    case: tuple[float, float, float],
    cid: str,
    model: dict,
    ref_dense: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
):
    """One case of a similarity chain: mapped from the optimal reference ``ref``, or solved
    directly from ``prev`` without one; ``(case_id, row, arrays)``.

    The dense sampling of a mapped case is that of the reference (``ref_dense``, computed
    if not given) mapped by ``x -> r x``, as every other array.
    """
    from ocp._similarity import scale_result

    g, v, delta = case
    dense = None
    try:
        if ref is None:
            with _native():
                res = solver.solve(g, v, delta, warm_start=prev)
            _check_user_stop(res)
        elif (g, v) == (ref.problem.gamma, ref.problem.qdot0):
            res, dense = ref, ref_dense  # the reference is a case of the sweep
        else:
            ref_id = case_id(ref.problem.gamma, ref.problem.qdot0, delta, model)
            res = scale_result(ref, solver.problem(g, v, delta), source=f"case {ref_id}")
            td, xd, ud = _dense(ref) if ref_dense is None else ref_dense
            r = v / ref.problem.qdot0  # the factor of scale_result
            dense = (td, xd * r, ud * r)
    except KeyboardInterrupt:
        raise
    except Exception as exc:
        msg = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"
        return cid, _error_row(cid, g, v, delta, model, msg), {}
    return _case_payload(res, cid, model, dense)


def _encoded_chain(spec: dict, skip: tuple[str, ...]) -> Iterator[tuple[str, str, bytes]]:
    """:func:`run_chain` with each case as ``(case_id, status, file bytes)``."""
    for cid, row, arrays in run_chain(spec, skip):
        yield cid, row["status"], encode_case(row, arrays)


def _error_row(cid, gamma, qdot0, delta, model, message) -> dict:
    return {
        "case_id": cid,
        "gamma": gamma,
        "qdot0": qdot0,
        "delta": delta,
        "model": model,
        "status": "error",
        "message": message,
    }


# ---------------------------------------------------------------------------------------------
# Driver side
# ---------------------------------------------------------------------------------------------
#: sweeps with more cases are refused unless forced (a range with a typo in its step is the
#: usual cause; at about a second a case, 100,000 cases are a day of a 2-core machine)
MAX_CASES = 100_000
#: cost of one case per collocation interval and degree, in seconds on one core, and of
#: starting the workers and building their solvers: measured on an idle 2-core machine (30
#: intervals of degree 5: 16 cases in 3.5 s, 2 s of it the first), for the estimate printed
#: before a sweep, which is a guide, not a promise
SECONDS_PER_INTERVAL_DEGREE = 0.001
STARTUP_SECONDS = 3.0
#: how long a Dask scheduler has to answer the connection, in seconds
DASK_CONNECT_TIMEOUT = 10.0
#: how long a Dask cluster may have no worker before the sweep gives up, in seconds
DASK_NO_WORKER_GRACE = 10.0
#: how often the driver wakes up to notice Ctrl-C, a dead worker and to redraw the progress
_POLL = 0.2
#: the driver commits the solved cases in groups (one flush of the manifest and of the cases
#: directory per group, see RunStore.commit_many): a case waits at most about this long, in
#: seconds, before it is committed, and a group holds at most this many cases and bytes
COMMIT_INTERVAL = 0.25
COMMIT_MAX_CASES = 256
COMMIT_MAX_BYTES = 32 * 2**20


class SweepError(RuntimeError):
    """The executor lost its workers; the cases committed before are kept."""


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep: every case committed so far is saved."""

    def __init__(self, saved: int, total: int):
        super().__init__(f"{saved} of {total} cases saved")
        self.saved, self.total = saved, total


def count_cases(config: ExperimentConfig) -> int:
    """Number of cases of a config, without building them."""
    sw = config.sweep
    n = len(set(sw.gamma)) * len(sw.qdot0) * len(sw.delta)
    for axis in sw.model.values():
        n *= len(axis)
    return n


def estimate_seconds(config: ExperimentConfig, cases: int, workers: int) -> float:
    """A rough wall-clock estimate of ``cases`` cases on ``workers`` cores."""
    per_case = SECONDS_PER_INTERVAL_DEGREE * config.ocp.intervals * config.ocp.degree
    return STARTUP_SECONDS + cases * per_case / max(workers, 1)


#: a process pool pays for itself only when it takes more than this many solves off the
#: longest worker's share: starting the forkserver and the workers, importing the solver
#: modules there and building a solver in each cost about a second on the shared 2-core
#: machine of benchmarks/bench_sweep.py (``--break-even-only``), 40 to 90 solves of 50
#: intervals of degree 5 (direct or warm-started along a similarity chain). There the paper's
#: six chains of 8 direct solves take 1.3-2x longer on 2 workers than serially and the dense
#: grid's chains of 401 solves 0.5-0.6x (at load ~1 from other jobs; at load 4-5 the pool
#: gains little: 2 workers get the cores no more than 1)
POOL_BREAK_EVEN_SOLVES = 60


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return max(1, os.cpu_count() or 1)


def _job_solves(spec: dict) -> int:
    """Solves a chain spec runs (every one of its γ, committed or not: continuation)."""
    return len(spec["targets"]) if spec.get("kind") == "similarity" else len(spec["gammas"])


def worker_count(solves: list[int], workers: int, cpus: int | None = None) -> int:
    """How many worker processes a sweep of chains with these solve counts should use.

    A chain runs on one worker, so more workers than chains do nothing, and the sweep takes at
    least as long as its longest chain; the solves are CPU-bound, so more workers than CPUs
    only add start-up and memory. The pool is used only where it is expected to win: each
    extra worker must take more than :data:`POOL_BREAK_EVEN_SOLVES` solves off the longest
    worker's share, else the sweep runs in this process.

    Parameters
    ----------
    solves : list of int
        Solves of each chain.
    workers : int
        The most workers allowed (``executor.workers``).
    cpus : int, optional
        CPUs to count on; by default :func:`usable_cpus`.

    Returns
    -------
    int
        1 (run in this process) up to ``min(workers, len(solves), cpus)``.
    """
    total = sum(solves)
    if total == 0:
        return 1
    longest = max(solves)
    best, best_time = 1, float(total)
    most = min(workers, len(solves), usable_cpus() if cpus is None else max(1, cpus))
    for n in range(2, most + 1):
        # a longest-first greedy assignment finishes after about max(longest, total / n)
        span = max(longest, total / n) + POOL_BREAK_EVEN_SOLVES
        if span < best_time:
            best, best_time = n, span
    return best


def _duration(s: float) -> str:
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    if s < 172800:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.1f} days"


class _DeferredInterrupt:
    """Ctrl-C raises ``KeyboardInterrupt`` at once, except while a case is being committed or
    CasADi runs in this process (the serial executor), where it is held until the commit or
    the solve is complete. A second Ctrl-C interrupts at once.

    An interrupt raised inside CasADi does not always come out as ``KeyboardInterrupt``:
    IPOPT may catch it and return ``User_Requested_Stop``, which would be recorded as a failed
    case although it is no answer; held back, the solve completes and its case is committed.
    """

    def __init__(self) -> None:
        self.flag = False
        self.committing = False
        self._old: Any = None

    def __enter__(self) -> _DeferredInterrupt:
        global _ACTIVE_INTERRUPT
        # (a process that ignores Ctrl-C, e.g. a background job of a script, keeps ignoring it)
        if (
            threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN
        ):
            self._old = signal.signal(signal.SIGINT, self._handler)
            _ACTIVE_INTERRUPT = self
        return self

    def _handler(self, signum: int, frame: Any) -> None:
        if (self.committing or _IN_NATIVE) and not self.flag:
            self.flag = True
            return
        raise KeyboardInterrupt

    def check(self) -> None:
        if self.flag:
            raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        global _ACTIVE_INTERRUPT
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            _ACTIVE_INTERRUPT = None


def _mp_context():
    """``forkserver`` with the solver modules preloaded: workers start in milliseconds and never
    inherit a parent's threads or CasADi state (plain ``fork`` could; ``spawn`` re-imports
    everything in every worker)."""
    ctx = get_context("forkserver")
    ctx.set_forkserver_preload(["experiments.sweep", "ocp.collocation", "ocp._similarity"])
    return ctx


#: a solved case as the driver receives it: id, status, and its file (bytes, or staged)
Item = tuple[str, str, "bytes | StagedCase"]

_QUEUE: Any = None
#: the cases directory a pool worker stages its case files in (None: it sends their bytes)
_STAGE_DIR: str | None = None


def _worker_init(q: Any, stage_dir: str | None = None) -> None:
    # Ctrl-C is the driver's to handle: a worker interrupted inside IPOPT would only print
    # a traceback and a CasADi warning, and its case would be lost anyway
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    global _QUEUE, _STAGE_DIR
    _QUEUE, _STAGE_DIR = q, stage_dir
    _exit_with_the_driver()


def _exit_with_the_driver() -> None:
    """End this worker as soon as the driver that started it is gone (killed, SIGKILL
    included): nobody would commit its cases, it would go on writing files into the run
    directory, and it, the forkserver and their memory would outlive the run (an idle worker
    waits for its next chain forever). A file it was writing is left under its temporary
    name, which the next resume removes."""
    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch() -> None:
        parent.join()  # returns when the driver's end of the pipe closes: it has exited
        os._exit(1)

    threading.Thread(target=watch, name="ankle-driver-watch", daemon=True).start()


#: a pool worker sends its solved cases in batches: a case solved this many seconds or more
#: after the worker's last send goes at once with those held before it, at most this many
#: cases a batch (fewer messages for the queue's feeder thread and for the driver). A case
#: is held only when cases come faster than this, and then for one solve at most: a Ctrl-C,
#: which discards what a worker still holds, costs at most the cases of one interval.
SEND_INTERVAL = 0.02
SEND_MAX_CASES = 32


def _chain_to_queue(spec: dict, skip: tuple[str, ...]) -> int:
    """Process-pool task: send the cases to the driver as they are solved, in batches
    (:data:`SEND_INTERVAL`); returns how many were sent.

    With a stage directory, the case file is written there (:func:`stage_case`) and only
    its name and checksum cross the queue: the bytes are written once, and a worker's queue
    never holds more than a few hundred bytes a case.
    """
    n = 0
    batch: list[Item] = []
    # from the last send, not from the batch's first case: a slow solve's case is sent as
    # soon as it is solved, instead of waiting for the next solve
    sent = time.monotonic()
    for cid, status, data in _encoded_chain(spec, skip):
        if _STAGE_DIR is not None:
            data = stage_case(_STAGE_DIR, cid, data)
        batch.append((cid, status, data))
        now = time.monotonic()
        if len(batch) >= SEND_MAX_CASES or now - sent >= SEND_INTERVAL:
            _QUEUE.put(batch)
            n, batch, sent = n + len(batch), [], now
    if batch:
        _QUEUE.put(batch)
        n += len(batch)
    return n


def _chain_to_dask_queue(spec: dict, skip: tuple[str, ...], name: str) -> int:
    """Dask task: send each case to the driver through a named queue on the scheduler."""
    from distributed import Queue

    q = Queue(name)
    n = 0
    for cid, status, data in _encoded_chain(spec, skip):
        q.put([cid, status, data])
        n += 1
    return n


Job = tuple[dict, tuple[str, ...], int]  # chain spec, committed ids, number of cases to solve


def _serial_iter(jobs: list[Job], poll: Callable[[], None]) -> Iterator[tuple[str, str, bytes]]:
    for spec, skip, _ in jobs:
        for item in _encoded_chain(spec, skip):
            yield item
            poll()


def _process_iter(
    jobs: list[Job], n: int, poll: Callable[[], None], stage_dir: str | None = None
) -> Iterator[Item]:
    """The cases of ``jobs`` solved on a pool of ``n`` worker processes; with
    ``stage_dir``, the workers stage their case files there (:func:`stage_case`)."""
    ctx = _mp_context()
    q = ctx.Queue()
    pool = ProcessPoolExecutor(
        max_workers=n, mp_context=ctx, initializer=_worker_init, initargs=(q, stage_dir)
    )
    expected = sum(j[2] for j in jobs)
    received = 0
    try:
        futs = [pool.submit(_chain_to_queue, spec, skip) for spec, skip, _ in jobs]
        while received < expected:
            poll()
            try:
                batch = q.get(timeout=_POLL)
            except queue.Empty:
                for f in futs:
                    if f.done() and f.exception() is not None:
                        exc = f.exception()
                        raise SweepError(
                            f"a worker process failed ({type(exc).__name__}: {exc}); the "
                            "cases it had not sent are not saved"
                        ) from exc
                if all(f.done() for f in futs) and received >= sum(f.result() for f in futs):
                    break
                continue
            received += len(batch)
            yield from batch
    finally:
        if received >= expected:
            pool.shutdown(wait=True)
        else:
            # interrupted or failed: stop the workers now instead of waiting for their chains
            procs = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                p.terminate()
            for p in procs:
                p.join(timeout=5)
        q.cancel_join_thread()
        q.close()


_SCHEMES = ("tcp", "tls", "inproc", "ucx", "ws", "wss")


def check_address(address: str, label: str = "--address") -> str:
    """Check a Dask scheduler address before connecting; returns it.

    Raises
    ------
    ValueError
        Naming ``label``, if the address is empty, has an unknown scheme, no host, a port that
        is not a number in 1..65535, or is ``tls://`` with no certificates configured.
    """
    if not isinstance(address, str) or not address.strip():
        raise ValueError(f"{label} must not be empty: give the scheduler as tcp://HOST:PORT")
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    if scheme not in _SCHEMES:
        raise ValueError(
            f"{label} {address!r}: unknown scheme {scheme!r}; allowed: "
            f"{', '.join(s + '://' for s in _SCHEMES)}"
        )
    if scheme == "inproc":
        return address
    host, colon, port = rest.rpartition(":")
    if not colon:
        host, port = rest, ""
    if not host.strip("[]"):
        raise ValueError(f"{label} {address!r}: no host (expected {scheme}://HOST:PORT)")
    if port and not (port.isdigit() and 1 <= int(port) <= 65535):
        raise ValueError(
            f"{label} {address!r}: the port {port!r} is not a number in "
            f"1..65535 (expected {scheme}://HOST:PORT)"
        )
    if scheme == "tls":
        import dask

        cert = dask.config.get("distributed.comm.tls.client.cert", None)
        ca = dask.config.get("distributed.comm.tls.ca-file", None)
        if not cert or not ca:
            raise ValueError(
                f"{label} {address!r}: a tls:// scheduler needs certificates, and none are "
                "configured (set distributed.comm.tls.ca-file, client.cert and client.key "
                "in the Dask config)"
            )
    return address


def _dask_client(address: str, label: str):
    try:
        from distributed import Client
    except ImportError as exc:  # pragma: no cover - depends on the optional extra
        raise ValueError(
            "executor kind 'dask' needs the optional extra: pip install 'ankle-compliance[dask]'"
        ) from exc
    # the connect timeout of distributed covers the TCP connection but not the handshake after
    # it, so a server that accepts and never answers would hang here: connect in a thread and
    # stop waiting at the deadline
    got: dict[str, Any] = {}

    def connect() -> None:
        try:
            got["client"] = Client(address, timeout=DASK_CONNECT_TIMEOUT)
        except BaseException as exc:  # handed to the caller below
            got["error"] = exc

    t = threading.Thread(target=connect, name="dask-connect", daemon=True)
    t.start()
    t.join(DASK_CONNECT_TIMEOUT + 2.0)  # distributed's own timeout, and a little to report it
    try:
        if t.is_alive():
            raise TimeoutError("the server accepted the connection but never answered")
        if "error" in got:
            raise got["error"]
        return got["client"]
    except (OSError, TimeoutError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(
            f"{label} {address}: no Dask scheduler answered within "
            f"{DASK_CONNECT_TIMEOUT:g} s ({first})"
        ) from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{label} {address}: {exc}") from None


def _dask_iter(
    jobs: list[Job], address: str, label: str, poll: Callable[[], None]
) -> Iterator[tuple[str, str, bytes]]:
    from distributed import Queue

    check_address(address, label)
    client = _dask_client(address, label)
    logger.debug("connected to the Dask scheduler at %s", address)
    expected = sum(j[2] for j in jobs)
    received = 0
    futs: list[Any] = []
    try:
        q = Queue(f"ankle-sweep-{uuid.uuid4().hex}", client=client)
        futs = [
            client.submit(_chain_to_dask_queue, spec, skip, q.name, pure=False)
            for spec, skip, _ in jobs
        ]
        no_worker_since: float | None = None
        last_check = 0.0
        while received < expected:
            poll()
            try:
                cid, status, data = q.get(timeout=_POLL)
            except TimeoutError:
                err = next((f for f in futs if f.status == "error"), None)
                if err is not None:
                    exc = err.exception()
                    raise SweepError(
                        f"a Dask task failed ({type(exc).__name__}: {exc}); the "
                        "cases it had not sent are not saved"
                    ) from None
                now = time.monotonic()
                if now - last_check > 1.0:
                    last_check = now
                    if client.scheduler_info().get("workers"):
                        no_worker_since = None
                    elif no_worker_since is None:
                        no_worker_since = now
                    elif now - no_worker_since > DASK_NO_WORKER_GRACE:
                        raise SweepError(
                            f"the Dask cluster at {address} has had no worker for "
                            f"{DASK_NO_WORKER_GRACE:g} s (the last one died or left); "
                            f"{expected - received} cases are not computed"
                        ) from None
                if all(f.status == "finished" for f in futs) and received >= sum(
                    f.result() for f in futs
                ):
                    break
                continue
            received += 1
            yield cid, status, data
    finally:
        if received < expected:
            client.cancel([f for f in futs if not f.done()])
        client.close()


class _Committer:
    """Solved cases waiting to be committed as one group (:meth:`RunStore.commit_many`).

    A group is committed when it is :data:`COMMIT_INTERVAL` old, or holds
    :data:`COMMIT_MAX_CASES` cases or :data:`COMMIT_MAX_BYTES` bytes; Ctrl-C is held while
    it is being committed. ``after`` is called with ``(case_id, status)`` of each case once
    its group is committed.
    """

    def __init__(
        self,
        store: RunStore,
        interrupt: _DeferredInterrupt,
        after: Callable[[str, str], None],
    ) -> None:
        self.store, self.interrupt, self.after = store, interrupt, after
        self.pending: list[Item] = []
        self.nbytes = 0
        self.since = 0.0

    def add(self, cid: str, status: str, data: bytes | StagedCase) -> None:
        if not self.pending:
            self.since = time.monotonic()
        self.pending.append((cid, status, data))
        self.nbytes += data.size if isinstance(data, StagedCase) else len(data)
        if len(self.pending) >= COMMIT_MAX_CASES or self.nbytes >= COMMIT_MAX_BYTES:
            self.flush()
        else:
            self.flush_if_due()

    def flush_if_due(self) -> None:
        if self.pending and time.monotonic() - self.since >= COMMIT_INTERVAL:
            self.flush()

    def flush(self) -> None:
        """Commit the waiting cases now (a second Ctrl-C during the commit loses them)."""
        if not self.pending:
            return
        group, self.pending, self.nbytes = self.pending, [], 0
        self.interrupt.committing = True
        try:
            self.store.commit_many([(cid, data) for cid, _, data in group])
        finally:
            self.interrupt.committing = False
        for cid, status, _ in group:
            logger.debug("committed %s (%s)", cid, status)
            self.after(cid, status)


def _discard_staged(store: RunStore, kind: str) -> None:
    """Remove the case files that stopped workers staged and never sent (after the last
    commit: every staged file left is then no case; a resume would remove them too)."""
    if kind == "process" and store.cases_dir.is_dir():
        for p in store.cases_dir.glob(".*.tmp"):
            p.unlink(missing_ok=True)


def _close(items: Iterator) -> None:
    close = getattr(items, "close", None)
    if close is not None:
        close()


def _reusable_cases(
    store: RunStore, planned: set[str], retry_failed: bool, log: Callable[[str], None]
) -> set[str]:
    """The committed cases that need no solve: verified, and optimal if ``retry_failed``.

    Corrupt case files are named through ``log`` (recomputed if they are ``planned``).
    """
    for cid, problem in store.corrupt().items():
        log(
            f"recomputing: {problem}"
            if cid in planned
            else f"ignored (not a case of this config): {problem}"
        )
    done = store.completed()
    if retry_failed:
        failed_before = {
            cid for cid in done if store.load_case(cid, arrays=False)[0]["status"] != "optimal"
        }
        if failed_before:
            log(f"retrying {len(failed_before)} failed cases")
        done -= failed_before
    return done


def _pending_jobs(chains: list[Chain], done: set[str]) -> tuple[list[Job], int]:
    """The jobs of the chains with a case not ``done``, and how many cases they solve."""
    jobs: list[Job] = []
    todo = 0
    for c in chains:
        ids = c.case_ids
        missing = [i for i in ids if i not in done]
        if missing:
            jobs.append((c.spec(), tuple(i for i in ids if i in done), len(missing)))
            todo += len(missing)
    return jobs, todo


def _case_items(
    jobs: list[Job],
    kind: str,
    n_workers: int,
    address: str | None,
    config_address: str | None,
    poll: Callable[[], None],
    stage_dir: str | None = None,
) -> Iterator[Item]:
    """The ``(case_id, status, file)`` stream of the executor ``kind`` over ``jobs``: the
    file as bytes, or staged in ``stage_dir`` by a process-pool worker.

    Generators: nothing starts before the caller iterates.
    """
    if not jobs:
        return iter(())
    if kind == "serial":
        return _serial_iter(jobs, poll)
    if kind == "process":
        return _process_iter(jobs, min(n_workers, len(jobs)), poll, stage_dir)
    return _dask_iter(
        jobs, address or config_address or "", "--address" if address else "executor.address", poll
    )


def run_sweep(
    config: ExperimentConfig,
    store: RunStore,
    *,
    on_case: Callable[[str, str], None] | None = None,
    progress: bool | None = None,
    workers: int | None = None,
    address: str | None = None,
    retry_failed: bool = False,
    force: bool = False,
    log: Callable[[str], None] = lambda s: None,
) -> dict[str, int]:
    """Solve every case of ``config`` that ``store`` does not hold yet.

    The solved cases are committed atomically in groups, at most about
    :data:`COMMIT_INTERVAL` after they were solved, whichever the executor; Ctrl-C commits
    those solved so far. A committed case whose file does not verify is named through ``log``
    and solved again.

    Parameters
    ----------
    on_case : callable, optional
        Called with ``(case_id, status)`` after each commit.
    progress : bool, optional
        Show a progress bar on stderr; by default when stderr is a terminal outside CI.
    workers : int, optional
        Override ``executor.workers``.
    address : str, optional
        Dask scheduler address (overrides ``executor.address``; errors name ``--address``).
    retry_failed : bool
        Also solve again the committed cases that are not optimal.
    force : bool
        Run a sweep of more than :data:`MAX_CASES` cases.
    log : callable
        Receives one line per notable event (the estimate, recomputed cases).

    Returns
    -------
    dict
        ``{"total", "skipped", "solved", "failed"}`` counts.

    Raises
    ------
    SweepInterrupted
        On Ctrl-C, after the cases solved so far are committed (a ``KeyboardInterrupt``).
    ValueError
        If the sweep is too large and not forced, or the Dask scheduler cannot be reached.
    """
    ex = config.executor
    n_workers = workers or ex.workers
    kind = "dask" if address else ex.kind
    total = count_cases(config)
    if total > MAX_CASES and not force:
        raise ValueError(
            f"the sweep has {total:,} cases, more than {MAX_CASES:,} (about "
            f"{_duration(estimate_seconds(config, total, n_workers))} on {n_workers} "
            "workers): check the sweep axes, or pass --force to run it anyway"
        )
    chains = plan(config)
    planned = {i for c in chains for i in c.case_ids}
    done = _reusable_cases(store, planned, retry_failed, log)
    jobs, todo = _pending_jobs(chains, done)
    if kind == "process" and ex.pool == "auto":
        n_workers = worker_count([_job_solves(j[0]) for j in jobs], n_workers)
    if kind == "process" and n_workers == 1:
        kind = "serial"
    if todo:
        n = 1 if kind == "serial" else min(n_workers, len(jobs))
        solves = sum(_job_solves(j[0]) for j in jobs)
        derived = f" ({solves} solves, the rest by similarity)" if solves < todo else ""
        log(
            f"sweep: {todo} of {total} cases to solve{derived}, about "
            f"{_duration(estimate_seconds(config, min(solves, todo), n))} on {n} worker(s)"
        )
    enabled = (
        progress
        if progress is not None
        else bool(getattr(sys.stderr, "isatty", lambda: False)()) and not os.environ.get("CI")
    )
    solved = failed = 0
    with (
        _DeferredInterrupt() as interrupt,
        tqdm(
            total=todo,
            unit="case",
            desc="cases",
            disable=not enabled or not todo,
            file=sys.stderr,
            dynamic_ncols=True,
            mininterval=0.5,
        ) as bar,
    ):

        def committed(cid: str, status: str) -> None:
            nonlocal solved, failed
            solved += 1
            failed += status != "optimal"
            if on_case is not None:
                on_case(cid, status)
            bar.update()

        commits = _Committer(store, interrupt, committed)

        def poll() -> None:
            interrupt.check()
            commits.flush_if_due()
            bar.update(0)  # redraws the elapsed time while a case is being solved

        # pool workers on this machine write their case files into the store themselves
        items = _case_items(jobs, kind, n_workers, address, ex.address, poll, str(store.cases_dir))
        try:
            for cid, status, data in items:
                commits.add(cid, status, data)
                interrupt.check()
            commits.flush()
            # a Ctrl-C held during the last commit (or the last solve) stops the run here:
            # past this point no check would see it, and the run would go on as if unasked
            interrupt.check()
        except KeyboardInterrupt:
            _close(items)  # stops the workers now, not when the generator is collected
            with contextlib.suppress(KeyboardInterrupt):  # a second Ctrl-C: stop at once
                commits.flush()  # the cases solved before the interrupt
            with contextlib.suppress(KeyboardInterrupt, OSError):
                _discard_staged(store, kind)
            bar.close()
            saved = len(store.completed() & planned)
            raise SweepInterrupted(saved, len(planned)) from None
        except Exception:
            # a lost worker or scheduler, or a commit that failed: the cases received before
            # are kept (a commit that failed is not tried again)
            _close(items)
            with contextlib.suppress(Exception):
                commits.flush()
            with contextlib.suppress(Exception):
                _discard_staged(store, kind)
            raise
        finally:
            _close(items)
    return {"total": total, "skipped": total - todo, "solved": solved, "failed": failed}
