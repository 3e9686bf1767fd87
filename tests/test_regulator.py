"""The Regulator of (14), its switching rule, and the closed loop switching by the same rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fitting import (
    PAPER_TABLE_II,
    ClosedLoop,
    GainSchedule,
    Regulator,
    SwitchedGains,
    SwitchingRule,
    simulate,
    switched_linear_response,
)
from ocp.model import PendulumModel

MODEL = PendulumModel()
G700 = PAPER_TABLE_II[700]
G100 = PAPER_TABLE_II[100]
G400 = PAPER_TABLE_II[400]


# -- the rule ------------------------------------------------------------------------------------
@pytest.mark.parametrize("y", [-1.0, -1e-12, 0.0, 1e-12, 1.0])
@pytest.mark.parametrize("mode", [1, 2])
def test_sign_rule_is_eq_14(mode, y):
    # phase 1 while qdot0*qdot > 0, phase 2 while qdot0*qdot <= 0, whatever the phase before
    assert SwitchingRule().decide(mode, y) == (1 if y > 0 else 2)


@pytest.mark.parametrize(
    ("mode", "y", "expected"),
    [
        (1, 0.0, 1),
        (1, -0.049, 1),
        (1, -0.05, 2),
        (1, -0.2, 2),
        (2, 0.0, 2),
        (2, 0.05, 2),
        (2, 0.051, 1),
        (2, -0.2, 2),
    ],
)
def test_hysteresis_band_keeps_the_phase(mode, y, expected):
    assert SwitchingRule(hysteresis=0.05).decide(mode, y) == expected


def test_dwell_bars_a_switch_until_it_has_elapsed():
    rule = SwitchingRule(dwell=0.1)
    assert rule.decide(1, -1.0, t=1.05, t_switch=1.0) == 1
    assert rule.decide(1, -1.0, t=1.1, t_switch=1.0) == 2
    assert rule.decide(1, -1.0, t=0.0) == 2  # no switch yet: t_switch = -inf


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"hysteresis": -0.1}, "hysteresis must be >= 0"),
        ({"dwell": -1.0}, "dwell must be >= 0"),
        ({"hysteresis": math.nan}, "hysteresis must be finite"),
        ({"dwell": math.inf}, "dwell"),
    ],
)
def test_rule_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SwitchingRule(**kwargs)


# -- the regulator --------------------------------------------------------------------------------
def test_regulator_torque_is_the_law_in_each_phase():
    reg = Regulator(G700)
    reg.reset(qdot0=-0.9)  # s = -1: phase 1 while qdot < 0
    assert reg.mode == 1 and reg.impact_sign == -1.0
    assert reg.torque(-0.02, -0.4) == pytest.approx(G700.K1 * -0.02 + G700.D1 * -0.4, rel=1e-15)
    assert reg.torque(-0.05, 0.1) == pytest.approx(G700.K2 * -0.05 + G700.D2 * 0.1, rel=1e-15)
    assert reg.mode == 2 and reg.n_switches == 1
    reg.reset()
    assert reg.n_switches == 0 and reg.mode == 2 and reg.impact_sign == 0.0


def test_regulator_detects_the_impact_beyond_the_hysteresis():
    reg = Regulator(G700, rule=SwitchingRule(hysteresis=0.05))
    assert reg.step(0.0, 0.0, 0.04) == pytest.approx(G700.D2 * 0.04)  # at rest: phase 2
    assert reg.impact_sign == 0.0
    reg.step(0.001, 0.0, -0.06)
    assert (reg.impact_sign, reg.mode, reg.n_switches) == (-1.0, 1, 0)


def test_saturation_clips_to_the_foot():
    reg = Regulator.from_model(G700, MODEL)
    reg.reset(qdot0=1.0)
    assert reg.torque(0.2, 3.0) == MODEL.u_max
    assert reg.torque(-0.2, -3.0) == MODEL.u_min
    assert Regulator(G700).torque(0.2, 3.0) > MODEL.u_max  # none by default


def test_dwell_needs_a_clock():
    reg = Regulator(G700, rule=SwitchingRule(dwell=0.01))
    reg.reset(qdot0=0.9)
    with pytest.raises(ValueError, match="dwell needs a clock"):
        reg.torque(0.0, 0.1)
    reg = Regulator(G700, rule=SwitchingRule(dwell=0.01), dt=0.001)
    reg.reset(qdot0=0.9)
    modes = [reg.mode]
    for k in range(30):  # the measured velocity flips sign every sample
        reg.torque(0.0, (-1.0) ** (k + 1) * 0.1)
        modes.append(reg.mode)
    changes = np.flatnonzero(np.diff(modes)) + 1
    # switches are at least dwell = 10 samples apart (the dwell tolerance is 1e-9 relative)
    assert changes.size >= 2 and np.all(np.diff(changes) >= 10)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"gains": (1, 2, 3, 4)}, "gains must be a SwitchedGains"),
        ({"u_min": 5.0, "u_max": 1.0}, "u_min must be < u_max"),
        ({"dt": 0.0}, "dt must be > 0"),
        ({"rule": 0.1}, "rule must be a SwitchingRule"),
        ({"schedule": [1]}, "schedule must be a GainSchedule"),
    ],
)
def test_regulator_bad_input(kwargs, match):
    args = {"gains": G700, **kwargs}
    with pytest.raises(ValueError, match=match):
        Regulator(args.pop("gains"), **args)
    with pytest.raises(ValueError, match="qdot0 must be nonzero"):
        Regulator(G700).reset(qdot0=0.0)


def test_regulator_follows_the_closed_form_switches():
    # the exact switched response (15): replayed sample by sample, the regulator's phase is
    # the response's phase at every sample but those within one sample after a switch
    t = np.arange(0.0, 3.0, 1e-3)
    resp = switched_linear_response(MODEL, G100, t, qdot0=0.9)
    reg = Regulator(G100)
    reg.reset(qdot0=0.9)
    phases, torques = [], []
    for tk, (q, qd) in zip(t, resp.x, strict=True):
        torques.append(reg.step(float(tk), float(q), float(qd)))
        phases.append(reg.mode)
    assert reg.n_switches == resp.t_switch.size
    np.testing.assert_array_equal(phases, resp.phase)
    # same law, same state: equal to rounding of a 2-term sum
    np.testing.assert_allclose(torques, resp.u, rtol=1e-12, atol=1e-12)


# -- one rule in the simulation and in the regulator ----------------------------------------------
@pytest.mark.parametrize(("H", "dwell"), [(0.0, 0.0), (0.02, 0.0), (0.0, 0.03), (0.01, 0.02)])
def test_simulation_switches_like_the_regulator(H, dwell):
    loop = ClosedLoop(
        MODEL,
        G700,
        noise=0.02,
        noise_rate=200.0,
        horizon=2.0,
        hysteresis=H,
        dwell=dwell,
        gamma=700.0,
    )
    run = loop.simulate(0.9, seed=3)
    assert run.rule == SwitchingRule(H, dwell)
    reg = Regulator(G700, rule=SwitchingRule(H, dwell))
    reg.reset(qdot0=0.9)
    phases = np.array(
        [
            (reg.step(float(t), float(x[0]), float(y)), reg.mode)[1]
            for t, x, y in zip(run.t, run.x, run.qdot_measured, strict=True)
        ]
    )
    # the simulation switches at the crossing itself (an event), the replay at the first output
    # sample on the far side: they may differ only at the samples of the switching instants,
    # which appear twice (before/after) and sit on the threshold to the integrator's tolerance
    at_switch = np.isin(run.t, run.t_switch)
    assert np.all(phases[~at_switch] == run.phase[~at_switch])
    assert reg.n_switches == run.metrics.n_switches
    if dwell > 0:
        assert np.all(np.diff(run.t_switch) >= dwell * (1 - 1e-9))
    # the torque the simulation applied is the regulator's law on the measured signals
    K = np.where(run.phase == 1, G700.K1, G700.K2)
    D = np.where(run.phase == 1, G700.D1, G700.D2)
    np.testing.assert_allclose(
        run.u, K * run.x[:, 0] + D * run.qdot_measured, rtol=1e-12, atol=1e-12
    )


def test_hysteresis_without_noise_keeps_the_single_switch_and_moves_it():
    # without noise the loop switches once (Table II gains at 0.9); with H the switch is where
    # qdot has fallen to -H instead of 0, a little later, and the cost barely changes
    plain = simulate(MODEL, G700, qdot0=0.9, horizon=10.0, gamma=700.0)
    hyst = simulate(MODEL, G700, qdot0=0.9, horizon=10.0, gamma=700.0, hysteresis=0.01)
    assert plain.metrics.n_switches == hyst.metrics.n_switches == 1
    t_sw = float(hyst.t_switch[0])
    assert t_sw > float(plain.t_switch[0])
    # at the switch the velocity is -H, to the event tolerance of the integrator
    assert hyst.state_at(t_sw)[0, 1] == pytest.approx(-0.01, abs=1e-8)
    assert hyst.metrics.cost == pytest.approx(plain.metrics.cost, rel=0.05)


@pytest.mark.slow
def test_hysteresis_reduces_switching_under_noise():
    """The paper's closed loop (q̇0 = 0.9, Table II gains at γ = 700) with velocity noise."""
    counts, costs = {}, {}
    for H in (0.0, 0.01, 0.03):
        run = simulate(
            MODEL,
            G700,
            qdot0=0.9,
            horizon=3.0,
            gamma=700.0,
            noise=0.01,
            noise_rate=200.0,
            seed=0,
            hysteresis=H,
        )
        counts[H], costs[H] = run.metrics.n_switches, run.metrics.cost
        assert run.status.value == "completed"
    assert counts[0.0] > counts[0.01] > counts[0.03] >= 1
    # a band of 3 sigma leaves only the switch of the impact and a few from the noise's tails
    assert counts[0.03] <= 5
    # the cost changes by far less than the switching: the band only delays switches near rest
    for H in (0.01, 0.03):
        assert costs[H] == pytest.approx(costs[0.0], rel=0.02)


