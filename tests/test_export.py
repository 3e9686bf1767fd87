"""``ankle export`` and ``Regulator.load``: the exported regulator round-trips."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml

from experiments.cli import main
from experiments.config import parse_config
from experiments.records import FitRecord, Gains, write_fits
from experiments.store import RunStore
from fitting import (
    EXPORT_FORMAT,
    PAPER_TABLE_II,
    CertificateVerdict,
    DesignPoint,
    GainSchedule,
    Regulator,
    SwitchingRule,
)
from ocp.model import PendulumModel

G700 = PAPER_TABLE_II[700]
G400 = PAPER_TABLE_II[400]
G100 = PAPER_TABLE_II[100]

CONFIG = {
    "name": "export",
    "sweep": {"gamma": [100, 700], "qdot0": [0.9, -0.9, 0.5]},
    "fits": [
        {"name": "table2", "qdot0": [0.9, -0.9]},
        {"name": "+0.9", "qdot0": [0.9]},
        {"name": "+0.5", "qdot0": [0.5]},
    ],
    "executor": {"kind": "serial"},
}


def _fit(group: str, gamma: float, qdot0: tuple[float, ...], g) -> FitRecord:
    return FitRecord(
        group=group,
        gamma=gamma,
        delta=0.0,
        model=(),
        qdot0=qdot0,
        method="least squares",
        status="ok",
        message="",
        gains=Gains(*g.as_tuple()),
    )


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    """A run directory holding only a config and fits (the paper's printed gains as fits)."""
    store = RunStore.create(tmp_path / "run", parse_config(CONFIG))
    write_fits(
        store,
        [
            _fit("table2", 100, (0.9, -0.9), G100),
            _fit("table2", 700, (0.9, -0.9), G700),
            _fit("+0.9", 700, (0.9,), G700),
            _fit("+0.5", 700, (0.5,), G400),
        ],
    )
    return store.root


def _load_verdicts(reg: Regulator) -> dict[str, CertificateVerdict]:
    return {c.name: c for c in reg.certificates}


def test_regulator_document_round_trips(tmp_path):
    sched = GainSchedule((0.5, 0.7, 0.9), (G100, G400, G700))
    verdicts = (
        CertificateVerdict("quadratic", False, "not certified", -0.03, "tmin > 0"),
        CertificateVerdict("dwell_time", True, "certified", 1e-5, "T", value=0.12),
        CertificateVerdict("state_dependent_exact", None, "not decided"),
    )
    reg = Regulator.from_model(
        G700,
        PendulumModel(m=17.0),
        rule=SwitchingRule(0.02, 0.15),
        schedule=sched,
        design=DesignPoint(gamma=700.0, delta=0.0, qdot0=(0.9, -0.9), source="test"),
        certificates=verdicts,
    )
    for name in ("reg.yaml", "reg.json"):
        back = Regulator.load(reg.save(tmp_path / name))
        assert back.gains == reg.gains and back.rule == reg.rule
        assert (back.u_min, back.u_max) == (reg.u_min, reg.u_max)
        assert back.model == reg.model and back.design == reg.design
        assert back.schedule.qdot0 == sched.qdot0 and back.schedule.gains == sched.gains
        assert back.schedule.gains_at(0.6) == sched.gains_at(0.6)
        got = _load_verdicts(back)
        assert got.keys() == {v.name for v in verdicts}
        for v in verdicts:
            w = got[v.name]
            assert (w.certified, w.status, w.detail) == (v.certified, v.status, v.detail)
            assert w.margin == v.margin or (math.isnan(w.margin) and math.isnan(v.margin))
        assert got["dwell_time"].value == 0.12
    assert json.loads((tmp_path / "reg.json").read_text())["format"] == EXPORT_FORMAT


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["yaml", "json"])
def test_export_of_gains_from_the_command_line(tmp_path, capsys, fmt):
    out = tmp_path / f"reg.{fmt}"
    rc = main(
        [
            "export",
            "--gains",
            *map(str, G700.as_tuple()),
            "--gamma",
            "700",
            "--qdot0",
            "0.9",
            "-0.9",
            "--hysteresis",
            "0.02",
            "--dwell",
            "0.2",
            "--format",
            fmt,
            "--out",
            str(out),
        ]
    )
    assert rc == 0 and "wrote" in capsys.readouterr().out
    doc = (json.loads if fmt == "json" else yaml.safe_load)(out.read_text())
    assert doc["units"]["K1"] == "N*m/rad" and doc["switching"]["dwell"] == 0.2
    reg = Regulator.load(out)
    assert reg.gains == G700 and reg.rule == SwitchingRule(0.02, 0.2)
    assert reg.model == PendulumModel()
    assert (reg.u_min, reg.u_max) == (PendulumModel().u_min, PendulumModel().u_max)
    assert reg.design.gamma == 700 and reg.design.qdot0 == (0.9, -0.9)
    v = _load_verdicts(reg)
    # the paper's claim on its printed γ = 700 gains: no CQLF, stable under arbitrary switching
    assert v["quadratic"].certified is False and v["cqlf_exact"].certified is False
    assert v["arbitrary_switching_exact"].certified is True
    # no CQLF, so a positive dwell is needed; the rule's 0.2 s is above the certified bound
    assert v["dwell_time"].certified and 0 < v["dwell_time"].value < 0.2
    assert v["switching_rule"].certified is True
    # the loaded regulator runs
    reg.reset(qdot0=0.9)
    assert reg.step(0.0, 0.0, 0.5) == pytest.approx(G700.D1 * 0.5)


