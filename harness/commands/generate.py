"""``rvd generate SPEC --out DIR [--workers N] [--address ADDR] [--force] [--label]``: many drives.

Expands the SPEC (:mod:`harness.generation_spec`, docs/generation.md) and makes each drive in a Ray
worker process (:mod:`harness.generation`); ``--label`` then labels every complete drive into
``DIR/dataset`` on the same engine. A bad SPEC is one line and exit status 2; a run with failed
drives exits 1 after the others are made.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.generation import format_summary, generate
from harness.generation_spec import load_spec
from rvd.engine import Outcome, parse_workers
from rvd.progress import progress


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "generate", help="make many drives from a SPEC (scenarios x overrides x seeds) on Ray",
        description="Make every drive a SPEC names (docs/generation.md), each in its own Ray worker process, "
                    "into DIR/drives/<name>/. Without --address a local Ray instance runs on this machine "
                    "(127.0.0.1, one worker per core). Rerunning resumes: complete drives are kept.")
    p.add_argument("spec", type=Path, metavar="SPEC", help="the generation SPEC (TOML)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="the output folder")
    p.add_argument("--workers", help="drives made at once (default: the machine's or the cluster's CPUs)")
    p.add_argument("--address", metavar="ADDR",
                   help="join a running Ray cluster: 'auto' or HOST:PORT (default: start one here)")
    p.add_argument("--force", action="store_true", help="make every drive again, replacing those there")
    p.add_argument("--label", action="store_true", help="then label the drives into DIR/dataset")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    plan = load_spec(args.spec)
    workers = parse_workers(args.workers)
    bar = progress(total=len(plan.units), desc="generate", unit="drive", enabled=not args.quiet)

    def on_outcome(outcome: Outcome, done: int, total: int) -> None:
        bar.total = total
        bar.update(1)
        if not outcome.ok:
            print(f"rvd generate: {outcome.key}: failed: {outcome.error}", file=sys.stderr)

    try:
        summary = generate(plan, args.out, workers=workers, address=args.address, force=args.force,
                           on_outcome=on_outcome)
    finally:
        bar.close()
    print(format_summary(summary, args.out))
    if args.label:
        from harness.generation import label_generated  # loads the labelling only when asked

        label_generated(args.out, workers=workers, address=args.address, quiet=args.quiet)
    return 1 if summary.failed else 0
