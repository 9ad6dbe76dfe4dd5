"""A study across many machines, played on the CPU: shard tasks of a job array started at once
into one folder (`--shard auto` from the scheduler's variables), one killed mid-chunk and resumed;
`jaxsmpc status` is right at each point and the union equals a one-process run bit for bit."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from jaxsmpc.evaluator import results, status, sweep
from jaxsmpc.evaluator.schema import StudyError

WORKER = Path(__file__).resolve().parent / "shard_worker.py"
TIMING = ["batch_wall_s", "batch_compile_s", "tc_ms", "tc_trial_ms", "includes_compile"]


def _start(out, task, sleep, resume=False):
    env = dict(
        os.environ,
        SLURM_ARRAY_TASK_ID=str(task),
        SLURM_ARRAY_TASK_MIN="0",
        SLURM_ARRAY_TASK_MAX="2",
        SLURM_ARRAY_TASK_COUNT="3",
        WORKER_SLEEP=str(sleep),
        JAX_PLATFORMS="cpu",
    )
    env.pop("JAXSMPC_SHARD", None)
    args = [sys.executable, str(WORKER), str(out)] + (["--resume"] if resume else [])
    return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _status_cli(out):
    from jaxsmpc import cli

    return cli.main(["status", str(out)])


def test_shard_auto_reads_the_job_array():
    assert sweep.parse_shard("auto", {"SLURM_ARRAY_TASK_ID": "2", "SLURM_ARRAY_TASK_COUNT": "4"}) == (2, 4)
    assert sweep.parse_shard(
        "auto", {"SLURM_ARRAY_TASK_ID": "7", "SLURM_ARRAY_TASK_MIN": "5", "SLURM_ARRAY_TASK_MAX": "9"}
    ) == (2, 5)
    assert sweep.parse_shard(
        "auto",
        {
            "SLURM_ARRAY_TASK_ID": "4",
            "SLURM_ARRAY_TASK_MIN": "0",
            "SLURM_ARRAY_TASK_MAX": "6",
            "SLURM_ARRAY_TASK_STEP": "2",
        },
    ) == (2, 4)
    assert sweep.parse_shard("auto", {"JAXSMPC_SHARD": "1/3", "SLURM_ARRAY_TASK_ID": "0"}) == (1, 3)
    for env, needle in (
        ({}, "not in a job array"),
        ({"JAXSMPC_SHARD": "3/3"}, "JAXSMPC_SHARD"),
        ({"SLURM_ARRAY_TASK_ID": "4", "SLURM_ARRAY_TASK_COUNT": "4"}, "outside 0..3"),
        (
            {
                "SLURM_ARRAY_TASK_ID": "1",
                "SLURM_ARRAY_TASK_MIN": "0",
                "SLURM_ARRAY_TASK_MAX": "3",
                "SLURM_ARRAY_TASK_COUNT": "2",
            },
            "disagrees",
        ),
        ({"SLURM_ARRAY_TASK_ID": "x", "SLURM_ARRAY_TASK_COUNT": "2"}, "SLURM_ARRAY_TASK_ID"),
    ):
        with pytest.raises(StudyError, match=needle):
            sweep.parse_shard("auto", env)


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_a_job_array_with_a_killed_task_resumes_to_the_one_process_result(tmp_path, capsys):
    one, out = tmp_path / "one", tmp_path / "array"
    ref = subprocess.run(
        [sys.executable, str(WORKER), str(one), "0/1"],
        capture_output=True,
        text=True,
        timeout=600,
        env=dict(os.environ, JAX_PLATFORMS="cpu"),
    )
    assert ref.returncode == 0, ref.stdout + ref.stderr
    # the array's three tasks at once; task 1 is killed while it computes its second chunk
    procs = {k: _start(out, k, sleep=0.3 if k != 1 else 3.0) for k in range(3)}
    for k in (0, 2):
        assert procs[k].wait(timeout=600) == 0, procs[k].stdout.read()
    deadline = time.time() + 600
    while not any(m and m.get("shard") == "1/3" for m in status.study_status(out).parts.values()):
        assert time.time() < deadline and procs[1].poll() is None, "task 1 wrote no chunk"
        time.sleep(0.2)
    time.sleep(1.0)  # inside its next chunk's 3 s
    procs[1].send_signal(signal.SIGKILL)
    procs[1].wait(timeout=60)
    mid = status.study_status(out)
    assert not mid.complete and mid.missing and not mid.torn and not mid.mixed_code
    assert {m["shard"] for m in mid.parts.values()} == {"0/3", "1/3", "2/3"}
    assert _status_cli(out) == 1 and "INCOMPLETE" in capsys.readouterr().out
    # the scheduler reruns the missing task with --resume
    again = _start(out, 1, sleep=0.0, resume=True)
    assert again.wait(timeout=600) == 0, again.stdout.read()
    end = status.study_status(out)
    assert end.complete and len(end.done) == len(end.chunks) == 9
    assert _status_cli(out) == 0 and "complete" in capsys.readouterr().out
    a, b = results.load(one), results.load(out)
    cols = [c for c in a.columns if c not in TIMING]
    pd.testing.assert_frame_equal(a[cols], b[cols])  # bit for bit
    assert not list(out.rglob(".*.tmp-*"))  # the killed task's temp file was removed on resume


def test_workers_run_the_shards_at_once_on_their_own_cores(tmp_path):
    """`jaxsmpc sweep --workers N`: N shard processes on this machine, each pinned to its share of
    the cores, their output prefixed; together they write every chunk."""
    from jaxsmpc.cli.sweep import run_workers
    from jaxsmpc.evaluator.study import plan_chunks
    from shard_worker import STUDY
    from test_sweep import study_from

    lines = []
    rcs = run_workers([[sys.executable, str(WORKER), str(tmp_path), f"{i}/2"] for i in range(2)], say=lines.append)
    assert rcs == [0, 0]
    assert len(results.completed_chunks(tmp_path)) == len(plan_chunks(study_from(STUDY, "cluster")))
    cores = {line.split("] ", 1)[0]: line.split("cores ", 1)[1] for line in lines if "] cores " in line}
    assert set(cores) == {"[0/2", "[1/2"}
    if len(os.sched_getaffinity(0)) >= 2:
        assert cores["[0/2"] != cores["[1/2"]  # disjoint shares of the cores
    assert any(line.startswith("[1/2] ") and "shard 1/2" in line for line in lines)


def test_workers_are_checked_before_anything_runs(tmp_path, capsys):
    from jaxsmpc import cli

    smoke = str(Path(__file__).resolve().parents[1] / "sweeps" / "smoke.toml")
    assert cli.main(["sweep", smoke, "--out", str(tmp_path / "a"), "--workers", "64"]) == 2
    err = capsys.readouterr().err
    assert "--workers 64" in err and "--batch-size" in err
    assert cli.main(["sweep", smoke, "--out", str(tmp_path / "b"), "--workers", "2", "--shard", "1/2"]) == 2
    assert "--workers and --shard" in capsys.readouterr().err
    assert cli.main(["sweep", smoke, "--out", str(tmp_path / "c"), "--workers", "0"]) == 2
    assert "--workers = 0" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing written


def test_workers_pass_on_their_lines_but_xla_s_slow_compile_alarm():
    from jaxsmpc.cli.sweep import _xla_alarm

    alarm = [
        "E1225 14:23:00.497425   18841 slow_operation_alarm.cc:73] ",
        "********************************",
        "[Compiling module jit_call for CPU] Very slow compile? If you want to file a bug, run with ...",
        "",
    ]
    assert all(_xla_alarm(line) for line in alarm)
    assert not _xla_alarm("  chunk part-00000-75c22a9f02f4: 90 trials in 1751.2 s (249.6 s of it compiling)")
    assert not _xla_alarm("    tick 25/1125 (2 %), 0 of 90 trials ended, 0 s")
