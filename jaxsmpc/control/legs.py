"""Leg control at 250 Hz (§3.4.2, §3.4.6, §3.4.8): swing trajectories, leg kinematics, joint torques.

HyQ's legs (LF, RF, LH, RH) each have HAA, HFE and KFE joints. In the trunk frame, leg i's HAA
axis is ∓x (left/right), HFE and KFE axes are +y after the HAA rotation, and the links hang along
-z at zero angles (the URDF's chain):

    p_foot = p_HAA + R_x(-s_i q_HAA) [-l1 sin q_HFE - l2 sin(q_HFE + q_KFE), 0,
                                     -l0 - l1 cos q_HFE - l2 cos(q_HFE + q_KFE)]

with s_i = +1 for left legs and -1 for right legs, l0/l1/l2 the HAA-HFE offset, thigh and shin.
Front knees bend with q_KFE < 0, hind knees with q_KFE > 0.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from sims.hyq import constants as hyq


@dataclasses.dataclass(frozen=True)
class LegGeometry:
    """Static leg geometry (`sims.hyq.constants`), trunk frame, legs LF, RF, LH, RH."""

    hip: tuple = tuple(tuple(float(v) for v in h) for h in hyq.HIP_POSITIONS)
    side: tuple = (1.0, -1.0, 1.0, -1.0)
    knee: tuple = (-1.0, -1.0, 1.0, 1.0)
    l0: float = float(hyq.LINK_LENGTHS[0])
    l1: float = float(hyq.LINK_LENGTHS[1])
    l2: float = float(hyq.LINK_LENGTHS[2])
    foot_radius: float = float(hyq.FOOT_RADIUS)


def foot_position_leg(q, hip, side, l0, l1, l2):
    """Foot (sphere centre) position in the trunk frame for one leg; q: (3,) -> (3,)."""
    haa, hfe, kfe = q[0], q[1], q[2]
    vx = -l1 * jnp.sin(hfe) - l2 * jnp.sin(hfe + kfe)
    vz = -l0 - l1 * jnp.cos(hfe) - l2 * jnp.cos(hfe + kfe)
    a = -side * haa
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.asarray(hip) + jnp.stack([vx, -s * vz, c * vz])


def forward_kinematics(geom: LegGeometry, q):
    """Foot positions in the trunk frame. q: (4, 3) joint angles -> (4, 3)."""
    hip = jnp.asarray(geom.hip, dtype=q.dtype)
    side = jnp.asarray(geom.side, dtype=q.dtype)
    fk = lambda qi, h, s: foot_position_leg(qi, h, s, geom.l0, geom.l1, geom.l2)
    return jax.vmap(fk)(q, hip, side)


def jacobian(geom: LegGeometry, q):
    """Foot Jacobians ∂p_foot/∂q_leg in the trunk frame. q: (4, 3) -> (4, 3, 3)."""
    hip = jnp.asarray(geom.hip, dtype=q.dtype)
    side = jnp.asarray(geom.side, dtype=q.dtype)
    fk = lambda qi, h, s: foot_position_leg(qi, h, s, geom.l0, geom.l1, geom.l2)
    return jax.vmap(jax.jacfwd(fk))(q, hip, side)


def inverse_kinematics(geom: LegGeometry, p):
    """Joint angles that put each foot at ``p`` (4, ..., 3), trunk frame. Returns (q (4, ..., 3),
    reachable (4, ...)): leg i's targets are ``p[i]``, any number of them.

    Unreachable targets are clamped to the workspace boundary (knee straight / folded), so the result
    is always finite; ``reachable`` says whether the target was inside it.
    """
    lead = (4,) + (1,) * (p.ndim - 2)
    hip = jnp.asarray(geom.hip, dtype=p.dtype).reshape(lead + (3,))
    side = jnp.asarray(geom.side, dtype=p.dtype).reshape(lead)
    knee = jnp.asarray(geom.knee, dtype=p.dtype).reshape(lead)
    d = p - hip
    py, pz = d[..., 1], d[..., 2]
    a = jnp.arctan2(py, -pz)  # a = -s q_HAA rotates the leg plane onto the sagittal plane
    haa = -side * a
    rho = jnp.sqrt(py**2 + pz**2)
    x = -d[..., 0]
    z = rho - geom.l0
    l1, l2 = geom.l1, geom.l2
    d2 = x**2 + z**2
    cos_k = (d2 - l1**2 - l2**2) / (2.0 * l1 * l2)
    reachable = (cos_k <= 1.0) & (cos_k >= -1.0)
    cos_k = jnp.clip(cos_k, -1.0 + 1e-9, 1.0 - 1e-9)
    kfe = knee * jnp.arccos(cos_k)
    sin_k = knee * jnp.sqrt(1.0 - cos_k**2)  # sin(kfe), cos(kfe) = cos_k
    hfe = jnp.arctan2(x, z) - jnp.arctan2(l2 * sin_k, l1 + l2 * cos_k)
    return jnp.stack([haa, hfe, kfe], axis=-1), reachable


def range_excess(geom: LegGeometry, p, margin: float):
    """How far [rad] the IK of foot targets ``p`` (4, ..., 3, trunk frame) leaves the joint ranges
    (`sims.hyq.constants.JOINT_RANGE`) shrunk by ``margin`` on each side: the largest of the three
    joints' excesses, 0 inside, 1 for a target out of reach. Shape (4, ...)."""
    q, reachable = inverse_kinematics(geom, p)
    rng = jnp.asarray(hyq.JOINT_RANGE, dtype=p.dtype).reshape((4,) + (1,) * (p.ndim - 2) + (3, 2))
    excess = jnp.maximum(rng[..., 0] + margin - q, q - rng[..., 1] + margin)
    return jnp.where(reachable, jnp.max(jnp.maximum(excess, 0.0), axis=-1), 1.0)


