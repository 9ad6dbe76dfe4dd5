"""The simulation layer: load, batched reset, torque step, accessors; MJX against MuJoCo C."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from scipy.spatial.transform import Rotation

from jaxsmpc.physics import sim
from sims import scenes
from sims.hyq import constants as C


@pytest.fixture(scope="module")
def pallets():
    mj, m = sim.load("pallets", sim.SimConfig())
    return mj, m, scenes.terrain("pallets")


@pytest.fixture(scope="module")
def jit_step():
    return jax.jit(jax.vmap(sim.step, in_axes=(None, 0, 0)))


@pytest.fixture(scope="module")
def jit_observe():
    return jax.jit(jax.vmap(sim.observe, in_axes=(None, 0)))


@pytest.fixture(scope="module")
def reset3(pallets):
    mj, m, t = pallets
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    return sim.reset(m, keys, terrain=t, joint_jitter=0.05)


def test_config_and_load_validate_inputs():
    with pytest.raises(ValueError, match="SimConfig.timestep"):
        sim.SimConfig(timestep=0.5)
    with pytest.raises(ValueError, match="SimConfig.solver"):
        sim.SimConfig(solver="pgs")
    with pytest.raises(ValueError, match="SimConfig.contact_solref"):
        sim.SimConfig(timestep=0.004, contact_solref=(0.005, 1.0))
    with pytest.raises(ValueError, match="course 'moon': unknown"):
        sim.load("moon")


def test_load_applies_config_and_keeps_contacts_few(pallets):
    cfg = sim.SimConfig(timestep=0.004, iterations=3, ls_iterations=5, cone="elliptic", contact_solref=(0.03, 1.0))
    mj, m = sim.load("flat", cfg)
    assert mj.opt.timestep == 0.004 and mj.opt.iterations == 3 and mj.opt.ls_iterations == 5
    assert mj.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    np.testing.assert_allclose(mj.geom_solref[:, 0], 0.03)
    # the MJCF as stored carries the default config (for MuJoCo C users of the XML files)
    raw = sim.scene_model("pallets")
    default = sim.SimConfig()
    assert raw.opt.timestep == default.timestep and raw.opt.iterations == default.iterations
    assert raw.opt.ls_iterations == default.ls_iterations and raw.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert raw.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and raw.opt.impratio == default.impratio
    np.testing.assert_allclose(raw.geom_solref, np.broadcast_to(default.contact_solref, raw.geom_solref.shape))
    np.testing.assert_allclose(raw.geom_solimp, np.broadcast_to(default.contact_solimp, raw.geom_solimp.shape))
    # every candidate contact pairs one foot or shin with one terrain geom: the trunk capsule does
    # not collide (sim.non_foot_clearance checks it), the robot never collides with itself
    mj, m, _ = pallets
    robot = {mj.geom(n).id for n in (*C.FOOT_GEOMS, *C.SHIN_GEOMS)}
    terrain = {mj.geom("ground").id} | {mj.geom(f"pallet{i}").id for i in range(3)}
    from mujoco.mjx._src import collision_driver

    pairs = list(collision_driver.geom_pairs(mj))
    assert len(pairs) == len(robot) * len(terrain)
    for g1, g2, _ in pairs:
        assert len({g1, g2} & robot) == 1 and len({g1, g2} & terrain) == 1
    assert mjx_ncon(m) == 16 + 32  # one contact per foot and terrain geom, two per shin and terrain geom
    # without shin collisions (the earlier model) only the feet collide
    mj0, m0 = sim.load("pallets", sim.SimConfig(shin_collisions=False))
    assert len(list(collision_driver.geom_pairs(mj0))) == len(C.FOOT_GEOMS) * len(terrain)
    assert mjx_ncon(m0) == 16


def mjx_ncon(m):
    from mujoco import mjx

    return mjx.make_data(m)._impl.contact.dist.shape[0]


def test_reset_stands_on_the_terrain(pallets, reset3):
    mj, m, t = pallets
    d = reset3
    assert d.qpos.shape == (3, 19)
    np.testing.assert_allclose(d.qpos[:, 3:7], [[1, 0, 0, 0]] * 3)
    np.testing.assert_array_equal(d.qvel, 0.0)
    assert not np.allclose(d.qpos[0, 7:], d.qpos[1, 7:])  # per-trial jitter
    assert np.max(np.abs(d.qpos[:, 7:] - C.STAND_JOINT_POSE)) <= 0.05
    again = sim.reset(m, jax.random.split(jax.random.PRNGKey(0), 3), terrain=t, joint_jitter=0.05)
    np.testing.assert_array_equal(again.qpos, d.qpos)  # seeded
    feet = jax.vmap(sim.foot_positions, in_axes=(None, 0))(m, d)
    bottoms = feet[..., 2] - C.FOOT_RADIUS
    np.testing.assert_allclose(bottoms.min(axis=1), 0.0, atol=1e-12)  # lowest foot touches
    assert jax.typeof(d.time).weak_type is False
    # standing on top of the last (highest) pallet: feet touch its top
    top = scenes.course("pallets").boxes[2]
    d = sim.reset(m, jax.random.split(jax.random.PRNGKey(1), 3), terrain=t, xy=(top.x, top.y), yaw=top.yaw)
    feet = jax.vmap(sim.foot_positions, in_axes=(None, 0))(m, d)
    np.testing.assert_allclose(feet[..., 2] - C.FOOT_RADIUS, top.top, atol=1e-12)
    np.testing.assert_allclose(jax.vmap(sim.base_euler)(d)[:, 2], top.yaw, atol=1e-12)
    with pytest.raises(ValueError, match="joint_jitter"):
        sim.reset(m, jax.random.split(jax.random.PRNGKey(0), 2), joint_jitter=1.0)


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_step_does_not_recompile_and_contacts_are_feet(pallets, reset3, jit_step, jit_observe):
    mj, m, _ = pallets
    tau = jnp.zeros((3, 12))
    d = reset3
    for _ in range(3):
        d = jit_step(m, d, tau)
    assert jit_step._cache_size() == 1  # reset output and step output have the same types
    obs = jit_observe(m, d)
    assert obs.foot_contact.shape == (3, 4) and obs.non_foot_contact.shape == (3,)
    assert bool(obs.foot_contact.any(axis=1).all()) and not bool(obs.non_foot_contact.any())
    assert bool(jax.vmap(sim.is_finite)(d).all())
    # a trunk lying on the ground is a non-foot contact
    low = d.replace(qpos=d.qpos.at[:, 2].set(0.05))
    low = jit_step(m, low, tau)
    assert bool(jax.vmap(sim.non_foot_contact, in_axes=(None, 0))(m, low).all())
    assert bool(jit_observe(m, low).non_foot_contact.all())


def test_non_foot_clearance_is_mujocos_capsule_distance(pallets):
    """The fall detectors' analytic distance to the terrain against MuJoCo C's capsule-plane and
    capsule-box collisions, with the capsules made to collide and a wide margin so that MuJoCo
    reports the distance of every nearby pair: random trunk poses and joint angles over the
    pallets, touching or not."""
    mj, m, _ = pallets
    spec = mujoco.MjSpec.from_string(
        scenes.scene_xml(scenes.course("pallets")),  # compiled anew: the broad
        include={"hyq.xml": C.model_path("hyq").read_bytes()},
    )
    for n in C.NON_FOOT_GEOMS:  # phase's bounding volumes only hold the geoms that collide
        spec.geom(n).contype, spec.geom(n).margin = 1, 0.3
    for n in C.FOOT_GEOMS:
        spec.geom(n).contype = 0
    ref = spec.compile()
    caps = [ref.geom(n).id for n in C.NON_FOOT_GEOMS]
    rd = mujoco.MjData(ref)
    rng = np.random.default_rng(0)
    qs = []
    for _ in range(120):
        q = np.zeros(19)
        q[:3] = rng.uniform(0.5, 5.0), rng.uniform(-0.6, 0.6), rng.uniform(0.05, 0.6)
        mujoco.mju_euler2Quat(q[3:7], rng.normal(0.0, 0.4, 3), "xyz")
        q[7:] = C.STAND_JOINT_POSE + rng.normal(0.0, 0.5, 12)
        qs.append(q)
    qs = np.array(qs)
    dtype = m.opt.timestep.dtype
    ours = jax.jit(jax.vmap(lambda q: sim.non_foot_clearance(m, sim.refresh(m, mjx_data(m).replace(qpos=q)))))(
        jnp.asarray(qs, dtype)
    )
    ours = np.asarray(ours)
    theirs = np.full(ours.shape, np.inf)
    for i, q in enumerate(qs):
        rd.qpos[:] = q
        mujoco.mj_forward(ref, rd)
        n = rd.ncon
        g1, g2, dist = rd.contact.geom1[:n], rd.contact.geom2[:n], rd.contact.dist[:n]
        for j, g in enumerate(caps):
            sel = (g1 == g) | (g2 == g)
            if sel.any():
                theirs[i, j] = dist[sel].min()
    near = theirs < 0.25
    assert near.sum() > 100 and (theirs < 0).sum() > 40  # both sides of contact are exercised
    # touching or not: the same answer everywhere
    np.testing.assert_array_equal(ours[near] < 0, theirs[near] < 0)
    # apart: the same distance (touching, MuJoCo's capsule-box depth is its own estimate, not the
    # signed distance, so only the sign is compared there)
    apart = near & (theirs >= 0)
    assert apart.sum() > 60
    tol = 1e-9 if dtype == np.float64 else 2e-5
    np.testing.assert_allclose(ours[apart], theirs[apart], atol=tol)
    # far from everything: no contact (MuJoCo reports none within the margin)
    assert (ours[~near] > 0.2).all()


def mjx_data(m):
    from mujoco import mjx

    return mjx.make_data(m)


def test_accessors_against_mujoco_c(pallets, jit_observe):
    mj, m, _ = pallets
    rng = np.random.default_rng(3)
    md = mujoco.MjData(mj)
    md.qpos[:3] = [0.4, -0.2, 0.7]
    md.qpos[3:7] = Rotation.from_euler("ZYX", [0.7, 0.2, -0.3]).as_quat(scalar_first=True)
    md.qpos[7:] = C.STAND_JOINT_POSE + rng.uniform(-0.2, 0.2, 12)
    md.qvel[:] = rng.normal(size=18)
    mujoco.mj_forward(mj, md)
    mujoco.mj_subtreeVel(mj, md)
    from mujoco import mjx

    d = mjx.put_data(mj, md)
    # stale derived fields must not matter: observe() recomputes them
    d = d.replace(site_xpos=jnp.zeros_like(d.site_xpos), subtree_com=jnp.zeros_like(d.subtree_com))
    obs = jax.tree_util.tree_map(lambda x: x[0], jit_observe(m, jax.tree_util.tree_map(lambda x: x[None], d)))
    R = md.xmat[mj.body("trunk").id].reshape(3, 3)
    np.testing.assert_allclose(obs.theta, [-0.3, 0.2, 0.7], atol=1e-12)  # (roll, pitch, yaw)
    np.testing.assert_allclose(obs.omega, R @ md.qvel[3:6], atol=1e-12)
    np.testing.assert_allclose(obs.base_vel, md.qvel[:3])
    np.testing.assert_allclose(obs.com_pos, md.subtree_com[mj.body("trunk").id], atol=1e-12)
    np.testing.assert_allclose(obs.com_vel, md.subtree_linvel[mj.body("trunk").id], atol=1e-10)
    np.testing.assert_allclose(obs.feet, [md.site(s).xpos for s in C.FOOT_SITES], atol=1e-12)
    np.testing.assert_allclose(obs.q, md.qpos[7:])
    np.testing.assert_allclose(obs.qd, md.qvel[6:])
    np.testing.assert_allclose(sim.quat_to_rotation(obs.base_quat), R, atol=1e-12)


def test_mjx_step_matches_mujoco_c(pallets, reset3, jit_step):
    mj, m, _ = pallets

    d = reset3  # element 0 is compared; the batch of 3 reuses the compiled step
    tau = jnp.asarray(np.random.default_rng(0).uniform(-40, 40, (3, 12)))
    md = mujoco.MjData(mj)
    md.qpos[:] = np.asarray(d.qpos[0])
    for k in range(20):
        md.ctrl[:] = np.asarray(tau[0])
        mujoco.mj_step(mj, md)
        d = jit_step(m, d, tau)
        np.testing.assert_allclose(np.asarray(d.qpos[0]), md.qpos, atol=1e-4, err_msg=f"step {k}")
    np.testing.assert_allclose(np.asarray(d.qvel[0]), md.qvel, atol=1e-2)


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_foot_forces_carry_the_weight(pallets):
    """Standing under a joint PD, the terrain's forces on the four feet sum to the robot's weight,
    with no net horizontal force, and their moment about the CoM vanishes (a body at rest: L̇ = 0)
    while about a point 0.1 m ahead of it it is the weight's lever; feet lifted off carry nothing."""
    mj, m, t = pallets
    d = sim.reset(m, jax.random.split(jax.random.PRNGKey(1), 1), terrain=t)
    q0 = jnp.asarray(C.STAND_JOINT_POSE)

    @jax.jit
    def settle(d):
        def body(d, _):
            tau = 400.0 * (q0 - d.qpos[:, 7:]) - 15.0 * d.qvel[:, 6:] + d.qfrc_bias[:, 6:]
            return jax.vmap(sim.step, in_axes=(None, 0, 0))(m, d, tau), None

        d, _ = jax.lax.scan(body, d, None, length=250)
        com = sim.com_position(m, jax.tree.map(lambda x: x[0], d))
        moments = [
            jax.vmap(sim.foot_moment, in_axes=(None, 0, None))(m, d, com + off)[0]
            for off in (jnp.zeros(3), jnp.array([0.1, 0.0, 0.0]))
        ]
        return jax.vmap(sim.foot_forces, in_axes=(None, 0))(m, d)[0], d, moments

    f, d, (at_com, ahead) = settle(d)
    weight = mj.body_subtreemass[sim.trunk_body_id(mj)] * 9.81
    f = np.asarray(f)
    assert f.shape == (4, 3) and np.all(f[:, 2] > 0.1 * weight / 4)
    assert abs(f[:, 2].sum() - weight) < 0.03 * weight
    assert np.linalg.norm(f[:, :2].sum(axis=0)) < 0.03 * weight
    # L̇ about the CoM of a robot at rest: under 1 % of the weight's moment over 1 m
    assert np.linalg.norm(np.asarray(at_com)) < 0.01 * weight
    # about a point 0.1 m ahead of the CoM, (p − a) × f adds −a × F = (0, 0.1 W, 0)
    np.testing.assert_allclose(
        np.asarray(ahead) - np.asarray(at_com), [0.0, 0.1 * f[:, 2].sum(), 0.0], atol=0.01 * weight * 0.1
    )

    @jax.jit
    def lifted(d):  # one step 0.2 m higher (jitted: an eager MJX step dispatches hundreds of tiny programs)
        up = d.replace(qpos=d.qpos.at[:, 2].add(0.2))
        up = jax.vmap(sim.step, in_axes=(None, 0, 0))(m, up, jnp.zeros((1, 12)))
        return jax.vmap(sim.foot_forces, in_axes=(None, 0))(m, up)

    assert np.all(np.asarray(lifted(d)) == 0.0)


