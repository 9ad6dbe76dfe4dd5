"""Trunk controller (eq 59): constraints of the solution, wrench tracking on a standing robot, MJX
quantities against MuJoCo C, and the ADMM solution against quadprog on the same QP."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import quadprog

from jaxsmpc import qp as qpsolve
from jaxsmpc.physics import sim
from jaxsmpc.control import trunk

PARAMS = trunk.TrunkParams()
B = 6  # stand, stand + push, trot diagonal A, trot diagonal B (moving), torque-limited, NaN input


def _equilibrium_forces(dyn, stance, extra=np.zeros(6)):
    """Least-norm stance forces with G F = [0, 0, 0, 0, 0, m g] + extra (the standing wrench)."""
    g = np.asarray(trunk.contact_wrench_map(dyn, jnp.asarray(stance, float)))
    mass_g = float(dyn.h[2])  # at rest the bias of the vertical base row is +m g
    w = np.array([0.0, 0.0, 0.0, 0.0, 0.0, mass_g]) + extra
    return np.linalg.lstsq(g, w, rcond=None)[0].reshape(4, 3)


@pytest.fixture(scope="module")
def case():
    mj_model, m = sim.load("flat")
    d = sim.reset(m, jax.random.split(jax.random.PRNGKey(3), B), joint_jitter=0.05)
    rng = np.random.default_rng(0)
    qvel = np.zeros((B, 18))
    qvel[2:5] = rng.normal(size=(3, 18)) * 0.3
    d = d.replace(qvel=jnp.asarray(qvel))
    stance = np.ones((B, 4), bool)
    stance[2] = [True, False, False, True]
    stance[3] = [False, True, True, False]
    ddq = np.zeros((B, 12))
    ddq[2, 3:9] = rng.normal(size=6) * 50.0
    ddq[3, [0, 1, 2, 9, 10, 11]] = rng.normal(size=6) * 50.0

    def program(dd, grf, st, a):
        dyn = jax.vmap(lambda x: trunk.dynamics(m, x, True))(dd)
        out = trunk.solve_batch(PARAMS, m, dd, grf, st, a)
        prob = jax.vmap(lambda y, g, s, aa: trunk.build_qp(PARAMS, y, g, s, aa))(dyn, grf, st, a)
        return out, dyn, prob

    run = jax.jit(program)
    dyn0 = jax.jit(jax.vmap(lambda x: trunk.dynamics(m, x, True)))(d)
    grf = np.zeros((B, 4, 3))
    for b in range(B):
        one = jax.tree.map(lambda a: a[b], dyn0)
        extra = np.zeros(6)
        if b == 1:
            extra = np.array([5.0, -8.0, 2.0, 30.0, -20.0, 0.0])  # a push: torque and shear
        grf[b] = _equilibrium_forces(one, stance[b], extra)
    grf[4] *= 4.0  # four times the weight: the knees cannot hold it within 150 N·m
    grf[5, 0, 0] = np.nan  # a bad element must not poison the others
    out, dyn, prob = run(d, jnp.asarray(grf), jnp.asarray(stance), jnp.asarray(ddq))
    return dict(
        mj_model=mj_model,
        m=m,
        d=d,
        grf=grf,
        stance=stance,
        ddq=ddq,
        out=jax.tree.map(np.asarray, out),
        dyn=jax.tree.map(np.asarray, dyn),
        prob=jax.tree.map(np.asarray, prob),
    )


GOOD = [0, 1, 2, 3, 4]


def test_status_and_bad_element(case):
    out = case["out"]
    assert np.all(out.status[GOOD] == qpsolve.Status.SOLVED), out.status
    assert not np.any(out.fallback[GOOD])
    assert out.status[5] == qpsolve.Status.NON_FINITE and out.fallback[5]
    assert np.all(np.isfinite(out.tau))


def test_constraints_hold(case):
    out, dyn, stance = case["out"], case["dyn"], case["stance"]
    for b in GOOD:
        M, h, jc, jdv = dyn.M[b], dyn.h[b], dyn.Jc[b], dyn.Jdv[b]
        vdot, f = out.vdot[b], out.force[b].reshape(12)
        # whole-body dynamics (eq 35): base rows balance, joint rows define τ
        res = M @ vdot + h - jc.T @ f
        assert np.max(np.abs(res[:6])) < 0.5, (b, res[:6])
        np.testing.assert_allclose(res[6:], out.tau[b], atol=0.1)  # τ is clipped to the limit
        assert np.max(np.abs(out.tau[b])) <= PARAMS.torque_limit + 0.1
        assert np.max(np.abs(vdot[6:])) <= PARAMS.ddq_max + 0.1
        # zero stance-foot acceleration (eq 57)
        acc = (jc @ vdot + jdv).reshape(4, 3)
        assert np.max(np.abs(acc[stance[b]])) < 0.02, (b, acc)
        # friction pyramid and force bounds (eq 50-51); swing feet carry nothing (eq 52)
        fs = out.force[b]
        tol = 0.05
        on = stance[b]
        assert np.all(np.abs(fs[on, 0]) <= PARAMS.mu * fs[on, 2] + tol)
        assert np.all(np.abs(fs[on, 1]) <= PARAMS.mu * fs[on, 2] + tol)
        assert np.all(fs[on, 2] >= PARAMS.f_min - tol) and np.all(fs[on, 2] <= PARAMS.f_max + tol)
        assert np.max(np.abs(fs[~on]), initial=0.0) < tol


def test_standing_wrench_matches(case):
    out = case["out"]
    for b in (0, 1):  # all four feet down, at rest; the desired wrench is feasible
        np.testing.assert_allclose(out.wrench[b], out.wrench_d[b], atol=0.05)
        np.testing.assert_allclose(out.force[b], case["grf"][b], atol=0.5)
    # standing still: the weight is held and the base does not accelerate
    assert abs(out.wrench[0, 5] - case["dyn"].h[0, 2]) < 0.05
    assert np.max(np.abs(out.vdot[0])) < 0.05


def test_torque_limit_binds(case):
    """Four times the weight: the Jacobian-transpose torques of these forces exceed the limit, the
    QP's stay within it (its torques are at the limit)."""
    out, dyn = case["out"], case["dyn"]
    tau_jt = dyn.h[4, 6:] - dyn.Jc[4][:, 6:].T @ case["grf"][4].reshape(12)
    assert np.max(np.abs(tau_jt)) > 1.3 * PARAMS.torque_limit
    assert np.max(np.abs(out.tau[4])) > PARAMS.torque_limit - 1.0
    # the base accelerates upwards (about 3 g) and the QP uses that acceleration and the internal
    # forces to deliver the wrench within the limits
    assert out.vdot[4, 2] > 2.0 * 9.81
    np.testing.assert_allclose(out.wrench[4], out.wrench_d[4], atol=0.01 * np.abs(out.wrench_d[4]).max())


