"""End to end with the real closed loop: `jaxsmpc sweep sweeps/smoke.toml` then `jaxsmpc report`.

The time of this module is dominated by the compile of the closed loop (once per process).
"""

import contextlib
import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from jaxsmpc import cli
from jaxsmpc.evaluator import metrics, results
from jaxsmpc.evaluator import study as st

try:
    import jaxsmpc.control.loop  # noqa: F401

    HAVE_LOOP = True
    WHY = ""
except ImportError as e:  # only reason to skip: the closed loop cannot be imported
    HAVE_LOOP = False
    WHY = f"jaxsmpc.control.loop is not importable: {e}"

pytestmark = pytest.mark.skipif(not HAVE_LOOP, reason=WHY)

SMOKE = Path(__file__).resolve().parents[1] / "sweeps" / "smoke.toml"


SAID = {}


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert cli.main(["sweep", str(SMOKE), "--out", str(out)]) == 0  # progress lines on: in segments
    SAID["err"] = err.getvalue()
    return out


def test_smoke_sweep_rows(smoke_run):
    study = st.load_study(SMOKE)
    df = results.load(smoke_run)
    assert len(df) == study.n_trials
    assert list(df["preset"]) == [s["preset"] for s in study.settings for _ in range(study.trials)]
    for c in metrics.metric_columns():
        assert c in df.columns
    assert (df["n_ticks"] > 0).all()
    ok = df["outcome_name"] != "NON_FINITE"
    assert ok.all(), df[["preset", "trial", "outcome_name", "outcome_time"]]
    for c in ("rms_omega_x", "rms_theta_y", "rms_vel_x", "rms_ldot_y", "cost_mean", "qp_iters_mean"):
        assert np.isfinite(df[c]).all(), c
    assert (df["tc_ms"] > 0).all()
    # the four violation counts never exceed the valid ticks
    for c in metrics.VIOLATION_COLUMNS:
        assert (df[c] <= df["n_ticks"]).all()
    status = [c for c in df.columns if c.startswith("qp_status_")]
    np.testing.assert_array_equal(df[status].sum(axis=1), df["n_ticks"])
    tr = results.load_traces(smoke_run)
    assert set(tr["setting_id"]) == set(range(len(study.settings)))


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_smoke_same_seeds_same_rows(smoke_run, tmp_path, capsys):
    """Run again with --quiet: the loop as one compiled scan instead of host-driven segments with
    progress lines between them (`control.loop.run_in_segments`); the rows are the same, bit for bit."""
    assert "tick 25/50 (50 %), 0 of 4 trials ended" in SAID["err"] and "tick 50/50 (100 %)" in SAID["err"]
    assert cli.main(["sweep", str(SMOKE), "--out", str(tmp_path), "--quiet"]) == 0
    assert "tick " not in capsys.readouterr().err
    a, b = results.load(smoke_run), results.load(tmp_path)
    drop = ["batch_wall_s", "batch_compile_s", "tc_ms", "tc_trial_ms", "includes_compile"]
    pd.testing.assert_frame_equal(a.drop(columns=drop), b.drop(columns=drop))


def test_smoke_report(smoke_run, capsys):
    assert cli.main(["report", str(smoke_run)]) == 0
    out = capsys.readouterr().out
    assert "Table 2" in out and "Table 6" in out
    assert (smoke_run / "report" / "tables.md").is_file()
    assert (smoke_run / "report" / "omega_trace.png").stat().st_size > 5000


@pytest.mark.skipif(
    not os.environ.get("JAXSMPC_SLOW_TESTS"),
    reason="compiles the closed loop a second time "
    "(4 host devices, minutes on 2 cores); set JAXSMPC_SLOW_TESTS=1 to run it",
)
def test_smoke_on_four_devices_equals_one(smoke_run, tmp_path):
    """Issue 8, CPU part: the same study sharded over 4 forced host devices gives the same trials.

    The 4-device program is compiled differently, so the ADMM's answers agree only to the solver
    tolerance, and the closed loop amplifies that over the ticks: the rows are compared on what is
    exact (trial identity, settings, the initial state and the QP data at tick 0, outcomes) and the
    tick-0 QP objective to the solver tolerance. tests/test_sweep_devices.py checks the sharding
    machinery for exact equality with a deterministic element-wise runner.
    """
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    p = subprocess.run(
        [sys.executable, "-m", "jaxsmpc.cli", "sweep", str(SMOKE), "--out", str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    a, b = results.load(tmp_path), results.load(smoke_run)
    assert set(a["n_devices"]) == {4} and set(b["n_devices"]) == {1}
    same = ["setting_id", "trial", "preset", "seed", "start_phase", "p", "sigma_w_eff_x", "n_ticks", "outcome"]
    pd.testing.assert_frame_equal(a[same], b[same])
    ta, tb = results.load_traces(tmp_path), results.load_traces(smoke_run)
    ta, tb = ta[ta["tick"] == 0].reset_index(drop=True), tb[tb["tick"] == 0].reset_index(drop=True)
    exact = [f"{q}_{ax}" for q in ("omega", "theta", "theta_ref") for ax in "xyz"]
    np.testing.assert_allclose(ta[exact].to_numpy(), tb[exact].to_numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ta["cost"], tb["cost"], rtol=1e-4)
