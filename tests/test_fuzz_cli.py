"""Bad input at the edges of the ``ankle`` command line.

Every case must give exactly one line on stderr that names the argument (or the YAML line), exit
code 2, no traceback, nothing on stdout and nothing written to disk. The commands run in-process
through ``experiments.cli.main``; what only a real process shows (import cost, Ctrl-C, a closed
pipe) runs in subprocesses.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from experiments.cli import EXIT_BAD_INPUT, EXIT_BROKEN_PIPE, EXIT_INTERRUPTED, main

ROOT = Path(__file__).resolve().parent.parent
LONG_NAME = "x" * 300 + ".npz"  # beyond NAME_MAX (255 bytes) of every common file system


def _files(root: Path) -> set[Path]:
    return {p.relative_to(root) for p in root.rglob("*")}


def _call(capsys, argv: list[str]) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors leave through the parser
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def _assert_one_line_error(code: int, out: str, err: str, words: list[str]) -> None:
    assert code == EXIT_BAD_INPUT, (code, err)
    assert out == ""
    assert "Traceback" not in err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("ankle"), err
    for w in words:
        assert w in err, err


@pytest.fixture
def sandbox(tmp_path, monkeypatch):
    """An empty working directory with a few fixtures the cases point at."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "adir.npz").mkdir()
    (tmp_path / "afile").write_text("not a directory\n")
    return tmp_path


