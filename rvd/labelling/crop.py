"""Crop and downscale (paper section III-E): A's image to the dataset's image, boxes to match.

The rig says how many rows to remove: ``crop_top_px`` at the top (sky) and ``bonnet_rows_px``
at the bottom (the bonnet). The rest is downscaled by ``factor`` (2) by averaging each
``factor x factor`` block (area averaging, rounded to the nearest integer, half up). The default rig
gives 1280 x (960 - 224 - 224) / 2 = 640 x 256; the sizes follow the rig.

A pixel ``(u, v)`` of A's full image maps to ``((u, v - crop_top_px) / factor)``.

Boxes (the labels and the truth alike) are transformed the same way and clipped to the output
image. The rule for boxes that become too small or leave the image: a box is dropped when,
after clipping, its width or height is below ``min_size_px`` (output pixels, default 1: below
one pixel there is nothing left to detect; the paper sets no other minimum size, since small
objects are the point), or when less than ``min_visible_fraction`` (default 0.5) of its area
is still inside the cropped image (most of the object was in the sky or bonnet rows, which
the network never sees).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rvd import boxes as bx
from rvd.calibration import Rig
from rvd.labelling.radar_channels import ImageTransform


@dataclass(frozen=True)
class CropSettings:
    """``factor``: the downscale (integer); ``min_size_px`` and ``min_visible_fraction``: the box rule."""

    factor: int = 2
    min_size_px: float = 1.0
    min_visible_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not isinstance(self.factor, int) or not 1 <= self.factor <= 8:
            raise ValueError(f"factor: must be an integer in [1, 8], got {self.factor!r}")
        if self.min_size_px < 0:
            raise ValueError(f"min_size_px: must be >= 0, got {self.min_size_px}")
        if not 0.0 <= self.min_visible_fraction <= 1.0:
            raise ValueError(f"min_visible_fraction: must be in [0, 1], got {self.min_visible_fraction}")


@dataclass(frozen=True)
class Crop:
    """The crop of one rig: rows ``top_px:bottom_px`` of A's image, then a downscale by ``factor``."""

    top_px: int
    bottom_px: int
    width_px: int
    factor: int

    def __post_init__(self) -> None:
        rows = self.bottom_px - self.top_px
        if rows <= 0 or rows % self.factor or self.width_px % self.factor:
            raise ValueError(f"factor: {self.width_px} x {rows} crop is not divisible by {self.factor}")

    @staticmethod
    def for_rig(rig: Rig, factor: int = 2) -> Crop:
        h = rig.camera_a.image_size.height_px
        return Crop(rig.crop_top_px, h - rig.bonnet_rows_px, rig.camera_a.image_size.width_px, factor)

    @property
    def out_width_px(self) -> int:
        return self.width_px // self.factor

    @property
    def out_height_px(self) -> int:
        return (self.bottom_px - self.top_px) // self.factor

    @property
    def transform(self) -> ImageTransform:
        """A's full pixels -> output pixels (for the radar channels)."""
        return ImageTransform(float(self.top_px), 1.0 / self.factor, self.out_width_px, self.out_height_px)


def crop_image(image: NDArray[np.uint8], crop: Crop) -> NDArray[np.uint8]:
    """A's image (H, W, C) uint8 -> the output image (H', W', C) uint8 by crop and area averaging."""
    img = np.asarray(image)
    if img.shape[1] != crop.width_px or img.shape[0] < crop.bottom_px:
        raise ValueError(f"image: expected width {crop.width_px} and at least {crop.bottom_px} rows, "
                         f"got {img.shape}")
    c = img[crop.top_px:crop.bottom_px]
    f = crop.factor
    if f == 1:
        return np.ascontiguousarray(c)
    # At factor 2 OpenCV's area interpolation is exactly the numpy block mean below (rounded half
    # up), about 40 times faster; at other factors its fixed-point rounding can differ by 1.
    if f == 2 and c.dtype == np.uint8 and c.ndim == 3 and c.shape[2] <= 4:
        # OpenCV loads only when an image is encoded, decoded or drawn (a heavy import).
        import cv2

        return cv2.resize(np.ascontiguousarray(c), (c.shape[1] // f, c.shape[0] // f), interpolation=cv2.INTER_AREA)
    h, w = c.shape[0] // f, c.shape[1] // f
    # uint16 sums are exact for f <= 8 (64 * 255 < 65536); +f*f//2 rounds half up.
    s = c.reshape(h, f, w, f, -1).sum(axis=(1, 3), dtype=np.uint16)
    return ((s + (f * f) // 2) // (f * f)).astype(np.uint8)


def transform_boxes(boxes_xyxy_px: ArrayLike, crop: Crop, settings: CropSettings,
                    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Boxes (n, 4) of A's full image -> (kept boxes (k, 4) in output pixels, keep mask (n,)).

    Applies the rule of the module docstring (size and visible fraction after clipping).
    """
    b = bx.scale_and_shift(boxes_xyxy_px, 1.0 / crop.factor, 0.0, -float(crop.top_px))
    clipped = bx.clip(b, crop.out_width_px, crop.out_height_px)
    w = clipped[:, 2] - clipped[:, 0]
    h = clipped[:, 3] - clipped[:, 1]
    full = bx.area(b)
    with np.errstate(divide="ignore", invalid="ignore"):
        visible = np.where(full > 0, bx.area(clipped) / full, 0.0)
    keep = (w >= settings.min_size_px) & (h >= settings.min_size_px) & (visible >= settings.min_visible_fraction)
    keep &= (w > 0) & (h > 0)
    return clipped[keep], keep
