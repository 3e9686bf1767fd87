"""Gains of the switched law (14) chosen by minimising its closed-loop J2 directly.

The regression of :func:`fitting.fit_regulator` makes ``K_i q + D_i qdot`` close to ``u*`` in
the least-squares sense; it does not ask what the law *costs* when it runs. Here the four gains
are the decision variables of the closed-loop problem

    minimise  Σ_j w_j J2(K1, D1, K2, D2; qdot0_j)

where ``J2`` is the running cost of (8) (:meth:`ocp.J2Problem.running_cost`) integrated along
the response of the plant under (14) from ``(0, qdot0_j)``.

Transcription
-------------
Each impact is two phases: phase 1 under ``(K1, D1)`` from the impact to the switching time
``t_s`` (a decision variable with ``qdot(t_s) = 0``, which is smooth in the gains), phase 2 under
``(K2, D2)`` from ``t_s`` until the slowest mode of ``A2`` has decayed
(``DesignMethod.decay``). Each phase is integrated by classical Runge-Kutta on a fixed grid
(uniform on ``[0, t_s]``, graded from the switch in phase 2), with the running cost as a third
state, so the cost and its exact first and second derivatives come from
CasADi's algorithmic differentiation. After the horizon the quadratic part of the phase-2 cost is
``x(T)ᵀ P2 x(T)`` with ``A2ᵀ P2 + P2 A2 + Q2 = 0`` (the quartic power term is negligible there).
The sign of ``qdot`` is constrained on each phase's nodes (``s qdot >= 0`` in phase 1,
``<= 0`` in phase 2, ``s = sign qdot0``), so the transcribed trajectory is the response of (14)
with one switch on the horizon and not a trajectory the law would not follow.

The result is verified, not trusted: both the starting gains (the regression fit) and the
optimised ones are simulated by :class:`fitting.ClosedLoop` (adaptive DOP853, event-located
switches), which is what decides which gains are returned and what their cost is.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from fitting._gains import SwitchedGains
from fitting._simulate import ClosedLoop, ClosedLoopResult
from ocp.model import PendulumModel, check_delta, check_finite

__all__ = [
    "DesignConstraints",
    "DesignMethod",
    "DesignResult",
    "DesignStatus",
    "ImpactDesign",
    "check_impacts",
    "design_from_optima",
    "design_gains",
]

#: relative margin of the sign conditions (13) imposed on the gains: K_i >= mgl (1 + margin),
#: D_i >= margin * D_lqr, so that A1 and A2 stay Hurwitz with a visible distance
_HURWITZ_MARGIN = 1e-3


class DesignStatus(enum.Enum):
    """Outcome of :func:`design_gains`."""

    #: IPOPT converged, the simulated cost is no worse than the start's, constraints hold
    OPTIMAL = "optimal"
    #: IPOPT ended with gains whose simulated cost is worse than the starting gains' (or that
    #: violate a constraint): the starting gains are returned
    INITIAL_KEPT = "initial_kept"
    #: IPOPT converged but the independent simulation disagrees with the transcribed cost by
    #: more than ``DesignMethod.verify_tol``
    INACCURATE = "inaccurate"
    #: neither the optimiser's nor the starting gains satisfy the constraints
    FAILED = "failed"


@dataclass(frozen=True)
class DesignConstraints:
    """User constraints on the closed-loop trajectories (checked at every integration node).

    Parameters
    ----------
    cop : tuple of float, optional
        ``(lo, hi)``: ``lo <= x_cop <= hi`` [m]; ``(-d2, d1)`` keeps the centre of pressure in the
        foot (11). ``None``: no bound.
    max_power : float, optional
        ``|qdot u| <= max_power`` [W].
    max_torque : float, optional
        ``|u| <= max_torque`` [N·m].

    Raises
    ------
    ValueError
        If a bound is not finite, ``lo >= hi`` or a maximum is not > 0.
    """

    cop: tuple[float, float] | None = None
    max_power: float | None = None
    max_torque: float | None = None

    def __post_init__(self) -> None:
        if self.cop is not None:
            try:
                lo, hi = self.cop
            except (TypeError, ValueError):
                raise ValueError(f"cop must be a pair (lo, hi) [m], got {self.cop!r}") from None
            lo, hi = check_finite("cop lo", lo), check_finite("cop hi", hi)
            if not lo < 0.0 < hi:
                raise ValueError(
                    f"cop must satisfy lo < 0 < hi (x_cop = 0 at rest), got ({lo:g}, {hi:g})"
                )
            object.__setattr__(self, "cop", (lo, hi))
        for name in ("max_power", "max_torque"):
            v = getattr(self, name)
            if v is not None:
                v = check_finite(name, v)
                if v <= 0:
                    raise ValueError(f"{name} must be > 0, got {v:g}")
                object.__setattr__(self, name, v)

    @classmethod
    def foot(cls, model: PendulumModel, **others: float | None) -> DesignConstraints:
        """``-d2 <= x_cop <= d1``, the foot of ``model``, plus any other bound."""
        return cls(cop=(-model.d2, model.d1), **others)

    def violations(self, run: ClosedLoopResult, model: PendulumModel, rtol: float) -> list[str]:
        """What a simulated run violates, each bound relaxed by ``rtol`` (empty if none)."""
        out = []
        m = run.metrics
        if self.cop is not None:
            lo, hi = self.cop
            if m.max_x_cop > hi + rtol * abs(hi):
                out.append(f"max x_cop = {m.max_x_cop:.5g} m > {hi:g}")
            if m.min_x_cop < lo - rtol * abs(lo):
                out.append(f"min x_cop = {m.min_x_cop:.5g} m < {lo:g}")
        if self.max_power is not None and m.peak_power > self.max_power * (1 + rtol):
            out.append(f"peak power {m.peak_power:.5g} W > {self.max_power:g}")
        if self.max_torque is not None and m.peak_torque > self.max_torque * (1 + rtol):
            out.append(f"peak torque {m.peak_torque:.5g} N·m > {self.max_torque:g}")
        return out


@dataclass(frozen=True)
class DesignMethod:
    """The transcription and solver settings of :func:`design_gains`.

    Parameters
    ----------
    steps1 : int
        Runge-Kutta steps of phase 1 (uniform on ``[0, t_s]``).
    first_step : float
        First phase-2 step [s]; the steps grow by 2 % per step up to ``max_step``.
    max_step : float
        Largest phase-2 step [s]. It also bounds the gains (``D_i <= 2 I / max_step``,
        ``K_i <= mgl + I (2 / max_step)²``) so that ``h |lambda|`` stays inside the stability
        region of the Runge-Kutta scheme.
    tail : float
        Shortest phase 2 on the horizon [s].
    decay : float
        Phase 2 lasts at least ``decay / sigma``, ``sigma`` the slowest decay rate of ``A2``
        [-]: ``e^-12`` of the state is left, whose cost is the quadratic ``x(T)ᵀ P2 x(T)``.
    tol : float
        IPOPT tolerance (on the objective scaled so that the start costs 1).
    max_iter : int
        IPOPT iteration limit.
    verify_tol : float
        Largest accepted ``|J(simulation) - J(transcription)| / J(simulation)``. Without
        saturation the Runge-Kutta error of the default grid is ~1e-8.
    backoff : float
        Relative tightening of the path constraints at the nodes, so that the trajectory
        between nodes keeps them too.
    sim_horizon : float
        Shortest horizon of the verifying simulation [s]; it runs at least ``40 / sigma``
        (``sigma`` the slowest decay rate of both modes), where ``e^-40`` of the state is left.
    smoothing : float
        Width [N·m] of the softplus corners of the saturated torque in the transcription (0: the
        exact clip, whose kinks inside Runge-Kutta steps can stall IPOPT). The verifying
        simulation always uses the exact clip.
    """

    steps1: int = 80
    first_step: float = 0.003
    max_step: float = 0.05
    tail: float = 8.0
    decay: float = 12.0
    tol: float = 1e-10
    max_iter: int = 300
    verify_tol: float = 1e-5
    backoff: float = 1e-3
    sim_horizon: float = 20.0
    smoothing: float = 1e-3

    def __post_init__(self) -> None:
        for name, lo in (("steps1", 4), ("max_iter", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        for name in ("first_step", "max_step", "tail", "decay", "tol", "verify_tol", "sim_horizon"):
            v = check_finite(name, getattr(self, name))
            if v <= 0:
                raise ValueError(f"{name} must be > 0, got {v:g}")
        for name in ("backoff", "smoothing"):
            v = check_finite(name, getattr(self, name))
            if v < 0 or (name == "backoff" and v >= 0.5):
                raise ValueError(
                    f"{name} must be >= 0{' and < 0.5' if name == 'backoff' else ''}, got {v:g}"
                )
        if not self.first_step <= self.max_step < self.tail:
            raise ValueError(
                f"need first_step <= max_step < tail, got {self.first_step:g}, "
                f"{self.max_step:g}, {self.tail:g} s"
            )

    def phase2_steps(self, length: float) -> np.ndarray:
        """Phase-2 step lengths [s] summing to ``length``: 2 % growth, then ``max_step``."""
        h, total, steps = self.first_step, 0.0, []
        while total + h < length:
            steps.append(h)
            total += h
            h = min(1.02 * h, self.max_step)
        steps.append(length - total)
        return np.asarray(steps)

    def gain_bounds(self, model: PendulumModel) -> tuple[float, float]:
        """``(K_max, D_max)`` that keep ``h |lambda| <= 2`` on the coarsest phase-2 step."""
        r = 2.0 / self.max_step
        return model.mgl + model.I * r * r, 2.0 * model.I / self.max_step


def _decay_rate(model: PendulumModel, K: float, D: float) -> float:
    """Slowest decay rate ``-max Re lambda`` of ``A = [[0, 1], [(mgl - K)/I, -D/I]]`` [1/s]."""
    ev = np.linalg.eigvals(np.array([[0.0, 1.0], [(model.mgl - K) / model.I, -D / model.I]]))
    return float(-np.max(ev.real))


def _phase2_length(model: PendulumModel, gains: SwitchedGains, method: DesignMethod) -> float:
    sigma = _decay_rate(model, gains.K2, gains.D2)
    return max(method.tail, method.decay / sigma) if sigma > 0 else method.tail


def _sim_horizon(model: PendulumModel, gains: SwitchedGains, method: DesignMethod) -> float:
    sigma = min(_decay_rate(model, *gains.phase_gains(p)) for p in (1, 2))
    return max(method.sim_horizon, 40.0 / sigma) if sigma > 0 else method.sim_horizon


@dataclass(frozen=True)
class ImpactDesign:
    """One impact of a design, from the verifying simulations.

    Attributes
    ----------
    qdot0, weight : float
        The impact [rad/s] and the weight of its J2.
    cost, initial_cost : float
        Simulated J2 of the returned and of the starting gains.
    transcribed_cost : float
        J2 of the optimiser's gains in the transcription.
    t_switch : float
        First switching time of the returned gains [s].
    peak_power, peak_torque : float
        ``max |qdot u|`` [W] and ``max |u|`` [N·m] of the returned gains.
    max_x_cop, min_x_cop : float
        Extremes of ``x_cop`` [m] of the returned gains.
    initial_peak_power : float
        ``max |qdot u|`` of the starting gains [W].
    """

    qdot0: float
    weight: float
    cost: float
    initial_cost: float
    transcribed_cost: float
    t_switch: float
    peak_power: float
    peak_torque: float
    max_x_cop: float
    min_x_cop: float
    initial_peak_power: float = math.nan


@dataclass(frozen=True)
class DesignResult:
    """Closed-loop-optimal gains of (14).

    Attributes
    ----------
    gains : SwitchedGains
        The returned gains (the optimiser's, or the start's if those were better).
    initial : SwitchedGains
        The starting gains (the regression fit).
    cost, initial_cost : float
        ``Σ w_j J2_j`` of ``gains`` and of ``initial``, both by the independent simulation.
    transcribed_cost : float
        ``Σ w_j J2_j`` of the optimiser's gains in the transcription (NaN if it failed).
    verify_error : float
        ``|J(simulation) - J(transcription)| / J(simulation)`` of the optimiser's gains.
    impacts : tuple of ImpactDesign
        Per impact: cost, switching time, peaks.
    status : DesignStatus
    message : str
    solver_status : str
        IPOPT's return status.
    iterations : int
    solve_time_s : float
    gamma, delta : float
    saturate, nonlinear : bool
    constraints : DesignConstraints
    optimal_cost : float
        ``Σ w_j J2*_j`` of the optimal controls, the lower bound of ``cost`` (NaN if not given).
    certificates : object or None
        :class:`stability.CertificationReport` of ``gains`` (None if not requested).
    """

    gains: SwitchedGains
    initial: SwitchedGains
    cost: float
    initial_cost: float
    transcribed_cost: float
    verify_error: float
    impacts: tuple[ImpactDesign, ...]
    status: DesignStatus
    message: str
    solver_status: str
    iterations: int
    solve_time_s: float
    gamma: float
    delta: float
    saturate: bool
    nonlinear: bool
    constraints: DesignConstraints
    optimal_cost: float = math.nan
    certificates: Any = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        """``OPTIMAL`` or ``INITIAL_KEPT``: the gains are usable and verified."""
        return self.status in (DesignStatus.OPTIMAL, DesignStatus.INITIAL_KEPT)

    @property
    def improvement(self) -> float:
        """``(initial_cost - cost) / initial_cost`` (>= 0 by construction)."""
        return (self.initial_cost - self.cost) / self.initial_cost

    def summary(self) -> dict:
        """JSON-friendly scalars."""
        g = self.gains
        out = {
            "K1": g.K1,
            "D1": g.D1,
            "K2": g.K2,
            "D2": g.D2,
            "cost": self.cost,
            "regression_cost": self.initial_cost,
            "optimal_cost": self.optimal_cost,
            "regression_gains": dict(
                zip(("K1", "D1", "K2", "D2"), self.initial.as_tuple(), strict=True)
            ),
            "transcribed_cost": self.transcribed_cost,
            "verify_error": self.verify_error,
            "status": self.status.value,
            "message": self.message,
            "solver_status": self.solver_status,
            "iterations": self.iterations,
            "gamma": self.gamma,
            "delta": self.delta,
            "saturate": self.saturate,
            "nonlinear": self.nonlinear,
            "impacts": [
                {
                    "qdot0": i.qdot0,
                    "weight": i.weight,
                    "cost": i.cost,
                    "regression_cost": i.initial_cost,
                    "t_switch": i.t_switch,
                    "peak_power": i.peak_power,
                    "peak_torque": i.peak_torque,
                    "max_x_cop": i.max_x_cop,
                    "min_x_cop": i.min_x_cop,
                    "regression_peak_power": i.initial_peak_power,
                }
                for i in self.impacts
            ],
        }
        if self.certificates is not None:
            c = self.certificates
            out["certificates"] = {
                "quadratic": bool(c.quadratic.certified),
                "cqlf_exact": bool(c.cqlf_exact.certified),
                "parameter_dependent": bool(c.parameter_dependent.certified),
                "piecewise_quadratic": bool(c.piecewise_quadratic.certified),
                "state_dependent_exact": c.state_dependent_exact.verdict.value,
                "arbitrary_switching_exact": c.arbitrary_switching_exact.verdict.value,
            }
        return out


# -- the transcription ---------------------------------------------------------------------------
def _clip(u, model: PendulumModel, saturate: bool, smoothing: float):
    """The torque limits (11) on ``u``: ``min(max(u, u_min), u_max)``, or its softplus smoothing.

    With ``smoothing = eps > 0`` each corner is ``eps log(1 + exp(./eps))``, which differs from the
    clip by at most ``eps log 2`` N·m and has continuous derivatives for IPOPT.
    """
    if not saturate:
        return u
    if smoothing <= 0:
        return ca.fmin(ca.fmax(u, model.u_min), model.u_max)
    eps = smoothing

    def softplus(v):  # eps log(1 + e^(v/eps)), written so that it cannot overflow
        return ca.fmax(v, 0) + eps * ca.log1p(ca.exp(-ca.fabs(v) / eps))

    return model.u_min + softplus(u - model.u_min) - softplus(u - model.u_max)


def _rk4_step(
    model: PendulumModel,
    *,
    gamma: float,
    delta: float,
    saturate: bool,
    nonlinear: bool,
    smoothing: float = 0.0,
) -> ca.Function:
    """``z_next = step(z, (K, D, h))`` for ``z = (q, qdot, J)``, classical Runge-Kutta."""
    z = ca.SX.sym("z", 3)
    p = ca.SX.sym("p", 3)
    K, D, h = p[0], p[1], p[2]
    mg, mgl, inertia, ell = model.mg, model.mgl, model.I, model.l

    def f(zz):
        q, qd = zz[0], zz[1]
        u = _clip(K * q + D * qd, model, saturate, smoothing)
        grav = ca.sin(q) if nonlinear else q
        v = u / mg
        return ca.vertcat(
            qd, (mgl * grav - u) / inertia, v * v + delta * (ell * q) ** 2 + gamma * (qd * v) ** 2
        )

    k1 = f(z)
    k2 = f(z + 0.5 * h * k1)
    k3 = f(z + 0.5 * h * k2)
    k4 = f(z + h * k3)
    return ca.Function("rk4", [z, p], [z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)])


def _lyapunov_tail(model: PendulumModel, K, D, delta: float):
    """``P`` with ``AᵀP + PA + Q = 0`` for ``A = [[0, 1], [(mgl-K)/I, -D/I]]`` (symbolic).

    ``Q`` is the quadratic part of the running cost under ``u = K q + D qdot``:
    ``(u/mg)² + delta (l q)²``. Returned as the entries ``(p11, p12, p22)``.
    """
    a = (model.mgl - K) / model.I
    b = -D / model.I
    mg2 = model.mg**2
    q11 = K * K / mg2 + delta * model.l**2
    q12 = K * D / mg2
    q22 = D * D / mg2
    # AᵀP + PA = -Q for A = [[0, 1], [a, b]], P = [[p11, p12], [p12, p22]]:
    #   (1,1): 2 a p12 = -q11;  (1,2): p11 + b p12 + a p22 = -q12;  (2,2): 2 (p12 + b p22) = -q22
    p12 = -q11 / (2 * a)
    p22 = (-q22 / 2 - p12) / b
    p11 = -q12 - b * p12 - a * p22
    return p11, p12, p22


class _Transcription:
    """The NLP for one (model, gamma, delta, impacts, options); built once."""

    def __init__(
        self,
        model: PendulumModel,
        qdot0: np.ndarray,
        weights: np.ndarray,
        *,
        gamma: float,
        delta: float,
        saturate: bool,
        nonlinear: bool,
        constraints: DesignConstraints,
        method: DesignMethod,
        phase2_length: float,
    ) -> None:
        self.model = model
        n = qdot0.size
        step = _rk4_step(
            model,
            gamma=gamma,
            delta=delta,
            saturate=saturate,
            nonlinear=nonlinear,
            smoothing=method.smoothing,
        )
        N1, h2 = method.steps1, method.phase2_steps(phase2_length)
        N2 = h2.size
        roll1 = step.mapaccum("phase1", N1)
        roll2 = step.mapaccum("phase2", N2)
        gk = ca.MX.sym("gains", 4)
        ts = ca.MX.sym("t_s", n)
        scale = ca.MX.sym("scale")
        K1, D1, K2, D2 = gk[0], gk[1], gk[2], gk[3]
        p11, p12, p22 = _lyapunov_tail(model, K2, D2, delta)
        g, lbg, ubg = [], [], []
        obj = 0
        costs = []
        mg = model.mg
        tight = 1.0 - method.backoff

        def torque(K, D, q, qd):
            return _clip(K * q + D * qd, model, saturate, method.smoothing)

        for j in range(n):
            s = math.copysign(1.0, float(qdot0[j]))
            z0 = ca.DM([0.0, float(qdot0[j]), 0.0])
            P1 = ca.vertcat(
                ca.repmat(K1, 1, N1), ca.repmat(D1, 1, N1), ca.repmat(ts[j] / N1, 1, N1)
            )
            Z1 = roll1(z0, P1)
            zs = Z1[:, -1]
            P2 = ca.vertcat(ca.repmat(K2, 1, N2), ca.repmat(D2, 1, N2), ca.DM(h2).T)
            Z2 = roll2(zs, P2)
            zT = Z2[:, -1]
            tail = p11 * zT[0] ** 2 + 2 * p12 * zT[0] * zT[1] + p22 * zT[1] ** 2
            Jj = zT[2] + tail
            costs.append(Jj)
            obj = obj + float(weights[j]) * Jj
            # the switch: qdot(t_s) = 0, scaled by the impact
            g.append(zs[1] / abs(float(qdot0[j])))
            lbg.append(0.0)
            ubg.append(0.0)
            # phase 1 nodes (the impact, the interior; not t_s, where qdot = 0): s qdot >= 0
            X1 = ca.horzcat(z0, Z1[:, :-1])
            g.append((s * X1[1, 1:]).T)
            lbg.append(np.zeros(N1 - 1))
            ubg.append(np.full(N1 - 1, np.inf))
            g.append((s * Z2[1, :]).T)
            lbg.append(np.full(N2, -np.inf))
            ubg.append(np.zeros(N2))
            for X, K, D in ((X1, K1, D1), (ca.horzcat(zs, Z2), K2, D2)):
                u = torque(K, D, X[0, :], X[1, :]).T
                qd = X[1, :].T
                m = u.shape[0]
                if constraints.cop is not None:
                    lo, hi = constraints.cop
                    g.append(u / mg)
                    lbg.append(np.full(m, lo * tight))
                    ubg.append(np.full(m, hi * tight))
                if constraints.max_torque is not None:
                    g.append(u / constraints.max_torque)
                    lbg.append(np.full(m, -tight))
                    ubg.append(np.full(m, tight))
                if constraints.max_power is not None:
                    g.append(qd * u / constraints.max_power)
                    lbg.append(np.full(m, -tight))
                    ubg.append(np.full(m, tight))
        x = ca.vertcat(gk, ts)
        nlp = {"x": x, "p": scale, "f": obj / scale, "g": ca.vertcat(*g)}
        opts = {
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "tol": method.tol,
                "max_iter": method.max_iter,
                "mu_strategy": "adaptive",
            },
            "print_time": False,
        }
        t0 = time.perf_counter()
        self.solver = ca.nlpsol("design", "ipopt", nlp, opts)
        self.build_time = time.perf_counter() - t0
        self.lbg = np.concatenate([np.atleast_1d(np.asarray(v, float)) for v in lbg])
        self.ubg = np.concatenate([np.atleast_1d(np.asarray(v, float)) for v in ubg])
        self.cost_fn = ca.Function("costs", [x], [ca.vertcat(*costs)])
        self.n = n
        lqr = model.lqr(delta)
        kmin = model.mgl * (1 + _HURWITZ_MARGIN)
        dmin = _HURWITZ_MARGIN * lqr.D
        self.lbx = np.r_[kmin, dmin, kmin, dmin, np.full(n, 1e-3)]
        kmax, dmax = method.gain_bounds(model)
        self.ubx = np.r_[kmax, dmax, kmax, dmax, np.full(n, 60.0)]
        self.phase2_length = phase2_length

    def solve(self, gains0: SwitchedGains, ts0: np.ndarray, scale: float):
        x0 = np.r_[gains0.as_tuple(), ts0]
        x0 = np.clip(x0, self.lbx, self.ubx)
        t0 = time.perf_counter()
        sol = self.solver(x0=x0, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg, p=scale)
        dt = time.perf_counter() - t0
        st = self.solver.stats()
        xs = np.asarray(sol["x"]).ravel()
        return (
            xs,
            st.get("return_status", "unknown"),
            int(st.get("iter_count", 0)),
            dt,
            bool(st.get("success", False)),
        )


# -- the public function -------------------------------------------------------------------------
def _check_impacts(qdot0, weights) -> tuple[np.ndarray, np.ndarray]:
    q = np.atleast_1d(
        np.asarray([check_finite("qdot0", v) for v in np.atleast_1d(qdot0)], dtype=float)
    )
    if q.size == 0:
        raise ValueError("qdot0 must name at least one impact, got none")
    if np.any(q == 0.0):
        raise ValueError("qdot0 must be nonzero: its sign defines the phases of (14)")
    if weights is None:
        w = np.ones(q.size)
    else:
        w = np.atleast_1d(
            np.asarray([check_finite("weights", v) for v in np.atleast_1d(weights)], dtype=float)
        )
        if w.size != q.size:
            raise ValueError(f"weights must have one entry per impact ({q.size}), got {w.size}")
        if np.any(w < 0) or not np.any(w > 0):
            raise ValueError(f"weights must be >= 0 and not all zero, got {w.tolist()}")
    return q, w


def check_impacts(
    model: PendulumModel,
    qdot0: float | Sequence[float],
    *,
    weights: Sequence[float] | None = None,
    saturate: bool = False,
    constraints: DesignConstraints | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Validate the impacts of a design before anything is solved.

    Returns
    -------
    (qdot0, weights) : numpy.ndarray
        As arrays (weights default to 1).

    Raises
    ------
    ValueError
        For a zero, non-finite or missing impact, weights that do not match, or an impact
        beyond the capture bound of the saturated torque or of the x_cop bound.
    """
    q, w = _check_impacts(qdot0, weights)
    _check_capture(model, q, saturate, constraints or DesignConstraints())
    return q, w


