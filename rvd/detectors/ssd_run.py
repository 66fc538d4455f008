"""rvd's own trained runs as detectors of the interface (``--model RUN``): the SSD on the dataset's crop.

:class:`RunDetector` loads a complete training run (``rvd train``) read-only, resizes each frame to the
model's input as evaluation always has (:func:`rvd.training.augment.resize_frame`), normalises it with the
run's statistics and returns the model's boxes in the dataset's pixels with the dataset's category ids (so it needs no
``classes`` mapping),
through :func:`rvd.evaluation.predict.detect_frames`, the same function ``rvd evaluate RUN DATASET`` runs
its batches through. Nothing is written into the run folder.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from rvd.detectors.interface import CropBatch, Detections
from rvd.errors import UserError

_RUN_NAME = re.compile(r"[^a-z0-9_-]+")


def run_system_name(run_dir: str | Path) -> str:
    """A run folder as a system name: ``model:<folder name>`` (lower case, other characters as '-')."""
    return "model:" + _RUN_NAME.sub("-", Path(run_dir).name.lower())


class RunDetector:
    """A trained run (``run_dir``) as a ``"crop"`` detector; ``batch_size`` frames per forward pass."""

    input = "crop"

    def __init__(self, run_dir: str | Path, *, batch_size: int = 16) -> None:
        import torch

        from rvd.training import load_trained_model, resolve_device

        run = Path(run_dir)
        if not (run / "manifest.json").is_file():
            raise UserError(f"--model {run}: not a complete training run (no manifest.json)")
        self.run_dir = run
        self.name = run_system_name(run).replace(":", "-")
        self.batch_size = batch_size
        self.device = resolve_device("auto")
        self.model, self.info = load_trained_model(run, device=self.device)
        self._torch = torch

    def detect(self, batch: CropBatch) -> list[Detections]:
        from rvd.evaluation.predict import detect_frames

        out = detect_frames(self.model, self.info.normalisation, self.info.category_ids, np.asarray(batch.rgb),
                            np.asarray(batch.radar), device=self.device)
        return [Detections(b, s, c) for b, s, c in out]

    def describe(self) -> dict[str, Any]:
        return {"run": self.run_dir.name, "fusion": self.info.config.model.fusion,
                "iterations": self.info.config.iterations,
                "dataset_manifest_sha256": self.info.dataset.get("manifest_sha256")}

    @property
    def trained_on(self) -> list[dict[str, Any]] | None:
        """The training dataset's drives (scenario, seed), from the run's record, or from the dataset it names."""
        drives = self.info.dataset.get("drives")
        if drives is not None:
            return [{"scenario": d.get("scenario"), "seed": d.get("seed")} for d in drives]
        path = self.info.dataset.get("path")
        if path and not Path(path).is_absolute():  # relative to the run (older runs recorded it absolute)
            path = str(self.run_dir / path)
        if path and (Path(path) / "manifest.json").is_file():
            from rvd.dataset import open_dataset

            try:
                ds = open_dataset(path)
            except UserError:
                return None
            return [{"scenario": d.get("scenario"), "seed": d.get("seed")} for d in ds.manifest.get("drives", [])]
        return None
