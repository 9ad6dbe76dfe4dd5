"""The report's figures, sized for a paper (one column 3.5 in, two columns 7.1 in, text ≥ 8 pt),
with labelled axes and units, a caption line saying what the bars are, and each written as PNG
(200 dpi) and PDF. Every interval drawn is a 95 % confidence interval of a mean (t) or of a rate
(Wilson), from `jaxsmpc.evaluator.stats`."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pandas as pd

from jaxsmpc.evaluator import metrics, results, stats
from jaxsmpc.evaluator.labels import PROPORTIONS, comparison_labels, fmt, numeric_swept, ordered, row_label

COLUMN_IN, PAGE_IN = 3.5, 7.1
FONT = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "xtick.labelsize": 7.5,
    "ytick.labelsize": 7.5,
    "legend.fontsize": 7.5,
    "axes.formatter.useoffset": False,
}

# axis label (with its unit) of each metric a figure draws, from the metric registry
METRIC_LABELS = {name: m.axis_label for name, m in metrics.METRICS.items()}


def metric_label(m: str) -> str:
    return METRIC_LABELS.get(m, m)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: Path) -> None:
    """Write the figure as ``path`` (PNG, 200 dpi) and the same name with .pdf, atomically."""
    # no creation date in the PDF: the same data give the same bytes, so a rerun leaves git clean
    for fmt_, kw in (("png", {"dpi": 200}), ("pdf", {"metadata": {"CreationDate": None}})):
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt_, bbox_inches="tight", **kw)
        results.write_bytes(path.with_suffix(f".{fmt_}"), buf.getvalue())
    _plt().close(fig)


def _tick(v, setting: str = "") -> str:
    """A swept setting's value as a tick label: as short as it is exact (1.5, 4), in percent for
    the settings the axis label says so of (p = 0.005 → "0.5")."""
    from jaxsmpc.evaluator.schema import PERCENT_AXES

    try:
        return f"{float(v) * (100 if setting in PERCENT_AXES else 1):.6g}"
    except (TypeError, ValueError):
        return str(v)


def _legend_entry(setting: str, v) -> str:
    from jaxsmpc.evaluator.schema import AXIS_SYMBOLS, PERCENT_AXES

    unit = " %" if setting in PERCENT_AXES else ""
    return f"{AXIS_SYMBOLS.get(setting, setting)} = {_tick(v, setting)}{unit}"


def _xticks(ax, x: str, xs) -> None:
    from jaxsmpc.evaluator.schema import label

    if x in ("p", "sigma_w_scale") and xs.min() > 0:
        ax.set_xscale("log")
        ax.minorticks_off()
    ax.set_xticks(xs, [_tick(v, x) for v in xs], rotation=45)
    ax.set_xlabel(label(x))


def plot_against(df: pd.DataFrame, keys: list[str], metric: str, path: Path) -> bool:
    """metric (mean and 95 % CI) against each numeric swept key; one line per value of the other."""
    from jaxsmpc.evaluator.schema import label

    swept = numeric_swept(df, keys)
    cat = [k for k in keys if k not in swept]

    def hue_of(x):  # the other numeric setting, one line per value
        return [k for k in swept if k != x][:1]

    def lines(d, x):
        by = cat + hue_of(x)
        return list(d.groupby(by)) if by else [(None, d)]

    # a line needs two points: draw the axes along which some line has two values with data
    has = df.dropna(subset=[metric])
    num = [x for x in swept if any(g[x].nunique() >= 2 for _, g in lines(has, x))]
    if not num:
        return False
    plt = _plt()
    panels = list(df.groupby(cat, sort=False)) if cat else [("all", df)]
    with plt.rc_context(FONT):
        w = min(PAGE_IN, COLUMN_IN * len(panels))
        fig, axes = plt.subplots(
            len(num), len(panels), figsize=(w, 2.6 * len(num)), squeeze=False, sharey="row"
        )  # panels of a row compare on one scale
        for i, x in enumerate(num):
            hue = hue_of(x)
            for j, (pk, g) in enumerate(panels):
                ax = axes[i, j]
                for hk, h in g.groupby(hue, sort=True) if hue else [(None, g)]:
                    s = stats.summary(h, by=x, metrics=[metric]).sort_index()
                    mean, lo, hi = s[(metric, "mean")], s[(metric, "ci_lo")], s[(metric, "ci_hi")]
                    yerr = _err(mean, lo, hi)
                    hv = hk[0] if isinstance(hk, tuple) else hk
                    lab = _legend_entry(hue[0], hv) if hue else None
                    ax.errorbar(s.index, mean, yerr=yerr, marker="o", ms=3, capsize=2, lw=1, label=lab)
                _xticks(ax, x, np.sort(g[x].unique()))
                if j == 0:
                    ax.set_ylabel(metric_label(metric))
                ax.set_title(row_label(pk))
                ax.grid(alpha=0.3)
                if hue and j == len(panels) - 1:  # one legend per row, beside it, off the data
                    ax.legend(title=label(hue[0]), loc="upper left", bbox_to_anchor=(1.02, 1.0), title_fontsize=7)
        fig.suptitle("mean per trial and its 95 % confidence interval (t, over the trials of a point)", fontsize=8)
        fig.tight_layout()
        save(fig, path)
    return True


def _axis_position(values, v: float) -> float:
    """Where the value ``v`` falls on a heatmap axis of sorted ``values`` (cell index, interpolated)."""
    x = np.asarray(values, float)
    return float(np.interp(v, x, np.arange(len(x)))) if len(x) > 1 else 0.0


def heatmaps(
    pvs: dict[str, pd.DataFrame],
    folder: Path,
    marks: list[tuple[str, float, str]] | None = None,
    empty: dict[str, pd.DataFrame] | None = None,
) -> list[Path]:
    """One heatmap per pivot table (mean of a metric over two swept settings), values printed.
    ``marks``: (setting, value, label): a value that is a cell of that axis frames its row (column);
    one between two cells is a dashed line there, in proportion; e.g. the Σw the thesis chose and
    the measured one. ``empty``: per pivot, the text of its cells without a value (grey), e.g.
    "all fell" for a mean over the trials that walked."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    from jaxsmpc.evaluator.schema import label

    plt = _plt()
    paths = []
    for name, pv in pvs.items():
        metric = name.split("__")[0]
        vals = pv.to_numpy(dtype=float)
        with plt.rc_context(FONT):
            fig, ax = plt.subplots(figsize=(COLUMN_IN, 2.9))
            ax.set_facecolor("0.85")  # cells without a value
            im = ax.imshow(np.ma.masked_invalid(vals), origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(pv.shape[1]), [_tick(v, str(pv.columns.name)) for v in pv.columns], rotation=45)
            ax.set_yticks(range(pv.shape[0]), [_tick(v, str(pv.index.name)) for v in pv.index])
            ax.set_xlabel(label(str(pv.columns.name)))
            ax.set_ylabel(label(str(pv.index.name)))
            why = (empty or {}).get(name)
            for (r, c), v in np.ndenumerate(vals):
                if np.isfinite(v):
                    ax.text(
                        c,
                        r,
                        f"{v:.2f}" if metric in PROPORTIONS else fmt(v),
                        ha="center",
                        va="center",
                        fontsize=6,
                        color="w",
                    )
                else:
                    text = "not run" if why is None else str(why.iloc[r, c])
                    ax.text(c, r, text, ha="center", va="center", fontsize=5, color="0.3")
            keys = []  # the marks are named in a legend under the axes, off the cells' numbers
            for setting, v, text in marks or ():
                for axis, ticks in (("y", pv.index), ("x", pv.columns)):
                    if str(ticks.name) != setting or not ticks.min() <= v <= ticks.max():
                        continue
                    at = _axis_position(ticks, v)
                    n_along = pv.shape[1] if axis == "y" else pv.shape[0]
                    key = f"{text} ({_legend_entry(setting, v)})"
                    if abs(at - round(at)) < 1e-9:  # frame the row / column of that value, its numbers left readable
                        xy, w, h = ((-0.5, at - 0.5), n_along, 1) if axis == "y" else ((at - 0.5, -0.5), 1, n_along)
                        ax.add_patch(Rectangle(xy, w, h, fill=False, ec="r", lw=1.3, clip_on=False))
                        keys.append(Patch(fill=False, ec="r", lw=1.3, label=key))
                    else:  # between two cells, in proportion
                        (ax.axhline if axis == "y" else ax.axvline)(at, color="r", ls="--", lw=0.9)
                        keys.append(Line2D([], [], color="r", ls="--", lw=0.9, label=key))
            if keys:
                ax.legend(
                    handles=keys,
                    loc="upper center",
                    bbox_to_anchor=(0.5, -0.3),
                    ncol=len(keys),
                    frameon=False,
                    fontsize=6,
                    handlelength=1.6,
                )
            fig.colorbar(
                im, ax=ax, label=metric_label(metric) if metric in PROPORTIONS else f"mean {metric_label(metric)}"
            )
            group = name.split("__", 1)[1] if "__" in name else ""
            ax.set_title(f"{metric_label(metric)}{' — ' + group if group else ''}")
            fig.tight_layout()
            p = folder / f"heatmap_{name}.png"
            save(fig, p)
            paths.append(p)
    return paths


