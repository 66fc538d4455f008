"""How sure an AP is: bootstrap intervals over images, paired differences, intervals over seeds.

The method (docs/evaluation.md):

* **Image-level bootstrap.** A resample draws ``n`` images with replacement from the ``n``
  images scored (the same draw for the truth and the detections: an image comes with all of
  its boxes). ``B`` resamples (default :data:`DEFAULT_RESAMPLES`, 1000) are drawn from
  ``numpy.random.default_rng(seed)``, so the intervals are the same for the same seed, data
  and ``B``. The interval is the percentile interval: the 2.5th and 97.5th percentiles
  (``numpy.percentile``, linear interpolation) of the resamples' values for 95 %.
* **Matching is done once.** VOC matching (:func:`rvd.evaluation.ap.match_class`) only ever
  compares a detection with the truth of its own image, so a resampled image that appears
  ``k`` times brings ``k`` copies of exactly the TPs and FPs it had. A resample is therefore
  a vector of image weights ``w`` (how many times each image was drawn): its curve is the
  cumulative sum, in the original score order, of ``w[image]`` over the TPs and over the FPs,
  and its truth count is ``sum(w * truth_per_image)``. ``k`` copies of a detection at one
  score give the same VOC2012 AP as one point of weight ``k`` (the points between them add no
  area), so the weighted curve is the duplicated dataset's curve. Each resample costs one
  weighted cumulative sum over the counted detections, done for blocks of resamples at once
  (:func:`resampled_metrics`, which forms only the TPs' points: the FPs' points never set the
  VOC envelope or the recall at a precision).
* **Undefined resamples.** A resample with no truth in the category has no AP (as
  :mod:`rvd.evaluation.ap` gives ``None``); it is left out of the percentiles, and
  :class:`Estimate` and :class:`PairedDifference` say how many resamples had a value. With
  fewer than :data:`MIN_IMAGES` (2) images there is no interval at all (every resample of one
  image is that image: a zero-width interval would claim a certainty nobody has). The
  percentile interval is an approximation that needs many images: on synthetic data with known
  AP it covers 92-95 % at 60-100 images (``tests/rvd/test_bootstrap.py``); on a handful of
  images it is rough.
* **Paired difference.** Two systems scored on the same images (e.g. concatenation against
  RGB only on one test split) are resampled with the same weights; the interval is the
  percentile interval of the resamples' differences ``AP_a - AP_b``. The difference is
  *established* when that interval excludes zero, and only then.
* **Over seeds.** :func:`seed_interval` takes one value per seed (e.g. each seed's paired
  difference) and gives the mean and a Student t interval, ``mean +- t(0.975, n-1) * sd /
  sqrt(n)`` (95 % only); with one seed there is no interval.

``numpy.random.default_rng`` is made here, from the seed the caller passes explicitly
(never a default argument's hidden state).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvd.evaluation.ap import IOU_THRESHOLD, SIZE_CATEGORIES, Counted, counted_arrays, voc2012_ap_rows

#: Resamples when none are given (docs/evaluation.md).
DEFAULT_RESAMPLES = 1000
#: Coverage of the intervals when none is given.
DEFAULT_LEVEL = 0.95
#: Fewer images than this give no interval: a resample of one image is that image, every time.
MIN_IMAGES = 2
#: Elements of one block of resamples x counted detections (bounds the memory: ~8 arrays of it).
_BLOCK_ELEMENTS = 1 << 21

#: Student t quantiles t(0.975, df) for df = 1..30 (scipy.stats.t.ppf, 4 decimals).
_T975 = (12.7062, 4.3027, 3.1824, 2.7764, 2.5706, 2.4469, 2.3646, 2.3060, 2.2622, 2.2281, 2.2010, 2.1788,
         2.1604, 2.1448, 2.1314, 2.1199, 2.1098, 2.1009, 2.0930, 2.0860, 2.0796, 2.0739, 2.0687, 2.0639,
         2.0595, 2.0555, 2.0518, 2.0484, 2.0452, 2.0423)


def image_resamples(n_images: int, resamples: int = DEFAULT_RESAMPLES, seed: int = 0) -> NDArray[np.int32]:
    """(B, n_images) int32: how many times each image is drawn in each of ``resamples`` resamples.

    Each row is ``n_images`` draws with replacement (rows sum to ``n_images``), from
    ``numpy.random.default_rng(seed)``: the same seed gives the same rows.
    """
    if resamples < 1:
        raise ValueError(f"resamples: must be >= 1, got {resamples}")
    if n_images < 0:
        raise ValueError(f"n_images: must be >= 0, got {n_images}")
    rng = np.random.default_rng(seed)
    out = np.zeros((resamples, n_images), dtype=np.int32)
    if n_images == 0:
        return out
    rows = max(1, _BLOCK_ELEMENTS // n_images)
    for start in range(0, resamples, rows):
        stop = min(resamples, start + rows)
        draws = rng.integers(0, n_images, size=(stop - start, n_images))
        flat = draws + (np.arange(stop - start) * n_images)[:, None]
        out[start:stop] = np.bincount(flat.ravel(), minlength=(stop - start) * n_images).reshape(stop - start,
                                                                                                  n_images)
    return out


def recall_at_precision(recall: NDArray[np.float64], precision: NDArray[np.float64], level: float
                        ) -> NDArray[np.float64] | float:
    """The highest recall of a curve point whose precision is >= ``level`` (0 where there is none).

    ``recall``, ``precision`` (K,) or (B, K) curves in descending score order, as
    :class:`rvd.evaluation.ap.PRCurve` holds them: the recall of the lowest score threshold at
    which the detector still has at least that precision. (With the VOC envelope, precision at r
    = max precision at recall >= r, the answer is the same.) Returns a float, or (B,) for rows.
    """
    r = np.asarray(recall, dtype=np.float64)
    p = np.asarray(precision, dtype=np.float64)
    ok = np.where(p >= level, r, 0.0)
    if ok.ndim == 1:
        return float(ok.max(initial=0.0))
    return ok.max(axis=1, initial=0.0)


def resampled_metrics(c: Counted, weights: NDArray[np.integer], *, precision_level: float | None = None
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """AP (and recall at ``precision_level``) of ``c`` under each row of image ``weights``.

    ``weights`` (B, n_images), e.g. :func:`image_resamples`. Returns (B,) AP, NaN where the
    resample has no truth in the category (everywhere with fewer than :data:`MIN_IMAGES`
    images), and (B,) recall at the precision level (NaN there too) or None. A row of ones
    gives the AP of the data (to rounding).

    Only the TPs' points are formed: recall rises only at a TP, and an FP's point has the recall
    of the TP before it and a lower precision, so neither the VOC envelope nor the highest recall
    at a precision level ever takes a value from an FP's point. The FPs enter as the weighted
    count of FPs before each TP, so a resample costs one gather and one cumulative sum over the
    FPs and a few passes over the TPs.
    """
    w = np.asarray(weights)
    if w.ndim != 2 or w.shape[1] != c.n_images:
        raise ValueError(f"weights: expected (B, {c.n_images}), got {w.shape}")
    b = w.shape[0]
    n_truth = w @ c.truth_per_image()
    ap = np.full(b, np.nan)
    rec = np.full(b, np.nan) if precision_level is not None else None
    if c.n_images < MIN_IMAGES:
        return ap, rec
    defined = n_truth > 0
    ap[defined] = 0.0
    if rec is not None:
        rec[defined] = 0.0
    tp_pos = np.flatnonzero(c.tp)
    if tp_pos.size == 0:
        return ap, rec
    tp_img = c.det_image[tp_pos]
    fp_img = c.det_image[~c.tp]
    m, n = tp_pos.size, c.n_images
    # FPs ranked above the s-th TP: its position minus the s TPs before it
    fp_before = tp_pos - np.arange(m)
    # Two ways to the weighted counts at the TPs: gather the weights of every FP and sum them up
    # (cost ~ FPs per resample), or, where there are far fewer images x TPs than FPs, multiply the
    # weights by the per-image counts at each TP (a matrix product, exact on integers).
    by_image = n * m <= _BLOCK_ELEMENTS * 4 and n * m < 16 * (fp_img.size + m)
    if by_image:
        tp_counts, all_counts = _counts_at_tps(c, tp_pos)
    rows = max(1, _BLOCK_ELEMENTS // max(m, 1 if by_image else fp_img.size, 1))
    for start in range(0, b, rows):
        stop = min(b, start + rows)
        ws = w[start:stop]
        ok = defined[start:stop]
        if not ok.any():
            continue
        if by_image:
            wf = ws.astype(np.float64)
            tp_c = wf @ tp_counts
            all_c = wf @ all_counts
        else:
            tp_c = np.cumsum(ws[:, tp_img], axis=1, dtype=np.float64)
            fp_c = np.zeros((stop - start, fp_img.size + 1))
            np.cumsum(ws[:, fp_img], axis=1, dtype=np.float64, out=fp_c[:, 1:])
            all_c = tp_c + fp_c[:, fp_before]
        precision = tp_c / np.maximum(all_c, 1.0)
        nt = n_truth[start:stop].astype(np.float64)
        recall = tp_c / np.maximum(nt, 1.0)[:, None]
        ap[start:stop] = np.where(ok, voc2012_ap_rows(recall, precision), np.nan)
        if rec is not None:
            rec[start:stop] = np.where(ok, recall_at_precision(recall, precision, precision_level), np.nan)
    return ap, rec


def _counts_at_tps(c: Counted, tp_pos: NDArray[np.int64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(n_images, m) per image: its TPs up to and including the s-th TP, and its counted detections so far."""
    m, n = tp_pos.size, c.n_images
    tp_img = c.det_image[tp_pos]
    fp_pos = np.flatnonzero(~c.tp)
    # the first TP an FP is counted before: the number of TPs ranked above it
    seg = np.searchsorted(tp_pos, fp_pos)
    keep = seg < m
    tp_counts = np.zeros((n, m))
    tp_counts[tp_img, np.arange(m)] = 1.0
    np.cumsum(tp_counts, axis=1, out=tp_counts)
    fp_counts = np.bincount(c.det_image[fp_pos[keep]] * m + seg[keep], minlength=n * m).reshape(n, m)
    all_counts = tp_counts + np.cumsum(fp_counts, axis=1, dtype=np.float64)
    return tp_counts, all_counts


