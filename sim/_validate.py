"""One impact on the MuJoCo robot under a controller, and what happened."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from fitting import SwitchedGains
from ocp.model import check_finite
from sim._controllers import Controller, make_controller
from sim._errors import require_mujoco
from sim._mjcf import _compiled, torque_loop_gains
from sim._spec import RobotSpec

__all__ = ["Series", "ValidationResult", "validate"]

#: settling band: |q| and |qdot| within this fraction of their own peaks (as fitting.ClosedLoop)
SETTLING_BAND = 0.02
#: control periods between two calls of ``validate``'s ``on_progress`` (half a second at 1 kHz)
PROGRESS_PERIODS = 500

SERIES_NAMES = (
    "t",
    "q",
    "qdot",
    "q_meas",
    "qdot_meas",
    "tau_cmd",
    "tau_motor",
    "tau_link",
    "power_motor",
    "power_link",
    "cop",
    "foot_angle",
    "body_pitch",
    "phase",
)


class Series(Mapping):
    """Read-only mapping of the recorded signals (numpy arrays, one sample per control period).

    ``t`` [s] from the onset of the impact; ``q``, ``qdot`` the ankle angle [rad] and velocity
    [rad/s] (link relative to foot; the encoder is zeroed at the standing rest pose, body
    upright, which differs from the raw hinge angle by the foot's rest tilt of ~3e-4 rad);
    ``q_meas``, ``qdot_meas`` what the controller saw (delayed, noisy); ``tau_cmd`` the
    controller's torque after saturation, ``tau_motor`` the motor torque and ``tau_link`` the
    torque that reaches the link [N·m], all in the paper's sign;
    ``power_motor`` (motor torque times the motor hinge velocity) and ``power_link``
    (``tau_link * qdot``) [W]; ``cop`` the centre of pressure from the sole's contact forces,
    forward of the ankle [m] (NaN while the foot is in the air); ``foot_angle`` the foot pitch
    and ``body_pitch`` the body's pitch in the world [rad]; ``phase`` of (14).
    """

    __slots__ = ("_d",)

    def __init__(self, data: Mapping[str, np.ndarray]) -> None:
        d = {}
        for k, v in data.items():
            a = np.array(v)
            a.flags.writeable = False
            d[k] = a
        self._d = d

    def __getitem__(self, key: str) -> np.ndarray:
        return self._d[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._d)

    def __len__(self) -> int:
        return len(self._d)

    def __getstate__(self) -> dict:
        return self._d

    def __setstate__(self, state: dict) -> None:
        self._d = state

    def __repr__(self) -> str:
        n = len(self._d.get("t", ()))
        return f"Series({', '.join(self._d)}; {n} samples)"


@dataclass(frozen=True, eq=False)
class ValidationResult:
    """One impact on the MuJoCo robot.

    Attributes
    ----------
    survived : bool
        Neither fall criterion was met within ``duration`` and the simulation stayed finite.
    reason : str
        Why it fell (which criterion, when), ``"settled"``, ``"ran to end"`` (survived but not
        settled), or why the simulation diverged.
    controller : str
        ``lqr``, ``regulator``, ``optimal`` or the class name of a custom controller.
    impulse : float
        Impulse of the pulse at the CoM height [N·s] (positive pushes forward).
    equivalent_qdot0 : float
        ``PendulumModel.impulse_to_qdot0(impulse)`` [rad/s].
    elastic, saturate : bool
        Series elastic ankle; torque clipped to ``[u_min, u_max]`` (11).
    noise, delay, duration : float
        Velocity noise std [rad/s], feedback delay [s], length of the run [s].
    seed : int
    peak_torque_motor, peak_torque_link : float
        ``max |u|`` at the motor and at the link [N·m] (equal on the rigid ankle).
    peak_power_motor, peak_power_link : float
        ``max |torque * velocity|`` at the motor hinge and at the ankle [W].
    max_cop, min_cop : float
        Extremes of the contact CoP forward of the ankle [m] (the foot spans ``[-d2, d1]``).
    settling_time : float
        First time after which ``|q|`` and ``|qdot|`` stay within 2 % of their own peaks [s];
        ``inf`` if not by the end (or if it fell).
    switches : int
        Phase switches of (14) (0 for controllers without phases).
    foot_lift : float
        Largest foot rotation ``max |foot pitch|`` [rad].
    max_deviation : float
        Largest ankle angle ``max |q|`` [rad].
    fall_time : float
        When a fall criterion was met [s] (NaN if it survived).
    diverged : bool
        The physics became non-finite, MuJoCo reported an instability, or the controller
        returned a non-finite torque (then ``survived`` is False and the numbers are not to be
        trusted).
    series : Series or None
        The recorded signals (``record=True``), up to the end or the fall.
    """

    survived: bool
    reason: str
    controller: str
    impulse: float
    equivalent_qdot0: float
    elastic: bool
    saturate: bool
    noise: float
    delay: float
    duration: float
    seed: int
    peak_torque_motor: float
    peak_torque_link: float
    peak_power_motor: float
    peak_power_link: float
    max_cop: float
    min_cop: float
    settling_time: float
    switches: int
    foot_lift: float
    max_deviation: float
    fall_time: float
    diverged: bool
    series: Series | None = None

    @property
    def peak_torque(self) -> float:
        """The motor's peak torque [N·m] (what the actuator must deliver)."""
        return self.peak_torque_motor

    @property
    def peak_power(self) -> float:
        """The motor's peak power [W]."""
        return self.peak_power_motor

    def to_dict(self, series: bool = False) -> dict[str, Any]:
        """JSON-safe dict: non-finite numbers become ``None``; ``series`` adds the signals."""

        def num(v):
            if isinstance(v, bool | int | str):
                return v
            v = float(v)
            return v if math.isfinite(v) else None

        out = {f.name: num(getattr(self, f.name)) for f in fields(self) if f.name != "series"}
        out["peak_torque"] = num(self.peak_torque)
        out["peak_power"] = num(self.peak_power)
        if series and self.series is not None:
            out["series"] = {k: [num(x) for x in v.tolist()] for k, v in self.series.items()}
        return out


def _settling_time(t: np.ndarray, q: np.ndarray, qd: np.ndarray) -> float:
    """First sample time after which ``|q|`` and ``|qdot|`` stay in the 2 % band."""
    if t.size == 0:
        return math.inf
    aq, aqd = np.abs(q), np.abs(qd)
    thr_q, thr_qd = SETTLING_BAND * aq.max(), SETTLING_BAND * aqd.max()
    out = (aq > thr_q) | (aqd > thr_qd)
    if not out.any():
        return 0.0
    last = int(np.flatnonzero(out)[-1])
    if last == t.size - 1:
        return math.inf
    return float(t[last + 1])


def _cop(foot_z: float, qfrc_c: np.ndarray, h0: float) -> float:
    """CoP forward of the ankle [m] from the contacts' generalized forces on the foot's joints.

    ``foot_x`` carries ``F_x``, ``foot_z`` ``F_z`` and ``foot_pitch`` the moment about the ankle
    axis; with the contact points on the floor, ``h = h0 + foot_z`` below the ankle, the moment
    is ``-x_cop F_z - h F_x``. NaN when nothing touches.
    """
    fz = qfrc_c[1]
    if not fz > 0:
        return math.nan
    return -(qfrc_c[2] + (foot_z + h0) * qfrc_c[0]) / fz


def contact_cop(spec: RobotSpec, model, data) -> float:
    """CoP forward of the ankle [m] by summing ``mj_contactForce`` over the sole's contacts.

    The reference for the fast CoP of :func:`validate` (which reads the same forces as
    generalized forces); ``data`` must have been through ``mj_forward``.
    """
    mujoco = require_mujoco()
    sole = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "sole")
    buf = np.zeros(6)
    fz = mz = 0.0
    for i in range(data.ncon):
        c = data.contact[i]
        if sole not in (c.geom1, c.geom2):
            continue
        mujoco.mj_contactForce(model, data, i, buf)
        # contact frame: the first axis is the normal; rotate the force into the world
        f = c.frame.reshape(3, 3).T @ buf[:3]
        fz += f[2]
        mz += f[2] * c.pos[0]
    if not fz > 0:
        return math.nan
    return mz / fz - data.qpos[0]


