"""The labelled dataset on disk: schema, writer and reader, in one module (docs/dataset-format.md).

``rvd label`` writes a dataset; training reads it. Layout::

    DATASET/
      manifest.json            written LAST: format "rvd-dataset", version 2, image size, classes,
                               split sizes, label statistics, settings, drives, seed, file list
                               (``size`` and ``sha256`` of every other file, the drive's keys)
      train/ val/ test/
        rgb.npy                uint8 (N, H, W, 3)
        radar.npy              uint8 (N, H, W, 2): channel 0 range, 1 range rate (127 = 0 m/s, ego-compensated)
        frames.json            [{"image_id", "drive", "frame_index", "t_ns"}, ...] in time order
        labels.json            COCO: images, annotations (bbox [x, y, w, h] px, area, score, source "A"|"B"),
                               categories
      truth/train.json val.json test.json
                               COCO truth for the same frames (cropped and scaled the same way); never read
                               by training, only by evaluation
      detections/{split}_wide.json, {split}_combined.json
                               COCO result lists (image_id, category_id, bbox, score) of the wide camera's
                               detections alone and of the combined detections before the score threshold,
                               for label quality (paper Table I); never read by training

Image ids are unique across the whole dataset (1, 2, ... in the order frames are written),
so the three splits' COCO files can be merged. Arrays are ``.npy`` so that training opens
them with ``np.load(mmap_mode="r")`` and reads one frame without reading the rest.

Written and read as a manifest-last folder (:mod:`rvd.manifest`, the drive's mechanism): every
file goes into ``DATASET.partial/`` (arrays streamed frame by frame under a ``.tmp`` name and hashed
as they are written, renamed when the split is complete; JSON through a temporary name and
``os.replace``), ``manifest.json`` is written
last and only then is the folder renamed to ``DATASET``. :func:`open_dataset` refuses a dataset
without its manifest, of another version, or with a file missing or of another size, naming the
file; it hashes the JSON files on open and each split's arrays when the split is opened.
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rvd import __version__
from rvd.boxes import area, as_boxes, xywh_to_xyxy, xyxy_to_xywh
from rvd.errors import DataError, UserError
from rvd.locks import running_command
from rvd.manifest import MANIFEST, Folder, FolderKind, FolderWriter, StreamedFile, open_folder

FORMAT = "rvd-dataset"
VERSION = 2
#: What changed in each version, for the message that refuses a dataset of another version.
VERSION_HISTORY: dict[int, str] = {
    1: "the first layout",
    2: "the manifest lists each file's size and sha256 under the drive's keys (size, not size_bytes), every "
       "file is checked on open, and the dataset is written through DATASET.partial/",
}
SPLITS: tuple[str, ...] = ("train", "val", "test")
#: The two label classes (paper III-A): 1 = vehicle (car, van, truck, bus, motorcycle),
#: 2 = pedestrian or cyclist.
CLASSES: tuple[dict[str, Any], ...] = ({"id": 1, "name": "vehicle"}, {"id": 2, "name": "pedestrian_cyclist"})
CLASS_IDS: tuple[int, ...] = tuple(c["id"] for c in CLASSES)
RADAR_CHANNELS: tuple[str, ...] = ("range", "range_rate")
#: Pixel value of a range rate of 0 m/s in the range-rate channel (paper III-C).
RANGE_RATE_ZERO_VALUE = 127
DETECTION_KINDS: tuple[str, ...] = ("wide", "combined")

_OWN_ENTRIES = frozenset({MANIFEST, *SPLITS, "truth", "detections", "label_quality", "README.md"})
#: The dataset as a manifest-last folder (rvd.manifest): arrays are hashed when their split is opened,
#: the rest on open; replacing a folder holding anything but a dataset's entries is refused.
DATASET_KIND = FolderKind(FORMAT, VERSION, "dataset", VERSION_HISTORY,
                          fix_old="label the drives again with this rvd (rvd label --force)",
                          lazy_suffixes=(".npy",), entries=_OWN_ENTRIES)


def _categories() -> list[dict[str, Any]]:
    return [dict(c) for c in CLASSES]


def _compact_json(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


def _npy_header(shape: tuple[int, ...]) -> bytes:
    """The ``.npy`` header (format 1.0) of a C-order uint8 array of ``shape``: the bytes ``np.save`` and
    ``np.lib.format.open_memmap`` write before the data, so header + the frames' bytes in order is the file."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": np.lib.format.dtype_to_descr(np.dtype(np.uint8)),
                                               "fortran_order": False, "shape": tuple(int(n) for n in shape)})
    return buf.getvalue()


