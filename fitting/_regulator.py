"""The switched compliance law (14) as a controller object: switching state, rule, saturation.

:class:`SwitchingRule` decides the phase of (14) from the measured velocity; the closed-loop
simulation (:class:`fitting.ClosedLoop`) and the :class:`Regulator` a robot runs both call it,
so the simulated and the deployed switching are the same function.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fitting._gains import SwitchedGains
from fitting._schedule import GainSchedule
from ocp.model import PendulumModel, check_finite

__all__ = [
    "EXPORT_FORMAT",
    "CertificateVerdict",
    "DesignPoint",
    "Regulator",
    "SwitchingRule",
]

#: a dwell counts as elapsed this fraction early: sample times and event times carry rounding
_DWELL_RTOL = 1e-9
#: name and version of the exported regulator document
EXPORT_FORMAT = "ankle-regulator/1"
_GAIN_NAMES = ("K1", "D1", "K2", "D2")
UNITS = {
    "K1": "N*m/rad",
    "D1": "N*m*s/rad",
    "K2": "N*m/rad",
    "D2": "N*m*s/rad",
    "q": "rad",
    "qdot": "rad/s",
    "torque": "N*m",
    "hysteresis": "rad/s",
    "dwell": "s",
    "qdot0": "rad/s",
    "u_min": "N*m",
    "u_max": "N*m",
}
LAW = (
    "u = K1 q + D1 qdot in phase 1, u = K2 q + D2 qdot in phase 2 (eq. 14); with s the sign "
    "of the impact and y = s qdot_measured, phase 1 -> 2 when y <= -hysteresis, phase 2 -> 1 "
    "when y > hysteresis, and no switch within dwell seconds of the previous one; the torque "
    "is clipped to [u_min, u_max]"
)


@dataclass(frozen=True)
class SwitchingRule:
    """When the switched law (14) changes phase.

    With ``y = s qdot_measured`` (``s`` the sign of the impact), phase 1 becomes phase 2 when
    ``y <= -hysteresis`` and phase 2 becomes phase 1 when ``y > hysteresis``, but never within
    ``dwell`` of the previous switch. ``hysteresis = dwell = 0`` is the paper's rule: phase 1
    while ``s qdot > 0``, phase 2 while ``s qdot <= 0``.

    Parameters
    ----------
    hysteresis : float
        Half-width ``H`` of the band around ``qdot = 0`` in which the phase is kept [rad/s], >= 0.
    dwell : float
        Minimum time between two switches ``T_d`` [s], >= 0.

    Examples
    --------
    >>> rule = SwitchingRule(hysteresis=0.05)
    >>> rule.decide(1, -0.03), rule.decide(1, -0.06), rule.decide(2, 0.03), rule.decide(2, 0.06)
    (1, 2, 2, 1)
    >>> SwitchingRule().decide(1, 0.0)  # qdot0 * qdot <= 0 is phase 2
    2
    """

    hysteresis: float = 0.0
    dwell: float = 0.0

    def __post_init__(self) -> None:
        for name in ("hysteresis", "dwell"):
            v = check_finite(name, getattr(self, name))
            if v < 0:
                unit = "rad/s" if name == "hysteresis" else "s"
                raise ValueError(f"{name} must be >= 0 {unit}, got {v:g}")
            object.__setattr__(self, name, v)

    @property
    def is_sign(self) -> bool:
        """The paper's rule: no hysteresis and no dwell."""
        return self.hysteresis == 0.0 and self.dwell == 0.0

    def dwelling(self, t: float, t_switch: float) -> bool:
        """Whether a switch at ``t`` is still barred by the one at ``t_switch`` [s]."""
        return self.dwell > 0.0 and t - t_switch < self.dwell * (1.0 - _DWELL_RTOL)

    def level(self, mode: int) -> float:
        """The value of ``y`` whose crossing ends ``mode``: ``-H`` for phase 1, ``+H`` for 2."""
        return -self.hysteresis if mode == 1 else self.hysteresis

    def decide(self, mode: int, y: float, t: float = math.inf, t_switch: float = -math.inf) -> int:
        """The phase after seeing ``y = s qdot_measured`` at ``t`` in phase ``mode``.

        Parameters
        ----------
        mode : int
            Phase in force, 1 or 2.
        y : float
            Measured velocity times the sign of the impact [rad/s].
        t, t_switch : float
            Now and the last switch [s] (only the dwell uses them).
        """
        if self.dwelling(t, t_switch):
            return mode
        if mode == 1:
            return 2 if y <= -self.hysteresis else 1
        return 1 if y > self.hysteresis else 2

    def describe(self) -> str:
        if self.is_sign:
            return "sign of qdot (eq. 14)"
        return f"hysteresis {self.hysteresis:g} rad/s, dwell {self.dwell:g} s"

    def to_json(self) -> dict[str, Any]:
        return {
            "rule": "sign" if self.is_sign else "hysteresis-dwell",
            "hysteresis": self.hysteresis,
            "dwell": self.dwell,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> SwitchingRule:
        return cls(hysteresis=float(d.get("hysteresis", 0.0)), dwell=float(d.get("dwell", 0.0)))


@dataclass(frozen=True)
class DesignPoint:
    """What a gain set was designed for.

    Attributes
    ----------
    gamma, delta : float
        Weights of J2 (eq. 8); NaN if not known.
    qdot0 : tuple of float
        Impacts of the fit [rad/s] (empty if not known).
    source : str
        Where the gains come from (a run directory and fit group, or the command line).
    """

    gamma: float = math.nan
    delta: float = 0.0
    qdot0: tuple[float, ...] = ()
    source: str = ""

    def to_json(self) -> dict[str, Any]:
        return {
            "gamma": _num(self.gamma),
            "delta": _num(self.delta),
            "qdot0": [float(v) for v in self.qdot0],
            "source": self.source,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any] | None) -> DesignPoint:
        d = d or {}
        return cls(
            gamma=_unnum(d.get("gamma")),
            delta=_unnum(d.get("delta", 0.0)),
            qdot0=tuple(float(v) for v in d.get("qdot0") or ()),
            source=str(d.get("source") or ""),
        )


