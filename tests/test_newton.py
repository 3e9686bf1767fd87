"""The Newton fast path and the KKT linear algebra behind it (and the refinement gate): the
LDLᵀ solve and its inertia against dense linear algebra, the fast path against IPOPT from the
same start, its refusals, and its switch."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from ocp import Collocation, DirectSolver, SolveStatus
from ocp._direct_gates import NEWTON_STATUS
from ocp._transcription import _LDL_EPS, Transcription


@pytest.fixture(scope="module")
def ipopt_only(model):
    """The default method with the fast path off: IPOPT solves every point."""
    return DirectSolver(model, Collocation(newton_fast_path=False))


@pytest.fixture(scope="module")
def small(model):
    """A small transcription (dense linear algebra is cheap) and its IPOPT solution, with
    every bound inactive (on coarser meshes a velocity sign bound is active)."""
    method = Collocation(intervals=10, degree=4, max_refinements=0, newton_fast_path=False)
    solver = DirectSolver(model, method)
    res = solver.solve(300.0, 0.9)  # too coarse for the gates, but a KKT point of its NLP
    assert res.stats.solver_status == "Solve_Succeeded", res.message
    return solver._base, res


def _dense_kkt(kkt, K_nz: np.ndarray) -> np.ndarray:
    """The symmetric KKT matrix from its lower-triangle nonzeros."""
    K = np.zeros((kkt.n, kkt.n))
    A = kkt._full  # its pattern is the matrix's; rewrite the values
    A.data[:] = K_nz[kkt._full_src]
    K[:] = A.toarray()
    return K


def _random_point(tr: Transcription, rng: np.random.Generator, res):
    w = res.warm
    z = w.z * (1 + 0.3 * rng.normal(size=w.z.size))
    z[-1] = w.z[-1] * rng.uniform(0.8, 1.2)  # ts inside the horizon
    lam = w.lam_g * (1 + 0.3 * rng.normal(size=w.lam_g.size))
    p = tr.nlp_params([rng.uniform(0, 700), rng.uniform(-0.5, 2.0), w.scale])
    return z, p, lam


def test_kkt_solve_matches_dense_linear_algebra(small):
    tr, res = small
    kkt = tr.newton()
    rng = np.random.default_rng(3)
    for _ in range(4):
        z, p, lam = _random_point(tr, rng, res)
        K_nz, rhs, _ = kkt._kkt(z, p, lam)
        K = _dense_kkt(kkt, K_nz)
        x_ref = np.linalg.solve(K, rhs)
        x = kkt._solve_ldl(K_nz, rhs)
        assert x is not None  # the LDLᵀ exists at these points (nonzero pivots)
        x_band = kkt._solve_banded(K_nz, rhs)
        # both are backward stable: the difference is round-off times the condition number
        cond = np.linalg.cond(K)
        for y in (x, x_band):
            assert np.max(np.abs(y - x_ref)) <= 1e-13 * cond * np.max(np.abs(x_ref))
        # and the refined solve's residual is at round-off level (its own acceptance test)
        assert np.max(np.abs(K @ x - rhs)) <= 1e-13 * np.max(np.abs(K) @ np.abs(x))


def test_inertia_is_that_of_the_regularised_matrix(small):
    """The pivot signs of the LDLᵀ are the inertia of K - εI (Sylvester), at random points
    (saddles and worse) and at the solution, where it is (n_free, m, 0) as for K itself."""
    tr, res = small
    kkt = tr.newton()
    rng = np.random.default_rng(5)
    points = [_random_point(tr, rng, res) for _ in range(4)]
    w = res.warm
    points.append((w.z, tr.nlp_params([300.0, 0.0, w.scale]), w.lam_g))
    seen = set()
    for z, p, lam in points:
        K_nz, _, _ = kkt._kkt(z, p, lam)
        assert kkt._factor(K_nz)
        ev = np.linalg.eigvalsh(_dense_kkt(kkt, K_nz) - _LDL_EPS * np.eye(kkt.n))
        expected = (int(np.sum(ev > 0)), int(np.sum(ev < 0)), int(np.sum(ev == 0)))
        assert kkt.inertia() == expected
        seen.add(expected)
    assert expected == (kkt.n_free, kkt.ng, 0)  # the solution: a strict local minimum
    assert len(seen) > 1  # the random points include matrices of other inertia


def test_refined_newton_reports_the_fixed_multipliers(solver, ipopt_only):
    """The bound multipliers of the fixed variables (x(0) and qdot(ts) = 0) are what IPOPT
    returns at the same KKT point."""
    prev = ipopt_only.solve(290.0, 0.9)
    a = solver.solve(300.0, 0.9, warm_start=prev)
    b = ipopt_only.solve(300.0, 0.9, warm_start=prev)
    assert a.stats.solver == "newton" and b.stats.solver == "ipopt"
    fixed = solver._base.newton().fixed
    la, lb = a.warm.lam_x, b.warm.lam_x
    # both satisfy ∇f + Jᵀλ + λx = 0 to tol = 1e-10 (scaled) at points 1e-10 apart
    assert np.max(np.abs(la[fixed] - lb[fixed])) <= 1e-7 * np.max(np.abs(lb[fixed]))
    free = np.setdiff1d(np.arange(la.size), fixed)
    assert np.all(la[free] == 0.0)  # no bound of a free variable is active


#: (γ of the warm start, γ, q̇0, δ): neighbours of a sweep, both impact directions, δ ≠ 0
GRID = [
    (290.0, 300.0, 0.9, 0.0),
    (80.0, 100.0, 0.9, 0.0),
    (600.0, 700.0, 0.9, 0.0),
    (300.0, 310.0, -0.5, 0.0),
    (200.0, 210.0, 0.8, 1.0),
    (400.0, 450.0, -0.9, -0.5),
]


@pytest.mark.parametrize("g_prev, gamma, qdot0, delta", GRID)
def test_fast_path_matches_ipopt(solver, ipopt_only, g_prev, gamma, qdot0, delta):
    prev = ipopt_only.solve(g_prev, qdot0, delta)
    assert prev.ok, prev.message
    a = solver.solve(gamma, qdot0, delta, warm_start=prev)
    b = ipopt_only.solve(gamma, qdot0, delta, warm_start=prev)
    assert a.stats.solver == "newton" and a.stats.fast_path == "accepted"
    assert a.stats.solver_status == NEWTON_STATUS  # not IPOPT's Solve_Succeeded
    assert b.stats.solver == "ipopt" and b.stats.fast_path == ""
    assert a.status is b.status is SolveStatus.OPTIMAL, (a.message, b.message)
    # Both are KKT points of the same NLP to tol = 1e-10 on the scaled problem (J1 = 1), and
    # IPOPT's barrier bias at its final mu (<= tol) moves J by no more than that
    assert a.cost == pytest.approx(b.cost, rel=1e-10)
    assert [(g.name, g.passed) for g in a.gates] == [(g.name, g.passed) for g in b.gates]
    # the trajectories agree to the same order (states O(1) rad, rad/s)
    assert np.max(np.abs(a.x - b.x)) <= 1e-8
    assert a.stats.iterations >= 1


def test_fast_path_on_the_nonlinear_plant(model):
    on = DirectSolver(model, Collocation(), nonlinear=True)
    off = DirectSolver(model, Collocation(newton_fast_path=False), nonlinear=True)
    prev = off.solve(290.0, 0.9)
    a = on.solve(300.0, 0.9, warm_start=prev)
    b = off.solve(300.0, 0.9, warm_start=prev)
    assert a.stats.solver == "newton" and b.stats.solver == "ipopt"
    assert a.status is b.status is SolveStatus.OPTIMAL, (a.message, b.message)
    assert a.cost == pytest.approx(b.cost, rel=1e-10)  # as in test_fast_path_matches_ipopt


@pytest.mark.parametrize(
    "g_prev, q_prev, gamma, qdot0",
    [
        (0.0, 0.9, 700.0, 0.9),  # far in γ
        (0.0, 0.9, 100.0, 0.9),  # far relative to γ: the residual stalls near 1e1
    ],
)
def test_fast_path_refuses_a_far_start(solver, ipopt_only, g_prev, q_prev, gamma, qdot0):
    """From far away Newton does not converge quadratically: the fast path refuses and IPOPT
    solves from the same start, exactly as without the fast path."""
    prev = ipopt_only.solve(g_prev, q_prev)
    a = solver.solve(gamma, qdot0, warm_start=prev)
    b = ipopt_only.solve(gamma, qdot0, warm_start=prev)
    assert a.stats.solver == "ipopt"
    assert a.stats.fast_path not in ("", "accepted")  # it was tried, and says why it refused
    assert a.stats.solver_status == b.stats.solver_status == "Solve_Succeeded"
    assert a.status is b.status is SolveStatus.OPTIMAL
    assert a.cost == b.cost  # the same IPOPT run from the same start
    assert a.stats.iterations == b.stats.iterations
    assert [(g.name, g.passed) for g in a.gates] == [(g.name, g.passed) for g in b.gates]


def test_fast_path_continues_the_parameters_where_newton_stalls(solver, ipopt_only, monkeypatch):
    """From γ = 300 to 1000 Newton stalls (the start is outside its region of fast
    convergence); through the midpoints it converges, to IPOPT's point."""
    import ocp.collocation as C

    prev = ipopt_only.solve(300.0, 0.9)
    b = ipopt_only.solve(1000.0, 0.9, warm_start=prev)
    monkeypatch.setattr(C, "_CONTINUATION_DEPTH", 0)
    direct = solver.solve(1000.0, 0.9, warm_start=prev)
    assert direct.stats.solver == "ipopt" and "stalled" in direct.stats.fast_path
    monkeypatch.undo()
    a = solver.solve(1000.0, 0.9, warm_start=prev)
    assert a.stats.solver == "newton" and a.stats.fast_path == "accepted"
    assert a.status is b.status is SolveStatus.OPTIMAL, (a.message, b.message)
    assert a.cost == pytest.approx(b.cost, rel=1e-10)  # as in test_fast_path_matches_ipopt
    assert np.max(np.abs(a.x - b.x)) <= 1e-8
    # the steps of the stalled attempt and of both halves are counted
    assert a.stats.iterations > 2 * 2