def test_bad_switching_options():
    with pytest.raises(ValueError, match="hysteresis must be >= 0"):
        ClosedLoop(MODEL, G700, hysteresis=-1.0)
    with pytest.raises(ValueError, match="dwell must be finite"):
        ClosedLoop(MODEL, G700, dwell=math.nan)


# -- schedule ------------------------------------------------------------------------------------
def test_scheduled_regulator_picks_the_gains_of_the_impact():
    sched = GainSchedule((0.5, 0.9), (G100, G700))
    reg = Regulator(G100, schedule=sched)
    reg.reset(qdot0=-0.9)
    assert reg.active_gains == G700
    reg.reset()
    reg.step(0.0, 0.0, 0.5)  # impact detected at 0.5 rad/s
    assert reg.active_gains == G100


def test_torque_returns_a_python_float():
    reg = Regulator.from_model(G700, MODEL, rule=SwitchingRule(0.01, 0.005), dt=1e-3)
    reg.reset(qdot0=0.9)
    u = reg.torque(0.01, 0.2)
    assert type(u) is float
    assert SwitchedGains(*reg.active_gains.as_tuple()) == G700


# -- the report's switching study ---------------------------------------------------------------
@pytest.mark.slow
def test_switching_study_of_a_run_and_its_report_section(tmp_path):
    from experiments.config import parse_config
    from experiments.records import ClosedLoopRecord, write_closed_loop
    from experiments.store import RunStore
    from experiments.switching import read_switching, switching_section, write_switching_study

    cfg = parse_config(
        {
            "name": "switching",
            "sweep": {"gamma": [700], "qdot0": [0.9, -0.9]},
            "fits": [{"name": "table2", "qdot0": [0.9, -0.9]}],
            "closed_loop": {"fit": "table2", "qdot0": 0.9, "horizon": 10.0, "recovery": False},
            "executor": {"kind": "serial"},
        }
    )
    store = RunStore.create(tmp_path / "run", cfg)
    assert switching_section(store)[2].startswith("*switching.json is missing")
    sim = simulate(MODEL, G700, qdot0=0.9, horizon=10.0, gamma=700.0)
    write_closed_loop(
        store,
        {},
        [ClosedLoopRecord.from_simulation(sim, gamma=700.0, saturated=False, nonlinear=False)],
    )
    study = write_switching_study(store)
    assert read_switching(store) == study
    by_rule = {(r.hysteresis, r.dwell): r for r in study.rows}
    n = [by_rule[(b * study.noise, 0.0)].n_switches for b in (0.0, 1.0, 3.0)]
    assert n[0] > n[1] > n[2] >= 1
    # the certified dwell (no CQLF at γ = 700) bounds the switch count by horizon / dwell + 1
    assert 0 < study.certified_dwell < study.horizon
    for H in (0.0, 3 * study.noise):
        dwelled = by_rule[(H, study.certified_dwell)]
        assert dwelled.n_switches <= study.horizon / study.certified_dwell + 1
    # band and dwell together switch no more than the band alone
    assert by_rule[(3 * study.noise, study.certified_dwell)].n_switches <= n[2]
    text = "\n".join(switching_section(store))
    assert f"| 0 | 0 | {n[0]} |" in text and "Geromel–Colaneri" in text


