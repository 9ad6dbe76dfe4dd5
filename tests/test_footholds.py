"""Nominal footholds (eq 26) and terrain-aware adaptation away from edges."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmpc.control import footholds as fh


def _box_terrain(xy, x0=0.5, height=0.15):
    """Flat ground with a box of ``height`` for x > x0 (a pallet front edge), exact normals."""
    h = jnp.where(xy[..., 0] > x0, height, 0.0)
    n = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), xy.shape[:-1] + (3,))
    return h, n


def test_nominal_foothold_eq26():
    hip = jnp.array([[0.37, 0.3], [0.37, -0.3], [-0.37, 0.3], [-0.37, -0.3]])
    v = jnp.array([0.15, 0.0])
    dt = jnp.array([0.1, 0.0, 0.0, 0.1])
    p = fh.nominal_footholds(hip, v, v, dt, stance_time=0.464, raibert_gain=0.0)
    np.testing.assert_allclose(p[:, 0], hip[:, 0] + 0.5 * 0.464 * 0.15 + dt * 0.15, atol=1e-12)
    np.testing.assert_allclose(p[:, 1], hip[:, 1], atol=1e-12)


def test_adaptation_avoids_edges_and_keeps_flat_footholds():
    params = fh.FootholdParams()
    hip = jnp.array([[0.5, 0.2, 0.6], [0.9, -0.2, 0.6], [-0.2, 0.2, 0.6], [0.1, -0.2, 0.6]])
    nominal = jnp.array([[0.51, 0.3], [0.8, -0.3], [-0.2, 0.3], [0.49, -0.3]])  # two right at the edge
    out = jax.jit(lambda n, h: fh.adapt_footholds(params, _box_terrain, n, h))(nominal, hip)
    # a flat-ground foothold far from edges stays where it was
    np.testing.assert_allclose(out[2, :2], nominal[2], atol=1e-9)
    np.testing.assert_allclose(out[1, :2], nominal[1], atol=1e-9)
    # footholds near the edge move at least edge_radius away from it and sit on the surface there
    for i in (0, 3):
        assert abs(float(out[i, 0]) - 0.5) >= params.edge_radius - 1e-9
        expected_h = 0.15 if float(out[i, 0]) > 0.5 else 0.0
        assert abs(float(out[i, 2]) - expected_h) < 1e-12
    # no candidate search: the nominal footholds are returned on the surface
    plain = fh.adapt_footholds(fh.FootholdParams(adapt=False), _box_terrain, nominal, hip)
    np.testing.assert_allclose(plain[:, :2], nominal)


def test_edge_rings_grade_the_edge_cost_by_the_distance_to_the_edge():
    """One ring (the earlier default): every candidate within edge_radius of an edge pays the
    same edge cost, so the distance term picks the one nearest the nominal foothold, at the edge
    itself. Two rings (the default): a candidate nearer the edge than edge_radius/2 pays twice, one between the
    rings once, one outside none."""
    cand = jnp.array([[0.505, 0.0], [0.535, 0.0], [0.58, 0.0]])  # 0.5, 3.5, 8 cm past the edge at 0.5
    nom = jnp.array([0.5, 0.0])
    hip = jnp.array([0.5, 0.0, 0.7])
    edge = {}
    for k in (1, 2):
        p = fh.FootholdParams(edge_rings=k, w_distance=0.0, w_slope=0.0, w_reach=0.0)
        edge[k] = np.asarray(fh.foothold_cost(p, _box_terrain, cand, nom, hip)[0]) / p.w_edge
    step = 0.15 - fh.FootholdParams().edge_threshold
    np.testing.assert_allclose(edge[1], [step, step, 0.0], atol=1e-12)
    np.testing.assert_allclose(edge[2], [2 * step, step, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="edge_rings"):
        fh.FootholdParams(edge_rings=0)


def test_front_radius_keeps_a_foothold_off_the_foot_of_a_face_ahead():
    """A nominal foothold 2 cm before a 0.15 m face ahead: with the rings alone (front_radius =
    edge_radius) the cheapest candidate is the nearest one edge_radius from the face, where the
    next swing has to rise 15 cm before moving; with front_radius it is at least that far back
    from the face, or on the box. Behind the trunk's heading the face costs nothing extra."""
    nominal = jnp.array([[0.48, 0.0]])
    hip = jnp.array([[0.45, 0.0, 0.6]])
    heading = jnp.array([1.0, 0.0])
    run = lambda p, hd: fh.adapt_footholds(p, _box_terrain, nominal.repeat(4, 0), hip.repeat(4, 0), heading=hd)  # noqa: E731
    base = fh.FootholdParams(w_shin=0.0)
    rings = run(dataclasses.replace(base, front_radius=base.edge_radius), heading)
    front = run(base, heading)
    assert 0.5 - float(rings[0, 0]) < base.front_radius - 0.02  # ring only: close in front of the face
    x = float(front[0, 0])
    assert 0.5 - x >= base.front_radius - 1e-9 or x >= 0.5 + base.edge_radius - 1e-9
    back = run(base, -heading)  # walking away from the face: the rings alone decide
    np.testing.assert_allclose(
        np.asarray(back),
        np.asarray(run(dataclasses.replace(base, front_radius=base.edge_radius), -heading)),
        atol=1e-12,
    )
    with pytest.raises(ValueError, match="front_radius"):
        fh.FootholdParams(front_radius=0.04)


