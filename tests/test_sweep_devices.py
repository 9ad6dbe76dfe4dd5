"""A sweep spread over 4 forced host devices gives the rows of the one-device run (issue 8, CPU part).

The 4-device run happens in a subprocess (XLA_FLAGS=--xla_force_host_platform_device_count=4 must
be set before JAX starts). It uses the jittable fake runner of test_sweep: the sharding machinery
(padding to a multiple of the device count, batch-axis NamedSharding of the settings, gathering the
metrics) is what is under test. tests/test_sweep_smoke.py does the same with the real closed loop.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import pandas as pd

from jaxsmpc.evaluator import results, sweep
from test_sweep import STUDY, FakeRunner, _compare_cols, quiet, study_from

HERE = Path(__file__).resolve().parent

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, {tests!r})
    from jaxsmpc.evaluator import sweep
    from test_sweep import STUDY, FakeRunner, quiet, study_from
    r = FakeRunner()
    s = study_from(STUDY)
    sweep.run_study(s, {out!r}, runner=r, batch_size=3, progress=quiet)
    print(json.dumps({{"devices": len(jax.local_devices()),
                      "sharded_over": [len(x.device_set) for x in r.shardings]}}))
    """
)


def run_forced(out: Path, n: int) -> dict:
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n}", JAX_PLATFORMS="cpu")
    code = SCRIPT.format(tests=str(HERE), out=str(out))
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_four_devices_equal_one(tmp_path):
    info = run_forced(tmp_path / "four", 4)
    assert info["devices"] == 4 and info["sharded_over"] == [4, 4, 4, 4]
    one = tmp_path / "one"
    sweep.run_study(
        study_from(STUDY), one, runner=FakeRunner(), batch_size=3, devices=jax.devices()[:1], progress=quiet
    )
    a, b = results.load(tmp_path / "four"), results.load(one)
    assert set(a["n_devices"]) == {4} and set(a["batch_size"]) == {4}  # 3 trials padded to 4 devices
    assert set(b["n_devices"]) == {1} and set(b["batch_size"]) == {3}
    pd.testing.assert_frame_equal(a[_compare_cols(a)], b[_compare_cols(b)])
