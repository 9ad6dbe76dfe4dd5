"""`jaxsmpc bench <name>`: benchmarks, each run side by side with its baseline in one process.

Each benchmark module exposes ``add_arguments(parser)`` and ``main(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib

# name -> (module, one-line help). Add a line here when a benchmark lands.
BENCHMARKS: dict[str, tuple[str, str]] = {
    "mpc": ("jaxsmpc.bench.mpc", "MPC QPs: batched build vs solve time by batch size"),
    "qp": ("jaxsmpc.bench.qp", "QP solver: accuracy on a QP test set, CPU latency, batched throughput"),
    "physics": ("jaxsmpc.bench.physics", "physics timestep/solver/contact settings: stability, penetration, cost"),
    "closed-loop": (
        "jaxsmpc.bench.closed_loop",
        "full closed loop by batch size: robot-seconds/s, physics steps/s, QP/s, split, memory",
    ),
    "trunk": (
        "jaxsmpc.bench.trunk",
        "trunk-controller QP (eq 59) vs Jacobian-transpose stance torques: cost per robot step",
    ),
    "compile": ("jaxsmpc.bench.compile", "lowering and compile seconds and HLO size of each part of the loop's tick"),
    "trace": (
        "jaxsmpc.bench.trace",
        "a profiler trace of the loop's ticks: device time by part of the tick (plan, MPC, legs, trunk, physics, ...) and idle",
    ),
    "all": (
        "jaxsmpc.bench.suite",
        "everything in one call into one JSON: the closed loop with its split, jt vs wbc, the "
        "QP solver vs a plain ADMM, study wall times (--profile gpu: ~9 min on one GPU)",
    ),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bench", metavar="BENCHMARK")
    sub.required = True
    for name, (module, help_) in BENCHMARKS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(_bench_module=module)
        importlib.import_module(module).add_arguments(p)


def median_time(fn, *args, repeat: int = 5, warmup: bool = True) -> float:
    """Median wall time [s] of ``repeat`` calls of ``fn(*args)`` (JAX results awaited), after one
    call that compiles and warms up (``warmup=False``: the caller has made it already)."""
    import time

    import jax
    import numpy as np

    if warmup:
        jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(args: argparse.Namespace) -> int:
    return int(importlib.import_module(args._bench_module).main(args) or 0)
