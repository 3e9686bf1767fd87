"""J2 by direct collocation: analytic anchors, symmetry, monotonicity, horizon independence,
box constraints, quality gates, bad input."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ocp import Collocation, DirectSolver, J2Problem, SolveStatus, solve_j2

GAMMAS = list(range(0, 701, 100))


@pytest.mark.slow
@pytest.mark.parametrize("qdot0", [0.9, -0.5])
def test_gamma_zero_is_the_lqr(solver, model, qdot0):
    res = solver.solve(0.0, qdot0)
    assert res.status is SolveStatus.OPTIMAL, res.message
    g = model.lqr()
    # cost: x0ᵀPx0 (eq. 6); the gates certify ~1e-9, 1e-8 leaves margin
    assert res.cost == pytest.approx(g.cost(qdot0), rel=1e-8)
    t = np.linspace(0, 3, 301)
    x, u = res(t)
    x_ref, u_ref = g.trajectory(t, qdot0)  # checked against expm in test_model
    # trajectory: collocation error is ~1e-7 of the peak on this mesh
    assert np.max(np.abs(x - x_ref)) <= 1e-6 * abs(qdot0)
    assert np.max(np.abs(u - u_ref)) <= 1e-5 * g.D * abs(qdot0)
    # costates from the NLP multipliers: λ = 2 P x (Hamilton-Jacobi for the LQR)
    lam_ref = 2 * res.x @ g.P
    assert np.max(np.abs(res.costates - lam_ref)) <= 1e-4 * np.max(np.abs(lam_ref))
    # the peak torque of the LQR is D*qdot0 at t = 0 (section II-B)
    assert res.peak_torque == pytest.approx(g.D * abs(qdot0), rel=1e-6)
    assert res.peak_power == pytest.approx(g.D * qdot0**2, rel=1e-6)


@pytest.mark.parametrize("delta", [-0.5, 2.0])
def test_gamma_zero_with_delta(solver, model, delta):
    res = solver.solve(0.0, 0.9, delta=delta)
    assert res.ok, res.message
    assert res.cost == pytest.approx(model.lqr(delta).cost(0.9), rel=1e-8)  # as above
    assert res.cost_terms.com != 0.0
    # the three terms add up to J (same quadrature), to rounding
    assert res.cost_terms.total == pytest.approx(res.cost, rel=1e-12)


def test_every_sweep_solve_passes_its_gates(paper_sweep):
    for key, r in paper_sweep.items():
        assert r.status is SolveStatus.OPTIMAL, (key, r.message)
        assert {g.name for g in r.gates} == {"reintegration", "cost", "hamiltonian", "refinement"}
        assert all(g.passed for g in r.gates)


@pytest.mark.parametrize("gamma", [0, 300, 700])
def test_mirror_symmetry(paper_sweep, gamma):
    a, b = paper_sweep[(0.9, gamma)], paper_sweep[(-0.9, gamma)]
    # the unconstrained problem is odd in (x, u): the same NLP up to sign, so rounding level
    assert a.cost == pytest.approx(b.cost, rel=1e-9)
    assert a.t_switch == pytest.approx(b.t_switch, rel=1e-7)
    t = np.linspace(0, 5, 1001)
    xa, ua = a(t)
    xb, ub = b(t)
    assert np.max(np.abs(ua + ub)) <= 1e-6 * a.peak_torque
    assert np.max(np.abs(xa + xb)) <= 1e-7


def test_cost_non_decreasing_in_gamma(paper_sweep):
    J = [paper_sweep[(0.9, g)].cost for g in GAMMAS]
    # J2*(γ) is non-decreasing: each extra unit of γ adds a non-negative term
    assert all(b >= a for a, b in itertools.pairwise(J)), J


def test_power_term_halves_the_peak_power(paper_sweep):
    """Section II-B: the (qdot tau)² term cuts the peak ankle power at qdot0 = 0.9 'around
    fifty percent' (γ = 100 vs 0). We measure 0.487."""
    ratio = paper_sweep[(0.9, 100)].peak_power / paper_sweep[(0.9, 0)].peak_power
    assert 0.4 <= ratio <= 0.6, ratio
    # and the peak torque drops too (Fig. 4)
    assert paper_sweep[(0.9, 100)].peak_torque < 0.8 * paper_sweep[(0.9, 0)].peak_torque


