"""SSD's MultiBox loss (Liu et al. 2016, sec. 2.2; the paper's "same loss function as standard SSD").

Matching: each default box takes the truth box it overlaps most if that IoU >= 0.5; each
truth box also takes its best default box whatever the IoU, so no truth is left unmatched.
Classification: softmax cross-entropy over the positives and the hardest negatives, at most
3 negatives per positive per image. Localisation: smooth L1 on the encoded offsets of the
positives. Both sums are divided by the number of positives in the batch.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional

from rvd.model.box_coding import box_iou, cxcywh_to_xyxy, encode, xyxy_to_cxcywh


def match(priors_cxcywh: Tensor, gt_boxes_xyxy: Tensor, gt_labels: Tensor, gt_mask: Tensor,
          iou_threshold: float) -> tuple[Tensor, Tensor]:
    """Assign truth to default boxes.

    ``priors_cxcywh`` (P, 4) normalised; ``gt_boxes_xyxy`` (B, T, 4) normalised, padded;
    ``gt_labels`` (B, T) int64 in 1..K; ``gt_mask`` (B, T) bool, True for real boxes.
    Returns matched boxes (B, P, 4) xyxy and labels (B, P) int64 (0 = background).
    """
    B, T = gt_labels.shape
    P = priors_cxcywh.shape[0]
    device = priors_cxcywh.device
    if T == 0:
        return torch.zeros(B, P, 4, device=device), torch.zeros(B, P, dtype=torch.int64, device=device)
    iou = box_iou(gt_boxes_xyxy, cxcywh_to_xyxy(priors_cxcywh)[None].expand(B, P, 4))  # (B, T, P)
    iou = torch.where(gt_mask[:, :, None], iou, torch.full_like(iou, -1.0))
    best_iou, best_gt = iou.max(dim=1)  # (B, P)
    best_prior = iou.argmax(dim=2)  # (B, T)
    rows = torch.arange(B, device=device)
    # force every real truth box onto its best default box; later boxes win a shared one (deterministic)
    for t in range(T):
        r = rows[gt_mask[:, t]]
        p = best_prior[r, t]
        best_gt[r, p] = t
        best_iou[r, p] = 2.0
    labels = torch.gather(gt_labels, 1, best_gt)
    labels = torch.where(best_iou >= iou_threshold, labels, torch.zeros_like(labels))
    boxes = torch.gather(gt_boxes_xyxy, 1, best_gt[..., None].expand(B, P, 4))
    return boxes, labels


class SSDLoss(nn.Module):
    """``forward(cls_logits (B, P, K+1), box_offsets (B, P, 4), gt_boxes_xyxy (B, T, 4) normalised,
    gt_labels (B, T), gt_mask (B, T))`` -> dict of scalar tensors "loss", "cls", "box", and "positives"."""

    def __init__(self, priors_cxcywh: Tensor, *, match_iou: float = 0.5, neg_pos_ratio: float = 3.0,
                 variances: tuple[float, float] = (0.1, 0.2), box_weight: float = 1.0) -> None:
        super().__init__()
        self.register_buffer("priors", priors_cxcywh.clone(), persistent=False)
        self.match_iou = match_iou
        self.neg_pos_ratio = neg_pos_ratio
        self.variances = variances
        self.box_weight = box_weight

    def forward(self, cls_logits: Tensor, box_offsets: Tensor, gt_boxes_xyxy: Tensor, gt_labels: Tensor,
                gt_mask: Tensor) -> dict[str, Tensor]:
        with torch.no_grad():
            boxes, labels = match(self.priors, gt_boxes_xyxy, gt_labels, gt_mask, self.match_iou)
            pos = labels > 0
            n_pos = pos.sum(dim=1)  # (B,)
        ce = functional.cross_entropy(cls_logits.float().reshape(-1, cls_logits.shape[-1]), labels.reshape(-1),
                             reduction="none").reshape(labels.shape)
        with torch.no_grad():
            # hard negative mining: rank negatives by their loss, keep the top ratio * positives per image
            neg_loss = ce.detach().masked_fill(pos, -1.0)
            order = neg_loss.argsort(dim=1, descending=True, stable=True)
            rank = order.argsort(dim=1)
            n_neg = torch.clamp((self.neg_pos_ratio * n_pos).long(), max=labels.shape[1] - 1)
            neg = (rank < n_neg[:, None]) & ~pos
        total_pos = n_pos.sum().clamp(min=1).float()
        cls_loss = ce[pos | neg].sum() / total_pos
        if pos.any():
            target = encode(xyxy_to_cxcywh(boxes[pos]), self.priors[None].expand_as(boxes)[pos], self.variances)
            box_loss = functional.smooth_l1_loss(box_offsets[pos].float(), target, reduction="sum") / total_pos
        else:
            box_loss = box_offsets.sum() * 0.0
        return {"loss": cls_loss + self.box_weight * box_loss, "cls": cls_loss.detach(), "box": box_loss.detach(),
                "positives": n_pos.sum().detach()}
