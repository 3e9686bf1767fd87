"""sim.validate against the pendulum model, the series elastic ankle against its commands."""

from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest

import sim
from fitting import PAPER_TABLE_II, ClosedLoop, Pulse, Regulator, SwitchedGains
from fitting.testing import lqr_result

pytest.importorskip("mujoco")

SPEC = sim.RobotSpec.from_model()
MODEL = SPEC.model
G700 = PAPER_TABLE_II[700]
SMALL = 2.0  # N·s: qdot0 = 0.24 rad/s, a quarter of the paper's impact, far from the foot edges


def _controller(name: str):
    return sim.LQRController(MODEL) if name == "lqr" else sim.RegulatorController(G700)


def _gains(name: str) -> SwitchedGains:
    return SwitchedGains.from_lqr(MODEL) if name == "lqr" else G700


@pytest.fixture(scope="module")
def runs():
    """One small-impact run per (controller, ankle), shared by the tests below."""
    out = {}
    for name in ("lqr", "regulator"):
        for elastic in (False, True):
            out[name, elastic] = sim.validate(
                _controller(name), impulse=SMALL, elastic=elastic, duration=3.0
            )
    return out


# -- agreement with the pendulum ---------------------------------------------------------------
@pytest.mark.parametrize("elastic", [False, True], ids=["rigid", "elastic"])
@pytest.mark.parametrize("name", ["lqr", "regulator"])
def test_small_impact_follows_the_pendulum(runs, name, elastic):
    """The ankle angle follows fitting's pendulum under the same law and the same pulse.

    Tolerance: twice the sum of the first-order effects the pendulum leaves out, each estimated
    from the run itself: the rotor's armature adds J/I to the inertia; the 1 kHz zero-order hold
    (half a period) and, elastic, the torque loop's lag delay the torque, which shifts q by at
    most lag * max|qdot|; the foot's tilt on the soft contact adds to the pitch that gravity
    sees but the ankle encoder does not. Twice, because the delays act through the feedback and
    not as a pure time shift.
    """
    res = runs[name, elastic]
    assert res.survived and not res.diverged
    S = res.series
    pend = ClosedLoop(MODEL, _gains(name), nonlinear=True, horizon=3.0).simulate(
        0.0, pulse=Pulse(SMALL / SPEC.pulse_duration, SPEC.pulse_duration)
    )
    q_pend = pend.state_at(S["t"])[:, 0]
    peak = np.abs(q_pend).max()
    dev = np.abs(S["q"] - q_pend).max() / peak
    lag = 0.5 * SPEC.control_dt + (
        sim.torque_loop_gains(SPEC).lag - 0.5 * SPEC.control_dt if elastic else 0.0
    )
    estimate = (
        SPEC.rotor_inertia / MODEL.I
        + lag * np.abs(S["qdot"]).max() / peak
        + np.abs(S["foot_angle"] - S["foot_angle"][0]).max() / peak
    )
    assert dev < 2 * estimate, f"max |q - q_pendulum| = {dev:.3%} of the peak"
    # and the comparison discriminates: the two laws differ by far more than the tolerance
    other = ClosedLoop(
        MODEL, _gains("regulator" if name == "lqr" else "lqr"), nonlinear=True, horizon=3.0
    ).simulate(0.0, pulse=Pulse(SMALL / SPEC.pulse_duration, SPEC.pulse_duration))
    assert np.abs(S["q"] - other.state_at(S["t"])[:, 0]).max() / peak > 10 * estimate


def test_equivalent_qdot0_is_the_pendulum_s(runs):
    assert runs["lqr", True].equivalent_qdot0 == MODEL.impulse_to_qdot0(SMALL)
    # 4 N·s is about 0.48 rad/s
    assert MODEL.impulse_to_qdot0(4.0) == pytest.approx(0.4753, abs=1e-4)


