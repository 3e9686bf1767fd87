"""Stability certificates of the switched compliance regulator (paper section II-C, eq. 13–15).

The loop switches between ``A1 = A + B [K1, D1]`` and ``A2 = A + B [K2, D2]`` (eq. 15).
Certificates:

1. :class:`QuadraticStabilityLMI` -- a common quadratic Lyapunov function (quadstab semantics);
   valid for arbitrary switching.
2. :func:`shorten_narendra` -- exact test whether such a function exists (2x2 modes).
3. :class:`ParameterDependentLMI` -- ``xᵀ(P0 + p P1)x`` with ``|dp/dt| <= nu`` (pdlstab semantics);
   for finite ``nu`` it does **not** cover switching.
4. :class:`PiecewiseQuadraticLMI` -- piecewise-quadratic function for the state-dependent law (14).
5. :class:`DwellTimeLMI` -- multiple Lyapunov functions (Geromel–Colaneri): the smallest
   certified dwell time between switches.
6. :func:`state_dependent_exact` (return map of the law 14) and :func:`arbitrary_switching_exact`
   (worst-case switching of planar systems).

:func:`certify` runs all of them on one gain set, :func:`certify_gain_sets` on a sweep, checking
expectations. Every certificate is a frozen dataclass (:class:`Certificate`) that records its
matrices, verified margin, assumptions, solver and versions, and serialises to JSON.
"""

from typing import TYPE_CHECKING

from ocp._lazy import lazy_attributes

# The LMIs need cvxpy, a heavy import; the submodules load on first use, so that the mode
# matrices and sign conditions of ``stability._core`` are cheap to import (``fitting`` does).
_SUBMODULE = {
    **dict.fromkeys(
        (
            "Certificate",
            "GainsLike",
            "Status",
            "SwitchedLoop",
            "Verdict",
            "gamma_of_label",
            "software_versions",
        ),
        "_core",
    ),
    **dict.fromkeys(
        (
            "ParameterDependentCertificate",
            "ParameterDependentLMI",
            "PiecewiseQuadraticCertificate",
            "PiecewiseQuadraticLMI",
            "QuadraticCertificate",
            "QuadraticStabilityLMI",
            "verify_parameter_dependent",
            "verify_piecewise",
            "verify_quadratic",
        ),
        "_lmi",
    ),
    **dict.fromkeys(
        (
            "ArbitrarySwitchingAnalysis",
            "CQLFTest",
            "StateDependentAnalysis",
            "arbitrary_switching_exact",
            "shorten_narendra",
            "simulate_state_dependent",
            "simulate_worst_case",
            "state_dependent_exact",
        ),
        "_planar",
    ),
    **dict.fromkeys(
        (
            "DwellTimeCertificate",
            "DwellTimeLMI",
            "FamilyCertificate",
            "certify_gain_family",
            "dwell_time_certificate",
            "verify_common",
            "verify_dwell",
        ),
        "_dwell",
    ),
    **dict.fromkeys(
        (
            "CERTIFICATE_NAMES",
            "CertificationReport",
            "Certifier",
            "Expectation",
            "ExpectationOutcome",
            "SweepReport",
            "certify",
            "certify_gain_sets",
        ),
        "certificate",
    ),
}


if TYPE_CHECKING:  # the eager imports, for type checkers and IDEs
    from stability._core import (
        Certificate,
        GainsLike,
        Status,
        SwitchedLoop,
        Verdict,
        gamma_of_label,
        software_versions,
    )
    from stability._dwell import (
        DwellTimeCertificate,
        DwellTimeLMI,
        FamilyCertificate,
        certify_gain_family,
        dwell_time_certificate,
        verify_common,
        verify_dwell,
    )
    from stability._lmi import (
        ParameterDependentCertificate,
        ParameterDependentLMI,
        PiecewiseQuadraticCertificate,
        PiecewiseQuadraticLMI,
        QuadraticCertificate,
        QuadraticStabilityLMI,
        verify_parameter_dependent,
        verify_piecewise,
        verify_quadratic,
    )
    from stability._planar import (
        ArbitrarySwitchingAnalysis,
        CQLFTest,
        StateDependentAnalysis,
        arbitrary_switching_exact,
        shorten_narendra,
        simulate_state_dependent,
        simulate_worst_case,
        state_dependent_exact,
    )
    from stability.certificate import (
        CERTIFICATE_NAMES,
        CertificationReport,
        Certifier,
        Expectation,
        ExpectationOutcome,
        SweepReport,
        certify,
        certify_gain_sets,
    )


__all__ = [
    "CERTIFICATE_NAMES",
    "ArbitrarySwitchingAnalysis",
    "CQLFTest",
    "Certificate",
    "CertificationReport",
    "Certifier",
    "DwellTimeCertificate",
    "DwellTimeLMI",
    "Expectation",
    "ExpectationOutcome",
    "FamilyCertificate",
    "GainsLike",
    "ParameterDependentCertificate",
    "ParameterDependentLMI",
    "PiecewiseQuadraticCertificate",
    "PiecewiseQuadraticLMI",
    "QuadraticCertificate",
    "QuadraticStabilityLMI",
    "StateDependentAnalysis",
    "Status",
    "SweepReport",
    "SwitchedLoop",
    "Verdict",
    "arbitrary_switching_exact",
    "certify",
    "certify_gain_family",
    "certify_gain_sets",
    "dwell_time_certificate",
    "gamma_of_label",
    "shorten_narendra",
    "simulate_state_dependent",
    "simulate_worst_case",
    "software_versions",
    "state_dependent_exact",
    "verify_common",
    "verify_dwell",
    "verify_parameter_dependent",
    "verify_piecewise",
    "verify_quadratic",
]

# PEP 562: the names above are imported from their submodule on first use
__getattr__, __dir__ = lazy_attributes(__name__, _SUBMODULE, __all__)
