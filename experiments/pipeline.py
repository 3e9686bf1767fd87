"""What ``ankle run`` does: sweep, fit, certify, simulate, then figures and report.

Everything after the sweep reads the committed cases back from the store, so a resumed run and
an uninterrupted one analyse the same numbers, and ``ankle report`` needs no solver.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from experiments.config import ExperimentConfig
from experiments.store import RunStore
from experiments.sweep import case_id, run_sweep
from ocp.model import PendulumModel

__all__ = [
    "RunSummary", "analyse", "certify_config", "fit_groups", "fitted_gains", "run_experiment",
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
    """Rebuild an :class:`ocp.OCPResult` from a committed case (no solver involved)."""
    from ocp import CostTerms, J2Problem, OCPResult, PendulumModel, SolveStats, SolveStatus

    row, a = store.load_case(cid)
    cfg = store.config
    model = PendulumModel().with_params(**(row.get("model") or {}))
    problem = J2Problem(gamma=row["gamma"], qdot0=row["qdot0"], delta=row["delta"],
                        box=cfg.ocp.box, nonlinear=cfg.ocp.nonlinear, model=model)
    status = SolveStatus(row["status"]) if row["status"] != "error" else \
        SolveStatus.SOLVER_FAILED
    if not a:
        from ocp.result import empty_result

        return empty_result(problem, status, row["message"])
    td, xd, ud = a["t_dense"], a["x_dense"], a["u_dense"]

    def interp(t):
        t = np.atleast_1d(t)
        x = np.column_stack([np.interp(t, td, xd[:, 0]), np.interp(t, td, xd[:, 1])])
        return x, np.interp(t, td, ud)

    nan = math.nan

    def num(key):
        v = row.get(key)
        return nan if v is None else float(v)

    return OCPResult(
        problem=problem, status=status, message=row["message"], t=a["t"], x=a["x"],
        u=a["u"], costates=a["costates"], x_cop=a["u"] / model.mg, cost=num("cost"),
        cost_terms=CostTerms(num("cost_cop"), num("cost_com"), num("cost_power")),
        peak_torque=num("peak_torque"), peak_power=num("peak_power"),
        t_switch=num("t_switch"), quad_t=a["quad_t"], quad_w=a["quad_w"],
        quad_x=a["quad_x"], quad_u=a["quad_u"], gates=(),
        stats=SolveStats(iterations=int(row.get("iterations") or 0),
                         solve_time_s=float(row.get("solve_time_s") or 0.0),
                         mesh=row.get("mesh", "")),
        method="direct (stored)", interpolant=interp,
    )


def fit_groups(store: RunStore) -> list[dict]:
    """Fit (14) for every fit group, γ, δ and model of the sweep."""
    from fitting import fit_regulator, fit_trajectory

    cfg = store.config
    done = store.completed()
    out = []
    model_axes = _model_points(cfg)
    for group in cfg.fits:
        for model in model_axes:
            for delta in cfg.sweep.delta:
                for gamma in sorted(set(cfg.sweep.gamma)):
                    ids = [case_id(gamma, v, delta, model) for v in group.qdot0]
                    rec: dict[str, Any] = {"group": group.name, "gamma": gamma, "delta": delta,
                                           "model": model, "qdot0": list(group.qdot0),
                                           "method": group.method}
                    missing = [i for i in ids if i not in done]
                    results = [stored_result(store, i) for i in ids if i in done]
                    bad = [r for r in results if not r.ok]
                    if missing or bad:
                        why = [f"{i}: not computed" for i in missing] + [
                            f"qdot0={r.problem.qdot0:g}: {r.status.value} "
                            f"({r.message.splitlines()[0][:160] if r.message else ''})"
                            for r in bad]
                        rec.update(status="failed", message="no optimal trajectory: "
                                   + "; ".join(why))
                        out.append(rec)
                        continue
                    try:
                        fit = (fit_regulator if group.method == "time" else fit_trajectory)(
                            results)
                    except ValueError as exc:
                        rec.update(status="failed", message=str(exc))
                        out.append(rec)
                        continue
                    rec.update(fit.summary())
                    rec.update(status="ok" if fit.success else "failed", message=fit.message)
                    out.append(rec)
    return out


def _model_points(cfg: ExperimentConfig) -> list[dict]:
    import itertools

    names = list(cfg.sweep.model)
    points = [dict(zip(names, v, strict=True))
              for v in itertools.product(*(cfg.sweep.model[n] for n in names))] or [{}]
    out = []
    for p in points:
        m = dict(cfg.model)
        m.update(p)
        out.append(dict(sorted(m.items())))
    return out


def _study_point(cfg: ExperimentConfig) -> dict:
    """The model of the certificates and closed-loop studies: the first point of the sweep."""
    return _model_points(cfg)[0]


def _gains_by_gamma(fits: list[dict], group: str, cfg: ExperimentConfig) -> dict[float, list]:
    """Fitted gains per γ of one group, for the first model point and the first δ."""
    base = _study_point(cfg)
    delta = cfg.sweep.delta[0]
    return {f["gamma"]: [f["K1"], f["D1"], f["K2"], f["D2"]] for f in fits
            if f["group"] == group and f["status"] == "ok" and f["delta"] == delta
            and f["model"] == base}


def certify_config(cfg: ExperimentConfig, gains: dict[float, list]) -> dict:
    """Certificates of the fitted gains and of the paper's gains, with the expectations."""
    from stability import certify_gain_sets

    c = cfg.certificates
    if c is None:
        return {}
    if not gains:
        return {"fit_group": c.fit, "fitted": None, "paper": None, "reports": {},
                "passed": False, "message": f"no successful fit in group {c.fit!r}: nothing "
                "to certify (see fits.json)"}
    model = PendulumModel().with_params(**_study_point(cfg))
    fitted = certify_gain_sets(
        gains, rate_bound=c.rate_bound, model=model,
        expectations=[e.model_dump(exclude_none=True) for e in c.expectations])
    out = {"fit_group": c.fit, "fitted": fitted.summary(), "paper": None,
           "reports": {"fitted": fitted}}
    passed = fitted.passed
    if c.paper_gains:
        paper = certify_gain_sets(
            {float(k.split()[-1]): v for k, v in c.paper_gains.items()},
            rate_bound=c.rate_bound, model=model,
            expectations=[e.model_dump(exclude_none=True) for e in c.paper_expectations])
        out["paper"] = paper.summary()
        out["reports"]["paper"] = paper
        passed = passed and paper.passed
    out["passed"] = bool(passed)
    return out


