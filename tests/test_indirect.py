"""The indirect (Pontryagin, solve_bvp) solution of J2 against closed forms and invariants, and
the direct-vs-indirect cross-check."""

from __future__ import annotations

import doctest
import json
import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

import ocp.indirect
from ocp.indirect import CrossCheck, cross_check, solve_indirect
from ocp.model import PendulumModel
from ocp.result import J2Problem, OCPResult, SolveStatus, empty_result

GAMMAS = list(range(0, 701, 100))
QDOT0 = 0.9


@pytest.fixture(scope="module")
def sweep() -> dict[float, OCPResult]:
    """The paper's sweep at qdot0 = 0.9 (γ = 0…700 step 100, T = 5), every solve unseeded."""
    return {g: solve_indirect(J2Problem(gamma=g, qdot0=QDOT0)) for g in GAMMAS}


def _closed_loop(model: PendulumModel, delta: float, x0, h: float, n: int):
    """J1 closed loop from ``x0`` at the times ``h·k``, k < n, with u = K q + D qdot
    (:meth:`LQRGains.trajectory`, checked against expm in test_model)."""
    return model.lqr(delta).trajectory(h * np.arange(n), x0[1], q0=x0[0])


# --------------------------------------------------------------------------------------------
# γ = 0: the LQR closed form (eq. 6)
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("qdot0", "delta"), [(0.9, 0.0), (-0.6, 0.0), (0.3, 0.5), (0.9, 2.0)])
def test_gamma_zero_is_the_lqr(model, qdot0, delta):
    res = solve_indirect(J2Problem(gamma=0.0, qdot0=qdot0, delta=delta))
    assert res.ok, res.message
    assert res.method == "indirect"
    g = model.lqr(delta)
    # J1 = x0ᵀ P x0 exactly (the J1 terminal cost makes the finite horizon exact); the cost
    # states are integrated to tol = 1e-8 relative residual: 1e-8 (measured ~2e-12)
    assert res.cost == pytest.approx(g.cost(qdot0), rel=1e-8)
    t = np.linspace(0.0, res.horizon, 2001)
    x, u = res(t)
    # u = K q + D qdot (eq. 5); 1e-7 of the peak: interpolation of a 1e-8-residual solution
    assert np.max(np.abs(u - (g.K * x[:, 0] + g.D * x[:, 1]))) <= 1e-7 * res.peak_torque
    # the costate of the LQR is λ = 2 P x; same tolerance, relative to max |λ|
    lam = res.costates
    np.testing.assert_allclose(lam, 2.0 * res.x @ g.P, rtol=0, atol=1e-7 * np.max(np.abs(lam)))
    # closed-loop reference by the matrix exponential: states to 1e-7 of the peak
    x_ref, _ = _closed_loop(model, delta, np.array([0.0, qdot0]), t[1], t.size)
    assert np.max(np.abs(x - x_ref)) <= 1e-7 * abs(qdot0)
    if delta == 0.0:
        # ξ = 1: qdot = qdot0 (1 - ωt) e^{-ωt} vanishes at t = 1/ω; root-finding on the dense
        # cubic of a 1e-8 solution, so 1e-9 s
        assert res.t_switch == pytest.approx(1.0 / model.omega, abs=1e-9)
        # peak power of the linear law at the impact, D qdot0² (section II-B); t = 0 is a node
        assert res.peak_power == pytest.approx(g.D * qdot0**2, rel=1e-9)


