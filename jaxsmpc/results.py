"""Results on disk: the parquet dataset a sweep writes, its config, noise estimates, and pandas helpers.

This is the one library module that touches files. A study folder (default ``results/<study>/``):

    config.json          the resolved study (every setting row, loop options, fingerprint)
    study.toml           the sweep file as given
    trials/part-*.parquet  one row per trial (see `jaxsmpc.sweep` for the columns); one file per chunk
    traces/part-*.parquet  per-tick ω traces of the first trial of each setting (optional)
    report/              tables and plots written by `jaxsmpc report`

Every file is written to a temporary name in the same folder and moved into place with
`os.replace`, so a reader (or a resumed sweep) sees a chunk either complete or not at all.
"""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pandas as pd
from scipy import stats

TRIALS_DIR = "trials"
TRACES_DIR = "traces"
CONFIG_FILE = "config.json"
PART_GLOB = "part-*.parquet"


# --------------------------------------------------------------------------------------------
# Atomic writes


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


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


def write_parquet(path: str | os.PathLike, df: pd.DataFrame) -> None:
    """Write a DataFrame as one parquet file, atomically (temp file + os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    df.to_parquet(tmp, engine="pyarrow", index=False)
    os.replace(tmp, path)


def remove_temp_files(folder: str | os.PathLike) -> int:
    """Delete leftovers of interrupted writes (``.*.tmp-*``) under `folder`; returns how many."""
    n = 0
    for p in Path(folder).rglob(".*.tmp-*"):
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
    """Write a Σw estimate (see `jaxsmpc.noise`) as TOML a sweep file can refer to.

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


def completed_chunks(out: str | os.PathLike) -> set[str]:
    """Names of the trial chunks present under `out` (complete by construction)."""
    d = Path(out) / TRIALS_DIR
    return {p.stem for p in d.glob(PART_GLOB)} if d.is_dir() else set()


def _read_parts(folder: Path) -> pd.DataFrame:
    parts = sorted(folder.glob(PART_GLOB)) if folder.is_dir() else []
    if not parts:
        return pd.DataFrame()
    return pd.concat([pd.read_parquet(p) for p in parts], ignore_index=True)


def load(out: str | os.PathLike) -> pd.DataFrame:
    """All trial rows of a study folder (every shard and chunk), sorted by setting and trial."""
    out = Path(out)
    df = _read_parts(out / TRIALS_DIR)
    if df.empty:
        raise FileNotFoundError(f"{out}: no trial chunks under {out / TRIALS_DIR}")
    dup = df.duplicated(["setting_id", "trial"])
    if dup.any():
        raise ValueError(
            f"{out}: {int(dup.sum())} duplicated (setting_id, trial) rows: the folder mixes runs "
            "of different studies"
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


# --------------------------------------------------------------------------------------------
# Summaries


def summary(
    df: pd.DataFrame,
    by: str | Iterable[str] = "preset",
    metrics: Iterable[str] | None = None,
    confidence: float = 0.95,
) -> pd.DataFrame:
    """Mean, σ (sample, ddof=1), n and a t-distribution confidence interval of the mean per group.

    Returns one row per group; columns are a MultiIndex (metric, stat) with stat in
    mean, std, n, ci_lo, ci_hi. NaN samples (e.g. a trial with no valid tick) are left out.
    """
    by = [by] if isinstance(by, str) else list(by)
    if metrics is None:
        metrics = [c for c in df.columns if c not in by and pd.api.types.is_numeric_dtype(df[c])]
    metrics = list(metrics)
    g = df.groupby(by, sort=False)[metrics]
    mean, std, n = g.mean(), g.std(ddof=1), g.count()
    tq = stats.t.ppf(0.5 + confidence / 2, np.maximum(n.to_numpy() - 1, 1))
    half = pd.DataFrame(tq * std.to_numpy() / np.sqrt(np.maximum(n.to_numpy(), 1)), index=mean.index, columns=metrics)
    half = half.where(n > 1)
    parts = {"mean": mean, "std": std, "n": n, "ci_lo": mean - half, "ci_hi": mean + half}
    out = pd.concat(parts, axis=1)  # (stat, metric)
    out = out.swaplevel(0, 1, axis=1)
    order = [(m, s) for m in metrics for s in parts]
    return out[order]