def fitted_gains(cfg: ExperimentConfig, group: str) -> tuple[dict[float, list], list[dict]]:
    """Solve the cases of one fit group in this process and fit (14): ``{gamma: gains}``.

    Used by ``ankle certify CONFIG``, which certifies every gain set of a config without a run
    directory (the base model and the first δ of the sweep, as in the run's certificates).
    """
    from experiments.sweep import solver_for
    from fitting import fit_regulator, fit_trajectory

    g = next(f for f in cfg.fits if f.name == group)
    solver = solver_for(_study_point(cfg), cfg.ocp.model_dump())
    gammas = sorted(set(cfg.sweep.gamma))
    delta = cfg.sweep.delta[0]
    per_v = {v: solver.sweep(gammas, [v], delta) for v in g.qdot0}
    gains, records = {}, []
    for i, gamma in enumerate(gammas):
        results = [per_v[v][i] for v in g.qdot0]
        bad = [r for r in results if not r.ok]
        if bad:
            records.append({"gamma": gamma, "status": "failed", "message": "; ".join(
                f"qdot0={r.problem.qdot0:g}: {r.status.value}: {r.message}" for r in bad)})
            continue
        try:
            fit = (fit_regulator if g.method == "time" else fit_trajectory)(results)
        except ValueError as exc:
            records.append({"gamma": gamma, "status": "failed", "message": str(exc)})
            continue
        gains[gamma] = [fit.K1, fit.D1, fit.K2, fit.D2]
        records.append({"gamma": gamma, "status": "ok", **fit.summary()})
    return gains, records


def _closed_loop(store: RunStore, fits: list[dict]) -> tuple[dict, list[dict]]:
    """Figs. 10 and 11: the plant under the fitted regulator, one simulation per γ."""
    from fitting import SwitchedGains, simulate

    cfg = store.config
    cl = cfg.closed_loop
    if cl is None:
        return {}, []
    point = _study_point(cfg)
    model = PendulumModel().with_params(**point)
    gains = _gains_by_gamma(fits, cl.fit, cfg)
    arrays: dict[str, np.ndarray] = {}
    rows = []
    delta = cfg.sweep.delta[0]
    for gamma, g in sorted(gains.items()):
        sg = SwitchedGains(*g)
        ref = None
        cid = case_id(gamma, cl.qdot0, delta, point)
        # the optimum is a reference (a lower bound of the cost) only for the same plant
        if cid in store.completed() and cl.nonlinear == cfg.ocp.nonlinear:
            ref = stored_result(store, cid)
            ref = ref if ref.ok else None
        sim = simulate(model, sg, qdot0=cl.qdot0, nonlinear=cl.nonlinear, horizon=cl.horizon,
                       saturate=cfg.ocp.box, gamma=gamma, delta=delta, reference=ref)
        key = f"g{gamma:g}"
        arrays[f"{key}_t"] = sim.t
        arrays[f"{key}_x"] = sim.x
        arrays[f"{key}_u"] = sim.u
        m = sim.summary()
        m.update(gamma=gamma, gains=g, qdot0=cl.qdot0)
        rows.append(m)
    return arrays, rows


