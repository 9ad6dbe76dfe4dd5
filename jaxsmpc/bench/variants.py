"""The variant specs of `jaxsmpc bench closed-loop` (and `bench trunk`): ``--qp``, ``--trunk``,
``--legs`` and ``--sim`` strings turned into the settings dataclasses they name, each value read by
the type of the field it sets; a bad field or value exits naming it."""

from __future__ import annotations

import numpy as np

from jaxsmpc.presets import PRESETS


def loop_config(name: str, **kw):
    """The `LoopConfig` a bench's ``--loop-config`` names: 'default' (the dataclass's defaults) or a
    named loop configuration (`control.named_loop`), with ``kw`` (course, duration, ...)."""
    from jaxsmpc import control as cl

    return cl.LoopConfig(**kw) if name == "default" else cl.named_loop(name, **kw)


def parse_qp_spec(spec: str):
    """`control.LOOP_QP` with the overrides of a ``--qp`` spec: 'loop', 'fast' for
    `control.FAST_QP`, 'field=value,...' over LOOP_QP, or 'loop,field=value,...' /
    'fast,field=value,...' over the one named first.

    Values are read by the type of the field's default (int, float, bool, str, or None); a bad
    field or value raises SystemExit naming it, before anything is compiled."""
    from jaxsmpc import control as cl

    head, _, rest = spec.strip().partition(",")
    bases = {"loop": cl.LOOP_QP, "fast": cl.FAST_QP}
    base = bases.get(head.strip(), cl.LOOP_QP)
    return with_overrides("--qp", spec, base, rest if head.strip() in bases else spec)


def parse_trunk_spec(spec: str, base):
    """The trunk controller's `TrunkParams` ``base`` with the overrides of a ``--trunk`` spec:
    'default', or 'field=value,...' of TrunkParams, with 'qp.field=value' for its QP's
    `jaxsmpc.qp.Settings` (e.g. warm_start=true,qp.max_iter=200)."""
    import dataclasses

    items = [] if spec.strip() in ("", "default") else spec.split(",")
    mine = ",".join(i for i in items if not i.strip().startswith("qp."))
    qp_items = ",".join(i.strip()[3:] for i in items if i.strip().startswith("qp."))
    base = dataclasses.replace(base, qp=with_overrides("--trunk", spec, base.qp, qp_items))
    return with_overrides("--trunk", spec, base, mine)


def with_overrides(flag: str, spec: str, base, overrides: str):
    """``base`` (a dataclass) with 'field=value,...' applied, each value read by the type of the
    field's current value; a bad field or value raises SystemExit naming it."""
    import dataclasses

    if overrides.strip() == "":
        return base
    fields = {f.name for f in dataclasses.fields(base) if not dataclasses.is_dataclass(getattr(base, f.name))}
    kw = {}
    for item in overrides.split(","):
        key, eq, val = item.partition("=")
        key, val = key.strip(), val.strip()
        if not eq or key not in fields:
            raise SystemExit(
                f"{flag} {spec!r}: {item!r} is not field=value with a field of "
                f"{type(base).__name__} ({', '.join(sorted(fields))})"
            )
        cur = getattr(base, key)
        try:
            if val.lower() == "none":
                v = None
            elif isinstance(cur, bool) or key == "residual_rhs":
                if val.lower() not in ("true", "false"):
                    raise ValueError(val)
                v = val.lower() == "true"
            elif isinstance(cur, int):
                v = int(val)
            elif isinstance(cur, float) or cur is None:
                v = float(val)
            elif isinstance(cur, tuple):
                raise ValueError(val)
            else:
                v = val
        except ValueError:
            raise SystemExit(f"{flag} {spec!r}: {key} = {val!r} is not a valid {type(cur).__name__}") from None
        kw[key] = v
    try:
        return dataclasses.replace(base, **kw)
    except ValueError as e:
        raise SystemExit(f"{flag} {spec!r}: {e}") from None


def preset_mix(b: int, course: str) -> dict:
    """Trial columns of ``b`` trials on ``course``, the six presets in turn (the benchmarks' batch)."""
    from jaxsmpc.cli.course import course_settings

    cols = course_settings(list(PRESETS), max(1, -(-b // len(PRESETS))), course)
    return {k: np.asarray(v)[:b] for k, v in cols.items()}
