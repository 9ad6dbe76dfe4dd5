"""Programs saved after their first trace (`jaxsmpc.control.exported`): a later process loads the
program instead of tracing it, gets the same bits, and any mismatch or damage falls back to tracing.
A small stand-in for `Program.run` (a jitted function returning a `TickLog`) keeps the compiles tiny."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmpc.control import LoopConfig, exported
from jaxsmpc.control.logs import TickLog

CFG = LoopConfig(course="flat", duration=1.0)


def make_run():
    traces = []

    def run(trial, data0):
        traces.append(1)
        x = jnp.sin(trial["a"]) @ data0 + jnp.exp(-trial["b"])[:, None]
        return TickLog(*[x * (i + 1) for i in range(len(TickLog._fields))])

    return jax.jit(run), traces


def args(b=3):
    rng = np.random.default_rng(0)
    return {"a": jnp.asarray(rng.normal(size=(b, 4))), "b": jnp.asarray(rng.normal(size=b))}, jnp.asarray(
        rng.normal(size=(4, 2))
    )


@pytest.fixture(autouse=True)
def fresh_process():
    exported._callers.clear()  # as a new process starts
    exported._warned.clear()
    yield
    exported._callers.clear()


def test_a_saved_program_is_loaded_instead_of_traced_and_gives_the_same_bits(tmp_path):
    run, traces = make_run()
    want = run(*args())
    assert len(traces) == 1
    got1 = exported.run(run, CFG, args(), tmp_path)
    assert len(list(tmp_path.glob(f"*{exported.SUFFIX}"))) == 1  # saved
    exported._callers.clear()
    run2, traces2 = make_run()
    got2 = exported.run(run2, CFG, args(), tmp_path)
    assert traces2 == []  # loaded, not traced
    for w, a, b in zip(want, got1, got2, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(w))
        np.testing.assert_array_equal(np.asarray(b), np.asarray(w))
    assert isinstance(got2, TickLog)


def test_other_shapes_configs_or_a_damaged_file_trace_again(tmp_path):
    run, traces = make_run()
    exported.run(run, CFG, args(3), tmp_path)
    exported._callers.clear()
    exported.run(run, CFG, args(5), tmp_path)  # another batch size: another program
    exported.run(run, dataclasses.replace(CFG, duration=2.0), args(3), tmp_path)  # another config
    files = sorted(tmp_path.glob(f"*{exported.SUFFIX}"))
    assert len(files) == 3
    for p in files:
        p.write_bytes(b"not a program")
    exported._callers.clear()
    run2, traces2 = make_run()
    got = exported.run(run2, CFG, args(3), tmp_path)  # unreadable: traced and saved again
    assert traces2 == [1]
    for w, g in zip(run(*args(3)), got, strict=True):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    assert sum(p.read_bytes() != b"not a program" for p in files) == 1


def test_no_folder_or_diagnostics_use_the_normal_path(tmp_path):
    run, traces = make_run()
    exported.run(run, CFG, args(), None)
    exported.run(run, CFG, args(), tmp_path, diagnostics=True)
    assert not list(tmp_path.iterdir())


def test_the_folder_sits_beside_the_compilation_cache(tmp_path):
    assert exported.folder_for(tmp_path / "jax") == tmp_path / "jax-exported"
    assert exported.folder_for(None) is None


def test_a_saved_program_that_fails_falls_back(tmp_path, monkeypatch, capsys):
    run, _ = make_run()

    def broken(*_):
        raise RuntimeError("does not compile here")

    monkeypatch.setattr(exported, "_load_or_save", lambda *a: broken)
    got = exported.run(run, CFG, args(), tmp_path)
    for w, g in zip(run(*args()), got, strict=True):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    assert "does not compile here" in capsys.readouterr().err and not exported._callers


def test_a_piece_of_the_loop_with_its_own_output_tree(tmp_path):
    """A segment-like program: (carry with a custom node, trial, k0) -> (carry, rows dict)."""
    traces = []

    def seg(carry, trial, k0):
        traces.append(1)
        c = carry._replace(x=carry.x + k0)
        return c, {"valid": c.x > 0, "omega": jnp.sin(c.x) * trial["a"][:, :1]}

    from typing import NamedTuple

    class Carry(NamedTuple):
        x: jax.Array
        done: jax.Array

    fn = jax.jit(seg)
    carry = Carry(jnp.arange(3.0), jnp.zeros(3, bool))
    trial = args()[0]
    tree = jax.tree.structure((carry, {"valid": 0, "omega": 0}))
    want = fn(carry, trial, jnp.int32(2))
    got = exported.run(fn, CFG, (carry, trial, jnp.int32(2)), tmp_path, tag="segment", out_tree=tree)
    exported._callers.clear()
    n = len(traces)
    got2 = exported.run(jax.jit(seg), CFG, (carry, trial, jnp.int32(5)), tmp_path, tag="segment", out_tree=tree)
    assert len(traces) == n  # loaded: k0 is an argument, not part of the program
    assert isinstance(got2[0], Carry) and set(got2[1]) == {"valid", "omega"}
    np.testing.assert_array_equal(np.asarray(got2[0].x), np.arange(3.0) + 5)
    for w, g in zip(jax.tree.leaves(want), jax.tree.leaves(got), strict=True):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    # another tag is another program, even with the same arguments
    exported.run(fn, CFG, (carry, trial, jnp.int32(2)), tmp_path, tag="other", out_tree=tree)
    assert len(list(tmp_path.glob(f"*{exported.SUFFIX}"))) == 2
