"""A toy detector with known answers: the truth's boxes moved by ``k`` pixels right and down, score 1 - i/1000.

Three ways in, as docs/detectors.md gives them:

* in-process: ``--detector tests.toy_detector:shifted_truth --detector-arg dataset=DS --detector-arg k=2``
  (input ``crop``), or ``tests.toy_detector:camera_a_truth`` (input ``camera_a``: the drive's own truth
  boxes of camera A's full frame, moved by ``k`` full-frame pixels);
* a command: ``python tests/toy_detector.py {images} {out} DS K`` reads the input manifest and writes COCO
  results for the crop images it names;
* a file: :func:`shifted_results` gives the same results for ``--detections NAME=FILE``.

A 2-px move of both corners keeps IoU >= 0.5 for boxes taller and wider than about 14 px and drops it below
0.5 for boxes under 4 px: the recall by box height the tests check comes from that closed form.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np


def _truth_by_image(dataset: str | Path) -> dict[int, list[dict[str, Any]]]:
    out: dict[int, list[dict[str, Any]]] = {}
    for split in ("train", "val", "test"):
        coco = json.loads((Path(dataset) / "truth" / f"{split}.json").read_text())
        for img in coco["images"]:
            out.setdefault(int(img["id"]), [])
        for a in coco["annotations"]:
            out[int(a["image_id"])].append(a)
    return out


def shifted_results(dataset: str | Path, k: float = 2.0) -> list[dict[str, Any]]:
    """COCO results: every truth box of the dataset moved by ``k`` px right and down."""
    out = []
    for image_id, anns in sorted(_truth_by_image(dataset).items()):
        for i, a in enumerate(anns):
            x, y, w, h = a["bbox"]
            out.append({"image_id": image_id, "category_id": a["category_id"], "bbox": [x + k, y + k, w, h],
                        "score": 1.0 - i / 1000})
    return out


class ShiftedTruth:
    """In-process, input ``crop``."""

    input = "crop"
    batch_size = 5

    def __init__(self, dataset: str, k: float) -> None:
        self.name = "toy-shift"
        self.k = float(k)
        self.truth = _truth_by_image(dataset)
        self.trained_on: list[dict[str, Any]] = []

    def detect(self, batch: Any) -> list[Any]:
        from rvd.detectors import Detections

        out = []
        for image_id in batch.image_ids:
            anns = self.truth.get(int(image_id), [])
            b = np.array([a["bbox"] for a in anns], dtype=np.float64).reshape(-1, 4)
            xyxy = np.stack([b[:, 0] + self.k, b[:, 1] + self.k, b[:, 0] + b[:, 2] + self.k,
                             b[:, 1] + b[:, 3] + self.k], axis=1)
            out.append(Detections(xyxy, [1.0 - i / 1000 for i in range(len(anns))],
                                  [int(a["category_id"]) for a in anns]))
        return out


def shifted_truth(dataset: str, k: float = 2.0) -> ShiftedTruth:
    return ShiftedTruth(dataset, k)


class CameraATruth:
    """In-process, input ``camera_a``: the drive's truth boxes of camera A's full frame (every visible actor)."""

    input = "camera_a"
    classes = {1: "vehicle", 2: "pedestrian_cyclist"}  # noqa: RUF012 (a test double)

    def __init__(self, k: float = 0.0) -> None:
        self.name = "toy-camera-a"
        self.k = float(k)

    def detect(self, batch: Any) -> list[Any]:
        from rvd.detectors import Detections

        out = []
        drives: dict[str, Any] = {}
        for ref in batch.frames:
            if ref.drive not in drives:
                drives[ref.drive] = _drive_truth(batch, ref)
            t = drives[ref.drive].for_frame(ref.frame_index)
            boxes = np.asarray(t["boxes_xyxy_px"], dtype=np.float64) + self.k
            out.append(Detections(boxes, np.ones(len(boxes)), np.asarray(t["class_id"])))
        return out


def _drive_truth(batch: Any, ref: Any) -> Any:
    """The camera truth of the batch's drive (the test gives the drives' folder through an environment variable)."""
    import os

    from rvd.drive import open_drive

    d = open_drive(Path(os.environ["TOY_DRIVES"]) / ref.drive)
    return d.truth_camera(d.rig.camera_a.name)


def camera_a_truth(k: float = 0.0) -> CameraATruth:
    return CameraATruth(k)


def main(argv: list[str]) -> int:
    """The command route: ``toy_detector.py IMAGES OUT DATASET K``."""
    images, out, dataset, k = Path(argv[0]), Path(argv[1]), argv[2], float(argv[3])
    manifest = json.loads((images / "manifest.json").read_text())
    wanted = {int(e["id"]) for e in manifest["images"]}
    results = [r for r in shifted_results(dataset, k) if r["image_id"] in wanted]
    if len(argv) > 4 and argv[4] == "bad-image":
        results.append({"image_id": 987654, "category_id": 1, "bbox": [1, 1, 5, 5], "score": 0.5})
    if len(argv) > 4 and argv[4] == "bad-class":
        results.append({"image_id": min(wanted), "category_id": 7, "bbox": [1, 1, 5, 5], "score": 0.5})
    if len(argv) > 4 and argv[4] == "fail":
        print("toy: the model file is missing", file=sys.stderr)
        return 3
    out.write_text(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
