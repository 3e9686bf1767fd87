"""Experiment configs: YAML validated by a pydantic schema, with errors that name the YAML line.

A config describes one experiment: the model (Table I defaults, any parameter overridable), the
OCP method, the sweep axes, the fit groups, the certificates and their expected verdicts, the
closed-loop studies, the figures and the executor. ``extends: other.yaml`` starts from another
config (paths relative to the extending file; mappings are merged key by key, everything else is
replaced). Unknown keys and bad values raise :class:`ConfigError`, a ``ValueError`` whose message
names the key, the value, what is allowed and the YAML line.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from experiments.validation_config import ValidationConfig
from ocp.model import PendulumModel

__all__ = [
    "ConfigError",
    "ExperimentConfig",
    "describe_config",
    "load_config",
    "packaged_configs",
    "parse_config",
    "resolve_config",
]

FIGURES = ("fig3", "fig4", "fig5", "fig6", "fig7", "fig8", "fig9", "fig10", "fig11")
MODEL_FIELDS = tuple(PendulumModel().params())


class ConfigError(ValueError):
    """Invalid experiment config; the message names the key, the value and the YAML line."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _axis(value: Any) -> list[float]:
    """A sweep axis: a list of numbers, one number, or ``{start, stop, step}`` (stop included)."""
    if isinstance(value, dict):
        extra = set(value) - {"start", "stop", "step"}
        if extra or not {"start", "stop", "step"} <= set(value):
            raise ValueError("a range needs exactly the keys start, stop, step")
        try:
            start, stop, step = (float(value[k]) for k in ("start", "stop", "step"))
        except (TypeError, ValueError):
            raise ValueError(f"start, stop and step must be numbers, got {value}") from None
        if not all(np.isfinite([start, stop, step])):
            raise ValueError(f"start, stop and step must be finite, got {value}")
        if step <= 0 or stop < start:
            raise ValueError(f"a range needs step > 0 and stop >= start, got {value}")
        n = int(np.floor((stop - start) / step + 1e-9)) + 1
        if n > _MAX_AXIS:
            raise ValueError(f"the range has {n} points, more than {_MAX_AXIS}")
        return [round(start + i * step, 12) for i in range(n)]
    if isinstance(value, int | float) and not isinstance(value, bool):
        return [float(value)]
    if isinstance(value, list):
        out = []
        for v in value:
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"axis values must be numbers, got {v!r}")
            out.append(float(v))
        dup = sorted({v for v in out if out.count(v) > 1})
        if dup:
            raise ValueError(f"axis values must not repeat, got {dup} more than once")
        return out
    raise ValueError(f"expected a list of numbers or {{start, stop, step}}, got {value!r}")


#: a sweep axis as written in YAML (list, number or {start, stop, step}), expanded to a list
Axis = Annotated[list[float], BeforeValidator(lambda v: _axis(v)), Field(min_length=1)]
_MAX_AXIS = 100_000


class OCPConfig(_Strict):
    """Direct-collocation settings (see :class:`ocp.Collocation`)."""

    scheme: Literal["radau", "legendre"] = "radau"
    degree: int = Field(5, ge=1, le=9)
    intervals: int = Field(50, ge=2, le=100_000)
    # non-finite values would pass the bounds and then fail every case of the sweep
    horizon: float = Field(5.0, gt=0, allow_inf_nan=False)
    grading: float = Field(300.0, ge=1, allow_inf_nan=False)
    switch_share: float = Field(0.35, gt=0, lt=1, allow_inf_nan=False)
    tol: float = Field(1e-10, gt=0, allow_inf_nan=False)
    max_iter: int = Field(500, ge=1, le=1_000_000)
    max_refinements: int = Field(4, ge=0, le=10)
    check_refinement: bool = True
    #: try Newton on the KKT system before IPOPT from a warm start (ocp.Collocation); it only
    #: chooses which solver finds the point, so it is not part of the run's hash
    newton_fast_path: bool = True
    nonlinear: bool = False
    box: bool = False

    @model_validator(mode="after")
    def _method(self) -> OCPConfig:
        # the checks of the method itself, here rather than in every case of the sweep,
        # where each would fail with the same "building the solver failed"
        from ocp import Collocation

        Collocation.from_settings(self.model_dump())
        return self


