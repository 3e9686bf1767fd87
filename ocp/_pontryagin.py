"""The Pontryagin boundary-value problem of J2 (eqs. 9–12): right-hand side, Jacobians,
boundary conditions and scaling, in the form ``scipy.integrate.solve_bvp`` takes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ocp._interpolants import optimal_torque
from ocp._settings import PontryaginBVP
from ocp.result import J2Problem

__all__ = ["Pontryagin", "lqr_scale", "rescale"]


@dataclass(frozen=True)
class Pontryagin:
    """Right-hand side, Jacobian and boundary conditions of the scaled BVP (eqs. 9–12).

    Physical variables ``y = (q, qdot, λ1, λ2, c_cop, c_com, c_pow)``, the ``c`` being the
    running integrals of the three terms of (8); solve_bvp works in ``z = y / scale``.

    Attributes
    ----------
    problem : J2Problem
        The problem; its ``gamma`` is the target of a continuation.
    P : numpy.ndarray
        J1 Riccati matrix: terminal cost ``x(T)ᵀ P x(T)``, so ``λ(T) = 2 P x(T)``.
    scale : numpy.ndarray
        ``(7,)`` magnitudes of the variables.
    gamma : float
        The γ of this BVP (a continuation step may solve at another γ than the problem's).
    method : PontryaginBVP
        Settings of the method (mesh gaps, grids, continuation steps, gate factors).
    """

    problem: J2Problem
    P: np.ndarray
    scale: np.ndarray
    gamma: float
    method: PontryaginBVP

    @property
    def model(self):
        return self.problem.model

    # -- pointwise quantities in physical units ----------------------------------------------
    def u_free(self, v, l2):
        """The unconstrained minimiser of ``H``, eq. (12)."""
        return optimal_torque(self.model, self.gamma, v, l2)

    def control(self, q, v, l2, mode=None):
        """``u*`` and the mask where a torque limit is active.

        ``mode=None``: eq. (12), clipped by eq. (11) if ``problem.box`` (the exact minimiser of
        ``H`` over the box); ``mode=0``: eq. (12) unclipped; ``mode=±1``: ``u = mg d1`` or
        ``−mg d2`` (one arc of the multi-arc formulation).
        """
        m = self.model
        u = self.u_free(v, l2)
        if mode is None and self.problem.box:
            sat = (u > m.u_max) | (u < m.u_min)
            u = np.clip(u, m.u_min, m.u_max)
        elif mode is None or mode == 0:
            sat = np.zeros(np.shape(u), dtype=bool)
        else:
            u = np.full(np.shape(u), m.u_max if mode > 0 else m.u_min)
            sat = np.ones(np.shape(u), dtype=bool)
        return u, sat

    def _grav(self, q):
        """``g(q)`` and its first two derivatives."""
        if self.problem.nonlinear:
            return np.sin(q), np.cos(q), -np.sin(q)
        return q, np.ones_like(q), np.zeros_like(q)

    def rhs_phys(self, y, mode=None):
        m, p = self.model, self.problem
        q, v, l1, l2 = y[0], y[1], y[2], y[3]
        u, _ = self.control(q, v, l2, mode)
        g0, g1, _ = self._grav(q)
        a = m.mgl / m.I
        us2 = (u / m.mg) ** 2
        return np.array(
            [
                v,
                a * g0 - u / m.I,
                -(2.0 * p.delta * m.l**2 * q + l2 * a * g1),
                -(2.0 * self.gamma * v * us2 + l1),
                us2,
                p.delta * (m.l * q) ** 2,
                self.gamma * v**2 * us2,
            ]
        )

    def jac_phys(self, y, mode=None):
        m, p, g = self.model, self.problem, self.gamma
        q, v, l2 = y[0], y[1], y[3]
        u, sat = self.control(q, v, l2, mode)
        _, g1, g2 = self._grav(q)
        a = m.mgl / m.I
        M2 = m.mg**2
        den = 1.0 + g * v**2
        # ∂u/∂λ2 and ∂u/∂qdot of eq. (12); zero where a limit (11) is active.
        u_l2 = np.where(sat, 0.0, (M2 / (2.0 * m.I)) / den)
        u_v = np.where(sat, 0.0, -2.0 * g * v * u / den)
        dl2 = 2.0 * p.delta * m.l**2
        J = np.zeros((7, 7, y.shape[1]))
        J[0, 1] = 1.0
        J[1, 0] = a * g1
        J[1, 1] = -u_v / m.I
        J[1, 3] = -u_l2 / m.I
        J[2, 0] = -(dl2 + l2 * a * g2)
        J[2, 3] = -a * g1
        J[3, 1] = -(2.0 * g * u**2 + 4.0 * g * v * u * u_v) / M2
        J[3, 2] = -1.0
        J[3, 3] = -4.0 * g * v * u * u_l2 / M2
        J[4, 1] = 2.0 * u * u_v / M2
        J[4, 3] = 2.0 * u * u_l2 / M2
        J[5, 0] = dl2 * q
        J[6, 1] = g * (2.0 * v * u**2 + 2.0 * v**2 * u * u_v) / M2
        J[6, 3] = 2.0 * g * v**2 * u * u_l2 / M2
        return J

    # -- scaled interface for solve_bvp --------------------------------------------------------
    def fun(self, t, z, mode=None):
        return self.rhs_phys(z * self.scale[:, None], mode) / self.scale[:, None]

    def fun_jac(self, t, z, mode=None):
        J = self.jac_phys(z * self.scale[:, None], mode)
        return J * (self.scale[None, :, None] / self.scale[:, None, None])

    def bc(self, za, zb):
        """``x(0) = (0, qdot0)``, ``c(0) = 0``, ``λ(T) = 2 P x(T)``, each scaled."""
        s = self.scale
        ya, yb = za * s, zb * s
        lam_T = 2.0 * self.P @ yb[:2]
        return np.array(
            [
                za[0],
                (ya[1] - self.problem.qdot0) / s[1],
                za[4],
                za[5],
                za[6],
                (yb[2] - lam_T[0]) / s[2],
                (yb[3] - lam_T[1]) / s[3],
            ]
        )

    def bc_jac(self, za, zb):
        s = self.scale
        Ja = np.zeros((7, 7))
        Jb = np.zeros((7, 7))
        Ja[0, 0] = Ja[1, 1] = Ja[2, 4] = Ja[3, 5] = Ja[4, 6] = 1.0
        for row, i in ((5, 2), (6, 3)):
            Jb[row, i] = 1.0
            Jb[row, 0] = -2.0 * self.P[i - 2, 0] * s[0] / s[i]
            Jb[row, 1] = -2.0 * self.P[i - 2, 1] * s[1] / s[i]
        return Ja, Jb

    def hamiltonian(self, y):
        """``H`` of eq. (9) and ``L`` along physical ``y`` (shape (7, n))."""
        f = self.rhs_phys(y)
        L = f[4] + f[5] + f[6]
        return L + y[2] * f[0] + y[3] * f[1], L


def lqr_scale(problem: J2Problem, P: np.ndarray) -> np.ndarray:
    """Magnitudes of the J1 solution from ``(0, qdot0)``; fallback scale of every variable."""
    m = problem.model
    v0 = abs(problem.qdot0) or 1.0
    J1 = P[1, 1] * v0**2  # x0ᵀ P x0
    return np.array([v0 / m.omega, v0, 2.0 * abs(P[0, 1]) * v0, 2.0 * P[1, 1] * v0, J1, J1, J1])


def rescale(y: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Scale every BVP variable by its largest magnitude in ``y``.

    solve_bvp's residual is relative to ``1 + |f|``; a variable of magnitude ``Y`` on an
    interval of length ``h`` has a round-off floor ``~ eps Y / h`` in it, so the costates
    (``λ2 ∝ 1 + γ qdot²``) and the cost states (``J2 ≫ J1`` for large γ) must not be left at
    their J1 magnitudes. Variables that vanish (``c_com`` for δ = 0) keep the J1 scale.
    """
    mag = np.max(np.abs(y), axis=1)
    return np.where(mag > 1e-8 * fallback, mag, fallback)
