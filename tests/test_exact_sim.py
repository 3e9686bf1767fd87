"""The closed-form integration of the linearised loop (``ClosedLoop(method="exact")``)."""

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
    recoverable_impact_table,
    simulate,
    switched_linear_response,
)
from fitting._exact import integrate_segment
from ocp.model import PendulumModel

MODEL = PendulumModel()
LQR = MODEL.lqr()
LQR_GAINS = SwitchedGains.from_lqr(MODEL)
G700 = PAPER_TABLE_II[700]
G100 = PAPER_TABLE_II[100]


# -- anchors: closed forms that share nothing with fitting._exact ---------------------------------
@pytest.mark.parametrize("qdot0", [0.9, -0.4])
def test_lqr_loop_costs_x0_P_x0_and_switches_at_the_critical_time(qdot0):
    run = simulate(MODEL, LQR_GAINS, qdot0=qdot0, horizon=10.0, method="exact")
    # J2 at gamma = 0 is J1, whose optimum is x0ᵀ P x0 (6); Gauss-Legendre errs by ~1e-14
    # relative, the tail x(T)ᵀ P x(T) is the exact rest: 1e-12 leaves room for rounding
    assert run.metrics.cost == pytest.approx(LQR.cost(qdot0), rel=1e-12)
    # critically damped (delta = 0): qdot crosses zero at t = sqrt(I / (K - mgl)); Brent's
    # method locates it to a few ulps of t
    assert run.t_switch == pytest.approx([math.sqrt(MODEL.I / (LQR.K - MODEL.mgl))], abs=1e-13)
    # (the last sample holds the settled state to the horizon)
    t = run.t[:-1]
    x, u = LQR.trajectory(t, qdot0)
    # the same exponential in two closed forms: rounding of size-1 numbers
    np.testing.assert_allclose(run.x[:-1], x, rtol=0, atol=1e-13)
    np.testing.assert_allclose(run.u[:-1], u, rtol=0, atol=1e-11)


def test_switched_loop_matches_the_independent_closed_form():
    run = simulate(MODEL, G700, qdot0=0.9, horizon=10.0, method="exact")
    ref = switched_linear_response(MODEL, G700, run.t, qdot0=0.9)
    # two closed forms of the same flow, roots by Brent vs atanh/atan2: 1e-12 s
    np.testing.assert_allclose(run.t_switch, ref.t_switch[: run.t_switch.size], atol=1e-12)
    # away from the switching instants (where the sample's phase is a matter of convention)
    far = np.min(np.abs(run.t[:, None] - ref.t_switch[None, :]), axis=1) > 1e-9
    np.testing.assert_allclose(run.x[far], ref.x[far], rtol=0, atol=1e-12)


# -- against DOP853 ---------------------------------------------------------------------------
SCENARIOS = {
    "switched": (G700, {"qdot0": 0.9, "gamma": 700.0, "horizon": 10.0}),
    "backward, q0 and delta": (G100, {"qdot0": -0.3, "q0": 0.05, "gamma": 100.0, "delta": 0.5}),
    "saturated, recovers": (G700, {"qdot0": 1.44, "saturate": True, "gamma": 300.0}),
    "saturated, leaves capture": (G700, {"qdot0": 1.47, "saturate": True}),
    "saturated, falls": (G700, {"qdot0": 1.47, "saturate": True, "capture_exit": False}),
    "noise": (G700, {"qdot0": 0.9, "gamma": 700.0, "horizon": 3.0, "noise": 0.01,
                     "noise_rate": 200.0}),
    "noise, hysteresis": (G700, {"qdot0": 0.9, "horizon": 3.0, "noise": 0.01,
                                 "noise_rate": 200.0, "hysteresis": 0.01}),
    "noise, dwell": (G700, {"qdot0": 0.9, "horizon": 3.0, "noise": 0.01, "noise_rate": 200.0,
                            "dwell": 0.058}),
    "pulse from rest": (G100, {"pulse": Pulse(-30.0, 0.15, 0.05), "saturate": True,
                               "gamma": 100.0}),
}  # fmt: skip


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_exact_equals_a_tight_dop853(name):
    gains, kw = SCENARIOS[name]
    ref = simulate(MODEL, gains, rtol=1e-13, atol=1e-15, **kw)
    run = simulate(MODEL, gains, method="exact", **kw)
    assert run.status is ref.status
    assert run.metrics.n_switches == ref.metrics.n_switches
    assert run.metrics.recovered == ref.metrics.recovered
    # DOP853 at rtol 1e-13 locates its events to ~1e-12 s; over a saturation kink, which it
    # steps across, to ~1e-10 s. A late switch of a decayed state is ill-conditioned (time
    # error ~ state error / |qddot|, 1e-7 s at 20 s in the saturated scenario): 1e-6 s
    np.testing.assert_allclose(run.t_switch[:1], ref.t_switch[:1], rtol=0, atol=1e-10)
    np.testing.assert_allclose(run.t_switch, ref.t_switch, rtol=0, atol=1e-6)
    assert run.t[-1] == pytest.approx(ref.t[-1], abs=1e-9)
    if math.isfinite(ref.metrics.cost):
        # both accurate far below this: DOP853's rtol 1e-13 per step, summed over the run
        assert run.metrics.cost == pytest.approx(ref.metrics.cost, rel=1e-10)
    else:
        assert run.metrics.cost == ref.metrics.cost or (
            math.isnan(run.metrics.cost) and math.isnan(ref.metrics.cost)
        )
    assert run.metrics.peak_torque == pytest.approx(ref.metrics.peak_torque, rel=1e-10)
    if math.isfinite(ref.metrics.settling_time):
        # interpolated between the same 1 kHz output samples
        assert run.metrics.settling_time == pytest.approx(ref.metrics.settling_time, abs=1e-9)
    # the dense output agrees within the run, not only at its samples
    t = np.linspace(0.0, run.t[-1], 97)
    np.testing.assert_allclose(run.state_at(t), ref.state_at(t), rtol=0, atol=1e-9)


