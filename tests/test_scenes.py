"""Course data, the exact terrain function, and the stored scene MJCF against each other."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from sims import scenes

PALLETS = scenes.course("pallets")


def _hn(name, xy):
    c = name if isinstance(name, scenes.Course) else scenes.course(name)
    h, n = scenes.terrain_height_normal(scenes.terrain(c), jnp.asarray(xy, jnp.float64))
    return np.asarray(h), np.asarray(n)


def test_builtin_courses_are_the_course_files_of_the_pallet_and_flat_courses():
    """The course files hold exactly the course data that the code held before they existed."""
    deg = math.pi / 180.0
    assert scenes.builtin_names() == ("flat", "pallets")
    assert scenes.COURSES["flat"] == scenes.Course("flat", (), goal_x=5.5)
    assert PALLETS == scenes.Course(
        "pallets",
        (
            scenes.Box(x=1.3, y=0.0, top=0.08, yaw=8 * deg),
            scenes.Box(x=2.9, y=0.05, top=0.12, yaw=-12 * deg, roll=3.5 * deg),
            scenes.Box(x=4.5, y=-0.05, top=0.16, yaw=5 * deg),
        ),
        goal_x=5.5,
    )


def test_pallet_course_matches_spec():
    boxes = PALLETS.boxes
    assert len(boxes) == 3
    assert all({b.length, b.width} == {0.8, 1.2} for b in boxes)
    assert len({round(b.yaw, 6) for b in boxes}) == 3  # different yaw
    tilted = [b for b in boxes if b.roll != 0.0 or b.pitch != 0.0]
    assert len(tilted) == 1 and max(abs(tilted[0].roll), abs(tilted[0].pitch)) <= 6 * math.pi / 180
    for b in boxes:  # every point of every top face lies in [0.08, 0.16] m
        corners = np.array([[sx * b.length / 2, sy * b.width / 2, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
        z = b.top + (corners @ b.rotation.T)[:, 2]
        assert z.min() >= 0.08 - 1e-9 and z.max() <= 0.16 + 1e-9
    xs = [b.x for b in boxes]
    assert xs == sorted(xs) and xs[0] > 0.37 + 0.5  # ground under HyQ's front feet at the start
    # ground between the pallets along the walking line, and the goal past the last one
    for b0, b1 in zip(boxes, boxes[1:]):
        x = np.linspace(b0.x, b1.x, 400)
        h, _ = _hn("pallets", np.stack([x, np.zeros_like(x)], -1))
        assert (h == 0.0).any()
    h, _ = _hn("pallets", [[PALLETS.goal_x - 0.45, y] for y in (-0.35, 0.0, 0.35)])
    np.testing.assert_array_equal(h, 0.0)


def test_heights_and_normals_at_chosen_points():
    b0, b1, b2 = PALLETS.boxes
    # flat yawed boxes: top height and +z normal at the centre and near a corner (local frame)
    for b in (b0, b2):
        u, v = 0.38, -0.55  # inside the 0.4 x 0.6 half extents
        xy = [b.x + math.cos(b.yaw) * u - math.sin(b.yaw) * v, b.y + math.sin(b.yaw) * u + math.cos(b.yaw) * v]
        h, n = _hn("pallets", [[b.x, b.y], xy])
        np.testing.assert_allclose(h, [b.top, b.top], atol=1e-12)
        np.testing.assert_allclose(n, [[0, 0, 1]] * 2, atol=1e-12)
        # just outside the long side in the yawed frame: ground
        u = 0.41
        xy = [b.x + math.cos(b.yaw) * u, b.y + math.sin(b.yaw) * u]
        h, n = _hn("pallets", [xy])
        assert h[0] == 0.0 and np.allclose(n[0], [0, 0, 1])
    # rolled box: along its local y the top rises by tan(roll) per metre of horizontal distance
    r, yaw = b1.roll, b1.yaw
    for s in (-0.5, 0.0, 0.3, 0.55):
        xy = [b1.x - math.sin(yaw) * s, b1.y + math.cos(yaw) * s]
        h, n = _hn("pallets", [xy])
        np.testing.assert_allclose(h[0], b1.top + s * math.tan(r), atol=1e-12)
        np.testing.assert_allclose(
            n[0], [math.sin(yaw) * math.sin(r), -math.cos(yaw) * math.sin(r), math.cos(r)], atol=1e-12
        )
    # past the high edge, the leaning side face (not the top plane) bounds the solid
    s_edge, z_edge, delta = 0.6 * math.cos(r), b1.top + 0.6 * math.sin(r), 0.002
    s = s_edge + delta
    h, n = _hn("pallets", [[b1.x - math.sin(yaw) * s, b1.y + math.cos(yaw) * s]])
    np.testing.assert_allclose(h[0], z_edge - delta / math.tan(r), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(n[0]), 1.0)
    # flat course and far away: ground
    h, n = _hn("flat", [[1.3, 0.0], [-5, 7]])
    np.testing.assert_array_equal(h, 0.0)
    np.testing.assert_array_equal(n, [[0, 0, 1]] * 2)


def test_jit_vmap_and_broadcasting_agree():
    t = scenes.terrain("pallets")
    xy = jax.random.uniform(jax.random.PRNGKey(1), (7, 5, 2), jnp.float64, -1.0, 6.0)
    h, n = scenes.terrain_height_normal(t, xy)
    assert h.shape == (7, 5) and n.shape == (7, 5, 3)
    hv, nv = jax.jit(jax.vmap(jax.vmap(scenes.terrain_height_normal, (None, 0)), (None, 0)))(t, xy)
    np.testing.assert_allclose(hv, h, atol=1e-12)
    np.testing.assert_allclose(nv, n, atol=1e-12)
    np.testing.assert_allclose(jnp.linalg.norm(n, axis=-1), 1.0, atol=1e-12)


def _broadcast_reference(t, xy):
    """Height and normal by brute force over all (point, box, face) triples at once, in numpy:
    an independent check of the fused per-face loop of `terrain_height_normal`."""
    n, d = np.asarray(t.normals), np.asarray(t.offsets)  # (B, 6, 3), (B, 6)
    rhs = d - np.einsum("bfi,...i->...bf", n[..., :2], xy)  # (..., B, 6)
    nz = n[..., 2]
    upper, lower = nz > 1e-9, nz < -1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = rhs / np.where(upper | lower, nz, 1.0)
    z_top = np.min(np.where(upper, bound, np.inf), axis=-1)
    z_bot = np.max(np.where(lower, bound, -np.inf), axis=-1)
    inside = np.all(np.where(upper | lower, True, rhs >= 0.0), axis=-1) & (z_top >= z_bot)
    box_h = np.where(inside, z_top, -np.inf)  # (..., B)
    face = np.argmin(np.where(upper, bound, np.inf), axis=-1)  # (..., B)
    best = np.argmax(box_h, axis=-1)
    h = np.take_along_axis(box_h, best[..., None], -1)[..., 0]
    nrm = n[best, np.take_along_axis(face, best[..., None], -1)[..., 0]]
    on = h > 0.0
    return np.where(on, h, 0.0), np.where(on[..., None], nrm, [0.0, 0.0, 1.0])


def test_fused_terrain_query_equals_brute_force_reference():
    t = scenes.terrain("pallets")
    rng = np.random.default_rng(3)
    # random points plus dense lines across every pallet's edges (the tilted side-face strips)
    pts = [rng.uniform([-0.5, -1.0], [6.0, 1.0], (2002, 2))]
    for b in PALLETS.boxes:
        s = np.linspace(-0.7, 0.7, 401)
        pts += [np.stack([b.x + s, np.full_like(s, b.y + 0.1)], 1), np.stack([np.full_like(s, b.x - 0.1), b.y + s], 1)]
    xy = jnp.asarray(np.concatenate(pts).reshape(-1, 8, 2), jnp.float64)
    h_ref, n_ref = _broadcast_reference(t, np.asarray(xy))
    h = jax.jit(scenes.terrain_height)(t, xy)
    np.testing.assert_allclose(scenes.terrain_height_normal(t, xy)[1], n_ref, atol=1e-12)
    assert h.shape == h_ref.shape
    assert float(jnp.max(h_ref)) > 0.15 and float(jnp.mean(h_ref > 0)) > 0.2  # the points do hit the pallets
    np.testing.assert_allclose(h, h_ref, atol=1e-12)
    np.testing.assert_array_equal(scenes.terrain_height(scenes.terrain("flat"), xy), 0.0)


def test_dilated_terrain_is_the_highest_terrain_within_the_radius():
    t, r = scenes.terrain("pallets"), 0.02
    rng = np.random.default_rng(5)
    xy = rng.uniform([0.5, -0.7], [5.3, 0.7], (6000, 2))
    a = np.linspace(0.0, 2 * np.pi, 96, endpoint=False)
    disc = (np.linspace(0.0, r, 9)[:, None, None] * np.stack([np.cos(a), np.sin(a)], -1)[None]).reshape(-1, 2)
    dense = np.asarray(jax.jit(lambda p: jnp.max(scenes.terrain_height(t, p[:, None] + disc[None]), axis=1))(xy))
    grown = np.asarray(jax.jit(scenes.terrain_height)(scenes.dilate(t, r), xy))
    assert np.mean(grown > scenes.terrain_height(t, xy) + 0.05) > 0.005  # points near the pallets' sides
    assert np.all(grown >= dense - 1e-12)  # never below any terrain in the disc
    # above it only by 2·r·tan(3.5°) near the tilted pallet's edges, or at the boxes' vertical
    # corners (a square, not a round, corner: within √2·r of one)
    corners = np.array(
        [
            b.center[:2] + b.rotation[:2, :2] @ (b.half_size[:2] * s)
            for b in PALLETS.boxes
            for s in ([1, 1], [1, -1], [-1, 1], [-1, -1])
        ]
    )
    near_corner = np.min(np.linalg.norm(xy[:, None] - corners[None], axis=-1), axis=1) < math.sqrt(2) * r
    excess = grown - dense
    assert np.max(excess[~near_corner]) <= 2 * r * math.tan(3.5 * math.pi / 180) + 1e-4
    assert np.mean(excess > 1e-6) < 0.02
    np.testing.assert_array_equal(scenes.dilate(scenes.terrain("flat"), r).offsets.shape, (0, 6))


EXAMPLE = """
name = "tilted"
goal_x = 6.0
friction = 0.8
[ground]
friction = 0.9
[[boxes]]
x = 1.2
y = 0.1
top = 0.1
size = [0.8, 1.2]
yaw = 15
[[boxes]]
spacing = 1.5
top = 0.14
yaw = -10
roll = 5
friction = 0.6
[[boxes]]
spacing = 1.5
y = -0.1
top = 0.12
size = [1.0, 1.0]
yaw = 30
pitch = -6
roll = 3
depth = 0.2
"""


def _ray_heights(m, pts):
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    group = np.array([1, 0, 0, 0, 0, 0], np.uint8)  # terrain geoms only (robot geoms: groups 1, 3)
    geomid = np.zeros(1, np.int32)
    out = np.empty(len(pts))
    for i, (x, y) in enumerate(pts):
        out[i] = 1.0 - mujoco.mj_ray(m, d, np.array([x, y, 1.0]), np.array([0.0, 0.0, -1.0]), group, 1, -1, geomid)
    return out


def _probe_points(course, n=300):
    rng = np.random.default_rng(0)
    # random points over the course plus dense lines across each box's edges
    pts = [rng.uniform([0.0, -1.0], [6.0, 1.0], (n, 2))]
    for b in course.boxes:
        x = np.linspace(b.x - 0.7, b.x + 0.7, 141)
        pts += [
            np.stack([x, np.full_like(x, b.y + 0.2)], -1),
            np.stack([np.full_like(x, b.x + 0.1), x - b.x + b.y], -1),
        ]
    return np.concatenate(pts)


@pytest.mark.parametrize("source", ["file", "pallets"])
def test_mujoco_ray_casts_on_the_generated_model_match_terrain_function(source, tmp_path):
    """A course read from a file (yawed, rolled, pitched boxes; spacing; frictions) and the built-in
    pallet course: MuJoCo ray casts on the model compiled from the generated MJCF give the terrain
    function's heights."""
    from jaxsmpc.physics import sim

    if source == "file":
        path = tmp_path / "tilted.toml"
        path.write_text(EXAMPLE)
        spec = scenes.load_spec(str(path))
        c = scenes.course(str(path))
        assert c == spec.nominal() and not spec.is_random and [b.x for b in c.boxes] == [1.2, 2.7, 4.2]
        assert c.boxes[1].roll == 5 * (math.pi / 180) and c.boxes[2].pitch == -6 * (math.pi / 180)
    else:
        c = PALLETS
    m = sim.scene_model(c)
    pts = _probe_points(c)
    h, _ = _hn(c, pts)
    # the MJCF carries 10 significant digits: ~1e-9 m in a box's position, up to cot(6°) times
    # that in height on the steep side face of the pitched box
    np.testing.assert_allclose(_ray_heights(m, pts), h, atol=1e-9 if source == "pallets" else 2e-8)
    assert (h > 0).sum() > 100 and (h == 0).sum() > 100
    if source == "file":  # frictions: the ground's, the course's, a box's own
        fr = {
            mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g): m.geom_friction[g, 0]
            for g in range(m.ngeom)
            if m.geom_conaffinity[g]
        }
        assert fr == {"ground": 0.9, "pallet0": 0.8, "pallet1": 0.6, "pallet2": 0.8}


