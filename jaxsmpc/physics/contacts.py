"""The contact model's readings from MJX: which geoms touch, the feet's contact forces and their
moment, and the exact clearance of the trunk and shin capsules (the fall and shin-strike detectors).

They read MJX's contact list and constraint forces (``d._impl.contact``, ``d._impl.efc_force``), so
this module is the one place that depends on those internals. Re-exported by `jaxsmpc.physics.sim`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxsmpc.physics.ids import _terrain_geom_ids, foot_geom_ids, non_foot_geom_ids


def _geom_in_contact(m: mjx.Model, d: mjx.Data, geoms: np.ndarray) -> jax.Array:
    """(len(geoms),) bool: each geom has a penetrating contact in the last collision pass."""
    c = d._impl.contact
    active = c.dist < 0.0  # (ncon,)
    g = jnp.asarray(geoms)[:, None]
    involved = (c.geom1[None, :] == g) | (c.geom2[None, :] == g)  # (len, ncon)
    return jnp.any(involved & active[None, :], axis=1)


def foot_contacts(m: mjx.Model, d: mjx.Data) -> jax.Array:
    """(4,) bool: foot touches the terrain (penetrating contact in the last collision pass)."""
    return _geom_in_contact(m, d, foot_geom_ids(m))


def _foot_contact_forces(m: mjx.Model, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """((ncon, 3) world-frame force of each contact on its foot, (4, ncon) which foot it acts on,
    0 for contacts of no foot or without a constraint row), from the last step's constraint forces.

    Foot contacts have condim 3: a pyramidal cone stores four edge forces per contact (normal =
    their sum, tangent j = μ_j (f_2j - f_2j+1)); an elliptic cone stores (normal, t1, t2).
    """
    c = d._impl.contact
    efc = d._impl.efc_force
    feet = jnp.asarray(foot_geom_ids(m))
    if m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL:
        f = efc[c.efc_address[:, None] + np.arange(4)]  # (ncon, 4)
        local = jnp.stack(
            [f.sum(axis=1), (f[:, 0] - f[:, 1]) * c.friction[:, 0], (f[:, 2] - f[:, 3]) * c.friction[:, 1]], axis=1
        )
    else:
        local = efc[c.efc_address[:, None] + np.arange(3)]
    world = jnp.einsum("ci,cij->cj", local, c.frame)  # force of geom1 on geom2
    valid = (c.efc_address >= 0) & (c.dim == 3)
    on_foot = (c.geom2[None, :] == feet[:, None]).astype(world.dtype) - (c.geom1[None, :] == feet[:, None])
    return world, on_foot * valid[None, :]


def foot_forces(m: mjx.Model, d: mjx.Data) -> jax.Array:
    """(4, 3) world-frame contact force the terrain applies to each foot, from the constraint
    forces of the last step (summed over the foot's contacts; zero in the air)."""
    world, on_foot = _foot_contact_forces(m, d)
    return jnp.einsum("fc,cj->fj", on_foot, world)


def foot_moment(m: mjx.Model, d: mjx.Data, about: jax.Array) -> jax.Array:
    """(3,) moment about the point `about` (world) of the terrain's forces on the feet,
    Σ_c (p_c − about) × f_c over the foot contacts at their contact points, from the last step's
    constraint forces: about the CoM, the rate of the centroidal angular momentum that the ground
    forces produce (the measured counterpart of eq 72's L̇)."""
    world, on_foot = _foot_contact_forces(m, d)
    lever = d._impl.contact.pos - about  # (ncon, 3)
    return jnp.sum(jnp.sum(on_foot, axis=0)[:, None] * jnp.cross(lever, world), axis=0)


# golden-section steps of the search along a capsule's axis: the bracket shrinks to 0.618^24 ≈
# 1e-5 of the segment (3 µm on a 0.3 m shin), far below any contact depth that matters
_GOLDEN_STEPS = 24
_INV_PHI = (np.sqrt(5.0) - 1.0) / 2.0


def non_foot_clearance(m: mjx.Model, d: mjx.Data) -> jax.Array:
    """(5,) signed distance [m] from the surface of each fall-detector capsule (trunk, then the
    shins LF, RF, LH, RH) to the terrain, at the poses of d's derived fields (as `foot_positions`):
    negative where the capsule penetrates a terrain solid.

    The shins collide in the simulation (`SimConfig.shin_collisions`), the trunk does not; either
    way a touch is seen here, from the geometry, not from MJX's contact list: the signed distance of a
    point to a plane (its normal's side) or a box (local-frame |p| - h), which is convex along a
    segment, minimised over the capsule's axis by golden-section search, minus the radius. That is
    the distance MuJoCo's capsule-plane and capsule-box collisions report (a test compares them).
    """
    ids = non_foot_geom_ids(m)
    pos = d.geom_xpos[ids]  # (5, 3)
    axis = d.geom_xmat[ids][:, :, 2] * m.geom_size[ids][:, 1:2]  # (5, 3) half axis (capsule local z)
    radius = m.geom_size[ids][:, 0]
    a, b = pos - axis, pos + axis  # segment ends
    planes, boxes = _terrain_geom_ids(m)
    best = jnp.full(radius.shape, jnp.inf, pos.dtype)
    for g in planes:  # linear along the segment: the lower end is the closest point
        n, o = d.geom_xmat[g][:, 2], d.geom_xpos[g]
        best = jnp.minimum(best, jnp.minimum((a - o) @ n, (b - o) @ n))
    if boxes.size:
        rot = d.geom_xmat[boxes]  # (K, 3, 3) box frame in world
        centre, half = d.geom_xpos[boxes], m.geom_size[boxes]  # (K, 3)
        # both ends in each box's frame: (5, K, 3)
        la = jnp.einsum("kji,ckj->cki", rot, a[:, None, :] - centre[None])
        lb = jnp.einsum("kji,ckj->cki", rot, b[:, None, :] - centre[None])

        def sdf(t):  # (5, K) box signed distance at the point a + t (b - a) of each segment
            q = jnp.abs(la + t[..., None] * (lb - la)) - half[None]
            outside = jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1)
            return outside + jnp.minimum(jnp.max(q, axis=-1), 0.0)

        # golden-section search, one new point per step (the other is the previous step's)
        lo, hi = jnp.zeros(la.shape[:2], pos.dtype), jnp.ones(la.shape[:2], pos.dtype)
        t1, t2 = hi - _INV_PHI, lo + _INV_PHI
        f1, f2 = sdf(t1), sdf(t2)
        for _ in range(_GOLDEN_STEPS):
            left = f1 <= f2  # the minimum of a convex function lies left of t2
            lo, hi = jnp.where(left, lo, t1), jnp.where(left, t2, hi)
            t_new = jnp.where(left, hi - _INV_PHI * (hi - lo), lo + _INV_PHI * (hi - lo))
            f_new = sdf(t_new)
            t1, f1, t2, f2 = (
                jnp.where(left, t_new, t2),
                jnp.where(left, f_new, f2),
                jnp.where(left, t1, t_new),
                jnp.where(left, f1, f_new),
            )
        ends = jnp.minimum(sdf(jnp.zeros_like(lo)), sdf(jnp.ones_like(lo)))
        best = jnp.minimum(best, jnp.min(jnp.minimum(jnp.minimum(f1, f2), ends), axis=1))
    return best - radius


def non_foot_contacts(m: mjx.Model, d: mjx.Data) -> jax.Array:
    """(5,) bool: the trunk and each shin (LF, RF, LH, RH) penetrates the terrain
    (`non_foot_clearance` < 0)."""
    return non_foot_clearance(m, d) < 0.0


def non_foot_contact(m: mjx.Model, d: mjx.Data) -> jax.Array:
    """() bool: the trunk or a shin touches the terrain."""
    return jnp.any(non_foot_contacts(m, d))
