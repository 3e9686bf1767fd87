"""MuJoCo studies: bisection, the pendulum side, the Monte Carlo draw, the executors, the
config section, and (with MuJoCo) the simulator against the pendulum, the survivable-impact
bracket and the resumable Monte Carlo."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from experiments.config import ConfigError, ExecutorConfig, load_config
from experiments.validation import map_jobs
from fitting import SwitchedGains
from ocp.model import PendulumModel
from sim.study import bisect_impact, monte_carlo_sample, pendulum_onset

ROOT = Path(__file__).resolve().parents[1]
MUJOCO_YAML = ROOT / "experiments" / "mujoco.yaml"


# ---------------------------------------------------------------------------------------------
# Bisection
# ---------------------------------------------------------------------------------------------
class TestBisect:
    @pytest.mark.parametrize("threshold, hi", [(0.37, 1.0), (0.37, 0.2), (1e-3, 0.5)])
    def test_brackets_a_threshold(self, threshold, hi):
        b = bisect_impact(lambda v: (v < threshold, ""), hi, tol=1e-4)
        assert b["bracketed"]
        assert b["lo"] < threshold <= b["hi"]
        assert b["hi"] - b["lo"] <= 1e-4
        # every evaluation is recorded with its verdict
        assert all(s["passed"] == (s["qdot0"] < threshold) for s in b["steps"])

    def test_reports_an_unbounded_pass(self):
        b = bisect_impact(lambda v: (True, "fine"), 1.0, tol=1e-3, max_expansions=2)
        assert not b["bracketed"] and b["hi"] is None
        assert b["lo"] == pytest.approx(2.25)  # 1.0 grown twice by 1.5
        assert len(b["steps"]) == 3

    def test_nothing_passes(self):
        b = bisect_impact(lambda v: (False, "fell"), 1.0, tol=1e-3)
        assert b["bracketed"] and b["lo"] == 0.0 and b["hi"] <= 1e-3
        assert b["hi_reason"] == "fell"

    @pytest.mark.parametrize(
        "hi, tol, word",
        [(0.0, 1e-3, "hi"), (math.inf, 1e-3, "hi"), (1.0, 0.0, "tol"), (1.0, math.nan, "tol")],
    )
    def test_bad_input(self, hi, tol, word):
        with pytest.raises(ValueError, match=word):
            bisect_impact(lambda v: (True, ""), hi, tol=tol)


# ---------------------------------------------------------------------------------------------
# Pendulum side
# ---------------------------------------------------------------------------------------------
def _linear_onset(model: PendulumModel, gains: SwitchedGains, direction: int) -> float:
    """Onset of the LQR from the closed form: x_cop(t) = F e^{A_cl t} (0, 1)ᵀ qdot0 / (m g).

    The linear loop scales with qdot0, so the onset is d1 (or d2) over the largest x_cop per
    unit impact, found on a dense grid of the matrix exponential.
    """
    F = np.array([gains.K1, gains.D1])
    Acl = model.A + model.B @ F[None, :]
    t = np.linspace(0.0, 3.0, 30001)
    xs = np.array([scipy.linalg.expm(Acl * ti) @ np.array([0.0, 1.0]) for ti in t[::10]])
    per_unit = xs @ F / model.mg
    if direction > 0:
        return model.d1 / per_unit.max()
    return model.d2 / per_unit.max()


@pytest.mark.parametrize("direction", [1, -1])
def test_pendulum_onset_matches_the_linear_closed_form(model, direction):
    gains = SwitchedGains.from_lqr(model)
    got = pendulum_onset(model, gains, direction, horizon=5.0, tol=1e-5)
    want = _linear_onset(model, gains, direction)
    # The bisection runs the sin q plant; at the onset |q| < 0.04 rad, so sin q differs from
    # q by < q²/6 ≈ 3e-4 relative; the expm grid (3 ms) resolves the peak to ~1e-5 relative.
    assert got == pytest.approx(want, rel=2e-3)
    # For the LQR the peak x_cop is at the impact itself (D qdot0 / m g): the onset is the
    # known "max_qdot0" of eq. (6) forward.
    if direction > 0:
        assert got == pytest.approx(model.lqr().max_qdot0, rel=2e-3)


# ---------------------------------------------------------------------------------------------
# Monte Carlo draw
# ---------------------------------------------------------------------------------------------
MC = {
    "seed": 7,
    "mass": 0.1,
    "com_height": 0.1,
    "inertia": 0.1,
    "spring": 0.2,
    "friction": [0.6, 1.2],
    "delay": 0.005,
    "noise": 0.01,
}


def test_monte_carlo_sample_is_a_function_of_seed_and_index(model):
    a = monte_carlo_sample(MC, {}, 3)
    assert a == monte_carlo_sample(MC, {}, 3)
    assert a != monte_carlo_sample(MC, {}, 4)
    assert a != monte_carlo_sample({**MC, "seed": 8}, {}, 3)
    nominal = model.params()
    for s in (monte_carlo_sample(MC, {}, i) for i in range(200)):
        for name, rel in (("m", 0.1), ("l", 0.1), ("I_c", 0.1), ("K_p", 0.2)):
            assert abs(s["model"][name] / nominal[name] - 1) <= rel
        assert 0.6 <= s["friction"] <= 1.2 and 0.0 <= s["delay"] <= 0.005
        PendulumModel().with_params(**s["model"])  # every draw is a valid model


def test_monte_carlo_draw_spans_the_box():
    """The draws are uniform: over 400 samples each factor comes near both ends."""
    ms = np.array([monte_carlo_sample(MC, {}, i)["model"]["m"] for i in range(400)])
    ratio = ms / PendulumModel().m
    # P(no draw within 0.01 of an end in 400 uniform draws on ±0.1) = 0.95**400 ≈ 1e-9
    assert ratio.min() < 0.91 and ratio.max() > 1.09


# ---------------------------------------------------------------------------------------------
# Executors
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("kind", ["serial", "process"])
def test_map_jobs_runs_every_job_once(kind):
    jobs = [{"i": i} for i in range(7)]
    got = sorted(map_jobs(json.dumps, jobs, ExecutorConfig(kind=kind, workers=2)))
    assert got == sorted(json.dumps(j) for j in jobs)


# ---------------------------------------------------------------------------------------------
# Config
# ---------------------------------------------------------------------------------------------
def test_mujoco_config_loads():
    cfg = load_config(MUJOCO_YAML)
    v = cfg.validation
    assert v is not None and v.fit == "table2"
    assert set(v.gammas) <= set(cfg.sweep.gamma)
    assert v.monte_carlo is not None and v.monte_carlo.samples >= 1


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    text = MUJOCO_YAML.read_text()
    assert old in text
    p = tmp_path / "bad.yaml"
    p.write_text(text.replace(old, new, 1))
    return p


def _line_of(path: Path, needle: str) -> int:
    return next(i for i, ln in enumerate(path.read_text().splitlines(), 1) if needle in ln)


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("samples: 20", "samples: 0", ["validation.monte_carlo.samples", "greater than or equal"]),
        (
            "friction: [0.6, 1.2]",
            "friction: [1.2, 0.6]",
            ["validation.monte_carlo.friction", "0 < low <= high"],
        ),
        ("duration: 5.0", "duration: -1", ["validation.duration", "greater than 0"]),
        ("cop_margin: 0.0005", "cop_marign: 0.0005", ["cop_marign", "unknown key"]),
        ("qdot0: [0.1, 0.3]", "qdot0: [0.1, 0.0]", ["validation.cross_check.qdot0", "nonzero"]),
        ("power_qdot0: 0.5", "power_qdot0: .nan", ["validation.power_qdot0", "finite"]),
    ],
)
def test_bad_values_name_the_key_and_the_yaml_line(tmp_path, old, new, words):
    p = _variant(tmp_path, old, new)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg
    assert f"line {_line_of(p, new)}" in msg


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("  fit: table2\n  gammas", "  fit: nope\n  gammas", ["validation.fit", "nope"]),
        ("gammas: [100, 400, 700]", "gammas: [100, 300]", ["validation.gammas", "300"]),
    ],
)
def test_bad_references(tmp_path, old, new, words):
    p = _variant(tmp_path, old, new)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    for w in words:
        assert w in str(exc.value)
    assert f"line {_line_of(p, new.splitlines()[0].strip())}" in str(exc.value)


def test_the_cli_exits_2_on_a_bad_validation_value(tmp_path, capsys):
    from experiments.cli import main

    p = _variant(tmp_path, "samples: 20", "samples: -3")
    assert main(["run", str(p), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "validation.monte_carlo.samples" in err
    assert not (tmp_path / "run").exists()


def test_paper_config_has_no_validation():
    assert load_config(ROOT / "experiments" / "paper.yaml").validation is None


# ---------------------------------------------------------------------------------------------
# With MuJoCo
# ---------------------------------------------------------------------------------------------
def _sim():
    pytest.importorskip("mujoco")
    import sim

    return sim


def _job(**kw) -> dict:
    from experiments.config import OCPConfig

    return {"model": {}, "robot": {}, "ocp": OCPConfig().model_dump(), "duration": 4.0, **kw}


def _controllers(model: PendulumModel) -> dict[str, dict]:
    from fitting import PAPER_TABLE_II
    from sim.study import controller_specs

    gains = {float(g): list(v.as_tuple()) for g, v in PAPER_TABLE_II.items()}
    return {c["name"]: c for c in controller_specs(model, gains, [400.0], [])}


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, saturate, elastic",
    [
        ("LQR", False, False),
        ("(14) γ=400", True, True),
    ],
)
def test_survivable_impact_is_bracketed_by_fresh_runs(model, name, saturate, elastic):
    _sim()
    from sim.study import _run, recovery

    ctrl = _controllers(model)[name]
    job = _job(
        kind="recovery",
        controller=ctrl,
        direction=1,
        saturate=saturate,
        elastic=elastic,
        tol=0.02,
        max_expansions=4,
    )
    r = recovery(job)
    assert r["bracketed"] and r["lo"] > 0 and r["hi"] - r["lo"] <= 0.02
    low, _ = _run(job, ctrl, r["lo"], elastic=elastic, saturate=saturate)
    high, _ = _run(job, ctrl, r["hi"], elastic=elastic, saturate=saturate)
    assert low.survived, low.reason
    assert not high.survived, high.reason


# ---------------------------------------------------------------------------------------------
# Report section (from stored files only)
# ---------------------------------------------------------------------------------------------
def _store(tmp_path: Path):
    from experiments.store import RunStore

    return RunStore.create(tmp_path / "run", load_config(MUJOCO_YAML))


def test_report_section_says_when_the_stage_did_not_run(tmp_path):
    from experiments.validation import report_section

    text = "\n".join(report_section(_store(tmp_path)))
    assert "validation/ is missing" in text and 'pip install -e ".[sim]"' in text


@pytest.mark.slow
def test_report_section_aggregates_the_stored_files(tmp_path):
    from experiments.validation import VALIDATION_DIR, report_section, summarize

    store = _store(tmp_path)
    base = {"status": "ok", "message": "ran to end", "qdot0": 0.5}
    store.write_json(
        f"{VALIDATION_DIR}/power/lqr_g0_rigid.json",
        {
            **base,
            "controller": "LQR",
            "kind": "lqr",
            "gamma": 0.0,
            "elastic": False,
            "peak_power_link": 8.0,
            "peak_power_motor": 8.0,
            "pendulum_peak_power": 10.0,
        },
    )
    store.write_json(
        f"{VALIDATION_DIR}/power/regulator_g400_rigid.json",
        {
            **base,
            "controller": "(14) γ=400",
            "kind": "regulator",
            "gamma": 400.0,
            "elastic": False,
            "peak_power_link": 2.0,
            "peak_power_motor": 2.0,
            "pendulum_peak_power": 5.0,
        },
    )
    runs = [[True, False], [True, True], [False, True], [True, True]]
    for i, (a, b) in enumerate(runs):
        store.write_json(
            f"{VALIDATION_DIR}/mc/sample_{i:06d}.json",
            {
                "index": i,
                "runs": [
                    {
                        "controller": "LQR",
                        "status": "ok",
                        "survived": a,
                        "peak_power_link": 1.0 + i,
                        "peak_power_motor": 2.0 + i,
                    },
                    {
                        "controller": "(14) γ=400",
                        "status": "ok",
                        "survived": b,
                        "peak_power_link": 0.5,
                        "peak_power_motor": 0.5,
                    },
                ],
            },
        )
    s = summarize(store)
    by = {r["controller"]: r for r in s["power"]}
    assert by["(14) γ=400"]["peak_power_link_reduction"] == pytest.approx(0.75)
    assert by["(14) γ=400"]["pendulum_peak_power_reduction"] == pytest.approx(0.5)
    lqr = s["monte_carlo"]["LQR"]
    assert (lqr["survived"], lqr["samples"]) == (3, 4)
    # percentiles over the survivors only (samples 0, 1 and 3: 1, 2, 4 W)
    assert lqr["power_link"]["median"] == pytest.approx(2.0)
    lo, hi = lqr["rate_ci95"]
    assert lo < 0.75 < hi  # the Wilson interval contains the point estimate
    text = "\n".join(report_section(store))
    assert "−75 %" in text and "−50 %" in text  # link and pendulum reductions of (14)
    assert "3/4" in text and (store.root / "figures" / "validation_mc.png").is_file()


class TestFootCop:
    def test_reduces_to_eq2_at_rest(self, model):
        from sim.study import foot_cop

        x = np.zeros((3, 2))
        u = np.array([-5.0, 0.0, 12.0])
        np.testing.assert_allclose(foot_cop(model, x, u), u / model.mg, rtol=1e-14)

    def test_static_weights_average_the_two_centres_of_mass(self, model):
        """At rest with no torque the CoP is the mass-weighted mean of the CoM positions."""
        from sim.study import foot_cop

        cop = foot_cop(
            model, np.zeros((1, 2)), np.zeros(1), foot_mass=1.5, foot_com_x=0.03, ankle_height=0.08
        )
        assert cop[0] == pytest.approx(1.5 * 0.03 / (1.5 + model.m), rel=1e-14)

    def test_ankle_height_moves_the_cop_with_the_body_acceleration(self, model):
        """Right after an impact (q = 0) the torque u decelerates the body, q̈ = -u/I; the
        joint force m l q̈ at height h adds h m l u / I to the moment about the ground."""
        from sim.study import foot_cop

        u, h = np.array([10.0]), 0.08
        cop = foot_cop(model, np.array([[0.0, 0.0]]), u, ankle_height=h)
        assert cop[0] == pytest.approx(
            u[0] * (1 + h * model.m * model.l / model.I) / model.mg, rel=1e-12
        )


SMALL_MC = """
name: mc
ocp: {intervals: 30}
sweep: {gamma: [0, 400], qdot0: [0.9, -0.9]}
fits: [{name: t2, qdot0: [0.9, -0.9]}]
validation:
  fit: t2
  gammas: [400]
  optimal_gammas: []
  duration: 2.0
  cross_check: null
  recovery: null
  monte_carlo: {samples: 3, seed: 11, qdot0: 0.4, chunk: 1}
