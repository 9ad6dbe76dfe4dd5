"""Thesis-style tables (Tables 2-6) and plots of a sweep's results: ``jaxsmpc report DIR``.

Tables give, per controller (or per combination of swept values), the mean and the sample standard
deviation σ over trials as the thesis does, plus the 95 % confidence interval of the mean
(t-distribution, n − 1 degrees of freedom; Wilson's score interval for the goal and fall rates).
The comparisons table answers "is the SMPC worth it" pair by pair (MPC → SMPC, MPC-L → SMPC-L, ...):
the change of each headline metric, its 95 % interval and a p-value, from trials paired on their
seed (the same noise and start phase in every controller), ``stats.compare``. Grids over two
numeric settings (e.g. Σw scale × p) also get pivot tables and heatmaps. Everything is printed and
written to DIR/report/ (markdown, CSV, PNG).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from jaxsmpc.evaluator import results, stats
from jaxsmpc.presets import PRESETS

MAX_TABLE_COLUMNS = 12  # more groups than this: thesis tables go to CSV only
MAX_COMPARISON_ROWS = 60  # more rows than this: the comparisons go to CSV only


# (table title, [(column, label, scale)]) in the thesis's row order.
TABLES: list[tuple[str, str, list[tuple[str, str, float]]]] = [
    ("table2", "Table 2 – number of ω constraint violations (MPC ticks)", [
        ("n_viol_wx_max", "n ω_x,max", 1.0), ("n_viol_wx_min", "n ω_x,min", 1.0),
        ("n_viol_wy_max", "n ω_y,max", 1.0), ("n_viol_wy_min", "n ω_y,min", 1.0),
    ]),
    ("table3", "Table 3 – RMS of the angular momentum rate L̇ [N·m]", [
        ("rms_ldot_x", "RMS L̇_φ", 1.0), ("rms_ldot_y", "RMS L̇_θ", 1.0), ("rms_ldot_z", "RMS L̇_ψ", 1.0),
    ]),
    ("table4", "Table 4 – RMS error of the angular trajectory (×10⁻³; rad/s, rad)", [
        ("rms_omega_x", "RMS ω_x", 1e3), ("rms_omega_y", "RMS ω_y", 1e3), ("rms_omega_z", "RMS ω_z", 1e3),
        ("rms_theta_x", "RMS φ", 1e3), ("rms_theta_y", "RMS θ", 1e3), ("rms_theta_z", "RMS ψ", 1e3),
    ]),
    ("table5", "Table 5 – RMS error of the linear trajectory (×10⁻³; m/s, m)", [
        ("rms_vel_x", "RMS ẋ", 1e3), ("rms_vel_y", "RMS ẏ", 1e3), ("rms_vel_z", "RMS ż", 1e3),
        ("rms_pos_x", "RMS x", 1e3), ("rms_pos_y", "RMS y", 1e3), ("rms_pos_z", "RMS z", 1e3),
    ]),
    ("table6", "Table 6 – cost J_c (mean QP objective per tick) and time per MPC tick t_c [ms]", [
        ("cost_mean", "J_c", 1.0), ("tc_ms", "t_c batch [ms]", 1.0), ("tc_trial_ms", "t_c per trial [ms]", 1.0),
    ]),
    ("outcomes", "Outcomes and QP statistics", [
        ("goal", "reached goal (fraction)", 1.0), ("fall", "fell (fraction)", 1.0),
        ("distance", "distance [m]", 1.0), ("outcome_time", "outcome time [s]", 1.0),
        ("qp_iters_mean", "QP iterations, mean", 1.0), ("qp_iters_max", "QP iterations, max", 1.0),
        ("qp_not_solved", "ticks with QP not SOLVED", 1.0),
    ]),
]  # fmt: skip


PROPORTIONS = ("goal", "fall")  # 0/1 per trial: Wilson intervals, exact tests

# (baseline, candidate) controller pairs of the comparisons table: the chance constraints alone
# (MPC → SMPC), against hard constraints (MPC-C → SMPC), the same with the L̇ weighting, and the
# L̇ weighting alone (thesis Section 5).
PAIRS = [("MPC", "SMPC"), ("MPC-C", "SMPC"), ("MPC-L", "SMPC-L"), ("MPC-CL", "SMPC-L"),
         ("MPC", "MPC-L"), ("SMPC", "SMPC-L")]  # fmt: skip
COMPARE_METRICS = [
    ("n_viol_total", "ω violations"), ("n_viol_wx_max", "n ω_x,max"), ("rms_ldot_x", "RMS L̇_φ [N·m]"),
    ("rms_ldot_y", "RMS L̇_θ [N·m]"), ("cost_mean", "J_c"), ("goal", "reached goal"), ("fall", "fell"),
]  # fmt: skip


def add_derived(df: pd.DataFrame) -> pd.DataFrame:
    """Columns the report uses: total violations, goal/fall flags, ticks the QP did not solve."""
    df = df.copy()
    viol = [c for c in ("n_viol_wx_max", "n_viol_wx_min", "n_viol_wy_max", "n_viol_wy_min") if c in df]
    df["n_viol_total"] = df[viol].sum(axis=1)
    df["goal"] = (df["outcome_name"] == "GOAL").astype(float)  # jaxsmpc.control.Outcome's names
    df["fall"] = (df["outcome_name"] == "FALL").astype(float)
    status = [c for c in df.columns if c.startswith("qp_status_")]
    if status and "qp_status_SOLVED" in df:
        df["qp_not_solved"] = df[status].sum(axis=1) - df["qp_status_SOLVED"]
    return df


def group_keys(df: pd.DataFrame, swept: list[str]) -> list[str]:
    keys = [k for k in swept if k in df.columns and k not in ("seed", "start_phase")]
    vec = [c for c in df.columns if any(c.startswith(f"{k}_") for k in swept if k not in df.columns)]
    keys += [c for c in vec if c not in keys and df[c].nunique() > 1 and not c.startswith("sigma_w_eff_")]
    return keys or ["preset"]


def _label(row_key) -> str:
    return " ".join(str(x) for x in row_key) if isinstance(row_key, tuple) else str(row_key)


def _order(df: pd.DataFrame, by: list[str]) -> pd.DataFrame:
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


def thesis_table(df: pd.DataFrame, by: list[str], rows: list[tuple[str, str, float]]) -> pd.DataFrame:
    """Rows = (mean, σ, 95 % CI) of each metric, columns = groups (controllers), strings."""
    cols = [c for c, _, _ in rows if c in df.columns]
    s = stats.summary(_order(df, by), by=by, metrics=cols, proportions=PROPORTIONS)
    out = {}
    for c, label, scale in rows:
        if c not in cols:
            continue
        out[f"{label} mean"] = [fmt(v * scale) for v in s[(c, "mean")]]
        out[f"{label} σ"] = [fmt(v * scale) for v in s[(c, "std")]]
        out[f"{label} 95% CI"] = [
            f"[{fmt(lo * scale)}, {fmt(hi * scale)}]" for lo, hi in zip(s[(c, "ci_lo")], s[(c, "ci_hi")], strict=True)
        ]
    t = pd.DataFrame(out, index=[_label(k) for k in s.index]).T
    t.index.name = "parameter"
    return t


def comparisons(df: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """``stats.compare`` for every pair of ``PAIRS`` present, within each combination of the other
    grouping keys (e.g. per Σw scale × p point), trials paired on seed and start phase. Columns: the
    other keys, comparison ("MPC → SMPC"), metric (its label), then compare's columns and
    ``p_adjusted``: Benjamini-Hochberg over every row of the table (the family of comparisons).
    Empty when ``by`` has no preset or no pair is present."""
    if "preset" not in by:
        return pd.DataFrame()
    rest = [k for k in by if k != "preset"]
    labels = dict(COMPARE_METRICS)
    metrics = [c for c, _ in COMPARE_METRICS if c in df.columns]
    parts = []
    for gk, g in (df.groupby(rest, sort=False) if rest else [((), df)]):
        present = set(g["preset"])
        for a, b in PAIRS:
            if a not in present or b not in present:
                continue
            c = stats.compare(g, a, b, metrics, proportions=PROPORTIONS)
            c.insert(0, "comparison", f"{a} → {b}")
            for i, (k, v) in enumerate(zip(rest, gk if isinstance(gk, tuple) else (gk,), strict=True)):
                c.insert(i, k, v)
            c["metric"] = c["metric"].map(labels)
            parts.append(c)
    if not parts:
        return pd.DataFrame()
    out = pd.concat(parts, ignore_index=True)
    out.insert(out.columns.get_loc("p_value") + 1, "p_adjusted", stats.adjust_p(out["p_value"]))  # the family
    return out


def _comparison_labels(c: pd.DataFrame) -> list[str]:
    """Each row's comparison with the other grouping keys before it ("1.0 0.05 SMPC → SMPC-L")."""
    keys = [k for k in c.columns if k not in stats.COMPARE_COLUMNS and k not in ("metric", "p_adjusted")]
    return [_label(tuple(r)) for r in c[keys].itertuples(index=False)]


