"""Running trials from the schema's per-trial columns: the columns checked against `TRIAL_SETTINGS`
and turned into the closed loop's inputs (controller settings, plant, worlds, reset keys), and a
batch run. The schema itself (`jaxsmpc.evaluator.schema`) stays free of the simulator, so that
reading a study or a report loads neither MuJoCo nor the closed loop."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from jaxsmpc import mpc
from jaxsmpc.control.batch import make_trial, run_batch, with_trunk_controller
from jaxsmpc.control.config import LoopConfig
from jaxsmpc.control.uncertainty import Plant
from jaxsmpc.evaluator.draws import DRAWN, NOISE, noise_of_columns, world_of_columns
from jaxsmpc.evaluator.schema import TRIAL_SETTINGS, course_key, course_name, loop_course
from jaxsmpc.presets import PLANT_SETTINGS, PRESETS
from sims import scenes


def settings_from_columns(columns: Mapping[str, Any], *, horizon: int = 12) -> mpc.ControllerSettings:
    """Batched `jaxsmpc.mpc.ControllerSettings` from columns named as in `TRIAL_SETTINGS`.

    Columns have a leading batch axis (numpy arrays, or lists of strings): preset (B,), sigma_w (B, 3),
    sigma_w_scale (B,), p (B,), R_L (B,) (applies to the -L presets only), tightening (B,),
    truncation (B,), infeasible (B,), omega_max (B, 2). Missing columns take their defaults;
    columns that do not concern the MPC are ignored; unknown names raise."""
    unknown = set(columns) - set(TRIAL_SETTINGS)
    if unknown:
        raise ValueError(f"settings: unknown column(s) {sorted(unknown)}; known: {sorted(TRIAL_SETTINGS)}")
    if "preset" not in columns:
        raise ValueError("settings: the 'preset' column is required (it sets the batch size)")
    if np.ndim(columns["preset"]) != 1:
        raise ValueError(f"preset: expected a 1-D column (B,), got shape {np.shape(columns['preset'])}")
    names = [
        n.decode() if isinstance(n, bytes) else str(n) for n in np.asarray(columns["preset"], dtype=object).ravel()
    ]
    TRIAL_SETTINGS["preset"].check_column(np.asarray(names, dtype=object))
    b = len(names)

    def col(name, tail=()):
        a = (
            np.asarray(columns[name])
            if name in columns
            else np.broadcast_to(np.asarray(TRIAL_SETTINGS[name].default), (b, *tail))
        )
        if a.shape[:1] != (b,) or a.shape[1:] != tail:
            raise ValueError(f"{name}: expected shape {(b, *tail)}, got {a.shape}")
        return a

    sw = col("sigma_w", (3,)).astype(np.float64)
    scale = col("sigma_w_scale").astype(np.float64)
    TRIAL_SETTINGS["sigma_w_scale"].check_column(scale)
    om = col("omega_max", (2,)).astype(np.float64)
    flags = np.array([PRESETS[n] for n in names], dtype=bool).reshape(b, 3)
    r_l = np.where(flags[:, 2], col("R_L").astype(np.float64), 0.0)
    return mpc.make_settings(
        omega_bounds=flags[:, 0],
        chance=flags[:, 1],
        R_L=r_l,
        omega_hi=om,
        omega_lo=-om,
        sigma_w=sw * scale[:, None],
        p=col("p"),
        tightening=col("tightening"),
        truncation=col("truncation"),
        infeasible=col("infeasible"),
        horizon=horizon,
    )


def uses_plant(rows) -> bool:
    """Whether some row sets the plant's uncertainty (`PLANT_SETTINGS`, the ``noise_*`` settings) off
    the deterministic plant (a range counts as set)."""

    def off(k, v):
        return isinstance(v, str) or (k != "push_duration" and float(v) != 0.0)

    return any(k in r and off(k, r[k]) for r in rows for k in (*PLANT_SETTINGS, *NOISE))


def plant_of_columns(config: LoopConfig, columns: Mapping[str, Any], b: int, force: bool | None = None) -> Plant | None:
    """The batched `jaxsmpc.control.uncertainty.Plant` of a batch's columns, or None where every trial
    runs the deterministic plant (``force``: True or False decides instead, e.g. for a whole study).
    Its noise is the trials' ``noise_*`` (ranges drawn per trial) or the config's."""
    cols = {}
    for k in PLANT_SETTINGS:
        a = np.asarray(columns[k], np.float64) if k in columns else np.full(b, TRIAL_SETTINGS[k].default)
        if a.shape != (b,):
            raise ValueError(f"{k}: expected shape ({b},), got {a.shape}")
        TRIAL_SETTINGS[k].check_column(a)
        cols[k] = a
    noise = noise_of_columns(config, columns)
    rows = [{**{k: cols[k][i] for k in PLANT_SETTINGS}, **dict(zip(NOISE, noise[i]))} for i in range(b)]
    if not (uses_plant(rows) if force is None else force):
        return None
    return Plant(**cols, noise=noise)


def trial_inputs(config: LoopConfig, columns: Mapping[str, Any], world: bool | None = None, plant: bool | None = None):
    """Check the named per-trial columns against `TRIAL_SETTINGS` and build the loop's inputs:
    (``config`` with the trunk controller compiled in if a trial asks for it, Trial, reset keys).
    Trials on a course with ranges, or with a world setting off its default, carry per-trial
    worlds (`jaxsmpc.evaluator.draws.world_of_columns`; ``world`` True/False decides instead);
    trials with a plant setting off its default carry the plant's uncertainty (`plant_of_columns`)."""
    if "preset" not in columns:
        raise ValueError("settings: the 'preset' column is required (it sets the batch size)")
    unknown = set(columns) - set(TRIAL_SETTINGS)
    if unknown:
        raise ValueError(f"settings: unknown column(s) {sorted(unknown)}; known: {sorted(TRIAL_SETTINGS)}")
    b = len(np.asarray(columns["preset"], dtype=object).ravel())

    def col(name, dtype=np.float64):
        a = np.asarray(columns[name]) if name in columns else np.full(b, TRIAL_SETTINGS[name].default)
        if a.shape != (b,):
            raise ValueError(f"{name}: expected shape ({b},), got {a.shape}")
        TRIAL_SETTINGS[name].check_column(a)
        return a.astype(dtype) if dtype is not None else a

    course = col("course", None)
    keys = {course_key("course", c) for c in set(map(str, course))}
    if len(keys) != 1 or scenes.load_spec(loop_course(keys.pop())) != scenes.load_spec(config.course):
        raise ValueError(
            f"course: every trial of a batch must use the config's course "
            f"{scenes.load_spec(config.course).name!r}, got {sorted(set(map(course_name, map(str, course))))}"
        )
    speed, phase, seed = col("speed"), col("start_phase"), col("seed", None)
    wbc = np.asarray([str(x) == "wbc" for x in col("stance_mapping", None)], bool)
    config = with_trunk_controller(config, wbc)
    skip = ("speed", "start_phase", "seed", "course", "stance_mapping", "ref_step", *DRAWN, *PLANT_SETTINGS)
    mpc_cols = {k: v for k, v in columns.items() if k not in skip}
    ctrl = settings_from_columns(mpc_cols, horizon=config.mpc.horizon)
    trial, keys = make_trial(
        ctrl,
        speed,
        phase,
        seed,
        wbc,
        world_of_columns(config, columns, world),
        plant_of_columns(config, columns, b, plant),
    )
    return config, trial, keys


def run_trials(
    config: LoopConfig,
    columns: Mapping[str, Any],
    *,
    diagnostics: bool = False,
    start_xy=None,
    mesh=None,
    saved_programs=None,
    world: bool | None = None,
    plant: bool | None = None,
):
    """Run a batch of closed-loop trials on ``config.course``, one entry of each column per trial.

    columns: named as in `TRIAL_SETTINGS` (leading batch axis B; missing ones take their defaults;
    'preset' is required). Returns a `TickLog` (B, T), or ``(TickLog, Diagnostics)`` with
    ``diagnostics``; ``start_xy``, ``mesh`` and ``saved_programs`` as `jaxsmpc.control.batch.run_batch`."""
    config, trial, keys = trial_inputs(config, columns, world, plant)
    return run_batch(
        config, trial, keys, start_xy=start_xy, diagnostics=diagnostics, mesh=mesh, saved_programs=saved_programs
    )
