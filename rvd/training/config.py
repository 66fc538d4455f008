"""Training configuration (paper V-A): frozen dataclasses loaded from TOML by :mod:`rvd.typed_config`.

Two shipped settings of ONE code path: ``rvd/configs/paper.toml`` (640x256 input, batch 16,
50k iterations: the paper) and ``rvd/configs/cpu.toml`` (320x128, few iterations: CI and
laptops). They differ only in numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from rvd.model.config import ModelConfig
from rvd.typed_config import check_range, load

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


@dataclass(frozen=True)
class OptimConfig:
    """Adam (Kingma and Ba 2014) with L2 weight decay (paper V-A)."""

    lr: float = 1e-4
    beta1: float = 0.9
    beta2: float = 0.999
    eps: float = 1e-8
    weight_decay: float = 1e-3

    def __post_init__(self) -> None:
        check_range("lr", self.lr, 0.0, None, lo_open=True)
        check_range("beta1", self.beta1, 0.0, 1.0, hi_open=True)
        check_range("beta2", self.beta2, 0.0, 1.0, hi_open=True)
        check_range("eps", self.eps, 0.0, None, lo_open=True)
        check_range("weight_decay", self.weight_decay, 0.0)


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation (paper V-A): flip, crop then resize back, hue and saturation of the RGB.

    ``flip_p``: left-right flip of RGB and radar together. ``crop_p``: crop to a window of
    ``crop_min_fraction``..``crop_max_fraction`` of each dimension (drawn independently),
    resized back to full size. ``hue_max_deg``: hue shifted by U(-h, h) degrees;
    ``saturation_max_fraction``: saturation scaled by U(1 - s, 1 + s). RGB only: radar values
    are measurements, not colours.
    """

    flip_p: float = 0.5
    crop_p: float = 0.5
    crop_min_fraction: float = 0.6
    crop_max_fraction: float = 1.0
    hue_max_deg: float = 18.0
    saturation_max_fraction: float = 0.3

    def __post_init__(self) -> None:
        check_range("flip_p", self.flip_p, 0.0, 1.0)
        check_range("crop_p", self.crop_p, 0.0, 1.0)
        check_range("crop_min_fraction", self.crop_min_fraction, 0.0, 1.0, lo_open=True)
        check_range("crop_max_fraction", self.crop_max_fraction, self.crop_min_fraction, 1.0)
        check_range("hue_max_deg", self.hue_max_deg, 0.0, 180.0)
        check_range("saturation_max_fraction", self.saturation_max_fraction, 0.0, 1.0)

    @staticmethod
    def off() -> AugmentConfig:
        return AugmentConfig(flip_p=0.0, crop_p=0.0, hue_max_deg=0.0, saturation_max_fraction=0.0)


@dataclass(frozen=True)
class TrainConfig:
    """A training run (paper V-A). ``iterations`` optimiser steps of ``batch_size`` frames.

    ``num_workers`` data-loading processes (0 loads in the training process);
    ``checkpoint_every`` iterations between checkpoints (and one at the end); ``log_every``
    iterations between log lines; ``device`` "auto" takes CUDA when present;
    ``torch_threads`` intra-op threads of the training process (0: torch's default);
    ``retain_host_memory`` keeps freed host memory in the training process for reuse instead
    of faulting it in again every step (:mod:`rvd.host_memory`; glibc only, process-wide).
    """

    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    iterations: int = 50_000
    batch_size: int = 16
    num_workers: int = 4
    seed: int = 0
    checkpoint_every: int = 1000
    log_every: int = 50
    device: Literal["auto", "cpu", "cuda"] = "auto"
    torch_threads: int = 0
    retain_host_memory: bool = True

    def __post_init__(self) -> None:
        check_range("iterations", self.iterations, 1)
        check_range("batch_size", self.batch_size, 1)
        check_range("num_workers", self.num_workers, 0, 64)
        check_range("seed", self.seed, 0)
        check_range("checkpoint_every", self.checkpoint_every, 1)
        check_range("log_every", self.log_every, 1)
        check_range("torch_threads", self.torch_threads, 0)


def shipped_config_path(name: str) -> Path:
    """The shipped config ``name`` ("paper", "cpu") under rvd/configs/."""
    return CONFIG_DIR / f"{name}.toml"


def load_train_config(path_or_name: str | Path | None = None, *, fusion: str | None = None,
                      iterations: int | None = None) -> TrainConfig:
    """Load a training config: a TOML path, a shipped name ("paper", "cpu"), or None for "paper".

    ``fusion`` and ``iterations`` override the file (the command line's --fusion, --iterations).
    """
    if path_or_name is None:
        path_or_name = "paper"
    p = Path(path_or_name)
    if not p.suffix and not p.exists():
        p = shipped_config_path(str(path_or_name))
    config = load(TrainConfig, p)
    if fusion is not None:
        config = replace(config, model=replace(config.model, fusion=fusion))
    if iterations is not None:
        config = replace(config, iterations=iterations)
    return config