def test_lqr_settles_like_the_pendulum(runs):
    """Settling (2 % band of the peaks) agrees with the pendulum's to the 1 kHz sampling."""
    pend = ClosedLoop(MODEL, _gains("lqr"), nonlinear=True, horizon=3.0).simulate(
        0.0, pulse=Pulse(SMALL / SPEC.pulse_duration, SPEC.pulse_duration)
    )
    for elastic in (False, True):
        res = runs["lqr", elastic]
        assert res.reason == "settled"
        # the 2 % crossing moves by the deviation above (~1 % of the peak) over a slope of ~2 % per
        # 0.1 s at the end of an LQR decay: 0.05 s
        assert res.settling_time == pytest.approx(pend.metrics.settling_time, abs=0.05)


# -- the elastic ankle realises the commanded compliance ---------------------------------------
@pytest.mark.parametrize("name", ["lqr", "regulator"])
def test_elastic_link_stiffness_and_damping_match_the_command(runs, name):
    """Least squares of tau_link on (q, qdot), per phase, away from the switches.

    A torque lag L (sim.TorqueLoopGains.lag, 2.2 ms) turns K q + D qdot into
    K q + D qdot - L (K qdot + D qddot) with qddot = ((mgl - K) q - D qdot) / I, i.e.
    K_eff = K + L D (K - mgl)/I and D_eff = D - L K + L D²/I. The identified gains must match
    that prediction within 1 % (the terms of second order in L, and the conditioning of a fit
    over one decaying transient, whose q and qdot are correlated) and the command within 3 %
    (the error the elastic ankle makes, reported).
    """
    S = runs[name, True].series
    L = sim.torque_loop_gains(SPEC).lag
    sw = S["t"][np.flatnonzero(np.diff(S["phase"]) != 0) + 1]
    quiet = S["t"] > 0.05  # the pulse and the loop's response to it
    for ts in sw:  # the 40 Hz loop settles a torque step in ~7 time constants of 4 ms
        quiet &= ~((S["t"] >= ts - SPEC.control_dt) & (S["t"] < ts + 0.03))
    for phase in (1, 2) if name == "regulator" else (1,):
        sel = quiet & (S["phase"] == phase)
        assert sel.sum() > 200
        A = np.c_[S["q"][sel], S["qdot"][sel]]
        (K_eff, D_eff), *_ = np.linalg.lstsq(A, S["tau_link"][sel], rcond=None)
        K, D = _gains(name).phase_gains(phase)
        K_pred = K + L * D * (K - MODEL.mgl) / MODEL.I
        D_pred = D - L * K + L * D * D / MODEL.I
        assert K_eff == pytest.approx(K_pred, rel=0.01)
        assert D_eff == pytest.approx(D_pred, rel=0.01)
        assert K_eff == pytest.approx(K, rel=0.03)
        assert D_eff == pytest.approx(D, rel=0.03)


def test_rigid_link_torque_is_the_command(runs):
    S = runs["regulator", False].series
    np.testing.assert_array_equal(S["tau_link"], S["tau_cmd"])
    np.testing.assert_array_equal(S["tau_motor"], S["tau_cmd"])


@pytest.mark.slow
def test_stiff_series_spring_approaches_the_rigid_ankle():
    """K_p -> 1e5: the elastic run converges to the rigid one.

    What is left is the difference of torque lags (the stiff loop's (D_p + kd)/K_p = 0.1 ms)
    times max|qdot|; tolerance twice that first-order estimate. The 1e5 spring against the
    light foot rings at ~1e4 rad/s: it needs a 0.1 ms step (sim.check_elastic_timestep).
    """
    devs = {}
    for K_p, step in ((400.0, SPEC.timestep), (1e5, 1e-4)):
        spec = SPEC.with_(K_p=K_p, timestep=step)
        el = sim.validate("lqr", impulse=SMALL, elastic=True, spec=spec, duration=1.5)
        ri = sim.validate("lqr", impulse=SMALL, elastic=False, spec=spec, duration=1.5)
        peak = np.abs(ri.series["q"]).max()
        devs[K_p] = np.abs(el.series["q"] - ri.series["q"]).max() / peak
        extra_lag = sim.torque_loop_gains(spec).lag - 0.5 * spec.control_dt
        estimate = extra_lag * np.abs(ri.series["qdot"]).max() / peak
        assert devs[K_p] < 2 * estimate
    assert devs[1e5] < devs[400.0] / 5


