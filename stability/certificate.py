"""All certificates of one gain set, sweeps over gain sets, and checked expectations.

:class:`Certifier` builds the three LMIs once (DPP) and runs every certificate of the package on a
gain set; :func:`certify_gain_sets` does it for a sweep and checks expectations written in a small
language (:class:`Expectation`), which is what ``ankle certify CONFIG`` calls.
"""

from __future__ import annotations

import json
import math
import operator
import re
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ocp.model import PendulumModel
from stability._core import (
    Certificate,
    GainsLike,
    Status,
    SwitchedLoop,
    Verdict,
    _encode,
    gamma_of_label,
)
from stability._lmi import (
    DEFAULT_KAPPA,
    DEFAULT_MARGIN_TOL,
    ParameterDependentCertificate,
    ParameterDependentLMI,
    PiecewiseQuadraticCertificate,
    PiecewiseQuadraticLMI,
    QuadraticCertificate,
    QuadraticStabilityLMI,
    check_rate_bound,
)
from stability._planar import (
    ArbitrarySwitchingAnalysis,
    CQLFTest,
    StateDependentAnalysis,
    arbitrary_switching_exact,
    shorten_narendra,
    state_dependent_exact,
)

__all__ = [
    "CERTIFICATE_NAMES",
    "CertificationReport",
    "Certifier",
    "Expectation",
    "ExpectationOutcome",
    "SweepReport",
    "certify",
    "certify_gain_sets",
    "gamma_of_label",
]

#: Names of the certificates in a :class:`CertificationReport` (and in the expectation language).
CERTIFICATE_NAMES = (
    "quadratic",
    "cqlf_exact",
    "parameter_dependent",
    "piecewise_quadratic",
    "state_dependent_exact",
    "arbitrary_switching_exact",
)
_VERDICT_NAMES = ("state_dependent_exact", "arbitrary_switching_exact")


@dataclass(frozen=True, eq=False)
class CertificationReport:
    """Every certificate of the package for one gain set.

    Attributes
    ----------
    loop : SwitchedLoop
        The modes (and gains) certified.
    rate_bound : float
        ``nu`` used by the parameter-dependent certificate [1/s].
    quadratic : QuadraticCertificate
        1. Quadratic stability LMI (quadstab semantics).
    cqlf_exact : CQLFTest
        2. Shorten–Narendra: does a common quadratic Lyapunov function exist?
    parameter_dependent : ParameterDependentCertificate
        3. Parameter-dependent Lyapunov function (pdlstab semantics).
    piecewise_quadratic : PiecewiseQuadraticCertificate
        4. Piecewise-quadratic Lyapunov function for the law (14).
    state_dependent_exact : StateDependentAnalysis
        5a. Exact return map of the law (14).
    arbitrary_switching_exact : ArbitrarySwitchingAnalysis
        5b. Exact worst case under arbitrary switching.
    findings : tuple of str
        Cross-checks between the certificates, in words (disagreements, what is not covered).
    """

    loop: SwitchedLoop
    rate_bound: float
    quadratic: QuadraticCertificate
    cqlf_exact: CQLFTest
    parameter_dependent: ParameterDependentCertificate
    piecewise_quadratic: PiecewiseQuadraticCertificate
    state_dependent_exact: StateDependentAnalysis
    arbitrary_switching_exact: ArbitrarySwitchingAnalysis
    findings: tuple[str, ...] = ()

    def __getitem__(self, name: str) -> Certificate:
        if name not in CERTIFICATE_NAMES:
            raise KeyError(f"unknown certificate {name!r}; known: {list(CERTIFICATE_NAMES)}")
        return getattr(self, name)

    def summary(self) -> dict[str, Any]:
        """The JSON object printed by ``ankle certify --gains ... --json``.

        Keys ``quadratic`` (``certified``, ``tmin``), ``cqlf_exact`` (bool),
        ``parameter_dependent`` (``certified``, ``rate_bound``, ``covers_switching``),
        ``piecewise_quadratic`` (``certified``), ``state_dependent_exact`` (``verdict``),
        ``arbitrary_switching_exact`` (``verdict``, ``growth``), each with ``status``, ``margin``
        and ``reason`` as well; non-finite numbers are the strings ``"nan"``, ``"inf"``.
        """
        q, c, p = self.quadratic, self.cqlf_exact, self.parameter_dependent
        w, s = self.piecewise_quadratic, self.state_dependent_exact
        a = self.arbitrary_switching_exact
        gains = None
        if self.loop.gains is not None:
            gains = dict(zip(("K1", "D1", "K2", "D2"), self.loop.gains, strict=True))

        def common(cert: Certificate) -> dict[str, Any]:
            return {"status": cert.status.value, "margin": cert.margin, "reason": cert.reason}

        out = {
            "gains": gains,
            "quadratic": {"certified": q.certified, "tmin": q.tmin, "kappa": q.kappa, **common(q)},
            "cqlf_exact": c.exists,
            "cqlf_exact_margin": c.margin,
            "parameter_dependent": {
                "certified": p.certified,
                "rate_bound": p.rate_bound,
                "covers_switching": p.covers_switching,
                "tmin": p.tmin,
                **common(p),
            },
            "piecewise_quadratic": {"certified": w.certified, "tmin": w.tmin, **common(w)},
            "state_dependent_exact": {
                "verdict": s.verdict.value,
                "growth": s.growth,
                "ratios": list(s.ratios),
                **common(s),
            },
            "arbitrary_switching_exact": {
                "verdict": a.verdict.value,
                "growth": a.growth,
                "log_growth": a.log_growth,
                "direction": a.direction,
                **common(a),
            },
            "findings": list(self.findings),
        }
        return _encode(out)

    def to_dict(self) -> dict[str, Any]:
        """Full serialisation (every certificate with its matrices); see :meth:`from_dict`."""
        out: dict[str, Any] = {"loop": self.loop.to_dict(), "rate_bound": _encode(self.rate_bound)}
        for name in CERTIFICATE_NAMES:
            out[name] = getattr(self, name).to_dict()
        out["findings"] = list(self.findings)
        return out

    def to_json(self, **kwargs: Any) -> str:
        """Strict JSON of :meth:`to_dict`."""
        return json.dumps(self.to_dict(), allow_nan=False, **kwargs)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> CertificationReport:
        """Inverse of :meth:`to_dict`."""
        certs = {name: Certificate.from_dict(data[name]) for name in CERTIFICATE_NAMES}
        return cls(
            loop=SwitchedLoop.from_dict(data["loop"]),
            rate_bound=float(data["rate_bound"]),
            findings=tuple(data.get("findings", ())),
            **certs,
        )

    @classmethod
    def from_json(cls, text: str) -> CertificationReport:
        """Inverse of :meth:`to_json`."""
        return cls.from_dict(json.loads(text))


