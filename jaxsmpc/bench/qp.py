"""`jaxsmpc bench qp`: accuracy on a QP test set, CPU latency and batched throughput of jaxsmpc.qp.

Parts (``--parts``), each side by side with its baselines in the same process:
  accuracy  success rates at 1e-3, 1e-6, 1e-9 on ``--suite`` (mpc_qpbenchmark's problem form and
            its success definition: primal residual, dual residual and duality gap all <= tol),
            float64 and float32, next to the reference solvers' rates from the suite's CSV;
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
import glob
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from jaxsmpc.bench import median_time

TOLS = (1e-3, 1e-6, 1e-9)
# Settings for the HyQ MPC QP (its forces are already in O(1) units): one Ruiz pass and a smaller
# initial ρ take the batch's slowest element from ~500 to ~40 iterations at 1e-3 (measured with
# this benchmark); OSQP's defaults (``Settings()``) are kept for the general test set.
MPC_TUNED = dict(scaling=1, rho=0.01)
CSV_SETTINGS = {1e-3: "low_accuracy", 1e-6: "mid_accuracy", 1e-9: "high_accuracy"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--parts", nargs="+", choices=["accuracy", "cpu", "gpu", "profile"], default=None,
                        help="what to run (default: accuracy and cpu on a CPU backend, gpu otherwise)")
    parser.add_argument("--suite", default=None,
                        help="folder of .npz QPs in mpc_qpbenchmark form with reference_results.csv "
                             "(default: ../shared/qpbench relative to the repository root)")
    parser.add_argument("--problem", choices=["mpc", "synthetic"], default="mpc",
                        help="headline QP: jaxsmpc.mpc.build_qp, or the synthetic stand-in")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 256, 4096, 16384],
                        help="batch sizes of the gpu and profile parts")
    parser.add_argument("--solvers", nargs="+", default=None, metavar="TEXT",
                        help="gpu part: run only the solvers whose name contains one of these (case-insensitive), "
                             "e.g. 'BlockRows inverse MPC-tuned' plain jaxopt")
    parser.add_argument("--cpu-batch", type=int, default=256, help="batch size of the CPU throughput row")
    parser.add_argument("--latency-qps", type=int, default=20, help="QPs timed one by one in the cpu part")
    parser.add_argument("--baseline-iters", type=int, default=200,
                        help="iterations of the plain dense ADMM baseline")
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per configuration (median)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="FILE", default=None, help="also write the figures as JSON")


# ------------------------------------------------------------------------------- test set


def default_suite() -> Path | None:
    root = Path(__file__).resolve().parents[2]
    p = (root / ".." / "shared" / "qpbench").resolve()
    return p if p.is_dir() else None


def load_suite_problem(path: str):
    """One mpc_qpbenchmark problem: its parts (None if absent) and the l <= Ax <= u form.

    Rows are [G; A; I] with l = [-inf; b; lb], u = [h; b; ub] (the identity rows only if bounds).
    """
    d = np.load(path, allow_pickle=True)

    def get(k):
        v = d[k] if k in d.files else None
        if v is None or (v.ndim == 0 and v.item() is None):
            return None
        return np.asarray(v, float)

    P, q, G, h, A, b, lb, ub = (get(k) for k in ("P", "q", "G", "h", "A", "b", "lb", "ub"))
    n = q.size
    P = np.atleast_2d(P)
    rows, lo, up = [], [], []
    if G is not None:
        G = np.atleast_2d(G)
        rows.append(G), lo.append(np.full(h.size, -np.inf)), up.append(h)
    if A is not None:
        A = np.atleast_2d(A)
        rows.append(A), lo.append(b), up.append(b)
    if lb is not None or ub is not None:
        rows.append(np.eye(n))
        lo.append(lb if lb is not None else np.full(n, -np.inf))
        up.append(ub if ub is not None else np.full(n, np.inf))
    parts = dict(P=P, q=q, G=G, h=h, A=A, b=b, lb=lb, ub=ub)
    return parts, (P, q, np.vstack(rows), np.concatenate(lo), np.concatenate(up))


def qpbenchmark_metrics(parts, x, y):
    """mpc_qpbenchmark's primal residual, dual residual and duality gap of (x, y).

    y splits into z (Gx <= h), y (Ax = b) and z_box (lb <= x <= ub) in row order; signs follow
    qpsolvers (Px + q + Gᵀz + Aᵀy + z_box = 0), which is jaxsmpc.qp's convention.
    """
    P, q, G, h, A, b, lb, ub = (parts[k] for k in ("P", "q", "G", "h", "A", "b", "lb", "ub"))
    prim = [0.0]
    dual = P @ x + q
    gap = x @ P @ x + q @ x
    i = 0
    if G is not None:
        z = y[i:i + h.size]
        i += h.size
        prim.append(np.max(G @ x - h))
        dual = dual + G.T @ z
        gap += h @ z
    if A is not None:
        yy = y[i:i + b.size]
        i += b.size
        prim.append(np.max(np.abs(A @ x - b)))
        dual = dual + A.T @ yy
        gap += b @ yy
    if lb is not None or ub is not None:
        zb = y[i:]
        dual = dual + zb
        if lb is not None:
            prim.append(np.max(lb - x))
            gap += np.where(np.isfinite(lb), lb, 0.0) @ np.minimum(zb, 0.0)
        if ub is not None:
            prim.append(np.max(x - ub))
            gap += np.where(np.isfinite(ub), ub, 0.0) @ np.maximum(zb, 0.0)
    return float(max(prim)), float(np.max(np.abs(dual))), float(abs(gap))


def reference_rates(csv: Path, names: list[str]) -> dict[str, dict[str, float]]:
    """Success rate (%) per solver and tolerance from mpc_qpbenchmark's results, on ``names``."""
    import pandas as pd

    df = pd.read_csv(csv)
    df = df[df.problem.isin(names)]
    out: dict[str, dict[str, float]] = {}
    for tol, setting in CSV_SETTINGS.items():
        e = df[df.settings == setting]
        ok = e.found.astype(bool) & (e.primal_residual <= tol) & (e.dual_residual <= tol) & (e.duality_gap <= tol)
        for solver, rate in (100.0 * ok.groupby(e.solver).sum() / len(names)).items():
            out.setdefault(solver, {})[f"{tol:g}"] = float(rate)
    return out