# ----------------------------------------------------------------------------------------------
# Swing trajectory (§3.4.2): two cubic-spline halves of an ellipse in the horizontal frame.


def _cubic(u):
    """Cubic with zero end velocities: value, d/du, d²/du² of 3u² - 2u³ on u ∈ [0, 1]."""
    return 3 * u**2 - 2 * u**3, 6 * u - 6 * u**2, 6 - 12 * u


def _profile(p0z, apex_z, pfz, s):
    """Vertical swing profile: p0z → apex_z on s ∈ [0, ½], apex_z → pfz on [½, 1] (two cubics)."""
    first = s < 0.5
    u = jnp.where(first, 2 * s, 2 * s - 1)
    g, dg, ddg = _cubic(u)
    za = jnp.where(first, p0z, apex_z)
    zb = jnp.where(first, apex_z, pfz)
    return za + (zb - za) * g, (zb - za) * dg * 2.0, (zb - za) * ddg * 4.0


def swing_trajectory(p0, pf, apex_z, s, swing_time, delay=0.0):
    """Foot reference of a swing at progress ``s`` ∈ [0, 1] from lift-off ``p0`` to touchdown ``pf``.

    The horizontal path is one cubic from p0 to pf; the vertical path is two cubics, p0_z → apex_z
    on s ∈ [0, ½] and apex_z → pf_z on s ∈ [½, 1], all with zero velocity at their ends, so the foot
    lifts, peaks at mid-swing and sets down vertically (the two halves of the ellipse of §3.4.2).
    ``delay``: the horizontal cubic runs on s ∈ [start, 1 - end] only, so the foot first rises and
    last sets down in place, as on the ellipse; a scalar (start = end, in [0, 0.3)) or (..., 2)
    per swing (`swing_plan`, which lengthens them where the terrain along the path needs it).
    At a fifth of the way across, the ellipse is at 80 % of its apex, the cubics at 62 % with no
    delay and 79 % at a delay of 0.15. Returns (position, velocity, acceleration), each (..., 3);
    time derivatives use ds/dt = 1/swing_time. p0, pf: (..., 3); apex_z, s: (...,).
    """
    s = jnp.clip(s, 0.0, 1.0)
    delay = jnp.asarray(delay, dtype=p0.dtype)
    start, end = (delay, delay) if delay.ndim == 0 else (delay[..., 0], delay[..., 1])
    span = 1.0 - start - end
    sx = jnp.clip((s - start) / span, 0.0, 1.0)
    h, dh, ddh = _cubic(sx)
    t_xy = swing_time * span
    xy = p0[..., :2] + (pf[..., :2] - p0[..., :2]) * h[..., None]
    vxy = (pf[..., :2] - p0[..., :2]) * (dh / t_xy)[..., None]
    axy = (pf[..., :2] - p0[..., :2]) * (ddh / t_xy**2)[..., None]
    moving = ((s > start) & (s < 1.0 - end))[..., None]
    vxy = jnp.where(moving, vxy, 0.0)
    axy = jnp.where(moving, axy, 0.0)
    z, dz, ddz = _profile(p0[..., 2], apex_z, pf[..., 2], s)
    pos = jnp.concatenate([xy, z[..., None]], axis=-1)
    vel = jnp.concatenate([vxy, (dz / swing_time)[..., None]], axis=-1)
    acc = jnp.concatenate([axy, (ddz / swing_time**2)[..., None]], axis=-1)
    return pos, vel, acc