executor: {kind: serial}
"""


def _mc_files(root: Path) -> dict[str, dict]:
    out = {}
    for p in sorted((root / "validation" / "mc").glob("*.json")):
        d = json.loads(p.read_text())
        d.pop("seconds", None)  # machine speed, not a number of the study
        out[p.name] = d
    return out


@pytest.mark.slow
def test_monte_carlo_is_reproducible_and_resumes(tmp_path):
    _sim()
    import yaml

    from experiments.config import parse_config
    from experiments.pipeline import analyse
    from experiments.store import RunStore
    from experiments.sweep import run_sweep
    from experiments.validation import run_validation

    serial = parse_config(yaml.safe_load(SMALL_MC))
    pool = serial.model_copy(update={"executor": ExecutorConfig(kind="process", workers=2)})
    roots = []
    for name, cfg in (("a", serial), ("b", pool)):
        store = RunStore.create(tmp_path / name, cfg)
        run_sweep(cfg, store, progress=False)
        analyse(store)
        first = run_validation(store, log=lambda s: None)
        assert first["run"] == first["jobs"] and first["errors"] == 0
        roots.append(store.root)
    a, b = (_mc_files(r) for r in roots)
    # same seed, a fresh store and another executor: the same samples
    assert len(a) == 3 and a == b
    # drop one sample: a resume recomputes exactly that one, and it comes back identical
    (roots[0] / "validation" / "mc" / "sample_000001.json").unlink()
    again = run_validation(RunStore.open(roots[0]), log=lambda s: None)
    assert again["run"] == 1 and again["skipped"] == again["jobs"] - 1
    assert _mc_files(roots[0]) == a
    assert all(len(s["runs"]) == 2 for s in a.values())  # LQR and (14) γ=400


@pytest.mark.slow
@pytest.mark.parametrize("qdot0", [0.1, -0.1, 0.3])
def test_mujoco_follows_the_pendulum_while_the_foot_is_flat(model, qdot0):
    """Rigid ankle, LQR, impacts well inside the foot: the same force pulse on the pendulum
    (I_c plus the rotor's inertia) and on the robot give the same ankle angle."""
    _sim()
    from sim.study import cross_validate

    r = cross_validate(
        _job(
            kind="xval",
            controller=_controllers(model)["LQR"],
            qdot0=qdot0,
            elastic=False,
            duration=2.0,
        )
    )
    assert r["status"] == "ok" and r["survived"]
    assert r["foot_lift"] < 1e-3  # the foot stays flat (its rest tilt in the soft contact)
    # 2 % of the peak angle: the 1 kHz zero-order hold delays D·q̇ by half a period (≈ 0.4 %
    # of the impulse I·q̇0 during the 10 ms pulse), and the soft sole contact (time constant
    # 5 ms, half the pulse) lets the foot tilt and slide with the load, ≈ 1 % of the angle;
    # the integrator (RK4, 1 ms) adds far less.
    assert r["relative_deviation"] < 0.02


@pytest.mark.slow
@pytest.mark.parametrize("gamma", [100, 400])
def test_regulator_returns_upright(model, gamma):
    """(14) is asymptotically stable on the robot too: long after the impact the ankle is back
    at the encoder's zero (the body upright over the ankle) in phase 2."""
    sim = _sim()
    from fitting import PAPER_TABLE_II

    g = PAPER_TABLE_II[gamma]
    res = sim.validate(
        sim.RegulatorController(g),
        impulse=model.qdot0_to_impulse(0.3),
        elastic=False,
        duration=30.0,
    )
    s = res.series
    assert res.survived and s["phase"][-1] == 2
    # phase 2's slowest pole, Re λ of s² + (D2/I) s + (K2 - m g l)/I, is below -0.9 1/s for
    # these gains: after 30 s the transient is below e^-27 of the impact; 1e-3 of the peak
    # leaves room for the soft contact's slow creep
    A2 = g.closed_loop_matrices(model)[1]
    assert max(np.linalg.eigvals(A2).real) < -0.9
    assert abs(s["q"][-1]) < 1e-3 * res.max_deviation


def test_run_validation_without_mujoco_is_one_line(tmp_path, monkeypatch):
    """Without the sim extra the validation stage stops with the install hint (the CLI prints
    it as one line and exits 2) before any job runs."""
    import builtins

    from experiments.validation import run_validation

    real_import = builtins.__import__

    def no_mujoco(name, *args, **kwargs):
        if name == "mujoco" or name.startswith("mujoco."):
            raise ImportError("No module named 'mujoco'")
        return real_import(name, *args, **kwargs)

    store = _store(tmp_path)
    monkeypatch.delitem(__import__("sys").modules, "mujoco", raising=False)
    monkeypatch.setattr(builtins, "__import__", no_mujoco)
    with pytest.raises(ValueError) as exc:
        run_validation(store, log=lambda s: None)
    msg = str(exc.value)
    assert "\n" not in msg and 'pip install -e ".[sim]"' in msg
    assert not (store.root / "validation").exists()
