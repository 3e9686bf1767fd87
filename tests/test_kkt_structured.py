"""The KKT system evaluated from the NLP's closed-form structure against CasADi's automatic
derivatives of the same NLP, for every discretisation the transcription offers."""

from __future__ import annotations

import numpy as np
import pytest

from ocp import Collocation, PendulumModel
from ocp._transcription import KKTNewton, Transcription

METHODS = {
    "radau3": dict(intervals=12),
    "radau5": dict(intervals=6, degree=5),
    "legendre2": dict(intervals=8, scheme="legendre", degree=2),
    "legendre4": dict(intervals=6, scheme="legendre", degree=4),
    "collocation_quadrature": dict(intervals=8, cost_quadrature="collocation"),
    "fixed_mesh": dict(intervals=10, phase_split=False),
}

#: both evaluate the same sums in a different order: round-off of O(100) terms of the
#: largest entry's magnitude, far below any difference a wrong derivative would make
RTOL = 1e-13


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    scale = max(float(np.max(np.abs(b))), 1e-300)
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) / scale


@pytest.fixture(
    scope="module",
    params=[(m, nl) for m in METHODS for nl in (False, True)],
    ids=lambda v: f"{v[0]}-{'sin' if v[1] else 'linear'}",
)
def pair(request):
    name, nonlinear = request.param
    tr = Transcription(
        PendulumModel(), Collocation(**METHODS[name]), box=False, nonlinear=nonlinear, eager=False
    )
    return tr, KKTNewton(tr), KKTNewton(tr, evaluator="casadi")


def test_matrix_and_residuals_match_casadi(pair):
    tr, ours, ref = pair
    rng = np.random.default_rng(7)
    for _ in range(3):
        z = rng.normal(size=tr.nX + tr.nV + 1)
        z[-1] = rng.uniform(0.2, 2.0)  # a switching time inside the horizon
        lam = rng.normal(size=tr.ng)
        p = tr.nlp_params([rng.uniform(0, 700), rng.uniform(-0.5, 2.0), rng.uniform(0.1, 2)])
        K, rhs, f = (np.array(a) for a in ours._kkt(z, p, lam))
        K_ref, rhs_ref, f_ref = (np.array(a) for a in ref._kkt(z, p, lam))
        assert _rel(K, K_ref) < RTOL and _rel(rhs, rhs_ref) < RTOL and _rel(f, f_ref) < RTOL
        res = [np.array(a) for a in ours._residual(z, p, lam)]
        res_ref = [np.array(a) for a in ref._residual(z, p, lam)]
        for a, b in zip(res, res_ref, strict=True):
            assert a.shape == b.shape and _rel(a, b) < RTOL
        # the gradient over every variable (the box Newton's convergence test)
        for a, b in zip(ours.gradient(z, p, lam), ref.gradient(z, p, lam), strict=True):
            a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
            assert a.shape == b.shape
            np.testing.assert_allclose(a, b, rtol=0, atol=RTOL * max(1.0, np.max(np.abs(b))))
        # the fixed variables' gradient comes with the matrix too
        np.testing.assert_allclose(
            ours._kkt_fixed(z, p, lam)[3],
            res_ref[3],
            rtol=0,
            atol=RTOL * max(1.0, np.max(np.abs(res_ref[3]))),
        )


def test_box_transcription_has_the_same_structure(model):
    """The torque limits are bounds only: the evaluator serves the box NLP unchanged."""
    tr = Transcription(model, Collocation(intervals=10), box=True, nonlinear=False, eager=False)
    ours, ref = KKTNewton(tr), KKTNewton(tr, evaluator="casadi")
    rng = np.random.default_rng(1)
    z = rng.normal(size=tr.nX + tr.nV + 1)
    z[-1] = 1.0
    lam = rng.normal(size=tr.ng)
    p = tr.nlp_params([200.0, 0.3, 1.0])
    for a, b in zip(ours._kkt(z, p, lam), ref._kkt(z, p, lam), strict=True):
        assert _rel(a, b) < RTOL


def test_diverged_point_is_reported_not_raised(pair):
    """Overflow gives inf/nan values (as CasADi's do), which Newton reports as diverged."""
    tr, ours, _ = pair
    z = np.full(tr.nX + tr.nV + 1, 1e200)
    z[-1] = 1.0
    f, r_L, r_g, _ = ours._residual(z, tr.nlp_params([300.0, 0.0, 1.0]), np.zeros(tr.ng))
    assert not np.isfinite(f[0] + r_L[0] + r_g[0])


def test_evaluator_bad_input():
    tr = Transcription(
        PendulumModel(), Collocation(intervals=6), box=False, nonlinear=False, eager=False
    )
    with pytest.raises(ValueError, match="evaluator must be 'structured' or 'casadi', got 'numba'"):
        KKTNewton(tr, evaluator="numba")
