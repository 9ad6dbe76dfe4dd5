"""`jaxsmpc report` on sweeps run with the fake runner: table values, pivots, plots, CLI."""

import io

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from jaxsmpc import cli
from jaxsmpc.evaluator import report, results, schema, sweep
from test_sweep import FakeRunner, quiet, study_from


@pytest.fixture(scope="module")
def thesis_like(tmp_path_factory):
    out = tmp_path_factory.mktemp("thesis")
    s = study_from(
        """
        [study]
        name = "th"
        trials = 4
        batch_size = 12
        [fixed]
        start_phase = "spread"
        [grid]
        preset = ["MPC", "MPC-C", "SMPC"]
        """
    )
    sweep.run_study(s, out, runner=FakeRunner(), progress=quiet)
    return out


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid")
    s = study_from(
        """
        [study]
        name = "g"
        trials = 3
        batch_size = 16
        [grid]
        preset = ["SMPC", "SMPC-L"]
        sigma_w_scale = [0.5, 1.0, 2.0]
        p = [0.01, 0.1]
        """
    )
    sweep.run_study(s, out, runner=FakeRunner(), progress=quiet)
    return out


def test_thesis_tables_values(thesis_like):
    buf = io.StringIO()
    rep = report.write_report(thesis_like, stream=buf)
    df = results.load(thesis_like)
    t2 = pd.read_csv(rep / "table2.csv", index_col=0)
    assert list(t2.columns) == ["MPC", "MPC-C", "SMPC"]  # thesis column order
    x = df.loc[df["preset"] == "SMPC", "n_viol_wx_max"].to_numpy(float)
    assert float(t2.loc["n ω_x,max mean", "SMPC"]) == pytest.approx(x.mean(), rel=1e-3)
    assert float(t2.loc["n ω_x,max σ", "SMPC"]) == pytest.approx(x.std(ddof=1), rel=1e-2)
    lo, hi = (float(v) for v in t2.loc["n ω_x,max 95% CI", "SMPC"].strip("[]").split(","))
    half = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))
    assert lo == pytest.approx(x.mean() - half, rel=1e-2, abs=1e-2) and hi == pytest.approx(x.mean() + half, rel=1e-2)
    t4 = pd.read_csv(rep / "table4.csv", index_col=0)  # ×10⁻³
    w = df.loc[df["preset"] == "MPC", "rms_omega_x"].mean() * 1e3
    assert float(t4.loc["RMS ω_x mean", "MPC"]) == pytest.approx(w, rel=1e-3)
    md = (rep / "tables.md").read_text()
    assert "Table 2" in md and "Table 6" in md and "| parameter | MPC | MPC-C | SMPC |" in md
    for png in ("violations_cost.png", "omega_trace.png"):
        assert (rep / png).stat().st_size > 5000
    assert "Table 3" in buf.getvalue()


def test_comparisons_table(thesis_like, grid):
    buf = io.StringIO()
    rep = report.write_report(thesis_like, stream=buf)
    df = report.add_derived(results.load(thesis_like))
    c = pd.read_csv(rep / "comparisons.csv")
    assert set(c["comparison"]) == {"MPC → SMPC", "MPC-C → SMPC"}  # the pairs present
    row = c[(c["comparison"] == "MPC → SMPC") & (c["metric"] == "n ω_x,max")].iloc[0]
    a = df[df.preset == "MPC"].sort_values("seed")["n_viol_wx_max"].to_numpy(float)
    b = df[df.preset == "SMPC"].sort_values("seed")["n_viol_wx_max"].to_numpy(float)
    assert bool(row["paired"]) and row["change"] == pytest.approx((b - a).mean())
    assert row["baseline"] == pytest.approx(a.mean()) and row["candidate"] == pytest.approx(b.mean())
    assert "Comparisons" in buf.getvalue() and "MPC-C → SMPC" in (rep / "tables.md").read_text()
    assert (rep / "comparisons.png").stat().st_size > 5000
    g = report.comparisons(report.add_derived(results.load(grid)), ["preset", "sigma_w_scale", "p"])
    assert len(g) == 6 * len(report.COMPARE_METRICS) and set(g["comparison"]) == {"SMPC → SMPC-L"}
    assert g["paired"].all() and (g["n_baseline"] == 3).all()  # paired within each grid point
    assert report.comparisons(df, ["sigma_w_scale"]).empty


