"""Training throughput (images/s) against a bare ResNet-18 forward + backward at the same input and batch.

    python benchmarks/bench_train.py [--sizes 640x256 320x128] [--fusion none concat add] [--batch 4]
                                     [--steps 3] [--threads N] [--device auto|cpu|cuda]

A training step here is what ``rvd train``'s process does per iteration: normalisation, the
SSD forward (backbone, radar branch, heads), matching and the loss, backward and the Adam
step. Making the batch (keyed augmented samples, collation) happens in loader workers,
overlapped with the step; its time is printed beside, so one can check a worker keeps up.
The baseline is a plain ResNet-18 classifier (torchvision's layout, written out here because
torchvision is not available) doing forward and backward with a cross-entropy loss on the same batch. Issue 7 aims at a
ratio (step time / baseline time) of at most 1.3. The paper's batch is 16; the default here
is 4 so that a CPU run takes a minute.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from torch import nn

from rvd.model import ModelConfig, build_loss, build_model
from rvd.training.config import AugmentConfig, TrainConfig
from rvd.training.data import FrameSource, Normalisation, TrainSamples, collate
from rvd.training.loop import make_optimizer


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


def time_baseline(w: int, h: int, batch: int, steps: int, device: torch.device) -> float:
    model = bare_resnet18().to(device).train()
    x = torch.randn(batch, 3, h, w, device=device)
    y = torch.randint(0, 1000, (batch,), device=device)
    loss_fn = nn.CrossEntropyLoss()
    best = float("inf")
    for k in range(steps + 1):
        _sync(device)
        t = time.perf_counter()
        model.zero_grad(set_to_none=True)
        loss_fn(model(x), y).backward()
        _sync(device)
        if k:  # the first step warms up
            best = min(best, time.perf_counter() - t)
    return best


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


def time_training(w: int, h: int, fusion: str, batch: int, steps: int, device: torch.device,
                  ) -> tuple[float, float]:
    """Best step time (device side: normalise, forward, loss, backward, Adam) and best batch-making time."""
    cfg = ModelConfig(fusion=fusion, input_width_px=w, input_height_px=h)
    torch.manual_seed(0)
    model = build_model(cfg).to(device).train()
    loss_fn = build_loss(cfg, model).to(device)
    opt = make_optimizer(model, TrainConfig(model=cfg))
    source = synthetic_source(w, h, 2 * batch)
    norm = Normalisation((120.0,) * 3, (60.0,) * 3, (10.0, 127.0), (30.0, 5.0))
    samples = TrainSamples(source, AugmentConfig(), (w, h), seed=0, batch_size=batch)
    best_step, best_data = float("inf"), float("inf")
    for k in range(steps + 1):
        t = time.perf_counter()
        host = collate([samples[(k, s)] for s in range(batch)])  # what a loader worker does
        t_data = time.perf_counter() - t
        _sync(device)
        t = time.perf_counter()
        b = host.to(device)
        rgb, radar = norm.apply(b.rgb, b.radar if model.uses_radar else None)
        cls, box = model(rgb, radar)
        loss = loss_fn(cls, box, b.boxes, b.labels, b.mask)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        _sync(device)
        if k:
            best_step = min(best_step, time.perf_counter() - t)
            best_data = min(best_data, t_data)
    return best_step, best_data


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", default=["640x256", "320x128"], help="WxH input sizes")
    ap.add_argument("--fusion", nargs="+", default=["none", "concat", "add"], choices=["none", "concat", "add"])
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--steps", type=int, default=3, help="timed steps (best of) after one warm-up")
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: default)")
    ap.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device("cuda" if args.device == "auto" and torch.cuda.is_available() else
                          ("cpu" if args.device == "auto" else args.device))
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    print(f"device {device}, threads {torch.get_num_threads()}, batch {args.batch}")
    for size in args.sizes:
        w, h = (int(v) for v in size.lower().split("x"))
        base = time_baseline(w, h, args.batch, args.steps, device)
        print(f"{w}x{h}  bare ResNet-18 fwd+bwd: {args.batch / base:7.1f} img/s ({base * 1e3:.0f} ms/step)")
        for fusion in args.fusion:
            t, data = time_training(w, h, fusion, args.batch, args.steps, device)
            print(f"{w}x{h}  train step {fusion:<6}: {args.batch / t:7.1f} img/s ({t * 1e3:.0f} ms/step)  "
                  f"ratio {t / base:.2f}  (batch making in a worker: {data * 1e3:.0f} ms)")


if __name__ == "__main__":
    main()