# --------------------------------------------------------------------------- per-frame boxes


@dataclass(frozen=True)
class FrameBoxes:
    """The boxes of one frame: labels (with scores) or truth.

    ``boxes_xyxy_px`` (n, 4) float in the dataset image's pixels; ``category_ids`` (n,)
    int in :data:`CLASS_IDS`; ``scores`` (n,) float in [0, 1] or None (truth);
    ``attributes`` maps a field name to n values stored on each COCO annotation as they are
    (e.g. ``"source": ["A", "B"]`` for labels, ``"actor_id"`` and ``"visibility"`` for truth).
    """

    boxes_xyxy_px: NDArray[np.float64]
    category_ids: NDArray[np.int64]
    scores: NDArray[np.float64] | None = None
    attributes: Mapping[str, Sequence[Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        boxes = as_boxes(self.boxes_xyxy_px)
        object.__setattr__(self, "boxes_xyxy_px", boxes)
        n = boxes.shape[0]
        cats = np.asarray(self.category_ids, dtype=np.int64).reshape(-1)
        object.__setattr__(self, "category_ids", cats)
        if cats.shape[0] != n:
            raise ValueError(f"category_ids: {cats.shape[0]} values for {n} boxes")
        if n and not np.isin(cats, CLASS_IDS).all():
            raise ValueError(f"category_ids: must be in {CLASS_IDS}, got {sorted(set(cats.tolist()))}")
        if n and ((boxes[:, 2] <= boxes[:, 0]) | (boxes[:, 3] <= boxes[:, 1]) | ~np.isfinite(boxes).all(1)).any():
            raise ValueError("boxes_xyxy_px: degenerate or non-finite box")
        if self.scores is not None:
            scores = np.asarray(self.scores, dtype=np.float64).reshape(-1)
            object.__setattr__(self, "scores", scores)
            if scores.shape[0] != n:
                raise ValueError(f"scores: {scores.shape[0]} values for {n} boxes")
        for key, values in self.attributes.items():
            if len(values) != n:
                raise ValueError(f"attributes: {key!r} has {len(values)} values for {n} boxes")

    def __len__(self) -> int:
        return int(self.boxes_xyxy_px.shape[0])

    @staticmethod
    def empty() -> FrameBoxes:
        return FrameBoxes(np.zeros((0, 4)), np.zeros(0, np.int64))


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value


def coco_annotations(boxes: FrameBoxes, image_id: int, first_id: int) -> list[dict[str, Any]]:
    """COCO annotation dicts for one frame; ids ``first_id, first_id + 1, ...``."""
    xywh = xyxy_to_xywh(boxes.boxes_xyxy_px)
    areas = area(boxes.boxes_xyxy_px)
    out = []
    for k in range(len(boxes)):
        ann: dict[str, Any] = {
            "id": first_id + k, "image_id": int(image_id), "category_id": int(boxes.category_ids[k]),
            "bbox": [float(v) for v in xywh[k]], "area": float(areas[k]), "iscrowd": 0,
        }
        if boxes.scores is not None:
            ann["score"] = float(boxes.scores[k])
        for key, values in boxes.attributes.items():
            ann[key] = _plain(values[k])
        out.append(ann)
    return out


def coco_results(boxes: FrameBoxes, image_id: int) -> list[dict[str, Any]]:
    """COCO result dicts (image_id, category_id, bbox, score) for one frame's scored boxes."""
    if boxes.scores is None:
        raise ValueError("scores: detections need scores")
    xywh = xyxy_to_xywh(boxes.boxes_xyxy_px)
    return [{"image_id": int(image_id), "category_id": int(boxes.category_ids[k]),
             "bbox": [float(v) for v in xywh[k]], "score": float(boxes.scores[k]),
             **{key: _plain(values[k]) for key, values in boxes.attributes.items()}}
            for k in range(len(boxes))]


# --------------------------------------------------------------------------- writer


class SplitWriter:
    """Writes one split frame by frame into ``<name>.tmp`` files; :meth:`close` renames them.

    The arrays are written sequentially (the ``.npy`` header for the declared number of frames, then each
    frame's bytes as it is added) and hashed as they are written (:meth:`rvd.manifest.FolderWriter.stream`),
    so closing a split neither flushes a memory map to disk nor reads the arrays back to hash them.

    Use as a context manager (``with writer.split("train", n) as s: s.add(...)``); leaving
    the block with an exception removes the temporary files and writes nothing.
    """

    def __init__(self, owner: DatasetWriter, name: str, n_frames: int) -> None:
        self._owner = owner
        self.name = name
        self.n_frames = n_frames
        self.dir = owner.partial / name
        self.dir.mkdir(exist_ok=True)
        h, w = owner.height_px, owner.width_px
        self._rgb_tmp = self.dir / "rgb.npy.tmp"
        self._radar_tmp = self.dir / "radar.npy.tmp"
        self._rgb_shape = (h, w, 3)
        self._radar_shape = (h, w, len(RADAR_CHANNELS))
        self._streams: list[StreamedFile] = []
        try:
            for array, tmp, shape in (("rgb.npy", self._rgb_tmp, self._rgb_shape),
                                      ("radar.npy", self._radar_tmp, self._radar_shape)):
                stream = owner._folder.stream(f"{name}/{array}", tmp)
                self._streams.append(stream)
                stream.write(_npy_header((n_frames, *shape)))
        except BaseException:
            self.abort()
            raise
        self._rgb, self._radar = self._streams
        self._count = 0
        self._frames: list[dict[str, Any]] = []
        self._images: list[dict[str, Any]] = []
        self._labels: list[dict[str, Any]] = []
        self._truth: list[dict[str, Any]] = []
        self._detections: dict[str, list[dict[str, Any]]] = {k: [] for k in DETECTION_KINDS}
        self._closed = False

    def __len__(self) -> int:
        return self._count

    def add(self, rgb: ArrayLike, radar: ArrayLike, *, drive: str, frame_index: int, t_ns: int,
            labels: FrameBoxes, truth: FrameBoxes | None = None,
            detections: Mapping[str, FrameBoxes] | None = None) -> int:
        """Add one frame; returns its image id.

        ``rgb`` (H, W, 3) uint8 and ``radar`` (H, W, 2) uint8 at the dataset's size;
        ``labels`` the automatic labels (with scores and a ``source`` attribute);
        ``truth`` the frame's truth boxes (None when the drive has none);
        ``detections`` optional scored boxes by kind ("wide", "combined") for label quality.
        """
        if self._closed:
            raise RuntimeError(f"split {self.name}: already closed")
        if self._count >= self.n_frames:
            raise ValueError(f"split {self.name}: declared {self.n_frames} frames, got more")
        rgb_a = np.asarray(rgb)
        radar_a = np.asarray(radar)
        if rgb_a.shape != self._rgb_shape or rgb_a.dtype != np.uint8:
            raise ValueError(f"rgb: expected uint8 {self._rgb_shape}, got {rgb_a.dtype} {rgb_a.shape}")
        if radar_a.shape != self._radar_shape or radar_a.dtype != np.uint8:
            raise ValueError(f"radar: expected uint8 {self._radar_shape}, got {radar_a.dtype} {radar_a.shape}")
        if labels.scores is None:
            raise ValueError("labels: automatic labels need scores")
        image_id = self._owner._next_image_id()
        self._rgb.write(np.ascontiguousarray(rgb_a))
        self._radar.write(np.ascontiguousarray(radar_a))
        self._count += 1
        self._frames.append({"image_id": image_id, "drive": str(drive), "frame_index": int(frame_index),
                             "t_ns": int(t_ns)})
        self._images.append({"id": image_id, "width": self._owner.width_px, "height": self._owner.height_px,
                             "file_name": f"{self.name}/{len(self._images)}"})
        self._labels += coco_annotations(labels, image_id, len(self._labels) + 1)
        if truth is not None:
            self._truth += coco_annotations(truth, image_id, len(self._truth) + 1)
        for kind, boxes in (detections or {}).items():
            if kind not in self._detections:
                raise ValueError(f"detections: unknown kind {kind!r} (known: {', '.join(DETECTION_KINDS)})")
            self._detections[kind] += coco_results(boxes, image_id)
        return image_id

    def _coco(self, annotations: list[dict[str, Any]], what: str) -> dict[str, Any]:
        return {"info": {"format": FORMAT, "version": VERSION, "split": self.name, "content": what},
                "images": self._images, "annotations": annotations, "categories": _categories()}

    def close(self) -> None:
        """Rename the arrays into place (recording the sizes and hashes taken as they were written) and write
        the split's JSON files (all atomically)."""
        if self._closed:
            return
        if self._count != self.n_frames:
            self.abort()
            raise ValueError(f"split {self.name}: declared {self.n_frames} frames, wrote {self._count}")
        for stream in self._streams:
            stream.commit()
        folder = self._owner._folder
        folder.put(f"{self.name}/frames.json", _compact_json(self._frames))
        folder.put(f"{self.name}/labels.json", _compact_json(self._coco(self._labels, "automatic labels")))
        folder.put(f"truth/{self.name}.json", _compact_json(self._coco(self._truth, "truth")))
        for kind, results in self._detections.items():
            folder.put(f"detections/{self.name}_{kind}.json", _compact_json(results))
        self._closed = True
        self._owner._split_done(self.name, self._count)

    def abort(self) -> None:
        """Drop what was written; nothing of this split is left behind."""
        self._closed = True
        for stream in self._streams:
            stream.abort()
        for tmp in (self._rgb_tmp, self._radar_tmp):
            tmp.unlink(missing_ok=True)

    def __enter__(self) -> SplitWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


class DatasetWriter:
    """Writes a dataset at ``path``: the splits one by one (:meth:`split`), then :meth:`finish`.

    ``width_px`` x ``height_px`` is the dataset image size (640 x 256 for the default rig).
    Everything goes into ``path.partial/`` and is moved to ``path`` by :meth:`finish`, after the
    manifest (:mod:`rvd.manifest`). An existing dataset at ``path`` is refused unless ``force``
    (then it is replaced when the new one is complete); a folder holding anything that is not
    part of a dataset is refused rather than replaced. :meth:`abort` drops what was written.

    From construction to :meth:`finish` or :meth:`abort` the writer holds ``PARENT/DATASET.lock``
    (:mod:`rvd.locks`): a second writer of the same dataset is refused in one line naming this one's pid.
    An OS error on any file (a full disk, a read-only file system) is an :class:`~rvd.errors.OutputError`
    naming it; arrays are written with plain buffered writes (never a memory map, so a full disk is
    ``ENOSPC``, not ``SIGBUS``).
    """

    def __init__(self, path: str | Path, *, width_px: int, height_px: int, force: bool = False) -> None:
        if width_px <= 0 or height_px <= 0:
            raise ValueError(f"width_px: image size must be positive, got {width_px} x {height_px}")
        self._folder = FolderWriter(path, DATASET_KIND, force=force, lock=running_command("label"))
        self.path = self._folder.path
        self.partial = self._folder.partial
        self.width_px = int(width_px)
        self.height_px = int(height_px)
        self._image_id = 0
        self._split_sizes: dict[str, int] = {}
        self._finished = False

    def abort(self) -> None:
        """Remove everything written; a dataset at ``path`` (if any) is untouched."""
        self._finished = True
        self._folder.abort()

    def _next_image_id(self) -> int:
        self._image_id += 1
        return self._image_id

    def _split_done(self, name: str, n: int) -> None:
        self._split_sizes[name] = n

    def split(self, name: str, n_frames: int) -> SplitWriter:
        """A writer for split ``name`` (train, val or test) of exactly ``n_frames`` frames."""
        if name not in SPLITS:
            raise ValueError(f"split: must be one of {', '.join(SPLITS)}, got {name!r}")
        if name in self._split_sizes:
            raise ValueError(f"split: {name} was already written")
        if n_frames < 0:
            raise ValueError(f"n_frames: must be >= 0, got {n_frames}")
        if self._finished:
            raise RuntimeError("dataset: already finished")
        return SplitWriter(self, name, int(n_frames))

    def finish(self, *, statistics: Mapping[str, Any], settings: Mapping[str, Any], drives: Sequence[Any],
               seed: int | None, extra: Mapping[str, Any] | None = None, card: bool = False) -> dict[str, Any]:
        """Write any split not yet written as empty, then (``card``) the dataset card ``README.md``
        (:mod:`rvd.dataset_card`, from the finished splits and the manifest's content), then ``manifest.json``
        (last): the card is part of the dataset, listed and hashed like its other files. Returns the manifest."""
        for name in SPLITS:
            if name not in self._split_sizes:
                self.split(name, 0).close()
        content: dict[str, Any] = {
            "software_version": __version__,
            "image_size": {"width_px": self.width_px, "height_px": self.height_px},
            "classes": _categories(),
            "radar_channels": list(RADAR_CHANNELS),
            "splits": {name: self._split_sizes[name] for name in SPLITS},
            "statistics": dict(statistics), "settings": dict(settings), "drives": list(drives), "seed": seed,
            **(dict(extra) if extra else {}),
        }
        if card:
            from rvd.dataset_card import dataset_card  # the card reads the splits through the dataset reader

            pending = Dataset(_Pending(self.partial, {"format": FORMAT, "version": VERSION, **content}),
                              name=self.path.name)
            (self.partial / "README.md").write_text(dataset_card(pending))
        manifest = self._folder.close(content)
        self._finished = True
        return manifest


# --------------------------------------------------------------------------- reader


class DatasetSplit:
    """One split of a dataset: arrays as read-only memmaps and the labels, frame by frame.

    ``rgb`` (N, H, W, 3) uint8 and ``radar`` (N, H, W, 2) uint8 memmaps (each hashed against the
    manifest when the split is opened); ``image_ids`` (N,) int64; ``frames`` the per-frame records
    of frames.json. Frame ``i`` is the i-th in time order; its labels come from ``labels_path`` (COCO).
    """

    def __init__(self, dataset: Dataset, name: str) -> None:
        self.name = name
        self._folder = dataset._folder
        self.dir = dataset.path / name
        self.labels_path = self.dir / "labels.json"
        self.rgb: np.ndarray = self._load_array("rgb.npy", 3, dataset)
        self.radar: np.ndarray = self._load_array("radar.npy", len(RADAR_CHANNELS), dataset)
        frames = self._folder.read_json(f"{name}/frames.json")
        if not isinstance(frames, list):
            raise DataError(f"{self.dir / 'frames.json'}: expected a list of frames")
        self.frames: list[dict[str, Any]] = frames
        n = self.rgb.shape[0]
        if self.radar.shape[0] != n or len(self.frames) != n:
            raise DataError(f"{self.dir}: rgb.npy, radar.npy and frames.json disagree on the number of frames "
                            f"({n}, {self.radar.shape[0]}, {len(self.frames)})")
        self.image_ids = np.array([f["image_id"] for f in self.frames], dtype=np.int64)
        self._labels: tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], list[list[str]]] | None = None

    def _load_array(self, name: str, channels: int, dataset: Dataset) -> np.ndarray:
        path = self._folder.file(f"{self.name}/{name}")  # hashed here, once: the arrays are the large files
        try:
            a = np.load(path, mmap_mode="r")
        except FileNotFoundError:
            raise DataError(f"{path}: missing") from None
        except ValueError as exc:
            raise DataError(f"{path}: not a valid .npy array: {exc}") from None
        expected = (dataset.height_px, dataset.width_px, channels)
        if a.dtype != np.uint8 or a.ndim != 4 or a.shape[1:] != expected:
            raise DataError(f"{path}: expected uint8 (N, {', '.join(map(str, expected))}), got {a.dtype} {a.shape}")
        return a

    def __len__(self) -> int:
        return int(self.rgb.shape[0])

    def _grouped(self) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], list[list[str]]]:
        if self._labels is None:
            coco = self._folder.read_json(f"{self.name}/labels.json")
            index = {int(i): k for k, i in enumerate(self.image_ids)}
            per: list[list[dict[str, Any]]] = [[] for _ in range(len(self))]
            for ann in coco.get("annotations", []):
                k = index.get(int(ann["image_id"]))
                if k is None:
                    raise DataError(f"{self.labels_path}: annotation {ann.get('id')} names image "
                                    f"{ann['image_id']} which is not in frames.json")
                per[k].append(ann)
            boxes = [xywh_to_xyxy([a["bbox"] for a in anns]).astype(np.float32) for anns in per]
            cats = [np.array([a["category_id"] for a in anns], dtype=np.int64) for anns in per]
            scores = [np.array([a.get("score", 1.0) for a in anns], dtype=np.float32) for anns in per]
            sources = [[str(a.get("source", "")) for a in anns] for anns in per]
            self._labels = (boxes, cats, scores, sources)
        return self._labels

    def boxes_xyxy_px(self, i: int) -> NDArray[np.float32]:
        """Label boxes (n, 4) float32 of frame ``i``, ``x1, y1, x2, y2`` in dataset pixels."""
        return self._grouped()[0][i]

    def category_ids(self, i: int) -> NDArray[np.int64]:
        """Label classes (n,) int64 of frame ``i`` (1 vehicle, 2 pedestrian/cyclist)."""
        return self._grouped()[1][i]

    def scores(self, i: int) -> NDArray[np.float32]:
        """Label scores P(O) P(C|O) (n,) float32 of frame ``i``."""
        return self._grouped()[2][i]

    def sources(self, i: int) -> list[str]:
        """Which camera each label of frame ``i`` came from: "A" or "B"."""
        return self._grouped()[3][i]


