"""Batched OSQP-type ADMM for dense QPs: min ½xᵀPx + qᵀx s.t. l <= Ax <= u.

Stellato, Banjac, Goulart, Bemporad, Boyd (2020), "OSQP: an operator splitting solver for
quadratic programs", Math. Prog. Comp. 12:637-672. Step numbers below refer to its Algorithm 1;
scaling is its Section 5.1 (modified Ruiz equilibration + cost scaling), ρ adaptation Section 5.2,
infeasibility certificates Section 3.4 (eq. 25-26), termination Section 3.4 (eq. 24).

The batch runs in one ``lax.while_loop``: every pass does ``check_every`` ADMM iterations for all
elements (fixed shapes), then checks termination per element; finished elements are frozen by
masks and the loop ends when every element is done or ``max_iter`` is reached. With
``Settings.compact_fraction`` < 1 the loop stops early, once few elements are left running, and a
second loop iterates on those alone, gathered into a smaller batch.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
from jax import lax

from jaxsmpc import linalg
from jaxsmpc.qp._types import BlockRows, Settings, Solution, Status

_MIN_SCALING = 1e-4
_MAX_SCALING = 1e4
_RHO_EQ_TOL = 1e-4  # rows with u - l below this (scaled) are treated as equalities
_TINY = 1e-30
# Every contraction runs at full working precision. JAX's default for float32 dot products on
# recent GPUs is TF32 (10-bit mantissa, relative rounding ~5e-4), which would put the residuals
# of the termination test, and the residual-form step, at the level of the 1e-3 tolerance.
_PRECISION = lax.Precision.HIGHEST


def _dot(spec, *operands):
    """``jnp.einsum`` at ``_PRECISION``: the one place the solver contracts arrays."""
    return jnp.einsum(spec, *operands, precision=_PRECISION)


# ----------------------------------------------------------------------------- structured A
# One problem's A is (blocks (G, r, k), dense (m_d, n)); a dense A is (zeros (1, 0, n), A).


def _mv(Ab, Ad, x):
    """A x, (m,)."""
    g, r, k = Ab.shape
    xb = _dot("grk,gk->gr", Ab, x.reshape(g, k)).reshape(g * r)
    return jnp.concatenate([xb, _dot("ij,j->i", Ad, x)])


def _rmv(Ab, Ad, y):
    """Aᵀ y, (n,)."""
    g, r, k = Ab.shape
    yb = y[: g * r].reshape(g, r)
    return _dot("grk,gr->gk", Ab, yb).reshape(g * k) + _dot("ij,i->j", Ad, y[g * r :])


def _gram(Ab, Ad, rho):
    """Aᵀ diag(ρ) A, (n, n): block-diagonal part from the block rows plus the dense rows."""
    g, r, k = Ab.shape
    rb = rho[: g * r].reshape(g, r)
    bk = _dot("grk,grj->gkj", Ab, rb[:, :, None] * Ab)
    eye = jnp.eye(g, dtype=Ab.dtype)
    block = (eye[:, None, :, None] * bk[:, :, None, :]).reshape(g * k, g * k)
    return block + _dot("ki,kj->ij", Ad, rho[g * r :, None] * Ad)


def _scale_rows_cols(Ab, Ad, e, d):
    """diag(e) A diag(d)."""
    g, r, k = Ab.shape
    Ab = e[: g * r].reshape(g, r, 1) * Ab * d.reshape(g, 1, k)
    Ad = e[g * r :, None] * Ad * d[None, :]
    return Ab, Ad


def _inf_norm(v):
    return jnp.max(jnp.abs(v), initial=0.0)


def _limit(v):
    return jnp.where(v < _MIN_SCALING, 1.0, jnp.minimum(v, _MAX_SCALING))


# ----------------------------------------------------------------------------- per problem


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
    bounds_ok = jnp.all(l <= u)

    g, r, k = Ab.shape
    m = l.shape[0]

    def ruiz(_, carry):
        # A Ruiz pass on the scaled data c·DPD, c·Dq, EAD (Section 5.1), carried as D, E, c and the
        # column ∞-norms of c·DPD: a pass reads P once and A twice and writes nothing of size n².
        D, E, c, p_col = carry
        a_col = jnp.maximum(
            jnp.max(jnp.abs(Ab) * E[: g * r].reshape(g, r, 1), axis=1, initial=0.0).reshape(g * k),
            jnp.max(jnp.abs(Ad) * E[g * r :, None], axis=0, initial=0.0),
        ) * D
        a_row = E * jnp.concatenate([
            jnp.max(jnp.abs(Ab) * D.reshape(g, 1, k), axis=2, initial=0.0).reshape(g * r),
            jnp.max(jnp.abs(Ad) * D[None, :], axis=1, initial=0.0),
        ])  # fmt: skip
        D = D / jnp.sqrt(_limit(jnp.maximum(p_col, a_col)))
        E = E / jnp.sqrt(_limit(a_row))
        p_col = c * D * jnp.max(jnp.abs(P) * D[:, None], axis=0, initial=0.0)
        gamma = 1.0 / _limit(jnp.maximum(jnp.mean(p_col), _inf_norm(c * D * q)))
        return D, E, c * gamma, gamma * p_col

    init = (jnp.ones(n, dt), jnp.ones(m, dt), jnp.ones((), dt), jnp.max(jnp.abs(P), axis=0, initial=0.0))
    D, E, c, _ = lax.fori_loop(0, s.scaling, ruiz, init)
    Ps = c * (D[:, None] * P * D[None, :])
    qs = c * D * q
    Abs, Ads = _scale_rows_cols(Ab, Ad, E, D)
    ls, us = E * l, E * u
    is_free = jnp.isinf(ls) & jnp.isinf(us)
    is_eq = (us - ls) < _RHO_EQ_TOL
    prob = dict(P=Ps, q=qs, Ab=Abs, Ad=Ads, l=ls, u=us, D=D, E=E, c=c, free=is_free, eq=is_eq)
    return prob, finite, bounds_ok


def rho_vector(prob, rho, s: Settings):
    return jnp.where(
        prob["free"], s.rho_min, jnp.where(prob["eq"], s.rho_eq_scale * rho, rho)
    ).astype(prob["q"].dtype)


def factorize(prob, rho_vec, s: Settings):
    """Cholesky factor (or inverse) of P + σI + Aᵀdiag(ρ)A; the KKT system of step 3, reduced."""
    n = prob["q"].shape[0]
    K = prob["P"] + s.sigma * jnp.eye(n, dtype=prob["q"].dtype) + _gram(prob["Ab"], prob["Ad"], rho_vec)
    L = linalg.cholesky(K)
    if s.kkt_solver == "inverse":
        return linalg.cho_solve(L, jnp.eye(n, dtype=K.dtype))
    return L


def _kkt_solve(F, rhs, s: Settings):
    if s.kkt_solver == "inverse":
        return _dot("ij,j->i", F, rhs)
    return linalg.cho_solve(F, rhs)


def _residual_rhs(s: Settings, dtype) -> bool:
    return (dtype == jnp.float32) if s.residual_rhs is None else s.residual_rhs


def _admm_step(prob, F, rho_vec, x, z, y, s: Settings):
    """Algorithm 1, steps 3-6, for the reduced (x-only) form of the linear system (plain form)."""
    Ab, Ad = prob["Ab"], prob["Ad"]
    rhs = s.sigma * x - prob["q"] + _rmv(Ab, Ad, rho_vec * z - y)
    xt = _kkt_solve(F, rhs, s)
    zt = _mv(Ab, Ad, xt)
    x_new = s.alpha * xt + (1.0 - s.alpha) * x
    zr = s.alpha * zt + (1.0 - s.alpha) * z
    z_new = jnp.clip(zr + y / rho_vec, prob["l"], prob["u"])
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
    Ab, Ad = prob["Ab"], prob["Ad"]
    d = _kkt_solve(F, r, s)
    ad = _mv(Ab, Ad, d)
    x_new = x + s.alpha * d
    zr = s.alpha * (ax + ad) + (1.0 - s.alpha) * z
    z_new = jnp.clip(zr + y / rho_vec, prob["l"], prob["u"])
    y_new = y + rho_vec * (zr - z_new)
    r_new = (1.0 - s.alpha) * r + (s.alpha * s.sigma) * d + _rmv(
        Ab, Ad, rho_vec * (z_new - z) - (y_new - y)
    )
    return x_new, z_new, y_new, ax + s.alpha * ad, r_new


def exact_restart(prob, rho_vec, x, z, y):
    """(Ax, r) at (x, z, y): the residual form's carried quantities, computed from scratch."""
    Ab, Ad = prob["Ab"], prob["Ad"]
    ax = _mv(Ab, Ad, x)
    r = _rmv(Ab, Ad, rho_vec * (z - ax) - y) - (_dot("ij,j->i", prob["P"], x) + prob["q"])
    return ax, r


