"""Every box drawn on a drive's camera frames, in that camera's pixels: one source for the MCAP's image
annotations and the video (docs/export.md, "Overlays").

Four kinds, each in its own colour (:data:`harness.export.drawing.COLOURS`) and, in the MCAP, on its own topic:

* ``truth``: ``truth/cameras/<camera>.npz``, the tight box of each actor's visible pixels;
* ``detections``: ``detections/<camera>.npz``, the 2-D detector's boxes (the harness's emulation of the
  paper's YOLO-on-KITTI labeller), every box with its score P(O) P(C|O);
* ``labels``: given a dataset labelled from the drive, its automatic labels (camera A; the dataset's
  cropped and downscaled pixels taken back into A's full image: ``u = x f``, ``v = y f + top``, ``f`` the
  dataset's ``downscale_factor`` and ``top`` its first crop row, docs/labelling.md);
* ``model``: given also a trained run evaluated on that dataset (``rvd evaluate``), the model's
  detections of ``RUN/eval/<DS>/<split>/detections.json`` (``<DS>`` that dataset's identity,
  :func:`rvd.evaluation.run_scoring.eval_dir`) with a score of at least ``model_min_score``
  (0.5 by default, as the report's example frames draw them), taken back into A's pixels the same way.

A kind that has nothing to say for a frame (the detector did not run on it, the dataset does not hold it)
gives None; a frame looked at with nothing found gives empty :class:`Boxes`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvd.atomic import read_json
from rvd.boxes import xywh_to_xyxy
from rvd.dataset import SPLITS, Dataset
from rvd.drive import LABEL_CLASSES, Drive
from rvd.errors import DataError, UserError

KINDS: tuple[str, ...] = ("truth", "detections", "labels", "model")
#: What each kind is, in words (the legend, the docs).
TITLES: dict[str, str] = {"truth": "truth", "detections": "detector (emulated)", "labels": "automatic labels",
                          "model": "model detections"}
#: The least score a model's detection is drawn with by default.
MODEL_MIN_SCORE = 0.5


@dataclass(frozen=True)
class Boxes:
    """One frame's boxes of one kind: ``boxes_xyxy_px`` (n, 4) float64 in the camera's full image pixels;
    ``class_id`` (n,) int64 (1 vehicle, 2 pedestrian/cyclist); ``scores`` (n,) float64 or None (truth);
    ``notes`` n short strings (the actor's class and id, a label's source camera)."""

    boxes_xyxy_px: NDArray[np.float64]
    class_id: NDArray[np.int64]
    scores: NDArray[np.float64] | None
    notes: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.boxes_xyxy_px.shape[0])


def _by_frame(frame_index: np.ndarray, frames: list[int], make: Any) -> dict[int, Boxes]:
    out: dict[int, Boxes] = {}
    for i in frames:
        lo, hi = np.searchsorted(frame_index, [i, i + 1])
        out[int(i)] = make(slice(int(lo), int(hi)))
    return out


@dataclass(frozen=True)
class DatasetView:
    """What a dataset holds of one drive: each of its frames' image id, and the way back to camera A's pixels.

    ``image_of_frame`` maps a frame index of the drive to its image id; ``frame_of_image`` maps every image id
    of the dataset (all drives) to ``(drive name, frame index)`` and ``split_of_image`` to its split;
    ``factor`` and ``top_px`` take dataset pixels to A's (``u = x factor``, ``v = y factor + top_px``)."""

    path: Path
    drive_name: str
    image_of_frame: dict[int, int]
    frame_of_image: dict[int, tuple[str, int]]
    split_of_image: dict[int, str]
    factor: float
    top_px: float

    def to_camera(self, boxes_xyxy: np.ndarray) -> np.ndarray:
        b = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4) * self.factor
        b[:, [1, 3]] += self.top_px
        return b


