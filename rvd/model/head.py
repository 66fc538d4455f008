"""SSD's classification and box-regression heads: one 3x3 conv pair per feature map (paper IV)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn


class SSDHead(nn.Module):
    """Dense predictions over the default boxes.

    ``in_channels[k]`` and ``boxes_per_cell[k]`` per feature map; ``num_classes`` object
    classes (background is class 0, so ``num_classes + 1`` scores). ``forward(maps)`` ->
    (cls_logits (B, P, num_classes + 1), box_offsets (B, P, 4)), P in the order of
    :func:`rvd.model.priors.default_boxes`.
    """

    def __init__(self, in_channels: Sequence[int], boxes_per_cell: Sequence[int], num_classes: int) -> None:
        super().__init__()
        if len(in_channels) != len(boxes_per_cell):
            raise ValueError("boxes_per_cell: need one per feature map")
        self.num_classes = num_classes
        self.cls = nn.ModuleList(nn.Conv2d(c, a * (num_classes + 1), 3, padding=1)
                                 for c, a in zip(in_channels, boxes_per_cell, strict=True))
        self.box = nn.ModuleList(nn.Conv2d(c, a * 4, 3, padding=1)
                                 for c, a in zip(in_channels, boxes_per_cell, strict=True))
        for conv in [*self.cls, *self.box]:
            nn.init.normal_(conv.weight, std=0.01)
            nn.init.zeros_(conv.bias)

    def forward(self, maps: Sequence[Tensor]) -> tuple[Tensor, Tensor]:
        b = maps[0].shape[0]
        k1 = self.num_classes + 1
        cls = [c(m).permute(0, 2, 3, 1).reshape(b, -1, k1) for c, m in zip(self.cls, maps, strict=True)]
        box = [r(m).permute(0, 2, 3, 1).reshape(b, -1, 4) for r, m in zip(self.box, maps, strict=True)]
        return torch.cat(cls, dim=1), torch.cat(box, dim=1)
