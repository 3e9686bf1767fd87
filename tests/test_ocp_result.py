"""OCPResult as plain data: pickle, payload (JSON + arrays, as the run store holds it) and dict
round trips of real solved results; the JSON encoding of non-finite numbers; the solver
interface both methods share."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import pickle

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ocp import (
    Collocation,
    DirectSolver,
    DirectWarmStart,
    IndirectSolver,
    IndirectWarmStart,
    J2Problem,
    OCPResult,
    OCPSolver,
    PontryaginBVP,
    SolveStatus,
    from_jsonable,
    solve_indirect,
    to_jsonable,
)
from ocp.result import empty_result


# --------------------------------------------------------------------------------------------
# a library of real results, one per kind of outcome
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def results(solver, box_solver, model) -> dict[str, OCPResult]:
    coarse = DirectSolver(
        model,
        Collocation(
            degree=3,
            intervals=20,
            phase_split=False,
            cost_quadrature="collocation",
            max_refinements=0,
        ),
    )
    direct = solver.solve(300.0, 0.9)
    out = {
        "direct": direct,
        "direct_newton": solver.solve(310.0, 0.9, warm_start=direct),
        "direct_box": box_solver.solve(0.0, 0.9),
        "direct_inaccurate": coarse.solve(300.0, 0.9),
        "direct_unrecoverable": box_solver.solve(0.0, -0.9),
        "direct_zero_impact": solver.solve(100.0, 0.0),
        "indirect": solve_indirect(J2Problem(gamma=100.0, qdot0=0.9)),
        "indirect_box": solve_indirect(J2Problem(gamma=0.0, qdot0=0.9, box=True)),
        "indirect_not_converged": solve_indirect(J2Problem(gamma=300.0, qdot0=0.9), max_nodes=10),
    }
    expected = {
        "direct": SolveStatus.OPTIMAL,
        "direct_newton": SolveStatus.OPTIMAL,
        "direct_box": SolveStatus.OPTIMAL,
        "direct_inaccurate": SolveStatus.INACCURATE,
        "direct_unrecoverable": SolveStatus.UNRECOVERABLE,
        "direct_zero_impact": SolveStatus.OPTIMAL,
        "indirect": SolveStatus.OPTIMAL,
        "indirect_box": SolveStatus.OPTIMAL,
        "indirect_not_converged": SolveStatus.NOT_CONVERGED,
    }
    for name, res in out.items():  # the library must hold what its names say
        assert res.status is expected[name], (name, res.message)
    assert "arcs" in out["indirect_box"].stats.mesh  # the multi-arc interpolant is covered
    assert out["direct_newton"].stats.solver == "newton"  # the fast path's stats are covered
    return out


#: the library above takes ~10 s to solve; every test that uses it is marked slow
slow = pytest.mark.slow
CASES = [
    "direct",
    "direct_newton",
    "direct_box",
    "direct_inaccurate",
    "direct_unrecoverable",
    "direct_zero_impact",
    "indirect",
    "indirect_box",
    "indirect_not_converged",
]


def _same_float(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def assert_identical(a: OCPResult, b: OCPResult) -> None:
    """Every field equal: arrays element by element (NaN == NaN), scalars exactly."""
    for f in dataclasses.fields(OCPResult):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if f.name in ("interpolant", "warm"):
            continue
        if isinstance(va, np.ndarray):
            assert va.shape == vb.shape and va.dtype == vb.dtype, f.name
            np.testing.assert_array_equal(va, vb, err_msg=f.name)
        elif isinstance(va, float):
            assert _same_float(va, vb), (f.name, va, vb)
        elif f.name == "cost_terms":
            assert all(_same_float(getattr(va, k), getattr(vb, k)) for k in ("cop", "com", "power"))
        elif f.name == "gates":
            assert [(g.name, g.tol, g.detail) for g in va] == [
                (g.name, g.tol, g.detail) for g in vb
            ]
            assert all(_same_float(x.value, y.value) for x, y in zip(va, vb, strict=True))
            assert [g.passed for g in va] == [g.passed for g in vb]
        else:
            assert va == vb, f.name
    assert type(a.interpolant) is type(b.interpolant)
    assert type(a.warm) is type(b.warm)
    if a.warm is not None:
        for f in dataclasses.fields(a.warm):
            va, vb = getattr(a.warm, f.name), getattr(b.warm, f.name)
            if isinstance(va, np.ndarray):
                np.testing.assert_array_equal(va, vb, err_msg=f"warm.{f.name}")
            else:
                assert va == vb, f"warm.{f.name}"
    if a.interpolant is not None:
        t = np.linspace(0.0, a.horizon, 2001)
        xa, ua = a(t)
        xb, ub = b(t)
        # the same arrays through the same arithmetic: bit for bit
        np.testing.assert_array_equal(xa, xb)
        np.testing.assert_array_equal(ua, ub)
    else:
        with pytest.raises(ValueError, match="no trajectory"):
            b(0.1)


def _through_store_files(res: OCPResult, tmp_path) -> OCPResult:
    """The way the run store keeps a case: strict JSON text and an npz of the arrays."""
    meta, arrays = res.to_payload()
    text = json.dumps(meta, allow_nan=False)  # strict JSON: no NaN/Infinity tokens
    path = tmp_path / "case.npz"
    np.savez_compressed(path, **arrays)
    with np.load(path, allow_pickle=False) as z:
        loaded = {k: z[k] for k in z.files}
    return OCPResult.from_payload(json.loads(text), loaded)


@slow
@pytest.mark.parametrize("case", CASES)
def test_pickle_round_trip(results, case):
    res = results[case]
    assert_identical(res, pickle.loads(pickle.dumps(res)))


@slow
@pytest.mark.parametrize("case", CASES)
def test_payload_round_trip(results, case, tmp_path):
    res = results[case]
    assert_identical(res, _through_store_files(res, tmp_path))


@slow
@pytest.mark.parametrize("case", CASES)
def test_dict_round_trip(results, case):
    res = results[case]
    d = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert_identical(res, OCPResult.from_dict(d))


@slow
def test_warm_start_survives_the_round_trip(solver, results, tmp_path):
    """A chain resumed from a stored result takes the same path as the uninterrupted one:
    the primal and dual values and the mesh come back exactly, so IPOPT does the same
    iterations and lands on the same bits."""
    prev = results["direct"]
    assert isinstance(prev.warm, DirectWarmStart)
    stored = _through_store_files(prev, tmp_path)
    a = solver.solve(400.0, 0.9, warm_start=prev)
    b = solver.solve(400.0, 0.9, warm_start=stored)
    assert a.ok and b.ok and a.stats.warm_started and b.stats.warm_started
    assert a.stats.iterations == b.stats.iterations
    assert a.cost == b.cost and a.message == b.message


@slow
@pytest.mark.parametrize("case", CASES)
def test_summary_names_the_solver_and_round_trips(results, case, tmp_path):
    res = results[case]
    s = res.summary()
    assert s["solver"] == res.stats.solver and s["fast_path"] == res.stats.fast_path
    for again in (_through_store_files(res, tmp_path), pickle.loads(pickle.dumps(res))):
        assert to_jsonable(again.summary()) == to_jsonable(s)


@slow
def test_summary_solver_is_the_one_that_produced_the_point(results):
    # a cold solve: the interior point of ocp._ipm (IPOPT only where it is refused)
    assert results["direct"].summary()["solver"] == "ipm"
    assert results["direct_newton"].summary()["solver"] == "newton"
    assert results["direct_newton"].summary()["fast_path"] == "accepted"


@slow
def test_indirect_warm_start_is_typed(results):
    w = results["indirect"].warm
    assert isinstance(w, IndirectWarmStart) and w.y.shape == (7, results["indirect"].t.size)
    # its first two rows are the stored trajectory
    np.testing.assert_array_equal(w.y[:2].T, results["indirect"].x)


@slow
def test_arbitrary_interpolant_is_refused(results):
    res = dataclasses.replace(results["indirect"], interpolant=lambda t: (t, t))
    with pytest.raises(TypeError, match="cannot serialise an interpolant"):
        res.to_payload()
    # a result with a picklable callable still pickles
    pickle.loads(pickle.dumps(dataclasses.replace(res, interpolant=None)))


@pytest.mark.parametrize(
    ("meta", "arrays", "match"),
    [
        ({"format": "other"}, {}, "format"),
        ([1, 2], {}, "format"),
        ({"format": "ocp-result/1"}, {}, "arrays of the payload lack"),
    ],
)
def test_payload_bad_input(meta, arrays, match):
    with pytest.raises(ValueError, match=match):
        OCPResult.from_payload(meta, arrays)


def test_dict_bad_input():
    with pytest.raises(ValueError, match="arrays"):
        OCPResult.from_dict({"format": "ocp-result/1"})


# --------------------------------------------------------------------------------------------
# statuses
# --------------------------------------------------------------------------------------------
def test_one_status_for_no_convergence():
    assert SolveStatus.SOLVER_FAILED is SolveStatus.NOT_CONVERGED
    assert SolveStatus("solver_failed") is SolveStatus.NOT_CONVERGED  # stores written before
    assert SolveStatus("error") is SolveStatus.ERROR
    assert [s.value for s in SolveStatus] == [
        "optimal",
        "inaccurate",
        "not_converged",
        "unrecoverable",
        "error",
    ]
    with pytest.raises(ValueError):
        SolveStatus("failed")


# --------------------------------------------------------------------------------------------
# JSON encoding of non-finite numbers
# --------------------------------------------------------------------------------------------
def test_non_finite_encoding():
    obj = {
        "a": math.nan,
        "b": [math.inf, -math.inf, 1.5],
        "c": np.float64("nan"),
        "d": np.array([[1.0, np.inf]]),
        "e": (np.int32(3), np.bool_(True)),
        "f": None,
        "g": "nan is a word here",
    }
    enc = to_jsonable(obj)
    assert enc == {
        "a": "nan",
        "b": ["inf", "-inf", 1.5],
        "c": "nan",
        "d": [[1.0, "inf"]],
        "e": [3, True],
        "f": None,
        "g": "nan is a word here",
    }
    dec = from_jsonable(json.loads(json.dumps(enc, allow_nan=False)))
    assert math.isnan(dec["a"]) and math.isnan(dec["c"])
    assert dec["b"] == [math.inf, -math.inf, 1.5] and dec["d"] == [[1.0, math.inf]]
    assert dec["g"] == "nan is a word here"
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        to_jsonable({"x": object()})


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=20))
def test_every_float_round_trips(values):
    text = json.dumps(to_jsonable(values), allow_nan=False)
    back = from_jsonable(json.loads(text))
    assert len(back) == len(values)
    for a, b in zip(values, back, strict=True):
        # repr round-trips a finite double exactly, so exact equality and the sign of zero;
        # NaN has one spelling, so its sign bit is not kept
        assert _same_float(a, b)
        assert math.isnan(a) or math.copysign(1.0, a) == math.copysign(1.0, b)


def test_empty_result_payload_is_strict_json():
    res = empty_result(J2Problem(gamma=0.0, qdot0=0.5), SolveStatus.ERROR, "boom")
    meta, arrays = res.to_payload()
    json.dumps(meta, allow_nan=False)
    assert meta["cost"] == "nan" and arrays["x"].shape == (0, 2)


# --------------------------------------------------------------------------------------------
# one solver interface
# --------------------------------------------------------------------------------------------
def test_both_solvers_follow_the_interface(solver):
    assert isinstance(solver, OCPSolver) and isinstance(IndirectSolver(), OCPSolver)


def test_direct_solver_takes_a_problem(solver, model):
    p = J2Problem(gamma=200.0, qdot0=-0.8, model=model)
    a = solver.solve(p)
    b = solver.solve(200.0, -0.8)
    assert a.ok and a.problem == p
    assert a.cost == b.cost and a.stats.iterations == b.stats.iterations  # the same solve


@pytest.mark.parametrize(
    ("problem", "match"),
    [
        (J2Problem(gamma=0.0, qdot0=0.5, box=True), "problem.box"),
        (J2Problem(gamma=0.0, qdot0=0.5, nonlinear=True), "problem.nonlinear"),
    ],
)
def test_direct_solver_refuses_a_foreign_problem(solver, problem, match):
    with pytest.raises(ValueError, match=match):
        solver.solve(problem)


def test_direct_solver_problem_bad_input(solver, model):
    with pytest.raises(ValueError, match="qdot0 is required"):
        solver.solve(0.0)
    with pytest.raises(ValueError, match="qdot0 and delta come from the J2Problem"):
        solver.solve(J2Problem(gamma=0.0, qdot0=0.5, model=model), 0.5)


def test_indirect_solver_uses_its_method():
    p = J2Problem(gamma=0.0, qdot0=0.5)
    res = IndirectSolver(PontryaginBVP(horizon=4.0)).solve(p)
    assert res.ok and res.horizon == 4.0
    # the explicit keyword replaces the method's value
    assert solve_indirect(p, method=PontryaginBVP(horizon=4.0), horizon=3.0).horizon == 3.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"horizon": -1.0}, "horizon"),
        ({"tol": 1.0}, "tol"),
        ({"max_nodes": 5}, "max_nodes"),
        ({"max_nodes": 10.5}, "max_nodes"),
        ({"dense_points": 1}, "dense_points"),
        ({"min_gap": 0.0}, "min_gap"),
        ({"step_tol": math.nan}, "step_tol"),
    ],
)
def test_pontryagin_settings_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PontryaginBVP(**kwargs)


def test_indirect_solver_bad_input():
    with pytest.raises(ValueError, match="method must be a PontryaginBVP"):
        IndirectSolver("bvp")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="method must be a PontryaginBVP"):
        solve_indirect(J2Problem(gamma=0.0, qdot0=0.5), method=Collocation())


@slow
def test_payload_arrays_are_a_buffer_the_store_can_hold(results):
    """No object arrays: np.load(allow_pickle=False) must read every array back."""
    _, arrays = results["indirect_box"].to_payload()
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as z:
        assert set(z.files) == set(arrays)


def test_reference_results_pickle(model):
    """The closed-form results of fitting.testing cross process boundaries like solved ones."""
    from fitting import SwitchedGains
    from fitting.testing import lqr_result, synthetic_result

    for res in (
        lqr_result(model, 0.9),
        synthetic_result(model, SwitchedGains.from_lqr(model), -0.5),
    ):
        assert_identical(res, pickle.loads(pickle.dumps(res)))
