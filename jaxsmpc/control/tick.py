"""The parts of one MPC tick of one trial (§3.4, Figure 11): plan, leg control, physics, outcome.

`make_plan` turns the measured state into the MPC's inputs (gait eq 27-28, footholds eq 26-28 and
§3.4.3, CoM reference eq 29-33); `leg_control` is one 250 Hz leg-control step (swing, §3.4.7, and
Jacobian-transpose stance torques, §3.4.8); `stance_wbc` swaps in the trunk controller's torques
(eq 59); `physics_step` runs the MJX substeps of a leg step; `trial_outcome` checks goal and fall.
Each works on one trial; `jaxsmpc.control.loop` vmaps them over the batch.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from jaxsmpc import linalg, mpc
from jaxsmpc.control import com_reference as rf
from jaxsmpc.control import footholds as fh
from jaxsmpc.control import gait as gt
from jaxsmpc.control import legs as lg
from jaxsmpc.control import trunk as tc
from jaxsmpc.control import uncertainty as unc
from jaxsmpc.control.config import LoopConfig
from jaxsmpc.control.logs import Outcome
from jaxsmpc.physics import sim
from sims import scenes
from sims.hyq import constants as hyq


class Trial(NamedTuple):
    """Per-trial inputs of the loop (leading batch axis B)."""

    settings: mpc.ControllerSettings
    speed: jax.Array  # (B,) V_f,x
    start_phase: jax.Array  # (B,)
    key: jax.Array  # (B, 2) PRNG keys
    wbc: jax.Array  # (B,) bool: stance torques from the trunk controller (eq 59), else Jacobian transpose
    world: object = None  # a batched `jaxsmpc.physics.world.World` (per-trial course and robot), or None
    plant: object = None  # a batched `jaxsmpc.control.uncertainty.Plant` (estimator, latency, pushes), or None


class Carry(NamedTuple):
    """Closed-loop state of one trial (batched with a leading axis in the scan)."""

    data: mjx.Data
    t: jax.Array  # () time since the start command
    liftoff: jax.Array  # (4, 3) foot centre at the latest lift-off (the swing start)
    touched: jax.Array  # (4,) bool the foot has touched the terrain since its stance began
    air: jax.Array  # (4,) int32 consecutive leg steps a touched foot has been out of contact
    target: jax.Array  # (4, 3) current foothold of each leg (terrain surface)
    plane: jax.Array  # (N, 3) terrain plane of each horizon step, filtered (plane_tau)
    apex: jax.Array  # (4,) swing apex height of each leg
    swing_delay: jax.Array  # (4, 2) start and end delays of each swing's horizontal move (`legs.swing_plan`)
    vel_fh: jax.Array  # (2,) the footholds' horizontal velocity, low-passed over the ticks (foothold_vel_tau)
    grf: jax.Array  # (4, 3) GRFs held between MPC ticks
    plan: jax.Array  # (N, 4, 3) GRF plan of the latest tick whose QP converged, shifted to now
    warm: mpc.WarmStart
    omega_pred: jax.Array  # (3,) ω_{k|k-1}
    ref_pred: jax.Array  # (12,) x_d[k|k-1], the reference for this tick set at the previous one
    ref_base: jax.Array  # (3,) x, y, yaw the held reference was built from (reference_hold)
    ref_t: jax.Array  # () time the held reference was built (the tick at or after a stance change)
    trunk_u: jax.Array  # (30,) the trunk controller's last [v̇; F] (its warm start)
    trunk_y: jax.Array  # (62,) and its multipliers
    done: jax.Array  # () bool
    outcome: jax.Array  # () int Outcome
    outcome_time: jax.Array  # ()
    x_start: jax.Array  # () CoM x at the start
    y_start: jax.Array  # () CoM y at the start
    key: jax.Array  # (2,)
    # with a `Trial.plant` (else None): the estimator error of Θ, ω, r, ṙ (rows) and the current push
    est_err: jax.Array | None = None  # (4, 3)
    push: unc.PushState | None = None


class Standing(NamedTuple):
    """Arrays derived once per config (closed over by the jitted program)."""

    neutral: np.ndarray  # (4, 2) standing foot positions relative to the CoM, trunk frame
    com_offset: np.ndarray  # (3,) CoM relative to the trunk origin at the standing pose, trunk frame


def standing_static(geom: lg.LegGeometry, mj_model) -> Standing:
    import mujoco

    d = mujoco.MjData(mj_model)
    d.qpos[7:19] = hyq.STAND_JOINT_POSE
    mujoco.mj_forward(mj_model, d)
    trunk = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, hyq.TRUNK_BODY)
    com = np.array(d.subtree_com[trunk]) - np.array(d.qpos[:3])
    feet = np.asarray(lg.forward_kinematics(geom, jnp.asarray(hyq.STAND_JOINT_POSE.reshape(4, 3))))
    # The neutral points (eq 26's p̄_i) are the standing feet centred on the CoM, not on the hips:
    # in a trot's diagonal support the CoM must stay on the support line, and HyQ's CoM sits ahead
    # of the hips' centre (why: docs/design.md#neutral-points-centred-on-the-com).
    return Standing(neutral=feet[:, :2] - feet[:, :2].mean(axis=0, keepdims=True), com_offset=com)


# --------------------------------------------------------------------------------------------
# helpers (one trial)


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
    delay, apex = lg.swing_plan(path_top, p0, pf_centre, apex, hyq.FOOT_RADIUS, lp.swing_xy_delay,
                                lp.swing_clearance, lp.swing_max_delay, apex_drops=drops, joint_excess=excess,
                                n_delay=9 if lp.swing_max_delay > 0.0 else 1, n_s=31 if lp.swing_joint_check else 61)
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


def _leg_wrench_forces(qm, rot, feet_rel, stance, ddq_d):
    """ΔF (4, 3) on the stance feet that produces the legs' wrench W_leg = M_ua q̈_d (eq 55-56);
    qm: the full (18, 18) mass matrix."""
    w = qm[0:6, 6:18] @ ddq_d  # free joint: force (world), torque (body frame, about the base)
    w = jnp.concatenate([w[:3], rot @ w[3:6]])
    cols = []
    for i in range(4):
        s = jnp.array([[0.0, -feet_rel[i, 2], feet_rel[i, 1]],
                       [feet_rel[i, 2], 0.0, -feet_rel[i, 0]],
                       [-feet_rel[i, 1], feet_rel[i, 0], 0.0]])  # fmt: skip
        cols.append(jnp.concatenate([jnp.eye(3), s]) * stance[i])
    g = jnp.concatenate(cols, axis=1)  # (6, 12)
    df = g.T @ linalg.spd_solve(g @ g.T + 1e-3 * jnp.eye(6), w)
    return df.reshape(4, 3)


class LegCommand(NamedTuple):
    """Torques of one 250 Hz leg-control step of one trial, before the stance mapping is chosen."""

    tau: jax.Array  # (12,) swing legs: swing controller; stance legs: Jacobian-transpose mapping
    stance: jax.Array  # (4,) bool stance torques applied: scheduled stance, foot touched down in it
    ddq_d: jax.Array  # (12,) swing-leg joint accelerations commanded (0 for stance legs)
    liftoff: jax.Array  # (4, 3)
    touched: jax.Array  # (4,) bool
    air: jax.Array  # (4,) int32


def leg_control(cfg: LoopConfig, geom: lg.LegGeometry, m, carry: Carry, start_phase) -> LegCommand:
    """One 250 Hz leg-control step of one trial: swing and Jacobian-transpose stance torques."""
    g = cfg.gait
    d = carry.data
    hold = gt.start_hold(g, start_phase) if cfg.start_hold else None
    _, stance, s, _ = gt.schedule(g, carry.t, start_phase, hold)
    q = sim.joint_positions(d).reshape(4, 3)
    dq = sim.joint_velocities(d).reshape(4, 3)
    base = sim.base_position(d)
    rot = sim.base_rotation(d)
    v_base = sim.base_linear_velocity(d)
    w = rot @ d.qvel[3:6]  # = sim.base_angular_velocity(d), with this rot
    feet = base + lg.forward_kinematics(geom, q) @ rot.T
    jac = lg.jacobian(geom, q)
    jac_w = jnp.einsum("ij,ljk->lik", rot, jac)
    liftoff = jnp.where(stance[:, None], feet, carry.liftoff)
    # stance torques only once the foot has touched the terrain in this stance; a late foot keeps
    # descending (see LegControlParams.touchdown_speed); a foot that bounces keeps them, unless it
    # stays off the terrain for LegControlParams.release_steps leg steps
    contact = sim.foot_contacts(m, d)
    air = jnp.where(stance & carry.touched & ~contact, carry.air + 1, 0)
    kept = carry.touched if cfg.legs.release_steps == 0 else carry.touched & (air < cfg.legs.release_steps)
    touched = stance & (kept | contact)
    loaded = touched if cfg.legs.touchdown_speed > 0.0 else stance
    search = stance & ~loaded

    # swing: world-frame trajectory to the foothold -> trunk frame -> IK
    centre = carry.target.at[:, 2].add(hyq.FOOT_RADIUS)
    pos_d, vel_d, acc_d = lg.swing_trajectory(liftoff, centre, carry.apex, s, g.swing_time, carry.swing_delay)
    pos_d = jnp.where(search[:, None], feet, pos_d)
    lag = jnp.maximum(feet[:, 2] - centre[:, 2], 0.0)  # a late foot still above its planned foothold
    down = cfg.legs.touchdown_speed + cfg.legs.touchdown_gain * lag
    vel_d = jnp.where(search[:, None], jnp.stack([jnp.zeros_like(down), jnp.zeros_like(down), -down], axis=-1), vel_d)
    acc_d = jnp.where(search[:, None], 0.0, acc_d)
    rel = (pos_d - base) @ rot
    q_d, _ = lg.inverse_kinematics(geom, rel)
    v_rel = (vel_d - v_base - jnp.cross(w, pos_d - base)) @ rot
    a_rel = acc_d @ rot
    j_d = lg.jacobian(geom, q_d)
    jtj = jnp.einsum("lki,lkj->lij", j_d, j_d) + 1e-4 * jnp.eye(3)
    dq_d = linalg.spd_solve(jtj, jnp.einsum("lki,lk->li", j_d, v_rel))
    ddq_d = linalg.spd_solve(jtj, jnp.einsum("lki,lk->li", j_d, a_rel))
    ddq_d = jnp.where(loaded[:, None], 0.0, ddq_d)

    qm = mjx.full_m(m, d)
    idx = 6 + jnp.arange(12).reshape(4, 3)
    m_leg = qm[idx[:, :, None], idx[:, None, :]]  # (4, 3, 3)
    bias = d.qfrc_bias[6:18].reshape(4, 3)
    tau_sw = lg.swing_torque(cfg.legs, m_leg, bias, q, dq, q_d, dq_d, ddq_d)
    grf = carry.grf
    if cfg.leg_inertia:
        grf = grf + _leg_wrench_forces(qm, rot, feet - base, loaded, ddq_d.reshape(-1))
    tau_st = lg.stance_torque(cfg.legs, jac_w, grf, bias, dq)
    tau = jnp.where(loaded[:, None], lg.limit_torque(tau_st, cfg.legs.torque_limit),
                    jnp.clip(tau_sw, -cfg.legs.torque_limit, cfg.legs.torque_limit)).reshape(-1)
    return LegCommand(tau, loaded, ddq_d.reshape(-1), liftoff, touched, air.astype(jnp.int32))


def stance_wbc(cfg: LoopConfig, m, data, grf, ctl: LegCommand, wbc, warm):
    """Stance-leg torques from the trunk controller (eq 59) for the trials with ``wbc`` (batch).

    Returns (τ (B, 12), failed (B,) bool, warm): swing legs keep the swing controller's torques; a
    trial whose trunk QP failed keeps the Jacobian-transpose torques (`jaxsmpc.control.trunk.solve`'s
    fallback) and is flagged. Trials without ``wbc`` are returned unchanged (flag False). ``warm`` =
    (U (B, trunk.N_VAR), y (B, trunk.N_ROWS), `trunk.cold_start`), the last solutions (`TrunkParams.warm_start`), returned updated.
    """
    out = tc.solve_batch(cfg.trunk, m, data, grf, ctl.stance, ctl.ddq_d, leg_wrench=cfg.leg_inertia, warm=warm)
    use = wbc[:, None] & jnp.repeat(ctl.stance, 3, axis=1)
    u_new = jnp.concatenate([out.vdot, out.force.reshape(-1, 12)], axis=1)
    new_warm = (jnp.where(wbc[:, None], u_new, warm[0]), jnp.where(wbc[:, None], out.dual, warm[1]))
    return jnp.where(use, out.tau, ctl.tau), wbc & out.fallback, new_warm


def physics_step(cfg: LoopConfig, m, carry: Carry, tau, ctl: LegCommand, push: bool = False) -> tuple[Carry, jax.Array]:
    """The physics substeps of one leg-control step of one trial under torques ``tau`` (12,); the
    step's per-leg state (lift-off points, touchdown latch) comes from ``ctl``. Also returns (5,)
    bool: the trunk / each shin penetrated the terrain at the start of some substep
    (`sim.non_foot_contacts`, the exact distance to the terrain, so a touch is caught where it happens).
    ``push``: the trunk carries the force of ``carry.push`` acting at the step's start (`uncertainty`)."""
    if push:
        force = unc.push_force_at(carry.push, carry.t)
        carry = carry._replace(data=unc.apply_push(carry.data, sim.trunk_body_id(m), force))

    def physics(state, _):
        dd, hit = state
        dd = sim.step(m, dd, tau)  # its derived poses are those at the substep's start
        return (dd, hit | sim.non_foot_contacts(m, dd)), None

    hit0 = jnp.zeros(len(hyq.NON_FOOT_GEOMS), bool)
    (d, hit), _ = jax.lax.scan(physics, (carry.data, hit0), None, length=cfg.physics_substeps)
    carry = carry._replace(data=d, t=carry.t + 1.0 / cfg.leg_rate, liftoff=ctl.liftoff, touched=ctl.touched, air=ctl.air)
    return carry, hit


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