@dataclass(frozen=True)
class Estimate:
    """A value with its bootstrap interval: ``value`` on the data (None without truth), ``lo``/``hi``
    the percentile interval (None where no resample had a value), ``n_defined`` of ``resamples``
    resamples had a value."""

    value: float | None
    lo: float | None
    hi: float | None
    level: float
    resamples: int
    n_defined: int

    @property
    def interval(self) -> tuple[float, float] | None:
        return None if self.lo is None or self.hi is None else (self.lo, self.hi)

    def to_json(self) -> dict[str, Any]:
        return {"value": self.value, "ci": None if self.interval is None else list(self.interval),
                "level": self.level, "resamples": self.resamples, "n_defined": self.n_defined}


def percentile_interval(values: NDArray[np.float64], level: float = DEFAULT_LEVEL) -> tuple[float, float] | None:
    """The percentile interval of the finite ``values`` at ``level`` (None where there are none)."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: must be in (0, 1), got {level}")
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    tail = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(v, [tail, 100.0 - tail])
    return float(lo), float(hi)


def estimate(value: float | None, resampled: NDArray[np.float64], level: float = DEFAULT_LEVEL) -> Estimate:
    """An :class:`Estimate` from the value on the data and the resamples' values (NaN: undefined)."""
    iv = percentile_interval(resampled, level)
    n_def = int(np.isfinite(resampled).sum())
    return Estimate(value, None if iv is None else iv[0], None if iv is None else iv[1], level,
                    int(resampled.shape[0]), n_def)