def swing_plan(
    path_top,
    p0,
    pf,
    apex_z,
    foot_radius,
    xy_delay,
    clearance,
    max_extra,
    apex_drops=(0.0,),
    joint_excess=None,
    n_delay=9,
    n_s=61,
    n_joint=6,
):
    """Delays (..., 2) of a swing's horizontal move and its apex height (...,): the plan that keeps
    the foot ``clearance`` above the terrain along its path (the frontal-collision criterion of the
    VFA, §3.4.3) and, given ``joint_excess``, the legs inside their joint ranges.

    path_top (..., K): the highest terrain within the foot's radius at K points evenly along the
    straight path from lift-off (first) to touchdown (last); p0, pf (..., 3): foot-centre lift-off
    and touchdown; apex_z (...,): the nominal apex of `swing_trajectory`. While the foot rises
    (s < ½), terrain more than 2 cm above the lift-off ground is an obstacle, while it descends,
    terrain that far above the touchdown ground: a foot stepping up onto a box rises in place until
    it clears the box's face, one stepping down moves past the edge it leaves before it descends.
    Each delay is searched on ``n_delay`` values from ``xy_delay`` to ``xy_delay + max_extra``, the
    apex on ``apex_z - apex_drops``. ``joint_excess(pos (..., A, P, J, 3), s (J,)) -> (..., A, P, J)``:
    how far [rad] the leg leaves its joint range with its foot at ``pos`` at progress ``s`` (checked on
    ``n_joint`` points of s ∈ [0.25, 1]). Ranking: plans that clear the terrain first, then those in
    range, then the least apex drop, then the smallest delay sum (else the least deep collision, or
    the least excess summed over the points), so a swing over level ground within range keeps
    (xy_delay, xy_delay) and the apex.
    """
    dt = path_top.dtype
    k = path_top.shape[-1]
    d = xy_delay + max_extra * jnp.linspace(0.0, 1.0, n_delay, dtype=dt)
    a, e = jnp.meshgrid(d, d, indexing="ij")
    a, e = a.reshape(-1), e.reshape(-1)  # (P,) candidate (start, end)
    drops = jnp.asarray(apex_drops, dtype=dt)  # (A,)
    apex = apex_z[..., None] - drops  # (..., A)

    def shape(s):  # horizontal fraction (P, S) and heights (..., A, S) at progress s
        h = _cubic(jnp.clip((s[None, :] - a[:, None]) / (1.0 - a - e)[:, None], 0.0, 1.0))[0]
        z = _profile(p0[..., 2, None, None], apex[..., :, None], pf[..., 2, None, None], s)[0]
        return h, z

    s = jnp.linspace(0.0, 1.0, n_s, dtype=dt)
    h, z = shape(s)
    idx = jnp.clip(h * (k - 1), 0.0, k - 1.0)
    lo, hi = jnp.floor(idx).astype(jnp.int32), jnp.ceil(idx).astype(jnp.int32)
    top = jnp.maximum(jnp.take(path_top, lo, axis=-1), jnp.take(path_top, hi, axis=-1))  # (..., P, S)
    level = jnp.where(s < 0.5, p0[..., 2, None, None], pf[..., 2, None, None]) - foot_radius + 0.02
    dip = jnp.where(
        top[..., None, :, :] > level[..., None, :, :],
        top[..., None, :, :] + foot_radius + clearance - z[..., :, None, :],
        0.0,
    )  # (..., A, P, S)
    worst = jnp.max(jnp.maximum(dip, 0.0), axis=-1)  # (..., A, P)
    cost = jnp.where(worst > 1e-4, 100.0 + worst, 0.0) + a + e + jnp.arange(len(apex_drops), dtype=dt)[:, None]
    if joint_excess is not None:
        sj = jnp.linspace(0.25, 1.0, n_joint, dtype=dt)
        hj, zj = shape(sj)
        xy = p0[..., None, None, :2] + (pf - p0)[..., None, None, :2] * hj[..., None]  # (..., P, J, 2)
        pos = jnp.concatenate(
            [
                jnp.broadcast_to(xy[..., None, :, :, :], zj.shape[:-1] + hj.shape + (2,)),
                jnp.broadcast_to(zj[..., :, None, :, None], zj.shape[:-1] + hj.shape + (1,)),
            ],
            -1,
        )
        jx = jnp.sum(joint_excess(pos, sj), axis=-1)  # (..., A, P)
        cost = cost + jnp.where(jx > 1e-4, 10.0 + 100.0 * jx, 0.0)
    flat = cost.reshape(cost.shape[:-2] + (-1,))
    i = jnp.argmin(flat, axis=-1)
    ia, ip = i // a.shape[0], i % a.shape[0]
    return jnp.stack([a[ip], e[ip]], axis=-1), jnp.take_along_axis(apex, ia[..., None], axis=-1)[..., 0]


