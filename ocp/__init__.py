"""Plant model and optimal control of the ankle balancing problem (paper section II-A, II-B).

Public API
----------
PendulumModel, LQRGains
    Table I parameters, linear/nonlinear dynamics, x_cop, LQR closed form (eq. 6) with its
    closed-loop trajectory and cost split, capture bound.
J2Problem, OCPResult, SolveStatus, SolveStats, Gate, CostTerms
    Problem description and the frozen result of a solve (pickles; ``to_payload``/``to_dict``
    and back).
OCPSolver
    The interface both solvers share: ``solve(problem, *, warm_start=None) -> OCPResult``.
Collocation, GateTolerances, DirectSolver, solve_j2, DirectWarmStart
    J2 (eq. 8) by direct collocation in CasADi, solved by IPOPT, with quality gates.
PontryaginBVP, IndirectSolver, solve_indirect, cross_check, CrossCheck, IndirectWarmStart
    The Pontryagin boundary-value problem (10)-(12) with scipy's ``solve_bvp``.
to_jsonable, from_jsonable
    The project's JSON encoding of NaN and ±inf (the strings "nan", "inf", "-inf").
"""

from typing import TYPE_CHECKING

from ocp._lazy import lazy_attributes

# The solvers need CasADi and most of SciPy (optimize, integrate), heavy imports: the
# submodules load on first use, so that the plant model and the result types (what a config,
# the store and the report read) are cheap to import.
_SUBMODULE = {
    **dict.fromkeys(("from_jsonable", "to_jsonable"), "_json"),
    # the settings classes from their own module: validating a config needs no solver
    **dict.fromkeys(("Collocation", "GateTolerances", "PontryaginBVP"), "_settings"),
    **dict.fromkeys(("DirectSolver", "solve_j2"), "collocation"),
    **dict.fromkeys(("CrossCheck", "IndirectSolver", "cross_check", "solve_indirect"), "indirect"),
    **dict.fromkeys(("LQRGains", "PendulumModel"), "model"),
    **dict.fromkeys(
        (
            "CostTerms",
            "DirectWarmStart",
            "Gate",
            "IndirectWarmStart",
            "J2Problem",
            "OCPResult",
            "OCPSolver",
            "SolveStats",
            "SolveStatus",
        ),
        "result",
    ),
}


if TYPE_CHECKING:  # the eager imports, for type checkers and IDEs
    from ocp._json import from_jsonable, to_jsonable
    from ocp._settings import Collocation, GateTolerances, PontryaginBVP
    from ocp.collocation import DirectSolver, solve_j2
    from ocp.indirect import CrossCheck, IndirectSolver, cross_check, solve_indirect
    from ocp.model import LQRGains, PendulumModel
    from ocp.result import (
        CostTerms,
        DirectWarmStart,
        Gate,
        IndirectWarmStart,
        J2Problem,
        OCPResult,
        OCPSolver,
        SolveStats,
        SolveStatus,
    )

__all__ = [
    "Collocation",
    "CostTerms",
    "CrossCheck",
    "DirectSolver",
    "DirectWarmStart",
    "Gate",
    "GateTolerances",
    "IndirectSolver",
    "IndirectWarmStart",
    "J2Problem",
    "LQRGains",
    "OCPResult",
    "OCPSolver",
    "PendulumModel",
    "PontryaginBVP",
    "SolveStats",
    "SolveStatus",
    "cross_check",
    "from_jsonable",
    "solve_indirect",
    "solve_j2",
    "to_jsonable",
]

# PEP 562: the names above are imported from their submodule on first use
__getattr__, __dir__ = lazy_attributes(__name__, _SUBMODULE, __all__)
