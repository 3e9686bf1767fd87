"""Single-domain solves, the γ-continuation and the multi-arc formulation of the Pontryagin
BVP for active torque limits."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.integrate
import scipy.optimize

from ocp._bvp_guess import crossings, dense_grid, graded_mesh, lqr_guess, merge_meshes
from ocp._pontryagin import Pontryagin, rescale

__all__ = ["ArcSolution", "Chain", "Solved", "continuation", "solve_arcs"]


@dataclass(frozen=True)
class Solved:
    """A solve_bvp solution with its scaling, evaluated in physical units."""

    sol: object
    scale: np.ndarray

    @property
    def t(self) -> np.ndarray:
        return self.sol.x

    @property
    def y(self) -> np.ndarray:
        return self.sol.y * self.scale[:, None]

    def __call__(self, t: np.ndarray) -> np.ndarray:
        return self.sol.sol(t) * self.scale[:, None]


@dataclass
class Chain:
    """Book-keeping of all the solves behind one result."""

    iterations: int = 0
    solves: int = 0
    failed_steps: int = 0
    gammas: list = field(default_factory=list)

    def run(self, plant: Pontryagin, t, y, tol, max_nodes):
        """Solve from the physical guess ``(t, y)``, scaled by its own magnitudes; returns
        ``(sol, plant)`` with the plant that carries that scaling."""
        plant = replace(plant, scale=rescale(y, plant.scale))
        with warnings.catch_warnings():
            # solve_bvp warns for tol < 100 eps; tol is validated by the caller
            warnings.simplefilter("ignore", UserWarning)
            sol = scipy.integrate.solve_bvp(
                plant.fun,
                plant.bc,
                t,
                y / plant.scale[:, None],
                fun_jac=plant.fun_jac,
                bc_jac=plant.bc_jac,
                tol=tol,
                max_nodes=max(max_nodes, t.size + 1),
                bc_tol=tol,
            )
        self.iterations += sol.niter
        self.solves += 1
        return sol, plant


def predict(plant: Pontryagin, T: float, hist: list, g_new: float):
    """Guess at ``γ = g_new`` on a fresh mesh: secant extrapolation of the last two converged
    steps ``hist = [(γ, Solved), ...]`` (a copy of the last one if there is only one)."""
    g1, sol1 = hist[-1]
    t = graded_mesh(T, crossings(sol1.t, sol1.y[1])[:2], min_gap=plant.method.min_gap)
    y = sol1(t)
    if len(hist) >= 2:
        g0, sol0 = hist[-2]
        y = y + (g_new - g1) / (g1 - g0) * (y - sol0(t))
        y[:2, 0] = (0.0, plant.problem.qdot0)
        y[4:, 0] = 0.0
    return t, y


def continuation(plant: Pontryagin, T: float, chain: Chain, max_nodes: int, start=None):
    """Converged (stage-2 tolerance) solution at ``plant.gamma`` by continuation in γ, from
    ``start = (γ0, Solved)`` or from the J1 closed loop at γ = 0. Returns ``(Solved, "")`` or
    ``(None, reason)``.

    Steps are uniform in ``w = log(1 + γ/γ_ref)`` (``method.gamma_ref``, 10 by default),
    i.e. steps of ~γ_ref near 0 and geometric for
    large γ (solve_bvp's Newton basin is a ratio of ~1.2–1.3 there without a predictor; the
    secant predictor allows ~2). The step grows by 1.5 after a success and halves after a
    failure, in either direction.
    """
    target, method = plant.gamma, plant.method
    max_nodes = min(max_nodes, method.step_max_nodes)
    if start is None:
        p0 = replace(plant, gamma=0.0)
        sol, p0 = chain.run(p0, *lqr_guess(p0, T), method.step_tol, max_nodes)
        if sol.status != 0:
            return None, f"solve at γ = 0 from the J1 closed loop failed: {sol.message}"
        start = (0.0, Solved(sol, p0.scale))
    hist = [start]
    chain.gammas = [start[0]]

    def w_of(g):
        return math.log1p(g / method.gamma_ref)

    w, w_end = w_of(start[0]), w_of(target)
    dw = method.start_step
    while w != w_end:
        w_new = min(w + dw, w_end) if w_end > w else max(w - dw, w_end)
        g_new = target if w_new == w_end else method.gamma_ref * math.expm1(w_new)
        step = replace(plant, gamma=g_new)
        sol, step = chain.run(step, *predict(step, T, hist, g_new), method.step_tol, max_nodes)
        if sol.status == 0:
            hist = [hist[-1], (g_new, Solved(sol, step.scale))]
            chain.gammas.append(g_new)
            w = w_new
            dw = min(method.max_step, 1.5 * dw)
            continue
        chain.failed_steps += 1
        dw *= 0.5
        if dw < 1e-3:
            return None, (
                f"γ-continuation stalled at γ = {hist[-1][0]:g} on the way to "
                f"{target:g} (last attempt γ = {g_new:g}: {sol.message})"
            )
    return hist[-1][1], ""


# --------------------------------------------------------------------------------------------
# multi-arc formulation for active torque limits
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Arcs:
    """The BVP split at the switching times of the torque limits (eq. 11).

    Each arc ``j`` has a fixed mode (0: eq. 12, ±1: ``u`` at a limit), hence a smooth
    right-hand side, on its own normalised time ``s ∈ [0, 1]``, ``t = τ_j + s (τ_{j+1} − τ_j)``.
    The interior switching times are unknown parameters, fixed by the continuity of
    ``(x, λ, c)`` and by ``u_free(τ_j) = limit`` (the minimiser of ``H`` is continuous). No
    smoothing: with the right arc structure (checked afterwards by the ``arc_structure`` gate)
    this is the extremal of the clipped problem.
    """

    plant: Pontryagin
    modes: tuple[int, ...]
    T: float

    @property
    def k(self) -> int:
        return len(self.modes)

    def taus(self, p) -> np.ndarray:
        return np.concatenate(([0.0], np.asarray(p, dtype=float), [self.T]))

    def limit(self, j: int) -> float:
        """The torque limit met at junction ``j`` (between arcs ``j`` and ``j + 1``)."""
        m = self.plant.model
        return m.u_max if (self.modes[j] or self.modes[j + 1]) > 0 else m.u_min

    def fun(self, s, Y, p):
        tau = self.taus(p)
        out = np.empty_like(Y)
        for j, mode in enumerate(self.modes):
            b = slice(7 * j, 7 * j + 7)
            out[b] = (tau[j + 1] - tau[j]) * self.plant.fun(s, Y[b], mode)
        return out

    def fun_jac(self, s, Y, p):
        tau = self.taus(p)
        k = self.k
        dfdy = np.zeros((7 * k, 7 * k, Y.shape[1]))
        dfdp = np.zeros((7 * k, k - 1, Y.shape[1]))
        for j, mode in enumerate(self.modes):
            b = slice(7 * j, 7 * j + 7)
            dfdy[b, b] = (tau[j + 1] - tau[j]) * self.plant.fun_jac(s, Y[b], mode)
            f = self.plant.fun(s, Y[b], mode)
            if j >= 1:
                dfdp[b, j - 1] = -f
            if j <= k - 2:
                dfdp[b, j] = f
        return dfdy, dfdp

    def bc(self, Ya, Yb, p):
        pl, k = self.plant, self.k
        res = [pl.bc(Ya[:7], Yb[7 * (k - 1) :])]
        res += [Ya[7 * (j + 1) : 7 * (j + 2)] - Yb[7 * j : 7 * j + 7] for j in range(k - 1)]
        sw = []
        for j in range(k - 1):
            yb = Yb[7 * j : 7 * j + 7] * pl.scale
            sw.append((pl.u_free(yb[1], yb[3]) - self.limit(j)) / abs(self.limit(j)))
        return np.concatenate([*res, np.asarray(sw)])

    def bc_jac(self, Ya, Yb, p):
        pl, k = self.plant, self.k
        n = 7 * k
        Ja = np.zeros((n + k - 1, n))
        Jb = np.zeros((n + k - 1, n))
        ja, jb = pl.bc_jac(Ya[:7], Yb[7 * (k - 1) :])
        Ja[:7, :7] = ja
        Jb[:7, 7 * (k - 1) :] = jb
        for j in range(k - 1):
            r = slice(7 + 7 * j, 14 + 7 * j)
            Ja[r, 7 * (j + 1) : 7 * (j + 2)] = np.eye(7)
            Jb[r, 7 * j : 7 * j + 7] = -np.eye(7)
        for j in range(k - 1):
            yb = Yb[7 * j : 7 * j + 7] * pl.scale
            v, l2 = yb[1], yb[3]
            den = 1.0 + pl.gamma * v**2
            lim = abs(self.limit(j))
            Jb[n + j, 7 * j + 1] = -2.0 * pl.gamma * v * pl.u_free(v, l2) / den * pl.scale[1] / lim
            Jb[n + j, 7 * j + 3] = pl.model.mg**2 / (2.0 * pl.model.I * den) * pl.scale[3] / lim
        return Ja, Jb, np.zeros((n + k - 1, k - 1))


@dataclass(frozen=True)
class ArcSolution:
    """A multi-arc solution seen as one solution in time, with solve_bvp's interface
    (``x``, scaled ``y``, ``sol(t, nu)``, ``status``, ``message``, ``niter``)."""

    raw: object
    arcs: Arcs
    tau: np.ndarray

    @property
    def status(self) -> int:
        return self.raw.status

    @property
    def message(self) -> str:
        return self.raw.message

    @property
    def niter(self) -> int:
        return self.raw.niter

    @property
    def x(self) -> np.ndarray:
        s, tau = self.raw.x, self.tau
        parts = [tau[j] + s * (tau[j + 1] - tau[j]) for j in range(self.arcs.k)]
        return np.concatenate([parts[0], *(p[1:] for p in parts[1:])])

    @property
    def y(self) -> np.ndarray:
        parts = [self.raw.y[7 * j : 7 * j + 7] for j in range(self.arcs.k)]
        return np.concatenate([parts[0], *(p[:, 1:] for p in parts[1:])], axis=1)

    def arc_index(self, t) -> np.ndarray:
        return np.clip(np.searchsorted(self.tau, t, side="right") - 1, 0, self.arcs.k - 1)

    def sol(self, t, nu: int = 0) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        j = self.arc_index(t)
        out = np.empty((7, t.size))
        for a in np.unique(j):
            sel = j == a
            d = self.tau[a + 1] - self.tau[a]
            out[:, sel] = self.raw.sol((t[sel] - self.tau[a]) / d, nu)[7 * a : 7 * a + 7] / d**nu
        return out


def detect_arcs(plant: Pontryagin, step: Solved) -> tuple[tuple[int, ...], list[float]]:
    """Modes and switching times of a converged clipped solution."""
    m = plant.model
    t = dense_grid(step.t, plant.method.dense_points)
    y = step(t)
    uf = plant.u_free(y[1], y[3])
    mode = np.where(uf > m.u_max, 1, np.where(uf < m.u_min, -1, 0))
    modes, taus = [int(mode[0])], []
    for i in np.nonzero(np.diff(mode))[0]:
        new = int(mode[i + 1])
        if new and modes[-1]:
            return (), []  # limit to limit within one grid interval: leave it to the clip
        lim = m.u_max if (new or modes[-1]) > 0 else m.u_min

        def gap(tt, lim=lim):
            yy = step(np.atleast_1d(tt))
            return float(plant.u_free(yy[1, 0], yy[3, 0]) - lim)

        taus.append(float(scipy.optimize.brentq(gap, t[i], t[i + 1], xtol=1e-14)))
        modes.append(new)
    return tuple(modes), taus


def solve_arcs(
    plant: Pontryagin, step: Solved, T: float, tol: float, max_nodes: int, chain: Chain
) -> ArcSolution | None:
    """Polish with the multi-arc formulation; None if no limit is active (or the structure is
    unusable), a solution (possibly not converged) otherwise."""
    modes, taus = detect_arcs(plant, step)
    tau = np.array([0.0, *taus, T])
    if len(modes) < 2 or np.any(np.diff(tau) <= plant.method.min_gap * T):
        return None
    arcs = Arcs(plant=plant, modes=modes, T=T)
    # one normalised mesh for all arcs: the union of the step mesh mapped into every arc
    parts = [np.linspace(0.0, 1.0, 41)]
    for j in range(arcs.k):
        tj = step.t[(step.t >= tau[j]) & (step.t <= tau[j + 1])]
        parts.append((tj - tau[j]) / (tau[j + 1] - tau[j]))
    s = merge_meshes(1.0, *parts, min_gap=plant.method.min_gap)
    Y = np.concatenate(
        [step(tau[j] + s * (tau[j + 1] - tau[j])) / plant.scale[:, None] for j in range(arcs.k)]
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        raw = scipy.integrate.solve_bvp(
            arcs.fun,
            arcs.bc,
            s,
            Y,
            p=np.asarray(taus),
            fun_jac=arcs.fun_jac,
            bc_jac=arcs.bc_jac,
            tol=tol,
            max_nodes=max(max_nodes, s.size + 1),
            bc_tol=tol,
        )
    chain.iterations += raw.niter
    chain.solves += 1
    tau_new = arcs.taus(raw.p)
    if np.any(np.diff(tau_new) <= 0):
        return None  # an arc collapsed: the structure was wrong
    return ArcSolution(raw=raw, arcs=arcs, tau=tau_new)