def test_dynamics_match_mujoco_c(case):
    """M, bias, foot Jacobians and J̇v from MJX equal MuJoCo C's (mj_fullM, mj_jacSite, mj_jacDot)."""
    mjm, dyn = case["mj_model"], case["dyn"]
    sites = sim.foot_site_ids(case["m"])
    for b in (0, 3):
        dc = mujoco.MjData(mjm)
        dc.qpos[:] = np.asarray(case["d"].qpos[b])
        dc.qvel[:] = np.asarray(case["d"].qvel[b])
        mujoco.mj_forward(mjm, dc)
        full = np.zeros((mjm.nv, mjm.nv))
        mujoco.mj_fullM(mjm, dc, full)
        np.testing.assert_allclose(dyn.M[b], full, atol=1e-9)
        np.testing.assert_allclose(dyn.h[b], dc.qfrc_bias - dc.qfrc_passive, atol=1e-9)
        for i, s in enumerate(sites):
            jp, jr = np.zeros((3, mjm.nv)), np.zeros((3, mjm.nv))
            mujoco.mj_jacSite(mjm, dc, jp, jr, int(s))
            np.testing.assert_allclose(dyn.Jc[b, 3 * i : 3 * i + 3], jp, atol=1e-9)
            jdp, jdr = np.zeros((3, mjm.nv)), np.zeros((3, mjm.nv))
            mujoco.mj_jacDot(mjm, dc, jdp, jdr, dc.site_xpos[s], int(mjm.site_bodyid[s]))
            np.testing.assert_allclose(dyn.Jdv[b, 3 * i : 3 * i + 3], jdp @ dc.qvel, atol=1e-8)
    # the free joint's generalised force of a foot force: world force, trunk-frame torque about the
    # trunk origin (MuJoCo's convention, which the wrench conversions rely on)
    f = np.array([3.0, -2.0, 7.0])
    gen = dyn.Jc[3, 0:3].T @ f
    np.testing.assert_allclose(gen[0:3], f, atol=1e-12)
    lever = dyn.feet[3, 0] - dyn.base[3]
    np.testing.assert_allclose(gen[3:6], dyn.rot[3].T @ np.cross(lever, f), atol=1e-12)


