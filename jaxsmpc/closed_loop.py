"""The closed loop of the thesis's control architecture (§3.4, Figure 11) as one jitted program.

One MPC tick (25 Hz, Ts = 40 ms) of a batch of trials:

    state from the simulator (ground truth, optional seeded noise)
    → gait phases and contact sequence over the horizon (eq 27-28)
    → footholds: nominal (eq 26-28) adapted on the exact terrain (§3.4.3)
    → CoM reference (eq 29-33), plane fitted to the terrain under the feet
    → batched MPC/SMPC (`jaxsmpc.mpc.solve_batch`, warm-started from the previous tick)
    → inner `lax.scan` over leg-control steps (250 Hz): swing trajectories + IK + inverse-dynamics
      feed-forward + PD for swing legs, τ = -Jᵀ F (+ leg bias) for stance legs with the held GRFs
      and the current Jacobians, optional leg-inertia compensation (eq 55-56); each leg step runs
      `physics_substeps` MJX steps
    → outcome checks (goal line, fall, non-finite); a finished trial is frozen and masked.

The outer `lax.scan` runs over ticks and returns a `jaxsmpc.logs.TickLog`. Trials are batched
with `vmap` inside the tick, so everything has static shapes and one compiled program serves a
batch that mixes controller presets, noise settings, start phases and seeds.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from jaxsmpc import footholds as fh
from jaxsmpc import linalg
from jaxsmpc import gait as gt
from jaxsmpc import legs as lg
from jaxsmpc import mpc, qp
from jaxsmpc import reference as rf
from jaxsmpc import sim
from jaxsmpc import trunk as tc
from jaxsmpc.logs import TRIAL_SETTINGS, Outcome, TickLog
from sims import scenes
from sims.hyq import constants as hyq


# State weights of the closed loop: eq 86's, except the horizontal position and velocity weights
# (1 in eq 86, 20 here). With eq 86's weights the MPC trades horizontal velocity for attitude and
# the trot drifts until it falls (measured on flat ground with the moment arms about the anchored
# reference, see ``LoopConfig.arms_on_anchor``; not re-measured since that fix).
Q_WALK = (200.0, 200.0, 50.0, 20.0, 20.0, 50.0, 1.0, 1.0, 1.0, 20.0, 20.0, 50.0)


# ADMM settings of the closed loop's MPC QP: `jaxsmpc.qp.Settings`' defaults at eps 1e-4 with a
# real-time budget of 1000 iterations per tick (`jaxsmpc.mpc.MPCParams` allows 4000), warm-started
# from the previous tick's shifted solution. A batch's solve waits for its slowest element, so the
# budget bounds every tick's time on a GPU. A tick that hits it records Status.MAX_ITER and applies
# the step of the latest converged plan that falls on that tick: an unconverged ADMM iterate can be
# far off (with a 200-iteration budget, such iterates applied as GRFs at ticks 3-5 threw 2 of 10
# pallet-course starts within 0.9 s). Measured alternatives (CPU, float64): scaling 1 and ρ = 0.01
# cut the iterations per tick from 86 to 31 on flat-ground trots, but the trot then leaves the
# flat-ground test's bounds (attitude > 0.15 rad, ω prediction rms > 0.15 rad/s). With eq 86's
# R = 1e-10 the cost is nearly flat along force distributions of equal wrench (first-step GRFs of
# 1e-4 solutions differ from Clarabel's by 39 N on average, 180 N at worst, on 16 trotting robots),
# so the GRFs applied depend on the solver's path; R = 1e-5 (on u − u_g, `MPCParams.R_about_weight`)
# fixes that (within 4 N after 20 iterations) but took authority from the attitude control: 0 of
# 10 MPC trials reached the pallet course's goal, falling earlier than with R = 1e-10.
# Speed (issue 7; one H100, float32, pallets, `jaxsmpc bench closed-loop --batch 4096 --duration
# 0.4 --no-split --qp ...`, side by side): these settings (Cholesky KKT) 243 robot-s/s, the inverse
# KKT 263, + a warm start of ρ (`warm_rho`: each tick starts from the previous tick's final ρ
# instead of 0.1; mean iterations 56 -> 27, the batch's slowest QP per tick 294 -> 148) 464, + the
# compacted tail (`compact_fraction` 0.25, `compact_levels` 2: the last running quarter, then
# sixteenth, of the batch iterate on alone) 778. The compacted tail is on here (one level: on the
# CPU a second one added compile time and no speed); it runs the same iteration. Warm ρ is not:
# it changes the ADMM's path, hence the GRFs' split over the feet (the cost is nearly flat there,
# above), and in the closed-loop tests' batch (float64) the stances that see a four-leg
# contact-force spike (> 1 kN) went from 8 to 20 of 348 with it (on the course, float32: 1.25
# ticks per 1,000 over 1.5 kN against 0.65-0.8 without it). Goals were not worse: 164 of 180
# `sweeps/thesis.toml` trials on the H100 against 158 without it; MPC and SMPC 10/10 each in 10
# CPU trials. The GPU studies in `sweeps/` (thesis.toml, sigma_p.toml) set `FAST_QP`.
# scaling 0 (no Ruiz equilibration): the MPC QP comes out of `mpc.build_qp` scaled well enough, and
# equilibrating it (the default 10 passes) made the slow elements slower. `jaxsmpc course --trials
# 30`'s 180 trials, float64, 2-core CPU: 161 goals against 157 with 10 passes (89a49fc), no tick at
# the 1000-iteration cap, the largest 130 iterations, the batch's slowest per tick 36.9 on average;
# 2,279 s against 3,094 s wall. Cold HyQ MPC QPs at 1e-4 (float64, 64, FAST_QP): mean 200 against 35
# iterations, largest 860 against 80. (Scaling 1 with ρ = 0.01, above, is a different setting.)
LOOP_QP = qp.Settings(eps_abs=1e-4, eps_rel=1e-4, max_iter=1000, compact_fraction=0.25, scaling=0)
# LOOP_QP with the inverse KKT, warm ρ and a two-level compacted tail: the fastest measured on a GPU.
# refactor_fraction 1/8: a check where at most an eighth of the batch changes ρ (with warm ρ, about
# 4 % of the running elements per check on the pallet course) factorises only those, not the whole
# batch; the iterates are the same (bit-identical on the CPU), only the factorisation work moves:
# 6-12 % less loop time on the 2-core CPU (float32, batch 96, 1 s; issue 7's notes).
# Without equilibration, as LOOP_QP: sweeps/thesis.toml's settings, float32, the 2-core CPU, 30 trials
# per preset, scaling 10 against 0: trials that hit the 1000-iteration cap 5 against 0, SMPC mean
# iterations 54.3 against 27.8, largest 1000 against 320; goals 152 against 154 of 180. Cold HyQ
# MPC QPs (float32, 128): mean 239 against 37 iterations, largest 1000 against 80.
FAST_QP = dataclasses.replace(LOOP_QP, kkt_solver="inverse", warm_rho=True, compact_levels=2,
                              refactor_fraction=0.125)


# Friction coefficient of the closed loop's MPC: 0.4, below eq 50's μ = 0.7 and the simulated
# feet's 1.0. Where a diagonal pair stands at different heights (stepping onto or off a pallet), the
# lower foot slid 10-18 cm within its stance under μ = 0.7 forces applied through Jᵀ (hind feet
# forward toward a pallet's front edge, front feet backward toward its rear edge) until the shin hit
# the edge: the most common fall on the pallet course. Pallet course, MPC, 10 start phases, 20 s
# (CPU): μ = 0.7 left 2 trials standing, μ = 0.4 left 5.
MU_WALK = 0.4


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Static settings of the closed loop (one compiled program per distinct config).

    course: 'pallets' or 'flat'; duration: time limit of a trial [s] (rounded up to whole ticks);
    leg_rate: leg-control rate [Hz] (250 in the thesis), such that Ts·leg_rate and
    1/(leg_rate·timestep) are integers; mpc: `jaxsmpc.mpc.MPCParams` (Ts, N, ...; default: eq 86
    with the `Q_WALK` state weights, the `LOOP_QP` solver settings and μ = `MU_WALK`); sim: `jaxsmpc.sim.SimConfig`;
    gait, footholds, legs: parameters of those modules.
    com_height: CoM height above the plane fitted under the feet [m]; step_height: swing apex
    above the highest of lift-off, touchdown and the terrain in between [m]; lateral_anchor: hold
    the reference's world y at the start value (a straight course) instead of eq 31's r_y;
    leg_inertia: add the legs' wrench M_ua q̈_d to the MPC wrench (eq 55-56);
    foothold_freeze: swing progress after which a swing leg's foothold is no longer adapted.
    speed_ramp: time [s] over which the forward speed command rises from 0 to the trial's speed
    (0: a step at the start command). With a step, the first QP asks for the whole 0.15 m/s within
    one 40 ms step (≈ 75 N of forward force per foot) and, in some start phases, the start
    transient threw HyQ within 0.64 s on flat ground.
    trunk_controller: compile the trunk controller (eq 59, `jaxsmpc.trunk`), which maps the MPC
    wrench to stance torques in the trials whose ``stance_mapping`` column is 'wbc'; `run_batch`
    turns it on when a batch asks for it (off, the program is smaller and compiles faster).
    trunk: `jaxsmpc.trunk.TrunkParams`. With ``leg_inertia`` the trunk QP adds the legs' wrench
    M_ua q̈_d to W_d (eq 56), as the Jacobian-transpose path adds it to the GRFs.
    arms_on_anchor: False (default): the foot moment arms p_i[k] of eq 42/74 at steps k ≥ 1 are
    taken about eq 31's CoM reference (the measured CoM moved with the commanded velocity), also
    when ``lateral_anchor`` holds the reference's y; True takes them about the anchored reference.
    The arms must be about where the CoM will be: with the anchored arms, a trunk δy off the
    anchor had every arm but the first off by δy, the MPC mispredicted the roll rate (ω_x
    prediction error rms 0.4-1.1 rad/s against 0.04-0.05 with eq 31's arms, flat ground), the
    lateral error fed itself and the trot fell sideways after 2.7-5.3 s.
    start_hold: a leg whose start phase is mid-swing stays on the ground until its scheduled
    touchdown (`jaxsmpc.gait.start_hold`) instead of jumping to the middle of its swing (at start
    phase 0.75 that jump threw HyQ after 0.64 s).
    foothold_rigid_velocity: the footholds' velocity terms (eq 26, 28 and the velocity feedback)
    use the CoM velocity of the rigid trunk (trunk twist at the CoM) instead of the whole-body CoM
    velocity, which carries the swing legs' momentum (up to ~0.3 m/s in a swing; with it the first
    steps after the start overshoot their footholds, roll reaches 0.17 rad and touchdowns miss by
    up to 3.3 cm). The MPC's state keeps the whole-body CoM velocity.
    plane_tau: time constant [s] of a first-order low-pass filter, over the ticks, on the terrain
    plane of each horizon step (eq 32; `reference.filter_plane`; 0: each tick's own fit). A plane
    through four footholds of which one is still on the ground before a step-up and three on the
    top is tilted sideways, and a foothold that flips between the two surfaces flips the roll and
    pitch references with it. On the pallet course (MPC, hind feet before pallet 2) the MPC's
    stance forces then alternated by about ±100 N from one tick to the next, the trunk's roll rate
    reached 0.6 rad/s, the measured velocity jumped (0.145 -> 0.023 -> 0.205 m/s in three ticks),
    the footholds' velocity feedback moved the nominal footholds by up to 0.18 m, and the
    footholds flipped again: a loop at the MPC's rate. Measured with 0.2 s, the default (MPC, 10
    trials, 45 s, CPU, float32, with ``FootholdParams.keep_previous``): 10/10 goals against 9/10;
    surface flips of swing footholds 190 -> 62, ticks with |ω_xy| > 0.4 rad/s 978 -> 513,
    tick-to-tick sign flips of the summed stance fx 1334 -> 736; all six presets, 55 of 60 goals.
    Contact-force spikes in four-leg supports (> 1.5 kN within one 4 ms leg step) remain, about
    once per 1,000 ticks with or without it (MPC, 10 trials: 9 ticks at plane_tau 0, 6 at 0.2).
    Noise on the state the controller sees (std per component; 0 = ground truth): noise_omega
    [rad/s], noise_vel [m/s], noise_theta [rad], noise_pos [m].
    Fall: trunk height above the terrain below ``fall_height`` [m], |roll| or |pitch| above
    ``fall_angle`` [rad], or a trunk/shin contact.
    """

    course: str = "pallets"
    duration: float = 45.0
    leg_rate: float = 250.0
    mpc: mpc.MPCParams = dataclasses.field(
        default_factory=lambda: mpc.MPCParams(Q=Q_WALK, qp_settings=LOOP_QP, mu=MU_WALK))
    sim: sim.SimConfig = dataclasses.field(default_factory=sim.SimConfig)
    gait: gt.GaitParams = dataclasses.field(default_factory=gt.GaitParams)
    footholds: fh.FootholdParams = dataclasses.field(default_factory=fh.FootholdParams)
    legs: lg.LegControlParams = dataclasses.field(default_factory=lg.LegControlParams)
    com_height: float = 0.56
    step_height: float = 0.10
    lateral_anchor: bool = True
    leg_inertia: bool = False
    foothold_freeze: float = 0.6
    speed_ramp: float = 1.0
    trunk_controller: bool = False
    trunk: tc.TrunkParams = dataclasses.field(default_factory=tc.TrunkParams)
    arms_on_anchor: bool = False
    start_hold: bool = True
    foothold_rigid_velocity: bool = True
    plane_tau: float = 0.2
    noise_omega: float = 0.0
    noise_vel: float = 0.0
    noise_theta: float = 0.0
    noise_pos: float = 0.0
    fall_height: float = 0.30
    fall_angle: float = 0.7

    def __post_init__(self):
        def need(ok, field, rule):
            if not ok:
                raise ValueError(f"LoopConfig.{field} = {getattr(self, field)!r} is out of range: must be {rule}")

        need(self.course in sim.SCENES, "course", f"one of {', '.join(sim.SCENES)}")
        need(0.0 < self.duration <= 600.0, "duration", "in (0, 600] s")
        ts = self.mpc.ts
        need(abs(ts * self.leg_rate - round(ts * self.leg_rate)) < 1e-9 and round(ts * self.leg_rate) >= 1,
             "leg_rate", f"a rate with an integer number of leg steps per MPC step (Ts = {ts} s)")
        sub = 1.0 / (self.leg_rate * self.sim.timestep)
        need(abs(sub - round(sub)) < 1e-6 and round(sub) >= 1, "leg_rate",
             f"a rate with an integer number of physics steps per leg step (timestep {self.sim.timestep} s)")
        need(0.3 <= self.com_height <= 0.7, "com_height", "in [0.3, 0.7] m")
        need(0.0 <= self.step_height <= 0.3, "step_height", "in [0, 0.3] m")
        need(0.0 <= self.foothold_freeze <= 1.0, "foothold_freeze", "in [0, 1]")
        need(0.0 <= self.speed_ramp <= 10.0, "speed_ramp", "in [0, 10] s")
        need(0.0 <= self.plane_tau <= 5.0, "plane_tau", "in [0, 5] s")
        need(isinstance(self.trunk_controller, bool), "trunk_controller", "True or False")
        need(isinstance(self.trunk, tc.TrunkParams), "trunk", "a jaxsmpc.trunk.TrunkParams")
        for f in ("noise_omega", "noise_vel", "noise_theta", "noise_pos"):
            need(0.0 <= getattr(self, f) <= 1.0, f, "in [0, 1]")
        need(0.0 < self.fall_height < 0.6, "fall_height", "in (0, 0.6) m")
        need(0.0 < self.fall_angle <= math.pi / 2, "fall_angle", "in (0, π/2] rad")

    @property
    def ticks(self) -> int:
        """Number of MPC ticks of a trial."""
        return int(math.ceil(self.duration / self.mpc.ts - 1e-9))

    @property
    def leg_steps(self) -> int:
        """Leg-control steps per MPC tick."""
        return int(round(self.mpc.ts * self.leg_rate))

    @property
    def physics_substeps(self) -> int:
        """Physics steps per leg-control step."""
        return int(round(1.0 / (self.leg_rate * self.sim.timestep)))


