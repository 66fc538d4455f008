"""Evaluation by object size (paper V-B): VOC2012 AP, COCO input/output, PR plots.

The public API::

    evaluate_coco(truth: dict, results: list[dict]) -> {category: {"all"|"small"|"medium"|"large": AP|None}}
    pr_curves_coco(truth: dict, results: list[dict]) -> {category: {size: PRCurve}}
    evaluate_class(det_image, det_boxes_xyxy_px, det_scores, det_area_fraction,
                   gt_image, gt_boxes_xyxy_px, gt_area_fraction) -> {size: PRCurve}

Built on it (docs/evaluation.md): :mod:`rvd.evaluation.bootstrap` (intervals over images,
paired differences, intervals over seeds) and :mod:`rvd.evaluation.binned` (AP and recall at a
precision by distance and box height, non-perceivable truth counted apart).
"""

from __future__ import annotations

from rvd.evaluation.ap import (
    IOU_THRESHOLD,
    MEDIUM_MAX_FRACTION,
    SIZE_CATEGORIES,
    SMALL_MAX_FRACTION,
    PRCurve,
    ap_table,
    evaluate_arrays,
    evaluate_class,
    evaluate_coco,
    format_table,
    pr_curves_coco,
    size_category_masks,
    voc2012_ap,
)

__all__ = [
    "IOU_THRESHOLD", "MEDIUM_MAX_FRACTION", "SIZE_CATEGORIES", "SMALL_MAX_FRACTION", "PRCurve", "ap_table",
    "evaluate_arrays", "evaluate_class", "evaluate_coco", "format_table", "pr_curves_coco",
    "size_category_masks", "voc2012_ap",
]
