"""The `jaxsmpc` command's process-wide settings."""

import os

from jaxsmpc.cli import CPU_XLA_FLAG, cpu_single_threaded_products


def test_cpu_products_single_threaded_unless_the_user_chose():
    env = {}
    cpu_single_threaded_products(env)
    assert env["XLA_FLAGS"] == CPU_XLA_FLAG
    env = {"XLA_FLAGS": "--xla_dump_to=/tmp/x"}
    cpu_single_threaded_products(env)
    assert env["XLA_FLAGS"].split() == ["--xla_dump_to=/tmp/x", CPU_XLA_FLAG]
    cpu_single_threaded_products(env)  # idempotent
    assert env["XLA_FLAGS"].split().count(CPU_XLA_FLAG) == 1
    env = {"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=true"}
    cpu_single_threaded_products(env)
    assert env["XLA_FLAGS"] == "--xla_cpu_multi_thread_eigen=true"
    # the test session itself runs as the command does (tests/conftest.py)
    assert "xla_cpu_multi_thread_eigen" in os.environ["XLA_FLAGS"]
