"""Training throughput (images/s) against a bare ResNet-18 forward + backward at the same input and batch.

    python benchmarks/bench_train.py [--sizes 640x256 320x128] [--fusion none concat add] [--batch 16]
                                     [--rounds 4] [--threads N] [--device auto|cpu|cuda]
                                     [--precision fp32 bf16 fp16] [--loader WORKERS] [--ddp N]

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

``--precision``: the training step (and the baseline) in each of these precisions (bf16 / fp16:
autocast, on CUDA; fp16 with a gradient scaler), as ``precision`` in the training config sets it.
``--loader W``: also the real DataLoader of ``rvd train`` (W workers, pinned memory on CUDA, prefetch
4) making batches as fast as it can, images/s beside the step's: the loader keeps up when it is faster.
``--ddp N``: data-parallel throughput on this machine: N gloo (CPU) or NCCL (CUDA) processes, each
with ``--threads`` threads and batch/N of the global batch, against one process with N x threads
threads (on the CPU; one GPU on CUDA) and the whole batch, timed one process, N processes, one
process again (the machine's drift shows as the two single-process figures' difference).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import statistics
import time

import torch
from torch import nn

from rvd.host_memory import retain_freed_memory
from rvd.model import ModelConfig
from rvd.training.config import AugmentConfig
from rvd.training.data import IterationBatches, TrainSamples, make_loader
from rvd.training.distributed import World
from rvd.training.step_timing import TrainingStep, synchronise, synthetic_source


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


PRECISIONS = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}


def _autocast(device: torch.device, dtype: torch.dtype | None) -> contextlib.AbstractContextManager:
    return torch.autocast(device.type, dtype=dtype) if dtype is not None else contextlib.nullcontext()


class BaselineStep:
    """One bare ResNet-18 forward + backward on a fixed batch; ``__call__`` returns its wall time in s."""

    def __init__(self, w: int, h: int, batch: int, device: torch.device, amp_dtype: torch.dtype | None = None) -> None:
        self.device = device
        self.amp_dtype = amp_dtype
        self.model = bare_resnet18().to(device).train()
        self.x = torch.randn(batch, 3, h, w, device=device)
        self.y = torch.randint(0, 1000, (batch,), device=device)
        self.loss_fn = nn.CrossEntropyLoss()

    def __call__(self) -> float:
        synchronise(self.device)
        t = time.perf_counter()
        self.model.zero_grad(set_to_none=True)
        with _autocast(self.device, self.amp_dtype):
            out = self.model(self.x)
        self.loss_fn(out.float(), self.y).backward()
        synchronise(self.device)
        return time.perf_counter() - t


def _model(w: int, h: int, fusion: str) -> ModelConfig:
    """The default model of ``fusion`` at ``w`` x ``h``."""
    return ModelConfig(fusion=fusion, input_width_px=w, input_height_px=h)


def measure(w: int, h: int, fusions: list[str], batch: int, rounds: int, device: torch.device,
            amp_dtype: torch.dtype | None = None) -> tuple[float, dict[str, tuple[float, float, float]]]:
    """Median baseline step time, and per fusion (median step time, median ratio, median batch time), in s.

    The steps are interleaved: each round times the baseline and then every variant once, and a
    variant's ratio is taken within its round. A shared or throttled machine then slows the
    baseline and the variants alike, so the ratio stays put while the absolute times drift. One
    warm-up round is not counted.
    """
    baseline = BaselineStep(w, h, batch, device, amp_dtype)
    steps = {f: TrainingStep(_model(w, h, f), batch, device, amp_dtype) for f in fusions}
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


def measure_loader(w: int, h: int, batch: int, workers: int, batches: int, device: torch.device) -> float:
    """Images/s of ``rvd train``'s DataLoader alone (keyed augmented samples, collation, pinned memory on
    CUDA, the batch moved to the device), after its first batch (the workers' start)."""
    samples = TrainSamples(synthetic_source(w, h, 4 * batch), AugmentConfig(), (w, h), seed=0, batch_size=batch)
    loader = make_loader(samples, IterationBatches(0, batches + 1, batch), num_workers=workers,
                         pin_memory=device.type == "cuda", seed=0)
    it = iter(loader)
    next(it).to(device)
    t = time.perf_counter()
    n = 0
    for b in it:
        b.to(device)
        n += b.rgb.shape[0]
    synchronise(device)
    return n / (time.perf_counter() - t)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _ddp_worker(rank: int, spec: dict, results: object) -> None:
    """One rank of ``--ddp``: its share of the global batch, ``rounds`` timed steps after a warm-up."""
    import torch.distributed as dist

    nproc, port, w, h, fusion, batch, rounds, threads, device_type, amp = (
        spec[k] for k in ("nproc", "port", "w", "h", "fusion", "batch", "rounds", "threads", "device", "amp"))
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    retain_freed_memory()
    torch.set_num_threads(threads)
    device = torch.device("cuda", rank) if device_type == "cuda" else torch.device("cpu")
    if device.type == "cuda":
        torch.cuda.set_device(device)
        torch.backends.cudnn.benchmark = True
    dist.init_process_group("nccl" if device.type == "cuda" else "gloo", rank=rank, world_size=nproc)
    step = TrainingStep(_model(w, h, fusion), batch // nproc, device, PRECISIONS[amp], World(rank, nproc, rank))
    times = []
    for r in range(rounds + 1):
        dist.barrier()
        t, _ = step()
        if r:
            times.append(t)
    if rank == 0:
        results.put(statistics.median(times))  # type: ignore[attr-defined]
    dist.destroy_process_group()


def measure_ddp(w: int, h: int, fusion: str, batch: int, rounds: int, nproc: int, threads: int,
                device: torch.device, amp: str) -> float:
    """Median global step time (s) of ``nproc`` data-parallel processes (module docstring)."""
    import torch.multiprocessing as mp

    ctx = mp.get_context("spawn")
    results = ctx.SimpleQueue()
    spec = {"nproc": nproc, "port": _free_port(), "w": w, "h": h, "fusion": fusion, "batch": batch, "rounds": rounds,
            "threads": threads, "device": device.type, "amp": amp}
    mp.start_processes(_ddp_worker, args=(spec, results), nprocs=nproc, start_method="spawn")
    return float(results.get())


def _report_ddp(args: argparse.Namespace, device: torch.device) -> None:
    threads = args.threads or 1
    for size in args.sizes:
        w, h = (int(v) for v in size.lower().split("x"))
        fusion = args.fusion[0]
        amp = args.precision[0]
        one_threads = threads * args.ddp if device.type == "cpu" else threads
        torch.set_num_threads(one_threads)
        single = []
        for _ in range(2):
            step = TrainingStep(_model(w, h, fusion), args.batch, device, PRECISIONS[amp])
            ts = [step()[0] for _ in range(args.rounds + 1)][1:]
            single.append(statistics.median(ts))
            if not single[1:]:
                t_ddp = measure_ddp(w, h, fusion, args.batch, args.rounds, args.ddp, threads, device, amp)
        one = statistics.mean(single)
        print(f"{w}x{h} {fusion} batch {args.batch} {amp}: one process x {one_threads} threads "
              f"{args.batch / single[0]:.2f} then {args.batch / single[1]:.2f} img/s; {args.ddp} processes x {threads} "
              f"threads {args.batch / t_ddp:.2f} img/s: {100 * (one / t_ddp - 1):+.1f} % against their mean")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", default=["640x256", "320x128"], help="WxH input sizes")
    ap.add_argument("--fusion", nargs="+", default=["none", "concat", "add"], choices=["none", "concat", "add"])
    ap.add_argument("--batch", type=int, default=16, help="frames per step (16: paper.toml and cpu.toml)")
    ap.add_argument("--rounds", type=int, default=4, help="timed rounds (median of) after one warm-up round")
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: default)")
    ap.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    ap.add_argument("--precision", nargs="+", default=["fp32"], choices=list(PRECISIONS),
                    help="precisions to time (bf16, fp16: autocast, CUDA only)")
    ap.add_argument("--loader", type=int, metavar="WORKERS", help="also time the DataLoader with this many workers")
    ap.add_argument("--ddp", type=int, metavar="N", help="time N data-parallel processes against one (first fusion)")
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
    elif set(args.precision) - {"fp32"}:
        ap.error("--precision bf16/fp16: CUDA only (the CPU trains in fp32)")
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    print(f"device {device} ({name}), threads {torch.get_num_threads()}, batch {args.batch}, "
          f"freed host memory {'retained' if retained else 'returned to the system'}")
    if args.ddp:
        _report_ddp(args, device)
        return
    for size in args.sizes:
        w, h = (int(v) for v in size.lower().split("x"))
        for amp in args.precision:
            base, per_fusion = measure(w, h, args.fusion, args.batch, args.rounds, device, PRECISIONS[amp])
            print(f"{w}x{h} {amp}  bare ResNet-18 fwd+bwd: {args.batch / base:7.1f} img/s ({base * 1e3:.0f} ms/step)")
            for fusion, (t, ratio, data) in per_fusion.items():
                print(f"{w}x{h} {amp}  train step {fusion:<6}: {args.batch / t:7.1f} img/s ({t * 1e3:.0f} ms/step)  "
                      f"ratio {ratio:.2f}  (batch making in a worker: {data * 1e3:.0f} ms)")
        if args.loader is not None:
            rate = measure_loader(w, h, args.batch, args.loader, 4 * args.rounds, device)
            print(f"{w}x{h}  DataLoader, {args.loader} workers: {rate:7.1f} img/s")


if __name__ == "__main__":
    main()
