"""The simulated robot: the pendulum model plus the choices it does not make."""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

from ocp.model import PendulumModel, check_finite

__all__ = ["INTEGRATORS", "RobotSpec"]

#: MuJoCo integrators :func:`sim.validate` can step (the ``integrator`` option of MJCF)
INTEGRATORS = ("RK4", "implicitfast", "implicit", "Euler")

# name -> (lower bound, strict) of every finite-float field (all but ``model``, ``integrator``)
_BOUNDS: dict[str, tuple[float, bool]] = {
    "foot_mass": (0.0, True),
    "foot_width": (0.0, True),
    "sole_thickness": (0.0, True),
    "ankle_height": (0.0, True),
    "foot_armature": (0.0, False),
    "friction": (0.0, True),
    "rotor_inertia": (0.0, False),
    "K_p": (0.0, True),
    "D_p": (0.0, False),
    "timestep": (0.0, True),
    "control_rate": (0.0, True),
    "torque_bandwidth": (0.0, True),
    "contact_timeconst": (0.0, True),
    "pulse_duration": (0.0, True),
    "foot_fall_angle": (0.0, True),
    "body_fall_angle": (0.0, True),
    "settle_time": (0.0, False),
}


@dataclass(frozen=True)
class RobotSpec:
    """Everything the MuJoCo model needs: the :class:`~ocp.model.PendulumModel` and the rest.

    The body above the ankle is the pendulum itself (mass ``m``, CoM ``l`` above the ankle axis,
    inertia ``I_c`` about the CoM, Table I); the foot, the contact and the actuator are choices
    the pendulum model does not have, stated here with their defaults.

    Parameters
    ----------
    model : PendulumModel
        Table I parameters; the sole spans ``[-d2, d1]`` about the ankle.
    foot_mass : float
        Foot (sole) mass [kg]; 0.3 kg. It adds to the vertical load, so the contact CoP is
        ``u / ((m + m_f) g)`` rather than ``u / (m g)`` (1.8 % smaller at 0.3 kg).
    foot_width : float
        Lateral width of the sole [m] (no effect in the sagittal plane).
    sole_thickness : float
        Thickness of the sole box [m]; 2 cm.
    ankle_height : float
        Height of the ankle axis above the floor [m], >= ``sole_thickness``; 2 cm. The horizontal
        ankle force times this height shifts the CoP by ``h * x''_com / g`` from ``u / (m g)``.
    foot_armature : float
        Extra pitch inertia of the foot about the ankle axis [kg·m²] (``armature`` of
        ``foot_pitch``), beyond the sole box's own 1.05e-3 kg·m²; 0.02. It regularises MuJoCo's
        soft contact, whose compliance scales with the inverse inertia the contact sees: with
        the sole box alone the elastic ankle's foot tilts 3.5x more than the rigid one under the
        same load (rest tilt 1.33 vs 0.38 mrad; measured), an artefact of the contact model that
        made the ankle angles of the two ankles differ by 3 % even with a 1e5 N·m/rad spring.
        At 0.02 the two tilt alike (0.37 vs 0.34 mrad) and the stiff-spring limit meets the
        rigid ankle to 0.1 %; the rigid response moves by < 1 %.
    friction : float
        Sliding friction coefficient of sole and floor; 1.0.
    rotor_inertia : float
        Motor rotor inertia reflected through the gearbox [kg·m²]; 0.02 (a 2e-6 kg·m² rotor
        behind a 100:1 harmonic drive). An ``armature`` on the motor hinge, rigid or elastic;
        0 makes the rigid ankle an ideal torque source (the elastic ankle needs it > 0).
    K_p, D_p : float
        Series spring stiffness [N·m/rad] and damping [N·m·s/rad] of the elastic ankle;
        default the model's Table I values (400, 2.5).
    timestep : float
        MuJoCo time step [s]; 1 ms, one step per control period. ``1 / control_rate`` must be a
        whole number of steps. Converged with RK4: the elastic ankle's 5 s impact matches RK4
        at 0.1 ms to < 1e-4 in q(t), peak link torque and motor power, with the same switches
        (tested in ``tests/test_sim_convergence.py``).
    control_rate : float
        Rate of the sensors and of the controller, zero-order hold in between [Hz]; 1 kHz.
    torque_bandwidth : float
        Natural frequency of the motor's deflection (torque) loop of the elastic ankle, which is
        critically damped [Hz]; 40 Hz (gains follow from it, see :func:`sim.torque_loop_gains`).
    contact_timeconst : float
        ``solref`` time constant of the sole contact [s], >= 2 timesteps; 5 ms.
    pulse_duration : float
        Length of the rectangular impact pulse [s], a whole number of control periods; 10 ms.
    foot_fall_angle : float
        The robot has fallen when the foot has rotated this much off the floor [rad]; 0.25.
    body_fall_angle : float
        ... or when the body's pitch in the world reaches this [rad]; 0.5 (``q_fall`` of
        :class:`fitting.ClosedLoop`).
    settle_time : float
        Time the robot stands under the LQR before the impact, to settle into the contact [s].
    integrator : {"RK4", "implicitfast", "implicit", "Euler"}
        MuJoCo's integrator; ``"RK4"``, the only one converged at a step the 1 kHz control
        allows. The others are first order in the step: on the elastic ankle's 40 Hz torque
        loop and 140 rad/s rotor-on-spring mode they miss the peak motor power by 18 % (LQR)
        to 47 % (regulator) at 0.5 ms and still by 4-40 % at 0.1 ms (measured), where the
        accuracy, not the stability they add by treating damping implicitly, is what is
        lacking. RK4 costs four MuJoCo forward passes per step, they one.

    Raises
    ------
    ValueError
        Naming the field, if a value is not finite, out of range, or inconsistent.
    """

    model: PendulumModel = field(default_factory=PendulumModel)
    foot_mass: float = 0.3
    foot_width: float = 0.08
    foot_armature: float = 0.02
    sole_thickness: float = 0.02
    ankle_height: float = 0.02
    friction: float = 1.0
    rotor_inertia: float = 0.02
    K_p: float = 400.0
    D_p: float = 2.5
    timestep: float = 0.001
    control_rate: float = 1000.0
    torque_bandwidth: float = 40.0
    contact_timeconst: float = 0.005
    pulse_duration: float = 0.01
    foot_fall_angle: float = 0.25
    body_fall_angle: float = 0.5
    settle_time: float = 1.0
    integrator: str = "RK4"

    def __post_init__(self) -> None:
        if not isinstance(self.model, PendulumModel):
            raise ValueError(f"model must be a PendulumModel, got {type(self.model).__name__}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(
                f"integrator must be one of {list(INTEGRATORS)}, got {self.integrator!r}"
            )
        for name, (lo, strict) in _BOUNDS.items():
            v = check_finite(name, getattr(self, name))
            if v < lo or (strict and v == lo):
                raise ValueError(f"{name} must be {'>' if strict else '>='} {lo:g}, got {v:g}")
            object.__setattr__(self, name, v)
        if self.ankle_height < self.sole_thickness:
            raise ValueError(
                f"ankle_height must be >= sole_thickness = {self.sole_thickness:g} m "
                f"(the ankle axis is above the sole), got {self.ankle_height:g}"
            )
        if self.contact_timeconst < 2 * self.timestep:
            raise ValueError(
                f"contact_timeconst must be >= 2 * timestep = {2 * self.timestep:g} "
                f"s (MuJoCo's stable minimum), got {self.contact_timeconst:g}"
            )
        self._whole(
            "control_rate",
            1.0 / self.control_rate / self.timestep,
            "1/control_rate must be a whole number of timesteps",
        )
        self._whole(
            "pulse_duration",
            self.pulse_duration * self.control_rate,
            "pulse_duration must be a whole number of control periods",
        )

    def _whole(self, name: str, ratio: float, why: str) -> None:
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise ValueError(f"{name} = {getattr(self, name):g}: {why} (ratio {ratio:g})")

    @classmethod
    def from_model(cls, model: PendulumModel | None = None, **overrides: Any) -> RobotSpec:
        """The spec of ``model`` (default Table I) with its ``K_p``, ``D_p`` and ``overrides``.

        Raises
        ------
        ValueError
            On an unknown field name or an invalid value.
        """
        model = PendulumModel() if model is None else model
        if not isinstance(model, PendulumModel):
            raise ValueError(f"model must be a PendulumModel, got {type(model).__name__}")
        allowed = {f.name for f in fields(cls)} - {"model"}
        unknown = set(overrides) - allowed
        if unknown:
            raise ValueError(
                f"unknown RobotSpec field(s) {sorted(unknown)}; allowed: {sorted(allowed)}"
            )
        base = {"K_p": model.K_p, "D_p": model.D_p}
        base.update(overrides)
        return cls(model=model, **base)

    def with_(self, **overrides: Any) -> RobotSpec:
        """A copy with some fields replaced (validated like the constructor)."""
        allowed = {f.name for f in fields(self)}
        unknown = set(overrides) - allowed
        if unknown:
            raise ValueError(
                f"unknown RobotSpec field(s) {sorted(unknown)}; allowed: {sorted(allowed)}"
            )
        return replace(self, **overrides)

    # -- derived ---------------------------------------------------------------------------
    @property
    def substeps(self) -> int:
        """MuJoCo steps per control period."""
        return round(1.0 / self.control_rate / self.timestep)

    @property
    def control_dt(self) -> float:
        """Control period [s]."""
        return 1.0 / self.control_rate

    @property
    def pulse_steps(self) -> int:
        """Control periods the impact pulse lasts."""
        return round(self.pulse_duration * self.control_rate)


#: the rotor body needs a positive mass in MuJoCo; it sits on the ankle axis (no gravity torque)
_ROTOR_MASS = 1e-3
_ROTOR_INERTIA_BODY = 1e-6
#: critical damping of the deflection loop
_TORQUE_LOOP_ZETA = 1.0