# -- gain schedules ------------------------------------------------------------------------------
def _sched(values, knots=(0.3, 0.5, 0.7, 0.9)) -> GainSchedule:
    return GainSchedule(knots, [SwitchedGains(*v) for v in values])


@pytest.mark.parametrize(
    "values",
    [
        [(110, 12, 80, 20), (111, 11, 70, 15), (112, 10, 60, 8), (113, 9, 58, 6)],  # monotone
        [(110, 12, 80, 20), (120, 9, 70, 25), (105, 10, 75, 8), (106, 10, 58, 9)],  # not monotone
    ],
)
def test_pchip_schedule_stays_between_the_knot_values(values):
    s = _sched(values)
    x = np.linspace(*s.range, 801)
    g = np.array([s.gains_at(v).as_tuple() for v in x])
    knots, vals = np.array(s.qdot0), np.array(values, dtype=float)
    for k in range(knots.size - 1):
        sel = (x >= knots[k]) & (x <= knots[k + 1])
        lo = np.minimum(vals[k], vals[k + 1])
        hi = np.maximum(vals[k], vals[k + 1])
        # PCHIP does not overshoot: rounding of a cubic near its ends only
        assert np.all(g[sel] >= lo - 1e-9) and np.all(g[sel] <= hi + 1e-9)
    for run in s.monotone_runs():
        i = ("K1", "D1", "K2", "D2").index(run.gain)
        d = np.diff(g[(x >= run.lo) & (x <= run.hi), i])
        if run.direction == "increasing":
            assert np.all(d >= -1e-12)
        elif run.direction == "decreasing":
            assert np.all(d <= 1e-12)
    np.testing.assert_allclose(g[[0, -1]], vals[[0, -1]], rtol=1e-15)  # interpolates the ends