def _findings(r: dict[str, Certificate], rate_bound: float) -> tuple[str, ...]:
    q, c, p = r["quadratic"], r["cqlf_exact"], r["parameter_dependent"]
    s, a = r["state_dependent_exact"], r["arbitrary_switching_exact"]
    out: list[str] = []
    if c.status is Status.NOT_STABILIZING:
        return (f"no certificate was attempted: {q.reason}",)
    if q.certified and not c.exists:
        out.append(
            "CONTRADICTION: the quadratic LMI returned a verified P but Shorten–Narendra says no "
            f"CQLF exists (margin {c.margin:.3g}); numerically at the boundary"
        )
    elif c.exists and not q.certified:
        out.append(
            f"the quadratic LMI did not certify ({q.status.value}) although a CQLF exists "
            "(Shorten–Narendra); the exact test wins"
        )
    elif not c.exists:
        out.append(
            "no common quadratic Lyapunov function exists (Shorten–Narendra), and the LMI agrees"
        )
    if p.certified and not p.covers_switching:
        msg = (
            f"the parameter-dependent certificate (nu = {rate_bound:g} 1/s) holds but does not "
            "cover switching"
        )
        if a.verdict is Verdict.UNSTABLE:
            msg += (
                f"; arbitrary switching is in fact unstable (worst-case growth {a.growth:.4g} "
                "per rotation), so polyquadratic stability does not imply stability under "
                "switching"
            )
        out.append(msg)
    if not c.exists and a.verdict is Verdict.STABLE:
        out.append(
            f"no CQLF exists, yet arbitrary switching is stable (worst-case growth "
            f"{a.growth:.4g} per rotation): quadratic stability is only sufficient"
        )
    if s.verdict is Verdict.STABLE and a.verdict is Verdict.UNSTABLE:
        out.append(
            "the state-dependent law (14) is stable, but switching driven by other causes "
            "(noise on qdot) can diverge"
        )
    return tuple(out)


