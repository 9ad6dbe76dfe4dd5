"""Trot timing: contact sequence vs duty factor, swing progress and remaining swing time (eq 27-28)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmpc.control import gait as g

GAIT = g.GaitParams()


def test_stance_fraction_matches_duty_factor():
    t = jnp.linspace(0.0, 10 * GAIT.period, 20001)[:-1]
    c = g.in_stance(GAIT, g.leg_phases(GAIT, t, 0.3))
    np.testing.assert_allclose(np.asarray(c).mean(axis=0), 0.65, atol=2e-3)
    # trot: diagonal pairs move together, the pairs half a cycle apart
    np.testing.assert_array_equal(c[:, 0], c[:, 3])
    np.testing.assert_array_equal(c[:, 1], c[:, 2])
    assert not np.any(~c[:, 0] & ~c[:, 1]), "a trot with D_f > 0.5 always has a diagonal pair down"


def test_contact_sequence_resampled_at_ts():
    seq = g.contact_sequence(GAIT, 0.1, 0.2, horizon=12, ts=0.04)
    assert seq.shape == (12, 4) and seq.dtype == jnp.bool_
    for k in range(12):
        ph = (0.2 + (0.1 + 0.04 * k) * 1.4 + np.array(GAIT.offsets)) % 1.0
        np.testing.assert_array_equal(seq[k], ph < 0.65)


def test_swing_progress_and_remaining_time():
    ph = jnp.array([0.1, 0.65, 0.825, 0.999])
    s = g.swing_progress(GAIT, ph)
    np.testing.assert_allclose(s, [0.0, 0.0, 0.5, 0.999 * 0 + (0.999 - 0.65) / 0.35], atol=1e-9)
    dt = g.remaining_swing_time(GAIT, ph)
    np.testing.assert_allclose(dt, [0.0, GAIT.swing_time, 0.5 * GAIT.swing_time, 0.001 / 1.4], atol=1e-9)
    # eq 27 literally: (1 - D_f)/f_step - t_sw
    t_sw = (0.825 - 0.65) / 1.4
    assert abs(float(dt[2]) - ((1 - 0.65) / 1.4 - t_sw)) < 1e-12


def test_touchdown_and_liftoff_times():
    ph = jnp.array([0.0, 0.5, 0.7, 0.95])
    td = g.time_to_touchdown(GAIT, ph)
    lo = g.time_to_liftoff(GAIT, ph)
    np.testing.assert_allclose(td, [(0.65 + 0.35) / 1.4, (0.15 + 0.35) / 1.4, 0.3 / 1.4, 0.05 / 1.4], atol=1e-12)
    np.testing.assert_allclose(lo, [0.65 / 1.4, 0.15 / 1.4, (0.95) / 1.4, 0.7 / 1.4], atol=1e-12)
    dt, kind = g.stance_changes(GAIT, 0.0, 0.0, cycles=2)
    assert dt.shape == (16,) and int(kind.sum()) == 8
    assert np.all(np.diff(np.asarray(dt)) >= 0)


def test_batched_start_phases():
    f = jax.vmap(lambda p: g.contact_sequence(GAIT, 0.0, p, 12, 0.04))
    out = f(jnp.array([0.0, 0.25, 0.5, 0.75]))
    assert out.shape == (4, 12, 4)
    np.testing.assert_array_equal(out[0], out[2][:, [1, 0, 3, 2]])


def test_bad_parameters_rejected():
    with pytest.raises(ValueError, match="duty_factor"):
        g.GaitParams(duty_factor=1.2)
    with pytest.raises(ValueError, match="step_frequency"):
        g.GaitParams(step_frequency=0.0)


def test_start_hold_keeps_mid_swing_legs_down_until_their_touchdown():
    p = g.GaitParams()
    hold = np.asarray(g.start_hold(p, 0.75))  # LF, RH start at phase 0.75 (mid-swing)
    np.testing.assert_allclose(hold, [0.25 / 1.4, 0.0, 0.0, 0.25 / 1.4], atol=1e-12)
    assert np.all(np.asarray(g.start_hold(p, 0.5)) == 0.0)  # every leg starts in stance
    t = np.array([0.0, 0.1, 0.17, 0.2])
    _, stance, s, td = (np.asarray(a) for a in g.schedule(p, jnp.asarray(t), 0.75, jnp.asarray(hold)))
    assert np.all(stance[:3, [0, 3]]) and np.all(s[:3, [0, 3]] == 0.0)
    # after the hold the schedule is the plain one
    plain = [np.asarray(a) for a in g.schedule(p, jnp.asarray(t), 0.75)]
    np.testing.assert_array_equal(stance[3], plain[1][3])
    np.testing.assert_allclose(td[0, 0], hold[0] + p.period)  # lands one cycle after the hold ends
    np.testing.assert_allclose(td[:, 1], plain[3][:, 1])  # unheld legs unchanged
    c = np.asarray(g.contact_sequence(p, 0.0, 0.75, 12, 0.04, whole_interval=True, hold=jnp.asarray(hold)))
    c0 = np.asarray(g.contact_sequence(p, 0.0, 0.75, 12, 0.04, whole_interval=True))
    assert np.all(c[:, 0] | ~c0[:, 0]) and np.all(c[:4, 0]) and not np.any(c0[:4, 0])
    np.testing.assert_array_equal(c[:, 1], c0[:, 1])
