"""AP and recall at a fixed precision binned by what makes an object hard (distance, box height), per class.

The stress tests (issue 15) score against the truth, whose boxes carry their distance
(``depth_m``), and whether a person could see them (``perceivable``). One matching per class
(:func:`rvd.evaluation.ap.match_class`, the VOC rules of :mod:`rvd.evaluation.ap`) serves every
bin of every binning; the TP/FP flags of all bins of a binning are formed in one broadcast pass
(:func:`rvd.evaluation.ap.count_detections`), and AP comes from
:class:`rvd.evaluation.ap.Counted`, so a bin's AP is ap.py's AP with the bin as its category.

The rules (docs/evaluation.md):

* **Bins.** A :class:`Binning` has increasing edges ``e0 < e1 < ... < eK``; bin k holds the
  values ``e_k <= v < e_(k+1)``: a value exactly on an edge belongs to the upper bin, as in
  ap.py's size categories (small < 0.25 %, medium from 0.25 %). The last edge may be ``inf``
  (an open bin, "64+ px"). A value below ``e0``, at or above a finite last edge, or NaN is in
  no bin; such truth is counted (``n_outside``) and, like truth outside a size category, is not
  missed by any bin, and a detection that matches it is ignored. Defaults: distance 0, 25, 50,
  ..., 200 m and beyond (:data:`DISTANCE_EDGES_M`); box height 2-4, 4-8, 8-16, 16-32, 32-64,
  64+ px (:data:`HEIGHT_EDGES_PX`), the height being ``y2 - y1`` of the box in pixels.
* **Which bin a detection belongs to.** A detection whose best truth box has IoU >= 0.5 (a
  *hit*) belongs to that box's bin, in every binning: it is the TP of its bin, a duplicate
  (an FP) of its bin, or, where the box is in no bin or not perceivable, ignored everywhere.
  A detection that hits nothing (an FP) belongs to the bin of its *own* value: its box height
  for the height bins, and for another attribute the value the caller gives for it in
  ``det_attributes`` (e.g. a distance estimated from the box height with
  :func:`distance_from_height_m`). Where the caller gives none (detections have no distance of
  their own), an unmatched detection is an FP in *every* bin of that binning: a bin's precision
  is then a lower bound and its recall is unaffected. So with own values every detection is in
  at most one bin, and the bins' TPs and FPs add up to the "all" row's (for truth in some bin).
* **Non-perceivable truth** is never mixed in: it is scored as an *ignore* region, the way
  ap.py treats truth outside a category (not missed; a detection matching it is neither TP nor
  FP), and counted apart in every row: ``n_nonperceivable`` boxes, of which
  ``n_nonperceivable_found`` were matched by some detection (at any score). AP, recall and
  ``n_truth`` are of the perceivable truth only.
* **Empty bins**: no perceivable truth in the bin, AP and recall are ``None`` (null in JSON),
  never 0.
* **Recall at a fixed precision** (default :data:`DEFAULT_PRECISION`, 0.5): the highest recall
  of a point of the bin's PR curve whose precision is >= the level, i.e. the recall at the lowest
  score threshold that still keeps that precision; 0 when no point reaches it
  (:func:`rvd.evaluation.bootstrap.recall_at_precision`).
* Each class also has an "all" row (all perceivable truth, no binning): with every box
  perceivable it is ap.py's "all".

With ``resamples`` > 0 every AP and recall gets its 95 % bootstrap interval over images
(:mod:`rvd.evaluation.bootstrap`), all bins and classes from the same resamples.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rvd.errors import DataError
from rvd.evaluation.ap import IOU_THRESHOLD, Counted, count_detections, counted, image_positions, match_class
from rvd.evaluation.bootstrap import (
    DEFAULT_LEVEL,
    image_resamples,
    paired_difference,
    percentile_interval,
    recall_at_precision,
    resampled_metrics,
)
from rvd.evaluation.coco import parse_results, parse_truth

#: Distance bins, metres: 0-25, 25-50, ..., 175-200, 200+ (the long beam reaches 174 m).
DISTANCE_EDGES_M: tuple[float, ...] = (0.0, 25.0, 50.0, 75.0, 100.0, 125.0, 150.0, 175.0, 200.0, math.inf)
#: Box-height bins, pixels: 2-4, 4-8, 8-16, 16-32, 32-64, 64+.
HEIGHT_EDGES_PX: tuple[float, ...] = (2.0, 4.0, 8.0, 16.0, 32.0, 64.0, math.inf)
#: Precision at which recall is read off the curve.
DEFAULT_PRECISION = 0.5
#: The attribute every box has from its own pixels.
HEIGHT = "height_px"


@dataclass(frozen=True)
class Binning:
    """Bins of one attribute: bin k is ``edges[k] <= value < edges[k + 1]`` (module docstring)."""

    attribute: str
    edges: tuple[float, ...]
    unit: str = ""

    def __post_init__(self) -> None:
        e = np.asarray(self.edges, dtype=np.float64)
        ok = e.ndim == 1 and e.size >= 2 and np.isfinite(e[:-1]).all() and not np.isnan(e[-1])
        if not ok or not (e[1:] > e[:-1]).all():
            raise ValueError(f"{self.attribute}: edges must be >= 2 increasing numbers (only the last may be inf), "
                             f"got {list(self.edges)}")

    @property
    def n_bins(self) -> int:
        return len(self.edges) - 1

    def index(self, values: ArrayLike) -> NDArray[np.int64]:
        """(N,) bin of each value, -1 for none (below the first edge, at or above a finite last, NaN)."""
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        k = np.searchsorted(np.asarray(self.edges, dtype=np.float64), v, side="right") - 1
        k[(k >= self.n_bins) | np.isnan(v)] = -1
        return k.astype(np.int64)

    def labels(self) -> list[str]:
        """``"25-50 m"``, ..., ``"200+ m"``."""
        unit = f" {self.unit}" if self.unit else ""
        out = []
        for lo, hi in zip(self.edges[:-1], self.edges[1:], strict=True):
            out.append(f"{lo:g}+{unit}" if math.isinf(hi) else f"{lo:g}-{hi:g}{unit}")
        return out


DISTANCE_BINS = Binning("depth_m", DISTANCE_EDGES_M, "m")
HEIGHT_BINS = Binning(HEIGHT, HEIGHT_EDGES_PX, "px")


@dataclass(frozen=True)
class TruthTable:
    """Truth boxes (T,): image index, xyxy px box, class id, perceivable flag, per-box attributes.

    ``attributes`` maps a name (``"depth_m"``, ``"visibility"``, ...) to (T,) float64 values;
    ``height_px`` is always there, from the boxes.
    """

    image: NDArray[np.int64]
    boxes_xyxy_px: NDArray[np.float64]
    category: NDArray[np.int64]
    perceivable: NDArray[np.bool_]
    attributes: Mapping[str, NDArray[np.float64]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.image.shape[0]
        if not (self.boxes_xyxy_px.shape == (n, 4) and self.category.shape == (n,) and self.perceivable.shape == (n,)
                and all(np.shape(v) == (n,) for v in self.attributes.values())):
            raise ValueError("truth: image, boxes, category, perceivable and attributes differ in length")

    def values(self, attribute: str) -> NDArray[np.float64]:
        if attribute == HEIGHT:
            return self.boxes_xyxy_px[:, 3] - self.boxes_xyxy_px[:, 1]
        if attribute not in self.attributes:
            raise ValueError(f"truth: no attribute {attribute!r} (have {sorted(self.attributes)})")
        return np.asarray(self.attributes[attribute], dtype=np.float64)


@dataclass(frozen=True)
class DetectionTable:
    """Scored detections (D,): image index, xyxy px box, class id, score, optional own attributes."""

    image: NDArray[np.int64]
    boxes_xyxy_px: NDArray[np.float64]
    category: NDArray[np.int64]
    scores: NDArray[np.float64]
    attributes: Mapping[str, NDArray[np.float64]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = self.image.shape[0]
        if not (self.boxes_xyxy_px.shape == (n, 4) and self.category.shape == (n,) and self.scores.shape == (n,)
                and all(np.shape(v) == (n,) for v in self.attributes.values())):
            raise ValueError("detections: image, boxes, category, scores and attributes differ in length")

    def values(self, attribute: str) -> NDArray[np.float64] | None:
        """Own values of ``attribute`` (box height from the boxes), or None where the caller gave none."""
        if attribute == HEIGHT:
            return self.boxes_xyxy_px[:, 3] - self.boxes_xyxy_px[:, 1]
        v = self.attributes.get(attribute)
        return None if v is None else np.asarray(v, dtype=np.float64)


def distance_from_height_m(height_px: ArrayLike, focal_px: float, object_height_m: float) -> NDArray[np.float64]:
    """A pinhole distance estimate ``focal_px * object_height_m / height_px`` (m) for detections' own bins.

    ``height_px`` (D,) box heights in the image the boxes are in, ``focal_px`` that image's
    vertical focal length, ``object_height_m`` a nominal height of the class (e.g. 1.5 m for a car).
    """
    h = np.asarray(height_px, dtype=np.float64)
    return focal_px * object_height_m / np.maximum(h, 1e-9)


@dataclass(frozen=True)
class BinRow:
    """The metrics of one bin (or of all truth) of one class.

    ``n_truth`` perceivable truth boxes in the bin; ``n_nonperceivable`` boxes in the bin that
    are not perceivable (scored as ignore regions), ``n_nonperceivable_found`` of them matched by
    a detection; ``n_tp``, ``n_fp`` counted detections; ``ap`` VOC2012 AP and
    ``recall_at_precision`` (None when ``n_truth`` is 0); ``ap_ci``, ``recall_ci`` their
    bootstrap intervals (None without resamples or without a defined resample).
    """

    label: str
    lo: float
    hi: float
    n_truth: int
    n_nonperceivable: int
    n_nonperceivable_found: int
    n_tp: int
    n_fp: int
    ap: float | None
    recall_at_precision: float | None
    ap_ci: tuple[float, float] | None = None
    recall_ci: tuple[float, float] | None = None

    def to_json(self) -> dict[str, Any]:
        # An open end (the "all" row's -inf and +inf, an open last bin) is null: strict JSON has no Infinity.
        return {"bin": self.label, "lo": None if math.isinf(self.lo) else self.lo,
                "hi": None if math.isinf(self.hi) else self.hi,
                "n_truth": self.n_truth, "n_nonperceivable": self.n_nonperceivable,
                "n_nonperceivable_found": self.n_nonperceivable_found, "n_tp": self.n_tp, "n_fp": self.n_fp,
                "ap": self.ap, "ap_ci": None if self.ap_ci is None else list(self.ap_ci),
                "recall_at_precision": self.recall_at_precision,
                "recall_ci": None if self.recall_ci is None else list(self.recall_ci)}


@dataclass(frozen=True)
class ClassBins:
    """One class: its "all" row, and per binning attribute its rows and the truth in no bin."""

    all: BinRow
    bins: dict[str, list[BinRow]]
    n_outside: dict[str, int]

    def to_json(self) -> dict[str, Any]:
        return {"all": self.all.to_json(), "bins": {a: [r.to_json() for r in rows] for a, rows in self.bins.items()},
                "n_outside": dict(self.n_outside)}


@dataclass(frozen=True)
class BinnedMetrics:
    """Binned metrics per class name; how they were computed."""

    classes: dict[str, ClassBins]
    precision_level: float
    binnings: tuple[Binning, ...]
    resamples: int
    seed: int
    level: float
    n_images: int

    def to_json(self) -> dict[str, Any]:
        return {"precision_level": self.precision_level, "n_images": self.n_images,
                "bootstrap": {"resamples": self.resamples, "seed": self.seed, "level": self.level,
                              "method": "image-level bootstrap, percentile interval"} if self.resamples else None,
                "binnings": {b.attribute: {"edges": [None if math.isinf(e) else e for e in b.edges], "unit": b.unit}
                             for b in self.binnings},
                "classes": {name: c.to_json() for name, c in self.classes.items()}}


def _row(label: str, lo: float, hi: float, c: Counted, nonperceivable: NDArray[np.bool_], found: NDArray[np.bool_],
         precision_level: float, weights: NDArray[np.int32] | None, level: float) -> BinRow:
    curve = c.curve()
    rec = None if curve.ap is None else float(recall_at_precision(curve.recall, curve.precision, precision_level))
    ap_ci = rec_ci = None
    if weights is not None and curve.ap is not None:
        ap_b, rec_b = resampled_metrics(c, weights, precision_level=precision_level)
        ap_ci = percentile_interval(ap_b, level)
        rec_ci = percentile_interval(rec_b, level) if rec_b is not None else None
    return BinRow(label, lo, hi, curve.n_truth, int(nonperceivable.sum()), int((nonperceivable & found).sum()),
                  curve.n_tp, curve.n_fp, curve.ap, rec, ap_ci, rec_ci)


@dataclass(frozen=True)
class _ClassCounts:
    """One class's matching, counted for "all" and for every bin of every binning (one pass each)."""

    all: Counted
    nonperceivable: NDArray[np.bool_]
    found: NDArray[np.bool_]
    #: {attribute: [(Counted, in_bin (T,) bool) per bin]}
    bins: dict[str, list[tuple[Counted, NDArray[np.bool_]]]]
    outside: dict[str, int]


