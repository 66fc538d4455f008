"""Augmentation and resizing of one frame (paper V-A), numpy + OpenCV, run in the loader's workers.

A frame is RGB (H, W, 3) uint8, radar (H, W, 2) uint8 and its boxes (n, 4) float32 xyxy in
the frame's pixels. Every random number comes from the ``numpy.random.Generator`` passed in,
drawn in a fixed order whatever branches are taken, so a (seed, iteration, slot) key gives
the same sample in any worker and after a resume.

Radar is resized with nearest-neighbour sampling: interpolating would blend a target's range
with the empty background into ranges nobody measured.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from rvd.training.config import AugmentConfig


def _resize(img: NDArray[np.uint8], size: tuple[int, int], *, nearest: bool) -> NDArray[np.uint8]:
    w, h = size
    if img.shape[1] == w and img.shape[0] == h:
        return np.ascontiguousarray(img)
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_AREA if w < img.shape[1] else cv2.INTER_LINEAR
    out = cv2.resize(np.ascontiguousarray(img), (w, h), interpolation=interp)
    return out.reshape(h, w, img.shape[2])


def resize_frame(rgb: NDArray[np.uint8], radar: NDArray[np.uint8], boxes_xyxy_px: NDArray[np.float32],
                 size_px: tuple[int, int]) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float32]]:
    """The frame resized to ``size_px`` (width, height), boxes scaled with it."""
    h, w = rgb.shape[:2]
    sx, sy = size_px[0] / w, size_px[1] / h
    boxes = (boxes_xyxy_px * np.array([sx, sy, sx, sy], dtype=np.float32)).astype(np.float32)
    return _resize(rgb, size_px, nearest=False), _resize(radar, size_px, nearest=True), boxes


def hue_saturation(rgb: NDArray[np.uint8], hue_shift_deg: float, saturation_scale: float) -> NDArray[np.uint8]:
    """RGB with its hue rotated by ``hue_shift_deg`` and saturation scaled by ``saturation_scale``."""
    if hue_shift_deg == 0.0 and saturation_scale == 1.0:
        return rgb
    hsv = cv2.cvtColor(rgb.astype(np.float32) / 255.0, cv2.COLOR_RGB2HSV)  # H in [0, 360), S, V in [0, 1]
    hsv[..., 0] = np.mod(hsv[..., 0] + hue_shift_deg, 360.0)
    hsv[..., 1] = np.clip(hsv[..., 1] * saturation_scale, 0.0, 1.0)
    out = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8)


def augment_frame(rgb: NDArray[np.uint8], radar: NDArray[np.uint8], boxes_xyxy_px: NDArray[np.float32],
                  labels: NDArray[np.int64], rng: np.random.Generator, config: AugmentConfig,
                  size_px: tuple[int, int]) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float32],
                                                     NDArray[np.int64]]:
    """Flip (p), crop (p) to a random window then resize to ``size_px``, hue/saturation on RGB.

    Returns RGB (h, w, 3), radar (h, w, 2) at ``size_px`` = (w, h), the boxes that survive
    (those whose centre lies in the crop window, clipped to it) and their labels.
    """
    u = rng.random(8)  # fixed draw order: flip, crop?, crop w, crop h, crop x, crop y, hue, saturation
    H, W = rgb.shape[:2]
    boxes = boxes_xyxy_px.astype(np.float32).reshape(-1, 4)
    if u[0] < config.flip_p:
        rgb, radar = rgb[:, ::-1], radar[:, ::-1]
        boxes = np.stack([W - boxes[:, 2], boxes[:, 1], W - boxes[:, 0], boxes[:, 3]], axis=1)
    if u[1] < config.crop_p:
        lo, hi = config.crop_min_fraction, config.crop_max_fraction
        cw = max(1, round(W * (lo + (hi - lo) * u[2])))
        ch = max(1, round(H * (lo + (hi - lo) * u[3])))
        x0 = int(np.floor(u[4] * (W - cw + 1)))
        y0 = int(np.floor(u[5] * (H - ch + 1)))
        rgb, radar = rgb[y0:y0 + ch, x0:x0 + cw], radar[y0:y0 + ch, x0:x0 + cw]
        cx = (boxes[:, 0] + boxes[:, 2]) / 2
        cy = (boxes[:, 1] + boxes[:, 3]) / 2
        inside = (cx > x0) & (cx < x0 + cw) & (cy > y0) & (cy < y0 + ch)
        boxes = boxes[inside] - np.array([x0, y0, x0, y0], dtype=np.float32)
        labels = labels[inside]
        boxes = np.clip(boxes, 0, np.array([cw, ch, cw, ch], dtype=np.float32))
    rgb, radar, boxes = resize_frame(rgb, radar, boxes, size_px)
    ok = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
    boxes, labels = boxes[ok], labels[ok]
    hue = config.hue_max_deg * (2 * u[6] - 1)
    sat = 1.0 + config.saturation_max_fraction * (2 * u[7] - 1)
    rgb = hue_saturation(rgb, hue, sat)
    return rgb, radar, boxes.astype(np.float32), labels
