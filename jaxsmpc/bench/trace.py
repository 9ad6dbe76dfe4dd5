"""`jaxsmpc bench trace`: where a tick's time goes on the device, from a `jax.profiler` trace.

The closed loop runs as a sweep runs it (`control.segments.segment_program`: ticks scanned inside
one compiled program, one segment per call), here one tick per segment: ``--warm-ticks`` ticks
bring the batch to mid-walk, then ``--ticks`` more run under the profiler. Every op the device ran
for the loop is put into the part of the tick it belongs to by the named scope in its HLO metadata
(`control.loop.TICK_SCOPES`: plan, mpc, legs, trunk, physics, check, outcome, log; "other" for ops
outside them). The wall time that no device op covers is "idle": kernel-launch gaps and the host's
round trips (on a GPU, a `while` loop's condition is read back by the host after each iteration).
"""

from __future__ import annotations

import argparse
import gzip
import json
import re
import sys
import time
from pathlib import Path

# the calibrated plant of sweeps/thesis.toml (results/noise/README.md): latency and random pushes
THESIS_PLANT = dict(latency=0.0068, push_force=200.0, push_duration=0.1, push_rate=1.6)
PRESETS = ("MPC", "MPC-C", "SMPC", "MPC-L", "MPC-CL", "SMPC-L")

_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_CALLS = re.compile(r"calls=%?([\w.\-]+)")
_OPERAND = re.compile(r"%([\w.\-]+)")
_COMP = re.compile(r"^\s*(?:ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--loop-config", "--loop-preset", default="thesis", choices=["default", "thesis", "tuned"])
    parser.add_argument("--course", default="pallets")
    parser.add_argument("--batch", type=int, default=8, help="trials in the batch (the six controllers cycled)")
    parser.add_argument("--stance-mapping", default="wbc", choices=["jt", "wbc"])
    parser.add_argument("--qp", default="fast", help="the MPC QP's settings, as bench closed-loop's --qp")
    parser.add_argument(
        "--plant",
        default="thesis",
        choices=["thesis", "exact"],
        help="thesis: the calibrated plant of sweeps/thesis.toml (latency, pushes); exact: none",
    )
    parser.add_argument("--warm-ticks", type=int, default=25, help="ticks run before the trace (default 25: 1 s)")
    parser.add_argument("--ticks", type=int, default=1, help="ticks traced")
    parser.add_argument("--out", default=None, help="folder for the profiler's files (default: a temporary one)")
    parser.add_argument("--top", type=int, default=12, help="the longest ops to list")
    parser.add_argument("--json", help="also write the split to this JSON file")
    parser.add_argument(
        "--read", metavar="DIR", default=None, help="split a trace saved by an earlier run (its --out folder) again"
    )


def hlo_scopes(hlo_text: str) -> dict[str, str]:
    """Instruction name → its op_name metadata, from a compiled module's text. An instruction
    without one takes that of the first op in the computation it calls (a fusion, a while loop),
    else that of its nearest operand with one (the copies and rewritten dots XLA adds)."""
    own, calls, first, operands = {}, {}, {}, {}
    comp = None
    for line in hlo_text.splitlines():
        m = _INSTR.match(line)
        if m is None:
            c = _COMP.match(line)
            if c is not None:
                comp = c.group(1)
            continue
        name, rest = m.groups()
        op = _OP_NAME.search(rest)
        if op is not None:
            own[name] = op.group(1)
            if comp is not None:
                first.setdefault(comp, op.group(1))
        callee = _CALLS.search(rest)
        if callee is not None:
            calls[name] = callee.group(1)
        operands[name] = _OPERAND.findall(rest.split("metadata=", 1)[0].split("calls=", 1)[0])
    out = dict(own)
    for name, callee in calls.items():
        if name not in out and callee in first:
            out[name] = first[callee]
    for name in operands:
        if name not in out:
            seen, todo = {name}, list(operands[name])
            while todo and name not in out:  # breadth first over the operands
                nxt = todo.pop(0)
                if nxt in out:
                    out[name] = out[nxt]
                elif nxt not in seen and len(seen) < 64:
                    seen.add(nxt)
                    todo.extend(operands.get(nxt, []))
    return out