def _class_counts(truth: TruthTable, detections: DetectionTable, cid: int, binnings: Sequence[Binning],
                  n_images: int, iou_threshold: float) -> _ClassCounts:
    """Match class ``cid`` once and count TPs and FPs of the "all" row and of every bin (module rules)."""
    gm = truth.category == cid
    dm = detections.category == cid
    m = match_class(detections.image[dm], detections.boxes_xyxy_px[dm], detections.scores[dm], truth.image[gm],
                    truth.boxes_xyxy_px[gm], n_images=n_images, iou_threshold=iou_threshold)
    perceivable = truth.perceivable[gm]
    # a truth box is found when the detection that matches it (the first hit) exists
    found = np.zeros(perceivable.shape, dtype=bool)
    found[m.truth_index[m.first]] = True
    tp, fp = count_detections(m, perceivable, np.ones(m.hit.shape, dtype=bool))
    bins: dict[str, list[tuple[Counted, NDArray[np.bool_]]]] = {}
    outside: dict[str, int] = {}
    safe_idx = np.where(m.truth_index >= 0, m.truth_index, 0)
    for b in binnings:
        gt_bin = b.index(truth.values(b.attribute)[gm])
        own = detections.values(b.attribute)
        ks = np.arange(b.n_bins)[:, None]
        in_bin = gt_bin[None, :] == ks  # (K, T)
        gt_in = in_bin & perceivable[None, :]
        truth_bin = gt_bin[safe_idx] if gt_bin.size else np.full(m.hit.shape, -1)
        if own is None:
            det_in = np.where(m.hit[None, :], truth_bin[None, :] == ks, True)
        else:
            own_bin = b.index(own[dm][m.order])
            det_in = np.where(m.hit[None, :], truth_bin[None, :] == ks, own_bin[None, :] == ks)
        tp_k, fp_k = count_detections(m, gt_in, det_in)  # (K, D): every bin in one pass
        bins[b.attribute] = [(counted(m, tp_k[k], fp_k[k], gt_in[k]), in_bin[k]) for k in range(b.n_bins)]
        outside[b.attribute] = int(((gt_bin < 0) & perceivable).sum())
    return _ClassCounts(counted(m, tp, fp, perceivable), ~perceivable, found, bins, outside)


