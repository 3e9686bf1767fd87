"""Progress and quiet of the long commands (experiments.progress).

On a terminal every long phase draws a bar with its count; on a pipe there is no bar, only one
line per phase with its elapsed time; ``--quiet`` prints only the final answer on stdout and
nothing on stderr. The terminal is either forced (``ANKLE_PROGRESS=1``) or a real
pseudo-terminal (:mod:`pty`).
"""

from __future__ import annotations

import io
import os
import pty
import re
import shutil
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from experiments.cli import main
from experiments.config import parse_config
from experiments.progress import ENV_VAR, Console, bars_enabled, counted

ROOT = Path(__file__).resolve().parents[1]

#: a small experiment with every phase after the sweep that needs no MuJoCo
CONFIG = textwrap.dedent(
    """\
    name: progress
    ocp: {intervals: 30}
    sweep: {gamma: [0, 700], qdot0: [0.9, -0.9]}
    fits: [{name: table2, qdot0: [0.9, -0.9]}]
    certificates:
      fit: table2
      paper_gains: {"paper 0": [109.76, 9.7, 109.76, 9.7]}
      expectations: [{certificate: parameter_dependent, certified: true}]
    closed_loop: {fit: table2, qdot0: 0.9, horizon: 10.0, recovery: true}
    lqr_figure: {qdot0: [0.2, 0.5]}
    figures: [fig3, fig4]
    executor: {kind: serial}
    """
)
#: an elapsed time as the phase lines print it
ELAPSED = r"\(\d+\.\d s\)"


@pytest.fixture(autouse=True)
def _no_forcing(monkeypatch):
    """The tests decide whether bars are drawn, not the environment they run in."""
    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.delenv("CI", raising=False)


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in (ENV_VAR, "CI")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    env["MPLBACKEND"] = "Agg"
    return {**env, **extra}


def _ankle(argv: list[str], cwd: Path, **env: str) -> subprocess.CompletedProcess:
    p = subprocess.run(
        [sys.executable, "-m", "experiments", *argv],
        capture_output=True,
        env=_env(**env),
        cwd=cwd,
        timeout=600,
    )
    # decoded by hand: text mode would turn every carriage return into a newline
    return subprocess.CompletedProcess(p.args, p.returncode, p.stdout.decode(), p.stderr.decode())


def _ankle_pty(argv: list[str], cwd: Path) -> tuple[int, str, str]:
    """Run with stderr on a pseudo-terminal (stdout a pipe): exit code, stdout, terminal text."""
    import fcntl
    import struct
    import termios

    master, slave = pty.openpty()
    # a terminal of 100 columns: tqdm sizes its bars from it
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    chunks: list[bytes] = []

    def drain() -> None:
        while True:
            try:
                data = os.read(master, 4096)
            except OSError:  # EIO once the child has closed its end
                return
            if not data:
                return
            chunks.append(data)

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        p = subprocess.run(
            [sys.executable, "-m", "experiments", *argv],
            stdout=subprocess.PIPE,
            stderr=slave,
            stdin=subprocess.DEVNULL,
            env=_env(),
            cwd=cwd,
            timeout=600,
        )
    finally:
        os.close(slave)
        reader.join(timeout=30)
        os.close(master)
    return p.returncode, p.stdout.decode(), b"".join(chunks).decode(errors="replace")


def _totals() -> dict[str, int]:
    """The count of each phase of CONFIG, from the config itself."""
    cfg = parse_config(yaml.safe_load(CONFIG))
    n_gamma = len(cfg.sweep.gamma)
    return {
        "fits": len(cfg.fits) * n_gamma,
        "certificates fitted": n_gamma,
        "certificates paper": len(cfg.certificates.paper_gains),
        "closed loop": n_gamma,
        # the LQR and (14) at every γ > 0
        "recoverable impact": 1 + sum(g > 0 for g in cfg.sweep.gamma),
        "figures": len(cfg.figures),
    }


# ---------------------------------------------------------------------------------------------
# the console itself
# ---------------------------------------------------------------------------------------------
class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize(
    "value, tty, ci, expected",
    [
        (None, True, False, True),
        (None, True, True, False),  # a CI log would keep every redraw
        (None, False, False, False),
        ("1", False, True, True),
        ("on", False, False, True),
        ("0", True, False, False),
        ("false", True, False, False),
    ],
)
def test_bars_follow_the_terminal_unless_forced(monkeypatch, value, tty, ci, expected):
    if value is not None:
        monkeypatch.setenv(ENV_VAR, value)
    if ci:
        monkeypatch.setenv("CI", "1")
    stream = _Terminal() if tty else io.StringIO()
    assert bars_enabled(stream) is expected


