"""``rvd export DATASET --format coco --out DIR [--labels truth|auto]``: the dataset as COCO detection data.

::

    DIR/
      images/{split}/{image_id:06d}.png        the dataset image (camera A cropped and downscaled), RGB PNG
      radar/{split}/{image_id:06d}.npy         its radar channels, (H, W, 2) uint8, lossless (.npy)
      annotations/instances_{split}.json       COCO: info, licenses, images, annotations, categories
      README.md                                the dataset card (rvd.dataset_card)
      manifest.json                            written last (rvd.manifest): every file's size and sha256

The annotation files are what pycocotools (``COCO(path)``, ``COCOeval``) and the frameworks that read COCO
(mmdetection, detectron2, YOLOX, ...) load as they are, with the images folder of the split as their image
prefix: ``images`` entries are ``{"id", "file_name": "000042.png", "width", "height"}`` plus rvd's
``radar_file`` (relative to DIR), ``drive``, ``frame_index`` and ``t_ns``; the image ids are the dataset's
(unique across splits, so the results of a detector on these images can be given back to ``rvd evaluate
DATASET --detections NAME=FILE`` and ``rvd stress`` as they are).

``annotations`` entries are ``{"id", "image_id", "category_id", "bbox": [x, y, w, h], "area",
"iscrowd", "segmentation"}`` with the box in pixels of the image (continuous, as in the dataset) and its
rectangle as the polygon. With ``--labels truth``, a truth box no person could see (``perceivable``
false: too small, too hazy or hidden for a human, docs/cameras.md) is an ignore region, ``iscrowd = 1``:
COCOeval neither rewards nor penalises a detection of it; the truth's ``actor_class``, ``depth_m``,
``visibility``, ``truncation`` and ``perceivable`` are kept as extra fields. With ``--labels auto``, the
automatic labels with their ``score`` (an extra field) and ``source`` camera. ``categories``: 1
``vehicle``, 2 ``pedestrian_cyclist`` (the dataset's). ``info`` holds the dataset's identity (name,
manifest sha256, format version), the label source and the radar channels' encoding.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from harness.export.frames import ExportSummary, check_labels, dataset_info, is_ignore, split_frames, warn_empty_splits
from rvd.boxes import xywh_to_xyxy
from rvd.dataset import SPLITS, Dataset
from rvd.dataset_card import dataset_card
from rvd.drive import npy_bytes, png_bytes
from rvd.manifest import MANIFEST, FolderKind, FolderWriter, json_bytes

COCO_KIND = FolderKind("rvd-coco", 1, "COCO export", {1: "the first layout"},
                       fix_old="export the dataset again (rvd export DATASET --format coco --force)",
                       entries=frozenset({MANIFEST, "images", "radar", "annotations", "README.md"}))
#: Truth fields kept on each COCO annotation (beside COCO's own).
TRUTH_EXTRAS = ("actor_id", "actor_class", "depth_m", "visibility", "truncation", "perceivable")


def image_name(image_id: int) -> str:
    return f"{image_id:06d}"


def coco_annotation(a: Mapping[str, Any], ann_id: int, labels: str) -> dict[str, Any]:
    """One COCO annotation of a dataset annotation (module docstring)."""
    x, y, w, h = (float(v) for v in a["bbox"])
    x1, y1, x2, y2 = (float(v) for v in xywh_to_xyxy([[x, y, w, h]])[0])
    out: dict[str, Any] = {"id": ann_id, "image_id": int(a["image_id"]), "category_id": int(a["category_id"]),
                           "bbox": [x, y, w, h], "area": w * h, "iscrowd": 1 if is_ignore(a, labels) else 0,
                           "segmentation": [[x1, y1, x2, y1, x2, y2, x1, y2]]}
    extras = TRUTH_EXTRAS if labels == "truth" else ("score", "source")
    out.update({k: a[k] for k in extras if k in a})
    return out


def export_coco(dataset: Dataset, out: str | Path, *, labels: str = "truth", force: bool = False) -> ExportSummary:
    """Write ``dataset`` as COCO at ``out`` (module docstring)."""
    check_labels(dataset, labels)
    info = {"description": f"rvd dataset {dataset.path.name} ({labels} labels)", "version": "1",
            **dataset_info(dataset, labels)}
    categories = [{"id": int(c["id"]), "name": str(c["name"]), "supercategory": "road_user"} for c in dataset.classes]
    frames, boxes = dict.fromkeys(SPLITS, 0), dict.fromkeys(SPLITS, 0)
    ann_id = 0
    with FolderWriter(out, COCO_KIND, force=force) as writer:  # the output is checked first, then the warnings
        warn_empty_splits(dataset, "annotations/instances_{split}.json will hold no image")
        for split in SPLITS:
            images, annotations = [], []
            for f in split_frames(dataset, split, labels):
                name = image_name(f.image_id)
                writer.put(f"images/{split}/{name}.png", png_bytes(f.rgb))
                writer.put(f"radar/{split}/{name}.npy", npy_bytes(f.radar))
                images.append({"id": f.image_id, "file_name": f"{name}.png", "width": dataset.width_px,
                               "height": dataset.height_px, "radar_file": f"radar/{split}/{name}.npy",
                               "drive": f.record["drive"], "frame_index": int(f.record["frame_index"]),
                               "t_ns": int(f.record["t_ns"])})
                for a in f.annotations:
                    ann_id += 1
                    annotations.append(coco_annotation(a, ann_id, labels))
                frames[split] += 1
                boxes[split] += len(f.annotations)
            writer.put(f"annotations/instances_{split}.json", json_bytes({
                "info": {**info, "split": split}, "licenses": [], "images": images, "annotations": annotations,
                "categories": categories}))
        writer.put("README.md", dataset_card(dataset, export={"format": "coco", "labels": labels, "frames": frames,
                                                               "boxes": boxes}).encode())
        writer.close({"labels": labels, "frames": frames, "dataset": dataset.path.name})
    return ExportSummary(Path(out), frames, boxes, labels)
