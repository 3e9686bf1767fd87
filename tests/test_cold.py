"""The cold solve from the LQR guess by the interior point of ``ocp._ipm`` (coarse mesh,
interpolation, strict Newton on the fine mesh): the same optimum as IPOPT from the same start,
the solver recorded, the fallback to IPOPT, and its switch."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import ocp._ipm as ipm_mod
from ocp import Collocation, DirectSolver, OCPResult, SolveStatus
from ocp._direct_gates import NEWTON_STATUS
from ocp._ipm import ColdSolve, InteriorPoint
from ocp._transcription import Transcription

#: both solves reach IPOPT's tol = 1e-10 on the scaled KKT residuals of the same NLP (J1 = 1):
#: the optimal J agrees to that order (observed ~1e-12)
_J_REL = 1e-10
#: the switching time is a free variable converged to the same tolerance
_TS_ABS = 1e-8


def _pair(model, N: int, nonlinear: bool, **kw):
    new = DirectSolver(model, Collocation(intervals=N, **kw), nonlinear=nonlinear)
    ref = DirectSolver(
        model, Collocation(intervals=N, cold_interior_point=False, **kw), nonlinear=nonlinear
    )
    return new, ref


@pytest.fixture(scope="module")
def pairs(model):
    """Solvers with and without the cold interior point, per (N, nonlinear)."""
    cache = {}

    def get(N: int, nonlinear: bool = False):
        if (N, nonlinear) not in cache:
            cache[N, nonlinear] = _pair(model, N, nonlinear)
        return cache[N, nonlinear]

    return get


def _same(a: OCPResult, b: OCPResult) -> None:
    assert a.status is b.status, (a.message, b.message)
    assert a.cost == pytest.approx(b.cost, rel=_J_REL)
    if np.isfinite(b.t_switch):
        assert a.t_switch == pytest.approx(b.t_switch, abs=_TS_ABS)


_GRID = list(
    itertools.product([1e-3, 1.0, 300.0, 700.0, 1e4], [0.9, -0.5, 0.05], [0.0, 0.5], [False, True])
)


@pytest.mark.parametrize(("gamma", "qdot0", "delta", "nonlinear"), _GRID)
def test_cold_solve_is_ipopts_optimum(pairs, gamma, qdot0, delta, nonlinear):
    new, ref = pairs(50, nonlinear)
    a, b = new.solve(gamma, qdot0, delta), ref.solve(gamma, qdot0, delta)
    _same(a, b)


@pytest.mark.slow
@pytest.mark.parametrize("N", [20, 200])
@pytest.mark.parametrize(("gamma", "qdot0"), [(300.0, 0.9), (1e4, -0.5), (30.0, 0.2)])
def test_cold_solve_is_ipopts_optimum_on_other_meshes(pairs, N, gamma, qdot0):
    new, ref = pairs(N)
    _same(new.solve(gamma, qdot0), ref.solve(gamma, qdot0))


@settings(max_examples=8, deadline=None)
@given(
    gamma=st.floats(100.0, 3000.0),
    qdot0=st.floats(0.05, 1.2) | st.floats(-1.2, -0.05),
    delta=st.floats(0.0, 1.0),
)
def test_cold_solve_is_ipopts_optimum_everywhere(pairs, gamma, qdot0, delta):
    """A family of cold starts (no LQR duals above γ = 100): whichever solver answers, the
    optimum is IPOPT's."""
    new, ref = pairs(50)
    a = new._solve_on(new._base, new.problem(gamma, qdot0, delta), None, refinements=0)
    b = ref._solve_on(ref._base, ref.problem(gamma, qdot0, delta), None, refinements=0)
    _same(a, b)


def test_zero_impact_is_trivial_either_way(pairs):
    new, ref = pairs(50)
    a, b = new.solve(300.0, 0.0), ref.solve(300.0, 0.0)
    assert a.cost == b.cost == 0.0 and a.status is b.status


