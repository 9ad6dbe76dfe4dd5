"""Per-trial worlds: drawn courses and robots as batched MJX model data, one compiled program."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxsmpc.control import LoopConfig
from jaxsmpc.control.logs import Outcome
from jaxsmpc.evaluator import draws, run_trials
from jaxsmpc.evaluator.study import StudyError, parse_study
from jaxsmpc.physics import sim, world
from sims import scenes
from sims.hyq import constants as C

RANDOM = {
    "name": "random3",
    "goal_after_last": 1.0,
    "boxes": [
        {
            "x": {"uniform": [1.2, 1.4]},
            "top": {"uniform": [0.05, 0.18]},
            "yaw": {"uniform": [-15, 15]},
            "roll": {"uniform": [-5, 5]},
        },
        {"spacing": {"uniform": [1.4, 1.6]}, "top": {"uniform": [0.05, 0.18]}, "pitch": {"uniform": [-4, 4]}},
    ],
}


@pytest.fixture(scope="module")
def nominal():
    spec = scenes.parse_course(RANDOM)
    mj, m = sim.load(spec.nominal())
    return spec, mj, m


def test_world_model_of_a_drawn_course_is_the_model_compiled_from_its_mjcf(nominal):
    """The per-trial fields written into the nominal model equal those MuJoCo compiles from the
    drawn course's own MJCF (to the MJCF's 10 significant digits), and nothing else differs."""
    spec, mj, m = nominal
    for seed in (0, 5):
        course = spec.draw(seed)[0]
        ours = world.host_model(mj, course)
        ref = sim.load(course)[0]
        for f in world.WORLD_FIELDS:
            np.testing.assert_allclose(getattr(ours, f), getattr(ref, f), rtol=1e-8, atol=1e-9, err_msg=f)
        assert not np.allclose(ours.geom_pos, mj.geom_pos)  # the boxes did move
        w = world.world_batch(mj, m, [{"course": course}])
        t = scenes.terrain(course)
        np.testing.assert_array_equal(np.asarray(w.terrain.normals[0]), np.asarray(t.normals))
        assert float(w.goal_x[0]) == course.goal_x


def test_payload_is_a_point_mass_rigidly_fixed_to_the_trunk(nominal):
    """The composite trunk (mass, CoM, principal inertia) gives the same mass matrix and bias
    forces as the trunk with a separate point-mass body welded to it."""
    _, mj, _ = nominal
    m_p, off = 8.0, np.array([0.1, -0.05, 0.08])
    ours = world.host_model(mj, scenes.parse_course(RANDOM).nominal(), payload_mass=m_p, payload_com=off)
    spec = mujoco.MjSpec.from_string(
        scenes.scene_xml(scenes.parse_course(RANDOM).nominal()), include={"hyq.xml": C.model_path("hyq").read_bytes()}
    )
    trunk = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, C.TRUNK_BODY)
    body = spec.body(C.TRUNK_BODY).add_body(name="payload", pos=mj.body_ipos[trunk] + off)
    body.mass, body.ipos, body.inertia, body.explicitinertial = m_p, [0.0, 0.0, 0.0], [1e-12] * 3, True
    ref = spec.compile()
    rng = np.random.default_rng(1)
    for _ in range(3):
        q = np.concatenate([[0.3, -0.2, 0.6], rng.normal(size=4), C.STAND_JOINT_POSE + rng.normal(0, 0.2, 12)])
        q[3:7] /= np.linalg.norm(q[3:7])
        v = rng.normal(size=18)
        out = []
        for mm in (ours, ref):
            d = mujoco.MjData(mm)
            d.qpos[:], d.qvel[:] = q, v
            mujoco.mj_forward(mm, d)
            qm = np.zeros((mm.nv, mm.nv))
            mujoco.mj_fullM(mm, d, qm)
            out.append((qm, d.qfrc_bias.copy()))
        np.testing.assert_allclose(out[0][0], out[1][0], atol=1e-9)
        np.testing.assert_allclose(out[0][1], out[1][1], atol=1e-8)
    assert math.isclose(float(ours.body_subtreemass[trunk]), float(mj.body_subtreemass[trunk]) + m_p, rel_tol=1e-12)


def test_friction_and_torque_limit_and_ranged_settings_in_a_study():
    doc = {
        "study": {"trials": 3},
        "course": RANDOM,
        "fixed": {
            "payload_mass": {"uniform": [0.0, 10.0]},
            "foot_friction": 0.6,
            "torque_limit": 120.0,
            "noise_omega": {"uniform": [0.0, 0.05]},
        },
    }
    st = parse_study(doc)
    row = st.settings[0]
    assert row["payload_mass"] == "uniform(0.0, 10.0)" and row["foot_friction"] == 0.6
    r = [draws.resolve({**row, "seed": s}) for s in range(3)]
    assert len({x["payload_mass"] for x in r}) == 3 and all(0 <= x["payload_mass"] <= 10 for x in r)
    assert r[0] == draws.resolve({**row, "seed": 0})
    mj = sim.load(scenes.parse_course(RANDOM).nominal())[0]
    hm = world.host_model(mj, scenes.parse_course(RANDOM).nominal(), foot_friction=0.6, torque_limit=120.0)
    feet = [mujoco.mj_name2id(hm, mujoco.mjtObj.mjOBJ_GEOM, n) for n in C.FOOT_GEOMS]
    assert np.all(hm.geom_friction[feet, 0] == 0.6) and np.all(hm.geom_friction[hm.geom_conaffinity > 0, 0] == 0.6)
    np.testing.assert_array_equal(hm.actuator_ctrlrange, [[-120.0, 120.0]] * 12)
    with pytest.raises(StudyError, match=r"fixed.payload_mass.uniform\[1\]: 80.0 out of range"):
        parse_study({"fixed": {"payload_mass": {"uniform": [0.0, 80.0]}}})
    with pytest.raises(StudyError, match=r"course.boxes\[0\].top"):
        parse_study({"course": {"goal_x": 5.0, "boxes": [{"x": 1.0, "top": {"uniform": [0.1, 3.0]}}]}})


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_a_batch_on_different_courses_and_robots_compiles_once():
    """Two batches of trials, each trial on its own drawn course with its own payload, friction
    and measurement noise: the second batch (other seeds, so other courses) reuses the compiled
    program of the first."""
    compiles = []

    def on(event, secs, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(secs)

    jax.monitoring.register_event_duration_secs_listener(on)
    cfg = LoopConfig(course=scenes.parse_course(RANDOM), duration=0.12)
    from jaxsmpc.evaluator.schema import course_key

    key = course_key("course", RANDOM)
    logs, worlds = [], []
    for seeds in ([0, 1], [2, 3]):
        c = dict(
            preset=np.array(["MPC", "SMPC"]),
            course=np.array([key, key]),
            seed=np.array(seeds),
            payload_mass=np.array([0.0, 6.0]),
            foot_friction=np.array([0.8, 1.0]),
            noise_omega=np.array([0.0, 0.02]),
            mpc_model=np.array(["nominal", "drawn"]),
        )
        worlds.append(draws.world_of_columns(cfg, c))
        n0 = len(compiles)
        log = jax.block_until_ready(run_trials(cfg, c))
        logs.append((log, compiles[n0:]))
    (log0, first), (log1, second) = logs
    # the closed loop compiled in the first batch only: its jitted program holds one executable, and
    # the second batch compiled nothing that takes a second (eager dispatch of a PRNG op may compile
    # a tiny kernel the first time it is used: 0.1-0.3 s)
    assert max(first) > 10.0 and all(t < 1.0 for t in second), (first, second)
    assert not np.array_equal(np.asarray(worlds[0].fields["geom_pos"]), np.asarray(worlds[1].fields["geom_pos"]))
    # trial 1's MPC knows its 6 kg payload, trial 0's is nominal
    np.testing.assert_allclose(np.asarray(worlds[0].mpc_model[0]), [cfg.mpc.mass, cfg.mpc.mass + 6.0])
    for log in (log0, log1):
        assert np.all(np.asarray(log.outcome) == Outcome.TIMEOUT)  # 0.12 s: nobody falls or arrives
        assert np.all(np.isfinite(np.asarray(log.omega)))
    assert not np.allclose(np.asarray(log0.omega[1]), np.asarray(log1.omega[1]))


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_mpc_model_with_the_payload():
    """mpc_model = "drawn": the MPC's centroidal model is the composite of the robot and the point
    mass (the same inertia as the payload's body composite about the shared CoM), the controller
    measures with the payload's body fields, and its planned weight support rises by the payload."""
    from jaxsmpc import mpc

    params = mpc.MPCParams()
    m_p, r = 12.0, np.array([0.08, -0.04, 0.05])
    mass, ib = world.mpc_model_with_payload(params.mass, params.inertia, m_p, r)
    # against the body composite of `world.add_point_mass` (a body of principal moments d, identity axes)
    d = np.array([1.5, 8.0, 9.0])
    tot, com, quat, moments = world.add_point_mass(params.mass, np.zeros(3), np.array([1.0, 0, 0, 0]), d, m_p, r)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    rot = rot.reshape(3, 3)
    mass2, ib2 = world.mpc_model_with_payload(params.mass, np.diag(d), m_p, r)
    assert mass2 == mass == tot
    np.testing.assert_allclose(rot @ np.diag(moments) @ rot.T, ib2, atol=1e-9)
    np.testing.assert_allclose(ib - np.asarray(params.inertia), ib2 - np.diag(d), atol=1e-12)
    assert np.abs(ib2 - np.diag(d)).max() > 0.01

    spec = scenes.parse_course(RANDOM)
    mj, m = sim.load(spec.nominal())
    items = [
        {"course": spec.nominal(), "payload_mass": m_p, "payload_com": tuple(r), "mpc_model": k}
        for k in ("nominal", "drawn")
    ]
    w = world.world_batch(mj, m, items, mpc_nominal=(params.mass, params.inertia))
    np.testing.assert_allclose(np.asarray(w.mpc_model[0]), [params.mass, mass])
    np.testing.assert_allclose(np.asarray(w.mpc_model[1][1]), ib, atol=1e-12)
    trunk = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, C.TRUNK_BODY)
    bm = np.asarray(w.ctl_fields["body_mass"])
    np.testing.assert_allclose(bm[:, trunk], [mj.body_mass[trunk], mj.body_mass[trunk] + m_p])
    assert world.world_batch(mj, m, items[:1], mpc_nominal=(params.mass, params.inertia)).mpc_model is None
    with pytest.raises(ValueError, match="mpc_model"):
        world.world_batch(mj, m, items[1:])

    # one standing robot, four feet down: the planned vertical forces carry the model's weight
    n = params.horizon
    x0 = jnp.zeros(12).at[5].set(0.56)
    feet = jnp.tile(
        jnp.array([[0.37, 0.2, -0.56], [0.37, -0.2, -0.56], [-0.37, 0.2, -0.56], [-0.37, -0.2, -0.56]]), (n, 1, 1)
    )
    x_ref = jnp.tile(x0, (n, 1))
    args = [jnp.stack([a, a]) for a in (x0, x_ref, jnp.zeros((n, 3)), jnp.ones((n, 4), bool), feet)]
    st = mpc.stack_settings([mpc.preset("MPC")] * 2)
    model = (jnp.array([params.mass, mass]), jnp.stack([jnp.asarray(params.inertia), jnp.asarray(ib)]))
    fz = np.asarray(mpc.solve_batch(params, st, *args, model=model).grf[..., 2].sum(-1))
    g = abs(params.gravity)
    np.testing.assert_allclose(fz, [params.mass * g, mass * g], rtol=0.02)
    fz0 = np.asarray(mpc.solve_batch(params, st, *args).grf[..., 2].sum(-1))
    np.testing.assert_allclose(fz0, fz[0], rtol=1e-6)