class Certifier:
    """Runs every certificate of the package; the LMIs are built once and re-solved (DPP).

    Parameters
    ----------
    kappa : float
        Bound on cond(P) for the three LMIs.
    margin_tol : float
        Margin the numpy verification requires.
    solver : str
        cvxpy solver (Clarabel by default).
    solver_options : mapping, optional
        Passed to :meth:`cvxpy.Problem.solve`.
    simulate : bool
        Confirm the exact analyses by simulation.
    model : PendulumModel, optional
        Plant used when gains are given (Table I by default).

    Examples
    --------
    >>> certifier = Certifier()
    >>> report = certifier.certify((108.76, 9.902, 58.118, 5.865))
    >>> report.quadratic.certified, report.cqlf_exact.exists, report.parameter_dependent.certified
    (False, False, True)
    """

    def __init__(
        self,
        *,
        kappa: float = DEFAULT_KAPPA,
        margin_tol: float = DEFAULT_MARGIN_TOL,
        solver: str = "CLARABEL",
        solver_options: Mapping[str, Any] | None = None,
        simulate: bool = True,
        model: PendulumModel | None = None,
    ) -> None:
        opts = dict(
            kappa=kappa, margin_tol=margin_tol, solver=solver, solver_options=solver_options
        )
        self.quadratic = QuadraticStabilityLMI(**opts)
        self.parameter_dependent = ParameterDependentLMI(**opts)
        self.piecewise_quadratic = PiecewiseQuadraticLMI(**opts)
        self.simulate = bool(simulate)
        if model is not None and not isinstance(model, PendulumModel):
            raise ValueError(f"model must be a PendulumModel, got {type(model).__name__}")
        self.model = PendulumModel() if model is None else model

    def loop(self, gains: SwitchedLoop | GainsLike | Sequence[float]) -> SwitchedLoop:
        """``gains`` as a :class:`SwitchedLoop`.

        ``gains`` is a loop, an object with ``K1, D1, K2, D2`` attributes (such as
        ``fitting.SwitchedGains``) or 4 numbers ``(K1, D1, K2, D2)``.
        """
        if isinstance(gains, SwitchedLoop):
            return gains
        if isinstance(gains, GainsLike):
            return SwitchedLoop.of(gains, model=self.model)
        try:
            values = None if isinstance(gains, str | bytes) else tuple(gains)
        except TypeError:
            values = None
        if values is None or len(values) != 4:
            raise ValueError(f"gains must be a sequence (K1, D1, K2, D2), got {gains!r}")
        return SwitchedLoop.from_gains(*values, model=self.model)

    def certify(
        self, gains: SwitchedLoop | GainsLike | Sequence[float], rate_bound: float = 0.0
    ) -> CertificationReport:
        """All certificates for one gain set.

        Parameters
        ----------
        gains : SwitchedLoop, SwitchedGains or (K1, D1, K2, D2)
            The switched loop, or the gains of eq. (14) [N·m/rad, N·m·s/rad] as an object with
            ``K1, D1, K2, D2`` attributes or a sequence.
        rate_bound : float
            ``nu`` for the parameter-dependent certificate [1/s]; 0 = frozen parameter
            (pdlstab), ``math.inf`` = quadratic stability.

        Returns
        -------
        CertificationReport

        Raises
        ------
        ValueError
            On non-finite gains, wrong shapes or a bad ``rate_bound``.
        """
        nu = check_rate_bound(rate_bound)
        loop = self.loop(gains)
        r: dict[str, Certificate] = {
            "quadratic": self.quadratic.solve(loop),
            "cqlf_exact": shorten_narendra(loop),
            "parameter_dependent": self.parameter_dependent.solve(loop, nu),
            "piecewise_quadratic": self.piecewise_quadratic.solve(loop),
            "state_dependent_exact": state_dependent_exact(loop, simulate=self.simulate),
            "arbitrary_switching_exact": arbitrary_switching_exact(loop, simulate=self.simulate),
        }
        return CertificationReport(loop=loop, rate_bound=nu, findings=_findings(r, nu), **r)