def _check_capture(
    model: PendulumModel, q: np.ndarray, saturate: bool, constraints: DesignConstraints
) -> None:
    """Refuse impacts that no torque within the allowed x_cop range can bring back.

    With ``lo <= u/mg <= hi`` the divergent component ``q + qdot/omega`` of (3) must start in
    ``[lo/l, hi/l]`` (:meth:`PendulumModel.capture_bounds` for the foot); the ``sin q`` plant
    has weaker gravity but the same bound to first order, so it is applied to both.
    """
    bounds = []
    if saturate:
        bounds.append(("the saturated torque (11)", -model.d2, model.d1))
    if constraints.cop is not None:
        bounds.append(("the x_cop bound", *constraints.cop))
    for what, lo, hi in bounds:
        vlo, vhi = model.omega * lo / model.l, model.omega * hi / model.l
        bad = [v for v in q if not vlo < v < vhi]
        if bad:
            raise ValueError(
                f"qdot0 = {bad[0]:g} rad/s is beyond the capture bound of {what}: with "
                f"{lo:g} <= x_cop <= {hi:g} m only {vlo:.4f} < qdot0 < {vhi:.4f} rad/s can be "
                "recovered, by any gains"
            )


def _simulate_all(model, gains, qdot0, *, gamma, delta, saturate, nonlinear, horizon):
    loop = ClosedLoop(
        model,
        gains,
        nonlinear=nonlinear,
        saturate=saturate,
        gamma=gamma,
        delta=delta,
        horizon=horizon,
        check_stability=False,
    )
    return [loop.simulate(float(v)) for v in qdot0]


