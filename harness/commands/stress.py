"""``rvd stress SPEC --out DIR [--model RUN ...] [--detector M:F ...] [--detector-cmd CMD] [--detections N=F]``.

Generates every level's drives of the stress SPEC on the engine, labels them, and scores every system
(built-in, trained runs, any detector through rvd.detectors' interface) against the truth, binned by
distance and box height with bootstrap intervals (:mod:`harness.stress`, docs/stress.md,
docs/detectors.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from harness.stress import load_stress_spec, run_stress
from rvd.detectors import SystemChoice
from rvd.detectors.interface import INPUTS
from rvd.engine import parse_workers


def add_detector_arguments(p: argparse.ArgumentParser) -> None:
    """The options that name systems through the detector interface (shared with ``rvd evaluate``)."""
    p.add_argument("--model", action="append", default=[], metavar="RUN", help="a trained run to score (repeatable)")
    p.add_argument("--detector", action="append", default=[], metavar="MODULE:FACTORY",
                   help="an in-process detector: an importable factory returning a detector (repeatable; "
                        "docs/detectors.md)")
    p.add_argument("--detector-arg", action="append", default=[], metavar="KEY=VALUE",
                   help="a keyword argument for every --detector factory (VALUE read as TOML, else a string)")
    p.add_argument("--detector-cmd", action="append", default=[], metavar="CMD",
                   help="a detector outside Python: a command with {images} (a folder of images and a manifest it "
                        "reads) and {out} (the COCO results it writes)")
    p.add_argument("--detector-input", default="crop", choices=INPUTS,
                   help="what --detector-cmd sees: the dataset's crop (default) or the camera frames")
    p.add_argument("--detections", action="append", default=[], metavar="NAME=FILE",
                   help="precomputed COCO results against the dataset's image ids ({level} in FILE: the level)")
    p.add_argument("--compare", action="append", default=[], metavar="A,B",
                   help="also the paired AP difference A - B by distance (system names; repeatable)")


def system_choice(args: argparse.Namespace, builtin: tuple[str, ...] = ()) -> SystemChoice:
    """The systems the options of :func:`add_detector_arguments` name."""
    return SystemChoice(builtin=builtin, models=args.model, detectors=args.detector, detector_args=args.detector_arg,
                        detector_cmds=args.detector_cmd, detector_input=args.detector_input,
                        detections=args.detections, compare=args.compare)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "stress", help="stress-test detection against the truth: knob levels x seeds, binned metrics with CIs",
        description="For each level of the SPEC's knobs, make the drives (on Ray), label them, and score the "
                    "built-in systems, any --model runs and any detector (--detector, --detector-cmd, --detections, "
                    "the SPEC's [detectors]) against the truth: recall at a fixed precision and AP by distance and "
                    "box height, with 95 % bootstrap intervals (docs/stress.md, docs/detectors.md).")
    p.add_argument("spec", type=Path, metavar="SPEC", help="the stress SPEC (TOML)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="the output folder")
    add_detector_arguments(p)
    p.add_argument("--workers", help="worker processes (default: the machine's or the cluster's CPUs)")
    p.add_argument("--address", metavar="ADDR", help="join a running Ray cluster")
    p.add_argument("--force", action="store_true", help="make every drive again (e.g. after the SPEC changed)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    plan = load_stress_spec(args.spec)
    result = run_stress(plan, args.out, choice=system_choice(args), workers=parse_workers(args.workers),
                        address=args.address, force=args.force)
    print(f"{args.out / 'report.md'}: {len(result['levels'])} levels x {len(result['systems'])} systems; "
          f"results in {args.out / 'stress.json'}")
    return 0