def test_cold_solve_is_recorded_and_round_trips(solver):
    res = solver.solve(300.0, 0.9)  # γ > 100 from the LQR: no multipliers to start from
    assert res.status is SolveStatus.OPTIMAL, res.message
    st = res.stats
    assert st.solver == "ipm" and st.fast_path == "accepted"
    assert st.solver_status == NEWTON_STATUS and st.iterations > 0 and not st.warm_started
    back = OCPResult.from_payload(*res.to_payload())
    assert back.stats.solver == "ipm" and back.stats == st


def test_accepted_point_is_a_strict_kkt_point(solver):
    """Re-evaluated independently of the solve: the KKT residuals at IPOPT's tol, every bound
    of a free variable strictly inside (the relaxed velocity bounds are not the NLP's)."""
    res = solver.solve(500.0, -0.7)
    assert res.stats.solver == "ipm", res.stats.fast_path
    w = solver._own(res)
    tr = solver._base
    lbx, ubx = tr.bounds(-0.7)
    kkt = tr.newton()
    _, r_L, r_g = kkt.residual(w.z, tr.nlp_params([500.0, 0.0, w.scale]), w.lam_g)
    assert max(r_L, r_g) <= tr.method.tol
    free = kkt.free
    assert np.all((w.z[free] > lbx[free]) & (w.z[free] < ubx[free]))
    X = w.z[: tr.nX].reshape(-1, 2)
    assert np.all(X[1 : tr.switch_node, 1] < 0)  # phase 1 keeps the sign of qdot0 = -0.7


def test_mirror_symmetry(solver):
    """Without the box, q̇0 -> -q̇0 mirrors the solution: the same J (STYLE anchor)."""
    a, b = solver.solve(400.0, 0.8), solver.solve(400.0, -0.8)
    assert a.stats.solver == b.stats.solver == "ipm"
    assert a.cost == pytest.approx(b.cost, rel=_J_REL)  # two solves of mirrored NLPs


def test_lqr_anchor_at_gamma_zero(model, solver):
    """At γ = 0 the optimum is the LQR (eq. 6): the cold solve from the LQR guess, without its
    duals, finds J = J1 to the transcription's accuracy."""
    tr = solver._base
    cold = ColdSolve(tr)
    lqr = model.lqr(0.0)
    z0, _ = solver._initial_point(tr, solver.problem(0.0, 0.9), None, 1.0)
    lbx, ubx = tr.bounds(0.9)
    z0 = np.clip(z0, lbx, ubx)
    out = cold.solve(
        tr,
        lambda t: lqr.trajectory(t, 0.9),
        z0,
        np.array([0.0, 0.0, 1.0 / lqr.cost(0.9)]),
        lbx,
        ubx,
        tol=tr.method.tol,
        qdot0=0.9,
    )
    assert out.converged, out.reason
    # the scaled J of the LQR is 1; the doctest of DirectSolver bounds the transcription's
    # error of J1 at 1e-7
    assert out.f == pytest.approx(1.0, rel=1e-7)


def test_coarse_mesh_only_where_it_pays(model, pairs):
    small = Transcription(model, Collocation(intervals=20), box=False, nonlinear=False)
    assert ColdSolve(small).coarse is None
    new, ref = pairs(20)
    used = []
    for gamma in (300.0, 700.0, 3000.0):
        a = new._solve_on(new._base, new.problem(gamma, 0.9), None, refinements=0)
        b = ref._solve_on(ref._base, ref.problem(gamma, 0.9), None, refinements=0)
        _same(a, b)
        assert "coarse" not in a.stats.fast_path  # the fine interior point alone
        used.append(a.stats.solver)
    assert "ipm" in used, used
    assert ColdSolve(pairs(50)[0]._base).coarse.N == ipm_mod._COARSE_INTERVALS


