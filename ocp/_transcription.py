"""The direct-collocation NLP of J2 for one mesh: built once, solved many times.

Decision variables ``z = (X, V, ts)``: the states at every node (``X``, 2 per node, node-major),
``x_cop`` at the collocation points (``V`` [m]) and the switching time ``ts``. Parameters
``p = (γ, δ, s)``, ``s`` the cost scale (``1 / J1``), so that a sweep only sets numbers, followed
by the normalised interval widths, so that meshes with the same number of intervals in each phase
share one compiled NLP.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import qdldl
import scipy.linalg as sla
import scipy.sparse as sps

from ocp._interpolants import PiecewisePolynomial
from ocp._kkt_structured import StructuredKKT
from ocp._mesh import CollocationTable, graded_mesh
from ocp._settings import Collocation
from ocp.model import PendulumModel, lqr_closed_form

__all__ = [
    "MeshSolver",
    "Transcription",
    "initial_mesh",
    "piecewise_solution",
    "split_intervals",
]

_IPOPT_COMMON = {
    "print_level": 0,
    "sb": "yes",
    "mu_strategy": "adaptive",
    "nlp_scaling_method": "none",
}


def initial_mesh(method: Collocation) -> tuple[np.ndarray, np.ndarray]:
    """Normalised interval edges of the two phases (before / after the switch)."""
    N = method.intervals
    N1 = max(1, min(N - 1, round(method.switch_share * N)))
    if method.phase_split:
        return (
            graded_mesh(N1, method.grading, dense_at="end"),
            graded_mesh(N - N1, method.grading, dense_at="start", ramp=0.5),
        )
    # a fixed uniform mesh, the two parts joined at T * switch_share
    return graded_mesh(N1, 1.0, dense_at="end"), graded_mesh(N - N1, 1.0, dense_at="start")


def split_intervals(edges: np.ndarray, which: np.ndarray) -> np.ndarray:
    """Bisect the intervals flagged in ``which``."""
    mids = 0.5 * (edges[:-1] + edges[1:])[which]
    return np.sort(np.r_[edges, mids])


def lqr_P_symbolic(m: PendulumModel, delta) -> ca.MX:
    """Riccati matrix of J1 from the closed form (6), as a CasADi expression of delta."""
    _, _, P11, P12, P22 = lqr_closed_form(m, delta, sqrt=ca.sqrt)
    return ca.vertcat(ca.horzcat(P11, P12), ca.horzcat(P12, P22))


def _triplets(shape: tuple[int, int], rows, cols, vals) -> ca.DM:
    """Sparse matrix from index arrays (flattened in C order: that order is the entries')."""
    rows, cols = np.ravel(rows).tolist(), np.ravel(cols).tolist()
    return ca.DM(ca.Sparsity.triplet(shape[0], shape[1], rows, cols), np.ravel(vals))


class Transcription:
    """The vectorised collocation NLP for one mesh.

    Parameters
    ----------
    model, method : PendulumModel, Collocation
        Plant and discretisation.
    box, nonlinear : bool
        Torque limits (11) as bounds on ``V``; ``sin q`` dynamics (1).
    edges : tuple of numpy.ndarray, optional
        Normalised interval edges of the two phases (default :func:`initial_mesh`).
    eager : bool
        Build the warm-start IPOPT solver now (the cold one is built on first use).
    """

    def __init__(
        self,
        model: PendulumModel,
        method: Collocation,
        *,
        box: bool,
        nonlinear: bool,
        edges: tuple[np.ndarray, np.ndarray] | None = None,
        eager: bool = True,
    ):
        t0 = time.perf_counter()
        self.model, self.method, self.box, self.nonlinear = model, method, box, nonlinear
        self.tab = CollocationTable.make(method.scheme, method.degree)
        self._layout(*(edges if edges is not None else initial_mesh(method)))
        z, X, V, h = self._variables()
        p = ca.MX.sym("p", 3)  # gamma, delta, cost scale
        g = self._defects(X, V, h)
        J = self._cost(X, V, h, gamma=p[0], delta=p[1])
        self.lbg = np.zeros(g.shape[0])
        self.ubg = np.zeros(g.shape[0])
        self.nlp = {"x": z, "p": ca.vertcat(p, self.p_mesh), "f": p[2] * J, "g": g}
        self._solvers: dict[bool, ca.Function] = {}
        self._hess: ca.Function | None = None
        self._newton: KKTNewton | None = None
        self.ng = g.shape[0]
        if eager:  # every sweep needs the warm-start solver; the cold one is built on demand
            self._solver(warm=True)
        self.build_time = time.perf_counter() - t0

    # -- builders ------------------------------------------------------------------------
    def _layout(self, e1: np.ndarray, e2: np.ndarray) -> None:
        """Intervals, nodes, and each node's phase and normalised position in it."""
        tab, d = self.tab, self.tab.degree
        N1 = e1.size - 1
        N = N1 + e2.size - 1
        self.N, self.N1, self.d = N, N1, d
        self.edges1, self.edges2 = e1, e2
        dtau = np.r_[np.diff(e1), np.diff(e2)]  # normalised widths
        self.dtau = dtau
        phase = np.r_[np.zeros(N1, int), np.ones(N - N1, int)]
        self.phase = phase
        radau = self.method.scheme == "radau"
        stride = d if radau else d + 1
        self.start_idx = np.arange(N) * stride
        self.col_idx = self.start_idx[:, None] + 1 + np.arange(d)[None, :]
        n_nodes = N * stride + 1
        self.n_nodes = n_nodes
        self.switch_node = int(self.start_idx[N1])
        pos = np.empty(n_nodes)
        node_phase = np.empty(n_nodes, int)
        starts = np.r_[e1[:-1], e2[:-1]]
        for k in range(N):
            sl = self.start_idx[k] + np.arange(d + 1)
            pos[sl[: d + 1]] = starts[k] + dtau[k] * tab.tau
            node_phase[sl] = phase[k]
        pos[-1], node_phase[-1] = 1.0, 1
        if radau:
            # the last Radau point of an interval is the next interval's start; the switch node
            # belongs to the end of phase 1 (pos 1) and to the start of phase 2 (pos 0).
            pos[self.start_idx[1:]] = starts[1:]
        pos[self.switch_node], node_phase[self.switch_node] = 1.0, 0
        self.node_pos, self.node_phase = pos, node_phase
        self.non_collocation_nodes = np.setdiff1d(np.arange(n_nodes), self.col_idx.ravel())
        # where a solution's interpolant evaluates those nodes (by time, the half-open
        # intervals [t_k, t_k+1) and the last one closed): an interval's start, or the end of
        # the last interval; the control basis there extrapolates from the collocation points
        miss = self.non_collocation_nodes
        at_start = np.searchsorted(self.start_idx, miss)
        is_start = (at_start < N) & (self.start_idx[np.minimum(at_start, N - 1)] == miss)
        self.non_collocation_interval = np.where(is_start, at_start, N - 1)
        self.non_collocation_basis = tab.control_basis(np.where(is_start, 0.0, 1.0))  # (m, d)
        #: quadrature weights of the collocation points per interval, tiled over the mesh
        self.col_weights = np.tile(tab.B, N)
        #: where a solution is sampled for its peak torque and power, with the nodes [s]
        self.dense_grid = np.linspace(0, self.method.horizon, 4001)

    def _variables(self):
        """``z`` and its views ``X`` (2 x n_nodes), ``V`` (1 x N d); interval lengths ``h``."""
        N, N1, n_nodes, d = self.N, self.N1, self.n_nodes, self.d
        nX, nV = 2 * n_nodes, N * d
        z = ca.MX.sym("z", nX + nV + 1)
        X = ca.reshape(z[:nX], 2, n_nodes)
        V = z[nX : nX + nV].T  # 1 x (N d): x_cop at the collocation points, in [m]
        ts = z[-1]
        self.nX, self.nV = nX, nV
        method = self.method
        T = method.horizon
        if method.phase_split:
            L1, L2 = ts, T - ts
        else:
            L1, L2 = T * method.switch_share, T * (1 - method.switch_share)
        self.fixed_split = None if method.phase_split else T * method.switch_share
        # The normalised widths are parameters, not constants: every mesh with the same
        # (N, N1) has the same NLP, so moving an edge onto a saturation switch sets numbers
        # instead of compiling a new solver (see ``_solver`` and ``MeshSolver``).
        self.p_mesh = ca.MX.sym("dtau", N)
        h1 = self.p_mesh[:N1] * L1
        h2 = self.p_mesh[N1:] * L2
        h = ca.vertcat(h1, h2).T  # 1 x N
        return z, X, V, h

    def _defects(self, X, V, h) -> ca.MX:
        """Collocation equations (and, for Gauss-Legendre, interval continuity)."""
        N, d, n_nodes, tab, m = self.N, self.d, self.n_nodes, self.tab, self.model
        hcol = ca.repmat(h, d, 1)  # d x N -> column-major flatten gives k-major order
        hcol = ca.reshape(hcol, 1, N * d)
        # sparse differentiation matrix: (X @ M)[:, k*d + j] = sum_r C[r, j] X[:, start_k + r]
        k, j, r = np.meshgrid(np.arange(N), np.arange(d), np.arange(d + 1), indexing="ij")
        M = _triplets((n_nodes, N * d), self.start_idx[k] + r, k * d + j, tab.C[r, j])
        Xc = X[:, self.col_idx.ravel()]
        grav = ca.sin(Xc[0, :]) if self.nonlinear else Xc[0, :]
        f = ca.vertcat(Xc[1, :], (m.mgl * grav - m.mg * V) / m.I)
        g_col = ca.mtimes(X, M) - f * ca.repmat(hcol, 2, 1)
        g_parts = [ca.reshape(g_col, -1, 1)]
        if self.method.scheme != "radau":
            k, r = np.meshgrid(np.arange(N), np.arange(d + 1), indexing="ij")
            nxt = np.r_[self.start_idx[1:], n_nodes - 1]  # each interval's end node
            rows = np.c_[self.start_idx[k] + r, nxt]
            cols = np.c_[k, np.arange(N)]
            vals = np.c_[tab.E[r], -np.ones(N)]
            Ec = _triplets((n_nodes, N), rows, cols, vals)
            g_parts.append(ca.reshape(ca.mtimes(X, Ec), -1, 1))
        self.n_col_eq = 2 * N * d
        return ca.vertcat(*g_parts)

    def _cost(self, X, V, h, *, gamma, delta) -> ca.MX:
        """(8) in x_cop units, ``v² + δ (l q)² + γ (qdot v)²``, plus the LQR cost-to-go."""
        N, d, n_nodes, tab, m = self.N, self.d, self.n_nodes, self.tab, self.model
        if self.method.cost_quadrature == "exact":
            # Integrate the running cost exactly along the polynomial trajectory: (qdot v)² has
            # degree 4d-2, so 2d Gauss points per interval. Evaluated at the collocation points
            # only, the cost would not see a torque spike placed at a node where qdot = 0 and
            # IPOPT finds such spurious minima with a lower discrete cost than the optimum.
            gq, gw = np.polynomial.legendre.leggauss(2 * d)
            gq, gw = 0.5 * (gq + 1.0), 0.5 * gw
        else:
            gq, gw = tab.tau[1:], tab.B
        self.quad_tau, self.quad_wts = gq, gw
        nq = gq.size
        Sq = tab.state_basis(gq)  # (nq, d+1)
        Cq = tab.control_basis(gq)  # (nq, d)
        #: the state and control bases at the quadrature points (the same for every interval)
        self.quad_state_basis, self.quad_control_basis = Sq, Cq
        k, i, r = np.meshgrid(np.arange(N), np.arange(nq), np.arange(d + 1), indexing="ij")
        rows, cols, vals = self.start_idx[k] + r, k * nq + i, Sq[i, r]
        k, i, j = np.meshgrid(np.arange(N), np.arange(nq), np.arange(d), indexing="ij")
        rows_v, cols_v, vals_v = k * d + j, k * nq + i, Cq[i, j]
        MXq = _triplets((n_nodes, N * nq), rows, cols, vals)
        MVq = _triplets((N * d, N * nq), rows_v, cols_v, vals_v)
        Xq = ca.mtimes(X, MXq)
        Vq = ca.mtimes(V, MVq)
        hq = ca.reshape(ca.repmat(h, nq, 1), 1, N * nq)
        w = hq * ca.DM(np.tile(gw, N)).T
        run = Vq**2 + delta * (m.l * Xq[0, :]) ** 2 + gamma * (Xq[1, :] * Vq) ** 2
        xT = X[:, -1]
        P = lqr_P_symbolic(m, delta)
        # (The limits (11) are imposed at the collocation points only, as bounds on V: imposing
        # them at the 2d Gauss points too makes the active set of a saturated interval
        # degenerate — more active constraints than controls — and IPOPT converges poorly.)
        return ca.sum2(w * run) + ca.mtimes([xT.T, P, xT])

    # -- use -------------------------------------------------------------------------------
    @property
    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        return self.edges1, self.edges2

    @property
    def mesh_key(self) -> bytes:
        return mesh_key(self.edges)

    def describe(self) -> str:
        m = self.method
        split = "split at qdot=0" if m.phase_split else "no phase split"
        return (
            f"{m.scheme} d={self.d} N={self.N} ({self.N1}+{self.N - self.N1}) "
            f"T={m.horizon:g}s ({split})"
        )

    def _solver(self, *, warm: bool) -> MeshSolver:
        if warm not in self._solvers:
            opts = dict(
                _IPOPT_COMMON, tol=self.method.tol, max_iter=self.method.max_iter, acceptable_iter=0
            )
            if self.box:
                # IPOPT widens every bound by 1e-8 (relative) by default: on a saturated arc
                # the limits (11) would hold only to 1e-8 m of x_cop, and J come out too low
                opts["bound_relax_factor"] = 0.0
            if warm:
                opts.update(
                    warm_start_init_point="yes",
                    warm_start_bound_push=1e-9,
                    warm_start_mult_bound_push=1e-9,
                    mu_init=1e-7,
                )
            self._solvers[warm] = ca.nlpsol(
                "j2",
                "ipopt",
                self.nlp,
                {"ipopt": opts, "print_time": False, "hess_lag": self.hess_lag()},
            )
        return MeshSolver(self._solvers[warm], self)

    def time_keys(self) -> tuple[np.ndarray, np.ndarray]:
        """Sort keys that order the NLP's variables and constraints by time: each node's
        states, the control of its collocation point, then that point's defects (continuity
        conditions at their interval's end node); ``ts`` last (key ``inf``). In that order the
        KKT matrix is banded, bordered by the row and column of ``ts``."""
        key_z = np.empty(self.nX + self.nV + 1)
        key_z[: self.nX] = np.repeat(np.arange(self.n_nodes), 2)
        key_z[self.nX : self.nX + self.nV] = self.col_idx.ravel()
        key_z[-1] = np.inf
        ng = self.nlp["g"].shape[0]
        key_g = np.empty(ng)
        key_g[: self.n_col_eq] = np.repeat(self.col_idx.ravel(), 2) + 0.5
        if ng > self.n_col_eq:  # Gauss-Legendre continuity, at each interval's end node
            key_g[self.n_col_eq :] = (
                np.repeat(np.r_[self.start_idx[1:], self.n_nodes - 1], 2) - 0.25
            )
        return key_z, key_g

    def nlp_params(self, p) -> np.ndarray:
        """The NLP's parameter vector: ``p = (γ, δ, s)`` and this mesh's normalised widths."""
        return np.r_[np.ravel(np.asarray(p, dtype=float)), self.dtau]

    @property
    def structure(self) -> tuple[int, int]:
        """``(N, N1)``: transcriptions with equal structure share one compiled NLP."""
        return self.N, self.N1

    def hess_lag(self) -> ca.Function:
        """``triu`` of the Hessian of the Lagrangian ``σ f + λᵀ g`` in IPOPT's signature.

        Every interval length is linear in the switching time ``ts``, so its row of the Hessian
        is dense. CasADi's default builds the Hessian by star colouring of the whole pattern,
        quadratic in the size with a dense row (seconds at N = 400). Here the Hessian in the
        other variables ``y`` is built with ``ts`` held as a parameter (banded pattern, cheap
        colouring), and the ``ts`` row from one gradient: the same derivatives, built in time
        linear in N.
        """
        if self._hess is None:
            z, p, f, g = (self.nlp[k] for k in ("x", "p", "f", "g"))
            y, ts = ca.MX.sym("y", z.shape[0] - 1), ca.MX.sym("ts")
            sigma, lam = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0])
            L = ca.substitute(sigma * f + ca.dot(lam, g), z, ca.vertcat(y, ts))
            L_ts = ca.gradient(L, ts)
            H_ty = ca.jacobian(L_ts, y)
            H = ca.blockcat([[ca.hessian(L, y)[0], H_ty.T], [H_ty, ca.jacobian(L_ts, ts)]])
            split = ca.Function("hess_l_split", [y, ts, p, sigma, lam], [ca.triu(H)])
            self._hess = ca.Function(
                "nlp_hess_l",
                [z, p, sigma, lam],
                [split(z[:-1], z[-1], p, sigma, lam)],
                ["x", "p", "lam_f", "lam_g"],
                ["triu_hess_gamma_x_x"],
            )
        return self._hess

    def newton(self) -> KKTNewton:
        """Newton's method on this NLP's KKT conditions with the bounds left out (built once)."""
        if self._newton is None:
            self._newton = KKTNewton(self)
        return self._newton

    def bounds(self, qdot0: float) -> tuple[np.ndarray, np.ndarray]:
        nz = self.nX + self.nV + 1
        lb = np.full(nz, -np.inf)
        ub = np.full(nz, np.inf)
        # x(0) = (0, qdot0)
        lb[0] = ub[0] = 0.0
        lb[1] = ub[1] = qdot0
        if self.method.phase_split:
            # phase 1 is where qdot0*qdot >= 0, ending at qdot(ts) = 0; without the sign bounds
            # ts drifts to a later zero crossing.
            vel = 2 * np.arange(1, self.switch_node) + 1
            if qdot0 > 0:
                lb[vel] = 0.0
            else:
                ub[vel] = 0.0
            lb[2 * self.switch_node + 1] = ub[2 * self.switch_node + 1] = 0.0
            T = self.method.horizon
            lb[-1], ub[-1] = 1e-3 * T, 0.9 * T
        else:
            lb[-1] = ub[-1] = 0.0  # unused
        if self.box:
            m = self.model
            lb[self.nX : self.nX + self.nV] = -m.d2
            ub[self.nX : self.nX + self.nV] = m.d1
        return lb, ub

    def node_times(self, ts: float) -> np.ndarray:
        T = self.method.horizon
        split = ts if self.method.phase_split else self.fixed_split
        return np.where(
            self.node_phase == 0, split * self.node_pos, split + (T - split) * self.node_pos
        )

    def interval_edges(self, ts: float) -> np.ndarray:
        T = self.method.horizon
        split = ts if self.method.phase_split else self.fixed_split
        return np.r_[split * self.edges1[:-1], split + (T - split) * self.edges2]

    def pack(self, X: np.ndarray, V: np.ndarray, ts: float) -> np.ndarray:
        return np.r_[X.ravel(), V, ts]  # X is (n_nodes, 2); CasADi reshapes column-major

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        X = z[: self.nX].reshape(self.n_nodes, 2)
        V = z[self.nX : self.nX + self.nV]
        return X, V, float(z[-1])

    def guess_from(self, traj, ts: float) -> np.ndarray:
        """Primal guess from any callable ``t -> (x (n,2), u (n,))``."""
        t_nodes = self.node_times(ts)
        X, _ = traj(t_nodes)
        tc = t_nodes[self.col_idx.ravel()]
        _, u = traj(tc)
        X = np.array(X, dtype=float)  # x(0) itself is imposed by the bounds
        return self.pack(X, np.asarray(u) / self.model.mg, ts)


