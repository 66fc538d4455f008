"""VOC2012 AP by object size: cases computed by hand."""

from __future__ import annotations

import numpy as np
import pytest
from coco_cases import LARGE, MEDIUM, SMALL, coco_det, coco_truth

from rvd.evaluation import evaluate_class, evaluate_coco, pr_curves_coco, size_category_masks, voc2012_ap


def test_perfect_detections_give_one_in_every_category():
    truth = coco_truth({1: [LARGE, MEDIUM, SMALL], 2: [SMALL]})
    results = [coco_det(1, LARGE, 0.9), coco_det(1, MEDIUM, 0.8), coco_det(1, SMALL, 0.7), coco_det(2, SMALL, 0.6)]
    ap = evaluate_coco(truth, results)
    assert ap["vehicle"] == {"all": 1.0, "small": 1.0, "medium": 1.0, "large": 1.0}
    # no pedestrian truth: null everywhere
    assert ap["pedestrian_cyclist"] == {"all": None, "small": None, "medium": None, "large": None}


def test_one_false_positive_ranked_above_the_true_positive():
    truth = coco_truth({1: [LARGE]})
    results = [coco_det(1, [60, 60, 30, 30], 0.9), coco_det(1, LARGE, 0.8)]
    curves = pr_curves_coco(truth, results)["vehicle"]
    # points: (r 0, p 0), (r 1, p 1/2) -> AP = 1 * 1/2
    assert curves["all"].ap == pytest.approx(0.5)
    np.testing.assert_allclose(curves["all"].precision, [0.0, 0.5])
    np.testing.assert_allclose(curves["all"].recall, [0.0, 1.0])
    assert curves["large"].ap == pytest.approx(0.5)  # the FP is 900 px^2, large too
    assert curves["small"].ap is None and curves["medium"].ap is None


def test_false_positive_of_another_size_does_not_count_in_that_category():
    truth = coco_truth({1: [LARGE]})
    results = [coco_det(1, [60, 60, 5, 5], 0.9), coco_det(1, LARGE, 0.8)]  # a small FP above the large TP
    ap = evaluate_coco(truth, results)["vehicle"]
    assert ap["all"] == pytest.approx(0.5)
    assert ap["large"] == pytest.approx(1.0)  # the FP's own area is small: not an FP for "large"
    assert ap["small"] is None  # no small truth


def test_duplicates_are_false_positives():
    truth = coco_truth({1: [LARGE, MEDIUM]})
    results = [coco_det(1, LARGE, 0.9), coco_det(1, [10, 11, 40, 20], 0.8), coco_det(1, MEDIUM, 0.7)]
    curves = pr_curves_coco(truth, results)["vehicle"]["all"]
    # TP (r .5 p 1), dup FP (r .5 p .5), TP (r 1, p 2/3): AP = .5 * 1 + .5 * 2/3
    assert curves.ap == pytest.approx(0.5 + 0.5 * 2 / 3)
    assert (curves.n_tp, curves.n_fp) == (2, 1)


def test_truth_outside_the_category_is_ignored_not_missed():
    truth = coco_truth({1: [LARGE, SMALL]})
    # detects the large box only, plus a duplicate of it
    results = [coco_det(1, LARGE, 0.9), coco_det(1, [10, 10, 40, 21], 0.5)]
    curves = pr_curves_coco(truth, results)["vehicle"]
    assert curves["large"].ap == pytest.approx(1.0)  # the duplicate is an FP below the TP
    assert curves["large"].n_fp == 1
    # for "small": both detections hit the large box (out of category) -> ignored, and the small box is missed
    assert curves["small"].ap == pytest.approx(0.0)
    assert curves["small"].n_truth == 1 and curves["small"].n_fp == 0 and len(curves["small"].precision) == 0
    assert curves["all"].ap == pytest.approx(0.5)


def test_detection_matching_out_of_category_truth_is_ignored():
    # a medium-sized detection over a large truth box: for "medium" it is ignored, not an FP
    truth = coco_truth({1: [LARGE, MEDIUM]})
    results = [coco_det(1, [10, 10, 40, 14], 0.95), coco_det(1, MEDIUM, 0.9)]  # IoU with LARGE = 560/800 = 0.7
    curves = pr_curves_coco(truth, results)["vehicle"]
    assert curves["medium"].ap == pytest.approx(1.0)
    assert curves["medium"].n_fp == 0
    assert curves["large"].ap == pytest.approx(1.0)


def test_category_without_truth_is_null_and_iou_threshold_is_inclusive():
    truth = coco_truth({1: [[0, 0, 10, 10]]})
    # IoU exactly 0.5: [0, 0, 10, 5] against [0, 0, 10, 10] = 50 / 100
    ap = evaluate_coco(truth, [coco_det(1, [0, 0, 10, 5], 0.9)])["vehicle"]
    assert ap["all"] == 1.0 and ap["medium"] == 1.0
    assert ap["small"] is None and ap["large"] is None


def test_size_category_boundaries():
    m = size_category_masks([0.0, 0.00249, 0.0025, 0.02499, 0.025, 1.0])
    assert m["small"].tolist() == [True, True, False, False, False, False]
    assert m["medium"].tolist() == [False, False, True, True, False, False]
    assert m["large"].tolist() == [False, False, False, False, True, True]


def test_voc2012_interpolation_takes_max_precision_to_the_right():
    # recall .25 .5 .5 .75 ; precision 1 .5 .33 .6 -> envelope 1, .6, .6, .6 -> .25 + .25*.6 + .25*.6
    assert voc2012_ap([0.25, 0.5, 0.5, 0.75], [1.0, 0.5, 1 / 3, 0.6]) == pytest.approx(0.25 + 0.15 + 0.15)


def test_detection_on_image_without_truth_is_a_false_positive():
    truth = coco_truth({1: [LARGE], 2: []})
    ap = evaluate_coco(truth, [coco_det(2, LARGE, 0.9), coco_det(1, LARGE, 0.5)])["vehicle"]
    assert ap["all"] == pytest.approx(0.5)


def test_best_truth_is_taken_even_if_already_matched():
    # VOC: a detection looks only at its highest-IoU box; if that one is taken it is an FP even if
    # another box would have matched
    a, b = [0, 0, 10, 10], [4, 0, 10, 10]  # IoU 6/14
    truth = coco_truth({1: [a, b]})
    results = [coco_det(1, a, 0.9), coco_det(1, [1, 0, 10, 10], 0.8)]  # second: IoU with a .82, with b .56
    c = pr_curves_coco(truth, results)["vehicle"]["all"]
    assert (c.n_tp, c.n_fp) == (1, 1)


def test_evaluate_class_arrays_match_the_coco_path():
    ap = evaluate_class([0, 0], [[10, 10, 50, 30], [60, 60, 90, 90]], [0.8, 0.9], [0.08, 0.09],
                        [0], [[10, 10, 50, 30]], [0.08], n_images=1)
    assert ap["all"].ap == pytest.approx(0.5)