def _weighted(runs, w) -> float:
    costs = np.array([r.metrics.cost for r in runs])
    return float(w @ costs) if np.all(np.isfinite(costs)) else math.inf


def _check_design_args(
    model: Any,
    initial: Any,
    *,
    gamma: Any,
    delta: Any,
    qdot0: Any,
    weights: Any,
    saturate: bool,
    constraints: Any,
    method: Any,
) -> tuple[float, float, np.ndarray, np.ndarray, DesignConstraints, DesignMethod]:
    """Check the design's input: ``(gamma, delta, qdot0, weights, constraints, method)``.

    Raises the one-line ``ValueError`` of :func:`design_gains`, including for an impact beyond
    the capture bound.
    """
    if not isinstance(model, PendulumModel):
        raise ValueError(f"model must be a PendulumModel, got {type(model).__name__}")
    if not isinstance(initial, SwitchedGains):
        raise ValueError(f"initial must be a SwitchedGains, got {type(initial).__name__}")
    initial.check_stabilising(model)
    gamma = check_finite("gamma", gamma)
    if gamma < 0:
        raise ValueError(f"gamma must be >= 0, got {gamma:g}")
    delta = check_delta(delta)
    q, w = _check_impacts(qdot0, weights)
    constraints = constraints if constraints is not None else DesignConstraints()
    if not isinstance(constraints, DesignConstraints):
        raise ValueError(
            f"constraints must be a DesignConstraints, got {type(constraints).__name__}"
        )
    method = method if method is not None else DesignMethod()
    if not isinstance(method, DesignMethod):
        raise ValueError(f"method must be a DesignMethod, got {type(method).__name__}")
    _check_capture(model, q, saturate, constraints)
    return gamma, delta, q, w, constraints, method


