"""Closed-loop simulation of (14): anchors, events, saturation, noise, delay, recovery."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_continuous_lyapunov

from fitting import (
    PAPER_TABLE_II,
    ClosedLoop,
    Pulse,
    SimStatus,
    SwitchedGains,
    largest_recoverable_impact,
    recoverable_impact_table,
    simulate,
    switched_linear_response,
)
from fitting._simulate import _settling_time
from fitting.testing import lqr_result
from ocp.model import PendulumModel
from ocp.result import J2Problem, SolveStatus, empty_result

MODEL = PendulumModel()
LQR = MODEL.lqr()
LQR_GAINS = SwitchedGains.from_lqr(MODEL)
G700 = PAPER_TABLE_II[700]


def not_at_boundaries(t):
    """Samples whose time is not repeated (a repeated time is a segment boundary)."""
    _, idx, counts = np.unique(t, return_index=True, return_counts=True)
    keep = np.zeros(t.size, bool)
    keep[idx[counts == 1]] = True
    return keep


# -- anchors ---------------------------------------------------------------------------------
def test_lqr_gains_reproduce_the_lqr_trajectory():
    run = simulate(MODEL, LQR_GAINS, qdot0=0.9, horizon=5.0)
    exact, _ = LQR.trajectory(run.t[::50], 0.9)
    # DOP853 at rtol 1e-10 / atol 1e-12 on a signal of size 1: 1e-9 absolute
    np.testing.assert_allclose(run.x[::50], exact, atol=1e-9)
    np.testing.assert_allclose(run.u, LQR.K * run.x[:, 0] + LQR.D * run.x[:, 1], atol=1e-12)
    # critically damped (delta = 0): one crossing, at t = 1/lambda = sqrt(I/(K - mgl))
    assert run.t_switch == pytest.approx([math.sqrt(MODEL.I / (LQR.K - MODEL.mgl))], abs=1e-9)


def test_switched_loop_matches_the_closed_form():
    run = simulate(MODEL, G700, qdot0=0.9)
    exact = switched_linear_response(MODEL, G700, run.t, qdot0=0.9)
    assert run.t_switch.size == exact.t_switch.size == 2  # out, back, and a late overshoot
    # event location to the integrator's tolerance vs the closed-form root (1e-8 s) ...
    assert run.t_switch[0] == pytest.approx(exact.t_switch[0], abs=1e-8)
    # ... except at 19 s, where |x| ~ 1e-10 is near atol = 1e-12: the root is flat (1e-3 s)
    assert run.t_switch[1] == pytest.approx(exact.t_switch[1], abs=1e-3)
    np.testing.assert_allclose(run.x, exact.x, atol=1e-9)  # integrator tolerance
    keep = not_at_boundaries(run.t)
    assert np.array_equal(run.phase[keep], exact.phase[keep])


# A stable loop whose state decays by ~10x per half cycle: after ~8 s it is at the size of the
# integrator's atol, where the sign of qdot is rounding noise.
FAST_DECAY = SwitchedGains(K1=267.764, D1=25.668, K2=293.822, D2=7.5)


def lyapunov_cost(model, gains, qdot0, t_switch, delta=0.0):
    """J2 with gamma = 0 of the switched linear loop, phase by phase in closed form.

    On a phase with Hurwitz ``A_i`` and running cost ``xᵀ Q_i x``, ``∫ xᵀ Q_i x dt`` from ``x_a``
    to ``x_b`` is ``x_aᵀ P_i x_a - x_bᵀ P_i x_b`` with ``A_iᵀ P_i + P_i A_i = -Q_i``; the states at
    the switches come from :func:`switched_linear_response` (no integrator).
    """
    A = dict(zip((1, 2), gains.closed_loop_matrices(model), strict=True))
    P = {}
    for i in (1, 2):
        F = np.array([gains.phase_gains(i)]) / model.mg  # x_cop = F x
        Q = F.T @ F + delta * model.l**2 * np.diag([1.0, 0.0])
        P[i] = solve_continuous_lyapunov(A[i].T, -Q)
    xs = switched_linear_response(model, gains, np.asarray(t_switch), qdot0=qdot0).x
    states = [np.array([0.0, qdot0]), *xs]
    cost, mode = 0.0, 1
    for a, b in itertools.pairwise(states):
        cost += a @ P[mode] @ a - b @ P[mode] @ b
        mode = 3 - mode
    return cost + states[-1] @ P[mode] @ states[-1]  # the last phase runs to infinity


@pytest.mark.parametrize("qdot0", [0.7, -0.7, 0.7067551608191455, 0.7085353966561797])
def test_fast_decaying_loop_settles_with_the_closed_form_switches_and_cost(qdot0):
    run = simulate(MODEL, FAST_DECAY, qdot0=qdot0)
    assert run.status is SimStatus.COMPLETED and run.metrics.settled, run.message
    assert "settled" in run.message
    exact = switched_linear_response(MODEL, FAST_DECAY, np.array([60.0]), qdot0=qdot0)
    q_sw = np.abs(switched_linear_response(MODEL, FAST_DECAY, exact.t_switch, qdot0=qdot0).x[:, 0])
    n = run.t_switch.size
    # no switch is counted twice or invented below the resolution: the run's switches are the
    # first n of the closed form, each within 1e-3 s (the root is flat where |q| ~ 1e-10; the
    # switches are 0.35 s apart, so a spurious one cannot match)
    assert 0 < n <= exact.t_switch.size
    np.testing.assert_allclose(run.t_switch, exact.t_switch[:n], rtol=0, atol=1e-3)
    # where |q| at the switch is >= 1e-4 rad the event is located to the integrator's tolerance
    big = q_sw[:n] >= 1e-4
    np.testing.assert_allclose(run.t_switch[big], exact.t_switch[:n][big], rtol=0, atol=1e-8)
    # and no switch is missed while the state is well above the integrator's atol (1e4 atol)
    assert n >= np.count_nonzero(q_sw >= 1e4 * 1e-12)
    # cost: integrated at rtol 1e-10 against the phase-wise Lyapunov closed form; the part after
    # settling (|x| <= 1e-10) is below 1e-18 and is covered by the tail term
    expected = lyapunov_cost(MODEL, FAST_DECAY, qdot0, exact.t_switch)
    assert math.isfinite(run.metrics.cost)
    assert run.metrics.cost == pytest.approx(expected, rel=1e-8)


def test_a_long_push_against_a_stiffer_phase_one_is_a_sliding_mode():
    # Under a constant force F the velocity stops at q where, on qdot = 0, phase 1 pulls back
    # ((K1 - mgl) q > l F) and phase 2 pushes on ((K2 - mgl) q < l F): both vector fields point
    # onto the switching surface, infinitely fast switching that events cannot follow.
    force = 20.0
    run = simulate(MODEL, G700, pulse=Pulse(force=force, duration=3.0), horizon=6.0)
    assert run.status is SimStatus.SLIDING and "sliding" in run.message
    q, qd = run.x[-1]
    lf = MODEL.l * force
    assert lf / (G700.K1 - MODEL.mgl) < q < lf / (G700.K2 - MODEL.mgl)
    assert abs(qd) < 1e-9  # stopped on the surface (event tolerance)
    assert run.metrics.n_switches == 0  # the refused switch is not counted
    assert math.isnan(run.metrics.cost) and not run.metrics.recovered


def test_a_phase_two_without_net_stiffness_slides_at_the_first_stop():
    # K2 < mgl: on qdot = 0 at q > 0 phase 2 pushes forward (qddot = (mgl - K2) q / I > 0) and
    # phase 1 pulls back: the first switch cannot be integrated, wherever it happens.
    gains = SwitchedGains(G700.K1, G700.D1, 0.9 * MODEL.mgl, G700.D2)
    run = simulate(MODEL, gains, qdot0=0.5, check_stability=False)
    assert run.status is SimStatus.SLIDING and "phase 2 pushes it back" in run.message
    t_stop = switched_linear_response(MODEL, gains, np.array([1.0]), qdot0=0.5).t_switch[0]
    assert run.t[-1] == pytest.approx(t_stop, abs=1e-8)  # the event, to integrator tolerance
    assert run.metrics.n_switches == 0 and math.isnan(run.metrics.cost)
    # the same refused switch within 10x the settling floor (100 atol = 1e-10) is at the
    # origin: |q| ~ 4e-10 at the stop of an impact of 3e-9 rad/s
    tiny = simulate(MODEL, gains, qdot0=3e-9, check_stability=False)
    assert tiny.status is SimStatus.COMPLETED and "settled: a switch at the origin" in tiny.message
    assert tiny.metrics.n_switches == 0 and math.isfinite(tiny.metrics.cost)


@pytest.mark.parametrize("qdot0", [1e-12, 1e-11])
def test_an_impact_below_the_integrator_resolution_settles_at_once(qdot0):
    run = simulate(MODEL, FAST_DECAY, qdot0=qdot0)
    # |x| < 100 atol from the start: nothing is integrated, no switch is counted, and the cost
    # is the tail x0ᵀ P x0 (a lower bound, J2 >= J1 = x0ᵀ P x0 with gamma = 0 < the true cost)
    assert run.status is SimStatus.COMPLETED and "settled" in run.message
    assert run.metrics.n_switches == 0
    x0 = np.array([0.0, qdot0])
    assert run.metrics.cost == run.metrics.cost_tail == pytest.approx(x0 @ LQR.P @ x0, rel=1e-12)
    exact = switched_linear_response(MODEL, FAST_DECAY, np.array([60.0]), qdot0=qdot0)
    assert run.metrics.cost <= lyapunov_cost(MODEL, FAST_DECAY, qdot0, exact.t_switch)


def test_event_switching_gives_the_expected_phases():
    run = simulate(MODEL, G700, qdot0=-0.9, horizon=10.0)
    keep = not_at_boundaries(run.t)
    moving_away = (np.sign(-0.9) * run.x[:, 1] > 0)[keep]
    # (14): phase 1 iff qdot0 * qdot > 0; exactly, away from the switching instants
    assert np.array_equal(run.phase[keep] == 1, moving_away)
    assert run.metrics.n_switches == 1  # out and back once within 10 s
    # at the switch the velocity is zero (event tolerance)
    assert abs(run.state_at(run.t_switch[0])[0, 1]) < 1e-9
    # torque jumps at the switch from K1 q to K2 q
    i = np.flatnonzero(run.t == run.t_switch[0])
    assert run.u[i[0]] / run.u[i[1]] == pytest.approx(G700.K1 / G700.K2, rel=1e-8)


def test_gap_is_zero_for_the_lqr_anchor_and_positive_when_detuned():
    ref = lqr_result(MODEL, 0.9)
    run = simulate(MODEL, LQR_GAINS, qdot0=0.9, reference=ref)
    # J* = x0ᵀ P x0 in closed form; the cost state is integrated at rtol 1e-10
    assert abs(run.metrics.gap) <= 1e-9 * ref.cost
    assert run.metrics.cost == pytest.approx(LQR.cost(0.9), rel=1e-9)
    detuned = simulate(MODEL, SwitchedGains(150.0, 20.0, 80.0, 30.0), qdot0=0.9, reference=ref)
    assert detuned.metrics.gap > 1e-3 * ref.cost  # clearly suboptimal


@settings(max_examples=15, deadline=None)
@given(
    k1=st.floats(60.0, 300.0),
    d1=st.floats(2.0, 60.0),
    k2=st.floats(60.0, 300.0),
    d2=st.floats(2.0, 60.0),
)
def test_gap_never_negative(k1, d1, k2, d2):
    ref = lqr_result(MODEL, 0.7)
    run = simulate(MODEL, SwitchedGains(k1, d1, k2, d2), qdot0=0.7, reference=ref, horizon=60.0)
    # no controller beats the optimum; slack for the integrator (1e-9 relative)
    assert run.metrics.gap >= -1e-9 * ref.cost


def test_settling_time_definition():
    t = np.linspace(0, 10, 100_001)
    q = 0.9 * t * np.exp(-t)  # peak 0.9/e at t = 1
    qd = 0.9 * (1 - t) * np.exp(-t)  # peak 0.9 at t = 0
    ts = _settling_time(t, q, qd)
    # the last exit of the 2 % bands, from the closed forms (brentq-free check on a fine grid)
    band_q = np.abs(q) > 0.02 * 0.9 / math.e
    band_qd = np.abs(qd) > 0.02 * 0.9
    assert ts == pytest.approx(t[np.flatnonzero(band_q | band_qd)[-1]], abs=2e-4)


# -- saturation and tipping --------------------------------------------------------------------
def test_unsaturated_lqr_tips_beyond_its_cop_limit():
    run = simulate(MODEL, LQR_GAINS, qdot0=0.9)
    # x_cop(0) = D qdot0 / mg > d1 since 0.9 > mg d1 / D = 0.742 rad/s (eq. 6, section II-A)
    assert run.metrics.max_x_cop == pytest.approx(LQR.D * 0.9 / MODEL.mg, rel=1e-12)
    assert run.metrics.cop_left_support and run.metrics.tipped
    sat = simulate(MODEL, LQR_GAINS, qdot0=0.9, saturate=True)
    assert sat.metrics.max_x_cop <= MODEL.d1 * (1 + 1e-12)  # clipped onto the toe
    assert not sat.metrics.tipped and sat.metrics.recovered


@pytest.mark.parametrize("direction", [1, -1])
def test_the_capture_bound_by_simulation_without_the_shortcut(direction):
    # The saturated LQR, integrated until |q| reaches q_fall (capture_exit=False): just inside
    # omega d/l it still recovers, just outside it falls, whatever the torque (section II-A).
    lo, hi = MODEL.capture_bounds()
    bound = hi if direction == 1 else lo
    loop = ClosedLoop(MODEL, LQR_GAINS, saturate=True, capture_exit=False)
    inside, outside = loop.simulate(0.99 * bound), loop.simulate(1.01 * bound)
    assert inside.metrics.recovered, inside.message
    assert outside.status is SimStatus.FELL and "q_fall" in outside.message
    assert outside.metrics.max_x_cop <= MODEL.d1 * (1 + 1e-12)  # saturated: on the foot
    assert math.isinf(outside.metrics.cost) and outside.metrics.tipped
    # the shortcut stops the same run at t = 0 with the same verdict
    short = ClosedLoop(MODEL, LQR_GAINS, saturate=True).simulate(1.01 * bound)
    assert short.status is SimStatus.FELL and short.t[-1] == 0.0
    assert ClosedLoop(MODEL, LQR_GAINS, saturate=True).simulate(0.99 * bound).metrics.recovered


def test_the_nonlinear_plant_falls_at_q_fall():
    nl = simulate(MODEL, LQR_GAINS, qdot0=3.0, saturate=True, nonlinear=True)
    assert nl.status is SimStatus.FELL and "q_fall" in nl.message
    assert abs(nl.x[-1, 0]) == pytest.approx(0.5, abs=1e-9)  # located by the event


def test_regulator_keeps_the_cop_inside_at_0_9():
    run = simulate(MODEL, G700, qdot0=0.9, gamma=700.0)
    m = run.metrics
    assert not m.tipped and m.recovered
    assert m.peak_power < 0.5 * simulate(MODEL, LQR_GAINS, qdot0=0.9).metrics.peak_power


# -- impacts as pulses, noise, delay, nonlinearity ---------------------------------------------
def test_short_pulse_equals_initial_velocity():
    qdot0 = 0.6
    dur = 1e-3
    pulse = Pulse(force=MODEL.qdot0_to_impulse(qdot0) / dur, duration=dur)
    a = simulate(MODEL, G700, pulse=pulse).metrics
    b = simulate(MODEL, G700, qdot0=qdot0).metrics
    # a pulse of length dur differs from the impulse by O(omega dur) ~ 0.5 %
    assert a.max_x_com == pytest.approx(b.max_x_com, rel=1e-2)
    assert a.settling_time == pytest.approx(b.settling_time, rel=1e-2)
    assert a.n_switches == b.n_switches


def test_pulse_from_rest_starts_in_phase_one():
    run = simulate(MODEL, G700, pulse=Pulse(force=-200.0, duration=0.05), horizon=5.0)
    assert run.phase[0] == 1  # the push defines the direction (qdot0 = 0 at t = 0)
    assert run.x[np.argmax(np.abs(run.x[:, 1])), 1] < 0
    assert run.metrics.n_switches == 1


@pytest.mark.slow
def test_noise_is_seeded_and_switches_near_zero_velocity():
    loop = ClosedLoop(MODEL, G700, noise=0.02, noise_rate=200.0, horizon=3.0)
    a, b = loop.simulate(0.9, seed=7), loop.simulate(0.9, seed=7)
    c = loop.simulate(0.9, seed=8)
    np.testing.assert_array_equal(a.x, b.x)  # same seed, same run, bit for bit
    assert not np.array_equal(a.x, c.x)
    assert a.metrics.n_switches > 1  # noise makes it chatter around qdot = 0
    # every change of phase is counted, whether found by the event or by a new noise sample
    assert a.metrics.n_switches == np.count_nonzero(np.diff(a.phase.astype(int)))
    assert a.metrics.n_switches == len(a.t_switch)
    # switching is decided on the measured velocity: phase 1 iff qdot0 * qdot_measured > 0
    # (samples within 1e-9 of zero are the switching instants themselves)
    clear = np.abs(a.qdot_measured) > 1e-9
    assert np.all((a.phase[clear] == 1) == (a.qdot_measured[clear] > 0))


def test_noise_chattering_hits_max_switches():
    loop = ClosedLoop(MODEL, G700, noise=0.02, noise_rate=1000.0, horizon=3.0, max_switches=5)
    run = loop.simulate(0.9, seed=3)
    assert run.status is SimStatus.MAX_SWITCHES and run.metrics.n_switches == 6
    # a truncated run has no cost, no settling, and has not recovered
    assert math.isnan(run.metrics.cost) and not run.metrics.settled
    assert not run.metrics.recovered


@pytest.mark.slow
def test_delay_waits_for_the_measurement():
    run = simulate(MODEL, G700, qdot0=0.9, delay=0.02, horizon=10.0)
    early = run.t < 0.02
    assert np.all(run.u[early] == 0.0)  # the controller still sees the robot at rest
    ref = simulate(MODEL, G700, qdot0=0.9, horizon=10.0)
    # 20 ms without torque lets the pendulum run further (+12 % here): more, but not wildly
    assert ref.metrics.max_x_com < run.metrics.max_x_com < 1.25 * ref.metrics.max_x_com
    assert run.metrics.recovered


def test_nonlinear_plant_is_close_for_small_impacts():
    lin = simulate(MODEL, G700, qdot0=0.1).metrics
    nl = simulate(MODEL, G700, qdot0=0.1, nonlinear=True).metrics
    # q stays below 0.005 rad: sin q = q (1 - q²/6) differs by < 1e-5 relative
    assert nl.max_x_com == pytest.approx(lin.max_x_com, rel=1e-3)


# -- largest recoverable impact ----------------------------------------------------------------
def test_lqr_recovery_matches_the_closed_form():
    v = largest_recoverable_impact(MODEL, LQR_GAINS, tol=1e-4)
    # peak torque of the LQR is D qdot0 at t = 0: qdot0_max = mg d1 / D (section II-A)
    assert v == pytest.approx(LQR.max_qdot0, abs=1e-4)


#: gain sets of (14): the LQR, the paper's γ = 700 row, and a poorly damped phase 2
_RECOVERY_GAINS = [LQR_GAINS, G700, SwitchedGains(115.0, 10.0, 60.0, 1.0)]


@pytest.mark.parametrize("gains", _RECOVERY_GAINS, ids=["lqr", "paper700", "light"])
@pytest.mark.parametrize("direction", [1, -1])
def test_the_scaled_verdict_is_the_simulated_one(gains, direction):
    """The homogeneous loop's verdict from one run, against a simulation at each impact."""
    from fitting._recovery import _homogeneous, _scaled_verdict

    loop = ClosedLoop(MODEL, gains, method="exact")
    assert _homogeneous(loop)
    v0 = 1.0
    scaled = _scaled_verdict(loop, direction, v0)
    assert scaled is not None
    # the threshold of the scaled verdict, found by bisection on it to 1e-9 rad/s
    lo, hi = 0.0, 4.0
    while hi - lo > 1e-9:
        lo, hi = ((lo + hi) / 2, hi) if scaled((lo + hi) / 2) else (lo, (lo + hi) / 2)
    # on both sides of it, away by more than the rounding of the simulated peaks (~1e-12)
    for f in (0.3, 0.9, 0.999, 1.001, 1.1, 3.0):
        v = f * lo
        assert scaled(v) == loop.simulate(direction * v).metrics.recovered, (f, v)


