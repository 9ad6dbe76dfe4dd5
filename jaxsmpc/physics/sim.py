"""The simulation layer: HyQ scenes as MJX models, batched reset to the standing pose, torque steps.

Pure functions of (mjx.Model, mjx.Data); nothing here sets JAX flags or holds state. Everything
is written for one trial and is vmappable, except `reset`, which is batched over its keys::

    from jaxsmpc.physics import sim
    mj_model, m = sim.load("pallets", sim.SimConfig())
    d = sim.reset(m, jax.random.split(key, B), terrain=sims.scenes.terrain("pallets"))  # (B,) Data
    d = jax.vmap(sim.step, in_axes=(None, 0, 0))(m, d, tau)                            # tau (B, 12)
    obs = jax.vmap(sim.observe, in_axes=(None, 0))(m, d)                               # State

Vectors over joints are 12-long in the order of `sims.hyq.constants.JOINT_NAMES` (legs LF, RF,
LH, RH; joints HAA, HFE, KFE), over feet 4-long in leg order.

Timing of the quantities (MuJoCo semantics): after `step`, ``qpos``/``qvel`` are the new state,
but the fields MuJoCo derives from positions (body/site poses, CoM, contacts) still describe the
state at the start of that step. The accessors that read ``qpos``/``qvel`` (base pose, twist,
joints) are always current; `foot_positions`, `com_position`, `com_velocity` read the derived
fields as they are (one physics step old after `step`); `observe` recomputes kinematics at the
current state first (cheap: no collision, no solver) and returns everything current, except the
foot contact flags, which come from the collision pass of the last step. The shin capsules collide
with the terrain (`SimConfig.shin_collisions`); the trunk capsule only detects falls. Both are
also checked against the exact terrain geometry (`non_foot_clearance`), which is how a shin strike
or a trunk contact is seen.

Physics settings (`SimConfig`) were chosen by measurement (sims/hyq/README.md); why these
defaults: docs/design.md#simconfig-contact-impedance-and-physics-step.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

# names -> ids and the contact model live in their own modules; re-exported here
from jaxsmpc.physics.contacts import (  # noqa: F401
    foot_contacts,
    foot_forces,
    foot_moment,
    non_foot_clearance,
    non_foot_contact,
    non_foot_contacts,
)
from jaxsmpc.physics.ids import foot_geom_ids, foot_site_ids, non_foot_geom_ids, trunk_body_id  # noqa: F401
from sims.hyq import constants as C
from sims import scenes
from sims.scenes import COURSES, terrain_height_normal

_SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
_CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
_INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static physics settings written into the model by `load`.

    timestep: physics step [s]; solver: 'newton' or 'cg'; iterations / ls_iterations: constraint
    solver and line-search iteration caps (MJX runs them all: they set the step cost);
    cone: friction cone 'pyramidal' or 'elliptic'; impratio: frictional-to-normal impedance ratio;
    contact_solref / contact_solimp: MuJoCo solref (timeconst [s], dampratio) and solimp (dmin,
    dmax, width [m], midpoint, power) of every contact (set on all geoms); integrator: 'euler' or
    'implicitfast'. The default impedance rises from 0.9 to 0.99 over 10 mm of penetration
    (why: docs/design.md#simconfig-contact-impedance-and-physics-step).
    shin_collisions: the shin capsules (knee to foot) collide with the terrain, as the legs do in
    the thesis's Gazebo, so a shin strike is a physical disturbance; False: only the feet collide
    and a shin touch is a fall (the earlier model; why: docs/design.md#physical-shin-contacts).
    max_geom_pairs / max_contact_points: MJX's broad-phase culling (0: off), written into the
    model as its numerics of those names: per collision function only the k geom pairs whose
    bounding spheres are nearest go to the narrow phase, and of all contacts only the k deepest
    become constraint rows. Exact while no more pairs (contacts) than k can touch at once
    (docs/design.md#contact-culling-on-the-pallet-course).
    """

    timestep: float = 0.002
    solver: str = "newton"
    iterations: int = 4
    ls_iterations: int = 8
    cone: str = "pyramidal"
    impratio: float = 1.0
    contact_solref: tuple[float, float] = (0.01, 1.0)
    contact_solimp: tuple[float, float, float, float, float] = (0.9, 0.99, 0.01, 0.5, 2.0)
    integrator: str = "euler"
    shin_collisions: bool = True
    max_geom_pairs: int = 0
    max_contact_points: int = 0

    def __post_init__(self):
        def bad(field, allowed):
            raise ValueError(f"SimConfig.{field} = {getattr(self, field)!r}: allowed {allowed}")

        if not 1e-4 <= self.timestep <= 0.01:
            bad("timestep", "[1e-4, 0.01] s")
        if self.solver not in _SOLVERS:
            bad("solver", " or ".join(_SOLVERS))
        if not (isinstance(self.iterations, int) and 1 <= self.iterations <= 100):
            bad("iterations", "integers 1..100")
        if not (isinstance(self.ls_iterations, int) and 1 <= self.ls_iterations <= 100):
            bad("ls_iterations", "integers 1..100")
        if self.cone not in _CONES:
            bad("cone", " or ".join(_CONES))
        if not 0.01 <= self.impratio <= 100:
            bad("impratio", "[0.01, 100]")
        if len(self.contact_solref) != 2 or not 2 * self.timestep <= self.contact_solref[0] <= 1.0:
            bad("contact_solref", "(timeconst, dampratio) with 2*timestep <= timeconst <= 1")
        if not 0 < self.contact_solref[1] <= 10:
            bad("contact_solref", "dampratio in (0, 10]")
        imp = self.contact_solimp
        if len(imp) != 5 or not (0 < imp[0] <= imp[1] < 1 and imp[2] > 0):
            bad("contact_solimp", "(dmin, dmax, width, midpoint, power), 0 < dmin <= dmax < 1, width > 0")
        if self.integrator not in _INTEGRATORS:
            bad("integrator", " or ".join(_INTEGRATORS))
        if not isinstance(self.shin_collisions, bool):
            bad("shin_collisions", "True or False")
        for f in ("max_geom_pairs", "max_contact_points"):
            k = getattr(self, f)
            if not (isinstance(k, int) and not isinstance(k, bool) and 0 <= k <= 10_000):
                bad(f, "an integer 0..10000 (0: off)")


