"""The validation stage of ``ankle run``: the MuJoCo studies of :mod:`sim.study` on a run.

:func:`run_validation` plans the jobs of the config's ``validation`` section (with the gains the
run fitted), sends them to the configured executor (serial, process pool or Dask — the same
:class:`~experiments.config.ExecutorConfig` as the sweep) and commits each answer atomically as
``validation/<kind>/<key>.json``; ``--resume`` skips the committed ones. Every Monte Carlo sample
is its own file, drawn from the config's seed and its index only, so a resumed study and an
uninterrupted one hold the same samples. :func:`summarize` aggregates the files and
:func:`report_section` turns them into the report's section (and its figures) without
simulating anything.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from functools import partial
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from experiments.progress import OnProgress, no_progress
from experiments.store import RunStore
from ocp.model import PendulumModel

__all__ = [
    "VALIDATION_DIR",
    "map_jobs",
    "plan_jobs",
    "report_section",
    "run_validation",
    "summarize",
]

#: folder of the run directory that holds every validation result
VALIDATION_DIR = "validation"


def _flag(b: bool, yes: str, no: str) -> str:
    return yes if b else no


def _ctrl_key(ctrl: dict) -> str:
    return f"{ctrl['kind']}_g{ctrl['gamma']:g}".replace(".", "p")


def _point(cfg) -> dict:
    """The model overrides of the studies (the sweep's first model point), as a dict."""
    from experiments.records import StudySelection

    return dict(StudySelection.of(cfg).model)


def plan_jobs(cfg, gains: dict[float, list[float]]) -> list[dict]:
    """Every job of ``cfg.validation``, the longest first.

    Parameters
    ----------
    cfg : experiments.config.ExperimentConfig
    gains : dict
        ``{gamma: [K1, D1, K2, D2]}`` of the validation's fit group.
    """
    from sim.study import controller_specs

    val = cfg.validation
    point = _point(cfg)
    model = PendulumModel().with_params(**point)
    ctrls = controller_specs(model, gains, val.gammas, val.optimal_gammas, cfg.sweep.delta[0])
    feedback = [c for c in ctrls if c["kind"] != "optimal"]
    base = {
        "model": point,
        "robot": dict(val.robot),
        "ocp": cfg.ocp.model_dump(),
        "duration": val.duration,
    }
    jobs: list[dict] = []
    if val.recovery is not None:
        jobs += _recovery_jobs(val.recovery, base, ctrls)
    if val.monte_carlo is not None:
        jobs += _monte_carlo_jobs(val.monte_carlo, base, ctrls)
    if val.cross_check is not None:
        x = val.cross_check
        xbase = {**base, "duration": x.duration or val.duration}
        for c in feedback:
            jobs += _cross_check_jobs(x, xbase, c)
            if x.onset:
                jobs += _onset_jobs(x, xbase, c, val.robot)
    for c in feedback:
        for el in (False, True):
            key = f"power/{_ctrl_key(c)}_{_flag(el, 'elastic', 'rigid')}"
            jobs.append(
                {
                    **base,
                    "kind": "power",
                    "key": key,
                    "controller": c,
                    "qdot0": val.power_qdot0,
                    "elastic": el,
                }
            )
    return jobs


def _recovery_jobs(r, base: dict, ctrls: list[dict]) -> list[dict]:
    """Bisections of the largest survivable impact, per controller, saturation, ankle, side."""
    rbase = {**base, "duration": r.duration or base["duration"]}
    jobs = []
    for c in ctrls:
        for sat in r.saturate:
            for el in r.elastic:
                for d in r.directions:
                    key = (
                        f"recovery/{_ctrl_key(c)}_{_flag(sat, 'sat', 'free')}_"
                        f"{_flag(el, 'elastic', 'rigid')}_{_flag(d > 0, 'fwd', 'bwd')}"
                    )
                    jobs.append(
                        {
                            **rbase,
                            "kind": "recovery",
                            "key": key,
                            "controller": c,
                            "direction": d,
                            "saturate": sat,
                            "elastic": el,
                            "tol": r.tol,
                            "max_expansions": r.max_expansions,
                        }
                    )
    return jobs


def _monte_carlo_jobs(mc, base: dict, ctrls: list[dict]) -> list[dict]:
    """The Monte Carlo samples in chunks of ``mc.chunk`` (one job a chunk)."""
    idx = list(range(mc.samples))
    jobs = []
    for k in range(0, len(idx), mc.chunk):
        chunk = idx[k : k + mc.chunk]
        jobs.append(
            {
                **base,
                "duration": mc.duration or base["duration"],
                "kind": "mc",
                "key": f"mc/chunk_{chunk[0]:06d}",
                "keys": [f"mc/sample_{i:06d}" for i in chunk],
                "indices": chunk,
                "mc": mc.model_dump(),
                "controllers": ctrls,
            }
        )
    return jobs


def _cross_check_jobs(x, base: dict, c: dict) -> list[dict]:
    """MuJoCo against the pendulum at the cross-check impacts, for one feedback controller."""
    jobs = []
    for el in x.elastic:
        for v in x.qdot0:
            key = (f"xval/{_ctrl_key(c)}_{_flag(el, 'elastic', 'rigid')}_v{v:+g}").replace(".", "p")
            jobs.append(
                {**base, "kind": "xval", "key": key, "controller": c, "qdot0": v, "elastic": el}
            )
    return jobs


def _onset_jobs(x, base: dict, c: dict, robot0) -> list[dict]:
    """Bisections of the impact at which the foot starts to rotate, for one controller."""
    jobs = []
    for el in x.onset_elastic:
        for mu in x.onset_friction or [None]:
            robot = dict(robot0) if mu is None else {**robot0, "friction": mu}
            tag = "" if mu is None else f"_mu{mu:g}".replace(".", "p")
            for d in (1, -1):
                key = (
                    f"onset/{_ctrl_key(c)}_{_flag(el, 'elastic', 'rigid')}{tag}_"
                    f"{_flag(d > 0, 'fwd', 'bwd')}"
                )
                jobs.append(
                    {
                        **base,
                        "robot": robot,
                        "kind": "onset",
                        "key": key,
                        "controller": c,
                        "direction": d,
                        "elastic": el,
                        "tol": x.onset_tol,
                        "cop_margin": x.cop_margin,
                        "max_expansions": 4,
                    }
                )
    return jobs


def _mp_context():
    """``forkserver`` with the study preloaded (as the sweep does: no inherited solver state)."""
    ctx = get_context("forkserver")
    ctx.set_forkserver_preload(["sim.study", "ocp"])
    return ctx


def map_jobs(
    fn: Callable[[dict], Any],
    jobs: list[dict],
    executor,
    *,
    workers: int | None = None,
    address: str | None = None,
) -> Iterator[Any]:
    """Run ``fn(job)`` for every job on the configured executor, yielding results as they come.

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled to the workers).
    jobs : list of dict
    executor : experiments.config.ExecutorConfig
        ``serial``, ``process`` (a ``forkserver`` pool of ``workers``) or ``dask`` (a
        ``distributed.Client`` at ``address``).
    workers, address : optional
        Overrides of the executor's settings (``address`` implies Dask).
    """
    kind = "dask" if address else executor.kind
    n = workers or executor.workers
    if not jobs:
        return
    if kind == "serial" or (kind == "process" and n == 1):
        for job in jobs:
            yield fn(job)
        return
    if kind == "process":
        with ProcessPoolExecutor(max_workers=min(n, len(jobs)), mp_context=_mp_context()) as pool:
            futs = [pool.submit(fn, job) for job in jobs]
            for f in as_completed(futs):
                yield f.result()
        return
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError as exc:  # pragma: no cover - depends on the optional extra
        raise ValueError(
            "executor kind 'dask' needs the optional extra: pip install 'ankle-compliance[dask]'"
        ) from exc
    with Client(address or executor.address, timeout=30) as client:
        futs = [client.submit(fn, job, pure=False) for job in jobs]
        for f in dask_completed(futs):
            yield f.result()


def _path(store: RunStore, key: str) -> Path:
    return store.root / VALIDATION_DIR / f"{key}.json"


def _done(store: RunStore, job: dict) -> bool:
    return all(_path(store, k).is_file() for k in (job.get("keys") or [job["key"]]))


def _pendulum_recovery(
    cfg, gains: dict[float, list[float]], on_progress: OnProgress = no_progress
) -> dict:
    """:func:`fitting.recoverable_impact_table` of the same feedback controllers, ``sin q``."""
    from fitting import SwitchedGains, recoverable_impact_table
    from sim.study import controller_specs

    val = cfg.validation
    model = PendulumModel().with_params(**_point(cfg))
    ctrls = controller_specs(model, gains, val.gammas, (), cfg.sweep.delta[0])
    tol = val.recovery.tol if val.recovery is not None else 1e-2
    table = recoverable_impact_table(
        model,
        {c["name"]: SwitchedGains(*c["gains"]) for c in ctrls},
        tol=tol,
        nonlinear=True,
        on_progress=partial(on_progress, "pendulum recovery"),
    )
    return table.as_dict()


def run_validation(
    store: RunStore,
    *,
    workers: int | None = None,
    address: str | None = None,
    log: Callable[[str], None] = print,
    on_progress: OnProgress = no_progress,
) -> dict:
    """Run the ``validation`` section of the store's config into ``validation/``.

    Jobs already committed are skipped (``--resume``). The regulator's gains come from the
    store's ``fits.json``, so the run must have been analysed first. ``on_progress`` counts
    the MuJoCo jobs as they finish, as the phase ``"validation jobs"``.

    Returns
    -------
    dict
        ``{"jobs", "skipped", "run", "errors", "seconds"}``.

    Raises
    ------
    ValueError
        If MuJoCo is not installed (the message says how to install it), or a γ of the
        validation has no successful fit.
    """
    from experiments.pipeline import _gains_by_gamma
    from experiments.records import StudySelection, read_fits

    cfg = store.config
    val = cfg.validation
    if val is None:
        return {"jobs": 0, "skipped": 0, "run": 0, "errors": 0, "seconds": 0.0}
    import dataclasses
    import os
    import sys

    if val.render and "mujoco" not in sys.modules:
        # the GL backend is chosen when mujoco is imported; EGL renders without a display
        os.environ.setdefault("MUJOCO_GL", "egl")
    import sim
    from sim._errors import require_mujoco

    try:
        require_mujoco()
    except sim.MissingExtra as exc:
        # a bad environment for this config, reported like a bad value: one line, exit 2
        raise ValueError(f"validation: {exc}") from None
    spec = sim.RobotSpec.from_model(PendulumModel().with_params(**_point(cfg)), **val.robot)
    t0 = time.perf_counter()
    store.write_json(
        f"{VALIDATION_DIR}/robot.json",
        {
            f.name: getattr(spec, f.name)
            for f in dataclasses.fields(spec)
            if isinstance(getattr(spec, f.name), int | float | str | bool)
        },
    )
    gains = {
        g: v.as_list()
        for g, v in _gains_by_gamma(read_fits(store) or [], val.fit, StudySelection.of(cfg)).items()
    }
    missing = [g for g in val.gammas if g not in gains]
    if missing:
        raise ValueError(
            f"validation.gammas: no successful fit in group {val.fit!r} at gamma "
            f"= {missing} (see fits.json)"
        )
    from sim.study import run_job

    jobs = plan_jobs(cfg, gains)
    todo = [j for j in jobs if not _done(store, j)]
    errors = done = 0
    on_progress("validation jobs", done, len(todo))
    for results in map_jobs(run_job, todo, cfg.executor, workers=workers, address=address):
        done += 1
        on_progress("validation jobs", done, len(todo))
        for key, payload in results:
            errors += payload.get("status") == "error"
            store.write_json(f"{VALIDATION_DIR}/{key}.json", payload)
    if not _path(store, "pendulum_recovery").is_file():
        store.write_json(
            f"{VALIDATION_DIR}/pendulum_recovery.json",
            _pendulum_recovery(cfg, gains, on_progress),
        )
    if val.render and not _path(store, "render").is_file():
        note = render_impacts(store, jobs)
        store.write_json(f"{VALIDATION_DIR}/render.json", note)
        log(f"validation: {note['message']}")
    store.write_json(f"{VALIDATION_DIR}/summary.json", summarize(store))
    dt = time.perf_counter() - t0
    log(
        f"validation: {len(todo)} of {len(jobs)} jobs run, {len(jobs) - len(todo)} already in "
        f"the store, {errors} errors ({dt:.1f} s)"
    )
    return {
        "jobs": len(jobs),
        "skipped": len(jobs) - len(todo),
        "run": len(todo),
        "errors": errors,
        "seconds": dt,
    }


_FRAME_TIMES = (0.0, 0.05, 0.15, 0.3, 0.6, 1.5)


def render_impacts(store: RunStore, jobs: list[dict]) -> dict:
    """``figures/frames_<controller>.png``: frames of one impact per controller.

    Returns a note ``{"rendered": [...], "message": ...}``; without an OpenGL context nothing
    is drawn and the message says why (rendering is optional).
    """
    from matplotlib.image import imsave

    from sim.study import _run, _spec, render_frames

    cfg = store.config
    val = cfg.validation
    seen: dict[str, dict] = {}
    for j in jobs:
        c = j.get("controller")
        if c is not None and c["name"] not in seen:
            seen[c["name"]] = j
    out_dir = store.root / "figures"
    done = []
    for name, job in seen.items():
        job = {**job, "duration": max(_FRAME_TIMES) + 0.5, "robot": dict(val.robot)}
        res, _ = _run(
            job, job["controller"], val.render_qdot0, elastic=False, saturate=False, record=True
        )
        if res is None:
            continue
        times = [t for t in _FRAME_TIMES if t <= res.series["t"][-1]] or [0.0]
        try:
            frames = render_frames(res.series, _spec(job["model"], job["robot"]), False, times)
        except RuntimeError as exc:
            return {"rendered": done, "message": f"frames not rendered: {exc}"}
        out_dir.mkdir(parents=True, exist_ok=True)
        key = _ctrl_key(job["controller"])
        imsave(out_dir / f"frames_{key}.png", np.concatenate(frames, axis=1))
        done.append(
            {
                "controller": name,
                "file": f"figures/frames_{key}.png",
                "times": times,
                "reason": res.reason,
            }
        )
    return {
        "rendered": done,
        "qdot0": val.render_qdot0,
        "message": f"rendered {len(done)} impacts at q̇0 = {val.render_qdot0:+g} rad/s",
    }


# ---------------------------------------------------------------------------------------------
# Aggregation (reads the store only)
# ---------------------------------------------------------------------------------------------
def _read_all(store: RunStore, folder: str) -> list[dict]:
    d = store.root / VALIDATION_DIR / folder
    if not d.is_dir():
        return []
    return [json.loads(p.read_text()) for p in sorted(d.glob("*.json"))]


def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion ``k / n``."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


def _percentiles(a: np.ndarray) -> dict[str, float]:
    if not a.size:
        return {"p5": math.nan, "median": math.nan, "p95": math.nan}
    p5, med, p95 = np.percentile(a, [5, 50, 95])
    return {"p5": float(p5), "median": float(med), "p95": float(p95)}


def summarize(store: RunStore) -> dict:
    """Aggregate the committed validation results (nothing is simulated).

    Returns
    -------
    dict
        ``xval``, ``onset``, ``recovery`` and ``power`` rows (without their curves and
        bisection steps), the pendulum's recovery table, and per controller of the Monte
        Carlo: survival count and rate with its 95 % Wilson interval, and percentiles of the
        peak link and motor power of the runs that survived.
    """
    xval = [
        {k: v for k, v in r.items() if not k.startswith("curve_")} for r in _read_all(store, "xval")
    ]
    onset = [{k: v for k, v in r.items() if k != "steps"} for r in _read_all(store, "onset")]
    rec = [{k: v for k, v in r.items() if k != "steps"} for r in _read_all(store, "recovery")]
    pw = _read_all(store, "power")
    lqr = {r["elastic"]: r for r in pw if r.get("kind") == "lqr" and r.get("status") == "ok"}
    for r in pw:
        base = lqr.get(r.get("elastic"))
        if r.get("status") != "ok" or base is None:
            continue
        for k in ("peak_power_motor", "peak_power_link", "pendulum_peak_power"):
            r[f"{k}_reduction"] = 1.0 - r[k] / base[k] if base[k] > 0 else math.nan
    samples = _read_all(store, "mc")
    per: dict[str, dict[str, list]] = {}
    for s in samples:
        for run in s.get("runs", []):
            d = per.setdefault(
                run["controller"], {"survived": [], "link": [], "motor": [], "not_run": []}
            )
            d["survived"].append(bool(run.get("survived")))
            if run.get("status") != "ok":
                d["not_run"].append(run.get("message", ""))
            elif run.get("survived"):
                d["link"].append(run["peak_power_link"])
                d["motor"].append(run["peak_power_motor"])
    mc = {}
    for name, d in per.items():
        n, k = len(d["survived"]), int(sum(d["survived"]))
        link, motor = np.asarray(d["link"], float), np.asarray(d["motor"], float)
        mc[name] = {
            "samples": n,
            "survived": k,
            "rate": k / n if n else math.nan,
            "rate_ci95": list(_wilson(k, n)),
            "not_run": len(d["not_run"]),
            "not_run_reasons": sorted(set(d["not_run"]))[:5],
            "power_link": _percentiles(link),
            "power_motor": _percentiles(motor),
            "power_link_values": link.tolist(),
            "power_motor_values": motor.tolist(),
        }
    return {
        "xval": xval,
        "onset": onset,
        "recovery": rec,
        "power": pw,
        "pendulum_recovery": store.read_json(f"{VALIDATION_DIR}/pendulum_recovery.json"),
        "monte_carlo": mc,
        "monte_carlo_samples": len(samples),
        "errors": [
            r.get("message", "")[:300]
            for r in [*xval, *onset, *rec, *pw]
            if r.get("status") == "error"
        ],
    }


# ---------------------------------------------------------------------------------------------
# Report section and figures (reads the store only)
# ---------------------------------------------------------------------------------------------
_SIDE = {1: "forward", -1: "backward"}


def _ankle(elastic: Any) -> str:
    return "elastic" if elastic else "rigid"


def _validation_figures(store: RunStore, summary: dict) -> dict[str, Path]:
    """``figures/validation_xval`` and ``figures/validation_mc`` (PNG and PDF)."""
    from matplotlib.figure import Figure

    out: dict[str, Path] = {}
    fig_dir = store.root / "figures"
    curves = [r for r in _read_all(store, "xval") if r.get("status") == "ok"]
    if curves:
        fig = Figure(figsize=(9.6, 4.2), layout="constrained")
        axes = fig.subplots(1, 2, sharey=True)
        for ax, elastic in zip(axes, (False, True), strict=True):
            sel = [r for r in curves if bool(r["elastic"]) == elastic]
            for i, r in enumerate(sel):
                color = f"C{i % 10}"
                ax.plot(r["curve_t"], r["curve_q_pendulum"], color=color, lw=1.0, ls=":")
                ax.plot(
                    r["curve_t"],
                    r["curve_q_mujoco"],
                    color=color,
                    lw=1.2,
                    label=f"{r['controller']}, q̇0={r['qdot0']:g}",
                )
            ax.set_title(f"{_ankle(elastic)} ankle: MuJoCo (solid), pendulum (dotted)")
            ax.set_xlabel("t [s]")
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("q [rad]")
        axes[0].legend(fontsize=6, ncol=2)
        out["validation_xval"] = _save(fig, fig_dir, "validation_xval", store)
    mc = summary.get("monte_carlo") or {}
    if mc:
        names = list(mc)
        fig = Figure(figsize=(9.6, 4.2), layout="constrained")
        ax1, ax2 = fig.subplots(1, 2)
        rates = [mc[n]["rate"] * 100 for n in names]
        lo = [mc[n]["rate"] * 100 - mc[n]["rate_ci95"][0] * 100 for n in names]
        hi = [mc[n]["rate_ci95"][1] * 100 - mc[n]["rate"] * 100 for n in names]
        ax1.bar(range(len(names)), rates, yerr=[lo, hi], color="C0", capsize=3)
        ax1.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=7)
        ax1.set_ylabel("survived [%] (95 % Wilson interval)")
        ax1.set_ylim(0, 105)
        data = [mc[n]["power_link_values"] or [math.nan] for n in names]
        ax2.boxplot(data, whis=(5, 95), showfliers=True)
        ax2.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right", fontsize=7)
        ax2.set_ylabel("peak ankle power, link side [W] (survivors)")
        for ax in (ax1, ax2):
            ax.grid(alpha=0.3, axis="y")
        fig.suptitle(f"Monte Carlo, {summary.get('monte_carlo_samples', 0)} samples")
        out["validation_mc"] = _save(fig, fig_dir, "validation_mc", store)
    return out


