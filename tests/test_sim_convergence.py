"""The MuJoCo step of sim.validate is converged: the default run against a 10x finer reference.

The run is the one the benchmark times: a 4 N·s impact, 5 s, under the LQR and under the
switched regulator (14), on the elastic ankle (whose fast torque loop sets the step) and on the
rigid one. The reference integrates the same run (same 1 kHz
control, same zero-order hold) with RK4 at 0.1 ms. RK4's global error scales as h^4, so the
reference's own error is 1e-4 of the default's and the difference below is the default's error.
"""

from __future__ import annotations

import numpy as np
import pytest

import sim
from fitting import PAPER_TABLE_II

pytest.importorskip("mujoco")

SPEC = sim.RobotSpec.from_model()
IMPULSE = 4.0  # N·s: qdot0 = 0.48 rad/s, the paper's impact
DURATION = 5.0
REFERENCE_STEP = 1e-4  # s

#: RK4's error per radian of the fastest mode it must follow, the 40 Hz torque loop
#: (omega h = 2 pi 40 Hz * 1 ms = 0.25), is (omega h)^4 / 120 = 3e-5; the loop's transients
#: last a few radians (critically damped, ~30 ms after each torque step): 1e-4 relative
TOL = 1e-4
#: what "not converged" means below: 100 times the tolerance
MISS = 100 * TOL


def _controller(name: str):
    return (
        sim.LQRController(SPEC.model)
        if name == "lqr"
        else sim.RegulatorController(PAPER_TABLE_II[700])
    )


def _run(name: str, spec: sim.RobotSpec, elastic: bool = True) -> sim.ValidationResult:
    return sim.validate(
        _controller(name), impulse=IMPULSE, elastic=elastic, duration=DURATION, spec=spec
    )


@pytest.fixture(scope="module")
def reference():
    out = {}
    for name in ("lqr", "regulator"):
        for elastic in (True, False):
            res = _run(name, SPEC.with_(timestep=REFERENCE_STEP), elastic)
            assert res.survived and not res.diverged
            out[name, elastic] = res
    return out


def _errors(res: sim.ValidationResult, ref: sim.ValidationResult) -> dict[str, float]:
    """Relative errors: q(t) over the run (same control instants) against its peak, and the
    peak link torque and peak motor power; the switch count as a difference."""
    S, R = res.series, ref.series
    assert np.array_equal(S["t"], R["t"])
    return {
        "q": float(np.abs(S["q"] - R["q"]).max() / np.abs(R["q"]).max()),
        "peak_torque_link": abs(res.peak_torque_link / ref.peak_torque_link - 1),
        "peak_power_motor": abs(res.peak_power_motor / ref.peak_power_motor - 1),
        "switches": abs(res.switches - ref.switches),
    }


@pytest.mark.slow
@pytest.mark.parametrize("elastic", [True, False], ids=["elastic", "rigid"])
@pytest.mark.parametrize("name", ["lqr", "regulator"])
def test_default_step_matches_the_fine_reference(reference, name, elastic):
    """RK4 at 1 ms (the default) within TOL of RK4 at 0.1 ms; the same switches."""
    assert SPEC.integrator == "RK4" and SPEC.timestep == 1e-3
    ref = reference[name, elastic]
    res = _run(name, SPEC, elastic)
    assert res.survived and not res.diverged
    err = _errors(res, ref)
    assert err["switches"] == 0
    if name == "regulator":
        assert ref.switches >= 2  # the comparison covers switches
    for key in ("q", "peak_torque_link", "peak_power_motor"):
        assert err[key] < TOL, f"{key}: relative error {err[key]:.2e}"


@pytest.mark.slow
@pytest.mark.parametrize("integrator", ["Euler", "implicitfast", "implicit"])
@pytest.mark.parametrize("name", ["lqr", "regulator"])
def test_one_stage_integrators_are_not_converged_at_half_the_step(reference, name, integrator):
    """MuJoCo's one-stage integrators at 0.5 ms miss the reference by > 100 TOL.

    They are first order: at omega h = 0.13 on the torque loop (and the 140 rad/s mode of the
    rotor on the spring), an error of order omega h / 2 per radian. Their implicit damping
    buys stability, which the 1 ms step does not lack, not accuracy (here Euler, which damps
    the joints implicitly too, and implicitfast take the same steps; implicit adds the small
    Coriolis derivatives). The same comparison that passes RK4 above fails them: it
    discriminates.
    """
    res = _run(name, SPEC.with_(integrator=integrator, timestep=5e-4))
    err = _errors(res, reference[name, True])
    assert max(err["q"], err["peak_torque_link"], err["peak_power_motor"]) > MISS
