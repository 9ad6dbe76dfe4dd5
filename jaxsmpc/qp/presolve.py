"""Parallel rows merged into one two-sided row before the ADMM, and the multipliers split back.

Rows that are multiples of each other (a_i = α_i·a_r, duplicates, or a pair a x <= b, −a x <= −b + w
that encloses a thin slab) bound the same quantity a_r x. The ADMM treats each as a separate
constraint and converges slowly on such pairs (the near-infeasible slabs of
`jaxsmpc.qp.hard_problems`), and polishing cannot guess which of two nearly coincident bounds is
active. So each class of parallel rows of the dense part of A keeps one representative r, the row
of the largest norm, with the intersection of the class's bounds mapped to a_r x; the other rows
become free (±inf bounds: the ADMM then gives them y = 0 and ρ_min). Afterwards the
representative's multiplier goes to the row whose bound is the active one, scaled by 1/α_i,
which leaves Aᵀy and the duality gap as they are. Since |α_i| <= 1 against the representative,
a row's violation is at most the representative's, so the residual test stays honest.

Rows count as parallel when their unit vectors agree to 1e-13 in every entry (±); the merge is
done on one problem's unscaled data, in the working precision.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsmpc.qp.operators import dot

_COSINE = 1.0 - 1e-10  # candidates by the cosine, then confirmed entry by entry
_SAME = 1e-13


def merge_parallel_rows(Ad, l, u):
    """(l, u) of the dense rows with each parallel class merged onto its representative, and what
    `split_multipliers` needs: (rep, alpha, lo, hi), lo/hi each row's bounds mapped to a_rep x."""
    m = Ad.shape[0]
    idx = jnp.arange(m)
    nrm = jnp.sqrt(dot("ij,ij->i", Ad, Ad))
    unit = Ad / jnp.where(nrm > 0, nrm, 1.0)[:, None]
    C = dot("ij,kj->ik", unit, unit)
    cand = (jnp.abs(C) > _COSINE) & (nrm[:, None] > 0) & (nrm[None, :] > 0)
    rep = jnp.argmax(jnp.where(cand, nrm[None, :], -1.0), axis=1)  # the largest norm, first on ties
    sign = jnp.sign(C[idx, rep])
    same = jnp.max(jnp.abs(unit - sign[:, None] * unit[rep]), axis=1) <= _SAME
    rep = jnp.where((nrm > 0) & same, rep, idx)
    rep = jnp.where(rep[rep] == rep, rep, idx)  # only onto rows that represent themselves
    alpha = jnp.where(rep == idx, 1.0, sign * nrm / jnp.where(nrm[rep] > 0, nrm[rep], 1.0))
    lo = jnp.where(alpha > 0, l / alpha, u / alpha)
    hi = jnp.where(alpha > 0, u / alpha, l / alpha)
    L = jnp.full(m, -jnp.inf, l.dtype).at[rep].max(lo)
    U = jnp.full(m, jnp.inf, u.dtype).at[rep].min(hi)
    # bounds that cross by rounding only (a duplicated equality) meet
    U = jnp.where((L > U) & (L - U <= 1e-12 * (1.0 + jnp.abs(L))), L, U)
    own = rep == idx
    return jnp.where(own, L, -jnp.inf), jnp.where(own, U, jnp.inf), (rep, alpha, lo, hi)


def split_multipliers(y, info):
    """Multipliers of the original dense rows from those of the merged ones: each representative's
    y_r to the first row of its class whose mapped bound is the active one (y_r > 0: the upper,
    < 0: the lower), as y_r/α_i; 0 elsewhere."""
    rep, alpha, lo, hi = info
    m = y.shape[0]
    idx = jnp.arange(m)
    L = jnp.full(m, -jnp.inf, y.dtype).at[rep].max(lo)
    U = jnp.full(m, jnp.inf, y.dtype).at[rep].min(hi)
    yr = y[rep]
    cand = ((yr > 0) & (hi <= U[rep])) | ((yr < 0) & (lo >= L[rep]))  # the rows that set the bound
    first = jnp.full(m, m).at[rep].min(jnp.where(cand, idx, m))
    chosen = cand & (first[rep] == idx)
    return jnp.where(chosen, yr / alpha, 0.0)
