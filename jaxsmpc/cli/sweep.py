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
