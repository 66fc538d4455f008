"""Training and evaluation data: frames from a dataset split, normalisation, workers, batches.

Randomness is keyed, not stateful: the frame and the augmentation of batch slot ``s`` at
iteration ``i`` come from ``numpy.random.default_rng([seed, i, s])`` and a per-epoch
permutation from ``default_rng([seed, epoch])``. So the batches do not depend on the number
of workers, and a resumed run sees exactly the batches an uninterrupted run would have.
"""

from __future__ import annotations

import functools
import multiprocessing.forkserver
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from rvd.training.augment import augment_frame, resize_frame
from rvd.training.config import AugmentConfig
from rvd.training.lifeline import die_with_parent, exit_with_process

_STREAM_PERMUTATION = 1
_STREAM_SAMPLE = 2
_PRELOAD = "rvd.training.forkserver_preload"


@dataclass(frozen=True)
class Normalisation:
    """Per-channel mean and standard deviation of each modality over the training split (paper V-A).

    Values in the uint8 units of the dataset: ``rgb_mean`` and ``rgb_std`` (3,), ``radar_mean``
    and ``radar_std`` (2,). Stored with the run (run.json) and applied on the device.
    """

    rgb_mean: tuple[float, ...]
    rgb_std: tuple[float, ...]
    radar_mean: tuple[float, ...]
    radar_std: tuple[float, ...]

    def to_json(self) -> dict[str, list[float]]:
        return {k: list(getattr(self, k)) for k in ("rgb_mean", "rgb_std", "radar_mean", "radar_std")}

    @staticmethod
    def from_json(d: dict[str, Any]) -> Normalisation:
        return Normalisation(*(tuple(float(v) for v in d[k]) for k in ("rgb_mean", "rgb_std", "radar_mean",
                                                                          "radar_std")))

    def apply(self, rgb_u8: Tensor, radar_u8: Tensor | None) -> tuple[Tensor, Tensor | None]:
        """(B, H, W, 3) / (B, H, W, 2) uint8 -> normalised float32 (B, 3, H, W) / (B, 2, H, W)."""
        dev = rgb_u8.device
        m = torch.tensor(self.rgb_mean, device=dev)[:, None, None]
        s = torch.tensor(self.rgb_std, device=dev)[:, None, None]
        rgb = (rgb_u8.permute(0, 3, 1, 2).float() - m) / s
        if radar_u8 is None:
            return rgb, None
        m = torch.tensor(self.radar_mean, device=dev)[:, None, None]
        s = torch.tensor(self.radar_std, device=dev)[:, None, None]
        return rgb, (radar_u8.permute(0, 3, 1, 2).float() - m) / s


def channel_stats(frames: NDArray[np.uint8], chunk: int = 64) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Exact per-channel mean and std of (N, H, W, C) uint8 frames, through 256-bin histograms.

    Reads ``chunk`` frames at a time, so a memmap is never loaded whole. A channel with zero
    spread gets std 1 (normalising it would divide by zero).
    """
    c = frames.shape[-1]
    hist = np.zeros((c, 256), dtype=np.int64)
    offsets = (np.arange(c, dtype=np.int64) * 256)
    for start in range(0, frames.shape[0], chunk):
        block = np.asarray(frames[start:start + chunk]).reshape(-1, c).astype(np.int64) + offsets
        hist += np.bincount(block.reshape(-1), minlength=256 * c).reshape(c, 256)
    v = np.arange(256, dtype=np.float64)
    n = hist.sum(axis=1).astype(np.float64)
    if (n == 0).any():
        return tuple([0.0] * c), tuple([1.0] * c)
    mean = (hist * v).sum(axis=1) / n
    var = (hist * (v[None, :] - mean[:, None]) ** 2).sum(axis=1) / n
    std = np.sqrt(var)
    std = np.where(std > 1e-6, std, 1.0)
    return tuple(float(x) for x in mean), tuple(float(x) for x in std)


def compute_normalisation(rgb: NDArray[np.uint8], radar: NDArray[np.uint8]) -> Normalisation:
    """:class:`Normalisation` of a training split's arrays."""
    rm, rs = channel_stats(rgb)
    am, as_ = channel_stats(radar)
    return Normalisation(rm, rs, am, as_)


