"""``rvd export SOURCE --format mcap|kitti|coco|yolo|webdataset --out PATH``: a drive as a Foxglove-ready MCAP,
a dataset in the layouts other frameworks read.

``--format mcap``: SOURCE is a drive; one MCAP file of Foxglove's well-known schemas
(:mod:`harness.export.mcap_export`), with ``--topics``, ``--from``/``--to`` and, given ``--dataset`` (and
``--run``), the automatic labels (and a model's detections) as image annotations. ``--format kitti``: SOURCE is
a dataset; its splits in the KITTI object layout (:mod:`harness.export.kitti`). ``--format coco`` and ``yolo``
(:mod:`harness.export.coco`, :mod:`harness.export.yolo`): image files and COCO / Ultralytics labels;
``--format webdataset`` (:mod:`harness.export.webdataset`): tar shards, SOURCE a dataset or a generation
folder. Each dataset export carries the dataset card (README.md). docs/export.md has them all.
A missing or corrupt input, or an output that cannot be written, is one line and exit status 1; a bad
argument, exit status 2. Nothing that looks complete is left behind by a failed export.
"""

from __future__ import annotations

import argparse
import posixpath
import sys
from pathlib import Path

from harness.export.coco import COCO_KIND, export_coco
from harness.export.kitti import KITTI_KIND, LABEL_SOURCES, export_kitti
from harness.export.mcap_export import COMPRESSIONS, export_mcap
from harness.export.options import (
    add_overlay_arguments,
    add_range_arguments,
    check_output_file,
    overlays_for,
    time_range_ns,
)
from harness.export.webdataset import DEFAULT_SHARD_SIZE, WEBDATASET_KIND, export_webdataset, webdataset_source
from harness.export.yolo import YOLO_KIND, export_yolo
from rvd.dataset import DATASET_KIND, open_dataset
from rvd.drive import DRIVE_KIND, open_drive
from rvd.errors import UserError
from rvd.storage import Staging, is_url, path_or_url, remote_complete

FORMATS: tuple[str, ...] = ("mcap", "kitti", "coco", "yolo", "webdataset")
#: The formats whose SOURCE is a dataset, and what --labels does for each.
DATASET_FORMATS: tuple[str, ...] = ("kitti", "coco", "yolo", "webdataset")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export", help="a drive as an MCAP file for Foxglove, or a dataset as KITTI, COCO, YOLO or WebDataset",
        description="--format mcap: write DRIVE as one MCAP file of Foxglove's well-known schemas (camera images "
                    "and calibrations, boxes as image annotations, radar point clouds, the truth's 3-D boxes, "
                    "poses and transforms, the ego-motion estimate beside the truth). --format kitti: write "
                    "DATASET's splits in the KITTI object layout (image_2, label_2, calib, radar_2, velodyne: radar "
                    "points). --format coco / yolo: image files with COCO annotations / Ultralytics labels, radar "
                    "channels beside. --format webdataset: tar shards. docs/export.md.")
    p.add_argument("source", type=path_or_url, metavar="DRIVE|DATASET",
                   help="a drive (mcap), a dataset (kitti, coco, yolo, webdataset) or a generation folder "
                        "(webdataset); a folder or an s3:// (any fsspec) URL")
    p.add_argument("--format", required=True, choices=FORMATS, help="what to write")
    p.add_argument("--out", required=True, type=path_or_url, metavar="PATH",
                   help="the MCAP file, or the export's folder; a path or an s3:// (any fsspec) URL")
    p.add_argument("--force", action="store_true", help="replace an existing output")
    g = p.add_argument_group("mcap")
    g.add_argument("--topics", metavar="PATTERNS",
                   help="comma-separated topic patterns to keep, e.g. '/camera_a/*,/tf' (default: every topic)")
    add_range_arguments(g)
    add_overlay_arguments(g)
    g.add_argument("--compression", choices=tuple(COMPRESSIONS), default="zstd",
                   help="the MCAP's chunk compression (default zstd)")
    k = p.add_argument_group("kitti, coco, yolo")
    k.add_argument("--labels", choices=LABEL_SOURCES, default="truth",
                   help="labels from the dataset's truth (default; KITTI: with truncation, occlusion, 3-D boxes) or "
                        "its automatic labels")
    k.add_argument("--drives", type=path_or_url, metavar="DIR",
                   help="the folder holding the dataset's drives by name (default: the paths its manifest records)")
    w = p.add_argument_group("webdataset")
    w.add_argument("--shard-size", type=int, default=DEFAULT_SHARD_SIZE, metavar="N",
                   help=f"samples per tar shard (default {DEFAULT_SHARD_SIZE})")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # SOURCE, --drives and --out may be on object storage: staged (rvd.storage, docs/storage.md).
    with Staging("export", say=None if args.quiet else _say) as staging:
        if args.format == "mcap":
            return _mcap(args, staging)
        if args.shard_size != DEFAULT_SHARD_SIZE and args.format != "webdataset":
            raise UserError("--shard-size: only with --format webdataset")
        if args.format == "kitti":
            return _kitti(args, staging)
        return _dataset_export(args, staging)


def _say(message: str) -> None:
    print(message, file=sys.stderr)


