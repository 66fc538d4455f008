"""Run a trained model over a split and collect its detections in the dataset's pixels."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from rvd.evaluation.coco import CocoDetections
from rvd.model.ssd import SSD
from rvd.progress import progress as progress_bar
from rvd.training.augment import resize_frame
from rvd.training.data import EvalSamples, FrameSource, Normalisation, make_loader


def _detect_resized(model: SSD, normalisation: Normalisation, lut: torch.Tensor, rgb: torch.Tensor,
                    radar: torch.Tensor, scale: torch.Tensor, device: torch.device
                    ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The model on frames already at its input size: per frame (boxes (n, 4) float64 in the frames' own
    pixels, scores (n,) float64, dataset category ids (n,) int64). The one forward path of evaluation."""
    rgb_n, radar_n = normalisation.apply(rgb.to(device), radar.to(device) if model.uses_radar else None)
    out = []
    for det in model.detect(rgb_n, radar_n):
        out.append(((det.boxes_xyxy_px.cpu() * scale).numpy().astype(np.float64),
                    det.scores.cpu().numpy().astype(np.float64), lut[det.labels.cpu()].numpy()))
    return out


def detect_frames(model: SSD, normalisation: Normalisation, category_ids: Sequence[int], rgb: np.ndarray,
                  radar: np.ndarray, *, device: torch.device | None = None
                  ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Detections of ``model`` on frames ``rgb`` (N, H, W, 3) and ``radar`` (N, H, W, 2) uint8 of any size.

    Each frame is resized to the model's input as evaluation does (:func:`rvd.training.augment.resize_frame`);
    returns per frame (boxes (n, 4) in the frames' pixels, scores (n,), dataset category ids (n,));
    ``category_ids[k]`` is the dataset category of model class k + 1."""
    device = device or next(model.parameters()).device
    model.eval()
    size = model.image_size_px
    h, w = rgb.shape[1:3]
    resized = [resize_frame(np.asarray(rgb[i]), np.asarray(radar[i]), np.zeros((0, 4), np.float32), size)
               for i in range(rgb.shape[0])]
    if not resized:
        return []
    rgb_t = torch.from_numpy(np.stack([r[0] for r in resized]))
    radar_t = torch.from_numpy(np.stack([r[1] for r in resized]))
    scale = torch.tensor([w / size[0], h / size[1]] * 2)
    lut = torch.tensor([0, *category_ids], dtype=torch.int64)
    with torch.no_grad():
        return _detect_resized(model, normalisation, lut, rgb_t, radar_t, scale, device)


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
            for k, (b, s, c) in enumerate(_detect_resized(model, normalisation, lut, batch.rgb, batch.radar, scale,
                                                          device)):
                img.append(np.full(s.shape[0], source.image_ids[int(batch.index[k])], dtype=np.int64))
                cat.append(c)
                boxes.append(b)
                scores.append(s)
    if not img:
        return CocoDetections(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros(0))
    return CocoDetections(np.concatenate(img), np.concatenate(cat), np.concatenate(boxes), np.concatenate(scores))