def test_continuation_needs_a_start_that_solves_a_neighbour(solver, ipopt_only):
    from ocp._transcription import split_intervals

    prev = ipopt_only.solve(300.0, 0.9)
    tr = solver._base
    assert solver._continuation_start(tr, prev, solver.problem(400.0, 0.9)) is not None
    assert solver._continuation_start(tr, prev, solver.problem(400.0, 0.8)) is None  # q̇0
    assert solver._continuation_start(tr, prev, solver.problem(300.0, 0.9)) is None  # itself
    assert solver._continuation_start(tr, None, solver.problem(400.0, 0.9)) is None
    finer = solver._transcription(
        tuple(split_intervals(e, np.ones(e.size - 1, bool)) for e in tr.edges)
    )
    # on another mesh the start is interpolated: a solution of no parameters
    assert solver._continuation_start(finer, prev, solver.problem(400.0, 0.9)) is None


def test_tangent_predictor_is_first_order_accurate(small):
    """From a KKT point of γ the tangent predictor to γ + Δ leaves a residual O(Δ²) (the
    start itself: O(Δ)); from the point the strict iteration accepted last it needs no new
    factorisation."""
    tr, res = small
    kkt = tr.newton()
    w = res.warm
    lbx, ubx = tr.bounds(0.9)
    p0 = tr.nlp_params([300.0, 0.0, w.scale])
    ok = kkt.solve(w.z, p0, w.lam_g, lbx, ubx, tol=tr.method.tol, max_steps=4, strict=True)
    assert ok.converged, ok.reason
    pred, start = [], []
    for dg in (4.0, 2.0, 1.0):
        p = tr.nlp_params([300.0 + dg, 0.0, w.scale])
        z, lam, r0 = kkt._tangent(ok.z, ok.lam, p0, p)
        pred.append(max(kkt.residual(z, p, lam)[1:]))
        start.append(r0)
    # halving Δ: the start's residual halves, the predictor's falls four times (the O(Δ³)
    # rest and round-off at 1e-13 keep the ratios within a few tens of percent)
    assert all(1.8 < a / b < 2.2 for a, b in itertools.pairwise(start))
    assert all(3.0 < a / b < 5.0 for a, b in itertools.pairwise(pred))
    assert pred[-1] < 1e-3 * start[-1]
    calls = []
    factor = kkt._factor
    kkt._factor = lambda K: calls.append(1) or factor(K)
    try:
        p1 = tr.nlp_params([301.0, 0.0, w.scale])
        ok2 = kkt.solve(
            ok.z, p1, ok.lam, lbx, ubx, tol=tr.method.tol, max_steps=4, strict=True, p_start=p0
        )
    finally:
        del kkt._factor
    assert ok2.converged, ok2.reason
    # the predictor reused the held factorisation: one per Newton step and one for the tests
    assert len(calls) == ok2.steps + 1