class SweepConfig(_Strict):
    """Sweep axes: the cases are the Cartesian product. ``model`` sweeps model parameters."""

    gamma: Axis
    qdot0: Axis
    delta: Axis = [0.0]
    model: dict[str, Axis] = {}

    @field_validator("model", mode="before")
    @classmethod
    def _expand_model(cls, v: Any) -> dict[str, list[float]]:
        if not isinstance(v, dict):
            raise ValueError("expected a mapping parameter -> axis")
        unknown = set(v) - set(MODEL_FIELDS)
        if unknown:
            raise ValueError(
                f"unknown model parameter(s) {sorted(unknown)}; allowed: {list(MODEL_FIELDS)}"
            )
        out = {k: _axis(a) for k, a in v.items()}
        for k, values in out.items():
            for x in values:  # each value must make a valid model on its own
                PendulumModel().with_params(**{k: x})
        return out

    @field_validator("gamma")
    @classmethod
    def _gamma(cls, v: list[float]) -> list[float]:
        bad = [g for g in v if not np.isfinite(g) or g < 0]
        if bad:
            raise ValueError(f"gamma must be >= 0, got {bad}")
        return v

    @field_validator("delta")
    @classmethod
    def _delta(cls, v: list[float]) -> list[float]:
        bad = [d for d in v if not np.isfinite(d) or d <= -1]
        if bad:
            raise ValueError(f"delta must be > -1, got {bad}")
        return v

    @field_validator("qdot0")
    @classmethod
    def _qdot0(cls, v: list[float]) -> list[float]:
        bad = [q for q in v if not np.isfinite(q) or q == 0]
        if bad:
            raise ValueError(f"qdot0 must be finite and nonzero, got {bad}")
        return v


class FitGroup(_Strict):
    """Optimal trajectories fitted together by the switched law (14)."""

    name: str = Field(min_length=1)
    qdot0: Axis
    #: "torque": least squares in time on the optimal torque; "trajectory": closed-loop matching
    method: Literal["torque", "trajectory"] = "torque"


class ExpectationConfig(_Strict):
    """An expected verdict (see :class:`stability.Expectation`)."""

    certificate: str
    certified: bool | None = None
    verdict: str | None = None
    where: str | None = None


class CertificatesConfig(_Strict):
    """Certificates of the fitted gain sets of one fit group."""

    fit: str
    rate_bound: float = Field(0.0, ge=0, allow_inf_nan=False)
    #: checked on the gains fitted by the fit group ``fit`` (keyed by gamma)
    expectations: list[ExpectationConfig] = []
    #: also certify these explicit gain sets ("label gamma" -> [K1, D1, K2, D2]), e.g. the
    #: paper's Table II, and check ``paper_expectations`` on them
    paper_gains: dict[str, list[float]] = {}
    paper_expectations: list[ExpectationConfig] = []

    @field_validator("paper_gains")
    @classmethod
    def _paper_gains(cls, v: dict[str, list[float]]) -> dict[str, list[float]]:
        from stability import gamma_of_label  # the one reading of a label's gamma

        for label, gains in v.items():
            if len(gains) != 4:
                raise ValueError(f"gain set {label!r} must be [K1, D1, K2, D2], got {gains}")
            if gamma_of_label(label) is None:
                raise ValueError(
                    f"gain set label {label!r} must end with its gamma, e.g. 'paper 700'"
                )
        return v


class LQRFigureConfig(_Strict):
    """Fig. 3: the LQR (eq. 6) after impacts of several sizes."""

    qdot0: Axis = [0.2, 0.3, 0.4, 0.5, 0.6, 0.7]
    delta: float = Field(0.0, gt=-1, allow_inf_nan=False)


class ClosedLoopConfig(_Strict):
    """Closed-loop studies under the fitted regulator (Figs. 10, 11) and recoverable impact."""

    fit: str
    qdot0: float = 0.9
    horizon: float = Field(10.0, gt=0, allow_inf_nan=False)

    @field_validator("qdot0")
    @classmethod
    def _impact(cls, v: float) -> float:
        if not np.isfinite(v) or v == 0:
            raise ValueError(f"qdot0 must be finite and nonzero, got {v}")
        return v

    nonlinear: bool = False
    recovery: bool = True
    recovery_tol: float = Field(1e-3, gt=0, allow_inf_nan=False)


