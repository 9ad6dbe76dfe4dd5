"""Static settings of the closed loop (`LoopConfig`) and the MPC QP settings it runs with."""

from __future__ import annotations

import dataclasses
import math

from jaxsmpc import mpc, qp
from jaxsmpc.control import footholds as fh
from jaxsmpc.control import gait as gt
from jaxsmpc.control import legs as lg
from jaxsmpc.control import trunk as tc
from jaxsmpc.physics import sim
from jaxsmpc.validation import field_checker
from sims import scenes

# State weights of the closed loop's MPC, x = [Θ, r, ω, ṙ]: eq 86's, except the horizontal position
# and velocity weights (r_x, r_y, ṙ_x, ṙ_y), 20 instead of 1: a deviation from the thesis
# (why: docs/design.md#q_walk-horizontal-weights-20).
Q_WALK = (200.0, 200.0, 50.0, 20.0, 20.0, 50.0, 1.0, 1.0, 1.0, 20.0, 20.0, 50.0)


# ADMM settings of the closed loop's MPC QP (`jaxsmpc.qp.Settings`, the CPU default): OSQP's
# termination at eps 1e-4, at most 1000 iterations per tick (`jaxsmpc.mpc.MPCParams` allows 4000),
# warm-started from the previous tick's shifted solution. A tick that reaches the cap records
# Status.MAX_ITER and applies the step of the latest converged plan that falls on that tick. The
# compacted tail runs the last running quarter of the batch on alone (one level); scaling 0: no
# Ruiz equilibration. The GPU studies in `sweeps/` (thesis.toml, sigma_p.toml) set `FAST_QP`.
# (why: docs/design.md#loop_qp-iteration-budget)
# The general-purpose checks (duality gap, polishing, convexity) stay off: the loop's QPs are
# convex by construction and its results were measured with the residual test alone
# (why: docs/design.md#the-loops-qp-settings-keep-the-plain-admm).
LOOP_QP = qp.Settings(
    eps_abs=1e-4,
    eps_rel=1e-4,
    max_iter=1000,
    compact_fraction=0.25,
    scaling=0,
    **qp.PLAIN_ADMM,
)
# LOOP_QP with the inverse KKT, a warm start of ρ (each tick starts from the previous tick's final
# ρ), a two-level compacted tail and `refactor_fraction` 1/8 (a check where at most an eighth of the
# batch changes ρ factorises only those elements; the same iterates): the fastest measured on a GPU.
# (why: docs/design.md#fast_qp-the-gpu-settings)
FAST_QP = dataclasses.replace(LOOP_QP, kkt_solver="inverse", warm_rho=True, compact_levels=2, refactor_fraction=0.125)