class Trial(NamedTuple):
    """Per-trial inputs of the loop (leading batch axis B)."""

    settings: mpc.ControllerSettings
    speed: jax.Array  # (B,) V_f,x
    start_phase: jax.Array  # (B,)
    key: jax.Array  # (B, 2) PRNG keys
    wbc: jax.Array  # (B,) bool: stance torques from the trunk controller (eq 59), else Jacobian transpose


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
    grf: jax.Array  # (4, 3) GRFs held between MPC ticks
    plan: jax.Array  # (N, 4, 3) GRF plan of the latest tick whose QP converged, shifted to now
    warm: mpc.WarmStart
    omega_pred: jax.Array  # (3,) ω_{k|k-1}
    ref_pred: jax.Array  # (12,) x_d[k|k-1], the reference for this tick set at the previous one
    done: jax.Array  # () bool
    outcome: jax.Array  # () int Outcome
    outcome_time: jax.Array  # ()
    x_start: jax.Array  # () CoM x at the start
    y_start: jax.Array  # () CoM y at the start
    key: jax.Array  # (2,)


class _Static(NamedTuple):
    """Arrays derived once per config (closed over by the jitted program)."""

    neutral: np.ndarray  # (4, 2) standing foot positions relative to the CoM, trunk frame
    com_offset: np.ndarray  # (3,) CoM relative to the trunk origin at the standing pose, trunk frame