def _save(fig, fig_dir: Path, name: str, store: RunStore) -> Path:
    fig_dir.mkdir(parents=True, exist_ok=True)
    for ext in ("png", "pdf"):
        fig.savefig(
            fig_dir / f"{name}.{ext}", dpi=150, metadata={"Title": f"{store.config.name}: {name}"}
        )
    fig.clear()
    return fig_dir / f"{name}.png"


def _xval_lines(s: dict) -> list[str]:
    """The cross-validation table: the ankle angle against the pendulum's."""
    from experiments.report import _table, fmt

    out: list[str] = []
    if s["xval"]:
        out += ["### Ankle angle against the pendulum model (foot flat)", ""]
        out += [
            _table(
                (
                    "controller",
                    "ankle",
                    "q̇0",
                    "equiv. q̇0",
                    "peak |q| [rad]",
                    "max |Δq| [rad]",
                    "max |Δq| / peak",
                    "first 1 s",
                    "foot rotation [rad]",
                    "x_cop pendulum [m]",
                    "CoP MuJoCo [m]",
                ),
                [
                    (
                        r["controller"],
                        _ankle(r["elastic"]),
                        fmt(r["qdot0"], "+g"),
                        fmt(r.get("equivalent_qdot0"), ".4f"),
                        fmt(r.get("peak_q_pendulum"), ".4f"),
                        fmt(r.get("max_deviation"), ".2e"),
                        fmt(100 * r["relative_deviation"], ".2f") + " %"
                        if r.get("relative_deviation") is not None
                        else "—",
                        fmt(100 * r["relative_deviation_early"], ".2f") + " %"
                        if r.get("relative_deviation_early") is not None
                        else "—",
                        fmt(r.get("foot_lift"), ".2e"),
                        f"[{fmt(r.get('pendulum_min_x_cop'), '.4f')}, "
                        f"{fmt(r.get('pendulum_max_x_cop'), '.4f')}]",
                        f"[{fmt(r.get('mujoco_min_cop'), '.4f')}, "
                        f"{fmt(r.get('mujoco_max_cop'), '.4f')}]",
                    )
                    for r in s["xval"]
                ],
            ),
            "",
        ]
        for key, what in (
            ("relative_deviation", "over the whole run"),
            ("relative_deviation_early", "in the first second"),
        ):
            worst = {
                el: max(
                    (
                        r[key]
                        for r in s["xval"]
                        if r.get("status") == "ok" and bool(r["elastic"]) == el
                    ),
                    default=None,
                )
                for el in (False, True)
            }
            out += [
                f"Largest deviation relative to the peak angle {what}: "
                + ", ".join(
                    f"{_ankle(el)} {fmt(100 * w, '.2f')} %"
                    for el, w in worst.items()
                    if w is not None
                )
                + ".",
                "",
            ]
    return out


