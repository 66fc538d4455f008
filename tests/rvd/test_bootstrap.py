"""The image bootstrap: resamples as weights, coverage on cases with known AP, paired differences, seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from coco_cases import LARGE, SMALL, coco_det, coco_truth

from rvd.evaluation import evaluate_class, voc2012_ap
from rvd.evaluation.ap import Counted, counted_by_size, voc2012_ap_rows
from rvd.evaluation.bootstrap import (
    bootstrap_ap,
    bootstrap_coco,
    image_resamples,
    paired_difference,
    paired_difference_coco,
    recall_at_precision,
    resampled_metrics,
    seed_interval,
    t_quantile_975,
)
from rvd.evaluation.coco import parse_results, parse_truth

# ---------------------------------------------------------------------------------------------
# A generating process with a known population AP
# ---------------------------------------------------------------------------------------------
#
# Every image has G truth boxes; each is found with probability Q by one detection whose score is
# N(MU, 1); every image has F false positives with scores N(0, 1). At threshold t, per image,
# recall(t) = Q S(t - MU) and precision(t) = G Q S(t - MU) / (G Q S(t - MU) + F S(t)), S the normal
# survival function; precision falls as recall rises (the likelihood ratio is monotone), so the VOC
# envelope is the curve itself and the population AP is the integral of precision d recall.

G, Q, F = 2, 0.8, 3


def population_ap(mu: float) -> float:
    t = np.linspace(-12.0, 14.0, 100001)
    erfc = np.vectorize(math.erfc)
    s_tp, s_fp = 0.5 * erfc((t - mu) / math.sqrt(2)), 0.5 * erfc(t / math.sqrt(2))
    precision = G * Q * s_tp / (G * Q * s_tp + F * s_fp)
    d_recall = Q * np.exp(-0.5 * (t - mu) ** 2) / math.sqrt(2 * math.pi)
    return float(np.trapezoid(precision * d_recall, t))


def synthetic(rng: np.random.Generator, n_images: int, mu: float) -> Counted:
    """One dataset of the process above, already matched (what AP needs per image)."""
    tp_img = np.repeat(np.arange(n_images), G)
    tp_img = tp_img[rng.random(tp_img.size) < Q]
    fp_img = np.repeat(np.arange(n_images), F)
    img = np.concatenate([tp_img, fp_img])
    scores = np.concatenate([rng.normal(mu, 1.0, tp_img.size), rng.normal(0.0, 1.0, fp_img.size)])
    tp = np.concatenate([np.ones(tp_img.size, bool), np.zeros(fp_img.size, bool)])
    order = np.argsort(-scores, kind="stable")
    return Counted(img[order], scores[order], tp[order], np.repeat(np.arange(n_images), G), n_images)


def test_population_ap_is_what_a_very_large_sample_gives():
    big = synthetic(np.random.default_rng(0), 200_000, 1.5)
    assert big.curve().ap == pytest.approx(population_ap(1.5), abs=2e-3)


def test_the_interval_covers_the_population_ap_at_about_its_nominal_rate():
    # 600 datasets of 80 images (GQ = 1.6 truth boxes found of 2, 3 FPs per image), 400 resamples
    # each. This exact test measures 0.922 (mean width 0.144); with 1000 datasets the rate is
    # 0.92-0.95 (MU 1.5: 0.928 at 100 images, 0.924 at 60; MU 3: 0.947 at 80): a little under the
    # nominal 0.95, from the small positive bias of VOC AP on few images. The binomial sd at 600
    # datasets is 0.011; the test accepts 0.90-0.98.
    truth = population_ap(1.5)
    hits, widths = 0, []
    for r in range(600):
        c = synthetic(np.random.default_rng([r, 1]), 80, 1.5)
        e = bootstrap_ap(c, image_resamples(80, 400, seed=r))
        hits += e.lo <= truth <= e.hi
        widths.append(e.hi - e.lo)
    coverage = hits / 600
    assert 0.90 <= coverage <= 0.98, coverage
    assert 0.05 < float(np.mean(widths)) < 0.3


def test_the_paired_interval_covers_the_true_difference_and_rarely_calls_a_null_one():
    # Two systems on the same images, MU 1.5 and 1.0 (true difference 0.112), and a system against
    # an independent copy of itself (true difference 0). This exact test measures coverage 0.920
    # and a null difference "established" in 6.6 % of 500 pairs (nominal 5 %; 1000 pairs: 0.937
    # and 6.9 %). It accepts coverage 0.89-0.98 and null calls up to 10 %.
    true = population_ap(1.5) - population_ap(1.0)
    cover = called = 0
    for r in range(500):
        rng = np.random.default_rng([r, 2])
        a, b, a2 = synthetic(rng, 80, 1.5), synthetic(rng, 80, 1.0), synthetic(rng, 80, 1.5)
        w = image_resamples(80, 300, seed=r)
        d = paired_difference(a, b, w)
        cover += d.lo <= true <= d.hi
        called += paired_difference(a, a2, w).established
    assert 0.89 <= cover / 500 <= 0.98, cover / 500
    assert called / 500 <= 0.10, called / 500


# ---------------------------------------------------------------------------------------------
# The weights are the resampled dataset
# ---------------------------------------------------------------------------------------------

def box_scene(seed: int, n_images: int = 6):
    rng = np.random.default_rng(seed)
    n_gt, n_det = 18, 50
    xy = rng.uniform(0, 60, (n_gt, 2))
    gt = np.hstack([xy, xy + rng.uniform(2, 25, (n_gt, 2))])
    gt_img = rng.integers(0, n_images, n_gt)
    pick = rng.integers(0, n_gt, n_det)
    det = gt[pick] + rng.normal(0, 1.5, (n_det, 4))
    det[:, 2:] = np.maximum(det[:, 2:], det[:, :2] + 1)
    det_img = gt_img[pick]
    stray = rng.random(n_det) < 0.3
    det_img[stray] = rng.integers(0, n_images, int(stray.sum()))
    return gt_img, gt, det_img, det, rng.random(n_det)


def area_fraction(boxes):
    return (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]) / (100.0 * 100.0)


def test_a_resample_as_weights_gives_the_ap_of_the_duplicated_images():
    n = 6
    gt_img, gt, det_img, det, scores = box_scene(11, n)
    counted = counted_by_size(det_img, det, scores, area_fraction(det), gt_img, gt, area_fraction(gt), n_images=n)
    weights = image_resamples(n, 8, seed=2)
    for size in ("all", "small", "medium"):
        ap, rec = resampled_metrics(counted[size], weights, precision_level=0.5)
        for b, w in enumerate(weights):
            # build the resampled dataset: image i appears w[i] times, each copy a new image
            copies = np.repeat(np.arange(n), w)
            g = [np.flatnonzero(gt_img == i) for i in copies]
            d = [np.flatnonzero(det_img == i) for i in copies]
            gi = np.concatenate([np.full(len(x), k) for k, x in enumerate(g)])
            di = np.concatenate([np.full(len(x), k) for k, x in enumerate(d)])
            gsel, dsel = np.concatenate(g), np.concatenate(d)
            ref = evaluate_class(di, det[dsel], scores[dsel], area_fraction(det[dsel]), gi, gt[gsel],
                                 area_fraction(gt[gsel]), n_images=n)[size]
            if ref.ap is None:
                assert np.isnan(ap[b]) and np.isnan(rec[b])
            else:
                assert ap[b] == pytest.approx(ref.ap, abs=1e-12)
                assert rec[b] == pytest.approx(recall_at_precision(ref.recall, ref.precision, 0.5), abs=1e-12)


def test_voc_rows_are_voc2012_ap_of_each_row():
    rng = np.random.default_rng(1)
    for _ in range(50):
        k = int(rng.integers(1, 30))
        tp = rng.random(k) < 0.5
        tp_c, fp_c = np.cumsum(tp), np.cumsum(~tp)
        n_truth = max(int(tp.sum()) + int(rng.integers(0, 3)), 1)
        rec, pre = tp_c / n_truth, tp_c / (tp_c + fp_c)
        assert voc2012_ap_rows(rec[None], pre[None])[0] == pytest.approx(voc2012_ap(rec, pre), abs=1e-12)
        # repeating a point (a detection of weight 0) changes nothing
        j = int(rng.integers(0, k))
        rr, pp = np.insert(rec, j, rec[j]), np.insert(pre, j, pre[j])
        assert voc2012_ap_rows(rr[None], pp[None])[0] == pytest.approx(voc2012_ap(rec, pre), abs=1e-12)


def test_resamples_are_draws_with_replacement_and_deterministic():
    w = image_resamples(7, 500, seed=3)
    assert w.shape == (500, 7) and (w.sum(axis=1) == 7).all() and (w >= 0).all()
    assert np.array_equal(w, image_resamples(7, 500, seed=3))
    assert not np.array_equal(w, image_resamples(7, 500, seed=4))
    assert abs(w.mean() - 1.0) < 1e-12 and 0.7 < w.var() < 1.0  # multinomial: var = 1 - 1/7
    assert image_resamples(0, 3, seed=0).shape == (3, 0)
    with pytest.raises(ValueError, match="resamples"):
        image_resamples(5, 0)


def test_a_row_of_ones_is_the_data_and_recall_at_precision_by_hand():
    # TP .9, FP .8, TP .7, FP .6 of 3 truth: points (1/3, 1), (1/3, 1/2), (2/3, 2/3), (2/3, 1/2)
    c = Counted(np.array([0, 0, 1, 1]), np.array([0.9, 0.8, 0.7, 0.6]), np.array([True, False, True, False]),
                np.array([0, 1, 1]), 2)
    ap, rec = resampled_metrics(c, np.ones((1, 2), np.int32), precision_level=0.6)
    assert ap[0] == pytest.approx(c.curve().ap) == pytest.approx(1 / 3 + 1 / 3 * 2 / 3)
    assert rec[0] == pytest.approx(2 / 3)
    cur = c.curve()
    assert recall_at_precision(cur.recall, cur.precision, 0.9) == pytest.approx(1 / 3)
    assert recall_at_precision(cur.recall, cur.precision, 0.5) == pytest.approx(2 / 3)  # inclusive
    # image 1 drawn twice, image 0 not: its TP and FP at 0.7 and 0.6 count twice, 4 truth
    ap2, _ = resampled_metrics(c, np.array([[0, 2]]))
    assert ap2[0] == pytest.approx(0.5 * 1.0)  # points (1/2, 1), (1/2, 1/2)


def test_resamples_without_truth_in_the_category_are_left_out():
    # the only small box is on image 0 of 4: about (3/4)^4 = 32 % of resamples have none
    truth = parse_truth(coco_truth({1: [SMALL], 2: [LARGE], 3: [LARGE], 4: [LARGE]}))
    dets = parse_results([coco_det(1, SMALL, 0.9), coco_det(2, LARGE, 0.8), coco_det(3, LARGE, 0.7)])
    est = bootstrap_coco(truth, dets, resamples=1000, seed=0)["vehicle"]
    assert 0.55 < est["small"].n_defined / 1000 < 0.8
    assert est["small"].interval == (1.0, 1.0)  # whenever it is there it is found
    assert est["all"].n_defined == 1000
    assert est["medium"].value is None and est["medium"].interval is None and est["medium"].n_defined == 0
    lo, hi = est["large"].interval
    assert est["large"].value == pytest.approx(2 / 3) and lo <= est["large"].value <= hi and lo < hi


def test_bootstrap_is_deterministic_given_the_seed():
    truth = parse_truth(coco_truth({i: [LARGE, SMALL] for i in range(1, 9)}))
    dets = parse_results([coco_det(i, LARGE, 0.1 * i) for i in range(1, 9)]
                         + [coco_det(i, [50, 50, 20, 20], 0.05 * i) for i in range(1, 9)])
    a = bootstrap_coco(truth, dets, resamples=300, seed=7)
    assert a == bootstrap_coco(truth, dets, resamples=300, seed=7)
    assert a != bootstrap_coco(truth, dets, resamples=300, seed=8)


def test_the_paired_difference_of_a_system_with_itself_is_exactly_zero():
    truth = parse_truth(coco_truth({i: [LARGE, SMALL] for i in range(1, 9)}))
    dets = parse_results([coco_det(i, LARGE, 0.1 * i) for i in range(1, 9)]
                         + [coco_det(i, [50, 50, 20, 20], 0.05 * i) for i in range(1, 9)])
    d = paired_difference_coco(truth, dets, dets, resamples=500, seed=1)["vehicle"]
    for size in ("all", "small", "large"):
        assert d[size].difference == 0.0 and (d[size].lo, d[size].hi) == (0.0, 0.0)
        assert not d[size].established and "not established" in d[size].verdict()
    assert d["medium"].difference is None and d["medium"].verdict().startswith("undefined")
    # a system that finds the small boxes too is better on "small" and on "all", established
    better = parse_results([*(coco_det(i, SMALL, 0.95) for i in range(1, 9)),
                            *(coco_det(i, LARGE, 0.1 * i) for i in range(1, 9))])
    d = paired_difference_coco(truth, better, dets, resamples=500, seed=1)["vehicle"]
    assert d["small"].difference == pytest.approx(1.0) and d["small"].established
    assert d["small"].verdict().startswith("established: higher")
    j = d["all"].to_json()
    assert j["established"] is True and j["ci"][0] > 0 and j["resamples"] == 500


def test_a_paired_difference_needs_the_same_truth():
    a = Counted(np.array([0]), np.array([0.5]), np.array([True]), np.array([0]), 2)
    b = Counted(np.array([0]), np.array([0.5]), np.array([True]), np.array([1]), 2)
    with pytest.raises(ValueError, match="different truth"):
        paired_difference(a, b, image_resamples(2, 10, 0))


def test_intervals_over_seeds_are_student_t():
    s = seed_interval([0.1, 0.3])
    half = 12.7062 * math.sqrt(0.02) / math.sqrt(2)
    assert (s.mean, s.n) == (pytest.approx(0.2), 2)
    assert (s.lo, s.hi) == (pytest.approx(0.2 - half), pytest.approx(0.2 + half))
    assert not s.established and "includes zero" in s.verdict()
    s = seed_interval([0.10, 0.12, 0.11, None])
    assert s.n == 3 and s.established and s.lo > 0 and "excludes zero" in s.verdict()
    one = seed_interval([0.2])
    assert one.lo is None and not one.established and "one seed" in one.verdict()
    assert seed_interval([None]).mean is None
    # the table meets the expansion smoothly, and both match scipy where it is installed
    assert abs(t_quantile_975(30) - t_quantile_975(31)) < 0.01
    assert t_quantile_975(10_000) == pytest.approx(1.96, abs=1e-3)
    stats = pytest.importorskip("scipy.stats")
    for df in (1, 2, 5, 30, 31, 45, 200):
        assert t_quantile_975(df) == pytest.approx(float(stats.t.ppf(0.975, df)), abs=1e-4)


def test_one_image_gives_no_interval_and_establishes_nothing():
    # every resample of one image is that image: a zero-width interval would be a false certainty
    truth = parse_truth(coco_truth({1: [LARGE, SMALL]}))
    a = parse_results([coco_det(1, LARGE, 0.9), coco_det(1, SMALL, 0.8)])
    b = parse_results([coco_det(1, LARGE, 0.9)])
    d = paired_difference_coco(truth, a, b, resamples=100, seed=0)["vehicle"]["small"]
    assert d.difference == 1.0 and d.lo is None and d.n_defined == 0 and not d.established
    assert d.verdict().startswith("not established (no interval")
    e = bootstrap_coco(truth, a, resamples=100, seed=0)["vehicle"]["all"]
    assert e.value == 1.0 and e.interval is None
