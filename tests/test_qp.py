"""The batched ADMM QP solver against clarabel, its NumPy reference and its own contracts."""

import dataclasses

import clarabel
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

from jaxsmpc.qp import BlockRows, Settings, Solution, Status, solve
from jaxsmpc.qp import reference
from jaxsmpc.qp.problems import hyq_like_batch, random_qp

# The plain ADMM test (no gap check, no polishing), which the NumPy reference follows step by step.
TIGHT = Settings(eps_abs=1e-9, eps_rel=1e-9, max_iter=20000, check_gap=False, polish=False)


def clarabel_solve(P, q, A, l, u):
    """Reference solution of l <= Ax <= u by clarabel (equalities as a zero cone)."""
    eq = l == u
    lo = np.isfinite(l) & ~eq
    up = np.isfinite(u) & ~eq
    M = np.vstack([A[eq], A[up], -A[lo]])
    b = np.concatenate([u[eq], u[up], -l[lo]])
    cones = [clarabel.ZeroConeT(int(eq.sum())), clarabel.NonnegativeConeT(int(up.sum() + lo.sum()))]
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = 1e-10
    sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(P)), q, sp.csc_matrix(M), b, cones, st).solve()
    assert str(sol.status) == "Solved"
    return np.array(sol.x), sol.obj_val


@pytest.fixture(scope="module")
def random_batch():
    rng = np.random.default_rng(7)
    probs = [random_qp(rng, 20, 40, n_eq=5, active=0.6) for _ in range(6)]
    return [np.stack(a) for a in zip(*probs)]


@pytest.fixture(scope="module")
def random_solution(random_batch):
    P, q, A, l, u, _, _ = random_batch
    return solve(P, q, A, l, u, settings=TIGHT)


def test_settings_reject_out_of_range_values():
    with pytest.raises(ValueError, match="eps_abs"):
        Settings(eps_abs=-1e-3)
    with pytest.raises(ValueError, match="alpha"):
        Settings(alpha=2.5)
    with pytest.raises(ValueError, match="max_iter"):
        Settings(max_iter=0)
    with pytest.raises(ValueError, match="kkt_solver"):
        Settings(kkt_solver="lu")
    with pytest.raises(ValueError, match="refactor_fraction"):
        Settings(refactor_fraction=0.0)
    with pytest.raises(ValueError, match=r"compact_fraction = 1.5 is out of range: must be in \(0, 1\]"):
        Settings(compact_fraction=1.5)
    with pytest.raises(ValueError, match=r"group_size = -1 is out of range: must be an integer >= 0"):
        Settings(group_size=-1)
    with pytest.raises(ValueError, match="compact_levels"):
        Settings(compact_levels=0)
    with pytest.raises(ValueError, match="adaptive_rho_interval"):
        Settings(adaptive_rho_interval=25)  # not a multiple of check_every = 10


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="^l has shape"):
        solve(np.eye(3), np.zeros(3), np.ones((2, 3)), np.zeros(4), np.ones(2))


def test_matches_clarabel_with_equalities_and_many_active_rows(random_batch, random_solution):
    P, q, A, l, u, x_star, _ = random_batch
    sol = random_solution
    assert sol.x.shape == (6, 20) and sol.status.shape == (6,)
    assert np.all(np.asarray(sol.status) == Status.SOLVED)
    active = np.isclose(A @ x_star[..., None], u[..., None], atol=1e-12) | np.isclose(
        A @ x_star[..., None], l[..., None], atol=1e-12
    )
    assert active.sum() >= 6 * 20  # many active rows (equalities + active inequalities)
    for i in range(6):
        xc, obj = clarabel_solve(P[i], q[i], A[i], l[i], u[i])
        np.testing.assert_allclose(sol.x[i], xc, atol=1e-6)
        np.testing.assert_allclose(sol.x[i], x_star[i], atol=1e-6)
        np.testing.assert_allclose(sol.objective[i], obj, rtol=1e-7, atol=1e-7)
    # KKT: stationarity with the returned multipliers and feasibility
    stat = np.einsum("bij,bj->bi", P, sol.x) + q + np.einsum("bji,bj->bi", A, sol.y)
    assert np.abs(stat).max() < 1e-6
    assert np.all(np.asarray(sol.prim_res) < 1e-8) and np.all(np.asarray(sol.dual_res) < 1e-8)


def test_float32_inputs_solve_in_float32(random_batch, random_solution):
    P, q, A, l, u, x_star, _ = random_batch
    f32 = [jnp.asarray(a, jnp.float32) for a in (P, q, A, l, u)]
    sol = solve(*f32, settings=Settings(eps_abs=1e-5, eps_rel=1e-5))
    assert sol.x.dtype == jnp.float32 and sol.y.dtype == jnp.float32
    assert np.all(np.asarray(sol.status) == Status.SOLVED)
    np.testing.assert_allclose(sol.x, x_star, atol=2e-3 * (1 + np.abs(x_star).max()))


def test_numpy_reference_takes_the_same_path(random_batch, random_solution):
    P, q, A, l, u, _, _ = random_batch
    x, y, z, iters, ok = reference.solve(P[0], q[0], A[0], l[0], u[0], eps_abs=1e-9, eps_rel=1e-9, max_iter=20000)
    assert ok
    assert iters == int(random_solution.iterations[0])
    np.testing.assert_allclose(x, random_solution.x[0], atol=1e-8)
    np.testing.assert_allclose(y, random_solution.y[0], atol=1e-8)


def _infeasible_and_unbounded(n=4, m=3):
    """Same-shape problems: (primal infeasible) x0 >= 1 and x0 <= 0; (dual infeasible) P = 0,
    q = -1 on a direction no row bounds; (l > u) an empty box."""
    P = np.eye(n)
    A = np.zeros((m, n))
    A[0, 0] = A[1, 0] = 1.0
    A[2, 1] = 1.0
    lo = np.array([1.0, -np.inf, -1.0])
    up = np.array([np.inf, 0.0, 1.0])
    pinf = (P, np.ones(n), A, lo, up)
    Pz = np.zeros((n, n))
    Pz[1, 1] = 1.0
    q = np.array([0.0, 0.0, -1.0, 0.0])  # x2 unbounded below in cost, no row touches x2
    dinf = (Pz, q, A, np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0]))
    empty = (P, np.ones(n), A, np.array([0.0, -1.0, 2.0]), np.array([1.0, 1.0, 1.0]))
    return pinf, dinf, empty


