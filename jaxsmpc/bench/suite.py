"""`jaxsmpc bench all`: the measurements that matter, in one call, into one JSON.

One call runs, each as its own process with a time limit (so one part that runs long or fails
does not cost the others), the closed loop by batch size with its split (physics, MPC QP, plan,
legs, trunk/shin check; `jaxsmpc bench closed-loop`), the same with the trunk controller's stance
torques (eq 59) beside the Jacobian transpose (both with the thesis configuration, loop configuration
"thesis"), the QP solver alone against the plain dense ADMM baseline (`jaxsmpc bench qp`), and
the wall time of whole studies with their compile time shown apart (`jaxsmpc sweep`).
``--profile gpu`` sizes it for one GPU and about nine minutes; ``--profile cpu`` for a 2-core CPU.
The JSON (rewritten after every part, so a run cut short keeps what finished) holds the
provenance (`jaxsmpc.provenance`) and every part's own JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# part name -> (command after `python -m jaxsmpc`, time limit [s]); {json} is the part's JSON file.
# The GPU limits come from one H200 (float32, batch 16,384, a fresh machine): the thesis loop
# 135 s compile + 16 s a run, thesis.toml 213 s (115 s compiling), bare physics 47 s compile per
# candidate; the most wanted first, since the deadline cuts the last (docs/design.md, "bench all").
_LOOP = "bench closed-loop --course pallets --qp fast --json {json}"
_WBC = f"{_LOOP} --no-split --stance-mapping jt wbc --loop-config thesis --duration 0.4"
_THESIS = f"{_LOOP} --no-split --stance-mapping wbc --loop-config thesis --duration 1.0 --repeats 1"
_PHYSICS = ["bench", "physics", "--trials", "16384", "--duration", "0.2", "--drop", "0.0", "--json", "{json}"]
_QP = [
    *"bench qp --parts gpu --batches 16384 --repeat 3 --json {json} --solvers".split(),
    "MPC-tuned compact",
    "plain dense",
]
DEADLINES = {"gpu": 540.0, "cpu": 1800.0}  # one GPU: about nine minutes; a 2-core CPU: half an hour
PROFILES: dict[str, list[tuple[str, list[str], int]]] = {
    "gpu": [
        ("loop-thesis", f"{_THESIS} --batch 16384".split(), 190),
        ("sweep-thesis", "sweep sweeps/thesis.toml --out {tmp}/thesis".split(), 230),
        ("physics", [*_PHYSICS, "--only", "thesis plant", "thesis plant pairs 4 contacts 16"], 130),
        ("qp", _QP, 60),
    ],
    "cpu": [
        ("loop", f"{_LOOP} --duration 0.4 --batch 8 32".split(), 600),
        ("loop-wbc", f"{_WBC} --batch 32".split(), 600),
        ("qp", "bench qp --parts cpu --json {json}".split(), 300),
    ],
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--profile",
        choices=sorted(PROFILES),
        default=None,
        help="sizes for one GPU (about 9 minutes) or a 2-core CPU (default: by the JAX backend)",
    )
    parser.add_argument(
        "--parts",
        nargs="+",
        default=None,
        metavar="PART",
        help="run only these parts (gpu: loop-thesis, physics, qp, sweep-thesis; cpu: loop, loop-wbc, qp)",
    )
    parser.add_argument(
        "--deadline",
        type=float,
        default=None,
        help="stop starting parts, and cut the running one, after this many seconds "
        f"(default: {', '.join(f'{k} {v:.0f}' for k, v in DEADLINES.items())})",
    )
    parser.add_argument("--json", metavar="FILE", required=True, help="where to write the combined JSON")


def _sweep_summary(folder: Path) -> dict:
    """Wall and compile time of a finished sweep folder, from its rows."""
    from jaxsmpc.evaluator import results

    df = results.load(folder)
    chunks = df.drop_duplicates("chunk")
    return {
        "trials": int(len(df)),
        "chunks": int(len(chunks)),
        "run_wall_s": float(chunks["batch_wall_s"].sum()),
        "compile_s": float(chunks["batch_compile_s"].sum()),
        "goals": {str(k): int(v) for k, v in df[df["outcome_name"] == "GOAL"].groupby("preset").size().items()},
    }


def main(args: argparse.Namespace) -> int:
    from jaxsmpc import provenance

    profile = args.profile
    if profile is None:
        import jax

        profile = "cpu" if jax.default_backend() == "cpu" else "gpu"
    parts = PROFILES[profile]
    names = [p[0] for p in parts]
    if args.parts:
        unknown = set(args.parts) - set(names)
        if unknown:
            raise SystemExit(f"--parts: unknown {sorted(unknown)}; the {profile} profile has {', '.join(names)}")
        parts = [p for p in parts if p[0] in args.parts]
    if args.deadline is None:
        args.deadline = DEADLINES[profile]
    if not 10.0 <= args.deadline <= 36000.0:
        raise SystemExit(f"--deadline = {args.deadline}: must be in [10, 36000] s")
    out = {"profile": profile, "provenance": provenance.provenance(), "deadline_s": args.deadline, "parts": {}}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="jaxsmpc-bench-") as tmp:
        for name, cmd, limit in parts:
            left = args.deadline - (time.perf_counter() - t0)
            if left < 5:
                out["parts"][name] = {"skipped": "deadline reached"}
                continue
            part_json = Path(tmp) / f"{name}.json"
            argv = [a.format(json=part_json, tmp=tmp) for a in cmd]
            timeout = min(limit, left)
            print(f"== {name} (limit {timeout:.0f} s): jaxsmpc {' '.join(argv)}", file=sys.stderr, flush=True)
            t1 = time.perf_counter()
            try:
                proc = subprocess.run(
                    [sys.executable, "-m", "jaxsmpc", *argv],
                    capture_output=True,
                    text=True,
                    timeout=timeout,
                    env=dict(os.environ, PYTHONUNBUFFERED="1"),
                )
                rc, stdout, stderr, timed_out = proc.returncode, proc.stdout, proc.stderr, False
            except subprocess.TimeoutExpired as e:
                rc, timed_out = None, True
                stdout, stderr = (x.decode() if isinstance(x, bytes) else (x or "") for x in (e.stdout, e.stderr))
            entry = {
                "command": ["jaxsmpc", *argv],
                "rc": rc,
                "timed_out": timed_out,
                "wall_s": time.perf_counter() - t1,
                "stdout_tail": stdout[-4000:],
                "stderr_tail": stderr[-2000:],  # a failure's traceback
            }
            if part_json.exists():
                entry["result"] = json.loads(part_json.read_text())
            if name.startswith("sweep-") and rc == 0:
                entry["result"] = _sweep_summary(Path(tmp) / name.removeprefix("sweep-"))
            out["parts"][name] = entry
            print(stdout[-3000:], flush=True)
            if rc not in (0, None):
                print(stderr[-2000:], file=sys.stderr, flush=True)
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps(out, indent=1, default=str) + "\n")
    done = [k for k, v in out["parts"].items() if v.get("rc") == 0]
    print(
        f"bench all ({profile}): {len(done)} of {len(parts)} parts finished in {time.perf_counter() - t0:.0f} s "
        f"-> {args.json}"
    )
    return 0 if len(done) == len(parts) else 1