class ExecutorConfig(_Strict):
    """Where and how the cases run: a local process pool (default) or a Dask cluster.

    With ``pool: auto`` (default), ``workers`` is an upper bound: a sweep with little work or
    a single chain runs in this process (see :func:`experiments.sweep.worker_count`);
    ``pool: always`` starts ``min(workers, chains)`` processes whatever the work (``workers:
    1`` is always this process). ``similarity`` (default on) derives
    the cases of a linear, unconstrained sweep from one continuation chain per model and δ by
    the exact map ``J(γ, r q̇0) = r² J(γ r², q̇0)`` (see :mod:`ocp._similarity`); the numbers
    are those of direct solves to solver tolerance, so it is not part of the config hash.
    """

    kind: Literal["process", "serial", "dask"] = "process"
    workers: int = Field(2, ge=1)
    address: str | None = None
    pool: Literal["auto", "always"] = "auto"
    similarity: bool = True

    @model_validator(mode="after")
    def _dask_address(self) -> ExecutorConfig:
        if self.kind == "dask" and not self.address:
            raise ValueError("executor kind 'dask' needs an address (e.g. tcp://127.0.0.1:8786)")
        return self


class DesignConfig(_Strict):
    """The closed-loop design study (``experiments/design_report.py``); off unless enabled."""

    enabled: bool = False


class ExperimentConfig(_Strict):
    """A validated experiment config."""

    name: str = Field(min_length=1)
    description: str = ""
    model: dict[str, float] = {}
    ocp: OCPConfig = OCPConfig()
    sweep: SweepConfig
    fits: list[FitGroup] = []
    certificates: CertificatesConfig | None = None
    lqr_figure: LQRFigureConfig | None = None
    closed_loop: ClosedLoopConfig | None = None
    design: DesignConfig | None = None
    figures: list[Literal[FIGURES]] = []  # type: ignore[valid-type]
    executor: ExecutorConfig = ExecutorConfig()
    validation: ValidationConfig | None = None

    @field_validator("model")
    @classmethod
    def _model(cls, v: dict[str, float]) -> dict[str, float]:
        PendulumModel().with_params(**v)  # unknown names and bad values raise ValueError
        return v

    @model_validator(mode="after")
    def _references(self) -> ExperimentConfig:
        names = [f.name for f in self.fits]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise _Located(
                    f"fit group names must be unique, {name!r} is given twice", ("fits", i, "name")
                )
        swept = set(self.sweep.qdot0)
        for i, f in enumerate(self.fits):
            missing = sorted(set(f.qdot0) - swept)
            if missing:
                raise _Located(
                    f"fit group {f.name!r} uses qdot0 {missing} that the sweep "
                    f"does not contain ({sorted(swept)})",
                    ("fits", i, "qdot0"),
                )
        for key in ("certificates", "closed_loop"):
            part = getattr(self, key)
            if part is not None and part.fit not in names:
                raise _Located(f"unknown fit group {part.fit!r}; defined: {names}", (key, "fit"))
        problem = self.validation.problem_with(self) if self.validation is not None else None
        if problem is not None:
            raise _Located(*problem)
        if self.ocp.box:
            lo, hi = self.base_model().capture_bounds()
            for i, f in enumerate(self.fits):
                out = [q for q in f.qdot0 if not lo < q < hi]
                if out:
                    raise _Located(
                        f"fit group {f.name!r}: qdot0 {out} is beyond the capture bound "
                        f"({lo:.4f}, {hi:.4f}) of the box constraints: no optimum to fit",
                        ("fits", i, "qdot0"),
                    )
        return self

    # -- helpers -------------------------------------------------------------------------
    def base_model(self) -> PendulumModel:
        return PendulumModel().with_params(**self.model)

    def digest(self) -> str:
        """Hash of the resolved config (identifies a run).

        The executor and ``ocp.newton_fast_path`` are left out: where the cases run and which
        solver finds the KKT point do not change their numbers beyond the solver tolerance,
        so a run started on a Dask cluster can be resumed on a local process pool and back.
        """
        blob = json.dumps(
            self.model_dump(mode="json", exclude={"executor": True, "ocp": {"newton_fast_path"}}),
            sort_keys=True,
        ).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


