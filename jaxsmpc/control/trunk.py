"""The thesis's trunk controller (§3.4.9, eq 59): whole-body QP from the desired wrench to joint torques.

At every leg-control step (250 Hz) the trunk controller finds the generalised accelerations v̇ (18:
floating base 6 + joints 12) and the foot forces F (12, legs LF, RF, LH, RH, world frame) that

    min  ‖W_com − W_d‖²_Qtc + ‖U_tc‖²_Rtc (+ w_sw ‖q̈_sw − q̈_sw,d‖²)     U_tc = [v̇; F]   (eq 59)
    s.t. M v̇ + h = Sᵀτ + J_cᵀ F           (eq 35; the 6 base rows are equalities, τ eliminated)
         τ_min ≤ M_a v̇ + h_a − J_caᵀ F ≤ τ_max                                   (torque limits)
         q̈_min ≤ q̈ ≤ q̈_max                                               (acceleration limits)
         J_c,i v̇ + J̇_c,i v = 0 for each stance foot i                                   (eq 57)
         |F_x,i|, |F_y,i| ≤ μ F_z,i, F_min ≤ F_z,i ≤ F_max for stance feet, F_i = 0 for swing (eq 51-52)

with W_com = Σ_i [(p_i − c) × F_i; F_i] (eq 58: the contact wrench about the CoM c, world frame,
torque first as in eq 54) and W_d = W_MPC + M_ua q̈_d (eq 56), W_MPC the wrench (eq 54) of the
MPC's GRFs at the current foot positions. The torques are τ_tc = M_a v̇ + h_a − J_caᵀ F.

Where everything comes from (MuJoCo's own quantities, `mujoco.mjx`):

- M: ``mjx.full_m`` after ``mjx.crb`` (armature included); h = ``qfrc_bias`` (Coriolis, centrifugal,
  gravity; ``mjx.rne``) minus the joints' passive damping (``qfrc_passive`` = −b q̇ for this model).
- J_c: ``mjx.jac`` at the foot sites (sphere centres), J̇_c v: ``jac_dot`` (MJX's port of
  ``mj_jacDot``, built from ``cvel`` and ``cdof_dot``); the tests check both against MuJoCo C.
- All of them are in MuJoCo's generalised coordinates, whose free joint holds the trunk origin's
  linear velocity in the *world* frame (qvel[0:3]) and the angular velocity in the *trunk* frame
  (qvel[3:6]); the matching generalised forces are the world-frame force and the trunk-frame
  torque about the trunk origin. The QP is written entirely in those coordinates, so M, h, J_c and
  v̇ need no conversion; the only frame change is W_leg = M_ua q̈_d, whose torque rows are rotated
  to the world frame and moved from the trunk origin to the CoM before being added to W_MPC.

Two changes to eq 59's cost: R_tc acts on F − F_MPC rather than on F (see `TrunkParams`), and
(``swing_weight`` > 0, the default; 0 drops the term) the swing legs' joint accelerations are
pulled towards the acceleration the swing controller commands, so the base rows see the legs'
reaction as it will be applied. The torques of swing legs that the QP computes are not used (the
swing controller of §3.4.6 drives those legs).

A QP that fails (infeasible or non-finite) is data: its status is returned and the stance legs fall
back to the Jacobian-transpose torques τ = h_a − J_caᵀ F_MPC, so a batch element never poisons
the others. In the closed loop this is the per-trial stance mapping 'wbc'; the default 'jt' is the
Jacobian transpose alone (why: docs/design.md#stance-mapping-jacobian-transpose).
"""

from __future__ import annotations

import contextlib
import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx
from mujoco.mjx._src.support import jac_dot as _mjx_jac_dot

from jaxsmpc import qp as qpsolve
from jaxsmpc.physics import sim
from jaxsmpc.validation import field_checker
from sims.hyq import constants as hyq

N_VDOT = 18
N_FORCE = 12
N_VAR = N_VDOT + N_FORCE  # 30, U_tc of eq 59

