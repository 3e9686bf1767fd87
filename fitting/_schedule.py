"""Gain schedules of the switched law (14): ``(K1, D1, K2, D2)`` as functions of the impact.

A :class:`GainSchedule` holds gain sets fitted at a grid of impacts ``qdot0`` and interpolates
them with a shape-preserving piecewise-cubic Hermite interpolant (PCHIP, Fritsch–Carlson): on
every interval between knots where a gain's knot values are monotone, the interpolant is
monotone too and stays between them, so no gain overshoots the fitted values. Outside the stated
range the gains of the nearest end are used.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from fitting._gains import SwitchedGains

__all__ = ["GainSchedule", "MonotoneRun", "ScheduleFit", "fit_schedule"]

_GAIN_NAMES = ("K1", "D1", "K2", "D2")


@dataclass(frozen=True)
class MonotoneRun:
    """A range of the impact on which one scheduled gain is monotone.

    ``direction`` is ``"increasing"``, ``"decreasing"`` or ``"constant"``; PCHIP keeps the
    interpolant monotone in the same direction on ``[lo, hi]``.
    """

    gain: str
    lo: float
    hi: float
    direction: str


@dataclass(frozen=True, eq=False)
class GainSchedule:
    """Gains of (14) at a grid of impacts, interpolated by PCHIP.

    Parameters
    ----------
    qdot0 : sequence of float
        Knots, strictly increasing [rad/s] (``|qdot0|`` if ``symmetric``), at least 2.
    gains : sequence of SwitchedGains
        The gain set fitted at each knot.
    symmetric : bool
        The schedule is in ``|qdot0|`` (mirror symmetry of the plant without box constraints):
        ``gains_at(-v) == gains_at(v)``; the knots must then be > 0.

    Raises
    ------
    ValueError
        If the knots are not finite and strictly increasing, fewer than 2, or do not match the
        gain sets.

    Examples
    --------
    >>> s = GainSchedule([0.5, 0.9], [SwitchedGains(110, 10, 60, 6), SwitchedGains(112, 9, 58, 5)])
    >>> round(s.gains_at(0.7).K1, 3), s.gains_at(-0.9).K2, s.gains_at(2.0).K2
    (111.0, 58.0, 58.0)
    """

    qdot0: tuple[float, ...]
    gains: tuple[SwitchedGains, ...]
    symmetric: bool = True

    def __post_init__(self) -> None:
        knots = tuple(float(v) for v in self.qdot0)
        gains = tuple(self.gains)
        if len(knots) < 2:
            raise ValueError(f"qdot0 must have at least 2 knots, got {len(knots)}")
        if not all(math.isfinite(v) for v in knots) or any(
            b <= a for a, b in itertools.pairwise(knots)
        ):
            raise ValueError(f"qdot0 must be finite and strictly increasing, got {list(knots)}")
        if self.symmetric and knots[0] <= 0:
            raise ValueError(
                f"qdot0 of a symmetric schedule (|qdot0|) must be > 0, got {knots[0]:g}"
            )
        if len(gains) != len(knots) or not all(isinstance(g, SwitchedGains) for g in gains):
            raise ValueError(
                f"gains must be {len(knots)} SwitchedGains (one per knot), got {len(gains)}"
            )
        object.__setattr__(self, "qdot0", knots)
        object.__setattr__(self, "gains", gains)
        from scipy.interpolate import PchipInterpolator

        values = np.array([g.as_tuple() for g in gains])
        object.__setattr__(
            self, "_interp", PchipInterpolator(np.array(knots), values, axis=0, extrapolate=False)
        )

    @property
    def range(self) -> tuple[float, float]:
        """The impacts the schedule covers [rad/s] (of ``|qdot0|`` if symmetric)."""
        return self.qdot0[0], self.qdot0[-1]

    def _x(self, qdot0: float) -> float:
        x = abs(qdot0) if self.symmetric else float(qdot0)
        lo, hi = self.range
        return min(max(x, lo), hi)

    def covers(self, qdot0: float) -> bool:
        """Whether ``qdot0`` is within the stated range (outside, the end gains are used)."""
        x = abs(qdot0) if self.symmetric else float(qdot0)
        lo, hi = self.range
        return lo <= x <= hi

    def gains_at(self, qdot0: float) -> SwitchedGains:
        """The scheduled gains for the impact ``qdot0`` [rad/s] (clamped to the range)."""
        v = self._interp(self._x(qdot0))  # type: ignore[attr-defined]
        return SwitchedGains(*(float(x) for x in v))

    def sample(self, n: int = 101) -> list[SwitchedGains]:
        """Gain sets on ``n`` equally spaced impacts of the range (ends included)."""
        return [self.gains_at(v) for v in np.linspace(*self.range, n)]

    def bounding_box(self) -> dict[str, tuple[float, float]]:
        """``[min, max]`` of each gain over the range: the knot values bound PCHIP (it does not
        overshoot them), so the box of the knots holds the whole scheduled family."""
        values = np.array([g.as_tuple() for g in self.gains])
        return {
            n: (float(values[:, i].min()), float(values[:, i].max()))
            for i, n in enumerate(_GAIN_NAMES)
        }

    def monotone_runs(self) -> list[MonotoneRun]:
        """Maximal ranges of the impact on which each gain's knots, and so PCHIP, are monotone."""
        out = []
        x = self.qdot0
        values = np.array([g.as_tuple() for g in self.gains])
        for i, name in enumerate(_GAIN_NAMES):
            d = np.sign(np.diff(values[:, i]))
            start = 0
            for k in range(1, d.size + 1):
                if k == d.size or d[k] != d[start]:
                    word = {1.0: "increasing", -1.0: "decreasing", 0.0: "constant"}[float(d[start])]
                    out.append(MonotoneRun(name, x[start], x[k], word))
                    start = k
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "variable": "abs(qdot0)" if self.symmetric else "qdot0",
            "interpolant": "pchip",
            "range": list(self.range),
            "outside": "the gains of the nearest end",
            "qdot0": list(self.qdot0),
            **{n: [g.as_tuple()[i] for g in self.gains] for i, n in enumerate(_GAIN_NAMES)},
            "monotone": [
                {"gain": r.gain, "lo": r.lo, "hi": r.hi, "direction": r.direction}
                for r in self.monotone_runs()
            ],
        }

    @classmethod
    def from_fits(cls, fits: Sequence[Any], *, symmetric: bool = True) -> GainSchedule:
        """The schedule of single-impact fits: objects with ``qdot0`` (one impact) and the gains
        as ``K1, D1, K2, D2`` attributes, of their own (:class:`fitting.RegulatorFit`) or of a
        ``gains`` attribute (:class:`experiments.records.FitRecord`).

        With ``symmetric`` the knots are ``|qdot0|``; two fits at the same knot (``+v`` and
        ``-v``) must agree to 1e-6 relative (mirror symmetry), and the first is kept.

        Raises
        ------
        ValueError
            If a fit is not of a single impact, fits disagree at a knot, or fewer than 2 knots.
        """
        by_knot: dict[float, SwitchedGains] = {}
        for f in fits:
            if len(f.qdot0) != 1:
                raise ValueError(f"a schedule needs single-impact fits, got qdot0 {f.qdot0}")
            g = getattr(f, "gains", f)
            gains = SwitchedGains(g.K1, g.D1, g.K2, g.D2)
            v = float(f.qdot0[0])
            knot = abs(v) if symmetric else v
            if knot in by_knot:
                # mirror images fit the same gains (a tolerance of the fits' quadrature)
                other = by_knot[knot].as_tuple()
                if any(
                    not math.isclose(a, b, rel_tol=1e-6)
                    for a, b in zip(other, gains.as_tuple(), strict=True)
                ):
                    raise ValueError(
                        f"fits at qdot0 = ±{knot:g} disagree ({other} vs "
                        f"{gains.as_tuple()}): not mirror images; use "
                        "symmetric=False"
                    )
                continue
            by_knot[knot] = gains
        knots = sorted(by_knot)
        return cls(qdot0=tuple(knots), gains=tuple(by_knot[k] for k in knots), symmetric=symmetric)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> GainSchedule:
        if d.get("interpolant", "pchip") != "pchip":
            raise ValueError(f"schedule interpolant must be 'pchip', got {d['interpolant']!r}")
        cols: Sequence[Sequence[float]] = [d[n] for n in _GAIN_NAMES]
        gains = [SwitchedGains(*(float(c[k]) for c in cols)) for k in range(len(d["qdot0"]))]
        return cls(
            qdot0=tuple(float(v) for v in d["qdot0"]),
            gains=tuple(gains),
            symmetric=d.get("variable", "abs(qdot0)") == "abs(qdot0)",
        )