SCENES = tuple(COURSES)  # the built-in courses of sims.scenes


def scene_model(course, shin_collisions: bool = False, culling: dict[str, int] | None = None) -> mujoco.MjModel:
    """The MuJoCo model of a course (a `sims.scenes.Course`, a built-in name, a course file, or
    'hyq' for the robot alone), compiled from the MJCF that `sims.scenes.scene_xml` writes for it;
    with ``shin_collisions`` the shin capsules are compiled to collide with the terrain like the
    feet (contype 1, conaffinity 0, condim 3); ``culling`` ({"max_geom_pairs": k, ...}) adds
    MJX's culling numerics (see `SimConfig`)."""
    if isinstance(course, str) and course == "hyq":
        return mujoco.MjModel.from_xml_path(str(C.model_path("hyq")))
    c = scenes.course(course)
    robot = {"hyq.xml": C.model_path("hyq").read_bytes()}
    if not shin_collisions and not culling:
        return mujoco.MjModel.from_xml_string(scenes.scene_xml(c), robot)
    spec = mujoco.MjSpec.from_string(scenes.scene_xml(c), include=robot)
    if shin_collisions:
        for name in C.SHIN_GEOMS:
            g = spec.geom(name)
            g.contype, g.conaffinity, g.condim = 1, 0, 3
    for name, k in (culling or {}).items():
        spec.add_numeric(name=name, data=[float(k)])
    return spec.compile()


