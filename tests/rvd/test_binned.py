"""Binned metrics (distance, box height) against cases computed by hand, and against ap.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rvd.evaluation import evaluate_class
from rvd.evaluation.binned import (
    DISTANCE_BINS,
    HEIGHT_BINS,
    Binning,
    DetectionTable,
    TruthTable,
    binned_metrics,
    distance_from_height_m,
    tables_from_coco,
)


def truth_table(boxes, depth, perceivable=None, image=None, category=None):
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    n = boxes.shape[0]
    return TruthTable(np.zeros(n, np.int64) if image is None else np.asarray(image, np.int64), boxes,
                      np.ones(n, np.int64) if category is None else np.asarray(category, np.int64),
                      np.ones(n, bool) if perceivable is None else np.asarray(perceivable, bool),
                      {"depth_m": np.asarray(depth, dtype=np.float64)})


def det_table(boxes, scores, image=None, **attributes):
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    n = boxes.shape[0]
    return DetectionTable(np.zeros(n, np.int64) if image is None else np.asarray(image, np.int64), boxes,
                          np.ones(n, np.int64), np.asarray(scores, dtype=np.float64),
                          {k: np.asarray(v, dtype=np.float64) for k, v in attributes.items()})


def rows(result, attribute, cls="vehicle"):
    return {r.label: r for r in result.classes[cls].bins[attribute]}


def test_default_bins_and_their_labels():
    assert HEIGHT_BINS.labels() == ["2-4 px", "4-8 px", "8-16 px", "16-32 px", "32-64 px", "64+ px"]
    assert DISTANCE_BINS.labels()[:2] == ["0-25 m", "25-50 m"] and DISTANCE_BINS.labels()[-1] == "200+ m"
    # on an edge: the upper bin (as ap.py's size categories: medium from exactly 0.25 %)
    assert HEIGHT_BINS.index([1.99, 2.0, 3.99, 4.0, 64.0, 1e6, math.nan]).tolist() == [-1, 0, 0, 1, 5, 5, -1]
    assert Binning("x", (0.0, 1.0)).index([1.0, -0.1]).tolist() == [-1, -1]  # a finite last edge is exclusive
    with pytest.raises(ValueError, match="increasing"):
        Binning("x", (0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="increasing"):
        Binning("x", (0.0, math.inf, math.inf))


def test_a_box_exactly_on_an_edge_belongs_to_the_upper_bin():
    # height exactly 8 px, distance exactly 50 m; found by one detection
    truth = truth_table([[10, 10, 20, 18]], [50.0])
    dets = det_table([[10, 10, 20, 18]], [0.9])
    r = binned_metrics(truth, dets, n_images=1, class_names={1: "vehicle"})
    h, d = rows(r, "height_px"), rows(r, "depth_m")
    assert (h["8-16 px"].n_truth, h["8-16 px"].n_tp, h["8-16 px"].ap) == (1, 1, 1.0)
    assert (h["4-8 px"].n_truth, h["4-8 px"].ap) == (0, None)
    assert (d["50-75 m"].n_truth, d["50-75 m"].ap, d["50-75 m"].recall_at_precision) == (1, 1.0, 1.0)
    assert (d["25-50 m"].n_truth, d["25-50 m"].ap) == (0, None)


def test_empty_bins_are_none_never_zero_and_a_missed_bin_is_zero():
    truth = truth_table([[10, 10, 20, 20], [50, 50, 53, 53]], [10.0, 160.0])  # 10 px at 10 m, 3 px at 160 m
    dets = det_table([[10, 10, 20, 20]], [0.9])
    r = binned_metrics(truth, dets, n_images=1, class_names={1: "vehicle"})
    h = rows(r, "height_px")
    assert h["8-16 px"].ap == 1.0
    assert h["2-4 px"].ap == 0.0 and h["2-4 px"].recall_at_precision == 0.0 and h["2-4 px"].n_truth == 1
    for label in ("4-8 px", "16-32 px", "32-64 px", "64+ px"):
        assert h[label].ap is None and h[label].recall_at_precision is None and h[label].n_truth == 0
    d = rows(r, "depth_m")
    assert d["150-175 m"].ap == 0.0 and d["0-25 m"].ap == 1.0 and d["100-125 m"].ap is None
    assert r.classes["vehicle"].all.ap == pytest.approx(0.5)
    assert r.to_json()["classes"]["vehicle"]["bins"]["height_px"][3]["ap"] is None  # null in JSON


def test_a_bin_with_only_non_perceivable_truth_is_empty_and_counts_it_apart():
    # 120 m: not perceivable (and detected); 20 m: perceivable, detected
    truth = truth_table([[10, 10, 20, 20], [60, 60, 64, 64]], [20.0, 120.0], perceivable=[True, False])
    dets = det_table([[60, 60, 64, 64], [10, 10, 20, 20]], [0.95, 0.9])
    r = binned_metrics(truth, dets, n_images=1, class_names={1: "vehicle"})
    far = rows(r, "depth_m")["100-125 m"]
    assert (far.n_truth, far.ap, far.recall_at_precision) == (0, None, None)
    assert (far.n_nonperceivable, far.n_nonperceivable_found, far.n_tp, far.n_fp) == (1, 1, 0, 0)
    # the detection of the non-perceivable box is ignored, not an FP, everywhere: "all" stays perfect
    everything = r.classes["vehicle"].all
    assert (everything.ap, everything.n_tp, everything.n_fp) == (1.0, 1, 0)
    assert (everything.n_truth, everything.n_nonperceivable, everything.n_nonperceivable_found) == (1, 1, 1)
    assert rows(r, "height_px")["4-8 px"].n_nonperceivable == 1


def test_ap_and_recall_at_precision_in_a_bin_by_hand():
    # two truth boxes 10 px tall (8-16 px), at 30 m; TP .9, FP .8 (own height 12 px), TP .7
    truth = truth_table([[0, 0, 10, 10], [40, 40, 50, 50]], [30.0, 30.0])
    dets = det_table([[0, 0, 10, 10], [70, 70, 80, 82], [40, 40, 50, 50]], [0.9, 0.8, 0.7])
    for level, recall in ((0.5, 1.0), (2 / 3, 1.0), (0.7, 0.5), (1.0, 0.5)):
        r = binned_metrics(truth, dets, n_images=1, class_names={1: "vehicle"}, precision_level=level)
        row = rows(r, "height_px")["8-16 px"]
        # points (r .5, p 1), (.5, .5), (1, 2/3): AP = .5 * 1 + .5 * 2/3
        assert row.ap == pytest.approx(0.5 + 0.5 * 2 / 3)
        assert row.recall_at_precision == pytest.approx(recall)
        assert (row.n_tp, row.n_fp) == (2, 1)


def test_unmatched_detections_bin_by_their_own_height_and_by_distance_everywhere_or_by_estimate():
    truth = truth_table([[0, 0, 10, 10]], [30.0])  # 10 px, 30 m
    # an FP 5 px tall ranked above the TP
    dets = det_table([[50, 50, 55, 55], [0, 0, 10, 10]], [0.9, 0.8])
    r = binned_metrics(truth, dets, n_images=1, class_names={1: "vehicle"})
    h = rows(r, "height_px")
    assert h["4-8 px"].n_fp == 1 and h["8-16 px"].n_fp == 0 and h["8-16 px"].ap == 1.0
    d = rows(r, "depth_m")
    # no distance of its own: an FP in every distance bin (precision there a lower bound)
    assert all(row.n_fp == 1 for row in d.values())
    assert d["25-50 m"].ap == pytest.approx(0.5)
    # with an estimate from its height (f = 1000 px, 1.5 m): 300 m for the FP, 150 m for the TP
    own = distance_from_height_m(dets.boxes_xyxy_px[:, 3] - dets.boxes_xyxy_px[:, 1], 1000.0, 1.5)
    np.testing.assert_allclose(own, [300.0, 150.0])
    r = binned_metrics(truth, det_table(dets.boxes_xyxy_px, dets.scores, depth_m=own), n_images=1,
                       class_names={1: "vehicle"})
    d = rows(r, "depth_m")
    assert d["200+ m"].n_fp == 1 and d["25-50 m"].n_fp == 0 and d["25-50 m"].ap == 1.0
    # a hit takes its truth box's bin, whatever its own estimate (150 m): the TP is in 25-50 m
    assert d["25-50 m"].n_tp == 1 and d["150-175 m"].n_tp == 0


def test_a_duplicate_is_an_fp_of_its_truth_boxs_bin():
    truth = truth_table([[0, 0, 10, 10]], [30.0])
    dets = det_table([[0, 0, 10, 10], [0, 0, 10, 9]], [0.9, 0.8])  # the second: IoU 0.9, 9 px tall
    r = binned_metrics(truth, dets, n_images=1, class_names={1: "vehicle"})
    h = rows(r, "height_px")
    assert (h["8-16 px"].n_tp, h["8-16 px"].n_fp) == (1, 1)
    assert sum(row.n_fp for row in h.values()) == 1


def test_truth_outside_every_bin_is_counted_and_ignored():
    # 1 px tall (below 2 px) with no depth; a detection of it is ignored, not an FP
    truth = truth_table([[0, 0, 10, 1], [20, 20, 30, 30]], [math.nan, 40.0])
    dets = det_table([[0, 0, 10, 1], [20, 20, 30, 30]], [0.9, 0.8])
    r = binned_metrics(truth, dets, n_images=1, class_names={1: "vehicle"})
    c = r.classes["vehicle"]
    assert c.n_outside == {"depth_m": 1, "height_px": 1}
    assert all(row.n_fp == 0 for rows_ in c.bins.values() for row in rows_)
    assert rows(r, "height_px")["8-16 px"].ap == 1.0
    assert c.all.n_truth == 2 and c.all.ap == 1.0  # the "all" row has no bins: both boxes count


def test_the_all_row_and_the_bins_agree_with_ap_py():
    rng = np.random.default_rng(3)
    n_img, n_gt, n_det = 12, 40, 120
    xy = rng.uniform(0, 80, (n_gt, 2))
    gt = np.hstack([xy, xy + rng.uniform(2, 30, (n_gt, 2))])
    gt_img = rng.integers(0, n_img, n_gt)
    pick = rng.integers(0, n_gt, n_det)
    det = gt[pick] + rng.normal(0, 1.0, (n_det, 4))
    det[:, 2:] = np.maximum(det[:, 2:], det[:, :2] + 1)
    det_img = gt_img[pick]
    stray = rng.random(n_det) < 0.4
    det_img[stray] = rng.integers(0, n_img, int(stray.sum()))
    scores = rng.random(n_det)
    area = 100.0 * 100.0
    frac_gt = (gt[:, 2] - gt[:, 0]) * (gt[:, 3] - gt[:, 1]) / area
    frac_det = (det[:, 2] - det[:, 0]) * (det[:, 3] - det[:, 1]) / area
    ref = evaluate_class(det_img, det, scores, frac_det, gt_img, gt, frac_gt, n_images=n_img)
    truth = TruthTable(gt_img, gt, np.ones(n_gt, np.int64), np.ones(n_gt, bool),
                       {"depth_m": rng.uniform(0, 220, n_gt), "area": frac_gt})
    dets = DetectionTable(det_img, det, np.ones(n_det, np.int64), scores, {"area": frac_det})
    by_size = Binning("area", (0.0, 0.0025, 0.025, math.inf))
    r = binned_metrics(truth, dets, n_images=n_img, binnings=(HEIGHT_BINS, by_size, DISTANCE_BINS),
                       class_names={1: "vehicle"})
    c = r.classes["vehicle"]
    assert c.all.ap == ref["all"].ap and (c.all.n_tp, c.all.n_fp) == (ref["all"].n_tp, ref["all"].n_fp)
    # the size categories as a binning: the same truth and the same TPs (FPs differ only for duplicates,
    # which take their truth box's bin here and their own area in ap.py)
    for row, cat in zip(c.bins["area"], ("small", "medium", "large"), strict=True):
        assert (row.n_truth, row.n_tp) == (ref[cat].n_truth, ref[cat].n_tp)
    # with own values, every detection is in at most one bin: the bins add up to "all"
    inside = c.all.n_truth - c.n_outside["height_px"]
    assert sum(row.n_truth for row in c.bins["height_px"]) == inside
    assert sum(row.n_tp for row in c.bins["height_px"]) <= c.all.n_tp
    assert sum(row.n_tp + row.n_fp for row in c.bins["area"]) == c.all.n_tp + c.all.n_fp


def test_intervals_are_deterministic_and_absent_for_empty_bins():
    rng = np.random.default_rng(5)
    n_img = 20
    gt = np.array([[10, 10, 20, 20 + k % 30] for k in range(n_img)], dtype=np.float64)
    truth = truth_table(gt, rng.uniform(0, 100, n_img), image=np.arange(n_img))
    dets = det_table(np.vstack([gt, gt + 40]), rng.random(2 * n_img), image=np.tile(np.arange(n_img), 2))
    a = binned_metrics(truth, dets, n_images=n_img, class_names={1: "vehicle"}, resamples=200, seed=4)
    b = binned_metrics(truth, dets, n_images=n_img, class_names={1: "vehicle"}, resamples=200, seed=4)
    assert a.to_json() == b.to_json()
    row = rows(a, "height_px")["16-32 px"]
    assert row.ap_ci is not None and row.ap_ci[0] <= row.ap <= row.ap_ci[1]
    assert row.recall_ci is not None
    assert rows(a, "height_px")["2-4 px"].ap_ci is None  # no truth there
    assert rows(a, "depth_m")["150-175 m"].ap_ci is None
    c = binned_metrics(truth, dets, n_images=n_img, class_names={1: "vehicle"}, resamples=200, seed=5)
    assert c.to_json() != a.to_json()


def test_tables_from_coco_read_perceivable_and_distance():
    truth = {"images": [{"id": 7, "width": 100, "height": 100}, {"id": 9, "width": 100, "height": 100}],
             "annotations": [{"id": 1, "image_id": 7, "category_id": 1, "bbox": [0, 0, 10, 10], "depth_m": 30.0},
                             {"id": 2, "image_id": 9, "category_id": 1, "bbox": [0, 0, 4, 4], "depth_m": 130.0,
                              "perceivable": False},
                             {"id": 3, "image_id": 9, "category_id": 1, "bbox": [50, 50, 4, 4]}],
             "categories": [{"id": 1, "name": "vehicle"}]}
    results = [{"image_id": 9, "category_id": 1, "bbox": [0, 0, 4, 4], "score": 0.9},
               {"image_id": 7, "category_id": 1, "bbox": [0, 0, 10, 10], "score": 0.8}]
    t, d, n, names = tables_from_coco(truth, results)
    assert n == 2 and names == {1: "vehicle"}
    assert t.image.tolist() == [0, 1, 1] and d.image.tolist() == [1, 0]
    assert t.perceivable.tolist() == [True, False, True]
    assert np.isnan(t.attributes["depth_m"][2])
    r = binned_metrics(t, d, n_images=n, class_names=names)
    c = r.classes["vehicle"]
    assert c.n_outside["depth_m"] == 1  # no depth: in no distance bin
    assert rows(r, "depth_m")["125-150 m"].n_nonperceivable_found == 1
    assert c.all.n_truth == 2 and c.all.ap == pytest.approx(0.5)  # the 4 px box at image 9 is missed


def test_paired_differences_by_distance_use_the_same_resamples_for_both_systems():
    """System a finds every box; b finds only the near ones (one per image, 20 images): the far bin's
    difference is 1 and established, the near bin's is 0 with the zero interval, an empty bin is null."""
    from rvd.evaluation.binned import binned_paired_differences

    n = 20
    near = [[10, 10, 30, 30]] * n
    far = [[100, 10, 104, 14]] * n
    image = np.r_[np.arange(n), np.arange(n)]
    truth = truth_table(near + far, [30.0] * n + [180.0] * n, image=image)
    a = det_table(near + far, [0.9] * (2 * n), image=image)
    b = det_table(near, [0.9] * n, image=np.arange(n))
    binning = Binning("depth_m", (0.0, 50.0, 100.0, 200.0), "m")
    d = binned_paired_differences(truth, a, b, n_images=n, binning=binning, class_names={1: "vehicle"},
                                  resamples=200, seed=3)["vehicle"]
    by_bin = {r["bin"]: r for r in d["bins"]}
    assert by_bin["100-200 m"]["difference"] == pytest.approx(1.0) and by_bin["100-200 m"]["established"]
    assert by_bin["100-200 m"]["ci"] == [pytest.approx(1.0), pytest.approx(1.0)]
    assert by_bin["0-50 m"]["difference"] == 0.0 and not by_bin["0-50 m"]["established"]
    assert by_bin["50-100 m"]["difference"] is None  # no truth there
    assert d["all"]["a"] == pytest.approx(1.0) and 0.0 < d["all"]["difference"] < 1.0 and d["all"]["established"]
    again = binned_paired_differences(truth, a, b, n_images=n, binning=binning, class_names={1: "vehicle"},
                                      resamples=200, seed=3)["vehicle"]
    assert again == d  # deterministic given the seed
