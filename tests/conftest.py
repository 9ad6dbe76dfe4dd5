"""Shared test setup: CPU only, float64 on, compiled programs released after each module."""

import gc
import os

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# commands run in-process by the tests must not switch the persistent compilation cache on for the
# rest of the session (nor write into the user's ~/.cache)
os.environ.setdefault("JAXSMPC_COMPILE_CACHE", "off")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop every compiled program once a module's tests are done. Each CPU executable keeps a few
    memory maps for its code; kept for the whole suite they passed Linux's default limit of 65,530
    maps per process (vm.max_map_count) and XLA crashed in a later compile. Modules share their
    compiled functions through module-scoped fixtures, so nothing is compiled twice for this."""
    yield
    jax.clear_caches()
    gc.collect()
