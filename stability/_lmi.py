"""LMI certificates of the switched loop (15), in cvxpy, solved by Clarabel.

Each LMI is built once as a DPP problem whose parameters are the (time-scaled) modes and the rate
bound, and re-solved for every gain set of a sweep. Every certificate the solver proposes is checked
again in numpy on the returned matrices (:func:`verify_quadratic`,
:func:`verify_parameter_dependent`, :func:`verify_piecewise`); only cvxpy status ``optimal`` is
accepted.

Scaling. The solver sees ``A_i / s`` with ``s = max_i ||A_i||_2`` (a change of time scale, which
leaves every certificate invariant) and Lyapunov matrices normalised to ``I/kappa <= P <= I``. The
reported matrices are rescaled to the normalisation of MATLAB's quadstab,
``I <= P <= kappa I``, and ``tmin`` is reported for the unscaled modes in that normalisation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import cvxpy as cp
import numpy as np

from stability._core import Certificate, GainsLike, Status, SwitchedLoop, as_loop

__all__ = [
    "ParameterDependentCertificate",
    "ParameterDependentLMI",
    "PiecewiseQuadraticCertificate",
    "PiecewiseQuadraticLMI",
    "QuadraticCertificate",
    "QuadraticStabilityLMI",
    "verify_parameter_dependent",
    "verify_piecewise",
    "verify_quadratic",
]

#: Default bound on cond(P) (MATLAB's quadstab has an option for it; see Notes of the classes).
DEFAULT_KAPPA = 1e4
#: Default verification margin. Clarabel's default tolerances are 1e-8 (feasibility, gap); a
#: margin of 1e-6 in the normalised units of the verify_* functions is 100x above them.
DEFAULT_MARGIN_TOL = 1e-6


# -- independent verification (numpy only) ----------------------------------------------------


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def _lyap(A: np.ndarray, P: np.ndarray) -> np.ndarray:
    return _sym(A.T @ P + P @ A)


def _pos_margin(P: np.ndarray) -> float:
    """``lambda_min(P) / ||P||``: in (0, 1] iff P is positive definite."""
    ev = np.linalg.eigvalsh(P)
    return float(ev[0] / max(abs(ev[-1]), abs(ev[0]), np.finfo(float).tiny))


def _neg_margin(M: np.ndarray, scale: float) -> float:
    """``-lambda_max(M) / scale``: positive iff M is negative definite."""
    return float(-np.linalg.eigvalsh(M)[-1] / scale)


def verify_quadratic(A1: np.ndarray, A2: np.ndarray, P: np.ndarray) -> tuple[float, str]:
    """Check a common quadratic Lyapunov function in numpy, independently of the solver.

    Parameters
    ----------
    A1, A2 : numpy.ndarray, shape (2, 2)
        The modes.
    P : numpy.ndarray, shape (2, 2)
        Candidate; it is symmetrised first.

    Returns
    -------
    margin : float
        ``min(lambda_min(P)/||P||, -lambda_max(A_iᵀP + P A_i) / (2 ||A_i|| ||P||))``. Both terms
        are dimensionless and at most 1 (``|xᵀ(AᵀP+PA)x| <= 2||A|| ||P|| |x|²``); the certificate
        is valid iff ``margin > 0``.
    detail : str
        The individual terms.
    """
    P = _sym(np.asarray(P, dtype=float))
    if not np.all(np.isfinite(P)):
        return -math.inf, "P is not finite"
    nP = np.linalg.norm(P, 2)
    terms = {"P > 0": _pos_margin(P)}
    for i, A in ((1, A1), (2, A2)):
        scale = 2.0 * np.linalg.norm(A, 2) * nP or 1.0
        terms[f"A{i}ᵀP + P A{i} < 0"] = _neg_margin(_lyap(A, P), scale)
    return min(terms.values()), ", ".join(f"{k}: {v:.3g}" for k, v in terms.items())


def verify_parameter_dependent(
    A1: np.ndarray, A2: np.ndarray, P0: np.ndarray, P1: np.ndarray, rate_bound: float
) -> tuple[float, str]:
    """Check the Gahinet–Apkarian–Chilali conditions for ``V = xᵀ(P0 + p P1)x`` in numpy.

    With ``A(p) = A1 + p AΔ``, ``AΔ = A2 - A1``, ``P(p) = P0 + p P1``, ``|dp/dt| <= nu``,

        L(p, ṗ) = A(p)ᵀP(p) + P(p)A(p) + ṗ P1 = (1-p) L(0, ṗ) + p L(1, ṗ) - p(1-p) C,

    with ``C = AΔᵀP1 + P1 AΔ``. ``L`` is affine in ``ṗ``, so ``ṗ = ±nu`` suffice, and
    ``-p(1-p) C <= max(0, -lambda_min(C))/4 · I``. The check therefore requires, for each vertex
    and sign, ``lambda_max(L) + max(0, -lambda_min(C))/4 < 0`` -- a tiny violation of the
    multi-convexity condition ``C >= 0`` returned by the solver is accounted for, not ignored.

    Parameters
    ----------
    A1, A2 : numpy.ndarray
        Modes (vertices p = 0 and p = 1).
    P0, P1 : numpy.ndarray
        Candidate; symmetrised first.
    rate_bound : float
        ``nu >= 0``; ``math.inf`` requires ``P1 = 0``.

    Returns
    -------
    margin : float
        Minimum over ``P(0), P(1) > 0`` (as in :func:`verify_quadratic`) and the vertex
        conditions, each divided by ``2||A_v|| ||P_v|| + nu ||P1||``.
    detail : str
        The individual terms.
    """
    P0 = _sym(np.asarray(P0, dtype=float))
    P1 = _sym(np.asarray(P1, dtype=float))
    if not (np.all(np.isfinite(P0)) and np.all(np.isfinite(P1))):
        return -math.inf, "P0 or P1 is not finite"
    Ad = A2 - A1
    C = _lyap(Ad, P1)
    c_neg = max(0.0, -float(np.linalg.eigvalsh(C)[0]))
    nu = 0.0 if math.isinf(rate_bound) else rate_bound
    terms: dict[str, float] = {}
    if math.isinf(rate_bound) and np.any(P1 != 0.0):
        terms["P1 = 0 (unbounded rate)"] = -float(np.linalg.norm(P1, 2))
    for v, (A, P) in enumerate(((A1, P0), (A2, P0 + P1))):
        terms[f"P({v}) > 0"] = _pos_margin(P)
        scale = (
            2.0 * np.linalg.norm(A, 2) * np.linalg.norm(P, 2) + nu * np.linalg.norm(P1, 2)
        ) or 1.0
        for sgn in (1.0, -1.0):
            L = _lyap(A, P) + sgn * nu * P1
            lam = float(np.linalg.eigvalsh(L)[-1]) + 0.25 * c_neg
            terms[f"L({v}, {'+' if sgn > 0 else '-'}nu) < 0"] = -lam / scale
    detail = ", ".join(f"{k}: {v:.3g}" for k, v in terms.items())
    return min(terms.values()), detail + f" (multi-convexity deficit {c_neg:.2g})"


def verify_piecewise(
    A1: np.ndarray, A2: np.ndarray, P1: np.ndarray, P2: np.ndarray
) -> tuple[float, str]:
    """Check a piecewise-quadratic Lyapunov function for the switching line ``qdot = 0`` in numpy.

    ``V(x) = xᵀ P1 x`` on ``qdot0·qdot > 0`` and ``xᵀ P2 x`` on ``qdot0·qdot <= 0``. Continuity on
    the line ``x = (q, 0)`` is ``P1[0, 0] = P2[0, 0]``; the caller passes matrices for which it
    holds exactly (the solver's equality is enforced by projection before this check). Because a
    quadratic form takes the same value at ``x`` and ``-x``, "negative on a half-plane" is
    "negative definite", so each mode needs ``A_iᵀP_i + P_iA_i < 0`` and ``P_i > 0``.

    Returns
    -------
    margin : float
        As in :func:`verify_quadratic`, over both modes; ``-inf`` if continuity fails.
    detail : str
        The individual terms.
    """
    P1 = _sym(np.asarray(P1, dtype=float))
    P2 = _sym(np.asarray(P2, dtype=float))
    if not (np.all(np.isfinite(P1)) and np.all(np.isfinite(P2))):
        return -math.inf, "P1 or P2 is not finite"
    if P1[0, 0] != P2[0, 0]:
        return -math.inf, f"V is discontinuous on qdot = 0: P1[0,0] = {P1[0, 0]!r} != {P2[0, 0]!r}"
    terms = {}
    for i, (A, P) in enumerate(((A1, P1), (A2, P2)), start=1):
        terms[f"P{i} > 0"] = _pos_margin(P)
        scale = 2.0 * np.linalg.norm(A, 2) * np.linalg.norm(P, 2) or 1.0
        terms[f"A{i}ᵀP{i} + P{i}A{i} < 0"] = _neg_margin(_lyap(A, P), scale)
    return min(terms.values()), ", ".join(f"{k}: {v:.3g}" for k, v in terms.items())


# -- certificate types ------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class QuadraticCertificate(Certificate):
    """Quadratic stability of the polytope {A1, A2} (MATLAB quadstab semantics).

    Attributes
    ----------
    tmin : float
        Optimal ``tau`` of ``min tau s.t. I <= P <= kappa I, A_iᵀP + P A_i <= tau I``; the LMI
        certifies iff ``tmin < 0`` (and the numpy check passes). Its magnitude scales with
        ``kappa`` when negative; only its sign is meaningful. The solver works with
        ``I/kappa <= P <= I``, where the optimal ``tau`` is of order ``1/kappa``, so Clarabel's
        default tolerances (1e-8) give ``tmin`` to about ``kappa * 1e-8`` relative (1e-8 to
        1e-4 on the Table II gains); tighter ``solver_options`` give more digits.
    kappa : float
        Bound on cond(P).
    margin_tol : float
        Margin the numpy check required.

    ``matrices["P"]`` is the common Lyapunov matrix (``I <= P <= kappa I``).
    """

    kind: ClassVar[str] = "quadratic"
    tmin: float
    kappa: float
    margin_tol: float


@dataclass(frozen=True, kw_only=True, eq=False)
class ParameterDependentCertificate(Certificate):
    """Parameter-dependent Lyapunov function ``xᵀ(P0 + p P1)x`` (MATLAB pdlstab semantics).

    Attributes
    ----------
    tmin, kappa, margin_tol : float
        As in :class:`QuadraticCertificate`, for the vertex conditions.
    rate_bound : float
        ``nu``, the bound on ``|dp/dt|`` the certificate assumes [1/s]; ``0`` freezes the
        parameter, ``inf`` is quadratic stability (``P1 = 0``).

    ``matrices["P0"]``, ``matrices["P1"]``. ``covers_switching`` is True only for ``nu = inf``.
    """

    kind: ClassVar[str] = "parameter_dependent"
    tmin: float
    kappa: float
    margin_tol: float
    rate_bound: float


@dataclass(frozen=True, kw_only=True, eq=False)
class PiecewiseQuadraticCertificate(Certificate):
    """Piecewise-quadratic Lyapunov function for the state-dependent law (14) (Johansson–Rantzer).

    ``matrices["P1"]`` on ``qdot0·qdot > 0``, ``matrices["P2"]`` on ``qdot0·qdot <= 0``, with
    ``P1[0, 0] == P2[0, 0]`` exactly (continuity on ``qdot = 0``). ``tmin``, ``kappa`` and
    ``margin_tol`` as in :class:`QuadraticCertificate`.
    """

    kind: ClassVar[str] = "piecewise_quadratic"
    tmin: float
    kappa: float
    margin_tol: float


# -- LMI problems -----------------------------------------------------------------------------

_QUADRATIC_ASSUMPTIONS = (
    "xdot = A_i x with A_i in {A1, A2}, switching arbitrary (any law, arbitrarily fast)",
    "V(x) = xᵀ P x common to both modes (quadstab semantics)",
    "cond(P) <= kappa: a failed LMI says only that no such P exists; the Shorten–Narendra test "
    "decides whether a common quadratic Lyapunov function exists at all",
)


class _LMIProblem:
    """Common machinery: settings, time scaling, the solve call, status handling."""

    name: ClassVar[str] = ""

    def __init__(
        self,
        *,
        kappa: float = DEFAULT_KAPPA,
        margin_tol: float = DEFAULT_MARGIN_TOL,
        solver: str = "CLARABEL",
        solver_options: Mapping[str, Any] | None = None,
    ) -> None:
        kappa = float(kappa)
        if not (math.isfinite(kappa) and kappa > 1.0):
            raise ValueError(f"kappa (bound on cond(P)) must be finite and > 1, got {kappa!r}")
        margin_tol = float(margin_tol)
        if not (math.isfinite(margin_tol) and 0.0 < margin_tol < 1.0):
            raise ValueError(f"margin_tol must be in (0, 1), got {margin_tol!r}")
        if not isinstance(solver, str) or solver.upper() not in cp.installed_solvers():
            raise ValueError(f"solver must be one of {cp.installed_solvers()}, got {solver!r}")
        self.kappa = kappa
        self.margin_tol = margin_tol
        self.solver = solver.upper()
        self.solver_options = dict(solver_options or {})
        self._A1 = cp.Parameter((2, 2), name="A1_scaled")
        self._A2 = cp.Parameter((2, 2), name="A2_scaled")
        self._tau = cp.Variable(name="tau")
        self._problem = self._build()
        if not self._problem.is_dpp():  # pragma: no cover - guards future edits
            raise RuntimeError(f"{type(self).__name__}: the LMI is not DPP")

    @property
    def problem(self) -> cp.Problem:
        """The cvxpy problem, built once (DPP); parameters change between solves."""
        return self._problem

    def _build(self) -> cp.Problem:  # pragma: no cover - abstract
        raise NotImplementedError

    def _set_modes(self, loop: SwitchedLoop) -> float:
        s = max(np.linalg.norm(loop.A1, 2), np.linalg.norm(loop.A2, 2))
        self._A1.value = loop.A1 / s
        self._A2.value = loop.A2 / s
        return float(s)

    def _solve_problem(self) -> str:
        """Run the solver; return the raw cvxpy status (``"solver_error: ..."`` on exceptions)."""
        # warm_start=False gives every solve a fresh Clarabel solver. cvxpy's default reuses the
        # previous one through update(), which keeps the equilibration computed for the previous
        # data: the optimum then moves within the solver's tolerance (about kappa * 1e-8
        # relative in tmin) depending on what was solved before. The DPP canonicalisation is
        # still reused; only the small solver set-up is repeated.
        opts = {"warm_start": False, **self.solver_options}
        try:
            self._problem.solve(solver=self.solver, **opts)
        except cp.error.SolverError as exc:
            return f"solver_error: {exc}"
        return str(self._problem.status)

    def _common(self, loop: SwitchedLoop) -> dict[str, Any]:
        return {"solver": self.solver, "A1": loop.A1, "A2": loop.A2}

    def _not_optimal(self, status: str) -> str:
        return f"cvxpy status {status!r}; only 'optimal' is accepted"

    @staticmethod
    def _not_stabilizing(cls: type, loop: SwitchedLoop, base: dict[str, Any]):
        """The certificate of a mode that is not stable on its own, or None."""
        bad = loop.not_stabilizing_reason()
        if not bad:
            return None
        return cls(
            certified=False,
            status=Status.NOT_STABILIZING,
            reason=bad,
            margin=math.nan,
            matrices={},
            verified=False,
            solver_status="not solved",
            tmin=math.nan,
            **base,
        )

    def _solver_failed(self, cls: type, raw: str, base: dict[str, Any]):
        """The certificate of a solve whose cvxpy status is not ``optimal``."""
        return cls(
            certified=False,
            status=Status.SOLVER_FAILED,
            reason=self._not_optimal(raw),
            margin=math.nan,
            matrices={},
            verified=False,
            solver_status=raw,
            tmin=math.nan,
            **base,
        )

    #: what checked the solver's matrices, in the reason of a failed verification
    _check_name = "the numpy check"

    def _certify(self, cls: type, loop: SwitchedLoop, base: dict[str, Any], **params: Any):
        """The common skeleton of every LMI certificate.

        Modes that are not Hurwitz are answered without solving; otherwise the LMI is solved
        (``_prepare`` sets the parameters beyond the modes), its matrices are re-checked in
        numpy (``_extract``), and the verdict is certified only if ``tmin < 0`` *and* the check
        passes with ``margin_tol``. ``params`` go to the hooks.
        """
        early = self._not_stabilizing(cls, loop, base)
        if early is not None:
            return early
        s = self._set_modes(loop)
        self._prepare(s, **params)
        raw = self._solve_problem()
        if raw != cp.OPTIMAL:
            return self._solver_failed(cls, raw, base)
        matrices, margin, detail = self._extract(loop, **params)
        tmin = float(self._tau.value) * s * self.kappa
        verified = margin > self.margin_tol
        if tmin >= 0.0:
            status, verified = Status.NOT_CERTIFIED, False
            reason = self._infeasible_reason(tmin, **params)
        elif not verified:
            status = Status.VERIFICATION_FAILED
            reason = (
                f"solver returned tmin = {tmin:.6g} < 0 but {self._check_name} gave margin "
                f"{margin:.3g} <= {self.margin_tol:g} ({detail})"
            )
        else:
            status = Status.CERTIFIED
            reason = self._certified_reason(tmin, detail, **params)
        return cls(
            certified=status is Status.CERTIFIED,
            status=status,
            reason=reason,
            margin=margin,
            matrices=matrices,
            verified=verified,
            solver_status=raw,
            tmin=tmin,
            **base,
        )

    def _prepare(self, scale: float, **params: Any) -> None:
        """Set the problem's parameters other than the (scaled) modes."""

    def _extract(self, loop: SwitchedLoop, **params: Any) -> tuple[dict, float, str]:
        """The solver's matrices in the reported normalisation, their numpy margin and detail."""
        raise NotImplementedError

    def _infeasible_reason(self, tmin: float, **params: Any) -> str:
        raise NotImplementedError

    def _certified_reason(self, tmin: float, detail: str, **params: Any) -> str:
        raise NotImplementedError


class QuadraticStabilityLMI(_LMIProblem):
    """Quadratic-stability LMI (quadstab semantics), built once, solved for many loops.

    ``min tau  s.t.  I <= P <= kappa I,  A_iᵀP + P A_i <= tau I  (i = 1, 2)``; certified iff
    ``tmin < 0`` and the returned ``P`` passes :func:`verify_quadratic` with ``margin_tol``.

    Parameters
    ----------
    kappa : float
        Bound on cond(P) (keeps ``tau`` bounded below; quadstab has the same option).
    margin_tol : float
        Margin the numpy check requires.
    solver : str
        cvxpy solver name.
    solver_options : mapping, optional
        Keyword arguments for :meth:`cvxpy.Problem.solve`.

    Notes
    -----
    A common quadratic Lyapunov function proves exponential stability under arbitrary switching
    between A1 and A2 (section II-C). Infeasibility only shows that no ``P`` with
    ``cond(P) <= kappa`` exists; see :func:`stability.shorten_narendra` for the exact answer.

    Examples
    --------
    >>> lmi = QuadraticStabilityLMI()
    >>> cert = lmi.solve(SwitchedLoop.from_gains(115.088, 10.36, 76.86, 18.67))
    >>> cert.certified, cert.status.value
    (True, 'certified')
    """

    name = "quadratic"

    def _build(self) -> cp.Problem:
        I2 = np.eye(2)
        self._P = cp.Variable((2, 2), symmetric=True, name="P")
        self._S = [cp.Variable((2, 2), symmetric=True, name=f"S{i}") for i in (1, 2)]
        cons = [self._P >> I2 / self.kappa, self._P << I2]
        for A, S in zip((self._A1, self._A2), self._S, strict=True):
            cons += [S == A.T @ self._P + self._P @ A, S << self._tau * I2]
        return cp.Problem(cp.Minimize(self._tau), cons)

    _check_name = "the numpy check of P"

    def solve(self, loop: SwitchedLoop | GainsLike) -> QuadraticCertificate:
        """Solve for one loop.

        Parameters
        ----------
        loop : SwitchedLoop or SwitchedGains
            The two modes, or the gains of (14) (any object with ``K1, D1, K2, D2``).

        Returns
        -------
        QuadraticCertificate
            ``status`` is one of ``certified``, ``not certified`` (``tmin >= 0``), ``verification
            failed``, ``solver failed`` or ``not stabilizing``.
        """
        loop = as_loop(loop)
        base = dict(
            assumptions=_QUADRATIC_ASSUMPTIONS,
            covers_switching=True,
            kappa=self.kappa,
            margin_tol=self.margin_tol,
            **self._common(loop),
        )
        return self._certify(QuadraticCertificate, loop, base)

    def _extract(self, loop: SwitchedLoop) -> tuple[dict, float, str]:
        P = self.kappa * _sym(np.asarray(self._P.value))
        margin, detail = verify_quadratic(loop.A1, loop.A2, P)
        return {"P": P}, margin, detail

    def _infeasible_reason(self, tmin: float) -> str:
        return (
            f"tmin = {tmin:.6g} >= 0: no P with I <= P <= {self.kappa:g} I makes both "
            "A_iᵀP + P A_i negative definite (not by itself a proof that no common quadratic "
            "Lyapunov function exists)"
        )

    def _certified_reason(self, tmin: float, detail: str) -> str:
        return f"common P found, tmin = {tmin:.6g} < 0; numpy check: {detail}"


def _pdl_assumptions(rate_bound: float) -> tuple[str, ...]:
    common = (
        "A(p) = A1 + p (A2 - A1) with p(t) in [0, 1] (the polytope of eq. 15)",
        "V(x, p) = xᵀ (P0 + p P1) x; multi-convexity (A2-A1)ᵀP1 + P1(A2-A1) >= 0 makes the vertex "
        "conditions sufficient (Gahinet, Apkarian, Chilali 1996)",
    )
    if rate_bound == 0.0:
        rate = (
            "nu = 0: p is constant in time (pdlstab's time-invariant semantics); the certificate "
            "proves that every frozen convex combination of A1, A2 is stable -- it does NOT cover "
            "switching between them",
        )
    elif math.isinf(rate_bound):
        rate = (
            "nu = inf: the rate is unbounded, P1 = 0, and the certificate is quadratic stability; "
            "it covers arbitrary switching",
        )
    else:
        rate = (
            f"p(t) is differentiable with |dp/dt| <= nu = {rate_bound:g} 1/s; switching between "
            "A1 and A2 makes p jump between 0 and 1 (unbounded rate) and is NOT covered",
        )
    return common + rate


def check_rate_bound(rate_bound: Any) -> float:
    """Validate ``nu``: a real number ``>= 0``; ``math.inf`` (unbounded rate) is allowed."""
    try:
        nu = float(rate_bound)
    except (TypeError, ValueError):
        raise ValueError(f"rate_bound must be a real number >= 0, got {rate_bound!r}") from None
    if math.isnan(nu) or nu < 0.0:
        raise ValueError(f"rate_bound must be >= 0 (inf allowed), got {nu!r}")
    return nu


class ParameterDependentLMI(_LMIProblem):
    """Parameter-dependent Lyapunov function LMI (pdlstab semantics), built once.

    With ``A(p) = A1 + p AΔ``, ``P(p) = P0 + p P1``, ``p in [0, 1]``, ``|dp/dt| <= nu``:

        min tau  s.t.  I <= P(v) <= kappa I,
                       A(v)ᵀP(v) + P(v)A(v) ± nu P1 <= tau I      (v = 0, 1),
                       AΔᵀP1 + P1 AΔ >= 0                          (multi-convexity in p),

    certified iff ``tmin < 0`` and :func:`verify_parameter_dependent` passes.

    Notes
    -----
    ``dV/dt = xᵀ(A(p)ᵀP(p) + P(p)A(p) + ṗ P1)x`` is affine in ``ṗ`` and, thanks to the
    multi-convexity constraint, convex in ``p``; negativity at the four vertices of
    ``[0, 1] x [-nu, nu]`` then implies negativity everywhere (Gahinet, Apkarian, Chilali, IEEE TAC
    41(3), 1996). For ``nu = 0`` the certificate is about a *frozen* parameter. Switching between
    A1 and A2 is a parameter that jumps between 0 and 1, i.e. an unbounded rate, so no finite
    ``nu`` covers it; ``nu = inf`` forces ``P1 = 0`` and is quadratic stability. Contrary to
    section II-C of the paper, polyquadratic stability in pdlstab's sense does not ensure
    stability "no matter how fast the switching occurs".
    """

    name = "parameter_dependent"

    def _build(self) -> cp.Problem:
        I2 = np.eye(2)
        self._nu = cp.Parameter(nonneg=True, name="nu_scaled")
        self._free = cp.Parameter(nonneg=True, name="P1_free")  # 0 forces P1 = 0 (nu = inf)
        self._P0 = cp.Variable((2, 2), symmetric=True, name="P0")
        self._P1 = cp.Variable((2, 2), symmetric=True, name="P1")
        Ad = self._A2 - self._A1
        C = cp.Variable((2, 2), symmetric=True, name="C")
        cons = [C == Ad.T @ self._P1 + self._P1 @ Ad, C >> 0, (1 - self._free) * self._P1 == 0]
        for A, P in ((self._A1, self._P0), (self._A2, self._P0 + self._P1)):
            cons += [P >> I2 / self.kappa, P << I2]
            for sgn in (1.0, -1.0):
                S = cp.Variable((2, 2), symmetric=True)
                cons += [S == A.T @ P + P @ A + sgn * self._nu * self._P1, S << self._tau * I2]
        return cp.Problem(cp.Minimize(self._tau), cons)

    def solve(
        self, loop: SwitchedLoop | GainsLike, rate_bound: float = 0.0
    ) -> ParameterDependentCertificate:
        """Solve for one loop and rate bound.

        Parameters
        ----------
        loop : SwitchedLoop or SwitchedGains
            The two modes (vertices ``p = 0`` and ``p = 1``), or the gains of (14).
        rate_bound : float
            ``nu >= 0`` [1/s]; ``0`` (default) is pdlstab's frozen parameter, ``math.inf`` is
            quadratic stability.

        Returns
        -------
        ParameterDependentCertificate

        Raises
        ------
        ValueError
            If ``rate_bound`` is negative or NaN.
        """
        loop = as_loop(loop)
        nu = check_rate_bound(rate_bound)
        base = dict(
            assumptions=_pdl_assumptions(nu),
            covers_switching=math.isinf(nu),
            kappa=self.kappa,
            margin_tol=self.margin_tol,
            rate_bound=nu,
            **self._common(loop),
        )
        return self._certify(ParameterDependentCertificate, loop, base, nu=nu)

    def _prepare(self, scale: float, nu: float) -> None:
        self._nu.value = 0.0 if math.isinf(nu) else nu / scale  # time scaling t' = s t
        self._free.value = 0.0 if math.isinf(nu) else 1.0

    def _extract(self, loop: SwitchedLoop, nu: float) -> tuple[dict, float, str]:
        P0 = self.kappa * _sym(np.asarray(self._P0.value))
        P1 = self.kappa * _sym(np.asarray(self._P1.value))
        if math.isinf(nu):
            P1 = np.zeros((2, 2))  # the equality constraint, enforced exactly
        margin, detail = verify_parameter_dependent(loop.A1, loop.A2, P0, P1, nu)
        return {"P0": P0, "P1": P1}, margin, detail

    def _infeasible_reason(self, tmin: float, nu: float) -> str:
        return (
            f"tmin = {tmin:.6g} >= 0: no P0 + p P1 with I <= P(v) <= {self.kappa:g} I "
            f"satisfies the vertex and multi-convexity conditions for nu = {nu:g}"
        )

    def _certified_reason(self, tmin: float, detail: str, nu: float) -> str:
        if math.isinf(nu):
            what = "arbitrary switching"
        elif nu == 0.0:
            what = "a frozen parameter only (nu = 0), not switching"
        else:
            what = f"|dp/dt| <= {nu:g} 1/s only, not switching"
        return f"P0 + p P1 found, tmin = {tmin:.6g} < 0 (covers {what}); {detail}"


_PWQ_ASSUMPTIONS = (
    "the state-dependent law of eq. (14): mode 1 on qdot0*qdot > 0, mode 2 on qdot0*qdot <= 0 "
    "(stated for qdot0 > 0; for qdot0 < 0 use V(-x))",
    "V(x) = xᵀ P_i x on the half-plane of mode i, continuous across qdot = 0 "
    "(P1[0,0] = P2[0,0]; Johansson–Rantzer)",
    "trajectories cross qdot = 0 transversally away from the origin (both modes give "
    "qddot = -(K_i - mgl) q / I of the same sign there), so V decreases across the switch",
    "not valid for switching by any other law (noise on qdot, arbitrary switching)",
)


class PiecewiseQuadraticLMI(_LMIProblem):
    """Piecewise-quadratic Lyapunov function LMI for the state-dependent law (14), built once.

    ``min tau s.t. I <= P_i <= kappa I, A_iᵀP_i + P_iA_i <= tau I, P1[0,0] = P2[0,0]``.

    Notes
    -----
    Johansson and Rantzer (IEEE TAC 43(4), 1998) relax "negative on the cell" with S-procedure
    terms. Here each cell is a half-plane, and a quadratic form takes equal values at ``x`` and
    ``-x``, so negativity on a half-plane is negative definiteness and the S-procedure terms add
    nothing. For Hurwitz modes the LMI is always feasible (scale the Lyapunov matrix of mode 2 so
    that its (0, 0) entries match those of mode 1), which agrees with the exact return map of
    :func:`stability.state_dependent_exact`.
    """

    name = "piecewise_quadratic"

    def _build(self) -> cp.Problem:
        I2 = np.eye(2)
        self._Pi = [cp.Variable((2, 2), symmetric=True, name=f"P{i}") for i in (1, 2)]
        cons = [self._Pi[0][0, 0] == self._Pi[1][0, 0]]
        for A, P in zip((self._A1, self._A2), self._Pi, strict=True):
            S = cp.Variable((2, 2), symmetric=True)
            cons += [P >> I2 / self.kappa, P << I2, S == A.T @ P + P @ A, S << self._tau * I2]
        return cp.Problem(cp.Minimize(self._tau), cons)

    def solve(self, loop: SwitchedLoop | GainsLike) -> PiecewiseQuadraticCertificate:
        """Solve for one loop (see :meth:`QuadraticStabilityLMI.solve` for the statuses)."""
        loop = as_loop(loop)
        base = dict(
            assumptions=_PWQ_ASSUMPTIONS,
            covers_switching=False,
            kappa=self.kappa,
            margin_tol=self.margin_tol,
            **self._common(loop),
        )
        return self._certify(PiecewiseQuadraticCertificate, loop, base)

    def _extract(self, loop: SwitchedLoop) -> tuple[dict, float, str]:
        P1, P2 = (self.kappa * _sym(np.asarray(P.value)) for P in self._Pi)
        # Continuity is an equality the solver meets to ~1e-9; project onto it exactly, then
        # check the strict inequalities with a margin that absorbs the projection.
        p00 = 0.5 * (P1[0, 0] + P2[0, 0])
        P1[0, 0] = P2[0, 0] = p00
        margin, detail = verify_piecewise(loop.A1, loop.A2, P1, P2)
        return {"P1": P1, "P2": P2}, margin, detail

    def _infeasible_reason(self, tmin: float) -> str:
        return f"tmin = {tmin:.6g} >= 0: no continuous piecewise-quadratic V found"

    def _certified_reason(self, tmin: float, detail: str) -> str:
        return (
            f"continuous piecewise-quadratic V found, tmin = {tmin:.6g} < 0 "
            f"(state-dependent law only); {detail}"
        )
