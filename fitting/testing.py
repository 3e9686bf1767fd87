"""Reference data with known answers for testing fits and closed-loop simulations.

The OCP solvers return :class:`ocp.result.OCPResult`; this module builds the same object from
closed forms, so that the fitting code can be checked against exact answers (cvxpy's
``solver_test_helpers`` idea): the LQR closed loop of J1 (eq. 6), whose fit must give back ``K``
and ``D``, and any switched linear closed loop (15), whose fit must give back its four gains.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from fitting._gains import SwitchedGains, switched_linear_response
from ocp.model import PendulumModel, check_finite
from ocp.result import CostTerms, J2Problem, OCPResult, SolveStats, SolveStatus

__all__ = ["collocation_rule", "lqr_result", "synthetic_result"]


def collocation_rule(
    breaks: np.ndarray, degree: int, scheme: str = "legendre"
) -> tuple[np.ndarray, np.ndarray]:
    """Composite quadrature on the mesh ``breaks``: ``∫ f dt ≈ Σ w f(t)``.

    Parameters
    ----------
    breaks : array_like
        Increasing interval boundaries [s].
    degree : int
        Nodes per interval (>= 1).
    scheme : {"legendre", "radau"}
        Gauss-Legendre (interior nodes, exact to degree 2d-1) or Radau IIA (right end point
        included, exact to degree 2d-2), the two usual collocation schemes.

    Returns
    -------
    t, w : numpy.ndarray
        Nodes and positive weights.
    """
    breaks = np.asarray(breaks, dtype=float)
    if breaks.ndim != 1 or breaks.size < 2 or np.any(np.diff(breaks) <= 0):
        raise ValueError("breaks must be an increasing 1-D array with at least 2 entries")
    if int(degree) != degree or degree < 1:
        raise ValueError(f"degree must be an integer >= 1, got {degree!r}")
    degree = int(degree)
    if scheme == "legendre":
        x, wx = np.polynomial.legendre.leggauss(degree)
    elif scheme == "radau":
        # Radau IIA: roots of P_d - P_{d-1} on [-1, 1] (x = 1 is one of them).
        c = np.zeros(degree + 1)
        c[degree], c[degree - 1] = 1.0, -1.0
        x = np.sort(np.real(np.polynomial.legendre.legroots(c)))
        x[-1] = 1.0
        V = np.vander(x, degree, increasing=True).T
        moments = np.array([(1 - (-1) ** (k + 1)) / (k + 1) for k in range(degree)])
        wx = np.linalg.solve(V, moments)
    else:
        raise ValueError(f"scheme must be 'legendre' or 'radau', got {scheme!r}")
    a, b = breaks[:-1, None], breaks[1:, None]
    t = (0.5 * (b - a) * (x[None, :] + 1.0) + a).ravel()
    w = (0.5 * (b - a) * wx[None, :]).ravel()
    return t, w


@dataclass(frozen=True)
class _SwitchedLoop:
    """``t -> (x, u)`` of the switched linear closed loop (picklable if ``torque`` is)."""

    model: PendulumModel
    gains: SwitchedGains
    qdot0: float
    torque: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None

    def __call__(self, tt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = switched_linear_response(self.model, self.gains, tt, qdot0=self.qdot0)
        if self.torque is None:
            return r.x, r.u
        return r.x, np.asarray(self.torque(r.x[:, 0], r.x[:, 1]), dtype=float)


def _mesh(t_switch: float, horizon: float, n_intervals: int, grading: float) -> np.ndarray:
    """Mesh with a boundary at the switch; phase 2 graded geometrically by ``grading``."""
    if not (math.isfinite(t_switch) and 0 < t_switch < horizon):
        return np.linspace(0.0, horizon, n_intervals + 1)
    n1 = max(2, round(n_intervals * t_switch / horizon))
    n2 = max(2, n_intervals - n1)
    p1 = np.linspace(0.0, t_switch, n1 + 1)
    if grading == 1.0:
        p2 = np.linspace(t_switch, horizon, n2 + 1)
    else:
        h = grading ** np.arange(n2)
        p2 = t_switch + (horizon - t_switch) * np.concatenate([[0.0], np.cumsum(h) / h.sum()])
    return np.concatenate([p1, p2[1:]])


def synthetic_result(
    model: PendulumModel,
    gains: SwitchedGains,
    qdot0: float,
    *,
    gamma: float = 0.0,
    delta: float = 0.0,
    horizon: float = 5.0,
    n_intervals: int = 100,
    degree: int = 4,
    scheme: str = "legendre",
    grading: float = 1.0,
    torque: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> OCPResult:
    """An ``OPTIMAL`` :class:`OCPResult` carrying the exact closed loop of (15) from ``(0, qdot0)``.

    The state is the exact response of the linear plant under ``gains`` (switching in closed form);
    the mesh has a boundary at the first switch, like the direct solver's, and the quadrature is
    ``collocation_rule(mesh, degree, scheme)``.

    Parameters
    ----------
    model, gains, qdot0
        Plant, switched gains, initial velocity [rad/s] (nonzero).
    gamma, delta : float
        Weights recorded in the problem and used for the cost.
    horizon : float
        Final time T [s].
    n_intervals, degree, scheme, grading
        Mesh: number of intervals, nodes per interval, ``"legendre"`` or ``"radau"``, and the
        geometric ratio of successive phase-2 interval lengths (1 = uniform).
    torque : callable, optional
        ``u = torque(q, qdot)`` replacing the law's torque in ``u``/``quad_u`` (the state is left
        as it is): data *outside* the model class (14), to test fits that cannot be exact.

    Returns
    -------
    OCPResult
        With ``method = "synthetic"``; costates are NaN (they are not needed by the fits).
    """
    qdot0 = check_finite("qdot0", qdot0)
    horizon = check_finite("horizon", horizon)
    if horizon <= 0:
        raise ValueError(f"horizon must be > 0, got {horizon}")
    problem = J2Problem(gamma=gamma, qdot0=qdot0, delta=delta, model=model)
    sw = switched_linear_response(model, gains, np.array([horizon]), qdot0=qdot0).t_switch
    t_switch = float(sw[0]) if sw.size else math.nan
    breaks = _mesh(t_switch, horizon, int(n_intervals), float(grading))
    qt, qw = collocation_rule(breaks, degree, scheme)

    evaluate = _SwitchedLoop(model, gains, qdot0, torque)

    t = np.unique(np.concatenate([breaks, qt]))
    x, u = evaluate(t)
    qx, qu = evaluate(qt)
    if torque is None and math.isfinite(t_switch):
        # A Radau node on the switch closes a phase-1 interval: it carries the left limit of the
        # (discontinuous) switched torque, as a collocation polynomial of that interval would.
        on = np.abs(qt - t_switch) <= 1e-12 * max(1.0, horizon)
        qu[on] = gains.K1 * qx[on, 0] + gains.D1 * qx[on, 1]
    L_cop = (qu / model.mg) ** 2
    L_com = delta * (model.l * qx[:, 0]) ** 2
    L_pow = gamma * (qx[:, 1] * qu / model.mg) ** 2
    terms = CostTerms(cop=float(qw @ L_cop), com=float(qw @ L_com), power=float(qw @ L_pow))
    return OCPResult(
        problem=problem,
        status=SolveStatus.OPTIMAL,
        message="synthetic: exact switched linear closed loop",
        t=t,
        x=x,
        u=u,
        costates=np.full_like(x, np.nan),
        x_cop=u / model.mg,
        cost=terms.total,
        cost_terms=terms,
        peak_torque=float(np.max(np.abs(u))),
        peak_power=float(np.max(np.abs(x[:, 1] * u))),
        t_switch=t_switch,
        quad_t=qt,
        quad_w=qw,
        quad_x=qx,
        quad_u=qu,
        gates=(),
        stats=SolveStats(
            mesh="graded" if grading != 1.0 else "uniform",
            n_intervals=breaks.size - 1,
            degree=int(degree),
            scheme=scheme,
            horizon=horizon,
        ),
        method="synthetic",
        interpolant=evaluate,
    )


def lqr_result(model: PendulumModel, qdot0: float, *, delta: float = 0.0, **mesh) -> OCPResult:
    """The exact solution of J2 with ``gamma = 0`` (J1, eq. 4): the LQR closed loop of eq. (6).

    ``u = K q + D qdot`` and ``x(t)`` from :meth:`ocp.LQRGains.trajectory`, cost ``x0ᵀ P x0``
    (infinite horizon) and costates ``λ = 2 P x`` (``H = L + λᵀ f``). ``mesh`` is passed to
    :func:`synthetic_result`, which gives the mesh, the quadrature and the switch.

    Examples
    --------
    >>> from ocp.model import PendulumModel
    >>> res = lqr_result(PendulumModel(), 0.9)
    >>> res.ok, round(res.t_switch, 4)
    (True, 0.228)
    """
    g = model.lqr(delta)
    res = synthetic_result(
        model, SwitchedGains.from_lqr(model, delta), qdot0, gamma=0.0, delta=delta, **mesh
    )
    qdot0 = float(qdot0)
    evaluate = functools.partial(g.trajectory, qdot0=qdot0)  # picklable, like the solvers'

    x, u = evaluate(res.t)
    qx, qu = evaluate(res.quad_t)
    terms = CostTerms(
        cop=float(res.quad_w @ (qu / model.mg) ** 2),
        com=float(res.quad_w @ (delta * (model.l * qx[:, 0]) ** 2)),
        power=0.0,
    )
    return replace(
        res,
        x=x,
        u=u,
        x_cop=u / model.mg,
        quad_x=qx,
        quad_u=qu,
        cost_terms=terms,
        peak_torque=float(np.max(np.abs(u))),
        peak_power=float(np.max(np.abs(x[:, 1] * u))),
        costates=2.0 * x @ g.P,
        cost=g.cost(qdot0),
        message="analytic: LQR closed loop of J1 (eq. 6)",
        method="analytic",
        interpolant=evaluate,
    )
