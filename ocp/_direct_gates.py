"""Quality gates of a direct-collocation solution and the verdict they give.

The re-integration, cost and Hamiltonian gates are computed here from the solution alone; the
mesh-refinement gate needs a second solve and is run by the solver.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from ocp._interpolants import PiecewisePolynomial
from ocp._settings import GateTolerances
from ocp._transcription import Transcription
from ocp.result import Gate, J2Problem, SolveStatus

__all__ = ["first_crossing", "local_gates", "verdict"]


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
    gamma, delta = problem.gamma, problem.delta
    nonlinear = tr.nonlinear
    mgl, I, mg, l = m.mgl, m.I, m.mg, m.l
    # The open-loop pendulum is unstable (eigenvalue omega), so one re-integration over the
    # horizon would amplify any control error by exp(omega T) ~ 1e9. Instead every interval
    # is re-integrated from its own collocation start state, all intervals at once as one
    # ODE in the local time s in [0, 1] (the controls are smooth polynomials there): this
    # measures the local defect of the transcription, and the cost along it, without that
    # amplification.
    N, d = tr.N, tr.d
    h = np.diff(sol.edges)
    ucoef = sol.ucoef  # (N, d) highest power first

    def rhs(s, y):
        q, qd = y[:N], y[N : 2 * N]
        u = ucoef[:, 0].copy()
        for c in range(1, d):
            u = u * s + ucoef[:, c]
        grav = np.sin(q) if nonlinear else q
        v = u / mg
        return np.concatenate(
            [
                h * qd,
                h * (mgl * grav - u) / I,
                h * (v * v + delta * (l * q) ** 2 + gamma * (qd * v) ** 2),
            ]
        )

    starts = X[tr.start_idx]
    y0 = np.concatenate([starts[:, 0], starts[:, 1], np.zeros(N)])
    s_eval = tr.tab.tau[1:]
    if s_eval[-1] < 1.0:
        s_eval = np.r_[s_eval, 1.0]
    ivp = solve_ivp(rhs, (0.0, 1.0), y0, method="DOP853", rtol=1e-12, atol=1e-14, t_eval=s_eval)
    if not ivp.success:
        return [Gate("reintegration", math.inf, tol.reintegration, ivp.message)], None
    # reference values: collocation points, then the interval ends
    ref_q = X[tr.col_idx, 0]  # (N, d)
    ref_qd = X[tr.col_idx, 1]
    ends = np.r_[tr.start_idx[1:], tr.n_nodes - 1]
    yq = ivp.y[:N]  # (N, len(s_eval))
    yqd = ivp.y[N : 2 * N]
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
    J_k = ivp.y[2 * N :, -1]
    J_ivp = float(J_k.sum()) + float(xT @ m.lqr(delta).P @ xT)
    # where the error is: state defect and cost discrepancy of each interval
    defect = err_k / tol.reintegration + np.abs(J_k - J_int) / (J * tol.cost)
    gates = [
        Gate(
            "reintegration",
            float(err),
            tol.reintegration,
            "max local defect: solve_ivp of each interval from its start node",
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


def verdict(raw: str, gates: list[Gate]) -> tuple[SolveStatus, str]:
    """Status and message from IPOPT's return status and the gates."""
    if raw != "Solve_Succeeded":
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
