"""The benchmark baselines are correct, not just fast: every tool's J against the reference."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


def _load(name: str):
    if str(BENCH) not in sys.path:
        sys.path.insert(0, str(BENCH))
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def bt():
    return _load("bench_tools")


@pytest.fixture(scope="module")
def run_all(bt):
    return _load("run_all")


@pytest.mark.slow
@pytest.mark.parametrize("gamma, qdot0", [(0.0, 0.9), (300.0, -0.8)])
def test_opti_transcription_is_ours(bt, gamma, qdot0):
    """The hand-written Opti is the same NLP as DirectSolver: same J and switch time."""
    from ocp import Collocation, DirectSolver, PendulumModel

    m = PendulumModel()
    ours = DirectSolver(m, Collocation(intervals=50)).solve(gamma, qdot0)
    opti = bt.OptiTranscription(m, 50).solve(gamma, qdot0, chain_start=True)
    assert ours.ok and opti.ok, (ours.message, opti.status)
    assert ours.stats.refinements == 0  # else ours answered on a refined mesh
    # both converge to IPOPT tol 1e-10 on the J_LQR-scaled problem: J agrees to that order
    assert abs(opti.J - ours.cost) / ours.cost < 1e-8
    assert abs(opti.t_switch - ours.t_switch) < 1e-6  # s; ts is a smooth function of the NLP


@pytest.mark.slow
def test_fit_gains_is_fit_regulator_dense(bt, run_all):
    """The benchmark's gain fit on any trajectory equals fitting.fit_regulator(dense)."""
    from fitting import fit_regulator
    from ocp import Collocation, DirectSolver, PendulumModel

    solver = DirectSolver(PendulumModel(), Collocation(intervals=20))
    res = [solver.solve(200.0, v) for v in (0.9, -0.9)]
    ref = fit_regulator(res, quadrature="dense")
    cases = [
        bt.CaseResult(r.problem.gamma, r.problem.qdot0, r.cost, r.ok, r.t_switch, r) for r in res
    ]
    got = run_all.fit_gains(cases)
    want = np.array([ref.gains.K1, ref.gains.D1, ref.gains.K2, ref.gains.D2])
    # the same quadrature of the same interpolant: agreement to rounding of the normal equations
    np.testing.assert_allclose(got, want, rtol=1e-9)


def _sampled_data_lqr(model, N: int, qdot0: float) -> float:
    """Exact optimum of the piecewise-constant-control problem at γ = 0 (zero-order hold,
    Riccati recursion from the terminal J1 cost-to-go), the analytic anchor of rockit-std."""
    import scipy.linalg

    from ocp import PendulumModel

    assert isinstance(model, PendulumModel)
    h = 5.0 / N
    Bv = model.B * model.mg  # control v = u / mg
    M = scipy.linalg.expm(np.block([[model.A, Bv], [np.zeros((1, 3))]]) * h)
    Ad, Bd = M[:2, :2], M[:2, 2:]
    S = model.lqr(0.0).P
    for _ in range(N):
        S = Ad.T @ S @ Ad - Ad.T @ S @ Bd @ np.linalg.solve(h + Bd.T @ S @ Bd, Bd.T @ S @ Ad)
    x0 = np.array([0.0, qdot0])
    return float(x0 @ S @ x0)


@pytest.mark.slow
def test_rockit_standard_against_sampled_data_lqr(bt):
    """rockit's standard formulation solves its own problem (RK4 error O(N⁻⁴) against the exact
    sampled-data optimum) and its J error against the continuous optimum falls as N⁻²."""
    pytest.importorskip("rockit")
    from ocp import PendulumModel

    m = PendulumModel()
    J_cont = m.lqr(0.0).cost(0.9)
    err_d, err_c = [], []
    for N in (50, 100):
        r = bt.RockitStandard(m, N).solve(0.0, 0.9)
        assert r.ok, r.status
        Jd = _sampled_data_lqr(m, N, 0.9)
        err_d.append(abs(r.J - Jd) / Jd)
        err_c.append(abs(r.J - J_cont) / J_cont)
    # RK4 (one step per interval, ω h = 0.44 at N = 50): global error O(h⁴); halving h
    # divides it by ~16 (8..32 allows the next-order term)
    assert 8 < err_d[0] / err_d[1] < 32
    # zero-order hold against the continuous optimum: O(h²), halving h divides it by ~4
    assert 3 < err_c[0] / err_c[1] < 5
    assert err_d[0] < 0.1 * err_c[0]  # the discretisation, not the solve, makes its error


def test_bad_repeat_exits_2(run_all, tmp_path, capsys):
    assert run_all.main(["--out", str(tmp_path), "--repeat", "0"]) == 2
    assert "--repeat must be >= 1, got 0" in capsys.readouterr().err


@pytest.mark.slow
def test_quick_mode(bt, run_all, tmp_path):
    assert run_all.main(["--out", str(tmp_path), "--quick"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    errors = summary["errors"]
    tools = ["ours", "ours-each", "opti", "bvp"]
    tools += ["rockit", "rockit-std"] if summary["rockit"] else []
    assert sorted(errors) == sorted(tools)
    for tool in ("ours", "ours-each", "opti", "rockit", "bvp"):
        if tool in errors:
            # matched transcriptions and the indirect solve: the reference's own accuracy
            # (our refinement gate, 1e-7) bounds the disagreement; MATCH_TOL = 1e-6 is stated
            assert errors[tool] <= bt.MATCH_TOL, (tool, errors[tool])
    if "rockit-std" in errors:
        # piecewise-constant control: O(N⁻²) error, 1.6e-2 at N = 50 (γ = 0, stated)
        assert 1e-3 < errors["rockit-std"] < 3e-2
    rows = summary["pareto"]
    opti = sorted((r for r in rows if r["tool"] == "opti"), key=lambda r: r["mesh"])
    # the error of a fixed mesh falls with N (Radau 5, smooth solution per phase)
    assert [r["J_err"] for r in opti] == sorted((r["J_err"] for r in opti), reverse=True)
    assert all(np.isfinite(r["gain_err"]) for r in rows)
    png = tmp_path / "pareto.png"
    assert 1_000 < png.stat().st_size <= 200_000
    text = (tmp_path / "RESULTS.md").read_text(encoding="utf-8")
    for tool in tools:
        assert f"| {tool} |" in text
    assert "nproc" in text and "CasADi" in text
