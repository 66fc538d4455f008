"""Training throughput (images/s) against a bare ResNet-18 forward + backward at the same input and batch.

    python benchmarks/bench_train.py [--sizes 640x256 320x128] [--fusion none concat add] [--batch 16]
                                     [--rounds 4] [--threads N] [--device auto|cpu|cuda]

A training step here is what ``rvd train``'s process does per iteration: normalisation, the
SSD forward (backbone, radar branch, heads), matching and the loss, backward and the Adam
step. Making the batch (keyed augmented samples, collation) happens in loader workers,
overlapped with the step; its time is printed beside, so one can check a worker keeps up.
The baseline is a plain ResNet-18 classifier (torchvision's layout, written out here because
torchvision is not available) doing forward and backward with a cross-entropy loss on the same batch. Issue 7 aims at a
ratio (step time / baseline time) of at most 1.3. The baseline and the variants are timed
in interleaved rounds and each ratio is taken within its round (medians printed), because a
shared machine's speed drifts by tens of per cent from one minute to the next. The batch is
16 by default, the paper's and both shipped configs'; a CPU run takes about 2 minutes. Freed host memory is
retained as ``rvd train`` does it, for the baseline too (``--system-malloc`` to compare).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from torch import nn

from rvd.host_memory import retain_freed_memory
from rvd.model import ModelConfig, build_loss, build_model
from rvd.training.config import AugmentConfig, TrainConfig
from rvd.training.data import FrameSource, Normalisation, TrainSamples, collate
from rvd.training.loop import make_optimizer, training_step


class _Block(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        self.c1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.b1 = nn.BatchNorm2d(c_out)
        self.c2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.b2 = nn.BatchNorm2d(c_out)
        self.down = (nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))
                     if stride != 1 or c_in != c_out else nn.Identity())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.b1(self.c1(x)))
        return torch.relu(self.b2(self.c2(y)) + self.down(x))


def bare_resnet18() -> nn.Module:
    """ResNet-18 as torchvision builds it (post-activation basic blocks, 1000-way classifier)."""
    layers: list[nn.Module] = [nn.Conv2d(3, 64, 7, 2, 3, bias=False), nn.BatchNorm2d(64), nn.ReLU(inplace=True),
                               nn.MaxPool2d(3, 2, 1)]
    c = 64
    for c_out, stride in ((64, 1), (128, 2), (256, 2), (512, 2)):
        layers += [_Block(c, c_out, stride), _Block(c_out, c_out, 1)]
        c = c_out
    layers += [nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(512, 1000)]
    return nn.Sequential(*layers)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


class BaselineStep:
    """One bare ResNet-18 forward + backward on a fixed batch; ``__call__`` returns its wall time in s."""

    def __init__(self, w: int, h: int, batch: int, device: torch.device) -> None:
        self.device = device
        self.model = bare_resnet18().to(device).train()
        self.x = torch.randn(batch, 3, h, w, device=device)
        self.y = torch.randint(0, 1000, (batch,), device=device)
        self.loss_fn = nn.CrossEntropyLoss()

    def __call__(self) -> float:
        _sync(self.device)
        t = time.perf_counter()
        self.model.zero_grad(set_to_none=True)
        self.loss_fn(self.model(self.x), self.y).backward()
        _sync(self.device)
        return time.perf_counter() - t


def synthetic_source(w: int, h: int, n: int, seed: int = 0) -> FrameSource:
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

    The step (device side) is: normalise, forward, loss, backward, Adam. The batch is made
    beforehand as a loader worker makes it (keyed augmented samples, collation).
    """

    def __init__(self, w: int, h: int, fusion: str, batch: int, device: torch.device) -> None:
        cfg = ModelConfig(fusion=fusion, input_width_px=w, input_height_px=h)
        torch.manual_seed(0)
        self.device = device
        self.model = build_model(cfg).to(device).train()
        self.loss_fn = build_loss(cfg, self.model).to(device)
        self.opt = make_optimizer(self.model, TrainConfig(model=cfg))
        self.norm = Normalisation((120.0,) * 3, (60.0,) * 3, (10.0, 127.0), (30.0, 5.0))
        self.samples = TrainSamples(synthetic_source(w, h, 2 * batch), AugmentConfig(), (w, h), seed=0,
                                    batch_size=batch)
        self.batch = batch
        self.k = 0

    def __call__(self) -> tuple[float, float]:
        t = time.perf_counter()
        host = collate([self.samples[(self.k, s)] for s in range(self.batch)])  # what a loader worker does
        t_data = time.perf_counter() - t
        self.k += 1
        _sync(self.device)
        t = time.perf_counter()
        training_step(self.model, self.loss_fn, self.opt, self.norm, host.to(self.device))  # rvd train's step
        _sync(self.device)
        return time.perf_counter() - t, t_data


