"""Footholds: nominal (eq 26-28) and terrain-aware adaptation on the exact heightmap (§3.4.3).

The thesis's Vision-based Foothold Adaptation (VFA) scores a heightmap patch around the nominal
foothold with a CNN trained offline on a heuristic evaluation: terrain roughness and edges, kinematic
limits, collisions, and distance to the nominal foothold. Here the heightmap is the scene's exact
height function, and the heuristic itself is evaluated directly: a fixed grid of candidates around
the nominal foothold is scored and the cheapest candidate wins. Everything is vmapped over legs and
candidates, with static shapes, so it batches over trials.

``height_normal`` below is a callable ``xy (..., 2) -> (height (...,), normal (..., 3))``, e.g.
``functools.partial(sims.scenes.terrain_height_normal, terrain)``; the edge and shin checks use
its height only (that one is fused, so a dropped normal costs nothing). The shin check asks
for the highest terrain within a radius of each shin point; ``height_within`` answers that in
one query on a dilated terrain (`sims.scenes.dilate`), else it is sampled on a 9-point disc.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class FootholdParams:
    """Static foothold-adaptation settings (the VFA criteria of §3.4.3 as a heuristic cost).

    ``search_radius`` / ``grid``: candidates on a grid×grid square of half-width search_radius [m]
    around the nominal foothold. ``search_back`` / ``search_ahead`` / ``grid_ahead`` (default:
    search_radius, search_radius, grid): how far [m] the window reaches behind and ahead of the
    nominal foothold along the trunk's heading and how many candidates span that, for a
    rectangular window aligned with the heading (world x when no heading is given); off by default
    (why: docs/design.md#rectangular-search-window-off).

    ``front_radius`` [m]: terrain that rises ahead of a candidate, along the heading, within this
    distance (beyond edge_radius, at two more points) costs as an edge does: the foot's next swing
    starts there and must rise over it before moving (the VFA's foot-frontal-collision criterion;
    edge_radius turns it off; why: docs/design.md#front_radius).
    ``edge_radius`` [m]: ring radius at which the height difference to the candidate is measured
    (edges and roughness). ``edge_rings``: rings at edge_radius·j/edge_rings, j = 1.., each adding
    its worst height step beyond ``edge_threshold`` [m], so the edge cost grows towards the edge
    (why: docs/design.md#edge_rings-two-rings).

    Weights multiply the cost terms: edge [per m of height difference, summed over the rings],
    slope [1 - n_z], distance [per m² to nominal], reach [per m beyond ``reach_min`` /
    ``reach_max``, the hip-foot distance limits in m], shin [per m the shin dips below
    ``shin_clearance`` above the highest terrain within ``shin_radius`` of it (the shin capsule's
    radius, so a shin that passes just before a step's edge counts as touching it), beyond what it
    dips on flat ground], hold [per m² from the foothold chosen for the same touchdown at the
    previous tick, when the caller gives it: hysteresis against a foothold flickering between two
    near-equal candidates], switch [per m of terrain height between a candidate and that previous
    foothold: hysteresis between surfaces only, so flat ground is unaffected]. Hold and switch are
    off by default (why: docs/design.md#w_hold-and-w_switch-off).

    ``keep_previous``: the foothold chosen for the same touchdown at the previous tick is a
    candidate too, next to the grid, when the caller gives it (the grid moves with the nominal
    foothold); on flat ground it changes nothing, the nominal foothold (cost 0) being a candidate
    (why: docs/design.md#keep_previous-on).

    ``hip_over_candidate``: the shin and reach checks place the hip at its height above the
    terrain under each candidate (the caller's ``hip_world`` is over the nominal foothold), as the
    trunk reference (a plane through the footholds, eq 32) carries it
    (why: docs/design.md#hip_over_candidate-on).

    ``raibert_gain`` [s]: adds k (ṙ - ṙ_d) to the nominal foothold (0 reproduces eq 26 with
    ℓ_s = T_st ṙ_d); the default k ≈ ½ T_st + √(h/g) is the velocity feedback of Raibert's
    heuristic (why: docs/design.md#raibert_gain-velocity-feedback). Leg collision (a VFA
    criterion): the knee is placed by two-link geometry (``thigh``, ``shin``, HFE ``hip_drop``
    below the HAA, in m) in the vertical plane through hip and foot, front knees pointing backward
    and hind knees forward as on HyQ, and the shin is checked against the terrain at touchdown and,
    when the caller gives the hip's position at lift-off, at the end of the stance as well (the
    hip has moved half a step past the foot by then and a hind shin leans furthest forward;
    why: docs/design.md#shin-checked-at-lift-off-too).
    ``adapt``: False returns the nominal footholds on the terrain.
    """

    search_radius: float = 0.12
    grid: int = 13
    search_back: float | None = None
    search_ahead: float | None = None
    grid_ahead: int | None = None
    edge_radius: float = 0.05
    front_radius: float = 0.10
    edge_rings: int = 2
    edge_threshold: float = 0.01
    w_edge: float = 200.0
    w_slope: float = 20.0
    w_distance: float = 60.0
    w_reach: float = 1000.0
    reach_max: float = 0.70
    reach_min: float = 0.30
    raibert_gain: float = 0.45
    w_shin: float = 2000.0
    w_hold: float = 0.0
    w_switch: float = 0.0
    hip_over_candidate: bool = True
    keep_previous: bool = True
    shin_clearance: float = 0.05
    shin_radius: float = 0.02
    thigh: float = 0.35
    shin: float = 0.346
    hip_drop: float = 0.08
    adapt: bool = True

    def __post_init__(self):
        if not 0.0 < self.search_radius <= 0.5:
            raise ValueError(f"search_radius must be in (0, 0.5] m, got {self.search_radius}")
        if not 1 <= self.grid <= 41 or self.grid % 2 == 0:
            raise ValueError(f"grid must be odd in [1, 41], got {self.grid}")
        for name in ("search_back", "search_ahead"):
            v = getattr(self, name)
            if v is not None and not 0.0 <= v <= 0.5:
                raise ValueError(f"{name} must be None or in [0, 0.5] m, got {v}")
        if self.grid_ahead is not None and not 1 <= self.grid_ahead <= 61:
            raise ValueError(f"grid_ahead must be None or in [1, 61], got {self.grid_ahead}")
        if not 0.0 < self.edge_radius <= 0.2:
            raise ValueError(f"edge_radius must be in (0, 0.2] m, got {self.edge_radius}")
        if not self.edge_radius <= self.front_radius <= 0.3:
            raise ValueError(f"front_radius must be in [edge_radius, 0.3] m, got {self.front_radius}")
        if not (isinstance(self.edge_rings, int) and 1 <= self.edge_rings <= 4):
            raise ValueError(f"edge_rings must be an integer in 1..4, got {self.edge_rings!r}")
        if not 0.0 <= self.shin_radius <= 0.1:
            raise ValueError(f"shin_radius must be in [0, 0.1] m, got {self.shin_radius}")
        if not 0.0 <= self.w_hold <= 1e5:
            raise ValueError(f"w_hold must be in [0, 1e5] per m², got {self.w_hold}")
        if not 0.0 <= self.w_switch <= 1e4:
            raise ValueError(f"w_switch must be in [0, 1e4] per m, got {self.w_switch}")
        for name in ("hip_over_candidate", "keep_previous", "adapt"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if not 0.0 < self.reach_min < self.reach_max:
            raise ValueError(f"need 0 < reach_min < reach_max, got {self.reach_min}, {self.reach_max}")

    @property
    def rectangular(self) -> bool:
        """The window differs along the heading (`search_back`, `search_ahead` or `grid_ahead` set)."""
        return any(v is not None for v in (self.search_back, self.search_ahead, self.grid_ahead))

    def offsets(self):
        """(candidates, 2) offsets around the nominal foothold: (ahead, lateral) for a rectangular
        window, world (x, y) for the square one (the same thing at zero yaw)."""
        back = self.search_radius if self.search_back is None else self.search_back
        ahead = self.search_radius if self.search_ahead is None else self.search_ahead
        n_ahead = self.grid if self.grid_ahead is None else self.grid_ahead
        gx, gy = jnp.meshgrid(
            jnp.linspace(-back, ahead, n_ahead),
            jnp.linspace(-self.search_radius, self.search_radius, self.grid),
            indexing="ij",
        )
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


def shin_points(params: FootholdParams, foot, hip, heading, knee_dir, n: int = 12):
    """Points along the shin (knee → 85 % of the way to the foot, where its collision capsule ends)
    for feet ``foot`` (C, 3).

    hip: (3,) HAA position, or (C, 3) one per foot; heading: (2,) unit forward direction;
    knee_dir: +1 knee ahead of the hip-foot line (HyQ's hind legs), -1 behind (front legs).
    Returns (C, n, 3).
    """
    hfe = jnp.broadcast_to(hip, foot.shape) - jnp.array([0.0, 0.0, params.hip_drop])
    d = foot - hfe
    length = jnp.linalg.norm(d, axis=-1, keepdims=True)
    u = d / jnp.maximum(length, 1e-6)
    a = (length**2 + params.thigh**2 - params.shin**2) / (2 * length)
    perp = jnp.sqrt(jnp.maximum(params.thigh**2 - a**2, 0.0))
    fwd = jnp.concatenate([heading, jnp.zeros(1)])
    nrm = fwd[None, :] - jnp.sum(u * fwd[None, :], axis=-1, keepdims=True) * u  # in the plane, ⊥ u
    nrm = nrm / jnp.maximum(jnp.linalg.norm(nrm, axis=-1, keepdims=True), 1e-6)
    knee = hfe + a * u + knee_dir * perp * nrm
    t = jnp.linspace(0.0, 0.85, n)
    return knee[:, None, :] + t[None, :, None] * (foot - knee)[:, None, :]


def shin_dip(params: FootholdParams, height_normal, foot, hip, heading, knee_dir, height_within=None):
    """How far (m) the shin of a leg with feet ``foot`` (C, 3) and HAA at ``hip`` (3,) dips below
    ``shin_clearance`` above the highest terrain within ``shin_radius`` of each shin point, beyond
    what it dips on flat ground at the foot's own height; (C,).

    ``height_within``: a callable ``xy (..., 2) -> (...,)`` giving that highest terrain directly
    (for the courses, `sims.scenes.terrain_height` on ``sims.scenes.dilate(terrain,
    shin_radius)``: one query per shin point). Without it, the highest of ``height_normal`` at
    the point and at 8 points on the circle of radius ``shin_radius`` around it (9 queries, and
    an edge between two circle points is seen only once it is within cos(22.5°)·shin_radius).
    """
    pts = shin_points(params, foot, hip, heading, knee_dir)  # (C, n, 3)
    if height_within is not None:
        top = height_within(pts[..., :2])
    else:
        disc = jnp.concatenate([jnp.zeros((1, 2), foot.dtype), _ring(params.shin_radius).astype(foot.dtype)])
        xy = pts[..., None, :2] + disc  # (C, n, 9, 2)
        h, _ = height_normal(xy.reshape(-1, 2))
        top = jnp.max(h.reshape(xy.shape[:-1]), axis=-1)
    # only terrain above the foot's own ground level counts: the points near the foot are always
    # close to that ground (on flat ground the dip is 0 for every candidate)
    need = params.shin_clearance - pts[..., 2]
    dip = jnp.maximum(top + need, 0.0) - jnp.maximum(foot[:, None, 2] + need, 0.0)
    return jnp.max(jnp.maximum(dip, 0.0), axis=1)


def foothold_cost(
    params: FootholdParams,
    height_normal,
    cand_xy,
    nominal_xy,
    hip_world,
    heading=None,
    knee_dir=None,
    hip_liftoff=None,
    height_within=None,
):
    """Heuristic cost of candidate footholds (the VFA criteria of §3.4.3). Lower is better.

    cand_xy: (C, 2); nominal_xy: (2,); hip_world: (3,) predicted HAA position at touchdown;
    heading (2,) and knee_dir () enable the shin-collision term, checked with the hip at
    ``hip_world`` and, if given, at ``hip_liftoff`` (3,) (the predicted HAA position at the end of
    the stance); height_within: see `shin_dip`. Returns (cost (C,), height (C,)).
    """
    h, n = height_normal(cand_xy)
    hip = jnp.broadcast_to(hip_world, (cand_xy.shape[0], 3))
    if params.hip_over_candidate:  # the hip rides at its height above the terrain under each candidate
        h_nom, _ = height_normal(nominal_xy[None, :])
        hip = hip.at[:, 2].add(h - h_nom[0])
    k = params.edge_rings
    radii = params.edge_radius * jnp.arange(1, k + 1, dtype=cand_xy.dtype) / k
    ring = cand_xy[:, None, None, :] + radii[:, None, None] * _ring(1.0).astype(cand_xy.dtype)[None, :, :]
    h_ring, _ = height_normal(ring.reshape(-1, 2))
    dh = jnp.abs(h_ring.reshape(cand_xy.shape[0], k, -1) - h[:, None, None])
    # edges and roughness: the worst height step on each ring (radii edge_radius·j/edge_rings),
    # beyond a small dead band, summed over the rings: with several rings, a candidate nearer an
    # edge costs more than one just inside edge_radius of it
    edge = jnp.sum(jnp.maximum(jnp.max(dh, axis=2) - params.edge_threshold, 0.0), axis=1)
    slope = 1.0 - n[:, 2]
    dist2 = jnp.sum((cand_xy - nominal_xy[None, :]) ** 2, axis=1)
    foot = jnp.concatenate([cand_xy, h[:, None]], axis=1)
    reach = jnp.linalg.norm(foot - hip, axis=1)
    reach_pen = jnp.maximum(reach - params.reach_max, 0.0) + jnp.maximum(params.reach_min - reach, 0.0)
    if heading is not None and params.front_radius > params.edge_radius:
        # a rise ahead (the next swing's frontal collision), beyond the rings
        d = params.edge_radius + (params.front_radius - params.edge_radius) * jnp.array([0.5, 1.0], cand_xy.dtype)
        ahead = cand_xy[:, None, :] + d[None, :, None] * heading[None, None, :]
        h_ahead, _ = height_normal(ahead.reshape(-1, 2))
        rise = jnp.max(h_ahead.reshape(cand_xy.shape[0], -1), axis=1) - h
        edge = edge + jnp.maximum(rise - params.edge_threshold, 0.0)
    cost = params.w_edge * edge + params.w_slope * slope + params.w_distance * dist2 + params.w_reach * reach_pen
    if heading is not None:
        dip = shin_dip(params, height_normal, foot, hip, heading, knee_dir, height_within)
        if hip_liftoff is not None:
            lift = hip + (hip_liftoff - hip_world)[None, :]
            dip = jnp.maximum(dip, shin_dip(params, height_normal, foot, lift, heading, knee_dir, height_within))
        cost = cost + params.w_shin * dip
    return cost, h


KNEE_DIR = (-1.0, -1.0, 1.0, 1.0)  # HyQ: front knees point backward, hind knees forward


def adapt_footholds(
    params: FootholdParams,
    height_normal,
    nominal_xy,
    hip_world,
    heading=None,
    hip_liftoff=None,
    previous=None,
    hold=None,
    height_within=None,
):
    """Terrain-aware footholds: the cheapest candidate around each nominal foothold.

    nominal_xy: (4, 2); hip_world: (4, 3) predicted HAA positions at touchdown; heading: (2,)
    unit forward direction of the trunk (enables the shin-collision criterion; legs LF, RF, LH, RH);
    hip_liftoff: (4, 3) predicted HAA positions at the following lift-off (the shin is checked
    there too); previous (4, 3) with hold (4,) bool (default: every leg): the footholds chosen for
    the same touchdowns at the previous tick, on the terrain surface (a candidate of its own with
    ``keep_previous``, and the ``w_hold`` and ``w_switch`` terms, where hold); height_within: the
    shin check's "highest terrain within shin_radius" (see `shin_dip`). Returns (4, 3) footholds
    on the terrain surface (z = terrain height, not the foot centre).
    """
    offsets = params.offsets().astype(nominal_xy.dtype)
    if params.rectangular and heading is not None:  # (ahead, lateral) -> world
        offsets = offsets[:, :1] * heading[None, :] + offsets[:, 1:] * jnp.stack([-heading[1], heading[0]])[None, :]
    knee = jnp.asarray(KNEE_DIR, dtype=nominal_xy.dtype)

    use_hold = previous is not None and params.w_hold > 0.0
    use_switch = previous is not None and params.w_switch > 0.0
    use_prev = previous is not None and params.keep_previous

    def one(nom, hip, hip_lo, kd, prev, hd):
        cand = nom[None, :] + offsets
        if use_prev:  # the previous tick's foothold for this touchdown (else the nominal, again)
            cand = jnp.concatenate([cand, jnp.where(hd, prev[:2], nom)[None, :]], axis=0)
        cost, h = foothold_cost(
            params,
            height_normal,
            cand,
            nom,
            hip,
            heading,
            kd if heading is not None else None,
            hip_lo if hip_liftoff is not None else None,
            height_within,
        )
        if use_hold:
            cost = cost + jnp.where(hd, params.w_hold, 0.0) * jnp.sum((cand - prev[None, :2]) ** 2, axis=1)
        if use_switch:
            cost = cost + jnp.where(hd, params.w_switch, 0.0) * jnp.abs(h - prev[2])
        i = jnp.argmin(cost)
        return jnp.concatenate([cand[i], h[i][None]])

    if not params.adapt:
        h, _ = height_normal(nominal_xy)
        return jnp.concatenate([nominal_xy, h[:, None]], axis=1)
    lo = hip_world if hip_liftoff is None else hip_liftoff  # placeholders for the vmap where unused
    prev = hip_world if previous is None else previous
    hd = jnp.ones(4, bool) if hold is None else hold
    return jax.vmap(one)(nominal_xy, hip_world, lo, knee, prev, hd)
