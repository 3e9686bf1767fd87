"""Configured solution methods, kept apart from the problem: direct collocation and the
indirect Pontryagin BVP, and the thresholds of their quality gates."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np

from ocp.model import check_finite

__all__ = ["Collocation", "GateTolerances", "PontryaginBVP"]


@dataclass(frozen=True)
class GateTolerances:
    """Thresholds of the quality gates (all relative).

    Attributes
    ----------
    reintegration : float
        Max state error of the re-integrated control at the nodes, over max |x|.
    cost : float
        |J(re-integration) - J(NLP)| / J.
    hamiltonian : float
        max |H(t)| over the max of the running cost (H ≡ 0 on the infinite horizon).
    refinement : float
        |J(2x intervals) - J| / J.
    """

    reintegration: float = 1e-6
    cost: float = 1e-7
    hamiltonian: float = 1e-4
    refinement: float = 1e-7

    def __post_init__(self) -> None:
        for name in ("reintegration", "cost", "hamiltonian", "refinement"):
            v = check_finite(name, getattr(self, name))
            if v <= 0:
                raise ValueError(f"GateTolerances.{name} must be > 0, got {v}")


@dataclass(frozen=True)
class Collocation:
    """A configured direct-collocation method (the discretisation, kept apart from the problem).

    Parameters
    ----------
    scheme : {"radau", "legendre"}
        Collocation points.
    degree : int
        Number of collocation points per interval (1..9).
    intervals : int
        Number of mesh intervals over the horizon.
    horizon : float
        Finite horizon T [s]; the rest of the infinite horizon is the LQR cost-to-go.
    phase_split : bool
        Put a mesh boundary at the first zero crossing of the velocity (free time). Without it the
        mesh is fixed and uniform in each of its two halves of grading (``grading``).
    switch_share : float
        Share of the intervals spent before the switch (phase 1).
    grading : float
        Widest over narrowest interval within a phase; narrow intervals are next to the switch.
    tol : float
        IPOPT tolerance (on the scaled problem, where J(LQR) = 1).
    max_iter : int
        IPOPT iteration limit.
    check_refinement : bool
        Run the mesh-refinement gate: J of the NLP on twice the intervals, by Newton on its
        KKT conditions from this solution (with the box, its active set held), or by a
        warm-started IPOPT solve where Newton is not accepted.
    max_refinements : int
        How many times a failing solve is repeated on a mesh with twice the intervals.
    cost_quadrature : {"exact", "collocation"}
        ``"exact"`` integrates the running cost along the polynomial trajectory with 2d Gauss
        points per interval; ``"collocation"`` uses the collocation points only, the textbook
        transcription, which large γ can exploit (kept to demonstrate the quality gates).
    gates : GateTolerances
        Thresholds of the quality gates.
    newton_fast_path : bool
        Without torque limits, on the two-phase mesh: solve from a start with multipliers
        (a neighbouring solution, or the LQR's near γ = 0) by Newton's method on the NLP's
        KKT conditions, accepted only if it converges quadratically to IPOPT's ``tol`` strictly
        inside every bound with the KKT inertia of a strict local minimum; otherwise IPOPT
        solves from the same start. With torque limits, from a neighbouring solution of the
        same solver: Newton with the active set predicted from it held and corrected, the
        point kept only if it is a KKT point of the box NLP (outward multipliers on the
        held controls) with that inertia; otherwise IPOPT solves.
    cold_interior_point : bool
        Without torque limits, on the two-phase mesh: solve from a start without multipliers
        (the LQR guess) by the primal-dual interior point of :mod:`ocp._ipm` on the KKT system
        of the Newton fast path, finished by the fast path's strict Newton solve and accepted
        under the same tests; otherwise IPOPT solves from the same start. Only with
        ``newton_fast_path`` (without it IPOPT solves every point).
    """

    scheme: Literal["radau", "legendre"] = "radau"
    degree: int = 5
    intervals: int = 50
    horizon: float = 5.0
    phase_split: bool = True
    switch_share: float = 0.35
    grading: float = 300.0
    tol: float = 1e-10
    max_iter: int = 500
    check_refinement: bool = True
    max_refinements: int = 4
    cost_quadrature: Literal["exact", "collocation"] = "exact"
    gates: GateTolerances = field(default_factory=GateTolerances)
    newton_fast_path: bool = True
    cold_interior_point: bool = True

    def __post_init__(self) -> None:
        if self.cost_quadrature not in ("exact", "collocation"):
            raise ValueError(
                f"cost_quadrature must be 'exact' or 'collocation', got {self.cost_quadrature!r}"
            )
        if self.scheme not in ("radau", "legendre"):
            raise ValueError(f"scheme must be 'radau' or 'legendre', got {self.scheme!r}")
        for name, lo, hi in (
            ("degree", 1, 9),
            ("intervals", 2, 100_000),
            ("max_iter", 1, 10**6),
            ("max_refinements", 0, 10),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
        h = check_finite("horizon", self.horizon)
        if h <= 0:
            raise ValueError(f"horizon must be > 0 s, got {h}")
        s = check_finite("switch_share", self.switch_share)
        if not 0 < s < 1:
            raise ValueError(f"switch_share must be in (0, 1), got {s}")
        g = check_finite("grading", self.grading)
        if g < 1:
            raise ValueError(f"grading must be >= 1, got {g}")
        t = check_finite("tol", self.tol)
        if t <= 0:
            raise ValueError(f"tol must be > 0, got {t}")
        if not isinstance(self.gates, GateTolerances):
            raise ValueError("gates must be a GateTolerances")
        for name in ("newton_fast_path", "cold_interior_point"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")

    @classmethod
    def from_settings(cls, settings: Mapping[str, Any]) -> Collocation:
        """The method from a mapping of settings (an experiment config's ``ocp`` section).

        Keys that are not fields of the method (``box``, ``nonlinear``: the problem's, not the
        method's) are ignored; missing ones take their defaults.
        """
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in settings.items() if k in names})

    def describe(self) -> str:
        split = "split at qdot=0" if self.phase_split else "no phase split"
        return (
            f"{self.scheme} d={self.degree} N={self.intervals} T={self.horizon:g}s "
            f"grading={self.grading:g} ({split})"
        )


@dataclass(frozen=True)
class PontryaginBVP:
    """A configured indirect method: the Pontryagin boundary-value problem (10)–(12) solved by
    scipy's ``solve_bvp`` (see :func:`ocp.solve_indirect`).

    Parameters
    ----------
    horizon : float
        Finite horizon ``T`` [s]; the tail is the J1 cost-to-go ``x(T)ᵀ P x(T)``.
    tol : float
        Relative residual tolerance of ``solve_bvp`` (and of its boundary conditions), in
        ``(0, 1)``; the gate tolerances are multiples of it.
    max_nodes : int
        Largest mesh ``solve_bvp`` may build in the final stage (``>= 10``).
    gauss_points : int
        Gauss–Legendre points per mesh interval of the quadrature returned in ``quad_*``.
    dense_points : int
        Evaluation points per mesh interval of the dense grid (peaks, gates, comparisons).
    residual_factor, hamiltonian_factor, cost_factor : float
        Gate tolerances as multiples of ``tol``. The residual re-evaluated at Gauss points
        differs from solve_bvp's Lobatto estimate by a small factor; H and the cost identity
        are conserved quantities whose numerical drift is far below these (≈ 1e-11 and 3e-12
        at tol = 1e-8).
    horizon_tol : float
        Largest admissible bound on the cost-to-go neglected by the terminal cost, relative
        to J.
    step_tol, step_max_nodes : float, int
        Tolerance and node limit of stage 2 and of the continuation steps: a guess outside
        the Newton basin then fails in a fraction of a second instead of refining up to
        ``max_nodes``.
    gamma_ref, start_step, max_step : float
        The γ-continuation steps are uniform in ``w = log(1 + γ/gamma_ref)``: first and
        largest step in ``w``.
    min_gap : float
        Smallest node spacing of a constructed mesh, relative to its length.
    """

    horizon: float = 5.0
    tol: float = 1e-8
    max_nodes: int = 100_000
    gauss_points: int = 5
    dense_points: int = 16
    residual_factor: float = 10.0
    hamiltonian_factor: float = 1e3
    cost_factor: float = 1e2
    horizon_tol: float = 1e-6
    step_tol: float = 1e-6
    step_max_nodes: int = 4_000
    gamma_ref: float = 10.0
    start_step: float = math.log(1.5)
    max_step: float = math.log(2.0)
    min_gap: float = 1e-5

    def __post_init__(self) -> None:
        T = check_finite("horizon", self.horizon)
        if T <= 0:
            raise ValueError(f"horizon must be > 0 [s], got {T}")
        tol = check_finite("tol", self.tol)
        if not 0.0 < tol < 1.0:
            raise ValueError(f"tol must be in (0, 1), got {tol}")
        for name, lo in (
            ("max_nodes", 10),
            ("gauss_points", 1),
            ("dense_points", 2),
            ("step_max_nodes", 10),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer):
                raise ValueError(f"{name} must be an integer, got {v!r}")
            if v < lo:
                raise ValueError(f"{name} must be >= {lo}, got {v}")
            object.__setattr__(self, name, int(v))
        for name in (
            "residual_factor",
            "hamiltonian_factor",
            "cost_factor",
            "horizon_tol",
            "step_tol",
            "gamma_ref",
            "start_step",
            "max_step",
            "min_gap",
        ):
            v = check_finite(name, getattr(self, name))
            if v <= 0:
                raise ValueError(f"{name} must be > 0, got {v}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "horizon", T)
        object.__setattr__(self, "tol", tol)
