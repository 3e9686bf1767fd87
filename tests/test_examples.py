"""Every script in examples/ runs, says what it promises and agrees with independent anchors."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from fitting import PAPER_TABLE_II
from ocp import PendulumModel

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
#: the scripts print 6 significant digits
PRINTED = 1e-5


def _run(script: str, *argv: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    env["MPLBACKEND"] = "Agg"
    return subprocess.run(
        [sys.executable, str(EXAMPLES / script), *argv],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=600,
    )


def test_every_example_is_tested_and_documented():
    scripts = {p.name for p in EXAMPLES.glob("*.py")}
    tested = set(re.findall(r'"(\w+\.py)"', Path(__file__).read_text()))
    assert scripts <= tested, scripts - tested
    readme = (EXAMPLES / "README.md").read_text()
    assert all(s in readme for s in scripts), scripts


@pytest.mark.slow
def test_solve_and_plot(tmp_path):
    png = tmp_path / "out.png"
    p = _run("solve_and_plot.py", str(png), "--gamma", "0", "--qdot0", "0.9", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # gamma = 0 is J1: the LQR closed form (6) is the anchor
    J = float(re.search(r"J2 = (\S+),", p.stdout).group(1))
    assert J == pytest.approx(PendulumModel().lqr().cost(0.9), rel=PRINTED)


@pytest.mark.slow
def test_solve_and_plot_default_output_is_a_temporary_file(tmp_path):
    p = _run("solve_and_plot.py", "--gamma", "300", cwd=tmp_path)
    assert p.returncode == 0 and "status: optimal" in p.stdout, p.stderr
    out = Path(re.search(r"plot: (.+)", p.stdout).group(1))
    assert out.is_file() and tmp_path not in out.parents and not list(tmp_path.iterdir())


@pytest.mark.slow
def test_gamma_sweep(tmp_path):
    gammas = ["0", "100", "700"]
    p = _run("gamma_sweep.py", *gammas, "--qdot0", "0.9", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    rows = [line.split() for line in p.stdout.splitlines()[1:]]
    assert [r[0] for r in rows] == gammas and all(r[1] == "optimal" for r in rows)
    J = [float(r[2]) for r in rows]
    power = [float(r[3]) for r in rows]
    lqr = PendulumModel().lqr()
    assert J[0] == pytest.approx(lqr.cost(0.9), rel=PRINTED)  # gamma = 0 is the LQR (6)
    assert power[0] == pytest.approx(lqr.D * 0.9**2, rel=PRINTED)  # its peak at t = 0
    # the integrand of J2 grows with gamma, so its minimum does; the power weight lowers the
    # peak power (the paper's point)
    assert J == sorted(J) and power[-1] < power[0]


@pytest.mark.slow
@pytest.mark.parametrize(
    "gains, verdict",
    [
        ([], "stable"),  # the paper's gains at gamma = 700: stable under the sign rule
        (["100", "10", "50", "5"], "not stabilizing"),  # K2 < mgl: phase 2 alone diverges
    ],
)
def test_certify_your_gains(gains, verdict, tmp_path):
    p = _run("certify_your_gains.py", *gains, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    shown = PAPER_TABLE_II[700].as_tuple() if not gains else tuple(map(float, gains))
    assert "gains K1={:g} D1={:g} K2={:g} D2={:g}".format(*shown) in p.stdout
    line = next(x for x in p.stdout.splitlines() if "sign rule" in x)
    assert line.rsplit(": ", 1)[1] == verdict, p.stdout


@pytest.mark.slow
def test_certify_your_gains_refuses_three_gains(tmp_path):
    p = _run("certify_your_gains.py", "1", "2", "3", cwd=tmp_path)
    assert p.returncode == 2 and "four gains" in p.stderr


@pytest.mark.slow
def test_robot_regulator(tmp_path):
    from fitting import Regulator

    out = tmp_path / "reg.json"
    p = _run("robot_regulator.py", str(out), "--qdot0", "0.9", cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "5000 samples at 1000 Hz" in p.stdout and "identically" in p.stdout
    reg = Regulator.load(out)
    assert reg.gains == PAPER_TABLE_II[700]
    assert reg.u_max == pytest.approx(PendulumModel().u_max, rel=1e-15)  # eq. (11), exported


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="needs mujoco")
def test_mujoco_push(tmp_path):
    p = _run("mujoco_push.py", "--impulse", "8", "--seconds", "2", cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "survived" in p.stdout and "push 8 N·s" in p.stdout
