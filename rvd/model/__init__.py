"""The detector (paper IV): SSD on ResNet-18 basic blocks with an optional radar branch.

``build_model(ModelConfig) -> SSD`` is the one builder; the parts (``FusionBackbone``,
``default_boxes``, ``SSDHead``, ``SSD``, ``SSDLoss``, ``nms``) can be used on their own.
"""

from __future__ import annotations

from rvd.model.backbone import BasicBlock, FusionBackbone, RadarBranch
from rvd.model.box_coding import box_iou, cxcywh_to_xyxy, decode, encode, xyxy_to_cxcywh
from rvd.model.builder import build_loss, build_model
from rvd.model.config import LossConfig, ModelConfig, PostprocessConfig, PriorConfig
from rvd.model.head import SSDHead
from rvd.model.loss import SSDLoss, match
from rvd.model.nms import batched_nms, nms
from rvd.model.priors import default_boxes
from rvd.model.ssd import SSD, Detections

__all__ = [
    "SSD", "BasicBlock", "Detections", "FusionBackbone", "LossConfig", "ModelConfig", "PostprocessConfig",
    "PriorConfig", "RadarBranch", "SSDHead", "SSDLoss", "batched_nms", "box_iou", "build_loss", "build_model",
    "cxcywh_to_xyxy", "decode", "default_boxes", "encode", "match", "nms", "xyxy_to_cxcywh",
]
