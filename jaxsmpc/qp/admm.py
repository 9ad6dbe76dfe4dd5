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
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxsmpc.qp._types import BlockRows, Settings, Solution, Status
from jaxsmpc.qp.operators import TINY, dot, mv, where_some
from jaxsmpc.qp.iteration import (
    exact_restart,
    factorize,
    is_convex,
    iterate_chunk,
    rho_vector,
    setup_problem,
    uses_residual_rhs,
)
from jaxsmpc.qp.checks import batch_check, meets_tolerance, restart_from_check
from jaxsmpc.qp.polish import batch_polish
from jaxsmpc.qp.presolve import split_multipliers


# ----------------------------------------------------------------------------- batched driver


class ADMMState(NamedTuple):
    """The batched loop's state (leading axis B, except ``it``): scaled iterates x, z, y; scalar ρ
    per element and its per-row vector and KKT factor F; status and done; iterations, factorisations
    and the consecutive checks a primal / dual certificate has held; the last check's residuals;
    ``it`` the loop's iteration count; ``ax``, ``r``: the residual form's carried Ax and r (None
    with the direct step)."""

    x: jax.Array
    z: jax.Array
    y: jax.Array
    rho: jax.Array
    rho_vec: jax.Array
    F: jax.Array
    status: jax.Array
    done: jax.Array
    iters: jax.Array
    nfact: jax.Array
    pcount: jax.Array
    dcount: jax.Array
    prim: jax.Array
    dual: jax.Array
    it: jax.Array
    ax: jax.Array | None = None
    r: jax.Array | None = None


def _factorise(prob, rho, s: Settings):
    """Per-row ρ and KKT factors of a batch of problems at scalar ρ (B,)."""
    rv = jax.vmap(lambda p_, r: rho_vector(p_, r, s))(prob, rho)
    return rv, jax.vmap(lambda p_, r: factorize(p_, r, s))(prob, rv)


def _warm_start(pr, x0, y0, z0, has_z0):
    """One element's warm start in the scaled variables (x̄ = D⁻¹x, ȳ = cE⁻¹y, z̄ = Ez)."""
    x0 = jnp.where(jnp.isfinite(x0), x0, 0.0) / pr.D
    y0 = jnp.where(jnp.isfinite(y0), y0, 0.0)
    if pr.merge is not None:  # a class's multipliers onto its representative (Aᵀy kept)
        rep, alpha = pr.merge[:2]
        k = y0.shape[0] - rep.shape[0]
        y0 = y0.at[k:].set(jnp.zeros_like(rep, y0.dtype).at[rep].add(alpha * y0[k:]))
    y0 = y0 * pr.c / pr.E
    z_ax = jnp.clip(mv(pr.Ab, pr.Ad, x0), pr.l, pr.u)
    z0 = jnp.where(has_z0 & jnp.isfinite(z0), z0 * pr.E, z_ax)
    return x0, jnp.clip(z0, pr.l, pr.u), y0


def _init(P, q, Ab, Ad, l, u, x0, y0, z0, has_z0, s: Settings, rho0):
    """(scaled problems, first state, finite (B,)): setup, warm start, ρ, factors, first statuses."""
    vm = jax.vmap
    prob, finite, bounds_ok = vm(lambda *a: setup_problem(*a, s))(P, q, Ab, Ad, l, u)
    dt = q.dtype
    B = q.shape[0]
    x, z, y = vm(_warm_start, in_axes=(0, 0, 0, 0, None))(prob, x0, y0, z0, has_z0)
    rho = jnp.full((B,), s.rho, dt)
    if rho0 is not None:
        ok0 = jnp.isfinite(rho0) & (rho0 > 0)
        rho = jnp.where(ok0, jnp.clip(jnp.where(ok0, rho0, s.rho), s.rho_min, s.rho_max), rho).astype(dt)
    rho_vec, F = _factorise(prob, rho, s)

    status0 = jnp.where(~bounds_ok, Status.PRIMAL_INFEASIBLE, Status.UNSOLVED)
    if s.check_convexity:
        status0 = jnp.where(vm(lambda pr: is_convex(pr, s))(prob), status0, Status.NON_CONVEX)
    status0 = jnp.where(finite, status0, Status.NON_FINITE).astype(jnp.int32)
    zero = jnp.zeros((B,), dt)
    count = jnp.zeros((B,), jnp.int32)
    ax = r = None
    if uses_residual_rhs(s, dt):
        # the residual form's Ax and r, carried from each check to the next chunk
        ax, r = vm(exact_restart)(prob, rho_vec, x, z, y)
    state = ADMMState(
        x=x,
        z=z,
        y=y,
        rho=rho,
        rho_vec=rho_vec,
        F=F,
        status=status0,
        done=status0 != Status.UNSOLVED,
        iters=count,
        nfact=jnp.ones((B,), jnp.int32),
        pcount=count,
        dcount=count,
        prim=zero,
        dual=zero,
        it=jnp.zeros((), jnp.int32),
        ax=ax,
        r=r,
    )
    return prob, state, finite


