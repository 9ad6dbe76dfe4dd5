"""Per-trial metrics of a batch of closed-loop trials (thesis §5.2, Tables 2-6), computed on device.

`trial_metrics(log)` reduces a `jaxsmpc.control.logs.TickLog` of B trials × T MPC ticks to a dict of
per-trial arrays (leading axis B). It is jittable and works on any batch size: every reduction is a
masked sum over the tick axis, so ticks with ``valid=False`` (after a trial ended) and non-finite
samples are left out, and a trial that failed (fall, NaN, infeasible QP) never affects another.

Definitions (index k runs over the valid MPC ticks of one trial, n = their number):

- Table 2, violation counts: ``n_viol_wx_max = #{k : ω_x,k > ω_x,max}``, ``n_viol_wx_min =
  #{k : ω_x,k < ω_x,min}``, and the same for ω_y, with ω the *measured* angular velocity at the MPC
  tick and the bounds of the trial (``TickLog.omega_lo/omega_hi``, eq 65-66, 83-84). Counted for
  every controller, also those that do not impose the bounds (MPC, MPC-L), as in the thesis.
- Table 3, ``rms_ldot_{x,y,z} = sqrt(mean_k L̇_k²)`` per axis, L̇ of the applied GRFs (eq 72); the
  thesis's φ, θ, ψ columns are x, y, z here. ``rms_ldot_meas_{x,y,z}`` the same of the plant's
  ground forces (`TickLog.ldot_meas`: their moment about the whole-body CoM, averaged over the
  tick's leg-control steps; NaN when not logged): what the robot got, beside what the MPC asked.
- Tables 4-5, RMS tracking errors ``rms_<q>_{x,y,z} = sqrt(mean_k (q_k − q_d,k)²)`` for q = omega
  (ω vs ω_d), theta (Θ vs Θ_d; x, y, z = roll φ, pitch θ, yaw ψ; the difference is wrapped to
  (−π, π]), vel (ṙ vs ṙ_d) and pos (r vs r_d). The reference of tick k is the one the controller
  set for it at tick k−1 (x_d at Δt = Ts, eq 29-33): eq 29 and 31 restart Θ_d and r_d from the
  measured ψ and r at every tick, so a reference from the same tick would make the yaw error
  identically zero. With this definition the yaw error is the heading drift over one tick,
  RMS ≈ Ts·RMS(ω_z), which is what the thesis's Table 4 shows (0.9e-3 rad against 24.8e-3 rad/s
  × 40 ms = 1.0e-3). The first tick has no reference and is left out.
- Table 6, ``cost_mean = J_c = mean_k J_k`` with J_k = ½x*ᵀPx* + qᵀx* the optimal value of the
  condensed QP at tick k (the constant term of the quadratic cost is not included). The thesis does
  not define J_c; its values (≈ −2582 for all six controllers, σ ≈ 1) are negative, which only the
  constant-free QP objective can be, so this is the same quantity averaged over the ticks of a
  trial. Numbers compare with the thesis only insofar as the QP is scaled the same (Q, R, R_L of
  eq 86, N = 12, Ts = 40 ms, SI units). ``cost_sum`` is the sum over ticks. Ticks whose objective
  is not finite (the MPC reports NaN when the QP failed) are left out of both and counted in
  ``n_cost_nonfinite``.
- QP statistics: ``qp_iters_mean``, ``qp_iters_max`` over valid ticks; ``qp_status_<NAME>`` the
  number of valid ticks ending in each `jaxsmpc.qp.Status`; ``qp_path_<name>`` the number of
  valid ticks that took each MPC path (nominal, tightened, softened, fallback);
  ``trunk_qp_fallbacks`` the number of 250 Hz leg-control steps whose trunk-controller QP (eq 59,
  stance_mapping 'wbc') failed, so the stance legs used the Jacobian-transpose torques.
- Shin strikes: ``n_shin_strikes`` the number of times a shin (knee to foot) starts touching the
  terrain (a leg's shin in contact in a tick and not in the tick before, summed over the legs);
  ``shin_contact_ticks`` the ticks in which any shin touches. The shins collide
  (`jaxsmpc.physics.sim.SimConfig.shin_collisions`), so a strike is a disturbance, not a fall.
- Attribution of the violations to steps of the attitude reference: ``n_ref_steps`` the ticks k
  where |φ_d,k − φ_d,k−1| or |θ_d,k − θ_d,k−1| exceeds the trial's ``ref_step`` [rad] (Θ_d[k|k−1]
  as in Tables 4-5); ``ticks_after_step`` the ticks within `REF_WINDOW` (0.2 s, 5 ticks at Ts = 40
  ms) after a step (the step's own tick included); ``n_viol_wx_max_after_step`` and
  ``n_viol_after_step`` (the four counts of Table 2 together) the violations on those ticks, and
  ``share_viol_after_step`` their share of all four counts (NaN without violations): near 1, the
  violations answer steps that the MPC saw coming in its reference, not unforeseen disturbances.
- The prediction error of eq 87 per trial, e_k = ω_k − ω_{k|k−1} with the ω the controller
  measured (`TickLog.omega_meas`): ``pred_err_var_{x,y,z}`` its sample variance (ddof 1; eq 88's
  Σw_trial of this trial), ``pred_err_lag1_{x,y,z}`` its lag-1 autocorrelation (0 for a white
  error) and ``dw_slope_{x,y,z}`` the least-squares slope (through 0) of the actual change
  ω_k − ω_{k−1} on the predicted one ω_{k|k−1} − ω_{k−1} (1: the model's predicted changes come true).
- ``n_ticks`` valid ticks, ``outcome`` (`jaxsmpc.control.logs.Outcome`), ``outcome_time`` [s],
  ``distance`` forward CoM distance [m].

The computation time per tick (Table 6's t_c) is not a property of the log: the sweep measures it
on the host per batch and adds it as a column (``tc_ms``, see `jaxsmpc.evaluator.sweep`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxsmpc import mpc, qp
from jaxsmpc.control.logs import TickLog

AXES = ("x", "y", "z")


QP_STATUS = qp.Status
QP_PATHS = tuple(m.name.lower() for m in sorted(mpc.SolvePath, key=int))  # index = code in TickLog.qp_path

# Columns of the four violation counts, in the order of Table 2.
VIOLATION_COLUMNS = ("n_viol_wx_max", "n_viol_wx_min", "n_viol_wy_max", "n_viol_wy_min")
REF_STEP = 0.05  # rad per tick: default threshold of an attitude-reference step (the ref_step setting)
REF_WINDOW = 5  # ticks after a step (0.2 s at Ts = 40 ms) whose violations are attributed to it
ATTRIBUTION_COLUMNS = ("n_ref_steps", "ticks_after_step", "n_viol_wx_max_after_step", "n_viol_after_step",
                       "share_viol_after_step")


def _masked_rms(err: jax.Array, valid: jax.Array) -> jax.Array:
    """RMS over ticks of err (T, 3) where valid (T,) and err is finite; NaN if no tick counts."""
    m = valid[:, None] & jnp.isfinite(err)
    n = jnp.sum(m, axis=0)
    s = jnp.sum(jnp.where(m, err, 0.0) ** 2, axis=0)
    return jnp.where(n > 0, jnp.sqrt(s / jnp.maximum(n, 1)), jnp.nan)


def _wrap_angle(a: jax.Array) -> jax.Array:
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def reference_steps(theta_ref: jax.Array, valid: jax.Array, threshold) -> tuple[jax.Array, jax.Array]:
    """(steps (T,), after (T,)) of one trial: the ticks where the roll or pitch reference Θ_d[k|k−1]
    jumps by more than ``threshold`` [rad] from the tick before, and the ticks within `REF_WINDOW`
    ticks after such a step."""
    d = jnp.abs(theta_ref[1:, 0:2] - theta_ref[:-1, 0:2])
    ok = valid[1:] & valid[:-1] & jnp.all(jnp.isfinite(d), axis=1)
    steps = jnp.concatenate([jnp.zeros(1, bool), ok & (jnp.max(jnp.where(jnp.isfinite(d), d, 0.0), axis=1) > threshold)])
    after = steps
    for j in range(1, min(REF_WINDOW, steps.shape[0] - 1) + 1):
        after = after | jnp.concatenate([jnp.zeros(j, bool), steps[:-j]])
    return steps, after & valid


def _prediction_error(log: TickLog, valid: jax.Array) -> dict[str, jax.Array]:
    """Eq 87's error of one trial: variance, lag-1 autocorrelation, actual-on-predicted Δω slope."""
    w = log.omega if log.omega_meas is None else log.omega_meas
    e = w - log.omega_pred
    m = valid[:, None] & jnp.isfinite(e)
    n = jnp.sum(m, axis=0)
    ez = jnp.where(m, e, 0.0)
    mean = jnp.sum(ez, axis=0) / jnp.maximum(n, 1)
    dev = jnp.where(m, e - mean, 0.0)
    var = jnp.where(n > 1, jnp.sum(dev**2, axis=0) / jnp.maximum(n - 1, 1), jnp.nan)
    pair = m[1:] & m[:-1]
    a, b = jnp.where(pair, dev[1:], 0.0), jnp.where(pair, dev[:-1], 0.0)
    den = jnp.sqrt(jnp.sum(a * a, axis=0) * jnp.sum(b * b, axis=0))
    lag1 = jnp.where(den > 0, jnp.sum(a * b, axis=0) / jnp.where(den > 0, den, 1.0), jnp.nan)
    act = jnp.where(pair, w[1:] - w[:-1], 0.0)
    pred = jnp.where(pair, log.omega_pred[1:] - w[:-1], 0.0)
    pp = jnp.sum(pred * pred, axis=0)
    slope = jnp.where(pp > 0, jnp.sum(act * pred, axis=0) / jnp.where(pp > 0, pp, 1.0), jnp.nan)
    out = {}
    for i, ax in enumerate(AXES):
        out[f"pred_err_var_{ax}"], out[f"pred_err_lag1_{ax}"], out[f"dw_slope_{ax}"] = var[i], lag1[i], slope[i]
    return out


