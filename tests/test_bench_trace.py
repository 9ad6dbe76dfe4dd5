"""`jaxsmpc bench trace` sorts a profiler trace's device time by the tick's named scopes: the HLO
metadata read, nested CPU thunks counted once, a GPU trace's derived lines left out, and a real
(tiny) trace split end to end."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from jaxsmpc.bench import trace

SCOPES = ("tick_plan", "tick_mpc", "tick_physics")


def test_part_of_takes_the_innermost_tick_scope():
    assert (
        trace.part_of("jit(segment)/while/body/tick_physics/tick_check/add", ("tick_physics", "tick_check")) == "check"
    )
    assert trace.part_of("jit(segment)/tick_mpc/while/body/dot_general", SCOPES) == "mpc"
    assert trace.part_of("jit(segment)/while/body/add", SCOPES) == "other"
    assert trace.part_of("", SCOPES) == "other"


def test_hlo_scopes_reads_own_metadata_and_that_of_a_called_computation():
    text = "\n".join(
        [
            "HloModule jit_f, is_scheduled=true",
            "%fused_computation.1 (p: f32[4]) -> f32[4] {",
            "  %p = f32[4]{0} parameter(0)",
            '  ROOT %sine.0 = f32[4]{0} sine(%p), metadata={op_name="jit(f)/tick_plan/sin" source_file="x.py"}',
            "}",
            "ENTRY %main.3 (a: f32[4]) -> f32[4] {",
            "  %a = f32[4]{0} parameter(0)",
            '  %multiply.2 = f32[4]{0} multiply(%a, %a), metadata={op_name="jit(f)/tick_mpc/mul"}',
            "  ROOT %fusion.1 = f32[4]{0} fusion(%multiply.2), kind=kLoop, calls=%fused_computation.1",
            "}",
        ]
    )
    scopes = trace.hlo_scopes(text)
    assert scopes["multiply.2"] == "jit(f)/tick_mpc/mul"
    assert scopes["fusion.1"] == "jit(f)/tick_plan/sin"  # from the fused computation's op


def _event(name, ts, dur, pid=1, tid=1, **args):
    return {"ph": "X", "name": name, "ts": ts, "dur": dur, "pid": pid, "tid": tid, "args": args}


def test_nested_cpu_thunks_count_once_and_the_idle_time_is_the_uncovered_wall():
    events = [
        {"ph": "M", "pid": 1, "name": "process_name", "args": {"name": "/host:CPU"}},
        _event("while.7", 0.0, 100.0, hlo_module="jit_f", hlo_op="while.7"),  # holds the next two
        _event("dot.1", 10.0, 30.0, hlo_module="jit_f", hlo_op="dot.1"),
        _event("add.2", 50.0, 40.0, hlo_module="jit_f", hlo_op="add.2"),
        _event("sub.3", 150.0, 50.0, hlo_module="jit_f", hlo_op="sub.3"),
        _event("other.9", 0.0, 500.0, hlo_module="jit_g", hlo_op="other.9"),  # another program
    ]
    ops = trace.device_ops(events, "jit_f")
    own = {op: o for op, _, _, o in ops}
    assert own == {"while.7": 30.0, "dot.1": 30.0, "add.2": 40.0, "sub.3": 50.0}
    scopes = {"while.7": "f/tick_mpc/while", "dot.1": "f/tick_mpc/dot", "add.2": "f/tick_plan/add", "sub.3": "f/x"}
    res = trace.split(ops, scopes, SCOPES, wall_s=400e-6, ticks=2)
    assert res["parts_ms_per_tick"] == pytest.approx({"mpc": 0.030, "plan": 0.020, "other": 0.025})
    assert res["busy_ms_per_tick"] == pytest.approx(0.075)  # 150 µs covered, over 2 ticks
    assert res["idle_ms_per_tick"] == pytest.approx(0.125)
    assert res["labelled_share_of_wall"] == pytest.approx(0.050 / 0.200)


def test_a_gpu_trace_takes_the_stream_kernels_and_copies_not_the_derived_lines():
    events = [
        {"ph": "M", "pid": 2, "name": "process_name", "args": {"name": "/device:GPU:0"}},
        {"ph": "M", "pid": 2, "tid": 7, "name": "thread_name", "args": {"name": "Stream #7(Compute)"}},
        {"ph": "M", "pid": 2, "tid": 8, "name": "thread_name", "args": {"name": "XLA Ops"}},
        _event("loop_fusion", 0.0, 20.0, pid=2, tid=7, hlo_module="jit_f", hlo_op="fusion.3"),
        _event("fusion.3", 0.0, 20.0, pid=2, tid=8),  # the same op on the derived line
        _event("MemcpyDtoH", 30.0, 2.0, pid=2, tid=7),
        _event("graph", 40.0, 5.0, pid=2, tid=7, hlo_module="jit_f", hlo_op="command_buffer_5"),  # a CUDA graph
    ]
    ops = trace.device_ops(events, "jit_f")
    assert sorted(op for op, *_ in ops) == ["command_buffer_5", "fusion.3", "memcpy:MemcpyDtoH"]
    res = trace.split(ops, {"fusion.3": "f/tick_physics/x"}, SCOPES, wall_s=50e-6, ticks=1)
    assert res["copies_per_tick"] == 1
    assert res["parts_ms_per_tick"] == pytest.approx({"physics": 0.020, "copies": 0.002, "other": 0.005})
    assert res["command_buffers_ms_per_tick"] == pytest.approx(0.005)  # named apart: its kernels are not


def test_a_real_trace_is_split_by_the_scopes(tmp_path):
    def f(x):
        with jax.named_scope("tick_plan"):
            y = jnp.sin(x) @ x
        with jax.named_scope("tick_mpc"):
            y = jax.lax.fori_loop(0, 20, lambda i, z: jnp.tanh(z @ x), y)
        return y

    x = jnp.ones((200, 200)) / 200
    compiled = jax.jit(f).lower(x).compile()
    scopes = trace.hlo_scopes(compiled.as_text())
    module = trace.module_name(compiled.as_text())
    assert module.startswith("jit_f")
    jax.block_until_ready(compiled(x))
    with jax.profiler.trace(str(tmp_path)):
        jax.block_until_ready(compiled(x))
    ops = trace.device_ops(trace.read_events(tmp_path), module)
    res = trace.split(ops, scopes, SCOPES, wall_s=1.0, ticks=1)
    assert res["parts_ms_per_tick"].get("mpc", 0) > 0 and res["parts_ms_per_tick"].get("plan", 0) > 0
    # the loop's 20 products of 200 x 200 cost more than the plan's one
    assert res["parts_ms_per_tick"]["mpc"] > res["parts_ms_per_tick"]["plan"]


def test_the_traced_plant_is_that_of_the_thesis_study():
    import tomllib
    from pathlib import Path

    study = tomllib.loads((Path(__file__).resolve().parents[1] / "sweeps" / "thesis.toml").read_text())
    assert trace.THESIS_PLANT == {k: study["fixed"][k] for k in trace.THESIS_PLANT}
