"""``ankle validate`` on the command line."""

from __future__ import annotations

import json

import pytest

from experiments.cli import main

pytest.importorskip("mujoco")


def test_validate_json(capsys):
    rc = main(["validate", "--controller", "regulator", "--gains", "108.76", "9.902", "58.118",
               "5.865", "--impulse", "2", "--rigid", "--duration", "1", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    for key in ("survived", "peak_torque", "peak_power", "max_cop", "equivalent_qdot0",
                "switches", "reason", "elastic"):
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
        (["--controller", "lqr", "--impulse", "1", "--gains", "1", "2", "3", "4"],
         "--gains applies to --controller regulator only"),
        (["--controller", "regulator", "--impulse", "1", "--gamma", "-5"],
         "gamma must be >= 0"),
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