def test_course_file_errors_name_the_field_and_range(tmp_path):
    def bad(text, match):
        path = tmp_path / "c.toml"
        path.write_text(text)
        with pytest.raises(scenes.CourseError, match=match):
            scenes.load_spec(str(path))

    bad(
        "goal_x = 5\n[[boxes]]\nx = 1\ntop = 1.5\n",
        r"boxes\[0\]\.top: 1\.5 out of range, allowed a number in \[0\.005, 1\] m",
    )
    bad("goal_x = 5\n[[boxes]]\nx = 1\ntop = 0.1\nyaw = {uniform = [0, 200]}\n", r"boxes\[0\]\.yaw\.uniform\[1\]: 200")
    bad("goal_x = 5\n[[boxes]]\nx = 1\ntop = 0.1\ncolour = 1\n", r"boxes\[0\]\.colour: unknown key")
    bad("goal_x = 5\n[[boxes]]\nspacing = 1\ntop = 0.1\n", r"boxes\[0\]: give exactly one of x and spacing")
    bad("goal_x = 5\n[[boxes]]\nx = 1\n", r"boxes\[0\]\.top: missing")
    bad("[[boxes]]\nx = 1\ntop = 0.1\n", r"exactly one of goal_x")
    bad("goal_x = 5\nfriction = 0\n", r"course\.friction: 0 out of range")
    bad("goal_x = 5\n[[boxes]]\nx = 1\ntop = 0.1\nsize = [2, 2]\npitch = 20\ndepth = 0.01\n", r"boxes\[0\]: .*lifts")
    bad("goal_x = 5\n[[boxes]]\nx = 1\ntop = 0.1\ntop = 0.2\n", r"not valid TOML")
    with pytest.raises(scenes.CourseError, match="course 'nope.toml'|not found"):
        scenes.load_spec("nope.toml")


