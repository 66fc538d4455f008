"""``rvd export DATASET|GENERATION_DIR --format webdataset --out DIR [--shard-size N]``: tar shards for streaming.

::

    DIR/
      {split}-{k:06d}.tar      shard k of the split: ``--shard-size`` samples each (default 500), the last fewer
      shards.json              per split its shards and sample counts
      README.md                the dataset card
      manifest.json            written last

A sample is the files of one dataset frame under one key, ``{image_id:06d}`` (WebDataset's convention:
the part of the name before the first dot is the key, the rest the extension a loader decodes by):

======================  ===========================================================================
``KEY.png``             the dataset image (camera A cropped and downscaled), RGB PNG
``KEY.radar.npy``       the radar channels, (H, W, 2) uint8 (channel 0 range, 1 range rate)
``KEY.labels.json``     the automatic labels: COCO annotations (``bbox`` x, y, w, h px, ``category_id``,
                        ``score``, ``source``)
``KEY.truth.json``      the truth of the frame: COCO annotations with ``perceivable``, ``depth_m``,
                        ``visibility``, ... (absent for a dataset without truth)
``KEY.frame.json``      the frame's identity: ``image_id``, ``split``, ``drive``, ``frame_index``,
                        ``t_ns``, the dataset's name and manifest sha256
======================  ===========================================================================

``webdataset.WebDataset(urls).decode()`` and ``ray.data.read_webdataset(paths)`` read them as they are.
Frames are read one at a time from the dataset's memory-mapped arrays and streamed into the tar, so a
dataset of many drives becomes shards without being held in memory. The tars are deterministic for a
given dataset (members in key order, each with mtime 0, uid and gid 0, mode 0644, no user names), so the
same dataset gives the same bytes. A GENERATION_DIR (``rvd generate ... --label``) stands for its
``dataset/``.
"""

from __future__ import annotations

import io
import json
import tarfile
from pathlib import Path
from typing import Any

from harness.export.coco import image_name
from harness.export.frames import ExportSummary, annotations_by_image, dataset_info, split_frames, warn_empty_splits
from rvd.dataset import SPLITS, Dataset
from rvd.dataset_card import dataset_card
from rvd.drive import npy_bytes, png_bytes
from rvd.errors import UserError
from rvd.manifest import MANIFEST, FolderKind, FolderWriter, json_bytes

WEBDATASET_KIND = FolderKind("rvd-webdataset", 1, "WebDataset export", {1: "the first layout"},
                             fix_old="export the dataset again (rvd export DATASET --format webdataset --force)")
DEFAULT_SHARD_SIZE = 500


def _member(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    info.mtime = 0
    info.mode = 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    tar.addfile(info, io.BytesIO(data))


class _Shards:
    """The tar shards of one split: :meth:`next` gives the tar the next sample goes into (a new one every
    ``size`` samples); the shard list with each one's sample count is kept in ``shards``."""

    def __init__(self, folder: Path, split: str, size: int) -> None:
        self.folder, self.split, self.size = folder, split, size
        self.shards: list[dict[str, Any]] = []
        self._tar: tarfile.TarFile | None = None

    def __enter__(self) -> _Shards:
        return self

    def next(self) -> tarfile.TarFile:
        if self._tar is None or self.shards[-1]["samples"] == self.size:
            self.close()
            name = f"{self.split}-{len(self.shards):06d}.tar"
            self.shards.append({"file": name, "samples": 0})
            self._tar = tarfile.open(self.folder / name, "w", format=tarfile.USTAR_FORMAT)  # noqa: SIM115
        self.shards[-1]["samples"] += 1
        return self._tar

    def close(self) -> None:
        if self._tar is not None:
            self._tar.close()
            self._tar = None

    def __exit__(self, *exc: object) -> None:
        self.close()


def _compact(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def export_webdataset(dataset: Dataset, out: str | Path, *, shard_size: int = DEFAULT_SHARD_SIZE,
                      force: bool = False) -> ExportSummary:
    """Write ``dataset`` as WebDataset tar shards at ``out`` (module docstring)."""
    if isinstance(shard_size, bool) or not isinstance(shard_size, int) or shard_size < 1:
        raise UserError(f"--shard-size: expected a positive number of samples, got {shard_size!r}")
    has_truth = all(d.get("has_truth") for d in dataset.manifest.get("drives", []))
    identity = dataset_info(dataset, "auto")
    frames, boxes = dict.fromkeys(SPLITS, 0), dict.fromkeys(SPLITS, 0)
    shards: dict[str, list[dict[str, Any]]] = {s: [] for s in SPLITS}
    with FolderWriter(out, WEBDATASET_KIND, force=force) as writer:  # the output is checked, then the warnings
        warn_empty_splits(dataset, "it has no shard")
        for split in SPLITS:
            truth = annotations_by_image(dataset, split, "truth") if has_truth and dataset.manifest["splits"].get(
                split) else {}
            with _Shards(writer.partial, split, shard_size) as tars:
                for f in split_frames(dataset, split, "auto"):
                    tar = tars.next()
                    key = image_name(f.image_id)
                    _member(tar, f"{key}.png", png_bytes(f.rgb))
                    _member(tar, f"{key}.radar.npy", npy_bytes(f.radar))
                    _member(tar, f"{key}.labels.json", _compact(f.annotations))
                    if has_truth:
                        _member(tar, f"{key}.truth.json", _compact(truth.get(f.image_id, [])))
                    frame = {k: f.record[k] for k in ("image_id", "drive", "frame_index", "t_ns")}
                    _member(tar, f"{key}.frame.json", _compact({
                        **frame, "split": split, "dataset": identity["dataset"],
                        "dataset_manifest_sha256": identity["dataset_manifest_sha256"]}))
                    frames[split] += 1
                    boxes[split] += len(f.annotations)
            shards[split] = tars.shards
        writer.put("shards.json", json_bytes({"shard_size": shard_size, "splits": shards, **identity}))
        writer.put("README.md", dataset_card(dataset, export={"format": "webdataset", "labels": "auto and truth",
                                                               "frames": frames, "boxes": boxes}).encode())
        writer.close({"frames": frames, "shard_size": shard_size, "dataset": dataset.path.name})
    return ExportSummary(Path(out), frames, boxes, "auto")


def webdataset_source(path: Path) -> Path:
    """The dataset a ``--format webdataset`` SOURCE names: a dataset, or a generation folder's ``dataset/``."""
    if (path / "plan.json").is_file() and not (path / MANIFEST).is_file():
        if not (path / "dataset" / MANIFEST).is_file():
            raise UserError(f"{path}: a generation folder without a dataset: label it first "
                            "(rvd generate SPEC --out DIR --label)")
        return path / "dataset"
    return path
