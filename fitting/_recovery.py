"""Largest recoverable impact of a controller: bisection on qdot0 of closed-loop runs."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from fitting._gains import SwitchedGains
from fitting._simulate import _COP_TOL, ClosedLoop
from ocp.model import PendulumModel, check_finite

__all__ = [
    "RecoveryRow",
    "RecoveryTable",
    "largest_recoverable_impact",
    "recoverable_impact_table",
]


def largest_recoverable_impact(
    model: PendulumModel,
    gains: SwitchedGains,
    *,
    direction: int = 1,
    saturate: bool = False,
    tol: float = 1e-3,
    **options,
) -> float:
    """Largest ``|qdot0|`` from which the loop (14) recovers balance, by bisection.

    "Recovers" is :attr:`SimulationMetrics.recovered`: ``x_cop`` never leaves ``[-d2, d1]``,
    the robot does not fall, and the state settles within the horizon. Without saturation the
    binding limit is ``x_cop`` (the torque the law asks for); with saturation (11) it is the
    capture of the divergent motion.

    Parameters
    ----------
    model : PendulumModel
        Plant.
    gains : SwitchedGains
        Controller; ``SwitchedGains.from_lqr(model)`` for the LQR.
    direction : {1, -1}
        Forward (``qdot0 > 0``, limit ``d1``) or backward (``qdot0 < 0``, limit ``d2``) push.
    saturate : bool
        Clip the torque to the foot (eq. 11).
    tol : float
        Width of the final bracket [rad/s].
    **options
        Passed to :class:`ClosedLoop` (``nonlinear``, ``horizon``, ``delay``, ``noise``...).

    Returns
    -------
    float
        The largest ``|qdot0|`` verified recoverable [rad/s] (the lower end of the bracket).

    Raises
    ------
    ValueError
        For a bad ``direction`` or ``tol``, or non-stabilising gains.

    Notes
    -----
    The bisection assumes the recoverable set is an interval ``[0, qdot_max)``. For the linear
    plant it is bounded by the capture bound ``omega d1 / l`` (``omega d2 / l`` backwards) of
    :meth:`PendulumModel.capture_bounds`: no torque within the foot recovers more, so that is
    the open-loop optimum's answer and the upper end of the initial bracket. The ``sin q`` plant
    has weaker gravity and may recover somewhat more; the bracket is widened until it fails.

    Without saturation, noise or delay the linearised loop is homogeneous in ``qdot0``: the
    verdict at any impact follows from one run (its peaks against the limits), the bisection
    runs on that, and the two ends of the bracket it finds are simulated; if either disagrees,
    the bisection of simulated runs decides.
    """
    if direction not in (1, -1):
        raise ValueError(f"direction must be 1 (forward) or -1 (backward), got {direction!r}")
    tol = check_finite("tol", tol)
    if tol <= 0:
        raise ValueError(f"tol must be > 0 rad/s, got {tol}")
    loop = ClosedLoop(model, gains, saturate=saturate, **options)
    lo_b, hi_b = model.capture_bounds()
    hi = hi_b if direction == 1 else -lo_b

    def ok(v: float) -> bool:
        return loop.simulate(direction * v).metrics.recovered

    lo = 0.0
    if loop.nonlinear:
        for _ in range(20):
            if not ok(hi):
                break
            lo, hi = hi, 1.5 * hi
        else:  # pragma: no cover - would need an absurd plant
            return lo
    scaled = _scaled_verdict(loop, direction, hi) if _homogeneous(loop) else None
    if scaled is not None:
        a, b = _bisect(scaled, lo, hi, tol)
        # the bracket is checked by simulation: it stands if its ends simulate as predicted
        if (a == lo or ok(a)) and (b == hi or not ok(b)):
            return a
    return _bisect(ok, lo, hi, tol)[0]


def _bisect(ok: Callable[[float], bool], lo: float, hi: float, tol: float) -> tuple[float, float]:
    """The bracket ``(lo, hi)`` of the verdict ``ok``'s change, ``hi - lo <= tol``."""
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo, hi


def _homogeneous(loop: ClosedLoop) -> bool:
    """Is the run from ``qdot0 = v`` the run from ``qdot0 = 1`` scaled by ``v``?

    The linearised plant under (14) without saturation, noise, delay or a hysteresis band
    (an absolute velocity; a minimum dwell is a time and scales) is a linear switched system
    whose switching surface ``qdot = 0`` is a cone: ``x(t; v) = v x(t; 1)``, and so are the
    torque and ``x_cop``. Every limit of the verdict (the foot, ``q_fall``) is then a
    threshold on ``v``; the settling floor of the integrator's ``atol`` is not, which is one
    reason the caller simulates both ends of the bracket it finds.
    """
    return not (
        loop.nonlinear or loop.saturate or loop.noise > 0 or loop.delay > 0 or loop.hysteresis > 0
    )


