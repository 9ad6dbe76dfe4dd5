"""Termination of the ADMM (OSQP Section 3.4): unscaled residuals (eq 24), the primal and dual
infeasibility certificates (eq 25-26), and the batched check that spends the certificates'
costly products only on the elements that pass their cheap conditions."""

from __future__ import annotations


import jax
import jax.numpy as jnp

from jaxsmpc.qp._types import Settings
from jaxsmpc.qp.operators import TINY, dot, inf_norm, mv, rmv, where_some
from jaxsmpc.qp.iteration import uses_residual_rhs

# A check gives a certificate's matrix product to the elements that pass its cheaper conditions,
# gathered into a batch of at most this share of the whole (more: the whole batch).
_CERTIFICATE_FRACTION = 0.125


def residuals_of(prob, x, z, y, products=None):
    """Unscaled and scaled residuals and their normalisers (eq. 24); ``products``: (Ax, Px, Aᵀy)
    if already computed."""
    P, q, Ab, Ad, D, E, c = prob.P, prob.q, prob.Ab, prob.Ad, prob.D, prob.E, prob.c
    if products is None:
        products = (mv(Ab, Ad, x), dot("ij,j->i", P, x), rmv(Ab, Ad, y))
    Ax, Px, Aty = products
    Einv, Dinv = 1.0 / E, 1.0 / D
    out = dict(
        prim=inf_norm(Einv * (Ax - z)),
        prim_norm=jnp.maximum(inf_norm(Einv * Ax), inf_norm(Einv * z)),
        dual=inf_norm(Dinv * (Px + q + Aty)) / c,
        dual_norm=jnp.maximum(jnp.maximum(inf_norm(Dinv * Px), inf_norm(Dinv * Aty)), inf_norm(Dinv * q)) / c,
        prim_s=inf_norm(Ax - z),
        prim_norm_s=jnp.maximum(inf_norm(Ax), inf_norm(z)),
        dual_s=inf_norm(Px + q + Aty),
        dual_norm_s=jnp.maximum(jnp.maximum(inf_norm(Px), inf_norm(Aty)), inf_norm(q)),
    )
    # Duality gap xᵀPx + qᵀx + uᵀy₊ + lᵀy₋ (unscaled: all terms carry 1/c), evaluated as
    # xᵀ(Px + q + Aᵀy) + (u − Ax)ᵀy₊ + (l − Ax)ᵀy₋, the same sum with xᵀPx + qᵀx and the support
    # terms cancelled before rounding (xᵀPx + qᵀx = xᵀ(Px + q + Aᵀy) − (Ax)ᵀy). The first term
    # still rounds at about ε·|x|ᵀ|Px| (the dual residual's own rounding); the support terms no
    # longer round at ε·|uᵀy|. On the peer set in float32 this moved 1e-3 from 95.2 % to 98.4 %
    # with the direct step (docs/qp.md).
    l, u = prob.l, prob.u
    lf, uf = jnp.where(jnp.isfinite(l), l, 0.0), jnp.where(jnp.isfinite(u), u, 0.0)
    xPx, qx = dot("i,i->", x, Px) / c, dot("i,i->", q, x) / c
    supp = (dot("i,i->", uf, jnp.maximum(y, 0.0)) + dot("i,i->", lf, jnp.minimum(y, 0.0))) / c
    gap = (
        dot("i,i->", x, Px + q + Aty)
        + dot("i,i->", uf - Ax, jnp.maximum(y, 0.0))
        + dot("i,i->", lf - Ax, jnp.minimum(y, 0.0))
    ) / c
    out["gap"] = jnp.abs(gap)
    out["gap_norm"] = jnp.maximum(jnp.maximum(jnp.abs(xPx), jnp.abs(qx)), jnp.abs(supp))
    return out


def meets_tolerance(res, s: Settings):
    """SOLVED's test on ``residuals_of``'s (batched or not) figures: the unscaled primal and dual
    residuals within eps_abs + eps_rel·(their norms) (eq. 24) and, with ``check_gap``, the
    duality gap within eps_gap + eps_rel·(its terms' size) (eps_gap None: eps_abs)."""
    ok = (res["prim"] <= s.eps_abs + s.eps_rel * res["prim_norm"]) & (
        res["dual"] <= s.eps_abs + s.eps_rel * res["dual_norm"]
    )
    if s.check_gap:
        eps_gap = s.eps_abs if s.eps_gap is None else s.eps_gap
        ok = ok & (res["gap"] <= eps_gap + s.eps_rel * res["gap_norm"])
    return ok


def _primal_infeasible_cheap(prob, dy, s: Settings):
    """The vector conditions of the primal certificate (eq. 25), O(m): δy ≠ 0, its support
    uᵀδy₊ + lᵀδy₋ < -ε‖δy‖∞ and its signs on one-sided rows (unscaled)."""
    E, l, u = prob.E, prob.l, prob.u
    dyu = E * dy
    nrm = inf_norm(dyu)
    support = jnp.sum(jnp.where(jnp.isfinite(u), u * jnp.maximum(dy, 0.0), 0.0)) + jnp.sum(
        jnp.where(jnp.isfinite(l), l * jnp.minimum(dy, 0.0), 0.0)
    )
    tol = s.eps_prim_inf * nrm
    signs = jnp.all(jnp.where(jnp.isinf(u), dyu <= tol, True) & jnp.where(jnp.isinf(l), dyu >= -tol, True))
    return (nrm > TINY) & (support < -tol) & signs


