"""Exact integration of one smooth segment of the closed loop on the linearised plant (3).

On a segment of :class:`fitting.ClosedLoop` (one phase of (14), one noise sample, one value of
the external force) the linearised loop is affine, ``z' = A z + b``, and so is each saturated
piece (eq. 11), where the torque is a constant. Its flow is the closed-form 2x2 exponential
``e^{s t} (cosh(√d t) I + sinh(√d t)/√d N)`` (Cayley-Hamilton, as in
:func:`fitting.switched_linear_response`), so no integrator steps are taken: the events of the
segment (switch, fall, capture, settling floor) and the edges of the saturation are found by
sign changes of their functions on a grid that resolves the flow, refined by Brent's method to
rounding, and the cost J2 (eq. 8) is integrated by Gauss-Legendre on the same grid.

:func:`integrate_segment` returns the few fields of :func:`scipy.integrate.solve_ivp`'s result
that :class:`fitting.ClosedLoop` reads, or ``None`` where the closed form does not apply (a
singular or degenerate piece); the loop then integrates that segment with DOP853.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from ocp.model import PendulumModel

__all__ = ["ExactSegment", "integrate_segment"]

_EPS = np.finfo(float).eps
#: grid points per 1/rho, rho = |s| + √|d| bounding the rates of the flow: an event function is
#: a sum of such exponentials, so between grid points it cannot turn more than ~1/4 rad
_PER_RATE = 4.0
#: at least this many grid intervals per piece (a short noise sample still gets a few)
_MIN_INTERVALS = 4
#: Gauss-Legendre nodes per grid interval: the J2 integrand is quartic in the state, so its
#: rates are up to 4 rho; with 4 rho h <= 1 the 8-node rule errs by ~1e-14 of the integral
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
#: more saturation edges than this on one segment is grazing: hand it to the integrator
_MAX_PIECES = 64
#: a piece whose |det A| is below this (relative to the scale of A) has no equilibrium
_SINGULAR = 1e-12


def _flow_factors(s: float, d: float, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``e^{s τ} cosh(√d τ)`` and ``e^{s τ} sinh(√d τ)/√d`` for either sign of ``d``.

    For ``d > 0`` and large ``√d τ`` each factor is a difference of two real exponentials
    ``e^{(s ± √d) τ}``, which neither overflows nor loses the slow mode to the fast one.
    """
    e = np.exp(s * tau)
    if d > 0:
        r = math.sqrt(d)
        x = r * tau
        big = x > 20.0
        if big.any():
            ep, em = np.exp((s + r) * tau), np.exp((s - r) * tau)
            C = np.where(big, 0.5 * (ep + em), e * np.cosh(np.where(big, 0.0, x)))
            S = np.where(big, 0.5 * (ep - em) / r, e * np.sinh(np.where(big, 0.0, x)) / r)
            return C, S
        return e * np.cosh(x), e * np.sinh(x) / r
    if d < 0:
        b = math.sqrt(-d)
        return e * np.cos(b * tau), e * np.sin(b * tau) / b
    return e, e * tau


@dataclass(frozen=True)
class _Piece:
    """The affine flow ``z(t) = zp + E(t - t0) (z0 - zp)`` on ``[t0, t1]``."""

    t0: float
    t1: float
    s: float
    d: float
    N: np.ndarray
    zp: np.ndarray
    w0: np.ndarray
    #: torque: ``None`` for the law itself, else the saturated constant
    u_sat: float | None

    def state(self, t: np.ndarray) -> np.ndarray:
        """``(q, qdot)`` at times ``t``, shape ``(2, n)``."""
        tau = np.asarray(t, dtype=float) - self.t0
        C, S = _flow_factors(self.s, self.d, tau)
        Nw = self.N @ self.w0
        return self.zp[:, None] + C * self.w0[:, None] + S * Nw[:, None]


@dataclass(eq=False)
class _DenseState:
    """Dense output of the segment: ``(q, qdot)`` at any time of it, like ``OdeSolution``."""

    pieces: list[_Piece] = field(default_factory=list)

    def __call__(self, t):
        ts = np.asarray(t, dtype=float)
        flat = np.atleast_1d(ts)
        if len(self.pieces) == 1:
            out = self.pieces[0].state(flat)
            return out[:, 0] if ts.ndim == 0 else out
        starts = np.array([p.t0 for p in self.pieces])
        idx = np.clip(np.searchsorted(starts, flat, side="right") - 1, 0, len(starts) - 1)
        out = np.empty((2, flat.size))
        for i in np.unique(idx):
            sel = idx == i
            out[:, sel] = self.pieces[i].state(flat[sel])
        return out[:, 0] if ts.ndim == 0 else out


@dataclass(frozen=True, eq=False)
class ExactSegment:
    """What :class:`fitting.ClosedLoop` reads of a segment's integration.

    Attributes
    ----------
    t : numpy.ndarray
        ``[t0, t_end]``: the start and where the segment ended (an event or its end) [s].
    y : numpy.ndarray, shape (3, 2)
        ``(q, qdot, accumulated J2)`` at those times.
    sol : callable
        ``sol(t)``: ``(q, qdot)`` at any times within the segment, shape ``(2, n)``.
    t_events : list of numpy.ndarray
        Per event function, the time it ended the segment (empty for the others).
    status : int
        0: reached the end; 1: a terminal event ended it (every event here is terminal).
    message : str
    """

    t: np.ndarray
    y: np.ndarray
    sol: _DenseState
    t_events: list[np.ndarray]
    status: int
    message: str


