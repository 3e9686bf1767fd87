"""Indirect (Pontryagin) solution of J2, the independent cross-check of the direct solver.

The necessary conditions of the J2 problem (paper section II-B, eqs. 8–12) form a two-point
boundary-value problem in the state ``x = (q, qdot)`` and the costate ``λ = (λ1, λ2)``:

* dynamics ``q' = qdot``, ``qdot' = (mgl·g(q) − u)/I`` with ``g(q) = q`` (eq. 3) or ``sin q``
  (eq. 1, ``problem.nonlinear``);
* running cost ``L = (u/mg)² + δ (l q)² + γ (qdot u/mg)²`` and Hamiltonian
  ``H = L + λ1 q' + λ2 qdot'`` (eq. 9);
* costates ``−λ1' = ∂H/∂q = 2δl²q + λ2 mgl g'(q)/I``,
  ``−λ2' = ∂H/∂qdot = 2γ qdot u²/(mg)² + λ1`` (eq. 10);
* control ``u* = λ2 (mg)² / (2I(1 + γ qdot²))`` (eq. 12), clipped to ``[−mg d2, mg d1]`` when
  ``problem.box`` (eq. 11). ``H`` is a convex quadratic in ``u`` (coefficient
  ``(1 + γ qdot²)/(mg)² > 0``), so clipping the unconstrained minimiser *is* the constrained
  minimiser: the clip is exact, not an approximation.

The infinite horizon of (8) is replaced by a finite horizon ``T`` plus the J1 (LQR) cost-to-go
``x(T)ᵀ P x(T)`` as terminal cost, which gives the transversality condition
``λ(T) = 2 P x(T)``. For γ = 0 (linear model, box inactive at the end) this is exact; for
γ > 0 the neglected part of the cost-to-go is bounded by the ``horizon`` gate. The three cost
terms are integrated as three extra states of the BVP, so the cost comes from the same
collocation, under the same residual control, as the trajectory.

The BVP is solved by :func:`scipy.integrate.solve_bvp` (4th-order Lobatto IIIA collocation with
residual control and mesh refinement) with analytic Jacobians, in three stages:

1. a guess: the seed, or the J1 closed loop followed by a continuation in γ (secant predictor,
   adaptive geometric steps — solve_bvp's Newton basin in γ is only a ratio of ~1.2 wide);
2. a converged solve at a loose tolerance on a fresh mesh (solve_bvp never removes nodes, so
   re-using adapted meshes along a continuation would ratchet them up);
3. a polish at ``tol``. If a torque limit is active, the polish is a multi-arc BVP split at
   the switching times (unknown parameters): with the clip inside one domain, Newton cycles on
   the kink of the right-hand side and the mesh refinement diverges.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from ocp._bvp_gates import package
from ocp._bvp_guess import dense_grid, seed_guess
from ocp._bvp_solve import ArcSolution, Chain, Solved, continuation, solve_arcs
from ocp._pontryagin import Pontryagin, lqr_scale, rescale
from ocp._settings import PontryaginBVP
from ocp.model import check_finite
from ocp.result import J2Problem, OCPResult, SolveStatus, empty_result

__all__ = ["CrossCheck", "IndirectSolver", "PontryaginBVP", "cross_check", "solve_indirect"]


def _method(problem, seed, method, **given) -> PontryaginBVP:
    """The method with the explicitly given settings applied (validated there)."""
    if not isinstance(problem, J2Problem):
        raise ValueError(f"problem must be a J2Problem, got {type(problem).__name__}")
    if seed is not None and not isinstance(seed, OCPResult):
        raise ValueError(f"seed must be an OCPResult or None, got {type(seed).__name__}")
    if method is None:
        method = PontryaginBVP()
    elif not isinstance(method, PontryaginBVP):
        raise ValueError(f"method must be a PontryaginBVP, got {type(method).__name__}")
    given = {k: v for k, v in given.items() if v is not None}
    return replace(method, **given) if given else method


def solve_indirect(
    problem: J2Problem,
    *,
    horizon: float | None = None,
    seed: OCPResult | None = None,
    tol: float | None = None,
    max_nodes: int | None = None,
    method: PontryaginBVP | None = None,
) -> OCPResult:
    """Solve J2 (eq. 8) through Pontryagin's conditions (eqs. 9–12) with ``solve_bvp``.

    Parameters
    ----------
    problem : J2Problem
        The problem (γ, δ, qdot0, box, nonlinear, model).
    horizon : float, optional
        Finite horizon ``T`` [s]; the tail is the J1 cost-to-go ``x(T)ᵀ P x(T)``
        (default: ``method.horizon``, 5 s).
    seed : OCPResult, optional
        Initial guess, e.g. a direct solution: its ``t``, ``x`` and ``costates`` (convention
        ``H = L + λᵀ f``) are interpolated onto a fresh mesh (continued by the J1 closed loop
        past the seed's horizon; ``λ = 2 P x`` if it has no finite costates). If solve_bvp
        does not converge from it and it solves the same problem at another γ, the solution
        is continued in γ from the seed's γ; otherwise (or if that fails) the unseeded path
        is taken. The message says which.
        Without a seed: the J1 closed loop with ``λ = 2 P x``, continued in γ from 0.
    tol : float, optional
        Relative residual tolerance of ``solve_bvp`` (and its boundary-condition tolerance),
        in ``(0, 1)``; the gate tolerances are multiples of it (default: ``method.tol``, 1e-8).
    max_nodes : int, optional
        Largest mesh ``solve_bvp`` may build in the final stage (default:
        ``method.max_nodes``, 100 000).
    method : PontryaginBVP, optional
        All the settings of the method; ``horizon``, ``tol`` and ``max_nodes``, when given,
        replace its values.

    Returns
    -------
    OCPResult
        ``method = "indirect"``. ``status`` is ``OPTIMAL`` iff ``solve_bvp`` converged and every
        gate passed; ``INACCURATE`` if it converged but a gate failed (the message names it);
        ``NOT_CONVERGED`` with ``solve_bvp``'s message if it did not; ``UNRECOVERABLE`` (no
        trajectory) when the box is imposed and ``qdot0`` is outside the capture bound.

        ``t`` is the final mesh (for an active box: the arcs' meshes joined at the switching
        times, listed in ``stats.mesh``); ``x``, ``u``, ``costates``, ``x_cop`` are at its
        nodes. ``quad_t``/``quad_w`` are a composite 5-point Gauss–Legendre rule on it.
        ``peak_torque``/``peak_power`` are maxima of ``|u|``/``|qdot u|`` on a grid of 16 points
        per mesh interval. ``t_switch`` is the first zero of ``qdot`` (root of the dense
        solution), NaN if ``qdot`` never changes sign. ``cost = ∫L dt + x(T)ᵀPx(T)``;
        ``cost_terms`` adds to each integral its share of the terminal cost as the J1 closed
        loop would spend it: ``x(T)ᵀ P_cop x(T)`` to ``cop``, ``x(T)ᵀ P_com x(T)`` to ``com``
        (Lyapunov equations, ``P_cop + P_com = P``), nothing to ``power``.
        ``stats.continuation_steps`` is the number of γ-continuation steps. The interpolant
        evaluates the cubic solution on ``[0, T]`` and raises ``ValueError`` outside it.

    Raises
    ------
    ValueError
        If ``horizon`` is not a positive finite number, ``tol`` not in ``(0, 1)``,
        ``max_nodes`` not an integer ``>= 10``, ``problem`` not a J2Problem, or ``seed`` not an
        OCPResult with a finite trajectory, or ``method`` not a PontryaginBVP.

    Notes
    -----
    Gates (all must pass for ``OPTIMAL``):

    ``residual``
        Max over the mesh intervals of the RMS relative residual ``(z' − f(z))/(1 + |f|)`` of
        the returned cubic, re-evaluated at Gauss points with the clipped control (eq. 11) —
        so it also catches a wrong arc structure; tolerance ``10 tol``.
    ``boundary``
        Largest scaled residual of the boundary conditions; tolerance ``tol``.
    ``hamiltonian``
        ``max_t |H(t)| / max_t L(t)``: the problem is autonomous, so ``H`` is constant, and for
        the infinite horizon it is 0; a horizon too short shows here too; tolerance ``1e3 tol``.
    ``cost_identity``
        Linear model, no active limit: along an extremal ``d(λᵀx)/dt = −2L − 2γ(qdot u/mg)²``,
        hence ``J + J_pow = λ(0)ᵀ x0 / 2``, an independent check of the integrated cost;
        tolerance ``1e2 tol`` relative to ``J``.
    ``arc_structure``
        Active box only: largest violation of (11) by the arc modes (``u_free`` outside the
        box on a free arc, or inside it on a saturated arc), relative to ``mg d1``;
        tolerance ``1e2 tol``.
    ``horizon``
        The true J2 cost-to-go from ``x(T)`` lies between the J1 value ``x(T)ᵀPx(T)`` (J2's
        integrand dominates J1's) and the J2 cost of the J1 policy; their gap
        ``γ ∫ (qdot u/mg)² dt`` along the J1 closed loop from ``x(T)``, relative to ``J``,
        must be ``<= 1e-6``. With the box, that loop must also stay inside the limits (the
        terminal cost is otherwise not the constrained J1 cost-to-go). For the nonlinear model
        the J1 tail is that of the linearisation.

    Examples
    --------
    >>> from ocp.result import J2Problem
    >>> res = solve_indirect(J2Problem(gamma=0.0, qdot0=0.5))
    >>> res.ok, abs(res.cost / res.problem.model.lqr().cost(0.5) - 1) < 1e-8
    (True, True)
    """
    method = _method(problem, seed, method, horizon=horizon, tol=tol, max_nodes=max_nodes)
    T, tol, max_nodes = method.horizon, method.tol, method.max_nodes
    ok, why = problem.recoverable()
    if not ok:
        return _empty(problem, SolveStatus.UNRECOVERABLE, why, horizon=T)

    t_build = time.perf_counter()
    P = problem.model.lqr(problem.delta).P
    plant = Pontryagin(
        problem=problem, P=P, scale=lqr_scale(problem, P), gamma=problem.gamma, method=method
    )
    note = ""
    guess = None
    if seed is not None:
        *guess, note = seed_guess(plant, seed, T)
    build_time = time.perf_counter() - t_build

    t_solve = time.perf_counter()
    chain = Chain()
    step = None
    start = None
    if guess is not None:  # stage 2 from the seed
        step_nodes = min(max_nodes, method.step_max_nodes)
        sol, p1 = chain.run(plant, *guess, max(tol, method.step_tol), step_nodes)
        if sol.status == 0:
            step = Solved(sol, p1.scale)
        else:
            note += f"solve_bvp did not converge from the seed ({sol.message}); "
            sp = seed.problem
            if sp.gamma != problem.gamma and replace(sp, gamma=problem.gamma) == problem:
                # the same problem at another γ: solve it there, then continue in γ
                own = replace(plant, gamma=sp.gamma)
                t_s, y_s, _ = seed_guess(own, seed, T)
                sol, own = chain.run(own, t_s, y_s, method.step_tol, step_nodes)
                if sol.status == 0:
                    start = (sp.gamma, Solved(sol, own.scale))
            note += (
                "continued in γ from the seed's γ instead. "
                if start is not None
                else "continued in γ from J1 instead. "
            )
    warm_started = step is not None or start is not None
    if step is None:
        step, why = continuation(plant, T, chain, max_nodes, start)
        if step is None:
            return _empty(
                problem,
                SolveStatus.NOT_CONVERGED,
                note + why,
                **_stats(chain, build_time, t_solve, T, warm_started, why, None),
            )

    # stage 3: polish at tol, in arcs if a limit is active
    plant = replace(plant, scale=rescale(step.y, plant.scale))
    sol = solve_arcs(plant, step, T, tol, max_nodes, chain) if problem.box else None
    if sol is not None and sol.status != 0:
        note += (
            f"multi-arc polish did not converge ({sol.message}); "
            "single-domain polish with the clipped control instead. "
        )
        sol = None
    if sol is None:
        sol, plant = chain.run(plant, step.t, step.y, tol, max_nodes)
    stats = _stats(
        chain,
        build_time,
        t_solve,
        T,
        warm_started,
        f"solve_bvp status {sol.status}: {sol.message}",
        sol,
    )
    if sol.status != 0:
        return _empty(
            problem, SolveStatus.NOT_CONVERGED, f"{note}solve_bvp: {sol.message}", **stats
        )
    return package(plant, sol, T, stats, note)


def _stats(chain: Chain, build_time, t_solve, T, warm_started, status, sol) -> dict:
    nodes = 0 if sol is None else sol.x.size
    mesh = f"solve_bvp adaptive mesh, {nodes} nodes"
    if isinstance(sol, ArcSolution):
        names = {0: "free", 1: "u=mg*d1", -1: "u=-mg*d2"}
        mesh += (
            f", {sol.arcs.k} arcs ("
            + ", ".join(names[m] for m in sol.arcs.modes)
            + "; switching at t = "
            + ", ".join(f"{x:.9g}" for x in sol.tau[1:-1])
            + " s)"
        )
    return dict(
        iterations=chain.iterations,
        build_time_s=build_time,
        solve_time_s=time.perf_counter() - t_solve,
        solver_status=status,
        mesh=mesh,
        n_intervals=max(nodes - 1, 0),
        degree=3,
        scheme="lobatto-iiia (scipy solve_bvp)",
        horizon=T,
        warm_started=warm_started,
        continuation_steps=max(len(chain.gammas) - 1, 0),
    )


def _empty(problem: J2Problem, status: SolveStatus, message: str, **stats) -> OCPResult:
    return replace(empty_result(problem, status, message, **stats), method="indirect")


class IndirectSolver:
    """J2 through Pontryagin's conditions, with the solver interface of :class:`DirectSolver`.

    Parameters
    ----------
    method : PontryaginBVP, optional
        The settings (defaults of :class:`PontryaginBVP`).

    Examples
    --------
    >>> from ocp.result import J2Problem
    >>> IndirectSolver().solve(J2Problem(gamma=0.0, qdot0=0.5)).status.value
    'optimal'
    """

    def __init__(self, method: PontryaginBVP | None = None):
        self.method = method if method is not None else PontryaginBVP()
        if not isinstance(self.method, PontryaginBVP):
            raise ValueError(f"method must be a PontryaginBVP, got {type(self.method).__name__}")

    def solve(self, problem: J2Problem, *, warm_start: OCPResult | None = None) -> OCPResult:
        """:func:`solve_indirect` of ``problem`` seeded by ``warm_start`` (any solution)."""
        return solve_indirect(problem, seed=warm_start, method=self.method)


# --------------------------------------------------------------------------------------------
# direct vs indirect
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CrossCheck:
    """Comparison of a direct solution with the indirect one seeded from it.

    Attributes
    ----------
    indirect : OCPResult
        The indirect solution.
    cost_rel_diff : float
        ``|J_d − J_i| / |J_i|``.
    control_max_diff : float
        ``max_t |u_d(t) − u_i(t)|`` on a dense grid, divided by ``max_t |u_i(t)|``.
    state_max_diff : float
        ``max_t |x_d(t) − x_i(t)|`` on the same grid, per component divided by that
        component's peak ``|x_i|``; the larger of the two.
    agree : bool
        ``cost_rel_diff <= cost_tol`` and ``control_max_diff <= control_tol`` and
        ``indirect.ok``.
    message : str
        The verdict with the numbers, and why if they do not agree.
    """

    indirect: OCPResult
    cost_rel_diff: float
    control_max_diff: float
    state_max_diff: float
    agree: bool
    message: str


def cross_check(
    direct: OCPResult, *, cost_tol: float = 1e-6, control_tol: float = 1e-3, **kw
) -> CrossCheck:
    """Solve the indirect problem seeded from ``direct`` (same horizon) and compare.

    Parameters
    ----------
    direct : OCPResult
        A direct (collocation) solution: its problem, horizon, trajectory and costates are
        used; its interpolant is evaluated on the comparison grid.
    cost_tol, control_tol : float
        Agreement thresholds on ``cost_rel_diff`` and ``control_max_diff`` (> 0).
    **kw
        ``tol``, ``max_nodes`` and ``method`` for :func:`solve_indirect`; the horizon and the
        seed come from ``direct``.

    Returns
    -------
    CrossCheck
        ``agree`` is False, not an exception, when the indirect solve does not converge or
        ``direct`` has no trajectory (then the indirect problem is solved unseeded on the
        default horizon and the differences are NaN); ``message`` says why.

    Raises
    ------
    ValueError
        If ``direct`` is not an OCPResult, a tolerance is not a positive finite number, or a
        keyword other than ``tol``/``max_nodes`` is passed.
    """
    if not isinstance(direct, OCPResult):
        raise ValueError(f"direct must be an OCPResult, got {type(direct).__name__}")
    for name, val in (("cost_tol", cost_tol), ("control_tol", control_tol)):
        if check_finite(name, val) <= 0:
            raise ValueError(f"{name} must be > 0, got {val}")
    bad = set(kw) - {"tol", "max_nodes", "method"}
    if bad:
        raise ValueError(
            f"unexpected keyword(s) {sorted(bad)}: cross_check takes the horizon and the seed "
            "from the direct result; allowed: ['max_nodes', 'method', 'tol']"
        )

    def failed(ind: OCPResult, why: str) -> CrossCheck:
        # Nothing to compare: the differences are NaN, never a number that looks like one.
        return CrossCheck(ind, math.nan, math.nan, math.nan, False, why)

    if direct.t.size < 2 or direct.interpolant is None:
        ind = solve_indirect(direct.problem, **kw)
        return failed(
            ind,
            f"direct result has no trajectory (status {direct.status.value}); "
            f"indirect status {ind.status.value}: {ind.message}",
        )
    ind = solve_indirect(direct.problem, horizon=direct.horizon, seed=direct, **kw)
    if ind.interpolant is None:
        return failed(ind, f"indirect solve did not converge ({ind.status.value}): {ind.message}")
    T = ind.horizon
    n_dense = (kw.get("method") or PontryaginBVP()).dense_points
    tt = np.union1d(dense_grid(ind.t, n_dense), direct.t[(direct.t >= 0.0) & (direct.t <= T)])
    xi, ui = ind(tt)
    xd, ud = direct(tt)
    xd = np.asarray(xd, dtype=float).reshape(-1, 2)
    ud = np.asarray(ud, dtype=float).ravel()
    cost_rel = abs(direct.cost - ind.cost) / abs(ind.cost) if ind.cost else abs(direct.cost)
    u_peak = float(np.max(np.abs(ui))) or 1.0
    ctrl = float(np.max(np.abs(ud - ui))) / u_peak
    x_peak = np.max(np.abs(xi), axis=0)
    x_peak[x_peak == 0] = 1.0
    state = float(np.max(np.max(np.abs(xd - xi), axis=0) / x_peak))
    agree = bool(ind.ok and cost_rel <= cost_tol and ctrl <= control_tol)
    reasons = []
    if not ind.ok:
        reasons.append(f"indirect status {ind.status.value}: {ind.message}")
    if not cost_rel <= cost_tol:
        reasons.append(f"cost differs by {cost_rel:.3g} > {cost_tol:g}")
    if not ctrl <= control_tol:
        reasons.append(f"control differs by {ctrl:.3g} > {control_tol:g}")
    message = (
        f"direct and indirect {'agree' if agree else 'DISAGREE'}: cost rel. diff "
        f"{cost_rel:.3g}, control max diff {ctrl:.3g} (of peak |u|), state max diff "
        f"{state:.3g}" + (" — " + "; ".join(reasons) if reasons else "")
    )
    return CrossCheck(ind, float(cost_rel), ctrl, state, agree, message)