# Row layout of the QP's constraint matrix (dense, 62 rows x 30 columns).
ROWS_BASE = slice(0, 6)  # M_u v̇ + h_u − J_cuᵀ F = 0 (unactuated rows of eq 35)
ROWS_FOOT = slice(6, 18)  # J_c v̇ = −J̇_c v for stance feet (eq 57); free rows for swing feet
ROWS_TAU = slice(18, 30)  # τ = M_a v̇ + h_a − J_caᵀ F within ±τ_max
ROWS_DDQ = slice(30, 42)  # q̈ within ±q̈_max
ROWS_FRIC = slice(42, 62)  # per foot: F_x ∓ μ F_z, F_y ∓ μ F_z, F_z (eq 50)
N_ROWS = 62


def cold_start(batch: tuple[int, ...] = (), dtype=None) -> tuple[jax.Array, jax.Array]:
    """The trunk QP's warm start of zeros, which is the solver's cold start: U (*batch, N_VAR) and
    y (*batch, N_ROWS); the loop carries it from the first leg step (`mpc.cold_start`'s analogue)."""
    dtype = jnp.zeros(()).dtype if dtype is None else dtype
    return jnp.zeros((*batch, N_VAR), dtype), jnp.zeros((*batch, N_ROWS), dtype)


def _default_qp_settings() -> qpsolve.Settings:
    # the plain ADMM test, as the loop's presets (docs/design.md#the-loops-qp-settings-keep-the-plain-admm);
    # explicit KKT inverse and a check every 25 iterations (docs/design.md#trunk-controller-qp-checked-every-25-iterations);
    # OSQP's 1e-4 termination and no Ruiz equilibration in float64 (`float32_scaling` sets float32's;
    # docs/design.md#trunk-controller-qp-eps-1e-4-ruiz-in-float32-only)
    return qpsolve.Settings(
        max_iter=1000,
        check_every=25,
        kkt_solver="inverse",
        eps_abs=1e-4,
        eps_rel=1e-4,
        rho=0.1,
        scaling=0,
        **qpsolve.PLAIN_ADMM,
    )