def iterate_chunk(prob, F, rho_vec, x, z, y, s: Settings, carried=None):
    """``check_every`` iterations; returns the last iterate and the last differences δx, δy.

    ``carried``: the residual form's (Ax, r) at (x, z, y), as ``check_termination`` leaves them for the next
    chunk; None computes them here (one product with P, two with A)."""
    if _residual_rhs(s, x.dtype):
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


def residuals_of(prob, x, z, y, products=None):
    """Unscaled and scaled residuals and their normalisers (eq. 24); ``products``: (Ax, Px, Aᵀy)
    if already computed."""
    P, q, Ab, Ad, D, E, c = (prob[k] for k in ("P", "q", "Ab", "Ad", "D", "E", "c"))
    if products is None:
        products = (_mv(Ab, Ad, x), _dot("ij,j->i", P, x), _rmv(Ab, Ad, y))
    Ax, Px, Aty = products
    Einv, Dinv = 1.0 / E, 1.0 / D
    out = dict(
        prim=_inf_norm(Einv * (Ax - z)),
        prim_norm=jnp.maximum(_inf_norm(Einv * Ax), _inf_norm(Einv * z)),
        dual=_inf_norm(Dinv * (Px + q + Aty)) / c,
        dual_norm=jnp.maximum(
            jnp.maximum(_inf_norm(Dinv * Px), _inf_norm(Dinv * Aty)), _inf_norm(Dinv * q)
        )
        / c,
        prim_s=_inf_norm(Ax - z),
        prim_norm_s=jnp.maximum(_inf_norm(Ax), _inf_norm(z)),
        dual_s=_inf_norm(Px + q + Aty),
        dual_norm_s=jnp.maximum(jnp.maximum(_inf_norm(Px), _inf_norm(Aty)), _inf_norm(q)),
    )
    # Duality gap xᵀPx + qᵀx + uᵀy₊ + lᵀy₋ (unscaled: all terms carry 1/c), evaluated as
    # xᵀ(Px + q + Aᵀy) + (u − Ax)ᵀy₊ + (l − Ax)ᵀy₋, the same sum with xᵀPx + qᵀx and the support
    # terms cancelled before rounding (xᵀPx + qᵀx = xᵀ(Px + q + Aᵀy) − (Ax)ᵀy). The first term
    # still rounds at about ε·|x|ᵀ|Px| (the dual residual's own rounding); the support terms no
    # longer round at ε·|uᵀy|. On the peer set in float32 this moved 1e-3 from 95.2 % to 98.4 %
    # with the direct step (docs/qp.md).
    l, u = prob["l"], prob["u"]
    lf, uf = jnp.where(jnp.isfinite(l), l, 0.0), jnp.where(jnp.isfinite(u), u, 0.0)
    xPx, qx = _dot("i,i->", x, Px) / c, _dot("i,i->", q, x) / c
    supp = (_dot("i,i->", uf, jnp.maximum(y, 0.0)) + _dot("i,i->", lf, jnp.minimum(y, 0.0))) / c
    gap = (
        _dot("i,i->", x, Px + q + Aty)
        + _dot("i,i->", uf - Ax, jnp.maximum(y, 0.0))
        + _dot("i,i->", lf - Ax, jnp.minimum(y, 0.0))
    ) / c
    out["gap"] = jnp.abs(gap)
    out["gap_norm"] = jnp.maximum(jnp.maximum(jnp.abs(xPx), jnp.abs(qx)), jnp.abs(supp))
    return out