class Buffered:
    """A CasADi Function called through preallocated numpy buffers (no DM conversion).

    Converting a sparse output to numpy costs ~0.1 µs per nonzero, more than the evaluation
    of the KKT functions themselves; with ``Function.buffer`` the outputs are written straight
    into numpy arrays. The arrays returned are reused by the next call.
    """

    def __init__(self, f: ca.Function):
        self.f = f
        self._buf, self._eval = f.buffer()
        self._args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self._res = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self._res):
            self._buf.set_res(i, memoryview(r))

    def __call__(self, *args) -> list[np.ndarray]:
        for dst, a in zip(self._args, args, strict=True):
            dst[:] = a  # densely stored inputs: nonzeros are the entries
        self._eval()
        return self._res


#: static regularisation ``ε`` of the LDLᵀ factorisation of the KKT matrix (``K - ε I``); the
#: NLP is scaled (J1 = 1), its KKT entries are O(1e-3..1e4), so an absolute value serves
_LDL_EPS = 1e-8
#: iterative-refinement sweeps against the exact KKT matrix, and the normwise backward error
#: ``|r| / (| |K| |x| | + |b|)`` (max norms) a solve must reach: ~100 units of round-off
_REFINE_SWEEPS = 6
_BACKWARD_TOL = 1e-14
#: smallest step fraction of the damped Newton iteration
_MIN_DAMPING = 1.0 / 64
#: consecutive steps that cut the residual by less than 2x before the damped iteration stops
_MAX_POOR_STEPS = 2


