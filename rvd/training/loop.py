"""The training loop (paper V-A) and the run folder it writes.

A run folder::

    RUN/
      run.json             format "rvd-run", version (RUN_VERSION), the config as trained, dataset, classes and their
                           dataset category ids, normalisation statistics, software version
      checkpoints/last.pt  model, optimiser, RNG states, iteration (every checkpoint_every and at the end)
      model.pt             final weights (state_dict), written when training completes
      log.jsonl            iteration, loss, cls, box, positives, images/s (of the global batch)
      manifest.json        written LAST: format, version and every other file's size and sha256
    RUN.lock               beside it: held by the rvd train writing the run (rvd.locks; a second writer is refused)

A run is a manifest-last folder (:mod:`rvd.manifest`, the drive's and the dataset's mechanism):
while it trains it is ``RUN.partial/``; when training completes, model.pt and the manifest are
written and the folder is renamed to ``RUN``. Reading a run (:func:`read_run`,
:func:`load_trained_model`) checks it against its manifest; a run of another version, or of the
layout before manifests, is refused in one line naming its version.

Running ``train`` into ``RUN`` carries on in ``RUN.partial/`` from its last checkpoint; the config
must match (iterations may grow: a complete run is then reopened and extended; with the same
iterations a complete run is left as it is), and so must the dataset (run.json records the
sha256 of its manifest.json, which lists every file's sha256: the dataset's identity). Because
batches are keyed by (seed, iteration, slot) (:mod:`rvd.training.data`) and the checkpoint holds
the optimiser and RNG states, a run killed and resumed reaches the same weights as one never
interrupted (on the CPU, bit for bit; CUDA kernels are not all deterministic), and writes the same
bytes: checkpoints and model.pt are serialised in memory (:mod:`rvd.training.checkpoint`), and the
log is cut back to the checkpoint's iteration before training resumes.

Data-parallel training (:mod:`rvd.training.distributed`) is this loop in N processes: rank 0 starts
or resumes the run folder and broadcasts the normalisation and the checkpoint to the others, every
rank steps its share of each global batch, rank 0 alone writes checkpoints, the log and model.pt.
A checkpoint does not depend on the number of processes, so a run resumes with another number.
"""

from __future__ import annotations

import contextlib
import hashlib
import inspect
import json
import os
import shutil
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch

from rvd import __version__
from rvd.atomic import read_json, write_bytes_atomic
from rvd.dataset import open_dataset
from rvd.errors import DataError, UserError
from rvd.host_memory import retain_freed_memory
from rvd.locks import folder_lock, running_command
from rvd.manifest import (
    MANIFEST,
    FolderKind,
    FolderWriter,
    is_complete,
    json_bytes,
    open_folder,
    partial_path,
    reopen,
    sha256_file,
)
from rvd.model import build_loss, build_model
from rvd.model.ssd import SSD
from rvd.progress import progress as progress_bar
from rvd.training.checkpoint import load_checkpoint, save_checkpoint, state_bytes
from rvd.training.config import TrainConfig
from rvd.training.data import (
    Batch,
    FrameSource,
    IterationBatches,
    Normalisation,
    TrainSamples,
    compute_normalisation,
    make_loader,
)
from rvd.training.distributed import (
    SINGLE,
    AllRanksError,
    World,
    all_sum,
    broadcast,
    current_world,
    gather,
    sync_batchnorm,
)
from rvd.typed_config import from_dict, to_dict

RUN_FORMAT = "rvd-run"
RUN_VERSION = 3
#: What changed in each version, for the message that refuses a run of another version.
RUN_VERSION_HISTORY: dict[int, str] = {
    1: "the first layout",
    2: "the first block after a stem reuses the stem's BN-ReLU (no bn1), weights channels-last",
    3: "a finished run has manifest.json, written last, with every file's size and sha256; an unfinished one is "
       "RUN.partial/",
}
#: The run as a manifest-last folder (rvd.manifest): the weights are hashed when loaded, the rest on open.
RUN_KIND = FolderKind(RUN_FORMAT, RUN_VERSION, "run", RUN_VERSION_HISTORY,
                      fix_old="train again into a new folder (rvd run: --force)", lazy_suffixes=(".pt",),
                      markers=("run.json",))


@dataclass(frozen=True)
class RunInfo:
    """What run.json holds, parsed."""

    path: Path
    config: TrainConfig
    normalisation: Normalisation
    category_ids: tuple[int, ...]
    dataset: dict[str, Any]