def _weighted_optimum(optimal_costs: Sequence[float] | None, q: np.ndarray, w: np.ndarray) -> float:
    """``sum w_j J2*_j`` of the given optimal costs (one per impact); NaN without them."""
    if optimal_costs is None:
        return math.nan
    oc = np.atleast_1d(
        np.asarray([check_finite("optimal_costs", v) for v in np.atleast_1d(optimal_costs)])
    )
    if oc.size != q.size:
        raise ValueError(f"optimal_costs must have one entry per impact ({q.size}), got {oc.size}")
    return float(w @ oc)


def _optimise(
    model: PendulumModel,
    initial: SwitchedGains,
    q: np.ndarray,
    w: np.ndarray,
    ts: np.ndarray,
    scale: float,
    *,
    gamma: float,
    delta: float,
    saturate: bool,
    nonlinear: bool,
    constraints: DesignConstraints,
    method: DesignMethod,
) -> tuple[Any, np.ndarray, SwitchedGains, Any, int, float, bool]:
    """Solve the transcription from ``initial``, lengthening phase 2 as the result needs.

    Returns ``(transcription, x, gains, solver_status, iterations, solve_time, success)`` of
    the last solve (iterations and time summed over the solves).
    """
    start, length, iters, dt = initial, _phase2_length(model, initial, method), 0, 0.0
    # phase 2 must outlast the slowest mode of the *result*: rebuild with a longer phase 2 and
    # restart from the solution if the optimiser slowed A2 down
    for _ in range(3):
        tr = _Transcription(
            model,
            q,
            w,
            gamma=gamma,
            delta=delta,
            saturate=saturate,
            nonlinear=nonlinear,
            constraints=constraints,
            method=method,
            phase2_length=length,
        )
        xs, solver_status, it, t_solve, success = tr.solve(start, ts, scale)
        iters, dt = iters + it, dt + t_solve
        new = SwitchedGains(*(float(v) for v in xs[:4]))
        ts = xs[4:]
        start = new
        need = _phase2_length(model, new, method) if new.is_stabilising(model) else length
        if need <= 1.01 * length:
            break
        length = need
    return tr, xs, new, solver_status, iters, dt, success