class FrameSource:
    """The frames of one split and their boxes in model classes.

    ``rgb`` (N, H, W, 3) and ``radar`` (N, H, W, 2) uint8 (memmaps or arrays);
    ``boxes_xyxy_px[i]`` (n, 4) float32 and ``labels[i]`` (n,) int64 in 1..K (the model's
    classes; boxes of other dataset classes are dropped); ``image_ids`` (N,) int64.
    Pickles memmaps by file name, so a spawned worker reopens them instead of copying.
    """

    def __init__(self, rgb: np.ndarray, radar: np.ndarray, boxes_xyxy_px: Sequence[np.ndarray],
                 labels: Sequence[np.ndarray], image_ids: np.ndarray) -> None:
        if not (rgb.shape[0] == radar.shape[0] == len(boxes_xyxy_px) == len(labels) == len(image_ids)):
            raise ValueError("frames: rgb, radar, boxes, labels and image ids differ in length")
        self.rgb = rgb
        self.radar = radar
        self.boxes_xyxy_px = [np.asarray(b, dtype=np.float32).reshape(-1, 4) for b in boxes_xyxy_px]
        self.labels = [np.asarray(v, dtype=np.int64).reshape(-1) for v in labels]
        self.image_ids = np.asarray(image_ids, dtype=np.int64)

    @staticmethod
    def from_split(split: Any, category_ids: Sequence[int]) -> FrameSource:
        """From an :class:`rvd.dataset.DatasetSplit`; ``category_ids[k]`` is model class k + 1."""
        lut = {int(c): k + 1 for k, c in enumerate(category_ids)}
        boxes, labels = [], []
        for i in range(len(split)):
            b = np.asarray(split.boxes_xyxy_px(i), dtype=np.float32).reshape(-1, 4)
            c = np.asarray(split.category_ids(i), dtype=np.int64).reshape(-1)
            keep = np.isin(c, list(lut))
            boxes.append(b[keep])
            labels.append(np.array([lut[int(x)] for x in c[keep]], dtype=np.int64))
        return FrameSource(split.rgb, split.radar, boxes, labels, split.image_ids)

    def __len__(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def size_px(self) -> tuple[int, int]:
        return int(self.rgb.shape[2]), int(self.rgb.shape[1])

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        for key in ("rgb", "radar"):
            a = state[key]
            if isinstance(a, np.memmap) and a.filename:
                state[key] = ("memmap", str(a.filename))
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        for key in ("rgb", "radar"):
            if isinstance(state[key], tuple):
                state[key] = np.load(state[key][1], mmap_mode="r")
        self.__dict__.update(state)


class TrainSamples(torch.utils.data.Dataset):
    """Augmented training samples, indexed by (iteration, slot) keys (see the module docstring)."""

    def __init__(self, source: FrameSource, augment: AugmentConfig, size_px: tuple[int, int], *, seed: int,
                 batch_size: int) -> None:
        self.source = source
        self.augment = augment
        self.size_px = size_px
        self.seed = seed
        self.batch_size = batch_size
        self._perm: tuple[int, np.ndarray] | None = None

    def frame_index(self, iteration: int, slot: int) -> int:
        n = len(self.source)
        position = iteration * self.batch_size + slot
        epoch, k = divmod(position, n)
        if self._perm is None or self._perm[0] != epoch:
            self._perm = (epoch, np.random.default_rng([self.seed, _STREAM_PERMUTATION, epoch]).permutation(n))
        return int(self._perm[1][k])

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, key: tuple[int, int]) -> dict[str, np.ndarray]:
        iteration, slot = key
        i = self.frame_index(iteration, slot)
        rng = np.random.default_rng([self.seed, _STREAM_SAMPLE, iteration, slot])
        rgb, radar, boxes, labels = augment_frame(np.asarray(self.source.rgb[i]), np.asarray(self.source.radar[i]),
                                                  self.source.boxes_xyxy_px[i], self.source.labels[i], rng,
                                                  self.augment, self.size_px)
        return {"rgb": rgb, "radar": radar, "boxes": boxes, "labels": labels, "index": np.int64(i)}


class EvalSamples(torch.utils.data.Dataset):
    """Frames resized to the model input, in order, for prediction."""

    def __init__(self, source: FrameSource, size_px: tuple[int, int]) -> None:
        self.source = source
        self.size_px = size_px

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        rgb, radar, boxes = resize_frame(np.asarray(self.source.rgb[i]), np.asarray(self.source.radar[i]),
                                         self.source.boxes_xyxy_px[i], self.size_px)
        return {"rgb": rgb, "radar": radar, "boxes": boxes, "labels": self.source.labels[i], "index": np.int64(i)}


