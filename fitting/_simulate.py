"""Closed-loop simulation of the pendulum under the switched regulator (14) or the LQR (6).

The switch of (14) is an *event*: the integration stops where the measured velocity crosses zero
and restarts in the other phase, so the switching instant is located to the integrator's
tolerance instead of to a step size. Everything that makes the right-hand side jump — a noise
sample, an edge of the force pulse, the end of a delay step — is a segment boundary.
"""

from __future__ import annotations

import bisect
import enum
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from fitting._exact import integrate_segment
from fitting._gains import SwitchedGains
from fitting._regulator import SwitchingRule
from ocp.model import PendulumModel, check_delta, check_finite
from ocp.result import OCPResult

__all__ = [
    "ClosedLoop",
    "ClosedLoopResult",
    "Pulse",
    "SimStatus",
    "SimulationMetrics",
    "simulate",
]

#: relative tolerance on x_cop at the foot edges (a saturated torque sits *on* the edge)
_COP_TOL = 1e-9
#: a run without noise or force ahead ends when |q| + |qdot|/omega drops below this fraction of
#: the impact's size ...
_FLOOR = 1e-12
#: ... or below this multiple of the integrator's atol, whichever is larger: there the local
#: error is >= 1 % of the state and the sign of qdot (the phase of (14)) is rounding noise
_ATOL_FLOOR = 100.0
#: a refused switch within this multiple of the floor is at the origin: settling, not sliding
_ORIGIN = 10.0
#: how a segment is integrated (see ClosedLoop.method)
_METHODS = ("DOP853", "exact")


class SimStatus(enum.Enum):
    """How a closed-loop simulation ended."""

    #: reached the horizon
    COMPLETED = "completed"
    #: stopped early because the robot falls: ``|q| >= q_fall``, or, for the linear plant with
    #: torque saturation and no external force, the divergent component ``q + qdot/omega`` left
    #: the capture interval ``[-d2/l, d1/l]`` (from there no admissible torque brings it back)
    FELL = "fell"
    #: more than ``max_switches`` switches (chattering guard)
    MAX_SWITCHES = "max_switches"
    #: stopped at a switch away from the origin where the vector fields of both phases point
    #: onto the switching surface (a sliding mode: infinitely fast switching, which an
    #: event-based integration cannot continue)
    SLIDING = "sliding"
    #: the integrator failed
    FAILED = "failed"


@dataclass(frozen=True)
class Pulse:
    """Rectangular external force pulse at the CoM height (``F_ext`` of eq. 1).

    Parameters
    ----------
    force : float
        Magnitude [N]; positive pushes the pendulum forward (``q`` increasing).
    duration : float
        Length of the pulse [s], > 0.
    start : float
        Onset [s], >= 0.
    """

    force: float
    duration: float
    start: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "force", check_finite("force", self.force))
        d = check_finite("duration", self.duration)
        if d <= 0:
            raise ValueError(f"duration must be > 0 s, got {d}")
        object.__setattr__(self, "duration", d)
        s = check_finite("start", self.start)
        if s < 0:
            raise ValueError(f"start must be >= 0 s, got {s}")
        object.__setattr__(self, "start", s)

    @property
    def end(self) -> float:
        return self.start + self.duration

    @property
    def impulse(self) -> float:
        """``force * duration`` [N·s]; :meth:`PendulumModel.impulse_to_qdot0` converts it."""
        return self.force * self.duration


@dataclass(frozen=True)
class SimulationMetrics:
    """Scalars of one closed-loop run.

    Attributes
    ----------
    peak_torque : float
        ``max |u|`` [N·m] (applied torque, after saturation).
    peak_power : float
        ``max |qdot u|`` [W].
    settling_time : float
        Time after which ``|q|`` and ``|qdot|`` both stay within 2 % of their own peaks [s],
        linearly interpolated between output samples; ``inf`` if that has not happened by the
        end of the run.
    max_x_com : float
        ``max |x_com|`` [m], ``l q`` (``l sin q`` for the nonlinear plant).
    max_x_cop, min_x_cop : float
        Extremes of ``x_cop = u / (m g)`` [m].
    cost : float
        J2 (eq. 8) accumulated in closed loop (the running cost integrated as an extra state)
        plus ``cost_tail``; ``inf`` if the robot fell.
    cost_tail : float
        ``x(T)ᵀ P x(T)`` with the Riccati matrix of J1: a lower bound of the cost still to come
        after the horizon (J2 >= J1 and the LQR minimises J1). Negligible once settled.
    gap : float
        ``cost - J2*`` against the reference optimum passed to ``simulate`` (NaN without one).
        The optimum is a lower bound, so ``gap >= 0`` up to the accuracy of both numbers.
    cop_left_support : bool
        ``x_cop`` left ``[-d2, d1]`` at an output sample (only possible without saturation):
        the foot would rotate about its edge.
    fell : bool
        The run stopped with status ``FELL``.
    settled : bool
        ``settling_time`` is finite.
    n_switches : int
        Number of phase switches of (14).
    """

    peak_torque: float
    peak_power: float
    settling_time: float
    max_x_com: float
    max_x_cop: float
    min_x_cop: float
    cost: float
    cost_tail: float
    gap: float
    cop_left_support: bool
    fell: bool
    settled: bool
    n_switches: int

    @property
    def tipped(self) -> bool:
        """The robot tips over: ``x_cop`` left the foot, or it fell (see :class:`SimStatus`)."""
        return self.cop_left_support or self.fell

    @property
    def recovered(self) -> bool:
        """Balance recovered: did not tip and settled within the horizon."""
        return (not self.tipped) and self.settled


