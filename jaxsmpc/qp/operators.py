"""Products with the structured constraint matrix (`BlockRows` block rows + dense rows), norms,
the scaling bounds, and the gather-or-whole helper of the batched ADMM (`jaxsmpc.qp.admm`)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax import lax

from jaxsmpc import linalg


MIN_SCALING = 1e-4
MAX_SCALING = 1e4
RHO_EQ_TOL = 1e-4  # rows with u - l below this (scaled) are treated as equalities
TINY = 1e-30
# Every contraction runs at full working precision. JAX's default for float32 dot products on
# recent GPUs is TF32 (10-bit mantissa, relative rounding ~5e-4), which would put the residuals
# of the termination test, and the residual-form step, at the level of the 1e-3 tolerance.
PRECISION = lax.Precision.HIGHEST


def dot(spec, *operands):
    """``jnp.einsum`` at ``PRECISION``: the one place the solver contracts arrays."""
    return jnp.einsum(spec, *operands, precision=PRECISION)


# ----------------------------------------------------------------------------- structured A
# One problem's A is (blocks (G, r, k), dense (m_d, n)); a dense A is (zeros (1, 0, n), A).


def mv(Ab, Ad, x):
    """A x, (m,)."""
    g, r, k = Ab.shape
    xb = dot("grk,gk->gr", Ab, x.reshape(g, k)).reshape(g * r)
    return jnp.concatenate([xb, dot("ij,j->i", Ad, x)])


def rmv(Ab, Ad, y):
    """Aᵀ y, (n,)."""
    g, r, k = Ab.shape
    yb = y[: g * r].reshape(g, r)
    return dot("grk,gr->gk", Ab, yb).reshape(g * k) + dot("ij,i->j", Ad, y[g * r :])


def gram(Ab, Ad, rho):
    """Aᵀ diag(ρ) A, (n, n): block-diagonal part from the block rows plus the dense rows."""
    g, r, k = Ab.shape
    rb = rho[: g * r].reshape(g, r)
    bk = dot("grk,grj->gkj", Ab, rb[:, :, None] * Ab)
    eye = jnp.eye(g, dtype=Ab.dtype)
    block = (eye[:, None, :, None] * bk[:, :, None, :]).reshape(g * k, g * k)
    return block + dot("ki,kj->ij", Ad, rho[g * r :, None] * Ad)


def scale_rows_cols(Ab, Ad, e, d):
    """diag(e) A diag(d)."""
    g, r, k = Ab.shape
    Ab = e[: g * r].reshape(g, r, 1) * Ab * d.reshape(g, 1, k)
    Ad = e[g * r :, None] * Ad * d[None, :]
    return Ab, Ad


def inf_norm(v):
    return jnp.max(jnp.abs(v), initial=0.0)


def limit(v):
    return jnp.where(v < MIN_SCALING, 1.0, jnp.minimum(v, MAX_SCALING))


def where_some(mask, fraction, fn, args, default):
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