def _verdict(
    *,
    success: bool,
    solver_status: Any,
    violations: list[str],
    J0: float,
    J1: float,
    verr: float,
    ok0: bool,
    note: str,
    method: DesignMethod,
    initial: SwitchedGains,
    runs0: list,
    new: SwitchedGains,
    runs1: list | None,
) -> tuple[DesignStatus, SwitchedGains, list, str]:
    """``(status, gains, runs, message)``: the optimised gains, or the start kept, or failure."""
    # the start (the regression fit) is the floor: the optimiser's gains are returned only if
    # their *simulated* cost is no worse, or the start violates the constraints
    better = J1 <= J0 or not ok0
    if success and not violations and better and verr <= method.verify_tol:
        status, gains, runs = DesignStatus.OPTIMAL, new, runs1
        msg = f"IPOPT: {solver_status}; simulated cost {J1:.8g} vs start {J0:.8g}{note}"
    elif success and not violations and better:
        status, gains, runs = DesignStatus.INACCURATE, new, runs1
        msg = (
            f"the simulation differs from the transcription by {verr:.3g} "
            f"> verify_tol = {method.verify_tol:g}{note}"
        )
    elif ok0:
        status, gains, runs = DesignStatus.INITIAL_KEPT, initial, runs0
        if not success:
            why = f"IPOPT: {solver_status}"
        elif violations:
            why = "; ".join(violations)
        elif J1 - J0 <= method.verify_tol * J0:
            why = (
                f"IPOPT: {solver_status}; the start is optimal to the verification tolerance, "
                f"simulated cost {J1:.10g} vs start {J0:.10g}"
            )
        else:
            why = f"simulated cost {J1:.8g} > start {J0:.8g}"
        msg = f"the optimised gains are not better ({why}): the starting gains are returned"
    else:
        status, gains, runs = DesignStatus.FAILED, new, runs1 or runs0
        msg = (
            f"no feasible gains: IPOPT {solver_status}; the optimised gains: "
            f"{'; '.join(violations) or 'no violation'}; the starting gains violate the "
            "constraints or do not recover"
        )
    return status, gains, runs, msg


