"""Run a detector over a dataset's frames and bring its boxes into the dataset's frame and classes.

The harness's side of the interface (:mod:`rvd.detectors.interface`, docs/detectors.md):

1. **Batches.** The frames of the splits asked for, in dataset order (train, val, test; frame order in
   each), ``batch_size`` at a time. ``"crop"``: the dataset's own arrays. ``"camera_a"`` / ``"camera_b"`` /
   ``"cameras"``: the drives the frames were made from (found relative to the dataset,
   :meth:`rvd.dataset.Dataset.drive_path`), camera A's frame ``frame_index`` and camera B's rendered frame
   nearest in time within the labelling's ``max_ab_offset_ns``, with the drive's calibration.
2. **Boxes to the dataset's pixels.** A crop box is kept as it is. A box in A's full image goes through
   the dataset's crop: ``(u, v - crop_top) / downscale`` (docs/dataset-format.md). A box in B's image is
   first moved into A's with the labelling's transfer, ``x_A = K_A R_AB K_B^-1 x_B`` (the box around the
   four transferred corners, :func:`rvd.geometry.transfer_boxes`), then cropped the same way. Every box
   is then clipped to the dataset image; one with no area left (wholly in the cropped sky or bonnet rows)
   is dropped and counted.
3. **Classes.** The detector's labels through its ``classes`` mapping to the dataset's class names (or,
   without one, labels that are the dataset's class names or category ids); a label the mapping does not
   cover is dropped and counted (a people detector's other classes, say). A label that names no class of
   the dataset is an error.
4. **Results.** COCO results (``image_id``, ``category_id``, ``bbox`` [x, y, w, h] rounded to 1e-3 px,
   ``score``) exactly as :func:`rvd.evaluation.coco.results_to_json` writes them: the same numbers
   whichever of the three routes (in-process, command, file) a detector took.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvd import boxes as bx
from rvd.calibration import Rig
from rvd.dataset import SPLITS, Dataset
from rvd.detectors.interface import (
    DEFAULT_BATCH,
    CheckedDetections,
    CropBatch,
    FrameRef,
    FramesBatch,
    check_detections,
)
from rvd.drive import Drive, open_drive
from rvd.errors import DataError, UserError
from rvd.evaluation.coco import results_to_json
from rvd.frame_selection import nearest_index
from rvd.progress import progress

#: The labelling's default A-B offset (ns), for a dataset whose settings do not record it.
_DEFAULT_AB_OFFSET_NS = 1_000_000


@dataclass
class RunCounts:
    """What happened to a detector's boxes: returned, left out by class, left out outside the image, kept;
    frames run and seconds spent in ``detect`` (for the interface's own cost)."""

    boxes: int = 0
    unmapped_class: int = 0
    outside_image: int = 0
    kept: int = 0
    frames: int = 0
    detect_s: float = 0.0
    unmapped_labels: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"boxes": self.boxes, "kept": self.kept, "left_out_class": self.unmapped_class,
                "left_out_outside_image": self.outside_image, "frames": self.frames,
                "unmapped_labels": dict(sorted(self.unmapped_labels.items()))}


def frame_refs(ds: Dataset, splits: Sequence[str] = SPLITS) -> list[FrameRef]:
    """Every frame of ``splits`` (dataset order), as :class:`FrameRef`."""
    refs: list[FrameRef] = []
    for split in splits:
        if not ds.manifest["splits"].get(split):
            continue
        for f in ds.split(split).frames:
            refs.append(FrameRef(int(f["image_id"]), str(f["drive"]), int(f["frame_index"]), int(f["t_ns"])))
    return refs


def crop_batches(ds: Dataset, splits: Sequence[str], batch_size: int) -> Iterator[CropBatch]:
    """The dataset's own images and radar channels, ``batch_size`` frames at a time."""
    for split in splits:
        n = int(ds.manifest["splits"].get(split) or 0)
        if not n:
            continue
        sp = ds.split(split)
        for start in range(0, n, batch_size):
            stop = min(n, start + batch_size)
            refs = tuple(FrameRef(int(f["image_id"]), str(f["drive"]), int(f["frame_index"]), int(f["t_ns"]))
                         for f in sp.frames[start:stop])
            yield CropBatch(refs, np.asarray(sp.rgb[start:stop]), np.asarray(sp.radar[start:stop]))