# Friction coefficient of the closed loop's MPC pyramid (eq 50): 0.4, below Table 1's μ = 0.7 and
# the simulated feet's 1.0, a deviation from the thesis
# (why: docs/design.md#mu_walk-friction-pyramid-below-the-thesis).
MU_WALK = 0.4


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Static settings of the closed loop (one compiled program per distinct config).

    course: a built-in course ('pallets', 'flat'), a course file (*.toml), or a
    `sims.scenes.CourseSpec` (a table is turned into one); a course with ranges is drawn per trial
    (the trials then carry their own world data, `jaxsmpc.physics.world`); duration: time limit of a trial [s] (rounded up to whole ticks);
    leg_rate: leg-control rate [Hz] (250 in the thesis), such that Ts·leg_rate and
    1/(leg_rate·timestep) are integers; mpc: `jaxsmpc.mpc.MPCParams` (Ts, N, ...; default: eq 86
    with the `Q_WALK` state weights, the `LOOP_QP` solver settings and μ = `MU_WALK`);
    sim: `jaxsmpc.physics.sim.SimConfig`; gait, footholds, legs: parameters of those modules.
    com_height: CoM height above the plane fitted under the feet [m] (eq 32); step_height: swing
    apex above the highest of lift-off, touchdown and the terrain in between [m].
    lateral_anchor: hold the reference's world y at the start value (a straight course) instead of
    eq 31's r_y (why: docs/design.md#lateral_anchor-straight-course).
    leg_inertia: add the legs' wrench M_ua q̈_d to the MPC wrench (eq 55-56);
    foothold_freeze: swing progress after which a swing leg's foothold is no longer adapted.
    speed_ramp: time [s] over which the forward speed command rises linearly from 0 to the trial's
    speed (0: a step at the start command) (why: docs/design.md#speed_ramp-start-ramp).
    trunk_controller: compile the trunk controller (eq 59, `jaxsmpc.control.trunk`), which maps the
    MPC wrench to stance torques in the trials whose ``stance_mapping`` column is 'wbc' (the others
    use the Jacobian transpose, §3.4.8; why: docs/design.md#stance-mapping-jacobian-transpose);
    `run_batch` turns it on when a batch asks for it (off, the program is smaller and compiles
    faster). trunk: `jaxsmpc.control.trunk.TrunkParams`. With ``leg_inertia`` the trunk QP adds the
    legs' wrench M_ua q̈_d to W_d (eq 56), as the Jacobian-transpose path adds it to the GRFs.
    arms_on_anchor: False (default): the foot moment arms p_i[k] of eq 42/74 at steps k ≥ 1 are
    taken about eq 31's CoM reference (the measured CoM moved with the commanded velocity), also
    when ``lateral_anchor`` holds the reference's y; True takes them about the anchored reference
    (why: docs/design.md#arms_on_anchor-moment-arms-about-the-com-reference).
    start_hold: a leg whose start phase is mid-swing stays on the ground until its scheduled
    touchdown (`jaxsmpc.control.gait.start_hold`) instead of jumping to the middle of its swing
    (why: docs/design.md#start_hold).
    foothold_rigid_velocity: the footholds' velocity terms (eq 26, 28 and the velocity feedback)
    use the CoM velocity of the rigid trunk (trunk twist at the CoM) instead of the whole-body CoM
    velocity, which carries the swing legs' momentum; the MPC's state keeps the whole-body CoM
    velocity (why: docs/design.md#foothold_rigid_velocity).
    foothold_vel_tau: time constant [s] of a first-order low-pass filter, over the ticks, on that
    velocity (0: each tick's own measurement, as eq 26; why: docs/design.md#foothold_vel_tau).
    plane_tau: time constant [s] of a first-order low-pass filter, over the ticks, on the terrain
    plane of each horizon step (eq 32; `com_reference.filter_plane`; 0: each tick's own fit, as in
    the thesis) (why: docs/design.md#plane_tau-terrain-plane-filter).
    reference_hold: build the CoM reference at the stance changes and hold it between them (ZOH,
    §3.4.5, `com_reference.held_times`); False: eq 29-31 at each MPC step's own time.
    steer_lateral [1/s], steer_yaw [1/s]: the course's supervisor, which chooses eq 29-30's inputs
    (§3.4.5: "selected by the user or a supervision system"): a lateral velocity command
    V_f,y = -steer_lateral (y - y_start), at most 0.1 m/s, and a yaw-rate command ψ̇_d =
    -steer_yaw ψ, at most 0.3 rad/s, steer the trunk back to the course's line and heading (0:
    V_f,y = ψ̇_d = 0; why: docs/design.md#steer-the-courses-supervisor).
    Noise on the state the controller sees (std per component; 0 = ground truth): noise_omega
    [rad/s], noise_vel [m/s], noise_theta [rad], noise_pos [m].
    Fall: trunk height above the terrain below ``fall_height`` [m], |roll| or |pitch| above
    ``fall_angle`` [rad], or a trunk contact; a shin or knee contact is a fall only where the shins
    do not collide (``sim.shin_collisions`` off, the `tuned` preset), else a counted shin strike.
    progress_every: ticks between progress lines on stderr while a batch runs (0: none; the
    sweep command sets it); only reporting, the arithmetic is the same.
    """

    course: str = "pallets"
    duration: float = 45.0
    leg_rate: float = 250.0
    mpc: mpc.MPCParams = dataclasses.field(
        default_factory=lambda: mpc.MPCParams(Q=Q_WALK, qp_settings=LOOP_QP, mu=MU_WALK)
    )
    sim: sim.SimConfig = dataclasses.field(default_factory=sim.SimConfig)
    gait: gt.GaitParams = dataclasses.field(default_factory=gt.GaitParams)
    footholds: fh.FootholdParams = dataclasses.field(default_factory=fh.FootholdParams)
    legs: lg.LegControlParams = dataclasses.field(default_factory=lg.LegControlParams)
    com_height: float = 0.56
    step_height: float = 0.10
    lateral_anchor: bool = True
    leg_inertia: bool = False
    foothold_freeze: float = 0.6
    speed_ramp: float = 1.0
    trunk_controller: bool = False
    trunk: tc.TrunkParams = dataclasses.field(default_factory=tc.TrunkParams)
    arms_on_anchor: bool = False
    start_hold: bool = True
    foothold_rigid_velocity: bool = True
    foothold_vel_tau: float = 0.1
    plane_tau: float = 0.2
    reference_hold: bool = False
    steer_lateral: float = 0.0
    steer_yaw: float = 0.0
    noise_omega: float = 0.0
    noise_vel: float = 0.0
    noise_theta: float = 0.0
    noise_pos: float = 0.0
    fall_height: float = 0.30
    fall_angle: float = 0.7
    progress_every: int = 0

    def __post_init__(self):
        need = field_checker(self)

        if isinstance(self.course, dict):
            object.__setattr__(self, "course", scenes.parse_course(self.course))
        try:
            scenes.load_spec(self.course)
        except scenes.CourseError as e:
            raise ValueError(f"LoopConfig.course: {e}") from None
        need(0.0 < self.duration <= 600.0, "duration", "in (0, 600] s")
        ts = self.mpc.ts
        need(
            abs(ts * self.leg_rate - round(ts * self.leg_rate)) < 1e-9 and round(ts * self.leg_rate) >= 1,
            "leg_rate",
            f"a rate with an integer number of leg steps per MPC step (Ts = {ts} s)",
        )
        sub = 1.0 / (self.leg_rate * self.sim.timestep)
        need(
            abs(sub - round(sub)) < 1e-6 and round(sub) >= 1,
            "leg_rate",
            f"a rate with an integer number of physics steps per leg step (timestep {self.sim.timestep} s)",
        )
        need(0.3 <= self.com_height <= 0.7, "com_height", "in [0.3, 0.7] m")
        need(0.0 <= self.step_height <= 0.3, "step_height", "in [0, 0.3] m")
        need(0.0 <= self.foothold_freeze <= 1.0, "foothold_freeze", "in [0, 1]")
        need(0.0 <= self.speed_ramp <= 10.0, "speed_ramp", "in [0, 10] s")
        need(0.0 <= self.plane_tau <= 5.0, "plane_tau", "in [0, 5] s")
        need(0.0 <= self.foothold_vel_tau <= 1.0, "foothold_vel_tau", "in [0, 1] s")
        need(0.0 <= self.steer_lateral <= 10.0, "steer_lateral", "in [0, 10] 1/s")
        need(0.0 <= self.steer_yaw <= 10.0, "steer_yaw", "in [0, 10] 1/s")
        need(isinstance(self.trunk_controller, bool), "trunk_controller", "True or False")
        need(isinstance(self.trunk, tc.TrunkParams), "trunk", "a jaxsmpc.control.trunk.TrunkParams")
        for f in ("noise_omega", "noise_vel", "noise_theta", "noise_pos"):
            need(0.0 <= getattr(self, f) <= 1.0, f, "in [0, 1]")
        need(0.0 < self.fall_height < 0.6, "fall_height", "in (0, 0.6) m")
        need(0.0 < self.fall_angle <= math.pi / 2, "fall_angle", "in (0, π/2] rad")
        need(
            isinstance(self.progress_every, int)
            and not isinstance(self.progress_every, bool)
            and self.progress_every >= 0,
            "progress_every",
            "an integer >= 0 (ticks; 0: no progress lines)",
        )

    @property
    def ticks(self) -> int:
        """Number of MPC ticks of a trial."""
        return int(math.ceil(self.duration / self.mpc.ts - 1e-9))

    @property
    def leg_steps(self) -> int:
        """Leg-control steps per MPC tick."""
        return int(round(self.mpc.ts * self.leg_rate))

    @property
    def physics_substeps(self) -> int:
        """Physics steps per leg-control step."""
        return int(round(1.0 / (self.leg_rate * self.sim.timestep)))


# Eq 86's state weights, Q = diag(200, 200, 50, 1, 1, 50, 1, 1, 1, 1, 1, 50), x = [Θ, r, ω, ṙ]: MPCParams'.
Q_EQ86 = mpc.settings.Q_EQ86


# MJX's culling on the built-in pallet course (boxes 1.6 m apart: a leg is near one box at a time):
# the 4 nearest geom pairs per collision function, the 16 deepest contacts (of 48 without).
CULLING_PALLETS = dict(max_geom_pairs=4, max_contact_points=16)


def _thesis(cfg: LoopConfig) -> dict:
    """The thesis's controller (§3.4, Table 1, eq 86): eq 86's Q, μ = 0.7 and Table 1's force bounds
    in the MPC, the legs' wrench added to the MPC wrench (eq 55-56), the CoM reference built at the
    stance changes and held between them, fitted anew at every tick (eq 29-33), and physical shins.
    Trials take the trunk controller (eq 59) with the trial setting ``stance_mapping = "wbc"``.
    Footholds by eq 26 alone, without the default's velocity feedback (``raibert_gain`` 0). The
    plant's friction is Coulomb's cone (elliptic), the cone that eq 48's pyramid approximates
    (why: docs/design.md#thesis-preset-elliptic-friction-cone). On the built-in pallet course MJX
    culls the contacts that cannot occur (`CULLING_PALLETS`; docs/design.md#contact-culling-on-the-pallet-course)."""
    culling = CULLING_PALLETS if cfg.course == "pallets" else {}
    return dict(
        mpc=dataclasses.replace(cfg.mpc, Q=Q_EQ86, mu=0.7, f_min=10.0, f_max=1000.0),
        footholds=dataclasses.replace(cfg.footholds, raibert_gain=0.0),
        sim=dataclasses.replace(cfg.sim, shin_collisions=True, cone="elliptic", **culling),
        leg_inertia=True,
        reference_hold=True,
        lateral_anchor=False,
        plane_tau=0.0,
    )


def _tuned(cfg: LoopConfig) -> dict:
    """The project's earlier configuration (its results up to the thesis configuration): `Q_WALK`,
    μ = `MU_WALK`, no leg-inertia compensation, the reference sampled at every MPC step with its y
    anchored and its plane filtered (0.2 s), shins that do not collide (a shin touch is a fall),
    swings with fixed delays and apex and a constant late-touchdown speed, footholds without the
    frontal check and from each tick's own velocity (`legs.swing_plan`, ``swing_joint_check``,
    ``touchdown_gain``, ``front_radius``, ``foothold_vel_tau``). Trials used ``stance_mapping = "jt"``."""
    return dict(
        mpc=dataclasses.replace(cfg.mpc, Q=Q_WALK, mu=MU_WALK),
        legs=dataclasses.replace(cfg.legs, swing_max_delay=0.0, touchdown_gain=0.0, swing_joint_check=False),
        footholds=dataclasses.replace(cfg.footholds, front_radius=cfg.footholds.edge_radius),
        sim=dataclasses.replace(cfg.sim, shin_collisions=False),
        leg_inertia=False,
        reference_hold=False,
        lateral_anchor=True,
        plane_tau=0.2,
        foothold_vel_tau=0.0,
    )


# Named loop configurations (a study's ``[loop] config = "..."``; its other [loop] keys override the
# configuration's). "Preset" names the six controllers only (`jaxsmpc.presets.PRESETS`).
LOOP_CONFIGS = {"thesis": _thesis, "tuned": _tuned}


def named_loop(name: str, **kw) -> LoopConfig:
    """The `LoopConfig` of a named loop configuration (`LOOP_CONFIGS`), with ``kw`` (course, duration, ...) set first."""
    if name not in LOOP_CONFIGS:
        raise ValueError(f"loop configuration {name!r}: unknown; allowed: {', '.join(LOOP_CONFIGS)}")
    base = LoopConfig(**kw)
    return dataclasses.replace(base, **LOOP_CONFIGS[name](base))
