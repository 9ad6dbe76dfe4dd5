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
        z = y[i : i + h.size]
        i += h.size
        prim.append(np.max(G @ x - h))
        dual = dual + G.T @ z
        gap += h @ z
    if A is not None:
        yy = y[i : i + b.size]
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
            s = qp.Settings(
                eps_abs=tol / 2,
                eps_rel=0.0,
                eps_gap=tol / 2,
                max_iter=40000 if dt == jnp.float64 else 10000,
                eps_prim_inf=1e-7,
                eps_dual_inf=1e-7,
            )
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
                dtype=name,
                tol=tol,
                success=float(100 * ok.mean()),
                solved=int(ok.sum()),
                failed=[names[i] for i in np.flatnonzero(~ok)],
                median_iters=float(np.median(iters)),
                wall_s=time.perf_counter() - t0,
            )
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


# ------------------------------------------------------------------ side by side with OSQP, Clarabel

COMPARE_TOLS = (1e-3, 1e-6)
# Clarabel's status for a problem whose answer is a certificate -> the jaxsmpc.qp.Status name
_CERTIFICATES = {"PrimalInfeasible": "PRIMAL_INFEASIBLE", "DualInfeasible": "DUAL_INFEASIBLE"}


def suite_problems(suite: str | Path):
    """(names, problems) of ``suite``: 'dev' (the generated development set,
    `jaxsmpc.qp.hard_problems`) or a folder of mpc_qpbenchmark .npz files; each problem is
    (parts, (P, q, A, l, u)) as `load_suite_problem` gives it."""
    if str(suite) in ("dev", "fresh"):
        from jaxsmpc.qp.benchmark_problems import fresh_set
        from jaxsmpc.qp.hard_problems import dev_set, rows_form

        named = dev_set() if str(suite) == "dev" else fresh_set()
        return [n for n, _ in named], [(p, rows_form(p)) for _, p in named]
    files = sorted(glob.glob(str(Path(suite) / "*.npz")))
    if not files:
        raise SystemExit(f"--suite {suite}: no .npz problems there")
    return [Path(f).stem for f in files], [load_suite_problem(f) for f in files]


def osqp_solve(P, q, A, l, u, tol: float, max_iter: int):
    """OSQP 1.x at eps_abs = tol, eps_rel = 0, its other defaults (the duality-gap check on)."""
    import osqp
    import scipy.sparse as sp

    s = osqp.OSQP()
    s.setup(
        sp.csc_matrix(np.triu(P)),
        q,
        sp.csc_matrix(A),
        np.maximum(l, -1e30),
        np.minimum(u, 1e30),
        eps_abs=tol,
        eps_rel=0.0,
        max_iter=max_iter,
        verbose=False,
    )
    r = s.solve()
    return np.asarray(r.x, float), np.asarray(r.y, float), str(r.info.status)


def clarabel_solve(parts, tol: float):
    """Clarabel at tol_feas = tol_gap_abs = tol, tol_gap_rel = 0; (x, y) in the rows' order [G; A; box]."""
    import clarabel
    import scipy.sparse as sp

    P, q, G, h, A, b, lb, ub = (parts[k] for k in ("P", "q", "G", "h", "A", "b", "lb", "ub"))
    n = q.size
    eye = np.eye(n)
    fu = np.isfinite(ub) if ub is not None else np.zeros(n, bool)
    fl = np.isfinite(lb) if lb is not None else np.zeros(n, bool)
    Ms = [m for m in (A, G, eye[fu], -eye[fl]) if m is not None]
    bs = [v for v in (b, h, ub[fu] if ub is not None else None, -lb[fl] if lb is not None else None) if v is not None]
    me = 0 if A is None else b.size
    cones = ([clarabel.ZeroConeT(me)] if me else []) + [clarabel.NonnegativeConeT(sum(v.size for v in bs) - me)]
    st = clarabel.DefaultSettings()
    st.verbose = False
    st.tol_feas = st.tol_gap_abs = tol
    st.tol_gap_rel = 0.0
    r = clarabel.DefaultSolver(
        sp.csc_matrix(np.triu(P)), q, sp.csc_matrix(np.vstack(Ms)), np.concatenate(bs), cones, st
    ).solve()
    x, zc = np.asarray(r.x, float), np.asarray(r.z, float)
    ya, i = zc[:me], me
    yg = zc[i : i + (0 if G is None else h.size)]
    i += yg.size
    zb = np.zeros(n)
    zb[fu] += zc[i : i + fu.sum()]
    zb[fl] -= zc[i + fu.sum() :]
    y = np.concatenate([yg, ya] + ([zb] if lb is not None or ub is not None else []))
    return x, y, str(r.status), float(r.obj_val)


