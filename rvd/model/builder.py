"""The one place a model configuration becomes a model (torchvision's ``ssd300_vgg16``; docs/architecture.md)."""

from __future__ import annotations

import torch

from rvd.model.backbone import FusionBackbone
from rvd.model.config import ModelConfig
from rvd.model.head import SSDHead
from rvd.model.loss import SSDLoss
from rvd.model.priors import boxes_per_cell, default_boxes
from rvd.model.ssd import SSD


def build_model(config: ModelConfig) -> SSD:
    """The SSD of ``config``: backbone for its fusion, default boxes for its input size, head.

    Its convolution weights are in channels-last layout, as are the activations (:meth:`SSD.forward`
    makes its inputs so): oneDNN and cuDNN run NHWC convolutions fastest, and with both in one
    layout no weight is reordered per call (measured 4-5 % of a CPU training step at 320x128).
    """
    backbone = FusionBackbone(config.fusion, radar_channels=config.radar_channels,
                              extra_channels=config.extra_channels)
    pc = config.priors
    priors = default_boxes(config.feature_sizes(), (config.input_width_px, config.input_height_px),
                           pc.scales, pc.aspect_ratios, pc.subdivisions)
    head = SSDHead(backbone.out_channels, boxes_per_cell(pc.boxes_per_position, pc.subdivisions),
                   num_classes=len(config.classes))
    pp = config.postprocess
    model = SSD(backbone, priors, head, image_size_px=(config.input_width_px, config.input_height_px),
                variances=config.loss.variances, score_threshold=pp.score_threshold, nms_iou=pp.nms_iou,
                max_detections=pp.max_detections, candidates=pp.candidates)
    return model.to(memory_format=torch.channels_last)


def build_loss(config: ModelConfig, model: SSD):
    """The SSD loss for ``model``'s default boxes and ``config.loss``."""

    lc = config.loss
    return SSDLoss(model.priors, match_iou=lc.match_iou, neg_pos_ratio=lc.neg_pos_ratio,
                   variances=lc.variances, box_weight=lc.box_weight)