def _primal_infeasible_cheap(prob, dy, s: Settings):
    """The vector conditions of the primal certificate (eq. 25), O(m): δy ≠ 0, its support
    uᵀδy₊ + lᵀδy₋ < -ε‖δy‖∞ and its signs on one-sided rows (unscaled)."""
    E, l, u = prob["E"], prob["l"], prob["u"]
    dyu = E * dy
    nrm = _inf_norm(dyu)
    support = jnp.sum(jnp.where(jnp.isfinite(u), u * jnp.maximum(dy, 0.0), 0.0)) + jnp.sum(
        jnp.where(jnp.isfinite(l), l * jnp.minimum(dy, 0.0), 0.0)
    )
    tol = s.eps_prim_inf * nrm
    signs = jnp.all(jnp.where(jnp.isinf(u), dyu <= tol, True) & jnp.where(jnp.isinf(l), dyu >= -tol, True))
    return (nrm > _TINY) & (support < -tol) & signs


def _primal_infeasible_product(prob, dy, s: Settings):
    """The primal certificate's matrix condition (eq. 25), one product with Aᵀ: ‖Aᵀδy‖∞ <= ε‖δy‖∞."""
    tol = s.eps_prim_inf * _inf_norm(prob["E"] * dy)
    return _inf_norm(_rmv(prob["Ab"], prob["Ad"], dy) / prob["D"]) <= tol


