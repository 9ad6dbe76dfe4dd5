"""Shared test setup: CPU only, float64 on, strict dtype promotion."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

from jaxsmpc.cli import cpu_single_threaded_products  # noqa: E402  (imports no JAX)

cpu_single_threaded_products()  # as the `jaxsmpc` command runs (jaxsmpc/cli.py says why)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
