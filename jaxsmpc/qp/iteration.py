"""One QP's ADMM pieces (OSQP's Algorithm 1): scaling and setup, ρ per row, the KKT factor, the
step (direct or in residual form), and a chunk of ``check_every`` iterations."""

from __future__ import annotations


from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxsmpc import linalg
from jaxsmpc.qp._types import Settings
from jaxsmpc.qp.presolve import merge_parallel_rows
from jaxsmpc.qp.operators import RHO_EQ_TOL, dot, gram, inf_norm, limit, mv, rmv, scale_rows_cols


# ----------------------------------------------------------------------------- per problem


class ScaledProblem(NamedTuple):
    """One problem as the ADMM iterates on it (OSQP §5.1): c·DPD, c·Dq, EAD (block rows Ab and
    dense rows Ad), El, Eu, with the scalings D (n,), E (m,), c (); rows that are free (both
    bounds infinite) or equalities (for ρ, §5.2); the variable bounds' recession cone [rec_lo,
    rec_hi] (n,) for the dual certificate; ``merge``: the classes of parallel dense rows merged
    into one (`presolve.merge_parallel_rows`), or None."""

    P: jax.Array
    q: jax.Array
    Ab: jax.Array
    Ad: jax.Array
    l: jax.Array
    u: jax.Array
    D: jax.Array
    E: jax.Array
    c: jax.Array
    free: jax.Array
    eq: jax.Array
    rec_lo: jax.Array
    rec_hi: jax.Array
    merge: Any = None


def setup_problem(P, q, Ab, Ad, l, u, s: Settings):
    """Sanitise, equilibrate (Ruiz + cost scaling) and classify rows of one problem."""
    dt = P.dtype
    finite = (
        jnp.all(jnp.isfinite(P))
        & jnp.all(jnp.isfinite(q))
        & jnp.all(jnp.isfinite(Ab))
        & jnp.all(jnp.isfinite(Ad))
        & ~jnp.any(jnp.isnan(l))
        & ~jnp.any(jnp.isnan(u))
    )
    n = q.shape[0]
    P = jnp.where(finite, 0.5 * (P + P.T), jnp.eye(n, dtype=dt))
    q = jnp.where(finite, q, 0.0)
    Ab = jnp.where(finite, Ab, 0.0)
    Ad = jnp.where(finite, Ad, 0.0)
    inf = jnp.asarray(jnp.inf, dt)
    l = jnp.where(finite, jnp.where(l <= -s.infinity, -inf, l), 0.0)
    u = jnp.where(finite, jnp.where(u >= s.infinity, inf, u), 0.0)
    g, r, k = Ab.shape
    m = l.shape[0]
    merge = None
    if s.merge_parallel_rows:
        ld, ud, merge = merge_parallel_rows(Ad, l[g * r :], u[g * r :])
        l, u = jnp.concatenate([l[: g * r], ld]), jnp.concatenate([u[: g * r], ud])
    bounds_ok = jnp.all((l <= u) & (u > -inf) & (l < inf))  # no x meets Ax <= -inf or Ax >= inf

    def ruiz(_, carry):
        # A Ruiz pass on the scaled data c·DPD, c·Dq, EAD (Section 5.1), carried as D, E, c and the
        # column ∞-norms of c·DPD: a pass reads P once and A twice and writes nothing of size n².
        D, E, c, p_col = carry
        a_col = (
            jnp.maximum(
                jnp.max(jnp.abs(Ab) * E[: g * r].reshape(g, r, 1), axis=1, initial=0.0).reshape(g * k),
                jnp.max(jnp.abs(Ad) * E[g * r :, None], axis=0, initial=0.0),
            )
            * D
        )
        a_row = E * jnp.concatenate(
            [
                jnp.max(jnp.abs(Ab) * D.reshape(g, 1, k), axis=2, initial=0.0).reshape(g * r),
                jnp.max(jnp.abs(Ad) * D[None, :], axis=1, initial=0.0),
            ]
        )
        D = D / jnp.sqrt(limit(jnp.maximum(p_col, a_col)))
        E = E / jnp.sqrt(limit(a_row))
        p_col = c * D * jnp.max(jnp.abs(P) * D[:, None], axis=0, initial=0.0)
        gamma = 1.0 / limit(jnp.maximum(jnp.mean(p_col), inf_norm(c * D * q)))
        return D, E, c * gamma, gamma * p_col

    init = (jnp.ones(n, dt), jnp.ones(m, dt), jnp.ones((), dt), jnp.max(jnp.abs(P), axis=0, initial=0.0))
    D, E, c, _ = lax.fori_loop(0, s.scaling, ruiz, init)
    Ps = c * (D[:, None] * P * D[None, :])
    qs = c * D * q
    Abs, Ads = scale_rows_cols(Ab, Ad, E, D)
    ls, us = E * l, E * u
    is_free = jnp.isinf(ls) & jnp.isinf(us)
    is_eq = (us - ls) < RHO_EQ_TOL
    rec_lo, rec_hi = _bound_recession(Ads, ls[g * r :], us[g * r :])
    prob = ScaledProblem(
        P=Ps,
        q=qs,
        Ab=Abs,
        Ad=Ads,
        l=ls,
        u=us,
        D=D,
        E=E,
        c=c,
        free=is_free,
        eq=is_eq,
        rec_lo=rec_lo,
        rec_hi=rec_hi,
        merge=merge,
    )
    return prob, finite, bounds_ok


