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
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from ocp import Collocation, DirectSolver, J2Problem, PendulumModel, solve_indirect
from ocp._mesh import _lagrange_coeffs  # the transcription's own Lagrange basis
from ocp._transcription import initial_mesh  # and its own mesh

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
_IPOPT_WARM = dict(
    _IPOPT,
    warm_start_init_point="yes",
    warm_start_bound_push=1e-9,
    warm_start_mult_bound_push=1e-9,
    mu_init=1e-7,
)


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
        sc = _lagrange_coeffs(tau)
        C = np.array([np.polyder(np.poly1d(sc[r]))(pts) for r in range(d + 1)])
        gq, gw = np.polynomial.legendre.leggauss(2 * d)
        cc = _lagrange_coeffs(pts)
        B = np.array([np.polyint(np.poly1d(cc[j]))(1.0) for j in range(d)])  # Radau weights
        return cls(d, tau, C, sc, cc, 0.5 * (gq + 1.0), 0.5 * gw, B)

    def state_basis(self, s: np.ndarray) -> np.ndarray:
        return np.vander(np.atleast_1d(s), self.d + 1) @ self.sc.T

    def control_basis(self, s: np.ndarray) -> np.ndarray:
        return np.vander(np.atleast_1d(s), self.d) @ self.cc.T