@pytest.mark.parametrize("gains", _RECOVERY_GAINS, ids=["lqr", "paper700", "light"])
def test_recovery_is_the_bisection_of_simulated_runs(monkeypatch, gains):
    """With or without the scaled verdict, the bisection ends on the same bracket."""
    import fitting._recovery as R

    homogeneous = R._homogeneous
    assert homogeneous(ClosedLoop(MODEL, gains))
    assert not homogeneous(ClosedLoop(MODEL, gains, saturate=True))
    assert not homogeneous(ClosedLoop(MODEL, gains, noise=0.01))
    assert not homogeneous(ClosedLoop(MODEL, gains, hysteresis=0.05))  # a band in rad/s
    assert homogeneous(ClosedLoop(MODEL, gains, dwell=0.05))  # a time: it scales
    fast = [R.largest_recoverable_impact(MODEL, gains, direction=d, method="exact")
            for d in (1, -1)]  # fmt: skip
    monkeypatch.setattr(R, "_homogeneous", lambda loop: False)
    plain = [R.largest_recoverable_impact(MODEL, gains, direction=d, method="exact")
             for d in (1, -1)]  # fmt: skip
    assert fast == plain


def test_a_wrong_scaled_verdict_is_caught_by_the_simulated_bracket(monkeypatch):
    import fitting._recovery as R

    plain = R.largest_recoverable_impact(MODEL, G700, method="exact")
    for wrong in (lambda v: True, lambda v: False, lambda v: v < 0.3):
        monkeypatch.setattr(R, "_scaled_verdict", lambda loop, d, v0, w=wrong: w)
        assert R.largest_recoverable_impact(MODEL, G700, method="exact") == plain


