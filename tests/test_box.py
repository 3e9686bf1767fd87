"""The box-constrained direct solve: Newton on the KKT system with the active set held
(``ocp._box``), checked against dense linear algebra and against IPOPT."""

from __future__ import annotations

import numpy as np
import pytest

import ocp.collocation as collocation
from ocp import Collocation, DirectSolver, SolveStatus
from ocp._box import (
    FixedSetSolution,
    box_free_torque,
    box_free_torque_scalar,
    solve_active_set,
    solve_fixed,
)
from ocp._direct_gates import NEWTON_STATUS
from ocp._transcription import _LDL_EPS, KKTNewton


def _held_controls(solver: DirectSolver, res):
    """The result's mesh and its controls exactly on the lower / upper limit (masks over z)."""
    warm = solver._own(res)
    tr = solver._transcription((warm.edges1, warm.edges2))
    m = solver.model
    v = warm.z[tr.nX : tr.nX + tr.nV]
    lo, hi = np.zeros(warm.z.size, bool), np.zeros(warm.z.size, bool)
    lo[tr.nX : tr.nX + tr.nV] = v == -m.d2
    hi[tr.nX : tr.nX + tr.nV] = v == m.d1
    return tr, warm, lo, hi


@pytest.fixture(scope="module")
def heel(box_solver):
    """γ = 0, q̇0 = -0.5: u* on the heel limit from t = 0 through the whole of phase 1."""
    r = box_solver.solve(0.0, -0.5, 0.5)
    assert r.ok, r.message
    return r


@pytest.fixture(scope="module")
def toe(box_solver):
    """γ = 300, q̇0 = 1.0: an arc on the toe limit between two switches."""
    r = box_solver.solve(300.0, 1.0, 0.5)
    assert r.ok, r.message
    return r