def comparisons_text(c: pd.DataFrame) -> pd.DataFrame:
    """The comparisons table formatted for print and markdown, one row per comparison and metric:
    the two means, the change (and in % of the baseline), its 95 % interval, p, n (trials; pairs
    when paired)."""
    return pd.DataFrame({
        "metric": c["metric"].to_numpy(),
        "baseline → candidate": [f"{fmt(a)} → {fmt(b)}" for a, b in zip(c["baseline"], c["candidate"], strict=True)],
        "change": [f"{fmt(d)} ({fmt(pc)} %)" if np.isfinite(pc) else fmt(d)
                   for d, pc in zip(c["change"], c["change_pct"], strict=True)],
        "95% CI": [f"[{fmt(lo)}, {fmt(hi)}]" for lo, hi in zip(c["ci_lo"], c["ci_hi"], strict=True)],
        "p": [_p_text(p) for p in c["p_value"]],
        "p (BH)": [_p_text(p) for p in c["p_adjusted"]],
        "n": [str(a) if pr else f"{a} / {b}" for a, b, pr in zip(c["n_baseline"], c["n_candidate"], c["paired"],
                                                                 strict=True)],
    }, index=pd.Index(_comparison_labels(c), name="comparison"))  # fmt: skip


def _p_text(p: float) -> str:
    return ("< 0.001" if p < 1e-3 else f"{p:.3f}") if np.isfinite(p) else "–"