def test_a_bad_forcing_value_is_named(monkeypatch):
    monkeypatch.setenv(ENV_VAR, "sometimes")
    with pytest.raises(ValueError, match=rf"{ENV_VAR} must be 1 .* or 0 .*got 'sometimes'"):
        bars_enabled(io.StringIO())


def test_console_on_a_terminal_draws_counts_and_clears_them_for_a_line():
    out = _Terminal()
    with Console(stream=out) as con:
        for i in range(4):
            con("certificates", i, 3)
        con.log("certificates: done (0.1 s)")
    text = out.getvalue()
    assert "certificates 0/3" in text and "\r" in text
    # the bar is gone (cleared) before the line, which stays
    assert text.endswith("\rcertificates: done (0.1 s)\n"), repr(text)


@pytest.mark.parametrize("quiet", [False, True])
def test_console_off_a_terminal_writes_lines_only(quiet):
    out = io.StringIO()
    con = Console(stream=out, quiet=quiet)
    for item in counted(range(3), "fits", con):
        con.log(f"fit {item}")
    con.close()
    assert out.getvalue() == ("" if quiet else "fit 0\nfit 1\nfit 2\n")


_events = st.lists(
    st.one_of(
        st.tuples(st.sampled_from(["fits", "figures"]), st.integers(0, 5), st.integers(0, 5)),
        st.text(alphabet="abc: ()0.s", min_size=1, max_size=12),
    ),
    max_size=20,
)


@given(events=_events, tty=st.booleans())
def test_off_a_terminal_only_the_lines_are_written(events, tty):
    """Whatever the sequence of counts and lines: without bars the output is exactly the lines;
    with bars, every line still ends up whole on its own line."""
    out = _Terminal() if tty else io.StringIO()
    with Console(stream=out) as con:
        for e in events:
            if isinstance(e, tuple):
                con(*e)
            else:
                con.log(e)
    lines = [e for e in events if isinstance(e, str)]
    text = out.getvalue()
    if not tty:
        assert text == "".join(x + "\n" for x in lines)
    else:
        # a bar is cleared by a carriage return before each line
        visible = [chunk.split("\r")[-1] for chunk in text.split("\n")[:-1]]
        assert visible == lines, repr(text)


def test_quiet_wins_over_forcing(monkeypatch):
    monkeypatch.setenv(ENV_VAR, "1")
    out = _Terminal()
    con = Console(stream=out, quiet=True)
    con("fits", 0, 2)
    con.log("fits: 2/2 ok")
    assert not con.bars and out.getvalue() == ""


def test_certify_gain_sets_counts_every_gain_set():
    from fitting import PAPER_TABLE_II
    from stability import certify_gain_sets

    seen: list[tuple[int, int]] = []
    sets = {g: v.as_tuple() for g, v in sorted(PAPER_TABLE_II.items())}
    certify_gain_sets(sets, on_progress=lambda done, total: seen.append((done, total)))
    n = len(sets)
    assert seen == [(i, n) for i in range(n + 1)]


def test_recoverable_impact_table_counts_every_controller(model):
    from fitting import SwitchedGains, recoverable_impact_table

    seen: list[tuple[int, int]] = []
    ctrls = {"LQR": SwitchedGains.from_lqr(model), "LQR again": SwitchedGains.from_lqr(model)}
    recoverable_impact_table(
        model, ctrls, tol=0.1, on_progress=lambda done, total: seen.append((done, total))
    )
    assert seen == [(0, 2), (1, 2), (2, 2)]


