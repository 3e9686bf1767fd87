"""The box-constrained NLP with its active set fixed: Newton's method on the KKT system.

With the torque limits (11) the collocation NLP has inequality bounds on the controls ``V``.
Once it is known which controls sit on a limit (the active set), the optimum is the solution of
the equality-constrained NLP in which those controls are held on their limit: its KKT system
is square and Newton's method converges quadratically from a good start (the interpolated
solution of a neighbouring mesh, the interior-point solution of the same mesh, or a
neighbouring problem's solution, its active set then corrected by a primal-dual update). The steps
are those of the transcription's :class:`~ocp._transcription.KKTNewton` (sparse LDLᵀ, its
pivots the inertia) with the held controls' rows and columns replaced by the identity
(:meth:`~ocp._transcription.KKTNewton.hold`). A point found this way is a KKT point of the box
NLP only if every bound that is not held is satisfied strictly and the multiplier of every held
control pushes outward (``∂L/∂v < 0`` on the upper limit, ``> 0`` on the lower); it is a strict
local minimum of the NLP with the active set held if the KKT matrix there has the inertia of
one. :func:`solve_fixed` checks all three.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ocp._interpolants import PiecewisePolynomial, optimal_torque
from ocp._transcription import KKTNewton
from ocp.result import DirectWarmStart, J2Problem, OCPResult, SolveStats

__all__ = [
    "BoxIterate",
    "FixedSetSolution",
    "box_free_torque",
    "box_free_torque_scalar",
    "corrected_active_set",
    "solve_active_set",
    "solve_fixed",
    "strict_minimum",
]


@dataclass(frozen=True, eq=False)
class BoxIterate:
    """A solution on an intermediate mesh of the box path: what placing the next switch edges
    and starting the next Newton solve need (the problem, the interpolant with its costates,
    the switching time, the warm start and the stats so far), without the quality gates and
    the rest of an :class:`OCPResult`. Never returned to a caller.
    """

    problem: J2Problem
    interpolant: PiecewisePolynomial
    t_switch: float
    warm: DirectWarmStart
    stats: SolveStats

    def __call__(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        return self.interpolant(np.atleast_1d(np.asarray(t, dtype=float)))


def box_free_torque(res: OCPResult | BoxIterate, t: np.ndarray) -> np.ndarray:
    """The unconstrained minimiser of H (eq. 12) along a collocation solution, at times ``t``
    [N·m]: smooth across a saturation switch (the costates are), unlike u* itself."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    x, _ = res.interpolant.raw(t)
    lam2 = res.interpolant.costate(t)[:, 1]
    return optimal_torque(res.problem.model, res.problem.gamma, x[:, 1], lam2)


def box_free_torque_scalar(res: OCPResult | BoxIterate) -> Callable[[float], float]:
    """:func:`box_free_torque` at one time, for a scalar root finder: the same floating-point
    operations in the same order on Python floats (bit for bit the same values), without
    the cost of a numpy call per evaluation."""
    ip = res.interpolant
    edges = ip.edges.tolist()
    qd, lam2 = ip.xcoef[:, :, 1].tolist(), ip.lamcoef[:, :, 1].tolist()
    last = len(qd) - 1
    c = res.problem.model.mg**2 / (2.0 * res.problem.model.I)
    gamma = res.problem.gamma

    def horner(coef: list[float], tau: float) -> float:
        out = coef[0]
        for a in coef[1:]:
            out = out * tau + a
        return out

    def u_free(t: float) -> float:
        k = min(max(bisect.bisect_right(edges, t) - 1, 0), last)
        tau = (t - edges[k]) / (edges[k + 1] - edges[k])
        v = horner(qd[k], tau)
        return c * horner(lam2[k], tau) / (1.0 + gamma * v**2)

    return u_free


@dataclass(frozen=True)
class FixedSetSolution:
    """The outcome of :func:`solve_fixed` or :func:`solve_active_set`.

    Attributes
    ----------
    ok : bool
        Converged to a KKT point of the box NLP: the residuals within ``tol``, every variable
        that is not held strictly inside its bounds, every held limit's multiplier outward.
    converged : bool
        Newton converged (whether or not the point passed the other two tests).
    message : str
        How it converged, or why it was rejected.
    z, lam_g, lam_x : numpy.ndarray
        The point, the multipliers of the constraints and those of the bounds (CasADi's sign
        convention: ``lam_x < 0`` on an active lower bound, ``> 0`` on an upper one; zero on
        the free variables).
    on_lower, on_upper : numpy.ndarray
        The active set held (masks over the variables).
    f : float
        The NLP's (scaled) cost at ``z``.
    steps : int
        Newton steps taken.
    """

    ok: bool
    converged: bool
    message: str
    z: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    on_lower: np.ndarray
    on_upper: np.ndarray
    f: float
    steps: int