def design_gains(
    model: PendulumModel,
    initial: SwitchedGains,
    *,
    gamma: float,
    qdot0: float | Sequence[float],
    weights: Sequence[float] | None = None,
    delta: float = 0.0,
    saturate: bool = False,
    nonlinear: bool = False,
    constraints: DesignConstraints | None = None,
    method: DesignMethod | None = None,
    certify: bool = True,
    optimal_costs: Sequence[float] | None = None,
) -> DesignResult:
    """Gains of (14) that minimise the weighted closed-loop J2 over a set of impacts.

    Parameters
    ----------
    model : PendulumModel
        Plant.
    initial : SwitchedGains
        Starting point, normally the regression fit (:func:`fitting.fit_regulator`) to the
        optimal controls of the same impacts. The result is never worse than it on the objective.
    gamma : float
        Power weight of J2, ``>= 0``.
    qdot0 : float or sequence of float
        Impacts [rad/s], nonzero.
    weights : sequence of float, optional
        Weight of each impact's J2 (default 1 each). J2 grows like ``qdot0²``, so equal weights
        let the largest impacts dominate.
    delta : float
        x_com weight of J2, ``> -1``.
    saturate : bool
        Clip the torque to the foot (11), ``-mg d2 <= u <= mg d1``.
    nonlinear : bool
        ``sin q`` gravity (1).
    constraints : DesignConstraints, optional
        Bounds on x_cop, peak power and peak torque along the trajectories.
    method : DesignMethod, optional
        Transcription and solver settings.
    certify : bool
        Run :func:`stability.certify` on the result.
    optimal_costs : sequence of float, optional
        J2* of each impact (the optimal control), recorded as ``optimal_cost``.

    Returns
    -------
    DesignResult
        ``status`` says whether the optimiser's gains were kept; ``cost`` is the simulated one.

    Raises
    ------
    ValueError
        On invalid input, non-Hurwitz starting gains, or (with ``saturate``) an impact beyond
        the capture bound, which no gains can recover.

    Notes
    -----
    The sign conditions (13), ``K_i > mgl`` and ``D_i > 0``, are bounds of the NLP, so both
    modes stay Hurwitz; stability of the *switched* loop is then what ``certificates`` says.
    """
    gamma, delta, q, w, constraints, method = _check_design_args(
        model,
        initial,
        gamma=gamma,
        delta=delta,
        qdot0=qdot0,
        weights=weights,
        saturate=saturate,
        constraints=constraints,
        method=method,
    )
    J_opt = _weighted_optimum(optimal_costs, q, w)
    sim = dict(gamma=gamma, delta=delta, saturate=saturate, nonlinear=nonlinear)
    runs0 = _simulate_all(model, initial, q, horizon=_sim_horizon(model, initial, method), **sim)
    J0 = _weighted(runs0, w)
    ok0 = math.isfinite(J0) and not any(constraints.violations(r, model, 1e-6) for r in runs0)
    ts = np.array([r.t_switch[0] if r.t_switch.size else 0.3 for r in runs0])
    scale = J0 if math.isfinite(J0) and J0 > 0 else float(w @ (q**2))
    tr, xs, new, solver_status, iters, dt, success = _optimise(
        model, initial, q, w, ts, scale, constraints=constraints, method=method, **sim
    )
    trans = np.asarray(tr.cost_fn(xs)).ravel()
    J_tr = float(w @ trans)
    runs1 = (
        _simulate_all(model, new, q, horizon=_sim_horizon(model, new, method), **sim)
        if new.is_stabilising(model)
        else None
    )
    J1 = _weighted(runs1, w) if runs1 is not None else math.inf
    verr = abs(J1 - J_tr) / J1 if math.isfinite(J1) else math.inf
    viol1 = (
        [v for r in runs1 for v in constraints.violations(r, model, 1e-6)]
        if runs1
        else ["a mode is not Hurwitz"]
    )
    at_bound = [
        name
        for name, v, hi in zip(("K1", "D1", "K2", "D2"), xs[:4], tr.ubx[:4], strict=True)
        if v >= hi * (1 - 1e-6)
    ]
    note = (
        f"; {', '.join(at_bound)} at the upper bound of the transcription (DesignMethod.max_step)"
        if at_bound
        else ""
    )
    status, gains, runs, msg = _verdict(
        success=success,
        solver_status=solver_status,
        violations=viol1,
        J0=J0,
        J1=J1,
        verr=verr,
        ok0=ok0,
        note=note,
        method=method,
        initial=initial,
        runs0=runs0,
        new=new,
        runs1=runs1,
    )
    cost = _weighted(runs, w)
    impacts = tuple(
        ImpactDesign(
            qdot0=float(v),
            weight=float(wj),
            cost=float(r.metrics.cost),
            initial_cost=float(r0.metrics.cost),
            transcribed_cost=float(tj),
            t_switch=float(r.t_switch[0]) if r.t_switch.size else math.nan,
            peak_power=float(r.metrics.peak_power),
            peak_torque=float(r.metrics.peak_torque),
            max_x_cop=float(r.metrics.max_x_cop),
            min_x_cop=float(r.metrics.min_x_cop),
            initial_peak_power=float(r0.metrics.peak_power),
        )
        for v, wj, r, r0, tj in zip(q, w, runs, runs0, trans, strict=True)
    )
    certs = None
    if certify and gains.is_stabilising(model):
        from stability import certify as _certify  # cvxpy is heavy: only on request

        certs = _certify(gains, model=model)
    return DesignResult(
        gains=gains,
        initial=initial,
        cost=cost,
        initial_cost=J0,
        transcribed_cost=J_tr,
        verify_error=verr,
        impacts=impacts,
        status=status,
        message=msg,
        solver_status=str(solver_status),
        iterations=iters,
        solve_time_s=dt,
        gamma=gamma,
        delta=delta,
        saturate=bool(saturate),
        nonlinear=bool(nonlinear),
        constraints=constraints,
        optimal_cost=J_opt,
        certificates=certs,
    )