def test_lyapunov_split_of_the_cost(model):
    """cost_terms of the γ = 0 solution = the two integrals along the J1 closed loop."""
    delta, qdot0 = 0.5, 0.9
    res = solve_indirect(J2Problem(gamma=0.0, qdot0=qdot0, delta=delta))
    g = model.lqr(delta)
    F = np.array([g.K, g.D])
    # δ > 0: ξ ≠ 1, A_cl is diagonalisable, so x(t) = V exp(Λt) V⁻¹ x0 in closed form
    lam, V = np.linalg.eig(model.A + model.B @ F[None, :])
    c = np.linalg.solve(V, np.array([0.0, qdot0]))

    def integrand(t, which):
        x = np.real(V @ (np.exp(lam * t) * c))
        return (F @ x / model.mg) ** 2 if which == "cop" else delta * (model.l * x[0]) ** 2

    for which in ("cop", "com"):
        ref, _ = scipy.integrate.quad(
            integrand, 0.0, 30.0, args=(which,), limit=400, epsabs=0, epsrel=1e-12
        )
        # adaptive quadrature to 1e-12 vs the BVP's cost states plus the Lyapunov terminal
        # split: 1e-8 relative as for the total
        assert getattr(res.cost_terms, which) == pytest.approx(ref, rel=1e-8), which
    assert res.cost_terms.power == 0.0  # γ = 0: exactly no power term


@pytest.mark.slow
@settings(max_examples=8, deadline=None)
@given(qdot0=st.floats(min_value=-1.5, max_value=1.5).filter(lambda v: abs(v) > 1e-3))
def test_gamma_zero_any_impact(qdot0):
    res = solve_indirect(J2Problem(gamma=0.0, qdot0=qdot0))
    assert res.ok, res.message
    # J1 = x0ᵀ P x0 for every impact (the LQR is linear); same 1e-8 as above
    assert res.cost == pytest.approx(PendulumModel().lqr().cost(qdot0), rel=1e-8)


@pytest.mark.slow
def test_gamma_zero_from_a_foreign_seed(model, sweep):
    """Seeded with the γ = 300 solution, the solve must still land on the LQR."""
    res = solve_indirect(J2Problem(gamma=0.0, qdot0=QDOT0), seed=sweep[300])
    assert res.ok, res.message
    assert res.stats.warm_started
    assert res.cost == pytest.approx(model.lqr().cost(QDOT0), rel=1e-8)  # as above


# --------------------------------------------------------------------------------------------
# the J2 sweep at qdot0 = 0.9
# --------------------------------------------------------------------------------------------
def test_every_sweep_solve_passes_its_gates(sweep):
    for g, res in sweep.items():
        assert res.ok, (g, res.message)
        names = {gate.name for gate in res.gates}
        assert {"residual", "boundary", "hamiltonian", "cost_identity", "horizon"} <= names


def test_cost_non_decreasing_and_concave_in_gamma(sweep):
    J = np.array([sweep[g].cost for g in GAMMAS])
    print("J(γ) at qdot0 = 0.9, T = 5:", dict(zip(GAMMAS, J.round(12), strict=True)))
    # the integrand grows with γ at every u, so does its minimum; the solves are accurate to
    # ~1e-12, so a strict increase is meaningful
    assert np.all(np.diff(J) > 0)
    # J(γ) = min_u (A(u) + γ B(u)) is a minimum of affine functions of γ, hence concave;
    # second differences <= 0 up to the solve accuracy (1e-9 of J is generous)
    assert np.all(np.diff(J, 2) <= 1e-9 * J[1:-1])


def test_envelope_theorem(sweep):
    """dJ/dγ = ∫ (qdot u/mg)² dt at the optimum = cost_terms.power / γ."""
    g0, h = 100.0, 1.0
    lo = solve_indirect(J2Problem(gamma=g0 - h, qdot0=QDOT0), seed=sweep[100])
    hi = solve_indirect(J2Problem(gamma=g0 + h, qdot0=QDOT0), seed=sweep[100])
    assert lo.ok and hi.ok
    fd = (hi.cost - lo.cost) / (2 * h)
    # central difference error h² J'''/6 with J''' ~ J'/γ², i.e. ~1e-5 of J' at h = 1, γ = 100
    # (measured 2e-7); a suboptimal extremal or a wrong power integral would be off by O(1)
    assert fd == pytest.approx(sweep[100].cost_terms.power / g0, rel=1e-5)


