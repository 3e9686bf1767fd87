"""The paper's J2 sweep solved by our DirectSolver and by what a user would pick instead.

Run: ``python benchmarks/bench_tools.py [--repeat R] [--intervals N]`` (from the repository root)

Tools (all in this process, serial, interleaved: repetition r runs every tool once before
repetition r + 1 starts, so a load change on the machine hits every tool alike):

- ``ours``: :class:`ocp.DirectSolver` with every quality gate on, continuation in γ per q̇0
  (``DirectSolver.sweep``, as the sweep engine runs a chain);
- ``opti``: a hand-written ``casadi.Opti`` of the same transcription (two phases split at the
  free switch time ``q̇(t_s) = 0``, the same graded mesh, Radau degree 5, one control value per
  collocation point, the running cost integrated exactly with 2d Gauss points, the J1
  cost-to-go), built once, parametric in γ and q̇0, warm-started primal + dual, no gates;
- ``rockit``: the same transcription built by rockit (two stages, ``FunctionGrid`` with the
  graded mesh, Radau degree 5, the control as an algebraic variable so that it has one value
  per collocation point); the exact cost quadrature and the primal + dual warm start go
  through the underlying ``casadi.Opti``;
- ``rockit-std``: rockit's standard formulation (one stage, uniform grid, piecewise-constant
  control, multiple shooting with RK4, ``integral`` cost), warm-started primal + dual; its J
  error falls as N⁻², so it is reported with its error and excluded from matched ratios;
- ``bvp``: :func:`ocp.solve_indirect` (``scipy.integrate.solve_bvp``) continued in γ, each
  solve seeded with the previous γ.

Every J is compared with a reference: our solver on a mesh with 4x the intervals (all gates
passed). A speed ratio is printed only for tools whose J agrees with the reference to 1e-6.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from fitting import fit_regulator
from ocp import Collocation, DirectSolver, J2Problem, PendulumModel, solve_indirect

GAMMAS: list[float] = [float(g) for g in range(0, 701, 100)]
#: experiments/paper.yaml, sweep.qdot0
QDOT0: list[float] = [0.9, -0.9, 0.8, -0.8, 0.5, -0.5]
HORIZON = 5.0
DEGREE = 5
#: |ΔJ|/J below which a tool counts as matched (our refinement gate is 1e-7)
MATCH_TOL = 1e-6
_IPOPT = {
    "print_level": 0,
    "sb": "yes",
    "mu_strategy": "adaptive",
    "nlp_scaling_method": "none",
    "tol": 1e-10,
    "max_iter": 500,
    "acceptable_iter": 0,
}
_IPOPT_WARM = dict(_IPOPT, warm_start_init_point="yes", warm_start_bound_push=1e-9,
                   warm_start_mult_bound_push=1e-9, mu_init=1e-7)


# ---------------------------------------------------------------------------------------------
# results common to every tool
# ---------------------------------------------------------------------------------------------
@dataclass
class CaseResult:
    """One solved case: its J, whether the tool reported success, and a trajectory."""

    gamma: float
    qdot0: float
    J: float
    ok: bool
    t_switch: float = math.nan
    traj: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None
    status: str = ""


@dataclass
class SweepRun:
    """Timings and results of one tool's sweep."""

    tool: str
    build_cpu: float
    build_wall: float
    sweep_cpu: float
    sweep_wall: float
    cases: list[CaseResult] = field(default_factory=list)


def _lagrange(nodes: np.ndarray) -> np.ndarray:
    """Power-basis coefficients (highest power first) of the Lagrange polynomials."""
    n = nodes.size
    out = np.empty((n, n))
    for r in range(n):
        p = np.poly1d([1.0])
        for s in range(n):
            if s != r:
                p *= np.poly1d([1.0, -nodes[s]]) / (nodes[r] - nodes[s])
        c = p.coeffs
        out[r] = np.r_[np.zeros(n - c.size), c]
    return out


