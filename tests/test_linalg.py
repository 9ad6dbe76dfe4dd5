"""`jaxsmpc.linalg`: the same results as NumPy, and batched factorisations that cannot hang."""

import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmpc import linalg


def _spd(rng, shape, n):
    m = rng.normal(size=shape + (n, n))
    return m @ np.swapaxes(m, -1, -2) + 0.1 * np.eye(n)


@pytest.mark.parametrize("n", [1, 3, 6, 8])
def test_spd_solve_matches_numpy(n):
    rng = np.random.default_rng(n)
    a = _spd(rng, (5, 4), n)
    b, bm = rng.normal(size=(5, 4, n)), rng.normal(size=(5, 4, n, 7))
    x = linalg.spd_solve(jnp.asarray(a), jnp.asarray(b))
    xm = linalg.spd_solve(jnp.asarray(a), jnp.asarray(bm))
    np.testing.assert_allclose(x, np.linalg.solve(a, b[..., None])[..., 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(xm, np.linalg.solve(a, bm), rtol=1e-9, atol=1e-12)


def test_spd_solve_rejects_large_or_non_square():
    with pytest.raises(ValueError, match="n <= 8"):
        linalg.spd_solve(jnp.eye(9), jnp.ones(9))
    with pytest.raises(ValueError, match="rows"):
        linalg.spd_solve(jnp.eye(3), jnp.ones((4, 2)))


def test_cholesky_and_cho_solve_match_numpy_batched_and_under_vmap():
    rng = np.random.default_rng(1)
    k = _spd(rng, (3, 5), 10)
    ref = np.linalg.cholesky(k)
    np.testing.assert_allclose(linalg.cholesky(jnp.asarray(k)), ref, rtol=1e-12, atol=1e-12)
    nested = jax.jit(jax.vmap(jax.vmap(linalg.cholesky)))(jnp.asarray(k))
    np.testing.assert_allclose(nested, ref, rtol=1e-12, atol=1e-12)
    L = linalg.cholesky(jnp.asarray(k))
    b = rng.normal(size=(3, 5, 10))
    np.testing.assert_allclose(
        linalg.cho_solve(L, jnp.asarray(b)), np.linalg.solve(k, b[..., None])[..., 0], rtol=1e-9, atol=1e-12
    )
    # an unbatched right-hand side under vmap (the KKT inverse: cho_solve(L, I))
    inv = jax.jit(jax.vmap(lambda l_: linalg.cho_solve(l_, jnp.eye(10))))(L.reshape(15, 10, 10))
    np.testing.assert_allclose(inv, np.linalg.inv(k).reshape(15, 10, 10), rtol=1e-9, atol=1e-12)
    # not positive definite: NaN (the lower triangle), as jnp.linalg.cholesky
    bad = np.asarray(linalg.cholesky(-jnp.stack([jnp.eye(4)] * 2)))
    assert np.all(np.isnan(bad[:, np.tril_indices(4)[0], np.tril_indices(4)[1]]))


def test_chunked_vmap_equals_vmap():
    x = jnp.arange(200.0)
    empty = jnp.zeros((200, 0, 3))  # MJX's data holds zero-size fields

    def f(a, b):
        return dict(y=a * 2 + b["v"], e=b["e"] + 1.0)

    for size in (200, 192, 64, 7):
        args = (x[:size], dict(v=x[::-1][:size], e=empty[:size]))
        got, want = linalg.chunked_vmap(f, *args, chunk=64), jax.vmap(f)(*args)
        np.testing.assert_array_equal(got["y"], want["y"])
        assert got["e"].shape == (size, 0, 3)


def test_concurrent_batched_factorisations_do_not_hang():
    """Four independent batched factorisations (64 matrices 168 × 168 each) in one jitted function.

    With ``jnp.linalg.cholesky`` and ``jax.scipy.linalg.cho_solve`` this program hung in every run
    on a 2-core CPU (jax 0.10.2: each LAPACK call waits on the pool for its chunks, every pool
    thread in such a wait); `jaxsmpc.linalg` hands LAPACK one matrix at a time and finishes.
    """
    script = textwrap.dedent("""
        import jax, jax.numpy as jnp
        jax.config.update("jax_enable_x64", True)
        from jaxsmpc import linalg
        n, b = 168, 64
        k = jax.random.normal(jax.random.PRNGKey(0), (4, b, n, n))
        K = jnp.einsum("cbij,cbkj->cbik", k, k) + n * jnp.eye(n)
        eye = jnp.broadcast_to(jnp.eye(n), (b, n, n))
        f = jax.jit(lambda K: [linalg.cho_solve(linalg.cholesky(K[i] * (1 + i)), eye) for i in range(4)])
        for _ in range(3):
            out = jax.block_until_ready(f(K))
        err = float(jnp.max(jnp.abs(jnp.einsum("bij,bjk->bik", K[0], out[0]) - jnp.eye(n))))
        print("ok", err)
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    ok, err = r.stdout.split()[-2:]
    assert ok == "ok" and float(err) < 1e-10
