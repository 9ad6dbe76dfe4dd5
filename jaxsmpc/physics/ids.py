"""Names -> ids of the HyQ scene's sites, geoms and bodies, resolved at trace time from the model's
static name tables (one place for the maps that `sim` and `contacts` both need)."""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import mjx

from sims.hyq import constants as C


def _ids(m, obj, names) -> np.ndarray:
    return np.array([mjx.name2id(m, obj, n) for n in names])


def foot_site_ids(m) -> np.ndarray:
    return _ids(m, mujoco.mjtObj.mjOBJ_SITE, C.FOOT_SITES)


def foot_geom_ids(m) -> np.ndarray:
    return _ids(m, mujoco.mjtObj.mjOBJ_GEOM, C.FOOT_GEOMS)


def non_foot_geom_ids(m) -> np.ndarray:
    return _ids(m, mujoco.mjtObj.mjOBJ_GEOM, C.NON_FOOT_GEOMS)


def trunk_body_id(m) -> int:
    return int(mjx.name2id(m, mujoco.mjtObj.mjOBJ_BODY, C.TRUNK_BODY))


def _terrain_geom_ids(m) -> tuple[np.ndarray, np.ndarray]:
    """(plane ids, box ids) of the terrain: the geoms that robot geoms collide with (conaffinity
    set). Static (read from the model's numpy tables at trace time)."""
    types = np.asarray(m.geom_type)
    terrain = np.flatnonzero(np.asarray(m.geom_conaffinity) != 0)
    planes = terrain[types[terrain] == mujoco.mjtGeom.mjGEOM_PLANE]
    boxes = terrain[types[terrain] == mujoco.mjtGeom.mjGEOM_BOX]
    other = np.setdiff1d(terrain, np.concatenate([planes, boxes]))
    if other.size:
        names = [mjx.id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(i)) for i in other]
        raise ValueError(f"terrain geoms {names}: the fall detectors handle planes and boxes only")
    return planes, boxes
