"""Run a trained model over a split and collect its detections in the dataset's pixels."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from rvd.evaluation.coco import CocoDetections
from rvd.model.ssd import SSD
from rvd.progress import progress as progress_bar
from rvd.training.data import EvalSamples, FrameSource, Normalisation, make_loader


def predict_source(model: SSD, source: FrameSource, normalisation: Normalisation, category_ids: Sequence[int], *,
                   batch_size: int = 16, num_workers: int = 0, device: torch.device | None = None,
                   progress: bool = False) -> CocoDetections:
    """Detections of ``model`` on every frame of ``source``, boxes scaled back to the frames' size.

    ``category_ids[k]`` is the dataset category of model class k + 1.
    """
    device = device or next(model.parameters()).device
    model.eval()
    size = model.image_size_px
    fw, fh = source.size_px
    scale = torch.tensor([fw / size[0], fh / size[1]] * 2)
    lut = torch.tensor([0, *category_ids], dtype=torch.int64)
    batches = [list(range(s, min(s + batch_size, len(source)))) for s in range(0, len(source), batch_size)]
    loader = make_loader(EvalSamples(source, size), batches, num_workers=num_workers,
                         pin_memory=device.type == "cuda", seed=0)
    batch_iter = progress_bar(loader, total=len(batches), desc="evaluate", unit="batch", enabled=progress)
    img, cat, boxes, scores = [], [], [], []
    with torch.no_grad():
        for batch in batch_iter:
            b = batch.to(device)
            rgb, radar = normalisation.apply(b.rgb, b.radar if model.uses_radar else None)
            for k, det in enumerate(model.detect(rgb, radar)):
                n = det.scores.shape[0]
                img.append(np.full(n, source.image_ids[int(batch.index[k])], dtype=np.int64))
                cat.append(lut[det.labels.cpu()].numpy())
                boxes.append((det.boxes_xyxy_px.cpu() * scale).numpy().astype(np.float64))
                scores.append(det.scores.cpu().numpy().astype(np.float64))
    if not img:
        return CocoDetections(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros(0))
    return CocoDetections(np.concatenate(img), np.concatenate(cat), np.concatenate(boxes), np.concatenate(scores))