# -- falls ------------------------------------------------------------------------------------
@pytest.mark.parametrize("elastic", [False, True], ids=["rigid", "elastic"])
@pytest.mark.parametrize("impulse", [15.0, -8.0])
def test_large_impact_tips_the_robot(impulse, elastic):
    """Beyond the capture bound (forward 12 N·s, backward 4.9 N·s) the foot tips: fallen."""
    lo, hi = MODEL.capture_bounds()
    qdot0 = MODEL.impulse_to_qdot0(impulse)
    assert not lo < qdot0 < hi
    res = sim.validate("lqr", impulse=impulse, elastic=elastic, saturate=True, duration=3.0)
    assert not res.survived and not res.diverged
    assert res.reason.startswith("fell:")
    assert math.isfinite(res.fall_time) and res.fall_time < 3.0
    assert res.series["t"][-1] < res.fall_time
    # the CoP ran to the edge the robot tips over
    edge = MODEL.d1 if impulse > 0 else -MODEL.d2
    cop = res.series["cop"]
    extreme = np.nanmax(cop) if impulse > 0 else np.nanmin(cop)
    assert extreme == pytest.approx(edge, abs=0.005)  # the contact sits at the sole's corner


def test_saturation_keeps_the_command_on_the_foot():
    # 10 N·s: qdot0 = 1.19 rad/s, inside the capture bound, but D qdot0 > m g d1
    res = sim.validate("lqr", impulse=10.0, elastic=False, saturate=True, duration=2.0)
    tc = res.series["tau_cmd"]
    assert tc.max() <= MODEL.u_max and tc.min() >= MODEL.u_min
    assert tc.max() == MODEL.u_max


# -- contact CoP --------------------------------------------------------------------------------
@pytest.mark.parametrize("elastic", [False, True], ids=["rigid", "elastic"])
def test_contact_cop_obeys_the_foot_moment_balance(runs, elastic):
    """CoP from the contact forces against the foot's moment balance about the ankle.

    x_cop = (u - h m l qddot + m_f g x_f) / ((m + m_f) g): the ankle torque, the horizontal
    ankle force at height h, the foot's weight ahead of the ankle. Left out: the vertical CoM
    acceleration (<= l qdot²/g = 0.2 % of the load here) and the foot's inertia; 0.5 mm.
    The simple x_cop = u/(m g) of eq. (2) misses by more (reported).
    """
    S = runs["lqr", elastic].series
    sel = S["t"] > 0.1  # after the pulse and the loop's transient
    qdd = np.gradient(S["qdot"], SPEC.control_dt)
    x_f = 0.5 * (MODEL.d1 - MODEL.d2)
    N = (MODEL.m + SPEC.foot_mass) * MODEL.g
    pred = (
        S["tau_link"] - SPEC.ankle_height * MODEL.m * MODEL.l * qdd + SPEC.foot_mass * MODEL.g * x_f
    ) / N
    err = np.abs(S["cop"] - pred)[sel].max()
    simple = np.abs(S["cop"] - S["tau_link"] / MODEL.mg)[sel].max()
    assert err < 5e-4
    assert simple > err


# -- switches: noise and delay ------------------------------------------------------------------
def test_noise_multiplies_switches():
    quiet = sim.validate(sim.RegulatorController(G700), impulse=4.0, elastic=False, duration=3.0)
    noisy = sim.validate(
        sim.RegulatorController(G700), impulse=4.0, elastic=False, duration=3.0, noise=0.02, seed=1
    )
    assert noisy.survived
    # once |qdot| is below the noise, every sample has a random sign: hundreds of switches
    assert noisy.switches > quiet.switches + 100
    lqr = sim.validate("lqr", impulse=4.0, elastic=False, duration=1.0, noise=0.02)
    assert lqr.switches == 0