# -- numbers on the command line ---------------------------------------------------------------
SOLVE = ["solve", "--gamma", "300", "--qdot0", "0.9"]
SIM = ["simulate", "--lqr", "--qdot0", "0.5"]
NUMBER_CASES = [
    # (argv, words the one line must contain)
    (["solve", "--gamma", "-inf", "--qdot0", "0.9"], ["--gamma", "-inf", ">= 0"]),
    (["solve", "--gamma", "inf", "--qdot0", "0.9"], ["--gamma", "inf"]),
    (["solve", "--gamma", "nan", "--qdot0", "0.9"], ["--gamma", "nan"]),
    (["solve", "--gamma", "1e308", "--qdot0", "0.9"], ["--gamma", "1e+308", "<= 1e+06"]),
    (["solve", "--gamma", "-1e-3", "--qdot0", "0.9"], ["--gamma", "-0.001"]),
    (["solve", "--gamma", "", "--qdot0", "0.9"], ["--gamma", "not a number: ''"]),
    (["solve", "--gamma", "x", "--qdot0", "0.9"], ["--gamma", "not a number: 'x'"]),
    (["solve", "--gamma", "0", "--qdot0", "1e-300"], ["--qdot0", "1e-300", "1e-06 <="]),
    (["solve", "--gamma", "0", "--qdot0", "-1e-300"], ["--qdot0", "-1e-300"]),
    (["solve", "--gamma", "0", "--qdot0", "1e308"], ["--qdot0", "1e+308", "<= 10"]),
    (["solve", "--gamma", "0", "--qdot0", "-1e308"], ["--qdot0", "-1e+308"]),
    (["solve", "--gamma", "0", "--qdot0", "0"], ["--qdot0", "nonzero"]),
    (["solve", "--gamma", "0", "--qdot0", "-nan"], ["--qdot0", "nan"]),
    ([*SOLVE, "--horizon", "1e308"], ["--horizon", "1e+308", "<= 50"]),
    ([*SOLVE, "--horizon", "-inf"], ["--horizon", "-inf"]),
    ([*SOLVE, "--horizon", "0"], ["--horizon", ">= 0.1"]),
    ([*SOLVE, "--delta", "-1"], ["--delta", "> -1"]),
    ([*SOLVE, "--delta", "-inf"], ["--delta", "-inf"]),
    ([*SOLVE, "--intervals", "0"], ["--intervals", "from 2 to 2000", "got 0"]),
    ([*SOLVE, "--intervals", "-5"], ["--intervals", "got -5"]),
    ([*SOLVE, "--intervals", "1e9"], ["--intervals", "got 1000000000"]),
    ([*SOLVE, "--intervals", "2.5"], ["--intervals", "not an integer: '2.5'"]),
    ([*SOLVE, "--degree", "10"], ["--degree", "from 1 to 9"]),
    ([*SOLVE, "--scheme", "euler"], ["--scheme", "invalid choice: 'euler'"]),
    ([*SOLVE, "--series"], ["--series", "--json"]),
    (["solve", "--gamma", "0"], ["required: --qdot0"]),
    (["fit", "--gamma", "-inf", "--qdot0", "0.9"], ["--gamma", "-inf"]),
    (["fit", "--gamma", "0", "--qdot0", "1e-300"], ["--qdot0", "1e-300"]),
    (["fit", "--gamma", "0", "--qdot0", "0.9", "--delta", "nan"], ["--delta", "nan"]),
    (["simulate", "--lqr", "--qdot0", "1e308"], ["--qdot0", "1e+308"]),
    (["simulate", "--lqr", "--qdot0", "-inf"], ["--qdot0", "-inf"]),
    (["simulate", "--lqr"], ["no impact"]),
    ([*SIM, "--horizon", "1e308"], ["--horizon", "<= 1000"]),
    ([*SIM, "--horizon", "0"], ["--horizon", ">= 0.01"]),
    ([*SIM, "--delay", "1e-300"], ["--delay", "1e-300"]),
    ([*SIM, "--delay", "-1"], ["--delay", ">= 0"]),
    ([*SIM, "--delay", "30"], ["--delay", "at most the horizon"]),
    ([*SIM, "--noise", "-1"], ["--noise", ">= 0"]),
    ([*SIM, "--noise", "0.01", "--noise-rate", "1e308"], ["--noise-rate", "1e+308"]),
    (
        [*SIM, "--noise", "0.01", "--noise-rate", "1e5", "--horizon", "1000"],
        ["--noise-rate times --horizon"],
    ),
    ([*SIM, "--noise-rate", "0"], ["--noise-rate", "> 0"]),
    ([*SIM, "--pulse", "1e308", "0.1"], ["--pulse FORCE", "1e+308"]),
    ([*SIM, "--pulse", "100", "0"], ["--pulse DURATION", "got 0"]),
    ([*SIM, "--pulse", "100", "-inf"], ["--pulse DURATION", "-inf"]),
    ([*SIM, "--seed", "-1"], ["--seed", "got -1"]),
    ([*SIM, "--gamma", "-inf"], ["--gamma", "-inf"]),
    (["simulate", "--gains", "inf", "25", "110", "25", "--qdot0", "0.5"], ["--gains K1", "inf"]),
    (
        ["simulate", "--gains", "110", "25", "1e308", "25", "--qdot0", "0.5"],
        ["--gains K2", "1e+308"],
    ),
    (["simulate", "--gains", "110", "25", "110", "--qdot0", "0.5"], ["--gains", "expected 4"]),
    (["simulate", "--paper-gains", "1e308", "--qdot0", "0.5"], ["--paper-gains", "one of"]),
    (["simulate", "--paper-gains", "200", "--qdot0", "0.5"], ["--paper-gains", "200"]),
    (["simulate", "--qdot0", "0.5"], ["one of the arguments"]),
    (["nosuch"], ["invalid choice: 'nosuch'"]),
    (["--gamma", "1"], ["unknown option --gamma", "go after"]),
]


@pytest.mark.slow
@pytest.mark.parametrize("argv, words", NUMBER_CASES, ids=[" ".join(a) for a, _ in NUMBER_CASES])
def test_bad_numbers(sandbox, capsys, argv, words):
    before = _files(sandbox)
    _assert_one_line_error(*_call(capsys, argv), words)
    assert _files(sandbox) == before


