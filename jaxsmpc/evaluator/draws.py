"""What a trial draws: its course (from a course with ranges) and, later, its robot and world.

`draws(row)` turns one trial's resolved settings (`jaxsmpc.evaluator.study.trial_of`) into the
concrete course it walks and the drawn values as parquet columns. Deterministic in the trial's
seed, so the batch that runs the trial and the row that records it draw the same values.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from jaxsmpc.evaluator.schema import loop_course
from sims import scenes


def draws(row: Mapping[str, Any]) -> tuple[scenes.Course, dict[str, float]]:
    """(the trial's course, its drawn values by column) for one trial row."""
    spec = scenes.load_spec(loop_course(str(row["course"])))
    return spec.draw(int(row["seed"]))