def test_peak_power_halves(sweep, model):
    p0, p100 = sweep[0].peak_power, sweep[100].peak_power
    ratio = p100 / p0
    print(f"peak power γ=100 / γ=0 at qdot0 = 0.9: {p100:.6f} / {p0:.6f} = {ratio:.4f}")
    # paper, section II-B: "around fifty percent"; a band, not a digit
    assert 0.35 <= ratio <= 0.65
    # for γ > 0 the peak power is still at the impact, qdot0 u(0); t = 0 is a node: 1e-9
    assert p100 == pytest.approx(QDOT0 * abs(sweep[100].u[0]), rel=1e-9)
    # the γ = 0 peak is D qdot0² (section II-B), same 1e-9
    assert p0 == pytest.approx(model.lqr().D * QDOT0**2, rel=1e-9)


@pytest.mark.parametrize("gamma", GAMMAS)
def test_switch_is_the_first_velocity_zero(sweep, gamma):
    res = sweep[gamma]
    x, _ = res(np.array([res.t_switch]))
    # brentq to 1e-14 s on the dense cubic: qdot(t_switch) is at round-off, |qddot| ~ 4 rad/s²
    assert abs(x[0, 1]) <= 1e-10
    t = np.linspace(0.0, res.t_switch, 500, endpoint=False)
    assert np.all(res(t)[0][:, 1] > 0)  # no earlier crossing


@pytest.mark.parametrize("gamma", [0, 100, 700])
def test_mirror_symmetry(sweep, gamma):
    """Without the box, qdot0 → -qdot0 mirrors the solution (the problem is odd in x, u)."""
    plus = sweep[gamma]
    minus = solve_indirect(J2Problem(gamma=gamma, qdot0=-QDOT0))
    assert minus.ok, minus.message
    # two independent solves of the same (mirrored) BVP to tol = 1e-8: 1e-9 relative on J,
    # 1e-9 s on t_switch, 1e-7 of the peaks on the trajectories
    assert minus.cost == pytest.approx(plus.cost, rel=1e-9)
    assert minus.t_switch == pytest.approx(plus.t_switch, abs=1e-9)
    assert minus.peak_power == pytest.approx(plus.peak_power, rel=1e-9)
    t = np.linspace(0.0, plus.horizon, 3001)
    xp, up = plus(t)
    xm, um = minus(t)
    assert np.max(np.abs(xm + xp)) <= 1e-7 * QDOT0
    assert np.max(np.abs(um + up)) <= 1e-7 * plus.peak_torque


@pytest.mark.parametrize("gamma", [100, 700])
def test_horizon_independence(sweep, gamma):
    long = solve_indirect(J2Problem(gamma=gamma, qdot0=QDOT0), horizon=10.0, seed=sweep[gamma])
    assert long.ok, long.message
    short = sweep[gamma]
    # T = 5 vs T = 10 to 1e-6; the horizon gate bounds the T = 5 truncation by
    # 8.5e-15 (γ = 700), so the difference is the solve accuracy (measured ~1e-12)
    assert long.cost == pytest.approx(short.cost, rel=1e-6)
    assert long.t_switch == pytest.approx(short.t_switch, abs=1e-6)  # same origin
    assert long.peak_power == pytest.approx(short.peak_power, rel=1e-6)


def test_short_horizon_is_flagged(sweep):
    """T = 3 is too short at γ = 700 (x(T) not yet small): a gate must fail, no OPTIMAL."""
    res = solve_indirect(J2Problem(gamma=700.0, qdot0=QDOT0), horizon=3.0, seed=sweep[700])
    assert res.status is SolveStatus.INACCURATE
    failed = {g.name for g in res.gates if not g.passed}
    assert "horizon" in failed and "horizon" in res.message


def test_seeded_and_unseeded_paths_agree(sweep):
    """Seeded by the γ = 400 solution (continued from there) vs continued from J1."""
    res = solve_indirect(J2Problem(gamma=300.0, qdot0=QDOT0), seed=sweep[400])
    assert res.ok and res.stats.warm_started
    # two solves of the same BVP to tol = 1e-8 from different guesses: 1e-9 relative
    assert res.cost == pytest.approx(sweep[300].cost, rel=1e-9)


