"""`jaxsmpc render`: one closed-loop trial to a GIF (or MP4)."""

from __future__ import annotations

from jaxsmpc.mpc import PRESETS
from sims.scenes import COURSES, CourseError, load_spec


def add_arguments(parser) -> None:
    parser.add_argument(
        "--course",
        default="pallets",
        help=f"a built-in course ({', '.join(COURSES)}) or a course file *.toml (default pallets)",
    )
    parser.add_argument("--preset", default="MPC", choices=list(PRESETS), help="controller preset")
    parser.add_argument("--start-phase", type=float, default=0.0, help="gait phase at the start, [0, 1)")
    parser.add_argument("--seed", type=int, default=0, help="trial seed")
    parser.add_argument("--duration", type=float, default=None, help="time limit [s] (default 45, or the study's)")
    parser.add_argument(
        "--from",
        dest="study",
        metavar="DIR",
        default=None,
        help="replay a trial of a sweep's results folder: its settings, seed, start phase and [loop] "
        "(with --setting and --trial; --course/--preset/--start-phase/--seed are then ignored)",
    )
    parser.add_argument("--setting", type=int, default=0, help="with --from: the trial row's setting_id")
    parser.add_argument("--trial", type=int, default=0, help="with --from: the trial row's trial")
    parser.add_argument("--out", default="results/trial.gif", help="output file (.gif, or .mp4 with imageio-ffmpeg)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--fps", type=float, default=12.5, help="frames per second of the video")
    parser.add_argument(
        "--capsules",
        action="store_true",
        help="draw the simulation model (capsules and box) instead of HyQ's visual meshes",
    )


def main(args) -> int:
    import jax

    import os
    import pathlib
    import sys

    import numpy as np

    from jaxsmpc import control
    from jaxsmpc.control.logs import Outcome
    from jaxsmpc.evaluator import run_trials
    from jaxsmpc.evaluator.draws import course_of
    from jaxsmpc.evaluator.schema import course_key
    from jaxsmpc.physics import sim
    from jaxsmpc.physics.render import render_frames, render_model, write_video

    if not 0.0 <= args.start_phase < 1.0:
        raise SystemExit(f"--start-phase = {args.start_phase}: must be in [0, 1)")
    if not (16 <= args.width <= 1280 and 16 <= args.height <= 720):
        raise SystemExit("--width/--height: must be within 16..1280 x 16..720 (the scene's offscreen buffer)")
    if not 1.0 <= args.fps <= 25.0:
        raise SystemExit(f"--fps = {args.fps}: must be in [1, 25] (frames are recorded at 25 Hz)")
    if not args.study:
        try:
            load_spec(args.course)
        except CourseError as e:
            raise SystemExit(f"--course: {e}") from None
    os.environ.setdefault("MUJOCO_GL", "egl")
    if args.study:
        cfg, cols = study_trial(args.study, args.setting, args.trial, args.duration)
        what = f"{args.study} setting {args.setting} trial {args.trial}"
    else:
        cfg = control.LoopConfig(course=args.course, duration=args.duration or 45.0)
        cols = {
            "preset": np.array([args.preset]),
            "start_phase": np.array([args.start_phase]),
            "seed": np.array([args.seed]),
            "course": np.array([args.course]),
        }
        what = f"trial {args.preset} start phase {args.start_phase:g} seed {args.seed}"
    log, diag = run_trials(cfg, cols, diagnostics=True)
    jax.block_until_ready(log)
    n = int(np.asarray(log.valid)[0].sum())
    qpos = np.asarray(diag.qpos)[0, :n]
    # the model of the trial's own course (drawn from its seed where the course has ranges)
    course, _ = course_of({"course": course_key("course", str(cols["course"][0])), "seed": int(cols["seed"][0])})
    mj_model = None
    if not args.capsules:
        try:
            mj_model = render_model(course)
        except FileNotFoundError as e:
            print(f"{e}; drawing the simulation model's capsules instead", file=sys.stderr)
    if mj_model is None:
        mj_model = sim.load(course, cfg.sim)[0]
    every = max(1, int(round(25.0 / args.fps)))
    frames = render_frames(mj_model, qpos, args.width, args.height, every=every)
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    path = write_video(frames, args.out, fps=25.0 / every)
    out = Outcome(int(np.asarray(log.outcome)[0])).name
    print(
        f"{path}: {len(frames)} frames, {what} ({cols['preset'][0]}): "
        f"{out} at {float(np.asarray(log.outcome_time)[0]):.2f} s, distance {float(np.asarray(log.distance)[0]):.2f} m"
    )
    return 0


def study_trial(folder: str, setting: int, trial: int, duration: float | None):
    """(LoopConfig, columns) of one trial row of a sweep's results folder, as the sweep ran it."""
    import dataclasses
    from pathlib import Path

    from jaxsmpc.evaluator import results
    from jaxsmpc.evaluator.study import columns_of, loop_config, trial_of

    cfg_path = Path(folder) / results.CONFIG_FILE
    if not cfg_path.is_file():
        raise SystemExit(f"--from {folder}: no {results.CONFIG_FILE} (not a folder written by jaxsmpc sweep)")
    study = results.read_json(cfg_path)
    n_set, n_trial = len(study["settings"]), int(study["trials"])
    if not 0 <= setting < n_set:
        raise SystemExit(f"--setting = {setting}: the study has setting_id 0..{n_set - 1}")
    if not 0 <= trial < n_trial:
        raise SystemExit(f"--trial = {trial}: the study has trials 0..{n_trial - 1}")
    row = trial_of(study["settings"][setting], trial, n_trial)
    cfg = loop_config(study.get("loop", {}), row["course"])
    if duration is not None:
        cfg = dataclasses.replace(cfg, duration=duration)
    return cfg, columns_of([row])