def test_delay_postpones_the_switch_by_the_delay():
    """The switch is decided on the delayed measurement: it comes `delay` after the true
    velocity's zero crossing, to the sample."""
    delay = 0.02
    res = sim.validate(
        sim.RegulatorController(G700), impulse=4.0, elastic=False, duration=1.0, delay=delay
    )
    S = res.series
    k_cross = int(np.flatnonzero(S["qdot"] < 0)[0])
    k_switch = int(np.flatnonzero(S["phase"] == 2)[0])
    assert k_switch - k_cross == round(delay * SPEC.control_rate)
    np.testing.assert_array_equal(S["qdot_meas"][20:], S["qdot"][:-20])
    assert np.all(S["qdot_meas"][:20] == 0.0)  # at rest before the impact reached the sensor


class _SignRule:
    """The paper's switch written out on its own: phase 1 while s qdot > 0, phase 2 while
    s qdot < 0, an exact zero keeps the phase; the reference the Regulator must reproduce."""

    name = "sign-rule"

    def __init__(self, gains: SwitchedGains) -> None:
        self.g = gains

    def reset(self, direction: float) -> None:
        self.s = 1.0 if direction >= 0 else -1.0
        self.phase, self.switches = 1, 0

    def torque(self, t: float, q: float, qdot: float) -> float:
        y = self.s * qdot
        ph = 1 if y > 0.0 else (2 if y < 0.0 else self.phase)
        if ph != self.phase:
            self.phase, self.switches = ph, self.switches + 1
        K, D = self.g.phase_gains(ph)
        return K * q + D * qdot


@pytest.mark.parametrize(
    ("impulse", "noise", "delay"),
    [(4.0, 0.0, 0.0), (-3.0, 0.02, 0.0), (4.0, 0.01, 0.015)],
    ids=["quiet", "noisy-backward", "noisy-delayed"],
)
def test_regulator_is_the_sign_rule(impulse, noise, delay):
    """With no hysteresis and no dwell, the wrapped fitting.Regulator switches and pushes
    exactly as the sign rule of (14): the same series to the bit, noise and delay included."""
    kw = {
        "impulse": impulse,
        "elastic": False,
        "duration": 1.5,
        "noise": noise,
        "delay": delay,
        "seed": 5,
    }
    ref = sim.validate(_SignRule(G700), **kw)
    ctrl = sim.RegulatorController(G700)
    res = sim.validate(ctrl, **kw)
    assert isinstance(ctrl.regulator, Regulator) and ctrl.rule.is_sign
    assert res.switches == ref.switches and res.switches >= 1
    for key in ("q", "qdot", "tau_cmd", "phase"):
        np.testing.assert_array_equal(res.series[key], ref.series[key], err_msg=key)


def test_hysteresis_cuts_noise_switches():
    """Velocity noise of std 0.02 rad/s makes the sign rule chatter once |qdot| is small; a
    band of 0.1 rad/s (5 std: P(|noise| > band) ~ 6e-7 per sample) switches only at the true
    reversals, no more often than the noise-free run."""
    kw = {"impulse": 4.0, "elastic": False, "duration": 3.0, "noise": 0.02, "seed": 1}
    quiet = sim.validate("regulator", impulse=4.0, elastic=False, duration=3.0, gains=G700)
    sign = sim.validate("regulator", gains=G700, **kw)
    hyst = sim.validate("regulator", gains=G700, hysteresis=0.1, **kw)
    assert sign.survived and hyst.survived
    assert sign.switches > quiet.switches + 100
    assert 1 <= hyst.switches <= quiet.switches


