"""``ankle certify``: the JSON contract, an experiment config with expectations, and bad input."""

from __future__ import annotations

import json
import re
import textwrap
from pathlib import Path

import pytest

from experiments import cli
from fitting import PAPER_TABLE_II

#: the printed rows of Table II, as an experiment config lists them
PAPER_GAINS = "paper_gains:\n" + "".join(
    f'  "paper {g:g}": {list(v.as_tuple())}\n' for g, v in sorted(PAPER_TABLE_II.items())
)
#: the paper's stability claims and what the exact tests add, on its printed gains
PAPER_EXPECTATIONS = textwrap.dedent(
    """\
      paper_expectations:
        - {certificate: quadratic, certified: true, where: "gamma <= 600"}
        - {certificate: quadratic, certified: false, where: "gamma >= 700"}
        - {certificate: cqlf_exact, certified: true, where: "gamma <= 600"}
        - {certificate: parameter_dependent, certified: true}
        - {certificate: piecewise_quadratic, certified: true}
        - {certificate: state_dependent_exact, verdict: stable}
        - {certificate: arbitrary_switching_exact, verdict: stable}
    """
)


def _experiment(certificates: str, top: str = "") -> str:
    """A small experiment config (two γ, ±0.9, a coarse mesh) with a certificates section."""
    return (
        textwrap.dedent(
            """\
        name: certify-small
        ocp: {intervals: 30}
        sweep: {gamma: [0, 700], qdot0: [0.9, -0.9]}
        fits: [{name: table2, qdot0: [0.9, -0.9]}]
        executor: {kind: serial}
        """
        )
        + top
        + "certificates:\n"
        + textwrap.indent("fit: table2\n" + certificates, "  ")
    )


@pytest.fixture(autouse=True)
def _only_certify(monkeypatch):
    # Exercise the real dispatcher, but only with this sub-command (the others are separate work).
    monkeypatch.setattr(cli, "COMMANDS", ("certify",))


