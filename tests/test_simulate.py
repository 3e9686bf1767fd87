"""Closed-loop simulation of (14): anchors, events, saturation, noise, delay, recovery."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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
    k1=st.floats(60.0, 300.0), d1=st.floats(2.0, 60.0),
    k2=st.floats(60.0, 300.0), d2=st.floats(2.0, 60.0),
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


def test_beyond_the_capture_bound_it_falls():
    hi = MODEL.capture_bounds()[1]
    run = simulate(MODEL, LQR_GAINS, qdot0=1.02 * hi, saturate=True)
    assert run.status is SimStatus.FELL and run.metrics.tipped
    assert math.isinf(run.metrics.cost)
    nl = simulate(MODEL, LQR_GAINS, qdot0=3.0, saturate=True, nonlinear=True)
    assert nl.status is SimStatus.FELL and "q_fall" in nl.message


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


def test_recovery_scales_linearly_without_saturation():
    unit = simulate(MODEL, G700, qdot0=1.0).metrics
    expected = 1.0 / (unit.max_x_cop / MODEL.d1)
    # the switched linear loop is homogeneous: x_cop scales with qdot0 (bisection tol 1e-4)
    assert largest_recoverable_impact(MODEL, G700, tol=1e-4) == pytest.approx(expected, abs=2e-4)


def test_recovery_table():
    table = recoverable_impact_table(MODEL, {"LQR": LQR_GAINS, "700": G700}, tol=2e-3)
    lqr, reg, open_loop = table.rows
    lo, hi = MODEL.capture_bounds()
    assert (open_loop.forward, open_loop.backward) == (hi, lo)
    # the regulator's lower damping takes larger impacts before x_cop leaves the foot
    assert reg.forward > 1.3 * lqr.forward and reg.backward < 1.3 * lqr.backward
    for r in (lqr, reg):  # no controller beats the capture bound (linear plant)
        assert r.forward_saturated <= hi and r.backward_saturated >= lo
    assert "capture" in table.format()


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
        simulate(MODEL, G700, qdot0=0.9, reference=lqr_result(MODEL, 0.9).__class__(
            **{**lqr_result(MODEL, 0.9).__dict__,
               "problem": J2Problem(gamma=700.0, qdot0=0.9)}))
    bad = empty_result(J2Problem(gamma=0.0, qdot0=0.9), SolveStatus.SOLVER_FAILED, "x")
    with pytest.raises(ValueError, match="no optimal trajectory"):
        simulate(MODEL, G700, qdot0=0.9, reference=bad)
    with pytest.raises(ValueError, match="direction must be 1"):
        largest_recoverable_impact(MODEL, G700, direction=0)
    with pytest.raises(TypeError):
        simulate(MODEL, G700, qdot0=0.9, saturation=True)  # unknown option
