"""Sweeps: a TOML study file -> a grid of trial settings -> batched closed-loop runs -> parquet rows.

A study file (format in ``sweeps/README.md``) names a grid and/or a list of cases over any key of
`jaxsmpc.logs.TRIAL_SETTINGS`, a number of seeded trials per setting, and static loop options.
`load_study` validates the whole file before anything is computed; `run_study` expands it into
trials, groups them by course (the one static setting) and stance mapping (a batch with any 'wbc'
trial runs the trunk QP for all of its trials), cuts each group into chunks of
``batch_size`` trials, pads every chunk to the same batch size (one compile serves all chunks),
places the batch on all local JAX devices along the batch axis when there are several, runs it,
reduces the tick log to per-trial metrics on the device (`jaxsmpc.metrics`) and writes one parquet
file per chunk with `jaxsmpc.results`.

Chunks are defined by the study and the batch size only (not by the devices, the shard or what is
already on disk) and are named ``part-<index>-<hash of its rows>``: a killed sweep resumed with
``resume=True`` skips exactly the chunks whose files exist, and ``shard=(i, n)`` runs chunks
``i, i+n, i+2n, ...`` so n processes (or machines sharing the folder) cover the study once.

Columns of a trial row: ``study, setting_id, trial, chunk`` | every trial setting (vectors split
into ``_x/_y/_z`` columns, plus the effective ``sigma_w_eff_*`` = sigma_w · sigma_w_scale) |
the metrics of `jaxsmpc.metrics.metric_columns` and ``outcome_name`` | timing: ``batch_wall_s``
(wall time of the batch's closed-loop call, first call of a process includes the compile, flagged
by ``includes_compile``), ``batch_compile_s`` (the part of it JAX spent tracing, lowering and
compiling, from `jax.monitoring`'s compile events), ``tc_ms`` (= batch_wall_s / ticks: wall time per MPC tick of the whole
batch, Table 6's t_c on this hardware), ``tc_trial_ms`` (= tc_ms / padded batch size),
``batch_size``, ``n_devices``.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import itertools
import json
import math
import re
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxsmpc import metrics, results
from jaxsmpc.logs import TRIAL_SETTINGS, Outcome, TickLog

Runner = Callable[[dict[str, np.ndarray]], TickLog]

PRESETS = ("MPC", "MPC-C", "SMPC", "MPC-L", "MPC-CL", "SMPC-L")
CHOICES: dict[str, tuple[str, ...]] = {
    "preset": PRESETS,
    "tightening": ("gaussian", "chebyshev"),
    "infeasible": ("truncate", "soften", "fallback"),
    "course": ("pallets", "flat"),
    "stance_mapping": ("jt", "wbc"),
}
STUDY_KEYS = {
    "name": "study name, also the default output folder results/<name>/ (letters, digits, _ . -)",
    "description": "free text",
    "trials": "seeded trials per setting, integer >= 1",
    "batch_size": "trials per batch (chunk), integer >= 1",
    "store_traces": "store per-tick traces of the first trial of each setting, true/false",
}
SECTIONS = {
    "study": "study options: " + ", ".join(STUDY_KEYS),
    "loop": "static closed-loop options (fields of jaxsmpc.closed_loop.LoopConfig)",
    "fixed": "trial settings held fixed for the whole study",
    "grid": "trial settings swept as a cartesian product: key = [values]",
    "cases": "array of tables [[cases]], each a set of trial settings; combined with the grid",
}
TS = 0.04  # MPC sampling time, s (thesis: 25 Hz)
_NAME_RE = re.compile(r"^[A-Za-z0-9_.-]+$")
TRACE_FIELDS = ("omega", "omega_pred", "omega_ref", "theta", "theta_ref", "ldot")


class StudyError(ValueError):
    """A sweep file that cannot be run; the message names the offending key and the allowed values."""


# --------------------------------------------------------------------------------------------
# Validation of single setting values


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _num(where: str, v: Any, lo: float | None = None, hi: float | None = None, *, lo_open=False, hi_open=False,
         integer=False) -> float | int:
    kind = "an integer" if integer else "a number"
    rng = (
        f" in {'(' if lo_open else '['}{'-inf' if lo is None else lo}, "
        f"{'inf' if hi is None else hi}{')' if hi_open or hi is None else ']'}"
    )
    if integer and not (isinstance(v, int) and not isinstance(v, bool)):
        raise StudyError(f"{where}: expected {kind}{rng}, got {v!r}")
    if not _is_num(v):
        raise StudyError(f"{where}: expected {kind}{rng}, got {v!r}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise StudyError(f"{where}: {v!r} out of range, allowed {kind}{rng}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise StudyError(f"{where}: {v!r} out of range, allowed {kind}{rng}")
    return int(v) if integer else float(v)


def _vec(where: str, v: Any, n: int, lo: float, *, lo_open: bool) -> tuple[float, ...]:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise StudyError(f"{where}: expected a list of {n} numbers, got {v!r}")
    return tuple(_num(f"{where}[{i}]", x, lo, lo_open=lo_open) for i, x in enumerate(v))


def _choice(where: str, v: Any, allowed: tuple[str, ...]) -> str:
    if v not in allowed:
        raise StudyError(f"{where}: {v!r} is not one of {', '.join(allowed)}")
    return v


def _sigma_w(where: str, v: Any) -> tuple[float, ...]:
    if isinstance(v, str):
        if not v.startswith("file:"):
            raise StudyError(f"{where}: expected 3 variances [x, y, z] or \"file:PATH\", got {v!r}")
        path = Path(v[5:])
        if not path.is_file():
            raise StudyError(f"{where}: noise estimate {str(path)!r} not found (written by jaxsmpc estimate-noise)")
        try:
            v = results.read_noise_estimate(path)["sigma_w"]
        except ValueError as e:
            raise StudyError(f"{where}: {e}") from None
    return _vec(where, v, 3, 0.0, lo_open=False)


def _start_phase(where: str, v: Any) -> float | str:
    if v == "spread":
        return v
    if isinstance(v, str):
        raise StudyError(f"{where}: expected a number in [0, 1) or \"spread\", got {v!r}")
    return _num(where, v, 0.0, 1.0, hi_open=True)


VALIDATORS: dict[str, Callable[[str, Any], Any]] = {
    "preset": lambda w, v: _choice(w, v, CHOICES["preset"]),
    "sigma_w": _sigma_w,
    "sigma_w_scale": lambda w, v: _num(w, v, 0.0),
    "p": lambda w, v: _num(w, v, 0.0, 1.0, lo_open=True, hi_open=True),
    "R_L": lambda w, v: _num(w, v, 0.0),
    "tightening": lambda w, v: _choice(w, v, CHOICES["tightening"]),
    "truncation": lambda w, v: _num(w, v, 1, 12, integer=True),
    "infeasible": lambda w, v: _choice(w, v, CHOICES["infeasible"]),
    "omega_max": lambda w, v: _vec(w, v, 2, 0.0, lo_open=True),
    "speed": lambda w, v: _num(w, v, 0.0, 0.5),
    "start_phase": _start_phase,
    "seed": lambda w, v: _num(w, v, 0, 2**31 - 1, integer=True),
    "course": lambda w, v: _choice(w, v, CHOICES["course"]),
    "stance_mapping": lambda w, v: _choice(w, v, CHOICES["stance_mapping"]),
}


def _generic_validator(key: str) -> Callable[[str, Any], Any]:
    """For a setting the closed loop added to TRIAL_SETTINGS later: check the type of its default."""
    default = TRIAL_SETTINGS[key][0]

    def check(where: str, v: Any) -> Any:
        if isinstance(default, bool):
            if not isinstance(v, bool):
                raise StudyError(f"{where}: expected true or false, got {v!r}")
            return v
        if isinstance(default, int):
            return _num(where, v, integer=True)
        if isinstance(default, float):
            return _num(where, v)
        if isinstance(default, str):
            if not isinstance(v, str):
                raise StudyError(f"{where}: expected a string, got {v!r}")
            return v
        if isinstance(default, (tuple, list)):
            return _vec(where, v, len(default), -math.inf, lo_open=False)
        raise StudyError(f"{where}: cannot be set from a sweep file")

    return check


def validate_setting(key: str, value: Any, where: str | None = None) -> Any:
    """Check one trial-setting value; returns it normalised (tuples for vectors, floats/ints)."""
    where = where or key
    if key not in TRIAL_SETTINGS:
        raise StudyError(f"{where}: unknown setting {key!r}; allowed: {', '.join(TRIAL_SETTINGS)}")
    return VALIDATORS.get(key, _generic_validator(key))(where, value)


def _defaults() -> dict[str, Any]:
    return {k: validate_setting(k, d, f"default {k}") for k, (d, _) in TRIAL_SETTINGS.items()}


# --------------------------------------------------------------------------------------------
# The study


@dataclasses.dataclass(frozen=True)
class Study:
    """A validated study. ``settings`` holds one fully resolved dict per grid point/case."""

    name: str
    description: str
    trials: int
    batch_size: int
    store_traces: bool
    loop: Mapping[str, Any]
    settings: tuple[Mapping[str, Any], ...]
    swept: tuple[str, ...]  # setting keys that take more than one value
    source: str = ""

    @property
    def n_trials(self) -> int:
        return self.trials * len(self.settings)

    def resolved(self) -> dict:
        """JSON-able resolved form (written to config.json); its hash is the study's fingerprint."""
        return {
            "name": self.name,
            "description": self.description,
            "trials": self.trials,
            "batch_size": self.batch_size,
            "store_traces": self.store_traces,
            "loop": dict(self.loop),
            "swept": list(self.swept),
            "settings": [{k: _jsonable(v) for k, v in s.items()} for s in self.settings],
        }

    def fingerprint(self) -> str:
        return _hash(self.resolved())


