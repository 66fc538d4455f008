"""Box conversions and SSD's box encoding (Liu et al. 2016, eq. 2, with the usual variances).

Offsets of a box g against a default box p (both cxcywh normalised)::

    t_cx = (g_cx - p_cx) / (v0 * p_w)      t_w = log(g_w / p_w) / v1
    t_cy = (g_cy - p_cy) / (v0 * p_h)      t_h = log(g_h / p_h) / v1

with variances (v0, v1) = (0.1, 0.2). All tensors (..., 4) float.
"""

from __future__ import annotations

import torch
from torch import Tensor

from rvd.boxes import area


def cxcywh_to_xyxy(b: Tensor) -> Tensor:
    half = b[..., 2:] / 2
    return torch.cat([b[..., :2] - half, b[..., :2] + half], dim=-1)


def xyxy_to_cxcywh(b: Tensor) -> Tensor:
    return torch.cat([(b[..., :2] + b[..., 2:]) / 2, b[..., 2:] - b[..., :2]], dim=-1)


def encode(boxes_cxcywh: Tensor, priors_cxcywh: Tensor, variances: tuple[float, float]) -> Tensor:
    """Offsets (..., 4) of ``boxes_cxcywh`` against ``priors_cxcywh`` (broadcast)."""
    p = priors_cxcywh
    txy = (boxes_cxcywh[..., :2] - p[..., :2]) / (variances[0] * p[..., 2:])
    twh = torch.log(boxes_cxcywh[..., 2:] / p[..., 2:]) / variances[1]
    return torch.cat([txy, twh], dim=-1)


def decode(offsets: Tensor, priors_cxcywh: Tensor, variances: tuple[float, float]) -> Tensor:
    """Boxes (..., 4) cxcywh from offsets against the priors: the inverse of :func:`encode`."""
    p = priors_cxcywh
    # exp of a wildly wrong early prediction must not overflow to inf
    twh = torch.clamp(offsets[..., 2:] * variances[1], max=10.0)
    xy = p[..., :2] + offsets[..., :2] * variances[0] * p[..., 2:]
    return torch.cat([xy, p[..., 2:] * torch.exp(twh)], dim=-1)


def box_iou(a_xyxy: Tensor, b_xyxy: Tensor) -> Tensor:
    """Pairwise IoU (..., N, M) of continuous boxes (..., N, 4) and (..., M, 4); 0 where the union is 0."""
    lt = torch.maximum(a_xyxy[..., :, None, :2], b_xyxy[..., None, :, :2])
    rb = torch.minimum(a_xyxy[..., :, None, 2:], b_xyxy[..., None, :, 2:])
    wh = (rb - lt).clamp(min=0)
    inter = wh[..., 0] * wh[..., 1]
    union = area(a_xyxy)[..., :, None] + area(b_xyxy)[..., None, :] - inter
    return torch.where(union > 0, inter / union.clamp(min=1e-12), torch.zeros_like(inter))
