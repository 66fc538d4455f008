"""The training loop (paper V-A) and the run folder it writes.

A run folder::

    RUN/
      run.json             format "rvd-run", version (RUN_VERSION), the config as trained, dataset, classes and their
                           dataset category ids, normalisation statistics, software version
      checkpoints/last.pt  model, optimiser, RNG states, iteration (every checkpoint_every and at the end)
      model.pt             final weights (state_dict), written when training completes
      log.jsonl            iteration, loss, cls, box, positives, images/s
      manifest.json        written LAST: format, version and every other file's size and sha256

A run is a manifest-last folder (:mod:`rvd.manifest`, the drive's and the dataset's mechanism):
while it trains it is ``RUN.partial/``; when training completes, model.pt and the manifest are
written and the folder is renamed to ``RUN``. Reading a run (:func:`read_run`,
:func:`load_trained_model`) checks it against its manifest; a run of another version, or of the
layout before manifests, is refused in one line naming its version.

Running ``train`` into ``RUN`` carries on in ``RUN.partial/`` from its last checkpoint; the config
must match (iterations may grow: a complete run is then reopened and extended; with the same
iterations a complete run is left as it is). Because batches are keyed by (seed, iteration,
slot) (:mod:`rvd.training.data`) and the checkpoint holds the optimiser and RNG states, a
run killed and resumed reaches the same weights as one never interrupted (on the CPU,
bit for bit; CUDA kernels are not all deterministic).
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import torch

from rvd import __version__
from rvd.atomic import read_json
from rvd.dataset import open_dataset
from rvd.errors import DataError, UserError
from rvd.host_memory import retain_freed_memory
from rvd.manifest import FolderKind, FolderWriter, is_complete, json_bytes, open_folder, partial_path, reopen
from rvd.model import build_loss, build_model
from rvd.model.ssd import SSD
from rvd.progress import progress as progress_bar
from rvd.training.checkpoint import load_checkpoint, save_checkpoint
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


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("device: cuda asked for but no CUDA device is available")
    return torch.device(name)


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


def _comparable(config: TrainConfig) -> dict[str, Any]:
    d = to_dict(config)
    for key in ("iterations", "num_workers", "checkpoint_every", "log_every", "device", "torch_threads",
                "retain_host_memory"):
        d.pop(key, None)
    return d


def _first_difference(a: Any, b: Any, prefix: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                return _first_difference(a.get(k), b.get(k), f"{prefix}.{k}" if prefix else k)
    return prefix or "-"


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


def training_step(model: SSD, loss_fn: torch.nn.Module, optimizer: torch.optim.Optimizer, norm: Normalisation,
                  batch: Batch) -> dict[str, torch.Tensor]:
    """One optimiser step on a batch already on the model's device: normalise, forward, loss, backward, Adam.

    Returns the loss terms (``loss``, ``cls``, ``box``, ``positives``) as tensors on the device.
    """
    rgb, radar = norm.apply(batch.rgb, batch.radar if model.uses_radar else None)
    cls, box = model(rgb, radar)
    losses = loss_fn(cls, box, batch.boxes, batch.labels, batch.mask)
    optimizer.zero_grad(set_to_none=True)
    losses["loss"].backward()
    optimizer.step()
    return losses


def _check_resumable(info: RunInfo, config: TrainConfig, run_json: Path) -> None:
    if _comparable(info.config) != _comparable(config):
        key = _first_difference(_comparable(info.config), _comparable(config))
        raise UserError(f"{run_json}: config.{key}: differs from the run being resumed; use a new --out")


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
        _check_resumable(info, config, run / "run.json")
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
    _check_resumable(info, config, run_json)
    if info.config.iterations != config.iterations:  # a run may be extended
        data["config"]["iterations"] = config.iterations
        writer.put("run.json", json_bytes(data))
    return writer, info.normalisation


def train_source(source: FrameSource, run_dir: str | Path, config: TrainConfig, *, category_ids: Sequence[int],
                 dataset_info: dict[str, Any] | None = None, progress: bool = True,
                 callback: Callable[[int, dict[str, float]], None] | None = None) -> Path:
    """Train on ``source`` into ``run_dir`` (created, resumed or extended: module docstring); returns model.pt.

    ``category_ids[k]`` is the dataset category of model class k + 1. ``callback(iteration,
    losses)`` is called after every step (the iteration just completed, 1-based). ``progress``
    shows a bar (:func:`rvd.progress.progress`: only when stderr is a terminal).
    """
    run = Path(run_dir)
    if len(source) == 0:
        raise UserError(f"{run}: the training split is empty")
    writer, norm = _start_run(run, source, config, category_ids, dataset_info)
    if writer is None:  # complete, with the iterations asked for
        return run / "model.pt"
    if config.torch_threads:
        torch.set_num_threads(config.torch_threads)
    if config.retain_host_memory:
        retain_freed_memory()
    device = resolve_device(config.device)
    work = writer.partial

    t = _restore(config, work / "checkpoints" / "last.pt", device)
    start = t.start
    size = (config.model.input_width_px, config.model.input_height_px)
    samples = TrainSamples(source, config.augment, size, seed=config.seed, batch_size=config.batch_size)
    # A finished run resumed (rvd run again) starts no loader workers at all.
    workers = config.num_workers if start < config.iterations else 0
    loader = make_loader(samples, IterationBatches(start, config.iterations, config.batch_size),
                         num_workers=workers, pin_memory=device.type == "cuda", seed=config.seed)
    bar = progress_bar(total=config.iterations, initial=start, desc=f"train {config.model.fusion}", unit="it",
                       enabled=progress)
    log = (work / "log.jsonl").open("a", encoding="utf-8")
    try:
        _run_steps(t, loader, config, norm, log, bar, callback)
    finally:
        log.close()
        bar.close()
    with writer.writing("model.pt") as tmp:
        torch.save({k: v.detach().cpu() for k, v in t.model.state_dict().items()}, tmp)
    writer.close()  # the manifest last, then RUN.partial -> RUN
    return run / "model.pt"


@dataclass
class _Training:
    """What one training run steps: the model, its loss and optimiser on ``device``, the checkpoint
    file and the iteration it starts after (0, or the checkpoint's)."""

    model: SSD
    loss_fn: torch.nn.Module
    optimizer: torch.optim.Optimizer
    ckpt: Path
    start: int
    device: torch.device


def _restore(config: TrainConfig, ckpt: Path, device: torch.device) -> _Training:
    """The model, loss and optimiser from the seed, then from ``ckpt`` where it exists, all on ``device``."""
    torch.manual_seed(config.seed)
    model = build_model(config.model)
    loss_fn = build_loss(config.model, model)
    model.to(device)
    optimizer = make_optimizer(model, config)
    start = 0
    if ckpt.is_file():
        start = int(load_checkpoint(ckpt, model=model, optimizer=optimizer)["iteration"])
    model.to(device)
    loss_fn.to(device)
    # optimizer state follows the parameters to the device
    for st in optimizer.state.values():
        for k, v in st.items():
            if isinstance(v, torch.Tensor) and k != "step":
                st[k] = v.to(device)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    return _Training(model=model, loss_fn=loss_fn, optimizer=optimizer, ckpt=ckpt, start=start, device=device)


def _run_steps(t: _Training, loader: Iterable[Batch], config: TrainConfig, norm: Normalisation, log: TextIO,
               bar: Any, callback: Callable[[int, dict[str, float]], None] | None) -> None:
    """The training steps of ``loader``'s batches: log every ``log_every``, checkpoint every ``checkpoint_every``
    (and both after the last iteration)."""
    model = t.model
    model.train()
    it = t.start
    t_last, n_last = time.perf_counter(), 0
    for host_batch in loader:
        batch = host_batch.to(t.device)
        losses = training_step(model, t.loss_fn, t.optimizer, norm, batch)
        it += 1
        n_last += batch.rgb.shape[0]
        values = {k: float(v.detach()) for k, v in losses.items()}
        if it % config.log_every == 0 or it == config.iterations:
            now = time.perf_counter()
            values["images_per_s"] = n_last / max(now - t_last, 1e-9)
            t_last, n_last = now, 0
            log.write(json.dumps({"iteration": it, **values}) + "\n")
            log.flush()
            bar.set_postfix(loss=f"{values['loss']:.3f}", img_s=f"{values['images_per_s']:.1f}")
        bar.update(1)
        if it % config.checkpoint_every == 0 or it == config.iterations:
            save_checkpoint(t.ckpt, iteration=it, model=model, optimizer=t.optimizer,
                            extra={"config": to_dict(config)})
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


def train(dataset_path: str | Path, run_dir: str | Path, config: TrainConfig, *, progress: bool = True) -> Path:
    """``rvd train``: train ``config`` on the train split of the dataset at ``dataset_path``."""

    ds = open_dataset(dataset_path)
    cats = class_category_ids(ds, config.model.classes, str(dataset_path))
    source = FrameSource.from_split(ds.split("train"), cats)
    info = {"path": str(Path(dataset_path).resolve()), "image_size": ds.manifest.get("image_size"),
            "splits": ds.manifest.get("splits"), "seed": ds.manifest.get("seed")}
    return train_source(source, run_dir, config, category_ids=cats, dataset_info=info, progress=progress)


__all__ = ["RunInfo", "class_category_ids", "load_trained_model", "read_run", "resolve_device", "train",
           "train_source", "training_step"]
