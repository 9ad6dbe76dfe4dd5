"""`jaxsmpc stand`: HyQ held standing by a joint PD with gravity compensation (a check that the physics runs)."""

from __future__ import annotations

import argparse

from jaxsmpc.physics import sim
from jaxsmpc.physics.stand import StandConfig
from sims.scenes import COURSES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=4, help="batch size (default 4)")
    parser.add_argument("--duration", type=float, default=3.0, help="simulated seconds (default 3)")
    parser.add_argument("--scene", default="flat", choices=list(COURSES), help="course (default flat)")
    parser.add_argument("--seed", type=int, default=0, help="base seed of the trials")
    parser.add_argument("--jitter", type=float, default=0.02, help="start joint jitter [rad] (default 0.02)")
    parser.add_argument("--kp", type=float, default=StandConfig.kp)
    parser.add_argument("--kd", type=float, default=StandConfig.kd)
    parser.add_argument("--timestep", type=float, default=sim.SimConfig.timestep, help="physics step [s]")


def main(args: argparse.Namespace) -> int:
    import jax
    import numpy as np

    from jaxsmpc.physics.stand import run

    stand = StandConfig(kp=args.kp, kd=args.kd)
    config = sim.SimConfig(timestep=args.timestep)
    print(
        f"jaxsmpc stand: HyQ joint PD + gravity compensation, {args.trials} trials, {args.duration:g} s, {jax.default_backend()}"
    )
    r = run(args.trials, args.duration, args.scene, args.seed, args.jitter, stand, config, progress=print)
    print(f"\nnominal trunk height {r['nominal']:.4f} m (feet touching the ground)")
    print(" trial  height [m]  error [cm]  min..max after 0.5 s [m]  feet  other contact")
    for i in range(r["trials"]):
        err = (r["height"][i] - r["nominal"]) * 100
        print(
            f" {i:5d}  {r['height'][i]:9.4f}  {err:+9.2f}  {r['min_height'][i]:.4f}..{r['max_height'][i]:.4f}"
            f"            {int(r['feet_in_contact'][i])}/4   {'YES' if r['non_foot_contact'][i] else 'no'}"
        )
    worst = np.max(np.abs(r["height"] - r["nominal"]))
    ok = bool(worst < 0.02 and not r["non_foot_contact"].any() and r["finite"].all())
    rate = r["sim_s"] * r["trials"] / r["run_s"]
    print(
        f"\n{'PASS' if ok else 'FAIL'}: worst height error {worst * 100:.2f} cm (limit 2 cm), "
        f"non-foot contacts in {int(r['non_foot_contact'].sum())} trials"
    )
    print(f"wall time: compile {r['compile_s']:.1f} s, run {r['run_s']:.2f} s ({rate:.1f} robot-s per wall-s)")
    return 0 if ok else 1
