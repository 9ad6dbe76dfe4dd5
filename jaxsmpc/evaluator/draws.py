"""What a trial draws: its course (from a course with ranges), its robot and its measurement noise.

A study may give a range, ``{uniform = [lo, hi]}``, for a box's value in a course file and for the
world settings of `WORLD_SETTINGS` (payload, foot friction, torque limit, measurement noise).
`resolve(row)` draws one trial's world settings and `course_of(row)` its course, from generators
seeded by the trial's seed (one stream per quantity, so adding a range leaves the others' draws
as they were): the batch that runs a trial and the row that records it draw the same values, and
trial i of every setting draws the same world (common random numbers). `world_of_columns` turns a
batch's columns into the `jaxsmpc.physics.world.World` the closed loop runs with.
"""

from __future__ import annotations

import functools
import zlib
from collections.abc import Mapping
from typing import Any

import numpy as np

from jaxsmpc.evaluator.schema import TRIAL_SETTINGS, loop_course
from sims import scenes

# settings that change the simulated model (a trial off their defaults carries a per-trial world)
WORLD_SETTINGS = ("payload_mass", "payload_com", "foot_friction", "torque_limit", "mpc_model")
# the measurement noise: drawn like them, carried by the world where there is one, else by the
# plant's uncertainty (`jaxsmpc.control.uncertainty`), which needs no per-trial model
NOISE = ("noise_theta", "noise_omega", "noise_pos", "noise_vel")
DRAWN = WORLD_SETTINGS + NOISE


def _range(v) -> tuple[float, float] | None:
    if isinstance(v, str) and v.startswith("uniform("):
        lo, hi = (float(x) for x in v[len("uniform(") : -1].split(","))
        return lo, hi
    return None


def resolve(row: Mapping[str, Any]) -> dict[str, Any]:
    """The row with every ranged world setting drawn for its trial (seed)."""
    out = dict(row)
    for k in DRAWN:
        v = row.get(k)
        vals = list(v) if isinstance(v, (tuple, list)) else [v]
        if not any(_range(x) for x in vals):
            continue
        rng = np.random.default_rng(np.random.SeedSequence([int(row["seed"]), zlib.crc32(k.encode())]))
        drawn = [float(rng.uniform(*_range(x))) if _range(x) else x for x in vals]
        out[k] = tuple(drawn) if isinstance(v, (tuple, list)) else drawn[0]
    return out


def course_of(row: Mapping[str, Any]) -> tuple[scenes.Course, dict[str, float]]:
    """(the trial's course, its values as columns; none for a course without ranges)."""
    return _spec(str(row["course"])).draw(int(row["seed"]))


def draws(row: Mapping[str, Any]) -> tuple[scenes.Course, dict[str, Any], dict[str, float]]:
    """(course, resolved row, course columns) of one trial row."""
    course, cols = course_of(row)
    return course, resolve(row), cols


@functools.lru_cache(maxsize=64)
def _spec(key: str) -> scenes.CourseSpec:
    return scenes.load_spec(loop_course(key))


def is_default(k: str, v) -> bool:
    d = TRIAL_SETTINGS[k].default
    return (tuple(v) == tuple(d)) if isinstance(d, tuple) else v == d


def uses_world(spec: scenes.CourseSpec, rows) -> bool:
    """Whether trials run with per-trial worlds: the course has ranges or some world setting of some
    row differs from its default (the nominal robot on the config's course otherwise)."""
    return spec.is_random or any(not is_default(k, r[k]) for r in rows for k in WORLD_SETTINGS if k in r)


def world_of_columns(config, columns: Mapping[str, Any], force: bool | None = None):
    """The batched `World` of a batch's columns (named as in `TRIAL_SETTINGS`, leading axis B), or
    None where every trial walks the config's course with the nominal robot (``force``: True or
    False decides instead, e.g. for a whole study so that all its batches compile one program)."""
    from jaxsmpc.physics import world

    b = len(np.asarray(columns["preset"], dtype=object).ravel())
    spec = scenes.load_spec(config.course)
    rows = []
    for i in range(b):
        r = {k: _item(columns[k], i) for k in DRAWN if k in columns}
        r["seed"] = int(np.asarray(columns.get("seed", np.zeros(b, int)))[i])
        rows.append(resolve(r))
    if not (uses_world(spec, rows) if force is None else force):
        return None
    for r in rows:  # a drawn value must lie within the setting's range (it does: the bounds were checked)
        for k in DRAWN:
            if k in r and not (k == "foot_friction" and r[k] == "course"):
                TRIAL_SETTINGS[k].check(k, list(r[k]) if isinstance(r[k], tuple) else r[k])
    mj, m = _nominal(spec, config.sim)
    noise = noise_of_rows(config, rows)
    items = []
    for r in rows:
        course = spec.draw(r["seed"])[0] if spec.is_random else spec.nominal()
        ff = r.get("foot_friction", "course")
        items.append(
            dict(
                course=course,
                payload_mass=float(r.get("payload_mass", 0.0)),
                payload_com=tuple(r.get("payload_com", (0.0, 0.0, 0.0))),
                foot_friction=None if ff == "course" else float(ff),
                torque_limit=float(r.get("torque_limit", 150.0)),
                noise=list(noise[len(items)]),
                mpc_model=str(r.get("mpc_model", "nominal")),
            )
        )
    return world.world_batch(mj, m, items, mpc_nominal=(config.mpc.mass, config.mpc.inertia))


def noise_of_rows(config, rows) -> np.ndarray:
    """(B, 4) standard deviations of the noise on Θ, ω, position, velocity of resolved rows: each
    trial's setting, or the config's ``noise_*`` where the trial's is 0."""
    cfg_noise = [getattr(config, k) for k in NOISE]
    return np.array(
        [[float(r[k]) if k in r and float(r[k]) != 0.0 else c for k, c in zip(NOISE, cfg_noise)] for r in rows], float
    ).reshape(len(rows), len(NOISE))


def noise_of_columns(config, columns: Mapping[str, Any]) -> np.ndarray:
    """`noise_of_rows` of a batch's columns (ranges drawn per trial, as `world_of_columns` draws them)."""
    b = len(np.asarray(columns["preset"], dtype=object).ravel())
    seeds = np.asarray(columns.get("seed", np.zeros(b, int)))
    rows = [
        resolve({**{k: _item(columns[k], i) for k in NOISE if k in columns}, "seed": int(seeds[i])}) for i in range(b)
    ]
    for r in rows:
        for k in NOISE:
            if k in r:
                TRIAL_SETTINGS[k].check(k, r[k])
    return noise_of_rows(config, rows)


@functools.lru_cache(maxsize=8)
def _nominal(spec, sim_config):
    from jaxsmpc.physics import sim

    return sim.load(spec.nominal(), sim_config)


def _item(col, i):
    """Row i of a column (a list, a NumPy array, or a JAX array the sweep placed on its devices)
    as a Python value."""
    a = col[i] if isinstance(col, (list, tuple)) else np.asarray(col)[i]
    if isinstance(a, np.ndarray):
        return tuple(a.tolist())
    if isinstance(a, (np.generic,)):
        return a.item()
    return a
