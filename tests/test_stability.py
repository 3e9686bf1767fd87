"""Stability certificates of the switched compliance regulator (paper section II-C).

Anchors: the paper's quadstab/pdlstab claims on the Table II gains that the paper gives (γ = 0,
100, 400, 700; the other rows are withheld and not invented here), Shorten–Narendra for 2x2
CQLFs, closed forms of the half-cycle return map and of a single mode's rotation, independent
simulations (scipy's RK integrators, not the exact flows the package uses), and a counter-example
to the paper's claim that pdlstab covers switching.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from fitting import PAPER_TABLE_II
from ocp.model import PendulumModel
from stability import (
    CERTIFICATE_NAMES,
    Certificate,
    CertificationReport,
    Certifier,
    Expectation,
    ParameterDependentLMI,
    QuadraticStabilityLMI,
    Status,
    SwitchedLoop,
    Verdict,
    arbitrary_switching_exact,
    certify,
    certify_gain_sets,
    gamma_of_label,
    shorten_narendra,
    simulate_worst_case,
    state_dependent_exact,
    verify_parameter_dependent,
    verify_quadratic,
)
from stability._core import is_hurwitz, mode_matrices, unstable_mode_reasons

#: Table II of the paper, the rows it gives: gamma -> (K1, D1, K2, D2) [N·m/rad, N·m·s/rad].
TABLE_II = {gamma: g.as_tuple() for gamma, g in PAPER_TABLE_II.items()}
#: Two gain sets of the paper's own form (K > mgl, D > 0): natural frequencies² (K - mgl)/I of
#: about 16 and 1 1/s², damping ratios about 0.15. Every frozen convex combination is stable and
#: pdlstab's certificate holds, yet switching between the two modes can diverge.
PDL_COUNTEREXAMPLE = (100.8, 3.4, 57.9, 0.9)
#: The paper's expectations on its quadstab/pdlstab results, in the expectation language.
PAPER_EXPECTATIONS = [
    {"certificate": "quadratic", "certified": True, "where": "gamma <= 600"},
    {"certificate": "quadratic", "certified": False, "where": "gamma >= 700"},
    {"certificate": "parameter_dependent", "certified": True},
]
# Margin required of the LMI certificates by default (1e-6, 100x Clarabel's 1e-8 tolerances).
MARGIN_TOL = 1e-6


@pytest.fixture(scope="module")
def table2() -> dict[int, tuple[float, float, float, float]]:
    """The four Table II rows the paper gives (examples-style fixture)."""
    return dict(TABLE_II)


@pytest.fixture(scope="module")
def certifier() -> Certifier:
    return Certifier()


@pytest.fixture(scope="module")
def reports(certifier, table2) -> dict[int, CertificationReport]:
    return {g: certifier.certify(gains) for g, gains in table2.items()}


@pytest.fixture(scope="module")
def counterexample(certifier) -> CertificationReport:
    return certifier.certify(PDL_COUNTEREXAMPLE)


# -- helpers independent of the package -------------------------------------------------------


def lyapunov_on_grid(A1, A2, P0, P1, nu, n=2001):
    """Worst ``lambda_min(P(p))`` and ``lambda_max(A(p)ᵀP(p) + P(p)A(p) ± nu P1)`` over a dense
    grid of the polytope parameter ``p`` in [0, 1]: the conditions themselves, pointwise, without
    the vertex and multi-convexity bounds that :func:`verify_parameter_dependent` uses."""
    min_p, max_l = math.inf, -math.inf
    for p in np.linspace(0.0, 1.0, n):
        A, P = A1 + p * (A2 - A1), P0 + p * P1
        min_p = min(min_p, np.linalg.eigvalsh(0.5 * (P + P.T))[0])
        for pd in (nu, -nu):
            L = A.T @ P + P @ A + pd * P1
            max_l = max(max_l, np.linalg.eigvalsh(0.5 * (L + L.T))[-1])
    return min_p, max_l


def _cross(x, v):
    return x[0] * v[1] - x[1] * v[0]


def _simulate_paper_law(A1, A2, qdot0=0.9, t_end=40.0, max_events=6):
    """The law (14) with scipy's DOP853, one segment per mode, switching at qdot = 0.

    Returns q at each rest (qdot = 0), the final state and the segments ``(solution, mode)``
    (dense output) for sampling.
    """
    mode, x, t, rests, segments = 0, np.array([0.0, qdot0]), 0.0, [], []

    def rest(_t, y):
        return y[1]

    def decayed(_t, y):  # stop well above atol (1e-15): below it, qdot's sign is noise
        return np.hypot(y[0], y[1]) - 1e-9 * abs(qdot0)

    decayed.terminal = True
    while t < t_end and len(rests) < max_events:
        A = (A1, A2)[mode]
        rest.terminal, rest.direction = True, (-1.0 if mode == 0 else 1.0)
        sol = scipy.integrate.solve_ivp(
            lambda _t, y, A=A: A @ y,
            (t, t_end),
            x,
            method="DOP853",
            rtol=1e-11,
            atol=1e-15,
            events=(rest, decayed),
            dense_output=True,
        )
        segments.append((sol, mode))
        if sol.status != 1 or sol.t_events[1].size:
            return rests, sol.y[:, -1], segments
        t, x = sol.t_events[0][0], sol.y_events[0][0]
        rests.append(x[0])
        mode = 1 - mode
    return rests, x, segments


def _simulate_worst_law(A1, A2, x0, n_switch=13):
    """The worst-case law for two clockwise-rotating modes, from its definition: at each state use
    the mode with the larger radial/angular rate ratio; it switches where A1 x ∥ A2 x. scipy's
    DOP853 with an event on (A1 x) × (A2 x) = 0. Returns the states at the switches."""

    def ratio(A, x):
        v = A @ x
        return (x @ v) / (-_cross(x, v))

    def collinear(_t, y):
        return _cross(A1 @ y, A2 @ y)

    collinear.terminal = True
    x, t, switches = np.asarray(x0, float), 0.0, []
    mode = 0 if ratio(A1, x) >= ratio(A2, x) else 1
    while len(switches) < n_switch:
        A = (A1, A2)[mode]

        def f(_t, y, A=A):
            return A @ y

        if switches:  # step just past the switching line so the event does not fire at once
            nudge = scipy.integrate.solve_ivp(
                f, (t, t + 1e-6), x, method="DOP853", rtol=1e-13, atol=1e-16 * np.abs(x).max()
            )
            t, x = nudge.t[-1], nudge.y[:, -1]
        sol = scipy.integrate.solve_ivp(
            f,
            (t, t + 100.0),
            x,
            method="DOP853",
            rtol=1e-12,
            atol=1e-14 * np.abs(x).max(),
            events=collinear,
        )
        assert sol.status == 1, "the worst-case trajectory must reach the next switching line"
        t, x = sol.t_events[0][-1], sol.y_events[0][-1]
        switches.append(x.copy())
        mode = 1 - mode
    return switches


# -- the modes --------------------------------------------------------------------------------


def test_modes_are_A_plus_B_F(table2):
    m = PendulumModel()
    for K1, D1, K2, D2 in table2.values():
        loop = SwitchedLoop.from_gains(K1, D1, K2, D2)
        for A, K, D in ((loop.A1, K1, D1), (loop.A2, K2, D2)):
            expected = np.array([[0.0, 1.0], [(m.mgl - K) / m.I, -D / m.I]])
            # a handful of float operations on O(100) numbers: 1e-12 absolute
            np.testing.assert_allclose(A, m.A + m.B @ np.array([[K, D]]), atol=1e-12)
            np.testing.assert_allclose(A, expected, atol=1e-12)


# -- 1 and 2: quadratic stability vs Shorten–Narendra ------------------------------------------


@pytest.mark.slow
def test_quadratic_reproduces_paper_claim(reports):
    for gamma, r in reports.items():
        q = r.quadratic
        if gamma <= 600:
            assert q.certified and q.status is Status.CERTIFIED, q.reason  # exact: a verdict
            assert q.tmin < 0  # exact sign test (values are -7236 ... -648)
            assert q.margin > MARGIN_TOL  # the verification margin it was accepted with
        else:
            assert not q.certified and q.status is Status.NOT_CERTIFIED, q.reason  # verdict
            # tmin = 1.463 for gamma = 700, far above the solver tolerance (1e-8)
            assert q.tmin > 1.0


def test_cqlf_exact_agrees_with_quadratic_and_paper(reports):
    for gamma, r in reports.items():
        assert r.cqlf_exact.exists == r.quadratic.certified  # exact booleans
        assert r.cqlf_exact.exists == (gamma <= 600)  # the paper's claim on these rows
        assert abs(r.cqlf_exact.margin) > 0.1  # far from the S–N boundary (0.2 ... 2.0)


def test_gamma_700_has_no_cqlf_by_its_products(table2):
    # Independent of shorten_narendra: eigenvalues of A1 A2 straight from numpy.
    loop = SwitchedLoop.from_gains(*table2[700])
    ev = np.linalg.eigvals(loop.A1 @ loop.A2)
    assert np.all(np.abs(ev.imag) < 1e-9)  # real (eigvals of a 2x2: roundoff ~1e-14)
    assert np.all(ev.real < -1.0)  # -1.86 and -10.91: clearly negative real
    for gamma in (0, 100, 400):
        loop = SwitchedLoop.from_gains(*table2[gamma])
        for M in (loop.A1 @ loop.A2, loop.A1 @ np.linalg.inv(loop.A2)):
            ev = np.linalg.eigvals(M)
            negative_real = (np.abs(ev.imag) < 1e-9) & (ev.real < 0)  # roundoff as above
            assert not negative_real.any()


def test_quadratic_certificate_rechecked_in_test(reports):
    # Re-verify the returned P with plain numpy here (not via verify_quadratic).
    for gamma in (0, 100, 400):
        q = reports[gamma].quadratic
        P = q.matrices["P"]
        np.testing.assert_array_equal(P, P.T)  # symmetrised by construction: exact
        ev_P = np.linalg.eigvalsh(P)
        # normalisation I <= P <= kappa I; the solver works in units of kappa and meets it to
        # ~1e-8 there, i.e. ~1e-4 here
        assert ev_P[0] > 1.0 - 1e-3 and ev_P[-1] < q.kappa * (1 + 1e-6)
        for A in (q.A1, q.A2):
            lam = np.linalg.eigvalsh(A.T @ P + P @ A)
            # strictly negative, by the recorded margin (normalised by 2 ||A|| ||P||)
            bound = -q.margin * 2 * np.linalg.norm(A, 2) * np.linalg.norm(P, 2)
            assert lam[-1] <= bound * (1 - 1e-9)  # 1e-9: the same eigvalsh, recomputed


def test_verification_rejects_bad_matrices(table2):
    loop = SwitchedLoop.from_gains(*table2[100])
    assert verify_quadratic(loop.A1, loop.A2, -np.eye(2))[0] < 0  # P not positive: sign test
    assert verify_quadratic(loop.A1, loop.A2, np.eye(2))[0] < 0  # I is no Lyapunov matrix here
    margin, detail = verify_quadratic(loop.A1, loop.A2, np.full((2, 2), np.nan))
    assert margin == -math.inf and "not finite" in detail  # exact sentinel


def test_a_certificate_that_fails_verification_is_not_certified(table2, monkeypatch):
    lmi = QuadraticStabilityLMI()
    loop = SwitchedLoop.from_gains(*table2[100])

    def fake_solve() -> str:  # a "solver" that claims success with a wrong P
        lmi._P.value = np.eye(2) / lmi.kappa
        lmi._tau.value = -1.0
        return "optimal"

    monkeypatch.setattr(lmi, "_solve_problem", fake_solve)
    cert = lmi.solve(loop)
    assert not cert.certified and cert.status is Status.VERIFICATION_FAILED  # exact status
    assert not cert.verified and "numpy check" in cert.reason
    assert cert.margin < 0  # I is not a Lyapunov matrix of these modes: sign test


@pytest.mark.parametrize("raw", ["optimal_inaccurate", "infeasible", "solver_error: boom"])
def test_only_status_optimal_is_accepted(table2, monkeypatch, raw):
    lmi = ParameterDependentLMI()
    monkeypatch.setattr(lmi, "_solve_problem", lambda: raw)
    cert = lmi.solve(SwitchedLoop.from_gains(*table2[100]))
    assert cert.status is Status.SOLVER_FAILED and not cert.certified  # exact status
    assert cert.solver_status == raw and raw in cert.reason
    assert cert.matrices == {}


# -- 3: parameter-dependent Lyapunov functions -------------------------------------------------


def test_parameter_dependent_certifies_table2_but_not_switching(reports):
    for r in reports.values():
        p = r.parameter_dependent
        assert p.certified and p.margin > MARGIN_TOL, p.reason  # verdict, accepted margin
        assert p.rate_bound == 0.0 and not p.covers_switching  # exact: what it assumes
        assert any("does NOT cover switching" in a for a in p.assumptions)


def test_parameter_dependent_rechecked_on_a_grid(reports):
    # Independent of the multi-convexity argument: dV/dt < 0 on a fine grid of frozen p.
    for r in reports.values():
        p = r.parameter_dependent
        P0, P1 = p.matrices["P0"], p.matrices["P1"]
        for s in np.linspace(0.0, 1.0, 201):
            A = p.A1 + s * (p.A2 - p.A1)
            P = P0 + s * P1
            assert np.linalg.eigvalsh(P)[0] > 0  # strict sign test (values >= 1 - 1e-4)
            assert np.linalg.eigvalsh(A.T @ P + P @ A)[-1] < 0  # strict sign test


def test_rate_bound_infinity_is_quadratic_stability(certifier, table2):
    for gains in table2.values():
        loop = certifier.loop(gains)
        p = certifier.parameter_dependent.solve(loop, math.inf)
        q = certifier.quadratic.solve(loop)
        assert p.certified == q.certified and p.covers_switching  # exact booleans
        np.testing.assert_array_equal(p.matrices.get("P1", np.zeros((2, 2))), 0.0)  # exact 0
        if q.certified:
            # the same LMI up to the P1 = 0 variable: same optimum to solver accuracy (1e-8 rel,
            # loosened to 1e-6 for the conditioning of tmin ~ 1e3)
            assert p.tmin == pytest.approx(q.tmin, rel=1e-6)


def test_rate_bound_shrinks_the_certificate(certifier, table2):
    loop = certifier.loop(table2[700])
    rates = [0.0, 0.3, 1.0, 3.0]
    certs = [certifier.parameter_dependent.solve(loop, nu) for nu in rates]
    tmins = [c.tmin for c in certs]
    # feasible sets are nested in nu, so tmin is non-decreasing; 1e-6 relative solver slack
    assert all(b >= a - 1e-6 * abs(a) for a, b in itertools.pairwise(tmins))
    assert [c.certified for c in certs] == [True, True, True, False]  # verdicts (tmin: -1777,
    # -1100, -73, +1.46 -- none within solver tolerance of 0)


# -- 4: piecewise quadratic --------------------------------------------------------------------


def test_piecewise_quadratic_certifies_table2_and_decreases_along_the_law(reports):
    for r in reports.values():
        w = r.piecewise_quadratic
        assert w.certified and w.margin > MARGIN_TOL, w.reason  # verdict, accepted margin
        P1, P2 = w.matrices["P1"], w.matrices["P2"]
        assert P1[0, 0] == P2[0, 0]  # continuity on qdot = 0 is enforced exactly
        # V along a trajectory of the law (14) (independent RK simulation, dense output)
        _, _, segments = _simulate_paper_law(w.A1, w.A2, t_end=3.0)
        V = []
        for sol, mode in segments:
            P = (P1, P2)[mode]
            for x in sol.sol(np.linspace(sol.t[0], sol.t[-1], 200)).T:
                V.append(x @ P @ x)
        V = np.array(V)
        # strictly decreasing up to the integrator's error (rtol 1e-11 on V); at a switch the
        # two branches agree because V is continuous on qdot = 0
        assert np.all(np.diff(V) <= 1e-9 * V[:-1])


# -- 5a: state-dependent law, exact return map -------------------------------------------------


def test_state_dependent_exact_agrees_with_simulation(reports, counterexample):
    for r in [*reports.values(), counterexample]:
        s = r.state_dependent_exact
        assert s.verdict is Verdict.STABLE and s.certified  # verdict
        # the package's own exact-flow simulation: 1e-6 relative (SIM_RTOL) + 1e-12 absolute
        assert s.simulated_growth == pytest.approx(s.growth, rel=1e-6, abs=1e-12)
        rests, x_end, _ = _simulate_paper_law(s.A1, s.A2)
        rho1, rho2 = s.ratios
        # Closed-form prediction of the rests after the first one: ratios rho2 (half-cycle of
        # mode 2), rho1 (mode 1), rho2, ...; the simulation stops once |x| < 9e-10.
        predicted = [abs(rests[0])]
        for k in range(1, 6):
            predicted.append(predicted[-1] * (rho2 if k % 2 else rho1))
        shown = [p for p in predicted if p > 1e-7]  # well above the stop (9e-10): must appear
        hidden = [p for p in predicted if p < 5e-10]  # below the stop: must not appear
        assert len(shown) + len(hidden) == len(predicted)  # no case near the stop threshold
        assert len(rests) == len(shown)  # exact count of switches
        # DOP853 at rtol 1e-11 on amplitudes >= 1e-7 (atol 1e-15): 1e-6 relative is ample
        np.testing.assert_allclose(np.abs(rests), shown, rtol=1e-6)
        if len(rests) < 6:  # stopped by decay, not by the event budget (max_events = 6)
            assert np.linalg.norm(x_end) <= 1e-9 * 0.9 * (1 + 1e-6)  # event location ~1e-15


def test_state_dependent_closed_form_of_a_single_mode():
    # One underdamped mode: rest-to-rest ratio exp(-pi zeta / sqrt(1 - zeta^2)).
    a, b = 4.0, 0.8  # omega = 2, zeta = 0.2
    A = np.array([[0.0, 1.0], [-a, -b]])
    s = state_dependent_exact(SwitchedLoop(A, A))
    zeta = 0.2
    rho = math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert s.ratios == pytest.approx((rho, rho), rel=1e-14)  # same closed form, roundoff
    assert s.half_periods[0] == pytest.approx(math.pi / (2 * math.sqrt(1 - zeta**2)), rel=1e-14)


# -- 5b: arbitrary switching, worst case -------------------------------------------------------


def test_arbitrary_switching_table2_is_stable_and_confirmed(reports):
    for r in reports.values():
        a = r.arbitrary_switching_exact
        assert a.verdict is Verdict.STABLE and a.certified, a.reason  # verdict
        assert a.growth < 0.5  # 0 (γ=0), 0.076, 0.197, 0.485: far below 1
        assert a.verified  # the exact-flow simulation matched to 1e-6 relative
        # SIM_RTOL in log growth
        assert a.simulated_log_growth == pytest.approx(a.log_growth, rel=1e-6, abs=1e-6)
    # no CQLF at 700, yet arbitrary switching is stable: quadratic stability is only sufficient
    assert not reports[700].cqlf_exact.exists
    assert any("only sufficient" in f for f in reports[700].findings)


@pytest.mark.parametrize("case", ["gamma=700", "counterexample"])
def test_worst_case_growth_agrees_with_rk_simulation(reports, counterexample, case):
    # Both modes rotate clockwise in these two cases, so the pointwise law of the helper applies.
    r = reports[700] if case == "gamma=700" else counterexample
    a = r.arbitrary_switching_exact
    switches = _simulate_worst_law(a.A1, a.A2, [0.0, 0.9])
    # two collinearity lines: four switches per rotation, so switches k and k + 4 lie on the
    # same ray and their |x| ratio is the growth per rotation
    norms = np.linalg.norm(switches, axis=1)
    # DOP853 at rtol 1e-12 over a rotation (plus the 1e-6 s nudges): 1e-6 relative
    assert norms[8] / norms[4] == pytest.approx(a.growth, rel=1e-6)
    assert norms[12] / norms[8] == pytest.approx(a.growth, rel=1e-6)


def test_single_mode_rotation_growth_closed_form(table2):
    # A1 = A2: the worst case is the mode itself; growth per rotation exp(-2 pi sigma / omega_d).
    for a, b in [(4.0, 0.8), (20.99, 3.62), (19.23529411764705, 8.771451539617628)]:
        A = np.array([[0.0, 1.0], [-a, -b]])
        res = arbitrary_switching_exact(SwitchedLoop(A, A))
        sigma, wd = b / 2, math.sqrt(a - b * b / 4)
        # quadrature with epsrel 1e-12 of a smooth integrand; the last case (zeta = 0.99998,
        # log growth -1039) has a sharp peak: 1e-8 relative
        assert res.log_growth == pytest.approx(-2 * math.pi * sigma / wd, rel=1e-8)
        assert res.verified and res.verdict is Verdict.STABLE


def test_worst_case_law_beats_perturbed_laws(reports, counterexample):
    # Moving the switching lines of the worst-case law can only lower the growth.
    for r in (reports[700], counterexample):
        a = r.arbitrary_switching_exact
        best = a.log_growth
        for shift in (-0.2, -0.05, 0.05, 0.2):
            sectors = tuple((lo + shift, hi + shift, m) for lo, hi, m in a.sectors)
            # exact flows with Brent-located crossings: 1e-9 absolute in log growth
            assert simulate_worst_case(r.loop, sectors, a.direction) <= best + 1e-9


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(
    cuts=st.lists(st.floats(0.0, math.pi), min_size=1, max_size=6),
    first=st.sampled_from([1, 2]),
)
def test_no_sector_law_beats_the_worst_case(reports, counterexample, cuts, first):
    # Any switching law on angular sectors (both modes rotate clockwise everywhere here).
    cuts = sorted({0.0, math.pi, *cuts})
    for r in (reports[700], counterexample):
        a = r.arbitrary_switching_exact
        sectors, m = [], first
        for lo, hi in itertools.pairwise(cuts):
            if hi - lo > 1e-9:
                sectors.append((lo, hi, m))
                m = 3 - m
        # exact flows: 1e-9 absolute in log growth
        assert simulate_worst_case(r.loop, tuple(sectors), "clockwise") <= a.log_growth + 1e-9


# -- the counter-example to the paper's pdlstab claim ------------------------------------------


def test_pdlstab_counterexample(counterexample):
    r = counterexample
    p, a = r.parameter_dependent, r.arbitrary_switching_exact
    m = PendulumModel()
    K1, D1, K2, D2 = PDL_COUNTEREXAMPLE
    assert K1 > m.mgl and K2 > m.mgl and D1 > 0 and D2 > 0  # gains of the paper's form
    # pdlstab's certificate (frozen parameter) is accepted, by a margin 700x the threshold ...
    assert p.certified and p.rate_bound == 0.0 and p.margin > 100 * MARGIN_TOL
    # ... every frozen convex combination is indeed Hurwitz (eigenvalues on a fine grid) ...
    for s in np.linspace(0, 1, 101):
        assert np.linalg.eigvals(p.A1 + s * (p.A2 - p.A1)).real.max() < 0  # strict sign test
    # ... but switching between the two modes diverges: 6.4x per rotation of the worst case
    assert a.verdict is Verdict.UNSTABLE and not a.certified
    assert a.growth > 5.0  # 6.399; quadrature and exact-flow simulation agree to 1e-6
    switches = _simulate_worst_law(p.A1, p.A2, [0.0, 0.9])
    norms = np.linalg.norm(switches, axis=1)
    # three rotations of the worst-case law (RK simulation): |x| grows 6.4³ = 262 times
    assert norms[12] > 100 * norms[0]  # a factor 2.6 below the expected growth: a verdict
    assert norms[12] / norms[0] == pytest.approx(a.growth**3, rel=1e-5)  # DOP853, rtol 1e-12
    # neither a CQLF nor a quadratic certificate exists, and the paper's own law is still stable
    assert not r.cqlf_exact.exists and not r.quadratic.certified
    assert r.state_dependent_exact.verdict is Verdict.STABLE
    assert any("does not imply stability under switching" in f for f in r.findings)
    # with any positive rate bound it is no longer accepted (a rate bound is not switching)
    assert not certify(*PDL_COUNTEREXAMPLE, rate_bound=0.1).parameter_dependent.certified


# -- not stabilizing, bad input ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("gains", "word"),
    [
        ((50.0, 10.0, 60.0, 5.0), "K1"),
        ((110.0, 10.0, 60.0, 0.0), "D2"),
        ((110.0, -1.0, 60.0, 5.0), "D1"),
        ((110.0, 10.0, 55.0, 5.0), "K2"),
    ],
)
def test_modes_not_stable_on_their_own(certifier, gains, word):
    r = certifier.certify(gains)
    for name in CERTIFICATE_NAMES:
        cert = r[name]
        assert cert.status is Status.NOT_STABILIZING and not cert.certified  # exact status
        assert word in cert.reason
    assert r.state_dependent_exact.verdict is Verdict.NOT_STABILIZING
    assert r.arbitrary_switching_exact.verdict is Verdict.NOT_STABILIZING
    assert r.summary()["state_dependent_exact"]["verdict"] == "not stabilizing"


def test_bad_input_raises(certifier):
    with pytest.raises(ValueError, match="K1 must be finite"):
        SwitchedLoop.from_gains(math.nan, 1.0, 60.0, 1.0)
    with pytest.raises(ValueError, match="D2 must be finite"):
        certify(110.0, 10.0, 60.0, math.inf)
    with pytest.raises(ValueError, match="K2 must be a real number"):
        SwitchedLoop.from_gains(110.0, 10.0, "stiff", 1.0)
    with pytest.raises(ValueError, match=r"A1 must have shape \(2, 2\), got shape \(3, 3\)"):
        SwitchedLoop(np.eye(3), np.eye(2))
    with pytest.raises(ValueError, match=r"A2 must have shape \(2, 2\)"):
        SwitchedLoop(np.eye(2), [1.0, 2.0])
    with pytest.raises(ValueError, match="A2 must be finite"):
        SwitchedLoop(-np.eye(2), [[np.nan, 0], [0, -1]])
    with pytest.raises(ValueError, match=r"gains must be a sequence \(K1, D1, K2, D2\)"):
        certifier.certify((110.0, 10.0, 60.0))
    with pytest.raises(ValueError, match="rate_bound must be >= 0"):
        certifier.certify(TABLE_II[100], rate_bound=-1.0)
    with pytest.raises(ValueError, match="rate_bound must be >= 0"):
        certifier.certify(TABLE_II[100], rate_bound=math.nan)
    with pytest.raises(ValueError, match="kappa"):
        QuadraticStabilityLMI(kappa=1.0)
    with pytest.raises(ValueError, match="margin_tol"):
        QuadraticStabilityLMI(margin_tol=0.0)
    with pytest.raises(ValueError, match="solver must be one of"):
        QuadraticStabilityLMI(solver="NOPE")
    with pytest.raises(ValueError, match="loop must be a SwitchedLoop"):
        shorten_narendra(np.eye(2))
    with pytest.raises(ValueError, match=r"must have the form \[\[0, 1\]"):
        state_dependent_exact(SwitchedLoop(-np.eye(2), -np.eye(2)))
    with pytest.raises(ValueError, match="direction must be"):
        simulate_worst_case(SwitchedLoop(-np.eye(2), -np.eye(2)), (), "sideways")


# -- serialisation -----------------------------------------------------------------------------


def _assert_same(a, b):
    if isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)  # JSON floats round-trip exactly (repr)
    elif isinstance(a, float) and math.isnan(a):
        assert math.isnan(b)
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    else:
        assert a == b


def _strict_loads(text):
    def reject(token):
        raise AssertionError(f"non-standard JSON constant {token}")

    return json.loads(text, parse_constant=reject)


def test_certificates_round_trip_through_json(reports, certifier):
    not_stab = certifier.certify((50.0, 10.0, 60.0, 5.0))
    for r in (*reports.values(), not_stab):
        for name in CERTIFICATE_NAMES:
            cert = r[name]
            text = cert.to_json()
            data = _strict_loads(text)
            assert data["kind"] == name and "versions" in data and "assumptions" in data
            back = Certificate.from_json(text)
            assert type(back) is type(cert)
            for f in cert.__dataclass_fields__:
                _assert_same(getattr(cert, f), getattr(back, f))
        again = CertificationReport.from_json(r.to_json())
        _assert_same(again.loop.A1, r.loop.A1)
        assert again.summary() == r.summary()  # the summary is computed from every field
        _strict_loads(json.dumps(r.summary(), allow_nan=False))
    with pytest.raises(ValueError, match="unknown certificate kind"):
        Certificate.from_dict({"kind": "magic"})
    data = reports[100].quadratic.to_dict()
    data["surprise"] = 1
    with pytest.raises(ValueError, match="unexpected fields"):
        Certificate.from_dict(data)


def test_certificate_records_solver_and_versions(reports):
    q = reports[100].quadratic
    assert q.solver == "CLARABEL" and q.solver_status == "optimal"  # exact strings
    assert {"numpy", "scipy", "cvxpy", "clarabel", "python"} <= set(q.versions)


# -- sweeps, DPP, expectations ----------------------------------------------------------------


def test_lmis_are_built_once_and_reused(table2):
    certifier = Certifier()
    problems = [
        certifier.quadratic.problem,
        certifier.parameter_dependent.problem,
        certifier.piecewise_quadratic.problem,
    ]
    assert all(p.is_dpp() for p in problems)
    sweep = certify_gain_sets(table2, certifier=certifier, expectations=PAPER_EXPECTATIONS)
    assert sweep.passed  # the paper's claims hold on the four given rows
    assert [
        certifier.quadratic.problem,
        certifier.parameter_dependent.problem,
        certifier.piecewise_quadratic.problem,
    ] == problems  # same objects: compiled once
    last = certifier.loop(table2[700])
    scale = max(np.linalg.norm(last.A1, 2), np.linalg.norm(last.A2, 2))
    # the parameter now holds the last gain set (time-scaled): same arithmetic, exact
    np.testing.assert_array_equal(certifier.quadratic._A1.value, last.A1 / scale)


@pytest.mark.parametrize("rate_bound", [0.0, 2.0, math.inf])
def test_lmi_values_do_not_depend_on_what_was_solved_before(table2, rate_bound):
    # A certifier that solves the rows in one order, one that solves them in the reverse order,
    # and a fresh certifier per row must give the same numbers for every row.
    def values(certifier, gains):
        r = certifier.certify(gains, rate_bound)
        return [
            (r[name].tmin, r[name].margin)
            for name in ("quadratic", "parameter_dependent", "piecewise_quadratic")
        ]

    forward, backward = Certifier(simulate=False), Certifier(simulate=False)
    got_forward = {g: values(forward, gains) for g, gains in table2.items()}
    got_backward = {g: values(backward, gains) for g, gains in reversed(table2.items())}
    for g, gains in table2.items():
        fresh = values(Certifier(simulate=False), gains)
        # Identical conic data give identical solver arithmetic; 1e-12 leaves room for last-bit
        # noise only. A solver that carried state from the previous solve moved tmin by up to ~1e-4
        # relative (kappa times Clarabel's 1e-8 tolerances).
        np.testing.assert_allclose(got_forward[g], fresh, rtol=1e-12, atol=0, err_msg=f"{g}")
        np.testing.assert_allclose(got_backward[g], fresh, rtol=1e-12, atol=0, err_msg=f"{g}")


def test_expectations(table2, certifier):
    sweep = certify_gain_sets(
        table2,
        certifier=certifier,
        expectations=[
            *PAPER_EXPECTATIONS,
            {
                "certificate": "cqlf_exact",
                "certified": True,
                "where": "gamma >= 100 and gamma < 700",
            },
            {"certificate": "piecewise_quadratic", "certified": True},
            {"certificate": "state_dependent_exact", "verdict": "stable"},
            {"certificate": "arbitrary_switching_exact", "verdict": "stable", "where": "all"},
            {"certificate": "quadratic", "certified": True},  # false at 700
            {"certificate": "quadratic", "certified": True, "where": "gamma > 800"},  # vacuous
        ],
    )
    passed = [o.passed for o in sweep.outcomes]
    assert passed == [True] * 7 + [False, False]
    assert sweep.outcomes[7].failures[0].startswith("700: got False")
    assert "selects no gain set" in sweep.outcomes[8].message
    assert not sweep.passed
    summary = sweep.summary()
    assert summary["passed"] is False and set(summary["gain_sets"]) == {"0", "100", "400", "700"}


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ({"certificate": "quadratic", "certified": True, "colour": 1}, r"unknown key\(s\)"),
        ({"certificate": "quadstab", "certified": True}, "unknown certificate"),
        ({"certificate": "quadratic"}, "exactly one of"),
        ({"certificate": "quadratic", "certified": True, "verdict": "stable"}, "exactly one of"),
        ({"certificate": "quadratic", "verdict": "stable"}, "applies only to"),
        ({"certificate": "state_dependent_exact", "verdict": "fine"}, "verdict must be one of"),
        ({"certificate": "quadratic", "certified": "yes"}, "must be true or false"),
        ({"certificate": "quadratic", "certified": True, "where": "gamma ~ 3"}, "cannot read"),
        ({"certificate": "quadratic", "certified": True, "where": "gamma <= x"}, "not a number"),
        ({"certificate": "quadratic", "certified": True, "where": "gamma <= inf"}, "not finite"),
        ({"certificate": "quadratic", "certified": True, "where": ""}, "non-empty string"),
        ({"certified": True}, "missing 'certificate'"),
        (["quadratic"], "must be a mapping"),
    ],
)
def test_bad_expectations_raise(spec, match):
    with pytest.raises(ValueError, match=match):
        Expectation.from_mapping(spec)


def test_bad_gain_sets_raise(certifier):
    with pytest.raises(ValueError, match="non-empty mapping"):
        certify_gain_sets({}, certifier=certifier)
    with pytest.raises(ValueError, match="gain set 300: K1 must be finite"):
        certify_gain_sets({300: (math.nan, 1, 2, 3)}, certifier=certifier)
    with pytest.raises(ValueError, match="has no numeric gamma"):
        certify_gain_sets(
            {"fast": TABLE_II[100]},
            certifier=certifier,
            expectations=[{"certificate": "quadratic", "certified": True, "where": "gamma <= 600"}],
        )


@pytest.mark.parametrize(
    ("gains", "rate_bound"), [(PDL_COUNTEREXAMPLE, 0.0), (TABLE_II[100], 0.0), (TABLE_II[100], 0.5)]
)
def test_verify_parameter_dependent_is_sound_against_a_dense_grid(certifier, gains, rate_bound):
    # Candidates around a solver's answer, from tiny to large perturbations: whenever the
    # check accepts one (margin > 0), the conditions hold at every p of a dense grid. Both
    # outcomes must occur, or the test would not test anything.
    loop = certifier.loop(gains)
    cert = ParameterDependentLMI().solve(loop, rate_bound)
    assert cert.certified, cert.reason
    P0, P1 = cert.matrices["P0"], cert.matrices["P1"]
    rng = np.random.default_rng(2024)
    accepted = rejected = 0
    for scale in np.geomspace(1e-3, 1.0, 60):
        E0, E1 = rng.normal(size=(2, 2, 2)) * scale * np.linalg.norm(P0, 2)
        Q0, Q1 = P0 + 0.5 * (E0 + E0.T), P1 + 0.5 * (E1 + E1.T)
        margin, _ = verify_parameter_dependent(loop.A1, loop.A2, Q0, Q1, rate_bound)
        if margin > 0:
            accepted += 1
            min_p, max_l = lyapunov_on_grid(loop.A1, loop.A2, Q0, Q1, rate_bound, n=401)
            assert min_p > 0 and max_l < 0, (scale, margin)
        else:
            rejected += 1
    assert accepted >= 5 and rejected >= 5


def test_verify_parameter_dependent_rejects_a_candidate_good_only_at_the_vertices():
    # Both modes Hurwitz, their midpoint [[-1, 5], [5, -1]] is not (eigenvalue 4): no P(p) can
    # exist. P(0), P(1) solve the vertex Lyapunov equations exactly, so only the interior fails.
    A1, A2 = np.array([[-1.0, 10.0], [0.0, -1.0]]), np.array([[-1.0, 0.0], [10.0, -1.0]])
    X1 = scipy.linalg.solve_continuous_lyapunov(A1.T, -np.eye(2))
    X2 = scipy.linalg.solve_continuous_lyapunov(A2.T, -np.eye(2))
    min_p, max_l = lyapunov_on_grid(A1, A2, X1, X2 - X1, 0.0)
    assert min_p > 0 and max_l > 0  # the grid sees the interior violation
    margin, detail = verify_parameter_dependent(A1, A2, X1, X2 - X1, 0.0)
    assert margin <= 0, detail


# -- property tests on random Hurwitz pairs ----------------------------------------------------


@st.composite
def hurwitz(draw):
    """A real 2x2 Hurwitz matrix with trace t in [-6, -0.1] and det d in [0.05, 9].

    [[a, b], [c, t - a]] with c = (a (t - a) - d) / b has exactly that trace and determinant; the
    bounds keep the modes away from marginal stability, where every test is ill-conditioned.
    """
    t = draw(st.floats(-6.0, -0.1))
    d = draw(st.floats(0.05, 9.0))
    a = draw(st.floats(-3.0, 3.0))
    b = draw(st.floats(0.2, 3.0)) * draw(st.sampled_from([-1.0, 1.0]))
    c = (a * (t - a) - d) / b
    return np.array([[a, b], [c, t - a]])


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(A1=hurwitz(), A2=hurwitz())
def test_shorten_narendra_agrees_with_the_lmi(A1, A2):
    loop = SwitchedLoop(A1, A2)
    sn = shorten_narendra(loop)
    # Within 1e-3 of the S–N boundary the CQLF needs cond(P) -> inf and the LMI's kappa bound
    # and 1e-8 solver tolerance legitimately decide either way; outside, they must agree.
    # (1500 numpy-random pairs without this band agreed too.)
    assume(abs(sn.margin) >= 1e-3)
    q = QuadraticStabilityLMI().solve(loop)
    assert q.certified == sn.exists, (q.reason, sn.reason)
    if q.certified:
        assert q.margin > MARGIN_TOL  # accepted only with the verified margin


@settings(max_examples=60, deadline=None)
@given(A1=hurwitz(), A2=hurwitz(), T=st.tuples(*[st.floats(-2.0, 2.0)] * 4), s=st.floats(0.1, 10.0))
def test_shorten_narendra_invariances(A1, A2, T, s):
    T = np.array(T).reshape(2, 2)
    assume(abs(np.linalg.det(T)) >= 0.1)  # keep the similarity well conditioned
    base = shorten_narendra(SwitchedLoop(A1, A2))
    assume(abs(base.margin) >= 1e-6)  # roundoff of the transformed products (~1e-12 .. 1e-9)
    Ti = np.linalg.inv(T)
    for other in (
        SwitchedLoop(A2, A1),
        SwitchedLoop(s * A1, A2),
        SwitchedLoop(Ti @ A1 @ T, Ti @ A2 @ T),
    ):
        assert shorten_narendra(other).exists == base.exists  # exact verdicts


@pytest.mark.slow
@settings(max_examples=30, deadline=None)
@given(A1=hurwitz(), A2=hurwitz())
def test_exact_arbitrary_switching_is_consistent(A1, A2):
    loop = SwitchedLoop(A1, A2)
    sn = shorten_narendra(loop)
    a = arbitrary_switching_exact(loop)
    # the simulated worst case confirms the quadrature (1e-6); only the no-rotation case without
    # a CQLF is left unconfirmed, and then it is reported as "not decided"
    assert a.verified or a.verdict is Verdict.NOT_DECIDED, a.reason
    if sn.exists and abs(sn.margin) > 1e-6:  # a CQLF proves stability under switching
        assert a.verdict is Verdict.STABLE, a.reason
    if a.verdict is Verdict.STABLE:
        assert a.convex_hull_hurwitz  # necessary condition (fast switching)
    # pdlstab's certificate (frozen p) implies a Hurwitz convex hull, not stable switching
    p = ParameterDependentLMI().solve(loop, 0.0)
    if p.certified:
        for s in np.linspace(0, 1, 21):
            assert np.linalg.eigvals(A1 + s * (A2 - A1)).real.max() < 0  # strict sign test
    # a certified P0 + p P1 satisfies the frozen-parameter conditions at every p of a dense grid
    if p.status is Status.CERTIFIED:
        min_p, max_l = lyapunov_on_grid(A1, A2, p.matrices["P0"], p.matrices["P1"], 0.0)
        assert min_p > 0 and max_l < 0  # strict signs: the margin is > 1e-6 of the scale


def test_nearly_identical_critically_damped_modes_are_stable():
    """The γ = 0 fit: two modes equal to 4e-9 and critically damped (ξ = 1). The worst case
    barely rotates and cannot be simulated; the verdict rests on the exact CQLF test instead of
    being 'not decided'."""
    loop = SwitchedLoop.from_gains(
        110.06820046239241, 25.09645893840832, 110.06820001689773, 25.096458998154862
    )
    res = arbitrary_switching_exact(loop)
    assert res.verdict is Verdict.STABLE and res.certified and res.verified
    assert "Shorten" in res.reason


@pytest.mark.parametrize(
    ("label", "gamma"),
    [
        ("paper 700", 700.0),
        ("700", 700.0),
        (400, 400.0),
        (12.5, 12.5),
        ("(14), gamma 1e2", 100.0),
        ("LQR", None),
        ("", None),
        (True, None),
        (("a", 1), None),
    ],
)
def test_gamma_of_label(label, gamma):
    assert gamma_of_label(label) == gamma


# -- gains of fitting as inputs; one source for the modes -------------------------------------


def test_switched_gains_are_accepted_everywhere_a_loop_is(certifier):
    from fitting import SwitchedGains

    g = SwitchedGains(*TABLE_II[100])
    ref = SwitchedLoop.from_gains(*TABLE_II[100])
    loop = certifier.loop(g)
    # the same construction (mode_matrices) from either input: bit for bit
    assert np.array_equal(loop.A1, ref.A1) and np.array_equal(loop.A2, ref.A2)
    assert loop.gains == TABLE_II[100]
    assert np.array_equal(g.closed_loop_matrices(PendulumModel())[1], ref.A2)
    assert QuadraticStabilityLMI().solve(g).certified
    assert shorten_narendra(g).exists == shorten_narendra(ref).exists
    assert certify(g).quadratic.margin == pytest.approx(
        certify(*TABLE_II[100]).quadratic.margin, rel=1e-9
    )  # same LMI, same solver
    sweep = certify_gain_sets(
        {100: g, 700: SwitchedGains(*TABLE_II[700])},
        expectations=PAPER_EXPECTATIONS[:2],
        certifier=certifier,
    )
    assert sweep.passed
    with pytest.raises(ValueError, match="loop must be a SwitchedLoop or gains with K1"):
        shorten_narendra((1.0, 2.0, 3.0, 4.0))
    with pytest.raises(ValueError, match="four numbers or one object"):
        certify(g, 1.0)


@settings(max_examples=60, deadline=None)
@given(K=st.floats(0.0, 200.0), D=st.floats(-20.0, 40.0))
def test_sign_conditions_agree_with_the_eigenvalues(K, D):
    m = PendulumModel()
    A1, _ = mode_matrices(m, K, D, 110.0, 10.0)
    lam = np.linalg.eigvals(A1).real.max()
    assume(abs(lam) > 1e-9)  # on the boundary the eigenvalue's sign is rounding
    # K > mgl and D > 0 (13) iff A1 = [[0, 1], [(mgl - K)/I, -D/I]] has eigenvalues left of 0
    assert (not unstable_mode_reasons(m, K, D, 110.0, 10.0)) == (lam < 0)
    assert is_hurwitz(A1) == (lam < 0)


# -- the log growth of a sector, in closed form --------------------------------------------------


def test_sector_log_growth_agrees_with_quadrature_where_it_is_smooth():
    from stability._planar import _log_growth, _qf

    rng = np.random.default_rng(7)
    checked = 0
    while checked < 200:
        N, R = (M + M.T for M in rng.normal(size=(2, 2, 2)))
        if rng.random() < 0.3:
            R = R + 3.0 * np.eye(2)  # some nearly constant R (the quadrature branch)
        a = rng.uniform(0.0, math.pi)
        b = a + rng.uniform(1e-3, math.pi / 4)
        r = _qf(R, np.linspace(a, b, 2001))
        if r.min() <= 0.05 * np.abs(r).max():
            continue  # R > 0 on the sector, away from zero: quad is reliable there
        ref, _ = scipy.integrate.quad(
            lambda t, N=N, R=R: _qf(N, t) / _qf(R, t), a, b, epsabs=1e-14, epsrel=1e-13, limit=500
        )
        # closed form vs adaptive quadrature: rounding of the decomposition (1e-11)
        assert _log_growth(N, R, a, b) == pytest.approx(ref, rel=1e-11, abs=1e-11)
        checked += 1


def test_sector_log_growth_near_a_non_rotating_ray():
    from stability._planar import _angular, _log_growth, _qf, _radial

    # mode 1 of the gamma = 0 fit: critically damped, clockwise rotation nearly stops on one ray
    loop = SwitchedLoop.from_gains(
        110.06820046237081, 25.096458938408983, 110.06820001689907, 25.096458998155597
    )
    N, R = _radial(loop.A1), -_angular(loop.A1)
    lam, vecs = np.linalg.eigh(R)
    t0 = math.atan2(vecs[1, 0], vecs[0, 0]) % math.pi  # where xᵀRx is smallest: lambda_min
    assert 0 < lam[0] < 1e-6 * lam[1]  # the near-pole
    # reference: quadrature on pieces that shrink geometrically towards the near-pole
    pts = sorted(
        {
            0.0,
            math.pi,
            *(
                t0 + s * d
                for d in np.geomspace(1e-12, 1.0, 60)
                for s in (-1.0, 1.0)
                if 0.0 < t0 + s * d < math.pi
            ),
        }
    )
    # (near the pole xᵀRx = 1.2e-8 is evaluated from entries of size 20: rounding of 2e-7
    # relative in the integrand, which is as far as quadrature can be asked to go)
    ref = sum(
        scipy.integrate.quad(
            lambda t: _qf(N, t) / _qf(R, t), a, b, epsabs=0.0, epsrel=1e-6, limit=200
        )[0]
        for a, b in itertools.pairwise(pts)
    )
    halves = _log_growth(N, R, 0.0, math.pi / 2) + _log_growth(N, R, math.pi / 2, math.pi)
    # the near-pole makes the integral ~ -3e4; they agree to the integrand's rounding (1e-6)
    assert halves == pytest.approx(ref, rel=1e-6)


def test_the_gamma0_fit_is_analysed_without_integration_warnings():
    import warnings

    loop = SwitchedLoop.from_gains(
        110.06820046237081, 25.096458938408983, 110.06820001689907, 25.096458998155597
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # scipy's IntegrationWarning included
        res = arbitrary_switching_exact(loop)
    assert res.verdict is Verdict.STABLE
