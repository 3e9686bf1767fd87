"""The exact similarity of the linear, unconstrained J2 problem.

With the linear dynamics (3) and no torque limits, ``x -> r x``, ``u -> r u`` maps solutions
from ``x(0) = (0, qdot0)`` onto solutions from ``(0, r qdot0)``: the dynamics and the collocation
equations are linear and homogeneous, the terms ``x_cop²`` and ``δ x_com²`` of (8) scale as
``r²`` and the power term ``γ (qdot u)²`` as ``r⁴``. Hence

    J(γ, r qdot0, δ) = r² J(γ r², qdot0, δ),   x(t; γ, r qdot0) = r x(t; γ r², qdot0),

for any real ``r ≠ 0`` (``r < 0`` is the mirror symmetry ``qdot0 -> -qdot0``). The transcribed
NLP obeys the same map exactly (its cost scale ``1 / J1(qdot0)`` scales as ``1 / r²``), so a
result derived here is the NLP's own answer, and every quality gate — all relative — keeps
its value. With the box (11) or the ``sin q`` dynamics (1) the map does not hold.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import replace

from ocp._interpolants import PiecewisePolynomial
from ocp.result import CostTerms, DirectWarmStart, J2Problem, OCPResult, SolveStats

__all__ = [
    "reference_gamma",
    "reference_impact",
    "scale_result",
    "similarity_applies",
    "similarity_targets",
]

#: relative mismatch allowed between ``γ r²`` and the reference's γ: a few roundings of the
#: products that compute it
_GAMMA_RTOL = 1e-12


def similarity_applies(problem: J2Problem) -> bool:
    """Whether ``problem`` can be obtained from another impact by the similarity map."""
    return not problem.box and not problem.nonlinear and problem.qdot0 != 0.0


def reference_gamma(gamma: float, qdot0: float, qdot_ref: float) -> float:
    """The γ of the problem at ``qdot_ref`` that maps onto ``(gamma, qdot0)``: ``γ r²`` with
    ``r = qdot0 / qdot_ref``."""
    r = qdot0 / qdot_ref
    return gamma * r * r


def reference_impact(qdot0s: Iterable[float]) -> float:
    """The impact a similarity chain solves at: the ``qdot0`` of largest magnitude (the
    positive one of a pair), so that every reference γ is at most the largest γ mapped."""
    return max(qdot0s, key=lambda v: (abs(v), v))


#: reference γ closer than this (relative) are one: ``γ r²`` of the same class computed from
#: different ``(γ, qdot0)`` differ by a few roundings (~1e-16), and scale_result accepts 1e-12
_MERGE_RTOL = 1e-13


def similarity_targets(
    cases: Iterable[tuple[float, float]], qdot_ref: float
) -> tuple[tuple[float, tuple[tuple[float, float], ...]], ...]:
    """The solves of a similarity chain at ``qdot_ref``: ``(γ_ref, ((γ, qdot0), ...))`` in
    increasing ``γ_ref``, each case ``(γ, qdot0)`` under the reference γ it maps onto.

    Reference γ that differ only by rounding (e.g. ``10 (0.3/0.9)²`` and ``90 (0.1/0.9)²``)
    are one solve; its γ is that of its case at ``qdot_ref`` if it has one (so the reference
    is that case itself), else the smallest of the group.
    """
    by_ref: dict[float, list[tuple[float, float]]] = {}
    for g, v in cases:
        by_ref.setdefault(reference_gamma(g, v, qdot_ref), []).append((g, v))
    groups: list[list[float]] = []
    for g in sorted(by_ref):
        if groups and g - groups[-1][0] <= _MERGE_RTOL * abs(g):
            groups[-1].append(g)
        else:
            groups.append([g])
    targets = []
    for keys in groups:
        members = tuple(c for k in keys for c in by_ref[k])
        own = [g for g, v in members if v == qdot_ref]
        targets.append((own[0] if own else keys[0], members))
    return tuple(targets)


def scale_result(ref: OCPResult, problem: J2Problem, *, source: str = "") -> OCPResult:
    """The result of ``problem`` obtained exactly from the result ``ref`` of a similar problem.

    Parameters
    ----------
    ref : OCPResult
        A direct-collocation result of the same model and δ, without box or ``sin q``, at the
        impact ``qdot_ref`` and with ``γ_ref = γ r²`` (``r = problem.qdot0 / qdot_ref``).
    problem : J2Problem
        The problem to answer.
    source : str
        Names the reference in the message (e.g. its case id).

    Returns
    -------
    OCPResult
        Every array, cost term, peak, gate, the interpolant and the warm start mapped by
        ``x -> r x``; the status is the reference's, the message says where it comes from.
        ``stats`` are those of the reference with zero iterations and solve time (no solver
        ran) and the time of the mapping as ``check_time_s``.

    Raises
    ------
    ValueError
        If the map does not hold between the two problems, or ``ref`` is not a direct
        collocation result with a trajectory.
    """
    t0 = time.perf_counter()
    p0 = ref.problem
    if not (similarity_applies(problem) and similarity_applies(p0)):
        raise ValueError(
            "the similarity map holds only for the linear model without box constraints and "
            f"qdot0 != 0; got box={problem.box}, nonlinear={problem.nonlinear}, "
            f"qdot0={problem.qdot0:g} (reference box={p0.box}, nonlinear={p0.nonlinear}, "
            f"qdot0={p0.qdot0:g})"
        )
    if problem.model != p0.model or problem.delta != p0.delta:
        raise ValueError(
            "the reference must have the same model and delta: got delta "
            f"{p0.delta:g} for {problem.delta:g}, or a different model"
        )
    r = problem.qdot0 / p0.qdot0
    g_ref = problem.gamma * r * r
    if abs(g_ref - p0.gamma) > _GAMMA_RTOL * max(abs(g_ref), abs(p0.gamma), 1e-300):
        raise ValueError(
            f"the reference has gamma = {p0.gamma!r}, the similarity needs gamma * r^2 = "
            f"{g_ref!r} (r = {r!r})"
        )
    interp = ref.interpolant
    if not isinstance(interp, PiecewisePolynomial) or ref.method != "direct":
        raise ValueError(
            "scale_result maps direct-collocation results with a trajectory; got method "
            f"{ref.method!r} with interpolant {type(interp).__name__}"
        )
    r2 = r * r
    ct = ref.cost_terms
    w = ref.warm
    warm = None
    if isinstance(w, DirectWarmStart):
        # z = (X, V, ts): states and controls scale with r, the switch time does not; every
        # equality constraint (collocation, continuity) scales with r, so its multiplier as
        # 1/r, and so do the bound multipliers of X and V (that of ts is unchanged)
        n = w.z.size - 1
        z = w.z.copy()
        z[:n] *= r
        lam_x = w.lam_x.copy()
        lam_x[:n] /= r
        warm = replace(w, z=z, lam_g=w.lam_g / r, lam_x=lam_x, scale=w.scale / r2)
    interp = replace(
        interp,
        xcoef=interp.xcoef * r,
        ucoef=interp.ucoef * r,
        lamcoef=None if interp.lamcoef is None else interp.lamcoef * r,
    )
    where = f" {source}" if source else ""
    note = (
        f"; obtained by similarity from{where} (gamma = {p0.gamma:.17g}, qdot0 = "
        f"{p0.qdot0:.17g}): x -> {r:.17g} x"
    )
    st: SolveStats = ref.stats
    stats = replace(
        st,
        iterations=0,
        build_time_s=0.0,
        solve_time_s=0.0,
        check_time_s=0.0,
    )
    out = replace(
        ref,
        problem=problem,
        message=ref.message + note,
        x=ref.x * r,
        u=ref.u * r,
        costates=ref.costates * r,
        x_cop=ref.x_cop * r,
        cost=ref.cost * r2,
        cost_terms=CostTerms(ct.cop * r2, ct.com * r2, ct.power * r2),
        peak_torque=ref.peak_torque * abs(r),
        peak_power=ref.peak_power * r2,
        quad_t=ref.quad_t.copy(),
        quad_w=ref.quad_w.copy(),
        t=ref.t.copy(),
        quad_x=ref.quad_x * r,
        quad_u=ref.quad_u * r,
        interpolant=interp,
        warm=warm,
        stats=stats,
    )
    return replace(out, stats=replace(stats, check_time_s=time.perf_counter() - t0))
