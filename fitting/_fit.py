"""Fitting the switched compliance law (14) to optimal trajectories (paper section II-C).

The default fit is linear least squares *in time*: for each phase ``i``

    minimise  ∫_{phase i} (u*(t) - K_i q(t) - D_i qdot(t))² dt,

with the integral evaluated by the quadrature that the collocation defines (``quad_t``,
``quad_w``; ``∫ f dt ≈ Σ quad_w f(quad_t)``) or by a dense uniform Gauss rule on the solution's
interpolant. A least-squares fit over the solver's *nodes* would weight each node equally and so
depend on where the mesh happens to be fine; the integral does not. Neither does it depend on the
horizon once the state has decayed (the tail contributes ``O(|x(T)|²)``).
"""

from __future__ import annotations

import enum
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from fitting._gains import SwitchedGains, switched_linear_response
from ocp.model import PendulumModel, check_finite
from ocp.result import OCPResult

__all__ = ["FitStatus", "PhaseFit", "RegulatorFit", "fit_regulator", "fit_trajectory"]

QUADRATURES = ("collocation", "dense")
#: a closed-loop state mismatch above this (relative to the peaks of the optimal states) means
#: the law's response has left the optimal trajectory by more than the trajectory's own size
_DIVERGED_RMS = 1.0


class FitStatus(enum.Enum):
    """Whether the fitted law (14) is usable."""

    #: both phases stabilise the plant and the closed loop follows the optimal trajectory
    OK = "ok"
    #: a phase is not Hurwitz (condition (13) fails): the law does not stabilise the plant
    NOT_STABILIZING = "not_stabilizing"
    #: the closed-loop response of the law leaves the optimal trajectory (state mismatch > 1 or
    #: not finite), or the trajectory-matching optimiser did not converge
    DIVERGED = "diverged"


@dataclass(frozen=True)
class PhaseFit:
    """Fit of one phase of (14).

    Attributes
    ----------
    phase : int
        1 (``qdot0 * qdot > 0``) or 2 (``qdot0 * qdot <= 0``).
    K, D : float
        Fitted stiffness [N·m/rad] and damping [N·m·s/rad].
    rms_residual : float
        ``sqrt(∫ r² dt / ∫ dt)`` of the torque residual ``r = u* - K q - D qdot`` over the phase
        [N·m]. The phase-2 value shrinks as the horizon grows (its tail is ~0); compare ``ise``.
    ise : float
        Integral of the squared residual over the phase [N²·m²·s]; horizon independent.
    r_squared : float
        Uncentred coefficient of determination ``1 - ∫ r² / ∫ u*²`` (the law has no intercept).
    t_span : tuple of float
        Earliest and latest time with quadrature weight in the phase [s].
    duration : float
        Total time in the phase, summed over the trajectories [s].
    n_nodes : int
        Number of quadrature nodes with weight in the phase.
    """

    phase: int
    K: float
    D: float
    rms_residual: float
    ise: float
    r_squared: float
    t_span: tuple[float, float]
    duration: float
    n_nodes: int


