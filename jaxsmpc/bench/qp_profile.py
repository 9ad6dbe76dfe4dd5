"""The profile part of `jaxsmpc bench qp`: an ADMM iteration's time as memory bandwidth against the card's."""

from __future__ import annotations


from jaxsmpc.bench import median_time


# Peak memory bandwidth [B/s] of cards by `device_kind` substring (vendor data sheets), first match.
PEAK_BANDWIDTH = (
    ("H100 PCIe", 2.0e12),
    ("H100", 3.35e12),
    ("H200", 4.8e12),
    ("A100-SXM4-80GB", 2.04e12),
    ("A100-PCIE-80GB", 1.94e12),
    ("A100", 1.56e12),
    ("L4", 0.3e12),
)


def peak_bandwidth(device_kind: str) -> float | None:
    return next((bw for name, bw in PEAK_BANDWIDTH if name.lower() in device_kind.lower()), None)


def iteration_bytes(n: int, g: int, r: int, k: int, m_d: int, itemsize: int, kkt_solver: str = "inverse") -> float:
    """Matrix bytes one ADMM iteration reads per QP (vectors left out: they are O(n + m)).

    Either form of the step reads A twice (A d or A x̃, and Aᵀ of a vector) and the KKT inverse
    (n²) or the Cholesky factor's triangle (n(n+1)/2, read twice, forward and back). The residual
    form's restart from the exact residual comes out of the check's products
    (``jaxsmpc.qp.checks.batch_check``, ``check_bytes``), so it reads nothing more.
    """
    a = g * r * k + m_d * n
    kkt = n * n if kkt_solver == "inverse" else n * (n + 1)
    return float(itemsize * (2 * a + kkt))


def check_bytes(
    n: int, g: int, r: int, k: int, m_d: int, itemsize: int, residual: bool = True, certificates: bool = False
) -> float:
    """Matrix bytes one termination check reads per QP (``jaxsmpc.qp.checks.batch_check``): P, A
    and Aᵀ at the iterate for the residuals, A at the last step's δx for the dual certificate's
    cone condition, and for the residual form one more Aᵀ product for the next chunk's r
    (``restart_from_check``). ``certificates``: also the products an element makes once its
    certificates' cheaper conditions hold (Pδx and Aᵀδy); on the HyQ MPC QPs that is rare."""
    a = g * r * k + m_d * n
    return float(itemsize * ((2 if certificates else 1) * n * n + (3 + int(residual) + int(certificates)) * a))


def headline_qps(kind: str, batch: int, seed: int, dtype):
    """A batch of HyQ MPC QPs (P, q, BlockRows, l, u) and a one-line description."""
    import jax
    import jax.numpy as jnp

    if kind == "mpc":
        try:
            from jaxsmpc import mpc
            from jaxsmpc.bench.mpc import scenes
            from jaxsmpc.presets import PRESETS
        except ImportError:
            kind = "synthetic"
    if kind == "mpc":
        params = mpc.MPCParams()
        sc = scenes(batch, seed)
        settings = mpc.stack_settings([mpc.preset(list(PRESETS)[i % 6]) for i in range(batch)])
        inputs = [
            jnp.asarray(sc[k], dtype if k != "contact" else bool)
            for k in ("x0", "x_ref", "theta_ref", "contact", "feet")
        ]
        build = jax.jit(jax.vmap(lambda s, *a: mpc.build_qp(params, s, *a)))
        Q = build(settings, *inputs)
        desc = "HyQ MPC QP (jaxsmpc.mpc.build_qp, six controllers cycled)"
        out = (Q.P, Q.q, Q.A, Q.l, Q.u)
    else:
        from jaxsmpc.qp.problems import hyq_like_batch

        out = hyq_like_batch(jax.random.key(seed), batch, dtype)
        desc = "synthetic HyQ-shaped MPC QP (jaxsmpc.qp.problems)"
    out = jax.tree.map(lambda a: jnp.asarray(a, dtype), out)
    return jax.block_until_ready(out), desc