def test_ranges_are_drawn_per_seed_within_their_bounds():
    spec = scenes.parse_course(
        {
            "name": "random",
            "goal_after_last": 1.0,
            "boxes": [
                {"x": {"uniform": [1.2, 1.4]}, "top": {"uniform": [0.05, 0.18]}, "yaw": {"uniform": [-15, 15]}},
                {"spacing": {"uniform": [1.4, 1.8]}, "top": 0.1, "roll": {"uniform": [-5, 5]}},
            ],
        }
    )
    assert spec.is_random
    c0, cols0 = spec.draw(7)
    assert spec.draw(7) == (c0, cols0) and spec.draw(8)[0] != c0
    for seed in range(50):
        c, cols = spec.draw(seed)
        assert 1.2 <= c.boxes[0].x <= 1.4 and 0.05 <= c.boxes[0].top <= 0.18
        assert 1.4 <= c.boxes[1].x - c.boxes[0].x <= 1.8 and c.goal_x == c.boxes[1].x + 1.0
        assert abs(cols["course_box0_yaw"]) <= 15 and abs(c.boxes[1].roll) <= 5 * math.pi / 180 + 1e-15
        assert cols["course_top_max"] == max(c.boxes[0].top, 0.1) and cols["course_spacing_min"] >= 1.4
    assert scenes.parse_course(scenes.spec_table(spec)) == spec  # the table form reads back
    np.testing.assert_allclose(spec.nominal().boxes[0].top, 0.115)


def test_unknown_course_is_a_clear_error():
    with pytest.raises(ValueError, match="course 'rocks': unknown"):
        scenes.course("rocks")
