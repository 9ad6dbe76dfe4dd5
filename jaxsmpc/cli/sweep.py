"""`jaxsmpc sweep FILE`: run a study file (sweeps/*.toml) into a parquet dataset."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="study file (TOML, see sweeps/README.md)")
    parser.add_argument("--out", help="output folder (default results/<study name>/)")
    parser.add_argument("--resume", action="store_true", help="skip chunks already written to the output folder")
    parser.add_argument(
        "--shard",
        default="0/1",
        help="run slice i of N of the study's chunks (0-based), e.g. 2/8; "
        "auto: from a job array (SLURM_ARRAY_TASK_ID/COUNT or MIN/MAX, or JAXSMPC_SHARD=i/N)",
    )
    parser.add_argument("--batch-size", type=int, help="trials per batch (overrides study.batch_size)")
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        help="run the chunks in this many processes on this machine, each a shard i/N pinned to its share "
        "of the CPU cores (on a CPU one process keeps about one core busy: use one per core)",
    )
    parser.add_argument("--check", action="store_true", help="validate the file, print the plan, run nothing")
    parser.add_argument("--quiet", action="store_true", help="no progress lines inside a batch (stderr)")
    parser.add_argument(
        "--allow-code-change",
        action="store_true",
        help="resume a folder whose chunks other code computed (recorded in config.json)",
    )


def out_folder(out: Path) -> Path:
    """``out``, or StudyError naming --out where it cannot be a folder the sweep writes to: a path
    under a regular file, or the nearest existing folder not writable."""
    import os

    from jaxsmpc.evaluator.schema import StudyError

    for q in (out, *out.parents):
        if q.exists():
            if not q.is_dir():
                raise StudyError(f"--out {str(out)!r}: {str(q)!r} is a file, not a folder")
            if not os.access(q, os.W_OK | os.X_OK):
                raise StudyError(f"--out {str(out)!r}: the folder {str(q)!r} is not writable")
            break
    return out


def _workers(args: argparse.Namespace, study, out: Path) -> int:
    """`--workers N`: this command once per shard i/N in N processes on this machine (`run_workers`)."""
    import math

    from jaxsmpc.evaluator.schema import StudyError
    from jaxsmpc.evaluator.study import plan_chunks

    n, chunks = args.workers, len(plan_chunks(study))
    if not 2 <= n <= 256:
        raise StudyError(f"--workers = {n}: must be in 1..256")
    if args.shard.strip() != "0/1":
        raise StudyError("--workers and --shard: give one (a worker is a shard of this machine)")
    if n > chunks:
        raise StudyError(
            f"--workers {n}: the study has {chunks} chunk(s) of {study.batch_size} trials, so some workers would "
            f"have none; use at most {chunks} workers or --batch-size {math.ceil(study.n_trials / n)}"
        )
    head = [sys.executable, "-m", "jaxsmpc", "--precision", args.precision, "--matmul-precision", args.matmul_precision]
    if args.compile_cache is not None:
        head += ["--compile-cache", args.compile_cache]
    head += ["sweep", args.file, "--out", str(out)]
    if args.batch_size is not None:
        head += ["--batch-size", str(args.batch_size)]
    head += [f"--{f.replace('_', '-')}" for f in ("resume", "quiet", "allow_code_change") if getattr(args, f)]
    t0 = time.perf_counter()
    rcs = run_workers([[*head, "--shard", f"{i}/{n}"] for i in range(n)])
    failed = [f"{i}/{n} (exit {rc})" for i, rc in enumerate(rcs) if rc != 0]
    if failed:
        print(
            f"error: {study.name}: worker(s) {', '.join(failed)} failed; the chunks done are kept (--resume)",
            file=sys.stderr,
        )
        return max(rcs)
    print(
        f"{study.name}: {n} workers finished the study's {chunks} chunk(s) in {out} in {time.perf_counter() - t0:.1f} s"
    )
    return 0


def run_workers(commands: list[list[str]], say=None) -> list[int]:
    """Run the commands at once, worker i pinned to the i-th share of this process's CPU cores
    (all of them where there are fewer cores than commands; the worker pins itself at start from
    ``JAXSMPC_CPUS``, `jaxsmpc.cli.pin_cpus`); each output line is passed on to ``say`` (default:
    stderr) prefixed by "[i/N]". Returns the exit codes; an interrupt stops them all."""
    import os
    import subprocess
    import threading

    n = len(commands)
    cores = sorted(os.sched_getaffinity(0))
    shares = [cores[i::n] for i in range(n)] if len(cores) >= n else [cores] * n
    say = say or (lambda line: print(line, file=sys.stderr, flush=True))
    procs = [
        subprocess.Popen(
            cmd,
            env={**os.environ, "JAXSMPC_CPUS": ",".join(map(str, share))},
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for cmd, share in zip(commands, shares)
    ]

    def relay(i, proc):
        for line in proc.stdout:
            if not _xla_alarm(line):
                say(f"[{i}/{n}] {line.rstrip()}")

    threads = [threading.Thread(target=relay, args=(i, p), daemon=True) for i, p in enumerate(procs)]
    for t in threads:
        t.start()
    try:
        rcs = [p.wait() for p in procs]
    except KeyboardInterrupt:
        for p in procs:
            p.terminate()
        raise
    for t in threads:
        t.join(timeout=5)
    return rcs


def _xla_alarm(line: str) -> bool:
    """A line of XLA's slow-compile alarm (a boxed "Very slow compile?" note that a worker's compile
    on its one core always sets off), or a blank line: not passed on."""
    text = line.strip()
    return not text or set(text) == {"*"} or "slow_operation_alarm" in text or "Very slow compile?" in text


def main(args: argparse.Namespace) -> int:
    from jaxsmpc.evaluator.schema import StudyError
    from jaxsmpc.evaluator.study import count_option, load_study, plan_chunks
    from jaxsmpc.evaluator.sweep import default_runner, parse_shard, run_study, study_plants, study_worlds

    try:
        study = load_study(args.file)
        shard = parse_shard(args.shard)
        if args.batch_size is not None:
            study = dataclasses.replace(study, batch_size=count_option("--batch-size", args.batch_size))
        out = Path(args.out) if args.out else Path("results") / study.name
        if args.check:
            chunks = plan_chunks(study)
            print(
                f"{study.name}: {len(study.settings)} setting(s) x {study.trials} trial(s) = {study.n_trials} trials, "
                f"{len(chunks)} chunk(s); swept: {', '.join(study.swept) or 'nothing'}"
            )
            return 0
        out_folder(out)
        if args.workers != 1:
            return _workers(args, study, out)
        runner = default_runner(
            study.loop, progress_every=0 if args.quiet else 25, world=study_worlds(study), plant=study_plants(study)
        )  # a progress line per simulated second
        t0 = time.perf_counter()
        ran = run_study(
            study, out, runner=runner, resume=args.resume, shard=shard, allow_code_change=args.allow_code_change
        )
    except StudyError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{study.name}: wrote {len(ran)} chunk(s) to {out} in {time.perf_counter() - t0:.1f} s")
    return 0