@pytest.mark.slow
def test_nonlinear_small_difference():
    lin = solve_indirect(J2Problem(gamma=300.0, qdot0=QDOT0))
    nl = solve_indirect(J2Problem(gamma=300.0, qdot0=QDOT0, nonlinear=True))
    assert nl.ok, nl.message
    # q stays below ~0.13 rad, so sin q = q (1 - q²/6) differs by < 0.3 %: the costs must be
    # close but not identical (the nonlinear branch is really used)
    assert nl.cost == pytest.approx(lin.cost, rel=3e-3)
    assert nl.cost != pytest.approx(lin.cost, rel=1e-6)


def test_zero_impact():
    res = solve_indirect(J2Problem(gamma=50.0, qdot0=0.0))
    assert res.ok
    assert res.cost == 0.0 and res.peak_power == 0.0
    assert math.isnan(res.t_switch)


# --------------------------------------------------------------------------------------------
# the result object
# --------------------------------------------------------------------------------------------
def test_result_fields(sweep, model):
    res = sweep[300]
    n = res.t.size
    assert res.t[0] == 0.0 and res.t[-1] == pytest.approx(5.0, abs=1e-15)
    assert np.all(np.diff(res.t) > 0)
    assert res.x.shape == (n, 2) and res.u.shape == (n,) and res.costates.shape == (n, 2)
    np.testing.assert_allclose(res.x_cop, res.u / model.mg, rtol=1e-15)
    # the quadrature integrates constants exactly
    assert np.sum(res.quad_w) == pytest.approx(5.0, rel=1e-13)
    # Gauss quadrature of L on the dense solution vs the integrated cost states: two
    # integrations of the same 1e-8 solution, 1e-9 relative (the terminal part is ~1e-18)
    L = res.problem.running_cost(res.quad_x[:, 0], res.quad_x[:, 1], res.quad_u)
    xT = res.x[-1]
    assert np.sum(res.quad_w * L) + xT @ model.lqr().P @ xT == pytest.approx(res.cost, rel=1e-9)
    # the interpolant reproduces the nodes (cubic through them): round-off
    x, u = res(res.t)
    np.testing.assert_allclose(x, res.x, rtol=0, atol=1e-13)
    np.testing.assert_allclose(u, res.u, rtol=0, atol=1e-11)
    assert res.peak_torque >= np.max(np.abs(res.u))
    assert res.peak_power >= np.max(np.abs(res.u * res.x[:, 1]))
    with pytest.raises(ValueError, match="horizon"):
        res(5.5)
    json.dumps(res.summary())
    assert res.stats.horizon == 5.0 and res.stats.n_intervals == n - 1
    assert res.cost_terms.total == pytest.approx(res.cost, rel=1e-15)


def test_docstring_examples():
    assert doctest.testmod(ocp.indirect).failed == 0


