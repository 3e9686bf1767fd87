"""The sweep engine: cases ordered for continuation, run on a process pool or a Dask cluster.

The cases of a config are the product of its axes. Cases that differ only in γ form a *chain*
(same model, δ and q̇0), solved in increasing γ, each warm-started from the previous one: a chain
is the unit of work sent to a worker. A chain is deterministic — the same chain gives the same
numbers on any worker — so results do not depend on the executor, and a resumed run re-runs an
incomplete chain from its start and commits only the cases that are missing.

CasADi's MUMPS is not thread-safe, hence processes (from a ``forkserver``) and not threads.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any

import numpy as np

from experiments.config import ExperimentConfig
from experiments.store import RunStore

__all__ = ["Chain", "ProgressBar", "case_id", "plan", "run_chain", "run_sweep"]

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
        return {"model": dict(self.model), "delta": self.delta, "qdot0": self.qdot0,
                "gammas": list(self.gammas), "ocp": dict(self.ocp)}


def plan(config: ExperimentConfig) -> list[Chain]:
    """The chains of a config, longest first."""
    sw = config.sweep
    names = list(sw.model)
    model_grid = [dict(zip(names, vals, strict=True))
                  for vals in itertools.product(*(sw.model[n] for n in names))] or [{}]
    ocp = tuple(sorted(config.ocp.model_dump().items()))
    gammas = tuple(sorted(set(sw.gamma)))
    chains = []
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
    return chains


# ---------------------------------------------------------------------------------------------
# Worker side
# ---------------------------------------------------------------------------------------------
_SOLVERS: dict[str, Any] = {}


def solver_for(model: dict, ocp: dict):
    """One parametric NLP per (model, method, constraints) per worker process."""
    key = json.dumps([model, ocp], sort_keys=True)
    if key not in _SOLVERS:
        from ocp import Collocation, DirectSolver, PendulumModel

        method_keys = ("scheme", "degree", "intervals", "horizon", "grading", "switch_share",
                       "tol", "max_iter", "max_refinements", "check_refinement")
        method = Collocation(**{k: ocp[k] for k in method_keys})
        _SOLVERS[key] = DirectSolver(PendulumModel().with_params(**model), method,
                                     box=ocp["box"], nonlinear=ocp["nonlinear"])
    return _SOLVERS[key]


def _case_payload(res, cid: str, model: dict) -> tuple[str, dict, dict[str, np.ndarray]]:
    """The row (table columns plus, under ``result``, the whole result's JSON part) and the
    arrays (the result's, plus a dense sampling for the figures) of one case."""
    meta, arrays = res.to_payload()
    p, st = res.problem, res.stats
    row = {
        "case_id": cid, "gamma": p.gamma, "qdot0": p.qdot0, "delta": p.delta, "model": model,
        "status": res.status.value, "message": res.message, "cost": res.cost,
        "cost_cop": res.cost_terms.cop, "cost_com": res.cost_terms.com,
        "cost_power": res.cost_terms.power, "peak_torque": res.peak_torque,
        "peak_power": res.peak_power, "t_switch": res.t_switch,
        "iterations": st.iterations, "solve_time_s": st.solve_time_s,
        "check_time_s": st.check_time_s, "refinements": st.refinements,
        "mesh": st.mesh, "horizon": st.horizon,
        "gates": [{"name": g.name, "value": g.value, "tol": g.tol, "passed": g.passed}
                  for g in res.gates],
        "result": meta,
    }
    if res.t.size:
        td = np.linspace(0.0, res.horizon, DENSE_SAMPLES)
        xd, ud = res(td)
        arrays.update(t_dense=td, x_dense=xd, u_dense=ud)
    return cid, row, arrays


def run_chain(spec: dict, skip: tuple[str, ...] = ()) -> list[tuple[str, dict, dict]]:
    """Solve one chain (worker entry point). A failing case is recorded, not raised.

    Parameters
    ----------
    spec : dict
        :meth:`Chain.spec`.
    skip : tuple of str
        Case ids already committed: solved again for the warm start of the next γ (so the
        chain's numbers are the same as in an uninterrupted run) but not returned.
    """
    model, ocp, delta, qdot0 = spec["model"], spec["ocp"], spec["delta"], spec["qdot0"]
    out = []
    prev = None
    try:
        solver = solver_for(model, ocp)
    except Exception as exc:  # a bad model in a sweep axis: every case of the chain fails
        msg = f"building the solver failed: {type(exc).__name__}: {exc}"
        for g in spec["gammas"]:
            cid = case_id(g, qdot0, delta, model)
            out.append((cid, _error_row(cid, g, qdot0, delta, model, msg), {}))
        return out
    for g in spec["gammas"]:
        cid = case_id(g, qdot0, delta, model)
        try:
            res = solver.solve(g, qdot0, delta, warm_start=prev)
        except Exception as exc:
            if cid not in skip:
                msg = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"
                out.append((cid, _error_row(cid, g, qdot0, delta, model, msg), {}))
            continue
        if res.ok:
            prev = res
        if cid not in skip:
            out.append(_case_payload(res, cid, model))
    return out


def _error_row(cid, gamma, qdot0, delta, model, message) -> dict:
    return {"case_id": cid, "gamma": gamma, "qdot0": qdot0, "delta": delta, "model": model,
            "status": "error", "message": message}


# ---------------------------------------------------------------------------------------------
# Driver side
# ---------------------------------------------------------------------------------------------
class ProgressBar:
    """A one-line progress bar with ETA on a terminal; silent when not a TTY or in CI."""

    def __init__(self, total: int, *, enabled: bool | None = None, stream=None):
        self.total, self.done = total, 0
        self.stream = stream or sys.stderr
        if enabled is None:
            enabled = bool(getattr(self.stream, "isatty", lambda: False)()) and \
                not os.environ.get("CI")
        self.enabled = enabled
        self.t0 = time.perf_counter()

    def update(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        eta = el / self.done * (self.total - self.done) if self.done else math.nan
        width = 30
        fill = int(width * self.done / max(self.total, 1))
        self.stream.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} "
                          f"cases  {el:5.1f}s elapsed  ETA {eta:5.1f}s ")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def _mp_context():
    """``forkserver`` with the solver modules preloaded: workers start in milliseconds and never
    inherit a parent's threads or CasADi state (plain ``fork`` could; ``spawn`` re-imports
    everything in every worker)."""
    ctx = get_context("forkserver")
    ctx.set_forkserver_preload(["experiments.sweep", "ocp"])
    return ctx


def _executor_iter(config: ExperimentConfig, jobs: list[tuple[dict, tuple[str, ...]]],
                   workers: int | None = None, address: str | None = None
                   ) -> Iterator[list[tuple[str, dict, dict]]]:
    ex = config.executor
    kind = ex.kind
    if kind == "serial" or (kind == "process" and (workers or ex.workers) == 1):
        for spec, skip in jobs:
            yield run_chain(spec, skip)
        return
    if kind == "process":
        n = min(workers or ex.workers, len(jobs)) or 1
        with ProcessPoolExecutor(max_workers=n, mp_context=_mp_context()) as pool:
            futs = [pool.submit(run_chain, spec, skip) for spec, skip in jobs]
            for f in as_completed(futs):
                yield f.result()
        return
    # Dask: the chains go to the cluster's workers; results come back here to be committed
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError as exc:  # pragma: no cover - depends on the optional extra
        raise ValueError("executor kind 'dask' needs the optional extra: "
                         "pip install 'ankle-compliance[dask]'") from exc
    with Client(address or ex.address, timeout=30) as client:
        futs = [client.submit(run_chain, spec, skip, pure=False) for spec, skip in jobs]
        for f in dask_completed(futs):
            yield f.result()


def run_sweep(config: ExperimentConfig, store: RunStore, *,
              on_case: Callable[[str, dict], None] | None = None,
              progress: bool | None = None, workers: int | None = None,
              address: str | None = None) -> dict[str, int]:
    """Solve every case of ``config`` that ``store`` does not hold yet.

    Each case is committed atomically as soon as its result reaches this process.

    Returns
    -------
    dict
        ``{"total", "skipped", "solved", "failed"}`` counts.
    """
    chains = plan(config)
    done = store.completed()
    jobs = []
    total = sum(len(c.gammas) for c in chains)
    todo = 0
    for c in chains:
        ids = c.case_ids
        missing = [i for i in ids if i not in done]
        if missing:
            jobs.append((c.spec(), tuple(i for i in ids if i in done)))
            todo += len(missing)
    bar = ProgressBar(todo, enabled=progress)
    solved = failed = 0
    try:
        for results in _executor_iter(config, jobs, workers, address):
            for cid, row, arrays in results:
                store.commit_case(cid, row, arrays)
                solved += 1
                failed += row["status"] != "optimal"
                if on_case is not None:
                    on_case(cid, row)
                bar.update()
    finally:
        bar.close()
    return {"total": total, "skipped": total - todo, "solved": solved, "failed": failed}
