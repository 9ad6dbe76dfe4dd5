"""The MPC/SMPC of chapter 4: tightening (eq 90-91), condensed model, QPs against a reference solver."""

import dataclasses

import clarabel
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

from jaxsmpc import mpc, qp
from jaxsmpc.mpc import model as mdl
from jaxsmpc.evaluator import trials

N = 12
# Eq 90 as printed: [λ_x, λ_y] per step for Σw of eq 89 and p = 1 %.
EQ90 = np.array(
    [
        0.233,
        0.165,
        0.329,
        0.233,
        0.403,
        0.285,
        0.465,
        0.329,
        0.520,
        0.368,
        0.570,
        0.402,
        0.616,
        0.435,
        0.658,
        0.465,
        0.698,
        0.494,
        0.736,
        0.520,
        0.772,
        0.546,
        0.806,
        0.570,
    ]
).reshape(N, 2)
FEET0 = np.array([[0.37, 0.21, -0.58], [0.37, -0.21, -0.58], [-0.37, 0.21, -0.58], [-0.37, -0.21, -0.58]])
PARAMS = mpc.MPCParams(qp_settings=qp.Settings(eps_abs=1e-6, eps_rel=1e-6, max_iter=20000))


def standing():
    x0 = np.zeros(12)
    x0[5] = 0.58
    return dict(
        x0=x0,
        x_ref=np.tile(x0, (N, 1)),
        theta_ref=np.zeros((N, 3)),
        contact=np.ones((N, 4), bool),
        feet=np.tile(FEET0, (N, 1, 1)),
    )


def trotting(k=0):
    """A trot (diagonal pairs, both pairs in stance for a while) with a roll reference the ω_x bound
    limits; k shifts it by k MPC ticks (the next tick's problem)."""
    t = (np.arange(N) + k) * 0.04
    ph = (np.arange(N) + 3 + k) % 18
    a, b = ph < 12, ((ph + 9) % 18) < 12
    x0 = np.zeros(12)
    x0[[3, 5, 9, 6]] = 0.15 * 0.04 * k, 0.58, 0.15, 0.2
    x_ref = np.tile(x0, (N, 1))
    x_ref[:, 3] = 0.15 * (t + 0.04)
    x_ref[:, 0] = 0.25
    theta_ref = np.zeros((N, 3))
    theta_ref[:, 0] = np.linspace(0.0, 0.1, N)
    feet = np.tile(FEET0, (N, 1, 1)) - np.array([0.15, 0, 0]) * (t - 0.04 * k)[:, None, None]
    return dict(x0=x0, x_ref=x_ref, theta_ref=theta_ref, contact=np.stack([a, b, b, a], 1), feet=feet)


# The batch every QP test reads: (label, preset name, overrides, scene).
CASES = [(f"{n}/trot", n, {}, "trot") for n in mpc.PRESETS]
CASES += [(f"{n}/stand", n, {}, "stand") for n in mpc.PRESETS]
CASES += [
    ("SMPC/sigma0", "SMPC", dict(sigma_w=(0.0, 0.0, 0.0)), "trot"),
    ("SMPC/sigma_tiny", "SMPC", dict(sigma_w_scale=1e-10), "trot"),
    ("SMPC/untruncated", "SMPC", dict(truncation=12), "trot"),
    ("SMPC/untruncated/soften", "SMPC", dict(truncation=12, infeasible="soften"), "trot"),
    ("SMPC/untruncated/fallback", "SMPC", dict(truncation=12, infeasible="fallback"), "trot"),
    ("SMPC-L/chebyshev/soften", "SMPC-L", dict(tightening="chebyshev", p=0.3, infeasible="soften"), "trot"),
    ("SMPC/nan-state", "SMPC", {}, "nan"),
]
LABELS = [c[0] for c in CASES]


def idx(label):
    return LABELS.index(label)


def make_inputs(k=0):
    nan = standing()
    nan["x0"] = nan["x0"].copy()
    nan["x0"][7] = np.nan
    scenes = {"trot": trotting(k), "stand": standing(), "nan": nan}
    return {key: np.stack([scenes[c[3]][key] for c in CASES]) for key in scenes["trot"]}


