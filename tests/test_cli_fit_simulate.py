"""``ankle fit`` and ``ankle simulate``."""

from __future__ import annotations

import json

import pytest

import experiments.commands.fit as fit_cmd
from experiments.cli import main
from fitting import PAPER_TABLE_II, simulate
from fitting.testing import lqr_result
from ocp.model import PendulumModel
from ocp.result import J2Problem, SolveStatus, empty_result

MODEL = PendulumModel()
LQR = MODEL.lqr()


class FakeSolver:
    """Stands in for the direct solver: the exact J1 optimum for gamma = 0, failure otherwise."""

    def solve(self, gamma, qdot0, delta=0.0):
        if gamma == 0.0:
            return lqr_result(MODEL, qdot0, delta=delta)
        return empty_result(
            J2Problem(gamma=gamma, qdot0=qdot0),
            SolveStatus.SOLVER_FAILED,
            "IPOPT: maximum iterations",
        )


def run_cli(capsys, *argv):
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse errors
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


# -- simulate ----------------------------------------------------------------------------------
def test_simulate_json(capsys):
    code, out, _ = run_cli(
        capsys,
        "simulate",
        "--gains",
        "108.76",
        "9.902",
        "58.118",
        "5.865",
        "--qdot0",
        "0.9",
        "--json",
    )
    assert code == 0
    data = json.loads(out)
    for key in ("peak_torque", "peak_power", "settling_time", "tipped", "cost"):
        assert key in data
    assert data["tipped"] is False
    lib = simulate(MODEL, PAPER_TABLE_II[700], qdot0=0.9).metrics
    assert data["peak_torque"] == pytest.approx(lib.peak_torque, rel=1e-12)  # same computation


def test_simulate_options_and_text(capsys):
    code, out, _ = run_cli(
        capsys,
        "simulate",
        "--lqr",
        "--qdot0",
        "0.9",
        "--saturate",
        "--nonlinear",
        "--noise",
        "0.01",
        "--noise-rate",
        "200",
        "--horizon",
        "2",
        "--json",
    )
    assert code == 0 and json.loads(out)["seed"] == 0
    code, out, _ = run_cli(capsys, "simulate", "--lqr", "--qdot0", "0.9")
    assert code == 0 and "tipped" in out and "yes" in out  # LQR x_cop leaves the toe at 0.9
    code, out, _ = run_cli(
        capsys, "simulate", "--paper-gains", "700", "--pulse", "500", "0.01", "--json"
    )
    assert code == 0 and json.loads(out)["pulse"]["force"] == 500.0


def test_simulate_bad_input(capsys):
    code, _, err = run_cli(
        capsys, "simulate", "--gains", "10", "9.9", "58", "5.9", "--qdot0", "0.9"
    )
    assert code == 2 and "K1 = 10" in err and err.count("\n") == 1  # one line
    code, _, err = run_cli(capsys, "simulate", "--lqr")
    assert code == 2 and "no impact" in err
    code, _, err = run_cli(capsys, "simulate", "--paper-gains", "200", "--qdot0", "0.9")
    assert code == 2 and "--paper-gains must be one of" in err
    code, _, _ = run_cli(capsys, "simulate", "--qdot0", "0.9")  # no controller given
    assert code == 2


# -- fit ---------------------------------------------------------------------------------------
def test_fit_json_with_a_solver(capsys, monkeypatch):
    monkeypatch.setattr(fit_cmd, "make_solver", lambda model: FakeSolver())
    code, out, _ = run_cli(
        capsys, "fit", "--gamma", "0", "--qdot0", "0.9", "--qdot0", "-0.9", "--json"
    )
    assert code == 0
    data = json.loads(out)
    for key in ("K1", "D1", "K2", "D2", "rms_residual"):
        assert key in data
    # exact J1 optimum: the fit gives eq. (6) back (rounding)
    assert data["K1"] == pytest.approx(LQR.K, rel=1e-9)
    assert data["D2"] == pytest.approx(LQR.D, rel=1e-9)
    assert data["qdot0"] == [0.9, -0.9]
    code, out, _ = run_cli(capsys, "fit", "--gamma", "0", "--qdot0", "0.5")
    assert code == 0 and "phase" in out