# -- output files ------------------------------------------------------------------------------
OUT_CASES = [
    ("--out", "", ["--out", "must name a file"]),
    ("--out", "   ", ["--out", "must name a file"]),
    ("--out", "adir.npz", ["--out", "adir.npz", "not a regular file"]),
    ("--out", "/dev/null", ["--out", "/dev/null", "not a regular file"]),
    ("--out", "missing/parent/x.npz", ["--out", "does not exist"]),
    ("--out", "afile/x.csv", ["--out", "does not exist"]),
    ("--out", LONG_NAME, ["--out", "File name too long"]),
    ("--out", "x.txt", ["--out", "must end in .npz, .csv", "x.txt"]),
    ("--out", "x", ["--out", "must end in"]),
    ("--plot", "x.npz", ["--plot", "must end in .png, .pdf, .svg"]),
    ("--plot", "adir.npz/", ["--plot", "names a directory"]),
    ("--plot", "new.png/", ["--plot", "names a directory"]),
]


@pytest.mark.parametrize("command", [SOLVE, SIM], ids=["solve", "simulate"])
@pytest.mark.parametrize(
    "option, value, words", OUT_CASES, ids=[f"{o} {v[:20]!r}" for o, v, _ in OUT_CASES]
)
def test_bad_output_files(sandbox, capsys, command, option, value, words):
    before = _files(sandbox)
    _assert_one_line_error(*_call(capsys, [*command, option, value]), words)
    assert _files(sandbox) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into any directory")
def test_unwritable_directory(sandbox, capsys):
    locked = sandbox / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        _assert_one_line_error(
            *_call(capsys, [*SIM, "--out", str(locked / "x.npz")]), ["--out", "not writable"]
        )
    finally:
        locked.chmod(0o700)


# -- YAML configs ------------------------------------------------------------------------------
GOOD = """\
name: tiny
ocp: {intervals: 30}
sweep:
  gamma: [0]
  qdot0: [0.9]
executor: {kind: serial}
"""

YAML_CASES = [
    # (file content, words); the line numbers are those of the text as written here
    (GOOD + "ocp: {degree: 3}\n", ["line 7", "duplicate key 'ocp'", "first at line 2"]),
    (GOOD + "sweep: {gamma: [1], qdot0: [0.5]}\n", ["line 7", "duplicate key 'sweep'"]),
    ("name: a\nname: b\n" + GOOD.split("\n", 1)[1], ["line 2", "duplicate key 'name'"]),
    (
        GOOD + "x: &a [1, 1, 1, 1, 1, 1, 1, 1, 1]\ny: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
        "z: [*b, *b, *b, *b, *b, *b, *b, *b, *b]\n",
        [":7:4:", "anchor &a is not allowed"],
    ),
    (GOOD.replace("gamma: [0]", "gamma: *g"), [":4:10:", "alias *g"]),
    (GOOD + "? [1, 2]\n: 3\n", ["line 7", "key must be a plain value", "list"]),
    (GOOD + "{a: 1}: 3\n", ["line 7", "key must be a plain value", "mapping"]),
    (GOOD.replace("qdot0: [0.9]", "qdot0: [0.9"), [":6:", "not valid YAML"]),
    (GOOD + "ocp: {degree: 3\n", [":8:", "not valid YAML"]),
    ("name: a\n\tsweep: 1\n", [":2:1:", "not valid YAML"]),
    (
        GOOD.encode() + b"description: caf\xe9\n",
        ["line 7", "not UTF-8", "byte 0xe9", f"byte offset {len(GOOD) + 16}"],
    ),
    (GOOD + 'description: "\x01"\n', [":7:15:", "U+0001"]),
    (
        GOOD.replace("ocp: {intervals: 30}", "ocp: {intervls: 30}"),
        ["line 2", "ocp.intervls", "unknown key", "did you mean 'intervals'"],
    ),
    (GOOD + "executer: {kind: serial}\n", ["line 7", "did you mean 'executor'"]),
    (
        GOOD + "fits:\n  - {name: f, qdot0: [0.9], methd: time}\n",
        ["line 8", "fits.0.methd", "did you mean 'method'"],
    ),
    (
        GOOD + "fits:\n  - {name: f, qdot0: [0.9]}\n  - {name: g, qdot0: [0.5]}\n",
        ["line 9", "fits.1.qdot0", "fit group 'g' uses qdot0 [0.5]"],
    ),
    (
        GOOD + "fits:\n  - {name: f, qdot0: [0.9]}\ncertificates: {fit: h}\n",
        ["line 9", "certificates.fit", "unknown fit group 'h'"],
    ),
    (
        GOOD + "fits:\n  - {name: f, qdot0: [0.9]}\n  - {name: f, qdot0: [0.9]}\n",
        ["line 9", "fits.1.name", "'f' is given twice"],
    ),
    (GOOD + "extends: nothere.yaml\n", ["line 7", "extends 'nothere.yaml'", "No such file"]),
    ("[1, 2]\n", ["a config must be a mapping"]),
    (GOOD + "x: " + "[" * 5000 + "]" * 5000 + "\n", ["nested too deeply"]),
]


