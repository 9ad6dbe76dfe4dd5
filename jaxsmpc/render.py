"""`jaxsmpc render`: a GIF (or MP4 where imageio-ffmpeg is installed) of one closed-loop trial.

The trial runs in the jitted closed loop (`jaxsmpc.closed_loop`), which records the MuJoCo qpos at
every MPC tick (25 Hz); the frames are drawn by MuJoCo's offscreen renderer (on a headless
machine set ``MUJOCO_GL=egl``, or ``osmesa`` with libosmesa6 installed) from the scene's
tracking camera. A GIF is written with Pillow.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np

from jaxsmpc.logs import Outcome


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


def add_arguments(parser) -> None:
    from jaxsmpc import mpc, sim

    parser.add_argument("--course", default="pallets", choices=sim.SCENES, help="scene (default pallets)")
    parser.add_argument("--preset", default="MPC", choices=list(mpc.PRESETS), help="controller preset")
    parser.add_argument("--start-phase", type=float, default=0.0, help="gait phase at the start, [0, 1)")
    parser.add_argument("--seed", type=int, default=0, help="trial seed")
    parser.add_argument("--duration", type=float, default=45.0, help="time limit [s]")
    parser.add_argument("--out", default="results/trial.gif", help="output file (.gif, or .mp4 with imageio-ffmpeg)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--fps", type=float, default=12.5, help="frames per second of the video")


def main(args) -> int:
    import jax

    from jaxsmpc import closed_loop as cl

    if not 0.0 <= args.start_phase < 1.0:
        raise SystemExit(f"--start-phase = {args.start_phase}: must be in [0, 1)")
    if not (16 <= args.width <= 1280 and 16 <= args.height <= 720):
        raise SystemExit("--width/--height: must be within 16..1280 x 16..720 (the scene's offscreen buffer)")
    if not 1.0 <= args.fps <= 25.0:
        raise SystemExit(f"--fps = {args.fps}: must be in [1, 25] (frames are recorded at 25 Hz)")
    os.environ.setdefault("MUJOCO_GL", "egl")
    cfg = cl.LoopConfig(course=args.course, duration=args.duration)
    cols = {"preset": np.array([args.preset]), "start_phase": np.array([args.start_phase]),
            "seed": np.array([args.seed]), "course": np.array([args.course])}  # fmt: skip
    log, diag = cl.run_batch(cfg, cols, diagnostics=True)
    jax.block_until_ready(log)
    n = int(np.asarray(log.valid)[0].sum())
    qpos = np.asarray(diag.qpos)[0, :n]
    _, mj_model, _, _ = cl._program(cfg, True)
    every = max(1, int(round(25.0 / args.fps)))
    frames = render_frames(mj_model, qpos, args.width, args.height, every=every)
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    path = write_video(frames, args.out, fps=25.0 / every)
    out = Outcome(int(np.asarray(log.outcome)[0])).name
    print(f"{path}: {len(frames)} frames, trial {args.preset} start phase {args.start_phase:g} seed {args.seed}: "
          f"{out} at {float(np.asarray(log.outcome_time)[0]):.2f} s, distance {float(np.asarray(log.distance)[0]):.2f} m")
    return 0