def dataset_view(dataset: Dataset, drive_name: str) -> DatasetView:
    """The :class:`DatasetView` of drive ``drive_name`` (its folder's name) in ``dataset``; a UserError when the
    dataset was not labelled from a drive of that name."""
    mpath = dataset.path / "manifest.json"
    settings = dataset.settings
    try:
        factor = float(settings["downscale_factor"])
        top = float(settings["crop_rows_px"][0])
    except (KeyError, IndexError, TypeError, ValueError):
        raise DataError(f"{mpath}: settings: no downscale_factor and crop_rows_px to take the labels back "
                        "into camera A") from None
    names = [str(d.get("name")) for d in dataset.manifest.get("drives", []) if isinstance(d, dict)]
    if drive_name not in names:
        raise UserError(f"{mpath}: drives: no drive named {drive_name!r} in this dataset "
                        f"(it holds {', '.join(names) or 'none'})")
    image_of_frame: dict[int, int] = {}
    frame_of_image: dict[int, tuple[str, int]] = {}
    split_of_image: dict[int, str] = {}
    for split in SPLITS:
        frames = read_json(dataset.path / split / "frames.json")
        for f in frames if isinstance(frames, list) else []:
            frame_of_image[int(f["image_id"])] = (str(f["drive"]), int(f["frame_index"]))
            split_of_image[int(f["image_id"])] = split
            if f["drive"] == drive_name:
                image_of_frame[int(f["frame_index"])] = int(f["image_id"])
    return DatasetView(dataset.path, drive_name, image_of_frame, frame_of_image, split_of_image, factor, top)


def _coco_by_frame(view: DatasetView, items: list[dict[str, Any]], source: Path, *,
                   min_score: float = -np.inf) -> dict[int, list[dict[str, Any]]]:
    out: dict[int, list[dict[str, Any]]] = {i: [] for i in view.image_of_frame}
    for a in items:
        where = view.frame_of_image.get(int(a["image_id"]))
        if where is None:
            raise DataError(f"{source}: image_id {a['image_id']} is not an image of {view.path} "
                            "(made on another dataset?)")
        if where[0] == view.drive_name and float(a.get("score", 1.0)) >= min_score:
            out[where[1]].append(a)
    return out


def _coco_boxes(view: DatasetView, items: list[dict[str, Any]], note_key: str | None) -> Boxes:
    boxes = view.to_camera(xywh_to_xyxy([a["bbox"] for a in items]))
    return Boxes(boxes, np.array([int(a["category_id"]) for a in items], dtype=np.int64).reshape(-1),
                 np.array([float(a.get("score", 1.0)) for a in items], dtype=np.float64).reshape(-1),
                 tuple(str(a.get(note_key, "")) if note_key else "" for a in items))


def dataset_labels(dataset: Dataset, view: DatasetView) -> dict[int, Boxes]:
    """The automatic labels of the drive's frames in the dataset, in camera A's pixels, by frame index."""
    by_frame: dict[int, list[dict[str, Any]]] = {i: [] for i in view.image_of_frame}
    for split in SPLITS:
        path = dataset.labels_path(split)
        coco = read_json(path)
        for frame, items in _coco_by_frame(view, list(coco.get("annotations", [])), path).items():
            by_frame[frame] += items
    return {i: _coco_boxes(view, items, "source") for i, items in by_frame.items()}


def run_detections(run_dir: str | Path, view: DatasetView, *, min_score: float = MODEL_MIN_SCORE
                   ) -> dict[int, Boxes]:
    """A trained run's detections (``RUN/eval/<DS>/<split>/detections.json`` of every split evaluated) on
    the drive's frames, in camera A's pixels, by frame index (every frame of an evaluated split, empty where
    the model found nothing); a UserError when the run was never evaluated."""
    # rvd.evaluation.run_scoring loads torch (through rvd.training), which only an export given a run needs.
    from rvd.evaluation.run_scoring import eval_dir

    run = Path(run_dir)
    if not run.is_dir():
        raise DataError(f"{run}: missing: not a training run")
    # The run's results on this very dataset: RUN/eval/<DS> (a study's), or eval/<run>/<DS> (rvd evaluate's
    # default --out, in the working folder)
    candidates = [eval_dir(run, view.path), eval_dir(run, view.path, Path("eval") / run.resolve().name)]
    files: dict[str, Path] = {}
    folder = candidates[0]
    for folder in candidates:
        files = {split: folder / split / "detections.json" for split in SPLITS}
        files = {split: f for split, f in files.items() if f.is_file()}
        if files:
            break
    if not files:
        raise UserError(f"{folder}: no detections.json of any split: evaluate the run on this dataset first "
                        f"(rvd evaluate {run} {view.path} --split test --against truth)")
    by_frame: dict[int, list[dict[str, Any]]] = {}
    for split, path in files.items():
        items = read_json(path)
        if not isinstance(items, list):
            raise DataError(f"{path}: expected a list of COCO results")
        found = _coco_by_frame(view, items, path, min_score=min_score)
        for frame, image_id in view.image_of_frame.items():
            if view.split_of_image[image_id] == split:
                by_frame[frame] = found[frame]
    return {i: _coco_boxes(view, items, None) for i, items in by_frame.items()}


