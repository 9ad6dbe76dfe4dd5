"""`jaxsmpc bench trunk`: cost of the trunk-controller QP (eq 59) against the Jacobian-transpose
stance mapping, per robot per 250 Hz leg step, by batch size, side by side in one run.

Both paths map the same MPC GRFs on the same batch of states (standing pose with joint jitter,
random velocities, trot stance pairs) to stance torques:

- jt: what the closed loop does now, τ = −Jᵀ F + h_a − K_d q̇ with the analytic leg Jacobians
  (`jaxsmpc.control.legs`) and a per-leg torque scaling;
- wbc: `jaxsmpc.control.trunk.stance_torque_wbc`: MJX kinematics/M/h refresh, foot Jacobians and J̇v, QP
  build, batched ADMM.

With ``--physics`` the cost of the physics a leg step runs (``--substeps`` MJX steps) is timed too,
for scale. Times are wall-clock medians of jitted calls after a warm-up (compile excluded).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxsmpc.control import legs as lg
from jaxsmpc.physics import sim
from jaxsmpc.control import trunk
from jaxsmpc.bench import median_time


def add_arguments(parser) -> None:
    parser.add_argument("--batch", default="1,16,128", help="comma-separated batch sizes (default 1,16,128)")
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per case (median reported)")
    parser.add_argument("--physics", action="store_true", help="also time the physics substeps of a leg step")
    parser.add_argument("--substeps", type=int, default=2, help="physics steps per leg step (2 at 250 Hz, 2 ms)")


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
    _, m = sim.load("flat")
    geom = lg.LegGeometry()
    legp = lg.LegControlParams()
    params = trunk.TrunkParams()

    def jt_one(d, grf, stance, ddq):
        q = d.qpos[7:19].reshape(4, 3)
        rot = sim.quat_to_rotation(d.qpos[3:7])
        jac_w = jnp.einsum("ij,ljk->lik", rot, lg.jacobian(geom, q))
        bias = d.qfrc_bias[6:18].reshape(4, 3)
        tau = lg.stance_torque(legp, jac_w, grf, bias, d.qvel[6:18].reshape(4, 3))
        return lg.limit_torque(tau, legp.torque_limit)

    def wbc_one(d, grf, stance, ddq):
        return trunk.stance_torque_wbc(params, m, d, grf, stance, ddq)

    def physics_one(d, grf, stance, ddq):
        tau = jnp.zeros(12, d.qpos.dtype)
        return jax.lax.fori_loop(0, args.substeps, lambda _, x: sim.step(m, x, tau), d).qpos

    paths = {"jt": jt_one, "wbc": wbc_one}
    if args.physics:
        paths["physics"] = physics_one
    fns = {k: jax.jit(jax.vmap(f)) for k, f in paths.items()}
    print(f"jaxsmpc bench trunk: {jax.default_backend()} ({jax.devices()[0].device_kind}), "
          f"{jnp.zeros(1).dtype}, ADMM eps {params.qp.eps_abs:g}, max_iter {params.qp.max_iter}; "
          f"median of {args.repeats} calls, compile excluded")  # fmt: skip
    head = f"{'batch':>6s} " + " ".join(f"{k + ' µs/robot':>17s}" for k in paths) + f" {'wbc/jt':>8s} {'QP iters mean/max':>18s} {'solved':>7s}"
    print(head)
    for b in sizes:
        ins = _inputs(m, b)
        per = {k: median_time(fns[k], *ins, repeat=args.repeats) / b * 1e6 for k in paths}
        _, status, iters = fns["wbc"](*ins)
        it = np.asarray(iters)
        solved = float(np.mean(np.asarray(status) == 1))
        print(f"{b:>6d} " + " ".join(f"{per[k]:>17.1f}" for k in paths)
              + f" {per['wbc'] / per['jt']:>8.0f} {it.mean():>9.0f}/{it.max():<8d} {solved:>7.0%}")  # fmt: skip
    return 0
