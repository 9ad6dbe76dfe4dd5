"""A fresh QP test set: the problem classes of OSQP's benchmark (Stellato et al., "OSQP: an operator
splitting solver for quadratic programs", 2020, Appendix A), generated from their descriptions at
small sizes, plus problems whose answer is an infeasibility certificate.

It is the set the solver is *measured* on, not tuned on (`jaxsmpc.qp.hard_problems` is the
development set): `jaxsmpc bench qp --suite fresh`. The form is mpc_qpbenchmark's (min ½xᵀPx + qᵀx
s.t. Gx <= h, Ax = b, lb <= x <= ub; absent parts None), as `jaxsmpc.bench.qp_suite` scores it.

Solvable classes (``CLASSES``), each at two sizes (``SIZES``, the class's dimension parameter):
  random     P = MMᵀ + 0.01·I (M 15 % dense), q ~ N(0, 1), 10n two-sided rows −u <= Gx <= u, u ~ U(0, 1);
  eq         the same P and q, n/2 equalities Ax = b at a random point;
  portfolio  n assets, k = ⌈n/10⌉ factors: min xᵀDx + yᵀy − μᵀx/γ, y = Fᵀx, 1ᵀx = 1, x >= 0;
  lasso      n features, m = 2n samples: min ½yᵀy + λ1ᵀt, y = Ax − b, −t <= x <= t, λ = ‖Aᵀb‖∞/5;
  huber      n features, m = 2n samples: min ½uᵀu + 1ᵀ(r + s), Ax − b − u = r − s, r, s >= 0, 5 % outliers;
  svm        n features, m = 2n samples: min xᵀx + λ1ᵀt, t >= diag(b)Ax + 1, t >= 0, λ = 1;
  control    n states, n/2 inputs, horizon 10: Σ xᵀQx + uᵀRu, x⁺ = Ax + Bu, |x| <= 1 (x₀ inside), |u| <= 1.
Certificate classes (``CERTIFICATE_CLASSES``, expected status in ``EXPECTED``):
  infeasible  a random QP with three rows a x <= 1, b x <= 1, −(a + b) x <= −3 (no x meets all three);
  unbounded   a rank-deficient P, rows with Gd <= 0 along a null direction d of P, qᵀd < 0.
"""

from __future__ import annotations

import numpy as np

CLASSES = ("random", "eq", "portfolio", "lasso", "huber", "svm", "control")
CERTIFICATE_CLASSES = ("infeasible", "unbounded")
SIZES = (8, 16)
EXPECTED = {"infeasible": "PRIMAL_INFEASIBLE", "unbounded": "DUAL_INFEASIBLE"}


def _sparse(rng, shape, density=0.15):
    return rng.normal(size=shape) * (rng.random(shape) < density)


def _parts(P, q, G=None, h=None, A=None, b=None, lb=None, ub=None) -> dict:
    return dict(P=np.asarray(P, float), q=np.asarray(q, float), G=G, h=h, A=A, b=b, lb=lb, ub=ub)


def _random(rng, n):
    M = _sparse(rng, (n, n))
    P = M @ M.T + 1e-2 * np.eye(n)
    G = _sparse(rng, (10 * n, n))
    u = rng.random(10 * n)
    return _parts(P, rng.normal(size=n), G=np.vstack([G, -G]), h=np.r_[u, u])