def test_grid_pivots_and_heatmaps(grid):
    rep = report.write_report(grid, stream=io.StringIO())
    df = report.add_derived(results.load(grid))
    pv = pd.read_csv(rep / "pivot_cost_mean__SMPC-L.csv", index_col=0)
    assert pv.shape == (3, 2)
    exp = df[(df.preset == "SMPC-L") & (df.sigma_w_scale == 2.0) & (df.p == 0.1)]["cost_mean"].mean()
    assert pv.loc[2.0, "0.1"] == pytest.approx(exp)
    for f in (
        "heatmap_n_viol_total__SMPC.png",
        "heatmap_cost_mean__SMPC-L.png",
        "n_viol_total_vs_settings.png",
        "cost_mean_vs_settings.png",
    ):
        assert (rep / f).stat().st_size > 5000, f
    t2 = pd.read_csv(rep / "table2.csv", index_col=0)
    assert len(t2.columns) == 12  # one column per grid point


def test_pivots_span_every_setting_that_ran():
    """A row where no trial walked, and a cell one group did not run (a sweep stopped early), stay
    in every group's pivot, empty, so that the heatmap says "all fell" or "not run" there."""
    cells = [
        ("SMPC", 1.0, 0.01),
        ("SMPC", 1.0, 0.1),
        ("SMPC", 2.0, 0.01),
        ("SMPC", 2.0, 0.1),
        ("SMPC-L", 1.0, 0.01),
        ("SMPC-L", 1.0, 0.1),
        ("SMPC-L", 2.0, 0.01),
    ]
    df = pd.DataFrame(
        [
            {"preset": c, "sigma_w_scale": s, "p": p, "n_viol_total": 10 * s + p, "fall": float(s == 2.0 and p == 0.01)}
            for c, s, p in cells
        ]
    )
    walk = df[df.fall == 0]
    pvs = {
        **report.pivots(walk, ["preset", "sigma_w_scale", "p"], ["n_viol_total"], grid=df),
        **report.pivots(df, ["preset", "sigma_w_scale", "p"], ["fall"]),
    }
    v = pvs["n_viol_total__SMPC-L"]
    assert v.shape == (2, 2) and v.loc[1.0, 0.1] == pytest.approx(10.1) and v.loc[2.0].isna().all()
    assert pvs["n_viol_total__SMPC"].loc[2.0, 0.1] == pytest.approx(20.1)
    why = report.empty_cells(pvs)["n_viol_total__SMPC-L"]
    assert why.loc[2.0].tolist() == ["all fell", "not run"]


def test_cli_report(thesis_like, capsys):
    assert cli.main(["report", str(thesis_like), "--trace-start", "0.2", "--trace-span", "0.4"]) == 0
    assert "Table 2" in capsys.readouterr().out
    assert cli.main(["report", str(thesis_like / "nope")]) == 2


def test_group_keys_for_vector_settings():
    df = pd.DataFrame(
        {
            "preset": ["SMPC"] * 4,
            "sigma_w_x": [0.01, 0.01, 0.05, 0.05],
            "sigma_w_y": [0.005] * 4,
            "sigma_w_scale": [1.0, 2.0, 1.0, 2.0],
            "sigma_w_eff_x": [0.01, 0.02, 0.05, 0.1],
        }
    )
    assert report.group_keys(df, ["sigma_w", "sigma_w_scale"]) == ["sigma_w_scale", "sigma_w_x"]
    assert report.group_keys(df, []) == ["preset"]


def test_fallen_trials_are_reported_apart():
    df = pd.DataFrame(
        {
            "preset": ["MPC"] * 3,
            "outcome_name": ["GOAL", "FALL", "TIMEOUT"],
            "n_viol_wx_max": [2.0, 40.0, 4.0],
            "rms_pos_now_x": [0.02, 0.5, 0.02],
            "distance": [5.5, 2.0, 4.0],
            "seed": [0, 1, 2],
            "start_phase": [0.0, 0.3, 0.6],
        }
    )
    df = report.add_derived(df)
    walk = report.without_falls(df)
    assert walk["n_viol_wx_max"].mean() == pytest.approx(3.0)  # the fall's 40 is not in the mean
    assert np.isnan(walk.loc[1, "rms_pos_now_x"]) and walk.loc[1, "distance"] == 2.0  # outcomes kept
    assert walk["fall"].tolist() == [0.0, 1.0, 0.0] and walk["goal"].tolist() == [1.0, 0.0, 0.0]