# ---------------------------------------------------------------------------------------------
# YAML with line numbers
# ---------------------------------------------------------------------------------------------
class _LineLoader(yaml.SafeLoader):
    """A SafeLoader that records the line of every mapping key and sequence item, and refuses
    what would make a config ambiguous or expensive to read: a key given twice (YAML would
    keep the last one silently), anchors and aliases (``&a``/``*a``, a few hundred bytes of them
    expand to gigabytes), and keys that are not plain values."""

    def __init__(self, stream: str, source: str) -> None:
        super().__init__(stream)
        self.source = source
        self.lines: dict[int, tuple[int, dict]] = {}

    def compose_node(self, parent, index):  # type: ignore[override]
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
            mark = event.start_mark
            kind = "alias" if isinstance(event, yaml.AliasEvent) else "anchor"
            raise ConfigError(
                f"{self.source}:{mark.line + 1}:{mark.column + 1}: YAML {kind} "
                f"{'*' if kind == 'alias' else '&'}{event.anchor} is not allowed "
                "in a config: write the value out (or use 'extends')"
            )
        return super().compose_node(parent, index)


def _construct_mapping(loader: _LineLoader, node: yaml.MappingNode, deep: bool = False):
    mapping = {}
    lines = {}
    for key_node, value_node in node.value:
        line = key_node.start_mark.line + 1
        if not isinstance(key_node, yaml.ScalarNode):
            kind = "list" if isinstance(key_node, yaml.SequenceNode) else "mapping"
            raise ConfigError(
                f"{loader.source}: line {line}: a key must be a plain value "
                f"(a name or a number), got a {kind}"
            )
        key = loader.construct_object(key_node, deep=True)
        if key in mapping:
            raise ConfigError(
                f"{loader.source}: line {line}: duplicate key {key!r} (first at "
                f"line {lines[key]}); give each key once"
            )
        mapping[key] = loader.construct_object(value_node, deep=True)
        lines[key] = line
    loader.lines[id(mapping)] = (node.start_mark.line + 1, lines)
    return mapping


def _construct_sequence(loader: _LineLoader, node: yaml.SequenceNode, deep: bool = False):
    seq = [loader.construct_object(n, deep=True) for n in node.value]
    loader.lines[id(seq)] = (
        node.start_mark.line + 1,
        {i: n.start_mark.line + 1 for i, n in enumerate(node.value)},
    )
    return seq


_LineLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_LineLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_SEQUENCE_TAG, _construct_sequence)


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _load_yaml(text: str, source: str) -> tuple[Any, dict]:
    """Parse ``text``; a syntax error is one line ``source:line:column: message``."""
    try:
        loader = _LineLoader(text, source)  # the reader checks the characters here
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, exc.position) + 1
        column = exc.position - (text.rfind("\n", 0, exc.position) + 1) + 1
        char = exc.character if isinstance(exc.character, int) else ord(exc.character)
        raise ConfigError(
            f"{source}:{line}:{column}: not valid YAML: character U+{char:04X} "
            f"is not allowed ({_one_line(exc.reason)})"
        ) from None
    try:
        data = loader.get_single_data()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark is not None else source
        problem = _one_line(exc.problem or exc.context or "not valid YAML")
        context = ""
        if exc.context and exc.problem and exc.context_mark is not None:
            context = f" ({_one_line(exc.context)} at line {exc.context_mark.line + 1})"
        raise ConfigError(f"{where}: not valid YAML: {problem}{context}") from None
    except yaml.YAMLError as exc:  # anything else of PyYAML's, still one line
        raise ConfigError(f"{source}: not valid YAML: {_one_line(exc)}") from None
    except RecursionError:  # PyYAML composes nested collections recursively
        raise ConfigError(
            f"{source}: lists or mappings nested too deeply (a config needs a few levels)"
        ) from None
    finally:
        loader.dispose()
    return data, loader.lines