def test_reach_limit_moves_foothold_towards_hip():
    params = fh.FootholdParams(w_distance=1.0)
    hip = jnp.array([[0.0, 0.0, 0.6]] * 4)
    nominal = jnp.array([[0.45, 0.0]] * 4)  # 0.75 m from the hip: beyond reach_max
    out = fh.adapt_footholds(
        params,
        lambda xy: (jnp.zeros(xy.shape[:-1]), jnp.broadcast_to(jnp.array([0.0, 0, 1]), xy.shape[:-1] + (3,))),
        nominal,
        hip,
    )
    reach = jnp.linalg.norm(out - hip, axis=1)
    assert bool(jnp.all(reach <= params.reach_max + 0.01))
    assert bool(jnp.all(out[:, 0] < 0.45))


def test_shin_collision_keeps_hind_foot_away_from_a_step_ahead():
    # a hind leg (knee ahead of the foot) standing before a 0.16 m step at x = 0.15: its shin would
    # cross the step's face if the foot stayed close to it
    params = fh.FootholdParams(search_radius=0.16, grid=17)
    step = lambda xy: _box_terrain(xy, x0=0.15, height=0.16)
    hip = jnp.array([[0.0, 0.0, 0.62]] * 4)
    nominal = jnp.array([[0.02, 0.0]] * 4)
    out = fh.adapt_footholds(params, step, nominal, hip, heading=jnp.array([1.0, 0.0]))
    # hind legs (knee forward) moved back from the step; their shins clear the terrain
    assert bool(jnp.all(out[2:, 0] < 0.02 - 1e-9))
    for leg in (2, 3):
        assert float(fh.shin_dip(params, step, out[leg : leg + 1], hip[leg], jnp.array([1.0, 0.0]), 1.0)[0]) == 0.0
    # the front legs (knee backward) are not bothered by a step ahead
    np.testing.assert_allclose(out[:2, :2], nominal[:2], atol=1e-9)


