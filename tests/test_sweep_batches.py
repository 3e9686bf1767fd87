"""How a pool worker hands its solved cases to the driver: staged in the store, in batches
bounded in size and in waiting time, every case once and in order."""

from __future__ import annotations

import hashlib

import pytest

import experiments.sweep as sweep
from experiments.store import StagedCase


class _Queue:
    def __init__(self) -> None:
        self.batches: list[list] = []

    def put(self, batch: list) -> None:
        self.batches.append(list(batch))


def _fake_chain(n: int, slow: set[int], clock: list[float]):
    """``n`` cases, as ``_encoded_chain`` yields them; case ``i`` in ``slow`` took a second."""

    def chain(spec, skip):
        for i in range(n):
            clock[0] += 1.0 if i in slow else 1e-4
            yield f"c{i}", "optimal", f"bytes of case {i}".encode()

    return chain


@pytest.mark.parametrize("staged", [False, True])
@pytest.mark.parametrize(("n", "slow"), [(0, set()), (5, set()), (70, set()), (10, {4, 5, 9})])
def test_worker_sends_every_case_once_in_bounded_batches(tmp_path, monkeypatch, n, slow, staged):
    clock = [0.0]
    monkeypatch.setattr(sweep, "_encoded_chain", _fake_chain(n, slow, clock))
    monkeypatch.setattr(sweep.time, "monotonic", lambda: clock[0])
    q = _Queue()
    monkeypatch.setattr(sweep, "_QUEUE", q)
    monkeypatch.setattr(sweep, "_STAGE_DIR", str(tmp_path) if staged else None)

    assert sweep._chain_to_queue({}, ()) == n
    sent = [item for b in q.batches for item in b]
    assert [cid for cid, _, _ in sent] == [f"c{i}" for i in range(n)]
    assert all(0 < len(b) <= sweep.SEND_MAX_CASES for b in q.batches)
    for i, (_, status, data) in enumerate(sent):
        assert status == "optimal"
        raw = f"bytes of case {i}".encode()
        if staged:
            assert isinstance(data, StagedCase) and data.size == len(raw)
            assert data.sha256 == hashlib.sha256(raw).hexdigest()
            with open(data.path, "rb") as fh:
                assert fh.read() == raw
        else:
            assert data == raw
    # a batch closes with a case solved SEND_INTERVAL or more after the last send: a slow
    # solve's case is sent as soon as it is solved, with the fast ones held before it (cases
    # 4, 5 and 9 took a second each), never held for the next solve
    for b in q.batches:
        if len(b) < sweep.SEND_MAX_CASES and b is not q.batches[-1]:
            assert int(b[-1][0][1:]) in slow
    ends = {int(b[-1][0][1:]) for b in q.batches}
    assert slow <= ends
    sizes = {0: [], 5: [5], 70: [32, 32, 6]}.get(n, [5, 1, 4])  # (10 cases: 0-4, 5, 6-9)
    assert [len(b) for b in q.batches] == sizes


def _tmp_files(cases) -> int:
    return len(list(cases.glob(".*.tmp"))) if cases.is_dir() else 0


@pytest.mark.slow
def test_workers_of_a_killed_driver_exit_with_it(tmp_path):
    """SIGKILL of the driver alone: its pool workers (and so the forkserver) exit with it
    instead of solving on and writing into the run, or waiting forever for their next chain;
    the resumed run removes what they had staged and completes."""
    import json
    import os
    import signal
    import subprocess
    import sys
    import time

    from experiments.store import RunStore

    gammas = [4.0 * i for i in range(200)]  # two direct chains of 200 solves: seconds each
    executor = {"kind": "process", "workers": 2, "pool": "always", "similarity": False}
    cfg = tmp_path / "c.yaml"
    cfg.write_text(
        json.dumps(
            {
                "name": "killed-driver",
                "ocp": {"intervals": 30},
                "sweep": {"gamma": gammas, "qdot0": [0.9, -0.9]},
                "executor": executor,
            }
        )
    )
    out = tmp_path / "run"

    def ankle(*args: str) -> subprocess.Popen:
        return subprocess.Popen(
            [sys.executable, "-m", "experiments.cli", *args],
            env=dict(os.environ, CI="1"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    p = ankle("run", str(cfg), "--out", str(out), "--no-figures", "--quiet")
    manifest = out / "manifest.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline:
        if manifest.is_file() and len(manifest.read_text().splitlines()) >= 5:
            break
        time.sleep(0.01)
    os.kill(p.pid, signal.SIGKILL)
    # the run's output pipes close once every process that holds them has exited: the
    # driver, the forkserver, the workers (before, the workers and the forkserver stayed)
    p.communicate(timeout=30)
    committed = len(manifest.read_text().splitlines())
    assert committed < 400  # killed mid-run
    left = _tmp_files(out / "cases")
    time.sleep(1.0)
    assert _tmp_files(out / "cases") == left  # nobody writes into the run any more
    p = ankle("run", str(cfg), "--out", str(out), "--resume", "--no-figures", "--quiet")
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert len(RunStore.open(out).completed()) == 400 and _tmp_files(out / "cases") == 0
