"""The plant's uncertainty (`jaxsmpc.control.uncertainty`): the estimator error has the set std and
correlation time, the MPC's GRFs reach the legs after the set latency, pushes act on the trunk,
and a batch with every setting at zero runs the deterministic plant's own program."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmpc import control as cl
from jaxsmpc.control import uncertainty as unc
from jaxsmpc.evaluator import run_trials, trial_inputs
from jaxsmpc.evaluator.schema import StudyError, validate_setting

TS = 0.04


def test_the_estimator_error_has_the_set_std_and_correlation_time():
    sd, tau, n = 0.1, 0.2, 20000
    normal = jax.random.normal(jax.random.PRNGKey(0), (n, 4, 3))

    def body(e, xs):
        z, first = xs
        e = unc.estimator_error(e, jnp.full(4, sd), z, TS, jnp.asarray(tau), first)
        return e, e

    first = jnp.arange(n) == 0
    _, e = jax.lax.scan(body, jnp.zeros((4, 3)), (normal, first))
    x = np.asarray(e).reshape(n, -1)
    assert abs(x.std() / sd - 1.0) < 0.05  # stationary std, also from the first draw on
    assert abs(np.asarray(e[0]).std() / sd - 1.0) < 0.6  # (12 draws) not started at 0
    lag1 = np.mean([np.corrcoef(x[1:, i], x[:-1, i])[0, 1] for i in range(12)])
    assert abs(lag1 - np.exp(-TS / tau)) < 0.02  # a = exp(-Ts/τ) = 0.819
    # τ = 0: a fresh draw per tick, exactly sd · ξ (the white noise of the plain noise_* settings)
    white = unc.estimator_error(jnp.ones((4, 3)), jnp.full(4, sd), normal[1], TS, jnp.asarray(0.0), False)
    np.testing.assert_array_equal(np.asarray(white), np.asarray(sd * normal[1]))


def test_latency_steps_and_pushes():
    lat = jnp.array([0.0, 0.004, 0.0068, 0.0101])
    assert np.asarray(unc.latency_steps(lat, 250.0, False)).tolist() == [0, 1, 2, 3]
    assert np.asarray(unc.latency_steps(lat, 250.0, True)).tolist() == [0, 0, 0, 0]  # the first tick
    plant = unc.Plant(*(jnp.asarray(x) for x in (0.0, 0.0, 120.0, 0.1, 1e3)), noise=jnp.zeros(4))
    push = unc.next_push(jax.random.PRNGKey(1), unc.no_push(jnp.float32), plant, jnp.asarray(1.0), TS)
    assert 1.0 <= float(push.start) < 1.0 + TS and float(push.end) == pytest.approx(float(push.start) + 0.1)
    f = np.asarray(push.force)
    assert f[2] == 0.0 and np.linalg.norm(f) == pytest.approx(120.0, rel=1e-5)  # horizontal, 120 N
    assert np.allclose(unc.push_force_at(push, push.start + 0.05), f) and not np.any(unc.push_force_at(push, push.end))
    # one push at a time, none at rate 0
    again = unc.next_push(jax.random.PRNGKey(2), push, plant, push.start + 0.01, TS)
    assert float(again.start) == float(push.start)
    calm = unc.next_push(
        jax.random.PRNGKey(1),
        unc.no_push(jnp.float32),
        plant._replace(push_rate=jnp.asarray(0.0)),
        jnp.asarray(1.0),
        TS,
    )
    assert not np.any(np.asarray(calm.force))


def test_plant_settings_are_validated_and_zero_is_the_deterministic_plant():
    with pytest.raises(StudyError, match="latency.*0.04"):
        validate_setting("latency", 0.05)
    with pytest.raises(StudyError, match="noise_tau"):
        validate_setting("noise_tau", -1.0)
    cfg = cl.LoopConfig(course="flat", duration=1.0)
    cols = {
        "preset": np.array(["MPC", "SMPC"]),
        "course": np.array(["flat"] * 2),
        "latency": np.zeros(2),
        "push_rate": np.zeros(2),
    }
    assert trial_inputs(cfg, cols)[1].plant is None  # all at zero: the program without the module
    cols["latency"] = np.array([0.0, 0.0068])
    plant = trial_inputs(cfg, cols)[1].plant
    assert plant is not None and np.asarray(plant.latency).tolist() == pytest.approx([0.0, 0.0068])
    # the sweep hands the numeric columns over as device arrays where it spreads a batch over devices
    cols.update(noise_theta=np.array([0.0, 0.01]), push_rate=np.array([1.6, 0.0]))
    on_device = {k: jnp.asarray(v) if v.dtype.kind in "biuf" else v for k, v in cols.items()}
    a, b = trial_inputs(cfg, cols)[1].plant, trial_inputs(cfg, on_device)[1].plant
    assert np.asarray(b.noise).tolist() == np.asarray(a.noise).tolist()
    assert np.asarray(b.push_rate).tolist() == [1.6, 0.0]


# One 2 s flat-ground batch with diagnostics: (0) latency 6.8 ms and a correlated ω error,
# (1) pushes, (2) the same trial as (1) without them.
@pytest.fixture(scope="module")
def plant_run():
    cfg = cl.LoopConfig(course="flat", duration=2.0)
    cols = {
        "preset": np.array(["MPC"] * 3),
        "course": np.array(["flat"] * 3),
        "seed": np.array([0, 1, 1]),
        "start_phase": np.array([0.0, 0.5, 0.5]),
        "latency": np.array([0.0068, 0.0, 0.0]),
        "noise_omega": np.array([0.05, 0.0, 0.0]),
        "noise_tau": np.array([0.2, 0.0, 0.0]),
        "push_force": np.array([0.0, 150.0, 0.0]),
        "push_rate": np.array([0.0, 5.0, 0.0]),
    }
    log, diag = run_trials(cfg, cols, diagnostics=True)
    return cfg, jax.tree.map(np.asarray, log), jax.tree.map(np.asarray, diag)


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_the_applied_grfs_lag_by_the_set_latency(plant_run):
    cfg, log, diag = plant_run
    valid = log.valid[0].astype(bool)
    k = np.nonzero(valid)[0][1:]  # every tick after the first
    steps = int(np.ceil(0.0068 * cfg.leg_rate))  # 2 leg steps at 250 Hz: the GRFs arrive at 8 ms
    np.testing.assert_array_equal(diag.leg_grf[0, k, :steps], np.repeat(diag.grf[0, k - 1, None], steps, axis=1))
    np.testing.assert_array_equal(
        diag.leg_grf[0, k, steps:], np.repeat(diag.grf[0, k, None], cfg.leg_steps - steps, axis=1)
    )
    assert np.any(diag.grf[0, k] != diag.grf[0, k - 1])  # so the lag is visible
    # without a latency every leg step applies the tick's own GRFs
    np.testing.assert_array_equal(diag.leg_grf[2], np.repeat(diag.grf[2][:, None], cfg.leg_steps, axis=1))


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_the_measured_state_carries_the_set_error(plant_run):
    _, log, _ = plant_run
    valid = log.valid[0].astype(bool)
    e = (log.omega_meas[0] - log.omega[0])[valid]
    assert 0.5 < e.std() / 0.05 < 1.5  # 50 ticks of a process with 5-tick correlation time
    lag1 = np.mean([np.corrcoef(e[1:, i], e[:-1, i])[0, 1] for i in range(3)])
    assert lag1 > 0.5  # exp(-0.04/0.2) = 0.82; a white error has ≈ 0
    np.testing.assert_array_equal(log.omega_meas[1:], log.omega[1:])  # no noise set: ω itself


@pytest.mark.slow  # the slow lane: pytest -m slow (README)
def test_pushes_move_the_trunk(plant_run):
    _, log, _ = plant_run
    both = log.valid[1].astype(bool) & log.valid[2].astype(bool)
    dv = np.abs(log.vel[1, both, :2] - log.vel[2, both, :2]).max()
    assert dv > 0.05, dv  # ~8 pushes of 150 N for 0.1 s: 0.17 m/s each on 87 kg
    assert np.all(log.outcome != 2)  # and nobody falls