def test_dwell_bounds_the_switch_rate():
    """No two switches closer than the dwell: at most duration / dwell + 1 of them."""
    dwell = 0.2
    res = sim.validate(
        "regulator",
        gains=G700,
        impulse=4.0,
        elastic=False,
        duration=3.0,
        noise=0.02,
        seed=1,
        dwell=dwell,
    )
    S = res.series
    t_sw = S["t"][np.flatnonzero(np.diff(S["phase"]) != 0) + 1]
    assert len(t_sw) == res.switches >= 1
    assert res.switches <= 3.0 / dwell + 1
    # sample times are k * 1 ms: the gaps are whole periods, compare with half a period slack
    assert np.all(np.diff(t_sw) >= dwell - 0.5 * SPEC.control_dt)


def test_switching_rule_options_need_the_regulator():
    with pytest.raises(ValueError, match="hysteresis and dwell apply to the 'regulator'"):
        sim.make_controller("lqr", hysteresis=0.1)
    with pytest.raises(ValueError, match="hysteresis must be >= 0"):
        sim.make_controller("regulator", gains=G700, hysteresis=-0.1)
    with pytest.raises(ValueError, match="dwell must be finite, got nan"):
        sim.make_controller("regulator", gains=G700, dwell=math.nan)
    with pytest.raises(ValueError, match="apply only when the controller is given by name"):
        sim.validate(sim.RegulatorController(G700), impulse=1.0, hysteresis=0.1)
    with pytest.raises(ValueError, match="brings its own rule"):
        sim.RegulatorController(Regulator(G700), dwell=0.1)
    c = sim.make_controller("regulator", gains=G700, hysteresis=0.05, dwell=0.01)
    assert (c.rule.hysteresis, c.rule.dwell) == (0.05, 0.01)


def test_regulator_saturation_is_the_regulators():
    """A configured Regulator drives the robot with its own torque limits."""
    reg = Regulator(G700, u_min=-2.0, u_max=3.0)
    res = sim.validate(sim.RegulatorController(reg), impulse=2.0, elastic=False, duration=0.5)
    assert res.series["tau_cmd"].max() == 3.0
    assert res.series["tau_cmd"].min() >= -2.0


def test_noise_is_seeded():
    a = sim.validate("lqr", impulse=2.0, elastic=False, duration=0.5, noise=0.01, seed=3)
    b = sim.validate("lqr", impulse=2.0, elastic=False, duration=0.5, noise=0.01, seed=3)
    c = sim.validate("lqr", impulse=2.0, elastic=False, duration=0.5, noise=0.01, seed=4)
    np.testing.assert_array_equal(a.series["q"], b.series["q"])
    assert not np.array_equal(a.series["q"], c.series["q"])
    # the noise is on the velocity only, with the requested spread
    n = a.series["qdot_meas"] - a.series["qdot"]
    assert np.all(a.series["q_meas"] == a.series["q"])
    assert n.std() == pytest.approx(0.01, rel=0.1)  # 500 samples: std error 3 %


# -- optimal replay -----------------------------------------------------------------------------
def test_optimal_replay_plays_u_star():
    res = lqr_result(MODEL, 0.5)
    ctrl = sim.OptimalReplay(res)
    t = np.array([0.0, 0.0123, 0.5, 1.7])
    _, u = res(t)
    # linear interpolation on a 0.1 ms table of a smooth u*: error <= h² max|u''| / 8 ~ 1e-7
    np.testing.assert_allclose([ctrl.torque(float(v), 9.0, 9.0) for v in t], u, atol=1e-6)
    assert ctrl.torque(1e3, 0.0, 0.0) == pytest.approx(float(res(res.horizon)[1][0]))