def markdown(df: pd.DataFrame) -> str:
    """A DataFrame as a GitHub markdown table (index as first column)."""
    head = [str(df.index.name or "")] + [str(c) for c in df.columns]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for idx, row in df.iterrows():
        lines.append("| " + " | ".join([str(idx)] + [v if isinstance(v, str) else fmt(v) for v in row]) + " |")
    return "\n".join(lines)


def numeric_swept(df: pd.DataFrame, keys: list[str]) -> list[str]:
    return [k for k in keys if pd.api.types.is_numeric_dtype(df[k]) and df[k].nunique() > 1]


def pivots(df: pd.DataFrame, keys: list[str], metrics: list[str]) -> dict[str, pd.DataFrame]:
    """Mean of each metric over a 2-D numeric grid (first two numeric swept keys), per other group."""
    num = numeric_swept(df, keys)
    if len(num) < 2:
        return {}
    x, y = num[:2]
    rest = [k for k in keys if k not in (x, y)]
    out = {}
    groups = df.groupby(rest, sort=False) if rest else [((), df)]
    for gk, g in groups:
        gl = "_".join(str(v) for v in (gk if isinstance(gk, tuple) else (gk,)))
        for m in metrics:
            pv = g.pivot_table(index=x, columns=y, values=m, aggfunc="mean")
            out[f"{m}{'__' + gl if gl else ''}"] = pv
    return out


