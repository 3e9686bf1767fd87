"""The switched compliance law (14) and the exact response of its linear closed loop (15)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ocp.model import PendulumModel, check_delta, check_finite
from stability._core import mode_matrices, unstable_mode_reasons

__all__ = ["SwitchedGains", "switched_linear_response"]


@dataclass(frozen=True)
class SwitchedGains:
    """Gains of the approximate optimal compliance regulator (eq. 14).

    ``u = K1 q + D1 qdot`` while ``qdot0 * qdot > 0`` (phase 1, moving away after the impact) and
    ``u = K2 q + D2 qdot`` while ``qdot0 * qdot <= 0`` (phase 2, coming back).

    Parameters
    ----------
    K1, K2 : float
        Stiffness of phase 1 and 2 [N·m/rad].
    D1, D2 : float
        Damping of phase 1 and 2 [N·m·s/rad].

    Raises
    ------
    ValueError
        If a gain is not a finite real number.

    Examples
    --------
    >>> from ocp.model import PendulumModel
    >>> g = SwitchedGains.from_lqr(PendulumModel())
    >>> round(g.K1, 3), round(g.D2, 3)
    (110.068, 25.096)
    >>> g.is_stabilising(PendulumModel())
    True
    """

    K1: float
    D1: float
    K2: float
    D2: float

    def __post_init__(self) -> None:
        for name in ("K1", "D1", "K2", "D2"):
            object.__setattr__(self, name, check_finite(name, getattr(self, name)))

    @classmethod
    def from_lqr(cls, model: PendulumModel, delta: float = 0.0) -> SwitchedGains:
        """The constant compliance of J1 (eq. 6) in both phases: ``K1 = K2 = K``, ``D1 = D2 = D``.

        The LQR is the ``gamma = 0`` member of the family (Table II, first row).
        """
        g = model.lqr(check_delta(delta))
        return cls(K1=g.K, D1=g.D, K2=g.K, D2=g.D)

    def phase_gains(self, phase: int) -> tuple[float, float]:
        """``(K, D)`` of phase 1 or 2."""
        if phase == 1:
            return self.K1, self.D1
        if phase == 2:
            return self.K2, self.D2
        raise ValueError(f"phase must be 1 or 2, got {phase!r}")

    def as_tuple(self) -> tuple[float, float, float, float]:
        """``(K1, D1, K2, D2)``."""
        return (self.K1, self.D1, self.K2, self.D2)

    def closed_loop_matrices(self, model: PendulumModel) -> tuple[np.ndarray, np.ndarray]:
        """``A1 = A + B F1`` and ``A2 = A + B F2`` of the linear loop (15), ``F_i = (K_i, D_i)``."""
        return mode_matrices(model, *self.as_tuple())

    def unstable_modes(self, model: PendulumModel) -> list[str]:
        """Descriptions of the phases whose closed loop ``A_i`` is not Hurwitz (empty if none).

        ``A_i = [[0, 1], [(mgl - K_i)/I, -D_i/I]]`` is Hurwitz iff ``K_i > mgl`` and ``D_i > 0``,
        the sign conditions (13). Each mode being Hurwitz does not make the *switched* loop stable
        for arbitrary switching; that is what the certificates in ``stability/`` decide.
        """
        return unstable_mode_reasons(model, *self.as_tuple())

    def is_stabilising(self, model: PendulumModel) -> bool:
        """True iff both ``A1`` and ``A2`` are Hurwitz (condition (13) for each phase)."""
        return not self.unstable_modes(model)

    def check_stabilising(self, model: PendulumModel) -> None:
        """Raise ``ValueError`` naming the phase whose gains do not stabilise the linear plant."""
        bad = self.unstable_modes(model)
        if bad:
            raise ValueError(
                "gains do not stabilise the pendulum (A_i = A + B F_i must be Hurwitz): "
                + "; ".join(bad)
            )


# -- exact response of the switched linear loop ---------------------------------------------------
def _expm2(M: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """``expm(M * tau)`` for a 2x2 matrix and many ``tau`` (shape ``(n, 2, 2)``), in closed form.

    With ``s = tr M / 2`` and ``N = M - s I``, ``N² = d I`` with ``d = s² - det M``
    (Cayley-Hamilton), so ``expm(M t) = e^{s t} (cosh(√d t) I + sinh(√d t)/√d N)``; the
    critically damped case (``d = 0``, the LQR of delta = 0) is the limit ``I + t N`` and needs
    no eigenvectors.
    """
    tau = np.asarray(tau, dtype=float)
    s = 0.5 * (M[0, 0] + M[1, 1])
    N = M - s * np.eye(2)
    d = s * s - (M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0])
    C, S = _cosh_sinhc(d, tau)
    e = np.exp(s * tau)
    return e[:, None, None] * (C[:, None, None] * np.eye(2) + S[:, None, None] * N)


def _cosh_sinhc(d: float, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``cosh(√d τ)`` and ``sinh(√d τ)/√d`` (real for either sign of ``d``)."""
    if d > 0:
        r = math.sqrt(d)
        return np.cosh(r * tau), np.sinh(r * tau) / r
    if d < 0:
        b = math.sqrt(-d)
        return np.cos(b * tau), np.sin(b * tau) / b
    return np.ones_like(tau), tau.copy()