def test_exact_is_more_accurate_than_the_default_dop853_across_saturation():
    gains, kw = SCENARIOS["saturated, recovers"]
    tight = simulate(MODEL, gains, rtol=1e-13, atol=1e-15, **kw).metrics.cost
    default = simulate(MODEL, gains, **kw).metrics.cost
    exact = simulate(MODEL, gains, method="exact", **kw).metrics.cost
    # the default rtol 1e-10 steps over the kink of the clipped torque
    assert abs(exact - tight) < abs(default - tight)


@settings(max_examples=12, deadline=None)
@given(
    k1=st.floats(60.0, 300.0),
    d1=st.floats(2.0, 60.0),
    k2=st.floats(60.0, 300.0),
    d2=st.floats(2.0, 60.0),
    qdot0=st.floats(-1.2, 1.2).filter(lambda v: abs(v) > 0.05),
    saturate=st.booleans(),
)
def test_exact_matches_dop853_for_any_stabilising_gains(k1, d1, k2, d2, qdot0, saturate):
    gains = SwitchedGains(k1, d1, k2, d2)
    kw = dict(qdot0=qdot0, saturate=saturate, gamma=300.0, horizon=30.0)
    ref = simulate(MODEL, gains, **kw)
    run = simulate(MODEL, gains, method="exact", **kw)
    assert run.status is ref.status
    assert run.metrics.n_switches == ref.metrics.n_switches
    assert run.metrics.tipped == ref.metrics.tipped
    if math.isfinite(ref.metrics.cost):
        # the default DOP853 (rtol 1e-10), over a saturation kink a few 1e-9
        assert run.metrics.cost == pytest.approx(ref.metrics.cost, rel=1e-7)


def test_recovery_table_is_the_same_with_either_method():
    controllers = {"LQR": LQR_GAINS, "700": G700}
    a = recoverable_impact_table(MODEL, controllers, tol=1e-3)
    b = recoverable_impact_table(MODEL, controllers, tol=1e-3, method="exact")
    # the bisection visits the same impacts and decides each the same way: equal bits
    assert a.rows == b.rows


# -- where the closed form does not apply ---------------------------------------------------------
def test_a_singular_phase_is_integrated_by_dop853():
    # K1 = m g l: phase 1 has no equilibrium (det A = 0) and no closed-form affine flow
    gains = SwitchedGains(MODEL.mgl, 20.0, 120.0, 15.0)
    assert (
        integrate_segment(
            MODEL, MODEL.mgl, 20.0, n_val=0.0, force=0.0, saturate=False, gamma=0.0,
            delta=0.0, t0=0.0, t_end=1.0, z0=np.array([0.0, 0.5, 0.0]), events=[],
        )
        is None
    )  # fmt: skip
    kw = dict(qdot0=0.5, check_stability=False, horizon=5.0)
    ref = simulate(MODEL, gains, **kw)
    run = simulate(MODEL, gains, method="exact", **kw)
    assert run.status is ref.status is SimStatus.COMPLETED
    # phase 1 by the same DOP853, phase 2 in closed form
    assert run.metrics.cost == pytest.approx(ref.metrics.cost, rel=1e-8)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"method": "rk4"}, "method must be one of"),
        ({"method": "exact", "nonlinear": True}, "method 'exact' needs the linearised plant"),
        ({"method": "exact", "delay": 0.01}, "method 'exact' needs the linearised plant"),
    ],
)
def test_bad_method(options, match):
    with pytest.raises(ValueError, match=match):
        ClosedLoop(MODEL, G700, **options)
