"""Problem description and result types of the optimal-control core.

A result is plain data: it pickles, and :meth:`OCPResult.to_payload` /
:meth:`OCPResult.from_payload` (a JSON-safe dict plus a dict of numpy arrays, what the run store
holds) or :meth:`OCPResult.to_dict` / :meth:`OCPResult.from_dict` (one JSON-safe dict) rebuild
it exactly: every number, the gates, the stats, the interpolant and the warm start.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ocp._interpolants import interpolant_from_payload, interpolant_to_payload
from ocp._json import from_jsonable, to_jsonable
from ocp.model import PendulumModel, check_delta, check_finite

__all__ = [
    "CostTerms",
    "DirectWarmStart",
    "Gate",
    "IndirectWarmStart",
    "J2Problem",
    "OCPResult",
    "OCPSolver",
    "SolveStats",
    "SolveStatus",
]

#: version tag of :meth:`OCPResult.to_payload`
PAYLOAD_FORMAT = "ocp-result/1"


class SolveStatus(enum.Enum):
    """Outcome of an optimal-control solve. Only ``OPTIMAL`` means the numbers can be used."""

    OPTIMAL = "optimal"
    #: The solver converged but a quality gate failed (the message says which and by how much).
    INACCURATE = "inaccurate"
    #: The solver (IPOPT or solve_bvp) did not converge; its raw status is in
    #: ``stats.solver_status`` and the message.
    NOT_CONVERGED = "not_converged"
    #: The impact is outside the capture bound of the box constraints: no solution exists.
    UNRECOVERABLE = "unrecoverable"
    #: The solve raised an exception (the message holds it); there are no numbers.
    ERROR = "error"
    #: Alias of ``NOT_CONVERGED`` (the same member).
    SOLVER_FAILED = "not_converged"

    @classmethod
    def _missing_(cls, value: object) -> SolveStatus | None:
        # the alias's own name read as a value, e.g. from a store of an older version
        return cls.NOT_CONVERGED if value == "solver_failed" else None


@dataclass(frozen=True)
class J2Problem:
    """A frozen, validated instance of the J2 problem (eq. 8) from ``x(0) = (0, qdot0)``.

    Parameters
    ----------
    gamma : float
        Weight of the squared power term, ``>= 0``; ``gamma = 0`` is J1 (eq. 4).
    qdot0 : float
        Initial velocity equivalent to the impact [rad/s].
    delta : float
        Weight of ``x_com²``, ``> -1``.
    box : bool
        Impose the torque limits (11), ``-mg d2 <= u <= mg d1``.
    nonlinear : bool
        Use the ``sin q`` dynamics (1) instead of the linearisation (3).
    model : PendulumModel
        Plant parameters (Table I by default).
    """

    gamma: float
    qdot0: float
    delta: float = 0.0
    box: bool = False
    nonlinear: bool = False
    model: PendulumModel = field(default_factory=PendulumModel)

    def __post_init__(self) -> None:
        g = check_finite("gamma", self.gamma)
        if g < 0:
            raise ValueError(f"gamma must be >= 0, got {g}")
        object.__setattr__(self, "gamma", g)
        object.__setattr__(self, "qdot0", check_finite("qdot0", self.qdot0))
        object.__setattr__(self, "delta", check_delta(self.delta))
        for name in ("box", "nonlinear"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        if not isinstance(self.model, PendulumModel):
            raise ValueError(f"model must be a PendulumModel, got {type(self.model).__name__}")

    def recoverable(self) -> tuple[bool, str]:
        """Whether a solution can exist; with the box, the capture bound decides (linear model)."""
        if not self.box:
            return True, ""
        lo, hi = self.model.capture_bounds()
        if lo < self.qdot0 < hi:
            return True, ""
        side = "forward" if self.qdot0 > 0 else "backward"
        return False, (
            f"qdot0 = {self.qdot0:g} rad/s is beyond the {side} capture bound of the torque "
            f"limits: with -mg*d2 <= u <= mg*d1 only {lo:.4f} < qdot0 < {hi:.4f} rad/s "
            f"(= -omega*d2/l .. omega*d1/l, omega = sqrt(mgl/I) = {self.model.omega:.4f} 1/s) "
            "can be brought back; x_cop would have to leave the foot"
        )

    def running_cost(self, q, qdot, u):
        """Integrand of (8): ``(u/mg)² + delta (l q)² + gamma (qdot u / mg)²`` (array-friendly)."""
        m = self.model
        x_com = m.x_com(q, nonlinear=False)
        return (u / m.mg) ** 2 + self.delta * x_com**2 + self.gamma * (qdot * u / m.mg) ** 2


@dataclass(frozen=True)
class CostTerms:
    """The three terms of J2 (eq. 8), each an integral over the horizon plus its share of the
    terminal cost-to-go (attributed to ``cop`` and ``com`` as in J1)."""

    cop: float
    com: float
    power: float

    @property
    def total(self) -> float:
        return self.cop + self.com + self.power


@dataclass(frozen=True)
class Gate:
    """One quality gate: ``passed`` iff ``value <= tol``."""

    name: str
    value: float
    tol: float
    detail: str = ""

    @property
    def passed(self) -> bool:
        return bool(math.isfinite(self.value) and self.value <= self.tol)

    def describe(self) -> str:
        verdict = "ok" if self.passed else "FAILED"
        extra = f" ({self.detail})" if self.detail else ""
        return f"{self.name}: {self.value:.3g} (tol {self.tol:.1g}) {verdict}{extra}"


@dataclass(frozen=True)
class SolveStats:
    """Book-keeping of a solve.

    Attributes
    ----------
    iterations : int
        Solver iterations, summed over every solve behind the result.
    build_time_s, solve_time_s, check_time_s : float
        Wall times of building the problem, solving it and running the quality gates [s].
    solver_status : str
        The solver's own status (IPOPT's ``return_status``, solve_bvp's status and message;
        ``"Newton_Converged"`` when the direct solver's Newton fast path produced the point).
    mesh : str
        Description of the final mesh.
    n_intervals, degree : int
        Intervals of the final mesh and polynomial degree per interval.
    scheme : str
        The discretisation scheme.
    horizon : float
        The finite horizon T [s].
    warm_started : bool
        Whether the solve started from a neighbouring solution.
    refinements : int
        How many times the solve was repeated on a new mesh after the first one (direct: the
        mesh moved onto saturation switches and the gate-driven refinements; indirect: always
        0, solve_bvp refines its mesh inside one solve, see ``n_intervals``).
    continuation_steps : int
        Converged steps of a continuation in γ behind the result (indirect; 0 for direct).
    solver : str
        Which solver produced the point: ``"ipopt"``, ``"newton"`` (direct; then
        ``iterations`` counts Newton steps) or ``"ipm"`` (direct, a cold start: the interior
        point of :mod:`ocp._ipm` finished by the strict Newton solve; ``iterations`` counts
        both), ``""`` where not recorded.
    fast_path : str
        The direct solver's Newton fast path (on a cold start: the interior point): ``""`` not
        tried, ``"accepted"``, or why it refused the point (IPOPT then solved from the same
        start).
    """

    iterations: int = 0
    build_time_s: float = 0.0
    solve_time_s: float = 0.0
    check_time_s: float = 0.0
    solver_status: str = ""
    mesh: str = ""
    n_intervals: int = 0
    degree: int = 0
    scheme: str = ""
    horizon: float = 0.0
    warm_started: bool = False
    refinements: int = 0
    continuation_steps: int = 0
    solver: str = ""
    fast_path: str = ""


@dataclass(frozen=True, eq=False)
class DirectWarmStart:
    """Primal and dual values of a direct solve, to warm-start the next one.

    Attributes
    ----------
    signature : str
        Identifies the transcription family (model, method, constraints): a solver whose
        signature matches restarts IPOPT from these values on the same mesh; any other solver
        interpolates the result instead.
    edges1, edges2 : numpy.ndarray
        Normalised mesh edges of the two phases.
    z, lam_g, lam_x : numpy.ndarray
        NLP variables and the multipliers of the constraints and of the bounds.
    scale : float
        Cost scale of that solve (``1 / J1``).
    defect : numpy.ndarray or None
        Per-interval error indicator of the gates (None if they did not run).
    """

    signature: str
    edges1: np.ndarray
    edges2: np.ndarray
    z: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    scale: float
    defect: np.ndarray | None = None
    kind = "direct"

    def to_payload(self) -> tuple[dict, dict[str, np.ndarray]]:
        arrays = {k: getattr(self, k) for k in ("edges1", "edges2", "z", "lam_g", "lam_x")}
        if self.defect is not None:
            arrays["defect"] = self.defect
        return {"kind": self.kind, "signature": self.signature, "scale": self.scale}, arrays

    @classmethod
    def from_payload(cls, meta: dict, arrays: dict[str, np.ndarray]) -> DirectWarmStart:
        return cls(
            signature=meta["signature"],
            scale=float(meta["scale"]),
            defect=arrays.get("defect"),
            **{k: arrays[k] for k in ("edges1", "edges2", "z", "lam_g", "lam_x")},
        )


@dataclass(frozen=True, eq=False)
class IndirectWarmStart:
    """The final mesh ``t`` and all seven BVP variables ``y`` (shape ``(7, n)``, physical
    units: ``q, qdot, λ1, λ2`` and the three running cost integrals) of an indirect solve."""

    t: np.ndarray
    y: np.ndarray
    kind = "indirect"

    def to_payload(self) -> tuple[dict, dict[str, np.ndarray]]:
        return {"kind": self.kind}, {"t": self.t, "y": self.y}

    @classmethod
    def from_payload(cls, meta: dict, arrays: dict[str, np.ndarray]) -> IndirectWarmStart:
        return cls(t=arrays["t"], y=arrays["y"])


_WARM = {c.kind: c for c in (DirectWarmStart, IndirectWarmStart)}
#: the array fields of OCPResult, in the order of the dataclass
_ARRAYS = ("t", "x", "u", "costates", "x_cop", "quad_t", "quad_w", "quad_x", "quad_u")


@dataclass(frozen=True, eq=False)
class OCPResult:
    """Solution of a J2 problem (direct or indirect).

    Arrays are on the state grid ``t`` (shape ``(n,)``, from 0 to the horizon T). ``x`` has shape
    ``(n, 2)`` (q [rad], qdot [rad/s]), ``u`` and ``x_cop`` shape ``(n,)``, ``costates`` shape
    ``(n, 2)`` with the paper's convention ``H = L + λᵀ f`` (eq. 9). For a direct solve
    ``quad_t``/``quad_w`` are the nodes and weights of the quadrature that the collocation defines
    (``∫ f dt ≈ Σ quad_w * f(quad_t)``) and ``quad_u``/``quad_x`` the solution there; use them to
    integrate functions of the solution consistently with the transcription.

    ``status`` is the verdict; only ``SolveStatus.OPTIMAL`` means every gate passed. When no
    trajectory exists (``UNRECOVERABLE``), the arrays are empty and the scalars NaN.
    """

    problem: J2Problem
    status: SolveStatus
    message: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    costates: np.ndarray
    x_cop: np.ndarray
    cost: float
    cost_terms: CostTerms
    peak_torque: float
    peak_power: float
    t_switch: float
    quad_t: np.ndarray
    quad_w: np.ndarray
    quad_x: np.ndarray
    quad_u: np.ndarray
    gates: tuple[Gate, ...]
    stats: SolveStats
    method: str = "direct"
    interpolant: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] | None = field(
        default=None, repr=False
    )
    #: solver data that warm-starts the next solve (primal and dual values)
    warm: DirectWarmStart | IndirectWarmStart | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        """True iff the status is ``OPTIMAL``."""
        return self.status is SolveStatus.OPTIMAL

    @property
    def horizon(self) -> float:
        return float(self.t[-1]) if self.t.size else math.nan

    def __call__(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Evaluate the solution: returns ``(x, u)`` with ``x`` of shape ``(len(t), 2)``.

        Raises
        ------
        ValueError
            If the result carries no trajectory.
        """
        if self.interpolant is None:
            raise ValueError(f"this result (status {self.status.value}) has no trajectory")
        return self.interpolant(np.atleast_1d(np.asarray(t, dtype=float)))

    # -- serialisation ---------------------------------------------------------------------
    def to_payload(self) -> tuple[dict, dict[str, np.ndarray]]:
        """The result as ``(meta, arrays)``: a JSON-safe dict and a dict of numpy arrays.

        ``meta`` holds the problem, status, message, scalars, gates, stats and the description
        of the interpolant and the warm start (non-finite floats encoded by
        :func:`ocp.to_jsonable`); ``arrays`` the trajectory arrays under their field names and
        those of the interpolant and the warm start under ``interpolant.*`` and ``warm.*``.
        :meth:`from_payload` rebuilds the result exactly.

        Raises
        ------
        TypeError
            If the interpolant is an arbitrary callable (not one of the solvers' own).
        """
        p = self.problem
        interp_meta, interp_arrays = interpolant_to_payload(self.interpolant)
        warm_meta, warm_arrays = (None, {}) if self.warm is None else self.warm.to_payload()
        meta = {
            "format": PAYLOAD_FORMAT,
            "problem": {
                "gamma": p.gamma,
                "qdot0": p.qdot0,
                "delta": p.delta,
                "box": p.box,
                "nonlinear": p.nonlinear,
                "model": p.model.params(),
            },
            "status": self.status.value,
            "message": self.message,
            "method": self.method,
            "cost": self.cost,
            "cost_terms": {
                "cop": self.cost_terms.cop,
                "com": self.cost_terms.com,
                "power": self.cost_terms.power,
            },
            "peak_torque": self.peak_torque,
            "peak_power": self.peak_power,
            "t_switch": self.t_switch,
            "gates": [
                {"name": g.name, "value": g.value, "tol": g.tol, "detail": g.detail}
                for g in self.gates
            ],
            "stats": asdict(self.stats),
            "interpolant": interp_meta,
            "warm": warm_meta,
        }
        arrays = {k: np.asarray(getattr(self, k)) for k in _ARRAYS}
        arrays.update({f"interpolant.{k}": v for k, v in interp_arrays.items()})
        arrays.update({f"warm.{k}": v for k, v in warm_arrays.items()})
        return to_jsonable(meta), arrays

    @classmethod
    def from_payload(cls, meta: dict, arrays: dict[str, np.ndarray]) -> OCPResult:
        """Inverse of :meth:`to_payload`.

        Raises
        ------
        ValueError
            If ``meta`` is not a payload of this format or an array is missing.
        """
        meta = from_jsonable(meta)
        if not isinstance(meta, dict) or meta.get("format") != PAYLOAD_FORMAT:
            got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
            raise ValueError(
                f"meta must be an OCPResult payload of format {PAYLOAD_FORMAT!r}, got {got!r}"
            )
        missing = [k for k in _ARRAYS if k not in arrays]
        if missing:
            raise ValueError(f"arrays of the payload lack {missing}")
        pm = meta["problem"]
        problem = J2Problem(
            gamma=pm["gamma"],
            qdot0=pm["qdot0"],
            delta=pm["delta"],
            box=pm["box"],
            nonlinear=pm["nonlinear"],
            model=PendulumModel(**pm["model"]),
        )

        def sub(prefix: str) -> dict[str, np.ndarray]:
            n = len(prefix)
            return {k[n:]: v for k, v in arrays.items() if k.startswith(prefix)}

        warm = meta["warm"]
        ct = meta["cost_terms"]
        return cls(
            problem=problem,
            status=SolveStatus(meta["status"]),
            message=meta["message"],
            **{k: np.asarray(arrays[k]) for k in _ARRAYS},
            cost=float(meta["cost"]),
            cost_terms=CostTerms(float(ct["cop"]), float(ct["com"]), float(ct["power"])),
            peak_torque=float(meta["peak_torque"]),
            peak_power=float(meta["peak_power"]),
            t_switch=float(meta["t_switch"]),
            gates=tuple(
                Gate(g["name"], float(g["value"]), float(g["tol"]), g["detail"])
                for g in meta["gates"]
            ),
            stats=SolveStats(**meta["stats"]),
            method=meta["method"],
            interpolant=interpolant_from_payload(meta["interpolant"], sub("interpolant."), problem),
            warm=None if warm is None else _WARM[warm["kind"]].from_payload(warm, sub("warm.")),
        )

    def to_dict(self) -> dict:
        """The result as one JSON-safe dict: :meth:`to_payload` with every array under
        ``"arrays"`` as ``{"dtype", "shape", "data"}`` (``data`` a flat list)."""
        meta, arrays = self.to_payload()
        meta["arrays"] = {
            k: {"dtype": str(v.dtype), "shape": list(v.shape), "data": to_jsonable(v.ravel())}
            for k, v in arrays.items()
        }
        return meta

    @classmethod
    def from_dict(cls, d: dict) -> OCPResult:
        """Inverse of :meth:`to_dict`."""
        d = dict(d)
        packed = d.pop("arrays", None)
        if not isinstance(packed, dict):
            raise ValueError("d must be an OCPResult.to_dict() dict, with an 'arrays' entry")
        arrays = {
            k: np.asarray(from_jsonable(v["data"]), dtype=v["dtype"]).reshape(v["shape"])
            for k, v in packed.items()
        }
        return cls.from_payload(d, arrays)

    def summary(self) -> dict:
        """Summary of the scalars as plain Python values (non-finite ones as floats: pass it
        through :func:`ocp.to_jsonable` for strict JSON)."""
        return {
            "status": self.status.value,
            "message": self.message,
            "method": self.method,
            "gamma": self.problem.gamma,
            "qdot0": self.problem.qdot0,
            "delta": self.problem.delta,
            "box": self.problem.box,
            "nonlinear": self.problem.nonlinear,
            "cost": self.cost,
            "cost_terms": {
                "cop": self.cost_terms.cop,
                "com": self.cost_terms.com,
                "power": self.cost_terms.power,
            },
            "peak_torque": self.peak_torque,
            "peak_power": self.peak_power,
            "t_switch": self.t_switch,
            "gates": [
                {"name": g.name, "value": g.value, "tol": g.tol, "passed": g.passed}
                for g in self.gates
            ],
            "iterations": self.stats.iterations,
            "build_time_s": self.stats.build_time_s,
            "solve_time_s": self.stats.solve_time_s,
            "check_time_s": self.stats.check_time_s,
            "solver_status": self.stats.solver_status,
            "solver": self.stats.solver,
            "fast_path": self.stats.fast_path,
            "mesh": self.stats.mesh,
            "horizon": self.stats.horizon,
        }


@runtime_checkable
class OCPSolver(Protocol):
    """What every J2 solver offers (:class:`ocp.DirectSolver`, :class:`ocp.IndirectSolver`):
    a configured method that solves a problem, optionally from a neighbouring solution."""

    def solve(self, problem: J2Problem, *, warm_start: OCPResult | None = None) -> OCPResult:
        """Solve ``problem``; non-convergence is reported in the result's status."""
        ...


def empty_result(problem: J2Problem, status: SolveStatus, message: str, **stats) -> OCPResult:
    """A result without trajectory (unrecoverable impact, failed build...)."""
    e = np.empty(0)
    e2 = np.empty((0, 2))
    nan = math.nan
    return OCPResult(
        problem=problem,
        status=status,
        message=message,
        t=e,
        x=e2,
        u=e,
        costates=e2,
        x_cop=e,
        cost=nan,
        cost_terms=CostTerms(nan, nan, nan),
        peak_torque=nan,
        peak_power=nan,
        t_switch=nan,
        quad_t=e,
        quad_w=e,
        quad_x=e2,
        quad_u=e,
        gates=(),
        stats=SolveStats(**stats),
    )