def measure(w: int, h: int, fusions: list[str], batch: int, rounds: int, device: torch.device,
            ) -> tuple[float, dict[str, tuple[float, float, float]]]:
    """Median baseline step time, and per fusion (median step time, median ratio, median batch time), in s.

    The steps are interleaved: each round times the baseline and then every variant once, and a
    variant's ratio is taken within its round. A shared or throttled machine then slows the
    baseline and the variants alike, so the ratio stays put while the absolute times drift. One
    warm-up round is not counted.
    """
    baseline = BaselineStep(w, h, batch, device)
    steps = {f: TrainingStep(w, h, f, batch, device) for f in fusions}
    base_t: list[float] = []
    times: dict[str, list[tuple[float, float, float]]] = {f: [] for f in fusions}
    for r in range(rounds + 1):
        t_base = baseline()
        for f, step in steps.items():
            t, t_data = step()
            if r:
                times[f].append((t, t / t_base, t_data))
        if r:
            base_t.append(t_base)
    med = statistics.median
    return med(base_t), {f: (med(v[0] for v in ts), med(v[1] for v in ts), med(v[2] for v in ts))
                         for f, ts in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", default=["640x256", "320x128"], help="WxH input sizes")
    ap.add_argument("--fusion", nargs="+", default=["none", "concat", "add"], choices=["none", "concat", "add"])
    ap.add_argument("--batch", type=int, default=16, help="frames per step (16: paper.toml and cpu.toml)")
    ap.add_argument("--rounds", type=int, default=4, help="timed rounds (median of) after one warm-up round")
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: default)")
    ap.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    ap.add_argument("--system-malloc", action="store_true",
                    help="leave glibc's allocator as it is (rvd train retains freed memory; see rvd/host_memory.py)")
    args = ap.parse_args()
    # as rvd train does (TrainConfig.retain_host_memory); process-wide, so the baseline gets it too
    retained = not args.system_malloc and retain_freed_memory()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device("cuda" if args.device == "auto" and torch.cuda.is_available() else
                          ("cpu" if args.device == "auto" else args.device))
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    print(f"device {device}, threads {torch.get_num_threads()}, batch {args.batch}, "
          f"freed host memory {'retained' if retained else 'returned to the system'}")
    for size in args.sizes:
        w, h = (int(v) for v in size.lower().split("x"))
        base, per_fusion = measure(w, h, args.fusion, args.batch, args.rounds, device)
        print(f"{w}x{h}  bare ResNet-18 fwd+bwd: {args.batch / base:7.1f} img/s ({base * 1e3:.0f} ms/step)")
        for fusion, (t, ratio, data) in per_fusion.items():
            print(f"{w}x{h}  train step {fusion:<6}: {args.batch / t:7.1f} img/s ({t * 1e3:.0f} ms/step)  "
                  f"ratio {ratio:.2f}  (batch making in a worker: {data * 1e3:.0f} ms)")

if __name__ == "__main__":
    main()