@pytest.mark.parametrize(
    "text, words", YAML_CASES, ids=[f"yaml{i}" for i in range(len(YAML_CASES))]
)
def test_bad_yaml(sandbox, capsys, text, words):
    path = sandbox / "c.yaml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    before = _files(sandbox)
    code, out, err = _call(capsys, ["run", "c.yaml", "--out", "run", "--quiet"])
    _assert_one_line_error(code, out, err, [str(path), *words])
    assert len(err) < 600, err  # the message, not a dump of the config
    assert _files(sandbox) == before  # no run directory, no runs/


def test_alias_bomb_is_refused_quickly(sandbox, capsys):
    """A classic billion-laughs document (a few hundred bytes) must not be expanded."""
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    (sandbox / "bomb.yaml").write_text(GOOD + "\n".join(lines) + "\n")
    t0 = time.perf_counter()
    _assert_one_line_error(*_call(capsys, ["run", "bomb.yaml", "--quiet"]), ["anchor &a0"])
    # not a timing test of our code: the expanded document would have 9**10 items
    assert time.perf_counter() - t0 < 60


@pytest.mark.parametrize(
    "target, words",
    [
        ("missing.yaml", ["cannot read config", "No such file"]),
        ("adir.npz", ["cannot read config", "directory"]),
    ],
)
def test_unreadable_config(sandbox, capsys, target, words):
    before = _files(sandbox)
    _assert_one_line_error(*_call(capsys, ["run", target, "--quiet"]), words)
    assert _files(sandbox) == before


def test_good_config_still_loads(sandbox):
    from experiments.config import load_config

    (sandbox / "c.yaml").write_text(GOOD)
    cfg = load_config(sandbox / "c.yaml")
    assert cfg.sweep.qdot0 == [0.9] and cfg.ocp.intervals == 30


# -- the command itself ------------------------------------------------------------------------
def test_bare_ankle_prints_usage(capsys):
    code, out, err = _call(capsys, [])
    assert code == EXIT_BAD_INPUT and out == ""
    assert err.startswith("usage: ankle") and "COMMAND" in err and "Traceback" not in err


def test_help_lists_every_command_and_exit_codes(capsys):
    from experiments.commands import COMMANDS

    code, out, _ = _call(capsys, ["--help"])
    assert code == 0
    for name in COMMANDS:
        assert f"    {name} " in out, name
    for line in (
        "0    done",
        "1    an answer that is not an optimum",
        "2    bad input",
        "130  interrupted",
    ):
        assert line in out


def test_help_summaries_match_the_commands():
    """``ankle --help`` lists the commands without importing them: the summaries it shows
    must be the help the commands register."""
    import argparse

    from experiments.cli import build_parser
    from experiments.commands import SUMMARIES

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    registered = {c.dest: c.help for c in sub._choices_actions}
    assert registered == SUMMARIES