def make_plan(cfg: LoopConfig, geom, static: Standing, m, terrain, carry: Carry, speed, start_phase, noise=None,
              noise_tau=None):
    """State → gait → footholds → reference → MPC inputs, for one trial at an MPC tick. ``noise``:
    (4,) standard deviations of the measurement noise on Θ, ω, position, velocity (default: the
    config's ``noise_*``); ``noise_tau``: its correlation time (`jaxsmpc.control.uncertainty`;
    None: white, a draw per tick)."""
    g, p = cfg.gait, cfg.mpc
    n, ts = p.horizon, p.ts
    height_normal = functools.partial(scenes.terrain_height_normal, terrain)
    height = functools.partial(scenes.terrain_height, terrain)
    # the shin check's highest terrain within the shin's radius: one query on the grown boxes
    shin_top = functools.partial(scenes.terrain_height, scenes.dilate(terrain, cfg.footholds.shin_radius))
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
        est_err = unc.estimator_error(carry.est_err, jnp.stack([jnp.asarray(x, dt) for x in sd]), normal, ts,
                                      noise_tau, carry.t < 0.5 * ts)
        theta, omega, pos, vel = (x + e for x, e in zip((obs.theta, obs.omega, obs.com_pos, obs.com_vel), est_err))
    yaw = theta[2]
    # footholds: velocity of the CoM as a point of the rigid trunk, without the swing legs' momentum
    # (measurement noise kept; why: docs/design.md#foothold_rigid_velocity)
    vel_fh = vel
    if cfg.foothold_rigid_velocity:
        vel_fh = obs.base_vel + jnp.cross(obs.omega, obs.com_pos - obs.base_pos) + (vel - obs.com_vel)
    vel_fh = filter_velocity(carry.vel_fh, vel_fh[:2], carry.t < 0.5 * ts, ts, cfg.foothold_vel_tau)
    x0 = jnp.concatenate([theta, pos, omega, vel])

    hold = gt.start_hold(g, start_phase) if cfg.start_hold else None
    _, stance, s, dt_td = gt.schedule(g, carry.t, start_phase, hold)  # dt_td: time to the next touchdown
    contact = gt.contact_sequence(g, carry.t, start_phase, n, ts, whole_interval=True, hold=hold)  # (N, 4)

    # footholds (eq 26-28) around the neutral points under the hips, horizontal frame
    if cfg.speed_ramp > 0.0:  # the commanded speed rises linearly from 0 over speed_ramp seconds
        speed = speed * jnp.clip(carry.t / cfg.speed_ramp, 0.0, 1.0)
    vy_cmd, yaw_rate = (c.astype(speed.dtype) for c in supervisor(cfg, pos[1] - carry.y_start, yaw))
    v_cmd = jnp.stack([speed, vy_cmd])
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
    new_target = fh.adapt_footholds(cfg.footholds, height_normal, nominal, hip,
                                    heading=jnp.stack([jnp.cos(yaw), jnp.sin(yaw)]), hip_liftoff=hip_liftoff,
                                    previous=previous, hold=same_touchdown, height_within=shin_top)
    keep = (~stance) & (s > cfg.foothold_freeze)
    target = jnp.where(keep[:, None], carry.target, new_target)

    # foot positions over the horizon: the planted foot until the next touchdown, then the foothold
    contact_pt = obs.feet.at[:, 2].add(-hyq.FOOT_RADIUS)
    tk = ts * jnp.arange(n)
    landed = tk[:, None] >= dt_td[None, :] - 1e-9  # (N, 4)
    feet_world = jnp.where(landed[..., None], target[None], contact_pt[None])
    plane_pts = jnp.where((landed | ~stance[None, :])[..., None], target[None], contact_pt[None])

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
    x_ref, _ = rf.com_reference(ref_pos, ref_yaw, v_cmd, yaw_rate, plane_pts, cfg.com_height, n, ts,
                                lateral_anchor=lat, plane=plane, dt=ref_dt)
    ref_now, _ = rf.com_reference(ref_pos, ref_yaw, v_cmd, yaw_rate, plane_pts[:1], cfg.com_height, 1, ts,
                                  lateral_anchor=lat, plane=plane[:1], dt=now_dt)
    theta_ref = jnp.concatenate([theta[None], x_ref[:-1, 0:3]], axis=0)  # linearisation at steps 0..N-1
    if cfg.arms_on_anchor or not (cfg.lateral_anchor or cfg.reference_hold):
        x_arm = x_ref
    else:
        x_arm, _ = rf.com_reference(pos, yaw, v_cmd, yaw_rate, plane_pts, cfg.com_height, n, ts, plane=plane)
    com_k = jnp.concatenate([pos[None], x_arm[:-1, 3:6]], axis=0)
    feet_rel = feet_world - com_k[:, None, :]

    p0 = jnp.where(stance[:, None], obs.feet, carry.liftoff)
    foot_top = functools.partial(scenes.terrain_height, scenes.dilate(terrain, hyq.FOOT_RADIUS))
    apex, delay = _swing_shape(cfg, geom, height, foot_top, p0, target.at[:, 2].add(hyq.FOOT_RADIUS), obs.base_pos,
                               sim.quat_to_rotation(obs.base_quat), v_cmd, dt_td)
    apex = jnp.where(keep, carry.apex, apex)
    # a swing's timing is set until its horizontal move begins (a later change would move the foot back)
    moving = (~stance) & (s > carry.swing_delay[:, 0])
    delay = jnp.where(moving[:, None], carry.swing_delay, delay)
    return Plan(x0, x_ref, theta_ref, contact, feet_rel, target, apex, delay, obs.theta, obs.omega, obs.com_pos,
                obs.com_vel, key, plane, ref_now[0], ref_base, ref_t, vel_fh, omega, est_err)


