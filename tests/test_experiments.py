"""Experiment configs, the sweep engine, the store: validation, extends, resume after SIGKILL,
failed cases, executors, the paper config end to end."""

from __future__ import annotations

import csv
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from experiments.config import ConfigError, load_config, parse_config
from experiments.pipeline import analyse
from experiments.store import RunExistsError, RunStore
from experiments.sweep import plan, run_sweep

PAPER = Path(__file__).resolve().parents[1] / "experiments" / "paper.yaml"
#: columns that depend on the machine's speed, not on the numbers
TIMING = {"solve_time_s", "check_time_s"}


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


SMALL = """
    name: small
    ocp: {intervals: 30}
    sweep:
      gamma: [0, 300, 700]
      qdot0: [0.9, -0.9]
    fits:
      - {name: pm, qdot0: [0.9, -0.9]}
    executor: {kind: serial}
"""


def _untimed(row: dict) -> dict:
    """A stored row without the wall times, its own and those of the result it holds."""
    out = {k: v for k, v in row.items() if k not in TIMING}
    if "result" in out:
        stats = {k: v for k, v in out["result"]["stats"].items() if not k.endswith("_time_s")}
        out["result"] = {**out["result"], "stats": stats}
    return out


def _rows(path: Path) -> list[dict]:
    with open(path / "results.csv") as fh:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(fh)]


class TestConfig:
    def test_paper_config_loads(self):
        cfg = load_config(PAPER)
        assert cfg.sweep.gamma == [100.0 * i for i in range(8)]
        assert sorted(cfg.sweep.qdot0) == [-0.9, -0.8, -0.5, 0.5, 0.8, 0.9]
        # by similarity one chain at |q̇0| = 0.9: 8 + 7 + 7 distinct γ r² (γ = 0 is shared)
        (chain,) = plan(cfg)
        assert len(chain.case_ids) == 48 and chain.solves == 22
        direct = cfg.model_copy(
            update={"executor": cfg.executor.model_copy(update={"similarity": False})}
        )
        assert len(plan(direct)) == 6 and all(len(c.gammas) == 8 for c in plan(direct))

    @pytest.mark.parametrize(
        "snippet, line, words",
        [
            ("ocp: {degre: 3}", 8, ["ocp.degre", "unknown key"]),
            ("ocp: {degree: three}", 8, ["ocp.degree", "three"]),
            ("ocp: {horizon: -1}", 8, ["ocp.horizon", "greater than 0"]),
            ("lqr_figure: {delta: -1}", 8, ["lqr_figure.delta"]),
            ("executor: {kind: threads}", 8, ["executor.kind", "threads"]),
            ("model: {m: -3}", 8, ["model", "m must be > 0"]),
        ],
    )
    def test_errors_name_key_value_and_line(self, tmp_path, snippet, line, words):
        text = (
            (
                SMALL.replace("    executor: {kind: serial}\n", "").replace(
                    "    ocp: {intervals: 30}\n", ""
                )
            )
            + "    "
            + snippet
            + "\n"
        )
        p = _write(tmp_path, "c.yaml", text)
        with pytest.raises(ConfigError) as err:
            load_config(p)
        msg = str(err.value)
        assert f"line {line}" in msg, msg
        for w in words:
            assert w in msg, msg

    def test_bad_sweep_values(self, tmp_path):
        p = _write(
            tmp_path,
            "c.yaml",
            SMALL.replace("qdot0: [0.9, -0.9]", "qdot0: [0.9, -0.9]\n      delta: [-1.5]", 1),
        )
        with pytest.raises(ConfigError, match=r"line 7: sweep.delta: delta must be > -1"):
            load_config(p)
        p = _write(tmp_path, "e.yaml", SMALL.replace("gamma: [0, 300, 700]", "gamma: []"))
        with pytest.raises(ConfigError, match=r"line 5: sweep.gamma"):
            load_config(p)

    def test_fit_group_must_be_in_the_sweep(self):
        with pytest.raises(ConfigError, match="fit group 'x' uses qdot0"):
            parse_config(
                {
                    "name": "a",
                    "sweep": {"gamma": [0], "qdot0": [0.9]},
                    "fits": [{"name": "x", "qdot0": [0.5]}],
                }
            )

    def test_box_fit_beyond_capture_bound(self):
        with pytest.raises(ConfigError, match="capture bound"):
            parse_config(
                {
                    "name": "a",
                    "ocp": {"box": True},
                    "sweep": {"gamma": [0], "qdot0": [0.9, -0.9]},
                    "fits": [{"name": "pm", "qdot0": [0.9, -0.9]}],
                }
            )

    def test_extends(self, tmp_path):
        child = _write(
            tmp_path,
            "child.yaml",
            f"""
            extends: {PAPER}
            name: child
            ocp: {{intervals: 30}}
            sweep:
              gamma: [0, 700]
              qdot0: [0.9, -0.9]
            fits:
              - {{name: table2, qdot0: [0.9, -0.9]}}
        """,
        )
        cfg = load_config(child)
        assert cfg.name == "child" and cfg.ocp.intervals == 30
        assert cfg.ocp.degree == 5  # inherited, merged key by key
        assert cfg.certificates is not None and cfg.certificates.fit == "table2"
        bad = _write(tmp_path, "bad.yaml", "extends: child.yaml\nocp: {scheme: euler}\n")
        with pytest.raises(ConfigError, match=r"bad.yaml: line 2: ocp.scheme"):
            load_config(bad)

    def test_circular_extends(self, tmp_path):
        _write(tmp_path, "a.yaml", "extends: b.yaml\n")
        _write(tmp_path, "b.yaml", "extends: a.yaml\n")
        with pytest.raises(ConfigError, match="circular"):
            load_config(tmp_path / "a.yaml")


