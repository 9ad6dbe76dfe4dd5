"""`jaxsmpc bench trunk`: cost of the trunk-controller QP (eq 59) against the Jacobian-transpose
stance mapping, per robot per 250 Hz leg step, by batch size, side by side in one run.

Both paths map the same MPC GRFs on the same batch of states (standing pose with joint jitter,
random velocities, trot stance pairs) to stance torques:

- jt: what the closed loop does now, τ = −Jᵀ F + h_a − K_d q̇ with the analytic leg Jacobians
  (`jaxsmpc.control.legs`) and a per-leg torque scaling;
- wbc: `jaxsmpc.control.trunk.stance_torque_wbc`: MJX kinematics/M/h refresh, foot Jacobians and J̇v, QP
  build, batched ADMM.

``--trunk`` runs trunk-controller variants side by side ('default', or ``key=value,...`` overrides
of `TrunkParams` and its ``qp.`` settings, as in ``jaxsmpc bench closed-loop``). With ``--physics``
the cost of the physics a leg step runs (``--substeps`` MJX steps) is timed too, for scale. With
``--loop-seconds S`` each variant also runs the closed loop (thesis preset, pallet course,
``--loop-batch`` trials of the six presets, trunk controller on) for S seconds and reports
the distribution of its trunk QPs' iterations: mean, 99th percentile, the share that stopped at
``max_iter`` (their iterate applied, not a fallback) and the batch's slowest per call (what a
batched ADMM pays). Times are wall-clock medians of jitted calls after a warm-up (compile excluded).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxsmpc.control import legs as lg
from jaxsmpc.physics import sim
from jaxsmpc.control import trunk
from jaxsmpc.bench import median_time
from jaxsmpc.bench.closed_loop import parse_trunk_spec, preset_mix


def add_arguments(parser) -> None:
    parser.add_argument("--batch", default="1,16,128", help="comma-separated batch sizes (default 1,16,128)")
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per case (median reported)")
    parser.add_argument("--physics", action="store_true", help="also time the physics substeps of a leg step")
    parser.add_argument("--substeps", type=int, default=2, help="physics steps per leg step (2 at 250 Hz, 2 ms)")
    parser.add_argument(
        "--loop-seconds",
        type=float,
        default=0.0,
        help="also run the closed loop this long per variant and report its trunk QPs' iterations",
    )
    parser.add_argument("--loop-batch", type=int, default=12, help="trials in that closed loop (default 12)")
    parser.add_argument(
        "--trunk",
        nargs="+",
        default=["default"],
        metavar="SPEC",
        help="trunk-controller variants side by side: 'default' or comma-separated key=value "
        "overrides of TrunkParams and its qp.* settings (e.g. qp.scaling=10,qp.eps_abs=1e-5)",
    )


def _inputs(m, b, seed=0):
    rng = np.random.default_rng(seed)
    d = sim.reset(m, jax.random.split(jax.random.PRNGKey(seed), b), joint_jitter=0.05)
    qvel = rng.normal(size=(b, 18)) * 0.2
    d = d.replace(qvel=jnp.asarray(qvel, d.qvel.dtype))
    d = jax.jit(jax.vmap(lambda x: sim.refresh(m, x)))(d)
    pairs = np.array([[True, False, False, True], [False, True, True, False], [True, True, True, True]])
    stance = pairs[rng.integers(0, 3, size=b)]
    weight = 86.77 * 9.81
    grf = np.zeros((b, 4, 3))
    grf[..., 2] = weight / stance.sum(axis=1, keepdims=True) * stance
    grf[..., :2] = rng.normal(size=(b, 4, 2)) * 10.0 * stance[..., None]
    ddq = rng.normal(size=(b, 12)) * 30.0 * np.repeat(~stance, 3, axis=1)
    dt = d.qpos.dtype
    return d, jnp.asarray(grf, dt), jnp.asarray(stance), jnp.asarray(ddq, dt)


def main(args) -> int:
    sizes = [int(s) for s in str(args.batch).split(",") if s.strip()]
    if not sizes or min(sizes) < 1 or max(sizes) > 65536:
        raise SystemExit(f"--batch = {args.batch!r}: sizes must be integers in 1..65536")
    if not 1 <= args.repeats <= 1000:
        raise SystemExit(f"--repeats = {args.repeats}: must be in 1..1000")
    if not 1 <= args.substeps <= 20:
        raise SystemExit(f"--substeps = {args.substeps}: must be in 1..20")
    if not 0.0 <= args.loop_seconds <= 60.0:
        raise SystemExit(f"--loop-seconds = {args.loop_seconds}: must be in [0, 60] s (0: no closed loop)")
    if not 1 <= args.loop_batch <= 4096:
        raise SystemExit(f"--loop-batch = {args.loop_batch}: must be in 1..4096")
    _, m = sim.load("flat")
    geom = lg.LegGeometry()
    legp = lg.LegControlParams()
    variants = {spec: parse_trunk_spec(spec, trunk.TrunkParams()) for spec in dict.fromkeys(args.trunk)}

    def jt_one(d, grf, stance, ddq):
        q = d.qpos[7:19].reshape(4, 3)
        rot = sim.quat_to_rotation(d.qpos[3:7])
        jac_w = jnp.einsum("ij,ljk->lik", rot, lg.jacobian(geom, q))
        bias = d.qfrc_bias[6:18].reshape(4, 3)
        tau = lg.stance_torque(legp, jac_w, grf, bias, d.qvel[6:18].reshape(4, 3))
        return lg.limit_torque(tau, legp.torque_limit)

    def wbc(params):
        return lambda d, grf, stance, ddq: trunk.stance_torque_wbc(params, m, d, grf, stance, ddq)

    def physics_one(d, grf, stance, ddq):
        tau = jnp.zeros(12, d.qpos.dtype)
        return jax.lax.fori_loop(0, args.substeps, lambda _, x: sim.step(m, x, tau), d).qpos

    wbcs = [f"wbc{k}" for k in range(len(variants))]
    paths = {"jt": jt_one, **{w: wbc(p) for w, p in zip(wbcs, variants.values())}}
    if args.physics:
        paths["physics"] = physics_one
    fns = {k: jax.jit(jax.vmap(f)) for k, f in paths.items()}
    print(
        f"jaxsmpc bench trunk: {jax.default_backend()} ({jax.devices()[0].device_kind}), "
        f"{jnp.zeros(1).dtype}; median of {args.repeats} calls, compile excluded"
    )
    for w, (spec, p) in zip(wbcs, variants.items()):
        s = p.qp_settings(jnp.zeros(1).dtype)  # the settings this precision's solves use
        print(
            f"  {w}: trunk {spec}: ADMM eps {s.eps_abs:g}, max_iter {s.max_iter}, Ruiz passes {s.scaling}, "
            f"check every {s.check_every}"
        )
    head = f"{'batch':>6s} " + " ".join(f"{k + ' µs/robot':>17s}" for k in paths)
    print(head + "".join(f" {w + '/jt':>8s} {'QP iters mean/max':>18s} {'solved':>7s}" for w in wbcs))
    for b in sizes:
        ins = _inputs(m, b)
        per = {k: median_time(fns[k], *ins, repeat=args.repeats) / b * 1e6 for k in paths}
        line = f"{b:>6d} " + " ".join(f"{per[k]:>17.1f}" for k in paths)
        for w in wbcs:
            _, status, iters = fns[w](*ins)
            it = np.asarray(iters)
            solved = float(np.mean(np.asarray(status) == 1))
            line += f" {per[w] / per['jt']:>8.0f} {it.mean():>9.0f}/{it.max():<8d} {solved:>7.0%}"
        print(line)
    if args.loop_seconds > 0:
        _loop_iterations(args, variants)
    return 0


def _loop_iterations(args, variants) -> None:
    """The trunk QPs' iteration counts in the closed loop, per ``--trunk`` variant."""
    import dataclasses

    from jaxsmpc import control as cl
    from jaxsmpc.evaluator.trials import trial_inputs

    b = args.loop_batch
    print(f"closed loop: thesis preset, pallets, {b} trials, {args.loop_seconds:g} s, trunk QP iterations per call:")
    print(
        f"  {'variant':<6} {'calls':>6} {'mean':>6} {'p99':>5} {'max':>5} {'at max_iter':>11} {'batch max, mean':>15}"
    )
    for w, (spec, params) in zip((f"wbc{k}" for k in range(len(variants))), variants.items()):
        base = cl.named_loop("thesis", course="pallets", duration=args.loop_seconds)
        cfg = dataclasses.replace(base, trunk_controller=True, trunk=params)
        _, trial, keys = trial_inputs(cfg, dict(preset_mix(b, "pallets"), stance_mapping=np.full(b, "wbc")))
        prog = cl.program(cfg)
        data0 = sim.reset(prog.model, keys, terrain=prog.terrain)
        rec = []
        with trunk.recording_iterations(lambda it, st: rec.append(np.array(it))):
            jax.block_until_ready(prog.run(trial, data0))  # traced here, so with the callback
        if not rec:  # the config's program was traced earlier in this process, outside the context
            raise RuntimeError("bench trunk --loop-seconds: the closed loop ran without recording its trunk QPs")
        it = np.stack(rec)
        print(
            f"  {w:<6} {it.shape[0]:>6d} {it.mean():>6.0f} {np.percentile(it, 99):>5.0f} {it.max():>5d} "
            f"{np.mean(it >= params.qp.max_iter):>11.1%} {it.max(axis=1).mean():>15.0f}"
        )
