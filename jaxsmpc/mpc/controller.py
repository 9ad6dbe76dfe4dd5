"""The six MPC/SMPC controllers of the thesis as one batched QP: cost eq 75, constraints eq 50-52, 65-69, 80-82.

Decision variables (n = 12·N + n_s, grouped by 3 for `jaxsmpc.qp.BlockRows`):
  ũ = u / f_s   (N steps × 4 feet × 3), the GRFs in units of f_s = `MPCParams.unit_force` (N);
  s ≥ 0         (n_s = 2N rounded up to a multiple of 3) slacks of the ω_x, ω_y bounds per step.
Rows: per group 5 block rows — for a foot-step, the friction pyramid and normal-force bounds of
eq 50 (stance) or the same rows pinned to 0 (swing, eq 52); for a slack group, 0 ≤ s ≤ s_max
(s_max = 0 pins the slacks, ∞ frees them); then 4N dense rows, the upper and lower ω bounds of
eq 65-69 at steps 1..N, tightened by λ (eq 80-81) and relaxed by the slack:
    ω_j − s_j ≤ ω_max − λ_j,    ω_j + s_j ≥ ω_min + λ_j,    ω_j = ω_free,j + (S^u)_ω,j u.
Objective, the thesis's QP form of eq 75 (the convention of QuadProg++, whose value is J_c of
Table 6): ½ūᵀHū + fᵀū with H = S^uᵀQ̄S^u + R̄ + Σ_k S_skew,kᵀ R_L S_skew,k, f = S^uᵀQ̄(x_free − x̄_d),
x_free = S^x x_0 + S^g d̄_g; so eq 75's J = 2·objective + ‖x_free − x̄_d‖²_Q̄. Plus the slack
penalty ρ_s Σ s + ½ ε Σ s² (zero when the slacks are pinned).

SMPC (eq 82): u is not a feedback policy (§4.2), so the noise does not depend on ū and E[J] is the
nominal cost plus a constant; the SMPC differs from MPC-C only through the tightening λ.
Scaling: forces enter the QP in units of f_s = m·|g|/4 (≈ 213 N), so the variables, the force
bounds and the ω-row coefficients are O(1) and the cost Hessian's entries are O(1-10) rather than
O(1e-4); outputs are converted back to newtons. The objective value is unchanged by the scaling.
"""

from __future__ import annotations

import enum
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxsmpc import linalg, qp
from jaxsmpc.mpc import model as mdl
from jaxsmpc.mpc.chance import chance_tightening, truncate_tightening
from jaxsmpc.mpc.settings import ControllerSettings, Infeasible, MPCParams, validate_settings

ROWS_PER_GROUP = 5
GROUP = 3


class SolvePath(enum.IntEnum):
    """Which problem produced the applied GRFs (one integer per robot and tick)."""

    NOMINAL = 0  # no ω bounds in the problem (MPC, MPC-L)
    CONSTRAINED = 1  # hard ω bounds, no tightening (MPC-C, MPC-CL)
    TIGHTENED = 2  # hard chance-tightened ω bounds (SMPC, SMPC-L)
    SOFTENED = 3  # ω bounds softened (infeasible="soften") and some slack above slack_tol
    FALLBACK = 4  # the hard problem was not solved; the untightened, softened problem was


class QP(NamedTuple):
    """One MPC QP, min ½xᵀPx + qᵀx s.t. l ≤ Ax ≤ u, in the scaled variables (see the module docstring)."""

    P: jax.Array  # (n, n)
    q: jax.Array  # (n,)
    A: qp.BlockRows  # blocks (G, 5, 3), dense (4N, n)
    l: jax.Array  # (G·5 + 4N,)
    u: jax.Array  # (G·5 + 4N,)