def resolve_device(name: str, world: World = SINGLE) -> torch.device:
    """The device of ``name`` ("auto": CUDA when present); in a data-parallel run on CUDA, this rank's GPU."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("device: cuda asked for but no CUDA device is available")
    if name == "cuda" and world.distributed:
        return torch.device("cuda", world.local_rank)
    return torch.device(name)


def resolve_precision(name: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype of ``precision`` on ``device`` (None: fp32, no autocast).

    "auto": bf16 on a CUDA device that has it, fp16 on an older one, fp32 on the CPU. "bf16" and "fp16"
    are for CUDA: on the CPU (slower there than fp32 for these convolutions) they are refused.
    """
    if name == "fp32" or (name == "auto" and device.type != "cuda"):
        return None
    if device.type != "cuda":
        raise UserError(f"precision: {name} is for CUDA; the CPU trains in fp32 (precision 'auto' or 'fp32')")
    if name == "auto":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    if name == "bf16" and not torch.cuda.is_bf16_supported():
        raise UserError(f"precision: bf16: {torch.cuda.get_device_name(device)} has no bf16; use 'fp16' or 'auto'")
    return torch.bfloat16 if name == "bf16" else torch.float16


def _parse_run_json(p: Path, data: Any, run_dir: Path) -> RunInfo:
    """RunInfo of the run.json ``data`` read from ``p`` (DataError naming it if malformed)."""
    if not isinstance(data, dict):
        raise DataError(f"{p}: expected a JSON object")
    if data.get("format") != RUN_FORMAT:
        raise DataError(f"{p}: format: expected {RUN_FORMAT!r}, got {data.get('format')!r}")
    if data.get("version") != RUN_VERSION:
        raise DataError(RUN_KIND.version_message(p, data.get("version")))
    try:
        config = from_dict(TrainConfig, data["config"], file=str(p), prefix="config")
        norm = Normalisation.from_json(data["normalisation"])
        cats = tuple(int(c) for c in data["category_ids"])
    except KeyError as exc:
        raise DataError(f"{p}: {exc.args[0]}: missing") from None
    except (TypeError, ValueError) as exc:
        raise DataError(f"{p}: {exc}") from None
    return RunInfo(run_dir, config, norm, cats, dict(data.get("dataset", {})))


def read_run(run_dir: str | Path) -> RunInfo:
    """Open the complete run at ``run_dir``, checked against its manifest, and parse its run.json
    (DataError naming the file if it is missing, incomplete, of another version or malformed)."""
    folder = open_folder(run_dir, RUN_KIND)
    return _parse_run_json(folder.path / "run.json", folder.read_json("run.json"), folder.path)


def load_trained_model(run_dir: str | Path, *, device: torch.device | None = None) -> tuple[SSD, RunInfo]:
    """The complete run's model (its final weights, hashed against the manifest), in eval mode, and its RunInfo."""
    folder = open_folder(run_dir, RUN_KIND)
    info = _parse_run_json(folder.path / "run.json", folder.read_json("run.json"), folder.path)
    model = build_model(info.config.model)
    final = folder.file("model.pt")
    try:
        model.load_state_dict(torch.load(final, map_location="cpu", weights_only=True))
    except Exception as exc:
        raise DataError(f"{final}: not loadable into this run's model: {str(exc).splitlines()[0]}") from None
    model.to(device or torch.device("cpu")).eval()
    return model, info


#: Keys of a config that may change when a run is resumed (how it runs, not what it trains).
_RUNTIME_KEYS = ("iterations", "num_workers", "checkpoint_every", "log_every", "device", "torch_threads",
                 "retain_host_memory", "precision")
#: Keys the ranks of one data-parallel run may set differently (each machine's own).
_PER_MACHINE_KEYS = ("num_workers", "log_every", "torch_threads", "retain_host_memory")


def _comparable(config: TrainConfig, ignore: Sequence[str] = _RUNTIME_KEYS) -> dict[str, Any]:
    d = to_dict(config)
    for key in ignore:
        d.pop(key, None)
    return d


