"""`jaxsmpc bench compile` measures each part of the tick on its own (here the cheapest two)."""

import json

import pytest

from jaxsmpc import cli


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_bench_compile_reports_each_part(tmp_path, capsys):
    out = tmp_path / "c.json"
    assert (
        cli.main(
            [
                "bench",
                "compile",
                "--loop-config",
                "default",
                "--course",
                "flat",
                "--batch",
                "1",
                "--stance-mapping",
                "jt",
                "--parts",
                "legs",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    doc = json.loads(out.read_text())
    legs = doc["parts"]["legs"]
    assert set(doc["parts"]) == {"legs"} and doc["provenance"]["backend"] == "cpu"
    assert legs["lower_s"] > 0 and legs["compile_s"] > 0 and legs["stablehlo_kb"] > 10 and legs["hlo_fusions"] > 0
    assert "legs" in capsys.readouterr().out
    assert cli.main(["bench", "compile", "--batch", "0"]) == 2