def test_optimal_replay_on_the_robot_follows_then_departs():
    """u* of J1 replayed open loop is the LQR's torque while the robot follows the optimum.

    Open loop on an unstable plant, the mismatch the 10 ms pulse leaves against the ideal jump
    of qdot0 (~1 % of the peak, from where in the pulse the torque acts) grows like
    exp(omega t), omega = 4.4/s: x5.7 by 0.4 s (tolerance 10 %), and keeps growing.
    """
    qdot0 = MODEL.impulse_to_qdot0(SMALL)
    ctrl = sim.OptimalReplay(lqr_result(MODEL, qdot0), start=0.5 * SPEC.pulse_duration)
    rep = sim.validate(ctrl, impulse=SMALL, elastic=False, duration=1.0)
    fb = sim.validate("lqr", impulse=SMALL, elastic=False, duration=1.0)
    assert rep.controller == "optimal"
    peak = np.abs(fb.series["q"]).max()
    err = np.abs(rep.series["q"] - fb.series["q"])
    early = round(0.4 * SPEC.control_rate)
    assert err[:early].max() < 0.1 * peak
    assert err[-1] > 2 * err[:early].max()  # departs: nothing feeds the state back


def test_bad_replay_input():
    with pytest.raises(ValueError, match="result must be an OCPResult"):
        sim.OptimalReplay("u*")


# -- controllers by name ------------------------------------------------------------------------
def test_make_controller_by_name():
    c = sim.make_controller("regulator", gains=(1.0, 2.0, 3.0, 4.0))
    assert isinstance(c, sim.RegulatorController) and c.gains.as_tuple() == (1.0, 2.0, 3.0, 4.0)
    lqr = sim.make_controller("lqr")
    assert (lqr.K, lqr.D) == (MODEL.lqr().K, MODEL.lqr().D)
    with pytest.raises(ValueError, match="controller must be one of"):
        sim.make_controller("pid")
    with pytest.raises(ValueError, match="gains apply to the 'regulator'"):
        sim.make_controller("lqr", gains=(1, 2, 3, 4))
    with pytest.raises(ValueError, match="needs qdot0"):
        sim.make_controller("optimal", gamma=100.0)
    with pytest.raises(ValueError, match="gamma must be >= 0"):
        sim.make_controller("regulator", gamma=-1.0)


@pytest.mark.slow
def test_regulator_by_name_is_the_table_ii_fit():
    """Without gains: (14) fitted at ±0.9 (two IPOPT solves); the fit tests compare it to the
    paper, this checks the wiring against the published row within the fit tests' tolerance."""
    c = sim.make_controller("regulator", gamma=400.0)
    paper = PAPER_TABLE_II[400]
    for name, tol in (("K1", 0.01), ("D1", 0.02), ("K2", 0.03), ("D2", 0.10)):
        assert getattr(c.gains, name) == pytest.approx(getattr(paper, name), rel=tol)


@pytest.mark.slow
def test_optimal_by_name_solves_j2_at_the_equivalent_impact():
    res = sim.validate("optimal", impulse=SMALL, gamma=0.0, elastic=False, duration=0.3)
    assert res.controller == "optimal"
    fb = sim.validate("lqr", impulse=SMALL, elastic=False, duration=0.3)
    # gamma = 0: u* is the LQR's torque along the optimum (see the replay test above)
    assert res.peak_torque_link == pytest.approx(fb.peak_torque_link, rel=0.1)


# -- result object ------------------------------------------------------------------------------
def test_result_is_json_safe_and_pickles(runs):
    res = runs["regulator", True]
    d = res.to_dict()
    for key in (
        "survived",
        "peak_torque",
        "peak_power",
        "max_cop",
        "equivalent_qdot0",
        "switches",
        "reason",
        "settling_time",
        "foot_lift",
    ):
        assert key in d
    assert d["peak_torque"] == res.peak_torque_motor
    json.dumps(d, allow_nan=False)
    full = res.to_dict(series=True)
    assert len(full["series"]["t"]) == len(res.series["t"])
    json.dumps(full, allow_nan=False)
    back = pickle.loads(pickle.dumps(res))
    np.testing.assert_array_equal(back.series["q"], res.series["q"])
    with pytest.raises(ValueError):
        res.series["q"][0] = 1.0  # read-only
    assert sim.validate("lqr", impulse=1.0, duration=0.1, record=False).series is None


