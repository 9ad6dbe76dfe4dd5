"""Bad input to the sweep ends in a clear error naming the field before any compute; the results
folder records what made it and refuses to mix rows of two codes. Fake runner: no physics."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from jaxsmpc import provenance
from jaxsmpc.evaluator import results, sweep
from jaxsmpc.evaluator import study as st
from test_sweep import STUDY, FakeRunner, quiet, study_from


@pytest.mark.parametrize(
    "text, needle",
    [
        ("[loop]\ndurration = 3", "loop.durration: unknown option"),
        ("[loop]\nduration = 'x'", "loop.duration: expected a number, got 'x'"),
        ("[loop]\nmpc = 3", "loop.mpc: expected a table"),
        ("[loop]\nleg_inertia = 'yes'", "loop.leg_inertia: expected true or false, got 'yes'"),
        ("[loop]\nduration = -1.0", "LoopConfig.duration = -1.0 is out of range"),
        ("[loop.mpc]\nhorizon = 2.5", "loop.mpc.horizon: expected an integer"),
        (
            "[loop.mpc]\nhorizon = 8\n[fixed]\ntruncation = 10",
            "fixed.truncation: 10 out of range, allowed an integer in [1, 8]",
        ),
        ("[study]\nname = '..'", "study.name: '..' must be"),
        ("[study]\nname = '../x'", "study.name"),
        ("[study]\ntrials = 2\n[fixed]\nseed = 2147483647", "use a seed <= 2147483646"),
        ("[fixed]\nseed = -1", "fixed.seed: -1 out of range"),
    ],
)
def test_bad_study_files_fail_at_parse_time(text, needle):
    # parse_study is what `jaxsmpc sweep --check` runs: the [loop] table is validated there too
    with pytest.raises(st.StudyError) as e:
        study_from(text)
    assert needle in str(e.value)


def test_out_that_is_a_file_is_an_error(tmp_path):
    f = tmp_path / "afile"
    f.write_text("")
    with pytest.raises(st.StudyError, match="is a file"):
        sweep.run_study(study_from(STUDY), f, runner=FakeRunner(), progress=quiet)


def test_config_records_provenance_and_the_full_loop_config(tmp_path):
    out = tmp_path / "o"
    sweep.run_study(study_from(STUDY + "\n[loop]\nduration = 3.0\n"), out, runner=FakeRunner(), progress=quiet)
    cfg = results.load_config(out)
    for key in ("jaxsmpc", "commit", "jax", "mujoco", "backend", "device_kind", "precision"):
        assert key in cfg["provenance"], key
    loop = cfg["loop_config"]["flat"]
    assert loop["duration"] == 3.0 and loop["mpc"]["mu"] > 0 and loop["sim"]["timestep"] > 0
    assert cfg["code"] == provenance.code_identity()
    assert loop["trunk_controller"] is False  # every trial maps stance by Jᵀ


def test_config_says_the_trunk_controller_ran_when_a_trial_asks_for_it(tmp_path):
    """stance_mapping = "wbc" compiles the trunk controller in (run_batch turns it on); the
    recorded loop configuration says so, where a reader checks the stance path."""
    out = tmp_path / "o"
    text = STUDY.replace('start_phase = "spread"', 'start_phase = "spread"\nstance_mapping = "wbc"')
    sweep.run_study(study_from(text), out, runner=FakeRunner(), progress=quiet)
    assert results.load_config(out)["loop_config"]["flat"]["trunk_controller"] is True


def test_resume_with_other_code_is_refused_unless_asked(tmp_path):
    out = tmp_path / "o"
    study = study_from(STUDY)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_study(study, out, runner=FakeRunner(die_at=2), progress=quiet)
    cfg_path = out / results.CONFIG_FILE
    cfg = json.loads(cfg_path.read_text())
    cfg["code"] = dict(cfg["code"], commit="0" * 40)  # as if another commit had computed the chunk
    cfg_path.write_text(json.dumps(cfg))
    with pytest.raises(st.StudyError, match="computed by other code"):
        sweep.run_study(study, out, runner=FakeRunner(), resume=True, progress=quiet)
    ran = sweep.run_study(study, out, runner=FakeRunner(), resume=True, progress=quiet, allow_code_change=True)
    assert ran and len(results.load(out)) == study.n_trials
    assert len(results.load_config(out)["provenance_history"]) == 2


@pytest.mark.parametrize("shard", [(3, 2), (0, 0), (-1, 2), (1.0, 2)])
def test_bad_shards_are_errors(tmp_path, shard):
    with pytest.raises(st.StudyError, match="shard"):
        sweep.run_study(study_from(STUDY), tmp_path / "o", runner=FakeRunner(), shard=shard, progress=quiet)


def _torn(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # as a full disk or a copy cut short leaves it


def test_a_torn_part_is_named_by_load_and_run_again_by_resume(tmp_path):
    out = tmp_path / "o"
    study = study_from(STUDY)
    sweep.run_study(study, out, runner=FakeRunner(), progress=quiet)
    full = results.load(out)
    part = sorted((out / results.TRIALS_DIR).glob(results.PART_GLOB))[1]
    _torn(part)
    with pytest.raises(ValueError, match=part.name):
        results.load(out)
    assert part.stem not in results.completed_chunks(out)
    said = []
    runner = FakeRunner()
    ran = sweep.run_study(study, out, runner=runner, resume=True, progress=said.append)
    assert ran == [part.stem] and runner.calls == 1
    assert any("moved to" in s and results.QUARANTINE_DIR in s for s in said)
    # the torn part lies outside the dataset folder: pandas reads the folder, load says it is there
    assert results.quarantined(out) == [out / results.QUARANTINE_DIR / results.TRIALS_DIR / part.name]
    assert len(pd.read_parquet(out / results.TRIALS_DIR)) == study.n_trials
    with pytest.warns(UserWarning, match="torn part"):
        again = results.load(out)
    cols = [
        c
        for c in full.columns
        if c not in ("batch_wall_s", "batch_compile_s", "tc_ms", "tc_trial_ms", "includes_compile")
    ]
    assert again[cols].equals(full[cols])


def test_out_under_a_regular_file_is_an_error_naming_out(tmp_path, capsys):
    from jaxsmpc import cli

    f = tmp_path / "afile"
    f.write_text("")
    study = tmp_path / "s.toml"
    study.write_text(STUDY)
    assert cli.main(["sweep", str(study), "--out", str(f / "sub")]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "is a file, not a folder" in err and "Traceback" not in err
    assert not (f.parent / "sub").exists()


def test_foot_friction_records_the_friction_the_trial_had():
    from jaxsmpc.evaluator import schema

    row = schema.defaults()
    assert row["foot_friction"] == "course"
    assert schema.setting_columns(row)["foot_friction"] == 1.0  # the feet's 1.0 on the pallets' 1.0
    slippery = schema.setting_columns(dict(row, course='{"name": "ice", "friction": 0.3, "goal_x": 5.0}'))
    assert slippery["foot_friction"] == 1.0  # MuJoCo takes the larger: the feet's
    grippy = schema.setting_columns(dict(row, course='{"name": "grip", "friction": 2.0, "goal_x": 5.0}'))
    assert grippy["foot_friction"] == 2.0
    assert schema.setting_columns(dict(row, foot_friction=0.6))["foot_friction"] == 0.6


def test_the_package_version_without_an_install_comes_from_pyproject(monkeypatch):
    import tomllib
    from pathlib import Path

    import jaxsmpc

    version = tomllib.loads((Path(jaxsmpc.__file__).parents[1] / "pyproject.toml").read_text())["project"]["version"]
    assert jaxsmpc.__version__ == version
    monkeypatch.setattr(provenance, "_version", lambda dist: None)  # as on PYTHONPATH, not installed
    assert provenance.package_version() == version and provenance.code_identity()["jaxsmpc"] == version


def test_an_empty_part_is_not_taken_for_done(tmp_path):
    out = tmp_path / "o"
    study = study_from(STUDY)
    sweep.run_study(study, out, runner=FakeRunner(), progress=quiet)
    part = sorted((out / results.TRIALS_DIR).glob(results.PART_GLOB))[0]
    part.write_bytes(b"")
    assert results.part_problem(part) is not None
    assert sweep.run_study(study, out, runner=FakeRunner(), resume=True, progress=quiet) == [part.stem]


def test_a_foreign_part_is_reported_by_name(tmp_path):
    out = tmp_path / "o"
    study = study_from(STUDY)
    sweep.run_study(study, out, runner=FakeRunner(), progress=quiet)
    stray = out / results.TRIALS_DIR / "part-00099-000000000000.parquet"
    stray.write_bytes(
        (
            out / results.TRIALS_DIR / sorted(p.name for p in (out / results.TRIALS_DIR).glob("*.parquet"))[0]
        ).read_bytes()
    )
    with pytest.raises(st.StudyError, match="part-00099"):
        sweep.run_study(study, out, runner=FakeRunner(), resume=True, progress=quiet)


def test_another_live_writers_temp_file_is_left_alone(tmp_path):
    import os
    import socket

    folder = tmp_path / results.TRIALS_DIR
    folder.mkdir()
    host = socket.gethostname()
    live = folder / f".part-00000-x.parquet.tmp-{host}-{os.getpid()}"
    other_host = folder / f".part-00001-x.parquet.tmp-otherhost-{os.getpid()}"
    dead = folder / f".part-00002-x.parquet.tmp-{host}-999999999"
    for p in (live, other_host, dead):
        p.write_bytes(b"x")
    assert results.remove_temp_files(tmp_path) == 1
    assert live.exists() and other_host.exists() and not dead.exists()


def test_report_of_an_unfinished_study_says_what_is_missing(tmp_path):
    import io

    from jaxsmpc.evaluator import report

    out = tmp_path / "o"
    study = study_from(STUDY)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_study(study, out, runner=FakeRunner(die_at=2), progress=quiet)
    buf = io.StringIO()
    report.write_report(out, stream=buf)
    text = buf.getvalue()
    assert text.startswith("INCOMPLETE: 8 of 12 trials missing in 3 of 4 settings")
    assert "2 of 3 trials missing for preset=MPC, p=0.05" in text
    md = (out / "report" / "tables.md").read_text()
    assert "INCOMPLETE" in md and md.count("trials missing for") == 3


def test_a_long_list_of_missing_settings_is_cut_on_the_console_and_whole_in_the_report(tmp_path):
    import io

    from jaxsmpc.evaluator import report

    out = tmp_path / "o"
    many = STUDY.replace("p = [0.01, 0.05]", "p = [0.01, 0.02, 0.03, 0.04, 0.05, 0.06]")
    with pytest.raises(KeyboardInterrupt):
        sweep.run_study(study_from(many), out, runner=FakeRunner(die_at=2), progress=quiet)
    buf = io.StringIO()
    report.write_report(out, stream=buf)
    head = buf.getvalue().splitlines()[0]
    assert head.startswith("INCOMPLETE: 32 of 36 trials missing in 11 of 12 settings")
    assert head.count("trials missing for") == report.MAX_MISSING_SHOWN and "5 more in report/tables.md" in head
    assert (out / "report" / "tables.md").read_text().count("trials missing for") == 11


def test_report_on_a_mixed_folder_is_a_clear_error(tmp_path, capsys):
    from jaxsmpc import cli

    out = tmp_path / "o"
    sweep.run_study(study_from(STUDY), out, runner=FakeRunner(), progress=quiet)
    part = sorted((out / results.TRIALS_DIR).glob(results.PART_GLOB))[0]
    part.with_name("part-00007-copy.parquet").write_bytes(part.read_bytes())  # rows of "another" study
    assert cli.main(["report", str(out)]) == 2
    assert "duplicated" in capsys.readouterr().err


def test_qp_solve_rejects_complex_and_scalar_input_with_clear_errors():
    import numpy as np

    from jaxsmpc import qp

    P, A = np.eye(2), np.eye(2)
    q, l, u = np.zeros(2), -np.ones(2), np.ones(2)
    with pytest.raises(TypeError, match="complex"):
        qp.solve(P.astype(complex), q, A, l, u)
    with pytest.raises(ValueError, match="q has shape"):
        qp.solve(P, np.float64(0.0), A, l, u)


def test_a_row_bounded_at_minus_infinity_on_both_sides_is_primal_infeasible():
    import jax.numpy as jnp
    import numpy as np

    from jaxsmpc import qp

    P, A = np.eye(2), np.eye(2)
    q = np.zeros(2)
    l = np.array([[-np.inf, -1.0], [-1.0, -1.0], [-1.0, np.inf]])
    u = np.array([[-np.inf, 1.0], [1.0, 1.0], [1.0, np.inf]])
    sol = qp.solve(jnp.asarray(P), jnp.asarray(q), jnp.asarray(A), jnp.asarray(l), jnp.asarray(u))
    assert [qp.Status(int(s)) for s in np.asarray(sol.status)] == [
        qp.Status.PRIMAL_INFEASIBLE,
        qp.Status.SOLVED,
        qp.Status.PRIMAL_INFEASIBLE,
    ]


def test_report_writes_numeric_tables_latex_and_pdf_figures(tmp_path):
    import io

    import pandas as pd

    from jaxsmpc.evaluator import report

    out = tmp_path / "o"
    sweep.run_study(study_from(STUDY), out, runner=FakeRunner(), progress=quiet)
    rep = report.write_report(out, stream=io.StringIO())
    num = pd.read_csv(rep / "table2_numeric.csv", header=[0, 1], index_col=[0, 1])
    assert {"mean", "std", "n", "ci_lo", "ci_hi"} <= set(num.columns.get_level_values(1))
    assert all(pd.api.types.is_numeric_dtype(num[c]) for c in num.columns)
    tex = (rep / "tables.tex").read_text()
    assert tex.count(r"\begin{tabular}") >= 5 and r"\_" in tex
    for fig in ("violations_cost", "comparisons", "omega_trace"):
        assert (rep / f"{fig}.png").stat().st_size > 1000
        assert (rep / f"{fig}.pdf").read_bytes()[:4] == b"%PDF"
    cmp = pd.read_csv(rep / "comparisons.csv")
    assert (cmp["p_adjusted"].dropna() >= cmp.loc[cmp["p_adjusted"].notna(), "p_value"] - 1e-12).all()


def test_progress_lines_say_how_far_a_batch_is(capsys):
    from types import SimpleNamespace
    from typing import NamedTuple

    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxsmpc.control.loop import Program, rollout, run_in_segments, segment_program

    class Carry(NamedTuple):  # a stand-in for the loop's state: a tick counter; both trials end at tick 6
        n: jax.Array
        done: jax.Array

    class Log(NamedTuple):  # the row's log fields that a skipped tick sets
        valid: jax.Array
        omega_pred: jax.Array

    class Row(NamedTuple):  # a stand-in for the loop's TickRow
        log: Log

    def tick(c, trial):
        n = c.n + 1
        return Carry(n, n >= 6), Row(Log(~c.done, jnp.zeros((2, 3)) + n[:, None]))

    start = Carry(jnp.zeros(2, jnp.int32), jnp.zeros(2, bool))
    prog = Program(
        None,
        None,
        None,
        None,
        tick,
        start=lambda trial, d0: start,
        segment=segment_program(tick, 10, 4),
        finish=lambda trial, final, rows: (final, rows),
    )

    class Trial(NamedTuple):
        speed: jax.Array

    trial = Trial(jnp.zeros(2))
    final, rows = run_in_segments(prog, SimpleNamespace(ticks=10, progress_every=4), trial, None)
    err = capsys.readouterr().err
    assert "tick 4/10 (40 %), 0 of 2 trials ended" in err and "tick 8/10 (80 %), 2 of 2 trials ended" in err
    assert "tick 10/10 (100 %)" in err and "s left" in err
    # the rows of one scan over all the ticks, the partial last segment included
    want_final, want = jax.jit(lambda c: rollout(tick, c, None, 10))(start)
    assert rows.log.valid.shape == (10, 2) and int(final.n[0]) == 6
    for got, exp in zip(jax.tree.leaves(rows), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(exp))
    np.testing.assert_array_equal(np.asarray(final.n), np.asarray(want_final.n))


def test_render_replays_a_sweep_row_with_its_settings(tmp_path):
    import numpy as np

    from jaxsmpc.cli.render import study_trial

    out = tmp_path / "o"
    study = study_from(STUDY + "\n[loop]\nduration = 3.0\n")
    sweep.run_study(study, out, runner=FakeRunner(), progress=quiet)
    df = results.load(out)
    row = df[(df["setting_id"] == 3) & (df["trial"] == 2)].iloc[0]
    cfg, cols = study_trial(str(out), 3, 2, None)
    assert cfg.duration == 3.0 and cfg.course == row["course"]
    assert cols["preset"][0] == row["preset"] and cols["seed"][0] == row["seed"]
    assert np.isclose(cols["p"][0], row["p"]) and np.isclose(cols["start_phase"][0], row["start_phase"])
    with pytest.raises(SystemExit, match="--trial"):
        study_trial(str(out), 3, 3, None)