# --------------------------------------------------------------------------------------------
# torque limits (eq. 11)
# --------------------------------------------------------------------------------------------
class TestBox:
    @pytest.mark.slow
    def test_saturates_at_the_toe(self, model):
        """γ = 0, qdot0 = 0.9: u = mg d1 until the LQR law falls back inside the box, then the
        LQR. Semi-analytic: on [0, τ] the dynamics are linear with constant u; τ solves
        K q(τ) + D qdot(τ) = mg d1; J = (d1)² τ + x(τ)ᵀ P x(τ)."""
        res = solve_indirect(J2Problem(gamma=0.0, qdot0=QDOT0, box=True))
        assert res.ok, res.message
        assert "arcs" in res.stats.mesh
        # u(0) is exactly the limit on the saturated arc
        assert res.u[0] == pytest.approx(model.u_max, rel=1e-14)

        g = model.lqr()
        M = np.zeros((3, 3))
        M[:2, :2] = model.A
        M[:2, 2] = model.B[:, 0] * model.u_max

        def x_sat(tau):
            E = scipy.linalg.expm(M * tau)
            return E[:2, :2] @ np.array([0.0, QDOT0]) + E[:2, 2]

        tau = scipy.optimize.brentq(
            lambda s: g.K * x_sat(s)[0] + g.D * x_sat(s)[1] - model.u_max, 1e-6, 0.2, xtol=1e-15
        )
        xt = x_sat(tau)
        J = (model.u_max / model.mg) ** 2 * tau + xt @ g.P @ xt
        # the arc split puts a node at τ: the cost to 1e-9 relative (measured 8e-13)
        assert res.cost == pytest.approx(J, rel=1e-9)
        assert res.cost > model.lqr().cost(QDOT0)  # the box costs something
        h = 2.5e-4
        t = np.arange(4001) * h
        _, u = res(t)
        after = t > tau
        k0 = int(np.argmax(after))
        x1 = g.trajectory(t[k0] - tau, xt[1], q0=xt[0])[0][0]
        u_ref = np.full(t.size, model.u_max)
        u_ref[after] = _closed_loop(model, 0.0, x1, h, int(after.sum()))[1]
        # the control, kink included, to 1e-8 of mg d1 (measured 1e-12)
        assert np.max(np.abs(u - u_ref)) <= 1e-8 * model.u_max

    @pytest.mark.slow
    def test_heel_limit_with_power_term(self, model):
        res = solve_indirect(J2Problem(gamma=300.0, qdot0=-0.5, box=True))
        assert res.ok, res.message
        _, u = res(np.linspace(0.0, res.horizon, 20001))
        # inside the box up to round-off, and the heel limit is reached
        assert np.all(u >= model.u_min - 1e-12) and np.all(u <= model.u_max + 1e-12)
        assert np.min(u) == pytest.approx(model.u_min, rel=1e-14)
        free = solve_indirect(J2Problem(gamma=300.0, qdot0=-0.5), seed=res)
        assert free.ok
        assert res.cost > free.cost  # a constraint that binds costs something

    def test_inactive_box_changes_nothing(self, sweep):
        res = solve_indirect(J2Problem(gamma=100.0, qdot0=QDOT0, box=True))
        assert res.ok and "arcs" not in res.stats.mesh
        # same BVP (the clip never acts), independent solves: 1e-9
        assert res.cost == pytest.approx(sweep[100].cost, rel=1e-9)

    @pytest.mark.parametrize("qdot0", [-0.9, 1.6])
    def test_unrecoverable(self, qdot0):
        res = solve_indirect(J2Problem(gamma=100.0, qdot0=qdot0, box=True))
        assert res.status is SolveStatus.UNRECOVERABLE
        assert res.method == "indirect" and not res.ok
        assert res.t.size == 0 and math.isnan(res.cost)
        assert "capture bound" in res.message


# --------------------------------------------------------------------------------------------
# cross-check
# --------------------------------------------------------------------------------------------
def _as_direct(res: OCPResult, **changes) -> OCPResult:
    return replace(res, method="direct", **changes)


