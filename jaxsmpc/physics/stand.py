"""Standing demo: a joint PD stand controller with gravity compensation holds HyQ in MJX.

The controller (`stand_torques`) is

    τ = Kp (q_d - q) - Kd q̇ + τ_g,     τ_g = h_j - J_c,jᵀ f,    f = argmin |f|  s.t.  J_c,bᵀ f = h_b

where h = qfrc_bias (gravity and Coriolis forces of MJX, split into its 6 base rows h_b and 12
joint rows h_j) and J_c = [J_c,b  J_c,j] stacks the translational Jacobians of the four feet.
f are the foot forces that carry the whole robot in static equilibrium (min-norm, so shared
nearly evenly), and τ_g the joint torques that produce them, so the PD only corrects errors
(why: docs/design.md#stand-controller-gravity-feed-forward). The controller runs at 250 Hz
(torques held over the physics substeps), as the leg controller of the thesis does (§3.4.9).

`jaxsmpc stand` runs a batch of trials for a few seconds and prints the trunk height, its error
against the nominal standing height, and the contacts of each trial.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxsmpc import linalg
from jaxsmpc.physics import sim
from sims.hyq import constants as C


@dataclasses.dataclass(frozen=True)
class StandConfig:
    """kp [N·m/rad], kd [N·m·s/rad] of every joint; control_dt: controller period [s]."""

    kp: float = 300.0
    kd: float = 10.0
    control_dt: float = 0.004

    def __post_init__(self):
        if not 0.0 <= self.kp <= 5000.0:
            raise ValueError(f"StandConfig.kp = {self.kp!r}: allowed [0, 5000] N·m/rad")
        if not 0.0 <= self.kd <= 200.0:
            raise ValueError(f"StandConfig.kd = {self.kd!r}: allowed [0, 200] N·m·s/rad")
        if not 1e-4 <= self.control_dt <= 0.04:
            raise ValueError(f"StandConfig.control_dt = {self.control_dt!r}: allowed [1e-4, 0.04] s")


def foot_jacobians(m: mjx.Model, d: mjx.Data) -> jax.Array:
    """Translational Jacobians of the four foot centres, stacked (12, nv), from d's kinematics."""
    bodies = np.array([mjx.name2id(m, mujoco.mjtObj.mjOBJ_BODY, C.LEG_BODIES[leg][2]) for leg in C.LEGS])
    feet = sim.foot_positions(m, d)
    jacp = [mjx.jac(m, d, feet[i], int(bodies[i]))[0].T for i in range(C.NUM_LEGS)]  # (3, nv)
    return jnp.concatenate(jacp, axis=0)


def gravity_compensation(m: mjx.Model, d: mjx.Data) -> jax.Array:
    """Joint torques τ_g (12,) that hold the robot in static equilibrium on its four feet."""
    jc = foot_jacobians(m, d)  # (12, 18)
    h = d.qfrc_bias
    jb, jj = jc[:, :6], jc[:, 6:]
    # min-norm foot forces (12,) of jbᵀ f = h₆: f = jb (jbᵀjb)⁻¹ h₆ (jbᵀjb is 6 × 6 and positive
    # definite with the feet on the ground; a ridge at rounding level keeps a degenerate stance finite)
    jtj = jb.T @ jb
    ridge = 10 * jnp.finfo(jtj.dtype).eps * jnp.trace(jtj) / 6 + jnp.finfo(jtj.dtype).tiny
    f = jb @ linalg.spd_solve(jtj + ridge * jnp.eye(6, dtype=jtj.dtype), h[:6])
    return h[6:] - jj.T @ f


def stand_torques(m: mjx.Model, d: mjx.Data, q_des: jax.Array, cfg: StandConfig) -> jax.Array:
    """Joint PD around ``q_des`` (12,) plus `gravity_compensation`; (12,) N·m, clipped to ±150."""
    q, qd = sim.joint_positions(d), sim.joint_velocities(d)
    tau = cfg.kp * (q_des - q) - cfg.kd * qd + gravity_compensation(m, d)
    return jnp.clip(tau, -C.TORQUE_LIMIT, C.TORQUE_LIMIT)


class StandTrace(NamedTuple):
    """Per-control-tick trace of one trial (leading axis: ticks)."""

    height: jax.Array  # trunk frame origin height [m]
    foot_contact: jax.Array  # (4,) bool
    non_foot_contact: jax.Array  # bool
    finite: jax.Array  # bool