def _strict(text: str):
    def reject(token):
        raise AssertionError(f"non-standard JSON constant {token}")

    return json.loads(text, parse_constant=reject)


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(["certify", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_gains_json_has_the_documented_keys(capsys):
    code, out, _ = _run(capsys, "--gains", "108.76", "9.902", "58.118", "5.865", "--json")
    assert code == 0  # "not certified" is an answer, not an error
    data = _strict(out)
    assert set(data) >= {
        "quadratic",
        "cqlf_exact",
        "parameter_dependent",
        "piecewise_quadratic",
        "state_dependent_exact",
        "arbitrary_switching_exact",
    }
    assert data["quadratic"]["certified"] is False and data["quadratic"]["tmin"] > 1.0  # 1.463
    assert data["cqlf_exact"] is False  # gamma = 700 has no CQLF (Shorten–Narendra)
    pd = data["parameter_dependent"]
    assert pd["certified"] is True and pd["rate_bound"] == 0.0 and pd["covers_switching"] is False
    assert data["piecewise_quadratic"]["certified"] is True
    assert data["state_dependent_exact"]["verdict"] == "stable"
    asw = data["arbitrary_switching_exact"]
    assert asw["verdict"] == "stable" and 0.0 < asw["growth"] < 1.0  # 0.485 per rotation


def test_gains_json_counterexample_and_unbounded_rate(capsys):
    code, out, _ = _run(capsys, "--gains", "100.8", "3.4", "57.9", "0.9", "--json")
    data = _strict(out)
    assert code == 0
    assert data["parameter_dependent"]["certified"] is True  # pdlstab's sense, nu = 0
    assert data["arbitrary_switching_exact"]["verdict"] == "unstable"
    assert data["arbitrary_switching_exact"]["growth"] > 5.0  # 6.399 per rotation
    code, out, _ = _run(capsys, "--gains", "100.8", "3.4", "57.9", "0.9", "--rate", "inf", "--json")
    pd = _strict(out)["parameter_dependent"]
    # nu = inf is quadratic stability: covers switching, and fails here like the quadratic LMI
    assert pd["rate_bound"] == "inf" and pd["covers_switching"] is True and not pd["certified"]


def test_gains_text_output(capsys):
    code, out, _ = _run(capsys, "--gains", "115.088", "10.36", "76.86", "18.67")
    assert code == 0
    for name in (
        "quadratic",
        "cqlf_exact",
        "parameter_dependent",
        "piecewise_quadratic",
        "state_dependent_exact",
        "arbitrary_switching_exact",
    ):
        assert name in out
    assert "does not cover switching" in out


def test_not_stabilizing_gains_are_an_answer(capsys):
    code, out, _ = _run(capsys, "--gains", "50", "10", "60", "5", "--json")
    data = _strict(out)
    assert code == 0
    assert data["quadratic"]["status"] == "not stabilizing"
    assert data["state_dependent_exact"]["verdict"] == "not stabilizing"
    assert "K1" in data["quadratic"]["reason"] and data["quadratic"]["tmin"] == "nan"


@pytest.mark.slow
def test_config_with_the_paper_expectations_passes(tmp_path, capsys):
    cfg = tmp_path / "paper.yaml"
    cfg.write_text(_experiment(PAPER_GAINS + PAPER_EXPECTATIONS))
    code, out, _ = _run(capsys, str(cfg))
    assert code == 0 and "all expectations hold" in out
    assert "== paper's gains" in out and "== fitted gains (fit group 'table2')" in out
    code, out, _ = _run(capsys, str(cfg), "--json")
    data = _strict(out)
    assert code == 0 and data["passed"] is True
    assert set(data["paper"]["gain_sets"]) == {"0.0", "100.0", "400.0", "700.0"}
    assert [e["passed"] for e in data["paper"]["expectations"]] == [True] * 7
    assert set(data["fitted"]["gain_sets"]) == {"0.0", "700.0"}
    assert data["fit_group"] == "table2" and data["fit_failures"] == []


@pytest.mark.slow
def test_config_with_a_false_expectation_exits_1(tmp_path, capsys):
    cfg = tmp_path / "wrong.yaml"
    cfg.write_text(
        _experiment(
            PAPER_GAINS + "paper_expectations:\n  - {certificate: "
            'quadratic, certified: true, where: "gamma <= 700"}\n'
        )
    )
    code, out, _ = _run(capsys, str(cfg))
    assert code == 1
    assert "FAILED" in out and "700.0: got False" in out


@pytest.mark.slow
def test_config_rate_bound_and_override(tmp_path, capsys):
    cfg = tmp_path / "rate.yaml"
    cfg.write_text(
        _experiment(
            "rate_bound: 3.0\n" + PAPER_GAINS + "paper_expectations:\n"
            "  - {certificate: parameter_dependent, certified: false,\n"
            '     where: "gamma == 700"}\n'
        )
    )
    code, _, _ = _run(capsys, str(cfg))
    assert code == 0  # at nu = 3 1/s the gamma = 700 certificate fails (tmin = +1.46)
    code, _, _ = _run(capsys, str(cfg), "--rate", "0")
    assert code == 1  # --rate overrides: at nu = 0 it holds, so the expectation fails


PAPER = Path(__file__).resolve().parents[1] / "experiments" / "paper.yaml"


@pytest.mark.slow
def test_paper_experiment_config_passes(capsys):
    """What CI runs: every gain set of the paper config, fitted and printed, certified."""
    code, out, _ = _run(capsys, str(PAPER), "--json")
    data = _strict(out)
    assert code == 0 and data["passed"] is True, data
    assert set(data["fitted"]["gain_sets"]) == {f"{100.0 * i}" for i in range(8)}
    assert set(data["paper"]["gain_sets"]) == {"0.0", "100.0", "400.0", "700.0"}
    assert data["fit_failures"] == []


@pytest.mark.slow
def test_experiment_config_failing_expectation(tmp_path, capsys):
    cfg = tmp_path / "experiment.yaml"
    cfg.write_text(
        textwrap.dedent(
            f"""\
        extends: {PAPER}
        name: wrong-claim
        ocp: {{intervals: 30}}
        sweep: {{gamma: [0, 700], qdot0: [0.9, -0.9]}}
        fits: [{{name: table2, qdot0: [0.9, -0.9]}}]
        certificates:
          fit: table2
          expectations:
            - {{certificate: quadratic, certified: true}}
        """
        )
    )
    code, out, _ = _run(capsys, str(cfg))
    assert code == 1  # gamma = 700 is not quadratically stable
    assert "SOME EXPECTATIONS FAILED" in out


@pytest.mark.parametrize(
    ("argv", "content", "match"),
    [
        (["--gains", "nan", "1", "60", "1"], None, "K1 must be finite"),
        (["--gains", "110", "1", "60", "inf"], None, "D2 must be finite"),
        (["--gains", "110", "1", "60", "1", "--rate", "-1"], None, "--rate must be >= 0"),
        (["--gains", "110", "1", "60", "1", "--rate", "nan"], None, "--rate must be >= 0"),
        ([], None, "exactly one"),
        (["CFG", "--gains", "110", "1", "60", "1"], _experiment(PAPER_GAINS), "exactly one"),
        (
            ["CFG"],
            _experiment("").replace("certificates:\n  fit: table2\n", ""),
            "no 'certificates' section",
        ),
        (["CFG"], _experiment("").replace("fit: table2", "fit: nope"), "unknown fit group 'nope'"),
        (["CFG"], _experiment("colour: blue\n"), r"certificates\.colour: unknown key"),
        (["CFG"], _experiment("rate_bound: -1\n"), r"certificates\.rate_bound"),
        (
            ["CFG"],
            _experiment('paper_gains: {"paper 0": [1, 2, 3]}\n'),
            r"certificates\.paper_gains",
        ),
        (["CFG"], _experiment("", top="model: {m: -1}\n"), "m must be > 0"),
        (["CFG"], "gain_sets: [\n", "not valid YAML|line"),
        # a bare list of gain sets is not an experiment config
        (
            ["CFG"],
            "gain_sets:\n  0: [110.0682, 25.096, 110.0682, 25.096]\n",
            "gain_sets: unknown key",
        ),
        (["MISSING"], None, "cannot read config"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, content, match):
    cfg = tmp_path / "cfg.yaml"
    if content is not None:
        cfg.write_text(content)
    argv = [
        str(cfg) if a == "CFG" else str(tmp_path / "missing.yaml") if a == "MISSING" else a
        for a in argv
    ]
    code, out, err = _run(capsys, *argv)
    assert code == 2 and out == ""
    assert err.startswith("ankle certify: error: ") and err.count("\n") == 1
    assert re.search(match, err), err


def test_argparse_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["certify", "--gains", "1", "2", "3"])
    assert exc.value.code == 2
    assert "certify: error:" in capsys.readouterr().err
