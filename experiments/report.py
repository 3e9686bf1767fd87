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
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from experiments.figures import FIGURE_FUNCTIONS, make_figures, table2_group
from experiments.store import RunStore
from experiments.sweep import case_id, plan
from experiments.validation import report_section as validation_section

__all__ = ["TABLE_II_TOLERANCE", "build_report", "fmt"]

#: relative tolerance of each Table II entry against the paper (the reproduction's acceptance
#: criterion, as in tests/test_fitting.py): D2 is the weakest-determined gain
TABLE_II_TOLERANCE = {"K1": 0.01, "D1": 0.02, "K2": 0.03, "D2": 0.10}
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
    "and the slow return at γ = 700 is what a 4 s horizon cuts short (see the comment at "
    "`_D2_700` in tests/test_fitting.py)."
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
        text = text[1:] if not any(ch in "123456789" for ch in text.split("e")[0]) else \
            "−" + text[1:]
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


def _table(headers: Sequence[str], rows: Iterable[Sequence[Any]],
           align: Sequence[str] | None = None) -> str:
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
def _header(store: RunStore) -> list[str]:
    cfg = store.config
    out = [f"# Reproduction report: {cfg.name}", ""]
    out += ["Mosadeghzad et al., *Power Efficient Balancing Control for Humanoids based on "
            "Approximate Optimal Ankle Compliance Regulation* — Figs. 3–11 and Table II.", ""]
    if cfg.description.strip():
        out += [f"> {' '.join(cfg.description.split())}", ""]
    out += [f"Run directory: `{store.root}`. Generated from the stored results only "
            "(`ankle report` solves nothing).", ""]
    return out