class _History:
    """Dense state history of the run, ``(q0, 0)`` before ``t = 0`` (at rest before the impact)."""

    def __init__(self, q0: float) -> None:
        self.q0 = q0
        self.starts: list[float] = []
        self.ends: list[float] = []
        self.sols: list = []

    def add(self, t0: float, t1: float, sol) -> None:
        if t1 > t0:
            self.starts.append(t0)
            self.ends.append(t1)
            self.sols.append(sol)

    def __call__(self, t: float) -> tuple[float, float]:
        if t < 0.0 or not self.starts:
            return self.q0, 0.0
        i = max(0, bisect.bisect_right(self.starts, t) - 1)
        y = self.sols[i](min(t, self.ends[i]))
        return float(y[0]), float(y[1])

    def many(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.empty((t.size, 2))
        out[:, 0], out[:, 1] = self.q0, 0.0
        if not self.starts:
            return out
        pos = t >= 0.0
        idx = np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.starts) - 1)
        for i in np.unique(idx[pos]):
            sel = pos & (idx == i)
            out[sel] = self.sols[i](np.minimum(t[sel], self.ends[i]))[:2].T
        return out


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """One closed-loop run.

    Attributes
    ----------
    t : numpy.ndarray, shape (n,)
        Output times [s]: a uniform grid at ``output_rate`` plus every segment boundary, where the
        time appears twice (values just before and just after a switch or a noise sample).
    x : numpy.ndarray, shape (n, 2)
        ``(q [rad], qdot [rad/s])``.
    u : numpy.ndarray, shape (n,)
        Applied ankle torque [N·m].
    phase : numpy.ndarray of int8, shape (n,)
        Phase of (14) in force (1 or 2).
    qdot_measured : numpy.ndarray, shape (n,)
        Velocity seen by the controller (delayed, plus noise) [rad/s].
    t_switch : numpy.ndarray
        Switching instants [s].
    metrics : SimulationMetrics
    status : SimStatus
    message : str
    gains : SwitchedGains
    qdot0, q0 : float
        Initial state [rad/s], [rad].
    pulse : Pulse or None
    seed : int or None
        Seed of the velocity noise (None without noise).
    rule : SwitchingRule
        Hysteresis and dwell of the switching.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    phase: np.ndarray
    qdot_measured: np.ndarray
    t_switch: np.ndarray
    metrics: SimulationMetrics
    status: SimStatus
    message: str
    gains: SwitchedGains
    qdot0: float
    q0: float
    pulse: Pulse | None
    seed: int | None
    _history: _History = field(repr=False)
    rule: SwitchingRule = field(default_factory=SwitchingRule)

    def state_at(self, t: np.ndarray | float) -> np.ndarray:
        """State ``(q, qdot)`` at any times within the run (dense output), shape ``(n, 2)``."""
        return self._history.many(np.atleast_1d(np.asarray(t, dtype=float)))

    def summary(self) -> dict:
        """Plain scalars (a missing number is NaN, never settled is inf); for strict JSON pass
        it through :func:`ocp.to_jsonable`."""

        def num(v: float) -> float:
            return float(v)

        m = self.metrics
        return {
            "status": self.status.value,
            "message": self.message,
            "gains": dict(zip(("K1", "D1", "K2", "D2"), self.gains.as_tuple(), strict=True)),
            "qdot0": self.qdot0,
            "q0": self.q0,
            "pulse": None
            if self.pulse is None
            else {
                "force": self.pulse.force,
                "duration": self.pulse.duration,
                "start": self.pulse.start,
            },
            "seed": self.seed,
            "peak_torque": num(m.peak_torque),
            "peak_power": num(m.peak_power),
            "settling_time": num(m.settling_time),
            "max_x_com": num(m.max_x_com),
            "max_x_cop": num(m.max_x_cop),
            "min_x_cop": num(m.min_x_cop),
            "cost": num(m.cost),
            "cost_tail": num(m.cost_tail),
            "gap": num(m.gap),
            "cop_left_support": m.cop_left_support,
            "fell": m.fell,
            "settled": m.settled,
            "tipped": m.tipped,
            "recovered": m.recovered,
            "n_switches": m.n_switches,
            "hysteresis": self.rule.hysteresis,
            "dwell": self.rule.dwell,
            "t_switch": [float(v) for v in self.t_switch[:100]],
        }


def _settling_time(t: np.ndarray, q: np.ndarray, qd: np.ndarray, band: float = 0.02) -> float:
    """Last time ``|q|`` or ``|qdot|`` is outside ``band`` times its own peak (interpolated)."""
    aq, aqd = np.abs(q), np.abs(qd)
    thr_q, thr_qd = band * aq.max(), band * aqd.max()
    ratio = np.maximum(
        aq / thr_q if thr_q > 0 else 0.0 * aq, aqd / thr_qd if thr_qd > 0 else 0.0 * aqd
    )
    out = ratio > 1.0
    if not out.any():
        return 0.0
    i = int(np.flatnonzero(out)[-1])
    if i == t.size - 1:
        return math.inf
    e0, e1 = ratio[i] - 1.0, ratio[i + 1] - 1.0
    dt = t[i + 1] - t[i]
    return float(t[i] + (dt * e0 / (e0 - e1) if dt > 0 and e0 != e1 else 0.0))


def _impact_sign(qdot0: float, pulse: Pulse | None) -> float:
    """``s`` of (14): the sign of ``qdot0``, else of the pulse force."""
    if qdot0 != 0.0:
        return math.copysign(1.0, qdot0)
    if pulse is not None and pulse.force != 0.0:
        return math.copysign(1.0, pulse.force)
    raise ValueError(
        "no impact: give qdot0 != 0 or a Pulse with force != 0 (the sign of the impact "
        "defines the phases of (14))"
    )


@dataclass(frozen=True)
class _Segment:
    """A time interval on which the right-hand side is smooth, and what holds on it."""

    t0: float
    t_end: float
    force: float
    n_val: float
    #: the delayed measurement still shows the robot at rest (no switch event yet)
    pre_impact: bool
    meas: Callable
    #: no noise and no force from here on: the state can only decay
    quiet: bool
    #: the capture interval decides falling (linear plant, saturated torque, no force)
    capture: bool
    #: within the dwell of the last switch: no switch on this segment
    dwelling: bool = False


@dataclass
class _Run:
    """Mutable state of one simulation."""

    t: float
    z: np.ndarray
    hist: _History
    sgn: float
    pulse: Pulse | None
    noise_seq: np.ndarray | None
    floor: float
    eps: float
    mode: int | None = None
    toggled: int | None = None
    step: float = 0.0
    t_sw: list[float] = field(default_factory=list)
    chunks: list[tuple[np.ndarray, ...]] = field(default_factory=list)
    status: SimStatus = SimStatus.COMPLETED
    message: str = "reached the horizon"
    done: bool = False

    def stop(self, status: SimStatus, message: str) -> None:
        self.status, self.message, self.done = status, message, True

    @property
    def t_last(self) -> float:
        """The last switch [s], ``-inf`` before the first."""
        return self.t_sw[-1] if self.t_sw else -math.inf

    def count_switch(self, t: float, max_switches: int) -> None:
        self.t_sw.append(t)
        if len(self.t_sw) > max_switches:
            self.stop(
                SimStatus.MAX_SWITCHES,
                f"more than max_switches = {max_switches} switches by t = {t:.4g} s",
            )


@dataclass(frozen=True)
class ClosedLoop:
    """The plant under the switched law (14), configured once and run for many impacts.

    Parameters
    ----------
    model : PendulumModel
        Plant (Table I by default in the model).
    gains : SwitchedGains
        ``K1, D1, K2, D2``; :meth:`SwitchedGains.from_lqr` gives the LQR (``gamma = 0``).
    nonlinear : bool
        ``sin q`` gravity (eq. 1) instead of the linearisation (3).
    saturate : bool
        Clip the torque to ``[u_min, u_max] = [-mg d2, mg d1]`` (eq. 11).
    noise : float
        Standard deviation of the velocity-measurement noise [rad/s]; the noise is a zero-order
        hold sequence at ``noise_rate``, drawn from ``numpy.random.default_rng(seed)``.
    noise_rate : float
        Sample rate of the noise [Hz].
    delay : float
        Feedback delay [s]: the torque at ``t`` uses the state measured at ``t - delay`` (the
        robot was at rest before the impact), integrated by the method of steps.
    horizon : float
        Length of the run [s].
    gamma, delta : float
        Weights of J2 (eq. 8) for the closed-loop cost.
    q_fall : float
        Angle at which the robot is taken to have fallen [rad].
    output_rate : float
        Rate of the uniform output grid [Hz].
    rtol, atol : float
        Integrator tolerances (DOP853). Without noise or force the run is over ("settled") once
        ``|q| + |qdot|/omega`` falls below ``100 atol`` (or ``1e-12`` of the impact, if larger):
        below that the phase of (14) is rounding noise. The cost after it is ``cost_tail``.
    max_switches : int
        Chattering guard.
    check_stability : bool
        Refuse gains whose phases are not Hurwitz for the linear plant.
    capture_exit : bool
        For the linear plant with saturation, stop as ``FELL`` as soon as ``q + qdot/omega``
        leaves the capture interval (from there no admissible torque brings it back). With
        False the run goes on until ``|q| >= q_fall``, which checks that shortcut.
    hysteresis : float
        Switch from phase 1 only when ``s y`` falls to ``-hysteresis`` and from phase 2 only
        when it rises above ``+hysteresis`` [rad/s] (see :class:`SwitchingRule`).
    dwell : float
        No switch within ``dwell`` of the previous one [s]; a switch due during the dwell
        happens when it ends, if the measurement still calls for it.
    method : {"DOP853", "exact"}
        How each segment is integrated. ``"DOP853"``: :func:`scipy.integrate.solve_ivp` at
        ``rtol``/``atol``. ``"exact"`` (linearised plant without delay only): the closed-form
        flow of the affine loop on each segment and saturated piece, its events located by
        Brent's method to rounding and J2 by Gauss-Legendre (see :mod:`fitting._exact`); many
        times faster, equal to DOP853 within its tolerance. ``atol`` still sets the settling
        floor.

    Raises
    ------
    ValueError
        For an invalid option, or non-stabilising gains (if ``check_stability``).

    Examples
    --------
    >>> from ocp.model import PendulumModel
    >>> model = PendulumModel()
    >>> loop = ClosedLoop(model, SwitchedGains.from_lqr(model))
    >>> run = loop.simulate(qdot0=0.5)
    >>> round(run.metrics.peak_torque, 3), run.metrics.tipped
    (12.548, False)
    """

    model: PendulumModel
    gains: SwitchedGains
    nonlinear: bool = False
    saturate: bool = False
    noise: float = 0.0
    noise_rate: float = 1000.0
    delay: float = 0.0
    horizon: float = 20.0
    gamma: float = 0.0
    delta: float = 0.0
    q_fall: float = 0.5
    output_rate: float = 1000.0
    rtol: float = 1e-10
    atol: float = 1e-12
    max_switches: int = 10_000
    check_stability: bool = True
    capture_exit: bool = True
    hysteresis: float = 0.0
    dwell: float = 0.0
    method: str = "DOP853"
    #: the switching rule, shared with :class:`fitting.Regulator`
    rule: SwitchingRule = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "rule", SwitchingRule(self.hysteresis, self.dwell))
        object.__setattr__(self, "hysteresis", self.rule.hysteresis)
        object.__setattr__(self, "dwell", self.rule.dwell)
        if not isinstance(self.model, PendulumModel):
            raise ValueError(f"model must be a PendulumModel, got {type(self.model).__name__}")
        if not isinstance(self.gains, SwitchedGains):
            raise ValueError(f"gains must be a SwitchedGains, got {type(self.gains).__name__}")
        if self.check_stability:
            self.gains.check_stabilising(self.model)
        for name, lo, strict in (
            ("noise", 0.0, False),
            ("noise_rate", 0.0, True),
            ("delay", 0.0, False),
            ("horizon", 0.0, True),
            ("gamma", 0.0, False),
            ("q_fall", 0.0, True),
            ("output_rate", 0.0, True),
            ("rtol", 0.0, True),
            ("atol", 0.0, True),
        ):
            v = check_finite(name, getattr(self, name))
            if v < lo or (strict and v == lo):
                raise ValueError(f"{name} must be {'>' if strict else '>='} {lo:g}, got {v:g}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "delta", check_delta(self.delta))
        if int(self.max_switches) != self.max_switches or self.max_switches < 1:
            raise ValueError(f"max_switches must be a positive integer, got {self.max_switches!r}")
        if self.method not in _METHODS:
            raise ValueError(f"method must be one of {list(_METHODS)}, got {self.method!r}")
        if self.method == "exact" and (self.nonlinear or self.delay > 0):
            raise ValueError(
                "method 'exact' needs the linearised plant without delay (nonlinear=False, "
                f"delay=0), got nonlinear={self.nonlinear}, delay={self.delay:g}"
            )

    # -- one run ----------------------------------------------------------------------------
    def simulate(
        self,
        qdot0: float = 0.0,
        *,
        q0: float = 0.0,
        pulse: Pulse | None = None,
        seed: int | np.random.Generator | None = 0,
        reference: OCPResult | None = None,
    ) -> ClosedLoopResult:
        """Run the loop from ``(q0, qdot0)`` and/or under a force pulse.

        Parameters
        ----------
        qdot0 : float
            Initial velocity, the impact of an impulsive push [rad/s].
        q0 : float
            Initial angle [rad].
        pulse : Pulse, optional
            External force pulse (the impact as a force of finite duration).
        seed : int or numpy.random.Generator, optional
            Seed of the measurement noise (used only if ``noise > 0``).
        reference : OCPResult, optional
            Optimal solution of the same J2 problem (same ``gamma``, ``delta``, ``qdot0``; with
            ``box=True`` only if ``saturate``); gives ``metrics.gap``.

        Returns
        -------
        ClosedLoopResult

        Raises
        ------
        ValueError
            If there is no impact (``qdot0 = 0`` and no pulse: the phases of (14) are defined by
            its direction), or the reference does not match the run.

        Notes
        -----
        The phase of (14) is decided on the *measured* velocity ``y = qdot(t - delay) + n(t)``:
        phase 1 while ``s y > 0``, phase 2 while ``s y <= 0``, with ``s`` the sign of ``qdot0``
        (of the pulse force if ``qdot0 = 0``); with a hysteresis or a dwell, by the rule of
        :class:`SwitchingRule` (the one :class:`fitting.Regulator` runs). With noise, the
        switching surface moves at every noise sample, which is how the fast switching near
        ``qdot = 0`` shows up.

        Without noise and once no force is to come, the run ends as *settled* when
        ``|q| + |qdot|/omega`` falls below ``max(1e-12 * impact, 100 * atol)``: below a small
        multiple of the integrator's absolute tolerance the sign of ``qdot``, and so the phase,
        is rounding noise. A switch at which the new phase's vector field points back onto the
        surface ``y = 0`` is settling if the state is at that floor, and otherwise a sliding
        mode (status ``SLIDING``); no segment of zero length is integrated.
        """
        qdot0 = check_finite("qdot0", qdot0)
        q0 = check_finite("q0", q0)
        if pulse is not None and not isinstance(pulse, Pulse):
            raise ValueError(f"pulse must be a Pulse or None, got {type(pulse).__name__}")
        sgn = _impact_sign(qdot0, pulse)
        ref_cost = self._check_reference(reference, qdot0, q0, pulse)
        run = _Run(
            t=0.0,
            z=np.array([q0, qdot0, 0.0]),
            hist=_History(q0),
            sgn=sgn,
            pulse=pulse,
            noise_seq=self._noise_sequence(seed),
            floor=self._floor(qdot0, q0, pulse),
            eps=1e-12 * max(1.0, self.horizon),
        )
        while run.t < self.horizon - run.eps and not run.done:
            self._step(run)
        return self._result(run, qdot0, q0, pulse, seed, ref_cost)

    # -- the pieces of a run -----------------------------------------------------------------
    def _noise_sequence(self, seed) -> np.ndarray | None:
        if self.noise == 0:
            return None
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        return rng.normal(0.0, self.noise, math.ceil(self.horizon * self.noise_rate) + 2)

    def _floor(self, qdot0: float, q0: float, pulse: Pulse | None) -> float:
        """Size of ``|q| + |qdot|/omega`` below which a quiet run is settled."""
        m = self.model
        scale = max(
            abs(q0),
            abs(qdot0) / m.omega,
            0.0 if pulse is None else abs(m.impulse_to_qdot0(pulse.impulse)) / m.omega,
        )
        return max(_FLOOR * scale, _ATOL_FLOOR * self.atol)

    def _plan(self, run: _Run) -> _Segment:
        """The next segment ``[t, t_end]``, on which the right-hand side is smooth."""
        t, eps, pulse = run.t, run.eps, run.pulse
        t_end, force, n_val = self.horizon, 0.0, 0.0
        if pulse is not None:
            if pulse.start <= t + eps < pulse.end:
                force = pulse.force
            for edge in (pulse.start, pulse.end):
                if edge > t + eps:
                    t_end = min(t_end, edge)
        if run.noise_seq is not None:
            k = math.floor(t * self.noise_rate + 1e-9)
            n_val = float(run.noise_seq[k])
            t_end = min(t_end, (k + 1) / self.noise_rate)
        if self.delay > 0:
            t_end = min(t_end, t + self.delay)  # method of steps: x(t - delay) is known
        dwelling = self.rule.dwelling(t, run.t_last)
        if dwelling:
            t_end = min(t_end, run.t_last + self.dwell)
        return _Segment(
            t0=t,
            t_end=t_end,
            force=force,
            n_val=n_val,
            pre_impact=self.delay > 0 and t_end - self.delay <= eps,
            meas=self._measurement(run.hist, n_val),
            quiet=run.noise_seq is None and (pulse is None or t >= pulse.end - eps),
            capture=self.capture_exit and not self.nonlinear and self.saturate and force == 0.0,
            dwelling=dwelling,
        )

    def _step(self, run: _Run) -> None:
        """Integrate one segment and act on how it ended."""
        seg = self._plan(run)
        if abs(run.z[0]) >= self.q_fall or (seg.capture and not self._in_capture(run.z)):
            run.stop(SimStatus.FELL, f"fell at t = {run.t:.4g} s")
            return
        if seg.quiet and self._size(run.z) <= run.floor:
            self._settle(run, run.mode if run.mode is not None else 1)
            return
        mode = self._choose_mode(run, seg)
        if run.done:
            return
        if not seg.dwelling and self.rule.dwelling(seg.t0, run.t_last):
            seg = self._plan(run)  # the switch at the start of the segment begins a dwell
        events = self._events(run, seg, mode)
        sol = self._exact(run, seg, mode, events) if self.method == "exact" else None
        if sol is None:
            sol = self._integrate(run, seg, mode, events)
        if sol.status == -1:
            run.stop(SimStatus.FAILED, f"integrator failed at t = {run.t:.4g}: {sol.message}")
            return
        kinds = [events[i].kind for i, te in enumerate(sol.t_events) if te.size]
        if kinds == ["switch"] and float(sol.t[-1]) - seg.t0 <= run.eps:
            self._refuse_switch(run, seg, mode, "the other phase would last no time")
            return
        self._record(run, seg, mode, sol)
        if sol.status == 1:
            self._classify_stop(run, seg, mode, kinds)

    def _exact(self, run: _Run, seg: _Segment, mode: int, events: list):
        """The segment in closed form (``None`` where it does not apply: DOP853 then)."""
        K, D = self.gains.phase_gains(mode)
        return integrate_segment(
            self.model,
            K,
            D,
            n_val=seg.n_val,
            force=seg.force,
            saturate=self.saturate,
            gamma=self.gamma,
            delta=self.delta,
            t0=seg.t0,
            t_end=seg.t_end,
            z0=run.z,
            events=events,
        )

    def _integrate(self, run: _Run, seg: _Segment, mode: int, events: list):
        """The segment by DOP853 (``scipy.integrate.solve_ivp``)."""
        return solve_ivp(
            self._rhs(mode, seg.meas, seg.force),
            (seg.t0, seg.t_end),
            run.z,
            method="DOP853",
            rtol=self.rtol,
            atol=self.atol,
            dense_output=True,
            events=events,
            first_step=min(seg.t_end - seg.t0, run.step) if run.step else None,
        )

    def _choose_mode(self, run: _Run, seg: _Segment) -> int:
        """Phase in force on the segment; a change at a segment boundary is a switch."""
        if run.toggled is not None:
            mode, run.toggled = run.toggled, None
        elif run.mode is None:
            mode = self._mode_at(seg.t0, run.z, seg.meas, run.sgn, seg.force)
        else:
            # a new noise sample, the delayed measurement or the end of a dwell may call for
            # a switch
            y = run.sgn * seg.meas(seg.t0, run.z)[1]
            mode = self.rule.decide(run.mode, y, seg.t0, run.t_last)
            if mode != run.mode:
                run.count_switch(seg.t0, self.max_switches)
        run.mode = mode
        return mode

    def _events(self, run: _Run, seg: _Segment, mode: int) -> list:
        events = [self._fall_event()]
        if not (seg.pre_impact or seg.dwelling):
            events.append(self._switch_event(mode, seg.meas, run.sgn))
        if seg.capture:
            events.extend(self._capture_events())
        if seg.quiet:
            events.append(self._floor_event(run.floor))
        return events

    def _record(self, run: _Run, seg: _Segment, mode: int, sol) -> None:
        """Output samples of the segment, and advance the run to its end."""
        t, t1 = seg.t0, float(sol.t[-1])
        run.hist.add(t, t1, sol.sol)
        dt_out = 1.0 / self.output_rate
        grid = np.arange(math.floor(t / dt_out) + 1, math.ceil(t1 / dt_out)) * dt_out
        tt = np.concatenate([[t], grid[(grid > t) & (grid < t1)], [t1]])
        # the state rows only: the dense output of the closed form carries no cost
        zz = sol.sol(tt)[:2]
        zz[:, 0], zz[:, -1] = run.z[:2], sol.y[:2, -1]
        qm, qdm = self._measure_many(run.hist, tt, zz, seg.n_val)
        u = self._law(mode, qm, qdm)
        run.chunks.append((tt, zz[:2].T, u, np.full(tt.size, mode, dtype=np.int8), qdm))
        run.z = sol.y[:, -1].copy()
        run.t = t1
        if sol.t.size > 1:
            run.step = float(sol.t[-1] - sol.t[-2])

    def _classify_stop(self, run: _Run, seg: _Segment, mode: int, kinds: list[str]) -> None:
        """Act on the terminal event(s) that ended the segment (a fall wins over the rest)."""
        falls = [k for k in kinds if k not in ("floor", "switch")]
        if falls:
            run.stop(SimStatus.FELL, f"fell at t = {run.t:.4g} s ({', '.join(falls)})")
        elif "floor" in kinds:
            self._settle(run, mode)
        else:
            new = 3 - mode
            # with a hysteresis band or a dwell the next switch cannot follow at once: no
            # sliding mode to refuse
            if self.delay == 0 and self.rule.is_sign and not self._enters(new, run, seg):
                self._refuse_switch(run, seg, mode, f"phase {new} pushes it back")
                return
            run.toggled = new
            run.count_switch(run.t, self.max_switches)

    def _enters(self, mode: int, run: _Run, seg: _Segment) -> bool:
        """Does the vector field of ``mode`` carry the measurement into that phase's region?"""
        qm, qdm = seg.meas(run.t, run.z)
        dy = run.sgn * self._accel(run.z[0], float(self._law(mode, qm, qdm)), seg.force)
        return dy > 0 if mode == 1 else dy < 0

    def _refuse_switch(self, run: _Run, seg: _Segment, mode: int, why: str) -> None:
        """A switch that cannot be integrated: settling at the origin, else a sliding mode."""
        size = self._size(run.z)
        if seg.quiet and size <= _ORIGIN * run.floor:
            self._settle(
                run,
                mode,
                f"a switch at the origin (|q| + |qdot|/omega = {size:.3g}, "
                f"within {_ORIGIN:g} x the floor {run.floor:.3g})",
            )
            return
        run.stop(
            SimStatus.SLIDING,
            f"sliding mode at t = {run.t:.4g} s, away from the origin: phase {mode} drove "
            f"the measured velocity onto zero and {why}",
        )

    def _settle(self, run: _Run, mode: int, why: str = "") -> None:
        """End a quiet run whose state is below the floor; the rest is the cost tail."""
        why = why or f"|q| + |qdot|/omega fell below {run.floor:.3g}"
        run.stop(
            SimStatus.COMPLETED,
            f"settled: {why} at t = {run.t:.4g} s and was not integrated further",
        )
        # hold the state to the horizon (from t = 0 if the impact was below the floor)
        tt = np.array([self.horizon] if run.chunks else [run.t, self.horizon])
        z = np.repeat(run.z[None, :2], tt.size, axis=0)
        u = self._law(mode, z[:, 0], z[:, 1])
        run.chunks.append((tt, z, u, np.full(tt.size, mode, dtype=np.int8), z[:, 1].copy()))

    def _size(self, z) -> float:
        return abs(z[0]) + abs(z[1]) / self.model.omega

    def _result(self, run: _Run, qdot0, q0, pulse, seed, ref_cost) -> ClosedLoopResult:
        ch = run.chunks
        if ch:
            T, X, U, PH, QDM = (np.concatenate([c[k] for c in ch]) for k in range(5))
        else:
            T, X, U = np.array([0.0]), np.array([[q0, qdot0]]), np.zeros(1)
            PH, QDM = np.ones(1, np.int8), np.zeros(1)
        metrics = self._metrics(T, X, U, run.z, run.status, len(run.t_sw), ref_cost)
        return ClosedLoopResult(
            t=T,
            x=X,
            u=U,
            phase=PH,
            qdot_measured=QDM,
            t_switch=np.asarray(run.t_sw),
            metrics=metrics,
            status=run.status,
            message=run.message,
            gains=self.gains,
            qdot0=qdot0,
            q0=q0,
            pulse=pulse,
            seed=(seed if isinstance(seed, int) else None) if self.noise > 0 else None,
            _history=run.hist,
            rule=self.rule,
        )

    # -- pieces ------------------------------------------------------------------------------
    def _check_reference(self, ref, qdot0, q0, pulse) -> float:
        if ref is None:
            return math.nan
        if not isinstance(ref, OCPResult):
            raise ValueError(f"reference must be an OCPResult, got {type(ref).__name__}")
        if not ref.ok:
            raise ValueError(f"reference has no optimal trajectory (status {ref.status.value!r})")
        p = ref.problem
        mismatch = []
        for name, mine, theirs in (
            ("gamma", self.gamma, p.gamma),
            ("delta", self.delta, p.delta),
            ("qdot0", qdot0, p.qdot0),
        ):
            if not math.isclose(mine, theirs, rel_tol=1e-12, abs_tol=1e-15):
                mismatch.append(f"{name} = {mine:g} here, {theirs:g} in the reference")
        if q0 != 0.0 or pulse is not None:
            mismatch.append("the reference starts from (0, qdot0) without a pulse")
        if p.nonlinear != self.nonlinear:
            mismatch.append(f"nonlinear = {self.nonlinear} here, {p.nonlinear} in the reference")
        if p.box and not self.saturate:
            mismatch.append("the reference has the torque box (11): simulate with saturate=True")
        if p.model != self.model:
            mismatch.append("the reference uses another PendulumModel")
        if mismatch:
            raise ValueError("reference does not match this run: " + "; ".join(mismatch))
        return float(ref.cost)

    def _measurement(self, hist: _History, n_val: float):
        delay = self.delay
        if delay > 0:

            def meas(t, z):
                q, qd = hist(t - delay)
                return q, qd + n_val
        else:

            def meas(t, z):
                return z[0], z[1] + n_val

        return meas

    def _measure_many(self, hist, tt, zz, n_val):
        if self.delay > 0:
            xm = hist.many(tt - self.delay)
            return xm[:, 0], xm[:, 1] + n_val
        return zz[0], zz[1] + n_val

    def _law(self, mode, qm, qdm):
        K, D = self.gains.phase_gains(mode)
        u = K * qm + D * qdm
        if self.saturate:
            u = np.clip(u, self.model.u_min, self.model.u_max)
        return u

    def _accel(self, q, u, force):
        m = self.model
        grav = math.sin(q) if self.nonlinear else q
        return (m.mgl * grav - u + m.l * force) / m.I

    def _rhs(self, mode, meas, force):
        m = self.model
        K, D = self.gains.phase_gains(mode)
        lo, hi, sat = m.u_min, m.u_max, self.saturate
        mg, l, gamma, delta = m.mg, m.l, self.gamma, self.delta
        accel = self._accel

        def rhs(t, z):
            qm, qdm = meas(t, z)
            u = K * qm + D * qdm
            if sat:
                u = min(max(u, lo), hi)
            x_cop = u / mg
            return [
                z[1],
                accel(z[0], u, force),
                x_cop * x_cop + delta * (l * z[0]) ** 2 + gamma * (z[1] * x_cop) ** 2,
            ]

        return rhs

    def _mode_at(self, t, z, meas, sgn, force) -> int:
        y = sgn * meas(t, z)[1]
        if y > 0:
            return 1
        if y < 0 or self.delay > 0:
            return 2  # qdot0*qdot <= 0 is phase 2 (14); a delayed signal does not move with u
        # On the surface: phase 1 if its own vector field carries the measurement into phase 1
        # (e.g. a pulse from rest), otherwise phase 2.
        qm, qdm = meas(t, z)
        u1 = float(self._law(1, qm, qdm))
        return 1 if sgn * self._accel(z[0], u1, force) > 0 else 2

    def _switch_event(self, mode, meas, sgn):
        level = self.rule.level(mode)

        def switch(t, z):
            return sgn * meas(t, z)[1] - level

        switch.terminal = True
        # leave phase 1 when s*y falls through -H, leave phase 2 when it rises through +H
        switch.direction = -1.0 if mode == 1 else 1.0
        switch.kind = "switch"
        return switch

    def _fall_event(self):
        q_fall = self.q_fall

        def fall(t, z):
            return abs(z[0]) - q_fall

        fall.terminal = True
        fall.direction = 1.0
        fall.kind = f"|q| reached q_fall = {q_fall:g} rad"
        return fall

    def _floor_event(self, floor):
        omega = self.model.omega

        def settled(t, z):
            return abs(z[0]) + abs(z[1]) / omega - floor

        settled.terminal = True
        settled.direction = -1.0
        settled.kind = "floor"
        return settled

    def _in_capture(self, z) -> bool:
        m = self.model
        xi = z[0] + z[1] / m.omega
        return -m.d2 / m.l * (1 + _COP_TOL) <= xi <= m.d1 / m.l * (1 + _COP_TOL)

    def _capture_events(self):
        m = self.model
        omega = m.omega
        hi, lo = m.d1 / m.l * (1 + _COP_TOL), -m.d2 / m.l * (1 + _COP_TOL)

        def above(t, z):
            return z[0] + z[1] / omega - hi

        def below(t, z):
            return lo - (z[0] + z[1] / omega)

        for ev in (above, below):
            ev.terminal = True
            ev.direction = 1.0
            ev.kind = "left the capture interval"
        return [above, below]

    def _metrics(self, t, x, u, z_end, status, n_sw, ref_cost) -> SimulationMetrics:
        m = self.model
        x_cop = u / m.mg
        fell = status is SimStatus.FELL
        cop_left = bool(
            np.any(x_cop > m.d1 * (1 + _COP_TOL)) or np.any(x_cop < -m.d2 * (1 + _COP_TOL))
        )
        ts = _settling_time(t, x[:, 0], x[:, 1])
        truncated = status in (SimStatus.FAILED, SimStatus.MAX_SWITCHES, SimStatus.SLIDING)
        if fell:
            cost = tail = math.inf
        elif truncated:
            # the run stopped early: its accumulated cost and settling say nothing
            cost = tail = math.nan
            ts = math.nan
        else:
            xe = z_end[:2]
            tail = float(xe @ m.lqr(self.delta).P @ xe)
            cost = float(z_end[2]) + tail
        gap = cost - ref_cost if math.isfinite(ref_cost) else math.nan
        if math.isfinite(gap) and gap < -1e-6 * abs(ref_cost):
            warnings.warn(
                f"closed-loop J2 = {cost:.6g} is below the reference optimum {ref_cost:.6g} "
                f"(gap {gap:.3g}): the reference is not optimal or its horizon is too short",
                RuntimeWarning,
                stacklevel=3,
            )
        return SimulationMetrics(
            peak_torque=float(np.max(np.abs(u))),
            peak_power=float(np.max(np.abs(x[:, 1] * u))),
            settling_time=ts,
            max_x_com=float(np.max(np.abs(m.x_com(x[:, 0], nonlinear=self.nonlinear)))),
            max_x_cop=float(x_cop.max()),
            min_x_cop=float(x_cop.min()),
            cost=cost,
            cost_tail=tail,
            gap=gap,
            cop_left_support=cop_left,
            fell=fell,
            settled=math.isfinite(ts) and not fell and not truncated,
            n_switches=n_sw,
        )


def simulate(
    model: PendulumModel,
    gains: SwitchedGains,
    *,
    qdot0: float = 0.0,
    q0: float = 0.0,
    pulse: Pulse | None = None,
    seed: int | np.random.Generator | None = 0,
    reference: OCPResult | None = None,
    **options,
) -> ClosedLoopResult:
    """One-call closed-loop run: ``ClosedLoop(model, gains, **options).simulate(...)``.

    See :class:`ClosedLoop` for ``options`` (``nonlinear``, ``saturate``, ``noise``, ``delay``,
    ``horizon``, ``gamma``, ``delta``...) and :meth:`ClosedLoop.simulate` for the rest; unknown
    options raise ``TypeError``.

    Examples
    --------
    >>> from ocp.model import PendulumModel
    >>> m = PendulumModel()
    >>> gains = SwitchedGains(108.76, 9.902, 58.118, 5.865)
    >>> run = simulate(m, gains, qdot0=0.9, gamma=700, horizon=10.0)
    >>> run.metrics.n_switches, run.metrics.tipped
    (1, False)
    """
    return ClosedLoop(model, gains, **options).simulate(
        qdot0, q0=q0, pulse=pulse, seed=seed, reference=reference
    )
