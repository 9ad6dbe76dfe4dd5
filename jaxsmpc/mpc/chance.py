"""Chance-constraint tightening of the angular-velocity bounds (eq 19-22, 79-81) and its truncation (eq 91)."""

from __future__ import annotations

import enum

import jax
import jax.numpy as jnp
import jax.scipy.special
import numpy as np


class Tightening(enum.IntEnum):
    """Quantile factor f_p(1-p) of eq 22."""

    GAUSSIAN = 0  # f_cdf⁻¹(1-p), exact for Gaussian w (eq 20)
    CHEBYSHEV = 1  # √((1-p)/p), any distribution with that variance (eq 21)


def tightening_kind(kind: str | int | Tightening) -> Tightening:
    """Parse 'gaussian' / 'chebyshev' (or the integer code) into a `Tightening`."""
    if isinstance(kind, str):
        try:
            return Tightening[kind.strip().upper()]
        except KeyError:
            raise ValueError(
                f"tightening: unknown kind {kind!r}; allowed: 'gaussian' (eq 20), 'chebyshev' (eq 21)"
            ) from None
    if isinstance(kind, (int, np.integer)) and not isinstance(kind, bool):
        if int(kind) in (0, 1):
            return Tightening(int(kind))
    raise ValueError(f"tightening: {kind!r} is not one of 'gaussian', 'chebyshev' (or 0, 1)")


def _concrete(x) -> np.ndarray | None:
    """The value of x as NumPy if it is known now (not a tracer), else None."""
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def quantile_factor(p: jax.Array, kind: jax.Array) -> jax.Array:
    """f_p(1-p) of eq 22: Gaussian f_cdf⁻¹(1-p) (kind 0) or Chebyshev √((1-p)/p) (kind 1).

    p and kind broadcast; kind may be traced array data (0/1), so variants mix in one batch.
    """
    p = jnp.asarray(p)
    gauss = jax.scipy.special.ndtri(1.0 - p)
    cheb = jnp.sqrt((1.0 - p) / p)
    return jnp.where(jnp.asarray(kind) == Tightening.CHEBYSHEV, cheb, gauss)


def chance_tightening(
    GS: jax.Array, sigma_w: jax.Array, p: jax.Array, kind: str | int | jax.Array = "gaussian"
) -> jax.Array:
    """Tightening λ of each constraint row (eq 22, with eq 20 or 21 for f_p; eq 81 for the ω bounds).

    λ_i = √((Ḡ S^w)_i Σ̄^w (Ḡ S^w)_iᵀ) · f_p(1-p),  Σ̄^w = diag(Σ^w, ..., Σ^w)  (n_y blocks).

    GS: (rows, n_w·n_y), the matrix Ḡ S^w (noise w̄ = [w_0 .. w_{n_y-1}], n_w entries per step);
    sigma_w: (n_w,) per-axis variances of w (the diagonal of Σ^w); p: violation probability in (0, 1);
    kind: "gaussian" | "chebyshev" (or 0 / 1, possibly a traced integer). Returns λ: (rows,).

    Values are checked when they are concrete (outside jit): p must lie in (0, 1) and sigma_w ≥ 0.
    """
    GS = jnp.asarray(GS)
    sigma_w = jnp.asarray(sigma_w)
    if GS.ndim != 2:
        raise ValueError(f"GS: expected a 2-D (rows, n_w*n_y) matrix, got shape {GS.shape}")
    if sigma_w.ndim != 1 or sigma_w.shape[0] == 0 or GS.shape[1] % sigma_w.shape[0]:
        raise ValueError(
            f"sigma_w: expected shape (n_w,) with n_w dividing GS.shape[1]={GS.shape[1]}, got {sigma_w.shape}"
        )
    if jnp.ndim(p) != 0:
        raise ValueError(f"p: expected a scalar, got shape {jnp.shape(p)}")
    if isinstance(kind, (str, int, np.integer)):
        kind = int(tightening_kind(kind))
    elif jnp.ndim(kind) != 0:
        raise ValueError(f"kind: expected a scalar, got shape {jnp.shape(kind)}")
    pv, sv = _concrete(p), _concrete(sigma_w)
    if pv is not None and not (0.0 < float(pv) < 1.0):
        raise ValueError(f"p: violation probability must lie in the open interval (0, 1), got {float(pv)}")
    if sv is not None and (not np.all(np.isfinite(sv)) or np.any(sv < 0)):
        raise ValueError(f"sigma_w: variances must be finite and >= 0, got {sv.tolist()}")
    n_y = GS.shape[1] // sigma_w.shape[0]
    sigma_bar = jnp.tile(sigma_w, n_y).astype(GS.dtype)
    std = jnp.sqrt(jnp.sum(GS * GS * sigma_bar, axis=1))
    return std * quantile_factor(jnp.asarray(p, GS.dtype), kind)


def truncate_tightening(lam: jax.Array, step: jax.Array) -> jax.Array:
    """Hold the tightening constant after prediction step `step` (eq 91, 1-based).

    lam: (n_y, rows_per_step) tightening per prediction step; step: 1..n_y (n_y = no truncation),
    may be traced. Steps j > step take the values of step `step`: with Σw of eq 89, p = 1 % and
    step = 4, steps 5-12 hold 0.465 (ω_x) and 0.329 (ω_y).
    """
    lam = jnp.asarray(lam)
    n_y = lam.shape[0]
    sv = _concrete(step)
    if sv is not None and not (1 <= int(sv) <= n_y):
        raise ValueError(f"truncation: step must be in 1..{n_y} (n_y = no truncation), got {int(sv)}")
    idx = jnp.minimum(jnp.arange(n_y), jnp.asarray(step) - 1)
    return lam[idx]
