"""Colours and drawing: one set for the MCAP's image annotations and the video (docs/export.md, "Colours").

Boxes are outlines in the colour of their kind (:data:`COLOURS`, RGB; the report's example frames use the
same red, blue and yellow); radar targets are filled dots with a dark rim, coloured by their ego-motion
compensated range rate (:func:`range_rate_colours`: blue approaching, green standing still, red receding,
saturating at +-:data:`RANGE_RATE_SPAN_MPS`). Images are (H, W, 3) uint8 RGB, pixels u right, v down,
spanning [0, W] x [0, H] (rvd/geometry.py). Drawing functions draw into the image they are given.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

#: RGB outline colour of each overlay kind (harness.export.overlays.KINDS).
COLOURS: dict[str, tuple[int, int, int]] = {
    "truth": (60, 120, 255),       # blue
    "detections": (255, 0, 255),   # magenta
    "labels": (255, 40, 40),       # red
    "model": (255, 230, 0),        # yellow
}
#: Range rates (m/s, ego-motion compensated) at the two ends of the radar's colour scale.
RANGE_RATE_SPAN_MPS = 20.0
RIM_RGB = (20, 20, 20)
TEXT_RGB = (255, 255, 255)


def line_thickness(width_px: int) -> int:
    """Outline thickness (px) for an image ``width_px`` wide: 1 up to 640 px, then 1 px more per 640."""
    return max(1, int(width_px) // 640)


def box_outline_pixels(box_xyxy: ArrayLike) -> tuple[int, int, int, int]:
    """The integer corners ``(u1, v1, u2, v2)`` (inclusive) of the outline :func:`draw_boxes` draws for a
    continuous box: the pixels whose centres lie inside it, ``floor(x1) .. ceil(x2) - 1``."""
    x1, y1, x2, y2 = (float(v) for v in np.asarray(box_xyxy, dtype=np.float64).reshape(4))
    u1, v1 = int(np.floor(x1)), int(np.floor(y1))
    return u1, v1, max(u1, int(np.ceil(x2)) - 1), max(v1, int(np.ceil(y2)) - 1)


def draw_boxes(image: np.ndarray, boxes_xyxy_px: ArrayLike, colour: Sequence[int], thickness: int = 1) -> None:
    """Outline boxes (n, 4) ``x1, y1, x2, y2`` (pixels of ``image``) in ``colour`` (RGB), in place; the outline
    runs along the box's outermost pixels (:func:`box_outline_pixels`), inwards for a thicker line."""
    h, w = image.shape[:2]
    colour = tuple(int(c) for c in colour)
    for box in np.asarray(boxes_xyxy_px, dtype=np.float64).reshape(-1, 4):
        u1, v1, u2, v2 = box_outline_pixels(box)
        if u2 < 0 or v2 < 0 or u1 >= w or v1 >= h:
            continue
        for k in range(int(thickness)):
            cv2.rectangle(image, (u1 + k, v1 + k), (max(u1 + k, u2 - k), max(v1 + k, v2 - k)), colour, 1)


def range_rate_colours(range_rate_mps: ArrayLike) -> NDArray[np.uint8]:
    """RGB colours (n, 3) uint8 of range rates (n,) m/s: OpenCV's JET scale over +-RANGE_RATE_SPAN_MPS
    (blue approaching, green standing still, red receding)."""
    rr = np.asarray(range_rate_mps, dtype=np.float64).reshape(-1)
    level = np.clip(np.round(127.5 + 127.5 * rr / RANGE_RATE_SPAN_MPS), 0, 255).astype(np.uint8)
    bgr = cv2.applyColorMap(level.reshape(-1, 1), cv2.COLORMAP_JET).reshape(-1, 3)
    return np.ascontiguousarray(bgr[:, ::-1])


def draw_radar(image: np.ndarray, uv_px: ArrayLike, range_rate_mps: ArrayLike, radius_px: int = 3) -> int:
    """Filled dots of ``radius_px`` at pixels (n, 2) coloured by range rates (n,) m/s (:func:`range_rate_colours`)
    with a dark rim, in place, in the order given (a later dot over an earlier one); returns how many fell
    inside the image."""
    h, w = image.shape[:2]
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    colours = range_rate_colours(range_rate_mps)
    inside = np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    r = int(radius_px)
    for (u, v), c in zip(uv[inside], colours[inside], strict=True):
        centre = (int(u), int(v))
        cv2.circle(image, centre, r + 1, RIM_RGB, -1)
        cv2.circle(image, centre, r, tuple(int(x) for x in c), -1)
    return int(inside.sum())


def draw_text(image: np.ndarray, text: str, origin_px: tuple[int, int], *, scale: float = 0.5,
              colour: Sequence[int] = TEXT_RGB) -> int:
    """``text`` with its baseline's left end at ``origin_px`` on a dark band, in place; returns its width (px)."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    thick = max(1, round(2 * scale))
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    x, y = origin_px
    cv2.rectangle(image, (x - 2, y - th - 3), (x + tw + 2, y + base + 1), RIM_RGB, -1)
    cv2.putText(image, text, (x, y), font, scale, tuple(int(c) for c in colour), thick, cv2.LINE_AA)
    return int(tw)


def draw_legend(image: np.ndarray, entries: Sequence[tuple[str, Sequence[int]]], origin_px: tuple[int, int], *,
                scale: float = 0.45) -> None:
    """Coloured words (``(text, RGB)``) side by side from ``origin_px`` (a baseline), in place."""
    x, y = origin_px
    for text, colour in entries:
        x += draw_text(image, text, (x, y), scale=scale, colour=colour) + 10


def draw_range_rate_scale(image: np.ndarray, origin_px: tuple[int, int], *, width_px: int = 120,
                          scale: float = 0.4) -> None:
    """The radar's colour scale as a bar ``width_px`` wide from ``origin_px`` (its top-left), with its ends
    labelled in m/s, in place."""
    x, y = origin_px
    levels = np.linspace(-RANGE_RATE_SPAN_MPS, RANGE_RATE_SPAN_MPS, width_px)
    bar = np.repeat(range_rate_colours(levels)[None], 8, axis=0)
    h, w = image.shape[:2]
    if x < 0 or y < 0 or x + width_px > w or y + 8 > h:
        return
    image[y:y + 8, x:x + width_px] = bar
    draw_text(image, f"{-RANGE_RATE_SPAN_MPS:+.0f}", (x, y + 22), scale=scale)
    draw_text(image, "radar m/s", (x + width_px // 2 - 30, y + 22), scale=scale)
    draw_text(image, f"{RANGE_RATE_SPAN_MPS:+.0f}", (x + width_px - 24, y + 22), scale=scale)