@dataclass(frozen=True)
class RegulatorFit:
    """Gains of (14) fitted to one or several optimal trajectories.

    Attributes
    ----------
    gains : SwitchedGains
        ``K1, D1, K2, D2`` (also available as properties of this object).
    phase1, phase2 : PhaseFit
        Per-phase gains and fit quality, always measured as the *torque* residual on the optimal
        trajectory, whatever the method.
    method : str
        ``"torque"`` (:func:`fit_regulator`) or ``"trajectory"`` (:func:`fit_trajectory`).
    quadrature : str
        ``"collocation"`` or ``"dense"``.
    gamma, delta : float
        Weights of J2 shared by the trajectories.
    qdot0, t_switch : tuple of float
        Initial velocity [rad/s] and switching time [s] of each trajectory.
    rms_residual : float
        Torque residual RMS over both phases and all trajectories [N·m].
    trajectory_rms : float
        RMS over time of the closed-loop state mismatch of (14) with these gains against the
        optimal trajectory, each state divided by its peak magnitude [-].
    success : bool
        False only if the trajectory-matching optimiser did not converge.
    message : str
        What the optimiser said (or ``"linear least squares"``).
    status : FitStatus
        ``OK``, ``NOT_STABILIZING`` or ``DIVERGED``; a least-squares fit always *exists*, this
        says whether the law it gives can be used.
    reason : str
        Why the status is not ``OK`` (empty if it is).
    """

    gains: SwitchedGains
    phase1: PhaseFit
    phase2: PhaseFit
    method: str
    quadrature: str
    gamma: float
    delta: float
    qdot0: tuple[float, ...]
    t_switch: tuple[float, ...]
    rms_residual: float
    trajectory_rms: float
    success: bool = True
    message: str = "linear least squares"
    status: FitStatus = FitStatus.OK
    reason: str = ""

    @property
    def ok(self) -> bool:
        """The status is ``OK``."""
        return self.status is FitStatus.OK

    @property
    def K1(self) -> float:
        return self.gains.K1

    @property
    def D1(self) -> float:
        return self.gains.D1

    @property
    def K2(self) -> float:
        return self.gains.K2

    @property
    def D2(self) -> float:
        return self.gains.D2

    def summary(self) -> dict:
        """JSON-friendly summary (``K1``, ``D1``, ``K2``, ``D2``, ``rms_residual``, phases...)."""

        def phase(p: PhaseFit) -> dict:
            return {
                "K": p.K,
                "D": p.D,
                "rms_residual": p.rms_residual,
                "ise": p.ise,
                "r_squared": p.r_squared,
                "t_span": list(p.t_span),
                "duration": p.duration,
                "n_nodes": p.n_nodes,
            }

        return {
            "K1": self.K1,
            "D1": self.D1,
            "K2": self.K2,
            "D2": self.D2,
            "rms_residual": self.rms_residual,
            "trajectory_rms": self.trajectory_rms,
            "method": self.method,
            "quadrature": self.quadrature,
            "gamma": self.gamma,
            "delta": self.delta,
            "qdot0": list(self.qdot0),
            "t_switch": list(self.t_switch),
            "success": self.success,
            "message": self.message,
            "status": self.status.value,
            "reason": self.reason,
            "phase1": phase(self.phase1),
            "phase2": phase(self.phase2),
        }


@dataclass(frozen=True)
class _Samples:
    """Quadrature samples of all trajectories with their phase weights."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    u: np.ndarray
    w: dict[int, np.ndarray]


# -- input checks -----------------------------------------------------------------------------
def _as_results(results: OCPResult | Sequence[OCPResult]) -> tuple[OCPResult, ...]:
    if isinstance(results, OCPResult):
        results = (results,)
    try:
        out = tuple(results)
    except TypeError:
        raise ValueError(
            f"results must be an OCPResult or a sequence of them, got {type(results).__name__}"
        ) from None
    if not out:
        raise ValueError("results is empty: at least one optimal trajectory is needed")
    for i, r in enumerate(out):
        if not isinstance(r, OCPResult):
            raise ValueError(f"results[{i}] must be an OCPResult, got {type(r).__name__}")
        if not r.ok:
            raise ValueError(
                f"results[{i}] (qdot0 = {r.problem.qdot0:g}) has no optimal trajectory: status "
                f"{r.status.value!r}: {r.message}"
            )
        if r.problem.qdot0 == 0.0:
            raise ValueError(f"results[{i}] has qdot0 = 0: the phases of (14) are undefined")
    p0 = out[0].problem
    for i, r in enumerate(out[1:], start=1):
        p = r.problem
        if (p.gamma, p.delta) != (p0.gamma, p0.delta):
            raise ValueError(
                f"results[{i}] has gamma = {p.gamma:g}, delta = {p.delta:g} but results[0] has "
                f"gamma = {p0.gamma:g}, delta = {p0.delta:g}: one regulator fits one cost"
            )
        if p.model != p0.model:
            raise ValueError(f"results[{i}] uses a different PendulumModel from results[0]")
        if (p.box, p.nonlinear) != (p0.box, p0.nonlinear):
            raise ValueError(
                f"results[{i}] has box = {p.box}, nonlinear = {p.nonlinear} but results[0] has "
                f"box = {p0.box}, nonlinear = {p0.nonlinear}: one regulator fits one problem"
            )
    return out


def _check_quadrature(quadrature: str, dense_step: float) -> float:
    if quadrature not in QUADRATURES:
        raise ValueError(f"quadrature must be one of {QUADRATURES}, got {quadrature!r}")
    dense_step = check_finite("dense_step", dense_step)
    if dense_step <= 0:
        raise ValueError(f"dense_step must be > 0 s, got {dense_step}")
    return dense_step


# -- samples and phases -----------------------------------------------------------------------
_GAUSS = np.polynomial.legendre.leggauss(6)


def _dense_rule(a: float, b: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Composite 6-point Gauss-Legendre rule on uniform panels of width <= step."""
    n = max(1, math.ceil((b - a) / step))
    edges = np.linspace(a, b, n + 1)
    x, wx = _GAUSS
    lo, hi = edges[:-1, None], edges[1:, None]
    return (0.5 * (hi - lo) * (x + 1) + lo).ravel(), (0.5 * (hi - lo) * wx).ravel()