def _recovery(cfg: ExperimentConfig, fits: list[dict]) -> dict | None:
    from fitting import SwitchedGains, recoverable_impact_table

    cl = cfg.closed_loop
    if cl is None or not cl.recovery:
        return None
    gains = _gains_by_gamma(fits, cl.fit, cfg)
    model = PendulumModel().with_params(**_study_point(cfg))
    controllers = {"LQR": SwitchedGains.from_lqr(model, cfg.sweep.delta[0])}
    for gamma, g in sorted(gains.items()):
        if gamma > 0:
            controllers[f"(14), gamma={gamma:g}"] = SwitchedGains(*g)
    table = recoverable_impact_table(model, controllers, tol=cl.recovery_tol,
                                     nonlinear=cl.nonlinear)
    return table.as_dict()


def _lqr_figure(cfg: ExperimentConfig) -> dict[str, np.ndarray]:
    """Fig. 3 data from the closed form (6): x_cop(t) = (K q + D qdot)/(m g)."""
    import scipy.linalg

    lf = cfg.lqr_figure
    if lf is None:
        return {}
    model = cfg.base_model()
    g = model.lqr(lf.delta)
    Acl = model.A + model.B @ np.array([[g.K, g.D]])
    t = np.linspace(0.0, 2.0, 801)
    E = np.array([scipy.linalg.expm(Acl * ti) for ti in t])  # (n, 2, 2)
    out = {"t": t}
    for v in lf.qdot0:
        x = E @ np.array([0.0, v])
        out[f"v{v:g}_x"] = x
        out[f"v{v:g}_xcop"] = (x @ np.array([g.K, g.D])) / model.mg
    return out


def analyse(store: RunStore, *, log: Callable[[str], None] = lambda s: None) -> dict:
    """Fits, certificates, closed loop, recovery and Fig. 3 data, written into the store."""
    cfg = store.config
    rows = store.rows()
    t0 = time.perf_counter()
    fits = fit_groups(store)
    store.write_json("fits.json", fits)
    log(f"fits: {sum(f['status'] == 'ok' for f in fits)}/{len(fits)} ok "
        f"({time.perf_counter() - t0:.1f} s)")
    # the gains of the (first) fit group each case belongs to, in results.csv
    by_case = {}
    for f in fits:
        if f["status"] != "ok":
            continue
        for v in f["qdot0"]:
            cid = case_id(f["gamma"], v, f["delta"], f["model"])
            by_case.setdefault(cid, f)
    for r in rows:
        f = by_case.get(r["case_id"])
        if f is not None:
            r.update(fit_group=f["group"], K1=f["K1"], D1=f["D1"], K2=f["K2"], D2=f["D2"])
    extra = [f"model.{k}" for k in cfg.sweep.model]
    store.write_table(rows, extra)

    result: dict[str, Any] = {"expectations_passed": None}
    if cfg.certificates is not None:
        t0 = time.perf_counter()
        certs = certify_config(cfg, _gains_by_gamma(fits, cfg.certificates.fit, cfg))
        certs.pop("reports")
        store.write_json("certificates.json", certs)
        result["expectations_passed"] = certs.get("passed")
        log(f"certificates: expectations {'passed' if certs.get('passed') else 'FAILED'} "
            f"({time.perf_counter() - t0:.1f} s)")
    if cfg.closed_loop is not None:
        t0 = time.perf_counter()
        arrays, sims = _closed_loop(store, fits)
        store.write_arrays("closed_loop.npz", arrays, meta=sims)
        rec = _recovery(cfg, fits)
        if rec is not None:
            store.write_json("recovery.json", rec)
        log(f"closed loop and recoverable impact ({time.perf_counter() - t0:.1f} s)")
    lqr = _lqr_figure(cfg)
    if lqr:
        store.write_arrays("lqr.npz", lqr, meta={"qdot0": cfg.lqr_figure.qdot0})
    return result


def run_experiment(config: ExperimentConfig, out: str, *, resume: bool = False,
                   workers: int | None = None, address: str | None = None,
                   progress: bool | None = None, figures: bool = True,
                   log: Callable[[str], None] = print) -> RunSummary:
    """Run an experiment into ``out`` (see :mod:`experiments.store` for what it writes)."""
    t0 = time.perf_counter()
    store = RunStore.create(out, config, resume=resume)
    counts = run_sweep(config, store, progress=progress, workers=workers, address=address)
    log(f"cases: {counts['solved']} solved, {counts['skipped']} already in the store, "
        f"{counts['failed']} not optimal ({time.perf_counter() - t0:.1f} s)")
    result = analyse(store, log=log)
    if config.validation is not None:
        from experiments.validation import run_validation

        run_validation(store, workers=workers, address=address, log=log)
    if figures:
        from experiments.report import build_report

        build_report(store, log=log)
    failed = tuple(r["case_id"] for r in store.rows() if r["status"] != "optimal")
    return RunSummary(out=str(store.root), cases=counts, failed_cases=failed,
                      expectations_passed=result["expectations_passed"],
                      seconds=time.perf_counter() - t0)
