"""Dense linear algebra for the batched loop that cannot hang jaxlib's CPU LAPACK kernels.

jaxlib 0.10's CPU LAPACK kernels (``potrf``, ``trsm``, ``getrf``, ...) split a batch whose work
exceeds about 2·10⁵ flop into chunks on XLA's intra-op thread pool and block the calling pool
thread until the chunks are done; they do not work on a chunk themselves. When as many such calls
run at once as the pool has threads (XLA runs independent operations concurrently), every thread
waits on chunks no thread is free to run: the process hangs for good with all pool workers in
``ParallelBatchMap``'s ``BlockingCounter::Wait``. Seen here: ``jaxsmpc course --trials 30`` on a
2-core CPU (two ``lapack_dpotrf_ffi`` calls, the two pool threads), and four independent batched
Cholesky factorisations of 64 matrices 168 × 168 in one jitted function, which hung in each of
three runs.
``--xla_cpu_multi_thread_eigen=false`` does not help (the pool is XLA's, not Eigen's matmul pool).
A kernel given a single matrix runs inline on its caller, so it cannot wait on the pool.

So on the CPU backend, `cholesky` and `cho_solve` hand LAPACK one matrix at a time (``lax.map``
over the batch, also under ``vmap``, through ``jax.custom_batching.custom_vmap``); on other
backends they are the batched library calls (cuSOLVER on a GPU). Small symmetric positive definite
systems (`spd_solve`, n ≤ 8: the legs' 3 × 3 JᵀJ, the 6 × 6 wrench maps, the trunk inertia) are
solved by an unrolled Cholesky in plain array operations, with no library call at all, which is
also what a GPU wants for a batch of tiny matrices.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["CPU_CHUNK", "SMALL_N", "cho_solve", "cholesky", "chunked_vmap", "refined_solve", "spd_solve"]

SMALL_N = 8  # `spd_solve` unrolls up to this size
# Batch elements per `chunked_vmap` call on the CPU: MJX's step factorises the 18 × 18 mass matrix
# and the Newton solver's Hessian with jax.scipy's cho_factor (potrf, about n³/3 ≈ 2·10³ flop each),
# so a chunk of 64 stays below the kernels' 2·10⁵-flop split and runs inline.
CPU_CHUNK = 64


def _one_at_a_time(fn):
    """``fn`` of one problem, whose vmap maps ``fn`` over the batch on the CPU (one library call
    per problem) and calls ``fn`` on the whole batch elsewhere."""

    @jax.custom_batching.custom_vmap
    def f(*args):
        return fn(*args)

    @f.def_vmap
    def rule(axis_size, in_batched, *args):
        args = [a if b else jnp.broadcast_to(a, (axis_size,) + a.shape) for a, b in zip(args, in_batched)]
        out = lax.platform_dependent(
            *args,
            cpu=lambda *a: lax.map(lambda t: f(*t), tuple(a)),
            default=fn,
        )
        return out, True

    return f


_chol = _one_at_a_time(jnp.linalg.cholesky)
_cho_solve = _one_at_a_time(lambda L, b: jax.scipy.linalg.cho_solve((L, True), b))


def _batched(fn, *args):
    """Apply the one-problem ``fn`` over the leading axes the first argument has beyond 2."""
    lead = args[0].shape[:-2]
    if not lead:
        return fn(*args)
    flat = [a.reshape((-1,) + a.shape[len(lead) :]) for a in args]
    out = jax.vmap(fn)(*flat)
    return out.reshape(lead + out.shape[1:])


def cholesky(a: jax.Array) -> jax.Array:
    """Lower Cholesky factor of the symmetric positive definite ``a`` (..., n, n) (its lower
    triangle is used after symmetrising, as ``jnp.linalg.cholesky``); NaN where it fails."""
    return _batched(_chol, a)


def cho_solve(L: jax.Array, b: jax.Array) -> jax.Array:
    """Solve (L Lᵀ) x = b for x, with L (..., n, n) from `cholesky` and b (..., n, k) or (..., n)
    with the same leading axes."""
    vec = b.ndim == L.ndim - 1
    x = _batched(_cho_solve, L, b[..., None] if vec else b)
    return x[..., 0] if vec else x


def _refined_one(a_reg, a, b, x0, refine: int):
    """(also called on a batch, off the CPU: every operation here batches)"""
    lu = jax.scipy.linalg.lu_factor(a_reg)

    def step(_, x):
        r = b - jnp.einsum("...ij,...j->...i", a, x, precision=lax.Precision.HIGHEST)
        return x + jax.scipy.linalg.lu_solve(lu, r[..., None])[..., 0]

    return lax.fori_loop(0, refine + 1, step, x0)


@functools.lru_cache(maxsize=None)
def _refined(refine: int):
    return _one_at_a_time(lambda a_reg, a, b, x0: _refined_one(a_reg, a, b, x0, refine))


def refined_solve(a_reg: jax.Array, a: jax.Array, b: jax.Array, x0: jax.Array, refine: int) -> jax.Array:
    """Solve a x = b, a (..., n, n) square (indefinite or singular allowed), b and x0 (..., n), by
    ``refine`` + 1 steps of iterative refinement from x0, x ← x + a_reg⁻¹(b − a x), with the LU
    factor (partial pivoting) of the nearby, regular ``a_reg``. Where a is singular the steps
    leave x0's component in its null space as it is. On the CPU one matrix at a time, as `cholesky`."""
    return _batched(_refined(refine), a_reg, a, b, x0)