def _onset_lines(s: dict) -> list[str]:
    """The onset table: the impact at which the foot starts to rotate, MuJoCo and pendulum."""
    from experiments.report import _table, fmt

    out: list[str] = []
    if s["onset"]:
        out += ["### Impact at which the foot starts to rotate", ""]
        out += [
            f"MuJoCo: the largest impact whose contact CoP stays "
            f"{fmt(1000 * s['onset'][0].get('cop_margin', math.nan), 'g')} mm inside the "
            "sole's edge (bisection, no saturation; beyond it the foot pivots on the edge), "
            "with the foot rotation just below and above. Pendulum, eq. 2: x_cop = u/(m g) "
            "reaches d1 (−d2) after the initial velocity q̇0 (the paper's model). Pendulum, "
            "flat foot: the CoP of the foot under the same 10 ms force pulse, with the "
            "foot's weight, the ankle height and the vertical acceleration "
            "(`sim.study.foot_cop`).",
            "",
        ]
        out += [
            "Where the flat-foot model stops holding also depends on friction: the "
            "10 ms pulse is mostly carried by the ground (the ankle's horizontal force is "
            "about (1 − m l²/I) F), and once that exceeds μ (m + m_f) g the foot slides and "
            'rocks and its CoP swings to the edges, whatever the controller. "Slip" is '
            'that impact on the pendulum (`sim.study.pendulum_slip`); "flat foot" is '
            "the smaller of the two.",
            "",
        ]
        out += [
            _table(
                (
                    "controller",
                    "ankle",
                    "μ",
                    "direction",
                    "MuJoCo [rad/s]",
                    "foot rotation below / above [rad]",
                    "eq. 2 [rad/s]",
                    "MuJoCo / eq. 2",
                    "CoP at edge [rad/s]",
                    "slip [rad/s]",
                    "flat foot [rad/s]",
                    "MuJoCo / flat foot",
                ),
                [
                    (
                        r["controller"],
                        _ankle(r["elastic"]),
                        fmt(r.get("friction"), "g"),
                        _SIDE[r["direction"]],
                        fmt(r.get("mujoco"), ".4f"),
                        f"{fmt(r.get('foot_lift_lo'), '.2g')} / "
                        f"{fmt(r.get('foot_lift_hi'), '.2g')}",
                        fmt(r.get("pendulum"), ".4f"),
                        _ratio(r.get("mujoco"), r.get("pendulum")),
                        fmt(r.get("pendulum_foot"), ".4f"),
                        fmt(r.get("pendulum_slip"), ".4f"),
                        fmt(r.get("pendulum_flat"), ".4f"),
                        _ratio(r.get("mujoco"), r.get("pendulum_flat")),
                    )
                    for r in s["onset"]
                    if r.get("status") == "ok"
                ],
            ),
            "",
        ]
    return out


