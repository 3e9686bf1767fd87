"""The COMAN lower body as an inverted pendulum about the ankle (paper section II, Table I).

Sign conventions follow the paper: ``q`` is the ankle pitch (positive forward), ``u = tau`` is the
ankle torque that the controller applies, and eq. (1) reads

    I * qddot = m*g*l*sin(q) - u + l*F_ext,

so a positive torque pushes the pendulum back. The centre of pressure is ``x_cop = u / (m g)``
(eq. 2 with the vertical acceleration neglected) and must stay in ``[-d2, d1]``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
import scipy.linalg

__all__ = ["LQRGains", "PendulumModel", "check_delta", "check_finite", "lqr_closed_form"]


def check_finite(name: str, value: Any) -> float:
    """Return ``value`` as a float or raise ``ValueError`` naming ``name``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return v


def check_delta(delta: Any) -> float:
    """Validate the x_com weight: the LQR of eq. (4) exists only for ``delta > -1``."""
    d = check_finite("delta", delta)
    if d <= -1.0:
        raise ValueError(
            f"delta must be > -1 (eq. 4 has no stabilising solution otherwise), got {d}"
        )
    return d


def lqr_closed_form(model: PendulumModel, delta: Any, sqrt: Callable[[Any], Any] = math.sqrt):
    """K, D and the Riccati matrix entries of J1 in closed form (eq. 6).

    The arithmetic is written once for floats and for symbolic expressions: ``delta`` may be a
    CasADi symbol if ``sqrt`` is ``casadi.sqrt`` (the NLP's terminal cost is a function of δ).

    Returns
    -------
    tuple
        ``(K, D, P11, P12, P22)``.
    """
    m = model
    s = 1.0 + sqrt(1.0 + delta)
    K = m.mgl * s
    D = m.mg * sqrt(2.0 * m.I * m.l * s / m.mg)
    # u = -R^{-1} Bᵀ P x = (P12 x1 + P22 x2)/(I R): P follows from K, D with R = 1/(mg)².
    R = 1.0 / m.mg**2
    P12 = K * m.I * R
    P22 = D * m.I * R
    # The (1,1) and (2,2) entries of the ARE are what (6) solves; its (1,2) entry,
    # P11 + P22 mgl/I - P12 P22/(I² R) = 0, gives the remaining element.
    P11 = P12 * P22 / (m.I**2 * R) - P22 * m.mgl / m.I
    return K, D, P11, P12, P22