def _line_of(data: Any, lines: dict, loc: tuple) -> int | None:
    """Line of the deepest key of ``loc`` found in the parsed YAML."""
    line = None
    node = data
    for part in loc:
        info = lines.get(id(node))
        if info is None:
            break
        start, keys = info
        line = start
        if isinstance(node, dict) and part in node:
            line = keys.get(part, start)
            node = node[part]
        elif isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node):
            line = keys.get(part, start)
            node = node[part]
        else:
            break
    return line


def _merge(base: Any, child: Any) -> Any:
    if isinstance(base, dict) and isinstance(child, dict):
        out = dict(base)
        for k, v in child.items():
            out[k] = _merge(base[k], v) if k in base else v
        return out
    return child


def _decode(raw: bytes, path: Path) -> str:
    """UTF-8 text of a config (a BOM is allowed); otherwise name the file, byte and line."""
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise ConfigError(
            f"{path}: line {line}: not UTF-8 text: byte 0x{raw[exc.start]:02x} "
            f"at byte offset {exc.start} ({exc.reason})"
        ) from None


def _read(path: Path, seen: tuple[Path, ...]) -> tuple[dict, list[tuple[Any, dict, str]]]:
    """Raw mapping of ``path`` with its ``extends`` chain resolved."""
    if path in seen:
        chain = " -> ".join(str(p) for p in (*seen, path))
        raise ConfigError(f"{path}: circular 'extends': {chain}")
    try:
        if path.is_dir():
            raise ConfigError(f"cannot read config {path}: it is a directory")
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read config {path}: {exc.strerror}") from None
    data, lines = _load_yaml(_decode(raw, path), str(path))
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: line 1: a config must be a mapping, got {type(data).__name__}")
    sources = [(data, lines, str(path))]
    parent = data.get("extends")
    if parent is None:
        return data, sources
    line = lines[id(data)][1].get("extends")
    if not isinstance(parent, str) or not parent.strip():
        raise ConfigError(f"{path}: line {line}: extends must be a file name, got {parent!r}")
    try:
        base, base_sources = _read((path.parent / parent).resolve(), (*seen, path))
    except ConfigError as exc:
        if "cannot read config" not in str(exc):
            raise
        raise ConfigError(f"{path}: line {line}: extends {parent!r}: {exc}") from None
    child = {k: v for k, v in data.items() if k != "extends"}
    return _merge(base, child), [*sources, *base_sources]


class _Located(ValueError):
    """A ``ValueError`` of a whole-config check that knows which key it is about (``loc``), so
    that the message gives that key's line instead of the whole config."""

    def __init__(self, message: str, loc: tuple) -> None:
        super().__init__(message)
        self.loc = loc


def _fields_at(loc: tuple) -> list[str]:
    """Keys allowed in the mapping at ``loc`` of an :class:`ExperimentConfig` (``[]`` if the
    place is not a schema model)."""
    import typing

    model: Any = ExperimentConfig
    for part in loc:
        if isinstance(part, int):
            continue  # an item of a list: the item's type was taken with the list
        field = (
            model.model_fields.get(part)
            if isinstance(model, type) and issubclass(model, BaseModel)
            else None
        )
        if field is None:
            return []
        ann = field.annotation
        while typing.get_origin(ann) is not None:
            args = [a for a in typing.get_args(ann) if a is not type(None)]
            if not args:
                break
            ann = args[-1] if typing.get_origin(ann) is dict else args[0]
        model = ann
    if isinstance(model, type) and issubclass(model, BaseModel):
        return list(model.model_fields)
    return []


def _format_errors(exc: ValidationError, sources: list[tuple[Any, dict, str]]) -> str:
    import difflib

    msgs = []
    for err in exc.errors():
        loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and "[" in p))
        cause = (err.get("ctx") or {}).get("error")
        whole = not loc  # a check of the whole config: its input is the whole config
        if isinstance(cause, _Located):
            loc = cause.loc
        key = ".".join(str(p) for p in loc) or "(top level)"
        where = ""
        for data, lines, src in sources:  # the file that sets the key (child first)
            line = _line_of(data, lines, loc)
            if line is not None:
                where = f"{src}: line {line}: "
                break
        value = err.get("input")
        text = err["msg"].removeprefix("Value error, ")
        shown = (
            ""
            if whole or err["type"] == "missing" or repr(value) in text
            else f" (got {_short(value)})"
        )
        if err["type"] == "extra_forbidden":
            allowed = _fields_at(loc[:-1])
            close = difflib.get_close_matches(str(loc[-1]), allowed, n=1, cutoff=0.6)
            text = (
                "unknown key"
                + (f"; did you mean {close[0]!r}?" if close else "")
                + (f" (allowed: {', '.join(allowed)})" if allowed else "")
            )
            shown = ""
        msgs.append(f"{where}{key}: {text}{shown}")
    return "; ".join(msgs)


