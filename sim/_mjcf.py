"""MJCF of the sagittal COMAN lower body on a foot with real contact, rigid or series elastic."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from sim._errors import require_mujoco
from sim._spec import _ROTOR_INERTIA_BODY, _ROTOR_MASS, _TORQUE_LOOP_ZETA, RobotSpec

__all__ = ["TorqueLoopGains", "build_mjcf", "torque_loop_gains"]


def _f(v: float) -> str:
    return repr(float(v))


def build_mjcf(spec: RobotSpec, elastic: bool) -> str:
    """MJCF text of the robot (no MuJoCo needed to build it).

    World: a floor plane. Foot: a body at the ankle with three planar joints (``foot_x`` slides
    forward, ``foot_z`` up, ``foot_pitch`` rotates about y) and a box sole whose toe is ``d1`` in
    front of the ankle and heel ``d2`` behind. Body above the ankle: ``link``, mass ``m``, CoM
    ``l`` above the ankle axis, inertia ``I_c`` about the CoM (Table I).

    Rigid ankle: one hinge ``ankle`` driven by the motor ``ankle_motor`` (armature
    ``rotor_inertia``). Elastic ankle (COMAN's series elastic actuator): hinge ``motor`` (the
    gearbox output, armature ``rotor_inertia``) carrying a rotor body, then the passive hinge
    ``spring`` (``stiffness = K_p``, ``damping = D_p``) carrying the link, so that the motor's
    torque reaches the link only through the spring.

    Sign conventions match :mod:`ocp.model`: x is forward, every hinge turns about +y, so a
    positive angle leans forward; the paper's ankle torque ``u`` (positive pushes the body back
    and the CoP to the toe) is minus the MuJoCo joint torque on the link.
    """
    m = spec.model
    d1, d2 = m.d1, m.d2
    half_len = 0.5 * (d1 + d2)
    x_mid = 0.5 * (d1 - d2)
    t = spec.sole_thickness
    z_sole = -(spec.ankle_height - 0.5 * t)
    mu = spec.friction
    ic = f"{_f(m.I_c)} {_f(m.I_c)} {_f(m.I_c)}"
    ir = " ".join([_f(_ROTOR_INERTIA_BODY)] * 3)
    spring = f'stiffness="{_f(spec.K_p)}" damping="{_f(spec.D_p)}" springref="0"'
    link = f"""
          <inertial pos="0 0 {_f(m.l)}" mass="{_f(m.m)}" diaginertia="{ic}"/>
          <geom name="body_vis" type="capsule" fromto="0 0 0.02 0 0 {_f(2 * m.l)}" size="0.03"
                contype="0" conaffinity="0" group="1" rgba="0.6 0.6 0.8 1"/>"""
    if elastic:
        joints = f"""
        <body name="rotor">
          <joint name="motor" type="hinge" axis="0 1 0" armature="{_f(spec.rotor_inertia)}"/>
          <inertial pos="0 0 0" mass="{_f(_ROTOR_MASS)}" diaginertia="{ir}"/>
          <body name="link">
            <joint name="spring" type="hinge" axis="0 1 0" {spring}/>{link}
          </body>
        </body>"""
        actuator = '<motor name="ankle_motor" joint="motor" gear="1"/>'
    else:
        joints = f"""
        <body name="link">
          <joint name="ankle" type="hinge" axis="0 1 0" armature="{_f(spec.rotor_inertia)}"/>{link}
        </body>"""
        actuator = '<motor name="ankle_motor" joint="ankle" gear="1"/>'
    return f"""<mujoco model="coman_ankle_{"elastic" if elastic else "rigid"}">
  <compiler angle="radian" inertiafromgeom="auto"/>
  <option timestep="{_f(spec.timestep)}" gravity="0 0 {_f(-m.g)}" integrator="{spec.integrator}"
          cone="elliptic">
    <flag island="disable"/>
  </option>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1" friction="{_f(mu)} 0.005 0.0001"/>
    <body name="foot" pos="0 0 {_f(spec.ankle_height)}">
      <joint name="foot_x" type="slide" axis="1 0 0"/>
      <joint name="foot_z" type="slide" axis="0 0 1"/>
      <joint name="foot_pitch" type="hinge" axis="0 1 0" armature="{_f(spec.foot_armature)}"/>
      <geom name="sole" type="box" pos="{_f(x_mid)} 0 {_f(z_sole)}"
            size="{_f(half_len)} {_f(0.5 * spec.foot_width)} {_f(0.5 * t)}"
            mass="{_f(spec.foot_mass)}"
            friction="{_f(mu)} 0.005 0.0001" solref="{_f(spec.contact_timeconst)} 1"/>{joints}
    </body>
  </worldbody>
  <actuator>
    {actuator}
  </actuator>
