"""A detector outside Python: ``--detector-cmd "CMD {images} {out}"`` (docs/detectors.md, "A command").

For each dataset (a stress level, or the dataset ``rvd evaluate`` scores) the harness writes the frames
the detector is to see into a fresh folder ``{images}``:

``{images}/manifest.json``
    ``{"format": "rvd-detector-input", "version": 1, "input": <input>, "categories": [{"id", "name"}],
    "images": [{"id", "file_name", "width", "height", "camera", "drive", "frame_index", "t_ns",
    "radar_file"?}], "calibration": {<drive>: <calibration.json of the drive>}}``: ``id`` is the dataset's
    image id, ``file_name`` relative to ``{images}``; ``camera`` is ``"crop"``, ``"A"`` or ``"B"``. With
    input ``"cameras"`` an image id has an ``"A"`` entry and, where camera B has a frame near in time, a
    ``"B"`` entry.
``{images}/crop/<id>.png`` (RGB) and ``{images}/crop/<id>_radar.npy`` ((H, W, 2) uint8, the dataset's
radar channels, lossless), or ``{images}/A/<id>.png`` / ``{images}/B/<id>.png`` (the full camera frames).

It runs the command (split like a shell would, ``{images}`` and ``{out}`` replaced in each word; no
shell), and reads ``{out}``: COCO results, each ``{"image_id", "category_id", "bbox": [x, y, w, h],
"score"}`` in pixels of the image named, ``category_id`` one of the manifest's categories, and with the
``"cameras"`` input a ``"camera": "A" | "B"`` per result. Results that name an image or a category the
manifest does not have are refused in one line; so is a command that fails (its exit status and the last
line it printed on stderr) or writes no results. The boxes then go to the dataset's frame exactly as an
in-process detector's (:mod:`rvd.detectors.running`).
"""

from __future__ import annotations

import shlex
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rvd import boxes as bx
from rvd.atomic import read_json, write_bytes_atomic, write_json_atomic
from rvd.calibration import rig_to_dict
from rvd.dataset import SPLITS, Dataset
from rvd.detectors.interface import INPUTS, CheckedDetections, CropBatch, FramesBatch
from rvd.detectors.running import DatasetDrives, DatasetFrame, RunCounts, crop_batches, frames_batches, to_dataset
from rvd.detectors.systems import System, checked_results
from rvd.drive import npy_bytes, png_bytes
from rvd.errors import DataError, UserError
from rvd.evaluation.coco import parse_results

INPUT_FORMAT = "rvd-detector-input"
INPUT_VERSION = 1
#: Frames written per batch (only bounds the memory while writing).
_WRITE_BATCH = 16


class CommandSystem(System):
    """``--detector-cmd``: a command run once per dataset over its frames written as files (module docstring)."""

    route = "command"

    def __init__(self, command: str, *, name: str = "command", input_kind: str = "crop",
                 timeout_s: float | None = None) -> None:
        if "{images}" not in command or "{out}" not in command:
            raise UserError(f"--detector-cmd {command!r}: must contain {{images}} and {{out}} (the folder of "
                            "images it reads, the results file it writes)")
        try:
            self.words = shlex.split(command)
        except ValueError as exc:
            raise UserError(f"--detector-cmd {command!r}: cannot be split into words: {exc}") from None
        if input_kind not in INPUTS:
            raise UserError(f"--detector-input: expected one of {', '.join(INPUTS)}, got {input_kind!r}")
        self.command = command
        self.name = name
        self.input_kind = input_kind
        self.timeout_s = timeout_s
        self.counts: list[RunCounts] = []

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "route": self.route, "command": self.command, "input": self.input_kind}

    def results(self, ds: Dataset, splits: Sequence[str] = SPLITS, *, level: int = 0,
                work_dir: Path | None = None) -> list[dict[str, Any]]:
        counts = RunCounts()
        self.counts.append(counts)
        if work_dir is not None:
            work_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix=f".{self.name}-", dir=work_dir) as tmp:
            images = Path(tmp) / "images"
            out = Path(tmp) / "results.json"
            index = write_inputs(ds, splits, self.input_kind, images)
            counts.frames = len({e["id"] for e in index["images"]})
            self._run(images, out)
            data = read_json(out, what=f"the command {self.words[0]!r} wrote no results to {{out}}")
            boxes = read_command_results(data, index, ds, f"{self.name}: results")
        counts.kept = len(boxes)
        return checked_results(ds, boxes, f"detector {self.name}", splits)

    def _run(self, images: Path, out: Path) -> None:
        words = [w.replace("{images}", str(images)).replace("{out}", str(out)) for w in self.words]
        try:
            proc = subprocess.run(words, stdin=subprocess.DEVNULL, capture_output=True,
                                  timeout=self.timeout_s, check=False)
        except FileNotFoundError:
            raise UserError(f"--detector-cmd: {words[0]}: command not found") from None
        except PermissionError:
            raise UserError(f"--detector-cmd: {words[0]}: not executable") from None
        except subprocess.TimeoutExpired:
            raise UserError(f"--detector-cmd: {words[0]}: did not finish within {self.timeout_s:g} s") from None
        if proc.returncode != 0:
            last = next((ln for ln in reversed(proc.stderr.decode("utf-8", "replace").splitlines()) if ln.strip()),
                        "")
            raise UserError(f"--detector-cmd: {words[0]} exited with status {proc.returncode}"
                            + (f": {last.strip()}" if last else ""))