def test_infeasible_and_unbounded_are_flagged():
    pinf, dinf, empty = _infeasible_and_unbounded()
    s = Settings(eps_abs=1e-6, eps_rel=1e-6)
    # merged (the default), x0 >= 1 and x0 <= 0 are one row with l > u; kept apart, the ADMM finds
    # the certificate
    assert int(solve(*pinf, settings=s).status) == Status.PRIMAL_INFEASIBLE
    r = solve(*pinf, settings=dataclasses.replace(s, merge_parallel_rows=False))
    assert int(r.status) == Status.PRIMAL_INFEASIBLE
    # the certificate: Aᵀy ≈ 0 and uᵀy₊ + lᵀy₋ < 0
    A, lo, up = pinf[2], pinf[3], pinf[4]
    yc = np.asarray(r.y) / np.abs(np.asarray(r.y)).max()
    assert np.abs(A.T @ yc).max() < 1e-4
    support = np.sum(np.where(np.isfinite(up), up, 0) * np.maximum(yc, 0)) + np.sum(
        np.where(np.isfinite(lo), lo, 0) * np.minimum(yc, 0)
    )
    assert support < -0.1
    r = solve(*dinf, settings=s)
    assert int(r.status) == Status.DUAL_INFEASIBLE
    xc = np.asarray(r.x) / np.abs(np.asarray(r.x)).max()
    assert abs(xc[2]) == pytest.approx(1.0) and dinf[1] @ xc < 0
    assert int(solve(*empty, settings=s).status) == Status.PRIMAL_INFEASIBLE


def test_mixed_batch_keeps_each_problem_its_own_outcome():
    rng = np.random.default_rng(3)
    feas = [random_qp(rng, 4, 3, n_eq=1, active=0.5)[:5] for _ in range(2)]
    pinf, dinf, empty = _infeasible_and_unbounded()
    nan = list(feas[0])
    nan[1] = nan[1].copy()
    nan[1][2] = np.nan
    inf_P = list(feas[1])
    inf_P[0] = inf_P[0].copy()
    inf_P[0][0, 0] = np.inf
    batch = [feas[0], pinf, feas[1], dinf, nan, empty, inf_P]
    stacked = [np.stack(a) for a in zip(*batch)]
    r = solve(*stacked, settings=TIGHT)
    expect = [
        Status.SOLVED,
        Status.PRIMAL_INFEASIBLE,
        Status.SOLVED,
        Status.DUAL_INFEASIBLE,
        Status.NON_FINITE,
        Status.PRIMAL_INFEASIBLE,
        Status.NON_FINITE,
    ]
    assert list(np.asarray(r.status)) == expect
    for i in (0, 2):
        alone = solve(*batch[i], settings=TIGHT)
        np.testing.assert_allclose(r.x[i], alone.x, atol=1e-9)
        assert int(r.iterations[i]) == int(alone.iterations)
    assert np.all(np.isnan(np.asarray(r.x[4]))) and np.all(np.isfinite(np.asarray(r.x)[[0, 2]]))
    # the tail on a compacted batch (2 of 7: the two feasible problems run longest) is the same solve
    compact = solve(*stacked, settings=dataclasses.replace(TIGHT, compact_fraction=2 / 7))
    for a, b in zip(compact, r):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_compacted_tail_gives_the_same_iterates():
    """compact_fraction < 1: once at most ⌈f·B⌉ elements run, they iterate on alone as a smaller
    batch (a second while loop); every output is bit-identical to the one-loop solve, also with
    refactor_fraction (whose share then applies to the smaller batch) and warm ρ."""
    P, q, A, l, u = hyq_like_batch(jax.random.key(2), 8)
    s = Settings(eps_abs=1e-6, eps_rel=1e-6, polish=False)
    full = solve(P, q, A, l, u, settings=s)
    assert len(set(np.asarray(full.iterations).tolist())) > 2  # a tail to compact
    sc = dataclasses.replace(s, compact_fraction=0.25)
    jaxpr = str(jax.make_jaxpr(lambda *a: solve(*a, settings=sc))(P, q, A, l, u))
    assert (
        jaxpr.count(" while[")
        == str(jax.make_jaxpr(lambda *a: solve(*a, settings=s))(P, q, A, l, u)).count(" while[") + 1
    )
    for a, b in zip(solve(P, q, A, l, u, settings=sc), full):
        np.testing.assert_array_equal(a, b)
    # three levels: batches of 8, 4, 2 and 1
    s3 = dataclasses.replace(s, compact_fraction=0.5, compact_levels=3)
    assert (
        str(jax.make_jaxpr(lambda *a: solve(*a, settings=s3))(P, q, A, l, u)).count(" while[")
        == jaxpr.count(" while[") + 2
    )
    for a, b in zip(solve(P, q, A, l, u, settings=s3), full):
        np.testing.assert_array_equal(a, b)
    sr = dataclasses.replace(s, refactor_fraction=0.25)
    for a, b in zip(
        solve(P, q, A, l, u, settings=dataclasses.replace(sr, compact_fraction=0.25)), solve(P, q, A, l, u, settings=sr)
    ):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_groups_give_the_same_iterates():
    """group_size: the batch solved as consecutive groups (the last one padded) gives every element
    the iteration it gets in the whole batch, with a warm start (x, y, z, ρ), warm ρ and a
    compacted tail inside each group."""
    P, q, A, l, u = hyq_like_batch(jax.random.key(3), 7)
    s = Settings(eps_abs=1e-6, eps_rel=1e-6, warm_rho=True, compact_fraction=0.5, polish=False)
    first = solve(P, q, A, l, u, settings=s)
    q2 = q + 1e-3 * jax.random.normal(jax.random.key(4), q.shape, q.dtype)
    ws = (first.x, first.y, first.z, first.rho)
    whole = solve(P, q2, A, l, u, settings=s, warm_start=ws)
    assert len(set(np.asarray(whole.iterations).tolist())) > 1
    for k in (1, 3, 7, 9):  # 7 groups, 3 with one padded element, one group, more than the batch
        r = solve(P, q2, A, l, u, settings=dataclasses.replace(s, group_size=k), warm_start=ws)
        np.testing.assert_array_equal(r.iterations, whole.iterations)
        np.testing.assert_array_equal(r.status, whole.status)
        np.testing.assert_array_equal(r.refactorizations, whole.refactorizations)
        for a, b in ((r.x, whole.x), (r.y, whole.y), (r.z, whole.z), (r.rho, whole.rho)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)

    def scans(k):
        sk = dataclasses.replace(s, group_size=k)
        return str(jax.make_jaxpr(lambda *a: solve(*a, settings=sk, warm_start=ws))(P, q2, A, l, u)).count(" scan[")

    assert scans(3) == scans(0) + 1 and scans(9) == scans(0)  # groups one after the other in a scan
    # a NaN element stays contained within its group
    Pn = np.asarray(P).copy()
    Pn[4, 0, 0] = np.nan
    r = solve(Pn, q2, A, l, u, settings=dataclasses.replace(s, group_size=3), warm_start=ws)
    assert np.asarray(r.status).tolist() == [Status.NON_FINITE if i == 4 else Status.SOLVED for i in range(7)]
    np.testing.assert_allclose(np.asarray(r.x)[3], np.asarray(whole.x)[3], rtol=0, atol=1e-12)