def primal_infeasible(prob, dy, s: Settings):
    """Certificate δy (eq. 25): ‖Aᵀδy‖∞ <= ε‖δy‖∞ and uᵀδy₊ + lᵀδy₋ < -ε‖δy‖∞ (unscaled)."""
    return _primal_infeasible_cheap(prob, dy, s) & _primal_infeasible_product(prob, dy, s)


def _dual_infeasible_cheap(prob, dx, s: Settings):
    """The conditions of the dual certificate (eq. 26) other than ‖Pδx‖ <= ε‖δx‖: δx ≠ 0,
    qᵀδx < -ε‖δx‖ and Aδx in the recession cone of [l, u] (one product with A, unscaled)."""
    D, E, c, l, u = prob["D"], prob["E"], prob["c"], prob["l"], prob["u"]
    nrm = _inf_norm(D * dx)
    tol = s.eps_dual_inf * nrm
    qdx = _dot("i,i->", prob["q"], dx) / c
    adx = _mv(prob["Ab"], prob["Ad"], dx) / E
    cone = jnp.all(
        jnp.where(jnp.isfinite(u), adx <= tol, True) & jnp.where(jnp.isfinite(l), adx >= -tol, True)
    )
    return (nrm > _TINY) & (qdx < -tol) & cone


def _dual_infeasible_product(prob, dx, s: Settings):
    """The dual certificate's costliest condition (eq. 26), one product with P: ‖Pδx‖ <= ε‖δx‖."""
    D, c = prob["D"], prob["c"]
    return _inf_norm(_dot("ij,j->i", prob["P"], dx) / D) / c <= s.eps_dual_inf * _inf_norm(D * dx)


def dual_infeasible(prob, dx, s: Settings):
    """Certificate δx (eq. 26): ‖Pδx‖ <= ε‖δx‖, qᵀδx < -ε‖δx‖, Aδx in the recession cone."""
    return _dual_infeasible_cheap(prob, dx, s) & _dual_infeasible_product(prob, dx, s)


def _where_some(mask, fraction, fn, args, default):
    """``fn(*args)`` over a batch (leading axis B) where ``mask`` holds, ``default`` elsewhere, with
    fn's work spent on the masked elements only: none when no element is masked, the masked ones
    gathered into a batch of k = ⌈fraction·B⌉ and scattered back when at most k are, the whole
    batch otherwise. The result does not depend on ``fraction``; under an outer vmap the branches
    become selects (all computed). Used for the factorisations of the elements that change ρ
    (``Settings.refactor_fraction``) and for the certificates' products (``batch_check``)."""
    B = mask.shape[0]
    k = max(1, math.ceil(fraction * B))
    n = jnp.sum(mask)

    def whole(_):
        return linalg.tree_where(mask, fn(*args), default)

    def part(_):
        idx = jnp.argsort(~mask, stable=True)[:k]
        sub = fn(*jax.tree.map(lambda a: a[idx], args))
        new = linalg.tree_where(mask[idx], sub, jax.tree.map(lambda a: a[idx], default))
        return jax.tree.map(lambda d, v: d.at[idx].set(v), default, new)

    if k < B:
        return lax.switch(jnp.where(n == 0, 0, jnp.where(n <= k, 1, 2)), [lambda _: default, part, whole], None)
    return lax.cond(n > 0, whole, lambda _: default, None)


# A check gives a certificate's matrix product to the elements that pass its cheaper conditions,
# gathered into a batch of at most this share of the whole (more: the whole batch).
_CERTIFICATE_FRACTION = 0.125


def _certificate(cheap_test, product_test, prob, d, active):
    """A certificate over a batch: ``cheap_test`` (vector conditions) for every element,
    ``product_test`` (the matrix product's condition) only where the active elements pass it."""
    cheap = jax.vmap(cheap_test)(prob, d) & active
    return _where_some(cheap, _CERTIFICATE_FRACTION, jax.vmap(product_test), (prob, d), cheap)


