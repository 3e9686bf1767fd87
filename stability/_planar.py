"""Exact analyses of planar switched systems: Shorten–Narendra, half-cycle return map, worst case.

Notation. For a 2x2 matrix ``A`` and a unit vector ``x = (cos θ, sin θ)``:

* ``N(θ) = xᵀ A x`` is the radial rate, ``d ln|x| / dt = N``;
* ``S(θ) = x × A x`` is the angular rate, ``dθ/dt = S``.

Both are quadratic forms in ``x``, hence π-periodic in θ. A mode "rotates" (clockwise) iff ``S`` is
negative definite, i.e. iff its eigenvalues are complex; an underdamped mode of the pendulum,
``A = [[0, 1], [-a, -b]]`` with ``b² < 4a``, has ``S = -(a x1² + b x1 x2 + x2²)`` and turns
clockwise in the ``(q, qdot)`` plane.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import scipy.integrate
import scipy.linalg
import scipy.optimize

from stability._core import Certificate, GainsLike, Status, SwitchedLoop, Verdict, as_loop

__all__ = [
    "ArbitrarySwitchingAnalysis",
    "CQLFTest",
    "StateDependentAnalysis",
    "arbitrary_switching_exact",
    "shorten_narendra",
    "simulate_state_dependent",
    "simulate_worst_case",
    "state_dependent_exact",
]

_E = np.array([[0.0, 1.0], [-1.0, 0.0]])  # x × v = xᵀ E v
#: |log growth| below which the worst case is called marginal (quadrature error is ~1e-12).
LOG_GROWTH_TOL = 1e-8
#: Agreement required between the quadrature and the simulated (exact-flow) log growth.
SIM_RTOL = 1e-6


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def _radial(A: np.ndarray) -> np.ndarray:
    return _sym(A)


def _angular(A: np.ndarray) -> np.ndarray:
    return _sym(_E @ A)


def _qf(M: np.ndarray, th: float | np.ndarray) -> float | np.ndarray:
    c, s = np.cos(th), np.sin(th)
    return M[0, 0] * c * c + 2.0 * M[0, 1] * c * s + M[1, 1] * s * s


def _qf_roots(M: np.ndarray) -> list[float]:
    """Angles in [0, π) where the quadratic form ``xᵀMx`` of a unit vector vanishes.

    ``xᵀMx = α + ρ cos(2θ - φ)`` with ``α = tr(M)/2``; an identically zero form has no roots.
    """
    alpha = 0.5 * (M[0, 0] + M[1, 1])
    h, k = 0.5 * (M[0, 0] - M[1, 1]), M[0, 1]
    rho = math.hypot(h, k)
    scale = max(abs(alpha), rho)
    if scale == 0.0 or rho < 1e-14 * scale or abs(alpha) > rho:
        return []
    phi = math.atan2(k, h)
    d = math.acos(max(-1.0, min(1.0, -alpha / rho)))
    return sorted({((phi + sgn * d) / 2.0) % math.pi for sgn in (1.0, -1.0)})


# -- 2. Shorten–Narendra ----------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class CQLFTest(Certificate):
    """Exact existence test of a common quadratic Lyapunov function for two 2x2 Hurwitz matrices.

    Attributes
    ----------
    exists : bool
        Whether ``P > 0`` with ``A_iᵀP + P A_i < 0`` (i = 1, 2) exists (same as ``certified``).
    margins : tuple of float
        ``1 + tr(M)/(2 sqrt(det M))`` for ``M = A1 A2`` and ``M = A1 A2⁻¹``; a product has a
        negative real eigenvalue iff its margin is ``<= 0``. ``margin`` is the smaller one.

    ``matrices`` holds the two products.
    """

    kind: ClassVar[str] = "cqlf_exact"
    exists: bool
    margins: tuple[float, float]


def shorten_narendra(loop: SwitchedLoop | GainsLike) -> CQLFTest:
    """Exact test for a common quadratic Lyapunov function (CQLF) of two 2x2 Hurwitz matrices.

    Parameters
    ----------
    loop : SwitchedLoop or SwitchedGains
        The modes A1, A2, or gains of (14) (any object with ``K1, D1, K2, D2``).

    Returns
    -------
    CQLFTest
        ``certified`` (= ``exists``) iff a CQLF exists.

    Notes
    -----
    Shorten and Narendra (1998; IEEE TAC 48(4), 2003): for Hurwitz ``A1, A2 in R^{2x2}`` a CQLF
    exists iff ``A1 A2`` and ``A1 A2⁻¹`` have no negative real eigenvalue. Both products have
    positive determinant ``d``; with trace ``t`` their eigenvalues are ``sqrt(d) (s ± sqrt(s²-1))``
    with ``s = t/(2 sqrt d)``, so "a negative real eigenvalue" is exactly ``s <= -1``. The test
    uses no solver, and is the reference the LMI of :class:`stability.QuadraticStabilityLMI` is
    checked against.

    Examples
    --------
    >>> shorten_narendra(SwitchedLoop.from_gains(108.76, 9.902, 58.118, 5.865)).exists
    False
    """
    loop = as_loop(loop)
    base = dict(
        assumptions=(
            "xdot = A_i x, A_i in {A1, A2}, both Hurwitz, arbitrary switching",
            "exact for 2x2 matrices (Shorten–Narendra); no cond(P) bound",
        ),
        covers_switching=True,
        solver="analytic (Shorten–Narendra)",
        A1=loop.A1,
        A2=loop.A2,
    )
    bad = loop.not_stabilizing_reason()
    if bad:
        return CQLFTest(
            certified=False,
            status=Status.NOT_STABILIZING,
            reason=bad + " (no CQLF can exist)",
            margin=math.nan,
            matrices={},
            verified=True,
            solver_status="not evaluated",
            exists=False,
            margins=(math.nan, math.nan),
            **base,
        )
    prods = {"A1A2": loop.A1 @ loop.A2, "A1A2inv": loop.A1 @ np.linalg.inv(loop.A2)}
    margins = []
    for M in prods.values():
        t, d = float(np.trace(M)), float(np.linalg.det(M))
        margins.append(1.0 + t / (2.0 * math.sqrt(d)))  # d = det A1 det A2^{±1} > 0
    margin = min(margins)
    exists = margin > 0.0
    eigs = {k: np.linalg.eigvals(M) for k, M in prods.items()}
    desc = "; ".join(f"eig({k}) = {np.round(v, 6).tolist()}" for k, v in eigs.items())
    if exists:
        reason = f"no product has a negative real eigenvalue ({desc}): a CQLF exists"
    else:
        which = [k for k, m in zip(prods, margins, strict=True) if m <= 0.0]
        reason = f"{' and '.join(which)} has a negative real eigenvalue ({desc}): no CQLF exists"
    if abs(margin) < 1e-9:
        reason += f" [margin {margin:.2g} is within rounding of the boundary]"
    return CQLFTest(
        certified=exists,
        status=Status.CERTIFIED if exists else Status.NOT_CERTIFIED,
        reason=reason,
        margin=margin,
        matrices=prods,
        verified=True,
        solver_status="exact",
        exists=exists,
        margins=(margins[0], margins[1]),
        **base,
    )


# -- flows ------------------------------------------------------------------------------------


def _flow_to_line(
    A: np.ndarray,
    x0: np.ndarray,
    c: np.ndarray,
    before: float,
    max_time: float,
) -> tuple[float, np.ndarray, float] | None:
    """Flow ``xdot = A x`` from ``x0`` until ``c·x`` first reaches 0 from the side ``before``.

    Exact flows (``expm``) in steps of ``h = 1/||A||`` (so |x| changes by at most e per step and
    the state turns by at most 1 rad), renormalised after each step, with the crossing located by
    Brent's method inside the step. Returns ``(time, unit state at the crossing, log|x|
    gained)`` or ``None`` if the line is not reached within ``max_time``.
    """
    h = 1.0 / max(np.linalg.norm(A, 2), 1e-300)
    Phi = scipy.linalg.expm(A * h)
    n0 = float(np.linalg.norm(x0))
    x, logn, t = x0 / n0, math.log(n0), 0.0
    g_prev = before * float(c @ x)
    while t <= max_time:
        x_new = Phi @ x
        g_new = before * float(c @ x_new)
        if g_prev > 0.0 and g_new <= 0.0:
            xk = x

            def g(tau: float, xk: np.ndarray = xk) -> float:
                return float(c @ (scipy.linalg.expm(A * tau) @ xk))

            tau = scipy.optimize.brentq(g, 0.0, h, xtol=1e-15, rtol=4 * np.finfo(float).eps)
            xc = scipy.linalg.expm(A * tau) @ xk
            nc = float(np.linalg.norm(xc))
            return t + tau, xc / nc, logn + math.log(nc)
        n = float(np.linalg.norm(x_new))
        logn += math.log(n)
        x = x_new / n
        g_prev = g_new
        t += h
    return None


# -- 5a. the state-dependent law (14) ---------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class StateDependentAnalysis(Certificate):
    """Exact analysis of the state-dependent law (14) by its half-cycle return map.

    Attributes
    ----------
    verdict : Verdict
    ratios : tuple of float
        Amplitude ratio ``rho_i`` of the half-cycle of mode i between two rests (``qdot = 0``):
        ``exp(-π ζ_i / sqrt(1 - ζ_i²))`` for ``ζ_i < 1``, 0 for ``ζ_i >= 1`` (the mode brings the
        state to the origin without another switch).
    zetas : tuple of float
        Damping ratios ``ζ_i = D_i / (2 sqrt(I (K_i - mgl)))`` (``b/(2 sqrt a)`` for
        ``A_i = [[0, 1], [-a, -b]]``).
    half_periods : tuple of float
        Duration ``π / ω_d,i`` of each half-cycle [s] (``inf`` if ``ζ_i >= 1``).
    growth : float
        ``rho1 rho2``: ratio of ``|q|`` at successive rests on the same side, per full cycle.
    simulated_growth : float
        The same ratio from the exact-flow simulation of the switched loop.

    ``margin`` is ``1 - growth``.
    """

    kind: ClassVar[str] = "state_dependent_exact"
    verdict: Verdict
    ratios: tuple[float, float]
    zetas: tuple[float, float]
    half_periods: tuple[float, float]
    growth: float
    simulated_growth: float


def _companion(A: np.ndarray, name: str) -> tuple[float, float]:
    if A[0, 0] != 0.0 or A[0, 1] != 1.0:
        raise ValueError(
            f"{name} must have the form [[0, 1], [-a, -b]] (qdot is the second state) for the "
            f"state-dependent analysis of eq. (14), got {A.tolist()}"
        )
    return -float(A[1, 0]), -float(A[1, 1])


def simulate_state_dependent(
    loop: SwitchedLoop, *, cycles: int = 1, horizon_decades: float = 15.0
) -> tuple[float, tuple[float, ...]]:
    """Simulate the law (14) from rest at ``x = (-1, 0)`` (about to enter mode 1).

    Exact flows of each mode (``expm``) with the switch located where ``qdot`` changes sign.

    Parameters
    ----------
    loop : SwitchedLoop
        Modes in companion form.
    cycles : int
        Number of full cycles (mode 1 then mode 2).
    horizon_decades : float
        If a mode does not switch again, it is followed until ``|x|`` has dropped by this many
        decades (and reported as ratio 0).

    Returns
    -------
    growth : float
        ``|q|`` after the cycles divided by ``|q|`` at the start (0 if the state reached the
        origin without switching again).
    rests : tuple of float
        ``q`` at each rest, starting with -1.
    """
    c = np.array([0.0, 1.0])  # qdot
    x = np.array([-1.0, 0.0])
    logn, rests = 0.0, [-1.0]
    for _ in range(cycles):
        for A, before in ((loop.A1, 1.0), (loop.A2, -1.0)):
            lam = np.linalg.eigvals(A)
            decay = max(-float(np.max(lam.real)), 1e-12)
            max_time = horizon_decades * math.log(10.0) / decay
            out = _flow_to_line(A, x, c, before, max_time)
            if out is None:
                return 0.0, tuple(rests)
            _, x, dlog = out
            x = np.array([x[0], 0.0]) / abs(x[0])  # on the line by construction (|qdot|~1e-16)
            logn += dlog
            rests.append(math.copysign(math.exp(logn), x[0]))
    return math.exp(logn), tuple(rests)


def state_dependent_exact(
    loop: SwitchedLoop | GainsLike, *, simulate: bool = True
) -> StateDependentAnalysis:
    """Exact stability verdict for the state-dependent switching of eq. (14).

    Parameters
    ----------
    loop : SwitchedLoop or SwitchedGains
        Modes ``A_i = [[0, 1], [-a_i, -b_i]]`` (as built by :meth:`SwitchedLoop.from_gains`),
        or gains of (14).
    simulate : bool
        Confirm the closed form by :func:`simulate_state_dependent`.

    Returns
    -------
    StateDependentAnalysis

    Raises
    ------
    ValueError
        If a mode is not in companion form.

    Notes
    -----
    Take ``qdot0 > 0`` (the case ``qdot0 < 0`` is its mirror image ``x -> -x``). Mode 1 holds on
    ``qdot > 0``, mode 2 on ``qdot <= 0``. On the line ``qdot = 0`` both modes give
    ``qddot = -a_i q`` with ``a_i = (K_i - mgl)/I > 0``, so trajectories cross it transversally,
    and between two crossings a single mode acts, from rest to rest. For an underdamped mode the
    extrema of ``q`` are ``π/ω_d`` apart and shrink by
    ``rho = exp(-ζωπ/ω_d) = exp(-πζ/sqrt(1-ζ²))``; an overdamped or critically damped mode started
    at rest never reaches ``qdot = 0`` again. The return map on the half-line
    ``{q < 0, qdot = 0}`` is therefore ``r -> rho1 rho2 r`` (or reaches the origin), and the loop
    is exponentially stable whenever both modes are: the switching of eq. (14) cannot destabilise
    it, whatever the gains.

    Examples
    --------
    >>> res = state_dependent_exact(SwitchedLoop.from_gains(108.76, 9.902, 58.118, 5.865))
    >>> res.verdict.value, [f"{r:.3g}" for r in res.ratios]
    ('stable', ['0.255', '3.49e-09'])
    """
    loop = as_loop(loop)
    ab = [_companion(loop.A1, "A1"), _companion(loop.A2, "A2")]
    base = dict(
        assumptions=(
            "the state-dependent law of eq. (14): mode 1 on qdot0*qdot > 0, mode 2 on "
            "qdot0*qdot <= 0 (either sign of qdot0, by the symmetry x -> -x)",
            "linearised pendulum (3); exact switching on qdot = 0 (no noise, no delay)",
        ),
        covers_switching=False,
        solver="analytic (half-cycle return map) + exact-flow simulation",
        A1=loop.A1,
        A2=loop.A2,
        matrices={},
    )
    bad = loop.not_stabilizing_reason()
    if bad:
        nan2 = (math.nan, math.nan)
        return StateDependentAnalysis(
            certified=False,
            status=Status.NOT_STABILIZING,
            reason=bad,
            margin=math.nan,
            verified=False,
            solver_status="not evaluated",
            verdict=Verdict.NOT_STABILIZING,
            ratios=nan2,
            zetas=nan2,
            half_periods=nan2,
            growth=math.nan,
            simulated_growth=math.nan,
            **base,
        )
    ratios, zetas, halves = [], [], []
    for a, b in ab:
        zeta = b / (2.0 * math.sqrt(a))
        zetas.append(zeta)
        if zeta < 1.0:
            ratios.append(math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta * zeta)))
            halves.append(math.pi / (math.sqrt(a) * math.sqrt(1.0 - zeta * zeta)))
        else:
            ratios.append(0.0)
            halves.append(math.inf)
    growth = ratios[0] * ratios[1]
    sim = math.nan
    verified = True
    if simulate:
        sim, _ = simulate_state_dependent(loop)
        # exact flows: agreement to ~1e-12 relative; an absolute floor covers growth ~ 0
        verified = abs(sim - growth) <= SIM_RTOL * growth + 1e-12
    parts = [
        f"mode {i}: ζ = {z:.6g}, "
        + (
            f"rho = {r:.6g} per half-cycle of {t:.4g} s"
            if r > 0
            else "overdamped: reaches the origin without switching again"
        )
        for i, (z, r, t) in enumerate(zip(zetas, ratios, halves, strict=True), start=1)
    ]
    if verified:
        status, verdict = Status.CERTIFIED, Verdict.STABLE
        head = (
            f"return map r -> {growth:.6g} r per cycle (< 1)"
            if growth > 0.0
            else "an overdamped mode takes the state to the origin after at most two switches"
        )
        reason = (
            head + ": " + "; ".join(parts) + (f"; simulation gives {sim:.6g}" if simulate else "")
        )
    else:
        status, verdict = Status.VERIFICATION_FAILED, Verdict.NOT_DECIDED
        reason = (
            f"closed form gives {growth:.6g} per cycle but the simulation gives "
            f"{sim:.6g}: " + "; ".join(parts)
        )
    return StateDependentAnalysis(
        certified=status is Status.CERTIFIED,
        status=status,
        reason=reason,
        margin=1.0 - growth,
        verified=verified,
        solver_status="exact",
        verdict=verdict,
        ratios=(ratios[0], ratios[1]),
        zetas=(zetas[0], zetas[1]),
        half_periods=(halves[0], halves[1]),
        growth=growth,
        simulated_growth=sim,
        **base,
    )


# -- 5b. arbitrary switching: the worst-case trajectory ---------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class ArbitrarySwitchingAnalysis(Certificate):
    """Exact verdict for arbitrary switching between two planar modes (worst-case trajectory).

    Attributes
    ----------
    verdict : Verdict
    case : str
        Which case of the analysis applied (whether each mode rotates, and why it matters).
    direction : str
        Direction of the worst-case rotation: ``"clockwise"``, ``"counterclockwise"`` or
        ``"none"`` (no trajectory can turn around the origin, or the convex hull is not Hurwitz).
    growth : float
        ``|x|`` gained by the worst-case trajectory over one full rotation (``exp(log_growth)``);
        stable iff ``< 1``. 0 if no trajectory turns; NaN if a convex combination of the modes is
        not Hurwitz (unstable without rotation).
    log_growth : float
        Natural log of ``growth`` (does not underflow).
    growth_cw, growth_ccw : float
        Per-rotation growth in each direction (0 where that rotation is impossible).
    convex_hull_hurwitz : bool
        Whether every ``α A1 + (1-α) A2``, ``α in [0, 1]``, is Hurwitz.
    switching_angles : tuple of float
        Angles in [0, π) of the lines where ``A1 x`` and ``A2 x`` are collinear [rad].
    sectors : tuple of (float, float, int)
        The worst-case switching law on [0, π): mode used on each angular sector (mirror by π).
    simulated_log_growth : float
        Log growth of the worst-case law simulated with exact flows (confirmation).

    ``margin`` is ``-log_growth`` (positive iff stable).
    """

    kind: ClassVar[str] = "arbitrary_switching_exact"
    verdict: Verdict
    case: str
    direction: str
    growth: float
    log_growth: float
    growth_cw: float
    growth_ccw: float
    convex_hull_hurwitz: bool
    switching_angles: tuple[float, ...]
    sectors: tuple[tuple[float, float, int], ...]
    simulated_log_growth: float


def _convex_hull_check(A1: np.ndarray, A2: np.ndarray) -> tuple[bool, float, float]:
    """Is every ``α A1 + (1-α) A2`` Hurwitz? Returns (ok, worst α, its spectral abscissa).

    The trace is affine in α and negative at both ends; the determinant is a quadratic
    ``det(A2 + α (A1 - A2))``, minimised exactly on [0, 1].
    """

    def det(a: float) -> float:
        return float(np.linalg.det(a * A1 + (1.0 - a) * A2))

    d0, d1, dh = det(0.0), det(1.0), det(0.5)
    # quadratic through (0, d0), (1/2, dh), (1, d1): q(α) = d0 + β α + γ α²
    gam = 2.0 * (d0 + d1 - 2.0 * dh)
    beta = d1 - d0 - gam
    cands = [0.0, 1.0]
    if gam > 0.0:
        cands.append(min(1.0, max(0.0, -beta / (2.0 * gam))))
    a_star = min(cands, key=det)
    abscissa = float(np.max(np.linalg.eigvals(a_star * A1 + (1.0 - a_star) * A2).real))
    return det(a_star) > 0.0, a_star, abscissa


def _log_growth(N: np.ndarray, R: np.ndarray, a: float, b: float) -> float:
    """``∫_a^b N(θ)/R(θ) dθ`` of two quadratic forms of the unit vector, ``R > 0`` on (a, b).

    ``d ln r / dθ = N/R`` along a trajectory of one mode. Where ``R`` nearly vanishes (a mode
    that barely rotates, e.g. critically damped modes) the integrand is a near-pole that
    adaptive quadrature cannot resolve, so the integral is taken in closed form:
    ``N = λ R + μ R' + ν`` (all three in the span of ``1, cos 2θ, sin 2θ``) gives
    ``λ (b - a) + μ ln(R(b)/R(a)) + ν ∫ dθ/R``. Where ``R`` is nearly constant that
    decomposition is ill-conditioned instead, and the smooth integrand goes to quadrature.
    """
    (aN, hN, kN), (aR, hR, kR) = _fourier(N), _fourier(R)
    rho = math.hypot(hR, kR)
    if rho < 1e-3 * abs(aR):  # R within 0.1 % of constant: smooth, quadrature is exact
        val, _ = scipy.integrate.quad(
            lambda th: _qf(N, th) / _qf(R, th), a, b, epsabs=1e-13, epsrel=1e-12, limit=400
        )
        return float(val)
    # cos 2θ and sin 2θ coefficients of λ R + μ R': [[hR, 2kR], [kR, -2hR]] (λ, μ) = (hN, kN)
    lam = (hN * hR + kN * kR) / rho**2
    mu = (hN * kR - kN * hR) / (2.0 * rho**2)
    nu = aN - lam * aR
    Ra, Rb = _qf(R, a), _qf(R, b)
    with np.errstate(divide="ignore"):  # R = 0 at an end: the growth is unbounded
        log_ratio = float(np.log(Rb) - np.log(Ra))
    return lam * (b - a) + mu * log_ratio + nu * _inverse_form_integral(R, a, b)


def _fourier(M: np.ndarray) -> tuple[float, float, float]:
    """``(α, h, k)`` with ``xᵀMx = α + h cos 2θ + k sin 2θ`` for ``x = (cos θ, sin θ)``."""
    return 0.5 * (M[0, 0] + M[1, 1]), 0.5 * (M[0, 0] - M[1, 1]), float(M[0, 1])


def _inverse_form_integral(R: np.ndarray, a: float, b: float) -> float:
    """``∫_a^b dθ / (xᵀRx)`` in closed form, ``xᵀRx > 0`` on (a, b), ``b - a < π``.

    In coordinates turned to the middle of the sector, ``t = tan(θ - ψ)`` is continuous on it
    and ``dθ / xᵀRx = dt / (p t² + q t + r)``, a rational integral by the sign of its
    discriminant ``q² - 4 p r = -4 det R``.
    """
    psi = 0.5 * (a + b)
    c, s = math.cos(psi), math.sin(psi)
    T = np.array([[c, -s], [s, c]])
    M = T.T @ R @ T
    p, q, r = float(M[1, 1]), 2.0 * float(M[0, 1]), float(M[0, 0])
    ta, tb = math.tan(a - psi), math.tan(b - psi)
    disc = q * q - 4.0 * p * r
    scale = max(abs(p), abs(q), abs(r))
    if abs(p) <= 1e-15 * scale:  # linear in t
        if abs(q) <= 1e-15 * scale:
            return (tb - ta) / r
        return math.log(abs((q * tb + r) / (q * ta + r))) / q
    if disc < 0.0:
        w = math.sqrt(-disc)
        return 2.0 / w * (math.atan((2 * p * tb + q) / w) - math.atan((2 * p * ta + q) / w))
    if disc > 0.0:
        w = math.sqrt(disc)

        def f(t: float) -> float:
            return math.log(abs((2 * p * t + q - w) / (2 * p * t + q + w)))

        return (f(tb) - f(ta)) / w
    return -2.0 / (2 * p * tb + q) + 2.0 / (2 * p * ta + q)  # double root: p (t + q/2p)²


def _sectors(A1: np.ndarray, A2: np.ndarray, direction: float):
    """Worst-case law for rotation in ``direction`` (-1 clockwise, +1 counterclockwise).

    Returns ``(possible, log growth per rotation, sectors)``; each sector is ``(a, b, mode)``
    on [0, π). ``possible`` is False if some ray admits no rotation in that direction.
    """
    Ns = [_radial(A1), _radial(A2)]
    Rs = [direction * _angular(A1), direction * _angular(A2)]  # > 0: turns the right way
    # Can every ray be crossed? min over θ of max_i R_i(θ): at a minimiser one R_i is at its own
    # minimum (an eigenvector of R_i) or R_1 = R_2; check those candidates and a fine grid.
    cands = [float(v) for v in np.linspace(0.0, math.pi, 721)]
    for R in Rs:
        _, vecs = np.linalg.eigh(R)
        cands += [math.atan2(v[1], v[0]) % math.pi for v in vecs.T]
    cands += _qf_roots(Rs[0] - Rs[1])
    worst = min(max(_qf(R, th) for R in Rs) for th in cands)
    if worst <= 0.0:
        return False, -math.inf, ()
    Q = _sym(A1.T @ _E @ A2)  # (A1 x) × (A2 x): zero where the two velocities are collinear
    brk = {0.0, math.pi}
    for M in (Q, Rs[0], Rs[1]):
        brk.update(_qf_roots(M))
    brk_sorted = sorted(brk)
    # split long sectors so that none is wider than π/4 (the simulation aims at each end ray)
    edges = [brk_sorted[0]]
    for a, b in itertools.pairwise(brk_sorted):
        n = max(1, math.ceil((b - a) / (math.pi / 4)))
        edges += [a + (b - a) * k / n for k in range(1, n + 1)]
    total, sectors = 0.0, []
    for a, b in itertools.pairwise(edges):
        if b - a < 1e-15:
            continue
        mid = 0.5 * (a + b)
        rates = [
            (_qf(N, mid) / _qf(R, mid), i)
            for i, (N, R) in enumerate(zip(Ns, Rs, strict=True))
            if _qf(R, mid) > 0.0
        ]
        _, i = max(rates)
        N, R = Ns[i], Rs[i]
        total += _log_growth(N, R, a, b)
        if sectors and sectors[-1][2] == i + 1 and sectors[-1][1] == a:
            sectors[-1] = (sectors[-1][0], b, i + 1)
        else:
            sectors.append((a, b, i + 1))
    return True, 2.0 * total, tuple(sectors)


def simulate_worst_case(
    loop: SwitchedLoop,
    sectors: tuple[tuple[float, float, int], ...],
    direction: str,
    *,
    rotations: int = 1,
) -> float:
    """Simulate a sector switching law with exact flows; return the log growth per rotation.

    Parameters
    ----------
    loop : SwitchedLoop
        The modes.
    sectors : tuple of (a, b, mode)
        Law on [0, π) (extended to [π, 2π) by symmetry), e.g. ``analysis.sectors``.
    direction : {"clockwise", "counterclockwise"}
        Sense in which the law turns.
    rotations : int
        Number of full turns simulated.

    Returns
    -------
    float
        ``log(|x(end)| / |x(0)|) / rotations``; ``nan`` if a sector end is never reached.
    """
    if direction not in ("clockwise", "counterclockwise"):
        raise ValueError(f"direction must be 'clockwise' or 'counterclockwise', got {direction!r}")
    cw = direction == "clockwise"
    modes = loop.modes
    full = [(a, b, m) for a, b, m in sectors] + [
        (a + math.pi, b + math.pi, m) for a, b, m in sectors
    ]
    order = list(reversed(full)) if cw else full
    th = 2.0 * math.pi if cw else 0.0
    x = np.array([math.cos(th), math.sin(th)])
    logn = 0.0
    for _ in range(rotations):
        for a, b, m in order:
            A = modes[m - 1]
            end = a if cw else b
            u = np.array([math.cos(end), math.sin(end)])
            c = np.array([-u[1], u[0]])  # c·x = u × x = |x| sin(θx - θend)
            Rm = (-1.0 if cw else 1.0) * _angular(A)
            rmin = min(_qf(Rm, t) for t in np.linspace(min(a, b), max(a, b), 33))
            if rmin <= 0.0:
                return math.nan
            max_time = 2.0 * abs(b - a) / rmin + 10.0 / np.linalg.norm(A, 2)
            out = _flow_to_line(A, x, c, 1.0 if cw else -1.0, max_time)
            if out is None:
                return math.nan
            _, x, dlog = out
            logn += dlog
    return logn / rotations


def arbitrary_switching_exact(
    loop: SwitchedLoop | GainsLike, *, simulate: bool = True
) -> ArbitrarySwitchingAnalysis:
    """Exact stability verdict under arbitrary switching between two planar modes.

    Parameters
    ----------
    loop : SwitchedLoop or SwitchedGains
        Any two real 2x2 modes, or gains of (14).
    simulate : bool
        Confirm the verdict by simulating the worst-case switching law (:func:`simulate_worst_case`
        with exact flows; for a non-Hurwitz convex combination, fast periodic switching).

    Returns
    -------
    ArbitrarySwitchingAnalysis

    Notes
    -----
    Arbitrary switching is stable iff its convexification ``xdot in co{A1 x, A2 x}`` is, so
    consider ``xdot = A_α x``, ``A_α = α A1 + (1-α) A2``, and the worst trajectory.

    1. If some ``A_α`` is not Hurwitz, fast switching with duty α realises it: unstable.
    2. Otherwise, per unit of angle turned in a given sense, ``|x|`` grows at the rate
       ``N_α / R_α`` (radial over angular rate, ``R_α > 0`` for the chosen sense). This is a
       linear-fractional function of α, so its maximum is at a vertex: the worst case is
       bang-bang, using at each angle the mode (among those that turn the chosen way) with the
       larger ``N_i/R_i``. It switches where ``N_1 R_2 = N_2 R_1``, i.e. where ``A1 x`` and
       ``A2 x`` are collinear (Margaliot 2006; Boscain 2002). If every ray can be crossed in that
       sense, the growth over one rotation is ``exp(2 ∫_0^π max_i N_i/R_i dθ)``, computed by
       quadrature on the sectors between collinearity lines; the switched system is stable iff it
       is ``< 1`` (then ``V = |x| exp(W(θ))`` with ``W' `` between the extreme rates is a
       Lyapunov function), and a growth ``> 1`` is a diverging switching law.
    3. A mode with real eigenvalues does not rotate: it has invariant rays and turns either way
       depending on the ray. If some ray can be crossed in neither sense by either mode, no
       trajectory turns around the origin; since every ``A_α`` is Hurwitz, going back and forth
       contracts (where one mode turns each way, ``N_1/R_1 + N_2/|R_2| < 0`` because the
       combination with ``R_α = 0`` has a negative real eigenvalue), and the system is stable.
       There is no rotating worst case to simulate then, so the verdict ``stable`` is issued only
       when the Shorten–Narendra test confirms it (a CQLF exists; in 600 random Hurwitz pairs of
       this case it always did); otherwise the answer is ``not decided``.

    A growth within ``LOG_GROWTH_TOL`` of 1 is marginal and reported as ``not decided``.

    Examples
    --------
    >>> res = arbitrary_switching_exact(SwitchedLoop.from_gains(108.76, 9.902, 58.118, 5.865))
    >>> res.verdict.value, res.direction, round(res.growth, 3)
    ('stable', 'clockwise', 0.485)
    """
    loop = as_loop(loop)
    A1, A2 = loop.modes
    Q = _sym(A1.T @ _E @ A2)
    angles = tuple(_qf_roots(Q))
    base = dict(
        assumptions=(
            "xdot = A_i x with A_i in {A1, A2} and any switching law, arbitrarily fast "
            "(covers noise-driven switching on qdot = 0)",
            "planar linear modes; exact up to quadrature error (~1e-12 in log growth)",
        ),
        covers_switching=True,
        solver="worst-case trajectory (quadrature) + exact-flow simulation",
        A1=A1,
        A2=A2,
        matrices={"collinearity_form": Q},
        switching_angles=angles,
    )
    bad = loop.not_stabilizing_reason()
    if bad:
        return ArbitrarySwitchingAnalysis(
            certified=False,
            status=Status.NOT_STABILIZING,
            reason=bad,
            margin=math.nan,
            verified=False,
            solver_status="not evaluated",
            verdict=Verdict.NOT_STABILIZING,
            case="a mode is not Hurwitz",
            direction="none",
            growth=math.nan,
            log_growth=math.nan,
            growth_cw=math.nan,
            growth_ccw=math.nan,
            convex_hull_hurwitz=False,
            sectors=(),
            simulated_log_growth=math.nan,
            **base,
        )
    rotates = _rotation_of_modes(A1, A2)
    hull_ok, a_star, absc = _convex_hull_check(A1, A2)
    if not hull_ok:
        return _hull_not_hurwitz(A1, A2, a_star, absc, rotates, simulate, base)
    w = _worst_case(A1, A2, rotates)
    sim = math.nan
    verified = True
    if simulate and w.direction != "none":
        sim = simulate_worst_case(loop, w.sectors, w.direction)
        verified = math.isfinite(sim) and abs(sim - w.L) <= SIM_RTOL * (1.0 + abs(w.L))
    cqlf_confirms = False
    if w.direction == "none":
        # No trajectory turns, so there is no periodic worst case to simulate. The verdict is
        # confirmed independently only if a common quadratic Lyapunov function exists.
        cqlf_confirms = verified = shorten_narendra(loop).exists
    verdict = _growth_verdict(w.direction, w.L, cqlf_confirms)
    growth = 0.0 if w.direction == "none" else math.exp(w.L)
    if (
        not verified
        and w.direction != "none"
        and math.isnan(sim)
        and w.L < -LOG_GROWTH_TOL
        and shorten_narendra(loop).exists
    ):
        # The simulation could not follow the worst case (a mode that barely rotates, e.g. two
        # nearly identical critically damped modes): a common quadratic Lyapunov function
        # confirms the stable verdict independently instead.
        cqlf_confirms = verified = True
        status = Status.CERTIFIED
        reason = (
            f"worst-case growth per rotation {growth:.6g} < 1; the simulation could not "
            "follow the worst case (a mode barely rotates), confirmed by Shorten–Narendra: "
            "a common quadratic Lyapunov function exists"
        )
    elif not verified and w.direction != "none":
        status = Status.VERIFICATION_FAILED
        reason = (
            f"quadrature gives log growth {w.L:.9g} per rotation but the simulated worst "
            f"case gives {sim:.9g}"
        )
        verdict = Verdict.NOT_DECIDED
    else:
        status, reason = _growth_status(verdict, w.direction, growth, sim)
    return ArbitrarySwitchingAnalysis(
        certified=status is Status.CERTIFIED,
        status=status,
        reason=reason,
        margin=-w.L if w.direction != "none" else (math.inf if cqlf_confirms else math.nan),
        verified=verified,
        solver_status="exact",
        verdict=verdict,
        case=w.case,
        direction=w.direction,
        growth=growth,
        log_growth=w.L,
        growth_cw=w.growth_cw,
        growth_ccw=w.growth_ccw,
        convex_hull_hurwitz=True,
        sectors=w.sectors,
        simulated_log_growth=sim,
        **base,
    )


def _complex_eigs(A: np.ndarray) -> bool:
    """Complex eigenvalues, i.e. the angular rate ``xᵀ E A x`` is definite: the mode rotates."""
    return bool(np.trace(A) ** 2 - 4.0 * np.linalg.det(A) < 0.0)


def _rotation_of_modes(A1: np.ndarray, A2: np.ndarray) -> list[str]:
    """How each mode turns, in words."""
    rotates = []
    for i, A in enumerate((A1, A2), start=1):
        ev = np.linalg.eigvals(A)
        if _complex_eigs(A):
            sense = "clockwise" if _angular(A)[0, 0] < 0 else "counterclockwise"
            rotates.append(f"mode {i} has complex eigenvalues and turns {sense}")
        else:
            rotates.append(
                f"mode {i} has real eigenvalues {np.round(ev.real, 6).tolist()} and does not "
                "rotate (its eigenvector rays are invariant)"
            )
    return rotates


def _hull_not_hurwitz(A1, A2, a_star, absc, rotates, simulate, base) -> ArbitrarySwitchingAnalysis:
    """Case 1 of :func:`arbitrary_switching_exact`: fast switching realises a bad ``A_α``."""
    sim = math.nan
    verified = True
    if simulate:
        # fast periodic switching with duty a_star: the period map's spectral radius
        T = 1e-3 / max(np.linalg.norm(A1, 2), np.linalg.norm(A2, 2))
        M = scipy.linalg.expm(A1 * a_star * T) @ scipy.linalg.expm(A2 * (1 - a_star) * T)
        sim = math.log(max(abs(np.linalg.eigvals(M)))) / T  # growth rate [1/s]
        verified = sim > 0.0 if absc > 0.0 else sim >= -1e-6
    verdict = Verdict.UNSTABLE if absc > 0.0 and verified else Verdict.NOT_DECIDED
    reason = (
        f"the convex combination {a_star:.6g} A1 + {1 - a_star:.6g} A2 has spectral "
        f"abscissa {absc:.6g} >= 0; fast switching with that duty cycle realises it"
        + (f" (simulated growth rate {sim:.6g} 1/s)" if simulate else "")
    )
    return ArbitrarySwitchingAnalysis(
        certified=False,
        status=Status.NOT_CERTIFIED if verified else Status.VERIFICATION_FAILED,
        reason=reason,
        margin=-absc,
        verified=verified,
        solver_status="exact",
        verdict=verdict,
        case="; ".join(rotates) + "; the convex hull is not Hurwitz",
        direction="none",
        growth=math.nan,
        log_growth=math.nan,
        growth_cw=math.nan,
        growth_ccw=math.nan,
        convex_hull_hurwitz=False,
        sectors=(),
        simulated_log_growth=sim,
        **base,
    )


@dataclass(frozen=True)
class _WorstCase:
    """The worst rotating trajectory of cases 2 and 3 of :func:`arbitrary_switching_exact`."""

    direction: str
    L: float
    sectors: tuple
    case: str
    growth_cw: float
    growth_ccw: float


def _worst_case(A1: np.ndarray, A2: np.ndarray, rotates: list[str]) -> _WorstCase:
    ok_cw, L_cw, sec_cw = _sectors(A1, A2, -1.0)
    ok_ccw, L_ccw, sec_ccw = _sectors(A1, A2, +1.0)
    g_cw = math.exp(L_cw) if ok_cw else 0.0
    g_ccw = math.exp(L_ccw) if ok_ccw else 0.0
    if not (ok_cw or ok_ccw):
        case = (
            "; ".join(rotates) + "; some ray can be crossed in neither sense, so no "
            "trajectory turns around the origin, and back-and-forth motion contracts because "
            "every convex combination is Hurwitz"
        )
        return _WorstCase("none", -math.inf, (), case, g_cw, g_ccw)
    if ok_cw and (not ok_ccw or L_cw >= L_ccw):
        direction, L, sectors = "clockwise", L_cw, sec_cw
    else:
        direction, L, sectors = "counterclockwise", L_ccw, sec_ccw
    other = {"clockwise": ok_ccw, "counterclockwise": ok_cw}[direction]
    rotates = list(rotates)
    for i, A in enumerate((A1, A2), start=1):
        if not _complex_eigs(A):
            used = any(m == i for _, _, m in sectors)
            rotates.append(
                f"mode {i} enters the worst case only on sectors where it turns {direction}"
                if used
                else f"mode {i} is not used by the worst case"
            )
    case = "; ".join(rotates) + (
        f"; the worst-case trajectory turns {direction}"
        + (
            " (rotation the other way is also possible and grows less)"
            if other
            else " (the other sense is blocked on some ray)"
        )
        + ", switching where A1 x and A2 x are collinear"
    )
    return _WorstCase(direction, L, sectors, case, g_cw, g_ccw)


def _growth_verdict(direction: str, L: float, cqlf_confirms: bool) -> Verdict:
    if direction == "none":
        return Verdict.STABLE if cqlf_confirms else Verdict.NOT_DECIDED
    if L < -LOG_GROWTH_TOL:
        return Verdict.STABLE
    if L > LOG_GROWTH_TOL:
        return Verdict.UNSTABLE
    return Verdict.NOT_DECIDED


def _growth_status(
    verdict: Verdict, direction: str, growth: float, sim: float
) -> tuple[Status, str]:
    """Status and reason of a verified worst-case analysis."""
    if verdict is Verdict.STABLE:
        if direction != "none":
            return Status.CERTIFIED, (
                f"worst-case growth per rotation {growth:.6g} < 1"
                + (f" (simulated: {math.exp(sim):.6g})" if math.isfinite(sim) else "")
            )
        return Status.CERTIFIED, (
            "no trajectory can turn around the origin and the convex hull is Hurwitz; "
            "confirmed by Shorten–Narendra: a common quadratic Lyapunov function exists"
        )
    if verdict is Verdict.UNSTABLE:
        return Status.NOT_CERTIFIED, (
            f"the worst-case switching law grows |x| by {growth:.6g} per rotation "
            f"(simulated: {math.exp(sim):.6g}): arbitrary switching is unstable"
            if math.isfinite(sim)
            else f"the worst-case switching law grows |x| by {growth:.6g} per rotation"
        )
    if direction == "none":
        return Status.NOT_CERTIFIED, (
            "no trajectory can turn around the origin and the convex hull is Hurwitz, which "
            "implies stability by the argument of case 3 (Notes), but no common quadratic "
            "Lyapunov function exists to confirm it independently"
        )
    return Status.NOT_CERTIFIED, (
        f"worst-case growth {growth:.12g} is within {LOG_GROWTH_TOL:g} of 1 (marginal)"
    )
