"""`jaxsmpc bench compile`: what the closed loop's compile costs, part by part, on any machine.

Compile time on a GPU (minutes for the thesis configuration) follows the size of the program, so
its parts are measured where no GPU is needed: each part of one MPC tick is jitted alone on a
batch of trials and timed through `jax.jit(...).lower(...)` (tracing + lowering to StableHLO)
and `.compile()` (XLA), with the size of the lowered module and of the optimised HLO:

- ``plan``: `plan.make_plan` (gait, footholds, reference, swing shape) for the batch;
- ``mpc``: `mpc.solve_batch` (condensed QP build + batched ADMM) on that plan;
- ``legs``: one 250 Hz `tick.leg_control` step;
- ``trunk``: the trunk controller's QP (`tick.stance_wbc`, eq 59), where the config has it;
- ``physics``: one leg step's MJX substeps (`tick.physics_step`);
- ``tick``: the loop's whole tick (all of the above, the leg steps scanned);
- ``loop``: the full program (`loop.program(cfg).run`: the ticks scanned, the log).

Numbers are for the machine it runs on: CPU compile times are not GPU ones, but a change that
shrinks a part shrinks it on both (docs/performance.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

PARTS = ("plan", "mpc", "legs", "trunk", "physics", "tick", "loop")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--loop-config", "--loop-preset", default="thesis", choices=["default", "thesis", "tuned"])
    parser.add_argument("--course", default="pallets")
    parser.add_argument("--batch", type=int, default=8, help="trials in the batch")
    parser.add_argument("--duration", type=float, default=0.2, help="trial length of the 'loop' part [s]")
    parser.add_argument("--stance-mapping", default="wbc", choices=["jt", "wbc"])
    parser.add_argument("--parts", nargs="+", default=list(PARTS), choices=PARTS)
    parser.add_argument("--json", help="also write the results to this JSON file")


def _measure(fn, args) -> dict:
    import jax

    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    hlo = compiled.as_text() or ""
    return {
        "lower_s": round(t1 - t0, 3),
        "compile_s": round(t2 - t1, 3),
        "stablehlo_kb": round(len(lowered.as_text()) / 1024, 1),
        "hlo_kb": round(len(hlo) / 1024, 1),
        "hlo_fusions": hlo.count(" fusion("),
    }


def measure(cfg, batch: int, parts, stance_mapping: str = "wbc", say=print) -> dict:
    """{part: {lower_s, compile_s, stablehlo_kb, hlo_kb, hlo_fusions}} for ``cfg`` on ``batch`` trials."""
    import functools

    import jax
    import numpy as np

    from jaxsmpc import mpc
    from jaxsmpc.control import legs as lg
    from jaxsmpc.control import loop, tick
    from jaxsmpc.control.plan import make_plan
    from jaxsmpc.evaluator import trial_inputs
    from jaxsmpc.physics import sim

    cols = {
        "preset": np.array(["MPC", "SMPC"] * ((batch + 1) // 2))[:batch],
        "seed": np.arange(batch),
        "start_phase": np.arange(batch) / batch,
        "stance_mapping": np.array([stance_mapping] * batch),
        "course": np.array([cfg.course if isinstance(cfg.course, str) else cfg.course.name] * batch),
    }
    cfg, trial, keys = trial_inputs(cfg, cols)
    prog = loop.program(cfg)
    m = prog.model
    data0 = sim.reset(m, keys, terrain=prog.terrain)
    carry = prog.start(trial, data0)
    geom = lg.LegGeometry()
    static = tick.standing_static(geom, prog.mj_model)

    def plan_fn(c, tr):
        return jax.vmap(lambda cc, sp, ph: make_plan(cfg, geom, static, m, prog.terrain, cc, sp, ph))(
            c, tr.speed, tr.start_phase
        )

    def mpc_fn(pl, tr, warm):
        return mpc.solve_batch(cfg.mpc, tr.settings, pl.x0, pl.x_ref, pl.theta_ref, pl.contact, pl.feet, warm)

    def legs_fn(c, tr):
        return jax.vmap(lambda cc, ph: tick.leg_control(cfg, geom, m, cc, ph))(c, tr.start_phase)

    def trunk_fn(c, ctl, tr):
        return tick.stance_wbc(cfg, m, c.data, c.grf, ctl, tr.wbc, (c.trunk_u, c.trunk_y))

    def physics_fn(c, tau, ctl):
        return jax.vmap(functools.partial(tick.physics_step, cfg, m))(c, tau, ctl)

    out = {}
    plan = ctl = None
    for part in PARTS:
        if part not in parts and part not in ("plan", "legs"):
            continue
        if part == "plan":
            res, plan = _measure(plan_fn, (carry, trial)), jax.jit(plan_fn)(carry, trial)
        elif part == "mpc":
            res = _measure(mpc_fn, (plan, trial, carry.warm))
        elif part == "legs":
            res, ctl = _measure(legs_fn, (carry, trial)), jax.jit(legs_fn)(carry, trial)
        elif part == "trunk":
            if not cfg.trunk_controller:
                continue
            res = _measure(trunk_fn, (carry, ctl, trial))
        elif part == "physics":
            res = _measure(physics_fn, (carry, ctl.tau, ctl))
        elif part == "tick":
            res = _measure(prog.tick, (carry, trial))
        else:  # loop
            res = _measure(
                lambda tr, d0: prog.finish(tr, *loop.rollout(prog.tick, prog.start(tr, d0), tr, cfg.ticks)),
                (trial, data0),
            )
        if part in parts:
            out[part] = res
            say(
                f"  {part:8s} lower {res['lower_s']:7.2f} s  compile {res['compile_s']:7.2f} s  "
                f"StableHLO {res['stablehlo_kb']:8.1f} kB  HLO {res['hlo_kb']:8.1f} kB  fusions {res['hlo_fusions']}"
            )
    return out


def main(args: argparse.Namespace) -> int:
    import jax

    from jaxsmpc import provenance
    from jaxsmpc.bench.variants import loop_config

    if args.batch < 1 or not 0.04 <= args.duration <= 60:
        print("error: --batch >= 1 and --duration in [0.04, 60] s", file=sys.stderr)
        return 2
    # a compile served by the persistent cache (`jaxsmpc --compile-cache`) would time its lookup
    jax.config.update("jax_enable_compilation_cache", False)
    cfg = loop_config(args.loop_config, course=args.course, duration=args.duration)
    print(
        f"bench compile: loop config {args.loop_config}, {args.course}, batch {args.batch}, "
        f"{args.stance_mapping}, {jax.default_backend()} ({jax.devices()[0].device_kind})"
    )
    res = measure(cfg, args.batch, args.parts, args.stance_mapping)
    if args.json:
        from jaxsmpc.evaluator import results

        doc = {
            "bench": "compile",
            "loop_config": args.loop_config,
            "course": args.course,
            "batch": args.batch,
            "stance_mapping": args.stance_mapping,
            "parts": res,
            "provenance": provenance.provenance(),
        }
        results.write_text(args.json, json.dumps(doc, indent=1))
    return 0