def _geometry() -> lg.LegGeometry:
    return lg.LegGeometry()


def _standing_static(geom: lg.LegGeometry, mj_model) -> _Static:
    import mujoco

    d = mujoco.MjData(mj_model)
    d.qpos[7:19] = hyq.STAND_JOINT_POSE
    mujoco.mj_forward(mj_model, d)
    trunk = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, hyq.TRUNK_BODY)
    com = np.array(d.subtree_com[trunk]) - np.array(d.qpos[:3])
    feet = np.asarray(lg.forward_kinematics(geom, jnp.asarray(hyq.STAND_JOINT_POSE.reshape(4, 3))))
    # The neutral points are the standing feet centred on the CoM: HyQ's CoM sits ~4 cm ahead of
    # the hips' centre, and in a trot's diagonal support the CoM must stay on the support line
    # (no GRF has a moment about it), so footholds centred on the hips make it fall forward.
    return _Static(neutral=feet[:, :2] - feet[:, :2].mean(axis=0, keepdims=True), com_offset=com)


# --------------------------------------------------------------------------------------------
# helpers (one trial)


def _rot_z(yaw):
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.array([[c, -s], [s, c]])


def _apex(cfg: LoopConfig, height, p0, pf_centre):
    """Swing apex per leg: step_height above the highest of lift-off, touchdown, terrain between."""
    u = jnp.linspace(-0.1, 1.1, 13)
    path = p0[:, None, :2] + (pf_centre[:, None, :2] - p0[:, None, :2]) * u[None, :, None]
    h = height(path.reshape(-1, 2))
    top = jnp.max(h.reshape(4, -1), axis=1) + hyq.FOOT_RADIUS
    return jnp.maximum(jnp.maximum(p0[:, 2], pf_centre[:, 2]), top) + cfg.step_height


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


