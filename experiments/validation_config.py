"""The ``validation:`` section of an experiment config: MuJoCo studies with real foot contact.

Impacts are given as the equivalent initial velocity ``qdot0`` [rad/s] of the pendulum model
(the paper's unit); the simulator receives the horizontal impulse at the CoM height that the
model maps to it (:meth:`ocp.PendulumModel.qdot0_to_impulse`). Nothing here imports MuJoCo, so
a config with a validation section loads (and its report renders) without the ``sim`` extra.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

if TYPE_CHECKING:  # pragma: no cover
    from experiments.config import ExperimentConfig

__all__ = [
    "CrossCheckConfig",
    "MonteCarloConfig",
    "RecoveryStudyConfig",
    "ValidationConfig",
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _impacts(v: list[float], name: str) -> list[float]:
    bad = [x for x in v if not math.isfinite(x) or x == 0]
    if bad:
        raise ValueError(f"{name} must be finite and nonzero rad/s, got {bad}")
    if len(set(v)) != len(v):
        raise ValueError(f"{name} values must not repeat, got {v}")
    return v


class CrossCheckConfig(_Strict):
    """MuJoCo against the pendulum model where the foot stays flat.

    ``qdot0``: impacts small enough that ``x_cop`` stays inside the foot for every controller.
    ``onset``: also find the impact at which the foot starts to rotate (by bisection, MuJoCo)
    and the pendulum's prediction of it (``x_cop`` reaches ``d1`` or ``-d2``).
    ``cop_margin``: the MuJoCo foot counts as rotating once its contact CoP comes this close
    to the sole's edge [m] (the contact is then on the edge only, and the foot pivots).
    """

    qdot0: list[float] = Field([0.1, 0.2, 0.3], min_length=1)
    #: length of these runs [s]; default the validation's ``duration``
    duration: float | None = Field(None, gt=0, le=120.0)
    elastic: list[bool] = Field([False, True], min_length=1)
    onset: bool = True
    onset_tol: float = Field(2e-3, gt=0, le=0.5)
    cop_margin: float = Field(5e-4, gt=0, le=0.01)
    #: the onset is found on these ankles only, and for each sole friction listed (empty: the
    #: robot's own); a high friction separates the CoP limit from the foot slipping
    onset_elastic: list[bool] = Field([False], min_length=1)
    onset_friction: list[float] = []

    @field_validator("onset_friction")
    @classmethod
    def _friction(cls, v: list[float]) -> list[float]:
        bad = [x for x in v if not math.isfinite(x) or x <= 0]
        if bad:
            raise ValueError(f"onset_friction must be > 0, got {bad}")
        return v

    @field_validator("qdot0")
    @classmethod
    def _qdot0(cls, v: list[float]) -> list[float]:
        return _impacts(v, "qdot0")


class RecoveryStudyConfig(_Strict):
    """Largest survivable impact per controller, by bisection on the impact."""

    tol: float = Field(0.01, gt=0, le=1.0)
    #: length of these runs [s]; default the validation's ``duration``
    duration: float | None = Field(None, gt=0, le=120.0)
    saturate: list[bool] = Field([False, True], min_length=1)
    elastic: list[bool] = Field([False, True], min_length=1)
    directions: list[Literal[1, -1]] = Field([1, -1], min_length=1)
    #: the bracket starts at this many times the pendulum's capture bound and grows by 1.5
    #: until the robot falls (real contact may recover more than the pendulum says)
    max_expansions: int = Field(6, ge=0, le=30)


class MonteCarloConfig(_Strict):
    """Robustness to model error and sensor imperfections.

    Each sample draws, uniformly and independently: the mass, CoM height (pendulum length) and
    inertia of the body scaled by ``1 ± mass``, ``1 ± com_height``, ``1 ± inertia``; the foot
    friction in ``friction``; the ankle spring ``K_p`` scaled by ``1 ± spring``; the velocity
    feedback delay in ``[0, delay]``. The velocity noise has standard deviation ``noise``. The
    controllers keep their nominal gains (designed on the nominal model). Sample ``i`` draws
    from ``numpy.random.default_rng([seed, i])``, so it does not depend on the executor, the
    chunking or on which samples ran before.
    """

    samples: int = Field(32, ge=1, le=1_000_000)
    #: length of these runs [s]; default the validation's ``duration``
    duration: float | None = Field(None, gt=0, le=120.0)
    seed: int = Field(0, ge=0)
    qdot0: float = 0.5
    mass: float = Field(0.10, ge=0, lt=1)
    com_height: float = Field(0.10, ge=0, lt=1)
    inertia: float = Field(0.10, ge=0, lt=1)
    friction: list[float] = Field([0.6, 1.2], min_length=2, max_length=2)
    spring: float = Field(0.20, ge=0, lt=1)
    noise: float = Field(0.01, ge=0, le=10.0)
    delay: float = Field(0.005, ge=0, le=0.2)
    elastic: bool = True
    saturate: bool = True
    #: samples per job sent to a worker (all controllers of a sample run in one job)
    chunk: int = Field(4, ge=1, le=10_000)

    @field_validator("qdot0")
    @classmethod
    def _qdot0(cls, v: float) -> float:
        return _impacts([v], "qdot0")[0]

    @field_validator("friction")
    @classmethod
    def _friction(cls, v: list[float]) -> list[float]:
        lo, hi = v
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo <= 0 or hi < lo:
            raise ValueError(f"friction must be [low, high] with 0 < low <= high, got {v}")
        return v


class ValidationConfig(_Strict):
    """MuJoCo validation of the paper's claims (see :mod:`sim.study`).

    Parameters
    ----------
    fit : str
        Fit group whose Table II gains the regulator (14) uses.
    gammas : list of float
        γ of the regulators (each must have a fit in ``fit``); the LQR is always included.
    optimal_gammas : list of float
        γ at which u* is replayed open loop (solved for each impact; may be empty).
    duration : float
        Length of each simulation [s].
    robot : dict
        Overrides of :class:`sim.RobotSpec` (foot mass, sole thickness, friction...), checked
        against the spec when the validation runs.
    power_qdot0 : float
        Impact at which the peak power of (14) is compared with the LQR's [rad/s].
    render : bool
        Render a few frames of one impact per controller (needs an OpenGL context).
    render_qdot0 : float
        The impact of the rendered runs [rad/s] (rigid ankle, no saturation).
    """

    fit: str = Field(min_length=1)
    gammas: list[float] = Field([100.0, 400.0, 700.0], min_length=1)
    optimal_gammas: list[float] = [700.0]
    duration: float = Field(5.0, gt=0, le=120.0)
    robot: dict[str, float] = {}
    power_qdot0: float = 0.5
    cross_check: CrossCheckConfig | None = CrossCheckConfig()
    recovery: RecoveryStudyConfig | None = RecoveryStudyConfig()
    monte_carlo: MonteCarloConfig | None = None
    render: bool = False
    render_qdot0: float = 1.2

    @field_validator("gammas", "optimal_gammas")
    @classmethod
    def _gammas(cls, v: list[float]) -> list[float]:
        bad = [g for g in v if not math.isfinite(g) or g < 0]
        if bad:
            raise ValueError(f"gamma must be finite and >= 0, got {bad}")
        if len(set(v)) != len(v):
            raise ValueError(f"gamma values must not repeat, got {v}")
        return v

    @field_validator("power_qdot0", "render_qdot0")
    @classmethod
    def _power(cls, v: float, info) -> float:
        return _impacts([v], info.field_name)[0]

    @field_validator("robot")
    @classmethod
    def _robot(cls, v: dict[str, float]) -> dict[str, float]:
        bad = {k: x for k, x in v.items() if not math.isfinite(x)}
        if bad:
            raise ValueError(f"robot overrides must be finite numbers, got {bad}")
        return v

    @model_validator(mode="after")
    def _something(self) -> ValidationConfig:
        if self.cross_check is None and self.recovery is None and self.monte_carlo is None:
            raise ValueError("validation needs at least one of cross_check, recovery, monte_carlo")
        return self

    def problem_with(self, config: ExperimentConfig) -> tuple[str, tuple] | None:
        """What does not match ``config`` (the fit group, a γ not swept), with its key path."""
        names = [f.name for f in config.fits]
        if self.fit not in names:
            return (f"unknown fit group {self.fit!r}; defined: {names}", ("validation", "fit"))
        swept = set(config.sweep.gamma)
        missing = sorted(set(self.gammas) - swept)
        if missing:
            return (
                f"gamma {missing} not in sweep.gamma ({sorted(swept)}): no fitted gains there",
                ("validation", "gammas"),
            )
        return None
