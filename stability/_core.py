"""Shared vocabulary of the stability certificates: statuses, the switched loop, result base class.

The switched loop of eq. (15) is ``xdot = A_i x`` with ``A_i = A + B [K_i, D_i]`` (``u = K q + D
qdot`` in the paper's sign). Every certificate of this package is a frozen dataclass derived from
:class:`Certificate`; it serialises to JSON and reloads (:meth:`Certificate.from_json`).
"""

from __future__ import annotations

import enum
import functools
import json
import math
import platform
import typing
from collections.abc import Hashable, Mapping
from dataclasses import dataclass, field, fields
from importlib import metadata
from typing import Any, ClassVar

import numpy as np

from ocp.model import PendulumModel, check_finite

__all__ = [
    "Certificate",
    "GainsLike",
    "Status",
    "SwitchedLoop",
    "Verdict",
    "as_loop",
    "is_hurwitz",
    "mode_matrices",
    "software_versions",
    "unstable_mode_reasons",
]


class Status(enum.Enum):
    """Outcome of a certificate. Only ``CERTIFIED`` means the property was established.

    The vocabulary is fixed; every backend outcome maps to exactly one of these.
    """

    #: The certificate holds and was verified independently of the solver (numpy eigenvalues
    #: with a margin, or a simulation that confirms an exact analysis).
    CERTIFIED = "certified"
    #: The solver (or the exact test) answered, and the answer is "not established".
    NOT_CERTIFIED = "not certified"
    #: A mode is not stable on its own (``K <= mgl`` or ``D <= 0``); nothing was solved.
    NOT_STABILIZING = "not stabilizing"
    #: The solver claimed a certificate but the independent check failed (``reason`` says which).
    VERIFICATION_FAILED = "verification failed"
    #: The solver did not return cvxpy status ``optimal`` (raw status in ``solver_status``).
    SOLVER_FAILED = "solver failed"


class Verdict(enum.Enum):
    """Verdict of an exact planar analysis (section II-C, eq. 15)."""

    STABLE = "stable"
    UNSTABLE = "unstable"
    NOT_DECIDED = "not decided"
    NOT_STABILIZING = "not stabilizing"