@dataclass(frozen=True)
class Table:
    """Radau table on [0, 1]: state nodes ``tau`` (0 and the d points), derivative matrix ``C``,
    exact-cost Gauss rule (2d points) and the state / control bases there."""

    d: int
    tau: np.ndarray
    C: np.ndarray
    sc: np.ndarray
    cc: np.ndarray
    gq: np.ndarray
    gw: np.ndarray
    B: np.ndarray

    @classmethod
    def radau(cls, d: int) -> Table:
        pts = np.asarray(ca.collocation_points(d, "radau"), dtype=float)
        tau = np.r_[0.0, pts]
        sc = _lagrange(tau)
        C = np.array([np.polyder(np.poly1d(sc[r]))(pts) for r in range(d + 1)])
        gq, gw = np.polynomial.legendre.leggauss(2 * d)
        cc = _lagrange(pts)
        B = np.array([np.polyint(np.poly1d(cc[j]))(1.0) for j in range(d)])  # Radau weights
        return cls(d, tau, C, sc, cc, 0.5 * (gq + 1.0), 0.5 * gw, B)

    def state_basis(self, s: np.ndarray) -> np.ndarray:
        return np.vander(np.atleast_1d(s), self.d + 1) @ self.sc.T

    def control_basis(self, s: np.ndarray) -> np.ndarray:
        return np.vander(np.atleast_1d(s), self.d) @ self.cc.T


def graded(n: int, ratio: float, dense_at: str, ramp: float = 1.0) -> np.ndarray:
    """``n + 1`` points on [0, 1], widths growing geometrically to ``ratio`` over the first
    ``ramp`` share of the intervals (the mesh of ``Collocation(grading=ratio)``)."""
    n_ramp = max(2, round(ramp * n))
    if n == 1 or ratio == 1.0:
        w = np.ones(n)
    else:
        w = np.minimum(ratio ** (np.arange(n) / (min(n_ramp, n) - 1)), ratio)
    if dense_at == "end":
        w = w[::-1]
    e = np.r_[0.0, np.cumsum(w)]
    return e / e[-1]