def test_drawn_courses_and_payloads_are_row_columns_and_binned_in_the_report(tmp_path):
    """A study with an inline course of drawn boxes and a drawn payload: every row holds its
    trial's drawn values, the same for trial i of every controller (common random numbers), and
    the report bins goal and violation rates by them."""
    s = study_from(
        """
        [study]
        name = "w"
        trials = 12
        batch_size = 24
        [fixed]
        payload_mass = {uniform = [0.0, 10.0]}
        [fixed.course]
        name = "drawn"
        goal_after_last = 1.0
        [[fixed.course.boxes]]
        x = {uniform = [1.2, 1.4]}
        top = {uniform = [0.05, 0.18]}
        yaw = {uniform = [-15, 15]}
        [grid]
        preset = ["MPC", "SMPC"]
        """
    )
    sweep.run_study(s, tmp_path, runner=FakeRunner(), progress=quiet)
    df = results.load(tmp_path)
    assert (df["course"] == "drawn").all() and len(df) == 24
    assert df["course_box0_top"].between(0.05, 0.18).all() and df["course_box0_yaw"].abs().max() <= 15
    assert df["payload_mass"].between(0.0, 10.0).all() and df["payload_mass"].nunique() == 12
    by_trial = df.groupby("trial")[["course_box0_top", "payload_mass", "course_goal_x"]].nunique()
    assert (by_trial == 1).all().all()  # trial i of MPC and of SMPC: the same world
    np.testing.assert_allclose(df["course_goal_x"], df["course_box0_x"] + 1.0)
    rep = report.write_report(tmp_path, stream=io.StringIO())
    assert (rep / "binned_drawn.png").is_file()
    b = pd.read_csv(rep / "binned_drawn.csv")
    assert set(b["drawn"]) >= {"course_top_max", "payload_mass"}
    # the binned plot's axes name each drawn quantity with its unit
    assert schema.label("course_top_max") == "highest pallet top [m]"
    assert schema.label("course_yaw_absmax").endswith("[°]") and schema.label("payload_mass") == "payload_mass [kg]"


def test_error_bars_are_never_negative():
    """An interval bound a rounding error past its mean (Wilson's at a rate of 0) draws no bar
    instead of failing the plot; undefined bounds draw none either."""
    from jaxsmpc.evaluator import plots

    err = plots._err([0.0, 0.5, 2.0], [1e-17, 0.4, np.nan], [0.3, 0.6, np.nan])
    np.testing.assert_allclose(err, [[0.0, 0.1, 0.0], [0.3, 0.1, 0.0]])


def test_heatmap_marks():
    """--mark parses SETTING=VALUE:LABEL and says the expected form otherwise; a mark between two
    cells of an axis sits between them, in proportion."""
    from jaxsmpc.cli.report import parse_mark
    from jaxsmpc.evaluator import plots

    assert parse_mark("sigma_w_scale=2.98:measured (ω_x)") == ("sigma_w_scale", 2.98, "measured (ω_x)")
    for bad in ("sigma_w_scale=1", "sigma_w_scale:eq 89", "=1:x", "p=nan:x", "p=one:x"):
        with pytest.raises(ValueError, match="expected SETTING=VALUE:LABEL"):
            parse_mark(bad)
    assert plots._axis_position([0.5, 1.0, 2.0, 4.0], 3.0) == pytest.approx(2.5)
    assert plots._axis_position([0.5, 1.0, 2.0, 4.0], 1.0) == pytest.approx(1.0)