</mujoco>
"""


@dataclass(frozen=True)
class TorqueLoopGains:
    """Gains of the motor's deflection loop of the elastic ankle.

    The motor tracks ``theta_m* = q - tau_cmd / K_p`` (the deflection that makes the spring
    transmit ``tau_cmd``) with torque feed-forward: in the paper's sign,
    ``u_m = tau_cmd + kp (tau_cmd / K_p - delta) - kd * delta_dot`` with ``delta = q - theta_m``.
    With the link held, the deflection then obeys
    ``J delta'' + (D_p + kd) delta' + (K_p + kp) delta = (K_p + kp) / K_p * tau_cmd``: a second
    order loop of natural frequency ``omega`` and damping ratio ``zeta``, unit static gain.

    Attributes
    ----------
    kp : float
        Deflection stiffness gain [N·m/rad], ``J omega² - K_p`` (>= 0).
    kd : float
        Deflection damping gain [N·m·s/rad], ``2 zeta omega J - D_p``, capped at ``J / (2 dt)``
        so the sampled derivative term stays well inside its stability limit ``2 J / dt``.
    omega : float
        Achieved natural frequency [rad/s].
    zeta : float
        Achieved damping ratio.
    lag : float
        First-order torque lag ``(D_p + kd) / (K_p + kp) - D_p / K_p`` [s] of ``tau_link`` behind
        ``tau_cmd`` (the low-frequency phase of the loop), plus half a control period for the
        zero-order hold.
    """

    kp: float
    kd: float
    omega: float
    zeta: float
    lag: float


def torque_loop_gains(spec: RobotSpec) -> TorqueLoopGains:
    """The deflection-loop gains of the elastic ankle (see :class:`TorqueLoopGains`)."""
    J = spec.rotor_inertia
    if J <= 0:
        raise ValueError(
            "rotor_inertia must be > 0 for the elastic ankle (the rotor between "
            f"motor and spring needs an inertia), got {J:g}"
        )
    w = 2 * math.pi * spec.torque_bandwidth
    kp = max(J * w * w - spec.K_p, 0.0)
    kt = spec.K_p + kp
    kd = min(
        max(2 * _TORQUE_LOOP_ZETA * math.sqrt(kt * J) - spec.D_p, 0.0), 0.5 * J / spec.control_dt
    )
    dt_ = spec.D_p + kd
    omega = math.sqrt(kt / J)
    return TorqueLoopGains(
        kp=kp,
        kd=kd,
        omega=omega,
        zeta=dt_ / (2 * math.sqrt(kt * J)),
        lag=dt_ / kt - spec.D_p / spec.K_p + 0.5 * spec.control_dt,
    )


#: largest omega * timestep allowed for the fastest mode of the elastic ankle; RK4's stability
#: limit is 2.8, and at 1.0 its per-step amplitude error is (omega h)^6 / 144 < 1 %
_MAX_OMEGA_H = 1.0


def foot_pitch_inertia(spec: RobotSpec) -> float:
    """Pitch inertia of the foot about the ankle axis [kg·m²]: the sole box plus the armature."""
    m = spec.model
    L, t = m.d1 + m.d2, spec.sole_thickness
    x, z = 0.5 * (m.d1 - m.d2), spec.ankle_height - 0.5 * t
    return spec.foot_mass * ((L * L + t * t) / 12.0 + x * x + z * z) + spec.foot_armature


def check_elastic_timestep(spec: RobotSpec) -> None:
    """Raise ``ValueError`` naming ``timestep`` if it cannot resolve the elastic ankle.

    The series spring couples the link to the light foot and to the rotor; the faster of
    ``sqrt(K_p / I_foot)`` and ``sqrt(K_p / J)`` must satisfy ``omega * timestep <= 1``.
    """
    # the sole box alone (not its armature) sets the bound: conservative
    box = foot_pitch_inertia(spec) - spec.foot_armature
    omega = math.sqrt(spec.K_p / min(box, spec.rotor_inertia))
    if omega * spec.timestep > _MAX_OMEGA_H:
        raise ValueError(
            f"timestep = {spec.timestep:g} s is too long for the elastic ankle with K_p = "
            f"{spec.K_p:g} N·m/rad: its spring mode at {omega:.4g} rad/s needs timestep <= "
            f"{_MAX_OMEGA_H / omega:.3g} s (a whole fraction of the control period)"
        )


@dataclass(frozen=True, eq=False)
class _Compiled:
    """A compiled model, its joint addresses and the settled state before the impact."""

    model: object
    elastic: bool
    qpos0: np.ndarray
    qvel0: np.ndarray
    warm0: np.ndarray
    link_id: int
    sole_id: int
    i_ankle: int  # qpos/qvel address of the ankle (rigid) or motor (elastic) hinge
    i_spring: int  # of the spring hinge (elastic), -1 otherwise


def compile_model(spec: RobotSpec, elastic: bool):
    """Compiled ``mujoco.MjModel`` of :func:`build_mjcf`.

    Raises
    ------
    MissingExtra
        If MuJoCo is not installed.
    """
    return _compiled(spec, bool(elastic)).model


@functools.lru_cache(maxsize=32)
def _compiled(spec: RobotSpec, elastic: bool) -> _Compiled:
    mujoco = require_mujoco()
    if elastic:
        torque_loop_gains(spec)  # checks rotor_inertia > 0
        check_elastic_timestep(spec)
    mm = mujoco.MjModel.from_xml_string(build_mjcf(spec, elastic))
    jid = mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_JOINT, "motor" if elastic else "ankle")
    i_ankle = int(mm.jnt_qposadr[jid])
    i_spring = -1
    if elastic:
        sid = mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_JOINT, "spring")
        i_spring = int(mm.jnt_qposadr[sid])
    link_id = mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_BODY, "link")
    sole_id = mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_GEOM, "sole")
    comp = _Compiled(
        model=mm,
        elastic=elastic,
        qpos0=np.zeros(mm.nq),
        qvel0=np.zeros(mm.nv),
        warm0=np.zeros(mm.nv),
        link_id=link_id,
        sole_id=sole_id,
        i_ankle=i_ankle,
        i_spring=i_spring,
    )
    return _settle(spec, comp)


def _settle(spec: RobotSpec, comp: _Compiled) -> _Compiled:
    """Let the robot sink into the contact under the LQR on the body's pitch, zero velocities.

    The impact run starts from this state, so that what it records is the response to the
    impact and not the landing on the floor. Feeding back the pitch in the world (not the ankle
    angle) brings the body upright over the ankle with zero torque; the foot rests slightly
    tilted on the soft contact (its weight and the ankle are behind the sole's centre), and the
    ankle angle there is the encoder's zero in :func:`sim.validate`.
    """
    mujoco = require_mujoco()
    mm = comp.model
    d = mujoco.MjData(mm)
    g = spec.model.lqr()
    ia, isp = comp.i_ankle, comp.i_spring
    loop = torque_loop_gains(spec) if comp.elastic else None
    n = round(spec.settle_time * spec.control_rate)
    for _ in range(n):
        q = d.qpos[2] + d.qpos[ia] + (d.qpos[isp] if isp >= 0 else 0.0)
        qd = d.qvel[2] + d.qvel[ia] + (d.qvel[isp] if isp >= 0 else 0.0)
        tau = g.K * q + g.D * qd
        d.ctrl[0] = -_motor_torque(spec, loop, tau, d, isp) if loop else -tau
        for _ in range(spec.substeps):
            mujoco.mj_step(mm, d)
    qpos0 = d.qpos.copy()
    warm0 = d.qacc_warmstart.copy()
    for a in (qpos0, warm0):
        a.flags.writeable = False
    qvel0 = np.zeros(mm.nv)
    qvel0.flags.writeable = False
    return _Compiled(
        model=mm,
        elastic=comp.elastic,
        qpos0=qpos0,
        qvel0=qvel0,
        warm0=warm0,
        link_id=comp.link_id,
        sole_id=comp.sole_id,
        i_ankle=ia,
        i_spring=isp,
    )


def _motor_torque(spec: RobotSpec, loop: TorqueLoopGains, tau_cmd: float, d, isp: int) -> float:
    """Motor torque (paper sign) of the deflection loop for a commanded link torque."""
    delta, delta_dot = d.qpos[isp], d.qvel[isp]
    return tau_cmd + loop.kp * (tau_cmd / spec.K_p - delta) - loop.kd * delta_dot
