"""Solution polishing (OSQP, Stellato et al. 2020, Section 5.3): from an ADMM iterate, guess the
active constraints and solve the equality-constrained QP they define, on one scaled problem.

Active set (OSQP's rule): row i is at its lower bound if z_i − l_i < −y_i, at its upper bound if
u_i − z_i < y_i; equality rows are always active (at l or u by the sign of y). With S the active
rows and b their bounds, the polished (x, y_S) solves the reduced KKT system

    [P      A_Sᵀ] [x  ]   [−q ]
    [A_S    0   ] [y_S] = [b_S],   y = 0 off S,

factorised with a small regularisation δ (+δ on the P block, −δ on the active rows) and solved by
a few steps of iterative refinement against the unregularised system, starting from the ADMM
iterate (so the first step is a proximal step centred there). The shapes stay fixed for
the batch: an inactive row keeps its place in the system as the equation y_i = 0. A polished
multiplier with the wrong sign for its bound (a misguessed row) is set to 0, and z is Ax projected
on [l, u], so the residuals a caller computes from (x, z, y) are the polished point's own.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from jaxsmpc import linalg
from jaxsmpc.qp._types import Settings
from jaxsmpc.qp.checks import meets_tolerance, residuals_of
from jaxsmpc.qp.operators import TINY, mv, where_some

# A check polishes the elements that qualify gathered into a batch of at most this share of the
# whole (more: the whole batch), as the certificates' products (`jaxsmpc.qp.checks`).
_POLISH_FRACTION = 0.25
# Active-set guesses per polish (why: docs/design.md#polishing-three-active-set-rounds).
POLISH_ROUNDS = 3


def dense_rows(Ab, Ad):
    """The dense (m, n) constraint matrix of one problem's (blocks (G, r, k), dense (m_d, n))."""
    g, r, k = Ab.shape
    eye = jnp.eye(g, dtype=Ad.dtype)
    full = (eye[:, None, :, None] * Ab[:, :, None, :]).reshape(g * r, g * k)
    return jnp.concatenate([full, Ad], axis=0)


def _reduced_solve(prob, A, x0, y0, zg, yg, s: Settings):
    """One reduced KKT solve on the active set guessed from (zg, yg), refined from (x0, y0)."""
    P, q, l, u, eq = prob.P, prob.q, prob.l, prob.u, prob.eq
    n = q.shape[0]
    dt = q.dtype
    lower = ~eq & (zg - l < -yg)
    upper = ~eq & ~lower & (u - zg < yg)
    act = eq | lower | upper
    b = jnp.where(act, jnp.where(upper | (eq & (yg > 0)), u, l), 0.0)
    sa = act.astype(dt)
    K = jnp.block([[P, A.T * sa[None, :]], [A * sa[:, None], -jnp.diag(1.0 - sa)]])
    reg = jnp.concatenate([jnp.full(n, s.polish_delta, dt), -s.polish_delta * sa])
    # Refinement from (x0, y0): its first step is the regularised solve centred there
    # (δ‖x − x0‖² + δ‖y − y0‖² added to the reduced problem), so where the active rows are
    # dependent (more than n, degenerate) the multipliers keep the ADMM's choice among the many
    # that solve the system, with the signs it found, instead of the smallest.
    v = linalg.refined_solve(
        K + jnp.diag(reg), K, jnp.concatenate([-q, b]), jnp.concatenate([x0, y0 * sa]), s.polish_refine_iter
    )
    return v[:n], jnp.where(act, v[n:], 0.0), lower, upper


def polish(prob, x, z, y, s: Settings):
    """The polished (x, z, y) of one scaled problem from the ADMM iterate (x, z, y), and its
    ``residuals_of``: the best (`_score`) of ``POLISH_ROUNDS`` active-set guesses, the first from
    the iterate (OSQP's rule), each next one by the same rule from the previous solve's Ax and raw
    multipliers (a primal-dual active-set step, which corrects rows the first guess got wrong)."""
    A = dense_rows(prob.Ab, prob.Ad)
    l, u = prob.l, prob.u

    def round_(_, c):
        x0, y0, zg, yg, best = c
        xr, yr, lower, upper = _reduced_solve(prob, A, x0, y0, zg, yg, s)
        ok = jnp.all(jnp.isfinite(xr)) & jnp.all(jnp.isfinite(yr))
        xr, yr = jnp.where(ok, xr, x), jnp.where(ok, yr, y)
        yc = jnp.where(lower, jnp.minimum(yr, 0.0), jnp.where(upper, jnp.maximum(yr, 0.0), yr))
        ax = mv(prob.Ab, prob.Ad, xr)
        zc = jnp.clip(ax, l, u)
        res = residuals_of(prob, xr, zc, yc)
        sc = jnp.where(ok, _score(res, s), jnp.inf)
        take = sc < best[4]
        best = jax.tree.map(lambda a, b: jnp.where(take, a, b), (xr, zc, yc, res, sc), best)
        return xr, yr, ax, yr, best

    res0 = residuals_of(prob, x, z, y)
    best0 = (x, z, y, res0, jnp.asarray(jnp.inf, x.dtype))
    *_, best = lax.fori_loop(0, POLISH_ROUNDS, round_, (x, y, z, y, best0))
    return best[:4]


def _score(res, s: Settings):
    """The largest of the residuals and the gap, each over its tolerance (SOLVED: <= 1)."""
    sc = jnp.maximum(
        res["prim"] / (s.eps_abs + s.eps_rel * res["prim_norm"] + TINY),
        res["dual"] / (s.eps_abs + s.eps_rel * res["dual_norm"] + TINY),
    )
    if s.check_gap:
        eps_gap = s.eps_abs if s.eps_gap is None else s.eps_gap
        sc = jnp.maximum(sc, res["gap"] / (eps_gap + s.eps_rel * res["gap_norm"] + TINY))
    return sc


def batch_polish(prob, x, z, y, res, converged, attempt, s: Settings):
    """Polish the ``attempt`` elements of a batch (leading axis), gathered when few (``where_some``).

    An element takes its polished point when that meets the tolerances (`meets_tolerance`) and
    either the ADMM iterate does not or the polished point's worst residual-to-tolerance ratio is
    no larger. Returns (x, z, y, res, solved): res of the returned points, solved = converged or
    polished to tolerance."""

    def one(pr, x_, z_, y_, r_, c_):
        xp, zp, yp, rp = polish(pr, x_, z_, y_, s)
        ok = meets_tolerance(rp, s)
        take = ok & (~c_ | (_score(rp, s) <= _score(r_, s)))
        pick = lambda a, b: jnp.where(take, a, b)  # noqa: E731
        return pick(xp, x_), pick(zp, z_), pick(yp, y_), {k: pick(rp[k], r_[k]) for k in r_}, ok

    default = (x, z, y, res, jnp.zeros_like(converged))
    out = where_some(attempt, _POLISH_FRACTION, jax.vmap(one), (prob, x, z, y, res, converged), default)
    x, z, y, res, ok = out
    return x, z, y, res, converged | ok
