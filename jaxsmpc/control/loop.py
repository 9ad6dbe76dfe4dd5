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

The outer `lax.scan` runs over ticks and returns a `jaxsmpc.control.logs.TickLog`. Trials are batched
with `vmap` inside the tick, so everything has static shapes and one compiled program serves a
batch that mixes controller presets, noise settings, start phases and seeds.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from jaxsmpc import linalg, mpc, qp
from jaxsmpc.control import com_reference as rf
from jaxsmpc.control import gait as gt
from jaxsmpc.control import legs as lg
from jaxsmpc.control import trunk as tc
from jaxsmpc.control import uncertainty as unc
from jaxsmpc.control.config import LoopConfig
from jaxsmpc.control.logs import Outcome, RowLog, TickLog
from jaxsmpc.control.tick import (
    Carry,
    Trial,
    leg_control,
    physics_step,
    standing_static,
    stance_wbc,
    trial_outcome,
)
from jaxsmpc.control.plan import make_plan
from jaxsmpc.control.segments import ProgressLine, rollout, run_in_segments, segment_program  # noqa: F401
from jaxsmpc.physics import sim, world
from sims import scenes
from sims.hyq import constants as hyq


# The tick's parts as named scopes of its ops (a compiled op's metadata carries them): the plan,
# the MPC solve, the leg controller, the trunk controller's QP, the MJX substeps, the trunk/shin
# check of each substep, the tick's outcome checks and its log row. `jaxsmpc bench trace` sorts a
# profiler trace's device time by them.
TICK_SCOPES = tuple(f"tick_{p}" for p in ("plan", "mpc", "legs", "trunk", "physics", "check", "outcome", "log"))


class Program(NamedTuple):
    """The compiled closed loop of one config: ``run(trial, data0)`` → `TickLog` (or with extras),
    the MuJoCo and MJX models it simulates, the course's terrain data and the per-tick function
    ``tick(carry, trial)`` → (carry, row) that ``run`` scans (`rollout`).

    The same loop in host-driven pieces (`run_in_segments`: progress lines between them, and no
    host callback inside a compiled program, so that each piece can be cached and saved):
    ``start(trial, data0)`` → carry, ``segment(carry, trial, k0)`` → (carry, rows) for the
    ``cfg.progress_every`` ticks from tick k0 (ticks-first rows), ``finish(trial, final, rows)`` →
    `TickLog`."""

    run: Callable
    mj_model: mujoco.MjModel
    model: mjx.Model
    terrain: scenes.Terrain
    tick: Callable
    start: Callable | None = None
    segment: Callable | None = None
    finish: Callable | None = None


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
    leg_grf: jax.Array  # (B, T, L, 4, 3) the MPC GRFs the step's stance torques were made from (latency)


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


class TickRow(NamedTuple):
    """One tick's log row of the batch (leading axis B; `lax.scan` stacks the ticks in front):
    `TickLog`'s per-tick fields (``log``), with ``diagnostics`` the tick's `Diagnostics` and with
    ``record_mpc`` its `MPCRecord` (None otherwise)."""

    log: RowLog
    diag: Diagnostics | None = None
    rec: MPCRecord | None = None


class _Loop(NamedTuple):
    """The static parts of one config's closed loop, shared by the pieces of its tick."""

    cfg: LoopConfig
    geom: lg.LegGeometry
    static: object
    m: mjx.Model
    terrain: scenes.Terrain
    goal_x: float
    diagnostics: bool
    record_mpc: bool