def _check_nonneg(name: str, v: Any) -> float:
    x = check_finite(name, v)
    if x < 0:
        raise ValueError(f"{name} must be >= 0, got {x:g}")
    return x


def validate(
    controller: Controller | str,
    *,
    impulse: float,
    elastic: bool = True,
    saturate: bool = False,
    noise: float = 0.0,
    delay: float = 0.0,
    duration: float = 5.0,
    spec: RobotSpec | None = None,
    seed: int = 0,
    record: bool = True,
    gamma: float | None = None,
    gains: SwitchedGains | tuple[float, float, float, float] | None = None,
    hysteresis: float | None = None,
    dwell: float | None = None,
    on_progress: Callable[[int, int], None] | None = None,
) -> ValidationResult:
    """Push the MuJoCo robot at its CoM height and run a controller on its joint sensors.

    Parameters
    ----------
    controller : Controller or {"lqr", "regulator", "optimal"}
        An object with ``reset(direction)`` and ``torque(t, q, qdot)``, or a name for
        :func:`sim.make_controller` (``gamma=``, ``gains=``, ``hysteresis=``, ``dwell=`` pass
        through; ``optimal`` solves J2 at the impact's ``equivalent_qdot0``, with the torque
        box if ``saturate``, and replays it from the middle of the pulse, where the equivalent
        instantaneous impact is).
    impulse : float
        Impulse of the horizontal pulse on the body at the CoM [N·s], nonzero; positive pushes
        forward. The pulse lasts ``spec.pulse_duration`` (10 ms) from ``t = 0``.
    elastic : bool
        Series elastic ankle (motor, spring ``K_p``/``D_p``, link); else one rigid hinge.
    saturate : bool
        Clip the commanded torque to ``[-m g d2, m g d1]`` (11).
    noise : float
        Std of Gaussian noise on the measured velocity, one draw per control period [rad/s].
    delay : float
        Feedback delay of the measured angle and velocity [s], rounded to control periods.
    duration : float
        Length of the run after the onset of the impact [s].
    spec : RobotSpec, optional
        Default ``RobotSpec.from_model()``.
    seed : int
        Seed of the noise.
    record : bool
        Keep the signals in ``series``.
    gamma, gains, hysteresis, dwell : optional
        Passed to :func:`sim.make_controller` with a controller given by name (``hysteresis``
        [rad/s] and ``dwell`` [s]: the switching rule of the ``regulator``, default the sign of
        the measured velocity).
    on_progress : callable, optional
        Called as ``on_progress(done, total)`` with the control periods run, every
        :data:`PROGRESS_PERIODS` periods and at the end of the run (a progress bar's hook).

    Returns
    -------
    ValidationResult

    Raises
    ------
    ValueError
        On invalid arguments (naming the argument).
    MissingExtra
        If MuJoCo is not installed.

    Notes
    -----
    Every control period: the sensors give the ankle angle ``q`` and velocity (rigid: the ankle
    hinge; elastic: motor plus spring hinge, the link side); the ring buffer delays them, the
    noise is added to the velocity, the controller returns ``u``, which is clipped if
    ``saturate``. The rigid ankle applies ``u`` directly. The elastic ankle's motor runs the
    deflection loop of :class:`sim.TorqueLoopGains` with the spring deflection as torque sensor,
    so the link receives ``K_p delta + D_p delta'``. The torque is held for the period
    (``spec.substeps`` MuJoCo steps of ``spec.integrator``, one RK4 step by default). The CoP
    is computed from the contact forces on the sole at the start of each period, from the
    contact solve that uses this period's torque.
    """
    mujoco = require_mujoco()
    spec = RobotSpec.from_model() if spec is None else spec
    if not isinstance(spec, RobotSpec):
        raise ValueError(f"spec must be a RobotSpec or None, got {type(spec).__name__}")
    impulse, noise, delay, duration = _check_run_args(impulse, noise, delay, duration, seed)
    qdot0_eq = spec.model.impulse_to_qdot0(impulse)
    ctrl = _resolve_controller(
        controller,
        spec,
        qdot0_eq,
        saturate,
        gamma=gamma,
        gains=gains,
        hysteresis=hysteresis,
        dwell=dwell,
    )
    name = getattr(ctrl, "name", type(ctrl).__name__)

    comp = _compiled(spec, bool(elastic))
    d = _standing_data(mujoco, comp)
    n = round(duration * spec.control_rate)
    rng = np.random.default_rng(int(seed))
    noise_seq = rng.normal(0.0, noise, n).tolist() if noise > 0 else []
    # the encoder's zero: the ankle angle at rest, body upright (see _settle)
    q_zero = float(d.qpos[comp.i_ankle] + (d.qpos[comp.i_spring] if elastic else 0.0))

    ctrl.reset(1.0 if impulse > 0 else -1.0)
    records, k_end, stop = _run_periods(
        mujoco,
        spec,
        comp,
        d,
        ctrl,
        force=impulse / spec.pulse_duration,
        n=n,
        n_delay=round(delay * spec.control_rate),
        noise_seq=noise_seq,
        q_zero=q_zero,
        elastic=bool(elastic),
        saturate=bool(saturate),
        on_progress=on_progress,
    )
    if on_progress is not None:
        on_progress(n, n)  # a fall ends the run early: it is over all the same
    diverged, fell_reason = _stop_reason(mujoco, spec, d, stop, duration)
    S = _assemble_series(records, k_end, spec.control_dt, q_zero)
    return _result(
        S,
        fell_reason=fell_reason,
        diverged=diverged,
        k_end=k_end,
        dt=spec.control_dt,
        controller=name,
        switches=int(ctrl.switches),
        impulse=impulse,
        equivalent_qdot0=qdot0_eq,
        elastic=bool(elastic),
        saturate=bool(saturate),
        noise=noise,
        delay=delay,
        duration=duration,
        seed=int(seed),
        record=record,
    )


