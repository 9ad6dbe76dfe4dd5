"""The standing demo: joint PD + gravity compensation holds HyQ for 3 s in MJX (4 trials)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmpc.physics import sim, stand
from sims.hyq import constants as C


@pytest.fixture(scope="module")
def result():
    return stand.run(trials=4, duration=3.0, scene="flat", seed=0, jitter=0.02, chunk=3.0)


def test_stand_holds_height_for_3s(result):
    r = result
    assert r["trials"] == 4 and r["sim_s"] == pytest.approx(3.0)
    assert r["finite"].all()
    np.testing.assert_array_less(np.abs(r["height"] - r["nominal"]), 0.02)
    # after settling onto all four feet (0.5 s), the height stays within 2 cm all along
    np.testing.assert_array_less(np.abs(r["min_height"] - r["nominal"]), 0.02)
    np.testing.assert_array_less(np.abs(r["max_height"] - r["nominal"]), 0.02)
    np.testing.assert_array_equal(r["feet_in_contact"], 4)
    assert not r["non_foot_contact"].any()
    # the nominal is the touching-feet standing height of the SRDF pose
    assert r["nominal"] == pytest.approx(C.SRDF_STAND_ROOT_HEIGHT + C.FOOT_RADIUS, abs=1e-4)


def test_gravity_compensation_carries_the_weight():
    import mujoco
    from mujoco import mjx

    mj, m = sim.load("flat")
    md = mujoco.MjData(mj)
    md.qpos[:] = np.concatenate([[0, 0, 0.6, 1, 0, 0, 0], C.STAND_JOINT_POSE])
    mujoco.mj_forward(mj, md)  # at rest: qfrc_bias is the gravity force
    d = mjx.put_data(mj, md)

    @jax.jit
    def forces(d):
        jc = stand.foot_jacobians(m, d)
        return jnp.linalg.pinv(jc[:, :6].T) @ d.qfrc_bias[:6], stand.gravity_compensation(m, d), jc

    f, tau_g, jc_mjx = forces(d)
    # the joint torques that produce those foot forces balance the joint rows of the bias
    feet = [md.site(s).xpos for s in C.FOOT_SITES]
    jc = []
    for p, leg in zip(feet, C.LEGS):
        jacp = np.zeros((3, mj.nv))
        mujoco.mj_jac(mj, md, jacp, None, p, mj.body(C.LEG_BODIES[leg][2]).id)
        jc.append(jacp)
    jc = np.concatenate(jc)  # MuJoCo C's foot Jacobians
    np.testing.assert_allclose(jc_mjx, jc, atol=1e-12)
    np.testing.assert_allclose(jc[:, :6].T @ np.asarray(f), md.qfrc_bias[:6], atol=1e-9)  # base rows
    np.testing.assert_allclose(jc[:, 6:].T @ np.asarray(f) + np.asarray(tau_g), md.qfrc_bias[6:], atol=1e-9)
    fz = f.reshape(4, 3)[:, 2]
    # ground pushes up on the feet with the whole weight (qfrc_bias at rest = gravity)
    assert float(fz.sum()) == pytest.approx(C.TOTAL_MASS * C.GRAVITY, rel=1e-6)
    # shared by all four feet, front-left most (the trunk CoM is at +x, +y of its frame)
    np.testing.assert_allclose(fz, C.TOTAL_MASS * C.GRAVITY / 4, rtol=0.25)
    assert int(jnp.argmax(fz)) == 0


def test_stand_config_validates():
    with pytest.raises(ValueError, match="StandConfig.kp"):
        stand.StandConfig(kp=-1.0)