def _jsonable(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _hash(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:12]


def parse_study(doc: Mapping[str, Any], *, default_name: str = "study", source: str = "") -> Study:
    """Validate a parsed sweep file and expand its grid/cases into resolved settings."""
    for sec in doc:
        if sec not in SECTIONS:
            raise StudyError(f"unknown section [{sec}]; allowed: " + "; ".join(f"[{k}] {v}" for k, v in SECTIONS.items()))
    st = doc.get("study", {})
    if not isinstance(st, dict):
        raise StudyError("[study] must be a table")
    for k in st:
        if k not in STUDY_KEYS:
            raise StudyError(f"study.{k}: unknown key; allowed: " + "; ".join(f"{a} ({b})" for a, b in STUDY_KEYS.items()))
    name = st.get("name", default_name)
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise StudyError(f"study.name: {name!r} must be letters, digits, '_', '.', '-'")
    description = st.get("description", "")
    if not isinstance(description, str):
        raise StudyError("study.description: expected a string")
    trials = _num("study.trials", st.get("trials", 1), 1, 10**6, integer=True)
    batch_size = _num("study.batch_size", st.get("batch_size", 32), 1, 10**6, integer=True)
    store_traces = st.get("store_traces", True)
    if not isinstance(store_traces, bool):
        raise StudyError(f"study.store_traces: expected true or false, got {store_traces!r}")

    loop = doc.get("loop", {})
    if not isinstance(loop, dict):
        raise StudyError("[loop] must be a table")

    base = _defaults()
    fixed = doc.get("fixed", {})
    if not isinstance(fixed, dict):
        raise StudyError("[fixed] must be a table of settings")
    for k, v in fixed.items():
        base[k] = validate_setting(k, v, f"fixed.{k}")

    grid = doc.get("grid", {})
    if not isinstance(grid, dict):
        raise StudyError("[grid] must be a table of key = [values]")
    axes: list[tuple[str, list]] = []
    for k, vals in grid.items():
        if k in fixed:
            raise StudyError(f"grid.{k}: also set in [fixed]; set it in one place")
        if not isinstance(vals, list) or not vals:
            raise StudyError(f"grid.{k}: expected a non-empty list of values, got {vals!r} (single values go in [fixed])")
        norm = [validate_setting(k, v, f"grid.{k}[{i}]") for i, v in enumerate(vals)]
        if len(set(norm)) != len(norm):
            raise StudyError(f"grid.{k}: duplicated values in {vals!r}")
        axes.append((k, norm))

    cases = doc.get("cases", [{}])
    if not isinstance(cases, list) or not all(isinstance(c, dict) for c in cases) or not cases:
        raise StudyError("cases: expected an array of tables [[cases]]")
    norm_cases = []
    for i, c in enumerate(cases):
        nc = {}
        for k, v in c.items():
            if k in grid or k in fixed:
                where = "swept in [grid]" if k in grid else "set in [fixed]"
                raise StudyError(f"cases[{i}].{k}: also {where}; set it in one place")
            nc[k] = validate_setting(k, v, f"cases[{i}].{k}")
        norm_cases.append(nc)

    settings = []
    for c in norm_cases:
        for combo in itertools.product(*(vals for _, vals in axes)):
            s = dict(base)
            s.update(c)
            s.update({k: v for (k, _), v in zip(axes, combo, strict=True)})
            settings.append(s)
    keys = [json.dumps({k: _jsonable(v) for k, v in s.items()}, sort_keys=True) for s in settings]
    if len(set(keys)) != len(keys):
        raise StudyError("cases/grid: some settings occur twice; every case × grid point must differ")
    swept = tuple(k for k in TRIAL_SETTINGS if len({json.dumps(_jsonable(s[k])) for s in settings}) > 1)
    return Study(name, description, trials, batch_size, store_traces, dict(loop), tuple(settings), swept, source)


def load_study(path: str | Path) -> Study:
    """Read and validate a sweep file. Raises `StudyError` naming the bad key before any compute."""
    path = Path(path)
    if not path.is_file():
        raise StudyError(f"{path}: no such sweep file")
    try:
        doc, text = results.read_toml(path)
    except ValueError as e:
        raise StudyError(str(e)) from None
    try:
        return parse_study(doc, default_name=path.stem, source=text)
    except StudyError as e:
        raise StudyError(f"{path}: {e}") from None


# --------------------------------------------------------------------------------------------
# Trials and chunks


@dataclasses.dataclass(frozen=True)
class Chunk:
    index: int
    course: str
    trials: tuple[tuple[int, int], ...]  # (setting_id, trial)
    name: str
    stance_mapping: str = "jt"

    @property
    def group(self) -> tuple[str, str]:
        """Chunks of one group share a compiled closed loop."""
        return self.course, self.stance_mapping


def trial_settings(study: Study, setting_id: int, trial: int) -> dict[str, Any]:
    """Settings of one trial: the setting's values, seed = base seed + trial, spread start phase."""
    s = dict(study.settings[setting_id])
    s["seed"] = int(s["seed"]) + trial
    if s["start_phase"] == "spread":
        s["start_phase"] = trial / study.trials
    return s


def plan_chunks(study: Study, batch_size: int | None = None) -> list[Chunk]:
    """The study's chunks: trials grouped by course and stance mapping (in order of appearance),
    then cut by batch size. The stance mapping is array data in the closed loop, but a batch with
    one 'wbc' trial runs the trunk QP (eq 59) for all of its trials; a group per mapping keeps
    the 'jt' batches free of it."""
    bs = batch_size or study.batch_size
    group = [(s["course"], s.get("stance_mapping", "jt")) for s in study.settings]
    chunks: list[Chunk] = []
    for course, mapping in dict.fromkeys(group):
        ids = [(i, t) for i, g in enumerate(group) if g == (course, mapping) for t in range(study.trials)]
        for j in range(0, len(ids), bs):
            part = tuple(ids[j : j + bs])
            h = _hash(
                {
                    "loop": dict(study.loop),
                    "rows": [{k: _jsonable(v) for k, v in trial_settings(study, i, t).items()} for i, t in part],
                    "ids": part,
                }
            )
            k = len(chunks)
            chunks.append(Chunk(k, course, part, f"part-{k:05d}-{h}", mapping))
    return chunks


def settings_batch(study: Study, chunk: Chunk, pad_to: int) -> dict[str, np.ndarray]:
    """Settings arrays of a chunk (leading axis = pad_to); padding repeats the chunk's last trial."""
    rows = [trial_settings(study, i, t) for i, t in chunk.trials]
    rows += [rows[-1]] * (pad_to - len(rows))
    out = {}
    for k in TRIAL_SETTINGS:
        vals = [r[k] for r in rows]
        v0 = vals[0]
        if isinstance(v0, str):
            out[k] = np.array(vals)
        elif isinstance(v0, bool):
            out[k] = np.array(vals, bool)
        elif isinstance(v0, int):
            out[k] = np.array(vals, np.int32)
        else:
            out[k] = np.array(vals, np.float64)
    return out


def _setting_columns(s: Mapping[str, Any]) -> dict[str, Any]:
    cols: dict[str, Any] = {}
    for k in TRIAL_SETTINGS:
        v = s[k]
        if isinstance(v, tuple):
            for ax, x in zip("xyz", v):
                cols[f"{k}_{ax}"] = x
        else:
            cols[k] = v
    for ax, x in zip("xyz", s["sigma_w"]):
        cols[f"sigma_w_eff_{ax}"] = x * s["sigma_w_scale"]
    return cols


# --------------------------------------------------------------------------------------------
# Running


def _with_overrides(default: Any, where: str, over: Mapping[str, Any]) -> Any:
    """`dataclasses.replace` of a frozen config, recursing into nested dataclass fields (TOML subtables)."""
    names = {f.name: f for f in dataclasses.fields(default)}
    kw = {}
    for k, v in over.items():
        if k not in names:
            raise StudyError(f"{where}.{k}: unknown option; allowed: {', '.join(sorted(names))}")
        cur = getattr(default, k)
        if isinstance(v, dict):
            if not dataclasses.is_dataclass(cur):
                raise StudyError(f"{where}.{k}: expected a value, got a table")
            v = _with_overrides(cur, f"{where}.{k}", v)
        elif isinstance(v, list):
            v = tuple(v)
        kw[k] = v
    try:
        return dataclasses.replace(default, **kw)
    except (TypeError, ValueError) as e:
        raise StudyError(f"{where}: {e}") from None


def loop_config(loop: Mapping[str, Any], course: str) -> Any:
    """The `jaxsmpc.closed_loop.LoopConfig` of a study's [loop] table for one course (validated)."""
    from jaxsmpc import closed_loop

    if "course" in loop:
        raise StudyError("loop.course: the course is a trial setting; set it in [fixed] or [grid]")
    return _with_overrides(closed_loop.LoopConfig(course=course), "loop", loop)


def default_runner(loop: Mapping[str, Any]) -> Runner:
    """`jaxsmpc.closed_loop.run_batch` with a `LoopConfig` from the study's [loop] table.

    One config per course (the course is static in the closed loop). When the settings arrive
    sharded over several devices (see `run_study`), the loop's inputs are placed with the same
    batch-axis sharding so that one jitted program runs spread over all the devices.
    """
    try:
        from jaxsmpc import closed_loop
    except ImportError as e:
        raise StudyError(f"the closed loop is not available ({e}); cannot run a sweep") from None
    loop_config(loop, "flat")  # validate before any compute
    configs: dict[str, Any] = {}

    def run(settings: dict[str, Any]) -> TickLog:
        course = str(np.asarray(settings["course"])[0])
        if course not in configs:
            configs[course] = loop_config(loop, course)
        cfg = configs[course]
        sharding = getattr(settings.get("p"), "sharding", None)
        if sharding is None or len(sharding.device_set) < 2:
            return closed_loop.run_batch(cfg, settings)
        return _run_batch_sharded(closed_loop, cfg, settings, sharding.mesh)

    return run


def _shard_tree(tree: Any, mesh: jax.sharding.Mesh, batch: int) -> Any:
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


def _run_batch_sharded(closed_loop: Any, cfg: Any, settings: dict[str, Any], mesh: jax.sharding.Mesh) -> TickLog:
    """`closed_loop.run_batch` with its inputs (trials, initial sim state) sharded along the batch."""
    from jaxsmpc import sim

    # The same three steps as closed_loop.run_batch, with the inputs placed on the mesh.

    cfg = closed_loop.config_for(cfg, settings)
    trial, keys = closed_loop.trial_inputs(cfg, settings)
    b = int(np.shape(keys)[0])
    run, _, m, terrain = closed_loop._program(cfg)
    keys = _shard_tree(keys, mesh, b)
    m_all = jax.device_put(m, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))  # replicated
    data0 = _shard_tree(sim.reset(m_all, keys, terrain=terrain), mesh, b)
    return run(_shard_tree(trial, mesh, b), data0)


