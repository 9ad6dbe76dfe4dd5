"""Where a study folder stands: which chunks are done (and by which host, device and code), which
are missing, torn or quarantined, and whether it is complete — what a scheduler's follow-up job
waits on (`jaxsmpc status DIR && jaxsmpc report DIR`; docs/cluster.md).

It reads only config.json (the study's chunk list and the code of its latest start) and the parts'
own metadata (`results.part_meta`): no JAX program, no MuJoCo."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from jaxsmpc import provenance
from jaxsmpc.evaluator import results


@dataclass
class StudyStatus:
    """A study folder's chunks by state; ``parts``: chunk → its part's provenance (host, device, code)."""

    folder: Path
    chunks: list[str]
    done: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    torn: dict[str, str] = field(default_factory=dict)
    quarantined: list[Path] = field(default_factory=list)
    parts: dict[str, dict | None] = field(default_factory=dict)
    codes: list[dict] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return bool(self.chunks) and not self.missing and not self.torn

    @property
    def mixed_code(self) -> bool:
        return len(self.codes) > 1


def study_status(folder: str | Path) -> StudyStatus:
    """The status of one study folder (FileNotFoundError without a config.json)."""
    folder = Path(folder)
    cfg = results.load_config(folder)
    chunks = list(cfg.get("chunks", []))
    st = StudyStatus(folder, chunks, quarantined=results.quarantined(folder))
    bad = {p.stem: why for p, why in results.corrupt_parts(folder).items() if p.parent.name == results.TRIALS_DIR}
    done = results.completed_chunks(folder)
    for c in chunks:
        if c in bad:
            st.torn[c] = bad[c]
        elif c in done:
            st.done.append(c)
            st.parts[c] = results.part_meta(results.chunk_path(folder, c))
        else:
            st.missing.append(c)
    for meta in st.parts.values():
        code = (meta or {}).get("code")
        if code is not None and not any(provenance.same_code(code, k) for k in st.codes):
            st.codes.append(code)
    return st


def describe(st: StudyStatus, verbose: bool = False) -> str:
    """A few lines for a terminal or a job log."""
    head = "complete" if st.complete else "INCOMPLETE"
    lines = [
        f"{st.folder}: {head}: {len(st.done)} of {len(st.chunks)} chunk(s) done, {len(st.missing)} missing, "
        f"{len(st.torn)} torn, {len(st.quarantined)} quarantined part(s)"
    ]
    hosts: dict[tuple, int] = {}
    for meta in st.parts.values():
        key = ((meta or {}).get("host"), (meta or {}).get("device"))
        hosts[key] = hosts.get(key, 0) + 1
    for (host, device), k in sorted(hosts.items(), key=lambda x: str(x)):
        lines.append(f"  {k} chunk(s) by {host or 'unknown host'} on {device or 'unknown device'}")
    if st.mixed_code:
        lines.append(
            "  WARNING: the parts come from different code: " + "; ".join(provenance.code_text(c) for c in st.codes)
        )
    elif st.codes:
        lines.append(f"  code: {provenance.code_text(st.codes[0])}")
    if st.missing:
        lines.append(
            "  missing: "
            + ", ".join(st.missing[: None if verbose else 8])
            + ("" if verbose or len(st.missing) <= 8 else f" … (+{len(st.missing) - 8})")
        )
    for c, why in st.torn.items():
        lines.append(f"  torn: {c} ({why}); `jaxsmpc sweep FILE --resume` quarantines it and runs it again")
    if st.quarantined:
        lines.append(f"  quarantined (outside the dataset): {st.folder / results.QUARANTINE_DIR}")
    if verbose:
        for c, meta in st.parts.items():
            m = meta or {}
            lines.append(f"  {c}: {m.get('host')} {m.get('device')} shard {m.get('shard')}")
    return "\n".join(lines)


def status_dict(st: StudyStatus) -> dict[str, Any]:
    """The status as JSON-ready data (``jaxsmpc status --json``)."""
    return {
        "folder": str(st.folder),
        "complete": st.complete,
        "chunks": len(st.chunks),
        "done": st.done,
        "missing": st.missing,
        "torn": st.torn,
        "quarantined": [str(p) for p in st.quarantined],
        "mixed_code": st.mixed_code,
        "parts": st.parts,
    }
