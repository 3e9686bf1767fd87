"""Studies of the paper's practical claims on the MuJoCo robot (real foot contact).

The studies are independent *jobs*: plain, picklable dicts in, JSON-safe dicts out, so that
:mod:`experiments.validation` can send them to any executor (serial, process pool, Dask) and
commit each answer to the run store. The kinds:

``xval``
    For impacts small enough that the foot stays flat, the MuJoCo ankle angle against the
    pendulum model's (:class:`fitting.ClosedLoop`, ``sin q`` plant, same gains).
``onset``
    The impact at which the foot starts to rotate, by bisection in MuJoCo, next to the
    pendulum's prediction: the impact at which ``x_cop`` reaches ``d1`` (or ``-d2``).
``recovery``
    The largest survivable impact per controller, by bisection, with and without torque
    saturation, rigid and elastic ankle (the pendulum side is
    :func:`fitting.recoverable_impact_table`).
``power``
    Peak power of (14) against the LQR at the same impact.
``mc``
    Monte Carlo over model error, velocity noise and delay.

Impacts are given as the pendulum's equivalent initial velocity ``qdot0`` [rad/s]; the
simulator receives the impulse ``PendulumModel.qdot0_to_impulse(qdot0)`` [N·s] at the CoM
height. Nothing in this module imports MuJoCo at import time: the report of a stored run is
built without it.
"""

from __future__ import annotations

import json
import math
import time
import traceback
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from fitting import ClosedLoop, Pulse, SwitchedGains
from ocp.model import PendulumModel

__all__ = [
    "bisect_impact",
    "controller_specs",
    "cross_validate",
    "foot_cop",
    "foot_onset",
    "ground_force",
    "monte_carlo",
    "monte_carlo_sample",
    "pendulum_impact",
    "pendulum_onset",
    "pendulum_slip",
    "power",
    "recovery",
    "run_job",
]
#: samples of the pendulum and MuJoCo angle kept per cross-validation case (for the figure)
_XVAL_SAMPLES = 501
#: the impact response proper: the deviation is also reported over this first part of a run
#: [s] (later, the slow phase 2 of (14) at high γ accumulates small differences)
_XVAL_WINDOW = 1.0


# ---------------------------------------------------------------------------------------------
# Controllers as plain data (they cross process boundaries)
# ---------------------------------------------------------------------------------------------
def controller_specs(
    model: PendulumModel,
    gains: dict[float, list[float]],
    gammas: Iterable[float],
    optimal_gammas: Iterable[float],
    delta: float = 0.0,
) -> list[dict]:
    """The controllers of a study: the LQR, (14) at each γ, u* replayed at each γ.

    Parameters
    ----------
    model : PendulumModel
        Nominal model (the LQR's design model).
    gains : dict
        ``{gamma: [K1, D1, K2, D2]}`` fitted gains (Table II).
    gammas, optimal_gammas : iterable of float
        γ of the regulators and of the open-loop replays.

    Returns
    -------
    list of dict
        ``{"name", "kind", "gamma", "gains"}`` with ``kind`` in {"lqr", "regulator",
        "optimal"} (``gains`` is None for "optimal").

    Raises
    ------
    ValueError
        If a γ has no fitted gains.
    """
    lqr = SwitchedGains.from_lqr(model, delta)
    out = [
        {
            "name": "LQR",
            "kind": "lqr",
            "gamma": 0.0,
            "gains": list(lqr.as_tuple()),
            "delta": float(delta),
        }
    ]
    for g in gammas:
        if g not in gains:
            raise ValueError(f"no fitted gains at gamma = {g:g} (have {sorted(gains)})")
        out.append(
            {
                "name": f"(14) γ={g:g}",
                "kind": "regulator",
                "gamma": float(g),
                "gains": [float(v) for v in gains[g]],
            }
        )
    for g in optimal_gammas:
        out.append(
            {"name": f"u* γ={g:g} (open loop)", "kind": "optimal", "gamma": float(g), "gains": None}
        )
    return out


_SOLVERS: dict[str, Any] = {}
#: u* per (model, method, box, gamma) and qdot0 in this process (warm starts, and a Monte Carlo
#: replays the same one)
_OPTIMA: dict[str, dict[float, Any]] = {}
#: the survivable-impact bisection starts at this share of the capture bound
_START_SHARE = 0.95


