"""What ``ankle run`` does: sweep, fit, certify, simulate, then figures and report.

Everything after the sweep reads the committed cases back from the store, so a resumed run and
an uninterrupted one analyse the same numbers, and ``ankle report`` needs no solver.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from experiments.config import ExperimentConfig, FitGroup
from experiments.design_report import analyse_design
from experiments.progress import OnProgress, no_progress
from experiments.records import (
    CertificateSet,
    CertificatesRecord,
    ClosedLoopRecord,
    FitRecord,
    Gains,
    ModelPoint,
    StudySelection,
    model_points,
    write_certificates,
    write_closed_loop,
    write_fits,
)
from experiments.store import RunStore
from experiments.sweep import case_id, run_sweep
from experiments.switching import run_switching_study, switching_inputs, write_study

if TYPE_CHECKING:
    from experiments._helper import Helper
    from stability import SweepReport

__all__ = [
    "RunSummary",
    "analyse",
    "certify_config",
    "fit_groups",
    "fitted_gains",
    "run_experiment",
    "stored_result",
]


@dataclass(frozen=True)
class RunSummary:
    """Outcome of ``ankle run``."""

    out: str
    cases: dict[str, int]
    failed_cases: tuple[str, ...]
    expectations_passed: bool | None
    seconds: float


def stored_result(store: RunStore, cid: str):
    """The :class:`ocp.OCPResult` of a committed case, exactly as it was solved (no solver
    involved); a case whose solve raised has status ``ERROR`` and no trajectory."""
    from ocp import J2Problem, OCPResult, PendulumModel, SolveStatus
    from ocp.result import empty_result

    row, a = store.load_case(cid)
    if "result" in row:
        return OCPResult.from_payload(row["result"], a)
    if a:
        raise ValueError(
            f"case {cid} was stored without its result payload (an older run "
            f"store): delete cases/{cid}.npz and --resume to compute it again"
        )
    cfg = store.config
    model = PendulumModel().with_params(**(row.get("model") or {}))
    problem = J2Problem(
        gamma=row["gamma"],
        qdot0=row["qdot0"],
        delta=row["delta"],
        box=cfg.ocp.box,
        nonlinear=cfg.ocp.nonlinear,
        model=model,
    )
    return empty_result(problem, SolveStatus(row["status"]), row["message"])


def fit_groups(store: RunStore, *, on_progress: OnProgress = no_progress) -> list[FitRecord]:
    """Fit (14) for every fit group, model point, δ and γ of the sweep, from the stored cases
    (``on_progress("fits", done, total)`` counts them)."""
    cfg = store.config
    done = store.completed()
    gammas = sorted(set(cfg.sweep.gamma))
    keys = [
        (group, model, delta, gamma)
        for group in cfg.fits
        for model in model_points(cfg)
        for delta in cfg.sweep.delta
        for gamma in gammas
    ]
    fits: list[FitRecord] = []
    for key in keys:
        on_progress("fits", len(fits), len(keys))
        fits.append(_fit_stored(store, done, *key))
    on_progress("fits", len(fits), len(keys))
    return fits


def _fit_stored(
    store: RunStore, done: set[str], group: FitGroup, model: ModelPoint, delta: float, gamma: float
) -> FitRecord:
    ids = [case_id(gamma, v, delta, dict(model)) for v in group.qdot0]
    missing = [i for i in ids if i not in done]
    results = [stored_result(store, i) for i in ids if i in done]
    bad = [r for r in results if not r.ok]
    if missing or bad:
        why = [f"{i}: not computed" for i in missing] + [
            f"qdot0={r.problem.qdot0:g}: {r.status.value} "
            f"({r.message.splitlines()[0][:160] if r.message else ''})"
            for r in bad
        ]
        return FitRecord.failed(
            group.name,
            gamma,
            delta,
            model,
            group.qdot0,
            group.method,
            "no optimal trajectory: " + "; ".join(why),
        )
    return _fit(group, model, results)


def _fit(group: FitGroup, model: ModelPoint, results: list) -> FitRecord:
    """The fit of (14) to the optimal trajectories of one group at one γ."""
    from fitting import fit_regulator, fit_trajectory

    p = results[0].problem
    try:
        fit = (fit_regulator if group.method == "torque" else fit_trajectory)(results)
    except ValueError as exc:
        return FitRecord.failed(
            group.name, p.gamma, p.delta, model, group.qdot0, group.method, str(exc)
        )
    return FitRecord.from_fit(group.name, model, fit)


def _gains_by_gamma(
    fits: Iterable[FitRecord], group: str, study: StudySelection
) -> dict[float, Gains]:
    """Fitted gains per γ of one group, at the model point and δ of the studies."""
    return {
        f.gamma: f.gains
        for f in fits
        if f.group == group and f.ok and study.selects(f) and f.gains is not None
    }


def certify_config(
    cfg: ExperimentConfig, gains: Mapping[float, Gains], *, on_progress: OnProgress = no_progress
) -> tuple[CertificatesRecord, dict[str, SweepReport]]:
    """Certificates of the fitted gains and of the paper's gains, with the expectations.

    Parameters
    ----------
    cfg : ExperimentConfig
        A config with a ``certificates`` section.
    gains : mapping of float to Gains
        The fitted gains per γ (of the model point of :class:`StudySelection`).
    on_progress : callable, optional
        Counts the gain sets certified, as the phases ``"certificates fitted"`` and
        ``"certificates paper"``.

    Returns
    -------
    record : CertificatesRecord
        What ``certificates.json`` holds.
    reports : dict
        ``"fitted"`` and ``"paper"`` (when certified): the :class:`stability.SweepReport`.

    Raises
    ------
    ValueError
        If the config has no ``certificates`` section.
    """
    from stability import Certifier, certify_gain_sets

    c = cfg.certificates
    if c is None:
        raise ValueError("certify_config: the config has no 'certificates' section")
    if not gains:
        return CertificatesRecord(
            fit_group=c.fit,
            fitted=None,
            paper=None,
            passed=False,
            message=f"no successful fit in group {c.fit!r}: nothing to certify (see fits.json)",
        ), {}
    # one certifier: its LMIs are built (canonicalised) once for both sweeps; every solve
    # starts cold (warm_start=False), so no certificate depends on what was solved before
    certifier = Certifier(model=StudySelection.of(cfg).plant())
    reports = {
        "fitted": certify_gain_sets(
            {g: v.as_list() for g, v in gains.items()},
            rate_bound=c.rate_bound,
            certifier=certifier,
            expectations=[e.model_dump(exclude_none=True) for e in c.expectations],
            on_progress=partial(on_progress, "certificates fitted"),
        )
    }
    if c.paper_gains:
        reports["paper"] = certify_gain_sets(
            {float(k.split()[-1]): v for k, v in c.paper_gains.items()},
            rate_bound=c.rate_bound,
            certifier=certifier,
            expectations=[e.model_dump(exclude_none=True) for e in c.paper_expectations],
            on_progress=partial(on_progress, "certificates paper"),
        )
    sets = {k: CertificateSet.from_sweep(r) for k, r in reports.items()}
    record = CertificatesRecord(
        fit_group=c.fit,
        fitted=sets["fitted"],
        paper=sets.get("paper"),
        passed=all(r.passed for r in reports.values()),
    )
    return record, reports


def fitted_gains(
    cfg: ExperimentConfig, group: str, *, on_progress: OnProgress = no_progress
) -> list[FitRecord]:
    """Solve the cases of one fit group in this process and fit (14), one record per γ.

    Used by ``ankle certify CONFIG``, which certifies every gain set of a config without a run
    directory, at the model point and δ of :class:`StudySelection` (as the run's certificates).
    ``on_progress("solves", done, total)`` counts the solves, one continuation in γ at a time.
    """
    from experiments.sweep import solver_for

    g = next(f for f in cfg.fits if f.name == group)
    study = StudySelection.of(cfg)
    solver = solver_for(study.overrides, cfg.ocp.model_dump())
    gammas = list(study.gammas)
    per_v: dict[float, list] = {}
    total = len(gammas) * len(g.qdot0)
    for v in g.qdot0:
        on_progress("solves", len(gammas) * len(per_v), total)
        per_v[v] = solver.sweep(gammas, [v], study.delta)
    on_progress("solves", total, total)
    records = []
    for i, gamma in enumerate(gammas):
        results = [per_v[v][i] for v in g.qdot0]
        bad = [r for r in results if not r.ok]
        if bad:
            records.append(
                FitRecord.failed(
                    g.name,
                    gamma,
                    study.delta,
                    study.model,
                    g.qdot0,
                    g.method,
                    "; ".join(
                        f"qdot0={r.problem.qdot0:g}: {r.status.value}: {r.message}" for r in bad
                    ),
                )
            )
            continue
        records.append(_fit(g, study.model, results))
    return records


def _closed_loop(
    store: RunStore,
    fits: list[FitRecord],
    study: StudySelection,
    on_progress: OnProgress = no_progress,
) -> tuple[dict[str, np.ndarray], list[ClosedLoopRecord]]:
    """Figs. 10 and 11: the plant under the fitted regulator, one simulation per γ."""
    from fitting import SwitchedGains, simulate

    cfg = store.config
    cl = cfg.closed_loop
    if cl is None:
        return {}, []
    model = study.plant()
    done = store.completed()
    arrays: dict[str, np.ndarray] = {}
    records = []
    todo = sorted(_gains_by_gamma(fits, cl.fit, study).items())
    for gamma, g in todo:
        on_progress("closed loop", len(records), len(todo))
        ref = None
        cid = study.case_id(gamma, cl.qdot0)
        # the optimum is a reference (a lower bound of the cost) only for the same plant
        if cid in done and cl.nonlinear == cfg.ocp.nonlinear:
            ref = stored_result(store, cid)
            ref = ref if ref.ok else None
        # saturated like the optimum it is compared with (eq. 11 when ocp.box)
        sim = simulate(
            model,
            SwitchedGains(*g.as_list()),
            qdot0=cl.qdot0,
            nonlinear=cl.nonlinear,
            horizon=cl.horizon,
            saturate=cfg.ocp.box,
            gamma=gamma,
            delta=study.delta,
            reference=ref,
        )
        rec = ClosedLoopRecord.from_simulation(
            sim, gamma=gamma, saturated=cfg.ocp.box, nonlinear=cl.nonlinear
        )
        arrays[f"{rec.key}_t"] = sim.t
        arrays[f"{rec.key}_x"] = sim.x
        arrays[f"{rec.key}_u"] = sim.u
        records.append(rec)
    on_progress("closed loop", len(records), len(todo))
    return arrays, records


def _recovery(
    cfg: ExperimentConfig,
    fits: list[FitRecord],
    study: StudySelection,
    on_progress: OnProgress = no_progress,
) -> dict | None:
    from fitting import SwitchedGains, recoverable_impact_table

    cl = cfg.closed_loop
    if cl is None or not cl.recovery:
        return None
    model = study.plant()
    controllers = {"LQR": SwitchedGains.from_lqr(model, study.delta)}
    for gamma, g in sorted(_gains_by_gamma(fits, cl.fit, study).items()):
        if gamma > 0:
            controllers[f"(14), gamma={gamma:g}"] = SwitchedGains(*g.as_list())
    table = recoverable_impact_table(
        model,
        controllers,
        tol=cl.recovery_tol,
        nonlinear=cl.nonlinear,
        # the linearised loop in closed form: the bisection's hundreds of runs take no steps
        method="DOP853" if cl.nonlinear else "exact",
        on_progress=partial(on_progress, "recoverable impact"),
    )
    return table.as_dict()


def _lqr_figure(cfg: ExperimentConfig) -> dict[str, np.ndarray]:
    """Fig. 3 data from the closed form (6): x_cop(t) = (K q + D qdot)/(m g)."""
    lf = cfg.lqr_figure
    if lf is None:
        return {}
    model = cfg.base_model()
    g = model.lqr(lf.delta)
    t = np.linspace(0.0, 2.0, 801)
    out = {"t": t}
    for v in lf.qdot0:
        x, u = g.trajectory(t, v)
        out[f"v{v:g}_x"] = x
        out[f"v{v:g}_xcop"] = u / model.mg
    return out


def _annotate_rows(store: RunStore, fits: list[FitRecord]) -> None:
    """``results.csv``, each case with the gains of the (first) fit group it belongs to."""
    by_case: dict[str, FitRecord] = {}
    for f in fits:
        if f.ok:
            for v in f.qdot0:
                by_case.setdefault(case_id(f.gamma, v, f.delta, dict(f.model)), f)
    rows = store.rows()
    for r in rows:
        f = by_case.get(r["case_id"])
        if f is not None and f.gains is not None:
            r.update(
                fit_group=f.group,
                **dict(zip(("K1", "D1", "K2", "D2"), f.gains.as_list(), strict=True)),
            )
    store.write_table(rows, [f"model.{k}" for k in store.config.sweep.model])


def analyse(
    store: RunStore,
    *,
    log: Callable[[str], None] = lambda s: None,
    on_progress: OnProgress = no_progress,
    figure_data_ready: Callable[[], None] | None = None,
    helper: Helper | None = None,
    while_waiting: Callable[[], None] | None = None,
) -> dict:
    """Fits, certificates, closed loop, recovery and Fig. 3 data, written into the store.

    ``log`` receives one line per phase with its elapsed time; ``on_progress`` the counts of
    the phases (see :mod:`experiments.progress`). ``figure_data_ready()`` is called as soon
    as everything the figures read is in the store (fits, closed loop, Fig. 3 data), before
    the certificates, the switching study and the recovery table. With a ``helper``
    (:class:`experiments._helper.Helper`), the switching study and the certificates are
    computed there while this process bisects the recovery, and ``while_waiting()`` is
    called before their results are collected (``ankle run`` draws figures then); the
    numbers are the same.

    Returns
    -------
    dict
        ``expectations_passed``: whether the certificate expectations hold (``None`` if the
        config requests no certificates or states no expectations).
    """
    cfg = store.config
    study = StudySelection.of(cfg)
    t0 = time.perf_counter()
    fits = fit_groups(store, on_progress=on_progress)
    write_fits(store, fits)
    log(f"fits: {sum(f.ok for f in fits)}/{len(fits)} ok ({time.perf_counter() - t0:.1f} s)")
    _annotate_rows(store, fits)
    result: dict[str, Any] = {"expectations_passed": None}
    cl_seconds = 0.0
    if cfg.closed_loop is not None:
        t0 = time.perf_counter()
        arrays, sims = _closed_loop(store, fits, study, on_progress)
        write_closed_loop(store, arrays, sims)
        cl_seconds = time.perf_counter() - t0
    lqr = _lqr_figure(cfg)
    if lqr:
        store.write_arrays("lqr.npz", lqr, meta={"qdot0": cfg.lqr_figure.qdot0})
    if figure_data_ready is not None:
        figure_data_ready()
    # the helper (if any) runs the switching study (with its dwell-time certificate) and the
    # certificates while this process bisects the recovery
    switching = switching_inputs(store) if cfg.closed_loop is not None else None
    cert_gains = _gains_by_gamma(fits, cfg.certificates.fit, study) if cfg.certificates else None
    if helper is not None:
        if switching is not None:
            helper.submit(run_switching_study, switching)
        if cert_gains is not None:
            helper.submit(_certificates_record, cfg, cert_gains)
    t0 = t_cert = time.perf_counter()
    rec = _recovery(cfg, fits, study, on_progress) if cfg.closed_loop is not None else None
    cl_seconds += time.perf_counter() - t0
    if helper is not None and while_waiting is not None:
        while_waiting()
    t0 = time.perf_counter()
    if switching is not None:
        got = helper.result() if helper is not None else run_switching_study(switching)
        write_study(store, got)
    cl_seconds += time.perf_counter() - t0
    t_cert = t_cert if helper is not None else time.perf_counter()
    if cfg.certificates is not None:
        certs = _certificates(cfg, cert_gains, helper, on_progress)
        write_certificates(store, certs)
        result["expectations_passed"] = passed = certs.expectations_passed
        verdict = (
            "no expectations to check"
            if passed is None
            else f"expectations {'passed' if passed else 'FAILED'}"
        )
        log(f"certificates: {verdict} ({time.perf_counter() - t_cert:.1f} s)")
    if rec is not None:
        store.write_json("recovery.json", rec)
    if cfg.closed_loop is not None:
        log(f"closed loop and recoverable impact ({cl_seconds:.1f} s)")
    analyse_design(store, log=log, on_progress=on_progress)
    return result


def _certificates(
    cfg: ExperimentConfig,
    gains: Mapping[float, Gains],
    helper: Helper | None,
    on_progress: OnProgress,
) -> CertificatesRecord:
    """The record of :func:`certify_config`: computed here, or collected from the helper (which
    reports no progress: the counts go from none to all)."""
    if helper is None:
        return certify_config(cfg, gains, on_progress=on_progress)[0]
    counts = {
        "certificates fitted": len(gains),
        "certificates paper": len(cfg.certificates.paper_gains) if gains else 0,
    }
    for phase, n in counts.items():
        if n:
            on_progress(phase, 0, n)
    certs = helper.result()
    for phase, n in counts.items():
        if n:
            on_progress(phase, n, n)
    return certs


def _certificates_record(cfg: ExperimentConfig, gains: Mapping[float, Gains]):
    """What ``certificates.json`` holds (:func:`certify_config`'s record), as a helper's call."""
    return certify_config(cfg, gains)[0]


@contextlib.contextmanager
def _figures_for(store: RunStore, figures: bool, log: Callable[[str], None]) -> Iterator[Any]:
    """The run's :class:`experiments._figure_run.FigureRun` (``None`` without figures), its
    helper forked now: it warms matplotlib while the run sweeps, draws the sweep's figures
    while the analysis runs, then the rest. Ended on exit."""
    if not figures:
        yield None
        return
    # imported before the fork, once for the helper and this process (which draws its share
    # at the end of the analysis); the certificate helper is forked before, while it loads
    import experiments.figures  # noqa: F401
    from experiments._figure_run import FigureRun

    run = FigureRun(store, log=log).fork()
    try:
        yield run
    finally:
        run.cancel()


@contextlib.contextmanager
def _helper_for(config: ExperimentConfig) -> Iterator[Helper | None]:
    """A helper process that imports the certificate stack while the run sweeps (when the
    config has certificates or a closed-loop study: the dwell-time certificate), ended on exit."""
    if config.certificates is None and config.closed_loop is None:
        yield None
        return
    from experiments._helper import Helper, warm_certificates

    helper = Helper(warm=warm_certificates)
    try:
        yield helper
    finally:
        helper.close()


def run_experiment(
    config: ExperimentConfig,
    out: str,
    *,
    resume: bool = False,
    workers: int | None = None,
    address: str | None = None,
    progress: bool | None = None,
    figures: bool = True,
    retry_failed: bool = False,
    force: bool = False,
    log: Callable[[str], None] = print,
    on_progress: OnProgress = no_progress,
) -> RunSummary:
    """Run an experiment into ``out`` (see :mod:`experiments.store` for what it writes).

    The run directory is locked for the whole run; ``retry_failed`` and ``force`` are passed
    to :func:`experiments.sweep.run_sweep`. ``progress`` is the sweep's bar; ``on_progress``
    receives the counts of the phases after the sweep (see :mod:`experiments.progress`).
    """
    t0 = time.perf_counter()
    with (
        RunStore.create(out, config, resume=resume) as store,
        _helper_for(config) as helper,
        _figures_for(store, figures, log) as drawing,
    ):
        for p in store.cleaned:
            log(f"removed {p} (left by an interrupted write)")
        counts = run_sweep(
            config,
            store,
            progress=progress,
            workers=workers,
            address=address,
            retry_failed=retry_failed,
            force=force,
            log=log,
        )
        log(
            f"cases: {counts['solved']} solved, {counts['skipped']} already in the store, "
            f"{counts['failed']} not optimal ({time.perf_counter() - t0:.1f} s)"
        )
        # the record of what the analysis read goes first, and is written again only once
        # every analysis file is: an interrupted analysis leaves files with no record
        store.forget_derived()
        if drawing is not None:
            drawing.cases_ready()  # the helper draws the sweep's figures while this analyses
        result = analyse(
            store,
            log=log,
            on_progress=on_progress,
            figure_data_ready=drawing.start if drawing is not None else None,
            helper=helper,
            # while the helper finishes the certificates, this process draws figures
            while_waiting=(lambda: drawing.draw(on_progress)) if drawing is not None else None,
        )
        store.record_derived()
        if config.validation is not None:
            from experiments.validation import run_validation

            run_validation(
                store, workers=workers, address=address, log=log, on_progress=on_progress
            )
        if figures:
            from experiments.report import build_report

            build_report(store, log=log, on_progress=on_progress, figures=drawing)
        failed = tuple(r["case_id"] for r in store.rows() if r["status"] != "optimal")
    return RunSummary(
        out=str(store.root),
        cases=counts,
        failed_cases=failed,
        expectations_passed=result["expectations_passed"],
        seconds=time.perf_counter() - t0,
    )