def _quadprog(P, q, A, l, u):
    eq = np.isclose(l, u) & np.isfinite(l)
    lo = ~eq & np.isfinite(l)
    hi = ~eq & np.isfinite(u)
    C = np.concatenate([A[eq], A[lo], -A[hi]]).T
    b = np.concatenate([l[eq], l[lo], -u[hi]])
    return quadprog.solve_qp(np.array(P), np.array(-q), np.array(C), np.array(b), int(eq.sum()))[0]


def test_reference_solver_agrees(case):
    out, prob = case["out"], case["prob"]
    for b in GOOD:
        x = _quadprog(prob.P[b], prob.q[b], prob.A[b], prob.l[b], prob.u[b])
        x = x + prob.shift[b]
        f_ref = x[trunk.N_VDOT :]
        np.testing.assert_allclose(out.force[b].reshape(12), f_ref, atol=1.0, err_msg=f"element {b}")
        np.testing.assert_allclose(out.wrench[b], prob.G[b] @ f_ref, atol=1.0)
        dyn = jax.tree.map(lambda a: a[b], case["dyn"])
        tau_ref = trunk.joint_torques(dyn, jnp.asarray(x[: trunk.N_VDOT]), jnp.asarray(f_ref))
        np.testing.assert_allclose(out.tau[b], np.asarray(tau_ref), atol=1.0)


def test_params_validated():
    with pytest.raises(ValueError, match="TrunkParams.mu"):
        trunk.TrunkParams(mu=0.0)
    with pytest.raises(ValueError, match="TrunkParams.q_wrench"):
        trunk.TrunkParams(q_wrench=(1.0, 1.0))
    with pytest.raises(ValueError, match="stance_mapping"):
        trunk.stance_mapping_code(["jt", "qp"])
    np.testing.assert_array_equal(trunk.stance_mapping_code(["jt", "wbc"]), [False, True])


