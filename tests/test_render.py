"""The render model (`jaxsmpc.physics.render.render_model`): HyQ's visual meshes on the right links,
the simulation model's kinematics and qpos layout, and no mesh in the model that simulates."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.spatial import cKDTree

from jaxsmpc.physics import sim
from jaxsmpc.physics.render import render_model
from sims.hyq import constants as C
from sims.hyq import visual

ROOT = Path(__file__).resolve().parents[1]
URDF = ROOT / "sims" / "hyq" / "hyq_no_sensors.urdf"


@pytest.fixture(scope="module")
def models():
    return render_model("pallets"), sim.load("pallets")[0]


def test_visuals_are_the_urdfs():
    """Every link's mesh and visual origin in `sims.hyq.visual.VISUALS` are those of the URDF."""
    urdf = {}
    for link in ET.parse(URDF).getroot().iter("link"):
        for vis in link.iter("visual"):
            mesh = vis.find("geometry/mesh")
            if mesh is None:
                continue
            origin = vis.find("origin")
            xyz = np.array((origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split(), float)
            rpy = np.array((origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split(), float)
            assert np.all(xyz == 0) and np.all(rpy[1:] == 0), link.get("name")
            assert mesh.get("scale", "1 1 1") == "1 1 1"
            urdf[link.get("name")] = (Path(mesh.get("filename")).stem, float(rpy[0]))
    assert set(urdf) == set(visual.VISUALS)
    for body, (name, roll) in visual.VISUALS.items():
        assert urdf[body][0] == name and urdf[body][1] == pytest.approx(roll, abs=1e-9), body


def test_render_model_has_the_simulation_models_joints_and_bodies(models):
    rm, sm = models
    assert rm.nq == sm.nq and rm.nv == sm.nv and rm.nbody == sm.nbody
    for j in range(sm.njnt):
        assert rm.joint(j).name == sm.joint(j).name
        assert rm.jnt_qposadr[j] == sm.jnt_qposadr[j] and rm.jnt_type[j] == sm.jnt_type[j]
    np.testing.assert_array_equal(rm.body_mass, sm.body_mass)
    assert [rm.site(i).name for i in range(rm.nsite)] == [sm.site(i).name for i in range(sm.nsite)]
    for g in (*C.FOOT_GEOMS, *C.NON_FOOT_GEOMS, "ground"):
        assert rm.geom(g).type == sm.geom(g).type


def test_the_simulation_model_carries_no_mesh():
    mj_model, m = sim.load("pallets")
    assert mj_model.nmesh == 0 and not np.any(mj_model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    assert m.nmesh == 0


def test_meshes_sit_on_their_links_as_the_simulation_model_moves(models):
    """At random poses, every mesh vertex of the render model lies where the simulation model's
    link frame (with the URDF's visual origin) puts the STL's vertex."""
    rm, sm = models
    rng = np.random.default_rng(3)
    rd, sd = mujoco.MjData(rm), mujoco.MjData(sm)
    stl = {
        n: np.unique(visual.read_stl(visual.mesh_path(n)).reshape(-1, 3).astype(np.float32), axis=0)
        for n in visual.MESHES
    }
    for _ in range(3):
        q = sm.qpos0.copy()
        q[:3] = rng.uniform([-1, -1, 0.4], [1, 1, 0.7])
        quat = rng.normal(size=4)
        q[3:7] = quat / np.linalg.norm(quat)
        q[7:] = rng.uniform(C.JOINT_RANGE[:, 0], C.JOINT_RANGE[:, 1])
        rd.qpos[:], sd.qpos[:] = q, q
        mujoco.mj_kinematics(rm, rd)
        mujoco.mj_kinematics(sm, sd)
        for body, (name, roll) in visual.VISUALS.items():
            g = rm.geom(f"{body}_mesh")
            mid = int(g.dataid[0])
            a, n = rm.mesh_vertadr[mid], rm.mesh_vertnum[mid]
            got = rm.mesh_vert[a : a + n] @ rd.geom_xmat[g.id].reshape(3, 3).T + rd.geom_xpos[g.id]
            b = sm.body(body).id
            r_vis = np.array([[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]])
            want = stl[name] @ (sd.xmat[b].reshape(3, 3) @ r_vis).T + sd.xpos[b]
            assert len(got) == len(want), body
            assert cKDTree(want).query(got)[0].max() < 1e-5, body
            assert cKDTree(got).query(want)[0].max() < 1e-5, body


def test_lower_leg_meshes_reach_the_feet(models):
    """The lower-leg mesh ends at the foot sphere (the mesh is the link's, not its neighbour's)."""
    rm, _ = models
    d = mujoco.MjData(rm)
    d.qpos[7:] = C.STAND_JOINT_POSE
    mujoco.mj_kinematics(rm, d)
    for leg, site in zip(C.LEGS, C.FOOT_SITES, strict=True):
        g = rm.geom(f"{C.LEG_BODIES[leg][2]}_mesh")
        mid = int(g.dataid[0])
        v = rm.mesh_vert[rm.mesh_vertadr[mid] : rm.mesh_vertadr[mid] + rm.mesh_vertnum[mid]]
        world = v @ d.geom_xmat[g.id].reshape(3, 3).T + d.geom_xpos[g.id]
        lowest = world[np.argmin(world[:, 2])]
        assert np.linalg.norm(lowest - d.site_xpos[rm.site(site).id]) < 1.5 * C.FOOT_RADIUS, leg


_RENDER = """
import json, sys
import mujoco, numpy as np
from jaxsmpc.physics.render import render_model, render_frames
from sims.hyq import constants as C
try:
    m = render_model("flat")
    r = mujoco.Renderer(m, height=90, width=160)
except Exception as e:
    print(json.dumps({"skip": f"{type(e).__name__}: {e}"})); sys.exit(0)
d = mujoco.MjData(m)
d.qpos[2] = 0.58; d.qpos[7:] = C.STAND_JOINT_POSE
mujoco.mj_forward(m, d)
hidden = mujoco.MjvOption(); hidden.geomgroup[1] = 0
r.update_scene(d, camera="track"); full = r.render().copy()
r.update_scene(d, camera="track", scene_option=hidden); bare = r.render().copy()
frame = render_frames(m, d.qpos[None].copy(), 160, 90)[0]
mesh_px = np.any(full != bare, axis=2)
ys, xs = np.nonzero(mesh_px)
print(json.dumps({"shape": list(frame.shape), "same": bool(np.array_equal(frame, full)),
                  "fraction": float(mesh_px.mean()), "centre": [float(xs.mean()) / 160, float(ys.mean()) / 90]}))
"""


def test_a_frame_of_the_render_model_draws_the_meshes():
    """Offscreen (EGL) in a fresh process; skipped where this machine cannot render."""
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu"}
    p = subprocess.run([sys.executable, "-c", _RENDER], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    if "skip" in out:
        pytest.skip(f"no offscreen rendering here ({out['skip']})")
    assert out["shape"] == [90, 160, 3] and out["same"]
    assert 0.03 < out["fraction"] < 0.5, out  # the robot covers part of the frame, not all of it
    assert 0.25 < out["centre"][0] < 0.75 and 0.1 < out["centre"][1] < 0.8, out  # the tracking camera's view