def test_monotone_runs_of_known_data():
    s = _sched([(110, 12, 80, 20), (120, 9, 70, 20), (105, 10, 75, 20), (106, 10, 58, 20)])
    runs = {(r.gain, r.lo, r.hi): r.direction for r in s.monotone_runs()}
    assert runs[("K1", 0.3, 0.5)] == "increasing" and runs[("K1", 0.5, 0.7)] == "decreasing"
    assert runs[("D2", 0.3, 0.9)] == "constant"
    assert runs[("K2", 0.3, 0.5)] == "decreasing" and runs[("K2", 0.5, 0.7)] == "increasing"


def test_schedule_symmetry_clamping_and_round_trip():
    s = _sched([(110, 12, 80, 20), (111, 11, 70, 15), (112, 10, 60, 8), (113, 9, 58, 6)])
    assert s.gains_at(-0.6) == s.gains_at(0.6)
    assert s.gains_at(2.0) == s.gains[-1] and s.gains_at(0.01) == s.gains[0]
    assert s.covers(-0.9) and not s.covers(0.95)
    back = GainSchedule.from_json(s.to_json())
    assert back.qdot0 == s.qdot0 and back.gains == s.gains and back.symmetric
    box = s.bounding_box()
    assert box["K2"] == (58.0, 80.0)


