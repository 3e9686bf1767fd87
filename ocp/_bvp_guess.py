"""Meshes and initial guesses of the Pontryagin BVP: the J1 closed loop, or another solution
continued past its horizon by the J1 closed loop."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import scipy.integrate
import scipy.optimize

from ocp._pontryagin import Pontryagin
from ocp.result import OCPResult

__all__ = [
    "crossings",
    "dense_grid",
    "graded_mesh",
    "lqr_guess",
    "merge_meshes",
    "seed_guess",
    "sub_grid",
]


def merge_meshes(T: float, *parts: np.ndarray, min_gap: float) -> np.ndarray:
    """Sorted union of meshes on ``[0, T]`` without nodes closer than ``min_gap * T``.

    A tiny interval next to large ones makes solve_bvp's residual estimate (``∝ defect / h``)
    round-off dominated; it then keeps splitting that interval up to ``max_nodes``.
    """
    t = np.unique(np.clip(np.concatenate([np.ravel(p) for p in parts]), 0.0, T))
    gap = min_gap * T
    keep = [0.0]
    for ti in t[1:]:
        if ti - keep[-1] >= gap:
            keep.append(float(ti))
    if T - keep[-1] < gap:
        keep[-1] = T
    else:
        keep.append(T)
    return np.asarray(keep)


def graded_mesh(T: float, t_cluster, n: int = 400, *, min_gap: float) -> np.ndarray:
    """Mesh graded towards ``t = 0`` (the transient decays like ``exp(−ωt)``) plus a cluster of
    nodes, 2 ms apart, within 0.15 s of the expected zeros of ``qdot`` (where ``u*`` peaks with
    a width of ~ ``1/(sqrt(γ) |qddot|)``, 0.02–0.05 s for γ ≤ 700)."""
    alpha = 4.0
    parts = [T * np.expm1(alpha * np.linspace(0.0, 1.0, n)) / math.expm1(alpha)]
    for tc in t_cluster:
        if math.isfinite(tc) and 0.0 < tc < T:
            parts.append(tc + np.linspace(-0.15, 0.15, 151))
    return merge_meshes(T, *parts, min_gap=min_gap)


def crossings(
    t: np.ndarray, v: np.ndarray, fun: Callable[[float], float] | None = None
) -> list[float]:
    """Times where ``v`` changes sign: linear interpolation, or a root of ``fun`` if given."""
    v = np.asarray(v)
    s = np.sign(v)
    idx = np.nonzero(s[:-1] * s[1:] < 0)[0]
    if fun is None:
        return [float(t[i] - v[i] * (t[i + 1] - t[i]) / (v[i + 1] - v[i])) for i in idx]
    return [float(scipy.optimize.brentq(fun, t[i], t[i + 1], xtol=1e-14, rtol=1e-15)) for i in idx]


def sub_grid(mesh: np.ndarray, nodes01: np.ndarray) -> np.ndarray:
    """Points ``mesh[i] + h_i * nodes01`` for every interval, in time order."""
    h = np.diff(mesh)
    return (mesh[:-1, None] + h[:, None] * nodes01[None, :]).ravel()


def dense_grid(mesh: np.ndarray, n: int) -> np.ndarray:
    """Every node plus ``n - 1`` equispaced points inside every interval."""
    return np.append(sub_grid(mesh, np.arange(n) / n), mesh[-1])


def with_costs(plant: Pontryagin, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Fill the cost states of a guess with cumulative integrals of the running cost."""
    f = plant.rhs_phys(y)
    y[4:] = scipy.integrate.cumulative_trapezoid(f[4:], t, axis=1, initial=0.0)
    return y


def lqr_guess(plant: Pontryagin, T: float) -> tuple[np.ndarray, np.ndarray]:
    """The J1 closed loop ``u = Kq + Dqdot`` (clipped by the box, on the problem's dynamics),
    with ``λ = 2 P x``."""
    p, m = plant.problem, plant.model
    gains = m.lqr(p.delta)

    def rhs(_t, x):
        u = gains.K * x[0] + gains.D * x[1]
        if p.box:
            u = min(max(u, m.u_min), m.u_max)
        return m.dynamics(x, u, nonlinear=p.nonlinear)

    gap = plant.method.min_gap
    t0 = graded_mesh(T, [1.0 / m.omega], n=800, min_gap=gap)
    ivp = scipy.integrate.solve_ivp(
        rhs, (0.0, T), [0.0, p.qdot0], t_eval=t0, rtol=1e-10, atol=1e-12, method="LSODA"
    )
    x0 = ivp.y
    t = graded_mesh(T, [*crossings(t0, x0[1])[:2], 1.0 / m.omega], min_gap=gap)
    y = np.zeros((7, t.size))
    y[:2] = [np.interp(t, t0, x0[0]), np.interp(t, t0, x0[1])]
    y[2:4] = 2.0 * plant.P @ y[:2]
    return t, with_costs(plant, t, y)


def seed_guess(plant: Pontryagin, seed: OCPResult, T: float):
    """Guess from another solution (direct or indirect) on a fresh mesh, continued past its
    horizon by the J1 closed loop. Returns ``(t, y, note)``."""
    ts = np.asarray(seed.t, dtype=float)
    xs = np.asarray(seed.x, dtype=float)
    n = ts.size
    if (
        n < 2
        or xs.shape != (n, 2)
        or not np.all(np.isfinite(ts))
        or not np.all(np.isfinite(xs))
        or np.any(np.diff(ts) < 0)
    ):
        raise ValueError(
            "seed must carry a finite trajectory (t increasing, shape (n,), n >= 2; x of shape "
            f"(n, 2)); got status {seed.status.value}, t {ts.shape}, x {xs.shape}"
        )
    ls = np.asarray(seed.costates, dtype=float)
    note = ""
    if ls.shape != (n, 2) or not np.all(np.isfinite(ls)):
        ls = xs @ (2.0 * plant.P)  # λ = 2 P x (P symmetric)
        note = "seed has no usable costates: λ = 2 P x used instead. "
    keep = np.concatenate(([True], np.diff(ts) > 0))
    ts, xs, ls = ts[keep], xs[keep], ls[keep]
    Ts = float(ts[-1])
    t = graded_mesh(T, crossings(ts, xs[:, 1])[:2], min_gap=plant.method.min_gap)
    y = np.zeros((7, t.size))
    inside = t <= Ts
    for i in range(2):
        y[i, inside] = np.interp(t[inside], ts, xs[:, i])
        y[2 + i, inside] = np.interp(t[inside], ts, ls[:, i])
    if not np.all(inside):
        xe = (
            plant.model.lqr(plant.problem.delta)
            .trajectory(t[~inside] - Ts, xs[-1, 1], q0=xs[-1, 0])[0]
            .T
        )
        y[:2, ~inside] = xe
        y[2:4, ~inside] = 2.0 * plant.P @ xe
    return t, with_costs(plant, t, y), note