@dataclass(frozen=True)
class LQRGains:
    """Optimal constant compliance of J1 (eq. 6).

    Attributes
    ----------
    K : float
        Stiffness [N·m/rad].
    D : float
        Damping [N·m·s/rad].
    xi : float
        Damping ratio of the closed loop [-].
    P : numpy.ndarray
        Solution of the algebraic Riccati equation; the optimal cost is ``x0ᵀ P x0``.
    max_qdot0 : float
        Largest initial velocity for which ``x_cop = D*qdot0/(m g)`` stays below ``d1`` [rad/s].
    A_cl : numpy.ndarray
        Closed-loop matrix ``A + B (K, D)`` of the linearisation (3) under ``u = K q + D qdot``.
    """

    K: float
    D: float
    xi: float
    P: np.ndarray
    max_qdot0: float
    A_cl: np.ndarray = field(repr=False)

    def cost(self, qdot0: float, q0: float = 0.0) -> float:
        """Optimal J1 from the state ``(q0, qdot0)``: ``x0ᵀ P x0``."""
        x0 = np.array([q0, qdot0])
        return float(x0 @ self.P @ x0)

    def trajectory(self, t: Any, qdot0: float, q0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The J1 closed loop ``x(t) = exp(A_cl t) x0`` and ``u = K q + D qdot`` (eq. 5).

        Parameters
        ----------
        t : float or array_like
            Times since ``x0`` [s].
        qdot0, q0 : float
            Initial state ``x0 = (q0, qdot0)`` [rad/s, rad].

        Returns
        -------
        x : numpy.ndarray
            Shape ``(len(t), 2)``.
        u : numpy.ndarray
            Torque [N·m], shape ``(len(t),)``.

        Notes
        -----
        In closed form from the eigen-decomposition of ``A_cl``; for the critically damped loop
        (δ = 0, ξ = 1) ``A_cl`` is defective and ``exp(A_cl t) = e^{λt} (I + (A_cl − λI) t)``.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        x0 = np.array([float(q0), float(qdot0)])
        evals, evecs = np.linalg.eig(self.A_cl)
        if abs(evals[0] - evals[1]) < 1e-6 * abs(evals[0]):
            lam = float(np.real(evals.mean()))
            nil = (self.A_cl - lam * np.eye(2)) @ x0
            xs = np.exp(lam * t)[:, None] * (x0[None, :] + t[:, None] * nil[None, :])
        else:
            c = np.linalg.solve(evecs, x0)
            xs = np.real(
                (evecs[None, :, :] * (c * np.exp(np.outer(t, evals)))[:, None, :]).sum(axis=2)
            )
        return xs, xs @ np.array([self.K, self.D])


@dataclass(frozen=True)
class PendulumModel:
    """Inverted-pendulum model of the COMAN lower body (Table I).

    Parameters
    ----------
    m : float
        Mass of the lower body [kg].
    I_c : float
        Moment of inertia about the CoM [kg·m²].
    l : float
        Pendulum length, CoM to ankle pivot [m].
    g : float
        Gravitational acceleration [m/s²].
    d1 : float
        Front limit of ``x_cop`` (toe) [m].
    d2 : float
        Back limit of ``x_cop`` (heel), a positive distance [m].
    K_p : float
        Passive ankle stiffness [N·m/rad]. Recorded for completeness: the paper's ``u`` is the total
        ankle torque, so the passive elements are part of ``u`` and do not enter the OCP.
    D_p : float
        Passive ankle damping [N·m·s/rad]; see ``K_p``.

    Raises
    ------
    ValueError
        If a parameter is not finite or not positive (``K_p`` and ``D_p`` may be zero).

    Examples
    --------
    >>> model = PendulumModel()
    >>> round(model.I, 4)
    2.8611
    >>> gains = model.lqr()
    >>> round(gains.K, 3), round(gains.D, 3)
    (110.068, 25.096)
    """

    m: float = 16.5
    I_c: float = 0.9537
    l: float = 0.34
    g: float = 9.81
    d1: float = 0.115
    d2: float = 0.045
    K_p: float = 400.0
    D_p: float = 2.5
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name.startswith("_"):
                continue
            v = check_finite(f.name, getattr(self, f.name))
            if f.name in ("K_p", "D_p"):
                if v < 0:
                    raise ValueError(f"{f.name} must be >= 0, got {v}")
            elif v <= 0:
                raise ValueError(f"{f.name} must be > 0, got {v}")
            object.__setattr__(self, f.name, v)

    # -- derived quantities ------------------------------------------------------------------
    @property
    def I(self) -> float:  # noqa: E743 - the paper's name
        """Inertia about the ankle pivot, ``I = I_c + m l²`` [kg·m²]."""
        return self.I_c + self.m * self.l**2

    @property
    def mg(self) -> float:
        """Weight ``m g`` [N]; ``x_cop = u / mg``."""
        return self.m * self.g

    @property
    def mgl(self) -> float:
        """Gravitational stiffness ``m g l`` [N·m/rad]; a stabilising K must exceed it."""
        return self.m * self.g * self.l

    @property
    def omega(self) -> float:
        """Pendulum eigenvalue of the open loop, ``sqrt(m g l / I)`` [1/s]."""
        return math.sqrt(self.mgl / self.I)

    @property
    def u_max(self) -> float:
        """Largest torque that keeps ``x_cop <= d1``: ``m g d1`` [N·m] (eq. 11)."""
        return self.mg * self.d1

    @property
    def u_min(self) -> float:
        """Smallest torque that keeps ``x_cop >= -d2``: ``-m g d2`` [N·m] (eq. 11)."""
        return -self.mg * self.d2

    @property
    def A(self) -> np.ndarray:
        """State matrix of the linearisation (3), state ``x = (q, qdot)``."""
        return np.array([[0.0, 1.0], [self.mgl / self.I, 0.0]])

    @property
    def B(self) -> np.ndarray:
        """Input matrix of (3), shape (2, 1)."""
        return np.array([[0.0], [-1.0 / self.I]])

    def with_params(self, **overrides: float) -> PendulumModel:
        """Return a copy with some parameters replaced (validated like the constructor)."""
        names = {f.name for f in fields(self) if not f.name.startswith("_")}
        unknown = set(overrides) - names
        if unknown:
            raise ValueError(
                f"unknown model parameter(s) {sorted(unknown)}; allowed: {sorted(names)}"
            )
        return replace(self, **overrides)

    def params(self) -> dict[str, float]:
        """The Table I parameters as a plain dict."""
        return {f.name: getattr(self, f.name) for f in fields(self) if not f.name.startswith("_")}

    # -- dynamics ----------------------------------------------------------------------------
    def dynamics(
        self,
        x: np.ndarray,
        u: float | np.ndarray,
        F_ext: float | np.ndarray = 0.0,
        *,
        nonlinear: bool = False,
    ) -> np.ndarray:
        """State derivative of eq. (1) (``nonlinear=True``) or of its linearisation (3).

        Parameters
        ----------
        x : array_like, shape (2,) or (2, n)
            State ``(q [rad], qdot [rad/s])``.
        u : float or array_like
            Ankle torque [N·m].
        F_ext : float or array_like
            Horizontal external force at the CoM height [N].
        nonlinear : bool
            Use ``sin q`` instead of ``q``.
        """
        x = np.asarray(x, dtype=float)
        q, qd = x[0], x[1]
        grav = np.sin(q) if nonlinear else q
        qdd = (self.mgl * grav - np.asarray(u) + self.l * np.asarray(F_ext)) / self.I
        return np.array([qd, qdd])

    def x_cop(self, u: float | np.ndarray) -> float | np.ndarray:
        """Centre of pressure ``u / (m g)`` [m] (eq. 2, vertical acceleration neglected)."""
        return np.asarray(u) / self.mg

    def x_com(self, q: float | np.ndarray, *, nonlinear: bool = False) -> float | np.ndarray:
        """Horizontal CoM offset over the ankle, ``l q`` (or ``l sin q``) [m]."""
        q = np.asarray(q)
        return self.l * (np.sin(q) if nonlinear else q)

    def impulse_to_qdot0(self, impulse: float) -> float:
        """Initial velocity [rad/s] equivalent to a horizontal impulse [N·s] at the CoM height.

        The angular impulse about the ankle, ``l * impulse``, equals the jump ``I * qdot0``.
        """
        return self.l * check_finite("impulse", impulse) / self.I

    def qdot0_to_impulse(self, qdot0: float) -> float:
        """Inverse of :meth:`impulse_to_qdot0` [N·s]."""
        return self.I * check_finite("qdot0", qdot0) / self.l

    # -- J1: the LQR of eq. (4) --------------------------------------------------------------
    def lqr(self, delta: float = 0.0) -> LQRGains:
        """Closed-form optimal constant compliance of J1 (eq. 6).

        Parameters
        ----------
        delta : float
            Weight of ``x_com²`` in eq. (4); must be > -1.

        Returns
        -------
        LQRGains
            K, D, xi, the Riccati matrix P (from the closed form, cross-checked in the tests
            against :meth:`riccati`) and the largest initial velocity with ``x_cop <= d1``.
        """
        delta = check_delta(delta)
        key = ("lqr", delta)
        if key not in self._cache:
            K, D, P11, P12, P22 = lqr_closed_form(self, delta)
            xi = math.sqrt(2.0 * (1.0 + math.sqrt(1.0 + delta))) / (
                2.0 * math.sqrt(math.sqrt(1.0 + delta))
            )
            P = np.array([[P11, P12], [P12, P22]])
            A_cl = self.A + self.B @ np.array([[K, D]])
            self._cache[key] = LQRGains(K=K, D=D, xi=xi, P=P, max_qdot0=self.u_max / D, A_cl=A_cl)
        return self._cache[key]

    def lqr_cost_split(self, delta: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Split ``P = P_cop + P_com`` of the J1 cost-to-go between its two terms (eq. 4).

        Along the J1 closed loop ``x' = A_cl x``, ``u = F x``, ``F = (K, D)``, the cost-to-go of
        ``(u/mg)²`` is ``xᵀ P_cop x`` and that of ``δ (l q)²`` is ``xᵀ P_com x``, with
        ``A_clᵀ P_cop + P_cop A_cl + FᵀF/(mg)² = 0`` and
        ``A_clᵀ P_com + P_com A_cl + diag(δl², 0) = 0`` (each symmetrised).

        Returns
        -------
        (numpy.ndarray, numpy.ndarray)
            ``(P_cop, P_com)``, each of shape (2, 2).
        """
        delta = check_delta(delta)
        key = ("lqr_cost_split", delta)
        if key not in self._cache:
            g = self.lqr(delta)
            F = np.array([[g.K, g.D]])
            P_cop = scipy.linalg.solve_continuous_lyapunov(g.A_cl.T, -(F.T @ F) / self.mg**2)
            P_com = scipy.linalg.solve_continuous_lyapunov(
                g.A_cl.T, -np.diag([delta * self.l**2, 0.0])
            )
            self._cache[key] = (0.5 * (P_cop + P_cop.T), 0.5 * (P_com + P_com.T))
        return self._cache[key]

    def riccati(self, delta: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Numerical ARE solution of J1, independent of the closed form (6).

        Returns
        -------
        P : numpy.ndarray
            Stabilising solution of ``AᵀP + PA - P B R⁻¹ Bᵀ P + Q = 0``.
        F : numpy.ndarray
            Feedback with ``u = F x`` in the paper's sign (``F = (K, D)``).
        """
        delta = check_delta(delta)
        Q = np.diag([delta * self.l**2, 0.0])
        R = np.array([[1.0 / self.mg**2]])
        P = scipy.linalg.solve_continuous_are(self.A, self.B, Q, R)
        F = (np.linalg.solve(R, self.B.T @ P)).ravel() * -1.0  # u = -R⁻¹BᵀPx = F x
        return P, F

    # -- capture bound -----------------------------------------------------------------------
    def capture_bounds(self) -> tuple[float, float]:
        """Interval of initial velocities recoverable under the torque limits (11), linear model.

        With ``mg*(-d2) <= u <= mg*d1`` the divergent component ``q + qdot/omega`` of (3) can be
        brought back only if it lies within ``[-d2/l, d1/l]``; from ``q = 0`` this gives
        ``-omega d2 / l <= qdot0 <= omega d1 / l``. The bounds themselves are recoverable only
        asymptotically (infinite time).

        Returns
        -------
        (float, float)
            ``(qdot0_min, qdot0_max)`` [rad/s].
        """
        return (-self.omega * self.d2 / self.l, self.omega * self.d1 / self.l)