def bootstrap_ap(c: Counted, weights: NDArray[np.integer], *, level: float = DEFAULT_LEVEL) -> Estimate:
    """AP of ``c`` with its percentile interval over the resamples ``weights`` (B, n_images)."""
    ap, _ = resampled_metrics(c, weights)
    return estimate(c.curve().ap, ap, level)


@dataclass(frozen=True)
class PairedDifference:
    """AP of system a minus AP of system b on the same images, with the interval of the difference.

    ``a``, ``b`` the two APs on the data and ``difference`` = a - b (None without truth); ``lo``,
    ``hi`` the percentile interval of the resamples' differences (the same resamples for both);
    ``established`` when the interval excludes zero.
    """

    a: float | None
    b: float | None
    difference: float | None
    lo: float | None
    hi: float | None
    level: float
    resamples: int
    n_defined: int
    seed: int

    @property
    def established(self) -> bool:
        return self.lo is not None and self.hi is not None and (self.lo > 0.0 or self.hi < 0.0)

    def verdict(self) -> str:
        """The finding in words: ``established``, ``not established`` or ``undefined``."""
        pct = f"{100 * self.level:g} %"
        if self.difference is None:
            return "undefined (no truth in this category)"
        if self.lo is None:
            return f"not established (no interval: fewer than {MIN_IMAGES} images, or no resample with truth)"
        if self.established:
            side = "higher" if self.lo > 0 else "lower"
            return f"established: {side} (the {pct} interval excludes zero)"
        return f"not established (the {pct} interval includes zero)"

    def to_json(self) -> dict[str, Any]:
        return {"a": self.a, "b": self.b, "difference": self.difference,
                "ci": None if self.lo is None else [self.lo, self.hi], "level": self.level,
                "resamples": self.resamples, "n_defined": self.n_defined, "seed": self.seed,
                "established": self.established, "verdict": self.verdict()}


