"""The HyQ MJCF (sims/hyq/hyq.xml) against the facts of the upstream URDF and SRDF."""

import math
import pathlib
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from sims.hyq import constants as C

HERE = pathlib.Path(C.__file__).parent
URDF = ET.parse(HERE / "hyq_no_sensors.urdf").getroot()
SRDF = ET.parse(HERE / "hyq.srdf").getroot()


def _vec(s):
    return np.array([float(x) for x in s.split()])


def _rpy(rpy):
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx  # URDF: fixed-axis roll, pitch, yaw


def _joint(name):
    j = URDF.find(f"joint[@name='{name}']")
    o = j.find("origin")
    return j, _vec(o.get("xyz")), _vec(o.get("rpy"))


def _link_inertial(name):
    i = URDF.find(f"link[@name='{name}']/inertial")
    a = i.find("inertia").attrib
    f = {k: float(v) for k, v in a.items()}
    inertia = np.array(
        [
            [f["ixx"], f["ixy"], f["ixz"]],
            [f["ixy"], f["iyy"], f["iyz"]],
            [f["ixz"], f["iyz"], f["izz"]],
        ]
    )
    o = i.find("origin")
    com = _vec(o.get("xyz")) if o is not None else np.zeros(3)
    return float(i.find("mass").get("value")), com, inertia


def urdf_foot_fk(leg: str, q: np.ndarray) -> np.ndarray:
    """Foot centre in the trunk frame from the URDF joint chain (an independent FK)."""
    T = np.eye(4)
    for name, angle in zip(
        [f"{leg}_haa_joint", f"{leg}_hfe_joint", f"{leg}_kfe_joint", f"{leg}_foot_joint"], [*q, 0.0]
    ):
        j, xyz, rpy = _joint(name)
        A = np.eye(4)
        A[:3, :3], A[:3, 3] = _rpy(rpy), xyz
        if j.get("type") == "revolute":
            axis = _vec(j.find("axis").get("xyz"))
            assert np.allclose(axis, [0, 0, 1])
            Rj = np.eye(4)
            Rj[:3, :3] = _rpy([0, 0, angle])
            A = A @ Rj
        T = T @ A
    return T[:3, 3]


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(C.model_path("hyq")))


def _body_inertia_matrix(m, b):
    q = m.body_iquat[b]
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q)
    R = R.reshape(3, 3)
    return R @ np.diag(m.body_inertia[b]) @ R.T


def test_total_mass(model):
    urdf_total = sum(
        float(l.find("inertial/mass").get("value")) for l in URDF.findall("link") if l.find("inertial") is not None
    )
    assert abs(model.body_mass.sum() - 86.77) < 0.02
    assert abs(model.body_mass.sum() - urdf_total) < 1e-4
    assert abs(C.TOTAL_MASS - model.body_mass.sum()) < 1e-9


def test_trunk_inertia_is_eq85(model):
    b = model.body("trunk").id
    eq85 = np.array([[1.5726, 0.0284, -0.2031], [0.02838, 8.5016, -0.0045], [-0.20314, -0.0045, 9.1955]])
    inertia = _body_inertia_matrix(model, b)
    np.testing.assert_allclose(inertia, eq85, atol=6e-4)  # eq 85 is printed to 4-5 digits
    mass, com, urdf_inertia = _link_inertial("trunk")
    np.testing.assert_allclose(inertia, urdf_inertia, atol=1e-9)
    np.testing.assert_allclose(inertia, C.TRUNK_INERTIA, atol=1e-9)
    assert model.body_mass[b] == pytest.approx(60.96)
    np.testing.assert_allclose(model.body_ipos[b], com)
    np.testing.assert_allclose(C.TRUNK_COM, com)


@pytest.mark.parametrize("leg", [l.lower() for l in C.LEGS])
def test_leg_links_match_urdf(model, leg):
    for link, expected_mass in zip(["hipassembly", "upperleg", "lowerleg"], C.LINK_MASSES):
        mass, com, inertia = _link_inertial(f"{leg}_{link}")
        b = model.body(f"{leg}_{link}").id
        assert model.body_mass[b] == pytest.approx(mass, abs=1e-12) == pytest.approx(expected_mass)
        np.testing.assert_allclose(model.body_ipos[b], com, atol=1e-12)
        np.testing.assert_allclose(_body_inertia_matrix(model, b), inertia, atol=1e-9)


def test_joints_actuators_and_order(model):
    names = [model.joint(i).name for i in range(1, model.njnt)]
    assert names == list(C.JOINT_NAMES)
    assert model.joint(0).name == C.ROOT_JOINT and model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    for i, name in enumerate(C.JOINT_NAMES):
        lim = URDF.find(f"joint[@name='{name}']/limit")
        np.testing.assert_allclose(model.jnt_range[i + 1], [float(lim.get("lower")), float(lim.get("upper"))])
        np.testing.assert_allclose(C.JOINT_RANGE[i], model.jnt_range[i + 1])
        assert float(lim.get("effort")) == C.TORQUE_LIMIT
        assert float(lim.get("velocity")) == C.VELOCITY_LIMIT
        assert model.jnt_qposadr[i + 1] == 7 + i and model.jnt_dofadr[i + 1] == 6 + i
    assert [model.actuator(i).name for i in range(model.nu)] == list(C.ACTUATOR_NAMES)
    for i in range(model.nu):
        assert model.actuator_trnid[i, 0] == i + 1  # actuator i drives joint i (after the root)
        np.testing.assert_allclose(model.actuator_ctrlrange[i], [-150, 150])
        assert model.actuator_gear[i, 0] == 1.0