def _solver(model: dict, ocp: dict, box: bool):
    """One parametric NLP per (model, method, box) per process (building it is the cost)."""
    key = json.dumps([model, ocp, bool(box)], sort_keys=True)
    if key not in _SOLVERS:
        from ocp import Collocation, DirectSolver

        method = Collocation.from_settings(ocp)
        _SOLVERS[key] = DirectSolver(
            PendulumModel().with_params(**model),
            method,
            box=box,
            nonlinear=bool(ocp.get("nonlinear", False)),
        )
    return _SOLVERS[key]


def _make_controller(ctrl: dict, model: dict, ocp: dict, qdot0: float, saturate: bool):
    """A ``sim`` controller for one run, or ``(None, why)`` if it does not exist.

    u* is solved for this very impact (warm-started solvers are cached per process); with
    saturation it is the box-constrained optimum (11), which does not exist beyond the capture
    bound.
    """
    import sim

    if ctrl["kind"] == "lqr":  # designed on the nominal model (a Monte Carlo perturbs the robot)
        return sim.LQRController(
            PendulumModel().with_params(**model), delta=ctrl.get("delta", 0.0)
        ), ""
    if ctrl["kind"] == "regulator":
        return sim.RegulatorController(SwitchedGains(*ctrl["gains"])), ""
    res = _optimum(model, ocp, bool(saturate), float(ctrl["gamma"]), float(qdot0))
    if not res.ok:
        return None, f"no optimum u* at qdot0 = {qdot0:.4g}: {res.status.value}"
    return sim.OptimalReplay(res), ""


def _optimum(model: dict, ocp: dict, box: bool, gamma: float, qdot0: float):
    """u* at ``qdot0``, warm-started from the nearest impact solved in this process.

    The bisection solves a chain of nearby impacts; a warm start saves most of the
    iterations. Each answer still passes every quality gate of the solver (its status says
    so), warm or cold.
    """
    group = json.dumps([model, ocp, box, gamma], sort_keys=True)
    cache = _OPTIMA.setdefault(group, {})
    if qdot0 not in cache:
        near = [v for v, r in cache.items() if r.ok and v * qdot0 > 0]
        warm = cache[min(near, key=lambda v: abs(v - qdot0))] if near else None
        cache[qdot0] = _solver(model, ocp, box).solve(gamma, qdot0, warm_start=warm)
    return cache[qdot0]


def _spec(model: dict, robot: dict, **extra: float):
    import sim

    return sim.RobotSpec.from_model(PendulumModel().with_params(**model), **{**robot, **extra})


def _run(
    job: dict,
    ctrl: dict,
    qdot0: float,
    *,
    elastic: bool,
    saturate: bool,
    record: bool = False,
    noise: float = 0.0,
    delay: float = 0.0,
    seed: int = 0,
    model: dict | None = None,
    spec_extra: dict | None = None,
):
    """One MuJoCo run; returns ``(ValidationResult | None, message)``."""
    import sim

    nominal = PendulumModel().with_params(**job["model"])
    controller, why = _make_controller(ctrl, job["model"], job["ocp"], qdot0, saturate)
    if controller is None:
        return None, why
    spec = _spec(job["model"] if model is None else model, job["robot"], **(spec_extra or {}))
    res = sim.validate(
        controller,
        impulse=nominal.qdot0_to_impulse(qdot0),
        elastic=elastic,
        saturate=saturate,
        noise=noise,
        delay=delay,
        duration=job["duration"],
        spec=spec,
        seed=seed,
        record=record,
    )
    return res, res.reason


