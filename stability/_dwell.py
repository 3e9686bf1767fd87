"""Dwell-time certificate of the switched loop (15): multiple Lyapunov functions.

Geromel & Colaneri (2006, "Stability and stabilization of continuous-time switched linear
systems", SIAM J. Control Optim. 45(5), Theorem 1): if there are ``P1, P2 > 0`` with

    A_iᵀP_i + P_i A_i < 0                          (i = 1, 2)
    e^{A_i T}ᵀ P_j e^{A_i T} - P_i < 0              (i != j)

then the loop is globally exponentially stable for every switching signal whose switches are at
least ``T`` apart: along a mode ``V_i = xᵀP_i x`` decreases, and one that lasted ``T`` or longer
leaves the next mode's ``V_j`` below where ``V_i`` started. The conditions hold for every
``T' >= T`` once they hold for ``T`` (``e^{A_i s}ᵀ P_i e^{A_i s} <= P_i``), so the smallest
certified dwell is found by bisection on ``T``.

The LMI (cvxpy, Clarabel) uses ``scipy.linalg.expm``; the numpy check recomputes the
exponentials in closed form (Cayley–Hamilton for 2x2) and the eigenvalues of every condition
at the solution. A common quadratic Lyapunov function ``P1 = P2 = P`` satisfies the conditions
for every ``T > 0``: where one exists the certified dwell is the smallest one tried.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import cvxpy as cp
import numpy as np
import scipy.linalg

from stability._core import Certificate, GainsLike, Status, SwitchedLoop, as_loop
from stability._lmi import DEFAULT_KAPPA, DEFAULT_MARGIN_TOL, QuadraticStabilityLMI

__all__ = [
    "DwellTimeCertificate",
    "DwellTimeLMI",
    "FamilyCertificate",
    "certify_gain_family",
    "dwell_time_certificate",
    "verify_common",
    "verify_dwell",
]

#: smallest dwell tried [s]: one sample of a 1 kHz loop; below it the jump conditions differ
#: from the Lyapunov ones by O(T) and drown in the verification margin
T_MIN = 1e-3
#: largest dwell tried [s]: beyond it the certificate says "not certified"
T_MAX = 100.0
#: relative width of the final bisection bracket
T_RTOL = 1e-3

_ASSUMPTIONS = (
    "switching between A1 and A2 (eq. 15) by any signal whose consecutive switches are at "
    "least the certified dwell apart (not the state-dependent law alone, and not faster "
    "switching)",
    "V_i = xᵀP_i x in mode i, P_i > 0 (multiple Lyapunov functions, Geromel–Colaneri 2006)",
)


def _expm2(A: np.ndarray, T: float) -> np.ndarray:
    """``expm(A T)`` of a 2x2 matrix in closed form (independent of scipy's Padé)."""
    s = 0.5 * (A[0, 0] + A[1, 1])
    N = A - s * np.eye(2)
    d = s * s - (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0])
    if d > 0:
        r = math.sqrt(d)
        c, sh = math.cosh(r * T), math.sinh(r * T) / r
    elif d < 0:
        b = math.sqrt(-d)
        c, sh = math.cos(b * T), math.sin(b * T) / b
    else:
        c, sh = 1.0, T
    return math.exp(s * T) * (c * np.eye(2) + sh * N)


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


def verify_dwell(
    A1: np.ndarray, A2: np.ndarray, P1: np.ndarray, P2: np.ndarray, T: float
) -> tuple[float, str]:
    """Check the Geromel–Colaneri conditions at dwell ``T`` in numpy.

    Returns
    -------
    margin : float
        The smallest of ``lambda_min(P_i)/||P_i||``, ``-lambda_max(A_iᵀP_i + P_iA_i) /
        (2 ||A_i|| ||P_i||)`` and ``-lambda_max(E_iᵀP_jE_i - P_i) / (||E_i||² ||P_j|| +
        ||P_i||)`` with ``E_i = e^{A_i T}``: dimensionless, at most 1, positive iff every
        condition holds.
    detail : str
        The individual terms.
    """
    P = {1: _sym(np.asarray(P1, float)), 2: _sym(np.asarray(P2, float))}
    A = {1: np.asarray(A1, float), 2: np.asarray(A2, float)}
    if not all(np.all(np.isfinite(p)) for p in P.values()):
        return -math.inf, "P is not finite"
    terms: dict[str, float] = {}
    for i, j in ((1, 2), (2, 1)):
        Pi, Ai = P[i], A[i]
        ev = np.linalg.eigvalsh(Pi)
        nP = max(abs(ev[-1]), abs(ev[0]), np.finfo(float).tiny)
        terms[f"P{i} > 0"] = float(ev[0] / nP)
        L = _sym(Ai.T @ Pi + Pi @ Ai)
        terms[f"A{i}ᵀP{i} + P{i}A{i} < 0"] = float(
            -np.linalg.eigvalsh(L)[-1] / (2.0 * np.linalg.norm(Ai, 2) * nP)
        )
        E = _expm2(Ai, T)
        J = _sym(E.T @ P[j] @ E - Pi)
        scale = np.linalg.norm(E, 2) ** 2 * np.linalg.norm(P[j], 2) + nP
        terms[f"E{i}ᵀP{j}E{i} - P{i} < 0"] = float(-np.linalg.eigvalsh(J)[-1] / scale)
    return min(terms.values()), ", ".join(f"{k}: {v:.3g}" for k, v in terms.items())


