"""`jaxsmpc bench closed-loop` and `bench trunk`: the variants and arguments they compare are validated before any compile."""

import pytest

from jaxsmpc import control as cl
from jaxsmpc.bench.closed_loop import parse_qp_spec


def test_loop_spec_is_the_loop_settings():
    assert parse_qp_spec("loop") == cl.LOOP_QP


def test_overrides_are_typed_by_the_field():
    s = parse_qp_spec("kkt_solver=inverse, scaling=1,rho=0.01,max_iter=300,adaptive_rho=false,eps_gap=1e-3")
    assert (s.kkt_solver, s.scaling, s.rho, s.max_iter, s.adaptive_rho, s.eps_gap) == (
        "inverse",
        1,
        0.01,
        300,
        False,
        1e-3,
    )
    assert isinstance(s.scaling, int) and isinstance(s.rho, float)
    # the fields not named keep the loop's values
    assert (s.eps_abs, s.eps_rel, s.check_every) == (cl.LOOP_QP.eps_abs, cl.LOOP_QP.eps_rel, cl.LOOP_QP.check_every)


def test_overrides_of_a_named_base():
    assert parse_qp_spec("fast") == cl.FAST_QP
    s = parse_qp_spec("fast,refactor_fraction=1")
    assert s.refactor_fraction == 1.0 and cl.FAST_QP.refactor_fraction == 0.125
    assert (s.kkt_solver, s.warm_rho, s.compact_levels) == (cl.FAST_QP.kkt_solver, True, cl.FAST_QP.compact_levels)
    assert parse_qp_spec("loop,max_iter=300").max_iter == 300
    assert parse_qp_spec("loop,max_iter=300").kkt_solver == cl.LOOP_QP.kkt_solver


@pytest.mark.parametrize(
    "spec, needle",
    [
        ("fast,max_iters=300", "max_iters"),  # unknown field after a named base
        ("max_iters=300", "max_iters"),  # unknown field
        ("max_iter", "max_iter"),  # no value
        ("max_iter=3.5", "max_iter"),  # not an int
        ("max_iter=0", "max_iter"),  # out of range (Settings' own check)
        ("kkt_solver=lu", "kkt_solver"),
        ("adaptive_rho=yes", "adaptive_rho"),
    ],
)
def test_bad_specs_name_the_field(spec, needle):
    with pytest.raises(SystemExit, match=needle):
        parse_qp_spec(spec)


def test_trunk_specs_override_the_params_and_their_qp():
    from jaxsmpc.bench.closed_loop import parse_trunk_spec
    from jaxsmpc.control import trunk

    base = trunk.TrunkParams()
    assert parse_trunk_spec("default", base) == base
    t = parse_trunk_spec("warm_start=true,qp.max_iter=200,qp.eps_abs=1e-4,r_force=0.1", base)
    assert (t.warm_start, t.qp.max_iter, t.qp.eps_abs, t.r_force) == (True, 200, 1e-4, 0.1)
    assert (t.mu, t.qp.check_every, t.qp.eps_rel) == (base.mu, base.qp.check_every, base.qp.eps_rel)
    for spec, needle in [
        ("warm=true", "warm"),
        ("qp.max_iters=3", "max_iters"),
        ("warm_start=yes", "warm_start"),
        ("mu=3", "mu"),
        ("q_wrench=1", "q_wrench"),
    ]:
        with pytest.raises(SystemExit, match=needle):
            parse_trunk_spec(spec, base)


def test_worlds_on_needs_the_loop_alone():
    """--worlds on times the whole loop only: with the split it stops before any compile."""
    import argparse

    from jaxsmpc.bench import closed_loop

    parser = argparse.ArgumentParser()
    closed_loop.add_arguments(parser)
    with pytest.raises(SystemExit, match="--no-split"):
        closed_loop.main(parser.parse_args(["--worlds", "off", "on"]))
    assert parser.parse_args(["--worlds", "off", "on", "--no-split"]).worlds == ["off", "on"]


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--loop-seconds", "-1"], "--loop-seconds"),
        (["--loop-seconds", "120"], "--loop-seconds"),
        (["--loop-batch", "0"], "--loop-batch"),
        (["--substeps", "0"], "--substeps"),
    ],
)
def test_bench_trunk_rejects_bad_arguments_before_any_compile(argv, needle):
    import argparse

    from jaxsmpc.bench import trunk as bench_trunk

    parser = argparse.ArgumentParser()
    bench_trunk.add_arguments(parser)
    with pytest.raises(SystemExit, match=needle):
        bench_trunk.main(parser.parse_args(argv))


@pytest.mark.parametrize(
    "flag, spec, needle",
    [
        ("--legs", "swing_joint_checks=false", "swing_joint_checks"),  # unknown field
        ("--legs", "swing_joint_check=yes", "swing_joint_check"),  # not a bool
        ("--legs", "swing_apex_drop=0.5", "swing_apex_drop"),  # out of range (LegControlParams' own check)
        ("--sim", "cones=elliptic", "cones"),  # unknown field
        ("--sim", "cone=conical", "cone"),  # not an allowed cone (SimConfig's own check)
        ("--sim", "iterations=0", "iterations"),  # out of range
    ],
)
def test_legs_and_sim_specs_are_checked_before_any_compile(flag, spec, needle):
    """--legs and --sim variants are LegControlParams and SimConfig overrides; a bad one stops the
    bench naming the field."""
    import argparse

    from jaxsmpc.bench import closed_loop

    parser = argparse.ArgumentParser()
    closed_loop.add_arguments(parser)
    args = parser.parse_args([flag, "default", spec, "--no-split"])
    assert getattr(args, flag[2:]) == ["default", spec]
    with pytest.raises(SystemExit, match=needle):
        closed_loop.main(args)
