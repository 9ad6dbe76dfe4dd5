"""Per-trial worlds: one trial's course and robot as MJX model fields and terrain arrays.

A batch whose trials walk different courses, or carry different payloads, foot frictions or motor
torque limits, runs in one compiled program: the model fields that differ (`WORLD_FIELDS`) are
per-trial data with a batch axis, substituted into the nominal MJX model inside the vmap
(``m.replace(**fields)``, `model_of`), as MuJoCo Playground randomises domains. The planner's
terrain function reads the same trial's course (`World.terrain`).

`world_batch` builds them on the host: a copy of the nominal `mujoco.MjModel` per trial with the
trial's boxes, frictions, trunk inertia and torque limits written in, and `mujoco.mj_setConst`
recomputing what MuJoCo derives from them (subtree masses, inverse weights of the constraint
regularisation, bounding boxes), then checks that no model field outside `WORLD_FIELDS` differs.

The payload is a point mass rigidly fixed to the trunk at ``payload_com`` from the trunk body's
CoM (trunk frame): the trunk's mass, CoM and inertia become the composite of the two (parallel-axis theorem;
the principal axes and moments re-derived). The controller's model stays nominal: it measures the
state with the nominal model's kinematics and its MPC uses its own mass and inertia.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from sims import scenes
from sims.hyq import constants as C

# Model fields a trial's world may change (those absent from an MJX model are skipped).
WORLD_FIELDS = (
    "geom_pos",
    "geom_quat",
    "geom_size",
    "geom_rbound",
    "geom_aabb",
    "geom_friction",
    "body_mass",
    "body_ipos",
    "body_iquat",
    "body_inertia",
    "body_subtreemass",
    "body_invweight0",
    "dof_invweight0",
    "dof_M0",
    "actuator_acc0",
    "actuator_ctrlrange",
    "cam_poscom0",
    "light_poscom0",
)


class World(NamedTuple):
    """One trial's world (a leading batch axis in a batch).

    fields: MJX model field → value (`WORLD_FIELDS` present in the model); terrain: the course's
    `sims.scenes.Terrain`; goal_x: () goal line [m]; noise: (4,) standard deviations of the noise
    on the measured Θ [rad], ω [rad/s], CoM position [m] and velocity [m/s] (thesis §3.2);
    mpc_model: None (every MPC uses its nominal mass and inertia) or each trial's (mass (), body
    inertia (3, 3)) for its MPC; ctl_fields: None (the controller measures with the nominal model) or
    the body fields of the model each trial's controller measures its CoM with."""

    fields: dict
    terrain: scenes.Terrain
    goal_x: jax.Array
    noise: jax.Array
    mpc_model: tuple | None = None
    ctl_fields: dict | None = None


def model_of(m, fields: Mapping[str, jax.Array]):
    """The MJX model ``m`` with one trial's world fields."""
    return m.replace(**fields)


def composite(mass: float, com, inertia, m_p: float, p) -> tuple[float, np.ndarray, np.ndarray]:
    """A body of ``mass``, CoM ``com`` and (3, 3) ``inertia`` about it, with a point mass ``m_p`` at
    ``p`` added (one frame): (total mass, new CoM, inertia about the new CoM), parallel-axis theorem."""
    com, p = np.asarray(com, float), np.asarray(p, float)
    total = mass + m_p
    c = (mass * com + m_p * p) / total

    def shift(mm, d):
        return mm * (d @ d * np.eye(3) - np.outer(d, d))

    return total, c, np.asarray(inertia, float) + shift(mass, com - c) + shift(m_p, p - c)


def mpc_model_with_payload(mass: float, inertia, m_p: float, r) -> tuple[float, np.ndarray]:
    """The centroidal model's (mass, body inertia about the CoM) of a robot of ``mass`` and
    ``inertia`` (eq 85) carrying a point mass ``m_p`` at ``r`` from its CoM (body frame): the
    two-body `composite`, I' = I + (m m_p / (m + m_p)) (|r|² E − r rᵀ)."""
    total, _, full = composite(mass, np.zeros(3), inertia, m_p, r)
    return total, full


def _quat_of(r: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r).reshape(-1))
    return q


def add_point_mass(mass, ipos, iquat, inertia, m_p, p) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """A body's (mass, CoM, principal-axes quaternion, principal moments) after adding a point mass
    ``m_p`` at ``p`` (body frame): the composite by the parallel-axis theorem."""
    if m_p == 0.0:
        return mass, ipos, iquat, inertia
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, iquat)
    rot = rot.reshape(3, 3)
    total, com, full = composite(mass, ipos, rot @ np.diag(inertia) @ rot.T, m_p, p)
    moments, axes = np.linalg.eigh(full)
    if np.linalg.det(axes) < 0:
        axes[:, 0] = -axes[:, 0]
    return total, com, _quat_of(axes), moments