@functools.cache
def software_versions() -> dict[str, str]:
    """Versions of the software a certificate depends on (recorded in every certificate)."""
    out = {"python": platform.python_version()}
    for dist in ("ankle-compliance", "numpy", "scipy", "cvxpy", "clarabel"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:  # pragma: no cover - depends on the install
            out[dist] = "not installed"
    return out


# -- input validation -------------------------------------------------------------------------


def as_mode(name: str, value: Any) -> np.ndarray:
    """``value`` as a read-only finite float array of shape (2, 2), else ``ValueError``."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real 2x2 matrix, got {value!r}") from None
    if arr.shape != (2, 2):
        raise ValueError(f"{name} must have shape (2, 2), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def is_hurwitz(A: np.ndarray) -> bool:
    """Exact Hurwitz test of a 2x2 matrix: ``trace < 0`` and ``det > 0``."""
    return bool(np.trace(A) < 0.0 and np.linalg.det(A) > 0.0)


# The closed-loop modes of the plant and their stability are facts of the linearised plant (3)
# under linear feedback; they are kept here, below both the fits and the certificates, and
# imported by both (this module needs nothing but ``ocp.model``).
@typing.runtime_checkable
class GainsLike(typing.Protocol):
    """Anything carrying the four gains of (14) as attributes, e.g. ``fitting.SwitchedGains``."""

    K1: float
    D1: float
    K2: float
    D2: float


def mode_matrices(
    model: PendulumModel, K1: float, D1: float, K2: float, D2: float
) -> tuple[np.ndarray, np.ndarray]:
    """``A_i = A + B [K_i, D_i]`` of the linearised plant (3) under (14), eq. (15).

    With ``u = K q + D qdot``, ``A_i = [[0, 1], [(mgl - K_i)/I, -D_i/I]]``.
    """
    A, B = model.A, model.B
    return A + B @ np.array([[K1, D1]]), A + B @ np.array([[K2, D2]])


def unstable_mode_reasons(
    model: PendulumModel, K1: float, D1: float, K2: float, D2: float
) -> list[str]:
    """Why each mode of (15) is not Hurwitz, in the paper's terms; empty if both are.

    ``A_i`` is Hurwitz iff ``K_i > mgl`` (net restoring stiffness) and ``D_i > 0`` (damping),
    the sign conditions (13) -- the trace and determinant test of :func:`is_hurwitz` written
    for the companion form. Each mode being Hurwitz does not make the *switched* loop stable
    under arbitrary switching; that is what the certificates decide.
    """
    bad = []
    for i, K, D in ((1, K1, D1), (2, K2, D2)):
        if not (K > model.mgl and D > 0):
            bad.append(
                f"phase {i}: K{i} = {K:g} N·m/rad, D{i} = {D:g} N·m·s/rad "
                f"(need K{i} > mgl = {model.mgl:.4g} N·m/rad and D{i} > 0)"
            )
    return bad


@dataclass(frozen=True, eq=False)
class SwitchedLoop:
    """The two closed-loop modes of eq. (15), ``xdot = A_i x``, state ``x = (q, qdot)``.

    Build it from the gains of eq. (14) with :meth:`from_gains` (the usual way) or directly from
    two 2x2 matrices (for analyses of general planar pairs).

    Parameters
    ----------
    A1, A2 : array_like, shape (2, 2)
        Mode 1 (active while ``qdot0 * qdot > 0``) and mode 2 (``qdot0 * qdot <= 0``).
    gains : tuple of 4 floats, optional
        ``(K1, D1, K2, D2)`` [N·m/rad, N·m·s/rad, N·m/rad, N·m·s/rad] when built from gains.
    model : PendulumModel, optional
        The plant the modes were built on.

    Raises
    ------
    ValueError
        If a matrix is not finite or not 2x2, or a gain is not finite.

    Examples
    --------
    >>> loop = SwitchedLoop.from_gains(115.088, 10.36, 76.86, 18.67)
    >>> loop.A1.round(3).tolist()
    [[0.0, 1.0], [-20.99, -3.621]]
    >>> loop.not_stabilizing_reason()
    ''
    """

    A1: np.ndarray
    A2: np.ndarray
    gains: tuple[float, float, float, float] | None = None
    model: PendulumModel | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "A1", as_mode("A1", self.A1))
        object.__setattr__(self, "A2", as_mode("A2", self.A2))
        if self.gains is not None:
            names = ("K1", "D1", "K2", "D2")
            if len(self.gains) != 4:
                raise ValueError(f"gains must be (K1, D1, K2, D2), got {self.gains!r}")
            checked = tuple(check_finite(n, g) for n, g in zip(names, self.gains, strict=True))
            object.__setattr__(self, "gains", checked)

    @classmethod
    def from_gains(
        cls, K1: float, D1: float, K2: float, D2: float, *, model: PendulumModel | None = None
    ) -> SwitchedLoop:
        """Modes ``A_i = A + B [K_i, D_i]`` of the linearised pendulum (3) under eq. (14).

        Parameters
        ----------
        K1, D1, K2, D2 : float
            Stiffness [N·m/rad] and damping [N·m·s/rad] of the two modes (Table II).
        model : PendulumModel, optional
            Plant parameters; Table I by default.

        Raises
        ------
        ValueError
            If a gain is not a finite real number (the message names it).
        """
        names = ("K1", "D1", "K2", "D2")
        gains = tuple(check_finite(n, g) for n, g in zip(names, (K1, D1, K2, D2), strict=True))
        model = PendulumModel() if model is None else model
        if not isinstance(model, PendulumModel):
            raise ValueError(f"model must be a PendulumModel, got {type(model).__name__}")
        A1, A2 = mode_matrices(model, *gains)
        return cls(A1, A2, gains=gains, model=model)

    @classmethod
    def of(cls, gains: GainsLike, *, model: PendulumModel | None = None) -> SwitchedLoop:
        """:meth:`from_gains` of an object with ``K1, D1, K2, D2`` attributes.

        Examples
        --------
        >>> from fitting import PAPER_TABLE_II
        >>> SwitchedLoop.of(PAPER_TABLE_II[100]).gains
        (115.088, 10.36, 76.86, 18.67)
        """
        if not isinstance(gains, GainsLike):
            raise ValueError(
                f"gains must have attributes K1, D1, K2, D2, got {type(gains).__name__}"
            )
        return cls.from_gains(gains.K1, gains.D1, gains.K2, gains.D2, model=model)

    @property
    def modes(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A1, A2)``."""
        return self.A1, self.A2

    def not_stabilizing_reason(self) -> str:
        """Why a mode is not stable on its own, or ``""`` if both modes are Hurwitz.

        For modes built from gains the reason is stated in the paper's terms: a mode is stable iff
        ``K > mgl`` and ``D > 0`` (text after eq. 15).
        """
        reasons = []
        if self.gains is not None and self.model is not None:
            reasons = unstable_mode_reasons(self.model, *self.gains)
        else:
            for i, A in ((1, self.A1), (2, self.A2)):
                if not is_hurwitz(A):
                    eig = np.linalg.eigvals(A)
                    reasons.append(f"mode {i} is not Hurwitz (eigenvalues {np.round(eig, 6)})")
        if not reasons:
            return ""
        return "a mode is not stable on its own: " + "; ".join(reasons)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly description (matrices as nested lists)."""
        return {
            "A1": self.A1.tolist(),
            "A2": self.A2.tolist(),
            "gains": None if self.gains is None else list(self.gains),
            "model": None if self.model is None else self.model.params(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SwitchedLoop:
        """Inverse of :meth:`to_dict`."""
        model = None if data.get("model") is None else PendulumModel(**data["model"])
        gains = None if data.get("gains") is None else tuple(data["gains"])
        return cls(data["A1"], data["A2"], gains=gains, model=model)


def as_loop(value: SwitchedLoop | GainsLike, name: str = "loop") -> SwitchedLoop:
    """``value`` as a :class:`SwitchedLoop`: a loop as it is, gains of (14) on Table I."""
    if isinstance(value, SwitchedLoop):
        return value
    if isinstance(value, GainsLike):
        return SwitchedLoop.of(value)
    raise ValueError(
        f"{name} must be a SwitchedLoop or gains with K1, D1, K2, D2 attributes "
        f"(such as fitting.SwitchedGains), got {type(value).__name__}"
    )


# -- results ----------------------------------------------------------------------------------


def _encode(value: Any) -> Any:
    """JSON encoding: arrays as nested lists, enums by value, non-finite floats as strings."""
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, np.ndarray):
        return [_encode(v) for v in value.tolist()] if value.ndim else _encode(value.item())
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else str(v)  # "nan", "inf", "-inf": strict JSON
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, Mapping):
        return {str(k): _encode(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_encode(v) for v in value]
    return value


def _decode_float(value: Any) -> float:
    return float(value)  # float("nan"), float("inf") read the strings back


def _decode(hint: Any, value: Any) -> Any:
    """Inverse of :func:`_encode` for the field types used by certificates."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is np.ndarray:
        arr = np.array(value, dtype=float)
        arr.setflags(write=False)
        return arr
    if hint is float:
        return _decode_float(value)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return hint(value)
    if origin in (Mapping, dict):
        return {k: _decode(args[1], v) for k, v in value.items()}
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_decode(args[0], v) for v in value)
        return tuple(_decode(a, v) for a, v in zip(args, value, strict=True))
    return value