def _chunk_and_check(prob, st: ADMMState, s: Settings):
    """``check_every`` ADMM iterations of every element, then its termination check (eq 24-26),
    polishing where scheduled: (x1, z1, y1, new status, residuals, restart, it)."""
    done = st.done
    carried = (st.ax, st.r) if st.ax is not None else None
    x1, z1, y1, dx, dy = jax.vmap(lambda pr, F_, rv, x_, z_, y_, c_: iterate_chunk(pr, F_, rv, x_, z_, y_, s, c_))(
        prob, st.F, st.rho_vec, st.x, st.z, st.y, carried
    )
    it = st.it + s.check_every
    if s.check_gap:
        # No multiplier pushes against an absent bound (the ADMM leaves rounding there, of
        # about ε·ρ·|z|, which the gap uᵀy₊ + lᵀy₋ would count as an infinite term).
        y1 = jnp.where(jnp.isinf(prob.u), jnp.minimum(y1, 0.0), y1)
        y1 = jnp.where(jnp.isinf(prob.l), jnp.maximum(y1, 0.0), y1)
    res, pinf, dinf, restart = batch_check(prob, x1, z1, y1, dx, dy, ~done, s)
    converged = meets_tolerance(res, s)
    if s.polish:
        # Polish where the ADMM stops (solved, a certificate, the cap) and at checks 4, 8, 16, ...
        # (a geometric schedule: an element that converges slowly is tried about log2(k) times).
        k = it // s.check_every
        scheduled = (k >= 4) & ((k & (k - 1)) == 0)
        attempt = ~done & (converged | pinf | dinf | scheduled | (it >= s.max_iter))
        x1, z1, y1, res, converged = batch_polish(prob, x1, z1, y1, res, converged, attempt, s)
    # A certificate counts once it has held at certificate_checks consecutive checks.
    pcount = jnp.where(pinf, st.pcount + 1, 0)
    dcount = jnp.where(dinf, st.dcount + 1, 0)
    pinf, dinf = pcount >= s.certificate_checks, dcount >= s.certificate_checks
    fin = jnp.all(jnp.isfinite(x1), axis=1) & jnp.all(jnp.isfinite(y1), axis=1) & jnp.all(jnp.isfinite(z1), axis=1)
    new_status = jnp.select(
        [~fin, converged, pinf, dinf, it >= s.max_iter],
        [Status.NON_FINITE, Status.SOLVED, Status.PRIMAL_INFEASIBLE, Status.DUAL_INFEASIBLE, Status.MAX_ITER],
        Status.UNSOLVED,
    ).astype(jnp.int32)
    # The certificate replaces the iterate it certifies.
    x1 = jnp.where((new_status == Status.DUAL_INFEASIBLE)[:, None], dx, x1)
    y1 = jnp.where((new_status == Status.PRIMAL_INFEASIBLE)[:, None], dy, y1)
    return x1, z1, y1, new_status, res, restart, it, pcount, dcount


