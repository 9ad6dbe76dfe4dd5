"""Sweeps: a validated `Study` (`jaxsmpc.evaluator.study`) → batched closed-loop runs → parquet rows.

`run_study` expands a study into
trials, groups them by course (the one static setting) and stance mapping (a batch with any 'wbc'
trial runs the trunk QP for all of its trials), cuts each group into chunks of
``batch_size`` trials, pads every chunk to the same batch size (one compile serves all chunks),
places the batch on all local JAX devices along the batch axis when there are several, runs it,
reduces the tick log to per-trial metrics on the device (`jaxsmpc.evaluator.metrics`) and writes one parquet
file per chunk with `jaxsmpc.evaluator.results`.

Chunks are defined by the study and the batch size only (not by the devices, the shard or what is
already on disk) and are named ``part-<index>-<hash of its rows>``: a killed sweep resumed with
``resume=True`` skips exactly the chunks whose files exist, and ``shard=(i, n)`` runs chunks
``i, i+n, i+2n, ...`` so n processes (or machines sharing the folder) cover the study once.

Columns of a trial row: ``study, setting_id, trial, chunk`` | every trial setting (vectors split
into ``_x/_y/_z`` columns, plus the effective ``sigma_w_eff_*`` = sigma_w · sigma_w_scale) |
the metrics of `jaxsmpc.evaluator.metrics.metric_columns` and ``outcome_name`` | timing: ``batch_wall_s``
(wall time of the batch's closed-loop call, first call of a process includes the compile, flagged
by ``includes_compile``), ``batch_compile_s`` (the part of it JAX spent tracing, lowering and
compiling, from `jax.monitoring`'s compile events), ``tc_ms`` (= batch_wall_s / ticks: wall time per MPC tick of the whole
batch: physics, trunk controller and planner included, so not the thesis's t_c of one MPC solve, which
`jaxsmpc bench mpc` measures), ``tc_trial_ms`` (= tc_ms / padded batch size),
``batch_size``, ``n_devices``.
"""

from __future__ import annotations

import dataclasses
import os
import re
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pandas as pd

from sims import scenes

from jaxsmpc import provenance
from jaxsmpc.mpc.settings import MPCParams
from jaxsmpc.control import exported
from jaxsmpc.control.batch import with_trunk_controller
from jaxsmpc.control.logs import Outcome, TickLog
from jaxsmpc.evaluator import draws, metrics, results, schema, trials
from jaxsmpc.evaluator.schema import StudyError
from jaxsmpc.evaluator.study import Chunk, Study, count_option, loop_config, plan_chunks, settings_batch, trial_settings

Runner = Callable[[dict[str, np.ndarray]], TickLog]
TRACE_FIELDS = ("omega", "omega_pred", "omega_ref", "theta", "theta_ref", "ldot", "pos")
TS = MPCParams.ts  # MPC sampling time, s (thesis: 25 Hz), unless the study's [loop.mpc] sets ts


def study_worlds(study: Study) -> dict[str, bool]:
    """Per course of the study: whether its trials run with per-trial worlds (`draws.uses_world`),
    decided for the whole study so that all its batches of a course compile one program."""
    from jaxsmpc.evaluator import draws

    keys = dict.fromkeys(s["course"] for s in study.settings)
    return {
        k: draws.uses_world(scenes.load_spec(schema.loop_course(k)), [s for s in study.settings if s["course"] == k])
        for k in keys
    }


def study_plants(study: Study) -> dict[str, bool]:
    """Per course of the study: whether its trials carry the plant's uncertainty
    (`trials.uses_plant`), decided for the whole study as `study_worlds`."""
    keys = dict.fromkeys(s["course"] for s in study.settings)
    return {k: trials.uses_plant([s for s in study.settings if s["course"] == k]) for k in keys}