def run_profile(args, info) -> dict:
    """Time the parts of a batched solve (float32, the GPU's working precision) at each batch."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from jaxsmpc import control as cl
    from jaxsmpc.qp import checks, iteration

    dt = jnp.float32
    s_inv = dataclasses.replace(cl.LOOP_QP, kkt_solver="inverse")
    s_chol = dataclasses.replace(cl.LOOP_QP, kkt_solver="cholesky")
    s_plain = dataclasses.replace(s_inv, residual_rhs=False)
    peak = peak_bandwidth(info["device"])
    rows = []
    vm = jax.vmap
    print(
        f"\n(profile) parts of a batched solve on {info['device']} ({info['backend']}), float32, "
        f"{s_inv.check_every} iterations per check; peak bandwidth "
        f"{'unknown' if peak is None else f'{peak / 1e12:.2f} TB/s'}"
    )
    print(
        f"{'batch':>6} {'setup ms':>9} {'chol ms':>8} {'inv ms':>8} {'it chol ms':>10} {'it inv ms':>10} "
        f"{'kB/it':>6} {'GB/s inv':>9} {'of peak':>8} | {'it plain ms':>11} {'GB/s':>7} | {'check ms':>9} "
        f"{'kB':>5} {'GB/s':>7}"
    )
    for b in args.batches:
        (P, q, A, l, u), desc = headline_qps(args.problem, b, args.seed + 2, dt)
        Ab, Ad = A.blocks, A.dense
        t = {}

        def timed(key, fn, *a, batched=False):
            """Run the jitted, vmapped (``batched``: already batched) ``fn`` once (compile), then
            time it; returns its output."""
            f = jax.jit(fn if batched else vm(fn))
            out = jax.block_until_ready(f(*a))
            t[key] = median_time(f, *a, repeat=args.repeat, warmup=False)
            return out

        prob = timed("setup", lambda *a: iteration.setup_problem(*a, s_inv), P, q, Ab, Ad, l, u)[0]
        rho = vm(lambda pr: iteration.rho_vector(pr, s_inv.rho, s_inv))(prob)
        x, z, y = jnp.zeros_like(q), jnp.zeros_like(l), jnp.zeros_like(l)
        carried = vm(iteration.exact_restart)(prob, rho, x, z, y)  # as the previous check leaves them
        for name, st in (("chol", s_chol), ("inv", s_inv)):
            F = timed(f"factor_{name}", lambda pr, rv, st=st: iteration.factorize(pr, rv, st), prob, rho)
            timed(
                f"chunk_{name}",
                lambda *a, st=st: iteration.iterate_chunk(*a[:6], st, a[6]),
                prob,
                F,
                rho,
                x,
                z,
                y,
                carried,
            )
        timed("chunk_plain", lambda *a: iteration.iterate_chunk(*a, s_plain), prob, F, rho, x, z, y)  # F: the inverse

        def check(pr, x, z, y, rv):
            # at x = y = 0 (δx = δy = 0) no certificate qualifies: the usual check
            res, pinf, dinf, restart = checks.batch_check(pr, x, z, y, x, y, jnp.ones(x.shape[0], bool), s_inv)
            return res, pinf, dinf, vm(checks.restart_from_check)(pr, restart, rv)

        timed("check", check, prob, x, z, y, rho, batched=True)
        n = q.shape[1]
        _, g, r, k = Ab.shape
        nbytes = iteration_bytes(n, g, r, k, Ad.shape[1], jnp.dtype(dt).itemsize)
        ncheck = check_bytes(n, g, r, k, Ad.shape[1], jnp.dtype(dt).itemsize)
        bw = b * nbytes / (t["chunk_inv"] / s_inv.check_every)
        bw_plain = b * nbytes / (t["chunk_plain"] / s_inv.check_every)
        bw_check = b * ncheck / t["check"]
        row = dict(
            batch=b,
            problem=desc,
            **{f"{key}_ms": 1e3 * v for key, v in t.items()},
            iteration_bytes_per_qp=nbytes,
            bandwidth_inv=bw,
            bandwidth_fraction=None if peak is None else bw / peak,
            bandwidth_plain=bw_plain,
            bandwidth_fraction_plain=None if peak is None else bw_plain / peak,
            check_bytes_per_qp=ncheck,
            bandwidth_check=bw_check,
        )
        rows.append(row)
        frac = "–" if peak is None else f"{100 * bw / peak:.0f} %"
        print(
            f"{b:>6} {row['setup_ms']:>9.2f} {row['factor_chol_ms']:>8.2f} {row['factor_inv_ms']:>8.2f} "
            f"{row['chunk_chol_ms']:>10.2f} {row['chunk_inv_ms']:>10.2f} {nbytes / 1e3:>6.0f} {bw / 1e9:>9.1f} "
            f"{frac:>8} | {row['chunk_plain_ms']:>11.2f} {bw_plain / 1e9:>7.1f} | {row['check_ms']:>9.2f} "
            f"{ncheck / 1e3:>5.0f} {bw_check / 1e9:>7.1f}",
            flush=True,
        )
    print(
        "  it: one chunk of check_every iterations; kB/it: matrix bytes an inverse-KKT iteration reads per QP "
        "(iteration_bytes, either form); GB/s: those bytes over the batch's time per iteration; plain: the same "
        "chunk without the residual-form step (residual_rhs=False); check: one termination check with the "
        "residual form's restart, no certificate qualifying (check_bytes)"
    )
    return dict(peak_bandwidth=peak, rows=rows)
