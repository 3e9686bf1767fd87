"""Figures and report of a run directory (experiments.figures, experiments.report).

One tiny real run (γ = 0, 700 at q̇0 = ±0.9, 30 intervals, serial) is solved once per module
in a temporary directory; every test works on its own copy and checks that figures and report
come from the stored data alone.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest

from experiments.config import FIGURES, parse_config
from experiments.figures import FigureDataError, fig10, make_figures
from experiments.report import TABLE_II_TOLERANCE, build_report, fmt
from experiments.store import RunStore
from fitting import PAPER_TABLE_II

PAPER_0 = list(PAPER_TABLE_II[0].as_tuple())
PAPER_700 = list(PAPER_TABLE_II[700].as_tuple())

TINY = {
    "name": "tiny",
    "description": "a reduced paper config for the report tests",
    "ocp": {"intervals": 30},
    "sweep": {"gamma": [0, 700], "qdot0": [0.9, -0.9]},
    "fits": [
        {"name": "table2", "qdot0": [0.9, -0.9]},
        {"name": "+0.9", "qdot0": [0.9]},
        {"name": "-0.9", "qdot0": [-0.9]},
    ],
    "certificates": {
        "fit": "table2",
        "paper_gains": {"paper 0": PAPER_0, "paper 700": PAPER_700},
        "expectations": [{"certificate": "parameter_dependent", "certified": True}],
    },
    "lqr_figure": {"qdot0": [0.2, 0.5]},
    "closed_loop": {"fit": "table2", "qdot0": 0.9, "horizon": 10.0, "recovery": True},
    "figures": list(FIGURES),
    "executor": {"kind": "serial"},
}


@pytest.fixture(scope="module")
def solved_run(tmp_path_factory) -> Path:
    """A complete run directory of the tiny config (solved once for the module)."""
    from experiments.pipeline import analyse
    from experiments.sweep import run_sweep

    root = tmp_path_factory.mktemp("report") / "run"
    cfg = parse_config(TINY)
    store = RunStore.create(root, cfg)
    counts = run_sweep(cfg, store, progress=False)
    assert counts["failed"] == 0, [r["message"] for r in store.rows()]
    analyse(store)
    return root


@pytest.fixture
def run(solved_run: Path, tmp_path: Path) -> RunStore:
    """A private copy of the solved run, opened as a store."""
    root = tmp_path / "run"
    shutil.copytree(solved_run, root)
    return RunStore.open(root)


@pytest.fixture
def no_solver(monkeypatch):
    """Every entry point that solves, fits, certifies or simulates raises if called."""
    import experiments.pipeline
    import experiments.sweep
    import fitting
    import ocp.collocation
    import ocp.indirect
    import stability

    def boom(*args, **kwargs):
        raise AssertionError("the report must not solve anything")

    monkeypatch.setattr(ocp.collocation.DirectSolver, "solve", boom)
    monkeypatch.setattr(ocp.collocation.DirectSolver, "sweep", boom)
    monkeypatch.setattr(ocp.indirect, "solve_indirect", boom)
    for name in ("fit_regulator", "fit_trajectory", "simulate", "recoverable_impact_table"):
        monkeypatch.setattr(fitting, name, boom)
    monkeypatch.setattr(stability, "certify_gain_sets", boom)
    monkeypatch.setattr(experiments.sweep, "run_chain", boom)
    monkeypatch.setattr(experiments.pipeline, "analyse", boom)


def _is_png(p: Path) -> bool:
    return p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _is_pdf(p: Path) -> bool:
    return p.read_bytes()[:5] == b"%PDF-"


@pytest.mark.slow
def test_report_of_a_complete_run(run, no_solver):
    import matplotlib.pyplot as plt

    notes: list[str] = []
    path = build_report(run, log=notes.append)
    assert path == run.root / "report.md"
    for name in run.config.figures:
        png, pdf = run.root / "figures" / f"{name}.png", run.root / "figures" / f"{name}.pdf"
        assert _is_png(png), name
        assert _is_pdf(pdf), name
    assert plt.get_fignums() == []  # nothing left open in pyplot
    assert not [n for n in notes if "skipped" in n], notes
    text = path.read_text()
    # Table II with the paper's values, deviations and verdicts
    assert "## Table II" in text
    row700 = next(
        line for line in text.splitlines() if line.startswith("| 700 |") and "58.1180" in line
    )
    for v in ("108.7600", "9.9020", "58.1180", "5.8650"):
        assert v in row700
    assert re.search(r"[+−]\d+\.\d\d % [✓✗]", row700)
    for k, tol in TABLE_II_TOLERANCE.items():
        assert f"{k} {100 * tol:g} %" in text
    assert "published entries within tolerance" in text
    # certificates of both gain sets, the expectations and the findings
    assert "## Stability of the switched loop (15)" in text
    assert "### Fitted gains" in text and "### Paper's gains (Table II)" in text
    assert "Expectations:" in text and "parameter_dependent: certified = True" in text
    assert "does not cover switching" in text
    # the other sections and the embedded figures
    for heading in (
        "## Provenance",
        "## Cases",
        "## Optimal J2",
        "## Closed loop",
        "## Largest recoverable impact",
        "## Figures",
    ):
        assert heading in text
    assert "![Fig. 4](figures/fig4.png)" in text
    assert "![Fig. 11](figures/fig11.png)" in text
    # missing numbers are "—" (stored reasons are quoted verbatim and may say "nan")
    assert not re.search(r"\|\s*(nan|none|null|inf)\s*\|", text, re.IGNORECASE)
    assert "Figs. 3–11 and Table II." in text  # what the config asked for
    assert "tests/" not in text  # an installed package ships no test files to point to


@pytest.mark.slow
def test_failed_case_is_reported_with_its_message(run, no_solver):
    # the γ = 700, +0.9 case fails after the analysis: the figures that need it lose a curve or
    # fall back, the report says what failed and why
    row, _ = run.load_case("g700_v+0p9_d0")
    msg = "RuntimeError: IPOPT restoration failed | iteration 3\nTraceback (most recent call)"
    run.commit_case("g700_v+0p9_d0", {**row, "status": "error", "message": msg}, {})
    notes: list[str] = []
    text = build_report(run, log=notes.append).read_text()
    failed = text.split("### What failed and why", 1)[1].split("\n## ", 1)[0]
    assert "`g700_v+0p9_d0`" in failed
    assert "error" in failed and "IPOPT restoration failed \\| iteration 3" in failed
    assert "Traceback" in failed  # the full message, in a details block
    assert "1 error" in text
    assert any("fig4" in n and "γ=700" in n for n in notes), notes
    assert any("fig10" in n and "showing γ = 0" in n for n in notes), notes
    for name in run.config.figures:  # still drawn, from what is there
        assert (run.root / "figures" / f"{name}.png").is_file(), name


@pytest.mark.slow
def test_missing_parts_are_skipped_not_raised(run, no_solver):
    (run.root / "closed_loop.npz").unlink()
    (run.root / "certificates.json").unlink()
    with pytest.raises(FigureDataError, match="closed-loop"):
        fig10(run)
    notes: list[str] = []
    outcomes = make_figures(run, log=notes.append)
    assert list(outcomes) == list(run.config.figures)
    skipped = {n for n, o in outcomes.items() if not o.written}
    assert skipped == {"fig10", "fig11"}
    assert all("closed-loop" in outcomes[n].skipped and not outcomes[n].paths for n in skipped)
    assert not (run.root / "figures" / "fig10.png").exists()
    assert sum("skipped" in n for n in notes) == 2
    text = build_report(run, log=lambda s: None).read_text()
    assert "*Fig. 10 not drawn:" in text
    assert "certificates.json is missing" in text
    assert "closed_loop.npz is missing" in text


@pytest.mark.slow
def test_make_figures_subset_and_bad_name(run):
    outcomes = make_figures(run, ["fig3", "fig8"], log=lambda s: None)
    assert list(outcomes) == ["fig3", "fig8"]
    assert all(o.written and o.skipped is None for o in outcomes.values())
    assert [p.suffix for p in outcomes["fig3"].paths] == [".png", ".pdf"]
    assert all(_is_png(o.paths[0]) and _is_pdf(o.paths[1]) for o in outcomes.values())
    with pytest.raises(ValueError, match=r"unknown figure name.*fig99"):
        make_figures(run, ["fig99"])


@pytest.mark.parametrize(
    ("value", "spec", "expected"),
    [
        (None, ".3f", "—"),
        (float("nan"), ".3f", "—"),
        ("nan", ".3f", "—"),
        ("inf", "g", "∞"),
        (-1e-9, ".3f", "0.000"),
        (-2.5, ".1f", "−2.5"),
        (3, "g", "3"),
    ],
)
def test_fmt(value, spec, expected):
    assert fmt(value, spec) == expected


# A sweep over a model parameter: the studies (Table II, the cost table, Figs. 4-11) use the
# first point of the sweep, which is not the config's ``model`` when the mass is swept.
MASS_AXIS = {
    "name": "mass-axis",
    "ocp": {"intervals": 30},
    "sweep": {"gamma": [0, 300], "qdot0": [0.9, -0.9], "model": {"m": [16.5, 18.0]}},
    "fits": [{"name": "table2", "qdot0": [0.9, -0.9]}, {"name": "+0.9", "qdot0": [0.9]}],
    "certificates": {"fit": "table2"},
    "closed_loop": {"fit": "table2", "qdot0": 0.9, "horizon": 5.0, "recovery": False},
    "figures": ["fig4", "fig8", "fig10"],
    "executor": {"kind": "serial"},
}


def _solved(tmp_path: Path, config: dict) -> RunStore:
    from experiments.pipeline import analyse
    from experiments.sweep import run_sweep

    cfg = parse_config(config)
    store = RunStore.create(tmp_path / "run", cfg)
    assert run_sweep(cfg, store, progress=False)["failed"] == 0
    analyse(store)
    return store


def _section(text: str, heading: str) -> str:
    return text.split(heading, 1)[1].split("\n## ", 1)[0]


@pytest.mark.slow
@pytest.mark.parametrize("masses", [[16.5, 18.0], [18.0, 16.5]])
def test_swept_model_parameter_reaches_the_report(tmp_path, masses):
    config = {**MASS_AXIS, "sweep": {**MASS_AXIS["sweep"], "model": {"m": masses}}}
    store = _solved(tmp_path, config)
    notes: list[str] = []
    text = build_report(store, log=notes.append).read_text()
    table2 = _section(text, "## Table II")
    assert "not fitted" not in table2 and "failed" not in table2, table2
    # the γ = 0 row of Table II is the LQR (6) of the first model point of the sweep
    from ocp import PendulumModel

    lqr = PendulumModel(m=masses[0]).lqr()
    row0 = next(line for line in table2.splitlines() if line.startswith("| 0 |"))
    assert f"{lqr.K:.4f}" in row0, row0
    assert f"m = {masses[0]:g}" in text  # the report names the model point of its studies
    costs = _section(text, "## Optimal J2")
    assert "not computed" not in costs, costs
    for name in MASS_AXIS["figures"]:
        assert (store.root / "figures" / f"{name}.png").is_file(), (name, notes)
    assert "not drawn" not in text
    # certificates without expectations: nothing to pass or fail
    assert "Expectations" not in _section(text, "## Stability")
    from experiments.records import read_certificates

    assert read_certificates(store).expectations_passed is None


@pytest.mark.slow
def test_closed_loop_wording_follows_the_saturation_it_ran_with(tmp_path):
    config = {
        "name": "box",
        "ocp": {"intervals": 30, "box": True},
        "sweep": {"gamma": [0, 300], "qdot0": [0.9, -0.5]},
        "fits": [{"name": "pm", "qdot0": [0.9, -0.5]}],
        "closed_loop": {"fit": "pm", "qdot0": 0.9, "horizon": 5.0, "recovery": False},
        "executor": {"kind": "serial"},
    }
    store = _solved(tmp_path, config)
    text = _section(build_report(store, log=lambda s: None).read_text(), "## Closed loop")
    assert "no saturation" not in text
    assert "torque saturated to [−m g d2, m g d1]" in text


@pytest.mark.parametrize(
    ("figures", "fits", "header"),
    [
        (
            ["fig4", "fig8", "fig9"],
            [{"name": "pm", "qdot0": [0.9, -0.9]}],
            "Figs. 4, 8, 9 and Table II.",
        ),
        (["fig10"], [{"name": "one", "qdot0": [0.9]}], "Fig. 10."),
        ([], [], "no figure and no Table II requested."),
    ],
)
def test_report_of_a_run_with_no_case_yet(tmp_path, no_solver, figures, fits, header):
    """An interrupted run: nothing committed, no analysis; the report says so and what the
    config asked for."""
    cfg = parse_config(
        {
            "name": "empty",
            "sweep": {"gamma": [0, 700], "qdot0": [0.9, -0.9]},
            "fits": fits,
            "figures": figures,
        }
    )
    store = RunStore.create(tmp_path / "run", cfg)
    text = build_report(store, log=lambda s: None).read_text()
    assert header in text.splitlines()[2]
    assert "No case is committed yet." in text
    assert "Every committed case is optimal" not in text
    assert "4 cases planned, 0 committed (none); 4 not computed." in text
    assert "Not computed (interrupted run?" in text
    if fits:
        assert "fits.json is missing" in text
    assert text.count(" not drawn: ") == len(figures)


# -- figures drawn with a helper process, the analysis with a helper process ---------------------
def _only_in_a_child(parent: int, action):
    """A figure function that does ``action()`` in any process but ``parent``, else draws."""
    import experiments.figures as F

    real = dict(F.FIGURE_FUNCTIONS)

    def make(name):
        def fig(store, *, log=None):
            if os.getpid() != parent:
                action(name)
            return real[name](store, log=log)

        return fig

    return {n: make(n) for n in real}


@pytest.mark.slow
def test_figures_shared_with_the_helper_are_the_figures_drawn_alone(run, tmp_path):
    alone = tmp_path / "alone"
    shutil.copytree(run.root, alone)
    serial = make_figures(RunStore.open(alone), log=lambda s: None)
    shared = make_figures(run, log=lambda s: None, parallel=True)
    assert list(shared) == list(serial) == list(run.config.figures)
    for name in run.config.figures:
        png = f"figures/{name}.png"
        assert (run.root / png).read_bytes() == (alone / png).read_bytes(), name
        assert _is_pdf(run.root / f"figures/{name}.pdf")


@pytest.mark.slow
def test_an_error_in_the_helper_is_raised_with_the_figure_name(run, monkeypatch):
    import experiments.figures as F

    def fail(name):
        raise ZeroDivisionError(f"no data for {name}")

    monkeypatch.setattr(F, "FIGURE_FUNCTIONS", _only_in_a_child(os.getpid(), fail))
    with pytest.raises(ZeroDivisionError, match="no data for fig") as info:
        make_figures(run, log=lambda s: None, parallel=True)
    assert any(re.search(r"while drawing fig\d+ \(in the figure helper", n)
               for n in info.value.__notes__)  # fmt: skip


@pytest.mark.slow
def test_a_dead_helper_is_reported_with_the_figure_it_was_drawing(run, monkeypatch):
    import experiments.figures as F

    monkeypatch.setattr(F, "FIGURE_FUNCTIONS", _only_in_a_child(os.getpid(), lambda n: os._exit(9)))
    with pytest.raises(RuntimeError, match=r"exit code 9\) while drawing fig\d+"):
        make_figures(run, log=lambda s: None, parallel=True)


@pytest.mark.slow
def test_the_analysis_with_a_helper_writes_the_same_files(run):
    from experiments._helper import Helper, warm_certificates
    from experiments.pipeline import analyse

    names = ("certificates.json", "switching.json", "recovery.json", "fits.json")
    before = {n: (run.root / n).read_bytes() for n in names}
    helper = Helper(warm=warm_certificates)
    try:
        assert analyse(run, helper=helper)["expectations_passed"] is True
        assert helper.alive  # the calls ran there
    finally:
        helper.close()
    assert {n: (run.root / n).read_bytes() for n in names} == before


# -- drawing once per format, the early figure helper -----------------------------------------
def test_figure_names_are_the_figure_functions():
    import experiments.figures as F
    from experiments._figure_run import CASES_ONLY, FIGURE_NAMES

    assert tuple(F.FIGURE_FUNCTIONS) == FIGURE_NAMES
    assert CASES_ONLY < set(FIGURE_NAMES)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fig4", "fig8", "fig10"])
def test_a_figure_laid_out_once_is_the_figure_savefig_lays_out(run, tmp_path, name):
    """_lay_out + savefig writes the PNG that savefig writes with the constrained layout."""
    import experiments.figures as F

    fig = F.FIGURE_FUNCTIONS[name](run, log=lambda s: None)
    assert fig.get_layout_engine() is not None
    fig.savefig(tmp_path / "matplotlib.png", dpi=F._DPI)  # lays out itself (a hidden draw)
    fig = F.FIGURE_FUNCTIONS[name](run, log=lambda s: None)
    F._lay_out(fig, F._DPI)
    assert fig.get_layout_engine() is None  # nothing left for savefig to lay out
    fig.savefig(tmp_path / "once.png", dpi=F._DPI)
    assert (tmp_path / "once.png").read_bytes() == (tmp_path / "matplotlib.png").read_bytes()


@pytest.mark.slow
def test_the_sweep_figures_need_nothing_but_the_cases(run, tmp_path):
    """What the early helper draws before the analysis: CASES_ONLY from a store of cases."""
    from experiments._figure_run import CASES_ONLY
    from experiments.figures import _draw

    bare = tmp_path / "bare"
    shutil.copytree(run.root, bare)
    for p in bare.iterdir():
        if p.name not in ("config.yaml", "cases", "manifest.jsonl"):
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    full, cases = run, RunStore.open(bare)
    for name in sorted(CASES_ONLY):
        a, b = _draw(full, name, lambda s: None), _draw(cases, name, lambda s: None)
        assert a.written and b.written, (name, b.skipped)
        assert a.paths[0].read_bytes() == b.paths[0].read_bytes(), name


@pytest.mark.slow
def test_an_early_helper_draws_the_figures_drawn_alone(run, tmp_path):
    """fork() before the data, cases_ready(), start(): the same figures as drawn serially."""
    from experiments._figure_run import FigureRun

    alone = tmp_path / "alone"
    shutil.copytree(run.root, alone)
    serial = make_figures(RunStore.open(alone), log=lambda s: None)
    job = FigureRun(run, log=lambda s: None).fork()
    try:
        job.cases_ready()
        job.start()
        shared = job.finish()
    finally:
        job.cancel()
    assert list(shared) == list(serial) == list(run.config.figures)
    assert all(o.written for o in shared.values())
    for name in run.config.figures:
        png = f"figures/{name}.png"
        assert (run.root / png).read_bytes() == (alone / png).read_bytes(), name
        assert _is_pdf(run.root / f"figures/{name}.pdf")


@pytest.mark.slow
def test_an_early_helper_that_cannot_open_the_store_names_the_figure(run, monkeypatch):
    """A failure of the helper before its first figure (opening its own store) comes back
    as that figure's error, with the figure's name, not as an unnamed dead helper."""
    from experiments._figure_run import FigureRun

    def broken(self):
        raise OSError("the run directory went away")

    monkeypatch.setattr(FigureRun, "_own_store", broken)  # forked into the helper
    job = FigureRun(run, log=lambda s: None).fork()
    try:
        job.cases_ready()
        job.start()
        with pytest.raises(OSError, match="went away") as info:
            job.finish()
    finally:
        job.cancel()
    assert any("fig" in note for note in getattr(info.value, "__notes__", [])), info.value