def _adapt_rho(prob, st: ADMMState, res, done_new, it, s: Settings):
    """OSQP §5.2: ρ ← ρ·sqrt((‖r_prim‖/max(‖Ax‖,‖z‖)) / (‖r_dual‖/max(‖Px‖,‖Aᵀy‖,‖q‖))) where it
    moves by more than ``adaptive_rho_tolerance``: (ρ, ρ per row, F, factorisations)."""
    ratio = (res["prim_s"] / (res["prim_norm_s"] + TINY)) / (res["dual_s"] / (res["dual_norm_s"] + TINY) + TINY)
    rho_new = jnp.clip(st.rho * jnp.sqrt(ratio), s.rho_min, s.rho_max)
    change = ~done_new & ((rho_new > s.adaptive_rho_tolerance * st.rho) | (rho_new < st.rho / s.adaptive_rho_tolerance))
    if s.adaptive_rho_interval > s.check_every:
        change = change & (it % s.adaptive_rho_interval == 0)
    rho = jnp.where(change, rho_new, st.rho)
    # A check where some elements change ρ factorises them: at most k of them (k < B, from
    # refactor_fraction) gathered into a batch of k, more the whole batch. Either way every
    # change takes effect now, so the iterates do not depend on refactor_fraction.
    rho_vec, F = where_some(
        change, s.refactor_fraction, lambda p_, r_: _factorise(p_, r_, s), (prob, rho), (st.rho_vec, st.F)
    )
    return rho, rho_vec, F, st.nfact + change.astype(jnp.int32)


def _step(prob, st: ADMMState, s: Settings) -> ADMMState:
    """One pass of the loop: a chunk of iterations, the check, ρ; finished elements stay frozen."""
    done = st.done
    x1, z1, y1, new_status, res, restart, it, pcount, dcount = _chunk_and_check(prob, st, s)
    keep = done[:, None]
    done_new = done | (new_status != Status.UNSOLVED)
    rho, rho_vec, F, nfact = st.rho, st.rho_vec, st.F, st.nfact
    if s.adaptive_rho:
        rho, rho_vec, F, nfact = _adapt_rho(prob, st, res, done_new, it, s)
    ax, r = st.ax, st.r
    if st.ax is not None:
        # every element, done or not, carries (Ax, r) at its x1: a done element's chunks are discarded
        ax, r = jax.vmap(restart_from_check)(prob, restart, rho_vec)
    return ADMMState(
        x=jnp.where(keep, st.x, x1),
        z=jnp.where(keep, st.z, z1),
        y=jnp.where(keep, st.y, y1),
        rho=rho,
        rho_vec=rho_vec,
        F=F,
        status=jnp.where(done, st.status, new_status),
        done=done_new,
        iters=jnp.where(done, st.iters, it),
        nfact=nfact,
        pcount=pcount,
        dcount=dcount,
        prim=jnp.where(done, st.prim, res["prim"]),
        dual=jnp.where(done, st.dual, res["dual"]),
        it=it,
        ax=ax,
        r=r,
    )


def _gather(st: ADMMState, idx) -> ADMMState:
    return ADMMState(*(v if k == "it" or v is None else v[idx] for k, v in zip(ADMMState._fields, st, strict=True)))


def _scatter(parent: ADMMState, idx, st: ADMMState) -> ADMMState:
    return ADMMState(
        *(
            c if k == "it" or p is None else p.at[idx].set(c)
            for k, p, c in zip(ADMMState._fields, parent, st, strict=True)
        )
    )


def _run(prob, state: ADMMState, s: Settings) -> ADMMState:
    """The loop until every element is done or ``max_iter``; with ``compact_fraction`` < 1, once few
    elements run, those alone go on in a smaller batch (each tail, ``compact_levels`` deep)."""
    B = state.x.shape[0]

    def cond(st):
        return (st.it < s.max_iter) & ~jnp.all(st.done)

    sizes = [B]
    for _ in range(s.compact_levels if s.compact_fraction < 1 else 0):
        k = max(1, math.ceil(s.compact_fraction * sizes[-1]))
        if k >= sizes[-1]:
            break
        sizes.append(k)
    st, pr, parents = state, prob, []
    for nxt in sizes[1:] + [0]:
        # Iterate while more than the next tail's size run, then gather the running ones.
        run_cond = cond if not nxt else (lambda st, nxt=nxt: cond(st) & (jnp.sum(~st.done) > nxt))
        st = lax.while_loop(run_cond, lambda st_, pr=pr: _step(pr, st_, s), st)
        if nxt:
            idx = jnp.argsort(st.done, stable=True)[:nxt]  # every running element, in index order
            parents.append((st, idx))
            pr = jax.tree.map(lambda a: a[idx], pr)
            st = _gather(st, idx)
    for parent, idx in reversed(parents):
        st = _scatter(parent, idx, st)
    return st


