"""Study files: a TOML file → a validated `Study` → its trials cut into chunks.

A study file (format in ``sweeps/README.md``) names a grid and/or a list of cases over the trial
settings of `jaxsmpc.evaluator.schema.TRIAL_SETTINGS`, a number of seeded trials per setting, and
static loop options ([loop], fields of `jaxsmpc.control.LoopConfig`). `load_study` validates the
whole file before anything is computed. Chunks are defined by the study and the batch size only
(not by the devices, the shard or what is already on disk) and are named
``part-<index>-<hash of its rows>``, so a resumed or sharded sweep finds exactly its own chunks.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from jaxsmpc.control import LOOP_CONFIGS, LoopConfig, named_loop
from jaxsmpc.evaluator import results
from jaxsmpc.evaluator.schema import (
    SEED_MAX,
    TRIAL_SETTINGS,
    StudyError,
    course_name,
    defaults,
    loop_course,
    validate_setting,
)

STUDY_KEYS = {
    "name": "study name, also the default output folder results/<name>/ (letters, digits, _ . -)",
    "description": "free text",
    "trials": "seeded trials per setting, integer >= 1",
    "batch_size": "trials per batch (chunk), integer >= 1",
    "store_traces": "store per-tick traces of the first trial of each setting and of every trial that fell, true/false",
}
SECTIONS = {
    "study": "study options: " + ", ".join(STUDY_KEYS),
    "loop": 'static closed-loop options (fields of jaxsmpc.control.LoopConfig; config = "thesis" or "tuned" first)',
    "fixed": "trial settings held fixed for the whole study",
    "grid": "trial settings swept as a cartesian product: key = [values]",
    "cases": "array of tables [[cases]], each a set of trial settings; combined with the grid",
    "course": "an inline course table (the study's course, as fixed.course; format in sweeps/README.md)",
}
_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")  # a folder name: no path, not "." or ".."


def count_option(where: str, v: Any, hi: int = 10**6) -> int:
    """An integer option in [1, hi] (trials, batch size), or StudyError naming ``where``."""
    if not isinstance(v, int) or isinstance(v, bool):
        raise StudyError(f"{where}: expected an integer in [1, {hi}], got {v!r}")
    if not 1 <= v <= hi:
        raise StudyError(f"{where}: {v!r} out of range, allowed an integer in [1, {hi}]")
    return v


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
            raise StudyError(
                f"unknown section [{sec}]; allowed: " + "; ".join(f"[{k}] {v}" for k, v in SECTIONS.items())
            )
    st = doc.get("study", {})
    if not isinstance(st, dict):
        raise StudyError("[study] must be a table")
    for k in st:
        if k not in STUDY_KEYS:
            raise StudyError(
                f"study.{k}: unknown key; allowed: " + "; ".join(f"{a} ({b})" for a, b in STUDY_KEYS.items())
            )
    name = st.get("name", default_name)
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise StudyError(
            f"study.name: {name!r} must be letters, digits, '_', '.', '-', starting with a letter, "
            "digit or '_' (it names the output folder results/<name>/)"
        )
    description = st.get("description", "")
    if not isinstance(description, str):
        raise StudyError("study.description: expected a string")
    trials = count_option("study.trials", st.get("trials", 1))
    batch_size = count_option("study.batch_size", st.get("batch_size", 32))
    store_traces = st.get("store_traces", True)
    if not isinstance(store_traces, bool):
        raise StudyError(f"study.store_traces: expected true or false, got {store_traces!r}")

    loop = doc.get("loop", {})
    if not isinstance(loop, dict):
        raise StudyError("[loop] must be a table")
    if "preset" in loop:  # the earlier name of [loop] config ("preset" names the six controllers)
        if "config" in loop:
            raise StudyError("[loop]: both preset and config given; preset is the old name of config, keep config")
        warnings.warn(
            '[loop] preset = ... is deprecated: write [loop] config = ... ("preset" names the six '
            "controllers); read as config",
            FutureWarning,
            stacklevel=2,
        )
        loop = {("config" if k == "preset" else k): v for k, v in loop.items()}
    horizon = loop_config(loop, "flat").mpc.horizon  # validates [loop] before any compute

    base = defaults()
    fixed = doc.get("fixed", {})
    if not isinstance(fixed, dict):
        raise StudyError("[fixed] must be a table of settings")
    if "course" in doc:  # [course]: the study's course inline, as fixed.course
        if "course" in fixed or "course" in doc.get("grid", {}):
            raise StudyError("[course]: the course is also set in [fixed] or [grid]; set it in one place")
        fixed = {**fixed, "course": doc["course"]}
    for k, v in fixed.items():
        base[k] = validate_setting(k, v, f"fixed.{k}", horizon)

    grid = doc.get("grid", {})
    if not isinstance(grid, dict):
        raise StudyError("[grid] must be a table of key = [values]")
    axes: list[tuple[str, list]] = []
    for k, vals in grid.items():
        if k in fixed:
            raise StudyError(f"grid.{k}: also set in [fixed]; set it in one place")
        if not isinstance(vals, list) or not vals:
            raise StudyError(
                f"grid.{k}: expected a non-empty list of values, got {vals!r} (single values go in [fixed])"
            )
        norm = [validate_setting(k, v, f"grid.{k}[{i}]", horizon) for i, v in enumerate(vals)]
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
            nc[k] = validate_setting(k, v, f"cases[{i}].{k}", horizon)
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
    for s in settings:  # trial i of a setting runs with seed + i, stored as int32
        if s["seed"] + trials - 1 > SEED_MAX:
            raise StudyError(
                f"seed: {s['seed']} + {trials - 1} (the last trial's offset) exceeds {SEED_MAX}; "
                f"use a seed <= {SEED_MAX - trials + 1}"
            )
    check_draws(settings, trials)
    swept = tuple(k for k in TRIAL_SETTINGS if len({json.dumps(_jsonable(s[k])) for s in settings}) > 1)
    return Study(name, description, trials, batch_size, store_traces, dict(loop), tuple(settings), swept, source)


def check_draws(settings, trials: int) -> None:
    """Draw every trial's world once (cheap, on the host), so a range that gives an invalid course
    (a tilted box lifting off the ground) is an error before any compute."""
    from jaxsmpc.evaluator.draws import draws

    for s in settings:
        for t in range(trials):
            try:
                draws(trial_of(s, t, trials))
            except ValueError as e:
                raise StudyError(
                    f"course {course_name(s['course'])!r}, trial {t} (seed {s['seed'] + t}): {e}"
                ) from None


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
    return trial_of(study.settings[setting_id], trial, study.trials)


def trial_of(setting: Mapping[str, Any], trial: int, trials: int) -> dict[str, Any]:
    """Trial ``trial`` of ``trials`` of one setting row (as in a study's config.json): seed = base
    seed + trial, and a "spread" start phase = trial / trials."""
    s = {k: tuple(v) if isinstance(v, list) else v for k, v in setting.items()}
    s["seed"] = int(s["seed"]) + trial
    if s["start_phase"] == "spread":
        s["start_phase"] = trial / trials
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
    from jaxsmpc.evaluator.draws import resolve

    rows = [resolve(trial_settings(study, i, t)) for i, t in chunk.trials]
    return columns_of(rows + [rows[-1]] * (pad_to - len(rows)))


def columns_of(rows: list[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """Trial rows → the named columns a batch runs with (`jaxsmpc.evaluator.run_trials`)."""
    out = {}
    for k in TRIAL_SETTINGS:
        vals = [r[k] for r in rows]
        v0 = vals[0]
        if any(isinstance(v, str) for v in vals) and not all(isinstance(v, str) for v in vals):
            out[k] = np.array(vals, dtype=object)  # a number or a word ('course' for foot_friction)
        elif isinstance(v0, str):
            out[k] = np.array(vals)
        elif isinstance(v0, bool):
            out[k] = np.array(vals, bool)
        elif isinstance(v0, int):
            out[k] = np.array(vals, np.int32)
        else:
            out[k] = np.array(vals, np.float64)
    return out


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
        else:
            v = _like(cur, f"{where}.{k}", v)
        kw[k] = v
    try:
        return dataclasses.replace(default, **kw)
    except (TypeError, ValueError) as e:
        raise StudyError(f"{where}: {e}") from None


def _like(cur: Any, where: str, v: Any) -> Any:
    """A TOML value for a config field whose default is ``cur``, checked against its type."""
    if dataclasses.is_dataclass(cur):
        raise StudyError(f"{where}: expected a table [{where}] of its fields, got {v!r}")
    if isinstance(cur, bool):
        if not isinstance(v, bool):
            raise StudyError(f"{where}: expected true or false, got {v!r}")
    elif isinstance(cur, (int, float)):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise StudyError(f"{where}: expected a number, got {v!r}")
        if isinstance(cur, int) and not isinstance(v, int):
            raise StudyError(f"{where}: expected an integer, got {v!r}")
    elif isinstance(cur, str):
        if not isinstance(v, str):
            raise StudyError(f"{where}: expected a string, got {v!r}")
    elif isinstance(cur, tuple):
        if not isinstance(v, list):
            raise StudyError(f"{where}: expected a list, got {v!r}")
        return tuple(tuple(x) if isinstance(x, list) else x for x in v)
    elif isinstance(v, list):
        return tuple(v)
    return v


def loop_config(loop: Mapping[str, Any], course: str) -> Any:
    """The `jaxsmpc.control.LoopConfig` of a study's [loop] table for one course (validated)."""

    if "course" in loop:
        raise StudyError("loop.course: the course is a trial setting; set it in [fixed] or [grid]")
    loop = dict(loop)
    name = loop.pop("config", loop.pop("preset", None))  # "preset": config.json of studies before the rename
    if name is None:
        base = LoopConfig(course=loop_course(course))
    elif not isinstance(name, str) or name not in LOOP_CONFIGS:
        raise StudyError(f"loop.config = {name!r}: allowed {', '.join(repr(k) for k in LOOP_CONFIGS)}")
    else:
        base = named_loop(name, course=loop_course(course))
    return _with_overrides(base, "loop", loop)