def _monte_carlo_lines(s: dict, val) -> list[str]:
    """The Monte Carlo table: survival and peak power per controller under model error."""
    from experiments.report import _table, fmt

    out: list[str] = []
    if s["monte_carlo"]:
        mc = val.monte_carlo
        out += ["### Robustness: Monte Carlo", ""]
        if mc is not None:
            out += [
                f"{s['monte_carlo_samples']} samples at q̇0 = {mc.qdot0:+g} rad/s, "
                f"{mc.duration or val.duration:g} s runs "
                f"({_ankle(mc.elastic)} ankle, saturation {'on' if mc.saturate else 'off'}"
                f"): m, l, I_c × U(1 ± {mc.mass:g}, {mc.com_height:g}, {mc.inertia:g}), "
                f"friction U({mc.friction[0]:g}, {mc.friction[1]:g}), K_p × "
                f"U(1 ± {mc.spring:g}), velocity noise σ = {mc.noise:g} rad/s, delay "
                f"U(0, {mc.delay:g}) s; seed {mc.seed}. Gains stay nominal.",
                "",
            ]
        out += [
            _table(
                (
                    "controller",
                    "survived",
                    "rate (95 % CI)",
                    "peak link power [W] median [p5, p95]",
                    "peak motor power [W] median [p5, p95]",
                ),
                [
                    (
                        n,
                        f"{d['survived']}/{d['samples']}",
                        f"{fmt(100 * d['rate'], '.0f')} % [{fmt(100 * d['rate_ci95'][0], '.0f')}"
                        f", {fmt(100 * d['rate_ci95'][1], '.0f')}]",
                        f"{fmt(d['power_link']['median'], '.3g')} "
                        f"[{fmt(d['power_link']['p5'], '.3g')}, "
                        f"{fmt(d['power_link']['p95'], '.3g')}]",
                        f"{fmt(d['power_motor']['median'], '.3g')} "
                        f"[{fmt(d['power_motor']['p5'], '.3g')}, "
                        f"{fmt(d['power_motor']['p95'], '.3g')}]",
                    )
                    for n, d in s["monte_carlo"].items()
                ],
            ),
            "",
        ]
    return out


