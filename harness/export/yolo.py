"""``rvd export DATASET --format yolo --out DIR [--labels truth|auto]``: the dataset in the Ultralytics YOLO layout.

::

    DIR/
      images/{split}/{image_id:06d}.png     the dataset image, RGB PNG
      labels/{split}/{image_id:06d}.txt     one line per object: ``class cx cy w h``, normalised to [0, 1]
      radar/{split}/{image_id:06d}.npy      the radar channels, (H, W, 2) uint8, lossless (beside, not read by YOLO)
      data.yaml                             ``train: images/train``, ``val: images/val``, ``test: images/test``,
                                            ``nc``, ``names`` (0 vehicle, 1 pedestrian_cyclist)
      README.md                             the dataset card
      manifest.json                         written last

Ultralytics finds each image's label file by replacing ``images`` with ``labels`` in its path. ``class`` is
the dataset's category id - 1 (YOLO counts from 0); ``cx cy w h`` are the box's centre and size over the
image's width and height, written with Python's shortest round-trip repr. ``data.yaml`` has no ``path``
key on purpose: without one, Ultralytics takes the folder holding ``data.yaml`` as the root (a relative
``path`` would be read against its own datasets folder, an absolute one would tie the export to this
machine), so the folder can be moved.

What YOLO cannot say: **ignore regions**. A truth box no person could see (``perceivable`` false) is left
out of the label file (it is not an object to learn), so a detector that finds one is counted as a false
positive by YOLO's own validation; the COCO export (``iscrowd = 1``) and ``rvd evaluate`` treat them as
ignore regions instead. Automatic labels' scores are not written (YOLO labels have none).
"""

from __future__ import annotations

from pathlib import Path

from harness.export.coco import image_name
from harness.export.frames import ExportSummary, check_labels, is_ignore, split_frames, warn_empty_splits
from rvd.dataset import SPLITS, Dataset
from rvd.dataset_card import dataset_card
from rvd.drive import npy_bytes, png_bytes
from rvd.manifest import MANIFEST, FolderKind, FolderWriter

YOLO_KIND = FolderKind("rvd-yolo", 1, "YOLO export", {1: "the first layout"},
                       fix_old="export the dataset again (rvd export DATASET --format yolo --force)",
                       entries=frozenset({MANIFEST, "images", "labels", "radar", "data.yaml", "README.md"}))


def yolo_line(bbox_xywh: list[float], category_id: int, width_px: int, height_px: int) -> str:
    """``class cx cy w h`` of a COCO box (x, y, w, h in pixels) in an image of ``width_px`` x ``height_px``."""
    x, y, w, h = (float(v) for v in bbox_xywh)
    values = ((x + w / 2) / width_px, (y + h / 2) / height_px, w / width_px, h / height_px)
    return f"{int(category_id) - 1} " + " ".join(repr(v) for v in values)


def data_yaml(names: list[str]) -> str:
    """Ultralytics' dataset file (module docstring: no ``path`` key, so the export's folder is the root)."""
    lines = ["# rvd export --format yolo (docs/export.md). No 'path' key: Ultralytics then takes this file's",
             "# folder as the dataset root, so the folder can be moved.",
             "train: images/train", "val: images/val", "test: images/test", f"nc: {len(names)}", "names:"]
    lines += [f"  {k}: {name}" for k, name in enumerate(names)]
    return "\n".join(lines) + "\n"


def export_yolo(dataset: Dataset, out: str | Path, *, labels: str = "truth", force: bool = False) -> ExportSummary:
    """Write ``dataset`` in the Ultralytics layout at ``out`` (module docstring)."""
    check_labels(dataset, labels)
    classes = sorted(dataset.classes, key=lambda c: int(c["id"]))
    frames, boxes = dict.fromkeys(SPLITS, 0), dict.fromkeys(SPLITS, 0)
    with FolderWriter(out, YOLO_KIND, force=force) as writer:  # the output is checked first, then the warnings
        warn_empty_splits(dataset, "images/{split}/ will be empty")
        for split in SPLITS:
            (writer.partial / "images" / split).mkdir(parents=True, exist_ok=True)
            (writer.partial / "labels" / split).mkdir(parents=True, exist_ok=True)
            for f in split_frames(dataset, split, labels):
                name = image_name(f.image_id)
                lines = [yolo_line(a["bbox"], a["category_id"], dataset.width_px, dataset.height_px)
                         for a in f.annotations if not is_ignore(a, labels)]
                writer.put(f"images/{split}/{name}.png", png_bytes(f.rgb))
                writer.put(f"labels/{split}/{name}.txt", "".join(f"{ln}\n" for ln in lines).encode())
                writer.put(f"radar/{split}/{name}.npy", npy_bytes(f.radar))
                frames[split] += 1
                boxes[split] += len(lines)
        writer.put("data.yaml", data_yaml([str(c["name"]) for c in classes]).encode())
        writer.put("README.md", dataset_card(dataset, export={"format": "yolo", "labels": labels, "frames": frames,
                                                               "boxes": boxes}).encode())
        writer.close({"labels": labels, "frames": frames, "dataset": dataset.path.name})
    return ExportSummary(Path(out), frames, boxes, labels)
