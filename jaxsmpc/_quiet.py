"""MJX's optional-backend messages kept off the terminal.

Importing ``mujoco.mjx`` imports its Warp backend, which prints "Failed to import warp: …" and
"Failed to import mujoco_warp: …" when the (GPU-only) Warp packages are absent, as they are here:
two error-looking lines on every command. `install` puts an import hook in front of
``mujoco.mjx.warp`` that runs the module with its standard output captured and passes on every
line except those two; nothing is imported until MJX itself is."""

from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import io
import sys

_MODULE = "mujoco.mjx.warp"
_DROPPED = ("Failed to import warp:", "Failed to import mujoco_warp:")


class _QuietLoader(importlib.abc.Loader):
    def __init__(self, inner):
        self.inner = inner

    def create_module(self, spec):
        return self.inner.create_module(spec)

    def exec_module(self, module):
        buf = io.StringIO()
        try:
            with contextlib.redirect_stdout(buf):
                self.inner.exec_module(module)
        finally:
            kept = [ln for ln in buf.getvalue().splitlines(keepends=True) if not ln.startswith(_DROPPED)]
            sys.stdout.write("".join(kept))


class _QuietFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name != _MODULE:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is not None and spec.loader is not None:
            spec.loader = _QuietLoader(spec.loader)
        return spec


def install() -> None:
    if not any(isinstance(f, _QuietFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _QuietFinder())