@dataclass(frozen=True)
class CertificateVerdict:
    """The outcome of one stability certificate of the exported gains.

    ``certified`` is ``True``/``False`` for a decided certificate and ``None`` if it could not
    be decided; ``status`` is the certificate's own word, ``margin`` its verified margin,
    ``value`` the number it certifies where it has one (the dwell time [s] of ``dwell_time``)
    and ``detail`` one line.
    """

    name: str
    certified: bool | None
    status: str
    margin: float = math.nan
    detail: str = ""
    value: float = math.nan

    def to_json(self) -> dict[str, Any]:
        return {
            "certified": self.certified,
            "status": self.status,
            "margin": _num(self.margin),
            "value": _num(self.value),
            "detail": self.detail,
        }

    @classmethod
    def from_json(cls, name: str, d: Mapping[str, Any]) -> CertificateVerdict:
        c = d.get("certified")
        return cls(
            name=name,
            certified=None if c is None else bool(c),
            status=str(d["status"]),
            margin=_unnum(d.get("margin")),
            detail=str(d.get("detail") or ""),
            value=_unnum(d.get("value")),
        )


def _num(v: float) -> float | str:
    return float(v) if math.isfinite(v) else str(float(v))


def _unnum(v: Any) -> float:
    return math.nan if v is None else float(v)


