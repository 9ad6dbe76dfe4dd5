"""What the closed loop returns: a `TickLog` (one row per MPC tick, Ts = 40 ms, per trial) and
each trial's `Outcome`. `jaxsmpc.evaluator.metrics` reduces a `TickLog` to the per-trial metrics
of Tables 2-6 of the thesis."""

from __future__ import annotations

import enum
from typing import NamedTuple

import jax


class Outcome(enum.IntEnum):
    """How a trial ended (one integer per trial)."""

    TIMEOUT = 0  # ran to its time limit without reaching the goal line
    GOAL = 1  # CoM crossed the goal line
    FALL = 2  # trunk contact, trunk height / attitude out of range (or a shin touch without shin collisions)
    NON_FINITE = 3  # NaN or inf in the state


class TickLog(NamedTuple):
    """Per-MPC-tick log of a batch of trials. Shapes: B trials, T ticks.

    All world-frame quantities; Euler angles are ZYX (roll, pitch, yaw) as in eq 39-40.
    """

    valid: jax.Array  # (B, T) bool: tick happened before the trial ended
    omega: jax.Array  # (B, T, 3) the robot's angular velocity ω_k (world; ground truth)
    omega_pred: jax.Array  # (B, T, 3) ω_{k|k-1} predicted at the previous tick (eq 87); NaN at k=0
    omega_ref: jax.Array  # (B, T, 3) ω_d (zero in the thesis, eq 33)
    theta: jax.Array  # (B, T, 3) measured Θ
    theta_ref: jax.Array  # (B, T, 3) Θ_d[k|k-1]: the reference for tick k set at tick k-1; NaN at k=0
    pos: jax.Array  # (B, T, 3) measured CoM position r
    pos_ref: jax.Array  # (B, T, 3) r_d[k|k-1], as theta_ref
    vel: jax.Array  # (B, T, 3) measured CoM velocity ṙ
    vel_ref: jax.Array  # (B, T, 3) ṙ_d[k|k-1], as theta_ref
    ldot: jax.Array  # (B, T, 3) L̇ = Σ p_i × F_i of the applied first-step GRFs (eq 72)
    cost: jax.Array  # (B, T) optimal QP objective ½xᵀPx + qᵀx (J_c of Table 6)
    qp_status: jax.Array  # (B, T) int, jaxsmpc.qp.Status
    qp_iters: jax.Array  # (B, T) int ADMM iterations
    qp_path: jax.Array  # (B, T) int, jaxsmpc.mpc path taken (nominal / tightened / softened / fallback)
    omega_lo: jax.Array  # (B, 2) [ω_x,min, ω_y,min] of the trial (eq 65-66)
    omega_hi: jax.Array  # (B, 2) [ω_x,max, ω_y,max]
    outcome: jax.Array  # (B,) int, Outcome
    outcome_time: jax.Array  # (B,) seconds since start at which the outcome happened
    distance: jax.Array  # (B,) forward distance travelled by the CoM [m]
    # (B, T) int: leg-control steps of the tick whose trunk-controller QP (eq 59) failed, so the
    # stance legs fell back to the Jacobian-transpose torques; 0 for 'jt' trials; None = all 0
    tc_fallback: jax.Array | None = None
    # (B, T, 4) bool: the shin of leg LF, RF, LH, RH touched the terrain in the tick; None = never
    shin_contact: jax.Array | None = None
    # (B, T, 12) the reference in use at the tick, at the tick's own time: with
    # LoopConfig.reference_hold, the reference built at the latest stance change (the quantity the
    # thesis's Tables 4-5 track); without it, eq 29-31 at Δt = 0 (the measured r itself); None = absent
    ref_now: jax.Array | None = None
    # (B, T, 3) the ω the controller measured: ω plus the estimator error, if any; None = ω itself
    omega_meas: jax.Array | None = None
    # (B, T, 3) L̇ of the plant's ground forces: Σ (p_c − c) × f_c over the foot contacts about the
    # whole-body CoM, at the end of each leg-control step of the tick, averaged over them; None = absent
    ldot_meas: jax.Array | None = None


class RowLog(NamedTuple):
    """One tick's share of a `TickLog` (leading axis B): its per-tick fields, in `TickLog`'s order;
    the loop's tick returns it in its `jaxsmpc.control.loop.TickRow`, and the per-trial fields
    (bounds, outcome, distance) are set once when the batch ends."""

    valid: jax.Array
    omega: jax.Array
    omega_pred: jax.Array
    omega_ref: jax.Array
    theta: jax.Array
    theta_ref: jax.Array
    pos: jax.Array
    pos_ref: jax.Array
    vel: jax.Array
    vel_ref: jax.Array
    ldot: jax.Array
    cost: jax.Array
    qp_status: jax.Array
    qp_iters: jax.Array
    qp_path: jax.Array
    tc_fallback: jax.Array
    shin_contact: jax.Array
    ref_now: jax.Array
    omega_meas: jax.Array
    ldot_meas: jax.Array


ROW_FIELDS = RowLog._fields
