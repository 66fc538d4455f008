"""Hypothesis properties of the VOC2012 AP: bounds, order invariance, monotonicity in a perfect detection."""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from rvd.boxes import iou
from rvd.evaluation import SIZE_CATEGORIES, evaluate_class

IMAGE_AREA = 64.0 * 64.0
N_IMAGES = 3


@st.composite
def scenes(draw):
    """Truth and detections on 3 images of 64x64 px, boxes of 1..40 px per side, distinct scores."""
    def boxes(n):
        xy = draw(st.lists(st.tuples(st.integers(0, 40), st.integers(0, 40), st.integers(1, 24), st.integers(1, 24)),
                           min_size=n, max_size=n))
        return np.array([[x, y, x + w, y + h] for x, y, w, h in xy], dtype=np.float64).reshape(-1, 4)

    n_gt = draw(st.integers(0, 6))
    n_det = draw(st.integers(0, 10))
    gt = boxes(n_gt)
    gt_img = np.array(draw(st.lists(st.integers(0, N_IMAGES - 1), min_size=n_gt, max_size=n_gt)), dtype=np.int64)
    det = boxes(n_det)
    # some detections are jittered copies of truth boxes, so that there are TPs and duplicates
    copies = draw(st.lists(st.integers(0, max(n_gt - 1, 0)), min_size=n_det, max_size=n_det))
    use = draw(st.lists(st.booleans(), min_size=n_det, max_size=n_det))
    det_img = np.array(draw(st.lists(st.integers(0, N_IMAGES - 1), min_size=n_det, max_size=n_det)), dtype=np.int64)
    for k in range(n_det):
        if n_gt and use[k]:
            det[k] = gt[copies[k]] + draw(st.integers(-1, 1))
            det[k, 2:] = np.maximum(det[k, 2:], det[k, :2] + 1)
            det_img[k] = gt_img[copies[k]]
    scores = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=n_det, max_size=n_det, unique=True)))
    return gt_img, gt, det_img, det, scores


def _area(b):
    return (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) / IMAGE_AREA


def _ap(scene):
    gt_img, gt, det_img, det, scores = scene
    return evaluate_class(det_img, det, scores, _area(det), gt_img, gt, _area(gt), n_images=N_IMAGES)


@settings(max_examples=150, deadline=None)
@given(scenes())
def test_ap_is_in_unit_interval_or_null(scene):
    curves = _ap(scene)
    gt = scene[1]
    for cat in SIZE_CATEGORIES:
        c = curves[cat]
        if c.n_truth == 0:
            assert c.ap is None
        else:
            assert 0.0 <= c.ap <= 1.0
            assert c.n_tp <= c.n_truth
    assert curves["all"].n_truth == len(gt)


@settings(max_examples=100, deadline=None)
@given(scenes(), st.randoms(use_true_random=False))
def test_ap_does_not_depend_on_the_order_of_detections(scene, random):
    gt_img, gt, det_img, det, scores = scene
    perm = list(range(len(scores)))
    random.shuffle(perm)
    p = np.array(perm, dtype=np.int64)
    a = _ap(scene)
    b = _ap((gt_img, gt, det_img[p], det[p], scores[p]))
    for cat in SIZE_CATEGORIES:
        assert a[cat].ap == b[cat].ap


@settings(max_examples=150, deadline=None)
@given(scenes(), st.integers(0, 5))
def test_a_perfect_detection_of_a_missed_box_scored_above_all_never_lowers_ap(scene, pick):
    gt_img, gt, det_img, det, scores = scene
    if len(gt) == 0:
        return
    # The property needs truth boxes that are told apart at IoU 0.5: with two truth boxes of one
    # image overlapping at IoU >= 0.5, VOC's rule (compare with the single best box, first on ties)
    # gives the "perfect" detection of the missed one to the other box, which may turn a later TP
    # into a duplicate. Hypothesis found that case (three identical boxes); it is the rule's, not a bug.
    same_image = gt_img[:, None] == gt_img[None, :]
    overlap = iou(gt, gt) >= 0.5
    assume(not (same_image & overlap & ~np.eye(len(gt), dtype=bool)).any())
    before = _ap(scene)
    # a truth box no detection matches (within its own image's truth, IoU >= 0.5 would have made it found)
    missed = [t for t in range(len(gt)) if not _found(t, scene)]
    if not missed:
        return
    t = missed[pick % len(missed)]
    after = _ap((gt_img, gt, np.r_[det_img, gt_img[t]], np.vstack([det, gt[t]]), np.r_[scores, 2.0]))
    for cat in SIZE_CATEGORIES:
        if before[cat].ap is not None:
            assert after[cat].ap >= before[cat].ap - 1e-12


def _found(t, scene):
    gt_img, gt, det_img, det, scores = scene
    from rvd.evaluation.ap import best_truth

    order = np.argsort(-scores, kind="stable")
    iou, idx = best_truth(det_img[order], det[order], gt_img, gt, N_IMAGES)
    return bool(((idx == t) & (iou >= 0.5)).any())