def test_recovery_scales_linearly_without_saturation():
    unit = simulate(MODEL, G700, qdot0=1.0).metrics
    expected = 1.0 / (unit.max_x_cop / MODEL.d1)
    # the switched linear loop is homogeneous: x_cop scales with qdot0 (bisection tol 1e-4)
    assert largest_recoverable_impact(MODEL, G700, tol=1e-4) == pytest.approx(expected, abs=2e-4)


@pytest.mark.slow
def test_recovery_table():
    table = recoverable_impact_table(MODEL, {"LQR": LQR_GAINS, "700": G700}, tol=2e-3)
    lqr, reg, open_loop = table.rows
    lo, hi = MODEL.capture_bounds()
    assert (open_loop.forward, open_loop.backward) == (hi, lo)
    # the regulator's lower damping takes larger impacts before x_cop leaves the foot
    assert reg.forward > 1.3 * lqr.forward and reg.backward < 1.3 * lqr.backward
    # the unsaturated limits are where x_cop first leaves the foot: the largest of them is
    # recovered, and 1 % more tips (linear loop: x_cop scales with the impact)
    for r, g in ((lqr, LQR_GAINS), (reg, G700)):
        for v in (r.forward, r.backward):
            assert simulate(MODEL, g, qdot0=v).metrics.recovered
            assert simulate(MODEL, g, qdot0=1.01 * v).metrics.tipped
    assert "capture" in table.format()