def chunked_vmap(fn, *args, chunk: int = CPU_CHUNK):
    """``jax.vmap(fn)(*args)`` over the leading axis; on the CPU backend in consecutive chunks of
    at most ``chunk`` elements (a ``lax.map`` over vmapped chunks), so that library calls inside
    ``fn`` that this module cannot reach (MJX's Cholesky factorisations) never see a batch large
    enough to be split on the thread pool. The same results either way."""
    size = jax.tree.leaves(args)[0].shape[0]
    if jax.default_backend() != "cpu" or size <= chunk:
        return jax.vmap(fn)(*args)
    full, rest = divmod(size, chunk)
    # explicit shapes (MJX's data holds zero-size fields, which a -1 reshape cannot split)
    head = jax.tree.map(lambda a: a[: full * chunk].reshape((full, chunk) + a.shape[1:]), args)
    out = lax.map(lambda a: jax.vmap(fn)(*a), head)
    out = jax.tree.map(lambda a: a.reshape((full * chunk,) + a.shape[2:]), out)
    if rest:
        tail = jax.vmap(fn)(*jax.tree.map(lambda a: a[full * chunk :], args))
        out = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), out, tail)
    return out


def spd_solve(a: jax.Array, b: jax.Array) -> jax.Array:
    """Solve a x = b for a small symmetric positive definite ``a`` (..., n, n), n ≤ `SMALL_N`
    (its lower triangle is read), and b (..., n) or (..., n, k) (leading axes broadcast), by an
    unrolled Cholesky factorisation and two substitutions in plain array operations (no LAPACK
    call)."""
    n = a.shape[-1]
    if a.shape[-2] != n or not 1 <= n <= SMALL_N:
        raise ValueError(f"spd_solve: a must be (..., n, n) with 1 <= n <= {SMALL_N}, got {a.shape}")
    vec = b.ndim == a.ndim - 1 or (b.ndim == 1)
    bb = b[..., None] if vec else b
    if bb.shape[-2] != n:
        raise ValueError(f"spd_solve: b must have {n} rows, got shape {b.shape}")
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = a[..., j, j] - sum((L[j][k] * L[j][k] for k in range(j)), jnp.zeros_like(a[..., j, j]))
        L[j][j] = jnp.sqrt(d)
        for i in range(j + 1, n):
            s = a[..., i, j] - sum((L[i][k] * L[j][k] for k in range(j)), jnp.zeros_like(a[..., i, j]))
            L[i][j] = s / L[j][j]
    # forward: L w = b; back: Lᵀ x = w  (rows of bb: (..., k))
    w = [None] * n
    for i in range(n):
        s = bb[..., i, :] - sum((L[i][k][..., None] * w[k] for k in range(i)), jnp.zeros_like(bb[..., i, :]))
        w[i] = s / L[i][i][..., None]
    x = [None] * n
    for i in reversed(range(n)):
        s = w[i] - sum((L[k][i][..., None] * x[k] for k in range(i + 1, n)), jnp.zeros_like(w[i]))
        x[i] = s / L[i][i][..., None]
    out = jnp.stack(x, axis=-2)
    return out[..., 0] if vec else out


def tree_where(mask: jax.Array, a, b):
    """Elementwise ``where(mask, a, b)`` over two pytrees of batched arrays whose leading axes are
    ``mask``'s: the masked update of a batch in which some elements are done (frozen) and others not."""
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)), x, y), a, b)
