"""A course as data (boxes, goal line, friction), its exact terrain height/normal, and its MJCF.

One source of truth: a `Course` (read from a course file, `sims.scenes.course_file`; the built-in
ones are ``sims/scenes/<name>.toml``); `course_terrain(course)` turns it into arrays for
`terrain_height_normal`, and `scene_xml(course)` writes the scene MJCF the simulator loads (a test
checks that ray casts on the MuJoCo model agree with `terrain_height_normal`).

Coordinates: world x is the walking direction, z up, ground plane z = 0. HyQ starts with its trunk
at x = 0 and walks +x at 0.15 m/s (Table 1 of the thesis).

Pallet course (the thesis's scenario, §5.1): three EUR-pallet-sized boxes, 1.2 m across the walking
direction (world y) by 0.8 m along it (world x) before yaw, so the feet (|y| ≈ 0.32 m) stay well
inside the sides at any yaw. Top heights 0.08, 0.12 (centre of the tilted one) and 0.16 m; yaw
+8°, -12°, +5°; the middle one is rolled by 3.5° (its top spans 0.083-0.157 m across y). Centres
1.6 m apart leave about 0.8 m of ground between pallets along the centre line, so HyQ (feet
0.74 m apart front to hind) steps from the ground onto each pallet and back down. The goal line
is crossed by the CoM once the hind feet are past the last pallet.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

_EPS_VERTICAL = 1e-9  # faces with |n_z| below this are treated as vertical


@dataclasses.dataclass(frozen=True)
class Box:
    """A box obstacle resting on (and sunk into) the ground.

    ``x, y``: position of the centre of its top face; ``top``: height of that centre [m];
    ``length`` along its local x, ``width`` along its local y [m]; orientation ZYX Euler angles
    ``yaw, pitch, roll`` [rad], R = Rz(yaw) Ry(pitch) Rx(roll). The box extends ``depth`` below
    the ground so a tilted bottom never lifts above z = 0.
    """

    x: float
    y: float
    top: float
    length: float = 0.8
    width: float = 1.2
    yaw: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0
    depth: float = 0.1
    friction: float | None = None  # sliding friction of this box (None: the course's)

    @property
    def rotation(self) -> np.ndarray:
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        cp, sp = math.cos(self.pitch), math.sin(self.pitch)
        cr, sr = math.cos(self.roll), math.sin(self.roll)
        rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
        return rz @ ry @ rx

    @property
    def half_size(self) -> np.ndarray:
        return np.array([self.length / 2, self.width / 2, (self.top + self.depth) / 2])

    @property
    def center(self) -> np.ndarray:
        """Centre of the box solid (the top-face centre minus half the height along local z)."""
        return np.array([self.x, self.y, self.top]) - self.rotation[:, 2] * self.half_size[2]

    @property
    def quat(self) -> np.ndarray:
        """Orientation as a unit quaternion (w, x, y, z), MuJoCo's convention."""
        r = self.rotation
        w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
        return np.array(
            [w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w)]
        )

    def faces(self) -> tuple[np.ndarray, np.ndarray]:
        """Outward unit normals (6, 3) and offsets (6,): the solid is {p : n·p <= d for all faces}."""
        r, h, c = self.rotation, self.half_size, self.center
        normals = np.concatenate([r.T, -r.T])  # +x, +y, +z, -x, -y, -z faces
        offsets = normals @ c + np.concatenate([h, h])
        return normals, offsets


@dataclasses.dataclass(frozen=True)
class Course:
    """A scene: obstacles on flat ground, and the goal line x that the CoM must cross."""

    name: str
    boxes: tuple[Box, ...]
    goal_x: float
    friction: float = 1.0  # ground and obstacle sliding friction in the simulator
    ground_friction: float | None = None  # the ground's, if not ``friction``


class Terrain(NamedTuple):
    """A course as arrays (a pytree, so it can be passed into jit/vmap). B boxes.

    normals: (B, 6, 3) outward face normals; offsets: (B, 6); the solid of box b is
    {p : normals[b] @ p <= offsets[b]}. The ground is the plane z = 0.
    """

    normals: jnp.ndarray
    offsets: jnp.ndarray


def course_terrain(c: Course, dtype=None) -> Terrain:
    """Arrays of a course for `terrain_height_normal` (dtype: JAX's default float unless given);
    `sims.scenes.terrain` takes a course's name too."""
    faces = terrain_arrays(c)
    return Terrain(jnp.asarray(faces[0], dtype=dtype), jnp.asarray(faces[1], dtype=dtype))


def terrain_arrays(c: Course) -> tuple[np.ndarray, np.ndarray]:
    """(normals (B, 6, 3), offsets (B, 6)) of a course's boxes, in numpy float64."""
    faces = [b.faces() for b in c.boxes]
    normals = np.array([f[0] for f in faces]).reshape(len(faces), 6, 3)
    offsets = np.array([f[1] for f in faces]).reshape(len(faces), 6)
    return normals, offsets


