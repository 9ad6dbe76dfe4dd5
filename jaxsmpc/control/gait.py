"""Trot gait timing: leg phases, contact sequence over the MPC horizon, swing progress (eq 27-28).

A leg's phase φ_i ∈ [0, 1) runs at the step frequency f_step; the leg is in stance for
φ_i < D_f and in swing for φ_i ≥ D_f (Table 1: trot, D_f = 0.65, f_step = 1.4 Hz). A trot moves the
diagonal pairs (LF, RH) and (RF, LH) together, half a cycle apart. Legs are ordered LF, RF, LH, RH.

Everything here is a pure function of the time since the start command and the per-trial start
phase, so it batches with `vmap` and needs no state.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class GaitParams:
    """Static gait parameters (Table 1). ``offsets`` are the per-leg phase offsets (LF, RF, LH, RH)."""

    duty_factor: float = 0.65
    step_frequency: float = 1.4
    offsets: tuple[float, float, float, float] = (0.0, 0.5, 0.5, 0.0)

    def __post_init__(self):
        if not 0.5 <= self.duty_factor < 1.0:
            raise ValueError(f"duty_factor must be in [0.5, 1), got {self.duty_factor}")
        if not 0.0 < self.step_frequency <= 5.0:
            raise ValueError(f"step_frequency must be in (0, 5] Hz, got {self.step_frequency}")
        if len(self.offsets) != 4 or not all(0.0 <= o < 1.0 for o in self.offsets):
            raise ValueError(f"offsets must be four phases in [0, 1), got {self.offsets}")

    @property
    def period(self) -> float:
        """Gait cycle duration 1 / f_step [s]."""
        return 1.0 / self.step_frequency

    @property
    def stance_time(self) -> float:
        """Stance duration D_f / f_step [s]."""
        return self.duty_factor / self.step_frequency

    @property
    def swing_time(self) -> float:
        """Swing duration (1 - D_f) / f_step [s] (the first term of eq 27)."""
        return (1.0 - self.duty_factor) / self.step_frequency


def leg_phases(gait: GaitParams, t, start_phase):
    """Per-leg gait phase φ_i ∈ [0, 1) at time ``t`` [s] after the start command.

    ``t``: scalar or (...,) array; ``start_phase``: scalar in [0, 1). Returns (..., 4).
    """
    t = jnp.asarray(t)
    phi = jnp.asarray(start_phase)[..., None] + t[..., None] * gait.step_frequency
    phi = phi + jnp.asarray(gait.offsets)
    return jnp.mod(phi, 1.0)


def in_stance(gait: GaitParams, phase):
    """Contact flag of the gait schedule: True while φ_i < D_f. Same shape as ``phase``."""
    return phase < gait.duty_factor


def swing_progress(gait: GaitParams, phase):
    """Normalised swing progress s ∈ [0, 1] (0 at lift-off, 1 at touchdown); 0 in stance."""
    s = (phase - gait.duty_factor) / (1.0 - gait.duty_factor)
    return jnp.clip(jnp.where(in_stance(gait, phase), 0.0, s), 0.0, 1.0)


def remaining_swing_time(gait: GaitParams, phase):
    """Δt_i = (1 - D_f)/f_step - t_sw,i (eq 27); zero for a leg in stance."""
    return gait.swing_time * (1.0 - swing_progress(gait, phase)) * (~in_stance(gait, phase))


def time_to_touchdown(gait: GaitParams, phase):
    """Time [s] until each leg's next touchdown (the Δt[n] of eq 28 for the leg's next landing).

    A leg in swing lands after its remaining swing time (eq 27); a leg in stance lands after the rest
    of its stance plus one full swing.
    """
    swinging = ~in_stance(gait, phase)
    in_swing = (1.0 - phase) / gait.step_frequency
    in_st = (gait.duty_factor - phase) / gait.step_frequency + gait.swing_time
    return jnp.where(swinging, in_swing, in_st)


def time_to_liftoff(gait: GaitParams, phase):
    """Time [s] until each leg's next lift-off."""
    dt = (gait.duty_factor - phase) / gait.step_frequency
    return jnp.where(dt > 0.0, dt, dt + gait.period)


def start_hold(gait: GaitParams, start_phase):
    """Per-leg time [s] until which a leg that would start mid-swing stays in stance (4,) (0 for the others).

    A trial starts from a standing pose with every foot on the ground; a leg whose phase at t = 0 is
    in swing would have to jump to the middle of its swing trajectory, so it stays on the ground
    until its scheduled touchdown and joins the gait there (its first swing is skipped)
    (why: docs/design.md#start_hold).
    """
    phase = leg_phases(gait, 0.0, start_phase)
    return jnp.where(in_stance(gait, phase), 0.0, (1.0 - phase) / gait.step_frequency)


def schedule(gait: GaitParams, t, start_phase, hold=None):
    """(phase, stance, swing progress, time to touchdown), each (..., 4), with the start hold.

    ``hold``: `start_hold` of the trial (None: no hold). A held leg is in stance, with progress 0,
    and lands next one full cycle after its hold ends.
    """
    phase = leg_phases(gait, t, start_phase)
    stance = in_stance(gait, phase)
    s = swing_progress(gait, phase)
    td = time_to_touchdown(gait, phase)
    if hold is not None:
        held = jnp.asarray(t)[..., None] < hold
        stance = stance | held
        s = jnp.where(held, 0.0, s)
        td = jnp.where(held, hold - jnp.asarray(t)[..., None] + gait.period, td)
    return phase, stance, s, td


def contact_sequence(
    gait: GaitParams, t, start_phase, horizon: int, ts: float, whole_interval: bool = False, hold=None
):
    """Contact sequence over the MPC horizon, sampled (ZOH) at ``t + k Ts``, k = 0..N-1 (eq 28, 52).

    Returns (horizon, 4) bool: True where leg i is scheduled in stance during interval k. With
    ``whole_interval`` a leg counts as in contact for interval k only if it is in stance at both
    ends of it, [t + k Ts, t + (k+1) Ts) (requires Ts < swing time): the MPC then never plans force
    on a foot that lifts off or has not yet landed within the interval. ``hold``: `start_hold`.
    """
    tk = jnp.asarray(t) + ts * jnp.arange(horizon)

    def at(tt):
        c = in_stance(gait, leg_phases(gait, tt, start_phase))
        return c if hold is None else c | (tt[:, None] < hold)

    c = at(tk)
    if whole_interval:
        c = c & at(tk + ts * (1.0 - 1e-6))
    return c


def stance_changes(gait: GaitParams, t, start_phase, cycles: int = 2):
    """Times and kinds of the stance changes over ``cycles`` gait cycles ahead (§3.4.4).

    Returns ``(dt, touchdown)``, each (cycles * 8,) sorted by time: dt[n] the time from ``t`` to
    change n, touchdown[n] True for a touchdown, False for a lift-off. With two cycles this gives the
    16 stance changes of the thesis. (The diagonal pairs of a trot change together, so changes come
    in simultaneous pairs.)
    """
    phase = leg_phases(gait, jnp.asarray(t), start_phase)
    td = time_to_touchdown(gait, phase)
    lo = time_to_liftoff(gait, phase)
    k = jnp.arange(cycles)[:, None] * gait.period
    dt = jnp.concatenate([(td[None, :] + k).ravel(), (lo[None, :] + k).ravel()])
    kind = jnp.concatenate([jnp.ones(4 * cycles, bool), jnp.zeros(4 * cycles, bool)])
    order = jnp.argsort(dt)
    return dt[order], kind[order]