def test_switch_is_the_first_velocity_zero(paper_sweep):
    for (v, g), r in paper_sweep.items():
        phase1 = r.t < r.t_switch
        assert np.all(np.sign(v) * r.x[phase1, 1] >= 0), (v, g)
        x, _ = r(np.array([r.t_switch]))
        assert abs(x[0, 1]) < 1e-12  # imposed as a bound


@pytest.fixture(scope="module")
def solver_T10(model):
    # same phase-1 mesh as the default, the longer phase 2 with proportionally more intervals
    return DirectSolver(model, Collocation(horizon=10.0, intervals=83, switch_share=0.21))


@pytest.mark.slow  # ~4 s each: a second solver and sweep on T = 10 s
@pytest.mark.parametrize("qdot0", [0.9, -0.9])
def test_horizon_independence(paper_sweep, solver_T10, qdot0):
    """J and u* agree between T = 5 s and T = 10 s (the LQR cost-to-go closes the horizon)."""
    long = solver_T10.sweep(GAMMAS, [qdot0])
    t = np.linspace(0, 5, 5001)
    for r10 in long:
        r5 = paper_sweep[(qdot0, r10.problem.gamma)]
        assert r10.ok, r10.message
        # 1e-5 relative in J and u*: the J1 cost-to-go closes the horizon to ~1e-14 of J
        # (the indirect horizon gate), so what is left is the accuracy of the two meshes
        assert abs(r5.cost - r10.cost) <= 1e-5 * r10.cost
        du = np.max(np.abs(r5(t)[1] - r10(t)[1]))
        assert du <= 1e-5 * r10.peak_torque, (r10.problem.gamma, du / r10.peak_torque)


@pytest.mark.slow  # ~4 s: builds and solves the Gauss-Legendre transcription
def test_schemes_agree(model, paper_sweep):
    leg = DirectSolver(model, Collocation(scheme="legendre"))
    r = leg.solve(700.0, 0.9)
    assert r.ok, r.message
    # two transcriptions, each certified to ~1e-9 in J by its gates
    assert r.cost == pytest.approx(paper_sweep[(0.9, 700)].cost, rel=1e-8)


@pytest.mark.slow  # ~5 s: builds the nonlinear transcription
def test_nonlinear_small_impact_matches_linear(model, solver):
    nl = DirectSolver(model, Collocation(), nonlinear=True)
    a = nl.solve(300.0, 0.05)
    b = solver.solve(300.0, 0.05)
    assert a.ok and b.ok
    # q stays below 0.01 rad: sin q - q ~ q³/6 ~ 2e-7 relative effect on the dynamics
    assert a.cost == pytest.approx(b.cost, rel=1e-4)
    big = nl.solve(300.0, 0.9)
    assert big.ok, big.message
    assert big.cost != pytest.approx(paper_cost := solver.solve(300.0, 0.9).cost, rel=1e-6), (
        paper_cost
    )


