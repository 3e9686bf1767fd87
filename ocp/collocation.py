"""J2 (eq. 8) by direct collocation in CasADi, solved by IPOPT, with quality gates.

Transcription
-------------
The horizon [0, T] is split at the first zero crossing ``t_s`` of the velocity, a free decision
variable with ``qdot(t_s) = 0``: the optimal torque ``u* = λ2 (mg)² / (2 I (1 + γ qdot²))``
(eq. 12) has a sharp peak exactly there, so each phase gets a mesh graded towards ``t_s`` and
no collocation node can sit near ``qdot ≈ 0`` with a torque spike that the quadrature does not
see. The infinite horizon of (8) is replaced by the finite T plus the J1 cost-to-go
``x(T)ᵀ P x(T)`` (eq. 6), which is exact to fourth order in the state for every γ (the power term
is quartic), so results do not depend on T once the state has decayed.

Controls are the collocation-point values of ``v = u / (m g)`` (= x_cop, well scaled); states
are Lagrange polynomials on the Radau (default) or Gauss-Legendre points. The NLP is built once
per (model, mesh, constraints) as a vectorised MX expression with γ, δ and the cost scale as
parameters, and reused: every solve only sets numbers.

Solvers
-------
From the LQR guess without multipliers (γ > 100, or where Newton from the LQR's duals is
refused), the interior point of :mod:`ocp._ipm` on the fast path's KKT system solves
(``Collocation.cold_interior_point``): on a coarse mesh, interpolated onto this one and
finished by the fast path's strict Newton solve, kept only under its tests; otherwise IPOPT
solves from the LQR guess. From a start with multipliers (a neighbouring solution, the
LQR's costates near γ = 0) without torque limits, Newton's method on the NLP's KKT system is
tried first (``Collocation.newton_fast_path``; a sparse LDLᵀ whose pivots give the inertia) and
its point is kept only if it is IPOPT's answer: KKT residuals at IPOPT's ``tol`` strictly inside
every bound, quadratic convergence seen, and the inertia of a strict local minimum; otherwise
IPOPT solves from the same start. ``stats.solver`` says which did. From a neighbour's solution
Newton starts at the tangent predictor (the solution's first-order change with γ and δ, by the
factorisation the neighbour's solve left), and where it still stalls the parameters are
continued through midpoints. The KKT matrix is evaluated from the NLP's closed-form structure
(:mod:`ocp._kkt_structured`; CasADi's derivatives are its pattern and its reference).

Quality gates
-------------
Each result carries the IPOPT status and four checks, and is ``OPTIMAL`` only if all pass:
re-integration of each interval under its control polynomial (exact solution of the linear
plant; ``solve_ivp``, DOP853 at tight tolerances, for the nonlinear one) reproduces the
collocation states; the cost recomputed along that re-integration matches; the Hamiltonian
built from the costates recovered from the collocation multipliers is constant (zero:
autonomous infinite-horizon problem); the optimum of the NLP on a mesh with twice the
intervals does not move J (found by Newton's method on that NLP's KKT system from the
interpolated solution, with the torque limits with the active set held; or by a warm IPOPT
solve when Newton is not accepted). When a gate fails the solver refines the mesh and tries
again (``max_refinements``); if it still fails the status is ``INACCURATE`` and the message
names the gate and its value.

Torque limits
-------------
With the box (11), u* has a kink wherever it reaches or leaves a limit. IPOPT solves the
first mesh (with exact bounds); then mesh edges are put on the kinks, the roots of
``u_free(t) - limit`` from the costates (eq. 12), and the NLP on that mesh is solved by Newton's
method on its KKT system with the active set held on the limits (:mod:`ocp._box`), the active
set predicted from the previous solution and corrected by a primal-dual active-set update. A
Newton point is accepted only if it meets IPOPT's tolerance, every bound that is not held is
satisfied strictly and every held control's multiplier pushes outward: then it is a KKT point
of the box NLP with its exact active set (and the point kept also has the KKT inertia of a strict
local minimum with that set held). Where it is not, warm IPOPT re-solves do the same. From a
neighbouring solution of the same solver (a sweep) Newton also takes IPOPT's place on the first
mesh, the neighbour's, with the active set predicted from it and corrected (with
``Collocation.newton_fast_path``; ``stats.solver`` says which did).
"""

from __future__ import annotations

import copy
import math
import time
from collections import OrderedDict
from dataclasses import replace

import numpy as np
from scipy.optimize import brentq

from ocp._box import (
    BoxIterate,
    FixedSetSolution,
    box_free_torque,
    box_free_torque_scalar,
    corrected_active_set,
    solve_active_set,
    strict_minimum,
)
from ocp._direct_gates import CONVERGED, NEWTON_STATUS, first_crossing, local_gates, verdict
from ocp._interpolants import PiecewisePolynomial, ZeroSolution
from ocp._ipm import ColdSolve, IPMOutcome
from ocp._settings import Collocation, GateTolerances
from ocp._transcription import (
    KKTNewton,
    NewtonOutcome,
    Transcription,
    initial_mesh,
    mesh_key,
    piecewise_solution,
    split_intervals,
)
from ocp.model import PendulumModel
from ocp.result import (
    CostTerms,
    DirectWarmStart,
    Gate,
    J2Problem,
    OCPResult,
    SolveStats,
    SolveStatus,
    empty_result,
)

__all__ = ["Collocation", "DirectSolver", "GateTolerances", "solve_j2"]


#: up to this γ a start without a neighbouring solution takes the LQR's duals (warm solver)
_LQR_DUALS_GAMMA = 100.0
#: re-solves that move a mesh edge onto a saturation switch, and how close is on it [s]
_KINK_ROUNDS = 3
_KINK_TOL = 1e-9
#: how far [s] a switch of a box solution found from a neighbour may be from a mesh edge (the
#: kink rounds leave < 1e-6; an arc whose end is an interval off is 1e-4..1e-2 away)
_NEIGHBOUR_SWITCH_TOL = 1e-6
#: Newton steps on the refined KKT system before the refinement gate falls back to IPOPT
_NEWTON_STEPS = 4
#: Newton steps of the fast path (a warm start from a neighbour converges in 2-4)
_FAST_STEPS = 10
#: bisections of the parameter step where Newton from a neighbour's solution fails, and the
#: failures they may cure (the start outside Newton's region of fast convergence)
_CONTINUATION_DEPTH = 2
_CONTINUABLE = ("Newton stalled", "Newton diverged", "the KKT residual did not", "Newton did not")
#: corrections of a predicted active set (box) before Newton gives way to IPOPT
_ACTIVE_SET_UPDATES = 3
#: Newton from a neighbouring problem's solution (box) gives way to IPOPT after this many
#: consecutive steps that each cut the KKT residual by less than half (over a boxed sweep, a
#: second such step rescues fewer starts than the steps it costs on the others)
_FAR_STALL = 1

#: compiled NLPs a solver keeps, one per mesh structure (N, N1): a boxed sweep meets ~10
#: (switch edges in either phase and their bisections); each is a few tens of MB
_CACHE_SIZE = 16
#: meshes (layouts sharing those NLPs, a few kB each) a solver keeps
_MESH_CACHE_SIZE = 64