def load(scene, config: SimConfig = SimConfig()) -> tuple[mujoco.MjModel, mjx.Model]:
    """Load a scene (a course: built-in name, course file or `sims.scenes.Course`; or 'hyq' for
    the robot alone) with the config's physics.

    Returns the MuJoCo C model (for rendering, ray casts, reference checks) and its MJX (JAX
    implementation) model on JAX's default device.
    """
    if not isinstance(config, SimConfig):
        raise TypeError(f"config: expected SimConfig, got {type(config).__name__}")
    culling = {f: getattr(config, f) for f in ("max_geom_pairs", "max_contact_points") if getattr(config, f)}
    mj_model = configure(scene_model(scene, config.shin_collisions, culling), config)
    return mj_model, mjx.put_model(mj_model, impl="jax")


def configure(mj_model: mujoco.MjModel, config: SimConfig) -> mujoco.MjModel:
    """The config's physics (step, solver, friction cone, every geom's impedance) written into a MuJoCo model."""
    opt = mj_model.opt
    opt.timestep, opt.iterations, opt.ls_iterations = config.timestep, config.iterations, config.ls_iterations
    opt.solver, opt.cone, opt.integrator = _SOLVERS[config.solver], _CONES[config.cone], _INTEGRATORS[config.integrator]
    opt.impratio = config.impratio
    mj_model.geom_solref[:], mj_model.geom_solimp[:] = config.contact_solref, config.contact_solimp
    return mj_model


# ---------------------------------------------------------------------------------------------
# reset and step


def _with_time_dtype(d: mjx.Data) -> mjx.Data:
    # make_data's time is a weakly typed scalar while a step returns a strongly typed one; fixing
    # the dtype here keeps jitted functions from compiling twice (once per weak type).
    return d.replace(time=jnp.asarray(d.time, dtype=d.qpos.dtype))


def standing_qpos(m: mjx.Model, terrain=None, joint_pose=None, xy=(0.0, 0.0), yaw=0.0) -> jax.Array:
    """qpos (19,) of HyQ standing at ``xy`` with heading ``yaw``: trunk level, joints at
    ``joint_pose`` (default: hyq.srdf "standing"), trunk height such that the lowest foot sphere
    just touches the terrain (``terrain``: a `sims.scenes.Terrain`, None for flat ground)."""
    dtype = m.opt.timestep.dtype
    q = jnp.asarray(C.STAND_JOINT_POSE if joint_pose is None else joint_pose, dtype)
    half = jnp.asarray(yaw, dtype) / 2
    quat = jnp.stack([jnp.cos(half), 0.0 * half, 0.0 * half, jnp.sin(half)])
    xy = jnp.asarray(xy, dtype)
    qpos = jnp.concatenate([xy, jnp.zeros(1, dtype), quat, q])
    d = mjx.kinematics(m, mjx.make_data(m).replace(qpos=qpos))
    feet = d.site_xpos[foot_site_ids(m)]  # (4, 3) with the trunk at z = 0
    if terrain is None:
        ground = jnp.zeros(4, dtype)
    else:
        ground, _ = terrain_height_normal(terrain, feet[:, :2])
    z = jnp.max(ground + C.FOOT_RADIUS - feet[:, 2])
    return qpos.at[2].set(z)


