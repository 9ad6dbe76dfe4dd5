"""`jaxsmpc estimate-noise`: Σw from nominal-MPC prediction errors (eq 87-88)."""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=1, help="nominal-MPC trials (the thesis used 1)")
    parser.add_argument("--course", default="pallets", help="pallets or flat")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="other trial setting, TOML value (e.g. speed=0.2); repeatable",
    )
    parser.add_argument(
        "--loop",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="closed-loop option of LoopConfig, TOML value (e.g. duration=20.0); repeatable",
    )
    parser.add_argument(
        "--include-falls",
        action="store_true",
        help="pool the trials that fell too (default: only those that walked: goal or time limit)",
    )
    parser.add_argument(
        "--out",
        default=None,
        help="where to write the estimate (default: results/noise/sigma_w.toml; with "
        "--from-results DIR, DIR/sigma_w.toml, beside the study it comes from)",
    )
    parser.add_argument(
        "--from-results",
        metavar="DIR",
        help="no simulation: estimate from a study folder's MPC rows (their pred_err_* columns)",
    )
    parser.add_argument(
        "--where",
        action="append",
        default=[],
        metavar="COLUMN=VALUE",
        help="with --from-results: only the rows with this setting (TOML value); repeatable",
    )


def _from_results(args: argparse.Namespace) -> int:
    from jaxsmpc.evaluator import results
    from jaxsmpc.evaluator.noise import estimate_from_rows

    try:
        df = results.load(args.from_results)
        for col, v in _kv(args.where, "--where").items():
            if col not in df.columns:
                raise ValueError(f"--where {col}: no such column in {args.from_results}")
            df = df[(df[col] - v).abs() < 1e-12] if isinstance(v, (int, float)) else df[df[col] == v]
        est = estimate_from_rows(df)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    est["source"] = " ".join([str(args.from_results), *args.where])
    if args.out is None:
        args.out = str(Path(args.from_results) / "sigma_w.toml")
    results.write_noise_estimate(args.out, est)
    sw = ", ".join(f"{x:.4g}" for x in est["sigma_w"])
    print(f"Σw = [{sw}] rad²/s² from {est['trials_pooled']} MPC trials of {args.from_results} -> {args.out}")
    return 0


def _kv(items: list[str], flag: str) -> dict[str, Any]:
    import tomllib

    out = {}
    for it in items:
        if "=" not in it:
            raise ValueError(f"{flag} {it!r}: expected KEY=VALUE")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = tomllib.loads(f"v = {v}")["v"]
        except tomllib.TOMLDecodeError:
            out[k.strip()] = v  # a bare string
    return out


def main(args: argparse.Namespace) -> int:
    import numpy as np

    if args.from_results:
        return _from_results(args)
    if args.out is None:
        args.out = "results/noise/sigma_w.toml"
    from jaxsmpc.evaluator import results, sweep, study as st
    from jaxsmpc.evaluator.noise import estimate
    from jaxsmpc.evaluator.schema import StudyError

    try:
        fixed = _kv(args.set, "--set")
        if "preset" in fixed and fixed["preset"] != "MPC":
            raise StudyError("--set preset: the estimate uses the nominal MPC (eq 87); leave preset out")
        fixed.update(course=args.course, preset="MPC", start_phase="spread")
        doc = {
            "study": {"name": "noise", "trials": args.trials, "batch_size": args.trials, "store_traces": False},
            "loop": _kv(args.loop, "--loop"),
            "fixed": fixed,
        }
        study = st.parse_study(doc, default_name="noise")
        runner = sweep.default_runner(study.loop)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    (chunk,) = st.plan_chunks(study)
    log = runner(st.settings_batch(study, chunk, pad_to=len(chunk.trials)))
    try:
        est = estimate(log, include_falls=args.include_falls)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    from jaxsmpc.evaluator import metrics

    m = metrics.trial_metrics_jit(log)
    n = np.asarray(m["n_viol_wx_max"], np.float64)
    est["n_viol_wx_max_mean"] = float(n.mean())
    est["n_viol_wx_max_std"] = float(n.std(ddof=1)) if n.size > 1 else float("nan")
    est["goals"] = int(np.sum(np.asarray(m["outcome"]) == 1))
    est["course"] = args.course
    est["loop"] = " ".join(args.loop)
    est["settings"] = " ".join(args.set)
    results.write_noise_estimate(args.out, est)
    sw = ", ".join(f"{x:.4g}" for x in est["sigma_w"])
    fell = est["trials"] - est["trials_pooled"]
    left = f" ({fell} that fell left out)" if fell and not args.include_falls else ""
    print(
        f"Σw = [{sw}] rad²/s² from {est['n_samples']} ticks of {est['trials_pooled']} of {est['trials']} "
        f"trial(s){left} -> {args.out}"
    )
    print(
        "lag-1 autocorrelation of the error "
        + ", ".join(f"{x:.2f}" for x in est["lag1_autocorrelation"])
        + "; actual/predicted Δω slope "
        + ", ".join(f"{x:.2f}" for x in est["dw_slope"])
        + f"; n ω_x,max {est['n_viol_wx_max_mean']:.2f} ± {est['n_viol_wx_max_std']:.2f} (σ over trials)"
    )
    print(f'use it in a sweep file:  sigma_w = "file:{args.out}"')
    return 0