def phase_meshes(N: int, method: Collocation | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The two normalised phase meshes of our transcription with ``N`` intervals."""
    m = method or Collocation()
    N1 = max(1, min(N - 1, round(m.switch_share * N)))
    return (graded(N1, m.grading, "end"), graded(N - N1, m.grading, "start", ramp=0.5))


def lqr_trajectory(model: PendulumModel, qdot0: float):
    """The J1 closed loop from (0, qdot0): ``t -> (x (n, 2), v = u/mg (n,))`` and its first
    zero of q̇ (critically damped at δ = 0)."""
    g = model.lqr(0.0)
    Acl = model.A + model.B @ np.array([[g.K, g.D]])
    lam = float(np.real(np.linalg.eigvals(Acl)).mean())
    x0 = np.array([0.0, qdot0])
    nil = (Acl - lam * np.eye(2)) @ x0

    def traj(t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        x = np.exp(lam * t)[:, None] * (x0[None, :] + t[:, None] * nil[None, :])
        return x, x @ np.array([g.K, g.D]) / model.mg

    # qdot(t) = e^{λt} (qdot0 + t nil_2) = 0
    ts = -qdot0 / nil[1] if nil[1] * qdot0 < 0 else 0.25 * HORIZON
    return traj, float(ts)


class PolyTrajectory:
    """Evaluate a collocation solution: states (degree d) and controls (through the d points)
    per interval, on absolute interval edges."""

    def __init__(self, tab: Table, edges: np.ndarray, Xint: np.ndarray, Vint: np.ndarray,
                 mg: float):
        self.tab, self.edges, self.Xint, self.Vint, self.mg = tab, edges, Xint, Vint, mg

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k = np.clip(np.searchsorted(self.edges, t, side="right") - 1, 0, len(self.edges) - 2)
        s = (t - self.edges[k]) / (self.edges[k + 1] - self.edges[k])
        Sb = self.tab.state_basis(s)
        Cb = self.tab.control_basis(s)
        x = np.einsum("nr,nri->ni", Sb, self.Xint[k])
        v = np.einsum("nj,nj->n", Cb, self.Vint[k])
        return x, v * self.mg


# ---------------------------------------------------------------------------------------------
# hand-written casadi.Opti of our transcription
# ---------------------------------------------------------------------------------------------
class OptiTranscription:
    """Our two-phase Radau transcription written directly in ``casadi.Opti``.

    Decision variables: ``X`` (2 x n_nodes) at the interval starts and collocation points,
    ``V`` = u/mg at the collocation points, the switch time ``ts``. Parameters: γ, q̇0, its sign
    and the cost scale 1/J_LQR(q̇0) (the same scaling as ours, so IPOPT's tolerance means the
    same). Built once; each solve sets parameters and the primal + dual start.
    """

    def __init__(self, model: PendulumModel, N: int, d: int = DEGREE, T: float = HORIZON):
        self.model, self.T = model, T
        tab = self.tab = Table.radau(d)
        e1, e2 = phase_meshes(N)
        N1 = e1.size - 1
        self.N, self.N1, self.d, self.e1, self.e2 = N, N1, d, e1, e2
        dtau = np.r_[np.diff(e1), np.diff(e2)]
        start = np.arange(N) * d
        n_nodes = N * d + 1
        self.start, self.n_nodes = start, n_nodes
        col = (start[:, None] + 1 + np.arange(d)[None, :]).ravel()
        self.col = col
        self.switch_node = int(start[N1])

        opti = self.opti = ca.Opti()
        X = self.X = opti.variable(2, n_nodes)
        V = self.V = opti.variable(1, N * d)
        ts = self.ts = opti.variable()
        self.p_gamma, self.p_qdot0 = opti.parameter(), opti.parameter()
        self.p_sign, self.p_scale = opti.parameter(), opti.parameter()
        h = ca.vertcat(ca.DM(dtau[:N1]) * ts, ca.DM(dtau[N1:]) * (T - ts)).T  # 1 x N
        hcol = ca.reshape(ca.repmat(h, d, 1), 1, N * d)
        rows = [start[k] + r for k in range(N) for j in range(d) for r in range(d + 1)]
        cols = [k * d + j for k in range(N) for j in range(d) for r in range(d + 1)]
        vals = [tab.C[r, j] for k in range(N) for j in range(d) for r in range(d + 1)]
        M = ca.DM(ca.Sparsity.triplet(n_nodes, N * d, rows, cols), vals)
        Xc = X[:, col]
        m = model
        f = ca.vertcat(Xc[1, :], (m.mgl * Xc[0, :] - m.mg * V) / m.I)
        # collocation equations first: their multipliers are the first 2 N d entries of lam_g
        opti.subject_to(ca.vec(ca.mtimes(X, M) - f * ca.repmat(hcol, 2, 1)) == 0)
        self.n_col_eq = 2 * N * d
        opti.subject_to(X[0, 0] == 0)
        opti.subject_to(X[1, 0] == self.p_qdot0)
        opti.subject_to(self.p_sign * X[1, 1:self.switch_node] >= 0)  # phase 1: q̇0 q̇ >= 0
        opti.subject_to(X[1, self.switch_node] == 0)
        opti.subject_to(opti.bounded(1e-3 * T, ts, 0.9 * T))
        nq = tab.gq.size
        Sq, Cq = tab.state_basis(tab.gq), tab.control_basis(tab.gq)
        rx = [start[k] + r for k in range(N) for i in range(nq) for r in range(d + 1)]
        cx = [k * nq + i for k in range(N) for i in range(nq) for r in range(d + 1)]
        vx = [Sq[i, r] for k in range(N) for i in range(nq) for r in range(d + 1)]
        rv = [k * d + j for k in range(N) for i in range(nq) for j in range(d)]
        cv = [k * nq + i for k in range(N) for i in range(nq) for j in range(d)]
        vv = [Cq[i, j] for k in range(N) for i in range(nq) for j in range(d)]
        Xq = ca.mtimes(X, ca.DM(ca.Sparsity.triplet(n_nodes, N * nq, rx, cx), vx))
        Vq = ca.mtimes(V, ca.DM(ca.Sparsity.triplet(N * d, N * nq, rv, cv), vv))
        w = ca.reshape(ca.repmat(h, nq, 1), 1, N * nq) * ca.DM(np.tile(tab.gw, N)).T
        run = Vq**2 + self.p_gamma * (Xq[1, :] * Vq) ** 2
        P = m.lqr(0.0).P
        xT = X[:, -1]
        self.J = ca.sum2(w * run) + ca.mtimes([xT.T, ca.DM(P), xT])
        opti.minimize(self.p_scale * self.J)
        opti.solver("ipopt", {"print_time": False, "error_on_fail": False}, dict(_IPOPT_WARM))
        #: the last solution, and the last one at the smallest γ (start of the next chain)
        self.prev: dict | None = None
        self.first: dict | None = None

    def _guess(self, qdot0: float, scale: float) -> None:
        """Primal LQR trajectory and the duals of its costates ``λ = 2 P x`` (ν = -s B λ)."""
        traj, ts = lqr_trajectory(self.model, qdot0)
        tn = self.node_times(ts)
        X, _ = traj(tn)
        _, v = traj(tn[self.col])
        self.opti.set_initial(self.X, X.T)
        self.opti.set_initial(self.V, v[None, :])
        self.opti.set_initial(self.ts, ts)
        P = self.model.lqr(0.0).P
        lam = 2.0 * X[self.col] @ P
        lam_g = np.zeros(self.opti.ng)
        lam_g[: self.n_col_eq] = (-(scale * np.tile(self.tab.B, self.N))[:, None] * lam).ravel()
        self.opti.set_initial(self.opti.lam_g, lam_g)

    def node_times(self, ts: float) -> np.ndarray:
        e = np.r_[ts * self.e1[:-1], ts + (self.T - ts) * self.e2]
        h = np.diff(e)
        t = (e[:-1, None] + h[:, None] * self.tab.tau[None, :self.d]).ravel()
        return np.r_[t, self.T]

    def solve(self, gamma: float, qdot0: float, *, chain_start: bool = False) -> CaseResult:
        """Solve one case, warm-started from the previous solve (same q̇0), or, at the start
        of a chain, from the previous chain's start scaled to this q̇0 (exact at γ = 0), or
        from the LQR."""
        opti = self.opti
        scale = 1.0 / self.model.lqr(0.0).cost(qdot0)
        opti.set_value(self.p_gamma, gamma)
        opti.set_value(self.p_qdot0, qdot0)
        opti.set_value(self.p_sign, math.copysign(1.0, qdot0))
        opti.set_value(self.p_scale, scale)
        base = self.first if chain_start else self.prev
        if base is not None and np.sign(base["qdot0"]) != np.sign(qdot0):
            base = None
        if base is not None:
            r = qdot0 / base["qdot0"]
            x = base["x"].copy()
            x[:-1] *= r  # states and controls scale, ts (the last variable) does not
            opti.set_initial(opti.x, x)
            opti.set_initial(opti.lam_g, base["lam_g"] * r * scale / base["scale"])
        else:
            self._guess(qdot0, scale)
        sol = opti.solve()
        raw = str(opti.stats().get("return_status"))
        ok = raw == "Solve_Succeeded"
        xv = np.asarray(sol.value(opti.x)).ravel()
        lam = np.asarray(sol.value(opti.lam_g)).ravel()
        self.prev = {"x": xv, "lam_g": lam, "qdot0": qdot0, "scale": scale} if ok else None
        if chain_start and ok:
            self.first = self.prev
        J = float(sol.value(self.J))
        ts = float(sol.value(self.ts))
        Xn = np.asarray(sol.value(self.X)).reshape(2, -1).T
        Vn = np.asarray(sol.value(self.V)).ravel()
        return CaseResult(gamma, qdot0, J, ok, ts, self._traj(Xn, Vn, ts), raw)

    def _traj(self, X: np.ndarray, V: np.ndarray, ts: float) -> PolyTrajectory:
        e = np.r_[ts * self.e1[:-1], ts + (self.T - ts) * self.e2]
        Xint = X[self.start[:, None] + np.arange(self.d + 1)[None, :]]
        return PolyTrajectory(self.tab, e, Xint, V.reshape(self.N, self.d), self.model.mg)

    def sweep(self, gammas: Sequence[float], qdot0s: Sequence[float]) -> list[CaseResult]:
        out = []
        for v in qdot0s:
            for i, g in enumerate(sorted(gammas)):
                out.append(self.solve(g, v, chain_start=i == 0))
        return out
