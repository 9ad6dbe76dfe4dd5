"""Per-trial metrics of a batch of closed-loop trials (thesis §5.2, Tables 2-6), computed on device.

`trial_metrics(log)` reduces a `jaxsmpc.control.logs.TickLog` of B trials × T MPC ticks to a dict of
per-trial arrays (leading axis B). It is jittable and works on any batch size: every reduction is a
masked sum over the tick axis, so ticks with ``valid=False`` (after a trial ended) and non-finite
samples are left out, and a trial that failed (fall, NaN, infeasible QP) never affects another.

Every column is registered here once (`REGISTRY`: groups of `Metric`, each with its label, unit,
doc and the function that computes it, `jaxsmpc.evaluator.columns`; `TABLES`, `COMPARED`): the parquet columns, the report's
tables and comparisons, the figures' labels and docs/walking.md's column table are made from it,
so a metric from existing log fields is one `metric_group` entry in this file.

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

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from jaxsmpc import mpc, qp
from jaxsmpc.evaluator.columns import AXES, REGISTRY, Context, Group, Metric, metric_group, per_axis

if TYPE_CHECKING:  # the closed loop is not imported: the report reads this registry without it
    from jaxsmpc.control.logs import TickLog

QP_STATUS = qp.Status
QP_PATHS = tuple(m.name.lower() for m in sorted(mpc.SolvePath, key=int))  # index = code in TickLog.qp_path

# Columns of the four violation counts, in the order of Table 2.
VIOLATION_COLUMNS = ("n_viol_wx_max", "n_viol_wx_min", "n_viol_wy_max", "n_viol_wy_min")
REF_STEP = 0.05  # rad per tick: default threshold of an attitude-reference step (the ref_step setting)
REF_WINDOW = 5  # ticks after a step (0.2 s at Ts = 40 ms) whose violations are attributed to it
ATTRIBUTION_COLUMNS = (
    "n_ref_steps",
    "ticks_after_step",
    "n_viol_wx_max_after_step",
    "n_viol_after_step",
    "share_viol_after_step",
)


def _masked_rms(err: jax.Array, valid: jax.Array) -> jax.Array:
    """RMS over ticks of err (T, 3) where valid (T,) and err is finite; NaN if no tick counts."""
    m = valid[:, None] & jnp.isfinite(err)
    n = jnp.sum(m, axis=0)
    s = jnp.sum(jnp.where(m, err, 0.0) ** 2, axis=0)
    return jnp.where(n > 0, jnp.sqrt(s / jnp.maximum(n, 1)), jnp.nan)


def _wrap_angle(a: jax.Array) -> jax.Array:
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def _rms_columns(stem: str, err: jax.Array, valid: jax.Array) -> dict[str, jax.Array]:
    rms = _masked_rms(err, valid)
    return {f"rms_{stem}_{ax}": rms[i] for i, ax in enumerate(AXES)}


def _violation_hits(log: TickLog) -> tuple[jax.Array, ...]:
    """(T,) bool per Table 2 count: the measured ω above / below the trial's bounds."""
    wx, wy = log.omega[:, 0], log.omega[:, 1]
    lo, hi = log.omega_lo, log.omega_hi
    return wx > hi[0], wx < lo[0], wy > hi[1], wy < lo[1]


def reference_steps(theta_ref: jax.Array, valid: jax.Array, threshold) -> tuple[jax.Array, jax.Array]:
    """(steps (T,), after (T,)) of one trial: the ticks where the roll or pitch reference Θ_d[k|k−1]
    jumps by more than ``threshold`` [rad] from the tick before, and the ticks within `REF_WINDOW`
    ticks after such a step."""
    d = jnp.abs(theta_ref[1:, 0:2] - theta_ref[:-1, 0:2])
    ok = valid[1:] & valid[:-1] & jnp.all(jnp.isfinite(d), axis=1)
    steps = jnp.concatenate(
        [jnp.zeros(1, bool), ok & (jnp.max(jnp.where(jnp.isfinite(d), d, 0.0), axis=1) > threshold)]
    )
    after = steps
    for j in range(1, min(REF_WINDOW, steps.shape[0] - 1) + 1):
        after = after | jnp.concatenate([jnp.zeros(j, bool), steps[:-j]])
    return steps, after & valid


_VIOL = dict(unit="ticks")