def test_shin_is_checked_at_lift_off_and_with_the_capsule_radius():
    # HyQ's hind shin leans furthest forward at the end of the stance, when the hip has moved a
    # step past the foot: a hind foot 0.12 m before an 0.08 m step clears the edge with the hip
    # where it is at touchdown but not at lift-off (the pallet course's hind-shin falls), and only
    # once the shin is a capsule of radius shin_radius rather than its centre line
    params = fh.FootholdParams()
    step = lambda xy: _box_terrain(xy, x0=0.0, height=0.08)
    heading = jnp.array([1.0, 0.0])
    hip = jnp.array([[-0.155, 0.0, 0.62]] * 4)
    lift = hip.at[:, 0].add(0.07)
    nominal = jnp.array([[-0.12, 0.0]] * 4)
    foot = jnp.array([[-0.12, 0.0, 0.0]])
    assert float(fh.shin_dip(params, step, foot, hip[2], heading, 1.0)[0]) == 0.0
    assert float(fh.shin_dip(params, step, foot, lift[2], heading, 1.0)[0]) > 0.01
    thin = fh.FootholdParams(shin_radius=0.0)
    assert float(fh.shin_dip(thin, step, foot, lift[2], heading, 1.0)[0]) == 0.0
    td_only = fh.adapt_footholds(params, step, nominal, hip, heading=heading)
    both = fh.adapt_footholds(params, step, nominal, hip, heading=heading, hip_liftoff=lift)
    np.testing.assert_allclose(td_only[2:, :2], nominal[2:], atol=1e-9)  # touchdown check alone: stays
    assert bool(jnp.all(both[2:, 0] < -0.12 - 1e-9))  # with lift-off: moved back from the step
    for leg in (2, 3):
        for h in (hip, lift):
            assert float(fh.shin_dip(params, step, both[leg : leg + 1], h[leg], heading, 1.0)[0]) == 0.0
    # on flat ground the shin term is zero for every candidate
    flat = lambda xy: _box_terrain(xy, x0=10.0)
    cand = jnp.stack([jnp.linspace(-0.2, 0.2, 9), jnp.zeros(9), jnp.zeros(9)], axis=1)
    np.testing.assert_array_equal(fh.shin_dip(params, flat, cand, lift[2], heading, 1.0), 0.0)


def test_shin_check_on_the_grown_terrain_sees_at_least_the_sampled_disc():
    # `height_within` on `sims.scenes.dilate` (one query per shin point, as the closed loop runs
    # it) against the 9-point disc sampling on the pallet course: never a smaller dip, the same
    # within the grown corners' and tilted top's few millimetres elsewhere
    from sims import scenes

    params = fh.FootholdParams()
    t = scenes.terrain("pallets", jnp.float64)
    hn = lambda xy: scenes.terrain_height_normal(t, xy)
    within = lambda xy: scenes.terrain_height(scenes.dilate(t, params.shin_radius), xy)
    rng = np.random.default_rng(7)
    xy = rng.uniform([0.7, -0.45], [3.6, 0.45], (600, 2))  # around pallets 1 and 2
    foot = jnp.concatenate([xy, hn(jnp.asarray(xy))[0][:, None]], axis=1)
    heading = jnp.array([1.0, 0.0])
    for kd, dx in ((1.0, -0.05), (-1.0, 0.05)):  # hind and front legs
        hips = foot.at[:, 0].add(dx).at[:, 2].add(0.62)
        sampled = jax.vmap(lambda f, h: fh.shin_dip(params, hn, f[None], h, heading, kd)[0])(foot, hips)
        exact = jax.vmap(lambda f, h: fh.shin_dip(params, hn, f[None], h, heading, kd, within)[0])(foot, hips)
        assert float(jnp.mean(sampled > 0.01)) > 0.05  # the shins do meet the pallets' edges
        assert bool(jnp.all(exact >= sampled - 1e-12))
        assert float(jnp.quantile(exact - sampled, 0.95)) < 3e-3