def _one_trial(log: TickLog, ref_step=REF_STEP) -> dict[str, jax.Array]:
    """Metrics of one trial: every field of `log` without its batch axis."""
    valid = log.valid.astype(bool)
    out: dict[str, jax.Array] = {}

    # Table 2: ticks at which the measured ω is outside the trial's bounds.
    wx, wy = log.omega[:, 0], log.omega[:, 1]
    lo, hi = log.omega_lo, log.omega_hi
    hits = (wx > hi[0], wx < lo[0], wy > hi[1], wy < lo[1])
    for name, hit in zip(VIOLATION_COLUMNS, hits, strict=True):
        out[name] = jnp.sum(valid & hit)

    # which of them follow a step of the attitude reference
    steps, after = reference_steps(log.theta_ref, valid, ref_step)
    total = sum(out[c] for c in VIOLATION_COLUMNS)
    out["n_ref_steps"] = jnp.sum(steps)
    out["ticks_after_step"] = jnp.sum(after)
    out["n_viol_wx_max_after_step"] = jnp.sum(after & hits[0])
    out["n_viol_after_step"] = sum(jnp.sum(after & h) for h in hits)
    out["share_viol_after_step"] = jnp.where(total > 0, out["n_viol_after_step"] / jnp.maximum(total, 1), jnp.nan)
    out.update(_prediction_error(log, valid))

    # Tables 3-5: RMS of L̇ and of the tracking errors.
    nan3 = jnp.full_like(log.ldot, jnp.nan)
    errors = {
        "ldot": log.ldot,
        "ldot_meas": nan3 if log.ldot_meas is None else log.ldot_meas,
        "omega": log.omega - log.omega_ref,
        "theta": _wrap_angle(log.theta - log.theta_ref),
        "vel": log.vel - log.vel_ref,
        "pos": log.pos - log.pos_ref,
    }
    # against the reference in use at the tick, at its own time (the thesis's tracking); NaN if absent
    now = jnp.full((log.pos.shape[0], 12), jnp.nan, log.pos.dtype) if log.ref_now is None else log.ref_now
    errors.update(theta_now=_wrap_angle(log.theta - now[:, 0:3]), vel_now=log.vel - now[:, 9:12],
                  pos_now=log.pos - now[:, 3:6])
    for q, err in errors.items():
        rms = _masked_rms(err, valid)
        for i, ax in enumerate(AXES):
            out[f"rms_{q}_{ax}"] = rms[i]

    # Table 6: J_c, the mean optimal QP objective over the valid ticks.
    cost_ok = valid & jnp.isfinite(log.cost)
    n_cost = jnp.sum(cost_ok)
    cost_sum = jnp.sum(jnp.where(cost_ok, log.cost, 0.0))
    out["cost_mean"] = jnp.where(n_cost > 0, cost_sum / jnp.maximum(n_cost, 1), jnp.nan)
    out["cost_sum"] = cost_sum
    out["n_cost_nonfinite"] = jnp.sum(valid & ~jnp.isfinite(log.cost))

    # QP statistics.
    n = jnp.sum(valid)
    iters = jnp.where(valid, log.qp_iters, 0)
    out["qp_iters_mean"] = jnp.where(n > 0, jnp.sum(iters) / jnp.maximum(n, 1), jnp.nan)
    out["qp_iters_max"] = jnp.max(iters)
    for s in QP_STATUS:
        out[f"qp_status_{s.name}"] = jnp.sum(valid & (log.qp_status == int(s)))
    for code, name in enumerate(QP_PATHS):
        out[f"qp_path_{name}"] = jnp.sum(valid & (log.qp_path == code))

    tc_fail = jnp.zeros_like(log.qp_iters) if log.tc_fallback is None else log.tc_fallback
    out["trunk_qp_fallbacks"] = jnp.sum(jnp.where(valid, tc_fail, 0))
    # shin strikes: a shin touching the terrain in a tick where it did not in the tick before
    shin = jnp.zeros((*valid.shape, 4), bool) if log.shin_contact is None else log.shin_contact
    shin = shin & valid[:, None]
    onset = shin & ~jnp.concatenate([jnp.zeros_like(shin[:1]), shin[:-1]], axis=0)
    out["n_shin_strikes"] = jnp.sum(onset)
    out["shin_contact_ticks"] = jnp.sum(jnp.any(shin, axis=1))
    out["n_ticks"] = n
    out["outcome"] = log.outcome
    out["outcome_time"] = log.outcome_time
    out["distance"] = log.distance
    return out