def test_float32_data_get_their_own_ruiz_passes(case):
    # TrunkParams.float32_scaling: in float32 (a GPU's precision) the trunk QP runs with one Ruiz
    # pass (without, one QP in ten stops at max_iter in the loop; docs/design.md); float64 keeps qp
    assert PARAMS.qp_settings(jnp.float64) == PARAMS.qp and PARAMS.qp.scaling == 0
    s32 = PARAMS.qp_settings(jnp.float32)
    assert s32 == dataclasses.replace(PARAMS.qp, scaling=PARAMS.float32_scaling) and s32.scaling == 1
    assert trunk.TrunkParams(float32_scaling=3).qp_settings(jnp.float32).scaling == 3
    with pytest.raises(ValueError, match="TrunkParams.float32_scaling"):
        trunk.TrunkParams(float32_scaling=-1)
    prob = case["prob"]
    f32 = [jnp.asarray(getattr(prob, k)[GOOD], jnp.float32) for k in ("P", "q", "A", "l", "u")]
    sol = jax.tree.map(np.asarray, jax.jit(lambda *a: qpsolve.solve(*a, settings=s32))(*f32))
    assert sol.x.dtype == np.float32 and np.all(sol.status == qpsolve.Status.SOLVED)
    for i, b in enumerate(GOOD):  # the same forces as quadprog's float64 solution, to the ADMM's tolerance
        x = _quadprog(prob.P[b], prob.q[b], prob.A[b], prob.l[b], prob.u[b])
        np.testing.assert_allclose(sol.x[i, trunk.N_VDOT :], x[trunk.N_VDOT :], atol=1.0, err_msg=f"element {b}")


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_warm_start_from_the_solution_converges_at_once(case):
    # TrunkParams.warm_start: the next leg step starts from the last [v̇; F] and multipliers; started
    # at the solution itself, the ADMM stops within two checks with the same torques. At a tight
    # tolerance, so that the cold solve needs several checks (at the default 1e-4 most need one).
    tight = dataclasses.replace(PARAMS.qp, eps_abs=1e-7, eps_rel=1e-7)
    cold_params = trunk.TrunkParams(qp=tight)
    warm_params = trunk.TrunkParams(warm_start=True, qp=tight)
    args = (case["d"], jnp.asarray(case["grf"]), jnp.asarray(case["stance"]), jnp.asarray(case["ddq"]))
    out = jax.tree.map(np.asarray, jax.jit(lambda *a: trunk.solve_batch(cold_params, case["m"], *a))(*args))
    u = np.concatenate([out.vdot, out.force.reshape(B, 12)], axis=1)
    run = jax.jit(lambda dd, g, s, a, w: trunk.solve_batch(warm_params, case["m"], dd, g, s, a, warm=w))
    again = jax.tree.map(np.asarray, run(*args, (jnp.asarray(u), jnp.asarray(out.dual))))
    assert np.all(out.status[GOOD] == qpsolve.Status.SOLVED) and np.all(again.status[GOOD] == qpsolve.Status.SOLVED)
    # from the solution each element stops within two checks (the first check can fall just short of a
    # 1e-7 tolerance after the platform's rounding of the handed-over iterate), far fewer than cold
    its = (out.iterations[GOOD], again.iterations[GOOD])
    assert np.all(again.iterations[GOOD] <= 2 * tight.check_every), its
    assert np.all(again.iterations[GOOD] <= out.iterations[GOOD]), its
    assert out.iterations[GOOD].sum() > 2 * again.iterations[GOOD].sum(), its  # here 400 against 125-150
    np.testing.assert_allclose(again.tau[GOOD], out.tau[GOOD], atol=0.05)  # N·m, within the ADMM's tolerance
    np.testing.assert_allclose(again.tau[GOOD], case["out"].tau[GOOD], atol=0.5)  # and the default's solution
    assert again.fallback[5] and np.all(np.isfinite(again.tau))  # a NaN warm start or input stays contained


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_recording_iterations_hands_over_each_calls_counts(case):
    # the diagnostic hook of `jaxsmpc bench trunk --loop-seconds`: a program traced inside the
    # context reports every solve_batch call's iterations and statuses; one traced outside does not
    seen = []
    args = (case["d"], jnp.asarray(case["grf"]), jnp.asarray(case["stance"]), jnp.asarray(case["ddq"]))
    with trunk.recording_iterations(lambda it, st: seen.append((np.array(it), np.array(st)))):
        out = jax.jit(lambda *a: trunk.solve_batch(PARAMS, case["m"], *a))(*args)
        jax.block_until_ready(out)
    assert len(seen) == 1
    np.testing.assert_array_equal(seen[0][0], np.asarray(out.iterations))
    np.testing.assert_array_equal(seen[0][1], np.asarray(out.status))
    jax.block_until_ready(jax.jit(lambda *a: trunk.solve_batch(PARAMS, case["m"], *a).tau)(*args))
    assert len(seen) == 1 and not trunk._ITERATION_HOOK
