"""``rvd label-quality DATASET``: the paper's Table I (label quality) with its PR curves (Fig. 6).

Prints the table, writes it as JSON and saves the precision-recall curves as PNG (one figure per
class, three panels: wide vs truth, combined vs truth, wide vs combined labels). An output folder that
cannot be written is one line ``PATH: REASON``, exit status 1 (:class:`rvd.errors.OutputError`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rvd.atomic import make_folder
from rvd.dataset import open_dataset
from rvd.labelling.quality import format_quality, label_quality, write_quality


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "label-quality", help="AP of the automatic labels against the truth (paper Table I)",
        description="VOC2012 AP at IoU 0.5, overall and by size, of (a) the wide camera's detections and "
                    "(b) the combined detections against the dataset's truth, and (c) the wide camera's "
                    "detections against the combined labels.")
    p.add_argument("dataset", metavar="DATASET", help="a dataset written by `rvd label`")
    p.add_argument("--split", default="test", choices=("train", "val", "test", "all"),
                   help="which split to score (the paper uses the test set)")
    p.add_argument("--out", metavar="DIR", help="where to write label_quality.json and the PNGs "
                                                "(default: DATASET/label_quality)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    ds = open_dataset(args.dataset)
    result = label_quality(ds, args.split)
    out = Path(args.out) if args.out else ds.path / "label_quality"
    paths = write_quality(result, make_folder(out))
    print(format_quality(result))
    for name, p in paths.items():
        print(f"wrote {p}" + ("" if name == "json" else f"  (precision-recall, {name})"))
    return 0
