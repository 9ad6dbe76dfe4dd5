"""Frames of a trajectory (MuJoCo qpos per frame) and a GIF / MP4 of them (`jaxsmpc render`).

The frames are drawn by MuJoCo's offscreen renderer (on a headless machine set ``MUJOCO_GL=egl``,
or ``osmesa`` with libosmesa6 installed) from the scene's tracking camera; a GIF is written with
Pillow, an MP4 with imageio-ffmpeg where it is installed.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np



def render_frames(mj_model, qpos: np.ndarray, width: int = 640, height: int = 360, camera: str = "track",
                  every: int = 1) -> list[np.ndarray]:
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