class IterationBatches(torch.utils.data.Sampler):
    """Batches of (iteration, slot) keys for iterations ``start`` .. ``stop - 1``: this rank's share.

    The distributed sampler of data-parallel training: ``batch_size`` is the global batch, and of
    process ``rank`` of ``world_size`` each batch holds the slots ``rank * b`` .. ``(rank + 1) * b - 1``,
    ``b = batch_size / world_size``. The ranks' shares together are the batch one process would draw,
    slot for slot (the keys fix the frame and its augmentation), so the number of processes changes
    which process makes a sample, never the sample.
    """

    def __init__(self, start: int, stop: int, batch_size: int, *, rank: int = 0, world_size: int = 1) -> None:
        if batch_size % world_size:
            raise ValueError(f"batch_size: {batch_size} does not divide among {world_size} processes")
        if not 0 <= rank < world_size:
            raise ValueError(f"rank: {rank} is not in 0..{world_size - 1}")
        self.start, self.stop, self.batch_size = start, stop, batch_size
        per_rank = batch_size // world_size
        self.slots = range(rank * per_rank, (rank + 1) * per_rank)

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        for it in range(self.start, self.stop):
            yield [(it, s) for s in self.slots]

    def __len__(self) -> int:
        return max(0, self.stop - self.start)


@dataclass
class Batch:
    """A collated batch: uint8 images (B, H, W, 3) / (B, H, W, 2), truth padded to T boxes.

    ``boxes`` (B, T, 4) float32 xyxy normalised by the input size, ``labels`` (B, T) int64,
    ``mask`` (B, T) bool, ``index`` (B,) frame indices in the split.
    """

    rgb: Tensor
    radar: Tensor
    boxes: Tensor
    labels: Tensor
    mask: Tensor
    index: Tensor

    def pin_memory(self) -> Batch:
        return Batch(*(t.pin_memory() for t in (self.rgb, self.radar, self.boxes, self.labels, self.mask,
                                                  self.index)))

    def to(self, device: torch.device) -> Batch:
        nb = device.type == "cuda"
        return Batch(*(t.to(device, non_blocking=nb) for t in (self.rgb, self.radar, self.boxes, self.labels,
                                                                 self.mask, self.index)))


def collate(samples: list[dict[str, np.ndarray]]) -> Batch:
    h, w = samples[0]["rgb"].shape[:2]
    t = max([1, *(len(s["labels"]) for s in samples)])
    b = len(samples)
    boxes = np.zeros((b, t, 4), dtype=np.float32)
    labels = np.zeros((b, t), dtype=np.int64)
    mask = np.zeros((b, t), dtype=bool)
    scale = np.array([w, h, w, h], dtype=np.float32)
    for k, s in enumerate(samples):
        n = len(s["labels"])
        boxes[k, :n] = s["boxes"] / scale
        labels[k, :n] = s["labels"]
        mask[k, :n] = True
    return Batch(torch.from_numpy(np.stack([s["rgb"] for s in samples])),
                 torch.from_numpy(np.stack([s["radar"] for s in samples])),
                 torch.from_numpy(boxes), torch.from_numpy(labels), torch.from_numpy(mask),
                 torch.tensor([int(s["index"]) for s in samples], dtype=torch.int64))


def worker_init(worker_id: int, trainer_pid: int | None = None) -> None:
    """Each worker: one thread for torch and OpenCV (the workers are the parallelism), seeded RNGs,
    and tied to the training process ``trainer_pid`` so that it never outlives it (:mod:`rvd.training.lifeline`).

    The samples' randomness is keyed (module docstring); seeding the global generators as
    well keeps any library that uses them deterministic per worker.
    """
    # OpenCV loads only when an image is encoded, decoded or drawn (a heavy import).
    import cv2

    die_with_parent()  # the forkserver, which itself dies with the trainer
    if trainer_pid is not None:
        exit_with_process(trainer_pid)
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    info = torch.utils.data.get_worker_info()
    seed = info.seed if info is not None else worker_id
    np.random.seed(seed % 2**32)  # noqa: NPY002 - libraries that use the global generator


def make_loader(dataset: torch.utils.data.Dataset, batch_sampler: Any, *, num_workers: int,
                pin_memory: bool, seed: int) -> torch.utils.data.DataLoader:
    """A DataLoader over ``dataset`` with ``batch_sampler``; workers prefetch so a step never waits."""
    g = torch.Generator()
    g.manual_seed(seed)
    kwargs: dict[str, Any] = {}
    if num_workers > 0:
        # forkserver, not fork: a caller that already holds threads or GL contexts (the harness's
        # renderer in `rvd run`) can leave a forked child deadlocked on a lock copied mid-use.
        # The forkserver (started on first use, once per process) is tied to this process and imports
        # the training code once for all workers (rvd.training.forkserver_preload).
        multiprocessing.forkserver.set_forkserver_preload(["__main__", _PRELOAD])  # no effect once it runs
        kwargs = {"prefetch_factor": 4, "worker_init_fn": functools.partial(worker_init, trainer_pid=os.getpid()),
                  "persistent_workers": False, "multiprocessing_context": "forkserver"}
    return torch.utils.data.DataLoader(dataset, batch_sampler=batch_sampler, num_workers=num_workers,
                                       collate_fn=collate, pin_memory=pin_memory, generator=g, **kwargs)
