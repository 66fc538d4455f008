"""The SSD detector (paper IV), assembled from parts passed in (docs/architecture.md, Conventions)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from rvd.model.box_coding import cxcywh_to_xyxy, decode
from rvd.model.nms import batched_nms


@dataclass(frozen=True)
class Detections:
    """One image's detections: ``boxes_xyxy_px`` (n, 4) float32 in input pixels, ``scores`` (n,),
    ``labels`` (n,) int64 model class 1..K (0 is background), descending score."""

    boxes_xyxy_px: Tensor
    scores: Tensor
    labels: Tensor


class SSD(nn.Module):
    """SSD over a multi-scale ``backbone``, default boxes ``priors_cxcywh`` and a ``head``.

    ``forward(rgb (B, 3, H, W), radar (B, 2, H, W) | None)`` -> (cls_logits (B, P, K + 1),
    box_offsets (B, P, 4)) for training, computed in channels-last layout; :meth:`detect` decodes,
    thresholds and applies NMS (paper IV: IoU 0.45, at most 200 detections per image).
    """

    def __init__(self, backbone: nn.Module, priors_cxcywh: Tensor, head: nn.Module, *,
                 image_size_px: tuple[int, int], variances: tuple[float, float] = (0.1, 0.2),
                 score_threshold: float = 0.01, nms_iou: float = 0.45, max_detections: int = 200,
                 candidates: int = 1000) -> None:
        super().__init__()
        self.backbone = backbone
        self.head = head
        self.register_buffer("priors", priors_cxcywh.clone(), persistent=False)
        self.image_size_px = image_size_px
        self.variances = variances
        self.score_threshold = score_threshold
        self.nms_iou = nms_iou
        self.max_detections = max_detections
        self.candidates = candidates

    @property
    def uses_radar(self) -> bool:
        return getattr(self.backbone, "radar", None) is not None

    def forward(self, rgb: Tensor, radar: Tensor | None = None) -> tuple[Tensor, Tensor]:
        w, h = self.image_size_px
        if rgb.shape[-2:] != (h, w):
            raise ValueError(f"rgb: expected input {w}x{h}, got {rgb.shape[-1]}x{rgb.shape[-2]}")
        cl = torch.channels_last  # the layout of the weights (build_model); a no-op for normalised frames
        rgb = rgb.contiguous(memory_format=cl)
        radar = None if radar is None else radar.contiguous(memory_format=cl)
        cls, box = self.head(self.backbone(rgb, radar))
        if cls.shape[1] != self.priors.shape[0]:
            raise RuntimeError(f"head gives {cls.shape[1]} predictions for {self.priors.shape[0]} default boxes")
        return cls, box

    @torch.no_grad()
    def detect(self, rgb: Tensor, radar: Tensor | None = None) -> list[Detections]:
        return self.postprocess(*self.forward(rgb, radar))

    @torch.no_grad()
    def postprocess(self, cls_logits: Tensor, box_offsets: Tensor) -> list[Detections]:
        """Per image: softmax, decode, drop scores <= threshold, top candidates, NMS per class, cap."""
        w, h = self.image_size_px
        scale = torch.tensor([w, h, w, h], dtype=box_offsets.dtype, device=box_offsets.device)
        probs = torch.softmax(cls_logits.float(), dim=-1)[..., 1:]  # (B, P, K)
        boxes = cxcywh_to_xyxy(decode(box_offsets.float(), self.priors, self.variances)) * scale
        boxes[..., 0::2] = boxes[..., 0::2].clamp(0, w)
        boxes[..., 1::2] = boxes[..., 1::2].clamp(0, h)
        k = probs.shape[-1]
        out = []
        for b in range(probs.shape[0]):
            scores = probs[b].reshape(-1)  # (P * K,), prior-major
            keep = scores > self.score_threshold
            bx = boxes[b]
            valid = ((bx[:, 2] > bx[:, 0]) & (bx[:, 3] > bx[:, 1])).repeat_interleave(k)
            idx = torch.nonzero(keep & valid).squeeze(1)
            if idx.numel() > self.candidates:
                top = torch.topk(scores[idx], self.candidates, sorted=False).indices
                idx = idx[top]
            cand_boxes = bx[idx // k]
            cand_scores = scores[idx]
            cand_labels = idx % k + 1
            kept = batched_nms(cand_boxes, cand_scores, cand_labels, self.nms_iou)[: self.max_detections]
            out.append(Detections(cand_boxes[kept], cand_scores[kept], cand_labels[kept]))
        return out
