"""``rvd simulate SCENARIO --out DIR [--seconds S] [--seed N] [--force]``: record one drive.

Runs the scenario's traffic, the cameras, the radar, the ego-motion estimate and the emulated
labelling detector, and writes a Drive (docs/drive-format.md) with :mod:`harness.recording`.
An existing drive is replaced only with ``--force``; an interrupted run leaves only
``DIR.partial/`` (never a complete-looking drive), which the next run removes. A bad scenario or
argument is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from harness.recording import STAGES, StageTimes, record_drive
from harness.scenario import load_scenario
from rvd.errors import UserError
from sim.errors import TrafficError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simulate", help="record a drive from a scenario (traffic, cameras, radar, detections, truth)",
        description="Run a scenario and record its drive: camera frames, radar scans, ego-motion, "
                    "calibration, the emulated labelling detector's detections and the ground truth.")
    p.add_argument("scenario", help="a scenario file, or the name of a shipped scenario (see `rvd scenarios`)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="the drive folder to write")
    p.add_argument("--seconds", type=float, help="override the scenario's duration_s")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--force", action="store_true", help="replace an existing drive at DIR")
    p.add_argument("--render-frames", choices=("all", "selected"),
                   help="override [recording] render_frames: render every camera frame, or only those "
                        "frame selection keeps (paper III-E)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario).with_overrides(seconds=args.seconds, seed=args.seed)
    if args.render_frames is not None:
        scenario = dataclasses.replace(
            scenario, recording=dataclasses.replace(scenario.recording, render_frames=args.render_frames))
    times = StageTimes()
    try:
        out = record_drive(scenario, args.out, force=args.force, progress=not args.quiet, times=times)
    except TrafficError as exc:
        raise UserError(f"{scenario.source or scenario.name}: traffic: {exc}") from None
    if not args.quiet:
        total = max(times.total_s, 1e-9)
        shares = ", ".join(f"{s} {100 * times.seconds.get(s, 0.0) / total:.0f}%" for s in STAGES)
        print(f"wrote {out}: {times.frame_sets} frame sets, {times.radar_scans} radar scans, "
              f"{scenario.duration_s:g} s of driving in {total:.1f} s ({shares})", file=sys.stderr)
    return 0
