"""COCO-format truth and results, decoded strictly by type, with one-line errors (issue 7; issue 16).

Truth: ``{"images": [{"id", "width", "height", ...}], "annotations": [{"image_id",
"category_id", "bbox": [x, y, w, h], ...}], "categories": [{"id", "name"}]}``; results: a list of
``{"image_id", "category_id", "bbox": [x, y, w, h], "score"}``. Boxes are in pixels of the image,
continuous (area ``w * h``). Other keys (``file_name``, ``area``, ``iscrowd``, ...) are allowed and
ignored. The rules (docs/evaluation.md, "COCO input"):

* types are checked before anything is converted: ids are JSON integers (64-bit), sizes, boxes and
  scores JSON numbers; a string (``"0.5"``, ``["11", "10", "50", "40"]``), a boolean, null or a
  float where an integer is due is refused, never coerced;
* every number is finite (``NaN`` / ``Infinity`` literals and overflowing ones such as ``1e999`` are
  refused); widths, heights and box sizes are > 0;
* image ids, category ids and category names are unique; every annotation's image and category are
  in the truth;
* :func:`check_results` (``rvd evaluate``) refuses results of an image the truth does not have, and
  results of categories it does not have unless told to leave them out (then it says how many).

Anything malformed is a :class:`rvd.errors.DataError` of one line ``FILE: WHERE: REASON``, WHERE the
entry and field (``annotations[3].bbox[0]: expected a number, got str``).

Decoding: JSON bytes go straight into typed :mod:`msgspec` structs (strict: no str -> number
coercion, no bool for a number), which is both the type check and a parser several times faster than
the standard ``json`` module (benchmarks/bench_eval.py ``--json``); Python objects already in memory
(``parse_truth(dict)``) are checked by the same structs with ``msgspec.convert``. The structs are
then read into arrays once, and the value checks are vectorised.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass
from operator import attrgetter
from pathlib import Path
from typing import Annotated, Any, TypeVar

import msgspec
import numpy as np
from numpy.typing import NDArray

from rvd.atomic import parse_json, read_json
from rvd.boxes import xyxy_to_xywh
from rvd.errors import DataError

T = TypeVar("T")

#: A JSON integer that fits numpy's int64 (a larger one would overflow when the ids become an array).
_Int64 = Annotated[int, msgspec.Meta(ge=-(2**63), le=2**63 - 1)]
#: ``[x, y, w, h]``, pixels.
_Box = tuple[float, float, float, float]


# The file's shapes. gc=False: a results file holds a million of them, and they never form cycles.
class _Image(msgspec.Struct, gc=False):
    id: _Int64
    width: float
    height: float


class _Annotation(msgspec.Struct, gc=False):
    image_id: _Int64
    category_id: _Int64
    bbox: _Box


class _Category(msgspec.Struct, gc=False):
    id: _Int64
    name: str


class _Truth(msgspec.Struct):
    images: list[_Image]
    annotations: list[_Annotation]
    categories: list[_Category]


class _Result(msgspec.Struct, gc=False):
    image_id: _Int64
    category_id: _Int64
    bbox: _Box
    score: float


#: The strict decoders of a truth file and a results file (msgspec structs above; benchmarks/bench_eval.py).
TRUTH_DECODER = msgspec.json.Decoder(_Truth)
RESULTS_DECODER = msgspec.json.Decoder(list[_Result])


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

    def subset(self, keep: NDArray[np.bool_]) -> CocoDetections:
        """The detections where ``keep`` (D,) bool is true, in their order."""
        return CocoDetections(self.image_ids[keep], self.category_ids[keep], self.boxes_xyxy_px[keep],
                              self.scores[keep])


def _fail(source: str, where: str, reason: str) -> DataError:
    return DataError(f"{source}: {where}: {reason}")


# --------------------------------------------------------------------------------------------------
# msgspec's errors as the project's one line
# --------------------------------------------------------------------------------------------------

_KINDS = {"float": "a number", "int": "an integer", "str": "a string", "array": "an array",
          "object": "an object", "bool": "a boolean", "null": "null"}
_AT = re.compile(r"^(?P<reason>.*?)(?: - at `(?P<key>key` in `)?\$(?P<path>[^`]*)`)?$", re.DOTALL)


def _where(path: str, root: str) -> str:
    """``$.annotations[3].bbox[0]`` (as ``path`` ``.annotations[3].bbox[0]``) -> ``annotations[3].bbox[0]``;
    a path into a list at the root (``[3].score``) is prefixed by ``root`` (``results[3].score``)."""
    if path.startswith("."):
        return path[1:]
    return f"{root}{path}" if path or root else "-"


def _reason(text: str) -> str:
    """msgspec's reason in the project's words ("expected a number, got str")."""
    if m := re.fullmatch(r"Expected `(\w+)`, got `([\w.]+)`", text):
        return f"expected {_KINDS.get(m[1], m[1])}, got {m[2]}"
    if m := re.fullmatch(r"Expected `array` of length (\d+)(?:, got (\d+))?", text):
        return f"expected {m[1]} numbers (an array [x, y, w, h])" + (f", got {m[2]}" if m[2] else "")
    if re.fullmatch(r"Expected `int` [<>]= -?\d+", text):
        return "expected an integer that fits in 64 bits"
    if text == "Number out of range":
        return "not finite (a number beyond the range of a 64-bit float)"
    if text == "Expected `str`":
        return "keys must be strings"
    return text.replace("`", "")[:1].lower() + text.replace("`", "")[1:]


def _validation_error(exc: msgspec.ValidationError, source: str, root: str) -> DataError:
    m = _AT.match(str(exc))
    assert m is not None  # the pattern matches any text
    reason, path = m["reason"], m["path"] or ""
    where = _where(path, root) if m["path"] is not None else (root or "-")
    if missing := re.fullmatch(r"Object missing required field `(\w+)`", reason):
        where = missing[1] if where == "-" else f"{where}.{missing[1]}"
        return _fail(source, where, "missing")
    return _fail(source, where, _reason(reason))


def _decode(data: Any, decoder: msgspec.json.Decoder, tp: type[T], source: str, root: str) -> T:
    """``data`` (JSON bytes, or Python objects as ``json.loads`` gives them) as the typed ``tp``."""
    try:
        if isinstance(data, bytes | bytearray | memoryview):
            try:
                return decoder.decode(data)
            except msgspec.DecodeError:
                # Not JSON to msgspec. The standard parser says where (line, column; not UTF-8), or, when it
                # takes the text (NaN and Infinity literals, which JSON does not have), gives the objects
                # so that the finite checks name the entry.
                data = parse_json(bytes(data), source=source)
        return msgspec.convert(data, tp, strict=True)
    except msgspec.ValidationError as exc:
        raise _validation_error(exc, source, root) from None


# --------------------------------------------------------------------------------------------------
# Value checks, vectorised
# --------------------------------------------------------------------------------------------------

def _finite(a: NDArray[np.float64], source: str, where: str) -> None:
    """``a`` (N,) or (N, k): refuse the first row holding NaN or an infinity, naming it (``where`` has a ``{}``)."""
    if a.size == 0:
        return
    bad = ~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise _fail(source, where.format(k), f"not finite: {a[k].tolist()}")


def _boxes(entries: list[Any], source: str, where: str) -> NDArray[np.float64]:
    """(N, 4) float64 xyxy px of the entries' ``bbox`` ``[x, y, w, h]``: finite, w and h > 0."""
    n = len(entries)
    xywh = np.fromiter(itertools.chain.from_iterable(map(attrgetter("bbox"), entries)), np.float64,
                       4 * n).reshape(n, 4)
    _finite(xywh, source, where)
    bad = (xywh[:, 2] <= 0) | (xywh[:, 3] <= 0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise _fail(source, where.format(k), f"width and height must be > 0, got {xywh[k].tolist()}")
    with np.errstate(over="ignore"):  # refused just below, with the entry
        xyxy = np.column_stack([xywh[:, :2], xywh[:, :2] + xywh[:, 2:]])
    huge = ~np.isfinite(xyxy[:, 2:]).all(axis=1)
    if huge.any():
        k = int(np.flatnonzero(huge)[0])
        raise _fail(source, where.format(k), f"x + w or y + h is not finite, got {xywh[k].tolist()}")
    return xyxy


def _column(entries: list[Any], name: str, dtype: Any) -> NDArray[Any]:
    return np.fromiter(map(attrgetter(name), entries), dtype, len(entries))


def _unique(ids: NDArray[np.int64], source: str, where: str, what: str) -> None:
    """Refuse the first id that appears twice, naming both entries (``where`` like ``"images[{}].id"``)."""
    if ids.size < 2:
        return
    order = np.argsort(ids, kind="stable")
    dup = np.flatnonzero(ids[order][1:] == ids[order][:-1])
    if dup.size:
        later = order[dup + 1]
        k = int(later.min())  # the first entry (in file order) that repeats an earlier one
        first = int(np.flatnonzero(ids == ids[k])[0])
        raise _fail(source, where.format(k), f"{what} {int(ids[k])} appears more than once "
                                             f"(also {where.split('.', maxsplit=1)[0].format(first)})")


def _categories(cats: list[_Category], source: str) -> dict[int, str]:
    ids = _column(cats, "id", np.int64)
    _unique(ids, source, "categories[{}].id", "category id")
    seen: dict[str, int] = {}
    for k, c in enumerate(cats):
        try:
            c.name.encode("utf-8")
        except UnicodeEncodeError:  # a lone surrogate, which the standard parser lets through
            raise _fail(source, f"categories[{k}].name", "not valid Unicode (a lone surrogate)") from None
        if c.name in seen:
            raise _fail(source, f"categories[{k}].name", f"{c.name!r} is also the name of categories[{seen[c.name]}]")
        seen[c.name] = k
    return {int(c.id): c.name for c in cats}


def _in(values: NDArray[np.int64], allowed: NDArray[np.int64]) -> NDArray[np.bool_]:
    return np.isin(values, allowed) if values.size else np.zeros(0, dtype=bool)


# --------------------------------------------------------------------------------------------------
# Truth and results
# --------------------------------------------------------------------------------------------------

def parse_truth(data: Any, *, source: str = "<truth>") -> CocoTruth:
    """Parse COCO truth: JSON bytes, or the dict ``json.loads`` gives; DataError naming ``source``, the entry
    and the field (the rules of the module docstring)."""
    t = _decode(data, TRUTH_DECODER, _Truth, source, "")
    images, anns = t.images, t.annotations
    image_ids = _column(images, "id", np.int64)
    widths = _column(images, "width", np.float64)
    heights = _column(images, "height", np.float64)
    _finite(np.column_stack([widths, heights]), source, "images[{}]")
    bad = (widths <= 0) | (heights <= 0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise _fail(source, f"images[{k}]", f"width and height must be > 0, got {widths[k]} x {heights[k]}")
    _unique(image_ids, source, "images[{}].id", "image id")
    categories = _categories(t.categories, source)
    ann_img = _column(anns, "image_id", np.int64)
    ann_cat = _column(anns, "category_id", np.int64)
    boxes = _boxes(anns, source, "annotations[{}].bbox")
    missing = ~_in(ann_img, image_ids)
    if missing.any():
        k = int(np.flatnonzero(missing)[0])
        raise _fail(source, f"annotations[{k}].image_id", f"image {int(ann_img[k])} is not in images")
    unknown = ~_in(ann_cat, np.array(sorted(categories), dtype=np.int64))
    if unknown.any():
        k = int(np.flatnonzero(unknown)[0])
        raise _fail(source, f"annotations[{k}].category_id", f"category {int(ann_cat[k])} is not in categories")
    return CocoTruth(image_ids, widths, heights, categories, ann_img, ann_cat, boxes)


def parse_results(data: Any, *, source: str = "<results>") -> CocoDetections:
    """Parse COCO results: JSON bytes, or the list ``json.loads`` gives; DataError naming ``source``, the
    entry (``results[k]``) and the field."""
    rows = _decode(data, RESULTS_DECODER, list[_Result], source, "results")
    scores = _column(rows, "score", np.float64)
    _finite(scores, source, "results[{}].score")
    return CocoDetections(_column(rows, "image_id", np.int64), _column(rows, "category_id", np.int64),
                          _boxes(rows, source, "results[{}].bbox"), scores)


def check_results(truth: CocoTruth, detections: CocoDetections, *, source: str = "<results>",
                  ignore_unknown_categories: bool = False) -> tuple[CocoDetections, str | None]:
    """``detections`` checked against ``truth``: (the detections to score, a note or None).

    A result of an image the truth does not have is a DataError naming the entry. Results of categories
    the truth does not have are a DataError saying how many and the first ids, unless
    ``ignore_unknown_categories``: then they are left out and the note says so (one line naming
    ``source``). Entries are numbered as in the file (``results[k]``).
    """
    stray = ~_in(detections.image_ids, truth.image_ids)
    if stray.any():
        k = int(np.flatnonzero(stray)[0])
        raise _fail(source, f"results[{k}].image_id",
                    f"image {int(detections.image_ids[k])} is not among the truth's images "
                    f"({int(stray.sum())} of {len(detections)} results are of images not in the truth)")
    known = _in(detections.category_ids, np.array(sorted(truth.categories), dtype=np.int64))
    if known.all():
        return detections, None
    bad = np.flatnonzero(~known)
    ids, first = np.unique(detections.category_ids[bad], return_index=True)
    shown = ", ".join(str(int(i)) for i in ids[np.argsort(first)][:5]) + (", ..." if ids.size > 5 else "")
    count, what = f"{bad.size} of {len(detections)} results", f"of categories not in the truth (ids {shown})"
    if not ignore_unknown_categories:
        raise _fail(source, f"results[{int(bad[0])}].category_id",
                    f"{count} are {what}; give --ignore-unknown-categories to leave them out")
    return detections.subset(known), f"{source}: left out {count} {what}"


# --------------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------------

def _read_bytes(path: str | Path) -> bytes:
    """The file's bytes; missing, a folder or unreadable is one DataError line naming it (as read_json)."""
    p = Path(path)
    try:
        return p.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{p}: missing") from None
    except IsADirectoryError:
        raise DataError(f"{p}: is a folder, not a JSON file") from None
    except OSError as exc:
        raise DataError(f"{p}: cannot be read: {exc.strerror or exc}") from None


def load_truth_json(path: str | Path) -> dict[str, Any]:
    """The truth file as a dict, validated (DataError naming the file otherwise)."""
    data = read_json(path)
    parse_truth(data, source=str(path))
    return data


def load_results_json(path: str | Path) -> list[dict[str, Any]]:
    """The results file as a list, validated (DataError naming the file otherwise)."""
    data = read_json(path)
    parse_results(data, source=str(path))
    return data


def load_truth(path: str | Path) -> CocoTruth:
    """The COCO truth file at ``path``, decoded strictly (:func:`parse_truth`)."""
    return parse_truth(_read_bytes(path), source=str(path))


def load_results(path: str | Path) -> CocoDetections:
    """The COCO results file at ``path``, decoded strictly (:func:`parse_results`)."""
    return parse_results(_read_bytes(path), source=str(path))


def results_to_json(image_ids: Any, category_ids: Any, boxes_xyxy_px: Any, scores: Any) -> list[dict[str, Any]]:
    """COCO result dicts from arrays (D,), (D,), (D, 4) xyxy px, (D,)."""
    xywh = xyxy_to_xywh(boxes_xyxy_px).round(3).tolist()
    return [{"image_id": i, "category_id": c, "bbox": bb, "score": s}
            for i, c, bb, s in zip(np.asarray(image_ids).tolist(), np.asarray(category_ids).tolist(), xywh,
                                   np.asarray(scores, dtype=np.float64).tolist(), strict=True)]