def test_paper_gains_choices_match_table_ii():
    from experiments.commands.simulate import PAPER_GAMMAS
    from fitting import PAPER_TABLE_II

    assert sorted(PAPER_TABLE_II) == list(PAPER_GAMMAS)


def _git(*args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=True
    ).stdout.strip()


def test_version(capsys):
    from importlib.metadata import version

    code, out, _ = _call(capsys, ["--version"])
    assert code == 0 and out.startswith(f"ankle-compliance {version('ankle-compliance')}")
    if (ROOT / ".git").exists():
        assert _git("rev-parse", "--short=12", "HEAD") in out and str(ROOT) in out


def test_version_outside_a_checkout(tmp_path, monkeypatch):
    """A copy of the package that is not the top of a git work tree reports no commit (even
    when the working directory is a git checkout)."""
    import experiments.cli as cli

    monkeypatch.chdir(ROOT)
    fake = tmp_path / "site" / "experiments" / "cli.py"
    monkeypatch.setattr(cli, "__file__", str(fake))
    assert "git" not in cli.project_version()


# -- real processes ----------------------------------------------------------------------------
def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    env["MPLBACKEND"] = "Agg"
    return env


def _ankle(*argv: str) -> list[str]:
    return [sys.executable, "-m", "experiments", *argv]


HEAVY = ("casadi", "scipy", "cvxpy", "numpy", "matplotlib", "pydantic", "yaml", "mujoco")


def _commands() -> tuple[str, ...]:
    from experiments.commands import COMMANDS

    return COMMANDS


@pytest.mark.parametrize(
    "argv",
    [
        ["--help"],
        ["--version"],
        *([c, "--help"] for c in _commands()),
        ["solve", "--gamma", "-inf", "--qdot0", "1"],
        ["simulate", "--lqr", "--qdot0", "1e308"],
    ],
)
def test_help_and_bad_input_import_nothing_heavy(argv, tmp_path):
    """Help and argument errors must not wait for CasADi, SciPy or cvxpy (a check of what is
    imported, not of how long it takes: benchmarks time it)."""
    code = textwrap.dedent(f"""
        import sys
        from experiments.cli import main
        try:
            rc = main({argv!r})
        except SystemExit as exc:
            rc = exc.code
        print("RC", rc, sorted(m for m in {HEAVY!r} if m in sys.modules), file=sys.stderr)
    """)
    p = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=_env(),
        cwd=tmp_path,
        timeout=120,
    )
    last = p.stderr.strip().splitlines()[-1]
    assert last.endswith("[]"), p.stderr
    assert last.startswith("RC 0" if argv[-1] in ("--help", "--version") else "RC 2"), p.stderr


def test_python_dash_m(tmp_path):
    p = subprocess.run(
        _ankle("--version"), capture_output=True, text=True, env=_env(), cwd=tmp_path, timeout=120
    )
    assert p.returncode == 0 and p.stdout.startswith("ankle-compliance "), p
    p = subprocess.run(
        _ankle(), capture_output=True, text=True, env=_env(), cwd=tmp_path, timeout=120
    )
    assert p.returncode == EXIT_BAD_INPUT and p.stderr.startswith("usage: ankle"), p


def _interrupt(
    argv: list[str],
    cwd: Path,
    after: float,
    again: float | None = None,
    ready: str | None = None,
) -> subprocess.CompletedProcess:
    """Run ``argv``, send SIGINT after ``after`` s (and a second one ``again`` s later); with
    ``ready``, the wait starts once the process has printed that line (not part of stdout)."""
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=cwd
    )
    try:
        if ready is not None:
            assert proc.stdout.readline() == ready + "\n"
        time.sleep(after)
        assert proc.poll() is None, "finished before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        if again is not None:
            time.sleep(again)
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return subprocess.CompletedProcess(argv, proc.returncode, out, err)


