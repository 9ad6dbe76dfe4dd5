"""Leg kinematics, swing trajectories and torque laws."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmpc.control import legs

GEOM = legs.LegGeometry()
STAND = jnp.array([[-0.2, 0.75, -1.5], [-0.2, 0.75, -1.5], [-0.2, -0.75, 1.5], [-0.2, -0.75, 1.5]])


def _urdf_fk(q):
    """Foot positions by chaining the URDF's joint origins (rpy, xyz) and z axes: an independent FK."""

    def rpy(r, p, y):
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
        rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        return rz @ ry @ rx

    def rotz(a):
        return rpy(0, 0, a)

    h = np.pi / 2
    chains = {
        0: [((0, h, np.pi), (0.3735, 0.207, 0)), ((h, 0, 0), (0.08, 0, 0)), ((0, 0, 0), (0.35, 0, 0))],
        1: [((0, h, 0), (0.3735, -0.207, 0)), ((-h, 0, 0), (0.08, 0, 0)), ((0, 0, 0), (0.35, 0, 0))],
        2: [((0, h, np.pi), (-0.3735, 0.207, 0)), ((h, 0, 0), (0.08, 0, 0)), ((0, 0, 0), (0.35, 0, 0))],
        3: [((0, h, 0), (-0.3735, -0.207, 0)), ((-h, 0, 0), (0.08, 0, 0)), ((0, 0, 0), (0.35, 0, 0))],
    }
    out = []
    for leg in range(4):
        r, p = np.eye(3), np.zeros(3)
        for j, (o_rpy, o_xyz) in enumerate(chains[leg]):
            p = p + r @ np.array(o_xyz)
            r = r @ rpy(*o_rpy) @ rotz(q[leg, j])
        out.append(p + r @ np.array([0.346, 0, 0]))
    return np.array(out)


def test_fk_matches_urdf_chain():
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = np.asarray(STAND) + rng.uniform(-0.3, 0.3, (4, 3))
        np.testing.assert_allclose(legs.forward_kinematics(GEOM, jnp.asarray(q)), _urdf_fk(q), atol=1e-12)


def test_standing_pose_feet_below_hips():
    p = legs.forward_kinematics(GEOM, STAND)
    np.testing.assert_allclose(p[:, 0], np.array(GEOM.hip)[:, 0], atol=0.01)
    assert np.all(np.sign(p[:, 1]) == np.array(GEOM.side))  # feet outside the hips (abducted)
    assert np.all(p[:, 2] < -0.5)


def test_ik_inverts_fk():
    rng = np.random.default_rng(1)
    q = STAND + jnp.asarray(rng.uniform(-0.25, 0.25, (4, 3)))
    p = legs.forward_kinematics(GEOM, q)
    q2, ok = legs.inverse_kinematics(GEOM, p)
    assert bool(jnp.all(ok))
    np.testing.assert_allclose(q2, q, atol=1e-9)
    np.testing.assert_allclose(legs.forward_kinematics(GEOM, q2), p, atol=1e-9)


def test_ik_takes_many_targets_per_leg_and_range_excess_measures_the_joint_ranges():
    """Leg i's targets p[i, ...] give the same angles as one (4, 3) call per slice; the standing
    pose is inside every range, and a hind hip (HFE) turned 0.1 rad past its lower limit reads 0.1."""
    rng = np.random.default_rng(2)
    q = STAND[:, None, :] + jnp.asarray(rng.uniform(-0.25, 0.25, (4, 5, 3)))
    p = jnp.stack([legs.forward_kinematics(GEOM, q[:, j]) for j in range(5)], axis=1)  # (4, 5, 3)
    q2, ok = legs.inverse_kinematics(GEOM, p)
    assert q2.shape == (4, 5, 3) and ok.shape == (4, 5) and bool(jnp.all(ok))
    np.testing.assert_allclose(q2, q, atol=1e-9)
    stand_feet = legs.forward_kinematics(GEOM, STAND)
    np.testing.assert_allclose(legs.range_excess(GEOM, stand_feet, 0.0), 0.0, atol=0.0)
    past = STAND.at[3, 1].set(-1.2217304764 - 0.1)
    ex = legs.range_excess(GEOM, legs.forward_kinematics(GEOM, past), 0.0)
    np.testing.assert_allclose(ex, [0.0, 0.0, 0.0, 0.1], atol=1e-9)
    np.testing.assert_allclose(legs.range_excess(GEOM, legs.forward_kinematics(GEOM, past), 0.05)[3], 0.15, atol=1e-9)
    far = stand_feet.at[2, 2].add(-1.0)
    assert float(legs.range_excess(GEOM, far, 0.0)[2]) == 1.0


