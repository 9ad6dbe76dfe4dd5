"""Shape buckets for standalone use: problems of different sizes padded to one (n, m), so that a set
of small QPs compiles `solve` once per bucket instead of once per shape.

A padded problem has the original variables and rows first; each added variable j gets
P_jj = 1, q_j = 0 and no row (its optimum is x_j = 0, its multiplier-free dual residual is x_j),
each added row is all zeros with bounds (−inf, inf) (a free row: y = 0). The original block of
the solution is the solution of the original problem, and its residuals are the padded ones,
so the tolerances mean what they meant. `bucket` rounds a shape up to the next power of two
(at least 8), so sizes 5-8, 9-16, ... share one program. Dense A only.
"""

from __future__ import annotations

import numpy as np

from jaxsmpc.qp._types import Solution


def bucket(n: int, m: int, smallest: int = 8) -> tuple[int, int]:
    """(n, m) rounded up to powers of two, at least ``smallest`` each."""
    up = lambda k: max(smallest, 1 << max(0, int(k) - 1).bit_length())  # noqa: E731
    return up(n), up(m)


def pad(P, q, A, l, u, n: int, m: int):
    """One problem (NumPy or JAX arrays, no batch axis) padded to n variables and m rows.

    Raises ValueError naming the shape if the problem is larger than (n, m)."""
    P, q, A, l, u = (np.asarray(a) for a in (P, q, A, l, u))
    n0, m0 = q.shape[-1], l.shape[-1]
    if P.shape != (n0, n0) or A.shape != (m0, n0) or u.shape != (m0,):
        raise ValueError(
            f"pad: shapes P {P.shape}, q {q.shape}, A {A.shape}, l {l.shape}, u {u.shape} do not "
            "form one problem (P (n, n), q (n,), A (m, n), l and u (m,))"
        )
    if n0 > n or m0 > m:
        raise ValueError(f"pad: the problem has n = {n0}, m = {m0}; pad_to (n, m) = ({n}, {m}) must be at least that")
    Pp = np.zeros((n, n), P.dtype)
    Pp[:n0, :n0] = P
    Pp[np.arange(n0, n), np.arange(n0, n)] = 1.0
    Ap = np.zeros((m, n), A.dtype)
    Ap[:m0, :n0] = A
    lp = np.full(m, -np.inf, l.dtype)
    up = np.full(m, np.inf, u.dtype)
    lp[:m0], up[:m0] = l, u
    return Pp, np.r_[q, np.zeros(n - n0, q.dtype)], Ap, lp, up


def unpad(sol: Solution, n0: int, m0: int) -> Solution:
    """The original problem's part of a padded problem's `Solution` (the trailing axis of x is
    cut to n0, those of y and z to m0; a batch axis in front is kept)."""
    return sol._replace(x=sol.x[..., :n0], y=sol.y[..., :m0], z=sol.z[..., :m0])


def solve_padded(problems, settings=None, smallest: int = 8):
    """Solve a list of problems [(P, q, A, l, u), ...] of any shapes, one `solve` per bucket (a
    batch of the problems that share it); returns their Solutions in the input order."""
    import jax.numpy as jnp

    from jaxsmpc.qp.admm import solve

    groups: dict[tuple[int, int], list[int]] = {}
    for i, (_, q, _, l, _) in enumerate(problems):
        groups.setdefault(bucket(np.shape(q)[-1], np.shape(l)[-1], smallest), []).append(i)
    out: list = [None] * len(problems)
    for (n, m), idx in groups.items():
        padded = [pad(*problems[i], n, m) for i in idx]
        stack = [jnp.asarray(np.stack([p[j] for p in padded])) for j in range(5)]
        sol = solve(*stack, settings=settings)
        for k, i in enumerate(idx):
            one = Solution(*(np.asarray(f)[k] for f in sol))
            out[i] = unpad(one, np.shape(problems[i][1])[-1], np.shape(problems[i][3])[-1])
    return out