def _eq(rng, n):
    M = _sparse(rng, (n, n))
    A = _sparse(rng, (n // 2, n)) + np.eye(n // 2, n)  # full row rank
    return _parts(M @ M.T + 1e-2 * np.eye(n), rng.normal(size=n), A=A, b=A @ rng.normal(size=n))


def _portfolio(rng, n):
    k = int(np.ceil(n / 10))
    D = np.diag(rng.random(n) * np.sqrt(k))
    F = rng.normal(size=(n, k)) * (rng.random((n, k)) < 0.5)
    P = 2.0 * np.block([[D, np.zeros((n, k))], [np.zeros((k, n)), np.eye(k)]])
    q = np.r_[-rng.normal(size=n), np.zeros(k)]  # γ = 1
    A = np.block([[F.T, -np.eye(k)], [np.ones((1, n)), np.zeros((1, k))]])
    b = np.r_[np.zeros(k), 1.0]
    return _parts(P, q, A=A, b=b, lb=np.r_[np.zeros(n), np.full(k, -np.inf)])


def _lasso(rng, n):
    m = 2 * n
    Ad = _sparse(rng, (m, n))
    x_true = rng.normal(scale=1 / np.sqrt(n), size=n) * (rng.random(n) < 0.5)
    bd = Ad @ x_true + rng.normal(size=m)
    lam = np.abs(Ad.T @ bd).max() / 5
    # variables (x, y, t): y = Ax − b, x − t <= 0, −x − t <= 0
    P = np.zeros((2 * n + m, 2 * n + m))
    P[n : n + m, n : n + m] = np.eye(m)
    q = np.r_[np.zeros(n + m), lam * np.ones(n)]
    A = np.hstack([Ad, -np.eye(m), np.zeros((m, n))])
    I, Z = np.eye(n), np.zeros((n, m))
    G = np.vstack([np.hstack([I, Z, -I]), np.hstack([-I, Z, -I])])
    return _parts(P, q, G=G, h=np.zeros(2 * n), A=A, b=bd)


def _huber(rng, n):
    m = 2 * n
    Ad = _sparse(rng, (m, n))
    x_true = rng.normal(scale=1 / np.sqrt(n), size=n)
    outlier = rng.random(m) < 0.05
    noise = np.where(outlier, rng.uniform(0, 10, size=m), rng.normal(scale=0.5, size=m))
    bd = Ad @ x_true + noise
    # variables (x, u, r, s): Ax − u − r + s = b, r, s >= 0
    N = n + 3 * m
    P = np.zeros((N, N))
    P[n : n + m, n : n + m] = np.eye(m)
    q = np.r_[np.zeros(n + m), np.ones(2 * m)]
    A = np.hstack([Ad, -np.eye(m), -np.eye(m), np.eye(m)])
    lb = np.r_[np.full(n + m, -np.inf), np.zeros(2 * m)]
    return _parts(P, q, A=A, b=bd, lb=lb)


def _svm(rng, n):
    m = 2 * n
    b = np.r_[np.ones(m // 2), -np.ones(m - m // 2)]
    Ad = (rng.normal(size=(m, n)) + b[:, None] / n) / np.sqrt(n) * (rng.random((m, n)) < 0.15)
    # variables (x, t): diag(b)Ax − t <= −1, t >= 0
    P = np.zeros((n + m, n + m))
    P[:n, :n] = 2.0 * np.eye(n)
    q = np.r_[np.zeros(n), np.ones(m)]
    G = np.hstack([b[:, None] * Ad, -np.eye(m)])
    return _parts(P, q, G=G, h=-np.ones(m), lb=np.r_[np.full(n, -np.inf), np.zeros(m)])


def _control(rng, n, T=10):
    nu = max(1, n // 2)
    Ad = np.eye(n) + rng.normal(scale=0.1, size=(n, n))
    Bd = rng.normal(size=(n, nu))
    Q = np.diag(rng.uniform(0, 10, size=n) * (rng.random(n) < 0.7))
    R = 0.1 * np.eye(nu)
    x0 = rng.uniform(-0.5, 0.5, size=n)
    # variables (x_1..x_T, u_0..u_{T-1}); x_{t+1} = A x_t + B u_t
    nx, nv = T * n, T * n + T * nu
    P = np.zeros((nv, nv))
    for t in range(T):
        P[t * n : (t + 1) * n, t * n : (t + 1) * n] = 2.0 * (10.0 * Q if t == T - 1 else Q)
        P[nx + t * nu : nx + (t + 1) * nu, nx + t * nu : nx + (t + 1) * nu] = 2.0 * R
    A = np.zeros((nx, nv))
    b = np.zeros(nx)
    for t in range(T):
        A[t * n : (t + 1) * n, t * n : (t + 1) * n] = -np.eye(n)
        A[t * n : (t + 1) * n, nx + t * nu : nx + (t + 1) * nu] = Bd
        if t == 0:
            b[:n] = -Ad @ x0
        else:
            A[t * n : (t + 1) * n, (t - 1) * n : t * n] = Ad
    return _parts(P, np.zeros(nv), A=A, b=b, lb=-np.ones(nv), ub=np.ones(nv))


def _infeasible(rng, n):
    p = _random(rng, n)
    a, b = rng.normal(size=n), rng.normal(size=n)
    p["G"] = np.vstack([p["G"], a, b, -(a + b)])
    p["h"] = np.r_[p["h"], 1.0, 1.0, -3.0]
    return p


def _unbounded(rng, n):
    M = rng.normal(size=(n, n // 2))
    P = M @ M.T  # rank n/2
    d = np.linalg.svd(M.T)[2][-1]  # a null direction of P
    G = rng.normal(size=(2 * n, n))
    G = np.where((G @ d > 0)[:, None], -G, G)  # Gd <= 0: moving along d never leaves Gx <= h
    q = rng.normal(size=n)
    q -= (q @ d + 1.0) * d  # qᵀd = −1
    return _parts(P, q, G=G, h=rng.random(2 * n))


_MAKERS = dict(
    random=_random,
    eq=_eq,
    portfolio=_portfolio,
    lasso=_lasso,
    huber=_huber,
    svm=_svm,
    control=_control,
    infeasible=_infeasible,
    unbounded=_unbounded,
)


def fresh_set(per_size: int = 3, seed: int = 2026, certificates: bool = True) -> list[tuple[str, dict]]:
    """(name, parts) for every class, size and instance (3 per size: 42 solvable problems and 12 with
    a certificate), in a fixed order; parts as `jaxsmpc.qp.hard_problems.dev_set` gives them."""
    classes = CLASSES + (CERTIFICATE_CLASSES if certificates else ())
    out = []
    for ci, kind in enumerate(classes):
        for n in SIZES:
            for k in range(per_size):
                rng = np.random.default_rng([seed, ci, n, k])
                out.append((f"{kind.upper()}_{n}_{k}", _MAKERS[kind](rng, n)))
    return out


def expected_status(name: str) -> str | None:
    """The status a problem of the fresh set must end in if it ends in a certificate: PRIMAL_INFEASIBLE
    or DUAL_INFEASIBLE for the certificate classes, None (a solution) for the others."""
    return EXPECTED.get(name.split("_")[0].lower())
