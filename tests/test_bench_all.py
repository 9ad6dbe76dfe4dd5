"""`jaxsmpc bench all` runs its parts as time-limited processes and writes one JSON with the
provenance and every part's outcome (tiny parts here: the real ones are for a GPU)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from jaxsmpc.bench import suite

ROOT = Path(__file__).resolve().parents[1]


def test_bench_all_records_every_part_and_the_provenance(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    monkeypatch.setitem(
        suite.PROFILES,
        "cpu",
        [
            ("check", ["sweep", "sweeps/smoke.toml", "--check"], 120),  # finishes
            ("broken", ["sweep", "sweeps/no-such-study.toml"], 120),  # fails: recorded, the rest still runs
            ("slow", ["bench", "qp", "--parts", "cpu", "--latency-qps", "500", "--json", "{json}"], 3),  # cut at 3 s
        ],
    )
    out = tmp_path / "all.json"
    rc = suite.main(argparse.Namespace(profile="cpu", parts=None, deadline=60.0, json=str(out)))
    doc = json.loads(out.read_text())
    assert rc == 1  # not every part finished
    assert doc["provenance"]["jax"] and "backend" in doc["provenance"]
    parts = doc["parts"]
    assert parts["check"]["rc"] == 0 and "smoke: 2 setting(s)" in parts["check"]["stdout_tail"]
    assert parts["broken"]["rc"] == 2
    assert parts["slow"]["timed_out"] and parts["slow"]["wall_s"] < 30