class Overlays:
    """The boxes of every kind on a drive's cameras (the module docstring). ``dataset`` (optional) gives the
    automatic labels, ``run`` (optional, with ``dataset``) a model's detections."""

    def __init__(self, drive: Drive, *, dataset: Dataset | None = None, run: str | Path | None = None,
                 model_min_score: float = MODEL_MIN_SCORE) -> None:
        if run is not None and dataset is None:
            raise UserError("--run: needs --dataset, the dataset the run was evaluated on")
        self.drive = drive
        self.camera_a = drive.rig.camera_a.name
        self._labels: dict[int, Boxes] = {}
        self._model: dict[int, Boxes] = {}
        self._has = {"labels": dataset is not None, "model": run is not None}
        if dataset is not None:
            view = dataset_view(dataset, drive.path.name)
            self._labels = dataset_labels(dataset, view)
            if run is not None:
                self._model = run_detections(run, view, min_score=model_min_score)
        self._cache: dict[tuple[str, str], dict[int, Boxes]] = {}

    def kinds(self, camera: str) -> tuple[str, ...]:
        """The kinds this drive (and dataset, run) have for ``camera``, in :data:`KINDS` order."""
        out = []
        if self.drive.has(f"truth/cameras/{camera}.npz"):
            out.append("truth")
        if self.drive.has_detections(camera):
            out.append("detections")
        if camera == self.camera_a:
            out += [k for k in ("labels", "model") if self._has[k]]
        return tuple(out)

    def _table(self, kind: str, camera: str) -> dict[int, Boxes]:
        key = (kind, camera)
        if key not in self._cache:
            names = self.drive.actor_classes
            if kind == "truth":
                t = self.drive.truth_camera(camera)

                def make_truth(r: slice) -> Boxes:
                    notes = tuple(f"{names[c] if 0 <= c < len(names) else c} {a}"
                                  for c, a in zip(t.actor_class[r], t.actor_id[r], strict=True))
                    return Boxes(t.boxes_xyxy_px[r].astype(np.float64), t.class_id[r], None, notes)

                self._cache[key] = _by_frame(t.frame_index, t.frames.tolist(), make_truth)
            else:
                d = self.drive.detections(camera)

                def make_det(r: slice) -> Boxes:
                    return Boxes(d.boxes_xyxy_px[r].astype(np.float64), d.class_id[r],
                                 d.scores[r].astype(np.float64), tuple("" for _ in range(r.stop - r.start)))

                self._cache[key] = _by_frame(d.frame_index, d.frames.tolist(), make_det)
        return self._cache[key]

    def boxes(self, kind: str, camera: str, frame: int) -> Boxes | None:
        """The boxes of ``kind`` on ``camera``'s frame ``frame``, or None when that kind did not look at it."""
        if kind not in self.kinds(camera):
            return None
        if kind == "labels":
            return self._labels.get(int(frame))
        if kind == "model":
            return self._model.get(int(frame))
        return self._table(kind, camera).get(int(frame))


def class_name(class_id: int) -> str:
    """``vehicle`` or ``pedestrian_cyclist``."""
    return LABEL_CLASSES.get(int(class_id), str(class_id))
