"""`jaxsmpc bench qp`: accuracy on a QP test set, CPU latency and batched throughput of jaxsmpc.qp.

Parts (``--parts``), each side by side with its baselines in the same process:
  accuracy  success rates at 1e-3, 1e-6, 1e-9 on ``--suite`` (mpc_qpbenchmark's problem form and
            its success definition: primal residual, dual residual and duality gap all <= tol),
            float64 and float32, next to the reference solvers' rates from the suite's CSV (when
            it has one); then, on any suite (a folder, or 'dev': `jaxsmpc.qp.hard_problems`),
            jaxsmpc.qp at its defaults (eps_abs = tol, eps_rel = 0), OSQP and Clarabel side by
            side in the same run at 1e-3 and 1e-6 (`jaxsmpc.bench.qp_suite.run_compare`);
  cpu       single-QP latency against quadprog and OSQP, and batched throughput, on the HyQ MPC QP;
  gpu       throughput at ``--batches`` against vmapped jaxopt BoxOSQP and a plain dense ADMM
            (fixed iterations, explicit inverse), float32 to 1e-3, each solver's output re-checked
            against OSQP's eq. 24 in float64 on the host (`converged_1e3`);
  profile   where a batched solve's time goes, at ``--batches``, float32: equilibration, one
            factorisation (Cholesky, inverse), ``check_every`` iterations (both), one termination
            check, and the memory traffic of an iteration and of a check against the card's
            bandwidth (`iteration_bytes`, `check_bytes`).
The HyQ MPC QP is built by `jaxsmpc.mpc.build_qp` (six controllers cycled, trotting robots at
random gait phases); ``--problem synthetic`` uses `jaxsmpc.qp.problems.hyq_like_qp` instead.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from jaxsmpc.bench import median_time
from jaxsmpc.bench.qp_profile import (  # noqa: F401 (re-exported)
    check_bytes,
    headline_qps,
    iteration_bytes,
    peak_bandwidth,
    run_profile,
)
from jaxsmpc.bench.qp_suite import TOLS, default_suite, parse_settings, run_accuracy, run_compare  # noqa: F401

# Settings for the HyQ MPC QP (its forces are already in O(1) units): one Ruiz pass and a smaller
# initial ρ take the batch's slowest element from ~500 to ~40 iterations at 1e-3 (measured with
# this benchmark); OSQP's defaults (``Settings()``) are kept for the general test set. The speed
# rows on the MPC QP run the plain ADMM test (``PLAIN``: no gap check, polishing or convexity
# check), as the closed loop's presets do, so they time what the loop runs.
PLAIN = dict(check_gap=False, polish=False, check_convexity=False, merge_parallel_rows=False, certificate_checks=1)
MPC_TUNED = dict(scaling=1, rho=0.01, **PLAIN)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--parts",
        nargs="+",
        choices=["accuracy", "cpu", "gpu", "profile"],
        default=None,
        help="what to run (default: accuracy and cpu on a CPU backend, gpu otherwise)",
    )
    parser.add_argument(
        "--suite",
        default=None,
        metavar="DIR|dev|fresh",
        help="accuracy part: a folder of .npz QPs in mpc_qpbenchmark form (with its "
        "reference_results.csv, if any, also scored as before), 'dev' for the generated "
        "development set (jaxsmpc.qp.hard_problems) or 'fresh' for the measurement set "
        "(jaxsmpc.qp.benchmark_problems: OSQP's benchmark classes and certificates); each is also solved side by side with "
        "OSQP and Clarabel at 1e-3 and 1e-6 (default: ../shared/qpbench relative to the "
        "repository root)",
    )
    parser.add_argument(
        "--pad",
        action="store_true",
        help="accuracy part: solve the suite padded to power-of-two shape buckets (jaxsmpc.qp.pad), "
        "one compiled program per bucket instead of per shape",
    )
    parser.add_argument(
        "--qp-settings",
        default=None,
        metavar="FIELD=VALUE,...",
        help="accuracy part, side-by-side table: jaxsmpc.qp.Settings fields over its defaults, "
        "e.g. polish=false,merge_parallel_rows=false",
    )
    parser.add_argument(
        "--problem",
        choices=["mpc", "synthetic"],
        default="mpc",
        help="headline QP: jaxsmpc.mpc.build_qp, or the synthetic stand-in",
    )
    parser.add_argument(
        "--batches", type=int, nargs="+", default=[1, 256, 4096, 16384], help="batch sizes of the gpu and profile parts"
    )
    parser.add_argument(
        "--solvers",
        nargs="+",
        default=None,
        metavar="TEXT",
        help="gpu part: run only the solvers whose name contains one of these (case-insensitive), "
        "e.g. 'BlockRows inverse MPC-tuned' plain jaxopt",
    )
    parser.add_argument("--cpu-batch", type=int, default=256, help="batch size of the CPU throughput row")
    parser.add_argument("--latency-qps", type=int, default=20, help="QPs timed one by one in the cpu part")
    parser.add_argument("--baseline-iters", type=int, default=200, help="iterations of the plain dense ADMM baseline")
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per configuration (median)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE", default=None, help="also write the figures as JSON")


# ------------------------------------------------------------------------------- MPC QPs


def quadprog_form(P, q, A, l, u):
    """quadprog.solve_qp arguments (G, a, C, b, meq) for l <= Ax <= u.

    Goldfarb-Idnani needs linearly independent equalities and no repeated rows, so (outside any
    timing) all-zero rows are dropped, equality rows are reduced to an independent subset (QR
    with column pivoting; the MPC pins swing-foot forces with 5 rows on 3 variables) and
    repeated inequality rows are merged.
    """
    nz = np.abs(A).max(axis=1) > 0
    A, l, u = A[nz], l[nz], u[nz]
    eq = l == u
    Aeq, beq = A[eq], l[eq]
    if Aeq.shape[0]:
        import scipy.linalg

        _, R, piv = scipy.linalg.qr(Aeq.T, mode="economic", pivoting=True)
        d = np.abs(np.diag(R))
        keep = piv[: int(np.sum(d > 1e-10 * d.max()))]
        Aeq, beq = Aeq[keep], beq[keep]
    up = np.isfinite(u) & ~eq
    lo = np.isfinite(l) & ~eq
    Cin = np.vstack([-A[up], A[lo]])
    bin_ = np.concatenate([-u[up], l[lo]])
    _, first = np.unique(np.round(np.column_stack([Cin, bin_]), 12), axis=0, return_index=True)
    first = np.sort(first)
    C = np.vstack([Aeq, Cin[first]]).T.copy()
    b = np.concatenate([beq, bin_[first]])
    return P.copy(), -q.copy(), C, b, int(Aeq.shape[0])


def run_cpu(args, info) -> dict:
    import jax
    import jax.numpy as jnp
    import osqp
    import quadprog
    import scipy.sparse as sp

    from jaxsmpc import qp

    dt = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    nq = args.latency_qps
    (P, q, A, l, u), desc = headline_qps(args.problem, nq, args.seed, dt)
    Ad = np.asarray(A.todense(), float)
    Pn, qn, ln, un = (np.asarray(a, float) for a in (P, q, l, u))
    print(
        f"\n(b) CPU speed on the {desc}: n = {qn.shape[1]}, m = {Ad.shape[1]} "
        f"({A.blocks.shape[1]} groups × {A.blocks.shape[2]} rows + {A.dense.shape[1]} dense), {jnp.dtype(dt).name}"
    )

    rows = []
    # quadprog (Goldfarb-Idnani, compiled C): time the solve call only
    qp_t, qp_obj, qp_x = [], [], []
    for i in range(nq):
        args_q = quadprog_form(Pn[i], qn[i], Ad[i], ln[i], un[i])
        try:
            x = quadprog.solve_qp(*args_q)[0]
            qp_t.append(median_time(quadprog.solve_qp, *args_q, repeat=args.repeat, warmup=False))
            qp_obj.append(0.5 * x @ Pn[i] @ x + qn[i] @ x)
            qp_x.append(x)
        except ValueError as e:  # quadprog raises on infeasible / non-PD problems
            qp_obj.append(np.nan)
            qp_x.append(None)
            print(f"  quadprog failed on QP {i}: {e}")
    qp_obj = np.array(qp_obj)
    rows.append(
        dict(solver="quadprog 0.1 (C, dual active set)", latency_ms=1e3 * np.median(qp_t), solved=f"{len(qp_t)}/{nq}")
    )

    # OSQP (C): a fresh setup + solve per QP (every MPC tick has a new P, A), and solve only
    o_full, o_solve, o_obj = [], [], []
    for i in range(nq):
        Pc, Ac = sp.csc_matrix(np.triu(Pn[i])), sp.csc_matrix(Ad[i])
        lo, hi = np.maximum(ln[i], -1e30), np.minimum(un[i], 1e30)

        def full():
            m = osqp.OSQP()
            m.setup(Pc, qn[i], Ac, lo, hi, verbose=False, eps_abs=1e-3, eps_rel=1e-3, polish=False)
            return m, m.solve()

        m, r = full()
        o_obj.append(r.info.obj_val)
        o_full.append(median_time(full, repeat=args.repeat, warmup=False))
        o_solve.append(
            median_time(
                lambda: (m.warm_start(x=np.zeros(qn.shape[1]), y=np.zeros(Ad.shape[1])), m.solve()),
                repeat=args.repeat,
                warmup=False,
            )
        )
    rows.append(dict(solver="OSQP (C), setup + solve", latency_ms=1e3 * np.median(o_full)))
    rows.append(dict(solver="OSQP (C), solve only", latency_ms=1e3 * np.median(o_solve)))

    # ours: a jitted single-problem call per QP (no batch axis), default tolerances 1e-3
    ours = {}
    for kkt, tuned in (("cholesky", True), ("inverse", True), ("cholesky", False)):
        s = qp.Settings(kkt_solver=kkt, **(MPC_TUNED if tuned else PLAIN))
        kkt = f"{kkt}{', MPC-tuned' if tuned else ', defaults'}"
        f = jax.jit(lambda P, q, A, l, u: qp.solve(P, q, A, l, u, settings=s))
        one = [jax.tree.map(lambda a: a[i], (P, q, A, l, u)) for i in range(nq)]
        jax.block_until_ready(f(*one[0]))
        ts, obj, it, st = [], [], [], []
        for a in one:
            ts.append(median_time(f, *a, repeat=args.repeat, warmup=False))
            r = f(*a)
            obj.append(float(r.objective)), it.append(int(r.iterations)), st.append(int(r.status))
        obj = np.array(obj)
        rel = np.abs(obj - qp_obj) / np.maximum(1.0, np.abs(qp_obj))
        ours[kkt] = dict(
            latency_ms=1e3 * float(np.median(ts)),
            iters_median=float(np.median(it)),
            solved=f"{sum(s_ == qp.Status.SOLVED for s_ in st)}/{nq}",
            objective_rel_err_vs_quadprog=float(np.nanmax(rel)),
        )
        rows.append(dict(solver=f"jaxsmpc.qp, jit, one QP, kkt={kkt}", **ours[kkt]))
    print(f"{'solver':<56} {'latency ms':>10} {'iters':>6} {'solved':>7} {'|Δobj| vs quadprog':>18}")
    for r in rows:
        print(
            f"{r['solver']:<56} {r['latency_ms']:>10.3f} {r.get('iters_median', float('nan')):>6.0f} "
            f"{r.get('solved', ''):>7} {r.get('objective_rel_err_vs_quadprog', float('nan')):>18.1e}"
        )
    print(
        f"  (OSQP objective rel. diff. vs quadprog: {np.nanmax(np.abs(np.array(o_obj) - qp_obj) / np.maximum(1, np.abs(qp_obj))):.1e})"
    )

    # batched throughput on the CPU
    bt = []
    b = args.cpu_batch
    for dtb in [jnp.float64, jnp.float32] if dt == jnp.float64 else [jnp.float32]:
        (Pb, qb, Ab, lb, ub), _ = headline_qps(args.problem, b, args.seed + 1, dtb)
        for kkt, group in (("cholesky", 0), ("inverse", 0), ("inverse", 1)):
            s = qp.Settings(kkt_solver=kkt, group_size=group, **MPC_TUNED)
            f = jax.jit(lambda *a: qp.solve(*a, settings=s))
            r = jax.block_until_ready(f(Pb, qb, Ab, lb, ub))
            t = median_time(f, Pb, qb, Ab, lb, ub, repeat=max(2, args.repeat // 2), warmup=False)
            bt.append(
                dict(
                    batch=b,
                    dtype=jnp.dtype(dtb).name,
                    kkt_solver=kkt,
                    group_size=group,
                    qp_per_s=b / t,
                    wall_s=t,
                    solved=float(np.mean(np.asarray(r.status) == qp.Status.SOLVED)),
                    iters_max=int(np.max(r.iterations)),
                )
            )
    print(
        f"batched on the CPU ({info['cpu_count']} cores): quadprog one by one {1e3 / (1e3 * np.median(qp_t)):.0f} QP/s"
    )
    for r in bt:
        groups = f", groups of {r['group_size']}" if r["group_size"] else ""
        print(
            f"  jaxsmpc.qp batch {r['batch']} {r['dtype']} kkt={r['kkt_solver']}{groups}: {r['qp_per_s']:.0f} QP/s "
            f"(solved {100 * r['solved']:.1f} %, max iters {r['iters_max']})"
        )
    return dict(problem=desc, latency=rows, batched=bt, quadprog_qp_per_s=1.0 / float(np.median(qp_t)))


# ------------------------------------------------------------------------------- GPU part


def plain_admm(P, q, A, l, u, iters: int, rho=0.1, sigma=1e-6, alpha=1.6):
    """Textbook ADMM baseline: dense A, no scaling, fixed ρ, explicit inverse, fixed iterations."""
    import jax
    import jax.numpy as jnp

    n = q.shape[-1]
    K = P + sigma * jnp.eye(n, dtype=q.dtype) + rho * A.T @ A
    Kinv = jnp.linalg.inv(K)

    def step(c, _):
        x, z, y = c
        xt = Kinv @ (sigma * x - q + A.T @ (rho * z - y))
        zt = A @ xt
        x = alpha * xt + (1 - alpha) * x
        zr = alpha * zt + (1 - alpha) * z
        zn = jnp.clip(zr + y / rho, l, u)
        return (x, zn, y + rho * (zr - zn)), None

    m = l.shape[-1]
    zero = jnp.zeros((), q.dtype)
    x, z, y = jax.lax.scan(
        step, (jnp.zeros(n, q.dtype) + zero, jnp.zeros(m, q.dtype), jnp.zeros(m, q.dtype)), None, length=iters
    )[0]
    return x, y, z


def converged_1e3(P, q, A, l, u, x, y, z, eps=1e-3, chunk=512):
    """OSQP's termination test (eq. 24, eps_abs = eps_rel = eps) on unscaled iterates, per problem.

    Batched (leading axis B; ``z`` may be None, then z = clip(Ax, l, u)); returns a (B,) bool
    array. Evaluated on the host in float64, not in the solve's float32 on its device: by default
    JAX computes float32 products on recent GPUs in TF32 (about 5e-4 relative rounding), which in
    an ∞-norm residual of 168 terms is of the order of the 1e-3 tolerance itself. P enters as
    ½(P + Pᵀ), the Hessian of ½xᵀPx that jaxsmpc.qp solves with: a float32 P assembled with TF32
    products on a GPU (the MPC's SuᵀQ̄Su) is symmetric only to ~1e-3 relative, and its
    antisymmetric part, which does not change the QP, would show up in Px.
    """
    P, q, A, l, u, x, y = (np.asarray(a) for a in (P, q, A, l, u, x, y))
    z = None if z is None else np.asarray(z)
    ok = np.zeros(q.shape[0], bool)
    nrm = lambda v: np.max(np.abs(v), axis=-1)  # noqa: E731
    for i in range(0, q.shape[0], chunk):
        s = slice(i, i + chunk)
        Pc = P[s].astype(np.float64)
        Pc = 0.5 * (Pc + np.swapaxes(Pc, -1, -2))
        Ac, qc, xc, yc = (a[s].astype(np.float64) for a in (A, q, x, y))
        Ax = np.einsum("bij,bj->bi", Ac, xc)
        Px = np.einsum("bij,bj->bi", Pc, xc)
        Aty = np.einsum("bij,bi->bj", Ac, yc)
        zc = np.clip(Ax, l[s], u[s]) if z is None else z[s].astype(np.float64)
        with np.errstate(invalid="ignore"):
            prim = nrm(Ax - zc) <= eps + eps * np.maximum(nrm(Ax), nrm(zc))
            dual = nrm(Px + qc + Aty) <= eps + eps * np.maximum(np.maximum(nrm(Px), nrm(Aty)), nrm(qc))
        ok[s] = prim & dual & np.all(np.isfinite(xc), axis=-1)
    return ok


def run_gpu(args, info, save_rows=lambda rows: None) -> dict:
    import jax
    import jax.numpy as jnp

    from jaxsmpc import qp

    try:
        import jaxopt
    except ImportError:  # the baseline of the bench extra (pip install -e '.[bench]')
        jaxopt = None
    dt = jnp.float32
    rows = []
    bmax = max(args.batches)
    (P, q, A, l, u), desc = headline_qps(args.problem, bmax, args.seed + 2, dt)
    # Every solver gets the same symmetric P (a GPU build in TF32 leaves SuᵀQ̄Su asymmetric at
    # ~1e-3 relative; jaxsmpc.qp uses ½(P + Pᵀ), the baselines would use P as given).
    P = jax.block_until_ready(0.5 * (P + jnp.swapaxes(P, -1, -2)))
    Ad = jax.block_until_ready(A.todense())
    print(f"\n(c) throughput on {info['device']} ({info['backend']}), {desc}, float32, to 1e-3 (eps_abs = eps_rel)")
    host = [np.asarray(a) for a in (P, q, Ad, l, u)]  # for the float64 check on the host

    box = None if jaxopt is None else jaxopt.BoxOSQP(tol=1e-3, maxiter=1000, eq_qp_solve="lu", jit=True)

    def jaxopt_solve(P, q, A, l, u):
        r = box.run(params_obj=(P, q), params_eq=A, params_ineq=(l, u))
        return r.params.primal[0], r.params.dual_eq, r.params.primal[1]

    tuned = qp.Settings(kkt_solver="inverse", **MPC_TUNED)
    tuned_plain = qp.Settings(kkt_solver="inverse", residual_rhs=False, **MPC_TUNED)
    tuned_chol = qp.Settings(kkt_solver="cholesky", **MPC_TUNED)
    tuned_compact = qp.Settings(kkt_solver="inverse", compact_fraction=0.25, compact_levels=2, **MPC_TUNED)
    default = qp.Settings(kkt_solver="inverse", **PLAIN)
    solvers = {
        "jaxsmpc.qp BlockRows inverse MPC-tuned": lambda P, q, A, Ad, l, u: qp.solve(P, q, A, l, u, settings=tuned),
        "jaxsmpc.qp BlockRows inverse MPC-tuned compact": lambda P, q, A, Ad, l, u: qp.solve(
            P, q, A, l, u, settings=tuned_compact
        ),
        "jaxsmpc.qp BlockRows inverse MPC-tuned plain step": lambda P, q, A, Ad, l, u: qp.solve(
            P, q, A, l, u, settings=tuned_plain
        ),
        "jaxsmpc.qp dense-A inverse MPC-tuned": lambda P, q, A, Ad, l, u: qp.solve(P, q, Ad, l, u, settings=tuned),
        "jaxsmpc.qp BlockRows cholesky MPC-tuned": lambda P, q, A, Ad, l, u: qp.solve(
            P, q, A, l, u, settings=tuned_chol
        ),
        "jaxsmpc.qp BlockRows inverse defaults": lambda P, q, A, Ad, l, u: qp.solve(P, q, A, l, u, settings=default),
        f"plain dense ADMM ({args.baseline_iters} it, inverse)": jax.vmap(
            lambda P, q, A, Ad, l, u: plain_admm(P, q, Ad, l, u, args.baseline_iters)
        ),
        "jaxopt BoxOSQP (vmap, maxiter 1000)": jax.vmap(
            lambda P, q, A, Ad, l, u: jaxopt_solve(P, q, Ad, jnp.maximum(l, -1e20), jnp.minimum(u, 1e20))
        ),
    }
    if jaxopt is None:
        print("  jaxopt is not installed: its BoxOSQP row is left out (pip install -e '.[bench]')")
        solvers = {n: f for n, f in solvers.items() if not n.startswith("jaxopt")}
    if args.solvers:
        keep = [n for n in solvers if any(t.lower() in n.lower() for t in args.solvers)]
        if not keep:
            raise SystemExit(f"--solvers {args.solvers}: matches none of: {'; '.join(solvers)}")
        solvers = {n: solvers[n] for n in keep}
    print("  SOLVED: the solver's own status; check: OSQP eq. 24 at 1e-3 re-evaluated in float64 on the host")
    print(
        f"{'solver':<48} {'batch':>6} {'QP/s':>12} {'ms/batch':>10} {'SOLVED':>7} {'check':>7} {'iters':>7} {'compile s':>9}"
    )
    for name, fn in solvers.items():
        f = jax.jit(fn)
        too_slow = False
        for b in args.batches:
            if too_slow:  # a baseline that took > 30 s at a smaller batch is not run bigger
                print(f"{name:<48} {b:>6}   skipped (smaller batch took > 30 s)", flush=True)
                rows.append(dict(solver=name, batch=b, skipped=True))
                continue
            data = jax.tree.map(lambda a: a[:b], (P, q, A, Ad, l, u))
            t0 = time.perf_counter()
            out = jax.block_until_ready(f(*data))
            first = time.perf_counter() - t0
            t = median_time(f, *data, repeat=args.repeat if first < 5 else 1, warmup=False)
            too_slow = first > 30
            if isinstance(out, qp.Solution):
                conv = np.asarray(out.status) == qp.Status.SOLVED
                iters = int(np.max(out.iterations))
                xyz = (out.x, out.y, out.z)
            else:
                xyz = out
                conv = None
                iters = args.baseline_iters if name.startswith("plain") else -1
            ok = converged_1e3(*(h[:b] for h in host), *xyz)
            row = dict(
                solver=name,
                batch=b,
                qp_per_s=b / t,
                ms=1e3 * t,
                converged=float(ok.mean()),
                status_solved=None if conv is None else float(conv.mean()),
                iters_max=iters,
                solved_not_converged=None if conv is None else int(np.sum(conv & ~ok)),
                compile_s=first - t,
            )
            rows.append(row)
            solved = "–" if conv is None else f"{100 * row['status_solved']:.1f}%"
            print(
                f"{name:<48} {b:>6} {row['qp_per_s']:>12,.0f} {row['ms']:>10.2f} {solved:>7} "
                f"{100 * row['converged']:>6.1f}% {iters:>7} {row['compile_s']:>9.1f}",
                flush=True,
            )
            save_rows(dict(problem=desc, rows=rows))
    return dict(problem=desc, rows=rows)


# ------------------------------------------------------------------------------- main


def main(args: argparse.Namespace) -> int:
    import jax

    backend = jax.default_backend()
    parts = args.parts or (["accuracy", "cpu"] if backend == "cpu" else ["gpu"])
    suite = None
    parse_settings(args.qp_settings)  # a bad field fails before anything runs
    if "accuracy" in parts:
        generated = args.suite in ("dev", "fresh")
        suite = args.suite if generated else Path(args.suite) if args.suite else default_suite()
        if suite is None:
            raise SystemExit(
                "no QP test set found at ../shared/qpbench; pass --suite DIR "
                "(a folder of mpc_qpbenchmark .npz problems), --suite dev or --suite fresh"
            )
        if not generated and not suite.is_dir():
            raise SystemExit(f"--suite {suite}: not a folder")
    if any(b < 1 for b in args.batches) or args.repeat < 1 or args.latency_qps < 1:
        raise SystemExit("--batches, --repeat and --latency-qps must be >= 1")
    info = dict(
        backend=backend,
        device=str(jax.devices()[0].device_kind),
        jax=jax.__version__,
        x64=bool(jax.config.jax_enable_x64),
        cpu=platform.processor() or platform.machine(),
        cpu_count=os.cpu_count(),
    )
    try:
        with open("/proc/cpuinfo") as fh:
            info["cpu"] = next(ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"jaxsmpc bench qp — {backend} ({info['device']}), {info['cpu']} × {info['cpu_count']}, jax {info['jax']}")
    from jaxsmpc.provenance import provenance

    out = dict(info=info, provenance=provenance())

    def save():
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(out, fh, indent=2, default=float)

    if "accuracy" in parts:
        if suite not in ("dev", "fresh") and (suite / "reference_results.csv").exists():
            out["accuracy"] = run_accuracy(suite, info)
            save()
        out["compare"] = run_compare(suite, overrides=parse_settings(args.qp_settings), pad=args.pad)
        save()
    if "cpu" in parts:
        out["cpu"] = run_cpu(args, info)
        save()
    if "gpu" in parts:
        out["gpu"] = run_gpu(args, info, save_rows=lambda rows: (out.__setitem__("gpu", rows), save()))
        save()
    if "profile" in parts:
        out["profile"] = run_profile(args, info)
        save()
    if args.json:
        print(f"wrote {args.json}")
    return 0