def _bound_recession(Ad, l, u):
    """The recession cone of the variable bounds among the dense rows (rows with one nonzero, a_ij x_j
    within [l_i, u_i]), as per-variable sign limits (lo, hi) on a direction δx: 0 where a finite
    bound forbids moving that way, ∓inf elsewhere. The dual certificate is checked on δx clipped to
    them (`jaxsmpc.qp.checks`), so a bound is never crossed "within tolerance"."""
    n = Ad.shape[1]
    single = jnp.sum(Ad != 0, axis=1) == 1
    col = jnp.argmax(jnp.abs(Ad), axis=1)
    coef = jnp.take_along_axis(Ad, col[:, None], axis=1)[:, 0]
    up, lo = jnp.isfinite(u), jnp.isfinite(l)
    no_up = single & ((up & (coef > 0)) | (lo & (coef < 0)))  # δx_j <= 0
    no_down = single & ((lo & (coef > 0)) | (up & (coef < 0)))  # δx_j >= 0
    inf = jnp.asarray(jnp.inf, Ad.dtype)
    hi = jnp.full(n, inf).at[col].min(jnp.where(no_up, 0.0, inf))
    lo_ = jnp.full(n, -inf).at[col].max(jnp.where(no_down, 0.0, -inf))
    return lo_, hi


def is_convex(prob, s: Settings):
    """Whether P, as given (unscaled), is positive semidefinite up to τ = max(σ, 10·n·ε)·‖P‖∞ (ε: the
    dtype's rounding unit): the Cholesky factor of P + τI is finite. Tested on the original P, not
    the equilibrated one: scaling keeps the inertia but not the size of a round-off eigenvalue
    relative to the matrix, so a P that is PSD to its data's precision could fail after scaling;
    τ keeps rank-deficient P (LP-like problems) convex in float32 too."""
    D, c = prob.D, prob.c
    P = prob.P / (c * D[:, None] * D[None, :])
    n = P.shape[0]
    eps = jnp.finfo(P.dtype).eps
    scale = inf_norm(P)
    tau = jnp.maximum(s.sigma, 10.0 * n * eps) * jnp.where(scale > 0, scale, 1.0)
    L = linalg.cholesky(P + tau * jnp.eye(n, dtype=P.dtype))
    return jnp.all(jnp.isfinite(L))


def rho_vector(prob, rho, s: Settings):
    return jnp.where(prob.free, s.rho_min, jnp.where(prob.eq, s.rho_eq_scale * rho, rho)).astype(prob.q.dtype)


def factorize(prob, rho_vec, s: Settings):
    """Cholesky factor (or inverse) of P + σI + Aᵀdiag(ρ)A; the KKT system of step 3, reduced."""
    n = prob.q.shape[0]
    K = prob.P + s.sigma * jnp.eye(n, dtype=prob.q.dtype) + gram(prob.Ab, prob.Ad, rho_vec)
    L = linalg.cholesky(K)
    if s.kkt_solver == "inverse":
        return linalg.cho_solve(L, jnp.eye(n, dtype=K.dtype))
    return L