def _err(mean, lo, hi) -> np.ndarray:
    """(2, n) error-bar lengths below and above the mean: 0 where undefined, never negative
    (matplotlib refuses negative lengths; `stats` intervals hold their mean)."""
    mean, lo, hi = (np.asarray(a, float) for a in (mean, lo, hi))
    return np.maximum(np.nan_to_num(np.vstack([mean - lo, hi - mean])), 0.0)


def plot_bars(df: pd.DataFrame, by: list[str], metrics: list[str], path: Path) -> None:
    """Per group, the mean of each metric with its 95 % confidence interval."""

    plt = _plt()
    s = stats.summary(ordered(df, by), by=by, metrics=metrics)
    labels = [row_label(k) for k in s.index]
    n = int(s[(metrics[0], "n")].min())
    with plt.rc_context(FONT):
        cols = min(len(metrics), 3)
        rows = -(-len(metrics) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(PAGE_IN, 2.3 * rows), squeeze=False)
        for ax, m in zip(axes.ravel(), metrics):
            mean = s[(m, "mean")].to_numpy()
            err = _err(s[(m, "mean")], s[(m, "ci_lo")], s[(m, "ci_hi")])
            ax.errorbar(range(len(labels)), mean, yerr=err, fmt="o", ms=3, capsize=3)
            ax.margins(x=0.15)
            ax.grid(alpha=0.3)
            ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right")
            ax.set_ylabel(metric_label(m))
        for ax in axes.ravel()[len(metrics) :]:
            ax.axis("off")
        fig.suptitle(f"mean per trial and its 95 % confidence interval (t; at least {n} trials per group)", fontsize=8)
        fig.tight_layout()
        save(fig, path)