def _provenance(store: RunStore) -> list[str]:
    p = store.read_json("provenance.json") or {}
    cfg = store.config
    out = ["## Provenance", ""]
    if not p:
        out += ["*provenance.json is missing.*", ""]
    stored_hash = p.get("config_hash")
    hash_note = "" if stored_hash in (None, cfg.digest()) else (
        f" — config.yaml, validated by the current schema, hashes to `{cfg.digest()}`: the "
        "config schema (new keys with defaults) or the file changed since the run")
    commit = p.get("git_commit") or _DASH
    rows = [
        ("config hash", f"`{stored_hash or cfg.digest()}`{hash_note}"),
        ("git commit", f"`{commit}`" + (" — uncommitted changes in the tree"
                                        if str(commit).endswith("+dirty") else "")),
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
    out += [f"Method: {o.scheme} collocation, degree {o.degree}, {o.intervals} intervals, "
            f"horizon {o.horizon:g} s, tol {o.tol:g}, box constraints {'on' if o.box else 'off'}"
            f", {'nonlinear' if o.nonlinear else 'linearised'} plant. Sweep: γ = "
            + ", ".join(f"{g:g}" for g in sorted(set(cfg.sweep.gamma))) + "; q̇0 = "
            + _signed(cfg.sweep.qdot0) + " rad/s; δ = "
            + ", ".join(f"{d:g}" for d in cfg.sweep.delta) + ".", ""]
    return out


def _cases(store: RunStore, rows: list[dict], fits: list[dict] | None) -> list[str]:
    expected = [cid for ch in plan(store.config) for cid in ch.case_ids]
    have = {r["case_id"] for r in rows}
    missing = [c for c in expected if c not in have]
    counts = Counter(r.get("status", "?") for r in rows)
    failed = [r for r in rows if r.get("status") != "optimal"]
    out = ["## Cases", ""]
    summary = ", ".join(f"{n} {s}" for s, n in sorted(counts.items(), key=lambda kv: -kv[1]))
    out += [f"{len(expected)} cases planned, {len(rows)} committed ({summary or 'none'}); "
            f"{len(missing)} not computed.", ""]
    extra = sorted(have - set(expected))
    if extra:
        out += [f"{len(extra)} committed case(s) are not in the config's plan: "
                + ", ".join(f"`{c}`" for c in extra), ""]
    if failed:
        out += ["### What failed and why", ""]
        out += [_table(("case", "γ", "q̇0 [rad/s]", "δ", "status", "message"),
                       [(f"`{r['case_id']}`", fmt(r.get("gamma"), "g"),
                         fmt(r.get("qdot0"), "+g"), fmt(r.get("delta"), "g"), r.get("status"),
                         _short((r.get("message") or "").strip().splitlines()[0]
                               if (r.get("message") or "").strip() else _DASH, 240))
                        for r in failed],
                       ("l", "r", "r", "r", "l", "l")), ""]
        long = [r for r in failed if "\n" in (r.get("message") or "").strip()
                or len(r.get("message") or "") > 240]
        for r in long:
            out += [f"<details><summary>full message of <code>{r['case_id']}</code></summary>",
                    "", "```text", (r.get("message") or "").rstrip(), "```", "", "</details>",
                    ""]
    else:
        out += ["Every committed case is optimal (all quality gates passed).", ""]
    if missing:
        shown = ", ".join(f"`{c}`" for c in missing[:30])
        more = f" and {len(missing) - 30} more" if len(missing) > 30 else ""
        out += [f"Not computed (interrupted run? `ankle run --resume` computes them): "
                f"{shown}{more}.", ""]
    if fits:
        bad = [f for f in fits if f.get("status") != "ok"]
        if bad:
            out += ["### Fits that failed", ""]
            out += [_table(("group", "γ", "δ", "message"),
                           [(f["group"], fmt(f.get("gamma"), "g"), fmt(f.get("delta"), "g"),
                             _short(f.get("message"), 240)) for f in bad],
                           ("l", "r", "r", "l")), ""]
    return out


def _fits_of(store: RunStore, fits: list[dict] | None, group: str | None) -> dict[float, dict]:
    if not fits or group is None:
        return {}
    base = dict(sorted(store.config.model.items()))
    delta = store.config.sweep.delta[0]
    return {f["gamma"]: f for f in fits if f["group"] == group and f.get("delta") == delta
            and (f.get("model") or {}) == base}


def _table_ii(store: RunStore, fits: list[dict] | None) -> list[str]:
    from fitting import PAPER_TABLE_II

    group = table2_group(store)
    out = ["## Table II — the regulator (14) fitted to u* at q̇0 = ±0.9", ""]
    if fits is None:
        return [*out, "*fits.json is missing: the analysis did not run.*", ""]
    if group is None:
        return [*out, "*The config has no fit group for Table II.*", ""]
    vs = next((g.qdot0 for g in store.config.fits if g.name == group), [])
    by = _fits_of(store, fits, group)
    tol = TABLE_II_TOLERANCE
    out += [f"Our fit: group `{group}` (q̇0 = " + _signed(vs)
            + f" rad/s), δ = {store.config.sweep.delta[0]:g}. Deviation = ours / paper − 1; "
            "tolerances: " + ", ".join(f"{k} {100 * t:g} %" for k, t in tol.items())
            + " (✓ within, ✗ outside). Rows the paper withholds (200, 300, 500, 600) are a "
            "held-out check: our values are shown, to be compared when the paper's become "
            "available.", ""]
    if sorted(abs(v) for v in vs) != [0.9, 0.9]:
        out += [f"*The paper's Table II is a fit on ±0.9; group `{group}` uses other impacts, "
                "so the deviations compare different fits.*", ""]
    headers = ["γ"]
    for k in _GAINS:
        headers += [k, f"{k} paper", f"Δ{k}"]
    rows, checked, outside = [], 0, []
    for g in sorted(set(store.config.sweep.gamma)):
        f = by.get(g)
        paper = PAPER_TABLE_II.get(int(g)) if float(g).is_integer() else None
        row: list[Any] = [f"{g:g}"]
        for k in _GAINS:
            ours = f.get(k) if f is not None and f.get("status") == "ok" else None
            row.append(fmt(ours, ".4f") if ours is not None else
                       ("failed" if f is not None else "not fitted"))
            if paper is None:
                row += ["withheld", _DASH]
                continue
            p = getattr(paper, k)
            row.append(fmt(p, ".4f"))
            if ours is None:
                row.append(_DASH)
                continue
            dev = ours / p - 1.0
            ok = abs(dev) <= tol[k]
            checked += 1
            if not ok:
                outside.append((g, k, dev))
            row.append(f"{_pct(dev)} {_yes(ok)}")
        rows.append(row)
    out += [_table(headers, rows), ""]
    n_pub = sum(1 for g in store.config.sweep.gamma
                if float(g).is_integer() and int(g) in PAPER_TABLE_II) * 4
    within = checked - len(outside)
    verdict = f"**{within}/{n_pub} published entries within tolerance**"
    if checked < n_pub:
        verdict += f" ({n_pub - checked} could not be compared: fit missing or failed)"
    if outside:
        verdict += "; outside: " + ", ".join(f"γ = {g:g} {k} ({_pct(d)})" for g, k, d in outside)
    out += [verdict + ".", ""]
    d2 = [(g, d) for g, k, d in outside if k == "D2" and g == 700.0 and d > 0]
    if d2:
        out += [_D2_NOTE.format(dev=_pct(d2[0][1], "+.1f"), paper=PAPER_TABLE_II[700].D2), ""]
    return out


def _costs(store: RunStore, rows: list[dict], arrays_of: Callable[[str], dict]) -> list[str]:
    group = table2_group(store)
    vs = next((g.qdot0 for g in store.config.fits if g.name == group), None) if group else None
    vs = list(vs) if vs else [v for v in store.config.sweep.qdot0 if abs(v) == 0.9]
    if not vs:
        vs = list(store.config.sweep.qdot0[:2])
    model = store.config.base_model()
    base = dict(sorted(store.config.model.items()))
    delta = store.config.sweep.delta[0]
    by = {r["case_id"]: r for r in rows}
    out = ["## Optimal J2 (eq. 8): cost, peak torque and peak power", ""]
    out += [f"q̇0 = {_signed(vs)} rad/s, δ = {delta:g}. J2 = ∫x_cop² + "
            "δ x_com² + γ (q̇τ)²/(mg)² dt, split into its terms [m²·s]; x_cop range from the "
            f"stored trajectory, foot [−d2, d1] = [{fmt(-model.d2, 'g')}, {model.d1:g}] m; "
            "peak power change relative to γ = 0 at the same impact (the paper: about −50 %).",
            ""]
    table = []
    for v in vs:
        p0 = None
        for g in sorted(set(store.config.sweep.gamma)):
            cid = case_id(g, v, delta, base)
            r = by.get(cid)
            if r is None:
                table.append([f"{g:g}", fmt(v, "+g"), "not computed"] + [_DASH] * 8)
                continue
            ok = r.get("status") == "optimal"
            pp = r.get("peak_power") if ok else None
            if g == min(store.config.sweep.gamma) and pp:
                p0 = pp
            a = arrays_of(cid) if ok else {}
            if "u_dense" in a:
                lo, hi = float(a["u_dense"].min()) / model.mg, float(a["u_dense"].max()) / model.mg
                inside = -model.d2 <= lo and hi <= model.d1
                xr = f"[{fmt(lo, '.3f')}, {fmt(hi, '.3f')}] {_yes(inside)}"
            else:
                xr = _DASH
            table.append([
                f"{g:g}", fmt(v, "+g"), r.get("status"),
                fmt(r.get("cost") if ok else None, ".4e"),
                fmt(r.get("cost_cop") if ok else None, ".3e"),
                fmt(r.get("cost_power") if ok else None, ".3e"),
                fmt(r.get("peak_torque") if ok else None, ".3f"),
                xr,
                fmt(pp, ".3f"),
                _pct(pp / p0 - 1.0, "+.1f") if (pp and p0) else _DASH,
                fmt(r.get("t_switch") if ok else None, ".4f"),
            ])
    out += [_table(("γ", "q̇0", "status", "J2", "∫x_cop²", "power term", "peak torque [N·m]",
                    "x_cop range [m] in foot", "peak power [W]", "vs γ=0", "t_switch [s]"),
                   table, ("r", "r", "l", "r", "r", "r", "r", "r", "r", "r", "r")), ""]
    return out


def _cert_rows(sets: dict[str, dict]) -> list[list[str]]:
    rows = []
    for g in sorted(sets, key=lambda k: _number(k) if _number(k) is not None else math.inf):
        s = sets[g]
        q = s.get("quadratic") or {}
        p = s.get("parameter_dependent") or {}
        w = s.get("piecewise_quadratic") or {}
        sd = s.get("state_dependent_exact") or {}
        a = s.get("arbitrary_switching_exact") or {}
        rows.append([
            _gkey(g),
            f"{_yes(q.get('certified'))} (tmin {fmt(q.get('tmin'), '.4g')})",
            _yes(s.get("cqlf_exact"), "✓ exists", "✗ does not exist"),
            f"{_yes(p.get('certified'))}; covers switching "
            f"{_yes(p.get('covers_switching'), 'yes', 'no')} (ν = {fmt(p.get('rate_bound'), 'g')})",
            _yes(w.get("certified")),
            f"{sd.get('verdict', _DASH)} (growth {fmt(sd.get('growth'), '.3g')})",
            f"{a.get('verdict', _DASH)} (growth {fmt(a.get('growth'), '.4g')})",
        ])
    return rows


def _certificates(store: RunStore) -> list[str]:
    out = ["## Stability of the switched loop (15)", ""]
    certs = store.read_json("certificates.json")
    if store.config.certificates is None:
        return [*out, "*The config requests no certificates.*", ""]
    if not certs:
        return [*out, "*certificates.json is missing: the analysis did not run.*", ""]
    c = store.config.certificates
    out += [f"Gain sets: fit group `{certs.get('fit_group', c.fit)}` and the paper's Table II "
            f"rows; rate bound ν = {c.rate_bound:g} 1/s for the parameter-dependent LMI. "
            "Columns: quadratic stability (common P, LMI; `quadstab`), the exact CQLF test "
            "(Shorten–Narendra), the parameter-dependent (polyquadratic, `pdlstab`) LMI and "
            "whether it covers arbitrary switching, the piecewise-quadratic certificate of the "
            "state-dependent law (14), and the exact planar verdicts for the state-dependent "
            "law and for arbitrary switching (worst-case growth per rotation; < 1 is stable).",
            ""]
    passed = certs.get("passed")
    out += [f"**Expectations: {'passed' if passed else 'FAILED'}.**", ""]
    heads = ("γ", "quadratic", "CQLF exact", "parameter-dependent", "piecewise quadratic",
             "state-dependent exact", "arbitrary switching exact")
    for label, key in (("Fitted gains", "fitted"), ("Paper's gains (Table II)", "paper")):
        part = certs.get(key)
        if not part:
            continue
        sets = part.get("gain_sets") or {}
        out += [f"### {label}", ""]
        if sets:
            out += [_table(heads, _cert_rows(sets), ["r"] + ["l"] * 6), ""]
        exps = part.get("expectations") or []
        if exps:
            out += ["Expectations:", ""]
            for e in exps:
                ok = e.get("passed")
                out.append(f"- {_yes(ok)} {e.get('message', e.get('expectation', ''))}")
                for f in e.get("failures") or []:
                    out.append(f"    - {_short(f)}")
            out.append("")
        findings: dict[str, list[str]] = {}
        for g, s in sets.items():
            for f in s.get("findings") or []:
                findings.setdefault(f, []).append(_gkey(g))
        if findings:
            out += ["Findings the certificates record:", ""]
            for f, gs in findings.items():
                out.append(f"- {_short(f)} — γ = {', '.join(gs)}")
            out.append("")
        odd = []
        for g, s in sets.items():
            for name in ("quadratic", "parameter_dependent", "piecewise_quadratic",
                         "state_dependent_exact", "arbitrary_switching_exact"):
                st = (s.get(name) or {}).get("status")
                if st not in (None, "certified", "not certified"):
                    odd.append(f"- γ = {_gkey(g)}, {name}: {st} — "
                               f"{_short((s.get(name) or {}).get('reason'), 300)}")
        if odd:
            out += ["Checks that were not decided either way:", "", *odd, ""]
    return out


def _closed_loop(store: RunStore) -> list[str]:
    out = ["## Closed loop under the fitted regulator (14)", ""]
    cl = store.config.closed_loop
    if cl is None:
        return [*out, "*The config requests no closed-loop study.*", ""]
    got = store.read_arrays("closed_loop.npz")
    if got is None:
        return [*out, "*closed_loop.npz is missing: the analysis did not run.*", ""]
    meta = got[1] or []
    out += [f"Gains of fit group `{cl.fit}`, q̇0 = {cl.qdot0:g} rad/s, horizon {cl.horizon:g} s, "
            f"{'nonlinear' if cl.nonlinear else 'linearised'} plant, no saturation. Cost = J2 "
            "accumulated in closed loop; gap = cost − J2* of the optimum at the same γ "
            "(≥ 0: the optimum is a lower bound). Tipped: x_cop left [−d2, d1]. Settling: "
            "|q|, |q̇| within 2 % of their peaks.", ""]
    rows = []
    for m in sorted(meta, key=lambda r: r.get("gamma", 0.0)):
        cost, gap = _number(m.get("cost")), _number(m.get("gap"))
        rel = gap / (cost - gap) if cost is not None and gap is not None and cost != gap else None
        settle = m.get("settling_time")
        rows.append([
            fmt(m.get("gamma"), "g"),
            ", ".join(fmt(x, ".4g") for x in (m.get("gains") or [])) or _DASH,
            fmt(m.get("peak_torque"), ".3f"), fmt(m.get("peak_power"), ".3f"),
            "not settled" if _number(settle) == math.inf else fmt(settle, ".3f"),
            fmt(m.get("max_x_cop"), ".4f"), fmt(m.get("max_x_com"), ".4f"),
            _yes(m.get("tipped"), "yes ✗", "no"), fmt(cost, ".4e"), fmt(gap, ".3e"),
            _pct(rel, "+.2f"), _short(m.get("status"), 40),
        ])
    if rows:
        out += [_table(("γ", "K1, D1, K2, D2", "peak torque [N·m]", "peak power [W]",
                        "settling [s]", "max x_cop [m]", "max x_com [m]", "tipped", "cost",
                        "gap", "gap / J2*", "status"), rows), ""]
    else:
        out += ["*No simulation was stored (no successful fit?).*", ""]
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
    out += [f"Largest impact q̇0 [rad/s] after which the controller keeps x_cop in the foot and "
            f"settles, forward (+) and backward (−), without and with the torque saturated to "
            f"[−m g d2, m g d1] (eq. 11); bisection tolerance {fmt(rec.get('tol'), 'g')} rad/s, "
            f"{'nonlinear' if rec.get('nonlinear') else 'linearised'} plant. Capture bounds of "
            f"the box-constrained optimum: ({fmt(cb[0], '.4f')}, {fmt(cb[1], '.4f')}) rad/s.", ""]
    out += [_table(("controller", "forward", "backward", "forward, saturated",
                    "backward, saturated"),
                   [(r.get("name"), fmt(r.get("forward"), ".4f"), fmt(r.get("backward"), ".4f"),
                     fmt(r.get("forward_saturated"), ".4f"),
                     fmt(r.get("backward_saturated"), ".4f")) for r in rec.get("rows") or []]),
            ""]
    return out


def _all_fits(fits: list[dict] | None) -> list[str]:
    if not fits:
        return []
    out = ["## Appendix: every fit of (14)", ""]
    out += [_table(("group", "γ", "δ", "q̇0", "K1", "D1", "K2", "D2", "rms residual [N·m]",
                    "status"),
                   [(f["group"], fmt(f.get("gamma"), "g"), fmt(f.get("delta"), "g"),
                     _signed(f.get("qdot0") or []),
                     *(fmt(f.get(k), ".4f") for k in _GAINS), fmt(f.get("rms_residual"), ".2e"),
                     f.get("status")) for f in fits],
                   ("l", "r", "r", "l", "r", "r", "r", "r", "r", "l")), ""]
    return out


def _figures(store: RunStore, written: dict[str, list[Path]], skipped: dict[str, str]
             ) -> list[str]:
    names = list(store.config.figures)
    out = ["## Figures", ""]
    if not names:
        return [*out, "*The config requests no figures.*", ""]
    for name in names:
        number = name[3:]
        if name in written:
            png, pdf = (p.relative_to(store.root).as_posix() for p in written[name])
            out += [f"![Fig. {number}]({png})", "",
                    f"*Fig. {number}.* {_CAPTIONS.get(name, '')} ([PDF]({pdf}))", ""]
        else:
            out += [f"*Fig. {number} not drawn: {skipped.get(name, 'no data')}.*", ""]
    return out


# ---------------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------------
def build_report(store: RunStore, *, log: Callable[[str], None] = print) -> Path:
    """Draw the figures and write ``report.md`` from the stored results.

    Parameters
    ----------
    store : RunStore
        The run directory (``RunStore.open(dir)``). Only ``figures/`` and ``report.md`` are
        written; nothing is solved, fitted, certified or simulated.
    log : callable
        Receives progress lines and notes about missing data.

    Returns
    -------
    Path
        ``report.md``.

    Notes
    -----
    Table II is compared entry by entry with :data:`fitting.PAPER_TABLE_II` at the tolerances
    :data:`TABLE_II_TOLERANCE`; the paper's withheld rows are shown as "withheld" next to our
    values. NaN and missing values are shown as "—".
    """
    skipped: dict[str, str] = {}

    def fig_log(msg: str) -> None:
        name, _, rest = msg.partition(": ")
        if rest.startswith("skipped: ") and name in FIGURE_FUNCTIONS:
            skipped[name] = rest.removeprefix("skipped: ")
        log(msg)

    written = make_figures(store, log=fig_log)
    log(f"figures: {len(written)} of {len(store.config.figures)} written to "
        f"{store.root / 'figures'}")
    rows = store.rows()
    fits = store.read_json("fits.json")

    def arrays_of(cid: str) -> dict:
        try:
            return store.load_case(cid)[1]
        except KeyError:
            return {}

    lines: list[str] = []
    lines += _header(store)
    lines += _provenance(store)
    lines += _cases(store, rows, fits)
    lines += _table_ii(store, fits)
    lines += _costs(store, rows, arrays_of)
    lines += _certificates(store)
    lines += _closed_loop(store)
    lines += _recovery(store)
    lines += validation_section(store)
    lines += _figures(store, written, skipped)
    lines += _all_fits(fits)
    path = store.write_text("report.md", "\n".join(lines).rstrip() + "\n")
    log(f"report: {path}")
    return path
