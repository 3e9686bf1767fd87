"""Quality gates of an indirect solution and the result they are packaged into."""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.integrate

from ocp._bvp_guess import crossings, dense_grid, sub_grid
from ocp._bvp_solve import ArcSolution
from ocp._interpolants import BVPSolution
from ocp._pontryagin import Pontryagin
from ocp.result import CostTerms, Gate, IndirectWarmStart, OCPResult, SolveStats, SolveStatus

__all__ = ["package"]


def tail_cost(plant: Pontryagin, x_end: np.ndarray) -> tuple[float, float]:
    """Along the J1 closed loop from ``x_end``: ``γ ∫ (qdot u/mg)² dt`` and ``max |u|`` excess
    over the box (0 if inside or no box)."""
    if not np.any(x_end):
        return 0.0, 0.0
    m = plant.model
    gains = m.lqr(plant.problem.delta)
    rate = -max(np.real(np.linalg.eigvals(gains.A_cl)))
    tt = np.linspace(0.0, 40.0 / rate, 4001)  # e^-40: the rest is below round-off
    xs, u = gains.trajectory(tt, x_end[1], q0=x_end[0])
    gap = plant.gamma * scipy.integrate.simpson((xs[:, 1] * u / m.mg) ** 2, x=tt)
    excess = max(np.max(u) - m.u_max, m.u_min - np.min(u), 0.0) if plant.problem.box else 0.0
    return float(gap), float(excess)


def bc_residual(plant: Pontryagin, sol) -> float:
    """Largest scaled boundary residual; for arcs also continuity and switching conditions."""
    if isinstance(sol, ArcSolution):
        raw = sol.raw
        res = sol.arcs.bc(raw.y[:, 0], raw.y[:, -1], raw.p)
    else:
        res = plant.bc(sol.y[:, 0], sol.y[:, -1])
    return float(np.max(np.abs(res)))