def test_fit_errors(capsys, monkeypatch):
    monkeypatch.setattr(fit_cmd, "make_solver", lambda model: FakeSolver())
    code, _, err = run_cli(capsys, "fit", "--gamma", "100", "--qdot0", "0.9")
    assert code == 1 and "no optimal trajectory" in err
    code, _, err = run_cli(capsys, "fit", "--gamma", "-1", "--qdot0", "0.9")
    assert code == 2 and "--gamma must be >= 0" in err
    code, _, err = run_cli(capsys, "fit", "--gamma", "0", "--qdot0", "0")
    assert code == 2 and "--qdot0 must be nonzero" in err
    code, _, err = run_cli(capsys, "fit", "--gamma", "0", "--qdot0", "0.9", "--delta", "-2")
    assert code == 2 and "delta" in err
    monkeypatch.setattr(fit_cmd, "make_solver", lambda model: None)
    code, _, err = run_cli(capsys, "fit", "--gamma", "0", "--qdot0", "0.9")
    assert code == 1 and "not available" in err


@pytest.mark.slow
def test_fit_with_the_direct_solver(capsys):
    code, out, _ = run_cli(
        capsys, "fit", "--gamma", "400", "--qdot0", "0.9", "--qdot0", "-0.9", "--json"
    )
    assert code == 0
    data = json.loads(out)
    # Table II, gamma = 400, with the tolerances
    assert data["K1"] == pytest.approx(110.51, rel=0.01)
    assert data["D1"] == pytest.approx(9.94, rel=0.02)
    assert data["K2"] == pytest.approx(61.25, rel=0.03)
    assert data["D2"] == pytest.approx(9.222, rel=0.10)


# -- simulate: capture bound and time series ---------------------------------------------------
@pytest.mark.parametrize("side", [0, 1])
@pytest.mark.parametrize("factor", [0.99, 1.01])
def test_simulate_capture_bound(capsys, side, factor):
    """With the torque clipped to the foot (11), an impact inside the capture bound
    (-omega d2/l, omega d1/l) is simulated; one just outside it is not capturable at t = 0:
    exit 1 and a sentence, not a table of zeros."""
    qdot0 = factor * MODEL.capture_bounds()[side]
    code, out, _ = run_cli(
        capsys,
        "simulate",
        "--paper-gains",
        "700",
        "--qdot0",
        repr(qdot0),
        "--saturate",
        "--horizon",
        "3",
    )
    if factor < 1:
        assert code == 0 and "peak torque" in out and "not capturable" not in out
    else:
        assert code == 1 and "initial state not capturable" in out
        assert "peak torque" not in out and len(out.splitlines()) == 1
    code, out, _ = run_cli(
        capsys,
        "simulate",
        "--paper-gains",
        "700",
        "--qdot0",
        repr(qdot0),
        "--saturate",
        "--horizon",
        "3",
        "--json",
    )
    data = json.loads(out)
    assert data["capturable"] is (factor < 1)
    if factor > 1:
        assert data["peak_torque"] == "nan" and data["status"] == "fell"


def test_simulate_series_out(capsys, tmp_path):
    """The written LQR run obeys its own law u = K q + D qdot (eq. 6; no noise, no delay, so
    the measured velocity is the true one) and x_cop = u / mg (eq. 2)."""
    import numpy as np

    npz, csv_path = tmp_path / "s.npz", tmp_path / "s.csv"
    code, out, err = run_cli(
        capsys,
        "simulate",
        "--lqr",
        "--qdot0",
        "0.5",
        "--horizon",
        "3",
        "--out",
        str(npz),
        "--json",
        "--series",
    )
    assert code == 0, err
    s = np.load(npz)
    np.testing.assert_array_equal(s["qdot_measured"], s["qdot"])
    u = LQR.K * s["q"] + LQR.D * s["qdot"]
    np.testing.assert_allclose(s["u"], u, rtol=1e-12, atol=1e-12)  # the same formula, rounding
    np.testing.assert_array_equal(s["x_cop"], s["u"] / MODEL.mg)
    series = json.loads(out)["series"]
    assert len(series["t"]) == s["t"].size and series["units"]["power"] == "W"
    code, _, _ = run_cli(
        capsys,
        "simulate",
        "--lqr",
        "--qdot0",
        "0.5",
        "--horizon",
        "3",
        "--out",
        str(csv_path),
        "--plot",
        str(tmp_path / "s.svg"),
    )
    assert code == 0
    lines = csv_path.read_text(encoding="utf-8").splitlines()
    header = next(i for i, line in enumerate(lines) if not line.startswith("#"))
    assert lines[header].startswith("t [s],q [rad],qdot [rad/s],u [N·m]")
    table = np.loadtxt(csv_path, delimiter=",", comments="#", skiprows=header + 1)
    np.testing.assert_array_equal(table[:, 0], s["t"])
    assert (tmp_path / "s.svg").read_text().lstrip().startswith("<?xml")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.csv", "s.npz", "s.svg"]


def test_simulate_text_units(capsys):
    code, out, _ = run_cli(capsys, "simulate", "--paper-gains", "700", "--qdot0", "0.9")
    assert code == 0 and "N·m" in out and "Nm" not in out.replace("N·m", "")
