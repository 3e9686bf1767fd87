"""The paper's figures (Figs. 3–11), drawn from a run directory only: nothing is solved here.

Each ``figN(store)`` returns a :class:`matplotlib.figure.Figure` built without pyplot (no global
state, no GUI backend; PNG and PDF go through Agg and the PDF backend), and
:func:`make_figures` writes ``figures/<name>.png`` and ``.pdf`` for every figure the config asks
for. A figure whose data is missing (the config did not request that part, or every case it needs
failed) raises :class:`FigureDataError` from ``figN`` and is skipped, with a note, by
:func:`make_figures`; a figure that misses only some curves is drawn with the missing ones named
on the plot.

Colours: γ is keyed to one colormap (viridis) over the sweep's γ range in every figure, with a
discrete colorbar whose ticks are the swept γ; the impact size q̇0 (Figs. 3, 8, 9) uses other
colours, in a legend.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib import colormaps, rc_context
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.colors import BoundaryNorm, ListedColormap, Normalize
from matplotlib.figure import Figure

from experiments._figure_run import FigureOutcome, FigureRun
from experiments.config import FitGroup
from experiments.progress import OnProgress, no_progress
from experiments.records import (
    ClosedLoopRecord,
    FitRecord,
    StudySelection,
    read_closed_loop,
    read_fits,
)
from experiments.store import RunStore

__all__ = [
    "FIGURE_FUNCTIONS",
    "FigureDataError",
    "FigureOutcome",
    "FigureRun",
    "fig3",
    "fig4",
    "fig5",
    "fig6",
    "fig7",
    "fig8",
    "fig9",
    "fig10",
    "fig11",
    "gamma_colors",
    "make_figures",
]

_LOG = logging.getLogger(__name__)

#: colormap of γ, shared by every figure: viridis without its palest 12 % (the yellow end
#: has too little contrast on white for a thin line)
GAMMA_CMAP = ListedColormap(colormaps["viridis"](np.linspace(0.0, 0.88, 256)), name="viridis_γ")
#: figure size of a single-panel figure [in] and PNG resolution [dpi]
_SIZE = (6.4, 4.0)
_DPI = 150
#: a curve is "still moving" while it exceeds this share of the largest value in the figure;
#: the time window ends (with a margin) when every curve has stayed below it
_WINDOW_SHARE = 0.05

Log = Callable[[str], None]


class FigureDataError(LookupError):
    """The run directory lacks the data a figure needs (not requested, or every case failed)."""


# ---------------------------------------------------------------------------------------------
# Data access (stored data only)
# ---------------------------------------------------------------------------------------------
def _study(store: RunStore) -> StudySelection:
    return StudySelection.of(store.config)


@dataclass(frozen=True)
class _Case:
    gamma: float
    row: dict
    arrays: dict[str, np.ndarray]


def _optimal_cases(store: RunStore, qdot0: float) -> tuple[list[_Case], list[str]]:
    """The optimal cases at ``qdot0`` for every swept γ, and a note per γ without one."""
    cases, missing = [], []
    done = store.completed()
    study = _study(store)
    for g in study.gammas:
        cid = study.case_id(g, qdot0)
        if cid not in done:
            missing.append(f"γ={g:g} (not computed)")
            continue
        row, arrays = store.load_case(cid)
        if row.get("status") != "optimal" or "t_dense" not in arrays:
            missing.append(f"γ={g:g} ({row.get('status', '?')})")
            continue
        cases.append(_Case(g, row, arrays))
    return cases, missing


def _closed_loop(store: RunStore) -> tuple[dict[str, np.ndarray], list[ClosedLoopRecord]]:
    got = read_closed_loop(store)
    if store.config.closed_loop is None or got is None:
        raise FigureDataError(
            "no closed-loop simulations (closed_loop.npz; the config has no "
            "closed_loop section or the analysis did not run)"
        )
    return got


def _fits(store: RunStore) -> list[FitRecord]:
    fits = read_fits(store)
    if not fits:
        raise FigureDataError("no fits (fits.json is missing or empty)")
    study = _study(store)
    return [f for f in fits if study.selects(f)]


# ---------------------------------------------------------------------------------------------
# Styling helpers
# ---------------------------------------------------------------------------------------------
def gamma_colors(gammas: Sequence[float]) -> dict[float, tuple]:
    """Colour of each γ: (truncated) viridis over ``[min γ, max γ]`` of the sweep.

    Parameters
    ----------
    gammas : sequence of float
        The swept γ.

    Returns
    -------
    dict
        γ -> RGBA.

    Examples
    --------
    >>> c = gamma_colors([0.0, 350.0, 700.0])
    >>> c[0.0] != c[700.0]
    True
    """
    gs = sorted(set(gammas))
    lo, hi = gs[0], gs[-1]
    norm = Normalize(lo, hi) if hi > lo else Normalize(lo - 1.0, hi + 1.0)
    return {g: GAMMA_CMAP(norm(g)) for g in gs}


def _gamma_colorbar(fig: Figure, ax: Axes | Sequence[Axes], gammas: Sequence[float]) -> None:
    """A discrete colorbar: one block per swept γ, in the colour of its curves."""
    gs = sorted(set(gammas))
    colors = gamma_colors(gs)
    if len(gs) == 1:
        edges = [gs[0] - 0.5, gs[0] + 0.5]
    else:
        mids = [(a + b) / 2 for a, b in itertools.pairwise(gs)]
        edges = [gs[0] - (mids[0] - gs[0]), *mids, gs[-1] + (gs[-1] - mids[-1])]
    sm = ScalarMappable(
        norm=BoundaryNorm(edges, len(gs)), cmap=ListedColormap([colors[g] for g in gs])
    )
    cb = fig.colorbar(sm, ax=ax, ticks=gs, pad=0.02, fraction=0.05)
    cb.set_label("γ (power weight of J2, eq. 8)")
    cb.ax.set_yticklabels([f"{g:g}" for g in gs])


def _qdot0_style(v: float, values: Iterable[float]) -> dict[str, Any]:
    """Colour by |q̇0| (tab10, in increasing |q̇0|), solid for +q̇0, dashed for −q̇0."""
    mags = sorted({abs(x) for x in values})
    color = colormaps["tab10"](mags.index(abs(v)) % 10)
    return {
        "color": color,
        "linestyle": "-" if v > 0 else "--",
        "marker": "o" if v > 0 else "s",
        "markersize": 3.5,
    }


def _num(x: float, fmt: str = ".3g") -> str:
    """A number for a label, with a typographic minus."""
    return format(x, fmt).replace("-", "−")


def _new_figure(size: tuple[float, float] = _SIZE) -> Figure:
    # constrained layout: the "tight layout" that also leaves room for colorbars and legends
    return Figure(figsize=size, layout="constrained")


def _window(
    curves: Iterable[tuple[np.ndarray, np.ndarray]],
    *,
    share: float = _WINDOW_SHARE,
    step: float = 0.5,
    minimum: float = 1.0,
) -> float:
    """End of the time window [s]: when every curve has settled below ``share`` of the peak.

    The peak is the largest ``|y|`` over all curves, so the window shows the whole transient
    of the slowest curve at the scale of the plot, with a 15 % margin, rounded up to ``step``
    and clipped to the data.
    """
    curves = [(np.asarray(t), np.asarray(y)) for t, y in curves]
    peak = max((np.nanmax(np.abs(y)) for _, y in curves if y.size), default=0.0)
    t_end = max((t[-1] for t, _ in curves if t.size), default=minimum)
    if not peak > 0:
        return float(t_end)
    last = 0.0
    for t, y in curves:
        big = np.nonzero(np.abs(y) > share * peak)[0]
        if big.size:
            last = max(last, t[min(big[-1] + 1, t.size - 1)])
    end = max(minimum, math.ceil(1.15 * last / step) * step)
    return float(min(end, t_end))


def _foot_limits(
    ax: Axes, lo: float, hi: float, *, unit: str, scale: float = 1.0, label: bool = True
) -> None:
    """The support polygon: ``x_cop`` in ``[-d2, d1]`` (or the torque ``mg·x_cop``, eq. 11)."""
    kw = {"color": "tab:red", "linewidth": 1.0, "linestyle": (0, (5, 3)), "zorder": 1}
    ax.axhline(hi * scale, **kw)
    ax.axhline(lo * scale, **kw)
    if label:
        pre = ("d1 = ", "−d2 = ") if unit == "m" else ("m g d1 = ", "−m g d2 = ")
        ax.annotate(
            f"foot edge: {pre[0]}{_num(hi * scale)} {unit}",
            xy=(1, hi * scale),
            xycoords=("axes fraction", "data"),
            xytext=(-3, 3),
            textcoords="offset points",
            ha="right",
            va="bottom",
            fontsize=7.5,
            color="tab:red",
        )
        ax.annotate(
            f"foot edge: {pre[1]}{_num(lo * scale)} {unit}",
            xy=(1, lo * scale),
            xycoords=("axes fraction", "data"),
            xytext=(-3, -3),
            textcoords="offset points",
            ha="right",
            va="top",
            fontsize=7.5,
            color="tab:red",
        )


def _xcop_axis(ax: Axes, mg: float) -> None:
    """A right-hand axis ``x_cop = u / (m g)`` [m] (eq. 2) on a torque plot."""
    sec = ax.secondary_yaxis("right", functions=(lambda u: u / mg, lambda x: x * mg))
    sec.set_ylabel("x_cop = u / mg [m]")


def _missing_note(ax: Axes, missing: Sequence[str], log: Log | None, what: str) -> None:
    if not missing:
        return
    text = "not shown: " + ", ".join(missing)
    ax.text(
        0.99,
        0.02,
        text,
        transform=ax.transAxes,
        ha="right",
        va="bottom",
        fontsize=7,
        color="0.3",
        wrap=True,
        zorder=5,
        bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "none", "pad": 1.5},
    )
    if log is not None:
        log(f"{what}: {text}")


def _finish(ax: Axes, *, t_end: float | None = None) -> None:
    if t_end is not None:
        ax.set_xlim(0.0, t_end)
    ax.grid(True, linewidth=0.4, alpha=0.5)
    ax.axhline(0.0, color="0.5", linewidth=0.6, zorder=0)


# ---------------------------------------------------------------------------------------------
# Fig. 3: the LQR after impacts of several sizes
# ---------------------------------------------------------------------------------------------
def fig3(store: RunStore, *, log: Log | None = None) -> Figure:
    """Fig. 3: ``x_cop(t)`` of the LQR (6) for the impacts of ``lqr_figure`` (0.2…0.7 rad/s).

    Parameters
    ----------
    store : RunStore
        A run directory with ``lqr.npz``.
    log : callable, optional
        Receives notes about missing data.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    FigureDataError
        If the run has no ``lqr.npz``.
    """
    got = store.read_arrays("lqr.npz")
    if store.config.lqr_figure is None or got is None:
        raise FigureDataError("no LQR data (lqr.npz; the config has no lqr_figure section)")
    arrays, meta = got
    model = store.config.base_model()  # the model of lqr.npz
    lqr = model.lqr(store.config.lqr_figure.delta)
    t = arrays["t"]
    values = [float(v) for v in (meta or {}).get("qdot0", store.config.lqr_figure.qdot0)]
    values = [v for v in values if f"v{v:g}_xcop" in arrays]
    if not values:
        raise FigureDataError("lqr.npz holds no x_cop curve")
    fig = _new_figure()
    ax = fig.add_subplot()
    cmap = colormaps["plasma"]
    for i, v in enumerate(sorted(values)):
        c = cmap(0.85 * i / max(len(values) - 1, 1))
        ax.plot(t, arrays[f"v{v:g}_xcop"], color=c, label=f"q̇0 = {v:g} rad/s")
    _foot_limits(ax, -model.d2, model.d1, unit="m")
    t_end = _window((t, arrays[f"v{v:g}_xcop"]) for v in values)
    _finish(ax, t_end=t_end)
    ax.set_ylim(-model.d2 * 1.35, model.d1 * 1.2)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("x_cop = τ / mg [m]")
    ax.set_title(
        f"Fig. 3 — LQR (6), δ = {store.config.lqr_figure.delta:g}: K = {lqr.K:.4g} "
        f"N·m/rad, D = {lqr.D:.4g} N·m·s/rad;\nx_cop(0⁺) = D q̇0 / mg stays in the "
        f"foot for q̇0 < mg d1 / D = {lqr.max_qdot0:.3f} rad/s",
        fontsize=9,
    )
    ax.legend(fontsize=8, ncols=2, loc="upper right", bbox_to_anchor=(1.0, 0.9))
    return fig


# ---------------------------------------------------------------------------------------------
# Figs. 4–7: the optimum of J2 at q̇0 = 0.9 for every γ
# ---------------------------------------------------------------------------------------------
def _optimal_data(store: RunStore) -> tuple[float, list[_Case], list[str]]:
    v = _study(store).impact
    cases, missing = _optimal_cases(store, v)
    if not cases:
        raise FigureDataError(f"no optimal case at q̇0 = {v:g} ({'; '.join(missing)})")
    return v, cases, missing


def _state_window(cases: Sequence[_Case]) -> float:
    """One time window for Figs. 4–6, so that they read side by side: the slowest of u, q, q̇."""
    return max(
        _window((c.arrays["t_dense"], y(c)) for c in cases)
        for y in (
            lambda c: c.arrays["u_dense"],
            lambda c: c.arrays["x_dense"][:, 0],
            lambda c: c.arrays["x_dense"][:, 1],
        )
    )


def _zoom_end(t_switch: Iterable[float | None], t_end: float) -> float:
    """End of the zoom on the impact: phase 1 and the switch (1.6 × the latest switch) [s]."""
    ts = [t for t in t_switch if t is not None and math.isfinite(t)]
    end = math.ceil(1.6 * max(ts) / 0.1) * 0.1 if ts else 0.5
    return min(max(end, 0.2), t_end)


def _time_panels(size: tuple[float, float] = (9.6, 4.2)) -> tuple[Figure, Axes, Axes]:
    """A figure with the whole transient (left) and a zoom on the impact (right)."""
    fig = _new_figure(size)
    ax, zoom = fig.subplots(1, 2, sharey=True, gridspec_kw={"width_ratios": [1.7, 1.0]})
    return fig, ax, zoom


def _optimal_figure(
    store: RunStore,
    log: Log | None,
    *,
    number: int,
    quantity: str,
    ylabel: str,
    series: Callable[[_Case], np.ndarray],
) -> tuple[Figure, Axes, list[_Case]]:
    v, cases, missing = _optimal_data(store)
    study = _study(store)
    colors = gamma_colors(study.gammas)
    fig = _new_figure()
    ax = fig.add_subplot()
    curves = []
    for c in cases:
        t, y = c.arrays["t_dense"], series(c)
        ax.plot(t, y, color=colors[c.gamma], linewidth=1.3)
        curves.append((t, y))
    # Figs. 5, 6 share the window of Fig. 4; the power (Fig. 7) is over much sooner
    t_end = _window(curves) if number == 7 else _state_window(cases)
    _finish(ax, t_end=t_end)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(
        f"Fig. {number} — optimal {quantity} of J2 (eq. 8), q̇0 = {v:g} rad/s, {study.describe()}",
        fontsize=9,
    )
    _gamma_colorbar(fig, ax, study.gammas)
    _missing_note(ax, missing, log, f"fig{number}")
    return fig, ax, cases


def fig4(store: RunStore, *, log: Log | None = None) -> Figure:
    """Fig. 4: optimal torque ``u*(t)`` [N·m] at q̇0 = 0.9 for every swept γ.

    Left the whole transient, right a zoom on the impact (phase 1 and the switch at q̇ = 0).
    The torque limits ``m g d1`` and ``−m g d2`` of the foot (eq. 11) are drawn, and the right
    axis reads the torque as ``x_cop`` (eq. 2).

    Parameters
    ----------
    store : RunStore
        A run directory with the optimal cases at the closed-loop impact.
    log : callable, optional
        Receives notes about missing curves.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    FigureDataError
        If no γ has an optimal case at that impact.
    """
    v, cases, missing = _optimal_data(store)
    study = _study(store)
    model = study.plant()
    gammas = study.gammas
    colors = gamma_colors(gammas)
    fig, ax, zoom = _time_panels()
    for c in cases:
        for a in (ax, zoom):
            a.plot(c.arrays["t_dense"], c.arrays["u_dense"], color=colors[c.gamma], linewidth=1.3)
    for a in (ax, zoom):
        _foot_limits(a, model.u_min, model.u_max, unit="N·m", label=a is ax)
    t_end = _state_window(cases)
    _finish(ax, t_end=t_end)
    _finish(zoom, t_end=_zoom_end((c.row.get("t_switch") for c in cases), t_end))
    _xcop_axis(zoom, model.mg)
    ax.set_ylabel("u* [N·m]")
    for a in (ax, zoom):
        a.set_xlabel("time [s]")
    zoom.set_title("impact phase (zoom)", fontsize=9)
    over = [c for c in cases if (c.row.get("peak_torque") or 0.0) > model.u_max]
    if over and not store.config.ocp.box:
        ax.text(
            0.98,
            0.80,
            "unconstrained optimum (ocp.box = false): u* > m g d1,\n"
            "x_cop leaves the foot for γ = " + ", ".join(f"{c.gamma:g}" for c in over),
            transform=ax.transAxes,
            ha="right",
            va="top",
            fontsize=7.5,
            color="tab:red",
        )
    fig.suptitle(
        f"Fig. 4 — optimal torque u* of J2 (eq. 8), q̇0 = {v:g} rad/s, {study.describe()}",
        fontsize=10,
    )
    _gamma_colorbar(fig, [ax, zoom], gammas)
    _missing_note(ax, missing, log, "fig4")
    return fig


def fig5(store: RunStore, *, log: Log | None = None) -> Figure:
    """Fig. 5: optimal ankle angle ``q(t)`` [rad] at q̇0 = 0.9 for every swept γ.

    Same window as Figs. 4 and 6. See :func:`fig4` for parameters and raises.
    """
    fig, _, _ = _optimal_figure(
        store,
        log,
        number=5,
        quantity="angle q",
        ylabel="q [rad]",
        series=lambda c: c.arrays["x_dense"][:, 0],
    )
    return fig


def fig6(store: RunStore, *, log: Log | None = None) -> Figure:
    """Fig. 6: optimal velocity ``q̇(t)`` [rad/s] at q̇0 = 0.9 for every swept γ.

    See :func:`fig4` for parameters and raises.
    """
    fig, _, _ = _optimal_figure(
        store,
        log,
        number=6,
        quantity="velocity q̇",
        ylabel="q̇ [rad/s]",
        series=lambda c: c.arrays["x_dense"][:, 1],
    )
    return fig


def fig7(store: RunStore, *, log: Log | None = None) -> Figure:
    """Fig. 7: instantaneous ankle power ``q̇ u*`` [W] at q̇0 = 0.9 for every swept γ.

    The peak power at the smallest and the largest γ is written on the plot (the paper: about
    50 % less). See :func:`fig4` for parameters and raises.
    """
    fig, ax, cases = _optimal_figure(
        store,
        log,
        number=7,
        quantity="power q̇·u*",
        ylabel="power q̇·u* [W]",
        series=lambda c: c.arrays["x_dense"][:, 1] * c.arrays["u_dense"],
    )
    peaks = [
        (c.gamma, c.row.get("peak_power")) for c in cases if c.row.get("peak_power") is not None
    ]
    if len(peaks) >= 2:
        (g0, p0), (g1, p1) = peaks[0], peaks[-1]
        ax.text(
            0.98,
            0.95,
            f"peak power {p0:.3g} W (γ = {g0:g}) → {p1:.3g} W (γ = {g1:g}), "
            f"{_num(100 * (p1 / p0 - 1), '+.0f')} %",
            transform=ax.transAxes,
            ha="right",
            va="top",
            fontsize=8,
        )
    return fig


# ---------------------------------------------------------------------------------------------
# Figs. 8, 9: fitted gains versus γ
# ---------------------------------------------------------------------------------------------
def _gain(f: FitRecord, name: str) -> float:
    """The gain ``name`` (``"K1"`` … ``"D2"``) of a successful fit."""
    assert f.gains is not None
    return getattr(f.gains, name)


def _mirror_gap(
    fits: list[FitRecord], singles: Sequence[FitGroup], names: Sequence[str]
) -> float | None:
    """Largest relative difference between the fits on +q̇0 and on −q̇0 (None if no pair)."""
    by = {(f.group, f.gamma): f for f in fits if f.ok}
    value = {g.qdot0[0]: g.name for g in singles}
    gaps = []
    for v, name in value.items():
        if v > 0 and -v in value:
            for (grp, gamma), f in by.items():
                other = by.get((value[-v], gamma))
                if grp == name and other is not None:
                    gaps += [
                        abs(_gain(f, k) - _gain(other, k)) / max(abs(_gain(f, k)), 1e-12)
                        for k in names
                    ]
    return max(gaps) if gaps else None


def _table2_line(ax: Axes, fits: list[FitRecord], group: FitGroup, name: str) -> Any | None:
    """Our Table II fit as a wide grey band under the single-impact lines (both stay visible)."""
    recs = sorted((f for f in fits if f.group == group.name and f.ok), key=lambda f: f.gamma)
    if not recs:
        return None
    lab = f"our Table II fit ({group.name}: q̇0 = {', '.join(_num(v, '+g') for v in group.qdot0)})"
    (h,) = ax.plot(
        [f.gamma for f in recs],
        [_gain(f, name) for f in recs],
        color="0.55",
        linewidth=5.0,
        alpha=0.55,
        label=lab,
        zorder=1,
        solid_capstyle="round",
    )
    return h


def _single_lines(
    ax: Axes, fits: list[FitRecord], singles: Sequence[FitGroup], name: str
) -> tuple[list[Any], list[str]]:
    """One line per single-impact fit group; the handles and the γ whose fit failed."""
    all_v = [g.qdot0[0] for g in singles]
    handles, missing = [], []
    for grp in sorted(singles, key=lambda g: (abs(g.qdot0[0]), -g.qdot0[0])):
        recs = sorted((f for f in fits if f.group == grp.name), key=lambda f: f.gamma)
        ok = [f for f in recs if f.ok]
        missing += [f"{grp.name} γ={f.gamma:g}" for f in recs if not f.ok]
        if not ok:
            continue
        style = _qdot0_style(grp.qdot0[0], all_v)
        if grp.qdot0[0] > 0:  # hollow and larger, so that a coinciding −q̇0 shows inside
            style.update(markersize=6.5, markerfacecolor="white")
        (h,) = ax.plot(
            [f.gamma for f in ok],
            [_gain(f, name) for f in ok],
            label=f"fit on q̇0 = {_num(grp.qdot0[0], '+g')} rad/s",
            **style,
            linewidth=1.0,
            zorder=2,
        )
        handles.append(h)
    return handles, missing


def _paper_markers(ax: Axes, name: str) -> Any:
    from fitting import PAPER_TABLE_II

    pg = sorted(PAPER_TABLE_II)
    (h,) = ax.plot(
        pg,
        [getattr(PAPER_TABLE_II[g], name) for g in pg],
        linestyle="none",
        marker="D",
        markersize=8,
        markerfacecolor="none",
        markeredgecolor="crimson",
        markeredgewidth=1.6,
        label="paper, Table II (±0.9)",
        zorder=4,
    )
    return h


def _mgl_line(ax: Axes, mgl: float) -> None:
    ax.axhline(mgl, color="0.4", linestyle=":", linewidth=1.0)
    ax.annotate(
        f"m g l = {mgl:.4g} N·m/rad: each mode needs K > m g l (13)",
        xy=(0, mgl),
        xycoords=("axes fraction", "data"),
        xytext=(3, 3),
        textcoords="offset points",
        fontsize=7.5,
        color="0.3",
    )


def _gain_figure(
    store: RunStore,
    log: Log | None,
    *,
    number: int,
    names: tuple[str, str],
    ylabel: str,
    quantity: str,
) -> Figure:
    fits = _fits(store)
    study = _study(store)
    singles = [g for g in store.config.fits if len(g.qdot0) == 1]
    t2 = next((g for g in store.config.fits if g.name == study.fit_group), None)
    if not singles and t2 is None:
        raise FigureDataError("the config has no single-impact fit group and no Table II group")
    fig = _new_figure((9.6, 4.4))
    axes = fig.subplots(1, 2, sharey=True)
    missing: list[str] = []
    drawn = 0
    handles: dict[str, Any] = {}
    for ax, name in zip(axes, names, strict=True):
        phase = "1 (q̇0·q̇ > 0)" if name.endswith("1") else "2 (q̇0·q̇ ≤ 0)"
        band = _table2_line(ax, fits, t2, name) if t2 is not None else None
        lines, failed = _single_lines(ax, fits, singles, name)
        missing += failed
        drawn += len(lines) + (band is not None)
        for h in [band, *lines, _paper_markers(ax, name)]:
            if h is not None:
                handles.setdefault(h.get_label(), h)
        if number == 9:
            _mgl_line(ax, study.plant().mgl)
        ax.set_title(f"{name}, phase {phase}", fontsize=9)
        ax.set_xlabel("γ")
        ax.grid(True, linewidth=0.4, alpha=0.5)
    if drawn == 0:
        raise FigureDataError(f"no successful fit for Fig. {number}")
    axes[0].set_ylabel(ylabel)
    if number == 9:
        axes[0].set_ylim(bottom=min(axes[0].get_ylim()[0], 0.9 * study.plant().mgl))
    gap = _mirror_gap(fits, singles, names)
    sym = (
        "\nthe +q̇0 and −q̇0 fits coincide (mirror symmetry without box constraints)"
        if gap is not None and gap < 1e-6
        else ""
    )
    fig.suptitle(
        f"Fig. {number} — {quantity} of (14) fitted to u* versus γ ({study.describe()}){sym}",
        fontsize=10,
    )
    fig.legend(
        list(handles.values()),
        list(handles.keys()),
        loc="outside lower center",
        ncols=3,
        fontsize=8,
    )
    _missing_note(axes[1], sorted(set(missing)), log, f"fig{number}")
    return fig


def fig8(store: RunStore, *, log: Log | None = None) -> Figure:
    """Fig. 8: damping ``D1, D2`` [N·m·s/rad] of (14) versus γ.

    One line per single-impact fit group (``+0.5, −0.5, …``), our Table II fit (±0.9) as a
    wide grey line and the paper's Table II values as markers.

    Parameters
    ----------
    store : RunStore
        A run directory with ``fits.json``.
    log : callable, optional
        Receives notes about failed fits.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    FigureDataError
        If ``fits.json`` is missing or holds no successful fit of these groups.
    """
    return _gain_figure(
        store,
        log,
        number=8,
        names=("D1", "D2"),
        ylabel="damping [N·m·s/rad]",
        quantity="damping D1, D2",
    )


def fig9(store: RunStore, *, log: Log | None = None) -> Figure:
    """Fig. 9: stiffness ``K1, K2`` [N·m/rad] of (14) versus γ, with ``m g l``.

    See :func:`fig8` for parameters and raises.
    """
    return _gain_figure(
        store,
        log,
        number=9,
        names=("K1", "K2"),
        ylabel="stiffness [N·m/rad]",
        quantity="stiffness K1, K2",
    )


# ---------------------------------------------------------------------------------------------
# Figs. 10, 11: the regulator (14) in closed loop
# ---------------------------------------------------------------------------------------------
def _sim(arrays: dict[str, np.ndarray], gamma: float) -> tuple[np.ndarray, ...] | None:
    key = f"g{gamma:g}"
    if f"{key}_t" not in arrays:
        return None
    return arrays[f"{key}_t"], arrays[f"{key}_x"], arrays[f"{key}_u"]


def fig10(store: RunStore, *, log: Log | None = None) -> Figure:
    """Fig. 10: optimal ``u*(t)`` versus the torque of the regulator (14) in closed loop.

    At the closed-loop impact (0.9) and the largest swept γ (700 in the paper); if that γ has no
    optimal case or no simulation, the largest γ that has both (with a note). Also drawn: (14)
    evaluated along the optimal trajectory (what the fit matched), the switch of (14) and the
    foot's torque limits; left the whole transient, right a zoom on the impact.

    Parameters
    ----------
    store : RunStore
        A run directory with ``closed_loop.npz`` and the optimal cases.
    log : callable, optional
        Receives notes about missing data.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    FigureDataError
        If no γ has both an optimal case and a closed-loop simulation.
    """
    arrays, records = _closed_loop(store)
    study = _study(store)
    v = study.impact
    cases, _ = _optimal_cases(store, v)
    by_gamma = {c.gamma: c for c in cases}
    sims = {r.gamma: r for r in records if _sim(arrays, r.gamma) is not None}
    gmax = study.gammas[-1]
    usable = [g for g in study.gammas if g in by_gamma and g in sims]
    if not usable:
        raise FigureDataError(
            f"no γ with both an optimal case at q̇0 = {v:g} and a closed-loop simulation"
        )
    gamma = usable[-1]
    note = ""
    if gamma != gmax:
        note = f" (γ = {gmax:g}: no optimal case or no simulation)"
        if log is not None:
            log(f"fig10: γ = {gmax:g} has no optimal case or no simulation; showing γ = {gamma:g}")
    case, m = by_gamma[gamma], sims[gamma]
    t_cl, _, u_cl = _sim(arrays, gamma)
    model = study.plant()
    color = gamma_colors(study.gammas)[gamma]
    fig, ax, zoom = _time_panels((9.6, 4.9))
    td, xd, ud = case.arrays["t_dense"], case.arrays["x_dense"], case.arrays["u_dense"]
    k1, d1, k2, d2 = m.gains.as_list()
    u_fit = np.where(v * xd[:, 1] > 0, k1 * xd[:, 0] + d1 * xd[:, 1], k2 * xd[:, 0] + d2 * xd[:, 1])
    gtxt = (
        f"K1 = {k1:.4g}, D1 = {d1:.4g}, K2 = {k2:.4g}, D2 = {d2:.4g} "
        f"(fit group {store.config.closed_loop.fit})"
    )
    for a in (ax, zoom):
        a.plot(td, ud, color=color, linewidth=2.6, label=f"optimal u* (12), γ = {gamma:g}")
        a.plot(
            t_cl,
            u_cl,
            color="black",
            linewidth=1.2,
            linestyle="--",
            label="regulator (14) in closed loop",
        )
        a.plot(
            td,
            u_fit,
            color="tab:orange",
            linewidth=1.1,
            linestyle=":",
            label="(14) along the optimal x*(t) (the fit)",
        )
        for ts in m.t_switch:
            a.axvline(ts, color="0.5", linewidth=0.8, linestyle="-.")
        _foot_limits(a, model.u_min, model.u_max, unit="N·m", label=a is ax)
        a.set_xlabel("time [s]")
    if m.t_switch:
        ax.plot(
            [],
            [],
            color="0.5",
            linewidth=0.8,
            linestyle="-.",
            label="switch of (14) in closed loop (q̇ = 0)",
        )
    t_end = _window([(td, ud), (t_cl, u_cl)])
    _finish(ax, t_end=t_end)
    _finish(zoom, t_end=_zoom_end([case.row.get("t_switch"), *m.t_switch], t_end))
    _xcop_axis(zoom, model.mg)
    zoom.set_title("impact phase (zoom)", fontsize=9)
    ax.set_ylabel("u [N·m]")
    # below the panels: inside, it would hide the torque limit or a curve for some data
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=2, fontsize=8)
    fig.suptitle(
        f"Fig. 10 — optimal and approximate (14) torque, q̇0 = {v:g} rad/s, "
        f"γ = {gamma:g}{note}\n{gtxt}",
        fontsize=10,
    )
    return fig


def fig11(store: RunStore, *, log: Log | None = None) -> Figure:
    """Fig. 11: ``q(t)`` [rad] under the regulator (14) for every γ, optimum dotted.

    The closed-loop simulations use the gains of the closed-loop fit group (Table II); the
    optimal q*(t) of Fig. 5 is drawn thin and dotted in the same colour for comparison.

    Parameters
    ----------
    store : RunStore
        A run directory with ``closed_loop.npz``.
    log : callable, optional
        Receives notes about missing curves.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    FigureDataError
        If there is no closed-loop simulation.
    """
    arrays, records = _closed_loop(store)
    study = _study(store)
    v = study.impact
    gammas = list(study.gammas)
    colors = gamma_colors(gammas)
    cases, _ = _optimal_cases(store, v)
    by_gamma = {c.gamma: c for c in cases}
    fig = _new_figure()
    ax = fig.add_subplot()
    curves, missing = [], []
    for g in gammas:
        sim = _sim(arrays, g)
        if sim is None:
            missing.append(f"γ={g:g} (no fit/simulation)")
            continue
        t, x, _ = sim
        ax.plot(t, x[:, 0], color=colors[g], linewidth=1.3)
        curves.append((t, x[:, 0]))
        if g in by_gamma:
            c = by_gamma[g]
            ax.plot(
                c.arrays["t_dense"],
                c.arrays["x_dense"][:, 0],
                color=colors[g],
                linewidth=0.9,
                linestyle=":",
            )
    if not curves:
        raise FigureDataError("closed_loop.npz holds no simulation")
    ax.plot([], [], color="0.2", linewidth=1.3, label="regulator (14), closed loop")
    if by_gamma:
        ax.plot(
            [],
            [],
            color="0.2",
            linewidth=0.9,
            linestyle=":",
            label="optimum q* (Fig. 5, horizon T)",
        )
    ax.legend(fontsize=8, loc="upper right")
    _finish(ax, t_end=_window(curves))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("q [rad]")
    ax.set_title(
        f"Fig. 11 — q under the regulator (14), q̇0 = {v:g} rad/s, gains of fit group "
        f"{store.config.closed_loop.fit}",
        fontsize=9,
    )
    # only an unsaturated loop can tip: a saturated torque keeps x_cop in the foot (eq. 11)
    tipped = [r for r in records if r.tipped]
    if tipped:
        d1 = study.plant().d1
        lines = [
            f"γ = {r.gamma:g}: max x_cop = {r.max_x_cop:.3g} m > d1 = {d1:g} m" for r in tipped
        ]
        ax.text(
            0.98,
            0.80,
            "x_cop leaves the foot (the robot would tip;\nsimulated without "
            "saturation):\n" + "\n".join(lines),
            transform=ax.transAxes,
            ha="right",
            va="top",
            fontsize=7.5,
            color="tab:red",
        )
    _gamma_colorbar(fig, ax, gammas)
    _missing_note(ax, missing, log, "fig11")
    return fig


#: figure name -> function
FIGURE_FUNCTIONS: dict[str, Callable[..., Figure]] = {
    "fig3": fig3,
    "fig4": fig4,
    "fig5": fig5,
    "fig6": fig6,
    "fig7": fig7,
    "fig8": fig8,
    "fig9": fig9,
    "fig10": fig10,
    "fig11": fig11,
}


def _lay_out(fig: Figure, dpi: float) -> None:
    """Run the figure's layout engine once, as ``savefig`` of a PNG at ``dpi`` does, then drop it.

    With a layout engine, every ``savefig`` draws the whole figure once without output (to lay
    it out: ticks, text extents) before the draw that renders; with the engine removed it
    draws once. The layout is computed here with the renderer of the PNG (Agg at ``dpi``),
    as the PNG's ``savefig`` would, and both formats keep it, so PNG and PDF have the same
    layout and each is drawn once.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    engine = fig.get_layout_engine()
    if engine is None or not fig.axes:
        return
    dpi0 = fig.dpi
    # the layout engine measures text with the canvas' renderer; the canvas stays, so that
    # the PNG is drawn by the same renderer and finds its text extents in matplotlib's cache
    FigureCanvasAgg(fig)
    fig.dpi = dpi
    try:
        engine.execute(fig)
    except ValueError:  # what Figure.draw does with a layout that cannot be satisfied
        pass
    finally:
        fig.dpi = dpi0
    # None, not "none": "none" leaves a placeholder engine, and savefig still lays out (draws)
    # for any engine that is not None; None means "the rcParams' default", kept off here
    with rc_context({"figure.autolayout": False, "figure.constrained_layout.use": False}):
        fig.set_layout_engine(None)


