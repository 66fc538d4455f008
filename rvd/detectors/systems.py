"""Systems to score: every way a detector's boxes reach the scoring, each giving COCO results for a dataset.

One code path for all (docs/detectors.md): whichever the route, a system's results for a dataset are
COCO results in the dataset's pixels and category ids, checked by :func:`checked_results` (strict COCO
decoding; every image must be one of the dataset's, every category one of its classes; boxes rounded to
1e-3 px as :func:`rvd.evaluation.coco.results_to_json` writes them), and then scored by the same code.

=====================  ==========================================================================
route                  system
=====================  ==========================================================================
built in               ``detector`` (the emulated detector on camera A: the dataset's ``wide``
                       detections), ``combined`` (A's and B's combined, before the threshold),
                       ``labels`` (the automatic labels by their scores): files the dataset holds
in-process Python      ``--detector module:factory`` (:class:`PythonSystem`); rvd's own trained runs
                       (``--model RUN``) are one of these (:class:`rvd.detectors.ssd_run.RunDetector`)
a command              ``--detector-cmd "CMD {images} {out}"`` (:class:`rvd.detectors.command.CommandSystem`)
a file                 ``--detections NAME=FILE`` (:class:`FileSystem`): COCO results against the
                       dataset's image ids; ``{level}`` in FILE stands for the stress level's index
=====================  ==========================================================================
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rvd.dataset import SPLITS, Dataset
from rvd.detectors.interface import describe
from rvd.detectors.running import RunCounts, detect_dataset
from rvd.errors import DataError, UserError
from rvd.evaluation.coco import CocoDetections, parse_results, results_to_json

#: The systems every dataset brings with it, and the file each reads.
BUILTIN = ("detector", "combined", "labels")
_DETECTION_KIND = {"detector": "wide", "combined": "combined"}
_SAFE = re.compile(r"[^A-Za-z0-9_.+-]+")


def safe_name(name: str) -> str:
    """A system's name as a file name (``model:none`` -> ``model_none``)."""
    return _SAFE.sub("_", name)


def dataset_image_ids(ds: Dataset, splits: Sequence[str] = SPLITS) -> dict[int, str]:
    """{image id: split} of the frames of ``splits``."""
    out: dict[int, str] = {}
    for split in splits:
        if ds.manifest["splits"].get(split):
            for f in ds.split(split).frames:
                out[int(f["image_id"])] = split
    return out


def checked_results(ds: Dataset, data: Any, source: str, splits: Sequence[str] = SPLITS) -> list[dict[str, Any]]:
    """COCO results (JSON bytes or a list) checked against the dataset, as the list every system's scoring reads.

    Refused in one :class:`DataError` line naming ``source`` and the entry: a result of an image the dataset
    does not have, or of a category that is not one of its classes. Results of the dataset's other splits
    (images of it, but not of ``splits``) are left out. Boxes are rounded to 1e-3 px (as written by
    :func:`rvd.evaluation.coco.results_to_json`), so every route gives the same numbers."""
    dets = parse_results(data, source=source)
    return _checked(ds, dets, source, splits)


def _checked(ds: Dataset, dets: CocoDetections, source: str, splits: Sequence[str]) -> list[dict[str, Any]]:
    every = dataset_image_ids(ds, SPLITS)
    wanted = dataset_image_ids(ds, splits)
    ids = dets.image_ids
    known = np.isin(ids, np.fromiter(every, dtype=np.int64, count=len(every)))
    if not known.all():
        k = int(np.flatnonzero(~known)[0])
        raise DataError(f"{source}: results[{k}].image_id: image {int(ids[k])} is not one of the dataset's images "
                        f"({int((~known).sum())} of {len(ids)} results name images {ds.path.name} does not have)")
    classes = np.array(sorted(int(c["id"]) for c in ds.classes), dtype=np.int64)
    good = np.isin(dets.category_ids, classes)
    if not good.all():
        k = int(np.flatnonzero(~good)[0])
        names = ", ".join(f"{c['id']} = {c['name']}" for c in ds.classes)
        raise DataError(f"{source}: results[{k}].category_id: category {int(dets.category_ids[k])} is not a class "
                        f"of the dataset ({names})")
    keep = np.isin(ids, np.fromiter(wanted, dtype=np.int64, count=len(wanted)))
    return results_to_json(ids[keep], dets.category_ids[keep], dets.boxes_xyxy_px[keep], dets.scores[keep])


