"""Shared test setup: CPU only, float64 on, strict dtype promotion."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# commands run in-process by the tests must not switch the persistent compilation cache on for the
# rest of the session (nor write into the user's ~/.cache)
os.environ.setdefault("JAXSMPC_COMPILE_CACHE", "off")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