class Problem(NamedTuple):
    """A built QP plus what is needed to turn its solution into the MPC's outputs."""

    qp: QP
    l_fallback: jax.Array  # bounds of the fallback problem (λ = 0, slacks free)
    u_fallback: jax.Array
    x_free: jax.Array  # (N·12,) S^x x_0 + S^g d̄_g
    Su: jax.Array  # (N·12, N·12) in newtons
    cost_offset: jax.Array  # ½‖x_free − x̄_d‖²_Q̄ (objective + offset = ½ J of eq 75)
    tightening: jax.Array  # (N, 2) λ of the upper ω_x, ω_y bounds per step (eq 90 layout)
    bounds_mode: jax.Array  # () int SolvePath of the first solve (NOMINAL/CONSTRAINED/TIGHTENED)


class WarmStart(NamedTuple):
    """ADMM iterates of the previous tick, shifted one step along the horizon (solver units)."""

    x: jax.Array  # (n,)
    y: jax.Array  # (m,)
    z: jax.Array  # (m,)
    rho: jax.Array  # () the solver's last ρ (`qp.Solution.rho`), used with `qp.Settings.warm_rho`


class MPCOutput(NamedTuple):
    """Outputs for one robot (leading batch axes in front when batched)."""

    grf: jax.Array  # (4, 3) first-step GRFs [LF, RF, LH, RH], world frame, N (swing feet exactly 0)
    wrench: jax.Array  # (6,) W_MPC of eq 54: [Σ p_i × F_i, Σ F_i] of the first step
    omega_pred: jax.Array  # (3,) ω predicted at the next tick, ω_{k+1|k} (for eq 87)
    u_plan: jax.Array  # (N, 12) planned GRFs over the horizon, N
    x_pred: jax.Array  # (N, 12) predicted states x_1..x_N under u_plan (noise-free)
    tightening: jax.Array  # (N, 2) λ applied to the ω_x, ω_y bounds per step (0 if not tightened)
    slack_max: jax.Array  # () largest ω-bound slack in the solution used, rad/s
    status: jax.Array  # () int jaxsmpc.qp.Status of the solution used
    iterations: jax.Array  # () int ADMM iterations, all solves of this tick
    path: jax.Array  # () int SolvePath
    cost: jax.Array  # () QP objective ½ūᵀHū + fᵀū of eq 75 (Table 6's J_c), slack penalty excluded
    prim_res: jax.Array  # () primal residual of the QP solution used (solver units)
    warm_start: WarmStart  # feed to the next tick's solve


# --------------------------------------------------------------------------------------- build


def _omega_selector(n: int, dtype) -> jax.Array:
    """Row indices of ω_x, ω_y of x_1..x_N in x̄: (N, 2)."""
    return jnp.arange(n)[:, None] * mdl.NX + mdl.OMEGA.start + jnp.arange(2)[None, :]