# -- bad input ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"impulse": 0.0}, "impulse must be nonzero"),
        ({"impulse": math.inf}, "impulse must be finite"),
        ({"impulse": 1.0, "noise": -0.1}, "noise must be >= 0"),
        ({"impulse": 1.0, "delay": -0.01}, "delay must be >= 0"),
        ({"impulse": 1.0, "duration": 0.0}, "duration must be > 0"),
        ({"impulse": 1.0, "seed": 1.5}, "seed must be an integer"),
        ({"impulse": 1.0, "spec": "coman"}, "spec must be a RobotSpec"),
    ],
)
def test_validate_rejects_bad_input(kw, match):
    with pytest.raises(ValueError, match=match):
        sim.validate("lqr", **kw)


def test_validate_rejects_bad_controllers():
    with pytest.raises(ValueError, match="controller must be one of"):
        sim.validate("mpc", impulse=1.0)
    with pytest.raises(ValueError, match="reset\\(direction\\) and torque"):
        sim.validate(object(), impulse=1.0)
    with pytest.raises(ValueError, match="only when the controller is given by name"):
        sim.validate(sim.LQRController(), impulse=1.0, gamma=100.0)


class _Broken:
    """A controller that fails after 50 ms: its torque becomes NaN."""

    name, phase, switches = "broken", 1, 0

    def reset(self, direction):
        pass

    def torque(self, t, q, qdot):
        return math.nan if t > 0.05 else 0.0


@pytest.mark.parametrize("elastic", [False, True], ids=["rigid", "elastic"])
def test_a_non_finite_torque_is_reported_not_survived(elastic):
    """MuJoCo replaces a NaN control by 0 with a warning: the run must not look like a result."""
    res = sim.validate(_Broken(), impulse=1.0, elastic=elastic, duration=0.5)
    assert res.diverged and not res.survived
    assert "non-finite torque" in res.reason
    assert res.series["t"][-1] == pytest.approx(0.05)


class _Huge(_Broken):
    """A controller whose torque jumps to 1e9 N·m after 50 ms (below MuJoCo's 1e10 guard on
    controls, so it is applied: the light foot's velocity then passes the 1e10 guard)."""

    def torque(self, t, q, qdot):
        return 1e9 if t > 0.05 else 0.0


def test_a_diverged_simulation_is_reported_not_survived(tmp_path, monkeypatch):
    """MuJoCo resets the state on a NaN or huge (> 1e10) value and warns: the run is reported
    void. Two steps per period, so that the second sees the first's blow-up; with one, the next
    period's fall check sees the foot spun off first (not survived either)."""
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to MUJOCO_LOG.TXT in the cwd
    res = sim.validate(
        _Huge(),
        impulse=1.0,
        elastic=False,
        duration=0.5,
        spec=SPEC.with_(timestep=SPEC.timestep / 2),
    )
    assert res.diverged and not res.survived
    assert "diverged" in res.reason and "reset the state" in res.reason
    one = sim.validate(_Huge(), impulse=1.0, elastic=False, duration=0.5)
    assert not one.survived and one.fall_time < 0.06


def test_regulator_controller_pickles_with_its_rule():
    """Sent to a worker process, the controller keeps its rule and its one switching state."""
    c = pickle.loads(pickle.dumps(sim.RegulatorController(G700, hysteresis=0.1, dwell=0.01)))
    assert c._step.__self__ is c.regulator  # the copy steps its own regulator
    res = sim.validate(c, impulse=4.0, elastic=False, duration=1.0, noise=0.02, seed=1)
    ref = sim.validate(
        "regulator",
        gains=G700,
        hysteresis=0.1,
        dwell=0.01,
        impulse=4.0,
        elastic=False,
        duration=1.0,
        noise=0.02,
        seed=1,
    )
    assert res.switches == ref.switches == c.switches
    np.testing.assert_array_equal(res.series["phase"], ref.series["phase"])