def _class_names(truth: TruthTable, detections: DetectionTable, class_names: Mapping[int, str] | None
                 ) -> dict[int, str]:
    return dict(class_names) if class_names is not None else {
        int(c): str(int(c)) for c in np.union1d(truth.category, detections.category).tolist()}


def binned_metrics(truth: TruthTable, detections: DetectionTable, *, n_images: int,
                   binnings: Sequence[Binning] = (DISTANCE_BINS, HEIGHT_BINS),
                   precision_level: float = DEFAULT_PRECISION, class_names: Mapping[int, str] | None = None,
                   resamples: int = 0, seed: int = 0, level: float = DEFAULT_LEVEL,
                   iou_threshold: float = IOU_THRESHOLD) -> BinnedMetrics:
    """AP, recall at ``precision_level`` and counts per class and bin (module docstring's rules).

    Images are indices in ``[0, n_images)`` (images without any box count too: they hold FPs,
    and the bootstrap draws them). Classes are those of ``class_names`` (id -> name), else every
    id in the truth or the detections. ``resamples`` > 0 adds bootstrap intervals from
    ``numpy.random.default_rng(seed)``.
    """
    if not 0.0 <= precision_level <= 1.0:
        raise ValueError(f"precision_level: must be in [0, 1], got {precision_level}")
    weights = image_resamples(n_images, resamples, seed) if resamples > 0 else None
    out: dict[str, ClassBins] = {}
    for cid, name in _class_names(truth, detections, class_names).items():
        cc = _class_counts(truth, detections, cid, binnings, n_images, iou_threshold)
        all_row = _row("all", -math.inf, math.inf, cc.all, cc.nonperceivable, cc.found, precision_level, weights,
                       level)
        rows: dict[str, list[BinRow]] = {}
        for b in binnings:
            labels = b.labels()
            rows[b.attribute] = [
                _row(labels[k], b.edges[k], b.edges[k + 1], c, in_bin & cc.nonperceivable, cc.found, precision_level,
                     weights, level) for k, (c, in_bin) in enumerate(cc.bins[b.attribute])]
        out[name] = ClassBins(all_row, rows, cc.outside)
    return BinnedMetrics(out, precision_level, tuple(binnings), resamples, seed, level, n_images)


