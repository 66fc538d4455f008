"""The Drive: one recording on disk. Schema, writer and reader in one module (docs/architecture.md, The drive).

A drive is one directory, documented field by field in docs/drive-format.md::

    DRIVE/
      meta.json                     format "rvd-drive", version, software version, scenario as run, seed,
                                    sensors, what was rendered, the detector that made detections/
      calibration.json              rvd.calibration.rig_to_json(rig)
      cameras/<name>/timestamps_ns.npy   (F,) int64: every frame the camera took
      cameras/<name>/rendered.npy        (K,) int64: the frame indices that have an image, sorted
      cameras/<name>/frames/<i:06d>.npy.zst  lossless RGB frame i (rvd.frame_codec: Zstandard of its .npy)
      radar/scans.npz               flat target table with a scan index (RadarScans)
      egomotion.npz                 EgoMotion: the ego's velocity and yaw rate as visual odometry estimates it
      detections/<name>.npz         Detections of a 2D detector on camera <name>
      truth/ego_poses.npz           EgoPoses: true ego trajectory, world frame
      truth/cameras/<name>.npz      CameraTruth: per frame and visible actor, box, class, visibility, 3D box
      truth/radar.npz               RadarTruth: per radar target (same rows as radar/scans.npz) its source,
                                    its noise-free range, azimuth and range rate, and the returns merged into it
      truth/actors.npz              ActorTruth: every actor of the world at every traffic tick
      truth/static_world.npz        StaticWorldTruth: roadside objects (kind, pose, size, RCS), road, markings
      manifest.json                 written LAST: every other file with its size and sha256

Writing: :class:`DriveWriter` writes into ``DRIVE.partial/`` (each file to a temporary name, then
``os.replace``), writes the manifest last and only then renames the folder to ``DRIVE``. An interrupted
run leaves at most a ``.partial`` folder, which the next writer removes. (The mechanism is
:mod:`rvd.manifest`'s, shared with datasets and training runs.) Arrays go into ``.npz`` files
written with fixed zip timestamps (and no creation time anywhere), so the same content gives the same
bytes: the same scenario and seed give an identical drive, file for file.

Reading: :func:`open_drive` refuses a folder without a manifest (incomplete) and any file whose size
does not match the manifest; every non-image file is hashed on open, each frame file when it is read (one
read of the file: the bytes are hashed and decoded from the same buffer). A mismatch is a
:class:`~rvd.errors.DataError` naming the file. Matching hashes are not enough: the invariants the format
promises across files (timestamps strictly increasing, meta's counts equal to what is there, boxes inside
their image, at most ``max_targets`` targets per beam and each inside its beam; docs/drive-format.md,
"Invariants") are checked once per open, the cameras' on open and each table's when it is first read
(:func:`check_camera_files`, :func:`check_boxes_in_image`, :func:`check_radar_scans`), each failure a
DataError naming the file and the field. :meth:`Drive.frames` and :meth:`Drive.prefetch` read
frames ahead on worker threads, giving the same arrays and the same errors as :meth:`Drive.frame`.

Ragged per-frame and per-scan data are flat tables: one row per box or target and an index column
(``frame_index`` / ``scan_index``) that says which frame or scan the row belongs to, sorted by it.

``rvd`` reads drives as a real car would have recorded them; ``truth/`` is there for the harness's
evaluation and is never used by labelling or training.
"""

from __future__ import annotations

import io
import math
import os
import re
import zipfile
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import numpy as np

from rvd import __version__
from rvd.calibration import Rig, rig_from_json, rig_to_json
from rvd.errors import DataError
from rvd.frame_codec import FRAME_SUFFIX, frame_bytes, frame_rgb
from rvd.manifest import (
    MANIFEST,  # noqa: F401 - the drive's names of the shared mechanism, imported from here by others
    PARTIAL_SUFFIX,  # noqa: F401
    Folder,
    FolderKind,
    FolderWriter,
    is_complete,
    json_bytes,
    open_folder,
)

DRIVE_FORMAT = "rvd-drive"
DRIVE_VERSION = 4
#: What changed in each version, for the message that refuses a drive of another version.
VERSION_HISTORY: dict[int, str] = {
    1: "the first layout",
    2: "truth/ gained every actor at every tick, the static world, the radar's noise-free values and merges, "
       "and the cameras' contrast and perceivable flags",
    3: "truth/actors.npz and truth/ego_poses.npz carry tangent_mps, the velocities at the ticks' instants that "
       "the traffic's C1 (cubic Hermite) interpolation between ticks uses",
    4: "camera frames are Zstandard-compressed .npy files (frames/<i>.npy.zst, rvd.frame_codec) instead of PNGs: "
       "labelling decodes them about eight times faster",
}
#: The drive as a manifest-last folder (rvd.manifest): images are hashed when read, the rest on open.
DRIVE_KIND = FolderKind(DRIVE_FORMAT, DRIVE_VERSION, "drive", VERSION_HISTORY,
                        fix_old="record it again with this rvd (rvd simulate)", lazy_suffixes=(FRAME_SUFFIX,),
                        markers=("meta.json",))

#: The two detection classes (the paper labels vehicles and pedestrians/cyclists).
LABEL_CLASSES: dict[int, str] = {1: "vehicle", 2: "pedestrian_cyclist"}
VEHICLE, PEDESTRIAN_CYCLIST = 1, 2
#: The label class of each actor class.
LABEL_CLASS_OF_ACTOR: dict[str, int] = {
    "car": VEHICLE, "van": VEHICLE, "truck": VEHICLE, "bus": VEHICLE, "motorcycle": VEHICLE,
    "pedestrian": PEDESTRIAN_CYCLIST, "bicycle": PEDESTRIAN_CYCLIST,
}

#: Radar beams: ``beam`` column of :class:`RadarScans`.
BEAM_MEDIUM_RANGE, BEAM_LONG_RANGE = 0, 1
#: Where a radar target came from: ``source`` column of :class:`RadarTruth`.
SOURCE_ACTOR, SOURCE_CLUTTER, SOURCE_GHOST, SOURCE_FALSE_ALARM = 0, 1, 2, 3
RADAR_SOURCES: dict[int, str] = {SOURCE_ACTOR: "actor", SOURCE_CLUTTER: "clutter", SOURCE_GHOST: "ghost",
                                 SOURCE_FALSE_ALARM: "false_alarm"}

#: ``contrast`` and ``background_luma`` of a camera truth row whose box has no background beside it.
NOT_MEASURED = -1.0

# Zip entries get this date so that .npz bytes do not depend on when they were written.
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
_NAME = re.compile(r"^[a-z0-9][a-z0-9_]*$")
#: zlib level of the PNGs rvd writes (exports, plots, the renderer's files; drive frames are rvd.frame_codec's):
#: lossless either way; level 1 is several times faster than the default 3.
PNG_COMPRESSION = 1
#: How many frames :meth:`Drive.prefetch` and :meth:`Drive.frames` read ahead of the one in use (each held
#: decoded: 3.7 MB at 1280 x 960), on as many threads as that, at most one per usable core.
FRAME_READ_AHEAD = 2


# --------------------------------------------------------------------------------------------------
# Schema: frozen tables of arrays, validated and cast to their documented dtypes on construction.
# --------------------------------------------------------------------------------------------------

class _Table:
    """Base of the schema's tables. ``_COLUMNS`` maps field -> (dtype, trailing shape, length group).

    Fields of one length group share their first dimension. Subclasses are frozen dataclasses;
    ``__post_init__`` casts every field to its dtype (contiguous) and checks the shapes.
    """

    _COLUMNS: ClassVar[dict[str, tuple[Any, tuple[int, ...], str]]] = {}
    _FILE: ClassVar[str] = "table"

    def __post_init__(self) -> None:
        lengths: dict[str, tuple[str, int]] = {}
        for name, (dtype, tail, group) in self._COLUMNS.items():
            try:
                arr = np.ascontiguousarray(getattr(self, name), dtype=dtype)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{name}: cannot be read as {np.dtype(dtype).name}: {exc}") from None
            if arr.ndim != 1 + len(tail) or tuple(arr.shape[1:]) != tail:
                want = "(N" + "".join(f", {t}" for t in tail) + ")"
                raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
            if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
                raise ValueError(f"{name}: contains NaN or infinity")
            if group in lengths and lengths[group][1] != arr.shape[0]:
                other, n = lengths[group]
                raise ValueError(f"{name}: has {arr.shape[0]} rows but {other} has {n}")
            lengths.setdefault(group, (name, arr.shape[0]))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        self._check()

    def _check(self) -> None:
        """Further checks of a subclass (raise ValueError("field: reason"))."""

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in self._COLUMNS}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], *, source: str) -> Any:
        missing = [name for name in cls._COLUMNS if name not in arrays]
        if missing:
            raise DataError(f"{source}: missing array {missing[0]!r}")
        try:
            return cls(**{name: arrays[name] for name in cls._COLUMNS})
        except ValueError as exc:
            raise DataError(f"{source}: {exc}") from None

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(np.array_equal(a, b) for a, b in zip(self.arrays().values(), other.arrays().values(),
                                                        strict=True))

    __hash__ = None  # type: ignore[assignment]