class DatasetDrives:
    """The drives of a dataset, opened on first use, found relative to the dataset; camera B's frame for each
    of camera A's (the rendered B frame nearest in time, within the labelling's A-B offset)."""

    def __init__(self, ds: Dataset) -> None:
        self.ds = ds
        self._by_name = {str(info.get("name")): k for k, info in enumerate(ds.manifest.get("drives", []))}
        self._open: dict[str, Drive] = {}
        self._b_times: dict[str, tuple[NDArray[np.int64], NDArray[np.int64]]] = {}
        self.max_ab_offset_ns = int(ds.settings.get("max_ab_offset_ns", _DEFAULT_AB_OFFSET_NS))

    def drive(self, name: str) -> Drive:
        if name not in self._open:
            k = self._by_name.get(name)
            if k is None:
                raise DataError(f"{self.ds.path / 'manifest.json'}: drives: no drive named {name!r} "
                                "(frames.json names it)")
            path = self.ds.drive_path(k)
            if not path.is_dir():
                raise DataError(f"{self.ds.path / 'manifest.json'}: drives[{k}].path: drive {name!r} not found at "
                                f"{path}: a detector that sees the camera frames needs the drives beside the dataset")
            self._open[name] = open_drive(path)
        return self._open[name]

    def b_frame(self, ref: FrameRef) -> int:
        """Camera B's rendered frame nearest in time to ``ref``'s A frame, or -1 (none within the offset)."""
        d = self.drive(ref.drive)
        b = d.rig.camera_b.name
        if ref.drive not in self._b_times:
            rendered = d.rendered_frames(b)
            self._b_times[ref.drive] = (rendered, d.camera_timestamps_ns(b)[rendered])
        rendered, t = self._b_times[ref.drive]
        if rendered.size == 0:
            return -1
        k = int(nearest_index(t, np.array([ref.t_ns], dtype=np.int64))[0])
        return int(rendered[k]) if abs(int(t[k]) - ref.t_ns) <= self.max_ab_offset_ns else -1


def frames_batches(ds: Dataset, splits: Sequence[str], batch_size: int, kind: str,
                   drives: DatasetDrives | None = None) -> Iterator[FramesBatch]:
    """The full camera frames of ``kind`` ("camera_a", "camera_b" or "cameras") behind the dataset's frames."""
    drives = drives or DatasetDrives(ds)
    refs = frame_refs(ds, splits)
    want_a, want_b = kind in ("camera_a", "cameras"), kind in ("camera_b", "cameras")
    for start in range(0, len(refs), batch_size):
        chunk = refs[start:start + batch_size]
        a_images, b_images, b_index, rigs = [], [], [], []
        for ref in chunk:
            d = drives.drive(ref.drive)
            a_images.append(d.frame(d.rig.camera_a.name, ref.frame_index) if want_a else None)
            j = drives.b_frame(ref) if want_b else -1
            b_images.append(d.frame(d.rig.camera_b.name, j) if j >= 0 else None)
            b_index.append(j)
            rigs.append(d.rig)
        yield FramesBatch(tuple(chunk), tuple(a_images), tuple(b_images), tuple(b_index), tuple(rigs))


@dataclass(frozen=True)
class DatasetFrame:
    """The dataset's image: its size and the crop that made it from camera A's full image."""

    width_px: int
    height_px: int
    crop_top_px: float
    downscale: float

    @staticmethod
    def of(ds: Dataset) -> DatasetFrame:
        s = ds.settings
        top = s.get("crop_rows_px", [0, ds.height_px])[0]
        return DatasetFrame(ds.width_px, ds.height_px, float(top), float(s.get("downscale_factor", 1)))

    def from_camera_a(self, boxes_xyxy_px: NDArray[np.float64]) -> NDArray[np.float64]:
        """Boxes of A's full image -> the dataset's pixels (not clipped)."""
        return bx.scale_and_shift(boxes_xyxy_px, 1.0 / self.downscale, 0.0, -self.crop_top_px)

    def from_camera_b(self, boxes_xyxy_px: NDArray[np.float64], rig: Rig) -> NDArray[np.float64]:
        """Boxes of B's image -> A's (the paper's transfer, ``x_A = K_A R_AB K_B^-1 x_B``, through the lenses
        when they distort: :meth:`rvd.calibration.Rig.transfer_boxes_b_to_a`) -> the dataset's pixels."""
        return self.from_camera_a(rig.transfer_boxes_b_to_a(boxes_xyxy_px))


class ClassMap:
    """The detector's labels -> the dataset's category ids (module docstring, step 3)."""

    def __init__(self, ds: Dataset, classes: Mapping[Any, str] | None, where: str) -> None:
        self.by_name = {str(c["name"]): int(c["id"]) for c in ds.classes}
        self.ids = set(self.by_name.values())
        self.where = where
        self.mapping: dict[str, int] | None = None
        if classes is not None:
            self.mapping = {}
            for label, name in classes.items():
                if name not in self.by_name:
                    raise UserError(f"{where}: classes: {label!r} maps to {name!r}, not a class of the dataset "
                                    f"({', '.join(self.by_name)})")
                self.mapping[_key(label)] = self.by_name[name]

    def __call__(self, labels: NDArray[Any]) -> NDArray[np.int64]:
        """(n,) category ids, 0 where the label is left out."""
        out = np.zeros(labels.shape[0], dtype=np.int64)
        for i, label in enumerate(labels):
            if self.mapping is not None:
                out[i] = self.mapping.get(_key(label), 0)
                continue
            if isinstance(label, str) and label in self.by_name:
                out[i] = self.by_name[label]
            elif not isinstance(label, str | bool) and _is_int(label) and int(label) in self.ids:
                out[i] = int(label)
            else:
                raise UserError(f"{self.where}: detect: label {label!r} is not a class of the dataset "
                                f"({', '.join(f'{k} = {v}' for k, v in self.by_name.items())}); give the "
                                "detector a classes mapping to map its own labels")
        return out