class _LegControl(NamedTuple):
    """Torques of one 250 Hz leg-control step of one trial, before the stance mapping is chosen."""

    tau: jax.Array  # (12,) swing legs: swing controller; stance legs: Jacobian-transpose mapping
    stance: jax.Array  # (4,) bool stance torques applied: scheduled stance, foot touched down in it
    ddq_d: jax.Array  # (12,) swing-leg joint accelerations commanded (0 for stance legs)
    liftoff: jax.Array  # (4, 3)
    touched: jax.Array  # (4,) bool
    air: jax.Array  # (4,) int32


def _leg_control(cfg: LoopConfig, geom: lg.LegGeometry, m, carry: Carry, start_phase) -> _LegControl:
    """One 250 Hz leg-control step of one trial: swing and Jacobian-transpose stance torques."""
    g = cfg.gait
    d = carry.data
    hold = gt.start_hold(g, start_phase) if cfg.start_hold else None
    _, stance, s, _ = gt.schedule(g, carry.t, start_phase, hold)
    q = d.qpos[7:19].reshape(4, 3)
    dq = d.qvel[6:18].reshape(4, 3)
    base = d.qpos[0:3]
    rot = sim.quat_to_rotation(d.qpos[3:7])
    v_base = d.qvel[0:3]
    w = rot @ d.qvel[3:6]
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
    pos_d, vel_d, acc_d = lg.swing_trajectory(liftoff, centre, carry.apex, s, g.swing_time,
                                                cfg.legs.swing_xy_delay)
    pos_d = jnp.where(search[:, None], feet, pos_d)
    vel_d = jnp.where(search[:, None], jnp.array([0.0, 0.0, -cfg.legs.touchdown_speed]), vel_d)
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
    return _LegControl(tau, loaded, ddq_d.reshape(-1), liftoff, touched, air.astype(jnp.int32))


def _stance_wbc(cfg: LoopConfig, m, data, grf, ctl: _LegControl, wbc):
    """Stance-leg torques from the trunk controller (eq 59) for the trials with ``wbc`` (batch).

    Returns (τ (B, 12), failed (B,) bool): swing legs keep the swing controller's torques; a trial
    whose trunk QP failed keeps the Jacobian-transpose torques (`jaxsmpc.trunk.solve`'s fallback)
    and is flagged. Trials without ``wbc`` are returned unchanged (flag False).
    """
    out = tc.solve_batch(cfg.trunk, m, data, grf, ctl.stance, ctl.ddq_d, leg_wrench=cfg.leg_inertia)
    use = wbc[:, None] & jnp.repeat(ctl.stance, 3, axis=1)
    return jnp.where(use, out.tau, ctl.tau), wbc & out.fallback


def _physics(cfg: LoopConfig, m, carry: Carry, tau, ctl: _LegControl) -> tuple[Carry, jax.Array]:
    """The physics substeps of one leg-control step of one trial under torques ``tau`` (12,); the
    step's per-leg state (lift-off points, touchdown latch) comes from ``ctl``. Also returns (5,)
    bool: the trunk / each shin penetrated the terrain at the start of some substep
    (`sim.non_foot_contacts`; the capsules do not collide, so a touch is caught where it happens)."""

    def physics(state, _):
        dd, hit = state
        dd = sim.step(m, dd, tau)  # its derived poses are those at the substep's start
        return (dd, hit | sim.non_foot_contacts(m, dd)), None

    hit0 = jnp.zeros(len(hyq.NON_FOOT_GEOMS), bool)
    (d, hit), _ = jax.lax.scan(physics, (carry.data, hit0), None, length=cfg.physics_substeps)
    carry = carry._replace(data=d, t=carry.t + 1.0 / cfg.leg_rate, liftoff=ctl.liftoff, touched=ctl.touched, air=ctl.air)
    return carry, hit


class _Plan(NamedTuple):
    x0: jax.Array
    x_ref: jax.Array
    theta_ref: jax.Array
    contact: jax.Array
    feet: jax.Array
    target: jax.Array
    apex: jax.Array
    theta: jax.Array
    omega: jax.Array
    pos: jax.Array
    vel: jax.Array
    key: jax.Array
    plane: jax.Array


