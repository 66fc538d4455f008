"""Labelling drives into a dataset (paper section III): ``label_drives(drive_paths, out, settings)``.

Per drive (read only through :func:`rvd.drive.open_drive`):

1. Frame selection (III-D): camera A's frames whose nearest radar scan is within
   ``max_offset_ns`` (10 ms), then every ``every``-th (5) of those
   (:func:`rvd.frame_selection.select_frames`). Of those, the frames A has an image and
   detections for are used (a drive rendered only at the selected frames has exactly these).
2. Split (III-E): one drive's frames in time order, 70 / 10 / 20 % to train / val / test; with
   several drives, whole drives to each split (:mod:`rvd.labelling.splits`), so that no test frame
   is a near-copy of a training frame. The same drive given twice is refused.
3. Per frame: A's and B's detections combined into labels (:mod:`rvd.labelling.combine`;
   B's frame is the one nearest in time, within ``max_ab_offset_ns``: the paper's cameras are
   synchronised); the nearest radar scan drawn as range and range-rate channels
   (:mod:`rvd.labelling.radar_channels`, with the ego-motion estimate nearest each scan); the
   image cropped and downscaled, boxes with it (:mod:`rvd.labelling.crop`).
4. The truth of A's frame (truth/, when the drive has it), cropped and scaled the same way, is
   written as COCO beside the dataset (``truth/{split}.json``) for evaluation only; actors whose
   visibility is below ``truth_min_visibility`` are left out.

For label quality (paper Table I) the wide camera's detections alone and the combined
detections before the score threshold are written as COCO results (``detections/``).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rvd import boxes as bx
from rvd.calibration import Rig
from rvd.dataset import SPLITS, DatasetWriter, FrameBoxes
from rvd.drive import Drive, open_drive
from rvd.engine import Engine
from rvd.errors import DataError, UserError
from rvd.frame_selection import DEFAULT_EVERY, DEFAULT_MAX_OFFSET_NS, nearest_index, select_frames
from rvd.labelling.combine import (
    CameraDetections,
    CombinedLabels,
    CombineSettings,
    combine_detections,
    wide_only,
)
from rvd.labelling.crop import Crop, CropSettings, crop_image, transform_boxes
from rvd.labelling.radar_channels import RadarChannelSettings, compensate_range_rate, radar_channels
from rvd.labelling.splits import (
    PAPER_FRACTIONS,
    SharedTrafficError,
    check_fractions,
    split_indices,
    traffic_identity,
    traffic_splits,
)
from rvd.labelling.stats import LabelCounter, format_statistics, merge
from rvd.timing import StageTimer
from rvd.typed_config import to_dict

#: The stages ``label_drives`` times, in order.
STAGES: tuple[str, ...] = ("read", "combine", "radar", "crop", "write")


@dataclass(frozen=True)
class LabelSettings:
    """Everything ``rvd label`` can be told (defaults: the paper's where it gives one)."""

    combine: CombineSettings = field(default_factory=CombineSettings)
    radar: RadarChannelSettings = field(default_factory=RadarChannelSettings)
    crop: CropSettings = field(default_factory=CropSettings)
    max_offset_ns: int = DEFAULT_MAX_OFFSET_NS
    every: int = DEFAULT_EVERY
    max_ab_offset_ns: int = 1_000_000
    split_fractions: tuple[float, float, float] = PAPER_FRACTIONS
    truth_min_visibility: float = 0.0
    #: Several drives of one traffic split by drive (train and test then share that traffic): off by default.
    allow_shared_traffic: bool = False

    def __post_init__(self) -> None:
        if self.max_offset_ns < 0:
            raise ValueError(f"max_offset_ns: must be >= 0, got {self.max_offset_ns}")
        if self.every < 1:
            raise ValueError(f"every: must be >= 1, got {self.every}")
        if self.max_ab_offset_ns < 0:
            raise ValueError(f"max_ab_offset_ns: must be >= 0, got {self.max_ab_offset_ns}")
        check_fractions(self.split_fractions)
        if not 0.0 <= self.truth_min_visibility <= 1.0:
            raise ValueError(f"truth_min_visibility: must be in [0, 1], got {self.truth_min_visibility}")


#: The former name of the stage timer (benchmarks/bench_label.py imports it): :class:`rvd.timing.StageTimer`.
Timings = StageTimer


@dataclass
class _DrivePlan:
    """One drive, opened, with its frames chosen and split."""

    drive: Drive
    name: str
    frames: np.ndarray  # A's frame indices used, in time order
    splits: dict[str, np.ndarray]  # split -> positions into frames
    info: dict[str, Any]
    b_frames: np.ndarray  # per used frame, B's frame index, -1 when none within max_ab_offset_ns
    scan_of_frame: np.ndarray  # per used frame, the nearest radar scan
    rr_compensated: np.ndarray  # per radar target, ego-motion compensated range rate


def _require_detections(drive: Drive, camera: str) -> None:
    if not drive.has_detections(camera):
        raise DataError(f"{drive.path / 'detections' / (camera + '.npz')}: missing: labelling needs the "
                        f"detections of camera {camera} (run a detector over the drive first)")


def _detections(det: Any, i: int) -> CameraDetections:
    f = det.for_frame(int(i))
    return CameraDetections.from_arrays(f.boxes_xyxy_px, f.class_id, f.p_object, f.p_class_given_object)


def plan_drive(path: str | Path, settings: LabelSettings) -> _DrivePlan:
    """Open a drive and decide which of its frames go to which split (nothing is read yet)."""
    drive = open_drive(path)
    rig = drive.rig
    a, b = rig.camera_a.name, rig.camera_b.name
    _require_detections(drive, a)
    _require_detections(drive, b)
    if not drive.has("radar/scans.npz"):
        raise DataError(f"{drive.path / 'radar' / 'scans.npz'}: missing: labelling needs the radar scans")
    if not drive.has("egomotion.npz"):
        raise DataError(f"{drive.path / 'egomotion.npz'}: missing: labelling needs the ego-motion estimates")
    t_a = drive.camera_timestamps_ns(a)
    scans = drive.radar_scans()
    selected = select_frames(t_a, scans.t_ns, max_offset_ns=settings.max_offset_ns, every=settings.every)
    det_a, det_b = drive.detections(a), drive.detections(b)
    usable = np.intersect1d(drive.rendered_frames(a), det_a.frames)
    frames = selected[np.isin(selected, usable)]
    # B's frame nearest in time to each of A's frames, among those B's detector looked at.
    t_b = drive.camera_timestamps_ns(b)
    if det_b.frames.size:
        k = nearest_index(t_b[det_b.frames], t_a[frames])
        b_frames = det_b.frames[k]
        b_frames = np.where(np.abs(t_b[b_frames] - t_a[frames]) <= settings.max_ab_offset_ns, b_frames, -1)
    else:
        b_frames = np.full(frames.shape, -1, dtype=np.int64)
    scan_of_frame = nearest_index(scans.t_ns, t_a[frames]) if scans.n_scans else np.zeros(0, np.int64)
    ego = drive.egomotion()
    if ego.t_ns.size == 0 and scans.n_targets:
        raise DataError(f"{drive.path / 'egomotion.npz'}: no ego-motion estimates; cannot compensate range rates")
    rr = compensate_range_rate(rig, scans.azimuth_rad, scans.range_rate_mps, scans.t_ns[scans.scan_index],
                               ego.t_ns, ego.velocity_mps, ego.yaw_rate_rad_s) if scans.n_targets else np.zeros(0)
    splits = split_indices(frames.size, settings.split_fractions)
    scenario = drive.meta.get("scenario")
    info = {
        "path": str(drive.path), "name": drive.path.name, "seed": drive.meta.get("seed"),
        "scenario": scenario.get("name") if isinstance(scenario, dict) else scenario,
        "camera_frames": int(t_a.size), "selected_frames": int(selected.size), "used_frames": int(frames.size),
        "frames_without_camera_b": int((b_frames < 0).sum()),
        "splits": {name: int(idx.size) for name, idx in splits.items()},
        "has_truth": drive.has(f"truth/cameras/{a}.npz"),
        "traffic": traffic_identity({**drive.meta, "name": drive.path.name}),
    }
    return _DrivePlan(drive, drive.path.name, frames, splits, info, b_frames, scan_of_frame, rr)


def _check_rigs(plans: Sequence[_DrivePlan]) -> tuple[Rig, Crop]:
    rig = plans[0].drive.rig
    for p in plans[1:]:
        r = p.drive.rig
        if (r.camera_a.image_size != rig.camera_a.image_size or r.crop_top_px != rig.crop_top_px
                or r.bonnet_rows_px != rig.bonnet_rows_px):
            raise UserError(f"{p.drive.path / 'calibration.json'}: camera_a: image size or crop rows differ from "
                            f"{plans[0].drive.path}; one dataset needs one image size")
    return rig, Crop.for_rig(rig)


def _to_frame_boxes(labels: CombinedLabels, crop: Crop, settings: LabelSettings, reason: str,
                    dropped: dict[str, int]) -> FrameBoxes:
    boxes, keep = transform_boxes(labels.boxes_xyxy_px, crop, settings.crop)
    dropped[reason] = dropped.get(reason, 0) + int((~keep).sum())
    return FrameBoxes(boxes, labels.class_id[keep], labels.scores[keep],
                      {"source": labels.sources[keep].tolist()})


def _truth_boxes(drive: Drive, camera: str, i: int, crop: Crop, settings: LabelSettings) -> FrameBoxes:
    t = drive.truth_camera(camera).for_frame(int(i))
    vis = t["visibility"] >= settings.truth_min_visibility
    boxes, keep = transform_boxes(t["boxes_xyxy_px"][vis], crop, settings.crop)
    sel = np.flatnonzero(vis)[keep]
    classes = drive.actor_classes
    return FrameBoxes(boxes, t["class_id"][sel], None, {
        "actor_id": t["actor_id"][sel].tolist(),
        "actor_class": [classes[c] if 0 <= c < len(classes) else int(c) for c in t["actor_class"][sel].tolist()],
        "visibility": [round(float(v), 4) for v in t["visibility"][sel]],
        "truncation": [round(float(v), 4) for v in t["truncation"][sel]],
        "depth_m": [round(float(v), 3) for v in t["center_cam_m"][sel, 2]],
        # Whether a person could see it (docs/cameras.md); drives written before the flag: True.
        "perceivable": [bool(v) for v in t["perceivable"][sel]] if "perceivable" in t else [True] * len(sel),
    })


@dataclass
class LabelledFrame:
    """One frame, labelled: what the dataset writer and the label counter take (picklable, so that
    a worker process can compute it). ``rgb`` (H, W, 3) and ``radar`` (H, W, 2) uint8 at the
    dataset's size; boxes in its pixels."""

    rgb: np.ndarray
    radar: np.ndarray
    drive: str
    frame_index: int
    t_ns: int
    labels: FrameBoxes
    truth: FrameBoxes | None
    detections: dict[str, FrameBoxes]
    has_b: bool
    dropped: dict[str, int]

    def write(self, split_writer: Any, counter: LabelCounter) -> None:
        split_writer.add(self.rgb, self.radar, drive=self.drive, frame_index=self.frame_index, t_ns=self.t_ns,
                         labels=self.labels, truth=self.truth, detections=self.detections)
        counter.add(bx.area(self.labels.boxes_xyxy_px), self.labels.category_ids, self.labels.attributes["source"],
                    has_b=self.has_b, dropped=self.dropped)


def compute_frame(plan: _DrivePlan, pos: int, rig: Rig, crop: Crop, settings: LabelSettings,
                  timings: StageTimer) -> LabelledFrame:
    """Label the ``pos``-th used frame of ``plan`` (module docstring, step 3): nothing is written."""
    drive = plan.drive
    a, b = rig.camera_a.name, rig.camera_b.name
    i = int(plan.frames[pos])
    with timings.stage("read"):
        rgb_full = drive.frame(a, i)
        det_a = _detections(drive.detections(a), i)
        jb = int(plan.b_frames[pos])
        det_b = _detections(drive.detections(b), jb) if jb >= 0 else None
    with timings.stage("combine"):
        labels = combine_detections(rig, det_a, det_b, settings.combine)
        unthresholded = combine_detections(rig, det_a, det_b,
                                           dataclasses.replace(settings.combine, score_threshold=0.0))
        wide = wide_only(rig, det_a)
    with timings.stage("radar"):
        scans = drive.radar_scans()
        if scans.n_scans:
            s = int(plan.scan_of_frame[pos])
            rows = scans.rows_of_scan(s)
            radar = radar_channels(rig, scans.range_m[rows], scans.azimuth_rad[rows], plan.rr_compensated[rows],
                                   crop.transform, settings.radar)
        else:
            radar = radar_channels(rig, [], [], [], crop.transform, settings.radar)
    with timings.stage("crop"):
        rgb = crop_image(rgb_full, crop)
        dropped: dict[str, int] = {}
        label_boxes = _to_frame_boxes(labels, crop, settings, "labels_outside_crop", dropped)
        detections = {"wide": _to_frame_boxes(wide, crop, settings, "_wide", {}),
                      "combined": _to_frame_boxes(unthresholded, crop, settings, "_combined", {})}
        truth = _truth_boxes(drive, a, i, crop, settings) if plan.info["has_truth"] else None
    return LabelledFrame(rgb=rgb, radar=radar, drive=plan.name, frame_index=i,
                         t_ns=int(drive.camera_timestamps_ns(a)[i]), labels=label_boxes, truth=truth,
                         detections=detections, has_b=det_b is not None, dropped=dropped)


#: Plans a worker process keeps between chunks of the same drives: (path, settings) -> plan.
_PLAN_CACHE: dict[tuple[str, LabelSettings], _DrivePlan] = {}
_PLAN_CACHE_SIZE = 4


def _cached_plan(path: str, settings: LabelSettings) -> _DrivePlan:
    key = (path, settings)
    if key not in _PLAN_CACHE:
        while len(_PLAN_CACHE) >= _PLAN_CACHE_SIZE:
            _PLAN_CACHE.pop(next(iter(_PLAN_CACHE)))
        _PLAN_CACHE[key] = plan_drive(path, settings)
    return _PLAN_CACHE[key]


def label_chunk(path: str, settings: LabelSettings, positions: Sequence[int]
                ) -> tuple[list[LabelledFrame], dict[str, float]]:
    """A unit of labelling work (run in a worker process, or inline): the frames at ``positions`` of
    the drive at ``path``, and the seconds each stage took."""
    plan = _cached_plan(path, settings)
    rig = plan.drive.rig
    crop = Crop.for_rig(rig)
    timings = StageTimer(STAGES)
    frames = [compute_frame(plan, int(p), rig, crop, settings, timings) for p in positions]
    return frames, dict(timings.seconds)


def _check_distinct(paths: Sequence[Path]) -> None:
    """The same drive twice (the same folder, or a copy: the same manifest) would put one drive's
    frames into two splits; it is refused."""
    seen: dict[Path, Path] = {}
    manifests: dict[bytes, Path] = {}
    for p in paths:
        resolved = p.resolve()
        if resolved in seen:
            raise UserError(f"{p}: the same drive is given twice (as {seen[resolved]} too)")
        seen[resolved] = p
        try:
            manifest = (p / "manifest.json").read_bytes()
        except OSError:
            continue  # plan_drive says what is wrong with it
        if manifest in manifests:
            raise UserError(f"{p}: is a copy of drive {manifests[manifest]} (the same manifest); give each drive once")
        manifests[manifest] = p


def _chunks(plans: Sequence[_DrivePlan], split: str, size: int) -> list[tuple[_DrivePlan, list[int]]]:
    out = []
    for plan in plans:
        positions = [int(x) for x in plan.splits[split]]
        out += [(plan, positions[k:k + size]) for k in range(0, len(positions), size)]
    return out


#: Frames per unit of work handed to a worker process.
CHUNK_FRAMES = 16


def label_drives(drive_paths: Iterable[str | Path], out: str | Path, settings: LabelSettings | None = None, *,
                 force: bool = False, timings: StageTimer | None = None,
                 progress: Callable[[str, int, int], None] | None = None, engine: Engine | None = None
                 ) -> dict[str, Any]:
    """Label the drives into a dataset at ``out`` (module docstring); returns the manifest.

    ``force`` replaces an existing dataset at ``out``; ``timings`` collects seconds per stage
    (:data:`STAGES`: read, combine, radar, crop, write); ``progress(split, done, total)`` is called
    per frame. ``engine`` (an open :class:`rvd.engine.Engine`): frames are labelled in its worker
    processes, :data:`CHUNK_FRAMES` at a time, and written here in the same order, so the dataset
    is the same byte for byte. An error while labelling leaves no dataset (nor a partial one) behind.
    """
    settings = settings or LabelSettings()
    timings = timings if timings is not None else StageTimer(STAGES)
    paths = [Path(p) for p in drive_paths]
    if not paths:
        raise UserError("label: no drives given")
    _check_distinct(paths)
    plans = [plan_drive(p, settings) for p in paths]
    if len(plans) > 1:  # whole traffic to each split, so no test frame is a near-copy of a training frame
        identities = [p.info["traffic"] for p in plans]
        try:
            assignment = traffic_splits(identities, settings.split_fractions,
                                        allow_shared=settings.allow_shared_traffic)
        except SharedTrafficError as exc:
            raise UserError(f"{paths[0]}: {exc}; label drives of other seeds too, or give --allow-shared-traffic "
                            "(train and test then share that traffic; recorded in the manifest)") from None
        for plan, split in zip(plans, assignment, strict=True):
            plan.splits = {name: np.arange(plan.frames.size if name == split else 0, dtype=np.int64)
                           for name in SPLITS}
            plan.info["splits"] = {name: int(idx.size) for name, idx in plan.splits.items()}
    total = sum(int(p.frames.size) for p in plans)
    if total == 0:
        raise UserError(f"{paths[0]}: no frames to label: no camera A frame with an image and detections is within "
                        f"{settings.max_offset_ns / 1e6:g} ms of a radar scan")
    rig, crop = _check_rigs(plans)
    writer = DatasetWriter(out, width_px=crop.out_width_px, height_px=crop.out_height_px, force=force)
    image_area = crop.out_width_px * crop.out_height_px
    try:
        split_stats: dict[str, dict[str, Any]] = {}
        for split in SPLITS:
            n = sum(int(p.splits[split].size) for p in plans)
            counter = LabelCounter(image_area)
            with writer.split(split, n) as sw:
                done = 0
                for frames in _labelled(plans, split, rig, crop, settings, timings, engine):
                    for frame in frames:
                        with timings.stage("write"):
                            frame.write(sw, counter)
                        done += 1
                        if progress is not None:
                            progress(split, done, n)
            split_stats[split] = counter.as_dict()
        statistics = {"all": merge(split_stats.values()), **split_stats}
        settings_out = {
            **to_dict(settings),
            "range_rate_zero_value": 127,
            "range_rate_scale_per_mps": settings.radar.range_rate_scale,
            "crop_rows_px": [crop.top_px, crop.bottom_px], "downscale_factor": crop.factor,
            "camera_a_size_px": [rig.camera_a.image_size.width_px, rig.camera_a.image_size.height_px],
            "joint_region_box_px": [float(v) for v in rig.joint_region_box()],
            "camera_a_focal_px": [float(rig.camera_a.K[0, 0]), float(rig.camera_a.K[1, 1])],
        }
        # Each drive's path relative to the dataset, so a folder holding both moves or copies whole.
        drives = [{**p.info, "path": os.path.relpath(Path(p.info["path"]).resolve(), Path(out).resolve())}
                  for p in plans]
        seeds = [p.info["seed"] for p in plans]
        # card: README.md, the dataset card (rvd.dataset_card), written into the dataset before its manifest
        return writer.finish(statistics=statistics, settings=settings_out, drives=drives,
                             seed=seeds[0] if len(seeds) == 1 else None,
                             extra={"drive_seeds": seeds, "drive_paths": "relative",
                                    "split_rule": split_rule(plans, settings)}, card=True)
    except BaseException:  # an interrupted or failed labelling leaves nothing behind
        writer.abort()
        raise


def split_rule(plans: Sequence[_DrivePlan], settings: LabelSettings) -> dict[str, Any]:
    """How the frames were split, for the manifest: ``rule`` ("time": one drive, its frames in time order, so
    train and test share its traffic; "traffic": whole traffic groups to each split; "drive, shared traffic
    allowed"), and which splits hold each traffic."""
    held: dict[str, set[str]] = {}
    for p in plans:
        for split, idx in p.splits.items():
            if idx.size:
                held.setdefault(p.info["traffic"], set()).add(split)
    shared = sorted(t for t, s in held.items() if len(s) > 1)
    rule = "time" if len(plans) == 1 else "drive, shared traffic allowed" if shared else "traffic"
    return {"rule": rule, "traffic": {t: sorted(s, key=SPLITS.index) for t, s in sorted(held.items())},
            "shared": shared}


def _labelled(plans: Sequence[_DrivePlan], split: str, rig: Rig, crop: Crop, settings: LabelSettings,
              timings: StageTimer, engine: Engine | None) -> Iterator[list[LabelledFrame]]:
    """The split's frames, chunk by chunk in dataset order: here, or in the engine's workers."""
    if engine is None:
        for plan, positions in _chunks(plans, split, CHUNK_FRAMES):
            # Read, hash and decode the chunk's images in threads (here only: the engine's workers fill the cores).
            plan.drive.prefetch(rig.camera_a.name, plan.frames[positions])
            yield [compute_frame(plan, p, rig, crop, settings, timings) for p in positions]
        return
    units = [(f"{plan.name}:{positions[0]}", (str(plan.drive.path), settings, positions))
             for plan, positions in _chunks(plans, split, CHUNK_FRAMES)]
    for outcome in engine.map_ordered(label_chunk, units):
        if not outcome.ok:
            raise UserError(f"label: {outcome.error}")
        frames, seconds = outcome.value
        for stage, spent in seconds.items():
            timings.add(stage, spent)
        yield frames


def format_manifest_statistics(manifest: Mapping[str, Any]) -> str:
    """The manifest's label statistics as text (what ``rvd label`` prints), and which drives went to which split."""
    stats = manifest["statistics"]
    parts = [format_statistics(stats["all"], "labels (all splits)")]
    parts.append("splits: " + ", ".join(f"{s} {manifest['splits'][s]} frames / {stats[s]['labels']} labels"
                                        for s in SPLITS))
    parts.append(format_assignment(manifest))
    return "\n".join(parts)


def format_assignment(manifest: Mapping[str, Any]) -> str:
    """One line: the split rule and each split's drives with their traffic (first 8 hex digits)."""
    rule = manifest.get("split_rule", {}).get("rule", "?")
    by_split: dict[str, list[str]] = {s: [] for s in SPLITS}
    for d in manifest.get("drives", []):
        for s, n in d.get("splits", {}).items():
            if n:
                by_split[s].append(f"{d.get('name')} (traffic {str(d.get('traffic', '?'))[:8]})")
    shown = "; ".join(f"{s}: {', '.join(v) or '-'}" for s, v in by_split.items())
    note = ""
    if manifest.get("split_rule", {}).get("shared"):
        note = " (shared traffic allowed: train and test share traffic)"
    elif rule == "time":
        note = " (one drive: its frames in time order; train and test share its traffic)"
    return f"split by {rule}{note}: {shown}"
