"""Per-trial metrics (Tables 2-6) on hand-made tick logs with known answers."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmpc.evaluator import metrics
from jaxsmpc.control.logs import Outcome, TickLog


def make_log(B=2, T=5, **over):
    """A log of B trials × T ticks: zeros, all ticks valid, bounds ±0.5 / ±0.4, then overrides."""
    f = dict(
        valid=np.ones((B, T), bool),
        omega=np.zeros((B, T, 3)),
        omega_pred=np.zeros((B, T, 3)),
        omega_ref=np.zeros((B, T, 3)),
        theta=np.zeros((B, T, 3)),
        theta_ref=np.zeros((B, T, 3)),
        pos=np.zeros((B, T, 3)),
        pos_ref=np.zeros((B, T, 3)),
        vel=np.zeros((B, T, 3)),
        vel_ref=np.zeros((B, T, 3)),
        ldot=np.zeros((B, T, 3)),
        cost=np.zeros((B, T)),
        qp_status=np.zeros((B, T), np.int32),
        qp_iters=np.zeros((B, T), np.int32),
        qp_path=np.zeros((B, T), np.int32),
        omega_lo=np.tile([-0.5, -0.4], (B, 1)),
        omega_hi=np.tile([0.5, 0.4], (B, 1)),
        outcome=np.zeros(B, np.int32),
        outcome_time=np.zeros(B),
        distance=np.zeros(B),
    )
    f["omega_pred"][:, 0] = np.nan
    f.update(over)
    return TickLog(**f)


def run(log):
    return {k: np.asarray(v) for k, v in metrics.trial_metrics_jit(log).items()}


def test_violation_counts_use_measured_omega_and_trial_bounds():
    om = np.zeros((2, 6, 3))
    # trial 0: ω_x above 0.5 twice, below -0.5 once, exactly at the bound once (not a violation);
    # ω_y above 0.4 once; a violation on an invalid tick is not counted.
    om[0, :, 0] = [0.6, 0.51, -0.7, 0.5, 0.0, 0.9]
    om[0, :, 1] = [0.0, 0.41, 0.0, 0.0, -0.39, 0.0]
    # trial 1 has its own, narrower bounds.
    om[1, :, 0] = [0.3, 0.3, -0.3, 0.0, 0.0, 0.0]
    om[1, :, 1] = [-0.2, -0.2, -0.2, 0.0, 0.0, 0.0]
    valid = np.ones((2, 6), bool)
    valid[0, 5] = False
    lo = np.array([[-0.5, -0.4], [-0.25, -0.1]])
    hi = np.array([[0.5, 0.4], [0.25, 0.1]])
    m = run(make_log(B=2, T=6, omega=om, valid=valid, omega_lo=lo, omega_hi=hi))
    np.testing.assert_array_equal(m["n_viol_wx_max"], [2, 2])
    np.testing.assert_array_equal(m["n_viol_wx_min"], [1, 1])
    np.testing.assert_array_equal(m["n_viol_wy_max"], [1, 0])
    np.testing.assert_array_equal(m["n_viol_wy_min"], [0, 3])


def test_rms_of_tracking_errors_and_ldot_per_axis():
    B, T = 2, 4
    rng = np.random.default_rng(0)
    ldot = rng.normal(size=(B, T, 3))
    vel, vel_ref = rng.normal(size=(B, T, 3)), rng.normal(size=(B, T, 3))
    pos = rng.normal(size=(B, T, 3))
    om = rng.normal(size=(B, T, 3))
    valid = np.ones((B, T), bool)
    valid[1, 2:] = False
    ldot[1, 3] = np.nan  # after the end of trial 1: must not poison it
    m = run(make_log(B, T, ldot=ldot, vel=vel, vel_ref=vel_ref, pos=pos, omega=om, valid=valid))
    for b, n in ((0, T), (1, 2)):
        for i, ax in enumerate("xyz"):
            assert m[f"rms_ldot_{ax}"][b] == pytest.approx(np.sqrt(np.mean(ldot[b, :n, i] ** 2)), rel=1e-12)
            exp_v = np.sqrt(np.mean((vel[b, :n, i] - vel_ref[b, :n, i]) ** 2))
            assert m[f"rms_vel_{ax}"][b] == pytest.approx(exp_v, rel=1e-12)
            assert m[f"rms_pos_{ax}"][b] == pytest.approx(np.sqrt(np.mean(pos[b, :n, i] ** 2)), rel=1e-12)
            assert m[f"rms_omega_{ax}"][b] == pytest.approx(np.sqrt(np.mean(om[b, :n, i] ** 2)), rel=1e-12)
    # constant error 0.1 on x, 0 on y/z
    m = run(make_log(1, 3, ldot=np.tile([0.1, 0.0, -0.2], (1, 3, 1))))
    np.testing.assert_allclose([m["rms_ldot_x"][0], m["rms_ldot_y"][0], m["rms_ldot_z"][0]], [0.1, 0.0, 0.2])


def test_yaw_error_is_wrapped():
    th = np.zeros((1, 2, 3))
    th_ref = np.zeros((1, 2, 3))
    th[0, :, 2] = math.pi - 0.01
    th_ref[0, :, 2] = -math.pi + 0.01  # true error 0.02 rad, not 2π - 0.02
    m = run(make_log(1, 2, theta=th, theta_ref=th_ref))
    assert m["rms_theta_z"][0] == pytest.approx(0.02, abs=1e-12)


def test_cost_is_mean_objective_over_valid_finite_ticks():
    cost = np.array([[-2580.0, -2584.0, np.nan, 7.0], [1.0, 2.0, 3.0, 4.0]])
    valid = np.array([[True, True, True, False], [True, True, True, True]])
    m = run(make_log(2, 4, cost=cost, valid=valid))
    np.testing.assert_allclose(m["cost_mean"], [-2582.0, 2.5])
    np.testing.assert_allclose(m["cost_sum"], [-5164.0, 10.0])
    np.testing.assert_array_equal(m["n_cost_nonfinite"], [1, 0])


def test_qp_statistics_and_paths():
    S = metrics.QP_STATUS
    codes = [int(s) for s in S]
    st = np.array([[codes[0], codes[0], codes[1], codes[-1], codes[1]]], np.int32)
    it = np.array([[10, 20, 30, 40, 500]], np.int32)
    path = np.array([[0, 1, 1, 3, 2]], np.int32)
    valid = np.array([[True, True, True, True, False]])
    m = run(make_log(1, 5, qp_status=st, qp_iters=it, qp_path=path, valid=valid))
    assert m["qp_iters_mean"][0] == pytest.approx(25.0)
    assert m["qp_iters_max"][0] == 40
    names = [s.name for s in S]
    assert m[f"qp_status_{names[0]}"][0] == 2
    assert m[f"qp_status_{names[1]}"][0] == 1
    assert m[f"qp_status_{names[-1]}"][0] == 1
    assert sum(m[f"qp_status_{n}"][0] for n in names) == 4
    counts = [m[f"qp_path_{p}"][0] for p in metrics.QP_PATHS]
    assert counts[:4] == [1, 2, 0, 1]


def test_outcome_passthrough_and_empty_trial():
    valid = np.array([[True, True], [False, False]])
    m = run(
        make_log(
            2,
            2,
            valid=valid,
            outcome=np.array([Outcome.GOAL, Outcome.FALL], np.int32),
            outcome_time=np.array([12.5, 0.0]),
            distance=np.array([3.2, 0.0]),
        )
    )
    np.testing.assert_array_equal(m["outcome"], [Outcome.GOAL, Outcome.FALL])
    np.testing.assert_allclose(m["outcome_time"], [12.5, 0.0])
    np.testing.assert_allclose(m["distance"], [3.2, 0.0])
    np.testing.assert_array_equal(m["n_ticks"], [2, 0])
    assert np.isnan(m["rms_omega_x"][1]) and np.isnan(m["cost_mean"][1])
    assert m["rms_omega_x"][0] == 0.0


def test_columns_listed_match_computed():
    m = run(make_log(1, 2))
    assert sorted(m) == sorted(metrics.metric_columns())
    assert len(set(metrics.metric_columns())) == len(metrics.metric_columns())
    assert all(v.shape == (1,) for v in m.values())


def test_registry_is_the_one_home_of_a_column():
    """Every column the report shows or compares, and every figure label, comes from the registry;
    docs/walking.md's column table is the registry's (`metrics.column_table`), row for row."""
    from pathlib import Path

    from jaxsmpc.evaluator import plots, report

    shown = {c for _, _, rows in report.TABLES for c, _, _ in rows} | {c for c, _ in report.COMPARE_METRICS}
    assert shown <= set(metrics.METRICS)
    assert set(plots.METRIC_LABELS) == set(metrics.METRICS)
    for name, _, rows in report.TABLES:
        for c, label, scale in rows:
            assert (label, scale) == (metrics.METRICS[c].label, metrics.METRICS[c].scale), (name, c)
    # each group lists its own columns (or a pattern of them) in the docs
    for g in metrics.REGISTRY:
        assert g.metrics and g.doc and g.source in ("trial", "sweep", "report")
        assert (g.compute is not None) == (g.source == "trial")
    walking = (Path(__file__).resolve().parents[1] / "docs" / "walking.md").read_text()
    assert metrics.column_table() in walking, "docs/walking.md's column table differs from metrics.column_table()"


def test_a_registered_metric_is_computed_and_listed(monkeypatch):
    """A new metric is one registry entry: its group's function is computed into the batch's
    columns, listed by metric_columns and in the docs' table, without touching anything else."""
    from jaxsmpc.evaluator import columns

    reg = list(metrics.REGISTRY)
    monkeypatch.setattr(columns, "REGISTRY", reg)  # where metric_group registers
    monkeypatch.setattr(metrics, "REGISTRY", reg)  # what the columns are made from

    @metrics.metric_group(metrics.Metric("max_abs_omega_x", "max |ω_x|", "rad/s"), doc="largest |ω_x| of a trial")
    def _max_abs(log, ctx):
        return {"max_abs_omega_x": jnp.max(jnp.where(ctx.valid, jnp.abs(log.omega[:, 0]), 0.0))}

    om = np.zeros((1, 3, 3))
    om[0, :, 0] = [0.1, -0.7, 0.3]
    m = metrics.trial_metrics(make_log(1, 3, omega=om))
    np.testing.assert_allclose(m["max_abs_omega_x"], [0.7])
    assert "max_abs_omega_x" in metrics.metric_columns()
    assert "`max_abs_omega_x` | largest |ω_x| of a trial |" in metrics.column_table()