def paired_difference(a: Counted, b: Counted, weights: NDArray[np.integer], *, level: float = DEFAULT_LEVEL,
                      seed: int = 0) -> PairedDifference:
    """AP(a) - AP(b) for two systems scored against the same truth, resampled with the same ``weights``.

    ``seed`` is only recorded (the weights carry the draw). ValueError when the two were scored
    against different truth (the truth of a category must be the same boxes on the same images).
    """
    if a.n_images != b.n_images or not np.array_equal(a.truth_image, b.truth_image):
        raise ValueError("paired difference: the two systems were scored against different truth")
    ap_a, _ = resampled_metrics(a, weights)
    ap_b, _ = resampled_metrics(b, weights)
    diff = ap_a - ap_b
    va, vb = a.curve().ap, b.curve().ap
    d = None if va is None or vb is None else va - vb
    iv = percentile_interval(diff, level) if d is not None else None
    return PairedDifference(va, vb, d, None if iv is None else iv[0], None if iv is None else iv[1], level,
                            int(diff.shape[0]), int(np.isfinite(diff).sum()), seed)


# --------------------------------------------------------------------------------------------------
# COCO truth and detections (what rvd evaluate and rvd run hold)
# --------------------------------------------------------------------------------------------------

def bootstrap_coco(truth: Any, detections: Any, *, category_ids: Iterable[int] | None = None,
                   resamples: int = DEFAULT_RESAMPLES, seed: int = 0, level: float = DEFAULT_LEVEL,
                   iou_threshold: float = IOU_THRESHOLD) -> dict[str, dict[str, Estimate]]:
    """AP with its interval {category name: {size category: Estimate}} for parsed COCO truth and detections.

    ``truth`` a :class:`rvd.evaluation.coco.CocoTruth`, ``detections`` a
    :class:`rvd.evaluation.coco.CocoDetections`; every class and size category uses the same
    resamples of ``truth``'s images. ValueError as :func:`rvd.evaluation.ap.evaluate_arrays`.
    """
    by_id = counted_arrays(truth, detections, category_ids=category_ids, iou_threshold=iou_threshold)
    weights = image_resamples(len(truth.image_ids), resamples, seed)
    return {truth.categories.get(c, str(c)): {size: bootstrap_ap(k, weights, level=level) for size, k in by.items()}
            for c, by in by_id.items()}


def paired_difference_coco(truth: Any, detections_a: Any, detections_b: Any, *,
                           category_ids: Iterable[int] | None = None, sizes: Sequence[str] = SIZE_CATEGORIES,
                           resamples: int = DEFAULT_RESAMPLES, seed: int = 0, level: float = DEFAULT_LEVEL,
                           iou_threshold: float = IOU_THRESHOLD) -> dict[str, dict[str, PairedDifference]]:
    """{category name: {size: PairedDifference}} of detections a against detections b on ``truth``."""
    ka = counted_arrays(truth, detections_a, category_ids=category_ids, iou_threshold=iou_threshold)
    kb = counted_arrays(truth, detections_b, category_ids=category_ids, iou_threshold=iou_threshold)
    weights = image_resamples(len(truth.image_ids), resamples, seed)
    return {truth.categories.get(c, str(c)): {s: paired_difference(ka[c][s], kb[c][s], weights, level=level,
                                                                   seed=seed) for s in sizes}
            for c in ka}


def interval_table(estimates: Mapping[str, Mapping[str, Estimate]]) -> dict[str, dict[str, list[float] | None]]:
    """{category: {size: [lo, hi] or None}}: the intervals of :func:`bootstrap_coco`, for JSON."""
    return {name: {s: None if e.interval is None else list(e.interval) for s, e in row.items()}
            for name, row in estimates.items()}


