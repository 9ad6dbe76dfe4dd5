"""The `jaxsmpc` command: a thin shell that dispatches to one module per subcommand.

Each subcommand module (`jaxsmpc.cli.<name>`) exposes ``add_arguments(parser)`` and
``main(args) -> int``; only the module of the command given is imported, so ``jaxsmpc --help``
stays fast. Process-wide JAX settings (precision, devices) are made here and nowhere in the library.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help). Add a line here when a subcommand lands.
COMMANDS: dict[str, tuple[str, str]] = {
    "bench": ("jaxsmpc.bench", "benchmarks: qp, mpc, closed-loop, physics, trunk"),
    "course": ("jaxsmpc.cli.course", "run a course with each controller preset and count trials that reach the goal"),
    "render": ("jaxsmpc.cli.render", "render one closed-loop trial to a GIF (or MP4)"),
    "stand": ("jaxsmpc.cli.stand", "standing demo: joint PD + gravity compensation holds HyQ in MJX"),
    "sweep": ("jaxsmpc.cli.sweep", "run a study file (sweeps/*.toml) into a parquet dataset"),
    "report": ("jaxsmpc.cli.report", "thesis-style tables and plots of a sweep's results"),
    "estimate-noise": ("jaxsmpc.cli.noise", "estimate Σw from nominal-MPC prediction errors (eq 87-88)"),
}


def _configure_jax(precision: str, matmul: str = "highest") -> None:
    import jax

    if precision == "auto":
        precision = "float64" if jax.default_backend() == "cpu" else "float32"
    jax.config.update("jax_enable_x64", precision == "float64")
    # GPUs compute float32 matrix products in TF32 by default (~5e-4 relative rounding): the
    # MPC's condensed P = Suᵀ Q̄ Su came out visibly asymmetric that way, and the prediction of
    # eq 63 loses digits. "highest" keeps float32 products float32.
    if matmul != "default":
        jax.config.update("jax_default_matmul_precision", matmul)


def main(argv: list[str] | None = None) -> int:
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
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    argv = sys.argv[1:] if argv is None else list(argv)
    chosen = next((a for a in argv if a in COMMANDS), None)  # only this command's module is imported
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(_module=module)
        if name == chosen:
            importlib.import_module(module).add_arguments(p)
    args = parser.parse_args(argv)
    _configure_jax(args.precision, args.matmul_precision)
    return int(importlib.import_module(args._module).main(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