#: forcing term of the inexact Newton steps: each linear solve is refined until its residual
#: is within ``min(_FORCING_MAX, _FORCING * |F|)`` of the KKT residual ``|F|`` (max norms).
#: A forcing term O(|F|) keeps Newton's quadratic rate (Dembo, Eisenstat & Steihaug 1982);
#: the factor keeps the linear error well below the quadratic term of these problems
#: (~0.1 |F|^2 on the default mesh), and the converged point is tested on its exact residual
_FORCING, _FORCING_MAX = 1e-2, 1e-4


try:  # the CSC product without scipy's dispatch (half the time of ``A @ x`` at this size)
    from scipy.sparse._sparsetools import csc_matvec as _csc_matvec
except ImportError:  # pragma: no cover - a scipy without it
    _csc_matvec = None


def _matvec(A: sps.csc_matrix, x: np.ndarray) -> np.ndarray:
    """``A @ x`` for a square CSC matrix of floats."""
    if _csc_matvec is None:  # pragma: no cover
        return A @ x
    out = np.zeros(A.shape[0])
    _csc_matvec(A.shape[0], A.shape[1], A.indptr, A.indices, A.data, x, out)
    return out


def _forcing(res: float) -> float:
    return min(_FORCING_MAX, _FORCING * res)


def _poor_steps(count: int, point: _Point, res: float) -> int:
    """Consecutive steps that cut the KKT residual by less than half, with the last one."""
    return count + 1 if point.res > 0.5 * res else 0


