"""A development set of hard QPs, generated deterministically: the classes a general QP solver
has to survive beyond the MPC's well-scaled problems.

Every problem is built from a chosen primal-dual pair (x*, y*) that satisfies the KKT conditions
(stationarity Px* + q + Gᵀz* + Aᵀy* + z_box* = 0, complementarity, feasibility), so each one has a
solution whatever its conditioning. The form is mpc_qpbenchmark's: min ½xᵀPx + qᵀx s.t. Gx <= h,
Ax = b, lb <= x <= ub (any part may be absent), so `jaxsmpc bench qp --suite` scores it as it scores
that benchmark's problems (`jaxsmpc.bench.qp_suite`).

Classes (``CLASSES``), each at sizes up to 300 variables and 600 rows:
  lp          P = 0 or a rank-deficient P (rank n/5), inequalities and a box;
  eq          equality-heavy: 0.6·n equalities, a few inequalities, a box;
  scaled      rows, columns and the cost scaled by 10^U(-2, 2): entries spanning 1e-4 to 1e4;
  illcond     P with eigenvalues spread over 1e-6 to 1e4;
  degenerate  more rows active at x* than variables, half of them with zero multipliers, and
              duplicated rows;
  near_infeasible  a feasible set of width 1e-6 to 1e-4 in many directions (pairs of nearly
              opposite rows), plus nearly dependent equalities.
"""

from __future__ import annotations

import numpy as np

CLASSES = ("lp", "eq", "scaled", "illcond", "degenerate", "near_infeasible")
SIZES = ((20, 40), (60, 120), (150, 300), (300, 600))  # (n, rows of G and A together)


def _kkt_rows(rng, G, x, active: float, weak: float = 0.0):
    """h and multipliers z >= 0 for Gx <= h: a share ``active`` of the rows active at x (of those a
    share ``weak`` with zero multiplier), the others with slack."""
    mg = G.shape[0]
    gx = G @ x
    act = rng.random(mg) < active
    h = gx + np.where(act, 0.0, 0.1 + rng.random(mg))
    z = np.where(act, 0.1 + rng.random(mg), 0.0)
    z = np.where(act & (rng.random(mg) < weak), 0.0, z)
    return h, z


def _box(rng, x, n, active: float):
    """lb <= x <= ub with a share ``active`` of the bounds active at x and their multipliers."""
    lb, ub = x - 1.0 - rng.random(n), x + 1.0 + rng.random(n)
    zb = np.zeros(n)
    act = rng.random(n) < active
    upper = rng.random(n) < 0.5
    ub = np.where(act & upper, x, ub)
    lb = np.where(act & ~upper, x, lb)
    zb = np.where(act & upper, 0.1 + rng.random(n), zb)
    zb = np.where(act & ~upper, -0.1 - rng.random(n), zb)
    return lb, ub, zb


def _psd(rng, n, rank=None, eig=None):
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    if eig is None:
        k = n if rank is None else rank
        M = rng.standard_normal((n, k))
        return M @ M.T / k
    return (Q * eig) @ Q.T


