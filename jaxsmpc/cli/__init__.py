"""The `jaxsmpc` command: a thin shell that dispatches to one module per subcommand.

Each subcommand module (`jaxsmpc.cli.<name>`) exposes ``add_arguments(parser)`` and
``main(args) -> int``; only the module of the command given is imported, so ``jaxsmpc --help``
stays fast. Process-wide JAX settings (precision, devices) are made here and nowhere in the library.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
from pathlib import Path

# name -> (module, one-line help). Add a line here when a subcommand lands.
COMMANDS: dict[str, tuple[str, str]] = {
    "bench": ("jaxsmpc.bench", "benchmarks: qp, mpc, closed-loop, physics, trunk"),
    "course": ("jaxsmpc.cli.course", "run a course with each controller preset and count trials that reach the goal"),
    "render": ("jaxsmpc.cli.render", "render one closed-loop trial to a GIF (or MP4)"),
    "stand": ("jaxsmpc.cli.stand", "standing demo: joint PD + gravity compensation holds HyQ in MJX"),
    "sweep": ("jaxsmpc.cli.sweep", "run a study file (sweeps/*.toml) into a parquet dataset"),
    "report": ("jaxsmpc.cli.report", "thesis-style tables and plots of a sweep's results"),
    "status": ("jaxsmpc.cli.status", "a study folder's chunks done, missing or torn; exit 0 when complete"),
    "estimate-noise": ("jaxsmpc.cli.noise", "estimate Σw from nominal-MPC prediction errors (eq 87-88)"),
}

# commands that load the physics (the others, e.g. report, never import MuJoCo)
PHYSICS_COMMANDS = {"bench", "course", "render", "stand", "sweep", "estimate-noise"}


def _configure_jax(precision: str, matmul: str = "highest", cache: str | None = None) -> None:
    import jax

    if precision == "auto":
        precision = "float64" if jax.default_backend() == "cpu" else "float32"
    jax.config.update("jax_enable_x64", precision == "float64")
    # GPUs compute float32 matrix products in TF32 by default (~5e-4 relative rounding): the
    # MPC's condensed P = Suᵀ Q̄ Su came out visibly asymmetric that way, and the prediction of
    # eq 63 loses digits. "highest" keeps float32 products float32.
    if matmul != "default":
        jax.config.update("jax_default_matmul_precision", matmul)
    # The persistent compilation cache: a second run of the same program loads it instead of
    # compiling it again (the closed loop takes a minute or two to compile on a CPU).
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _compile_cache(flag: str | None) -> str | None:
    """The cache folder: --compile-cache, else $JAXSMPC_COMPILE_CACHE, else ~/.cache/jaxsmpc/jax;
    'off' (or an empty value) turns it off."""
    value = flag if flag is not None else os.environ.get("JAXSMPC_COMPILE_CACHE")
    if value is None:
        value = str(Path.home() / ".cache" / "jaxsmpc" / "jax")
    return None if value.strip().lower() in ("", "off", "0", "none") else value


def pin_cpus(env=None) -> None:
    """Keep this process on the CPU cores listed in ``JAXSMPC_CPUS`` ("0,1"), as `jaxsmpc sweep
    --workers` gives each worker its share; before JAX starts its thread pools."""
    value = (os.environ if env is None else env).get("JAXSMPC_CPUS", "").strip()
    if value:
        os.sched_setaffinity(0, {int(c) for c in value.split(",")})


def _quiet_import(module: str) -> None:
    """Import ``module`` with its import-time prints sent to stderr (mujoco-mjx prints that the
    optional warp backend is missing), so that stdout carries only the command's output."""
    with contextlib.redirect_stdout(sys.stderr):
        importlib.import_module(module)


def main(argv: list[str] | None = None) -> int:
    pin_cpus()
    parser = argparse.ArgumentParser(prog="jaxsmpc", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--precision",
        choices=["auto", "float32", "float64"],
        default="auto",
        help="JAX floating point precision (auto: float64 on CPU, float32 on GPU)",
    )
    parser.add_argument(
        "--matmul-precision",
        choices=["highest", "high", "default"],
        default="highest",
        help="float32 matrix-product precision (highest: true float32; default: the backend's, TF32 on recent GPUs)",
    )
    parser.add_argument(
        "--compile-cache",
        metavar="DIR",
        default=None,
        help="persistent JAX compilation cache folder, or 'off' (default: $JAXSMPC_COMPILE_CACHE, else "
        "~/.cache/jaxsmpc/jax)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    argv = sys.argv[1:] if argv is None else list(argv)
    chosen = next((a for a in argv if a in COMMANDS), None)  # only this command's module is imported
    if chosen in PHYSICS_COMMANDS:
        _quiet_import("mujoco.mjx")
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(_module=module)
        if name == chosen:
            importlib.import_module(module).add_arguments(p)
    args = parser.parse_args(argv)
    _configure_jax(args.precision, args.matmul_precision, _compile_cache(args.compile_cache))
    return int(importlib.import_module(args._module).main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
