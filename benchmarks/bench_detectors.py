"""The detector interface's own cost: a detector through rvd.detectors against its function called directly.

    python benchmarks/bench_detectors.py [--seconds 6] [--scenario ci-tiny] [--upsample 1.0] [--repeat 3]
        [--dataset DIR --drives DIR]

Makes a short drive and its dataset (or uses ``--dataset``, whose drives it finds through the dataset),
then times, over every frame of every split:

* **bare (camera A)**: each dataset frame's camera A image read from the drive and given to OpenCV's HOG
  people detector's own function (``HogPeopleDetector.detect_image``): what a user's loop would do;
* **in-process (camera A)**: the same detector through the interface (``PythonSystem(...).results``:
  batches of full frames, boxes to the dataset's frame and classes, COCO results checked): its ratio to
  the bare loop is the interface's cost (aim <= 1.1);
* **bare (crop)** and **in-process (crop)**: a detector that costs nothing (it returns no box) on the
  dataset's own arrays, directly and through the interface: the interface's fixed cost per frame in ms;
* **command (crop)** and **command (camera A)**: ``--detector-cmd`` with a program that reads the manifest
  and writes no result: the route's overhead per frame (writing the images as PNG, the manifest, starting
  the process), in ms.

Each timing is the best of ``--repeat`` runs (``time.perf_counter``).

Measured 2026-12-22 on the 2-core machine (docs/detectors.md, "Cost"): ci-tiny 6 s (12 frames, camera A
640 x 480): HOG bare 66.1 ms/frame, through the interface ratio 1.024; fixed cost 0.10 ms/frame; command
route overhead 7.3 ms/frame (crop), 37.6 ms/frame (camera A). The HOG stress dataset (60 frames, camera A
1280 x 960, ``--dataset``): ratio 0.987, fixed cost 0.07 ms/frame, command route 15.4 / 140 ms/frame.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_eval import best_of  # noqa: E402

from rvd.dataset import SPLITS, open_dataset  # noqa: E402
from rvd.detectors import Detections, PythonSystem  # noqa: E402
from rvd.detectors.command import CommandSystem  # noqa: E402
from rvd.detectors.opencv_hog import people_detector  # noqa: E402
from rvd.detectors.running import DatasetDrives, frame_refs  # noqa: E402

_EMPTY_CMD = ("import json, sys; json.load(open(sys.argv[1] + '/manifest.json')); "
              "open(sys.argv[2], 'w').write('[]')")


class Nothing:
    """A detector that returns no box: the interface's fixed cost alone."""

    name = "nothing"
    input = "crop"
    batch_size = 8

    def detect(self, batch: Any) -> list[Detections]:
        return [Detections.empty() for _ in range(len(batch))]


def _make(seconds: float, scenario: str, folder: Path) -> Path:
    from rvd.cli import main

    drive, dataset = folder / "drives" / "bench", folder / "dataset"
    if main(["simulate", scenario, "--out", str(drive), "--seconds", str(seconds), "--quiet"]) != 0:
        raise SystemExit("simulate failed")
    if main(["label", str(drive), "--out", str(dataset), "--quiet"]) != 0:
        raise SystemExit("label failed")
    return dataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--scenario", default="ci-tiny")
    ap.add_argument("--upsample", type=float, default=1.0, help="HOG's upsampling factor")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dataset", type=Path, help="use this dataset (its drives beside it) instead of making one")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        dataset = args.dataset or _make(args.seconds, args.scenario, Path(tmp))
        ds = open_dataset(dataset)
        refs = frame_refs(ds, SPLITS)
        n = len(refs)
        hog = people_detector(upsample=args.upsample)
        drives = DatasetDrives(ds)

        def bare_a() -> None:
            for ref in refs:
                d = drives.drive(ref.drive)
                hog.detect_image(d.frame(d.rig.camera_a.name, ref.frame_index))

        def bare_crop() -> None:
            for split in SPLITS:
                if ds.manifest["splits"].get(split):
                    sp = ds.split(split)
                    for i in range(len(sp)):
                        Nothing().detect([sp.rgb[i]])

        t_bare_a = best_of(args.repeat, bare_a)
        t_if_a = best_of(args.repeat, lambda: PythonSystem(hog).results(ds, SPLITS))
        t_bare_c = best_of(args.repeat, bare_crop)
        t_if_c = best_of(args.repeat, lambda: PythonSystem(Nothing()).results(ds, SPLITS))
        cmd = f"{sys.executable} -c \"{_EMPTY_CMD}\" {{images}} {{out}}"
        work = Path(tmp) / "work"
        t_cmd_c = best_of(args.repeat,
                          lambda: CommandSystem(cmd, input_kind="crop").results(ds, SPLITS, work_dir=work))
        t_cmd_a = best_of(args.repeat,
                          lambda: CommandSystem(cmd, input_kind="camera_a").results(ds, SPLITS, work_dir=work))
    a = ds.settings.get("camera_a_size_px", ["?", "?"])
    source = f"dataset {args.dataset.name}" if args.dataset else f"{args.scenario} ({args.seconds:g} s)"
    print(f"detector interface: {n} frames of {source}, camera A {a[0]}x{a[1]}, "
          f"dataset {ds.width_px}x{ds.height_px}; best of {args.repeat}")
    print(f"  HOG (upsample {args.upsample:g}) on camera A: bare {n / t_bare_a:7.2f} frames/s "
          f"({1e3 * t_bare_a / n:.1f} ms/frame); in-process {n / t_if_a:7.2f} frames/s; "
          f"ratio {t_if_a / t_bare_a:.3f} (aim <= 1.1)")
    print(f"  a detector that costs nothing, on the crop: bare {1e3 * t_bare_c / n:.3f} ms/frame; in-process "
          f"{1e3 * t_if_c / n:.3f} ms/frame: the interface's fixed cost {1e3 * (t_if_c - t_bare_c) / n:.3f} ms/frame")
    print(f"  command route (a program that writes no result): crop {1e3 * t_cmd_c / n:.1f} ms/frame, camera A "
          f"{1e3 * t_cmd_a / n:.1f} ms/frame of overhead (PNG files, manifest, process start)")


if __name__ == "__main__":
    main()