def default_runner(
    loop: Mapping[str, Any],
    progress_every: int = 0,
    world: Mapping[str, bool] | None = None,
    plant: Mapping[str, bool] | None = None,
) -> Runner:
    """`jaxsmpc.evaluator.run_trials` with a `LoopConfig` from the study's [loop] table
    (``progress_every`` > 0: a progress line on stderr every that many ticks of a batch; ``world``:
    per course, whether its trials carry per-trial worlds, `study_worlds`; ``plant``: whether they
    carry the plant's uncertainty, `study_plants`; default: per batch).

    One config per course (the course is static in the closed loop). While JAX's persistent
    compilation cache is on, the loop's traced program is kept beside it (`jaxsmpc.control.exported`)
    so that a later process skips tracing it. When the settings arrive
    sharded over several devices (see `run_study`), the loop's inputs are placed with the same
    batch-axis sharding so that one jitted program runs spread over all the devices.
    """
    loop_config(loop, "flat")  # validate before any compute
    configs: dict[str, Any] = {}
    saved = exported.folder_for(jax.config.jax_compilation_cache_dir)  # beside the compilation cache, if on

    def run(settings: dict[str, Any]) -> TickLog:
        course = str(np.asarray(settings["course"])[0])
        if course not in configs:
            configs[course] = dataclasses.replace(loop_config(loop, course), progress_every=progress_every)
        cfg = configs[course]
        sharding = getattr(settings.get("p"), "sharding", None)
        mesh = sharding.mesh if sharding is not None and len(sharding.device_set) > 1 else None
        return trials.run_trials(
            cfg,
            settings,
            mesh=mesh,
            saved_programs=saved,
            world=(world or {}).get(course),
            plant=(plant or {}).get(course),
        )

    return run


def run_config(study: Study, chunks: list[Chunk], course: str) -> dict[str, Any]:
    """The closed loop's configuration on ``course`` as the study runs it, for config.json: the
    trunk controller compiled in where a chunk on that course asks for the 'wbc' stance mapping
    (as `run_batch` does), so that a reader checks the stance path there."""
    wbc = [c.stance_mapping == "wbc" for c in chunks if c.course == course]
    return dataclasses.asdict(with_trunk_controller(loop_config(study.loop, course), wbc))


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
    """Long table of the ticks of the chunk's first trial of each setting and of every trial that
    fell (a fall is rare and its trace is what a diagnosis starts from)."""
    frames = []
    ts = float(study.loop.get("mpc", {}).get("ts", TS))
    outcome = np.asarray(log.outcome)
    keep = [b for b, (_, t) in enumerate(chunk.trials) if t == 0 or outcome[b] == Outcome.FALL]
    if not keep:
        return pd.DataFrame()
    fields = (*TRACE_FIELDS, "valid", "omega_lo", "omega_hi", "cost", "qp_path")
    host = {f: np.asarray(getattr(log, f)[np.asarray(keep)]) for f in fields}  # one transfer per field
    for j, b in enumerate(keep):
        sid, t = chunk.trials[b]
        ticks = np.nonzero(host["valid"][j].astype(bool))[0]
        d = {"setting_id": sid, "trial": t, "tick": ticks, "time": ticks * ts}
        for f in TRACE_FIELDS:
            a = host[f][j][ticks]
            for i, ax in enumerate("xyz"):
                d[f"{f}_{ax}"] = a[:, i]
        for i, ax in enumerate("xy"):
            d[f"omega_lo_{ax}"] = float(host["omega_lo"][j][i])
            d[f"omega_hi_{ax}"] = float(host["omega_hi"][j][i])
        d["cost"] = host["cost"][j][ticks]
        d["qp_path"] = host["qp_path"][j][ticks]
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


def run_chunk(
    study: Study, chunk: Chunk, runner: Runner, pad_to: int, devices: list
) -> tuple[pd.DataFrame, pd.DataFrame, float]:
    """Run one chunk; returns (trial rows, traces, wall time of the runner call)."""
    settings = _place(settings_batch(study, chunk, pad_to), devices)
    c0 = _compile_seconds[0]
    t0 = time.perf_counter()
    log = runner(settings)
    log = jax.block_until_ready(log)
    wall = time.perf_counter() - t0
    compile_s = min(_compile_seconds[0] - c0, wall)
    m = jax.device_get(metrics.trial_metrics_jit(log, _ref_step(settings, len(chunk.trials), pad_to)))
    n_ticks = int(np.shape(log.valid)[1])
    rows = []
    for b, (sid, t) in enumerate(chunk.trials):
        r: dict[str, Any] = {"study": study.name, "setting_id": sid, "trial": t, "chunk": chunk.index}
        course, resolved, course_cols = draws.draws(trial_settings(study, sid, t))
        r.update(schema.setting_columns(resolved, course))
        r.update(course_cols)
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


def _ref_step(settings: Mapping[str, Any], n: int, pad_to: int) -> np.ndarray:
    """(pad_to,) the attribution metric's threshold of each trial of a batch (the ``ref_step`` setting)."""
    a = np.asarray(jax.device_get(settings["ref_step"])) if "ref_step" in settings else None
    return np.full(pad_to, schema.TRIAL_SETTINGS["ref_step"].default) if a is None else a.astype(np.float64)