def test_refused_cold_solve_falls_back_to_ipopt(model, pairs, monkeypatch):
    """An interior point that never reaches its hand-over error is refused: IPOPT solves
    from the same start and finds the same optimum."""
    new, ref = pairs(50)
    monkeypatch.setattr(ipm_mod, "_HANDOFF_TOL", 0.0)
    a = new.solve(300.0, 0.9)
    assert a.stats.solver == "ipopt"
    assert "interior-point iterations" in a.stats.fast_path
    _same(a, ref.solve(300.0, 0.9))


def test_switch_and_fast_path_off(model, pairs):
    _, ref = pairs(50)
    assert ref.solve(300.0, 0.9).stats.solver == "ipopt"
    off = DirectSolver(model, Collocation(newton_fast_path=False))
    res = off.solve(300.0, 0.9)
    assert res.stats.solver == "ipopt" and res.stats.fast_path == ""  # IPOPT for every point
    assert off.signature == ref.signature  # the same NLP: warm starts are shared


def test_legendre_and_box_are_left_to_their_paths(model):
    new, ref = _pair(model, 30, False, scheme="legendre", degree=4)
    _same(new.solve(300.0, 0.9), ref.solve(300.0, 0.9))
    boxed = DirectSolver(model, Collocation(), box=True)
    assert boxed.solve(300.0, 0.9).stats.solver != "ipm"


@pytest.mark.parametrize("value", ["yes", 1, None])
def test_switch_bad_input(value):
    with pytest.raises(ValueError, match="cold_interior_point must be True or False"):
        Collocation(cold_interior_point=value)


def test_interior_point_bad_input(model):
    boxed = Transcription(model, Collocation(intervals=10), box=True, nonlinear=False)
    with pytest.raises(ValueError, match="box=True"):
        InteriorPoint(boxed)
    fixed = Transcription(
        model, Collocation(intervals=10, phase_split=False), box=False, nonlinear=False
    )
    with pytest.raises(ValueError, match="phase_split=False"):
        InteriorPoint(fixed)


def test_cold_solves_over_the_paper_range_are_the_interior_points(solver):
    """γ = 100…700 from the LQR guess: the case the cold path is for (IPOPT took 13-19
    iterations there); every one is accepted (a refusal would still be correct, see above,
    but slow)."""
    used = [solver.solve(g, 0.9).stats.solver for g in range(100, 701, 100)]
    assert used == ["ipm"] * len(used)


def test_least_squares_multipliers_minimise_the_dual_residual(model, solver):
    """The interior point's starting ``λ`` (IPOPT's least-squares start) minimises
    ``|∇f + Jᵀλ|`` at the LQR guess, against a dense least-squares solve of the same J."""
    tr = solver._base
    ip = InteriorPoint(tr)
    kk = ip.kkt
    lqr = model.lqr(0.0)
    z0, _ = solver._initial_point(tr, solver.problem(300.0, 0.9), None, 1.0)
    lbx, ubx = tr.bounds(0.9)
    z0 = np.clip(z0, lbx, ubx)
    P = tr.nlp_params([300.0, 0.0, 1.0 / lqr.cost(0.9)])
    zero = np.zeros(kk.ng)
    K_nz, rhs, _ = kk._kkt(z0, P, zero)
    lam = ip._least_squares_multipliers(K_nz, rhs, zero)
    rows, cols = kk.pattern
    nf = kk.n_free
    J = np.zeros((kk.ng, nf))
    cons = rows >= nf
    J[rows[cons] - nf, cols[cons]] = K_nz[cons]
    grad = -rhs[:nf]
    ref = np.linalg.lstsq(J.T, -grad, rcond=None)[0]
    best = np.linalg.norm(grad + J.T @ ref)
    # the guess is not optimal at γ = 300, so a residual remains, but well below |∇f| (all of
    # which a λ of zero leaves: observed 80 against 654) ...
    assert best < 0.5 * np.linalg.norm(grad)
    # ... and the LDLᵀ solve of the augmented system reaches the minimum up to rounding
    # (relative 1e-9 of the residual's scale |∇f|: the system's condition is ~1e3)
    assert np.linalg.norm(grad + J.T @ lam) <= best + 1e-9 * np.linalg.norm(grad)
