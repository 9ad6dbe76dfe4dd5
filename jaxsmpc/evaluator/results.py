"""Results on disk: the parquet dataset a sweep writes, its config, noise estimates, and pandas helpers.

This is the one library module that touches files. A study folder (default ``results/<study>/``):

    config.json          the resolved study (every setting row, loop options, fingerprint)
    study.toml           the sweep file as given
    trials/part-*.parquet  one row per trial (see `jaxsmpc.evaluator.sweep` for the columns); one file per chunk
    traces/part-*.parquet  per-tick ω traces of the first trial of each setting (optional)
    report/              tables and plots written by `jaxsmpc report`

Every file is written to a temporary name in the same folder, flushed to disk and moved into
place with `os.replace` (the folder is flushed too), so a reader (or a resumed sweep) sees a chunk
either complete or not at all. A part that is unreadable all the same (a full disk, a copy cut
short) is not taken for done: `completed_chunks` checks each part's parquet footer and row count,
and `load` names a corrupt part instead of failing inside pyarrow.
"""

from __future__ import annotations

import json
import os
import socket
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

TRIALS_DIR = "trials"
TRACES_DIR = "traces"
CONFIG_FILE = "config.json"
PART_GLOB = "part-*.parquet"
QUARANTINE_DIR = "quarantine"  # beside trials/: torn parts moved out of the dataset folders


# --------------------------------------------------------------------------------------------
# Atomic writes


def _temp_name(path: Path) -> Path:
    """A temporary name beside ``path``, unique to this host and process (``.NAME.tmp-HOST-PID``)."""
    return path.with_name(f".{path.name}.tmp-{socket.gethostname()}-{os.getpid()}")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _replace(tmp: Path, path: Path) -> None:
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(path)
    with open(tmp, "wb") as f:
        f.write(data)
    _replace(tmp, path)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write a binary file (e.g. a PNG) atomically."""
    _atomic_write_bytes(Path(path), data)


def write_csv(path: str | os.PathLike, df: pd.DataFrame) -> None:
    """Write a DataFrame (with its index) as CSV, atomically."""
    write_text(path, df.to_csv())


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write a text file atomically."""
    _atomic_write_bytes(Path(path), text.encode())


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write `obj` as indented JSON, atomically."""
    write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_json(path: str | os.PathLike) -> Any:
    with open(path) as f:
        return json.load(f)


PART_META_KEY = b"jaxsmpc"  # a part's own provenance (host, device, code) in its parquet metadata


def write_parquet(path: str | os.PathLike, df: pd.DataFrame, meta: dict | None = None) -> None:
    """Write a DataFrame as one parquet file, atomically (temp file + os.replace); ``meta`` (JSON)
    goes into the file's schema metadata (`part_meta` reads it back), not into its rows."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(path)
    table = pa.Table.from_pandas(df, preserve_index=False)
    if meta is not None:
        table = table.replace_schema_metadata(
            {**(table.schema.metadata or {}), PART_META_KEY: json.dumps(meta, sort_keys=True).encode()}
        )
    pq.write_table(table, tmp)
    _replace(tmp, path)


def part_meta(path: str | os.PathLike) -> dict | None:
    """The provenance `write_parquet` stored in a part (None for a part written without it)."""
    raw = (pq.read_schema(path).metadata or {}).get(PART_META_KEY)
    return json.loads(raw) if raw else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_temp_files(folder: str | os.PathLike) -> int:
    """Delete leftovers of interrupted writes under `folder`: temp files of this host whose process
    is gone (another shard's file being written, here or on another machine sharing the folder,
    is left alone). Returns how many were deleted."""
    n, host = 0, socket.gethostname()
    for p in Path(folder).rglob(".*.tmp-*"):
        owner = p.name.rsplit(".tmp-", 1)[1]
        h, _, pid = owner.rpartition("-")
        if h == host and pid.isdigit() and not _alive(int(pid)):
            p.unlink(missing_ok=True)
            n += 1
    return n


# --------------------------------------------------------------------------------------------
# Reading sweep files and noise estimates


def read_toml(path: str | os.PathLike) -> tuple[dict, str]:
    """Parse a TOML file; returns (document, source text). Errors name the file and line."""
    text = Path(path).read_text()
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML: {e}") from None


def write_noise_estimate(path: str | os.PathLike, est: dict) -> None:
    """Write a Σw estimate (see `jaxsmpc.evaluator.noise`) as TOML a sweep file can refer to.

    `est` holds ``sigma_w`` (3 floats) and any further scalar / list / string entries.
    """
    lines = [
        "# Σw estimated from the ω prediction error ω_k − ω_{k|k−1} (thesis eq 87-88).",
        '# Use it in a sweep file as   sigma_w = "file:<this path>"',
    ]
    for k, v in est.items():
        lines.append(f"{k} = {_toml_value(v)}")
    write_text(path, "\n".join(lines) + "\n")


