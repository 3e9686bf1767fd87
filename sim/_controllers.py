"""Controllers on measured signals: the LQR (6), the switched regulator (14), u*(t) replayed."""

from __future__ import annotations

import functools
import math
from typing import Protocol, runtime_checkable

import numpy as np

from fitting import Regulator, SwitchedGains, SwitchingRule, fit_regulator
from ocp.model import PendulumModel, check_finite
from ocp.result import OCPResult

__all__ = [
    "CONTROLLERS",
    "Controller",
    "LQRController",
    "OptimalReplay",
    "RegulatorController",
    "make_controller",
    "optimal_result",
    "table_ii_gains",
]

CONTROLLERS = ("lqr", "regulator", "optimal")


@runtime_checkable
class Controller(Protocol):
    """What :func:`sim.validate` drives: ``reset`` at the impact, then ``torque`` every period.

    ``torque(t, q, qdot)`` returns the paper's ankle torque ``u`` [N·m] (positive pushes the
    body back) from the measured ankle angle [rad] and velocity [rad/s] at time ``t`` [s] after
    the onset of the impact. ``phase`` (1 or 2) and ``switches`` report the state of (14).
    """

    name: str
    phase: int
    switches: int

    def reset(self, direction: float) -> None: ...

    def torque(self, t: float, q: float, qdot: float) -> float: ...


class LQRController:
    """The constant compliance of J1, ``u = K q + D qdot`` (eq. 6).

    Parameters
    ----------
    model : PendulumModel, optional
        Plant whose LQR gains are used (default Table I).
    delta : float
        x_com weight of eq. (4).
    """

    name = "lqr"

    def __init__(self, model: PendulumModel | None = None, *, delta: float = 0.0) -> None:
        g = (model or PendulumModel()).lqr(delta)
        self.K, self.D = float(g.K), float(g.D)
        self.phase, self.switches = 1, 0

    def reset(self, direction: float) -> None:
        self.phase, self.switches = 1, 0

    def torque(self, t: float, q: float, qdot: float) -> float:
        return self.K * q + self.D * qdot

    def __repr__(self) -> str:
        return f"LQRController(K={self.K:.6g}, D={self.D:.6g})"


class RegulatorController:
    """The switched compliance law (14) on the measured velocity: a :class:`fitting.Regulator`.

    The switching state, the rule (hysteresis, dwell) and the saturation are those of the
    wrapped :class:`fitting.Regulator`, the object a robot runs and the closed-loop simulation
    of :mod:`fitting` uses. :meth:`reset` gives it the direction of the impact, so the run starts
    in phase 1 (the impact sets the body moving away). A measured velocity of exactly zero
    carries no sign and keeps the phase: the samples at rest before the impact reaches the
    sensors (a delay) are not counted as switches. With the paper's sign rule (the default) any
    other sign change of the measurement, noise included, is one switch.

    Parameters
    ----------
    gains : SwitchedGains or Regulator
        ``K1, D1, K2, D2``, or a configured regulator (its rule and saturation are used; it is
        reset at every impact).
    hysteresis : float
        Half-width of the band around ``qdot = 0`` in which the phase is kept [rad/s], >= 0
        (only with ``gains``; see :class:`fitting.SwitchingRule`).
    dwell : float
        Minimum time between two switches [s], >= 0 (only with ``gains``).
    """

    name = "regulator"

    def __init__(
        self, gains: SwitchedGains | Regulator, *, hysteresis: float = 0.0, dwell: float = 0.0
    ) -> None:
        if isinstance(gains, Regulator):
            if hysteresis != 0.0 or dwell != 0.0:
                raise ValueError(
                    "hysteresis and dwell apply with gains; a Regulator brings its "
                    f"own rule ({gains.rule.describe()})"
                )
            if gains.schedule is not None:
                # reset(direction) knows the sign of the impact, not the qdot0 a schedule needs
                raise ValueError(
                    "a Regulator with a gain schedule cannot be driven by "
                    "reset(direction): give its gains at the impact instead"
                )
            reg = gains
        elif isinstance(gains, SwitchedGains):
            reg = Regulator(gains, rule=SwitchingRule(hysteresis=hysteresis, dwell=dwell))
        else:
            raise ValueError(
                f"gains must be a SwitchedGains or a Regulator, got {type(gains).__name__}"
            )
        self.regulator = reg
        self.gains = reg.gains
        self.direction = 1.0
        self._lo = -math.inf if reg.u_min is None else reg.u_min
        self._hi = math.inf if reg.u_max is None else reg.u_max
        self._step = reg.step
        reg.reset(qdot0=self.direction)

    @property
    def rule(self) -> SwitchingRule:
        """Hysteresis and dwell of the switch."""
        return self.regulator.rule

    @property
    def phase(self) -> int:
        """Phase of (14) in force, 1 or 2."""
        return self.regulator.mode

    @property
    def switches(self) -> int:
        """Switches since the last :meth:`reset`."""
        return self.regulator.n_switches

    def reset(self, direction: float) -> None:
        self.direction = 1.0 if direction >= 0 else -1.0
        self.regulator.reset(qdot0=self.direction)

    def torque(self, t: float, q: float, qdot: float) -> float:
        if qdot == 0.0:
            # no sign to decide on: the torque of the phase in force, no decision
            K = self.gains.K1 if self.regulator.mode == 1 else self.gains.K2
            u = K * q
            return self._hi if u > self._hi else (self._lo if u < self._lo else u)
        return self._step(t, q, qdot)

    def __repr__(self) -> str:
        g = ", ".join(
            f"{n}={v:.6g}"
            for n, v in zip(("K1", "D1", "K2", "D2"), self.gains.as_tuple(), strict=True)
        )
        rule = "" if self.rule.is_sign else f", {self.rule.describe()}"
        return f"RegulatorController({g}{rule})"


