"""Quality gates of a direct-collocation solution and the verdict they give.

The re-integration, cost and Hamiltonian gates are computed here from the solution alone; the
mesh-refinement gate needs the NLP of a refined mesh and is run by the solver.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from ocp._interpolants import PiecewisePolynomial
from ocp._settings import GateTolerances
from ocp._transcription import Transcription
from ocp.result import Gate, J2Problem, SolveStatus

__all__ = ["CONVERGED", "NEWTON_STATUS", "first_crossing", "local_gates", "verdict"]

#: ``solver_status`` of a point found by the Newton fast path (not an IPOPT status)
NEWTON_STATUS = "Newton_Converged"
#: the solver statuses that mean converged
CONVERGED = frozenset({"Solve_Succeeded", NEWTON_STATUS})


def local_gates(
    tr: Transcription,
    problem: J2Problem,
    sol: PiecewisePolynomial,
    X,
    xc,
    u_col,
    lam_c,
    run_c,
    J,
    J_int,
    tol: GateTolerances,
) -> tuple[list[Gate], np.ndarray | None]:
    """Re-integration, cost and Hamiltonian gates; also each interval's error indicator.

    Parameters
    ----------
    tr, problem, sol
        The transcription, the problem and the solution's interpolant.
    X, xc, u_col, lam_c : numpy.ndarray
        States at the nodes and at the collocation points, torque and costates there.
    run_c : numpy.ndarray
        Running cost at the collocation points.
    J : float
        The NLP's cost; ``J_int`` its integral part per interval.
    tol : GateTolerances
        Thresholds.

    Returns
    -------
    gates : list of Gate
    defect : numpy.ndarray or None
        Per interval, the state defect and the cost discrepancy in units of their tolerances
        (None if the re-integration failed).
    """
    m = tr.model
    delta = problem.delta
    nonlinear = tr.nonlinear
    mgl, I = m.mgl, m.I
    # The open-loop pendulum is unstable (eigenvalue omega), so one re-integration over the
    # horizon would amplify any control error by exp(omega T) ~ 1e9. Instead every interval
    # is re-integrated from its own collocation start state, all intervals at once as one
    # ODE in the local time s in [0, 1] (the controls are smooth polynomials there): this
    # measures the local defect of the transcription, and the cost along it, without that
    # amplification. The linear plant has its exact solution in closed form (polynomial
    # control); the nonlinear one is integrated by solve_ivp.
    starts = X[tr.start_idx]
    s_eval = tr.tab.tau[1:]
    if s_eval[-1] < 1.0:
        s_eval = np.r_[s_eval, 1.0]
    if nonlinear:
        out = _reintegrate_ivp(tr, problem, sol, starts, s_eval)
        if isinstance(out, str):
            return [Gate("reintegration", math.inf, tol.reintegration, out)], None
        yq, yqd, J_k = out
        how = "solve_ivp"
    else:
        yq, yqd, J_k = reintegrate_linear(tr, problem, sol, starts, s_eval)
        how = "exact solution"
    # reference values: collocation points, then the interval ends
    ref_q = X[tr.col_idx, 0]  # (N, d)
    ref_qd = X[tr.col_idx, 1]
    ends = np.r_[tr.start_idx[1:], tr.n_nodes - 1]
    if tr.method.scheme == "legendre":
        ref_q = np.c_[ref_q, X[ends, 0]]
        ref_qd = np.c_[ref_qd, X[ends, 1]]
    scale_x = np.max(np.abs(X), axis=0)
    err_k = np.maximum(
        np.max(np.abs(yq - ref_q), axis=1) / scale_x[0],
        np.max(np.abs(yqd - ref_qd), axis=1) / scale_x[1],
    )
    err = float(err_k.max())
    xT = X[-1]
    J_ivp = float(J_k.sum()) + float(xT @ m.lqr(delta).P @ xT)
    # where the error is: state defect and cost discrepancy of each interval
    defect = err_k / tol.reintegration + np.abs(J_k - J_int) / (J * tol.cost)
    gates = [
        Gate(
            "reintegration",
            float(err),
            tol.reintegration,
            f"max local defect: {how} of each interval from its start node",
        ),
        Gate(
            "cost",
            abs(J_ivp - J) / J,
            tol.cost,
            "J along the re-integrated intervals vs the NLP quadrature",
        ),
    ]
    # Hamiltonian H = L + λᵀ f at the collocation points (eq. 9)
    grav = np.sin(xc[:, 0]) if nonlinear else xc[:, 0]
    f2 = (mgl * grav - u_col) / I
    H = run_c + lam_c[:, 0] * xc[:, 1] + lam_c[:, 1] * f2
    scale_H = np.max(np.abs(run_c))
    gates.append(
        Gate(
            "hamiltonian",
            float(np.max(np.abs(H)) / scale_H),
            tol.hamiltonian,
            "max |H| / max L, costates from the collocation multipliers",
        )
    )
    return gates, defect


def _reintegrate_ivp(tr, problem, sol, starts, s_eval):
    """Every interval from its start state by DOP853 in the local time: states at ``s_eval``
    ``(N, len(s_eval))`` each and the cost per interval, or solve_ivp's message on failure."""
    m, N, d = tr.model, tr.N, tr.d
    gamma, delta = problem.gamma, problem.delta
    mgl, I, mg, l = m.mgl, m.I, m.mg, m.l
    h = np.diff(sol.edges)
    ucoef = sol.ucoef  # (N, d) highest power first

    def rhs(s, y):
        q, qd = y[:N], y[N : 2 * N]
        u = ucoef[:, 0].copy()
        for c in range(1, d):
            u = u * s + ucoef[:, c]
        grav = np.sin(q) if tr.nonlinear else q
        v = u / mg
        return np.concatenate(
            [
                h * qd,
                h * (mgl * grav - u) / I,
                h * (v * v + delta * (l * q) ** 2 + gamma * (qd * v) ** 2),
            ]
        )

    y0 = np.concatenate([starts[:, 0], starts[:, 1], np.zeros(N)])
    ivp = solve_ivp(rhs, (0.0, 1.0), y0, method="DOP853", rtol=1e-12, atol=1e-14, t_eval=s_eval)
    if not ivp.success:
        return str(ivp.message)
    return ivp.y[:N], ivp.y[N : 2 * N], ivp.y[2 * N :, -1]


