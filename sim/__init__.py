"""Validation of the balance controllers on a MuJoCo model of COMAN with real foot contact.

The robot is generated from the same :class:`~ocp.model.PendulumModel` the optimal control
uses: a foot on the floor (free to slide, lift and rotate in the sagittal plane), an ankle that
is either one rigid hinge or COMAN's series elastic actuator (motor, spring ``K_p``/``D_p``,
link), and the body of Table I. An impact is a horizontal force pulse at the CoM; the
controller runs at 1 kHz on measured joint signals (delay, noise, saturation optional) and the
run reports whether the robot stayed up, the CoP from the contact forces, torques and powers at
the motor and at the link, settling and switches.

MuJoCo is an optional extra (``pip install -e ".[sim]"``); without it, every call that runs
MuJoCo raises :class:`MissingExtra`.

Public API
----------
RobotSpec, build_mjcf
    The simulated robot and its MJCF.
LQRController, RegulatorController, OptimalReplay, make_controller
    Controllers on measured signals.
validate, ValidationResult
    One impact, and its outcome.
"""

from sim._controllers import (
    CONTROLLERS,
    Controller,
    LQRController,
    OptimalReplay,
    RegulatorController,
    make_controller,
    optimal_result,
    table_ii_gains,
)
from sim._errors import MISSING_MESSAGE, MissingExtra
from sim._mjcf import (
    TorqueLoopGains,
    build_mjcf,
    check_elastic_timestep,
    compile_model,
    foot_pitch_inertia,
    torque_loop_gains,
)
from sim._spec import INTEGRATORS, RobotSpec
from sim._validate import Series, ValidationResult, validate

__all__ = [
    "CONTROLLERS",
    "INTEGRATORS",
    "MISSING_MESSAGE",
    "Controller",
    "LQRController",
    "MissingExtra",
    "OptimalReplay",
    "RegulatorController",
    "RobotSpec",
    "Series",
    "TorqueLoopGains",
    "ValidationResult",
    "build_mjcf",
    "check_elastic_timestep",
    "compile_model",
    "foot_pitch_inertia",
    "make_controller",
    "optimal_result",
    "table_ii_gains",
    "torque_loop_gains",
    "validate",
]