def test_ik_unreachable_is_finite_and_flagged():
    p = legs.forward_kinematics(GEOM, STAND).at[0, 2].add(-1.0)
    q, ok = legs.inverse_kinematics(GEOM, p)
    assert bool(jnp.all(jnp.isfinite(q))) and not bool(ok[0]) and bool(jnp.all(ok[1:]))


def test_jacobian_matches_finite_differences():
    q = STAND + 0.1
    jac = legs.jacobian(GEOM, q)
    eps = 1e-6
    for j in range(3):
        dq = jnp.zeros((4, 3)).at[:, j].set(eps)
        fd = (legs.forward_kinematics(GEOM, q + dq) - legs.forward_kinematics(GEOM, q - dq)) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, j], fd, atol=1e-8)


def test_swing_trajectory_endpoints_and_apex():
    p0 = jnp.array([0.0, 0.1, 0.02])
    pf = jnp.array([0.2, 0.12, 0.16])
    apex = 0.30
    T = 0.25
    pos0, vel0, _ = legs.swing_trajectory(p0, pf, apex, jnp.array(0.0), T)
    pos1, vel1, _ = legs.swing_trajectory(p0, pf, apex, jnp.array(1.0), T)
    posm, velm, _ = legs.swing_trajectory(p0, pf, apex, jnp.array(0.5), T)
    np.testing.assert_allclose(pos0, p0, atol=1e-12)
    np.testing.assert_allclose(pos1, pf, atol=1e-12)
    np.testing.assert_allclose(vel0, 0.0, atol=1e-12)
    np.testing.assert_allclose(vel1, 0.0, atol=1e-12)
    assert abs(float(posm[2]) - apex) < 1e-12 and abs(float(velm[2])) < 1e-12
    s = jnp.linspace(0, 1, 201)
    pos, vel, acc = jax.vmap(lambda si: legs.swing_trajectory(p0, pf, apex, si, T))(s)
    assert float(pos[:, 2].max()) <= apex + 1e-12
    # velocity is the time derivative of position (ds/dt = 1/T)
    fd = np.gradient(np.asarray(pos), np.asarray(s) * T, axis=0)
    np.testing.assert_allclose(fd[2:-2], vel[2:-2], atol=2e-2)


def test_stance_torque_is_jacobian_transpose():
    q = STAND
    jac = legs.jacobian(GEOM, q)
    f = jnp.tile(jnp.array([0.0, 0.0, 200.0]), (4, 1))
    tau = legs.stance_torque(legs.LegControlParams(stance_kd=0.0), jac, f, jnp.zeros((4, 3)), jnp.zeros((4, 3)))
    # virtual work: τ · δq = -F · δp for a small joint motion
    dq = jnp.full((4, 3), 1e-6)
    dp = legs.forward_kinematics(GEOM, q + dq) - legs.forward_kinematics(GEOM, q)
    np.testing.assert_allclose(jnp.sum(tau * dq, axis=1), -jnp.sum(f * dp, axis=1), rtol=1e-4)
    # HFE carries most of a vertical load on a leg with the foot under the hip: knee torque dominates
    assert bool(jnp.all(jnp.abs(tau[:, 2]) > 30.0))


def test_swing_xy_delay_lifts_in_place_first():
    p0 = jnp.array([0.0, 0.1, 0.02])
    pf = jnp.array([0.3, 0.1, 0.14])
    apex, T, delay = 0.30, 0.25, 0.15
    s = jnp.linspace(0, 1, 401)
    pos, vel, _ = map(np.asarray, jax.vmap(lambda si: legs.swing_trajectory(p0, pf, apex, si, T, delay))(s))
    pos0 = np.asarray(jax.vmap(lambda si: legs.swing_trajectory(p0, pf, apex, si, T))(s)[0])
    early = np.asarray(s) <= delay
    late = np.asarray(s) >= 1 - delay
    np.testing.assert_allclose(pos[early, 0], p0[0], atol=1e-12)  # rises in place
    np.testing.assert_allclose(pos[late, 0], pf[0], atol=1e-12)  # sets down in place
    np.testing.assert_allclose(pos[[0, -1]], jnp.stack([p0, pf]), atol=1e-12)
    np.testing.assert_allclose(vel[[0, -1]], 0.0, atol=1e-12)
    np.testing.assert_allclose(pos[:, 2], pos0[:, 2], atol=1e-12)  # same vertical profile
    # a fifth of the way across the foot is higher than without the delay (ellipse: 80 %)
    i = int(np.argmax(np.asarray(pos[:, 0]) >= 0.2 * 0.3))
    i0 = int(np.argmax(np.asarray(pos0[:, 0]) >= 0.2 * 0.3))
    rise = lambda z: (float(z) - 0.02) / (apex - 0.02)  # noqa: E731
    assert rise(pos[i, 2]) > 0.75 and rise(pos0[i0, 2]) < 0.65
    fd = np.gradient(np.asarray(pos), np.asarray(s) * T, axis=0)
    np.testing.assert_allclose(fd[2:-2], vel[2:-2], atol=2e-2)
    with pytest.raises(ValueError, match="swing_xy_delay"):
        legs.LegControlParams(swing_xy_delay=0.3)

    with pytest.raises(ValueError, match="release_steps"):
        legs.LegControlParams(release_steps=-1)
    with pytest.raises(ValueError, match="release_steps"):
        legs.LegControlParams(release_steps=2.5)