def n_slacks(horizon: int) -> int:
    return -(-2 * horizon // GROUP) * GROUP


def build(
    params: MPCParams,
    settings: ControllerSettings,
    x0: jax.Array,
    x_ref: jax.Array,
    theta_ref: jax.Array,
    contact: jax.Array,
    feet: jax.Array,
    model: tuple[jax.Array, jax.Array] | None = None,
) -> Problem:
    """Build the QP of one robot (no batch axes; vmap for many).

    x0 (12,) measured state; x_ref (N, 12) x_d at steps 1..N; theta_ref (N, 3) Θ_d[k] for the
    linearisation at steps 0..N-1; contact (N, 4) bool; feet (N, 4, 3) foot positions relative to
    the CoM in the world frame at steps 0..N-1. ``model``: the robot's (mass [kg], (3, 3) body
    inertia [kg·m²]) in eq 35-36 instead of ``params``' (a trial whose MPC knows its payload).
    """
    n_y = params.horizon
    dtype = jnp.result_type(x0, x_ref, theta_ref, feet, jnp.float32)
    x0, x_ref, theta_ref, feet = (jnp.asarray(a, dtype) for a in (x0, x_ref, theta_ref, feet))
    contact = jnp.asarray(contact, bool)
    fs = params.unit_force
    nu = n_y * mdl.NU
    ns = n_slacks(n_y)
    n = nu + ns
    inf = jnp.asarray(jnp.inf, dtype)

    mass, ib = (params.mass, jnp.asarray(params.inertia, dtype)) if model is None else model
    ib = 0.5 * (ib + ib.T)  # eq 85 is printed slightly asymmetric (0.0284 / 0.02838, ...)
    m = mdl.discretise(theta_ref, feet, contact, ts=params.ts, mass=mass, inertia_body=ib, gravity=params.gravity)
    c = mdl.condense(m)
    x_free = c.Sx @ x0 + c.Sg @ jnp.full((n_y,), m.g, dtype)

    # Cost (eq 75, 86) in newtons, then in the scaled force unit.
    qbar = jnp.tile(jnp.asarray(params.Q, dtype), n_y)
    err = x_free - x_ref.reshape(-1)
    wsu = c.Su * qbar[:, None]
    h = c.Su.T @ wsu + params.R * jnp.eye(nu, dtype=dtype)
    sk = mdl.skew_stack(feet, contact)  # (N, 3, 12)
    r_l = jnp.asarray(settings.R_L, dtype)
    hl = r_l * jnp.einsum("kai,kaj->kij", sk, sk)  # (N, 12, 12), block diagonal
    h = h + _block_diag(hl)
    if params.R_internal:
        h = h + params.R_internal * _block_diag(_internal_projector(sk, contact))
    f = wsu.T @ err
    if params.R_about_weight:  # ½R|u − u_g|²: u_g = the weight shared by the stance feet, vertical
        f = f - params.R * _weight_split(params, contact, dtype, mass).reshape(-1)
    cost_offset = 0.5 * jnp.dot(err, qbar * err)
    P = jnp.zeros((n, n), dtype)
    P = P.at[:nu, :nu].set(fs * fs * h)
    P = P.at[nu:, nu:].set(params.soft_weight * jnp.eye(ns, dtype=dtype))
    q = jnp.concatenate([fs * f, jnp.full((ns,), params.soft_penalty, dtype)])

    # Block rows: friction pyramid + normal-force bounds (eq 50), swing feet pinned (eq 52).
    mu = params.mu
    pyramid = jnp.array([[1, 0, -mu], [1, 0, mu], [0, 1, -mu], [0, 1, mu], [0, 0, 1]], dtype)
    lo_st = jnp.array([-jnp.inf, 0.0, -jnp.inf, 0.0, params.f_min / fs], dtype)
    hi_st = jnp.array([0.0, jnp.inf, 0.0, jnp.inf, params.f_max / fs], dtype)
    st = contact.reshape(-1)[:, None]
    l_force = jnp.where(st, lo_st, 0.0)
    u_force = jnp.where(st, hi_st, 0.0)
    slack_block = jnp.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0], [0, 0, 0]], dtype)
    g_s = ns // GROUP
    blocks = jnp.concatenate([jnp.broadcast_to(pyramid, (n_y * 4, 5, 3)), jnp.broadcast_to(slack_block, (g_s, 5, 3))])

    # ω bounds (eq 65-69) with tightening λ (eq 80-81, truncated as eq 91).
    sel = _omega_selector(n_y, dtype).reshape(-1)  # (2N,) rows of ω_x, ω_y at steps 1..N
    su_w = c.Su[sel] * fs  # (2N, nu)
    w_free = x_free[sel]
    c_omega = jnp.zeros((4, mdl.NX), dtype)
    c_omega = c_omega.at[0, 6].set(1).at[1, 7].set(1).at[2, 6].set(-1).at[3, 7].set(-1)  # eq 68
    gs = jnp.kron(jnp.eye(n_y, dtype=dtype), c_omega) @ c.Sw  # C̄_ω S^w, (4N, 3N)
    sw = jnp.asarray(settings.sigma_w, dtype)
    p = jnp.asarray(settings.p, dtype)
    lam = chance_tightening(gs, sw, p, jnp.asarray(settings.tightening)).reshape(n_y, 4)
    lam = truncate_tightening(lam, jnp.asarray(settings.truncation))
    bounds = jnp.asarray(settings.omega_bounds, bool)
    lam = jnp.where(jnp.asarray(settings.chance, bool), lam, 0.0)
    lam_hi, lam_lo = lam[:, :2].reshape(-1), lam[:, 2:].reshape(-1)
    hi = jnp.tile(jnp.asarray(settings.omega_hi, dtype), n_y)
    lo = jnp.tile(jnp.asarray(settings.omega_lo, dtype), n_y)
    eye_s = jnp.eye(2 * n_y, ns, dtype=dtype)
    dense = jnp.concatenate([jnp.concatenate([su_w, -eye_s], 1), jnp.concatenate([su_w, eye_s], 1)], 0)  # (4N, n)

    def omega_rows(lam_hi, lam_lo, slack_free):
        u_w = jnp.where(bounds, hi - lam_hi - w_free, inf)
        l_w = jnp.where(bounds, lo + lam_lo - w_free, -inf)
        # With the slacks pinned both rows are ω_j itself: give each the two-sided bounds, so
        # crossed bounds (λ > (ω_max − ω_min)/2, §4.3.1) show as l > u and the solver reports
        # PRIMAL_INFEASIBLE at once instead of iterating to a certificate.
        big = jnp.full((2 * n_y,), inf, dtype)
        l_up = jnp.where(slack_free, -big, l_w)
        u_lo = jnp.where(slack_free, big, u_w)
        return jnp.concatenate([l_up, l_w]), jnp.concatenate([u_w, u_lo])

    def bounds_vec(lam_hi, lam_lo, slack_free):
        slack_free = slack_free & bounds
        s_max = jnp.where(slack_free, inf, 0.0)
        s_max = jnp.where(jnp.arange(ns) < 2 * n_y, s_max, 0.0).reshape(g_s, 3)
        l_s = jnp.concatenate([jnp.zeros((g_s, 3), dtype), jnp.full((g_s, 2), -inf, dtype)], 1)
        u_s = jnp.concatenate([s_max, jnp.full((g_s, 2), inf, dtype)], 1)
        l_o, u_o = omega_rows(lam_hi, lam_lo, slack_free)
        lb = jnp.concatenate([l_force.reshape(-1), l_s.reshape(-1), l_o])
        ub = jnp.concatenate([u_force.reshape(-1), u_s.reshape(-1), u_o])
        return lb, ub

    soften = jnp.asarray(settings.infeasible) == Infeasible.SOFTEN
    lb, ub = bounds_vec(lam_hi, lam_lo, soften)
    zero = jnp.zeros_like(lam_hi)
    lb_fb, ub_fb = bounds_vec(zero, zero, jnp.asarray(True))
    mode = jnp.where(bounds, jnp.where(settings.chance, SolvePath.TIGHTENED, SolvePath.CONSTRAINED), SolvePath.NOMINAL)
    return Problem(
        qp=QP(P, q, qp.BlockRows(blocks, dense), lb, ub),
        l_fallback=lb_fb,
        u_fallback=ub_fb,
        x_free=x_free,
        Su=c.Su,
        cost_offset=cost_offset,
        tightening=lam[:, :2],
        bounds_mode=mode.astype(jnp.int32),
    )