def reset(
    m: mjx.Model,
    keys: jax.Array,
    terrain=None,
    joint_jitter: float = 0.0,
    xy=(0.0, 0.0),
    yaw=0.0,
    per_trial_terrain=None,
) -> mjx.Data:
    """Batched reset to the standing pose, one trial per key.

    keys: (B, 2) uint32 PRNG keys (or (B,) new-style keys). ``joint_jitter`` [rad] adds a uniform
    per-trial offset in [-jitter, jitter] to every joint of the standing pose (0: all trials
    identical). The trunk is placed level at ``xy`` with heading ``yaw`` and lifted so the lowest
    foot touches ``terrain`` (None: flat ground). Velocities are zero; poses, CoM and bias forces
    are computed, so accessors and controllers work at once; contact flags read False until the
    first `step` runs collision. Returns Data with a leading (B,) axis. ``per_trial_terrain``: a
    `sims.scenes.Terrain` with a leading (B,) axis, trial i standing on its own terrain (instead of
    ``terrain``).
    """
    if not 0.0 <= float(joint_jitter) <= 0.2:
        raise ValueError(f"joint_jitter = {joint_jitter!r}: allowed [0, 0.2] rad")
    keys = jnp.asarray(keys)
    if keys.ndim == 1 and not jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key):
        raise ValueError(f"keys: expected a batch of PRNG keys (B, 2), got shape {keys.shape}")
    if per_trial_terrain is not None:
        return _reset_batch(
            m, keys, per_trial_terrain, jnp.asarray(joint_jitter), jnp.asarray(xy), jnp.asarray(yaw), True
        )
    return _reset_batch(m, keys, terrain, jnp.asarray(joint_jitter), jnp.asarray(xy), jnp.asarray(yaw))


@functools.partial(jax.jit, static_argnums=6)
def _reset_batch(m, keys, terrain, joint_jitter, xy, yaw, batched=False):
    # jitted so its outputs are committed arrays like those of a jitted step (a jitted consumer
    # would otherwise compile once for the reset's output and again for the step's)
    d0 = _with_time_dtype(mjx.make_data(m))
    dtype = d0.qpos.dtype

    def one(key, t):
        noise = jax.random.uniform(key, (C.NUM_JOINTS,), dtype, -1.0, 1.0) * joint_jitter
        q = jnp.asarray(C.STAND_JOINT_POSE, dtype) + noise
        qpos = standing_qpos(m, t, q, xy, yaw)
        return _rest_fields(m, d0.replace(qpos=qpos))

    if batched:
        return jax.vmap(one)(keys, terrain)
    return jax.vmap(lambda key: one(key, terrain))(keys)