# ---------------------------------------------------------------------------------------------
# Bisection
# ---------------------------------------------------------------------------------------------
def bisect_impact(
    ok: Callable[[float], tuple[bool, str]], hi: float, *, tol: float, max_expansions: int = 6
) -> dict:
    """Largest ``v`` with ``ok(v)`` true, by bisection on ``[0, hi]``.

    The bracket's upper end grows by 1.5 until ``ok`` fails (at most ``max_expansions`` times).

    Parameters
    ----------
    ok : callable
        ``ok(v) -> (passed, reason)`` for an impact ``v > 0`` [rad/s].
    hi : float
        First upper end, > 0.
    tol : float
        Final bracket width [rad/s].

    Returns
    -------
    dict
        ``lo`` (largest impact that passed, 0.0 if none did), ``hi`` (smallest that failed,
        None if every tried impact passed), ``bracketed``, the reasons at both ends, and
        every evaluation in ``steps``.

    Notes
    -----
    Like :func:`fitting.largest_recoverable_impact`, this assumes the passing set is an
    interval ``[0, v_max)``.
    """
    if not (hi > 0 and math.isfinite(hi)):
        raise ValueError(f"hi must be a positive finite impact, got {hi!r}")
    if not (tol > 0 and math.isfinite(tol)):
        raise ValueError(f"tol must be > 0 rad/s, got {tol!r}")
    steps: list[dict] = []

    def test(v: float) -> bool:
        passed, reason = ok(v)
        steps.append({"qdot0": v, "passed": bool(passed), "reason": reason})
        return bool(passed)

    lo, lo_reason, hi_reason = 0.0, "no impact", ""
    grown = 0
    while test(hi):
        lo, lo_reason = hi, steps[-1]["reason"]
        if grown >= max_expansions:
            return {
                "lo": lo,
                "hi": None,
                "bracketed": False,
                "lo_reason": lo_reason,
                "hi_reason": "",
                "steps": steps,
            }
        hi *= 1.5
        grown += 1
    hi_reason = steps[-1]["reason"]
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if test(mid):
            lo, lo_reason = mid, steps[-1]["reason"]
        else:
            hi, hi_reason = mid, steps[-1]["reason"]
    return {
        "lo": lo,
        "hi": hi,
        "bracketed": True,
        "lo_reason": lo_reason,
        "hi_reason": hi_reason,
        "steps": steps,
    }


# ---------------------------------------------------------------------------------------------
# The studies (one job each)
# ---------------------------------------------------------------------------------------------
def _plant(job: dict, elastic: bool) -> tuple[PendulumModel, Any]:
    """The pendulum that the MuJoCo robot is while its foot is flat, and the robot's spec.

    On the rigid ankle the motor's reflected inertia (``rotor_inertia``, an armature on the
    ankle hinge) turns with the body about the fixed foot, so it adds to ``I_c``; on the
    elastic ankle it sits behind the spring and the link is the plain pendulum.
    """
    spec = _spec(job["model"], job["robot"])
    model = PendulumModel().with_params(**job["model"])
    if not elastic:
        model = model.with_params(I_c=model.I_c + spec.rotor_inertia)
    return model, spec


def pendulum_impact(
    model: PendulumModel,
    gains: SwitchedGains,
    qdot0: float,
    *,
    pulse_duration: float | None,
    horizon: float,
    saturate: bool = False,
    impulse_model: PendulumModel | None = None,
):
    """The ``sin q`` pendulum under (14) after the impact of equivalent velocity ``qdot0``.

    With ``pulse_duration`` the impact is the simulator's: a rectangular force at the CoM of
    impulse ``impulse_model.qdot0_to_impulse(qdot0)`` (default ``model``) lasting that long;
    without, it is the paper's initial velocity. Returns the :class:`fitting.ClosedLoopResult`.
    """
    loop = ClosedLoop(model, gains, nonlinear=True, saturate=saturate, horizon=horizon)
    if pulse_duration is None:
        return loop.simulate(qdot0)
    impulse = (impulse_model or model).qdot0_to_impulse(qdot0)
    return loop.simulate(0.0, pulse=Pulse(force=impulse / pulse_duration, duration=pulse_duration))


def _pulse_force(run) -> np.ndarray:
    """External force at each output sample of a :class:`fitting.ClosedLoopResult`."""
    t, p = run.t, run.pulse
    if p is None:
        return np.zeros_like(t)
    on = (t >= p.start) & (t < p.end)
    at_end = np.flatnonzero(t == p.end)
    if at_end.size:  # a segment boundary appears twice: the first sample still has the force
        on[at_end[0]] = True
    return np.where(on, p.force, 0.0)


