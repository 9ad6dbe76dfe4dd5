"""Closed loop on the CPU (issue 5, point 7): a trot on flat ground, footholds tracked, the pallet
course without NaN. The most expensive tests of the suite: each module fixture compiles once."""

import jax
import numpy as np
import pytest

from jaxsmpc import control as cl
from jaxsmpc.evaluator import run_trials, trial_inputs
from jaxsmpc.control.logs import Outcome

SPEED = 0.15


def _columns(course, phases, presets=None):
    b = len(phases)
    return {
        "preset": np.array(presets or ["MPC"] * b),
        "start_phase": np.asarray(phases, float),
        "seed": np.arange(b),
        "speed": np.full(b, SPEED),
        "course": np.array([course] * b),
    }


# One compiled program serves every closed-loop test: a 10 s batch on the pallet scene with four
# MPC trials (start phases 0, 0.25, 0.5, 0.75) on the flat ground 2.5 m beside the pallets (the
# scene's ground plane is infinite and the pallets end at |y| < 0.75 m) and two trials (MPC and
# SMPC) on the pallet course itself.
FLAT = slice(0, 4)
PALLETS = slice(4, 6)
FLAT_Y = 2.5


@pytest.fixture(scope="module")
def loop_run():
    cfg = cl.LoopConfig(course="pallets", duration=10.0)
    cols = _columns("pallets", [0.0, 0.25, 0.5, 0.75, 0.0, 0.5], ["MPC"] * 5 + ["SMPC"])
    xy = np.zeros((6, 2))
    xy[FLAT, 1] = FLAT_Y
    log, diag = run_trials(cfg, cols, diagnostics=True, start_xy=xy)
    jax.block_until_ready(log)
    return cfg, log, diag


def _part(tree, sl):
    return jax.tree.map(lambda a: a[sl] if np.ndim(a) and np.shape(a)[0] == 6 else a, tree)


@pytest.fixture(scope="module")
def flat_run(loop_run):
    cfg, log, diag = loop_run
    return cfg, _part(log, FLAT), _part(diag, FLAT)


@pytest.fixture(scope="module")
def pallet_run(loop_run):
    cfg, log, _ = loop_run
    return cfg, _part(log, PALLETS)


@pytest.mark.slow  # the 10 s batch: the slow lane (README)
def test_flat_trials_start_on_flat_ground(flat_run):
    _, log, diag = flat_run
    feet = np.asarray(diag.feet)[np.asarray(log.valid)]  # (n, 4, 3)
    contact = np.asarray(diag.foot_contact)[np.asarray(log.valid)]
    np.testing.assert_allclose(np.asarray(log.pos)[:, 0, 1], FLAT_Y, atol=0.05)
    assert np.all(np.abs(feet[..., 1] - FLAT_Y) < 0.6)  # far from the pallets (|y| < 0.75 m)
    assert contact.sum() > 1000
    # feet touch down on the ground plane only: a foot on a pallet top (>= 0.08 m high) has its
    # sphere centre at >= 0.10 m, one on the ground at its radius, 0.022 m. The contact flag comes
    # from the last physics step's collision pass and the position from the state after it, so a
    # foot lifting off reads up to about 5 mm higher (0.027 m seen with qp warm_rho on).
    assert np.all(feet[..., 2][contact] < 0.05)


@pytest.mark.slow  # the 10 s batch: the slow lane (README)
def test_flat_trot_no_fall_and_speed(flat_run):
    cfg, log, _ = flat_run
    assert log.valid.shape == (4, cfg.ticks)
    out, t = np.asarray(log.outcome), np.asarray(log.outcome_time)
    assert np.all(out == int(Outcome.TIMEOUT)), f"outcomes {out} at {t} s"
    assert bool(np.all(np.asarray(log.valid))), "a trial ended early (fall or non-finite)"
    speed = np.asarray(log.distance) / cfg.duration
    assert np.all(np.abs(speed - SPEED) <= 0.2 * SPEED), f"mean forward speeds {speed}"
    # trunk kept up and level, lateral drift bounded
    pos = np.asarray(log.pos)
    assert np.all(pos[..., 2] > 0.45) and np.all(np.abs(np.asarray(log.theta)[..., :2]) < 0.15)
    assert np.all(np.abs(pos[..., 1] - pos[:, :1, 1]) < 0.25)
    assert np.all(np.isfinite(np.asarray(log.cost)))