def module_name(hlo_text: str) -> str:
    """The module's name from its compiled text's first line ("HloModule jit_segment, ...")."""
    return hlo_text.split("HloModule ", 1)[1].split(",", 1)[0].split()[0] if "HloModule " in hlo_text else ""


def part_of(op_name: str, scopes) -> str:
    """The innermost of ``scopes`` named in ``op_name`` (a '/'-separated scope path), without its
    'tick_' prefix; 'other' where none is."""
    hit = [s for s in op_name.split("/") if s in scopes]
    return hit[-1].removeprefix("tick_") if hit else "other"


def read_events(folder) -> list[dict]:
    """The complete events of the newest trace under ``folder`` (a `jax.profiler.trace` log dir)."""
    files = sorted(Path(folder).glob("plugins/profile/*/*.trace.json.gz"), key=lambda p: p.stat().st_mtime)
    if not files:
        raise FileNotFoundError(f"no *.trace.json.gz under {folder}/plugins/profile")
    with gzip.open(files[-1], "rb") as f:
        doc = json.load(f)
    return doc.get("traceEvents", [])


def device_ops(events: list[dict], module: str) -> list[tuple[str, float, float, float]]:
    """(hlo_op, start µs, duration µs, own duration µs) of every op that ran on the device for ``module``: on a
    GPU the kernels and copies on its streams (not the profiler's derived "XLA Ops" lines), on a
    CPU the thunks of the XLA executor (the host is the device). An op's own duration leaves out
    the ops nested in it on its thread (a CPU `while` thunk holds its body's thunks)."""
    procs, threads = {}, {}
    for e in events:
        if e.get("ph") == "M" and e.get("name") == "process_name":
            procs[e["pid"]] = e.get("args", {}).get("name", "")
        elif e.get("ph") == "M" and e.get("name") == "thread_name":
            threads[(e["pid"], e.get("tid"))] = e.get("args", {}).get("name", "")
    gpu = any(n.startswith("/device:GPU") for n in procs.values())
    derived = ("XLA", "Framework", "Source", "Steps", "TensorFlow", "Launch", "Task")
    out = []
    for e in events:
        if e.get("ph") != "X" or "dur" not in e:
            continue
        args = e.get("args") or {}
        pname, tname = procs.get(e.get("pid"), ""), threads.get((e.get("pid"), e.get("tid")), "")
        if gpu:
            if not pname.startswith("/device:GPU") or tname.startswith(derived):
                continue
            if args.get("hlo_module", module) != module and "hlo_module" in args:
                continue
            op = args.get("hlo_op") or ("memcpy:" + e["name"] if "memcpy" in e["name"].lower() else e["name"])
        else:
            if args.get("hlo_module") != module or "hlo_op" not in args:
                continue
            op = args["hlo_op"]
        out.append((op, float(e["ts"]), float(e["dur"]), (e.get("pid"), e.get("tid"))))
    return _own_durations(out)


def _own_durations(ops) -> list[tuple[str, float, float, float]]:
    """(op, start, duration, duration less that of the ops nested in it on the same thread)."""
    out, stack = [], []  # stack: [index in out, end] of the enclosing ops on the current thread
    for op, ts, dur, thread in sorted(ops, key=lambda o: (o[3], o[1], -o[2])):
        while stack and (stack[-1][2] != thread or stack[-1][1] <= ts):
            stack.pop()
        if stack:
            i = stack[-1][0]
            out[i] = (*out[i][:3], out[i][3] - dur)
        out.append((op, ts, dur, dur))
        stack.append((len(out) - 1, ts + dur, thread))
    return out


def _union_us(ops) -> float:
    """Time covered by at least one of the ops [µs] (ops on several streams or threads overlap)."""
    total, end = 0.0, float("-inf")
    for _, ts, dur, _ in sorted(ops, key=lambda o: o[1]):
        if ts + dur <= end:
            continue
        total += ts + dur - max(ts, end)
        end = ts + dur
    return total