@dataclass(frozen=True, kw_only=True, eq=False)
class DwellTimeCertificate(Certificate):
    """Stability under switching with a minimum dwell time (Geromel–Colaneri).

    Attributes
    ----------
    dwell : float
        Certified dwell ``T`` [s]: stable for every switching with switches ``>= dwell`` apart
        (``inf`` if none up to ``t_max`` is certified).
    t_refuted : float
        The largest dwell tried that the LMI did not certify [s] (0 if the smallest dwell tried
        is certified): the bound is not claimed below it. Not a proof of instability there.
    t_min, t_max : float
        The range searched [s].
    kappa, margin_tol : float
        Bound on cond(P_i) and the margin the numpy check required.

    ``matrices`` holds ``P1`` and ``P2`` at the certified dwell.
    """

    kind: ClassVar[str] = "dwell_time"
    dwell: float
    t_refuted: float
    t_min: float
    t_max: float
    kappa: float
    margin_tol: float


class DwellTimeLMI:
    """The Geromel–Colaneri LMI, built once (DPP) and solved for many dwells and loops.

    ``min tau  s.t.  I/kappa <= P_i <= I,  (A_iᵀP_i + P_iA_i)/||A_i|| <= tau I,
    E_iᵀP_jE_i - P_i <= tau I``; the dwell ``T`` is certified iff ``tau < 0`` and
    :func:`verify_dwell` gives a margin above ``margin_tol``.

    Parameters
    ----------
    kappa : float
        Bound on cond(P_i).
    margin_tol : float
        Margin the numpy check requires.
    solver : str
        cvxpy solver.

    Examples
    --------
    >>> from stability import SwitchedLoop
    >>> cert = DwellTimeLMI().certify(SwitchedLoop.from_gains(108.76, 9.902, 58.118, 5.865))
    >>> cert.certified, 0.01 < cert.dwell < 10.0
    (True, True)
    """

    def __init__(
        self,
        *,
        kappa: float = DEFAULT_KAPPA,
        margin_tol: float = DEFAULT_MARGIN_TOL,
        solver: str = "CLARABEL",
    ) -> None:
        for name, v in (("kappa", kappa), ("margin_tol", margin_tol)):
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if kappa <= 1:
            raise ValueError(f"kappa must be > 1, got {kappa!r}")
        self.kappa, self.margin_tol, self.solver = float(kappa), float(margin_tol), solver
        basis = [
            np.array([[1.0, 0.0], [0.0, 0.0]]),
            np.array([[0.0, 1.0], [1.0, 0.0]]),
            np.array([[0.0, 0.0], [0.0, 1.0]]),
        ]
        self._p = {i: cp.Variable(3, name=f"p{i}") for i in (1, 2)}
        P = {i: sum(self._p[i][k] * basis[k] for k in range(3)) for i in (1, 2)}
        self._An = {i: cp.Parameter((2, 2), name=f"A{i}n") for i in (1, 2)}
        # E_iᵀ B_k E_i: the jump term E_iᵀP_jE_i is then parameter x variable (DPP)
        self._C = {
            i: [cp.Parameter((2, 2), symmetric=True, name=f"C{i}{k}") for k in range(3)]
            for i in (1, 2)
        }
        self._tau = cp.Variable(name="tau")
        I2 = np.eye(2)
        cons = []
        for i, j in ((1, 2), (2, 1)):
            cons += [
                P[i] >> I2 / self.kappa,
                P[i] << I2,
                self._An[i].T @ P[i] + P[i] @ self._An[i] << self._tau * I2,
                sum(self._p[j][k] * self._C[i][k] for k in range(3)) - P[i] << self._tau * I2,
            ]
        self._basis = basis
        self._problem = cp.Problem(cp.Minimize(self._tau), cons)

    def _solve_at(self, loop: SwitchedLoop, T: float) -> tuple[bool, float, dict, str, str]:
        """``(certified, margin, matrices, detail, raw status)`` at dwell ``T``."""
        for i, A in ((1, loop.A1), (2, loop.A2)):
            self._An[i].value = A / np.linalg.norm(A, 2)
            E = scipy.linalg.expm(A * T)
            for k in range(3):
                self._C[i][k].value = _sym(E.T @ self._basis[k] @ E)
        try:
            # a fresh solver per solve: a reused one keeps the previous data's equilibration,
            # and the answer would depend on the dwells and loops solved before
            self._problem.solve(solver=self.solver, warm_start=False)
        except cp.error.SolverError as exc:
            return False, math.nan, {}, f"solver error: {exc}", "solver_error"
        raw = str(self._problem.status)
        if raw != cp.OPTIMAL:
            return False, math.nan, {}, f"cvxpy status {raw!r}", raw
        mats = {
            f"P{i}": self.kappa * sum(float(self._p[i].value[k]) * self._basis[k] for k in range(3))
            for i in (1, 2)
        }
        margin, detail = verify_dwell(loop.A1, loop.A2, mats["P1"], mats["P2"], T)
        ok = float(self._tau.value) < 0 and margin > self.margin_tol
        return ok, margin, mats, detail, raw

    def check(self, loop: SwitchedLoop | GainsLike, T: float) -> bool:
        """Whether dwell ``T`` [s] is certified (LMI feasible and verified)."""
        T = float(T)
        if not (math.isfinite(T) and T > 0):
            raise ValueError(f"T must be a finite dwell > 0 s, got {T!r}")
        loop = as_loop(loop)
        if loop.not_stabilizing_reason():
            return False
        return self._solve_at(loop, T)[0]

    def certify(
        self,
        loop: SwitchedLoop | GainsLike,
        *,
        t_min: float = T_MIN,
        t_max: float = T_MAX,
        rtol: float = T_RTOL,
    ) -> DwellTimeCertificate:
        """The smallest certified dwell in ``[t_min, t_max]``, by doubling and bisection.

        Parameters
        ----------
        loop : SwitchedLoop or SwitchedGains
            The two modes.
        t_min, t_max : float
            Range searched [s], ``0 < t_min < t_max``.
        rtol : float
            Relative width of the final bracket ``[t_refuted, dwell]``.

        Returns
        -------
        DwellTimeCertificate
            ``certified`` with ``dwell`` the upper end of the final bracket, or ``not
            certified`` (``dwell = inf``) if ``t_max`` is not certified.
        """
        loop = as_loop(loop)
        if not (0 < t_min < t_max and math.isfinite(t_max)):
            raise ValueError(
                f"need 0 < t_min < t_max < inf, got t_min = {t_min!r}, t_max = {t_max!r}"
            )
        if not 0 < rtol < 1:
            raise ValueError(f"rtol must be in (0, 1), got {rtol!r}")
        base: dict[str, Any] = dict(
            assumptions=_ASSUMPTIONS,
            covers_switching=False,
            solver=self.solver,
            A1=loop.A1,
            A2=loop.A2,
            t_min=float(t_min),
            t_max=float(t_max),
            kappa=self.kappa,
            margin_tol=self.margin_tol,
        )
        bad = loop.not_stabilizing_reason()
        if bad:
            return DwellTimeCertificate(
                certified=False,
                status=Status.NOT_STABILIZING,
                reason=bad,
                margin=math.nan,
                matrices={},
                verified=False,
                solver_status="not solved",
                dwell=math.inf,
                t_refuted=math.nan,
                **base,
            )
        lo, hi = 0.0, float(t_min)
        best = self._solve_at(loop, hi)
        while not best[0]:
            if best[4] not in (cp.OPTIMAL, cp.INFEASIBLE, cp.UNBOUNDED) and hi >= t_max:
                return DwellTimeCertificate(
                    certified=False,
                    status=Status.SOLVER_FAILED,
                    reason=best[3],
                    margin=math.nan,
                    matrices={},
                    verified=False,
                    solver_status=best[4],
                    dwell=math.inf,
                    t_refuted=lo,
                    **base,
                )
            if hi >= t_max:
                return DwellTimeCertificate(
                    certified=False,
                    status=Status.NOT_CERTIFIED,
                    reason=f"no P1, P2 with cond <= {self.kappa:g} certify a dwell up to "
                    f"{t_max:g} s (last check: {best[3]})",
                    margin=best[1],
                    matrices={},
                    verified=False,
                    solver_status=best[4],
                    dwell=math.inf,
                    t_refuted=hi,
                    **base,
                )
            lo, hi = hi, min(2.0 * hi, t_max)
            best = self._solve_at(loop, hi)
        while lo > 0 and hi - lo > rtol * hi:
            mid = 0.5 * (lo + hi)
            got = self._solve_at(loop, mid)
            if got[0]:
                hi, best = mid, got
            else:
                lo = mid
        _, margin, mats, detail, raw = best
        below = (
            f"not certified at {lo:.6g} s"
            if lo > 0
            else "the smallest dwell tried (at T = 0 the conditions ask for P1 = P2, a common "
            "quadratic Lyapunov function; see the quadratic certificate)"
        )
        reason = (
            f"P1, P2 certify every switching with dwell >= {hi:.6g} s; {below}; "
            f"numpy check: {detail}"
        )
        return DwellTimeCertificate(
            certified=True,
            status=Status.CERTIFIED,
            reason=reason,
            margin=margin,
            matrices=mats,
            verified=True,
            solver_status=raw,
            dwell=hi,
            t_refuted=lo,
            **base,
        )


