"""The collocation NLP itself: its hand-assembled Hessian against CasADi's own."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ocp import Collocation
from ocp._transcription import Transcription

CASES = [
    # default: Radau, graded two-phase mesh, exact cost quadrature
    (dict(intervals=8), False, False),
    (dict(intervals=7, phase_split=False, degree=3), False, True),
    (dict(intervals=6, scheme="legendre", degree=4, cost_quadrature="collocation"), True, False),
]


@pytest.mark.parametrize("kwargs, box, nonlinear", CASES)
def test_hess_lag_is_the_hessian_of_the_lagrangian(model, kwargs, box, nonlinear):
    """The split (y, ts) construction gives the same matrix as differentiating the whole
    Lagrangian at once, at random points, multipliers and parameters."""
    tr = Transcription(model, Collocation(**kwargs), box=box, nonlinear=nonlinear, eager=False)
    z, p, f, g = (tr.nlp[k] for k in ("x", "p", "f", "g"))
    sigma, lam = ca.MX.sym("s"), ca.MX.sym("l", g.shape[0])
    L = sigma * f + ca.dot(lam, g)
    H_ref = ca.Function("h", [z, p, sigma, lam], [ca.triu(ca.hessian(L, z)[0])])
    rng = np.random.default_rng(7)
    for _ in range(3):
        args = [
            rng.normal(size=z.shape[0]) * 0.1,
            tr.nlp_params([rng.uniform(0, 700), rng.uniform(0, 2), rng.uniform(0.5, 50)]),
            rng.uniform(0.5, 2.0),
            rng.normal(size=g.shape[0]),
        ]
        args[0][-1] = rng.uniform(0.2, 2.0)  # ts inside the horizon
        a = np.asarray(ca.densify(tr.hess_lag()(*args)))
        b = np.asarray(ca.densify(H_ref(*args)))
        # the same sums of the same products in a different order: round-off only
        assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(b)))
        assert np.count_nonzero(b) > 0