class Regulator:
    """The switched compliance regulator (14) with its switching state, for a control loop.

    Parameters
    ----------
    gains : SwitchedGains
        ``K1, D1, K2, D2``; with a ``schedule`` these are the gains until an impact is known.
    rule : SwitchingRule, optional
        Hysteresis and dwell (the paper's sign rule by default).
    u_min, u_max : float, optional
        Torque saturation [N·m] (none by default); :meth:`from_model` takes eq. (11).
    schedule : GainSchedule, optional
        Gains as a function of the impact ``qdot0``, picked at each impact.
    dt : float, optional
        Sample period of :meth:`torque` [s]; needed with a dwell (the clock of the rule).
    model : PendulumModel, optional
        The plant the gains are for (kept for export and checks).
    design : DesignPoint, optional
        What the gains were designed for.
    certificates : sequence of CertificateVerdict, optional
        Stability verdicts of the gains.

    Notes
    -----
    The impact's sign ``s`` defines the phases of (14). :meth:`reset` with ``qdot0`` sets it
    (phase 1 from there). Without it the regulator is at rest in phase 2 (``qdot0 qdot <= 0``)
    until the measured velocity first exceeds the hysteresis in magnitude; that velocity sets
    ``s`` (and picks the scheduled gains) and phase 1 starts. Detecting the impact is not
    counted as a switch and does not start a dwell.

    :meth:`step` and :meth:`torque` do float arithmetic only (no arrays, no containers), for
    a loop at 1 kHz.

    Examples
    --------
    >>> reg = Regulator(SwitchedGains(108.76, 9.902, 58.118, 5.865),
    ...                 rule=SwitchingRule(hysteresis=0.01))
    >>> reg.reset(qdot0=0.9)
    >>> round(reg.torque(0.01, 0.5), 4), reg.mode
    (6.0386, 1)
    >>> round(reg.torque(0.10, -0.02), 4), reg.mode, reg.n_switches
    (5.6945, 2, 1)
    """

    __slots__ = (
        "_D",
        "_D1",
        "_D2",
        "_H",
        "_K",
        "_K1",
        "_K2",
        "_active",
        "_hi",
        "_lo",
        "_mode",
        "_n",
        "_sign",
        "_t",
        "_t_switch",
        "certificates",
        "design",
        "dt",
        "gains",
        "model",
        "rule",
        "schedule",
        "u_max",
        "u_min",
    )

    def __init__(
        self,
        gains: SwitchedGains,
        *,
        rule: SwitchingRule | None = None,
        u_min: float | None = None,
        u_max: float | None = None,
        schedule: GainSchedule | None = None,
        dt: float | None = None,
        model: PendulumModel | None = None,
        design: DesignPoint | None = None,
        certificates: Sequence[CertificateVerdict] = (),
    ) -> None:
        if not isinstance(gains, SwitchedGains):
            raise ValueError(f"gains must be a SwitchedGains, got {type(gains).__name__}")
        rule = SwitchingRule() if rule is None else rule
        if not isinstance(rule, SwitchingRule):
            raise ValueError(f"rule must be a SwitchingRule, got {type(rule).__name__}")
        if schedule is not None and not isinstance(schedule, GainSchedule):
            raise ValueError(f"schedule must be a GainSchedule, got {type(schedule).__name__}")
        if model is not None and not isinstance(model, PendulumModel):
            raise ValueError(f"model must be a PendulumModel, got {type(model).__name__}")
        lo = -math.inf if u_min is None else check_finite("u_min", u_min)
        hi = math.inf if u_max is None else check_finite("u_max", u_max)
        if not lo < hi:
            raise ValueError(f"u_min must be < u_max, got u_min = {lo:g}, u_max = {hi:g} N·m")
        if dt is not None:
            dt = check_finite("dt", dt)
            if dt <= 0:
                raise ValueError(f"dt must be > 0 s, got {dt:g}")
        self.gains, self.rule, self.schedule, self.dt = gains, rule, schedule, dt
        self.u_min, self.u_max = (None if u_min is None else lo), (None if u_max is None else hi)
        self.model, self.design = model, design or DesignPoint()
        self.certificates = tuple(certificates)
        self._lo, self._hi, self._H = lo, hi, rule.hysteresis
        self.reset()

    @classmethod
    def from_model(
        cls, gains: SwitchedGains, model: PendulumModel, *, saturate: bool = True, **kwargs: Any
    ) -> Regulator:
        """A regulator for ``model``, saturated to the foot ``[-mg d2, mg d1]`` (eq. 11)."""
        if saturate:
            kwargs.setdefault("u_min", model.u_min)
            kwargs.setdefault("u_max", model.u_max)
        return cls(gains, model=model, **kwargs)

    # -- state ---------------------------------------------------------------------------------
    def reset(self, qdot0: float | None = None, t: float = 0.0) -> None:
        """Forget the switching history; with ``qdot0`` the impact is known: phase 1 starts.

        Parameters
        ----------
        qdot0 : float, optional
            The impact [rad/s], nonzero; its sign is ``s`` of (14) and, with a schedule, it
            picks the gains.
        t : float
            Clock of :meth:`torque` after the reset [s].
        """
        self._t, self._t_switch, self._n = float(t), -math.inf, 0
        self._set_gains(self.gains)
        self._sign, self._mode, self._active = 0.0, 2, False
        if qdot0 is not None:
            qdot0 = check_finite("qdot0", qdot0)
            if qdot0 == 0.0:
                raise ValueError("qdot0 must be nonzero: its sign defines the phases of (14)")
            self._start(qdot0)

    def _set_gains(self, g: SwitchedGains) -> None:
        self._K1, self._D1, self._K2, self._D2 = g.K1, g.D1, g.K2, g.D2
        self._K, self._D = (g.K1, g.D1) if getattr(self, "_mode", 2) == 1 else (g.K2, g.D2)

    def _start(self, qdot0: float) -> None:
        if self.schedule is not None:
            self._set_gains(self.schedule.gains_at(qdot0))
        self._sign = 1.0 if qdot0 > 0 else -1.0
        self._mode, self._active = 1, True
        self._K, self._D = self._K1, self._D1

    @property
    def mode(self) -> int:
        """Phase of (14) in force, 1 or 2 (2 at rest before an impact)."""
        return self._mode

    @property
    def n_switches(self) -> int:
        """Switches since the last :meth:`reset`."""
        return self._n

    @property
    def impact_sign(self) -> float:
        """``s`` of (14): +1 or -1, 0 before an impact is known."""
        return self._sign

    @property
    def active_gains(self) -> SwitchedGains:
        """The gains in use (scheduled at the impact, if there is a schedule)."""
        return SwitchedGains(self._K1, self._D1, self._K2, self._D2)

    # -- the loop --------------------------------------------------------------------------------
    def step(self, t: float, q: float, qdot: float) -> float:
        """Torque [N·m] for the measured ``q`` [rad] and ``qdot`` [rad/s] at time ``t`` [s]."""
        self._t = t
        if self._active:
            mode = self.rule.decide(self._mode, self._sign * qdot, t, self._t_switch)
            if mode != self._mode:
                self._mode, self._t_switch, self._n = mode, t, self._n + 1
                if mode == 1:
                    self._K, self._D = self._K1, self._D1
                else:
                    self._K, self._D = self._K2, self._D2
        elif qdot > self._H or -qdot > self._H:
            self._start(qdot)
        u = self._K * q + self._D * qdot
        if u > self._hi:
            return self._hi
        if u < self._lo:
            return self._lo
        return u

    def torque(self, q: float, qdot: float) -> float:
        """Torque [N·m] for the next sample, ``dt`` after the previous one (see :meth:`step`)."""
        if self.dt is None:
            if self.rule.dwell > 0.0:
                raise ValueError("a dwell needs a clock: give dt, or call step(t, q, qdot)")
            return self.step(self._t, q, qdot)
        return self.step(self._t + self.dt, q, qdot)

    # -- export ------------------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """The document :meth:`load` reads (see ``ankle export``)."""
        g = self.gains
        return {
            "format": EXPORT_FORMAT,
            "law": LAW,
            "units": dict(UNITS),
            "gains": dict(zip(_GAIN_NAMES, g.as_tuple(), strict=True)),
            "switching": self.rule.to_json(),
            "saturation": None
            if self.u_min is None and self.u_max is None
            else {"u_min": self.u_min, "u_max": self.u_max},
            "design": self.design.to_json(),
            "model": None if self.model is None else self.model.params(),
            "schedule": None if self.schedule is None else self.schedule.to_json(),
            "certificates": {c.name: c.to_json() for c in self.certificates},
        }

    def dumps(self, fmt: str = "yaml") -> str:
        """The export document as YAML or JSON text."""
        doc = self.to_json()
        if fmt == "json":
            return json.dumps(doc, indent=2, ensure_ascii=False, allow_nan=False) + "\n"
        if fmt == "yaml":
            import yaml

            return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)
        raise ValueError(f"format must be 'yaml' or 'json', got {fmt!r}")

    def save(self, path: str | Path, fmt: str | None = None) -> Path:
        """Write the export document; the format follows the suffix unless ``fmt`` is given."""
        path = Path(path)
        fmt = fmt or ("json" if path.suffix.lower() == ".json" else "yaml")
        path.write_text(self.dumps(fmt), encoding="utf-8")
        return path

    @classmethod
    def from_json(cls, doc: Mapping[str, Any], *, dt: float | None = None) -> Regulator:
        """A regulator from an export document (see :meth:`to_json`)."""
        if not isinstance(doc, Mapping) or doc.get("format") != EXPORT_FORMAT:
            got = doc.get("format") if isinstance(doc, Mapping) else type(doc).__name__
            raise ValueError(f"format must be {EXPORT_FORMAT!r}, got {got!r}")
        try:
            gains = SwitchedGains(*(float(doc["gains"][k]) for k in _GAIN_NAMES))
            sat = doc.get("saturation") or {}
            model = None if doc.get("model") is None else PendulumModel(**doc["model"])
            return cls(
                gains,
                rule=SwitchingRule.from_json(doc.get("switching") or {}),
                u_min=sat.get("u_min"),
                u_max=sat.get("u_max"),
                schedule=None
                if doc.get("schedule") is None
                else GainSchedule.from_json(doc["schedule"]),
                dt=dt,
                model=model,
                design=DesignPoint.from_json(doc.get("design")),
                certificates=[
                    CertificateVerdict.from_json(k, v)
                    for k, v in (doc.get("certificates") or {}).items()
                ],
            )
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a regulator document: missing or malformed {exc}") from None

    @classmethod
    def load(cls, path: str | Path, *, dt: float | None = None) -> Regulator:
        """Read a regulator written by ``ankle export`` or :meth:`save` (YAML or JSON)."""
        import yaml

        text = Path(path).read_text(encoding="utf-8")
        try:
            doc = yaml.safe_load(text)  # JSON is YAML
        except yaml.YAMLError as exc:
            raise ValueError(f"{path}: not YAML or JSON ({' '.join(str(exc).split())})") from None
        try:
            return cls.from_json(doc, dt=dt)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def __repr__(self) -> str:
        return (
            f"Regulator(gains={self.gains!r}, rule={self.rule!r}, u_min={self.u_min!r}, "
            f"u_max={self.u_max!r}, schedule={'yes' if self.schedule else None})"
        )