def _check_residuals(prob, x1, z1, y1, s: Settings):
    """A termination check's residuals (eq. 24) at the chunk's end, and the residual form's restart:
    what the next chunk's exact r = −(Px + q + Aᵀy) + Aᵀρ(z − Ax) needs from the check's own
    products, (Ax, Px + q + Aᵀy, z − Ax), so that only Aᵀρ(z − Ax) remains to compute once ρ is
    known (``restart_from_check``); None for the plain step."""
    Ab, Ad = prob["Ab"], prob["Ad"]
    ax, px, aty = _mv(Ab, Ad, x1), _dot("ij,j->i", prob["P"], x1), _rmv(Ab, Ad, y1)
    res = residuals_of(prob, x1, z1, y1, (ax, px, aty))
    restart = (ax, px + prob["q"] + aty, z1 - ax) if _residual_rhs(s, x1.dtype) else None
    return res, restart


def check_termination(prob, x1, z1, y1, dx, dy, s: Settings):
    """A termination check of one element: residuals (eq. 24), certificates (eq. 25-26), restart.

    Returns (residuals, primal-infeasible, dual-infeasible, restart) as ``_check_residuals`` and
    the two certificates give them; ``batch_check`` is the same over a batch."""
    res, restart = _check_residuals(prob, x1, z1, y1, s)
    return res, primal_infeasible(prob, dy, s), dual_infeasible(prob, dx, s), restart


def batch_check(prob, x1, z1, y1, dx, dy, active, s: Settings):
    """``check_termination`` over a batch (leading axis), the certificates only for the ``active`` elements
    (False elsewhere) and their costliest products only where the cheaper conditions hold
    (``_certificate``): the primal certificate's Aᵀδy where δy's support and signs qualify (O(m)), the
    dual certificate's Pδx where qᵀδx < 0 and Aδx lies in the recession cone. On the HyQ MPC QPs
    the dual certificate's cheaper conditions never held at a check and the primal's for about 3 %
    of the running elements, so a check reads P once and A about four times (the residuals' Px,
    Ax, Aᵀy, Aδx and the restart's Aᵀ) instead of P twice and A five times."""
    res, restart = jax.vmap(lambda *a: _check_residuals(*a, s))(prob, x1, z1, y1)
    pinf = _certificate(lambda p, d: _primal_infeasible_cheap(p, d, s),
                        lambda p, d: _primal_infeasible_product(p, d, s), prob, dy, active)
    dinf = _certificate(lambda p, d: _dual_infeasible_cheap(p, d, s),
                        lambda p, d: _dual_infeasible_product(p, d, s), prob, dx, active)
    return res, pinf, dinf, restart


def restart_from_check(prob, restart, rho_vec):
    """The residual form's carried (Ax, r) for the next chunk, from ``check_termination``'s restart at the
    ρ the check chose: one product with Aᵀ instead of ``exact_restart``'s P and two A."""
    ax, grad, w = restart
    return ax, _rmv(prob["Ab"], prob["Ad"], rho_vec * w) - grad


# ----------------------------------------------------------------------------- batched driver


