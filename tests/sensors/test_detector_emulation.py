"""The emulated labelling detector (paper III-A): misses small objects, finds large ones, noisy
boxes, false positives at the set rate, class confusion, and scores that rank true above false."""

from __future__ import annotations

import numpy as np
import pytest

from rvd.boxes import iou
from rvd.drive import PEDESTRIAN_CYCLIST, VEHICLE
from sensors.detector_emulation import DetectorSettings, emulate_detections, emulate_image

W, H = 1280, 960


def _objects(heights: np.ndarray, rng: np.random.Generator, n_frames: int) -> tuple[np.ndarray, ...]:
    n = heights.size
    w = heights * 1.5
    x1 = rng.uniform(0, W - w)
    y1 = rng.uniform(0, H - heights)
    boxes = np.column_stack([x1, y1, x1 + w, y1 + heights])
    frame_index = np.sort(rng.integers(0, n_frames, n))
    return frame_index, boxes, np.full(n, VEHICLE), np.ones(n)


def _run(settings: DetectorSettings, heights: np.ndarray, *, seed: int = 0, n_frames: int = 2000,
         visibility: np.ndarray | None = None):
    rng = np.random.default_rng(seed)
    fi, boxes, cls, vis = _objects(heights, rng, n_frames)
    if visibility is not None:
        vis = visibility
    out = emulate_detections(np.arange(n_frames), fi, boxes, cls, vis, width_px=W, height_px=H,
                             settings=settings, rng=np.random.default_rng(seed + 1))
    return out, boxes


def test_detection_rate_rises_with_pixel_height() -> None:
    s = DetectorSettings(fp_per_image=0.0)
    heights = np.repeat([6.0, 12.0, 18.0, 24.0, 32.0, 48.0, 96.0, 300.0], 2000)
    out, _ = _run(s, heights)
    found = np.zeros(heights.size, bool)
    found[out.truth_row[out.truth_row >= 0]] = True
    rates = found.reshape(8, -1).mean(axis=1)
    assert np.all(np.diff(rates) > -0.02) and rates[-1] > rates[0]
    np.testing.assert_allclose(rates, s.p_detect(np.array([6, 12, 18, 24, 32, 48, 96, 300.0])), atol=0.035)
    assert rates[:2].max() < 0.15  # most small objects are missed
    assert rates[-2:].min() > 0.95  # large ones nearly always found
    assert abs(rates[3] - 0.49) < 0.04  # half at height_50_px
    assert out.detections.boxes_xyxy_px.shape[0] == int(found.sum())


def test_visibility_scales_detection() -> None:
    s = DetectorSettings(fp_per_image=0.0)
    heights = np.full(6000, 200.0)
    vis = np.repeat([0.05, 0.5, 1.0], 2000)
    out, _ = _run(s, heights, visibility=vis)
    found = np.zeros(heights.size, bool)
    found[out.truth_row[out.truth_row >= 0]] = True
    rates = found.reshape(3, -1).mean(axis=1)
    assert rates[0] == 0.0  # below min_visibility
    assert abs(rates[1] - 0.49) < 0.04 and rates[2] > 0.95


def _paired_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    iw = np.clip(np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0, None)
    inter = iw * ih
    area = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]) + (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / (area - inter)


def test_box_noise_grows_as_objects_shrink() -> None:
    s = DetectorSettings(fp_per_image=0.0, class_confusion=0.0)
    heights = np.repeat([30.0, 300.0], 3000)
    out, boxes = _run(s, heights)
    tr = out.truth_row
    ious = _paired_iou(out.detections.boxes_xyxy_px.astype(np.float64), boxes[tr])
    small, large = ious[heights[tr] == 30.0], ious[heights[tr] == 300.0]
    assert large.mean() > 0.9 and small.mean() < large.mean() - 0.03
    # The y-edge error matches the documented sigma: 0.03 * (1 + 20 / h) * h.
    dy = out.detections.boxes_xyxy_px[:, 1] - boxes[tr, 1]
    for h in (30.0, 300.0):
        want = 0.03 * (1 + 20 / h) * h
        assert abs(np.std(dy[heights[tr] == h]) / want - 1) < 0.1


def test_false_positive_rate_matches_parameter() -> None:
    for rate in (0.2, 1.5):
        s = DetectorSettings(fp_per_image=rate)
        out, _ = _run(s, np.full(100, 100.0), n_frames=4000)
        n_fp = int(np.sum(out.truth_row < 0))
        assert abs(n_fp / 4000 - rate) < 4 * np.sqrt(rate / 4000)
        fp = out.detections.boxes_xyxy_px[out.truth_row < 0]
        assert np.all(fp[:, :2] >= 0) and np.all(fp[:, 2] <= W) and np.all(fp[:, 3] <= H)
        assert np.all(fp[:, 2] > fp[:, 0]) and np.all(fp[:, 3] > fp[:, 1])


def test_false_positives_land_on_clutter() -> None:
    s = DetectorSettings(fp_per_image=2.0, fp_clutter_fraction=1.0)
    clutter = np.array([[100.0, 100.0, 140.0, 200.0]])
    rng = np.random.default_rng(3)
    out = emulate_image(np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0), width_px=W, height_px=H,
                        settings=s, rng=rng, clutter_boxes_xyxy_px=clutter)
    boxes = out.detections.boxes_xyxy_px.astype(np.float64)
    assert np.all(iou(boxes, clutter)[:, 0] > 0.4)
    # Over many images: clutter only in even frames; the FPs of odd frames fall back to random boxes.
    frames = np.arange(400)
    half = DetectorSettings(fp_per_image=1.0, fp_clutter_fraction=0.5)
    out = emulate_detections(frames, np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0),
                             width_px=W, height_px=H, settings=half, rng=rng,
                             clutter_frame_index=frames[::2], clutter_boxes_xyxy_px=np.repeat(clutter, 200, 0))
    on = iou(out.detections.boxes_xyxy_px.astype(np.float64), clutter)[:, 0] > 0.4
    even = out.detections.frame_index % 2 == 0
    assert abs(on[even].mean() - 0.5) < 0.1 and on[~even].mean() < 0.02