def split(ops, scopes_of: dict[str, str], scopes, wall_s: float, ticks: int, top: int = 12) -> dict:
    """The trace's device time by part of the tick, per tick: {part: ms}, busy (the union of all
    ops), idle (wall less busy), each part's share of the wall, the ops' count, and the longest ops."""
    per_part, per_op = {}, {}
    for op, _, _, dur in ops:
        part = "copies" if op.startswith("memcpy:") else part_of(scopes_of.get(op, ""), scopes)
        per_part[part] = per_part.get(part, 0.0) + dur
        per_op[op] = per_op.get(op, 0.0) + dur
    busy_ms = _union_us(ops) / 1e3 / ticks
    wall_ms = 1e3 * wall_s / ticks
    parts = {k: v / 1e3 / ticks for k, v in sorted(per_part.items(), key=lambda kv: -kv[1])}
    longest = sorted(per_op.items(), key=lambda kv: -kv[1])[:top]
    return {
        "ticks": ticks,
        "wall_ms_per_tick": wall_ms,
        "busy_ms_per_tick": busy_ms,
        "idle_ms_per_tick": max(wall_ms - busy_ms, 0.0),
        "parts_ms_per_tick": parts,
        "parts_share_of_wall": {k: v / wall_ms for k, v in parts.items()},
        "labelled_share_of_wall": sum(v for k, v in parts.items() if k not in ("other", "copies")) / wall_ms,
        "ops_per_tick": len(ops) / ticks,
        "copies_per_tick": sum(1 for op, *_ in ops if op.startswith("memcpy:")) / ticks,
        # XLA's CUDA graphs: their kernels are not named in the trace, so their time stays "other"
        "command_buffers_ms_per_tick": sum(own for op, _, _, own in ops if op.startswith("command_buffer"))
        / 1e3
        / ticks,
        "longest_ops_ms_per_tick": [
            {"op": k, "part": part_of(scopes_of.get(k, ""), scopes), "ms": v / 1e3 / ticks} for k, v in longest
        ],
    }


def _setup(args):
    """(config, trial inputs, reset data) of the traced batch, one tick per segment."""
    import dataclasses

    import numpy as np

    from jaxsmpc import control as cl
    from jaxsmpc.bench.variants import loop_config, parse_qp_spec
    from jaxsmpc.evaluator import trial_inputs
    from jaxsmpc.physics import sim

    base = loop_config(args.loop_config, course=args.course)
    duration = (args.warm_ticks + args.ticks + 1) * base.mpc.ts
    cfg = dataclasses.replace(
        base, duration=duration, progress_every=1, mpc=dataclasses.replace(base.mpc, qp_settings=parse_qp_spec(args.qp))
    )
    b = args.batch
    cols = {
        "preset": np.array([PRESETS[i % len(PRESETS)] for i in range(b)]),
        "seed": np.arange(b),
        "start_phase": np.arange(b) / b,
        "stance_mapping": np.array([args.stance_mapping] * b),
        "course": np.array([args.course] * b),
    }
    if args.plant == "thesis":
        cols.update({k: np.full(b, v) for k, v in THESIS_PLANT.items()})
    cfg, trial, keys = trial_inputs(cfg, cols)
    prog = cl.program(cfg)
    return cfg, prog, trial, sim.reset(prog.model, keys, terrain=prog.terrain)


