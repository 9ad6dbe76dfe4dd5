"""`jaxsmpc bench closed-loop`: throughput of the full closed loop by batch size, with its split.

Per batch size, in one process: the full loop (gait, footholds, reference, batched MPC/SMPC QP,
250 Hz leg control, MJX physics) on a mix of the six controller presets; then, as the baselines
that bound it, the same number of bare MJX physics steps (joint PD towards the standing pose, no
controller) and a replay of the loop's own MPC solves: every tick's `jaxsmpc.mpc.solve_batch`
call redone with the inputs and warm starts the loop recorded (`closed_loop.MPCRecord`), timed
whole and as QP build alone. Reported: simulated robot-seconds per wall-second,
physics steps/s, QPs/s, the share of the loop's time that physics and the MPC explain, compile
time (ahead-of-time ``lower().compile()``) and the compiled program's device memory per trial
(without the recorded MPC inputs, which only the split needs).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

PRESETS = ("MPC", "MPC-C", "SMPC", "MPC-L", "MPC-CL", "SMPC-L")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--course", default="flat", choices=["flat", "pallets"])
    parser.add_argument("--duration", type=float, default=2.0, help="simulated seconds per trial")
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 4], help="batch sizes")
    parser.add_argument("--no-split", action="store_true", help="time the full loop only")
    parser.add_argument("--stance-mapping", default="jt", choices=["jt", "wbc"],
                        help="stance torques: jt (Jacobian transpose) or wbc (the trunk-controller QP, eq 59)")
    parser.add_argument("--json", metavar="FILE", default=None, help="also write the figures as JSON")


def _timed_compile(fn, *args):
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    return compiled, time.perf_counter() - t0


def _run(compiled, *args):
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, time.perf_counter() - t0


def _memory_bytes(compiled) -> float:
    try:
        ma = compiled.memory_analysis()
        return float(ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes)
    except Exception:  # not every backend reports it
        return float("nan")


def _physics_program(cfg, m, steps: int):
    """Bare MJX: `steps` physics steps of a joint PD towards the standing pose, batched."""
    import jax
    import jax.numpy as jnp

    from jaxsmpc import sim
    from sims.hyq import constants as hyq

    q_des = jnp.asarray(hyq.STAND_JOINT_POSE)

    def one(d):
        def body(d, _):
            q, qd = d.qpos[7:], d.qvel[6:]
            tau = 300.0 * (q_des - q) - 10.0 * qd
            return sim.step(m, d, tau), None

        d, _ = jax.lax.scan(body, d, None, length=steps)
        return d.qpos

    return jax.jit(jax.vmap(one))


def _tick_max_mean(iters, valid) -> float:
    """Mean over the ticks of the largest iteration count in the batch (ticks with a live trial)."""
    it = np.where(valid, np.asarray(iters), 0)
    live = valid.any(axis=0)
    return float(it.max(axis=0)[live].mean()) if live.any() else float("nan")


def _replay_programs(cfg):
    """Jitted (solve, build) replays of recorded ticks: a scan over the tick axis of the loop's
    batched MPC solve (`mpc.solve_batch`) or of its QP build alone; each returns a small reduction
    so that nothing is dropped as dead code."""
    import jax
    import jax.numpy as jnp

    from jaxsmpc import mpc

    def ticks_first(rec):
        return jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), rec)

    def solve(settings, rec):
        def body(acc, r):
            out = mpc.solve_batch(cfg.mpc, settings, r.x0, r.x_ref, r.theta_ref, r.contact, r.feet, r.warm)
            return acc + jnp.sum(out.iterations).astype(acc.dtype), None

        return jax.lax.scan(body, jnp.zeros((), jnp.int32), ticks_first(rec))[0]

    def build(settings, rec):
        one = jax.vmap(lambda s, *a: mpc.build_qp(cfg.mpc, s, *a))

        def body(acc, r):
            q = one(settings, r.x0, r.x_ref, r.theta_ref, r.contact, r.feet)
            return acc + sum(jnp.sum(jnp.where(jnp.isfinite(a), a, 0.0)) for a in jax.tree.leaves(q)), None

        return jax.lax.scan(body, jnp.zeros((), rec.x0.dtype), ticks_first(rec))[0]

    return jax.jit(solve), jax.jit(build)


def main(args: argparse.Namespace) -> int:
    import jax
    import jax.numpy as jnp

    from jaxsmpc import closed_loop as cl
    from jaxsmpc import sim

    if any(b < 1 for b in args.batch) or args.duration <= 0:
        raise SystemExit("--batch sizes must be >= 1 and --duration > 0")
    cfg = cl.LoopConfig(course=args.course, duration=args.duration, trunk_controller=args.stance_mapping == "wbc")
    run, _, m, terrain = cl._program(cfg)
    ticks = cfg.ticks
    phys_steps = ticks * cfg.leg_steps * cfg.physics_substeps
    dev = jax.devices()[0]
    info = dict(backend=jax.default_backend(), device=str(dev.device_kind), dtype=str(jnp.zeros(()).dtype),
                jax=jax.__version__, cpu_count=os.cpu_count(), course=args.course, duration=args.duration,
                ticks=ticks, physics_steps_per_trial=phys_steps, timestep=float(m.opt.timestep),
                stance_mapping=args.stance_mapping,
                matmul_precision=str(jax.config.jax_default_matmul_precision))  # fmt: skip
    print(f"jaxsmpc bench closed-loop — {info['backend']} ({info['device']}), {info['dtype']}, "
          f"{args.course}, {args.duration:g} s per trial = {ticks} MPC ticks, {phys_steps} physics steps, "
          f"stance mapping {args.stance_mapping}, matmul precision {info['matmul_precision']}")
    print(f"{'batch':>6} {'compile s':>9} {'run s':>8} {'robot-s/s':>10} {'phys steps/s':>13} {'QP/s':>9} "
          f"{'MiB/trial':>9} {'QP it':>10} {'tick max':>8} | {'bare phys s':>11} {'MPC build s':>11} {'MPC solve s':>11} {'explained':>9}")
    run_rec = cl._program(cfg, record_mpc=True)[0]
    replay_solve, replay_build = _replay_programs(cfg)
    rows = []
    for b in args.batch:
        cols = cl.course_settings(list(PRESETS), max(1, -(-b // len(PRESETS))), args.course)
        cols = {k: np.asarray(v)[:b] for k, v in cols.items()}
        cols["stance_mapping"] = np.full(b, args.stance_mapping)
        trial, keys = cl.trial_inputs(cfg, cols)
        data0 = sim.reset(m, keys, terrain=terrain)
        compiled, t_compile = _timed_compile(run if args.no_split else run_rec, trial, data0)
        out, t_run = _run(compiled, trial, data0)
        log, rec = (out, None) if args.no_split else out
        rec_bytes = 0 if rec is None else sum(a.size * a.dtype.itemsize for a in jax.tree.leaves(rec))
        valid = np.asarray(log.valid)
        sim_s = float(valid.sum()) * cfg.mpc.ts  # ticks actually simulated (fallen trials stop)
        row = dict(batch=b, compile_s=t_compile, run_s=t_run, robot_s_per_s=sim_s / t_run,
                   physics_steps_per_s=sim_s / cfg.mpc.ts * cfg.leg_steps * cfg.physics_substeps / t_run,
                   qp_per_s=float(valid.sum()) / t_run, mem_mib_per_trial=(_memory_bytes(compiled) - rec_bytes) / b / 2**20,
                   simulated_fraction=float(valid.mean()),
                   qp_iters_mean=float(np.asarray(log.qp_iters)[valid].mean()) if valid.any() else float("nan"),
                   qp_iters_max=int(np.asarray(log.qp_iters)[valid].max()) if valid.any() else 0,
                   # a batched solve runs until its slowest element is done: the iterations it pays per tick
                   qp_iters_tick_max_mean=_tick_max_mean(log.qp_iters, valid))  # fmt: skip
        if not args.no_split:
            phys = _physics_program(cfg, m, phys_steps)
            pc, _ = _timed_compile(phys, data0)
            _, t_phys = _run(pc, data0)
            # replay the ticks the loop ran (after every trial has ended, the loop skips the MPC)
            live = int(np.asarray(valid.any(axis=0)).sum())
            rec = jax.tree.map(lambda a: a[:, :live], rec)
            sc_c, _ = _timed_compile(replay_solve, trial.settings, rec)
            bc, _ = _timed_compile(replay_build, trial.settings, rec)
            iters, t_mpc = _run(sc_c, trial.settings, rec)
            _, t_build = _run(bc, trial.settings, rec)
            loop_iters = int(np.asarray(log.qp_iters)[:, :live].sum())
            row.update(bare_physics_s=t_phys, mpc_build_s=t_build, mpc_solve_s=max(t_mpc - t_build, 0.0),
                       explained=(t_phys + t_mpc) / t_run, replay_iters_match=int(iters) == loop_iters)  # fmt: skip
        rows.append(row)
        if not args.no_split and not row["replay_iters_match"]:
            print(f"warning: batch {b}: the replayed MPC took other iteration counts than the loop "
                  "(the split is approximate)")  # fmt: skip
        split = (f"{row['bare_physics_s']:>11.2f} {row['mpc_build_s']:>11.2f} {row['mpc_solve_s']:>11.2f} "
                 f"{row['explained']:>8.0%}") if not args.no_split else ""  # fmt: skip
        print(f"{b:>6} {t_compile:>9.1f} {t_run:>8.2f} {row['robot_s_per_s']:>10.2f} "
              f"{row['physics_steps_per_s']:>13.0f} {row['qp_per_s']:>9.0f} {row['mem_mib_per_trial']:>9.2f} "
              f"{row['qp_iters_mean']:>5.0f}/{row['qp_iters_max']:<4d} {row['qp_iters_tick_max_mean']:>8.0f} | {split}",
              flush=True)  # fmt: skip
    print("QP it: mean/max over trials and ticks; tick max: the batch's slowest QP per tick (what a batched "
          "solve pays), averaged over the ticks.")
    print("bare phys: the same number of bare MJX steps, timed alone; MPC: the loop's own MPC solves replayed "
          "from their recorded inputs and warm starts (build alone, and the rest of solve_batch); explained = "
          "their sum over the loop's run time (the rest is legs, planning, logging).")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(dict(info=info, rows=rows), fh, indent=2)
        print(f"wrote {args.json}")
    return 0
