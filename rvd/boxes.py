"""Axis-aligned boxes: every format conversion and overlap measure, in one module.

Formats are in the names: ``xyxy`` is ``x1, y1, x2, y2``; ``xywh`` is COCO's ``x, y, w, h``
(top-left corner); ``cxcywh`` is centre and size. All in pixels of the image the box
belongs to (u right, v down; the image spans [0, W] x [0, H]). Boxes are continuous:
area is ``(x2 - x1) * (y2 - y1)``, no +1 convention. A degenerate box (x2 <= x1 or
y2 <= y1) is an error where a valid box is required (:func:`check_boxes`).
Arrays are (N, 4) float; functions never modify their input. :func:`area` is the one box-area
formula of the project: numpy boxes here, torch tensors in the model's IoU, the renderer's truncation.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray


def as_boxes(boxes: ArrayLike) -> NDArray[np.float64]:
    """Boxes as a (N, 4) float64 array (an empty input gives (0, 4))."""
    a = np.asarray(boxes, dtype=np.float64)
    return a.reshape(-1, 4)


def check_boxes(boxes_xyxy: ArrayLike, *, name: str = "boxes") -> NDArray[np.float64]:
    """Return the boxes, raising ``ValueError`` if any is non-finite or degenerate."""
    b = as_boxes(boxes_xyxy)
    bad = ~np.isfinite(b).all(axis=1) | (b[:, 2] <= b[:, 0]) | (b[:, 3] <= b[:, 1])
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}: box {i} {b[i].tolist()} is degenerate or not finite (need x1 < x2, y1 < y2)")
    return b


def xyxy_to_xywh(boxes: ArrayLike) -> NDArray[np.float64]:
    b = as_boxes(boxes)
    return np.column_stack([b[:, 0], b[:, 1], b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]])


def xywh_to_xyxy(boxes: ArrayLike) -> NDArray[np.float64]:
    b = as_boxes(boxes)
    return np.column_stack([b[:, 0], b[:, 1], b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]])


def xyxy_to_cxcywh(boxes: ArrayLike) -> NDArray[np.float64]:
    b = as_boxes(boxes)
    return np.column_stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2, b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]])


def cxcywh_to_xyxy(boxes: ArrayLike) -> NDArray[np.float64]:
    b = as_boxes(boxes)
    half = b[:, 2:] / 2
    return np.column_stack([b[:, :2] - half, b[:, :2] + half])


def area(boxes_xyxy: Any) -> Any:
    """Areas ``(x2 - x1) * (y2 - y1)`` of boxes, each side clipped at 0 (an empty or inverted box has 0).

    Array-likes of N boxes give (N,) float64 px^2. A torch tensor (..., 4) gives a tensor (...) in its
    own dtype, on its device, differentiable (the model's IoU); torch is not imported here.
    """
    b = boxes_xyxy if _is_tensor(boxes_xyxy) else as_boxes(boxes_xyxy)
    return (b[..., 2] - b[..., 0]).clip(min=0) * (b[..., 3] - b[..., 1]).clip(min=0)


def _is_tensor(x: Any) -> bool:
    return type(x).__module__.startswith("torch") and hasattr(x, "clamp")


def intersection(a_xyxy: ArrayLike, b_xyxy: ArrayLike) -> NDArray[np.float64]:
    """Pairwise intersection areas (N, M)."""
    a, b = as_boxes(a_xyxy), as_boxes(b_xyxy)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    wh = np.clip(rb - lt, 0, None)
    return wh[..., 0] * wh[..., 1]


def iou(a_xyxy: ArrayLike, b_xyxy: ArrayLike) -> NDArray[np.float64]:
    """Pairwise intersection over union (N, M) of continuous boxes; 0 where the union is 0."""
    inter = intersection(a_xyxy, b_xyxy)
    union = area(a_xyxy)[:, None] + area(b_xyxy)[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def clip(boxes_xyxy: ArrayLike, width_px: float, height_px: float) -> NDArray[np.float64]:
    """Boxes clipped to the image [0, width_px] x [0, height_px] (may become degenerate)."""
    b = as_boxes(boxes_xyxy).copy()
    b[:, [0, 2]] = np.clip(b[:, [0, 2]], 0, width_px)
    b[:, [1, 3]] = np.clip(b[:, [1, 3]], 0, height_px)
    return b


def scale_and_shift(boxes_xyxy: ArrayLike, scale: float, dx_px: float = 0.0, dy_px: float = 0.0,
                    ) -> NDArray[np.float64]:
    """Boxes after the image is shifted by (dx, dy) and then scaled by ``scale``."""
    b = as_boxes(boxes_xyxy)
    return (b + np.array([dx_px, dy_px, dx_px, dy_px])) * scale