def binned_paired_differences(truth: TruthTable, detections_a: DetectionTable, detections_b: DetectionTable, *,
                              n_images: int, binning: Binning = DISTANCE_BINS,
                              class_names: Mapping[int, str] | None = None, resamples: int = 1000, seed: int = 0,
                              level: float = DEFAULT_LEVEL, iou_threshold: float = IOU_THRESHOLD
                              ) -> dict[str, dict[str, Any]]:
    """AP of system a minus AP of system b, per class, for "all" and each bin of ``binning``, on the same truth.

    Both systems are counted by the rules of :func:`binned_metrics` and resampled with the same
    image-level bootstrap draws (:func:`rvd.evaluation.bootstrap.paired_difference`), so the
    interval is that of the difference itself. Returns ``{class: {"all": PairedDifference JSON,
    "bins": [{"bin": label, ...PairedDifference JSON}, ...]}}``; an empty bin's difference is null.
    """
    weights = image_resamples(n_images, resamples, seed)
    names = _class_names(truth, detections_a, class_names)
    out: dict[str, dict[str, Any]] = {}
    for cid, name in names.items():
        a = _class_counts(truth, detections_a, cid, (binning,), n_images, iou_threshold)
        b = _class_counts(truth, detections_b, cid, (binning,), n_images, iou_threshold)
        rows = [{"bin": label, **paired_difference(ca, cb, weights, level=level, seed=seed).to_json()}
                for label, (ca, _), (cb, _) in zip(binning.labels(), a.bins[binning.attribute],
                                                   b.bins[binning.attribute], strict=True)]
        out[name] = {"all": paired_difference(a.all, b.all, weights, level=level, seed=seed).to_json(), "bins": rows}
    return out