# --------------------------------------------------------------------------------------------
# Plots


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    _plt().close(fig)
    results.write_bytes(path, buf.getvalue())


def plot_against(df: pd.DataFrame, keys: list[str], metric: str, path: Path) -> bool:
    """metric (mean ± 95 % CI) against each numeric swept key; one line per value of the other."""
    num = numeric_swept(df, keys)
    if not num:
        return False
    cat = [k for k in keys if k not in num]
    plt = _plt()
    panels = list(df.groupby(cat, sort=False)) if cat else [("all", df)]
    fig, axes = plt.subplots(len(num), len(panels), figsize=(4.5 * len(panels), 3.4 * len(num)), squeeze=False)
    for i, x in enumerate(num):
        hue = [k for k in num if k != x][:1]
        for j, (pk, g) in enumerate(panels):
            ax = axes[i, j]
            lines = g.groupby(hue, sort=True) if hue else [(None, g)]
            for hk, h in lines:
                s = stats.summary(h, by=x, metrics=[metric]).sort_index()
                mean, lo, hi = s[(metric, "mean")], s[(metric, "ci_lo")], s[(metric, "ci_hi")]
                yerr = np.vstack([(mean - lo).fillna(0), (hi - mean).fillna(0)])
                lab = f"{hue[0]}={hk[0] if isinstance(hk, tuple) else hk}" if hue else None
                ax.errorbar(s.index, mean, yerr=yerr, marker="o", capsize=3, label=lab)
            xs = np.sort(g[x].unique())
            if x in ("p", "sigma_w_scale") and xs.min() > 0:
                ax.set_xscale("log")
                ax.minorticks_off()
            ax.set_xticks(xs, [fmt(v) for v in xs], rotation=45, fontsize=7)
            ax.set_xlabel(x)
            ax.set_ylabel(metric)
            ax.set_title(_label(pk))
            ax.grid(alpha=0.3)
            if hue:
                ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path)
    return True


def heatmaps(pvs: dict[str, pd.DataFrame], folder: Path) -> list[Path]:
    plt = _plt()
    paths = []
    for name, pv in pvs.items():
        fig, ax = plt.subplots(figsize=(5.5, 4.2))
        im = ax.imshow(pv.to_numpy(dtype=float), origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(pv.shape[1]), [fmt(v) for v in pv.columns], rotation=45)
        ax.set_yticks(range(pv.shape[0]), [fmt(v) for v in pv.index])
        ax.set_xlabel(str(pv.columns.name))
        ax.set_ylabel(str(pv.index.name))
        for (r, c), v in np.ndenumerate(pv.to_numpy(dtype=float)):
            ax.text(c, r, fmt(v), ha="center", va="center", fontsize=6, color="w")
        fig.colorbar(im, ax=ax)
        ax.set_title(name.replace("__", " — "), fontsize=9)
        fig.tight_layout()
        p = folder / f"heatmap_{name}.png"
        _save(fig, p)
        paths.append(p)
    return paths


def plot_bars(df: pd.DataFrame, by: list[str], metrics: list[str], path: Path) -> None:
    plt = _plt()
    s = stats.summary(_order(df, by), by=by, metrics=metrics)
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics), 3.2), squeeze=False)
    labels = [_label(k) for k in s.index]
    for ax, m in zip(axes[0], metrics, strict=True):
        mean = s[(m, "mean")].to_numpy()
        err = (s[(m, "ci_hi")] - s[(m, "mean")]).fillna(0).to_numpy()
        ax.errorbar(range(len(labels)), mean, yerr=err, fmt="o", capsize=4)
        ax.margins(x=0.15)
        ax.grid(alpha=0.3)
        ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right", fontsize=7)
        ax.set_title(m, fontsize=9)
    fig.tight_layout()
    _save(fig, path)