class TestHeldKKT:
    @pytest.mark.parametrize("which", ["equalities", "phase 1", "random"])
    def test_held_step_solves_the_reduced_kkt_system(self, box_solver, heel, which):
        """The sparse LDLᵀ solve of the KKT matrix with held variables (their rows and
        columns the identity's) equals the KKT system with those rows and columns taken
        out, solved densely, and its pivots are the inertia of that reduced K - εI plus one
        positive pivot per held variable. 'phase 1' holds every control before the switch
        (phase 1 is then fixed by x(0) and ts alone)."""
        tr, warm, _, _ = _held_controls(box_solver, heel)
        newton = box_solver._box_kkt(tr)
        rng = np.random.default_rng(3)
        held = np.zeros(warm.z.size, bool)
        ctrl = np.arange(tr.nX, tr.nX + tr.nV)
        if which == "phase 1":
            held[ctrl[: tr.N1 * tr.d]] = True
        elif which == "random":
            held[rng.choice(ctrl, size=tr.nV // 3, replace=False)] = True
        nf, hf = newton.n_free, held[newton.free]
        p = tr.nlp_params([0.0, 0.5, warm.scale])
        K_nz = np.array(newton.matrix(warm.z, p, warm.lam_g)[0])
        rhs = rng.standard_normal(newton.n)
        rhs[:nf][hf] = 0.0
        before = newton.fallbacks
        x = newton.solve_kkt(newton.hold(K_nz, held), rhs)
        assert newton.fallbacks == before  # the LDLᵀ path, not the banded fallback
        inertia = newton.inertia()
        # dense reference: both triangles from the lower-triangle nonzeros
        rows, cols = newton.pattern
        K = np.zeros((newton.n, newton.n))
        K[rows, cols] = K_nz
        K[cols, rows] = K_nz
        keep = np.r_[~hf, np.ones(newton.ng, bool)]
        A = K[np.ix_(keep, keep)]
        ref = np.linalg.solve(A, rhs[keep])
        assert np.all(x[:nf][hf] == 0.0)
        # both are backward-stable solves of the same system: compare residuals, relative to
        # |A| |x| (n ~ 1e3 unknowns and u ~ 1e-16 give ~1e-13; 1e-10 leaves pivot growth)
        scale = np.linalg.norm(A, np.inf) * np.linalg.norm(ref, np.inf)
        assert np.linalg.norm(A @ x[keep] - rhs[keep], np.inf) <= 1e-10 * scale
        assert np.linalg.norm(x[keep] - ref, np.inf) <= 1e-6 * np.linalg.norm(ref, np.inf)
        ev = np.linalg.eigvalsh(A - _LDL_EPS * np.eye(A.shape[0]))  # Sylvester: the pivots
        assert inertia == (int(np.sum(ev > 0)) + int(hf.sum()), int(np.sum(ev < 0)), 0)

    def test_a_held_variable_needs_a_diagonal_entry(self, box_solver, heel):
        tr, warm, _, _ = _held_controls(box_solver, heel)
        newton = box_solver._box_kkt(tr)
        rows, cols = newton.pattern
        K_nz = np.zeros(rows.size)
        lacking = np.setdiff1d(np.arange(newton.n_free), rows[rows == cols])
        if lacking.size == 0:
            pytest.skip("every variable of this NLP has a diagonal entry")
        held = np.zeros(warm.z.size, bool)
        held[newton.free[lacking[0]]] = True
        with pytest.raises(ValueError, match="no diagonal entry"):
            newton.hold(K_nz, held)


class TestActiveSet:
    @pytest.mark.parametrize("case", ["heel", "toe"])
    def test_newton_with_the_active_set_held_is_ipopts_optimum(self, box_solver, case, request):
        """The independent check: IPOPT on the same mesh with the same controls fixed on the
        limits (its interior-point solve of what is left) reaches the same J and the same
        multipliers of the fixed controls."""
        res = request.getfixturevalue(case)
        tr, warm, lo, hi = _held_controls(box_solver, res)
        assert lo.any() or hi.any()
        lbx, ubx = tr.bounds(res.problem.qdot0)
        held = lo | hi
        lbx[held] = ubx[held] = warm.z[held]
        prob = res.problem
        solver = tr._solver(warm=False)
        z0, _ = box_solver._initial_point(tr, prob, None, warm.scale)
        out = solver(
            x0=np.clip(z0, lbx, ubx),
            p=[prob.gamma, prob.delta, warm.scale],
            lbx=lbx,
            ubx=ubx,
            lbg=tr.lbg,
            ubg=tr.ubg,
        )
        assert solver.stats()["return_status"] == "Solve_Succeeded"
        # J is stationary at the optimum: IPOPT's 1e-10 KKT tolerance moves it to second order
        assert float(out["f"]) / warm.scale == pytest.approx(res.cost, rel=1e-10)
        lam_x = np.asarray(out["lam_x"]).ravel()
        big = np.abs(warm.lam_x[held]).max()
        # the multipliers to IPOPT's tolerance relative to the largest (dual residual 1e-10,
        # amplified by the conditioning of the reduced KKT system)
        assert np.max(np.abs(lam_x[held] - warm.lam_x[held])) <= 1e-5 * big
        # and they push outward: CasADi's lam_x < 0 on a lower limit, > 0 on an upper one
        tol = box_solver.method.tol
        assert np.all(warm.lam_x[lo] <= tol) and np.all(warm.lam_x[hi] >= -tol)

    def _setup(self, box_solver, res):
        tr, warm, lo, hi = _held_controls(box_solver, res)
        prob = res.problem
        args = (
            box_solver._box_kkt(tr),
            warm.z,
            warm.lam_g,
            tr.nlp_params([prob.gamma, prob.delta, warm.scale]),
            *tr.bounds(prob.qdot0),
        )
        return tr, warm, lo, hi, args

    def test_the_exact_active_set_is_accepted(self, box_solver, toe):
        _, warm, lo, hi, args = self._setup(box_solver, toe)
        sol = solve_fixed(*args, lo, hi, tol=1e-10, max_steps=4, sign_tol=1e-10)
        assert sol.ok, sol.message
        assert sol.steps <= 1  # from its own solution: converged already, or one step
        assert sol.f / warm.scale == pytest.approx(toe.cost, rel=1e-12)  # round-off in J

    @pytest.mark.parametrize("mistake", ["holds a free control", "frees a held control"])
    def test_a_wrong_active_set_is_caught_and_corrected(self, box_solver, toe, mistake):
        """A control held on the limit next to an arc pulls inward (its multiplier has the
        wrong sign); a control freed inside an arc leaves the box. Either is rejected, and
        the primal-dual active-set update finds the exact set and the same optimum again."""
        tr, warm, lo, hi, args = self._setup(box_solver, toe)
        on = np.flatnonzero(hi)
        wrong_lo, wrong_hi = lo.copy(), hi.copy()
        if mistake == "holds a free control":
            wrong_hi[on.max() + 2] = True  # two points past the end of the arc
            expect = "pulls inward"
        else:
            wrong_hi[on[on.size // 2]] = False  # the middle of the arc
            expect = "outside the active set"
        sol = solve_fixed(*args, wrong_lo, wrong_hi, tol=1e-10, max_steps=4, sign_tol=1e-10)
        assert not sol.ok and sol.converged and expect in sol.message
        box = np.zeros(warm.z.size, bool)
        box[tr.nX : tr.nX + tr.nV] = True
        fixed = solve_active_set(
            *args, wrong_lo, wrong_hi, box, tol=1e-10, max_steps=4, sign_tol=1e-10
        )
        assert fixed.ok, fixed.message
        assert np.array_equal(fixed.on_upper, hi) and np.array_equal(fixed.on_lower, lo)
        # the same equality-constrained NLP converged to 1e-10: J to round-off
        assert fixed.f / warm.scale == pytest.approx(toe.cost, rel=1e-12)

    def test_without_corrections_a_wrong_set_is_reported(self, box_solver, toe):
        tr, warm, lo, hi, args = self._setup(box_solver, toe)
        wrong_hi = hi.copy()
        wrong_hi[np.flatnonzero(hi).max() + 2] = True
        box = np.zeros(warm.z.size, bool)
        box[tr.nX : tr.nX + tr.nV] = True
        sol = solve_active_set(*args, lo, wrong_hi, box, tol=1e-10, max_steps=4, max_updates=0)
        assert not sol.ok and "pulls inward" in sol.message

    def test_a_maximum_with_the_active_set_held_is_refused(self, box_solver, toe):
        """The same point with the cost negated (scale < 0, multipliers negated) is a KKT
        point of -J with the active set held, but a maximum: with the sign test switched off
        (the held multipliers flip sign) only the inertia tells, and it does."""
        tr, warm, lo, hi, args = self._setup(box_solver, toe)
        newton, z, lam, _, lbx, ubx = args
        ok = solve_fixed(*args, lo, hi, tol=1e-10, max_steps=4, sign_tol=1e-10)
        assert ok.ok, ok.message
        prob = toe.problem
        p_neg = tr.nlp_params([prob.gamma, prob.delta, -warm.scale])
        kw = dict(tol=1e-10, max_steps=4, sign_tol=np.inf)
        bad = solve_fixed(newton, z, -lam, p_neg, lbx, ubx, lo, hi, **kw)
        assert not bad.ok and not bad.converged and "inertia" in bad.message, bad.message
        # first order alone cannot tell: without the second-order test it is accepted
        loose = solve_fixed(newton, z, -lam, p_neg, lbx, ubx, lo, hi, inertia=False, **kw)
        assert loose.ok, loose.message

    def test_held_on_both_bounds_is_an_error(self, box_solver, toe):
        *_, hi, args = self._setup(box_solver, toe)
        with pytest.raises(ValueError, match="both of its bounds"):
            solve_fixed(*args, hi, hi, tol=1e-10, max_steps=1)


@pytest.mark.parametrize("case", ["heel", "toe"])
def test_scalar_free_torque_is_the_vectorised_one(case, request):
    """The switch times are found by brentq on the scalar form of eq. 12: it must give the
    values of the array form (the same operations; a few units of round-off allowed), at
    random times, at the interval edges and at the horizon's ends."""
    res = request.getfixturevalue(case)
    rng = np.random.default_rng(11)
    T = res.interpolant.edges[-1]
    t = np.r_[rng.uniform(0.0, T, 200), res.interpolant.edges, 0.0, T]
    u_free = box_free_torque_scalar(res)
    scalar = np.array([u_free(float(ti)) for ti in t])
    np.testing.assert_allclose(scalar, box_free_torque(res, t), rtol=1e-15, atol=0.0)


def _failing_active_set(*args, **kwargs) -> FixedSetSolution:
    z = args[1]
    return FixedSetSolution(False, False, "forced", z, args[2], 0 * z, z < 0, z < 0, np.nan, 0)


class TestBoxSolve:
    @pytest.mark.parametrize(
        "gamma, qdot0, delta",
        [(0.0, -0.5, 0.5), (0.0, 1.1, 0.0), (300.0, -0.4, 0.5), (700.0, 1.0, 0.5)],
    )
    def test_newton_path_agrees_with_the_ipopt_path(self, model, gamma, qdot0, delta, monkeypatch):
        """The kink rounds, the active-set polish and the refinement gate by Newton give the
        J of the IPOPT re-solves they replace (which run when Newton is not accepted)."""
        method = Collocation()
        fast = DirectSolver(model, method, box=True).solve(gamma, qdot0, delta)
        monkeypatch.setattr(collocation, "solve_active_set", _failing_active_set)
        slow = DirectSolver(model, method, box=True).solve(gamma, qdot0, delta)
        assert fast.status is SolveStatus.OPTIMAL, fast.message
        assert slow.status is SolveStatus.OPTIMAL, slow.message
        assert "Newton" in fast.gates[-1].detail and "IPOPT" in slow.gates[-1].detail
        # two meshes with edges on the same switches (placed from the two solutions, to
        # ~1e-9 s) and both solves converged to 1e-10: J is stationary in the edge positions;
        # far inside the 1e-7 both refinement gates certify
        assert fast.cost == pytest.approx(slow.cost, rel=1e-9)
        for r in (fast, slow):
            u = r.u[1:]  # every Radau node but t = 0 is a collocation point
            assert u.max() <= model.u_max and u.min() >= model.u_min
        assert np.any(fast.u[1:] == model.u_max) or np.any(fast.u[1:] == model.u_min)

    def test_kkt_systems_are_bounded_with_the_compiled_nlps(self, model, monkeypatch):
        """One KKT system per mesh structure, evicted with its NLP."""
        built = []

        class Counted(KKTNewton):
            def __init__(self, tr):
                super().__init__(tr)
                built.append(tr.structure)

        monkeypatch.setattr(collocation, "KKTNewton", Counted)
        # a coarse mesh: switch edges and gate-driven refinements give many structures
        method = Collocation(intervals=12, degree=3, max_refinements=2)
        s = DirectSolver(model, method, box=True)
        s.cache_size, s.mesh_cache_size = 2, 5
        for gamma in (0.0, 300.0):
            for qdot0 in (-0.5, -0.3, 0.8, 1.0, 1.15):  # on the heel or toe limit
                r = s.solve(gamma, qdot0)
                assert r.stats.solver_status == "Solve_Succeeded", r.message
                assert set(s._kkts) <= set(s._nlps)
        assert len(set(built)) > s.cache_size  # systems were built and evicted


def test_a_warm_started_sweep_does_not_pile_up_switch_edges(box_solver, model):
    """Each solve of a sweep starts on its neighbour's mesh, which has the neighbour's switch
    edges; its own edges go into the solver's first mesh, so the mesh does not grow along
    the sweep, and each solve gives the J of a cold solve."""
    base = box_solver.method.intervals
    prev = None
    for gamma in range(0, 701, 100):
        r = box_solver.solve(float(gamma), -0.5, 0.5, warm_start=prev)
        assert r.ok, r.message
        # the heel arc from t = 0 (or from where u* reaches the limit) to where it leaves it:
        # at most two switch edges on top of the first mesh
        assert r.stats.n_intervals <= base + 2
        cold = box_solver.solve(float(gamma), -0.5, 0.5)
        # the same switches on the same first mesh, both converged to 1e-10 (J stationary)
        assert r.cost == pytest.approx(cold.cost, rel=1e-9)
        prev = r


@pytest.fixture(scope="module")
def box_ipopt(model):
    """The box solver with Newton off on the first mesh: IPOPT solves it, warm or cold."""
    return DirectSolver(model, Collocation(newton_fast_path=False), box=True)


class TestFromNeighbour:
    @pytest.mark.parametrize(
        "prev, case",
        [
            ((0.0, -0.5), (100.0, -0.5)),  # the heel arc from t = 0, one switch
            ((300.0, -0.5), (400.0, -0.5)),  # two switches
            ((300.0, 1.0), (400.0, 1.0)),  # an arc on the toe limit between two switches
            ((700.0, -0.5), (700.0, -0.48)),  # another impact: the start scaled to it
        ],
    )
    def test_newton_from_a_neighbour_is_ipopts_solution(self, box_solver, box_ipopt, prev, case):
        """Newton from the neighbour's solution in IPOPT's place on the first mesh ends on
        the optimum the IPOPT path finds from the same neighbour, with the same active set."""
        fast = box_solver.solve(*case, 0.5, warm_start=box_solver.solve(*prev, 0.5))
        slow = box_ipopt.solve(*case, 0.5, warm_start=box_ipopt.solve(*prev, 0.5))
        assert fast.status is SolveStatus.OPTIMAL, fast.message
        assert slow.status is SolveStatus.OPTIMAL, slow.message
        assert (fast.stats.solver, fast.stats.fast_path) == ("newton", "accepted")
        assert fast.stats.solver_status == NEWTON_STATUS
        assert slow.stats.solver == "ipopt"
        # the same switches (placed from the two solutions, to ~1e-9 s) on the same first
        # mesh, both converged to 1e-10: J is stationary in the edge positions
        assert fast.cost == pytest.approx(slow.cost, rel=1e-9)
        assert fast.stats.n_intervals == slow.stats.n_intervals
        for limit in (fast.problem.model.u_max, fast.problem.model.u_min):
            assert np.sum(fast.u == limit) == np.sum(slow.u == limit)

    def test_a_neighbour_on_the_other_side_is_solved_by_ipopt(self, box_solver, heel):
        """A neighbour with the other sign of q̇0 gives no start (the other phase order): IPOPT
        solves, and the stats say why Newton did not."""
        r = box_solver.solve(0.0, 0.9, 0.5, warm_start=heel)
        assert r.ok, r.message
        assert r.stats.solver == "ipopt" and r.stats.fast_path.startswith("refused")

    @pytest.mark.parametrize("refusal", ["Newton fails", "switch off an edge"])
    def test_when_newton_is_not_accepted_ipopt_solves(self, box_solver, heel, monkeypatch, refusal):
        """Where Newton's point is not accepted, or its switches are not on its mesh's edges
        (here: any distance refused), the IPOPT path solves from the same neighbour."""
        ref = box_solver.solve(100.0, -0.5, 0.5)
        if refusal == "Newton fails":
            monkeypatch.setattr(collocation, "solve_active_set", _failing_active_set)
        else:
            monkeypatch.setattr(collocation, "_NEIGHBOUR_SWITCH_TOL", -1.0)
        r = box_solver.solve(100.0, -0.5, 0.5, warm_start=heel)
        assert r.status is SolveStatus.OPTIMAL, r.message
        assert r.stats.solver == "ipopt" and r.stats.fast_path.startswith("refused")
        # the IPOPT re-solves on the same switch meshes (to ~1e-9 s), converged to 1e-10
        assert r.cost == pytest.approx(ref.cost, rel=1e-9)


def test_a_boxed_sweep_is_the_ipopt_paths_case_by_case(box_solver, box_ipopt):
    """Over a grid (continuation in γ for each q̇0, as the sweep engine orders it) the solves
    Newton takes from the neighbour and those it gives to IPOPT both end where the IPOPT
    path ends: the same status and J."""
    gammas, qdot0s = [0.0, 100.0, 300.0, 700.0], [-0.5, -0.3, 0.9, 1.1]
    fast = box_solver.sweep(gammas, qdot0s, 0.5)
    slow = box_ipopt.sweep(gammas, qdot0s, 0.5)
    assert sum(r.stats.solver == "newton" for r in fast) >= len(fast) // 4  # the path is taken
    for a, b in zip(fast, slow, strict=True):
        assert a.status is b.status is SolveStatus.OPTIMAL, (a.message, b.message)
        # the same switches on the same first mesh (to ~1e-9 s), converged to 1e-10
        assert a.cost == pytest.approx(b.cost, rel=1e-9)