def parse_shard(text: str, env: Mapping[str, str] | None = None) -> tuple[int, int]:
    """'i/N' with 0 <= i < N -> (i, N); 'auto': the slice of a scheduler's array job (`shard_from_env`)."""
    if text.strip() == "auto":
        return shard_from_env(os.environ if env is None else env)
    m = re.fullmatch(r"(\d+)/(\d+)", text.strip())
    if not m or not (0 <= int(m.group(1)) < int(m.group(2))):
        raise StudyError(f"--shard: expected i/N with 0 <= i < N (0-based) or 'auto', got {text!r}")
    return int(m.group(1)), int(m.group(2))


def shard_from_env(env: Mapping[str, str]) -> tuple[int, int]:
    """This task's (i, N) from a job array's environment: ``JAXSMPC_SHARD=i/N`` (any scheduler), or
    SLURM's ``SLURM_ARRAY_TASK_ID`` with ``SLURM_ARRAY_TASK_COUNT`` or ``SLURM_ARRAY_TASK_MIN``/``MAX``
    (and ``SLURM_ARRAY_TASK_STEP``): task k of an array ``--array=MIN-MAX:STEP`` is shard
    (k − MIN)/STEP of (MAX − MIN)/STEP + 1. StudyError where none is set or the values disagree."""
    if env.get("JAXSMPC_SHARD"):
        try:
            return parse_shard(env["JAXSMPC_SHARD"], env={})
        except StudyError:
            raise StudyError(
                f"--shard auto: JAXSMPC_SHARD = {env['JAXSMPC_SHARD']!r}, expected i/N with 0 <= i < N"
            ) from None
    if "SLURM_ARRAY_TASK_ID" not in env:
        raise StudyError(
            "--shard auto: not in a job array (neither JAXSMPC_SHARD=i/N nor SLURM_ARRAY_TASK_ID "
            "is set); give --shard i/N"
        )

    def num(k):
        v = env.get(k)
        if v is None or not v.strip().lstrip("-").isdigit():
            raise StudyError(f"--shard auto: {k} = {v!r}, expected an integer")
        return int(v)

    task = num("SLURM_ARRAY_TASK_ID")
    if "SLURM_ARRAY_TASK_MIN" in env and "SLURM_ARRAY_TASK_MAX" in env:
        lo, hi = num("SLURM_ARRAY_TASK_MIN"), num("SLURM_ARRAY_TASK_MAX")
        step = num("SLURM_ARRAY_TASK_STEP") if "SLURM_ARRAY_TASK_STEP" in env else 1
        if step < 1 or hi < lo or (task - lo) % step or not lo <= task <= hi:
            raise StudyError(f"--shard auto: SLURM_ARRAY_TASK_ID = {task} is not in the array {lo}-{hi}:{step}")
        i, n = (task - lo) // step, (hi - lo) // step + 1
        if "SLURM_ARRAY_TASK_COUNT" in env and num("SLURM_ARRAY_TASK_COUNT") != n:
            raise StudyError(
                f"--shard auto: SLURM_ARRAY_TASK_COUNT = {env['SLURM_ARRAY_TASK_COUNT']} disagrees "
                f"with the array {lo}-{hi}:{step} ({n} tasks); submit a contiguous array "
                f"(e.g. --array=0-{n - 1})"
            )
        return i, n
    if "SLURM_ARRAY_TASK_COUNT" in env:
        n = num("SLURM_ARRAY_TASK_COUNT")
        if not 0 <= task < n:
            raise StudyError(
                f"--shard auto: SLURM_ARRAY_TASK_ID = {task} outside 0..{n - 1} "
                f"(SLURM_ARRAY_TASK_COUNT = {n}); submit the array as --array=0-{n - 1}"
            )
        return task, n
    raise StudyError(
        "--shard auto: SLURM_ARRAY_TASK_ID is set but neither SLURM_ARRAY_TASK_COUNT nor "
        "SLURM_ARRAY_TASK_MIN/MAX; give --shard i/N"
    )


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
    allow_code_change: bool = False,
) -> list[str]:
    """Run the study's chunks of this shard into `out`; returns the names of the chunks run now.

    config.json records the resolved study, the full `LoopConfig` of each course, and the
    provenance of the code and machine; resuming with other code (another version, commit,
    uncommitted change or library version) is refused unless ``allow_code_change``."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise StudyError(f"--out {out}: is a file; give a folder (it is created if missing)")
    if batch_size is not None:
        study = dataclasses.replace(study, batch_size=count_option("--batch-size", batch_size))
    devices = list(jax.local_devices()) if devices is None else list(devices)
    say = progress or (lambda s: print(s, file=sys.stderr, flush=True))
    chunks = plan_chunks(study)
    if not (
        isinstance(shard, tuple)
        and len(shard) == 2
        and all(isinstance(x, int) for x in shard)
        and 0 <= shard[0] < shard[1]
    ):
        raise StudyError(f"shard = {shard!r}: expected (i, N) with integers 0 <= i < N (0-based)")
    i, n = shard
    if n > len(chunks):
        raise StudyError(
            f"shard {i}/{n}: the study has {len(chunks)} chunk(s), so shards {len(chunks)}..{n - 1} "
            f"would have none; use at most {len(chunks)} shards or a smaller --batch-size"
        )
    mine = [c for c in chunks if c.index % n == i]

    cfg_path = out / results.CONFIG_FILE
    fp = study.fingerprint()
    code = provenance.code_identity()
    history: list = []
    if cfg_path.exists():
        try:
            old_cfg = results.read_json(cfg_path)
        except ValueError as e:
            raise StudyError(f"{cfg_path}: unreadable ({e}); choose another --out") from None
        old = old_cfg.get("fingerprint")
        if old != fp:
            raise StudyError(
                f"{out}: holds results of a different study or batch size (fingerprint {old}, this one {fp}); "
                "choose another --out"
            )
        history = list(old_cfg.get("provenance_history", []))
        if results.completed_chunks(out) and not provenance.same_code(old_cfg.get("code"), code):
            if not allow_code_change:
                raise StudyError(
                    f"{out}: its chunks were computed by other code ({provenance.code_text(old_cfg.get('code'))}; now "
                    f"{provenance.code_text(code)}); rows of two codes would mix. Choose another --out, or pass "
                    "--allow-code-change to resume anyway (recorded in config.json)"
                )
    names = {c.name for c in chunks}
    foreign = sorted(
        p.name
        for kind in (results.TRIALS_DIR, results.TRACES_DIR)
        for p in (out / kind).glob(results.PART_GLOB)
        if p.stem not in names
    )
    if foreign:
        raise StudyError(
            f"{out}: holds parts that are not chunks of this study ({', '.join(foreign[:5])}"
            f"{' …' if len(foreign) > 5 else ''}); move them away or choose another --out"
        )
    for part, why in results.corrupt_parts(out).items():  # the chunk is computed again below
        pair = [part, results.chunk_path(out, part.stem, results.TRIALS_DIR)]
        for q in dict.fromkeys(pair):
            if q.exists():
                results.quarantine(out, q)
        say(f"  {part}: {why}; moved to {out / results.QUARANTINE_DIR}, its chunk runs again")
    done = results.completed_chunks(out)
    present = [c.name for c in mine if c.name in done]
    if present and not resume:
        raise StudyError(f"{out}: {len(present)} chunk(s) of this study are already there; pass --resume to continue")
    runner = runner or default_runner(study.loop, world=study_worlds(study), plant=study_plants(study))

    prov = provenance.provenance()
    history.append(prov)
    courses = list(dict.fromkeys(c.course for c in chunks))
    cfg = {
        "fingerprint": fp,
        **study.resolved(),
        "chunks": [c.name for c in chunks],
        "code": code,
        "provenance": prov,
        "provenance_history": history,
        "loop_config": {schema.course_name(c): run_config(study, chunks, c) for c in courses},
    }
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
            say(
                f"  chunk {j + 1}/{len(todo)} ({schema.course_name(c.course)}, {c.stance_mapping}): compiling the closed loop and running {len(c.trials)} trials ..."
            )
        rows, traces, wall = run_chunk(study, c, runner, pad_to, devices)
        rows["includes_compile"] = first
        if not traces.empty:
            results.write_parquet(results.chunk_path(out, c.name, results.TRACES_DIR), traces)
        meta = {
            "host": prov.get("host"),
            "device": prov.get("device_kind"),
            "backend": prov.get("backend"),
            "precision": prov.get("precision"),
            "shard": f"{i}/{n}",
            "code": code,
        }
        results.write_parquet(results.chunk_path(out, c.name), rows, meta)  # last: marks the chunk done
        ran.append(c.name)
        times.append(wall)
        steady = times[1:] or times
        eta = (len(todo) - j - 1) * float(np.mean(steady))
        elapsed = time.perf_counter() - t_start
        comp = float(rows["batch_compile_s"].iloc[0]) if len(rows) else 0.0
        say(
            f"  chunk {c.name}: {len(c.trials)} trials in {wall:.1f} s ({comp:.1f} s of it compiling)  "
            f"[{j + 1}/{len(todo)}, {elapsed:.0f} s elapsed, ~{eta:.0f} s left]"
        )
    return ran
