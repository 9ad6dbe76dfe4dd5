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


def prediction_errors(log: TickLog) -> tuple[jax.Array, jax.Array]:
    """e_k = ω_k − ω_{k|k−1} (eq 87), (B, T, 3), and its mask (B, T, 3): valid tick, finite error."""
    err = log.omega - log.omega_pred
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
    return {
        "sigma_w": [float(x) for x in s["var"]],
        "mean": [float(x) for x in s["mean"]],
        "n_samples": int(np.min(s["n"])),
        "trials": int(np.shape(log.valid)[0]),
        "trials_pooled": int(np.shape(log.valid)[0] if include_falls else walked.sum()),
        "outcome_trial": [Outcome(int(o)).name for o in outcome],
        "sigma_w_trial": np.asarray(s["var_trial"]).tolist(),
    }
