"""The typed records of a run's analysis: JSON round trips (non-finite numbers included), the
losslessness of the certificate records against :mod:`stability`'s own summary, and the one study
selection of a config."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from experiments.config import parse_config
from experiments.records import (
    CertificateSet,
    CertificatesRecord,
    ClosedLoopRecord,
    FitRecord,
    Gains,
    PhaseRecord,
    StudySelection,
    _float,
    model_points,
    read_certificates,
    read_closed_loop,
    read_fits,
    write_certificates,
    write_closed_loop,
    write_fits,
)
from experiments.store import RunStore
from experiments.sweep import plan
from ocp import to_jsonable

BASE = {
    "name": "records",
    "sweep": {"gamma": [0, 700], "qdot0": [0.9, -0.9]},
    "fits": [{"name": "pm", "qdot0": [0.9, -0.9]}],
    "executor": {"kind": "serial"},
}


def _store(tmp_path, config: dict | None = None) -> RunStore:
    return RunStore.create(tmp_path / "run", parse_config(config or BASE))


def _same(a, b) -> bool:
    """Equality with NaN equal to NaN (dataclass ``==`` says NaN != NaN)."""
    if dataclasses.is_dataclass(a) and type(a) is type(b):
        return all(_same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


def _strict(text: str):
    def reject(token):
        raise AssertionError(f"non-standard JSON constant {token}")

    return json.loads(text, parse_constant=reject)


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_number_encoding_round_trips(x):
    encoded = json.loads(json.dumps(to_jsonable(x), allow_nan=False))
    back = _float(encoded)
    assert (math.isnan(back) and math.isnan(x)) or back == x


def _phase(k: float) -> PhaseRecord:
    return PhaseRecord(
        K=k,
        D=2.0,
        rms_residual=1e-6,
        ise=math.inf,
        r_squared=math.nan,
        t_span=(0.0, 0.25),
        duration=0.25,
        n_nodes=360,
    )


def test_fit_records_round_trip_through_strict_json(tmp_path):
    store = _store(tmp_path)
    ok = FitRecord(
        group="pm",
        gamma=700.0,
        delta=0.0,
        model=(("m", 16.5),),
        qdot0=(0.9, -0.9),
        method="torque",
        status="ok",
        message="linear least squares",
        gains=Gains(108.7, 11.2, 58.1, 6.8),
        rms_residual=1e-3,
        trajectory_rms=math.nan,
        quadrature="collocation",
        t_switch=(0.2, 0.2),
        phase1=_phase(108.7),
        phase2=_phase(58.1),
    )
    failed = FitRecord.failed(
        "pm", 0.0, 0.0, (), (0.9, -0.9), "time", "no optimal trajectory: g0_v+0p9_d0: not computed"
    )
    write_fits(store, [ok, failed])
    text = (store.root / "fits.json").read_text()
    _strict(text)  # NaN and inf are strings, not the non-standard tokens
    assert _same(read_fits(store), [ok, failed])
    assert not _same(read_fits(store), [ok, ok])  # the comparison can fail
    assert ok.ok and not failed.ok and failed.gains is None


def test_certificate_records_keep_everything_the_certifier_reports(tmp_path):
    from stability import certify_gain_sets

    sweep = certify_gain_sets(
        # Table II at γ = 700, and a pair of modes that is not stabilizing (K1 < m g l)
        {700.0: [108.76, 9.902, 58.118, 5.865], 1.0: [50.0, 10.0, 60.0, 5.0]},
        expectations=[{"certificate": "quadratic", "certified": False}],
    )
    fitted = CertificateSet.from_sweep(sweep)
    # lossless: the record writes back exactly the certifier's JSON summary
    assert to_jsonable(fitted.to_json()) == sweep.summary()
    assert [g.label for g in fitted.gain_sets] == ["1.0", "700.0"]  # increasing γ
    bad = fitted.gain_sets[0]
    assert bad.quadratic.status == "not stabilizing" and math.isnan(bad.quadratic.tmin)
    assert not bad.quadratic.decided
    record = CertificatesRecord(fit_group="pm", fitted=fitted, paper=None, passed=sweep.passed)
    store = _store(tmp_path)
    write_certificates(store, record)
    _strict((store.root / "certificates.json").read_text())
    assert _same(read_certificates(store), record)
    assert record.expectations_passed is sweep.passed


def test_expectations_passed_is_none_without_expectations():
    empty = CertificateSet(rate_bound=0.0, gain_sets=(), expectations=(), passed=True)
    assert CertificatesRecord("pm", empty, None, passed=True).expectations_passed is None
    # nothing to certify is a failure, with or without expectations
    nothing = CertificatesRecord("pm", None, None, passed=False, message="no successful fit")
    assert nothing.expectations_passed is False


def test_closed_loop_records_round_trip(tmp_path):
    from fitting import SwitchedGains, simulate
    from ocp import PendulumModel

    model = PendulumModel()
    # a horizon too short to settle: settling time inf, and no reference: gap NaN
    sim = simulate(model, SwitchedGains.from_lqr(model), qdot0=0.5, horizon=0.3)
    rec = ClosedLoopRecord.from_simulation(sim, gamma=0.0, saturated=False, nonlinear=False)
    assert rec.settling_time == math.inf and math.isnan(rec.gap)
    assert rec.gains.as_list() == [float(g) for g in sim.gains.as_tuple()]
    store = _store(tmp_path)
    write_closed_loop(store, {f"{rec.key}_t": sim.t}, [rec])
    arrays, (back,) = read_closed_loop(store)
    assert np.array_equal(arrays["g0_t"], sim.t)
    assert back.settling_time == math.inf and math.isnan(back.gap)
    assert _same(back, rec) and back.key == "g0"


def test_records_of_another_layout_are_refused_by_file_name(tmp_path):
    store = _store(tmp_path)
    store.write_json("fits.json", [{"group": "pm", "gamma": 0.0}])
    with pytest.raises(ValueError, match=r"fits.json does not hold the records"):
        read_fits(store)
    store.write_arrays("closed_loop.npz", {}, meta=[{"gamma": 0.0, "gains": [1, 2, 3, 4]}])
    with pytest.raises(ValueError, match=r"closed_loop.npz does not hold the records"):
        read_closed_loop(store)


def test_study_selection_is_the_first_point_of_the_sweep():
    cfg = parse_config(
        {
            **BASE,
            "model": {"l": 0.5},
            "sweep": {
                "gamma": [700, 0],
                "qdot0": [-0.9, 0.9],
                "delta": [0.5, 0.0],
                "model": {"m": [18.0, 16.5]},
            },
        }
    )
    study = StudySelection.of(cfg)
    assert study.model == model_points(cfg)[0] == (("l", 0.5), ("m", 18.0))
    assert study.delta == 0.5 and study.gammas == (0.0, 700.0) and study.impact == 0.9
    assert study.plant().m == 18.0 and study.plant().l == 0.5
    assert study.describe() == "l = 0.5, m = 18, δ = 0.5"
    # its cases are the sweep's cases at that point
    ids = {i for chain in plan(cfg) for i in chain.case_ids}
    assert {study.case_id(g, v) for g in study.gammas for v in (0.9, -0.9)} <= ids
    assert StudySelection.of(parse_config(BASE)).describe() == "δ = 0"


@pytest.mark.parametrize(
    ("extra", "group", "impact"),
    [
        ({}, "pm", 0.9),  # the only group on more than one impact
        ({"closed_loop": {"fit": "one", "qdot0": -0.9}}, "one", -0.9),
        ({"certificates": {"fit": "one"}, "closed_loop": {"fit": "pm", "qdot0": 0.9}}, "one", 0.9),
    ],
)
def test_study_selection_fit_group_and_impact(extra, group, impact):
    cfg = parse_config({**BASE, "fits": [*BASE["fits"], {"name": "one", "qdot0": [-0.9]}], **extra})
    study = StudySelection.of(cfg)
    assert (study.fit_group, study.impact) == (group, impact)
