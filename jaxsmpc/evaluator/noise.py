"""Estimate the ω noise variance Σw from the prediction error of nominal-MPC trials (thesis eq 87-88).

The thesis runs the nominal MPC (no ω bounds, no L̇ weighting: preset ``MPC``), takes the prediction
error ``e_k = ω_k − ω_{k|k−1}`` (eq 87: the measured angular velocity at tick k minus the one the
MPC predicted for it at tick k−1) and uses its per-axis sample variance as Σw_trial (eq 88,
MATLAB ``var``: normalised by n − 1). It found [59.25, 5.00, 0.74]·1e-3 rad²/s² on one trial and
lowered the first entry to 10e-3 (eq 89) because the SMPC became infeasible.

`prediction_error_stats(log)` computes, on device, the pooled per-axis mean and variance of e_k
over all valid ticks of all trials in a `TickLog` (ticks where ω_{k|k−1} is not finite, such as
k = 0, are left out), and the per-trial variances. ``jaxsmpc estimate-noise`` runs such trials with
the closed loop and writes ``sigma_w = [x, y, z]`` to a TOML file (default
``results/noise/sigma_w.toml``) that a sweep file uses as ``sigma_w = "file:results/noise/sigma_w.toml"``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxsmpc.control.logs import TickLog


def measured_omega(log: TickLog) -> jax.Array:
    """(B, T, 3) the ω the controller measured (with the estimator error of an uncertain plant)."""
    return log.omega if log.omega_meas is None else log.omega_meas


def prediction_errors(log: TickLog) -> tuple[jax.Array, jax.Array]:
    """e_k = ω_k − ω_{k|k−1} (eq 87), (B, T, 3), and its mask (B, T, 3): valid tick, finite error.
    ω_k is the measured ω (the controller's, as in the thesis's framework), ω_{k|k−1} the MPC's."""
    err = measured_omega(log) - log.omega_pred
    mask = log.valid.astype(bool)[..., None] & jnp.isfinite(err)
    return err, mask


@jax.jit
def prediction_error_stats(log: TickLog, include=None) -> dict[str, jax.Array]:
    """Pooled and per-trial statistics of the prediction error (eq 87-88).

    Returns ``mean`` (3,), ``var`` (3,) the pooled sample variance (ddof = 1) over every counted
    tick of every included trial — Σw_trial of eq 88 —, ``n`` (3,) samples per axis, and
    ``var_trial`` (B, 3), ``n_trial`` (B, 3) per trial (every trial). ``include`` (B,) bool: the
    trials pooled (default all). A variance with fewer than 2 samples is NaN.
    """
    err, mask = prediction_errors(log)
    if include is not None:
        pooled = mask & include[:, None, None]
    e = jnp.where(mask, err, 0.0)

    def mean_var(e, mask, axis):
        n = jnp.sum(mask, axis=axis)
        mean = jnp.sum(e, axis=axis) / jnp.maximum(n, 1)
        dev = jnp.where(mask, e - jnp.expand_dims(mean, axis), 0.0)
        var = jnp.sum(dev**2, axis=axis) / jnp.maximum(n - 1, 1)
        return jnp.where(n > 0, mean, jnp.nan), jnp.where(n > 1, var, jnp.nan), n

    pooled = mask if include is None else pooled
    mean, var, n = mean_var(jnp.where(pooled, err, 0.0).reshape(-1, 3), pooled.reshape(-1, 3), 0)
    _, var_t, n_t = mean_var(e, mask, 1)
    return {"mean": mean, "var": var, "n": n, "var_trial": var_t, "n_trial": n_t}


