"""What ``rvd export`` and ``rvd show`` share: the time range, the output file, the overlays' inputs."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from harness.export.overlays import MODEL_MIN_SCORE, Overlays
from rvd.dataset import open_dataset
from rvd.drive import Drive
from rvd.errors import UserError


def add_range_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--from", dest="t_from", type=float, metavar="S",
                   help="start of the time range kept, seconds from the start of the drive (default: its start)")
    p.add_argument("--to", dest="t_to", type=float, metavar="S",
                   help="end of the time range kept, seconds from the start of the drive (default: its end)")


def add_overlay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dataset", metavar="DATASET", help="a dataset labelled from the drive: draw its automatic labels")
    p.add_argument("--run", metavar="RUN", help="a trained run evaluated on --dataset (rvd evaluate): draw its "
                                                "detections")
    p.add_argument("--min-score", type=float, default=MODEL_MIN_SCORE,
                   help=f"least score of a --run detection that is drawn (default {MODEL_MIN_SCORE})")


def time_range_ns(t_from_s: float | None, t_to_s: float | None) -> tuple[int | None, int | None]:
    """``--from``/``--to`` seconds as ns from the start of the drive (None: open); a UserError for a bad range."""
    out: list[int | None] = []
    for flag, value in (("--from", t_from_s), ("--to", t_to_s)):
        if value is None:
            out.append(None)
            continue
        if not math.isfinite(value) or value < 0:
            raise UserError(f"{flag}: must be a time >= 0 s from the start of the drive, got {value}")
        out.append(round(value * 1e9))
    lo, hi = out
    if lo is not None and hi is not None and hi < lo:
        raise UserError(f"--from/--to: the range ends ({t_to_s:g} s) before it starts ({t_from_s:g} s)")
    return lo, hi


def check_output_file(path: Path, *, force: bool) -> None:
    """Refuse (a UserError) to write over a folder, or over an existing file without ``force``."""
    if path.is_dir():
        raise UserError(f"--out: {path}: is a folder; give a file name")
    if path.exists() and not force:
        raise UserError(f"--out: {path}: exists; use --force to replace it")


def overlays_for(drive: Drive, args: argparse.Namespace) -> Overlays:
    """The overlays of ``drive`` with the ``--dataset``/``--run``/``--min-score`` of ``args``."""
    dataset = open_dataset(args.dataset) if getattr(args, "dataset", None) else None
    return Overlays(drive, dataset=dataset, run=getattr(args, "run", None),
                    model_min_score=getattr(args, "min_score", MODEL_MIN_SCORE))
