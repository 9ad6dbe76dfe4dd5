"""Batches of closed-loop trials: per-trial inputs, start states, one compiled program per config.

`make_trial` builds the loop's typed per-trial inputs (`Trial`) from arrays; `run_batch` resets the
simulator at each trial's start position and runs the jitted loop (`jaxsmpc.control.loop.program`),
on one device or spread along the batch axis over a device mesh. Named per-trial columns
(``preset``, ``p``, ``seed``, …) are the evaluator's business: `jaxsmpc.evaluator.run_trials`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsmpc import mpc
from jaxsmpc.control import exported
from jaxsmpc.control.config import LoopConfig
from jaxsmpc.control.logs import ROW_FIELDS, RowLog
from jaxsmpc.control.loop import TickRow, program, run_in_segments
from jaxsmpc.control.tick import Trial
from jaxsmpc.physics import sim


def make_trial(
    settings: mpc.ControllerSettings, speed, start_phase, seed, wbc, world=None, plant=None
) -> tuple[Trial, jax.Array]:
    """The loop's inputs for B trials: controller settings (batched), forward speed [m/s] (B,),
    start phase in [0, 1) (B,), integer seeds (B,), and (B,) bool: stance torques from the trunk
    controller (eq 59) instead of the Jacobian transpose. Returns (Trial, reset keys (B, 2)): trial
    i's start jitter comes from PRNGKey(seed_i), its measurement noise from a key folded from it.
    ``world``: a batched `jaxsmpc.physics.world.World` (each trial's course and robot), or None;
    ``plant``: a batched `jaxsmpc.control.uncertainty.Plant` (estimator, latency, pushes), or None."""
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seed, jnp.uint32))
    noise_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
    trial = Trial(
        jax.tree.map(jnp.asarray, settings),
        jnp.asarray(speed),
        jnp.asarray(start_phase),
        noise_keys,
        jnp.asarray(wbc),
        world,
        None if plant is None else jax.tree.map(jnp.asarray, plant),
    )
    return trial, keys


def with_trunk_controller(config: LoopConfig, wbc) -> LoopConfig:
    """``config`` with the trunk controller compiled in when some trial of ``wbc`` (B,) uses it."""
    if not config.trunk_controller and bool(np.any(np.asarray(wbc))):
        return dataclasses.replace(config, trunk_controller=True)
    return config


def _on_mesh(tree, mesh: jax.sharding.Mesh, batch: int):
    """device_put every leaf with a leading batch axis along mesh axis 'batch'; replicate the rest."""

    def put(a):
        a = jnp.asarray(a)
        spec = (
            jax.sharding.PartitionSpec("batch", *([None] * (a.ndim - 1)))
            if a.ndim and a.shape[0] == batch
            else jax.sharding.PartitionSpec()
        )
        return jax.device_put(a, jax.sharding.NamedSharding(mesh, spec))

    return jax.tree.map(put, tree)


def run_batch(
    config: LoopConfig,
    trial: Trial,
    keys: jax.Array,
    *,
    start_xy=None,
    diagnostics: bool = False,
    mesh: jax.sharding.Mesh | None = None,
    saved_programs: str | None = None,
):
    """Run B trials of ``config`` from `make_trial`'s (trial, keys); returns a `TickLog` (B, T), or
    ``(TickLog, Diagnostics)`` with ``diagnostics``.

    start_xy: (B, 2) trunk start positions [m] (default: the course start, the origin).
    mesh: a `jax.sharding.Mesh` with a 'batch' axis: the trials and their start states are placed
    along it so the one jitted program runs spread over its devices (B a multiple of its size).
    saved_programs: a folder of programs saved after their first trace (`jaxsmpc.control.exported`;
    None: trace as usual); used only without a mesh and without diagnostics. With
    ``config.progress_every`` > 0 (and no diagnostics) the loop runs in host-driven segments with a
    progress line after each (`jaxsmpc.control.loop.run_in_segments`).
    Compiles once per config, batch size and placement."""
    b = int(np.shape(keys)[0])
    xy = np.zeros((b, 2)) if start_xy is None else np.asarray(start_xy, float)
    if xy.shape != (b, 2) or not np.all(np.isfinite(xy)) or np.any(np.abs(xy) > 50.0):
        raise ValueError(f"start_xy: expected finite (B, 2) = ({b}, 2) positions within ±50 m, got {xy.tolist()}")
    if trial.wbc.shape != (b,) or (bool(jnp.any(trial.wbc)) and not config.trunk_controller):
        raise ValueError(
            "wbc: trials with the trunk controller need a LoopConfig with trunk_controller=True "
            "(see with_trunk_controller)"
        )
    prog = program(config, bool(diagnostics))
    m = prog.model
    if mesh is not None:
        keys = _on_mesh(keys, mesh, b)
        m = jax.device_put(m, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))
        trial = _on_mesh(trial, mesh, b)
    rows = [np.nonzero(np.all(xy == u, axis=1))[0] for u in np.unique(xy, axis=0)]
    if trial.world is None:
        parts = [sim.reset(m, keys[r] if len(rows) > 1 else keys, terrain=prog.terrain, xy=xy[r[0]]) for r in rows]
    else:  # each trial stands on its own course
        terr = trial.world.terrain
        parts = [
            sim.reset(
                m,
                keys[r] if len(rows) > 1 else keys,
                xy=xy[r[0]],
                per_trial_terrain=(jax.tree.map(lambda a: a[r], terr) if len(rows) > 1 else terr),
            )
            for r in rows
        ]
    if len(parts) == 1:
        data0 = parts[0]
    else:
        order = np.argsort(np.concatenate(rows))
        data0 = jax.tree.map(lambda *a: jnp.concatenate(a)[order], *parts)
    if mesh is not None:
        data0 = _on_mesh(data0, mesh, b)
    if config.progress_every > 0 and not diagnostics:  # progress lines between host-driven segments
        folder = saved_programs if mesh is None else None
        rows = TickRow(RowLog(*[0] * len(ROW_FIELDS)))  # the rows' tree (no diagnostics)

        def call(carry, trl, k0):
            tree = jax.tree.structure((carry, rows))
            return exported.run(prog.segment, config, (carry, trl, k0), folder, tag="segment", out_tree=tree)

        return run_in_segments(prog, config, trial, data0, call=call)
    if saved_programs is not None and mesh is None:
        return exported.run(prog.run, config, (trial, data0), saved_programs, diagnostics=bool(diagnostics))
    return prog.run(trial, data0)