@dataclass
class _Point:
    """An evaluated Newton iterate: ``f``, the max-norm residuals of ``∇L`` over the free
    variables and of ``g``, ``∇L`` at the fixed variables (None until needed) and, when it was
    evaluated, the KKT matrix's nonzeros and the Newton right-hand side."""

    f: float
    r_L: float
    r_g: float
    r_fix: np.ndarray | None
    kkt: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def res(self) -> float:
        return max(self.r_L, self.r_g)


def _csc(n: int, rows: np.ndarray, cols: np.ndarray, src: np.ndarray):
    """CSC pattern ``(indptr, indices)`` of the entries ``(rows, cols)`` and, in CSC order, the
    index each stored value is gathered from."""
    order = np.lexsort((rows, cols))
    indptr = np.r_[0, np.cumsum(np.bincount(cols, minlength=n))]
    return indptr, rows[order], src[order]


@dataclass(frozen=True)
class NewtonOutcome:
    """What :meth:`KKTNewton.solve` found.

    Attributes
    ----------
    converged : bool
        The unscaled KKT residuals reached the tolerance at a point strictly inside every bound
        (and, when asked, with the second-order and convergence-rate tests passed).
    z, lam : numpy.ndarray
        The last point and its constraint multipliers.
    f : float
        The (scaled) objective there.
    steps : int
        Newton steps taken.
    reason : str
        Why it stopped.
    lam_fixed : numpy.ndarray
        Multipliers of the fixed variables (``lbx = ubx``), CasADi's sign convention
        (``∇f + Jᵀλ + λ_x = 0``); the bound multipliers of the free variables are zero.
    inertia : tuple of int or None
        ``(positive, negative, zero)`` pivots of the regularised KKT matrix at ``z`` (None if
        not computed).
    """

    converged: bool
    z: np.ndarray
    lam: np.ndarray
    f: float
    steps: int
    reason: str
    lam_fixed: np.ndarray
    inertia: tuple[int, int, int] | None = None