def _toml_value(v: Any) -> str:
    if isinstance(v, (np.ndarray, list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in np.asarray(v).tolist()) + "]"
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return json.dumps(str(v))


def read_noise_estimate(path: str | os.PathLike) -> dict:
    """Read a file written by `write_noise_estimate` (or any TOML with ``sigma_w = [x, y, z]``)."""
    doc, _ = read_toml(path)
    if "sigma_w" not in doc:
        raise ValueError(f"{path}: no sigma_w entry")
    return doc


# --------------------------------------------------------------------------------------------
# The dataset


def chunk_path(out: str | os.PathLike, name: str, kind: str = TRIALS_DIR) -> Path:
    return Path(out) / kind / f"{name}.parquet"


def part_problem(path: str | os.PathLike) -> str | None:
    """Why a parquet part cannot be trusted (unreadable footer, no rows), or None if it reads."""
    try:
        meta = pq.read_metadata(path)
    except (OSError, pa.ArrowException) as e:
        return f"unreadable ({str(e).splitlines()[0][:120]})"
    return "no rows" if meta.num_rows == 0 else None


def completed_chunks(out: str | os.PathLike) -> set[str]:
    """Names of the trial chunks under `out` whose part (and traces part, if any) reads."""
    d = Path(out) / TRIALS_DIR
    if not d.is_dir():
        return set()
    done = set()
    for p in d.glob(PART_GLOB):
        traces = chunk_path(out, p.stem, TRACES_DIR)
        if part_problem(p) is None and (not traces.exists() or part_problem(traces) is None):
            done.add(p.stem)
    return done


def corrupt_parts(out: str | os.PathLike) -> dict[Path, str]:
    """The parts under `out` that do not read, with the reason."""
    bad = {}
    for kind in (TRIALS_DIR, TRACES_DIR):
        d = Path(out) / kind
        for p in sorted(d.glob(PART_GLOB)) if d.is_dir() else []:
            why = part_problem(p)
            if why:
                bad[p] = why
    return bad


def quarantine(out: str | os.PathLike, part: Path) -> Path:
    """Move a part that does not read out of its dataset folder, to ``out/quarantine/<kind>/``
    (so that ``pandas.read_parquet(out / "trials")`` still reads the folder); returns where."""
    dest = Path(out) / QUARANTINE_DIR / part.parent.name / part.name
    dest.parent.mkdir(parents=True, exist_ok=True)
    part.replace(dest)
    return dest


def quarantined(out: str | os.PathLike) -> list[Path]:
    """The parts `quarantine` moved aside under ``out``."""
    d = Path(out) / QUARANTINE_DIR
    return sorted(p for p in d.rglob("*") if p.is_file()) if d.is_dir() else []


def quarantine_note(out: str | os.PathLike) -> str | None:
    """A line saying that torn parts lie in the quarantine folder, or None."""
    q = quarantined(out)
    if not q:
        return None
    return (
        f"{Path(out) / QUARANTINE_DIR}: {len(q)} torn part(s) of an interrupted run, moved out of the dataset "
        "(their chunks were computed again by --resume); delete them when no longer needed"
    )


def _read_parts(folder: Path) -> pd.DataFrame:
    parts = sorted(folder.glob(PART_GLOB)) if folder.is_dir() else []
    if not parts:
        return pd.DataFrame()
    frames = []
    for p in parts:
        why = part_problem(p)
        if why:
            raise ValueError(f"{p}: {why}; run `jaxsmpc sweep FILE --resume` on the study to compute it again")
        frames.append(pd.read_parquet(p))
    return pd.concat(frames, ignore_index=True)


def load(out: str | os.PathLike) -> pd.DataFrame:
    """All trial rows of a study folder (every shard and chunk), sorted by setting and trial. Torn
    parts moved to the quarantine folder are not read; a warning says they are there."""
    out = Path(out)
    note = quarantine_note(out)
    if note:
        import warnings

        warnings.warn(note, stacklevel=2)
    df = _read_parts(out / TRIALS_DIR)
    if df.empty:
        raise FileNotFoundError(f"{out}: no trial chunks under {out / TRIALS_DIR}")
    dup = df.duplicated(["setting_id", "trial"])
    if dup.any():
        raise ValueError(
            f"{out}: {int(dup.sum())} duplicated (setting_id, trial) rows: the folder mixes runs of different studies"
        )
    return df.sort_values(["setting_id", "trial"], ignore_index=True)


def load_traces(out: str | os.PathLike) -> pd.DataFrame:
    """Per-tick traces stored by the sweep (empty DataFrame if none were stored)."""
    df = _read_parts(Path(out) / TRACES_DIR)
    if df.empty:
        return df
    return df.sort_values(["setting_id", "trial", "tick"], ignore_index=True)


def load_config(out: str | os.PathLike) -> dict:
    return read_json(Path(out) / CONFIG_FILE)