class OptimalReplay:
    """The optimal torque ``u*(t)`` of a J2 solution replayed open loop from the impact.

    ``u*`` is tabulated at construction on a uniform grid (0.1 ms, linear interpolation) so that
    a call costs a few float operations; ``u = u*(t - start)``, ``u*(T)`` after the horizon.
    The measured state is ignored: on the unstable pendulum any mismatch (finite pulse, foot,
    spring) grows like ``exp(omega t)``, which is what the replay exposes.

    Parameters
    ----------
    result : OCPResult
        An ``OPTIMAL`` solution.
    start : float
        Time of the run at which ``u*(0)`` is applied [s], >= 0; zero torque before it (the
        robot at rest). For an impact pulse of length ``T_p`` the equivalent instantaneous
        impact is at ``T_p / 2``.
    """

    name = "optimal"
    _STEP = 1e-4

    def __init__(self, result: OCPResult, *, start: float = 0.0) -> None:
        if not isinstance(result, OCPResult):
            raise ValueError(f"result must be an OCPResult, got {type(result).__name__}")
        if not result.ok:
            raise ValueError(
                f"result has no optimal trajectory (status {result.status.value!r}: "
                f"{result.message})"
            )
        self.result = result
        self.start = check_finite("start", start)
        if self.start < 0:
            raise ValueError(f"start must be >= 0 s, got {self.start:g}")
        T = result.horizon
        n = max(2, math.ceil(T / self._STEP) + 1)
        tt = np.linspace(0.0, T, n)
        _, u = result(tt)
        self._u = [float(v) for v in np.asarray(u, dtype=float).ravel()]
        self._h = T / (n - 1)
        self._n = n
        self.phase, self.switches = 1, 0

    def reset(self, direction: float) -> None:
        self.phase, self.switches = 1, 0

    def torque(self, t: float, q: float, qdot: float) -> float:
        s = (t - self.start) / self._h
        i = int(s)
        if i >= self._n - 1:
            return self._u[-1]
        if s < 0:
            return 0.0  # at rest before the impact
        w = s - i
        return (1.0 - w) * self._u[i] + w * self._u[i + 1]

    def __repr__(self) -> str:
        p = self.result.problem
        return f"OptimalReplay(gamma={p.gamma:g}, qdot0={p.qdot0:g}, box={p.box})"


# -- gains and optimal solutions computed with ocp + fitting, cached per process ---------------
@functools.lru_cache(maxsize=4)
def _solver(model: PendulumModel, box: bool):
    from ocp.collocation import Collocation, DirectSolver

    return DirectSolver(model, Collocation(), box=box)