def test_vmap_is_per_trial_independent():
    """A NaN-filled trial next to a normal one leaves the normal one's metrics unchanged."""
    rng = np.random.default_rng(1)
    om = rng.normal(size=(2, 5, 3))
    alone = run(make_log(1, 5, omega=om[:1]))
    om[1] = np.nan
    both = run(make_log(2, 5, omega=om))
    for k in alone:
        np.testing.assert_array_equal(both[k][0], alone[k][0])


def test_jit_matches_eager():
    rng = np.random.default_rng(2)
    log = make_log(3, 7, omega=rng.normal(size=(3, 7, 3)), ldot=rng.normal(size=(3, 7, 3)))
    eager = metrics.trial_metrics(log)
    jitted = jax.jit(metrics.trial_metrics)(log)
    for k in eager:
        np.testing.assert_allclose(np.asarray(eager[k]), np.asarray(jitted[k]))


def test_shin_strikes_count_onsets_on_valid_ticks():
    B, T = 2, 8
    shin = np.zeros((B, T, 4), bool)
    shin[0, 1:3, 0] = True  # one strike of LF over two ticks
    shin[0, 5, 0] = True  # a second strike of LF
    shin[0, 2:4, 3] = True  # RH, overlapping LF's first
    shin[1, 6:, 1] = True  # after trial 1 ended: not counted
    valid = np.ones((B, T), bool)
    valid[1, 5:] = False
    out = run(make_log(B, T, shin_contact=shin, valid=valid))
    np.testing.assert_array_equal(out["n_shin_strikes"], [3, 0])
    np.testing.assert_array_equal(out["shin_contact_ticks"], [4, 0])
    none = run(make_log(B, T))
    np.testing.assert_array_equal(none["n_shin_strikes"], [0, 0])