def _finish(prob, st: ADMMState, P, q, Ad, l, u, finite, s: Settings) -> Solution:
    """The unscaled solution of the final state, NaN where the data or the iterates were bad."""
    D, E, c = prob.D, prob.E, prob.c
    xs = D * st.x
    ys = E * st.y / c[:, None]
    zs = st.z / E
    if s.merge_parallel_rows:
        # the merged rows' multipliers back on the rows given; a freed row's z (its Ax) on its bounds
        k = ys.shape[1] - Ad.shape[1]
        ys = ys.at[:, k:].set(jax.vmap(split_multipliers)(ys[:, k:], prob.merge))
        zs = jnp.clip(zs, jnp.where(l <= -s.infinity, -jnp.inf, l), jnp.where(u >= s.infinity, jnp.inf, u))
    Psan = jnp.where(finite[:, None, None], P, 0.0)
    qsan = jnp.where(finite[:, None], q, 0.0)
    obj = 0.5 * dot("bi,bi->b", xs, dot("bij,bj->bi", Psan, xs)) + dot("bi,bi->b", qsan, xs)
    obj = jnp.where(st.status == Status.SOLVED, obj, jnp.where(st.status == Status.MAX_ITER, obj, jnp.nan))
    nan = jnp.asarray(jnp.nan, q.dtype)
    bad = (st.status == Status.NON_FINITE) | (st.status == Status.NON_CONVEX)
    return Solution(
        x=jnp.where(bad[:, None], nan, xs),
        y=jnp.where(bad[:, None], nan, ys),
        z=jnp.where(bad[:, None], nan, zs),
        status=st.status,
        iterations=st.iters,
        prim_res=jnp.where(bad, jnp.inf, st.prim),
        dual_res=jnp.where(bad, jnp.inf, st.dual),
        objective=obj,
        rho=st.rho,
        refactorizations=st.nfact,
    )


@functools.partial(jax.jit, static_argnames=("s",))
def _solve_flat(P, q, Ab, Ad, l, u, x0, y0, z0, has_z0, s: Settings, rho0=None):
    """All arguments carry one leading batch axis B (``rho0``: (B,) starting ρ, or None):
    init, the loop of steps, finish (the init / step / finish split of jaxopt's and optimistix's solvers)."""
    prob, state, finite = _init(P, q, Ab, Ad, l, u, x0, y0, z0, has_z0, s, rho0)
    return _finish(prob, _run(prob, state, s), P, q, Ad, l, u, finite, s)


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


def _checked_shapes(P, q, A, l, u):
    """(structured, Ab, Ad, dtype, n, m, batch shape) of `solve`'s arguments; a clear error for
    complex data or shapes that do not fit together."""
    structured = isinstance(A, BlockRows)
    if structured:
        Ab, Ad = jnp.asarray(A.blocks), jnp.asarray(A.dense)
        mats = (Ab, Ad)
    else:
        Ad = jnp.asarray(A)
        mats = (Ad,)
    dt = jnp.result_type(P, q, *mats, l, u)
    if jnp.issubdtype(dt, jnp.complexfloating):
        raise TypeError(f"qp.solve: complex data (dtype {dt}) is not supported; P, q, A, l, u must be real")
    if not jnp.issubdtype(dt, jnp.floating):
        dt = jnp.result_type(dt, jnp.float32)
    if q.ndim < 1:
        raise ValueError(f"q has shape {q.shape}; expected (..., n), a vector per problem")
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
    return structured, (Ab if structured else None), Ad, dt, n, m, batch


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
    P, q, l, u = (jnp.asarray(a) for a in (P, q, l, u))
    structured, Ab, Ad, dt, n, m, batch = _checked_shapes(P, q, A, l, u)
    B = math.prod(batch)

    def flat(a, tail):
        return jnp.broadcast_to(a.astype(dt), (*batch, *tail)).reshape(B, *tail)

    Pf, qf, lf, uf = flat(P, (n, n)), flat(q, (n,)), flat(l, (m,)), flat(u, (m,))
    if structured:
        Abf, Adf = flat(Ab, Ab.shape[-3:]), flat(Ad, (Ad.shape[-2], n))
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