class TestCrossCheck:
    def test_agrees_with_a_matching_solution(self, sweep):
        cc = cross_check(_as_direct(sweep[300]))
        assert isinstance(cc, CrossCheck)
        assert cc.agree, cc.message
        # the indirect re-solve from its own solution: far below the 1e-6 / 1e-3 thresholds
        assert cc.cost_rel_diff <= 1e-9 and cc.control_max_diff <= 1e-6
        assert cc.indirect.stats.warm_started

    def test_flags_a_wrong_cost(self, sweep):
        d = sweep[300]
        cc = cross_check(_as_direct(d, cost=d.cost * (1 + 1e-5)))
        assert not cc.agree
        assert cc.cost_rel_diff == pytest.approx(1e-5, rel=1e-3)  # the injected error
        assert "cost differs" in cc.message

    def test_flags_a_wrong_control(self, sweep):
        d = sweep[300]
        tc = np.linspace(0.0, d.horizon, 101)  # 50 ms: misses the peak at qdot = 0
        xc, uc = d(tc)
        lc = np.column_stack([np.interp(tc, d.t, d.costates[:, i]) for i in range(2)])

        def coarse(t):
            t = np.atleast_1d(t)
            return (
                np.column_stack([np.interp(t, tc, xc[:, i]) for i in range(2)]),
                np.interp(t, tc, uc),
            )

        cc = cross_check(_as_direct(d, t=tc, x=xc, u=uc, costates=lc, interpolant=coarse))
        assert cc.indirect.ok  # the coarse seed is good enough for solve_bvp
        assert not cc.agree and cc.control_max_diff > 1e-3
        assert "control differs" in cc.message

    def test_direct_without_trajectory(self):
        p = J2Problem(gamma=0.0, qdot0=-0.9, box=True)
        cc = cross_check(empty_result(p, SolveStatus.UNRECOVERABLE, "beyond the bound"))
        assert not cc.agree
        assert math.isnan(cc.cost_rel_diff) and math.isnan(cc.control_max_diff)
        assert cc.indirect.status is SolveStatus.UNRECOVERABLE
        assert "no trajectory" in cc.message

    def test_indirect_not_converged_is_data(self, sweep):
        cc = cross_check(_as_direct(sweep[300]), max_nodes=10)
        assert not cc.agree
        assert cc.indirect.status is SolveStatus.NOT_CONVERGED
        assert "did not converge" in cc.message

    @pytest.mark.parametrize("gamma", [0, 300, 700])
    def test_direct_collocation_solver(self, paper_sweep, gamma):
        """The real cross-check: the CasADi/IPOPT collocation of ocp.collocation."""
        cc = cross_check(paper_sweep[(QDOT0, gamma)])
        print(cc.message)
        assert cc.agree, cc.message


@pytest.fixture(scope="module")
def box_worst() -> OCPResult:
    """The largest direct/indirect cost gap over the cross-check sweep with the torque box:
    u* starts on the limit u = -mg d2 and leaves it at t ≈ 0.315 s."""
    from ocp.collocation import DirectSolver

    return DirectSolver(PendulumModel(), box=True).solve(0.0, -0.5, 0.5)


@pytest.mark.slow
def test_box_switch_indirect_cost_does_not_move_with_tol(box_worst):
    """The indirect cost on an active limit is converged: tightening solve_bvp by 10× moves it
    by far less than its gap to the direct cost (4e-7)."""
    a = solve_indirect(box_worst.problem, horizon=box_worst.horizon, seed=box_worst, tol=1e-8)
    b = solve_indirect(box_worst.problem, horizon=box_worst.horizon, seed=box_worst, tol=1e-9)
    assert a.ok and b.ok, (a.message, b.message)
    # 1e-9: a hundredth of the direct/indirect gap on this case, ~100 tol
    assert a.cost == pytest.approx(b.cost, rel=1e-9)


@pytest.mark.slow
def test_box_switch_cross_check_agrees_as_without_box(box_worst):
    """With an active limit the two methods agree as they do without it."""
    cc = cross_check(box_worst)
    assert cc.indirect.ok, cc.message
    # 1e-9: without the box the sweep agrees to 1.5e-11; two orders of margin
    assert cc.cost_rel_diff <= 1e-9, cc.message


def _saturate_then_lqr(model: PendulumModel, qdot0: float, delta: float, limit: float):
    """γ = 0 with one active limit from t = 0: u = limit on [0, τ], then the J1 law, which
    stays inside the box from there on. τ is where the J1 law meets the limit (u* is
    continuous, eq. 12 with λ = 2 P x after τ); J = ∫₀^τ (v² + δ (l q)²) dt + x(τ)ᵀ P x(τ)."""
    g = model.lqr(delta)

    def arc(tau):
        def f(t, y):
            qd = model.A @ y[:2] + model.B[:, 0] * limit
            return [qd[0], qd[1], (limit / model.mg) ** 2 + delta * (model.l * y[0]) ** 2]

        s = scipy.integrate.solve_ivp(
            f, (0.0, tau), [0.0, qdot0, 0.0], method="DOP853", rtol=1e-13, atol=1e-16
        )
        return s.y[:2, -1], s.y[2, -1]

    tau = scipy.optimize.brentq(
        lambda s: g.K * arc(s)[0][0] + g.D * arc(s)[0][1] - limit, 1e-3, 2.0, xtol=1e-15
    )
    x, c = arc(tau)
    # the J1 law from x(τ) must not saturate again, or this is not the optimum
    _, u_after = g.trajectory(np.linspace(0.0, 5.0, 5001), x[1], q0=x[0])
    assert np.all((u_after >= model.u_min) & (u_after <= model.u_max))
    return tau, c + x @ g.P @ x