@functools.lru_cache(maxsize=64)
def table_ii_gains(gamma: float, model: PendulumModel | None = None) -> SwitchedGains:
    """The Table II gains at ``gamma``: (14) fitted to unconstrained J2 at ``qdot0 = ±0.9``.

    Raises
    ------
    ValueError
        If ``gamma < 0`` or a solve is not ``OPTIMAL``.
    """
    gamma = _check_gamma(gamma)
    model = model or PendulumModel()
    solver = _solver(model, False)
    results = [solver.solve(gamma=gamma, qdot0=v) for v in (0.9, -0.9)]
    for r in results:
        if not r.ok:
            raise ValueError(
                f"no optimal J2 trajectory at gamma = {gamma:g}, qdot0 = "
                f"{r.problem.qdot0:g}: {r.status.value}: {r.message}"
            )
    return fit_regulator(results).gains


@functools.lru_cache(maxsize=64)
def optimal_result(
    gamma: float, qdot0: float, model: PendulumModel | None = None, *, box: bool = False
) -> OCPResult:
    """The J2 optimum at ``(gamma, qdot0)`` (``box``: with the foot limits (11)).

    Raises
    ------
    ValueError
        If the solve is not ``OPTIMAL`` (e.g. the impact is beyond the capture bound).
    """
    gamma = _check_gamma(gamma)
    model = model or PendulumModel()
    res = _solver(model, bool(box)).solve(gamma=gamma, qdot0=check_finite("qdot0", qdot0))
    if not res.ok:
        raise ValueError(
            f"no optimal J2 trajectory at gamma = {gamma:g}, qdot0 = {qdot0:g}"
            f"{' with the torque box' if box else ''}: {res.status.value}: "
            f"{res.message}"
        )
    return res


def _check_gamma(gamma: float) -> float:
    g = check_finite("gamma", gamma)
    if g < 0:
        raise ValueError(f"gamma must be >= 0, got {g:g}")
    return g


def make_controller(
    name: str,
    *,
    gamma: float = 0.0,
    gains: SwitchedGains | tuple[float, float, float, float] | None = None,
    model: PendulumModel | None = None,
    qdot0: float | None = None,
    box: bool = False,
    start: float = 0.0,
    hysteresis: float = 0.0,
    dwell: float = 0.0,
) -> Controller:
    """A controller by name.

    Parameters
    ----------
    name : {"lqr", "regulator", "optimal"}
        The LQR (6); the switched law (14); ``u*(t)`` of J2 replayed open loop.
    gamma : float
        Power weight of J2 (``regulator`` without ``gains``, ``optimal``); ignored by ``lqr``.
    gains : SwitchedGains or (K1, D1, K2, D2), optional
        Gains of ``regulator``; default the Table II fit at ``gamma`` (:func:`table_ii_gains`).
    model : PendulumModel, optional
        Default Table I.
    qdot0 : float, optional
        Initial velocity of the J2 problem of ``optimal`` (required for it) [rad/s].
    box : bool
        ``optimal``: solve J2 with the torque limits (11).
    start : float
        ``optimal``: when ``u*(0)`` is applied (see :class:`OptimalReplay`) [s].
    hysteresis, dwell : float
        ``regulator``: the switching rule, [rad/s] and [s], >= 0 (see
        :class:`fitting.SwitchingRule`; 0 and 0 is the sign of ``qdot``).

    Raises
    ------
    ValueError
        On an unknown name, options that do not apply, or a J2 solve that is not optimal.
    """
    if name not in CONTROLLERS:
        raise ValueError(f"controller must be one of {list(CONTROLLERS)}, got {name!r}")
    model = model or PendulumModel()
    if gains is not None and name != "regulator":
        raise ValueError(f"gains apply to the 'regulator' controller only, not {name!r}")
    if (hysteresis != 0.0 or dwell != 0.0) and name != "regulator":
        raise ValueError(
            f"hysteresis and dwell apply to the 'regulator' controller only, not {name!r}"
        )
    if name == "lqr":
        return LQRController(model)
    if name == "regulator":
        if gains is None:
            gains = table_ii_gains(_check_gamma(gamma), model)
        elif not isinstance(gains, SwitchedGains):
            try:
                gains = SwitchedGains(*gains)
            except TypeError:
                raise ValueError(f"gains must be (K1, D1, K2, D2), got {gains!r}") from None
        return RegulatorController(gains, hysteresis=hysteresis, dwell=dwell)
    if qdot0 is None:
        raise ValueError("the 'optimal' controller needs qdot0 (the impact of its J2 problem)")
    return OptimalReplay(
        optimal_result(_check_gamma(gamma), float(qdot0), model, box=bool(box)), start=start
    )