def estimate(log: TickLog, include_falls: bool = False) -> dict[str, Any]:
    """Host-side dict ready for `jaxsmpc.evaluator.results.write_noise_estimate`.

    A trial that falls (or goes non-finite) is left out of the pooled Σw unless ``include_falls``:
    its last ticks measure a robot toppling, not the prediction model's error on a walking robot
    (the thesis's trial traverses the course). Every trial's own variance and outcome are kept."""
    from jaxsmpc.control.logs import Outcome

    outcome = np.asarray(jax.device_get(log.outcome))
    walked = (outcome == int(Outcome.GOAL)) | (outcome == int(Outcome.TIMEOUT))
    if not include_falls and not walked.any():
        raise ValueError("every trial fell: no walking trial to estimate Σw from (include_falls to pool them)")
    include = None if include_falls else jnp.asarray(walked)
    s = jax.device_get(prediction_error_stats(log, include))
    lag1, slope = error_structure(log, walked if not include_falls else np.ones_like(walked))
    return {
        "sigma_w": [float(x) for x in s["var"]],
        "mean": [float(x) for x in s["mean"]],
        "n_samples": int(np.min(s["n"])),
        "trials": int(np.shape(log.valid)[0]),
        "trials_pooled": int(np.shape(log.valid)[0] if include_falls else walked.sum()),
        "outcome_trial": [Outcome(int(o)).name for o in outcome],
        "sigma_w_trial": np.asarray(s["var_trial"]).tolist(),
        "lag1_autocorrelation": lag1,
        "dw_slope": slope,
    }


def estimate_from_rows(df, preset: str = "MPC") -> dict[str, Any]:
    """A Σw estimate from a study's trial rows (their ``pred_err_*`` columns, `metrics`): the
    ``preset`` trials that reached the goal, each trial's variance about its own mean pooled with
    weight n − 1, n its errors (ticks − 1: the first tick has no prediction); lag-1
    autocorrelation and Δω slope weighted the same. No simulation: ``jaxsmpc estimate-noise
    --from-results DIR``."""
    rows = df[(df["preset"] == preset) & (df["outcome_name"] == "GOAL")]
    if rows.empty:
        raise ValueError(f"no {preset} trial reached the goal: nothing to estimate Σw from")
    w = (rows["n_ticks"] - 2).clip(lower=1).to_numpy(float)
    avg = lambda c: float(np.sum(rows[c].to_numpy(float) * w) / np.sum(w))  # noqa: E731
    mine = df[df["preset"] == preset]
    n = mine["n_viol_wx_max"].to_numpy(float)
    return {
        "sigma_w": [avg(f"pred_err_var_{a}") for a in "xyz"],
        "n_samples": int(np.sum(w)),
        "trials": int(len(mine)),
        "trials_pooled": int(len(rows)),
        "pooling": "within-trial variances weighted by the trial's errors - 1 (ticks - 2)",
        "sigma_w_trial": rows[[f"pred_err_var_{a}" for a in "xyz"]].to_numpy().tolist(),
        "lag1_autocorrelation": [avg(f"pred_err_lag1_{a}") for a in "xyz"],
        "dw_slope": [avg(f"dw_slope_{a}") for a in "xyz"],
        "n_viol_wx_max_mean": float(n.mean()),
        "n_viol_wx_max_std": float(n.std(ddof=1)) if n.size > 1 else float("nan"),
        "goals": int(len(rows)),
    }


def error_structure(log: TickLog, include) -> tuple[list[float], list[float]]:
    """Per axis, over the included trials: the lag-1 autocorrelation of e_k (consecutive valid ticks
    of a trial; 0 for a white error) and the slope of the actual Δω_k = ω_k − ω_{k−1} on the
    predicted Δω = ω_{k|k−1} − ω_{k−1} (least squares through the origin; 1 for a model whose
    predicted changes come true on average)."""
    w = np.asarray(jax.device_get(measured_omega(log)), np.float64)
    wp = np.asarray(jax.device_get(log.omega_pred), np.float64)
    valid = np.asarray(jax.device_get(log.valid)).astype(bool) & np.asarray(include, bool)[:, None]
    e = w - wp
    pair = valid[:, 1:] & valid[:, :-1]
    pair = pair[..., None] & np.isfinite(e[:, 1:]) & np.isfinite(e[:, :-1])
    lag1, slope = [], []
    for ax in range(3):
        m = pair[..., ax]
        a, b = e[:, 1:, ax][m], e[:, :-1, ax][m]
        a, b = a - a.mean() if a.size else a, b - b.mean() if b.size else b
        den = np.sqrt(np.sum(a * a) * np.sum(b * b))
        lag1.append(float(np.sum(a * b) / den) if den > 0 else float("nan"))
        act = (w[:, 1:, ax] - w[:, :-1, ax])[m]
        pred = (wp[:, 1:, ax] - w[:, :-1, ax])[m]
        slope.append(float(np.sum(act * pred) / np.sum(pred * pred)) if np.sum(pred * pred) > 0 else float("nan"))
    return lag1, slope