def _first_zero(d: float, v: float, w: float, tmin: float) -> float:
    """First root ``τ > tmin`` of ``g(τ) = cosh(√d τ) v + sinh(√d τ)/√d w`` (inf if none).

    ``g`` is the velocity of the mode's free response divided by ``e^{s τ}``: ``v`` is the
    velocity now and ``w`` the second component of ``N x``.
    """
    scale = max(abs(d), 1e-300)
    if abs(d) <= 1e-13 * max(scale, 1.0):
        d = 0.0
    if d > 0:
        r = math.sqrt(d)
        if w == 0.0:
            return math.inf
        z = -v * r / w
        if abs(z) >= 1.0:
            return math.inf
        t = math.atanh(z) / r
        return t if t > tmin else math.inf
    if d < 0:
        b = math.sqrt(-d)
        # g = R cos(bτ - φ): roots at bτ = φ + π/2 + kπ
        theta0 = math.atan2(w / b, v) + 0.5 * math.pi
        k = math.floor((b * tmin - theta0) / math.pi) + 1
        t = (theta0 + k * math.pi) / b
        return t if t > tmin else t + math.pi / b
    if w == 0.0:
        return math.inf
    t = -v / w
    return t if t > tmin else math.inf


@dataclass(frozen=True)
class LinearResponse:
    """Exact response of the switched linear loop (15) at given times."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    phase: np.ndarray
    t_switch: np.ndarray


def switched_linear_response(
    model: PendulumModel,
    gains: SwitchedGains,
    t_eval: np.ndarray,
    *,
    qdot0: float,
    q0: float = 0.0,
    max_switches: int = 10_000,
) -> LinearResponse:
    """Exact response of the linearised plant (3) under the switched law (14), no saturation.

    Within a phase the loop is ``xdot = A_i x``; the switching instants, where ``qdot0 * qdot``
    changes sign, are found in closed form from :func:`_expm2`, so the response is exact to
    rounding (no integrator, no event tolerance).

    Parameters
    ----------
    model : PendulumModel
        Plant.
    gains : SwitchedGains
        ``K1, D1, K2, D2``.
    t_eval : array_like, shape (n,)
        Non-decreasing times >= 0 [s].
    qdot0 : float
        Initial velocity [rad/s]; its sign defines the phases; must be nonzero.
    q0 : float
        Initial angle [rad].
    max_switches : int
        Guard against an endless sequence of switches.

    Returns
    -------
    LinearResponse
        ``x`` of shape ``(n, 2)``, ``u`` and ``phase`` (1 or 2) at ``t_eval``, and the switching
        times up to ``max(t_eval)``.
    """
    qdot0 = check_finite("qdot0", qdot0)
    if qdot0 == 0.0:
        raise ValueError("qdot0 must be nonzero: its sign defines the phases of (14)")
    t_eval = np.asarray(t_eval, dtype=float)
    if t_eval.ndim != 1 or (t_eval.size and (t_eval[0] < 0 or np.any(np.diff(t_eval) < 0))):
        raise ValueError("t_eval must be a 1-D non-decreasing array of times >= 0")
    mats = dict(zip((1, 2), gains.closed_loop_matrices(model), strict=True))
    x_out = np.full((t_eval.size, 2), np.nan)
    ph_out = np.zeros(t_eval.size, dtype=np.int8)
    t_end = float(t_eval[-1]) if t_eval.size else 0.0
    # x(0) = (q0, qdot0) has qdot0 * qdot > 0: phase 1 first.
    t_cur, x_cur, mode = 0.0, np.array([float(q0), qdot0]), 1
    switches: list[float] = []
    while True:
        M = mats[mode]
        s = 0.5 * (M[0, 0] + M[1, 1])
        N = M - s * np.eye(2)
        d = s * s - float(np.linalg.det(M))
        tau = _first_zero(d, x_cur[1], float((N @ x_cur)[1]), 0.0)
        t_next = t_cur + tau
        last = not (t_next < t_end)
        # A sample exactly on the switching surface (qdot = 0) is phase 2, as in (14).
        if mode == 1:
            lo = t_eval > t_cur if switches else t_eval >= t_cur
            hi = t_eval <= t_end if last else t_eval < t_next
        else:
            lo = t_eval >= t_cur
            hi = t_eval <= t_end if last else t_eval <= t_next
        sel = lo & hi
        if np.any(sel):
            x_out[sel] = _expm2(M, t_eval[sel] - t_cur) @ x_cur
            ph_out[sel] = mode
        if last:
            break
        if len(switches) >= max_switches:
            raise ValueError(f"more than max_switches = {max_switches} switches before t = {t_end}")
        x_cur = _expm2(M, np.array([tau]))[0] @ x_cur
        x_cur[1] = 0.0  # on the switching surface, by definition of t_next
        t_cur = t_next
        switches.append(t_cur)
        mode = 3 - mode
    F = {1: gains.phase_gains(1), 2: gains.phase_gains(2)}
    K = np.where(ph_out == 1, F[1][0], F[2][0])
    D = np.where(ph_out == 1, F[1][1], F[2][1])
    u = K * x_out[:, 0] + D * x_out[:, 1]
    return LinearResponse(
        t=t_eval, x=x_out, u=u, phase=ph_out, t_switch=np.asarray(switches, dtype=float)
    )
