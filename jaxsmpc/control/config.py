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

# State weights of the closed loop: eq 86's, except the horizontal position and velocity weights
# (1 in eq 86, 20 here). With eq 86's weights the MPC trades horizontal velocity for attitude and
# the trot drifts until it falls (measured on flat ground with the moment arms about the anchored
# reference, see ``LoopConfig.arms_on_anchor``; not re-measured since that fix).
Q_WALK = (200.0, 200.0, 50.0, 20.0, 20.0, 50.0, 1.0, 1.0, 1.0, 20.0, 20.0, 50.0)


# ADMM settings of the closed loop's MPC QP: `jaxsmpc.qp.Settings`' defaults at eps 1e-4 with a
# real-time budget of 1000 iterations per tick (`jaxsmpc.mpc.MPCParams` allows 4000), warm-started
# from the previous tick's shifted solution. A batch's solve waits for its slowest element, so the
# budget bounds every tick's time on a GPU. A tick that hits it records Status.MAX_ITER and applies
# the step of the latest converged plan that falls on that tick: an unconverged ADMM iterate can be
# far off (with a 200-iteration budget, such iterates applied as GRFs at ticks 3-5 threw 2 of 10
# pallet-course starts within 0.9 s). Measured alternatives (CPU, float64): scaling 1 and ρ = 0.01
# cut the iterations per tick from 86 to 31 on flat-ground trots, but the trot then leaves the
# flat-ground test's bounds (attitude > 0.15 rad, ω prediction rms > 0.15 rad/s). With eq 86's
# R = 1e-10 the cost is nearly flat along force distributions of equal wrench (first-step GRFs of
# 1e-4 solutions differ from Clarabel's by 39 N on average, 180 N at worst, on 16 trotting robots),
# so the GRFs applied depend on the solver's path; R = 1e-5 (on u − u_g, `MPCParams.R_about_weight`)
# fixes that (within 4 N after 20 iterations) but took authority from the attitude control: 0 of
# 10 MPC trials reached the pallet course's goal, falling earlier than with R = 1e-10.
# Speed (issue 7; one H100, float32, pallets, `jaxsmpc bench closed-loop --batch 4096 --duration
# 0.4 --no-split --qp ...`, side by side): these settings (Cholesky KKT) 243 robot-s/s, the inverse
# KKT 263, + a warm start of ρ (`warm_rho`: each tick starts from the previous tick's final ρ
# instead of 0.1; mean iterations 56 -> 27, the batch's slowest QP per tick 294 -> 148) 464, + the
# compacted tail (`compact_fraction` 0.25, `compact_levels` 2: the last running quarter, then
# sixteenth, of the batch iterate on alone) 778. The compacted tail is on here (one level: on the
# CPU a second one added compile time and no speed); it runs the same iteration. Warm ρ is not:
# it changes the ADMM's path, hence the GRFs' split over the feet (the cost is nearly flat there,
# above), and in the closed-loop tests' batch (float64) the stances that see a four-leg
# contact-force spike (> 1 kN) went from 8 to 20 of 348 with it (on the course, float32: 1.25
# ticks per 1,000 over 1.5 kN against 0.65-0.8 without it). Goals were not worse: 164 of 180
# `sweeps/thesis.toml` trials on the H100 against 158 without it; MPC and SMPC 10/10 each in 10
# CPU trials. The GPU studies in `sweeps/` (thesis.toml, sigma_p.toml) set `FAST_QP`.
# scaling 0 (no Ruiz equilibration): the MPC QP comes out of `mpc.build_qp` scaled well enough, and
# equilibrating it (the default 10 passes) made the slow elements slower. `jaxsmpc course --trials
# 30`'s 180 trials, float64, 2-core CPU: 161 goals against 157 with 10 passes (89a49fc), no tick at
# the 1000-iteration cap, the largest 130 iterations, the batch's slowest per tick 36.9 on average;
# 2,279 s against 3,094 s wall. Cold HyQ MPC QPs at 1e-4 (float64, 64, FAST_QP): mean 200 against 35
# iterations, largest 860 against 80. (Scaling 1 with ρ = 0.01, above, is a different setting.)
LOOP_QP = qp.Settings(eps_abs=1e-4, eps_rel=1e-4, max_iter=1000, compact_fraction=0.25, scaling=0)
# LOOP_QP with the inverse KKT, warm ρ and a two-level compacted tail: the fastest measured on a GPU.
# refactor_fraction 1/8: a check where at most an eighth of the batch changes ρ (with warm ρ, about
# 4 % of the running elements per check on the pallet course) factorises only those, not the whole
# batch; the iterates are the same (bit-identical on the CPU), only the factorisation work moves:
# 6-12 % less loop time on the 2-core CPU (float32, batch 96, 1 s; issue 7's notes).
# Without equilibration, as LOOP_QP: sweeps/thesis.toml's settings, float32, the 2-core CPU, 30 trials
# per preset, scaling 10 against 0: trials that hit the 1000-iteration cap 5 against 0, SMPC mean
# iterations 54.3 against 27.8, largest 1000 against 320; goals 152 against 154 of 180. Cold HyQ
# MPC QPs (float32, 128): mean 239 against 37 iterations, largest 1000 against 80.
FAST_QP = dataclasses.replace(LOOP_QP, kkt_solver="inverse", warm_rho=True, compact_levels=2,
                              refactor_fraction=0.125)