def trial_metrics(log: TickLog, ref_step=None) -> dict[str, jax.Array]:
    """Per-trial metrics of a batch: name -> (B,) array. See the module docstring for definitions.

    ``ref_step``: (B,) or scalar threshold of the attribution metric [rad] (default `REF_STEP`).
    Jittable; vmapped over the batch axis of `log` (B trials, T ticks).
    """
    b = log.valid.shape[0]
    thr = jnp.broadcast_to(jnp.asarray(REF_STEP if ref_step is None else ref_step, log.omega.dtype), (b,))
    return jax.vmap(_one_trial)(log, thr)


trial_metrics_jit = jax.jit(trial_metrics)


def metric_columns() -> tuple[str, ...]:
    """Names of the columns `trial_metrics` returns, in order (without running it)."""
    cols = list(VIOLATION_COLUMNS) + list(ATTRIBUTION_COLUMNS)
    for q in ("ldot", "ldot_meas", "omega", "theta", "vel", "pos", "theta_now", "vel_now", "pos_now"):
        cols += [f"rms_{q}_{ax}" for ax in AXES]
    cols += ["cost_mean", "cost_sum", "n_cost_nonfinite", "qp_iters_mean", "qp_iters_max"]
    cols += [f"qp_status_{s.name}" for s in QP_STATUS]
    cols += [f"qp_path_{p}" for p in QP_PATHS]
    cols += [f"{q}_{ax}" for q in ("pred_err_var", "pred_err_lag1", "dw_slope") for ax in AXES]
    cols += ["trunk_qp_fallbacks", "n_shin_strikes", "shin_contact_ticks", "n_ticks", "outcome", "outcome_time",
             "distance"]
    return tuple(cols)
