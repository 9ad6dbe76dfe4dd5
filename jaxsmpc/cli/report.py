"""`jaxsmpc report DIR`: thesis-style tables and plots of a sweep's results."""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="a study folder written by jaxsmpc sweep (e.g. results/smoke)")
    parser.add_argument("--by", nargs="+", help="columns to group by (default: the swept settings)")
    parser.add_argument("--trace-start", type=float, help="start [s] of the ω trace window (default: whole trial)")
    parser.add_argument("--trace-span", type=float, default=12.0, help="length [s] of the ω trace window (Figure 15: 12)")


def main(args: argparse.Namespace) -> int:
    from jaxsmpc.evaluator.report import write_report

    try:
        write_report(args.dir, by=args.by, trace_start=args.trace_start, trace_span=args.trace_span)
    except (FileNotFoundError, KeyError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