@functools.cache
def _gauss01(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


#: 1/k! for the phi-functions
_INV_FACT = np.array([1.0 / math.factorial(k) for k in range(64)])
#: Taylor terms of phi_kmax where |z| <= 2: the truncation 2^25 (kmax + 25)! < 1e-25
_PHI_TERMS = 25


def _phi(z: np.ndarray, kmax: int) -> np.ndarray:
    """``φ_k(z) = Σ_n z^n / (n + k)!`` for ``k = 0..kmax``: shape ``(kmax + 1, *z.shape)``.

    Where ``|z| <= 2``: ``φ_kmax`` by its Taylor series, then ``φ_k = z φ_{k+1} + 1/k!``
    downwards (stable there). Elsewhere ``φ_{k+1} = (φ_k - 1/k!) / z`` upwards from
    ``φ_0 = exp(z)`` (stable for ``|z| > 1``).
    """
    out = np.empty((kmax + 1, *z.shape))
    az = np.abs(z)
    small = az <= 2.0
    zs = np.where(small, z, 0.0)
    # as few terms as the largest |z| of the series needs for the truncation error of |z| = 2
    # with _PHI_TERMS terms (on the collocation mesh |z| = ω h is ~0.5, and half the terms do)
    zmax = float(np.max(az, where=small, initial=0.0))
    bound = 2.0**_PHI_TERMS * _INV_FACT[kmax + _PHI_TERMS]
    terms = next(
        (n for n in range(_PHI_TERMS) if zmax**n * _INV_FACT[kmax + n] <= bound), _PHI_TERMS
    )
    acc = np.full(z.shape, _INV_FACT[kmax + terms])
    for n in range(terms - 1, -1, -1):  # Horner
        acc = acc * zs + _INV_FACT[n + kmax]
    out[kmax] = acc
    for k in range(kmax - 1, -1, -1):
        out[k] = zs * out[k + 1] + _INV_FACT[k]
    if not small.all():
        zb = z[~small]
        rec = np.exp(zb)
        out[0][~small] = rec
        for k in range(kmax):
            rec = (rec - _INV_FACT[k]) / zb
            out[k + 1][~small] = rec
    return out


def reintegrate_linear(
    tr: Transcription,
    problem: J2Problem,
    sol: PiecewisePolynomial,
    starts: np.ndarray,
    s_eval: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact solution of the linear plant on every interval from its start state, under the
    interval's control polynomial, and the running cost along it.

    In the eigenbasis ``w± = (ω q ± qdot) / (2ω)`` of ``A = [[0, 1], [ω², 0]]``
    (``ω² = m g l / I``), with ``μ± = ±ω h`` and ``u(s) = Σ_j a_j s^j`` in the local time
    ``s ∈ [0, 1]``: ``w±(s) = e^{μ± s} w±(0) ∓ h/(2ωI) Σ_j a_j j! s^{j+1} φ_{j+1}(μ± s)``.
    The cost is integrated by a Gauss-Legendre rule of ``2d + 2`` points per interval: exact
    for the polynomial part of the integrand (degree ``4d - 2``), and the rest is analytic.

    Returns
    -------
    q, qdot : numpy.ndarray
        ``(N, len(s_eval))`` states at the local times ``s_eval``.
    J_k : numpy.ndarray
        ``(N,)`` cost of each interval.
    """
    m, d = tr.model, tr.d
    omega = math.sqrt(m.mgl / m.I)
    h = np.diff(sol.edges)
    a = sol.ucoef[:, ::-1]  # (N, d) lowest power first
    gq, gw = _gauss01(2 * d + 2)
    s = np.r_[s_eval, gq]  # (ns,)
    fact = 1.0 / _INV_FACT[:d]  # j!
    spow = s[None, :] ** (np.arange(d)[:, None] + 1)  # (d, ns): s^{j+1}
    w0p = (omega * starts[:, 0] + starts[:, 1]) / (2 * omega)
    w0m = (omega * starts[:, 0] - starts[:, 1]) / (2 * omega)
    sign = np.array([1.0, -1.0])[:, None, None]
    z = sign * (omega * h[:, None] * s[None, :])  # (2, N, ns): both eigenvalues at once
    phi = _phi(z, d)  # (d+1, 2, N, ns)
    forced = np.einsum("kj,jgks->gks", a, phi[1:] * (fact[:, None] * spow)[:, None, None, :])
    w0 = np.stack([w0p, w0m])[:, :, None]
    w = phi[0] * w0 - sign * (h[:, None] / (2 * omega * m.I)) * forced
    q = w[0] + w[1]
    qd = omega * (w[0] - w[1])
    u = np.einsum("kj,js->ks", a, s[None, :] ** np.arange(d)[:, None])
    ne = s_eval.size
    v = u[:, ne:] / m.mg
    run = v**2 + problem.delta * (m.l * q[:, ne:]) ** 2 + problem.gamma * (qd[:, ne:] * v) ** 2
    return q[:, :ne], qd[:, :ne], h * (run @ gw)


def verdict(raw: str, gates: list[Gate]) -> tuple[SolveStatus, str]:
    """Status and message from the solver's status (IPOPT's, or the Newton fast path's) and
    the gates."""
    if raw not in CONVERGED:
        return SolveStatus.NOT_CONVERGED, f"IPOPT did not converge: {raw}"
    failed = [g for g in gates if not g.passed]
    if failed:
        return SolveStatus.INACCURATE, "quality gate failed: " + "; ".join(
            g.describe() for g in failed
        )
    return SolveStatus.OPTIMAL, "optimal; " + "; ".join(g.describe() for g in gates)


def first_crossing(sol: PiecewisePolynomial, problem: J2Problem, horizon: float) -> float:
    """First zero of ``qdot`` on ``(0, horizon]`` (NaN if none)."""
    t = np.linspace(0, horizon, 5001)[1:]
    qd = sol(t)[0][:, 1] * np.sign(problem.qdot0)
    idx = np.flatnonzero(qd <= 0)
    if not idx.size:
        return math.nan
    i = idx[0]
    if i == 0:
        return float(t[0])
    return float(brentq(lambda s: sol(np.array([s]))[0][0, 1], t[i - 1], t[i]))
