"""The closed loop's scan over ticks, whole (`rollout`) or in host-driven segments
(`segment_program`, `run_in_segments`: a progress line between segments, and no host callback
inside a compiled program, so each piece can be cached and saved), and the progress line itself."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx

from jaxsmpc.control.config import LoopConfig
from jaxsmpc.control.tick import Trial


def _skip_row(row_shape):
    """The row of a tick that does not run (every trial ended, or past the last tick): invalid."""
    row = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), row_shape)
    log = row.log._replace(valid=jnp.zeros_like(row.log.valid), omega_pred=jnp.full_like(row.log.omega_pred, jnp.nan))
    return row._replace(log=log)


def rollout(tick, carry, trial, ticks):
    """Scan ``tick`` over the ticks; once every trial of the batch has ended, the remaining ticks
    skip the controller and the physics (a batch-level `lax.cond`) and log invalid rows."""
    _, row_shape = jax.eval_shape(tick, carry, trial)

    def body(c, _):
        return jax.lax.cond(jnp.all(c.done), lambda cc: (cc, _skip_row(row_shape)), lambda cc: tick(cc, trial), c)

    return jax.lax.scan(body, carry, None, length=ticks)


def segment_program(tick, ticks: int, every: int):
    """``jit(segment(carry, trial, k0))`` → (carry, rows): `rollout`'s scan over the ``every`` ticks
    k0, k0 + 1, …; a tick at or past ``ticks`` is skipped like a tick after every trial ended, so
    one compiled program serves every segment, the last (partial) one included."""

    def segment(carry, trial, k0):
        _, row_shape = jax.eval_shape(tick, carry, trial)

        def body(c, k):
            return jax.lax.cond(
                jnp.all(c.done) | (k >= ticks), lambda cc: (cc, _skip_row(row_shape)), lambda cc: tick(cc, trial), c
            )

        return jax.lax.scan(body, carry, k0 + jnp.arange(every, dtype=jnp.int32))

    return jax.jit(segment)


def run_in_segments(prog, cfg: LoopConfig, trial: Trial, data0: mjx.Data, say=None, call=None):
    """``prog.run(trial, data0)`` (``prog`` a `jaxsmpc.control.loop.Program`) driven from the host
    in segments of ``cfg.progress_every`` ticks, with ``say(k, ended, batch)`` (default: a
    `ProgressLine` on stderr) after each segment. ``call(carry, trial, k0)`` runs one segment
    (default ``prog.segment``; the sweep passes the saved program's). The rows are those of
    ``prog.run``: the same tick, scanned in pieces."""
    ticks, every = cfg.ticks, cfg.progress_every if cfg.progress_every > 0 else cfg.ticks
    say = ProgressLine(ticks) if say is None else say
    call = prog.segment if call is None else call
    carry = prog.start(trial, data0)
    batch = int(trial.speed.shape[0])
    parts = []
    for k0 in range(0, ticks, every):
        carry, rows = call(carry, trial, jnp.asarray(k0, jnp.int32))
        parts.append(rows)
        say(min(k0 + every, ticks), int(jnp.sum(carry.done)), batch)  # waits for the segment
    rows = jax.tree.map(lambda *a: jnp.concatenate(a, axis=0)[:ticks], *parts)
    return prog.finish(trial, carry, rows)


class ProgressLine:
    """Host side of the loop's progress: "tick k/T, n of B trials ended, elapsed, ETA" on stderr,
    one line updated in place on a terminal, plain lines in a log. The clock starts at the first
    line (the first segment, which also paid for compiling, gives no rate); the ETA is the rate of
    the segments since then."""

    def __init__(self, ticks: int):
        self.ticks, self.t0, self.k0 = ticks, None, 0

    def __call__(self, k, ended, batch):
        import sys
        import time

        k, ended, batch = int(k), int(ended), int(batch)
        now = time.perf_counter()
        if self.t0 is None:
            self.t0, self.k0 = now, k
        if k <= 0:
            return
        left = (now - self.t0) / (k - self.k0) * (self.ticks - k) if k > self.k0 else None
        line = (
            f"    tick {k}/{self.ticks} ({100 * k / self.ticks:.0f} %), {ended} of {batch} trials ended, "
            f"{now - self.t0:.0f} s" + ("" if left is None else f", ~{left:.0f} s left")
        )
        tty = sys.stderr.isatty()
        sys.stderr.write(("\r" + line + ("\n" if k >= self.ticks else "")) if tty else line + "\n")
        sys.stderr.flush()