def _place(settings: dict[str, np.ndarray], devices: list) -> dict[str, Any]:
    """Shard the numeric settings along the batch axis over `devices` (no-op for one device)."""
    if len(devices) < 2:
        return settings
    mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
    out = {}
    for k, v in settings.items():
        if v.dtype.kind in "biuf":
            spec = jax.sharding.PartitionSpec("batch", *([None] * (v.ndim - 1)))
            out[k] = jax.device_put(v, jax.sharding.NamedSharding(mesh, spec))
        else:
            out[k] = v
    return out


def _trace_frame(study: Study, chunk: Chunk, log: TickLog) -> pd.DataFrame:
    """Long table of the ticks of the chunk's first-trial-of-a-setting elements."""
    frames = []
    ts = float(study.loop.get("mpc", {}).get("ts", TS))
    for b, (sid, t) in enumerate(chunk.trials):
        if t != 0:
            continue
        valid = np.asarray(log.valid[b]).astype(bool)
        ticks = np.nonzero(valid)[0]
        d = {"setting_id": sid, "trial": t, "tick": ticks, "time": ticks * ts}
        for f in TRACE_FIELDS:
            a = np.asarray(getattr(log, f)[b])[ticks]
            for i, ax in enumerate("xyz"):
                d[f"{f}_{ax}"] = a[:, i]
        for i, ax in enumerate("xy"):
            d[f"omega_lo_{ax}"] = float(np.asarray(log.omega_lo[b])[i])
            d[f"omega_hi_{ax}"] = float(np.asarray(log.omega_hi[b])[i])
        d["cost"] = np.asarray(log.cost[b])[ticks]
        d["qp_path"] = np.asarray(log.qp_path[b])[ticks]
        frames.append(pd.DataFrame(d))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


