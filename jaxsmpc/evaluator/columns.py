"""The registry of a trial row's columns: each `Metric` (its label, unit, scale, figure and
comparison labels) in a `Group` with its documentation and the function that computes it
(`metric_group`); `jaxsmpc.evaluator.metrics` registers the metrics, and the report, the figures
and docs/walking.md's column table read them from here."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax

AXES = ("x", "y", "z")


# ---------------------------------------------------------------------------------------------
# the registry: every column of a trial's row, what it means, and how the report shows it
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Metric:
    """One column of a trial's row. ``label``: its name in the report's tables (``scale`` × the
    stored value, in ``unit``); ``axis``: a figure's axis label (default ``label [unit]``);
    ``compare``: its label in the paired comparisons (None: not compared)."""

    name: str
    label: str
    unit: str = ""
    scale: float = 1.0
    axis: str | None = None
    compare: str | None = None

    @property
    def axis_label(self) -> str:
        if self.axis:
            return self.axis
        return f"{self.label} [{self.unit}]" if self.unit and "[" not in self.label else self.label

    @property
    def compare_label(self) -> str:
        return self.compare or self.axis_label


class Context(NamedTuple):
    """What every metric of one trial may use beside its log: the valid ticks and the trial's ref_step."""

    valid: jax.Array  # (T,) bool
    ref_step: jax.Array  # () rad per tick


@dataclasses.dataclass(frozen=True)
class Group:
    """Metrics computed and documented together (one row of docs/walking.md's column table).
    ``compute(log, ctx) -> {name: value}`` for one trial (vmapped over the batch); None for the
    columns the sweep adds per batch (``source='sweep'``) or the report derives (``'report'``)."""

    metrics: tuple[Metric, ...]
    doc: str
    compute: Callable[..., dict[str, jax.Array]] | None = None
    source: str = "trial"
    names: str | None = None  # the columns as the docs list them (default: every name)


REGISTRY: list[Group] = []


def metric_group(*metrics: Metric, doc: str, names: str | None = None):
    """Register ``compute`` as the metric group of ``metrics`` (decorator)."""

    def register(compute):
        REGISTRY.append(Group(tuple(metrics), doc, compute, "trial", names))
        return compute

    return register


def per_axis(stem: str, label: str, unit: str = "", scale: float = 1.0, axes=AXES, symbols=None, **kw):
    symbols = symbols or axes
    return tuple(
        Metric(f"{stem}_{ax}", label.format(s), unit, scale, **kw) for ax, s in zip(axes, symbols, strict=True)
    )