def certify(
    K1: float | GainsLike,
    D1: float | None = None,
    K2: float | None = None,
    D2: float | None = None,
    *,
    rate_bound: float = 0.0,
    model: PendulumModel | None = None,
    **settings: Any,
) -> CertificationReport:
    """One call: every certificate of the package for the gains of eq. (14).

    Parameters
    ----------
    K1, D1, K2, D2 : float
        Gains of the two modes [N·m/rad, N·m·s/rad]; or ``K1`` alone is an object with the four
        gains as attributes (``fitting.SwitchedGains``).
    rate_bound : float
        ``nu`` for the parameter-dependent certificate [1/s].
    model : PendulumModel, optional
        Plant (Table I by default).
    **settings
        Keyword arguments of :class:`Certifier` (``kappa``, ``margin_tol``, ``solver``...).

    Returns
    -------
    CertificationReport

    Examples
    --------
    >>> r = certify(115.088, 10.36, 76.86, 18.67)
    >>> r.quadratic.certified, r.state_dependent_exact.verdict.value
    (True, 'stable')
    """
    rest = (D1, K2, D2)
    if isinstance(K1, GainsLike) and rest == (None, None, None):
        gains: GainsLike | tuple = K1
    elif any(v is None for v in rest) or isinstance(K1, GainsLike):
        raise ValueError(
            "certify takes K1, D1, K2, D2 as four numbers or one object with those "
            f"attributes, got K1={K1!r}, D1={D1!r}, K2={K2!r}, D2={D2!r}"
        )
    else:
        gains = (K1, D1, K2, D2)
    return Certifier(model=model, **settings).certify(gains, rate_bound)


# -- expectations ------------------------------------------------------------------------------

_OPS = {
    "<=": operator.le,
    ">=": operator.ge,
    "<": operator.lt,
    ">": operator.gt,
    "==": operator.eq,
    "!=": operator.ne,
}
_CLAUSE = re.compile(r"^\s*gamma\s*(<=|>=|==|!=|<|>)\s*(\S+)\s*$")
_EXPECTATION_KEYS = ("certificate", "certified", "verdict", "where")