@pytest.fixture(scope="module")
def batch():
    settings = mpc.stack_settings([mpc.preset(n, **o) for _, n, o, _ in CASES])
    inputs = make_inputs()
    traces = []

    def run(s, ws, x0, x_ref, theta_ref, contact, feet):
        traces.append(1)
        out = mpc.solve_batch(PARAMS, s, x0, x_ref, theta_ref, contact, feet, warm_start=ws)
        prob = jax.vmap(lambda s_, *a: mpc.build(PARAMS, s_, *a))(s, x0, x_ref, theta_ref, contact, feet)
        return out, prob

    run = jax.jit(run)
    # A zero warm start is the solver's cold start (x = 0, y = 0, z = clip(A·0)), so one compiled
    # program serves cold and warm-started ticks.
    cold = mpc.cold_start(PARAMS, (len(CASES),))
    out, prob = run(settings, cold, **inputs)
    return dict(out=out, prob=prob, inputs=inputs, settings=settings, traces=traces, run=run, cold=cold)


def reference_solve(P, q, A, l, u):
    """Clarabel (interior point) on the dense form of l <= Ax <= u: x and status."""
    P, q, A, l, u = (np.asarray(v, np.float64) for v in (P, q, A, l, u))
    eq = np.isfinite(l) & np.isfinite(u) & (u - l < 1e-12)
    up, lo = np.isfinite(u) & ~eq, np.isfinite(l) & ~eq
    AA = np.vstack([A[eq], A[up], -A[lo]])
    b = np.concatenate([u[eq], u[up], -l[lo]])
    cones = [clarabel.ZeroConeT(int(eq.sum())), clarabel.NonnegativeConeT(int(up.sum() + lo.sum()))]
    st = clarabel.DefaultSettings()
    st.verbose = False
    sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(P)), q, sp.csc_matrix(AA), b, cones, st).solve()
    return np.array(sol.x), str(sol.status)


def element(tree, i):
    return jax.tree.map(lambda a: np.asarray(a[i]), tree)


# ------------------------------------------------------------------------------- tightening


def test_tightening_matches_eq90_and_truncation_eq91():
    sc = standing()
    m = mdl.discretise(
        jnp.asarray(sc["theta_ref"]),
        jnp.asarray(sc["feet"]),
        jnp.asarray(sc["contact"]),
        ts=0.04,
        mass=86.77,
        inertia_body=jnp.asarray(mpc.MPCParams().inertia),
        gravity=-9.81,
    )
    sw = mdl.condense(m).Sw
    c_omega = np.zeros((4, 12))
    c_omega[0, 6], c_omega[1, 7], c_omega[2, 6], c_omega[3, 7] = 1, 1, -1, -1  # eq 68
    gs = np.kron(np.eye(N), c_omega) @ np.asarray(sw)
    lam = np.asarray(mpc.chance_tightening(gs, np.array([10e-3, 5e-3, 0.74e-3]), 0.01)).reshape(N, 4)
    np.testing.assert_allclose(lam[:, :2], EQ90, atol=0.002)
    np.testing.assert_allclose(lam[:, 2:], lam[:, :2], rtol=1e-12)  # lower bounds: same λ
    assert abs(lam[0, 1] - np.sqrt(0.005) * 2.326) < 2e-4  # the printed 0.165 is 0.1645 rounded
    trunc = np.asarray(mpc.truncate_tightening(lam, 4))
    np.testing.assert_allclose(trunc[:4], lam[:4])
    np.testing.assert_allclose(trunc[4:, :2], np.tile([0.465, 0.329], (8, 1)), atol=0.001)
    np.testing.assert_allclose(np.asarray(mpc.truncate_tightening(lam, 12)), lam)
    cheb = np.asarray(mpc.chance_tightening(gs, np.array([10e-3, 5e-3, 0.74e-3]), 0.01, kind="chebyshev"))
    np.testing.assert_allclose(cheb.reshape(N, 4)[:, 0], np.sqrt(0.01 * np.arange(1, N + 1) * 99.0), rtol=1e-10)