@pytest.mark.slow
def test_ctrl_c_during_a_solve(tmp_path):
    # a cold solve on 2000 intervals, its gates and the cross-check: ~8 s on an idle 2-core
    # machine, well over the few seconds waited; CasADi calls within it end soon enough for
    # the interrupt to be raised
    p = _interrupt(
        _ankle(
            "solve",
            "--gamma",
            "300",
            "--qdot0",
            "0.9",
            "--intervals",
            "2000",
            "--cross-check",
            "--out",
            "traj.npz",
        ),
        tmp_path,
        after=3.0,
    )
    assert p.returncode == EXIT_INTERRUPTED, p
    assert p.stderr == "ankle solve: interrupted\n", p.stderr
    assert p.stdout == "" and list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_second_ctrl_c_ends_a_long_solve_at_once(tmp_path):
    p = _interrupt(
        _ankle(
            "solve", "--gamma", "300", "--qdot0", "0.9", "--intervals", "2000", "--out", "traj.npz"
        ),
        tmp_path,
        after=4.0,
        again=1.0,
    )
    # the first Ctrl-C, held back inside CasADi, gives the second the system's default action
    # (a shell reports 130); if the first was raised at once, the usual line and 130
    assert p.returncode in (-signal.SIGINT, EXIT_INTERRUPTED), p
    assert p.stderr in ("", "ankle solve: interrupted\n"), p.stderr
    assert p.stdout == "" and list(tmp_path.iterdir()) == []


_LONG_NATIVE_CALL = textwrap.dedent("""\
    import casadi as ca
    from experiments.cli import _Interrupts

    A = ca.DM.ones(1500, 1500)
    print("ready", flush=True)
    with _Interrupts("demo"):
        ca.mtimes(A, A)  # one C++ call of seconds that never checks for signals
        print("finished", flush=True)
""")


def test_two_ctrl_c_inside_one_long_native_call_end_it(tmp_path):
    # Python runs its SIGINT handler only between bytecodes, so both Ctrl-C arrive while the
    # product runs and would reach Python as one, after it; the watcher must end it during it.
    p = _interrupt(
        [sys.executable, "-c", _LONG_NATIVE_CALL], tmp_path, after=0.3, again=0.2, ready="ready"
    )
    assert p.returncode == EXIT_INTERRUPTED, p
    assert p.stderr == "ankle demo: interrupted\n"
    assert "finished" not in p.stdout  # ended inside the product, not after it


@pytest.mark.slow
def test_ctrl_c_during_a_run(tmp_path):
    (tmp_path / "c.yaml").write_text(
        textwrap.dedent("""\
        name: ctrlc
        ocp: {intervals: 50}
        sweep:
          gamma: {start: 0, stop: 700, step: 2}
          qdot0: [0.9, -0.9, 0.5]
        executor: {kind: serial}
    """)
    )
    # ~700 distinct solves (the rest by similarity): well over the 6 s waited (at step 10 the
    # whole run took under 6 s here and the interrupt came after the answer)
    p = _interrupt(
        _ankle("run", "c.yaml", "--out", "run", "--quiet", "--no-figures"), tmp_path, after=6.0
    )
    assert p.returncode == EXIT_INTERRUPTED, p
    assert "Traceback" not in p.stderr and "CasADi" not in p.stderr, p.stderr
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("ankle run: interrupted"), p.stderr