def _plan(lp: _Loop, carry: Carry, trial: Trial):
    """The tick's plan of every trial (`make_plan`): measured state, contact sequence, footholds,
    CoM reference and the MPC's inputs."""
    cfg, geom, static, m, terrain = lp.cfg, lp.geom, lp.static, lp.m, lp.terrain
    # a batch of worlds (`jaxsmpc.physics.world`): each trial's terrain, goal and simulated model
    # (its model fields under the vmap); without one, every trial walks the config's course
    w, pl = trial.world, trial.plant
    tau = None if pl is None else pl.noise_tau
    if w is None:
        nzs = None if pl is None else pl.noise
        plan = jax.vmap(
            lambda c, sp, ph, nz, ta: make_plan(cfg, geom, static, m, terrain, c, sp, ph, noise=nz, noise_tau=ta)
        )(carry, trial.speed, trial.start_phase, nzs, tau)
    else:  # where some trial's controller knows its payload (ctl_fields), each measures with its own model
        plan = jax.vmap(
            lambda c, sp, ph, t, nz, f, ta: make_plan(
                cfg, geom, static, world.model_of(m, f) if f else m, t, c, sp, ph, noise=nz, noise_tau=ta
            )
        )(carry, trial.speed, trial.start_phase, w.terrain, w.noise, w.ctl_fields or {}, tau)
    return plan


def _mpc(lp: _Loop, carry: Carry, trial: Trial, plan):
    """The batched MPC solve and the GRFs it gives the tick: (carry with plan and warm start, the
    solve's output, GRFs (B, 4, 3))."""
    cfg, w = lp.cfg, trial.world
    out = mpc.solve_batch(
        cfg.mpc,
        trial.settings,
        plan.x0,
        plan.x_ref,
        plan.theta_ref,
        plan.contact,
        plan.feet,
        carry.warm,
        model=None if w is None else w.mpc_model,
    )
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
    warm = jax.tree.map(_finite_or_zero, out.warm_start)
    c = carry._replace(
        target=plan.target,
        plane=plan.plane,
        ref_base=plan.ref_base,
        ref_t=plan.ref_t,
        apex=plan.apex,
        swing_delay=plan.swing_delay,
        vel_fh=plan.vel_fh,
        grf=grf,
        plan=new_plan,
        warm=warm,
        key=plan.key,
    )
    return c, out, grf


def _leg_steps(lp: _Loop, carry: Carry, c: Carry, trial: Trial, plan, grf):
    """The tick's 250 Hz leg-control steps with their physics substeps (and the plant's latency and
    pushes): (carry, trunk-QP fallbacks (B,), trunk / shin touched (B, 5), the ground forces'
    moment summed over the steps (B, 3), the steps' diagnostics or None)."""
    cfg, geom, m, diagnostics = lp.cfg, lp.geom, lp.m, lp.diagnostics
    w, pl = trial.world, trial.plant
    n_late = None
    if pl is not None:  # the plant's uncertainty (`jaxsmpc.control.uncertainty`)
        first = carry.t < 0.5 * cfg.mpc.ts
        push = jax.vmap(lambda k, ps, p, t: unc.next_push(jax.random.fold_in(k, 0x5055), ps, p, t, cfg.mpc.ts))(
            carry.key, carry.push, pl, carry.t
        )
        c = c._replace(est_err=plan.est_err, push=push)
        n_late = unc.latency_steps(pl.latency, cfg.leg_rate, first)

    def leg(state, j):
        cc, n_fail, hit, moment = state
        if n_late is not None:  # the leg steps before the latency has passed apply the previous GRFs
            cc = cc._replace(grf=jnp.where((j < n_late)[:, None, None], carry.grf, grf))
        with jax.named_scope("tick_legs"):
            ctl = jax.vmap(lambda x, ph: leg_control(cfg, geom, m, x, ph))(cc, trial.start_phase)
        tau, failed = ctl.tau, jnp.zeros_like(trial.wbc)
        if cfg.trunk_controller:  # the QP runs only in leg steps where some trial uses it
            warm = (cc.trunk_u, cc.trunk_y)
            with jax.named_scope("tick_trunk"):
                tau, failed, warm = jax.lax.cond(
                    jnp.any(trial.wbc),
                    lambda: stance_wbc(cfg, m, cc.data, cc.grf, ctl, trial.wbc, warm),
                    lambda: (tau, failed, warm),
                )
            cc = cc._replace(trunk_u=warm[0], trunk_y=warm[1])
        pushed = pl is not None
        with jax.named_scope("tick_physics"):
            if w is None:
                cc, touched = linalg.chunked_vmap(lambda x, t, k: physics_step(cfg, m, x, t, k, pushed), cc, tau, ctl)
            else:
                cc, touched = linalg.chunked_vmap(
                    lambda x, t, k, f: physics_step(cfg, world.model_of(m, f), x, t, k, pushed), cc, tau, ctl, w.fields
                )
        trace = None
        if diagnostics:
            trace = dict(
                feet=jax.vmap(lambda dd: sim.observe(m, dd).feet)(cc.data),
                force=jax.vmap(lambda dd: sim.foot_forces(m, dd))(cc.data),
                loaded=ctl.stance,
                tau=tau,
                grf=cc.grf,
            )
        # the ground forces' moment about the CoM at the step's end, for the tick's measured L̇
        with jax.named_scope("tick_log"):
            moment = moment + jax.vmap(lambda dd: sim.foot_moment(m, dd, sim.com_position(m, dd)))(cc.data)
        return (cc, n_fail + failed.astype(jnp.int32), hit | touched, moment), trace

    start = (
        c,
        jnp.zeros(trial.wbc.shape, jnp.int32),
        jnp.zeros((*trial.wbc.shape, len(hyq.NON_FOOT_GEOMS)), bool),
        jnp.zeros((*trial.wbc.shape, 3), c.data.qpos.dtype),
    )
    steps = None if pl is None else jnp.arange(cfg.leg_steps)
    (c, tc_fail, nonfoot_geoms, moment), trace = jax.lax.scan(leg, start, steps, length=cfg.leg_steps)
    return c, tc_fail, nonfoot_geoms, moment, trace


