"""Training configuration (paper V-A): frozen dataclasses loaded from TOML by :mod:`rvd.typed_config`.

Two shipped settings of ONE code path: ``rvd/configs/paper.toml`` (640x256 input, batch 16,
50k iterations: the paper) and ``rvd/configs/cpu.toml`` (320x128, few iterations: CI and
laptops). They differ only in numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from rvd.errors import ConfigError
from rvd.model.config import ModelConfig
from rvd.typed_config import FieldError, bounded, check_fields, load

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


@dataclass(frozen=True)
class OptimConfig:
    """Adam (Kingma and Ba 2014) with L2 weight decay (paper V-A)."""

    lr: float = bounded(1e-4, gt=0.0)
    beta1: float = bounded(0.9, ge=0.0, lt=1.0)
    beta2: float = bounded(0.999, ge=0.0, lt=1.0)
    eps: float = bounded(1e-8, gt=0.0)
    weight_decay: float = bounded(1e-3, ge=0.0)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation (paper V-A): flip, crop then resize back, hue and saturation of the RGB.

    ``flip_p``: left-right flip of RGB and radar together. ``crop_p``: crop to a window of
    ``crop_min_fraction``..``crop_max_fraction`` of each dimension (drawn independently),
    resized back to full size. ``hue_max_deg``: hue shifted by U(-h, h) degrees;
    ``saturation_max_fraction``: saturation scaled by U(1 - s, 1 + s). RGB only: radar values
    are measurements, not colours.
    """

    flip_p: float = bounded(0.5, ge=0.0, le=1.0)
    crop_p: float = bounded(0.5, ge=0.0, le=1.0)
    crop_min_fraction: float = bounded(0.6, gt=0.0, le=1.0)
    crop_max_fraction: float = bounded(1.0, gt=0.0, le=1.0)
    hue_max_deg: float = bounded(18.0, ge=0.0, le=180.0)
    saturation_max_fraction: float = bounded(0.3, ge=0.0, le=1.0)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.crop_max_fraction < self.crop_min_fraction:
            raise FieldError("crop_max_fraction", f"must be >= crop_min_fraction ({self.crop_min_fraction}), "
                             f"got {self.crop_max_fraction}")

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
    ``precision``: "auto" is mixed precision on CUDA (bf16 autocast where the GPU has it, else fp16
    with a gradient scaler) and fp32 on the CPU; "fp32", "bf16", "fp16" ask for one (bf16 and fp16 on
    CUDA only). ``batch_size`` is the global batch: with N data-parallel processes each takes
    ``batch_size / N`` of it (:mod:`rvd.training.distributed`).
    """

    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    iterations: int = bounded(50_000, ge=1)
    batch_size: int = bounded(16, ge=1)
    num_workers: int = bounded(4, ge=0, le=64)
    seed: int = bounded(0, ge=0)
    checkpoint_every: int = bounded(1000, ge=1)
    log_every: int = bounded(50, ge=1)
    device: Literal["auto", "cpu", "cuda"] = "auto"
    torch_threads: int = bounded(0, ge=0)
    retain_host_memory: bool = True
    precision: Literal["auto", "fp32", "bf16", "fp16"] = "auto"

    def __post_init__(self) -> None:
        check_fields(self)


def shipped_config_path(name: str) -> Path:
    """The shipped config ``name`` ("paper", "cpu") under rvd/configs/."""
    return CONFIG_DIR / f"{name}.toml"


def load_train_config(path_or_name: str | Path | None = None, *, fusion: str | None = None,
                      iterations: int | None = None, batch_size: int | None = None) -> TrainConfig:
    """Load a training config: a TOML path, a shipped name ("paper", "cpu"), or None for "paper".

    ``fusion`` and ``iterations`` override the file (the command line's --fusion, --iterations), and so does
    ``batch_size`` (the global batch; CI's end-to-end study halves the cpu config's).
    """
    if path_or_name is None:
        path_or_name = "paper"
    p = Path(path_or_name)
    if not p.suffix and not p.is_file():
        p = shipped_config_path(str(path_or_name))
        if not p.is_file():
            shipped = ", ".join(sorted(f.stem for f in CONFIG_DIR.glob("*.toml")))
            raise ConfigError(str(path_or_name), "-", f"no such file, nor a shipped config (shipped: {shipped})")
    config = load(TrainConfig, p)
    if fusion is not None:
        config = replace(config, model=replace(config.model, fusion=fusion))
    if iterations is not None:
        config = replace(config, iterations=iterations)
    if batch_size is not None:
        config = replace(config, batch_size=batch_size)
    return config
