"""VOC2012 average precision by object size (paper V-B): THE one AP implementation in rvd.

Training evaluation (``rvd evaluate``) and label quality (``rvd label-quality``) both score
with this module, so their numbers are comparable. The rules, exactly (issue 7):

* IoU of continuous pixel boxes (``x1, y1, x2, y2``, no +1 convention), threshold 0.5.
* Per class, detections are taken in descending score order (ties keep their input order).
  Each is compared with the truth box of its image and class with which it has the highest
  IoU (the first such box on ties). If that IoU >= 0.5: a truth box outside the size category
  makes the detection *ignored* (neither TP nor FP); an unmatched truth box in the category
  makes it a TP and marks the box matched; an already matched box makes it not a TP.
  Every detection that is neither TP nor ignored is an FP when its own area is in the
  category (for "all": always).
* Truth outside the category is not counted as missed. AP is the area under the precision-
  recall curve with precision at recall r set to the maximum precision at any recall >= r,
  integrated over all recall points (VOC2012, not 11-point). No truth in the category: AP is
  ``None`` (null in JSON).
* Size categories by the box's own area as a fraction of its image's area (paper V-B):
  small < 0.25 %, medium 0.25 % to < 2.5 %, large >= 2.5 %; no minimum size.

Everything is vectorised numpy: the greedy matching of VOC reduces to "the first detection,
in score order, whose best truth box is that box", because each detection only ever looks at
its single best box.

The steps are public so that binned metrics (:mod:`rvd.evaluation.binned`) and the image
bootstrap (:mod:`rvd.evaluation.bootstrap`) score with exactly these rules:
:func:`match_class` matches once, :func:`count_detections` flags TPs and FPs for any
category (or many at once), :class:`Counted` holds what AP needs per image, and
:func:`voc2012_ap_rows` is :func:`voc2012_ap` over many curves at once.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rvd import boxes as bx
from rvd.errors import DataError
from rvd.evaluation.coco import parse_results, parse_truth

#: Size categories, in table order.
SIZE_CATEGORIES: tuple[str, ...] = ("all", "small", "medium", "large")
#: Upper bound (exclusive) of "small", as a fraction of the image area (paper V-B: 0.25 %).
SMALL_MAX_FRACTION = 0.0025
#: Upper bound (exclusive) of "medium" (paper V-B: 2.5 %).
MEDIUM_MAX_FRACTION = 0.025
#: IoU at which a detection counts as finding a truth box (paper V-B).
IOU_THRESHOLD = 0.5


@dataclass(frozen=True)
class PRCurve:
    """A precision-recall curve of one class and size category.

    ``precision``, ``recall`` (K,) float64 and ``scores`` (K,) float64, one point per counted
    detection (TP or FP) in descending score order; ``n_truth`` the truth boxes in the
    category; ``ap`` the VOC2012 AP, or None when ``n_truth`` is 0.
    """

    precision: NDArray[np.float64]
    recall: NDArray[np.float64]
    scores: NDArray[np.float64]
    n_truth: int
    n_tp: int
    n_fp: int
    ap: float | None

    def to_json(self) -> dict[str, Any]:
        return {"ap": self.ap, "n_truth": self.n_truth, "n_tp": self.n_tp, "n_fp": self.n_fp,
                "precision": self.precision.tolist(), "recall": self.recall.tolist(), "scores": self.scores.tolist()}

    @staticmethod
    def from_json(data: Mapping[str, Any]) -> PRCurve:
        return PRCurve(np.asarray(data["precision"], float), np.asarray(data["recall"], float),
                       np.asarray(data["scores"], float), int(data["n_truth"]), int(data["n_tp"]),
                       int(data["n_fp"]), None if data["ap"] is None else float(data["ap"]))


def size_category_masks(area_fraction: ArrayLike) -> dict[str, NDArray[np.bool_]]:
    """For each of :data:`SIZE_CATEGORIES`, which boxes (by area / image area) belong to it."""
    f = np.asarray(area_fraction, dtype=np.float64).reshape(-1)
    return {
        "all": np.ones(f.shape, dtype=bool),
        "small": f < SMALL_MAX_FRACTION,
        "medium": (f >= SMALL_MAX_FRACTION) & (f < MEDIUM_MAX_FRACTION),
        "large": f >= MEDIUM_MAX_FRACTION,
    }


def voc2012_ap(recall: ArrayLike, precision: ArrayLike) -> float:
    """VOC2012 all-point AP of a curve given in descending score order (recall non-decreasing)."""
    r = np.concatenate([[0.0], np.asarray(recall, dtype=np.float64), [1.0]])
    p = np.concatenate([[0.0], np.asarray(precision, dtype=np.float64), [0.0]])
    # precision at r := max precision at any recall >= r
    p = np.maximum.accumulate(p[::-1])[::-1]
    i = np.flatnonzero(r[1:] != r[:-1])
    return float(np.sum((r[i + 1] - r[i]) * p[i + 1]))


def voc2012_ap_rows(recall: ArrayLike, precision: ArrayLike) -> NDArray[np.float64]:
    """:func:`voc2012_ap` of each row of (B, K) curves at once: (B,) float64.

    The same definition, vectorised over rows (the bootstrap's resamples): sentinels (0, 0)
    and (1, 0), the envelope from the right, the area under it. Points that repeat the one
    before them (a detection of a resample's weight 0) add no area, so rows of one length
    serve curves with different numbers of points.
    """
    rec = np.asarray(recall, dtype=np.float64)
    pre = np.asarray(precision, dtype=np.float64)
    b = rec.shape[0]
    r = np.concatenate([np.zeros((b, 1)), rec, np.ones((b, 1))], axis=1)
    p = np.concatenate([np.zeros((b, 1)), pre, np.zeros((b, 1))], axis=1)
    p = np.maximum.accumulate(p[:, ::-1], axis=1)[:, ::-1]
    return np.sum(np.diff(r, axis=1) * p[:, 1:], axis=1)


def best_truth(det_image: NDArray[np.int64], det_boxes: NDArray[np.float64], gt_image: NDArray[np.int64],
               gt_boxes: NDArray[np.float64], n_images: int) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """For each detection the highest IoU with a truth box of its image, and that box's index.

    Images are indices in ``[0, n_images)``. Returns (D,) IoU (0 where the image has no truth)
    and (D,) truth index (-1 there); ties go to the lowest truth index. Works on the ragged
    set of (detection, truth-of-same-image) pairs, so memory is sum_i D_i * T_i.
    """
    D = det_image.shape[0]
    best_iou = np.zeros(D, dtype=np.float64)
    best_idx = np.full(D, -1, dtype=np.int64)
    if D == 0 or gt_image.shape[0] == 0:
        return best_iou, best_idx
    gt_order = np.argsort(gt_image, kind="stable")
    counts = np.bincount(gt_image, minlength=n_images)
    starts = np.cumsum(counts) - counts
    n_pairs = counts[det_image]
    total = int(n_pairs.sum())
    if total == 0:
        return best_iou, best_idx
    det_of_pair = np.repeat(np.arange(D), n_pairs)
    pair_start = np.cumsum(n_pairs) - n_pairs
    within = np.arange(total) - np.repeat(pair_start, n_pairs)
    gt_of_pair = gt_order[np.repeat(starts[det_image], n_pairs) + within]
    # the detection side repeats contiguously (np.repeat is a stream); the truth side is a small table
    d = np.ascontiguousarray(det_boxes.T)
    g = np.ascontiguousarray(gt_boxes.T)
    iw = np.minimum(np.repeat(d[2], n_pairs), g[2][gt_of_pair])
    iw -= np.maximum(np.repeat(d[0], n_pairs), g[0][gt_of_pair])
    np.maximum(iw, 0.0, out=iw)
    ih = np.minimum(np.repeat(d[3], n_pairs), g[3][gt_of_pair])
    ih -= np.maximum(np.repeat(d[1], n_pairs), g[1][gt_of_pair])
    np.maximum(ih, 0.0, out=ih)
    inter = iw
    inter *= ih
    union = np.repeat(bx.area(det_boxes), n_pairs)
    union += bx.area(gt_boxes)[gt_of_pair]
    union -= inter
    iou = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
    has = n_pairs > 0
    seg = pair_start[has]
    seg_max = np.maximum.reduceat(iou, seg)
    # first pair of each detection reaching its maximum; pairs are grouped by detection and,
    # within a detection, in ascending truth index (stable sort), so "first" is the lowest index
    is_max = iou == np.repeat(seg_max, n_pairs[has])
    pos = np.flatnonzero(is_max)
    d = det_of_pair[pos]
    first = np.concatenate([[True], d[1:] != d[:-1]])
    best_iou[has] = seg_max
    best_idx[d[first]] = gt_of_pair[pos[first]]
    return best_iou, best_idx


@dataclass(frozen=True)
class ClassMatches:
    """The VOC matching of one class's detections to its truth, done once (module docstring).

    In descending score order (ties in input order): ``order`` (D,) int64, the input index of
    each detection; ``det_image`` (D,) int64 its image; ``scores`` (D,) float64;
    ``truth_index`` (D,) int64 its best truth box (-1 where its image has no truth); ``hit``
    (D,) bool, best IoU >= the threshold; ``first`` (D,) bool, the first hit on its box (the
    detection that matches the box when the box is in the category). Truth: ``gt_image`` (T,).
    Matching depends only on the detections and truth of each image, so it is the same for any
    category and for any resample of whole images (``rvd.evaluation.bootstrap``).
    """

    order: NDArray[np.int64]
    det_image: NDArray[np.int64]
    scores: NDArray[np.float64]
    truth_index: NDArray[np.int64]
    hit: NDArray[np.bool_]
    first: NDArray[np.bool_]
    gt_image: NDArray[np.int64]
    n_images: int


@dataclass(frozen=True)
class Counted:
    """The counted detections (TP or FP) of one class and category, and its truth, for AP.

    ``det_image`` (K,) int64 and ``scores`` (K,) float64 in descending score order, ``tp`` (K,)
    bool (False: an FP); ``truth_image`` (N,) int64, the image of each truth box in the
    category; images are indices in ``[0, n_images)``. Everything AP needs, per image, which
    is what the image bootstrap reweights.
    """

    det_image: NDArray[np.int64]
    scores: NDArray[np.float64]
    tp: NDArray[np.bool_]
    truth_image: NDArray[np.int64]
    n_images: int

    @property
    def n_truth(self) -> int:
        return int(self.truth_image.shape[0])

    def truth_per_image(self) -> NDArray[np.int64]:
        """(n_images,) int64: truth boxes in the category per image."""
        return np.bincount(self.truth_image, minlength=self.n_images).astype(np.int64)

    def curve(self) -> PRCurve:
        """The precision-recall curve and VOC2012 AP (None without truth)."""
        tp_c = np.cumsum(self.tp, dtype=np.float64)
        fp_c = np.cumsum(~self.tp, dtype=np.float64)
        n_truth = self.n_truth
        precision = tp_c / np.maximum(tp_c + fp_c, 1.0)
        recall = tp_c / n_truth if n_truth else np.zeros_like(tp_c)
        ap = voc2012_ap(recall, precision) if n_truth else None
        n_tp = int(self.tp.sum())
        return PRCurve(precision, recall, self.scores, n_truth, n_tp, int(self.tp.shape[0]) - n_tp, ap)


def match_class(det_image: ArrayLike, det_boxes_xyxy_px: ArrayLike, det_scores: ArrayLike, gt_image: ArrayLike,
                gt_boxes_xyxy_px: ArrayLike, *, n_images: int | None = None,
                iou_threshold: float = IOU_THRESHOLD) -> ClassMatches:
    """Match one class's detections (D,) to its truth (T,) once: :class:`ClassMatches`."""
    di = np.asarray(det_image, dtype=np.int64).reshape(-1)
    db = np.asarray(det_boxes_xyxy_px, dtype=np.float64).reshape(-1, 4)
    ds = np.asarray(det_scores, dtype=np.float64).reshape(-1)
    gi = np.asarray(gt_image, dtype=np.int64).reshape(-1)
    gb = np.asarray(gt_boxes_xyxy_px, dtype=np.float64).reshape(-1, 4)
    if not (di.shape[0] == db.shape[0] == ds.shape[0]):
        raise ValueError("detections: image, boxes and scores differ in length")
    if gi.shape[0] != gb.shape[0]:
        raise ValueError("truth: image and boxes differ in length")
    if n_images is None:
        n_images = int(max(di.max(initial=-1), gi.max(initial=-1)) + 1)
    order = np.argsort(-ds, kind="stable")
    di, db, ds = di[order], db[order], ds[order]
    iou, idx = best_truth(di, db, gi, gb, n_images)
    hit = (idx >= 0) & (iou >= iou_threshold)
    # the first detection (in score order) whose best box is a given box is the one that matches it
    first = np.zeros(hit.shape, dtype=bool)
    hit_pos = np.flatnonzero(hit)
    if hit_pos.size:
        _, first_of_box = np.unique(idx[hit_pos], return_index=True)
        first[hit_pos[first_of_box]] = True
    return ClassMatches(order.astype(np.int64), di, ds, idx, hit, first, gi, int(n_images))


def count_detections(m: ClassMatches, gt_in: NDArray[np.bool_], det_in: NDArray[np.bool_]
                     ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Which detections are TPs and FPs for one category (the module docstring's rules).

    ``gt_in`` (..., T) bool: the truth boxes in the category; ``det_in`` (..., D) bool, in
    :class:`ClassMatches`' score order: the detections that count as FPs in the category when
    they are neither TP nor ignored (for the size categories: by their own area). Leading axes
    broadcast, so several categories (bins) are flagged in one pass. Returns (tp, fp), each
    (..., D) bool.
    """
    gt_in = np.asarray(gt_in, dtype=bool)
    det_in = np.asarray(det_in, dtype=bool)
    safe_idx = np.where(m.truth_index >= 0, m.truth_index, 0)
    if m.gt_image.size:
        truth_in = m.hit & np.take(gt_in, safe_idx, axis=-1)
    else:
        truth_in = np.zeros(gt_in.shape[:-1] + m.hit.shape, dtype=bool)
    ignored = m.hit & ~truth_in
    tp = truth_in & m.first
    fp = ~tp & ~ignored & det_in
    return tp, fp


def counted(m: ClassMatches, tp: NDArray[np.bool_], fp: NDArray[np.bool_], gt_in: NDArray[np.bool_]) -> Counted:
    """The :class:`Counted` of one category from :func:`count_detections`' (D,) flags and ``gt_in`` (T,)."""
    keep = tp | fp
    return Counted(m.det_image[keep], m.scores[keep], tp[keep], m.gt_image[np.asarray(gt_in, dtype=bool)],
                   m.n_images)


def counted_by_size(det_image: ArrayLike, det_boxes_xyxy_px: ArrayLike, det_scores: ArrayLike,
                    det_area_fraction: ArrayLike, gt_image: ArrayLike, gt_boxes_xyxy_px: ArrayLike,
                    gt_area_fraction: ArrayLike, *, n_images: int | None = None,
                    iou_threshold: float = IOU_THRESHOLD) -> dict[str, Counted]:
    """:class:`Counted` detections and truth of one class for every size category (arguments as
    :func:`evaluate_class`)."""
    dfrac = np.asarray(det_area_fraction, dtype=np.float64).reshape(-1)
    gfrac = np.asarray(gt_area_fraction, dtype=np.float64).reshape(-1)
    n_det = np.asarray(det_scores).reshape(-1).shape[0]
    n_gt = np.asarray(gt_image).reshape(-1).shape[0]
    if not (n_det == np.asarray(det_image).reshape(-1).shape[0] == np.asarray(det_boxes_xyxy_px).reshape(-1, 4).shape[0]
            == dfrac.shape[0]):
        raise ValueError("detections: image, boxes, scores and area fractions differ in length")
    if not (n_gt == np.asarray(gt_boxes_xyxy_px).reshape(-1, 4).shape[0] == gfrac.shape[0]):
        raise ValueError("truth: image, boxes and area fractions differ in length")
    m = match_class(det_image, det_boxes_xyxy_px, det_scores, gt_image, gt_boxes_xyxy_px, n_images=n_images,
                    iou_threshold=iou_threshold)
    gt_masks = size_category_masks(gfrac)
    det_masks = size_category_masks(dfrac[m.order])
    out: dict[str, Counted] = {}
    for cat in SIZE_CATEGORIES:
        tp, fp = count_detections(m, gt_masks[cat], det_masks[cat])
        out[cat] = counted(m, tp, fp, gt_masks[cat])
    return out


def evaluate_class(det_image: ArrayLike, det_boxes_xyxy_px: ArrayLike, det_scores: ArrayLike,
                   det_area_fraction: ArrayLike, gt_image: ArrayLike, gt_boxes_xyxy_px: ArrayLike,
                   gt_area_fraction: ArrayLike, *, n_images: int | None = None,
                   iou_threshold: float = IOU_THRESHOLD) -> dict[str, PRCurve]:
    """Precision-recall curves and AP of one class, for every size category.

    ``det_image`` (D,) int image index per detection, ``det_boxes_xyxy_px`` (D, 4) pixels,
    ``det_scores`` (D,), ``det_area_fraction`` (D,) box area / its image's area; the same for
    the truth (T,) without scores. Image indices must be in ``[0, n_images)``.
    """
    by_size = counted_by_size(det_image, det_boxes_xyxy_px, det_scores, det_area_fraction, gt_image,
                              gt_boxes_xyxy_px, gt_area_fraction, n_images=n_images, iou_threshold=iou_threshold)
    return {cat: c.curve() for cat, c in by_size.items()}


def counted_arrays(truth: Any, detections: Any, *, category_ids: Iterable[int] | None = None,
                   iou_threshold: float = IOU_THRESHOLD) -> dict[int, dict[str, Counted]]:
    """:class:`Counted` per category id and size category for parsed COCO truth and detections.

    Images are indexed by their position in ``truth.image_ids``. Arguments and errors as
    :func:`evaluate_arrays`.
    """
    img_index = {int(i): k for k, i in enumerate(truth.image_ids.tolist())}
    image_area = truth.widths_px * truth.heights_px
    gt_img = np.array([img_index[i] for i in truth.ann_image_ids.tolist()], dtype=np.int64)
    det_img = image_positions(truth.image_ids, detections.image_ids)
    cats = sorted(truth.categories) if category_ids is None else [int(c) for c in category_ids]
    det_frac = bx.area(detections.boxes_xyxy_px) / image_area[det_img] if det_img.size else np.zeros(0)
    gt_frac = bx.area(truth.ann_boxes_xyxy_px) / image_area[gt_img] if gt_img.size else np.zeros(0)
    out: dict[int, dict[str, Counted]] = {}
    for c in cats:
        dm = detections.category_ids == c
        gm = truth.ann_category_ids == c
        out[c] = counted_by_size(det_img[dm], detections.boxes_xyxy_px[dm], detections.scores[dm], det_frac[dm],
                                 gt_img[gm], truth.ann_boxes_xyxy_px[gm], gt_frac[gm],
                                 n_images=len(img_index), iou_threshold=iou_threshold)
    return out


def evaluate_arrays(truth: Any, detections: Any, *, category_ids: Iterable[int] | None = None,
                    iou_threshold: float = IOU_THRESHOLD) -> dict[int, dict[str, PRCurve]]:
    """Curves per category id and size category for parsed COCO truth and detections.

    ``truth`` a :class:`rvd.evaluation.coco.CocoTruth`, ``detections`` a
    :class:`rvd.evaluation.coco.CocoDetections`. Detections of images not in the truth are an
    error (ValueError naming the first such image id).
    """
    by_id = counted_arrays(truth, detections, category_ids=category_ids, iou_threshold=iou_threshold)
    return {c: {cat: k.curve() for cat, k in by_size.items()} for c, by_size in by_id.items()}


def image_positions(image_ids: NDArray[np.int64], query: NDArray[np.int64]) -> NDArray[np.int64]:
    """Positions of ``query`` ids in ``image_ids``; ValueError for an id that is not there."""
    if query.size == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(image_ids, kind="stable")
    sorted_ids = image_ids[order]
    pos = np.clip(np.searchsorted(sorted_ids, query), 0, max(len(sorted_ids) - 1, 0))
    ok = sorted_ids[pos] == query if len(sorted_ids) else np.zeros(query.shape, bool)
    if not ok.all():
        bad = int(query[np.flatnonzero(~ok)[0]])
        raise ValueError(f"image_id: detection of image {bad}, which is not among the truth's images")
    return order[pos]


def pr_curves_coco(truth: Mapping[str, Any], results: list[Mapping[str, Any]], *,
                   category_ids: Iterable[int] | None = None,
                   iou_threshold: float = IOU_THRESHOLD) -> dict[str, dict[str, PRCurve]]:
    """PR curves {category name: {size category: PRCurve}} for COCO truth (dict) and results (list).

    Raises :class:`rvd.errors.DataError` for malformed input (see :mod:`rvd.evaluation.coco`).
    """
    t = parse_truth(truth)
    d = parse_results(results)
    try:
        curves = evaluate_arrays(t, d, category_ids=category_ids, iou_threshold=iou_threshold)
    except ValueError as exc:
        raise DataError(f"<results>: {exc}") from None
    return {t.categories.get(c, str(c)): v for c, v in curves.items()}


def evaluate_coco(truth: Mapping[str, Any], results: list[Mapping[str, Any]], *,
                  category_ids: Iterable[int] | None = None,
                  iou_threshold: float = IOU_THRESHOLD) -> dict[str, dict[str, float | None]]:
    """AP {category name: {"all", "small", "medium", "large": AP or None}} (see module docstring)."""
    curves = pr_curves_coco(truth, results, category_ids=category_ids, iou_threshold=iou_threshold)
    return ap_table(curves)


def ap_table(curves: Mapping[str, Mapping[str, PRCurve]]) -> dict[str, dict[str, float | None]]:
    """The AP values of a curve set, as written by ``rvd evaluate --json``."""
    return {name: {cat: c[cat].ap for cat in SIZE_CATEGORIES} for name, c in curves.items()}


def format_table(table: Mapping[str, Mapping[str, float | None]]) -> str:
    """The AP table as text, one row per category (``-`` for null), as in the paper's Tables II-III."""
    width = max([len("category"), *(len(n) for n in table)])
    lines = [f"{'category':<{width}}  " + "  ".join(f"{c:>7}" for c in SIZE_CATEGORIES)]
    for name, row in table.items():
        cells = ["      -" if row[c] is None else f"{row[c]:7.3f}" for c in SIZE_CATEGORIES]
        lines.append(f"{name:<{width}}  " + "  ".join(cells))
    return "\n".join(lines)