# ----------------------------------------------------------------------------------------------
# Joint torques (§3.4.6, §3.4.8-3.4.9 in their simple forms).


@dataclasses.dataclass(frozen=True)
class LegControlParams:
    """Static leg-controller gains.

    Swing legs are feedback-linearised in joint space (§3.4.6): τ = M_aa (q̈_d + Kp e + Kd ė) + h_a,
    with the per-leg 3×3 joint-space inertia M_aa and bias h_a (Coriolis + gravity) from the
    simulator, so the gains are accelerations per radian: ``swing_omega`` is the closed-loop
    natural frequency [rad/s], ``swing_zeta`` the damping ratio. Stance legs apply τ = -Jᵀ F + h_a
    plus a light joint damping ``stance_kd`` [N·m·s/rad]. ``torque_limit`` [N·m]: bound on each
    joint's torque (a stance leg's three are scaled together, `limit_torque`).
    ``swing_xy_delay``: see `swing_trajectory` (why: docs/design.md#swing_xy_delay);
    ``swing_clearance`` [m] and ``swing_max_delay``: see `swing_plan` (0 keeps every swing's
    delays at swing_xy_delay; why: docs/design.md#swing_timing). ``swing_joint_check``: the plan
    also keeps the leg inside its joint ranges less ``swing_joint_margin`` [rad], by its delays
    or by lowering the apex up to ``swing_apex_drop`` [m] (why: docs/design.md#swing_joint_check).
    ``touchdown_speed`` [m/s]: a leg scheduled in stance whose foot has not yet touched the
    terrain (a late touchdown) keeps the swing controller, holding the foot's horizontal position
    and descending at this speed; it gets stance torques from its first contact to its lift-off,
    also when the foot bounces. 0 applies stance torques by the schedule alone
    (why: docs/design.md#touchdown_speed); ``touchdown_gain`` [1/s] adds this much speed per m
    the late foot is still above its planned foothold, so that one that lags a step down closes
    the gap within a few leg steps (0: the constant speed; why: docs/design.md#touchdown_gain).
    ``release_steps``: a touched foot out of contact for
    this many consecutive leg-control steps loses its stance torques again until it is back on
    the terrain (0: never, the default; why: docs/design.md#release_steps-off).
    """

    swing_omega: float = 45.0
    swing_zeta: float = 1.0
    stance_kd: float = 2.0
    swing_xy_delay: float = 0.15
    swing_clearance: float = 0.03
    swing_max_delay: float = 0.2
    torque_limit: float = 150.0
    touchdown_speed: float = 0.2
    touchdown_gain: float = 10.0
    release_steps: int = 0
    swing_joint_check: bool = True
    swing_apex_drop: float = 0.06
    swing_joint_margin: float = 0.01

    def __post_init__(self):
        if not 0.0 < self.swing_omega <= 200.0:
            raise ValueError(f"swing_omega must be in (0, 200] rad/s, got {self.swing_omega}")
        if not 0.0 < self.swing_zeta <= 3.0:
            raise ValueError(f"swing_zeta must be in (0, 3], got {self.swing_zeta}")
        if not 0.0 <= self.stance_kd <= 100.0:
            raise ValueError(f"stance_kd must be in [0, 100], got {self.stance_kd}")
        if not 0.0 <= self.swing_xy_delay < 0.3:
            raise ValueError(f"swing_xy_delay must be in [0, 0.3), got {self.swing_xy_delay}")
        if not 0.0 <= self.swing_clearance <= 0.2:
            raise ValueError(f"swing_clearance must be in [0, 0.2] m, got {self.swing_clearance}")
        if not 0.0 <= self.swing_max_delay <= 0.45 - self.swing_xy_delay:
            raise ValueError(
                "swing_max_delay must be in [0, 0.45 - swing_xy_delay] (the horizontal move keeps "
                f"at least a tenth of the swing), got {self.swing_max_delay}"
            )
        if not 0.0 <= self.touchdown_gain <= 50.0:
            raise ValueError(f"touchdown_gain must be in [0, 50] 1/s, got {self.touchdown_gain}")
        if not 0.0 <= self.touchdown_speed <= 2.0:
            raise ValueError(f"touchdown_speed must be in [0, 2] m/s, got {self.touchdown_speed}")
        if not (isinstance(self.release_steps, int) and 0 <= self.release_steps <= 100):
            raise ValueError(f"release_steps must be an int in [0, 100], got {self.release_steps}")
        if not isinstance(self.swing_joint_check, bool):
            raise ValueError(f"swing_joint_check must be true or false, got {self.swing_joint_check!r}")
        if not 0.0 <= self.swing_apex_drop <= 0.1:
            raise ValueError(f"swing_apex_drop must be in [0, 0.1] m, got {self.swing_apex_drop}")
        if not 0.0 <= self.swing_joint_margin <= 0.2:
            raise ValueError(f"swing_joint_margin must be in [0, 0.2] rad, got {self.swing_joint_margin}")
        if not 0.0 < self.torque_limit <= 1000.0:
            raise ValueError(f"torque_limit must be in (0, 1000] N·m, got {self.torque_limit}")