@dataclasses.dataclass(frozen=True)
class TrunkParams:
    """Static weights and limits of the trunk controller (eq 59).

    q_wrench: diagonal of Q_tc, order [torque x, y, z (N·m), force x, y, z (N)] (eq 54's order);
    r_vdot, r_force: diagonal of R_tc for v̇ and for F − F_MPC (eq 59 regularises F itself; we
    regularise its deviation from the MPC's GRFs instead, which leaves W_d unbiased and fixes the
    internal forces the wrench does not see (6 of 12 with four feet down, 1 of 6 with two) at the
    MPC's choice, so the QP is well conditioned); swing_weight: weight of the swing-leg
    acceleration tracking (0 = the thesis's cost); mu, f_min, f_max: the friction pyramid and normal
    force bounds of eq 50 (SPEC: 0.7, 10 N, 1000 N, as in the MPC); torque_limit [N·m];
    ddq_max: joint-acceleration bound [rad/s²]; refresh: recompute kinematics, M and h at the
    current qpos/qvel (True) or use the fields as the last physics step left them (one step old,
    as the Jacobian-transpose path reads them); warm_start: start each leg step's ADMM from the
    previous step's solution (v̇, F and the multipliers; the closed loop carries them) instead of
    v̇ = 0, F = F_MPC (why: docs/design.md#trunk-controller-warm-start-off); qp: `jaxsmpc.qp.Settings`;
    float32_scaling: Ruiz passes used instead of ``qp.scaling`` when the QP's data are float32 (the
    GPU's precision: without equilibration there one QP in ten stops at max_iter; design.md).
    The thesis gives no numbers for Q_tc, R_tc or q̈_max; these are ours.
    """

    q_wrench: tuple[float, float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    r_vdot: float = 1e-6
    r_force: float = 1e-2
    swing_weight: float = 1.0
    mu: float = 0.7
    f_min: float = 10.0
    f_max: float = 1000.0
    torque_limit: float = hyq.TORQUE_LIMIT
    ddq_max: float = 1000.0
    refresh: bool = True
    warm_start: bool = False
    qp: qpsolve.Settings = dataclasses.field(default_factory=_default_qp_settings)
    float32_scaling: int = 1

    def __post_init__(self):
        need = field_checker(self)

        need(
            len(self.q_wrench) == 6 and all(np.isfinite(self.q_wrench)) and min(self.q_wrench) >= 0.0,
            "q_wrench",
            "6 finite weights >= 0",
        )
        need(0.0 < self.r_vdot <= 1e3, "r_vdot", "in (0, 1e3]")
        need(0.0 < self.r_force <= 1e3, "r_force", "in (0, 1e3]")
        need(0.0 <= self.swing_weight <= 1e3, "swing_weight", "in [0, 1e3]")
        need(0.0 < self.mu <= 2.0, "mu", "in (0, 2]")
        need(0.0 <= self.f_min < self.f_max, "f_min", "in [0, f_max)")
        need(self.f_max <= 1e5, "f_max", "in (f_min, 1e5] N")
        need(0.0 < self.torque_limit <= 1000.0, "torque_limit", "in (0, 1000] N·m")
        need(0.0 < self.ddq_max <= 1e5, "ddq_max", "in (0, 1e5] rad/s²")
        need(isinstance(self.qp, qpsolve.Settings), "qp", "a jaxsmpc.qp.Settings")
        need(
            isinstance(self.float32_scaling, int)
            and not isinstance(self.float32_scaling, bool)
            and 0 <= self.float32_scaling <= 100,
            "float32_scaling",
            "an integer in [0, 100]",
        )

    def qp_settings(self, dtype) -> qpsolve.Settings:
        """The ADMM settings for QP data of this dtype: ``qp`` with ``float32_scaling`` Ruiz passes
        in float32 (or lower), ``qp`` as it is in float64."""
        if jnp.finfo(dtype).bits <= 32:
            return dataclasses.replace(self.qp, scaling=self.float32_scaling)
        return self.qp


class Dynamics(NamedTuple):
    """Whole-body quantities of one robot at one instant (MuJoCo generalised coordinates)."""

    M: jax.Array  # (18, 18) mass matrix
    h: jax.Array  # (18,) bias: Coriolis + gravity − passive
    Jc: jax.Array  # (12, 18) stacked foot-site Jacobians (legs LF, RF, LH, RH; rows x, y, z)
    Jdv: jax.Array  # (12,) J̇_c v
    feet: jax.Array  # (4, 3) foot-site positions, world
    com: jax.Array  # (3,) whole-body CoM, world
    base: jax.Array  # (3,) trunk origin, world
    rot: jax.Array  # (3, 3) trunk rotation (trunk to world)
    v: jax.Array  # (18,) qvel


class QP(NamedTuple):
    """One trunk-controller QP in `jaxsmpc.qp.solve`'s form: min ½xᵀPx + qᵀx, l <= Ax <= u, in the
    shifted variable x = [v̇; F − F_MPC] (rows as in ``ROWS_*``)."""

    P: jax.Array  # (30, 30)
    q: jax.Array  # (30,)
    A: jax.Array  # (62, 30)
    l: jax.Array  # (62,)
    u: jax.Array  # (62,)
    G: jax.Array  # (6, 12) W_com = G F (eq 58)
    w_d: jax.Array  # (6,) W_d (eq 56)
    shift: jax.Array  # (30,) [0; F_MPC]: the QP's variable is x = [v̇; F] − shift


class TrunkOutput(NamedTuple):
    """Result for one robot (leading batch axes in front when batched)."""

    tau: jax.Array  # (12,) τ_tc in leg order, within ±torque_limit (swing legs: the QP's value, not applied)
    vdot: jax.Array  # (18,) v̇
    force: jax.Array  # (4, 3) F, world frame (swing feet 0)
    wrench: jax.Array  # (6,) W_com = G F of the solution [torque; force]
    wrench_d: jax.Array  # (6,) W_d
    status: jax.Array  # () int jaxsmpc.qp.Status
    iterations: jax.Array  # () int ADMM iterations
    fallback: jax.Array  # () bool: the QP failed and τ is the Jacobian-transpose mapping
    dual: jax.Array | None = None  # (62,) the QP's multipliers y (a warm start for the next step)


def _skew(p):
    z = jnp.zeros_like(p[0])
    return jnp.array([[z, -p[2], p[1]], [p[2], z, -p[0]], [-p[1], p[0], z]])


def dynamics(m: mjx.Model, d: mjx.Data, refresh: bool = True) -> Dynamics:
    """M, h, J_c, J̇_c v and the poses the trunk QP needs, from MJX (see the module docstring)."""
    if refresh:
        d = mjx.kinematics(m, d)
        d = mjx.com_pos(m, d)
        d = mjx.crb(m, d)
        d = mjx.com_vel(m, d)
        d = mjx.rne(m, d)
    sites = sim.foot_site_ids(m)
    bodies = np.asarray(m.site_bodyid)[sites]
    feet = d.site_xpos[sites]
    jp = jnp.stack([mjx.jac(m, d, feet[i], int(bodies[i]))[0].T for i in range(4)])  # (4, 3, 18)
    jd = jnp.stack([_mjx_jac_dot(m, d, feet[i], int(bodies[i]))[0].T for i in range(4)])
    h = d.qfrc_bias + m.dof_damping * d.qvel  # qfrc_passive = −b q̇ (no springs in hyq.xml)
    return Dynamics(
        M=mjx.full_m(m, d),
        h=h,
        Jc=jp.reshape(12, -1),
        Jdv=(jd @ d.qvel).reshape(12),
        feet=feet,
        com=sim.com_position(m, d),
        base=sim.base_position(d),
        rot=sim.base_rotation(d),
        v=d.qvel,
    )


def contact_wrench_map(dyn: Dynamics, stance) -> jax.Array:
    """G (6, 12) of eq 58: W_com = G F = Σ_i [(p_i − c) × F_i; F_i] over stance feet."""
    cols = [
        jnp.concatenate([_skew(dyn.feet[i] - dyn.com), jnp.eye(3, dtype=dyn.com.dtype)]) * stance[i] for i in range(4)
    ]
    return jnp.concatenate(cols, axis=1)


def leg_inertia_wrench(dyn: Dynamics, ddq_d) -> jax.Array:
    """W_leg = M_ua q̈_d (eq 55) as [torque about the CoM, world; force, world] (6,)."""
    w = dyn.M[0:6, 6:18] @ ddq_d  # [force (world); torque about the trunk origin (trunk frame)]
    force = w[0:3]
    torque = dyn.rot @ w[3:6] + jnp.cross(dyn.base - dyn.com, force)
    return jnp.concatenate([torque, force])


def build_qp(params: TrunkParams, dyn: Dynamics, grf, stance, ddq_d, leg_wrench: bool = True) -> QP:
    """The QP of eq 59 for one robot.

    grf: (4, 3) MPC GRFs (world), from which W_MPC (eq 54) is formed at the current feet; stance:
    (4,) bool scheduled stance; ddq_d: (12,) desired joint accelerations (eq 56's q̈_d; for swing
    legs also the target of the swing tracking term); leg_wrench: add W_leg (eq 56) to W_d.
    """
    dt = dyn.M.dtype
    stance = jnp.asarray(stance, bool)
    st = stance.astype(dt)
    grf = jnp.asarray(grf, dt).reshape(4, 3) * st[:, None]
    ddq_d = jnp.asarray(ddq_d, dt).reshape(12)
    G = contact_wrench_map(dyn, st)
    w_d = G @ grf.reshape(12)
    if leg_wrench:
        w_d = w_d + leg_inertia_wrench(dyn, ddq_d)
    Q = jnp.diag(jnp.asarray(params.q_wrench, dt))

    # cost (×½ of eq 59's): ½‖GF − W_d‖²_Q + ½ r_v‖v̇‖² + ½ r_F‖F − F_MPC‖² + ½ w_sw‖q̈_sw − q̈_d‖²
    swing_j = jnp.concatenate([jnp.zeros(6, dt), jnp.repeat(1.0 - st, 3)]) * params.swing_weight
    target = jnp.concatenate([jnp.zeros(6, dt), ddq_d])
    P = jnp.zeros((N_VAR, N_VAR), dt)
    P = P.at[:N_VDOT, :N_VDOT].set(jnp.diag(params.r_vdot + swing_j))
    P = P.at[N_VDOT:, N_VDOT:].set(G.T @ Q @ G + params.r_force * jnp.eye(N_FORCE, dtype=dt))
    q = jnp.concatenate([-swing_j * target, -G.T @ Q @ w_d - params.r_force * grf.reshape(12)])

    inf = jnp.asarray(jnp.inf, dt)
    jct = dyn.Jc.T  # (18, 12)
    # dynamics rows: [M, −J_cᵀ] [v̇; F] = Sᵀτ − h
    dyn_rows = jnp.concatenate([dyn.M, -jct], axis=1)  # (18, 30)
    foot_rows = jnp.concatenate([dyn.Jc, jnp.zeros((12, N_FORCE), dt)], axis=1)
    ddq_rows = jnp.concatenate([jnp.zeros((12, 6), dt), jnp.eye(12, dtype=dt), jnp.zeros((12, N_FORCE), dt)], axis=1)
    mu = params.mu
    k_f = jnp.array([[1.0, 0.0, -mu], [1.0, 0.0, mu], [0.0, 1.0, -mu], [0.0, 1.0, mu], [0.0, 0.0, 1.0]], dt)
    fric = jnp.zeros((20, N_VAR), dt)
    for i in range(4):
        fric = fric.at[5 * i : 5 * i + 5, N_VDOT + 3 * i : N_VDOT + 3 * i + 3].set(k_f)
    A = jnp.concatenate([dyn_rows[0:6], foot_rows, dyn_rows[6:18], ddq_rows, fric], axis=0)

    foot_on = jnp.repeat(stance, 3)
    lim = params.torque_limit
    fz_lo = jnp.where(stance, params.f_min, 0.0).astype(dt)
    fz_hi = jnp.where(stance, params.f_max, 0.0).astype(dt)
    z4 = jnp.zeros(4, dt)
    i4 = jnp.full(4, inf)
    # per foot: F_x − μF_z <= 0, F_x + μF_z >= 0, same for y, F_min <= F_z <= F_max (0 for swing)
    fric_l = jnp.stack([-i4, z4, -i4, z4, fz_lo], axis=1).reshape(20)
    fric_u = jnp.stack([z4, i4, z4, i4, fz_hi], axis=1).reshape(20)
    l = jnp.concatenate(
        [
            -dyn.h[0:6],
            jnp.where(foot_on, -dyn.Jdv, -inf),
            -lim - dyn.h[6:18],
            jnp.full(12, -params.ddq_max, dt),
            fric_l,
        ]
    )
    u = jnp.concatenate(
        [
            -dyn.h[0:6],
            jnp.where(foot_on, -dyn.Jdv, inf),
            lim - dyn.h[6:18],
            jnp.full(12, params.ddq_max, dt),
            fric_u,
        ]
    )
    # shift to x = [v̇; F − F_MPC]: the same QP, but its linear term and bounds shrink to the
    # correction the MPC's GRFs need, so the ADMM's relative tolerances bound that correction
    # instead of the whole 850 N weight
    shift = jnp.concatenate([jnp.zeros(N_VDOT, dt), grf.reshape(12)])
    q = q + P @ shift
    a_shift = A @ shift
    l, u = l - a_shift, u - a_shift
    return QP(P, q, A, l, u, G, w_d, shift)


def joint_torques(dyn: Dynamics, vdot, force) -> jax.Array:
    """τ_tc = M_a v̇ + h_a − J_caᵀ F (12,), the actuated rows of eq 35."""
    return dyn.M[6:18] @ vdot + dyn.h[6:18] - dyn.Jc[:, 6:18].T @ force.reshape(12)


def solve(
    params: TrunkParams, m: mjx.Model, d: mjx.Data, grf, stance, ddq_d, leg_wrench: bool = True, warm=None
) -> TrunkOutput:
    """Trunk controller for one robot (vmap for a batch; `solve_batch` does). Never raises on data.

    Without ``warm`` the ADMM starts at x = 0 of the shifted QP, i.e. at v̇ = 0 and F = F_MPC,
    which already satisfies the friction rows and nearly the wrench tracking. ``warm`` = (U, y):
    the previous step's [v̇; F] (30,) and multipliers (62,), used when ``params.warm_start``.
    """
    dyn = dynamics(m, d, params.refresh)
    prob = build_qp(params, dyn, grf, stance, ddq_d, leg_wrench)
    dt = prob.q.dtype
    st = jnp.asarray(stance, bool)
    grf = jnp.asarray(grf, dt).reshape(4, 3) * st[:, None]
    start = None
    if params.warm_start and warm is not None:
        u_prev, y_prev = warm
        x0 = u_prev - prob.shift
        x0 = x0.at[N_VDOT:].set(jnp.where(jnp.repeat(st, 3) > 0, x0[N_VDOT:], 0.0))  # swing feet: F = 0
        ok0 = jnp.all(jnp.isfinite(x0)) & jnp.all(jnp.isfinite(y_prev))
        start = (jnp.where(ok0, x0, 0.0), jnp.where(ok0, y_prev, 0.0))
    sol = qpsolve.solve(
        prob.P, prob.q, prob.A, prob.l, prob.u, settings=params.qp_settings(prob.P.dtype), warm_start=start
    )
    ok = ((sol.status == qpsolve.Status.SOLVED) | (sol.status == qpsolve.Status.MAX_ITER)) & jnp.all(
        jnp.isfinite(sol.x)
    )
    x = jnp.where(ok, sol.x + prob.shift, prob.shift)
    vdot, force = x[:N_VDOT], x[N_VDOT:]
    tau_qp = joint_torques(dyn, vdot, force)
    tau_jt = dyn.h[6:18] - dyn.Jc[:, 6:18].T @ grf.reshape(12)
    tau = jnp.where(ok, tau_qp, tau_jt)
    # a MAX_ITER iterate (or the fallback) may exceed the limits the QP would hold: clip
    tau = jnp.clip(jnp.where(jnp.isfinite(tau), tau, 0.0), -params.torque_limit, params.torque_limit)
    return TrunkOutput(
        tau=tau,
        vdot=vdot,
        force=force.reshape(4, 3),
        wrench=prob.G @ force,
        wrench_d=prob.w_d,
        status=sol.status,
        iterations=sol.iterations,
        fallback=~ok,
        dual=jnp.where(ok, sol.y, 0.0),
    )


def solve_batch(
    params: TrunkParams, m: mjx.Model, d: mjx.Data, grf, stance, ddq_d, leg_wrench: bool = True, warm=None
) -> TrunkOutput:
    """`solve` over a leading batch axis of d, grf (B, 4, 3), stance (B, 4), ddq_d (B, 12)
    (and ``warm`` = (U (B, 30), y (B, 62)))."""
    if warm is None:
        out = jax.vmap(lambda dd, g, s, a: solve(params, m, dd, g, s, a, leg_wrench))(d, grf, stance, ddq_d)
    else:
        out = jax.vmap(lambda dd, g, s, a, w: solve(params, m, dd, g, s, a, leg_wrench, w))(d, grf, stance, ddq_d, warm)
    if _ITERATION_HOOK:  # read when traced: only a program compiled inside `recording_iterations` calls back
        jax.debug.callback(_ITERATION_HOOK[-1], out.iterations, out.status)
    return out


_ITERATION_HOOK: list = []


@contextlib.contextmanager
def recording_iterations(callback):
    """For diagnostics: programs traced inside this context hand every `solve_batch` call's ADMM
    iterations and statuses (host arrays, (B,)) to ``callback`` as they run
    (`jaxsmpc bench trunk --loop-seconds`)."""
    _ITERATION_HOOK.append(callback)
    try:
        yield
    finally:
        _ITERATION_HOOK.remove(callback)


def stance_torque_wbc(params: TrunkParams, m: mjx.Model, d: mjx.Data, grf, stance, ddq_d, leg_wrench: bool = True):
    """Drop-in for the closed loop's stance path: (τ (4, 3), status (), iterations ()).

    Same role as `jaxsmpc.control.legs.stance_torque` (MPC GRFs -> stance-leg torques), but from the whole
    body QP of eq 59; the closed loop keeps its swing torques for swing legs and selects per trial
    between the two stance paths with ``jnp.where(wbc, tau_wbc, tau_jt)``.
    """
    out = solve(params, m, d, grf, stance, ddq_d, leg_wrench)
    return out.tau.reshape(4, 3), out.status, out.iterations


from jaxsmpc.presets import STANCE_MAPPINGS  # noqa: E402  (the names, shared with the schema)


def stance_mapping_code(names) -> np.ndarray:
    """Per-trial column 'stance_mapping' ('jt' | 'wbc') -> (B,) bool, True for the trunk QP."""
    names = [n.decode() if isinstance(n, bytes) else str(n) for n in np.asarray(names, dtype=object).ravel()]
    for n in names:
        if n not in STANCE_MAPPINGS:
            raise ValueError(f"stance_mapping: unknown value {n!r}; allowed: {', '.join(STANCE_MAPPINGS)}")
    return np.array([n == "wbc" for n in names], dtype=bool)
