"""Statistics of a study's trial rows: per-group summaries with confidence intervals, paired
comparisons between settings, and the multiple-testing adjustment of a family of comparisons.
All tests and intervals are scipy.stats's (t, Welch, exact binomial / McNemar, Fisher, BH)."""

from __future__ import annotations

from typing import Iterable

import numpy as np
import pandas as pd
from scipy import stats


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
    # the bounds hold the estimate itself: at k = 0 or k = n, mid ∓ half is 0 or 1 only up to rounding
    lo, hi = np.clip(np.minimum(mid - half, ph), 0, 1), np.clip(np.maximum(mid + half, ph), 0, 1)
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


COMPARE_COLUMNS = (
    "baseline",
    "candidate",
    "change",
    "change_pct",
    "ci_lo",
    "ci_hi",
    "p_value",
    "n_baseline",
    "n_candidate",
    "paired",
)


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
            if c in proportions:  # exact McNemar: the discordant pairs' split under H0 is Bin(·, 1/2)
                up, down = int(np.sum(d > 0)), int(np.sum(d < 0))
                p = stats.binomtest(up, up + down, 0.5).pvalue if up + down else (1.0 if len(d) else np.nan)
            test = stats.ttest_rel(xb, xa) if len(d) > 1 and np.ptp(d) > 0 else None
        else:
            xa, xb = a[c].dropna().to_numpy(float), b[c].dropna().to_numpy(float)
            na, nb = len(xa), len(xb)
            if c in proportions:
                ka, kb = int(xa.sum()), int(xb.sum())
                p = stats.fisher_exact([[ka, na - ka], [kb, nb - kb]]).pvalue if na and nb else np.nan
            spread = na > 1 and nb > 1 and (np.ptp(xa) > 0 or np.ptp(xb) > 0)
            test = stats.ttest_ind(xb, xa, equal_var=False) if spread else None  # Welch
        mean_a = xa.mean() if len(xa) else np.nan
        mean_b = xb.mean() if len(xb) else np.nan
        change = mean_b - mean_a
        if test is not None:
            ci = test.confidence_interval(confidence)
            lo, hi, p_t = float(ci.low), float(ci.high), float(test.pvalue)
        else:  # no spread: the change is exact where both sides have samples
            known = len(xa) > 1 and len(xb) > 1 and np.isfinite(change)
            lo = hi = change if known else np.nan
            p_t = (1.0 if change == 0 else 0.0) if known else np.nan
        if c not in proportions:
            p = p_t
        rows.append(
            dict(
                metric=c,
                baseline=mean_a,
                candidate=mean_b,
                change=change,
                change_pct=100 * change / abs(mean_a) if mean_a else np.nan,
                ci_lo=lo,
                ci_hi=hi,
                p_value=p,
                n_baseline=len(xa),
                n_candidate=len(xb),
                paired=paired,
            )
        )
    return pd.DataFrame(rows)


def adjust_p(p) -> np.ndarray:
    """Benjamini-Hochberg adjusted p-values of a family of tests (NaN entries left out and kept
    NaN): the report makes tens of comparisons, and a raw p < 0.05 among them is expected by chance."""
    p = np.asarray(p, float)
    out = np.full(p.shape, np.nan)
    ok = np.isfinite(p)
    if ok.any():
        out[ok] = stats.false_discovery_control(p[ok], method="bh")
    return out