def package(plant: Pontryagin, sol, T: float, stats: dict, note: str) -> OCPResult:
    """The result of a converged solve ``sol`` (single domain or arcs), with its gates.

    ``stats`` are the keyword arguments of :class:`SolveStats` (``check_time_s`` is added);
    ``note`` is prepended to the message.
    """
    t_check = time.perf_counter()
    problem, m, method = plant.problem, plant.model, plant.method
    tol = method.tol
    P_cop, P_com = m.lqr_cost_split(problem.delta)
    s = plant.scale[:, None]
    mesh = sol.x
    y = sol.y * s
    arcs = isinstance(sol, ArcSolution)
    interp = BVPSolution(
        spline=sol.raw.sol if arcs else sol.sol,
        scale=plant.scale,
        tau=sol.tau if arcs else None,
        problem=problem,
        horizon=T,
    )
    dense_y = interp.physical

    td = dense_grid(mesh, method.dense_points)
    yd = dense_y(td)
    ud, satd = plant.control(yd[0], yd[1], yd[3])
    Hd, Ld = plant.hamiltonian(yd)

    xg, wg = np.polynomial.legendre.leggauss(method.gauss_points)
    quad_t = sub_grid(mesh, 0.5 * (xg + 1.0))
    quad_w = (0.5 * np.diff(mesh)[:, None] * wg[None, :]).ravel()
    yq = dense_y(quad_t)
    uq, _ = plant.control(yq[0], yq[1], yq[3])

    xT = y[:2, -1]
    terms = CostTerms(
        cop=float(y[4, -1] + xT @ P_cop @ xT),
        com=float(y[5, -1] + xT @ P_com @ xT),
        power=float(y[6, -1]),
    )
    J = terms.total
    Jref = abs(J) if J else 1.0
    u_nodes, _ = plant.control(y[0], y[1], y[3])

    zeros = crossings(td, yd[1], lambda tt: float(dense_y(np.atleast_1d(tt))[1, 0]))
    t_switch = zeros[0] if zeros else math.nan

    # -- gates ---------------------------------------------------------------------------------
    xg5, wg5 = np.polynomial.legendre.leggauss(5)
    tr = sub_grid(mesh, 0.5 * (xg5 + 1.0))
    zr, zpr = sol.sol(tr), sol.sol(tr, 1)
    fr = plant.fun(tr, zr)
    r2 = np.sum(((zpr - fr) / (1.0 + np.abs(fr))) ** 2, axis=0).reshape(-1, 5)
    gates = [
        Gate(
            "residual",
            float(np.max(np.sqrt(r2 @ (0.5 * wg5)))),
            method.residual_factor * tol,
            "RMS relative collocation residual, re-evaluated at Gauss points",
        ),
        Gate(
            "boundary",
            bc_residual(plant, sol),
            tol,
            "x(0) = (0, qdot0), c(0) = 0, λ(T) = 2 P x(T) (and the junctions), scaled",
        ),
    ]
    Lmax = float(np.max(np.abs(Ld)))
    gates.append(
        Gate(
            "hamiltonian",
            float(np.max(np.abs(Hd)) / (Lmax or 1.0)),
            method.hamiltonian_factor * tol,
            "max|H| / max L; H ≡ 0 on the infinite horizon",
        )
    )
    if not problem.nonlinear and not np.any(satd):
        ident = 0.5 * float(y[2:4, 0] @ y[:2, 0])
        gates.append(
            Gate(
                "cost_identity",
                abs(J + terms.power - ident) / Jref,
                method.cost_factor * tol,
                "J + J_pow = λ(0)ᵀ x0 / 2",
            )
        )
    if arcs:
        modes = np.asarray(sol.arcs.modes)[sol.arc_index(td)]
        uf = plant.u_free(yd[1], yd[3])
        viol = np.where(
            modes == 0,
            np.maximum(uf - m.u_max, m.u_min - uf),
            np.where(modes > 0, m.u_max - uf, uf - m.u_min),
        )
        gates.append(
            Gate(
                "arc_structure",
                max(float(np.max(viol)), 0.0) / m.u_max,
                method.cost_factor * tol,
                "violation of eq. (11) by the arc modes / mg d1",
            )
        )
    gap, excess = tail_cost(plant, xT)
    gates.append(
        Gate(
            "horizon",
            gap / Jref if excess == 0.0 else math.inf,
            method.horizon_tol,
            "bound on the J2 cost-to-go neglected by the J1 terminal cost"
            + ("" if excess == 0.0 else f"; the J1 tail leaves the box by {excess:.3g} N·m"),
        )
    )
    failed = [g for g in gates if not g.passed]
    if failed:
        status = SolveStatus.INACCURATE
        message = f"{note}solve_bvp converged but gate(s) failed: " + "; ".join(
            g.describe() for g in failed
        )
    else:
        status = SolveStatus.OPTIMAL
        message = f"{note}solve_bvp converged on {mesh.size} nodes; " + "; ".join(
            g.describe() for g in gates
        )

    stats = dict(stats, check_time_s=time.perf_counter() - t_check)
    return OCPResult(
        problem=problem,
        status=status,
        message=message,
        t=mesh.copy(),
        x=y[:2].T.copy(),
        u=u_nodes,
        costates=y[2:4].T.copy(),
        x_cop=np.asarray(m.x_cop(u_nodes)),
        cost=J,
        cost_terms=terms,
        peak_torque=float(np.max(np.abs(ud))),
        peak_power=float(np.max(np.abs(yd[1] * ud))),
        t_switch=t_switch,
        quad_t=quad_t,
        quad_w=quad_w,
        quad_x=yq[:2].T.copy(),
        quad_u=uq,
        gates=tuple(gates),
        stats=SolveStats(**stats),
        method="indirect",
        interpolant=interp,
        warm=IndirectWarmStart(t=mesh.copy(), y=y.copy()),
    )
