"""A small pure-NumPy OSQP-type ADMM for one dense QP, written for reading and for tests.

Same steps as :mod:`jaxsmpc.qp` (Stellato et al. 2020, Algorithm 1; Ruiz scaling, Section 5.1;
adaptive ρ, Section 5.2) without batching, masks or certificates: it returns x, y, z and the
number of iterations once the unscaled residuals meet ``eps_abs + eps_rel·norm`` (eq. 24).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg


def _limit(v):
    return np.where(v < 1e-4, 1.0, np.minimum(v, 1e4))


def ruiz(P, q, A, iterations=10):
    """Modified Ruiz equilibration with cost scaling: returns P̄, q̄, Ā, D, E, c."""
    n, m = P.shape[0], A.shape[0]
    D, E, c = np.ones(n), np.ones(m), 1.0
    for _ in range(iterations):
        col = np.maximum(np.abs(P).max(axis=0), np.abs(A).max(axis=0, initial=0.0))
        dD = 1.0 / np.sqrt(_limit(col))
        dE = 1.0 / np.sqrt(_limit(np.abs(A).max(axis=1, initial=0.0)))
        P = dD[:, None] * P * dD[None, :]
        q = dD * q
        A = dE[:, None] * A * dD[None, :]
        D, E = D * dD, E * dE
        gamma = 1.0 / _limit(max(np.abs(P).max(axis=0).mean(), np.abs(q).max(initial=0.0)))
        P, q, c = P * gamma, q * gamma, c * gamma
    return P, q, A, D, E, c


def solve(
    P,
    q,
    A,
    l,
    u,
    *,
    rho=0.1,
    sigma=1e-6,
    alpha=1.6,
    eps_abs=1e-3,
    eps_rel=1e-3,
    max_iter=4000,
    check_every=10,
    scaling=10,
    rho_eq_scale=1e3,
    adaptive_rho=True,
):
    """Solve min ½xᵀPx + qᵀx s.t. l <= Ax <= u; returns (x, y, z, iterations, converged)."""
    P, q, A = (np.asarray(a, float) for a in (P, q, A))
    l, u = np.asarray(l, float), np.asarray(u, float)
    n, m = P.shape[0], A.shape[0]
    Ps, qs, As, D, E, c = ruiz(P, q, A, scaling)
    ls, us = E * l, E * u
    eq = (us - ls) < 1e-4
    free = np.isinf(ls) & np.isinf(us)

    def rho_vec(r):
        return np.where(free, 1e-6, np.where(eq, rho_eq_scale * r, r))

    def factor(rv):
        return scipy.linalg.cho_factor(Ps + sigma * np.eye(n) + As.T @ (rv[:, None] * As))

    rv = rho_vec(rho)
    F = factor(rv)
    x, y = np.zeros(n), np.zeros(m)
    z = np.clip(As @ x, ls, us)
    for k in range(1, max_iter + 1):
        # steps 3-6: linear system, relaxation, projection on [l, u], dual update
        xt = scipy.linalg.cho_solve(F, sigma * x - qs + As.T @ (rv * z - y))
        zt = As @ xt
        x = alpha * xt + (1 - alpha) * x
        zr = alpha * zt + (1 - alpha) * z
        z_new = np.clip(zr + y / rv, ls, us)
        y = y + rv * (zr - z_new)
        z = z_new
        if k % check_every:
            continue
        Ax, Px, Aty = As @ x, Ps @ x, As.T @ y
        prim = np.abs((Ax - z) / E).max()
        dual = np.abs((Px + qs + Aty) / D).max() / c
        prim_tol = eps_abs + eps_rel * max(np.abs(Ax / E).max(), np.abs(z / E).max())
        dual_tol = eps_abs + eps_rel * max(np.abs(Px / D).max(), np.abs(Aty / D).max(), np.abs(qs / D).max()) / c
        if prim <= prim_tol and dual <= dual_tol:
            return D * x, E * y / c, z / E, k, True
        if adaptive_rho:
            num = np.abs(Ax - z).max() / (max(np.abs(Ax).max(), np.abs(z).max()) + 1e-30)
            den = np.abs(Px + qs + Aty).max() / (max(np.abs(Px).max(), np.abs(Aty).max(), np.abs(qs).max()) + 1e-30)
            new = np.clip(rho * np.sqrt(num / (den + 1e-30)), 1e-6, 1e6)
            if new > 5 * rho or new < rho / 5:
                rho = new
                rv = rho_vec(rho)
                F = factor(rv)
    return D * x, E * y / c, z / E, max_iter, False