def test_hold_term_keeps_the_previous_foothold_between_near_equal_candidates():
    # nominal foothold at the box's edge: the best candidates lie edge_radius before it on the
    # ground or edge_radius past it on the top, at about the same cost. With w_hold, the foothold
    # chosen at the previous tick for the same touchdown stays; without hold (a new touchdown) or
    # with w_hold = 0 the plain cost decides, as before.
    hip = jnp.array([[0.5, 0.0, 0.6]] * 4)
    nominal = jnp.array([[0.5, 0.0]] * 4)
    plain = fh.adapt_footholds(fh.FootholdParams(), _box_terrain, nominal, hip)
    side = float(plain[0, 0]) > 0.5  # which side the plain cost prefers
    other = jnp.array([[0.44 if side else 0.56, 0.0]] * 4)  # a candidate on the other side
    held = fh.FootholdParams(w_hold=200.0)
    hold = jnp.array([True, False, True, False])
    prev = jnp.concatenate([other, jnp.zeros((4, 1))], axis=1)
    out = fh.adapt_footholds(held, _box_terrain, nominal, hip, previous=prev, hold=hold)
    for leg in (0, 2):
        assert (float(out[leg, 0]) > 0.5) != side
        np.testing.assert_allclose(out[leg, :2], other[leg], atol=0.011)  # the grid spacing is 0.02 m
    np.testing.assert_allclose(out[1], plain[1], atol=1e-12)
    np.testing.assert_allclose(out[3], plain[3], atol=1e-12)
    off = fh.adapt_footholds(fh.FootholdParams(w_hold=0.0), _box_terrain, nominal, hip, previous=prev, hold=hold)
    np.testing.assert_allclose(off, plain, atol=1e-12)


def test_switch_term_keeps_the_surface_and_leaves_flat_ground_alone():
    # the nominal foothold at the box's edge (as above): with w_switch, a foothold chosen on the
    # other surface at the previous tick stays on that surface; on flat ground, where every
    # candidate has the previous foothold's height, the term changes nothing however far away
    # that foothold was (unlike w_hold, which pulls towards it)
    hip = jnp.array([[0.5, 0.0, 0.6]] * 4)
    nominal = jnp.array([[0.5, 0.0]] * 4)
    plain = fh.adapt_footholds(fh.FootholdParams(), _box_terrain, nominal, hip)
    side = float(plain[0, 0]) > 0.5
    prev = jnp.array([[0.3, 0.1, 0.0] if side else [0.7, 0.1, 0.15]] * 4)  # other surface, 0.2 m away
    switch = fh.FootholdParams(w_switch=20.0)
    out = fh.adapt_footholds(switch, _box_terrain, nominal, hip, previous=prev, hold=jnp.array([True, False] * 2))
    for leg in (0, 2):
        assert (float(out[leg, 0]) > 0.5) != side
        assert abs(float(out[leg, 0]) - 0.5) >= switch.edge_radius - 1e-9  # still off the edge
    np.testing.assert_allclose(out[1::2], plain[1::2], atol=1e-12)

    def flat(xy):
        return jnp.zeros(xy.shape[:-1]), jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), xy.shape[:-1] + (3,))

    far = jnp.array([[0.2, -0.3, 0.0]] * 4)
    base = fh.adapt_footholds(fh.FootholdParams(), flat, nominal, hip)
    np.testing.assert_array_equal(fh.adapt_footholds(switch, flat, nominal, hip, previous=far), base)
    pulled = fh.adapt_footholds(fh.FootholdParams(w_hold=200.0), flat, nominal, hip, previous=far)
    assert float(jnp.max(jnp.abs(pulled - base))) > 0.05


