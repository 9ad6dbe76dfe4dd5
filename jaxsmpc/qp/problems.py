"""Test and benchmark QPs: random problems with a known solution, and a synthetic HyQ MPC QP.

The synthetic MPC QP has the shape and sparsity of the condensed centroidal MPC of the thesis
(eq. 60-64, 75, 50, 52, 65-69): horizon N = 12, 12 forces per step (n = 144), per foot and step
five friction-pyramid / normal-force rows on that foot's three forces (swing feet: three
zero-force equality rows instead), and 4 dense angular-velocity rows per step (48). The cost
weights follow eq. 86 (Q up to 200, R = 1e-10, R_L = 1e-4 on L̇), so P is badly conditioned.
Dynamics are a simplified centroidal model (Θ̇ ≈ ω) with random foot positions and trot phase;
it stands in for the real QP wherever that is not at hand.
"""

from __future__ import annotations

import numpy as np
import jax
import jax.numpy as jnp

from jaxsmpc.qp._types import BlockRows

HORIZON = 12
TS = 0.04
MASS = 85.0
INERTIA = (4.0, 11.0, 12.5)
MU = 0.7
F_MIN, F_MAX = 10.0, 1000.0
OMEGA_MAX = (0.5, 0.4)
Q_WEIGHTS = (200.0, 200.0, 50.0, 1.0, 1.0, 50.0, 1.0, 1.0, 1.0, 1.0, 1.0, 50.0)
R_WEIGHT = 1e-10
R_L_WEIGHT = 1e-4
DUTY = 0.65
F_STEP = 1.4
_NOMINAL_FEET = ((0.37, 0.21), (0.37, -0.21), (-0.37, 0.21), (-0.37, -0.21))  # LF RF LH RH
_PHASE_OFFSET = (0.0, 0.5, 0.5, 0.0)  # trot: LF+RH, RF+LH


def _skew(p):
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2)


def _hyq_like_constraints(stance, Su, free, N):
    """The friction pyramid and normal-force bounds (eq 50) per foot and step, swing feet at zero
    (eq 52), and eq 65-69's one-sided ω_x, ω_y rows of every predicted state: (blocks, dense, l, u)."""
    # friction pyramid + normal force bounds (eq. 50) per foot and step; swing feet zero (eq. 52)
    fric = jnp.array([[1.0, 0.0, -MU], [1.0, 0.0, MU], [0.0, 1.0, -MU], [0.0, 1.0, MU], [0.0, 0.0, 1.0]])
    fl = jnp.array([-jnp.inf, 0.0, -jnp.inf, 0.0, F_MIN])
    fu = jnp.array([0.0, jnp.inf, 0.0, jnp.inf, F_MAX])
    swing = jnp.concatenate([jnp.eye(3), jnp.zeros((2, 3))])
    sl = jnp.array([0.0, 0.0, 0.0, -jnp.inf, -jnp.inf])
    st = stance.reshape(-1)[:, None]
    blocks = jnp.where(st[:, :, None], fric, swing)  # (48, 5, 3)
    bl = jnp.where(st, fl, sl).reshape(-1)
    bu = jnp.where(st, fu, -sl).reshape(-1)
    bu = jnp.where(jnp.isinf(bu) & (bu < 0), jnp.inf, bu)
    # angular-velocity bounds (eq. 65-69) on ω_x, ω_y of every predicted state, one-sided rows
    idx = (jnp.arange(N)[:, None] * 12 + jnp.array([6, 7])[None, :]).reshape(-1)
    Sw = Su[idx].reshape(N, 2, 12 * N)
    cw = free[idx].reshape(N, 2)
    wmax = jnp.array(OMEGA_MAX)
    dense = jnp.concatenate([Sw, -Sw], axis=1).reshape(4 * N, 12 * N)
    du = jnp.concatenate([wmax - cw, wmax + cw], axis=1).reshape(-1)
    dl = jnp.full_like(du, -jnp.inf)
    l = jnp.concatenate([bl, dl])
    u = jnp.concatenate([bu, du])
    return blocks, dense, l, u


