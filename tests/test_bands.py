"""Sensitivity bands of the regression gains of (14)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fitting import PAPER_TABLE_II, SwitchedGains, fit_regulator, sensitivity_bands
from fitting.testing import lqr_result


def test_exact_law_has_no_band(model):
    """If u* is exactly K q + D qdot (gamma = 0, eq. 6) every choice of the fit gives the same
    gains: the bands collapse to the LQR and nothing is called costly."""
    res = [lqr_result(model, 0.9), lqr_result(model, -0.5)]
    b = sensitivity_bands(res, n_offsets=5)
    lqr = SwitchedGains.from_lqr(model)
    for name, band in b.bands.items():
        # the synthetic trajectory is exact to rounding; lstsq on it to ~1e-9
        assert band.low == pytest.approx(getattr(lqr, name), rel=1e-6)
        assert band.high == pytest.approx(getattr(lqr, name), rel=1e-6)
    assert {v.family for v in b.variants} >= {
        "integral",
        "nodes",
        "switch_window",
        "horizon",
        "impacts",
    }


@pytest.mark.slow
def test_fine_nodes_converge_to_the_integral(paper_sweep):
    """Equal-weight samples are a Riemann sum of the integral fit: the nodal spread of the gains
    shrinks like the node step (the node nearest the switch is put in the wrong phase by up to a
    step) and vanishes in the limit."""
    res = [paper_sweep[(0.9, 700)]]
    base = np.array(fit_regulator(res).gains.as_tuple())

    def spread(step):
        b = sensitivity_bands(res, node_step=step, n_offsets=4, windows=(), horizons=())
        g = np.array([v.gains.as_tuple() for v in b.family("nodes")])
        return np.max(np.abs(g / base - 1), axis=0)

    coarse, fine = spread(1e-3), spread(2e-4)
    # first order in the step: 5x finer should be ~5x closer; 2x leaves room for the draws
    assert np.all(fine < coarse / 2)
    # measured 4.5e-3 on D2 at 0.2 ms (the most sensitive gain), 1e-2 bounds the first-order term
    assert np.all(fine < 1e-2)


def test_seeded_offsets_are_reproducible(model):
    res = [lqr_result(model, 0.9)]
    a = sensitivity_bands(res, n_offsets=4, seed=3)
    b = sensitivity_bands(res, n_offsets=4, seed=3)
    c = sensitivity_bands(res, n_offsets=4, seed=4)
    assert [v.label for v in a.family("nodes")] == [v.label for v in b.family("nodes")]
    assert [v.label for v in a.family("nodes")] != [v.label for v in c.family("nodes")]


@pytest.mark.slow
def test_band_at_700_contains_the_paper_and_ours(paper_sweep):
    """D2 at gamma = 700 is decided by the milliseconds around the switch: the band must hold
    both the paper's 5.865 (one nodal draw) and our integral fit."""
    res = [paper_sweep[(0.9, 700)], paper_sweep[(-0.9, 700)]]
    ours = fit_regulator(res).gains
    b = sensitivity_bands(res)
    d2 = b.bands["D2"]
    assert d2.contains(PAPER_TABLE_II[700].D2)
    assert d2.contains(ours.D2)
    assert d2.value == ours.D2
    # removing ±5 ms around the switch moves D2 by more than the Table II tolerance (10 %)
    (window,) = b.family("switch_window")
    assert abs(window.gains.D2 / ours.D2 - 1) > 0.10
    # and yet the closed-loop cost over the whole band stays within the regression's gap to J2*
    gap = b.baseline_cost / b.optimal_cost - 1
    assert max(abs(d2.cost_low), abs(d2.cost_high)) < gap
    # K1 is pinned: its band is narrow
    assert b.bands["K1"].width < 0.02


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"node_step": 0.0}, "node_step"),
        ({"n_offsets": 0}, "n_offsets"),
        ({"windows": [-1.0]}, "windows"),
        ({"flat_share": 0.0}, "flat_share"),
    ],
)
def test_bad_input(model, kwargs, match):
    with pytest.raises(ValueError, match=match):
        sensitivity_bands([lqr_result(model, 0.9)], **kwargs)


def test_bad_results():
    with pytest.raises(ValueError, match="results"):
        sensitivity_bands([])


@pytest.mark.slow
def test_cli_fit_band_json(capsys):
    from experiments.cli import main

    code = main(["fit", "--gamma", "700", "--qdot0", "0.9", "--band", "--json"])
    data = json.loads(capsys.readouterr().out)
    assert code == 0
    assert set(data["bands"]) == {"K1", "D1", "K2", "D2"}
    for lo, hi in data["bands"].values():
        assert lo <= hi
    assert data["bands"]["D2"][0] <= data["D2"] <= data["bands"]["D2"][1]


def test_finite_horizon_fit_of_the_lqr(model):
    """gamma = 0: the x(T) = 0 optimum on 4 s is the LQR to within its decay e^(-4 D / 2I)."""
    from fitting import finite_horizon_fit

    f = finite_horizon_fit([lqr_result(model, 0.9), lqr_result(model, -0.9)], horizon=4.0)
    assert f.success, f.message
    lqr = SwitchedGains.from_lqr(model)
    # solve_bvp at tol 1e-6; the hard end costs ~e^-17 of the state: 1e-6 relative
    np.testing.assert_allclose(f.gains.as_tuple(), lqr.as_tuple(), rtol=1e-6)


@pytest.mark.slow
def test_finite_horizon_explains_the_paper_d2(paper_sweep):
    """At gamma = 700 a 4 s BVP with x(T) = 0 puts D2 within the Table II tolerance of the
    paper's 5.865 (our infinite-horizon 6.79 is not); a long horizon gives ours back."""
    from fitting import TABLE_II_TOLERANCE, finite_horizon_fit

    res = [paper_sweep[(0.9, 700)], paper_sweep[(-0.9, 700)]]
    ours = fit_regulator(res).gains
    short = finite_horizon_fit(res, horizon=4.0)
    assert short.success, short.message
    assert short.gains.D2 == pytest.approx(PAPER_TABLE_II[700].D2, rel=TABLE_II_TOLERANCE["D2"])
    assert ours.D2 != pytest.approx(PAPER_TABLE_II[700].D2, rel=TABLE_II_TOLERANCE["D2"])
    long = finite_horizon_fit(res, horizon=10.0)
    # the optimum's tail after 10 s is ~e^-10 of the state; the two fits use different
    # quadratures of different solvers (collocation vs solve_bvp at 1e-6): 1e-4
    np.testing.assert_allclose(long.gains.as_tuple(), ours.as_tuple(), rtol=1e-4)


def test_finite_horizon_bad_input(model):
    from fitting import finite_horizon_fit

    with pytest.raises(ValueError, match="horizon must be > 0"):
        finite_horizon_fit([lqr_result(model, 0.9)], horizon=0.0)
