"""Data-parallel training across processes and machines with torch.distributed (issue 18).

The processes follow torchrun's environment contract (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``,
``MASTER_ADDR``, ``MASTER_PORT``), so these start the same processes::

    torchrun --nproc-per-node N -m rvd train DATASET --out RUN ...          # one machine
    rvd train --nproc N DATASET --out RUN ...                                # the same, launched by rvd
    torchrun --nnodes M --nproc-per-node N --rdzv-backend c10d \\
             --rdzv-endpoint HOST:29400 --rdzv-id RUNID -m rvd train ...    # on each of M machines

``rvd train --nproc N`` runs torch's elastic launcher (what torchrun runs) in its own process and
prints a failing rank's one-line error instead of the launcher's report.

A process group uses NCCL when training on CUDA (one GPU per process, ``cuda:LOCAL_RANK``) and gloo
on the CPU. The loop (:mod:`rvd.training.loop`) is the same for one process and for many: with
several, the model is wrapped in ``DistributedDataParallel`` (gradients averaged across ranks), its
batch normalisation is synchronised (the statistics of the global batch, as one process computes
them: ``torch.nn.SyncBatchNorm`` on CUDA, :class:`GlooSyncBatchNorm` on the CPU, where torch has
none), the loss is normalised by the positives of the global batch, and each rank draws its slots of
every global batch (:class:`rvd.training.data.IterationBatches`). So N processes with a global batch
B train the weights one process with batch B trains, up to float summation order (tested).
"""

from __future__ import annotations

import gc
import os
import sys
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor, nn

from rvd.errors import UserError


class AllRanksError(UserError):
    """An error every rank raises with the same message (ranks that disagree, a refusal of rank 0's
    broadcast to the others): rank 0 prints it, the other ranks exit with its code silently."""

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


@dataclass(frozen=True)
class World:
    """This process's place among the training processes: ``rank`` of ``size``, ``local_rank`` on its machine."""

    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        """Rank 0: the one process that writes the run folder, the log and the progress bar."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.size > 1


SINGLE = World()

_ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK")


def current_world() -> World:
    """The world of the initialised process group, or :data:`SINGLE` where there is none."""
    if dist.is_available() and dist.is_initialized():
        return World(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))
    return SINGLE


def env_world() -> World:
    """The world torchrun's environment describes (:data:`SINGLE` without ``WORLD_SIZE``); UserError if malformed."""
    if "WORLD_SIZE" not in os.environ:
        return SINGLE
    values = {}
    for key in _ENV:
        raw = os.environ.get(key, "0")
        try:
            values[key] = int(raw)
        except ValueError:
            raise UserError(f"environment: {key}: expected an integer, got {raw!r}") from None
    if values["WORLD_SIZE"] < 1 or not 0 <= values["RANK"] < values["WORLD_SIZE"]:
        raise UserError(f"environment: RANK {values['RANK']} is not a rank of WORLD_SIZE {values['WORLD_SIZE']}")
    return World(values["RANK"], values["WORLD_SIZE"], values["LOCAL_RANK"])


def init_from_env(device_type: str) -> World:
    """Join the process group torchrun's environment describes; NCCL for ``device_type`` "cuda", else gloo.

    One process (no ``WORLD_SIZE``, or 1) joins nothing and gets :data:`SINGLE`. A rank launched by a
    parent (torchrun, ``rvd train --nproc``) exits when that parent dies (:func:`lifeline.exit_with_parent`).
    On CUDA each process takes the GPU ``LOCAL_RANK``.
    """
    from rvd.training.lifeline import exit_with_parent

    world = env_world()
    if not world.distributed:
        return SINGLE
    if dist.is_initialized():
        return current_world()
    exit_with_parent()
    backend = "gloo"
    if device_type == "cuda":
        n = torch.cuda.device_count()
        if world.local_rank >= n:
            raise UserError(f"environment: LOCAL_RANK {world.local_rank}: this machine has {n} CUDA device(s); "
                            "start at most one process per GPU (--nproc-per-node)")
        torch.cuda.set_device(world.local_rank)
        backend = "nccl"
    dist.init_process_group(backend)
    return current_world()