def _plan(cfg: LoopConfig, geom, static: _Static, m, terrain, carry: Carry, speed, start_phase):
    """State → gait → footholds → reference → MPC inputs, for one trial at an MPC tick."""
    g, p = cfg.gait, cfg.mpc
    n, ts = p.horizon, p.ts
    height_normal = functools.partial(scenes.terrain_height_normal, terrain)
    height = functools.partial(scenes.terrain_height, terrain)
    # the shin check's highest terrain within the shin's radius: one query on the grown boxes
    shin_top = functools.partial(scenes.terrain_height, scenes.dilate(terrain, cfg.footholds.shin_radius))
    obs = sim.observe(m, carry.data)
    key, k1, k2, k3, k4 = jax.random.split(carry.key, 5)
    dt = obs.com_pos.dtype
    theta = obs.theta + cfg.noise_theta * jax.random.normal(k1, (3,), dt)
    omega = obs.omega + cfg.noise_omega * jax.random.normal(k2, (3,), dt)
    pos = obs.com_pos + cfg.noise_pos * jax.random.normal(k3, (3,), dt)
    vel = obs.com_vel + cfg.noise_vel * jax.random.normal(k4, (3,), dt)
    yaw = theta[2]
    # footholds: velocity of the CoM as a point of the rigid trunk (the swing legs' momentum, up to
    # 0.3 m/s of the whole-body CoM velocity in a swing, left out; measurement noise kept)
    vel_fh = vel
    if cfg.foothold_rigid_velocity:
        vel_fh = obs.base_vel + jnp.cross(obs.omega, obs.com_pos - obs.base_pos) + (vel - obs.com_vel)
    x0 = jnp.concatenate([theta, pos, omega, vel])

    hold = gt.start_hold(g, start_phase) if cfg.start_hold else None
    _, stance, s, dt_td = gt.schedule(g, carry.t, start_phase, hold)  # dt_td: time to the next touchdown
    contact = gt.contact_sequence(g, carry.t, start_phase, n, ts, whole_interval=True, hold=hold)  # (N, 4)

    # footholds (eq 26-28) around the neutral points under the hips, horizontal frame
    if cfg.speed_ramp > 0.0:  # the commanded speed rises linearly from 0 over speed_ramp seconds
        speed = speed * jnp.clip(carry.t / cfg.speed_ramp, 0.0, 1.0)
    v_cmd = jnp.stack([speed, jnp.zeros_like(speed)])
    rz = _rot_z(yaw)
    neutral = pos[None, :2] + jnp.asarray(static.neutral) @ rz.T
    nominal = fh.nominal_footholds(neutral, vel_fh[:2], v_cmd, dt_td, g.stance_time, cfg.footholds.raibert_gain)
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
    x_ref, _ = rf.com_reference(pos, yaw, v_cmd, jnp.zeros_like(speed), plane_pts, cfg.com_height, n, ts,
                                lateral_anchor=lat, plane=plane)
    theta_ref = jnp.concatenate([theta[None], x_ref[:-1, 0:3]], axis=0)  # linearisation at steps 0..N-1
    if cfg.arms_on_anchor or not cfg.lateral_anchor:
        x_arm = x_ref
    else:
        x_arm, _ = rf.com_reference(pos, yaw, v_cmd, jnp.zeros_like(speed), plane_pts, cfg.com_height, n, ts,
                                    plane=plane)
    com_k = jnp.concatenate([pos[None], x_arm[:-1, 3:6]], axis=0)
    feet_rel = feet_world - com_k[:, None, :]

    p0 = jnp.where(stance[:, None], obs.feet, carry.liftoff)
    apex = _apex(cfg, height, p0, target.at[:, 2].add(hyq.FOOT_RADIUS))
    apex = jnp.where(keep, carry.apex, apex)
    return _Plan(x0, x_ref, theta_ref, contact, feet_rel, target, apex, obs.theta, obs.omega, obs.com_pos,
                 obs.com_vel, key, plane)


def _outcome(cfg: LoopConfig, terrain, goal_x, carry: Carry, nonfoot):
    """(finished, outcome) of one trial after a tick, from the ground-truth state."""
    d = carry.data
    finite = sim.is_finite(d)
    base = d.qpos[0:3]
    theta = sim.base_euler(d)
    h, _ = scenes.terrain_height_normal(terrain, base[:2])
    fell = (base[2] - h < cfg.fall_height) | (jnp.abs(theta[0]) > cfg.fall_angle) | (jnp.abs(theta[1]) > cfg.fall_angle)
    fell = fell | nonfoot
    goal = base[0] >= goal_x
    out = jnp.where(~finite, Outcome.NON_FINITE, jnp.where(fell, Outcome.FALL, jnp.where(goal, Outcome.GOAL, Outcome.TIMEOUT)))
    return (~finite) | fell | goal, out.astype(jnp.int32)


def _freeze(done, old, new):
    return jax.tree.map(lambda a, b: jnp.where(done.reshape(done.shape + (1,) * (a.ndim - done.ndim)), a, b), old, new)


def _sanitize(x):
    return jnp.where(jnp.isfinite(x), x, 0.0)


# --------------------------------------------------------------------------------------------
# the program


class Diagnostics(NamedTuple):
    """Extra per-tick signals for tests and tuning (B, T, ...), sampled at the start of each tick."""

    feet: jax.Array  # (B, T, 4, 3) foot sphere centres
    target: jax.Array  # (B, T, 4, 3) footholds planned at the tick (terrain surface)
    grf: jax.Array  # (B, T, 4, 3) GRFs applied over the tick
    stance: jax.Array  # (B, T, 4) bool scheduled stance at the tick
    foot_contact: jax.Array  # (B, T, 4) bool measured foot contact at the tick
    qpos: jax.Array  # (B, T, 19) MuJoCo qpos (for rendering)
    qvel: jax.Array  # (B, T, 18) MuJoCo qvel (with qpos, the state a tick's plan starts from)
    nonfoot: jax.Array  # (B, T, 5) bool trunk / LF, RF, LH, RH shin touched the terrain in the tick
    qpos_end: jax.Array  # (B, T, 19) MuJoCo qpos at the tick's end (where a fall is detected)
    foot_force_end: jax.Array  # (B, T, 4, 3) world contact force on each foot in the tick's last physics step
    # at every leg-control step (L = leg steps per tick), sampled after its physics substeps:
    leg_feet: jax.Array  # (B, T, L, 4, 3) foot sphere centres
    leg_force: jax.Array  # (B, T, L, 4, 3) world contact force on each foot (last physics substep)
    leg_loaded: jax.Array  # (B, T, L, 4) bool stance torques applied in the step
    leg_tau: jax.Array  # (B, T, L, 12) joint torques applied in the step


class MPCRecord(NamedTuple):
    """The inputs of every tick's batched MPC solve, as the loop passed them (B, T, ...): replaying
    ``mpc.solve_batch(cfg.mpc, settings, x0[:, k], ..., warm[k])`` redoes tick k's QPs exactly
    (`jaxsmpc bench closed-loop` times the loop's MPC share this way)."""

    x0: jax.Array  # (B, T, 12)
    x_ref: jax.Array  # (B, T, N, 12)
    theta_ref: jax.Array  # (B, T, N, 3)
    contact: jax.Array  # (B, T, N, 4)
    feet: jax.Array  # (B, T, N, 4, 3)
    warm: mpc.WarmStart  # fields (B, T, ...)