def plot_comparisons(c: pd.DataFrame, path: Path) -> None:
    """A forest plot of ``comparisons``: per metric, each pair's change in % of its baseline's mean
    (the goal and fall rates: in percentage points) with the 95 % interval, a zero line; black
    where p < 0.05."""
    plt = _plt()
    metrics = list(dict.fromkeys(c["metric"]))
    labels = list(dict.fromkeys(_comparison_labels(c)))
    rates = {label for k, label in COMPARE_METRICS if k in PROPORTIONS}
    fig, axes = plt.subplots(1, len(metrics), figsize=(2.6 * len(metrics), 0.45 * len(labels) + 1.4),
                             sharey=True, squeeze=False)  # fmt: skip
    for ax, m in zip(axes[0], metrics, strict=True):
        r = c[c["metric"] == m]
        rate = m in rates
        scale = 100.0 if rate else 100 / r["baseline"].abs().replace(0, np.nan)
        mid, lo, hi = r["change"] * scale, r["ci_lo"] * scale, r["ci_hi"] * scale
        y = np.arange(len(r))[::-1]
        sig = (r["p_value"] < 0.05).to_numpy()
        for colour, sel in (("k", sig), ("0.6", ~sig)):
            ax.errorbar(mid[sel], y[sel], xerr=np.vstack([(mid - lo)[sel], (hi - mid)[sel]]), fmt="o",
                        color=colour, capsize=3)  # fmt: skip
        ax.axvline(0, color="r", lw=0.8)
        ax.set_yticks(y, _comparison_labels(r), fontsize=7)
        ax.set_title(m, fontsize=8)
        ax.set_xlabel("change [percentage points]" if rate else "change [% of baseline]", fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, path)