def test_predictor_keeps_the_factorisation_of_a_warm_start_used_again(model, monkeypatch):
    """Solves from one warm start (a reference solution) factorise its KKT matrix once for
    the tangent predictor; a chain reuses the matrix the previous solve accepted."""
    # a coarse mesh whose velocity sign bounds are inactive (see ``small``); its gates fail,
    # which does not matter here
    solver = DirectSolver(model, Collocation(intervals=10, degree=4, max_refinements=0))
    kkt = solver._base.newton()
    calls = []
    factor = kkt._factor_predictor
    monkeypatch.setattr(kkt, "_factor_predictor", lambda K: calls.append(1) or factor(K))
    ref = solver.solve(300.0, 0.9)  # by IPOPT: no factorisation at its point yet
    outs = [solver.solve(300.0 + dg, 0.9, warm_start=ref) for dg in (5.0, 10.0, 15.0)]
    assert all(r.stats.solver == "newton" for r in outs)
    assert len(calls) == 1
    prev = outs[-1]
    for g in (320.0, 325.0):
        prev = solver.solve(g, 0.9, warm_start=prev)
        assert prev.stats.solver == "newton"
    assert len(calls) == 1


def test_paper_sweep_is_ipopts(paper_sweep, ipopt_only):
    """The paper's sweep (q̇0 = ±0.9, continuation in γ) with the fast path is the sweep
    without it, and the fast path takes most of its points."""
    gammas = sorted({g for _, g in paper_sweep})
    ref = ipopt_only.sweep(gammas, [0.9, -0.9])
    newton = 0
    for b in ref:
        a = paper_sweep[(b.problem.qdot0, b.problem.gamma)]
        assert a.status is b.status is SolveStatus.OPTIMAL
        assert a.cost == pytest.approx(b.cost, rel=1e-10)  # as in test_fast_path_matches_ipopt
        # the switching time: a free variable of the NLP, converged to the same order
        assert a.t_switch == pytest.approx(b.t_switch, abs=1e-8)
        newton += a.stats.solver == "newton"
    assert newton >= len(ref) // 2