def _dataset_source(source: str | Path, staging: Staging, generation_folder: bool = False) -> Path:
    """The local dataset of SOURCE: a folder, or a URL staged (a generation folder's ``dataset/`` for
    ``--format webdataset``)."""
    if is_url(source):
        url = str(source)
        if generation_folder and not remote_complete(url) and remote_complete(url + "/dataset"):
            url += "/dataset"
        return staging.input(url, DATASET_KIND)
    return webdataset_source(Path(source)) if generation_folder else Path(source)


def _dataset_export(args: argparse.Namespace, staging: Staging) -> int:
    """coco, yolo, webdataset: a dataset's frames and labels in another framework's layout."""
    mcap_only = [f for f, v in (("--topics", args.topics), ("--from", args.t_from), ("--to", args.t_to),
                                ("--dataset", args.dataset), ("--run", args.run)) if v is not None]
    if mcap_only or args.compression != "zstd" or args.drives is not None:
        raise UserError(f"{', '.join(mcap_only) or '--compression, --drives'}: not with --format {args.format}")
    if args.format == "webdataset":
        if args.labels != "truth":
            raise UserError("--labels: --format webdataset writes both the automatic labels and the truth")
        dataset = open_dataset(_dataset_source(args.source, staging, generation_folder=True))
        summary = export_webdataset(dataset, staging.output(args.out, WEBDATASET_KIND, force=args.force),
                                    shard_size=args.shard_size, force=args.force)
    else:
        export, kind = (export_coco, COCO_KIND) if args.format == "coco" else (export_yolo, YOLO_KIND)
        dataset = open_dataset(_dataset_source(args.source, staging))
        summary = export(dataset, staging.output(args.out, kind, force=args.force), labels=args.labels,
                         force=args.force)
    if not args.quiet:
        print(f"wrote {args.out}: " + ", ".join(f"{s} {n} frames / {summary.boxes[s]} boxes"
                                                   for s, n in summary.frames.items())
              + f" ({summary.labels} labels) as {args.format}", file=sys.stderr)
    return 0


def _mcap(args: argparse.Namespace, staging: Staging) -> int:
    if args.labels != "truth" or args.drives is not None:
        raise UserError("--labels, --drives: only with --format kitti")
    t_from, t_to = time_range_ns(args.t_from, args.t_to)
    if not str(args.out).lower().endswith(".mcap"):
        raise UserError(f"--out: {args.out}: an MCAP file's name ends in .mcap")
    if not is_url(args.out):
        check_output_file(args.out, force=args.force)
    out = staging.output(args.out, None, force=args.force)
    drive = open_drive(staging.input(args.source, DRIVE_KIND))
    topics = [t.strip() for t in args.topics.split(",") if t.strip()] if args.topics else None
    summary = export_mcap(drive, out, overlays=overlays_for(drive, args), topics=topics, t_from_ns=t_from,
                          t_to_ns=t_to, compression=args.compression, progress=not args.quiet)
    if not args.quiet:
        size_mb = summary.path.stat().st_size / 1e6
        print(f"wrote {args.out}: {summary.n_messages} messages on {len(summary.counts)} topics, "
              f"{summary.first_ns / 1e9:.3f}-{summary.last_ns / 1e9:.3f} s of the drive's clock, {size_mb:.1f} MB. "
              "Open it in Foxglove: Open local file (docs/export.md).", file=sys.stderr)
    return 0


def _kitti(args: argparse.Namespace, staging: Staging) -> int:
    mcap_only = [f for f, v in (("--topics", args.topics), ("--from", args.t_from), ("--to", args.t_to),
                                ("--dataset", args.dataset), ("--run", args.run)) if v is not None]
    if mcap_only or args.compression != "zstd":
        raise UserError(f"{', '.join(mcap_only) or '--compression'}: only with --format mcap")
    dataset = open_dataset(_dataset_source(args.source, staging))
    drives_dir = args.drives
    if is_url(args.source) or is_url(args.drives or ""):
        drives_dir = _stage_drives(dataset, args.source, args.drives, staging)
    out = staging.output(args.out, KITTI_KIND, force=args.force)
    summary = export_kitti(dataset, out, labels=args.labels, drives_dir=drives_dir, force=args.force,
                           progress=not args.quiet)
    if not args.quiet:
        print(f"wrote {args.out}: " + ", ".join(f"{s} {n} frames / {summary.boxes[s]} boxes"
                                                   for s, n in summary.frames.items())
              + f" ({summary.labels} labels) in the KITTI object layout", file=sys.stderr)
    return 0


def _stage_drives(dataset, source: str | Path, drives: str | Path | None, staging: Staging) -> Path | None:
    """The dataset's drives, staged where KITTI looks for them: under ``--drives`` by name when it is a URL,
    else at the paths the dataset records, relative to a SOURCE URL. Returns the local ``drives_dir``."""
    if drives is not None and is_url(drives):
        for record in dataset.manifest["drives"]:
            staging.input(f"{drives}/{record['name']}", DRIVE_KIND)
        return staging.local(str(drives))
    if drives is not None:
        return Path(drives)
    base = str(source).rstrip("/")
    for record in dataset.manifest["drives"]:
        url = posixpath.normpath(posixpath.join(base.split("://", 1)[1], str(record["path"])))
        staging.input(f"{base.split('://', 1)[0]}://{url}", DRIVE_KIND)
    return None
