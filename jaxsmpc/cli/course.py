"""`jaxsmpc course`: each controller preset on a course; counts the trials that reach the goal."""

from __future__ import annotations

from typing import Any

import numpy as np

from jaxsmpc.control.logs import Outcome, TickLog
from jaxsmpc.mpc import PRESETS
from sims.scenes import COURSES, CourseError, load_spec


def course_settings(presets, trials: int, course: str, speed: float = 0.15) -> dict[str, np.ndarray]:
    """Columns for ``trials`` trials of each preset, differing by start phase (k / trials) and seed."""
    presets = list(presets)
    phase = np.arange(trials) / trials
    return {
        "preset": np.repeat(np.array(presets), trials),
        "start_phase": np.tile(phase, len(presets)),
        "seed": np.tile(np.arange(trials), len(presets)),
        "speed": np.full(len(presets) * trials, speed),
        "course": np.full(len(presets) * trials, course),
    }


def goal_table(log: TickLog, presets, trials: int) -> list[dict[str, Any]]:
    """Per preset: counts of each outcome, mean time to the goal, mean distance."""
    out = np.asarray(log.outcome).reshape(len(presets), trials)
    tt = np.asarray(log.outcome_time).reshape(len(presets), trials)
    dist = np.asarray(log.distance).reshape(len(presets), trials)
    rows = []
    for i, name in enumerate(presets):
        goal = out[i] == Outcome.GOAL
        rows.append(
            dict(
                preset=name,
                trials=trials,
                goal=int(goal.sum()),
                fall=int((out[i] == Outcome.FALL).sum()),
                timeout=int((out[i] == Outcome.TIMEOUT).sum()),
                non_finite=int((out[i] == Outcome.NON_FINITE).sum()),
                goal_time=float(tt[i][goal].mean()) if goal.any() else float("nan"),
                distance=float(dist[i].mean()),
                fall_times=[round(float(x), 2) for x in tt[i][out[i] == Outcome.FALL]],
            )
        )
    return rows


def add_arguments(parser) -> None:
    parser.add_argument(
        "--course",
        default="pallets",
        help=f"a built-in course ({', '.join(COURSES)}) or a course file *.toml (default pallets)",
    )
    parser.add_argument("--trials", type=int, default=10, help="trials per preset (start phases k/trials)")
    parser.add_argument(
        "--presets", default=",".join(list(PRESETS)), help="comma-separated controller presets (default: all six)"
    )
    parser.add_argument("--duration", type=float, default=45.0, help="time limit per trial [s]")
    parser.add_argument("--speed", type=float, default=0.15, help="forward speed command [m/s]")


def main(args) -> int:
    import time

    import jax

    from jaxsmpc.control import LoopConfig
    from jaxsmpc.evaluator import run_trials

    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    for p in presets:
        if p not in list(PRESETS):
            raise SystemExit(f"--presets: unknown preset {p!r}; allowed: {', '.join(list(PRESETS))}")
    try:
        load_spec(args.course)
    except CourseError as e:
        raise SystemExit(f"--course: {e}") from None
    if not 1 <= args.trials <= 10000:
        raise SystemExit(f"--trials = {args.trials}: must be in 1..10000")
    cfg = LoopConfig(course=args.course, duration=args.duration)
    cols = course_settings(presets, args.trials, args.course, args.speed)
    t0 = time.perf_counter()
    log = run_trials(cfg, cols)
    jax.block_until_ready(log)
    wall = time.perf_counter() - t0
    print(
        f"course {load_spec(args.course).name}: {len(presets)} presets x {args.trials} trials, {args.duration:g} s limit, "
        f"speed {args.speed:g} m/s; {wall:.1f} s wall (compile included) on {jax.default_backend()}"
    )
    print(
        f"{'preset':8s} {'goal':>6s} {'fall':>5s} {'timeout':>8s} {'nan':>4s} {'t_goal[s]':>10s} {'dist[m]':>8s}  fall times"
    )
    for r in goal_table(log, presets, args.trials):
        print(
            f"{r['preset']:8s} {r['goal']:>3d}/{r['trials']:<2d} {r['fall']:>5d} {r['timeout']:>8d} {r['non_finite']:>4d} "
            f"{r['goal_time']:>10.2f} {r['distance']:>8.2f}  {r['fall_times']}"
        )
    return 0