@metric_group(
    Metric("n_viol_wx_max", "n ω_x,max", axis="ω_x > ω_x,max [ticks]", compare="n ω_x,max", **_VIOL),
    Metric("n_viol_wx_min", "n ω_x,min", axis="ω_x < ω_x,min [ticks]", **_VIOL),
    Metric("n_viol_wy_max", "n ω_y,max", axis="ω_y > ω_y,max [ticks]", **_VIOL),
    Metric("n_viol_wy_min", "n ω_y,min", axis="ω_y < ω_y,min [ticks]", **_VIOL),
    doc="Table 2: MPC ticks at which the *measured* ω is outside each bound (for every preset)",
)
def _violations(log: TickLog, ctx: Context) -> dict[str, jax.Array]:
    return {name: jnp.sum(ctx.valid & hit) for name, hit in zip(VIOLATION_COLUMNS, _violation_hits(log), strict=True)}


@metric_group(
    Metric("n_ref_steps", "reference steps", "ticks"),
    Metric("ticks_after_step", "ticks within 0.2 s after a step", "ticks"),
    Metric("n_viol_wx_max_after_step", "n ω_x,max after a step", "ticks"),
    Metric("n_viol_after_step", "ω violations after a step", "ticks"),
    Metric("share_viol_after_step", "share of the violations after a step"),
    doc="steps of the roll/pitch reference (above the trial's `ref_step` per tick), the ticks within "
    "0.2 s after one, the violations there and their share of all four counts",
)
def _attribution(log: TickLog, ctx: Context) -> dict[str, jax.Array]:
    hits = _violation_hits(log)
    steps, after = reference_steps(log.theta_ref, ctx.valid, ctx.ref_step)
    total = sum(jnp.sum(ctx.valid & h) for h in hits)
    out = {
        "n_ref_steps": jnp.sum(steps),
        "ticks_after_step": jnp.sum(after),
        "n_viol_wx_max_after_step": jnp.sum(after & hits[0]),
        "n_viol_after_step": sum(jnp.sum(after & h) for h in hits),
    }
    out["share_viol_after_step"] = jnp.where(total > 0, out["n_viol_after_step"] / jnp.maximum(total, 1), jnp.nan)
    return out


@metric_group(
    *per_axis("pred_err_var", "Σw_{}", "rad²/s²", 1e3),
    *per_axis("pred_err_lag1", "lag-1 ω_{}"),
    *per_axis("dw_slope", "Δω slope {}"),
    names="`pred_err_var_*`, `pred_err_lag1_*`, `dw_slope_*`",
    doc="eq 87's prediction error of the measured ω: its variance (eq 88 of this trial), lag-1 "
    "autocorrelation, and the slope of the actual on the predicted Δω",
)
def _prediction_error(log: TickLog, ctx: Context) -> dict[str, jax.Array]:
    """Eq 87's error of one trial: variance, lag-1 autocorrelation, actual-on-predicted Δω slope."""
    valid = ctx.valid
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
    for q, v in (("pred_err_var", var), ("pred_err_lag1", lag1), ("dw_slope", slope)):
        out.update({f"{q}_{ax}": v[i] for i, ax in enumerate(AXES)})
    return out


_EULER = ("φ", "θ", "ψ")


@metric_group(
    *per_axis("rms_ldot", "RMS L̇_{}", "N·m", symbols=_EULER),
    names="`rms_ldot_{x,y,z}`",
    doc="Table 3: RMS of L̇ of the MPC's first-step forces per axis (eq 72) [N·m] (thesis φ, θ, ψ = x, y, z)",
)
def _ldot(log: TickLog, ctx: Context) -> dict[str, jax.Array]:
    return _rms_columns("ldot", log.ldot, ctx.valid)


@metric_group(
    *per_axis("rms_ldot_meas", "RMS L̇_{} (measured)", "N·m", symbols=_EULER, axis=None),
    names="`rms_ldot_meas_{x,y,z}`",
    doc="the same of the plant's ground forces: their moment about the whole-body CoM at the contact "
    "points, averaged over each tick's leg-control steps [N·m]",
)
def _ldot_meas(log: TickLog, ctx: Context) -> dict[str, jax.Array]:
    meas = jnp.full_like(log.ldot, jnp.nan) if log.ldot_meas is None else log.ldot_meas
    return _rms_columns("ldot_meas", meas, ctx.valid)