# Friction coefficient of the closed loop's MPC: 0.4, below eq 50's μ = 0.7 and the simulated
# feet's 1.0. Where a diagonal pair stands at different heights (stepping onto or off a pallet), the
# lower foot slid 10-18 cm within its stance under μ = 0.7 forces applied through Jᵀ (hind feet
# forward toward a pallet's front edge, front feet backward toward its rear edge) until the shin hit
# the edge: the most common fall on the pallet course. Pallet course, MPC, 10 start phases, 20 s
# (CPU): μ = 0.7 left 2 trials standing, μ = 0.4 left 5.
MU_WALK = 0.4


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Static settings of the closed loop (one compiled program per distinct config).

    course: 'pallets' or 'flat'; duration: time limit of a trial [s] (rounded up to whole ticks);
    leg_rate: leg-control rate [Hz] (250 in the thesis), such that Ts·leg_rate and
    1/(leg_rate·timestep) are integers; mpc: `jaxsmpc.mpc.MPCParams` (Ts, N, ...; default: eq 86
    with the `Q_WALK` state weights, the `LOOP_QP` solver settings and μ = `MU_WALK`); sim: `jaxsmpc.physics.sim.SimConfig`;
    gait, footholds, legs: parameters of those modules.
    com_height: CoM height above the plane fitted under the feet [m]; step_height: swing apex
    above the highest of lift-off, touchdown and the terrain in between [m]; lateral_anchor: hold
    the reference's world y at the start value (a straight course) instead of eq 31's r_y;
    leg_inertia: add the legs' wrench M_ua q̈_d to the MPC wrench (eq 55-56);
    foothold_freeze: swing progress after which a swing leg's foothold is no longer adapted.
    speed_ramp: time [s] over which the forward speed command rises from 0 to the trial's speed
    (0: a step at the start command). With a step, the first QP asks for the whole 0.15 m/s within
    one 40 ms step (≈ 75 N of forward force per foot) and, in some start phases, the start
    transient threw HyQ within 0.64 s on flat ground.
    trunk_controller: compile the trunk controller (eq 59, `jaxsmpc.control.trunk`), which maps the MPC
    wrench to stance torques in the trials whose ``stance_mapping`` column is 'wbc'; `run_batch`
    turns it on when a batch asks for it (off, the program is smaller and compiles faster).
    trunk: `jaxsmpc.control.trunk.TrunkParams`. With ``leg_inertia`` the trunk QP adds the legs' wrench
    M_ua q̈_d to W_d (eq 56), as the Jacobian-transpose path adds it to the GRFs.
    arms_on_anchor: False (default): the foot moment arms p_i[k] of eq 42/74 at steps k ≥ 1 are
    taken about eq 31's CoM reference (the measured CoM moved with the commanded velocity), also
    when ``lateral_anchor`` holds the reference's y; True takes them about the anchored reference.
    The arms must be about where the CoM will be: with the anchored arms, a trunk δy off the
    anchor had every arm but the first off by δy, the MPC mispredicted the roll rate (ω_x
    prediction error rms 0.4-1.1 rad/s against 0.04-0.05 with eq 31's arms, flat ground), the
    lateral error fed itself and the trot fell sideways after 2.7-5.3 s.
    start_hold: a leg whose start phase is mid-swing stays on the ground until its scheduled
    touchdown (`jaxsmpc.control.gait.start_hold`) instead of jumping to the middle of its swing (at start
    phase 0.75 that jump threw HyQ after 0.64 s).
    foothold_rigid_velocity: the footholds' velocity terms (eq 26, 28 and the velocity feedback)
    use the CoM velocity of the rigid trunk (trunk twist at the CoM) instead of the whole-body CoM
    velocity, which carries the swing legs' momentum (up to ~0.3 m/s in a swing; with it the first
    steps after the start overshoot their footholds, roll reaches 0.17 rad and touchdowns miss by
    up to 3.3 cm). The MPC's state keeps the whole-body CoM velocity.
    plane_tau: time constant [s] of a first-order low-pass filter, over the ticks, on the terrain
    plane of each horizon step (eq 32; `reference.filter_plane`; 0: each tick's own fit). A plane
    through four footholds of which one is still on the ground before a step-up and three on the
    top is tilted sideways, and a foothold that flips between the two surfaces flips the roll and
    pitch references with it. On the pallet course (MPC, hind feet before pallet 2) the MPC's
    stance forces then alternated by about ±100 N from one tick to the next, the trunk's roll rate
    reached 0.6 rad/s, the measured velocity jumped (0.145 -> 0.023 -> 0.205 m/s in three ticks),
    the footholds' velocity feedback moved the nominal footholds by up to 0.18 m, and the
    footholds flipped again: a loop at the MPC's rate. Measured with 0.2 s, the default (MPC, 10
    trials, 45 s, CPU, float32, with ``FootholdParams.keep_previous``): 10/10 goals against 9/10;
    surface flips of swing footholds 190 -> 62, ticks with |ω_xy| > 0.4 rad/s 978 -> 513,
    tick-to-tick sign flips of the summed stance fx 1334 -> 736; all six presets, 55 of 60 goals.
    Contact-force spikes in four-leg supports (> 1.5 kN within one 4 ms leg step) remain, about
    once per 1,000 ticks with or without it (MPC, 10 trials: 9 ticks at plane_tau 0, 6 at 0.2).
    Noise on the state the controller sees (std per component; 0 = ground truth): noise_omega
    [rad/s], noise_vel [m/s], noise_theta [rad], noise_pos [m].
    Fall: trunk height above the terrain below ``fall_height`` [m], |roll| or |pitch| above
    ``fall_angle`` [rad], or a trunk/shin contact.
    """

    course: str = "pallets"
    duration: float = 45.0
    leg_rate: float = 250.0
    mpc: mpc.MPCParams = dataclasses.field(
        default_factory=lambda: mpc.MPCParams(Q=Q_WALK, qp_settings=LOOP_QP, mu=MU_WALK))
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
    plane_tau: float = 0.2
    noise_omega: float = 0.0
    noise_vel: float = 0.0
    noise_theta: float = 0.0
    noise_pos: float = 0.0
    fall_height: float = 0.30
    fall_angle: float = 0.7

    def __post_init__(self):
        need = field_checker(self)

        need(self.course in sim.SCENES, "course", f"one of {', '.join(sim.SCENES)}")
        need(0.0 < self.duration <= 600.0, "duration", "in (0, 600] s")
        ts = self.mpc.ts
        need(abs(ts * self.leg_rate - round(ts * self.leg_rate)) < 1e-9 and round(ts * self.leg_rate) >= 1,
             "leg_rate", f"a rate with an integer number of leg steps per MPC step (Ts = {ts} s)")
        sub = 1.0 / (self.leg_rate * self.sim.timestep)
        need(abs(sub - round(sub)) < 1e-6 and round(sub) >= 1, "leg_rate",
             f"a rate with an integer number of physics steps per leg step (timestep {self.sim.timestep} s)")
        need(0.3 <= self.com_height <= 0.7, "com_height", "in [0.3, 0.7] m")
        need(0.0 <= self.step_height <= 0.3, "step_height", "in [0, 0.3] m")
        need(0.0 <= self.foothold_freeze <= 1.0, "foothold_freeze", "in [0, 1]")
        need(0.0 <= self.speed_ramp <= 10.0, "speed_ramp", "in [0, 10] s")
        need(0.0 <= self.plane_tau <= 5.0, "plane_tau", "in [0, 5] s")
        need(isinstance(self.trunk_controller, bool), "trunk_controller", "True or False")
        need(isinstance(self.trunk, tc.TrunkParams), "trunk", "a jaxsmpc.control.trunk.TrunkParams")
        for f in ("noise_omega", "noise_vel", "noise_theta", "noise_pos"):
            need(0.0 <= getattr(self, f) <= 1.0, f, "in [0, 1]")
        need(0.0 < self.fall_height < 0.6, "fall_height", "in (0, 0.6) m")
        need(0.0 < self.fall_angle <= math.pi / 2, "fall_angle", "in (0, π/2] rad")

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

