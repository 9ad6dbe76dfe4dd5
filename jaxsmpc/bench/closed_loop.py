"""`jaxsmpc bench closed-loop`: simulated robot-seconds per wall-second of the closed loop, by batch.

Every batch size runs the same course and duration in one process, batch 1 first as the baseline;
compile time is reported separately (AOT ``lower().compile()``), and the run is timed after it.
"""

from __future__ import annotations

import time

import jax
import numpy as np


def add_arguments(parser) -> None:
    parser.add_argument("--course", default="flat", choices=["flat", "pallets"])
    parser.add_argument("--duration", type=float, default=2.0, help="simulated seconds per trial")
    parser.add_argument("--batch", default="1,4", help="comma-separated batch sizes (1 is the baseline)")


def main(args) -> int:
    from jaxsmpc import closed_loop as cl
    from jaxsmpc import sim

    sizes = sorted({int(b) for b in args.batch.split(",")} | {1})
    cfg = cl.LoopConfig(course=args.course, duration=args.duration)
    run, _, m, terrain = cl._program(cfg)
    print(f"closed loop on {args.course}, {cfg.ticks} ticks of {cfg.mpc.ts * 1e3:g} ms, device {jax.devices()[0]}")
    print(f"{'batch':>6s} {'compile[s]':>11s} {'run[s]':>8s} {'robot-s/wall-s':>15s} {'vs batch 1':>11s}")
    base = None
    for b in sizes:
        cols = cl.course_settings(["MPC"], b, args.course)
        trial, keys = cl.trial_inputs(cfg, cols)
        data0 = sim.reset(m, keys, terrain=terrain)
        t0 = time.perf_counter()
        compiled = run.lower(trial, data0).compile()
        t1 = time.perf_counter()
        jax.block_until_ready(compiled(trial, data0))
        t2 = time.perf_counter()
        rate = b * cfg.ticks * cfg.mpc.ts / (t2 - t1)
        base = rate if base is None else base
        print(f"{b:>6d} {t1 - t0:>11.1f} {t2 - t1:>8.2f} {rate:>15.3f} {rate / base:>10.2f}x")
    return 0