def _end_of_tick(lp: _Loop, carry: Carry, c: Carry, trial: Trial, plan, out, grf, nonfoot_geoms):
    """Outcomes at the tick's end (goal, fall, non-finite); a finished trial is frozen."""
    cfg, m, terrain, goal_x = lp.cfg, lp.m, lp.terrain, lp.goal_x
    w, pl = trial.world, trial.plant
    if pl is not None:
        c = c._replace(grf=grf)
    # a trunk/shin touch at any substep of the tick, or at its end pose (the tick's start pose
    # was the previous tick's end, and a trial's first pose is checked by its first substep)
    if w is None:
        nonfoot_geoms = nonfoot_geoms | jax.vmap(lambda dd: sim.non_foot_contacts(m, sim.refresh(m, dd)))(c.data)
        fin, oc = jax.vmap(lambda cc, nf: trial_outcome(cfg, terrain, goal_x, cc, nf))(c, nonfoot_geoms)
    else:

        def touch(dd, f):
            mw = world.model_of(m, f)
            return sim.non_foot_contacts(mw, sim.refresh(mw, dd))

        nonfoot_geoms = nonfoot_geoms | jax.vmap(touch)(c.data, w.fields)
        fin, oc = jax.vmap(lambda cc, nf, t, g: trial_outcome(cfg, t, g, cc, nf))(c, nonfoot_geoms, w.terrain, w.goal_x)
    c = c._replace(omega_pred=out.omega_pred, ref_pred=plan.x_ref[:, 0])
    newly = fin & ~carry.done
    c = c._replace(
        done=carry.done | fin,
        outcome=jnp.where(newly, oc, carry.outcome),
        outcome_time=jnp.where(newly, c.t, carry.outcome_time),
    )
    c = linalg.tree_where(carry.done, carry, c)
    return c, nonfoot_geoms