def test_fast_path_not_tried_where_it_does_not_apply(model, ipopt_only, box_solver):
    # γ > 100 from the LQR: no multipliers to start from (the cold interior point is off)
    cold = DirectSolver(model, Collocation(cold_interior_point=False)).solve(300.0, 0.9)
    assert cold.stats.fast_path == "" and cold.stats.solver == "ipopt"
    off = ipopt_only.solve(300.0, 0.9, warm_start=cold)
    assert off.stats.fast_path == "" and off.stats.solver == "ipopt"
    boxed = box_solver.solve(0.0, 0.9)
    assert boxed.stats.fast_path == "" and boxed.stats.solver == "ipopt"


def test_solvers_with_and_without_the_fast_path_share_warm_starts(solver, ipopt_only):
    assert solver.signature == ipopt_only.signature  # the same NLP


@pytest.mark.parametrize("value", ["yes", 1, None])
def test_fast_path_switch_bad_input(value):
    with pytest.raises(ValueError, match="newton_fast_path must be True or False"):
        Collocation(newton_fast_path=value)


def test_strict_newton_refuses_a_maximum(small):
    """The same KKT point with the cost negated (scale < 0) is a maximum of -J on the
    constraints: its residuals vanish but its inertia is not that of a minimum."""
    tr, res = small
    kkt = tr.newton()
    w = res.warm
    lbx, ubx = tr.bounds(0.9)
    p = tr.nlp_params([300.0, 0.0, w.scale])
    ok = kkt.solve(w.z, p, w.lam_g, lbx, ubx, tol=tr.method.tol, max_steps=4, strict=True)
    assert ok.converged and ok.inertia == (kkt.n_free, kkt.ng, 0), ok.reason
    p_neg = tr.nlp_params([300.0, 0.0, -w.scale])
    bad = kkt.solve(w.z, p_neg, -w.lam_g, lbx, ubx, tol=tr.method.tol, max_steps=4, strict=True)
    assert not bad.converged and "inertia" in bad.reason, bad.reason
    assert bad.inertia is not None and bad.inertia[0] < kkt.n_free
    # without the strict tests it is accepted: the residual test alone cannot tell
    loose = kkt.solve(w.z, p_neg, -w.lam_g, lbx, ubx, tol=tr.method.tol, max_steps=4)
    assert loose.converged