def _check_sorted_index(index: np.ndarray, n: int, name: str, count_name: str) -> None:
    if index.size and (index.min() < 0 or index.max() >= n):
        raise ValueError(f"{name}: values must lie in [0, {n}) ({count_name} has {n} entries)")
    if index.size > 1 and np.any(np.diff(index) < 0):
        raise ValueError(f"{name}: rows must be sorted by {name}")


def _check_increasing(t_ns: np.ndarray, name: str = "t_ns") -> None:
    if t_ns.size > 1 and np.any(np.diff(t_ns) <= 0):
        raise ValueError(f"{name}: must be strictly increasing")


def _rows(index: np.ndarray, value: int) -> slice:
    """The slice of rows whose sorted ``index`` equals ``value``."""
    lo, hi = np.searchsorted(index, [value, value + 1])
    return slice(int(lo), int(hi))


@dataclass(frozen=True, eq=False)
class RadarScans(_Table):
    """Radar scans as a flat target table (M targets over S scans), radar frame (x forward, y left).

    ``t_ns`` (S,) int64, strictly increasing: each scan's timestamp on the radar's clock. Per target:
    ``scan_index`` (M,) int64 into ``t_ns``, sorted; ``beam`` (M,) int64, 0 medium range, 1 long range;
    ``range_m`` (M,) float32; ``azimuth_rad`` (M,) float32, positive to the left; ``range_rate_mps``
    (M,) float32, positive when the range grows, relative to the MOVING ego (not ego-motion
    compensated, as the sensor reports it); ``amplitude_db`` (M,) float32.
    """

    t_ns: np.ndarray
    scan_index: np.ndarray
    beam: np.ndarray
    range_m: np.ndarray
    azimuth_rad: np.ndarray
    range_rate_mps: np.ndarray
    amplitude_db: np.ndarray

    _COLUMNS: ClassVar = {
        "t_ns": (np.int64, (), "scans"),
        "scan_index": (np.int64, (), "targets"),
        "beam": (np.int64, (), "targets"),
        "range_m": (np.float32, (), "targets"),
        "azimuth_rad": (np.float32, (), "targets"),
        "range_rate_mps": (np.float32, (), "targets"),
        "amplitude_db": (np.float32, (), "targets"),
    }

    def _check(self) -> None:
        _check_increasing(self.t_ns)
        _check_sorted_index(self.scan_index, self.n_scans, "scan_index", "t_ns")
        if self.beam.size and not np.all(np.isin(self.beam, (BEAM_MEDIUM_RANGE, BEAM_LONG_RANGE))):
            raise ValueError("beam: must be 0 (medium range) or 1 (long range)")
        if self.range_m.size and self.range_m.min() < 0:
            raise ValueError("range_m: must be >= 0")

    @property
    def n_scans(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def n_targets(self) -> int:
        return int(self.scan_index.shape[0])

    def rows_of_scan(self, s: int) -> slice:
        """The rows (a slice) of scan ``s``."""
        return _rows(self.scan_index, s)


@dataclass(frozen=True, eq=False)
class EgoMotion(_Table):
    """Ego-motion estimates as a stereo visual odometry system gives them (not the truth).

    ``t_ns`` (E,) int64, strictly increasing; ``velocity_mps`` (E, 3) float64, ego frame
    (ISO 8855: x forward, y left, z up); ``yaw_rate_rad_s`` (E,) float64, counter-clockwise seen
    from above.
    """

    t_ns: np.ndarray
    velocity_mps: np.ndarray
    yaw_rate_rad_s: np.ndarray

    _COLUMNS: ClassVar = {
        "t_ns": (np.int64, (), "t"),
        "velocity_mps": (np.float64, (3,), "t"),
        "yaw_rate_rad_s": (np.float64, (), "t"),
    }

    def _check(self) -> None:
        _check_increasing(self.t_ns)


@dataclass(frozen=True, eq=False)
class EgoPoses(_Table):
    """The ego's true trajectory (truth/), world frame.

    ``t_ns`` (T,) int64, strictly increasing; ``pose`` (T, 4) float64 x_m, y_m, z_m, yaw_rad of the
    footprint centre (yaw counter-clockwise from world x); ``velocity_mps`` (T, 3) float64, world
    frame; ``yaw_rate_rad_s`` (T,) float64; ``tangent_mps`` (T, 3) float64, the velocity at the tick's
    instant with which the pose between ticks is interpolated (docs/drive-format.md, "Between ticks").
    """

    t_ns: np.ndarray
    pose: np.ndarray
    velocity_mps: np.ndarray
    yaw_rate_rad_s: np.ndarray
    tangent_mps: np.ndarray

    _COLUMNS: ClassVar = {
        "t_ns": (np.int64, (), "t"),
        "pose": (np.float64, (4,), "t"),
        "velocity_mps": (np.float64, (3,), "t"),
        "yaw_rate_rad_s": (np.float64, (), "t"),
        "tangent_mps": (np.float64, (3,), "t"),
    }

    def _check(self) -> None:
        _check_increasing(self.t_ns)


class FrameDetections(NamedTuple):
    """The detections of one frame: (n, 4) float32 boxes, (n,) float32, (n,) int64, (n,) float32."""

    boxes_xyxy_px: np.ndarray
    p_object: np.ndarray
    class_id: np.ndarray
    p_class_given_object: np.ndarray


@dataclass(frozen=True, eq=False)
class Detections(_Table):
    """A 2D detector's output on one camera, as a flat table.

    ``frames`` (K,) int64, strictly increasing: the frame indices the detector ran on (a frame in
    ``frames`` with no rows had no detections; a frame not in it was not looked at). Per box:
    ``frame_index`` (M,) int64, sorted, each in ``frames``; ``boxes_xyxy_px`` (M, 4) float32,
    ``x1, y1, x2, y2`` pixels of that camera's image, ``0 <= x1 < x2 <= W``; ``p_object`` (M,)
    float32 in [0, 1], P(O); ``class_id`` (M,) int64, 1 vehicle or 2 pedestrian/cyclist (the most
    likely class); ``p_class_given_object`` (M,) float32 in [0, 1], P(C|O) of that class.
    """

    frames: np.ndarray
    frame_index: np.ndarray
    boxes_xyxy_px: np.ndarray
    p_object: np.ndarray
    class_id: np.ndarray
    p_class_given_object: np.ndarray

    _COLUMNS: ClassVar = {
        "frames": (np.int64, (), "frames"),
        "frame_index": (np.int64, (), "rows"),
        "boxes_xyxy_px": (np.float32, (4,), "rows"),
        "p_object": (np.float32, (), "rows"),
        "class_id": (np.int64, (), "rows"),
        "p_class_given_object": (np.float32, (), "rows"),
    }

    def _check(self) -> None:
        _check_increasing(self.frames, "frames")
        _check_rows_in_frames(self.frame_index, self.frames)
        _check_boxes(self.boxes_xyxy_px)
        _check_classes(self.class_id)
        for name in ("p_object", "p_class_given_object"):
            p = getattr(self, name)
            if p.size and (p.min() < 0 or p.max() > 1):
                raise ValueError(f"{name}: must lie in [0, 1]")

    def for_frame(self, i: int) -> FrameDetections:
        """The detections of frame ``i`` (empty arrays when there were none)."""
        r = _rows(self.frame_index, i)
        return FrameDetections(self.boxes_xyxy_px[r], self.p_object[r], self.class_id[r],
                               self.p_class_given_object[r])

    @property
    def scores(self) -> np.ndarray:
        """P(O) * P(C|O) per row (M,) float32: the score of the box's class."""
        return self.p_object * self.p_class_given_object


@dataclass(frozen=True, eq=False)
class CameraTruth(_Table):
    """What each camera frame truly shows (truth/): one row per actor visible in a frame.

    ``frames`` (K,) int64, strictly increasing: the frames truth was computed for (the rendered
    ones). Per row: ``frame_index`` (M,) int64, sorted; ``actor_id`` (M,) int64 (stable over the
    drive, as in the traffic run; negative for parked vehicles of the static world);
    ``actor_class`` (M,) int64 index into meta's ``truth.actor_classes``; ``class_id`` (M,) int64
    label class (1 vehicle, 2 pedestrian/cyclist); ``boxes_xyxy_px`` (M, 4) float32, the tight box
    of the actor's VISIBLE pixels; ``visibility`` (M,) float32 in [0, 1], visible pixels over the
    pixels the actor would cover inside the image if nothing occluded it; ``visible_px`` (M,) int64;
    ``truncation`` (M,) float32 in [0, 1], the share of the projected 3D box's bounding rectangle
    outside the image; ``center_cam_m`` (M, 3) float64, the 3D box centre in the camera frame
    (OpenCV: x right, y down, z forward); ``size_m`` (M, 3) float64 length, width, height;
    ``yaw_ego_rad`` (M,) float64 the actor's heading in the ego frame (counter-clockwise seen from
    above, 0 = the ego's heading; the box's up axis is world z); ``range_m`` (M,) float64, distance
    from the camera centre to the box centre; ``contrast`` (M,) float32 >= 0, the actor's contrast
    against its local background in the recorded image (after haze, light and noise; docs/cameras.md),
    and ``background_luma`` (M,) float32 in [0, 1] that background's luma, both :data:`NOT_MEASURED`
    (-1) where no background pixel lies beside the box; ``perceivable`` (M,) bool, whether a person
    could see it there (the documented rule on contrast, size and noise). Objects that are not
    perceivable stay in the truth, marked.
    """

    frames: np.ndarray
    frame_index: np.ndarray
    actor_id: np.ndarray
    actor_class: np.ndarray
    class_id: np.ndarray
    boxes_xyxy_px: np.ndarray
    visibility: np.ndarray
    visible_px: np.ndarray
    truncation: np.ndarray
    center_cam_m: np.ndarray
    size_m: np.ndarray
    yaw_ego_rad: np.ndarray
    range_m: np.ndarray
    contrast: np.ndarray
    background_luma: np.ndarray
    perceivable: np.ndarray

    _COLUMNS: ClassVar = {
        "frames": (np.int64, (), "frames"),
        "frame_index": (np.int64, (), "rows"),
        "actor_id": (np.int64, (), "rows"),
        "actor_class": (np.int64, (), "rows"),
        "class_id": (np.int64, (), "rows"),
        "boxes_xyxy_px": (np.float32, (4,), "rows"),
        "visibility": (np.float32, (), "rows"),
        "visible_px": (np.int64, (), "rows"),
        "truncation": (np.float32, (), "rows"),
        "center_cam_m": (np.float64, (3,), "rows"),
        "size_m": (np.float64, (3,), "rows"),
        "yaw_ego_rad": (np.float64, (), "rows"),
        "range_m": (np.float64, (), "rows"),
        "contrast": (np.float32, (), "rows"),
        "background_luma": (np.float32, (), "rows"),
        "perceivable": (np.bool_, (), "rows"),
    }

    def _check(self) -> None:
        _check_increasing(self.frames, "frames")
        _check_rows_in_frames(self.frame_index, self.frames)
        _check_boxes(self.boxes_xyxy_px)
        _check_classes(self.class_id)
        for name in ("visibility", "truncation"):
            p = getattr(self, name)
            if p.size and (p.min() < 0 or p.max() > 1):
                raise ValueError(f"{name}: must lie in [0, 1]")
        for name in ("contrast", "background_luma"):
            v = getattr(self, name)
            if v.size and np.any((v < 0) & (v != NOT_MEASURED)):
                raise ValueError(f"{name}: must be >= 0, or {NOT_MEASURED:g} (not measured)")
        if self.background_luma.size and self.background_luma.max() > 1:
            raise ValueError("background_luma: must lie in [0, 1]")

    def rows_of_frame(self, i: int) -> slice:
        return _rows(self.frame_index, i)

    def for_frame(self, i: int) -> dict[str, np.ndarray]:
        """The rows of frame ``i`` as a dict of arrays (every column but ``frames``)."""
        r = self.rows_of_frame(i)
        return {name: getattr(self, name)[r] for name in self._COLUMNS if name != "frames"}


@dataclass(frozen=True, eq=False)
class RadarTruth(_Table):
    """The truth of every radar target (truth/): rows align with :class:`RadarScans`' rows (M targets).

    Per target: ``source`` (M,) int64: 0 actor, 1 clutter (a static roadside object), 2 multipath
    ghost, 3 false alarm (RADAR_SOURCES); ``source_actor_id`` (M,) int64, the actor a target came
    from (for a ghost: the actor whose reflection it is), -1 when none; ``source_object`` (M,) int64,
    for clutter the row of the static object in :class:`StaticWorldTruth`, else -1;
    ``true_range_m``, ``true_azimuth_rad``, ``true_range_rate_mps`` (M,) float64: the noise-free
    values of the target's own return, radar frame, before merging and noise (a false alarm's are
    what it reports).

    Returns merged into a reported target (J of them, the radar could not resolve them from it):
    ``merged_row`` (J,) int64, sorted, the target row (into the M rows) each merged into;
    ``merged_source`` (J,) int64, ``merged_actor_id`` (J,) int64 and ``merged_object`` (J,) int64
    coded as the per-target columns; ``merged_true_range_m``, ``merged_true_azimuth_rad``,
    ``merged_true_range_rate_mps`` (J,) float64, their own noise-free values.
    """

    source: np.ndarray
    source_actor_id: np.ndarray
    source_object: np.ndarray
    true_range_m: np.ndarray
    true_azimuth_rad: np.ndarray
    true_range_rate_mps: np.ndarray
    merged_row: np.ndarray
    merged_source: np.ndarray
    merged_actor_id: np.ndarray
    merged_object: np.ndarray
    merged_true_range_m: np.ndarray
    merged_true_azimuth_rad: np.ndarray
    merged_true_range_rate_mps: np.ndarray

    _COLUMNS: ClassVar = {
        "source": (np.int64, (), "targets"),
        "source_actor_id": (np.int64, (), "targets"),
        "source_object": (np.int64, (), "targets"),
        "true_range_m": (np.float64, (), "targets"),
        "true_azimuth_rad": (np.float64, (), "targets"),
        "true_range_rate_mps": (np.float64, (), "targets"),
        "merged_row": (np.int64, (), "merged"),
        "merged_source": (np.int64, (), "merged"),
        "merged_actor_id": (np.int64, (), "merged"),
        "merged_object": (np.int64, (), "merged"),
        "merged_true_range_m": (np.float64, (), "merged"),
        "merged_true_azimuth_rad": (np.float64, (), "merged"),
        "merged_true_range_rate_mps": (np.float64, (), "merged"),
    }

    def _check(self) -> None:
        for names in (("source", "source_actor_id", "source_object"),
                      ("merged_source", "merged_actor_id", "merged_object")):
            source, actor, obj = (getattr(self, n) for n in names)
            if source.size and not np.all(np.isin(source, tuple(RADAR_SOURCES))):
                raise ValueError(f"{names[0]}: must be one of 0 actor, 1 clutter, 2 ghost, 3 false alarm")
            if np.any((source == SOURCE_ACTOR) & (actor < 0)):
                raise ValueError(f"{names[1]}: a target from an actor needs its actor id (>= 0)")
            if np.any((source == SOURCE_CLUTTER) & (obj < 0)):
                raise ValueError(f"{names[2]}: clutter needs the row of its static object (>= 0)")
        n = self.source.shape[0]
        _check_sorted_index(self.merged_row, n, "merged_row", "source")
        if self.true_range_m.size and self.true_range_m.min() < 0:
            raise ValueError("true_range_m: must be >= 0")

    @property
    def n_targets(self) -> int:
        return int(self.source.shape[0])

    def merged_into(self, row: int) -> slice:
        """The merged-return rows (a slice of the ``merged_*`` columns) of target ``row``."""
        return _rows(self.merged_row, row)


@dataclass(frozen=True, eq=False)
class ActorTruth(_Table):
    """Every actor of the world at every traffic tick (truth/actors.npz), world frame; the ego is in
    :class:`EgoPoses`.

    ``t_ns`` (T,) int64, strictly increasing: the traffic ticks. Per actor (N): ``actor_id`` (N,)
    int64, increasing (the ids camera and radar truth use); ``actor_class`` (N,) int64 index into
    meta's ``truth.actor_classes``; ``size_m`` (N, 3) float64 length, width, height. One row per tick
    at which an actor is in the world (R rows, sorted by tick, then actor): ``tick_index`` (R,) int64
    into ``t_ns``; ``actor_index`` (R,) int64 into the per-actor columns; ``pose`` (R, 4) float64
    x_m, y_m, z_m, yaw_rad of the footprint centre (yaw counter-clockwise from world x);
    ``velocity_mps`` (R, 3) float64; ``yaw_rate_rad_s`` (R,) float64; ``tangent_mps`` (R, 3) float64,
    the velocity at the tick's instant with which the pose between ticks is interpolated
    (docs/drive-format.md, "Between ticks").
    """

    t_ns: np.ndarray
    actor_id: np.ndarray
    actor_class: np.ndarray
    size_m: np.ndarray
    tick_index: np.ndarray
    actor_index: np.ndarray
    pose: np.ndarray
    velocity_mps: np.ndarray
    yaw_rate_rad_s: np.ndarray
    tangent_mps: np.ndarray

    _COLUMNS: ClassVar = {
        "t_ns": (np.int64, (), "ticks"),
        "actor_id": (np.int64, (), "actors"),
        "actor_class": (np.int64, (), "actors"),
        "size_m": (np.float64, (3,), "actors"),
        "tick_index": (np.int64, (), "rows"),
        "actor_index": (np.int64, (), "rows"),
        "pose": (np.float64, (4,), "rows"),
        "velocity_mps": (np.float64, (3,), "rows"),
        "yaw_rate_rad_s": (np.float64, (), "rows"),
        "tangent_mps": (np.float64, (3,), "rows"),
    }

    def _check(self) -> None:
        _check_increasing(self.t_ns)
        _check_increasing(self.actor_id, "actor_id")
        _check_sorted_index(self.tick_index, self.t_ns.shape[0], "tick_index", "t_ns")
        n = self.actor_id.shape[0]
        if self.actor_index.size and (self.actor_index.min() < 0 or self.actor_index.max() >= n):
            raise ValueError(f"actor_index: values must lie in [0, {n}) (actor_id has {n} entries)")
        key = self.tick_index * max(n, 1) + self.actor_index
        if key.size > 1 and np.any(np.diff(key) <= 0):
            raise ValueError("actor_index: rows must be sorted by tick, then actor, each actor once per tick")
        if np.any(self.size_m <= 0):
            raise ValueError("size_m: must be > 0")

    def at_tick(self, k: int) -> dict[str, np.ndarray]:
        """The actors in the world at tick ``k``: ``actor_id``, ``actor_class``, ``size_m``, ``pose``,
        ``velocity_mps``, ``yaw_rate_rad_s``, one row each."""
        r = _rows(self.tick_index, k)
        a = self.actor_index[r]
        return {"actor_id": self.actor_id[a], "actor_class": self.actor_class[a], "size_m": self.size_m[a],
                "pose": self.pose[r], "velocity_mps": self.velocity_mps[r], "yaw_rate_rad_s": self.yaw_rate_rad_s[r]}

    def track(self, actor_id: int) -> dict[str, np.ndarray]:
        """One actor over the drive: ``t_ns`` (the ticks it is in the world), ``pose``, ``velocity_mps``,
        ``yaw_rate_rad_s``, ``tangent_mps``. A KeyError for an unknown id."""
        j = int(np.searchsorted(self.actor_id, actor_id))
        if j >= self.actor_id.shape[0] or self.actor_id[j] != actor_id:
            raise KeyError(f"actor_id: no actor {actor_id} in the drive")
        rows = np.flatnonzero(self.actor_index == j)
        return {"t_ns": self.t_ns[self.tick_index[rows]], "pose": self.pose[rows],
                "velocity_mps": self.velocity_mps[rows], "yaw_rate_rad_s": self.yaw_rate_rad_s[rows],
                "tangent_mps": self.tangent_mps[rows]}


@dataclass(frozen=True, eq=False)
class StaticWorldTruth(_Table):
    """What does not move (truth/static_world.npz), world frame, metres.

    Roadside objects (K; a clutter target's ``source_object`` is a row here): ``kind`` (K,) int64
    index into meta's ``truth.roadside_kinds``; ``pose`` (K, 4) float64 x, y, z, yaw of the
    footprint centre; ``size_m`` (K, 3) float64 length (along yaw), width, height; ``rcs_dbsm``
    (K,) float64, the radar cross-section the radar model gives it (mean over its scatterers).
    Road surface and sidewalks as polygons, lane markings as polylines, each a flat point table:
    ``road_polygon`` (P,) int64 sorted polygon number of each point ``road_points_m`` (P, 3);
    ``sidewalk_polygon`` (Q,), ``sidewalk_points_m`` (Q, 3); ``marking_line`` (L,), ``marking_points_m``
    (L, 3), and per marking ``marking_width_m`` (B,) float64 and ``marking_dashed`` (B,) bool.
    """

    kind: np.ndarray
    pose: np.ndarray
    size_m: np.ndarray
    rcs_dbsm: np.ndarray
    road_polygon: np.ndarray
    road_points_m: np.ndarray
    sidewalk_polygon: np.ndarray
    sidewalk_points_m: np.ndarray
    marking_line: np.ndarray
    marking_points_m: np.ndarray
    marking_width_m: np.ndarray
    marking_dashed: np.ndarray

    _COLUMNS: ClassVar = {
        "kind": (np.int64, (), "objects"),
        "pose": (np.float64, (4,), "objects"),
        "size_m": (np.float64, (3,), "objects"),
        "rcs_dbsm": (np.float64, (), "objects"),
        "road_polygon": (np.int64, (), "road"),
        "road_points_m": (np.float64, (3,), "road"),
        "sidewalk_polygon": (np.int64, (), "sidewalk"),
        "sidewalk_points_m": (np.float64, (3,), "sidewalk"),
        "marking_line": (np.int64, (), "marking_points"),
        "marking_points_m": (np.float64, (3,), "marking_points"),
        "marking_width_m": (np.float64, (), "markings"),
        "marking_dashed": (np.bool_, (), "markings"),
    }

    def _check(self) -> None:
        if self.kind.size and self.kind.min() < 0:
            raise ValueError("kind: must be >= 0")
        if np.any(self.size_m <= 0):
            raise ValueError("size_m: must be > 0")
        for index in ("road_polygon", "sidewalk_polygon", "marking_line"):
            values = getattr(self, index)
            if values.size > 1 and np.any(np.diff(values) < 0):
                raise ValueError(f"{index}: rows must be sorted by {index}")
        n = self.marking_width_m.shape[0]
        if self.marking_line.size and self.marking_line.max() >= n:
            raise ValueError(f"marking_line: values must lie in [0, {n}) (marking_width_m has {n} entries)")

    @property
    def n_objects(self) -> int:
        return int(self.kind.shape[0])

    def polygons(self, which: str = "road") -> list[np.ndarray]:
        """The ``"road"`` or ``"sidewalk"`` polygons, each (M, 3)."""
        index, points = getattr(self, f"{which}_polygon"), getattr(self, f"{which}_points_m")
        return _split(index, points)

    def markings(self) -> list[tuple[np.ndarray, float, bool]]:
        """Each lane marking as (points (M, 3), width_m, dashed)."""
        lines = _split(self.marking_line, self.marking_points_m, self.marking_width_m.shape[0])
        return [(p, float(w), bool(dsh)) for p, w, dsh in zip(lines, self.marking_width_m, self.marking_dashed,
                                                             strict=True)]


def _split(index: np.ndarray, points: np.ndarray, n: int | None = None) -> list[np.ndarray]:
    n = (int(index.max()) + 1 if index.size else 0) if n is None else n
    bounds = np.searchsorted(index, np.arange(n + 1))
    return [points[bounds[i]:bounds[i + 1]] for i in range(n)]


def _check_rows_in_frames(frame_index: np.ndarray, frames: np.ndarray) -> None:
    if frame_index.size > 1 and np.any(np.diff(frame_index) < 0):
        raise ValueError("frame_index: rows must be sorted by frame_index")
    if frame_index.size:
        pos = np.searchsorted(frames, frame_index)
        if np.any(pos >= frames.size) or np.any(frames[np.minimum(pos, frames.size - 1)] != frame_index):
            raise ValueError("frame_index: every row's frame must be listed in frames")


def _check_boxes(boxes: np.ndarray) -> None:
    if boxes.size and (np.any(boxes[:, 2] <= boxes[:, 0]) or np.any(boxes[:, 3] <= boxes[:, 1])):
        raise ValueError("boxes_xyxy_px: every box needs x1 < x2 and y1 < y2")
    if boxes.size and (boxes[:, :2].min() < 0):
        raise ValueError("boxes_xyxy_px: boxes must lie inside the image (x1, y1 >= 0)")


def _check_classes(class_id: np.ndarray) -> None:
    if class_id.size and not np.all(np.isin(class_id, tuple(LABEL_CLASSES))):
        raise ValueError("class_id: must be 1 (vehicle) or 2 (pedestrian/cyclist)")


# --------------------------------------------------------------------------------------------------
# Bytes: deterministic encodings.
# --------------------------------------------------------------------------------------------------

def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """An ``.npz`` (uncompressed zip of ``.npy``) whose bytes depend only on the arrays.

    ``np.savez`` stamps each zip entry with the current time; here every entry gets 1980-01-01.
    Entries are written in sorted name order. ``np.load`` reads the result.
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            arr_buf = io.BytesIO()
            np.lib.format.write_array(arr_buf, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_STORED
            info.create_system = 3
            info.external_attr = 0o644 << 16
            zf.writestr(info, arr_buf.getvalue())
    return buf.getvalue()


def npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def png_bytes(rgb: np.ndarray, compression: int = PNG_COMPRESSION) -> bytes:
    """Lossless PNG of an (H, W, 3) uint8 RGB image (stored as RGB; OpenCV's BGR order is undone).

    The one PNG encoder of the project: exports, the renderer's files, plots and figures.
    ``compression`` is the zlib level (0-9); every level is lossless. Each row is filtered with PNG's Sub
    filter (where OpenCV offers the choice, >= 4.11) and deflated with zlib's RLE strategy: on a rendered
    1280 x 960 frame at level 1, 47 ms and 1.88 MB against 92 ms and 2.11 MB for OpenCV's default
    (adaptive filters, default strategy; one core, 2026-12-22).
    """
    # OpenCV loads only when an image is encoded, decoded or drawn (a heavy import).
    import cv2

    img = np.asarray(rgb)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"rgb: expected (H, W, 3) uint8, got {img.shape} {img.dtype}")
    if not 0 <= int(compression) <= 9:
        raise ValueError(f"compression: must be a zlib level in [0, 9], got {compression}")
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(compression), cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    if hasattr(cv2, "IMWRITE_PNG_FILTER"):
        params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
    ok, enc = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]), params)
    if not ok:
        raise RuntimeError("cv2.imencode failed to encode a PNG")
    return enc.tobytes()


def png_rgb(data: bytes | bytearray | memoryview, *, source: str | Path = "<png>") -> np.ndarray:
    """The (H, W, 3) uint8 RGB image of PNG bytes (the inverse of :func:`png_bytes`); a DataError naming
    ``source`` when they are not an image.

    The result is a fresh, writeable, C-contiguous array. OpenCV decodes straight into RGB order
    (``IMREAD_COLOR_RGB``, OpenCV >= 4.10); an older OpenCV decodes BGR and swaps the channels with
    ``cvtColor``. Either way no strided copy is made: reversing the channel axis with numpy and making
    it contiguous cost a third as much as the decode itself (1280 x 960).
    """
    # OpenCV loads only when an image is encoded, decoded or drawn (a heavy import).
    import cv2

    rgb_flag = getattr(cv2, "IMREAD_COLOR_RGB", None)
    buf = np.frombuffer(data, dtype=np.uint8)
    try:
        # OpenCV asserts (a cv2.error) on an empty buffer and returns None for anything else it cannot read.
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR if rgb_flag is None else rgb_flag) if buf.size else None
    except cv2.error:
        img = None
    if img is None:
        raise DataError(f"{source}: not a valid PNG")
    if rgb_flag is None:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def frame_path(camera: str, index: int) -> str:
    """The drive-relative path of camera ``camera``'s frame ``index``."""
    return f"cameras/{camera}/frames/{index:06d}{FRAME_SUFFIX}"


# --------------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------------

def is_complete_drive(path: str | Path) -> bool:
    """Whether ``path`` is a folder holding a drive manifest (it may still be corrupt)."""
    return is_complete(path)


class DriveWriter:
    """Writes one drive. Use as a context manager; :meth:`close` finishes it.

    ``DriveWriter(path, force=False)``: an existing drive at ``path`` is a :class:`UserError` unless
    ``force`` (then it is replaced when the new one is complete; a folder that is not a drive is never
    replaced). Files go into ``path.partial/``; a stale one from an interrupted run is removed.
    Leaving the ``with`` block by an exception removes the partial folder, and nothing is at ``path``
    unless a complete drive was there before.

    Required before :meth:`close`: :meth:`write_meta`, :meth:`write_calibration` and, for every
    camera of the rig, :meth:`write_camera_timestamps`. Everything else is optional.
    """

    def __init__(self, path: str | Path, *, force: bool = False) -> None:
        self._folder = FolderWriter(path, DRIVE_KIND, force=force)
        self.path = self._folder.path
        self.partial = self._folder.partial
        self.force = force
        self._rig: Rig | None = None
        self._timestamps: dict[str, int] = {}
        self._rendered: dict[str, list[int]] = {}

    # -- context manager --------------------------------------------------------------------------
    def __enter__(self) -> DriveWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is not None:
            self.abort()
        elif not self._folder.closed:
            self.close()

    def abort(self) -> None:
        """Remove everything written; the drive at ``path`` (if any) is untouched."""
        self._folder.abort()

    # -- files ------------------------------------------------------------------------------------
    def _put(self, relpath: str, data: bytes) -> None:
        if self._folder.closed:
            raise RuntimeError("DriveWriter: already closed")
        self._folder.put(relpath, data)

    def write_meta(self, meta: Mapping[str, Any]) -> None:
        """``meta.json``: the given mapping plus ``format``, ``version`` and ``software_version``.

        It should hold the scenario as run, the seed, the sensors and what was rendered
        (docs/drive-format.md); it must not hold a creation time (drives are reproducible).
        """
        data = {**meta, "format": DRIVE_FORMAT, "version": DRIVE_VERSION, "software_version": __version__}
        self._put("meta.json", json_bytes(data))

    def write_calibration(self, rig: Rig) -> None:
        self._rig = rig
        self._put("calibration.json", (rig_to_json(rig) + "\n").encode())

    def _camera(self, name: str) -> None:
        if not _NAME.match(name):
            raise ValueError(f"camera: invalid camera name {name!r}")
        if self._rig is not None:
            self._rig.camera(name)  # KeyError for a camera the rig does not have

    def write_camera_timestamps(self, name: str, t_ns: np.ndarray) -> None:
        """Every frame camera ``name`` took: (F,) int64 ns, strictly increasing."""
        self._camera(name)
        t = np.ascontiguousarray(t_ns, dtype=np.int64)
        if t.ndim != 1:
            raise ValueError(f"t_ns: expected shape (F,), got {t.shape}")
        _check_increasing(t)
        self._timestamps[name] = int(t.size)
        self._put(f"cameras/{name}/timestamps_ns.npy", npy_bytes(t))

    def write_frame(self, name: str, index: int, rgb: np.ndarray) -> None:
        """Frame ``index`` of camera ``name``: (H, W, 3) uint8 RGB, stored losslessly
        (:func:`rvd.frame_codec.frame_bytes`)."""
        self._camera(name)
        img = np.asarray(rgb)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"rgb: expected (H, W, 3) uint8, got {img.shape} {img.dtype}")
        if self._rig is not None:
            size = self._rig.camera(name).image_size
            if img.shape[:2] != (size.height_px, size.width_px):
                raise ValueError(f"rgb: {name} images are {size.height_px}x{size.width_px}, got {img.shape[:2]}")
        self.write_frame_file(name, index, frame_bytes(img))

    def write_frame_file(self, name: str, index: int, data: bytes) -> None:
        """Frame ``index`` of camera ``name`` as an already-encoded frame file (:func:`rvd.frame_codec.frame_bytes`,
        e.g. from an encoder thread)."""
        self._camera(name)
        if index < 0:
            raise ValueError(f"index: must be >= 0, got {index}")
        self._put(frame_path(name, index), data)
        self._rendered.setdefault(name, []).append(int(index))

    def write_radar(self, scans: RadarScans) -> None:
        self._put("radar/scans.npz", npz_bytes(scans.arrays()))

    def write_egomotion(self, egomotion: EgoMotion) -> None:
        self._put("egomotion.npz", npz_bytes(egomotion.arrays()))

    def write_detections(self, name: str, detections: Detections) -> None:
        self._camera(name)
        self._put(f"detections/{name}.npz", npz_bytes(detections.arrays()))

    def write_truth_ego_poses(self, poses: EgoPoses) -> None:
        self._put("truth/ego_poses.npz", npz_bytes(poses.arrays()))

    def write_truth_camera(self, name: str, truth: CameraTruth) -> None:
        self._camera(name)
        self._put(f"truth/cameras/{name}.npz", npz_bytes(truth.arrays()))

    def write_truth_radar(self, truth: RadarTruth) -> None:
        self._put("truth/radar.npz", npz_bytes(truth.arrays()))

    def write_truth_actors(self, actors: ActorTruth) -> None:
        self._put("truth/actors.npz", npz_bytes(actors.arrays()))

    def write_truth_static_world(self, world: StaticWorldTruth) -> None:
        self._put("truth/static_world.npz", npz_bytes(world.arrays()))

    # -- finish -----------------------------------------------------------------------------------
    def close(self) -> Path:
        """Write the rendered-frame lists and the manifest, then move the drive into place."""
        if self._folder.closed:
            raise RuntimeError("DriveWriter: already closed")
        for required in ("meta.json", "calibration.json"):
            if required not in self._folder.files:
                raise ValueError(f"{required}: was not written")
        assert self._rig is not None
        for cam in self._rig.cameras:
            if cam.name not in self._timestamps:
                raise ValueError(f"cameras/{cam.name}/timestamps_ns.npy: was not written")
        for name, n in self._timestamps.items():
            rendered = np.array(sorted(set(self._rendered.get(name, []))), dtype=np.int64)
            if rendered.size and rendered[-1] >= n:
                raise ValueError(f"cameras/{name}: frame {rendered[-1]} written but only {n} timestamps")
            self._put(f"cameras/{name}/rendered.npy", npy_bytes(rendered))
        self._folder.close()
        return self.path


# --------------------------------------------------------------------------------------------------
# Invariants the format promises (docs/drive-format.md, "Invariants"). The reader checks them once per
# open: the cameras' when the drive is opened, each table's when it is first read (tables are cached).
# --------------------------------------------------------------------------------------------------

#: Targets per beam and scan when meta does not give the beam's ``max_targets`` (the ESR 2.5's 64, paper III).
MAX_TARGETS_PER_BEAM = 64
#: A beam's half field of view when meta does not give it: the radar looks forward.
MAX_HALF_FOV_DEG = 90.0
#: The name of each ``beam`` code in meta's ``sensors.radar.settings``.
BEAM_NAMES: dict[int, str] = {BEAM_MEDIUM_RANGE: "medium", BEAM_LONG_RANGE: "long"}


def meta_value(meta: Mapping[str, Any], key: str, source: str | Path) -> Any:
    """meta's value at the dotted ``key`` (``"sensors.cameras.camera_a.n_frames"``), None where meta does not
    have it; a DataError naming ``source`` and the key when something on the way is not a table."""
    value: Any = meta
    parts = key.split(".")
    for i, part in enumerate(parts):
        if not isinstance(value, Mapping):
            raise DataError(f"{source}: {'.'.join(parts[:i])}: expected a table, got {type(value).__name__}")
        if part not in value:
            return None
        value = value[part]
    return value


def _meta_number(meta: Mapping[str, Any], key: str, source: str | Path, *, count: bool = False) -> Any:
    """A number of meta (``count``: an integer >= 0, else a finite number > 0), None where meta does not say;
    a DataError naming ``source`` and the key for anything else (a string, a boolean, NaN)."""
    value = meta_value(meta, key, source)
    if value is None:
        return None
    number = not isinstance(value, bool) and isinstance(value, int if count else int | float)
    if not number or not math.isfinite(value) or (value < 0 if count else value <= 0):
        kind = "a count (an integer >= 0)" if count else "a number > 0"
        raise DataError(f"{source}: {key}: expected {kind}, got {value!r}")
    return value


def _check_index_array(a: np.ndarray, source: str | Path, field: str) -> None:
    if a.ndim != 1 or a.dtype != np.int64:
        raise DataError(f"{source}: {field}: expected a (N,) int64 array, got shape {a.shape} {a.dtype}")


def _check_strictly_increasing(a: np.ndarray, source: str | Path, field: str, what: str) -> None:
    """Refuse the first entry of ``a`` (N,) that does not exceed the one before, naming it."""
    bad = np.flatnonzero(np.diff(a) <= 0) if a.size > 1 else np.zeros(0, np.int64)
    if bad.size:
        k = int(bad[0]) + 1
        raise DataError(f"{source}: {field}: must be strictly increasing, but {what} {k} ({a[k]}) "
                        f"follows {a[k - 1]}")


def _check_count(meta: Mapping[str, Any], key: str, found: int, meta_file: Path, what: str) -> None:
    said = _meta_number(meta, key, meta_file, count=True)
    if said is not None and said != found:
        raise DataError(f"{meta_file}: {key}: says {said}, but {what} {found}")


def check_camera_files(drive_path: Path, meta: Mapping[str, Any], camera: str, width_px: int, height_px: int,
                       t_ns: np.ndarray, rendered: np.ndarray, images: np.ndarray) -> None:
    """The invariants of camera ``camera``'s files: ``t_ns`` (F,) int64 strictly increasing (its
    timestamps_ns.npy); ``rendered`` (K,) int64 strictly increasing in [0, F), the same frames as the frame
    files the manifest lists (``images`` (P,) int64, sorted); meta's ``n_frames``, ``width_px``, ``height_px``,
    ``rendering.n_rendered`` (and mode "all": every frame) equal to them. DataError naming file and field."""
    meta_file = drive_path / "meta.json"
    t_file = drive_path / "cameras" / camera / "timestamps_ns.npy"
    _check_index_array(t_ns, t_file, "t_ns")
    _check_strictly_increasing(t_ns, t_file, "t_ns", "frame")
    _check_count(meta, f"sensors.cameras.{camera}.n_frames", t_ns.size, meta_file, f"{t_file.name} holds")
    for key, size in (("width_px", width_px), ("height_px", height_px)):
        _check_count(meta, f"sensors.cameras.{camera}.{key}", size, meta_file, "calibration.json has")
    r_file = drive_path / "cameras" / camera / "rendered.npy"
    _check_index_array(rendered, r_file, "rendered")
    _check_strictly_increasing(rendered, r_file, "rendered", "entry")
    if rendered.size and (rendered[0] < 0 or rendered[-1] >= t_ns.size):
        bad = int(rendered[0] if rendered[0] < 0 else rendered[-1])
        raise DataError(f"{r_file}: rendered: frame {bad} is not in [0, {t_ns.size}) ({t_file.name} has "
                        f"{t_ns.size} frames)")
    if not np.array_equal(rendered, images):
        extra = np.setdiff1d(images, rendered)
        if extra.size:
            raise DataError(f"{drive_path / frame_path(camera, int(extra[0]))}: frame {int(extra[0])} has an image "
                            f"but is not listed in {r_file.name}")
        lost = int(np.setdiff1d(rendered, images)[0])
        raise DataError(f"{r_file}: rendered: frame {lost} is listed but {frame_path(camera, lost)} is not in "
                        "the manifest")
    _check_count(meta, "rendering.n_rendered", rendered.size, meta_file, f"cameras/{camera}/{r_file.name} lists")
    if meta_value(meta, "rendering.mode", meta_file) == "all" and rendered.size != t_ns.size:
        raise DataError(f"{meta_file}: rendering.mode: \"all\", but cameras/{camera} has images of "
                        f"{rendered.size} of its {t_ns.size} frames")


def check_boxes_in_image(boxes: np.ndarray, frames: np.ndarray, n_frames: int, width_px: int,
                         height_px: int, source: str | Path) -> None:
    """A camera table's boxes (M, 4) xyxy px lie inside the ``width_px`` x ``height_px`` image (x2 <= W,
    y2 <= H; the table itself checked x1, y1 >= 0 and x1 < x2, y1 < y2), and its ``frames`` (K,), sorted,
    are frames the camera took (in [0, ``n_frames``))."""
    if boxes.size:
        out = np.flatnonzero((boxes[:, 2] > width_px) | (boxes[:, 3] > height_px))
        if out.size:
            k = int(out[0])
            raise DataError(f"{source}: boxes_xyxy_px: row {k} {boxes[k].tolist()} reaches outside the "
                            f"{width_px} x {height_px} image (x2 <= {width_px}, y2 <= {height_px})")
    if frames.size and (frames[0] < 0 or frames[-1] >= n_frames):
        bad = int(frames[0] if frames[0] < 0 else frames[-1])
        raise DataError(f"{source}: frames: frame {bad} is not one the camera took (its timestamps_ns.npy has "
                        f"{n_frames} frames)")


def _beam_limits(meta: Mapping[str, Any], meta_file: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per beam code: (max targets per scan (2,) int64, half field of view (2,) float32 rad, max range (2,)
    float32 m) from meta's ``sensors.radar.settings``, or the format's bounds where meta does not say."""
    n_max, half_fov, max_range = [], [], []
    for code in sorted(BEAM_NAMES):
        key = f"sensors.radar.settings.{BEAM_NAMES[code]}"
        n = _meta_number(meta, f"{key}.max_targets", meta_file, count=True)
        fov = _meta_number(meta, f"{key}.half_fov_deg", meta_file)
        reach = _meta_number(meta, f"{key}.max_range_m", meta_file)
        n_max.append(MAX_TARGETS_PER_BEAM if n is None else n)
        half_fov.append(np.deg2rad(MAX_HALF_FOV_DEG if fov is None else fov))
        max_range.append(np.inf if reach is None else reach)
    # Compared in float32, as the targets are stored: rounding keeps order, so a target the radar kept
    # inside its beam (in float64) is inside the float32 limit too.
    return np.array(n_max, np.int64), np.array(half_fov, np.float32), np.array(max_range, np.float32)


def check_radar_scans(scans: RadarScans, meta: Mapping[str, Any], drive_path: Path) -> None:
    """The radar's invariants: meta's ``sensors.radar.n_scans`` equal to the scans; per scan and beam at most
    the beam's ``max_targets`` targets (64 where meta does not say); every target inside its beam
    (|azimuth| <= half_fov_deg, range <= max_range_m, of meta's ``sensors.radar.settings``; without them
    |azimuth| <= 90 deg). Vectorised over the targets."""
    meta_file, source = drive_path / "meta.json", drive_path / "radar" / "scans.npz"
    _check_count(meta, "sensors.radar.n_scans", scans.n_scans, meta_file, f"{source.name} holds")
    n_max, half_fov, max_range = _beam_limits(meta, meta_file)
    counts = np.bincount(scans.scan_index * 2 + scans.beam, minlength=2 * scans.n_scans).reshape(-1, 2)
    over = np.argwhere(counts > n_max)
    if over.size:
        s, b = (int(v) for v in over[0])
        raise DataError(f"{source}: beam: scan {s} has {int(counts[s, b])} {BEAM_NAMES[b]}-range targets, more "
                        f"than the beam's {int(n_max[b])} (max_targets)")
    wide = np.abs(scans.azimuth_rad) > half_fov[scans.beam]
    outside = np.flatnonzero(wide | (scans.range_m > max_range[scans.beam]))
    if outside.size:
        k = int(outside[0])
        b = int(scans.beam[k])
        field = "azimuth_rad" if wide[k] else "range_m"
        raise DataError(f"{source}: {field}: target {k} (scan {int(scans.scan_index[k])}, "
                        f"{BEAM_NAMES[b]} range) at {float(scans.range_m[k]):.2f} m, "
                        f"{np.rad2deg(float(scans.azimuth_rad[k])):.2f} deg lies outside its beam "
                        f"(+-{np.rad2deg(float(half_fov[b])):.4g} deg, {float(max_range[b]):.4g} m)")


# --------------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------------

class Drive:
    """A drive on disk, verified against its manifest. Use :func:`open_drive`."""

    def __init__(self, folder: Folder) -> None:
        path = folder.path
        self.path = path
        self._folder = folder
        self.manifest = folder.manifest
        self._files: dict[str, dict[str, Any]] = folder.files
        self._cache: dict[str, Any] = {}
        self._read_ahead: _ReadAhead | None = None
        meta = folder.read_json("meta.json")
        if not isinstance(meta, dict):
            raise DataError(f"{path / 'meta.json'}: expected a JSON object")
        self.meta: dict[str, Any] = meta
        if self.meta.get("format") != DRIVE_FORMAT:
            raise DataError(f"{path / 'meta.json'}: format: expected {DRIVE_FORMAT!r}, got {self.meta.get('format')!r}")
        if self.meta.get("version") != DRIVE_VERSION:
            raise DataError(DRIVE_KIND.version_message(path / "meta.json", self.meta.get("version")))
        self.rig: Rig = rig_from_json(self._read("calibration.json"),
                                      source=str(path / "calibration.json"))
        self._check_cameras()

    def __repr__(self) -> str:
        return f"Drive({str(self.path)!r})"

    # -- raw access -------------------------------------------------------------------------------
    def has(self, relpath: str) -> bool:
        return relpath in self._files

    def _read(self, relpath: str) -> bytes:
        """The verified bytes of one file (DataError naming it if missing or not as in the manifest)."""
        return self._folder.read_bytes(relpath)

    def _npy(self, relpath: str) -> np.ndarray:
        if relpath not in self._cache:
            try:
                arr = np.load(io.BytesIO(self._read(relpath)), allow_pickle=False)
            except (ValueError, OSError) as exc:
                raise DataError(f"{self.path / relpath}: not a valid .npy: {exc}") from None
            arr.setflags(write=False)
            self._cache[relpath] = arr
        return self._cache[relpath]

    def _table(self, relpath: str, cls: type[_Table], check: Callable[[Any], None] | None = None) -> Any:
        """The table in ``relpath``, validated (its own checks, then ``check``, the drive's invariants that
        involve other files) on its first read and cached, so each check runs once per open."""
        if relpath not in self._cache:
            data = self._read(relpath)
            try:
                with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                    arrays = {k: npz[k] for k in npz.files}
            except (ValueError, OSError, zipfile.BadZipFile) as exc:
                raise DataError(f"{self.path / relpath}: not a valid .npz: {exc}") from None
            table = cls.from_arrays(arrays, source=str(self.path / relpath))
            if check is not None:
                check(table)
            self._cache[relpath] = table
        return self._cache[relpath]

    def verify(self) -> None:
        """Hash every file of the drive against the manifest (images included), and read every table, so
        that each invariant of the format is checked (docs/drive-format.md, "Invariants")."""
        for relpath in self._files:
            self._read(relpath)
        readers: dict[str, Callable[[], Any]] = {
            "radar/scans.npz": self.radar_scans, "egomotion.npz": self.egomotion,
            "truth/ego_poses.npz": self.truth_ego_poses, "truth/radar.npz": self.truth_radar,
            "truth/actors.npz": self.truth_actors, "truth/static_world.npz": self.truth_static_world}
        for name in self.camera_names:
            readers[f"detections/{name}.npz"] = lambda name=name: self.detections(name)
            readers[f"truth/cameras/{name}.npz"] = lambda name=name: self.truth_camera(name)
        for relpath, read in readers.items():
            if self.has(relpath):
                read()

    # -- invariants -------------------------------------------------------------------------------
    def _check_cameras(self) -> None:
        """Each camera's timestamps, rendered list, frame files and meta's counts (:func:`check_camera_files`)."""
        images: dict[str, list[int]] = {}
        cut = len(FRAME_SUFFIX)
        for rel in self._files:
            parts = rel.split("/")  # cameras/<camera>/frames/<i:06d>.npy.zst
            if len(parts) == 4 and parts[0] == "cameras" and parts[2] == "frames" and rel.endswith(FRAME_SUFFIX) \
                    and parts[3][:-cut].isdigit():
                images.setdefault(parts[1], []).append(int(parts[3][:-cut]))
        for name in self.camera_names:
            size = self.rig.camera(name).image_size
            t_ns, rendered = self._npy(f"cameras/{name}/timestamps_ns.npy"), self._npy(f"cameras/{name}/rendered.npy")
            check_camera_files(self.path, self.meta, name, size.width_px, size.height_px, t_ns, rendered,
                               np.array(sorted(images.get(name, [])), dtype=np.int64))

    def _in_image(self, name: str, relpath: str) -> Callable[[Any], None]:
        """The check of a camera table (:class:`Detections`, :class:`CameraTruth`) against camera ``name``."""
        size = self.rig.camera(name).image_size

        def check(table: Any) -> None:
            check_boxes_in_image(table.boxes_xyxy_px, table.frames, self.camera_timestamps_ns(name).size,
                                 size.width_px, size.height_px, self.path / relpath)
        return check

    # -- cameras ----------------------------------------------------------------------------------
    @property
    def camera_names(self) -> tuple[str, ...]:
        """The cameras recorded (those of the rig), A first."""
        return tuple(c.name for c in self.rig.cameras if self.has(f"cameras/{c.name}/timestamps_ns.npy"))

    def _check_camera(self, name: str) -> None:
        if name not in self.camera_names:
            raise DataError(f"{self.path}: no camera named {name!r} (cameras: {', '.join(self.camera_names)})")

    def camera_timestamps_ns(self, name: str) -> np.ndarray:
        """(F,) int64 ns: the time of every frame camera ``name`` took (rendered or not)."""
        self._check_camera(name)
        return self._npy(f"cameras/{name}/timestamps_ns.npy")

    def rendered_frames(self, name: str) -> np.ndarray:
        """(K,) int64: the frame indices of camera ``name`` that have an image."""
        self._check_camera(name)
        return self._npy(f"cameras/{name}/rendered.npy")

    def _load_frame(self, name: str, i: int) -> np.ndarray:
        """Read, hash (against the manifest) and decode one frame: the one path every frame read takes,
        on the caller's thread or a read-ahead thread (it touches nothing of the drive but to read it)."""
        rel = frame_path(name, i)
        if rel not in self._files:
            raise DataError(f"{self.path}: camera {name} has no image for frame {i} "
                            f"(rendering: {self.meta.get('rendering', {}).get('mode', '?')})")
        size = self.rig.camera(name).image_size
        return frame_rgb(self._read(rel), source=self.path / rel, shape=(size.height_px, size.width_px))

    def frame_png(self, name: str, i: int, compression: int = PNG_COMPRESSION) -> bytes:
        """Frame ``i`` of camera ``name`` as PNG bytes (:func:`png_bytes` of :meth:`frame`, zlib level
        ``compression``): for writers that hand images on as PNG (``rvd export --format mcap``). The drive
        stores frames in its own codec (:mod:`rvd.frame_codec`), so this encodes: about 0.1 s a 1280 x 960
        frame at level 1. Errors as :meth:`frame`'s. It reads the frame itself (not through a :meth:`prefetch`
        plan), so several threads may call it at once."""
        self._check_camera(name)
        return png_bytes(self._load_frame(name, int(i)), compression)

    def frame(self, name: str, i: int) -> np.ndarray:
        """Frame ``i`` of camera ``name``: (H, W, 3) uint8 RGB.

        Taken from the read-ahead when :meth:`prefetch` planned it (the same array a plain read gives,
        and the same :class:`DataError` for a missing, truncated or corrupt file, raised here); read
        now otherwise.
        """
        self._check_camera(name)
        i = int(i)
        ahead = self._read_ahead
        if ahead is not None:
            future = ahead.take((name, i))
            if ahead.drained:
                self.cancel_prefetch()
            if future is not None:
                return future.result()
        return self._load_frame(name, i)

    def prefetch(self, name: str, indices: Iterable[int], *, depth: int = FRAME_READ_AHEAD) -> None:
        """Read camera ``name``'s frames ``indices`` ahead, in that order, for the :meth:`frame` calls to come.

        Up to ``depth`` frames are read (file read, sha256 check, frame decode: all of which release the
        GIL) on worker threads while the caller works on the current one; :meth:`frame` hands each over
        when it is asked for. Asking in another order only costs the read-ahead: a frame not planned, or
        planned but already dropped, is read then. Asking for a planned frame drops the planned frames
        before it. A new call replaces the plan; ``depth`` 0 reads nothing ahead. Errors are not raised
        here but by the :meth:`frame` call of that frame, exactly as a plain read raises them.
        """
        self._check_camera(name)
        self.cancel_prefetch()
        keys = [(name, int(i)) for i in indices]
        if depth > 0 and keys:
            self._read_ahead = _ReadAhead(self._load_frame, keys, depth)

    def cancel_prefetch(self) -> None:
        """Drop the read-ahead of :meth:`prefetch` (frames being read finish on their thread and are discarded)."""
        ahead, self._read_ahead = self._read_ahead, None
        if ahead is not None:
            ahead.close()

    def frames(self, name: str, indices: Iterable[int] | None = None, *,
               read_ahead: int = FRAME_READ_AHEAD) -> Iterator[tuple[int, np.ndarray]]:
        """(index, RGB image) for each of ``indices`` (default: every rendered frame) of camera ``name``, in
        the order given, ``read_ahead`` frames read ahead on worker threads (0: none).

        The arrays and errors are those of :meth:`frame`: a missing, truncated or corrupt frame raises its
        :class:`DataError` when its turn comes, after the frames before it were yielded. Closing the
        iterator early drops what was read ahead.
        """
        self._check_camera(name)
        order = [int(i) for i in (self.rendered_frames(name) if indices is None else indices)]
        if read_ahead <= 0:
            for i in order:
                yield i, self._load_frame(name, i)
            return
        ahead = _ReadAhead(self._load_frame, [(name, i) for i in order], read_ahead)
        try:
            for i in order:
                future = ahead.take((name, i))  # None only in a forked child: read it here
                yield i, (future.result() if future is not None else self._load_frame(name, i))
        finally:
            ahead.close()

    def iter_frames(self, name: str) -> Iterator[tuple[int, np.ndarray]]:
        """(index, RGB image) for every rendered frame of camera ``name``, in order (read ahead: :meth:`frames`)."""
        return self.frames(name)

    # -- other sensors ----------------------------------------------------------------------------
    def radar_scans(self) -> RadarScans:
        return self._table("radar/scans.npz", RadarScans, lambda t: check_radar_scans(t, self.meta, self.path))

    def egomotion(self) -> EgoMotion:
        return self._table("egomotion.npz", EgoMotion)

    def has_detections(self, name: str) -> bool:
        return self.has(f"detections/{name}.npz")

    def detections(self, name: str) -> Detections:
        self._check_camera(name)
        rel = f"detections/{name}.npz"
        return self._table(rel, Detections, self._in_image(name, rel))

    # -- truth ------------------------------------------------------------------------------------
    def truth_ego_poses(self) -> EgoPoses:
        return self._table("truth/ego_poses.npz", EgoPoses)

    def truth_camera(self, name: str) -> CameraTruth:
        self._check_camera(name)
        rel = f"truth/cameras/{name}.npz"
        return self._table(rel, CameraTruth, self._in_image(name, rel))

    def truth_radar(self) -> RadarTruth:
        truth = self._table("truth/radar.npz", RadarTruth)
        n = self.radar_scans().n_targets
        if truth.source.shape[0] != n:
            raise DataError(f"{self.path / 'truth/radar.npz'}: {truth.source.shape[0]} rows but "
                            f"radar/scans.npz has {n} targets")
        if self.has("truth/static_world.npz"):
            k = self.truth_static_world().n_objects
            if truth.source_object.size and truth.source_object.max() >= k:
                raise DataError(f"{self.path / 'truth/radar.npz'}: source_object: refers to object "
                                f"{int(truth.source_object.max())} but truth/static_world.npz has {k}")
        return truth

    def truth_actors(self) -> ActorTruth:
        """Every actor of the world at every traffic tick (:class:`ActorTruth`)."""
        return self._table("truth/actors.npz", ActorTruth)

    def truth_static_world(self) -> StaticWorldTruth:
        """The static world: roadside objects with their RCS, road, sidewalks, markings."""
        return self._table("truth/static_world.npz", StaticWorldTruth)

    @property
    def actor_classes(self) -> tuple[str, ...]:
        """Names of the ``actor_class`` indices in truth/ (from meta)."""
        return tuple(self.meta.get("truth", {}).get("actor_classes", ()))


def _usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class _ReadAhead:
    """Frames loaded on worker threads ahead of their use, in a planned order (:meth:`Drive.prefetch`).

    ``load(camera, index)`` is the plain read; ``keys`` the planned ``(camera, index)`` in order; at most
    ``depth`` are being loaded or held at once. Used from one thread (the reader's); the futures carry the
    arrays, or the exception a plain read would have raised, to it. In a process forked from the one that
    made it (whose threads the child does not have) it hands nothing over, so every frame is read plainly.
    """

    def __init__(self, load: Callable[[str, int], np.ndarray], keys: Iterable[tuple[str, int]], depth: int) -> None:
        self._pid = os.getpid()
        self._load = load
        self._todo: deque[tuple[str, int]] = deque(keys)
        self._ahead: deque[tuple[tuple[str, int], Future[np.ndarray]]] = deque()
        self._depth = int(depth)
        self._pool = ThreadPoolExecutor(max_workers=max(1, min(self._depth, _usable_cores())),
                                        thread_name_prefix="rvd-frame-read")
        self._fill()

    def _fill(self) -> None:
        while self._todo and len(self._ahead) < self._depth:
            key = self._todo.popleft()
            self._ahead.append((key, self._pool.submit(self._load, *key)))

    @property
    def drained(self) -> bool:
        """Whether every planned frame was handed over (or dropped)."""
        return not self._todo and not self._ahead

    def take(self, key: tuple[str, int]) -> Future[np.ndarray] | None:
        """The future of ``key`` if it is being read ahead (the planned frames before it are dropped), else None."""
        if os.getpid() != self._pid:  # forked: the futures' threads are not in this process
            self._todo.clear()
            self._ahead.clear()
            return None
        for pos, (k, _) in enumerate(self._ahead):
            if k == key:
                for _ in range(pos):
                    self._ahead.popleft()[1].cancel()
                future = self._ahead.popleft()[1]
                self._fill()
                return future
        return None

    def close(self) -> None:
        """Drop what was not handed over. A future already handed over still completes: the pool is shut
        down without cancelling its queue (cancel_futures would cancel a taken frame not yet started)."""
        if os.getpid() != self._pid:
            self._todo.clear()
            self._ahead.clear()
            return
        self._todo.clear()
        while self._ahead:
            self._ahead.popleft()[1].cancel()
        self._pool.shutdown(wait=False)


def _version_message(file: Path, version: Any) -> str:
    """One line refusing a drive of another format version, naming both versions."""
    return DRIVE_KIND.version_message(file, version)


def open_drive(path: str | Path) -> Drive:
    """Open the drive at ``path``, verifying it against its manifest (see the module docstring).

    Raises :class:`DataError` naming the file when the drive is missing, incomplete (no manifest),
    truncated or corrupt.
    """
    return Drive(open_folder(path, DRIVE_KIND))
