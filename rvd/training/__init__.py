"""Training (paper V-A): config, augmentation, data loading, the loop, checkpoints.

``train(dataset_path, run_dir, config)`` is what ``rvd train`` calls; ``train_source`` trains
on any :class:`FrameSource`; ``load_trained_model(run_dir)`` gives a run's model back.
"""

from __future__ import annotations

from rvd.training.config import AugmentConfig, OptimConfig, TrainConfig, load_train_config, shipped_config_path
from rvd.training.data import FrameSource, Normalisation, compute_normalisation
from rvd.training.loop import RunInfo, load_trained_model, read_run, resolve_device, train, train_source

__all__ = [
    "AugmentConfig", "FrameSource", "Normalisation", "OptimConfig", "RunInfo", "TrainConfig",
    "compute_normalisation", "load_train_config", "load_trained_model", "read_run", "resolve_device",
    "shipped_config_path", "train", "train_source",
]
