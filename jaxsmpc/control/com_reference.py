"""CoM reference trajectory over the MPC horizon (eq 29-33).

Yaw ψ_d = ψ + Δt ψ̇_d (eq 29), velocity ṙ_d = [V_f,x, V_f,y, 0] (eq 30), position
r_d = r + R_z(Δψ) Δt ṙ_d (eq 31); roll, pitch and height from a plane fitted by least squares to the
terrain under the feet, so the trunk stays parallel to it at a constant height (eq 32); ω_d = 0
(eq 33). The reference of MPC step k = 1..N is built either at the latest stance change before
the step and held (ZOH) until the next, as §3.4.5 builds it (`held_times`), or at the step's own
time Δt = k Ts.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsmpc import linalg


def fit_plane(points, weights=None, ridge=1e-6):
    """Least-squares plane z = c0 + c1 x + c2 y through ``points`` (..., P, 3).

    Returns (..., 3) coefficients [c0, c1, c2]. A small ridge on the slopes keeps degenerate
    (collinear) point sets finite; ``weights`` (..., P) optional.
    """
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    w = jnp.ones_like(z) if weights is None else weights
    a = jnp.stack([jnp.ones_like(x), x, y], axis=-1)
    ata = jnp.einsum("...pi,...p,...pj->...ij", a, w, a) + ridge * jnp.diag(jnp.array([0.0, 1.0, 1.0]))
    atb = jnp.einsum("...pi,...p,...p->...i", a, w, z)
    return linalg.spd_solve(ata, atb)


def plane_attitude(coef, yaw):
    """Roll and pitch (ZYX) that make a trunk with heading ``yaw`` parallel to the plane ``coef``.

    The plane's slope along the heading tilts the nose (pitch = -atan(slope_x), nose up on an
    upward slope); the lateral slope tilts the sides (roll = atan(slope_y)).
    """
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    slope_fwd = coef[..., 1] * c + coef[..., 2] * s
    slope_lat = -coef[..., 1] * s + coef[..., 2] * c
    pitch = -jnp.arctan(slope_fwd)
    roll = jnp.arctan(slope_lat * jnp.cos(pitch))
    return roll, pitch


def filter_plane(previous, fit, ts: float, tau: float):
    """First-order low-pass filter, over MPC ticks, of the terrain plane of each horizon step.

    previous: (N, 3) the filtered planes of the last tick (steps 1..N then); fit: (N, 3) this
    tick's planes (`fit_plane` of each step's footholds). The last tick's planes are shifted one
    step on (step k now is step k+1 then; the last is repeated) and moved towards the fit by
    a = ts / (tau + ts), the discrete filter of time constant ``tau`` [s] at the tick ``ts``.
    Planes mix linearly (the height at any point is the same mix), so the filtered plane's height,
    roll and pitch follow the fits with that lag. tau = 0 returns ``fit`` (eq 32 as printed, a
    fresh fit at every tick; why the loop filters: docs/design.md#plane_tau-terrain-plane-filter).
    """
    prev = jnp.concatenate([previous[1:], previous[-1:]], axis=0)
    return lowpass(prev, fit, ts, tau)


def lowpass(previous, measured, ts: float, tau: float):
    """One step of the discrete first-order filter of time constant ``tau`` [s] at the tick ``ts``:
    previous + a (measured - previous), a = ts / (tau + ts); tau = 0 returns ``measured``."""
    if tau <= 0.0:
        return measured
    return previous + ts / (tau + ts) * (measured - previous)


def held_times(change_dt, horizon: int, ts: float, offset=0.0, first: int = 1):
    """Reference times of a reference built at a stance change and held between the changes (§3.4.5).

    The thesis builds the CoM reference at the stance changes (16 references, one per change of the
    next two gait cycles, eq 28-31 at each change's Δt[n]) and resamples it to the MPC's steps by a
    zero-order hold. change_dt: (S,) times of the coming stance changes from the instant the
    reference was built (`jaxsmpc.control.gait.stance_changes` there); offset: time since then [s].
    Returns (horizon,) Δt: for MPC step k = first, first+1, ... (at offset + k·Ts after the build),
    the time of the latest stance change at or before it, or 0 (the build instant) before the first.
    """
    tk = offset + ts * jnp.arange(first, first + horizon)
    past = change_dt[None, :] <= tk[:, None] + 1e-9
    return jnp.max(jnp.where(past, change_dt[None, :], 0.0), axis=1)


def com_reference(
    pos,
    yaw,
    vel_cmd,
    yaw_rate_cmd,
    feet_horizon,
    com_height,
    horizon: int,
    ts: float,
    lateral_anchor=None,
    plane=None,
    dt=None,
):
    """CoM reference x_d[k], k = 1..N (eq 29-33).

    pos: (3,) CoM position r; yaw: ψ; vel_cmd: (2,) V_f in the world frame (eq 30); yaw_rate_cmd:
    ψ̇_d; feet_horizon: (N, 4, 3) world foot/foothold positions (terrain surface) the plane is fitted
    to at each step; com_height: CoM height above the fitted plane. ``lateral_anchor`` (optional
    scalar): hold the world y of the reference at this value instead of eq 31's r_y (keeps a
    straight course; why: docs/design.md#lateral_anchor-straight-course).
    ``plane`` (optional (N, 3)): the plane coefficients of each step, used instead of fitting
    ``feet_horizon`` (e.g. a fit filtered over the ticks).
    ``dt`` (optional (N,)): the time from now at which each step's reference is built (`held_times`:
    at the stance changes, held between them); default k·Ts, each step at its own time.
    Returns (x_ref (N, 12) as [Θ, r, ω, ṙ], theta_ref (N, 3)).
    """
    dt = ts * jnp.arange(1, horizon + 1) if dt is None else dt
    psi = yaw + dt * yaw_rate_cmd  # eq 29
    dpsi = psi - yaw
    v = jnp.stack([vel_cmd[0], vel_cmd[1], jnp.zeros_like(vel_cmd[0])])  # eq 30
    cz, sz = jnp.cos(dpsi), jnp.sin(dpsi)
    step = dt[:, None] * v[None, :]
    rxy = jnp.stack([cz * step[:, 0] - sz * step[:, 1], sz * step[:, 0] + cz * step[:, 1]], axis=-1)
    r_xy = pos[None, :2] + rxy  # eq 31
    if lateral_anchor is not None:
        r_xy = r_xy.at[:, 1].set(lateral_anchor)
    coef = fit_plane(feet_horizon) if plane is None else plane  # (N, 3)
    roll, pitch = plane_attitude(coef, psi)
    ground = coef[:, 0] + coef[:, 1] * r_xy[:, 0] + coef[:, 2] * r_xy[:, 1]
    r_z = ground + com_height / jnp.cos(pitch) / jnp.cos(roll)
    theta = jnp.stack([roll, pitch, psi], axis=-1)  # eq 32
    r = jnp.concatenate([r_xy, r_z[:, None]], axis=-1)
    vel = jnp.broadcast_to(v, (horizon, 3))
    x_ref = jnp.concatenate([theta, r, jnp.zeros((horizon, 3), dtype=r.dtype), vel], axis=-1)  # eq 33
    return x_ref, theta