@functools.lru_cache(maxsize=8)
def _program(cfg: LoopConfig, diagnostics: bool = False, record_mpc: bool = False):
    """(jitted run function, mj model, mjx model, terrain) for one config.

    The run function returns the `TickLog`; with ``diagnostics``, ``(log, Diagnostics)``; with
    ``record_mpc`` (benchmarks), ``(log, MPCRecord)`` (not combinable with ``diagnostics``)."""
    if diagnostics and record_mpc:
        raise ValueError("_program: diagnostics and record_mpc are exclusive")
    mj_model, m = sim.load(cfg.course, cfg.sim)
    terrain = scenes.terrain(cfg.course)
    geom = _geometry()
    static = _standing_static(geom, mj_model)
    goal_x = scenes.course(cfg.course).goal_x

    def tick(carry: Carry, trial: Trial):
        plan = jax.vmap(lambda c, sp, ph: _plan(cfg, geom, static, m, terrain, c, sp, ph))(
            carry, trial.speed, trial.start_phase)
        out = mpc.solve_batch(cfg.mpc, trial.settings, plan.x0, plan.x_ref, plan.theta_ref, plan.contact,
                              plan.feet, carry.warm)
        # A QP that missed its iteration budget (MAX_ITER) applies the step of the latest converged
        # plan that falls on this tick, as a real-time MPC does; its iterate still warm-starts the
        # next tick. Failed QPs (infeasible, non-finite) keep the MPC's weight split.
        solved = out.status == qp.Status.SOLVED
        late = out.status == qp.Status.MAX_ITER
        shifted = jnp.concatenate([carry.plan[:, 1:], carry.plan[:, -1:]], axis=1)
        held = jnp.where(plan.contact[:, 0, :, None], shifted[:, 0], 0.0)
        grf = jnp.where(late[:, None, None], held, out.grf)
        grf = jnp.where(jnp.isfinite(grf), grf, 0.0)
        u_plan = out.u_plan.reshape(shifted.shape)
        keep = solved & jnp.all(jnp.isfinite(u_plan), axis=(1, 2, 3))
        new_plan = jnp.where(keep[:, None, None, None], u_plan, shifted)
        warm = jax.tree.map(_sanitize, out.warm_start)
        c = carry._replace(target=plan.target, plane=plan.plane, apex=plan.apex, grf=grf, plan=new_plan, warm=warm, key=plan.key)

        def leg(state, _):
            cc, n_fail, hit = state
            ctl = jax.vmap(lambda x, ph: _leg_control(cfg, geom, m, x, ph))(cc, trial.start_phase)
            tau, failed = ctl.tau, jnp.zeros_like(trial.wbc)
            if cfg.trunk_controller:  # the QP runs only in leg steps where some trial uses it
                tau, failed = jax.lax.cond(jnp.any(trial.wbc), lambda: _stance_wbc(cfg, m, cc.data, cc.grf, ctl, trial.wbc),
                                           lambda: (tau, failed))  # fmt: skip
            cc, touched = linalg.chunked_vmap(lambda x, t, k: _physics(cfg, m, x, t, k), cc, tau, ctl)
            trace = None
            if diagnostics:
                trace = dict(feet=jax.vmap(lambda dd: sim.observe(m, dd).feet)(cc.data),
                             force=jax.vmap(lambda dd: sim.foot_forces(m, dd))(cc.data), loaded=ctl.stance, tau=tau)
            return (cc, n_fail + failed.astype(jnp.int32), hit | touched), trace

        start = (c, jnp.zeros(trial.wbc.shape, jnp.int32), jnp.zeros((*trial.wbc.shape, len(hyq.NON_FOOT_GEOMS)), bool))
        (c, tc_fail, nonfoot_geoms), trace = jax.lax.scan(leg, start, None, length=cfg.leg_steps)
        # a trunk/shin touch at any substep of the tick, or at its end pose (the tick's start pose
        # was the previous tick's end, and a trial's first pose is checked by its first substep)
        nonfoot_geoms = nonfoot_geoms | jax.vmap(lambda dd: sim.non_foot_contacts(m, sim.refresh(m, dd)))(c.data)
        nonfoot = jnp.any(nonfoot_geoms, axis=1)
        fin, oc = jax.vmap(lambda cc, nf: _outcome(cfg, terrain, goal_x, cc, nf))(c, nonfoot)
        c = c._replace(omega_pred=out.omega_pred, ref_pred=plan.x_ref[:, 0])
        newly = fin & ~carry.done
        c = c._replace(done=carry.done | fin, outcome=jnp.where(newly, oc, carry.outcome),
                       outcome_time=jnp.where(newly, c.t, carry.outcome_time))
        c = _freeze(carry.done, carry, c)

        feet_app = plan.feet[:, 0]
        contact0 = plan.contact[:, 0]
        ldot = jnp.sum(jnp.cross(jnp.where(contact0[..., None], feet_app, 0.0), grf), axis=1)
        row = dict(
            valid=~carry.done, omega=plan.omega, omega_pred=carry.omega_pred, omega_ref=jnp.zeros_like(plan.omega),
            theta=plan.theta, theta_ref=carry.ref_pred[:, 0:3], pos=plan.pos, pos_ref=carry.ref_pred[:, 3:6],
            vel=plan.vel, vel_ref=carry.ref_pred[:, 9:12], ldot=ldot, cost=out.cost, qp_status=out.status,
            qp_iters=out.iterations, qp_path=out.path, tc_fallback=tc_fail,
        )
        if diagnostics:
            obs = jax.vmap(lambda dd: sim.observe(m, dd))(carry.data)
            row.update(diag_feet=obs.feet, diag_target=plan.target, diag_grf=grf,
                       diag_stance=jax.vmap(lambda t, ph: gt.schedule(
                           cfg.gait, t, ph, gt.start_hold(cfg.gait, ph) if cfg.start_hold else None)[1])(
                           carry.t, trial.start_phase),
                       diag_foot_contact=obs.foot_contact, diag_qpos=carry.data.qpos, diag_qvel=carry.data.qvel,
                       diag_nonfoot=nonfoot_geoms, diag_qpos_end=c.data.qpos,
                       diag_foot_force_end=jax.vmap(lambda dd: sim.foot_forces(m, dd))(c.data),
                       **{f"diag_leg_{k}": jnp.swapaxes(v, 0, 1) for k, v in trace.items()})
        if record_mpc:
            row.update(rec_x0=plan.x0, rec_x_ref=plan.x_ref, rec_theta_ref=plan.theta_ref, rec_contact=plan.contact,
                       rec_feet=plan.feet, rec_warm_x=carry.warm.x, rec_warm_y=carry.warm.y, rec_warm_z=carry.warm.z,
                       rec_warm_rho=carry.warm.rho)
        return c, row

    def run(trial: Trial, data0: mjx.Data):
        b, dt = trial.speed.shape[0], data0.qpos.dtype
        carry = _init_carry(cfg, m, trial, data0)
        final, rows = _scan_ticks(tick, carry, trial, cfg.ticks)
        rows = {k: jnp.swapaxes(v, 0, 1) for k, v in rows.items()}
        diag = {k[5:]: rows.pop(k) for k in list(rows) if k.startswith("diag_")}
        rec = {k[4:]: rows.pop(k) for k in list(rows) if k.startswith("rec_")}
        end_x = jnp.where(final.done, rows["pos"][jnp.arange(b), _last_valid(rows["valid"]), 0],
                          jax.vmap(lambda dd: sim.observe(m, dd).com_pos[0])(final.data))
        log = TickLog(
            **rows,
            omega_lo=jnp.asarray(trial.settings.omega_lo, dt),
            omega_hi=jnp.asarray(trial.settings.omega_hi, dt),
            outcome=final.outcome,
            outcome_time=final.outcome_time,
            distance=end_x - final.x_start,
        )
        if record_mpc:
            warm = mpc.WarmStart(rec.pop("warm_x"), rec.pop("warm_y"), rec.pop("warm_z"), rec.pop("warm_rho"))
            return log, MPCRecord(warm=warm, **rec)
        return (log, Diagnostics(**diag)) if diagnostics else log

    return jax.jit(run), mj_model, m, terrain