def _check_run_args(
    impulse: Any, noise: Any, delay: Any, duration: Any, seed: Any
) -> tuple[float, float, float, float]:
    """The run's numbers checked: ``(impulse, noise, delay, duration)`` as floats."""
    impulse = check_finite("impulse", impulse)
    if impulse == 0.0:
        raise ValueError("impulse must be nonzero: its sign defines the phases of (14)")
    noise = _check_nonneg("noise", noise)
    delay = _check_nonneg("delay", delay)
    duration = check_finite("duration", duration)
    if duration <= 0:
        raise ValueError(f"duration must be > 0 s, got {duration:g}")
    if isinstance(seed, bool) or int(seed) != seed:
        raise ValueError(f"seed must be an integer, got {seed!r}")
    return impulse, noise, delay, duration


def _resolve_controller(
    controller: Controller | str,
    spec: RobotSpec,
    qdot0_eq: float,
    saturate: bool,
    **options: Any,
) -> Controller:
    """The controller object: built by name (``options`` not None pass through), else checked.

    ``options`` are ``gamma``, ``gains``, ``hysteresis`` and ``dwell``, which apply only to a
    controller given by name.
    """
    given = {k: v for k, v in options.items() if v is not None}
    if isinstance(controller, str):
        kw: dict[str, Any] = {
            "model": spec.model,
            "qdot0": qdot0_eq,
            "box": saturate,
            "start": 0.5 * spec.pulse_duration,
        }
        kw.update(given)
        return make_controller(controller, **kw)
    if given:
        raise ValueError(
            "gamma, gains, hysteresis and dwell apply only when the controller is given by name"
        )
    if not (
        callable(getattr(controller, "torque", None))
        and callable(getattr(controller, "reset", None))
    ):
        raise ValueError(
            "controller must be a name or have reset(direction) and "
            f"torque(t, q, qdot) methods, got {type(controller).__name__}"
        )
    return controller