def terrain_height_normal(t: Terrain, xy: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Exact terrain height and upward unit normal at horizontal points.

    xy: (..., 2). Returns height (...,) and normal (..., 3). The terrain is the upper surface of
    the union of the ground z = 0 and the boxes; a box's upper surface at (x, y) is the lowest of
    its upward-facing face planes there (exact for tilted boxes, including the strip where a
    tilted side face leans out past the top face). Where a box and the ground tie, the ground's
    normal (0, 0, 1) is reported. Jittable and vmappable; no branches on values.

    Written as one elementwise expression per box face (Python loops over the B x 6 faces,
    unrolled at trace time), so XLA fuses the query into a single pass over the points and never
    holds a (..., B, 6) intermediate; a caller that drops the normal pays for the height only. The
    foothold planner's shin and edge checks query ~3·10^4 points per robot and tick through it.
    """
    xy = jnp.asarray(xy)
    x, y = xy[..., 0], xy[..., 1]
    height = jnp.zeros(x.shape, xy.dtype)
    normal = [jnp.zeros(x.shape, xy.dtype), jnp.zeros(x.shape, xy.dtype), jnp.ones(x.shape, xy.dtype)]
    n, d = t.normals, t.offsets
    for b in range(n.shape[0]):
        z_top = jnp.full(x.shape, jnp.inf, xy.dtype)
        z_bot = jnp.full(x.shape, -jnp.inf, xy.dtype)
        sides_ok = jnp.ones(x.shape, bool)
        top = [jnp.zeros(x.shape, xy.dtype)] * 3
        for f in range(n.shape[1]):
            nx, ny, nz = n[b, f, 0], n[b, f, 1], n[b, f, 2]
            rhs = d[b, f] - (nx * x + ny * y)  # n_z z <= rhs
            upper, lower = nz > _EPS_VERTICAL, nz < -_EPS_VERTICAL
            bound = rhs / jnp.where(upper | lower, nz, 1.0)
            lowest = upper & (bound < z_top)  # the first of equal top planes wins
            top = [jnp.where(lowest, n[b, f, i], top[i]) for i in range(3)]
            z_top = jnp.where(lowest, bound, z_top)
            z_bot = jnp.where(lower, jnp.maximum(z_bot, bound), z_bot)
            sides_ok = sides_ok & (upper | lower | (rhs >= 0.0))
        higher = sides_ok & (z_top >= z_bot) & (z_top > height)  # the ground wins a tie
        normal = [jnp.where(higher, top[i], normal[i]) for i in range(3)]
        height = jnp.where(higher, z_top, height)
    return height, jnp.stack(normal, axis=-1)


def terrain_height(t: Terrain, xy: jnp.ndarray) -> jnp.ndarray:
    """Exact terrain height at horizontal points xy (..., 2): the height of `terrain_height_normal`."""
    return terrain_height_normal(t, xy)[0]


def dilate(t: Terrain, radius) -> Terrain:
    """The terrain with every box grown by a horizontal disc of ``radius`` [m], so that the height
    of ``dilate(t, r)`` at a point is the highest terrain within r of it horizontally.

    Each face plane moves out by the disc's support distance r·|n_xy| (side faces by r, a top
    face tilted by φ up by r·tan φ, a horizontal one not at all). The intersection of the moved
    half-spaces is the exact dilation along every face and a superset of it only near edges: at
    a box's vertical corners it is square instead of round (up to (√2 - 1)·r further out along
    the diagonal), and within r outside a tilted top's edges it is at most 2·r·tan φ higher
    (2.4 mm for the 3.5° pallet at r = 2 cm). So one `terrain_height` query on it answers "how
    high does the terrain reach within r", never lower than any point in the disc; the ground
    plane is unchanged.
    """
    n_xy = jnp.sqrt(t.normals[..., 0] ** 2 + t.normals[..., 1] ** 2)
    return Terrain(t.normals, t.offsets + radius * n_xy)


def _fmt(v) -> str:
    return " ".join(f"{float(x):.10g}" for x in np.atleast_1d(v))


def scene_xml(c: Course, robot: str = "hyq.xml") -> str:
    """The MJCF of a course: the HyQ model (included from ``robot``), ground, obstacles (geoms
    ``ground``, ``pallet0``, ``pallet1``, ...). `jaxsmpc.physics.sim.load` compiles it with the
    robot's file given as an asset."""

    def friction(v):
        return "" if v is None or v == c.friction else f' friction="{v:.10g} 0.005 0.0001"'

    f = f"{c.friction:.10g} 0.005 0.0001"
    boxes = "\n".join(
        f'    <geom name="pallet{i}" class="terrain" type="box" pos="{_fmt(b.center)}" '
        f'quat="{_fmt(b.quat)}" size="{_fmt(b.half_size)}" material="pallet"{friction(b.friction)}/>'
        for i, b in enumerate(c.boxes)
    )
    return f"""<!-- Scene "{c.name}" of jaxsmpc, generated from its course data (sims.scenes.scene_xml). -->
<mujoco model="hyq_{c.name}">
  <include file="{robot}"/>

  <statistic center="2 0 0.4" extent="3"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="-120" elevation="-20" offwidth="1280" offheight="720"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.6 0.65" rgb2="0.45 0.5 0.55"
             width="512" height="512" mark="edge" markrgb="0.8 0.8 0.8"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0.1"/>
    <material name="pallet" rgba="0.72 0.55 0.35 1"/>
  </asset>
  <default>
    <default class="terrain">
      <geom contype="0" conaffinity="1" condim="3" friction="{f}" group="0"
            solref="0.01 1" solimp="0.9 0.99 0.01 0.5 2"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="2 -2 4" dir="-0.3 0.3 -1" directional="true"/>
    <camera name="track" mode="trackcom" pos="0.6 -2.6 1.2" xyaxes="1 0 0 0 0.42 0.91"/>
    <geom name="ground" class="terrain" type="plane" size="0 0 0.05" material="grid"{friction(c.ground_friction)}/>
{boxes}
  </worldbody>
</mujoco>
"""