@dataclass(frozen=True, kw_only=True, eq=False)
class Certificate:
    """Fields common to every certificate and exact analysis.

    Attributes
    ----------
    certified : bool
        True iff ``status is Status.CERTIFIED``: the property holds and was verified independently.
    status : Status
        Outcome, from the fixed vocabulary of :class:`Status`.
    reason : str
        One or two sentences: why certified, or why not (solver status, failed check...).
    margin : float
        Verified margin (dimensionless; its definition is in each subclass). Positive iff the
        property was established; NaN when nothing was computed.
    matrices : dict of str to numpy.ndarray
        Lyapunov matrices or the matrices the exact test used.
    assumptions : tuple of str
        What the certificate assumes about the switching (read these before using it).
    covers_switching : bool
        True iff the certificate is valid for arbitrary, arbitrarily fast switching between A1, A2.
    verified : bool
        True iff the independent check (numpy eigenvalues / simulation) passed.
    solver : str
        Solver or method (``"CLARABEL"`` for the LMIs).
    solver_status : str
        Raw status of the backend (cvxpy status for the LMIs).
    A1, A2 : numpy.ndarray
        The modes the certificate is about.
    versions : dict of str to str
        Software versions (python, numpy, scipy, cvxpy, clarabel, ankle-compliance).
    """

    kind: ClassVar[str] = "certificate"
    _registry: ClassVar[dict[str, type[Certificate]]] = {}

    certified: bool
    status: Status
    reason: str
    margin: float
    matrices: dict[str, np.ndarray]
    assumptions: tuple[str, ...]
    covers_switching: bool
    verified: bool
    solver: str
    solver_status: str
    A1: np.ndarray
    A2: np.ndarray
    versions: dict[str, str] = field(default_factory=software_versions)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        Certificate._registry[cls.kind] = cls

    def __post_init__(self) -> None:
        if not isinstance(self.status, Status):
            raise ValueError(f"status must be a Status, got {self.status!r}")
        if bool(self.certified) != (self.status is Status.CERTIFIED):
            raise ValueError(f"certified={self.certified} contradicts status {self.status.value!r}")
        mats = {}
        for k, v in self.matrices.items():
            arr = np.array(v, dtype=float)
            arr.setflags(write=False)
            mats[str(k)] = arr
        object.__setattr__(self, "matrices", mats)
        object.__setattr__(self, "A1", as_mode("A1", self.A1))
        object.__setattr__(self, "A2", as_mode("A2", self.A2))
        object.__setattr__(self, "assumptions", tuple(self.assumptions))
        object.__setattr__(self, "margin", float(self.margin))
        object.__setattr__(self, "versions", dict(self.versions))

    # -- serialisation ----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict with a ``"kind"`` key; non-finite floats become strings."""
        out: dict[str, Any] = {"kind": self.kind}
        for f in fields(self):
            out[f.name] = _encode(getattr(self, f.name))
        return out

    def to_json(self, **kwargs: Any) -> str:
        """Strict JSON text of :meth:`to_dict` (keyword arguments go to :func:`json.dumps`)."""
        return json.dumps(self.to_dict(), allow_nan=False, **kwargs)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Certificate:
        """Rebuild a certificate of the right subclass from :meth:`to_dict` output.

        Raises
        ------
        ValueError
            If ``kind`` is unknown or a field is missing or unexpected.
        """
        kind = data.get("kind")
        target = Certificate._registry.get(kind) if kind is not None else None
        if target is None:
            raise ValueError(
                f"unknown certificate kind {kind!r}; known: {sorted(Certificate._registry)}"
            )
        if cls is not Certificate and not issubclass(target, cls):
            raise ValueError(f"kind {kind!r} is not a {cls.__name__}")
        hints = typing.get_type_hints(target)
        names = {f.name for f in fields(target)}
        extra = set(data) - names - {"kind"}
        missing = names - set(data)
        if extra or missing:
            raise ValueError(
                f"{kind} certificate: unexpected fields {sorted(extra)}, missing {sorted(missing)}"
            )
        kwargs = {name: _decode(hints[name], data[name]) for name in names}
        return target(**kwargs)

    @classmethod
    def from_json(cls, text: str) -> Certificate:
        """Inverse of :meth:`to_json`."""
        return cls.from_dict(json.loads(text))


def gamma_of_label(label: Hashable) -> float | None:
    """The gamma a gain-set key stands for, or None if it names none.

    A number is its own gamma; a string is a number (``"700"``) or ends with one after a space
    (``"paper 700"``, the labels of an experiment config's ``paper_gains``). Here, not in
    :mod:`stability.certificate`, so that reading a config does not import cvxpy.

    Examples
    --------
    >>> gamma_of_label("paper 700"), gamma_of_label(400), gamma_of_label("LQR")
    (700.0, 400.0, None)
    """
    if isinstance(label, bool):
        return None
    if isinstance(label, int | float):
        return float(label)
    if isinstance(label, str) and label.split():
        try:
            return float(label.split()[-1])
        except ValueError:
            return None
    return None
