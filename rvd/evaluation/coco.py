"""COCO-format truth and results, read and written with clear errors (issue 7, evaluation).

Truth: ``{"images": [{"id", "width", "height", ...}], "annotations": [{"image_id",
"category_id", "bbox": [x, y, w, h], ...}], "categories": [{"id", "name"}]}``; results: a list of
``{"image_id", "category_id", "bbox": [x, y, w, h], "score"}``. Boxes are in pixels of the image,
continuous (area ``w * h``). Anything malformed is a :class:`rvd.errors.DataError` with one line
naming the file, the entry and the field. Parsing is vectorised after one pass that pulls the
fields out of the dicts, so a million results take about a second.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvd.atomic import read_json
from rvd.boxes import xyxy_to_xywh
from rvd.errors import DataError


@dataclass(frozen=True)
class CocoTruth:
    """Parsed COCO truth: images (I,) with sizes in px, annotations (A,) as xyxy px, categories."""

    image_ids: NDArray[np.int64]
    widths_px: NDArray[np.float64]
    heights_px: NDArray[np.float64]
    categories: dict[int, str]
    ann_image_ids: NDArray[np.int64]
    ann_category_ids: NDArray[np.int64]
    ann_boxes_xyxy_px: NDArray[np.float64]


@dataclass(frozen=True)
class CocoDetections:
    """Parsed COCO results (D,): image ids, category ids, boxes xyxy px, scores."""

    image_ids: NDArray[np.int64]
    category_ids: NDArray[np.int64]
    boxes_xyxy_px: NDArray[np.float64]
    scores: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.scores.shape[0])


def _fail(source: str, where: str, reason: str) -> DataError:
    return DataError(f"{source}: {where}: {reason}")


def _numbers(values: list[Any], source: str, where: str, width: int | None) -> NDArray[np.float64]:
    if not values:  # an image set with no boxes, or a detector that found nothing
        return np.zeros((0, width) if width is not None else (0,), dtype=np.float64)
    try:
        a = np.array(values, dtype=np.float64)
        if width is not None and a.shape != (len(values), width):
            raise ValueError
    except (TypeError, ValueError):
        for k, v in enumerate(values):
            ok = isinstance(v, list) and len(v) == width if width else isinstance(v, int | float)
            if ok and width:
                ok = all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
            if not ok or isinstance(v, bool):
                raise _fail(source, where.format(k), f"expected {width or 1} number(s), got {v!r}") from None
        raise _fail(source, where.format("?"), "malformed numbers") from None
    bad = ~np.isfinite(a).reshape(len(values), -1).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise _fail(source, where.format(k), f"not finite: {values[k]!r}")
    return a


def _field(entries: Sequence[Any], key: str, source: str, what: str) -> list[Any]:
    try:
        return [e[key] for e in entries]
    except (KeyError, TypeError):
        for k, e in enumerate(entries):
            if not isinstance(e, Mapping):
                raise _fail(source, f"{what}[{k}]", f"expected an object, got {type(e).__name__}") from None
            if key not in e:
                raise _fail(source, f"{what}[{k}].{key}", "missing") from None
        raise


def _ints(values: list[Any], source: str, where: str) -> NDArray[np.int64]:
    bad = [k for k, v in enumerate(values) if not isinstance(v, int) or isinstance(v, bool)]
    if bad:
        raise _fail(source, where.format(bad[0]), f"expected an integer, got {values[bad[0]]!r}")
    return np.array(values, dtype=np.int64).reshape(-1)


def _xywh_to_xyxy(b: NDArray[np.float64], source: str, where: str) -> NDArray[np.float64]:
    b = b.reshape(-1, 4)
    bad = (b[:, 2] <= 0) | (b[:, 3] <= 0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise _fail(source, where.format(k), f"width and height must be > 0, got {b[k].tolist()}")
    return np.column_stack([b[:, 0], b[:, 1], b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]])


def parse_truth(data: Any, *, source: str = "<truth>") -> CocoTruth:
    """Parse COCO truth (a dict as loaded from JSON); DataError naming ``source`` and the field."""
    if not isinstance(data, Mapping):
        raise _fail(source, "-", f"expected a COCO object with images, annotations, categories, got "
                                 f"{type(data).__name__}")
    for key in ("images", "annotations", "categories"):
        if not isinstance(data.get(key), list):
            raise _fail(source, key, "missing or not a list")
    images, anns, cats = data["images"], data["annotations"], data["categories"]
    image_ids = _ints(_field(images, "id", source, "images"), source, "images[{}].id")
    widths = _numbers(_field(images, "width", source, "images"), source, "images[{}].width", None)
    heights = _numbers(_field(images, "height", source, "images"), source, "images[{}].height", None)
    bad = (widths <= 0) | (heights <= 0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise _fail(source, f"images[{k}]", f"width and height must be > 0, got {widths[k]} x {heights[k]}")
    uniq, counts = np.unique(image_ids, return_counts=True)
    if (counts > 1).any():
        raise _fail(source, "images", f"image id {int(uniq[counts > 1][0])} appears more than once")
    cat_ids = _ints(_field(cats, "id", source, "categories"), source, "categories[{}].id")
    names = _field(cats, "name", source, "categories")
    categories = {int(i): str(n) for i, n in zip(cat_ids.tolist(), names, strict=True)}
    ann_img = _ints(_field(anns, "image_id", source, "annotations"), source, "annotations[{}].image_id")
    ann_cat = _ints(_field(anns, "category_id", source, "annotations"), source, "annotations[{}].category_id")
    boxes = _numbers(_field(anns, "bbox", source, "annotations"), source, "annotations[{}].bbox", 4)
    boxes = _xywh_to_xyxy(boxes, source, "annotations[{}].bbox")
    if ann_img.size:
        missing = ~np.isin(ann_img, image_ids)
        if missing.any():
            k = int(np.flatnonzero(missing)[0])
            raise _fail(source, f"annotations[{k}].image_id", f"image {int(ann_img[k])} is not in images")
        unknown = ~np.isin(ann_cat, cat_ids)
        if unknown.any():
            k = int(np.flatnonzero(unknown)[0])
            raise _fail(source, f"annotations[{k}].category_id", f"category {int(ann_cat[k])} is not in categories")
    return CocoTruth(image_ids, widths, heights, categories, ann_img, ann_cat, boxes)


def parse_results(data: Any, *, source: str = "<results>") -> CocoDetections:
    """Parse a COCO results list; DataError naming ``source``, the entry and the field."""
    if not isinstance(data, list):
        raise _fail(source, "-", f"expected a list of results, got {type(data).__name__}")
    img = _ints(_field(data, "image_id", source, "results"), source, "results[{}].image_id")
    cat = _ints(_field(data, "category_id", source, "results"), source, "results[{}].category_id")
    boxes = _numbers(_field(data, "bbox", source, "results"), source, "results[{}].bbox", 4)
    scores = _numbers(_field(data, "score", source, "results"), source, "results[{}].score", None)
    return CocoDetections(img, cat, _xywh_to_xyxy(boxes, source, "results[{}].bbox"), scores.reshape(-1))


def _load(path: str | Path) -> Any:
    return read_json(path)


def load_truth_json(path: str | Path) -> dict[str, Any]:
    """The truth file as a dict, validated (DataError naming the file otherwise)."""
    data = _load(path)
    parse_truth(data, source=str(path))
    return data


def load_results_json(path: str | Path) -> list[dict[str, Any]]:
    """The results file as a list, validated (DataError naming the file otherwise)."""
    data = _load(path)
    parse_results(data, source=str(path))
    return data


def load_truth(path: str | Path) -> CocoTruth:
    return parse_truth(_load(path), source=str(path))


def load_results(path: str | Path) -> CocoDetections:
    return parse_results(_load(path), source=str(path))


def results_to_json(image_ids: Any, category_ids: Any, boxes_xyxy_px: Any, scores: Any) -> list[dict[str, Any]]:
    """COCO result dicts from arrays (D,), (D,), (D, 4) xyxy px, (D,)."""
    xywh = xyxy_to_xywh(boxes_xyxy_px).round(3).tolist()
    return [{"image_id": i, "category_id": c, "bbox": bb, "score": s}
            for i, c, bb, s in zip(np.asarray(image_ids).tolist(), np.asarray(category_ids).tolist(), xywh,
                                   np.asarray(scores, dtype=np.float64).tolist(), strict=True)]


