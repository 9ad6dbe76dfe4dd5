"""What drives the SMPC's advantage: MPC-C → SMPC on several plants and courses, beside the thesis.

`advantage_table(conditions)` reads the study folders of each condition (a label, a results folder
and the settings that select its rows) and gives, per condition, the paired change of n ω_x,max
from MPC-C to SMPC (mean, % of MPC-C's, 95 % interval; trials paired on seed and start phase), the
share of the violations that follow an attitude-reference step (`metrics` ``share_viol_after_step``,
MPC-C and SMPC), the σ of n ω_x,max across trials, the MPC's eq 87 prediction-error variance and
the goals. The thesis's row comes from Table 2 alone (means and σ of 30 trials, unpaired):
−8 %, 95 % interval about [−23 %, +6 %]. ``python -m jaxsmpc.evaluator.drivers`` prints the table of
results/drivers/README.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats as sps

from jaxsmpc.evaluator import results, stats

# Table 2's n ω_x,max of MPC-C and SMPC: mean, σ (30 trials each)
THESIS_TABLE2 = {"MPC": (22.50, 4.75), "MPC-C": (15.60, 4.15), "SMPC": (14.30, 4.77)}
N_THESIS = 30


def thesis_row() -> dict[str, Any]:
    """MPC-C → SMPC in the thesis: the difference of Table 2's means with Welch's 95 % interval."""
    (ma, sa), (mb, sb) = THESIS_TABLE2["MPC-C"], THESIS_TABLE2["SMPC"]
    va, vb = sa**2 / N_THESIS, sb**2 / N_THESIS
    se = math.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va**2 / (N_THESIS - 1) + vb**2 / (N_THESIS - 1))
    h = sps.t.ppf(0.975, dof) * se
    d = mb - ma
    return {
        "condition": "thesis, Table 2 (Gazebo, 30 trials, unpaired)",
        "mpcc": ma,
        "smpc": mb,
        "change": d,
        "pct": 100 * d / ma,
        "pct_lo": 100 * (d - h) / ma,
        "pct_hi": 100 * (d + h) / ma,
        "sd_mpc": THESIS_TABLE2["MPC"][1],
        "sd_mpcc": sa,
        "sd_smpc": sb,
    }


def _select(df: pd.DataFrame, where: Mapping[str, Any]) -> pd.DataFrame:
    for k, v in where.items():
        col = df[k]
        df = df[np.isclose(col.astype(float), float(v))] if isinstance(v, (int, float)) else df[col == v]
    return df


def condition_row(label: str, df: pd.DataFrame) -> dict[str, Any]:
    """One condition's row from its trial rows (the presets MPC-C and SMPC, MPC where present)."""
    c = stats.compare(df, "MPC-C", "SMPC", ["n_viol_wx_max"]).iloc[0]
    base = float(c["baseline"])
    row = {
        "condition": label,
        "mpcc": base,
        "smpc": float(c["candidate"]),
        "change": float(c["change"]),
        "pct": 100 * float(c["change"]) / base,
        "pct_lo": 100 * float(c["ci_lo"]) / base,
        "pct_hi": 100 * float(c["ci_hi"]) / base,
    }
    for p, key in (("MPC", "mpc"), ("MPC-C", "mpcc"), ("SMPC", "smpc")):
        g = df[df["preset"] == p]
        row[f"sd_{key}"] = float(g["n_viol_wx_max"].std()) if len(g) > 1 else float("nan")
        row[f"share_{key}"] = float(g["share_viol_after_step"].mean()) if len(g) else float("nan")
        row[f"goals_{key}"] = f"{int((g['outcome_name'] == 'GOAL').sum())}/{len(g)}" if len(g) else ""
    mpc = df[(df["preset"] == "MPC") & (df["outcome_name"] == "GOAL")]
    w = mpc["n_ticks"] - 2
    row["sigma_w_x"] = float((mpc["pred_err_var_x"] * w).sum() / w.sum()) if len(mpc) else float("nan")
    return row


def advantage_table(conditions: Sequence[tuple[str, str | Path, Mapping[str, Any]]]) -> pd.DataFrame:
    """Rows of (label, results folder, {setting: value} selecting the condition's rows)."""
    rows = [condition_row(label, _select(results.load(folder), where)) for label, folder, where in conditions]
    return pd.DataFrame(rows + [thesis_row()])