def solve_fixed(
    newton: KKTNewton,
    z: np.ndarray,
    lam: np.ndarray,
    p: np.ndarray,
    lbx: np.ndarray,
    ubx: np.ndarray,
    on_lower: np.ndarray,
    on_upper: np.ndarray,
    *,
    tol: float,
    max_steps: int,
    sign_tol: float = 0.0,
    inertia: bool = True,
    stall: int | None = None,
) -> FixedSetSolution:
    """Newton's method on the KKT system with the active set held on its bounds.

    Parameters
    ----------
    newton : KKTNewton
        The KKT system of the transcription's structure.
    z, lam : numpy.ndarray
        Start (``z`` is projected on the bounds, the active variables put on theirs).
    p : numpy.ndarray
        The NLP's full parameter vector (:meth:`Transcription.nlp_params`).
    lbx, ubx : numpy.ndarray
        The NLP's bounds; variables with ``lbx == ubx`` are held as well.
    on_lower, on_upper : numpy.ndarray
        Boolean masks of the variables held on their lower / upper bound (the active set).
    tol : float
        Convergence: ``max |∂L/∂z|`` over the variables that are not held and ``max |g|``
        both ``<= tol`` (IPOPT's ``tol``; IPOPT tests the same residuals, unscaled with this
        NLP's options).
    max_steps : int
        Newton steps allowed.
    sign_tol : float
        A multiplier of an active variable may have the wrong sign by at most this much (a
        multiplier that small is zero to the accuracy of the solve).
    inertia : bool
        Also require the inertia of a strict local minimum (:func:`strict_minimum`); without
        it a point that passes the first-order tests is ``ok`` (for a point that is not
        returned as a solution, or is tested by the caller once it is).
    stall : int, optional
        Give up after this many consecutive steps that each cut the residual by less than
        half (outside Newton's region of fast convergence; from a far start).

    Returns
    -------
    FixedSetSolution
        ``ok`` only if it converged, every free variable is strictly inside its bounds and
        the multiplier of every active variable pushes outward (and, with ``inertia``, the
        point passes :func:`strict_minimum`); the message says which test failed otherwise.

    Raises
    ------
    ValueError
        If a variable is held on both of its bounds.
    """
    on_lower, on_upper = np.asarray(on_lower, bool), np.asarray(on_upper, bool)
    if np.any(on_lower & on_upper):
        raise ValueError("a variable cannot be held on both of its bounds")
    z = np.clip(np.array(z, dtype=float), lbx, ubx)
    z[on_lower], z[on_upper] = lbx[on_lower], ubx[on_upper]
    lam = np.array(lam, dtype=float)
    held = (lbx == ubx) | on_lower | on_upper
    moving = ~held
    nf = newton.n_free
    held_f = held[newton.free]  # over the KKT system's variables (the fixed ones are not in it)
    nz = z.size

    def out(ok, converged, why, lam_x, f, k):
        return FixedSetSolution(ok, converged, why, z, lam, lam_x, on_lower, on_upper, f, k)

    res, poor = math.inf, 0
    for k in range(max_steps + 1):
        # the residual alone costs a sixth of the matrix: convergence is tested with it
        grad, g, f = newton.gradient(z, p, lam)
        f = float(f[0])
        before = res
        res = max(
            float(np.max(np.abs(grad[moving]), initial=0.0)),
            float(np.max(np.abs(g), initial=0.0)),
        )
        if not (math.isfinite(f) and math.isfinite(res)):
            return out(False, False, "Newton diverged", np.zeros(nz), f, k)
        poor = poor + 1 if res > 0.5 * before else 0
        if res <= tol:
            lam_x = np.zeros(nz)
            lam_x[held] = -grad[held]  # ∇f + Jᵀλ + λ_x = 0
            if not np.all((z[moving] > lbx[moving]) & (z[moving] < ubx[moving])):
                return out(False, True, "a bound outside the active set is active", lam_x, f, k)
            wrong = max(
                float(np.max(lam_x[on_lower], initial=-np.inf)),
                float(np.max(-lam_x[on_upper], initial=-np.inf)),
            )
            if wrong > sign_tol:
                why = f"an active bound's multiplier pulls inward ({wrong:.3g})"
                return out(False, True, why, lam_x, f, k)
            sol = out(True, True, f"{k} Newton steps", lam_x, f, k)
            return strict_minimum(newton, sol, p, lbx, ubx) if inertia else sol
        if k == max_steps:
            break
        if stall is not None and poor >= stall:
            why = f"Newton stalled ({poor} steps each cut the residual < 2x)"
            return out(False, False, why, np.zeros(nz), f, k)
        K_nz, rhs, _ = newton.matrix(z, p, lam)
        rhs = np.array(rhs)  # -(∇L, g): zero on the held variables, which do not move
        rhs[:nf][held_f] = 0.0
        try:
            step = newton.solve_kkt(newton.hold(K_nz, held), rhs)
        except (np.linalg.LinAlgError, ValueError):  # singular: no Newton step (LICQ fails)
            return out(False, False, "singular KKT matrix", np.zeros(nz), f, k)
        z[newton.free[~held_f]] += step[:nf][~held_f]
        lam = lam + step[nf:]
    why = f"Newton did not converge in {max_steps} steps"
    return out(False, False, why, np.zeros(nz), math.nan, max_steps)


