"""The closed loop kept after its first trace: `jax.export` saves the traced and lowered program
(StableHLO) of a `Program.run` call, so a later process deserializes it instead of tracing the
loop again, and JAX's persistent compilation cache then supplies the compiled executable.

A saved program is found by a key over everything that decides what the trace produces: the
`LoopConfig` (its full repr), whether diagnostics are on, the argument tree and every argument's
shape, dtype and weak type, JAX's settings (float precision, matmul precision, PRNG, ...), the
backend and device kind, the jax / jaxlib / mujoco / mujoco-mjx versions, and a hash of the source files of
`jaxsmpc` and `sims` (so any code change, committed or not, misses). On any mismatch or error
(no saved program, unreadable file, other argument types, a program with host callbacks, which
`jax.export` cannot serialize) `run` traces and runs the program as
usual, so a saved program never changes a result; the rows are the normal run's, bit for bit
(measured: docs/design.md#the-closed-loop-kept-after-its-first-trace).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import inspect
import os
import sys
import tempfile
from pathlib import Path

import jax
import numpy as np

from jaxsmpc.control.config import LoopConfig
from jaxsmpc.control.logs import TickLog

FORMAT = 2  # bump when the key or the file layout changes
SUFFIX = ".jaxexport"
_ROOT = Path(__file__).resolve().parents[2]
# JAX settings left out of the key (where compiled code is kept, what is logged); every other one
# (precision, matmul precision, PRNG implementation, dtype promotion, ...) is part of it.
_UNKEYED = ("cache", "log", "explain")
_callers: dict[str, object] = {}  # key -> jitted call of a deserialized program (one per process)
_warned: set[str] = set()


def folder_for(cache_dir: str | os.PathLike | None) -> Path | None:
    """Where saved programs live: beside JAX's compilation cache folder ``cache_dir``
    (``<cache_dir>-exported``); None when the compilation cache is off."""
    if not cache_dir:
        return None
    p = Path(cache_dir).expanduser()
    return p.with_name(p.name + "-exported")


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """SHA-256 of the package's source: every .py, .xml, .urdf and .stl file under jaxsmpc/ and sims/."""
    h = hashlib.sha256()
    for pkg in ("jaxsmpc", "sims"):
        for f in sorted((_ROOT / pkg).rglob("*")):
            if f.suffix in (".py", ".xml", ".urdf", ".stl") and f.is_file():
                h.update(str(f.relative_to(_ROOT)).encode())
                h.update(f.read_bytes())
    return h.hexdigest()


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def key(config: LoopConfig, diagnostics: bool, leaves, in_tree, tag: str = "run") -> str:
    """The saved program's name for this config, this piece of the loop (``tag``), these
    arguments, this code and this machine."""
    dev = jax.devices()[0]
    parts = [
        f"format {FORMAT}",
        f"program {tag}",
        repr(config),
        f"diagnostics {bool(diagnostics)}",
        tree_text(in_tree),
        *(f"{a.shape} {a.dtype} {getattr(a, 'weak_type', False)}" for a in map(jax.typeof, leaves)),
        *(f"{k} {v!r}" for k, v in sorted(jax.config.values.items()) if not any(w in k for w in _UNKEYED)),
        f"{jax.default_backend()} {dev.platform} {dev.device_kind}",
        *(f"{d} {_version(d)}" for d in ("jax", "jaxlib", "mujoco", "mujoco-mjx")),
        source_digest(),
    ]
    if any(" at 0x" in p for p in parts):  # an object named by its address: no stable key
        raise ValueError("the loop's config or arguments have no stable description")
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:32]


def tree_text(treedef) -> str:
    """A description of a pytree structure that is the same in every process: node types and their
    static data, with NumPy arrays (mjx keeps some as static data) by content instead of address."""
    node = treedef.node_data()
    if node is None:
        return "*"
    kind, aux = node
    kids = ", ".join(tree_text(c) for c in treedef.children())
    return f"{kind.__module__}.{kind.__qualname__}[{_static_text(aux)}]({kids})"


