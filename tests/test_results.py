"""Results I/O, the noise estimator (eq 87-88) and the summary helper on hand-made data."""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from jaxsmpc import noise, results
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
    s = results.summary(df, by="preset", metrics=["x"])
    a = s.loc["A", "x"]
    assert a["mean"] == 3 and a["std"] == pytest.approx(np.std([1, 2, 3, 4, 5], ddof=1)) and a["n"] == 5
    half = stats.t.ppf(0.975, 4) * a["std"] / np.sqrt(5)
    assert a["ci_lo"] == pytest.approx(3 - half) and a["ci_hi"] == pytest.approx(3 + half)
    b = s.loc["B", "x"]
    assert b["n"] == 2 and b["mean"] == 10 and b["ci_lo"] == 10 and b["ci_hi"] == 10
    one = results.summary(pd.DataFrame({"preset": ["A"], "x": [1.0]}), by="preset", metrics=["x"])
    assert np.isnan(one.loc["A", ("x", "ci_lo")])  # no interval from one sample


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
    from jaxsmpc import cli, sweep
    from test_sweep import FakeRunner

    seen = []

    def fake_default_runner(loop):
        seen.append(dict(loop))
        r = FakeRunner()
        return lambda s: (seen.append(sorted(set(map(str, s["preset"])))), r(s))[1]

    monkeypatch.setattr(sweep, "default_runner", fake_default_runner)
    out = tmp_path / "sigma_w.toml"
    assert cli.main(["estimate-noise", "--trials", "3", "--course", "flat", "--loop", "duration=2.0",
                     "--set", "speed=0.2", "--out", str(out)]) == 0
    assert seen == [{"duration": 2.0}, ["MPC"]]
    est = results.read_noise_estimate(out)
    assert len(est["sigma_w"]) == 3 and all(v > 0 for v in est["sigma_w"]) and est["trials"] == 3
    assert "file:" in capsys.readouterr().out
    monkeypatch.chdir(tmp_path)
    s = sweep.parse_study({"fixed": {"sigma_w": "file:sigma_w.toml"}})
    assert s.settings[0]["sigma_w"] == tuple(est["sigma_w"])
    assert cli.main(["estimate-noise", "--set", "preset='SMPC'"]) == 2
    assert cli.main(["estimate-noise", "--set", "p=3"]) == 2