def run_accuracy(suite: Path, repeat_info: dict) -> dict:
    import jax
    import jax.numpy as jnp

    from jaxsmpc import qp

    files = sorted(glob.glob(str(suite / "*.npz")))
    if not files:
        raise SystemExit(f"--suite {suite}: no .npz problems there")
    names = [Path(f).stem for f in files]
    problems = [load_suite_problem(f) for f in files]
    groups: dict[tuple, list[int]] = {}
    for i, (_, (P, q, A, l, u)) in enumerate(problems):
        groups.setdefault((q.size, A.shape[0]), []).append(i)
    dtypes = [jnp.float64, jnp.float32] if jax.config.jax_enable_x64 else [jnp.float32]
    results = {}
    print(f"\n(a) accuracy on {suite} ({len(files)} problems, solved in {len(groups)} batches by shape)")
    for dt in dtypes:
        for tol in TOLS:
            # Termination on the same three conditions the benchmark checks: absolute primal and
            # dual residual and duality gap (eps_rel = 0), a factor 2 inside the tolerance.
            s = qp.Settings(eps_abs=tol / 2, eps_rel=0.0, eps_gap=tol / 2,
                            max_iter=40000 if dt == jnp.float64 else 10000,
                            eps_prim_inf=1e-7, eps_dual_inf=1e-7)  # fmt: skip
            ok = np.zeros(len(files), bool)
            iters = np.zeros(len(files), int)
            t0 = time.perf_counter()
            for idx in groups.values():
                stack = [np.stack([problems[i][1][j] for i in idx]) for j in range(5)]
                sol = qp.solve(*[jnp.asarray(a, dt) for a in stack], settings=s)
                x, y = np.asarray(sol.x, float), np.asarray(sol.y, float)
                for k, i in enumerate(idx):
                    p, d, g = qpbenchmark_metrics(problems[i][0], x[k], y[k])
                    ok[i] = p <= tol and d <= tol and g <= tol
                    iters[i] = int(sol.iterations[k])
            name = jnp.dtype(dt).name
            results[f"{name}@{tol:g}"] = dict(
                dtype=name, tol=tol, success=float(100 * ok.mean()), solved=int(ok.sum()),
                failed=[names[i] for i in np.flatnonzero(~ok)], median_iters=float(np.median(iters)),
                wall_s=time.perf_counter() - t0,
            )  # fmt: skip
    ref = reference_rates(suite / "reference_results.csv", names) if (suite / "reference_results.csv").exists() else {}
    print(f"{'solver':<22} {'1e-3':>7} {'1e-6':>7} {'1e-9':>7}")
    for dt in dtypes:
        name = jnp.dtype(dt).name
        r = [results[f"{name}@{t:g}"]["success"] for t in TOLS]
        print(f"{'jaxsmpc.qp ' + name:<22} {r[0]:>6.1f}% {r[1]:>6.1f}% {r[2]:>6.1f}%")
    for solver, rates in sorted(ref.items()):
        print(f"{solver + ' (CSV)':<22} " + " ".join(f"{rates.get(f'{t:g}', float('nan')):>6.1f}%" for t in TOLS))
    for key, r in results.items():
        if r["failed"]:
            print(f"  {key} fails: {', '.join(r['failed'][:12])}{' …' if len(r['failed']) > 12 else ''}")
    return dict(suite=str(suite), problems=len(files), ours=results, reference=ref)