class TestStore:
    def test_never_overwrites_silently(self, tmp_path):
        cfg = load_config(_write(tmp_path, "c.yaml", SMALL))
        RunStore.create(tmp_path / "run", cfg)
        with pytest.raises(RunExistsError, match="--resume"):
            RunStore.create(tmp_path / "run", cfg)
        other = cfg.model_copy(update={"name": "other"})
        with pytest.raises(RunExistsError, match="another config"):
            RunStore.create(tmp_path / "run", other, resume=True)

    @pytest.mark.slow
    def test_failed_case_is_recorded_and_the_rest_complete(self, tmp_path, monkeypatch):
        from ocp import collocation

        real = collocation.DirectSolver.solve

        def flaky(self, gamma, qdot0, delta=0.0, **kw):
            if gamma == 300.0 and qdot0 < 0:
                raise RuntimeError("injected failure")
            return real(self, gamma, qdot0, delta, **kw)

        monkeypatch.setattr(collocation.DirectSolver, "solve", flaky)
        # every case solved directly (by similarity the -0.9 cases are mapped, not solved)
        text = SMALL.replace("{kind: serial}", "{kind: serial, similarity: false}")
        cfg = load_config(_write(tmp_path, "c.yaml", text))
        store = RunStore.create(tmp_path / "run", cfg)
        counts = run_sweep(cfg, store, progress=False)
        assert counts == {"total": 6, "skipped": 0, "solved": 6, "failed": 1}
        rows = {r["case_id"]: r for r in store.rows()}
        bad = rows["g300_v-0p9_d0"]
        assert bad["status"] == "error" and "injected failure" in bad["message"]
        assert all(r["status"] == "optimal" for k, r in rows.items() if k != "g300_v-0p9_d0")
        analyse(store)
        fits = store.read_json("fits.json")
        failed = [f for f in fits if f["status"] != "ok"]
        assert [f["gamma"] for f in failed] == [300.0]
        assert "no optimal trajectory" in failed[0]["message"]
        assert "injected failure" in failed[0]["message"]