def hyq_like_qp(key, dtype=jnp.float64):
    """One synthetic HyQ MPC QP. Returns (P (144,144), q (144,), BlockRows, l (288,), u (288,)).

    BlockRows: blocks (48, 5, 3) (group = step k, foot i), dense (48, 144) ω rows.
    """
    N = HORIZON
    k_feet, k_x0, k_phase, k_ref = jax.random.split(key, 4)
    nominal = jnp.array([[px, py, -0.55] for px, py in _NOMINAL_FEET])
    feet = nominal + 0.02 * jax.random.uniform(k_feet, (N, 4, 3), minval=-1.0, maxval=1.0)
    # feet move backwards relative to the CoM as it walks forwards at 0.15 m/s
    feet = feet.at[:, :, 0].add(-0.15 * TS * jnp.arange(N)[:, None])
    phase0 = jax.random.uniform(k_phase)
    t = phase0 + F_STEP * TS * jnp.arange(N)[:, None] + jnp.array(_PHASE_OFFSET)[None, :]
    stance = jnp.mod(t, 1.0) < DUTY  # (N, 4)

    eye3 = jnp.eye(3)
    Ac = jnp.zeros((12, 12)).at[0:3, 6:9].set(eye3).at[3:6, 9:12].set(eye3)
    Ad = jnp.eye(12) + TS * Ac
    Iinv = jnp.diag(1.0 / jnp.array(INERTIA))
    # B_k: ω̇ = I⁻¹ Σ p_i × F_i, v̇ = Σ F_i / m   (eq. 46, 60-62 simplified)
    torque = _skew(feet)  # (N, 4, 3, 3)
    Bw = jnp.einsum("ij,kfjl->kifl", Iinv, torque).reshape(N, 3, 12)
    Bv = jnp.tile(eye3 / MASS, (1, 4))[None].repeat(N, 0)
    Bk = TS * jnp.zeros((N, 12, 12)).at[:, 6:9].set(Bw).at[:, 9:12].set(Bv)
    g = jnp.zeros(12).at[11].set(-9.81 * TS)

    x0 = jnp.concatenate(
        [
            0.05 * jax.random.normal(k_x0, (3,)),
            jnp.array([0.0, 0.0, 0.55]) + 0.01 * jax.random.normal(jax.random.fold_in(k_x0, 1), (3,)),
            0.15 * jax.random.uniform(jax.random.fold_in(k_x0, 2), (3,), minval=-1.0, maxval=1.0),
            jnp.array([0.15, 0.0, 0.0]) + 0.05 * jax.random.normal(jax.random.fold_in(k_x0, 3), (3,)),
        ]
    )
    # Condensed prediction (eq. 63-64): X = Sx x0 + Su U + Sg
    Apow = jnp.stack([jnp.linalg.matrix_power(Ad, i) for i in range(N)])
    kj = jnp.arange(N)[:, None] - jnp.arange(N)[None, :]
    blocks_kj = jnp.einsum("kjab,jbc->kjac", Apow[jnp.clip(kj, 0, N - 1)], Bk)
    Su = jnp.where((kj >= 0)[:, :, None, None], blocks_kj, 0.0)
    Su = Su.transpose(0, 2, 1, 3).reshape(12 * N, 12 * N)

    def free_step(xk, _):
        xk = Ad @ xk + g
        return xk, xk

    free = jax.lax.scan(free_step, x0, None, length=N)[1].reshape(-1)
    yaw_rate = 0.1 * jax.random.normal(k_ref)
    steps = jnp.arange(1, N + 1) * TS
    ref = jnp.zeros((N, 12))
    ref = ref.at[:, 2].set(yaw_rate * steps).at[:, 3].set(0.15 * steps).at[:, 5].set(0.55)
    ref = ref.at[:, 8].set(yaw_rate).at[:, 9].set(0.15).reshape(-1)
    Qbar = jnp.tile(jnp.array(Q_WEIGHTS), N)
    # L̇ per step = Σ p_i × F_i, weighted by R_L (eq. 72-74)
    Sskew = jnp.zeros((N, 3, N, 12))
    Sskew = Sskew.at[jnp.arange(N), :, jnp.arange(N), :].set(torque.transpose(0, 2, 1, 3).reshape(N, 3, 12))
    Sskew = Sskew.reshape(3 * N, 12 * N)
    P = Su.T @ (Qbar[:, None] * Su) + R_WEIGHT * jnp.eye(12 * N) + R_L_WEIGHT * Sskew.T @ Sskew
    q = Su.T @ (Qbar * (free - ref))

    blocks, dense, l, u = _hyq_like_constraints(stance, Su, free, N)
    cast = lambda a: a.astype(dtype)  # noqa: E731
    return cast(P), cast(q), BlockRows(cast(blocks), cast(dense)), cast(l), cast(u)


def hyq_like_batch(key, batch: int, dtype=jnp.float64):
    """``batch`` independent synthetic MPC QPs (leading axis ``batch``)."""
    keys = jax.random.split(key, batch)
    return jax.jit(jax.vmap(lambda k: hyq_like_qp(k, dtype)))(keys)


def random_qp(
    rng: np.random.Generator, n: int, m: int, n_eq: int = 0, active: float = 0.5, psd_rank: int | None = None
):
    """Random feasible QP with a known primal-dual solution (x*, y*).

    P = MMᵀ (+ small ridge unless ``psd_rank`` < n); the first ``n_eq`` rows are equalities;
    a fraction ``active`` of the other rows is active at x* (half at l, half at u), the rest have
    slack. Returns (P, q, A, l, u, x_star, y_star) as NumPy float64.
    """
    rank = n if psd_rank is None else psd_rank
    M = rng.standard_normal((n, rank))
    P = M @ M.T / rank + (1e-2 * np.eye(n) if psd_rank is None else 0.0)
    A = rng.standard_normal((m, n))
    x = rng.standard_normal(n)
    z = A @ x
    y = np.zeros(m)
    l = z - 1.0 - rng.random(m)
    u = z + 1.0 + rng.random(m)
    l[:n_eq] = u[:n_eq] = z[:n_eq]
    y[:n_eq] = rng.standard_normal(n_eq)
    rest = np.arange(n_eq, m)
    act = rest[rng.random(rest.size) < active]
    upper = rng.random(act.size) < 0.5
    u[act[upper]] = z[act[upper]]
    y[act[upper]] = 0.1 + rng.random(upper.sum())
    l[act[~upper]] = z[act[~upper]]
    y[act[~upper]] = -0.1 - rng.random((~upper).sum())
    q = -P @ x - A.T @ y
    return P, q, A, l, u, x, y
