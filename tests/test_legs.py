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


def test_swing_step_delay_clears_the_edge_it_steps_down_from():
    """Stepping down 12 cm with step_delay 0.15: the foot is above its foothold by s = 0.7 and still
    above its lift-off height there, so it descends past the edge in place; stepping up it rises
    in place until s = 0.3; a level swing is unchanged; velocity is the derivative of position."""
    T, delay, extra = 0.25, 0.15, 0.15
    s = jnp.linspace(0, 1, 401)
    traj = lambda p0, pf, apex, sd: tuple(map(np.asarray, jax.vmap(  # noqa: E731
        lambda si: legs.swing_trajectory(p0, pf, apex, si, T, delay, sd))(s)))
    p0, pf, apex = jnp.array([0.0, 0.1, 0.14]), jnp.array([0.3, 0.1, 0.02]), 0.24
    pos, vel, _ = traj(p0, pf, apex, extra)
    base = traj(p0, pf, apex, 0.0)[0]
    sn = np.asarray(s)
    at = sn >= 1 - delay - extra
    np.testing.assert_allclose(pos[at, 0], pf[0], atol=1e-12)
    assert pos[at, 2][0] > float(p0[2]) + 0.02  # still 2 cm above the lift-off height
    assert base[np.argmax(sn >= 1 - delay - extra), 0] < float(pf[0]) - 0.01  # without it: short of the foothold
    np.testing.assert_allclose(pos[sn <= delay, 0], p0[0], atol=1e-12)
    np.testing.assert_allclose(pos[:, 2], base[:, 2], atol=1e-12)
    np.testing.assert_allclose(pos[[0, -1]], jnp.stack([p0, pf]), atol=1e-12)
    fd = np.gradient(pos, sn * T, axis=0)
    np.testing.assert_allclose(fd[2:-2], vel[2:-2], atol=0.05 * np.abs(vel).max())
    up, _, _ = traj(pf, p0, apex, extra)  # the reverse swing, stepping up
    np.testing.assert_allclose(up[sn <= delay + extra, 0], pf[0], atol=1e-12)
    level = jnp.array([0.3, 0.1, 0.14])
    np.testing.assert_allclose(traj(p0, level, apex, extra)[0], traj(p0, level, apex, 0.0)[0], atol=1e-12)