def test_heatmap_cells_without_a_value_say_why(tmp_path):
    """A walked-trials mean is empty where every trial fell ("all fell") or none ran ("not run");
    the heatmap draws them (grey, that text) and frames a mark that is a cell of its axis."""
    from jaxsmpc.evaluator import plots

    idx = pd.Index([0.5, 1.0], name="sigma_w_scale")
    cols = pd.Index([0.01, 0.1], name="p")
    viol = pd.DataFrame([[np.nan, 3.0], [np.nan, 2.0]], index=idx, columns=cols)
    fall = pd.DataFrame([[1.0, 0.0], [np.nan, 0.0]], index=idx, columns=cols)
    why = report.empty_cells({"n_viol_total__SMPC": viol, "fall__SMPC": fall})
    assert set(why) == {"n_viol_total__SMPC"}
    assert why["n_viol_total__SMPC"].to_numpy().tolist() == [["all fell", "not run"], ["not run", "not run"]]
    (p,) = plots.heatmaps({"n_viol_total__SMPC": viol}, tmp_path, [("sigma_w_scale", 1.0, "eq 89")], why)
    assert p.stat().st_size > 5000 and p.with_suffix(".pdf").exists()
    figs, real_save = [], plots.save
    plots.save = lambda fig, path: figs.append(fig)
    try:  # the marks are named in a legend (a framed row, a dashed line between rows), not over the cells
        plots.heatmaps(
            {"n_viol_total__SMPC": viol},
            tmp_path,
            [("sigma_w_scale", 1.0, "eq 89"), ("sigma_w_scale", 0.75, "between")],
            why,
        )
    finally:
        plots.save = real_save
    ax = figs[0].axes[0]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["eq 89 (s = 1)", "between (s = 0.75)"]
    assert "all fell" in [t.get_text() for t in ax.texts] and "3.00" in [t.get_text() for t in ax.texts]
    plots._plt().close(figs[0])
    assert schema.label("sigma_w_scale").startswith("Σw scale") and "eq 79" in schema.label("p")


def test_swept_values_are_labelled_short_and_exact_on_ticks_and_legends(tmp_path):
    """Ticks and legend entries show a setting's value as short as it is exact (1.5, 4, not 4.00;
    p in percent as the axis label says), the legend names the setting in words, and one legend
    serves a row of panels."""
    from jaxsmpc.evaluator import plots

    assert [plots._tick(v) for v in (0.005, 0.1, 1.0, 1.5, 4.0, 2.98)] == ["0.005", "0.1", "1", "1.5", "4", "2.98"]
    assert [plots._tick(v, "p") for v in (0.005, 0.01, 0.15)] == ["0.5", "1", "15"]
    assert plots._tick("pallets") == "pallets"
    rng = np.random.default_rng(0)
    df = pd.DataFrame(
        [
            {"preset": pr, "sigma_w_scale": s, "p": p, "n_viol_total": float(rng.integers(5, 30))}
            for pr in ("SMPC", "SMPC-L")
            for s in (0.5, 1.0)
            for p in (0.01, 0.1)
            for _ in range(3)
        ]
    )
    plt = plots._plt()
    figs = []
    real_save = plots.save
    plots.save = lambda fig, path: figs.append(fig)
    try:
        assert plots.plot_against(df, ["preset", "sigma_w_scale", "p"], "n_viol_total", tmp_path / "x.png")
    finally:
        plots.save = real_save
    axes = np.array(figs[0].axes).reshape(2, 2)
    legends = [[ax.get_legend() for ax in row] for row in axes]
    assert [[lg is not None for lg in row] for row in legends] == [[False, True], [False, True]]
    assert [t.get_text() for t in legends[1][1].get_texts()] == ["s = 0.5", "s = 1"]
    assert legends[0][1].get_title().get_text() == schema.label("p")
    assert [t.get_text() for t in axes[1, 0].get_xticklabels()] == ["1", "10"]  # p in percent
    assert "[%]" in axes[1, 0].get_xlabel()
    assert [t.get_text() for t in legends[0][1].get_texts()] == ["p = 1 %", "p = 10 %"]
    plt.close(figs[0])


def test_a_setting_with_one_value_per_line_is_not_drawn_and_its_old_figure_goes(tmp_path, thesis_like):
    """A numeric setting that takes one value in each line (e.g. truncation 1 for one preset, 4 for
    another) makes no line plot; a report rerun removes such a figure left by an earlier run."""
    from jaxsmpc.evaluator import plots

    df = pd.DataFrame(
        [
            {"preset": pr, "truncation": t, "n_viol_total": float(v)}
            for pr, t in (("SMPC", 1), ("SMPC-L", 4))
            for v in (3, 4, 5)
        ]
    )
    assert not plots.plot_against(df, ["preset", "truncation"], "n_viol_total", tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()
    df2 = pd.concat([df, df.assign(truncation=2)])  # now each preset has two points
    assert plots.plot_against(df2, ["preset", "truncation"], "n_viol_total", tmp_path / "x.png")
    stale = thesis_like / "report" / "n_viol_total_vs_settings.png"
    stale.parent.mkdir(exist_ok=True)
    stale.write_bytes(b"old")
    report.write_report(thesis_like, stream=io.StringIO())  # presets only: nothing numeric is swept
    assert not stale.exists() and not stale.with_suffix(".pdf").exists()