def _primal_infeasible_product(prob, dy, s: Settings):
    """The primal certificate's matrix condition (eq. 25), one product with Aᵀ: ‖Aᵀδy‖∞ <= ε‖δy‖∞."""
    tol = s.eps_prim_inf * inf_norm(prob.E * dy)
    return inf_norm(rmv(prob.Ab, prob.Ad, dy) / prob.D) <= tol


def primal_infeasible(prob, dy, s: Settings):
    """Certificate δy (eq. 25): ‖Aᵀδy‖∞ <= ε‖δy‖∞ and uᵀδy₊ + lᵀδy₋ < -ε‖δy‖∞ (unscaled)."""
    return _primal_infeasible_cheap(prob, dy, s) & _primal_infeasible_product(prob, dy, s)


def _dual_infeasible_cheap(prob, dx, s: Settings):
    """The conditions of the dual certificate (eq. 26) other than ‖Pδx‖ <= ε‖δx‖: δx ≠ 0,
    qᵀδx < -ε‖δx‖ and Aδx in the recession cone of [l, u] (one product with A, unscaled)."""
    D, E, c, l, u = prob.D, prob.E, prob.c, prob.l, prob.u
    nrm = inf_norm(D * dx)
    tol = s.eps_dual_inf * nrm
    qdx = dot("i,i->", prob.q, dx) / c
    adx = mv(prob.Ab, prob.Ad, dx) / E
    cone = jnp.all(jnp.where(jnp.isfinite(u), adx <= tol, True) & jnp.where(jnp.isfinite(l), adx >= -tol, True))
    return (nrm > TINY) & (qdx < -tol) & cone


def _dual_infeasible_product(prob, dx, s: Settings):
    """The dual certificate's costliest conditions (eq. 26), on δx clipped to the variable bounds'
    recession cone (`iteration._bound_recession`): one product with P, ‖Pδx‖ <= ε‖δx‖, and the
    cheap conditions again (δx ≠ 0, qᵀδx < -ε‖δx‖, Aδx in the cone). A δx that crosses many bounds
    by less than the tolerance each can, through rows with entries in the thousands, fake a
    recession direction of a bounded problem (Maros-Meszaros PRIMALC1: x >= 0, 230 columns, rows of
    ~1,000 against x1's 1); clipped, it no longer descends. An exact certificate clips to itself."""
    D, c = prob.D, prob.c
    dx = jnp.clip(dx, prob.rec_lo, prob.rec_hi)
    small = inf_norm(dot("ij,j->i", prob.P, dx) / D) / c <= s.eps_dual_inf * inf_norm(D * dx)
    return small & _dual_infeasible_cheap(prob, dx, s)


def dual_infeasible(prob, dx, s: Settings):
    """Certificate δx (eq. 26): ‖Pδx‖ <= ε‖δx‖, qᵀδx < -ε‖δx‖, Aδx in the recession cone."""
    return _dual_infeasible_cheap(prob, dx, s) & _dual_infeasible_product(prob, dx, s)


def _certificate(cheap_test, product_test, prob, d, active):
    """A certificate over a batch: ``cheap_test`` (vector conditions) for every element,
    ``product_test`` (the matrix product's condition) only where the active elements pass it."""
    cheap = jax.vmap(cheap_test)(prob, d) & active
    return where_some(cheap, _CERTIFICATE_FRACTION, jax.vmap(product_test), (prob, d), cheap)


def _check_residuals(prob, x1, z1, y1, s: Settings):
    """A termination check's residuals (eq. 24) at the chunk's end, and the residual form's restart:
    what the next chunk's exact r = −(Px + q + Aᵀy) + Aᵀρ(z − Ax) needs from the check's own
    products, (Ax, Px + q + Aᵀy, z − Ax), so that only Aᵀρ(z − Ax) remains to compute once ρ is
    known (``restart_from_check``); None for the plain step."""
    Ab, Ad = prob.Ab, prob.Ad
    ax, px, aty = mv(Ab, Ad, x1), dot("ij,j->i", prob.P, x1), rmv(Ab, Ad, y1)
    res = residuals_of(prob, x1, z1, y1, (ax, px, aty))
    restart = (ax, px + prob.q + aty, z1 - ax) if uses_residual_rhs(s, x1.dtype) else None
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
    pinf = _certificate(
        lambda p, d: _primal_infeasible_cheap(p, d, s),
        lambda p, d: _primal_infeasible_product(p, d, s),
        prob,
        dy,
        active,
    )
    dinf = _certificate(
        lambda p, d: _dual_infeasible_cheap(p, d, s), lambda p, d: _dual_infeasible_product(p, d, s), prob, dx, active
    )
    return res, pinf, dinf, restart


def restart_from_check(prob, restart, rho_vec):
    """The residual form's carried (Ax, r) for the next chunk, from ``check_termination``'s restart at the
    ρ the check chose: one product with Aᵀ instead of ``exact_restart``'s P and two A."""
    ax, grad, w = restart
    return ax, rmv(prob.Ab, prob.Ad, rho_vec * w) - grad