def _short(value: Any, limit: int = 80) -> str:
    """``repr`` of a value, cut to ``limit`` characters (a message is one readable line)."""
    text = _one_line(repr(value))
    return text if len(text) <= limit else text[: limit - 3] + "..."


def parse_config(
    data: dict, *, source: str = "<config>", sources: list[tuple[Any, dict, str]] | None = None
) -> ExperimentConfig:
    """Validate an already-parsed mapping."""
    try:
        return ExperimentConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_errors(exc, sources or [(data, {}, source)])) from None


def _packaged_dir() -> Path:
    """The directory of the configs installed with the package (``experiments/*.yaml``)."""
    from importlib.resources import files

    # setuptools installs packages unpacked, so the resource root is a real directory; its
    # path is what ``extends`` inside a packaged config is resolved against.
    return Path(str(files("experiments")))


def packaged_configs() -> dict[str, Path]:
    """The configs installed with the package, by name (file stem), sorted."""
    return {p.stem: p for p in sorted(_packaged_dir().glob("*.yaml"))}


def resolve_config(path: str | Path) -> Path:
    """The file of a config: ``path`` itself, or a packaged config named by a bare word.

    A bare name (no path separator, no ``.yaml``/``.yml`` suffix) that is not an existing
    file, such as ``paper``, means ``experiments/paper.yaml`` of the installed package, so that
    ``ankle run paper`` works from any directory.

    Raises
    ------
    ConfigError
        A bare name that is neither a file nor a packaged config; the message lists the
        packaged ones.
    """
    text = str(path)
    p = Path(path)
    bare = (
        p.name == text and p.suffix.lower() not in (".yaml", ".yml") and text not in ("", ".", "..")
    )
    if not bare or p.exists():
        return p
    known = packaged_configs()
    if text in known:
        return known[text]
    raise ConfigError(
        f"cannot read config {text}: no such file, and no packaged config of "
        f"that name (packaged: {', '.join(known) or 'none'})"
    )


def describe_config(path: Path) -> str:
    """One line about a config file: its ``description`` (first sentence), else its first
    comment line, else its ``name``. Read without validating the config."""
    text = path.read_text(encoding="utf-8-sig")
    data, _ = _load_yaml(text, str(path))
    if (
        isinstance(data, dict)
        and isinstance(data.get("description"), str)
        and data["description"].strip()
    ):
        text = " ".join(data["description"].split())
        # a sentence ends at ". " before a capital ("eq. 8" does not end one)
        return re.split(r"\.\s+(?=[A-Z])", text)[0].rstrip(".")
    for line in text.splitlines():
        if line.startswith("#") and line.lstrip("#").strip():
            return line.lstrip("#").strip()
    if isinstance(data, dict) and isinstance(data.get("name"), str):
        return data["name"]
    return ""


def load_config(path: str | Path) -> ExperimentConfig:
    """Read, resolve (``extends``) and validate an experiment config.

    Parameters
    ----------
    path : str or Path
        The YAML file, or the bare name of a packaged config (``"paper"``; see
        :func:`resolve_config`).

    Raises
    ------
    ConfigError
        Naming the key, the value, what is allowed and the YAML line.

    Examples
    --------
    >>> from importlib.resources import files
    >>> cfg = load_config(files("experiments") / "paper.yaml")
    >>> cfg.sweep.gamma[-1]
    700.0
    """
    path = resolve_config(path).resolve()
    data, sources = _read(path, ())
    data.pop("extends", None)
    return parse_config(data, source=str(path), sources=sources)