@pytest.mark.slow  # the 10 s batch: the slow lane (README)
def test_flat_roll_rate_predicted(flat_run):
    # the MPC's one-tick prediction of ω matches the simulator: with moment arms about the wrong
    # CoM (the anchored reference) the ω_x error rms was 0.4-1.1 rad/s and the trot fell sideways
    _, log, _ = flat_run
    v = np.asarray(log.valid)[:, 1:]
    err = (np.asarray(log.omega_pred) - np.asarray(log.omega))[:, 1:][v]
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert np.all(rms < 0.15), f"ω prediction error rms {rms} rad/s"


def _touchdown_errors(log, diag, before_end: float = 1.0):
    """Horizontal touchdown errors |foot - foothold| of every swing that ended at least
    ``before_end`` seconds before its trial's outcome (a falling robot's last steps are excluded)."""
    stance = np.asarray(diag.stance)
    feet, target = np.asarray(diag.feet), np.asarray(diag.target)
    touchdown = ~stance[:, :-1] & stance[:, 1:]  # first tick of a stance
    b, k, leg = np.nonzero(touchdown)
    t_end = np.asarray(log.outcome_time)[b]
    keep = (k + 1) * 0.04 <= t_end - before_end
    b, k, leg = b[keep], k[keep], leg[keep]
    return np.linalg.norm(feet[b, k + 1, leg, :2] - target[b, k, leg, :2], axis=-1)


@pytest.mark.slow  # the 10 s batch: the slow lane (README)
def test_flat_swing_feet_land_on_footholds_for_ten_seconds(flat_run):
    _, log, diag = flat_run
    err = _touchdown_errors(log, diag, before_end=0.0)
    assert len(err) >= 4 * 4 * 12  # ≥ 12 steps per leg per trial (10 s at 1.4 Hz)
    assert err.max() < 0.03, f"touchdown error max {err.max():.3f} m, mean {err.mean():.3f} m"


@pytest.mark.slow  # the 10 s batch: the slow lane (README)
def test_flat_swing_feet_land_on_footholds_while_walking(flat_run):
    # touchdowns up to 1 s before a trial ended: 90 % within 3 cm, median within 1 cm (the last
    # steps before a fall, when the trunk already slides sideways, miss by more)
    _, log, diag = flat_run
    err = _touchdown_errors(log, diag, before_end=1.0)
    assert len(err) >= 4 * 4 * 2, f"only {len(err)} touchdowns"
    msg = f"touchdown error max {err.max():.3f} m, p90 {np.percentile(err, 90):.3f} m, median {np.median(err):.4f} m"
    assert np.percentile(err, 90) < 0.03 and np.median(err) < 0.01, msg


@pytest.mark.slow  # the 10 s batch: the slow lane (README)
def test_flat_log_contract(flat_run):
    cfg, log, _ = flat_run
    b, t = log.valid.shape
    assert log.omega.shape == (b, t, 3) and log.omega_pred.shape == (b, t, 3)
    assert np.all(np.isnan(np.asarray(log.omega_pred)[:, 0]))
    v = np.asarray(log.valid)
    assert np.all(v[:, 0]) and np.all(np.diff(v.astype(int), axis=1) <= 0)  # valid, then frozen
    assert np.all(np.isfinite(np.asarray(log.omega_pred)[:, 1:][v[:, 1:]]))
    # references of tick k are those set at tick k-1 (none at k = 0): the speed command's ramp one
    # tick late, and the yaw measured at k-1 (eq 29 with zero yaw rate)
    assert np.all(np.isnan(np.asarray(log.vel_ref)[:, 0])) and np.all(np.isnan(np.asarray(log.theta_ref)[:, 0]))
    ramp = np.minimum(np.arange(t - 1) * cfg.mpc.ts / cfg.speed_ramp, 1.0)
    vv = v[:, 1:]
    np.testing.assert_allclose(
        np.asarray(log.vel_ref)[:, 1:, 0][vv], np.broadcast_to(SPEED * ramp, (b, t - 1))[vv], atol=1e-12
    )
    np.testing.assert_allclose(
        np.asarray(log.theta_ref)[:, 1:, 2][vv], np.asarray(log.theta)[:, :-1, 2][vv], atol=1e-12
    )
    np.testing.assert_allclose(np.asarray(log.omega_hi), [[0.5, 0.4]] * b)
    assert np.asarray(log.qp_status).dtype.kind == "i"


