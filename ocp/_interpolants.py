"""Interpolants of a solution: plain numbers only, so that a result pickles and round-trips.

Each class evaluates ``t -> (x, u)`` (``x`` of shape ``(n, 2)``, ``u`` of shape ``(n,)``) and can
write itself as ``(meta, arrays)`` (a JSON-safe dict and a dict of numpy arrays) and be rebuilt
from them bit for bit. :func:`interpolant_to_payload` and :func:`interpolant_from_payload`
dispatch on the class's ``kind``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:
    from scipy.interpolate import PPoly

    from ocp.model import PendulumModel
    from ocp.result import J2Problem

__all__ = [
    "BVPSolution",
    "PiecewisePolynomial",
    "ZeroSolution",
    "interpolant_from_payload",
    "interpolant_to_payload",
    "optimal_torque",
]


def optimal_torque(model: PendulumModel, gamma: float, qdot: Any, lam2: Any) -> Any:
    """The unconstrained minimiser of ``H`` over ``u``, eq. (12):
    ``u* = λ2 (mg)² / (2 I (1 + γ qdot²))`` [N·m] (array-friendly)."""
    return (model.mg**2 / (2.0 * model.I)) * lam2 / (1.0 + gamma * qdot**2)


def _horner(coef: np.ndarray, k: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """``sum_p coef[k, p] tau^(P-1-p)`` (power basis, highest power first) by Horner's rule,
    without the Vandermonde matrix. ``coef`` is ``(N, P)``, or ``(N, P, m)`` for ``m``
    polynomials (each evaluated on its own contiguous coefficients: a quarter of the time of
    the broadcast strided update); ``tau`` is ``(n,)`` (or ``(n, 1)``, as it broadcasts)."""
    tau = np.ravel(tau)
    if coef.ndim == 3:
        return np.stack([_horner(coef[:, :, i], k, tau) for i in range(coef.shape[2])], axis=1)
    c = np.ascontiguousarray(coef)[k]
    out = c[:, 0].copy()
    for p in range(1, c.shape[1]):
        out *= tau
        out += c[:, p]
    return out


@dataclass(frozen=True, eq=False)
class ZeroSolution:
    """The upright equilibrium: ``x = 0``, ``u = 0`` at every time."""

    kind: ClassVar[str] = "zero"

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_1d(t)
        return np.zeros((t.size, 2)), np.zeros(t.size)

    def to_payload(self) -> tuple[dict, dict[str, np.ndarray]]:
        return {"kind": self.kind}, {}

    @classmethod
    def from_payload(
        cls, meta: dict, arrays: dict[str, np.ndarray], problem: J2Problem
    ) -> ZeroSolution:
        return cls()


@dataclass(frozen=True, eq=False)
class PiecewisePolynomial:
    """A collocation solution: per mesh interval, states of degree ``d`` and controls (and
    costates) of degree ``d - 1`` in the local time ``tau ∈ [0, 1]``.

    Attributes
    ----------
    edges : numpy.ndarray
        ``(N + 1,)`` interval edges [s].
    xcoef : numpy.ndarray
        ``(N, d + 1, 2)`` power-basis coefficients of the states, highest power first.
    ucoef : numpy.ndarray
        ``(N, d)`` coefficients of the control polynomial [N·m].
    lamcoef : numpy.ndarray or None
        ``(N, d, 2)`` coefficients of the costates.
    u_limits : tuple of float or None
        ``(u_min, u_max)``: the torque limits (11) the evaluated control is projected on.
    """

    edges: np.ndarray
    xcoef: np.ndarray
    ucoef: np.ndarray
    lamcoef: np.ndarray | None = None
    u_limits: tuple[float, float] | None = None
    kind: ClassVar[str] = "piecewise_polynomial"

    @property
    def n_intervals(self) -> int:
        return self.ucoef.shape[0]

    @property
    def degree(self) -> int:
        return self.ucoef.shape[1]

    def locate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interval index and local time of every ``t``."""
        k = np.clip(np.searchsorted(self.edges, t, side="right") - 1, 0, self.n_intervals - 1)
        tau = (t - self.edges[k]) / (self.edges[k + 1] - self.edges[k])
        return k, tau

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States and the admissible control at ``t`` (projected on the limits if any)."""
        x, u = self.raw(t)
        if self.u_limits is not None:
            # Between collocation points the control polynomial of an interval next to a
            # saturation switch can pass the limit by up to ~1e-4 of it; the admissible
            # control (11) is its projection on [u_min, u_max].
            u = np.clip(u, *self.u_limits)
        return x, u

    def raw(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States and the control polynomial itself, as the transcription integrates it."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k, tau = self.locate(t)
        return _horner(self.xcoef, k, tau[:, None]), _horner(self.ucoef, k, tau)

    def velocity_and_control(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``qdot`` and the admissible control at ``t`` (as :meth:`__call__`, without ``q``)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k, tau = self.locate(t)
        u = _horner(self.ucoef, k, tau)
        if self.u_limits is not None:
            u = np.clip(u, *self.u_limits)
        return _horner(self.xcoef[:, :, 1], k, tau), u

    def costate(self, t: np.ndarray) -> np.ndarray:
        """Costates at ``t``, shape ``(len(t), 2)``.

        Raises
        ------
        ValueError
            If the solution carries no costates.
        """
        if self.lamcoef is None:
            raise ValueError("this piecewise polynomial carries no costates")
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k, tau = self.locate(t)
        return _horner(self.lamcoef, k, tau[:, None])

    def to_payload(self) -> tuple[dict, dict[str, np.ndarray]]:
        arrays = {"edges": self.edges, "xcoef": self.xcoef, "ucoef": self.ucoef}
        if self.lamcoef is not None:
            arrays["lamcoef"] = self.lamcoef
        limits = None if self.u_limits is None else [float(v) for v in self.u_limits]
        return {"kind": self.kind, "u_limits": limits}, arrays

    @classmethod
    def from_payload(
        cls, meta: dict, arrays: dict[str, np.ndarray], problem: J2Problem
    ) -> PiecewisePolynomial:
        limits = meta.get("u_limits")
        return cls(
            edges=arrays["edges"],
            xcoef=arrays["xcoef"],
            ucoef=arrays["ucoef"],
            lamcoef=arrays.get("lamcoef"),
            u_limits=None if limits is None else (float(limits[0]), float(limits[1])),
        )


@dataclass(frozen=True, eq=False)
class BVPSolution:
    """The cubic solution of ``solve_bvp`` for the Pontryagin BVP, in one domain or in arcs.

    Attributes
    ----------
    spline : scipy.interpolate.PPoly
        ``solve_bvp``'s ``sol`` of the scaled variables ``z = y / scale`` (7 per arc), in time
        (one domain) or in the arcs' normalised time ``s ∈ [0, 1]``.
    scale : numpy.ndarray
        ``(7,)`` scale of ``y = (q, qdot, λ1, λ2, c_cop, c_com, c_pow)``.
    tau : numpy.ndarray or None
        ``(k + 1,)`` arc boundaries [s] (``t = τ_j + s (τ_{j+1} − τ_j)`` on arc ``j``), or None.
    problem : J2Problem
        Gives the control law: eq. (12), clipped by (11) with the box.
    horizon : float
        ``T`` [s]; the solution is defined on ``[0, T]``.
    """

    spline: PPoly
    scale: np.ndarray
    tau: np.ndarray | None
    problem: J2Problem
    horizon: float
    kind: ClassVar[str] = "bvp"

    def arc_index(self, t: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self.tau, t, side="right") - 1, 0, self.tau.size - 2)

    def scaled(self, t: np.ndarray, nu: int = 0) -> np.ndarray:
        """``z`` (or its ``nu``-th time derivative) at ``t``, shape ``(7, len(t))``."""
        if self.tau is None:
            return self.spline(t, nu)
        t = np.atleast_1d(np.asarray(t, dtype=float))
        j = self.arc_index(t)
        out = np.empty((7, t.size))
        for a in np.unique(j):
            sel = j == a
            d = self.tau[a + 1] - self.tau[a]
            out[:, sel] = self.spline((t[sel] - self.tau[a]) / d, nu)[7 * a : 7 * a + 7] / d**nu
        return out

    def physical(self, t: np.ndarray) -> np.ndarray:
        """``y`` at ``t`` in physical units, shape ``(7, len(t))``."""
        return self.scaled(t) * self.scale[:, None]

    def control(self, qdot: np.ndarray, lam2: np.ndarray) -> np.ndarray:
        p = self.problem
        u = optimal_torque(p.model, p.gamma, qdot, lam2)
        return np.clip(u, p.model.u_min, p.model.u_max) if p.box else u

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x, u)`` on ``[0, T]``.

        Raises
        ------
        ValueError
            If a time is outside the horizon of the solution.
        """
        T = self.horizon
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        slack = 1e-12 * T
        if tt.size and not (
            np.all(np.isfinite(tt)) and tt.min() >= -slack and tt.max() <= T + slack
        ):
            raise ValueError(f"t must lie in [0, {T:g}] s, the horizon of this solution")
        yy = self.physical(np.clip(tt, 0.0, T))
        return yy[:2].T.copy(), self.control(yy[1], yy[3])

    def to_payload(self) -> tuple[dict, dict[str, np.ndarray]]:
        arrays = {"c": self.spline.c, "x": self.spline.x, "scale": self.scale}
        if self.tau is not None:
            arrays["tau"] = self.tau
        return {
            "kind": self.kind,
            "axis": int(self.spline.axis),
            "horizon": self.horizon,
            "extrapolate": bool(self.spline.extrapolate),
        }, arrays

    @classmethod
    def from_payload(
        cls, meta: dict, arrays: dict[str, np.ndarray], problem: J2Problem
    ) -> BVPSolution:
        from scipy.interpolate import PPoly  # only a BVP result needs it (a heavy import)

        spline = PPoly.construct_fast(arrays["c"], arrays["x"], meta["extrapolate"], meta["axis"])
        return cls(
            spline=spline,
            scale=arrays["scale"],
            tau=arrays.get("tau"),
            problem=problem,
            horizon=float(meta["horizon"]),
        )


_KINDS: dict[str, type] = {c.kind: c for c in (ZeroSolution, PiecewisePolynomial, BVPSolution)}


def interpolant_to_payload(interp: Any) -> tuple[dict | None, dict[str, np.ndarray]]:
    """``(meta, arrays)`` of an interpolant (``(None, {})`` for None).

    Raises
    ------
    TypeError
        If ``interp`` is an arbitrary callable rather than one of this module's classes (it
        cannot be written as numbers).
    """
    if interp is None:
        return None, {}
    if type(interp) not in _KINDS.values():
        raise TypeError(
            f"cannot serialise an interpolant of type {type(interp).__name__}; allowed: "
            + ", ".join(sorted(c.__name__ for c in _KINDS.values()))
        )
    return interp.to_payload()


def interpolant_from_payload(
    meta: dict | None, arrays: dict[str, np.ndarray], problem: J2Problem
) -> Any:
    """Inverse of :func:`interpolant_to_payload`."""
    if meta is None:
        return None
    kind = meta.get("kind")
    if kind not in _KINDS:
        raise ValueError(f"interpolant kind {kind!r} is unknown; allowed: {sorted(_KINDS)}")
    return _KINDS[kind].from_payload(meta, arrays, problem)
