"""The model's configuration: frozen dataclasses, the ``[model]`` table of a training config.

Loaded by :mod:`rvd.typed_config`; only :func:`rvd.model.builder.build_model` reads it, and it
hands each part its own arguments (docs/architecture.md, Conventions: no module receives the whole config).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from rvd.typed_config import FieldError, bounded, check_fields

Fusion = Literal["none", "concat", "add"]


@dataclass(frozen=True)
class PriorConfig:
    """Default boxes (paper IV; SSD, Liu et al. 2016, sec. 2.2) with sub-division duplication (paper IV-A).

    ``scales`` are box sizes as fractions of the input height, one per feature map plus one
    more: map k has square boxes of side ``scales[k]`` and ``sqrt(scales[k] * scales[k+1])``
    and boxes of area ``scales[k]**2`` at each aspect ratio (width / height) in
    ``aspect_ratios``. ``subdivisions[k]`` = s duplicates every box of map k at the centres
    of an s x s grid inside each cell (Mueller et al. 2018), so the finest maps place boxes
    at a finer stride than their cells.
    """

    scales: tuple[float, ...] = bounded((0.035, 0.08, 0.18, 0.36, 0.6, 0.9), gt=0.0, le=2.0)
    aspect_ratios: tuple[float, ...] = bounded((1.0, 2.0, 0.5), gt=0.0)
    subdivisions: tuple[int, ...] = bounded((2, 1, 1, 1, 1), ge=1, le=8)

    def __post_init__(self) -> None:
        check_fields(self)
        if len(self.scales) < 2:
            raise FieldError("scales", "need at least two values (one per feature map plus one)")
        if list(self.scales) != sorted(self.scales):
            raise FieldError("scales", "must be increasing")
        if not self.aspect_ratios:
            raise FieldError("aspect_ratios", "need at least one")
        if len(self.subdivisions) != len(self.scales) - 1:
            raise FieldError("subdivisions", f"need one per feature map ({len(self.scales) - 1}), "
                             f"got {len(self.subdivisions)}")

    @property
    def boxes_per_position(self) -> int:
        return len(self.aspect_ratios) + 1


@dataclass(frozen=True)
class LossConfig:
    """SSD's MultiBox loss (Liu et al. 2016, sec. 2.2): matching, hard negative mining, box coding."""

    match_iou: float = bounded(0.5, gt=0.0, le=1.0)
    neg_pos_ratio: float = bounded(3.0, gt=0.0)
    variances: tuple[float, float] = bounded((0.1, 0.2), gt=0.0)
    box_weight: float = bounded(1.0, ge=0.0)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class PostprocessConfig:
    """Decoding and non-maximum suppression (paper IV: NMS at IoU 0.45, at most 200 detections)."""

    score_threshold: float = bounded(0.01, ge=0.0, lt=1.0)
    nms_iou: float = bounded(0.45, gt=0.0, le=1.0)
    max_detections: int = bounded(200, ge=1)
    candidates: int = bounded(1000, ge=1)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class ModelConfig:
    """The detector (paper IV): an SSD on ResNet-18 basic blocks with an optional radar branch.

    ``fusion``: "none" (RGB only), "concat" (radar branch with stem and max-pool, concatenated
    after the second image block), "add" (the same branch without the max-pool, added after
    the first image block). ``input_width_px`` x ``input_height_px`` is the network input;
    dataset frames are resized to it. ``classes`` are the dataset class names the model
    detects (paper III-E: vehicles only). ``radar_channels`` is the radar branch's width
    (must be 64 for "add", the width of the first image block). ``extra_channels`` are the
    widths of the extra stride-2 blocks after ResNet's fourth stage.
    """

    fusion: Fusion = "none"
    input_width_px: int = bounded(640, ge=32)
    input_height_px: int = bounded(256, ge=32)
    classes: tuple[str, ...] = ("vehicle",)
    radar_channels: int = bounded(64, ge=1)
    extra_channels: tuple[int, ...] = bounded((256, 256), ge=1)
    priors: PriorConfig = field(default_factory=PriorConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    postprocess: PostprocessConfig = field(default_factory=PostprocessConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("input_width_px", "input_height_px"):
            v = getattr(self, name)
            if v % 32:
                raise FieldError(name, f"must be a positive multiple of 32, got {v}")
        if not self.classes or len(set(self.classes)) != len(self.classes):
            raise FieldError("classes", f"need distinct class names, got {list(self.classes)}")
        if self.fusion == "add" and self.radar_channels != 64:
            raise FieldError("radar_channels", "must be 64 for fusion 'add' (it is added to the first block's 64)")
        n_maps = 3 + len(self.extra_channels)
        if len(self.priors.scales) != n_maps + 1:
            raise FieldError("priors.scales", f"need {n_maps + 1} values for {n_maps} feature maps, "
                             f"got {len(self.priors.scales)}")

    @property
    def num_feature_maps(self) -> int:
        return 3 + len(self.extra_channels)

    def feature_sizes(self) -> list[tuple[int, int]]:
        """(height, width) of each feature map: strides 8, 16, 32, then 64, 128, ... (ceil at each /2)."""
        h, w = self.input_height_px, self.input_width_px
        sizes = []
        for k in range(3 + self.num_feature_maps - 1):
            h, w = math.ceil(h / 2), math.ceil(w / 2)
            if k >= 2:
                sizes.append((h, w))
        return sizes
