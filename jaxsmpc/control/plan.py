"""The plan of one MPC tick of one trial (§3.4, Figure 11): the measured state turned into the
MPC's inputs: gait (eq 27-28), footholds (eq 26-28, adapted on the terrain as in §3.4.3), the
course's supervisor (eq 29-30's commands), the CoM reference (eq 29-33) and each swing's shape.
`make_plan` works on one trial; `jaxsmpc.control.loop` vmaps it over the batch.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxsmpc.control import com_reference as rf
from jaxsmpc.control import footholds as fh
from jaxsmpc.control import gait as gt
from jaxsmpc.control import legs as lg
from jaxsmpc.control import uncertainty as unc
from jaxsmpc.control.config import LoopConfig
from jaxsmpc.control.tick import Carry, Standing
from jaxsmpc.physics import sim
from sims import scenes
from sims.hyq import constants as hyq


def _rot_z(yaw):
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.array([[c, -s], [s, c]])


def _swing_shape(cfg: LoopConfig, geom, height, foot_top, p0, pf_centre, base, rot, v_cmd, dt_td):
    """Swing apex per leg (step_height above the highest of lift-off, touchdown and the terrain
    between, lowered by up to ``swing_apex_drop`` where the leg would leave its joint range) and the
    delays of its horizontal move (`legs.swing_plan`; ``foot_top``: the highest terrain within the
    foot's radius). The joint check takes the trunk at ``base`` with rotation ``rot``, moving at
    the commanded ``v_cmd`` until the swing's sample times (``dt_td``: time to each touchdown); it
    searches the terrain on 31 points of s instead of 61 (its cost: docs/design.md#swing_joint_check)."""
    u = jnp.linspace(-0.1, 1.1, 13)
    path = p0[:, None, :2] + (pf_centre[:, None, :2] - p0[:, None, :2]) * u[None, :, None]
    h = height(path.reshape(-1, 2))
    top = jnp.max(h.reshape(4, -1), axis=1) + hyq.FOOT_RADIUS
    apex = jnp.maximum(jnp.maximum(p0[:, 2], pf_centre[:, 2]), top) + cfg.step_height
    lp = cfg.legs
    if lp.swing_max_delay == 0.0 and not lp.swing_joint_check:
        return apex, jnp.full((4, 2), lp.swing_xy_delay, p0.dtype)
    u = jnp.linspace(0.0, 1.0, 21)
    path = p0[:, None, :2] + (pf_centre[:, None, :2] - p0[:, None, :2]) * u[None, :, None]
    path_top = foot_top(path.reshape(-1, 2)).reshape(4, -1)
    excess, drops = None, (0.0,)
    if lp.swing_joint_check:
        v = jnp.concatenate([v_cmd, jnp.zeros((1,), v_cmd.dtype)])
        t_sw = cfg.gait.swing_time

        def excess(pos, s):  # pos (4, A, P, J, 3) world, s (J,)
            tau = dt_td[:, None] - (1.0 - s)[None, :] * t_sw  # (4, J): time from now to each sample
            trunk = base + tau[:, None, None, :, None] * v  # (4, 1, 1, J, 3)
            return lg.range_excess(geom, (pos - trunk) @ rot, lp.swing_joint_margin)

        drops = tuple(lp.swing_apex_drop * k / 2.0 for k in range(3)) if lp.swing_apex_drop > 0.0 else (0.0,)
    delay, apex = lg.swing_plan(
        path_top,
        p0,
        pf_centre,
        apex,
        hyq.FOOT_RADIUS,
        lp.swing_xy_delay,
        lp.swing_clearance,
        lp.swing_max_delay,
        apex_drops=drops,
        joint_excess=excess,
        n_delay=9 if lp.swing_max_delay > 0.0 else 1,
        n_s=31 if lp.swing_joint_check else 61,
    )
    return apex, delay


def filter_velocity(previous, measured, first, ts: float, tau: float):
    """The footholds' velocity (eq 26's ṙ and the Raibert feedback) low-passed over the MPC ticks:
    `com_reference.lowpass` (`LoopConfig.foothold_vel_tau`); the measurement itself at the first
    tick (``first``) or with tau = 0."""
    return jnp.where(first, measured, rf.lowpass(previous, measured, ts, tau))


def supervisor(cfg: LoopConfig, y_offset, yaw):
    """The course's supervisor: eq 30's lateral velocity command V_f,y [m/s] and eq 29's yaw-rate
    command ψ̇_d [rad/s] that steer the trunk back to the course's line (``y_offset`` from it [m])
    and heading (yaw 0), within ±0.1 m/s and ±0.3 rad/s (`LoopConfig.steer_lateral`, `steer_yaw`)."""
    vy = jnp.clip(-cfg.steer_lateral * y_offset, -0.1, 0.1)
    yaw_rate = jnp.clip(-cfg.steer_yaw * jnp.arctan2(jnp.sin(yaw), jnp.cos(yaw)), -0.3, 0.3)
    return vy, yaw_rate


class Plan(NamedTuple):
    x0: jax.Array
    x_ref: jax.Array
    theta_ref: jax.Array
    contact: jax.Array
    feet: jax.Array
    target: jax.Array
    apex: jax.Array
    swing_delay: jax.Array
    theta: jax.Array
    omega: jax.Array
    pos: jax.Array
    vel: jax.Array
    key: jax.Array
    plane: jax.Array
    ref_now: jax.Array  # (12,) the reference in use, at the tick's own time (Tables 4-5 as the thesis)
    ref_base: jax.Array
    ref_t: jax.Array
    vel_fh: jax.Array
    omega_meas: jax.Array  # (3,) the ω the controller measured (with the estimator error)
    est_err: jax.Array | None = None  # (4, 3) the estimator error of the tick (with a noise_tau)


def _measured_state(cfg: LoopConfig, m, carry: Carry, noise, noise_tau):
    """The state the controller measures at a tick: the simulator's, with the estimator's error
    (white per tick, or low-passed with ``noise_tau``): (obs, next key, Θ, ω, r, ṙ, error or None)."""
    ts = cfg.mpc.ts
    obs = sim.observe(m, carry.data)
    key, k1, k2, k3, k4 = jax.random.split(carry.key, 5)
    dt = obs.com_pos.dtype
    sd = (cfg.noise_theta, cfg.noise_omega, cfg.noise_pos, cfg.noise_vel) if noise is None else noise
    est_err = None
    if noise_tau is None:
        theta = obs.theta + sd[0] * jax.random.normal(k1, (3,), dt)
        omega = obs.omega + sd[1] * jax.random.normal(k2, (3,), dt)
        pos = obs.com_pos + sd[2] * jax.random.normal(k3, (3,), dt)
        vel = obs.com_vel + sd[3] * jax.random.normal(k4, (3,), dt)
    else:  # the same draws, low-passed over the ticks (tau = 0: the lines above exactly)
        normal = jnp.stack([jax.random.normal(k, (3,), dt) for k in (k1, k2, k3, k4)])
        est_err = unc.estimator_error(
            carry.est_err, jnp.stack([jnp.asarray(x, dt) for x in sd]), normal, ts, noise_tau, carry.t < 0.5 * ts
        )
        theta, omega, pos, vel = (x + e for x, e in zip((obs.theta, obs.omega, obs.com_pos, obs.com_vel), est_err))
    return obs, key, theta, omega, pos, vel, est_err


def _footholds(
    cfg: LoopConfig, static: Standing, terrain, carry: Carry, obs, pos, yaw, vel_fh, v_cmd, gait, start_phase, hold
):
    """Eq 26-28's footholds around the neutral points under the hips, adapted on the terrain
    (§3.4.3); a swing foot keeps its foothold once ``foothold_freeze`` of its swing has passed:
    (targets (4, 3), kept (4,)). ``gait``: (stance (4,), swing phase (4,), time to touchdown (4,))."""
    g, ts = cfg.gait, cfg.mpc.ts
    stance, s, dt_td = gait
    height_normal = functools.partial(scenes.terrain_height_normal, terrain)
    height = functools.partial(scenes.terrain_height, terrain)
    # the shin check's highest terrain within the shin's radius: one query on the grown boxes
    shin_top = functools.partial(scenes.terrain_height, scenes.dilate(terrain, cfg.footholds.shin_radius))
    rz = _rot_z(yaw)
    neutral = pos[None, :2] + jnp.asarray(static.neutral) @ rz.T
    nominal = fh.nominal_footholds(neutral, vel_fh, v_cmd, dt_td, g.stance_time, cfg.footholds.raibert_gain)
    hip_xy = obs.base_pos[None, :2] + jnp.asarray(hyq.HIP_POSITIONS)[:, :2] @ rz.T + dt_td[:, None] * v_cmd[None]
    ground_td = height(nominal)
    hip_z = ground_td + cfg.com_height + (obs.base_pos[2] - obs.com_pos[2])
    hip = jnp.concatenate([hip_xy, hip_z[:, None]], axis=1)
    hip_liftoff = hip.at[:, :2].add(g.stance_time * v_cmd[None])  # the hip half a step past the foot
    previous, same_touchdown = None, None
    fp = cfg.footholds
    if fp.keep_previous or fp.w_hold > 0.0 or fp.w_switch > 0.0:  # the previous tick's foothold for
        # the same touchdown: a candidate of its own, and hysteresis towards it
        _, _, _, dt_td_prev = gt.schedule(g, carry.t - ts, start_phase, hold)
        previous = carry.target
        same_touchdown = (carry.t > 0.5 * ts) & (jnp.abs(dt_td_prev - ts - dt_td) < 0.25 * ts)
    new_target = fh.adapt_footholds(
        cfg.footholds,
        height_normal,
        nominal,
        hip,
        heading=jnp.stack([jnp.cos(yaw), jnp.sin(yaw)]),
        hip_liftoff=hip_liftoff,
        previous=previous,
        hold=same_touchdown,
        height_within=shin_top,
    )
    keep = (~stance) & (s > cfg.foothold_freeze)
    target = jnp.where(keep[:, None], carry.target, new_target)
    return target, keep


def _reference(cfg: LoopConfig, carry: Carry, start_phase, theta, pos, yaw, v_cmd, yaw_rate, plane_pts):
    """Eq 29-33's CoM reference over the horizon on the plane through the footholds (held between
    stance changes with ``reference_hold``, §3.4.5), the reference at the tick's own time, the
    linearisation attitudes and the CoM the moment arms are taken about."""
    g, n, ts = cfg.gait, cfg.mpc.horizon, cfg.mpc.ts
    lat = carry.y_start if cfg.lateral_anchor else None
    plane = rf.filter_plane(carry.plane, rf.fit_plane(plane_pts), ts, cfg.plane_tau)  # (N, 3)
    if cfg.reference_hold:  # §3.4.5: built at the stance changes (from the state then), held between
        changed = (carry.t < 0.5 * ts) | (gt.stance_changes(g, carry.t - ts, start_phase)[0][0] <= ts + 1e-9)
        ref_base = jnp.where(changed, jnp.stack([pos[0], pos[1], yaw]), carry.ref_base)
        ref_t = jnp.where(changed, carry.t, carry.ref_t)
        changes = gt.stance_changes(g, ref_t, start_phase)[0]
        ref_dt = rf.held_times(changes, n, ts, offset=carry.t - ref_t)
        now_dt = rf.held_times(changes, 1, ts, offset=carry.t - ref_t, first=0)
        ref_pos, ref_yaw = pos.at[:2].set(ref_base[:2]), ref_base[2]
    else:
        ref_base, ref_t, ref_dt, now_dt = carry.ref_base, carry.ref_t, None, jnp.zeros(1, pos.dtype)
        ref_pos, ref_yaw = pos, yaw
    x_ref, _ = rf.com_reference(
        ref_pos, ref_yaw, v_cmd, yaw_rate, plane_pts, cfg.com_height, n, ts, lateral_anchor=lat, plane=plane, dt=ref_dt
    )
    ref_now, _ = rf.com_reference(
        ref_pos,
        ref_yaw,
        v_cmd,
        yaw_rate,
        plane_pts[:1],
        cfg.com_height,
        1,
        ts,
        lateral_anchor=lat,
        plane=plane[:1],
        dt=now_dt,
    )
    theta_ref = jnp.concatenate([theta[None], x_ref[:-1, 0:3]], axis=0)  # linearisation at steps 0..N-1
    if cfg.arms_on_anchor or not (cfg.lateral_anchor or cfg.reference_hold):
        x_arm = x_ref
    else:
        x_arm, _ = rf.com_reference(pos, yaw, v_cmd, yaw_rate, plane_pts, cfg.com_height, n, ts, plane=plane)
    com_k = jnp.concatenate([pos[None], x_arm[:-1, 3:6]], axis=0)
    return plane, ref_base, ref_t, x_ref, ref_now, theta_ref, com_k


def _swing(cfg: LoopConfig, geom, terrain, height, carry: Carry, obs, target, v_cmd, stance, s, dt_td, keep):
    """Each swing's apex and timing (`_swing_shape`), fixed once its foothold is kept or its
    horizontal move has begun (a later change would move the foot back): (apex (4,), delay (4, 2))."""
    p0 = jnp.where(stance[:, None], obs.feet, carry.liftoff)
    foot_top = functools.partial(scenes.terrain_height, scenes.dilate(terrain, hyq.FOOT_RADIUS))
    apex, delay = _swing_shape(
        cfg,
        geom,
        height,
        foot_top,
        p0,
        target.at[:, 2].add(hyq.FOOT_RADIUS),
        obs.base_pos,
        sim.quat_to_rotation(obs.base_quat),
        v_cmd,
        dt_td,
    )
    apex = jnp.where(keep, carry.apex, apex)
    # a swing's timing is set until its horizontal move begins (a later change would move the foot back)
    moving = (~stance) & (s > carry.swing_delay[:, 0])
    delay = jnp.where(moving[:, None], carry.swing_delay, delay)
    return apex, delay


def _velocities(cfg: LoopConfig, carry: Carry, obs, pos, vel, yaw, speed):
    """(the footholds' CoM velocity (2,), the commanded velocity (2,), the yaw rate): the start ramp
    and the course's supervisor (`supervisor`)."""
    ts = cfg.mpc.ts
    # footholds: velocity of the CoM as a point of the rigid trunk, without the swing legs' momentum
    # (measurement noise kept; why: docs/design.md#foothold_rigid_velocity)
    vel_fh = vel
    if cfg.foothold_rigid_velocity:
        vel_fh = obs.base_vel + jnp.cross(obs.omega, obs.com_pos - obs.base_pos) + (vel - obs.com_vel)
    vel_fh = filter_velocity(carry.vel_fh, vel_fh[:2], carry.t < 0.5 * ts, ts, cfg.foothold_vel_tau)
    if cfg.speed_ramp > 0.0:  # the commanded speed rises linearly from 0 over speed_ramp seconds
        speed = speed * jnp.clip(carry.t / cfg.speed_ramp, 0.0, 1.0)
    vy_cmd, yaw_rate = (c.astype(speed.dtype) for c in supervisor(cfg, pos[1] - carry.y_start, yaw))
    v_cmd = jnp.stack([speed, vy_cmd])
    return vel_fh, v_cmd, yaw_rate


def make_plan(
    cfg: LoopConfig, geom, static: Standing, m, terrain, carry: Carry, speed, start_phase, noise=None, noise_tau=None
):
    """State → gait → footholds → reference → MPC inputs, for one trial at an MPC tick. ``noise``:
    (4,) standard deviations of the measurement noise on Θ, ω, position, velocity (default: the
    config's ``noise_*``); ``noise_tau``: its correlation time (`jaxsmpc.control.uncertainty`;
    None: white, a draw per tick)."""
    g, p = cfg.gait, cfg.mpc
    n, ts = p.horizon, p.ts
    height = functools.partial(scenes.terrain_height, terrain)
    obs, key, theta, omega, pos, vel, est_err = _measured_state(cfg, m, carry, noise, noise_tau)
    yaw = theta[2]
    x0 = jnp.concatenate([theta, pos, omega, vel])

    hold = gt.start_hold(g, start_phase) if cfg.start_hold else None
    _, stance, s, dt_td = gt.schedule(g, carry.t, start_phase, hold)  # dt_td: time to the next touchdown
    contact = gt.contact_sequence(g, carry.t, start_phase, n, ts, whole_interval=True, hold=hold)  # (N, 4)

    vel_fh, v_cmd, yaw_rate = _velocities(cfg, carry, obs, pos, vel, yaw, speed)
    target, keep = _footholds(
        cfg, static, terrain, carry, obs, pos, yaw, vel_fh, v_cmd, (stance, s, dt_td), start_phase, hold
    )

    # foot positions over the horizon: the planted foot until the next touchdown, then the foothold
    contact_pt = obs.feet.at[:, 2].add(-hyq.FOOT_RADIUS)
    tk = ts * jnp.arange(n)
    landed = tk[:, None] >= dt_td[None, :] - 1e-9  # (N, 4)
    feet_world = jnp.where(landed[..., None], target[None], contact_pt[None])
    plane_pts = jnp.where((landed | ~stance[None, :])[..., None], target[None], contact_pt[None])

    plane, ref_base, ref_t, x_ref, ref_now, theta_ref, com_k = _reference(
        cfg, carry, start_phase, theta, pos, yaw, v_cmd, yaw_rate, plane_pts
    )
    feet_rel = feet_world - com_k[:, None, :]

    apex, delay = _swing(cfg, geom, terrain, height, carry, obs, target, v_cmd, stance, s, dt_td, keep)
    return Plan(
        x0,
        x_ref,
        theta_ref,
        contact,
        feet_rel,
        target,
        apex,
        delay,
        obs.theta,
        obs.omega,
        obs.com_pos,
        obs.com_vel,
        key,
        plane,
        ref_now[0],
        ref_base,
        ref_t,
        vel_fh,
        omega,
        est_err,
    )
