"""`jaxsmpc bench physics`: physics timestep and solver settings for HyQ in MJX, side by side.

For each candidate `SimConfig` (in one process, same machine), a batch of HyQ trials on a scene:

- stand: the `jaxsmpc.physics.stand` controller (250 Hz) holds the standing pose for ``--duration`` s
  from feet just touching; reported: final trunk-height error vs that nominal, drift of the
  trunk height over the last half of the run, deepest foot penetration at the end (steady
  state) and over the run (settling), non-foot contacts, NaN;
- drop: the same controller after a drop of ``--drop`` m (trunk and feet lifted): deepest foot
  penetration and the trunk-height overshoot at impact, i.e. the stiff-contact stress case;
- cost: wall time of the jitted, vmapped rollout per physics step and per simulated second
  (compile excluded), on whatever backend JAX runs.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxsmpc import linalg
from jaxsmpc.physics import sim, stand
from sims.hyq import constants as C

_STIFF = dict(contact_solref=(0.01, 1.0), contact_solimp=(0.9, 0.99, 0.001, 0.5, 2.0))

CANDIDATES: dict[str, sim.SimConfig] = {
    "2ms N4/8 mujoco-default contact": sim.SimConfig(
        timestep=0.002, contact_solref=(0.02, 1.0), contact_solimp=(0.9, 0.95, 0.001, 0.5, 2.0)
    ),
    "2ms N4/8 ref 0.01 dmax 0.99": sim.SimConfig(timestep=0.002, **_STIFF),
    "2ms N4/8 ref 0.005 dmax 0.99": sim.SimConfig(
        timestep=0.002, contact_solref=(0.005, 1.0), contact_solimp=(0.9, 0.99, 0.001, 0.5, 2.0)
    ),
    "1ms N4/8 ref 0.01 dmax 0.99": sim.SimConfig(timestep=0.001, **_STIFF),
    "4ms N4/8 ref 0.01 dmax 0.99": sim.SimConfig(timestep=0.004, **_STIFF),
    "2ms N2/4 ref 0.01 dmax 0.99": sim.SimConfig(timestep=0.002, iterations=2, ls_iterations=4, **_STIFF),
    "2ms N1/4 ref 0.01 dmax 0.99": sim.SimConfig(timestep=0.002, iterations=1, ls_iterations=4, **_STIFF),
    "2ms N10/20 ref 0.01 dmax 0.99": sim.SimConfig(timestep=0.002, iterations=10, ls_iterations=20, **_STIFF),
    "2ms N4/8 elliptic ref 0.01 dmax 0.99": sim.SimConfig(timestep=0.002, cone="elliptic", **_STIFF),
    # the impedance ramp d: 0.9 -> 0.99 over `width` of penetration (solimp[2])
    **{
        f"2ms N4/8 ref 0.01 dmax 0.99 width {w * 1e3:g}mm": sim.SimConfig(
            timestep=0.002, contact_solref=(0.01, 1.0), contact_solimp=(0.9, 0.99, w, 0.5, 2.0)
        )
        for w in (0.005, 0.01, 0.02)
    },
    # the default model (shins collide) against feet-only collisions: the cost of the shin contacts
    "default": sim.SimConfig(),
    "default feet only": sim.SimConfig(shin_collisions=False),
    # the thesis preset's plant (Coulomb's elliptic cone, colliding shins) and what each part costs
    "thesis plant": sim.SimConfig(cone="elliptic"),
    "thesis plant feet only": sim.SimConfig(cone="elliptic", shin_collisions=False),
    "thesis plant N2/4": sim.SimConfig(cone="elliptic", iterations=2, ls_iterations=4),
    # MJX's culling (SimConfig.max_geom_pairs / max_contact_points) on the thesis plant
    **{f"thesis plant pairs {k}": sim.SimConfig(cone="elliptic", max_geom_pairs=k) for k in (4, 6)},
    **{f"thesis plant contacts {k}": sim.SimConfig(cone="elliptic", max_contact_points=k) for k in (12, 16)},
    **{
        f"thesis plant pairs {k} contacts {c}": sim.SimConfig(cone="elliptic", max_geom_pairs=k, max_contact_points=c)
        for k, c in ((4, 12), (4, 16), (6, 16))
    },
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", default="pallets", choices=sim.SCENES)
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--duration", type=float, default=3.0, help="stand duration [s]")
    parser.add_argument("--drop", type=float, default=0.05, help="drop height [m]")
    parser.add_argument("--only", nargs="*", default=None, help="candidate names (default: all)")
    parser.add_argument("--json", metavar="FILE", default=None, help="also write the rows as JSON")


def _rollout(m, cfg: stand.StandConfig, ticks: int):
    """Like stand.make_rollout but also records the deepest foot contact distance per tick."""
    dt = float(m.opt.timestep)
    substeps = int(round(cfg.control_dt / dt))
    feet = sim.foot_geom_ids(m)

    def one(d, q_des):
        def tick(d, _):
            tau = stand.stand_torques(m, d, q_des, cfg)

            def sub(_, carry):
                d, pen = carry
                d = sim.step(m, d, tau)
                c = d._impl.contact
                is_foot = jnp.isin(c.geom1, feet) | jnp.isin(c.geom2, feet)
                pen = jnp.minimum(pen, jnp.min(jnp.where(is_foot, c.dist, jnp.inf)))
                return d, pen

            d, pen = jax.lax.fori_loop(0, substeps, sub, (d, jnp.asarray(jnp.inf, d.qpos.dtype)))
            return d, (sim.base_position(d)[2], pen, sim.non_foot_contact(m, d), sim.is_finite(d))

        return jax.lax.scan(tick, d, None, length=ticks)

    return jax.jit(lambda d, x: linalg.chunked_vmap(lambda dd: one(dd, x), d))


def measure(name: str, config: sim.SimConfig, scene: str, trials: int, duration: float, drop: float) -> dict:
    from sims import scenes

    cfg = stand.StandConfig()
    _, m = sim.load(scene, config)
    terrain = scenes.terrain(scene)
    keys = jax.random.split(jax.random.PRNGKey(0), trials)
    d = sim.reset(m, keys, terrain=terrain, joint_jitter=0.0)
    nominal = float(d.qpos[0, 2])
    ticks = int(round(duration / cfg.control_dt))
    roll = _rollout(m, cfg, ticks)
    q_des = jnp.asarray(C.STAND_JOINT_POSE, d.qpos.dtype)
    t = time.perf_counter()
    roll = roll.lower(d, q_des).compile()
    compile_s = time.perf_counter() - t
    run_s = np.inf
    for _ in range(3):  # best of 3: the machine may be shared
        t = time.perf_counter()
        _, (h, pen, nfc, fin) = jax.block_until_ready(roll(d, q_des))
        run_s = min(run_s, time.perf_counter() - t)
    h, pen, nfc, fin = map(np.asarray, (h, pen, nfc, fin))
    half = ticks // 2
    # drop: same pose lifted by `drop`
    dd = d.replace(qpos=d.qpos.at[:, 2].add(drop))
    _, (hd, pend, nfcd, find) = jax.block_until_ready(roll(dd, q_des))
    hd, pend = np.asarray(hd), np.asarray(pend)
    steps = ticks * int(round(cfg.control_dt / config.timestep))
    return dict(
        name=name,
        err_cm=float(np.max(np.abs(h[:, -1] - nominal)) * 100),
        drift_mm=float(np.max(np.abs(h[:, -1] - h[:, half])) * 1000),
        pen_mm=float(-np.min(pen[:, -1]) * 1000),
        pen_max_mm=float(-np.min(pen) * 1000),
        drop_pen_mm=float(-np.min(pend) * 1000),
        drop_err_cm=float(np.max(np.abs(hd[:, -1] - nominal)) * 100),
        ok=bool(fin.all() and not nfc.any() and np.asarray(find).all() and not np.asarray(nfcd).any()),
        us_per_step=run_s / steps * 1e6,
        s_per_sim_s=run_s / duration,
        compile_s=compile_s,
    )


def main(args: argparse.Namespace) -> int:
    names = args.only or list(CANDIDATES)
    for n in names:
        if n not in CANDIDATES:
            raise SystemExit(f"--only {n!r}: unknown; allowed: {', '.join(CANDIDATES)}")
    print(
        f"physics candidates on {args.scene}, {args.trials} trials, stand {args.duration:g} s, "
        f"drop {args.drop * 100:g} cm, backend {jax.default_backend()}, "
        f"{'float64' if jax.config.jax_enable_x64 else 'float32'}"
    )
    head = (
        f"{'candidate':38s} {'err cm':>7s} {'drift mm':>8s} {'pen mm':>7s} {'pen max':>7s} {'drop pen':>8s} "
        f"{'drop err':>8s} {'ok':>3s} {'us/step':>8s} {'wall s/sim s':>12s} {'compile s':>9s}"
    )
    print(head)
    rows = []
    for n in names:
        r = measure(n, CANDIDATES[n], args.scene, args.trials, args.duration, args.drop)
        rows.append(r)
        if args.json:  # after each candidate: a run cut short keeps what finished
            _write_json(args, rows)
        print(
            f"{r['name']:38s} {r['err_cm']:7.2f} {r['drift_mm']:8.2f} {r['pen_mm']:7.2f} {r['pen_max_mm']:7.2f} "
            f"{r['drop_pen_mm']:8.2f} {r['drop_err_cm']:8.2f} {'yes' if r['ok'] else 'NO':>3s} "
            f"{r['us_per_step']:8.0f} {r['s_per_sim_s']:12.3f} {r['compile_s']:9.1f}",
            flush=True,
        )
    return 0


def _write_json(args: argparse.Namespace, rows: list) -> None:
    import json

    from jaxsmpc import provenance
    from jaxsmpc.evaluator import results

    info = dict(scene=args.scene, trials=args.trials, duration=args.duration, drop=args.drop)
    doc = {"bench": "physics", **info, "device": str(jax.devices()[0].device_kind), "rows": rows}
    doc["provenance"] = provenance.provenance()
    results.write_text(args.json, json.dumps(doc, indent=1))


if __name__ == "__main__":
    import sys

    jax.config.update("jax_enable_x64", "--float32" not in sys.argv)
    p = argparse.ArgumentParser(prog="python -m jaxsmpc.bench.physics", description=__doc__.splitlines()[0])
    add_arguments(p)
    sys.exit(main(p.parse_args([a for a in sys.argv[1:] if a != "--float32"])))
