"""One shard task of a small fake-runner study (tests/test_cluster.py): the slice comes from the
environment as on a cluster (`--shard auto`), each chunk takes ``WORKER_SLEEP`` seconds."""

import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from jaxsmpc.evaluator import sweep  # noqa: E402
from test_sweep import FakeRunner, study_from  # noqa: E402

STUDY = """
[study]
name = "cluster"
trials = 3
batch_size = 2

[fixed]
course = "flat"
start_phase = "spread"

[grid]
preset = ["MPC", "SMPC"]
p = [0.01, 0.05, 0.1]
"""


class SlowRunner(FakeRunner):
    def __call__(self, s):
        time.sleep(float(os.environ.get("WORKER_SLEEP", "0")))
        return super().__call__(s)


if __name__ == "__main__":
    from jaxsmpc.cli import pin_cpus

    pin_cpus()  # as `jaxsmpc sweep --workers` starts its workers
    print(f"cores {sorted(os.sched_getaffinity(0))}", flush=True)
    out, resume = sys.argv[1], "--resume" in sys.argv
    shard = sweep.parse_shard(sys.argv[2] if len(sys.argv) > 2 and sys.argv[2] != "--resume" else "auto")
    sweep.run_study(
        study_from(STUDY, "cluster"),
        out,
        runner=SlowRunner(),
        shard=shard,
        resume=resume,
        progress=lambda s: print(s, flush=True),
    )