class TestBox:
    @pytest.mark.slow
    def test_saturates_at_the_toe(self, box_solver, model):
        r = box_solver.solve(0.0, 0.9)
        assert r.status is SolveStatus.OPTIMAL, r.message
        # LQR would need D*0.9 = 22.6 N·m > mg d1 = 18.6 N·m: u(0) sits on the bound (eq. 11)
        # at the first collocation point, exactly (the active set is fixed on the limit)
        assert r.u[1] == pytest.approx(model.u_max, rel=1e-15)
        # u(0) is extrapolated from the Radau points of the first interval (t = 0 is not one);
        # its last point is the switch edge, placed from the costates: an edge a few µs off the
        # switch leaves u there ~5e-4 N·m off the limit, and the extrapolation carries a fifth
        # of that to t = 0
        assert r.u[0] == pytest.approx(model.u_max, rel=2e-5)
        assert np.max(r.x_cop) <= model.d1
        assert r.cost > model.lqr().cost(0.9)  # a constrained optimum costs more

    @pytest.mark.slow  # ~4 s each: kink-aligned direct solve plus a multi-arc BVP
    @pytest.mark.parametrize("gamma, qdot0", [(0.0, 0.9), (300.0, -0.5)])
    def test_agrees_with_the_indirect_solution(self, box_solver, gamma, qdot0):
        """With the limits active u* has kinks where it reaches or leaves them; the solver puts
        a mesh edge on each, so that the independent BVP (arcs split at the same switches)
        agrees to the cross-check's default tolerances: J 1e-6, u* 0.1 % of its peak."""
        from ocp import cross_check

        r = box_solver.solve(gamma, qdot0)
        assert r.ok, r.message
        cc = cross_check(r)
        assert cc.indirect.ok, cc.message
        assert cc.cost_rel_diff <= 1e-6 and cc.control_max_diff <= 1e-3, cc.message

    @pytest.mark.slow
    @pytest.mark.parametrize("gamma, qdot0", [(100.0, 1.2), (0.0, 0.9)])
    def test_reported_control_is_admissible(self, box_solver, model, gamma, qdot0):
        r = box_solver.solve(gamma, qdot0)
        assert r.ok, r.message
        _, u = r(np.linspace(0.0, r.horizon, 20001))
        # the bounds are not relaxed (bound_relax_factor 0) and the evaluated control is
        # projected on them: never the ~1e-4 a raw polynomial overshoot between nodes gives
        for arr in (u, r.quad_u, r.u):
            assert arr.max() <= model.u_max and arr.min() >= model.u_min
        assert r.peak_torque <= model.u_max

    @pytest.mark.slow
    def test_inactive_box_changes_nothing(self, box_solver, solver):
        a, b = box_solver.solve(300.0, 0.9), solver.solve(300.0, 0.9)
        assert a.ok and b.ok
        # the γ = 300 optimum never reaches the limits: the same optimum, to the gate accuracy
        assert a.cost == pytest.approx(b.cost, rel=1e-8)

    def test_unrecoverable_without_calling_ipopt(self, box_solver):
        r = box_solver.solve(0.0, -0.9)
        assert r.status is SolveStatus.UNRECOVERABLE
        assert "capture bound" in r.message and "-0.5805" in r.message
        assert r.t.size == 0 and math.isnan(r.cost) and r.stats.iterations == 0
        with pytest.raises(ValueError, match="no trajectory"):
            r(0.1)

    @pytest.mark.slow
    def test_capture_bound_is_sharp(self, box_solver, model):
        lo, hi = model.capture_bounds()
        assert box_solver.solve(0.0, 1.01 * hi).status is SolveStatus.UNRECOVERABLE
        assert box_solver.solve(0.0, 0.9 * lo).status is not SolveStatus.UNRECOVERABLE


def test_coarse_mesh_is_flagged(model):
    """A coarse uniform mesh whose cost is only seen at the collocation points: IPOPT finds a
    spurious optimum with torque spikes where qdot ≈ 0 and a *lower* discrete cost than the
    true optimum. The gates must say so."""
    coarse = DirectSolver(
        model,
        Collocation(
            degree=3,
            intervals=20,
            phase_split=False,
            cost_quadrature="collocation",
            max_refinements=0,
        ),
    )
    r = coarse.solve(300.0, 0.9)
    assert r.status is SolveStatus.INACCURATE
    assert "quality gate failed" in r.message
    failed = {g.name for g in r.gates if not g.passed}
    assert {"reintegration", "cost", "hamiltonian"} <= failed


@pytest.mark.slow
def test_refinement_fixes_a_coarse_mesh(model, paper_sweep):
    coarse = DirectSolver(model, Collocation(degree=4, intervals=12, max_refinements=6))
    r = coarse.solve(300.0, 0.9)
    assert r.ok, r.message
    assert r.stats.refinements >= 1 and r.stats.n_intervals > 12
    assert r.cost == pytest.approx(paper_sweep[(0.9, 300)].cost, rel=1e-7)


def test_zero_impact(solver):
    r = solver.solve(300.0, 0.0)
    assert r.ok and r.cost == 0.0 and r.peak_torque == 0.0


