"""The KKT system of the collocation NLP evaluated from its structure, in numpy.

The NLP of :class:`~ocp._transcription.Transcription` has a fixed form: the pendulum dynamics
``qdot' = (m g l grav(q) - m g v) / I`` (``grav = sin`` or the identity) collocated on a mesh
whose interval lengths ``h_k = Δτ_k L(ts)`` are linear in the switching time, and the cost
``s (Σ_q w_q (v² + δ (l q)² + γ (qdot v)²) + x(T)ᵀ P(δ) x(T))`` at quadrature points
``w_q = h_k b_i``. Every derivative of the Lagrangian ``f + λᵀ g`` is then a short closed form
per quadrature point and per collocation point; the mesh's constant basis matrices turn them
into the nonzeros of the KKT matrix by small dense products per interval and one scatter.

CasADi's automatic derivatives of the same NLP are the reference (and the pattern): at build
the evaluator checks that each entry it writes is a structural nonzero of CasADi's KKT matrix,
and the tests compare the values at random points.
"""

from __future__ import annotations

import numpy as np

__all__ = ["StructuredKKT"]


class StructuredKKT:
    """Value, gradient, constraints, Jacobian and Hessian of the Lagrangian of one NLP
    structure, for the variables ``cols`` (the others held fixed).

    Parameters
    ----------
    tr : Transcription
        The NLP (any mesh of its structure: the widths are read from the parameters).
    cols : numpy.ndarray
        The variables (indices into ``z``) that are unknowns of the KKT system, increasing.
    pattern : tuple of numpy.ndarray
        ``(rows, cols)`` of the lower-triangle nonzeros of ``K = [[H, Jᵀ], [J, 0]]`` over
        those unknowns and the multipliers, in the order the values are returned (CSC).

    Raises
    ------
    RuntimeError
        If an entry of the structure is not in ``pattern`` (a bug: the two derivations of
        one NLP disagree).
    """

    def __init__(self, tr, cols: np.ndarray, pattern: tuple[np.ndarray, np.ndarray]):
        m, tab, method = tr.model, tr.tab, tr.method
        N, d, n_nodes = tr.N, tr.d, tr.n_nodes
        nX, nV = tr.nX, tr.nV
        nz = nX + nV + 1
        self.N, self.d, self.nX, self.nV, self.nz = N, d, nX, nV, nz
        self.ng, self.n_col_eq = tr.ng, tr.n_col_eq
        self.nonlinear = tr.nonlinear
        self.mgl_I, self.mg_I, self.l2 = m.mgl / m.I, m.mg / m.I, m.l**2
        self.model = m
        # interval lengths h_k = Δτ_k L_k(ts): L = ts before the switch, T - ts after it
        T = method.horizon
        self.phase_split = method.phase_split
        ph = tr.phase.astype(float)
        if method.phase_split:
            self._L0, self._L1 = ph * T, 1.0 - 2.0 * ph  # L = L0 + L1 ts
        else:
            split = T * method.switch_share
            self._L0, self._L1 = np.where(ph == 0, split, T - split), np.zeros(N)
        # quadrature of the running cost: bases at the points, their products
        gq, gw = tr.quad_tau, tr.quad_wts
        self.nq = nq = gq.size
        self.Sq = tab.state_basis(gq)  # (nq, d+1)
        self.Cq = tab.control_basis(gq)  # (nq, d)
        self.gw = gw
        Sq, Cq = self.Sq, self.Cq
        self._SS = np.einsum("ir,is->irs", Sq, Sq).reshape(nq, -1)
        self._SC = np.einsum("ir,ij->irj", Sq, Cq).reshape(nq, -1)
        self._CC = np.einsum("ij,il->ijl", Cq, Cq).reshape(nq, -1)
        # variable indices: the interval's state nodes, its collocation nodes and controls
        nodes = tr.start_idx[:, None] + np.arange(d + 1)[None, :]  # (N, d+1)
        self._nodes = nodes
        cnode = tr.col_idx  # (N, d)
        self._cnode = cnode.ravel()
        ix0, ix1 = 2 * nodes, 2 * nodes + 1  # z-indices of q and qdot at the interval's nodes
        iv = nX + np.arange(N * d).reshape(N, d)
        its = nz - 1
        self._last = 2 * (n_nodes - 1)
        c = np.arange(N * d)
        gq0, gq1 = 2 * c, 2 * c + 1  # defect rows of qdot... of q and of qdot
        k_of_c = np.repeat(np.arange(N), d)
        self._k_of_c = k_of_c

        # --- the Jacobian of g: constant part and the entries that change ----------------
        # collocation: Σ_r C[r, j] x_{start+r} - h_k f(x_c, v_c)
        kk, jj, rr = np.meshgrid(np.arange(N), np.arange(d), np.arange(d + 1), indexing="ij")
        cc = kk * d + jj
        const_r = [2 * cc, 2 * cc + 1]
        const_c = [ix0[kk, rr], ix1[kk, rr]]
        const_v = [tab.C[rr, jj]] * 2
        if tr.ng > tr.n_col_eq:  # Gauss-Legendre continuity: Σ_r E[r] x_{start+r} - x_end
            k2, r2 = np.meshgrid(np.arange(N), np.arange(d + 1), indexing="ij")
            end = np.r_[tr.start_idx[1:], n_nodes - 1]
            for comp in (0, 1):
                row = tr.n_col_eq + 2 * k2 + comp
                const_r += [row, tr.n_col_eq + 2 * np.arange(N) + comp]
                const_c += [2 * nodes[k2, r2] + comp, 2 * end + comp]
                const_v += [tab.E[r2], -np.ones(N)]
        jr_const = np.concatenate([np.ravel(a) for a in const_r])
        jc_const = np.concatenate([np.ravel(a) for a in const_c])
        jv_const = np.concatenate([np.ravel(a) for a in const_v]).astype(float)
        # variable entries, in the order _jacobian_values writes them
        jr_var = [gq0, gq1, gq1]
        jc_var = [2 * self._cnode + 1, 2 * self._cnode, iv.ravel()]
        if self.phase_split:
            jr_var += [gq0, gq1]
            jc_var += [np.full(N * d, its), np.full(N * d, its)]
        jr_var, jc_var = np.concatenate(jr_var), np.concatenate(jc_var)
        self._jr = np.r_[jr_const, jr_var]
        self._jc = np.r_[jc_const, jc_var]
        self._jv_const = jv_const

        # --- the Hessian entries, in the order kkt writes them ------------------------------
        # (row, col, both): ``both`` marks a group that holds both triangles of a symmetric
        # block (its upper entries are dropped), else each pair once
        groups = []

        def block(a, b, both):
            rows = np.repeat(a, b.shape[1], axis=1).ravel()  # (N, ra, rb) row-major
            groups.append((rows, np.tile(b, (1, a.shape[1])).ravel(), both))

        block(ix0, ix0, True)  # (q, q): δ l² w
        block(ix1, ix1, True)  # (qdot, qdot): γ w v²
        block(ix1, iv, False)  # (qdot, v)
        block(iv, iv, True)  # (v, v)
        last = self._last
        groups.append(
            (np.array([last, last, last + 1, last + 1]), np.array([last, last + 1] * 2), True)
        )  # terminal cost 2 s P
        if self.nonlinear:  # -λ h (m g l / I) sin q at the collocation nodes
            groups.append((2 * self._cnode, 2 * self._cnode, True))
        if self.phase_split:  # the ts row: the gradient in y of ∂L/∂ts
            ys = np.unique(np.r_[ix0.ravel(), ix1.ravel(), iv.ravel()])
            self._ts_row = ys
            groups.append((np.full(ys.size, its), ys, False))

        # --- map every entry into the lower-triangle nonzeros of K -------------------------
        cols = np.asarray(cols, int)
        self.cols = cols
        n_free = cols.size
        self.n_free = n_free
        n = n_free + tr.ng
        pos = np.full(nz, -1)
        pos[cols] = np.arange(n_free)
        prow, pcol = (np.asarray(a, int) for a in pattern)
        pkey = prow * n + pcol
        order = np.argsort(pkey)
        key = pkey[order]
        self.nnz = prow.size
        dummy = self.nnz  # where the entries of fixed variables go (sliced off)

        def dst(r, c, both) -> np.ndarray:
            ok = (r >= 0) & (c >= 0)
            if both:
                ok &= r >= c
            k = np.maximum(r, c) * n + np.minimum(r, c)
            i = np.minimum(np.searchsorted(key, k), key.size - 1)
            if np.any(ok & (key[i] != k)):
                raise RuntimeError("an entry of the KKT structure is not in the pattern")  # a bug
            return np.where(ok, order[i], dummy)

        h_dst = [dst(pos[r], pos[c], both) for r, c, both in groups]
        jcol = pos[self._jc]
        jrow = np.where(jcol >= 0, n_free + self._jr, -1)
        j_dst = dst(jrow, jcol, False)
        nc = jr_const.size
        self._K_const = np.bincount(j_dst[:nc], weights=jv_const, minlength=dummy + 1)[:dummy]
        self._var_dst = np.concatenate([*h_dst, j_dst[nc:]])
        self._fixed = np.setdiff1d(np.arange(nz), cols)
        self._P: dict[float, np.ndarray] = {}
        self._C, self._Ct = tab.C, np.ascontiguousarray(tab.C.T)
        self._SqT, self._CqT = np.ascontiguousarray(Sq.T), np.ascontiguousarray(Cq.T)
        self._ones = np.ones((N, d))
        self._node_idx = (2 * nodes[..., None] + np.arange(2)).ravel()
        if tr.ng > tr.n_col_eq:
            self._E = tab.E.reshape(1, -1)
            self._end = np.r_[tr.start_idx[1:], n_nodes - 1]
            self._end_idx = (2 * self._end[:, None] + np.arange(2)).ravel()
        else:
            self._E = None

    # -- evaluation ----------------------------------------------------------------------------
    def _terminal(self, delta: float) -> np.ndarray:
        P = self._P.get(delta)
        if P is None:
            if len(self._P) >= 64:  # a δ sweep (or its continuation midpoints): stay bounded
                self._P.clear()
            P = self._P[delta] = np.array(self.model.lqr(delta).P, dtype=float)
        return P

    def _evaluate(self, z: np.ndarray, p: np.ndarray, lam: np.ndarray, hessian: bool):
        """``f``, ``∇L`` (every variable), ``g`` and, with ``hessian``, the values that change
        of the Hessian and the Jacobian, in the order of ``_var_dst``. Arrays per interval
        ``(N, ·)``; the collocation points are the nodes ``1..d`` of their interval."""
        N, d, nX, nV, nce = self.N, self.d, self.nX, self.nV, self.n_col_eq
        gamma, delta, s = float(p[0]), float(p[1]), float(p[2])
        dtau = p[3 : 3 + N]
        L = self._L0 + self._L1 * float(z[-1])
        hk = (dtau * L)[:, None]  # (N, 1) lengths
        # every term of L with an interval's length is proportional to it, the length linear
        # in ts: its ts-derivative is the term times (∂h/∂ts) / h = L1 / L
        ratio = (self._L1 / L)[:, None]
        X = z[:nX].reshape(-1, 2)
        Xi = X[self._nodes]  # (N, d+1, 2)
        Vk = z[nX : nX + nV].reshape(N, d)
        Xq = np.matmul(self.Sq, Xi)  # (N, nq, 2)
        Vq = Vk @ self._CqT  # (N, nq)
        q, qd = Xq[..., 0], Xq[..., 1]
        v2, qd2 = Vq * Vq, qd * qd
        dl2 = delta * self.l2
        run = v2 + dl2 * (q * q) + gamma * (qd2 * v2)
        sw = (s * hk) * self.gw  # (N, nq) scaled quadrature weights
        P = self._terminal(delta)
        xT = X[-1]
        f = float(np.vdot(sw, run)) + s * float(xT @ P @ xT)
        # ∂run/∂(q, qdot, v) at the quadrature points
        A = np.empty(Xq.shape)
        np.multiply(q, 2.0 * dl2, out=A[..., 0])
        np.multiply(qd * v2, 2.0 * gamma, out=A[..., 1])
        av = 2.0 * Vq * (1.0 + gamma * qd2)
        # the dynamics at the collocation points
        q_c, F0 = Xi[:, 1:, 0], Xi[:, 1:, 1]  # (N, d)
        grav = np.sin(q_c) if self.nonlinear else q_c
        F1 = self.mgl_I * grav - self.mg_I * Vk
        dF1dq = self.mgl_I * np.cos(q_c) if self.nonlinear else self.mgl_I
        lam_c = lam[:nce].reshape(N, d, 2)
        lam0, lam1 = lam_c[..., 0], lam_c[..., 1]
        # g: Σ_r C[r, j] x_{start+r} - h f
        g = np.empty(self.ng)
        gc = np.matmul(self._Ct, Xi)  # (N, d, 2)
        gc[..., 0] -= hk * F0
        gc[..., 1] -= hk * F1
        g[:nce] = gc.ravel()
        # ∇L = s ∇f + Jᵀλ, per interval node (the collocation nodes: -h λᵀ ∂f/∂x), then
        # scattered onto the variables
        Gh = np.matmul(self._SqT, sw[..., None] * A)  # the terms with h, (N, d+1, 2)
        Gh[:, 1:, 1] -= hk * lam0
        Gh[:, 1:, 0] -= hk * (dF1dq * lam1)
        gn = Gh + np.matmul(self._C, lam_c)
        if self._E is not None:  # Gauss-Legendre continuity
            lam_e = lam[nce:].reshape(N, 2)
            g[nce:] = (np.matmul(self._E, Xi)[:, 0, :] - X[self._end]).ravel()
            gn += self._E.reshape(1, -1, 1) * lam_e[:, None, :]
        grad = np.bincount(self._node_idx, weights=gn.ravel(), minlength=self.nz)
        if self._E is not None:
            np.subtract.at(grad, self._end_idx, lam_e.ravel())
        grad[self._last : self._last + 2] += 2.0 * s * (P @ xT)
        Vh = (sw * av) @ self.Cq + (self.mg_I * hk) * lam1  # (N, d), all with h
        grad[nX : nX + nV] = Vh.ravel()
        if self.phase_split:
            hterms = np.sum(sw * run, axis=1) - hk[:, 0] * np.sum(F0 * lam0 + F1 * lam1, axis=1)
            grad[-1] = float(ratio[:, 0] @ hterms)
        if not hessian:
            return f, grad, g, None
        # Hessian blocks per interval: Σ_i coef_i basis_i basis_iᵀ
        parts = [
            (sw * (2.0 * dl2)) @ self._SS,
            (sw * (2.0 * gamma) * v2) @ self._SS,
            (sw * (4.0 * gamma) * qd * Vq) @ self._SC,
            (sw * 2.0 * (1.0 + gamma * qd2)) @ self._CC,
            (2.0 * s) * P,
        ]
        if self.nonlinear:
            parts.append(lam1 * hk * self.mgl_I * np.sin(q_c))
        ones = self._ones  # (N, d): the interval's length at each of its points
        jac = [-hk * ones, -hk * dF1dq if self.nonlinear else (-self.mgl_I * hk) * ones]
        jac.append((self.mg_I * hk) * ones)
        if self.phase_split:
            # ∂²L/∂ts∂y: the ts-derivative of the gradient's terms with h; the Jacobian's ts
            # column: -∂h/∂ts f
            row = np.empty(self.nz)
            row[:nX] = np.bincount(
                self._node_idx, weights=(ratio[:, :, None] * Gh).ravel(), minlength=nX
            )
            row[nX : nX + nV] = (ratio * Vh).ravel()
            parts.append(row[self._ts_row])
            dhk = ratio * hk  # ∂h/∂ts
            jac += [-dhk * F0, -dhk * F1]
        vals = np.concatenate([a.ravel() for a in parts + jac])  # the order of _var_dst
        return f, grad, g, vals

    def residual(self, z: np.ndarray, p: np.ndarray, lam: np.ndarray) -> list[np.ndarray]:
        """``[f], [max |∇L| over the unknowns], [max |g|], ∇L at the fixed variables``."""
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # diverging: inf/nan
            f, grad, g, _ = self._evaluate(z, p, lam, False)
        return [
            np.array([f]),
            np.array([np.max(np.abs(grad[self.cols]))]),
            np.array([np.max(np.abs(g))]),
            grad[self._fixed],
        ]

    def gradient(
        self, z: np.ndarray, p: np.ndarray, lam: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(∇L over every variable, g, [f])``: the gradient the fixed variables included."""
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # diverging: inf/nan
            f, grad, g, _ = self._evaluate(z, p, lam, False)
        return grad, g, np.array([f])

    def rhs(self, z: np.ndarray, p: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """``-(∇L over the unknowns, g)`` alone."""
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # diverging: inf/nan
            _, grad, g, _ = self._evaluate(z, p, lam, False)
        out = np.concatenate([grad[self.cols], g])
        return np.negative(out, out=out)

    def kkt(self, z: np.ndarray, p: np.ndarray, lam: np.ndarray):
        """``(K_nz, rhs, [f], ∇L at the fixed variables)``: the lower-triangle nonzeros of
        the KKT matrix in the pattern's order, ``-(∇L over the unknowns, g)``, the objective
        and the gradient the unknowns leave out."""
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # diverging: inf/nan
            f, grad, g, vals = self._evaluate(z, p, lam, True)
        K = np.bincount(self._var_dst, weights=vals, minlength=self.nnz + 1)[: self.nnz]
        K += self._K_const
        rhs = np.concatenate([grad[self.cols], g])
        np.negative(rhs, out=rhs)
        return K, rhs, np.array([f]), grad[self._fixed]