def test_jit_and_vmap_agree_with_the_batched_call(random_batch, random_solution):
    P, q, A, l, u, _, _ = random_batch
    f = jax.jit(jax.vmap(lambda *a: solve(*a, settings=TIGHT)))
    r = f(P, q, A, l, u)
    assert isinstance(r, Solution)
    np.testing.assert_allclose(r.x, random_solution.x, atol=1e-9)
    np.testing.assert_array_equal(r.status, random_solution.status)


def test_warm_start_cuts_iterations(random_batch):
    P, q, A, l, u, _, _ = random_batch
    s = Settings(eps_abs=1e-6, eps_rel=1e-6, check_every=5, polish=False)  # the ADMM's own warm start
    cold = solve(P, q, A, l, u, settings=s)
    q2 = q + 1e-3 * np.random.default_rng(0).standard_normal(q.shape)
    cold2 = solve(P, q2, A, l, u, settings=s)
    warm2 = solve(P, q2, A, l, u, settings=s, warm_start=cold)
    assert np.all(np.asarray(warm2.status) == Status.SOLVED)
    assert np.all(np.asarray(warm2.iterations) < np.asarray(cold2.iterations))
    np.testing.assert_allclose(warm2.x, cold2.x, atol=1e-4)
    # a tuple (x, y) works too, and NaN in a warm start is ignored
    xw = np.asarray(cold.x).copy()
    xw[1, 0] = np.nan
    r = solve(P, q2, A, l, u, settings=s, warm_start=(xw, cold.y))
    assert np.all(np.asarray(r.status) == Status.SOLVED)


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_refactor_fraction_moves_work_but_not_the_iterates():
    """refactor_fraction < 1: a check where at most ⌈f·B⌉ elements change ρ factorises only those
    (gathered), one with more the whole batch; every change takes effect at its check, so every
    output is bit-identical to f = 1 (the default), for caps that some checks exceed and some not."""
    P, q, A, l, u = hyq_like_batch(jax.random.key(1), 8)
    s = Settings(eps_abs=1e-6, eps_rel=1e-6, polish=False)
    full = solve(P, q, A, l, u, settings=s)
    tight = solve(P, q, A, l, u, settings=TIGHT)
    assert np.all(np.asarray(full.status) == Status.SOLVED)
    np.testing.assert_allclose(full.objective, tight.objective, rtol=1e-5)
    # every element changed ρ at least once (27 changes in all when written)
    assert np.all(np.asarray(full.refactorizations) > 1)
    for f in (1 / 8, 1 / 4, 1 / 2):
        r = solve(P, q, A, l, u, settings=dataclasses.replace(s, refactor_fraction=f))
        for a, b in zip(r, full):
            np.testing.assert_array_equal(a, b)
    # the same with a compacted tail (each loop's own cap), as in control.FAST_QP
    sc = dataclasses.replace(s, compact_fraction=0.5, compact_levels=2)
    for a, b in zip(
        solve(P, q, A, l, u, settings=dataclasses.replace(sc, refactor_fraction=1 / 4)),
        solve(P, q, A, l, u, settings=sc),
    ):
        np.testing.assert_array_equal(a, b)
    # adaptive_rho_interval: ρ changes only at multiples of it, so per element at most one a period
    lazy = solve(P, q, A, l, u, settings=Settings(eps_abs=1e-6, eps_rel=1e-6, adaptive_rho_interval=100, polish=False))
    assert np.all(np.asarray(lazy.status) == Status.SOLVED)
    np.testing.assert_allclose(lazy.objective, tight.objective, rtol=1e-5)
    assert np.all(np.asarray(lazy.refactorizations) - 1 <= np.asarray(lazy.iterations) // 100)
    assert np.any(np.asarray(lazy.refactorizations) < np.asarray(full.refactorizations))


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_warm_rho_starts_from_the_given_rho():
    """Settings.warm_rho: a (x, y, z, ρ) warm start from a solve of a nearby problem starts at its
    ρ, so the re-solve changes ρ less often; without the option the 4th element is ignored."""
    P, q, A, l, u = hyq_like_batch(jax.random.key(1), 8)
    s = Settings(eps_abs=1e-6, eps_rel=1e-6, polish=False)
    first = solve(P, q, A, l, u, settings=s)
    assert np.all(np.asarray(first.rho) != s.rho)  # every element moved its ρ
    q2 = q * 1.05  # the next "tick": a nearby problem
    ws3 = (first.x, first.y, first.z)
    ws4 = ws3 + (first.rho,)
    plain = solve(P, q2, A, l, u, settings=s, warm_start=ws3)
    ignored = solve(P, q2, A, l, u, settings=s, warm_start=ws4)
    np.testing.assert_array_equal(ignored.x, plain.x)
    warm = solve(P, q2, A, l, u, settings=dataclasses.replace(s, warm_rho=True), warm_start=ws4)
    assert np.all(np.asarray(warm.status) == Status.SOLVED)
    np.testing.assert_allclose(warm.objective, plain.objective, rtol=1e-5)
    assert np.sum(warm.refactorizations) < np.sum(plain.refactorizations)
    # a bad ρ falls back to Settings.rho (the same start as without a ρ)
    bad = solve(
        P, q2, A, l, u, settings=dataclasses.replace(s, warm_rho=True), warm_start=ws3 + (jnp.full(8, jnp.nan),)
    )
    np.testing.assert_array_equal(bad.x, plain.x)


@pytest.fixture(scope="module")
def hyq_batch():
    return hyq_like_batch(jax.random.key(1), 3)


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_block_rows_match_the_dense_path(hyq_batch):
    P, q, A, l, u = hyq_batch
    assert A.blocks.shape == (3, 48, 5, 3) and A.dense.shape == (3, 48, 144)
    dense = A.todense()
    assert dense.shape == (3, 288, 144) == A.shape
    # group g's rows touch only its 3 variables
    g = 7
    np.testing.assert_array_equal(dense[0, 5 * g : 5 * g + 5, 3 * g : 3 * g + 3], A.blocks[0, g])
    assert np.all(np.asarray(dense[0, 5 * g : 5 * g + 5, : 3 * g]) == 0)
    s = Settings(eps_abs=1e-6, eps_rel=1e-6)
    rb = solve(P, q, A, l, u, settings=s)
    rd = solve(P, q, dense, l, u, settings=s)
    assert np.all(np.asarray(rb.status) == Status.SOLVED)
    np.testing.assert_array_equal(rb.iterations, rd.iterations)
    np.testing.assert_allclose(rb.x, rd.x, atol=1e-7 * float(np.abs(rd.x).max()))
    np.testing.assert_allclose(rb.y, rd.y, atol=1e-9)


def test_check_restarts_the_residual_from_its_own_products_at_any_rho(hyq_batch):
    """`check_termination` gives what the residuals and the certificates give alone, and its restart gives
    the residual form's exact (Ax, r) at whatever ρ the check picks, with free and equality rows
    present (float64)."""
    from jaxsmpc.qp import checks, iteration

    P, q, A, l, u = hyq_batch
    l, u = np.array(l[0]), np.array(u[0])
    l[3], u[3] = -np.inf, np.inf  # a free row
    l[7] = u[7] = 0.5 * (l[7] + u[7]) if np.isfinite(l[7] + u[7]) else 0.0  # an equality row
    s = Settings(kkt_solver="inverse", residual_rhs=True)
    prob, _, _ = iteration.setup_problem(P[0], q[0], A.blocks[0], A.dense[0], jnp.asarray(l), jnp.asarray(u), s)
    assert bool(prob.free[3]) and bool(prob.eq[7])
    rng = np.random.default_rng(5)
    x, dx = (jnp.asarray(rng.normal(size=q.shape[1:])) for _ in range(2))
    z = jnp.clip(jnp.asarray(rng.normal(size=l.shape)), prob.l, prob.u)
    y, dy = (jnp.asarray(rng.normal(size=l.shape)) for _ in range(2))
    res, pinf, dinf, restart = checks.check_termination(prob, x, z, y, dx, dy, s)
    alone = checks.residuals_of(prob, x, z, y)
    for key, v in alone.items():
        assert float(res[key]) == pytest.approx(float(v), rel=1e-12, abs=1e-14), key
    assert bool(pinf) == bool(checks.primal_infeasible(prob, dy, s))
    assert bool(dinf) == bool(checks.dual_infeasible(prob, dx, s))
    for rho in (0.1, 37.0):
        rv = iteration.rho_vector(prob, rho, s)
        ax, r = checks.restart_from_check(prob, restart, rv)
        ax0, r0 = iteration.exact_restart(prob, rv, x, z, y)
        np.testing.assert_allclose(ax, ax0, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(r, r0, rtol=0, atol=1e-10 * float(jnp.max(jnp.abs(r0))))
    assert checks.check_termination(prob, x, z, y, dx, dy, Settings(residual_rhs=False))[3] is None


@pytest.mark.parametrize("n_cert", [0, 1, 2, 5, 16])
def test_batch_check_gives_every_certificate_the_full_test_gives(n_cert):
    """`batch_check` spends the certificates' matrix products only on the active elements that
    pass the cheaper conditions; its booleans equal the full per-element tests (masked by
    ``active``) whether none, few (gathered, at most B/8 = 2 of 16) or many elements qualify."""
    from jaxsmpc.qp import checks, iteration

    B, inf = 16, np.inf
    s = Settings(scaling=0, merge_parallel_rows=False)  # the parallel rows x1 >= 1, x1 <= 0 kept as given
    # element i < n_cert: x1 >= 1 and x1 <= 0 with the certificate δy = (-1, 1) (eq. 25), and
    # min -x1 over 0 <= x2 <= 1 with δx = (1, 0) (eq. 26); the others: feasible, bounded problems
    # and random differences
    rng = np.random.default_rng(n_cert)
    cert = np.arange(B) < n_cert
    P = np.where(cert[:, None, None], 0.0, np.eye(2))
    q = np.where(cert[:, None], [-1.0, 0.0], rng.normal(size=(B, 2)))
    A = np.where(cert[:, None, None], [[1.0, 0.0], [0.0, 1.0]], rng.normal(size=(B, 2, 2)))
    l = np.where(cert[:, None], [1.0, 0.0], -1.0)
    u = np.where(cert[:, None], [inf, 1.0], 1.0)
    # primal: rows (x1 >= 1, x1 <= 0) for the certificate elements
    Ap = np.where(cert[:, None, None], [[1.0, 0.0], [1.0, 0.0]], A)
    lp, up = np.where(cert[:, None], [1.0, -inf], l), np.where(cert[:, None], [inf, 0.0], u)
    dx = np.where(cert[:, None], [1.0, 0.0], rng.normal(size=(B, 2)))
    dy = np.where(cert[:, None], [-1.0, 1.0], rng.normal(size=(B, 2)))
    active = np.ones(B, bool)
    active[1] = False
    z0 = jnp.zeros((B, 2))
    for Am, lo, hi in ((A, l, u), (Ap, lp, up)):
        setup = jax.vmap(lambda *a: iteration.setup_problem(*a, s)[0])
        prob = setup(*(jnp.asarray(v) for v in (P, q, np.zeros((B, 1, 0, 2)), Am, lo, hi)))
        _, pinf, dinf, _ = checks.batch_check(
            prob, z0, z0, z0, jnp.asarray(dx), jnp.asarray(dy), jnp.asarray(active), s
        )
        full_p = jax.vmap(lambda p, d: checks.primal_infeasible(p, d, s))(prob, jnp.asarray(dy))
        full_d = jax.vmap(lambda p, d: checks.dual_infeasible(p, d, s))(prob, jnp.asarray(dx))
        np.testing.assert_array_equal(pinf, np.asarray(full_p) & active)
        np.testing.assert_array_equal(dinf, np.asarray(full_d) & active)
        if Am is A:
            np.testing.assert_array_equal(dinf, cert & active)  # the unbounded ones, and only they
        else:
            np.testing.assert_array_equal(pinf, cert & active)  # the infeasible ones, and only they


@pytest.mark.parametrize("residual", [True, False])
def test_chunk_follows_the_textbook_admm_step(hyq_batch, residual):
    """Ten steps of `iterate_chunk` (either form) equal ten OSQP steps computed from scratch (float64)."""
    from jaxsmpc.qp import iteration

    P, q, A, l, u = hyq_batch
    s = Settings(kkt_solver="inverse", residual_rhs=residual)
    prob, _, _ = iteration.setup_problem(P[0], q[0], A.blocks[0], A.dense[0], l[0], u[0], s)
    rv = iteration.rho_vector(prob, 0.1, s)
    F = iteration.factorize(prob, rv, s)
    rng = np.random.default_rng(3)
    x = rng.normal(size=q.shape[1:]) * 0.1
    z = np.clip(rng.normal(size=l.shape[1:]), prob.l, prob.u)
    y = rng.normal(size=l.shape[1:]) * 0.1
    x1, z1, y1, dx, dy = iteration.iterate_chunk(prob, F, rv, jnp.asarray(x), jnp.asarray(z), jnp.asarray(y), s)
    rho = np.asarray(rv)
    Pn, qn = np.asarray(prob.P), np.asarray(prob.q)
    An = np.asarray(BlockRows(prob.Ab, prob.Ad).todense())
    K = Pn + s.sigma * np.eye(len(qn)) + An.T @ (rho[:, None] * An)
    lo, hi = np.asarray(prob.l), np.asarray(prob.u)
    for _ in range(s.check_every):
        x_prev, y_prev = x, y
        if residual:
            xt = x + np.linalg.solve(K, -(Pn @ x + qn + An.T @ y) + An.T @ (rho * (z - An @ x)))
        else:
            xt = np.linalg.solve(K, s.sigma * x - qn + An.T @ (rho * z - y))
        zt = An @ xt
        x = s.alpha * xt + (1 - s.alpha) * x
        zr = s.alpha * zt + (1 - s.alpha) * z
        z = np.clip(zr + y / rho, lo, hi)
        y = y + rho * (zr - z)
    scale = np.abs(x).max()
    np.testing.assert_allclose(x1, x, atol=1e-9 * scale)
    np.testing.assert_allclose(z1, z, atol=1e-9 * np.abs(z).max())
    np.testing.assert_allclose(y1, y, atol=1e-9 * np.abs(y).max())
    np.testing.assert_allclose(dx, x - x_prev, atol=1e-9 * scale)
    np.testing.assert_allclose(dy, y - y_prev, atol=1e-9 * np.abs(y).max())


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_mpc_shaped_qp_in_float32_reaches_the_float64_objective(hyq_batch):
    P, q, A, l, u = hyq_batch
    ref = solve(P, q, A, l, u, settings=Settings(eps_abs=1e-6, eps_rel=1e-6))
    f32 = jax.tree.map(lambda a: a.astype(jnp.float32), (P, q, A, l, u))
    for kkt in ("cholesky", "inverse"):
        r = solve(*f32, settings=Settings(kkt_solver=kkt))
        assert np.all(np.asarray(r.status) == Status.SOLVED)
        np.testing.assert_allclose(r.objective, ref.objective, rtol=1e-3)
        # feasibility in the original units (N for forces, rad/s for ω)
        Ax = np.einsum("bij,bj->bi", np.asarray(A.todense()), np.asarray(r.x, float))
        viol = np.maximum(np.asarray(l) - Ax, Ax - np.asarray(u)).max(axis=1)
        assert np.all(viol <= 1e-3 + 1e-3 * np.abs(Ax).max(axis=1))


def _dot_precisions(fn, *args):
    """The precision of every dot_general in fn's jaxpr, sub-jaxprs (jit, while, cond) included."""
    found = []

    def walk(jaxpr):
        for eqn in jaxpr.eqns:
            if eqn.primitive.name == "dot_general":
                found.append(eqn.params["precision"])
            for v in eqn.params.values():
                for sub in v if isinstance(v, (tuple, list)) else (v,):
                    sub = getattr(sub, "jaxpr", sub)
                    if hasattr(sub, "eqns"):
                        walk(sub)

    walk(jax.make_jaxpr(fn)(*args).jaxpr)
    return found


def test_every_contraction_runs_at_full_precision(hyq_batch):
    # JAX's default float32 dot on recent GPUs is TF32 (~5e-4 relative rounding): the residuals of
    # the 1e-3 termination test and the residual-form step must not depend on that default.
    P, q, A, l, u = jax.tree.map(lambda a: a[:1].astype(jnp.float32), hyq_batch)
    highest = (jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)
    for kkt in ("cholesky", "inverse"):
        s = Settings(kkt_solver=kkt, eps_gap=1e-3, max_iter=20)
        for a in (A, A.todense()):
            precisions = _dot_precisions(lambda *x: solve(*x, settings=s), P, q, a, l, u)
            assert len(precisions) >= 8
            assert all(p == highest for p in precisions), set(precisions)
    # BlockRows.todense copies the entries exactly (no contraction that a backend may round)
    assert _dot_precisions(lambda b, d: BlockRows(b, d).todense(), A.blocks, A.dense) == []


def test_float32_solved_status_holds_in_float64_for_a_gpu_built_mpc_qp():
    """Status SOLVED on the HyQ MPC QP in float32 means OSQP eq. 24 holds in float64, for the QP
    solved: ½xᵀPx with P's symmetric part, even when P is asymmetric at float32/TF32 level (as a
    GPU build with TF32 products leaves SuᵀQ̄Su); the benchmark's check agrees."""
    from jaxsmpc.bench.qp import MPC_TUNED, converged_1e3, headline_qps

    (P, q, A, l, u), _ = headline_qps("mpc", 12, 5, jnp.float32)
    P = np.asarray(P)
    # an antisymmetric part with entries up to 2^-12·max|P| (0.6 here; this QP built with
    # TF32-rounded products, emulated on the CPU, gets up to 0.5-1.2)
    R = np.random.default_rng(0).uniform(-1.0, 1.0, P.shape)
    P = (P + 2.0**-12 * np.abs(P).max() * 0.5 * (R - np.swapaxes(R, 1, 2))).astype(np.float32)
    eps = 1e-3
    sol = solve(
        jnp.asarray(P), q, A, l, u, settings=Settings(kkt_solver="inverse", eps_abs=eps, eps_rel=eps, **MPC_TUNED)
    )
    assert np.all(np.asarray(sol.status) == Status.SOLVED)
    P64 = P.astype(np.float64)
    Ps = 0.5 * (P64 + np.swapaxes(P64, 1, 2))
    Ad, q64, x, y, z = (np.asarray(a, np.float64) for a in (A.todense(), q, sol.x, sol.y, sol.z))
    nrm = lambda v: np.abs(v).max(-1)  # noqa: E731
    Ax, Aty = np.einsum("bij,bj->bi", Ad, x), np.einsum("bij,bi->bj", Ad, y)

    def ratios(PP):
        Px = np.einsum("bij,bj->bi", PP, x)
        prim = nrm(Ax - z) / (eps + eps * np.maximum(nrm(Ax), nrm(z)))
        dual = nrm(Px + q64 + Aty) / (eps + eps * np.maximum(np.maximum(nrm(Px), nrm(Aty)), nrm(q64)))
        return prim, dual

    prim, dual = ratios(Ps)
    # 1 % slack: the solver evaluates the residuals in float32 (measured within 0.2 % of the
    # tolerance of the float64 values on this QP)
    assert prim.max() <= 1.01 and dual.max() <= 1.01, (prim.max(), dual.max())
    # the reported residuals are these, to float32 rounding
    tol_p = eps + eps * np.maximum(nrm(Ax), nrm(z))
    np.testing.assert_allclose(np.asarray(sol.prim_res), prim * tol_p, atol=0.01 * tol_p.min())
    # the antisymmetric part matters: ‖Px + q + Aᵀy‖ on P as given fails for some element
    assert ratios(P64)[1].max() > 1.0
    assert np.all(converged_1e3(P, q, A.todense(), l, u, sol.x, sol.y, sol.z, eps=1.01 * eps))


def test_duality_gap_is_the_benchmark_sum(random_batch):
    """The termination test's gap, evaluated with the large terms cancelled, equals
    |xᵀPx + qᵀx + uᵀy₊ + lᵀy₋| (mpc_qpbenchmark's sum) at any (x, y), not only at the optimum."""
    from jaxsmpc.qp import checks, iteration

    P, q, A, l, u, _, _ = random_batch
    rng = np.random.default_rng(11)
    s0 = Settings(scaling=0)  # D = E = 1, c = 1: the scaled problem is the problem
    for i in range(P.shape[0]):
        n = q.shape[1]
        prob, _, _ = iteration.setup_problem(P[i], q[i], jnp.zeros((1, 0, n)), A[i], l[i], u[i], s0)
        x, y = rng.normal(size=n), rng.normal(size=l.shape[1])
        z = np.clip(A[i] @ x, l[i], u[i])
        res = checks.residuals_of(prob, jnp.asarray(x), jnp.asarray(z), jnp.asarray(y))
        lf, uf = np.where(np.isfinite(l[i]), l[i], 0.0), np.where(np.isfinite(u[i]), u[i], 0.0)
        gap = x @ P[i] @ x + q[i] @ x + uf @ np.maximum(y, 0.0) + lf @ np.minimum(y, 0.0)
        assert float(res["gap"]) == pytest.approx(abs(gap), rel=1e-9, abs=1e-12)


def _padded_batch(forms):
    """Problems (P, q, A, l, u) of one n stacked into a batch, rows padded with free zero rows."""
    m = max(f[2].shape[0] for f in forms)
    out = []
    for P, q, A, l, u in forms:
        k = m - A.shape[0]
        out.append(
            (
                P,
                q,
                np.vstack([A, np.zeros((k, q.size))]),
                np.concatenate([l, np.full(k, -np.inf)]),
                np.concatenate([u, np.full(k, np.inf)]),
            )
        )
    return [np.stack(a) for a in zip(*out)]


def _numpy_check(P, q, A, l, u, x, y):
    """What a user checks: the bounds' violation, ‖Px + q + Aᵀy‖∞ and |xᵀPx + qᵀx + uᵀy₊ + lᵀy₋|
    (a multiplier pushing against an absent bound makes the gap infinite)."""
    ax = A @ x
    prim = max(np.max(ax - u, initial=0.0), np.max(l - ax, initial=0.0))
    dual = np.abs(P @ x + q + A.T @ y).max()
    yp, ym = np.maximum(y, 0.0), np.minimum(y, 0.0)
    with np.errstate(invalid="ignore"):  # inf·0 where no multiplier
        supp = np.sum(np.where(yp > 0, u * yp, 0.0)) + np.sum(np.where(ym < 0, l * ym, 0.0))
    return prim, dual, abs(x @ P @ x + q @ x + supp)


@pytest.fixture(scope="module")
def hard_batch():
    """Two problems of every class of the development set (`jaxsmpc.qp.hard_problems`), n = 20."""
    from jaxsmpc.qp.hard_problems import CLASSES, hard_problem, rows_form

    return _padded_batch([rows_form(hard_problem(c, 20, 40, seed)) for c in CLASSES for seed in (1, 2)])


def test_solved_means_within_tolerance_checked_with_numpy(hard_batch, tol=1e-6):
    """Defaults with eps_rel = 0: every SOLVED element of a batch of hard problems (LP-like,
    equality-heavy, badly scaled, ill-conditioned, degenerate, near-infeasible) has its primal
    residual, dual residual and duality gap within tol when recomputed with NumPy, each element
    on its own."""
    P, q, A, l, u = hard_batch
    sol = solve(P, q, A, l, u, settings=Settings(eps_abs=tol, eps_rel=0.0, max_iter=4000))
    st = np.asarray(sol.status)
    assert np.mean(st == Status.SOLVED) >= 0.75, st
    for i in np.flatnonzero(st == Status.SOLVED):
        prim, dual, gap = _numpy_check(P[i], q[i], A[i], l[i], u[i], np.asarray(sol.x[i]), np.asarray(sol.y[i]))
        assert max(prim, dual, gap) <= tol, (i, prim, dual, gap)
        # the reported residuals are these (‖Ax − z‖ bounds the violation), to rounding
        assert float(sol.prim_res[i]) >= prim - 1e-3 * tol
        assert float(sol.dual_res[i]) == pytest.approx(dual, rel=1e-2, abs=1e-2 * tol)


def test_non_convex_p_is_its_own_outcome():
    """A P with a negative eigenvalue gives Status.NON_CONVEX (x, y NaN) for that element only;
    P = 0 (an LP) and a rank-deficient P stay convex, in float64 and float32."""
    n = 4
    A = np.vstack([np.eye(n), np.ones((1, n))])
    l, u = np.full(n + 1, -1.0), np.full(n + 1, 1.0)
    q = np.arange(1.0, n + 1)
    M = np.random.default_rng(0).standard_normal((n, 2))
    Ps = [np.diag([1.0, -1e-3, 2.0, 1.0]), np.eye(n), np.zeros((n, n)), M @ M.T, -np.eye(n)]
    for dt in (np.float64, np.float32):
        r = solve(
            *(np.asarray(a, dt) for a in (np.stack(Ps), q, A, l, u)), settings=Settings(eps_abs=1e-4, polish=False)
        )
        st = np.asarray(r.status).tolist()
        assert st == [Status.NON_CONVEX, Status.SOLVED, Status.SOLVED, Status.SOLVED, Status.NON_CONVEX], st
        assert np.all(np.isnan(np.asarray(r.x)[[0, 4]])) and np.all(np.isfinite(np.asarray(r.x)[1:4]))
    # off, the non-convex element is not flagged as such
    r = solve(np.stack(Ps), q, A, l, u, settings=Settings(eps_abs=1e-4, polish=False, check_convexity=False))
    assert Status.NON_CONVEX not in np.asarray(r.status).tolist()


def _primalc_like(x1_coef: float):
    """min −x1 + ½Σ_{j>=2} x_j² over 9 dense rows a_i x <= b_i (a_i1 = x1_coef, the others integers
    up to 2,000, as in Maros-Meszaros PRIMALC1), x >= 0 except 15 free columns of mixed sign."""
    rng = np.random.default_rng(0)
    n, m = 230, 9
    A = (
        rng.integers(-50, 2000, size=n)[None, :] + rng.integers(-40, 40, size=(m, n)) * (rng.random((m, n)) < 0.5)
    ).astype(float)
    free = rng.choice(np.arange(1, n), 15, replace=False)
    A[:, free] = rng.integers(-500, 500, size=(m, free.size))
    A[:, 0] = x1_coef
    b = A @ (np.abs(rng.normal(size=n)) * 1e-2) + np.abs(rng.normal(size=m)) * 1e3
    P = np.diag(np.r_[0.0, np.ones(n - 1)])
    q = np.zeros(n)
    q[0] = -1.0
    lb = np.zeros(n)
    lb[free] = -np.inf
    return P, q, np.vstack([A, np.eye(n)]), np.r_[np.full(m, -np.inf), lb], np.r_[b, np.full(n, np.inf)]


def test_bounds_crossed_within_tolerance_make_no_dual_certificate():
    """A bounded PRIMALC-like QP (optimum −86,746 by an interior-point solver) has a δx that meets
    eq 26 to ε = 1e-5 only by crossing its x >= 0 bounds by −4.6e-6‖δx‖ each, which the rows' entries
    in the thousands turn into Aδx <= 0; OSQP's test took it (DUAL_INFEASIBLE at 200 iterations).
    Clipped to the bounds' cone it no longer descends: not DUAL_INFEASIBLE. With x1's coefficient −1
    the problem is unbounded along e1 (an exact certificate): DUAL_INFEASIBLE (float64)."""
    s = Settings(eps_abs=1e-6, eps_rel=0.0, max_iter=600)
    r = solve(*_primalc_like(1.0), settings=s)
    assert int(r.status) in (Status.SOLVED, Status.MAX_ITER), Status(int(r.status)).name
    r = solve(*_primalc_like(-1.0), settings=s)
    assert int(r.status) == Status.DUAL_INFEASIBLE, Status(int(r.status)).name
    d = np.asarray(r.x) / np.abs(np.asarray(r.x)).max()
    assert d[0] == pytest.approx(1.0) and np.abs(d[1:]).max() < 1e-4  # along e1


def test_convexity_is_judged_on_the_given_p_at_its_own_scale():
    """A P that is PSD to round-off at its own scale (BᵀB of rank 4 with columns over six decades,
    plus a symmetric error of 1e-12·‖P‖: λ_min = −2.3e-12·‖P‖) is convex, although equilibration
    (Ruiz) blows its small block's round-off up beyond the scaled test's τ (the test on the scaled
    P called it NON_CONVEX); a negative eigenvalue of 1e-3·‖P‖ still is NON_CONVEX (float64)."""
    rng = np.random.default_rng(0)
    n = 8
    B = rng.normal(size=(4, n)) * np.logspace(-3, 3, n)[None, :]
    P = B.T @ B
    E = rng.normal(size=(n, n))
    P_round = P + 1e-12 * np.abs(P).max() * 0.5 * (E + E.T)
    assert np.linalg.eigvalsh(P_round).min() < 0.0
    P_neg = P.copy()
    P_neg[0, 0] -= 1e-3 * np.abs(P).max()
    A, l, u, q = np.eye(n), -np.ones(n), np.ones(n), rng.normal(size=n)
    r = solve(np.stack([P_round, P_neg]), q, A, l, u)
    assert np.asarray(r.status).tolist() == [Status.SOLVED, Status.NON_CONVEX]


# Every field of the closed loop's QP settings as they were before the gap check, polishing and the
# convexity check existed (LOOP_QP; the others as differences from it): the loop's numbers depend on
# them, so they must not move with the solver's general-purpose defaults.
_LOOP_QP_FIELDS = dict(
    max_iter=1000,
    check_every=10,
    eps_abs=1e-4,
    eps_rel=1e-4,
    eps_prim_inf=1e-5,
    eps_dual_inf=1e-5,
    rho=0.1,
    sigma=1e-6,
    alpha=1.6,
    scaling=0,
    adaptive_rho=True,
    adaptive_rho_tolerance=5.0,
    adaptive_rho_interval=0,
    rho_eq_scale=1e3,
    rho_min=1e-6,
    rho_max=1e6,
    infinity=1e20,
    kkt_solver="cholesky",
    residual_rhs=None,
    eps_gap=None,
    certificate_checks=1,
    refactor_fraction=1.0,
    warm_rho=False,
    compact_fraction=0.25,
    compact_levels=1,
    group_size=0,
)
_FAST = dict(_LOOP_QP_FIELDS, kkt_solver="inverse", warm_rho=True, compact_levels=2, refactor_fraction=0.125)
_MPC = dict(_LOOP_QP_FIELDS, max_iter=4000, scaling=10, compact_fraction=1.0)
# the trunk controller's: since then also an explicit KKT inverse and a check every 25 iterations
# (docs/design.md#trunk-controller-qp-checked-every-25-iterations)
_TRUNK = dict(
    _LOOP_QP_FIELDS, eps_abs=1e-4, eps_rel=1e-4, scaling=0, compact_fraction=1.0, kkt_solver="inverse", check_every=25
)


def test_loop_presets_keep_the_plain_admm():
    """The closed loop's QP settings (LOOP_QP, FAST_QP, MPCParams' and the trunk controller's
    defaults, and every sweep's [loop.mpc.qp_settings] over them) are field by field what they were,
    with the gap check, polishing and the convexity check off; the solver's own defaults have them on."""
    import tomllib
    from pathlib import Path

    from jaxsmpc import control, mpc
    from jaxsmpc.control import trunk
    from jaxsmpc.evaluator.study import loop_config

    assert Settings().check_gap and Settings().polish and Settings().check_convexity and Settings().merge_parallel_rows
    loop = control.LoopConfig(course="flat")
    cases = [
        (control.LOOP_QP, _LOOP_QP_FIELDS),
        (control.FAST_QP, _FAST),
        (loop.mpc.qp_settings, _LOOP_QP_FIELDS),
        (mpc.MPCParams().qp_settings, _MPC),
        (trunk.TrunkParams().qp, _TRUNK),
        (loop.trunk.qp, _TRUNK),
    ]
    for path in sorted((Path(__file__).resolve().parents[1] / "sweeps").glob("*.toml")):
        table = tomllib.loads(path.read_text()).get("loop", {})
        cases.append(
            (
                loop_config(table, "flat").mpc.qp_settings,
                dict(_LOOP_QP_FIELDS, **table.get("mpc", {}).get("qp_settings", {})),
            )
        )
    for got, want in cases:
        assert not (got.check_gap or got.polish or got.check_convexity or got.merge_parallel_rows)
        assert {k: getattr(got, k) for k in want} == want


def test_polishing_reaches_tight_tolerances_from_a_modest_iterate(random_batch, random_solution):
    """With polishing (the default) eps_abs = 1e-9, eps_rel = 0 is met, checked with NumPy, after a
    fraction of the iterations the plain ADMM needs for 1e-9; the point is the exact solution."""
    P, q, A, l, u, x_star, _ = random_batch
    sol = solve(P, q, A, l, u, settings=Settings(eps_abs=1e-9, eps_rel=0.0, max_iter=20000))
    assert np.all(np.asarray(sol.status) == Status.SOLVED)
    for i in range(P.shape[0]):
        assert max(_numpy_check(P[i], q[i], A[i], l[i], u[i], np.asarray(sol.x[i]), np.asarray(sol.y[i]))) <= 1e-9
    np.testing.assert_allclose(sol.x, x_star, atol=1e-8)
    assert 3 * np.sum(sol.iterations) <= np.sum(random_solution.iterations)


def test_parallel_rows_are_solved_as_one_and_their_multipliers_split_back():
    """merge_parallel_rows: a thin slab written as two opposite rows (either of them the active one),
    a duplicated equality (one copy scaled by 3) and a pair of contradictory parallel rows: the first
    ones solve to 1e-9 with the multipliers on the rows given (NumPy check), the last is
    PRIMAL_INFEASIBLE."""
    n = 3
    P = np.diag([1.0, 2.0, 3.0])
    a = np.array([1.0, 1.0, 0.0])
    A = np.vstack([a, -a, [0.0, 1.0, 1.0], [0.0, 3.0, 3.0], np.eye(n)])
    lo = np.array([-np.inf, -np.inf, 1.0, 3.0, -5.0, -5.0, -5.0])
    up = np.array([1.0, -1.0 + 1e-6, 1.0, 3.0, 5.0, 5.0, 5.0])  # 1 - 1e-6 <= a x <= 1
    bad_up = up.copy()
    bad_up[1] = -1.5  # a x >= 1.5 and a x <= 1
    qs = np.array([[-4.0, 1.0, 2.0], [4.0, 1.0, 2.0], [-4.0, 1.0, 2.0]])  # a x pushed up, down, up
    L, U = np.stack([lo, lo, lo]), np.stack([up, up, bad_up])
    sol = solve(P, qs, A, L, U, settings=Settings(eps_abs=1e-9, eps_rel=0.0))
    assert np.asarray(sol.status).tolist() == [Status.SOLVED, Status.SOLVED, Status.PRIMAL_INFEASIBLE]
    for i in (0, 1):
        x, y = np.asarray(sol.x[i]), np.asarray(sol.y[i])
        assert max(_numpy_check(P, qs[i], A, lo, up, x, y)) <= 1e-9
        assert (y[2] == 0.0) != (y[3] == 0.0)  # the equality's multiplier on one of its two copies
    # the active side of the slab holds the multiplier, on its own row
    y0, y1 = np.asarray(sol.y[0]), np.asarray(sol.y[1])
    assert y0[0] > 0 and y0[1] == 0.0 and y1[0] == 0.0 and y1[1] > 0


def test_padded_problems_share_one_program_and_keep_their_solutions():
    """Three QPs of different shapes pad into one power-of-two bucket (8 × 16): one batch, one
    program; each padded solution's own block is its solution (against the unpadded solve, float64),
    the padding variables stay 0, and a problem larger than the bucket is refused by name."""
    from jaxsmpc import qp

    rng = np.random.default_rng(3)
    problems = []
    for n, m in ((3, 10), (5, 12), (8, 16)):
        M = rng.normal(size=(n, n))
        A = rng.normal(size=(m, n))
        problems.append((M @ M.T + np.eye(n), rng.normal(size=n), A, -rng.random(m), rng.random(m)))
    assert {qp.bucket(p[1].size, p[3].size) for p in problems} == {(8, 16)}
    s = Settings(eps_abs=1e-8, eps_rel=0.0)
    padded = qp.solve_padded(problems, settings=s)
    for prob, sol in zip(problems, padded):
        alone = solve(*prob, settings=s)
        assert int(sol.status) == int(alone.status) == Status.SOLVED
        assert sol.x.shape == prob[1].shape and sol.y.shape == prob[3].shape
        np.testing.assert_allclose(sol.x, alone.x, atol=1e-6)
        np.testing.assert_allclose(sol.y, alone.y, atol=1e-6)
    full = solve(*(np.stack([qp.pad(*p, 8, 16)[j] for p in problems]) for j in range(5)), settings=s)
    assert np.abs(np.asarray(full.x)[0, 3:]).max() < 1e-8  # the padding variables of the smallest
    with pytest.raises(ValueError, match=r"pad_to \(n, m\) = \(4, 16\)"):
        qp.pad(*problems[1], 4, 16)
