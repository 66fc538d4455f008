"""``rvd show DRIVE --out FILE.mp4 [--from S --to S]`` or ``rvd show DRIVE --frame N --out FILE.png``.

Cameras A and B side by side with the truth and the detector's boxes (and, given ``--dataset``/``--run``, the
automatic labels and a model's detections), the radar targets projected into A coloured by range rate, and the
time stamp: a video (MP4, or an animated GIF for ``.gif``) at the cameras' rate, or the rendered frames' rate
for a drive that rendered only the selected frames; or one frame as a PNG (:mod:`harness.export.video`,
docs/export.md). A missing or corrupt drive, or an output that cannot be written, is one line and exit status 1.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from harness.export.options import (
    add_overlay_arguments,
    add_range_arguments,
    check_output_file,
    overlays_for,
    time_range_ns,
)
from harness.export.video import VIDEO_SUFFIXES, write_frame_png, write_video
from rvd.drive import open_drive
from rvd.errors import UserError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "show", help="a drive as a video (cameras A and B, boxes, radar, time), or one frame as a PNG",
        description="Draw the drive's cameras A and B side by side with the truth and the detector's boxes, the "
                    "radar targets projected into A (coloured by range rate) and the time, as an MP4 (or GIF) "
                    "video, or one frame (--frame N) as a PNG. docs/export.md.")
    p.add_argument("drive", type=Path, metavar="DRIVE", help="the drive folder")
    p.add_argument("--out", required=True, type=Path, metavar="FILE",
                   help="FILE.mp4 or FILE.gif; FILE.png with --frame")
    p.add_argument("--frame", type=int, metavar="N", help="draw camera A's frame N alone (a PNG)")
    add_range_arguments(p)
    add_overlay_arguments(p)
    p.add_argument("--fps", type=float, help="pictures per second (default: the cameras', or the rendered frames', "
                                             "rate)")
    p.add_argument("--max-width", type=int, metavar="PX", help="scale the pictures down to at most PX wide")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    t_from, t_to = time_range_ns(args.t_from, args.t_to)
    if args.fps is not None and not (math.isfinite(args.fps) and args.fps > 0):
        raise UserError(f"--fps: must be > 0, got {args.fps}")
    if args.max_width is not None and args.max_width < 16:
        raise UserError(f"--max-width: must be at least 16 px, got {args.max_width}")
    if args.frame is not None:
        if t_from is not None or t_to is not None or args.fps is not None:
            raise UserError("--frame: draws one frame; --from, --to and --fps are for a video")
        if args.out.suffix.lower() != ".png":
            raise UserError(f"--out: {args.out}: one frame is written as a PNG (FILE.png)")
    elif args.out.suffix.lower() not in VIDEO_SUFFIXES:
        raise UserError(f"--out: {args.out}: a video's name ends in {' or '.join(VIDEO_SUFFIXES)} "
                        "(one frame: --frame N --out FILE.png)")
    check_output_file(args.out, force=args.force)
    drive = open_drive(args.drive)
    overlays = overlays_for(drive, args)
    if args.frame is not None:
        path = write_frame_png(drive, args.frame, args.out, overlays, max_width_px=args.max_width)
        if not args.quiet:
            print(f"wrote {path}: frame {args.frame}", file=sys.stderr)
        return 0
    info = write_video(drive, args.out, overlays, t_from_ns=t_from, t_to_ns=t_to, fps=args.fps,
                       max_width_px=args.max_width, progress=not args.quiet)
    if not args.quiet:
        print(f"wrote {info.path}: {info.n_frames} pictures of {info.width}x{info.height} at {info.fps:g} per second",
              file=sys.stderr)
    return 0