def _ankle(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, CI="1")
    return subprocess.Popen(
        [sys.executable, "-m", "experiments.cli", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


@pytest.mark.slow
def test_resume_after_sigkill_gives_identical_results(tmp_path):
    # 120 γ (240 cases), each solved (no similarity): ~1.5 s of solves, so that the kill comes
    # between two groups of commits (cases are committed in groups of about COMMIT_INTERVAL,
    # 0.25 s, which holds some 40 warm solves)
    gammas = ", ".join(str(5 * i) for i in range(120))
    text = SMALL.replace("gamma: [0, 300, 700]", f"gamma: [{gammas}]")
    cfg = _write(
        tmp_path, "c.yaml", text.replace("{kind: serial}", "{kind: serial, similarity: false}")
    )
    ref = tmp_path / "ref"
    p = _ankle("run", str(cfg), "--out", str(ref), "--no-figures", "--quiet")
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    killed = tmp_path / "killed"
    p = _ankle("run", str(cfg), "--out", str(killed), "--no-figures", "--quiet")
    cases = killed / "cases"
    deadline = time.time() + 120
    while time.time() < deadline:
        n = len(list(cases.glob("*.npz"))) if cases.is_dir() else 0
        if n >= 5:
            break
        time.sleep(0.01)
    os.kill(p.pid, signal.SIGKILL)
    p.wait(timeout=30)
    n_before = len(list(cases.glob("*.npz")))
    assert 5 <= n_before < 240, n_before  # killed mid-run
    p = _ankle("run", str(cfg), "--out", str(killed), "--resume", "--no-figures")
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert f"{240 - n_before} computed now, {n_before} from before" in out
    assert _rows(killed) == _rows(ref)


@pytest.mark.slow
def test_dask_executor_matches_process_pool(tmp_path):
    distributed = pytest.importorskip("distributed")
    cfg = load_config(
        _write(
            tmp_path,
            "c.yaml",
            SMALL.replace("{kind: serial}", "{kind: process, workers: 2, pool: always}"),
        )
    )
    pool = RunStore.create(tmp_path / "pool", cfg)
    run_sweep(cfg, pool, progress=False)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        dcfg = cfg.model_copy(
            update={
                "executor": cfg.executor.model_copy(
                    update={"kind": "dask", "address": cluster.scheduler_address}
                )
            }
        )
        dstore = RunStore.create(tmp_path / "dask", dcfg)
        run_sweep(dcfg, dstore, progress=False)
    assert [_untimed(r) for r in pool.rows()] == [_untimed(r) for r in dstore.rows()]


REDUCED = """
    extends: {paper}
    name: paper-reduced
    ocp: {{intervals: 30, check_refinement: false}}
    closed_loop: {{fit: table2, qdot0: 0.9, horizon: 10.0, recovery: false}}
    executor: {{kind: process, workers: 2}}
"""


@pytest.mark.slow
@pytest.mark.parametrize("quiet", [True, False])
def test_run_verbosity(tmp_path, quiet):
    """--quiet: empty stderr and the run directory as the only stdout line; without it (not a
    TTY, so no bars) one line per phase with its elapsed time."""
    cfg = _write(tmp_path, "c.yaml", SMALL)
    out = tmp_path / "run"
    p = _ankle("run", str(cfg), "--out", str(out), "--no-figures", *(["--quiet"] * quiet))
    stdout, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    if quiet:
        assert stderr == ""
        assert stdout.splitlines() == [str(out)]
    else:
        assert "run directory: " + str(out) in stdout
        for phase in ("sweep: ", "cases: ", "fits: "):
            assert phase in stderr, (phase, stderr)
        assert re.search(r"fits: .*\(\d+\.\d s\)", stderr), stderr


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """The paper config end to end, on a reduced mesh and without the recovery bisections."""
    tmp = tmp_path_factory.mktemp("paper")
    cfg = _write(tmp, "reduced.yaml", REDUCED.format(paper=PAPER))
    out = tmp / "run"
    p = _ankle("run", str(cfg), "--out", str(out), "--quiet")
    stdout, stderr = p.communicate(timeout=600)
    return p.returncode, stdout, stderr, out


@pytest.mark.slow
def test_paper_config_end_to_end(paper_run):
    code, stdout, stderr, out = paper_run
    assert stdout.strip() == str(out), stderr  # --quiet: the path and nothing else
    for name in (
        "config.yaml",
        "provenance.json",
        "results.csv",
        "fits.json",
        "certificates.json",
        "closed_loop.npz",
        "lqr.npz",
        "report.md",
    ):
        assert (out / name).is_file(), name
    with open(out / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 48
    for col in (
        "gamma",
        "qdot0",
        "delta",
        "status",
        "cost",
        "peak_torque",
        "peak_power",
        "K1",
        "D1",
        "K2",
        "D2",
    ):
        assert col in rows[0], col
    assert all(r["status"] == "optimal" for r in rows)
    for fig in ("fig3", "fig4", "fig5", "fig6", "fig7", "fig8", "fig9", "fig10", "fig11"):
        assert (out / "figures" / f"{fig}.png").is_file(), fig
        assert (out / "figures" / f"{fig}.pdf").is_file(), fig
    report = (out / "report.md").read_text()
    assert "Table II" in report and "110.51" in report  # the paper's value, side by side
    prov = RunStore.open(out).read_json("provenance.json")
    assert prov["config_hash"] == load_config(out / "config.yaml").digest()
    assert "casadi" in prov["packages"]
    # the paper config's expectations hold (they are checked in CI too), so the run exits 0
    certs = RunStore.open(out).read_json("certificates.json")
    assert certs["passed"] is True and code == 0, stdout
    table = {
        f["gamma"]: f for f in RunStore.open(out).read_json("fits.json") if f["group"] == "table2"
    }
    # Table II, gamma = 400, at the report's acceptance tolerances against the paper
    from experiments.report import TABLE_II_TOLERANCE
    from fitting import PAPER_TABLE_II

    paper = PAPER_TABLE_II[400]
    assert table[400.0]["K1"] == pytest.approx(paper.K1, rel=TABLE_II_TOLERANCE["K1"])
    assert table[400.0]["D2"] == pytest.approx(paper.D2, rel=TABLE_II_TOLERANCE["D2"])


@pytest.mark.slow
def test_report_rebuilds_from_a_stored_run(paper_run, tmp_path, monkeypatch):
    import shutil

    from ocp import collocation

    _, _, _, out = paper_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    shutil.rmtree(copy / "figures")
    (copy / "report.md").unlink()

    def no_solving(*a, **k):
        raise AssertionError("ankle report must not solve")

    monkeypatch.setattr(collocation.DirectSolver, "solve", no_solving)
    from experiments.cli import main

    assert main(["report", str(copy)]) == 0
    # the same report, but for the directory it names
    assert (copy / "report.md").read_text() == (out / "report.md").read_text().replace(
        str(out), str(copy)
    )
    assert (copy / "figures" / "fig4.png").is_file()


@pytest.mark.slow
def test_model_parameter_axis(tmp_path):
    """A sweep over a model parameter: one chain per value, the value in results.csv, and a
    heavier body needs more torque for the same impact (K, D of (6) scale with m)."""
    cfg = load_config(
        _write(
            tmp_path,
            "m.yaml",
            """
        name: mass
        ocp: {intervals: 30}
        sweep:
          gamma: [0, 300]
          qdot0: [0.9]
          model: {m: [16.5, 20.0]}
        fits:
          - {name: one, qdot0: [0.9]}
        executor: {kind: serial}
    """,
        )
    )
    assert len(plan(cfg)) == 2
    store = RunStore.create(tmp_path / "run", cfg)
    assert run_sweep(cfg, store, progress=False)["failed"] == 0
    analyse(store)
    with open(tmp_path / "run" / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted({r["model.m"] for r in rows}) == ["16.5", "20.0"]
    peak = {(r["model.m"], r["gamma"]): float(r["peak_torque"]) for r in rows}
    assert peak[("20.0", "0.0")] > peak[("16.5", "0.0")]
    from ocp import PendulumModel

    # γ = 0 is the LQR closed form of each model: peak torque D q̇0 (the gates certify 1e-9)
    assert peak[("20.0", "0.0")] == pytest.approx(PendulumModel(m=20.0).lqr().D * 0.9, rel=1e-6)
    assert all(r["K1"] for r in rows)  # every case got the gains of its own fit


@pytest.mark.parametrize(
    "sweep, words",
    [
        ("gamma: {start: 0, stop: .inf, step: 1}", "finite"),
        ("gamma: {start: 0, stop: 10, step: .nan}", "finite"),
        ("gamma: {start: 0, stop: 1e9, step: 1}", "more than"),
        ("gamma: [0, 100, 100]", "must not repeat"),
        ("model: {m: [16.5, -1]}", "m must be > 0"),
    ],
)
def test_more_bad_sweeps(tmp_path, sweep, words):
    text = SMALL.replace("gamma: [0, 300, 700]", "gamma: [0, 300, 700]\n      " + sweep)
    if sweep.startswith("gamma"):
        text = SMALL.replace("gamma: [0, 300, 700]", sweep)
    with pytest.raises(ConfigError, match=words):
        load_config(_write(tmp_path, "c.yaml", text))


def test_closed_loop_impact_must_be_nonzero():
    with pytest.raises(ConfigError, match=r"closed_loop\.qdot0"):
        parse_config(
            {
                "name": "a",
                "sweep": {"gamma": [0], "qdot0": [0.9]},
                "fits": [{"name": "f", "qdot0": [0.9]}],
                "closed_loop": {"fit": "f", "qdot0": 0.0},
            }
        )


@pytest.mark.slow
def test_box_config_with_closed_loop_and_model_axis(tmp_path):
    """Torque limits and a model axis together: the closed loop saturates like the optimum
    (its reference), and the studies use the first model point of the sweep."""
    cfg = load_config(
        _write(
            tmp_path,
            "b.yaml",
            """
        name: box
        ocp: {intervals: 30, box: true}
        sweep:
          gamma: [0, 300]
          qdot0: [0.9, -0.5]
          model: {m: [16.5, 18.0]}
        fits:
          - {name: pm, qdot0: [0.9, -0.5]}
        certificates: {fit: pm}
        closed_loop: {fit: pm, qdot0: 0.9, horizon: 5.0, recovery: false}
        executor: {kind: serial}
    """,
        )
    )
    store = RunStore.create(tmp_path / "run", cfg)
    assert run_sweep(cfg, store, progress=False)["failed"] == 0
    analyse(store)
    sims = store.read_arrays("closed_loop.npz")[1]
    assert [s["gamma"] for s in sims] == [0.0, 300.0]
    # saturated like the optimum: x_cop never leaves the foot, and the gap is >= 0
    assert all(s["max_x_cop"] <= 0.115 * (1 + 1e-9) and s["gap"] >= 0 for s in sims), sims
    certs = store.read_json("certificates.json")
    assert set(certs["fitted"]["gain_sets"]) == {"0.0", "300.0"}