@dataclass(frozen=True)
class Expectation:
    """A statement about a sweep that CI checks, e.g. "quadratic: certified for gamma <= 600".

    Written as a mapping::

        {"certificate": "quadratic", "certified": True, "where": "gamma <= 600"}
        {"certificate": "arbitrary_switching_exact", "verdict": "stable"}

    Parameters
    ----------
    certificate : str
        One of :data:`CERTIFICATE_NAMES`.
    certified : bool, optional
        Expected ``certified`` flag (for ``cqlf_exact``: whether a CQLF exists).
    verdict : Verdict, optional
        Expected verdict; only for ``state_dependent_exact`` and ``arbitrary_switching_exact``.
        Exactly one of ``certified`` and ``verdict`` is given.
    where : str
        Which gain sets the statement is about: ``"all"`` (default) or comparisons of ``gamma``
        joined by ``and``, e.g. ``"gamma >= 100 and gamma <= 600"``. Operators ``< <= > >= ==
        !=``. ``gamma`` is the key of the gain set, which must then be a number.

    Notes
    -----
    An expectation that selects no gain set fails (a vacuous statement is a configuration
    mistake, not a pass).
    """

    certificate: str
    certified: bool | None = None
    verdict: Verdict | None = None
    where: str = "all"
    clauses: tuple[tuple[str, float], ...] = field(default=(), repr=False)

    def __post_init__(self) -> None:
        if self.certificate not in CERTIFICATE_NAMES:
            raise ValueError(
                f"expectation: unknown certificate {self.certificate!r}; "
                f"known: {list(CERTIFICATE_NAMES)}"
            )
        if (self.certified is None) == (self.verdict is None):
            raise ValueError(
                f"expectation on {self.certificate!r}: give exactly one of 'certified' and "
                "'verdict'"
            )
        if self.certified is not None and not isinstance(self.certified, bool):
            raise ValueError(
                f"expectation on {self.certificate!r}: 'certified' must be true or false, got "
                f"{self.certified!r}"
            )
        if self.verdict is not None:
            if self.certificate not in _VERDICT_NAMES:
                raise ValueError(
                    f"expectation on {self.certificate!r}: 'verdict' applies only to "
                    f"{list(_VERDICT_NAMES)}; use 'certified'"
                )
            if not isinstance(self.verdict, Verdict):
                try:
                    object.__setattr__(self, "verdict", Verdict(self.verdict))
                except ValueError:
                    raise ValueError(
                        f"expectation on {self.certificate!r}: verdict must be one of "
                        f"{[v.value for v in Verdict]}, got {self.verdict!r}"
                    ) from None
        object.__setattr__(self, "clauses", self._parse_where(self.where))

    @staticmethod
    def _parse_where(where: Any) -> tuple[tuple[str, float], ...]:
        if not isinstance(where, str) or not where.strip():
            raise ValueError(f"expectation: 'where' must be a non-empty string, got {where!r}")
        if where.strip() == "all":
            return ()
        clauses = []
        for part in re.split(r"\band\b", where):
            m = _CLAUSE.match(part)
            if m is None:
                raise ValueError(
                    f"expectation: cannot read {part.strip()!r} in where={where!r}; expected "
                    "'all' or 'gamma <op> <number>' clauses joined by 'and' "
                    f"(<op> one of {list(_OPS)})"
                )
            op, num = m.groups()
            try:
                value = float(num)
            except ValueError:
                raise ValueError(
                    f"expectation: {num!r} in where={where!r} is not a number"
                ) from None
            if not math.isfinite(value):
                raise ValueError(f"expectation: {num!r} in where={where!r} is not finite")
            clauses.append((op, value))
        return tuple(clauses)

    @classmethod
    def from_mapping(cls, spec: Any, *, index: int | None = None) -> Expectation:
        """Parse one expectation from a mapping (as read from YAML/JSON).

        Raises
        ------
        ValueError
            If ``spec`` is not a mapping, has unknown keys, or a value is invalid.
        """
        where = "" if index is None else f" {index}"
        if isinstance(spec, Expectation):
            return spec
        if not isinstance(spec, Mapping):
            raise ValueError(f"expectation{where} must be a mapping, got {spec!r}")
        unknown = sorted(set(spec) - set(_EXPECTATION_KEYS))
        if unknown:
            raise ValueError(
                f"expectation{where}: unknown key(s) {unknown}; allowed: {list(_EXPECTATION_KEYS)}"
            )
        if "certificate" not in spec:
            raise ValueError(f"expectation{where}: missing 'certificate'")
        return cls(
            certificate=spec["certificate"],
            certified=spec.get("certified"),
            verdict=spec.get("verdict"),
            where=spec.get("where", "all"),
        )

    def selects(self, label: Hashable) -> bool:
        """Whether the gain set with key ``label`` is covered by ``where``."""
        if not self.clauses:
            return True
        gamma = gamma_of_label(label)
        if gamma is None:
            raise ValueError(
                f"expectation where={self.where!r} compares gamma, but gain set {label!r} has no "
                "numeric gamma (use numbers as gain-set keys)"
            )
        return all(_OPS[op](gamma, value) for op, value in self.clauses)

    def describe(self) -> str:
        """The expectation in words, e.g. ``"quadratic: certified = True where gamma <= 600"``."""
        want = (
            f"certified = {self.certified}"
            if self.certified is not None
            else f"verdict = {self.verdict.value}"
        )
        return f"{self.certificate}: {want} where {self.where}"

    def actual(self, report: CertificationReport) -> bool | Verdict:
        """The value the expectation is about, read from ``report``."""
        cert = report[self.certificate]
        if self.verdict is not None:
            return cert.verdict
        return cert.certified

    def expected(self) -> bool | Verdict:
        """The value the expectation requires."""
        return self.certified if self.certified is not None else self.verdict


@dataclass(frozen=True)
class ExpectationOutcome:
    """Result of checking one :class:`Expectation` against a sweep."""

    expectation: Expectation
    passed: bool
    selected: tuple[str, ...]
    failures: tuple[str, ...]
    message: str


@dataclass(frozen=True, eq=False)
class SweepReport:
    """Certificates of every gain set of a sweep and the outcome of each expectation.

    Attributes
    ----------
    reports : dict
        Gain-set key (gamma or label) -> :class:`CertificationReport`, in the given order.
    outcomes : tuple of ExpectationOutcome
    rate_bound : float
    """

    reports: dict[Hashable, CertificationReport]
    outcomes: tuple[ExpectationOutcome, ...]
    rate_bound: float

    @property
    def passed(self) -> bool:
        """True iff every expectation holds."""
        return all(o.passed for o in self.outcomes)

    def summary(self) -> dict[str, Any]:
        """JSON object of ``ankle certify CONFIG --json``."""
        return _encode(
            {
                "rate_bound": self.rate_bound,
                "gain_sets": {str(k): r.summary() for k, r in self.reports.items()},
                "expectations": [
                    {
                        "expectation": o.expectation.describe(),
                        "passed": o.passed,
                        "selected": list(o.selected),
                        "failures": list(o.failures),
                        "message": o.message,
                    }
                    for o in self.outcomes
                ],
                "passed": self.passed,
            }
        )