_DEFAULT: DwellTimeLMI | None = None


def dwell_time_certificate(
    gains: SwitchedLoop | GainsLike | Any, *, model: Any = None, **kwargs: Any
) -> DwellTimeCertificate:
    """:meth:`DwellTimeLMI.certify` with a shared default LMI.

    ``gains`` is a :class:`SwitchedLoop` or an object with ``K1, D1, K2, D2``; ``model`` the
    plant for gains (Table I by default).
    """
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = DwellTimeLMI()
    if not isinstance(gains, SwitchedLoop):
        gains = SwitchedLoop.of(gains, model=model)
    return _DEFAULT.certify(gains, **kwargs)


# -- families of gain sets (gain schedules) -------------------------------------------------------
def _box_vertices(box: dict[str, tuple[float, float]], model: Any) -> list[np.ndarray]:
    """The closed-loop matrices at the corners of a gain box: ``A_i`` is affine in ``(K_i,
    D_i)``, so the 4 corners of each phase span every mode matrix of the box."""
    from stability._core import mode_matrices

    out = []
    for K1 in box["K1"]:
        for D1 in box["D1"]:
            out.append(mode_matrices(model, K1, D1, K1, D1)[0])
    for K2 in box["K2"]:
        for D2 in box["D2"]:
            out.append(mode_matrices(model, K2, D2, K2, D2)[1])
    return out


