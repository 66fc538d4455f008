"""What the dataset exporters share: the frames of a split with their boxes, the label source, the checks.

Each exporter (:mod:`harness.export.coco`, :mod:`harness.export.yolo`, :mod:`harness.export.webdataset`,
:mod:`harness.export.kitti`) writes a dataset's splits in another framework's layout through
``OUT.partial/`` with a manifest last (:class:`rvd.manifest.FolderWriter`), so an export that fails leaves
nothing that looks complete. Labels come from the dataset's truth (``"truth"``, the default: the boxes of
what is really there, with ``perceivable`` marking what a person could see) or its automatic labels
(``"auto"``, what ``rvd train`` trains on, with their scores).
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rvd.atomic import read_json
from rvd.dataset import SPLITS, Dataset
from rvd.errors import UserError
from rvd.manifest import MANIFEST
from rvd.storage import shown

LABEL_SOURCES: tuple[str, ...] = ("truth", "auto")


@dataclass(frozen=True)
class ExportSummary:
    """What a dataset export wrote: ``path``, frames per split, boxes (label lines) per split, the label source."""

    path: Path
    frames: dict[str, int]
    boxes: dict[str, int]
    labels: str


@dataclass(frozen=True)
class ExportFrame:
    """One dataset frame to export: its split, row, frame record (image id, drive, frame index, time), the
    images, and its annotations from the label source (COCO dicts; ``bbox`` x, y, w, h in dataset pixels)."""

    split: str
    index: int
    record: Mapping[str, Any]
    rgb: np.ndarray
    radar: np.ndarray
    annotations: list[dict[str, Any]]

    @property
    def image_id(self) -> int:
        return int(self.record["image_id"])


def check_labels(dataset: Dataset, labels: str) -> None:
    """A label source the dataset has (one line otherwise)."""
    if labels not in LABEL_SOURCES:
        raise UserError(f"--labels: must be one of {', '.join(LABEL_SOURCES)}, got {labels!r}")
    if labels == "truth" and not all(d.get("has_truth") for d in dataset.manifest.get("drives", [])):
        raise UserError(f"{dataset.path}: --labels truth: the dataset was labelled from drives without truth "
                        "(use --labels auto)")


def warn_empty_splits(dataset: Dataset, what: str) -> list[str]:
    """One line on stderr per empty split (``what``: where it shows in the export); the empty splits."""
    empty = [s for s in SPLITS if not dataset.manifest["splits"].get(s)]
    for split in empty:
        print(f"rvd export: {shown(dataset.path)}: split {split} is empty: {what.format(split=split)}", file=sys.stderr)
    return empty


def annotations_by_image(dataset: Dataset, split: str, labels: str) -> dict[int, list[dict[str, Any]]]:
    path = dataset.truth_path(split) if labels == "truth" else dataset.labels_path(split)
    out: dict[int, list[dict[str, Any]]] = {}
    for a in read_json(path).get("annotations", []):
        out.setdefault(int(a["image_id"]), []).append(a)
    return out


def split_frames(dataset: Dataset, split: str, labels: str) -> Iterator[ExportFrame]:
    """The frames of ``split`` in dataset order, one at a time (the arrays are memory-mapped: a frame is read
    when it is yielded, never the whole split)."""
    if not dataset.manifest["splits"].get(split):
        return
    sp = dataset.split(split)
    by_image = annotations_by_image(dataset, split, labels)
    for i in range(len(sp)):
        record = sp.frames[i]
        yield ExportFrame(split, i, record, np.ascontiguousarray(sp.rgb[i]), np.ascontiguousarray(sp.radar[i]),
                          by_image.get(int(record["image_id"]), []))


def is_ignore(annotation: Mapping[str, Any], labels: str) -> bool:
    """A truth box no person could see (``perceivable`` false): an ignore region, not an object."""
    return labels == "truth" and annotation.get("perceivable") is False


def dataset_info(dataset: Dataset, labels: str) -> dict[str, Any]:
    """The dataset's identity for an export's own metadata: its name, manifest sha256, format version, classes."""
    digest = hashlib.sha256((dataset.path / MANIFEST).read_bytes()).hexdigest()
    return {"dataset": dataset.path.name, "dataset_manifest_sha256": digest,
            "dataset_version": dataset.manifest.get("version"), "labels": labels,
            "classes": [{"id": int(c["id"]), "name": str(c["name"])} for c in dataset.classes],
            "image_size": {"width_px": dataset.width_px, "height_px": dataset.height_px},
            "radar_channels": "per image (H, W, 2) uint8 .npy: channel 0 range (1 + round(254 min(r, 200) / 200), "
                              "0 = no target), channel 1 range rate (127 = 0 m/s, 3.175 per m/s); "
                              "docs/dataset-format.md"}