def _row(lp: _Loop, carry: Carry, c: Carry, trial: Trial, plan, out, grf, tc_fail, nonfoot_geoms, moment, trace):
    """The tick's log row (`TickRow`): `TickLog`'s per-tick fields, and the `Diagnostics` and
    `MPCRecord` fields where asked."""
    cfg, m, diagnostics, record_mpc = lp.cfg, lp.m, lp.diagnostics, lp.record_mpc
    feet_app = plan.feet[:, 0]
    contact0 = plan.contact[:, 0]
    ldot = jnp.sum(jnp.cross(jnp.where(contact0[..., None], feet_app, 0.0), grf), axis=1)
    log = RowLog(
        valid=~carry.done,
        omega=plan.omega,
        omega_pred=carry.omega_pred,
        omega_ref=jnp.zeros_like(plan.omega),
        theta=plan.theta,
        theta_ref=carry.ref_pred[:, 0:3],
        pos=plan.pos,
        pos_ref=carry.ref_pred[:, 3:6],
        vel=plan.vel,
        vel_ref=carry.ref_pred[:, 9:12],
        ldot=ldot,
        cost=out.cost,
        qp_status=out.status,
        qp_iters=out.iterations,
        qp_path=out.path,
        tc_fallback=tc_fail,
        shin_contact=nonfoot_geoms[:, 1:],
        ref_now=plan.ref_now,
        omega_meas=plan.omega_meas,
        ldot_meas=moment / cfg.leg_steps,
    )
    diag = rec = None
    if diagnostics:
        obs = jax.vmap(lambda dd: sim.observe(m, dd))(carry.data)
        leg = {k: jnp.swapaxes(v, 0, 1) for k, v in trace.items()}  # (B, L, ...)
        diag = Diagnostics(
            feet=obs.feet,
            target=plan.target,
            grf=grf,
            stance=jax.vmap(
                lambda t, ph: gt.schedule(cfg.gait, t, ph, gt.start_hold(cfg.gait, ph) if cfg.start_hold else None)[1]
            )(carry.t, trial.start_phase),
            foot_contact=obs.foot_contact,
            qpos=carry.data.qpos,
            qvel=carry.data.qvel,
            nonfoot=nonfoot_geoms,
            qpos_end=c.data.qpos,
            foot_force_end=jax.vmap(lambda dd: sim.foot_forces(m, dd))(c.data),
            leg_feet=leg["feet"],
            leg_force=leg["force"],
            leg_loaded=leg["loaded"],
            leg_tau=leg["tau"],
            leg_grf=leg["grf"],
        )
    if record_mpc:
        rec = MPCRecord(
            x0=plan.x0,
            x_ref=plan.x_ref,
            theta_ref=plan.theta_ref,
            contact=plan.contact,
            feet=plan.feet,
            warm=carry.warm,
        )
    return TickRow(log, diag, rec)


@functools.lru_cache(maxsize=8)
def program(cfg: LoopConfig, diagnostics: bool = False, record_mpc: bool = False):
    """The closed loop of one config as a `Program` (cached: one trace and compile per config).

    ``run`` returns the `TickLog`; with ``diagnostics``, ``(log, Diagnostics)``; with
    ``record_mpc`` (benchmarks), ``(log, MPCRecord)`` (not combinable with ``diagnostics``)."""
    if diagnostics and record_mpc:
        raise ValueError("program: diagnostics and record_mpc are exclusive")
    course = scenes.load_spec(cfg.course).nominal()  # with ranges: the model's boxes at their midpoints
    mj_model, m = sim.load(course, cfg.sim)
    terrain = scenes.terrain(course)
    geom = lg.LegGeometry()
    static = standing_static(geom, mj_model)
    goal_x = course.goal_x

    lp = _Loop(cfg, geom, static, m, terrain, goal_x, diagnostics, record_mpc)

    def tick(carry: Carry, trial: Trial):
        # named scopes (`TICK_SCOPES`) label each part's ops in the compiled program (`bench trace`)
        with jax.named_scope("tick_plan"):
            plan = _plan(lp, carry, trial)
        with jax.named_scope("tick_mpc"):
            c, out, grf = _mpc(lp, carry, trial, plan)
        c, tc_fail, nonfoot_geoms, moment, trace = _leg_steps(lp, carry, c, trial, plan, grf)
        with jax.named_scope("tick_outcome"):
            c, nonfoot_geoms = _end_of_tick(lp, carry, c, trial, plan, out, grf, nonfoot_geoms)
        with jax.named_scope("tick_log"):
            row = _row(lp, carry, c, trial, plan, out, grf, tc_fail, nonfoot_geoms, moment, trace)
        return c, row

    def start(trial: Trial, data0: mjx.Data) -> Carry:
        return initial_carry(cfg, m, trial, data0)

    def finish(trial: Trial, final: Carry, rows: TickRow):
        b, dt = trial.speed.shape[0], final.data.qpos.dtype
        rows = jax.tree.map(lambda v: jnp.swapaxes(v, 0, 1), rows)  # (T, B, ...) -> (B, T, ...)
        end_x = jnp.where(
            final.done,
            rows.log.pos[jnp.arange(b), _last_valid(rows.log.valid), 0],
            jax.vmap(lambda dd: sim.observe(m, dd).com_pos[0])(final.data),
        )
        log = TickLog(
            **rows.log._asdict(),
            omega_lo=jnp.asarray(trial.settings.omega_lo, dt),
            omega_hi=jnp.asarray(trial.settings.omega_hi, dt),
            outcome=final.outcome,
            outcome_time=final.outcome_time,
            distance=end_x - final.x_start,
        )
        if record_mpc:
            return log, rows.rec
        return (log, rows.diag) if diagnostics else log

    def run(trial: Trial, data0: mjx.Data):
        final, rows = rollout(tick, start(trial, data0), trial, cfg.ticks)
        return finish(trial, final, rows)

    every = cfg.progress_every if cfg.progress_every > 0 else cfg.ticks
    return Program(
        jax.jit(run),
        mj_model,
        m,
        terrain,
        tick,
        jax.jit(start),
        segment_program(tick, cfg.ticks, every),
        jax.jit(finish),
    )