def _samples_of(res: OCPResult, i: int, quadrature: str, dense_step: float):
    """``(t, w, x, u)`` of one result on the requested quadrature."""
    if quadrature == "collocation":
        t, w = np.asarray(res.quad_t, float), np.asarray(res.quad_w, float)
        x, u = np.asarray(res.quad_x, float), np.asarray(res.quad_u, float)
        if t.size == 0:
            raise ValueError(
                f"results[{i}] carries no collocation quadrature (quad_t is empty); "
                "use quadrature='dense' to integrate its interpolant instead"
            )
        if not (w.shape == t.shape == u.shape and x.shape == (t.size, 2)):
            raise ValueError(
                f"results[{i}]: quad_t {t.shape}, quad_w {w.shape}, quad_x {x.shape} and quad_u "
                f"{u.shape} do not match (expected (n,), (n,), (n, 2), (n,))"
            )
        if np.any(w < 0):
            raise ValueError(f"results[{i}]: quad_w has negative weights")
    else:
        T = res.horizon
        ts = res.t_switch
        pieces = [0.0, ts, T] if (math.isfinite(ts) and 0.0 < ts < T) else [0.0, T]
        rules = [_dense_rule(a, b, dense_step) for a, b in itertools.pairwise(pieces)]
        t = np.concatenate([r[0] for r in rules])
        w = np.concatenate([r[1] for r in rules])
        x, u = res(t)
        x, u = np.asarray(x, float).reshape(t.size, 2), np.asarray(u, float).ravel()
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        raise ValueError(f"results[{i}]: the trajectory has non-finite values")
    return t, w, x, u


def _phase_weights(t, w, qd, sgn, t_switch, horizon) -> tuple[np.ndarray, np.ndarray]:
    """Split the quadrature weights between the phases of (14).

    A node belongs to phase 1 iff ``qdot0 * qdot > 0``. A node *on* the switch ``t_switch``
    (a Radau or Lobatto end point of the mesh interval that ends there) has ``qdot ≈ 0`` and its
    sign is noise; its weight belongs to the interval(s) it closes. The share given to phase 1
    is the one that makes the phase-1 weights integrate ``1`` to exactly ``t_switch``.
    """
    w1 = np.where(sgn * qd > 0, w, 0.0)
    if math.isfinite(t_switch):
        tol = 1e-9 * max(1.0, horizon)
        at = np.abs(t - t_switch) <= tol
        wb = float(w[at].sum())
        if wb > 0:
            before = float(w[t < t_switch - tol].sum())
            alpha = min(1.0, max(0.0, (t_switch - before) / wb))
            w1 = np.where(at, alpha * w, w1)
    return w1, w - w1