def test_tightening_in_the_built_problem(batch):
    lam = batch["prob"].tightening
    np.testing.assert_allclose(np.asarray(lam[idx("SMPC/untruncated")]), EQ90, atol=0.002)
    smpc = np.asarray(lam[idx("SMPC/trot")])
    np.testing.assert_allclose(smpc[4:], np.tile([0.465, 0.329], (8, 1)), atol=0.001)
    assert np.all(np.asarray(lam[idx("MPC-C/trot")]) == 0.0)
    np.testing.assert_array_equal(np.asarray(batch["out"].tightening), np.asarray(lam))


def test_chance_tightening_rejects_bad_input():
    gs = np.ones((4, 6))
    with pytest.raises(ValueError, match="p"):
        mpc.chance_tightening(gs, np.ones(3), 0.0)
    with pytest.raises(ValueError, match="p"):
        mpc.chance_tightening(gs, np.ones(3), 1.0)
    with pytest.raises(ValueError, match="sigma_w"):
        mpc.chance_tightening(gs, np.array([1.0, -1.0, 1.0]), 0.1)
    with pytest.raises(ValueError, match="sigma_w"):
        mpc.chance_tightening(gs, np.ones(4), 0.1)
    with pytest.raises(ValueError, match="GS"):
        mpc.chance_tightening(np.ones(6), np.ones(3), 0.1)
    with pytest.raises(ValueError, match="tightening"):
        mpc.chance_tightening(gs, np.ones(3), 0.1, kind="student")
    with pytest.raises(ValueError, match="truncation"):
        mpc.truncate_tightening(np.ones((12, 4)), 0)


# ------------------------------------------------------------------------------- model


def test_condensed_prediction_equals_rollout():
    rng = np.random.default_rng(0)
    theta = rng.normal(0, 0.2, (N, 3))
    feet = np.tile(FEET0, (N, 1, 1)) + rng.normal(0, 0.05, (N, 4, 3))
    contact = rng.random((N, 4)) < 0.7
    m = mdl.discretise(
        jnp.asarray(theta),
        jnp.asarray(feet),
        jnp.asarray(contact),
        ts=0.04,
        mass=86.77,
        inertia_body=jnp.asarray(mpc.MPCParams().inertia),
        gravity=-9.81,
    )
    assert not np.allclose(np.asarray(m.A[0]), np.asarray(m.A[1]))  # really time-varying
    c = mdl.condense(m)
    x0 = rng.normal(0, 1, 12)
    u = rng.normal(0, 200, (N, 12))
    w = rng.normal(0, 0.1, (N, 3))
    xs = np.asarray(mdl.rollout(m, jnp.asarray(x0), jnp.asarray(u), jnp.asarray(w))).reshape(-1)
    xc = np.asarray(c.Sx @ x0 + c.Su @ u.reshape(-1) + c.Sg @ np.full(N, -9.81) + c.Sw @ w.reshape(-1))
    assert np.max(np.abs(xs)) > 1.0
    np.testing.assert_allclose(xc, xs, atol=1e-6 * max(1.0, np.max(np.abs(xs))), rtol=0)
    # Eq 39-40: W_η is the inverse of the map Θ̇ -> ω.
    t = theta[3]
    cp, sp_, cy, sy = np.cos(t[1]), np.sin(t[1]), np.cos(t[2]), np.sin(t[2])
    w_inv = np.array([[cp * cy, -sy, 0], [cp * sy, cy, 0], [-sp_, 0, 1]])
    np.testing.assert_allclose(np.asarray(mdl.euler_rate_matrix(jnp.asarray(t))) @ w_inv, np.eye(3), atol=1e-12)


