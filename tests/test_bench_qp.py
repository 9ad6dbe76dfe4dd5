"""`jaxsmpc bench qp --parts profile`: the traffic model and the parts table."""

import argparse

import pytest

from jaxsmpc.bench import qp as bq


def test_iteration_bytes_count_the_matrices_an_iteration_reads():
    # HyQ MPC QP: n = 168, 56 groups of 5 rows on 3 variables, 48 dense rows; float32
    a = 56 * 5 * 3 + 48 * 168
    # either form: 2 A + K⁻¹ (or the factor's triangle, twice) per step
    assert bq.iteration_bytes(168, 56, 5, 3, 48, 4) == 4 * (2 * a + 168**2)
    assert bq.iteration_bytes(168, 56, 5, 3, 48, 8, kkt_solver="cholesky") == 8 * (2 * a + 168 * 169)
    # a check: residuals (P, A, Aᵀ), the dual certificate's cone (A) and the residual form's
    # restart (Aᵀ); with the certificates' products (Aᵀδy, Pδx) where their cheaper conditions hold
    assert bq.check_bytes(168, 56, 5, 3, 48, 4) == 4 * (168**2 + 4 * a)
    assert bq.check_bytes(168, 56, 5, 3, 48, 4, residual=False) == 4 * (168**2 + 3 * a)
    assert bq.check_bytes(168, 56, 5, 3, 48, 4, certificates=True) == 4 * (2 * 168**2 + 5 * a)


def test_peak_bandwidth_by_device_kind():
    assert bq.peak_bandwidth("NVIDIA H100 80GB HBM3") == pytest.approx(3.35e12)
    assert bq.peak_bandwidth("NVIDIA H100 PCIe") == pytest.approx(2.0e12)
    assert bq.peak_bandwidth("NVIDIA H200") == pytest.approx(4.8e12)
    assert bq.peak_bandwidth("cpu") is None


def test_profile_rows_hold_every_part_and_the_bandwidth_they_imply():
    args = argparse.Namespace(batches=[2], problem="synthetic", seed=0, repeat=1)
    out = bq.run_profile(args, dict(device="cpu", backend="cpu"))
    (row,) = out["rows"]
    assert out["peak_bandwidth"] is None and row["bandwidth_fraction"] is None
    for key in (
        "setup_ms",
        "factor_chol_ms",
        "factor_inv_ms",
        "chunk_chol_ms",
        "chunk_inv_ms",
        "chunk_plain_ms",
        "check_ms",
    ):
        assert row[key] > 0.0, key
    # synthetic QP: n = 144, 48 groups of 5 rows on 3 variables, 48 dense rows
    assert row["iteration_bytes_per_qp"] == bq.iteration_bytes(144, 48, 5, 3, 48, 4)
    per_iter_s = row["chunk_inv_ms"] / 1e3 / 10
    assert row["bandwidth_inv"] == pytest.approx(2 * row["iteration_bytes_per_qp"] / per_iter_s)
    plain_s = row["chunk_plain_ms"] / 1e3 / 10
    assert row["bandwidth_plain"] == pytest.approx(2 * row["iteration_bytes_per_qp"] / plain_s)
    assert row["check_bytes_per_qp"] == bq.check_bytes(144, 48, 5, 3, 48, 4)
    assert row["bandwidth_check"] == pytest.approx(2 * row["check_bytes_per_qp"] / (row["check_ms"] / 1e3))


def test_dev_suite_and_the_reference_solvers_are_scored_as_qpbenchmark_scores():
    """`--suite dev`: 48 deterministic problems of six classes; OSQP's and Clarabel's multipliers,
    mapped to the rows [G; A; box], satisfy qpbenchmark's three conditions on a problem with all
    three kinds of rows, and a perturbed multiplier does not."""

    from jaxsmpc.bench import qp_suite

    names, problems = qp_suite.suite_problems("dev")
    again, _ = qp_suite.suite_problems("dev")
    assert len(names) == 48 == len(set(names)) and names == again
    assert max(form[2].shape for _, form in problems) == (600 + 300, 300)
    i = names.index("EQ_20_0")
    parts, form = problems[i]
    assert parts["G"] is not None and parts["A"] is not None and parts["lb"] is not None
    x, y, status, _ = qp_suite.clarabel_solve(parts, 1e-9)
    assert status == "Solved" and max(qp_suite.qpbenchmark_metrics(parts, x, y)) <= 1e-7
    xo, yo, st = qp_suite.osqp_solve(*form, 1e-6, 10000)
    assert max(qp_suite.qpbenchmark_metrics(parts, xo, yo)) <= 1e-5
    y2 = y.copy()
    y2[parts["h"].size] += 1e-3  # an equality's multiplier
    assert qp_suite.qpbenchmark_metrics(parts, x, y2)[1] > 1e-4


def test_qp_settings_overrides_are_checked_before_anything_runs():
    from jaxsmpc.bench import qp_suite

    assert qp_suite.parse_settings("polish=false,max_iter=20,eps_gap=none") == dict(
        polish=False, max_iter=20, eps_gap=None
    )
    for bad in ("polsh=false", "polish=maybe", "max_iter=0"):
        with pytest.raises(SystemExit, match="--qp-settings"):
            qp_suite.parse_settings(bad)