@functools.partial(jax.jit, static_argnames=("s",))
def _solve_flat(P, q, Ab, Ad, l, u, x0, y0, z0, has_z0, s: Settings, rho0=None):
    """All arguments carry one leading batch axis B (``rho0``: (B,) starting ρ, or None)."""
    vm = jax.vmap

    def factorise(pr, rho):
        """Per-row ρ and KKT factors of a batch of problems at scalar ρ (B,)."""
        rv = vm(lambda p_, r: rho_vector(p_, r, s))(pr, rho)
        return rv, vm(lambda p_, r: factorize(p_, r, s))(pr, rv)

    prob, finite, bounds_ok = vm(lambda *a: setup_problem(*a, s))(P, q, Ab, Ad, l, u)
    dt = q.dtype
    B = q.shape[0]

    # Warm start, mapped to the scaled variables (x̄ = D⁻¹x, ȳ = cE⁻¹y, z̄ = Ez).
    def start(pr, x0, y0, z0, has_z0):
        x0 = jnp.where(jnp.isfinite(x0), x0, 0.0) / pr["D"]
        y0 = jnp.where(jnp.isfinite(y0), y0, 0.0) * pr["c"] / pr["E"]
        z_ax = jnp.clip(_mv(pr["Ab"], pr["Ad"], x0), pr["l"], pr["u"])
        z0 = jnp.where(has_z0 & jnp.isfinite(z0), z0 * pr["E"], z_ax)
        return x0, jnp.clip(z0, pr["l"], pr["u"]), y0

    x, z, y = vm(start, in_axes=(0, 0, 0, 0, None))(prob, x0, y0, z0, has_z0)
    rho = jnp.full((B,), s.rho, dt)
    if rho0 is not None:
        ok0 = jnp.isfinite(rho0) & (rho0 > 0)
        rho = jnp.where(ok0, jnp.clip(jnp.where(ok0, rho0, s.rho), s.rho_min, s.rho_max), rho).astype(dt)
    rho_vec, F = factorise(prob, rho)

    status0 = jnp.where(
        ~finite, Status.NON_FINITE, jnp.where(~bounds_ok, Status.PRIMAL_INFEASIBLE, Status.UNSOLVED)
    ).astype(jnp.int32)
    zero = jnp.zeros((B,), dt)
    state = dict(
        x=x, z=z, y=y, rho=rho, rho_vec=rho_vec, F=F,
        status=status0, done=status0 != Status.UNSOLVED,
        iters=jnp.zeros((B,), jnp.int32), nfact=jnp.ones((B,), jnp.int32),
        prim=zero, dual=zero, it=jnp.zeros((), jnp.int32),
    )  # fmt: skip
    residual = _residual_rhs(s, dt)
    if residual:
        # the residual form's Ax and r, carried from each check to the next chunk
        state["ax"], state["r"] = vm(exact_restart)(prob, rho_vec, x, z, y)

    def cond(st):
        return (st["it"] < s.max_iter) & ~jnp.all(st["done"])

    def body(prob, st):
        B = st["rho"].shape[0]  # the whole batch or its compacted tail
        done = st["done"]
        carried = (st["ax"], st["r"]) if residual else None
        x1, z1, y1, dx, dy = vm(lambda pr, F_, rv, x_, z_, y_, c_: iterate_chunk(pr, F_, rv, x_, z_, y_, s, c_))(
            prob, st["F"], st["rho_vec"], st["x"], st["z"], st["y"], carried
        )
        it = st["it"] + s.check_every
        res, pinf, dinf, restart = batch_check(prob, x1, z1, y1, dx, dy, ~done, s)
        converged = (res["prim"] <= s.eps_abs + s.eps_rel * res["prim_norm"]) & (
            res["dual"] <= s.eps_abs + s.eps_rel * res["dual_norm"]
        )
        if s.eps_gap is not None:
            converged = converged & (res["gap"] <= s.eps_gap + s.eps_rel * res["gap_norm"])
        fin = (
            jnp.all(jnp.isfinite(x1), axis=1)
            & jnp.all(jnp.isfinite(y1), axis=1)
            & jnp.all(jnp.isfinite(z1), axis=1)
        )
        new_status = jnp.select(
            [~fin, converged, pinf, dinf, it >= s.max_iter],
            [Status.NON_FINITE, Status.SOLVED, Status.PRIMAL_INFEASIBLE, Status.DUAL_INFEASIBLE,
             Status.MAX_ITER],
            Status.UNSOLVED,
        ).astype(jnp.int32)  # fmt: skip
        # The certificate replaces the iterate it certifies.
        x1 = jnp.where((new_status == Status.DUAL_INFEASIBLE)[:, None], dx, x1)
        y1 = jnp.where((new_status == Status.PRIMAL_INFEASIBLE)[:, None], dy, y1)
        keep = done[:, None]
        upd = dict(
            x=jnp.where(keep, st["x"], x1),
            z=jnp.where(keep, st["z"], z1),
            y=jnp.where(keep, st["y"], y1),
            status=jnp.where(done, st["status"], new_status),
            prim=jnp.where(done, st["prim"], res["prim"]),
            dual=jnp.where(done, st["dual"], res["dual"]),
            iters=jnp.where(done, st["iters"], it),
        )
        done_new = done | (new_status != Status.UNSOLVED)
        rho, rho_vec, F, nfact = st["rho"], st["rho_vec"], st["F"], st["nfact"]
        if s.adaptive_rho:
            # Section 5.2: ρ ← ρ·sqrt((‖r_prim‖/max(‖Ax‖,‖z‖)) / (‖r_dual‖/max(‖Px‖,‖Aᵀy‖,‖q‖))).
            ratio = (res["prim_s"] / (res["prim_norm_s"] + _TINY)) / (
                res["dual_s"] / (res["dual_norm_s"] + _TINY) + _TINY
            )
            rho_new = jnp.clip(rho * jnp.sqrt(ratio), s.rho_min, s.rho_max)
            change = ~done_new & (
                (rho_new > s.adaptive_rho_tolerance * rho) | (rho_new < rho / s.adaptive_rho_tolerance)
            )
            if s.adaptive_rho_interval > s.check_every:
                change = change & (it % s.adaptive_rho_interval == 0)
            rho = jnp.where(change, rho_new, rho)
            # A check where some elements change ρ factorises them: at most k of them (k < B, from
            # refactor_fraction) gathered into a batch of k, more the whole batch. Either way every
            # change takes effect now, so the iterates do not depend on refactor_fraction.
            rho_vec, F = _where_some(change, s.refactor_fraction, factorise, (prob, rho), (rho_vec, F))
            nfact = nfact + change.astype(jnp.int32)
        if residual:
            # every element, done or not, carries (Ax, r) at its x1: a done element's chunks are discarded
            upd["ax"], upd["r"] = vm(restart_from_check)(prob, restart, rho_vec)
        return dict(upd, done=done_new, rho=rho, rho_vec=rho_vec, F=F, nfact=nfact, it=it)

    # Batch sizes of the loops: the whole batch, then (compact_fraction < 1) each tail.
    sizes = [B]
    for _ in range(s.compact_levels if s.compact_fraction < 1 else 0):
        k = max(1, math.ceil(s.compact_fraction * sizes[-1]))
        if k >= sizes[-1]:
            break
        sizes.append(k)
    st, pr, parents = state, prob, []
    for nxt in sizes[1:] + [0]:
        # Iterate while more than the next tail's size run, then gather the running ones.
        run_cond = cond if not nxt else (lambda st, nxt=nxt: cond(st) & (jnp.sum(~st["done"]) > nxt))
        st = lax.while_loop(run_cond, functools.partial(body, pr), st)
        if nxt:
            idx = jnp.argsort(st["done"], stable=True)[:nxt]  # every running element, in index order
            parents.append((st, idx))
            pr = jax.tree.map(lambda a: a[idx], pr)
            st = {k: v if k == "it" else v[idx] for k, v in st.items()}
    for parent, idx in reversed(parents):
        st = {k: st[k] if k == "it" else parent[k].at[idx].set(st[k]) for k in parent}

    D, E, c = prob["D"], prob["E"], prob["c"]
    xs = D * st["x"]
    ys = E * st["y"] / c[:, None]
    zs = st["z"] / E
    Psan = jnp.where(finite[:, None, None], P, 0.0)
    qsan = jnp.where(finite[:, None], q, 0.0)
    obj = 0.5 * _dot("bi,bi->b", xs, _dot("bij,bj->bi", Psan, xs)) + _dot("bi,bi->b", qsan, xs)
    obj = jnp.where(st["status"] == Status.SOLVED, obj, jnp.where(st["status"] == Status.MAX_ITER, obj, jnp.nan))
    nan = jnp.asarray(jnp.nan, dt)
    bad = (st["status"] == Status.NON_FINITE)
    return Solution(
        x=jnp.where(bad[:, None], nan, xs),
        y=jnp.where(bad[:, None], nan, ys),
        z=jnp.where(bad[:, None], nan, zs),
        status=st["status"],
        iterations=st["iters"],
        prim_res=jnp.where(bad, jnp.inf, st["prim"]),
        dual_res=jnp.where(bad, jnp.inf, st["dual"]),
        objective=obj,
        rho=st["rho"],
        refactorizations=st["nfact"],
    )


