"""The approximate optimal compliance regulator (paper section II-C).

Fitting the switched law (14) to optimal trajectories of J2, simulating the plant in closed
loop under (14) or the LQR (6), and the largest impact each controller recovers from.

Public API
----------
SwitchedGains
    ``K1, D1, K2, D2`` of (14); ``SwitchedGains.from_lqr(model)`` is the LQR.
fit_regulator, fit_trajectory, RegulatorFit, PhaseFit, FitStatus
    Least squares in time on the torque; closed-loop trajectory matching; whether the law is
    usable (ok, not stabilizing, diverged).
ClosedLoop, simulate, Pulse, ClosedLoopResult, SimulationMetrics, SimStatus
    Event-based closed-loop simulation with saturation, noise, delay and force pulses.
largest_recoverable_impact, recoverable_impact_table, RecoveryTable, RecoveryRow
    Bisection on the impact.
switched_linear_response
    Exact (closed-form) response of the linear switched loop (15).
design_gains, design_from_optima, DesignResult, DesignConstraints, DesignMethod, DesignStatus
    Gains of (14) minimising the closed-loop J2 over a set of impacts, verified by simulation.
sensitivity_bands, SensitivityBands, GainBand, BandVariant, finite_horizon_fit
    How each regression gain moves with the fit's choices, and what that costs in closed loop.
PAPER_TABLE_II, TABLE_II_TOLERANCE
    The published rows of Table II and the tolerance of the reproduction against them.
"""

from fitting._bands import (
    BandVariant,
    FiniteHorizonFit,
    GainBand,
    SensitivityBands,
    finite_horizon_fit,
    sensitivity_bands,
)
from fitting._design import (
    DesignConstraints,
    DesignMethod,
    DesignResult,
    DesignStatus,
    ImpactDesign,
    check_impacts,
    design_from_optima,
    design_gains,
)
from fitting._fit import FitStatus, PhaseFit, RegulatorFit, fit_regulator, fit_trajectory
from fitting._gains import LinearResponse, SwitchedGains, switched_linear_response
from fitting._paper import PAPER_TABLE_II, TABLE_II_TOLERANCE
from fitting._recovery import (
    RecoveryRow,
    RecoveryTable,
    largest_recoverable_impact,
    recoverable_impact_table,
)
from fitting._simulate import (
    ClosedLoop,
    ClosedLoopResult,
    Pulse,
    SimStatus,
    SimulationMetrics,
    simulate,
)

__all__ = [
    "PAPER_TABLE_II",
    "TABLE_II_TOLERANCE",
    "BandVariant",
    "ClosedLoop",
    "ClosedLoopResult",
    "DesignConstraints",
    "DesignMethod",
    "DesignResult",
    "DesignStatus",
    "FiniteHorizonFit",
    "FitStatus",
    "GainBand",
    "ImpactDesign",
    "LinearResponse",
    "PhaseFit",
    "Pulse",
    "RecoveryRow",
    "RecoveryTable",
    "RegulatorFit",
    "SensitivityBands",
    "SimStatus",
    "SimulationMetrics",
    "SwitchedGains",
    "check_impacts",
    "design_from_optima",
    "design_gains",
    "finite_horizon_fit",
    "fit_regulator",
    "fit_trajectory",
    "largest_recoverable_impact",
    "recoverable_impact_table",
    "sensitivity_bands",
    "simulate",
    "switched_linear_response",
]
