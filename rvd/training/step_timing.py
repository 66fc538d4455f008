"""The time of one training step of ``rvd train`` on this machine, on synthetic frames.

Used by ``benchmarks/bench_train.py`` (throughput against a bare ResNet-18) and by ``rvd run`` to say
how long its training will take before it starts (:func:`seconds_per_iteration`). A step here is
what ``rvd train``'s process does per iteration (:func:`rvd.training.loop.training_step`: normalise,
the SSD forward, matching and the loss, backward, Adam) on a batch made as a loader worker makes it
(keyed augmented samples of random frames with random boxes, collated).
"""

from __future__ import annotations

import statistics
import time

import numpy as np
import torch
from torch import nn

from rvd.host_memory import retain_freed_memory
from rvd.model import ModelConfig, build_loss, build_model
from rvd.training.config import AugmentConfig, TrainConfig
from rvd.training.data import FrameSource, Normalisation, TrainSamples, collate
from rvd.training.distributed import SINGLE, World, sync_batchnorm
from rvd.training.loop import make_optimizer, resolve_device, resolve_precision, training_step


def synchronise(device: torch.device) -> None:
    """Wait for ``device``'s queued work (CUDA); nothing on the CPU."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def synthetic_source(w: int, h: int, n: int, seed: int = 0) -> FrameSource:
    """``n`` random ``w`` x ``h`` frames (uint8 RGB, empty radar), each with 2-9 random vehicle boxes (pixels)."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8)
    radar = np.zeros((n, h, w, 2), dtype=np.uint8)
    boxes, labels = [], []
    for _ in range(n):
        k = int(rng.integers(2, 10))
        xy = rng.uniform(0, [w - 80, h - 40], (k, 2))
        boxes.append(np.hstack([xy, xy + rng.uniform(4, 80, (k, 2))]).astype(np.float32))
        labels.append(np.ones(k, dtype=np.int64))
    return FrameSource(rgb, radar, boxes, labels, np.arange(1, n + 1))


class TrainingStep:
    """One step of ``rvd train``'s process; ``__call__`` returns (step time, batch-making time) in s.

    ``model``: the model as configured (fusion, input size, priors, ...); ``batch``: frames per step
    (this process's share of the global batch). The batch is made before the step is timed.
    """

    def __init__(self, model: ModelConfig, batch: int, device: torch.device,
                 amp_dtype: torch.dtype | None = None, world: World = SINGLE) -> None:
        torch.manual_seed(0)
        self.device = device
        self.amp_dtype = amp_dtype
        self.world = world
        self.scaler = torch.amp.GradScaler("cuda") if amp_dtype == torch.float16 else None
        net = build_model(model)
        if world.distributed:
            net = sync_batchnorm(net, device.type)
        self.model = net.to(device).train()
        self.loss_fn = build_loss(model, self.model).to(device)
        self.opt = make_optimizer(self.model, TrainConfig(model=model))
        self.step_model: nn.Module = self.model
        if world.distributed:
            self.step_model = nn.parallel.DistributedDataParallel(
                self.model, device_ids=[device.index] if device.type == "cuda" else None)
        self.norm = Normalisation((120.0,) * 3, (60.0,) * 3, (10.0, 127.0), (30.0, 5.0))
        w, h = model.input_width_px, model.input_height_px
        self.samples = TrainSamples(synthetic_source(w, h, 2 * batch), AugmentConfig(), (w, h), seed=0,
                                    batch_size=batch)
        self.batch = batch
        self.k = 0

    def __call__(self) -> tuple[float, float]:
        t = time.perf_counter()
        host = collate([self.samples[(self.k, s)] for s in range(self.batch)])  # what a loader worker does
        t_data = time.perf_counter() - t
        self.k += 1
        synchronise(self.device)
        t = time.perf_counter()
        training_step(self.step_model, self.loss_fn, self.opt, self.norm, host.to(self.device), world=self.world,
                      amp_dtype=self.amp_dtype, scaler=self.scaler)  # rvd train's step
        synchronise(self.device)
        return time.perf_counter() - t, t_data


def seconds_per_iteration(config: TrainConfig, *, steps: int = 2) -> float:
    """The median time (s) of ``steps`` training steps of ``config`` in this process, after one warm-up step.

    On ``config``'s device and precision, at its whole batch, with host memory retained as ``rvd train``
    retains it. A single process: a data-parallel run divides the batch (docs/detector.md).
    """
    if config.retain_host_memory:
        retain_freed_memory()
    device = resolve_device(config.device)
    with torch.random.fork_rng(devices=[]):  # the caller's random state is left as it was
        step = TrainingStep(config.model, config.batch_size, device, resolve_precision(config.precision, device))
        step()
        return statistics.median(step()[0] for _ in range(max(1, steps)))