def test_tracking_against_the_reference_in_use():
    # Tables 4-5 as the thesis tracks: error against the held reference at the tick's own time
    B, T = 1, 6
    pos = np.zeros((B, T, 3))
    pos[0, :, 0] = 0.006 * np.arange(T)  # walking 0.15 m/s, 40 ms ticks
    now = np.zeros((B, T, 12))
    now[0, :, 3] = 0.006 * np.array([0, 0, 0, 3, 3, 3])  # rebuilt at tick 3
    out = run(make_log(B, T, pos=pos, ref_now=now))
    err = pos[0, :, 0] - now[0, :, 3]
    np.testing.assert_allclose(out["rms_pos_now_x"], np.sqrt(np.mean(err**2)), rtol=1e-12)
    assert np.isnan(run(make_log(B, T, pos=pos))["rms_pos_now_x"]).all()


def test_violations_are_attributed_to_attitude_reference_steps():
    # 20 ticks; the roll reference steps by 0.08 rad at tick 4 and the pitch reference by 0.06 at
    # tick 12 (a 0.04 change at tick 16 is below the 0.05 threshold); ω_x,max violations at ticks
    # 5 and 9 (within 5 ticks of the step at 4: counted; 9 is not), ω_y,min at 12 (its own tick)
    T = 20
    th = np.zeros((1, T, 3))
    th[0, 4:, 0] = 0.08
    th[0, 12:, 1] = -0.06
    th[0, 16:, 1] = -0.02
    th[0, 0] = np.nan  # no reference at the first tick
    om = np.zeros((1, T, 3))
    om[0, [5, 10], 0] = 0.6
    om[0, 12, 1] = -0.5
    m = run(make_log(B=1, T=T, theta_ref=th, omega=om))
    assert m["n_ref_steps"][0] == 2 and m["ticks_after_step"][0] == 12
    assert m["n_viol_wx_max"][0] == 2 and m["n_viol_wx_max_after_step"][0] == 1
    assert m["n_viol_after_step"][0] == 2 and m["share_viol_after_step"][0] == pytest.approx(2 / 3)
    # a lower threshold makes the 0.04 change a step too; without violations the share is NaN
    low = {
        k: np.asarray(v)
        for k, v in metrics.trial_metrics_jit(make_log(B=1, T=T, theta_ref=th, omega=om), np.array([0.03])).items()
    }
    assert low["n_ref_steps"][0] == 3 and low["n_viol_after_step"][0] == 2
    assert np.isnan(run(make_log(B=1, T=T, theta_ref=th))["share_viol_after_step"][0])


def test_prediction_error_variance_autocorrelation_and_slope():
    # the measured ω follows ω_k = ω_{k-1} + 0.5 (ω_{k|k-1} − ω_{k-1}): the actual change is half the
    # predicted one (slope 0.5); the error e = −0.5 Δ_pred alternates in sign (lag-1 ≈ −1)
    T = 200
    pred_step = 0.1 * (-1.0) ** np.arange(T)
    om = np.zeros((1, T, 3))
    pred = np.full((1, T, 3), np.nan)
    for k in range(1, T):
        pred[0, k] = om[0, k - 1] + pred_step[k]
        om[0, k] = om[0, k - 1] + 0.5 * pred_step[k]
    meas = om + 0.0  # the controller's measurement; the log's ω is the true one, here 0
    m = run(make_log(B=1, T=T, omega=np.zeros((1, T, 3)), omega_meas=meas, omega_pred=pred))
    assert m["dw_slope_x"][0] == pytest.approx(0.5, abs=1e-9)
    assert m["pred_err_var_x"][0] == pytest.approx(np.var(-0.5 * pred_step[1:], ddof=1), rel=1e-9)
    assert m["pred_err_lag1_x"][0] == pytest.approx(-1.0, abs=0.02)