def _collisions(p0, pf, apex, delay, face, top, up, r=0.02, n=801):
    """Swing samples whose foot sphere enters a box of height ``top`` beyond (``up``) or before
    x = ``face``, and the lowest foot-centre height above the box's top while over it."""
    s = jnp.linspace(0.0, 1.0, n)
    pos = np.asarray(jax.vmap(lambda si: legs.swing_trajectory(p0, pf, apex, si, 0.25, delay)[0])(s))
    over = pos[:, 0] >= face - r if up else pos[:, 0] <= face + r
    return int(np.sum(over & (pos[:, 2] < top + r - 1e-9))), pos


def test_swing_plan_clears_the_face_it_steps_up_to_and_the_edge_it_steps_down_from():
    """A foot lifting off 2.5 cm before a 0.2 m face hits it on the symmetric swing (delay 0.15)
    and clears it once `swing_plan` holds the horizontal move back until the foot is up; one
    stepping down 0.2 m from 4 cm behind an edge is likewise carried past the edge before it
    descends; a swing over level ground keeps the symmetric delays; velocity stays the
    derivative of position."""
    r, top, c, xy = 0.02, 0.2, 0.03, 0.15

    def timing(x0, x1, z0, zf, box):
        u = np.linspace(0.0, 1.0, 21)
        path_top = jnp.asarray(np.where(box(x0 + (x1 - x0) * u), top, 0.0))
        apex = jnp.asarray(max(z0, zf, top + r) + 0.1)
        p0, pf = jnp.array([x0, 0.0, z0]), jnp.array([x1, 0.0, zf])
        return legs.swing_plan(path_top, p0, pf, apex, r, xy, c, 0.2)[0], apex

    # step up: face at 0.84, dilated by the foot radius
    p0, pf = jnp.array([0.795, 0.0, r]), jnp.array([1.04, 0.0, top + r])
    d, apex = timing(0.795, 1.04, r, top + r, lambda x: x >= 0.84 - r)
    assert float(d[0]) > xy and float(d[1]) == pytest.approx(xy)
    assert _collisions(p0, pf, apex, xy, 0.84, top, True)[0] > 0
    hits, pos = _collisions(p0, pf, apex, d, 0.84, top, True)
    assert hits == 0
    first = np.argmax(
        pos[:, 0] >= 0.84 - r
    )  # where the foot reaches the face: `clearance` above the top (grid-sampled)
    assert pos[first, 2] >= top + r + c - 0.01
    # step down: edge at 0.78
    p0, pf = jnp.array([0.61, 0.0, top + r]), jnp.array([0.826, 0.0, r])
    d, apex = timing(0.61, 0.826, top + r, r, lambda x: x <= 0.78 + r)
    assert float(d[1]) > xy and float(d[0]) == pytest.approx(xy)
    assert _collisions(p0, pf, apex, xy, 0.78, top, False)[0] > 0
    hits, pos = _collisions(p0, pf, apex, d, 0.78, top, False)
    assert hits == 0
    s = np.linspace(0.0, 1.0, 801)
    vel = np.asarray(jax.vmap(lambda si: legs.swing_trajectory(p0, pf, apex, si, 0.25, d)[1])(jnp.asarray(s)))
    fd = np.gradient(pos, s * 0.25, axis=0)
    np.testing.assert_allclose(fd[2:-2], vel[2:-2], atol=0.05 * np.abs(vel).max())
    # level ground: nothing to clear
    d, _ = timing(0.0, 0.3, r, r, lambda x: x > 10.0)
    np.testing.assert_allclose(np.asarray(d), [xy, xy], atol=1e-12)
    with pytest.raises(ValueError, match="swing_max_delay"):
        legs.LegControlParams(swing_max_delay=0.31)
    with pytest.raises(ValueError, match="swing_clearance"):
        legs.LegControlParams(swing_clearance=-0.01)
    with pytest.raises(ValueError, match="touchdown_gain"):
        legs.LegControlParams(touchdown_gain=-1.0)


