"""``rvd stress SPEC --out DIR [--model RUN ...] [--workers N] [--address ADDR]``: a stress test.

Generates every level's drives of the stress SPEC on the engine, labels them, scores the emulated
detector, the automatic labels and any trained runs against the truth, binned by distance and box
height with bootstrap intervals (:mod:`harness.stress`, docs/stress.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from harness.stress import load_stress_spec, run_stress
from rvd.engine import parse_workers


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "stress", help="stress-test detection against the truth: knob levels x seeds, binned metrics with CIs",
        description="For each level of the SPEC's knobs, make the drives (on Ray), label them, and score the "
                    "emulated detector, the automatic labels and any --model runs against the truth: recall at a "
                    "fixed precision and AP by distance and box height, with 95 %% bootstrap intervals "
                    "(docs/stress.md).")
    p.add_argument("spec", type=Path, metavar="SPEC", help="the stress SPEC (TOML)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="the output folder")
    p.add_argument("--model", action="append", default=[], metavar="RUN", help="a trained run to score (repeatable)")
    p.add_argument("--workers", help="worker processes (default: the machine's or the cluster's CPUs)")
    p.add_argument("--address", metavar="ADDR", help="join a running Ray cluster")
    p.add_argument("--force", action="store_true", help="make every drive again (e.g. after the SPEC changed)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    plan = load_stress_spec(args.spec)
    result = run_stress(plan, args.out, models=args.model, workers=parse_workers(args.workers),
                        address=args.address, force=args.force)
    print(f"{args.out / 'report.md'}: {len(result['levels'])} levels x {len(result['systems'])} systems; "
          f"results in {args.out / 'stress.json'}")
    return 0