@pytest.mark.slow
def test_box_switch_costs_meet_the_semi_analytic_optimum(box_worst, model):
    """Both methods against the saturate-then-LQR optimum of γ = 0 (an independent anchor):
    the direct cost used to be 4.2e-7 below it, the cost of a limit relaxed by 1e-8 m of x_cop
    (IPOPT's default bound relaxation), and with exact limits it was still ~1e-9 above it, the
    barrier's complementarity over the ~120 active points."""
    p = box_worst.problem
    tau, J = _saturate_then_lqr(model, p.qdot0, p.delta, model.u_min)
    # 2e-10: twice IPOPT's tolerance on the scaled cost (J1 = 1, and J ≈ 1.3 J1 here); the
    # two failure modes above are 4e-7 and 1e-9
    assert box_worst.cost == pytest.approx(J, rel=2e-10)
    ind = solve_indirect(p, horizon=box_worst.horizon, seed=box_worst)
    assert ind.ok, ind.message
    # the BVP's arc split sits on τ: 1e-10 as for the toe (measured 3e-12)
    assert ind.cost == pytest.approx(J, rel=1e-10)
    # the limits hold exactly at the collocation points (every Radau node but t = 0 is one)
    assert box_worst.u[1:].min() >= model.u_min and box_worst.u[1:].max() <= model.u_max
    e = box_worst.interpolant.edges
    # the direct solver's saturation edge is the switch τ to the accuracy of its costates
    assert np.min(np.abs(e - tau)) <= 1e-6


# --------------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"horizon": -1.0}, "horizon"),
        ({"horizon": 0.0}, "horizon"),
        ({"horizon": math.nan}, "horizon"),
        ({"horizon": math.inf}, "horizon"),
        ({"horizon": "long"}, "horizon"),
        ({"tol": 0.0}, "tol"),
        ({"tol": -1e-8}, "tol"),
        ({"tol": math.nan}, "tol"),
        ({"tol": 2.0}, "tol"),
        ({"max_nodes": 5}, "max_nodes"),
        ({"max_nodes": 1000.5}, "max_nodes"),
        ({"seed": "previous"}, "seed"),
    ],
)
def test_solve_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        solve_indirect(J2Problem(gamma=0.0, qdot0=0.5), **kwargs)


def test_solve_bad_problem_and_seed():
    with pytest.raises(ValueError, match="problem"):
        solve_indirect({"gamma": 0.0, "qdot0": 0.5})
    p = J2Problem(gamma=0.0, qdot0=0.5)
    with pytest.raises(ValueError, match="seed"):
        solve_indirect(p, seed=empty_result(p, SolveStatus.SOLVER_FAILED, "no trajectory"))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"cost_tol": 0.0}, "cost_tol"),
        ({"cost_tol": math.nan}, "cost_tol"),
        ({"control_tol": -1e-3}, "control_tol"),
        ({"horizon": 10.0}, "unexpected keyword"),
        ({"seed": None}, "unexpected keyword"),
        ({"tol": 0.0}, "tol"),
    ],
)
def test_cross_check_bad_input(sweep, kwargs, match):
    with pytest.raises(ValueError, match=match):
        cross_check(_as_direct(sweep[0]), **kwargs)


def test_cross_check_not_a_result():
    with pytest.raises(ValueError, match="direct"):
        cross_check({"cost": 1.0})