def finish(world: World) -> None:
    """Leave the process group (after a barrier, so no rank leaves while another still writes).

    The garbage is collected first: a DDP wrapper or a finished work object in a reference cycle still
    holds the group's C++ side, and gloo's threads destroyed only at interpreter finalization abort the
    process ("terminate called without an active exception", exit -6, after every output was written;
    seen once in a CI run, PyTorch issues 179291 and 190489)."""
    if world.distributed and dist.is_initialized():
        dist.barrier()
        gc.collect()
        dist.destroy_process_group()
        gc.collect()


def gather(world: World, obj: Any) -> list[Any]:
    """Every rank's ``obj`` (picklable), in rank order, on every rank."""
    if not world.distributed:
        return [obj]
    out: list[Any] = [None] * world.size
    dist.all_gather_object(out, obj)
    return out


def broadcast(world: World, obj: Any) -> Any:
    """Rank 0's ``obj`` on every rank."""
    if not world.distributed:
        return obj
    box = [obj if world.main else None]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def all_sum(world: World, t: Tensor) -> Tensor:
    """``t`` summed over the ranks (a new tensor; ``t`` itself where there is one process)."""
    if not world.distributed:
        return t
    out = t.clone()
    dist.all_reduce(out)
    return out


# --------------------------------------------------------------------------------------------------
# Batch normalisation over the global batch on the CPU (torch's SyncBatchNorm is CUDA-only)
# --------------------------------------------------------------------------------------------------

def _global_stats(x: Tensor) -> tuple[Tensor, Tensor, int]:
    """Mean and biased variance (C,) float32 of (B, C, H, W) ``x`` over the global batch, and its count.

    Each rank's own mean and variance (two-pass, as torch's batch norm computes them) are gathered with
    their counts and combined exactly (Chan et al.) in float64: one collective per layer.
    """
    c = x.shape[1]
    n_local = x.numel() // c
    var, mean = torch.var_mean(x.detach(), dim=(0, 2, 3), correction=0)
    mine = torch.cat([mean.double(), var.double(), torch.tensor([float(n_local)], dtype=torch.float64)])
    parts = [torch.empty_like(mine) for _ in range(dist.get_world_size())]
    dist.all_gather(parts, mine)
    table = torch.stack(parts)  # (W, 2C + 1)
    means, variances, counts = table[:, :c], table[:, c:2 * c], table[:, 2 * c:]
    total = counts.sum()
    g_mean = (counts * means).sum(0) / total
    g_var = (counts * (variances + (means - g_mean) ** 2)).sum(0) / total
    return g_mean.float(), g_var.float(), int(total.item())