def test_hips_and_link_lengths(model):
    for i, leg in enumerate(C.LEGS):
        l = leg.lower()
        _, haa_xyz, _ = _joint(f"{l}_haa_joint")
        np.testing.assert_allclose(model.body(f"{l}_hipassembly").pos, haa_xyz)
        np.testing.assert_allclose(C.HIP_POSITIONS[i], haa_xyz)
        lengths = [
            np.linalg.norm(_joint(f"{l}_hfe_joint")[1]),
            np.linalg.norm(_joint(f"{l}_kfe_joint")[1]),
            np.linalg.norm(_joint(f"{l}_foot_joint")[1]),
        ]
        np.testing.assert_allclose(lengths, C.LINK_LENGTHS)
        np.testing.assert_allclose(np.linalg.norm(model.body(f"{l}_upperleg").pos), C.LINK_LENGTHS[0])
        np.testing.assert_allclose(np.linalg.norm(model.body(f"{l}_lowerleg").pos), C.LINK_LENGTHS[1])
        np.testing.assert_allclose(np.linalg.norm(model.site(f"{l}_foot").pos), C.LINK_LENGTHS[2])
    np.testing.assert_allclose(np.abs(C.HIP_POSITIONS[:, :2]), [[0.3735, 0.207]] * 4)


def _mj_feet(model, q):
    d = mujoco.MjData(model)
    d.qpos[:7] = [0, 0, 0, 1, 0, 0, 0]
    d.qpos[7:] = q
    mujoco.mj_kinematics(model, d)
    return np.array([d.site(s).xpos.copy() for s in C.FOOT_SITES])


def test_foot_positions_match_urdf_fk(model):
    zero = _mj_feet(model, np.zeros(12))
    for i, leg in enumerate(C.LEGS):
        np.testing.assert_allclose(zero[i], urdf_foot_fk(leg.lower(), np.zeros(3)), atol=1e-9)
    # zero pose: legs straight down from the hips
    np.testing.assert_allclose(zero[:, :2], C.HIP_POSITIONS[:, :2], atol=1e-9)
    np.testing.assert_allclose(zero[:, 2], -C.LINK_LENGTHS.sum(), atol=1e-9)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(C.JOINT_RANGE[:, 0], C.JOINT_RANGE[:, 1])
        feet = _mj_feet(model, q)
        for i, leg in enumerate(C.LEGS):
            np.testing.assert_allclose(feet[i], urdf_foot_fk(leg.lower(), q[3 * i : 3 * i + 3]), atol=1e-9)


def test_standing_pose_from_srdf(model):
    state = SRDF.find("group_state[@name='standing']")
    values = {j.get("name"): j.get("value") for j in state.findall("joint")}
    q = np.array([float(values[n]) for n in C.JOINT_NAMES])
    np.testing.assert_allclose(C.STAND_JOINT_POSE, q)
    assert float(values["root_joint"].split()[2]) == C.SRDF_STAND_ROOT_HEIGHT
    feet = _mj_feet(model, q)
    # the SRDF root height puts the foot centres on the ground
    np.testing.assert_allclose(feet[:, 2] + C.SRDF_STAND_ROOT_HEIGHT, 0.0, atol=1e-4)


def test_collision_geoms(model):
    colliding = [i for i in range(model.ngeom) if model.geom_contype[i] or model.geom_conaffinity[i]]
    names = sorted(model.geom(i).name for i in colliding)
    assert names == sorted(C.FOOT_GEOMS)  # only the feet collide
    for i in colliding:
        # robot geoms never collide with each other: contype 1, conaffinity 0
        assert model.geom_contype[i] == 1 and model.geom_conaffinity[i] == 0
        assert int(model.geom_type[i]) == mujoco.mjtGeom.mjGEOM_SPHERE
    for name in C.NON_FOOT_GEOMS:  # fall detectors: capsules checked by geometry, never collided
        g = model.geom(name)
        assert int(g.type[0]) == mujoco.mjtGeom.mjGEOM_CAPSULE
        assert model.geom_contype[g.id] == 0 and model.geom_conaffinity[g.id] == 0
    for name in C.FOOT_GEOMS:
        g = model.geom(name)
        assert int(g.type[0]) == mujoco.mjtGeom.mjGEOM_SPHERE and g.size[0] == C.FOOT_RADIUS
        assert model.geom_condim[g.id] == 3
        np.testing.assert_allclose(g.pos, model.site(name).pos)
    urdf_r = float(URDF.find("link[@name='lf_foot']/collision/geometry/sphere").get("radius"))
    assert urdf_r == C.FOOT_RADIUS


def test_model_path_resolves_all_files():
    assert C.model_path("hyq").is_file()
    for name in ("nope", "pallets"):  # scenes are generated from their course data
        with pytest.raises(ValueError, match="model name"):
            C.model_path(name)
