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
design_gains, design_from_optima, DesignResult, DesignConstraints, DesignMethod, DesignStatus
    Gains of (14) minimising the closed-loop J2 over a set of impacts, verified by simulation.
sensitivity_bands, SensitivityBands, GainBand, BandVariant, finite_horizon_fit
    How each regression gain moves with the fit's choices, and what that costs in closed loop.
PAPER_TABLE_II, TABLE_II_TOLERANCE
    The published rows of Table II and the tolerance of the reproduction against them.
"""

from typing import TYPE_CHECKING

from ocp._lazy import lazy_attributes

# Each name loads its submodule on first use: a run that only fits and simulates does not
# import the design and sensitivity-band modules, and the published Table II
# (``PAPER_TABLE_II``, what a figure marks) costs no SciPy import.
_SUBMODULE = {
    **dict.fromkeys(
        (
            "BandVariant",
            "FiniteHorizonFit",
            "GainBand",
            "SensitivityBands",
            "finite_horizon_fit",
            "sensitivity_bands",
        ),
        "_bands",
    ),
    **dict.fromkeys(
        (
            "DesignConstraints",
            "DesignMethod",
            "DesignResult",
            "DesignStatus",
            "ImpactDesign",
            "check_impacts",
            "design_from_optima",
            "design_gains",
        ),
        "_design",
    ),
    **dict.fromkeys(
        (
            "FitStatus",
            "PhaseFit",
            "RegulatorFit",
            "fit_regulator",
            "fit_trajectory",
        ),
        "_fit",
    ),
    **dict.fromkeys(("LinearResponse", "SwitchedGains", "switched_linear_response"), "_gains"),
    **dict.fromkeys(("PAPER_TABLE_II", "TABLE_II_TOLERANCE"), "_paper"),
    **dict.fromkeys(
        (
            "RecoveryRow",
            "RecoveryTable",
            "largest_recoverable_impact",
            "recoverable_impact_table",
        ),
        "_recovery",
    ),
    **dict.fromkeys(
        (
            "CertificateVerdict",
            "DesignPoint",
            "EXPORT_FORMAT",
            "Regulator",
            "SwitchingRule",
        ),
        "_regulator",
    ),
    **dict.fromkeys(("GainSchedule", "MonotoneRun", "ScheduleFit", "fit_schedule"), "_schedule"),
    **dict.fromkeys(
        (
            "ClosedLoop",
            "ClosedLoopResult",
            "Pulse",
            "SimStatus",
            "SimulationMetrics",
            "simulate",
        ),
        "_simulate",
    ),
}

if TYPE_CHECKING:  # the eager imports, for type checkers and IDEs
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
    "BandVariant",
    "CertificateVerdict",
    "ClosedLoop",
    "ClosedLoopResult",
    "DesignConstraints",
    "DesignMethod",
    "DesignPoint",
    "DesignResult",
    "DesignStatus",
    "FiniteHorizonFit",
    "FitStatus",
    "GainBand",
    "GainSchedule",
    "ImpactDesign",
    "LinearResponse",
    "MonotoneRun",
    "PhaseFit",
    "Pulse",
    "RecoveryRow",
    "RecoveryTable",
    "Regulator",
    "RegulatorFit",
    "ScheduleFit",
    "SensitivityBands",
    "SimStatus",
    "SimulationMetrics",
    "SwitchedGains",
    "SwitchingRule",
    "check_impacts",
    "design_from_optima",
    "design_gains",
    "finite_horizon_fit",
    "fit_regulator",
    "fit_schedule",
    "fit_trajectory",
    "largest_recoverable_impact",
    "recoverable_impact_table",
    "sensitivity_bands",
    "simulate",
    "switched_linear_response",
]

# PEP 562: the names above are imported from their submodule on first use
__getattr__, __dir__ = lazy_attributes(__name__, _SUBMODULE, __all__)