@pytest.mark.slow
def test_export_of_a_run_directory_uses_its_fits(run_dir, tmp_path, capsys):
    out = tmp_path / "reg.yaml"
    assert main(["export", str(run_dir), "--gamma", "100", "--out", str(out)]) == 0
    reg = Regulator.load(out)
    assert reg.gains == G100 and reg.design.gamma == 100 and reg.design.qdot0 == (0.9, -0.9)
    assert "fit group 'table2'" in reg.design.source
    v = _load_verdicts(reg)
    # Table II at γ = 100 has a common quadratic Lyapunov function (the paper's claim)
    assert v["quadratic"].certified and v["cqlf_exact"].certified
    # ... which covers any switching rule, the sign of qdot included
    assert v["switching_rule"].certified and reg.rule == SwitchingRule()


@pytest.mark.slow
def test_export_of_a_run_reads_its_stored_certificates(run_dir, tmp_path, monkeypatch):
    import stability
    from experiments.pipeline import certify_config
    from experiments.records import write_certificates

    store = RunStore.open(run_dir)
    cfg = store.config.model_copy(
        update={
            "certificates": parse_config({**CONFIG, "certificates": {"fit": "table2"}}).certificates
        }
    )
    record, _ = certify_config(cfg, {700.0: Gains(*G700.as_tuple())})
    write_certificates(store, record)

    def boom(*args, **kwargs):
        raise AssertionError("the stored certificates must be used")

    monkeypatch.setattr(stability.Certifier, "certify", boom)
    out = tmp_path / "reg.yaml"
    assert main(["export", str(run_dir), "--gamma", "700", "--out", str(out)]) == 0
    v = _load_verdicts(Regulator.load(out))
    stored = record.fitted.gain_sets[0]
    assert v["quadratic"].certified is stored.quadratic.certified is False
    assert v["quadratic"].margin == stored.quadratic.margin
    assert v["state_dependent_exact"].certified is True and "dwell_time" in v


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--gains", "1", "2", "3", "4"], "phase 1"),  # not stabilising: K1 < mgl
        ([], "give either a RUN_DIR or --gains"),
        (
            ["--gains", "108.76", "9.902", "58.118", "5.865", "--hysteresis", "-1"],
            "hysteresis must be >= 0",
        ),
        (["--gains", "108.76", "9.902", "58.118", "5.865", "--schedule"], "--schedule needs a RUN"),
        (["RUN", "--gains", "108.76", "9.902", "58.118", "5.865"], "exactly one"),
        (["RUN"], "--gamma is needed"),
        (["RUN", "--gamma", "300"], "--gamma must be one of the fitted"),
        (["RUN", "--qdot0", "0.9", "--gamma", "100"], "go with --gains"),
        (["NOWHERE"], "is not a run directory"),
        (
            ["--gains", "108.76", "9.902", "58.118", "5.865", "--out", "NOWHERE/x.yaml"],
            "does not exist",
        ),
    ],
)
def test_export_bad_input_is_one_line_and_exit_2(argv, match, run_dir, tmp_path, capsys):
    argv = [str(run_dir) if a == "RUN" else a.replace("NOWHERE", str(tmp_path / "x")) for a in argv]
    assert main(["export", *argv]) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("format: something-else\n", "format must be 'ankle-regulator/1'"),
        (f"format: {EXPORT_FORMAT}\ngains: {{K1: 1.0}}\n", "missing or malformed"),
        ("[unclosed\n", "not YAML or JSON"),
    ],
)
def test_load_refuses_what_is_not_a_regulator(tmp_path, text, match):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ValueError, match=match):
        Regulator.load(p)


@pytest.mark.slow
def test_export_of_a_run_with_its_schedule(run_dir, tmp_path):
    out = tmp_path / "reg.json"
    assert (
        main(
            [
                "export",
                str(run_dir),
                "--gamma",
                "700",
                "--schedule",
                "--dwell",
                "0.2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    reg = Regulator.load(out)
    s = reg.schedule
    assert s.qdot0 == (0.5, 0.9) and s.gains == (G400, G700) and s.symmetric
    doc = json.loads(out.read_text())
    assert doc["schedule"]["interpolant"] == "pchip" and doc["schedule"]["monotone"]
    v = _load_verdicts(reg)
    # the members run from a CQLF (γ = 400) to none (γ = 700): the box is not certified, and
    # every member has a dwell, the largest at the γ = 700 end
    assert v["schedule_box"].certified is False
    assert v["schedule_members"].certified and v["schedule_members"].value < 0.2
    reg.reset(qdot0=-0.5)
    assert reg.active_gains == G400