def _ref_now(log: TickLog) -> jax.Array:
    """(T, 12) the reference in use at each tick, at its own time (the thesis's tracking); NaN if absent."""
    return jnp.full((log.pos.shape[0], 12), jnp.nan, log.pos.dtype) if log.ref_now is None else log.ref_now


@metric_group(
    *per_axis("rms_omega", "RMS ω_{}", "rad/s", 1e3),
    *per_axis("rms_theta_now", "RMS {}", "rad", 1e3, symbols=_EULER),
    *per_axis("rms_theta", "RMS {} (1-step)", "rad", 1e3, symbols=_EULER),
    names="`rms_omega_*`, `rms_theta_now_*`, `rms_theta_*`",
    doc="Table 4: RMS tracking error of ω [rad/s] (ω_d = 0) and Θ [rad], against the reference in use "
    "at the tick (`_now`, the thesis's) and against the one set for the tick at the previous tick",
)
def _angular_tracking(log: TickLog, ctx: Context) -> dict[str, jax.Array]:
    return {
        **_rms_columns("omega", log.omega - log.omega_ref, ctx.valid),
        **_rms_columns("theta_now", _wrap_angle(log.theta - _ref_now(log)[:, 0:3]), ctx.valid),
        **_rms_columns("theta", _wrap_angle(log.theta - log.theta_ref), ctx.valid),
    }


@metric_group(
    *per_axis("rms_vel_now", "RMS {}", "m/s", 1e3, symbols=("ẋ", "ẏ", "ż")),
    *per_axis("rms_pos_now", "RMS {}", "m", 1e3),
    *per_axis("rms_vel", "RMS {} (1-step)", "m/s", 1e3, symbols=("ẋ", "ẏ", "ż")),
    *per_axis("rms_pos", "RMS {} (1-step)", "m", 1e3),
    names="`rms_vel_now_*`, `rms_pos_now_*`, `rms_vel_*`, `rms_pos_*`",
    doc="Table 5: RMS tracking error of ṙ [m/s] and r [m], likewise",
)
def _linear_tracking(log: TickLog, ctx: Context) -> dict[str, jax.Array]:
    now = _ref_now(log)
    return {
        **_rms_columns("vel_now", log.vel - now[:, 9:12], ctx.valid),
        **_rms_columns("pos_now", log.pos - now[:, 3:6], ctx.valid),
        **_rms_columns("vel", log.vel - log.vel_ref, ctx.valid),
        **_rms_columns("pos", log.pos - log.pos_ref, ctx.valid),
    }


@metric_group(
    Metric("n_shin_strikes", "shin strikes"),
    Metric("shin_contact_ticks", "ticks with a shin on the terrain"),
    doc="times a shin starts touching the terrain; ticks with a shin on it",
)
def _shins(log: TickLog, ctx: Context) -> dict[str, jax.Array]:
    # a strike: a shin touching the terrain in a tick where it did not in the tick before
    shin = jnp.zeros((*ctx.valid.shape, 4), bool) if log.shin_contact is None else log.shin_contact
    shin = shin & ctx.valid[:, None]
    onset = shin & ~jnp.concatenate([jnp.zeros_like(shin[:1]), shin[:-1]], axis=0)
    return {"n_shin_strikes": jnp.sum(onset), "shin_contact_ticks": jnp.sum(jnp.any(shin, axis=1))}


@metric_group(
    Metric("cost_mean", "J_c", axis="J_c, mean QP objective [–]", compare="J_c"),
    Metric("cost_sum", "J_c summed over the ticks"),
    Metric("n_cost_nonfinite", "ticks with a non-finite objective", "ticks"),
    doc="Table 6: J_c = mean over ticks of the optimal QP objective ½xᵀPx + qᵀx (no constant term); "
    "non-finite ticks left out and counted",
)
def _cost(log: TickLog, ctx: Context) -> dict[str, jax.Array]:
    cost_ok = ctx.valid & jnp.isfinite(log.cost)
    n_cost = jnp.sum(cost_ok)
    cost_sum = jnp.sum(jnp.where(cost_ok, log.cost, 0.0))
    return {
        "cost_mean": jnp.where(n_cost > 0, cost_sum / jnp.maximum(n_cost, 1), jnp.nan),
        "cost_sum": cost_sum,
        "n_cost_nonfinite": jnp.sum(ctx.valid & ~jnp.isfinite(log.cost)),
    }


