"""The forked helper process of ``ankle run`` (experiments._helper.Helper)."""

from __future__ import annotations

import math
import os
import signal

import pytest

from experiments._helper import Helper

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="the helper needs fork")


def _pid_and(x: float) -> tuple[int, float]:
    return os.getpid(), math.sqrt(x)


def _fails(name: str) -> None:
    raise ValueError(f"bad {name}")


def _dies_unless_in(pid: int) -> str:
    if os.getpid() != pid:
        os._exit(3)  # the helper dies, as if killed
    return "ran here"


def test_calls_run_in_the_helper_in_order():
    helper = Helper()
    try:
        for x in (4.0, 9.0, 16.0):
            helper.submit(_pid_and, x)
        got = [helper.result() for _ in range(3)]
    finally:
        helper.close()
    assert [v for _, v in got] == [2.0, 3.0, 4.0]
    assert {pid for pid, _ in got} != {os.getpid()}  # not this process


def test_an_exception_is_raised_here_with_its_origin():
    helper = Helper()
    try:
        helper.submit(_fails, "gamma")
        with pytest.raises(ValueError, match="bad gamma") as info:
            helper.result()
    finally:
        helper.close()
    assert any("run by the helper process" in n for n in info.value.__notes__)


def test_calls_run_here_once_the_helper_has_died():
    helper = Helper()
    try:
        helper.submit(_dies_unless_in, os.getpid())
        helper.submit(_pid_and, 25.0)
        # the first call took the helper with it: it and the next run again here
        first = helper.result()
        second = helper.result()
    finally:
        helper.close()
    assert first == "ran here" and second == (os.getpid(), 5.0)
    assert not helper.alive


def test_the_helper_ignores_ctrl_c_and_ends_with_close():
    helper = Helper()
    proc = helper._proc
    helper.submit(_pid_and, 4.0)
    pid, _ = helper.result()
    os.kill(pid, signal.SIGINT)  # the terminal sends SIGINT to the whole process group
    helper.submit(_pid_and, 9.0)
    assert helper.result() == (pid, 3.0)
    helper.close()
    assert proc.exitcode is not None and not helper.alive


_TWO_HELPERS = """\
import time
from experiments._helper import Helper

a, b = Helper(), Helper()  # b inherits this process's end of a's pipe
print(a._proc.pid, b._proc.pid, flush=True)
time.sleep(120)
"""


def _running(pid: int) -> bool:
    """Whether ``pid`` is a live process (an exited one not yet reaped is a zombie, 'Z')."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_helpers_end_when_their_parent_is_killed(tmp_path):
    """SIGKILL of the run: both helpers end, though each is blocked reading its pipe and the
    second holds the first's other end open (what it inherited when it was forked)."""
    import subprocess
    import sys
    import time

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    p = subprocess.Popen(
        [sys.executable, "-c", _TWO_HELPERS],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    pids: list[int] = []
    try:
        pids = [int(w) for w in p.stdout.readline().split()]
        assert len(pids) == 2 and all(_running(q) for q in pids)
        p.kill()
        p.wait(timeout=10)
        deadline = time.monotonic() + 10.0  # the watchers look every 0.2 s
        while time.monotonic() < deadline and any(_running(q) for q in pids):
            time.sleep(0.05)
        assert not any(_running(q) for q in pids), pids
    finally:
        p.kill()
        p.wait(timeout=10)
        for q in pids:  # a helper that outlived the test is not left running
            if _running(q):
                os.kill(q, signal.SIGKILL)