def cross_validate(job: dict) -> dict:
    """MuJoCo against the pendulum for one controller, impact and ankle (job kind "xval").

    The pendulum is the ``sin q`` plant under the same gains, pushed by the same force pulse
    (:func:`pendulum_impact`; rigid ankle: ``I_c`` plus the rotor's inertia). Reported: the
    largest ``|q_mujoco - q_rest - q_pendulum|`` over the run (``q_rest`` the ankle angle at
    rest before the impact), the same relative to the pendulum's peak ``|q|``, the foot
    rotation and the CoP extremes.
    """
    ctrl, v, el = job["controller"], job["qdot0"], job["elastic"]
    res, why = _run(job, ctrl, v, elastic=el, saturate=False, record=True)
    out: dict[str, Any] = {
        "controller": ctrl["name"],
        "kind": ctrl["kind"],
        "gamma": ctrl["gamma"],
        "qdot0": v,
        "elastic": el,
    }
    if res is None:
        return {**out, "status": "failed", "message": why}
    s = res.series
    t, q = np.asarray(s["t"], float), np.asarray(s["q"], float)
    q = q - q[0]
    plant, spec = _plant(job, el)
    nominal = PendulumModel().with_params(**job["model"])
    pend = pendulum_impact(
        plant,
        SwitchedGains(*ctrl["gains"]),
        v,
        pulse_duration=spec.pulse_duration,
        horizon=job["duration"],
        impulse_model=nominal,
    )
    qp = pend.state_at(t)[:, 0]
    dev = np.abs(q - qp)
    peak = float(np.max(np.abs(qp)))
    early = t <= _XVAL_WINDOW
    m = pend.metrics
    grid = np.linspace(t[0], t[-1], _XVAL_SAMPLES)
    return {
        **out,
        "status": "ok",
        "message": res.reason,
        "equivalent_qdot0": float(res.equivalent_qdot0),
        "max_deviation": float(dev.max()),
        "relative_deviation": float(dev.max() / peak),
        "relative_deviation_early": float(dev[early].max() / peak),
        "foot_angle_rest": float(s["foot_angle"][0]),
        "t_max_deviation": float(t[int(np.argmax(dev))]),
        "peak_q_pendulum": peak,
        "peak_q_mujoco": float(np.max(np.abs(q))),
        "foot_lift": float(res.foot_lift),
        "survived": bool(res.survived),
        "mujoco_max_cop": float(res.max_cop),
        "mujoco_min_cop": float(res.min_cop),
        "pendulum_max_x_cop": m.max_x_cop,
        "pendulum_min_x_cop": m.min_x_cop,
        "curve_t": grid.tolist(),
        "curve_q_mujoco": np.interp(grid, t, q).tolist(),
        "curve_q_pendulum": np.interp(grid, t, qp).tolist(),
    }


def foot_cop(
    model: PendulumModel,
    x: np.ndarray,
    u: np.ndarray,
    *,
    force: Any = 0.0,
    foot_mass: float = 0.0,
    foot_com_x: float = 0.0,
    ankle_height: float = 0.0,
) -> np.ndarray:
    """Centre of pressure [m] under a flat, static foot, from the pendulum's motion.

    Moments about the ground point below the ankle, on the foot: the ground reaction at the
    CoP, the foot's weight at ``foot_com_x``, the ankle torque ``u`` and the joint force of the
    body at the ankle height ``h``. The joint force is the body's ``m`` times its CoM
    acceleration minus the external force ``F`` at the CoM, plus its weight, so

        x_cop = (u + m_f g x_f - h (m ẍ_c - F)) / (m_f g + m (g + z̈_c)),

    with ``x_c = l sin q``, ``z_c = l cos q`` (``sin q`` plant). With ``m_f = h = 0`` and the
    vertical acceleration neglected it is the paper's ``u / (m g)`` (eq. 2).

    Parameters
    ----------
    model : PendulumModel
    x : numpy.ndarray, shape (n, 2)
        ``(q, qdot)``.
    u : numpy.ndarray, shape (n,)
        Ankle torque [N·m].
    force : float or numpy.ndarray
        Horizontal external force at the CoM [N] (the impact pulse).
    foot_mass, foot_com_x, ankle_height : float
        Foot mass [kg], its CoM ahead of the ankle [m], ankle height over the sole [m].
    """
    q, qd = x[:, 0], x[:, 1]
    force = np.broadcast_to(np.asarray(force, dtype=float), q.shape)
    qdd = model.dynamics(np.vstack([q, qd]), u, force, nonlinear=True)[1]
    m, g, l = model.m, model.g, model.l
    xdd = l * (qdd * np.cos(q) - qd**2 * np.sin(q))
    zdd = -l * (qdd * np.sin(q) + qd**2 * np.cos(q))
    return (u + foot_mass * g * foot_com_x - ankle_height * (m * xdd - force)) / (
        foot_mass * g + m * (g + zdd)
    )