def tables_from_coco(truth: Mapping[str, Any], results: Sequence[Mapping[str, Any]], *,
                     attributes: Sequence[str] = ("depth_m",),
                     det_attributes: Mapping[str, ArrayLike] | None = None
                     ) -> tuple[TruthTable, DetectionTable, int, dict[int, str]]:
    """Truth and detection tables from COCO truth (dict) and results (list), with the image count and classes.

    Truth annotations may carry ``perceivable`` (bool; True where absent) and each of
    ``attributes`` (a number; NaN where absent, so such a box is in no bin of it).
    ``det_attributes`` gives detections' own values, (D,) in the order of ``results``.
    Raises :class:`rvd.errors.DataError` for malformed input.
    """
    t = parse_truth(truth)
    d = parse_results(list(results))
    img_index = {int(i): k for k, i in enumerate(t.image_ids.tolist())}
    gt_img = np.array([img_index[i] for i in t.ann_image_ids.tolist()], dtype=np.int64)
    try:
        det_img = image_positions(t.image_ids, d.image_ids)
    except ValueError as exc:
        raise DataError(f"<results>: {exc}") from None
    anns = truth["annotations"]
    perceivable = np.array([bool(a.get("perceivable", True)) for a in anns], dtype=bool)
    attrs = {name: np.array([float(a[name]) if a.get(name) is not None else np.nan for a in anns], dtype=np.float64)
             for name in attributes}
    own = {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in (det_attributes or {}).items()}
    return (TruthTable(gt_img, t.ann_boxes_xyxy_px, t.ann_category_ids, perceivable, attrs),
            DetectionTable(det_img, d.boxes_xyxy_px, d.category_ids, d.scores, own),
            len(img_index), dict(t.categories))


__all__ = ["DEFAULT_PRECISION", "DISTANCE_BINS", "DISTANCE_EDGES_M", "HEIGHT", "HEIGHT_BINS", "HEIGHT_EDGES_PX",
           "BinRow", "BinnedMetrics", "Binning", "ClassBins", "DetectionTable", "TruthTable", "binned_metrics",
           "binned_paired_differences",
           "distance_from_height_m", "tables_from_coco"]