def _collect(results, quadrature, dense_step) -> _Samples:
    parts = []
    for i, r in enumerate(results):
        t, w, x, u = _samples_of(r, i, quadrature, dense_step)
        sgn = math.copysign(1.0, r.problem.qdot0)
        w1, w2 = _phase_weights(t, w, x[:, 1], sgn, r.t_switch, r.horizon)
        parts.append((t, x[:, 0], x[:, 1], u, w1, w2))
    cat = [np.concatenate([p[k] for p in parts]) for k in range(6)]
    return _Samples(t=cat[0], q=cat[1], qd=cat[2], u=cat[3], w={1: cat[4], 2: cat[5]})


def _lstsq(s: _Samples, phase: int) -> tuple[float, float]:
    w = s.w[phase]
    if not np.any(w > 0):
        rule = "qdot0*qdot > 0" if phase == 1 else "qdot0*qdot <= 0"
        raise ValueError(
            f"phase {phase} is empty: no quadrature weight where {rule}; the trajectory "
            "never reaches that phase within the horizon"
        )
    sw = np.sqrt(w)
    X = np.column_stack([s.q, s.qd]) * sw[:, None]
    col = np.linalg.norm(X, axis=0)
    if np.any(col == 0):
        raise ValueError(
            f"phase {phase} data do not determine K{phase} and D{phase} "
            "(q or qdot is identically zero there)"
        )
    coef, _, rank, sv = np.linalg.lstsq(X / col, s.u * sw, rcond=None)
    if rank < 2 or sv[-1] < 1e-10 * sv[0]:
        raise ValueError(
            f"phase {phase} data do not determine K{phase} and D{phase} (rank-deficient design, "
            f"singular values {sv})"
        )
    K, D = coef / col
    return float(K), float(D)


def _phase_fit(s: _Samples, phase: int, K: float, D: float) -> PhaseFit:
    w = s.w[phase]
    r = s.u - K * s.q - D * s.qd
    ise = float(w @ r**2)
    dur = float(w.sum())
    uu = float(w @ s.u**2)
    on = w > 0
    return PhaseFit(
        phase=phase,
        K=K,
        D=D,
        rms_residual=math.sqrt(ise / dur) if dur > 0 else math.nan,
        ise=ise,
        r_squared=1.0 - ise / uu if uu > 0 else math.nan,
        t_span=(float(s.t[on].min()), float(s.t[on].max())),
        duration=dur,
        n_nodes=int(on.sum()),
    )


def _closed_loop_states(
    model: PendulumModel, gains: SwitchedGains, res: OCPResult, t: np.ndarray
) -> np.ndarray:
    """State of the loop (14) from the trajectory's initial state, at ``t`` (sorted inside)."""
    order = np.argsort(t, kind="stable")
    out = np.empty((t.size, 2))
    if res.problem.nonlinear:
        from fitting._simulate import ClosedLoop  # only the sin q plant needs an integrator

        loop = ClosedLoop(
            model, gains, nonlinear=True, horizon=float(t.max()), check_stability=False
        )
        sim = loop.simulate(qdot0=res.problem.qdot0)
        out[order] = sim.state_at(t[order])
    else:
        out[order] = switched_linear_response(model, gains, t[order], qdot0=res.problem.qdot0).x
    return out


def _trajectory_residuals(results, gains, per_result, scale) -> np.ndarray:
    res_list = []
    for r, (t, w, x) in zip(results, per_result, strict=True):
        xc = _closed_loop_states(r.problem.model, gains, r, t)
        res_list.append(((xc - x) / scale * np.sqrt(w)[:, None]).ravel())
    return np.concatenate(res_list)


def _per_result(results, quadrature, dense_step):
    out = []
    for i, r in enumerate(results):
        t, w, x, _ = _samples_of(r, i, quadrature, dense_step)
        out.append((t, w, x))
    return out


