"""The plant of Table I, the J1 closed form (6) against the Riccati equation, capture bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from ocp import PendulumModel


def test_table_one_defaults(model):
    assert model.m == 16.5 and model.l == 0.34 and model.d1 == 0.115 and model.d2 == 0.045
    # I = I_c + m l² = 0.9537 + 16.5 * 0.34²; exact arithmetic, so 1e-12
    assert model.I == pytest.approx(0.9537 + 16.5 * 0.34**2, rel=1e-12)
    assert model.mgl == pytest.approx(16.5 * 9.81 * 0.34, rel=1e-12)


def test_lqr_reproduces_paper_gamma_zero_row(model):
    g = model.lqr(0.0)
    # Table II, gamma = 0 row: K = 110.0682, D = 25.096 (printed to 4-5 digits)
    assert g.K == pytest.approx(110.0682, abs=5e-5)
    assert g.D == pytest.approx(25.096, abs=5e-4)
    assert g.xi == pytest.approx(1.0, abs=1e-12)  # delta = 0 gives critical damping (eq. 6)
    # max qdot0 = mg d1 / D (section II-A); closed form, so 1e-12
    assert g.max_qdot0 == pytest.approx(model.mg * model.d1 / g.D, rel=1e-12)


@pytest.mark.parametrize("delta", [-0.9, -0.5, 0.0, 0.5, 2.0, 10.0])
def test_closed_form_matches_riccati(model, delta):
    g = model.lqr(delta)
    P, F = model.riccati(delta)
    # two independent computations of the same ARE solution: scipy's Schur solver is
    # backward stable, 1e-9 relative leaves room for its conditioning
    np.testing.assert_allclose(g.P, P, rtol=1e-9)
    np.testing.assert_allclose([g.K, g.D], F, rtol=1e-9)
    # eq. (7): D/I = 2 xi sqrt((K - mgl)/I)
    assert g.D / model.I == pytest.approx(
        2 * g.xi * math.sqrt((g.K - model.mgl) / model.I), rel=1e-12
    )


def test_capture_bound(model):
    lo, hi = model.capture_bounds()
    w = math.sqrt(model.mgl / model.I)
    assert hi == pytest.approx(w * model.d1 / model.l, rel=1e-14)
    assert lo == pytest.approx(-w * model.d2 / model.l, rel=1e-14)
    assert lo < -0.5 and lo > -0.9 < hi  # -0.9 is beyond the backward bound (section II-C)


def test_impulse_roundtrip(model):
    v = model.impulse_to_qdot0(10.0)
    assert v == pytest.approx(0.34 * 10.0 / model.I, rel=1e-14)
    assert model.qdot0_to_impulse(v) == pytest.approx(10.0, rel=1e-14)


def test_dynamics_linear_vs_nonlinear(model):
    x = np.array([1e-4, 0.3])
    lin = model.dynamics(x, 5.0)
    nl = model.dynamics(x, 5.0, nonlinear=True)
    # sin q - q = O(q³) = 1.7e-13 at q = 1e-4: the two agree to far better than 1e-9
    np.testing.assert_allclose(lin, nl, rtol=1e-9)
    # at q = 0.5 they differ by exactly the gravity term mgl (sin q - q) / I (eq. 1 vs 3)
    big = np.array([0.5, 0.3])
    diff = model.dynamics(big, 5.0, nonlinear=True) - model.dynamics(big, 5.0)
    assert diff[0] == 0.0
    assert diff[1] == pytest.approx(model.mgl * (math.sin(0.5) - 0.5) / model.I, rel=1e-12)
    # F_ext enters as l F / I (eq. 1)
    d = model.dynamics(x, 0.0, F_ext=1.0) - model.dynamics(x, 0.0)
    assert d[1] == pytest.approx(model.l / model.I, rel=1e-12)
    assert model.x_cop(model.u_max) == pytest.approx(model.d1, rel=1e-14)


@pytest.mark.parametrize(
    "field, value",
    [
        ("m", 0.0),
        ("m", -1.0),
        ("l", -0.3),
        ("I_c", float("nan")),
        ("d1", 0.0),
        ("d2", -0.01),
        ("g", float("inf")),
        ("K_p", -1.0),
        ("D_p", "abc"),
    ],
)
def test_invalid_parameters_name_the_field(field, value):
    # anchored: "m" alone would match any message containing "must"
    with pytest.raises(ValueError, match=rf"^{field} must"):
        PendulumModel(**{field: value})


@pytest.mark.parametrize("delta", [-1.0, -2.0, float("nan")])
def test_invalid_delta(model, delta):
    with pytest.raises(ValueError, match="delta"):
        model.lqr(delta)


def test_with_params(model):
    heavy = model.with_params(m=20.0)
    assert heavy.m == 20.0 and model.m == 16.5
    with pytest.raises(ValueError, match="unknown model parameter"):
        model.with_params(mass=20.0)
    with pytest.raises(ValueError, match="m must be > 0"):
        model.with_params(m=-1.0)


@pytest.mark.parametrize(
    ("delta", "q0", "qdot0"),
    [(0.0, 0.0, 0.9), (0.0, 0.05, -0.3), (0.5, 0.0, 0.9), (2.0, -0.1, 0.4)],
)
def test_lqr_trajectory_is_the_matrix_exponential(model, delta, q0, qdot0):
    """delta = 0 is the defective (critically damped) case, delta > 0 the diagonalisable one."""
    g = model.lqr(delta)
    t = np.linspace(0.0, 3.0, 61)
    x, u = g.trajectory(t, qdot0, q0=q0)
    A_cl = model.A + model.B @ np.array([[g.K, g.D]])
    np.testing.assert_allclose(g.A_cl, A_cl, rtol=0, atol=0)
    ref = np.array([scipy.linalg.expm(A_cl * ti) @ [q0, qdot0] for ti in t])
    # two evaluations of exp(A t) x0 for a stable 2x2 system: round-off of a few eps of |x0|
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(u, g.K * x[:, 0] + g.D * x[:, 1], rtol=0, atol=1e-12)


def test_lqr_trajectory_solves_the_closed_loop(model):
    """Against an ODE integration of (3) under u = K q + D qdot (eq. 5)."""
    g = model.lqr(0.0)
    t = np.linspace(0.0, 2.0, 21)
    ivp = scipy.integrate.solve_ivp(
        lambda _t, x: model.dynamics(x, g.K * x[0] + g.D * x[1]),
        (0.0, 2.0),
        [0.0, 0.9],
        t_eval=t,
        rtol=1e-12,
        atol=1e-14,
    )
    # DOP45 at rtol 1e-12 on a signal of size 1: 1e-10 absolute
    np.testing.assert_allclose(g.trajectory(t, 0.9)[0], ivp.y.T, rtol=0, atol=1e-10)


@pytest.mark.parametrize("delta", [0.0, 0.5, 3.0])
def test_lqr_cost_split(model, delta):
    P_cop, P_com = model.lqr_cost_split(delta)
    # the two Lyapunov solutions add up to the Riccati matrix: backward-stable solves, 1e-12
    np.testing.assert_allclose(P_cop + P_com, model.lqr(delta).P, rtol=1e-12)
    np.testing.assert_array_equal(P_cop, P_cop.T)
    if delta == 0.0:
        assert not np.any(P_com)  # no x_com term, nothing to attribute


def test_symbolic_closed_form_is_the_numeric_one(model):
    """The NLP's terminal cost uses the same closed form with CasADi arithmetic."""
    import casadi as ca

    from ocp.model import lqr_closed_form

    d = ca.SX.sym("d")
    f = ca.Function("P", [d], [ca.vertcat(*lqr_closed_form(model, d, sqrt=ca.sqrt))])
    for delta in (0.0, 0.7):
        g = model.lqr(delta)
        got = np.asarray(f(delta)).ravel()
        # the same formulas; CasADi folds and reorders constant operations, so a few ulp
        np.testing.assert_allclose(got, [g.K, g.D, g.P[0, 0], g.P[0, 1], g.P[1, 1]], rtol=1e-14)
