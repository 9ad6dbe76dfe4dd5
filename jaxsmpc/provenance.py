"""What made a result: package and library versions, the git commit of the code, the JAX backend,
device and precision. Recorded in every study's config.json and every benchmark JSON."""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parents[1]


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def package_version() -> str | None:
    """jaxsmpc's version: the installed distribution's, else (a checkout on PYTHONPATH, as on a GPU
    machine without an install) the one pyproject.toml beside the package names."""
    installed = _version("jaxsmpc")
    if installed is not None:
        return installed
    try:
        import tomllib

        with open(_ROOT / "pyproject.toml", "rb") as f:
            return str(tomllib.load(f)["project"]["version"])
    except (OSError, KeyError, ValueError):
        from jaxsmpc import __version__

        return __version__


def git_state() -> dict[str, Any]:
    """The commit of the checkout the package runs from and, where its tracked code differs from
    that commit, a hash of the difference (False where it does not; None where the package is not a
    git checkout, e.g. an installed wheel)."""
    try:
        run = lambda *a: subprocess.run(["git", "-C", str(_ROOT), *a], capture_output=True, text=True, timeout=10)  # noqa: E731
        head = run("rev-parse", "HEAD")
        if head.returncode != 0:  # not a checkout (a copied tree, a wheel): the commit it was made from, if given
            return {"commit": os.environ.get("JAXSMPC_GIT_COMMIT"), "dirty": None}
        diff = run("diff", "HEAD", "--", "jaxsmpc", "sims", "pyproject.toml").stdout
        dirty = hashlib.sha256(diff.encode()).hexdigest()[:12] if diff.strip() else False
        return {"commit": head.stdout.strip(), "dirty": dirty}
    except (OSError, subprocess.SubprocessError):
        return {"commit": os.environ.get("JAXSMPC_GIT_COMMIT"), "dirty": None}


def code_identity() -> dict[str, Any]:
    """The part of the provenance that decides whether two runs ran the same code."""
    return {
        "jaxsmpc": package_version(),
        **git_state(),
        "jax": _version("jax"),
        "jaxlib": _version("jaxlib"),
        "mujoco": _version("mujoco"),
        "mujoco_mjx": _version("mujoco-mjx"),
    }


def provenance() -> dict[str, Any]:
    """Code identity plus the machine: backend, device kind and count, float precision."""
    import jax

    devices = jax.local_devices()
    return {
        **code_identity(),
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "backend": jax.default_backend(),
        "device_kind": devices[0].device_kind if devices else None,
        "device_count": len(devices),
        "precision": "float64" if jax.config.jax_enable_x64 else "float32",
        "matmul_precision": str(jax.config.jax_default_matmul_precision),
        "host": platform.node(),
        "platform": platform.platform(),
    }


def same_code(a: dict[str, Any] | None, b: dict[str, Any] | None) -> bool:
    """Whether two code identities name the same code (same versions, commit and uncommitted change)."""
    if not a or not b:
        return False
    keys = ("jaxsmpc", "commit", "dirty", "jax", "jaxlib", "mujoco", "mujoco_mjx")
    return all(a.get(k) == b.get(k) for k in keys)


def code_text(code: dict | None) -> str:
    """A code identity in one line, for messages (resume refused, `jaxsmpc status`)."""
    if not code:
        return "unknown code"
    commit = (code.get("commit") or "no git commit")[:12]
    dirty = f" + uncommitted change {code['dirty']}" if code.get("dirty") else ""
    return f"jaxsmpc {code.get('jaxsmpc')} at {commit}{dirty}, jax {code.get('jax')}, mujoco {code.get('mujoco')}"