def test_swing_plan_keeps_a_hind_leg_stepping_down_inside_its_joint_range():
    """The right-hind step off the thesis course's second pallet as the closed loop met it (trunk
    pitched 3.7° at 0.18 m/s, lift-off 4 cm before the far face, touchdown 6 cm past it): the
    nominal swing asks the hip (HFE) for -1.32 rad, past its -1.22 rad limit, so the foot trails
    its plan. With the joint check, `swing_plan` lowers the apex and moves the horizontal cubic so
    that every joint stays in range along the whole path, and the foot still clears the edge; a
    level swing well inside the ranges keeps the nominal delays and apex."""
    from sims.hyq import constants as hyq

    r, top, face, t_sw = hyq.FOOT_RADIUS, 0.126, 3.30, 0.24
    c, sn = np.cos(np.deg2rad(3.7)), np.sin(np.deg2rad(3.7))
    rot = jnp.array([[c, 0.0, sn], [0.0, 1.0, 0.0], [-sn, 0.0, c]])
    base, v = jnp.array([3.543, 0.362, 0.664]), jnp.array([0.18, 0.0, 0.0])
    legs_p0 = jnp.tile(jnp.array([3.196, 0.128, top + r]), (4, 1))
    legs_pf = jnp.tile(jnp.array([3.361, 0.06, r]), (4, 1))
    u = np.linspace(0.0, 1.0, 21)
    path_top = jnp.tile(jnp.asarray(np.where(3.196 + 0.165 * u <= face + r, top, 0.0)), (4, 1))
    apex0 = jnp.full(4, top + r + 0.10)

    def excess(pos, s, margin=0.01):  # the trunk moves on at v until each sample's time
        trunk = base + (t_sw * s)[None, None, None, :, None] * v
        return legs.range_excess(GEOM, (pos - trunk) @ rot, margin)

    def hind_path(delay, apex):
        s = jnp.linspace(0.0, 1.0, 401)
        pos = jax.vmap(lambda si: legs.swing_trajectory(legs_p0[3], legs_pf[3], apex, si, t_sw, delay)[0])(s)
        rel = (pos - base - (t_sw * s)[:, None] * v) @ rot
        return pos, np.asarray(legs.range_excess(GEOM, jnp.broadcast_to(rel, (4,) + rel.shape), 0.0)[3])

    args = (path_top, legs_p0, legs_pf, apex0, r, 0.15, 0.03, 0.2)
    d0, a0 = legs.swing_plan(*args)
    _, ex0 = hind_path(d0[3], a0[3])
    assert ex0.max() > 0.08  # HFE -1.32 against -1.22
    d1, a1 = legs.swing_plan(*args, apex_drops=(0.0, 0.02, 0.04, 0.06), joint_excess=excess)
    pos1, ex1 = hind_path(d1[3], a1[3])
    assert ex1.max() < 2e-3 and float(a1[3]) < float(a0[3])
    assert _collisions(legs_p0[3], legs_pf[3], a1[3], d1[3], face, top, False, r=r)[0] == 0
    # level ground, the foot under the hip: nothing to change
    base_flat = jnp.array([3.55, 0.33, 0.66])
    under_hips = jnp.asarray(hyq.HIP_POSITIONS).at[:, 2].set(r - 0.66) + base_flat
    flat0, flatf = under_hips.at[:, 0].add(-0.06), under_hips.at[:, 0].add(0.09)

    def excess_flat(pos, s):
        return legs.range_excess(GEOM, pos - base_flat - (t_sw * s)[None, None, None, :, None] * v, 0.01)

    flat_args = (jnp.zeros((4, 21)), flat0, flatf, jnp.full(4, r + 0.10), r, 0.15, 0.03, 0.2)
    d2, a2 = legs.swing_plan(*flat_args, apex_drops=(0.0, 0.02, 0.04, 0.06), joint_excess=excess_flat)
    np.testing.assert_allclose(np.asarray(d2), 0.15, atol=1e-12)
    np.testing.assert_allclose(np.asarray(a2), r + 0.10, atol=1e-12)
    with pytest.raises(ValueError, match="swing_apex_drop"):
        legs.LegControlParams(swing_apex_drop=0.2)
    with pytest.raises(ValueError, match="swing_joint_margin"):
        legs.LegControlParams(swing_joint_margin=-0.1)
    with pytest.raises(ValueError, match="swing_joint_check"):
        legs.LegControlParams(swing_joint_check=1)