def _standing_data(mujoco, comp):
    """Fresh ``MjData`` of the compiled model in its settled standing state, forwarded."""
    d = mujoco.MjData(comp.model)
    d.qpos[:] = comp.qpos0
    d.qvel[:] = comp.qvel0
    d.qacc_warmstart[:] = comp.warm0
    mujoco.mj_forward(comp.model, d)
    return d


def _torque_loop_constants(spec: RobotSpec, elastic: bool) -> tuple[float, float, float, float]:
    """``(kp, kd, K_p, D_p)`` of the elastic ankle's deflection loop (zeros when rigid: unused)."""
    if not elastic:
        return 0.0, 0.0, 0.0, 0.0
    loop = torque_loop_gains(spec)
    return loop.kp, loop.kd, spec.K_p, spec.D_p


def _run_periods(  # noqa: C901 - the control loop stays in one frame: it is the cost of a run
    mujoco,
    spec: RobotSpec,
    comp,
    d,
    ctrl: Controller,
    *,
    force: float,
    n: int,
    n_delay: int,
    noise_seq: list[float],
    q_zero: float,
    elastic: bool,
    saturate: bool,
    on_progress: Callable[[int, int], None] | None = None,
) -> tuple[tuple[list[float], ...], int, tuple | None]:
    """The control loop: ``n`` periods from the onset of the pulse, or up to a stop.

    Returns the per-period records ``(Q, QD, QM, QDM, TC, TM, TL, PM, COP, FA, PH)`` (filled up
    to ``k_end``), ``k_end`` and the stop: ``None`` if it ran to the end, ``("state", t, foot,
    q, pitch)`` when a fall criterion was met (or the state was non-finite), ``("torque", t,
    u)`` when the controller returned a non-finite torque. Everything the periods touch is a
    local variable, the loop being the cost of a run.
    """
    model = spec.model
    mm = comp.model
    dt = spec.control_dt
    n_pulse = spec.pulse_steps
    nsub = spec.substeps
    split = spec.integrator == "RK4"
    noisy = bool(noise_seq)
    lo, hi = model.u_min, model.u_max
    ia, isp = comp.i_ankle, comp.i_spring
    kp, kd, K_p, D_p = _torque_loop_constants(spec, elastic)
    foot_fall, body_fall = spec.foot_fall_angle, spec.body_fall_angle
    link_id = comp.link_id
    qpos, qvel, ctrl_arr, xfrc = d.qpos, d.qvel, d.ctrl, d.xfrc_applied
    step, forward, rk4 = mujoco.mj_step, mujoco.mj_forward, mujoco.mj_RungeKutta
    check_pos, check_vel, check_acc = mujoco.mj_checkPos, mujoco.mj_checkVel, mujoco.mj_checkAcc
    qfrc_c = d.qfrc_constraint
    h0 = spec.ankle_height  # the foot body's height at foot_z = 0

    # ring buffer of the measured (q, qdot); before the impact the robot is at rest
    ring_q = [0.0] * (n_delay + 1)
    ring_qd = [0.0] * (n_delay + 1)
    nr = n_delay + 1

    # per-period records in preallocated lists (cheaper to fill than numpy arrays item by
    # item); t, power_link and body_pitch follow from them after the run
    records = Q, QD, QM, QDM, TC, TM, TL, PM, COP, FA, PH = tuple([0.0] * n for _ in range(11))

    torque = ctrl.torque
    xfrc[link_id, 0] = force
    for k in range(n):
        t = k * dt
        if on_progress is not None and k % PROGRESS_PERIODS == 0:
            on_progress(k, n)
        if k == n_pulse:
            xfrc[link_id, 0] = 0.0
        # the state as Python floats: one copy each, and float arithmetic from here on
        qp = qpos.tolist()
        qv = qvel.tolist()
        if elastic:
            q = qp[ia] + qp[isp] - q_zero
            qd = qv[ia] + qv[isp]
        else:
            q = qp[ia] - q_zero
            qd = qv[ia]
        foot = qp[2]
        pitch = foot + q + q_zero
        if not (abs(foot) < foot_fall and abs(pitch) < body_fall):
            return records, k, ("state", t, foot, q, pitch)
        if n_delay:
            ring_q[k % nr], ring_qd[k % nr] = q, qd
            j = (k - n_delay) % nr  # the sample of k - n_delay; before the impact: at rest
            qm, qdm = ring_q[j], ring_qd[j]
        else:
            qm, qdm = q, qd
        if noisy:
            qdm = qdm + noise_seq[k]
        u = torque(t, qm, qdm)
        if not math.isfinite(u):  # MuJoCo would silently apply 0 instead
            return records, k, ("torque", t, u)
        if saturate:
            u = lo if u < lo else (hi if u > hi else u)
        if elastic:
            dl, dld = qp[isp], qv[isp]
            um = u + kp * (u / K_p - dl) - kd * dld
            ctrl_arr[0] = -um
            ul = K_p * dl + D_p * dld
            pm = um * qv[ia]
        else:
            ctrl_arr[0] = -u
            um = ul = u
            pm = u * qd
        if split:
            # mj_step of the RK4 integrator, split: the contact forces at t with this torque
            # (for the CoP), then the four-stage step, whose later stages overwrite them.
            # The checks of mj_step: on a NaN or huge position, velocity or acceleration
            # MuJoCo resets the state and warns (the warning voids the run below)
            check_pos(mm, d)
            check_vel(mm, d)
            forward(mm, d)
            check_acc(mm, d)
            # CoP: the contacts' wrench on the foot, read as the constraint forces on its
            # planar joints (foot_x: sum f_x, foot_z: sum f_z, foot_pitch: moment about the
            # ankle); the contact points are on the floor, h_a below the ankle. Equal to
            # summing mj_contactForce over the sole's contacts (tested), at a fraction of the
            # cost.
            COP[k] = _cop(qp[1], qfrc_c.tolist(), h0)
            rk4(mm, d, 4)
        else:
            # one-stage integrators: mj_step's contact forces are those of its forward pass
            # at t with this torque, and the step leaves them in place
            step(mm, d)
            COP[k] = _cop(qp[1], qfrc_c.tolist(), h0)
        if nsub > 1:
            step(mm, d, nsub - 1)
        Q[k] = q
        QD[k] = qd
        QM[k] = qm
        QDM[k] = qdm
        TC[k] = u
        TM[k] = um
        TL[k] = ul
        PM[k] = pm
        FA[k] = foot
        PH[k] = ctrl.phase
    return records, n, None


