"""Shared fixtures: one parametric solver per configuration for the whole session (building is
the expensive part), headless matplotlib, seeded randomness, reproducible hypothesis examples."""

from __future__ import annotations

import os

import matplotlib
import numpy as np
import pytest
from hypothesis import settings

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

# Property tests draw the same examples on every run and machine (derandomize) and keep no
# example database, so a pass or a failure is reproducible; HYPOTHESIS_PROFILE=explore draws
# fresh random examples for a search away from the fixed set.
settings.register_profile("reproducible", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False, database=None, max_examples=200)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "reproducible"))


@pytest.fixture(autouse=True)
def _seed() -> None:
    np.random.seed(12345)  # noqa: NPY002 - for any legacy global-state draw; tests use Generators


@pytest.fixture(scope="session")
def model():
    from ocp import PendulumModel

    return PendulumModel()


@pytest.fixture(scope="session")
def solver(model):
    from ocp import Collocation, DirectSolver

    return DirectSolver(model, Collocation())


@pytest.fixture(scope="session")
def box_solver(model):
    from ocp import Collocation, DirectSolver

    return DirectSolver(model, Collocation(), box=True)


@pytest.fixture(scope="session")
def paper_sweep(solver):
    """The paper's J2 sweep at qdot0 = ±0.9 (γ = 0…700 step 100), continuation in γ."""
    gammas = list(range(0, 701, 100))
    res = solver.sweep(gammas, [0.9, -0.9])
    return {(r.problem.qdot0, r.problem.gamma): r for r in res}