# JAX reports how long tracing, lowering and XLA compilation took through jax.monitoring; summed
# over a runner call, that is the compile part of its wall time.
_COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
_compile_seconds = [0.0]


def _on_duration(event: str, seconds: float, **_) -> None:
    if event in _COMPILE_EVENTS:
        _compile_seconds[0] += seconds


jax.monitoring.register_event_duration_secs_listener(_on_duration)


def run_chunk(study: Study, chunk: Chunk, runner: Runner, pad_to: int, devices: list) -> tuple[pd.DataFrame, pd.DataFrame, float]:
    """Run one chunk; returns (trial rows, traces, wall time of the runner call)."""
    settings = _place(settings_batch(study, chunk, pad_to), devices)
    c0 = _compile_seconds[0]
    t0 = time.perf_counter()
    log = runner(settings)
    log = jax.block_until_ready(log)
    wall = time.perf_counter() - t0
    compile_s = min(_compile_seconds[0] - c0, wall)
    m = jax.device_get(metrics.trial_metrics_jit(log))
    n_ticks = int(np.shape(log.valid)[1])
    rows = []
    for b, (sid, t) in enumerate(chunk.trials):
        r: dict[str, Any] = {"study": study.name, "setting_id": sid, "trial": t, "chunk": chunk.index}
        r.update(_setting_columns(trial_settings(study, sid, t)))
        for k in metrics.metric_columns():
            r[k] = np.asarray(m[k])[b].item()
        r["outcome_name"] = Outcome(r["outcome"]).name if r["outcome"] in set(Outcome) else "UNKNOWN"
        r["batch_wall_s"] = wall
        r["batch_compile_s"] = compile_s
        r["tc_ms"] = 1e3 * wall / n_ticks
        r["tc_trial_ms"] = 1e3 * wall / n_ticks / pad_to
        r["batch_size"] = pad_to
        r["n_devices"] = len(devices)
        rows.append(r)
    traces = _trace_frame(study, chunk, log) if study.store_traces else pd.DataFrame()
    return pd.DataFrame(rows), traces, wall