def verify_common(mats: list[np.ndarray], P: np.ndarray) -> tuple[float, str]:
    """``min(lambda_min(P)/||P||, -lambda_max(AᵀP + PA)/(2||A|| ||P||))`` over ``mats``."""
    P = _sym(np.asarray(P, float))
    if not np.all(np.isfinite(P)):
        return -math.inf, "P is not finite"
    ev = np.linalg.eigvalsh(P)
    nP = max(abs(ev[-1]), abs(ev[0]), np.finfo(float).tiny)
    pos = float(ev[0] / nP)
    neg = [
        float(-np.linalg.eigvalsh(_sym(A.T @ P + P @ A))[-1] / (2 * np.linalg.norm(A, 2) * nP))
        for A in mats
    ]
    return min(pos, *neg), f"P > 0: {pos:.3g}, worst vertex AᵀP + PA < 0: {min(neg):.3g}"


@dataclass(frozen=True)
class FamilyCertificate:
    """Certificates of a family of gain sets (a gain schedule) and of the box that holds them.

    Attributes
    ----------
    gain_sets : tuple of (K1, D1, K2, D2)
        The members certified one by one.
    quadratic : tuple of bool
        Per member: a common quadratic Lyapunov function of its two modes (arbitrary switching).
    dwell : tuple of float
        Per member: the certified dwell time [s] (``inf`` if none).
    max_dwell : float
        The largest member dwell [s]: a rule with at least this dwell is certified for every
        member (each held fixed) -- ``inf`` if some member has none.
    box : dict of str to (float, float)
        ``[min, max]`` of each gain over the family.
    box_certified : bool
        One ``P`` makes every mode matrix of the box decrease ``xᵀPx`` (checked at its corners,
        verified in numpy): stability under arbitrary switching among all gains in the box,
        including a schedule that changes during the motion.
    box_margin : float
        The numpy margin of that check (NaN if the LMI did not return a ``P``).
    box_reason : str
    P_box : numpy.ndarray or None
    """

    gain_sets: tuple[tuple[float, float, float, float], ...]
    quadratic: tuple[bool, ...]
    dwell: tuple[float, ...]
    max_dwell: float
    box: dict[str, tuple[float, float]]
    box_certified: bool
    box_margin: float
    box_reason: str
    P_box: np.ndarray | None = None