def test_scores_rank_true_detections_above_false_ones() -> None:
    s = DetectorSettings(fp_per_image=1.0)
    out, _ = _run(s, np.exp(np.random.default_rng(9).uniform(np.log(8), np.log(300), 4000)))
    score = out.detections.scores
    tp, fp = score[out.truth_row >= 0], score[out.truth_row < 0]
    assert tp.mean() > fp.mean() + 0.15
    # P(true score > false score): the ranking AUC.
    auc = np.mean(tp[:, None] > fp[None, :2000])
    assert auc > 0.75
    p_cls = out.detections.p_class_given_object
    assert p_cls.min() >= 0.5 and p_cls.max() <= 1.0


def test_class_confusion_rate() -> None:
    s = DetectorSettings(fp_per_image=0.0, class_confusion=0.2)
    rng = np.random.default_rng(1)
    n = 5000
    boxes = np.tile([10.0, 10.0, 110.0, 210.0], (n, 1))
    cls = np.where(rng.random(n) < 0.5, VEHICLE, PEDESTRIAN_CYCLIST)
    out = emulate_detections(np.arange(n), np.arange(n), boxes, cls, np.ones(n), width_px=W, height_px=H,
                             settings=s, rng=rng)
    wrong = out.detections.class_id != cls[out.truth_row]
    assert abs(wrong.mean() - 0.2) < 0.025
    # Confused classes get lower P(C|O) on average.
    p = out.detections.p_class_given_object
    assert p[wrong].mean() < p[~wrong].mean() - 0.1


def test_deterministic_in_the_rng() -> None:
    s = DetectorSettings()
    a, _ = _run(s, np.full(300, 30.0), seed=4, n_frames=50)
    b, _ = _run(s, np.full(300, 30.0), seed=4, n_frames=50)
    assert a.detections == b.detections
    c, _ = _run(s, np.full(300, 30.0), seed=5, n_frames=50)
    assert c.detections != a.detections


def test_settings_validate() -> None:
    with pytest.raises(ValueError, match="cameras: unknown camera"):
        DetectorSettings(cameras=("camera_z",))
    with pytest.raises(ValueError, match="class_confusion: must be <= 1"):
        DetectorSettings(class_confusion=1.5)
    with pytest.raises(ValueError, match="height_scale_px"):
        DetectorSettings(height_scale_px=0.0)


def test_a_frames_detections_do_not_depend_on_the_other_frames_given() -> None:
    from harness.recording import detector_rng
    from sensors.detector_emulation import emulate_frames

    rng = np.random.default_rng(3)
    n_frames = 40
    fi, boxes, cls, vis = _objects(rng.uniform(10.0, 120.0, 200), rng, n_frames)
    clutter_fi = np.arange(n_frames)
    clutter = np.tile([[100.0, 50.0, 110.0, 90.0]], (n_frames, 1))
    s = DetectorSettings(fp_per_image=1.0)

    def run(frames: np.ndarray):
        keep = np.isin(fi, frames)
        ckeep = np.isin(clutter_fi, frames)
        return emulate_frames(frames, fi[keep], boxes[keep], cls[keep], vis[keep], width_px=W, height_px=H,
                              settings=s, frame_rng=detector_rng(9, "camera_a"),
                              clutter_frame_index=clutter_fi[ckeep], clutter_boxes_xyxy_px=clutter[ckeep]).detections

    every, selected = run(np.arange(n_frames)), run(np.arange(0, n_frames, 5))
    assert selected.frames.tolist() == list(range(0, n_frames, 5))
    assert selected.frame_index.size > 0
    for f in selected.frames:
        a, b = every.for_frame(int(f)), selected.for_frame(int(f))
        for x, y in zip(a, b, strict=True):
            assert x.tobytes() == y.tobytes()
    other_camera = emulate_frames(np.arange(n_frames), fi, boxes, cls, vis, width_px=W, height_px=H, settings=s,
                                  frame_rng=detector_rng(9, "camera_b")).detections
    assert not np.array_equal(other_camera.boxes_xyxy_px[:5], every.boxes_xyxy_px[:5])