def test_result_is_frozen(paper_sweep):
    r = paper_sweep[(0.9, 0)]
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.cost = 0.0  # type: ignore[misc]
    s = r.summary()
    for key in (
        "status",
        "cost",
        "cost_terms",
        "peak_torque",
        "peak_power",
        "iterations",
        "solve_time_s",
    ):
        assert key in s


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"gamma": -1.0, "qdot0": 0.9}, "gamma"),
        ({"gamma": 0.0, "qdot0": float("nan")}, "qdot0"),
        ({"gamma": 0.0, "qdot0": 0.9, "delta": -1.0}, "delta"),
        ({"gamma": "a", "qdot0": 0.9}, "gamma"),
    ],
)
def test_solve_bad_input(solver, kwargs, match):
    with pytest.raises(ValueError, match=match):
        solver.solve(**kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"degree": 0}, "degree"),
        ({"scheme": "euler"}, "scheme"),
        ({"horizon": 0.0}, "horizon"),
        ({"intervals": 1}, "intervals"),
        ({"grading": 0.5}, "grading"),
        ({"tol": -1.0}, "tol"),
        ({"switch_share": 1.0}, "switch_share"),
        ({"cost_quadrature": "x"}, "cost_quadrature"),
    ],
)
def test_method_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Collocation(**kwargs)


def test_other_bad_input(solver, model):
    with pytest.raises(ValueError, match="warm_start"):
        solver.solve(0.0, 0.9, warm_start="previous")
    with pytest.raises(ValueError, match="problem"):
        solve_j2({"gamma": 0})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="model"):
        DirectSolver("coman")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="gamma"):
        J2Problem(gamma=-5.0, qdot0=0.9, model=model)


