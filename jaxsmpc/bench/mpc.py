"""`jaxsmpc bench mpc`: time to build the batched MPC QPs against time to solve them, by batch size.

Each batch mixes the six controllers of §5.2 on trotting robots with perturbed states. Per batch
size, in one process: the jitted build (model, condensed matrices, cost, constraints, tightening),
the jitted ADMM solve of the built QPs (`jaxsmpc.qp.solve`), and the whole `solve_batch` (build +
solve + fallback + outputs); median (and minimum, in the JSON) wall time of ``--repeat`` runs
after a compile run. As a
baseline, a reference CPU solver (Clarabel, interior point) on a few of the same QPs, one by one.
The precision is the CLI's ``--precision`` (float64 on the CPU by default; ``--precision float32``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from jaxsmpc.presets import PRESETS

N = 12
FEET0 = np.array([[0.37, 0.21, -0.58], [0.37, -0.21, -0.58], [-0.37, 0.21, -0.58], [-0.37, -0.21, -0.58]])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--batch", type=int, nargs="+", default=[1, 16, 256, 1024], help="batch sizes (robots per batch) to time"
    )
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per batch size (median reported)")
    parser.add_argument("--eps", type=float, default=None, help="ADMM eps_abs = eps_rel (default: MPCParams')")
    parser.add_argument(
        "--kkt-solver",
        choices=["cholesky", "inverse"],
        default=None,
        help="ADMM linear-system method (default: MPCParams'; 'inverse' suits large GPU batches)",
    )
    parser.add_argument(
        "--reference", type=int, default=8, help="QPs solved one by one by the reference solver (Clarabel); 0 = skip"
    )
    parser.add_argument(
        "--loop-config",
        "--loop-preset",
        default=None,
        choices=["thesis", "tuned"],
        help="the MPC of a closed-loop configuration (control.LOOP_CONFIGS: its Q, R, μ, force bounds and "
        "QP settings; default: MPCParams' defaults)",
    )
    parser.add_argument(
        "--qp",
        default=None,
        choices=["loop", "fast"],
        help="QP settings control.LOOP_QP or control.FAST_QP (default: those of the MPC parameters)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE", default=None, help="also write the results as JSON")


def scenes(batch: int, seed: int) -> dict[str, np.ndarray]:
    """Trotting robots at random gait phases with perturbed states and attitude references."""
    rng = np.random.default_rng(seed)
    t = np.arange(N) * 0.04
    phase = rng.integers(0, 18, batch)
    ph = (np.arange(N)[None, :] + phase[:, None]) % 18
    a, b = ph < 12, ((ph + 9) % 18) < 12
    contact = np.stack([a, b, b, a], -1)
    x0 = np.zeros((batch, 12))
    x0[:, 5] = 0.58
    x0[:, 9] = 0.15
    x0[:, :3] += rng.normal(0, 0.03, (batch, 3))
    x0[:, 6:9] += rng.normal(0, 0.15, (batch, 3))
    x0[:, 9:] += rng.normal(0, 0.03, (batch, 3))
    x_ref = np.tile(x0[:, None, :] * 0, (1, N, 1))
    x_ref[..., 3] = 0.15 * (t + 0.04)
    x_ref[..., 5] = 0.58
    x_ref[..., 9] = 0.15
    x_ref[..., :2] = rng.normal(0, 0.1, (batch, 1, 2))
    theta_ref = np.repeat(x_ref[:, :1, :3], N, axis=1)
    feet = np.tile(FEET0, (batch, N, 1, 1)) - np.array([0.15, 0, 0]) * t[None, :, None, None]
    feet = feet + rng.normal(0, 0.02, (batch, 1, 4, 3))
    return dict(x0=x0, x_ref=x_ref, theta_ref=theta_ref, contact=contact, feet=feet)


def _time(fn, repeat: int) -> tuple[float, float, float, object]:
    """Compile-run once, then `repeat` timed runs: (compile + first run, median, min, output), seconds."""
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times)), float(np.min(times)), out


def main(args: argparse.Namespace) -> int:
    import dataclasses

    import jax
    import jax.numpy as jnp

    from jaxsmpc import mpc, qp

    if any(b < 1 for b in args.batch) or args.repeat < 1:
        raise SystemExit("--batch sizes and --repeat must be >= 1")
    params = mpc.MPCParams()
    if args.loop_config is not None:
        from jaxsmpc.control import named_loop

        params = named_loop(args.loop_config).mpc
    if args.qp is not None:
        from jaxsmpc import control

        params = dataclasses.replace(params, qp_settings={"loop": control.LOOP_QP, "fast": control.FAST_QP}[args.qp])
    if args.eps is not None:
        params = dataclasses.replace(
            params, qp_settings=dataclasses.replace(params.qp_settings, eps_abs=args.eps, eps_rel=args.eps)
        )
    if args.kkt_solver is not None:
        params = dataclasses.replace(
            params, qp_settings=dataclasses.replace(params.qp_settings, kkt_solver=args.kkt_solver)
        )
    dtype = jnp.zeros(()).dtype
    device = jax.devices()[0]
    info = dict(
        backend=jax.default_backend(),
        device=str(device.device_kind),
        dtype=str(dtype),
        jax=jax.__version__,
        cpu=platform.processor() or platform.machine(),
        cpu_count=os.cpu_count(),
        eps=params.qp_settings.eps_abs,
        max_iter=params.qp_settings.max_iter,
        kkt_solver=params.qp_settings.kkt_solver,
        presets="six mixed (cycled)",
        loop_config=args.loop_config,
        qp=args.qp,
    )
    print(
        f"jaxsmpc bench mpc — {info['backend']} ({info['device']}), {info['dtype']}, "
        f"eps {info['eps']:g}, jax {info['jax']}, {info['cpu_count']} CPU cores"
    )

    build = jax.jit(jax.vmap(lambda s, *a: mpc.build_qp(params, s, *a)))
    solve_qp = jax.jit(lambda Q: qp.solve(Q.P, Q.q, Q.A, Q.l, Q.u, settings=params.qp_settings))
    solve_all = jax.jit(lambda s, *a: mpc.solve_batch(params, s, *a))

    rows = []
    header = (
        f"{'batch':>6} {'build ms':>17} {'solve ms':>19} {'total ms':>19} {'build/solve':>11} "
        f"{'µs/robot':>9} {'iters mean/max':>15} {'solved':>7} {'compile s':>9}"
    )
    print("times: median | best of --repeat runs (on a shared machine, best is the cleaner figure)")
    print(header)
    for b in args.batch:
        sc = scenes(b, args.seed)
        settings = mpc.stack_settings([mpc.preset(list(PRESETS)[i % 6]) for i in range(b)])
        inputs = [jnp.asarray(sc[k]) for k in ("x0", "x_ref", "theta_ref", "contact", "feet")]
        c_build, t_build, m_build, qps = _time(lambda: build(settings, *inputs), args.repeat)
        c_solve, t_solve, m_solve, sol = _time(lambda: solve_qp(qps), args.repeat)
        c_total, t_total, m_total, out = _time(lambda: solve_all(settings, *inputs), args.repeat)
        iters = np.asarray(out.iterations)
        solved = float(np.mean(np.asarray(out.status) == qp.Status.SOLVED))
        row = dict(
            batch=b,
            build_s=t_build,
            solve_s=t_solve,
            total_s=t_total,
            build_min_s=m_build,
            solve_min_s=m_solve,
            total_min_s=m_total,
            build_fraction=m_build / (m_build + m_solve),
            us_per_robot=1e6 * m_total / b,
            iters_mean=float(iters.mean()),
            iters_max=int(iters.max()),
            solved_fraction=solved,
            compile_s=max(0.0, c_build - m_build + c_solve - m_solve + c_total - m_total),
        )
        rows.append(row)
        print(
            f"{b:>6} {1e3 * t_build:>8.2f} |{1e3 * m_build:>7.2f} {1e3 * t_solve:>9.2f} |{1e3 * m_solve:>8.2f} "
            f"{1e3 * t_total:>9.2f} |{1e3 * m_total:>8.2f} {m_build / m_solve:>11.3f} "
            f"{1e6 * m_total / b:>9.1f} {row['iters_mean']:>8.0f}/{row['iters_max']:<6d} {solved:>7.2f} "
            f"{row['compile_s']:>9.1f}"
        )

    ref = None
    if args.reference > 0:
        ref = _reference(qps, min(args.reference, args.batch[-1]))
        if ref is not None:
            print(
                f"reference (Clarabel, CPU, one QP at a time, float64): {1e3 * ref['s_per_qp']:.2f} ms per QP "
                f"over {ref['count']} QPs of the last batch"
            )
    if args.json:
        with open(args.json, "w") as fh:
            from jaxsmpc.provenance import provenance

            json.dump(dict(info=info, provenance=provenance(), rows=rows, reference=ref), fh, indent=2, default=str)
        print(f"wrote {args.json}")
    return 0


def _reference(qps, count: int) -> dict | None:
    try:
        import clarabel
        import scipy.sparse as sp
    except ImportError:
        print("reference: clarabel not installed (pip install 'jaxsmpc[bench]'); skipped")
        return None
    from jaxsmpc import qp

    blocks, dense = np.asarray(qps.A.blocks, np.float64), np.asarray(qps.A.dense, np.float64)
    total = 0.0
    for i in range(count):
        P, q = np.asarray(qps.P[i], np.float64), np.asarray(qps.q[i], np.float64)
        A = np.asarray(qp.BlockRows(blocks[i], dense[i]).todense())
        l, u = np.asarray(qps.l[i], np.float64), np.asarray(qps.u[i], np.float64)
        eq = np.isfinite(l) & np.isfinite(u) & (u - l < 1e-12)
        up, lo = np.isfinite(u) & ~eq, np.isfinite(l) & ~eq
        AA = sp.csc_matrix(np.vstack([A[eq], A[up], -A[lo]]))
        bb = np.concatenate([u[eq], u[up], -l[lo]])
        cones = [clarabel.ZeroConeT(int(eq.sum())), clarabel.NonnegativeConeT(int(up.sum() + lo.sum()))]
        st = clarabel.DefaultSettings()
        st.verbose = False
        Pu = sp.csc_matrix(np.triu(P))
        t0 = time.perf_counter()
        clarabel.DefaultSolver(Pu, q, AA, bb, cones, st).solve()
        total += time.perf_counter() - t0
    return dict(solver="clarabel", count=count, s_per_qp=total / count)
