"""`jaxsmpc status DIR [DIR ...]`: chunks done, missing, torn, quarantined; exit 0 only when every
study is complete (a scheduler's dependent job runs `jaxsmpc status DIR && jaxsmpc report DIR`)."""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folders", nargs="+", metavar="DIR", help="study folders (results/<study>/)")
    parser.add_argument("--json", action="store_true", help="print the status as JSON")
    parser.add_argument("-v", "--verbose", action="store_true", help="every missing chunk and every part's host")


def main(args: argparse.Namespace) -> int:
    from jaxsmpc.evaluator.status import describe, status_dict, study_status

    every, out = True, []
    for folder in args.folders:
        try:
            st = study_status(folder)
        except FileNotFoundError:
            print(f"{folder}: no config.json: not a study folder, or no shard has started yet", file=sys.stderr)
            every = False
            continue
        every &= st.complete
        out.append(status_dict(st))
        if not args.json:
            print(describe(st, args.verbose))
    if args.json:
        print(json.dumps(out, indent=1, default=str))
    return 0 if every else 1