def parse_settings(spec: str | None) -> dict:
    """``field=value,...`` over `jaxsmpc.qp.Settings` (bool, int, float, None, str by the field's
    default), for ``--qp-settings``; a bad field or value raises SystemExit naming it."""
    import dataclasses

    from jaxsmpc import qp

    if not spec:
        return {}
    defaults = qp.Settings()
    out = {}
    for item in spec.split(","):
        key, eq, val = (t.strip() for t in item.partition("="))
        if not eq or not hasattr(defaults, key):
            raise SystemExit(f"--qp-settings: {item!r} is not field=value with a field of jaxsmpc.qp.Settings")
        cur = getattr(defaults, key)
        try:
            if val.lower() == "none":
                out[key] = None
            elif isinstance(cur, bool):
                out[key] = {"true": True, "false": False}[val.lower()]
            elif isinstance(cur, int):
                out[key] = int(val)
            elif isinstance(cur, float) or cur is None:
                out[key] = float(val)
            else:
                out[key] = val
        except (KeyError, ValueError):
            raise SystemExit(f"--qp-settings: {item!r}: bad value for {key} (default {cur!r})") from None
    try:
        dataclasses.replace(defaults, **out)
    except ValueError as e:
        raise SystemExit(f"--qp-settings: {e}") from None
    return out


