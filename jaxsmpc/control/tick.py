"""The parts of one MPC tick of one trial (§3.4, Figure 11) after its plan (`jaxsmpc.control.plan`):
the loop's state, leg control, physics, outcome. `leg_control` is one 250 Hz leg-control step (swing, §3.4.7, and
Jacobian-transpose stance torques, §3.4.8); `stance_wbc` swaps in the trunk controller's torques
(eq 59); `physics_step` runs the MJX substeps of a leg step; `trial_outcome` checks goal and fall.
Each works on one trial; `jaxsmpc.control.loop` vmaps them over the batch.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from jaxsmpc import linalg, mpc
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


def _leg_wrench_forces(qm, rot, feet_rel, stance, ddq_d):
    """ΔF (4, 3) on the stance feet that produces the legs' wrench W_leg = M_ua q̈_d (eq 55-56);
    qm: the full (18, 18) mass matrix."""
    w = qm[0:6, 6:18] @ ddq_d  # free joint: force (world), torque (body frame, about the base)
    w = jnp.concatenate([w[:3], rot @ w[3:6]])
    cols = []
    for i in range(4):
        s = jnp.array(
            [
                [0.0, -feet_rel[i, 2], feet_rel[i, 1]],
                [feet_rel[i, 2], 0.0, -feet_rel[i, 0]],
                [-feet_rel[i, 1], feet_rel[i, 0], 0.0],
            ]
        )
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
    w = sim.base_angular_velocity(d)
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
    tau = jnp.where(
        loaded[:, None],
        lg.limit_torque(tau_st, cfg.legs.torque_limit),
        jnp.clip(tau_sw, -cfg.legs.torque_limit, cfg.legs.torque_limit),
    ).reshape(-1)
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
        with jax.named_scope("tick_check"):
            hit = hit | sim.non_foot_contacts(m, dd)
        return (dd, hit), None

    hit0 = jnp.zeros(len(hyq.NON_FOOT_GEOMS), bool)
    (d, hit), _ = jax.lax.scan(physics, (carry.data, hit0), None, length=cfg.physics_substeps)
    carry = carry._replace(
        data=d, t=carry.t + 1.0 / cfg.leg_rate, liftoff=ctl.liftoff, touched=ctl.touched, air=ctl.air
    )
    return carry, hit


def trial_outcome(cfg: LoopConfig, terrain, goal_x, carry: Carry, nonfoot):
    """(finished, outcome) of one trial after a tick, from the ground-truth state.

    nonfoot: (5,) bool, the trunk / each shin touched the terrain in the tick. A fall is what would
    be one on the robot: a trunk contact, the trunk's height above the terrain below
    ``fall_height`` or |roll| or |pitch| above ``fall_angle``. A shin strike is a fall only where the
    shins do not collide (`SimConfig.shin_collisions` off, the earlier model)."""
    d = carry.data
    finite = sim.is_finite(d)
    base = sim.base_position(d)
    theta = sim.base_euler(d)
    h, _ = scenes.terrain_height_normal(terrain, base[:2])
    fell = (base[2] - h < cfg.fall_height) | (jnp.abs(theta[0]) > cfg.fall_angle) | (jnp.abs(theta[1]) > cfg.fall_angle)
    fell = fell | (jnp.any(nonfoot) if not cfg.sim.shin_collisions else nonfoot[0])
    goal = base[0] >= goal_x
    out = jnp.where(
        ~finite, Outcome.NON_FINITE, jnp.where(fell, Outcome.FALL, jnp.where(goal, Outcome.GOAL, Outcome.TIMEOUT))
    )
    return (~finite) | fell | goal, out.astype(jnp.int32)