def report_section(store: RunStore) -> list[str]:
    """The report's "MuJoCo validation" section (Markdown lines), with its figures.

    Empty if the config has no ``validation`` section; a note if it was not run.
    """
    from experiments.report import fmt

    val = store.config.validation
    if val is None:
        return []
    out = ["## MuJoCo validation: the claims with real foot contact", ""]
    if not (store.root / VALIDATION_DIR).is_dir():
        return [
            *out,
            "*validation/ is missing: the validation stage did not run (is the `sim` "
            'extra installed? `pip install -e ".[sim]"`).*',
            "",
        ]
    s = summarize(store)
    robot = store.read_json(f"{VALIDATION_DIR}/robot.json") or {}
    if robot:
        out += [
            "Robot: "
            + ", ".join(
                f"{k} = {fmt(v, 'g') if isinstance(v, float) else v}" for k, v in robot.items()
            )
            + ".",
            "",
        ]
    out += [
        "Impacts are the pendulum's equivalent initial velocity q̇0 [rad/s]; MuJoCo gets the "
        "impulse I q̇0 / l at the CoM height, as a 10 ms force pulse. The pendulum is the "
        "sin q plant under the same gains and the same pulse.",
        "",
    ]
    out += _claims(s)
    if s["errors"]:
        out += [
            f"**{len(s['errors'])} job(s) failed with an error:** "
            + "; ".join(e.splitlines()[0] for e in s["errors"][:5]),
            "",
        ]
    out += _xval_lines(s)
    out += _onset_lines(s)
    if s["recovery"]:
        out += _recovery_lines(s, val)
    if s["power"]:
        out += _power_lines(s, val)
    out += _monte_carlo_lines(s, val)
    figs = _validation_figures(store, s)
    for name, png in figs.items():
        rel = png.relative_to(store.root).as_posix()
        out += [f"![{name}]({rel})", "", f"*{name}* ([PDF]({rel[:-4]}.pdf))", ""]
    note = store.read_json(f"{VALIDATION_DIR}/render.json")
    if note and note.get("rendered"):
        out += [
            f"Rendered impacts at q̇0 = {fmt(note.get('qdot0'), '+g')} rad/s (rigid ankle), "
            "frames at t = " + ", ".join(f"{t:g}" for t in note["rendered"][0]["times"]) + " s:",
            "",
        ]
        for r in note["rendered"]:
            out += [
                f"![{r['controller']}]({r['file']})",
                "",
                f"*{r['controller']}: {r['reason']}.*",
                "",
            ]
    elif note:
        out += [f"*{note.get('message', '')}*", ""]
    return out


