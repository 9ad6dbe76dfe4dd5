"""Centroidal prediction model of the MPC and its condensed form over the horizon (eq 39-46, 60-64, 11-12).

State x = [Θ, r, ω, ṙ] ∈ R¹² (ZYX Euler angles [φ, θ, ψ], CoM position, world angular velocity, CoM
velocity); input u = [F_LF, F_RF, F_LH, F_RH] ∈ R¹² (world-frame GRFs); gravity enters as the known
disturbance E_g d_g (eq 60-62), d_g = g = -9.81 m/s². The model is linearised along the reference
attitude Θ_d[k] and time-varying over the horizon through Θ_d[k], the contact sequence and the
predicted foot positions p_i[k] (relative to the CoM, world frame).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxsmpc import linalg

NX = 12  # state size
NU = 12  # input size (4 feet x 3)
NW = 3  # noise size (ω only, eq 77-78)
N_FEET = 4
# Slices of the state vector.
THETA = slice(0, 3)
POS = slice(3, 6)
OMEGA = slice(6, 9)
VEL = slice(9, 12)


def skew(v: jax.Array) -> jax.Array:
    """S(v) with S(a) b = a × b (eq 38). v: (..., 3) -> (..., 3, 3)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2)


def rotation(theta: jax.Array) -> jax.Array:
    """Body-to-world rotation R = Rz(ψ) Ry(θ) Rx(φ) of ZYX Euler angles theta = [φ, θ, ψ]. (3,) -> (3, 3)."""
    cr, sr = jnp.cos(theta[0]), jnp.sin(theta[0])
    cp, sp = jnp.cos(theta[1]), jnp.sin(theta[1])
    cy, sy = jnp.cos(theta[2]), jnp.sin(theta[2])
    return jnp.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def euler_rate_matrix(theta: jax.Array) -> jax.Array:
    """W_η(Θ) of eq 40: Θ̇ = W_η(Θ) ω (ω in the world frame). (3,) -> (3, 3)."""
    cp, tp = jnp.cos(theta[1]), jnp.tan(theta[1])
    cy, sy = jnp.cos(theta[2]), jnp.sin(theta[2])
    z = jnp.zeros_like(cp)
    return jnp.array(
        [
            [cy / cp, sy / cp, z],
            [-sy, cy, z],
            [tp * cy, tp * sy, jnp.ones_like(cp)],
        ]
    )


def world_inertia(theta: jax.Array, inertia_body: jax.Array) -> jax.Array:
    """I = R I_B Rᵀ (eq 41)."""
    r = rotation(theta)
    return r @ inertia_body @ r.T


