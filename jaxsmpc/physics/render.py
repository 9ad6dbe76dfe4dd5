"""Frames of a trajectory (MuJoCo qpos per frame) and a GIF / MP4 of them (`jaxsmpc render`).

The frames are drawn by MuJoCo's offscreen renderer (on a headless machine set ``MUJOCO_GL=egl``,
or ``osmesa`` with libosmesa6 installed) from the scene's tracking camera; a GIF is written with
Pillow, an MP4 with imageio-ffmpeg where it is installed. `render_model` is the scene with HyQ's
visual meshes (`sims.hyq.visual`) in place of the simulation model's capsules: a model for drawing
only, with the simulation model's bodies, joints and qpos layout, so a simulated qpos replays on it
unchanged; the MJX model that simulates never carries the meshes.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np

from sims.hyq import constants as C
from sims.hyq import visual

MESH_RGBA = (0.72, 0.72, 0.74, 1.0)  # HyQ's aluminium-grey links


def render_model(course: str):
    """The MuJoCo model of scene ``course`` for rendering: every link of HyQ draws its visual mesh
    (the URDF's <visual>, in the link frame) instead of the capsules and box of the simulation
    model's "visual" class; bodies, joints, inertials, sites, feet and terrain are the scene's own.
    Raises FileNotFoundError naming the file when a mesh is missing (an install without the
    package data)."""
    import mujoco

    from sims import scenes

    c = scenes.course(course)  # a built-in name, a course file or a Course (raises on a bad one)
    for name in visual.MESHES:
        if not visual.mesh_path(name).is_file():
            raise FileNotFoundError(f"HyQ visual mesh {visual.mesh_path(name)} is missing (reinstall jaxsmpc)")
    spec = mujoco.MjSpec.from_string(scenes.scene_xml(c), include={"hyq.xml": C.model_path("hyq").read_bytes()})
    stand_ins = [g for g in spec.geoms if g.classname.name == "visual"]
    for name in visual.MESHES:
        mesh = spec.add_mesh(name=f"hyq_{name}", file=str(visual.mesh_path(name)))
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL  # massless, and open surfaces compile
    for body, (name, roll) in visual.VISUALS.items():
        quat = np.zeros(4)
        mujoco.mju_euler2Quat(quat, np.array([roll, 0.0, 0.0]), "XYZ")
        spec.body(body).add_geom(
            name=f"{body}_mesh",
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=f"hyq_{name}",
            quat=quat,
            contype=0,
            conaffinity=0,
            group=1,
            density=0.0,
            rgba=MESH_RGBA,
        )
    for g in stand_ins:
        spec.delete(g)
    return spec.compile()


def render_frames(
    mj_model, qpos: np.ndarray, width: int = 640, height: int = 360, camera: str = "track", every: int = 1
) -> list[np.ndarray]:
    """RGB frames (H, W, 3) uint8 of the qpos rows (T, nq), one frame every ``every`` rows."""
    import mujoco

    data = mujoco.MjData(mj_model)
    renderer = mujoco.Renderer(mj_model, height=height, width=width)
    frames = []
    try:
        for q in qpos[::every]:
            data.qpos[:] = q
            mujoco.mj_forward(mj_model, data)
            renderer.update_scene(data, camera=camera)
            frames.append(np.array(renderer.render()))
    finally:
        renderer.close()
    return frames


def write_gif(frames: list[np.ndarray], path: str | os.PathLike, fps: float) -> None:
    """Write RGB frames as an animated GIF (Pillow)."""
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0)


def write_video(frames: list[np.ndarray], path: str | os.PathLike, fps: float) -> str:
    """Write frames to ``path``: .gif via Pillow, .mp4 via imageio-ffmpeg. Returns the path written."""
    path = pathlib.Path(path)
    if path.suffix.lower() == ".gif":
        write_gif(frames, path, fps)
        return str(path)
    if path.suffix.lower() == ".mp4":
        try:
            import imageio.v2 as imageio
        except ImportError as e:
            raise SystemExit("writing .mp4 needs imageio with imageio-ffmpeg; use a .gif path instead") from e
        imageio.mimwrite(path, frames, fps=fps)
        return str(path)
    raise SystemExit(f"--out {path}: the file name must end in .gif or .mp4")