def _span(values: list[float], spec: str = ".0f", scale: float = 100.0) -> str:
    from experiments.report import fmt

    v = [x * scale for x in values if x is not None and math.isfinite(x)]
    if not v:
        return "—"
    lo, hi = min(v), max(v)
    a, b = fmt(lo, spec), fmt(hi, spec)
    return a if a == b else f"{a} to {b}"


def _claims(s: dict) -> list[str]:
    """The paper's claims next to what the simulator says (computed from the summary)."""
    out = ["**In short.**", ""]
    pw = [r for r in s["power"] if r.get("status") == "ok" and r.get("kind") == "regulator"]
    if pw:

        def red(key: str, elastic: bool) -> str:
            return _span(
                [-r.get(f"{key}_reduction", math.nan) for r in pw if bool(r["elastic"]) == elastic]
            )

        out += [
            f"- Peak power of (14) against the LQR at the same impact (paper: about −50 %): "
            f"pendulum {red('pendulum_peak_power', False)} %, MuJoCo rigid ankle "
            f"{red('peak_power_link', False)} %, elastic ankle at the link "
            f"{red('peak_power_link', True)} % and at the motor "
            f"{red('peak_power_motor', True)} %."
        ]
    rec = [r for r in s["recovery"] if r.get("status") == "ok"]
    pend = {r["name"]: r for r in (s.get("pendulum_recovery") or {}).get("rows", [])}
    fb = [r for r in rec if r["kind"] != "optimal" and r["direction"] > 0]
    if fb and pend:
        free = [pend[r["controller"]]["forward"] for r in fb if r["controller"] in pend]
        sat = [pend[r["controller"]]["forward_saturated"] for r in fb if r["controller"] in pend]
        cap = (s.get("pendulum_recovery") or {}).get("capture_bounds", [None, None])[1]
        out += [
            f"- Largest survivable forward impact of the feedback laws: MuJoCo "
            f"{_span([r['lo'] for r in fb], '.2f', 1.0)} rad/s (either ankle, with or "
            f"without saturation), the pendulum with saturation "
            f"{_span(sat, '.2f', 1.0)}"
            f" and its capture bound {_span([cap], '.2f', 1.0)}; the pendulum's "
            f"x_cop-in-the-foot criterion without saturation says "
            f"{_span(free, '.2f', 1.0)}. With real contact the CoP cannot leave the "
            "sole: the foot tips a little and lands again, so that criterion is "
            "conservative, and the contact itself saturates the torque."
        ]
    opt = [r for r in rec if r["kind"] == "optimal"]
    if opt:
        best = max(r["lo"] for r in opt)
        smallest = min((st for r in opt for st in [r.get("hi")] if st is not None), default=None)
        out += [
            f"- u* replayed open loop: the largest impact survived is "
            f"{_span([best], '.3f', 1.0)} rad/s"
            + (
                f" (it fell even at {_span([smallest], '.3f', 1.0)} rad/s)"
                if best == 0 and smallest is not None
                else ""
            )
            + ": the open-loop optimum does not carry over; on the unstable pendulum any "
            "mismatch (finite pulse, foot, spring) grows like e^{ωt}."
        ]
    mc = s.get("monte_carlo") or {}
    if mc:
        out += [
            "- Monte Carlo survival: "
            + ", ".join(f"{n} {d['survived']}/{d['samples']}" for n, d in mc.items())
            + "."
        ]
    return [*out, ""] if len(out) > 2 else []


