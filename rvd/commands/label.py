"""``rvd label DRIVE... --out DATASET [--force]``: automatic labelling into a dataset (paper III).

See docs/labelling.md for the rules and docs/dataset-format.md for what is written.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from rvd.dataset import DATASET_KIND
from rvd.drive import DRIVE_KIND
from rvd.engine import Engine, parse_workers
from rvd.errors import UserError
from rvd.labelling.combine import CombineSettings
from rvd.labelling.crop import CropSettings
from rvd.labelling.pipeline import STAGES, LabelSettings, format_manifest_statistics, label_drives
from rvd.labelling.radar_channels import RadarChannelSettings
from rvd.progress import progress
from rvd.storage import Staging
from rvd.timing import StageTimer


def _say(message: str) -> None:
    print(message, file=sys.stderr)


def register(subparsers: argparse._SubParsersAction) -> None:
    d = LabelSettings()
    p = subparsers.add_parser(
        "label", help="label drives automatically into a dataset (paper section III)",
        description="Combine the wide and long cameras' detections into labels, project the radar into "
                    "range and range-rate channels, select, crop and downscale frames, split 70/10/20 in time "
                    "order (several drives: whole traffic, i.e. drives of one scenario traffic and seed, to each "
                    "split) and write a dataset (docs/dataset-format.md). "
                    "Several drives are labelled in parallel on Ray (docs/generation.md).")
    p.add_argument("drives", nargs="+", metavar="DRIVE",
                   help="drive folders (written by `rvd simulate` or a car), or s3:// (any fsspec) URLs")
    p.add_argument("--out", required=True, metavar="DATASET",
                   help="the dataset folder to write, or an s3:// (any fsspec) URL (docs/storage.md)")
    p.add_argument("--force", action="store_true", help="replace an existing dataset at --out")
    p.add_argument("--tau", type=float, default=d.combine.tau,
                   help="overlap above which A's boxes at the joint region's border are discarded (paper eq. 4)")
    p.add_argument("--score-threshold", type=float, default=d.combine.score_threshold,
                   help="minimum P(O) * P(C|O) of a detection to become a label")
    p.add_argument("--max-offset-ms", type=float, default=d.max_offset_ns / 1e6,
                   help="keep frames whose nearest radar scan is within this many ms (paper: 10)")
    p.add_argument("--every", type=int, default=d.every, help="then keep every N-th of those frames (paper: 5)")
    p.add_argument("--radius-px", type=float, default=d.radar.circle_radius_px,
                   help="radius of each radar target's circle, in dataset pixels")
    p.add_argument("--target-height-m", type=float, default=d.radar.target_height_m,
                   help="height above the ground at which radar targets are placed (the radar gives none)")
    p.add_argument("--allow-shared-traffic", action="store_true",
                   help="several drives of one traffic (the same scenario traffic and seed): split them by drive "
                        "anyway (train and test then share that traffic; recorded in the manifest)")
    p.add_argument("--workers", help="label in this many Ray worker processes (default: 1, in this process, for one "
                                     "drive; the machine's cores for several)")
    p.add_argument("--address", metavar="ADDR", help="label on a running Ray cluster ('auto' or HOST:PORT)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        settings = LabelSettings(
            combine=CombineSettings(tau=args.tau, score_threshold=args.score_threshold),
            radar=RadarChannelSettings(circle_radius_px=args.radius_px, target_height_m=args.target_height_m),
            crop=CropSettings(),
            max_offset_ns=round(args.max_offset_ms * 1e6), every=args.every,
            allow_shared_traffic=args.allow_shared_traffic)
    except ValueError as exc:
        raise UserError(f"rvd label: {exc}") from None
    t0 = time.perf_counter()
    timings = StageTimer(STAGES)
    bars: dict[str, Any] = {}

    def on_frame(split: str, done: int, total: int) -> None:
        if split not in bars:
            bars[split] = progress(total=total, desc=f"label {split}", unit="frame", enabled=not args.quiet)
        bars[split].update(1)
        if done >= total:
            bars[split].close()

    workers = parse_workers(args.workers)
    engine = None
    if args.address is not None or (workers or (1 if len(args.drives) == 1 else 0)) != 1:
        engine = Engine(workers=workers, address=args.address)
    # Drives and the dataset may be on object storage (s3://..., any fsspec URL): staged (rvd.storage).
    with Staging("label", say=None if args.quiet else _say) as staging:
        out = staging.output(args.out, DATASET_KIND, force=args.force)
        drives = [staging.input(x, DRIVE_KIND) for x in args.drives]
        try:
            if engine is not None:
                engine.start()
            manifest = label_drives(drives, out, settings, force=args.force, timings=timings,
                                    progress=on_frame, engine=engine)
        finally:
            for bar in bars.values():
                bar.close()
            if engine is not None:
                engine.close()
    if not args.quiet:
        n = sum(manifest["splits"].values())
        dt = time.perf_counter() - t0
        print(f"wrote {args.out}: {n} frames of {manifest['image_size']['width_px']}x"
              f"{manifest['image_size']['height_px']} from {len(manifest['drives'])} drive(s) in {dt:.1f} s")
        print(format_manifest_statistics(manifest))
        print(f"time: {timings.summary(dt)}")
    return 0
