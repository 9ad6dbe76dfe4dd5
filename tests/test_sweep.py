"""Sweep machinery: validation, grid expansion, chunking, resume after a kill, shards, determinism.

These tests drive `jaxsmpc.evaluator.sweep.run_study` with `fake_runner`, a small deterministic jitted test
double of the closed loop (settings -> TickLog). The sweep with the real closed loop is tested in
tests/test_sweep_smoke.py.
"""

import socket
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from jaxsmpc.evaluator import results, sweep
from jaxsmpc.presets import PRESETS
from jaxsmpc.evaluator import study as st
from jaxsmpc.control.logs import TickLog

T_FAKE = 25


@jax.jit
def _fake(seed, p, scale, sigma_w, omega_max, preset_code, speed):
    """Per-trial ω is noise of variance ∝ scale·sigma_w; bounded presets clip harder with larger p."""

    def one(seed, p, scale, sw, om, code, speed):
        k = jax.random.PRNGKey(seed)
        k1, k2 = jax.random.split(k)
        omega = jax.random.normal(k1, (T_FAKE, 3)) * jnp.sqrt(sw * scale + 1e-3) * 8.0
        omega = jnp.where(code > 0, jnp.clip(omega, -om[0] * (1.5 - p), om[0] * (1.5 - p)), omega)
        pred = omega + 0.01 * jax.random.normal(k2, (T_FAKE, 3))
        pred = pred.at[0].set(jnp.nan)
        n_valid = T_FAKE - (seed % 3)
        valid = jnp.arange(T_FAKE) < n_valid
        z = jnp.zeros((T_FAKE, 3))
        return TickLog(
            valid=valid,
            omega=omega,
            omega_pred=pred,
            omega_ref=z,
            theta=0.1 * omega,
            theta_ref=z,
            pos=z + speed,
            pos_ref=z,
            vel=0.5 * omega,
            vel_ref=z,
            ldot=10.0 * omega,
            cost=-2582.0 + omega[:, 0],
            qp_status=jnp.ones(T_FAKE, jnp.int32),
            qp_iters=jnp.arange(T_FAKE, dtype=jnp.int32) + seed,
            qp_path=(code > 0).astype(jnp.int32) * jnp.ones(T_FAKE, jnp.int32),
            omega_lo=-om,
            omega_hi=om,
            outcome=jnp.int32(1),
            outcome_time=n_valid * 0.04,
            distance=speed * n_valid * 0.04,
        )

    return jax.vmap(one)(seed, p, scale, sigma_w, omega_max, preset_code, speed)


class FakeRunner:
    """Counts its calls; can be told to die (simulated kill) at a given call."""

    def __init__(self, die_at=None):
        self.calls = 0
        self.die_at = die_at
        self.shardings = []

    def __call__(self, s):
        self.calls += 1
        if self.die_at is not None and self.calls == self.die_at:
            raise KeyboardInterrupt("simulated kill")
        self.shardings.append(getattr(s["p"], "sharding", None))
        code = np.array([list(PRESETS).index(str(x)) for x in s["preset"]], np.int32)
        return _fake(s["seed"], s["p"], s["sigma_w_scale"], s["sigma_w"], s["omega_max"], code, s["speed"])


STUDY = """
[study]
name = "t"
trials = 3
batch_size = 4

[fixed]
course = "flat"
start_phase = "spread"

[grid]
preset = ["MPC", "SMPC"]
p = [0.01, 0.05]
"""


def study_from(text, name="t"):
    import tomllib

    return st.parse_study(tomllib.loads(textwrap.dedent(text)), default_name=name, source=text)


METRIC_COLS = None


def _compare_cols(df):
    drop = {
        "batch_wall_s",
        "batch_compile_s",
        "tc_ms",
        "tc_trial_ms",
        "includes_compile",
        "chunk",
        "batch_size",
        "n_devices",
    }
    return [c for c in df.columns if c not in drop]


def quiet(_):
    pass


# ---------------------------------------------------------------------------------------------
# validation