def _draw(store: RunStore, name: str, log: Log) -> FigureOutcome:
    """Draw one figure and write its PNG and PDF (a :class:`FigureDataError` skips it)."""
    try:
        fig = FIGURE_FUNCTIONS[name](store, log=log)
    except FigureDataError as exc:
        log(f"{name}: skipped: {exc}")
        return FigureOutcome(name, skipped=str(exc))
    out_dir = store.root / "figures"
    out_dir.mkdir(parents=True, exist_ok=True)
    _lay_out(fig, _DPI)
    paths = []
    for ext in ("png", "pdf"):
        path = out_dir / f"{name}.{ext}"
        fig.savefig(path, dpi=_DPI, metadata={"Title": f"{store.config.name}: {name}"})
        paths.append(path)
    # a pyplot-free Figure holds no global reference: dropping it releases its artists (no
    # fig.clear(), which rebuilds every axis only to throw it away)
    del fig
    return FigureOutcome(name, tuple(paths))


def make_figures(
    store: RunStore,
    names: Iterable[str] | None = None,
    *,
    log: Log | None = None,
    on_progress: OnProgress = no_progress,
    parallel: bool = False,
) -> dict[str, FigureOutcome]:
    """Write ``figures/<name>.png`` and ``.pdf`` for every requested figure.

    Parameters
    ----------
    store : RunStore
        The run directory (read only, except ``figures/``).
    names : iterable of str, optional
        Figures to draw; default ``store.config.figures``.
    log : callable, optional
        Receives one line per skipped figure or missing curve (default: this module's logger).
    on_progress : callable, optional
        ``on_progress("figures", done, total)`` before the first figure and after each one
        (see :mod:`experiments.progress`).
    parallel : bool
        Share the figures with a forked helper process (see :class:`FigureRun`; what
        ``ankle run`` and ``ankle report`` do).

    Returns
    -------
    dict
        Name -> :class:`FigureOutcome`, for every requested figure, in the requested order.

    Raises
    ------
    ValueError
        If a name is not one of ``fig3`` … ``fig11``.
    """
    run = FigureRun(store, names, log=log, parallel=parallel)
    return run.start().finish(on_progress)