def swing_torque(params: LegControlParams, m_leg, bias, q, dq, q_d, dq_d, ddq_d):
    """Inverse-dynamics feed-forward plus PD for swing legs (§3.4.6). Shapes (4, 3); m_leg (4, 3, 3)."""
    kp = params.swing_omega**2
    kd = 2.0 * params.swing_zeta * params.swing_omega
    acc = ddq_d + kp * (q_d - q) + kd * (dq_d - dq)
    return jnp.einsum("lij,lj->li", m_leg, acc) + bias


def stance_torque(params: LegControlParams, jac_world, grf, bias, dq):
    """τ = -Jᵀ F + h_a - K_d q̇ for stance legs: the foot pushes the ground with -F (eq 54 via Jᵀ).

    jac_world: (4, 3, 3) foot Jacobians in the world frame; grf: (4, 3) world-frame GRFs.
    """
    return -jnp.einsum("lji,lj->li", jac_world, grf) + bias - params.stance_kd * dq


def limit_torque(tau, limit):
    """Scale each leg's torque vector (4, 3) so its largest joint torque is at most ``limit``.

    Unlike a per-joint clip, this keeps the direction of the foot force a stance leg applies.
    """
    peak = jnp.max(jnp.abs(tau), axis=-1, keepdims=True)
    return tau * jnp.minimum(1.0, limit / jnp.maximum(peak, 1e-12))


def leg_inertia_wrench(m_ua_legs, ddq_d):
    """W_leg = M_ua q̈_d (eq 55): the wrench the legs' desired accelerations put on the base.

    m_ua_legs: (6, 12) base-joint block of the mass matrix; ddq_d: (12,). Returns (6,) in the
    simulator's base coordinates (linear part first for a MuJoCo free joint).
    """
    return m_ua_legs @ ddq_d
