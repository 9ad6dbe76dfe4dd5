"""Footholds: nominal (eq 26-28) and terrain-aware adaptation on the exact heightmap (§3.4.3).

The thesis's Vision-based Foothold Adaptation (VFA) scores a heightmap patch around the nominal
foothold with a CNN trained offline on a heuristic evaluation: terrain roughness and edges, kinematic
limits, collisions, and distance to the nominal foothold. Here the heightmap is the scene's exact
height function, and the heuristic itself is evaluated directly: a fixed grid of candidates around
the nominal foothold is scored and the cheapest candidate wins. Everything is vmapped over legs and
candidates, with static shapes, so it batches over trials.

``height_normal`` below is a callable ``xy (..., 2) -> (height (...,), normal (..., 3))``, e.g.
``functools.partial(sims.scenes.terrain_height_normal, terrain)``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class FootholdParams:
    """Static foothold-adaptation settings.

    ``search_radius`` / ``grid``: candidates on a grid×grid square of half-width search_radius
    around the nominal foothold. ``edge_radius``: ring radius at which the height difference to
    the candidate is measured (edges and roughness). Weights multiply the cost terms:
    edge [per m of height difference], slope [1 - n_z], distance [per m² to nominal],
    reach [per m beyond the reach limits]. ``raibert_gain`` adds k (ṙ - ṙ_d) to the nominal
    foothold (a velocity-feedback term common to eq 26's heuristics; 0 reproduces eq 26).
    """

    search_radius: float = 0.12
    grid: int = 13
    edge_radius: float = 0.05
    edge_threshold: float = 0.01
    w_edge: float = 200.0
    w_slope: float = 20.0
    w_distance: float = 60.0
    w_reach: float = 1000.0
    reach_max: float = 0.70
    reach_min: float = 0.30
    raibert_gain: float = 0.05
    adapt: bool = True

    def __post_init__(self):
        if not 0.0 < self.search_radius <= 0.5:
            raise ValueError(f"search_radius must be in (0, 0.5] m, got {self.search_radius}")
        if not 1 <= self.grid <= 41 or self.grid % 2 == 0:
            raise ValueError(f"grid must be odd in [1, 41], got {self.grid}")
        if not 0.0 < self.edge_radius <= 0.2:
            raise ValueError(f"edge_radius must be in (0, 0.2] m, got {self.edge_radius}")
        if not 0.0 < self.reach_min < self.reach_max:
            raise ValueError(f"need 0 < reach_min < reach_max, got {self.reach_min}, {self.reach_max}")

    def offsets(self):
        """(grid², 2) candidate offsets around the nominal foothold."""
        g = jnp.linspace(-self.search_radius, self.search_radius, self.grid)
        gx, gy = jnp.meshgrid(g, g, indexing="ij")
        return jnp.stack([gx.ravel(), gy.ravel()], axis=-1)


def nominal_footholds(hip_xy, vel, vel_ref, dt_touchdown, stance_time, raibert_gain=0.0):
    """Nominal footholds p̂_i = p̄_i + ½ ℓ_s + Δt_i ṙ (eq 26, 28), horizontal components.

    hip_xy: (4, 2) centre of each foot's ellipse (the foot's neutral point under its hip, world
    frame, now); vel, vel_ref: (2,) measured and commanded horizontal CoM velocity; dt_touchdown:
    (4,) time to each leg's next touchdown. ℓ_s = T_st ṙ_d is the distance the base travels over a
    stance, so the foot lands half a step ahead of its neutral point.
    """
    half_step = 0.5 * stance_time * vel_ref
    return hip_xy + half_step[None, :] + dt_touchdown[:, None] * vel[None, :] + raibert_gain * (vel - vel_ref)[None, :]


def _ring(radius, n=8):
    a = jnp.arange(n) * (2 * jnp.pi / n)
    return radius * jnp.stack([jnp.cos(a), jnp.sin(a)], axis=-1)


def foothold_cost(params: FootholdParams, height_normal, cand_xy, nominal_xy, hip_world):
    """Heuristic cost of candidate footholds (the VFA criteria of §3.4.3). Lower is better.

    cand_xy: (C, 2); nominal_xy: (2,); hip_world: (3,) predicted HAA position at touchdown.
    Returns (cost (C,), height (C,)).
    """
    h, n = height_normal(cand_xy)
    ring = cand_xy[:, None, :] + _ring(params.edge_radius)[None, :, :]
    h_ring, _ = height_normal(ring.reshape(-1, 2))
    dh = jnp.abs(h_ring.reshape(cand_xy.shape[0], -1) - h[:, None])
    # edges and roughness: the worst height step within edge_radius, beyond a small dead band
    edge = jnp.maximum(jnp.max(dh, axis=1) - params.edge_threshold, 0.0)
    slope = 1.0 - n[:, 2]
    dist2 = jnp.sum((cand_xy - nominal_xy[None, :]) ** 2, axis=1)
    foot = jnp.concatenate([cand_xy, h[:, None]], axis=1)
    reach = jnp.linalg.norm(foot - hip_world[None, :], axis=1)
    reach_pen = jnp.maximum(reach - params.reach_max, 0.0) + jnp.maximum(params.reach_min - reach, 0.0)
    cost = params.w_edge * edge + params.w_slope * slope + params.w_distance * dist2 + params.w_reach * reach_pen
    return cost, h


def adapt_footholds(params: FootholdParams, height_normal, nominal_xy, hip_world):
    """Terrain-aware footholds: the cheapest candidate around each nominal foothold.

    nominal_xy: (4, 2); hip_world: (4, 3) predicted HAA positions at touchdown.
    Returns (4, 3) footholds on the terrain surface (z = terrain height, not the foot centre).
    """
    offsets = params.offsets()

    def one(nom, hip):
        cand = nom[None, :] + offsets
        cost, h = foothold_cost(params, height_normal, cand, nom, hip)
        i = jnp.argmin(cost)
        return jnp.concatenate([cand[i], h[i][None]])

    if not params.adapt:
        h, _ = height_normal(nominal_xy)
        return jnp.concatenate([nominal_xy, h[:, None]], axis=1)
    return jax.vmap(one)(nominal_xy, hip_world)