def test_problem_flags_must_be_bool(model):
    with pytest.raises(ValueError, match="box must be True or False"):
        J2Problem(gamma=0.0, qdot0=0.9, box="no", model=model)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "degree, intervals, nonlinear", [(3, 16, False), (5, 10, False), (3, 30, False), (3, 16, True)]
)
def test_refinement_estimate_catches_a_coarse_mesh_like_the_resolve(
    model, degree, intervals, nonlinear
):
    """Newton on the refined KKT system finds the J of the refined NLP that a warm IPOPT
    re-solve finds, and so flags the same too-coarse meshes."""
    coarse = DirectSolver(
        model,
        Collocation(degree=degree, intervals=intervals, max_refinements=0),
        nonlinear=nonlinear,
    )
    r = coarse.solve(300.0, 0.9)
    _, J_newton, how = coarse._refined_cost(r.problem, r, newton=True)
    _, J_ipopt, _ = coarse._refined_cost(r.problem, r, newton=False)
    assert "Newton" in how  # the estimate itself, not its IPOPT fallback
    # both are the refined NLP's optimum to IPOPT's tol 1e-10 on the J_LQR-scaled problem
    assert J_newton == pytest.approx(J_ipopt, rel=1e-9)
    assert abs(J_newton - r.cost) / r.cost > coarse.method.gates.refinement


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 12),
    degree=st.integers(1, 6),
    limits=st.booleans(),
)
def test_peaks_skip_only_intervals_that_cannot_raise_them(seed, n, degree, limits):
    """The peaks over the nodes and the dense grid, evaluating the grid only in intervals
    whose coefficient bound reaches the peak so far, are the peaks over every point."""
    from ocp._interpolants import PiecewisePolynomial
    from ocp.collocation import _peaks

    rng = np.random.default_rng(seed)
    edges = np.r_[0.0, np.cumsum(rng.uniform(0.01, 1.0, n))]
    # coefficients of very different sizes: some intervals dominate, most are pruned
    size = 10.0 ** rng.uniform(-3, 1, n)
    sol = PiecewisePolynomial(
        edges=edges,
        xcoef=rng.normal(size=(n, degree + 1, 2)) * size[:, None, None],
        ucoef=rng.normal(size=(n, degree)) * size[:, None],
        u_limits=(-0.5, 0.4) if limits else None,
    )
    t_nodes = np.sort(rng.uniform(0, edges[-1], 7))
    grid = np.linspace(0, edges[-1], 501)
    u_col, qd_col = rng.normal(size=5) * 1e-3, rng.normal(size=5)
    qd, u = sol.velocity_and_control(np.r_[t_nodes, grid])
    full = (
        max(float(np.max(np.abs(u))), float(np.max(np.abs(u_col)))),
        max(float(np.max(np.abs(qd * u))), float(np.max(np.abs(qd_col * u_col)))),
    )
    assert _peaks(sol, t_nodes, grid, u_col, qd_col) == full  # the same maxima, exactly


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"degree": 3, "intervals": 12, "phase_split": False, "max_refinements": 0},
        {"scheme": "legendre", "degree": 4, "intervals": 10, "max_refinements": 0},
    ],
)
def test_bisected_start_is_the_interpolated_solution(model, kwargs):
    """The refinement gate's start on the bisected mesh, by constant maps, is the solution's
    interpolant (its power-basis polynomials) at the refined nodes and collocation points;
    a collocation point on an edge of the coarse mesh takes its own interval's polynomial."""
    from ocp._transcription import split_intervals

    s = DirectSolver(model, Collocation(**kwargs))
    r = s.solve(300.0, 0.9)
    w = r.warm
    tr = s._transcription((w.edges1, w.edges2))
    tr2 = s._transcription(tuple(split_intervals(e, np.ones(e.size - 1, bool)) for e in tr.edges))
    z2, lam_g2 = s._bisected_start(tr, tr2, w, w.scale)
    X2, V2, ts2 = tr2.unpack(z2)
    ts = float(w.z[-1])
    assert ts2 == ts
    sol = r.interpolant
    x_ref, _ = sol.raw(tr2.node_times(ts))
    # two evaluations of the same polynomials (Lagrange vs power basis): round-off of O(1)
    assert np.max(np.abs(X2 - x_ref)) <= 1e-12
    tc = tr2.node_times(ts)[tr2.col_idx.ravel()]
    k = np.repeat(np.arange(tr2.N) // 2, tr2.d)  # the coarse interval of each point
    e = sol.edges
    tau = (tc - e[k]) / (e[k + 1] - e[k])
    u_ref = np.array([np.polyval(sol.ucoef[i], t) for i, t in zip(k, tau, strict=True)])
    # the same polynomials in two bases: round-off of their largest value
    assert np.max(np.abs(V2 * model.mg - u_ref)) <= 1e-12 * np.max(np.abs(u_ref))
    lam_ref = np.array(
        [[np.polyval(sol.lamcoef[i, :, j], t) for j in (0, 1)] for i, t in zip(k, tau, strict=True)]
    )
    lam2 = -lam_g2[: tr2.n_col_eq].reshape(-1, 2) / (w.scale * tr2.col_weights)[:, None]
    assert np.max(np.abs(lam2 - lam_ref)) <= 1e-12 * np.max(np.abs(lam_ref))


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"degree": 3, "intervals": 12, "phase_split": False, "max_refinements": 0},
        {"scheme": "legendre", "degree": 4, "intervals": 10, "max_refinements": 0},
    ],
)
def test_closed_form_reintegration_is_solve_ivp(model, kwargs):
    """The exact per-interval solution of the linear plant and its Gauss-rule cost against
    DOP853 on the same intervals, for good and for bad (gate-failing) solutions."""
    from ocp._direct_gates import _reintegrate_ivp, reintegrate_linear

    s = DirectSolver(model, Collocation(**kwargs))
    for gamma, qdot0 in [(300.0, 0.9), (0.0, -0.5)]:
        r = s.solve(gamma, qdot0)
        tr = s._transcription((r.warm.edges1, r.warm.edges2))
        starts = r.x[tr.start_idx]
        s_eval = np.r_[tr.tab.tau[1:], 1.0] if tr.tab.tau[-1] < 1.0 else tr.tab.tau[1:]
        exact = reintegrate_linear(tr, r.problem, r.interpolant, starts, s_eval)
        ivp = _reintegrate_ivp(tr, r.problem, r.interpolant, starts, s_eval)
        for a, b in zip(exact, ivp, strict=True):
            # DOP853 at rtol 1e-12 / atol 1e-14 over one local unit of time: ~1e-12 of the
            # peak; the phi-function closed form is accurate to round-off
            assert np.max(np.abs(a - b)) <= 1e-10 * np.max(np.abs(b))