def _check(
    expectation: Expectation, reports: Mapping[Hashable, CertificationReport]
) -> ExpectationOutcome:
    selected, failures = [], []
    want = expectation.expected()
    for label, report in reports.items():
        if not expectation.selects(label):
            continue
        selected.append(str(label))
        got = expectation.actual(report)
        if got != want:
            cert = report[expectation.certificate]
            shown = got.value if isinstance(got, Verdict) else got
            failures.append(f"{label}: got {shown} ({cert.status.value}: {cert.reason})")
    if not selected:
        return ExpectationOutcome(
            expectation, False, (), (), f"FAILED {expectation.describe()}: selects no gain set"
        )
    ok = not failures
    msg = (
        f"{'ok' if ok else 'FAILED'} {expectation.describe()} "
        f"({len(selected) - len(failures)}/{len(selected)} gain sets)"
    )
    return ExpectationOutcome(expectation, ok, tuple(selected), tuple(failures), msg)


def certify_gain_sets(
    gain_sets: Mapping[Hashable, GainsLike | Sequence[float]],
    *,
    rate_bound: float = 0.0,
    expectations: Sequence[Mapping[str, Any] | Expectation] = (),
    model: PendulumModel | None = None,
    certifier: Certifier | None = None,
    on_progress: Callable[[int, int], None] | None = None,
) -> SweepReport:
    """Certify every gain set of a sweep and check the stated expectations.

    The LMIs are built once (by one :class:`Certifier`) and re-solved for each gain set.

    Parameters
    ----------
    gain_sets : mapping
        Key (gamma, or a label) -> ``(K1, D1, K2, D2)`` [N·m/rad, N·m·s/rad], as a sequence or
        an object with those attributes (``fitting.SwitchedGains``).
    rate_bound : float
        ``nu`` for the parameter-dependent certificate [1/s].
    expectations : sequence of mapping or Expectation
        See :class:`Expectation`, e.g. ``{"certificate": "quadratic", "certified": True,
        "where": "gamma <= 600"}``.
    model : PendulumModel, optional
        Plant (Table I by default); ignored if ``certifier`` is given.
    certifier : Certifier, optional
        Reuse an existing certifier (and its compiled LMIs).
    on_progress : callable, optional
        Called as ``on_progress(done, total)`` before the first gain set is certified and after
        each one (a progress bar's hook).

    Returns
    -------
    SweepReport
        ``passed`` is False if any expectation fails.

    Raises
    ------
    ValueError
        On an empty or malformed ``gain_sets``, bad gains, or a malformed expectation.

    Examples
    --------
    >>> sweep = certify_gain_sets(
    ...     {100: (115.088, 10.36, 76.86, 18.67), 700: (108.76, 9.902, 58.118, 5.865)},
    ...     expectations=[{"certificate": "quadratic", "certified": True,
    ...                    "where": "gamma <= 600"}])
    >>> sweep.passed
    True
    """
    if not isinstance(gain_sets, Mapping) or not gain_sets:
        raise ValueError(f"gain_sets must be a non-empty mapping, got {gain_sets!r}")
    parsed = tuple(Expectation.from_mapping(e, index=i) for i, e in enumerate(expectations, 1))
    certifier = Certifier(model=model) if certifier is None else certifier
    nu = check_rate_bound(rate_bound)
    loops = {}
    for label, gains in gain_sets.items():
        try:
            loops[label] = certifier.loop(gains)
        except ValueError as exc:
            raise ValueError(f"gain set {label!r}: {exc}") from None
    for e in parsed:  # reject where-clauses that cannot be evaluated before solving anything
        for label in loops:
            e.selects(label)
    reports = {}
    for label, loop in loops.items():
        if on_progress is not None:
            on_progress(len(reports), len(loops))
        reports[label] = certifier.certify(loop, nu)
    if on_progress is not None:
        on_progress(len(reports), len(loops))
    outcomes = tuple(_check(e, reports) for e in parsed)
    return SweepReport(reports=reports, outcomes=outcomes, rate_bound=nu)
