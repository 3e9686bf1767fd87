"""The run store and the sweep driver: corruption is detected and named, the run directory is
locked, interrupted writes are cleaned up, failed cases can be retried, bad configs and Dask
addresses are refused up front, and Ctrl-C keeps what was solved.

One small real run (γ = 0, 700 at q̇0 = ±0.9, 30 intervals, serial) is solved once per module;
every test works on its own copy.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as hs

from experiments.cli import main
from experiments.config import ConfigError, load_config, parse_config
from experiments.pipeline import run_experiment
from experiments.store import CorruptRunError, RunLockedError, RunStore, decode_case
from experiments.sweep import (
    DASK_CONNECT_TIMEOUT,
    MAX_CASES,
    SweepError,
    check_address,
    count_cases,
    run_sweep,
)

SMALL = {
    "name": "small",
    "ocp": {"intervals": 30},
    "sweep": {"gamma": [0, 700], "qdot0": [0.9, -0.9]},
    "fits": [{"name": "pm", "qdot0": [0.9, -0.9]}],
    "executor": {"kind": "serial"},
}
#: columns that depend on the machine's speed, not on the numbers
TIMING = {"solve_time_s", "check_time_s"}
IDS = ["g0_v+0p9_d0", "g700_v+0p9_d0", "g0_v-0p9_d0", "g700_v-0p9_d0"]


def _quiet(msg: str) -> None:
    pass


def _csv(root: Path) -> list[dict]:
    with open(root / "results.csv") as fh:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(fh)]


def _report(root: Path, capsys) -> tuple[int, str]:
    """``ankle report ROOT`` in this process: exit code and stderr."""
    capsys.readouterr()
    code = main(["report", str(root)])
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def solved(tmp_path_factory) -> Path:
    """A complete run directory of the small config (no figures)."""
    root = tmp_path_factory.mktemp("store") / "run"
    summary = run_experiment(
        parse_config(SMALL), str(root), progress=False, figures=False, log=_quiet
    )
    assert summary.cases["failed"] == 0
    return root


@pytest.fixture
def run(solved: Path, tmp_path: Path) -> Path:
    root = tmp_path / "run"
    shutil.copytree(solved, root)
    return root


def _resume(root: Path, **kw) -> dict:
    lines: list[str] = []
    summary = run_experiment(
        parse_config(SMALL),
        str(root),
        resume=True,
        progress=False,
        figures=False,
        log=lines.append,
        **kw,
    )
    return {"counts": summary.cases, "log": lines}


# ---------------------------------------------------------------------------------------------
# what a commit records
# ---------------------------------------------------------------------------------------------
def test_manifest_records_the_checksum_of_every_case(solved):
    store = RunStore.open(solved)
    lines = [json.loads(x) for x in (solved / "manifest.jsonl").read_text().splitlines()]
    assert sorted(e["case_id"] for e in lines) == sorted(IDS)
    for e in lines:
        data = (solved / "cases" / f"{e['case_id']}.npz").read_bytes()
        assert e["sha256"] == hashlib.sha256(data).hexdigest()  # computed here, independently
        assert e["size"] == len(data)
        assert decode_case(data)[0]["case_id"] == e["case_id"]  # the id is inside the file too
    assert store.completed() == set(IDS)
    store.verify()
    for cid in IDS:  # the row alone is the row of the whole file
        row, arrays = store.load_case(cid)
        assert store.load_case(cid, arrays=False) == (row, {}) and arrays
    derived = json.loads((solved / "derived.json").read_text())
    assert set(derived["cases"]) == set(IDS)
    assert {"results.csv", "fits.json"} <= set(derived["files"])


# ---------------------------------------------------------------------------------------------
# the case file format and group commits
# ---------------------------------------------------------------------------------------------
ARRAY_KINDS = {
    "float matrix": np.arange(12.0).reshape(4, 3) / 7.0,
    "transposed (not C-contiguous)": (np.arange(12.0).reshape(4, 3) / 7.0).T,
    "every other (strided)": np.linspace(0.0, 1.0, 21)[::2],
    "non-finite": np.array([np.nan, np.inf, -np.inf, -0.0, 5e-324]),
    "empty": np.zeros((0, 2)),
    "0-d float": np.array(2.5),
    "int32": np.arange(5, dtype=np.int32),
    "bool": np.array([True, False, True]),
    "text": np.array("héllo, wörld"),
    "big-endian": np.arange(4.0).astype(">f8"),
}


@pytest.mark.parametrize("kind", list(ARRAY_KINDS))
def test_case_file_is_the_npz_numpy_writes_and_reads(kind):
    import io

    from experiments.store import encode_case

    a = ARRAY_KINDS[kind]
    row = {"case_id": "c", "cost": np.float64(0.25), "t_switch": float("nan"), "n": np.int64(3)}
    data = encode_case(row, {"a": a, "b": np.ones(3)})
    assert zipfile.ZipFile(io.BytesIO(data)).testzip() is None  # every member's CRC-32 checks
    assert encode_case(row, {"a": a, "b": np.ones(3)}) == data  # the same case, the same bytes
    ref = io.BytesIO()
    np.savez(ref, a=a, b=np.ones(3))
    with (
        np.load(io.BytesIO(data), allow_pickle=False) as ours,
        np.load(io.BytesIO(ref.getvalue())) as theirs,
    ):
        assert set(ours.files) == {"a", "b", "meta"}
        for k in ("a", "b"):
            assert ours[k].dtype == theirs[k].dtype and ours[k].shape == theirs[k].shape
            assert ours[k].tobytes() == theirs[k].tobytes()  # bit for bit, NaN and -0.0 too
    back, _ = decode_case(data)
    assert back["case_id"] == "c" and back["cost"] == 0.25 and back["n"] == 3
    assert np.isnan(back["t_switch"])  # a row with NaN or numpy scalars is still strict JSON


@given(
    hs.text(
        hs.characters(codec="utf-8") | hs.sampled_from(["\x00", "\ud800", "\U0001f600"]),
        max_size=40,
    )
)
def test_text_member_is_the_npy_numpy_writes(text):
    """The row's text member is written without numpy: the same bytes as numpy's array of
    it, whatever the text (empty, NUL at the end, astral, a lone surrogate)."""
    from experiments.store import _npy_bytes, _npy_text

    assert _npy_text(text) == _npy_bytes(np.array(text))


def test_case_beyond_the_plain_zip_format_is_still_a_case(monkeypatch):
    """Past the plain zip format's limits, numpy writes the case (zip64): the row and the
    arrays come back the same."""
    import experiments.store as store

    row = {"case_id": "c", "message": "héllo", "cost": 0.5}
    arrays = {"x": np.arange(6.0).reshape(3, 2)}
    monkeypatch.setattr(store, "_ZIP_MAX", 10)  # every archive "too large" for the plain format
    back, got = decode_case(store.encode_case(row, arrays))
    assert back == row and got.keys() == arrays.keys()
    assert got["x"].tobytes() == arrays["x"].tobytes()


def _small_cases() -> list[tuple[str, bytes]]:
    """The four ids of SMALL as error cases with an array each, encoded."""
    from experiments.store import encode_case

    xs = (np.arange(3.0), np.ones(2), np.zeros(0), np.eye(2))
    return [
        (cid, encode_case({"case_id": cid, "status": "error", "message": ""}, {"x": x}))
        for cid, x in zip(IDS, xs, strict=True)
    ]


@pytest.mark.parametrize("open_files", [64, 3])  # the group in one slice, or in two
def test_commit_many_records_every_case_of_the_group(tmp_path, monkeypatch, open_files):
    import experiments.store as st

    monkeypatch.setattr(st, "_OPEN_FILES", open_files)
    cases = _small_cases()
    with RunStore.create(tmp_path / "r", parse_config(SMALL)) as store:
        store.commit_many(cases)
        assert store.completed() == set(IDS) and not store.corrupt()
        with pytest.raises(ValueError, match="repeated case ids"):
            store.commit_many([cases[0], cases[0]])
    lines = [json.loads(x) for x in (tmp_path / "r" / "manifest.jsonl").read_text().splitlines()]
    assert [e["case_id"] for e in lines] == IDS
    for (cid, data), e in zip(cases, lines, strict=True):
        assert (tmp_path / "r" / "cases" / f"{cid}.npz").read_bytes() == data
        assert e["sha256"] == hashlib.sha256(data).hexdigest()
    assert not list((tmp_path / "r" / "cases").glob(".*.tmp"))


def test_staged_cases_are_committed_as_the_same_files(tmp_path):
    """A case file staged where it was solved (a pool worker) and one sent as bytes end up
    as the same file: same bytes, checksum, mode, and nothing temporary left."""
    from experiments.store import stage_case

    cases = _small_cases()
    with (
        RunStore.create(tmp_path / "sent", parse_config(SMALL)) as sent,
        RunStore.create(tmp_path / "staged", parse_config(SMALL)) as staged,
    ):
        sent.commit_many(cases)
        group = [(cid, stage_case(staged.cases_dir, cid, data)) for cid, data in cases]
        assert all(d.size == len(data) for (_, data), (_, d) in zip(cases, group, strict=True))
        staged.commit_many(group)
        assert staged.completed() == set(IDS) and not staged.corrupt()
    a, b = (tmp_path / "sent" / "cases"), (tmp_path / "staged" / "cases")
    for cid, data in cases:
        assert (b / f"{cid}.npz").read_bytes() == data
        assert (b / f"{cid}.npz").stat().st_mode == (a / f"{cid}.npz").stat().st_mode
    assert (tmp_path / "staged" / "manifest.jsonl").read_text() == (
        tmp_path / "sent" / "manifest.jsonl"
    ).read_text()
    assert not list(b.glob(".*.tmp"))


@pytest.mark.parametrize("damage", ["truncated", "elsewhere"])
def test_a_staged_file_not_as_written_fails_the_whole_group(tmp_path, damage):
    """A staged file cut short after it was written, or not in the cases directory: the group
    is refused, naming the file, and nothing of it is committed; its temporary files in the
    cases directory are removed, a file elsewhere is not touched."""
    from experiments.store import stage_case

    cases = _small_cases()
    other = tmp_path / "other"
    other.mkdir()
    with RunStore.create(tmp_path / "r", parse_config(SMALL)) as store:
        group = [(cid, stage_case(store.cases_dir, cid, data)) for cid, data in cases[:2]]
        group.append(cases[2])  # sent as bytes: written by the commit itself
        cid, data = cases[3]
        bad = stage_case(other if damage == "elsewhere" else store.cases_dir, cid, data)
        if damage == "truncated":
            os.truncate(bad.path, bad.size // 2)
        group.append((cid, bad))
        words = "is not in" if damage == "elsewhere" else f"has {bad.size // 2} bytes, not the"
        with pytest.raises(ValueError, match=f"staged file .*{Path(bad.path).name} .*{words}"):
            store.commit_many(group)
        assert not store.completed() and not (tmp_path / "r" / "manifest.jsonl").exists()
    assert not list((tmp_path / "r" / "cases").iterdir())
    left = [Path(bad.path).name] if damage == "elsewhere" else []
    assert [p.name for p in other.iterdir()] == left


@pytest.mark.parametrize("stop_at", ["fsync", "manifest", "rename 0", "rename 2"])
def test_a_group_commit_stopped_anywhere_leaves_each_case_whole_or_absent(
    tmp_path, monkeypatch, stop_at
):
    import experiments.store as st

    root = tmp_path / "r"
    cases = _small_cases()
    renames: list[str] = []
    real_replace = os.replace

    def replace(src, dst):
        if stop_at == f"rename {len(renames)}":
            raise KeyboardInterrupt
        renames.append(dst)
        real_replace(src, dst)

    def stop(*args):
        raise KeyboardInterrupt

    with RunStore.create(root, parse_config(SMALL)) as store:
        if stop_at == "fsync":
            monkeypatch.setattr(st, "_fsync_all", stop)
        elif stop_at == "manifest":
            monkeypatch.setattr(store, "_append_manifest", stop)
        else:
            monkeypatch.setattr(st.os, "replace", replace)
        with pytest.raises(KeyboardInterrupt):
            store.commit_many(cases)
        monkeypatch.undo()
    assert not list((root / "cases").glob(".*.tmp"))  # no half-written file left behind
    again = RunStore.open(root)
    renamed = int(stop_at.split()[1]) if stop_at.startswith("rename") else 0
    assert again.completed() == set(IDS[:renamed]) and not again.corrupt()
    for cid, data in cases[:renamed]:
        assert again.case_path(cid).read_bytes() == data


def _sweep_with_solves_counted(monkeypatch, stop_after: int | None = None):
    """Count the solves of a serial sweep (and raise KeyboardInterrupt in solve number
    ``stop_after + 1``, as a Ctrl-C that reaches the solver would)."""
    import experiments.sweep as sweep

    real = sweep.solver_for
    solves = [0]

    class Counted:
        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def solve(self, *args, **kw):
            if stop_after is not None and solves[0] == stop_after:
                raise KeyboardInterrupt
            solves[0] += 1
            return self.inner.solve(*args, **kw)

    monkeypatch.setattr(sweep, "solver_for", lambda model, ocp: Counted(real(model, ocp)))
    return solves


def test_cases_are_committed_in_groups_and_each_reported_once(tmp_path, monkeypatch):
    import experiments.sweep as sweep

    monkeypatch.setattr(sweep, "COMMIT_INTERVAL", 1e9)  # only the size closes a group
    monkeypatch.setattr(sweep, "COMMIT_MAX_CASES", 5)
    groups: list[int] = []
    real = RunStore.commit_many
    monkeypatch.setattr(
        RunStore, "commit_many", lambda self, cases: (groups.append(len(cases)), real(self, cases))
    )
    cfg = parse_config(EIGHT)
    seen: list[str] = []
    with RunStore.create(tmp_path / "r", cfg) as store:
        counts = run_sweep(cfg, store, progress=False, on_case=lambda cid, st: seen.append(cid))
        assert store.completed() == set(seen)
    assert counts["solved"] == 16 and sorted(seen) == sorted(set(seen))
    assert groups == [5, 5, 5, 1]


def test_an_interrupt_commits_the_cases_solved_before_it(tmp_path, monkeypatch):
    """Solved cases wait for their group: Ctrl-C commits them before the sweep stops."""
    import experiments.sweep as sweep
    from experiments.sweep import SweepInterrupted

    monkeypatch.setattr(sweep, "COMMIT_INTERVAL", 1e9)  # nothing committed before the end
    solves = _sweep_with_solves_counted(monkeypatch, stop_after=4)
    cfg = parse_config(EIGHT)
    with RunStore.create(tmp_path / "r", cfg) as store:
        with pytest.raises(SweepInterrupted) as exc:
            run_sweep(cfg, store, progress=False)
        # EIGHT by similarity: each solve at q̇0 = 0.9 answers ±0.9, so 4 solves are 8 cases
        assert solves[0] == 4 and exc.value.saved == 8 == len(store.completed())
        assert not store.corrupt()
        assert all(r["status"] == "optimal" for r in store.rows())


def test_a_lost_worker_keeps_the_cases_received_before_it(tmp_path, monkeypatch):
    import experiments.sweep as sweep

    monkeypatch.setattr(sweep, "COMMIT_INTERVAL", 1e9)  # nothing committed before the end
    real = sweep._case_items

    def lost_after_five(*args):
        for n, item in enumerate(real(*args)):
            if n == 5:
                raise SweepError("a worker process failed (injected)")
            yield item

    monkeypatch.setattr(sweep, "_case_items", lost_after_five)
    cfg = parse_config(EIGHT)
    with RunStore.create(tmp_path / "r", cfg) as store:
        with pytest.raises(SweepError, match="injected"):
            run_sweep(cfg, store, progress=False)
        assert len(store.completed()) == 5 and not store.corrupt()


def _untimed(row: dict) -> dict:
    """A case's row without what depends on the machine's speed (its times)."""
    out = {k: v for k, v in row.items() if k not in TIMING}
    stats = {k: v for k, v in row["result"]["stats"].items() if not k.endswith("_time_s")}
    out["result"] = {**row["result"], "stats": stats}
    return out


@pytest.mark.slow
def test_pool_workers_stage_the_files_of_a_serial_run_and_leave_nothing_behind(
    tmp_path, monkeypatch
):
    """The pool's workers write their case files into the store: the cases are those of a
    serial run, bit for bit; a sweep that stops after five cases keeps those five, and the
    files the workers had staged beyond them are removed."""
    import experiments.sweep as sweep

    pool = {"kind": "process", "workers": 2, "pool": "always"}
    serial, pooled = parse_config(EIGHT), parse_config({**EIGHT, "executor": pool})
    with (
        RunStore.create(tmp_path / "s", serial) as s,
        RunStore.create(tmp_path / "p", pooled) as p,
    ):
        run_sweep(serial, s, progress=False)
        run_sweep(pooled, p, progress=False)
        assert p.completed() == s.completed() and len(p.completed()) == 16
        for cid in s.completed():
            (rs, xs), (rp, xp) = s.load_case(cid), p.load_case(cid)
            assert _untimed(rs) == _untimed(rp)
            assert xs.keys() == xp.keys()
            assert all(xs[k].tobytes() == xp[k].tobytes() for k in xs)  # bit for bit
    assert not list((tmp_path / "p" / "cases").glob(".*.tmp"))

    real = sweep._case_items
    staged_beyond: list[int] = []

    def lost_after_five(*args):
        for n, item in enumerate(real(*args)):
            if n == 5:
                # let the workers stage the rest of their chains, as a stalled driver would
                time.sleep(3.0)
                staged_beyond.append(len(list((tmp_path / "q" / "cases").glob(".*.tmp"))))
                raise SweepError("a worker process failed (injected)")
            yield item

    monkeypatch.setattr(sweep, "_case_items", lost_after_five)
    with RunStore.create(tmp_path / "q", pooled) as q:
        with pytest.raises(SweepError, match="injected"):
            run_sweep(pooled, q, progress=False)
        assert len(q.completed()) == 5 and not q.corrupt()
    assert staged_beyond[0] > 0  # the test saw files to remove
    assert not list((tmp_path / "q" / "cases").glob(".*.tmp"))


# ---------------------------------------------------------------------------------------------
# corrupted case files
# ---------------------------------------------------------------------------------------------
def _truncate(p: Path, other: Path) -> None:
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _empty(p: Path, other: Path) -> None:
    p.write_bytes(b"")


def _garbage(p: Path, other: Path) -> None:
    p.write_bytes(np.random.default_rng(7).bytes(5000))


def _zip_not_a_case(p: Path, other: Path) -> None:
    np.savez(p, t=np.arange(3.0))  # a valid npz archive with no meta


def _zip_of_text(p: Path, other: Path) -> None:
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("readme.txt", "hello")


def _copied_over(p: Path, other: Path) -> None:
    shutil.copyfile(other, p)


CORRUPTIONS = {
    "truncated": (_truncate, "not an npz archive"),
    "zero-length": (_empty, "empty"),
    "garbage": (_garbage, "not an npz archive"),
    "npz-not-a-case": (_zip_not_a_case, "not a case file"),
    "zip-of-text": (_zip_of_text, "not a case file"),
    "another-case-copied-over": (_copied_over, "holds case 'g0_v+0p9_d0'"),
}


@pytest.mark.parametrize("kind", list(CORRUPTIONS))
def test_corrupt_case_is_named_refused_by_report_and_recomputed_on_resume(
    run, solved, kind, capsys
):
    corrupt, words = CORRUPTIONS[kind]
    victim = run / "cases" / "g700_v+0p9_d0.npz"
    corrupt(victim, run / "cases" / "g0_v+0p9_d0.npz")
    store = RunStore.open(run)
    assert store.completed() == set(IDS) - {"g700_v+0p9_d0"}
    problem = store.corrupt()["g700_v+0p9_d0"]
    assert problem.startswith(str(victim)) and words in problem, problem
    with pytest.raises(CorruptRunError, match="g700_v"):
        store.load_case("g700_v+0p9_d0")  # a reader never gets the wrong numbers
    with pytest.raises(CorruptRunError, match="g700_v"):
        store.load_case("g700_v+0p9_d0", arrays=False)  # nor the wrong row
    code, err = _report(run, capsys)
    assert code == 2 and str(victim) in err and words in err, err
    assert len(err.strip().splitlines()) == 1, err
    got = _resume(run)
    assert got["counts"]["solved"] == 1 and got["counts"]["skipped"] == 3
    assert any("recomputing" in x and str(victim) in x for x in got["log"]), got["log"]
    assert _csv(run) == _csv(solved)
    assert json.loads((run / "fits.json").read_text()) == json.loads(
        (solved / "fits.json").read_text()
    )
    assert _report(run, capsys)[0] == 0


def test_copied_over_case_does_not_reach_results_or_fits(run, solved):
    # the γ = 700 file replaced by the γ = 0 one: without the check, results.csv held g0 twice
    # and the γ = 700 fit took the γ = 0 trajectories
    shutil.copyfile(run / "cases" / "g0_v-0p9_d0.npz", run / "cases" / "g700_v-0p9_d0.npz")
    _resume(run)
    ids = [r["case_id"] for r in _csv(run)]
    assert sorted(ids) == sorted(IDS)
    fits = {f["gamma"]: f for f in json.loads((run / "fits.json").read_text())}
    ref = {f["gamma"]: f for f in json.loads((solved / "fits.json").read_text())}
    assert fits[700.0]["K2"] == ref[700.0]["K2"]  # the same solves in the same order
    assert fits[700.0]["K2"] != fits[0.0]["K2"]


def test_torn_manifest_line_is_reported_and_its_case_recomputed(run, solved, capsys):
    manifest = run / "manifest.jsonl"
    text = manifest.read_text()
    last = json.loads(text.splitlines()[-1])["case_id"]
    manifest.write_text(text[: len(text) - 30])  # a kill while the last line was appended
    code, err = _report(run, capsys)
    assert code == 2 and str(manifest) in err and "torn" in err, err
    got = _resume(run)
    assert got["counts"]["solved"] == 1
    assert RunStore.open(run).completed() == set(IDS)
    assert last in {json.loads(x)["case_id"] for x in manifest.read_text().splitlines()}
    assert _csv(run) == _csv(solved)


# ---------------------------------------------------------------------------------------------
# analysis files: garbage and staleness
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["fits.json", "provenance.json", "derived.json", "results.csv"])
def test_garbage_or_edited_analysis_file_is_named(run, name, capsys):
    (run / name).write_text('{"K1": 110.5, oops')
    code, err = _report(run, capsys)
    assert code == 2 and str(run / name) in err, err
    assert len(err.strip().splitlines()) == 1, err


def test_garbage_config_yaml_is_named(run, capsys):
    (run / "config.yaml").write_text("name: [unclosed\n")
    code, err = _report(run, capsys)
    assert code == 2 and str(run / "config.yaml") in err and "not valid YAML" in err, err


def test_fits_of_cases_that_are_gone_or_changed_are_refused(run, capsys):
    (run / "cases" / "g0_v-0p9_d0.npz").unlink()
    code, err = _report(run, capsys)
    assert code == 2 and "stale" in err and "gone: g0_v-0p9_d0" in err, err
    assert str(run / "fits.json") in err
    # a case committed again (verifies on its own) after the analysis: the fits are stale
    _resume(run)
    assert _report(run, capsys)[0] == 0
    store = RunStore.open(run)
    row, arrays = store.load_case("g700_v+0p9_d0")
    store.commit_case("g700_v+0p9_d0", {**row, "cost": row["cost"] * 2}, arrays)
    code, err = _report(run, capsys)
    assert code == 2 and "changed: g700_v+0p9_d0" in err, err


def test_an_analysis_without_its_record_is_refused(run, capsys):
    (run / "derived.json").unlink()  # what a kill during the analysis leaves
    code, err = _report(run, capsys)
    assert code == 2 and "no record" in err and str(run / "fits.json") in err, err


# ---------------------------------------------------------------------------------------------
# lock, clean-up, order, durability
# ---------------------------------------------------------------------------------------------
def test_second_writer_is_refused_while_one_runs(run, capsys):
    cfg = parse_config(SMALL)
    with RunStore.create(run, cfg, resume=True):
        with pytest.raises(RunLockedError, match="another 'ankle run'"):
            RunStore.create(run, cfg, resume=True)
        cfg_file = run.parent / "c.yaml"
        cfg_file.write_text(json.dumps(SMALL))  # JSON is YAML
        capsys.readouterr()
        code = main(["run", str(cfg_file), "--out", str(run), "--resume", "--no-figures"])
        err = capsys.readouterr().err
        assert code == 2 and "being written by another" in err, err
        assert len(err.strip().splitlines()) == 1, err
    with RunStore.create(run, cfg, resume=True):  # released
        pass


def test_a_foreign_directory_is_left_untouched(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not an empty run directory"):
        RunStore.create(tmp_path, parse_config(SMALL))
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]  # no lock file, nothing


def test_orphaned_temporary_files_are_removed_on_resume(run):
    orphans = [run / ".fits.json.abc123.tmp", run / "cases" / ".g0_v+0p9_d0.npz.xyz.tmp"]
    for p in orphans:
        p.write_bytes(b"half a file")
    got = _resume(run)
    assert not any(p.exists() for p in orphans)
    assert sum("interrupted write" in x for x in got["log"]) == 2, got["log"]


def test_config_is_written_before_cases_dir_and_renames_are_flushed(tmp_path, monkeypatch):
    import experiments.store as st

    root = tmp_path / "run"
    events: list[tuple[str, str]] = []
    real_mkdir, real_fsync_dir, real_replace = st._mkdir, st._fsync_dir, os.replace

    def mkdir(path):
        if Path(path) == root / "cases":
            # config.yaml marks a resumable run: it must exist before anything else does
            assert (root / "config.yaml").is_file()
        real_mkdir(path)

    def fsync_dir(path):
        events.append(("fsync_dir", str(path)))
        real_fsync_dir(path)

    def replace(src, dst):
        events.append(("replace", str(Path(dst).parent)))
        real_replace(src, dst)

    monkeypatch.setattr(st, "_mkdir", mkdir)
    monkeypatch.setattr(st, "_fsync_dir", fsync_dir)
    monkeypatch.setattr(st.os, "replace", replace)
    cfg = parse_config(SMALL)
    with RunStore.create(root, cfg) as store:
        assert (root / "cases").is_dir()
        row = {
            "case_id": "g0_v+0p9_d0",
            "gamma": 0.0,
            "qdot0": 0.9,
            "delta": 0.0,
            "status": "error",
            "message": "x",
        }
        store.commit_case("g0_v+0p9_d0", row, {})
    # every rename is followed by a flush of the directory it renamed in
    for i, (what, where) in enumerate(events):
        if what == "replace":
            assert events[i + 1] == ("fsync_dir", where), events[i : i + 2]
    assert ("replace", str(root / "cases")) in events


def test_killed_before_cases_dir_is_resumable(tmp_path, monkeypatch):
    import experiments.store as st

    root = tmp_path / "run"
    cfg = parse_config(SMALL)

    def killed(config):
        raise KeyboardInterrupt  # stands for a kill right after config.yaml

    monkeypatch.setattr(st, "provenance", killed)
    with pytest.raises(KeyboardInterrupt):
        RunStore.create(root, cfg)
    assert (root / "config.yaml").is_file() and not (root / "cases").exists()
    monkeypatch.undo()
    with RunStore.create(root, cfg, resume=True) as store:
        assert (root / "provenance.json").is_file() and store.cases_dir.is_dir()


# ---------------------------------------------------------------------------------------------
# failed cases, config errors, execution settings
# ---------------------------------------------------------------------------------------------
def test_retry_failed_recomputes_only_the_failed_cases(run, solved):
    store = RunStore.open(run)
    row, _ = store.load_case("g700_v-0p9_d0")
    # an error row as the sweep writes one: no result payload, no arrays
    error = {k: v for k, v in row.items() if k != "result"}
    store.commit_case("g700_v-0p9_d0", {**error, "status": "error", "message": "worker lost"}, {})
    assert _resume(run)["counts"]["solved"] == 0  # a failed case is an answer
    assert RunStore.open(run).load_case("g700_v-0p9_d0")[0]["status"] == "error"
    got = _resume(run, retry_failed=True)
    assert got["counts"]["solved"] == 1 and got["counts"]["skipped"] == 3
    assert RunStore.open(run).load_case("g700_v-0p9_d0")[0]["status"] == "optimal"
    assert _csv(run) == _csv(solved)


def test_retry_failed_needs_resume(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(json.dumps(SMALL))
    assert main(["run", str(cfg), "--out", str(tmp_path / "r"), "--retry-failed"]) == 2
    assert "--retry-failed needs --resume" in capsys.readouterr().err


@pytest.mark.parametrize(
    "key, value",
    [
        ("horizon", ".inf"),
        ("horizon", ".nan"),
        ("grading", ".inf"),
        ("tol", ".inf"),
    ],
)
def test_settings_that_fail_every_case_are_config_errors(tmp_path, key, value):
    p = tmp_path / "c.yaml"
    p.write_text(
        textwrap.dedent(f"""\
        name: bad
        ocp: {{{key}: {value}}}
        sweep: {{gamma: [0], qdot0: [0.9]}}
    """)
    )
    with pytest.raises(ConfigError, match=rf"line 2: ocp\.{key}: .*finite"):
        load_config(p)


@pytest.mark.parametrize(
    "part",
    [
        {"closed_loop": {"fit": "pm", "horizon": float("inf")}},
        {"closed_loop": {"fit": "pm", "recovery_tol": float("nan")}},
        {"certificates": {"fit": "pm", "rate_bound": float("inf")}},
    ],
)
def test_non_finite_study_settings_are_config_errors(part):
    with pytest.raises(ConfigError, match="finite"):
        parse_config({**SMALL, **part})


def test_executor_is_not_part_of_the_config_hash(run):
    cfg = parse_config(SMALL)
    dask = cfg.model_copy(
        update={
            "executor": cfg.executor.model_copy(
                update={"kind": "dask", "address": "tcp://10.0.0.1:8786", "workers": 7}
            )
        }
    )
    assert dask.digest() == cfg.digest()
    other = parse_config({**SMALL, "ocp": {"intervals": 31}})
    assert other.digest() != cfg.digest()
    with RunStore.create(run, dask, resume=True):  # resumed under other execution settings
        pass


# ---------------------------------------------------------------------------------------------
# huge sweeps and Dask addresses
# ---------------------------------------------------------------------------------------------
def test_huge_sweep_is_refused_unless_forced(tmp_path, capsys, monkeypatch):
    big = {
        **SMALL,
        "sweep": {
            "gamma": {"start": 0, "stop": 999, "step": 1},
            "qdot0": {"start": 0.5, "stop": 0.9, "step": 0.002},
        },
        "fits": [{"name": "pm", "qdot0": [0.9]}],
    }
    cfg = parse_config(big)
    n = count_cases(cfg)
    assert n == 1000 * 201 > MAX_CASES
    with RunStore.create(tmp_path / "r", cfg) as store:
        with pytest.raises(ValueError, match=r"201,000 cases, more than 100,000.*--force"):
            run_sweep(cfg, store, progress=False)
        assert not list(store.cases_dir.iterdir())  # nothing was started
    p = tmp_path / "big.yaml"
    p.write_text(json.dumps(big))
    capsys.readouterr()
    assert main(["run", str(p), "--out", str(tmp_path / "r2"), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert "more than 100,000" in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize(
    "address, words",
    [
        ("", "--address must not be empty"),
        ("127.0.0.1:abc", "--address '127.0.0.1:abc': the port 'abc' is not a number"),
        ("tcp://127.0.0.1:99999", "is not a number in 1..65535"),
        ("tcp://:8786", "no host"),
        ("foo://127.0.0.1:8786", "unknown scheme 'foo'"),
        ("tls://127.0.0.1:8786", "needs certificates"),
    ],
)
def test_bad_dask_addresses_are_refused(address, words, tmp_path, capsys):
    with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(".", r"\.")):
        check_address(address)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(json.dumps(SMALL))
    capsys.readouterr()
    assert main(["run", str(cfg), "--out", str(tmp_path / "r"), "--address", address]) == 2
    err = capsys.readouterr().err
    assert "--address" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "r").exists()  # refused before anything was written


@pytest.mark.parametrize(
    "address", ["tcp://127.0.0.1:8786", "127.0.0.1:8786", "tcp://[::1]:8786", "inproc://a/b"]
)
def test_good_dask_addresses_pass_the_check(address):
    assert check_address(address) == address


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_unreachable_scheduler_is_one_line_after_the_timeout(tmp_path, capsys):
    pytest.importorskip("distributed")
    cfg = tmp_path / "c.yaml"
    cfg.write_text(json.dumps(SMALL))
    capsys.readouterr()
    t0 = time.monotonic()
    code = main(
        [
            "run",
            str(cfg),
            "--out",
            str(tmp_path / "r"),
            "--address",
            f"tcp://127.0.0.1:{_free_port()}",
        ]
    )
    elapsed = time.monotonic() - t0
    err = capsys.readouterr().err
    assert code == 2 and "--address" in err and "no Dask scheduler answered" in err, err
    assert elapsed < 6 * DASK_CONNECT_TIMEOUT  # it gives up (a bound, not a speed claim)


@pytest.mark.slow
def test_silent_server_hits_the_connect_timeout(tmp_path):
    pytest.importorskip("distributed")
    from experiments.sweep import _dask_client

    with socket.socket() as srv:  # accepts connections and never says a word
        srv.bind(("127.0.0.1", 0))
        srv.listen(8)
        port = srv.getsockname()[1]
        with pytest.raises(ValueError, match=rf"--address .*within {DASK_CONNECT_TIMEOUT:g} s"):
            _dask_client(f"tcp://127.0.0.1:{port}", "--address")


@pytest.mark.slow
def test_dask_cluster_without_workers_is_reported(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    import experiments.sweep as sw

    monkeypatch.setattr(sw, "DASK_NO_WORKER_GRACE", 2.0)  # the default 10 s is for real use
    cfg = parse_config(SMALL)
    with (
        distributed.LocalCluster(
            n_workers=0, host="127.0.0.1", dashboard_address=None, processes=True
        ) as cluster,
        RunStore.create(tmp_path / "r", cfg) as store,
    ):
        with pytest.raises(SweepError, match="no worker"):
            run_sweep(cfg, store, progress=False, address=cluster.scheduler_address)


# ---------------------------------------------------------------------------------------------
# Ctrl-C
# ---------------------------------------------------------------------------------------------
EIGHT = {
    **SMALL,
    "sweep": {"gamma": [100.0 * i for i in range(8)], "qdot0": [0.9, -0.9]},
    "fits": [{"name": "pm", "qdot0": [0.9, -0.9]}],
}
#: 36 γ, 72 cases: a sweep that lasts several groups of commits (EIGHT fits in one or two)
LONG = {**EIGHT, "sweep": {"gamma": [20.0 * i for i in range(36)], "qdot0": [0.9, -0.9]}}


def _ankle(*args: str) -> subprocess.Popen:
    env = dict(os.environ, CI="1")
    return subprocess.Popen(
        [sys.executable, "-m", "experiments.cli", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["serial", "process"])
def test_ctrl_c_saves_says_how_to_resume_and_resume_is_identical(tmp_path, kind):
    cfg = tmp_path / "c.yaml"
    # pool: always, as the work is too small for the automatic choice to start one
    executor = {"kind": kind, "workers": 2, "pool": "always"}
    cfg.write_text(json.dumps({**LONG, "executor": executor}))
    ref = tmp_path / "ref"
    p = _ankle("run", str(cfg), "--out", str(ref), "--no-figures", "--quiet")
    stdout, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    assert stderr == ""  # --quiet: no progress, no log lines
    assert stdout == f"{ref}\n"  # --quiet: the run directory's path, nothing else
    # interrupt before any case, after a few, and late in the sweep
    for n_cases in (0, 3, 40):
        out = tmp_path / f"int{n_cases}"
        p = _ankle("run", str(cfg), "--out", str(out), "--no-figures")
        deadline = time.time() + 120
        while time.time() < deadline:
            manifest = out / "manifest.jsonl"
            n = len(manifest.read_text().splitlines()) if manifest.is_file() else 0
            if (n_cases == 0 and (out / "config.yaml").is_file()) or (n_cases and n >= n_cases):
                break
            time.sleep(0.01)
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=60)
        latency = time.monotonic() - t0
        assert p.returncode == 130, stderr
        assert "Traceback" not in stderr and "CasADi" not in stderr, stderr
        last = stderr.strip().splitlines()[-1]
        assert last.startswith("ankle run: interrupted;") and "cases are saved" in last, stderr
        resume = last.split("resume with: ", 1)[1]
        assert resume.endswith("--resume --no-figures") and str(out) in resume
        assert latency < 10  # generous for a loaded 2-core machine; the target is ~1 s
        saved = RunStore.open(out).count_committed()
        assert f"{saved} of 72 cases are saved" in last
        assert not list((out / "cases").glob(".*.tmp"))  # nothing staged is left behind
        p = _ankle(*resume.split()[1:])
        stdout, stderr = p.communicate(timeout=300)
        assert p.returncode == 0, stderr
        assert f"{72 - saved} computed now, {saved} from before" in stdout
        assert _csv(out) == _csv(ref)


def test_sigint_in_this_process_stops_a_serial_sweep_between_commits(tmp_path, monkeypatch):
    """An in-process sweep interrupted from another thread: the cases committed are complete
    and verify, none is recorded for the interrupted solve, and the error says how many."""
    import experiments.sweep as sweep
    from experiments.sweep import SweepInterrupted

    # each case committed on its own, so that the interrupt comes while cases remain (grouped
    # commits could report the third case only when the whole small sweep is done)
    monkeypatch.setattr(sweep, "COMMIT_INTERVAL", 0.0)
    cfg = parse_config(EIGHT)
    seen: list[str] = []

    def on_case(cid: str, status: str) -> None:
        seen.append(status)
        if len(seen) == 3:
            threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGINT)).start()

    with RunStore.create(tmp_path / "r", cfg) as store:
        with pytest.raises(SweepInterrupted) as exc:
            run_sweep(cfg, store, progress=False, on_case=on_case)
        assert exc.value.total == 16 and exc.value.saved == len(store.completed())
        assert 3 <= exc.value.saved < 16
        assert not store.corrupt()
        assert all(r["status"] == "optimal" for r in store.rows())
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


def test_newton_fast_path_reaches_the_solver_and_not_the_config_hash():
    from experiments.sweep import solver_for

    cfg = parse_config(SMALL)
    off = parse_config({**SMALL, "ocp": {**SMALL.get("ocp", {}), "newton_fast_path": False}})
    # it only picks which solver finds the KKT point: a run resumes with it switched
    assert off.digest() == cfg.digest()
    assert cfg.ocp.newton_fast_path and not off.ocp.newton_fast_path
    solver = solver_for(dict(off.model), off.ocp.model_dump())
    assert solver.method.newton_fast_path is False
    res = solver.solve(100.0, 0.5, warm_start=solver.solve(90.0, 0.5))
    assert res.ok and res.stats.solver == "ipopt"


def test_sigint_during_the_last_commit_is_not_lost(tmp_path, monkeypatch):
    """A Ctrl-C held back while the last group of cases is committed still stops the run,
    with every case saved (it used to be dropped with the sweep's handler, and the analysis
    went on as if no Ctrl-C had come)."""
    from experiments.sweep import SweepInterrupted

    cfg = parse_config(EIGHT)
    real = RunStore.commit_many

    def commit_then_sigint(self, cases):
        real(self, cases)
        if len(self.completed()) == 16:  # the last group: the manifest is complete
            os.kill(os.getpid(), signal.SIGINT)  # delivered while the commit is in progress

    monkeypatch.setattr(RunStore, "commit_many", commit_then_sigint)
    with RunStore.create(tmp_path / "r", cfg) as store:
        with pytest.raises(SweepInterrupted) as exc:
            run_sweep(cfg, store, progress=False)
        assert (exc.value.saved, exc.value.total) == (16, 16)
        assert not store.corrupt()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
