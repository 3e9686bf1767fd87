"""Closed-loop-optimal gains of (14): never worse than the regression, verified independently."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from fitting import (
    PAPER_TABLE_II,
    DesignConstraints,
    DesignMethod,
    DesignStatus,
    SwitchedGains,
    design_from_optima,
    design_gains,
    fit_regulator,
    simulate,
    switched_linear_response,
)

GAMMAS = list(range(0, 701, 100))


def exact_linear_cost(model, gains, qdot0, gamma, delta=0.0, horizon=80.0, panel=0.005):
    """J2 of the linear loop (15) from its closed-form response (no integrator at all).

    6-point Gauss panels, split at every switch so that each panel is smooth; the state left at
    ``horizon`` is checked to be negligible instead of adding a tail.
    """
    t_sw = switched_linear_response(model, gains, np.array([0.0, horizon]), qdot0=qdot0).t_switch
    edges = np.unique(np.r_[0.0, t_sw, horizon])
    x, wx = np.polynomial.legendre.leggauss(6)
    tt, ww = [], []
    for a, b in itertools.pairwise(edges):
        n = max(1, math.ceil((b - a) / panel))
        e = np.linspace(a, b, n + 1)
        lo, hi = e[:-1, None], e[1:, None]
        tt.append((0.5 * (hi - lo) * (x + 1) + lo).ravel())
        ww.append((0.5 * (hi - lo) * wx).ravel())
    t, w = np.concatenate(tt), np.concatenate(ww)
    order = np.argsort(t)
    t, w = t[order], w[order]
    resp = switched_linear_response(model, gains, t, qdot0=qdot0)
    q, qd, u = resp.x[:, 0], resp.x[:, 1], resp.u
    end = switched_linear_response(model, gains, np.array([horizon]), qdot0=qdot0).x[0]
    assert np.abs(end).max() < 1e-9 * abs(qdot0)  # the state has decayed: no tail to add
    v = u / model.mg
    return float(w @ (v**2 + delta * (model.l * q) ** 2 + gamma * (qd * v) ** 2))


# -- the paper config: every gamma, qdot0 = ±0.9 ------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("gamma", GAMMAS)
def test_designed_gains_never_worse_than_regression(paper_sweep, model, gamma):
    results = [paper_sweep[(0.9, gamma)], paper_sweep[(-0.9, gamma)]]
    assert all(r.ok for r in results)
    fit = fit_regulator(results)
    d = design_from_optima(results, certify=False)
    assert d.initial == fit.gains
    assert d.ok, d.message
    # the objective is the simulated cost of both, so the floor holds exactly
    assert d.cost <= d.initial_cost
    # and no law beats the optimal control (J2* is a lower bound); 1e-7 is the collocation's
    # refinement gate on J2*, far below the gaps of 1e-3 being resolved
    assert d.cost >= d.optimal_cost * (1 - 1e-7)
    assert d.gains.is_stabilising(model)
    if gamma == 0:
        # the LQR is the global optimum of J1 = J2(gamma = 0) and a member of the family (14)
        assert d.cost == pytest.approx(d.optimal_cost, rel=1e-7)
    else:
        # the regression leaves a gap of a few 1e-3 above J2* (measured 6.6e-3 at 700); the
        # design must close a real part of it, not just tie
        assert d.cost < d.initial_cost * (1 - 1e-4)


@pytest.mark.slow
def test_transcribed_cost_matches_exact_response(model):
    """Three independent numbers agree: RK4 transcription, DOP853 simulation, closed form."""
    d = design_gains(model, PAPER_TABLE_II[700], gamma=700, qdot0=[0.9, -0.5], certify=False)
    assert d.status is DesignStatus.OPTIMAL, d.message
    for imp in d.impacts:
        exact = exact_linear_cost(model, d.gains, imp.qdot0, 700.0)
        # RK4 with steps of <= 5 ms on rates <= 10 1/s: global error ~1e-8 (measured 2e-9);
        # the Gauss rule on 5 ms smooth panels is exact to ~1e-12
        assert imp.transcribed_cost == pytest.approx(exact, rel=1e-6)
        # DOP853 at rtol 1e-10 with event-located switch
        assert imp.cost == pytest.approx(exact, rel=1e-8)
    assert d.verify_error < 1e-6


@pytest.mark.slow
def test_mirror_symmetry_of_the_unconstrained_design(model):
    """Without limits qdot0 -> -qdot0 mirrors the loop: ±0.9 designs the same gains as +0.9."""
    a = design_gains(model, PAPER_TABLE_II[400], gamma=400, qdot0=[0.9], certify=False)
    b = design_gains(model, PAPER_TABLE_II[400], gamma=400, qdot0=[0.9, -0.9], certify=False)
    # IPOPT at tol 1e-10 on a smooth 4-parameter problem: gains agree to ~1e-6 relative
    np.testing.assert_allclose(a.gains.as_tuple(), b.gains.as_tuple(), rtol=1e-4)
    assert b.cost == pytest.approx(2 * a.cost, rel=1e-9)


def test_x_cop_bound_holds_along_the_simulated_trajectory(model):
    """With the foot bound the start (paper gains, x_cop down to -0.051 m at -0.5) is infeasible;
    the design is feasible everywhere on a 10 kHz simulation, not just at its nodes."""
    foot = DesignConstraints.foot(model)
    start = PAPER_TABLE_II[100]
    pre = simulate(model, start, qdot0=-0.5, gamma=100)
    assert pre.metrics.min_x_cop < -model.d2  # the start leaves the heel
    d = design_gains(model, start, gamma=100, qdot0=[0.5, -0.5], constraints=foot, certify=False)
    assert d.status is DesignStatus.OPTIMAL, d.message
    for v in (0.5, -0.5):
        run = simulate(model, d.gains, qdot0=v, gamma=100, output_rate=10_000.0)
        x_cop = run.u / model.mg
        # tolerance: rounding of the integrator output only (the NLP backs off by 1e-3)
        assert x_cop.max() <= model.d1 * (1 + 1e-9)
        assert x_cop.min() >= -model.d2 * (1 + 1e-9)
    # the bound is active: the design is pushed against the heel
    assert min(i.min_x_cop for i in d.impacts) < -model.d2 * (1 - 2e-3)


@pytest.mark.slow
def test_power_and_torque_bounds_hold(model):
    d0 = design_gains(model, PAPER_TABLE_II[700], gamma=700, qdot0=[0.5], certify=False)
    p_free = d0.impacts[0].peak_power
    t_free = d0.impacts[0].peak_torque
    c = DesignConstraints(max_power=0.9 * p_free, max_torque=0.95 * t_free)
    d = design_gains(
        model, PAPER_TABLE_II[700], gamma=700, qdot0=[0.5], constraints=c, certify=False
    )
    assert d.status is DesignStatus.OPTIMAL, d.message
    run = simulate(model, d.gains, qdot0=0.5, gamma=700, output_rate=10_000.0)
    # on a 0.1 ms grid the peak can only be underestimated by ~1e-7 relative
    assert run.metrics.peak_power <= c.max_power * (1 + 1e-6)
    assert run.metrics.peak_torque <= c.max_torque * (1 + 1e-6)
    assert d.cost >= d0.cost  # a constraint cannot lower the optimum


@pytest.mark.slow
def test_saturated_design_beats_start_and_matches_simulation(model):
    d = design_gains(
        model, PAPER_TABLE_II[700], gamma=700, qdot0=[0.5, -0.5], saturate=True, certify=False
    )
    assert d.status is DesignStatus.OPTIMAL, d.message
    assert d.cost <= d.initial_cost
    # the clip is smoothed by 1e-3 N·m in the transcription only; measured 3e-8
    assert d.verify_error < 1e-5
    assert min(i.min_x_cop for i in d.impacts) >= -model.d2 * (1 + 1e-9)


@pytest.mark.slow
def test_nonlinear_design(model):
    d = design_gains(
        model, PAPER_TABLE_II[700], gamma=700, qdot0=[0.9], nonlinear=True, certify=False
    )
    assert d.status is DesignStatus.OPTIMAL, d.message
    assert d.cost <= d.initial_cost
    lin = design_gains(model, PAPER_TABLE_II[700], gamma=700, qdot0=[0.9], certify=False)
    # sin q != q changes the optimum (|q| reaches ~0.1 rad, a 0.2 % effect on gravity)
    assert d.gains.as_tuple() != pytest.approx(lin.gains.as_tuple(), rel=1e-6)
    assert d.verify_error < 1e-6


def test_failed_optimiser_returns_the_start(model):
    """The floor: an optimiser that stops after one iteration cannot return worse gains."""
    start = PAPER_TABLE_II[700]
    d = design_gains(
        model, start, gamma=700, qdot0=[0.9], certify=False, method=DesignMethod(max_iter=1)
    )
    assert d.status is DesignStatus.INITIAL_KEPT
    assert d.gains == start
    assert d.cost == d.initial_cost
    assert "not better" in d.message


@pytest.mark.slow
def test_weights_change_the_design(model):
    a = design_gains(model, PAPER_TABLE_II[700], gamma=700, qdot0=[0.3, 0.9], certify=False)
    b = design_gains(
        model, PAPER_TABLE_II[700], gamma=700, qdot0=[0.3, 0.9], weights=[9.0, 1.0], certify=False
    )
    assert a.ok and b.ok
    assert b.gains.as_tuple() != pytest.approx(a.gains.as_tuple(), rel=1e-3)
    assert [i.weight for i in b.impacts] == [9.0, 1.0]


@pytest.mark.slow
def test_certificates_of_the_design(model):
    d = design_gains(model, PAPER_TABLE_II[700], gamma=700, qdot0=[0.9])
    assert d.certificates is not None
    s = d.summary()
    assert set(s["certificates"]) >= {"quadratic", "parameter_dependent"}
    assert s["certificates"]["state_dependent_exact"] == "stable"
    for key in ("K1", "D1", "K2", "D2", "cost", "regression_cost", "optimal_cost"):
        assert key in s


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"qdot0": [0.0]}, "qdot0 must be nonzero"),
        ({"qdot0": []}, "at least one impact"),
        ({"qdot0": [0.5], "weights": [1.0, 2.0]}, "one entry per impact"),
        ({"qdot0": [0.5], "weights": [-1.0]}, "weights must be >= 0"),
        ({"qdot0": [0.5], "gamma": -1.0}, "gamma must be >= 0"),
        ({"qdot0": [-0.9], "saturate": True}, "beyond the capture bound"),
        ({"qdot0": [0.5], "delta": -2.0}, "delta must be > -1"),
        ({"qdot0": [0.5], "initial": SwitchedGains(50.0, 1.0, 60.0, 1.0)}, "Hurwitz"),
        ({"qdot0": [0.5], "constraints": "foot"}, "constraints must be a DesignConstraints"),
        ({"qdot0": [0.5], "optimal_costs": [1.0, 2.0]}, "optimal_costs"),
    ],
)
def test_bad_input(model, kwargs, match):
    args = {"initial": PAPER_TABLE_II[700], "gamma": 700.0, **kwargs}
    with pytest.raises(ValueError, match=match):
        design_gains(model, certify=False, **args)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"cop": (0.1, 0.2)}, "lo < 0 < hi"),
        ({"cop": 0.1}, "pair"),
        ({"max_power": 0.0}, "max_power must be > 0"),
        ({"max_torque": math.nan}, "max_torque must be finite"),
    ],
)
def test_bad_constraints(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DesignConstraints(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"steps1": 2}, "steps1"),
        ({"max_step": 10.0}, "max_step"),
        ({"backoff": 0.7}, "backoff"),
        ({"smoothing": -1.0}, "smoothing"),
    ],
)
def test_bad_method(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DesignMethod(**kwargs)


# -- the CLI -------------------------------------------------------------------------------------
def run_cli(capsys, *argv):
    from experiments.cli import main

    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse errors
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.slow
def test_cli_design_json(capsys, model):
    code, out, err = run_cli(capsys, "design", "--gamma", "700", "--qdot0", "0.9", "--json")
    assert code == 0, err
    data = json.loads(out)
    for key in ("K1", "D1", "K2", "D2", "cost", "regression_cost", "optimal_cost", "certificates"):
        assert key in data
    assert data["optimal_cost"] <= data["cost"] <= data["regression_cost"]
    # the printed gains are the library's: the same cost by an independent run
    g = SwitchedGains(data["K1"], data["D1"], data["K2"], data["D2"])
    run = simulate(model, g, qdot0=0.9, gamma=700, horizon=200.0)
    assert run.metrics.cost == pytest.approx(data["cost"], rel=1e-8)  # DOP853 at rtol 1e-10


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--gamma", "-1", "--qdot0", "0.5"], "--gamma must be >= 0"),
        (["--gamma", "700", "--qdot0", "0"], "qdot0 must be nonzero"),
        (["--gamma", "700", "--qdot0", "0.5", "--weights", "1", "2"], "one entry per impact"),
        (["--gamma", "700", "--qdot0", "-0.9", "--saturate"], "capture bound"),
        (["--gamma", "700", "--qdot0", "-0.9", "--max-cop", "foot"], "capture bound"),
        (["--gamma", "700", "--qdot0", "0.5", "--max-cop", "abc"], "--max-cop must be"),
        (["--gamma", "700", "--qdot0", "0.5", "--max-cop", "-1"], "--max-cop must be > 0"),
        (["--gamma", "700", "--qdot0", "0.5", "--max-power", "0"], "--max-power must be > 0"),
        (["--gamma", "700", "--qdot0", "0.5", "--delta", "-3"], "delta must be > -1"),
        (["--gamma", "x", "--qdot0", "0.5"], "invalid float"),
    ],
)
def test_cli_design_bad_input(capsys, argv, match):
    code, out, err = run_cli(capsys, "design", *argv)
    assert code == 2
    assert match in err and err.count("\n") == 1 and out == ""


# -- the run's design study ----------------------------------------------------------------------
def _config(enabled: bool | None):
    from experiments.config import parse_config

    data = {
        "name": "d",
        "sweep": {"gamma": [0, 700], "qdot0": [0.9, -0.9]},
        "fits": [{"name": "table2", "qdot0": [0.9, -0.9]}],
        "executor": {"kind": "serial", "workers": 1},
    }
    if enabled is not None:
        data["design"] = {"enabled": enabled}
    return parse_config(data)


def test_design_config_switch():
    from experiments.config import ConfigError, load_config

    assert _config(None).design is None
    assert _config(True).design.enabled
    with pytest.raises((ConfigError, ValueError), match="bogus"):
        from experiments.config import parse_config

        parse_config(
            {
                "name": "d",
                "sweep": {"gamma": [0], "qdot0": [0.9]},
                "design": {"enabled": True, "bogus": 1},
            }
        )
    # the paper run does not pay for the study; the small config does
    root = Path(__file__).resolve().parents[1] / "experiments"
    assert load_config(root / "paper.yaml").design is None
    assert load_config(root / "design.yaml").design.enabled


@pytest.mark.slow
def test_run_writes_the_design_section(tmp_path):
    from experiments.pipeline import run_experiment

    run_experiment(_config(True), str(tmp_path / "run"), progress=False, log=lambda s: None)
    data = json.loads((tmp_path / "run" / "design.json").read_text())
    rows = {r["gamma"]: r for r in data["rows"]}
    assert set(rows) == {0.0, 700.0}
    for r in rows.values():
        assert r["optimal_cost"] <= r["cost"] <= r["regression_cost"]
    band = data["bands"]
    assert band["gamma"] == 700.0
    lo, hi = band["bands"]["D2"]
    assert lo <= PAPER_TABLE_II[700].D2 <= hi and lo <= band["baseline"]["D2"] <= hi
    report = (tmp_path / "run" / "report.md").read_text()
    assert "## Closed-loop-optimal gains against the regression fit" in report
    assert "the paper's 5.865 inside it" in report
    assert (tmp_path / "run" / "figures" / "design_bands.png").is_file()


@pytest.mark.slow
def test_run_without_the_switch_has_no_design_section(tmp_path):
    from experiments.pipeline import run_experiment

    cfg = _config(None).model_copy(
        update={"sweep": _config(None).sweep.model_copy(update={"gamma": [0.0]})}
    )
    run_experiment(cfg, str(tmp_path / "run"), progress=False, log=lambda s: None)
    assert not (tmp_path / "run" / "design.json").exists()
    assert "Closed-loop-optimal" not in (tmp_path / "run" / "report.md").read_text()
