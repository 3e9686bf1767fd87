"""The closed-loop design study of a run: ``design.json``, its report section and figure.

At every γ of the Table II fit group the regression fit (the paper's method) and the gains that
minimise the closed-loop J2 of (14) (:func:`fitting.design_from_optima`) are compared on their
cost gap to J2*, peak power, largest recoverable impact and certificates; the sensitivity bands
of the regression are worked out at the largest γ. Runs only with ``design: {enabled: true}``
in the config (it adds about a minute to the paper sweep).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from experiments.progress import OnProgress, no_progress
from experiments.store import RunStore

__all__ = ["analyse_design", "design_section"]

_FILE = "design.json"
_FIGURE = "figures/design_bands.png"


def _enabled(store: RunStore) -> bool:
    d = getattr(store.config, "design", None)
    return bool(d is not None and d.enabled)


def analyse_design(
    store: RunStore,
    *,
    log: Callable[[str], None] = lambda s: None,
    on_progress: OnProgress = no_progress,
) -> None:
    """Compute the design study from the stored optimal trajectories into ``design.json``
    (``on_progress("design", done, total)`` counts the γ)."""
    if not _enabled(store):
        return
    import time

    from experiments.pipeline import stored_result
    from experiments.records import StudySelection
    from fitting import (
        PAPER_TABLE_II,
        design_from_optima,
        recoverable_impact_table,
        sensitivity_bands,
    )
    from stability import certify

    t0 = time.perf_counter()
    study = StudySelection.of(store.config)
    group = next((f for f in store.config.fits if f.name == study.fit_group), None)
    if group is None:
        store.write_json(_FILE, {"message": "no Table II fit group: no design study"})
        return
    model = study.plant()
    done = store.completed()
    rows, band = [], None
    for gamma in study.gammas:
        on_progress("design", len(rows), len(study.gammas))
        ids = [study.case_id(gamma, v) for v in group.qdot0]
        res = [stored_result(store, i) for i in ids if i in done]
        if len(res) != len(ids) or not all(r.ok for r in res):
            rows.append({"gamma": gamma, "message": "no optimal trajectory for every impact"})
            continue
        d = design_from_optima(res)
        reg_cert = certify(d.initial, model=model)
        rec = recoverable_impact_table(
            model,
            {"regression": d.initial, "design": d.gains},
            include_open_loop=False,
            nonlinear=store.config.ocp.nonlinear,
        ).as_dict()["rows"]
        s = d.summary()
        s["regression_certificates"] = {
            "quadratic": bool(reg_cert.quadratic.certified),
            "parameter_dependent": bool(reg_cert.parameter_dependent.certified),
            "state_dependent_exact": reg_cert.state_dependent_exact.verdict.value,
        }
        s["recovery"] = {r["name"]: r for r in rec}
        rows.append(s)
        if gamma == max(study.gammas):
            band = sensitivity_bands(res).summary()
            band["gamma"] = gamma
            paper = PAPER_TABLE_II.get(int(gamma)) if float(gamma).is_integer() else None
            band["paper"] = (
                None
                if paper is None
                else dict(zip(("K1", "D1", "K2", "D2"), paper.as_tuple(), strict=True))
            )
    on_progress("design", len(rows), len(study.gammas))
    store.write_json(
        _FILE, {"fit_group": group.name, "qdot0": list(group.qdot0), "rows": rows, "bands": band}
    )
    log(
        f"design: {sum('K1' in r for r in rows)}/{len(rows)} gammas "
        f"({time.perf_counter() - t0:.1f} s)"
    )


def _num(x: Any, spec: str) -> str:
    return "—" if x is None or not math.isfinite(float(x)) else format(float(x), spec)


def _yes(v: Any) -> str:
    return {True: "✓", False: "✗"}.get(v, str(v) if v is not None else "—")


def _recovery_cell(row: dict) -> str:
    return (
        _num(row["forward"], ".3f")
        + " / "
        + _num(row["backward"], ".3f")
        + " (sat. "
        + _num(row["forward_saturated"], ".3f")
        + " / "
        + _num(row["backward_saturated"], ".3f")
        + ")"
    )


def _figure(store: RunStore, band: dict) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fams = ("nodes", "switch_window", "horizon", "impacts", "finite_horizon")
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    try:
        for k, name in enumerate(("K2", "D2")):
            for j, fam in enumerate(fams):
                vs = [v for v in band["variants"] if v["family"] == fam]
                if vs:
                    ax[k].plot(
                        [v[name] for v in vs],
                        [100 * v["relative_cost"] for v in vs],
                        "o^sdv"[j],
                        label=fam.replace("_", " "),
                        alpha=0.75,
                    )
            ax[k].axvline(band["baseline"][name], color="k", lw=1, label="ours (integral)")
            if band.get("paper"):
                ax[k].axvline(band["paper"][name], color="C3", ls="--", lw=1, label="paper")
            ax[k].set_xlabel(f"{name} of the fit")
            ax[k].set_ylabel("closed-loop J2 vs ours [%]")
        ax[1].legend(fontsize=7)
        fig.suptitle(f"Sensitivity of the regression gains, γ = {band['gamma']:g}")
        fig.tight_layout()
        (store.root / "figures").mkdir(exist_ok=True)
        fig.savefig(store.root / _FIGURE, dpi=120)
    finally:
        plt.close(fig)
    return True


def design_section(store: RunStore) -> list[str]:
    """Report lines of the design study (none if the config does not enable it)."""
    if not _enabled(store):
        return []
    data = store.read_json(_FILE)
    out = ["## Closed-loop-optimal gains against the regression fit", ""]
    if not data or "rows" not in data:
        return [*out, f"*{_FILE} is missing: the design study did not run.*", ""]
    out += [
        f"Fit group `{data['fit_group']}` (q̇0 = "
        + ", ".join(f"{v:+g}" for v in data["qdot0"])
        + " rad/s). *Regression*: (14) "
        "fitted to u* by least squares in time (Table II). *Design*: the gains minimising "
        "Σ J2 of the law itself in closed loop, started from the regression and returned only "
        "if no worse on that objective; every cost is an independent simulation. Gap = "
        "closed-loop Σ J2 / Σ J2* − 1. Recovery: largest forward / backward impact [rad/s] "
        "(with the torque saturated to the foot in brackets). Certificates: quadratic "
        "(CQLF) / parameter-dependent / exact state-dependent.",
        "",
    ]
    head = [
        "γ",
        "regression gains",
        "gap",
        "design gains",
        "gap",
        "P_peak reg/des [W]",
        "recovery reg",
        "recovery des",
        "certs reg",
        "certs des",
        "status",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in data["rows"]:
        if "K1" not in r:
            lines.append(
                f"| {r['gamma']:g} | "
                + " | ".join(["—"] * (len(head) - 2))
                + f" | {r.get('message', '')} |"
            )
            continue
        opt = r["optimal_cost"]
        rg = r["regression_gains"]
        rec = r["recovery"]
        rc, dc = r["regression_certificates"], r.get("certificates", {})
        peaks = [i["peak_power"] for i in r["impacts"]]
        peaks0 = [i["regression_peak_power"] for i in r["impacts"]]
        lines.append(
            "| "
            + " | ".join(
                [
                    f"{r['gamma']:g}",
                    ", ".join(_num(rg[k], ".4g") for k in ("K1", "D1", "K2", "D2")),
                    _num(100 * (r["regression_cost"] / opt - 1), "+.3f") + " %",
                    ", ".join(_num(r[k], ".4g") for k in ("K1", "D1", "K2", "D2")),
                    _num(100 * (r["cost"] / opt - 1), "+.3f") + " %",
                    _num(max(peaks0), ".3g") + " / " + _num(max(peaks), ".3g"),
                    _recovery_cell(rec["regression"]),
                    _recovery_cell(rec["design"]),
                    " ".join(_yes(rc.get(k)) for k in ("quadratic", "parameter_dependent"))
                    + " "
                    + str(rc.get("state_dependent_exact")),
                    " ".join(_yes(dc.get(k)) for k in ("quadratic", "parameter_dependent"))
                    + " "
                    + str(dc.get("state_dependent_exact")),
                    r["status"],
                ]
            )
            + " |"
        )
    out += [*lines, ""]
    band = data.get("bands")
    if band:
        out += _band_lines(band)
        try:
            if _figure(store, band):
                out += [f"![bands]({_FIGURE})", ""]
        except Exception as exc:  # a figure must not lose the report's numbers
            out += [f"*figure not drawn: {exc}*", ""]
    return out


def _band_lines(band: dict) -> list[str]:
    g = band["gamma"]
    out = [
        f"### How far the regression gains can be trusted (γ = {g:g})",
        "",
        "Each gain refitted under the fit's hidden choices: 10 ms nodes at seeded random "
        "offsets instead of the integral, ±5 ms around the switch removed, shorter "
        "integration horizons, one impact instead of the pool, and the optimum of a 4 s "
        "horizon with x(T) = 0 (a finite-horizon BVP, as the paper likely solved). Cost "
        "columns: closed-loop "
        "Σ J2 with only that gain moved to the band's end, relative to ours; harmless = "
        f"below {100 * band['flat_cost']:.3g} % (a tenth of the regression's gap to J2*).",
        "",
    ]
    head = ["gain", "ours", "paper", "band", "cost at low", "cost at high", "harmless"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    paper = band.get("paper") or {}
    for k in ("K1", "D1", "K2", "D2"):
        lo, hi = band["bands"][k]
        cl, ch = band["band_cost"][k]
        lines.append(
            "| "
            + " | ".join(
                [
                    k,
                    _num(band["baseline"][k], ".4g"),
                    _num(paper.get(k), ".4g"),
                    f"[{_num(lo, '.4g')}, {_num(hi, '.4g')}]",
                    _num(100 * cl, "+.3f") + " %",
                    _num(100 * ch, "+.3f") + " %",
                    _yes(band["harmless"][k]),
                ]
            )
            + " |"
        )
    out += [*lines, ""]
    d2 = band["bands"]["D2"]
    win = [v for v in band["variants"] if v["family"] == "switch_window"]
    nodes = [v["D2"] for v in band["variants"] if v["family"] == "nodes"]
    text = (
        f"Worked example, D2 at γ = {g:g}: ours {band['baseline']['D2']:.4g}, band "
        f"[{d2[0]:.4g}, {d2[1]:.4g}]"
    )
    if paper.get("D2") is not None:
        inside = d2[0] <= paper["D2"] <= d2[1]
        text += f", the paper's {paper['D2']:.4g} {'inside' if inside else 'OUTSIDE'} it"
    if nodes:
        text += (
            f"; 10 ms nodes alone give {min(nodes):.4g} to {max(nodes):.4g} depending only "
            "on where the nodes fall"
        )
    if win:
        text += f"; without ±5 ms around the switch {win[0]['D2']:.4g}"
    out += [text + ". " + " ".join(band.get("notes", [])), ""]
    return out