_FOOT_ON_PLANE = """<mujoco><worldbody><geom type="plane" size="1 1 0.1" friction="1 0.005 0.0001"/>
<body pos="0 0 0.02"><joint type="slide" axis="1 0 0"/><joint type="slide" axis="0 1 0"/><joint type="slide" axis="0 0 1"/>
<geom type="sphere" size="0.02" mass="2" friction="1 0.005 0.0001"/></body></worldbody></mujoco>"""


@pytest.mark.parametrize(
    "cone, angle, slides",
    [
        ("pyramidal", 0.0, False),
        ("pyramidal", 45.0, True),  # MuJoCo's pyramid: |f_x| + |f_y| <= μ f_z
        ("elliptic", 0.0, False),
        ("elliptic", 45.0, False),  # Coulomb's cone: |f_t| <= μ f_z
    ],
)
def test_the_friction_cone_of_the_plant_against_the_controllers_pyramid(cone, angle, slides):
    """A foot-sized point mass on a μ = 1 plane, pushed with 0.85 of its weight (the corner of the
    thesis's pyramid, eq 48, at 0.6 per axis): the elliptic cone holds it in every direction;
    MuJoCo's pyramidal cone lets it slide along the diagonals, where its friction is μ/√2
    (docs/design.md#thesis-preset-elliptic-friction-cone)."""
    m = sim.configure(mujoco.MjModel.from_xml_string(_FOOT_ON_PLANE), sim.SimConfig(cone=cone))
    mx = mjx.put_model(m, impl="jax")
    w = 2.0 * 9.81 * 0.85 * np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle)), 0.0])
    d = mjx.make_data(mx)
    d = d.replace(xfrc_applied=d.xfrc_applied.at[1, :3].set(jnp.asarray(w, d.xfrc_applied.dtype)))

    @jax.jit
    def pushed(d):
        return jax.lax.fori_loop(0, 250, lambda _, d: mjx.step(mx, d), d)  # 0.5 s, the push from the start

    moved = float(np.hypot(*np.asarray(pushed(d).qpos[:2])))
    if slides:
        assert moved > 0.05, moved  # μ/√2 < 0.85: about 0.17 m in 0.5 s
    else:
        assert moved < 0.015, moved  # held: the soft contact's deflection and creep, 2-10 mm