def _init_carry(cfg: LoopConfig, m, trial: Trial, data0: mjx.Data) -> Carry:
    """The loop's state at the start command, batched (B = the trials of ``trial``)."""
    b = trial.speed.shape[0]
    dt = data0.qpos.dtype
    obs = jax.vmap(lambda dd: sim.observe(m, dd))(data0)
    return Carry(
        data=data0,
        t=jnp.zeros(b, dt),
        liftoff=obs.feet,
        touched=jnp.ones((b, 4), bool),
        air=jnp.zeros((b, 4), jnp.int32),
        target=obs.feet.at[..., 2].add(-hyq.FOOT_RADIUS),
        plane=jax.vmap(lambda f: jnp.broadcast_to(rf.fit_plane(f), (cfg.mpc.horizon, 3)))(
            obs.feet.at[..., 2].add(-hyq.FOOT_RADIUS)),
        apex=obs.feet[..., 2] + cfg.step_height,
        grf=jnp.zeros((b, 4, 3), dt),
        plan=jnp.zeros((b, cfg.mpc.horizon, 4, 3), dt).at[..., 2].set(cfg.mpc.mass * abs(cfg.mpc.gravity) / 4),
        warm=mpc.cold_start(cfg.mpc, (b,), dt),
        omega_pred=jnp.full((b, 3), jnp.nan, dt),
        ref_pred=jnp.full((b, 12), jnp.nan, dt),
        done=jnp.zeros(b, bool),
        outcome=jnp.full(b, int(Outcome.TIMEOUT), jnp.int32),
        outcome_time=jnp.full(b, cfg.ticks * cfg.mpc.ts, dt),
        x_start=obs.com_pos[:, 0],
        y_start=obs.com_pos[:, 1],
        key=trial.key,
    )


def _scan_ticks(tick, carry, trial, ticks):
    """Scan ``tick`` over the ticks; once every trial of the batch has ended, the remaining ticks
    skip the controller and the physics (a batch-level `lax.cond`) and log invalid rows."""
    _, row_shape = jax.eval_shape(tick, carry, trial)

    def skip(c):
        row = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), row_shape)
        row["valid"] = jnp.zeros_like(row["valid"])
        row["omega_pred"] = jnp.full_like(row["omega_pred"], jnp.nan)
        return c, row

    def body(c, _):
        return jax.lax.cond(jnp.all(c.done), skip, lambda cc: tick(cc, trial), c)

    return jax.lax.scan(body, carry, None, length=ticks)


def _last_valid(valid):
    t = valid.shape[1]
    return jnp.maximum(t - 1 - jnp.argmax(valid[:, ::-1], axis=1), 0)


# --------------------------------------------------------------------------------------------
# public entry point


def trial_inputs(config: LoopConfig, settings: Mapping[str, Any]) -> tuple[Trial, jax.Array]:
    """Validate the per-trial columns (`jaxsmpc.logs.TRIAL_SETTINGS`) and build the loop inputs.

    Returns (Trial, reset keys (B, 2)). Raises ValueError naming the column on bad input.
    """
    if "preset" not in settings:
        raise ValueError("settings: the 'preset' column is required (it sets the batch size)")
    unknown = set(settings) - set(TRIAL_SETTINGS)
    if unknown:
        raise ValueError(f"settings: unknown column(s) {sorted(unknown)}; known: {sorted(TRIAL_SETTINGS)}")
    b = len(np.asarray(settings["preset"], dtype=object).ravel())

    def col(name, dtype=np.float64):
        a = np.asarray(settings[name]) if name in settings else np.full(b, TRIAL_SETTINGS[name][0])
        if a.shape != (b,):
            raise ValueError(f"{name}: expected shape ({b},), got {a.shape}")
        return a.astype(dtype) if dtype is not None else a

    course = col("course", None)
    if np.any(course != config.course):
        raise ValueError(f"course: every trial of a batch must use the config's course {config.course!r}, "
                         f"got {sorted(set(map(str, course)))}")  # fmt: skip
    speed = col("speed")
    if np.any(~np.isfinite(speed) | (speed < 0.0) | (speed > 0.5)):
        raise ValueError(f"speed = {speed.tolist()} is out of range: must be in [0, 0.5] m/s")
    phase = col("start_phase")
    if np.any(~np.isfinite(phase) | (phase < 0.0) | (phase >= 1.0)):
        raise ValueError(f"start_phase = {phase.tolist()} is out of range: must be in [0, 1)")
    seed = col("seed", None)
    if not np.issubdtype(np.asarray(seed).dtype, np.integer) or np.any(seed < 0):
        raise ValueError(f"seed = {np.asarray(seed).tolist()} is out of range: must be integers >= 0")
    wbc = tc.stance_mapping_code(col("stance_mapping", None))
    if wbc.any() and not config.trunk_controller:
        raise ValueError("stance_mapping: 'wbc' needs a LoopConfig with trunk_controller=True "
                         "(run_batch turns it on by itself)")  # fmt: skip
    mpc_cols = {k: v for k, v in settings.items()
                if k not in ("speed", "start_phase", "seed", "course", "stance_mapping")}  # fmt: skip
    ctrl = mpc.settings_from_columns(mpc_cols, horizon=config.mpc.horizon)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seed, jnp.uint32))
    noise_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
    trial = Trial(jax.tree.map(jnp.asarray, ctrl), jnp.asarray(speed), jnp.asarray(phase), noise_keys, jnp.asarray(wbc))
    return trial, keys


