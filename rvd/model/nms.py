"""Non-maximum suppression, exact greedy, vectorised in torch (no torchvision).

Greedy NMS keeps box i (in descending score order) unless a *kept* higher-scored box overlaps
it by more than the threshold. That rule, ``keep[i] = not any(keep[j] and iou[j, i] > t, j < i)``,
has one solution; iterating it from "keep all" fixes at least one more leading entry per
pass and stops at that solution, so each pass is one matrix-vector product instead of a
Python loop over boxes. Clusters of overlapping detections need a few passes.
"""

from __future__ import annotations

import torch
from torch import Tensor

from rvd.model.box_coding import box_iou


def nms(boxes_xyxy: Tensor, scores: Tensor, iou_threshold: float) -> Tensor:
    """Indices (K,) int64 of the boxes greedy NMS keeps, in descending score order.

    ``boxes_xyxy`` (N, 4), ``scores`` (N,); equal scores keep their input order.
    """
    n = boxes_xyxy.shape[0]
    if n == 0:
        return torch.zeros(0, dtype=torch.int64, device=boxes_xyxy.device)
    order = torch.sort(scores, descending=True, stable=True).indices
    b = boxes_xyxy[order]
    suppresses = torch.triu(box_iou(b, b) > iou_threshold, diagonal=1)  # [j, i]: j before i and overlapping
    s = suppresses.to(torch.float32)
    keep = torch.ones(n, dtype=torch.bool, device=b.device)
    for _ in range(n + 1):
        new = (keep.to(torch.float32) @ s) == 0
        if torch.equal(new, keep):
            break
        keep = new
    return order[keep]


def batched_nms(boxes_xyxy: Tensor, scores: Tensor, groups: Tensor, iou_threshold: float) -> Tensor:
    """NMS within each group (e.g. class): boxes of different groups never suppress each other.

    Shifts each group's boxes to a disjoint region (torchvision's trick), then one :func:`nms`.
    """
    if boxes_xyxy.shape[0] == 0:
        return torch.zeros(0, dtype=torch.int64, device=boxes_xyxy.device)
    span = boxes_xyxy.max() - boxes_xyxy.min() + 1
    shifted = boxes_xyxy + (groups.to(boxes_xyxy.dtype) * span)[:, None]
    return nms(shifted, scores, iou_threshold)