def _kkt_solve(F, rhs, s: Settings):
    if s.kkt_solver == "inverse":
        return dot("ij,j->i", F, rhs)
    return linalg.cho_solve(F, rhs)


def uses_residual_rhs(s: Settings, dtype) -> bool:
    return (dtype == jnp.float32) if s.residual_rhs is None else s.residual_rhs


def _admm_step(prob, F, rho_vec, x, z, y, s: Settings):
    """Algorithm 1, steps 3-6, for the reduced (x-only) form of the linear system (plain form)."""
    Ab, Ad = prob.Ab, prob.Ad
    rhs = s.sigma * x - prob.q + rmv(Ab, Ad, rho_vec * z - y)
    xt = _kkt_solve(F, rhs, s)
    zt = mv(Ab, Ad, xt)
    x_new = s.alpha * xt + (1.0 - s.alpha) * x
    zr = s.alpha * zt + (1.0 - s.alpha) * z
    z_new = jnp.clip(zr + y / rho_vec, prob.l, prob.u)
    y_new = y + rho_vec * (zr - z_new)
    return x_new, z_new, y_new


def _residual_step(prob, F, rho_vec, x, z, y, ax, r, s: Settings):
    """Algorithm 1, steps 3-6, solved for the step d = x̃ − x from the residual
    r = −(Px + q + Aᵀy) + Aᵀρ(z − Ax), with Ax and r carried from step to step.

    K d = r (K = P + σI + AᵀρA), so P d = r − σd − AᵀρA d, and with x⁺ = x + αd the next
    residual is r⁺ = (1 − α) r + ασ d + Aᵀ(ρ(z⁺ − z) − (y⁺ − y)), and Ax⁺ = Ax + αA d: one
    product with K⁻¹ (or its factor) and two with A per step, none with P. Every term shrinks to
    zero at convergence, so rounding does not floor the residuals (the point of this form in
    float32); the recursion is exact up to K d = r, and ``iterate_chunk`` restarts it from the exact r
    each chunk.
    """
    Ab, Ad = prob.Ab, prob.Ad
    d = _kkt_solve(F, r, s)
    ad = mv(Ab, Ad, d)
    x_new = x + s.alpha * d
    zr = s.alpha * (ax + ad) + (1.0 - s.alpha) * z
    z_new = jnp.clip(zr + y / rho_vec, prob.l, prob.u)
    y_new = y + rho_vec * (zr - z_new)
    r_new = (1.0 - s.alpha) * r + (s.alpha * s.sigma) * d + rmv(Ab, Ad, rho_vec * (z_new - z) - (y_new - y))
    return x_new, z_new, y_new, ax + s.alpha * ad, r_new


def exact_restart(prob, rho_vec, x, z, y):
    """(Ax, r) at (x, z, y): the residual form's carried quantities, computed from scratch."""
    Ab, Ad = prob.Ab, prob.Ad
    ax = mv(Ab, Ad, x)
    r = rmv(Ab, Ad, rho_vec * (z - ax) - y) - (dot("ij,j->i", prob.P, x) + prob.q)
    return ax, r


def iterate_chunk(prob, F, rho_vec, x, z, y, s: Settings, carried=None):
    """``check_every`` iterations; returns the last iterate and the last differences δx, δy.

    ``carried``: the residual form's (Ax, r) at (x, z, y), as ``check_termination`` leaves them for the next
    chunk; None computes them here (one product with P, two with A)."""
    if uses_residual_rhs(s, x.dtype):
        ax, r = exact_restart(prob, rho_vec, x, z, y) if carried is None else carried

        def step(c):
            return _residual_step(prob, F, rho_vec, *c, s)

        c = (x, z, y, ax, r)
    else:

        def step(c):
            return _admm_step(prob, F, rho_vec, *c, s)

        c = (x, z, y)
    c = lax.fori_loop(0, s.check_every - 1, lambda _, c: step(c), c)
    x, y = c[0], c[2]
    x1, z1, y1 = step(c)[:3]
    return x1, z1, y1, x1 - x, y1 - y