def _finish(results, s, gains, method, quadrature, per_result, scale, success, message):
    p1 = _phase_fit(s, 1, gains.K1, gains.D1)
    p2 = _phase_fit(s, 2, gains.K2, gains.D2)
    total_w = sum(float(w.sum()) for _, w, _ in per_result)
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging law overflows: reported
        mis = _trajectory_residuals(results, gains, per_result, scale)
        traj_rms = math.sqrt(float(mis @ mis) / total_w)
    status, reason = _fit_status(results[0].problem.model, gains, traj_rms, success, message)
    return RegulatorFit(
        gains=gains,
        phase1=p1,
        phase2=p2,
        method=method,
        quadrature=quadrature,
        gamma=results[0].problem.gamma,
        delta=results[0].problem.delta,
        qdot0=tuple(r.problem.qdot0 for r in results),
        t_switch=tuple(float(r.t_switch) for r in results),
        rms_residual=math.sqrt((p1.ise + p2.ise) / (p1.duration + p2.duration)),
        trajectory_rms=traj_rms,
        success=success,
        message=message,
        status=status,
        reason=reason,
    )


def _fit_status(
    model: PendulumModel, gains: SwitchedGains, traj_rms: float, success: bool, message: str
) -> tuple[FitStatus, str]:
    mismatch = f"closed-loop state mismatch {traj_rms:.3g} (relative to the optimal states)"
    bad = gains.unstable_modes(model)
    if bad:
        return FitStatus.NOT_STABILIZING, "; ".join(bad) + "; " + mismatch
    if not success:
        return FitStatus.DIVERGED, f"the trajectory-matching optimiser did not converge: {message}"
    if not traj_rms <= _DIVERGED_RMS:  # also NaN
        return FitStatus.DIVERGED, f"{mismatch} > {_DIVERGED_RMS:g}"
    return FitStatus.OK, ""


def _scale(per_result) -> np.ndarray:
    x = np.concatenate([p[2] for p in per_result])
    sc = np.max(np.abs(x), axis=0)
    return np.where(sc > 0, sc, 1.0)


# -- public API -------------------------------------------------------------------------------
def fit_regulator(
    results: OCPResult | Sequence[OCPResult],
    *,
    quadrature: str = "collocation",
    dense_step: float = 0.005,
) -> RegulatorFit:
    """Fit (14) to optimal controls by least squares in time, one linear problem per phase.

    Minimises ``Σ_j ∫_{phase i of trajectory j} (u*_j - K_i q_j - D_i qdot_j)² dt`` for
    ``i = 1, 2``: phase 1 where ``qdot0_j qdot_j > 0``, phase 2 where ``qdot0_j qdot_j <= 0``.
    Several trajectories are fitted together by summing their integrals (the paper fits
    ``qdot0 = ±0.9`` together; without torque limits the two are mirror images and give the same
    gains as either alone).

    Parameters
    ----------
    results : OCPResult or sequence of OCPResult
        Optimal trajectories sharing ``gamma``, ``delta`` and the model; each must be ``OPTIMAL``.
    quadrature : {"collocation", "dense"}
        ``"collocation"`` integrates with the result's own quadrature (``quad_t``, ``quad_w``);
        ``"dense"`` integrates the interpolant ``res(t)`` with a 6-point Gauss rule on uniform
        panels of width ``dense_step``, split at ``t_switch``.
    dense_step : float
        Panel width of the dense rule [s].

    Returns
    -------
    RegulatorFit
        Gains, per-phase residual RMS, uncentred R², time spans, closed-loop state mismatch.

    Raises
    ------
    ValueError
        If a result is not ``OPTIMAL`` ("no optimal trajectory"), results disagree on
        ``gamma``/``delta``/model, a phase is empty or its data do not determine the gains, or
        an option is invalid.

    Notes
    -----
    The fitted gains do not depend on the mesh (any accurate quadrature gives the same integral)
    or on the horizon once ``x(T) ≈ 0``. For ``gamma = 0`` the optimum is ``u* = K q + D qdot``
    (eq. 6) and the fit returns ``K1 = K2 = K``, ``D1 = D2 = D`` exactly.

    The paper's ``qdot0 = ±0.9`` fit (Table II) is necessarily one of the *unconstrained* J2:
    with the foot limits (11), ``qdot0 = -0.9`` is beyond the backward capture bound
    ``-omega d2 / l ≈ -0.58 rad/s`` (:meth:`PendulumModel.capture_bounds`), so no
    box-constrained optimum exists for it (the solver returns ``UNRECOVERABLE``).

    Examples
    --------
    >>> from ocp.model import PendulumModel
    >>> from fitting.testing import lqr_result
    >>> fit = fit_regulator(lqr_result(PendulumModel(), 0.9))
    >>> round(fit.K1, 3), round(fit.D2, 3)
    (110.068, 25.096)
    """
    dense_step = _check_quadrature(quadrature, dense_step)
    results = _as_results(results)
    s = _collect(results, quadrature, dense_step)
    K1, D1 = _lstsq(s, 1)
    K2, D2 = _lstsq(s, 2)
    gains = SwitchedGains(K1=K1, D1=D1, K2=K2, D2=D2)
    per = _per_result(results, quadrature, dense_step)
    return _finish(
        results, s, gains, "torque", quadrature, per, _scale(per), True, "linear least squares"
    )