@pytest.mark.parametrize("direction", [1, -1])
def test_saturated_recovery_does_not_depend_on_the_capture_shortcut(direction):
    lo, hi = MODEL.capture_bounds()
    found = {}
    for name, g in (("LQR", LQR_GAINS), ("700", G700)):
        with_shortcut = largest_recoverable_impact(
            MODEL, g, direction=direction, saturate=True, tol=1e-3
        )
        found[name] = largest_recoverable_impact(
            MODEL, g, direction=direction, saturate=True, tol=1e-3, capture_exit=False
        )
        # the shortcut only stops runs that fall anyway: the same bisection verdicts
        assert with_shortcut == found[name]
    # the saturated LQR recovers the whole capture interval (bisection tolerance 1e-3) ...
    assert found["LQR"] == pytest.approx(hi if direction == 1 else -lo, abs=1e-3)
    # ... and it is a property of the controller: the regulator of gamma = 700 recovers less
    assert found["700"] < found["LQR"] - 1e-3


# -- bad input ---------------------------------------------------------------------------------
def test_bad_inputs():
    with pytest.raises(ValueError, match=r"K1 = 10 .*need K1 > mgl"):
        simulate(MODEL, SwitchedGains(10.0, 9.9, 58.0, 5.9), qdot0=0.9)
    with pytest.raises(ValueError, match="D2"):
        ClosedLoop(MODEL, SwitchedGains(110.0, 9.9, 58.0, -1.0))
    with pytest.raises(ValueError, match="no impact"):
        simulate(MODEL, G700)
    with pytest.raises(ValueError, match="noise must be >= 0"):
        simulate(MODEL, G700, qdot0=0.9, noise=-0.1)
    with pytest.raises(ValueError, match="horizon must be > 0"):
        ClosedLoop(MODEL, G700, horizon=0.0)
    with pytest.raises(ValueError, match="duration must be > 0"):
        Pulse(force=10.0, duration=0.0)
    with pytest.raises(ValueError, match="K1 must be finite"):
        SwitchedGains(math.nan, 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="gamma = 0 here, 700 in the reference"):
        simulate(
            MODEL,
            G700,
            qdot0=0.9,
            reference=lqr_result(MODEL, 0.9).__class__(
                **{**lqr_result(MODEL, 0.9).__dict__, "problem": J2Problem(gamma=700.0, qdot0=0.9)}
            ),
        )
    bad = empty_result(J2Problem(gamma=0.0, qdot0=0.9), SolveStatus.SOLVER_FAILED, "x")
    with pytest.raises(ValueError, match="no optimal trajectory"):
        simulate(MODEL, G700, qdot0=0.9, reference=bad)
    with pytest.raises(ValueError, match="direction must be 1"):
        largest_recoverable_impact(MODEL, G700, direction=0)
    with pytest.raises(TypeError):
        simulate(MODEL, G700, qdot0=0.9, saturation=True)  # unknown option