class System:
    """A named source of COCO results on a dataset (module docstring)."""

    name: str = ""
    route: str = ""

    def results(self, ds: Dataset, splits: Sequence[str] = SPLITS, *, level: int = 0,
                work_dir: Path | None = None) -> list[dict[str, Any]]:
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "route": self.route}

    def trained_on(self) -> list[dict[str, Any]] | None:
        """The drives (scenario, seed) the system's training saw; None when it does not say."""
        return None

    def close(self) -> None:
        """Let go of what the system holds (a detector's model); called once, after the last dataset."""


class BuiltinSystem(System):
    """The emulated detector, the combined detections or the automatic labels: files in the dataset."""

    route = "built in"

    def __init__(self, name: str) -> None:
        if name not in BUILTIN:
            raise UserError(f"system {name!r}: expected one of {', '.join(BUILTIN)}")
        self.name = name

    def results(self, ds: Dataset, splits: Sequence[str] = SPLITS, *, level: int = 0,
                work_dir: Path | None = None) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        for split in splits:
            if not ds.manifest["splits"].get(split):
                continue
            if self.name in _DETECTION_KIND:
                out += json.loads(ds.detections_path(split, _DETECTION_KIND[self.name]).read_text())
            else:
                labels = json.loads(ds.labels_path(split).read_text())
                out += [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
                         "score": a["score"]} for a in labels["annotations"]]
        return checked_results(ds, out, f"{ds.path} ({self.name})", splits)

    def trained_on(self) -> list[dict[str, Any]] | None:
        return []  # the emulated detector is not trained on drives: its errors are drawn per frame


class FileSystem(System):
    """``--detections NAME=FILE``: COCO results against the dataset's image ids; ``{level}`` in FILE is the
    stress level's index."""

    route = "file"

    def __init__(self, name: str, pattern: str) -> None:
        self.name = name
        self.pattern = pattern

    def path(self, level: int) -> Path:
        return Path(self.pattern.replace("{level}", str(level)))

    def results(self, ds: Dataset, splits: Sequence[str] = SPLITS, *, level: int = 0,
                work_dir: Path | None = None) -> list[dict[str, Any]]:
        from rvd.evaluation.coco import _read_bytes

        path = self.path(level)
        return checked_results(ds, _read_bytes(path), str(path), splits)

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "route": self.route, "file": Path(self.pattern).name}


class PythonSystem(System):
    """An in-process detector (:mod:`rvd.detectors.interface`), run over the dataset's frames."""

    route = "python"

    def __init__(self, detector: Any, *, factory: str | None = None, args: dict[str, Any] | None = None,
                 name: str | None = None) -> None:
        self.detector = detector
        self.name = name or detector.name
        self.factory = factory
        self.args = dict(args or {})
        self.counts: list[RunCounts] = []

    def results(self, ds: Dataset, splits: Sequence[str] = SPLITS, *, level: int = 0,
                work_dir: Path | None = None) -> list[dict[str, Any]]:
        counts = RunCounts()
        self.counts.append(counts)
        out = detect_dataset(self.detector, ds, splits, where=f"detector {self.name}", counts=counts)
        return checked_results(ds, out, f"detector {self.name}", splits)

    def describe(self) -> dict[str, Any]:
        out = {"name": self.name, "route": self.route, "detector": describe(self.detector)}
        if self.factory:
            out["factory"] = self.factory
            out["args"] = self.args
        return out

    def trained_on(self) -> list[dict[str, Any]] | None:
        t = getattr(self.detector, "trained_on", None)
        return None if t is None else [dict(x) for x in t]

    def close(self) -> None:
        close = getattr(self.detector, "close", None)
        if callable(close):
            close()


def parse_detections_arg(item: str) -> FileSystem:
    """``NAME=FILE`` (``--detections``) as a :class:`FileSystem`; a one-line error otherwise."""
    name, sep, file = item.partition("=")
    if not sep or not name or not file or _SAFE.search(name):
        raise UserError(f"--detections {item}: expected NAME=FILE (NAME of letters, digits, '_', '.', '+', '-')")
    return FileSystem(name, file)


def check_names(systems: Sequence[System]) -> None:
    """Refuse two systems of one name (one line)."""
    seen: set[str] = set()
    for s in systems:
        if s.name in seen:
            raise UserError(f"system {s.name!r}: given twice; give the detectors different names")
        seen.add(s.name)