def plot_comparisons(c: pd.DataFrame, path: Path, rate_metrics: set[str]) -> None:
    """A forest plot of the report's comparisons: per metric, each pair's change in % of its
    baseline's mean (the rates in ``rate_metrics``: in percentage points) with its 95 % interval."""
    from matplotlib.lines import Line2D

    plt = _plt()
    metrics = list(dict.fromkeys(c["metric"]))
    labels = list(dict.fromkeys(comparison_labels(c)))
    with plt.rc_context(FONT):
        cols = min(len(metrics), 4)
        rows = -(-len(metrics) // cols)
        fig, axes = plt.subplots(
            rows, cols, figsize=(PAGE_IN, (0.22 * len(labels) + 0.9) * rows), sharey=True, squeeze=False
        )
        for ax, m in zip(axes.ravel(), metrics):
            r = c[c["metric"] == m]
            rate = m in rate_metrics
            scale = 100.0 if rate else 100 / r["baseline"].abs().replace(0, np.nan)
            mid, lo, hi = r["change"] * scale, r["ci_lo"] * scale, r["ci_hi"] * scale
            y = np.arange(len(r))[::-1]
            sig = (r["p_adjusted"] < 0.05).to_numpy()
            for colour, sel in (("k", sig), ("0.6", ~sig)):
                ax.errorbar(
                    mid[sel],
                    y[sel],
                    xerr=np.vstack([(mid - lo)[sel], (hi - mid)[sel]]),
                    fmt="o",
                    ms=3,
                    color=colour,
                    capsize=2,
                )
            ax.axvline(0, color="r", lw=0.8)
            ax.set_yticks(y, comparison_labels(r))
            ax.set_title(m)
            ax.set_xlabel("change [% points]" if rate else "change [% of baseline]")
            ax.grid(alpha=0.3)
        for ax in axes.ravel()[len(metrics) :]:
            ax.axis("off")
        handles = [
            Line2D([], [], color="k", marker="o", ls="", label="BH-adjusted p < 0.05"),
            Line2D([], [], color="0.6", marker="o", ls="", label="not significant"),
        ]
        fig.legend(handles=handles, loc="lower center", ncol=2, frameon=False, bbox_to_anchor=(0.5, -0.02))
        fig.suptitle(
            "change from baseline to candidate, with its 95 % confidence interval (trials paired on seed)", fontsize=8
        )
        fig.tight_layout(rect=(0, 0.04, 1, 1))
        save(fig, path)


def plot_omega_trace(
    traces: pd.DataFrame, df: pd.DataFrame, path: Path, t0: float | None = None, span: float = 12.0
) -> bool:
    """ω_x and ω_y of the first trial of each controller against the bounds (cf. Figure 15), one
    row of panels per controller so that no trace hides another."""
    if traces.empty:
        return False
    plt = _plt()
    first = df[df["trial"] == 0].drop_duplicates("preset")
    with plt.rc_context(FONT):
        fig, axes = plt.subplots(
            len(first), 2, figsize=(PAGE_IN, 1.2 * len(first) + 0.6), sharex=True, sharey="col", squeeze=False
        )
        for i, (_, row) in enumerate(first.iterrows()):
            tr = traces[(traces["setting_id"] == row["setting_id"]) & (traces["trial"] == row["trial"])]
            if t0 is not None:
                tr = tr[(tr["time"] >= t0) & (tr["time"] <= t0 + span)]
            for j, a in enumerate("xy"):
                ax = axes[i, j]
                ax.plot(tr["time"], tr[f"omega_{a}"], lw=0.7, color="C0")
                for b in ("hi", "lo"):
                    ax.axhline(float(tr[f"omega_{b}_{a}"].iloc[0]) if len(tr) else np.nan, color="k", ls="--", lw=0.7)
                ax.grid(alpha=0.3)
                if j == 0:
                    ax.set_ylabel(f"{row['preset']}\nω_x [rad/s]")
                else:
                    ax.set_ylabel("ω_y [rad/s]")
        for ax in axes[-1]:
            ax.set_xlabel("time [s]")
        fig.suptitle("measured angular velocity and its bounds (dashed), first trial of each controller", fontsize=8)
        fig.tight_layout()
        save(fig, path)
    return True


def binned_rates(df: pd.DataFrame, by: list[str], x: str, bins: int = 4) -> pd.DataFrame:
    """Per group of ``by`` and per quantile bin of the drawn quantity ``x``: trials, goal rate and
    mean ω violations with their 95 % intervals (Wilson; t); column ``x_mid``: the bin's centre."""
    edges = np.unique(np.quantile(df[x].dropna(), np.linspace(0.0, 1.0, bins + 1)))
    if len(edges) < 2:
        return pd.DataFrame()
    k = np.clip(np.searchsorted(edges, df[x].to_numpy(), side="right") - 1, 0, len(edges) - 2)
    d = df.assign(_bin=k)
    s = stats.summary(d, by=[*by, "_bin"], metrics=["goal", "n_viol_total"], proportions=("goal",))
    mid = 0.5 * (edges[:-1] + edges[1:])
    s[("x_mid", "")] = mid[s.index.get_level_values("_bin").to_numpy()]
    return s.sort_index()


def plot_binned(df: pd.DataFrame, by: list[str], xs: list[str], path: Path, bins: int = 4) -> bool:
    """Goal rate and ω violations against each drawn quantity (quantile bins), one line per group:
    where each controller stops coping."""
    from jaxsmpc.evaluator.schema import label

    xs = [x for x in xs if x in df and df[x].nunique() > 1]
    if not xs:
        return False
    plt = _plt()
    with plt.rc_context(FONT):
        fig, axes = plt.subplots(2, len(xs), figsize=(min(PAGE_IN, 2.4 * len(xs)), 4.4), squeeze=False)
        for j, x in enumerate(xs):
            s = binned_rates(df, by, x, bins)
            if s.empty:
                continue
            for gk, g in s.groupby(level=list(range(len(by))), sort=False) if by else [("all", s)]:
                mid = g[("x_mid", "")].to_numpy()
                for i, m in enumerate(("goal", "n_viol_total")):
                    mean, lo, hi = (g[(m, k)].to_numpy(float) for k in ("mean", "ci_lo", "ci_hi"))
                    axes[i, j].errorbar(
                        mid, mean, yerr=_err(mean, lo, hi), marker="o", ms=3, capsize=2, lw=1, label=row_label(gk)
                    )
            for i, m in enumerate(("goal", "n_viol_total")):
                axes[i, j].set_ylabel(metric_label(m))
                axes[i, j].set_xlabel(label(x))
                axes[i, j].grid(alpha=0.3)
            axes[0, j].set_ylim(-0.05, 1.05)
        axes[0, 0].legend()
        fig.suptitle(
            f"per quantile bin of each drawn quantity ({bins} bins): rate / mean with its 95 % confidence interval",
            fontsize=8,
        )
        fig.tight_layout()
        save(fig, path)
    return True