def _stop_reason(
    mujoco, spec: RobotSpec, d, stop: tuple | None, duration: float
) -> tuple[bool, str]:
    """``(diverged, fell_reason)`` from the loop's stop and the final state (``""``: no fall).

    A run that went to the end still diverged if its last state is non-finite, or if MuJoCo
    warned of a NaN or huge value (it then reset the state, voiding the rest of the run).
    """
    diverged = False
    fell_reason = ""
    if stop is not None and stop[0] == "torque":
        _, t, u = stop
        diverged = True
        fell_reason = f"the controller returned a non-finite torque {u!r} at t = {t:.4g} s"
    elif stop is not None:
        _, t, foot, q, pitch = stop
        foot_fall, body_fall = spec.foot_fall_angle, spec.body_fall_angle
        if not (math.isfinite(foot) and math.isfinite(q)):
            diverged = True
            fell_reason = f"simulation diverged (non-finite state) at t = {t:.4g} s"
        elif abs(foot) >= foot_fall:
            fell_reason = (
                f"fell: the foot rotated {foot:+.3g} rad off the floor "
                f"(limit {foot_fall:g}) at t = {t:.4g} s"
            )
        else:
            fell_reason = (
                f"fell: the body pitch reached {pitch:+.3g} rad "
                f"(limit {body_fall:g}) at t = {t:.4g} s"
            )
    if not fell_reason and not np.all(np.isfinite(d.qpos)):
        diverged = True  # in the last period
        fell_reason = f"simulation diverged (non-finite state) at t = {duration:.4g} s"
    W = mujoco.mjtWarning
    bad = [
        w
        for w in ("BADQPOS", "BADQVEL", "BADQACC")
        if d.warning[getattr(W, f"mjWARN_{w}")].number > 0
    ]
    if not diverged and bad:
        # MuJoCo reset the state: the rest of the run is void
        diverged = True
        fell_reason = (
            f"simulation diverged (MuJoCo found a NaN or huge value, "
            f"{', '.join(bad)}, and reset the state)"
        )
    return diverged, fell_reason


