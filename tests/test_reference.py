"""CoM reference (eq 29-33): plane fit, attitude from the terrain, ZOH horizon."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmpc.control import com_reference as ref


def test_plane_fit_recovers_tilted_plane():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1, 1, (4, 2))
    c = np.array([0.3, 0.2, -0.1])
    z = c[0] + xy @ c[1:]
    coef = ref.fit_plane(jnp.asarray(np.c_[xy, z]))
    np.testing.assert_allclose(coef, c, atol=1e-5)


def test_reference_on_tilted_plane():
    # terrain rising 0.2 m per m forward: pitch nose-up of atan(0.2), roll 0
    feet = jnp.array([[0.4, 0.3], [0.4, -0.3], [-0.4, 0.3], [-0.4, -0.3]])
    plane = lambda xy: 0.1 + 0.2 * xy[..., 0]
    feet3 = jnp.concatenate([feet, plane(feet)[:, None]], axis=1)
    N = 12
    x_ref, theta = ref.com_reference(
        pos=jnp.array([0.0, 0.05, 0.7]),
        yaw=jnp.array(0.0),
        vel_cmd=jnp.array([0.15, 0.0]),
        yaw_rate_cmd=jnp.array(0.0),
        feet_horizon=jnp.broadcast_to(feet3, (N, 4, 3)),
        com_height=0.55,
        horizon=N,
        ts=0.04,
    )
    assert x_ref.shape == (N, 12) and theta.shape == (N, 3)
    np.testing.assert_allclose(theta[:, 1], -np.arctan(0.2), atol=1e-6)
    np.testing.assert_allclose(theta[:, 0], 0.0, atol=1e-6)
    dt = 0.04 * np.arange(1, N + 1)
    np.testing.assert_allclose(x_ref[:, 3], 0.15 * dt, atol=1e-12)  # eq 31 with r_x = 0
    np.testing.assert_allclose(x_ref[:, 4], 0.05, atol=1e-12)
    np.testing.assert_allclose(x_ref[:, 5], 0.1 + 0.2 * x_ref[:, 3] + 0.55 / np.cos(np.arctan(0.2)), atol=1e-6)
    np.testing.assert_allclose(x_ref[:, 6:9], 0.0)  # ω_d = 0 (eq 33)
    np.testing.assert_allclose(x_ref[:, 9:], np.tile([0.15, 0.0, 0.0], (N, 1)))


def test_reference_roll_and_yaw():
    feet = jnp.array([[0.4, 0.3], [0.4, -0.3], [-0.4, 0.3], [-0.4, -0.3]])
    feet3 = jnp.concatenate([feet, (0.1 * feet[:, 1])[:, None]], axis=1)  # left side higher
    x_ref, theta = ref.com_reference(
        jnp.zeros(3),
        jnp.array(0.3),
        jnp.array([0.15, 0.0]),
        jnp.array(0.5),
        jnp.broadcast_to(feet3, (3, 4, 3)),
        0.55,
        3,
        0.04,
    )
    assert bool(jnp.all(theta[:, 0] > 0.05))
    np.testing.assert_allclose(theta[:, 2], 0.3 + 0.5 * 0.04 * np.arange(1, 4), atol=1e-12)  # eq 29


def test_plane_filter_lags_a_step_and_averages_a_flicker():
    ts, tau, n = 0.04, 0.2, 12
    a = ts / (tau + ts)
    flat, tilted = jnp.zeros((n, 3)), jnp.broadcast_to(jnp.array([0.16, 0.0, 0.4]), (n, 3))
    np.testing.assert_array_equal(ref.filter_plane(flat, tilted, ts, 0.0), tilted)  # off
    p = flat
    for k in range(1, 6):  # a constant new plane: reached with the filter's time constant
        p = ref.filter_plane(p, tilted, ts, tau)
        np.testing.assert_allclose(p, (1 - (1 - a) ** k) * tilted, atol=1e-6)
    # the last tick's planes move one step on: a plane that only the far steps saw stays there
    ramp = jnp.arange(n, dtype=jnp.float32)[:, None] * jnp.array([1.0, 0.0, 0.0])
    out = ref.filter_plane(ramp, ramp, ts, tau)
    np.testing.assert_allclose(out[:-1, 0], ramp[:-1, 0] + (1 - a) * 1.0, atol=1e-6)
    # a foothold that flips between two surfaces at every tick: the reference's swing shrinks
    # from the full difference to a / (2 - a) of it once settled
    p = flat
    for k in range(60):
        p = ref.filter_plane(p, tilted if k % 2 else flat, ts, tau)
    q = ref.filter_plane(p, flat, ts, tau)
    swing = float(jnp.max(jnp.abs(p - q)[:, 2]))
    np.testing.assert_allclose(swing, 0.4 * a / (2 - a), rtol=1e-3)  # 0.4 -> 0.036


def test_held_times_hold_the_reference_between_stance_changes():
    # §3.4.5: the reference is built at the stance changes and held (ZOH) until the next one
    from jaxsmpc.control import gait as gt

    g = gt.GaitParams()
    changes, _ = gt.stance_changes(g, 0.0, 0.0)
    # trot, D_f 0.65, 1.4 Hz, from phase 0: changes at phases 0.15, 0.5, 0.65, 1.0 of each cycle, in pairs
    first = np.unique(np.round(np.asarray(changes), 9))[:4]
    np.testing.assert_allclose(first, np.array([0.15, 0.5, 0.65, 1.0]) / 1.4, atol=1e-9)
    dt = np.asarray(ref.held_times(changes, 12, 0.04))
    tk = 0.04 * np.arange(1, 13)
    expect = np.array([max([c for c in first if c <= t + 1e-9], default=0.0) for t in tk])
    np.testing.assert_allclose(dt, expect, atol=1e-12)
    assert dt[0] == 0.0 and dt[1] == 0.0 and np.isclose(dt[2], 0.15 / 1.4)  # 0.107 s: before step 3 (0.12 s)
    # 0.1 s after the build, step k sits at 0.1 + k Ts; step 0 (now) still before the first change
    later = np.asarray(ref.held_times(changes, 3, 0.04, offset=0.1, first=0))
    np.testing.assert_allclose(later, [0.0, 0.15 / 1.4, 0.15 / 1.4], atol=1e-12)
    # a held reference lags a ramp: positions from held times never run ahead of k Ts
    assert np.all(dt <= tk + 1e-12)


def test_supervisor_steers_back_to_the_line_and_heading_within_its_limits():
    """The course's supervisor (eq 29-30's inputs): 0.1 m left of the line and yawed 0.1 rad left,
    it commands a rightward velocity and a rightward yaw rate in proportion, saturating at
    0.1 m/s and 0.3 rad/s; with its gains at 0 (the default) both commands are 0; eq 31 then
    carries the reference back towards the line and eq 29 turns its yaw back."""
    import dataclasses

    from jaxsmpc.control import LoopConfig
    from jaxsmpc.control.plan import supervisor

    cfg = dataclasses.replace(LoopConfig(course="flat"), steer_lateral=0.5, steer_yaw=1.0)
    vy, wz = supervisor(cfg, jnp.array(0.1), jnp.array(0.1))
    np.testing.assert_allclose([float(vy), float(wz)], [-0.05, -0.1], atol=1e-12)
    vy, wz = supervisor(cfg, jnp.array(-2.0), jnp.array(-2.0 * np.pi - 1.0))  # far off, wrapped yaw
    np.testing.assert_allclose([float(vy), float(wz)], [0.1, 0.3], atol=1e-12)
    vy, wz = supervisor(LoopConfig(course="flat"), jnp.array(0.3), jnp.array(0.2))
    assert float(vy) == 0.0 and float(wz) == 0.0
    feet = jnp.array([[0.4, 0.3, 0.0], [0.4, -0.3, 0.0], [-0.4, 0.3, 0.0], [-0.4, -0.3, 0.0]])
    vy, wz = supervisor(cfg, jnp.array(0.1), jnp.array(0.1))
    x_ref, theta = ref.com_reference(
        pos=jnp.array([0.0, 0.1, 0.6]),
        yaw=jnp.array(0.1),
        vel_cmd=jnp.stack([jnp.array(0.15), vy]),
        yaw_rate_cmd=wz,
        feet_horizon=jnp.broadcast_to(feet, (12, 4, 3)),
        com_height=0.55,
        horizon=12,
        ts=0.04,
    )
    assert np.all(np.diff(np.asarray(x_ref[:, 4])) < 0)  # y moves back towards the line
    assert np.all(np.diff(np.asarray(theta[:, 2])) < 0)  # the yaw turns back
    with pytest.raises(ValueError, match="steer_yaw"):
        LoopConfig(course="flat", steer_yaw=-1.0)


def test_foothold_velocity_filter_damps_a_tick_to_tick_oscillation_and_follows_a_step():
    """`plan.filter_velocity` (LoopConfig.foothold_vel_tau): a measured velocity that alternates
    0.15 ± 0.2 m/s from tick to tick (a trunk vibration at half the MPC rate) leaves at most
    a/(2 - a) of its amplitude in the footholds' velocity; a step is followed with the filter's
    time constant (63 % after about tau); tau = 0 and the first tick pass the measurement."""
    from jaxsmpc.control import LoopConfig
    from jaxsmpc.control.plan import filter_velocity

    ts, tau = 0.04, 0.1
    a = ts / (tau + ts)
    v = jnp.array([0.0, 0.0])
    out = []
    for k in range(60):
        meas = jnp.array([0.15 + 0.2 * (-1) ** k, 0.0])
        v = filter_velocity(v, meas, k == 0, ts, tau)
        out.append(float(v[0]))
    tail = np.asarray(out[30:])
    assert np.max(np.abs(tail - 0.15)) <= 1.001 * 0.2 * a / (2 - a)  # the steady-state amplitude
    assert np.max(np.abs(tail - 0.15)) > 0.5 * 0.2 * a / (2 - a)  # damped, not removed: a first-order lag
    v = jnp.zeros(2)
    step = []
    for k in range(1, 11):
        v = filter_velocity(v, jnp.array([1.0, -1.0]), False, ts, tau)
        step.append(float(v[0]))
    # after tau = 2.5 ticks: between the 2nd and 3rd tick's values, around 1 - e^-1
    assert step[1] < 1 - np.exp(-1) < step[2] + 0.05
    assert step[-1] > 0.95 and float(v[1]) == -step[-1]
    m = jnp.array([0.3, 0.1])
    np.testing.assert_array_equal(filter_velocity(jnp.zeros(2), m, False, ts, 0.0), m)
    np.testing.assert_array_equal(filter_velocity(jnp.ones(2), m, True, ts, tau), m)
    with pytest.raises(ValueError, match="foothold_vel_tau"):
        LoopConfig(course="flat", foothold_vel_tau=2.0)