def test_phi_functions_against_their_integral():
    """φ_k(z) = ∫₀¹ e^{(1-θ) z} θ^{k-1} dθ / (k-1)!, on both sides of the |z| = 2 switch
    between the Taylor and the exp-recurrence branches."""
    from scipy.integrate import quad

    from ocp._direct_gates import _phi

    z = np.r_[np.linspace(-12.0, 12.0, 49), 1e-9, -1e-12, 0.0, 1.999, 2.001, -2.001]
    P = _phi(z, 5)
    for i, zz in enumerate(z):
        assert P[0, i] == pytest.approx(math.exp(zz), rel=1e-14)  # a few ulp
        for k in range(1, 6):

            def integrand(t, zz=zz, k=k):
                return math.exp((1 - t) * zz) * t ** (k - 1)

            ref = quad(integrand, 0, 1, epsabs=0, epsrel=1e-13)[0] / math.factorial(k - 1)
            # quad's own 1e-13; the recurrences lose at most a few digits beyond round-off
            assert P[k, i] == pytest.approx(ref, rel=1e-12)


def test_transcription_cache_is_bounded(model):
    """Every saturation switch of a boxed solve is a mesh of its own: over many solves with
    different switches the solver keeps at most ``cache_size`` compiled NLPs and
    ``mesh_cache_size`` meshes, the base mesh among them, and a mesh that was evicted is
    rebuilt to the same answer."""
    method = Collocation(intervals=12, degree=3, check_refinement=False, max_refinements=0)
    s = DirectSolver(model, method, box=True)
    s.cache_size, s.mesh_cache_size = 3, 5
    first = s.solve(0.0, 0.9)
    assert first.stats.solver_status == "Solve_Succeeded", first.message
    seen = set(s._tr)
    for qdot0 in np.linspace(0.8, 1.15, 6):  # all on the toe limit, each switch elsewhere
        s.solve(0.0, float(qdot0))
        seen |= set(s._tr)
        assert len(s._tr) <= s.mesh_cache_size and s._base_key in s._tr
        # the compiled solvers still reachable, from the structures and from the meshes
        alive = {id(t._solvers) for t in (*s._tr.values(), *s._nlps.values())}
        assert len(alive) <= s.cache_size
    assert len(seen) > 2 * s.mesh_cache_size  # meshes were built and evicted
    again = s.solve(0.0, 0.9)
    # the same NLP rebuilt from the same numbers: IPOPT is deterministic, round-off only
    assert again.cost == pytest.approx(first.cost, rel=1e-12)


def test_meshes_of_one_structure_share_a_compiled_nlp(model):
    """The interval widths are NLP parameters: a mesh solved on the solver compiled for another
    mesh with as many intervals per phase gives what its own compiled solver gives."""
    from ocp._transcription import Transcription, initial_mesh

    method = Collocation(intervals=12, degree=3)
    e1, e2 = initial_mesh(method)
    e2m = e2.copy()
    e2m[3] = 0.5 * (e2[3] + e2[4])  # one edge moved, as onto a saturation switch
    moved = (e1, e2m)
    kw = dict(box=True, nonlinear=False, eager=False)
    own = Transcription(model, method, edges=moved, **kw)
    borrowed = Transcription(model, method, edges=moved, **kw)
    borrowed._solvers = Transcription(model, method, edges=(e1, e2), **kw)._solvers
    scale = 1.0 / model.lqr().cost(0.9)

    def cost(tr):
        traj = DirectSolver(model, method, box=True)._lqr_guess(J2Problem(0.0, 0.9, box=True))
        lbx, ubx = tr.bounds(0.9)
        z0 = np.clip(tr.guess_from(*traj), lbx, ubx)
        solver = tr._solver(warm=False)
        r = solver(x0=z0, p=[0.0, 0.0, scale], lbx=lbx, ubx=ubx, lbg=tr.lbg, ubg=tr.ubg)
        assert solver.stats()["return_status"] == "Solve_Succeeded"
        return float(r["f"])

    # the same NLP from the same start: equal up to IPOPT's round-off
    assert cost(borrowed) == pytest.approx(cost(own), rel=1e-12)


def test_refined_box_solve_keeps_the_limits_exact(model):
    """A coarse mesh fails its gates and is refined; the final solve also has its active
    controls fixed on the limit, exactly, not a barrier distance inside it."""
    method = Collocation(intervals=16, degree=4, max_refinements=8)
    r = DirectSolver(model, method, box=True).solve(0.0, 0.9)
    assert r.ok, r.message
    assert r.stats.n_intervals > 2 * 16  # refined beyond the switch edges
    u_col = r.u[1:]  # every Radau node but t = 0 is a collocation point
    assert u_col.max() <= model.u_max and np.any(u_col == model.u_max)