def markdown(t: pd.DataFrame) -> str:
    def f(x, d=1):
        return "" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{d}f}"

    lines = [
        "| condition | MPC-C → SMPC, n ω_x,max | change [95 % CI] | share after a step (MPC-C / SMPC) "
        "| σ across trials (MPC / MPC-C / SMPC) | Σw_x of MPC [10⁻³] |",
        "| --- | --- | --- | --- | --- | ---: |",
    ]
    for r in t.to_dict("records"):
        share = (
            ""
            if "share_mpcc" not in r or not np.isfinite(r.get("share_mpcc", np.nan))
            else f"{r['share_mpcc']:.2f} / {r['share_smpc']:.2f}"
        )
        sds = " / ".join(f(r.get(k), 2) or "–" for k in ("sd_mpc", "sd_mpcc", "sd_smpc"))
        sw = (
            f(1e3 * r["sigma_w_x"], 1)
            if np.isfinite(r.get("sigma_w_x", np.nan))
            else ("59.25 (eq 88)" if "thesis" in r["condition"] else "")
        )
        lines.append(
            f"| {r['condition']} | {r['mpcc']:.2f} → {r['smpc']:.2f} | {r['pct']:+.0f} % "
            f"[{r['pct_lo']:+.0f}, {r['pct_hi']:+.0f}] | {share} | {sds} | {sw} |"
        )
    return "\n".join(lines)


# the conditions of results/drivers/README.md
CONDITIONS = (
    (
        "(a) deterministic plant (ground truth, no latency)",
        "results/drivers/plant_calibration",
        {"latency": 0.0, "push_force": 0.0, "noise_theta": 0.0, "noise_omega": 0.0},
    ),
    ("(b) (a) with the attitude reference low-passed (plane_tau 0.2 s; CPU)", "results/drivers/drivers_plane", {}),
    ("(c) (a) on the pallets with their tops halved", "results/drivers/drivers_courses", {"course": "pallets_half"}),
    ("(d) (a) on five level steps (sweeps/courses/level_steps.toml; CPU)", "results/drivers/drivers_steps", {}),
    (
        "latency 6.8 ms alone",
        "results/drivers/plant_calibration",
        {"latency": 0.0068, "push_force": 0.0, "noise_theta": 0.0, "noise_omega": 0.0},
    ),
    (
        "latency + pushes 240 N, 1/s",
        "results/drivers/plant_calibration",
        {"latency": 0.0068, "push_force": 240.0, "noise_theta": 0.0},
    ),
    (
        "latency + Θ error 0.02 rad",
        "results/drivers/plant_calibration",
        {"latency": 0.0068, "push_force": 0.0, "noise_theta": 0.02},
    ),
    ("latency + ω error 0.05 rad/s", "results/drivers/plant_calibration", {"latency": 0.0068, "noise_omega": 0.05}),
    ("(e) calibrated plant (latency + pushes 200 N, 1.6/s), Σw of eq 89", "results/thesis", {}),
)


def main(argv: Sequence[str] | None = None) -> int:
    present = [c for c in CONDITIONS if Path(c[1]).is_dir()]
    t = advantage_table(present)
    print(markdown(t))
    f = Path("results/drivers/drivers_f")
    if f.is_dir():
        th = results.load("results/thesis")
        for label, sw in (("(f) at the Σw measured on it", "measured"), ("(f) at eq 89 / eq 88 of it", "ratio")):
            fr = results.load(f)
            xs = sorted(fr["sigma_w_x"].unique())
            x = xs[-1] if sw == "measured" else xs[0]
            smpc = fr[np.isclose(fr["sigma_w_x"], x)]
            goals = int((smpc["outcome_name"] == "GOAL").sum())
            if goals < len(smpc) - 1:  # the counts of trials that fell early compare nothing
                t = smpc["outcome_time"]
                sw = ", ".join(f"{1e3 * smpc['sigma_w_' + a].iloc[0]:.2f}" for a in "xyz")
                print(
                    f"| {label} (Σw = [{sw}]e-3) | SMPC: {goals} of {len(smpc)} goals, falls at "
                    f"{t.min():.1f}-{t.max():.1f} s | | | | |"
                )
                continue
            both = pd.concat([th[th["preset"] == "MPC-C"], smpc], ignore_index=True)
            c = stats.compare(both, "MPC-C", "SMPC", ["n_viol_wx_max"]).iloc[0]
            b = float(c["baseline"])
            print(
                f"| {label} (Σw_x = {1e3 * x:.2f}e-3) | {b:.2f} → {float(c['candidate']):.2f} | "
                f"{100 * float(c['change']) / b:+.0f} % [{100 * float(c['ci_lo']) / b:+.0f}, "
                f"{100 * float(c['ci_hi']) / b:+.0f}] | {smpc['share_viol_after_step'].mean():.2f} (SMPC) | "
                f"{smpc['n_viol_wx_max'].std():.2f} (SMPC) | |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
