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

import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from jaxsmpc.evaluator import metrics, plots, results, stats
from jaxsmpc.evaluator.labels import PROPORTIONS, comparison_labels, fmt, numeric_swept, ordered, row_label  # noqa: F401

MAX_TABLE_COLUMNS = 12  # more groups than this: thesis tables go to CSV only
MAX_COMPARISON_ROWS = 60  # more rows than this: the comparisons go to CSV only


# (table id, title, [(column, label, scale)]) in the thesis's row order, from the metric registry
TABLES: list[tuple[str, str, list[tuple[str, str, float]]]] = [
    (name, title, [(c, metrics.METRICS[c].label, metrics.METRICS[c].scale) for c in cols])
    for name, (title, cols) in metrics.TABLES.items()
]


# (baseline, candidate) controller pairs of the comparisons table: the chance constraints alone
# (MPC → SMPC), against hard constraints (MPC-C → SMPC), the same with the L̇ weighting, and the
# L̇ weighting alone (thesis Section 5).
PAIRS = [
    ("MPC", "SMPC"),
    ("MPC-C", "SMPC"),
    ("MPC-L", "SMPC-L"),
    ("MPC-CL", "SMPC-L"),
    ("MPC", "MPC-L"),
    ("SMPC", "SMPC-L"),
]
COMPARE_METRICS = [(c, metrics.METRICS[c].compare_label) for c in metrics.COMPARED]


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