@dataclass(frozen=True, eq=False)
class ScheduleFit:
    """Per-impact fits of (14) and the schedule through them.

    ``schedule`` is ``None`` (with the reason in ``message``) unless every impact was solved to
    optimality and fitted usably (``RegulatorFit.ok``).
    """

    schedule: GainSchedule | None
    fits: tuple[Any, ...]
    message: str

    @property
    def ok(self) -> bool:
        return self.schedule is not None


def fit_schedule(
    solver: Any,
    qdot0: Sequence[float],
    *,
    gamma: float,
    delta: float = 0.0,
    symmetric: bool = True,
    synthesis: Literal["regression", "closed_loop"] = "regression",
) -> ScheduleFit:
    """Fit (14) on single impacts at each ``qdot0`` and schedule the gains (PCHIP).

    Parameters
    ----------
    solver : ocp.DirectSolver
        Solves J2 at ``(gamma, qdot0, delta)``.
    qdot0 : sequence of float
        The impact grid [rad/s] (``> 0`` for a symmetric schedule), at least 2.
    gamma, delta : float
        Weights of J2.
    symmetric : bool
        Schedule in ``|qdot0|`` (plant without box constraints).
    synthesis : {"regression", "closed_loop"}
        The gains at each knot: the regression fit to u* (:func:`fitting.fit_regulator`), or
        the closed-loop-optimal gains of that impact (:func:`fitting.design_from_optima`,
        started from the regression fit and never worse than it on the closed-loop J2).

    Returns
    -------
    ScheduleFit
        ``fits`` holds the :class:`RegulatorFit` or :class:`DesignResult` of each knot.
    """
    from fitting._design import design_from_optima
    from fitting._fit import fit_regulator

    if synthesis not in ("regression", "closed_loop"):
        raise ValueError(f"synthesis must be 'regression' or 'closed_loop', got {synthesis!r}")
    fits, knots, prev = [], [], None
    for v in sorted(qdot0):
        res = solver.solve(gamma, v, delta, warm_start=prev)
        if not res.ok:
            return ScheduleFit(None, tuple(fits), f"J2 at qdot0 = {v:g}: {res.status.value}")
        prev = res
        fit = fit_regulator(res) if synthesis == "regression" else design_from_optima([res])
        if not fit.ok:
            return ScheduleFit(
                None, (*fits, fit), f"{synthesis} at qdot0 = {v:g}: {fit.status.value}"
            )
        fits.append(fit)
        knots.append(v)
    if synthesis == "regression":
        schedule = GainSchedule.from_fits(fits, symmetric=symmetric)
    else:
        schedule = GainSchedule(
            qdot0=tuple(abs(v) if symmetric else v for v in knots),
            gains=tuple(f.gains for f in fits),
            symmetric=symmetric,
        )
    return ScheduleFit(schedule, tuple(fits), f"{len(fits)} impacts, {synthesis} gains")