def initial_carry(cfg: LoopConfig, m, trial: Trial, data0: mjx.Data) -> Carry:
    """The loop's state at the start command, batched (B = the trials of ``trial``)."""
    b = trial.speed.shape[0]
    dt = data0.qpos.dtype
    obs = jax.vmap(lambda dd: sim.observe(m, dd))(data0)
    trunk_u, trunk_y = tc.cold_start((b,), dt)
    return Carry(
        data=data0,
        t=jnp.zeros(b, dt),
        liftoff=obs.feet,
        touched=jnp.ones((b, 4), bool),
        air=jnp.zeros((b, 4), jnp.int32),
        target=obs.feet.at[..., 2].add(-hyq.FOOT_RADIUS),
        plane=jax.vmap(lambda f: jnp.broadcast_to(rf.fit_plane(f), (cfg.mpc.horizon, 3)))(
            obs.feet.at[..., 2].add(-hyq.FOOT_RADIUS)
        ),
        apex=obs.feet[..., 2] + cfg.step_height,
        swing_delay=jnp.full((b, 4, 2), cfg.legs.swing_xy_delay, dt),
        vel_fh=jnp.zeros((b, 2), dt),
        grf=jnp.zeros((b, 4, 3), dt),
        plan=jnp.zeros((b, cfg.mpc.horizon, 4, 3), dt).at[..., 2].set(cfg.mpc.mass * abs(cfg.mpc.gravity) / 4),
        warm=mpc.cold_start(cfg.mpc, (b,), dt),
        omega_pred=jnp.full((b, 3), jnp.nan, dt),
        ref_pred=jnp.full((b, 12), jnp.nan, dt),
        ref_base=jnp.zeros((b, 3), dt),
        ref_t=jnp.zeros(b, dt),
        trunk_u=trunk_u,
        trunk_y=trunk_y,
        done=jnp.zeros(b, bool),
        outcome=jnp.full(b, int(Outcome.TIMEOUT), jnp.int32),
        outcome_time=jnp.full(b, cfg.ticks * cfg.mpc.ts, dt),
        x_start=obs.com_pos[:, 0],
        y_start=obs.com_pos[:, 1],
        key=trial.key,
        est_err=None if trial.plant is None else jnp.zeros((b, 4, 3), dt),
        push=None if trial.plant is None else jax.vmap(lambda _: unc.no_push(dt))(jnp.arange(b)),
    )


def _last_valid(valid):
    t = valid.shape[1]
    return jnp.maximum(t - 1 - jnp.argmax(valid[:, ::-1], axis=1), 0)


def _finite_or_zero(x):
    return jnp.where(jnp.isfinite(x), x, 0.0)
