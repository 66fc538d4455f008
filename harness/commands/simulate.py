"""``rvd simulate SCENARIO --out DIR [--seconds S] [--seed N] [--force]``: record one drive.

Runs the scenario's traffic, the cameras, the radar, the ego-motion estimate and the emulated
labelling detector, and writes a Drive (docs/drive-format.md) with :mod:`harness.recording`.
An existing drive is replaced only with ``--force``; an interrupted run leaves only
``DIR.partial/`` (never a complete-looking drive), which the next run removes. A bad scenario or
argument is one line on stderr and exit status 2. While it runs, ``DIR.lock`` beside the drive is held
(:mod:`rvd.locks`): a second ``rvd simulate`` into the same ``DIR`` is refused in one line naming the
first's pid (exit status 1) and leaves the first's drive alone. An output that cannot be written (a
missing or read-only parent, a full disk, a file in the way) is one line ``PATH: REASON``, exit status 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from harness.recording import STAGES, StageTimes, frames_to_render, record_drive
from harness.scenario import Scenario, load_scenario
from rvd.errors import UserError
from sensors.clocks import sensor_timestamps_ns
from sensors.rig import build_rig
from sim.errors import TrafficError

#: Measured cost of one rendered camera frame set per megapixel of the rig's images (every camera's
#: pixels together), all of the recording included: seconds on this project's 2-core machine, and
#: megabytes of drive (lossless PNGs of noisy images, about 1.8 bytes a pixel). From
#: ``python benchmarks/bench_simulate.py --scenario highway-env --seconds 4`` (full resolution, every
#: frame: 120 frame sets of 2 x 1280x960 in 82 s, a 518 MB drive) and ci-tiny at half resolution.
RENDER_S_PER_MPX = 0.28
RENDER_MB_PER_MPX = 1.76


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
    if scenario.recording.render_frames == "all" and not args.quiet:
        print(render_cost_line(scenario), file=sys.stderr)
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


def render_cost_line(scenario: Scenario) -> str:
    """One line: what rendering every camera frame of ``scenario`` costs, said before it starts.

    The frame sets are counted exactly from the scenario's camera and radar clocks (the drive's own
    timestamps: traffic ticks, camera rate, seed), beside the number ``"selected"`` would render; the
    seconds and megabytes are estimates from the rig's resolution and the measured cost per megapixel
    (:data:`RENDER_S_PER_MPX`, :data:`RENDER_MB_PER_MPX`)."""
    tick_ns = round(scenario.traffic.tick_s * 1e9)
    duration_ns = round(scenario.duration_s / scenario.traffic.tick_s) * tick_ns
    t = sensor_timestamps_ns(scenario.clocks, duration_ns, scenario.seed)
    selected = frames_to_render(t["camera"], t["radar"],
                                dataclasses.replace(scenario.recording, render_frames="selected"))
    cameras = build_rig(scenario.rig).cameras
    mpx = sum(c.image_size.width_px * c.image_size.height_px for c in cameras) / 1e6
    sizes = ", ".join(f"{c.image_size.width_px}x{c.image_size.height_px}" for c in cameras)
    n = len(t["camera"])
    return (f"render_frames all: {n} frame sets of {len(cameras)} cameras ({sizes}) at "
            f"{scenario.clocks.camera.rate_hz:g} Hz, about {n * mpx * RENDER_S_PER_MPX:.0f} s and "
            f"{n * mpx * RENDER_MB_PER_MPX:.0f} MB (on 2 cores); \"selected\" would render {len(selected)}")
