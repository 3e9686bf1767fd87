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
Regulator, SwitchingRule, GainSchedule
    The law (14) as a controller with its switching state (hysteresis, dwell, saturation, gain
    schedule), loadable from ``ankle export``; the simulation switches by the same rule.
switched_linear_response
    Exact (closed-form) response of the linear switched loop (15).
PAPER_TABLE_II, TABLE_II_TOLERANCE
    The published rows of Table II and the tolerance of the reproduction against them.
"""

from fitting._fit import FitStatus, PhaseFit, RegulatorFit, fit_regulator, fit_trajectory
from fitting._gains import LinearResponse, SwitchedGains, switched_linear_response
from fitting._paper import PAPER_TABLE_II, TABLE_II_TOLERANCE
from fitting._recovery import (
    RecoveryRow,
    RecoveryTable,
    largest_recoverable_impact,
    recoverable_impact_table,
)
from fitting._regulator import (
    EXPORT_FORMAT,
    CertificateVerdict,
    DesignPoint,
    Regulator,
    SwitchingRule,
)
from fitting._schedule import GainSchedule, MonotoneRun, ScheduleFit, fit_schedule
from fitting._simulate import (
    ClosedLoop,
    ClosedLoopResult,
    Pulse,
    SimStatus,
    SimulationMetrics,
    simulate,
)

__all__ = [
    "EXPORT_FORMAT",
    "PAPER_TABLE_II",
    "TABLE_II_TOLERANCE",
    "CertificateVerdict",
    "ClosedLoop",
    "ClosedLoopResult",
    "DesignPoint",
    "FitStatus",
    "GainSchedule",
    "LinearResponse",
    "MonotoneRun",
    "PhaseFit",
    "Pulse",
    "RecoveryRow",
    "RecoveryTable",
    "Regulator",
    "RegulatorFit",
    "ScheduleFit",
    "SimStatus",
    "SimulationMetrics",
    "SwitchedGains",
    "SwitchingRule",
    "fit_regulator",
    "fit_schedule",
    "fit_trajectory",
    "largest_recoverable_impact",
    "recoverable_impact_table",
    "simulate",
    "switched_linear_response",
]