def certify_gain_family(
    gain_sets: Any,
    *,
    box: dict[str, tuple[float, float]] | None = None,
    model: Any = None,
    kappa: float = DEFAULT_KAPPA,
    margin_tol: float = DEFAULT_MARGIN_TOL,
) -> FamilyCertificate:
    """Certify every gain set of a family and the bounding box of the family.

    Parameters
    ----------
    gain_sets : sequence
        Gain sets with ``K1, D1, K2, D2`` attributes (e.g. ``GainSchedule.sample()``).
    box : dict, optional
        ``{"K1": (lo, hi), ...}``; the bounding box of ``gain_sets`` by default (pass the
        schedule's :meth:`~fitting.GainSchedule.bounding_box` to cover its whole range).
    model : PendulumModel, optional
        Plant (Table I by default).
    """
    from ocp.model import PendulumModel

    model = PendulumModel() if model is None else model
    sets = [tuple(float(getattr(g, n)) for n in ("K1", "D1", "K2", "D2")) for g in gain_sets]
    if not sets:
        raise ValueError("gain_sets must not be empty")
    if box is None:
        arr = np.array(sets)
        box = {
            n: (float(arr[:, i].min()), float(arr[:, i].max()))
            for i, n in enumerate(("K1", "D1", "K2", "D2"))
        }
    quad_lmi = QuadraticStabilityLMI(kappa=kappa, margin_tol=margin_tol)
    dwell_lmi = DwellTimeLMI(kappa=kappa, margin_tol=margin_tol)
    quad, dwell = [], []
    for g in sets:
        loop = SwitchedLoop.from_gains(*g, model=model)
        quad.append(bool(quad_lmi.solve(loop).certified))
        dwell.append(dwell_lmi.certify(loop).dwell)
    # one P for every corner matrix of the box
    verts = _box_vertices(box, model)
    if any(not (np.trace(A) < 0 and np.linalg.det(A) > 0) for A in verts):
        ok, margin, reason, P = False, math.nan, "a corner of the box is not Hurwitz", None
    else:
        Pv = cp.Variable((2, 2), symmetric=True)
        tau = cp.Variable()
        cons = [Pv >> np.eye(2) / kappa, Pv << np.eye(2)]
        cons += [(A.T @ Pv + Pv @ A) / np.linalg.norm(A, 2) << tau * np.eye(2) for A in verts]
        prob = cp.Problem(cp.Minimize(tau), cons)
        try:
            prob.solve(solver="CLARABEL")
            raw = str(prob.status)
        except cp.error.SolverError as exc:
            raw = f"solver error: {exc}"
        if raw != cp.OPTIMAL:
            ok, margin, reason, P = False, math.nan, f"cvxpy status {raw!r}", None
        else:
            P = kappa * _sym(np.asarray(Pv.value))
            margin, detail = verify_common(verts, P)
            ok = float(tau.value) < 0 and margin > margin_tol
            reason = (
                f"one P for the {len(verts)} corner modes of the box: "
                f"{'certified' if ok else 'not certified'} (tmin = "
                f"{float(tau.value) * kappa:.4g}; numpy check: {detail})"
            )
    return FamilyCertificate(
        gain_sets=tuple(sets),
        quadratic=tuple(quad),
        dwell=tuple(dwell),
        max_dwell=max(dwell),
        box=dict(box),
        box_certified=bool(ok),
        box_margin=float(margin),
        box_reason=reason,
        P_box=P,
    )