def ground_force(
    model: PendulumModel, x: np.ndarray, u: np.ndarray, *, force: Any = 0.0, foot_mass: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal and vertical ground reaction [N] on a flat, static foot.

    The foot carries the body's joint force ``(m ẍ_c - F, m (g + z̈_c))`` and its own weight;
    the foot slips once ``|G_x| > mu G_z``. Arguments as :func:`foot_cop`.
    """
    q, qd = x[:, 0], x[:, 1]
    force = np.broadcast_to(np.asarray(force, dtype=float), q.shape)
    qdd = model.dynamics(np.vstack([q, qd]), u, force, nonlinear=True)[1]
    m, g, l = model.m, model.g, model.l
    xdd = l * (qdd * np.cos(q) - qd**2 * np.sin(q))
    zdd = -l * (qdd * np.sin(q) + qd**2 * np.cos(q))
    return m * xdd - force, foot_mass * g + m * (g + zdd)


def pendulum_slip(
    model: PendulumModel,
    gains: SwitchedGains,
    direction: int,
    *,
    friction: float,
    foot_mass: float,
    pulse_duration: float,
    horizon: float,
    tol: float,
    impulse_model: PendulumModel | None = None,
) -> float:
    """Impact [rad/s] at which the ground's horizontal force under the flat foot exceeds
    friction (``|G_x| = mu G_z``, :func:`ground_force`) during the force pulse.

    A short pulse at the CoM is mostly carried by the ground: the ankle's horizontal force is
    about ``(1 - m l² / I) F``. Once it exceeds ``mu (m + m_f) g`` the foot slides and rocks,
    and its CoP swings to the edges whatever the controller.
    """

    def ok(v: float) -> tuple[bool, str]:
        run = pendulum_impact(
            model,
            gains,
            direction * v,
            pulse_duration=pulse_duration,
            horizon=horizon,
            impulse_model=impulse_model,
        )
        gx, gz = ground_force(model, run.x, run.u, force=_pulse_force(run), foot_mass=foot_mass)
        ratio = float(np.max(np.abs(gx) / gz))
        return ratio < friction, f"max |G_x| / G_z = {ratio:.4g}"

    lo_b, hi_b = model.capture_bounds()
    return bisect_impact(ok, hi_b if direction > 0 else -lo_b, tol=tol)["lo"]


def pendulum_onset(
    model: PendulumModel,
    gains: SwitchedGains,
    direction: int,
    *,
    horizon: float,
    tol: float,
    foot: dict | None = None,
    pulse_duration: float | None = None,
    impulse_model: PendulumModel | None = None,
) -> float:
    """Impact [rad/s] at which the pendulum's CoP reaches ``d1`` (``-d2`` backwards).

    Bisection on the ``sin q`` plant without saturation: beyond this impact the model says the
    foot would rotate about its toe (heel). Without ``foot`` the CoP is the paper's
    ``u / (m g)`` (eq. 2); with ``foot`` (keywords of :func:`foot_cop`) it includes the foot's
    weight, the ankle height and the vertical acceleration. ``pulse_duration`` and
    ``impulse_model`` make the impact a force pulse (:func:`pendulum_impact`).
    """

    def ok(v: float) -> tuple[bool, str]:
        run = pendulum_impact(
            model,
            gains,
            direction * v,
            pulse_duration=pulse_duration,
            horizon=horizon,
            impulse_model=impulse_model,
        )
        if foot is None:
            lo, hi = run.metrics.min_x_cop, run.metrics.max_x_cop
        else:
            cop = foot_cop(model, run.x, run.u, force=_pulse_force(run), **foot)
            lo, hi = float(cop.min()), float(cop.max())
        inside = hi < model.d1 if direction > 0 else lo > -model.d2
        return inside, f"x_cop in [{lo:.4g}, {hi:.4g}] m"

    lo_b, hi_b = model.capture_bounds()
    return bisect_impact(ok, hi_b if direction > 0 else -lo_b, tol=tol)["lo"]


def foot_onset(job: dict) -> dict:
    """Impact at which the MuJoCo foot starts to rotate, and the pendulum's predictions (job
    kind "onset").

    MuJoCo: the largest impact whose contact CoP stays ``cop_margin`` inside the sole's edge
    (beyond it the contact is on the edge and the foot pivots), by bisection without
    saturation; the foot rotation at both ends of the bracket is reported too. Pendulum: the
    paper's prediction (eq. 2, initial velocity); the CoP of the flat foot under the same
    force pulse with the foot's weight and the ankle height (:func:`foot_cop`); the impact at
    which the pulse makes the foot slip (:func:`pendulum_slip`); and the smaller of the last
    two, where the flat-foot model stops holding.
    """
    ctrl, d, el = job["controller"], job["direction"], job["elastic"]
    plant, spec = _plant(job, el)
    nominal = PendulumModel().with_params(**job["model"])
    edge = nominal.d1 if d > 0 else nominal.d2
    margin = job["cop_margin"]
    lifts: dict[float, float] = {}

    def ok(v: float) -> tuple[bool, str]:
        res, why = _run(job, ctrl, d * v, elastic=el, saturate=False)
        if res is None:
            return False, why
        lifts[v] = float(res.foot_lift)
        reach = res.max_cop if d > 0 else -res.min_cop
        return bool(reach < edge - margin), (
            f"CoP reached {reach:.4g} m of {edge:g}, foot rotation {res.foot_lift:.3g} rad"
        )

    lo_b, hi_b = nominal.capture_bounds()
    start = hi_b if d > 0 else -lo_b
    b = bisect_impact(ok, start, tol=job["tol"], max_expansions=job["max_expansions"])
    gains = SwitchedGains(*ctrl["gains"])
    paper = pendulum_onset(nominal, gains, d, horizon=job["duration"], tol=job["tol"])
    foot = {
        "foot_mass": spec.foot_mass,
        "foot_com_x": 0.5 * (nominal.d1 - nominal.d2),
        "ankle_height": spec.ankle_height,
    }
    refined = pendulum_onset(
        plant,
        gains,
        d,
        horizon=job["duration"],
        tol=job["tol"],
        foot=foot,
        pulse_duration=spec.pulse_duration,
        impulse_model=nominal,
    )
    slip = pendulum_slip(
        plant,
        gains,
        d,
        friction=spec.friction,
        foot_mass=spec.foot_mass,
        pulse_duration=spec.pulse_duration,
        horizon=job["duration"],
        tol=job["tol"],
        impulse_model=nominal,
    )
    return {
        "controller": ctrl["name"],
        "kind": ctrl["kind"],
        "gamma": ctrl["gamma"],
        "direction": d,
        "elastic": el,
        "cop_margin": margin,
        "friction": spec.friction,
        "mujoco": b["lo"],
        "mujoco_hi": b["hi"],
        "bracketed": b["bracketed"],
        "foot_lift_lo": lifts.get(b["lo"]),
        "foot_lift_hi": lifts.get(b["hi"]),
        "pendulum": paper,
        "pendulum_foot": refined,
        "pendulum_slip": slip,
        "pendulum_flat": min(refined, slip),
        "foot": foot,
        "steps": b["steps"],
        "status": "ok",
        "message": "",
    }


def recovery(job: dict) -> dict:
    """Largest survivable impact in MuJoCo for one controller and setting (job kind
    "recovery")."""
    ctrl, d = job["controller"], job["direction"]

    def ok(v: float) -> tuple[bool, str]:
        res, why = _run(job, ctrl, d * v, elastic=job["elastic"], saturate=job["saturate"])
        if res is None:
            return False, why
        return bool(res.survived), res.reason

    model = PendulumModel().with_params(**job["model"])
    lo_b, hi_b = model.capture_bounds()
    # the capture bound itself is recoverable only asymptotically (the box optimum there is
    # degenerate): start just inside it; the bracket grows if the robot survives more
    start = _START_SHARE * (hi_b if d > 0 else -lo_b)
    b = bisect_impact(ok, start, tol=job["tol"], max_expansions=job["max_expansions"])
    return {
        "controller": ctrl["name"],
        "kind": ctrl["kind"],
        "gamma": ctrl["gamma"],
        "direction": d,
        "elastic": job["elastic"],
        "saturate": job["saturate"],
        "impulse_lo": model.qdot0_to_impulse(b["lo"]),
        **b,
        "status": "ok",
        "message": "",
    }


def power(job: dict) -> dict:
    """Peak torque and power at one impact, MuJoCo and pendulum (job kind "power")."""
    ctrl, v = job["controller"], job["qdot0"]
    res, why = _run(job, ctrl, v, elastic=job["elastic"], saturate=False)
    out = {
        "controller": ctrl["name"],
        "kind": ctrl["kind"],
        "gamma": ctrl["gamma"],
        "qdot0": v,
        "elastic": job["elastic"],
    }
    if res is None:
        return {**out, "status": "failed", "message": why}
    plant, spec = _plant(job, job["elastic"])
    m = pendulum_impact(
        plant,
        SwitchedGains(*ctrl["gains"]),
        v,
        pulse_duration=spec.pulse_duration,
        horizon=job["duration"],
        impulse_model=PendulumModel().with_params(**job["model"]),
    ).metrics
    return {
        **out,
        "status": "ok",
        "message": res.reason,
        "survived": bool(res.survived),
        "peak_power_motor": float(res.peak_power_motor),
        "peak_power_link": float(res.peak_power_link),
        "peak_torque_motor": float(res.peak_torque_motor),
        "peak_torque_link": float(res.peak_torque_link),
        "foot_lift": float(res.foot_lift),
        "pendulum_peak_power": m.peak_power,
        "pendulum_peak_torque": m.peak_torque,
        "pendulum_tipped": m.tipped,
    }


def monte_carlo_sample(mc: dict, model: dict, index: int) -> dict:
    """The perturbation of sample ``index``, drawn from ``default_rng([seed, index])``.

    Returns
    -------
    dict
        ``model`` (perturbed pendulum parameters), ``friction``, ``K_p``, ``delay`` [s],
        ``noise`` [rad/s] and the noise ``seed``.
    """
    rng = np.random.default_rng([int(mc["seed"]), int(index)])
    nominal = PendulumModel().with_params(**model)

    def scale(rel: float) -> float:
        return float(1.0 + rng.uniform(-rel, rel))

    params = nominal.params()
    params["m"] *= scale(mc["mass"])
    params["l"] *= scale(mc["com_height"])
    params["I_c"] *= scale(mc["inertia"])
    params["K_p"] *= scale(mc["spring"])
    lo, hi = mc["friction"]
    return {
        "index": int(index),
        "model": params,
        "friction": float(rng.uniform(lo, hi)),
        "K_p": params["K_p"],
        "delay": float(rng.uniform(0.0, mc["delay"])),
        "noise": float(mc["noise"]),
        "seed": int(rng.integers(2**31 - 1)),
    }


def monte_carlo(job: dict) -> list[tuple[str, dict]]:
    """Samples ``job["indices"]`` of the Monte Carlo, every controller (job kind "mc")."""
    mc = job["mc"]
    out = []
    for i in job["indices"]:
        p = monte_carlo_sample(mc, job["model"], i)
        runs = []
        for ctrl in job["controllers"]:
            try:
                res, why = _run(
                    job,
                    ctrl,
                    mc["qdot0"],
                    elastic=mc["elastic"],
                    saturate=mc["saturate"],
                    noise=p["noise"],
                    delay=p["delay"],
                    seed=p["seed"],
                    model=p["model"],
                    spec_extra={"friction": p["friction"]},
                )
            except Exception as exc:  # a perturbed robot the simulator rejects: data, not a crash
                res, why = None, f"{type(exc).__name__}: {exc}"
            if res is None:
                runs.append(
                    {
                        "controller": ctrl["name"],
                        "status": "failed",
                        "message": why,
                        "survived": False,
                    }
                )
                continue
            runs.append(
                {
                    "controller": ctrl["name"],
                    "status": "ok",
                    "message": res.reason,
                    "survived": bool(res.survived),
                    "peak_power_motor": float(res.peak_power_motor),
                    "peak_power_link": float(res.peak_power_link),
                    "peak_torque_link": float(res.peak_torque_link),
                    "foot_lift": float(res.foot_lift),
                    "settling_time": float(res.settling_time),
                }
            )
        out.append((f"mc/sample_{i:06d}", {**p, "runs": runs}))
    return out


_KINDS: dict[str, Callable[[dict], dict]] = {
    "xval": cross_validate,
    "onset": foot_onset,
    "recovery": recovery,
    "power": power,
}


def run_job(job: dict) -> list[tuple[str, dict]]:
    """Worker entry point: run one job and return ``[(key, payload), ...]`` to commit.

    An exception inside a job is recorded as that job's answer (status "error"), not raised:
    one broken case must not lose the rest of the study.
    """
    t0 = time.perf_counter()
    try:
        if job["kind"] == "mc":
            out = monte_carlo(job)
        else:
            out = [(job["key"], _KINDS[job["kind"]](job))]
    except Exception as exc:
        if job["kind"] == "mc":
            return [
                (
                    f"mc/sample_{i:06d}",
                    {
                        "index": i,
                        "status": "error",
                        "message": f"{type(exc).__name__}: {exc}",
                        "runs": [],
                    },
                )
                for i in job["indices"]
            ]
        return [
            (
                job["key"],
                {
                    "status": "error",
                    "message": f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}",
                },
            )
        ]
    dt = time.perf_counter() - t0
    for _, payload in out:
        payload["seconds"] = dt / len(out)
    return out


# ---------------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------------
def _pose(spec, elastic: bool, qpos0: np.ndarray, q: float, foot: float) -> np.ndarray:
    """Joint positions of a recorded instant: the foot pitch and ankle angle as recorded, the
    foot lowered until its lowest sole corner touches the floor (the recorded signals do not
    hold the foot's slide, so it is drawn at its rest x)."""
    m = spec.model
    qpos = np.array(qpos0, dtype=float)
    qpos[2] = foot
    # sole corners (toe d1, heel -d2) at the sole's bottom, -ankle_height below the ankle
    h = spec.ankle_height
    corners_z = [x * math.sin(-foot) - h * math.cos(foot) for x in (m.d1, -m.d2)]
    qpos[1] = -min(corners_z) - h  # foot_z is the ankle's height change from its rest
    if elastic:
        qpos[3], qpos[4] = q, 0.0  # motor and spring: the ankle angle is their sum
    else:
        qpos[3] = q
    return qpos


def render_frames(
    series, spec, elastic: bool, times: Iterable[float], *, width: int = 320, height: int = 320
) -> list[np.ndarray]:
    """RGB frames of a recorded run at ``times`` [s] (offscreen, ``mujoco.Renderer``).

    Raises
    ------
    RuntimeError
        If no OpenGL context can be made (no display, no EGL or OSMesa): rendering is optional.
    """
    import mujoco

    from sim import compile_model
    from sim._mjcf import _compiled

    mm = compile_model(spec, elastic)
    qpos0 = _compiled(spec, elastic).qpos0
    d = mujoco.MjData(mm)
    try:
        renderer = mujoco.Renderer(mm, height, width)
    except Exception as exc:  # the GL backends raise various types
        raise RuntimeError(
            f"no OpenGL context for offscreen rendering ({type(exc).__name__}: "
            f"{exc}); set MUJOCO_GL=egl or osmesa"
        ) from None
    cam = mujoco.MjvCamera()
    cam.lookat[:] = (0.0, 0.0, 0.3)
    cam.distance, cam.azimuth, cam.elevation = 1.4, 90.0, -5.0
    t = np.asarray(series["t"])
    frames = []
    try:
        for ti in times:
            k = int(np.clip(np.searchsorted(t, ti), 0, t.size - 1))
            d.qpos[:] = _pose(
                spec, elastic, qpos0, float(series["q"][k]), float(series["foot_angle"][k])
            )
            mujoco.mj_forward(mm, d)
            renderer.update_scene(d, camera=cam)
            frames.append(renderer.render().copy())
    finally:
        renderer.close()
    return frames