def _problem(kind: str, n: int, rows: int, rng):
    x = rng.standard_normal(n)
    P = G = h = A = b = lb = ub = None
    z = y = zb = None
    if kind == "lp":
        P = np.zeros((n, n)) if rng.random() < 0.5 else _psd(rng, n, rank=max(1, n // 5))
        G = rng.standard_normal((rows, n))
        h, z = _kkt_rows(rng, G, x, active=min(0.9, 0.8 * n / rows))
        lb, ub, zb = _box(rng, x, n, active=0.3)
    elif kind == "eq":
        P = _psd(rng, n, rank=max(1, n // 2))
        me = int(0.6 * n)
        A = rng.standard_normal((me, n))
        b = A @ x
        y = rng.standard_normal(me)
        G = rng.standard_normal((rows - me, n))
        h, z = _kkt_rows(rng, G, x, active=0.3)
        lb, ub, zb = _box(rng, x, n, active=0.2)
    elif kind == "scaled":
        dc = 10.0 ** rng.uniform(-2, 2, n)
        dr = 10.0 ** rng.uniform(-2, 2, rows)
        P = dc[:, None] * _psd(rng, n) * dc[None, :] * 10.0 ** rng.uniform(-1, 1)
        G = dr[:, None] * rng.standard_normal((rows, n)) * dc[None, :]
        x = x / dc
        h, z = _kkt_rows(rng, G, x, active=0.4)
        z = z / dr  # multipliers on the scaled rows
    elif kind == "illcond":
        P = _psd(rng, n, eig=10.0 ** rng.uniform(-6, 4, n))
        me = n // 10
        A = rng.standard_normal((me, n))
        b = A @ x
        y = rng.standard_normal(me)
        G = rng.standard_normal((rows - me, n))
        h, z = _kkt_rows(rng, G, x, active=0.4)
    elif kind == "degenerate":
        P = _psd(rng, n, rank=max(1, n // 3))
        base = rng.standard_normal((rows // 2, n))
        G = np.vstack([base, base[: rows - rows // 2]])  # duplicated rows
        h, z = _kkt_rows(rng, base, x, active=min(1.0, 1.2 * n / base.shape[0]), weak=0.5)
        h = np.concatenate([h, h[: rows - rows // 2]])
        z = np.concatenate([z, np.zeros(rows - rows // 2)])
    elif kind == "near_infeasible":
        P = _psd(rng, n)
        k = rows // 4
        base = rng.standard_normal((k, n))
        width = 10.0 ** rng.uniform(-6, -4, k)
        # a x <= a x* + w and -a x <= -a x* (a slab of width w), the upper side active
        G1 = np.vstack([base, -base])
        h1 = np.concatenate([base @ x + 0.0, -(base @ x) + width])
        z1 = np.concatenate([0.1 + rng.random(k), np.zeros(k)])
        me = max(1, n // 10)
        A0 = rng.standard_normal((me, n))
        A = np.vstack([A0, A0[:1] + 1e-7 * rng.standard_normal((1, n))])  # nearly dependent
        b = A @ x
        y = np.concatenate([rng.standard_normal(me), [0.0]])
        G2 = rng.standard_normal((rows - 2 * k - A.shape[0], n))
        h2, z2 = _kkt_rows(rng, G2, x, active=0.3)
        G, h, z = np.vstack([G1, G2]), np.concatenate([h1, h2]), np.concatenate([z1, z2])
    else:
        raise ValueError(f"kind = {kind!r} is not one of {CLASSES}")
    grad = P @ x
    if G is not None:
        grad = grad + G.T @ z
    if A is not None:
        grad = grad + A.T @ y
    if lb is not None:
        grad = grad + zb
    q = -grad
    return dict(P=P, q=q, G=G, h=h, A=A, b=b, lb=lb, ub=ub), x


def hard_problem(kind: str, n: int, rows: int, seed=0) -> dict:
    """One problem of class ``kind`` with n variables and ``rows`` rows of G and A: its parts."""
    return _problem(kind, n, rows, np.random.default_rng(seed))[0]


def rows_form(parts: dict):
    """(P, q, A, l, u) with l <= Ax <= u of mpc_qpbenchmark parts, rows [G; A; I] (the identity
    rows only with bounds), the order `jaxsmpc.bench.qp_suite` scores multipliers in."""
    n = parts["q"].size
    rows, lo, up = [], [], []
    if parts["G"] is not None:
        rows.append(parts["G"]), lo.append(np.full(parts["h"].size, -np.inf)), up.append(parts["h"])
    if parts["A"] is not None:
        rows.append(parts["A"]), lo.append(parts["b"]), up.append(parts["b"])
    if parts["lb"] is not None or parts["ub"] is not None:
        rows.append(np.eye(n))
        lo.append(parts["lb"] if parts["lb"] is not None else np.full(n, -np.inf))
        up.append(parts["ub"] if parts["ub"] is not None else np.full(n, np.inf))
    return parts["P"], parts["q"], np.vstack(rows), np.concatenate(lo), np.concatenate(up)


def dev_set(per_size: int = 2, seed: int = 0) -> list[tuple[str, dict]]:
    """The development set: (name, parts) for every class, size and instance, in a fixed order.

    ``per_size`` instances per class and size (2: 48 problems). parts: P, q, G, h, A, b, lb, ub as
    NumPy float64 (None where absent), mpc_qpbenchmark's form."""
    out = []
    for ci, kind in enumerate(CLASSES):
        for si, (n, rows) in enumerate(SIZES):
            for k in range(per_size):
                rng = np.random.default_rng([seed, ci, si, k])
                parts, _ = _problem(kind, n, rows, rng)
                out.append((f"{kind.upper()}_{n}_{k}", parts))
    return out


def write_suite(folder, per_size: int = 2, seed: int = 0) -> list[str]:
    """Write the development set into ``folder`` as mpc_qpbenchmark .npz files; their names."""
    from pathlib import Path

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for name, parts in dev_set(per_size, seed):
        np.savez(
            folder / f"{name}.npz", **{k: (v if v is not None else np.array(None, object)) for k, v in parts.items()}
        )
        names.append(name)
    return names