@pytest.mark.slow
def test_broken_pipe_is_quiet(tmp_path):
    # several hundred kB of JSON: far more than a pipe holds, so the write must fail
    proc = subprocess.Popen(
        _ankle("simulate", "--lqr", "--qdot0", "0.5", "--json", "--series"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=_env(),
        cwd=tmp_path,
    )
    head = proc.stdout.read(16)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    assert head.startswith(b"{")
    assert proc.returncode == EXIT_BROKEN_PIPE and err == "", err


def test_broken_pipe_in_process(capsys, monkeypatch):
    """The handler itself: a BrokenPipeError from a command is a quiet exit."""
    import experiments.cli as cli
    import experiments.commands.solve as solve_cmd

    def closed(args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(solve_cmd, "run", closed)  # register() binds the module's run
    monkeypatch.setattr(cli, "_silence_stdout", lambda: None)  # leave pytest's stdout alone
    code, out, err = _call(capsys, SOLVE)
    assert code == EXIT_BROKEN_PIPE and out == "" and err == ""


@pytest.mark.parametrize(
    "message, line",
    [
        ((), "ankle solve: interrupted\n"),
        (
            ("saved 3 of 8 cases; resume with: ankle run c.yaml --resume",),
            "ankle solve: interrupted: saved 3 of 8 cases; "
            "resume with: ankle run c.yaml --resume\n",
        ),
    ],
)
def test_interrupt_messages(capsys, monkeypatch, message, line):
    """A command may raise KeyboardInterrupt(message) to say what was kept; the dispatcher
    prints it on its one line."""
    import experiments.commands.solve as solve_cmd

    def interrupted(args):
        raise KeyboardInterrupt(*message)

    monkeypatch.setattr(solve_cmd, "run", interrupted)
    code, out, err = _call(capsys, SOLVE)
    assert code == EXIT_INTERRUPTED and out == "" and err == line


def test_a_command_that_reports_its_own_interrupt(capsys, monkeypatch):
    """...or print its message and return 130: then the dispatcher adds nothing."""
    import experiments.commands.solve as solve_cmd

    def reported(args):
        print("ankle solve: interrupted: nothing saved", file=sys.stderr)
        return EXIT_INTERRUPTED

    monkeypatch.setattr(solve_cmd, "run", reported)
    code, out, err = _call(capsys, SOLVE)
    assert code == EXIT_INTERRUPTED and out == ""
    assert err == "ankle solve: interrupted: nothing saved\n"


def test_json_output_is_strict(capsys):
    """No NaN or Infinity tokens: a failed solve's numbers are "nan" (ocp.to_jsonable)."""
    code, out, _ = _call(capsys, ["solve", "--gamma", "0", "--qdot0", "-0.9", "--box", "--json"])
    assert code == 1  # unrecoverable: an answer, not an optimum
    data = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert data["status"] == "unrecoverable" and data["cost"] == "nan"


def _frame_in(filename: str):
    """A Python frame whose code claims to live in ``filename``."""
    return eval(compile("sys._getframe()", filename, "eval"), {"sys": sys})


def test_ctrl_c_inside_casadi_is_held_back():
    """IPOPT would swallow a KeyboardInterrupt raised inside CasADi (a warning and a 'failed'
    solve): it is raised when Python code runs again instead."""
    import casadi

    from experiments.cli import _Interrupts

    inside = _frame_in(os.path.join(os.path.dirname(casadi.__file__), "casadi.py"))
    outside = sys._getframe()
    guard = _Interrupts()
    with pytest.raises(KeyboardInterrupt), guard:
        guard._on_sigint(signal.SIGINT, inside)  # held back
        assert guard.pending
        # a second Ctrl-C meanwhile takes the default action: the process ends
        assert signal.getsignal(signal.SIGINT) is signal.SIG_DFL
        guard._on_alarm(signal.SIGALRM, inside)  # still inside: still held back
        assert guard.pending
        guard._on_alarm(signal.SIGALRM, outside)  # back in Python: raised here
    assert not guard.pending
    with pytest.raises(KeyboardInterrupt), guard:
        guard._on_sigint(signal.SIGINT, outside)  # outside CasADi: at once
    with pytest.raises(KeyboardInterrupt), guard:
        guard._on_sigint(signal.SIGINT, inside)  # the command ends before the timer fires
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
