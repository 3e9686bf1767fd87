"""Controllers on measured signals: the LQR (6), the switched regulator (14), u*(t) replayed."""

from __future__ import annotations

import functools
import math
from typing import Protocol, runtime_checkable

import numpy as np

from fitting import SwitchedGains, fit_regulator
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
    """The switched compliance law (14) on the measured velocity.

    Phase 1 (``K1, D1``) while ``s * qdot_measured > 0``, phase 2 (``K2, D2``) while it is
    ``< 0``, with ``s`` the direction of the impact given to :meth:`reset`. The run starts in
    phase 1 (the impact sets the body moving away) and a measurement of exactly zero keeps the
    phase, so that the samples at rest before the impact reaches the sensors (a delay) are not
    counted as switches; any sign change of the measurement, noise included, is one.

    Parameters
    ----------
    gains : SwitchedGains
        ``K1, D1, K2, D2``.
    """

    name = "regulator"

    def __init__(self, gains: SwitchedGains) -> None:
        if not isinstance(gains, SwitchedGains):
            raise ValueError(f"gains must be a SwitchedGains, got {type(gains).__name__}")
        self.gains = gains
        self._k = (0.0, gains.K1, gains.K2)
        self._d = (0.0, gains.D1, gains.D2)
        self.direction = 1.0
        self.phase, self.switches = 1, 0

    def reset(self, direction: float) -> None:
        self.direction = 1.0 if direction >= 0 else -1.0
        self.phase, self.switches = 1, 0

    def torque(self, t: float, q: float, qdot: float) -> float:
        y = self.direction * qdot
        ph = 1 if y > 0.0 else (2 if y < 0.0 else self.phase)
        if ph != self.phase:
            self.phase = ph
            self.switches += 1
        return self._k[ph] * q + self._d[ph] * qdot

    def __repr__(self) -> str:
        return "RegulatorController({})".format(
            ", ".join(f"{n}={v:.6g}" for n, v in zip(("K1", "D1", "K2", "D2"),
                                                       self.gains.as_tuple(), strict=True)))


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
            raise ValueError(f"result has no optimal trajectory (status {result.status.value!r}: "
                             f"{result.message})")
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
            raise ValueError(f"no optimal J2 trajectory at gamma = {gamma:g}, qdot0 = "
                             f"{r.problem.qdot0:g}: {r.status.value}: {r.message}")
    return fit_regulator(results).gains


@functools.lru_cache(maxsize=64)
def optimal_result(gamma: float, qdot0: float, model: PendulumModel | None = None, *,
                   box: bool = False) -> OCPResult:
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
        raise ValueError(f"no optimal J2 trajectory at gamma = {gamma:g}, qdot0 = {qdot0:g}"
                         f"{' with the torque box' if box else ''}: {res.status.value}: "
                         f"{res.message}")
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
    if name == "lqr":
        return LQRController(model)
    if name == "regulator":
        if gains is None:
            return RegulatorController(table_ii_gains(_check_gamma(gamma), model))
        if not isinstance(gains, SwitchedGains):
            try:
                gains = SwitchedGains(*gains)
            except TypeError:
                raise ValueError(f"gains must be (K1, D1, K2, D2), got {gains!r}") from None
        return RegulatorController(gains)
    if qdot0 is None:
        raise ValueError("the 'optimal' controller needs qdot0 (the impact of its J2 problem)")
    return OptimalReplay(optimal_result(_check_gamma(gamma), float(qdot0), model, box=bool(box)),
                         start=start)
