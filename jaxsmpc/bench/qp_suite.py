"""The accuracy part of `jaxsmpc bench qp`: a folder of QPs (the mpc_qpbenchmark format), scored as
qpbenchmark scores them (primal residual, dual residual and duality gap all within tolerance)."""

from __future__ import annotations

import glob
import time
from pathlib import Path

import numpy as np


TOLS = (1e-3, 1e-6, 1e-9)
CSV_SETTINGS = {1e-3: "low_accuracy", 1e-6: "mid_accuracy", 1e-9: "high_accuracy"}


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