def strict_minimum(
    newton: KKTNewton, sol: FixedSetSolution, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray
) -> FixedSetSolution:
    """``sol`` if the KKT matrix at its point, with its active set held, has the inertia
    ``(n, m, 0)`` of a strict local minimum of the NLP with that set held (second-order
    sufficiency on the null space of the constraints and the held bounds; see
    :class:`~ocp._transcription.KKTNewton`), else ``sol`` rejected with the inertia found
    (``ok`` and ``converged`` False: no correction of the active set mends it).

    Parameters
    ----------
    newton : KKTNewton
        The KKT system ``sol`` was solved on.
    sol : FixedSetSolution
        A point that passed the first-order tests of :func:`solve_fixed`.
    p, lbx, ubx : numpy.ndarray
        The NLP's full parameter vector and its bounds, as given to :func:`solve_fixed`.
    """
    held = (lbx == ubx) | sol.on_lower | sol.on_upper
    K_nz = newton.matrix(sol.z, p, sol.lam_g)[0]
    try:  # a solve factorises the matrix: its pivots are the inertia
        newton.solve_kkt(newton.hold(K_nz, held), np.zeros(newton.n))
        found = newton.inertia()
    except np.linalg.LinAlgError:
        found = None  # the banded fallback failed as well: no LDLᵀ, no inertia
    # (a ValueError of hold(), a held variable off the pattern, is a bug: it is raised, never
    # answered by the inertia of an earlier matrix)
    want = (newton.n_free, newton.ng, 0)
    if found == want:
        return sol
    why = f"KKT inertia {found} with the active set held, not {want}"
    return replace(sol, ok=False, converged=False, message=why)


def solve_active_set(
    newton: KKTNewton,
    z: np.ndarray,
    lam: np.ndarray,
    p: np.ndarray,
    lbx: np.ndarray,
    ubx: np.ndarray,
    on_lower: np.ndarray,
    on_upper: np.ndarray,
    box: np.ndarray,
    *,
    tol: float,
    max_steps: int,
    sign_tol: float = 0.0,
    max_updates: int = 3,
    inertia: bool = True,
    stall: int | None = None,
) -> FixedSetSolution:
    """:func:`solve_fixed` from a predicted active set, corrected until it is exact.

    A primal-dual active-set iteration: after each converged Newton solve, the variables of
    ``box`` that are held with a multiplier pulling inward are released and those left free
    on or beyond a bound are held on it; then Newton runs again from that point, at most
    ``max_updates`` times. Only the variables of ``box`` (the controls with the limits (11))
    may change sides; a variable outside it on its bound is a failure.

    Returns
    -------
    FixedSetSolution
        The last solve; ``steps`` counts the Newton steps of all of them, and ``message``
        says how many corrections the active set needed.
    """
    lo, hi = np.array(on_lower, bool), np.array(on_upper, bool)
    steps = 0
    for n_upd in range(max_updates + 1):
        sol = solve_fixed(
            newton,
            z,
            lam,
            p,
            lbx,
            ubx,
            lo,
            hi,
            tol=tol,
            max_steps=max_steps,
            sign_tol=sign_tol,
            inertia=inertia,
            stall=stall,
        )
        steps += sol.steps
        if sol.ok:
            why = f"{steps} Newton steps, {n_upd} active-set corrections"
            return replace(sol, steps=steps, message=why)
        if not sol.converged or n_upd == max_updates:
            break
        new = corrected_active_set(sol, lbx, ubx, box, sign_tol=sign_tol)
        if new is None:
            return replace(sol, steps=steps, message="a bound that is not a torque limit is active")
        z, lam, (lo, hi) = sol.z, sol.lam_g, new
    return replace(sol, steps=steps)


def corrected_active_set(
    sol: FixedSetSolution, lbx: np.ndarray, ubx: np.ndarray, box: np.ndarray, *, sign_tol: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """One primal-dual active-set update after a converged :func:`solve_fixed`: the free
    variables of ``box`` on or beyond a bound are held on it; if there are none, the held
    variables whose multiplier pulls inward by more than ``sign_tol`` are released. (Both at
    once can cycle: a multiplier next to a violated bound has the wrong sign until that bound
    is held.) None if a variable outside ``box`` is on or beyond a bound (no torque limit
    can fix that)."""
    box = np.asarray(box, bool)
    lo, hi, z, lam_x = sol.on_lower, sol.on_upper, sol.z, sol.lam_x
    held = lo | hi | (lbx == ubx)
    add_lo = ~held & (z <= lbx)
    add_hi = ~held & (z >= ubx)
    if np.any((add_lo | add_hi) & ~box):
        return None
    if add_lo.any() or add_hi.any():
        return lo | add_lo, hi | add_hi
    release = (lo & (lam_x > sign_tol)) | (hi & (-lam_x > sign_tol))
    return lo & ~release, hi & ~release
