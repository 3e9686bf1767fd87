"""How far the regression gains of (14) can be trusted: their spread over the fit's choices.

The regression of :func:`fitting.fit_regulator` integrates ``(u* - K q - D qdot)²`` over each
phase. Choices that a reader of the paper cannot see move the gains: sampling ``u*`` at nodes
instead of integrating, how much weight the few milliseconds around the switch get (where ``u*``
peaks and phase 2's ``D2`` is decided), the horizon, which impacts are pooled, and the finite
horizon of the optimal control itself. :func:`sensitivity_bands` refits under each choice, and
for every gain reports the band ``[low, high]`` and what the band *costs*: the closed-loop J2
of (14) with only that gain moved to either end. A wide band over a flat cost is harmless.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_bvp
from scipy.optimize import brentq

from fitting._fit import (
    _as_results,
    _dense_rule,
    _lstsq,
    _phase_weights,
    _Samples,
    _samples_of,
    fit_regulator,
)
from fitting._gains import SwitchedGains
from fitting._simulate import ClosedLoop
from ocp.model import check_finite
from ocp.result import OCPResult

__all__ = [
    "BandVariant",
    "FiniteHorizonFit",
    "GainBand",
    "SensitivityBands",
    "finite_horizon_fit",
    "sensitivity_bands",
]

GAIN_NAMES = ("K1", "D1", "K2", "D2")
#: a band is harmless if moving the gain to either end changes the closed-loop cost by less than
#: this share of what the regression already loses against the optimum (its gap to J2*)
FLAT_SHARE = 0.1
#: ... or by less than this (relative), for a regression that is optimal (gamma = 0)
_FLAT_FLOOR = 1e-6


@dataclass(frozen=True)
class BandVariant:
    """One refit: which choice, the gains, and their closed-loop cost.

    Attributes
    ----------
    family : str
        ``"integral"`` (the baseline), ``"nodes"``, ``"switch_window"``, ``"horizon"``,
        ``"impacts"`` or ``"finite_horizon"``.
    label : str
        The setting, e.g. ``"10 ms nodes, offset 3.2 ms"``.
    gains : SwitchedGains
    cost : float
        ``Σ_j J2_j`` of (14) with these gains over the baseline's impacts (simulated).
    relative_cost : float
        ``cost / baseline cost - 1``.
    """

    family: str
    label: str
    gains: SwitchedGains
    cost: float
    relative_cost: float


@dataclass(frozen=True)
class GainBand:
    """The spread of one gain over all variants and what it costs.

    Attributes
    ----------
    name : str
    value : float
        Baseline (integral) value.
    low, high : float
        Extremes over the variants.
    cost_low, cost_high : float
        Relative change of the closed-loop cost with only this gain at ``low`` / ``high``.
    harmless : bool
        Both cost changes are below ``flat_share`` times the regression's gap to J2*.
    """

    name: str
    value: float
    low: float
    high: float
    cost_low: float
    cost_high: float
    harmless: bool

    @property
    def width(self) -> float:
        """``(high - low) / |value|``."""
        return (self.high - self.low) / abs(self.value)

    def contains(self, v: float) -> bool:
        return self.low <= v <= self.high


@dataclass(frozen=True)
class SensitivityBands:
    """Result of :func:`sensitivity_bands`.

    Attributes
    ----------
    baseline : SwitchedGains
        The integral fit.
    baseline_cost : float
        Its closed-loop ``Σ J2`` over the impacts.
    optimal_cost : float
        ``Σ J2*`` of the optimal trajectories, the lower bound.
    flat_cost : float
        The relative cost change below which a band is harmless.
    gamma : float
    qdot0 : tuple of float
    variants : tuple of BandVariant
    bands : dict of str to GainBand
    notes : tuple of str
        What was used where a choice was not available.
    """

    baseline: SwitchedGains
    baseline_cost: float
    optimal_cost: float
    flat_cost: float
    gamma: float
    qdot0: tuple[float, ...]
    variants: tuple[BandVariant, ...]
    bands: dict[str, GainBand]
    notes: tuple[str, ...] = ()

    def family(self, name: str) -> tuple[BandVariant, ...]:
        return tuple(v for v in self.variants if v.family == name)

    def summary(self) -> dict:
        """JSON-friendly: ``bands: {K1: [low, high], ...}`` plus costs and variants."""
        return {
            "bands": {k: [b.low, b.high] for k, b in self.bands.items()},
            "band_cost": {k: [b.cost_low, b.cost_high] for k, b in self.bands.items()},
            "harmless": {k: b.harmless for k, b in self.bands.items()},
            "baseline": dict(zip(GAIN_NAMES, self.baseline.as_tuple(), strict=True)),
            "baseline_cost": self.baseline_cost,
            "optimal_cost": self.optimal_cost,
            "flat_cost": self.flat_cost,
            "variants": [
                {
                    "family": v.family,
                    "label": v.label,
                    **dict(zip(GAIN_NAMES, v.gains.as_tuple(), strict=True)),
                    "relative_cost": v.relative_cost,
                }
                for v in self.variants
            ],
            "notes": list(self.notes),
        }


# -- refits ----------------------------------------------------------------------------------------
def _fit_samples(t, q, qd, u, w1, w2) -> SwitchedGains:
    s = _Samples(t=t, q=q, qd=qd, u=u, w={1: w1, 2: w2})
    return SwitchedGains(*_lstsq(s, 1), *_lstsq(s, 2))


def _node_fit(results: Sequence[OCPResult], step: float, offset: float) -> SwitchedGains:
    """Equal-weight least squares on ``u*`` sampled every ``step`` from ``offset``."""
    parts = []
    for r in results:
        t = np.arange(offset, r.horizon, step)
        x, u = r(t)
        x, u = np.asarray(x, float).reshape(t.size, 2), np.asarray(u, float).ravel()
        on1 = math.copysign(1.0, r.problem.qdot0) * x[:, 1] > 0
        parts.append((t, x[:, 0], x[:, 1], u, on1.astype(float), (~on1).astype(float)))
    return _fit_samples(*(np.concatenate([p[k] for p in parts]) for k in range(6)))


def _window_fit(results, dense_step: float, window: float, horizon: float) -> SwitchedGains:
    """Integral fit without ``|t - t_s| < window`` and without ``t > horizon``."""
    parts = []
    for i, r in enumerate(results):
        t, w, x, u = _samples_of(r, i, "dense", dense_step)
        sgn = math.copysign(1.0, r.problem.qdot0)
        w1, w2 = _phase_weights(t, w, x[:, 1], sgn, r.t_switch, r.horizon)
        keep = (np.abs(t - r.t_switch) >= window) & (t <= horizon)
        parts.append((t, x[:, 0], x[:, 1], u, w1 * keep, w2 * keep))
    return _fit_samples(*(np.concatenate([p[k] for p in parts]) for k in range(6)))


@dataclass(frozen=True)
class FiniteHorizonFit:
    """(14) fitted to the optimum of J2 on ``[0, T]`` with ``x(T) = 0``.

    Attributes
    ----------
    gains : SwitchedGains
        Joint fit over the impacts (least squares in time, as :func:`fitting.fit_regulator`).
    horizon : float
        ``T`` [s].
    success : bool
        Every boundary-value solve converged.
    message : str
    max_residual : float
        Largest relative residual of the solves (``solve_bvp``'s ``rms_residuals``).
    """

    gains: SwitchedGains
    horizon: float
    success: bool
    message: str
    max_residual: float


def _hard_terminal_bvp(res: OCPResult, T: float, tol: float):
    """Pontryagin's BVP (10)-(12) of J2 on ``[0, T]`` with ``x(0) = (0, qdot0)``, ``x(T) = 0``.

    ``u* = λ2 (mg)² / (2 I (1 + γ qdot²))``; costates ``λ1' = -(2 δ l² q + λ2 mgl/I)``,
    ``λ2' = -(2 γ qdot u²/(mg)² + λ1)`` (linear plant; the sin q plant is not supported here).
    Started from the infinite-horizon optimum and its costates.
    """
    p = res.problem
    m = p.model
    mg2, inertia, mgl, ell2 = m.mg**2, m.I, m.mgl, m.l**2
    gamma, delta, v0 = p.gamma, p.delta, p.qdot0

    def u_of(y):
        return y[3] * mg2 / (2.0 * inertia * (1.0 + gamma * y[1] ** 2))

    def f(t, y):
        u = u_of(y)
        return np.vstack(
            [
                y[1],
                (mgl * y[0] - u) / inertia,
                -(2.0 * delta * ell2 * y[0] + y[3] * mgl / inertia),
                -(2.0 * gamma * y[1] * u**2 / mg2 + y[2]),
            ]
        )

    def bc(ya, yb):
        return np.array([ya[0], ya[1] - v0, yb[0], yb[1]])

    keep = res.t <= T
    t0 = np.r_[res.t[keep], T] if res.t[keep][-1] < T else res.t[keep]
    t0 = np.unique(np.r_[np.linspace(0.0, T, 400), t0])
    x, _ = res(t0)
    x = np.asarray(x, float).reshape(t0.size, 2)
    lam = np.column_stack([np.interp(t0, res.t, res.costates[:, k]) for k in (0, 1)])
    y0 = np.vstack([x.T, lam.T])
    sol = solve_bvp(f, bc, t0, y0, tol=tol, max_nodes=200_000)
    return sol, u_of


def finite_horizon_fit(
    results: OCPResult | Sequence[OCPResult],
    *,
    horizon: float = 4.0,
    tol: float = 1e-6,
    dense_step: float = 0.001,
) -> FiniteHorizonFit:
    """Fit (14) to the optimum of J2 on a finite horizon with the hard end ``x(T) = 0``.

    A finite-horizon BVP of (10) (e.g. MATLAB's ``bvp5c``) with ``x(T) = 0`` is the likely
    source of a published fit; its optimum must bring the state to rest at ``T`` and so returns
    faster than the infinite-horizon one, which shows in the phase-2 damping.

    Parameters
    ----------
    results : OCPResult or sequence of OCPResult
        Infinite-horizon optima (linear plant, no box) with costates: the initial guesses and
        the impacts.
    horizon : float
        ``T`` [s].
    tol : float
        ``solve_bvp`` tolerance.
    dense_step : float
        Panel width of the Gauss rule of the fit [s].

    Returns
    -------
    FiniteHorizonFit
    """
    results = _as_results(results)
    T = check_finite("horizon", horizon)
    if T <= 0:
        raise ValueError(f"horizon must be > 0 s, got {T:g}")
    for r in results:
        if r.problem.nonlinear or r.problem.box:
            raise ValueError("finite_horizon_fit supports the unconstrained linear J2 only")
    parts, ok, msgs, worst = [], True, [], 0.0
    for r in results:
        sol, u_of = _hard_terminal_bvp(r, T, tol)
        ok &= bool(sol.success)
        msgs.append(f"qdot0 = {r.problem.qdot0:g}: {sol.message}")
        worst = max(worst, float(np.max(sol.rms_residuals)))
        s = math.copysign(1.0, r.problem.qdot0)
        vel = lambda t, sol=sol: float(sol.sol(t)[1])  # noqa: E731 - one line for brentq
        tt = np.linspace(0.0, T, 4001)
        sign = s * sol.sol(tt)[1]
        k = int(np.argmax(sign <= 0))
        t_s = brentq(vel, tt[k - 1], tt[k], xtol=1e-14) if k > 0 else T
        rules = [_dense_rule(a, b, dense_step) for a, b in ((0.0, t_s), (t_s, T)) if b > a]
        t = np.concatenate([q[0] for q in rules])
        w = np.concatenate([q[1] for q in rules])
        y = sol.sol(t)
        u = u_of(y)
        on1 = t < t_s
        parts.append((t, y[0], y[1], u, w * on1, w * ~on1))
    gains = _fit_samples(*(np.concatenate([p[k] for p in parts]) for k in range(6)))
    return FiniteHorizonFit(
        gains=gains, horizon=T, success=ok, message="; ".join(msgs), max_residual=worst
    )


def _closed_loop_cost(loop_kw: dict, gains: SwitchedGains, qdot0: Sequence[float]) -> float:
    model = loop_kw["model"]
    if not gains.is_stabilising(model):
        return math.inf
    loop = ClosedLoop(gains=gains, **loop_kw)
    costs = [loop.simulate(v).metrics.cost for v in qdot0]
    return float(sum(costs)) if all(math.isfinite(c) for c in costs) else math.inf


def _check_variant_options(
    node_step: float, n_offsets: int, windows: Sequence[float], horizons: Sequence[float]
) -> float:
    """Check the options of the fit's variants; ``node_step`` as a float."""
    node_step = check_finite("node_step", node_step)
    if node_step <= 0:
        raise ValueError(f"node_step must be > 0 s, got {node_step:g}")
    if isinstance(n_offsets, bool) or not isinstance(n_offsets, int) or n_offsets < 1:
        raise ValueError(f"n_offsets must be a positive integer, got {n_offsets!r}")
    for name, values in (("windows", windows), ("horizons", horizons)):
        for v in values:
            if not check_finite(name, v) > 0:
                raise ValueError(f"{name} must be > 0 s, got {v!r}")
    return node_step


def _regression_variants(
    results: Sequence[OCPResult],
    *,
    node_step: float,
    n_offsets: int,
    seed: int,
    windows: Sequence[float],
    horizons: Sequence[float],
    pools: Sequence[Sequence[OCPResult]],
    dense_step: float,
) -> list[tuple[str, str, SwitchedGains]]:
    """``(family, label, gains)`` of the regression refitted over each choice of the fit.

    Random node offsets, windows removed around the switch, shorter horizons, and other sets
    of impacts (each single impact of several ``results``, then ``pools``).
    """
    found: list[tuple[str, str, SwitchedGains]] = []
    rng = np.random.default_rng(seed)
    for off in np.sort(rng.uniform(0.0, node_step, n_offsets)):
        found.append(
            (
                "nodes",
                f"{1e3 * node_step:g} ms nodes, offset {1e3 * off:.2f} ms",
                _node_fit(results, node_step, float(off)),
            )
        )
    T = min(r.horizon for r in results)
    for wdw in windows:
        found.append(
            (
                "switch_window",
                f"±{1e3 * wdw:g} ms around t_s removed",
                _window_fit(results, dense_step, float(wdw), T),
            )
        )
    for h in horizons:
        if h < T:
            found.append(
                (
                    "horizon",
                    f"integral over [0, {h:g}] s",
                    _window_fit(results, dense_step, 0.0, float(h)),
                )
            )
    subsets = [[r] for r in results] if len(results) > 1 else []
    for pool in [*subsets, *pools]:
        pool = _as_results(pool)
        label = "qdot0 = " + ", ".join(f"{r.problem.qdot0:g}" for r in pool)
        found.append(("impacts", label, fit_regulator(pool).gains))
    return found


def _finite_horizon_variant(
    results: Sequence[OCPResult], horizon: float
) -> tuple[tuple[str, str, SwitchedGains] | None, str | None]:
    """The finite-horizon variant on ``[0, horizon]`` and/or a note on why there is none."""
    p = results[0].problem
    if p.nonlinear or p.box:
        return None, (
            "finite_horizon: skipped (the x(T) = 0 BVP is for the unconstrained linear J2 only)"
        )
    fh = finite_horizon_fit(results, horizon=horizon)
    if not fh.success:
        return None, f"finite_horizon: the x(T) = 0 BVP did not converge ({fh.message})"
    return (
        "finite_horizon",
        f"optimum on T = {fh.horizon:g} s with x(T) = 0 (solve_bvp)",
        fh.gains,
    ), None


def _gain_bands(
    variants: list[BandVariant],
    base: SwitchedGains,
    loop_kw: dict,
    qdot0: Sequence[float],
    base_cost: float,
    flat_cost: float,
) -> dict[str, GainBand]:
    """Each gain's range over the variants, with the cost of moving it alone to either end."""
    bands = {}
    for k, name in enumerate(GAIN_NAMES):
        vals = np.array([v.gains.as_tuple()[k] for v in variants])
        lo, hi = float(vals.min()), float(vals.max())
        rel = []
        for end in (lo, hi):
            g = list(base.as_tuple())
            g[k] = end
            rel.append(_closed_loop_cost(loop_kw, SwitchedGains(*g), qdot0) / base_cost - 1.0)
        bands[name] = GainBand(
            name=name,
            value=base.as_tuple()[k],
            low=lo,
            high=hi,
            cost_low=rel[0],
            cost_high=rel[1],
            harmless=bool(max(abs(rel[0]), abs(rel[1])) < flat_cost),
        )
    return bands


def sensitivity_bands(
    results: OCPResult | Sequence[OCPResult],
    *,
    node_step: float = 0.01,
    n_offsets: int = 24,
    seed: int = 0,
    windows: Sequence[float] = (0.005,),
    horizons: Sequence[float] = (3.0, 4.0),
    pools: Sequence[Sequence[OCPResult]] = (),
    finite_horizon: float | None = 4.0,
    flat_share: float = FLAT_SHARE,
    dense_step: float = 0.001,
) -> SensitivityBands:
    """Bands of ``K1, D1, K2, D2`` of the regression fit over the choices of the fit.

    Parameters
    ----------
    results : OCPResult or sequence of OCPResult
        The optimal trajectories of the baseline fit (e.g. ``qdot0 = ±0.9`` at one gamma).
    node_step : float
        Spacing of the nodal samples [s] (the paper's 10 ms).
    n_offsets : int
        Number of random offsets of the node grid in ``[0, node_step)``, drawn from
        ``numpy.random.default_rng(seed)``.
    seed : int
        Seed of the offsets.
    windows : sequence of float
        Half-widths [s] of windows around the switch removed from the integral.
    horizons : sequence of float
        Shorter integration horizons [s].
    pools : sequence of sequences of OCPResult
        Other sets of impacts (same gamma) to fit together; each subset of ``results`` with one
        impact is added automatically when there are several.
    finite_horizon : float, optional
        ``T`` [s] of the finite-horizon variant: (14) fitted to the optimum of J2 on ``[0, T]``
        with ``x(T) = 0`` (:func:`finite_horizon_fit`); ``None`` to skip. Only for the linear
        plant without the box (otherwise skipped, with a note).
    flat_share : float
        A band is harmless if its closed-loop cost change is below this share of the
        regression's gap ``Σ J2(fit) / Σ J2* - 1``.
    dense_step : float
        Panel width of the dense Gauss rule of the integral variants [s]; 1 ms resolves the
        torque peak at the switch.

    Returns
    -------
    SensitivityBands

    Raises
    ------
    ValueError
        On invalid options or results (as :func:`fitting.fit_regulator`).
    """
    results = _as_results(results)
    node_step = _check_variant_options(node_step, n_offsets, windows, horizons)
    p = results[0].problem
    qdot0 = tuple(r.problem.qdot0 for r in results)
    loop_kw = dict(
        model=p.model,
        nonlinear=p.nonlinear,
        saturate=p.box,
        gamma=p.gamma,
        delta=p.delta,
        horizon=60.0,
        check_stability=False,
    )
    base = fit_regulator(results).gains
    base_cost = _closed_loop_cost(loop_kw, base, qdot0)
    opt = float(sum(r.cost for r in results))
    flat_share = check_finite("flat_share", flat_share)
    if flat_share <= 0:
        raise ValueError(f"flat_share must be > 0, got {flat_share:g}")
    flat_cost = max(flat_share * (base_cost / opt - 1.0), _FLAT_FLOOR)
    found: list[tuple[str, str, SwitchedGains]] = [("integral", "integral (collocation)", base)]
    found += _regression_variants(
        results,
        node_step=node_step,
        n_offsets=n_offsets,
        seed=seed,
        windows=windows,
        horizons=horizons,
        pools=pools,
        dense_step=dense_step,
    )
    notes = []
    if finite_horizon is not None:
        variant, note = _finite_horizon_variant(results, finite_horizon)
        if variant is not None:
            found.append(variant)
        if note is not None:
            notes.append(note)
    variants = []
    for fam, label, g in found:
        c = base_cost if fam == "integral" else _closed_loop_cost(loop_kw, g, qdot0)
        variants.append(
            BandVariant(family=fam, label=label, gains=g, cost=c, relative_cost=c / base_cost - 1.0)
        )
    bands = _gain_bands(variants, base, loop_kw, qdot0, base_cost, flat_cost)
    return SensitivityBands(
        baseline=base,
        baseline_cost=base_cost,
        optimal_cost=opt,
        flat_cost=flat_cost,
        gamma=p.gamma,
        qdot0=qdot0,
        variants=tuple(variants),
        bands=bands,
        notes=tuple(notes),
    )