def build_qp(params, settings, x0, x_ref, theta_ref, contact, feet) -> QP:
    """The QP (P, q, A, l, u) of one robot, as `build` (vmap for a batch)."""
    return build(params, settings, x0, x_ref, theta_ref, contact, feet).qp


# --------------------------------------------------------------------------------------- solve


def _shift(params: MPCParams, sol_x, sol_y, sol_z, rho) -> WarmStart:
    """Shift an ADMM iterate one step along the horizon (the last step is repeated); ρ as is."""
    n_y = params.horizon
    nu = n_y * mdl.NU
    ns = n_slacks(n_y)
    g_s = ns // GROUP
    nb = (n_y * 4 + g_s) * ROWS_PER_GROUP

    def shift_steps(a, per_step):  # a (n_y * per_step,) along the horizon
        a = a.reshape(n_y, per_step)
        return jnp.concatenate([a[1:], a[-1:]]).reshape(-1)

    def shift_slack(a):  # a (ns,), first 2N entries per step (x, y)
        return jnp.concatenate([shift_steps(a[: 2 * n_y], 2), a[2 * n_y :]])

    x = jnp.concatenate([shift_steps(sol_x[:nu], mdl.NU), shift_slack(sol_x[nu:])])

    def shift_rows(v):
        force = shift_steps(v[: n_y * 4 * ROWS_PER_GROUP], 4 * ROWS_PER_GROUP)
        sl = v[n_y * 4 * ROWS_PER_GROUP : nb].reshape(g_s, ROWS_PER_GROUP)
        sl_main = shift_slack(sl[:, :3].reshape(-1)).reshape(g_s, 3)
        sl = jnp.concatenate([sl_main, sl[:, 3:]], 1).reshape(-1)
        dense = v[nb:].reshape(2, n_y, 2)
        dense = jnp.concatenate([dense[:, 1:], dense[:, -1:]], 1).reshape(-1)
        return jnp.concatenate([force, sl, dense])

    return WarmStart(x, shift_rows(sol_y), shift_rows(sol_z), jnp.asarray(rho, sol_x.dtype))