def _first_difference(a: Any, b: Any, prefix: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                return _first_difference(a.get(k), b.get(k), f"{prefix}.{k}" if prefix else k)
    return prefix or "-"


def _lookup(d: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        d = d.get(part) if isinstance(d, dict) else None
    return d


def make_optimizer(model: torch.nn.Module, config: TrainConfig) -> torch.optim.Optimizer:
    """Adam of paper V-A. Its ``weight_decay`` adds decay * w to the gradient: L2 weight decay as the
    paper has it (not AdamW's decoupled decay). The fused kernel (CPU and CUDA) is 5x faster than the
    per-tensor loop on 15M parameters and computes the same update."""
    oc = config.optim
    params = list(model.parameters())
    kwargs = {"lr": oc.lr, "betas": (oc.beta1, oc.beta2), "eps": oc.eps, "weight_decay": oc.weight_decay}
    try:
        return torch.optim.Adam(params, fused=True, **kwargs)
    except (RuntimeError, TypeError, ValueError):  # a device or build without the fused kernel
        return torch.optim.Adam(params, **kwargs)


def _global_losses(world: World, losses: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """The loss terms of the global batch, and the factor that turns this rank's loss into its share.

    The SSD loss divides by the positives of its batch; the global batch's loss divides the sum over all
    ranks by all their positives. Each rank's loss times ``positives_r * N / positives`` (positives at
    least 1, as the loss counts them) is that share: DDP's gradient average over the N ranks is then the
    gradient one process computes on the whole batch. One all-reduce of four numbers per step.
    """
    n = losses["positives"].float()
    c = n.clamp(min=1)
    v = all_sum(world, torch.stack([losses["loss"].detach() * c, losses["cls"] * c, losses["box"] * c, n]))
    n_all = v[3].clamp(min=1)
    out = {"loss": v[0] / n_all, "cls": v[1] / n_all, "box": v[2] / n_all, "positives": v[3]}
    return out, c * world.size / n_all


def training_step(model: torch.nn.Module, loss_fn: torch.nn.Module, optimizer: torch.optim.Optimizer,
                  norm: Normalisation, batch: Batch, *, world: World = SINGLE, amp_dtype: torch.dtype | None = None,
                  scaler: Any = None) -> dict[str, torch.Tensor]:
    """One optimiser step on a batch already on the model's device: normalise, forward, loss, backward, Adam.

    ``model`` is the SSD, or the SSD in ``DistributedDataParallel`` (then ``world`` is its process group
    and the batch this rank's share of the global batch). ``amp_dtype``: the forward in autocast of that
    dtype (the loss in fp32); ``scaler``: a ``torch.amp.GradScaler`` for fp16. Returns the loss terms
    (``loss``, ``cls``, ``box``, ``positives``) of the global batch as tensors on the device.
    """
    net = getattr(model, "module", model)
    rgb, radar = norm.apply(batch.rgb, batch.radar if net.uses_radar else None)
    autocast = (torch.autocast(batch.rgb.device.type, dtype=amp_dtype) if amp_dtype is not None
                else contextlib.nullcontext())
    with autocast:
        cls, box = model(rgb, radar)
    losses = loss_fn(cls, box, batch.boxes, batch.labels, batch.mask)
    loss = losses["loss"]
    if world.distributed:
        losses, share = _global_losses(world, losses)
        loss = loss * share
    optimizer.zero_grad(set_to_none=True)
    if scaler is not None:
        scaler.scale(loss).backward()
        scaler.step(optimizer)
        scaler.update()
    else:
        loss.backward()
        optimizer.step()
    return losses


def _check_resumable(info: RunInfo, config: TrainConfig, run_json: Path, dataset_info: dict[str, Any] | None) -> None:
    if _comparable(info.config) != _comparable(config):
        key = _first_difference(_comparable(info.config), _comparable(config))
        raise UserError(f"{run_json}: config.{key}: differs from the run being resumed; use a new --out")
    old, new = info.dataset.get("manifest_sha256"), (dataset_info or {}).get("manifest_sha256")
    if old and new and old != new:  # a run of before this key, or trained on bare frames, is not checked
        was, now = (_dataset_place(d.get("path"), run_json.parent) for d in (info.dataset, dataset_info or {}))
        raise UserError(f"{run_json}: dataset.manifest_sha256: the run was trained on {was} "
                        f"(manifest sha256 {old[:16]}), this is {now} ({new[:16]}); "
                        "resume on the same dataset or use a new --out")


def _dataset_place(path: Any, run_dir: Path) -> str:
    """Where a run's recorded dataset is, for a message: its path resolved against the run (run.json records
    it relative to the run; older runs, absolute)."""
    if not path:
        return "?"
    p = Path(str(path))
    return str(p if p.is_absolute() else (run_dir / p).resolve())


def _start_run(run: Path, source: FrameSource, config: TrainConfig, category_ids: Sequence[int],
               dataset_info: dict[str, Any] | None) -> tuple[FolderWriter | None, Normalisation]:
    """The writer of the run's partial folder (None: the run is complete as asked) and its normalisation.

    A complete run is left alone with the same iterations and reopened to be extended otherwise; a
    ``RUN.partial/`` with run.json is resumed; a run of an older layout is refused by its version;
    else a new run is started (its normalisation computed, run.json written).
    """
    partial = partial_path(run)
    if is_complete(run):
        info = read_run(run)  # checked against its manifest; another version is refused here
        _check_resumable(info, config, run / "run.json", dataset_info)
        if info.config.iterations == config.iterations:
            return None, info.normalisation
        writer = reopen(run, RUN_KIND)
        shutil.rmtree(writer.partial / "eval", ignore_errors=True)  # scores of weights about to change
    elif (run / "run.json").is_file():  # no manifest: a run of the layout before manifests (or foreign)
        _parse_run_json(run / "run.json", read_json(run / "run.json"), run)  # refuses another version
        raise DataError(f"{run / 'manifest.json'}: missing: the run is incomplete (train again into a new folder)")
    elif (partial / "run.json").is_file():
        writer = FolderWriter(run, RUN_KIND, resume=True)
    else:
        writer = FolderWriter(run, RUN_KIND)
        norm = compute_normalisation(source.rgb, source.radar)
        writer.put("run.json", json_bytes({
            "format": RUN_FORMAT, "version": RUN_VERSION, "software_version": __version__,
            "config": to_dict(config), "category_ids": [int(c) for c in category_ids],
            "classes": list(config.model.classes), "normalisation": norm.to_json(),
            "dataset": dataset_info or {}, "train_frames": len(source),
        }))
        return writer, norm
    run_json = writer.partial / "run.json"
    data = read_json(run_json)
    info = _parse_run_json(run_json, data, run)
    _check_resumable(info, config, run_json, dataset_info)
    if info.config.iterations != config.iterations:  # a run may be extended
        data["config"]["iterations"] = config.iterations
        writer.put("run.json", json_bytes(data))
    return writer, info.normalisation


def _source_identity(source: FrameSource, dataset_info: dict[str, Any] | None) -> str:
    """What identifies the frames trained on: the dataset's manifest sha256, else a sha256 of the frames'
    ids, boxes and labels (frames handed over without a dataset)."""
    sha = (dataset_info or {}).get("manifest_sha256")
    if sha:
        return f"manifest sha256 {sha[:16]}"
    h = hashlib.sha256(np.asarray(source.image_ids, dtype=np.int64).tobytes())
    for b, lab in zip(source.boxes_xyxy_px, source.labels, strict=True):
        h.update(b.tobytes())
        h.update(lab.tobytes())
    return f"{len(source)} frames, sha256 {h.hexdigest()[:16]}"


def _check_ranks_agree(world: World, config: TrainConfig, source: FrameSource,
                       dataset_info: dict[str, Any] | None) -> None:
    """Every rank trains rank 0's config on rank 0's dataset, with a global batch that divides among them;
    else the same :class:`AllRanksError` on every rank, naming the first rank and field that differ."""
    if config.batch_size % world.size:
        raise AllRanksError(f"batch_size: {config.batch_size} does not divide among {world.size} processes "
                            "(the global batch is split evenly)")
    mine = {"dataset": _source_identity(source, dataset_info), "config": _comparable(config, _PER_MACHINE_KEYS)}
    ranks = gather(world, mine)
    first = ranks[0]
    for r, other in enumerate(ranks[1:], start=1):
        if other["dataset"] != first["dataset"]:
            raise AllRanksError(f"rank {r}: dataset: {other['dataset']} is not rank 0's ({first['dataset']}): "
                                "every process must train on the same dataset")
        if other["config"] != first["config"]:
            key = _first_difference(first["config"], other["config"])
            raise AllRanksError(f"rank {r}: config.{key}: {_lookup(other['config'], key)!r} is not rank 0's "
                                f"({_lookup(first['config'], key)!r}): every process must train the same config")


def _start_on_main(world: World, run: Path, source: FrameSource, config: TrainConfig, category_ids: Sequence[int],
                   dataset_info: dict[str, Any] | None,
                   held: contextlib.ExitStack) -> tuple[FolderWriter | None, Normalisation, bool]:
    """Rank 0 takes the run's lock (into ``held``) and starts or resumes the run folder (:func:`_start_run`);
    every rank gets its normalisation and whether the run is complete already. A refusal on rank 0 (the
    lock held by another process, another config or dataset) is raised there and, as an
    :class:`AllRanksError` with the same message, on the others."""

    def locked_start() -> tuple[FolderWriter | None, Normalisation]:
        # PARENT/RUN.lock, beside the run: RUN.partial is renamed to RUN when training completes
        held.enter_context(folder_lock(run, running_command("train"), sibling=True))
        return _start_run(run, source, config, category_ids, dataset_info)

    if not world.distributed:
        writer, norm = locked_start()
        return writer, norm, writer is None
    writer, shared = None, None
    if world.main:
        try:
            writer, norm = locked_start()
        except UserError as exc:
            broadcast(world, {"error": (str(exc), exc.exit_code)})
            raise
        shared = {"error": None, "complete": writer is None, "normalisation": norm.to_json()}
    shared = broadcast(world, shared)
    if shared["error"] is not None:
        raise AllRanksError(*shared["error"])
    return writer, Normalisation.from_json(shared["normalisation"]), bool(shared["complete"])


def _truncate_log(log: Path, iteration: int) -> None:
    """Drop the log lines after ``iteration`` (a resumed run logs them again), atomically."""
    if not log.is_file():
        return
    keep = [line for line in log.read_text(encoding="utf-8").splitlines(keepends=True)
            if line.strip() and json.loads(line).get("iteration", 0) <= iteration]
    write_bytes_atomic(log, "".join(keep).encode("utf-8"))


def train_source(source: FrameSource, run_dir: str | Path, config: TrainConfig, *, category_ids: Sequence[int],
                 dataset_info: dict[str, Any] | None = None, progress: bool = True,
                 callback: Callable[[int, dict[str, float]], None] | None = None) -> Path:
    """Train on ``source`` into ``run_dir`` (created, resumed or extended: module docstring); returns model.pt.

    ``category_ids[k]`` is the dataset category of model class k + 1. ``callback(iteration,
    losses)`` is called after every step (the iteration just completed, 1-based; the losses of the
    global batch). ``progress`` shows a bar (:func:`rvd.progress.progress`: only when stderr is a
    terminal). Inside an initialised process group (torchrun, ``rvd train --nproc``) every rank calls
    this with the same arguments and trains its share (:mod:`rvd.training.distributed`).
    """
    run = Path(run_dir)
    world = current_world()
    if len(source) == 0:
        raise UserError(f"{run}: the training split is empty")
    if world.distributed:
        _check_ranks_agree(world, config, source, dataset_info)
    device = resolve_device(config.device, world)
    amp_dtype = resolve_precision(config.precision, device)
    with contextlib.ExitStack() as held:  # rank 0: the run's lock, while it trains
        writer, norm, complete = _start_on_main(world, run, source, config, category_ids, dataset_info, held)
        if complete:  # complete, with the iterations asked for
            return run / "model.pt"
        _train_steps(world, run, writer, source, config, norm, device, amp_dtype, progress, callback)
    if world.distributed:
        torch.distributed.barrier()  # every rank returns once model.pt is in place
    return run / "model.pt"


def _train_steps(world: World, run: Path, writer: FolderWriter | None, source: FrameSource, config: TrainConfig,
                 norm: Normalisation, device: torch.device, amp_dtype: torch.dtype | None, progress: bool,
                 callback: Callable[[int, dict[str, float]], None] | None) -> None:
    """Restore, step to ``config.iterations``, and (rank 0) write model.pt and close the run folder."""
    if config.torch_threads:
        torch.set_num_threads(config.torch_threads)
    if config.retain_host_memory:
        retain_freed_memory()
    work = writer.partial if writer is not None else partial_path(run)  # on ranks other than 0: for messages only
    t = _restore(config, work / "checkpoints" / "last.pt", device, world, amp_dtype)
    start = t.start
    size = (config.model.input_width_px, config.model.input_height_px)
    samples = TrainSamples(source, config.augment, size, seed=config.seed, batch_size=config.batch_size)
    # A finished run resumed (rvd run again) starts no loader workers at all.
    workers = config.num_workers if start < config.iterations else 0
    sampler = IterationBatches(start, config.iterations, config.batch_size, rank=world.rank, world_size=world.size)
    loader = make_loader(samples, sampler, num_workers=workers, pin_memory=device.type == "cuda", seed=config.seed)
    bar = progress_bar(total=config.iterations, initial=start, desc=f"train {config.model.fusion}", unit="it",
                       enabled=progress and world.main)
    log: TextIO | None = None
    if writer is not None:
        # From the last checkpoint, or from the start when the run was killed before its first one.
        _truncate_log(work / "log.jsonl", start)
        log = (work / "log.jsonl").open("a", encoding="utf-8")
    try:
        _run_steps(t, loader, config, norm, log, bar, callback, world)
    finally:
        if log is not None:
            log.close()
        bar.close()
    if writer is not None:
        writer.put("model.pt", state_bytes({k: v.detach().cpu() for k, v in t.model.state_dict().items()}))
        writer.close()  # the manifest last, then RUN.partial -> RUN


@dataclass
class _Training:
    """What one training run steps: the model (and ``step_model``, the model in DDP when there are several
    processes), its loss and optimiser on ``device``, the checkpoint file and the iteration it starts after
    (0, or the checkpoint's), the autocast dtype and fp16's gradient scaler."""

    model: SSD
    step_model: torch.nn.Module
    loss_fn: torch.nn.Module
    optimizer: torch.optim.Optimizer
    ckpt: Path
    start: int
    device: torch.device
    amp_dtype: torch.dtype | None = None
    scaler: Any = None


def _restore(config: TrainConfig, ckpt: Path, device: torch.device, world: World = SINGLE,
             amp_dtype: torch.dtype | None = None) -> _Training:
    """The model, loss and optimiser from the seed, then from ``ckpt`` where it exists, all on ``device``.

    In a data-parallel run rank 0 reads the checkpoint and broadcasts its bytes (the other ranks need
    not see the run folder: another machine), the batch norms are synchronised and the model is wrapped
    in DistributedDataParallel.
    """
    torch.manual_seed(config.seed)
    model = build_model(config.model)
    if world.distributed:
        model = sync_batchnorm(model, device.type)
    loss_fn = build_loss(config.model, model)
    model.to(device)
    optimizer = make_optimizer(model, config)
    scaler = torch.amp.GradScaler("cuda") if amp_dtype == torch.float16 else None
    data = None
    if world.distributed:
        data = broadcast(world, ckpt.read_bytes() if world.main and ckpt.is_file() else None)
    start = 0
    if data is not None or (not world.distributed and ckpt.is_file()):
        state = load_checkpoint(ckpt, model=model, optimizer=optimizer, data=data)
        start = int(state["iteration"])
        if scaler is not None and "scaler" in state.get("extra", {}):
            scaler.load_state_dict(state["extra"]["scaler"])
    model.to(device)
    loss_fn.to(device)
    # optimizer state follows the parameters to the device
    for st in optimizer.state.values():
        for k, v in st.items():
            if isinstance(v, torch.Tensor) and k != "step":
                st[k] = v.to(device)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    step_model: torch.nn.Module = model
    if world.distributed:
        # buffers are not broadcast every step: the synchronised batch norms keep the running statistics equal
        ddp = torch.nn.parallel.DistributedDataParallel
        no_sync = ({"forward_sync_buffers": False} if "forward_sync_buffers" in inspect.signature(ddp).parameters
                   else {"broadcast_buffers": False})  # the older name
        step_model = ddp(model, device_ids=[device.index] if device.type == "cuda" else None, **no_sync)
    return _Training(model=model, step_model=step_model, loss_fn=loss_fn, optimizer=optimizer, ckpt=ckpt,
                     start=start, device=device, amp_dtype=amp_dtype, scaler=scaler)


def _run_steps(t: _Training, loader: Iterable[Batch], config: TrainConfig, norm: Normalisation,
               log: TextIO | None, bar: Any, callback: Callable[[int, dict[str, float]], None] | None,
               world: World = SINGLE) -> None:
    """The training steps of ``loader``'s batches: log every ``log_every``, checkpoint every ``checkpoint_every``
    (and both after the last iteration); rank 0 alone logs and writes."""
    t.step_model.train()
    it = t.start
    t_last, n_last = time.perf_counter(), 0
    for host_batch in loader:
        batch = host_batch.to(t.device)
        losses = training_step(t.step_model, t.loss_fn, t.optimizer, norm, batch, world=world, amp_dtype=t.amp_dtype,
                               scaler=t.scaler)
        it += 1
        n_last += batch.rgb.shape[0] * world.size
        values = {k: float(v.detach()) for k, v in losses.items()}
        if it % config.log_every == 0 or it == config.iterations:
            now = time.perf_counter()
            values["images_per_s"] = n_last / max(now - t_last, 1e-9)
            t_last, n_last = now, 0
            if log is not None:
                log.write(json.dumps({"iteration": it, **values}) + "\n")
                log.flush()
            bar.set_postfix(loss=f"{values['loss']:.3f}", img_s=f"{values['images_per_s']:.1f}")
        bar.update(1)
        if world.main and (it % config.checkpoint_every == 0 or it == config.iterations):
            extra: dict[str, Any] = {"config": to_dict(config)}
            if t.scaler is not None:
                extra["scaler"] = t.scaler.state_dict()
            save_checkpoint(t.ckpt, iteration=it, model=t.model, optimizer=t.optimizer, extra=extra)
        if callback is not None:
            callback(it, values)


def class_category_ids(dataset: Any, classes: Sequence[str], where: str) -> list[int]:
    """Dataset category ids of the class names the model is trained on (UserError for unknown names)."""
    by_name = {str(c["name"]): int(c["id"]) for c in dataset.classes}
    unknown = [c for c in classes if c not in by_name]
    if unknown:
        raise UserError(f"{where}: model.classes: {unknown[0]!r} is not a class of the dataset "
                        f"(it has {', '.join(by_name)})")
    return [by_name[c] for c in classes]


def dataset_identity(dataset: Any) -> str:
    """The sha256 of a dataset's manifest.json: it lists every file's size and sha256 and the dataset's
    settings, so two datasets with the same identity hold the same bytes."""
    return sha256_file(Path(dataset.path) / MANIFEST)[1]


def radar_encoding(settings: dict[str, Any]) -> dict[str, Any]:
    """How a dataset's radar channels encode range and range rate (docs/dataset-format.md): what a model trained
    on it expects, compared by ``rvd evaluate RUN DATASET``."""
    radar = settings.get("radar", {}) if isinstance(settings.get("radar"), dict) else {}
    return {"channels": ["range", "range_rate"], "range_max_m": radar.get("range_max_m"),
            "range_rate_max_mps": radar.get("range_rate_max_mps"),
            "range_rate_zero_value": settings.get("range_rate_zero_value"),
            "circle_radius_px": radar.get("circle_radius_px")}


def train(dataset_path: str | Path, run_dir: str | Path, config: TrainConfig, *, progress: bool = True,
          callback: Callable[[int, dict[str, float]], None] | None = None) -> Path:
    """``rvd train``: train ``config`` on the train split of the dataset at ``dataset_path`` (:func:`train_source`)."""

    ds = open_dataset(dataset_path)
    cats = class_category_ids(ds, config.model.classes, str(dataset_path))
    source = FrameSource.from_split(ds.split("train"), cats)
    # The dataset relative to the run (outputs hold no absolute path), as a dataset names its drives.
    info = {"path": os.path.relpath(Path(dataset_path).resolve(), Path(run_dir).resolve()),
            "image_size": ds.manifest.get("image_size"),
            "splits": ds.manifest.get("splits"), "seed": ds.manifest.get("seed"),
            "manifest_sha256": dataset_identity(ds), "classes": ds.manifest.get("classes"),
            "radar_encoding": radar_encoding(ds.settings),
            # the training drives' traffic (scenario, seed): what a stress test checks for leakage
            "drives": [{"name": d.get("name"), "scenario": d.get("scenario"), "seed": d.get("seed")}
                       for d in ds.manifest.get("drives", []) if isinstance(d, dict)]}
    return train_source(source, run_dir, config, category_ids=cats, dataset_info=info, progress=progress,
                        callback=callback)


__all__ = [
    "RunInfo",
    "class_category_ids",
    "dataset_identity",
    "load_trained_model",
    "radar_encoding",
    "read_run",
    "resolve_device",
    "resolve_precision",
    "train",
    "train_source",
    "training_step",
]