def with_intervals(table: Mapping[str, Mapping[str, float | None]], estimates: Mapping[str, Mapping[str, Estimate]],
                   *, n_images: int, resamples: int, seed: int, level: float = DEFAULT_LEVEL
                   ) -> dict[str, dict[str, Any]]:
    """The AP table of ``rvd evaluate`` with each category's intervals beside its values.

    ``{"vehicle": {"all": 0.46, ..., "ci95": {"all": [lo, hi] | null, ...}, "ci": {how}}}``:
    the size keys stay as they were, so readers of the plain table read this one too.
    """
    out: dict[str, dict[str, Any]] = {}
    for name, row in table.items():
        est = estimates.get(name, {})
        out[name] = {**row,
                     "ci95" if level == DEFAULT_LEVEL else f"ci{100 * level:g}": {
                         s: None if s not in est or est[s].interval is None else list(est[s].interval) for s in row},
                     "ci": {"method": "image-level bootstrap, percentile interval", "level": level,
                            "resamples": resamples, "seed": seed, "images": n_images,
                            "n_defined": {s: est[s].n_defined for s in row if s in est}}}
    return out


def format_interval_table(estimates: Mapping[str, Mapping[str, Estimate]]) -> str:
    """The intervals as text, one row per category and a column per size category (``-``: none)."""
    width = max([len("category"), *(len(n) for n in estimates)])
    lines = [f"{'category':<{width}}  " + "  ".join(f"{c:>14}" for c in SIZE_CATEGORIES)]
    for name, row in estimates.items():
        cells = []
        for c in SIZE_CATEGORIES:
            e = row.get(c)
            cells.append(f"{'-':>14}" if e is None or e.interval is None
                         else f"[{e.interval[0]:.3f}, {e.interval[1]:.3f}]".rjust(14))
        lines.append(f"{name:<{width}}  " + "  ".join(cells))
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# Over seeds
# --------------------------------------------------------------------------------------------------

def t_quantile_975(df: int) -> float:
    """Student t's 97.5th percentile with ``df`` degrees of freedom (table to 30, Cornish-Fisher above)."""
    if df < 1:
        raise ValueError(f"df: must be >= 1, got {df}")
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959963984540054
    # the Cornish-Fisher expansion of t in 1/df: within 1e-5 of the exact quantile from df 30 on
    return (z + (z ** 3 + z) / (4 * df) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * df ** 2)
            + (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / (384 * df ** 3))


@dataclass(frozen=True)
class SeedInterval:
    """Mean over seeds with its 95 % t interval (None with fewer than two values); ``n`` values."""

    mean: float | None
    sd: float | None
    n: int
    lo: float | None
    hi: float | None

    @property
    def established(self) -> bool:
        return self.lo is not None and self.hi is not None and (self.lo > 0.0 or self.hi < 0.0)

    def verdict(self) -> str:
        if self.mean is None:
            return "undefined (no seed had a value)"
        if self.lo is None:
            return "not established (one seed: no interval over seeds)"
        if self.established:
            return f"established: {'higher' if self.lo > 0 else 'lower'} (the 95 % t interval over {self.n} seeds " \
                   "excludes zero)"
        return f"not established (the 95 % t interval over {self.n} seeds includes zero)"

    def to_json(self) -> dict[str, Any]:
        return {"mean": self.mean, "sd": self.sd, "n": self.n, "ci": None if self.lo is None else [self.lo, self.hi],
                "level": 0.95, "method": "t interval over seeds", "established": self.established,
                "verdict": self.verdict()}


def seed_interval(values: Sequence[float | None]) -> SeedInterval:
    """Mean, sample sd and 95 % Student t interval of the values that are not None (one per seed)."""
    v = [float(x) for x in values if x is not None]
    if not v:
        return SeedInterval(None, None, 0, None, None)
    m = statistics.fmean(v)
    if len(v) == 1:
        return SeedInterval(m, 0.0, 1, None, None)
    sd = statistics.stdev(v)
    half = t_quantile_975(len(v) - 1) * sd / math.sqrt(len(v))
    return SeedInterval(m, sd, len(v), m - half, m + half)


__all__ = ["DEFAULT_LEVEL", "DEFAULT_RESAMPLES", "MIN_IMAGES", "Estimate", "PairedDifference", "SeedInterval",
           "bootstrap_ap", "bootstrap_coco", "estimate", "format_interval_table", "image_resamples", "interval_table",
           "paired_difference", "paired_difference_coco", "percentile_interval", "recall_at_precision",
           "resampled_metrics", "seed_interval", "t_quantile_975", "with_intervals"]