def _ratio(a: Any, b: Any) -> str:
    from experiments.report import fmt

    return fmt(a / b, ".3f") if a is not None and b else "—"


def _recovery_lines(s: dict, val) -> list[str]:
    from experiments.report import _table, fmt

    out = ["### Largest survivable impact", ""]
    pend = s.get("pendulum_recovery") or {}
    prow = {r["name"]: r for r in pend.get("rows", [])}
    cap = pend.get("capture_bounds") or [None, None]
    out += [
        f"MuJoCo: largest impact after which the robot has not fallen within "
        f"{val.recovery.duration or val.duration:g} s (bisection, tolerance "
        f"{fmt(val.recovery.tol, 'g')} rad/s; the "
        f"foot may rotate and land again). Pendulum (sin q): x_cop stays in the foot and the "
        f"state settles (`fitting.recoverable_impact_table`); for u* the capture bound "
        f"({fmt(cap[0], '.4f')}, {fmt(cap[1], '.4f')}) rad/s. Saturation clips the torque "
        f"to [−m g d2, m g d1] (eq. 11).",
        "",
    ]
    rows, reasons = [], {}
    keyed = {
        (r["controller"], r["direction"], r["saturate"], bool(r["elastic"])): r
        for r in s["recovery"]
        if r.get("status") == "ok"
    }
    names = list(dict.fromkeys(r["controller"] for r in s["recovery"] if "controller" in r))
    for name in names:
        for d in (1, -1):
            for sat in (False, True):
                cells = []
                for el in (False, True):
                    r = keyed.get((name, d, sat, el))
                    if r is None:
                        cells.append("—")
                        continue
                    v = fmt(d * r["lo"], "+.3f")
                    cells.append(v if r["bracketed"] else f"≥ {v}")
                    if r.get("hi_reason"):
                        reasons.setdefault(r["hi_reason"].split(" at ")[0], []).append(name)
                if all(c == "—" for c in cells):
                    continue
                p = prow.get(name) or (
                    prow.get("open-loop optimum (box): capture") if name.startswith("u*") else None
                )
                key = ("forward" if d > 0 else "backward") + ("_saturated" if sat else "")
                pv = fmt(p.get(key), "+.3f") if p else "—"
                rows.append((name, _SIDE[d], "on" if sat else "off", pv, *cells))
    out += [
        _table(
            ("controller", "direction", "saturation", "pendulum", "MuJoCo rigid", "MuJoCo elastic"),
            rows,
        ),
        "",
    ]
    if reasons:
        out += [
            "Why MuJoCo runs just above the bracket failed: "
            + "; ".join(f"{k} ({len(v)}×)" for k, v in sorted(reasons.items()))
            + ".",
            "",
        ]
    return out


