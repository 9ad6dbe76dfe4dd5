"""Bad input to the sweep ends in a clear error naming the field before any compute; the results
folder records what made it and refuses to mix rows of two codes. Fake runner: no physics."""

from __future__ import annotations

import json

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
        ("[loop.mpc]\nhorizon = 8\n[fixed]\ntruncation = 10", "fixed.truncation: 10 out of range, allowed an integer in [1, 8]"),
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