def _scaled_verdict(loop: ClosedLoop, direction: int, v0: float) -> Callable[[float], bool] | None:
    """``metrics.recovered`` of the impact ``v`` from one run at ``v0``, scaled (see
    :func:`_homogeneous`); ``None`` if that run cannot be scaled (it fell: its peaks are cut)."""
    run = loop.simulate(direction * v0)
    m = run.metrics
    if m.fell:
        return None
    model = loop.model
    x_cop = run.u / model.mg
    # the limits of SimulationMetrics.cop_left_support and of the fall, relative to v0's peaks
    share = max(
        float(x_cop.max()) / (model.d1 * (1 + _COP_TOL)),
        float(-x_cop.min()) / (model.d2 * (1 + _COP_TOL)),
        float(np.abs(run.x[:, 0]).max()) / loop.q_fall,
    )
    # settling (relative to the run's own peak) and the switching do not depend on the scale
    settles = m.settled
    return lambda v: settles and (v / v0) * share <= 1.0


@dataclass(frozen=True)
class RecoveryRow:
    """Largest recoverable impacts of one controller [rad/s], backward values negative."""

    name: str
    forward: float
    backward: float
    forward_saturated: float
    backward_saturated: float


@dataclass(frozen=True)
class RecoveryTable:
    """Largest recoverable impact of several controllers, with and without saturation.

    Attributes
    ----------
    rows : tuple of RecoveryRow
    tol : float
        Bisection tolerance [rad/s].
    nonlinear : bool
        Plant used.
    capture_bounds : tuple of float
        ``model.capture_bounds()``, the open-loop optimum with the torque box (supremum, reached
        only asymptotically).
    """

    rows: tuple[RecoveryRow, ...]
    tol: float
    nonlinear: bool
    capture_bounds: tuple[float, float]

    def format(self) -> str:
        """Plain-text table."""
        head = f"{'controller':<34} {'fwd':>8} {'bwd':>8} {'fwd sat':>8} {'bwd sat':>8}   [rad/s]"
        lines = [head, "-" * len(head)]
        for r in self.rows:
            lines.append(
                f"{r.name:<34} {r.forward:8.4f} {r.backward:8.4f} "
                f"{r.forward_saturated:8.4f} {r.backward_saturated:8.4f}"
            )
        return "\n".join(lines)

    def as_dict(self) -> dict:
        return {
            "tol": self.tol,
            "nonlinear": self.nonlinear,
            "capture_bounds": list(self.capture_bounds),
            "rows": [r.__dict__.copy() for r in self.rows],
        }


def recoverable_impact_table(
    model: PendulumModel,
    controllers: Mapping[str, SwitchedGains],
    *,
    tol: float = 1e-3,
    include_open_loop: bool = True,
    on_progress: Callable[[int, int], None] | None = None,
    **options,
) -> RecoveryTable:
    """:func:`largest_recoverable_impact` for each controller, both directions, ± saturation.

    Parameters
    ----------
    model : PendulumModel
    controllers : mapping of str to SwitchedGains
        E.g. ``{"LQR": SwitchedGains.from_lqr(model), "(14) gamma=700": ...}``.
    tol : float
        Bisection tolerance [rad/s].
    include_open_loop : bool
        Add the open-loop optimum with the torque box: its recoverable set is the capture interval
        (analytic, :meth:`PendulumModel.capture_bounds`), the same with or without "saturation"
        since the box is part of that problem.
    on_progress : callable, optional
        Called as ``on_progress(done, total)`` with the number of controllers bisected, before
        the first and after each (a progress bar's hook).
    **options
        Passed to :class:`ClosedLoop`.

    Returns
    -------
    RecoveryTable
    """
    if not isinstance(controllers, Mapping) or not controllers:
        raise ValueError("controllers must be a non-empty mapping of name -> SwitchedGains")
    rows = []
    for name, g in controllers.items():
        if on_progress is not None:
            on_progress(len(rows), len(controllers))
        vals = [
            direction
            * largest_recoverable_impact(
                model, g, direction=direction, saturate=sat, tol=tol, **options
            )
            for sat in (False, True)
            for direction in (1, -1)
        ]
        rows.append(RecoveryRow(str(name), *vals))
    if on_progress is not None:
        on_progress(len(rows), len(controllers))
    lo, hi = model.capture_bounds()
    if include_open_loop:
        rows.append(RecoveryRow("open-loop optimum (box): capture", hi, lo, hi, lo))
    return RecoveryTable(
        rows=tuple(rows),
        tol=float(tol),
        nonlinear=bool(options.get("nonlinear", False)),
        capture_bounds=(lo, hi),
    )