def config_for(config: LoopConfig, settings: Mapping[str, Any]) -> LoopConfig:
    """``config`` with the trunk controller compiled in when some trial's stance_mapping is 'wbc'."""
    if "stance_mapping" in settings and not config.trunk_controller:
        if tc.stance_mapping_code(settings["stance_mapping"]).any():
            return dataclasses.replace(config, trunk_controller=True)
    return config


def run_batch(config: LoopConfig, settings: Mapping[str, Any], diagnostics: bool = False, start_xy=None):
    """Run a batch of closed-loop trials on ``config.course``; one row of ``settings`` per trial.

    settings: columns named as in `jaxsmpc.logs.TRIAL_SETTINGS` (each with a leading batch axis B;
    missing ones take their defaults; 'preset' is required). ``start_xy`` (optional (B, 2)): the
    trunk's start position per trial [m] (default: the course start, the origin). Returns a
    `TickLog` of shape (B, T) with T = ``config.ticks``; with ``diagnostics=True``,
    ``(TickLog, Diagnostics)``. Compiles once per config (and batch size).
    """
    config = config_for(config, settings)
    trial, keys = trial_inputs(config, settings)
    b = keys.shape[0]
    xy = np.zeros((b, 2)) if start_xy is None else np.asarray(start_xy, float)
    if xy.shape != (b, 2) or not np.all(np.isfinite(xy)) or np.any(np.abs(xy) > 50.0):
        raise ValueError(f"start_xy: expected finite (B, 2) = ({b}, 2) positions within ±50 m, got {xy.tolist()}")
    run, _, m, terrain = _program(config, bool(diagnostics))
    rows = [np.nonzero(np.all(xy == u, axis=1))[0] for u in np.unique(xy, axis=0)]
    parts = [sim.reset(m, keys[r], terrain=terrain, xy=xy[r[0]]) for r in rows]
    if len(parts) == 1:
        data0 = parts[0]
    else:
        order = np.argsort(np.concatenate(rows))
        data0 = jax.tree.map(lambda *a: jnp.concatenate(a)[order], *parts)
    return run(trial, data0)


# --------------------------------------------------------------------------------------------
# `jaxsmpc course`: goal rates per controller preset on a course


def course_settings(presets, trials: int, course: str, speed: float = 0.15) -> dict[str, np.ndarray]:
    """Columns for ``trials`` trials of each preset, differing by start phase (k / trials) and seed."""
    presets = list(presets)
    phase = np.arange(trials) / trials
    return {
        "preset": np.repeat(np.array(presets), trials),
        "start_phase": np.tile(phase, len(presets)),
        "seed": np.tile(np.arange(trials), len(presets)),
        "speed": np.full(len(presets) * trials, speed),
        "course": np.full(len(presets) * trials, course),
    }


def goal_table(log: TickLog, presets, trials: int) -> list[dict[str, Any]]:
    """Per preset: counts of each outcome, mean time to the goal, mean distance."""
    out = np.asarray(log.outcome).reshape(len(presets), trials)
    tt = np.asarray(log.outcome_time).reshape(len(presets), trials)
    dist = np.asarray(log.distance).reshape(len(presets), trials)
    rows = []
    for i, name in enumerate(presets):
        goal = out[i] == Outcome.GOAL
        rows.append(dict(
            preset=name, trials=trials, goal=int(goal.sum()), fall=int((out[i] == Outcome.FALL).sum()),
            timeout=int((out[i] == Outcome.TIMEOUT).sum()), non_finite=int((out[i] == Outcome.NON_FINITE).sum()),
            goal_time=float(tt[i][goal].mean()) if goal.any() else float("nan"),
            distance=float(dist[i].mean()),
            fall_times=[round(float(x), 2) for x in tt[i][out[i] == Outcome.FALL]],
        ))  # fmt: skip
    return rows


def add_arguments(parser) -> None:
    parser.add_argument("--course", default="pallets", choices=sim.SCENES, help="scene (default pallets)")
    parser.add_argument("--trials", type=int, default=10, help="trials per preset (start phases k/trials)")
    parser.add_argument("--presets", default=",".join(mpc.PRESETS),
                        help="comma-separated controller presets (default: all six)")
    parser.add_argument("--duration", type=float, default=45.0, help="time limit per trial [s]")
    parser.add_argument("--speed", type=float, default=0.15, help="forward speed command [m/s]")


def main(args) -> int:
    import time

    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    for p in presets:
        if p not in mpc.PRESETS:
            raise SystemExit(f"--presets: unknown preset {p!r}; allowed: {', '.join(mpc.PRESETS)}")
    if not 1 <= args.trials <= 10000:
        raise SystemExit(f"--trials = {args.trials}: must be in 1..10000")
    cfg = LoopConfig(course=args.course, duration=args.duration)
    cols = course_settings(presets, args.trials, args.course, args.speed)
    t0 = time.perf_counter()
    log = run_batch(cfg, cols)
    jax.block_until_ready(log)
    wall = time.perf_counter() - t0
    print(f"course {args.course}: {len(presets)} presets x {args.trials} trials, {args.duration:g} s limit, "
          f"speed {args.speed:g} m/s; {wall:.1f} s wall (compile included) on {jax.default_backend()}")  # fmt: skip
    print(f"{'preset':8s} {'goal':>6s} {'fall':>5s} {'timeout':>8s} {'nan':>4s} {'t_goal[s]':>10s} {'dist[m]':>8s}  fall times")
    for r in goal_table(log, presets, args.trials):
        print(f"{r['preset']:8s} {r['goal']:>3d}/{r['trials']:<2d} {r['fall']:>5d} {r['timeout']:>8d} {r['non_finite']:>4d} "
              f"{r['goal_time']:>10.2f} {r['distance']:>8.2f}  {r['fall_times']}")  # fmt: skip
    return 0