def plot_omega_trace(traces: pd.DataFrame, df: pd.DataFrame, path: Path, t0: float | None = None,
                     span: float = 12.0) -> bool:
    """ω_x and ω_y of the first trial of one setting per controller, with the bounds (Figure 15)."""
    if traces.empty:
        return False
    plt = _plt()
    first = df[df["trial"] == 0].drop_duplicates("preset")
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for _, row in first.iterrows():
        tr = traces[traces["setting_id"] == row["setting_id"]]
        if t0 is not None:
            tr = tr[(tr["time"] >= t0) & (tr["time"] <= t0 + span)]
        for ax, a in zip(axes, "xy", strict=True):
            ax.plot(tr["time"], tr[f"omega_{a}"], lw=0.9, label=row["preset"])
    for ax, a in zip(axes, "xy", strict=True):
        tr = traces
        ax.axhline(float(tr[f"omega_hi_{a}"].iloc[0]), color="k", ls="--", lw=0.8)
        ax.axhline(float(tr[f"omega_lo_{a}"].iloc[0]), color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"ω_{a} [rad/s]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=3)
    axes[1].set_xlabel("time [s]")
    axes[0].set_title("angular velocity against its bounds (first trial of each controller; cf. Figure 15)")
    fig.tight_layout()
    _save(fig, path)
    return True


# --------------------------------------------------------------------------------------------


def missing_trials(df: pd.DataFrame, cfg: dict) -> list[tuple[str, int]]:
    """(setting, trials missing) for each setting of the study's config.json with fewer rows than
    its ``trials``; empty for a complete study (or without a config)."""
    settings, trials = cfg.get("settings"), cfg.get("trials")
    if not settings or not trials:
        return []
    have = df.groupby("setting_id").size() if "setting_id" in df else pd.Series(dtype=int)
    swept = cfg.get("swept") or ["preset"]
    out = []
    for i, s in enumerate(settings):
        k = trials - int(have.get(i, 0))
        if k > 0:
            out.append((", ".join(f"{key}={s.get(key)}" for key in swept), k))
    return out


def write_report(out: str | Path, by: list[str] | None = None, stream=None, trace_start: float | None = None,
                 trace_span: float = 12.0) -> Path:
    """Tables to `stream` (default stdout) and DIR/report/; plots as PNG. Returns the report folder."""
    stream = stream or sys.stdout
    out = Path(out)
    df = add_derived(results.load(out))
    try:
        cfg = results.load_config(out)
    except FileNotFoundError:
        cfg = {}
    swept = list(cfg.get("swept", []))
    by = by or group_keys(df, swept)
    rep = out / "report"

    md = [f"# Report: {out.name}", ""]
    missing = missing_trials(df, cfg)
    if missing:
        note = ("INCOMPLETE: " + "; ".join(f"{k} of {cfg['trials']} trials missing for {s}" for s, k in missing)
                + " (run `jaxsmpc sweep FILE --resume` to finish the study)")
        md += [note, ""]
        print(note, file=stream)
    md += [f"{len(df)} trials; groups by {', '.join(by)}; "
           "mean, σ (sample) and 95 % confidence interval of the mean (t-distribution; Wilson's score "
           "interval for the goal and fall rates).", ""]
    n_groups = len(df.groupby(by))
    wide = n_groups > MAX_TABLE_COLUMNS
    if wide:
        note = (f"{n_groups} groups: Tables 2-6 are in the CSV files only (one column per group); "
                "see the pivot tables below.")
        md += [note, ""]
        print(note, file=stream)
    for name, title, rows in TABLES:
        t = thesis_table(df, by, rows)
        if t.empty:
            continue
        results.write_csv(rep / f"{name}.csv", t)
        if not wide:
            md += [f"## {title}", "", markdown(t), ""]
            print(f"\n{title}\n{t.to_string()}", file=stream)

    cmp = comparisons(df, by)
    if not cmp.empty:
        results.write_csv(rep / "comparisons.csv", cmp.set_index([c for c in cmp if c not in stats.COMPARE_COLUMNS and c != "p_adjusted"]))
        if len(cmp) <= MAX_COMPARISON_ROWS:
            t = comparisons_text(cmp)
            title = ("Comparisons – change from baseline to candidate controller, trials paired on their seed "
                     "(95 % CI of the change; p: paired t-test, exact McNemar test for the rates; p (BH): "
                     "Benjamini-Hochberg adjusted over the table)")
            if not cmp["paired"].all():
                note = (f"{int((~cmp['paired']).sum())} comparison rows could not pair their trials one to one "
                        "(missing or repeated seeds): they use Welch's / Fisher's unpaired tests (n shows both sides).")
                md += [note, ""]
                print(note, file=stream)
            md += [f"## {title}", "", markdown(t), "", "![comparisons](comparisons.png)", ""]
            print(f"\n{title}\n{t.to_string()}", file=stream)
            plot_comparisons(cmp, rep / "comparisons.png")
        else:
            print(f"\n{len(cmp)} comparison rows -> {rep}/comparisons.csv", file=stream)

    metrics = [c for _, _, rows in TABLES for c, _, _ in rows if c in df.columns] + ["n_viol_total"]
    results.write_csv(rep / "summary.csv", stats.summary(_order(df, by), by=by, metrics=metrics,
                                                          proportions=PROPORTIONS))

    pvs = pivots(df, by, ["n_viol_total", "n_viol_wx_max", "cost_mean", "qp_not_solved", "fall"])
    for name, pv in pvs.items():
        results.write_csv(rep / f"pivot_{name}.csv", pv)
        md += [f"## Pivot: mean {name.replace('__', ' — ')}", "", markdown(pv.map(fmt).rename_axis(
            f"{pv.index.name} \\ {pv.columns.name}")), ""]
    if pvs:
        print(f"\n{len(pvs)} pivot tables -> {rep}/pivot_*.csv", file=stream)
        heatmaps({k: v for k, v in pvs.items() if k.startswith(("n_viol_total", "cost_mean"))}, rep)
    for m in ("n_viol_total", "cost_mean"):
        plot_against(df, by, m, rep / f"{m}_vs_settings.png")
    plot_bars(df, by, ["n_viol_wx_max", "n_viol_wx_min", "n_viol_wy_max", "n_viol_wy_min", "cost_mean"],
              rep / "violations_cost.png")
    plot_omega_trace(results.load_traces(out), df, rep / "omega_trace.png", trace_start, trace_span)
    results.write_text(rep / "tables.md", "\n".join(md) + "\n")
    print(f"\nreport written to {rep}/", file=stream)
    return rep