def design_from_optima(
    results: Sequence[Any],
    *,
    weights: Sequence[float] | None = None,
    saturate: bool = False,
    constraints: DesignConstraints | None = None,
    method: DesignMethod | None = None,
    certify: bool = True,
    optimal_costs: Sequence[float] | None = None,
) -> DesignResult:
    """:func:`design_gains` started from the regression fit to optimal trajectories.

    Parameters
    ----------
    results : sequence of OCPResult
        Optimal J2 trajectories sharing gamma, delta, model and plant (the impacts of the
        design); the regression :func:`fitting.fit_regulator` to them is the start.
    weights, saturate, constraints, method, certify
        As for :func:`design_gains`.
    optimal_costs : sequence of float, optional
        J2* per impact; default the costs of ``results`` (with ``saturate`` pass the costs of
        the box-constrained optima, the lower bound of a saturated law).

    Returns
    -------
    DesignResult
    """
    from fitting._fit import fit_regulator

    fit = fit_regulator(list(results))
    p = results[0].problem
    return design_gains(
        p.model,
        fit.gains,
        gamma=p.gamma,
        qdot0=[r.problem.qdot0 for r in results],
        weights=weights,
        delta=p.delta,
        saturate=saturate,
        nonlinear=p.nonlinear,
        constraints=constraints,
        method=method,
        certify=certify,
        optimal_costs=(optimal_costs if optimal_costs is not None else [r.cost for r in results]),
    )