def without_falls(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with the walking metrics of Tables 2-6 (and the comparisons' non-rate metrics) set to NaN
    for the trials that fell or went non-finite: those are reported apart (outcomes table, fall
    rate), not mixed into the means of a walking robot's violations, tracking and cost."""
    fell = df["outcome_name"].isin(["FALL", "NON_FINITE"])
    cols = {c for name, _, rows in TABLES if name != "outcomes" for c, _, _ in rows if c in df.columns}
    cols |= {c for c, _ in COMPARE_METRICS if c in df.columns and c not in PROPORTIONS}
    out = df.copy()
    out.loc[fell, sorted(cols)] = np.nan
    return out


def group_keys(df: pd.DataFrame, swept: list[str]) -> list[str]:
    keys = [k for k in swept if k in df.columns and k not in ("seed", "start_phase")]
    vec = [c for c in df.columns if any(c.startswith(f"{k}_") for k in swept if k not in df.columns)]
    keys += [c for c in vec if c not in keys and df[c].nunique() > 1 and not c.startswith("sigma_w_eff_")]
    return keys or ["preset"]


def thesis_table(df: pd.DataFrame, by: list[str], rows: list[tuple[str, str, float]]) -> pd.DataFrame:
    """Rows = (mean, σ, 95 % CI) of each metric, columns = groups (controllers), strings."""
    cols = [c for c, _, _ in rows if c in df.columns]
    s = stats.summary(ordered(df, by), by=by, metrics=cols, proportions=PROPORTIONS)
    out = {}
    for c, label, scale in rows:
        if c not in cols:
            continue
        out[f"{label} mean"] = [fmt(v * scale) for v in s[(c, "mean")]]
        out[f"{label} σ"] = [fmt(v * scale) for v in s[(c, "std")]]
        out[f"{label} 95% CI"] = [
            f"[{fmt(lo * scale)}, {fmt(hi * scale)}]" for lo, hi in zip(s[(c, "ci_lo")], s[(c, "ci_hi")], strict=True)
        ]
    t = pd.DataFrame(out, index=[row_label(k) for k in s.index]).T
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
    compared = [c for c, _ in COMPARE_METRICS if c in df.columns]
    parts = []
    for gk, g in df.groupby(rest, sort=False) if rest else [((), df)]:
        present = set(g["preset"])
        for a, b in PAIRS:
            if a not in present or b not in present:
                continue
            c = stats.compare(g, a, b, compared, proportions=PROPORTIONS)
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


def comparisons_text(c: pd.DataFrame) -> pd.DataFrame:
    """The comparisons table formatted for print and markdown, one row per comparison and metric:
    the two means, the change (and in % of the baseline), its 95 % interval, p, n (trials; pairs
    when paired)."""
    return pd.DataFrame(
        {
            "metric": c["metric"].to_numpy(),
            "baseline → candidate": [
                f"{fmt(a)} → {fmt(b)}" for a, b in zip(c["baseline"], c["candidate"], strict=True)
            ],
            "change": [
                f"{fmt(d)} ({fmt(pc)} %)" if np.isfinite(pc) else fmt(d)
                for d, pc in zip(c["change"], c["change_pct"], strict=True)
            ],
            "95% CI": [f"[{fmt(lo)}, {fmt(hi)}]" for lo, hi in zip(c["ci_lo"], c["ci_hi"], strict=True)],
            "p": [_p_text(p) for p in c["p_value"]],
            "p (BH)": [_p_text(p) for p in c["p_adjusted"]],
            "n": [
                str(a) if pr else f"{a} / {b}"
                for a, b, pr in zip(c["n_baseline"], c["n_candidate"], c["paired"], strict=True)
            ],
        },
        index=pd.Index(comparison_labels(c), name="comparison"),
    )


_TEX = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


def _tex(s) -> str:
    return "".join(_TEX.get(ch, ch) for ch in str(s))


def latex(df: pd.DataFrame, caption: str) -> str:
    """A table as a LaTeX ``table``/``tabular`` (booktabs rules; UTF-8 text, e.g. for LuaLaTeX or
    inputenc), special characters escaped."""
    cols = [str(df.index.name or "")] + [str(c) for c in df.columns]
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        rf"\caption{{{_tex(caption)}}}",
        r"\begin{tabular}{l" + "r" * len(df.columns) + "}",
        r"\toprule",
        " & ".join(map(_tex, cols)) + r" \\",
        r"\midrule",
    ]
    for idx, row in df.iterrows():
        cells = [idx] + [v if isinstance(v, str) else fmt(v) for v in row]
        lines.append(" & ".join(map(_tex, cells)) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines)


def _p_text(p: float) -> str:
    return ("< 0.001" if p < 1e-3 else f"{p:.3f}") if np.isfinite(p) else "–"


def markdown(df: pd.DataFrame) -> str:
    """A DataFrame as a GitHub markdown table (index as first column)."""
    head = [str(df.index.name or "")] + [str(c) for c in df.columns]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for idx, row in df.iterrows():
        lines.append("| " + " | ".join([str(idx)] + [v if isinstance(v, str) else fmt(v) for v in row]) + " |")
    return "\n".join(lines)


def empty_cells(pvs: dict[str, pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """Why a cell of a walked-trials pivot has no value: "all fell" where its fall pivot (same
    group) is 1, else "not run" (no trial of that setting in the results, e.g. a sweep stopped early)."""
    out = {}
    for name, pv in pvs.items():
        metric, _, group = name.partition("__")
        fall = pvs.get("fall" + ("__" + group if group else ""))
        if metric == "fall" or fall is None:
            continue
        fell = fall.reindex(index=pv.index, columns=pv.columns)
        out[name] = pd.DataFrame(
            np.where(fell.to_numpy(dtype=float) == 1.0, "all fell", "not run"), index=pv.index, columns=pv.columns
        )
    return out


def pivots(
    df: pd.DataFrame, keys: list[str], metrics: list[str], grid: pd.DataFrame | None = None
) -> dict[str, pd.DataFrame]:
    """Mean of each metric over a 2-D numeric grid (first two numeric swept keys), per other group.
    Every pivot spans the values of those keys in ``grid`` (default ``df``; the report passes all
    trials when ``df`` holds those that walked), so a row where no trial walked or ran stays, empty."""
    grid = df if grid is None else grid
    num = numeric_swept(grid, keys)
    if len(num) < 2:
        return {}
    x, y = num[:2]
    rows, cols = np.sort(grid[x].dropna().unique()), np.sort(grid[y].dropna().unique())
    rest = [k for k in keys if k not in (x, y)]
    out = {}
    groups = df.groupby(rest, sort=False) if rest else [((), df)]
    for gk, g in groups:
        gl = "_".join(str(v) for v in (gk if isinstance(gk, tuple) else (gk,)))
        for m in metrics:
            pv = g.pivot_table(index=x, columns=y, values=m, aggfunc="mean", dropna=False)
            pv = pv.reindex(index=pd.Index(rows, name=x), columns=pd.Index(cols, name=y))
            out[f"{m}{'__' + gl if gl else ''}"] = pv
    return out


# --------------------------------------------------------------------------------------------
# Plots


# --------------------------------------------------------------------------------------------


# drawn quantities a report bins its trials by (when they vary within a group)
DRAWN = (
    "course_top_max",
    "course_yaw_absmax",
    "course_tilt_absmax",
    "course_spacing_min",
    "payload_mass",
    "foot_friction",
    "torque_limit",
    "noise_theta",
    "noise_omega",
    "noise_pos",
    "noise_vel",
)


def drawn_columns(df: pd.DataFrame, by: list[str]) -> list[str]:
    """The drawn quantities (`DRAWN`) that differ between the trials of a group."""
    out = []
    for c in DRAWN:
        if c in df and c not in by and pd.api.types.is_numeric_dtype(df[c]):
            spread = df.groupby(by, sort=False)[c].nunique() if by else pd.Series([df[c].nunique()])
            if (spread > 1).any():
                out.append(c)
    return out


MAX_MISSING_SHOWN = 6  # settings listed on the console; report/tables.md lists all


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


def write_report(
    out: str | Path,
    by: list[str] | None = None,
    stream=None,
    trace_start: float | None = None,
    trace_span: float = 12.0,
    marks: list[tuple[str, float, str]] | None = None,
) -> Path:
    """Tables to `stream` (default stdout) and DIR/report/; plots as PNG. Returns the report folder.
    ``marks``: (setting, value, label) lines on the heatmaps (`plots.heatmaps`)."""
    stream = stream or sys.stdout
    out = Path(out)
    note = results.quarantine_note(out)
    if note:
        print(f"note: {note}", file=stream)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # said above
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
        n_set, n_trials = len(cfg["settings"]), len(cfg["settings"]) * cfg["trials"]
        head = (
            f"INCOMPLETE: {sum(k for _, k in missing)} of {n_trials} trials missing in {len(missing)} of "
            f"{n_set} settings (run `jaxsmpc sweep FILE --resume` to finish the study)"
        )
        listed = [f"{k} of {cfg['trials']} trials missing for {s}" for s, k in missing]
        md += [head + ":", "", *(f"- {x}" for x in listed), ""]
        shown = (
            listed
            if len(listed) <= MAX_MISSING_SHOWN
            else listed[:MAX_MISSING_SHOWN] + [f"... {len(listed) - MAX_MISSING_SHOWN} more in report/tables.md"]
        )
        print(head + ": " + "; ".join(shown), file=stream)
    md += [
        f"{len(df)} trials; groups by {', '.join(by)}; "
        "mean, σ (sample) and 95 % confidence interval of the mean (t-distribution; Wilson's score "
        "interval for the goal and fall rates).",
        "",
    ]
    n_groups = len(df.groupby(by))
    wide = n_groups > MAX_TABLE_COLUMNS
    if wide:
        note = (
            f"{n_groups} groups: Tables 2-6 are in the CSV files only (one column per group); "
            "see the pivot tables below."
        )
        md += [note, ""]
        print(note, file=stream)
    walk = without_falls(df)
    n_fell = int(df["outcome_name"].isin(["FALL", "NON_FINITE"]).sum())
    if n_fell:
        note = (
            f"Tables 2-6 and the comparisons' non-rate metrics count the {len(df) - n_fell} trials that did not "
            f"fall; the {n_fell} that fell are in the outcomes table and the fall rates."
        )
        md += [note, ""]
        print(note, file=stream)
    tex = []
    for name, title, rows in TABLES:
        data = df if name == "outcomes" else walk
        t = thesis_table(data, by, rows)
        if t.empty:
            continue
        results.write_csv(rep / f"{name}.csv", t)
        cols = [c for c, _, _ in rows if c in df.columns]
        results.write_csv(
            rep / f"{name}_numeric.csv", stats.summary(ordered(data, by), by=by, metrics=cols, proportions=PROPORTIONS)
        )
        tex.append(latex(t, title))
        if not wide:
            md += [f"## {title}", "", markdown(t), ""]
            print(f"\n{title}\n{t.to_string()}", file=stream)

    cmp = comparisons(walk, by)
    if not cmp.empty:
        results.write_csv(
            rep / "comparisons.csv",
            cmp.set_index([c for c in cmp if c not in stats.COMPARE_COLUMNS and c != "p_adjusted"]),
        )
        if len(cmp) <= MAX_COMPARISON_ROWS:
            t = comparisons_text(cmp)
            title = (
                "Comparisons – change from baseline to candidate controller, trials paired on their seed "
                "(95 % CI of the change; p: paired t-test, exact McNemar test for the rates; p (BH): "
                "Benjamini-Hochberg adjusted over the table)"
            )
            if not cmp["paired"].all():
                note = (
                    f"{int((~cmp['paired']).sum())} comparison rows could not pair their trials one to one "
                    "(missing or repeated seeds): they use Welch's / Fisher's unpaired tests (n shows both sides)."
                )
                md += [note, ""]
                print(note, file=stream)
            md += [f"## {title}", "", markdown(t), "", "![comparisons](comparisons.png)", ""]
            print(f"\n{title}\n{t.to_string()}", file=stream)
            plots.plot_comparisons(
                cmp, rep / "comparisons.png", {lab for k, lab in COMPARE_METRICS if k in PROPORTIONS}
            )
        else:
            print(f"\n{len(cmp)} comparison rows -> {rep}/comparisons.csv", file=stream)

    shown = [c for _, _, rows in TABLES for c, _, _ in rows if c in df.columns] + ["n_viol_total"]
    results.write_csv(
        rep / "summary.csv", stats.summary(ordered(df, by), by=by, metrics=shown, proportions=PROPORTIONS)
    )

    pvs = {
        **pivots(walk, by, ["n_viol_total", "n_viol_wx_max", "cost_mean"], grid=df),
        **pivots(df, by, ["qp_not_solved", "fall"]),
    }
    for name, pv in pvs.items():
        results.write_csv(rep / f"pivot_{name}.csv", pv)
        md += [
            f"## Pivot: mean {name.replace('__', ' — ')}",
            "",
            markdown(pv.map(fmt).rename_axis(f"{pv.index.name} \\ {pv.columns.name}")),
            "",
        ]
    if pvs:
        print(f"\n{len(pvs)} pivot tables -> {rep}/pivot_*.csv", file=stream)
        plots.heatmaps(
            {k: v for k, v in pvs.items() if k.startswith(("n_viol_total", "cost_mean", "fall"))},
            rep,
            marks,
            empty_cells(pvs),
        )
    for m in ("n_viol_total", "cost_mean"):
        if not plots.plot_against(walk, by, m, rep / f"{m}_vs_settings.png"):
            for f in (rep / f"{m}_vs_settings.png", rep / f"{m}_vs_settings.pdf"):  # no stale figure
                f.unlink(missing_ok=True)
    plots.plot_bars(
        walk,
        by,
        ["n_viol_wx_max", "n_viol_wx_min", "n_viol_wy_max", "n_viol_wy_min", "cost_mean"],
        rep / "violations_cost.png",
    )
    plots.plot_omega_trace(results.load_traces(out), df, rep / "omega_trace.png", trace_start, trace_span)
    drawn = drawn_columns(df, by)
    if drawn and "goal" in df and plots.plot_binned(df, by, drawn, rep / "binned_drawn.png"):
        parts = [plots.binned_rates(df, by, x) for x in drawn]
        for p, x in zip(parts, drawn):
            p[("drawn", "")] = x
        results.write_csv(rep / "binned_drawn.csv", pd.concat([p for p in parts if not p.empty]))
        md += [
            "## Goal rate and ω violations against the drawn quantities",
            "",
            "Trials binned by quartiles of each drawn value (course and robot): "
            "binned_drawn.csv, ![binned](binned_drawn.png)",
            "",
        ]
        print(f"\nbinned rates against {', '.join(drawn)} -> {rep}/binned_drawn.png", file=stream)
    results.write_text(rep / "tables.md", "\n".join(md) + "\n")
    results.write_text(rep / "tables.tex", "\n\n".join(tex) + "\n")
    print(f"\nreport written to {rep}/", file=stream)
    return rep
