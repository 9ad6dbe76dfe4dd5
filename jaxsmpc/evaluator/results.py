"""Results on disk: the parquet dataset a sweep writes, its config, noise estimates, and pandas helpers.

This is the one library module that touches files. A study folder (default ``results/<study>/``):

    config.json          the resolved study (every setting row, loop options, fingerprint)
    study.toml           the sweep file as given
    trials/part-*.parquet  one row per trial (see `jaxsmpc.evaluator.sweep` for the columns); one file per chunk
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


def wilson_interval(k, n, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of a proportion k/n (arrays broadcast; NaN where n = 0).

    Unlike the t interval it stays inside [0, 1] and has width when k = 0 or k = n (30 of 30
    trials reaching the goal: [0.886, 1], not [1, 1])."""
    k, n = np.asarray(k, float), np.asarray(n, float)
    z = stats.norm.ppf(0.5 + confidence / 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        ph = k / n
        den = 1 + z**2 / n
        mid = (ph + z**2 / (2 * n)) / den
        half = z * np.sqrt(ph * (1 - ph) / n + z**2 / (4 * n**2)) / den
    lo, hi = np.clip(mid - half, 0, 1), np.clip(mid + half, 0, 1)
    return np.where(n > 0, lo, np.nan), np.where(n > 0, hi, np.nan)


def summary(
    df: pd.DataFrame,
    by: str | Iterable[str] = "preset",
    metrics: Iterable[str] | None = None,
    confidence: float = 0.95,
    proportions: Iterable[str] | None = None,
) -> pd.DataFrame:
    """Mean, σ (sample, ddof=1), n and a confidence interval of the mean per group.

    The interval is the t-distribution's (n − 1 degrees of freedom), except for the metrics in
    ``proportions`` (0/1 per trial, e.g. reached the goal; default: the boolean columns), which get
    the Wilson score interval of the proportion (``wilson_interval``). Returns one row per group;
    columns are a MultiIndex (metric, stat) with stat in mean, std, n, ci_lo, ci_hi. NaN samples
    (e.g. a trial with no valid tick) are left out.
    """
    by = [by] if isinstance(by, str) else list(by)
    if metrics is None:
        metrics = [c for c in df.columns if c not in by and pd.api.types.is_numeric_dtype(df[c])]
    metrics = list(metrics)
    if proportions is None:
        proportions = [m for m in metrics if pd.api.types.is_bool_dtype(df[m])]
    props = [m for m in metrics if m in set(proportions)]
    bad = [m for m in props if not df[m].dropna().isin([0, 1]).all()]
    if bad:
        raise ValueError(f"proportions: {bad} must hold 0/1 (or booleans) per trial")
    g = df.astype({m: float for m in props}).groupby(by, sort=False)[metrics]
    mean, std, n = g.mean(), g.std(ddof=1), g.count()
    tq = stats.t.ppf(0.5 + confidence / 2, np.maximum(n.to_numpy() - 1, 1))
    half = pd.DataFrame(tq * std.to_numpy() / np.sqrt(np.maximum(n.to_numpy(), 1)), index=mean.index, columns=metrics)
    half = half.where(n > 1)
    lo, hi = mean - half, mean + half
    for m in props:
        lo[m], hi[m] = wilson_interval(mean[m] * n[m], n[m], confidence)
    parts = {"mean": mean, "std": std, "n": n, "ci_lo": lo, "ci_hi": hi}
    out = pd.concat(parts, axis=1)  # (stat, metric)
    out = out.swaplevel(0, 1, axis=1)
    order = [(m, s) for m in metrics for s in parts]
    return out[order]


COMPARE_COLUMNS = ("baseline", "candidate", "change", "change_pct", "ci_lo", "ci_hi", "p_value", "n_baseline",
                   "n_candidate", "paired")  # fmt: skip


def compare(
    df: pd.DataFrame,
    baseline: str,
    candidate: str,
    metrics: Iterable[str],
    by: str = "preset",
    on: Iterable[str] = ("seed", "start_phase"),
    confidence: float = 0.95,
    proportions: Iterable[str] = (),
) -> pd.DataFrame:
    """The change of each metric from the trials with ``by == baseline`` to those with ``by ==
    candidate`` (e.g. MPC → SMPC), one row per metric.

    Trials are paired on ``on`` (a sweep gives trial i of every setting the same seed, so the same
    noise and start phase: common random numbers) when every trial of each side has exactly one
    partner; then the change is the mean of the per-trial differences with its paired-t interval,
    and the p-value is the paired t-test's, or for ``proportions`` (0/1 metrics) the exact McNemar
    test's (a binomial test on the discordant pairs). Otherwise the two groups are compared
    unpaired: difference of the means with Welch's interval and test (Fisher's exact test for
    proportions). Columns: metric, baseline, candidate (the two means), change (candidate −
    baseline), change_pct (in % of the baseline's mean's magnitude), ci_lo, ci_hi (of the change), p_value,
    n_baseline, n_candidate, paired. NaN samples are left out (pairwise when paired).
    """
    metrics, on, proportions = list(metrics), list(on), set(proportions)
    a, b = df[df[by] == baseline], df[df[by] == candidate]
    if a.empty or b.empty:
        raise KeyError(f"compare: {by} has no trials for {baseline if a.empty else candidate!r}")
    paired = (
        all(c in df for c in on)
        and len(a) == len(b)
        and not a.duplicated(on).any()
        and not b.duplicated(on).any()
        and len(a.merge(b[on], on=on)) == len(a)
    )
    m = a.merge(b, on=on, suffixes=("_a", "_b")) if paired else None
    rows = []
    for c in metrics:
        if paired:
            xa, xb = m[f"{c}_a"].to_numpy(float), m[f"{c}_b"].to_numpy(float)
            ok = np.isfinite(xa) & np.isfinite(xb)
            xa, xb = xa[ok], xb[ok]
            d = xb - xa
            n = len(d)
            se, dof = (d.std(ddof=1) / np.sqrt(n) if n > 1 else np.nan), n - 1
            if c in proportions:  # exact McNemar: the discordant pairs' split under H0 is Bin(·, 1/2)
                up, down = int(np.sum(d > 0)), int(np.sum(d < 0))
                p = stats.binomtest(up, up + down, 0.5).pvalue if up + down else (1.0 if n else np.nan)
        else:
            xa, xb = a[c].dropna().to_numpy(float), b[c].dropna().to_numpy(float)
            na, nb = len(xa), len(xb)
            va = xa.var(ddof=1) / na if na > 1 else np.nan
            vb = xb.var(ddof=1) / nb if nb > 1 else np.nan
            se = np.sqrt(va + vb)  # Welch-Satterthwaite degrees of freedom
            dof = (va + vb) ** 2 / (va**2 / (na - 1) + vb**2 / (nb - 1)) if se > 0 else na + nb - 2
            if c in proportions:
                ka, kb = int(xa.sum()), int(xb.sum())
                p = stats.fisher_exact([[ka, na - ka], [kb, nb - kb]]).pvalue if na and nb else np.nan
        mean_a = xa.mean() if len(xa) else np.nan
        mean_b = xb.mean() if len(xb) else np.nan
        change = mean_b - mean_a
        if c not in proportions:
            p = _t_test_p(change, se, dof)
        half = stats.t.ppf(0.5 + confidence / 2, max(dof, 1)) * se
        rows.append(dict(
            metric=c, baseline=mean_a, candidate=mean_b, change=change,
            change_pct=100 * change / abs(mean_a) if mean_a else np.nan, ci_lo=change - half, ci_hi=change + half,
            p_value=p, n_baseline=len(xa), n_candidate=len(xb), paired=paired,
        ))  # fmt: skip
    return pd.DataFrame(rows)


def _t_test_p(change: float, se: float, dof: float) -> float:
    """Two-sided p-value of a t statistic change/se (1 for no change and no spread, 0 for a
    change without spread, NaN where se is undefined)."""
    if not np.isfinite(se) or not np.isfinite(change):
        return np.nan
    if se == 0:
        return 1.0 if change == 0 else 0.0
    return float(2 * stats.t.sf(abs(change) / se, max(dof, 1)))