def make_rollout(m: mjx.Model, cfg: StandConfig, ticks: int):
    """A jitted ``(data (B,), q_des (12,)) -> (data, StandTrace (B, ticks, ...))`` over ``ticks``
    control periods, each `cfg.control_dt` long (a whole number of physics steps)."""
    dt = float(m.opt.timestep)
    substeps = int(round(cfg.control_dt / dt))
    if substeps < 1 or abs(substeps * dt - cfg.control_dt) > 1e-9:
        raise ValueError(f"StandConfig.control_dt = {cfg.control_dt}: must be a whole multiple of the timestep {dt}")

    def one(d, q_des):
        def tick(d, _):
            tau = stand_torques(m, d, q_des, cfg)
            d = jax.lax.fori_loop(0, substeps, lambda _, d: sim.step(m, d, tau), d)
            out = StandTrace(
                sim.base_position(d)[2], sim.foot_contacts(m, d), sim.non_foot_contact(m, d), sim.is_finite(d)
            )
            return d, out

        return jax.lax.scan(tick, d, None, length=ticks)

    return jax.jit(lambda d, x: linalg.chunked_vmap(lambda dd: one(dd, x), d))


def run(
    trials: int = 4,
    duration: float = 3.0,
    scene: str = "flat",
    seed: int = 0,
    jitter: float = 0.02,
    stand: StandConfig = StandConfig(),
    config: sim.SimConfig = sim.SimConfig(),
    chunk: float = 0.5,
    settle: float = 0.5,
    progress=None,
) -> dict:
    """Run the stand demo; returns per-trial numpy results and timings (see `main`).

    ``height`` is the final trunk height, ``min_height``/``max_height`` its extremes after the
    first ``settle`` seconds (a jittered start has the feet at different heights, and the robot
    settles onto all four first); ``nominal`` is the trunk height of the unjittered pose with the
    feet just touching."""
    if not 1 <= trials <= 100000:
        raise ValueError(f"trials = {trials}: allowed 1..100000")
    if not 0.0 < duration <= 600.0:
        raise ValueError(f"duration = {duration}: allowed (0, 600] s")
    from sims import scenes

    say = progress or (lambda s: None)
    t0 = time.perf_counter()
    _, m = sim.load(scene, config)
    terrain = scenes.terrain(scene)
    keys = jax.random.split(jax.random.PRNGKey(seed), trials)
    d = sim.reset(m, keys, terrain=terrain, joint_jitter=jitter)
    # same shapes as the trials' reset, so this reuses its compiled program
    nominal = np.asarray(sim.reset(m, keys, terrain=terrain, joint_jitter=0.0).qpos[0, 2])
    ticks_total = int(round(duration / stand.control_dt))
    ticks_chunk = max(1, min(ticks_total, int(round(chunk / stand.control_dt))))
    rollout = make_rollout(m, stand, ticks_chunk)
    q_des = jnp.asarray(C.STAND_JOINT_POSE, d.qpos.dtype)
    say(
        f"loaded {scene} ({trials} trials, dt {config.timestep * 1e3:g} ms) in {time.perf_counter() - t0:.1f} s; compiling"
    )
    t1 = time.perf_counter()
    rollout = rollout.lower(d, q_des).compile()
    compile_s = time.perf_counter() - t1
    say(f"compiled in {compile_s:.1f} s")
    traces, done = [], 0
    t2 = time.perf_counter()
    while done < ticks_total:
        d, tr = rollout(d, q_des)
        traces.append(jax.device_get(tr))
        done += ticks_chunk
        h = traces[-1].height[:, -1]
        say(f"  t = {done * stand.control_dt:5.2f} s   trunk height {h.min():.4f} .. {h.max():.4f} m")
    run_s = time.perf_counter() - t2
    tr = jax.tree_util.tree_map(lambda *x: np.concatenate(x, axis=1)[:, :ticks_total], *traces)
    sim_s = ticks_total * stand.control_dt
    skip = min(int(round(settle / stand.control_dt)), ticks_total - 1)
    return dict(
        nominal=float(nominal),
        height=tr.height[:, -1],
        min_height=tr.height[:, skip:].min(axis=1),
        max_height=tr.height[:, skip:].max(axis=1),
        feet_in_contact=tr.foot_contact[:, -1].sum(axis=1),
        non_foot_contact=tr.non_foot_contact.any(axis=1),
        finite=tr.finite.all(axis=1),
        compile_s=compile_s,
        run_s=run_s,
        sim_s=sim_s,
        trials=trials,
    )