def _is_int(value: Any) -> bool:
    try:
        return float(value) == int(value)
    except (TypeError, ValueError):
        return False


def _key(label: Any) -> str:
    """A label as a mapping key: 1, 1.0, np.int64(1) and "1" alike."""
    if not isinstance(label, str | bool) and _is_int(label):
        return str(int(label))
    return str(label)


def to_dataset(checked: CheckedDetections, kind: str, rig: Rig | None, frame: DatasetFrame) -> NDArray[np.float64]:
    """One image's boxes (n, 4) from the pixels of the detector's input to the dataset's (not clipped)."""
    boxes = checked.boxes_xyxy_px
    if kind == "crop":
        return boxes
    if rig is None:
        raise ValueError("a camera input needs the frame's rig")
    if kind == "camera_a":
        return frame.from_camera_a(boxes)
    if kind == "camera_b":
        return frame.from_camera_b(boxes, rig)
    out = np.empty_like(boxes)
    in_b = checked.camera == "B"
    out[~in_b] = frame.from_camera_a(boxes[~in_b])
    out[in_b] = frame.from_camera_b(boxes[in_b], rig) if in_b.any() else boxes[in_b]
    return out


def detect_dataset(detector: Any, ds: Dataset, splits: Sequence[str] = SPLITS, *, where: str | None = None,
                   counts: RunCounts | None = None) -> list[dict[str, Any]]:
    """COCO results of ``detector`` on every frame of ``splits`` of ``ds``, in the dataset's pixels and classes.

    ``counts`` (optional) receives what was kept and left out, and the time spent in ``detect``."""
    where = where or f"detector {detector.name}"
    counts = counts if counts is not None else RunCounts()
    kind = detector.input
    batch_size = int(getattr(detector, "batch_size", DEFAULT_BATCH))
    classes = ClassMap(ds, getattr(detector, "classes", None), where)
    frame = DatasetFrame.of(ds)
    batches = crop_batches(ds, splits, batch_size) if kind == "crop" else frames_batches(ds, splits, batch_size,
                                                                                          kind)
    img, cat, boxes, scores = [], [], [], []
    total = sum(int(ds.manifest["splits"].get(s) or 0) for s in splits)
    with progress(total=total, desc=f"{where} on {ds.path.name}", unit="frame") as bar:
        for batch in batches:
            clock = time.perf_counter()
            out = detector.detect(batch)
            counts.detect_s += time.perf_counter() - clock
            counts.frames += len(batch)
            bar.update(len(batch))
            _keep(batch, out, kind, where, classes, frame, counts, (img, cat, boxes, scores))
    if not img:
        return []
    return results_to_json(np.concatenate(img), np.concatenate(cat), np.concatenate(boxes), np.concatenate(scores))


def _keep(batch: Any, out: Any, kind: str, where: str, classes: ClassMap, frame: DatasetFrame, counts: RunCounts,
          into: tuple[list[np.ndarray], ...]) -> None:
    """One batch's detections, checked, mapped to the dataset's classes and pixels, appended to ``into``."""
    img, cat, boxes, scores = into
    rigs = getattr(batch, "rigs", (None,) * len(batch))
    for ref, rig, d in zip(batch.frames, rigs, check_detections(out, len(batch), where,
                                                                with_camera=kind == "cameras"), strict=True):
        counts.boxes += d.boxes_xyxy_px.shape[0]
        category = classes(d.labels)
        for label in d.labels[category == 0]:
            counts.unmapped_labels[_key(label)] = counts.unmapped_labels.get(_key(label), 0) + 1
        counts.unmapped_class += int((category == 0).sum())
        b = bx.clip(to_dataset(d, kind, rig, frame), frame.width_px, frame.height_px)
        keep = (category > 0) & (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])
        counts.outside_image += int(((category > 0) & ~keep).sum())
        counts.kept += int(keep.sum())
        img.append(np.full(int(keep.sum()), ref.image_id, dtype=np.int64))
        cat.append(category[keep])
        boxes.append(b[keep])
        scores.append(d.scores[keep])