def test_schedule_from_mirror_fits():
    class Fit:
        def __init__(self, v, g):
            self.qdot0, self.gains = (v,), g

    s = GainSchedule.from_fits([Fit(0.9, G700), Fit(-0.9, G700), Fit(0.5, G100)])
    assert s.qdot0 == (0.5, 0.9) and s.gains == (G100, G700)
    with pytest.raises(ValueError, match="disagree"):
        GainSchedule.from_fits([Fit(0.9, G700), Fit(-0.9, G100), Fit(0.5, G100)])
    signed = GainSchedule.from_fits([Fit(0.9, G700), Fit(-0.9, G100)], symmetric=False)
    assert signed.gains_at(-0.9) == G100 and signed.gains_at(0.9) == G700


@pytest.mark.parametrize(
    ("knots", "n", "match"),
    [
        ((0.5,), 1, "at least 2 knots"),
        ((0.5, 0.5), 2, "strictly increasing"),
        ((0.9, 0.5), 2, "strictly increasing"),
        ((0.0, 0.5), 2, "must be > 0"),
        ((0.5, math.nan), 2, "finite"),
        ((0.5, 0.9), 3, "one per knot"),
    ],
)
def test_schedule_bad_input(knots, n, match):
    with pytest.raises(ValueError, match=match):
        GainSchedule(knots, [G700] * n)


@pytest.mark.slow
def test_fit_schedule_reproduces_table_ii_at_its_impact(solver):
    from fitting import TABLE_II_TOLERANCE, fit_regulator, fit_schedule

    sf = fit_schedule(solver, [0.5, 0.7, 0.9], gamma=400.0)
    assert sf.ok, sf.message
    s = sf.schedule
    # the knot at 0.9 is the single-impact fit there: Table II of the paper (fitted on ±0.9,
    # mirror images without box constraints) within the published reproduction tolerance
    for name, tol in TABLE_II_TOLERANCE.items():
        assert getattr(s.gains_at(0.9), name) == pytest.approx(getattr(G400, name), rel=tol)
    # a knot is exactly the per-impact fit
    direct = fit_regulator(solver.solve(400.0, 0.5))
    assert s.gains_at(0.5).as_tuple() == pytest.approx(
        (direct.K1, direct.D1, direct.K2, direct.D2), rel=1e-6
    )  # IPOPT tolerance, warm start


@pytest.mark.slow
def test_closed_loop_schedule_is_never_worse_than_the_regression_one(solver):
    from fitting import fit_schedule

    reg = fit_schedule(solver, [0.5, 0.9], gamma=400.0)
    cl = fit_schedule(solver, [0.5, 0.9], gamma=400.0, synthesis="closed_loop")
    assert reg.ok and cl.ok, (reg.message, cl.message)
    for v, design in zip((0.5, 0.9), cl.fits, strict=True):
        # the design starts from this knot's regression fit and keeps the better of the two on
        # the closed-loop J2 measured by the independent simulation
        assert design.initial.as_tuple() == pytest.approx(
            reg.schedule.gains_at(v).as_tuple(), rel=1e-9
        )  # the same regression fit, recomputed
        assert design.cost <= design.initial_cost
        assert cl.schedule.gains_at(v).as_tuple() == design.gains.as_tuple()
    with pytest.raises(ValueError, match="synthesis"):
        fit_schedule(solver, [0.5, 0.9], gamma=400.0, synthesis="nodal")