def parse_shard(text: str) -> tuple[int, int]:
    """'i/N' with 0 <= i < N -> (i, N)."""
    m = re.fullmatch(r"(\d+)/(\d+)", text.strip())
    if not m or not (0 <= int(m.group(1)) < int(m.group(2))):
        raise StudyError(f"--shard: expected i/N with 0 <= i < N (0-based), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def run_study(
    study: Study,
    out: str | Path,
    *,
    runner: Runner | None = None,
    resume: bool = False,
    shard: tuple[int, int] = (0, 1),
    batch_size: int | None = None,
    devices: list | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[str]:
    """Run the study's chunks of this shard into `out`; returns the names of the chunks run now."""
    out = Path(out)
    if batch_size is not None:
        study = dataclasses.replace(study, batch_size=_num("--batch-size", batch_size, 1, 10**6, integer=True))
    devices = list(jax.local_devices()) if devices is None else list(devices)
    say = progress or (lambda s: print(s, file=sys.stderr, flush=True))
    chunks = plan_chunks(study)
    i, n = shard
    mine = [c for c in chunks if c.index % n == i]

    cfg_path = out / results.CONFIG_FILE
    fp = study.fingerprint()
    if cfg_path.exists():
        old = results.read_json(cfg_path).get("fingerprint")
        if old != fp:
            raise StudyError(
                f"{out}: holds results of a different study or batch size (fingerprint {old}, this one {fp}); "
                "choose another --out"
            )
    done = results.completed_chunks(out)
    present = [c.name for c in mine if c.name in done]
    if present and not resume:
        raise StudyError(f"{out}: {len(present)} chunk(s) of this study are already there; pass --resume to continue")
    runner = runner or default_runner(study.loop)

    cfg = {"fingerprint": fp, **study.resolved(), "chunks": [c.name for c in chunks]}
    results.write_json(cfg_path, cfg)
    if study.source:
        results.write_text(out / "study.toml", study.source)
    results.remove_temp_files(out)

    todo = [c for c in mine if c.name not in done]
    pad_to = -(-study.batch_size // len(devices)) * len(devices)
    say(
        f"{study.name}: {study.n_trials} trials in {len(chunks)} chunk(s) of {study.batch_size} "
        f"(padded to {pad_to}, {len(devices)} device(s)); shard {i}/{n}: {len(mine)} chunk(s), "
        f"{len(mine) - len(todo)} already done"
    )
    ran, times = [], []
    t_start = time.perf_counter()
    for j, c in enumerate(todo):
        first = j == 0 or c.group != todo[j - 1].group
        if first:
            say(f"  chunk {j + 1}/{len(todo)} ({c.course}, {c.stance_mapping}): compiling the closed loop and running {len(c.trials)} trials ...")
        rows, traces, wall = run_chunk(study, c, runner, pad_to, devices)
        rows["includes_compile"] = first
        if not traces.empty:
            results.write_parquet(results.chunk_path(out, c.name, results.TRACES_DIR), traces)
        results.write_parquet(results.chunk_path(out, c.name), rows)  # last: marks the chunk done
        ran.append(c.name)
        times.append(wall)
        steady = times[1:] or times
        eta = (len(todo) - j - 1) * float(np.mean(steady))
        elapsed = time.perf_counter() - t_start
        comp = float(rows["batch_compile_s"].iloc[0]) if len(rows) else 0.0
        say(f"  chunk {c.name}: {len(c.trials)} trials in {wall:.1f} s ({comp:.1f} s of it compiling)  "
            f"[{j + 1}/{len(todo)}, {elapsed:.0f} s elapsed, ~{eta:.0f} s left]")
    return ran


# --------------------------------------------------------------------------------------------
# CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="study file (TOML, see sweeps/README.md)")
    parser.add_argument("--out", help="output folder (default results/<study name>/)")
    parser.add_argument("--resume", action="store_true", help="skip chunks already written to the output folder")
    parser.add_argument("--shard", default="0/1", help="run slice i of N of the study's chunks (0-based), e.g. 2/8")
    parser.add_argument("--batch-size", type=int, help="trials per batch (overrides study.batch_size)")
    parser.add_argument("--check", action="store_true", help="validate the file, print the plan, run nothing")


def main(args: argparse.Namespace) -> int:
    try:
        study = load_study(args.file)
        shard = parse_shard(args.shard)
        if args.batch_size is not None:
            study = dataclasses.replace(study, batch_size=_num("--batch-size", args.batch_size, 1, 10**6, integer=True))
        out = Path(args.out) if args.out else Path("results") / study.name
        if args.check:
            chunks = plan_chunks(study)
            print(f"{study.name}: {len(study.settings)} setting(s) x {study.trials} trial(s) = {study.n_trials} trials, "
                  f"{len(chunks)} chunk(s); swept: {', '.join(study.swept) or 'nothing'}")
            return 0
        runner = default_runner(study.loop)
        t0 = time.perf_counter()
        ran = run_study(study, out, runner=runner, resume=args.resume, shard=shard)
    except StudyError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{study.name}: wrote {len(ran)} chunk(s) to {out} in {time.perf_counter() - t0:.1f} s")
    return 0