@metric_group(
    Metric("qp_iters_mean", "QP iterations, mean"),
    Metric("qp_iters_max", "QP iterations, max"),
    *(Metric(f"qp_status_{s.name}", f"ticks ending {s.name}", "ticks") for s in QP_STATUS),
    *(Metric(f"qp_path_{p}", f"ticks on the {p} path", "ticks") for p in QP_PATHS),
    names="`qp_iters_mean`, `qp_iters_max`, `qp_status_<STATUS>`, `qp_path_<path>`",
    doc="ADMM iterations; ticks per `jaxsmpc.qp.Status`; ticks per `mpc.SolvePath` (nominal, constrained, "
    "tightened, softened, fallback)",
)
def _qp(log: TickLog, ctx: Context) -> dict[str, jax.Array]:
    n = jnp.sum(ctx.valid)
    iters = jnp.where(ctx.valid, log.qp_iters, 0)
    out = {
        "qp_iters_mean": jnp.where(n > 0, jnp.sum(iters) / jnp.maximum(n, 1), jnp.nan),
        "qp_iters_max": jnp.max(iters),
    }
    out.update({f"qp_status_{s.name}": jnp.sum(ctx.valid & (log.qp_status == int(s))) for s in QP_STATUS})
    out.update({f"qp_path_{name}": jnp.sum(ctx.valid & (log.qp_path == code)) for code, name in enumerate(QP_PATHS)})
    return out


@metric_group(
    Metric("trunk_qp_fallbacks", "leg steps with the trunk QP failed", "leg steps"),
    doc="leg-control steps whose trunk-controller QP failed (`wbc` trials)",
)
def _trunk(log: TickLog, ctx: Context) -> dict[str, jax.Array]:
    tc_fail = jnp.zeros_like(log.qp_iters) if log.tc_fallback is None else log.tc_fallback
    return {"trunk_qp_fallbacks": jnp.sum(jnp.where(ctx.valid, tc_fail, 0))}


@metric_group(
    Metric("n_ticks", "valid ticks", "ticks"),
    Metric("outcome", "outcome code"),
    Metric("outcome_time", "outcome time [s]", "s"),
    Metric("distance", "distance [m]", "m"),
    names="`n_ticks`, `outcome`, `outcome_name`, `outcome_time`, `distance`",
    doc="valid ticks; GOAL / FALL / TIMEOUT / NON_FINITE and when [s]; forward CoM distance [m]",
)
def _outcome(log: TickLog, ctx: Context) -> dict[str, jax.Array]:
    return {
        "n_ticks": jnp.sum(ctx.valid),
        "outcome": log.outcome,
        "outcome_time": log.outcome_time,
        "distance": log.distance,
    }


# columns the sweep adds per batch and those the report derives from a trial's row
REGISTRY.append(
    Group(
        (
            Metric("batch_wall_s", "batch wall time", "s"),
            Metric("batch_compile_s", "batch compile time", "s"),
            Metric("tc_ms", "wall time per tick, batch [ms]", "ms"),
            Metric("tc_trial_ms", "wall time per tick, per trial [ms]", "ms"),
            Metric("includes_compile", "includes the compile"),
            Metric("batch_size", "batch size"),
            Metric("n_devices", "devices"),
        ),
        "the batch's wall time and compile share; per MPC tick (Table 6's t_c on this hardware) and per trial",
        source="sweep",
    )
)
REGISTRY.append(
    Group(
        (
            Metric(
                "n_viol_total", "ω violations", "ticks", axis="ω violations per trial [ticks]", compare="ω violations"
            ),
            Metric("goal", "reached goal (fraction)", axis="reached the goal [fraction]", compare="reached goal"),
            Metric("fall", "fell (fraction)", axis="fall rate [fraction of trials]", compare="fell"),
            Metric("qp_not_solved", "ticks with QP not SOLVED", "ticks", axis="ticks with QP not solved"),
        ),
        "derived by `jaxsmpc report`: the four violation counts summed, 0/1 goal and fall, ticks whose QP did not end SOLVED",
        source="report",
    )
)

METRICS: dict[str, Metric] = {m.name: m for g in REGISTRY for m in g.metrics}