# ---------------------------------------------------------------------------------------------
# ankle run and ankle report
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def quiet_run(tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    """``ankle run CONFIG --quiet`` with the bars forced: quiet wins."""
    tmp = tmp_path_factory.mktemp("progress")
    (tmp / "c.yaml").write_text(CONFIG)
    p = _ankle(["run", "c.yaml", "--out", str(tmp / "run"), "--quiet"], tmp, **{ENV_VAR: "1"})
    return p, tmp / "run"


@pytest.mark.slow
def test_run_quiet_prints_only_the_run_directory(quiet_run):
    p, out = quiet_run
    assert p.returncode == 0, p.stderr
    assert p.stdout == f"{out}\n" and p.stderr == ""


@pytest.mark.slow
def test_run_off_a_terminal_prints_one_line_per_phase(tmp_path):
    (tmp_path / "c.yaml").write_text(CONFIG)
    p = _ankle(["run", "c.yaml", "--out", "run"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert "\r" not in p.stderr, p.stderr
    for phase in ("cases: ", "fits: ", "certificates: ", "closed loop", "figures: ", "report: "):
        lines = [x for x in p.stderr.splitlines() if x.startswith(phase)]
        assert len(lines) == 1 and re.search(ELAPSED + "$", lines[0]), (phase, p.stderr)


@pytest.mark.slow
def test_run_with_forced_bars_counts_every_phase(tmp_path):
    (tmp_path / "c.yaml").write_text(CONFIG)
    p = _ankle(["run", "c.yaml", "--out", "run"], tmp_path, **{ENV_VAR: "1"})
    assert p.returncode == 0, p.stderr
    assert re.search(r"cases: .*\d/4", p.stderr), p.stderr  # the sweep's bar: 2 γ × 2 q̇0
    for phase, total in _totals().items():
        assert re.search(rf"\r{phase} \d+/{total} ", p.stderr), (phase, total, p.stderr)
    # the phase lines are still there, each on a line of its own after its cleared bar
    assert re.search(r"\rfits: 2/2 ok " + ELAPSED + "\n", p.stderr), p.stderr
    assert p.stdout.startswith("run directory: ")


@pytest.fixture
def stored(quiet_run, tmp_path) -> Path:
    """A copy of the quiet run's directory, without its report."""
    p, out = quiet_run
    assert p.returncode == 0, p.stderr
    root = tmp_path / "run"
    shutil.copytree(out, root)
    (root / "report.md").unlink()
    shutil.rmtree(root / "figures")
    return root


@pytest.mark.slow
def test_report_quiet_prints_only_the_report_path(stored):
    p = _ankle(["report", str(stored), "--quiet"], stored.parent, **{ENV_VAR: "1"})
    assert p.returncode == 0, p.stderr
    assert p.stdout == f"{stored / 'report.md'}\n" and p.stderr == ""
    assert (stored / "report.md").is_file()


@pytest.mark.slow
def test_report_off_a_terminal_prints_its_two_phases(stored):
    p = _ankle(["report", str(stored)], stored.parent)
    assert p.returncode == 0, p.stderr
    assert p.stdout == f"report: {stored / 'report.md'}\n"
    lines = p.stderr.splitlines()
    assert len(lines) == 2 and "\r" not in p.stderr, p.stderr
    figures, report = re.escape(str(stored / "figures")), re.escape(str(stored / "report.md"))
    assert re.fullmatch(rf"figures: 2 of 2 written to {figures} {ELAPSED}", lines[0]), p.stderr
    assert re.fullmatch(rf"report: {report} {ELAPSED}", lines[1]), p.stderr


@pytest.mark.slow
def test_report_on_a_terminal_counts_the_figures(stored):
    code, stdout, terminal = _ankle_pty(["report", str(stored)], stored.parent)
    assert code == 0, terminal
    assert stdout == f"report: {stored / 'report.md'}\n"
    assert re.search(r"\rfigures [0-2]/2 ", terminal), repr(terminal)
    assert "figures: 2 of 2 written" in terminal, repr(terminal)


def test_report_errors_are_one_line_even_when_quiet(tmp_path, capsys):
    code = main(["report", str(tmp_path / "nothing"), "--quiet"])
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and err.count("\n") == 1 and "ankle report: error" in err, err


# ---------------------------------------------------------------------------------------------
# the commands that solve in their own process
# ---------------------------------------------------------------------------------------------
def _call(capsys, argv: list[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def config_file(tmp_path) -> str:
    path = tmp_path / "c.yaml"
    path.write_text(CONFIG)
    return str(path)


@pytest.mark.slow
def test_certify_config_quiet_prints_only_the_verdict(capsys, config_file):
    code, out, err = _call(capsys, ["certify", config_file, "--quiet"])
    assert (code, out, err) == (0, "all expectations hold\n", "")
    code, out, err = _call(capsys, ["certify", config_file])
    assert code == 0 and out.splitlines()[-1] == "all expectations hold" and "\r" not in err
    lines = err.splitlines()
    assert len(lines) == 2, err
    assert re.fullmatch(r"solves and fits: 2/2 gain sets fitted " + ELAPSED, lines[0]), err
    assert re.fullmatch(r"certificates: 3 gain sets " + ELAPSED, lines[1]), err


@pytest.mark.slow
def test_certify_config_with_forced_bars_counts_solves_and_certificates(
    capsys, config_file, monkeypatch
):
    monkeypatch.setenv(ENV_VAR, "1")
    code, _, err = _call(capsys, ["certify", config_file])
    assert code == 0
    totals = _totals()
    for phase, total in (
        ("solves", 4),  # 2 γ × 2 q̇0 of the fit group
        ("certificates fitted", totals["certificates fitted"]),
        ("certificates paper", totals["certificates paper"]),
    ):
        assert re.search(rf"\r{phase} \d+/{total} ", err), (phase, err)


FIT = ["fit", "--gamma", "700", "--qdot0", "0.9", "--qdot0", "-0.9"]
DESIGN = ["design", "--gamma", "700", "--qdot0", "0.9", "--qdot0", "-0.9"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "argv, phases", [(FIT, ["solves"]), (DESIGN, ["solves", "design"])], ids=["fit", "design"]
)
def test_fit_and_design_quiet_keep_the_answer_and_nothing_else(capsys, argv, phases):
    code, loud, err = _call(capsys, argv)
    assert code == 0 and "\r" not in err
    lines = err.splitlines()
    assert [x.split(":")[0] for x in lines] == phases, err
    assert all(re.search(ELAPSED + "$", x) for x in lines), err
    assert lines[0].startswith("solves: 2 of 2 optimal"), err
    code, quiet, err = _call(capsys, [*argv, "--quiet"])
    assert code == 0 and err == "" and quiet == loud  # the table is the answer


@pytest.mark.slow
def test_fit_with_forced_bars_counts_the_solves(capsys, monkeypatch):
    monkeypatch.setenv(ENV_VAR, "1")
    code, _, err = _call(capsys, FIT)
    assert code == 0 and re.search(r"\rsolves [01]/2 ", err), err


VALIDATE = ["validate", "--controller", "lqr", "--impulse", "3", "--duration", "2"]


def test_validate_quiet_keeps_the_answer_and_nothing_else(capsys):
    pytest.importorskip("mujoco")
    code, loud, err = _call(capsys, VALIDATE)
    assert code == 0 and "\r" not in err
    assert re.fullmatch(r"simulation: 2 s of robot time " + ELAPSED + "\n", err), err
    code, quiet, err = _call(capsys, [*VALIDATE, "--quiet"])
    assert code == 0 and err == "" and quiet == loud


def test_validate_with_forced_bars_counts_the_control_periods(capsys, monkeypatch):
    pytest.importorskip("mujoco")
    monkeypatch.setenv(ENV_VAR, "1")
    code, _, err = _call(capsys, VALIDATE)
    # 2 s at the 1 kHz control rate of the default robot
    assert code == 0 and re.search(r"\rcontrol periods \d+/2000 ", err), err


def test_an_unknown_forcing_value_is_bad_input(capsys, monkeypatch):
    pytest.importorskip("mujoco")
    monkeypatch.setenv(ENV_VAR, "maybe")
    code, out, err = _call(capsys, VALIDATE)
    assert code == 2 and out == "" and err.count("\n") == 1 and ENV_VAR in err, err


@pytest.mark.slow
def test_run_validation_counts_the_jobs_it_runs(tmp_path):
    """Every MuJoCo job is counted as it finishes; a resume counts only the jobs it runs."""
    pytest.importorskip("mujoco")
    from experiments.pipeline import analyse
    from experiments.store import RunStore
    from experiments.sweep import run_sweep
    from experiments.validation import run_validation

    cfg = parse_config(
        yaml.safe_load(
            textwrap.dedent(
                """\
                name: mc
                ocp: {intervals: 30}
                sweep: {gamma: [0, 400], qdot0: [0.9, -0.9]}
                fits: [{name: t2, qdot0: [0.9, -0.9]}]
                validation:
                  fit: t2
                  gammas: [400]
                  optimal_gammas: []
                  duration: 1.0
                  cross_check: null
                  recovery: null
                  monte_carlo: {samples: 2, seed: 11, qdot0: 0.4, chunk: 1}
                executor: {kind: serial}
                """
            )
        )
    )
    store = RunStore.create(tmp_path / "run", cfg)
    run_sweep(cfg, store, progress=False)
    analyse(store)
    seen: list[tuple[str, int, int]] = []
    first = run_validation(store, log=lambda s: None, on_progress=lambda *a: seen.append(a))
    jobs = [(d, t) for p, d, t in seen if p == "validation jobs"]
    assert jobs == [(i, first["run"]) for i in range(first["run"] + 1)] and first["run"] > 0
    # the pendulum's recovery table: the LQR and (14) at the one γ of the study
    assert [(d, t) for p, d, t in seen if p == "pendulum recovery"] == [(0, 2), (1, 2), (2, 2)]
    (store.root / "validation" / "mc" / "sample_000001.json").unlink()
    seen.clear()
    run_validation(
        RunStore.open(store.root), log=lambda s: None, on_progress=lambda *a: seen.append(a)
    )
    assert [(d, t) for p, d, t in seen if p == "validation jobs"] == [(0, 1), (1, 1)]
