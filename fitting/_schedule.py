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
from typing import Any

import numpy as np

from fitting._gains import SwitchedGains

__all__ = ["GainSchedule", "MonotoneRun"]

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
                b <= a for a, b in itertools.pairwise(knots)):
            raise ValueError(f"qdot0 must be finite and strictly increasing, got {list(knots)}")
        if self.symmetric and knots[0] <= 0:
            raise ValueError(f"qdot0 of a symmetric schedule (|qdot0|) must be > 0, got "
                             f"{knots[0]:g}")
        if len(gains) != len(knots) or not all(isinstance(g, SwitchedGains) for g in gains):
            raise ValueError(f"gains must be {len(knots)} SwitchedGains (one per knot), got "
                             f"{len(gains)}")
        object.__setattr__(self, "qdot0", knots)
        object.__setattr__(self, "gains", gains)
        from scipy.interpolate import PchipInterpolator

        values = np.array([g.as_tuple() for g in gains])
        object.__setattr__(self, "_interp", PchipInterpolator(np.array(knots), values, axis=0,
                                                               extrapolate=False))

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
        return {n: (float(values[:, i].min()), float(values[:, i].max()))
                for i, n in enumerate(_GAIN_NAMES)}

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
            "monotone": [{"gain": r.gain, "lo": r.lo, "hi": r.hi, "direction": r.direction}
                         for r in self.monotone_runs()],
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> GainSchedule:
        if d.get("interpolant", "pchip") != "pchip":
            raise ValueError(f"schedule interpolant must be 'pchip', got {d['interpolant']!r}")
        cols: Sequence[Sequence[float]] = [d[n] for n in _GAIN_NAMES]
        gains = [SwitchedGains(*(float(c[k]) for c in cols)) for k in range(len(d["qdot0"]))]
        return cls(qdot0=tuple(float(v) for v in d["qdot0"]), gains=tuple(gains),
                   symmetric=d.get("variable", "abs(qdot0)") == "abs(qdot0)")
