"""Typed records of a run's analysis: fits, certificates, closed loop, and the study selection.

The analysis of ``ankle run`` (:mod:`experiments.pipeline`) writes these records into the run
directory (``fits.json``, ``certificates.json``, the metadata of ``closed_loop.npz``), and the
report and the figures read them back: one frozen dataclass per kind, with fixed fields, instead
of dictionaries read with defaults.

:class:`StudySelection` is the one choice of model point, δ and fit group that the certificates,
the closed loop, Table II, the cost table and the figures all refer to. It is computed once from
the config, so the pipeline and the report cannot disagree about it.

Non-finite numbers are written to JSON as the strings ``"nan"``, ``"inf"`` and ``"-inf"`` (the
convention of the certificate summaries) and read back as floats.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from ocp._json import from_jsonable, to_jsonable

if TYPE_CHECKING:
    import numpy as np

    from experiments.config import ExperimentConfig
    from experiments.store import RunStore
    from fitting import ClosedLoopResult, RegulatorFit
    from ocp.model import PendulumModel
    from stability import SweepReport

__all__ = [
    "CHECK_NAMES",
    "CertificateSet",
    "CertificatesRecord",
    "CheckRecord",
    "ClosedLoopRecord",
    "ExpectationRecord",
    "FitRecord",
    "GainSetRecord",
    "Gains",
    "ModelPoint",
    "PhaseRecord",
    "StudySelection",
    "json_text",
    "model_points",
    "read_certificates",
    "read_closed_loop",
    "read_fits",
    "write_certificates",
    "write_closed_loop",
    "write_fits",
]

#: a model point: the sorted ``(parameter, value)`` pairs of the Table I overrides
ModelPoint = tuple[tuple[str, float], ...]

_GAIN_NAMES = ("K1", "D1", "K2", "D2")


# ---------------------------------------------------------------------------------------------
# JSON encoding of numbers
# ---------------------------------------------------------------------------------------------
def json_text(obj: Any) -> str:
    """``obj`` as strict JSON text (non-finite numbers as strings, see :func:`ocp.to_jsonable`)."""
    import json

    return json.dumps(to_jsonable(obj), allow_nan=False, indent=2, ensure_ascii=False)


def _float(x: Any) -> float:
    """A stored number back as a float: the strings of :func:`ocp.to_jsonable`, ``None`` as NaN."""
    if x is None:
        return math.nan
    return float(x)


def _opt_float(x: Any) -> float | None:
    return None if x is None else float(x)


def _opt_bool(x: Any) -> bool | None:
    return None if x is None else bool(x)


def _model_point(model: Mapping[str, float] | None) -> ModelPoint:
    return tuple(sorted((str(k), float(v)) for k, v in (model or {}).items()))


# ---------------------------------------------------------------------------------------------
# Model points and the study selection
# ---------------------------------------------------------------------------------------------
def model_points(cfg: ExperimentConfig) -> list[ModelPoint]:
    """Every model point of the sweep: ``cfg.model`` with each combination of ``sweep.model``.

    Examples
    --------
    >>> from experiments.config import parse_config
    >>> cfg = parse_config({"name": "a", "model": {"l": 0.5},
    ...                     "sweep": {"gamma": [0], "qdot0": [0.9], "model": {"m": [16, 18]}}})
    >>> model_points(cfg)
    [(('l', 0.5), ('m', 16.0)), (('l', 0.5), ('m', 18.0))]
    """
    names = list(cfg.sweep.model)
    combos = [
        dict(zip(names, v, strict=True))
        for v in itertools.product(*(cfg.sweep.model[n] for n in names))
    ] or [{}]
    return [_model_point({**cfg.model, **c}) for c in combos]


def _impact(cfg: ExperimentConfig) -> float:
    swept = cfg.sweep.qdot0
    if cfg.closed_loop is not None and cfg.closed_loop.qdot0 in swept:
        return cfg.closed_loop.qdot0
    if 0.9 in swept:
        return 0.9
    positive = [v for v in swept if v > 0]
    return max(positive) if positive else swept[0]


def _table2_group(cfg: ExperimentConfig) -> str | None:
    for part in (cfg.certificates, cfg.closed_loop):
        if part is not None:
            return part.fit
    names = [f.name for f in cfg.fits]
    if "table2" in names:
        return "table2"
    multi = [f.name for f in cfg.fits if len(f.qdot0) > 1]
    return multi[0] if multi else None


@dataclass(frozen=True)
class StudySelection:
    """The model point, δ, fit group and impact of the studies of a run.

    Attributes
    ----------
    model : ModelPoint
        The first model point of the sweep (``cfg.model`` if no model parameter is swept).
    delta : float
        The first δ of the sweep.
    fit_group : str or None
        The fit group of Table II, the certificates and the closed loop (``None`` if the config
        has no group fitted on more than one impact).
    impact : float
        The impact q̇0 of Figs. 4–7, 10, 11 [rad/s]: the closed-loop impact if it is swept,
        else 0.9 if swept, else the largest positive one.
    gammas : tuple of float
        The swept γ, increasing.
    """

    model: ModelPoint
    delta: float
    fit_group: str | None
    impact: float
    gammas: tuple[float, ...]

    @classmethod
    def of(cls, cfg: ExperimentConfig) -> StudySelection:
        """The selection of a config."""
        return cls(
            model=model_points(cfg)[0],
            delta=cfg.sweep.delta[0],
            fit_group=_table2_group(cfg),
            impact=_impact(cfg),
            gammas=tuple(sorted(set(cfg.sweep.gamma))),
        )

    @property
    def overrides(self) -> dict[str, float]:
        """The model point as keyword arguments of ``PendulumModel.with_params``."""
        return dict(self.model)

    def plant(self) -> PendulumModel:
        """The pendulum of the studies."""
        from ocp.model import PendulumModel

        return PendulumModel().with_params(**self.overrides)

    def case_id(self, gamma: float, qdot0: float) -> str:
        """Id of the case at ``(gamma, qdot0)`` of this model point and δ."""
        from experiments.sweep import case_id

        return case_id(gamma, qdot0, self.delta, self.overrides)

    def selects(self, record: FitRecord) -> bool:
        """Whether a fit belongs to this model point and δ."""
        return record.model == self.model and record.delta == self.delta

    def describe(self) -> str:
        """``"m = 16.5, δ = 0"``: the model overrides (none for Table I) and δ, for captions."""
        return ", ".join([*(f"{k} = {v:g}" for k, v in self.model), f"δ = {self.delta:g}"])


# ---------------------------------------------------------------------------------------------
# Fits of (14)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Gains:
    """The gains of the regulator (14): stiffness [N·m/rad] and damping [N·m·s/rad] per phase."""

    K1: float
    D1: float
    K2: float
    D2: float

    def as_list(self) -> list[float]:
        return [self.K1, self.D1, self.K2, self.D2]

    @classmethod
    def from_json(cls, data: Any) -> Gains | None:
        """From ``[K1, D1, K2, D2]`` or ``{"K1": …}``; ``None`` stays ``None``."""
        if data is None:
            return None
        if isinstance(data, Mapping):
            data = [data[k] for k in _GAIN_NAMES]
        return cls(*(_float(v) for v in data))


@dataclass(frozen=True)
class PhaseRecord:
    """The least-squares fit of one phase of (14) (see :class:`fitting.PhaseFit`)."""

    K: float
    D: float
    rms_residual: float
    ise: float
    r_squared: float
    t_span: tuple[float, float]
    duration: float
    n_nodes: int

    def to_json(self) -> dict[str, Any]:
        return {
            "K": self.K,
            "D": self.D,
            "rms_residual": self.rms_residual,
            "ise": self.ise,
            "r_squared": self.r_squared,
            "t_span": list(self.t_span),
            "duration": self.duration,
            "n_nodes": self.n_nodes,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any] | None) -> PhaseRecord | None:
        if d is None:
            return None
        lo, hi = d["t_span"]
        return cls(
            K=_float(d["K"]),
            D=_float(d["D"]),
            rms_residual=_float(d["rms_residual"]),
            ise=_float(d["ise"]),
            r_squared=_float(d["r_squared"]),
            t_span=(_float(lo), _float(hi)),
            duration=_float(d["duration"]),
            n_nodes=int(d["n_nodes"]),
        )


@dataclass(frozen=True)
class FitRecord:
    """The fit of (14) for one fit group, γ, δ and model point (one entry of ``fits.json``).

    A failed fit (a case not optimal or not computed, or the least squares refused the data)
    has ``status == "failed"``, the reason in ``message`` and ``gains`` ``None``.
    """

    group: str
    gamma: float
    delta: float
    model: ModelPoint
    qdot0: tuple[float, ...]
    method: str
    status: Literal["ok", "failed"]
    message: str
    gains: Gains | None = None
    rms_residual: float = math.nan
    trajectory_rms: float = math.nan
    quadrature: str | None = None
    t_switch: tuple[float, ...] = ()
    phase1: PhaseRecord | None = None
    phase2: PhaseRecord | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok" and self.gains is not None

    @classmethod
    def failed(
        cls,
        group: str,
        gamma: float,
        delta: float,
        model: ModelPoint,
        qdot0: Sequence[float],
        method: str,
        message: str,
    ) -> FitRecord:
        """A fit that could not be computed, with the reason."""
        return cls(
            group=group,
            gamma=gamma,
            delta=delta,
            model=model,
            qdot0=tuple(qdot0),
            method=method,
            status="failed",
            message=message,
        )

    @classmethod
    def from_fit(cls, group: str, model: ModelPoint, fit: RegulatorFit) -> FitRecord:
        """The record of a computed fit: "ok" only if the fit is usable (``fit.ok``)."""

        def phase(p: Any) -> PhaseRecord:
            return PhaseRecord(
                K=p.K,
                D=p.D,
                rms_residual=p.rms_residual,
                ise=p.ise,
                r_squared=p.r_squared,
                t_span=tuple(p.t_span),
                duration=p.duration,
                n_nodes=p.n_nodes,
            )

        return cls(
            group=group,
            gamma=float(fit.gamma),
            delta=float(fit.delta),
            model=model,
            qdot0=tuple(float(v) for v in fit.qdot0),
            method=fit.method,
            status="ok" if fit.ok else "failed",
            message=fit.message if fit.ok else f"{fit.status.value}: {fit.reason}",
            gains=Gains(fit.K1, fit.D1, fit.K2, fit.D2),
            rms_residual=fit.rms_residual,
            trajectory_rms=fit.trajectory_rms,
            quadrature=fit.quadrature,
            t_switch=tuple(float(t) for t in fit.t_switch),
            phase1=phase(fit.phase1),
            phase2=phase(fit.phase2),
        )

    def to_json(self) -> dict[str, Any]:
        g = self.gains
        out: dict[str, Any] = {
            "group": self.group,
            "gamma": self.gamma,
            "delta": self.delta,
            "model": dict(self.model),
            "qdot0": list(self.qdot0),
            "method": self.method,
            "status": self.status,
            "success": self.ok,
            "message": self.message,
        }
        out.update(dict(zip(_GAIN_NAMES, g.as_list() if g else [None] * 4, strict=True)))
        out.update(
            rms_residual=self.rms_residual,
            trajectory_rms=self.trajectory_rms,
            quadrature=self.quadrature,
            t_switch=list(self.t_switch),
            phase1=self.phase1.to_json() if self.phase1 else None,
            phase2=self.phase2.to_json() if self.phase2 else None,
        )
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> FitRecord:
        status = d["status"]
        if status not in ("ok", "failed"):
            raise ValueError(f"fits.json: status must be 'ok' or 'failed', got {status!r}")
        gains = Gains.from_json(d) if d.get("K1") is not None else None
        return cls(
            group=str(d["group"]),
            gamma=_float(d["gamma"]),
            delta=_float(d["delta"]),
            model=_model_point(d.get("model")),
            qdot0=tuple(_float(v) for v in d["qdot0"]),
            method=str(d["method"]),
            status=status,
            message=str(d.get("message") or ""),
            gains=gains,
            rms_residual=_float(d.get("rms_residual")),
            trajectory_rms=_float(d.get("trajectory_rms")),
            quadrature=d.get("quadrature"),
            t_switch=tuple(_float(t) for t in d.get("t_switch") or ()),
            phase1=PhaseRecord.from_json(d.get("phase1")),
            phase2=PhaseRecord.from_json(d.get("phase2")),
        )


def _parsed(name: str, parse: Callable[[], Any]) -> Any:
    """``parse()``, with a stored record that does not fit its class reported by file name."""
    try:
        return parse()
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(
            f"{name} does not hold the records of this version ({exc!r}): run "
            "'ankle run CONFIG --out DIR --resume' to redo the analysis"
        ) from None


def write_fits(store: RunStore, fits: Iterable[FitRecord]) -> None:
    """``fits.json``."""
    store.write_json("fits.json", [to_jsonable(f.to_json()) for f in fits])


def read_fits(store: RunStore) -> list[FitRecord] | None:
    """The records of ``fits.json``; ``None`` if the analysis did not write it."""
    data = store.read_json("fits.json")
    if data is None:
        return None
    return _parsed("fits.json", lambda: [FitRecord.from_json(d) for d in data])


# ---------------------------------------------------------------------------------------------
# Stability certificates
# ---------------------------------------------------------------------------------------------
#: keys of a certificate's summary that :class:`CheckRecord` holds in typed fields
_CHECK_KEYS = (
    "status",
    "margin",
    "reason",
    "certified",
    "verdict",
    "tmin",
    "growth",
    "rate_bound",
    "covers_switching",
)
CHECK_NAMES = (
    "quadratic",
    "parameter_dependent",
    "piecewise_quadratic",
    "state_dependent_exact",
    "arbitrary_switching_exact",
)


@dataclass(frozen=True)
class CheckRecord:
    """One certificate of one gain set (see :mod:`stability`).

    ``certified`` is set for the LMI certificates, ``verdict`` for the exact planar ones;
    ``tmin``, ``growth``, ``rate_bound`` and ``covers_switching`` are ``None`` where that
    certificate has no such number. ``details`` keeps the remaining entries of its summary.
    """

    status: str
    margin: float
    reason: str
    certified: bool | None = None
    verdict: str | None = None
    tmin: float | None = None
    growth: float | None = None
    rate_bound: float | None = None
    covers_switching: bool | None = None
    details: Mapping[str, Any] = field(default_factory=dict)

    @property
    def decided(self) -> bool:
        """Whether the check answered (certified or not) rather than failing to run."""
        return self.status in ("certified", "not certified")

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"status": self.status, "margin": self.margin, "reason": self.reason}
        for k in _CHECK_KEYS[3:]:
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        return {**out, **self.details}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> CheckRecord:
        return cls(
            status=str(d["status"]),
            margin=_float(d.get("margin")),
            reason=str(d.get("reason") or ""),
            certified=_opt_bool(d.get("certified")),
            verdict=d.get("verdict"),
            tmin=_opt_float(d.get("tmin")),
            growth=_opt_float(d.get("growth")),
            rate_bound=_opt_float(d.get("rate_bound")),
            covers_switching=_opt_bool(d.get("covers_switching")),
            details=from_jsonable({k: v for k, v in d.items() if k not in _CHECK_KEYS}),
        )


@dataclass(frozen=True)
class GainSetRecord:
    """Every certificate of one gain set of (14)."""

    label: str
    gains: Gains | None
    quadratic: CheckRecord
    parameter_dependent: CheckRecord
    piecewise_quadratic: CheckRecord
    state_dependent_exact: CheckRecord
    arbitrary_switching_exact: CheckRecord
    cqlf_exact: bool
    cqlf_exact_margin: float
    findings: tuple[str, ...] = ()

    @property
    def gamma(self) -> float | None:
        """γ of the gain set, if its label is a number."""
        try:
            return float(self.label)
        except ValueError:
            return None

    def checks(self) -> dict[str, CheckRecord]:
        return {n: getattr(self, n) for n in CHECK_NAMES}

    def to_json(self) -> dict[str, Any]:
        return {
            "gains": dict(zip(_GAIN_NAMES, self.gains.as_list(), strict=True))
            if self.gains
            else None,
            **{n: c.to_json() for n, c in self.checks().items()},
            "cqlf_exact": self.cqlf_exact,
            "cqlf_exact_margin": self.cqlf_exact_margin,
            "findings": list(self.findings),
        }

    @classmethod
    def from_json(cls, label: str, d: Mapping[str, Any]) -> GainSetRecord:
        return cls(
            label=label,
            gains=Gains.from_json(d.get("gains")),
            **{n: CheckRecord.from_json(d[n]) for n in CHECK_NAMES},
            cqlf_exact=bool(d["cqlf_exact"]),
            cqlf_exact_margin=_float(d.get("cqlf_exact_margin")),
            findings=tuple(d.get("findings") or ()),
        )


@dataclass(frozen=True)
class ExpectationRecord:
    """The outcome of one expectation on the certificates of a family of gain sets."""

    expectation: str
    passed: bool
    message: str
    selected: tuple[str, ...] = ()
    failures: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        return {
            "expectation": self.expectation,
            "passed": self.passed,
            "message": self.message,
            "selected": list(self.selected),
            "failures": list(self.failures),
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> ExpectationRecord:
        return cls(
            expectation=str(d["expectation"]),
            passed=bool(d["passed"]),
            message=str(d.get("message") or ""),
            selected=tuple(d.get("selected") or ()),
            failures=tuple(d.get("failures") or ()),
        )


@dataclass(frozen=True)
class CertificateSet:
    """The certificates of a family of gain sets (one per γ) and their expectations."""

    rate_bound: float
    gain_sets: tuple[GainSetRecord, ...]
    expectations: tuple[ExpectationRecord, ...]
    passed: bool

    @classmethod
    def from_sweep(cls, sweep: SweepReport) -> CertificateSet:
        """From :func:`stability.certify_gain_sets` (through its JSON summary)."""
        return cls.from_json(sweep.summary())

    def to_json(self) -> dict[str, Any]:
        return {
            "rate_bound": self.rate_bound,
            "gain_sets": {g.label: g.to_json() for g in self.gain_sets},
            "expectations": [e.to_json() for e in self.expectations],
            "passed": self.passed,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any] | None) -> CertificateSet | None:
        if d is None:
            return None
        sets = [GainSetRecord.from_json(str(k), v) for k, v in (d.get("gain_sets") or {}).items()]
        sets.sort(key=lambda g: (g.gamma is None, g.gamma or 0.0, g.label))
        return cls(
            rate_bound=_float(d.get("rate_bound")),
            gain_sets=tuple(sets),
            expectations=tuple(ExpectationRecord.from_json(e) for e in d.get("expectations") or ()),
            passed=bool(d["passed"]),
        )


@dataclass(frozen=True)
class CertificatesRecord:
    """``certificates.json``: the fitted gains and the paper's gains, with the expectations.

    ``fitted`` is ``None`` (and ``passed`` false, with the reason in ``message``) when the fit
    group has no successful fit; ``paper`` is ``None`` when the config lists no paper gains.
    """

    fit_group: str
    fitted: CertificateSet | None
    paper: CertificateSet | None
    passed: bool
    message: str = ""

    @property
    def expectations_passed(self) -> bool | None:
        """Whether every expectation holds; ``None`` if there were none to check.

        Nothing certified (no successful fit) counts as failed.
        """
        n = sum(len(s.expectations) for s in (self.fitted, self.paper) if s is not None)
        if self.fitted is not None and n == 0:
            return None
        return self.passed

    def to_json(self) -> dict[str, Any]:
        return {
            "fit_group": self.fit_group,
            "fitted": self.fitted.to_json() if self.fitted else None,
            "paper": self.paper.to_json() if self.paper else None,
            "passed": self.passed,
            "message": self.message,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> CertificatesRecord:
        return cls(
            fit_group=str(d["fit_group"]),
            fitted=CertificateSet.from_json(d["fitted"]),
            paper=CertificateSet.from_json(d.get("paper")),
            passed=bool(d["passed"]),
            message=str(d.get("message") or ""),
        )


def write_certificates(store: RunStore, record: CertificatesRecord) -> None:
    """``certificates.json``."""
    store.write_json("certificates.json", to_jsonable(record.to_json()))


def read_certificates(store: RunStore) -> CertificatesRecord | None:
    """The record of ``certificates.json``; ``None`` if the analysis did not write it."""
    data = store.read_json("certificates.json")
    if not data:
        return None
    return _parsed("certificates.json", lambda: CertificatesRecord.from_json(data))


# ---------------------------------------------------------------------------------------------
# Closed loop
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ClosedLoopRecord:
    """One simulation of the plant under the fitted regulator (14) (Figs. 10, 11).

    The metrics are those of :class:`fitting.SimulationMetrics`; ``saturated`` and
    ``nonlinear`` say how the loop was simulated.
    """

    gamma: float
    qdot0: float
    gains: Gains
    saturated: bool
    nonlinear: bool
    status: str
    message: str
    peak_torque: float
    peak_power: float
    settling_time: float
    max_x_cop: float
    min_x_cop: float
    max_x_com: float
    cost: float
    cost_tail: float
    gap: float
    tipped: bool
    settled: bool
    fell: bool
    recovered: bool
    cop_left_support: bool
    n_switches: int
    t_switch: tuple[float, ...]

    @property
    def key(self) -> str:
        """Prefix of this simulation's arrays in ``closed_loop.npz``."""
        return f"g{self.gamma:g}"

    @classmethod
    def from_simulation(
        cls, sim: ClosedLoopResult, *, gamma: float, saturated: bool, nonlinear: bool
    ) -> ClosedLoopRecord:
        m = sim.metrics
        return cls(
            gamma=gamma,
            qdot0=float(sim.qdot0),
            gains=Gains(*(float(g) for g in sim.gains.as_tuple())),
            saturated=saturated,
            nonlinear=nonlinear,
            status=sim.status.value,
            message=sim.message,
            peak_torque=m.peak_torque,
            peak_power=m.peak_power,
            settling_time=m.settling_time,
            max_x_cop=m.max_x_cop,
            min_x_cop=m.min_x_cop,
            max_x_com=m.max_x_com,
            cost=m.cost,
            cost_tail=m.cost_tail,
            gap=m.gap,
            tipped=bool(m.tipped),
            settled=bool(m.settled),
            fell=bool(m.fell),
            recovered=bool(m.recovered),
            cop_left_support=bool(m.cop_left_support),
            n_switches=int(m.n_switches),
            # enough switches to draw; a chattering loop can have thousands
            t_switch=tuple(float(t) for t in sim.t_switch[:100]),
        )

    def to_json(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out.update(gains=self.gains.as_list(), t_switch=list(self.t_switch))
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> ClosedLoopRecord:
        floats = (
            "gamma",
            "qdot0",
            "peak_torque",
            "peak_power",
            "settling_time",
            "max_x_cop",
            "min_x_cop",
            "max_x_com",
            "cost",
            "cost_tail",
            "gap",
        )
        flags = (
            "saturated",
            "nonlinear",
            "tipped",
            "settled",
            "fell",
            "recovered",
            "cop_left_support",
        )
        return cls(
            gains=Gains.from_json(d["gains"]),
            status=str(d["status"]),
            message=str(d.get("message") or ""),
            n_switches=int(d["n_switches"]),
            t_switch=tuple(_float(t) for t in d.get("t_switch") or ()),
            **{k: _float(d[k]) for k in floats},
            **{k: bool(d[k]) for k in flags},
        )


def write_closed_loop(
    store: RunStore, arrays: dict[str, np.ndarray], records: Iterable[ClosedLoopRecord]
) -> None:
    """``closed_loop.npz``: the arrays of every simulation, the records as its metadata."""
    store.write_arrays("closed_loop.npz", arrays, meta=[to_jsonable(r.to_json()) for r in records])


def read_closed_loop(
    store: RunStore,
) -> tuple[dict[str, np.ndarray], list[ClosedLoopRecord]] | None:
    """Arrays and records of ``closed_loop.npz``; ``None`` if the analysis did not write it."""
    got = store.read_arrays("closed_loop.npz")
    if got is None:
        return None
    arrays, meta = got
    return arrays, _parsed(
        "closed_loop.npz", lambda: [ClosedLoopRecord.from_json(d) for d in meta or ()]
    )