def _solve_grouped(args, has_z0, s: Settings, rho0):
    """``_solve_flat`` on the whole batch or, with ``s.group_size``, on its groups in turn."""
    B = args[0].shape[0]
    k = s.group_size
    if k == 0 or k >= B:
        return _solve_flat(*args, has_z0, s, rho0)
    n_groups = -(-B // k)
    pad = n_groups * k - B

    def grouped(a):
        if pad:
            a = jnp.concatenate([a, jnp.broadcast_to(a[:1], (pad, *a.shape[1:]))])
        return a.reshape(n_groups, k, *a.shape[1:])

    xs = (tuple(grouped(a) for a in args), None if rho0 is None else grouped(rho0))
    sol = lax.map(lambda g: _solve_flat(*g[0], has_z0, s, g[1]), xs)
    return jax.tree.map(lambda a: a.reshape(n_groups * k, *a.shape[2:])[:B], sol)


def solve(P, q, A, l, u, *, settings: Settings | None = None, warm_start: Any = None) -> Solution:
    """Solve min ½xᵀPx + qᵀx s.t. l <= Ax <= u for one problem or a batch.

    Shapes: P (..., n, n) positive semidefinite (only its symmetric part ½(P + Pᵀ), the Hessian of
    ½xᵀPx, is used, also in ``dual_res``), q (..., n), A (..., m, n) dense or a
    :class:`BlockRows`, l and u (..., m) (l = u for equalities, ±inf or |·| >= settings.infinity
    for absent bounds). Leading batch axes broadcast against each other. The working precision
    is the dtype of the inputs (float32 or float64). ``warm_start``: a :class:`Solution` or a
    tuple (x, y), (x, y, z) or (x, y, z, ρ) of unscaled iterates with the batch shape (ρ, the
    scaled problem's scalar ρ per element, is used only with ``settings.warm_rho``).

    Works under ``jit`` and ``vmap``; never raises on data: a NaN/inf in P, q, A or NaN in l, u
    gives ``Status.NON_FINITE`` (and NaN x, y, z) for that problem only.
    """
    s = Settings() if settings is None else settings
    if not isinstance(s, Settings):
        raise TypeError(f"settings must be a jaxsmpc.qp.Settings, got {type(s).__name__}")
    structured = isinstance(A, BlockRows)
    P, q, l, u = (jnp.asarray(a) for a in (P, q, l, u))
    if structured:
        Ab, Ad = jnp.asarray(A.blocks), jnp.asarray(A.dense)
        mats = (Ab, Ad)
    else:
        Ad = jnp.asarray(A)
        mats = (Ad,)
    dt = jnp.result_type(P, q, *mats, l, u)
    if not jnp.issubdtype(dt, jnp.floating):
        dt = jnp.result_type(dt, jnp.float32)
    n = q.shape[-1]
    if P.ndim < 2 or P.shape[-2:] != (n, n):
        raise ValueError(f"P has shape {P.shape}; expected (..., {n}, {n}) to match q {q.shape}")
    if structured:
        if Ab.ndim < 3:
            raise ValueError(f"BlockRows.blocks has shape {Ab.shape}; expected (..., G, r, k)")
        g, r, k = Ab.shape[-3:]
        if g * k != n:
            raise ValueError(f"BlockRows.blocks {Ab.shape}: G*k = {g * k} must equal n = {n}")
        if Ad.ndim < 2 or Ad.shape[-1] != n:
            raise ValueError(f"BlockRows.dense has shape {Ad.shape}; expected (..., m_d, {n})")
        m = g * r + Ad.shape[-2]
        batch_shapes = [Ab.shape[:-3], Ad.shape[:-2]]
    else:
        if Ad.ndim < 2 or Ad.shape[-1] != n:
            raise ValueError(f"A has shape {Ad.shape}; expected (..., m, {n})")
        m = Ad.shape[-2]
        batch_shapes = [Ad.shape[:-2]]
    for name, v in (("l", l), ("u", u)):
        if v.ndim < 1 or v.shape[-1] != m:
            raise ValueError(f"{name} has shape {v.shape}; expected (..., {m}) for A with {m} rows")
    batch = jnp.broadcast_shapes(P.shape[:-2], q.shape[:-1], l.shape[:-1], u.shape[:-1], *batch_shapes)
    B = math.prod(batch)

    def flat(a, tail):
        return jnp.broadcast_to(a.astype(dt), (*batch, *tail)).reshape(B, *tail)

    Pf, qf, lf, uf = flat(P, (n, n)), flat(q, (n,)), flat(l, (m,)), flat(u, (m,))
    if structured:
        Abf, Adf = flat(Ab, (g, r, k)), flat(Ad, (m - g * r, n))
    else:
        Abf, Adf = jnp.zeros((B, 1, 0, n), dt), flat(Ad, (m, n))

    rho0 = None
    if warm_start is None:
        x0, y0, z0, has_z0 = jnp.zeros((B, n), dt), jnp.zeros((B, m), dt), jnp.zeros((B, m), dt), False
    else:
        if isinstance(warm_start, Solution):
            parts = (warm_start.x, warm_start.y, warm_start.z)
        else:
            parts = tuple(warm_start)
            if len(parts) not in (2, 3, 4):
                raise ValueError("warm_start must be a Solution or a tuple (x, y), (x, y, z) or (x, y, z, rho)")
        x0, y0 = flat(jnp.asarray(parts[0]), (n,)), flat(jnp.asarray(parts[1]), (m,))
        has_z0 = len(parts) >= 3
        z0 = flat(jnp.asarray(parts[2]), (m,)) if has_z0 else jnp.zeros((B, m), dt)
        if len(parts) == 4 and s.warm_rho:
            rho0 = flat(jnp.asarray(parts[3]), ())
    sol = _solve_grouped((Pf, qf, Abf, Adf, lf, uf, x0, y0, z0), jnp.asarray(has_z0), s, rho0)
    return jax.tree.map(lambda a: a.reshape(*batch, *a.shape[1:]), sol)