@dataclass(frozen=True)
class _Pending:
    """A dataset being finished, as the reader sees it: its partial folder and the manifest's content to be."""

    path: Path
    manifest: dict[str, Any]


class Dataset:
    """An opened dataset (see the module docstring). Use :func:`open_dataset`. ``name``: the folder's name
    (a dataset being finished is read in its partial folder under its final name)."""

    def __init__(self, folder: Folder | _Pending, *, name: str | None = None) -> None:
        self._folder = folder
        self.path = folder.path
        self.name = name or folder.path.name
        self.manifest = folder.manifest
        mpath = self.path / MANIFEST
        try:
            size = self.manifest["image_size"]
            self.width_px = int(size["width_px"])
            self.height_px = int(size["height_px"])
            self.classes: list[dict[str, Any]] = list(self.manifest["classes"])
        except KeyError as exc:
            raise DataError(f"{mpath}: {exc.args[0]}: missing") from None
        except (TypeError, ValueError) as exc:
            raise DataError(f"{mpath}: image_size: {exc}") from None
        if "splits" not in self.manifest:
            raise DataError(f"{mpath}: splits: missing")
        self._splits: dict[str, DatasetSplit] = {}

    @property
    def split_names(self) -> tuple[str, ...]:
        return SPLITS

    def split(self, name: str) -> DatasetSplit:
        """The split ``name`` (train, val or test), opened once and cached."""
        if name not in SPLITS:
            raise UserError(f"{self.path}: split: must be one of {', '.join(SPLITS)}, got {name!r}")
        if name not in self._splits:
            self._splits[name] = DatasetSplit(self, name)
        return self._splits[name]

    def labels_path(self, split: str) -> Path:
        """The COCO file of the automatic labels of ``split`` (without opening its arrays)."""
        self._check_split(split)
        return self.path / split / "labels.json"

    def _check_split(self, split: str) -> None:
        if split not in SPLITS:
            raise UserError(f"{self.path}: split: must be one of {', '.join(SPLITS)}, got {split!r}")

    def truth_path(self, split: str) -> Path:
        """The COCO truth file of ``split`` (for evaluation only)."""
        if split not in SPLITS:
            raise UserError(f"{self.path}: split: must be one of {', '.join(SPLITS)}, got {split!r}")
        return self.path / "truth" / f"{split}.json"

    def detections_path(self, split: str, kind: str) -> Path:
        """The COCO result list of the ``kind`` ("wide" or "combined") detections of ``split``."""
        if kind not in DETECTION_KINDS:
            raise UserError(f"{self.path}: kind: must be one of {', '.join(DETECTION_KINDS)}, got {kind!r}")
        if split not in SPLITS:
            raise UserError(f"{self.path}: split: must be one of {', '.join(SPLITS)}, got {split!r}")
        return self.path / "detections" / f"{split}_{kind}.json"

    @property
    def settings(self) -> dict[str, Any]:
        return dict(self.manifest.get("settings", {}))

    def drive_path(self, k: int) -> Path:
        """Where the dataset's ``k``-th drive is: its recorded path, relative to the dataset folder in a dataset
        whose manifest says ``"drive_paths": "relative"`` (so a folder holding both can be moved or copied),
        as recorded in an older one."""
        info = self.manifest.get("drives", [])[k]
        path = Path(str(info.get("path", "")))
        if self.manifest.get("drive_paths") == "relative" and not path.is_absolute():
            return Path(os.path.normpath(self.path / path))
        return path

    def camera_a_focal_px(self) -> tuple[float, float] | None:
        """Camera A's (fx, fy) in its full pixels, as labelling recorded it (None in an older dataset)."""
        f = self.settings.get("camera_a_focal_px")
        return None if f is None else (float(f[0]), float(f[1]))

    @property
    def statistics(self) -> dict[str, Any]:
        return dict(self.manifest.get("statistics", {}))


def open_dataset(path: str | Path, *, verify_checksums: bool = False) -> Dataset:
    """Open the dataset at ``path``, checked against its manifest (:mod:`rvd.manifest`).

    Refuses (:class:`DataError`, naming the file) a dataset without ``manifest.json``, of
    another format or version, or with a listed file missing or of the wrong size; the JSON
    files are hashed now, each split's arrays when the split is opened (``verify_checksums``:
    every file now).
    """
    return Dataset(open_folder(path, DATASET_KIND, verify_all=verify_checksums))