def _rest_fields(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    # poses, CoM, velocities and bias forces (qfrc_bias) of a state at rest; collision and the
    # constraint solver are left to the first step (a full mjx.forward here would double the
    # compile time of a reset for nothing a controller reads)
    return mjx.rne(m, refresh(m, d))


def step(m: mjx.Model, d: mjx.Data, tau: jax.Array) -> mjx.Data:
    """One physics step with joint torques ``tau`` (12,) [N·m], clipped to ±150 N·m."""
    return mjx.step(m, d.replace(ctrl=jnp.asarray(tau, d.ctrl.dtype)))


# ---------------------------------------------------------------------------------------------
# accessors (one trial; vmap for a batch)


def base_position(d: mjx.Data) -> jax.Array:
    """Trunk frame origin in world (3,)."""
    return d.qpos[0:3]


def base_quat(d: mjx.Data) -> jax.Array:
    """Trunk orientation quaternion (w, x, y, z) (4,)."""
    return d.qpos[3:7]


def quat_to_rotation(q: jax.Array) -> jax.Array:
    """Rotation matrix (3, 3) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_to_euler_zyx(q: jax.Array) -> jax.Array:
    """ZYX Euler angles Θ = (roll φ, pitch θ, yaw ψ) of a unit quaternion, R = Rz(ψ)Ry(θ)Rx(φ)
    (the attitude of eq 39-40)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jnp.stack([roll, pitch, yaw])


def base_rotation(d: mjx.Data) -> jax.Array:
    """Trunk rotation matrix R (body to world) (3, 3)."""
    return quat_to_rotation(base_quat(d))


def base_euler(d: mjx.Data) -> jax.Array:
    """Trunk ZYX Euler angles (roll, pitch, yaw) (3,)."""
    return quat_to_euler_zyx(base_quat(d))


def base_angular_velocity(d: mjx.Data) -> jax.Array:
    """Trunk angular velocity ω in the world frame (3,) (MuJoCo's free joint holds it in the body
    frame; this rotates it)."""
    return base_rotation(d) @ d.qvel[3:6]


def base_linear_velocity(d: mjx.Data) -> jax.Array:
    """World-frame velocity of the trunk frame origin (3,)."""
    return d.qvel[0:3]


def joint_positions(d: mjx.Data) -> jax.Array:
    """Joint angles q (12,) in leg order."""
    return d.qpos[7:19]


def joint_velocities(d: mjx.Data) -> jax.Array:
    """Joint velocities q̇ (12,) in leg order."""
    return d.qvel[6:18]


def com_position(m: mjx.Model, d: mjx.Data) -> jax.Array:
    """Whole-body CoM of HyQ in world (3,), from the derived fields as they are."""
    return d.subtree_com[trunk_body_id(m)]


def com_velocity(m: mjx.Model, d: mjx.Data) -> jax.Array:
    """Whole-body CoM velocity (3,): Σ m_i v_i / M over HyQ's bodies (from cvel as it is)."""
    b = trunk_body_id(m)
    bodies = np.arange(b, m.nbody)  # the trunk's subtree: hyq.xml has nothing after it
    ang, lin = d.cvel[bodies, :3], d.cvel[bodies, 3:]
    # cvel is the spatial velocity about subtree_com[root]; move it to each body's CoM
    offset = d.xipos[bodies] - d.subtree_com[m.body_rootid[bodies]]
    v = lin + jnp.cross(ang, offset)
    mass = m.body_mass[bodies]
    return jnp.sum(mass[:, None] * v, axis=0) / jnp.sum(mass)


def foot_positions(m: mjx.Model, d: mjx.Data) -> jax.Array:
    """Foot sphere centres in world (4, 3), from the derived fields as they are."""
    return d.site_xpos[foot_site_ids(m)]


def refresh(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """Recompute poses, CoM and velocities of all bodies at the current qpos/qvel (no collision,
    no dynamics): after this, the derived-field accessors are current."""
    d = mjx.kinematics(m, d)
    d = mjx.com_pos(m, d)
    return mjx.com_vel(m, d)


class State(NamedTuple):
    """What a controller measures, all world frame, current at the time of the call."""

    base_pos: jax.Array  # (3,) trunk frame origin
    base_quat: jax.Array  # (4,) (w, x, y, z)
    theta: jax.Array  # (3,) ZYX Euler (roll, pitch, yaw)
    omega: jax.Array  # (3,) trunk angular velocity, world frame
    base_vel: jax.Array  # (3,) trunk origin velocity
    com_pos: jax.Array  # (3,) whole-body CoM
    com_vel: jax.Array  # (3,) whole-body CoM velocity
    q: jax.Array  # (12,) joint angles
    qd: jax.Array  # (12,) joint velocities
    feet: jax.Array  # (4, 3) foot sphere centres
    foot_contact: jax.Array  # (4,) bool, from the last step's collision pass
    non_foot_contact: jax.Array  # () bool, trunk or shin penetrates the terrain (current pose)


def observe(m: mjx.Model, d: mjx.Data) -> State:
    """Everything a controller measures, with kinematics refreshed at the current state."""
    r = refresh(m, d)
    return State(
        base_pos=base_position(d),
        base_quat=base_quat(d),
        theta=base_euler(d),
        omega=base_angular_velocity(d),
        base_vel=base_linear_velocity(d),
        com_pos=com_position(m, r),
        com_vel=com_velocity(m, r),
        q=joint_positions(d),
        qd=joint_velocities(d),
        feet=foot_positions(m, r),
        foot_contact=foot_contacts(m, d),
        non_foot_contact=non_foot_contact(m, r),
    )


def is_finite(d: mjx.Data) -> jax.Array:
    """() bool: qpos and qvel are finite."""
    return jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