def host_model(
    nominal: mujoco.MjModel,
    course: scenes.Course,
    *,
    payload_mass: float = 0.0,
    payload_com=(0.0, 0.0, 0.0),
    foot_friction: float | None = None,
    torque_limit: float | None = None,
) -> mujoco.MjModel:
    """A copy of ``nominal`` (the scene of a course with the same number of boxes) with
    ``course``'s boxes and frictions, a payload, the contact friction ``foot_friction`` (written on
    the feet and on every terrain geom, so MuJoCo's larger-of-the-two rule gives exactly it; None:
    the model's) and motor torque limits ±``torque_limit`` [N·m] (None: the model's)."""
    m = nominal.__copy__()
    gid = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g): g for g in range(m.ngeom)}
    n_boxes = sum(1 for n in gid if n and n.startswith("pallet"))
    if n_boxes != len(course.boxes):
        raise ValueError(f"course {course.name!r}: {len(course.boxes)} boxes, the model has {n_boxes}")
    for i, b in enumerate(course.boxes):
        g = gid[f"pallet{i}"]
        m.geom_pos[g], m.geom_quat[g], m.geom_size[g] = b.center, b.quat, b.half_size
        m.geom_friction[g, 0] = course.friction if b.friction is None else b.friction
    m.geom_friction[gid["ground"], 0] = course.friction if course.ground_friction is None else course.ground_friction
    if foot_friction is not None:
        for g in [gid[n] for n in C.FOOT_GEOMS] + [g for g in range(m.ngeom) if m.geom_conaffinity[g]]:
            m.geom_friction[g, 0] = foot_friction
    if payload_mass:
        t = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, C.TRUNK_BODY)
        p = m.body_ipos[t] + np.asarray(payload_com, float)
        m.body_mass[t], m.body_ipos[t], m.body_iquat[t], m.body_inertia[t] = add_point_mass(
            float(m.body_mass[t]),
            m.body_ipos[t].copy(),
            m.body_iquat[t].copy(),
            m.body_inertia[t].copy(),
            float(payload_mass),
            p,
        )
    if torque_limit is not None:
        m.actuator_ctrlrange[:] = [-torque_limit, torque_limit]
    mujoco.mj_setConst(m, mujoco.MjData(m))
    return m


def world_batch(
    nominal: mujoco.MjModel,
    mjx_model,
    trials: Sequence[Mapping[str, Any]],
    dtype=None,
    mpc_nominal: tuple[float, Any] | None = None,
) -> World:
    """The `World` of each trial, stacked along a leading batch axis. ``trials``: per trial a dict
    with ``course`` (a `sims.scenes.Course`), optional ``payload_mass`` [kg], ``payload_com`` (3,)
    [m, trunk frame, from the trunk's CoM], ``foot_friction``, ``torque_limit`` [N·m] (None: the
    model's), ``noise`` (4,) (Θ, ω, position, velocity standard deviations) and ``mpc_model``
    ("nominal", or "drawn": the trial's MPC uses ``mpc_nominal`` = (mass, inertia) with the payload
    added, `mpc_model_with_payload`, and the controller measures the CoM with the payload)."""
    names = [f for f in WORLD_FIELDS if hasattr(mjx_model, f)]
    dtype = dtype or mjx_model.opt.timestep.dtype
    fields, normals, offsets, goals, noise = {f: [] for f in names}, [], [], [], []
    for tr in trials:
        mm = host_model(
            nominal,
            tr["course"],
            payload_mass=tr.get("payload_mass", 0.0),
            payload_com=tr.get("payload_com", (0.0, 0.0, 0.0)),
            foot_friction=tr.get("foot_friction"),
            torque_limit=tr.get("torque_limit"),
        )
        _check_only_world_fields(nominal, mm, mjx_model, names)
        for f in names:
            fields[f].append(np.asarray(getattr(mm, f)))
        n, o = scenes.terrain_arrays(tr["course"])
        normals.append(n.reshape(-1, 6, 3))
        offsets.append(o.reshape(-1, 6))
        goals.append(tr["course"].goal_x)
        noise.append(np.asarray(tr.get("noise", (0.0, 0.0, 0.0, 0.0)), float))

    def put(a, like=None):
        a = np.stack(a)
        kind = np.asarray(like).dtype if like is not None else dtype
        return jnp.asarray(a, dtype=kind)

    mpc_model = ctl_fields = None
    drawn = [tr.get("mpc_model", "nominal") == "drawn" for tr in trials]
    if any(drawn):
        if mpc_nominal is None:
            raise ValueError("world: a trial's mpc_model is 'drawn', but no nominal MPC model was given")
        models = [
            mpc_model_with_payload(*mpc_nominal, tr.get("payload_mass", 0.0), tr.get("payload_com", (0.0,) * 3))
            if d
            else (float(mpc_nominal[0]), np.asarray(mpc_nominal[1], float))
            for tr, d in zip(trials, drawn)
        ]
        mpc_model = (put([mm for mm, _ in models]), put([ib for _, ib in models]))
        body = [f for f in names if f.startswith("body_")]
        ctl_fields = {
            f: put(
                [fields[f][i] if d else np.asarray(getattr(nominal, f)) for i, d in enumerate(drawn)],
                getattr(mjx_model, f),
            )
            for f in body
        }
    return World(
        {f: put(v, getattr(mjx_model, f)) for f, v in fields.items()},
        scenes.Terrain(put(normals), put(offsets)),
        put(goals),
        put(noise),
        mpc_model,
        ctl_fields,
    )


# MuJoCo's flag that a geom's frame is its body's (a shortcut of MuJoCo C's kinematics), which
# mj_setConst recomputes; MJX holds it as static numpy data and never reads it.
_UNUSED_BY_MJX = ("geom_sameframe",)


def _check_only_world_fields(nominal, mm, mjx_model, names) -> None:
    for f in dir(nominal):
        if f.startswith("_") or f in names or f in _UNUSED_BY_MJX or not hasattr(mjx_model, f):
            continue
        a = getattr(nominal, f)
        if isinstance(a, np.ndarray) and not np.array_equal(a, getattr(mm, f)):
            raise ValueError(f"world: model field {f} differs between trials, but is not per-trial data")
