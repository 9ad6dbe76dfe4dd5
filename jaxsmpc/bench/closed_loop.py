"""`jaxsmpc bench closed-loop`: throughput of the full closed loop by batch size, with its split.

Per batch size, in one process: the full loop (gait, footholds, reference, batched MPC/SMPC QP,
250 Hz leg control, MJX physics) on a mix of the six controller presets; then, as the baselines
that bound it, the same number of bare MJX physics steps (joint PD towards the standing pose, no
controller) and a replay of the loop's own MPC solves: every tick's `jaxsmpc.mpc.solve_batch`
call redone with the inputs and warm starts the loop recorded (`control.MPCRecord`), timed
whole and as QP build alone; and the tick's other parts (plan, leg control,
trunk/shin check), each timed alone as one batched call and scaled by the calls the run made.
Reported: simulated robot-seconds per wall-second,
physics steps/s, QPs/s, the share of the loop's time that physics and the MPC explain, compile
time (ahead-of-time ``lower().compile()``) and the compiled program's device memory per trial
(without the recorded MPC inputs, which only the split needs).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time

import numpy as np

from jaxsmpc.bench import median_time
from jaxsmpc.bench.variants import loop_config, parse_qp_spec, parse_trunk_spec, preset_mix, with_overrides  # noqa: F401
from jaxsmpc.provenance import provenance


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--course", default="flat", choices=["flat", "pallets"])
    parser.add_argument("--duration", type=float, default=2.0, help="simulated seconds per trial")
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 4], help="batch sizes")
    parser.add_argument("--no-split", action="store_true", help="time the full loop only")
    parser.add_argument(
        "--stance-mapping",
        nargs="+",
        default=["jt"],
        choices=["jt", "wbc"],
        help="stance torques: jt (Jacobian transpose) and/or wbc (the trunk-controller QP, "
        "eq 59); several are timed side by side",
    )
    parser.add_argument(
        "--qp",
        nargs="+",
        default=["loop"],
        metavar="SPEC",
        help="MPC QP settings to compare, side by side: 'loop' (control.LOOP_QP), 'fast' "
        "(control.FAST_QP), comma-separated jaxsmpc.qp.Settings overrides of LOOP_QP, e.g. "
        "kkt_solver=inverse,scaling=1,rho=0.01,max_iter=300, or overrides of one of the two "
        "named first, e.g. fast,refactor_fraction=1",
    )
    parser.add_argument(
        "--trunk",
        nargs="+",
        default=["default"],
        metavar="SPEC",
        help="trunk-controller variants for the wbc mapping, side by side: 'default' (the loop "
        "configuration's TrunkParams) or comma-separated TrunkParams overrides, 'qp.' for its QP's "
        "jaxsmpc.qp.Settings, e.g. warm_start=true,qp.max_iter=200",
    )
    parser.add_argument(
        "--legs",
        nargs="+",
        default=["default"],
        metavar="SPEC",
        help="leg-controller variants, side by side: 'default' (the loop configuration's "
        "LegControlParams) or comma-separated overrides, e.g. swing_joint_check=false",
    )
    parser.add_argument(
        "--sim",
        nargs="+",
        default=["default"],
        metavar="SPEC",
        help="physics variants, side by side: 'default' (the loop configuration's SimConfig) or "
        "comma-separated overrides, e.g. cone=elliptic",
    )
    parser.add_argument(
        "--loop-config",
        "--loop-preset",
        nargs="+",
        default=["default"],
        choices=["default", "thesis", "tuned"],
        help="loop configurations, side by side (control.LOOP_CONFIGS; 'default': LoopConfig's defaults)",
    )
    parser.add_argument(
        "--worlds",
        nargs="+",
        default=["off"],
        choices=["off", "on"],
        help="on: every trial carries its own world (the course's MJX model fields and terrain "
        "as per-trial data, as a study with drawn courses or robots runs), here the same "
        "course for all; off: the fixed-course program; both are timed side by side "
        "(on needs --no-split)",
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="timed runs of each compiled loop (the median is reported; on a shared machine use 3 or more)",
    )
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

    from jaxsmpc import linalg
    from jaxsmpc.physics import sim
    from sims.hyq import constants as hyq

    q_des = jnp.asarray(hyq.STAND_JOINT_POSE)

    def one(d):
        def body(d, _):
            q, qd = d.qpos[7:], d.qvel[6:]
            tau = 300.0 * (q_des - q) - 10.0 * qd
            return sim.step(m, d, tau), None

        d, _ = jax.lax.scan(body, d, None, length=steps)
        return d.qpos

    return jax.jit(lambda d: linalg.chunked_vmap(one, d))


@functools.lru_cache(maxsize=4)
def _component_programs(cfg):
    """Jitted batched parts of one tick, each as the loop calls it (`control.plan.make_plan`,
    `tick.leg_control`, `sim.step`, `sim.non_foot_contacts`), for timing one at a time."""
    import jax

    from jaxsmpc import control as cl
    from jaxsmpc import linalg
    from jaxsmpc.physics import sim

    from jaxsmpc.control import legs, tick
    from jaxsmpc.control.plan import make_plan

    prog = cl.program(cfg)
    m, terrain = prog.model, prog.terrain
    geom = legs.LegGeometry()
    static = tick.standing_static(geom, prog.mj_model)
    init = jax.jit(lambda trial, d0: cl.initial_carry(cfg, m, trial, d0))
    plan = jax.jit(jax.vmap(lambda c, sp, ph: make_plan(cfg, geom, static, m, terrain, c, sp, ph)))
    leg = jax.jit(jax.vmap(lambda c, ph: tick.leg_control(cfg, geom, m, c, ph).tau))
    step = jax.jit(lambda d, tau: linalg.chunked_vmap(lambda dd, t: sim.step(m, dd, t), d, tau))
    check = jax.jit(jax.vmap(lambda d: sim.non_foot_contacts(m, d)))
    return init, plan, leg, step, check


def _components_split(cfg, programs, trial, data0, live_ticks: int, t_run: float, t_phys: float, t_mpc: float) -> dict:
    """Time the tick's parts alone, on the batch's start state, and scale them to the loop's run:
    per live tick one plan, ``leg_steps`` leg-control steps and ``leg_steps * physics_substeps``
    trunk/shin checks (plus one at the tick's end). With the bare physics steps (``t_phys``, a
    scan of as many steps as the run made: a single step's call would also pay for allocating its
    output, some hundred arrays) and the replayed MPC (``t_mpc``, build and solve), their sum over
    the run time is ``explained_all``."""
    import jax
    import jax.numpy as jnp

    init, plan, leg, step, check = programs
    carry = init(trial, data0)
    d1 = step(carry.data, leg(carry, trial.start_phase))  # a stepped state: its derived poses are set
    calls = dict(
        plan=(plan, carry, trial.speed, trial.start_phase), leg=(leg, carry, trial.start_phase), check=(check, d1)
    )
    # the dispatch of a call's arguments (an mjx.Data is some hundred arrays) is no part of the
    # loop's time: it is measured with a program that ignores them, and taken off
    null = jax.jit(lambda *a: jnp.zeros(()))
    t = {k: max(median_time(fn, *a, repeat=7) - median_time(null, *a, repeat=7), 0.0) for k, (fn, *a) in calls.items()}
    n_leg = live_ticks * cfg.leg_steps
    n_phys = n_leg * cfg.physics_substeps
    parts = dict(
        plan_s=t["plan"] * live_ticks, legs_s=t["leg"] * n_leg, fall_check_s=t["check"] * (n_phys + live_ticks)
    )
    parts["explained_all"] = (sum(parts.values()) + t_phys + t_mpc) / t_run
    parts.update({f"{k}_call_ms": 1e3 * v for k, v in t.items()})
    return parts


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
    import dataclasses

    import jax
    import jax.numpy as jnp

    from jaxsmpc import control as cl
    from jaxsmpc.evaluator.trials import trial_inputs
    from jaxsmpc.physics import sim

    if any(b < 1 for b in args.batch) or args.duration <= 0:
        raise SystemExit("--batch sizes must be >= 1 and --duration > 0")
    if not 1 <= args.repeats <= 100:
        raise SystemExit(f"--repeats = {args.repeats}: must be in 1..100")
    worlds = list(dict.fromkeys(args.worlds))
    if "on" in worlds and not args.no_split:
        raise SystemExit("--worlds on times the whole loop only: add --no-split")
    qps = [(spec, parse_qp_spec(spec)) for spec in args.qp]  # validated before any compile
    mappings = list(dict.fromkeys(args.stance_mapping))
    presets = list(dict.fromkeys(args.loop_config))
    bases = {p: loop_config(p, course=args.course, duration=args.duration) for p in presets}
    base = bases[presets[0]]
    trunks = {
        p: [(spec, parse_trunk_spec(spec, b.trunk)) for spec in dict.fromkeys(args.trunk)] for p, b in bases.items()
    }
    # (legs spec, LegControlParams, sim spec, SimConfig): every leg variant with every physics variant
    legs = {
        p: [
            (
                ls,
                with_overrides("--legs", ls, b.legs, "" if ls.strip() == "default" else ls),
                ss,
                with_overrides("--sim", ss, b.sim, "" if ss.strip() == "default" else ss),
            )
            for ls in dict.fromkeys(args.legs)
            for ss in dict.fromkeys(args.sim)
        ]
        for p, b in bases.items()
    }
    # (loop config, stance mapping, QP spec, QP settings, trunk spec, TrunkParams); the trunk only matters for wbc
    variants = [
        (p, sm, spec, q, ts, tp)
        for p in presets
        for sm in mappings
        for spec, q in qps
        for ts, tp in (trunks[p] if sm == "wbc" else [("default", bases[p].trunk)])
    ]
    legs_of = [lg for v in variants for lg in legs[v[0]]]
    variants = [v for v in variants for _ in legs[v[0]]]
    with_worlds = [w for _ in variants for w in worlds]
    variants = [v for v in variants for _ in worlds]
    legs_of = [lg for lg in legs_of for _ in worlds]
    cfgs = [
        dataclasses.replace(
            bases[p],
            trunk_controller=sm == "wbc",
            trunk=tp,
            legs=lp_,
            sim=sc,
            mpc=dataclasses.replace(bases[p].mpc, qp_settings=q),
        )
        for (p, sm, _, q, _, tp), (_, lp_, _, sc) in zip(variants, legs_of)
    ]
    m, terrain = cl.program(base).model, cl.program(base).terrain
    ticks = base.ticks
    phys_steps = ticks * base.leg_steps * base.physics_substeps
    dev = jax.devices()[0]
    info = dict(
        backend=jax.default_backend(),
        device=str(dev.device_kind),
        dtype=str(jnp.zeros(()).dtype),
        jax=jax.__version__,
        cpu_count=os.cpu_count(),
        course=args.course,
        duration=args.duration,
        ticks=ticks,
        physics_steps_per_trial=phys_steps,
        timestep=float(m.opt.timestep),
        stance_mapping=mappings,
        loop_config=presets,
        qp={spec: dataclasses.asdict(q) for spec, q in qps},
        trunk={spec: dataclasses.asdict(t) for spec, t in trunks[presets[0]]},
        legs={ls: dataclasses.asdict(x) for ls, x, _, _ in legs[presets[0]]},
        sim={ss: dataclasses.asdict(x) for _, _, ss, x in legs[presets[0]]},
        matmul_precision=str(jax.config.jax_default_matmul_precision),
    )
    print(
        f"jaxsmpc bench closed-loop — {info['backend']} ({info['device']}), {info['dtype']}, "
        f"{args.course}, {args.duration:g} s per trial = {ticks} MPC ticks, {phys_steps} physics steps, "
        f"matmul precision {info['matmul_precision']}"
    )
    for k, (lp, sm, spec, q, ts, _) in enumerate(variants):
        print(
            f"  variant {k}: loop config {lp}, stance mapping {sm}{', trunk ' + ts if sm == 'wbc' else ''}"
            f"{', legs ' + legs_of[k][0] if legs_of[k][0] != 'default' else ''}"
            f"{', sim ' + legs_of[k][2] if legs_of[k][2] != 'default' else ''}"
            f"{', per-trial worlds' if with_worlds[k] == 'on' else ''}, QP {spec} -> kkt_solver={q.kkt_solver}, scaling={q.scaling}, rho={q.rho:g}, "
            f"max_iter={q.max_iter}, eps_abs={q.eps_abs:g}, eps_rel={q.eps_rel:g}, "
            f"refactor_fraction={q.refactor_fraction:g}, adaptive_rho_interval={q.adaptive_rho_interval}, "
            f"warm_rho={q.warm_rho}, compact_fraction={q.compact_fraction:g}"
        )
    print(
        f"{'batch':>6} {'var':>3} {'compile s':>9} {'run s':>8} {'robot-s/s':>10} {'phys steps/s':>13} {'QP/s':>9} "
        f"{'MiB/trial':>9} {'QP it':>10} {'tick max':>8} | {'bare phys s':>11} {'MPC build s':>11} {'MPC solve s':>11} {'explained':>9}"
    )
    programs = [(cl.program(c).run, cl.program(c, record_mpc=True).run) + _replay_programs(c) for c in cfgs]
    rows = []
    for b in args.batch:
        cols = preset_mix(b, args.course)
        t_phys_of = {}
        # every variant compiled first, then timed in interleaved rounds, so that a load that comes
        # and goes on a shared machine falls on all of them alike
        prepared = []
        for sm, w, cfg, (run, run_rec, _, _) in zip((v[1] for v in variants), with_worlds, cfgs, programs):
            _, trial, keys = trial_inputs(cfg, dict(cols, stance_mapping=np.full(b, sm)), world=w == "on")
            data0 = sim.reset(cl.program(cfg).model, keys, terrain=terrain)
            compiled, t_compile = _timed_compile(run if args.no_split else run_rec, trial, data0)
            prepared.append(dict(trial=trial, data0=data0, compiled=compiled, t_compile=t_compile, times=[], out=None))
        for _ in range(args.repeats):
            for p in prepared:
                p["out"], t = _run(p["compiled"], p["trial"], p["data0"])
                p["times"].append(t)
        for k, ((lp, sm, spec, _, ts, _), cfg, (_, _, replay_solve, replay_build), p) in enumerate(
            zip(variants, cfgs, programs, prepared)
        ):
            trial, data0 = p["trial"], p["data0"]
            row = _loop_row(cfg, p["compiled"], p["t_compile"], p["times"], p["out"], b, split=not args.no_split)
            row.update(
                loop_config=lp,
                stance_mapping=sm,
                qp=spec,
                trunk=ts,
                legs=legs_of[k][0],
                sim=legs_of[k][2],
                worlds=with_worlds[k],
                variant=k,
            )
            if not args.no_split:
                if cfg.sim not in t_phys_of:  # the same for every variant of one physics configuration
                    pc, _ = _timed_compile(_physics_program(cfg, cl.program(cfg).model, phys_steps), data0)
                    t_phys_of[cfg.sim] = _run(pc, data0)[1]
                t_phys = t_phys_of[cfg.sim]
                rec = row.pop("_record")
                row.update(
                    _replay_split(rec, row.pop("_loop_iters"), trial, replay_solve, replay_build, t_phys, row["run_s"])
                )
                row.update(
                    _components_split(
                        cfg,
                        _component_programs(cfg),
                        trial,
                        data0,
                        int(rec.x0.shape[1]),
                        row["run_s"],
                        t_phys,
                        row["mpc_build_s"] + row["mpc_solve_s"],
                    )
                )
                print(
                    f"{'':>6} {k:>3} parts alone, scaled to the run: plan {row['plan_s']:.2f} s, legs "
                    f"{row['legs_s']:.2f} s, trunk/shin check {row['fall_check_s']:.2f} s; + bare physics + MPC "
                    f"replay = {row['explained_all']:.0%} of the run (one call: plan {row['plan_call_ms']:.2f} ms, "
                    f"leg {row['leg_call_ms']:.2f} ms, check {row['check_call_ms']:.2f} ms)"
                )
                if not row["replay_iters_match"]:
                    print(
                        f"warning: batch {b}, variant {k}: the replayed MPC took other iteration counts than the "
                        "loop (the split is approximate)"
                    )
            rows.append(row)
            split = (
                (
                    f"{row['bare_physics_s']:>11.2f} {row['mpc_build_s']:>11.2f} {row['mpc_solve_s']:>11.2f} "
                    f"{row['explained']:>8.0%}"
                )
                if not args.no_split
                else ""
            )
            print(
                f"{b:>6} {k:>3} {row['compile_s']:>9.1f} {row['run_s']:>8.2f} {row['robot_s_per_s']:>10.2f} "
                f"{row['physics_steps_per_s']:>13.0f} {row['qp_per_s']:>9.0f} {row['mem_mib_per_trial']:>9.2f} "
                f"{row['qp_iters_mean']:>5.0f}/{row['qp_iters_max']:<4d} {row['qp_iters_tick_max_mean']:>8.0f} | {split}",
                flush=True,
            )
            if args.json:  # after every row, so that a run cut short keeps the rows it finished
                _write_json(args.json, info, rows)
    print(
        "QP it: mean/max over trials and ticks; tick max: the batch's slowest QP per tick (what a batched "
        "solve pays), averaged over the ticks."
    )
    print(
        "bare phys: the same number of bare MJX steps, timed alone; MPC: the loop's own MPC solves replayed "
        "from their recorded inputs and warm starts (build alone, and the rest of solve_batch); explained = "
        "their sum over the loop's run time (the rest is legs, planning, logging)."
    )
    if not args.no_split:
        print(
            "parts alone: one batched call each of the tick's plan (gait, footholds, reference), leg control "
            "and trunk/shin check on the batch's start state (median of 7, less the arguments' dispatch), times the calls the "
            "run made; with the bare physics and the MPC replay, their sum over the run time (the rest: what "
            "fusion across the parts changes, logging, the outcome)."
        )
    if args.json:
        print(f"wrote {args.json}")
    return 0


def _loop_row(cfg, compiled, t_compile: float, times: list, out, b: int, split: bool) -> dict:
    """The throughput figures of a compiled loop from its timed runs (at their median) and its
    output (with ``split``, also its MPC record)."""
    import jax

    from jaxsmpc import qp

    t_run = float(np.median(times))
    log, rec = out if split else (out, None)
    rec_bytes = 0 if rec is None else sum(a.size * a.dtype.itemsize for a in jax.tree.leaves(rec))
    valid = np.asarray(log.valid)
    iters = np.asarray(log.qp_iters)
    sim_s = float(valid.sum()) * cfg.mpc.ts  # ticks actually simulated (fallen trials stop)
    row = dict(
        batch=b,
        compile_s=t_compile,
        run_s=t_run,
        run_s_all=times,
        robot_s_per_s=sim_s / t_run,
        physics_steps_per_s=sim_s / cfg.mpc.ts * cfg.leg_steps * cfg.physics_substeps / t_run,
        qp_per_s=float(valid.sum()) / t_run,
        mem_mib_per_trial=(_memory_bytes(compiled) - rec_bytes) / b / 2**20,
        simulated_fraction=float(valid.mean()),
        qp_iters_mean=float(iters[valid].mean()) if valid.any() else float("nan"),
        qp_iters_max=int(iters[valid].max()) if valid.any() else 0,
        # a batched solve runs until its slowest element is done: the iterations it pays per tick
        qp_iters_tick_max_mean=_tick_max_mean(iters, valid),
        qp_not_solved_fraction=float((np.asarray(log.qp_status)[valid] != int(qp.Status.SOLVED)).mean())
        if valid.any()
        else 0.0,
    )
    if split:
        live = int(np.asarray(valid.any(axis=0)).sum())  # after every trial has ended, the loop skips the MPC
        row["_record"] = jax.tree.map(lambda a: a[:, :live], rec)
        row["_loop_iters"] = int(iters[:, :live].sum())
    return row


def _replay_split(rec, loop_iters: int, trial, replay_solve, replay_build, t_phys: float, t_run: float) -> dict:
    """Replay the loop's recorded MPC ticks, whole and as build alone, against the loop's run time."""
    sc_c, _ = _timed_compile(replay_solve, trial.settings, rec)
    bc, _ = _timed_compile(replay_build, trial.settings, rec)
    iters, t_mpc = _run(sc_c, trial.settings, rec)
    _, t_build = _run(bc, trial.settings, rec)
    return dict(
        bare_physics_s=t_phys,
        mpc_build_s=t_build,
        mpc_solve_s=max(t_mpc - t_build, 0.0),
        explained=(t_phys + t_mpc) / t_run,
        replay_iters_match=int(iters) == loop_iters,
    )


def _write_json(path: str, info: dict, rows: list) -> None:
    tmp = f"{path}.tmp"
    with open(tmp, "w") as fh:
        json.dump(dict(info=info, provenance=provenance(), rows=rows), fh, indent=2, default=str)
    os.replace(tmp, path)
