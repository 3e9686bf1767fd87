"""The similarity map of the linear unconstrained J2 (x -> r x, γ -> γ r²) against direct
solves, its guards, and the sweep engine that uses it (plan, derived cases, worker count)."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest
import yaml

from experiments.config import parse_config
from experiments.pipeline import stored_result
from experiments.store import RunStore
from experiments.sweep import (
    POOL_BREAK_EVEN_SOLVES,
    Chain,
    SimilarChain,
    plan,
    run_chain,
    run_sweep,
    similarity_enabled,
    worker_count,
)
from ocp import Collocation, DirectSolver, OCPResult, PendulumModel, SolveStatus
from ocp._similarity import reference_gamma, scale_result

#: a coarse mesh keeps each solve fast; the map is exact on any mesh
METHOD = Collocation(intervals=20)


@pytest.fixture(scope="module")
def solver() -> DirectSolver:
    return DirectSolver(PendulumModel(), METHOD)


def _derived_and_direct(solver, gamma, qdot0, qdot_ref, delta=0.0):
    ref = solver.solve(reference_gamma(gamma, qdot0, qdot_ref), qdot_ref, delta)
    derived = scale_result(ref, solver.problem(gamma, qdot0, delta), source="case ref")
    return derived, solver.solve(gamma, qdot0, delta)


@pytest.mark.parametrize(
    "gamma, qdot0, qdot_ref, delta",
    [
        (300.0, 0.9, 0.5, 0.0),  # r > 1: the reference γ is smaller
        (300.0, 0.5, 0.9, 0.0),  # r < 1
        (700.0, -0.8, 0.9, 0.0),  # r < 0: the mirror image as well
        (150.0, -0.3, -0.7, 0.4),  # both negative, with a com weight
        (0.0, 0.6, 0.9, 0.0),  # J1: the LQR scales too
    ],
)
def test_derived_result_equals_direct_solve(solver, gamma, qdot0, qdot_ref, delta):
    derived, direct = _derived_and_direct(solver, gamma, qdot0, qdot_ref, delta)
    assert direct.status is SolveStatus.OPTIMAL and derived.status is SolveStatus.OPTIMAL
    # the two are the same NLP in scaled variables, each solved to IPOPT's tol = 1e-10 on the
    # scaled cost: J agrees far below 1e-9 (measured ~1e-13)
    assert derived.cost == pytest.approx(direct.cost, rel=1e-9)
    for a, b in zip(
        (derived.cost_terms.cop, derived.cost_terms.com, derived.cost_terms.power),
        (direct.cost_terms.cop, direct.cost_terms.com, direct.cost_terms.power),
        strict=True,
    ):
        # each term to 1e-9 of J (a term may be zero: com at δ = 0, power at γ = 0)
        assert abs(a - b) <= 1e-9 * direct.cost
    # the switch time is a primal variable of the NLP: to its solver precision, 1e-8 s
    assert derived.t_switch == pytest.approx(direct.t_switch, abs=1e-8)
    # the states are primal variables too: 1e-8 of their scale
    assert np.max(np.abs(derived.x - direct.x)) <= 1e-8 * np.max(np.abs(direct.x))
    assert np.max(np.abs(derived.costates - direct.costates)) <= 1e-6 * np.max(
        np.abs(direct.costates)
    )
    assert derived.peak_torque == pytest.approx(direct.peak_torque, rel=1e-7)
    assert derived.peak_power == pytest.approx(direct.peak_power, rel=1e-7)
    # the gates measure the same solution: same names, same verdicts; their values are
    # residuals of the solve, equal to their leading digits (solver noise below them)
    assert [g.name for g in derived.gates] == [g.name for g in direct.gates]
    assert [g.passed for g in derived.gates] == [g.passed for g in direct.gates]
    for a, b in zip(derived.gates, direct.gates, strict=True):
        assert a.value == pytest.approx(b.value, rel=0.05, abs=1e-3 * a.tol)
    # the quadrature and the grid move only with the switch time (see above); the interpolant
    # is mapped with the arrays
    np.testing.assert_allclose(derived.quad_t, direct.quad_t, rtol=0, atol=1e-8)
    td = np.linspace(0.0, METHOD.horizon, 301)
    xd, ud = derived(td)
    xe, ue = direct(td)
    assert np.max(np.abs(xd - xe)) <= 1e-8 * np.max(np.abs(xe))
    assert np.max(np.abs(ud - ue)) <= 1e-6 * np.max(np.abs(ue))
    assert "obtained by similarity from case ref" in derived.message
    assert derived.stats.iterations == 0 and derived.problem == direct.problem


def test_derived_warm_start_restarts_the_solver_in_place(solver):
    """The mapped primal and dual values are a solution of the target's NLP: restarting
    IPOPT from them converges at once."""
    derived, direct = _derived_and_direct(solver, 400.0, -0.7, 0.9)
    again = solver.solve(400.0, -0.7, warm_start=derived)
    assert again.ok
    # IPOPT stops within a few iterations of a KKT point (a cold start takes ~10+)
    assert again.stats.iterations <= 3
    assert again.cost == pytest.approx(direct.cost, rel=1e-9)  # as above


def test_derived_result_round_trips(solver):
    derived, _ = _derived_and_direct(solver, 250.0, 0.4, 0.9)
    back = OCPResult.from_payload(*derived.to_payload())
    assert back.cost == derived.cost and back.message == derived.message
    t = np.linspace(0.0, 5.0, 50)
    np.testing.assert_array_equal(back(t)[0], derived(t)[0])


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"box": True}, "without box"),
        ({"nonlinear": True}, "without box"),
        ({"gamma_shift": 1.0}, r"needs gamma \* r\^2"),
        ({"delta": 0.2}, "same model and delta"),
    ],
)
def test_scale_result_refuses_a_map_that_does_not_hold(solver, kwargs, words):
    ref = solver.solve(100.0, 0.9)
    p = solver.problem(100.0 * 4.0 + kwargs.get("gamma_shift", 0.0), 0.45, kwargs.get("delta", 0))
    if kwargs.get("box") or kwargs.get("nonlinear"):
        from dataclasses import replace

        p = replace(p, box=kwargs.get("box", False), nonlinear=kwargs.get("nonlinear", False))
    with pytest.raises(ValueError, match=words):
        scale_result(ref, p)


CONFIG = """
    name: sim
    ocp: {{intervals: 12, box: {box}}}
    sweep:
      gamma: [0, 200, 400]
      qdot0: [0.3, -0.3, 0.6]
      delta: [0.0, 0.5]
    executor: {{kind: serial, similarity: {sim}}}
