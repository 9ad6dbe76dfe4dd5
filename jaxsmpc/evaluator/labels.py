"""The labels and number formats the report's tables and its figures share (`report`, `plots`):
one module both import, so that neither imports the other."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from jaxsmpc.evaluator import stats
from jaxsmpc.presets import PRESETS

PROPORTIONS = ("goal", "fall")  # 0/1 per trial: Wilson intervals, exact tests


def row_label(row_key) -> str:
    return " ".join(str(x) for x in row_key) if isinstance(row_key, tuple) else str(row_key)


def ordered(df: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    if "preset" in by:
        df = df.assign(_p=df["preset"].map({p: i for i, p in enumerate(PRESETS)}).fillna(99))
        return df.sort_values(["_p"] + [b for b in by if b != "preset"]).drop(columns="_p")
    return df.sort_values(by)


def fmt(x: float) -> str:
    if x is None or not np.isfinite(x):
        return "–"
    a = abs(x)
    if a == 0:
        return "0"
    if a >= 1000:
        return f"{x:.1f}"
    digits = max(0, 3 - int(math.floor(math.log10(a))) - 1)
    return f"{x:.{min(digits, 6)}f}"


def comparison_labels(c: pd.DataFrame) -> list[str]:
    """Each row's comparison with the other grouping keys before it ("1.0 0.05 SMPC → SMPC-L")."""
    keys = [k for k in c.columns if k not in stats.COMPARE_COLUMNS and k not in ("metric", "p_adjusted")]
    return [row_label(tuple(r)) for r in c[keys].itertuples(index=False)]


def numeric_swept(df: pd.DataFrame, keys: list[str]) -> list[str]:
    return [k for k in keys if pd.api.types.is_numeric_dtype(df[k]) and df[k].nunique() > 1]