# A foot force above this in a 4 ms leg step is a contact-force spike: in a trot a stance foot
# carries about 400-500 N (the largest of this batch is 516 N with the default contact impedance).
SPIKE_N = 750.0


def _stance_slides(diag):
    """Largest horizontal travel [m] of each foot within each scheduled stance of 3+ ticks, from
    the tick after touchdown (so a foot's landing tick is not counted), over all trials; and
    whether any foot's contact force passed SPIKE_N during that stance (250 Hz trace)."""
    feet, stance = np.asarray(diag.feet), np.asarray(diag.stance)
    fz = np.asarray(diag.leg_force)[..., 2].max(axis=(2, 3))  # (B, T) largest foot force per tick
    slides, spikes = [], []
    for b in range(stance.shape[0]):
        for leg in range(4):
            on = np.concatenate([[0], stance[b, :, leg].astype(int), [0]])
            starts, ends = np.nonzero(np.diff(on) == 1)[0], np.nonzero(np.diff(on) == -1)[0]
            for t0, t1 in zip(starts, ends):
                if t1 - t0 >= 3:
                    xy = feet[b, t0 + 1 : t1, leg, :2]
                    slides.append(np.linalg.norm(xy - xy[0], axis=1).max())
                    spikes.append(fz[b, t0:t1].max() > SPIKE_N)
    return np.array(slides), np.array(spikes)


@pytest.mark.slow  # the 10 s batch: the slow lane (README)
def test_stance_feet_hold_on_flat_ground_and_pallets(loop_run):
    """Stance torques go only to feet touching the terrain (LegControlParams.touchdown_speed):
    a foot that lands late is not thrown sideways, so no stance foot slides more than 3 cm, on
    flat ground or on the pallet course. (Before, 5.6 % of stances on the course slid more than
    5 cm, up to 45 cm.)

    And the feet do not chatter: no foot force passes SPIKE_N in any 4 ms leg step. With the
    contact impedance rising over 1 mm of penetration (solimp width 0.001, the default until
    f678c03) the feet chattered in four-leg supports, 0 to 3 kN from one leg step to the next;
    this batch then had 12 of 348 stances over 750 N and one that slid 3.7 cm. With the 10 mm
    width (`sim.SimConfig`): largest foot force 516 N, largest slide 7.4 mm."""
    _, log, diag = loop_run
    slides, spikes = _stance_slides(diag)
    assert len(slides) > 6 * 4 * 10  # about 14 stances per leg in 10 s
    assert slides.max() < 0.03, np.sort(slides)[-5:]
    assert np.median(slides) < 0.005
    assert not spikes.any(), f"{spikes.sum()} of {spikes.size} stances with a foot force over {SPIKE_N:g} N"


@pytest.mark.slow  # the 10 s batch: the slow lane (README)
def test_pallet_course_runs_without_nan(pallet_run):
    cfg, log = pallet_run
    assert not np.any(np.asarray(log.outcome) == int(Outcome.NON_FINITE))
    v = np.asarray(log.valid)
    for name in ("omega", "theta", "pos", "vel", "ldot"):
        a = np.asarray(getattr(log, name))
        assert np.all(np.isfinite(a[v])), name
    assert np.all(np.asarray(log.distance) > 0.1)