# ------------------------------------------------------------------------------- MPC QPs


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
        inputs = [jnp.asarray(sc[k], dtype if k != "contact" else bool)
                  for k in ("x0", "x_ref", "theta_ref", "contact", "feet")]  # fmt: skip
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
    print(f"\n(b) CPU speed on the {desc}: n = {qn.shape[1]}, m = {Ad.shape[1]} "
          f"({A.blocks.shape[1]} groups × {A.blocks.shape[2]} rows + {A.dense.shape[1]} dense), {jnp.dtype(dt).name}")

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
    rows.append(dict(solver="quadprog 0.1 (C, dual active set)", latency_ms=1e3 * np.median(qp_t),
                     solved=f"{len(qp_t)}/{nq}"))  # fmt: skip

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
        o_solve.append(median_time(lambda: (m.warm_start(x=np.zeros(qn.shape[1]), y=np.zeros(Ad.shape[1])), m.solve()),
                                   repeat=args.repeat, warmup=False))  # fmt: skip
    rows.append(dict(solver="OSQP (C), setup + solve", latency_ms=1e3 * np.median(o_full)))
    rows.append(dict(solver="OSQP (C), solve only", latency_ms=1e3 * np.median(o_solve)))

    # ours: a jitted single-problem call per QP (no batch axis), default tolerances 1e-3
    ours = {}
    for kkt, tuned in (("cholesky", True), ("inverse", True), ("cholesky", False)):
        s = qp.Settings(kkt_solver=kkt, **(MPC_TUNED if tuned else {}))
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
        ours[kkt] = dict(latency_ms=1e3 * float(np.median(ts)), iters_median=float(np.median(it)),
                         solved=f"{sum(s_ == qp.Status.SOLVED for s_ in st)}/{nq}",
                         objective_rel_err_vs_quadprog=float(np.nanmax(rel)))  # fmt: skip
        rows.append(dict(solver=f"jaxsmpc.qp, jit, one QP, kkt={kkt}", **ours[kkt]))
    print(f"{'solver':<56} {'latency ms':>10} {'iters':>6} {'solved':>7} {'|Δobj| vs quadprog':>18}")
    for r in rows:
        print(f"{r['solver']:<56} {r['latency_ms']:>10.3f} {r.get('iters_median', float('nan')):>6.0f} "
              f"{r.get('solved', ''):>7} {r.get('objective_rel_err_vs_quadprog', float('nan')):>18.1e}")  # fmt: skip
    print(f"  (OSQP objective rel. diff. vs quadprog: {np.nanmax(np.abs(np.array(o_obj) - qp_obj) / np.maximum(1, np.abs(qp_obj))):.1e})")

    # batched throughput on the CPU
    bt = []
    b = args.cpu_batch
    for dtb in ([jnp.float64, jnp.float32] if dt == jnp.float64 else [jnp.float32]):
        (Pb, qb, Ab, lb, ub), _ = headline_qps(args.problem, b, args.seed + 1, dtb)
        for kkt, group in (("cholesky", 0), ("inverse", 0), ("inverse", 1)):
            s = qp.Settings(kkt_solver=kkt, group_size=group, **MPC_TUNED)
            f = jax.jit(lambda *a: qp.solve(*a, settings=s))
            r = jax.block_until_ready(f(Pb, qb, Ab, lb, ub))
            t = median_time(f, Pb, qb, Ab, lb, ub, repeat=max(2, args.repeat // 2), warmup=False)
            bt.append(dict(batch=b, dtype=jnp.dtype(dtb).name, kkt_solver=kkt, group_size=group, qp_per_s=b / t, wall_s=t,
                           solved=float(np.mean(np.asarray(r.status) == qp.Status.SOLVED)),
                           iters_max=int(np.max(r.iterations))))  # fmt: skip
    print(f"batched on the CPU ({info['cpu_count']} cores): quadprog one by one {1e3 / (1e3 * np.median(qp_t)):.0f} QP/s")
    for r in bt:
        groups = f", groups of {r['group_size']}" if r["group_size"] else ""
        print(f"  jaxsmpc.qp batch {r['batch']} {r['dtype']} kkt={r['kkt_solver']}{groups}: {r['qp_per_s']:.0f} QP/s "
              f"(solved {100 * r['solved']:.1f} %, max iters {r['iters_max']})")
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
    x, z, y = jax.lax.scan(step, (jnp.zeros(n, q.dtype) + zero, jnp.zeros(m, q.dtype), jnp.zeros(m, q.dtype)),
                           None, length=iters)[0]  # fmt: skip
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
    import jaxopt

    from jaxsmpc import qp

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

    box = jaxopt.BoxOSQP(tol=1e-3, maxiter=1000, eq_qp_solve="lu", jit=True)

    def jaxopt_solve(P, q, A, l, u):
        r = box.run(params_obj=(P, q), params_eq=A, params_ineq=(l, u))
        return r.params.primal[0], r.params.dual_eq, r.params.primal[1]

    tuned = qp.Settings(kkt_solver="inverse", **MPC_TUNED)
    tuned_plain = qp.Settings(kkt_solver="inverse", residual_rhs=False, **MPC_TUNED)
    tuned_chol = qp.Settings(kkt_solver="cholesky", **MPC_TUNED)
    tuned_compact = qp.Settings(kkt_solver="inverse", compact_fraction=0.25, compact_levels=2, **MPC_TUNED)
    default = qp.Settings(kkt_solver="inverse")
    solvers = {
        "jaxsmpc.qp BlockRows inverse MPC-tuned":
            lambda P, q, A, Ad, l, u: qp.solve(P, q, A, l, u, settings=tuned),
        "jaxsmpc.qp BlockRows inverse MPC-tuned compact":
            lambda P, q, A, Ad, l, u: qp.solve(P, q, A, l, u, settings=tuned_compact),
        "jaxsmpc.qp BlockRows inverse MPC-tuned plain step":
            lambda P, q, A, Ad, l, u: qp.solve(P, q, A, l, u, settings=tuned_plain),
        "jaxsmpc.qp dense-A inverse MPC-tuned":
            lambda P, q, A, Ad, l, u: qp.solve(P, q, Ad, l, u, settings=tuned),
        "jaxsmpc.qp BlockRows cholesky MPC-tuned":
            lambda P, q, A, Ad, l, u: qp.solve(P, q, A, l, u, settings=tuned_chol),
        "jaxsmpc.qp BlockRows inverse defaults":
            lambda P, q, A, Ad, l, u: qp.solve(P, q, A, l, u, settings=default),
        f"plain dense ADMM ({args.baseline_iters} it, inverse)":
            jax.vmap(lambda P, q, A, Ad, l, u: plain_admm(P, q, Ad, l, u, args.baseline_iters)),
        "jaxopt BoxOSQP (vmap, maxiter 1000)":
            jax.vmap(lambda P, q, A, Ad, l, u: jaxopt_solve(P, q, Ad, jnp.maximum(l, -1e20), jnp.minimum(u, 1e20))),
    }  # fmt: skip
    if args.solvers:
        keep = [n for n in solvers if any(t.lower() in n.lower() for t in args.solvers)]
        if not keep:
            raise SystemExit(f"--solvers {args.solvers}: matches none of: {'; '.join(solvers)}")
        solvers = {n: solvers[n] for n in keep}
    print("  SOLVED: the solver's own status; check: OSQP eq. 24 at 1e-3 re-evaluated in float64 on the host")
    print(f"{'solver':<48} {'batch':>6} {'QP/s':>12} {'ms/batch':>10} {'SOLVED':>7} {'check':>7} {'iters':>7} {'compile s':>9}")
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
            row = dict(solver=name, batch=b, qp_per_s=b / t, ms=1e3 * t, converged=float(ok.mean()),
                       status_solved=None if conv is None else float(conv.mean()), iters_max=iters,
                       solved_not_converged=None if conv is None else int(np.sum(conv & ~ok)),
                       compile_s=first - t)  # fmt: skip
            rows.append(row)
            solved = "–" if conv is None else f"{100 * row['status_solved']:.1f}%"
            print(f"{name:<48} {b:>6} {row['qp_per_s']:>12,.0f} {row['ms']:>10.2f} {solved:>7} "
                  f"{100 * row['converged']:>6.1f}% {iters:>7} {row['compile_s']:>9.1f}", flush=True)  # fmt: skip
            save_rows(dict(problem=desc, rows=rows))
    return dict(problem=desc, rows=rows)


# ------------------------------------------------------------------------------- profile

# Peak memory bandwidth [B/s] of cards by `device_kind` substring (vendor data sheets), first match.
PEAK_BANDWIDTH = (("H100 PCIe", 2.0e12), ("H100", 3.35e12), ("H200", 4.8e12), ("A100-SXM4-80GB", 2.04e12),
                  ("A100-PCIE-80GB", 1.94e12), ("A100", 1.56e12), ("L4", 0.3e12))


def peak_bandwidth(device_kind: str) -> float | None:
    return next((bw for name, bw in PEAK_BANDWIDTH if name.lower() in device_kind.lower()), None)


def iteration_bytes(n: int, g: int, r: int, k: int, m_d: int, itemsize: int,
                    kkt_solver: str = "inverse") -> float:
    """Matrix bytes one ADMM iteration reads per QP (vectors left out: they are O(n + m)).

    Either form of the step reads A twice (A d or A x̃, and Aᵀ of a vector) and the KKT inverse
    (n²) or the Cholesky factor's triangle (n(n+1)/2, read twice, forward and back). The residual
    form's restart from the exact residual comes out of the check's products
    (``jaxsmpc.qp.admm.batch_check``, ``check_bytes``), so it reads nothing more.
    """
    a = g * r * k + m_d * n
    kkt = n * n if kkt_solver == "inverse" else n * (n + 1)
    return float(itemsize * (2 * a + kkt))


def check_bytes(n: int, g: int, r: int, k: int, m_d: int, itemsize: int, residual: bool = True,
                certificates: bool = False) -> float:
    """Matrix bytes one termination check reads per QP (``jaxsmpc.qp.admm.batch_check``): P, A
    and Aᵀ at the iterate for the residuals, A at the last step's δx for the dual certificate's
    cone condition, and for the residual form one more Aᵀ product for the next chunk's r
    (``restart_from_check``). ``certificates``: also the products an element makes once its
    certificates' cheaper conditions hold (Pδx and Aᵀδy); on the HyQ MPC QPs that is rare."""
    a = g * r * k + m_d * n
    return float(itemsize * ((2 if certificates else 1) * n * n
                             + (3 + int(residual) + int(certificates)) * a))


def run_profile(args, info) -> dict:
    """Time the parts of a batched solve (float32, the GPU's working precision) at each batch."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from jaxsmpc.control import loop as cl
    from jaxsmpc.qp import admm

    dt = jnp.float32
    s_inv = dataclasses.replace(cl.LOOP_QP, kkt_solver="inverse")
    s_chol = dataclasses.replace(cl.LOOP_QP, kkt_solver="cholesky")
    s_plain = dataclasses.replace(s_inv, residual_rhs=False)
    peak = peak_bandwidth(info["device"])
    rows = []
    vm = jax.vmap
    print(f"\n(profile) parts of a batched solve on {info['device']} ({info['backend']}), float32, "
          f"{s_inv.check_every} iterations per check; peak bandwidth "
          f"{'unknown' if peak is None else f'{peak / 1e12:.2f} TB/s'}")
    print(f"{'batch':>6} {'setup ms':>9} {'chol ms':>8} {'inv ms':>8} {'it chol ms':>10} {'it inv ms':>10} "
          f"{'kB/it':>6} {'GB/s inv':>9} {'of peak':>8} | {'it plain ms':>11} {'GB/s':>7} | {'check ms':>9} "
          f"{'kB':>5} {'GB/s':>7}")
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

        prob = timed("setup", lambda *a: admm.setup_problem(*a, s_inv), P, q, Ab, Ad, l, u)[0]
        rho = vm(lambda pr: admm.rho_vector(pr, s_inv.rho, s_inv))(prob)
        x, z, y = jnp.zeros_like(q), jnp.zeros_like(l), jnp.zeros_like(l)
        carried = vm(admm.exact_restart)(prob, rho, x, z, y)  # as the previous check leaves them
        for name, st in (("chol", s_chol), ("inv", s_inv)):
            F = timed(f"factor_{name}", lambda pr, rv, st=st: admm.factorize(pr, rv, st), prob, rho)
            timed(f"chunk_{name}", lambda *a, st=st: admm.iterate_chunk(*a[:6], st, a[6]), prob, F, rho, x, z, y, carried)
        timed("chunk_plain", lambda *a: admm.iterate_chunk(*a, s_plain), prob, F, rho, x, z, y)  # F: the inverse
        def check(pr, x, z, y, rv):
            # at x = y = 0 (δx = δy = 0) no certificate qualifies: the usual check
            res, pinf, dinf, restart = admm.batch_check(pr, x, z, y, x, y, jnp.ones(x.shape[0], bool), s_inv)
            return res, pinf, dinf, vm(admm.restart_from_check)(pr, restart, rv)

        timed("check", check, prob, x, z, y, rho, batched=True)
        n = q.shape[1]
        _, g, r, k = Ab.shape
        nbytes = iteration_bytes(n, g, r, k, Ad.shape[1], jnp.dtype(dt).itemsize)
        ncheck = check_bytes(n, g, r, k, Ad.shape[1], jnp.dtype(dt).itemsize)
        bw = b * nbytes / (t["chunk_inv"] / s_inv.check_every)
        bw_plain = b * nbytes / (t["chunk_plain"] / s_inv.check_every)
        bw_check = b * ncheck / t["check"]
        row = dict(batch=b, problem=desc, **{f"{key}_ms": 1e3 * v for key, v in t.items()},
                   iteration_bytes_per_qp=nbytes, bandwidth_inv=bw,
                   bandwidth_fraction=None if peak is None else bw / peak,
                   bandwidth_plain=bw_plain,
                   bandwidth_fraction_plain=None if peak is None else bw_plain / peak,
                   check_bytes_per_qp=ncheck, bandwidth_check=bw_check)  # fmt: skip
        rows.append(row)
        frac = "–" if peak is None else f"{100 * bw / peak:.0f} %"
        print(f"{b:>6} {row['setup_ms']:>9.2f} {row['factor_chol_ms']:>8.2f} {row['factor_inv_ms']:>8.2f} "
              f"{row['chunk_chol_ms']:>10.2f} {row['chunk_inv_ms']:>10.2f} {nbytes / 1e3:>6.0f} {bw / 1e9:>9.1f} "
              f"{frac:>8} | {row['chunk_plain_ms']:>11.2f} {bw_plain / 1e9:>7.1f} | {row['check_ms']:>9.2f} "
              f"{ncheck / 1e3:>5.0f} {bw_check / 1e9:>7.1f}", flush=True)  # fmt: skip
    print("  it: one chunk of check_every iterations; kB/it: matrix bytes an inverse-KKT iteration reads per QP "
          "(iteration_bytes, either form); GB/s: those bytes over the batch's time per iteration; plain: the same "
          "chunk without the residual-form step (residual_rhs=False); check: one termination check with the "
          "residual form's restart, no certificate qualifying (check_bytes)")
    return dict(peak_bandwidth=peak, rows=rows)


# ------------------------------------------------------------------------------- main


def main(args: argparse.Namespace) -> int:
    import jax

    backend = jax.default_backend()
    parts = args.parts or (["accuracy", "cpu"] if backend == "cpu" else ["gpu"])
    suite = None
    if "accuracy" in parts:
        suite = Path(args.suite) if args.suite else default_suite()
        if suite is None:
            raise SystemExit("no QP test set found at ../shared/qpbench; pass --suite DIR "
                             "(a folder of mpc_qpbenchmark .npz problems)")  # fmt: skip
        if not suite.is_dir():
            raise SystemExit(f"--suite {suite}: not a folder")
    if any(b < 1 for b in args.batches) or args.repeat < 1 or args.latency_qps < 1:
        raise SystemExit("--batches, --repeat and --latency-qps must be >= 1")
    info = dict(backend=backend, device=str(jax.devices()[0].device_kind), jax=jax.__version__,
                x64=bool(jax.config.jax_enable_x64), cpu=platform.processor() or platform.machine(),
                cpu_count=os.cpu_count())  # fmt: skip
    try:
        with open("/proc/cpuinfo") as fh:
            info["cpu"] = next(ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"jaxsmpc bench qp — {backend} ({info['device']}), {info['cpu']} × {info['cpu_count']}, jax {info['jax']}")
    out = dict(info=info)

    def save():
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(out, fh, indent=2, default=float)

    if "accuracy" in parts:
        out["accuracy"] = run_accuracy(suite, info)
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