def _static_text(x) -> str:
    x = getattr(x, "array", x)  # mujoco.mjx's hashable wrapper of a NumPy array
    if isinstance(x, np.ndarray):
        return f"ndarray {x.dtype.str} {x.shape} {hashlib.sha256(np.ascontiguousarray(x).tobytes()).hexdigest()[:16]}"
    if isinstance(x, (tuple, list)):
        return "(" + ", ".join(map(_static_text, x)) + ")"
    if isinstance(x, dict):
        return (
            "{" + ", ".join(f"{k!r}: {_static_text(v)}" for k, v in sorted(x.items(), key=lambda kv: repr(kv[0]))) + "}"
        )
    return repr(x)


def _say_once(what: str, e: Exception) -> None:
    if what not in _warned:
        _warned.add(what)
        print(
            f"  (saved closed loop {what}: {type(e).__name__}: {str(e)[:200]}; tracing it instead)",
            file=sys.stderr,
            flush=True,
        )


def run(
    prog_run,
    config: LoopConfig,
    args: tuple,
    folder: str | os.PathLike | None,
    *,
    diagnostics: bool = False,
    tag: str = "run",
    out_tree=None,
):
    """``prog_run(*args)`` (a `Program.run` of ``config``, or the piece of it named ``tag`` whose
    output has the pytree structure ``out_tree``), through the saved program in ``folder`` where
    one matches, saving it first where none does. Falls back to ``prog_run(*args)`` when ``folder``
    is None, with diagnostics (only the `TickLog` output is handled), on a device mesh, and on any
    error."""
    if folder is None or diagnostics:
        return prog_run(*args)
    leaves, in_tree = jax.tree.flatten(args)
    if any(len(getattr(a, "sharding", None).device_set) > 1 for a in leaves if hasattr(a, "sharding")):
        return prog_run(*args)
    if out_tree is None:
        out_tree = jax.tree.structure(TickLog(*range(len(inspect.signature(TickLog).parameters))))
    try:
        k = key(config, diagnostics, leaves, in_tree, tag)
        call = _callers.get(k) or _load_or_save(prog_run, Path(folder), k, leaves, in_tree, out_tree)
    except Exception as e:  # noqa: BLE001 - any failure: the normal path
        _say_once("not used", e)
        return prog_run(*args)
    try:
        out = call(*leaves)
    except Exception as e:  # noqa: BLE001 - e.g. the loaded program does not compile here
        _callers.pop(k, None)
        _say_once("failed", e)
        return prog_run(*args)
    _callers[k] = call
    return jax.tree.unflatten(out_tree, out)


def _load_or_save(prog_run, folder: Path, k: str, leaves, in_tree, out_tree):
    from jax import export

    path = folder / f"{k}{SUFFIX}"
    exp = None
    if path.is_file():
        try:
            exp = export.deserialize(bytearray(path.read_bytes()))
            _check(exp, leaves, out_tree.num_leaves)
        except Exception as e:  # noqa: BLE001 - unreadable or foreign: saved again below
            _say_once(f"{path.name} unreadable", e)
            exp = None
    if exp is None:
        traced = []

        def flat(*xs):
            out = prog_run(*jax.tree.unflatten(in_tree, xs))
            traced.append(jax.tree.structure(out))
            return jax.tree.leaves(out)

        exp = export.export(jax.jit(flat))(*leaves)
        if traced[-1] != out_tree:  # the leaves are given back in this structure
            raise ValueError(f"the program's output is {traced[-1]}, not {out_tree}")
        _check(exp, leaves, out_tree.num_leaves)
        blob = exp.serialize()
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{k}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(blob)
                f.flush()
                os.fsync(f.fileno())
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # as a plain open() would have made it
            os.replace(tmp, path)  # whole or not at all: two processes may save the same key
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)
    return jax.jit(exp.call)


def _check(exp, leaves, n_out: int) -> None:
    """The program takes exactly these arguments and returns a `TickLog`'s leaves."""
    from jax import export

    got = [(tuple(a.shape), a.dtype) for a in exp.in_avals]
    want = [(tuple(a.shape), a.dtype) for a in map(jax.typeof, leaves)]
    if got != want or len(exp.out_avals) != n_out or export.default_export_platform() not in exp.platforms:
        raise ValueError("saved program does not match the arguments")
