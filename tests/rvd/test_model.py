"""The detector's parts: golden default boxes and box coding, NMS against brute force, shapes, loss."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rvd.model import (
    ModelConfig,
    SSDLoss,
    batched_nms,
    build_model,
    cxcywh_to_xyxy,
    decode,
    default_boxes,
    encode,
    match,
    nms,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # see tests/rvd/conftest.py


def test_default_boxes_golden():
    # one 1x2 map of a 64x32 input, 2x2 sub-divisions, aspect ratios 1 and 4, scales 0.25 (next 1.0)
    got = default_boxes([(1, 2)], (64, 32), [0.25, 1.0], [1.0, 4.0], [2])
    shapes = [(0.125, 0.25), (0.25, 0.125), (0.25, 0.5)]  # a=1, a=4 (w = .25*2/2), extra sqrt(.25*1) = .5
    centres = [(0.125, 0.25), (0.375, 0.25), (0.125, 0.75), (0.375, 0.75),
               (0.625, 0.25), (0.875, 0.25), (0.625, 0.75), (0.875, 0.75)]
    want = torch.tensor([[cx, cy, w, h] for cx, cy in centres for w, h in shapes], dtype=torch.float32)
    assert got.shape == (24, 4)
    torch.testing.assert_close(got, want)


def test_default_boxes_without_subdivision_and_two_maps():
    got = default_boxes([(2, 2), (1, 1)], (32, 32), [0.2, 0.5, 0.8], [1.0], [1, 1])
    s1, s2 = math.sqrt(0.2 * 0.5), math.sqrt(0.5 * 0.8)
    want = torch.tensor([[0.25, 0.25, 0.2, 0.2], [0.25, 0.25, s1, s1], [0.75, 0.25, 0.2, 0.2], [0.75, 0.25, s1, s1],
                         [0.25, 0.75, 0.2, 0.2], [0.25, 0.75, s1, s1], [0.75, 0.75, 0.2, 0.2], [0.75, 0.75, s1, s1],
                         [0.5, 0.5, 0.5, 0.5], [0.5, 0.5, s2, s2]])
    torch.testing.assert_close(got, want)


def test_encode_golden_and_round_trip():
    prior = torch.tensor([[0.5, 0.5, 0.2, 0.4]])
    box = torch.tensor([[0.55, 0.45, 0.3, 0.2]])
    t = encode(box, prior, (0.1, 0.2))
    want = torch.tensor([[2.5, -1.25, math.log(1.5) / 0.2, math.log(0.5) / 0.2]])
    torch.testing.assert_close(t, want)
    torch.testing.assert_close(decode(t, prior, (0.1, 0.2)), box)
    g = torch.Generator().manual_seed(0)
    priors = torch.rand(500, 4, generator=g) * 0.5 + 0.05
    boxes = torch.rand(500, 4, generator=g) * 0.5 + 0.05
    torch.testing.assert_close(decode(encode(boxes, priors, (0.1, 0.2)), priors, (0.1, 0.2)), boxes,
                               rtol=1e-5, atol=1e-6)


def _greedy_reference(boxes, scores, thr):
    order = sorted(range(len(scores)), key=lambda i: -scores[i])  # Python's sort is stable
    keep = []
    for i in order:
        ok = True
        for j in keep:
            x1, y1 = max(boxes[i][0], boxes[j][0]), max(boxes[i][1], boxes[j][1])
            x2, y2 = min(boxes[i][2], boxes[j][2]), min(boxes[i][3], boxes[j][3])
            inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
            a = (boxes[i][2] - boxes[i][0]) * (boxes[i][3] - boxes[i][1])
            b = (boxes[j][2] - boxes[j][0]) * (boxes[j][3] - boxes[j][1])
            if inter / (a + b - inter) > thr:
                ok = False
                break
        if ok:
            keep.append(i)
    return keep


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("thr", [0.3, 0.45, 0.7])
def test_nms_matches_brute_force(seed, thr):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 200))
    xy = rng.uniform(0, 100, (n, 2))
    wh = rng.uniform(2, 30, (n, 2))
    boxes = np.hstack([xy, xy + wh]).astype(np.float32)
    scores = rng.integers(0, 50, n).astype(np.float32) / 50  # many ties
    got = nms(torch.from_numpy(boxes), torch.from_numpy(scores), thr).tolist()
    assert got == _greedy_reference(boxes.astype(np.float64).tolist(), scores.tolist(), thr)


def test_batched_nms_keeps_groups_apart():
    boxes = torch.tensor([[0, 0, 10, 10], [0, 0, 10, 10], [1, 0, 10, 10]], dtype=torch.float32)
    scores = torch.tensor([0.9, 0.8, 0.7])
    assert batched_nms(boxes, scores, torch.tensor([1, 2, 1]), 0.45).tolist() == [0, 1]
    assert nms(boxes, scores, 0.45).tolist() == [0]


def _priors_count(w, h):
    cfg = ModelConfig(input_width_px=w, input_height_px=h)
    sizes = cfg.feature_sizes()
    return cfg, sizes, sum(fh * fw * 4 * s * s for (fh, fw), s in zip(sizes, cfg.priors.subdivisions, strict=True))


@pytest.mark.parametrize("fusion", ["none", "concat", "add"])
@pytest.mark.parametrize(("w", "h"), [(640, 256), (320, 128)])
def test_forward_shapes_of_each_variant(fusion, w, h):
    _, sizes, n_priors = _priors_count(w, h)
    assert sizes[0] == (h // 8, w // 8)
    model = build_model(ModelConfig(fusion=fusion, input_width_px=w, input_height_px=h))
    model.eval()
    rgb = torch.zeros(1, 3, h, w)
    radar = torch.zeros(1, 2, h, w) if fusion != "none" else None
    with torch.no_grad():
        maps = model.backbone(rgb, radar)
        cls, box = model.head(maps)
    assert [tuple(m.shape[-2:]) for m in maps] == sizes
    c8 = {"none": 128, "concat": 192, "add": 128}[fusion]
    assert [m.shape[1] for m in maps] == [c8, 256, 512, 256, 256]
    assert cls.shape == (1, n_priors, 2) and box.shape == (1, n_priors, 4)
    assert model.priors.shape == (n_priors, 4)
    assert model.uses_radar == (fusion != "none")
    with pytest.raises(ValueError, match="radar"):
        model.backbone(rgb, None if fusion != "none" else torch.zeros(1, 2, h, w))


def test_paper_size_prior_count():
    assert _priors_count(640, 256)[2] == 32 * 80 * 16 + 16 * 40 * 4 + 8 * 20 * 4 + 4 * 10 * 4 + 2 * 5 * 4 == 44360


def test_match_assigns_each_truth_its_best_prior():
    priors = torch.tensor([[0.25, 0.25, 0.5, 0.5], [0.75, 0.75, 0.5, 0.5], [0.5, 0.5, 0.1, 0.1]])
    gt = torch.tensor([[[0.0, 0.0, 0.5, 0.5], [0.45, 0.45, 0.6, 0.6], [0, 0, 0, 0]]])  # equal to prior 0; small
    labels = torch.tensor([[1, 1, 0]])
    mask = torch.tensor([[True, True, False]])
    boxes, lab = match(priors, gt, labels, mask, 0.5)
    # prior 0: IoU 1 with truth 0; prior 2: best prior of truth 1 (IoU .44 < .5, forced); prior 1: background
    assert lab.tolist() == [[1, 0, 1]]
    torch.testing.assert_close(boxes[0, 0], gt[0, 0])
    torch.testing.assert_close(boxes[0, 2], gt[0, 1])


def test_loss_closed_form_with_zero_logits_and_exact_offsets():
    priors = default_boxes([(4, 4)], (32, 32), [0.25, 0.5], [1.0], [1])  # 32 priors
    gt_cxcywh = priors[[5, 10]].clone()
    gt = cxcywh_to_xyxy(gt_cxcywh)[None]
    loss_fn = SSDLoss(priors)
    offsets = encode(priors[None].expand(1, -1, -1).clone(), priors, (0.1, 0.2))  # zeros everywhere...
    offsets[0, 5] = encode(gt_cxcywh[0], priors[5], (0.1, 0.2))
    offsets[0, 10] = encode(gt_cxcywh[1], priors[10], (0.1, 0.2))
    out = loss_fn(torch.zeros(1, 32, 2), offsets, gt, torch.tensor([[1, 1]]), torch.tensor([[True, True]]))
    # 2 positives + 6 hard negatives, each CE log 2, divided by 2 positives
    assert int(out["positives"]) == 2
    assert float(out["cls"]) == pytest.approx(8 * math.log(2) / 2, rel=1e-5)
    assert float(out["box"]) == pytest.approx(0.0, abs=1e-6)


def test_postprocess_caps_and_orders_detections():
    model = build_model(ModelConfig(input_width_px=320, input_height_px=128))
    p = model.priors.shape[0]
    g = torch.Generator().manual_seed(1)
    cls = torch.randn(2, p, 2, generator=g) * 3
    box = torch.randn(2, p, 4, generator=g) * 0.1
    dets = model.postprocess(cls, box)
    for d in dets:
        assert 0 < d.scores.shape[0] <= 200
        assert torch.all(d.scores[:-1] >= d.scores[1:])
        assert torch.all(d.boxes_xyxy_px[:, 2] > d.boxes_xyxy_px[:, 0])
        assert torch.all((d.boxes_xyxy_px >= 0) & (d.boxes_xyxy_px[:, [0, 2]] <= 320).all(1, keepdim=True))
        assert torch.all(d.labels == 1)
        kept = nms(d.boxes_xyxy_px, d.scores, 0.45)
        assert kept.shape[0] == d.scores.shape[0]  # nothing left to suppress