def phase_meshes(N: int, method: Collocation | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The two normalised phase meshes of our transcription with ``N`` intervals."""
    return initial_mesh(replace(method or Collocation(), intervals=N))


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

    def __init__(
        self, tab: Table, edges: np.ndarray, Xint: np.ndarray, Vint: np.ndarray, mg: float
    ):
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
        opti.subject_to(self.p_sign * X[1, 1 : self.switch_node] >= 0)  # phase 1: q̇0 q̇ >= 0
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
        t = (e[:-1, None] + h[:, None] * self.tab.tau[None, : self.d]).ravel()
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


# ---------------------------------------------------------------------------------------------
# rockit
# ---------------------------------------------------------------------------------------------
def rockit_version() -> str | None:
    """rockit's version, or None if it cannot be imported."""
    try:
        import rockit
    except Exception:  # any import failure means: not available
        return None
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("rockit-meco")
    except PackageNotFoundError:
        return getattr(rockit, "__version__", "unknown")


def _exact_cost_matrices(tab: Table, N: int, stride: int, starts: np.ndarray):
    """Sparse maps from stacked state nodes / control values to the 2d Gauss points."""
    d, nq = tab.d, tab.gq.size
    Sq, Cq = tab.state_basis(tab.gq), tab.control_basis(tab.gq)
    rx = [starts[k] + r for k in range(N) for i in range(nq) for r in range(d + 1)]
    cx = [k * nq + i for k in range(N) for i in range(nq) for r in range(d + 1)]
    vx = [Sq[i, r] for k in range(N) for i in range(nq) for r in range(d + 1)]
    rv = [k * d + j for k in range(N) for i in range(nq) for j in range(d)]
    cv = [k * nq + i for k in range(N) for i in range(nq) for j in range(d)]
    vv = [Cq[i, j] for k in range(N) for i in range(nq) for j in range(d)]
    n_rows = int(starts[-1]) + stride + (1 if stride == d else 0)
    MX_ = ca.DM(ca.Sparsity.triplet(n_rows, N * nq, rx, cx), vx)
    MV_ = ca.DM(ca.Sparsity.triplet(N * d, N * nq, rv, cv), vv)
    return MX_, MV_


class _OptiWarm:
    """Primal + dual warm start of a ``casadi.Opti`` whose states and controls scale with q̇0
    (every variable except the time variables ``fixed``), with a first cold solve."""

    def _init_warm(self, opti: ca.Opti, fixed: list) -> None:
        self.opti = opti
        idx: set[int] = set()
        for e in fixed:
            idx.update(int(i) for i in ca.jacobian(e, opti.x).sparsity().get_col())
        self._scaled = np.setdiff1d(np.arange(opti.nx), sorted(idx))
        self.prev: dict | None = None
        self.first: dict | None = None
        self._warm_solver = False

    def _start(self, qdot0: float, scale: float, chain_start: bool) -> None:
        base = self.first if chain_start else self.prev
        if base is None:
            return
        r = qdot0 / base["qdot0"]  # the problem is odd in q̇0 and exactly linear at γ = 0
        x = base["x"].copy()
        x[self._scaled] *= r
        ca.Opti.set_initial(self.opti, self.opti.x, x)
        ca.Opti.set_initial(self.opti, self.opti.lam_g, base["lam_g"] * r * scale / base["scale"])
        if not self._warm_solver:
            ca.Opti.solver(
                self.opti, "ipopt", {"print_time": False, "error_on_fail": False}, dict(_IPOPT_WARM)
            )
            self._warm_solver = True

    def _finish(self, sol, qdot0: float, scale: float, chain_start: bool) -> tuple[bool, str]:
        raw = str(self.opti.stats().get("return_status"))
        ok = raw == "Solve_Succeeded"
        self.prev = (
            {
                "x": np.asarray(sol.value(self.opti.x)).ravel(),
                "lam_g": np.asarray(sol.value(self.opti.lam_g)).ravel(),
                "qdot0": qdot0,
                "scale": scale,
            }
            if ok
            else None
        )
        if chain_start and ok:
            self.first = self.prev
        return ok, raw

    def sweep(self, gammas: Sequence[float], qdot0s: Sequence[float]) -> list[CaseResult]:
        out = []
        for v in qdot0s:
            for i, g in enumerate(sorted(gammas)):
                out.append(self.solve(g, v, chain_start=i == 0))
        return out


class RockitMatched(_OptiWarm):
    """Our transcription built by rockit: two stages split at the free switch time, each a
    ``DirectCollocation(degree=5, scheme="radau")`` on the graded mesh (``FunctionGrid``),
    the control an algebraic variable (one value per collocation point, interpolated through
    them as ours). rockit's ``integral`` uses the collocation weights, so the exact 2d-point
    Gauss cost, the J1 cost-to-go, the initial state, the switch condition and the sign of q̇
    in phase 1 are added on the underlying ``casadi.Opti``; the first solve is cold, every
    later one warm-started primal + dual through it."""

    def __init__(self, model: PendulumModel, N: int, d: int = DEGREE, T: float = HORIZON):
        from rockit import DirectCollocation, FreeTime, Ocp
        from rockit.sampling_method import FunctionGrid

        self.model, self.T, self.d = model, T, d
        tab = self.tab = Table.radau(d)
        meshes = phase_meshes(N)
        ocp = self.ocp = Ocp()
        s1 = ocp.stage(t0=0, T=FreeTime(0.3 * T))
        s2 = ocp.stage(t0=FreeTime(0.3 * T), T=FreeTime(0.7 * T))
        ocp.subject_to(s2.t0 == s1.tf)
        ocp.subject_to(s2.t0 + s2.T == T)
        for st, e in zip((s1, s2), meshes, strict=True):
            q, qd, v = st.state(), st.state(), st.algebraic()
            st.set_der(q, qd)
            st.set_der(qd, (model.mgl * q - model.mg * v) / model.I)
            st.method(
                DirectCollocation(
                    N=e.size - 1,
                    degree=d,
                    scheme="radau",
                    grid=FunctionGrid(lambda n, e=e: list(e)),
                )
            )
        ocp.solver("ipopt", {"print_time": False, "error_on_fail": False, "ipopt": dict(_IPOPT)})
        aug = ocp._transcribed  # transcribes (rockit works on a copy)
        opti = aug._method.opti
        self.p_gamma, self.p_qdot0 = opti.parameter(), opti.parameter()
        self.p_sign, self.p_scale = opti.parameter(), opti.parameter()
        J = 0
        self.stages = []
        for st in aug._stages:
            me = st._method
            Nk = me.N
            Xall = ca.horzcat(*[ca.horzcat(me.X[k], me.xr[k][0]) for k in range(Nk)])
            Vall = ca.horzcat(*[me.Zc[k][0] for k in range(Nk)])
            h = ca.diff(me.control_grid, 1, 1)  # 1 x N
            starts = np.arange(Nk) * (d + 1)
            MXq, MVq = _exact_cost_matrices(tab, Nk, d + 1, starts)
            nq = tab.gq.size
            Xq, Vq = ca.mtimes(Xall, MXq[: (d + 1) * Nk, :]), ca.mtimes(Vall, MVq)
            w = ca.reshape(ca.repmat(h, nq, 1), 1, Nk * nq) * ca.DM(np.tile(tab.gw, Nk)).T
            J = J + ca.sum2(w * (Vq**2 + self.p_gamma * (Xq[1, :] * Vq) ** 2))
            self.stages.append(me)
        m1, m2 = self.stages
        xT = m2.X[-1]
        J = J + ca.mtimes([xT.T, ca.DM(model.lqr(0.0).P), xT])
        self.J = J
        ca.Opti.subject_to(opti, m1.X[0] == ca.vertcat(0, self.p_qdot0))
        ca.Opti.subject_to(opti, m2.X[0] == m1.X[-1])
        ca.Opti.subject_to(opti, m1.X[-1][1] == 0)
        qd1 = ca.horzcat(*[m1.xr[k][0][1, :] for k in range(m1.N)])
        ca.Opti.subject_to(opti, self.p_sign * qd1[:-1] >= 0)  # every phase-1 point but the switch
        self.ts = m1.control_grid[-1]
        ca.Opti.subject_to(opti, opti.bounded(1e-3 * T, self.ts, 0.9 * T))
        opti.minimize(self.p_scale * J)
        ca.Opti.solver(opti, "ipopt", {"print_time": False, "error_on_fail": False}, dict(_IPOPT))
        self._init_warm(opti, [m1.T, m2.T, m2.t0])
        # the LQR trajectory as the first primal guess
        traj, ts = lqr_trajectory(model, 1.0)
        self._lqr = traj, ts

    def _lqr_guess(self, qdot0: float) -> None:
        traj, ts = self._lqr
        opti = self.opti
        ca.Opti.set_initial(opti, self.stages[0].T, ts)
        ca.Opti.set_initial(opti, self.stages[1].t0, ts)
        ca.Opti.set_initial(opti, self.stages[1].T, self.T - ts)
        for me, (a, b) in zip(self.stages, ((0.0, ts), (ts, self.T)), strict=True):
            e = a + (b - a) * _normalised_grid(me)
            for k in range(me.N):
                hk = e[k + 1] - e[k]
                tk = e[k] + hk * self.tab.tau
                x, v = traj(tk)
                ca.Opti.set_initial(opti, me.X[k], qdot0 * x[0])
                ca.Opti.set_initial(opti, me.xr[k][0], qdot0 * x[1:].T)
                ca.Opti.set_initial(opti, me.Zc[k][0], qdot0 * v[None, 1:])
            x, _ = traj(np.array([e[-1]]))
            ca.Opti.set_initial(opti, me.X[-1], qdot0 * x[0])

    def solve(self, gamma: float, qdot0: float, *, chain_start: bool = False) -> CaseResult:
        opti = self.opti
        scale = 1.0 / self.model.lqr(0.0).cost(qdot0)
        opti.set_value(self.p_gamma, gamma)
        opti.set_value(self.p_qdot0, qdot0)
        opti.set_value(self.p_sign, math.copysign(1.0, qdot0))
        opti.set_value(self.p_scale, scale)
        if self.first is None and self.prev is None:
            self._lqr_guess(qdot0)
        else:
            self._start(qdot0, scale, chain_start)
        sol = ca.Opti.solve(opti)
        ok, raw = self._finish(sol, qdot0, scale, chain_start)
        ts = float(sol.value(self.ts))
        Xs, Vs, es = [], [], []
        for me in self.stages:
            Xs.append(
                np.stack(
                    [
                        np.c_[
                            np.asarray(sol.value(me.X[k])).reshape(2, 1),
                            np.asarray(sol.value(me.xr[k][0])).reshape(2, -1),
                        ].T
                        for k in range(me.N)
                    ]
                )
            )
            Vs.append(np.stack([np.asarray(sol.value(me.Zc[k][0])).ravel() for k in range(me.N)]))
            es.append(np.asarray(sol.value(me.control_grid)).ravel())
        edges = np.r_[es[0][:-1], es[1]]
        traj = PolyTrajectory(
            self.tab, edges, np.concatenate(Xs), np.concatenate(Vs), self.model.mg
        )
        return CaseResult(gamma, qdot0, float(sol.value(self.J)), ok, ts, traj, raw)


def _normalised_grid(me) -> np.ndarray:
    """The normalised control grid of a rockit stage (its FunctionGrid at T = 1, t0 = 0)."""
    return np.asarray(me.time_grid.normalized(me.N), dtype=float)


class RockitStandard(_OptiWarm):
    """rockit's standard formulation: one stage on [0, T], uniform grid, piecewise-constant
    control, multiple shooting (RK4, one step per interval), the cost as ``integral`` plus the
    J1 cost-to-go. The first solve is cold, later ones warm-started primal + dual."""

    def __init__(self, model: PendulumModel, N: int, T: float = HORIZON):
        from rockit import MultipleShooting, Ocp

        self.model, self.T, self.N = model, T, N
        ocp = self.ocp = Ocp(T=T)
        q, qd, v = ocp.state(), ocp.state(), ocp.control()
        self.gamma, self.qdot0, self.scale = ocp.parameter(), ocp.parameter(), ocp.parameter()
        ocp.set_der(q, qd)
        ocp.set_der(qd, (model.mgl * q - model.mg * v) / model.I)
        P = model.lqr(0.0).P
        xT = ca.vertcat(ocp.at_tf(q), ocp.at_tf(qd))
        self.J_expr = ocp.integral(v**2 + self.gamma * (qd * v) ** 2) + ca.mtimes(
            [xT.T, ca.DM(P), xT]
        )
        ocp.add_objective(self.scale * self.J_expr)
        ocp.subject_to(ocp.at_t0(q) == 0)
        ocp.subject_to(ocp.at_t0(qd) == self.qdot0)
        ocp.method(MultipleShooting(N=N))
        ocp.solver("ipopt", {"print_time": False, "error_on_fail": False, "ipopt": dict(_IPOPT)})
        for p, val in ((self.gamma, 0.0), (self.qdot0, 1.0), (self.scale, 1.0)):
            ocp.set_value(p, val)
        self.q, self.qd, self.v = q, qd, v
        aug = ocp._transcribed
        self._init_warm(aug._method.opti, [])
        self.started = False

    def solve(self, gamma: float, qdot0: float, *, chain_start: bool = False) -> CaseResult:
        ocp = self.ocp
        scale = 1.0 / self.model.lqr(0.0).cost(qdot0)
        ocp.set_value(self.gamma, gamma)
        ocp.set_value(self.qdot0, qdot0)
        ocp.set_value(self.scale, scale)
        if self.started:
            self._start(qdot0, scale, chain_start)
        self.started = True
        sol = ocp.solve()
        ok, raw = self._finish(sol.sol if hasattr(sol, "sol") else sol, qdot0, scale, chain_start)
        J = float(sol.value(self.J_expr))
        t, x1 = sol.sample(self.q, grid="control")
        _, x2 = sol.sample(self.qd, grid="control")
        _, u = sol.sample(self.v, grid="control")
        x = np.c_[x1, x2]
        mg = self.model.mg

        def traj(tt, t=t, x=x, u=u):
            tt = np.atleast_1d(np.asarray(tt, dtype=float))
            k = np.clip(np.searchsorted(t, tt, side="right") - 1, 0, t.size - 2)
            xs = np.c_[np.interp(tt, t, x[:, 0]), np.interp(tt, t, x[:, 1])]
            return xs, u[k] * mg

        # first zero of q̇, linear between the grid points (O(h²), as the states here)
        qd_t = x[:, 1] * np.sign(qdot0)
        i = int(np.argmax(qd_t <= 0))
        ts = math.nan
        if qd_t[i] <= 0 and i > 0:
            ts = float(t[i - 1] + (t[i] - t[i - 1]) * qd_t[i - 1] / (qd_t[i - 1] - qd_t[i]))
        return CaseResult(gamma, qdot0, J, ok, ts, traj, raw)


# ---------------------------------------------------------------------------------------------
# ours and solve_bvp as tools
# ---------------------------------------------------------------------------------------------
class Ours:
    """:class:`ocp.DirectSolver` with every gate, continuation in γ; with ``similarity`` (its
    default) the cases that the exact similarity map answers are derived, not solved."""

    def __init__(self, model: PendulumModel, N: int, *, similarity: bool = True):
        self.solver = DirectSolver(model, Collocation(intervals=N))
        self.similarity = similarity
        self.results: list = []

    def sweep(self, gammas, qdot0s) -> list[CaseResult]:
        self.results = self.solver.sweep(gammas, qdot0s, similarity=self.similarity)
        return [
            CaseResult(
                r.problem.gamma, r.problem.qdot0, r.cost, r.ok, r.t_switch, r, r.status.value
            )
            for r in self.results
        ]


class Indirect:
    """:func:`ocp.solve_indirect` continued in γ: each solve seeded with the previous γ."""

    def __init__(self, model: PendulumModel, tol: float = 1e-8):
        self.model, self.tol = model, tol
        self.results: list = []

    def sweep(self, gammas, qdot0s) -> list[CaseResult]:
        out, self.results = [], []
        for v in qdot0s:
            prev = None
            for g in sorted(gammas):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    r = solve_indirect(
                        J2Problem(gamma=g, qdot0=v, model=self.model),
                        horizon=HORIZON,
                        seed=prev,
                        tol=self.tol,
                    )
                self.results.append(r)
                out.append(CaseResult(g, v, r.cost, r.ok, r.t_switch, r, r.status.value))
                prev = r if r.ok else prev
        return out


#: name -> (factory(model, N), matched transcription?)
def tool_factories(
    N: int, *, with_rockit: bool, rockit_std_N: int | None = None, bvp_tol: float = 1e-8
) -> dict[str, tuple[Callable, bool]]:
    tools: dict[str, tuple[Callable, bool]] = {
        "ours": (lambda m: Ours(m, N), True),
        "ours-each": (lambda m: Ours(m, N, similarity=False), True),
        "opti": (lambda m: OptiTranscription(m, N), True),
    }
    if with_rockit:
        tools["rockit"] = (lambda m: RockitMatched(m, N), True)
        tools["rockit-std"] = (lambda m: RockitStandard(m, rockit_std_N or N), False)
    tools["bvp"] = (lambda m: Indirect(m, bvp_tol), False)
    return tools


def timed(fn: Callable):
    """``(result, cpu seconds, wall seconds)`` of ``fn()``."""
    c0, w0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c0, time.perf_counter() - w0


def run_tool(name: str, factory: Callable, model: PendulumModel, gammas, qdot0s) -> SweepRun:
    """Build one tool and run the sweep, timing both (CPU and wall)."""
    tool, bc, bw = timed(lambda: factory(model))
    cases, sc, sw = timed(lambda: tool.sweep(gammas, qdot0s))
    return SweepRun(name, bc, bw, sc, sw, cases)


def reference(model: PendulumModel, N: int, gammas, qdot0s) -> dict[tuple[float, float], object]:
    """Our solver on 4x the intervals, every gate: ``(γ, q̇0) -> OCPResult``."""
    res = DirectSolver(model, Collocation(intervals=4 * N)).sweep(gammas, qdot0s)
    bad = [r.message for r in res if not r.ok]
    if bad:
        raise RuntimeError(f"reference solve not optimal: {bad[0]}")
    return {(r.problem.gamma, r.problem.qdot0): r for r in res}


def max_rel_error(cases: list[CaseResult], ref: dict) -> float:
    """max |J - J_ref| / J_ref over the cases; inf if any case failed."""
    if not all(c.ok for c in cases):
        return math.inf
    return max(
        abs(c.J - ref[(c.gamma, c.qdot0)].cost) / ref[(c.gamma, c.qdot0)].cost for c in cases
    )


def compare(
    model: PendulumModel,
    N: int,
    repeat: int,
    *,
    gammas=GAMMAS,
    qdot0s=QDOT0,
    with_rockit: bool = True,
    rockit_std_N: int | None = None,
):
    """Interleaved repetitions of every tool on the sweep; returns (runs by tool, reference)."""
    tools = tool_factories(N, with_rockit=with_rockit, rockit_std_N=rockit_std_N)
    runs: dict[str, list[SweepRun]] = {k: [] for k in tools}
    for _ in range(repeat):
        for name, (factory, _) in tools.items():
            runs[name].append(run_tool(name, factory, model, gammas, qdot0s))
    ref = reference(model, N, gammas, qdot0s)
    return runs, ref, {k: v[1] for k, v in tools.items()}


def table(runs: dict[str, list[SweepRun]], ref: dict, matched: dict[str, bool]) -> str:
    """The Markdown table: medians over the repetitions, CPU time (wall in parentheses); the
    ratios are (build + sweep) CPU of the tool over that of ours (< 1: faster than ours), as
    shipped (cases derived by similarity) and, where it ran, with every case solved."""
    med = statistics.median

    def total(name: str) -> float:
        return med(r.build_cpu + r.sweep_cpu for r in runs[name])

    bases = [b for b in ("ours", "ours-each") if b in runs]
    head = " | ".join(f"time ratio to {b}" for b in bases)
    lines = [
        f"| tool | build s | sweep s (median) | per-case ms | max \\|ΔJ\\|/J | {head} |",
        "|---|---|---|---|---|" + "---|" * len(bases),
    ]
    for name, rs in runs.items():
        n = len(rs[0].cases)
        b, bw = med(r.build_cpu for r in rs), med(r.build_wall for r in rs)
        s, sw = med(r.sweep_cpu for r in rs), med(r.sweep_wall for r in rs)
        err = max(max_rel_error(r.cases, ref) for r in rs)
        fails = sum(not c.ok for r in rs for c in r.cases)
        agrees = err <= MATCH_TOL
        ratios = []
        for base in bases:
            if name == base:
                ratios.append("1")
            elif agrees and matched[name]:
                ratios.append(f"{(b + s) / total(base):.2f}")
            elif agrees:
                ratios.append(f"{(b + s) / total(base):.2f} (not the same transcription)")
            else:
                ratios.append("— (J does not agree)")
        err_s = f"{err:.1e}" if math.isfinite(err) else f"{fails} failed"
        lines.append(
            f"| {name} | {b:.3f} ({bw:.3f}) | {s:.3f} ({sw:.3f}) | "
            f"{1e3 * s / n:.1f} | {err_s} | {' | '.join(ratios)} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="interleaved repetitions")
    ap.add_argument("--intervals", type=int, default=50, help="mesh intervals N")
    args = ap.parse_args(argv)
    ver = rockit_version()
    if ver is None:
        print("rockit is not importable (pip install '.[bench]'): its rows are skipped")
    runs, ref, matched = compare(
        PendulumModel(), args.intervals, args.repeat, with_rockit=ver is not None
    )
    print(
        f"{len(GAMMAS) * len(QDOT0)} cases, N = {args.intervals}, repeat = {args.repeat}; "
        "CPU s (wall s)"
    )
    print(table(runs, ref, matched))


if __name__ == "__main__":
    main()