def _crossings(g0: np.ndarray, g1: np.ndarray, direction: float) -> np.ndarray:
    """Grid intervals where ``g`` crosses zero in ``direction`` (solve_ivp's rule)."""
    up = (g0 <= 0) & (g1 >= 0)
    down = (g0 >= 0) & (g1 <= 0)
    if direction > 0:
        return up
    if direction < 0:
        return down
    return up | down


#: index of a saturation edge among the functions that end a piece, and the regime after it:
#: the law reaches u_max (-1) or u_min (-2) from within, or comes back within the limit (-3)
_EDGE_NEXT = {-1: 1, -2: -1, -3: 0}


@dataclass(frozen=True)
class _Loop:
    """The linearised loop ``u = K q + D (qdot + n_val)`` on one segment (see
    :func:`integrate_segment`)."""

    model: PendulumModel
    K: float
    D: float
    n_val: float
    force: float
    saturate: bool
    gamma: float
    delta: float

    def u_law(self, z: np.ndarray) -> np.ndarray:
        return self.K * z[0] + self.D * (z[1] + self.n_val)

    def regime_at(self, z: np.ndarray) -> int:
        """+1 at the upper limit, -1 at the lower, 0 on the law; on an edge, where it goes."""
        if not self.saturate:
            return 0
        m = self.model
        u = float(self.u_law(z))
        if m.u_min < u < m.u_max:
            return 0
        if u > m.u_max or u < m.u_min:
            return 1 if u > m.u_max else -1
        # on an edge: the law's own rate of change decides
        acc = ((m.mgl - self.K) * z[0] - self.D * (z[1] + self.n_val) + m.l * self.force) / m.I
        du = self.K * z[1] + self.D * acc
        if u >= m.u_max:
            return 1 if du > 0 else 0
        return -1 if du < 0 else 0

    def piece(self, t_a: float, t_end: float, z_a: np.ndarray, regime: int) -> _Piece | None:
        """The affine flow from ``(t_a, z_a)`` in ``regime`` (``None`` if singular)."""
        m = self.model
        if regime == 0:
            u_sat = None
            a, c = (m.mgl - self.K) / m.I, -self.D / m.I
            b2 = (m.l * self.force - self.D * self.n_val) / m.I
        else:
            u_sat = m.u_max if regime > 0 else m.u_min
            a, c, b2 = m.mgl / m.I, 0.0, (m.l * self.force - u_sat) / m.I
        # A = [[0, 1], [a, c]]: det A = -a; the equilibrium is (-b2/a, 0)
        if abs(a) <= _SINGULAR * max(abs(a), abs(c), 1.0):
            return None
        s = 0.5 * c
        zp = np.array([-b2 / a, 0.0])
        N = np.array([[-s, 1.0], [a, c - s]])
        return _Piece(t_a, t_end, s, s * s + a, N, zp, z_a[:2] - zp, u_sat)

    def edges(self, regime: int) -> list[tuple[int, Callable, float]]:
        """The saturation edges that end a piece in ``regime``: (index, function, direction)."""
        if not self.saturate:
            return []
        hi, lo = self.model.u_max, self.model.u_min
        if regime == 0:
            return [
                (-1, lambda t, z: self.u_law(z) - hi, 1.0),
                (-2, lambda t, z: self.u_law(z) - lo, -1.0),
            ]
        if regime > 0:
            return [(-3, lambda t, z: self.u_law(z) - hi, -1.0)]
        return [(-3, lambda t, z: self.u_law(z) - lo, 1.0)]

    def cost(self, p: _Piece, grid: np.ndarray, end: float | None = None) -> float:
        """J2's integral (eq. 8) over ``grid`` (cut at ``end`` if given), Gauss-Legendre on
        each interval."""
        if end is not None:
            grid = grid[grid < end]
            grid = np.append(grid, end) if grid.size else grid
        if grid.size < 2:
            return 0.0
        m = self.model
        h = grid[1:] - grid[:-1]
        mid = 0.5 * (grid[:-1] + grid[1:])
        z = p.state((mid[:, None] + 0.5 * h[:, None] * _GL_X[None, :]).ravel())
        u = self.u_law(z) if p.u_sat is None else np.full(z.shape[1], p.u_sat)
        x_cop = u / m.mg
        f = x_cop * x_cop + self.delta * (m.l * z[0]) ** 2 + self.gamma * (z[1] * x_cop) ** 2
        return float(np.sum((0.5 * h[:, None] * _GL_W[None, :]) * f.reshape(h.size, -1)))


def _with_cost(z: np.ndarray) -> np.ndarray:
    """States ``(2, n)`` as the ``(3, n)`` the event functions take (the cost row is unused)."""
    return np.vstack([z, np.zeros(z.shape[1])])


