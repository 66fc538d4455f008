"""Default boxes (SSD's priors), with duplication at sub-divisions of the cells (paper IV-A).

Boxes are (P, 4) float32 ``cx, cy, w, h`` normalised by the input width and height (so 0..1
spans the image). Order: feature map by feature map, then cell rows (y), cell columns (x),
then sub-division row, sub-division column, then box shape -- the order in which
:class:`rvd.model.head.SSDHead` lays out its predictions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor


def box_shapes(scale: float, next_scale: float, aspect_ratios: Sequence[float], image_aspect: float,
               ) -> list[tuple[float, float]]:
    """(w, h) of the boxes at one position, normalised; ``scale`` a fraction of the input height.

    One box per aspect ratio a (width / height in pixels, area ``scale**2`` of the height
    squared), then the square of side ``sqrt(scale * next_scale)`` (SSD's extra box).
    ``image_aspect`` is input width / height, so a box of ``s`` height-units is ``s / aspect``
    wide in normalised x.
    """
    shapes = [(scale * math.sqrt(a) / image_aspect, scale / math.sqrt(a)) for a in aspect_ratios]
    extra = math.sqrt(scale * next_scale)
    shapes.append((extra / image_aspect, extra))
    return shapes


def default_boxes(feature_sizes: Sequence[tuple[int, int]], image_size_px: tuple[int, int],
                  scales: Sequence[float], aspect_ratios: Sequence[float], subdivisions: Sequence[int],
                  ) -> Tensor:
    """All default boxes (P, 4) float32 cxcywh normalised (see the module docstring).

    ``feature_sizes`` (height, width) per map; ``image_size_px`` (width, height) of the input;
    ``scales`` one per map plus one; ``subdivisions`` one per map. Box centres of map k with
    sub-division s are at ``((x + (i + 0.5) / s) / W_k, (y + (j + 0.5) / s) / H_k)``.
    """
    if len(scales) != len(feature_sizes) + 1 or len(subdivisions) != len(feature_sizes):
        raise ValueError("scales: need one per feature map plus one, and one subdivision per map")
    aspect = image_size_px[0] / image_size_px[1]
    out = []
    for k, ((fh, fw), s) in enumerate(zip(feature_sizes, subdivisions, strict=True)):
        shapes = torch.tensor(box_shapes(scales[k], scales[k + 1], aspect_ratios, aspect), dtype=torch.float64)
        sub = (torch.arange(s, dtype=torch.float64) + 0.5) / s
        cy = (torch.arange(fh, dtype=torch.float64)[:, None] + sub[None, :]).reshape(-1) / fh  # (fh * s,)
        cx = (torch.arange(fw, dtype=torch.float64)[:, None] + sub[None, :]).reshape(-1) / fw  # (fw * s,)
        # (fh, s, fw, s) positions, ordered y, x, sub-y, sub-x
        cy4 = cy.reshape(fh, s)[:, None, :, None].expand(fh, fw, s, s)
        cx4 = cx.reshape(fw, s)[None, :, None, :].expand(fh, fw, s, s)
        centres = torch.stack([cx4, cy4], dim=-1).reshape(-1, 1, 2).expand(-1, shapes.shape[0], 2)
        sizes = shapes[None].expand(centres.shape[0], -1, 2)
        out.append(torch.cat([centres, sizes], dim=-1).reshape(-1, 4))
    return torch.cat(out).to(torch.float32)


def boxes_per_cell(num_shapes: int, subdivisions: Sequence[int]) -> list[int]:
    """Default boxes per feature-map cell for each map: shapes x subdivision squared."""
    return [num_shapes * s * s for s in subdivisions]
