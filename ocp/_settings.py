"""Configured solution methods, kept apart from the problem: direct collocation and the
indirect Pontryagin BVP, and the thresholds of their quality gates."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ocp.model import check_finite

__all__ = ["Collocation", "GateTolerances"]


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
        Run the mesh-refinement gate (one extra warm-started solve on twice the intervals).
    max_refinements : int
        How many times a failing solve is repeated on a mesh with twice the intervals.
    cost_quadrature : {"exact", "collocation"}
        ``"exact"`` integrates the running cost along the polynomial trajectory with 2d Gauss
        points per interval; ``"collocation"`` uses the collocation points only, the textbook
        transcription, which large γ can exploit (kept to demonstrate the quality gates).
    gates : GateTolerances
        Thresholds of the quality gates.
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

    def __post_init__(self) -> None:
        if self.cost_quadrature not in ("exact", "collocation"):
            raise ValueError("cost_quadrature must be 'exact' or 'collocation', got "
                             f"{self.cost_quadrature!r}")
        if self.scheme not in ("radau", "legendre"):
            raise ValueError(f"scheme must be 'radau' or 'legendre', got {self.scheme!r}")
        for name, lo, hi in (("degree", 1, 9), ("intervals", 2, 100_000), ("max_iter", 1, 10**6),
                             ("max_refinements", 0, 10)):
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

    def describe(self) -> str:
        split = "split at qdot=0" if self.phase_split else "no phase split"
        return (f"{self.scheme} d={self.degree} N={self.intervals} T={self.horizon:g}s "
                f"grading={self.grading:g} ({split})")