class _SyncBatchNormFn(torch.autograd.Function):
    """y = (x - mean) * invstd * weight + bias with global statistics; the backward reduces its two
    per-channel sums over the ranks (the terms that flow through the mean and the variance)."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, weight: Tensor, bias: Tensor, mean: Tensor, var: Tensor, eps: float,
                count: int) -> Tensor:
        invstd = torch.rsqrt(var + eps)
        ctx.save_for_backward(x, weight, mean, invstd)
        ctx.count = count
        ctx.eps = eps
        # the native kernel, with the global statistics as its "running" ones (no statistics of its own)
        return nn.functional.batch_norm(x, mean, var, weight, bias, False, 0.0, eps)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:
        x, weight, mean, invstd = ctx.saved_tensors
        grad = grad.contiguous(memory_format=torch.channels_last) if x.is_contiguous(
            memory_format=torch.channels_last) else grad.contiguous()
        # this rank's sum(g * xhat) and sum(g): the native backward's weight and bias gradients
        _, g_weight, g_bias = torch.ops.aten.native_batch_norm_backward(
            grad, x, weight, None, None, mean, invstd, True, ctx.eps, [False, True, True])
        sums = torch.cat([g_bias, g_weight])
        dist.all_reduce(sums)
        c = x.shape[1]
        mean_dy, mean_dy_xhat = sums[:c] / ctx.count, sums[c:] / ctx.count
        # dx = k (g - mean(g) - xhat mean(g xhat)), k = weight * invstd, xhat = (x - mean) invstd
        k = weight * invstd
        b = -k * invstd * mean_dy_xhat
        a = -k * mean_dy - b * mean
        shape = (1, c, 1, 1)
        dx = grad * k.view(shape)
        dx.addcmul_(x, b.view(shape)).add_(a.view(shape))
        return dx, g_weight, g_bias, None, None, None, None


class GlooSyncBatchNorm(nn.BatchNorm2d):
    """BatchNorm2d whose training statistics are those of the global batch across the process group.

    The CPU's counterpart of ``torch.nn.SyncBatchNorm`` (which needs a GPU): the same parameters,
    buffers and state dict as ``BatchNorm2d``, and with one process, or in eval mode, exactly
    ``BatchNorm2d``. Running statistics are updated from the global statistics, so every rank keeps the
    same ones (no buffer broadcast needed).
    """

    def forward(self, x: Tensor) -> Tensor:
        if not (self.training and dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1):
            return super().forward(x)
        if not self.affine:
            raise ValueError("GlooSyncBatchNorm: only affine batch norm is supported")
        mean, var, count = _global_stats(x)
        if self.track_running_stats and self.running_mean is not None and self.running_var is not None:
            with torch.no_grad():
                self.num_batches_tracked += 1  # type: ignore[operator]
                m = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked)
                self.running_mean.mul_(1 - m).add_(mean, alpha=m)
                self.running_var.mul_(1 - m).add_(var * (count / max(count - 1, 1)), alpha=m)
        return _SyncBatchNormFn.apply(x, self.weight, self.bias, mean, var, self.eps, count)


def sync_batchnorm(model: nn.Module, device_type: str) -> nn.Module:
    """``model`` with every BatchNorm2d synchronised across the process group: torch's SyncBatchNorm on
    CUDA, :class:`GlooSyncBatchNorm` on the CPU (the same modules, their class changed in place: the
    parameters, buffers and state-dict keys are those of the model as built)."""
    if device_type == "cuda":
        return nn.SyncBatchNorm.convert_sync_batchnorm(model)
    for m in model.modules():
        if type(m) is nn.BatchNorm2d:
            m.__class__ = GlooSyncBatchNorm
    return model


# --------------------------------------------------------------------------------------------------
# The launcher of `rvd train --nproc N`
# --------------------------------------------------------------------------------------------------

def launch(nproc: int, argv: Sequence[str], *, threads_per_process: int | None = None) -> int:
    """Run ``python -m rvd ARGV`` in ``nproc`` processes on this machine with torch's elastic launcher
    (what ``torchrun --standalone --nproc-per-node N`` runs); returns the exit code (the first failing
    rank's, else 0).

    Each process gets ``OMP_NUM_THREADS`` = ``threads_per_process`` (default: this machine's cores
    divided among the processes), unless the environment sets it. A rank's own error is the one line it
    prints itself; the launcher's failure report is not printed.
    """
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.launcher.api import LaunchConfig, elastic_launch

    if threads_per_process is None:
        threads_per_process = max(1, (os.cpu_count() or 1) // nproc)
    os.environ.setdefault("OMP_NUM_THREADS", str(threads_per_process))
    config = LaunchConfig(min_nodes=1, max_nodes=1, nproc_per_node=nproc, run_id=str(uuid.uuid4()),
                          rdzv_backend="c10d", rdzv_endpoint="127.0.0.1:0", max_restarts=0, monitor_interval=0.5,
                          start_method="spawn")
    try:
        elastic_launch(config, sys.executable)("-m", "rvd", *argv)
    except ChildFailedError as exc:
        codes = [f.exitcode for _, f in sorted(exc.failures.items())]
        return next((c for c in codes if c and c > 0), 1)
    return 0


__all__ = ["SINGLE", "AllRanksError", "GlooSyncBatchNorm", "World", "all_sum", "broadcast", "current_world",
           "env_world", "finish", "gather", "init_from_env", "launch", "sync_batchnorm"]