def _assemble_series(
    records: tuple[list[float], ...], k_end: int, dt: float, q_zero: float
) -> dict[str, np.ndarray]:
    """The recorded signals up to ``k_end`` as arrays, in the order of ``SERIES_NAMES``."""
    names = (
        "q",
        "qdot",
        "q_meas",
        "qdot_meas",
        "tau_cmd",
        "tau_motor",
        "tau_link",
        "power_motor",
        "cop",
        "foot_angle",
        "phase",
    )
    S = {k: np.array(v[:k_end], dtype=float) for k, v in zip(names, records, strict=True)}
    S["t"] = np.arange(k_end) * dt  # k * dt, as the controller saw it
    S["power_link"] = S["tau_link"] * S["qdot"]
    S["body_pitch"] = S["foot_angle"] + S["q"] + q_zero
    return {k: S[k] for k in SERIES_NAMES}


def _amax(a: np.ndarray) -> float:
    return float(np.max(np.abs(a))) if a.size else math.nan


def _result(
    S: dict[str, np.ndarray],
    *,
    fell_reason: str,
    diverged: bool,
    k_end: int,
    dt: float,
    record: bool,
    **run: Any,
) -> ValidationResult:
    """The run's :class:`ValidationResult` from its signals and how it ended.

    ``run`` carries the fields that describe the run (controller, impulse, ..., switches).
    """
    fell = bool(fell_reason)
    survived = not fell
    ts = _settling_time(S["t"], S["q"], S["qdot"]) if survived else math.inf
    if survived:
        reason = "settled" if math.isfinite(ts) else "ran to end"
    else:
        reason = fell_reason
    fall_time = k_end * dt if fell else math.nan
    cop = S["cop"][np.isfinite(S["cop"])]
    return ValidationResult(
        survived=survived,
        reason=reason,
        **run,
        peak_torque_motor=_amax(S["tau_motor"]),
        peak_torque_link=_amax(S["tau_link"]),
        peak_power_motor=_amax(S["power_motor"]),
        peak_power_link=_amax(S["power_link"]),
        max_cop=float(cop.max()) if cop.size else math.nan,
        min_cop=float(cop.min()) if cop.size else math.nan,
        settling_time=ts,
        foot_lift=_amax(S["foot_angle"]),
        max_deviation=_amax(S["q"]),
        fall_time=fall_time,
        diverged=diverged,
        series=Series(S) if record else None,
    )