"""


def _cfg(box="false", sim="true"):
    return parse_config(yaml.safe_load(textwrap.dedent(CONFIG.format(box=box, sim=sim))))


def _ids(chains) -> set[str]:
    return {i for c in chains for i in c.case_ids}


def test_plan_merges_chains_only_where_the_map_holds():
    on, off, box = _cfg(), _cfg(sim="false"), _cfg(box="true")
    assert similarity_enabled(on) and not similarity_enabled(off) and not similarity_enabled(box)
    merged = plan(on)
    # one chain per δ, the same cases as without the reduction
    assert len(merged) == 2 and all(isinstance(c, SimilarChain) for c in merged)
    assert _ids(merged) == _ids(plan(off)) and len(_ids(merged)) == 18
    # qdot_ref = 0.6, r² = 1/4 (for ±0.3) or 1: γ r² in {0, 50, 100, 200, 400}, 5 solves
    # for 9 cases
    assert {c.qdot_ref for c in merged} == {0.6}
    assert [c.solves for c in merged] == [5, 5]
    for chains in (plan(off), plan(box)):
        assert len(chains) == 6 and all(isinstance(c, Chain) for c in chains)


@pytest.mark.slow
def test_sweep_by_similarity_matches_direct_sweep(tmp_path):
    stores = {}
    for sim in ("true", "false"):
        cfg = _cfg(sim=sim)
        with RunStore.create(tmp_path / sim, cfg) as store:
            counts = run_sweep(cfg, store)
        assert counts["solved"] == 18 and counts["failed"] == 0
        stores[sim] = RunStore.open(tmp_path / sim)
    derived = 0
    for cid in sorted(stores["false"].completed()):
        a, b = (stored_result(stores[k], cid) for k in ("true", "false"))
        assert a.status is b.status is SolveStatus.OPTIMAL
        # different continuation paths to the same optimum: J to solver tolerance (see above)
        assert a.cost == pytest.approx(b.cost, rel=1e-9)
        assert a.t_switch == pytest.approx(b.t_switch, abs=1e-8)
        derived += "obtained by similarity" in a.message
    # the reference impact (0.6) is solved at each γ and δ, every other case derived
    assert derived == 18 - 6


def test_reference_gammas_equal_but_for_rounding_are_one_solve():
    """10 (0.3/0.9)² and 90 (0.1/0.9)² are both 10/9, but round to neighbouring floats: one
    solve answers both."""
    assert reference_gamma(10.0, 0.3, 0.9) != reference_gamma(90.0, 0.1, 0.9)  # the premise
    sweep = {"gamma": [10, 90], "qdot0": [0.9, 0.3, 0.1]}
    cfg = parse_config({"name": "r", "ocp": {"intervals": 12}, "sweep": sweep})
    (chain,) = plan(cfg)
    # 10/81, 10/9 (twice), 10 (of 10 at 0.9 and 90 at 0.3), 90: to the merge's 1e-13
    expected = [10 / 81, 10 / 9, 10.0, 90.0]
    assert [g for g, _ in chain.targets] == pytest.approx(expected, rel=1e-13)
    assert chain.targets[2][0] == 10.0  # the case γ = 10 at 0.9 is its own reference
    rows = {cid: row for cid, row, _ in run_chain(chain.spec())}
    assert len(rows) == 6 and all(r["status"] == "optimal" for r in rows.values())
    a, b = rows["g10_v+0p3_d0"], rows["g90_v+0p1_d0"]
    assert "similarity" in a["message"] and "similarity" in b["message"]
    # both map the same solve: J = r² J_ref with r = 1/3 and 1/9, to a few roundings
    assert b["cost"] == pytest.approx(a["cost"] / 9.0, rel=1e-14)


def test_derived_cases_store_their_reference_dense_samples_mapped():
    """A derived case's dense samples are its reference's times r, and agree with its own
    (mapped) interpolant to rounding."""
    cfg = parse_config(
        {
            "name": "dense",
            "ocp": {"intervals": 12},
            "sweep": {"gamma": [0, 300], "qdot0": [0.9, -0.5, 0.7]},
        }
    )
    (chain,) = plan(cfg)
    got = {cid: (row, arrays) for cid, row, arrays in run_chain(chain.spec())}

    def dense(cid):
        return got[cid][1]["t_dense"], got[cid][1]["x_dense"], got[cid][1]["u_dense"]

    # γ = 0 at -0.5 and 0.7 is the case γ = 0 at 0.9 (the reference itself) mapped
    t_ref, x_ref, u_ref = dense("g0_v+0p9_d0")
    for v, r in (("-0p5", -0.5 / 0.9), ("+0p7", 0.7 / 0.9)):
        t, x, u = dense(f"g0_v{v}_d0")
        np.testing.assert_array_equal(t, t_ref)
        np.testing.assert_array_equal(x, r * x_ref)
        np.testing.assert_array_equal(u, r * u_ref)
    assert sum("obtained by similarity" in row["message"] for row, _ in got.values()) == 4
    for cid, (row, arrays) in got.items():
        res = OCPResult.from_payload(row["result"], arrays)
        x, u = res(arrays["t_dense"])
        # r (p(τ)) against (r p)(τ), a degree-5 polynomial in τ ∈ [0, 1]: a few roundings of
        # terms no larger than the solution's scale
        assert np.max(np.abs(x - arrays["x_dense"])) <= 1e-14 * np.max(np.abs(x)), cid
        assert np.max(np.abs(u - arrays["u_dense"])) <= 1e-14 * np.max(np.abs(u)), cid


def test_sweep_resume_derives_only_the_missing_cases(tmp_path):
    cfg = _cfg()
    with RunStore.create(tmp_path / "r", cfg) as store:
        first = run_sweep(cfg, store)
    assert first["solved"] == 18
    victim = sorted(RunStore.open(tmp_path / "r").completed())[3]
    (tmp_path / "r" / "cases" / f"{victim}.npz").unlink()
    with RunStore.create(tmp_path / "r", cfg, resume=True) as store:
        again = run_sweep(cfg, store)
    assert again == {"total": 18, "skipped": 17, "solved": 1, "failed": 0}


@pytest.mark.parametrize(
    "solves, workers, expected",
    [
        ([], 2, 1),  # nothing to do
        ([48], 2, 1),  # one chain: a second worker has nothing to take
        ([3] * 6, 2, 1),  # the pool costs more than the work
        ([8] * 6, 2, 1),  # the paper's 48 direct solves: the pool costs more than it saves
        ([40] * 6, 2, 2),
        ([300] * 10, 2, 2),
        ([300] * 10, 8, 8),
        ([300, 5, 5], 4, 1),  # the longest chain dominates: a pool saves < break-even
        ([2 * POOL_BREAK_EVEN_SOLVES] * 2, 1, 1),  # never more than allowed
    ],
)
def test_worker_count(solves, workers, expected):
    assert worker_count(solves, workers, cpus=8) == expected


@pytest.mark.parametrize("cpus, expected", [(1, 1), (2, 2), (3, 3), (16, 8)])
def test_worker_count_never_exceeds_the_cpus(cpus, expected):
    # 10 chains of 300 solves: each worker up to 8 takes far more than the break-even off
    assert worker_count([300] * 10, 8, cpus=cpus) == expected


def test_a_failed_reference_falls_back_to_direct_solves(monkeypatch):
    """A reference that is not optimal is not mapped: its cases are solved directly, and the
    chain goes on from the last optimal reference."""
    from dataclasses import replace

    import experiments.sweep as sweep

    real = sweep.solver_for

    class Flaky:
        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def solve(self, gamma, qdot0=None, delta=0.0, *, warm_start=None):
            res = self.inner.solve(gamma, qdot0, delta, warm_start=warm_start)
            if (res.problem.gamma, res.problem.qdot0) == (100.0, 0.6):  # a reference only
                res = replace(res, status=SolveStatus.INACCURATE, message="forced")
            return res

    monkeypatch.setattr(sweep, "solver_for", lambda model, ocp: Flaky(real(model, ocp)))
    (chain,) = [c for c in plan(_cfg()) if c.delta == 0.0]
    got = {row["case_id"]: row for _, row, _ in sweep.run_chain(chain.spec())}
    assert len(got) == 9
    # γ_ref = 100 at 0.6 is the image of γ = 400 at ±0.3: both solved directly, optimal
    for v in ("+0p3", "-0p3"):
        row = got[f"g400_v{v}_d0"]
        assert row["status"] == "optimal" and "similarity" not in row["message"]
    # the others of the chain are still derived
    assert "obtained by similarity" in got["g200_v+0p3_d0"]["message"]


@pytest.mark.parametrize(
    "qdot0s, merged",
    [
        ([-0.9], False),  # one impact: nothing to derive
        ([0.9, -0.9], True),  # the mirror image
        ([-0.5, -0.9], True),  # the reference keeps its sign (-0.9)
    ],
)
def test_plan_merges_only_when_it_saves_solves(qdot0s, merged):
    cfg = parse_config(
        {"name": "q", "ocp": {"intervals": 12}, "sweep": {"gamma": [0, 100], "qdot0": qdot0s}}
    )
    chains = plan(cfg)
    assert any(isinstance(c, SimilarChain) for c in chains) is merged
    if merged:
        assert chains[0].qdot_ref == max(qdot0s, key=lambda v: (abs(v), v))
    else:
        assert [c.qdot0 for c in chains] == qdot0s


@pytest.mark.parametrize("delta", [0.0, 0.3])
def test_solver_sweep_by_similarity_matches_every_case_solved(solver, delta):
    gammas, qdot0s = [0.0, 100.0, 400.0], [0.6, -0.6, 0.3, 0.0]
    fast = solver.sweep(gammas, qdot0s, delta)
    full = solver.sweep(gammas, qdot0s, delta, similarity=False)
    assert [(r.problem.gamma, r.problem.qdot0) for r in fast] == [
        (g, v) for v in qdot0s for g in gammas
    ]
    for a, b in zip(fast, full, strict=True):
        assert a.status is b.status is SolveStatus.OPTIMAL
        # the same NLP in scaled variables, both solved to IPOPT's tol = 1e-10 (see above)
        assert a.cost == pytest.approx(b.cost, rel=1e-9)
        # (qdot0 = 0 never switches: nan for both)
        assert a.t_switch == pytest.approx(b.t_switch, abs=1e-8, nan_ok=True)
    # qdot_ref = 0.6 is solved at each γ; ±0.3 at γ = 400 maps to γ_ref = 100, a solve of the
    # chain; qdot0 = 0 has nothing to map (x stays 0)
    derived = ["obtained by similarity" in r.message for r in fast]
    assert sum(derived) == len(gammas) * 2
    assert not any(derived[: len(gammas)]) and not any(derived[-len(gammas) :])


def test_solver_sweep_solves_each_case_where_the_map_does_not_hold():
    box = DirectSolver(PendulumModel(), METHOD, box=True)
    res = box.sweep([0.0, 100.0], [0.3, -0.3])
    assert not any("similarity" in r.message for r in res)
    for r in res:  # each case is its own solve (warm-started along γ)
        cold = box.solve(r.problem.gamma, r.problem.qdot0)
        assert r.status is cold.status
        # both pass the refinement gate (tol 1e-7 relative) on meshes of one family
        assert r.cost == pytest.approx(cold.cost, rel=1e-7)
