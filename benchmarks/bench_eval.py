"""Evaluation throughput: VOC2012 AP by size for N images x D detections (issue 7 aim: 5000 x 200 in < 2 s).

    python benchmarks/bench_eval.py [--images 5000] [--detections 200] [--truth 8] [--json]

Times ``evaluate_arrays`` (matching, four size categories, AP) on parsed arrays. The bare baseline
is the least any AP needs: one argsort of the scores and one cumulative sum.

With ``--json``, also the decoding of the same results as a COCO results file (its JSON bytes):
the standard ``json.loads`` (untyped) against the strict typed msgspec decoder that
:mod:`rvd.evaluation.coco` uses (the ratio), and ``parse_results`` end to end (decode, type and
value checks, arrays) from the bytes against ``json.loads`` then ``parse_results`` of the objects.
Off by default: writing and decoding a million results takes tens of seconds.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np

from rvd.evaluation.ap import evaluate_arrays
from rvd.evaluation.coco import RESULTS_DECODER, CocoDetections, CocoTruth, parse_results, results_to_json

W, H = 640, 256


def scene(n_images: int, n_det: int, n_truth: int, seed: int) -> tuple[CocoTruth, CocoDetections]:
    rng = np.random.default_rng(seed)
    ids = np.arange(1, n_images + 1, dtype=np.int64)
    t_img = np.repeat(ids, n_truth)
    xy = rng.uniform(0, [W - 60, H - 40], (t_img.size, 2))
    wh = rng.uniform(3, 60, (t_img.size, 2))
    t_boxes = np.hstack([xy, xy + wh])
    d_img = np.repeat(ids, n_det)
    # half the detections jitter a truth box of their image, half are anywhere
    pick = np.repeat(np.arange(n_images) * n_truth, n_det) + rng.integers(0, n_truth, d_img.size)
    d_boxes = t_boxes[pick] + rng.normal(0, 2, (d_img.size, 4))
    anywhere = rng.random(d_img.size) < 0.5
    xy = rng.uniform(0, [W - 60, H - 40], (int(anywhere.sum()), 2))
    d_boxes[anywhere] = np.hstack([xy, xy + rng.uniform(3, 60, xy.shape)])
    d_boxes[:, 2:] = np.maximum(d_boxes[:, 2:], d_boxes[:, :2] + 1)
    truth = CocoTruth(ids, np.full(n_images, float(W)), np.full(n_images, float(H)), {1: "vehicle"},
                      t_img, np.ones(t_img.size, np.int64), t_boxes)
    dets = CocoDetections(d_img, np.ones(d_img.size, np.int64), d_boxes, rng.random(d_img.size))
    return truth, dets


def best_of(repeat: int, fn: Callable[[], object]) -> float:
    """The least wall time of ``repeat`` calls of ``fn``, seconds."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def time_decoding(dets: CocoDetections, repeat: int) -> None:
    """Print the decode times of ``dets`` written as a COCO results file (module docstring)."""
    data = json.dumps(results_to_json(dets.image_ids, dets.category_ids, dets.boxes_xyxy_px, dets.scores)).encode()
    stdlib = best_of(repeat, lambda: json.loads(data))
    typed = best_of(repeat, lambda: RESULTS_DECODER.decode(data))
    print(f"decode {len(data) / 1e6:.0f} MB of results: json.loads {stdlib:.3f} s, msgspec typed strict {typed:.3f} s"
          f"  ratio {stdlib / typed:.1f}x")
    new = best_of(repeat, lambda: parse_results(data))
    old = best_of(repeat, lambda: parse_results(json.loads(data)))
    print(f"parse_results: from the bytes {new:.3f} s, json.loads then parse_results of the objects {old:.3f} s"
          f"  ratio {old / new:.1f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=5000)
    ap.add_argument("--detections", type=int, default=200)
    ap.add_argument("--truth", type=int, default=8, help="truth boxes per image")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true",
                    help="also time decoding the results as a COCO results file: json.loads against msgspec")
    args = ap.parse_args()
    truth, dets = scene(args.images, args.detections, args.truth, 0)
    best = float("inf")
    for _ in range(args.repeat):
        t = time.perf_counter()
        curves = evaluate_arrays(truth, dets)
        best = min(best, time.perf_counter() - t)
    base = float("inf")
    for _ in range(args.repeat):
        t = time.perf_counter()
        order = np.argsort(-dets.scores, kind="stable")
        np.cumsum(dets.scores[order] > 0.5)
        base = min(base, time.perf_counter() - t)
    n = len(dets)
    print(f"{args.images} images x {args.detections} detections ({n} detections, {truth.ann_image_ids.size} truth)")
    print(f"evaluate (4 size categories): {best:.3f} s  ({n / best / 1e6:.2f} M detections/s)  "
          f"AP all {curves[1]['all'].ap:.3f}")
    print(f"bare baseline (argsort + cumsum): {base:.3f} s  ratio {best / base:.1f}x")
    if args.json:
        time_decoding(dets, args.repeat)


if __name__ == "__main__":
    main()
