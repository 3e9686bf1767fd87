"""The box-constrained NLP with its active set fixed: Newton's method on the KKT system.

With the torque limits (11) the collocation NLP has inequality bounds on the controls ``V``.
Once it is known which controls sit on a limit (the active set), the optimum is the solution of
the equality-constrained NLP in which those controls are held on their limit: its KKT system
is square and Newton's method converges quadratically from a good start (the interpolated
solution of a neighbouring mesh, or the interior-point solution of the same mesh). A point
found this way is a KKT point of the box NLP only if every bound that is not held is satisfied
strictly and the multiplier of every held control pushes outward (``∂L/∂v < 0`` on the upper
limit, ``> 0`` on the lower); :func:`solve_fixed` checks both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
import scipy.linalg as sla

from ocp._interpolants import PiecewisePolynomial, optimal_torque
from ocp._transcription import Buffered, Transcription
from ocp.result import DirectWarmStart, J2Problem, OCPResult, SolveStats

__all__ = [
    "BoxIterate",
    "FixedSetKKT",
    "FixedSetSolution",
    "box_free_torque",
    "corrected_active_set",
    "solve_active_set",
    "solve_fixed",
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


class FixedSetKKT:
    """Newton steps on the KKT system of a :class:`Transcription`'s NLP with any set of
    variables held fixed (given per step) and the other bounds left out.

    The KKT matrix of all the variables is evaluated once per step; a held variable's row and
    column are replaced by the identity (its step is zero). Ordered by time (each node's
    variables, then the defects of its collocation point) the matrix is banded, bordered by the
    dense row and column of the switching time ``ts``; it is solved by a banded LU with partial
    pivoting and the Schur complement of the border, in time linear in N. One instance serves
    every mesh of the transcription's structure (the interval widths are parameters).

    Parameters
    ----------
    tr : Transcription
        The NLP.
    """

    def __init__(self, tr: Transcription):
        z, p, f, g = (tr.nlp[k] for k in ("x", "p", "f", "g"))
        nz, ng = z.shape[0], g.shape[0]
        lam = ca.MX.sym("lam_g", ng)
        Jg = ca.jacobian(g, z)
        grad_L = ca.gradient(f, z) + ca.mtimes(Jg.T, lam)
        Ht = tr.hess_lag()(z, p, 1.0, lam)
        H = Ht + ca.triu(Ht, False).T  # triu(H, False): strictly upper
        K = ca.tril(ca.blockcat([[H, Jg.T], [Jg, ca.MX(ng, ng)]]))  # symmetric: lower half
        self._kkt = Buffered(ca.Function("kkt_fixed", [z, p, lam], [K.nz[:], grad_L, g, f]))
        # the residual alone costs a seventh of the matrix: convergence is tested with it
        self._residual = Buffered(ca.Function("kkt_fixed_residual", [z, p, lam], [grad_L, g, f]))
        self.nz, self.ng, self.n = nz, ng, nz + ng
        self.structure = tr.structure
        # time-ordered permutation of the unknowns (variables, then multipliers); ts last
        key_z, key_g = tr.time_keys()
        order = np.argsort(np.r_[key_z, key_g], kind="stable")
        pos = np.empty(self.n, int)
        pos[order] = np.arange(self.n)
        #: (rows, cols) of the lower-triangle nonzeros that :meth:`evaluate` returns
        self.pattern = tuple(np.asarray(a, int) for a in K.sparsity().get_triplet())
        rows, cols = (pos[a] for a in self.pattern)
        sym = rows != cols
        # every entry of the permuted matrix, as an index into the lower-triangle nonzeros
        self._src = np.r_[np.arange(rows.size), np.flatnonzero(sym)]
        rows, cols = np.r_[rows, cols[sym]], np.r_[cols, rows[sym]]
        self._rows, self._cols = rows, cols
        self.order, self.pos = order, pos
        nm = self.n - 1  # ts is the border (the last unknown in the time order)
        band = (rows < nm) & (cols < nm)
        self.l = self.u = int(np.max(np.abs(rows[band] - cols[band])))
        self._band = np.flatnonzero(band)
        self._band_dst = (self.u + rows[band] - cols[band]) * nm + cols[band]
        self._border = np.flatnonzero((cols == nm) & (rows < nm))
        self._border_dst = rows[self._border]
        self._corner = np.flatnonzero((rows == nm) & (cols == nm))
        self.nm = nm
        # The velocity at the switch, held at zero, is what determines ts. Held by an identity
        # row, the banded block (ts left out) would be singular whenever every control of
        # phase 1 is on a limit (phase 1 is then fixed by x(0) alone); so it is held by a
        # constraint in the border instead, with its multiplier as one more unknown.
        self._switch_vel = 2 * tr.switch_node + 1 if tr.method.phase_split else None

    def evaluate(self, z: np.ndarray, p: np.ndarray, lam: np.ndarray):
        """``(K_nz, ∇L, g, f)`` at ``(z, λ)`` (arrays reused by the next call: copy to keep)."""
        return self._kkt(z, p, lam)

    def residual(self, z: np.ndarray, p: np.ndarray, lam: np.ndarray):
        """``(∇L, g, f)`` at ``(z, λ)`` (arrays reused by the next call: copy to keep)."""
        return self._residual(z, p, lam)

    def solve(self, K_nz: np.ndarray, rhs: np.ndarray, fixed: np.ndarray) -> np.ndarray:
        """The solution of ``K Δ = rhs`` with the ``fixed`` variables held (zero step), in
        the original order; ``rhs`` must be zero on the fixed variables."""
        nm = self.nm
        held = np.zeros(self.n, bool)
        held[self.pos[np.flatnonzero(fixed)]] = True
        border_held = []
        sv = self._switch_vel
        if sv is not None and fixed[sv] and not fixed[-1]:
            held[self.pos[sv]] = False  # its row stays; the border holds it
            border_held.append(int(self.pos[sv]))
        vals = K_nz[self._src]
        vals[held[self._rows] | held[self._cols]] = 0.0
        ab = np.zeros((self.l + self.u + 1, nm))
        ab.reshape(-1)[self._band_dst] = vals[self._band]  # a view: 10x faster than ab.flat
        ab[self.u, held[:nm]] = 1.0  # ab[u, j] is the diagonal entry K[j, j]
        b = rhs[self.order]
        # bordered: [[B, k, E], [kᵀ, κ, 0], [Eᵀ, 0, 0]] (symmetric), B banded, E unit columns
        nb = 1 + len(border_held)
        cols = np.zeros((nm, nb))
        cols[self._border_dst, 0] = vals[self._border]
        for j, i in enumerate(border_held, start=1):
            cols[i, j] = 1.0
        corner = np.zeros((nb, nb))
        corner[0, 0] = 1.0 if held[nm] else float(vals[self._corner].sum())
        Y = sla.solve_banded(
            (self.l, self.u), ab, np.c_[b[:-1], cols], overwrite_ab=True, check_finite=False
        )
        rhs_b = np.zeros(nb)
        rhs_b[0] = b[-1]
        w = np.linalg.solve(corner - cols.T @ Y[:, 1:], rhs_b - cols.T @ Y[:, 0])
        x = np.r_[Y[:, 0] - Y[:, 1:] @ w, w[0]]
        out = np.empty(self.n)
        out[self.order] = x
        if border_held:
            out[self._switch_vel] = 0.0  # held: the constraint makes it zero up to round-off
        return out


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
    kkt: FixedSetKKT,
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
) -> FixedSetSolution:
    """Newton's method on the KKT system with the active set held on its bounds.

    Parameters
    ----------
    kkt : FixedSetKKT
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
        Convergence: ``max |∂L/∂z|`` over the free variables and ``max |g|`` both ``<= tol``
        (IPOPT's ``tol``; IPOPT tests the same residuals, unscaled with this NLP's options).
    max_steps : int
        Newton steps allowed.
    sign_tol : float
        A multiplier of an active variable may have the wrong sign by at most this much (a
        multiplier that small is zero to the accuracy of the solve).

    Returns
    -------
    FixedSetSolution
        ``ok`` only if it converged, every free variable is strictly inside its bounds and
        the multiplier of every active variable pushes outward; the message says which test
        failed otherwise.
    """
    on_lower, on_upper = np.asarray(on_lower, bool), np.asarray(on_upper, bool)
    if np.any(on_lower & on_upper):
        raise ValueError("a variable cannot be held on both of its bounds")
    z = np.clip(np.array(z, dtype=float), lbx, ubx)
    z[on_lower], z[on_upper] = lbx[on_lower], ubx[on_upper]
    lam = np.array(lam, dtype=float)
    held = (lbx == ubx) | on_lower | on_upper
    free = ~held
    nz = z.size

    def out(ok, converged, why, lam_x, f, k):
        return FixedSetSolution(ok, converged, why, z, lam, lam_x, on_lower, on_upper, f, k)

    for k in range(max_steps + 1):
        grad, g, f = kkt.residual(z, p, lam)
        f = float(f[0])
        r_L = float(np.max(np.abs(grad[free]))) if free.any() else 0.0
        r_g = float(np.max(np.abs(g))) if g.size else 0.0
        if not (math.isfinite(f) and math.isfinite(r_L) and math.isfinite(r_g)):
            return out(False, False, "Newton diverged", np.zeros(nz), f, k)
        if max(r_L, r_g) <= tol:
            lam_x = np.zeros(nz)
            lam_x[held] = -grad[held]  # ∇f + Jᵀλ + λ_x = 0
            inside = (z > lbx) & (z < ubx)
            if not np.all(inside[free]):
                return out(False, True, "a bound outside the active set is active", lam_x, f, k)
            wrong = max(
                float(np.max(lam_x[on_lower], initial=-np.inf)),
                float(np.max(-lam_x[on_upper], initial=-np.inf)),
            )
            if wrong > sign_tol:
                why = f"an active bound's multiplier pulls inward ({wrong:.3g})"
                return out(False, True, why, lam_x, f, k)
            return out(True, True, f"{k} Newton steps", lam_x, f, k)
        if k == max_steps:
            break
        rhs = -np.r_[grad, g]
        rhs[:nz][held] = 0.0
        K_nz = kkt.evaluate(z, p, lam)[0]
        try:
            step = kkt.solve(K_nz, rhs, held)
        except (np.linalg.LinAlgError, ValueError):  # singular: no Newton step (LICQ fails)
            return out(False, False, "singular KKT matrix", np.zeros(nz), f, k)
        z = z + step[:nz]
        lam = lam + step[nz:]
    why = f"Newton did not converge in {max_steps} steps"
    return out(False, False, why, np.zeros(nz), math.nan, max_steps)


def solve_active_set(
    kkt: FixedSetKKT,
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
            kkt, z, lam, p, lbx, ubx, lo, hi, tol=tol, max_steps=max_steps, sign_tol=sign_tol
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
