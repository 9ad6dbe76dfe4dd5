"""Names and numbers of the HyQ model (sims/hyq/hyq.xml) that controllers, IK and the MPC import.

Order everywhere is legs LF, RF, LH, RH and, within a leg, joints HAA, HFE, KFE; a 12-vector of
joint angles, velocities or torques is ``[LF_HAA, LF_HFE, LF_KFE, RF_HAA, ..., RH_KFE]``. This is
also the order of the MJCF bodies, so ``qpos[7:19]``, ``qvel[6:18]`` and the actuators follow it.

All numbers come from ``hyq_no_sensors.urdf`` (example-robot-data 6.0.0) and ``hyq.srdf`` next to
this file; the tests check them against those files.
"""

from __future__ import annotations

import importlib.resources
import pathlib

import numpy as np

LEGS: tuple[str, ...] = ("LF", "RF", "LH", "RH")
JOINT_KINDS: tuple[str, ...] = ("HAA", "HFE", "KFE")
NUM_LEGS = 4
NUM_JOINTS = 12

# Per leg, the MJCF/URDF joint names in HAA, HFE, KFE order.
LEG_JOINTS: dict[str, tuple[str, str, str]] = {
    leg: tuple(f"{leg.lower()}_{k.lower()}_joint" for k in JOINT_KINDS) for leg in LEGS
}
JOINT_NAMES: tuple[str, ...] = tuple(j for leg in LEGS for j in LEG_JOINTS[leg])
ACTUATOR_NAMES: tuple[str, ...] = tuple(f"{leg.lower()}_{k.lower()}" for leg in LEGS for k in JOINT_KINDS)
ROOT_JOINT = "root"  # free joint of the trunk: qpos[0:7] = (x, y, z, qw, qx, qy, qz)

TRUNK_BODY = "trunk"
LEG_BODIES: dict[str, tuple[str, str, str]] = {
    leg: (f"{leg.lower()}_hipassembly", f"{leg.lower()}_upperleg", f"{leg.lower()}_lowerleg") for leg in LEGS
}
FOOT_SITES: tuple[str, ...] = tuple(f"{leg.lower()}_foot" for leg in LEGS)  # sphere centres
FOOT_GEOMS: tuple[str, ...] = tuple(f"{leg.lower()}_foot" for leg in LEGS)  # collision spheres
SHIN_GEOMS: tuple[str, ...] = tuple(
    f"{leg.lower()}_shin" for leg in LEGS
)  # collide (SimConfig.shin_collisions); strikes counted
TRUNK_GEOM = "trunk"  # capsule, fall detector (never collides)
NON_FOOT_GEOMS: tuple[str, ...] = (TRUNK_GEOM, *SHIN_GEOMS)
IMU_SITE = "imu"
TRUNK_SITE = "trunk"  # trunk (base) frame origin

# Standing pose "standing" of hyq.srdf, in JOINT_NAMES order. The SRDF's root height 0.5775 m puts
# the foot sphere centres on the ground; jaxsmpc.physics.sim.reset lifts the trunk so the spheres touch it.
STAND_JOINT_POSE = np.array([-0.2, 0.75, -1.5, -0.2, 0.75, -1.5, -0.2, -0.75, 1.5, -0.2, -0.75, 1.5])
SRDF_STAND_ROOT_HEIGHT = 0.5775

# Geometry (trunk frame, metres). HAA joint origins; link lengths HAA->HFE, HFE->KFE, KFE->foot.
HIP_POSITIONS = np.array([[0.3735, 0.207, 0.0], [0.3735, -0.207, 0.0], [-0.3735, 0.207, 0.0], [-0.3735, -0.207, 0.0]])
LINK_LENGTHS = np.array([0.08, 0.35, 0.346])
FOOT_RADIUS = 0.02175

# Joint limits (rad) in JOINT_NAMES order; torque 150 N·m and speed 12 rad/s for every joint.
_FRONT = [(-1.2217304764, 0.436332312999), (-0.872664625997, 1.2217304764), (-2.44346095279, -0.349065850399)]
_HIND = [(-1.2217304764, 0.436332312999), (-1.2217304764, 0.872664625997), (0.349065850399, 2.44346095279)]
JOINT_RANGE = np.array(_FRONT + _FRONT + _HIND + _HIND)
TORQUE_LIMIT = 150.0
VELOCITY_LIMIT = 12.0

# Masses (kg).
TRUNK_MASS = 60.96
IMU_MASS = 0.018
LINK_MASSES = np.array([2.93, 2.638, 0.881])  # hip assembly, upper leg, lower leg
LEG_MASS = float(LINK_MASSES.sum())  # 6.449
TOTAL_MASS = TRUNK_MASS + IMU_MASS + NUM_LEGS * LEG_MASS  # 86.774
# Trunk inertia about its COM in the trunk frame (eq 85) and the COM offset.
TRUNK_INERTIA = np.array(
    [[1.5725937, 0.028375, -0.203139], [0.028375, 8.5015928, -0.004462], [-0.203139, -0.004462, 9.1954911]]
)
TRUNK_COM = np.array([0.056, 0.0215, 0.00358])

GRAVITY = 9.81


def model_path(name: str = "hyq") -> pathlib.Path:
    """Path of the robot's MJCF file shipped with the package: ``model_path("hyq")``, the robot alone
    (no ground). Scenes are generated from their course data (`sims.scenes.scene_xml`,
    `jaxsmpc.physics.sim.load`). Works from a source checkout and after a non-editable install
    (the XML files are package data).
    """
    if name != "hyq":
        raise ValueError(f"model name {name!r}: no such MJCF file; only 'hyq' (scenes come from course data)")
    path = pathlib.Path(str(importlib.resources.files("sims") / "hyq" / "hyq.xml"))
    return path


def leg_slice(leg: int | str) -> slice:
    """Slice of a 12-vector (joint order above) that belongs to one leg (index 0..3 or 'LF'..)."""
    i = LEGS.index(leg) if isinstance(leg, str) else int(leg)
    return slice(3 * i, 3 * i + 3)