@pytest.mark.parametrize(
    "text, needle",
    [
        ("[grdi]\npreset=['MPC']", "unknown section [grdi]"),
        ("[grid]\npresett=['MPC']", "unknown setting 'presett'"),
        ("[grid]\npreset=['MPC','XMPC']", "grid.preset[1]: 'XMPC' is not one of MPC, MPC-C, SMPC"),
        ("[grid]\np=[0.01, 1.5]", "grid.p[1]: 1.5 out of range"),
        ("[fixed]\np=0", "fixed.p: 0 out of range"),
        ("[grid]\np=0.01", "grid.p: expected a non-empty list"),
        ("[fixed]\nsigma_w=[0.01, 0.005]", "fixed.sigma_w: expected a list of 3 numbers"),
        ("[grid]\nsigma_w=[0.01, 0.005, 0.001]", "grid.sigma_w[0]: expected a list of 3 numbers"),
        ("[fixed]\nsigma_w='file:nowhere/sigma.toml'", "fixed.sigma_w: noise estimate 'nowhere/sigma.toml' not found"),
        ("[fixed]\ntruncation=4.5", "fixed.truncation: expected an integer in [1, 12]"),
        ("[fixed]\ntruncation=13", "fixed.truncation: 13 out of range"),
        ("[fixed]\ntightening='student'", "fixed.tightening: 'student' is not one of gaussian, chebyshev"),
        ("[fixed]\ninfeasible='retry'", "is not one of truncate, soften, fallback"),
        ("[fixed]\ncourse='stairs'", "fixed.course: course 'stairs': unknown; allowed: flat, pallets or a course file"),
        ("[fixed]\nstart_phase=1.0", "fixed.start_phase: 1.0 out of range"),
        ("[fixed]\nomega_max=[0.5, -0.4]", "fixed.omega_max[1]: -0.4 out of range"),
        ("[study]\ntrials=0", "study.trials: 0 out of range"),
        ("[study]\ntrails=3", "study.trails: unknown key; allowed: name"),
        ("[study]\nname='a b'", "study.name"),
        ("[fixed]\np=0.01\n[grid]\np=[0.01,0.02]", "grid.p: also set in [fixed]"),
        ("[grid]\np=[0.01,0.01]", "grid.p: duplicated values"),
        ("[fixed]\np=0.01\n[[cases]]\np=0.02", "cases[0].p: also set in [fixed]"),
        ("[grid]\np=[0.01]\n[[cases]]\np=0.02", "cases[0].p: also swept in [grid]"),
        ("[[cases]]\npreset='MPC'\n[[cases]]\npreset='MPC'", "some settings occur twice"),
    ],
)
def test_bad_files_name_the_key(text, needle):
    with pytest.raises(st.StudyError) as e:
        study_from(text)
    assert needle in str(e.value)