def test_keep_previous_keeps_a_foothold_that_the_moving_window_lost():
    # A hind foot before a 16 cm step-up (the pallet course's SMPC fall at pallet 2, moved to a
    # box edge at x = 0.5): the nominal foothold 0.079 m before the edge, the hip 0.045 m behind it.
    # Ground candidates put the forward-pointing hind shin on the edge, and the window's top row
    # (0.501-0.541) lies within edge_radius of it, so the grid alone (one edge ring) picks the edge itself. The
    # previous tick's foothold for this touchdown, 0.053 m past the edge, is kept with
    # keep_previous (the default).
    box = lambda xy: _box_terrain(xy, x0=0.5, height=0.16)  # noqa: E731
    nominal = jnp.array([[0.421, 0.0]] * 4)
    hip = jnp.array([[0.376, 0.0, 0.593]] * 4)
    kw = dict(
        heading=jnp.array([1.0, 0.0]),
        hip_liftoff=hip.at[:, 0].add(0.07),
        previous=jnp.array([[0.553, 0.0, 0.16]] * 4),
        hold=jnp.array([True, True, True, False]),
    )
    one_ring = fh.adapt_footholds(fh.FootholdParams(keep_previous=False, edge_rings=1), box, nominal, hip, **kw)
    grid_only = fh.adapt_footholds(fh.FootholdParams(keep_previous=False), box, nominal, hip, **kw)
    out = fh.adapt_footholds(fh.FootholdParams(keep_previous=True), box, nominal, hip, **kw)
    assert 0.5 < float(one_ring[2, 0]) < 0.5 + 0.005  # one ring: on the edge
    # two rings (the default): the window's row farthest from the edge, 0.041 m past it
    np.testing.assert_allclose(grid_only[2, :2], [0.541, 0.0], atol=1e-9)
    np.testing.assert_allclose(out[2], [0.553, 0.0, 0.16], atol=1e-12)  # kept
    np.testing.assert_allclose(out[3], grid_only[3], atol=1e-12)  # a new touchdown: the grid decides
    np.testing.assert_allclose(out[:2], grid_only[:2], atol=1e-12)  # front legs: the ground is clear
    # on flat ground the nominal foothold (cost 0) stays the choice whatever the previous one was
    flat = lambda xy: _box_terrain(xy, x0=10.0)  # noqa: E731
    np.testing.assert_allclose(
        fh.adapt_footholds(fh.FootholdParams(keep_previous=True), flat, nominal, hip, **kw),
        fh.adapt_footholds(fh.FootholdParams(keep_previous=False), flat, nominal, hip, **kw),
        atol=1e-6,
    )
    with pytest.raises(ValueError, match="keep_previous"):
        fh.FootholdParams(keep_previous=1)


def test_bad_hold_weight_rejected():
    import pytest

    with pytest.raises(ValueError, match="w_hold"):
        fh.FootholdParams(w_hold=-1.0)
    with pytest.raises(ValueError, match="w_switch"):
        fh.FootholdParams(w_switch=-1.0)


def _down_terrain(xy, x0=0.0, height=0.16):
    """A 0.16 m top for x < x0 with flat ground past it (a pallet's rear edge), exact normals."""
    h = jnp.where(xy[..., 0] < x0, height, 0.0)
    return h, jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), xy.shape[:-1] + (3,))


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_rectangular_window_finds_a_foothold_off_the_edge_of_a_step_down():
    # a front foot whose nominal foothold is 8 cm past a step-down edge, the hip over the top: every
    # candidate of the ±0.12 m square is either within edge_radius of the edge or too far below
    # the hip (reach), so the square window picks the edge; a window reaching 0.2 m along the
    # heading finds the top edge_radius or more inside the edge, at a fraction of the cost
    heading = jnp.array([1.0, 0.0])
    hip = jnp.array([[0.04, 0.0, 0.78]] * 4)
    nominal = jnp.array([[0.08, 0.0]] * 4)
    kw = dict(heading=heading, hip_liftoff=hip.at[:, 0].add(0.07))
    square = fh.FootholdParams(hip_over_candidate=False)  # the hip held over the top, as given
    rect = fh.FootholdParams(search_back=0.2, search_ahead=0.2, grid_ahead=21, hip_over_candidate=False)
    out_sq = fh.adapt_footholds(square, _down_terrain, nominal, hip, **kw)
    out_rect = fh.adapt_footholds(rect, _down_terrain, nominal, hip, **kw)
    assert abs(float(out_sq[0, 0])) < square.edge_radius  # the failure the wider window removes
    assert float(out_rect[0, 0]) <= -rect.edge_radius + 1e-9 and float(out_rect[0, 2]) == 0.16

    def cost(p, xy):
        return float(
            fh.foothold_cost(p, _down_terrain, xy[None, :2], nominal[0], hip[0], heading, -1.0, kw["hip_liftoff"][0])[
                0
            ][0]
        )

    assert cost(rect, out_rect[0]) < 0.1 * cost(square, out_sq[0])
    # the window turns with the heading: the same scene rotated by 90° gives the rotated foothold
    rot = jnp.array([[0.0, -1.0], [1.0, 0.0]])  # world = rot @ local

    def rotated(xy):
        return _down_terrain(xy @ rot)  # local = rotᵀ world

    out_r = fh.adapt_footholds(
        rect,
        rotated,
        nominal @ rot.T,
        jnp.concatenate([hip[:, :2] @ rot.T, hip[:, 2:]], 1),
        heading=rot @ heading,
        hip_liftoff=jnp.concatenate([kw["hip_liftoff"][:, :2] @ rot.T, hip[:, 2:]], 1),
    )
    np.testing.assert_allclose(out_r[:, :2], out_rect[:, :2] @ rot.T, atol=1e-9)
    np.testing.assert_allclose(out_r[:, 2], out_rect[:, 2], atol=1e-12)


