"""Dataset export throughput per format (KITTI, COCO, YOLO, WebDataset) against reading the dataset's arrays alone.

    python benchmarks/bench_dataset_export.py [--scenario ci-tiny] [--seconds 6] [--repeat 3] [--dataset DIR]

Makes a drive and its dataset (or uses ``--dataset``, its drives beside it for KITTI), then times, best of
``--repeat``: the bare baseline, every frame's RGB and radar arrays read from the dataset's memory maps in
dataset order (what any export must do), and each export into a fresh folder. Prints frames per second and
each export's time over the baseline's (its cost beyond reading: PNG encoding, label files, hashing for
the manifest, the card).

Measured 2026-12-22 (docs/export.md): ci-tiny 6 s, 12 frames of 320 x 128: reading 55600 frames/s; KITTI 106,
COCO 119, YOLO 149, WebDataset 166 frames/s; 60 frames of 640 x 256: 11200; 50, 56, 60, 60 (PNG encoding
is most of it).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_eval import best_of  # noqa: E402

from harness.export.coco import export_coco  # noqa: E402
from harness.export.kitti import export_kitti  # noqa: E402
from harness.export.webdataset import export_webdataset  # noqa: E402
from harness.export.yolo import export_yolo  # noqa: E402
from rvd.dataset import SPLITS, Dataset, open_dataset  # noqa: E402


def _read_arrays(ds: Dataset) -> int:
    n = 0
    for split in SPLITS:
        if ds.manifest["splits"].get(split):
            sp = ds.split(split)
            for i in range(len(sp)):
                sp.rgb[i].copy()
                sp.radar[i].copy()
                n += 1
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="ci-tiny")
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dataset", type=Path, help="use this dataset instead of making one")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        dataset = args.dataset
        if dataset is None:
            from rvd.cli import main as rvd

            dataset = root / "dataset"
            if rvd(["simulate", args.scenario, "--out", str(root / "drives" / "d"), "--seconds", str(args.seconds),
                    "--quiet"]) or rvd(["label", str(root / "drives" / "d"), "--out", str(dataset), "--quiet"]):
                raise SystemExit("simulate or label failed")
        ds = open_dataset(dataset)
        n = _read_arrays(ds)
        bare = best_of(args.repeat, lambda: _read_arrays(ds))

        def run(fn, name: str) -> float:
            def once() -> None:
                out = root / name
                if out.exists():
                    shutil.rmtree(out)
                fn(ds, out)
            return best_of(args.repeat, once)

        times = {
            "kitti": run(export_kitti, "kitti"),
            "coco": run(export_coco, "coco"),
            "yolo": run(export_yolo, "yolo"),
            "webdataset": run(export_webdataset, "webdataset"),
        }
    print(f"dataset export: {n} frames of {ds.width_px}x{ds.height_px} ({ds.path.name}), best of {args.repeat}")
    print(f"  read the arrays (bare)  {n / bare:9.1f} frames/s")
    for name, t in times.items():
        print(f"  export {name:<16s} {n / t:9.1f} frames/s   ratio {t / bare:7.1f} of the bare read")


if __name__ == "__main__":
    main()