def _first_crossing(
    p: _Piece, grid: np.ndarray, zg: np.ndarray, fns: list[tuple[int, Callable, float]]
) -> tuple[float, int] | None:
    """The first zero crossing of any function on the grid (states ``zg``): (time, index),
    or ``None``."""
    z3 = _with_cost(zg)
    first_k, found = grid.size, []
    for i, fn, direction in fns:
        g = np.asarray(fn(grid, z3), dtype=float)
        if g.shape != grid.shape:  # a function constant in the state
            g = np.broadcast_to(g, grid.shape)
        k = np.flatnonzero(_crossings(g[:-1], g[1:], direction))
        if k.size and k[0] <= first_k:
            if k[0] < first_k:
                found = []
            first_k = int(k[0])
            found.append((i, fn))
    if not found:
        return None
    ta, tb = float(grid[first_k]), float(grid[first_k + 1])
    best: tuple[float, int] = (math.inf, 0)
    for i, fn in found:

        def scalar(t: float, fn=fn) -> float:
            z = _with_cost(p.state(np.array([t])))
            return float(np.asarray(fn(t, z), dtype=float).ravel()[0])

        ga, gb = scalar(ta), scalar(tb)
        if ga == 0.0 or gb == 0.0 or (ga > 0) == (gb > 0):
            # a zero at an end of the interval (to rounding: the grid's evaluation saw a
            # crossing that the scalar one puts on the end point)
            root = ta if abs(ga) <= abs(gb) else tb
        else:
            root = brentq(scalar, ta, tb, xtol=4 * _EPS, rtol=4 * _EPS)
        best = min(best, (root, i))
    return best


def integrate_segment(
    model: PendulumModel,
    K: float,
    D: float,
    *,
    n_val: float,
    force: float,
    saturate: bool,
    gamma: float,
    delta: float,
    t0: float,
    t_end: float,
    z0: np.ndarray,
    events: Sequence[Callable],
) -> ExactSegment | None:
    """Integrate the linearised loop ``u = K q + D (qdot + n_val)`` on ``[t0, t_end]`` exactly.

    Parameters
    ----------
    model : PendulumModel
        Plant (its linearisation (3) is integrated).
    K, D : float
        Gains of the phase in force [N·m/rad], [N·m·s/rad].
    n_val : float
        Measurement offset of the velocity on this segment (a noise sample) [rad/s].
    force : float
        External force at the CoM on this segment [N].
    saturate : bool
        Clip the torque to ``[u_min, u_max]`` (eq. 11).
    gamma, delta : float
        Weights of J2 (eq. 8).
    t0, t_end : float
        The segment [s].
    z0 : numpy.ndarray, shape (3,)
        ``(q, qdot, J2 so far)`` at ``t0``.
    events : sequence of callable
        Terminal event functions ``g(t, z)`` with a ``direction`` attribute, as for
        :func:`scipy.integrate.solve_ivp`; each must also accept ``z`` as a ``(3, n)`` array
        of states (with ``t`` an array) and return an array.

    Returns
    -------
    ExactSegment or None
        ``None`` if a piece is singular (no equilibrium, e.g. ``K = m g l``) or the torque
        grazes its limit more than a few dozen times: integrate that segment numerically.
    """
    loop = _Loop(model, K, D, n_val, force, saturate, gamma, delta)
    user = [(i, ev, float(getattr(ev, "direction", 0.0))) for i, ev in enumerate(events)]
    dense = _DenseState()
    t_a, z_a = float(t0), np.asarray(z0, dtype=float).copy()
    regime, j2, hit = loop.regime_at(z_a), float(z_a[2]), None
    for _ in range(_MAX_PIECES):
        p = loop.piece(t_a, t_end, z_a, regime)
        if p is None:
            return None
        rho = abs(p.s) + math.sqrt(abs(p.d))
        n_int = max(_MIN_INTERVALS, math.ceil((t_end - t_a) * rho * _PER_RATE))
        grid = np.linspace(t_a, t_end, n_int + 1)
        zg = p.state(grid)
        crossing = _first_crossing(p, grid, zg, user + loop.edges(regime))
        if crossing is None:
            j2 += loop.cost(p, grid)
            dense.pieces.append(p)
            t_a, z_a = t_end, np.append(zg[:, -1], j2)
            break
        t_hit, i = crossing
        j2 += loop.cost(p, grid, end=t_hit)
        p = _Piece(p.t0, t_hit, p.s, p.d, p.N, p.zp, p.w0, p.u_sat)
        dense.pieces.append(p)
        t_a, z_a = t_hit, np.append(p.state(np.array([t_hit]))[:, 0], j2)
        if i >= 0:
            hit = i
            break
        regime = _EDGE_NEXT[i]  # the next piece is on the other side of the edge
    else:
        return None
    return ExactSegment(
        t=np.array([float(t0), t_a]),
        y=np.column_stack([np.asarray(z0, dtype=float), z_a]),
        sol=dense,
        t_events=[np.array([t_a]) if i == hit else np.empty(0) for i in range(len(events))],
        status=0 if hit is None else 1,
        message="reached the end" if hit is None else "A termination event occurred.",
    )