def fit_trajectory(
    results: OCPResult | Sequence[OCPResult],
    *,
    initial: SwitchedGains | None = None,
    quadrature: str = "collocation",
    dense_step: float = 0.005,
) -> RegulatorFit:
    """Fit (14) by matching the closed-loop response to the optimal trajectory.

    Nonlinear least squares over ``(K1, D1, K2, D2)`` of
    ``Σ_j ∫ |(x_cl,j(t) - x*_j(t)) / x_scale|² dt``, where ``x_cl`` is the response of the plant
    (linear (3) in closed form, or the ``sin q`` plant if the problem is nonlinear) under (14)
    from ``(0, qdot0_j)``, and ``x_scale`` the peak ``|q*|`` and ``|qdot*|``, so that both
    states count alike. The integral uses the same quadrature as :func:`fit_regulator`.

    Parameters
    ----------
    results : OCPResult or sequence of OCPResult
        As for :func:`fit_regulator`.
    initial : SwitchedGains, optional
        Starting point; default the torque fit of :func:`fit_regulator`.
    quadrature, dense_step
        As for :func:`fit_regulator`.

    Returns
    -------
    RegulatorFit
        With ``method = "trajectory"``; ``success``/``message`` report the optimiser. The
        per-phase statistics are the torque residuals of these gains on the optimal trajectory.

    Raises
    ------
    ValueError
        As for :func:`fit_regulator`, or if ``initial`` is not a SwitchedGains.
    """
    dense_step = _check_quadrature(quadrature, dense_step)
    results = _as_results(results)
    s = _collect(results, quadrature, dense_step)
    if initial is None:
        initial = SwitchedGains(*_lstsq(s, 1), *_lstsq(s, 2))
    elif not isinstance(initial, SwitchedGains):
        raise ValueError(f"initial must be a SwitchedGains, got {type(initial).__name__}")
    else:
        _lstsq(s, 1), _lstsq(s, 2)  # the same empty-phase checks as the torque fit
    per = _per_result(results, quadrature, dense_step)
    scale = _scale(per)
    p0 = np.array(initial.as_tuple())

    def fun(p):
        return _trajectory_residuals(results, SwitchedGains(*p), per, scale)

    sol = scipy.optimize.least_squares(
        fun,
        p0,
        x_scale=np.maximum(np.abs(p0), 1.0),
        xtol=1e-12,
        ftol=1e-14,
        gtol=1e-12,
        method="trf",
    )
    gains = SwitchedGains(*(float(v) for v in sol.x))
    return _finish(
        results, s, gains, "trajectory", quadrature, per, scale, bool(sol.success), str(sol.message)
    )
