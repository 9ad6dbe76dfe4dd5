"""The plant's uncertainty beyond the controller's model: estimator error, computation latency, pushes.

The thesis's plant (Gazebo under IIT's framework, §5.1) was less predictable than an MJX robot read
at its ground truth: its state came from a state estimator (§3), and the MPC's wrench arrived
6.5-7.0 ms after the request (Table 6's t_c, ROS delays included). These per-trial settings make
such a plant; the controller keeps its nominal model and never sees them. All zero (the defaults):
the loop is the deterministic plant, and the compiled program is the one without this module.

- Estimator error: the measured Θ, ω, CoM position and velocity carry an error e with the
  standard deviations of the ``noise_*`` settings and correlation time ``noise_tau``: a first-order
  Gauss-Markov process over the MPC ticks, e_k = a e_{k-1} + √(1 − a²) σ ξ_k, a = exp(−Ts/τ)
  (stationary std σ, autocorrelation a^|j| at lag j; an estimator's output is low-pass, not
  white). τ = 0 is a fresh draw per tick (a = 0). The first tick draws from the stationary law.
- Latency ``latency`` = t_c: the GRFs of tick k's solution are applied from the first 250 Hz leg
  step at or after t_c (the trunk controller picks up the wrench at its next cycle, Figure 11);
  the leg steps before it keep tick k−1's GRFs. The first tick has none (its solve precedes the
  start command).
- Pushes on the trunk: starts form a Poisson process of rate ``push_rate`` [1/s] (at most one
  push at a time), each a horizontal force of ``push_force`` [N] in a uniformly drawn direction,
  applied at the trunk's CoM for ``push_duration`` [s] from a uniformly drawn instant of its tick.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

# the per-trial settings of this module (`jaxsmpc.evaluator.schema.TRIAL_SETTINGS` documents them)
from jaxsmpc.presets import PLANT_SETTINGS  # noqa: E402,F401  (the names, shared with the schema)


class Plant(NamedTuple):
    """Per-trial uncertainty of the plant (each (B,) in a batch)."""

    noise_tau: jax.Array  # correlation time of the estimator error [s]; 0: white
    latency: jax.Array  # t_c [s]: the MPC's GRFs applied this long after the state they came from
    push_force: jax.Array  # [N]
    push_duration: jax.Array  # [s]
    push_rate: jax.Array  # push starts per second
    noise: jax.Array  # (4,) std of the estimator error on Θ [rad], ω [rad/s], r [m], ṙ [m/s] (the noise_* settings)


class PushState(NamedTuple):
    """The current (or last) push of one trial."""

    start: jax.Array  # () [s]
    end: jax.Array  # () [s]
    force: jax.Array  # (3,) world-frame force [N]


def no_push(dtype) -> PushState:
    return PushState(jnp.zeros((), dtype), jnp.zeros((), dtype), jnp.zeros(3, dtype))


def estimator_error(previous, sd, normal, ts: float, tau, first):
    """One tick of the Gauss-Markov error: previous (..., 3) error, sd (...,) stationary std,
    normal (..., 3) standard normal draws, tau () correlation time [s]; ``first``: draw from the
    stationary law. With tau = 0 this is exactly ``sd * normal``."""
    a = jnp.where((tau > 0) & ~first, jnp.exp(-ts / jnp.maximum(tau, 1e-12)), 0.0).astype(normal.dtype)
    return a * previous + jnp.sqrt(1.0 - a * a) * (sd[..., None] * normal)


def latency_steps(latency, leg_rate: float, first):
    """Leg-control steps of a tick that still apply the previous tick's GRFs: ⌈t_c · leg_rate⌉ (0 at
    the first tick)."""
    n = jnp.ceil(latency * leg_rate - 1e-6).astype(jnp.int32)
    return jnp.where(first, 0, jnp.maximum(n, 0))


def next_push(key, push: PushState, plant: Plant, t, ts: float) -> PushState:
    """The push state for the tick starting at ``t`` (one trial): a new push may start within the
    tick if the last one has ended (probability 1 − exp(−rate·Ts))."""
    k1, k2, k3 = jax.random.split(key, 3)
    dt = push.end.dtype
    start_now = (jax.random.uniform(k1, (), dt) < 1.0 - jnp.exp(-plant.push_rate * ts)) & (t >= push.end)
    start_now = start_now & (plant.push_force > 0) & (plant.push_duration > 0)
    angle = jax.random.uniform(k2, (), dt, 0.0, 2.0 * jnp.pi)
    t0 = t + jax.random.uniform(k3, (), dt, 0.0, ts)
    new = PushState(
        t0, t0 + plant.push_duration, plant.push_force * jnp.stack([jnp.cos(angle), jnp.sin(angle), jnp.zeros((), dt)])
    )
    return jax.tree.map(lambda a, b: jnp.where(start_now, a, b), new, push)


def push_force_at(push: PushState, t):
    """(3,) the push force acting at time ``t``."""
    on = (t >= push.start) & (t < push.end)
    return jnp.where(on, push.force, 0.0)


def apply_push(d, trunk_body: int, force):
    """MJX data with ``force`` (3,) on the trunk's CoM (`xfrc_applied`, world frame) and no other."""
    return d.replace(xfrc_applied=jnp.zeros_like(d.xfrc_applied).at[trunk_body, 0:3].set(force))