def write_inputs(ds: Dataset, splits: Sequence[str], kind: str, folder: Path) -> dict[str, Any]:
    """Write the frames of ``splits`` as the command's input (module docstring); returns the manifest."""
    folder.mkdir(parents=True, exist_ok=False)
    entries: list[dict[str, Any]] = []
    calibration: dict[str, Any] = {}
    if kind == "crop":
        for batch in crop_batches(ds, splits, _WRITE_BATCH):
            entries += _write_crops(batch, folder)
    else:
        drives = DatasetDrives(ds)
        for fb in frames_batches(ds, splits, _WRITE_BATCH, kind, drives):
            entries += _write_frames(fb, folder)
            for ref, rig in zip(fb.frames, fb.rigs, strict=True):
                calibration.setdefault(ref.drive, rig_to_dict(rig))
    manifest = {"format": INPUT_FORMAT, "version": INPUT_VERSION, "input": kind,
                "categories": [{"id": int(c["id"]), "name": str(c["name"])} for c in ds.classes],
                "images": entries, "calibration": calibration}
    write_json_atomic(folder / "manifest.json", manifest, indent=1)
    return manifest


def _entry(ref: Any, file_name: str, image: np.ndarray, camera: str, frame_index: int) -> dict[str, Any]:
    return {"id": ref.image_id, "file_name": file_name, "width": int(image.shape[1]), "height": int(image.shape[0]),
            "camera": camera, "drive": ref.drive, "frame_index": frame_index, "t_ns": ref.t_ns}


def _write_crops(batch: CropBatch, folder: Path) -> list[dict[str, Any]]:
    out = []
    for ref, rgb, radar in zip(batch.frames, batch.rgb, batch.radar, strict=True):
        name = f"crop/{ref.image_id}.png"
        write_bytes_atomic(folder / name, png_bytes(np.ascontiguousarray(rgb)))
        write_bytes_atomic(folder / f"crop/{ref.image_id}_radar.npy", npy_bytes(radar))
        out.append({**_entry(ref, name, rgb, "crop", ref.frame_index), "radar_file": f"crop/{ref.image_id}_radar.npy"})
    return out


def _write_frames(batch: FramesBatch, folder: Path) -> list[dict[str, Any]]:
    out = []
    for ref, a, b, j in zip(batch.frames, batch.camera_a, batch.camera_b, batch.b_frame_index, strict=True):
        if a is not None:
            name = f"A/{ref.image_id}.png"
            write_bytes_atomic(folder / name, png_bytes(a))
            out.append(_entry(ref, name, a, "A", ref.frame_index))
        if b is not None:
            name = f"B/{ref.image_id}.png"
            write_bytes_atomic(folder / name, png_bytes(b))
            out.append(_entry(ref, name, b, "B", j))
    return out


def read_command_results(data: Any, index: dict[str, Any], ds: Dataset, source: str) -> list[dict[str, Any]]:
    """The command's COCO results, checked against the input manifest and moved to the dataset's frame."""
    if not isinstance(data, list):
        raise DataError(f"{source}: expected a JSON list of COCO results")
    kind = index["input"]
    dets = parse_results(data, source=source)
    cameras = np.array([str(r.get("camera", "")) if isinstance(r, dict) else "" for r in data])
    images = {(int(e["id"]), e["camera"]) for e in index["images"]}
    ids = {int(e["id"]) for e in index["images"]}
    cats = {int(c["id"]) for c in index["categories"]}
    default_camera = {"crop": "crop", "camera_a": "A", "camera_b": "B"}.get(kind)
    for k in range(len(dets)):
        image_id, cat = int(dets.image_ids[k]), int(dets.category_ids[k])
        if image_id not in ids:
            raise DataError(f"{source}: results[{k}].image_id: image {image_id} is not in the input manifest")
        if cat not in cats:
            raise DataError(f"{source}: results[{k}].category_id: category {cat} is not one of the manifest's "
                            f"categories ({', '.join(str(c) for c in sorted(cats))})")
        camera = default_camera or cameras[k]
        if default_camera is None and camera not in ("A", "B"):
            raise DataError(f"{source}: results[{k}].camera: the 'cameras' input needs \"A\" or \"B\", got {camera!r}")
        if (image_id, camera) not in images:
            raise DataError(f"{source}: results[{k}]: image {image_id} has no camera {camera} image in the manifest")
    cam = cameras if default_camera is None else np.full(len(dets), default_camera)
    frame = DatasetFrame.of(ds)
    out_img, out_cat, out_box, out_score = [], [], [], []
    drives = DatasetDrives(ds) if kind != "crop" else None  # opens each drive once, for its rig
    by_image = {int(e["id"]): e for e in index["images"]}
    for k in range(len(dets)):
        rig = None if drives is None else drives.drive(by_image[int(dets.image_ids[k])]["drive"]).rig
        checked = CheckedDetections(dets.boxes_xyxy_px[k:k + 1], dets.scores[k:k + 1], np.zeros(1, dtype=object),
                                    np.array([cam[k]]) if kind == "cameras" else None)
        b = bx.clip(to_dataset(checked, kind, rig, frame), frame.width_px, frame.height_px)
        if b[0, 2] > b[0, 0] and b[0, 3] > b[0, 1]:
            out_img.append(int(dets.image_ids[k]))
            out_cat.append(int(dets.category_ids[k]))
            out_box.append(b[0])
            out_score.append(float(dets.scores[k]))
    from rvd.evaluation.coco import results_to_json

    if not out_img:
        return []
    return results_to_json(np.array(out_img), np.array(out_cat), np.stack(out_box), np.array(out_score))
