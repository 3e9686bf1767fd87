"""Dwell-time certificate (Geromel–Colaneri multiple Lyapunov functions)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from fitting import PAPER_TABLE_II, SwitchedGains
from ocp.model import PendulumModel
from stability import (
    Certificate,
    DwellTimeCertificate,
    DwellTimeLMI,
    QuadraticStabilityLMI,
    Status,
    SwitchedLoop,
    shorten_narendra,
    verify_dwell,
)
from stability._dwell import T_MIN

#: two stable spirals whose switching can diverge (Liberzon, "Switching in Systems and
#: Control", 2003, section 2.1.3): no common quadratic Lyapunov function
SPIRALS = SwitchedLoop(np.array([[-0.1, -1.0], [2.0, -0.1]]), np.array([[-0.1, -2.0], [1.0, -0.1]]))
LOOP_700 = SwitchedLoop.of(PAPER_TABLE_II[700])


@pytest.fixture(scope="module")
def lmi() -> DwellTimeLMI:
    return DwellTimeLMI()


@pytest.fixture(scope="module")
def cert_700(lmi) -> DwellTimeCertificate:
    return lmi.certify(LOOP_700)


@pytest.fixture(scope="module")
def cert_spirals(lmi) -> DwellTimeCertificate:
    return lmi.certify(SPIRALS)


def _switched_flow(loop: SwitchedLoop, x0: np.ndarray, dwells: np.ndarray):
    """States at the switching instants of the switching signal 1, 2, 1, ... held ``dwells``."""
    xs, x, mode = [x0], x0, 1
    for tau in dwells:
        x = scipy.linalg.expm((loop.A1 if mode == 1 else loop.A2) * tau) @ x
        xs.append(x)
        mode = 3 - mode
    return np.array(xs)


@pytest.mark.parametrize("which", ["cert_700", "cert_spirals"])
def test_certificate_is_verified_and_the_bound_below_is_not_claimed(which, lmi, request):
    cert = request.getfixturevalue(which)
    loop = LOOP_700 if which == "cert_700" else SPIRALS
    assert cert.certified and cert.verified and cert.status is Status.CERTIFIED
    assert cert.t_refuted > 0 and cert.dwell > cert.t_refuted
    assert cert.dwell - cert.t_refuted <= 1e-3 * cert.dwell  # the bisection's stated width
    # independently of the solver: the numpy check of the returned P1, P2 at the dwell
    margin, _ = verify_dwell(cert.A1, cert.A2, cert.matrices["P1"], cert.matrices["P2"], cert.dwell)
    assert margin == pytest.approx(cert.margin, rel=1e-12) and margin > cert.margin_tol
    # below the bound the LMI is not feasible; above it, it stays feasible (monotone in T)
    assert not lmi.check(loop, cert.t_refuted)
    assert not lmi.check(loop, 0.5 * cert.dwell)
    assert lmi.check(loop, 2.0 * cert.dwell) and lmi.check(loop, 10.0 * cert.dwell)


def test_below_the_bound_a_switching_signal_diverges(cert_spirals):
    # periodic switching with period tau: x grows iff the monodromy matrix has spectral radius
    # > 1; the bound is not vacuous (a short dwell destabilises) and every dwell >= bound that
    # we try is stable, as certified
    def rho(tau: float) -> float:
        M = scipy.linalg.expm(SPIRALS.A2 * tau) @ scipy.linalg.expm(SPIRALS.A1 * tau)
        return float(max(abs(np.linalg.eigvals(M))))

    T = cert_spirals.dwell
    assert max(rho(t) for t in np.linspace(0.05, T, 200)) > 1.5
    assert all(rho(t) < 1.0 for t in np.linspace(T, 5 * T, 200))


@pytest.mark.parametrize("which", ["cert_700", "cert_spirals"])
def test_simulation_with_dwell_above_the_bound_decays_as_certified(which, request):
    cert = request.getfixturevalue(which)
    loop = LOOP_700 if which == "cert_700" else SPIRALS
    rng = np.random.default_rng(7)
    P = {1: cert.matrices["P1"], 2: cert.matrices["P2"]}
    for _ in range(10):
        x0 = rng.normal(size=2)
        dwells = cert.dwell * (1.0 + rng.exponential(1.0, size=40))
        xs = _switched_flow(loop, x0, dwells)
        # V of the mode entered at each switch falls from switch to switch (Theorem 1)
        v = [x @ P[1 if k % 2 == 0 else 2] @ x for k, x in enumerate(xs)]
        assert np.all(np.diff(v) < 0)
        assert np.linalg.norm(xs[-1]) < np.linalg.norm(x0)


@pytest.mark.parametrize("gamma", [0, 100, 400])
def test_where_a_cqlf_exists_the_dwell_is_the_smallest_tried(gamma, lmi):
    loop = SwitchedLoop.of(PAPER_TABLE_II[gamma])
    quad = QuadraticStabilityLMI().solve(loop)
    assert quad.certified and shorten_narendra(loop).certified
    # the quadratic certificate's P (P1 = P2 = P) satisfies the dwell conditions at every T > 0
    for T in (T_MIN, 0.1, 10.0):
        margin, _ = verify_dwell(loop.A1, loop.A2, quad.matrices["P"], quad.matrices["P"], T)
        assert margin > 0
    cert = lmi.certify(loop)
    assert cert.certified and cert.dwell == T_MIN and cert.t_refuted == 0.0


def test_without_a_cqlf_a_positive_dwell_is_needed(cert_700):
    assert not shorten_narendra(LOOP_700).certified
    assert cert_700.dwell > 10 * T_MIN


def test_the_certificate_does_not_depend_on_what_was_solved_before(cert_700):
    used = DwellTimeLMI()
    used.certify(SPIRALS)
    used.certify(PAPER_TABLE_II[100])
    again = used.certify(LOOP_700)
    fresh = DwellTimeLMI().certify(LOOP_700)
    assert again.dwell == fresh.dwell == cert_700.dwell and again.t_refuted == fresh.t_refuted
    # identical conic data give identical solver arithmetic (1e-12: last-bit noise only); a
    # solver carrying the previous data's scaling moved this margin by ~1e-4 relative
    np.testing.assert_allclose(again.margin, fresh.margin, rtol=1e-12, atol=0)


def test_not_stabilizing_gains_are_answered_without_solving(lmi):
    cert = lmi.certify(SwitchedGains(50.0, 5.0, 110.0, 10.0))  # K1 < mgl = 55
    assert cert.status is Status.NOT_STABILIZING and not cert.certified
    assert math.isinf(cert.dwell)


def test_certificate_round_trips_through_json(cert_700):
    back = Certificate.from_json(cert_700.to_json())
    assert isinstance(back, DwellTimeCertificate)
    assert back.dwell == cert_700.dwell and back.status is cert_700.status
    np.testing.assert_array_equal(back.matrices["P1"], cert_700.matrices["P1"])


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda m: m.check(LOOP_700, 0.0), "T must be a finite dwell > 0"),
        (lambda m: m.check(LOOP_700, math.inf), "T must be a finite dwell > 0"),
        (lambda m: m.certify(LOOP_700, t_min=1.0, t_max=0.5), "need 0 < t_min < t_max"),
        (lambda m: m.certify(LOOP_700, rtol=2.0), "rtol must be in"),
        (lambda m: m.certify("gains"), "must be a SwitchedLoop"),
        (lambda m: DwellTimeLMI(kappa=1.0), "kappa must be > 1"),
        (lambda m: DwellTimeLMI(margin_tol=-1.0), "margin_tol must be"),
    ],
)
def test_bad_input(call, match, lmi):
    with pytest.raises(ValueError, match=match):
        call(lmi)


# -- families (gain schedules) ------------------------------------------------------------------
def test_a_family_with_a_cqlf_box_is_certified_everywhere_inside():
    from fitting import GainSchedule
    from stability import certify_gain_family, verify_common
    from stability._core import mode_matrices

    s = GainSchedule((0.5, 0.9), (PAPER_TABLE_II[100], PAPER_TABLE_II[400]))
    fam = certify_gain_family(s.sample(5), box=s.bounding_box())
    assert fam.box_certified and all(fam.quadratic) and fam.max_dwell == T_MIN
    # independently of the corners the LMI saw: random gains in the box share P_box
    rng = np.random.default_rng(11)
    model = PendulumModel()
    box = s.bounding_box()
    for _ in range(50):
        g = [rng.uniform(*box[n]) for n in ("K1", "D1", "K2", "D2")]
        margin, _ = verify_common(list(mode_matrices(model, *g)), fam.P_box)
        assert margin > 0


def test_a_family_reaching_gamma_700_needs_its_largest_dwell():
    from fitting import GainSchedule
    from stability import certify_gain_family

    s = GainSchedule((0.5, 0.9), (PAPER_TABLE_II[400], PAPER_TABLE_II[700]))
    fam = certify_gain_family([PAPER_TABLE_II[400], PAPER_TABLE_II[700]], box=s.bounding_box())
    # the member at 700 has no CQLF, so neither has the box that holds it
    assert fam.quadratic == (True, False) and not fam.box_certified
    assert fam.max_dwell == pytest.approx(DwellTimeLMI().certify(LOOP_700).dwell, rel=1e-12)