# MJX's culling as the thesis preset uses it on the pallet course (SimConfig.max_geom_pairs / max_contact_points)
from jaxsmpc.control.config import CULLING_PALLETS as CULLED  # noqa: E402


def _poses_near_the_pallets(m, n=48, seed=0):
    """n standing poses spread over the pallet course (on the ground, astride edges, on tops) with
    jittered joints, sunk 20-100 mm into the terrain so that feet and some shins penetrate."""
    rng = np.random.default_rng(seed)
    t = scenes.terrain("pallets")
    x = rng.uniform(0.3, 5.0, n)
    y = rng.uniform(-0.25, 0.25, n)
    yaw = rng.uniform(-0.4, 0.4, n)
    joints = np.asarray(C.STAND_JOINT_POSE)[None] + rng.uniform(-0.2, 0.2, (n, 12))
    sink = rng.uniform(0.02, 0.10, n)
    qpos = jax.vmap(lambda j, xy, w: sim.standing_qpos(m, t, j, xy, w))(
        jnp.asarray(joints), jnp.asarray(np.stack([x, y], 1)), jnp.asarray(yaw)
    )
    return qpos.at[:, 2].add(-jnp.asarray(sink))


@pytest.mark.slow  # two compiles of the thesis plant's step: the slow lane (README)
def test_contact_culling_keeps_every_contact_of_the_pallet_course():
    """With the culling settings every pose near the pallets steps to the same state as without
    (float64, to round-off: the kept contacts are the same, in another order), with a third of
    the contacts; the poses include feet and shins that penetrate boxes and the ground."""
    cfg = sim.SimConfig(cone="elliptic")
    mj_ref, ref = sim.load("pallets", cfg)
    mj_cul, cul = sim.load("pallets", sim.SimConfig(cone="elliptic", **CULLED))
    assert mj_cul.nnumeric == 2 and mj_ref.nnumeric == 0
    qpos = _poses_near_the_pallets(ref)

    def one_step(m):
        def f(q):
            d = mjx.make_data(m).replace(qpos=q)
            d = sim.step(m, d, jnp.zeros(12))
            return d.qvel, jnp.sum(d._impl.contact.dist < 0), d._impl.contact.dist.shape[0]

        return jax.jit(jax.vmap(f))

    v_ref, n_ref, ncon_ref = one_step(ref)(qpos)
    v_cul, n_cul, ncon_cul = one_step(cul)(qpos)
    assert int(ncon_ref[0]) == 48 and int(ncon_cul[0]) == 16
    np.testing.assert_array_equal(n_cul, n_ref)  # every penetrating contact kept
    assert 6 <= int(np.max(n_ref)) <= 16  # some poses have many contacts, none more than are kept
    shins = jax.vmap(lambda q: sim.non_foot_contacts(ref, sim.refresh(ref, mjx.make_data(ref).replace(qpos=q))))(qpos)
    assert int(np.sum(np.asarray(shins)[:, 1:])) >= 3  # and some a shin in the terrain
    np.testing.assert_allclose(np.asarray(v_cul), np.asarray(v_ref), rtol=1e-7, atol=1e-7)


def test_the_thesis_preset_culls_on_the_pallet_course_only():
    from jaxsmpc import control

    on = control.named_loop("thesis", course="pallets").sim
    assert (on.max_geom_pairs, on.max_contact_points) == (CULLED["max_geom_pairs"], CULLED["max_contact_points"])
    from pathlib import Path

    drawn = str(Path(__file__).resolve().parents[1] / "sweeps" / "courses" / "random_pallets.toml")
    for course in ("flat", drawn):
        off = control.named_loop("thesis", course=course).sim
        assert (off.max_geom_pairs, off.max_contact_points) == (0, 0)
    with pytest.raises(ValueError, match="SimConfig.max_geom_pairs"):
        sim.SimConfig(max_geom_pairs=-1)