class DirectSolver:
    """J2 by direct collocation: build once per (model, method, constraints), solve many times.

    Parameters
    ----------
    model : PendulumModel
        Plant parameters.
    method : Collocation
        The discretisation and solver settings.
    box : bool
        Impose the torque limits (11).
    nonlinear : bool
        Use the ``sin q`` dynamics (1).

    Attributes
    ----------
    cache_size : int
        Compiled NLPs kept, one per mesh structure (intervals per phase), least recently used
        out; meshes of one structure share it, their widths being parameters.
    mesh_cache_size : int
        Meshes kept (each a layout on one of those NLPs).

    Examples
    --------
    >>> solver = DirectSolver(PendulumModel(), Collocation())
    >>> res = solver.solve(gamma=0.0, qdot0=0.9)
    >>> res.status.value
    'optimal'
    >>> abs(res.cost - PendulumModel().lqr().cost(0.9)) / res.cost < 1e-7
    True
    """

    def __init__(
        self,
        model: PendulumModel | None = None,
        method: Collocation | None = None,
        *,
        box: bool = False,
        nonlinear: bool = False,
    ):
        self.model = model if model is not None else PendulumModel()
        self.method = method if method is not None else Collocation()
        if not isinstance(self.model, PendulumModel):
            raise ValueError(f"model must be a PendulumModel, got {type(self.model).__name__}")
        if not isinstance(self.method, Collocation):
            raise ValueError(f"method must be a Collocation, got {type(self.method).__name__}")
        self.box, self.nonlinear = bool(box), bool(nonlinear)
        #: the meshes met so far, most recently used last (at most ``mesh_cache_size``)
        self._tr: OrderedDict[bytes, Transcription] = OrderedDict()
        self.cache_size, self.mesh_cache_size = _CACHE_SIZE, _MESH_CACHE_SIZE
        self._base_key = mesh_key(initial_mesh(self.method))
        #: a transcription per mesh structure (N, N1), whose NLP and compiled solvers the
        #: meshes of that structure share
        self._nlps: OrderedDict[tuple[int, int], Transcription] = OrderedDict()
        #: the box's KKT systems (Newton with an active set held), one per structure still
        #: in ``_nlps``
        self._kkts: dict[tuple[int, int], KKTNewton] = {}
        #: maps from a mesh structure to its bisection (:func:`_bisection_maps`)
        self._bisections: dict[tuple[tuple[int, int], tuple[int, int]], tuple] = {}
        #: the cold solves (interior points), one per structure still in ``_nlps``
        self._colds: dict[tuple[int, int], ColdSolve] = {}
        e1, e2 = initial_mesh(self.method)
        self._base_structure = (e1.size + e2.size - 2, e1.size - 1)
        #: identifies this solver's transcriptions in the warm starts it writes (the fast path
        #: and the cold interior point do not change the NLP: solvers with and without them
        #: share warm starts)
        transcribed = replace(self.method, newton_fast_path=True, cold_interior_point=True)
        self.signature = repr((self.model, transcribed, self.box, self.nonlinear))
        self._base = self._transcription(initial_mesh(self.method), eager=True)
        self.build_time = self._base.build_time

    def _transcription(
        self, edges: tuple[np.ndarray, np.ndarray], *, eager: bool = False
    ) -> Transcription:
        """The NLP of a mesh, built on first use and cached."""
        key = mesh_key(edges)
        tr = self._tr.get(key)
        if tr is not None:
            self._tr.move_to_end(key)
            return tr
        e1, e2 = (np.asarray(e, dtype=float) for e in edges)
        structure = (e1.size + e2.size - 2, e1.size - 1)
        template = self._nlps.get(structure)
        if template is None:
            tr = Transcription(
                self.model,
                self.method,
                box=self.box,
                nonlinear=self.nonlinear,
                edges=(e1, e2),
                eager=eager,
            )
            self._nlps[structure] = tr
        else:
            # Meshes of one structure differ only in the width parameters: the new mesh
            # shares the template's NLP and compiled IPOPT solvers (the expensive part,
            # ~1 s and several MB each) and gets its own layout (node times, widths).
            tr = copy.copy(template)
            tr._layout(e1, e2)
            tr.build_time = 0.0
            self._nlps.move_to_end(structure)
        self._tr[key] = tr
        # Least recently used out: with the box every saturation switch gives a mesh of its
        # own. The base mesh stays (it is also held as ``_base``), so a sweep never rebuilds it.
        while len(self._nlps) > self.cache_size:
            old = next(k for k in self._nlps if k != self._base_structure)
            del self._nlps[old]
            self._kkts.pop(old, None)
            for k in [k for k in self._bisections if old in k]:
                del self._bisections[k]
            self._colds.pop(old, None)
            # its meshes hold its compiled solvers: they go with it, or memory would not be bounded
            for k in [k for k, t in self._tr.items() if t.structure == old and k != self._base_key]:
                del self._tr[k]
        while len(self._tr) > self.mesh_cache_size:
            del self._tr[next(k for k in self._tr if k != self._base_key)]
        return tr

    def _own(self, warm: OCPResult | None) -> DirectWarmStart | None:
        """The warm-start data of ``warm`` if it comes from a solver like this one."""
        w = None if warm is None else warm.warm
        return w if isinstance(w, DirectWarmStart) and w.signature == self.signature else None

    def problem(self, gamma: float, qdot0: float, delta: float = 0.0) -> J2Problem:
        return J2Problem(
            gamma=gamma,
            qdot0=qdot0,
            delta=delta,
            box=self.box,
            nonlinear=self.nonlinear,
            model=self.model,
        )

    def _check_problem(self, problem: J2Problem) -> J2Problem:
        for name in ("box", "nonlinear", "model"):
            if getattr(problem, name) != getattr(self, name):
                raise ValueError(
                    f"problem.{name} = {getattr(problem, name)!r} differs from this solver's "
                    f"{name} = {getattr(self, name)!r}; build a DirectSolver for it"
                )
        return problem

    # -- public ------------------------------------------------------------------------------
    def solve(
        self,
        gamma: float | J2Problem,
        qdot0: float | None = None,
        delta: float = 0.0,
        *,
        warm_start: OCPResult | None = None,
    ) -> OCPResult:
        """Solve J2 for one (γ, q̇0, δ), or for a :class:`J2Problem`.

        Parameters
        ----------
        gamma : float or J2Problem
            Power weight, ``>= 0``; or the whole problem (then ``qdot0`` and ``delta`` are not
            given, and its ``box``, ``nonlinear`` and ``model`` must be this solver's).
        qdot0 : float
            Initial velocity [rad/s].
        delta : float
            x_com weight, ``> -1``.
        warm_start : OCPResult, optional
            A neighbouring solution of this solver (e.g. the previous γ of a sweep); its primal
            and dual values start IPOPT. Results of other meshes or methods are interpolated.

        Returns
        -------
        OCPResult
            ``status`` is ``OPTIMAL`` only if IPOPT converged and every quality gate passed.

        Raises
        ------
        ValueError
            On invalid γ, q̇0 or δ, or a problem this solver was not built for.
        """
        if isinstance(gamma, J2Problem):
            if qdot0 is not None or delta != 0.0:
                raise ValueError("qdot0 and delta come from the J2Problem; do not pass them")
            problem = self._check_problem(gamma)
        else:
            if qdot0 is None:
                raise ValueError("qdot0 is required (or pass a J2Problem)")
            problem = self.problem(gamma, qdot0, delta)
        ok, why = problem.recoverable()
        if not ok:
            return empty_result(
                problem,
                SolveStatus.UNRECOVERABLE,
                why,
                mesh=self.method.describe(),
                horizon=self.method.horizon,
            )
        if warm_start is not None and not isinstance(warm_start, OCPResult):
            raise ValueError(f"warm_start must be an OCPResult, got {type(warm_start).__name__}")
        if problem.qdot0 == 0.0:
            return self._trivial(problem)
        # start on the mesh where the warm start was solved (a sweep stays on it; with the box,
        # the switch edges of the solve then go into the first mesh, see _mesh_at_kinks)
        own = self._own(warm_start)
        tr = self._base if own is None else self._transcription((own.edges1, own.edges2))
        if self.box:
            res, level = self._solve_box(tr, problem, warm_start, neighbour=own is not None)
        else:
            res, level = self._solve_on(tr, problem, warm_start, refinements=0), 0
        while res.status is SolveStatus.INACCURATE and level < self.method.max_refinements:
            # refine where the local defect is large, keep the rest of the mesh
            level += 1
            tr = self._transcription(self._refine_where_needed(res))
            res = self._resolve(tr, problem, res, level)
        return res

    def _solve_box(
        self, tr: Transcription, problem: J2Problem, warm: OCPResult | None, *, neighbour: bool
    ) -> tuple[OCPResult, int]:
        """The box solution with its switches on mesh edges and every gate, and the meshes it
        took after the first: from a ``neighbour`` solution of this solver by Newton
        (:meth:`_box_from_neighbour`), else IPOPT on ``tr`` and :meth:`_on_kinks`."""
        res, level = None, 0
        if neighbour:
            res, level = self._box_from_neighbour(tr, problem, warm)
        if res is None:
            res = self._solve_on(tr, problem, warm, refinements=0, refinement_gate=False)
            res, level = self._on_kinks(res)
            if neighbour and self.method.newton_fast_path and self.method.phase_split:
                why = "refused (box: Newton with the active set held not accepted)"
                res = replace(res, stats=replace(res.stats, fast_path=why))
        return self._with_refinement_gate(res), level

    def _on_kinks(self, res: OCPResult) -> tuple[OCPResult, int]:
        """The box solution on a mesh with an edge at every saturation switch, its active set
        fixed exactly on the limits; and how many meshes it took after the first.

        Where the torque reaches or leaves a limit (11), u* has a kink that a polynomial
        inside an interval cannot follow: a mesh edge is put exactly there and the NLP solved
        again, up to ``_KINK_ROUNDS`` times (the refinement gate is run once, on the final
        mesh). Each re-solve is Newton's method on the KKT system with the active set
        predicted from the previous solution held on the limits, from that solution
        interpolated; where Newton is not accepted (see :func:`ocp._box.solve_fixed`) the
        rounds are done by warm IPOPT solves and the active set polished after them.
        """
        if res.status is SolveStatus.NOT_CONVERGED:
            return res, 0
        rounds = self._kink_rounds(res, None)
        if rounds is None:
            return self._on_kinks_by_ipopt(res)
        cur, last, level, tr = rounds
        if last is None:
            # the first mesh already had its edges on the switches: polish its active set
            held = self._active_from_ipopt(res)
            if held is None:
                return res, 0
            out = self._newton_on(self._transcription(self._edges_of(res)), res, 0, held=held)
            return (self._polish_active_set(res) if out is None else out[0]), 0
        out = self._exact_point(tr, cur, last, level)
        return self._on_kinks_by_ipopt(res) if out is None else (out, level)

    def _kink_rounds(
        self, cur: OCPResult | BoxIterate, last: FixedSetSolution | None
    ) -> tuple[OCPResult | BoxIterate, FixedSetSolution | None, int, Transcription] | None:
        """The rounds of :meth:`_on_kinks` from ``cur`` (``last``: Newton's outcome behind it,
        if any): the point on the last mesh, Newton's outcome there (None if no round was
        needed and none was given), the rounds and that mesh; None where a Newton point is
        not accepted."""
        tr, level = self._transcription(self._edges_of(cur)), 0
        for _ in range(_KINK_ROUNDS):
            edges = self._mesh_at_kinks(cur)
            if edges is None:
                break
            # An intermediate mesh only places the next edges: its Newton point is taken
            # once it converges, whether or not its active set is exact (that of the final
            # mesh is corrected below until it is).
            tr = self._transcription(edges)
            out = self._newton_on(tr, cur, level + 1, exact=False, last=last, gates=False)
            if out is None:
                return None
            (cur, last), level = out, level + 1
        return cur, last, level, tr

    def _exact_point(
        self, tr: Transcription, cur: OCPResult | BoxIterate, last: FixedSetSolution, level: int
    ) -> OCPResult | None:
        """The result on ``tr`` from Newton's outcome ``last`` there (behind ``cur``): as it is
        if it is a strict local minimum with its exact active set, else with the active set
        corrected; None if Newton's point is not accepted."""
        problem = cur.problem
        if last.ok:
            # the intermediate meshes skip the second-order test: the point kept takes it
            scale = 1.0 / self.model.lqr(problem.delta).cost(problem.qdot0)
            p = tr.nlp_params([problem.gamma, problem.delta, scale])
            last = strict_minimum(self._box_kkt(tr), last, p, *tr.bounds(problem.qdot0))
            if not last.ok:
                return None
            return self._assemble_iterate(tr, problem, cur.stats, last)
        if not last.converged:
            return None
        new = corrected_active_set(
            last, *tr.bounds(problem.qdot0), self._box_mask(tr), sign_tol=self.method.tol
        )
        out = None if new is None else self._newton_on(tr, cur, level, held=new)
        return None if out is None else out[0]

    def _box_from_neighbour(
        self, tr: Transcription, problem: J2Problem, warm: OCPResult
    ) -> tuple[OCPResult | None, int]:
        """The box solution from a neighbouring solution of this solver by Newton alone, and
        the meshes it took after the first; ``(None, 0)`` where a Newton point is not
        accepted (then IPOPT solves, as from a cold start) or Newton is off.

        The neighbour's mesh has an edge at each of its saturation switches: Newton with the
        active set predicted from its solution held (corrected by the primal-dual update)
        on that mesh, from its point scaled to the new impact, takes the place of IPOPT on
        the first mesh; the kink rounds and the final point are those of :meth:`_on_kinks`
        and pass the same tests (IPOPT's tolerance, strict inequality on the free bounds,
        outward multipliers on the held ones, the inertia of a strict local minimum).
        """
        method = self.method
        if not (method.newton_fast_path and method.phase_split):
            return None, 0
        stats = SolveStats(
            solver_status=NEWTON_STATUS,
            degree=tr.d,
            scheme=method.scheme,
            horizon=method.horizon,
            warm_started=True,
            solver="newton",
            fast_path="accepted",
        )
        # the active set corrected on this mesh (its switches are placed from that solution),
        # the second-order test left to the point kept
        out = self._newton_on(
            tr,
            warm,
            0,
            problem=problem,
            stats=stats,
            inertia=False,
            gates=False,
            far=True,
        )
        if out is None:
            return None, 0
        # The switches move from the neighbour's edges by far more than within the rounds of
        # one problem, and with them the controls on a limit: the first round predicts its
        # active set from this solution's eq. 12 (as from IPOPT's) instead of holding the same
        # controls as on the neighbour's edges.
        rounds = self._kink_rounds(out[0], None)
        if rounds is None:
            return None, 0
        cur, last, level, tr = rounds
        if last is None:  # the neighbour's edges are on this problem's switches
            (cur, last), tr = out, self._transcription(self._edges_of(out[0]))
        res = self._exact_point(tr, cur, last, level)
        # Rounds that end with the edges off the switches (a fixed point of the rounds with a
        # stale active set) still give a KKT point of that mesh's NLP, but an arc end an
        # interval off moves J by ~1e-8, below what the gates resolve: the switches must be
        # on the edges.
        if res is None or self._switch_offset(res) > _NEIGHBOUR_SWITCH_TOL:
            return None, 0
        return res, level

    def _on_kinks_by_ipopt(self, res: OCPResult) -> tuple[OCPResult, int]:
        """:meth:`_on_kinks` by warm IPOPT re-solves, the active set polished after them."""
        level = 0
        for _ in range(_KINK_ROUNDS):
            if res.status is SolveStatus.NOT_CONVERGED:
                break
            edges = self._mesh_at_kinks(res)
            if edges is None:
                break
            level += 1
            res = self._solve_on(
                self._transcription(edges),
                res.problem,
                res,
                refinements=level,
                refinement_gate=False,
            )
        return self._polish_active_set(res), level

    def _edges_of(self, res: OCPResult) -> tuple[np.ndarray, np.ndarray]:
        warm = self._own(res)
        return warm.edges1, warm.edges2

    def _box_kkt(self, tr: Transcription) -> KKTNewton:
        """The KKT system of ``tr``'s structure (Newton with an active set held), built on
        first use; kept while the structure's compiled NLP is."""
        kkt = self._kkts.get(tr.structure)
        if kkt is None:
            kkt = KKTNewton(tr)
            if tr.structure in self._nlps:  # else its structure was evicted meanwhile
                self._kkts[tr.structure] = kkt
        return kkt

    def _active_from_ipopt(self, res: OCPResult) -> tuple[np.ndarray, np.ndarray] | None:
        """The controls of an interior-point solution that sit on a limit (to 1e-7 m of
        x_cop, IPOPT's barrier distance is far less) with a multiplier pushing outward, as
        masks over the NLP's variables; None if there are none."""
        warm = self._own(res)
        if warm is None:
            return None
        tr = self._transcription((warm.edges1, warm.edges2))
        m = self.model
        sl = slice(tr.nX, tr.nX + tr.nV)
        v, lv = warm.z[sl], warm.lam_x[sl]
        # CasADi's sign convention: lam_x < 0 on an active lower bound, > 0 on an upper one
        lo, hi = np.zeros(warm.z.size, bool), np.zeros(warm.z.size, bool)
        lo[sl] = (np.abs(v + m.d2) < 1e-7) & (lv < 0)
        hi[sl] = (np.abs(v - m.d1) < 1e-7) & (lv > 0)
        return (lo, hi) if (lo.any() or hi.any()) else None

    def _active_predicted(
        self, tr: Transcription, prev: OCPResult
    ) -> tuple[np.ndarray, np.ndarray]:
        """The active set on ``tr`` predicted from a solution on another mesh.

        An interval is on a limit where ``prev``'s unconstrained minimiser of H (eq. 12) at
        its midpoint is beyond it: the edges are on the switches, so an interval is on a limit
        or off it throughout (what the prediction misses, :func:`ocp._box.solve_active_set`
        corrects). Masks over the NLP's variables, lower and upper limit.
        """
        m = self.model
        edges = tr.interval_edges(prev.t_switch)
        u = box_free_torque(prev, 0.5 * (edges[:-1] + edges[1:]))
        lo, hi = np.zeros(tr.nX + tr.nV + 1, bool), np.zeros(tr.nX + tr.nV + 1, bool)
        lo[tr.nX : tr.nX + tr.nV] = np.repeat(u <= m.u_min, tr.d)
        hi[tr.nX : tr.nX + tr.nV] = np.repeat(u >= m.u_max, tr.d)
        return lo, hi

    def _newton_on(
        self,
        tr: Transcription,
        prev: OCPResult,
        level: int,
        *,
        held: tuple[np.ndarray, np.ndarray] | None = None,
        exact: bool = True,
        last: FixedSetSolution | None = None,
        gates: bool = True,
        problem: J2Problem | None = None,
        stats: SolveStats | None = None,
        inertia: bool | None = None,
        far: bool = False,
    ) -> tuple[OCPResult | BoxIterate, FixedSetSolution] | None:
        """The box NLP on ``tr`` by Newton with an active set held, from ``prev`` (a solution
        of this or another mesh; the same mesh: its own point), the active set ``held`` or
        predicted from ``prev``. ``last``, Newton's outcome behind ``prev``, gives the start
        and the active set instead when ``tr`` has the structure of its mesh: the variables
        are the same, only edges moved (onto the switches, where the multipliers of the
        controls on them are near zero: correcting its active set first would release them).
        With ``exact`` the active set is corrected until the point is a KKT point of the box
        NLP; otherwise a converged point is taken as it is. Returns the result (without
        ``gates``, a :class:`~ocp._box.BoxIterate` for the next mesh) and Newton's outcome, or
        None if Newton's point is not accepted. ``problem`` and ``stats``: the problem solved
        and the stats the result's add to, where they are not those of ``prev`` (a
        neighbouring problem's solution). ``inertia``: require the inertia of a strict
        minimum (default: with ``exact``); ``far``: from a neighbouring problem's solution
        (see :meth:`_newton_box`)."""
        problem = prev.problem if problem is None else problem
        base = prev.stats if stats is None else stats
        scale = 1.0 / self.model.lqr(problem.delta).cost(problem.qdot0)
        same = last is not None and last.z.size == tr.nX + tr.nV + 1
        if same and self._transcription(self._edges_of(prev)).structure == tr.structure:
            z0, kw = last.z, {"lam_g0": last.lam_g}
            held = held if held is not None else (last.on_lower, last.on_upper)
        else:
            same = False
        if not same:
            z0, kw = self._initial_point(tr, problem, prev, scale)
        if "lam_g0" not in kw:
            return None
        lo, hi = held if held is not None else self._active_predicted(tr, prev)
        t0 = time.perf_counter()
        inertia = exact if inertia is None else inertia
        sol = self._newton_box(
            tr,
            problem,
            z0,
            kw["lam_g0"],
            scale,
            lo,
            hi,
            exact=exact,
            inertia=inertia,
            far=far,
        )
        if not (sol.ok or (sol.converged and not exact)):
            return None
        stats = replace(
            base,
            iterations=base.iterations + sol.steps,
            solve_time_s=base.solve_time_s + time.perf_counter() - t0,
            build_time_s=base.build_time_s + tr.build_time,
            mesh=tr.describe(),
            n_intervals=tr.N,
            refinements=level,
        )
        if not gates:
            X, V, ts = tr.unpack(sol.z)
            lam_c = self._costates(tr, sol.lam_g, scale)
            it = BoxIterate(
                problem=problem,
                interpolant=piecewise_solution(tr, X, V * self.model.mg, ts, lam_c),
                t_switch=ts,
                warm=self._warm_start(tr, sol.z, sol.lam_g, sol.lam_x, scale, None),
                stats=stats,
            )
            return it, sol
        return self._assemble_iterate(tr, problem, stats, sol), sol

    @staticmethod
    def _costates(tr: Transcription, lam_g: np.ndarray, scale: float) -> np.ndarray:
        """Costates at the collocation points from the collocation multipliers, as
        :meth:`_assemble` recovers them (λ = -ν / (s B))."""
        nu = lam_g[: tr.n_col_eq].reshape(tr.N * tr.d, 2)
        return -nu / (scale * tr.col_weights)[:, None]

    def _assemble_iterate(
        self, tr: Transcription, problem: J2Problem, stats: SolveStats, sol: FixedSetSolution
    ) -> OCPResult:
        """The result, with its gates, of Newton's point ``sol`` on ``tr``."""
        scale = 1.0 / self.model.lqr(problem.delta).cost(problem.qdot0)
        raw = stats.solver_status  # IPOPT's, of the solve Newton continues
        return self._assemble(tr, problem, sol.z, sol.lam_g, sol.lam_x, scale, raw, stats)

    def _resolve(
        self, tr: Transcription, problem: J2Problem, warm: OCPResult, level: int
    ) -> OCPResult:
        """A solve on a refined mesh; with the box, the active set is fixed on the limits
        before the refinement gate."""
        if not self.box:
            return self._solve_on(tr, problem, warm, refinements=level)
        res = self._solve_on(tr, problem, warm, refinements=level, refinement_gate=False)
        if res.status is not SolveStatus.NOT_CONVERGED:
            held = self._active_from_ipopt(res)
            if held is not None:
                out = self._newton_on(tr, res, level, held=held)
                res = self._polish_active_set(res) if out is None else out[0]
        return self._with_refinement_gate(res)

    def _with_refinement_gate(self, res: OCPResult) -> OCPResult:
        """Add the mesh-refinement gate to a result whose other gates passed."""
        if res.status is not SolveStatus.OPTIMAL:
            return res
        if not self.method.check_refinement:
            return replace(
                res, message=res.message + "; refinement gate skipped (check_refinement=False)"
            )
        t0 = time.perf_counter()
        gate = (
            self._box_refinement_gate(res)
            if self.box
            else self._refinement_gate(res.problem, res, res.cost)
        )
        gates = [*res.gates, gate]
        status, message = verdict(res.stats.solver_status, gates)
        stats = replace(res.stats, check_time_s=res.stats.check_time_s + time.perf_counter() - t0)
        return replace(res, status=status, message=message, gates=tuple(gates), stats=stats)

    def _box_refinement_gate(self, res: OCPResult) -> Gate:
        """The refinement gate of a box solution: J on the mesh with every interval bisected,
        by Newton with the active set of ``res`` held (each interval's halves on the limit
        where the interval is), else by a warm IPOPT solve."""
        problem, J, m = res.problem, res.cost, self.model
        tol = self.method.gates.refinement
        warm = self._own(res)
        tr2 = self._transcription(
            tuple(split_intervals(e, np.ones(e.size - 1, bool)) for e in (warm.edges1, warm.edges2))
        )
        tr = self._transcription((warm.edges1, warm.edges2))
        lo, hi = (self._bisected_active_set(tr, tr2, res, b) for b in (-m.d2, m.d1))
        scale = 1.0 / self.model.lqr(problem.delta).cost(problem.qdot0)
        z0, kw = self._initial_point(tr2, problem, res, scale)
        # J is all the gate takes from the refined NLP: its first-order KKT point (the test
        # of IPOPT's answer, which the gate falls back to) without the second-order one
        sol = (
            self._newton_box(tr2, problem, z0, kw["lam_g0"], scale, lo, hi, inertia=False)
            if "lam_g0" in kw
            else None
        )
        if sol is not None and sol.ok:
            J2 = sol.f / scale
            detail = f"Newton on the refined KKT system, active set held, {sol.steps} steps"
        else:
            tr2, J2, detail = self._refined_cost(problem, res, newton=False)
        return _refinement(tr2.N, J2, J, tol, detail)

    def _box_mask(self, tr: Transcription) -> np.ndarray:
        """The variables with the torque limits (11): the controls."""
        box = np.zeros(tr.nX + tr.nV + 1, bool)
        box[tr.nX : tr.nX + tr.nV] = True
        return box

    def _newton_box(
        self,
        tr: Transcription,
        problem: J2Problem,
        z0: np.ndarray,
        lam0: np.ndarray,
        scale: float,
        lo: np.ndarray,
        hi: np.ndarray,
        *,
        exact: bool = True,
        inertia: bool = True,
        far: bool = False,
    ) -> FixedSetSolution:
        """:func:`ocp._box.solve_active_set` on ``tr``'s NLP from a start and an active set
        (without ``exact``, no correction of the active set; without ``inertia``, no
        second-order test). ``far``: the start is a neighbouring problem's solution, not one
        of this problem on another mesh: the fast path's step budget, and Newton gives way
        to IPOPT at the first step that does not halve the residual (from a good start
        none; from a poor one each further step costs a share of IPOPT's solve)."""
        lbx, ubx = tr.bounds(problem.qdot0)
        return solve_active_set(
            self._box_kkt(tr),
            z0,
            lam0,
            tr.nlp_params([problem.gamma, problem.delta, scale]),
            lbx,
            ubx,
            lo,
            hi,
            self._box_mask(tr),
            tol=self.method.tol,
            max_steps=_FAST_STEPS if far else _NEWTON_STEPS,
            # a multiplier within IPOPT's tolerance of zero is zero at the accuracy every
            # other KKT condition is held to (a control on the switch itself has one ~0)
            sign_tol=self.method.tol,
            max_updates=_ACTIVE_SET_UPDATES if exact else 0,
            inertia=inertia,
            stall=_FAR_STALL if far else None,
        )

    @staticmethod
    def _bisected_active_set(
        tr: Transcription, tr2: Transcription, res: OCPResult, limit: float
    ) -> np.ndarray:
        """The controls of ``tr2`` (every interval of ``tr`` bisected) predicted on ``limit``
        from the solution ``res`` on ``tr``: those at a collocation point of ``tr`` held
        there, those between two consecutive points of ``tr`` that are both held, those in an
        interval of ``tr`` held throughout (its first ones follow a point just inside the
        limit, where an arc starts on the edge), and those where ``res``'s control
        polynomial reaches the limit (next to a switch, between a point on the limit and one
        just inside it)."""
        z = res.warm.z
        on = z[tr.nX : tr.nX + tr.nV] == limit
        ts = res.t_switch
        tc = tr.node_times(ts)[tr.col_idx.ravel()]
        tc2 = tr2.node_times(ts)[tr2.col_idx.ravel()]
        i = np.searchsorted(tc, tc2)
        hi_i = np.minimum(i, tc.size - 1)
        lo_i = np.maximum(i - 1, 0)
        # a point of tr2 on one of tr (to round-off in the node times) takes its side
        same = np.abs(tc[hi_i] - tc2) <= 1e-12 * tr.method.horizon
        pts = np.where(same, on[hi_i], on[lo_i] & on[hi_i])
        full = on.reshape(tr.N, tr.d).all(axis=1)
        pts |= np.repeat(full, 2 * tr2.d)  # interval k of tr is intervals 2k, 2k+1 of tr2
        u = res.interpolant.raw(tc2)[1] / tr.model.mg
        pts |= (u >= limit) if limit > 0 else (u <= limit)
        out = np.zeros(tr2.nX + tr2.nV + 1, bool)
        out[tr2.nX : tr2.nX + tr2.nV] = pts
        return out

    def _polish_active_set(self, res: OCPResult) -> OCPResult:
        """Re-solve with the controls that sit on a torque limit fixed exactly on it.

        An interior-point solution keeps every active bound a barrier distance away
        (``z (v - limit) ≈ mu``, ``mu`` down to 1e-11 on the scaled cost), so the cost of a
        saturated arc is too high by about the number of active points times ``mu``. With the
        active set fixed the limits hold exactly and the rest of the NLP is re-solved, warm
        started, in a step or two; if the multipliers of the fixed controls do not push
        outward the active set was wrong and the first solution is kept.
        """
        if res.status is SolveStatus.NOT_CONVERGED or self._own(res) is None:
            return res
        warm = self._own(res)
        tr = self._transcription((warm.edges1, warm.edges2))
        m = self.model
        sl = slice(tr.nX, tr.nX + tr.nV)
        v, lv = warm.z[sl], warm.lam_x[sl]
        # on the limit to 1e-7 m of x_cop with a multiplier pushing outward (CasADi's sign
        # convention: lam_x < 0 on an active lower bound, > 0 on an upper one)
        lo = (np.abs(v + m.d2) < 1e-7) & (lv < 0)
        hi = (np.abs(v - m.d1) < 1e-7) & (lv > 0)
        if not (lo.any() or hi.any()):
            return res
        problem = res.problem
        lbx, ubx = tr.bounds(problem.qdot0)
        vals = np.where(lo, -m.d2, m.d1)
        z0 = np.array(warm.z)
        z0[sl] = np.where(lo | hi, vals, v)
        lbx[sl] = np.where(lo | hi, vals, lbx[sl])
        ubx[sl] = np.where(lo | hi, vals, ubx[sl])
        solver = tr._solver(warm=True)
        t0 = time.perf_counter()
        sol = solver(
            x0=np.clip(z0, lbx, ubx),
            p=[problem.gamma, problem.delta, warm.scale],
            lbx=lbx,
            ubx=ubx,
            lbg=tr.lbg,
            ubg=tr.ubg,
            lam_g0=warm.lam_g,
            lam_x0=warm.lam_x,
        )
        raw = str(solver.stats().get("return_status", "unknown"))
        lam_x = np.asarray(sol["lam_x"]).ravel()
        if raw != "Solve_Succeeded" or np.any(lam_x[sl][lo] > 0) or np.any(lam_x[sl][hi] < 0):
            return res
        stats = replace(
            res.stats,
            iterations=res.stats.iterations + int(solver.stats().get("iter_count", 0)),
            solve_time_s=res.stats.solve_time_s + time.perf_counter() - t0,
        )
        z = np.asarray(sol["x"]).ravel()
        lam_g = np.asarray(sol["lam_g"]).ravel()
        return self._assemble(tr, problem, z, lam_g, lam_x, warm.scale, raw, stats)

    def _switches(self, res: OCPResult | BoxIterate) -> tuple[Transcription, list[float]]:
        """The mesh of ``res`` and its saturation switches [s]: the roots of
        ``u_free(t) - limit``, with the unconstrained minimiser
        ``u_free = λ2 (mg)² / (2 I (1 + γ qdot²))`` of H (eq. 12), which is smooth across the
        switch (the costates are), evaluated on the solution's interpolants."""
        warm = self._own(res)
        tr = self._transcription((warm.edges1, warm.edges2))
        m = self.model
        v = warm.z[tr.nX : tr.nX + tr.nV]
        tc = tr.node_times(res.t_switch)[tr.col_idx.ravel()]
        # on the limit to within 1 µm of x_cop: IPOPT keeps interior iterates a little inside
        tol = 1e-6
        side = np.where(np.abs(v - m.d1) < tol, 1, np.where(np.abs(v + m.d2) < tol, -1, 0))

        def gap(t, limit):
            return box_free_torque(res, t) - limit

        u_free = box_free_torque_scalar(res)  # the same values, for brentq's scalar calls
        kinks = []
        for i in np.flatnonzero(side[1:] != side[:-1]):
            limit = m.u_max if (side[i] or side[i + 1]) > 0 else m.u_min
            # bracket the root near the transition: a few collocation points either side,
            # since the costates next to an active limit are only approximately those of (12)
            lo, hi = tc[max(i - 3, 0)], tc[min(i + 4, tc.size - 1)]
            ts_ = np.linspace(lo, hi, 61)
            f = gap(ts_, limit)
            roots = np.flatnonzero(f[:-1] * f[1:] < 0)
            if roots.size:
                mid = 0.5 * (tc[i] + tc[i + 1])
                j = roots[np.argmin(np.abs(ts_[roots] - mid))]
                kinks.append(
                    brentq(lambda t, lim=limit: u_free(t) - lim, ts_[j], ts_[j + 1], xtol=1e-13)
                )
        return tr, kinks

    def _switch_offset(self, res: OCPResult | BoxIterate) -> float:
        """How far [s] the saturation switch of ``res`` farthest from an edge of its mesh is
        from the nearest one (0 without switches)."""
        tr, kinks = self._switches(res)
        return max((_edge_distance(tr, res.t_switch, tk) for tk in kinks), default=0.0)

    def _mesh_at_kinks(self, res: OCPResult | BoxIterate) -> tuple[np.ndarray, np.ndarray] | None:
        """The solver's first mesh with an edge at every saturation switch of ``res``
        (:meth:`_switches`), or None if the mesh of ``res`` has one at each (to
        ``_KINK_TOL``)."""
        tr, kinks = self._switches(res)
        ts = res.t_switch
        if all(_edge_distance(tr, ts, tk) < _KINK_TOL for tk in kinks):
            return None
        T = tr.method.horizon

        def place(tk, e1, e2):
            """The phase's edges, the normalised position of ``tk`` in it, and its time scale."""
            return (e1, tk / ts, ts) if tk < ts else (e2, (tk - ts) / (T - ts), T - ts)

        # The edges are put into the solver's first mesh, not into this one: a warm start
        # from a neighbouring problem brings that problem's switch edges, which would pile up
        # over a sweep (a new mesh structure, and compiled NLP, at every step).
        e1, e2 = (e.copy() for e in self._base.edges)
        for tk in kinks:
            e, pos, L = place(tk, e1, e2)
            j = int(np.argmin(np.abs(e - pos)))
            width = np.diff(e)[min(j, e.size - 2)]
            if abs(e[j] - pos) * L < _KINK_TOL:
                continue  # already on an edge
            if 0 < j < e.size - 1 and abs(e[j] - pos) < 0.25 * width:
                e[j] = pos  # move a nearby edge rather than create a sliver interval
            else:
                e = np.sort(np.r_[e, pos])
            if tk < ts:
                e1 = e
            else:
                e2 = e
        return e1, e2

    def sweep(
        self, gammas, qdot0s, delta: float = 0.0, *, similarity: bool = True
    ) -> list[OCPResult]:
        """Solve a grid of (γ, q̇0) at one δ, ordered for continuation.

        Parameters
        ----------
        gammas, qdot0s : sequence of float
            The grid.
        delta : float
            x_com weight.
        similarity : bool
            Where the exact map ``J(γ, r q̇0) = r² J(γ r², q̇0)`` holds (linear model, no box),
            solve only the distinct ``γ r²`` at the impact of largest magnitude, in increasing
            order, each warm-started from the previous one, and derive every case from its
            reference (:func:`ocp._similarity.scale_result`; the message says so). A reference
            that is not optimal is not used: its cases are solved directly. ``False``: every
            case is solved, for each q̇0 with γ increasing, warm-started from the previous γ.

        Returns
        -------
        list of OCPResult
            In the order of the grid (q̇0 outer, γ inner).
        """
        if similarity and not self.box and not self.nonlinear:
            return self._similar_sweep(list(gammas), list(qdot0s), delta)
        out = []
        for v in qdot0s:
            prev = None
            for g in sorted(gammas):
                r = self.solve(g, v, delta, warm_start=prev)
                out.append(r)
                if r.ok:
                    prev = r
        order = {
            (v, g): i for i, (v, g) in enumerate((v, g) for v in qdot0s for g in sorted(gammas))
        }
        return [out[order[(v, g)]] for v in qdot0s for g in gammas]

    def _similar_sweep(self, gammas: list, qdot0s: list, delta: float) -> list[OCPResult]:
        from ocp._similarity import (
            reference_impact,
            scale_result,
            similarity_applies,
            similarity_targets,
        )

        cases = [(float(g), float(v)) for v in qdot0s for g in gammas]
        mapped = [c for c in cases if similarity_applies(self.problem(c[0], c[1], delta))]
        if not mapped:
            return [self.solve(g, v, delta) for g, v in cases]
        qref = reference_impact(v for _, v in mapped)
        done: dict[tuple[float, float], OCPResult] = {}
        prev = None
        for g_ref, members in similarity_targets(mapped, qref):
            ref = self.solve(g_ref, qref, delta, warm_start=prev)
            if ref.ok:
                prev = ref
            for g, v in members:
                if (g, v) == (g_ref, qref):
                    done[(g, v)] = ref
                elif ref.ok:
                    done[(g, v)] = scale_result(ref, self.problem(g, v, delta))
                else:  # never turn a case a direct solve answers into a failure
                    done[(g, v)] = self.solve(g, v, delta, warm_start=prev)
        return [done[c] if c in done else self.solve(c[0], c[1], delta) for c in cases]

    # -- internals ---------------------------------------------------------------------------
    def _trivial(self, problem: J2Problem) -> OCPResult:
        tr = self._base
        t = tr.node_times(0.5 * self.method.horizon)
        z = np.zeros((t.size, 2))
        zc = np.zeros(tr.col_idx.size)
        tc = t[tr.col_idx.ravel()]
        w = np.diff(tr.interval_edges(0.5 * self.method.horizon)).repeat(tr.d) * np.tile(
            tr.tab.B, tr.N
        )

        return OCPResult(
            problem=problem,
            status=SolveStatus.OPTIMAL,
            message="qdot0 = 0: the upright equilibrium is optimal (u = 0, J = 0)",
            t=t,
            x=z,
            u=np.zeros(t.size),
            costates=z.copy(),
            x_cop=np.zeros(t.size),
            cost=0.0,
            cost_terms=CostTerms(0.0, 0.0, 0.0),
            peak_torque=0.0,
            peak_power=0.0,
            t_switch=math.nan,
            quad_t=tc,
            quad_w=w,
            quad_x=np.zeros((tc.size, 2)),
            quad_u=zc,
            gates=(),
            stats=SolveStats(mesh=self.method.describe(), horizon=self.method.horizon),
            interpolant=ZeroSolution(),
        )

    def _lqr_guess(self, problem: J2Problem):
        """The J1 closed loop from ``(0, qdot0)`` (torque clipped by the box) and its first zero
        of ``qdot``."""
        m = self.model
        g = m.lqr(problem.delta)

        def traj(t):
            xs, u = g.trajectory(t, problem.qdot0)
            if problem.box:
                u = np.clip(u, m.u_min, m.u_max)
            return xs, u

        # first zero crossing of qdot under LQR
        tt = np.linspace(1e-4, self.method.horizon, 2001)
        qd = traj(tt)[0][:, 1] * np.sign(problem.qdot0)
        idx = np.flatnonzero(qd <= 0)
        if idx.size:
            i = idx[0]
            ts = brentq(lambda s: traj(s)[0][0, 1], tt[i - 1], tt[i]) if i > 0 else tt[0]
        else:
            ts = 0.25 * self.method.horizon
        return traj, float(ts)

    def _initial_point(
        self, tr: Transcription, problem: J2Problem, warm: OCPResult | None, scale: float
    ) -> tuple[np.ndarray, dict]:
        """Primal start and, when a solution is at hand, dual start (``lam_g0``/``lam_x0``).

        From a result of the same mesh the primal and dual values are reused as they are; from
        any other result (another mesh level, the indirect solver) the states, controls and
        costates are interpolated and the multipliers rebuilt from the costates
        (``ν = -s B λ``, and the bound multipliers of the controls from ``∂H/∂v``).
        """
        qdot0 = problem.qdot0
        same_side = (
            warm is not None
            and np.sign(warm.problem.qdot0) == np.sign(qdot0)
            and warm.interpolant is not None
        )
        if not same_side:
            traj, ts = self._lqr_guess(problem)
            z0 = tr.guess_from(traj, ts)
            if problem.gamma > _LQR_DUALS_GAMMA or problem.box:
                return z0, {}  # far from the LQR: IPOPT's own (cold) start converges faster
            # Near γ = 0 the LQR is (nearly) the answer: its costates λ = 2 P x give the duals,
            # and a warm start converges in 1-2 iterations (exactly the LQR at γ = 0).
            P = self.model.lqr(problem.delta).P
            tc = tr.node_times(ts)[tr.col_idx.ravel()]
            lam = 2.0 * traj(tc)[0] @ P
            lam_g0 = np.zeros(tr.ng)
            lam_g0[: tr.n_col_eq] = (-(scale * np.tile(tr.tab.B, tr.N))[:, None] * lam).ravel()
            return z0, {"lam_g0": lam_g0, "lam_x0": np.zeros(z0.size)}
        r = qdot0 / warm.problem.qdot0  # scale the guess to the new impact (exact for J1)
        own = self._own(warm)
        if own is not None and mesh_key((own.edges1, own.edges2)) == tr.mesh_key:
            z0 = np.array(own.z)
            z0[: tr.nX + tr.nV] *= r
            # ν = -s B λ and λ scales like the state: ν scales like s·r
            fac = scale / own.scale * r
            return z0, {"lam_g0": own.lam_g * fac, "lam_x0": own.lam_x * fac}
        ts = warm.t_switch if np.isfinite(warm.t_switch) else self._lqr_guess(problem)[1]

        def traj(t):
            x, u = warm(t)
            return x * r, u * r

        z0 = tr.guess_from(traj, ts)
        if not tr.method.phase_split and np.isfinite(warm.t_switch):
            return z0, {}
        if (
            isinstance(warm.interpolant, PiecewisePolynomial)
            and warm.interpolant.lamcoef is not None
        ):
            lam_at = warm.interpolant.costate
        else:

            def lam_at(t):
                return np.column_stack(
                    [np.interp(t, warm.t, warm.costates[:, i]) for i in range(2)]
                )

        X, V, ts = tr.unpack(z0)
        tc = tr.node_times(ts)[tr.col_idx.ravel()]
        lam = lam_at(tc) * r
        Bt = np.tile(tr.tab.B, tr.N)
        nu = -(scale * Bt)[:, None] * lam
        lam_g0 = np.zeros(tr.ng)
        lam_g0[: tr.n_col_eq] = nu.ravel()
        m = self.model
        xc = X[tr.col_idx.ravel()]
        H_v = 2 * V * (1 + problem.gamma * xc[:, 1] ** 2) - lam[:, 1] * m.mg / m.I
        h = np.diff(tr.interval_edges(ts))
        lam_x0 = np.zeros(tr.nX + tr.nV + 1)
        if tr.box:
            lam_x0[tr.nX : tr.nX + tr.nV] = -scale * np.repeat(h, tr.d) * Bt * H_v
        return z0, {"lam_g0": lam_g0, "lam_x0": lam_x0}

    def _refine_where_needed(self, res: OCPResult) -> tuple[np.ndarray, np.ndarray]:
        """Bisect the intervals whose local defect is within 1/10 of the largest."""
        warm = self._own(res)
        N1 = warm.edges1.size - 1
        defect = warm.defect
        if defect is None or not np.any(defect > 0):
            which = np.ones(N1 + warm.edges2.size - 1, bool)
        else:
            which = defect >= 0.1 * defect.max()
        return (split_intervals(warm.edges1, which[:N1]), split_intervals(warm.edges2, which[N1:]))

    def _solve_on(
        self,
        tr: Transcription,
        problem: J2Problem,
        warm: OCPResult | None,
        *,
        refinements: int,
        refinement_gate: bool = True,
    ) -> OCPResult:
        m = self.model
        gamma, delta, qdot0 = problem.gamma, problem.delta, problem.qdot0
        scale = 1.0 / m.lqr(delta).cost(qdot0)
        p = np.array([gamma, delta, scale])
        lbx, ubx = tr.bounds(qdot0)
        z0, kw = self._initial_point(tr, problem, warm, scale)
        use_warm = bool(kw)
        z0 = np.clip(z0, lbx, ubx)
        t0 = time.perf_counter()
        p_start = self._continuation_start(tr, warm, problem)
        fast, used = self._fast_path(tr, z0, kw, p, lbx, ubx, p_start), "newton"
        if (fast is None or not fast.converged) and (warm is None or not use_warm):
            # a start from the LQR guess (with or without its duals) that Newton did not finish
            cold = self._cold_path(tr, problem, z0, p, lbx, ubx)
            if cold is not None:
                fast, used = cold, "ipm"
        if fast is not None and fast.converged:
            z, lam_g = fast.z, fast.lam
            lam_x = np.zeros(z.size)  # every bound of a free variable is inactive
            lam_x[tr.newton().fixed] = fast.lam_fixed
            raw, iters = NEWTON_STATUS, fast.steps
        else:
            solver = tr._solver(warm=use_warm)
            sol = solver(x0=z0, p=p, lbx=lbx, ubx=ubx, lbg=tr.lbg, ubg=tr.ubg, **kw)
            st = solver.stats()
            raw = str(st.get("return_status", "unknown"))
            iters = int(st.get("iter_count", -1))
            z = np.asarray(sol["x"]).ravel()
            lam_g = np.asarray(sol["lam_g"]).ravel()
            lam_x = np.asarray(sol["lam_x"]).ravel()
            used = "ipopt"
        solve_time = time.perf_counter() - t0
        stats = SolveStats(
            iterations=iters,
            build_time_s=tr.build_time,
            solve_time_s=solve_time,
            solver_status=raw,
            mesh=tr.describe(),
            n_intervals=tr.N,
            degree=tr.d,
            scheme=tr.method.scheme,
            horizon=tr.method.horizon,
            warm_started=use_warm,
            refinements=refinements,
            solver=used,
            fast_path="" if fast is None else ("accepted" if fast.converged else fast.reason),
        )
        res = self._assemble(tr, problem, z, lam_g, lam_x, scale, raw, stats)
        return self._with_refinement_gate(res) if refinement_gate else res

    def _fast_path(
        self,
        tr: Transcription,
        z0: np.ndarray,
        kw: dict,
        p: np.ndarray,
        lbx,
        ubx,
        p_start: np.ndarray | None = None,
    ) -> NewtonOutcome | None:
        """Newton's method on the NLP's KKT conditions from a primal-dual start (None where
        the fast path does not apply: torque limits, a fixed mesh, no multipliers, or off).

        Accepted (``converged``) only if the unscaled residuals reach IPOPT's ``tol`` strictly
        inside every bound (bound multipliers zero: a KKT point of the NLP with its
        inequalities), the steps shrink (quadratic convergence) and the KKT inertia is that
        of a strict local minimum; see :meth:`KKTNewton.solve`.

        Where Newton from the start fails to converge (it stalls, diverges or runs out of
        steps: the start is outside its region of fast convergence) and the start is the
        solution of the parameters ``p_start`` (a neighbouring γ, δ on the same mesh), the
        parameters are continued: the NLP at the midpoint of ``p_start`` and ``p`` is solved
        first (the same strict tests; bisected again, down to ``_CONTINUATION_DEPTH``
        levels), and its point starts the solve at ``p``. The point accepted is always
        one of the NLP at ``p`` passing every test.
        """
        method = tr.method
        if self.box or not (method.newton_fast_path and method.phase_split) or "lam_g0" not in kw:
            return None
        kkt = tr.newton()

        def newton(z, lam, p_from, p_to):
            return kkt.solve(
                z,
                tr.nlp_params(p_to),
                lam,
                lbx,
                ubx,
                tol=method.tol,
                max_steps=_FAST_STEPS,
                strict=True,
                p_start=None if p_from is None else tr.nlp_params(p_from),
            )

        def continued(z, lam, p_from, p_to, depth: int) -> tuple[NewtonOutcome, int]:
            out = newton(z, lam, p_from, p_to)
            if out.converged or depth == 0 or not out.reason.startswith(_CONTINUABLE):
                return out, out.steps
            mid = 0.5 * (p_from + p_to)
            first, n1 = continued(z, lam, p_from, mid, depth - 1)
            if not first.converged:
                return out, out.steps + n1
            second, n2 = continued(first.z, first.lam, mid, p_to, depth - 1)
            return second, out.steps + n1 + n2

        if p_start is None:
            return newton(z0, kw["lam_g0"], None, p)
        out, steps = continued(z0, kw["lam_g0"], p_start, p, _CONTINUATION_DEPTH)
        return replace(out, steps=steps)

    def _continuation_start(
        self, tr: Transcription, warm: OCPResult | None, problem: J2Problem
    ) -> np.ndarray | None:
        """The NLP parameters ``(γ, δ, s)`` at which the fast path's start on ``tr`` is a
        solution (the warm start's γ and δ with this problem's cost scale, to which its
        multipliers are scaled), or None if there are none other than the problem's own: no
        own warm start, one of another mesh (interpolated) or of another impact."""
        own = self._own(warm)
        if (
            own is None
            or warm.problem.qdot0 != problem.qdot0
            or mesh_key((own.edges1, own.edges2)) != tr.mesh_key
            or (warm.problem.gamma, warm.problem.delta) == (problem.gamma, problem.delta)
        ):
            return None
        scale = 1.0 / self.model.lqr(problem.delta).cost(problem.qdot0)
        return np.array([warm.problem.gamma, warm.problem.delta, scale])

    def _cold_path(
        self, tr: Transcription, problem: J2Problem, z0: np.ndarray, p: np.ndarray, lbx, ubx
    ) -> IPMOutcome | None:
        """The cold solve of :class:`ocp._ipm.ColdSolve` from the LQR guess ``z0``, accepted
        under the fast path's strict Newton tests (None where it does not apply: torque limits,
        a fixed mesh, or either switched off)."""
        method = tr.method
        on = method.cold_interior_point and method.newton_fast_path and method.phase_split
        if self.box or not on:
            return None
        cold = self._colds.get(tr.structure)
        if cold is None:
            cold = self._colds[tr.structure] = ColdSolve(tr)
        lqr, qdot0 = self.model.lqr(problem.delta), problem.qdot0

        def guess(t):
            return lqr.trajectory(t, qdot0)

        return cold.solve(tr, guess, z0, p, lbx, ubx, tol=method.tol, qdot0=qdot0)

    def _warm_start(self, tr: Transcription, z, lam_g, lam_x, scale, defect) -> DirectWarmStart:
        """The primal-dual point of ``tr``'s NLP as a warm start of this solver."""
        return DirectWarmStart(
            signature=self.signature,
            edges1=tr.edges1,
            edges2=tr.edges2,
            z=z,
            lam_g=lam_g,
            lam_x=lam_x,
            scale=scale,
            defect=defect,
        )

    def _assemble(
        self, tr: Transcription, problem: J2Problem, z, lam_g, lam_x, scale, raw, stats: SolveStats
    ) -> OCPResult:
        m = self.model
        t_chk = time.perf_counter()
        X, V, ts = tr.unpack(z)
        t_nodes = tr.node_times(ts)
        u_col = V * m.mg
        d, N = tr.d, tr.N
        lam_c = self._costates(tr, lam_g, scale)
        sol = piecewise_solution(tr, X, u_col, ts, lam_c)
        col = tr.col_idx.ravel()
        xc = X[col]
        edges = tr.interval_edges(ts)
        h = np.diff(edges)
        tq = (edges[:-1, None] + h[:, None] * tr.quad_tau[None, :]).ravel()
        wq = (h[:, None] * tr.quad_wts[None, :]).ravel()
        # state-grid arrays: for Radau the grid is node 0 plus the collocation points
        missing = tr.non_collocation_nodes
        u_nodes = np.empty(tr.n_nodes)
        u_nodes[col] = u_col  # exact values where they are defined
        lam_nodes = np.full((tr.n_nodes, 2), np.nan)
        lam_nodes[col] = lam_c
        # extrapolate the control and the costates to the nodes that are not collocation
        # points: the interpolant's polynomials there, by the control basis at their place
        if missing.size:
            k, basis = tr.non_collocation_interval, tr.non_collocation_basis
            u_miss = np.einsum("nj,nj->n", basis, u_col.reshape(N, d)[k])
            u_nodes[missing] = u_miss if sol.u_limits is None else np.clip(u_miss, *sol.u_limits)
            lam_nodes[missing] = np.einsum("nj,nji->ni", basis, lam_c.reshape(N, d, 2)[k])

        gates: list[Gate] = []
        converged = raw in CONVERGED
        gamma, delta = problem.gamma, problem.delta
        run_c = problem.running_cost(xc[:, 0], xc[:, 1], u_col)
        # the interpolant at the quadrature points, by the bases there (J and the gates are
        # those of the transcription: its polynomials, not clipped)
        Xint = X[tr.start_idx[:, None] + np.arange(d + 1)[None, :]]  # (N, d+1, 2)
        xq = np.matmul(tr.quad_state_basis, Xint).reshape(-1, 2)
        uq = (u_col.reshape(N, d) @ tr.quad_control_basis.T).ravel()
        J_terms = np.array(
            [
                np.sum(wq * (uq / m.mg) ** 2),
                np.sum(wq * delta * (m.l * xq[:, 0]) ** 2),
                np.sum(wq * gamma * (xq[:, 1] * uq / m.mg) ** 2),
            ]
        )
        xT = X[-1]
        P = m.lqr(delta).P
        term = float(xT @ P @ xT)
        P_cop, P_com = m.lqr_cost_split(delta)
        cost_terms = CostTerms(
            J_terms[0] + float(xT @ P_cop @ xT), J_terms[1] + float(xT @ P_com @ xT), J_terms[2]
        )
        J = float(J_terms.sum() + term)
        defect = None
        if converged:
            run_q = problem.running_cost(xq[:, 0], xq[:, 1], uq)
            J_int = (wq * run_q).reshape(N, -1).sum(axis=1)
            more, defect = local_gates(
                tr, problem, sol, X, xc, u_col, lam_c, run_c, J, J_int, self.method.gates
            )
            gates.extend(more)
        # dense evaluation for peaks (the torque peak is at t = 0 or at the switch)
        peak_torque, peak_power = _peaks(sol, t_nodes, tr.dense_grid, u_col, xc[:, 1])

        status, message = verdict(raw, gates)
        warm = self._warm_start(tr, z, lam_g, lam_x, scale, defect)
        res = OCPResult(
            problem=problem,
            status=status,
            message=message,
            t=t_nodes,
            x=X,
            u=u_nodes,
            costates=lam_nodes,
            x_cop=u_nodes / m.mg,
            cost=J,
            cost_terms=cost_terms,
            peak_torque=peak_torque,
            peak_power=peak_power,
            t_switch=(
                ts if tr.method.phase_split else first_crossing(sol, problem, tr.method.horizon)
            ),
            quad_t=tq,
            quad_w=wq,
            quad_x=xq,
            quad_u=uq if sol.u_limits is None else np.clip(uq, *sol.u_limits),
            gates=tuple(gates),
            stats=stats,
            method="direct",
            interpolant=sol,
            warm=warm,
        )
        return replace(res, stats=replace(stats, check_time_s=time.perf_counter() - t_chk))

    def _refinement_gate(self, problem: J2Problem, res_stub: OCPResult, J: float) -> Gate:
        """J on a mesh with every interval bisected, from this solution (primal, dual)."""
        tr2, J2, detail = self._refined_cost(problem, res_stub, newton=not self.box)
        return _refinement(tr2.N, J2, J, self.method.gates.refinement, detail)

    def _refined_cost(
        self, problem: J2Problem, res_stub: OCPResult, *, newton: bool
    ) -> tuple[Transcription, float | None, str]:
        """The optimal J of the NLP on the mesh with every interval bisected.

        Started from the interpolated solution and multipliers. With ``newton``, by Newton's
        method on the refined NLP's KKT conditions (bounds left out): accepted only if it
        converges to IPOPT's tolerance on the unscaled residuals within a few steps and the
        point it converges to satisfies every bound strictly, so that it is the KKT point
        IPOPT would find (inactive bounds, zero bound multipliers). Otherwise, and without
        ``newton``, by a warm-started IPOPT solve. Returns the refined transcription, J (None
        if no solve converged) and how J was found (or why not).
        """
        warm = self._own(res_stub)
        tr2 = self._transcription(
            tuple(split_intervals(e, np.ones(e.size - 1, bool)) for e in (warm.edges1, warm.edges2))
        )
        scale = 1.0 / self.model.lqr(problem.delta).cost(problem.qdot0)
        lbx, ubx = tr2.bounds(problem.qdot0)
        p = np.array([problem.gamma, problem.delta, scale])
        # Newton from the solution interpolated onto the refined mesh: by constant maps for
        # the solution's own problem, else (a neighbour's solution) by the interpolant
        bisected = newton and res_stub.problem == problem
        if bisected:
            tr = self._transcription((warm.edges1, warm.edges2))
            z0, lam0 = self._bisected_start(tr, tr2, warm, scale)
            J2, how = self._newton_cost(tr2, np.clip(z0, lbx, ubx), lam0, p, lbx, ubx)
            if J2 is not None:
                return tr2, J2 / scale, how
        z0, kw = self._initial_point(tr2, problem, res_stub, scale)
        z0 = np.clip(z0, lbx, ubx)
        if newton and not bisected and "lam_g0" in kw:
            J2, how = self._newton_cost(tr2, z0, kw["lam_g0"], p, lbx, ubx)
            if J2 is not None:
                return tr2, J2 / scale, how
        solver = tr2._solver(warm=bool(kw))
        r = solver(x0=z0, p=p, lbx=lbx, ubx=ubx, lbg=tr2.lbg, ubg=tr2.ubg, **kw)
        raw = str(solver.stats().get("return_status"))
        if raw != "Solve_Succeeded":
            return tr2, None, raw
        return tr2, float(r["f"]) / scale, "refined IPOPT solve"

    def _bisected_start(
        self, tr: Transcription, tr2: Transcription, warm: DirectWarmStart, scale: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The solution of ``tr`` (its states, controls and costates: Lagrange polynomials
        per interval) at the nodes and collocation points of ``tr2``, the mesh with every
        interval of ``tr`` bisected, and the collocation multipliers from the costates
        (``ν = -s B λ``): the interpolated start of the refinement gate, by constant maps."""
        key = (tr.structure, tr2.structure)
        maps = self._bisections.get(key)
        if maps is None:
            maps = self._bisections[key] = _bisection_maps(tr, tr2)
        k_node, S, k_col, Cb = maps
        X = warm.z[: tr.nX].reshape(tr.n_nodes, 2)
        V = warm.z[tr.nX : tr.nX + tr.nV].reshape(tr.N, tr.d)
        nodes = tr.start_idx[:, None] + np.arange(tr.d + 1)[None, :]
        X2 = np.einsum("nr,nri->ni", S, X[nodes[k_node]])
        V2 = np.einsum("nj,nj->n", Cb, V[k_col])
        lam = self._costates(tr, warm.lam_g, warm.scale).reshape(tr.N, tr.d, 2)
        lam2 = np.einsum("nj,nji->ni", Cb, lam[k_col])
        lam_g = np.zeros(tr2.ng)
        lam_g[: tr2.n_col_eq] = (-(scale * tr2.col_weights)[:, None] * lam2).ravel()
        return tr2.pack(X2, V2, float(warm.z[-1])), lam_g  # the same switching time

    def _newton_cost(
        self, tr: Transcription, z: np.ndarray, lam: np.ndarray, p, lbx, ubx
    ) -> tuple[float | None, str]:
        """The scaled optimal cost of ``tr``'s NLP by Newton's method on its KKT conditions
        from ``(z, lam)``, or None if it does not converge within ``_NEWTON_STEPS`` steps to
        a point strictly inside every bound."""
        kkt = tr.newton()  # shared by the meshes of one structure: the widths are parameters
        out = kkt.solve(
            z, tr.nlp_params(p), lam, lbx, ubx, tol=self.method.tol, max_steps=_NEWTON_STEPS
        )
        if not out.converged:
            return None, out.reason
        return out.f, f"Newton on the refined KKT system, {out.steps} steps"


def _peaks(
    sol: PiecewisePolynomial, t_nodes: np.ndarray, grid: np.ndarray, u_col, qd_col
) -> tuple[float, float]:
    """Peak |u| and |qdot u| over the collocation points, the nodes and the dense ``grid``
    (increasing, over the horizon) [N·m, W].

    The grid points of an interval are evaluated only where they can raise a peak: on
    ``τ ∈ [0, 1]`` a polynomial is bounded by the sum of its power-basis coefficients'
    magnitudes, so an interval whose bound is below the peak of the other points cannot
    change the maximum (the result is the maximum over every point)."""
    qd_n, u_n = sol.velocity_and_control(t_nodes)
    torque = max(float(np.max(np.abs(u_n))), float(np.max(np.abs(u_col))))
    power = max(float(np.max(np.abs(qd_n * u_n))), float(np.max(np.abs(qd_col * u_col))))
    bound_u = np.abs(sol.ucoef).sum(axis=1)
    bound_qd = np.abs(sol.xcoef[:, :, 1]).sum(axis=1)
    need = (bound_u >= torque) | (bound_u * bound_qd >= power)
    if need.any():
        # the grid points of each interval [t_k, t_k+1) (the last one closed), as located
        cut = np.searchsorted(grid, sol.edges[1:-1], side="left")
        counts = np.diff(np.r_[0, cut, grid.size])
        qd_g, u_g = sol.velocity_and_control(grid[np.repeat(need, counts)])
        if u_g.size:
            torque = max(torque, float(np.max(np.abs(u_g))))
            power = max(power, float(np.max(np.abs(qd_g * u_g))))
    return torque, power


def _bisection_maps(tr: Transcription, tr2: Transcription):
    """Where each node and collocation point of ``tr2`` (every interval of ``tr`` bisected)
    lies in ``tr``: the interval of ``tr`` (``k_node``, ``k_col``) and its state and control
    Lagrange bases there (``S`` (n_nodes2, d+1), ``Cb`` (N2 d, d)). A node on an edge of
    ``tr`` takes the interval that starts there, the last node the last interval (as the
    interpolant evaluates them); a collocation point is in its own interval's parent."""
    tab, d, N2 = tr.tab, tr.d, tr2.N
    n = np.arange(tr2.n_nodes)
    c = np.clip(np.searchsorted(tr2.start_idx, n, side="right") - 1, 0, N2 - 1)
    r = n - tr2.start_idx[c]
    tau = np.where(r <= d, tab.tau[np.minimum(r, d)], 1.0)  # the end node of Gauss-Legendre
    S = tab.state_basis((c % 2 + tau) / 2.0)
    cc = np.repeat(np.arange(N2), d)
    sig = (cc % 2 + np.tile(tab.tau[1:], N2)) / 2.0
    return c // 2, S, cc // 2, tab.control_basis(sig)


def _edge_distance(tr: Transcription, ts: float, tk: float) -> float:
    """The distance [s] from the time ``tk`` to the nearest edge of ``tr``'s mesh with the
    switching time ``ts``."""
    T = tr.method.horizon
    e, pos, L = (tr.edges1, tk / ts, ts) if tk < ts else (tr.edges2, (tk - ts) / (T - ts), T - ts)
    return float(np.min(np.abs(e - pos)) * L)


def _refinement(n2: int, J2: float | None, J: float, tol: float, detail: str) -> Gate:
    """The refinement gate: J of the NLP on ``n2`` intervals (None: its solve failed, why in
    ``detail``) against J on ``n2 / 2``."""
    if J2 is None:
        return Gate("refinement", math.inf, tol, f"refined solve (N={n2}): {detail}")
    return Gate("refinement", abs(J2 - J) / J, tol, f"|J(N={n2}) - J(N={n2 // 2})| / J ({detail})")


def solve_j2(
    problem: J2Problem, method: Collocation | None = None, *, warm_start: OCPResult | None = None
) -> OCPResult:
    """One-call J2 solve (builds a :class:`DirectSolver`; reuse one for sweeps).

    Parameters
    ----------
    problem : J2Problem
        The problem instance.
    method : Collocation, optional
        Discretisation settings (defaults of :class:`Collocation`).
    warm_start : OCPResult, optional
        A neighbouring solution.
    """
    if not isinstance(problem, J2Problem):
        raise ValueError(f"problem must be a J2Problem, got {type(problem).__name__}")
    solver = DirectSolver(problem.model, method, box=problem.box, nonlinear=problem.nonlinear)
    return solver.solve(problem, warm_start=warm_start)