def test_angular_momentum_rate_eq73():
    rng = np.random.default_rng(1)
    feet = rng.normal(0, 0.4, (N, 4, 3))
    contact = rng.random((N, 4)) < 0.6
    f = rng.normal(0, 100, (N, 4, 3))
    sk = np.asarray(mdl.skew_stack(jnp.asarray(feet), jnp.asarray(contact)))
    l_dot = np.einsum("kai,ki->ka", sk, f.reshape(N, 12))  # eq 73
    direct = np.sum(np.cross(np.where(contact[..., None], feet, 0.0), f), axis=1)  # eq 72
    np.testing.assert_allclose(l_dot, direct, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(np.asarray(mpc.angular_momentum_rate(feet, contact, f)), direct, rtol=1e-12, atol=1e-9)


# ------------------------------------------------------------------------------- QPs


def test_one_compiled_program_serves_all_presets(batch):
    out = batch["out"]
    assert len(batch["traces"]) == 1
    paths = np.asarray(out.path)
    expect = {
        "MPC": mpc.SolvePath.NOMINAL,
        "MPC-L": mpc.SolvePath.NOMINAL,
        "MPC-C": mpc.SolvePath.CONSTRAINED,
        "MPC-CL": mpc.SolvePath.CONSTRAINED,
        "SMPC": mpc.SolvePath.TIGHTENED,
        "SMPC-L": mpc.SolvePath.TIGHTENED,
    }
    for name, path in expect.items():
        for scene in ("trot", "stand"):
            i = idx(f"{name}/{scene}")
            assert paths[i] == path, LABELS[i]
            assert out.status[i] == qp.Status.SOLVED, LABELS[i]
    # The variants differ where they should: bounds bind on the trot, L̇ weighting changes the plan.
    cost = np.asarray(out.cost)
    assert cost[idx("MPC/trot")] < cost[idx("MPC-C/trot")] - 1.0 < cost[idx("SMPC/trot")] - 2.0
    assert np.max(np.abs(np.asarray(out.x_pred[idx("MPC/trot"), :, 6]))) > 1.0
    assert not np.allclose(out.u_plan[idx("MPC/trot")], out.u_plan[idx("MPC-L/trot")], atol=1.0)


@pytest.mark.parametrize("label", [lb for lb in LABELS if lb not in ("SMPC/untruncated", "SMPC/nan-state")])
def test_qp_matches_reference_and_satisfies_constraints(batch, label):
    i = idx(label)
    out, prob = element(batch["out"], i), element(batch["prob"], i)
    inputs = {k: v[i] for k, v in batch["inputs"].items()}
    fs = PARAMS.unit_force
    fallback = out.path == mpc.SolvePath.FALLBACK
    l, u = (prob.l_fallback, prob.u_fallback) if fallback else (prob.qp.l, prob.qp.u)
    A = np.asarray(qp.BlockRows(prob.qp.A.blocks, prob.qp.A.dense).todense())
    x_ref, status = reference_solve(prob.qp.P, prob.qp.q, A, l, u)
    assert status in ("Solved", "AlmostSolved"), status
    assert out.status == qp.Status.SOLVED
    nu = 12 * N
    u_ref = fs * x_ref[:nu].reshape(N, 4, 3)
    # Same optimum: the cost, and the predicted trajectory in the cost's own metric (the problem is
    # ill-conditioned: the split of the forces between the feet is only fixed by R = 1e-10 and
    # the lateral velocities have weight 1 against 200 on the attitude).
    cost_ref = 0.5 * x_ref[:nu] @ prob.qp.P[:nu, :nu] @ x_ref[:nu] + prob.qp.q[:nu] @ x_ref[:nu]
    assert abs(out.cost - cost_ref) < 1e-5 * max(1.0, abs(cost_ref)), (out.cost, cost_ref)
    x_pred_ref = (prob.x_free + prob.Su @ u_ref.reshape(-1)).reshape(N, 12)
    dist = np.sum(np.asarray(PARAMS.Q) * (out.x_pred - x_pred_ref) ** 2)
    assert dist < 1e-2, dist
    np.testing.assert_allclose(out.x_pred[:, :3], x_pred_ref[:, :3], atol=1e-3)  # Θ (weight 200)
    feet = np.where(inputs["contact"][..., None], inputs["feet"], 0.0)
    plan = out.u_plan.reshape(N, 4, 3)
    w0 = np.concatenate([np.cross(feet[0], plan[0]).sum(0), plan[0].sum(0)])
    np.testing.assert_allclose(out.wrench, w0, rtol=1e-9, atol=1e-6)  # eq 54
    # Every constraint (eq 50, 52, 65-69, 80): tolerance 1e-4 N / 1e-5 rad/s scale.
    tol_f = 1e-4 * fs
    fx, fy, fz = plan[..., 0], plan[..., 1], plan[..., 2]
    st = inputs["contact"]
    assert np.all(np.abs(fx[st]) <= PARAMS.mu * fz[st] + tol_f)
    assert np.all(np.abs(fy[st]) <= PARAMS.mu * fz[st] + tol_f)
    assert np.all((fz[st] >= PARAMS.f_min - tol_f) & (fz[st] <= PARAMS.f_max + tol_f))
    assert np.all(plan[~st] == 0.0)  # applied swing forces are exactly zero (eq 52)
    s = batch["settings"]
    if bool(s.omega_bounds[i]) and out.path != mpc.SolvePath.SOFTENED:
        lam = 0.0 if fallback else out.tightening
        w = out.x_pred[:, 6:8]
        slack = out.slack_max if fallback else 0.0
        assert np.all(w <= np.asarray(s.omega_hi[i]) - lam + 1e-4 + slack)
        assert np.all(w >= np.asarray(s.omega_lo[i]) + lam - 1e-4 - slack)


def test_swing_forces_of_the_qp_solution_are_zero(batch):
    """The raw QP solution (before the output mask) has zero swing forces (eq 52)."""
    i = idx("SMPC/trot")
    prob = element(batch["prob"], i)
    x = reference_solve(prob.qp.P, prob.qp.q, np.asarray(qp.BlockRows(*prob.qp.A).todense()), prob.qp.l, prob.qp.u)[0]
    ps = jax.tree.map(lambda a: a[i : i + 1], batch["prob"])
    sol = qp.solve(ps.qp.P, ps.qp.q, ps.qp.A, ps.qp.l, ps.qp.u, settings=PARAMS.qp_settings)
    st = batch["inputs"]["contact"][i]
    for v in (x, np.asarray(sol.x[0])):
        f = PARAMS.unit_force * v[: 12 * N].reshape(N, 4, 3)
        assert np.max(np.abs(f[~st])) < 1e-3
        assert np.min(f[st][:, 2]) > PARAMS.f_min - 1e-2


def test_smpc_with_vanishing_noise_equals_mpc_c(batch):
    out = batch["out"]
    ref = idx("MPC-C/trot")
    for label in ("SMPC/sigma0", "SMPC/sigma_tiny"):
        i = idx(label)
        assert out.path[i] == mpc.SolvePath.TIGHTENED
        np.testing.assert_allclose(out.x_pred[i], out.x_pred[ref], atol=1e-4)
        assert abs(out.cost[i] - out.cost[ref]) < 1e-4 * abs(out.cost[ref])
    np.testing.assert_array_equal(batch["prob"].qp.u[idx("SMPC/sigma0")], batch["prob"].qp.u[ref])


def test_infeasibility_paths(batch):
    out = batch["out"]
    hard, soft, fb = idx("SMPC/untruncated"), idx("SMPC/untruncated/soften"), idx("SMPC/untruncated/fallback")
    # Untruncated, λ exceeds the 0.5 rad/s bound from step 5 on (§4.3.1): no hard solution.
    assert out.status[hard] == qp.Status.PRIMAL_INFEASIBLE
    assert out.path[hard] == mpc.SolvePath.TIGHTENED
    assert np.all(np.isfinite(out.grf[hard]))
    assert out.status[soft] == qp.Status.SOLVED and out.path[soft] == mpc.SolvePath.SOFTENED
    assert out.slack_max[soft] > 0.1
    assert out.status[fb] == qp.Status.SOLVED and out.path[fb] == mpc.SolvePath.FALLBACK
    # The fallback is the untightened problem: MPC-C's solution (its bounds are feasible here).
    d = out.x_pred[fb] - out.x_pred[idx("MPC-C/trot")]
    assert np.sum(np.asarray(PARAMS.Q) * np.asarray(d) ** 2) < 1e-2
    np.testing.assert_allclose(out.cost[fb], out.cost[idx("MPC-C/trot")], rtol=1e-5)
    assert out.iterations[hard] == 0  # crossed bounds are seen before iterating (l > u)
    # Softening where the hard problem is feasible changes nothing (exact penalty).
    i = idx("SMPC-L/chebyshev/soften")
    assert out.status[i] == qp.Status.SOLVED
    assert out.path[i] in (mpc.SolvePath.TIGHTENED, mpc.SolvePath.SOFTENED)


def test_warm_start_of_the_next_tick(batch):
    """The shifted solution of one tick warm-starts the next: same optimum, fewer iterations."""
    run, s = batch["run"], batch["settings"]
    nxt = make_inputs(k=1)
    cold, _ = run(s, batch["cold"], **nxt)
    warm, _ = run(s, batch["out"].warm_start, **nxt)
    assert len(batch["traces"]) == 1  # no recompilation
    ok = np.asarray(cold.status) == qp.Status.SOLVED
    assert ok.sum() == len(CASES) - 2
    np.testing.assert_array_equal(np.asarray(warm.status), np.asarray(cold.status))
    np.testing.assert_allclose(np.asarray(warm.cost)[ok], np.asarray(cold.cost)[ok], rtol=1e-5)
    assert np.sum(np.asarray(warm.iterations)) < 0.8 * np.sum(np.asarray(cold.iterations))


def test_non_finite_state_is_recorded_not_propagated(batch):
    out = element(batch["out"], idx("SMPC/nan-state"))
    assert out.status == qp.Status.NON_FINITE
    assert np.all(np.isfinite(out.grf)) and np.all(np.isfinite(out.warm_start.x))
    np.testing.assert_allclose(out.grf[:, 2], PARAMS.mass * abs(PARAMS.gravity) / 4)  # weight split
    assert np.isnan(out.cost)
    assert np.sum(np.asarray(batch["out"].status) == qp.Status.SOLVED) == len(CASES) - 2


def test_standing_outputs(batch):
    out = element(batch["out"], idx("MPC/stand"))
    weight = PARAMS.mass * abs(PARAMS.gravity)
    np.testing.assert_allclose(out.wrench[5], weight, rtol=2e-3)
    np.testing.assert_allclose(out.wrench[:5], 0.0, atol=0.01 * weight)
    np.testing.assert_allclose(out.omega_pred, 0.0, atol=1e-3)
    np.testing.assert_allclose(out.omega_pred, out.x_pred[0, 6:9])
    # Table 6 reports J_c ≈ -2582 for the thesis's walking MPC; standing at height gives the same scale.
    assert -2700 < out.cost < -2450
    assert out.warm_start.x.shape == (12 * N + 24,)


# ------------------------------------------------------------------------------- settings


def test_presets_map_to_switches():
    for name, (bounds, chance, ldot) in mpc.PRESETS.items():
        s = mpc.preset(name)
        assert bool(s.omega_bounds) == bounds and bool(s.chance) == chance
        assert float(s.R_L) == (1e-4 if ldot else 0.0)
    s = mpc.preset("SMPC", omega_max=(0.6, 0.3), sigma_w_scale=2.0, tightening="chebyshev", infeasible="fallback")
    np.testing.assert_allclose(s.omega_lo, [-0.6, -0.3])
    np.testing.assert_allclose(s.sigma_w, [20e-3, 10e-3, 1.48e-3])
    assert int(s.tightening) == 1 and int(s.infeasible) == mpc.Infeasible.FALLBACK


def test_settings_from_sweep_columns():
    cols = dict(
        preset=["MPC", "SMPC-L", "MPC-CL"],
        sigma_w=np.tile([10e-3, 5e-3, 0.74e-3], (3, 1)),
        sigma_w_scale=np.array([1.0, 0.5, 1.0]),
        p=np.array([0.01, 0.05, 0.01]),
        R_L=np.full(3, 2e-4),
        tightening=["gaussian", "chebyshev", "gaussian"],
        truncation=np.array([4, 12, 4]),
        infeasible=["truncate", "soften", "fallback"],
        omega_max=np.tile([0.5, 0.4], (3, 1)),
        speed=np.full(3, 0.15),
        seed=np.arange(3),
    )
    s = trials.settings_from_columns(cols)
    np.testing.assert_array_equal(s.omega_bounds, [False, True, True])
    np.testing.assert_array_equal(s.chance, [False, True, False])
    np.testing.assert_allclose(s.R_L, [0.0, 2e-4, 2e-4])
    np.testing.assert_allclose(s.sigma_w[1], [5e-3, 2.5e-3, 0.37e-3])
    np.testing.assert_array_equal(s.infeasible, [0, 1, 2])
    assert s.p.shape == (3,) and s.omega_hi.shape == (3, 2)
    default = trials.settings_from_columns({"preset": np.array(["SMPC"])})
    np.testing.assert_allclose(default.sigma_w[0], [10e-3, 5e-3, 0.74e-3])


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: mpc.preset("SMPC", p=0.0), "p"),
        (lambda: mpc.preset("SMPC", p=1.0), "p"),
        (lambda: mpc.preset("SMPC", p=-0.2), "p"),
        (lambda: mpc.preset("SMPC", sigma_w=(1e-3, -1e-3, 1e-3)), "sigma_w"),
        (lambda: mpc.preset("SMPC", sigma_w=(1e-3, 1e-3)), "sigma_w"),
        (lambda: mpc.preset("SMPC", omega_hi=(0.5, 0.4, 0.3)), "omega_hi"),
        (lambda: mpc.preset("SMPC", omega_hi=(0.5, 0.4), omega_lo=(0.6, -0.4)), "omega_lo"),
        (lambda: mpc.preset("SMPC", truncation=0), "truncation"),
        (lambda: mpc.preset("SMPC", truncation=13), "truncation"),
        (lambda: mpc.preset("SMPC", tightening="student"), "tightening"),
        (lambda: mpc.preset("SMPC", infeasible="ignore"), "infeasible"),
        (lambda: mpc.preset("SMPC", R_L=-1.0), "R_L"),
        (lambda: mpc.preset("SMPC", sigma_w_scale=-1.0), "sigma_w_scale"),
        (lambda: mpc.preset("SMPC", omega=1.0), "unknown override"),
        (lambda: mpc.preset("SMPC-X"), "unknown name"),
        (lambda: mpc.make_settings(omega_bounds=False, chance=True, R_L=0.0), "chance"),
        (lambda: trials.settings_from_columns({"preset": ["MPC"], "sigmaw": [1.0]}), "unknown column"),
        (lambda: trials.settings_from_columns({"preset": ["MPC", "SMPC"], "p": [0.01]}), "p"),
        (lambda: mpc.MPCParams(horizon=0), "horizon"),
        (lambda: mpc.MPCParams(mu=-1.0), "mu"),
        (lambda: mpc.MPCParams(f_max=5.0), "f_max"),
        (lambda: mpc.MPCParams(Q=(1.0,) * 11), "Q"),
    ],
)
def test_bad_settings_raise_clear_errors(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_solve_validates_hand_built_settings_before_compute():
    good = mpc.preset("SMPC")
    bad = good._replace(p=np.asarray(1.5))
    sc = standing()
    with pytest.raises(ValueError, match="p"):
        mpc.solve(PARAMS, bad, **sc)
    with pytest.raises(ValueError, match="sigma_w"):
        mpc.solve(PARAMS, good._replace(sigma_w=np.ones(2)), **sc)


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_input_weight_about_the_weight_share():
    # A large R pulls the standing robot's support below its weight when R weighs the forces
    # themselves (eq 75); weighing u − u_g instead keeps the support and the even split.
    sc = {k: jnp.asarray(v)[None] for k, v in standing().items()}
    s = mpc.stack_settings([mpc.preset("MPC")])
    weight = PARAMS.mass * abs(PARAMS.gravity)
    fz = {}
    for about in (False, True):
        params = mpc.MPCParams(R=1e-3, R_about_weight=about, qp_settings=PARAMS.qp_settings)
        out = mpc.solve_batch(params, s, sc["x0"], sc["x_ref"], sc["theta_ref"], sc["contact"], sc["feet"])
        assert int(out.status[0]) == int(qp.Status.SOLVED)
        fz[about] = np.asarray(out.grf[0, :, 2])
    assert fz[False].sum() < 0.98 * weight
    np.testing.assert_allclose(fz[True].sum(), weight, rtol=2e-3)
    np.testing.assert_allclose(fz[True], weight / 4, rtol=0.02)


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_internal_force_weight_keeps_the_wrench_and_picks_the_least_squares_split():
    """MPCParams.R_internal: ½R_int‖(I − G⁺G)u_k‖² per step. The projector annihilates the wrench
    map G = [Σ F; Σ p × F] for four-, two- and no-foot supports; the solution keeps the first step's
    wrench (the centroidal model sees only G u) and its forces become G⁺(G u)."""
    from jaxsmpc.mpc import controller as ctl
    from jaxsmpc.mpc import model as mdl

    sc = trotting()
    contact = sc["contact"].copy()
    contact[-1] = False  # a flight step
    sk = mdl.skew_stack(jnp.asarray(sc["feet"]), jnp.asarray(contact))
    proj = np.asarray(ctl._internal_projector(sk, jnp.asarray(contact)))
    t = np.concatenate([np.where(contact[:, i, None, None], np.eye(3), 0.0) for i in range(4)], axis=2)
    g = np.concatenate([t, np.asarray(sk)], axis=1)  # (N, 6, 12)
    assert np.abs(g @ proj).max() < 1e-6
    np.testing.assert_allclose(proj @ proj, proj, atol=1e-6)
    np.testing.assert_allclose(proj, np.swapaxes(proj, 1, 2), atol=1e-9)
    n_st = contact.sum(1)
    rank = {4: 6, 2: 5, 0: 0}  # two feet: no moment about the line through them
    for k in range(N):
        assert round(np.trace(proj[k])) == 12 - rank[n_st[k]]

    inp = {k: jnp.asarray(v)[None] for k, v in sc.items()}
    s = mpc.stack_settings([mpc.preset("MPC")])
    out = {}
    for r_int in (0.0, 1e-4):
        params = dataclasses.replace(PARAMS, R_internal=r_int)
        out[r_int] = mpc.solve_batch(params, s, inp["x0"], inp["x_ref"], inp["theta_ref"], inp["contact"], inp["feet"])
        assert int(out[r_int].status[0]) == int(qp.Status.SOLVED)
    w0, w1 = (np.asarray(out[r].wrench[0]) for r in (0.0, 1e-4))  # [Σ p × F, Σ F]
    np.testing.assert_allclose(w1[[0, 1, 2, 5]], w0[[0, 1, 2, 5]], atol=0.5)  # N·m, N (Σ F_z ≈ 850 N)
    # the velocity weights leave the cost almost flat in the total horizontal force as well: the
    # least-squares split moves it by a few newtons at an equal objective
    np.testing.assert_allclose(w1[3:5], w0[3:5], atol=5.0)
    np.testing.assert_allclose(out[1e-4].cost, out[0.0].cost, rtol=1e-6)
    u1 = np.asarray(out[1e-4].grf[0]).reshape(12)
    g0 = g[0]
    np.testing.assert_allclose(u1, np.linalg.pinv(g0) @ (g0 @ u1), atol=0.5)
    with pytest.raises(ValueError, match="R_internal"):
        mpc.MPCParams(R_internal=-1.0)