def main(args: argparse.Namespace) -> int:
    import tempfile

    import jax
    import jax.numpy as jnp

    from jaxsmpc import provenance
    from jaxsmpc.control.loop import TICK_SCOPES

    if args.batch < 1 or args.ticks < 1 or args.warm_ticks < 0 or args.ticks > 20:
        print("error: --batch >= 1, --ticks in 1..20, --warm-ticks >= 0", file=sys.stderr)
        return 2
    if args.read:
        saved = json.loads((Path(args.read) / "scopes.json").read_text())
        hlo = Path(args.read) / "hlo.txt.gz"
        if hlo.exists():  # the mapping again, by this code
            saved["scopes"] = hlo_scopes(gzip.decompress(hlo.read_bytes()).decode())
        ops = device_ops(read_events(args.read), saved["module"])
        res = split(ops, saved["scopes"], TICK_SCOPES, saved["wall_s"], saved["ticks"], args.top)
        _say(res, args.read)
        return 0
    cfg, prog, trial, data0 = _setup(args)
    print(
        f"bench trace: loop config {args.loop_config}, {args.course}, batch {args.batch}, {args.stance_mapping}, "
        f"plant {args.plant}, {jax.default_backend()} ({jax.devices()[0].device_kind}), {jnp.zeros(()).dtype}"
    )
    carry = prog.start(trial, data0)
    k0 = jnp.asarray(0, jnp.int32)
    t0 = time.perf_counter()
    compiled = prog.segment.lower(carry, trial, k0).compile()
    print(f"  compile {time.perf_counter() - t0:.1f} s (one tick per segment)")
    text = compiled.as_text() or ""
    scopes_of = hlo_scopes(text)
    module = module_name(text)
    t0 = time.perf_counter()
    for k in range(args.warm_ticks):
        carry, _ = compiled(carry, trial, jnp.asarray(k, jnp.int32))
    jax.block_until_ready(carry)
    warm_s = time.perf_counter() - t0
    folder = args.out or tempfile.mkdtemp(prefix="jaxsmpc-trace-")
    with jax.profiler.trace(folder):
        t0 = time.perf_counter()
        for k in range(args.warm_ticks, args.warm_ticks + args.ticks):
            carry, rows = compiled(carry, trial, jnp.asarray(k, jnp.int32))
        jax.block_until_ready((carry, rows))
        wall_s = time.perf_counter() - t0
    doc = {"module": module, "wall_s": wall_s, "ticks": args.ticks, "scopes": scopes_of}
    (Path(folder) / "scopes.json").write_text(json.dumps(doc))
    (Path(folder) / "hlo.txt.gz").write_bytes(gzip.compress(text.encode()))
    ops = device_ops(read_events(folder), module)
    if not ops:
        print(f"error: the trace under {folder} holds no op of module {module!r}", file=sys.stderr)
        return 1
    res = split(ops, scopes_of, TICK_SCOPES, wall_s, args.ticks, args.top)
    res["warm_ms_per_tick"] = 1e3 * warm_s / max(args.warm_ticks, 1)
    print(f"  {args.warm_ticks} ticks untraced at {res['warm_ms_per_tick']:.1f} ms per tick")
    _say(res, folder)
    if args.json:
        from jaxsmpc.evaluator import results

        doc = {"bench": "trace", **vars(args), "trace_folder": folder, "split": res}
        doc["provenance"] = provenance.provenance()
        results.write_text(args.json, json.dumps(doc, indent=1, default=str))
    return 0


def _say(res: dict, folder) -> None:
    print(
        f"  traced {res['ticks']} tick(s): {res['wall_ms_per_tick']:.1f} ms per tick, device busy "
        f"{res['busy_ms_per_tick']:.1f} ms, idle {res['idle_ms_per_tick']:.1f} ms; {res['ops_per_tick']:.0f} ops and "
        f"{res['copies_per_tick']:.0f} copies per tick"
    )
    for part, ms in res["parts_ms_per_tick"].items():
        print(f"    {part:8s} {ms:9.2f} ms  {100 * res['parts_share_of_wall'][part]:5.1f} % of the wall")
    print(f"  the labelled parts cover {100 * res['labelled_share_of_wall']:.1f} % of the wall; longest ops:")
    graphs = res.get("command_buffers_ms_per_tick", 0.0)
    if graphs > 0.05 * res["wall_ms_per_tick"]:
        print(
            f"  ({graphs:.1f} ms per tick ran in XLA's command buffers, whose kernels the trace does not name: "
            "for the split, run again with XLA_FLAGS=--xla_gpu_enable_command_buffer= )"
        )
    for row in res["longest_ops_ms_per_tick"]:
        print(f"    {row['ms']:9.3f} ms  {row['part']:8s} {row['op']}")
    print(f"  trace: {folder}")
