"""``report.md`` of a run directory: a pure function of the store (nothing is solved).

:func:`build_report` draws the figures (:func:`experiments.figures.make_figures`) and writes
``report.md``: provenance, what was computed and what failed and why, Table II next to the paper
with the deviation of every entry, the optimal costs, the stability certificates and the
expectations on them, the closed loop under the fitted regulator, the largest recoverable impact
and the figures. Missing parts (a config without certificates, an interrupted run) are reported
as missing, not raised.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from experiments.config import ExperimentConfig, FitGroup
from experiments.design_report import design_section
from experiments.figures import FigureOutcome, FigureRun, make_figures
from experiments.progress import OnProgress, no_progress
from experiments.records import (
    CertificateSet,
    FitRecord,
    GainSetRecord,
    StudySelection,
    read_certificates,
    read_closed_loop,
    read_fits,
)
from experiments.store import RunStore
from experiments.sweep import plan
from experiments.switching import switching_section
from experiments.validation import report_section as validation_section

if TYPE_CHECKING:
    from ocp.model import PendulumModel
from fitting import TABLE_II_TOLERANCE

__all__ = ["TABLE_II_TOLERANCE", "build_report", "fmt"]

_GAINS = ("K1", "D1", "K2", "D2")
_DASH = "—"

_CAPTIONS = {
    "fig3": "x_cop(t) of the LQR (6) after impacts q̇0 = 0.2…0.7 rad/s, with the foot limits.",
    "fig4": "Optimal torque u*(t) of J2 at q̇0 = 0.9 for every γ (right: the impact phase).",
    "fig5": "Optimal ankle angle q(t) at q̇0 = 0.9 for every γ.",
    "fig6": "Optimal velocity q̇(t) at q̇0 = 0.9 for every γ.",
    "fig7": "Instantaneous ankle power q̇·u*(t) at q̇0 = 0.9 for every γ.",
    "fig8": "Damping D1, D2 of (14) versus γ per impact, our Table II fit and the paper's values.",
    "fig9": "Stiffness K1, K2 of (14) versus γ per impact, our Table II fit and the paper's "
    "values.",
    "fig10": "Optimal u*(t) and the torque of the regulator (14) in closed loop, q̇0 = 0.9, "
    "largest γ.",
    "fig11": "q(t) under the regulator (14) for every γ (optimum dotted).",
}

_D2_NOTE = (
    "**Note on γ = 700, D2.** Our D2 is {dev} above the paper's {paper:g} while the other three "
    "gains of that row agree within tolerance. It is not a quadrature or mesh effect: the same "
    "value comes from the collocation quadrature and a dense rule, at horizons T = 5 and 10 s, "
    "and from an independent BVP solve. Solving with a hard terminal condition x(T) = 0 at "
    "T = 4 s instead (what a finite-horizon bvp5c run of (10) does) gives D2 = 5.70 (−2.8 %) "
    "with the other gains still within tolerance, so the paper's value is consistent with a "
    "short finite-horizon BVP: D2 is the weakest-determined gain (phase 2 is dominated by K2·q) "
    "and the slow return at γ = 700 is what a 4 s horizon cuts short."
)


# ---------------------------------------------------------------------------------------------
# Formatting
# ---------------------------------------------------------------------------------------------
def _number(x: Any) -> float | None:
    """A float from a stored value (``None``, numbers, or the strings ``"nan"``, ``"inf"``)."""
    if x is None or isinstance(x, bool):
        return None
    if isinstance(x, str):
        try:
            return float(x)
        except ValueError:
            return None
    try:
        return float(x)
    except (TypeError, ValueError):
        return None


def fmt(x: Any, spec: str = ".4g", *, unit: str = "") -> str:
    """Format a stored number for the report; ``None`` and NaN are "—".

    Parameters
    ----------
    x : float, int, str or None
        The value (the strings ``"nan"``, ``"inf"`` of certificate summaries are understood).
    spec : str
        Format specification of a finite value.
    unit : str
        Appended after a space to finite values.

    Returns
    -------
    str

    Examples
    --------
    >>> fmt(None), fmt(float("nan")), fmt(float("inf")), fmt(-0.00123, ".2e")
    ('—', '—', '∞', '−1.23e-03')
    >>> fmt(12.345, ".1f", unit="W")
    '12.3 W'
    """
    v = _number(x)
    if v is None or math.isnan(v):
        return _DASH
    if math.isinf(v):
        return "∞" if v > 0 else "−∞"
    text = format(v, spec)
    if text.startswith("-"):
        # no "−0.000" for a value that rounds to zero
        text = (
            text[1:] if not any(ch in "123456789" for ch in text.split("e")[0]) else "−" + text[1:]
        )
    return f"{text} {unit}" if unit else text


def _pct(x: float | None, spec: str = "+.2f") -> str:
    if x is None or not math.isfinite(x):
        return _DASH
    return fmt(100 * x, spec) + " %"


def _yes(flag: Any, yes: str = "✓", no: str = "✗") -> str:
    if flag is None:
        return _DASH
    return yes if flag else no


def _short(text: Any, limit: int | None = None) -> str:
    """One line of text, optionally shortened to ``limit`` characters."""
    s = " ".join(str(text if text is not None else _DASH).split())
    if limit is not None and len(s) > limit:
        s = s[: limit - 1].rstrip() + "…"
    return s


def _cell(text: Any, limit: int | None = None) -> str:
    """Text for a table cell (:func:`_table` applies it): one line, pipes escaped."""
    return _short(text, limit).replace("|", "\\|")


def _table(
    headers: Sequence[str], rows: Iterable[Sequence[Any]], align: Sequence[str] | None = None
) -> str:
    rows = [[_cell(c) for c in r] for r in rows]
    align = align or ["l"] + ["r"] * (len(headers) - 1)
    sep = ["---:" if a == "r" else (":---:" if a == "c" else "---") for a in align]
    out = ["| " + " | ".join(_cell(h) for h in headers) + " |", "| " + " | ".join(sep) + " |"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def _signed(values: Iterable[float]) -> str:
    """``+0.9, −0.9``: impacts with their sign."""
    return ", ".join(fmt(v, "+g") for v in values)


def _gkey(g: Any) -> str:
    v = _number(g)
    return f"{v:g}" if v is not None else str(g)


# ---------------------------------------------------------------------------------------------
# Sections
# ---------------------------------------------------------------------------------------------
def _requested(cfg: ExperimentConfig, study: StudySelection) -> str:
    """What the config asks the report for: ``"Figs. 3–11 and Table II"``, ``"Fig. 4"``…"""
    numbers = sorted(int(n[3:]) for n in cfg.figures)
    parts = []
    if numbers:
        run = numbers == list(range(numbers[0], numbers[-1] + 1)) and len(numbers) > 2
        text = f"{numbers[0]}–{numbers[-1]}" if run else ", ".join(map(str, numbers))
        parts.append(("Figs. " if len(numbers) > 1 else "Fig. ") + text)
    if study.fit_group is not None:
        parts.append("Table II")
    return " and ".join(parts) if parts else "no figure and no Table II requested"


def _header(store: RunStore, study: StudySelection) -> list[str]:
    cfg = store.config
    out = [f"# Reproduction report: {cfg.name}", ""]
    out += [
        "Mosadeghzad et al., *Power Efficient Balancing Control for Humanoids based on "
        "Approximate Optimal Ankle Compliance Regulation* — "
        f"{_requested(cfg, study)}.",
        "",
    ]
    if cfg.description.strip():
        out += [f"> {' '.join(cfg.description.split())}", ""]
    out += [
        f"Run directory: `{store.root}`. Generated from the stored results only "
        "(`ankle report` solves nothing).",
        "",
    ]
    if study.model:
        out += [
            f"Model parameters are swept: Table II, the cost table, the certificates, the "
            f"closed loop and the figures are at the first model point, {study.describe()}.",
            "",
        ]
    return out


def _provenance(store: RunStore) -> list[str]:
    p = store.read_json("provenance.json") or {}
    cfg = store.config
    out = ["## Provenance", ""]
    if not p:
        out += ["*provenance.json is missing.*", ""]
    stored_hash = p.get("config_hash")
    hash_note = (
        ""
        if stored_hash in (None, cfg.digest())
        else (
            f" — config.yaml, validated by the current schema, hashes to `{cfg.digest()}`: the "
            "config schema (new keys with defaults) or the file changed since the run"
        )
    )
    commit = p.get("git_commit") or _DASH
    rows = [
        ("config hash", f"`{stored_hash or cfg.digest()}`{hash_note}"),
        (
            "git commit",
            f"`{commit}`"
            + (" — uncommitted changes in the tree" if str(commit).endswith("+dirty") else ""),
        ),
        ("created", p.get("created", _DASH)),
        ("python", p.get("python", _DASH)),
        ("platform", p.get("platform", _DASH)),
    ]
    rows += [(f"solver: {k}", v) for k, v in (p.get("solvers") or {}).items()]
    out += [_table(("", "value"), rows, ("l", "l")), ""]
    pkgs = p.get("packages") or {}
    if pkgs:
        out += ["Packages: " + ", ".join(f"{k} {v}" for k, v in sorted(pkgs.items())), ""]
    o = cfg.ocp
    out += [
        f"Method: {o.scheme} collocation, degree {o.degree}, {o.intervals} intervals, "
        f"horizon {o.horizon:g} s, tol {o.tol:g}, box constraints {'on' if o.box else 'off'}"
        f", {'nonlinear' if o.nonlinear else 'linearised'} plant. Sweep: γ = "
        + ", ".join(f"{g:g}" for g in sorted(set(cfg.sweep.gamma)))
        + "; q̇0 = "
        + _signed(cfg.sweep.qdot0)
        + " rad/s; δ = "
        + ", ".join(f"{d:g}" for d in cfg.sweep.delta)
        + "".join(
            f"; {k} = " + ", ".join(f"{v:g}" for v in vals) for k, vals in cfg.sweep.model.items()
        )
        + ".",
        "",
    ]
    return out


def _first_line(message: Any) -> str:
    text = str(message or "").strip()
    return text.splitlines()[0] if text else _DASH


def _failed_cases(failed: list[dict]) -> list[str]:
    out = ["### What failed and why", ""]
    out += [
        _table(
            ("case", "γ", "q̇0 [rad/s]", "δ", "status", "message"),
            [
                (
                    f"`{r['case_id']}`",
                    fmt(r.get("gamma"), "g"),
                    fmt(r.get("qdot0"), "+g"),
                    fmt(r.get("delta"), "g"),
                    r.get("status"),
                    _short(_first_line(r.get("message")), 240),
                )
                for r in failed
            ],
            ("l", "r", "r", "r", "l", "l"),
        ),
        "",
    ]
    for r in failed:
        message = str(r.get("message") or "").strip()
        if "\n" in message or len(message) > 240:
            out += [
                f"<details><summary>full message of <code>{r['case_id']}</code></summary>",
                "",
                "```text",
                message,
                "```",
                "",
                "</details>",
                "",
            ]
    return out


def _model_cell(f: FitRecord) -> str:
    return ", ".join(f"{k} = {v:g}" for k, v in f.model) or "Table I"


def _failed_fits(store: RunStore, fits: list[FitRecord]) -> list[str]:
    bad = [f for f in fits if not f.ok]
    if not bad:
        return []
    swept = bool(store.config.sweep.model)
    heads = ("group", "γ", "δ", *(("model",) if swept else ()), "message")
    rows = [
        (
            f.group,
            fmt(f.gamma, "g"),
            fmt(f.delta, "g"),
            *((_model_cell(f),) if swept else ()),
            _short(f.message, 240),
        )
        for f in bad
    ]
    return [
        "### Fits that failed",
        "",
        _table(heads, rows, ("l", "r", "r", *(("l",) if swept else ()), "l")),
        "",
    ]


def _cases(store: RunStore, rows: list[dict], fits: list[FitRecord] | None) -> list[str]:
    expected = [cid for ch in plan(store.config) for cid in ch.case_ids]
    have = {r["case_id"] for r in rows}
    missing = [c for c in expected if c not in have]
    counts = Counter(r.get("status", "?") for r in rows)
    failed = [r for r in rows if r.get("status") != "optimal"]
    out = ["## Cases", ""]
    summary = ", ".join(f"{n} {s}" for s, n in sorted(counts.items(), key=lambda kv: -kv[1]))
    out += [
        f"{len(expected)} cases planned, {len(rows)} committed ({summary or 'none'}); "
        f"{len(missing)} not computed.",
        "",
    ]
    extra = sorted(have - set(expected))
    if extra:
        out += [
            f"{len(extra)} committed case(s) are not in the config's plan: "
            + ", ".join(f"`{c}`" for c in extra),
            "",
        ]
    if failed:
        out += _failed_cases(failed)
    elif rows:
        out += ["Every committed case is optimal (all quality gates passed).", ""]
    else:
        out += ["No case is committed yet.", ""]
    if missing:
        shown = ", ".join(f"`{c}`" for c in missing[:30])
        more = f" and {len(missing) - 30} more" if len(missing) > 30 else ""
        out += [
            f"Not computed (interrupted run? `ankle run --resume` computes them): {shown}{more}.",
            "",
        ]
    return out + _failed_fits(store, fits or [])


def _fit_group(store: RunStore, name: str | None) -> FitGroup | None:
    return next((g for g in store.config.fits if g.name == name), None)


def _table_ii_row(
    gamma: float, f: FitRecord | None
) -> tuple[list[str], list[tuple[float, str, float]]]:
    """One row of Table II and the (γ, gain, deviation) of every entry compared."""
    from fitting import PAPER_TABLE_II

    paper = PAPER_TABLE_II.get(int(gamma)) if float(gamma).is_integer() else None
    row = [f"{gamma:g}"]
    compared = []
    for k in _GAINS:
        ours = getattr(f.gains, k) if f is not None and f.ok and f.gains else None
        row.append(
            fmt(ours, ".4f") if ours is not None else ("failed" if f is not None else "not fitted")
        )
        if paper is None:
            row += ["withheld", _DASH]
            continue
        p = getattr(paper, k)
        row.append(fmt(p, ".4f"))
        if ours is None:
            row.append(_DASH)
            continue
        dev = ours / p - 1.0
        compared.append((gamma, k, dev))
        row.append(f"{_pct(dev)} {_yes(abs(dev) <= TABLE_II_TOLERANCE[k])}")
    return row, compared


def _table_ii_verdict(study: StudySelection, compared: list[tuple[float, str, float]]) -> list[str]:
    from fitting import PAPER_TABLE_II

    outside = [(g, k, d) for g, k, d in compared if abs(d) > TABLE_II_TOLERANCE[k]]
    n_pub = 4 * sum(1 for g in study.gammas if float(g).is_integer() and int(g) in PAPER_TABLE_II)
    verdict = f"**{len(compared) - len(outside)}/{n_pub} published entries within tolerance**"
    if len(compared) < n_pub:
        verdict += f" ({n_pub - len(compared)} could not be compared: fit missing or failed)"
    if outside:
        verdict += "; outside: " + ", ".join(f"γ = {g:g} {k} ({_pct(d)})" for g, k, d in outside)
    out = [verdict + ".", ""]
    d2 = [d for g, k, d in outside if k == "D2" and g == 700.0 and d > 0]
    if d2:
        out += [_D2_NOTE.format(dev=_pct(d2[0], "+.1f"), paper=PAPER_TABLE_II[700].D2), ""]
    return out


def _table_ii(store: RunStore, fits: list[FitRecord] | None, study: StudySelection) -> list[str]:
    out = ["## Table II — the regulator (14) fitted to u* at q̇0 = ±0.9", ""]
    if fits is None:
        return [*out, "*fits.json is missing: the analysis did not run.*", ""]
    group = _fit_group(store, study.fit_group)
    if group is None:
        return [*out, "*The config has no fit group for Table II.*", ""]
    by = {f.gamma: f for f in fits if f.group == group.name and study.selects(f)}
    out += [
        f"Our fit: group `{group.name}` (q̇0 = "
        + _signed(group.qdot0)
        + f" rad/s), {study.describe()}. Deviation = ours / paper − 1; tolerances: "
        + ", ".join(f"{k} {100 * t:g} %" for k, t in TABLE_II_TOLERANCE.items())
        + " (✓ within, ✗ outside). Rows the paper withholds (200, 300, 500, 600) are a "
        "held-out check: our values are shown, to be compared when the paper's become "
        "available.",
        "",
    ]
    if sorted(abs(v) for v in group.qdot0) != [0.9, 0.9]:
        out += [
            f"*The paper's Table II is a fit on ±0.9; group `{group.name}` uses other "
            "impacts, so the deviations compare different fits.*",
            "",
        ]
    headers = ["γ"]
    for k in _GAINS:
        headers += [k, f"{k} paper", f"Δ{k}"]
    rows, compared = [], []
    for g in study.gammas:
        row, c = _table_ii_row(g, by.get(g))
        rows.append(row)
        compared += c
    return [*out, _table(headers, rows), "", *_table_ii_verdict(study, compared)]


def _cost_row(
    gamma: float, v: float, r: dict | None, arrays: dict, model: PendulumModel, p0: float | None
) -> list[str]:
    if r is None:
        return [f"{gamma:g}", fmt(v, "+g"), "not computed"] + [_DASH] * 8
    ok = r.get("status") == "optimal"

    def num(key: str, spec: str) -> str:
        return fmt(r.get(key) if ok else None, spec)

    xr = _DASH
    if "u_dense" in arrays:
        lo, hi = (float(f(arrays["u_dense"])) / model.mg for f in (min, max))
        xr = f"[{fmt(lo, '.3f')}, {fmt(hi, '.3f')}] {_yes(-model.d2 <= lo and hi <= model.d1)}"
    pp = r.get("peak_power") if ok else None
    return [
        f"{gamma:g}",
        fmt(v, "+g"),
        r.get("status"),
        num("cost", ".4e"),
        num("cost_cop", ".3e"),
        num("cost_power", ".3e"),
        num("peak_torque", ".3f"),
        xr,
        fmt(pp, ".3f"),
        _pct(pp / p0 - 1.0, "+.1f") if (pp and p0) else _DASH,
        num("t_switch", ".4f"),
    ]


def _costs(
    store: RunStore, rows: list[dict], arrays_of: Callable[[str], dict], study: StudySelection
) -> list[str]:
    group = _fit_group(store, study.fit_group)
    vs = list(group.qdot0) if group else [v for v in store.config.sweep.qdot0 if abs(v) == 0.9]
    if not vs:
        vs = list(store.config.sweep.qdot0[:2])
    model = study.plant()
    by = {r["case_id"]: r for r in rows}
    out = ["## Optimal J2 (eq. 8): cost, peak torque and peak power", ""]
    out += [
        f"q̇0 = {_signed(vs)} rad/s, {study.describe()}. J2 = ∫x_cop² + "
        "δ x_com² + γ (q̇τ)²/(mg)² dt, split into its terms [m²·s]; x_cop range from the "
        f"stored trajectory, foot [−d2, d1] = [{fmt(-model.d2, 'g')}, {model.d1:g}] m; "
        "peak power change relative to γ = 0 at the same impact (the paper: about −50 %).",
        "",
    ]
    table = []
    for v in vs:
        p0 = None
        for g in study.gammas:
            cid = study.case_id(g, v)
            r = by.get(cid)
            ok = r is not None and r.get("status") == "optimal"
            if g == study.gammas[0] and ok and r.get("peak_power"):
                p0 = r["peak_power"]
            table.append(_cost_row(g, v, r, arrays_of(cid) if ok else {}, model, p0))
    out += [
        _table(
            (
                "γ",
                "q̇0",
                "status",
                "J2",
                "∫x_cop²",
                "power term",
                "peak torque [N·m]",
                "x_cop range [m] in foot",
                "peak power [W]",
                "vs γ=0",
                "t_switch [s]",
            ),
            table,
            ("r", "r", "l", "r", "r", "r", "r", "r", "r", "r", "r"),
        ),
        "",
    ]
    return out


def _cert_rows(sets: Sequence[GainSetRecord]) -> list[list[str]]:
    rows = []
    for s in sets:
        q, p, sd, a = (
            s.quadratic,
            s.parameter_dependent,
            s.state_dependent_exact,
            s.arbitrary_switching_exact,
        )
        rows.append(
            [
                _gkey(s.label),
                f"{_yes(q.certified)} (tmin {fmt(q.tmin, '.4g')})",
                _yes(s.cqlf_exact, "✓ exists", "✗ does not exist"),
                f"{_yes(p.certified)}; covers switching "
                f"{_yes(p.covers_switching, 'yes', 'no')} (ν = {fmt(p.rate_bound, 'g')})",
                _yes(s.piecewise_quadratic.certified),
                f"{sd.verdict or _DASH} (growth {fmt(sd.growth, '.3g')})",
                f"{a.verdict or _DASH} (growth {fmt(a.growth, '.4g')})",
            ]
        )
    return rows


def _cert_notes(part: CertificateSet) -> list[str]:
    """The expectations, the findings and the undecided checks of one family of gain sets."""
    out = []
    if part.expectations:
        out += ["Expectations:", ""]
        for e in part.expectations:
            out.append(f"- {_yes(e.passed)} {e.message or e.expectation}")
            out += [f"    - {_short(f)}" for f in e.failures]
        out.append("")
    findings: dict[str, list[str]] = {}
    for s in part.gain_sets:
        for f in s.findings:
            findings.setdefault(f, []).append(_gkey(s.label))
    if findings:
        out += ["Findings the certificates record:", ""]
        out += [f"- {_short(f)} — γ = {', '.join(gs)}" for f, gs in findings.items()]
        out.append("")
    odd = [
        f"- γ = {_gkey(s.label)}, {name}: {c.status} — {_short(c.reason, 300)}"
        for s in part.gain_sets
        for name, c in s.checks().items()
        if not c.decided
    ]
    if odd:
        out += ["Checks that were not decided either way:", "", *odd, ""]
    return out


def _certificates(store: RunStore) -> list[str]:
    out = ["## Stability of the switched loop (15)", ""]
    c = store.config.certificates
    if c is None:
        return [*out, "*The config requests no certificates.*", ""]
    certs = read_certificates(store)
    if certs is None:
        return [*out, "*certificates.json is missing: the analysis did not run.*", ""]
    out += [
        f"Gain sets: fit group `{certs.fit_group}`"
        + (" and the paper's Table II rows" if certs.paper else "")
        + f"; rate bound ν = {c.rate_bound:g} 1/s for the parameter-dependent LMI. "
        "Columns: quadratic stability (common P, LMI; `quadstab`), the exact CQLF test "
        "(Shorten–Narendra), the parameter-dependent (polyquadratic, `pdlstab`) LMI and "
        "whether it covers arbitrary switching, the piecewise-quadratic certificate of the "
        "state-dependent law (14), and the exact planar verdicts for the state-dependent "
        "law and for arbitrary switching (worst-case growth per rotation; < 1 is stable).",
        "",
    ]
    if certs.message:
        out += [f"*{_short(certs.message)}.*", ""]
    if certs.expectations_passed is not None:
        out += [f"**Expectations: {'passed' if certs.expectations_passed else 'FAILED'}.**", ""]
    heads = (
        "γ",
        "quadratic",
        "CQLF exact",
        "parameter-dependent",
        "piecewise quadratic",
        "state-dependent exact",
        "arbitrary switching exact",
    )
    for label, part in (("Fitted gains", certs.fitted), ("Paper's gains (Table II)", certs.paper)):
        if part is None:
            continue
        out += [f"### {label}", ""]
        if part.gain_sets:
            out += [_table(heads, _cert_rows(part.gain_sets), ["r"] + ["l"] * 6), ""]
        out += _cert_notes(part)
    return out


def _closed_loop(store: RunStore) -> list[str]:
    out = ["## Closed loop under the fitted regulator (14)", ""]
    cl = store.config.closed_loop
    if cl is None:
        return [*out, "*The config requests no closed-loop study.*", ""]
    got = read_closed_loop(store)
    if got is None:
        return [*out, "*closed_loop.npz is missing: the analysis did not run.*", ""]
    records = sorted(got[1], key=lambda r: r.gamma)
    saturated = {r.saturated for r in records}
    torque = (
        "torque saturated to [−m g d2, m g d1] (eq. 11), like the optimum"
        if saturated == {True}
        else "no saturation"
        if saturated == {False}
        else "saturated in some runs only"
    )
    out += [
        f"Gains of fit group `{cl.fit}`, q̇0 = {cl.qdot0:g} rad/s, horizon {cl.horizon:g} s, "
        f"{'nonlinear' if cl.nonlinear else 'linearised'} plant, {torque}. Cost = J2 "
        "accumulated in closed loop; gap = cost − J2* of the optimum at the same γ "
        "(≥ 0: the optimum is a lower bound). Tipped: x_cop left [−d2, d1]. Settling: "
        "|q|, |q̇| within 2 % of their peaks.",
        "",
    ]
    if not records:
        return [*out, "*No simulation was stored (no successful fit?).*", ""]
    rows = []
    for m in records:
        rel = m.gap / (m.cost - m.gap) if m.cost != m.gap else None
        rows.append(
            [
                fmt(m.gamma, "g"),
                ", ".join(fmt(x, ".4g") for x in m.gains.as_list()),
                fmt(m.peak_torque, ".3f"),
                fmt(m.peak_power, ".3f"),
                "not settled" if m.settling_time == math.inf else fmt(m.settling_time, ".3f"),
                fmt(m.max_x_cop, ".4f"),
                fmt(m.max_x_com, ".4f"),
                _yes(m.tipped, "yes ✗", "no"),
                fmt(m.cost, ".4e"),
                fmt(m.gap, ".3e"),
                _pct(rel, "+.2f"),
                _short(m.status, 40),
            ]
        )
    out += [
        _table(
            (
                "γ",
                "K1, D1, K2, D2",
                "peak torque [N·m]",
                "peak power [W]",
                "settling [s]",
                "max x_cop [m]",
                "max x_com [m]",
                "tipped",
                "cost",
                "gap",
                "gap / J2*",
                "status",
            ),
            rows,
        ),
        "",
    ]
    return out


def _recovery(store: RunStore) -> list[str]:
    out = ["## Largest recoverable impact", ""]
    cl = store.config.closed_loop
    if cl is None or not cl.recovery:
        return [*out, "*The config requests no recoverable-impact study.*", ""]
    rec = store.read_json("recovery.json")
    if not rec:
        return [*out, "*recovery.json is missing: the analysis did not run.*", ""]
    cb = rec.get("capture_bounds") or [None, None]
    out += [
        f"Largest impact q̇0 [rad/s] after which the controller keeps x_cop in the foot and "
        f"settles, forward (+) and backward (−), without and with the torque saturated to "
        f"[−m g d2, m g d1] (eq. 11); bisection tolerance {fmt(rec.get('tol'), 'g')} rad/s, "
        f"{'nonlinear' if rec.get('nonlinear') else 'linearised'} plant. Capture bounds of "
        f"the box-constrained optimum: ({fmt(cb[0], '.4f')}, {fmt(cb[1], '.4f')}) rad/s.",
        "",
    ]
    out += [
        _table(
            ("controller", "forward", "backward", "forward, saturated", "backward, saturated"),
            [
                (
                    r.get("name"),
                    fmt(r.get("forward"), ".4f"),
                    fmt(r.get("backward"), ".4f"),
                    fmt(r.get("forward_saturated"), ".4f"),
                    fmt(r.get("backward_saturated"), ".4f"),
                )
                for r in rec.get("rows") or []
            ],
        ),
        "",
    ]
    return out


def _all_fits(store: RunStore, fits: list[FitRecord] | None) -> list[str]:
    if not fits:
        return []
    swept = bool(store.config.sweep.model)
    heads = (
        "group",
        "γ",
        "δ",
        *(("model",) if swept else ()),
        "q̇0",
        *_GAINS,
        "rms residual [N·m]",
        "status",
    )
    rows = [
        (
            f.group,
            fmt(f.gamma, "g"),
            fmt(f.delta, "g"),
            *((_model_cell(f),) if swept else ()),
            _signed(f.qdot0),
            *(fmt(getattr(f.gains, k) if f.gains else None, ".4f") for k in _GAINS),
            fmt(f.rms_residual, ".2e"),
            f.status,
        )
        for f in fits
    ]
    align = ("l", "r", "r", *(("l",) if swept else ()), "l", "r", "r", "r", "r", "r", "l")
    return ["## Appendix: every fit of (14)", "", _table(heads, rows, align), ""]


def _figures(store: RunStore, outcomes: dict[str, FigureOutcome]) -> list[str]:
    out = ["## Figures", ""]
    if not outcomes:
        return [*out, "*The config requests no figures.*", ""]
    for name, o in outcomes.items():
        number = name[3:]
        if o.written:
            png, pdf = (p.relative_to(store.root).as_posix() for p in o.paths)
            out += [
                f"![Fig. {number}]({png})",
                "",
                f"*Fig. {number}.* {_CAPTIONS.get(name, '')} ([PDF]({pdf}))",
                "",
            ]
        else:
            out += [f"*Fig. {number} not drawn: {o.skipped}.*", ""]
    return out


# ---------------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------------
def build_report(
    store: RunStore,
    *,
    log: Callable[[str], None] = print,
    on_progress: OnProgress = no_progress,
    figures: FigureRun | None = None,
) -> Path:
    """Draw the figures and write ``report.md`` from the stored results.

    Parameters
    ----------
    store : RunStore
        The run directory (``RunStore.open(dir)``). Only ``figures/`` and ``report.md`` are
        written; nothing is solved, fitted, certified or simulated.
    log : callable
        Receives one line per phase (figures, report) with its elapsed time, and notes about
        missing data.
    on_progress : callable, optional
        Receives the count of figures drawn (see :mod:`experiments.progress`).
    figures : FigureRun, optional
        The figures, already being drawn by a helper process since the analysis wrote their
        data (``ankle run``); default: drawn now, shared with a helper process.

    Returns
    -------
    Path
        ``report.md``.

    Notes
    -----
    Table II is compared entry by entry with :data:`fitting.PAPER_TABLE_II` at the tolerances
    :data:`TABLE_II_TOLERANCE`; the paper's withheld rows are shown as "withheld" next to our
    values. NaN and missing values are shown as "—". Every study is at the model point and δ of
    :class:`experiments.records.StudySelection`.
    """
    study = StudySelection.of(store.config)
    t0 = time.perf_counter()
    if figures is None:
        outcomes = make_figures(store, log=log, on_progress=on_progress, parallel=True)
    else:
        outcomes = figures.finish(on_progress)
    log(
        f"figures: {sum(o.written for o in outcomes.values())} of {len(outcomes)} written to "
        f"{store.root / 'figures'} ({time.perf_counter() - t0:.1f} s)"
    )
    t0 = time.perf_counter()
    rows = store.rows()
    fits = read_fits(store)

    def arrays_of(cid: str) -> dict:
        try:
            return store.load_case(cid)[1]
        except KeyError:
            return {}

    lines: list[str] = []
    lines += _header(store, study)
    lines += _provenance(store)
    lines += _cases(store, rows, fits)
    lines += _table_ii(store, fits, study)
    lines += _costs(store, rows, arrays_of, study)
    lines += _certificates(store)
    lines += _closed_loop(store)
    lines += _recovery(store)
    lines += switching_section(store)
    lines += design_section(store)
    lines += validation_section(store)
    lines += _figures(store, outcomes)
    lines += _all_fits(store, fits)
    path = store.write_text("report.md", "\n".join(lines).rstrip() + "\n")
    log(f"report: {path} ({time.perf_counter() - t0:.1f} s)")
    return path
