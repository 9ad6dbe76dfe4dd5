"""`jaxsmpc report DIR`: thesis-style tables and plots of a sweep's results."""

from __future__ import annotations

import argparse
import math
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="a study folder written by jaxsmpc sweep (e.g. results/smoke)")
    parser.add_argument("--by", nargs="+", help="columns to group by (default: the swept settings)")
    parser.add_argument("--trace-start", type=float, help="start [s] of the ω trace window (default: whole trial)")
    parser.add_argument(
        "--trace-span", type=float, default=12.0, help="length [s] of the ω trace window (Figure 15: 12)"
    )
    parser.add_argument(
        "--mark",
        action="append",
        default=[],
        metavar="SETTING=VALUE:LABEL",
        help="a dashed line on the heatmaps at this value of a swept setting, e.g. "
        "'sigma_w_scale=1:eq 89' (repeatable)",
    )


def parse_mark(text: str) -> tuple[str, float, str]:
    """'SETTING=VALUE:LABEL' -> (setting, value, label); ValueError naming the expected form."""
    key, eq, rest = text.partition("=")
    value, colon, label = rest.partition(":")
    try:
        v = float(value)
    except ValueError:
        v = None
    if not eq or not colon or not key.strip() or not label.strip() or v is None or not math.isfinite(v):
        raise ValueError(
            f"--mark {text!r}: expected SETTING=VALUE:LABEL with a finite number VALUE, e.g. 'sigma_w_scale=1:eq 89'"
        )
    return key.strip(), v, label.strip()


def main(args: argparse.Namespace) -> int:
    from jaxsmpc.evaluator.report import write_report

    try:
        marks = [parse_mark(m) for m in args.mark]
        write_report(args.dir, by=args.by, trace_start=args.trace_start, trace_span=args.trace_span, marks=marks)
    except (FileNotFoundError, KeyError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
