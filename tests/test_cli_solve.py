"""``ankle solve``: the JSON contract and bad input (one line, exit code 2)."""

from __future__ import annotations

import json

import pytest

from experiments.cli import main


def _run(capsys, *argv):
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse's own errors exit through the parser
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.slow
def test_json_keys(capsys, model):
    code, out, _ = _run(capsys, "solve", "--gamma", "0", "--qdot0", "0.9", "--json")
    assert code == 0
    data = json.loads(out)
    for key in (
        "status",
        "cost",
        "cost_terms",
        "peak_torque",
        "peak_power",
        "iterations",
        "solve_time_s",
    ):
        assert key in data, key
    assert set(data["cost_terms"]) >= {"cop", "com", "power"}
    assert data["status"] == "optimal"
    # γ = 0 is J1: the LQR closed form (the gates certify ~1e-9)
    assert data["cost"] == pytest.approx(model.lqr().cost(0.9), rel=1e-8)
    assert data["peak_torque"] == pytest.approx(model.lqr().D * 0.9, rel=1e-6)


def test_unrecoverable_is_an_answer(capsys):
    """Beyond the capture bound there is no solution: a status, exit code 1 as in 'ankle run'
    (where such a case counts as not optimal), not an error."""
    code, out, _ = _run(capsys, "solve", "--gamma", "0", "--qdot0", "-0.9", "--box", "--json")
    data = json.loads(out)
    assert code == 1 and data["status"] == "unrecoverable" and data["cost"] == "nan"
    assert "capture bound" in data["message"]


@pytest.mark.slow
def test_cross_check(capsys):
    code, out, _ = _run(
        capsys, "solve", "--gamma", "300", "--qdot0", "0.9", "--cross-check", "--json"
    )
    data = json.loads(out)
    assert code == 0 and data["cross_check"]["agree"] is True, data["cross_check"]


@pytest.mark.slow
def test_text_output(capsys):
    code, out, _ = _run(capsys, "solve", "--gamma", "100", "--qdot0", "0.5")
    assert code == 0 and "status       optimal" in out and "peak power" in out


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--gamma", "-1", "--qdot0", "0.9"], "--gamma must be >= 0"),
        (["--gamma", "x", "--qdot0", "0.9"], "argument --gamma: not a number: 'x'"),
        (["--gamma", "0", "--qdot0", "0.9", "--delta", "-1"], "--delta must be > -1"),
        (["--gamma", "0", "--qdot0", "nan"], "--qdot0 must satisfy"),
        (["--gamma", "0", "--qdot0", "0.9", "--horizon", "0"], "--horizon must be >= 0.1"),
        (["--gamma", "0", "--qdot0", "0.9", "--intervals", "1"], "--intervals must be"),
        (["--gamma", "0"], "required: --qdot0"),
    ],
)
def test_bad_arguments(capsys, argv, words):
    code, _, err = _run(capsys, "solve", *argv)
    assert code == 2
    assert words in err and len(err.strip().splitlines()) == 1, err


# -- trajectories out --------------------------------------------------------------------------
@pytest.mark.slow
def test_lqr_trajectory_to_npz_csv_json(capsys, model, tmp_path):
    """gamma = 0 is J1, whose optimal control is the LQR feedback u = K q + D qdot (eq. 6): the
    written trajectory must satisfy it, and the three formats must carry the same numbers."""
    import numpy as np

    npz, csv_path, png = tmp_path / "t.npz", tmp_path / "t.csv", tmp_path / "t.png"
    code, out, err = _run(
        capsys,
        "solve",
        "--gamma",
        "0",
        "--qdot0",
        "0.5",
        "--out",
        str(npz),
        "--plot",
        str(png),
        "--json",
        "--series",
    )
    assert code == 0, err
    data = json.loads(out)
    saved = np.load(npz)
    lqr = model.lqr()
    u_lqr = lqr.K * saved["q"] + lqr.D * saved["qdot"]
    # the collocation solution reproduces the closed form to the gate tolerances (~1e-6 relative)
    assert np.max(np.abs(saved["u"] - u_lqr)) <= 1e-5 * np.max(np.abs(u_lqr))
    np.testing.assert_array_equal(saved["x_cop"], saved["u"] / model.mg)  # eq. (2), exactly
    np.testing.assert_array_equal(saved["power"], saved["qdot"] * saved["u"])
    assert saved["t"][0] == 0.0 and saved["qdot"][0] == 0.5
    meta = json.loads(str(saved["meta"]))
    assert meta["status"] == "optimal" and meta["units"]["u"] == "N·m"
    assert data["series"]["u"] == saved["u"].tolist()  # same numbers, no rounding in JSON
    assert png.stat().st_size > 0 and png.read_bytes()[:4] == b"\x89PNG"

    code, _, _ = _run(capsys, "solve", "--gamma", "0", "--qdot0", "0.5", "--out", str(csv_path))
    assert code == 0
    lines = csv_path.read_text(encoding="utf-8").splitlines()
    header = next(line for line in lines if not line.startswith("#"))
    assert header.split(",")[:5] == ["t [s]", "q [rad]", "qdot [rad/s]", "u [N·m]", "x_cop [m]"]
    table = np.loadtxt(csv_path, delimiter=",", comments="#", skiprows=lines.index(header) + 1)
    np.testing.assert_array_equal(table[:, 3], saved["u"])  # repr() round-trips a float
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv", "t.npz", "t.png"]  # no temp


def test_no_trajectory_no_file(capsys, tmp_path):
    """An unrecoverable impact has no trajectory: nothing is written, and stderr says so."""
    out_file = tmp_path / "t.npz"
    code, out, err = _run(
        capsys, "solve", "--gamma", "0", "--qdot0", "-0.9", "--box", "--out", str(out_file)
    )
    assert code == 1 and "status       unrecoverable" in out
    assert "no trajectory written" in err and not out_file.exists()


@pytest.mark.slow
def test_warns_when_x_cop_leaves_the_foot(capsys, model):
    """The unconstrained LQR at qdot0 = 0.9 needs x_cop = D qdot0 / mg beyond the toe d1
    (its largest admissible impact is lqr.max_qdot0 = 0.74 rad/s)."""
    assert model.lqr().max_qdot0 < 0.9
    code, _, err = _run(capsys, "solve", "--gamma", "0", "--qdot0", "0.9")
    assert code == 0 and "warning: x_cop reaches" in err and "beyond the toe" in err
    code, _, err = _run(capsys, "solve", "--gamma", "0", "--qdot0", "0.5")
    assert code == 0 and err == ""