def test_cli_rejects_bad_file_before_compute(tmp_path, capsys):
    from jaxsmpc import cli

    f = tmp_path / "bad.toml"
    f.write_text("[grid]\np = [0.01, 2.0]\n")
    assert cli.main(["sweep", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "grid.p[1]: 2.0 out of range" in err and "bad.toml" in err
    assert not (tmp_path / "o").exists()
    assert cli.main(["sweep", str(f), "--shard", "3/3"]) == 2


def test_noise_file_reference(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    results.write_noise_estimate(tmp_path / "n" / "sigma_w.toml", {"sigma_w": [0.05, 0.004, 0.0007], "n_samples": 10})
    s = study_from("[fixed]\nsigma_w = 'file:n/sigma_w.toml'")
    assert s.settings[0]["sigma_w"] == (0.05, 0.004, 0.0007)


# ---------------------------------------------------------------------------------------------
# expansion and chunking


def test_grid_times_cases_and_trial_settings():
    s = study_from(
        """
        [study]
        trials = 4
        [fixed]
        start_phase = "spread"
        seed = 100
        [grid]
        p = [0.01, 0.02, 0.05]
        sigma_w_scale = [0.5, 2]
        [[cases]]
        preset = "SMPC"
        [[cases]]
        preset = "SMPC-L"
        R_L = 2e-4
        """
    )
    assert len(s.settings) == 2 * 3 * 2 and s.n_trials == 48
    assert set(s.swept) == {"preset", "p", "sigma_w_scale", "R_L"}
    assert s.settings[0]["sigma_w"] == (10e-3, 5e-3, 0.74e-3)  # default of eq 89
    assert [x["sigma_w_scale"] for x in s.settings[:2]] == [0.5, 2.0]
    ts = [st.trial_settings(s, 0, t) for t in range(4)]
    assert [t["seed"] for t in ts] == [100, 101, 102, 103]
    assert [t["start_phase"] for t in ts] == [0.0, 0.25, 0.5, 0.75]
    # common random numbers: trial t has the same seed under every setting
    assert st.trial_settings(s, 7, 2)["seed"] == 102


def test_chunks_group_by_course_and_are_deterministic():
    s = study_from(
        """
        [study]
        trials = 3
        batch_size = 4
        [grid]
        course = ["flat", "pallets"]
        preset = ["MPC", "SMPC"]
        """
    )
    chunks = st.plan_chunks(s)
    assert [len(c.trials) for c in chunks] == [4, 2, 4, 2]
    for c in chunks:
        assert len({s.settings[i]["course"] for i, _ in c.trials}) == 1
    assert sorted(t for c in chunks for t in c.trials) == [(i, t) for i in range(4) for t in range(3)]
    assert [c.name for c in chunks] == [c.name for c in st.plan_chunks(study_from(s.source))]
    other = study_from(s.source.replace('"SMPC"', '"SMPC-L"'))
    changed = []
    for c, o in zip(st.plan_chunks(s, 3), st.plan_chunks(other, 3), strict=True):
        has_smpc = any(s.settings[i]["preset"] == "SMPC" for i, _ in c.trials)
        assert (c.name != o.name) == has_smpc  # a chunk's name changes iff its trials do
        changed.append(has_smpc)
    assert changed == [False, True, False, True]
    b = st.settings_batch(s, chunks[1], pad_to=4)
    assert b["p"].shape == (4,) and b["sigma_w"].shape == (4, 3) and b["omega_max"].shape == (4, 2)
    assert list(b["seed"]) == [1, 2, 2, 2]  # padded with the last trial


def test_chunks_group_by_stance_mapping():
    s = study_from(
        """
        [study]
        trials = 3
        batch_size = 4
        [grid]
        preset = ["MPC", "SMPC"]
        stance_mapping = ["jt", "wbc"]
        """
    )
    chunks = st.plan_chunks(s)
    # 6 trials of each mapping: no chunk mixes them (a mixed batch would run the trunk QP for all)
    assert [(c.stance_mapping, len(c.trials)) for c in chunks] == [("jt", 4), ("jt", 2), ("wbc", 4), ("wbc", 2)]
    for c in chunks:
        assert {s.settings[i]["stance_mapping"] for i, _ in c.trials} == {c.stance_mapping}
    assert sorted(t for c in chunks for t in c.trials) == [(i, t) for i in range(4) for t in range(3)]


def test_shipped_sweep_files_validate():
    root = Path(__file__).resolve().parents[1] / "sweeps"
    for f in sorted(root.glob("*.toml")):  # every shipped study parses and validates
        st.load_study(f)
    # the thesis study's plant is the calibrated one; the deterministic study differs by it alone
    plant = {"latency": 0.0068, "push_force": 200.0, "push_duration": 0.1, "push_rate": 1.6}
    th, det = st.load_study(root / "thesis.toml"), st.load_study(root / "thesis_deterministic.toml")
    assert all({k: x[k] for k in plant} == plant for x in th.settings)
    assert [
        dict(x, **{k: 0.0 for k in ("latency", "push_force", "push_rate")}, push_duration=0.1) for x in th.settings
    ] == list(det.settings) and th.loop == det.loop
    smoke = st.load_study(root / "smoke.toml")
    thesis = st.load_study(root / "thesis.toml")
    sp = st.load_study(root / "sigma_p.toml")
    assert smoke.n_trials <= 8
    assert [x["preset"] for x in thesis.settings] == list(PRESETS) and thesis.trials == 30
    assert {x["course"] for x in thesis.settings} == {"pallets"}
    assert {x["preset"] for x in sp.settings} == {"SMPC", "SMPC-L"} and sp.trials == 10
    assert all({k: x[k] for k in plant} == plant for x in sp.settings)  # the thesis study's plant
    ps = sorted({x["p"] for x in sp.settings})
    scales = sorted({x["sigma_w_scale"] for x in sp.settings})
    assert ps[0] == 0.005 and ps[-1] == 0.2 and scales[0] == 0.25 and scales[-1] == 4.0 and 1.0 in scales
    from jaxsmpc import control as cl
    from jaxsmpc.control.trunk import TrunkParams

    assert {x["stance_mapping"] for x in sp.settings} == {"wbc"} and sp.loop.get("config") == "thesis"
    cpu = st.load_study(root / "sigma_p_cpu.toml")  # the same surface on the deterministic plant, CPU
    assert (
        [dict(x, **{k: 0.0 for k in ("latency", "push_force", "push_rate")}, push_duration=0.1) for x in sp.settings]
        == list(cpu.settings)
        and cpu.loop == sp.loop
        and cpu.trials == 10
    )
    tm = st.load_study(root / "thesis_measured.toml")
    cases = {(x["preset"], x["truncation"], x["infeasible"]) for x in tm.settings}
    assert cases == {
        (c, t, m) for c in ("SMPC", "SMPC-L") for t, m in ((4, "soften"), (1, "truncate"), (4, "truncate"))
    }
    seeds = st.load_study(root / "thesis_seeds.toml")
    assert seeds.trials == 100 and seeds.loop == thesis.loop
    for study in (thesis, seeds, tm, sp):  # the thesis's footholds (eq 26 alone), the trunk QP's defaults
        cfg = st.loop_config(study.loop, "pallets")
        assert cfg.footholds.raibert_gain == 0.0 and cfg.trunk.qp == TrunkParams().qp
        assert cfg.trunk.qp.scaling == 0 and cfg.trunk.qp.eps_abs == 1e-4 and cfg.trunk.float32_scaling == 1
        assert cfg.sim.cone == "elliptic" and cfg.sim.shin_collisions  # Coulomb friction, shins that collide
    assert st.loop_config({"preset": "tuned"}, "pallets").sim.cone == "pyramidal"  # as the earlier results ran
    for study in (thesis, sp):  # the GPU studies run the fast QP settings
        assert st.loop_config(study.loop, "pallets").mpc.qp_settings == cl.FAST_QP
    assert st.loop_config(smoke.loop, "flat").mpc.qp_settings == cl.LOOP_QP


# ---------------------------------------------------------------------------------------------
# running


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    s = study_from(STUDY)
    runner = FakeRunner()
    ran = sweep.run_study(s, out, runner=runner, progress=quiet)
    return s, out, results.load(out), ran, runner


def test_rows_columns_and_metrics(reference):
    s, out, df, ran, runner = reference
    assert len(df) == 12 and len(ran) == 3 and runner.calls == 3
    for c in (
        "study",
        "setting_id",
        "trial",
        "preset",
        "p",
        "sigma_w_x",
        "sigma_w_eff_z",
        "omega_max_y",
        "seed",
        "course",
        "n_viol_wx_max",
        "rms_ldot_x",
        "cost_mean",
        "qp_status_SOLVED",
        "outcome_name",
        "tc_ms",
        "batch_wall_s",
        "includes_compile",
    ):
        assert c in df.columns, c
    assert (df.groupby(["preset", "p"]).size() == 3).all()
    assert list(df["includes_compile"]) == [True] * 4 + [False] * 8
    assert set(df["outcome_name"]) == {"GOAL"}
    # n_ticks comes from the fake's valid mask: T - seed % 3
    np.testing.assert_array_equal(df["n_ticks"], sweep_fake_ticks(df["seed"]))
    cfg = results.load_config(out)
    assert cfg["fingerprint"] == s.fingerprint() and len(cfg["settings"]) == 4 and cfg["swept"] == ["preset", "p"]
    assert (out / "study.toml").read_text() == STUDY
    tr = results.load_traces(out)
    assert set(tr["trial"]) == {0} and set(tr["setting_id"]) == {0, 1, 2, 3}
    assert len(tr) == 4 * T_FAKE  # seed 0 -> all ticks valid


def test_traces_keep_every_fall(tmp_path):
    """Besides trial 0 of each setting, the traces keep every trial that fell (all its valid ticks,
    with the CoM position), so that a rare fall can be looked at without a replay."""

    class Falls(FakeRunner):
        def __call__(self, s):
            log = super().__call__(s)
            return log._replace(outcome=jnp.where(jnp.asarray(s["seed"]) == 1, 2, log.outcome))

    s = study_from(STUDY)
    sweep.run_study(s, tmp_path, runner=Falls(), progress=quiet)
    df, tr = results.load(tmp_path), results.load_traces(tmp_path)
    fell = df[df["outcome_name"] == "FALL"]
    assert len(fell) == 4 and set(fell["trial"]) == {1}  # seed i is trial i of each setting
    assert set(map(tuple, tr[["setting_id", "trial"]].drop_duplicates().to_numpy())) == {
        (sid, t) for sid in range(4) for t in (0, 1)
    }
    one = tr[(tr["setting_id"] == 2) & (tr["trial"] == 1)]
    assert len(one) == sweep_fake_ticks([1])[0] and {"pos_x", "pos_y", "pos_z"} <= set(tr.columns)


def sweep_fake_ticks(seeds):
    return T_FAKE - np.asarray(seeds) % 3


def test_identical_seeds_give_identical_rows(reference, tmp_path):
    s, _, df, _, _ = reference
    # other batch size: other chunks, other padding, same rows
    sweep.run_study(s, tmp_path, runner=FakeRunner(), batch_size=5, progress=quiet)
    df2 = results.load(tmp_path)
    pd.testing.assert_frame_equal(df[_compare_cols(df)], df2[_compare_cols(df2)])


def test_resume_after_kill_loses_and_duplicates_nothing(reference, tmp_path):
    s, _, df, _, _ = reference
    with pytest.raises(KeyboardInterrupt):
        sweep.run_study(s, tmp_path, runner=FakeRunner(die_at=2), progress=quiet)
    done = results.completed_chunks(tmp_path)
    assert len(done) == 1
    first = next((tmp_path / "trials").glob("part-*.parquet"))
    mtime = first.stat().st_mtime_ns
    dead = f".part-00001-x.parquet.tmp-{socket.gethostname()}-999999999"  # a writer that died mid-write
    (tmp_path / "trials" / dead).write_bytes(b"half a file")
    with pytest.raises(st.StudyError, match="pass --resume"):
        sweep.run_study(s, tmp_path, runner=FakeRunner(), progress=quiet)
    r = FakeRunner()
    ran = sweep.run_study(s, tmp_path, runner=r, resume=True, progress=quiet)
    assert r.calls == 2 and len(ran) == 2 and first.stat().st_mtime_ns == mtime
    assert not list((tmp_path / "trials").glob(".*tmp*"))
    df2 = results.load(tmp_path)
    cols = [c for c in _compare_cols(df) if c != "includes_compile"]
    pd.testing.assert_frame_equal(df[cols], df2[cols])
    # resuming a finished study runs nothing
    r = FakeRunner()
    assert sweep.run_study(s, tmp_path, runner=r, resume=True, progress=quiet) == [] and r.calls == 0


def test_other_study_into_same_folder_is_refused(reference):
    s, out, _, _, _ = reference
    other = study_from(STUDY.replace("trials = 3", "trials = 2"))
    with pytest.raises(st.StudyError, match="different study"):
        sweep.run_study(other, out, runner=FakeRunner(), resume=True, progress=quiet)


def test_shards_cover_the_study_once(reference, tmp_path):
    s, _, df, _, _ = reference
    names = []
    for i in range(3):
        names += sweep.run_study(s, tmp_path, runner=FakeRunner(), shard=(i, 3), batch_size=2, progress=quiet)
    assert len(names) == len(set(names)) == 6
    df2 = results.load(tmp_path)
    pd.testing.assert_frame_equal(df[_compare_cols(df)], df2[_compare_cols(df2)])


def test_parse_shard():
    assert sweep.parse_shard("2/8") == (2, 8)
    for bad in ("8/8", "-1/3", "a/b", "3"):
        with pytest.raises(st.StudyError, match="--shard"):
            sweep.parse_shard(bad)


def test_failure_in_one_trial_stays_in_its_row(tmp_path):
    """A NaN trial next to good ones: its row carries NaN/NON_FINITE; the others are unchanged."""
    s = study_from(STUDY)

    def runner(settings):
        log = FakeRunner()(settings)
        bad = jnp.asarray(settings["seed"]) == 1
        om = jnp.where(bad[:, None, None], jnp.nan, log.omega)
        return log._replace(omega=om, outcome=jnp.where(bad, 3, log.outcome))

    sweep.run_study(s, tmp_path / "a", runner=runner, progress=quiet)
    sweep.run_study(s, tmp_path / "b", runner=FakeRunner(), progress=quiet)
    a, b = results.load(tmp_path / "a"), results.load(tmp_path / "b")
    badrow = a["seed"] == 1
    assert set(a.loc[badrow, "outcome_name"]) == {"NON_FINITE"} and a.loc[badrow, "rms_omega_x"].isna().all()
    cols = [c for c in _compare_cols(a) if c != "includes_compile"]
    pd.testing.assert_frame_equal(a.loc[~badrow, cols], b.loc[~badrow, cols])


def test_loop_table_is_validated_against_loop_config():
    cl = pytest.importorskip("jaxsmpc.control.loop", reason="jaxsmpc.control.loop is not importable")
    cfg = st.loop_config({"duration": 2.0, "mpc": {"horizon": 12, "fallback": False}}, "flat")
    assert isinstance(cfg, cl.LoopConfig) and cfg.course == "flat" and cfg.duration == 2.0
    assert cfg.mpc.fallback is False
    for loop, needle in [
        ({"durration": 2.0}, "loop.durration: unknown option; allowed:"),
        ({"duration": -1.0}, "duration"),
        ({"course": "flat"}, "loop.course: the course is a trial setting"),
        ({"mpc": {"horizn": 3}}, "loop.mpc.horizn: unknown option"),
        ({"duration": {"x": 1}}, "loop.duration: expected a value, got a table"),
    ]:
        with pytest.raises(st.StudyError, match=None) as e:
            sweep.default_runner(loop)
        assert needle in str(e.value), (loop, str(e.value))


def test_compile_time_is_split_out_of_the_batch_wall_time(tmp_path):
    """batch_compile_s: what JAX reports compiling during the runner call (jax.monitoring)."""
    base = FakeRunner()
    fresh = [True]

    def runner(s):
        if fresh[0]:  # a program never compiled before: only the first call compiles
            fresh[0] = False
            jax.block_until_ready(jax.jit(lambda x: jnp.cumsum(jnp.sin(x) * 3.0) @ x)(jnp.ones(257)))
        return base(s)

    sweep.run_study(study_from(STUDY), tmp_path, runner=runner, progress=quiet)
    df = results.load(tmp_path).sort_values("chunk")
    per_chunk = df.groupby("chunk")[["batch_compile_s", "batch_wall_s"]].first()
    assert (per_chunk["batch_compile_s"] >= 0).all()
    assert (per_chunk["batch_compile_s"] <= per_chunk["batch_wall_s"]).all()
    first, later = per_chunk.iloc[0], per_chunk.iloc[1:]
    assert first["batch_compile_s"] > 1e-3  # the new program's trace + lowering + XLA compile
    assert (later["batch_compile_s"] < first["batch_compile_s"]).all()


def test_loop_config_names_the_loop_and_the_old_preset_key_still_reads():
    """``[loop] config = "thesis"`` picks the named loop configuration; the old key ``preset`` gives
    the same study with a deprecation message, stored under the new key; both at once are refused."""
    import warnings

    new = st.parse_study({"loop": {"config": "thesis", "duration": 1.0}}, default_name="a")
    with pytest.warns(FutureWarning, match=r"\[loop\] preset = \.\.\. is deprecated"):
        old = st.parse_study({"loop": {"preset": "thesis", "duration": 1.0}}, default_name="a")
    assert old.loop == new.loop == {"config": "thesis", "duration": 1.0}
    assert st.loop_config(new.loop, "pallets").sim.cone == "elliptic"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        with pytest.raises(st.StudyError, match="both preset and config"):
            st.parse_study({"loop": {"preset": "thesis", "config": "tuned"}}, default_name="a")
    with pytest.raises(st.StudyError, match="loop.config = 'fast'"):
        st.parse_study({"loop": {"config": "fast"}}, default_name="a")