class KKTNewton:
    """Newton steps on the KKT conditions of a :class:`Transcription` with its fixed variables
    held and its inequality bounds left out (``∇f + Jᵀλ = 0``, ``g = 0`` in the free variables).

    The KKT matrix ``K = [[H, Jᵀ], [J, 0]]`` is factorised by a sparse LDLᵀ without pivoting
    (QDLDL, fill-reducing AMD order, the symbolic analysis done once per structure) of the
    regularised ``K_ε = K - ε I``, and each solve is refined iteratively against the exact
    ``K`` until its backward error is at round-off level. ``K_ε`` always has a factorisation
    with nonzero pivots when ``H - εI + JᵀJ/ε`` is positive definite, and the signs of its
    pivots are its inertia (Sylvester): ``(n_free, m, 0)`` holds exactly when
    ``H - εI + JᵀJ/ε ≻ 0`` (Haynsworth, on the ``-εI`` block), which implies ``zᵀHz > ε|z|²``
    on the null space of ``J`` — second-order sufficiency, a strict local minimum.

    Where that factorisation breaks down (a zero pivot) or its refinement stalls, the step is
    solved by the robust fallback: ordered by time (each node's variables, then the defects
    of its collocation point) the matrix is banded, bordered by the dense row and column of
    the switching time ``ts``, and a banded LU with partial pivoting (LAPACK ``gbsv``) with
    the Schur complement of the border solves it.

    The matrix and the residuals are evaluated from the NLP's closed-form structure in numpy
    (:class:`~ocp._kkt_structured.StructuredKKT`, a few times faster than CasADi's virtual
    machine on the derivative graph); CasADi's derivatives give the pattern, and, with
    ``evaluator="casadi"``, the values themselves (the reference the tests compare with).

    Parameters
    ----------
    tr : Transcription
        The NLP.
    evaluator : {"structured", "casadi"}
        How the KKT matrix and the residuals are evaluated.
    """

    def __init__(self, tr: Transcription, *, evaluator: str = "structured"):
        if evaluator not in ("structured", "casadi"):
            raise ValueError(f"evaluator must be 'structured' or 'casadi', got {evaluator!r}")
        z, p, f, g = (tr.nlp[k] for k in ("x", "p", "f", "g"))
        lb, ub = tr.bounds(1.0)  # which variables are fixed does not depend on qdot0
        free = np.flatnonzero(lb != ub)
        self.free, self.n_free, self.ng = free, free.size, g.shape[0]
        self.fixed = np.flatnonzero(lb == ub)
        lam = ca.MX.sym("lam_g", self.ng)
        Jg = ca.jacobian(g, z)
        grad_L = ca.gradient(f, z) + ca.mtimes(Jg.T, lam)
        r_L = grad_L[free]
        Ht = tr.hess_lag()(z, p, 1.0, lam)[free, free]  # upper triangle
        Jf = Jg[:, free]
        # The matrix is evaluated as its parts (the upper triangle of H and J): a quarter
        # cheaper than building the symmetric block matrix in the graph. Its nonzeros are
        # handed out in the order of the lower triangle of K = [[H, Jᵀ], [J, 0]] (CSC).
        self._kkt_parts = Buffered(
            ca.Function("kkt", [z, p, lam], [Ht.nz[:], Jf.nz[:], -ca.vertcat(r_L, g), f])
        )
        self.evaluator = evaluator
        H = Ht + ca.triu(Ht, False).T  # triu(H, False): strictly upper
        K = ca.tril(ca.blockcat([[H, Jf.T], [Jf, ca.MX(self.ng, self.ng)]]))  # the pattern
        self._residual_casadi = Buffered(
            ca.Function(
                "kkt_residual",
                [z, p, lam],
                [f, ca.norm_inf(r_L), ca.norm_inf(g), grad_L[self.fixed]],
            )
        )
        n = self.n_free + self.ng
        self.n = n
        rows, cols = (np.asarray(a, int) for a in K.sparsity().get_triplet())  # rows >= cols
        #: (rows, cols) of the lower-triangle nonzeros of K, in the order of their values (over
        #: the free variables then the multipliers: the entries of :meth:`matrix`'s ``K_nz``)
        self.pattern = (rows, cols)
        nnz = rows.size
        hr, hc = (np.asarray(a, int) for a in Ht.sparsity().get_triplet())  # hr <= hc
        jr, jc = (np.asarray(a, int) for a in Jf.sparsity().get_triplet())
        parts = np.r_[hc * n + hr, (self.n_free + jr) * n + jc]  # as lower-triangle entries
        order = np.argsort(parts)
        self._from_parts = order[np.searchsorted(parts[order], rows * n + cols)]
        if parts.size != nnz or not np.array_equal(parts[self._from_parts], rows * n + cols):
            raise RuntimeError("the KKT matrix's parts do not have its pattern")  # a bug
        self._parts = np.empty(nnz)
        self._n_h = hr.size
        if evaluator == "structured":
            self._structured = StructuredKKT(tr, free, self.pattern)
            self._residual = self._structured.residual
        else:
            self._structured = None
            self._residual = self._residual_casadi
        # the full symmetric matrix (for the refinement's products) and its upper triangle with
        # every diagonal entry stored (QDLDL's input); index nnz gathers a zero
        off = np.flatnonzero(rows != cols)
        self._full_ptr, self._full_idx, self._full_src = _csc(
            n, np.r_[rows, cols[off]], np.r_[cols, rows[off]], np.r_[np.arange(nnz), off]
        )
        missing = np.setdiff1d(np.arange(n), rows[rows == cols])
        src = np.r_[np.arange(nnz), np.full(missing.size, nnz)]
        self._up_ptr, self._up_idx, self._up_src = _csc(
            n, np.r_[cols, missing], np.r_[rows, missing], src
        )
        self._up_diag = np.flatnonzero(
            self._up_idx == np.repeat(np.arange(n), np.diff(self._up_ptr))
        )
        # matrices built once: each factorisation and product only rewrites their values
        # (scipy's constructor checks cost more than QDLDL's numeric factorisation)
        self._ext = np.zeros(nnz + 1)  # the nonzeros and a zero
        self._up = sps.csc_matrix(
            (np.zeros(self._up_src.size), self._up_idx, self._up_ptr), shape=(n, n)
        )
        self._full = sps.csc_matrix(
            (np.zeros(self._full_src.size), self._full_idx, self._full_ptr), shape=(n, n)
        )
        self._full_abs = self._full.copy()
        self._ldl = None  # qdldl.Solver, built at the first factorisation (symbolic analysis)
        self._ldl_ok = False  # the last factorisation succeeded
        #: ``(z, λ, p)`` of the point whose KKT matrix the LDLᵀ (and ``_full``) holds, where
        #: it is a point the strict iteration accepted (else None): the next solve from that
        #: point takes its tangent predictor without a factorisation
        self._held: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        # the tangent predictor's own factorisation and its point (see _factor_predictor)
        self._pred_ldl = None
        self._pred_held: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._pred_up, self._pred_full = self._up.copy(), self._full.copy()
        self.fallbacks = 0  # solves that needed the banded LU
        self._nlp, self._gradient = tr.nlp, None
        diag = rows[rows == cols]
        self._diag_nz = np.full(n, -1)  # each unknown's diagonal nonzero (-1: not stored)
        self._diag_nz[diag] = np.flatnonzero(rows == cols)
        self._banded_setup(tr, rows, cols)

    def _banded_setup(self, tr: Transcription, rows, cols) -> None:
        """Index maps of the banded fallback."""
        free = self.free
        # time-ordered permutation of the unknowns (free variables, then multipliers)
        key_z, key_g = tr.time_keys()
        order = np.argsort(np.r_[key_z[free], key_g], kind="stable")
        n = order.size
        pos = np.empty(n, int)
        pos[order] = np.arange(n)
        rows, cols = pos[rows], pos[cols]
        # the lower triangle before permutation; both triangles of the permuted matrix
        sym = rows != cols
        self._mirror = np.r_[np.arange(rows.size), np.flatnonzero(sym)]
        rows, cols = np.r_[rows, cols[sym]], np.r_[cols, rows[sym]]
        self.order = order
        # the border: ts when it is free (then it is the last unknown in the time order)
        nb = 1 if np.isinf(key_z[free]).any() else 0
        nm = n - nb
        band = (rows < nm) & (cols < nm)
        self.l = self.u = int(np.max(np.abs(rows[band] - cols[band]))) if band.any() else 0
        # gathers from the lower-triangle nonzeros into LAPACK's band storage, the border
        # column and the corner
        self._band_src = self._mirror[band]
        self._band_dst = (self.u + rows[band] - cols[band]) * nm + cols[band]
        border = (cols == nm) & (rows < nm)
        self._border_src, self._border_dst = self._mirror[border], rows[border]
        self._corner_src = self._mirror[(rows == nm) & (cols == nm)]
        self.nb, self.nm = nb, nm

    def _kkt(self, z: np.ndarray, p, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Lower-triangle nonzeros of the KKT matrix (CSC), the Newton right-hand side
        ``-(∇f + Jᵀλ, g)`` and ``f``, at ``(z, λ)``."""
        return self._kkt_fixed(z, p, lam)[:3]

    def _kkt_fixed(self, z: np.ndarray, p, lam: np.ndarray):
        """:meth:`_kkt` and ``∇L`` at the fixed variables (None if not evaluated with it)."""
        if self._structured is not None:
            return self._structured.kkt(z, p, lam)
        h, j, rhs, f = self._kkt_parts(z, p, lam)
        self._parts[: self._n_h] = h
        self._parts[self._n_h :] = j
        return self._parts[self._from_parts], rhs.copy(), f.copy(), None

    def _rhs(self, z: np.ndarray, p, lam: np.ndarray) -> np.ndarray:
        """The Newton right-hand side ``-(∇f + Jᵀλ, g)`` alone."""
        if self._structured is not None:
            return self._structured.rhs(z, p, lam)
        return self._kkt_fixed(z, p, lam)[1]

    def _tangent(self, z: np.ndarray, lam: np.ndarray, p_from: np.ndarray, p_to: np.ndarray):
        """The tangent predictor from ``(z, λ)``, a KKT point of the parameters ``p_from``,
        to ``p_to``: ``-K(z, λ; p_from)⁻¹ F(z, λ; p_to)``, the first-order change of the
        solution with the parameters (Newton's first step with the matrix at ``p_to`` would
        mix the new parameters into the old point's curvature and is far less accurate).
        The matrix's factorisation is the one the last accepted solve left where the start is
        that solve's point (a chain of solves), else the predictor's own, kept for its point
        (solves from one warm start), else it is computed there. Returns the predicted point
        and the residual of the start at ``p_to``, or None if the matrix has no LDLᵀ."""
        point = (z, lam, p_from)

        def holds(held) -> bool:
            return held is not None and all(
                np.array_equal(a, b) for a, b in zip(held, point, strict=True)
            )

        if holds(self._held):  # the last accepted solve's factorisation: this start
            ldl, A = self._ldl, self._full
        else:
            if not holds(self._pred_held):
                K_nz = self._kkt(z, p_from, lam)[0]
                if not self._factor_predictor(K_nz):
                    return None
                self._pred_held = tuple(np.array(a, dtype=float) for a in point)
            ldl, A = self._pred_ldl, self._pred_full
        rhs = self._rhs(z, p_to, lam)
        res = float(np.max(np.abs(rhs)))
        if not math.isfinite(res):
            return None
        dx = self._refined_solve(rhs, _forcing(res), ldl, A)
        if dx is None:
            return None
        nf = self.n_free
        z_new = z.copy()
        z_new[self.free] += dx[:nf]
        return z_new, lam + dx[nf:], res

    def _start(self, z, lam, p, p_start) -> tuple[np.ndarray, np.ndarray, _Point]:
        """The iteration's first point, evaluated with the matrix: the tangent predictor
        from ``p_start`` where it has the smaller residual, else the start itself."""
        if p_start is not None:
            pred = self._tangent(z, lam, np.asarray(p_start, dtype=float), np.asarray(p))
            if pred is not None:
                candidate = self._evaluate(pred[0], p, pred[1], matrix=True)
                if candidate.res < pred[2]:
                    return pred[0], pred[1], candidate
        return z, lam, self._evaluate(z, p, lam, matrix=True)

    def _evaluate(self, z: np.ndarray, p, lam: np.ndarray, *, matrix: bool) -> _Point:
        """The iterate ``(z, λ)`` evaluated, with the KKT matrix or with the residuals only."""
        if matrix:
            K_nz, rhs, f, r_fix = self._kkt_fixed(z, p, lam)
            nf = self.n_free
            r_L, r_g = float(np.max(np.abs(rhs[:nf]))), float(np.max(np.abs(rhs[nf:])))
            return _Point(float(f[0]), r_L, r_g, r_fix, (K_nz, rhs))
        f, r_L, r_g, r_fix = self._residual(z, p, lam)
        return _Point(float(f[0]), float(r_L[0]), float(r_g[0]), np.array(r_fix))

    # -- linear algebra ----------------------------------------------------------------------
    def _factor(self, K_nz: np.ndarray) -> bool:
        """LDLᵀ of ``K_ε`` (see the class notes); False on a zero pivot."""
        self._held = None
        A = self._up
        self._ext[:-1] = K_nz
        np.take(self._ext, self._up_src, out=A.data)
        A.data[self._up_diag] -= _LDL_EPS
        try:
            if self._ldl is None:
                self._ldl = qdldl.Solver(A, upper=True)
            else:
                self._ldl.update(A, upper=True)
        except RuntimeError:  # a zero pivot: the solver state is not usable any more
            self._ldl, self._ldl_ok = None, False
            return False
        self._ldl_ok = True
        return True

    def _solve_ldl(self, K_nz: np.ndarray, rhs: np.ndarray, rtol: float = 0.0) -> np.ndarray | None:
        """``K x = rhs`` by the regularised LDLᵀ and iterative refinement until the residual
        is within ``rtol`` of ``|rhs|`` (max norms) or the backward error at round-off level
        (None if the factorisation fails or neither is reached)."""
        if not self._factor(K_nz):
            return None
        np.take(K_nz, self._full_src, out=self._full.data)
        return self._refined_solve(rhs, rtol)

    def _refined_solve(
        self, rhs: np.ndarray, rtol: float, ldl=None, A: sps.csc_matrix | None = None
    ) -> np.ndarray | None:
        """:meth:`_solve_ldl` with the factorisation held (of the matrix in ``_full``; or
        ``ldl`` of ``A``)."""
        ldl = self._ldl if ldl is None else ldl
        A = self._full if A is None else A
        x = ldl.solve(rhs)
        if not np.all(np.isfinite(x)):
            return None
        enough = rtol * float(np.max(np.abs(rhs)))
        scale = None
        for _ in range(_REFINE_SWEEPS):
            r = rhs - _matvec(A, x)
            err = float(np.max(np.abs(r)))
            if err <= enough:
                return x
            if scale is None:
                # the backward error's scale | |K| |x| | + |b| (max norms), from this solution
                np.abs(A.data, out=self._full_abs.data)
                scale = float(np.max(_matvec(self._full_abs, np.abs(x))))
                scale += float(np.max(np.abs(rhs)))
            if err <= _BACKWARD_TOL * scale:
                return x
            x = x + ldl.solve(r)
            if not np.all(np.isfinite(x)):
                return None
        return None

    def _factor_predictor(self, K_nz: np.ndarray) -> bool:
        """LDLᵀ of ``K_ε`` into the predictor's own factorisation (kept apart from the
        iteration's, so that a warm start used again keeps its factorisation)."""
        self._ext[:-1] = K_nz
        A = self._pred_up
        np.take(self._ext, self._up_src, out=A.data)
        A.data[self._up_diag] -= _LDL_EPS
        try:
            if self._pred_ldl is None:
                self._pred_ldl = qdldl.Solver(A, upper=True)
            else:
                self._pred_ldl.update(A, upper=True)
        except RuntimeError:
            self._pred_ldl = self._pred_held = None
            return False
        np.take(K_nz, self._full_src, out=self._pred_full.data)
        return True

    def _solve_banded(self, K_nz: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """``K x = rhs`` by the bordered banded LU with partial pivoting."""
        b = rhs[self.order]
        ab = np.zeros((self.l + self.u + 1, self.nm))
        ab.flat[self._band_dst] = K_nz[self._band_src]
        if self.nb:
            # bordered: K = [[B, k], [kᵀ, κ]] (symmetric)
            k = np.zeros(self.nm)
            k[self._border_dst] = K_nz[self._border_src]
            kappa = float(K_nz[self._corner_src].sum())
            Y = sla.solve_banded(
                (self.l, self.u), ab, np.c_[b[:-1], k], overwrite_ab=True, check_finite=False
            )
            dt = (b[-1] - k @ Y[:, 0]) / (kappa - k @ Y[:, 1])
            x = np.r_[Y[:, 0] - Y[:, 1] * dt, dt]
        else:
            x = sla.solve_banded((self.l, self.u), ab, b, overwrite_ab=True, check_finite=False)
        dx = np.empty(self.n)
        dx[self.order] = x
        return dx

    def matrix(
        self, z: np.ndarray, p, lam: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(K_nz, rhs, f)`` at ``(z, λ)``: the lower-triangle nonzeros of the KKT matrix
        (a new array), the Newton right-hand side ``-(∇f + Jᵀλ, g)`` over the free variables
        and the constraints, and ``f`` (both reused by the next call: copy to keep)."""
        return self._kkt(z, p, lam)

    def gradient(
        self, z: np.ndarray, p, lam: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(∇f + Jᵀλ, g, f)`` at ``(z, λ)``, the gradient over all of the NLP's variables
        (fixed ones too: minus their bound multipliers); reused by the next call: copy to
        keep. About a sixth of :meth:`matrix`'s cost (with the CasADi evaluator, compiled on
        first use)."""
        if self._structured is not None:
            return self._structured.gradient(z, p, lam)
        if self._gradient is None:
            z_, p_, f, g = (self._nlp[k] for k in ("x", "p", "f", "g"))
            lam_ = ca.MX.sym("lam_g", self.ng)
            grad = ca.gradient(f + ca.dot(lam_, g), z_)
            self._gradient = Buffered(ca.Function("kkt_gradient", [z_, p_, lam_], [grad, g, f]))
        return self._gradient(z, p, lam)

    def hold(self, K_nz: np.ndarray, held: np.ndarray) -> np.ndarray:
        """The KKT matrix with the ``held`` variables fixed as well: their rows and columns
        replaced by those of the identity (a new array of nonzeros, same pattern).

        Solved with a right-hand side that is zero on them, the step leaves them where they
        are and is the Newton step of the NLP with those variables fixed; each adds one
        positive pivot to the inertia, which is therefore ``(n_free, m, 0)`` exactly when
        that of the NLP with them fixed is ``(n_free - held, m, 0)``.

        Parameters
        ----------
        K_nz : numpy.ndarray
            Lower-triangle nonzeros (:meth:`matrix`).
        held : numpy.ndarray
            Boolean mask over the NLP's variables (fixed ones are out of ``K`` already).

        Raises
        ------
        ValueError
            If a held variable has no diagonal entry in the pattern.
        """
        h = np.zeros(self.n, bool)
        h[: self.n_free] = np.asarray(held, bool)[self.free]
        rows, cols = self.pattern
        out = np.array(K_nz, dtype=float)
        out[h[rows] | h[cols]] = 0.0
        d = self._diag_nz[h]
        if np.any(d < 0):
            raise ValueError("a held variable has no diagonal entry in the KKT pattern")
        out[d] = 1.0
        return out

    def solve_kkt(self, K_nz: np.ndarray, rhs: np.ndarray, rtol: float = 0.0) -> np.ndarray:
        """Solve ``K x = rhs`` for the KKT matrix given by its lower-triangle nonzeros (by
        the LDLᵀ to a residual within ``rtol`` of ``|rhs|``, or to round-off: see
        :meth:`_solve_ldl`; else by the banded LU)."""
        x = self._solve_ldl(K_nz, rhs, rtol)
        if x is None:
            self.fallbacks += 1
            x = self._solve_banded(K_nz, rhs)
        return x

    def inertia(self) -> tuple[int, int, int] | None:
        """``(positive, negative, zero)`` pivots of the last LDLᵀ of ``K_ε`` (None if the last
        factorisation failed): its inertia (see the class notes)."""
        if not self._ldl_ok:
            return None
        D = self._ldl.factors()[1]
        return int(np.sum(D > 0)), int(np.sum(D < 0)), int(np.sum(D == 0))

    # -- Newton --------------------------------------------------------------------------------
    def residual(self, z: np.ndarray, p, lam: np.ndarray) -> tuple[float, float, float]:
        """``f``, ``max |∇f + Jᵀλ|`` over the free variables and ``max |g|`` at ``(z, λ)``."""
        f, r_L, r_g, _ = self._residual(z, p, lam)
        return float(f[0]), float(r_L[0]), float(r_g[0])

    def step(
        self, z: np.ndarray, p, lam: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float]]:
        """One Newton step from ``(z, λ)``: the new ``z`` and ``λ``, and
        :meth:`residual` at the old point (computed on the way)."""
        K_nz, rhs, f = self._kkt(z, p, lam)
        nf = self.n_free
        before = (float(f[0]), float(np.max(np.abs(rhs[:nf]))), float(np.max(np.abs(rhs[nf:]))))
        dx = self.solve_kkt(K_nz, rhs)
        z = np.array(z, dtype=float)
        z[self.free] += dx[:nf]
        return z, lam + dx[nf:], before

    def _second_order(
        self, K_nz: np.ndarray, rhs: np.ndarray, last: float, at=None
    ) -> tuple[str | None, tuple[int, int, int] | None]:
        """Why a converged point fails the strict tests (None if it passes), and the inertia.
        ``at``: the point ``(z, λ, p)``, held with its factorisation if it passes."""
        why, inertia = self._second_order_tests(K_nz, rhs, last)
        if why is None and at is not None:
            self._held = tuple(np.array(a, dtype=float) for a in at)
        return why, inertia

    def _second_order_tests(self, K_nz: np.ndarray, rhs: np.ndarray, last: float):
        dx = self._solve_ldl(K_nz, rhs)
        inertia = self.inertia()
        if dx is None or inertia is None:
            return "the KKT matrix has no LDLᵀ factorisation", None
        if inertia != (self.n_free, self.ng, 0):
            return f"KKT inertia {inertia}, not ({self.n_free}, {self.ng}, 0)", inertia
        if not float(np.max(np.abs(dx))) <= 0.5 * last:
            return "the Newton steps did not shrink", inertia
        return None, inertia

    def _line_search(self, z, lam, dx, p, res: float | None, *, matrix: bool):
        """The point along the Newton step ``dx`` (full, or halved until the max-norm KKT
        residual falls below ``res``; ``res = None``: the full step), evaluated (``matrix``:
        with the KKT matrix, which the next step or the second-order tests need anyway);
        ``point`` is None if no step fraction down to ``_MIN_DAMPING`` does."""
        nf = self.n_free
        alpha = 1.0
        while alpha >= _MIN_DAMPING:
            z_new = z.copy()
            z_new[self.free] += alpha * dx[:nf]
            lam_new = lam + alpha * dx[nf:]
            point = self._evaluate(z_new, p, lam_new, matrix=matrix)
            if res is None or point.res <= (1.0 - 1e-4 * alpha) * res:
                return z_new, lam_new, point, alpha
            alpha *= 0.5
        return z, lam, None, 0.0

    def solve(
        self,
        z: np.ndarray,
        p,
        lam: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        *,
        tol: float,
        max_steps: int,
        strict: bool = False,
        p_start: np.ndarray | None = None,
    ) -> NewtonOutcome:
        """Newton's method from ``(z, λ)`` until the KKT residuals reach ``tol``.

        Converged means: ``max(|∇f + Jᵀλ|, |g|) <= tol`` (unscaled, IPOPT's test) at a point
        strictly inside every bound of the free variables, so that the bound multipliers are
        zero and it is a KKT point of the NLP with its inequalities.

        With ``strict`` (the fast path) the steps are damped (halved until the max-norm KKT
        residual decreases) and the iteration stops as soon as two steps in a row cut the
        residual by less than half; converged then also requires at least one step, the last
        one a full Newton step, the step the converged point would take next shorter than
        half of it (quadratic convergence seen), and the inertia of the KKT matrix there
        ``(n_free, m, 0)`` (a strict local minimum). Without ``strict``, plain Newton steps.

        Parameters
        ----------
        z, p, lam : numpy.ndarray
            Start (variables, NLP parameters with the mesh widths, constraint multipliers).
        lbx, ubx : numpy.ndarray
            The bounds.
        tol : float
            Residual tolerance.
        max_steps : int
            Step limit.
        strict : bool
            Apply the second-order and convergence-rate tests.
        p_start : numpy.ndarray, optional
            The parameters (with the mesh widths) at which ``(z, λ)`` is a KKT point: the
            iteration then starts from the tangent predictor (:meth:`_tangent`) where its
            residual is below the start's (it is not counted as a step, and it changes
            nothing in what is accepted).
        """
        free = self.free
        z = np.array(z, dtype=float)
        lam = np.array(lam, dtype=float)
        last = math.inf  # length (max norm) of the last full step
        k = poor = 0
        # at the start the KKT matrix is needed anyway (a start is rarely converged); in the
        # strict iteration every later point needs it too (for its step or for the
        # second-order tests), so it is evaluated with the matrix from the start
        z, lam, point = self._start(z, lam, p, p_start)
        while True:
            f, res = point.f, point.res

            def out(ok: bool, why: str, inertia=None, z=z, lam=lam, f=f, k=k, point=point):
                r_fix = point.r_fix
                if r_fix is None:  # only evaluated for the point that is returned
                    r_fix = self._residual(z, p, lam)[3]
                return NewtonOutcome(ok, z, lam, f, k, why, -np.array(r_fix), inertia)

            if not (math.isfinite(f) and math.isfinite(res)):
                return out(False, "Newton diverged")
            converged = res <= tol and (k > 0 or not strict)
            if converged:
                if not np.all((z[free] > lbx[free]) & (z[free] < ubx[free])):
                    return out(False, "a bound is active")
                if not strict:
                    return out(True, f"Newton, {k} steps")
            elif k == max_steps:
                return out(False, f"Newton did not converge in {max_steps} steps")
            K_nz, rhs = point.kkt if point.kkt is not None else self._kkt(z, p, lam)[:2]
            if converged:
                why, inertia = self._second_order(K_nz, rhs, last, at=(z, lam, p))
                return out(why is None, why or f"Newton, {k} steps", inertia)
            dx = self.solve_kkt(K_nz, rhs, rtol=_forcing(res))
            z_new, lam_new, point, alpha = self._line_search(
                z, lam, dx, p, res if strict else None, matrix=strict
            )
            if point is None:
                return out(False, "the KKT residual did not decrease along the Newton step")
            last = float(np.max(np.abs(dx))) if alpha == 1.0 else math.inf
            # outside Newton's region of fast convergence: cut the loss, IPOPT takes over
            poor = _poor_steps(poor, point, res) if strict else 0
            if poor == _MAX_POOR_STEPS:
                return out(False, f"Newton stalled ({poor} steps each cut the residual < 2x)")
            z, lam = z_new, lam_new
            k += 1


class MeshSolver:
    """A compiled NLP bound to one mesh: called like the CasADi solver with ``p = (γ, δ, s)``,
    it appends the mesh's normalised interval widths to the parameters."""

    def __init__(self, solver: ca.Function, tr: Transcription):
        self.solver, self.tr = solver, tr

    def __call__(self, *, p, **kwargs) -> dict:
        return self.solver(p=self.tr.nlp_params(p), **kwargs)

    def stats(self) -> dict:
        return self.solver.stats()


def mesh_key(edges: tuple[np.ndarray, np.ndarray]) -> bytes:
    """Cache key of a mesh."""
    return np.asarray(edges[0]).tobytes() + b"|" + np.asarray(edges[1]).tobytes()


def piecewise_solution(
    tr: Transcription,
    X: np.ndarray,
    u_col: np.ndarray,
    ts: float,
    lam_col: np.ndarray | None = None,
) -> PiecewisePolynomial:
    """Lagrange interpolant of a collocation solution: states of degree d, controls (and
    costates, given at the collocation points) of degree d-1."""
    d = tr.d
    Xint = X[tr.start_idx[:, None] + np.arange(d + 1)[None, :]]  # (N, d+1, 2)
    ucoef = u_col.reshape(tr.N, d) @ tr.tab.control_coeffs  # (N, d) highest power first
    xcoef = np.einsum("kri,rp->kpi", Xint, tr.tab.state_coeffs)  # (N, d+1, 2)
    lamcoef = None
    if lam_col is not None:
        lamcoef = np.einsum("kji,jp->kpi", lam_col.reshape(tr.N, d, 2), tr.tab.control_coeffs)
    m = tr.model
    return PiecewisePolynomial(
        edges=tr.interval_edges(ts),
        xcoef=xcoef,
        ucoef=ucoef,
        lamcoef=lamcoef,
        u_limits=(m.u_min, m.u_max) if tr.box else None,
    )
