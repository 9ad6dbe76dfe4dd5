"""The Monte Carlo evaluator: trial-settings schema, studies and sweeps, metrics, results, statistics, report.

`run_trials(config, columns)` runs a batch of closed-loop trials from named per-trial columns
(`jaxsmpc.evaluator.schema.TRIAL_SETTINGS`). Submodules are imported on first use, so reading
results (`jaxsmpc.evaluator.results`, `stats`, `report`) does not load the physics.
"""

from __future__ import annotations

import importlib

_LAZY = {"run_trials": "trials", "trial_inputs": "trials", "TRIAL_SETTINGS": "schema", "StudyError": "schema"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f"jaxsmpc.evaluator.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'jaxsmpc.evaluator' has no attribute {name!r}")