def trial_outcome(cfg: LoopConfig, terrain, goal_x, carry: Carry, nonfoot):
    """(finished, outcome) of one trial after a tick, from the ground-truth state.

    nonfoot: (5,) bool, the trunk / each shin touched the terrain in the tick. A fall is what would
    be one on the robot: a trunk contact, the trunk's height above the terrain below
    ``fall_height`` or |roll| or |pitch| above ``fall_angle``. A shin strike is a fall only where the
    shins do not collide (`SimConfig.shin_collisions` off, the earlier model)."""
    d = carry.data
    finite = sim.is_finite(d)
    base = d.qpos[0:3]
    theta = sim.base_euler(d)
    h, _ = scenes.terrain_height_normal(terrain, base[:2])
    fell = (base[2] - h < cfg.fall_height) | (jnp.abs(theta[0]) > cfg.fall_angle) | (jnp.abs(theta[1]) > cfg.fall_angle)
    fell = fell | (jnp.any(nonfoot) if not cfg.sim.shin_collisions else nonfoot[0])
    goal = base[0] >= goal_x
    out = jnp.where(~finite, Outcome.NON_FINITE, jnp.where(fell, Outcome.FALL, jnp.where(goal, Outcome.GOAL, Outcome.TIMEOUT)))
    return (~finite) | fell | goal, out.astype(jnp.int32)