# The report's tables (thesis §5.2's order): id -> (title, the columns shown).
TABLES: dict[str, tuple[str, tuple[str, ...]]] = {
    "table2": ("Table 2 – number of ω constraint violations (MPC ticks)", VIOLATION_COLUMNS),
    "table3": (
        "Table 3 – RMS of the angular momentum rate L̇ [N·m]: of the MPC's first-step forces (eq 72), "
        "and (measured) of the plant's ground forces about the CoM",
        tuple(f"rms_{q}_{ax}" for q in ("ldot", "ldot_meas") for ax in AXES),
    ),
    "table4": (
        "Table 4 – RMS error of the angular trajectory (×10⁻³; rad/s, rad); Θ against the reference "
        "in use at the tick (the thesis's), and (1-step) against the one set a tick before",
        tuple(f"rms_{q}_{ax}" for q in ("omega", "theta_now", "theta") for ax in AXES),
    ),
    "table5": (
        "Table 5 – RMS error of the linear trajectory (×10⁻³; m/s, m), against the reference in use at "
        "the tick (the thesis's), and (1-step) against the one set a tick before",
        tuple(f"rms_{q}_{ax}" for q in ("vel_now", "pos_now", "pos") for ax in AXES),
    ),
    "table6": (
        "Table 6 – cost J_c (mean QP objective per tick) and the loop's wall time per MPC tick [ms] "
        "(physics, trunk controller and planner included, and the compile where includes_compile; "
        "the thesis's t_c, one MPC solve, is `jaxsmpc bench mpc`)",
        ("cost_mean", "tc_ms", "tc_trial_ms"),
    ),
    "attribution": (
        "What the violations answer: steps of the attitude reference (|Δφ_d| or |Δθ_d| above the "
        "trial's ref_step per tick) and the violations within 0.2 s after one",
        ("n_ref_steps", "ticks_after_step", "n_viol_wx_max_after_step", "share_viol_after_step"),
    ),
    "prediction": (
        "The prediction error of eq 87 per trial: variance (eq 88, ×10⁻³ rad²/s²), lag-1 "
        "autocorrelation, actual-on-predicted Δω slope",
        (
            "pred_err_var_x",
            "pred_err_var_y",
            "pred_err_var_z",
            "pred_err_lag1_x",
            "pred_err_lag1_y",
            "dw_slope_x",
            "dw_slope_y",
        ),
    ),
    "outcomes": (
        "Outcomes and QP statistics",
        (
            "goal",
            "fall",
            "distance",
            "outcome_time",
            "qp_iters_mean",
            "qp_iters_max",
            "qp_not_solved",
            "n_shin_strikes",
        ),
    ),
}
# the metrics of the paired comparisons, in their order
COMPARED = ("n_viol_total", "n_viol_wx_max", "rms_ldot_x", "rms_ldot_y", "cost_mean", "goal", "fall")


def metric_columns() -> tuple[str, ...]:
    """Names of the columns `trial_metrics` returns, in order (without running it)."""
    return tuple(m.name for g in REGISTRY if g.source == "trial" for m in g.metrics)


def column_table() -> str:
    """The metric rows of docs/walking.md's column table (markdown), made from the registry."""
    rows = []
    for g in REGISTRY:
        if g.source == "report":
            continue
        names = g.names or ", ".join(f"`{m.name}`" for m in g.metrics)
        rows.append(f"| {names} | {g.doc} |")
    return "\n".join(rows)


def _one_trial(log: TickLog, ref_step=REF_STEP) -> dict[str, jax.Array]:
    """Metrics of one trial: every field of `log` without its batch axis."""
    ctx = Context(log.valid.astype(bool), ref_step)
    out: dict[str, jax.Array] = {}
    for g in REGISTRY:
        if g.compute is not None:
            out.update(g.compute(log, ctx))
    return {k: out[k] for k in metric_columns()}


def trial_metrics(log: TickLog, ref_step=None) -> dict[str, jax.Array]:
    """Per-trial metrics of a batch: name -> (B,) array. See the module docstring for definitions.

    ``ref_step``: (B,) or scalar threshold of the attribution metric [rad] (default `REF_STEP`).
    Jittable; vmapped over the batch axis of `log` (B trials, T ticks).
    """
    b = log.valid.shape[0]
    thr = jnp.broadcast_to(jnp.asarray(REF_STEP if ref_step is None else ref_step, log.omega.dtype), (b,))
    return jax.vmap(_one_trial)(log, thr)


trial_metrics_jit = jax.jit(trial_metrics)
