"""A primal-dual interior point for the unboxed collocation NLP, on the KKT system of
:class:`ocp._transcription.KKTNewton`: the cold solve from the LQR guess.

The NLP without torque limits has equality constraints (the collocation defects), fixed
variables (the initial state, ``qdot(ts) = 0``) and a few bounds, all inactive at the optimum:
the sign of the velocity in phase 1 and the range of the switching time. From the LQR guess
at large γ the optimum is far, and IPOPT takes 13-19 iterations whose time is mostly its own and
MUMPS's bookkeeping. Here the same kind of iteration runs on ``KKTNewton``'s evaluation
functions and the pattern of its LDLᵀ (QDLDL):

- a log barrier on the bounds, the bound multipliers eliminated into the diagonal;
- the phase-1 velocity bounds relaxed by a share of ``|q̇0|`` while iterating: at the optimum
  the velocities next to the switch are ~1e-5 rad/s above their bound, and a barrier on the
  exact bound holds back every step that moves the switch (they still keep ``ts`` from
  drifting to a later zero crossing);
- inertia correction from the signs of the LDLᵀ pivots (a multiple of the identity added to
  the Hessian until the matrix has the inertia of a minimum, shrunk after each iteration);
- a filter line search (Wächter & Biegler 2006) on the constraint violation and the barrier
  objective, and a barrier parameter that follows the KKT error.

Once the KKT error is small, :meth:`KKTNewton.solve` with ``strict=True`` finishes from the
iterate with the exact bounds: the point is accepted only under the Newton fast path's tests
(IPOPT's ``tol`` on the unscaled residuals strictly inside every bound, so that the bound
multipliers are zero; quadratic convergence seen; the KKT inertia of a strict local minimum).
Anything else is reported as not converged and the caller solves with IPOPT.

:class:`ColdSolve` runs the interior point first on a coarse mesh (14 intervals: its
iterations are a quarter of the price) only to that KKT error, interpolates the solution and
its costates onto the fine mesh and finishes there by the strict Newton solve alone; the
interior point on the fine mesh is its fallback. Measured with ``benchmarks/bench_ocp.py``
(N = 50): the cold solve with every gate about half of IPOPT's.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
import qdldl

from ocp._transcription import (
    _LDL_EPS,
    Buffered,
    KKTNewton,
    Transcription,
    initial_mesh,
    piecewise_solution,
)

__all__ = ["ColdSolve", "IPMOutcome", "InteriorPoint"]

#: barrier parameter at the start and its floor; it follows the KKT error,
#: ``μ = min(μ, _MU_FRAC * error, error^1.5)``
_MU_INIT = 1e-4
_MU_MIN = 1e-12
_MU_FRAC = 0.1
#: relaxation of the phase-1 velocity bounds while iterating, times ``|q̇0|``
_RELAX = 0.5
#: a start on or outside a bound is moved this far inside (absolute; velocities [rad/s], the
#: switching time [s])
_BOUND_PUSH = 1e-6
#: hand over to the strict Newton solve below this KKT error (unscaled; the NLP is scaled so
#: that J1 = 1, the error is of the order of the objective at the start) and this barrier
#: parameter; after a Newton solve that is not accepted, once more at _RETRY_FACTOR times that
_HANDOFF_TOL = 1e-3
_HANDOFF_MU = 1e-4
_RETRY_FACTOR = 1e-3
#: inertia correction: first try, growth on a wrong inertia, largest, shrink per iteration
#: (and after an iteration whose first try was too small)
_DELTA_FIRST = 1e-4
_DELTA_GROW = 8.0
_DELTA_MAX = 1e10
_DELTA_SHRINK = 0.1
_DELTA_SHRINK_AFTER_FAIL = 0.5
#: fraction-to-the-boundary floor; Armijo constant; filter margins and switching exponents
#: (IPOPT's defaults)
_TAU_MIN = 0.99
_ARMIJO = 1e-4
_GAMMA_THETA = 1e-5
_GAMMA_PHI = 1e-8
_S_PHI, _S_THETA = 2.3, 1.1
#: forget the filter where it blocks every step (rather than give up)
_FILTER_RESET = True
#: halvings of a step before the line search gives up
_BACKTRACKS = 12
#: Newton steps of the strict finish
_NEWTON_STEPS = 6
#: interior-point iterations before giving up
_MAX_ITER = 40
#: intervals of the coarse mesh of a cold start (same degree, grading and phase shares), and
#: the fewest intervals of a fine mesh for which the coarse solve is worth it
_COARSE_INTERVALS = 14
_COARSE_MIN_FINE = 2 * _COARSE_INTERVALS
#: Newton steps on the fine mesh from the interpolated coarse solution
_FINE_NEWTON_STEPS = 8


@dataclass(frozen=True)
class IPMOutcome:
    """What :meth:`InteriorPoint.solve` found.

    Attributes
    ----------
    converged : bool
        The strict Newton finish accepted the point (see :meth:`KKTNewton.solve`); without
        the finish (``finish=False``), the KKT error reached the hand-over level.
    z, lam : numpy.ndarray
        The last point and its constraint multipliers (CasADi's sign convention).
    lam_fixed : numpy.ndarray
        Multipliers of the fixed variables (the free variables' bound multipliers are zero).
    f : float
        The (scaled) objective at ``z``.
    steps : int
        Interior-point iterations plus Newton steps.
    reason : str
        How it ended.
    """

    converged: bool
    z: np.ndarray
    lam: np.ndarray
    lam_fixed: np.ndarray
    f: float
    steps: int
    reason: str


class InteriorPoint:
    """Primal-dual interior point on the KKT system of a transcription's :class:`KKTNewton`.

    Parameters
    ----------
    tr : Transcription
        The NLP, without torque limits and with the phase split. Meshes of one structure may
        share an instance (the widths are parameters).

    Raises
    ------
    ValueError
        For a transcription with torque limits or without the phase split.
    """

    def __init__(self, tr: Transcription):
        if tr.box or not tr.method.phase_split:
            raise ValueError(
                "InteriorPoint needs the NLP without torque limits and with the phase split, "
                f"got box={tr.box}, phase_split={tr.method.phase_split}"
            )
        self.kkt: KKTNewton = tr.newton()
        z, p, f, g = (tr.nlp[k] for k in ("x", "p", "f", "g"))
        # the line search's two numbers at a trial point, no derivatives
        self._fg = Buffered(ca.Function("ipm_fg", [z, p], [f, g]))
        kk = self.kkt
        self._A = kk._up.copy()  # own values on the KKT pattern (upper triangle, every diagonal)
        self._ext = np.zeros(kk._ext.size)
        self._diag = np.zeros(kk.n)
        self._ldl: qdldl.Solver | None = None
        vel = 2 * np.arange(1, tr.switch_node) + 1  # the phase-1 velocities (sign bounds)
        self._velocity = np.flatnonzero(np.isin(kk.free, vel))
        #: a list to record ``(iteration, KKT error, μ, δ, step, largest step, f)`` in, or None
        self.trace: list | None = None

    # -- linear algebra --------------------------------------------------------------------
    def _factor(self, K_nz: np.ndarray, sigma: np.ndarray, delta: float) -> bool:
        """LDLᵀ of ``K + diag(Σ + δ, 0) - εI``; True if its inertia is ``(n_free, m, 0)``."""
        kk, A = self.kkt, self._A
        self._ext[:-1] = K_nz
        np.take(self._ext, kk._up_src, out=A.data)
        self._diag[: kk.n_free] = sigma + delta
        A.data[kk._up_diag] += self._diag - _LDL_EPS
        try:
            if self._ldl is None:
                self._ldl = qdldl.Solver(A, upper=True)  # the symbolic analysis, once
            else:
                self._ldl.update(A, upper=True)
        except RuntimeError:  # a zero pivot: the solver state is not usable any more
            self._ldl = None
            return False
        D = self._ldl.factors()[1]
        return int(np.sum(D > 0)) == kk.n_free and int(np.sum(D < 0)) == kk.ng

    def _barrier_step(self, K_nz, rhs, mu, delta_last, iL, iU, sL, sU, vL, vU):
        """The primal-dual Newton step of the barrier problem with the bound multipliers
        eliminated (``Σ = V / S`` on the diagonal), regularised from a share of ``δ_last`` up: the
        step, its ``δ`` and the bound multipliers' steps; None if no ``δ`` gives the inertia."""
        nf = self.kkt.n_free
        sigma = np.zeros(nf)
        sigma[iL] += vL / sL
        sigma[iU] += vU / sU
        b = rhs.copy()
        b[iL] += mu / sL
        b[iU] -= mu / sU
        delta = delta_last * self._shrink
        delta = 0.0 if delta < _DELTA_FIRST else delta
        found = self._regularised_step(K_nz, sigma, delta, b)
        if found is None:
            return None
        step, tried = found
        # a first try that was too small: shrink less from this δ next time
        self._shrink = _DELTA_SHRINK if tried == delta else _DELTA_SHRINK_AFTER_FAIL
        delta = tried
        dx = step[:nf]
        dvL = mu / sL - vL - vL / sL * dx[iL]
        dvU = mu / sU - vU + vU / sU * dx[iU]
        return step, delta, dvL, dvU

    def _regularised_step(
        self, K_nz: np.ndarray, sigma: np.ndarray, delta: float, b: np.ndarray
    ) -> tuple[np.ndarray, float] | None:
        """The step of ``K + diag(Σ + δ, 0)`` with the smallest ``δ`` tried (from ``delta``
        up) at which the matrix has the inertia ``(n_free, m, 0)``: a descent direction of the
        barrier problem's Lagrangian on the linearised constraints."""
        while delta <= _DELTA_MAX:
            if self._factor(K_nz, sigma, delta):
                return self._solve(b), delta
            delta = _DELTA_FIRST if delta == 0.0 else delta * _DELTA_GROW
        return None

    def _solve(self, b: np.ndarray) -> np.ndarray:
        """A step from the last factorisation (not refined: refinement against the matrix
        without ``ε`` did not change the iterations, and the strict Newton finish refines)."""
        return self._ldl.solve(b)

    def _least_squares_multipliers(
        self, K_nz: np.ndarray, rhs: np.ndarray, lam: np.ndarray
    ) -> np.ndarray:
        """``λ`` minimising ``|∇f + Jᵀλ|`` (IPOPT's start), from ``[[I, Jᵀ], [J, 0]]`` at the
        point of the KKT matrix ``K_nz`` (lower-triangle nonzeros, :attr:`KKTNewton.pattern`),
        whose right-hand side is ``rhs = -(∇f + Jᵀλ, g)``."""
        kk = self.kkt
        rows, _ = kk.pattern
        M = np.array(K_nz, dtype=float)
        M[rows < kk.n_free] = 0.0  # the Hessian block out; _factor adds the identity there
        if not self._factor(M, np.ones(kk.n_free), 0.0):
            return lam
        b = np.zeros(kk.n)
        b[: kk.n_free] = rhs[: kk.n_free]
        return lam + self._ldl.solve(b)[kk.n_free :]

    # -- the iteration -----------------------------------------------------------------------
    def solve(
        self,
        z0: np.ndarray,
        p: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        *,
        tol: float,
        qdot0: float,
        max_iter: int = _MAX_ITER,
        finish: bool = True,
    ) -> IPMOutcome:
        """Solve the NLP from the primal start ``z0`` (multipliers by least squares).

        Parameters
        ----------
        z0 : numpy.ndarray
            Primal start; its fixed entries must equal their bounds.
        p : numpy.ndarray
            NLP parameters with the mesh widths (:meth:`Transcription.nlp_params`).
        lbx, ubx : numpy.ndarray
            The bounds.
        tol : float
            IPOPT's ``tol``: the strict Newton finish's residual tolerance.
        qdot0 : float
            Initial velocity [rad/s], nonzero: the scale of the velocity bounds' relaxation.
        max_iter : int
            Interior-point iterations before giving up.
        finish : bool
            Finish by the strict Newton solve; without, return the iterate once the KKT
            error is at the hand-over level (a start for another mesh).
        """
        kk = self.kkt
        free, nf = kk.free, kk.n_free
        z = np.array(z0, dtype=float)
        lo, hi = lbx[free].copy(), ubx[free].copy()
        lo[self._velocity] -= _RELAX * abs(qdot0)
        hi[self._velocity] += _RELAX * abs(qdot0)
        iL, iU = np.flatnonzero(np.isfinite(lo)), np.flatnonzero(np.isfinite(hi))
        lo, hi = lo[iL], hi[iU]
        x = z[free]
        x[iL] = np.maximum(x[iL], lo + _BOUND_PUSH)
        x[iU] = np.minimum(x[iU], hi - _BOUND_PUSH)
        z[free] = x
        mu = _MU_INIT
        vL, vU = mu / (x[iL] - lo), mu / (hi - x[iU])  # centred: v s = μ
        K_nz, rhs, f_ = kk._kkt(z, p, np.zeros(kk.ng))
        lam = self._least_squares_multipliers(K_nz, rhs, np.zeros(kk.ng))
        delta_last, handoff = 0.0, _HANDOFF_TOL
        self._shrink = _DELTA_SHRINK
        filt: list[tuple[float, float]] = []
        mu_filter = mu
        theta0 = None
        newton_tries = 0
        k = 0
        for k in range(max_iter + 1):
            K_nz, rhs, f_ = kk._kkt(z, p, lam)
            x = z[free]
            sL, sU = x[iL] - lo, hi - x[iU]
            g = -rhs[nf:]
            r_d = -rhs[:nf]
            r_d[iL] -= vL
            r_d[iU] += vU
            err = max(
                float(np.max(np.abs(r_d))),
                float(np.max(np.abs(g))),
                float(np.max(sL * vL, initial=0.0)),
                float(np.max(sU * vU, initial=0.0)),
            )
            if not math.isfinite(err):
                return self._fail(z, lam, f_, k, "the interior point diverged")
            mu = max(_MU_MIN, min(mu, _MU_FRAC * err, err**1.5))
            if err <= handoff and mu <= _HANDOFF_MU and not finish:
                why = f"interior point, {k} iterations (KKT error {err:.1e})"
                return IPMOutcome(True, z, lam, np.zeros(kk.fixed.size), float(f_[0]), k, why)
            if err <= handoff and mu <= _HANDOFF_MU:
                out = kk.solve(z, p, lam, lbx, ubx, tol=tol, max_steps=_NEWTON_STEPS, strict=True)
                newton_tries += out.steps
                why = f"interior point, {k} iterations, then {out.reason}"
                if out.converged or handoff < _HANDOFF_TOL:
                    return IPMOutcome(
                        out.converged, out.z, out.lam, out.lam_fixed, out.f, k + newton_tries, why
                    )
                handoff *= _RETRY_FACTOR  # closer, and once more
                continue
            if k == max_iter:
                break
            found = self._barrier_step(K_nz, rhs, mu, delta_last, iL, iU, sL, sU, vL, vU)
            if found is None:
                return self._fail(z, lam, f_, k, "the inertia correction failed")
            step, delta_last, dvL, dvU = found
            dx = step[:nf]
            tau = max(_TAU_MIN, 1.0 - mu)
            a_max = min(_max_step(sL, dx[iL], tau), _max_step(sU, -dx[iU], tau))
            a_du = min(_max_step(vL, dvL, tau), _max_step(vU, dvU, tau))
            # the barrier objective φ and the violation θ = |g|_1 here; φ's slope along the
            # step, with ∇fᵀdx = (∇f + Jᵀλ)ᵀdx + λᵀg since J dx = -g
            theta = float(np.sum(np.abs(g)))
            if theta0 is None:
                theta0 = theta
            phi = float(f_[0]) - mu * (np.sum(np.log(sL)) + np.sum(np.log(sU)))
            slope = float(r_d @ dx + (vL @ dx[iL] - vU @ dx[iU]) + lam @ g)
            slope -= mu * (float(np.sum(dx[iL] / sL)) - float(np.sum(dx[iU] / sU)))
            if mu != mu_filter:
                filt, mu_filter = [], mu
            found = self._line_search(
                z, step, p, mu, a_max, iL, iU, lo, hi, theta, phi, slope, theta0, filt
            )
            if found is None:
                return self._fail(z, lam, f_, k, "the filter line search failed")
            z, alpha, dlam = found
            if self.trace is not None:
                self.trace.append((k, err, mu, delta_last, alpha, a_max, float(f_[0])))
            lam = lam + alpha * dlam
            vL = vL + a_du * dvL
            vU = vU + a_du * dvU
        return self._fail(z, lam, f_, k, f"no convergence in {max_iter} interior-point iterations")

    def _line_search(self, *args):
        """:meth:`_filter_search`; where the filter blocks every trial point, once more with
        the filter forgotten (it may hold on to an early, poor point)."""
        found = self._filter_search(*args)
        filt = args[-1]
        if found is None and filt and _FILTER_RESET:
            filt.clear()
            found = self._filter_search(*args)
        return found

    def _filter_search(
        self, z, step, p, mu, alpha, iL, iU, lo, hi, theta, phi, slope, theta0, filt
    ) -> tuple[np.ndarray, float, np.ndarray] | None:
        """Backtracking filter line search (Wächter & Biegler 2006): the trial point, its step
        length and the multipliers' step, or None."""
        free, nf = self.kkt.free, self.kkt.n_free
        theta_max = 1e4 * max(1.0, theta0)
        f_type_ok = slope < 0 and theta <= 1e-4 * max(1.0, theta0)

        def trial(dx: np.ndarray, a: float):
            zt = z.copy()
            zt[free] += a * dx
            xt = zt[free]
            ft, gt = self._fg(zt, p)
            with np.errstate(invalid="ignore", divide="ignore"):
                barrier = np.sum(np.log(xt[iL] - lo)) + np.sum(np.log(hi - xt[iU]))
            return zt, float(np.sum(np.abs(gt))), float(ft[0]) - mu * barrier

        def accepted(th_t: float, ph_t: float, a: float) -> bool:
            if not (math.isfinite(ph_t) and th_t <= theta_max):
                return False
            if not all(
                th_t <= (1 - _GAMMA_THETA) * tj or ph_t <= pj - _GAMMA_PHI * tj for tj, pj in filt
            ):
                return False
            switching = slope < 0 and a * (-slope) ** _S_PHI > theta**_S_THETA
            armijo = ph_t <= phi + _ARMIJO * a * slope
            if switching and f_type_ok:
                return armijo
            if th_t <= (1 - _GAMMA_THETA) * theta or ph_t <= phi - _GAMMA_PHI * theta:
                filt.append(((1 - _GAMMA_THETA) * theta, phi - _GAMMA_PHI * theta))
                return True
            return switching and armijo

        dx, dlam = step[:nf], step[nf:]
        for _ in range(_BACKTRACKS):
            zt, th_t, ph_t = trial(dx, alpha)
            if accepted(th_t, ph_t, alpha):
                return zt, alpha, dlam
            alpha *= 0.5
        return None

    def _fail(self, z, lam, f_, k: int, why: str) -> IPMOutcome:
        fixed = np.zeros(self.kkt.fixed.size)
        return IPMOutcome(False, z, lam, fixed, float(np.asarray(f_).ravel()[0]), k, why)


def _max_step(s: np.ndarray, ds: np.ndarray, tau: float) -> float:
    """Largest ``α <= 1`` with ``s + α ds >= (1 - τ) s`` (``s > 0``): fraction to the boundary."""
    neg = ds < 0
    if not np.any(neg):
        return 1.0
    return float(min(1.0, np.min(-tau * s[neg] / ds[neg])))


class ColdSolve:
    """A cold solve of the unboxed NLP of one mesh structure from the LQR guess.

    First the interior point on a coarse mesh (``_COARSE_INTERVALS`` intervals, the method's
    degree, grading and phase shares) from the LQR guess, to a moderate KKT error; its
    states, controls and costates interpolated onto the fine mesh (the multipliers rebuilt
    from the costates, ``ν = -s B λ``) start the strict Newton solve of :meth:`KKTNewton.solve`
    there. Where that is not accepted (or the fine mesh is too small for a coarser one to
    pay), the interior point on the fine mesh itself from the LQR guess, finished by the same
    strict Newton solve.

    Parameters
    ----------
    tr : Transcription
        A fine mesh of the structure (without torque limits, with the phase split).
    """

    def __init__(self, tr: Transcription):
        self.fine = InteriorPoint(tr)
        self.coarse: Transcription | None = None
        self._coarse_ipm: InteriorPoint | None = None
        if tr.N >= _COARSE_MIN_FINE:
            method = replace(tr.method, intervals=_COARSE_INTERVALS)
            self.coarse = Transcription(
                tr.model,
                method,
                box=False,
                nonlinear=tr.nonlinear,
                edges=initial_mesh(method),
                eager=False,
            )
            self._coarse_ipm = InteriorPoint(self.coarse)

    def solve(
        self,
        tr: Transcription,
        guess: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
        z0: np.ndarray,
        p: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        *,
        tol: float,
        qdot0: float,
    ) -> IPMOutcome:
        """Solve ``tr``'s NLP.

        Parameters
        ----------
        tr : Transcription
            The fine mesh (of this instance's structure).
        guess : callable
            The LQR closed loop, ``t -> (x (n, 2), u (n,))``.
        z0 : numpy.ndarray
            ``guess`` on ``tr`` (primal; its last entry the switching time).
        p : numpy.ndarray
            ``(γ, δ, s)``.
        lbx, ubx : numpy.ndarray
            ``tr``'s bounds.
        tol : float
            IPOPT's ``tol``.
        qdot0 : float
            Initial velocity [rad/s] (nonzero).
        """
        steps, notes = 0, []
        if self.coarse is not None:
            c = self.coarse
            zc = np.clip(c.guess_from(guess, float(z0[-1])), *c.bounds(qdot0))
            out = self._coarse_ipm.solve(
                zc, c.nlp_params(p), *c.bounds(qdot0), tol=tol, qdot0=qdot0, finish=False
            )
            steps += out.steps
            if out.converged:
                z1, lam1 = _interpolated(c, out, tr, float(p[2]))
                fin = tr.newton().solve(
                    np.clip(z1, lbx, ubx),
                    tr.nlp_params(p),
                    lam1,
                    lbx,
                    ubx,
                    tol=tol,
                    max_steps=_FINE_NEWTON_STEPS,
                    strict=True,
                )
                steps += fin.steps
                why = f"coarse interior point (N={c.N}, {out.steps} iterations), then {fin.reason}"
                if fin.converged:
                    return IPMOutcome(True, fin.z, fin.lam, fin.lam_fixed, fin.f, steps, why)
                notes.append(why)
            else:
                notes.append(f"coarse (N={c.N}): {out.reason}")
        out = self.fine.solve(z0, tr.nlp_params(p), lbx, ubx, tol=tol, qdot0=qdot0)
        why = "; ".join([*notes, out.reason])
        return replace(out, steps=steps + out.steps, reason=why)


def _interpolated(
    coarse: Transcription, out: IPMOutcome, tr: Transcription, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """The primal-dual point of ``tr`` interpolated from a solution of ``coarse``: states and
    controls from its polynomials, the collocation multipliers from its costates
    (``λ = -ν / (s B)`` there, ``ν = -s B λ`` here)."""
    X, V, ts = coarse.unpack(out.z)
    nu = out.lam[: coarse.n_col_eq].reshape(coarse.N * coarse.d, 2)
    lam_c = -nu / (scale * np.tile(coarse.tab.B, coarse.N))[:, None]
    sol = piecewise_solution(coarse, X, V * tr.model.mg, ts, lam_c)
    z = tr.guess_from(sol, ts)
    tc = tr.node_times(ts)[tr.col_idx.ravel()]
    lam = np.zeros(tr.ng)
    nu = -(scale * np.tile(tr.tab.B, tr.N))[:, None] * sol.costate(tc)
    lam[: tr.n_col_eq] = nu.ravel()
    return z, lam