def cold_start(params: MPCParams, batch: tuple[int, ...] = (), dtype=None) -> WarmStart:
    """A warm start of zeros, which is the solver's cold start (x = 0, y = 0, z = clip(A·0)).

    Use it as the first tick's warm start where the structure must be fixed (a `lax.scan` carry):
    x (*batch, n), y and z (*batch, m) with n = 12N + n_s, m = 5G + 4N.
    """
    n_y = params.horizon
    ns = n_slacks(n_y)
    n = n_y * mdl.NU + ns
    m = (n_y * 4 + ns // GROUP) * ROWS_PER_GROUP + 4 * n_y
    dtype = jnp.zeros(()).dtype if dtype is None else dtype
    return WarmStart(
        jnp.zeros((*batch, n), dtype),
        jnp.zeros((*batch, m), dtype),
        jnp.zeros((*batch, m), dtype),
        jnp.full(batch, params.qp_settings.rho, dtype),
    )


def _block_diag(blocks: jax.Array) -> jax.Array:
    """(N, k, k) -> (N·k, N·k) block-diagonal matrix."""
    n_y, k, _ = blocks.shape
    return jnp.einsum("kl,kij->kilj", jnp.eye(n_y, dtype=blocks.dtype), blocks).reshape(n_y * k, n_y * k)


def _internal_projector(sk: jax.Array, contact: jax.Array) -> jax.Array:
    """(N, 12, 12) projectors I − G⁺G onto the internal forces of each step (`MPCParams.R_internal`).

    G_k = [Σ_i F_i; Σ_i p_i × F_i] = [T_k; S_skew,k] (6 × 12, swing columns zero, eq 74). G⁺G is
    formed as Gᵀ(GGᵀ + εI)⁻¹G with ε = max(1e-9, 10·ε_mach)·tr(GGᵀ)/6, which also covers the rank-deficient
    supports (two feet: the moment about the line through them is unreachable).
    """
    t = jnp.tile(jnp.eye(3, dtype=sk.dtype), (1, 4)) * jnp.repeat(contact, 3, axis=1)[:, None, :]  # (N, 3, 12)
    g = jnp.concatenate([t, sk], axis=1)  # (N, 6, 12)
    ggt = g @ jnp.swapaxes(g, 1, 2)
    rel = max(1e-9, 10 * float(jnp.finfo(sk.dtype).eps))
    eps = rel * jnp.trace(ggt, axis1=1, axis2=2)[:, None, None] / 6 + jnp.finfo(sk.dtype).tiny
    inner = linalg.spd_solve(ggt + eps * jnp.eye(6, dtype=sk.dtype), g)
    return jnp.eye(mdl.NU, dtype=sk.dtype) - jnp.swapaxes(g, 1, 2) @ inner


def _weight_split(params: MPCParams, contact, dtype, mass=None) -> jax.Array:
    """(N, 4, 3): the robot's weight (``mass``, default ``params.mass``) shared evenly by the stance
    feet of each step, vertical."""
    n_st = jnp.maximum(jnp.sum(contact, axis=1, keepdims=True), 1)
    fz = jnp.where(contact, (params.mass if mass is None else mass) * abs(params.gravity) / n_st, 0.0)
    return jnp.zeros(contact.shape + (3,), dtype).at[..., 2].set(fz)


def _finish(params: MPCParams, prob: Problem, sol, path, iterations, contact, feet, mass=None) -> MPCOutput:
    n_y = params.horizon
    nu = n_y * mdl.NU
    dtype = prob.x_free.dtype
    x = sol.x
    failed = (
        (sol.status == qp.Status.PRIMAL_INFEASIBLE)
        | (sol.status == qp.Status.DUAL_INFEASIBLE)
        | (sol.status == qp.Status.NON_FINITE)
    )
    ok = jnp.all(jnp.isfinite(x)) & ~failed
    # Without a solution (infeasible, non-finite) the applied GRFs are the static weight split over
    # the stance feet, so the closed loop stays finite; status records it and cost is NaN.
    # (MAX_ITER keeps the last ADMM iterate.)
    split = _weight_split(params, contact, dtype, mass)
    u = jnp.where(ok, params.unit_force * x[:nu].reshape(n_y, 4, 3), split)
    u = jnp.where(contact[..., None], u, 0.0)  # eq 52 exactly for the applied forces
    slack = jnp.where(ok, x[nu : nu + 2 * n_y], 0.0)
    x_pred = (prob.x_free + prob.Su @ u.reshape(-1)).reshape(n_y, mdl.NX)
    grf = u[0]
    p0 = jnp.where(contact[0][:, None], feet[0], 0.0)
    wrench = jnp.concatenate([jnp.sum(jnp.cross(p0, grf), 0), jnp.sum(grf, 0)])  # eq 54
    u_s = x[:nu]
    cost = 0.5 * u_s @ (prob.qp.P[:nu, :nu] @ u_s) + prob.qp.q[:nu] @ u_s
    slack_max = jnp.max(slack, initial=0.0)
    return MPCOutput(
        grf=grf,
        wrench=wrench,
        omega_pred=x_pred[0, mdl.OMEGA],
        u_plan=u.reshape(n_y, mdl.NU),
        x_pred=x_pred,
        tightening=prob.tightening,
        slack_max=slack_max,
        status=sol.status.astype(jnp.int32),
        iterations=iterations.astype(jnp.int32),
        path=path.astype(jnp.int32),
        cost=jnp.where(ok, cost, jnp.nan),
        prim_res=sol.prim_res,
        # After a failure (certificate in y, or non-finite) the next tick starts cold.
        warm_start=_shift(
            params, *(jnp.where(ok, v, 0.0) for v in (x, sol.y, sol.z)), jnp.where(ok, sol.rho, params.qp_settings.rho)
        ),
    )


def solve_batch(
    params: MPCParams,
    settings: ControllerSettings,
    x0: jax.Array,
    x_ref: jax.Array,
    theta_ref: jax.Array,
    contact: jax.Array,
    feet: jax.Array,
    warm_start: WarmStart | None = None,
    model: tuple[jax.Array, jax.Array] | None = None,
) -> MPCOutput:
    """Build and solve the MPC for a batch of robots (one leading axis B on every argument).

    Shapes: settings fields (B, ...), x0 (B, 12), x_ref (B, N, 12), theta_ref (B, N, 3),
    contact (B, N, 4), feet (B, N, 4, 3), warm_start fields (B, ...) or None; ``model``: each
    robot's (mass (B,), body inertia (B, 3, 3)) for its MPC, or None (``params``'). Variants, Σw, p,
    tightening kind, truncation and the infeasibility mode are array data, so one compiled
    program serves a batch that mixes the six controllers. The fallback QP (infeasible="fallback")
    is solved only when some robot of the batch needs it (a `lax.cond` on the whole batch).
    Never raises on data: each robot's outcome is in its status and path. Concrete (not traced)
    settings are validated first (`validate_settings`), so bad values fail before any compute.
    """
    if not any(isinstance(v, jax.core.Tracer) for v in jax.tree.leaves(settings)):
        batch = validate_settings(settings, params.horizon)
        if len(batch) != 1:
            raise ValueError(f"settings: expected one leading batch axis, got batch shape {batch}")
    if model is None:
        prob = jax.vmap(lambda s, *a: build(params, s, *a))(settings, x0, x_ref, theta_ref, contact, feet)
    else:
        prob = jax.vmap(lambda s, x, xr, tr, c, f, ms, ib: build(params, s, x, xr, tr, c, f, model=(ms, ib)))(
            settings, x0, x_ref, theta_ref, contact, feet, *model
        )
    ws = None if warm_start is None else (warm_start.x, warm_start.y, warm_start.z, warm_start.rho)
    qps = prob.qp
    sol = qp.solve(qps.P, qps.q, qps.A, qps.l, qps.u, settings=params.qp_settings, warm_start=ws)
    iters = sol.iterations
    first_ok = sol.status == qp.Status.SOLVED
    soften = jnp.asarray(settings.infeasible) == Infeasible.SOFTEN
    path = jnp.where(
        soften & (prob.bounds_mode != SolvePath.NOMINAL) & (_slack_max(params, sol.x) > params.slack_tol),
        SolvePath.SOFTENED,
        prob.bounds_mode,
    )
    if params.fallback:
        need = (
            (jnp.asarray(settings.infeasible) == Infeasible.FALLBACK)
            & (prob.bounds_mode != SolvePath.NOMINAL)
            & ~first_ok
        )

        def second(_):
            return qp.solve(
                qps.P, qps.q, qps.A, prob.l_fallback, prob.u_fallback, settings=params.qp_settings, warm_start=ws
            )

        sol2 = jax.lax.cond(jnp.any(need), second, lambda _: sol, None)
        sol = linalg.tree_where(need, sol2, sol)
        iters = iters + jnp.where(need, sol2.iterations, 0)
        path = jnp.where(need, SolvePath.FALLBACK, path)
    args = (prob, sol, path, iters, jnp.asarray(contact, bool), jnp.asarray(feet))
    if model is None:
        return jax.vmap(lambda *a: _finish(params, *a))(*args)
    return jax.vmap(lambda *a: _finish(params, *a))(*args, model[0])


def _slack_max(params: MPCParams, x: jax.Array) -> jax.Array:
    nu = params.horizon * mdl.NU
    return jnp.max(x[..., nu : nu + 2 * params.horizon], axis=-1)


def solve(
    params: MPCParams,
    settings: ControllerSettings,
    x0: jax.Array,
    x_ref: jax.Array,
    theta_ref: jax.Array,
    contact: jax.Array,
    feet: jax.Array,
    warm_start: WarmStart | None = None,
) -> MPCOutput:
    """Build and solve the MPC of ONE robot (shapes as `build`); vmap it for a batch.

    Under vmap the fallback QP of infeasible="fallback" is evaluated for every robot; call
    `solve_batch` instead to solve it only when some robot needs it.
    """
    add = lambda a: jnp.asarray(a)[None]  # noqa: E731
    out = solve_batch(
        params,
        jax.tree.map(add, settings),
        add(x0),
        add(x_ref),
        add(theta_ref),
        add(contact),
        add(feet),
        None if warm_start is None else jax.tree.map(add, warm_start),
    )
    return jax.tree.map(lambda a: a[0], out)