def continuous_model(
    theta: jax.Array, feet: jax.Array, contact: jax.Array, mass: float, inertia_body: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """A_c(Θ) and B_c(Θ, p_LF..p_RH) of eq 60 for one step.

    theta (3,) linearisation attitude; feet (4, 3) foot positions relative to the CoM (world);
    contact (4,) bool: swing feet get p_i = 0 (the remark under eq 45; their forces are also
    constrained to zero, eq 52). Returns A_c (12, 12), B_c (12, 12).
    """
    dtype = feet.dtype
    a = jnp.zeros((NX, NX), dtype)
    a = a.at[THETA, OMEGA].set(euler_rate_matrix(theta).astype(dtype))
    a = a.at[POS, VEL].set(jnp.eye(3, dtype=dtype))
    i_inv = linalg.spd_solve(world_inertia(theta, inertia_body.astype(dtype)), jnp.eye(3, dtype=dtype))
    p = jnp.where(contact[:, None], feet, 0.0)
    ang = jnp.einsum("ab,ibc->aic", i_inv, skew(p)).reshape(3, NU)  # [I⁻¹S(p_LF) ... I⁻¹S(p_RH)]
    lin = jnp.tile(jnp.eye(3, dtype=dtype) / mass, (1, N_FEET))
    b = jnp.zeros((NX, NU), dtype).at[OMEGA].set(ang).at[VEL].set(lin)
    return a, b


class DiscreteModel(NamedTuple):
    """x_{k+1} = A_k x_k + B_k u_k + E_g d_g (+ D w_k) along the horizon (eq 62, 77). N steps."""

    A: jax.Array  # (N, 12, 12) A_k = 1 + Ts A_c(Θ_d[k])
    B: jax.Array  # (N, 12, 12) B_k = Ts B_c(Θ_d[k], p[k])
    Eg: jax.Array  # (12,) E_g = Ts E_cg, multiplies the scalar d_g = g
    g: jax.Array  # () gravity value d_g (negative: -9.81)
    D: jax.Array  # (12, 3) noise input matrix of eq 78


def discretise(
    theta_ref: jax.Array,
    feet: jax.Array,
    contact: jax.Array,
    *,
    ts: float,
    mass: float,
    inertia_body: jax.Array,
    gravity: float,
) -> DiscreteModel:
    """Time-varying discrete model of eq 46/62 (Euler/ZOH as in the thesis: A_k = 1 + Ts A_c).

    theta_ref (N, 3), feet (N, 4, 3), contact (N, 4) -> DiscreteModel.
    """
    dtype = feet.dtype
    ac, bc = jax.vmap(lambda t, f, c: continuous_model(t, f, c, mass, inertia_body))(theta_ref, feet, contact)
    a = jnp.eye(NX, dtype=dtype) + ts * ac
    b = ts * bc
    eg = jnp.zeros(NX, dtype).at[VEL.start + 2].set(ts)
    d = jnp.zeros((NX, NW), dtype).at[OMEGA].set(jnp.eye(3, dtype=dtype))
    return DiscreteModel(a, b, eg, jnp.asarray(gravity, dtype), d)


class Condensed(NamedTuple):
    """x̄ = S^x x_0 + S^u ū + S^g d̄_g + S^w w̄ (eq 63-64, 11-12) for a time-varying A_k.

    x̄ = [x_1 .. x_N] (N·12,), ū = [u_0 .. u_{N-1}] (N·12,), d̄_g = g·1_N, w̄ = [w_0 .. w_{N-1}].
    Block (j, i) of S^u is A_j ··· A_{i+1} B_i (products of the A_k, not powers).
    """

    Sx: jax.Array  # (N·12, 12)
    Su: jax.Array  # (N·12, N·12)
    Sg: jax.Array  # (N·12, N)
    Sw: jax.Array  # (N·12, N·3)


def condense(model: DiscreteModel) -> Condensed:
    """Stack the time-varying model over the horizon by a scan over the steps (eq 63-64, 11-12)."""
    n = model.A.shape[0]
    dtype = model.A.dtype

    def step(carry, inp):
        sx, su, sg, sw = carry
        k, a, b = inp
        sx = a @ sx
        su = jax.lax.dynamic_update_slice(a @ su, b, (0, k * NU))
        sg = (a @ sg).at[:, k].set(model.Eg)  # column k was zero before this step
        sw = jax.lax.dynamic_update_slice(a @ sw, model.D, (0, k * NW))
        return (sx, su, sg, sw), (sx, su, sg, sw)

    init = (
        jnp.eye(NX, dtype=dtype),
        jnp.zeros((NX, n * NU), dtype),
        jnp.zeros((NX, n), dtype),
        jnp.zeros((NX, n * NW), dtype),
    )
    _, (sx, su, sg, sw) = jax.lax.scan(step, init, (jnp.arange(n), model.A, model.B))
    return Condensed(
        sx.reshape(n * NX, NX),
        su.reshape(n * NX, n * NU),
        sg.reshape(n * NX, n),
        sw.reshape(n * NX, n * NW),
    )


def rollout(model: DiscreteModel, x0: jax.Array, u: jax.Array, w: jax.Array | None = None) -> jax.Array:
    """Step-by-step simulation of eq 62/77: x0 (12,), u (N, 12), w (N, 3) or None -> x_1..x_N (N, 12)."""
    if w is None:
        w = jnp.zeros((u.shape[0], NW), u.dtype)

    def step(x, inp):
        a, b, uk, wk = inp
        x = a @ x + b @ uk + model.Eg * model.g + model.D @ wk
        return x, x

    _, xs = jax.lax.scan(step, x0, (model.A, model.B, u, w))
    return xs


def angular_momentum_rate(feet: jax.Array, contact: jax.Array, grf: jax.Array) -> jax.Array:
    """L̇ = S_skew u (eq 72-74): feet (..., 4, 3), contact (..., 4), grf (..., 4, 3) -> (..., 3)."""
    p = jnp.where(contact[..., None], feet, 0.0)
    return jnp.einsum("...iab,...ib->...a", skew(p), grf)


def skew_stack(feet: jax.Array, contact: jax.Array) -> jax.Array:
    """S_skew[k] = [S(p_LF) S(p_RF) S(p_LH) S(p_RH)] of eq 74: (N, 4, 3), (N, 4) -> (N, 3, 12)."""
    p = jnp.where(contact[..., None], feet, 0.0)
    s = skew(p)  # (N, 4, 3, 3)
    return jnp.moveaxis(s, -3, -2).reshape(*s.shape[:-3], 3, NU)
