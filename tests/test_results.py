"""Results I/O, the noise estimator (eq 87-88) and the summary helper on hand-made data."""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from jaxsmpc.evaluator import noise, results
from jaxsmpc.evaluator import stats as jstats
from jaxsmpc.evaluator import study as st
from test_metrics import make_log


def test_prediction_error_variance_known_answer():
    """Errors ω − ω_pred laid out by hand: pooled ddof=1 variance, k=0 and invalid ticks left out."""
    B, T = 2, 6
    rng = np.random.default_rng(3)
    om = rng.normal(size=(B, T, 3))
    err = rng.normal(size=(B, T, 3)) * np.array([0.24, 0.07, 0.027])
    pred = om - err
    pred[:, 0] = np.nan  # no prediction at k = 0
    valid = np.ones((B, T), bool)
    valid[1, 4:] = False
    pred[1, 5] = 1e6  # after the end of trial 1: must be ignored
    s = noise.prediction_error_stats(make_log(B, T, omega=om, omega_pred=pred, valid=valid))
    pooled = np.concatenate([err[0, 1:], err[1, 1:4]])
    np.testing.assert_allclose(s["var"], pooled.var(axis=0, ddof=1), rtol=1e-12)
    np.testing.assert_allclose(s["mean"], pooled.mean(axis=0), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(s["n"], [8, 8, 8])
    np.testing.assert_allclose(s["var_trial"][0], err[0, 1:].var(axis=0, ddof=1), rtol=1e-12)
    np.testing.assert_allclose(s["var_trial"][1], err[1, 1:4].var(axis=0, ddof=1), rtol=1e-12)


def test_noise_estimate_roundtrip_and_large_sample(tmp_path):
    rng = np.random.default_rng(4)
    B, T = 4, 2000
    sw = np.array([59.25e-3, 5.00e-3, 0.74e-3])  # eq 88
    om = np.zeros((B, T, 3))
    pred = om - rng.normal(size=(B, T, 3)) * np.sqrt(sw)
    pred[:, 0] = np.nan
    est = noise.estimate(make_log(B, T, omega=om, omega_pred=pred))
    np.testing.assert_allclose(est["sigma_w"], sw, rtol=0.05)  # 8000 samples: ~1.6 % s.e.
    assert est["n_samples"] == B * (T - 1) and est["trials"] == B
    path = tmp_path / "noise" / "sigma_w.toml"
    results.write_noise_estimate(path, est)
    back = results.read_noise_estimate(path)
    assert back["sigma_w"] == est["sigma_w"] and back["n_samples"] == est["n_samples"]
    assert np.shape(back["sigma_w_trial"]) == (B, 3)


def test_summary_mean_std_and_t_interval():
    df = pd.DataFrame({"preset": ["A"] * 5 + ["B"] * 3, "x": [1.0, 2, 3, 4, 5, 10, 10, np.nan]})
    s = jstats.summary(df, by="preset", metrics=["x"])
    a = s.loc["A", "x"]
    assert a["mean"] == 3 and a["std"] == pytest.approx(np.std([1, 2, 3, 4, 5], ddof=1)) and a["n"] == 5
    half = stats.t.ppf(0.975, 4) * a["std"] / np.sqrt(5)
    assert a["ci_lo"] == pytest.approx(3 - half) and a["ci_hi"] == pytest.approx(3 + half)
    b = s.loc["B", "x"]
    assert b["n"] == 2 and b["mean"] == 10 and b["ci_lo"] == 10 and b["ci_hi"] == 10
    one = jstats.summary(pd.DataFrame({"preset": ["A"], "x": [1.0]}), by="preset", metrics=["x"])
    assert np.isnan(one.loc["A", ("x", "ci_lo")])  # no interval from one sample


def test_wilson_interval_known_values_and_summary_proportions():
    # 25 of 30: z = 1.96, centre (p̂ + z²/2n)/(1 + z²/n), half-width z·√(p̂q̂/n + z²/4n²)/(1 + z²/n)
    lo, hi = jstats.wilson_interval(25, 30)
    z = stats.norm.ppf(0.975)
    ph, den = 25 / 30, 1 + z**2 / 30
    half = z * np.sqrt(ph * (1 - ph) / 30 + z**2 / 3600) / den
    assert lo == pytest.approx((ph + z**2 / 60) / den - half) and hi == pytest.approx((ph + z**2 / 60) / den + half)
    assert (round(float(lo), 4), round(float(hi), 4)) == (0.6644, 0.9266)
    lo, hi = jstats.wilson_interval(30, 30)  # all reached the goal: an interval with width, inside [0, 1]
    assert hi == pytest.approx(1.0, abs=1e-12) and lo == pytest.approx(30 / (30 + z**2))
    df = pd.DataFrame(
        {"preset": ["A"] * 30 + ["B"] * 4, "goal": [1.0] * 25 + [0.0] * 5 + [1.0] * 4, "x": np.arange(34.0)}
    )
    s = jstats.summary(df, metrics=["goal", "x"], proportions=["goal"])
    assert s.loc["A", ("goal", "ci_lo")] == pytest.approx(0.6644, abs=1e-4)
    assert s.loc["B", ("goal", "ci_lo")] == pytest.approx(4 / (4 + z**2)) and s.loc[
        "B", ("goal", "ci_hi")
    ] == pytest.approx(1.0)
    half = stats.t.ppf(0.975, 29) * np.std(np.arange(30.0), ddof=1) / np.sqrt(30)  # x keeps the t interval
    assert s.loc["A", ("x", "ci_hi")] == pytest.approx(14.5 + half)
    with pytest.raises(ValueError, match="proportions.*x"):
        jstats.summary(df, metrics=["x"], proportions=["x"])


def _paired_frame(rng, n=30, shift=-2.0):
    base = rng.normal(10.0, 3.0, n)  # a trial's difficulty, shared by both controllers (same seed)
    return pd.DataFrame(
        {
            "preset": ["MPC"] * n + ["SMPC"] * n,
            "seed": np.tile(np.arange(n), 2),
            "start_phase": np.tile(np.arange(n) / n, 2),
            "v": np.concatenate([base, base + shift + rng.normal(0, 0.5, n)]),
        }
    )


def test_compare_paired_recovers_the_shift_and_pairing_matters():
    df = _paired_frame(np.random.default_rng(1))
    c = jstats.compare(df, "MPC", "SMPC", ["v"]).iloc[0]
    assert c["paired"] and c["n_baseline"] == 30 and c["n_candidate"] == 30
    d = df["v"].to_numpy()[30:] - df["v"].to_numpy()[:30]
    t = stats.ttest_rel(df["v"].to_numpy()[30:], df["v"].to_numpy()[:30])
    assert c["change"] == pytest.approx(d.mean()) and c["p_value"] == pytest.approx(t.pvalue)
    half = stats.t.ppf(0.975, 29) * d.std(ddof=1) / np.sqrt(30)
    assert c["ci_lo"] == pytest.approx(d.mean() - half) and c["ci_hi"] == pytest.approx(d.mean() + half)
    assert c["ci_lo"] < -2.0 < c["ci_hi"] and c["ci_hi"] < 0 and c["p_value"] < 1e-6
    assert c["change_pct"] == pytest.approx(100 * d.mean() / df["v"][:30].mean())
    # the same numbers without the seeds to pair on: Welch's test, far weaker (σ = 3 between trials)
    u = jstats.compare(df.drop(columns=["seed"]), "MPC", "SMPC", ["v"]).iloc[0]
    w = stats.ttest_ind(df["v"][30:], df["v"][:30], equal_var=False)
    assert not u["paired"] and u["p_value"] == pytest.approx(w.pvalue) and u["p_value"] > c["p_value"] * 1e3
    assert u["ci_hi"] - u["ci_lo"] > 3 * (c["ci_hi"] - c["ci_lo"])
    # no effect: the interval holds 0
    z = jstats.compare(_paired_frame(np.random.default_rng(2), shift=0.0), "MPC", "SMPC", ["v"]).iloc[0]
    assert z["ci_lo"] < 0 < z["ci_hi"] and z["p_value"] > 0.05
    with pytest.raises(KeyError, match="SMPC-L"):
        jstats.compare(df, "MPC", "SMPC-L", ["v"])


def test_compare_rates_exact_mcnemar_and_fisher():
    n = 30
    a = np.ones(n)
    b = np.ones(n)
    a[:8] = 0.0  # 8 trials fall with the baseline only, none with the candidate only
    b[8:9] = 0.0  # ... and one falls with the candidate only
    df = pd.DataFrame(
        {
            "preset": ["MPC"] * n + ["SMPC"] * n,
            "seed": np.tile(np.arange(n), 2),
            "start_phase": 0.0,
            "goal": np.concatenate([a, b]),
        }
    )
    c = jstats.compare(df, "MPC", "SMPC", ["goal"], proportions=["goal"]).iloc[0]
    assert c["paired"] and c["change"] == pytest.approx(7 / 30)
    assert c["p_value"] == pytest.approx(2 * sum(stats.binom.pmf(k, 9, 0.5) for k in (0, 1)))  # 0.039
    u = jstats.compare(df.drop(columns=["seed"]), "MPC", "SMPC", ["goal"], proportions=["goal"]).iloc[0]
    assert u["p_value"] == pytest.approx(stats.fisher_exact([[22, 8], [29, 1]]).pvalue)
    df.loc[df.preset == "MPC", "goal"] = np.nan  # no baseline samples: no test, not p = 1
    for d in (df, df.drop(columns=["seed"])):
        e = jstats.compare(d, "MPC", "SMPC", ["goal"], proportions=["goal"]).iloc[0]
        assert np.isnan(e["p_value"]) and np.isnan(e["change"]) and e["n_baseline"] == 0


def test_atomic_parquet_and_load_refuses_duplicates(tmp_path):
    df = pd.DataFrame({"setting_id": [0, 0], "trial": [0, 1], "v": [1.0, 2.0]})
    results.write_parquet(tmp_path / "trials" / "part-00000-a.parquet", df)
    assert not list((tmp_path / "trials").glob(".*"))
    pd.testing.assert_frame_equal(results.load(tmp_path), df)
    assert results.completed_chunks(tmp_path) == {"part-00000-a"}
    results.write_parquet(tmp_path / "trials" / "part-00001-b.parquet", df)
    with pytest.raises(ValueError, match="duplicated"):
        results.load(tmp_path)
    with pytest.raises(FileNotFoundError):
        results.load(tmp_path / "nothing")


def test_estimate_noise_cli(tmp_path, monkeypatch, capsys):
    """The CLI runs nominal-MPC trials through the runner and writes a file a sweep can use."""
    from jaxsmpc import cli
    from jaxsmpc.evaluator import sweep
    from test_sweep import FakeRunner

    seen = []

    def fake_default_runner(loop):
        seen.append(dict(loop))
        r = FakeRunner()
        return lambda s: (seen.append(sorted(set(map(str, s["preset"])))), r(s))[1]

    monkeypatch.setattr(sweep, "default_runner", fake_default_runner)
    out = tmp_path / "sigma_w.toml"
    assert (
        cli.main(
            [
                "estimate-noise",
                "--trials",
                "3",
                "--course",
                "flat",
                "--loop",
                "duration=2.0",
                "--set",
                "speed=0.2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert seen == [{"duration": 2.0}, ["MPC"]]
    est = results.read_noise_estimate(out)
    assert len(est["sigma_w"]) == 3 and all(v > 0 for v in est["sigma_w"]) and est["trials"] == 3
    assert "file:" in capsys.readouterr().out
    monkeypatch.chdir(tmp_path)
    s = st.parse_study({"fixed": {"sigma_w": "file:sigma_w.toml"}})
    assert s.settings[0]["sigma_w"] == tuple(est["sigma_w"])
    assert cli.main(["estimate-noise", "--set", "preset='SMPC'"]) == 2
    assert cli.main(["estimate-noise", "--set", "p=3"]) == 2


def test_noise_estimate_leaves_out_trials_that_fell():
    # eq 87-88 on walking trials: a trial that topples (large errors) is reported but not pooled
    rng = np.random.default_rng(5)
    B, T = 3, 400
    sw = np.array([30e-3, 3e-3, 1e-3])
    om = np.zeros((B, T, 3))
    pred = om - rng.normal(size=(B, T, 3)) * np.sqrt(sw)
    pred[2] = om[2] - rng.normal(size=(T, 3)) * 1.0  # the fall: variance 1 rad²/s²
    pred[:, 0] = np.nan
    outcome = np.array([1, 0, 2], np.int32)  # GOAL, TIMEOUT, FALL
    log = make_log(B, T, omega=om, omega_pred=pred, outcome=outcome)
    est = noise.estimate(log)
    assert est["trials"] == 3 and est["trials_pooled"] == 2
    assert est["outcome_trial"] == ["GOAL", "TIMEOUT", "FALL"]
    np.testing.assert_allclose(est["sigma_w"], sw, rtol=0.15)
    assert est["sigma_w_trial"][2][0] > 0.5  # the fallen trial's own variance is still reported
    pooled = noise.estimate(log, include_falls=True)
    assert pooled["trials_pooled"] == 3 and pooled["sigma_w"][0] > 10 * sw[0]
    with pytest.raises(ValueError, match="every trial fell"):
        noise.estimate(make_log(B, T, omega=om, omega_pred=pred, outcome=np.full(B, 2, np.int32)))


def test_wilson_interval_holds_the_estimate_at_zero_and_one():
    """At k = 0 and k = n the score interval's end is the estimate exactly, not a rounding error past
    it (at n = 3 the lower bound of 0/3 came out 5.6e-17)."""
    n = np.arange(1, 200)
    lo0, hi0 = jstats.wilson_interval(np.zeros_like(n), n)
    lo1, hi1 = jstats.wilson_interval(n, n)
    assert np.all(lo0 == 0.0) and np.all(hi0 > 0.0)
    assert np.all(hi1 == 1.0) and np.all(lo1 < 1.0)


def test_estimate_from_the_rows_of_a_study(tmp_path, capsys):
    # `jaxsmpc estimate-noise --from-results`: Σw from a study's MPC rows, no simulation
    import numpy as np

    from jaxsmpc import cli
    from jaxsmpc.evaluator import noise, sweep
    from test_sweep import STUDY, FakeRunner, quiet, study_from

    out = tmp_path / "o"
    sweep.run_study(study_from(STUDY), out, runner=FakeRunner(), progress=quiet)
    df = results.load(out)
    est = noise.estimate_from_rows(df)
    mpc = df[df["preset"] == "MPC"]
    w = mpc["n_ticks"] - 2
    assert est["trials_pooled"] == len(mpc) == 6
    assert np.allclose(est["sigma_w"], [(mpc[f"pred_err_var_{a}"] * w).sum() / w.sum() for a in "xyz"])
    f = tmp_path / "sw.toml"
    assert cli.main(["estimate-noise", "--from-results", str(out), "--where", "p=0.05", "--out", str(f)]) == 0
    got = results.read_noise_estimate(f)
    assert got["trials_pooled"] == 3 and "p=0.05" in got["source"]
    assert cli.main(["estimate-noise", "--from-results", str(out), "--where", "nope=1", "--out", str(f)]) == 2
    assert "nope" in capsys.readouterr().err
    # without --out the estimate goes beside the study it comes from, never over results/noise/
    assert cli.main(["estimate-noise", "--from-results", str(out)]) == 0
    assert results.read_noise_estimate(out / "sigma_w.toml")["trials_pooled"] == 6