def _power_lines(s: dict, val) -> list[str]:
    from experiments.report import _table, fmt

    out = [f"### Peak power of (14) against the LQR at q̇0 = {val.power_qdot0:+g} rad/s", ""]

    def cell(r: dict, k: str) -> str:
        red = r.get(f"{k}_reduction")
        tail = f" ({fmt(-100 * red, '+.0f')} %)" if red is not None and r["kind"] != "lqr" else ""
        return fmt(r.get(k), ".3g") + tail

    rows = []
    by = {(r["controller"], bool(r["elastic"])): r for r in s["power"] if r.get("status") == "ok"}
    names = list(dict.fromkeys(r["controller"] for r in s["power"] if "controller" in r))
    for n in names:
        rig, ela = by.get((n, False)), by.get((n, True))
        rows.append(
            (
                n,
                cell(rig, "pendulum_peak_power") if rig else "—",
                cell(rig, "peak_power_link") if rig else "—",
                cell(ela, "peak_power_link") if ela else "—",
                cell(ela, "peak_power_motor") if ela else "—",
            )
        )
    out += [
        "Peak |q̇ τ| [W] and its change against the LQR. The paper claims about −50 % for "
        "(14) in the pendulum model.",
        "",
    ]
    out += [
        _table(
            (
                "controller",
                "pendulum",
                "MuJoCo rigid (link)",
                "MuJoCo elastic (link)",
                "MuJoCo elastic (motor)",
            ),
            rows,
        ),
        "",
    ]
    return out
