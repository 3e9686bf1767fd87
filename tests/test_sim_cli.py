"""``ankle validate`` on the command line."""

from __future__ import annotations

import json

import pytest

from experiments.cli import main

pytest.importorskip("mujoco")


def test_validate_json(capsys):
    rc = main(
        [
            "validate",
            "--controller",
            "regulator",
            "--gains",
            "108.76",
            "9.902",
            "58.118",
            "5.865",
            "--impulse",
            "2",
            "--rigid",
            "--duration",
            "1",
            "--json",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    for key in (
        "survived",
        "peak_torque",
        "peak_power",
        "max_cop",
        "equivalent_qdot0",
        "switches",
        "reason",
        "elastic",
    ):
        assert key in out
    assert out["survived"] is True and out["elastic"] is False
    assert out["switches"] >= 1


def test_validate_text_and_a_fall_exits_0(capsys):
    rc = main(["validate", "--controller", "lqr", "--impulse", "15", "--duration", "2"])
    text = capsys.readouterr().out
    assert rc == 0  # a fall is a result, not an error: read 'survived'
    assert "FELL" in text and "elastic ankle" in text


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--controller", "lqr", "--impulse", "0"], "impulse must be nonzero"),
        (["--controller", "lqr", "--impulse", "1", "--noise", "-1"], "noise must be >= 0"),
        (
            ["--controller", "lqr", "--impulse", "1", "--gains", "1", "2", "3", "4"],
            "--gains applies to --controller regulator only",
        ),
        (["--controller", "regulator", "--impulse", "1", "--gamma", "-5"], "gamma must be >= 0"),
        (["--controller", "pid", "--impulse", "1"], "invalid choice"),
        (["--controller", "lqr"], "required: --impulse"),
    ],
)
def test_validate_bad_input_is_one_line_exit_2(capsys, argv, match):
    with pytest.raises(SystemExit) as info:
        rc = main(["validate", *argv])
        raise SystemExit(rc)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and match in err


VAL = ["validate", "--controller", "regulator", "--gains", "108.76", "9.902", "58.118", "5.865"]
NUMBER_CASES = [
    # (argv, words the one line must contain: the option, the value, the allowed range)
    ([*VAL, "--impulse", "-inf"], ["--impulse", "-inf", "1e-05 <= |impulse| <= 80"]),
    ([*VAL, "--impulse", "inf"], ["--impulse", "inf", "<= 80"]),
    ([*VAL, "--impulse", "nan"], ["--impulse", "nan"]),
    ([*VAL, "--impulse", "1e308"], ["--impulse", "1e+308", "<= 80"]),
    ([*VAL, "--impulse", "-1e-300"], ["--impulse", "-1e-300", "1e-05 <="]),
    ([*VAL, "--impulse", "x"], ["--impulse", "not a number: 'x'"]),
    (
        ["validate", "--controller", "regulator", "--impulse", "1", "--gamma", "-inf"],
        ["--gamma", "-inf", ">= 0"],
    ),
    (
        ["validate", "--controller", "optimal", "--impulse", "1", "--gamma", "1e308"],
        ["--gamma", "1e+308", "<= 1e+06"],
    ),
    (
        ["validate", "--controller", "regulator", "--impulse", "1", "--gamma", "nan"],
        ["--gamma", "nan"],
    ),
    ([*VAL[:4], "inf", *VAL[5:], "--impulse", "1"], ["--gains K1", "inf"]),
    ([*VAL, "--impulse", "1", "--duration", "1e308"], ["--duration", "1e+308", "<= 1000"]),
    ([*VAL, "--impulse", "1", "--duration", "0"], ["--duration", ">= 0.001"]),
    ([*VAL, "--impulse", "1", "--noise", "inf"], ["--noise", "inf", "<= 10"]),
    ([*VAL, "--impulse", "1", "--noise", "nan"], ["--noise", "nan"]),
    ([*VAL, "--impulse", "1", "--delay", "-inf"], ["--delay", "-inf", ">= 0"]),
    ([*VAL, "--impulse", "1", "--duration", "1", "--delay", "2"], ["--delay", "2", "<= 1"]),
    ([*VAL, "--impulse", "1", "--seed", "1e30"], ["--seed", "1000000000000000019884624838656"]),
    ([*VAL, "--impulse", "1", "--seed", "-1"], ["--seed", "-1"]),
    ([*VAL, "--impulse", "1", "--seed", "0.5"], ["--seed", "not an integer: '0.5'"]),
    ([*VAL, "--impulse", "1", "--hysteresis", "-0.1"], ["--hysteresis", "-0.1", ">= 0"]),
    ([*VAL, "--impulse", "1", "--hysteresis", "nan"], ["--hysteresis", "nan"]),
    ([*VAL, "--impulse", "1", "--dwell", "inf"], ["--dwell", "inf", "<= 5"]),
    (
        ["validate", "--controller", "lqr", "--impulse", "1", "--hysteresis", "0.1"],
        ["--hysteresis and --dwell apply to --controller regulator only"],
    ),
]


@pytest.mark.parametrize(
    ("argv", "words"), NUMBER_CASES, ids=[" ".join(a[-2:]) for a, _ in NUMBER_CASES]
)
def test_validate_numbers_out_of_range_are_one_line_exit_2(capsys, argv, words):
    """Non-finite and absurd numbers are refused before MuJoCo runs: one line on stderr that
    names the option, the value and the allowed range; exit 2; nothing on stdout."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors leave through the parser
        code = exc.code
    out, err = capsys.readouterr()
    assert code == 2, err
    assert out == "" and "Traceback" not in err
    assert err.startswith("ankle validate") and err.count("\n") == 1, err
    for w in words:
        assert w in err, err


def test_validate_hysteresis_on_the_command_line(capsys):
    """--hysteresis reaches the regulator: under the same seeded noise it switches less than
    the sign rule (which chatters once |qdot| is below the noise), and the JSON says which rule."""
    base = [
        *VAL,
        "--impulse",
        "4",
        "--rigid",
        "--duration",
        "2",
        "--noise",
        "0.02",
        "--seed",
        "1",
        "--json",
    ]
    outs = []
    for extra in ([], ["--hysteresis", "0.1", "--dwell", "0.01"]):
        assert main([*base, *extra]) == 0
        outs.append(json.loads(capsys.readouterr().out))
    sign, hyst = outs
    assert (sign["hysteresis"], sign["dwell"]) == (0.0, 0.0)
    assert (hyst["hysteresis"], hyst["dwell"]) == (0.1, 0.01)
    assert sign["switches"] > 100  # every noisy sample near rest flips the sign
    assert 1 <= hyst["switches"] < sign["switches"] / 10