def test_failed_ldl_falls_back_to_the_banded_lu(small, monkeypatch):
    """When the LDLᵀ breaks down (a zero pivot: QDLDL raises) the step comes from the banded
    LU, and the strict tests refuse the point (no inertia)."""
    import ocp._transcription as T

    tr, res = small
    kkt = tr.newton()
    w = res.warm
    p = tr.nlp_params([310.0, 0.0, w.scale])
    K_nz, rhs, _ = kkt._kkt(w.z, p, w.lam_g)
    ref = kkt.solve_kkt(K_nz, rhs)

    class ZeroPivot:
        def __init__(self, *args, **kwargs):
            raise RuntimeError("Input matrix is not quasi-definite")

    monkeypatch.setattr(T.qdldl, "Solver", ZeroPivot)
    monkeypatch.setattr(kkt, "_ldl", None)  # as after a failure: the next one starts anew
    before = kkt.fallbacks
    assert kkt._solve_ldl(K_nz, rhs) is None and kkt.inertia() is None
    x = kkt.solve_kkt(K_nz, rhs)
    assert kkt.fallbacks == before + 1
    # two backward-stable solves of one system (condition number bounds the difference)
    cond = np.linalg.cond(_dense_kkt(kkt, K_nz))
    assert np.max(np.abs(x - ref)) <= 1e-13 * cond * np.max(np.abs(ref))
    lbx, ubx = tr.bounds(0.9)
    out = kkt.solve(w.z, p, w.lam_g, lbx, ubx, tol=tr.method.tol, max_steps=6, strict=True)
    assert not out.converged and "LDLᵀ" in out.reason
    monkeypatch.undo()
    out = kkt.solve(w.z, p, w.lam_g, lbx, ubx, tol=tr.method.tol, max_steps=6, strict=True)
    assert out.converged, out.reason  # the solver state recovers after the failure


@pytest.mark.parametrize("fast", [True, False])
def test_sparse_product_of_the_refinement(monkeypatch, fast):
    import scipy.sparse as sps

    import ocp._transcription as T

    if not fast:
        monkeypatch.setattr(T, "_csc_matvec", None)
    rng = np.random.default_rng(5)
    A = sps.random(60, 60, density=0.1, format="csc", random_state=rng)
    x = rng.normal(size=60)
    # one sum per row in either order: round-off of the row's few terms
    np.testing.assert_allclose(T._matvec(A, x), A.toarray() @ x, rtol=0, atol=1e-14)