@pytest.mark.slow  # the 10 s batch: the slow lane (README)
def test_measured_ldot_follows_the_commanded(pallet_run):
    """The L̇ of the plant's ground forces (TickLog.ldot_meas) is logged on every tick and follows
    the L̇ the MPC asked for (eq 72) in roll and pitch: the legs deliver the commanded moment,
    but not exactly (swing legs, the trunk controller, contact timing)."""
    _, log = pallet_run
    v = np.asarray(log.valid)
    cmd, meas = np.asarray(log.ldot)[v], np.asarray(log.ldot_meas)[v]
    assert np.all(np.isfinite(meas))
    for i in (0, 1):
        r = np.corrcoef(cmd[:, i], meas[:, i])[0, 1]
        ratio = np.sqrt(np.mean(meas[:, i] ** 2) / np.mean(cmd[:, i] ** 2))
        print(f"axis {i}: corr {r:.3f}, RMS measured / commanded {ratio:.3f}")
        assert r > 0.8 and 0.7 < ratio < 1.4, (i, r, ratio)  # here 0.93-0.95 and 0.99-1.16


def test_bad_settings_rejected():
    cfg = cl.LoopConfig(course="flat", duration=1.0)
    with pytest.raises(ValueError, match="start_phase"):
        trial_inputs(cfg, _columns("flat", [1.5]))
    with pytest.raises(ValueError, match="course"):
        trial_inputs(cfg, _columns("pallets", [0.0]))
    with pytest.raises(ValueError, match="preset"):
        trial_inputs(cfg, _columns("flat", [0.0], ["PID"]))
    with pytest.raises(ValueError, match="duration"):
        cl.LoopConfig(duration=-1.0)
    with pytest.raises(ValueError, match="leg_rate"):
        cl.LoopConfig(leg_rate=333.0)
    with pytest.raises(ValueError, match="plane_tau"):
        cl.LoopConfig(plane_tau=-0.1)


# The trunk controller (eq 59) as the stance mapping: one 2 s flat-ground batch with the same
# trial twice, once with each mapping (a separate compile: the program with the trunk QP in it).
@pytest.fixture(scope="module")
def mapping_run():
    cfg = cl.LoopConfig(course="flat", duration=2.0)
    cols = _columns("flat", [0.25, 0.25])
    cols["seed"] = np.zeros(2, int)
    cols["stance_mapping"] = np.array(["jt", "wbc"])
    log = run_trials(cfg, cols)
    jax.block_until_ready(log)
    return cfg, log


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_trunk_controller_stance_mapping_walks(mapping_run):
    cfg, log = mapping_run
    out = np.asarray(log.outcome)
    assert np.all(out == int(Outcome.TIMEOUT)), out  # neither trial falls in 2 s
    fails = np.asarray(log.tc_fallback)
    valid = np.asarray(log.valid)
    assert fails[0][valid[0]].sum() == 0  # the Jacobian-transpose trial never runs the trunk QP
    steps = valid[1].sum() * cfg.leg_steps
    assert fails[1][valid[1]].sum() <= 0.05 * steps  # the trunk QP solves in >= 95 % of its steps
    # the same trial under the two mappings: the stance torques differ, so the trajectories do,
    # and both walk forward at the commanded speed within 25 %
    omega = np.asarray(log.omega)
    assert np.max(np.abs(omega[0] - omega[1])) > 1e-3
    vx = np.asarray(log.vel)[..., 0]
    for b in range(2):
        mean_vx = vx[b][valid[b]][25:].mean()  # after the first second
        assert abs(mean_vx - SPEED) <= 0.25 * SPEED, (b, mean_vx)


def test_stance_mapping_validated():
    cfg = cl.LoopConfig(course="flat", duration=1.0)
    cols = _columns("flat", [0.0])
    cols["stance_mapping"] = np.array(["pid"])
    with pytest.raises(ValueError, match="stance_mapping"):
        trial_inputs(cfg, cols)
    cols["stance_mapping"] = np.array(["wbc"])
    assert trial_inputs(cfg, cols)[0].trunk_controller  # a 'wbc' trial compiles the trunk controller in
    config, trial, keys = trial_inputs(cfg, cols)
    with pytest.raises(ValueError, match="trunk_controller"):
        cl.run_batch(cfg, trial, keys)  # without it, the batch runner refuses