def run_compare(suite, max_iter: int = 10000, overrides: dict | None = None, pad: bool = False) -> dict:
    """Success rates (qpbenchmark's: primal residual, dual residual, duality gap all <= tol) of
    jaxsmpc.qp at its defaults (eps_abs = tol, eps_rel = 0, ``max_iter``; ``overrides``: other
    `Settings` fields), float64, OSQP and
    Clarabel on ``suite``, in this process, at ``COMPARE_TOLS``; and, for jaxsmpc.qp, every SOLVED
    element whose residuals fail the tolerance it was given (there should be none)."""
    import jax.numpy as jnp

    from jaxsmpc import qp

    names, problems = suite_problems(suite)
    groups: dict[tuple, list[int]] = {}
    for i, (_, (P, q, A, l, u)) in enumerate(problems):
        shape = (q.size, A.shape[0])
        groups.setdefault(qp.bucket(*shape) if pad else shape, []).append(i)
    ref = [clarabel_solve(p, 1e-10) for p, _ in problems]
    ref_obj = [r[3] for r in ref]
    # a problem whose reference ends in a certificate is scored by the status each solver gives it
    expect = [_CERTIFICATES.get(r[2]) for r in ref]
    out: dict = dict(
        suite=str(suite),
        problems=len(names),
        rates={},
        failed={},
        wall_s={},
        dishonest={},
        false_certificates={},
        certificates=int(sum(e is not None for e in expect)),
    )
    print(
        f"\n(b) {suite}: {len(names)} problems, side by side in this run, float64, eps_rel = 0, "
        f"max_iter = {max_iter}{', ' + str(overrides) if overrides else ''}"
        f"{f', padded to {len(groups)} power-of-two buckets' if pad else f', {len(groups)} shapes'}"
    )
    out["programs"] = len(groups)
    for tol in COMPARE_TOLS:
        ok = {k: np.zeros(len(names), bool) for k in ("jaxsmpc.qp", "OSQP", "Clarabel")}
        status = np.zeros(len(names), int)
        t0 = time.perf_counter()
        s = qp.Settings(**{**dict(eps_abs=tol, eps_rel=0.0, max_iter=max_iter), **(overrides or {})})
        for key, idx in groups.items():
            forms = [problems[i][1] for i in idx]
            if pad:
                forms = [qp.pad(*f, *key) for f in forms]
            stack = [np.stack([f[j] for f in forms]) for j in range(5)]
            sol = qp.solve(*[jnp.asarray(a, jnp.float64) for a in stack], settings=s)
            x, y = np.asarray(sol.x, float), np.asarray(sol.y, float)
            if pad:  # each problem's own block of the padded solution
                x = [x[k, : problems[i][1][1].size] for k, i in enumerate(idx)]
                y = [y[k, : problems[i][1][3].size] for k, i in enumerate(idx)]
            for k, i in enumerate(idx):
                status[i] = int(sol.status[k])
                if expect[i] is not None:
                    ok["jaxsmpc.qp"][i] = qp.Status(status[i]).name == expect[i]
                else:
                    ok["jaxsmpc.qp"][i] = max(qpbenchmark_metrics(problems[i][0], x[k], y[k])) <= tol
        out["wall_s"][f"jaxsmpc.qp@{tol:g}"] = time.perf_counter() - t0
        solved = status == int(qp.Status.SOLVED)
        out["dishonest"][f"{tol:g}"] = [names[i] for i in np.flatnonzero(solved & ~ok["jaxsmpc.qp"])]
        cert = np.isin(status, [int(qp.Status.PRIMAL_INFEASIBLE), int(qp.Status.DUAL_INFEASIBLE)])
        out["false_certificates"][f"{tol:g}"] = [
            names[i] for i in np.flatnonzero(cert) if qp.Status(status[i]).name != expect[i]
        ]
        t0 = time.perf_counter()
        for i, (parts, form) in enumerate(problems):
            x, y, st = osqp_solve(*form, tol, max_iter)
            if expect[i] is not None:
                ok["OSQP"][i] = st.replace("_", " ").lower() == expect[i].replace("_", " ").lower()
            else:
                ok["OSQP"][i] = np.all(np.isfinite(x)) and max(qpbenchmark_metrics(parts, x, y)) <= tol
        out["wall_s"][f"OSQP@{tol:g}"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        for i, (parts, _) in enumerate(problems):
            x, y, st, _ = clarabel_solve(parts, tol)
            if expect[i] is not None:
                ok["Clarabel"][i] = _CERTIFICATES.get(st) == expect[i]
            else:
                ok["Clarabel"][i] = np.all(np.isfinite(x)) and max(qpbenchmark_metrics(parts, x, y)) <= tol
        out["wall_s"][f"Clarabel@{tol:g}"] = time.perf_counter() - t0
        for k, v in ok.items():
            out["rates"].setdefault(k, {})[f"{tol:g}"] = float(100 * v.mean())
            out["failed"][f"{k}@{tol:g}"] = [names[i] for i in np.flatnonzero(~v)]
        out.setdefault("status", {})[f"{tol:g}"] = {names[i]: qp.Status(int(status[i])).name for i in range(len(names))}
    out["reference_objective"] = dict(zip(names, ref_obj))
    print(f"{'solver':<14} " + " ".join(f"{t:>7g}" for t in COMPARE_TOLS) + "   wall [s]")
    for k, rates in out["rates"].items():
        walls = "/".join(f"{out['wall_s'][f'{k}@{t:g}']:.1f}" for t in COMPARE_TOLS)
        print(f"{k:<14} " + " ".join(f"{rates[f'{t:g}']:>6.1f}%" for t in COMPARE_TOLS) + f"   {walls}")
    for key, f in out["failed"].items():
        if f:
            print(f"  {key} fails: {', '.join(f[:16])}{' …' if len(f) > 16 else ''}")
    for tol, d in out["dishonest"].items():
        print(f"  jaxsmpc.qp SOLVED but outside tolerance {tol}: {len(d)}{': ' + ', '.join(d) if d else ''}")
    for tol, d in out["false_certificates"].items():
        print(
            f"  jaxsmpc.qp certificates the reference contradicts at {tol}: {len(d)}{': ' + ', '.join(d) if d else ''}"
        )
    if out["certificates"]:
        print(
            f"  ({out['certificates']} problems with an infeasibility certificate as the reference's answer, "
            f"scored by the status each solver reports)"
        )
    return out