def test_bad_window_rejected():
    import pytest

    with pytest.raises(ValueError, match="search_ahead"):
        fh.FootholdParams(search_ahead=-0.1)
    with pytest.raises(ValueError, match="grid_ahead"):
        fh.FootholdParams(grid_ahead=0)


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_hip_over_candidate_keeps_a_hind_shin_off_pallet_1s_front_edge():
    # a hind foot (RH) before pallet 1 of the course, its nominal foothold just on the top: the
    # planner placed the hip 0.56 m + over the terrain at the nominal foothold (the top), so a
    # ground candidate at the back of the window looked clear, but the hip rides lower over a
    # foot on the ground and that shin struck the edge (a closed-loop fall at 18.5 s; the
    # situation of that tick, replayed). With hip_over_candidate the shin is checked with the hip
    # at its height above each candidate's terrain, and the foot goes onto the top.
    import functools

    from sims import scenes

    hn = functools.partial(scenes.terrain_height_normal, scenes.terrain("pallets"))
    heading = jnp.array([1.0, 0.0])
    nominal = jnp.array([[2.438, -0.3]] * 4)
    hip = jnp.array([[2.346, -0.206, 0.692]] * 4)
    lift = hip.at[:, 0].add(0.069)
    h_nom = float(hn(nominal[:1])[0][0])

    def dip_at_true_hip(p, foot):  # the shin with the hip 0.692 - h_nom above the foot's terrain
        real = hip[3].at[2].add(foot[2] - h_nom)
        return max(
            float(fh.shin_dip(p, hn, foot[None], real, heading, 1.0)[0]),
            float(fh.shin_dip(p, hn, foot[None], real.at[0].add(0.069), heading, 1.0)[0]),
        )

    old = fh.FootholdParams(hip_over_candidate=False)
    new = fh.FootholdParams()  # the default
    f_old = fh.adapt_footholds(old, hn, nominal, hip, heading=heading, hip_liftoff=lift)[3]
    f_new = fh.adapt_footholds(new, hn, nominal, hip, heading=heading, hip_liftoff=lift)[3]
    assert float(f_old[2]) == 0.0 and dip_at_true_hip(old, f_old) > 0.05  # on the ground, shin 5+ cm too low
    assert float(f_new[2]) > 0.08 and dip_at_true_hip(new, f_new) < 0.005  # on the top, shin clear
    # where candidates share the nominal foothold's terrain (flat ground) nothing changes
    flat_nom = jnp.array([[2.1, -0.3]] * 4)
    flat_hip = jnp.array([[2.0, -0.2, 0.6]] * 4)
    np.testing.assert_array_equal(
        fh.adapt_footholds(new, hn, flat_nom, flat_hip, heading=heading, hip_liftoff=flat_hip.at[:, 0].add(0.07)),
        fh.adapt_footholds(old, hn, flat_nom, flat_hip, heading=heading, hip_liftoff=flat_hip.at[:, 0].add(0.07)),
    )
