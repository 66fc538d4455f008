"""``rvd export DRIVE --format mcap``: a drive as one MCAP file that Foxglove opens as it is (docs/export.md).

Every message is one of Foxglove's well-known protobuf schemas (``foxglove-schemas-protobuf``, written with
the MCAP reference library's ``mcap-protobuf-support``; docs/export.md says why these and not foxglove-sdk).
Log time (and publish time) of a message is the drive's clock: int64 nanoseconds from the start of the drive,
the time of the sample it carries (a viewer shows them as 1970-01-01 plus that). The topics
(:func:`topics_of`), with ``<cam>`` each camera (``camera_a``, ``camera_b``):

================================  ========================  ===============================================
topic                             schema                    what, when
================================  ========================  ===============================================
``/<cam>/image``                  foxglove.CompressedImage  each rendered frame, the PNG as recorded
``/<cam>/calibration``            foxglove.CameraCalibration  the camera's pinhole model, with each image
``/<cam>/annotations/<kind>``     foxglove.ImageAnnotations  each image's boxes of one overlay kind (truth,
                                                            detections, labels, model), in its colour; an
                                                            empty message (metadata ``covered`` false) where
                                                            that kind did not look at the frame
``/radar/points``                 foxglove.PointCloud       each scan, radar frame: x, y, z and the fields
                                                            of :data:`POINT_FIELDS`
``/tf``                           foxglove.FrameTransforms  world -> ego (truth) and ego -> every sensor, at
                                                            every traffic tick and every image time
``/truth/ego_pose``               foxglove.PoseInFrame      the ego's true pose, world frame, at the same times
``/truth/actors``                 foxglove.SceneUpdate      every actor's 3-D box (and the ego's), same times
``/truth/static_world``           foxglove.SceneUpdate      roadside objects, lane markings, road outlines, once
``/ego_motion/estimate``          foxglove.Odometry         the visual-odometry estimate (velocity, yaw rate;
                                                            pose: its dead reckoning from the true start)
``/ego_motion/truth``             foxglove.Odometry         the true ego motion at the estimate's times
================================  ========================  ===============================================

Frames: ``world`` (z up), ``ego`` (ISO 8855), each camera's name (OpenCV axes, which are Foxglove's camera
axes), the radar's name (x forward, y left, z up): rvd/geometry.py. Between traffic ticks the truth's poses
are the drive's documented Hermite curve (:mod:`harness.export.poses`), so at an image time the transforms
and boxes are where the camera saw them.

Streaming: each source yields its messages in time order and they are merged (``heapq.merge``), so one image
is in memory at a time and the file is written chunk by chunk (the drive's tables are read whole, as the
reader holds them). The file is written under a temporary name and renamed when complete; a missing or
corrupt input, or a failed write, leaves nothing at the output path.
"""

from __future__ import annotations

import fnmatch
import heapq
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Odometry_pb2 import Odometry
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import CompressionType
from mcap_protobuf.writer import Writer

from harness.export.drawing import COLOURS
from harness.export.overlays import KINDS, TITLES, Boxes, Overlays, class_name
from harness.export.poses import actors_at, ego_state_at, quaternion_from_matrix, quaternions_from_yaw
from rvd import __version__
from rvd.atomic import atomic_path
from rvd.drive import RADAR_SOURCES, Drive
from rvd.errors import UserError
from rvd.labelling.radar_channels import compensate_range_rate
from rvd.progress import progress as progress_bar

COMPRESSIONS: dict[str, CompressionType] = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                                            "none": CompressionType.NONE}
#: Per radar point, after x, y, z (float32, metres, radar frame, z = 0: the radar measures no elevation):
#: name, numpy dtype, Foxglove numeric type.
POINT_FIELDS: tuple[tuple[str, str, int], ...] = (
    ("range_m", "<f4", PackedElementField.FLOAT32),
    ("azimuth_rad", "<f4", PackedElementField.FLOAT32),
    ("range_rate_mps", "<f4", PackedElementField.FLOAT32),
    ("range_rate_compensated_mps", "<f4", PackedElementField.FLOAT32),
    ("amplitude_db", "<f4", PackedElementField.FLOAT32),
    ("beam", "u1", PackedElementField.UINT8),
    ("source", "u1", PackedElementField.UINT8),
    ("source_actor_id", "<i4", PackedElementField.INT32),
)
_XYZ = (("x", "<f4", PackedElementField.FLOAT32), ("y", "<f4", PackedElementField.FLOAT32),
        ("z", "<f4", PackedElementField.FLOAT32))
#: The packed layout of one radar point (no padding: Foxglove reads the offsets).
POINT_DTYPE = np.dtype([(n, t) for n, t, _ in (*_XYZ, *POINT_FIELDS)])
#: ``source`` of a point when the drive has no radar truth.
SOURCE_UNKNOWN = 255
#: RGBA colour of each actor class's box in the 3-D panel, and of the static world's kinds.
CLASS_RGBA: dict[str, tuple[float, float, float, float]] = {
    "car": (0.35, 0.6, 1.0, 0.55), "van": (0.3, 0.8, 0.9, 0.55), "truck": (0.6, 0.45, 1.0, 0.55),
    "bus": (0.8, 0.4, 1.0, 0.55), "motorcycle": (1.0, 0.7, 0.2, 0.6), "bicycle": (1.0, 0.55, 0.1, 0.6),
    "pedestrian": (1.0, 0.3, 0.2, 0.6), "ego": (0.2, 1.0, 0.3, 0.5), "static": (0.6, 0.6, 0.55, 0.6),
}
# Within one instant: transforms and truth first, then sensors, then images (a viewer has the transform of an
# image's time when the image arrives).
_ORDER_TRUTH, _ORDER_SENSOR, _ORDER_IMAGE = 0, 1, 2
WORLD, EGO = "world", "ego"


#: How many frames the MCAP export encodes as PNG ahead of the one it writes, each on its own thread.
PNG_AHEAD = 2


def _ahead(fn: Callable[[int], bytes], items: Sequence[int], depth: int = PNG_AHEAD) -> Iterator[bytes]:
    """``fn(item)`` of each item, in order, computed ``depth`` items ahead on threads (the PNG encode and the
    frame decode release the GIL). An error is raised at its item's turn; closing the iterator early
    waits for the work in flight and drops it."""
    with ThreadPoolExecutor(max_workers=max(depth, 1), thread_name_prefix="mcap-png") as pool:
        pending: deque[Future[bytes]] = deque()
        for item in items:
            pending.append(pool.submit(fn, item))
            if len(pending) > depth:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def _ts(t_ns: int) -> Timestamp:
    ts = Timestamp()
    ts.FromNanoseconds(int(t_ns))
    return ts


def _vec(v: Sequence[float]) -> Vector3:
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quat(q: Sequence[float]) -> Quaternion:
    return Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def _pose(position: Sequence[float], q: Sequence[float]) -> Pose:
    return Pose(position=_vec(position), orientation=_quat(q))


def _rgba(rgb: Sequence[float], a: float = 1.0) -> Color:
    return Color(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(a))


def _kv(**items: Any) -> list[KeyValuePair]:
    return [KeyValuePair(key=k, value=str(v)) for k, v in items.items()]


def _transform(t_ns: int, parent: str, child: str, T_parent_from_child: np.ndarray) -> FrameTransform:
    """Foxglove's transform of ``child`` in ``parent``: the child's origin and orientation in the parent, i.e.
    ``T_parent_from_child`` (``p_parent = R p_child + t``)."""
    T = np.asarray(T_parent_from_child, dtype=np.float64)
    return FrameTransform(timestamp=_ts(t_ns), parent_frame_id=parent, child_frame_id=child,
                          translation=_vec(T[:3, 3]), rotation=_quat(quaternion_from_matrix(T[:3, :3])))


# ------------------------------------------------------------------------------------------- topics


def topics_of(drive: Drive, overlays: Overlays) -> dict[str, str]:
    """Every topic the export of ``drive`` (with ``overlays``) can hold, and its schema name, in file order."""
    out: dict[str, str] = {"/tf": "foxglove.FrameTransforms"}
    if drive.has("truth/ego_poses.npz"):
        out["/truth/ego_pose"] = "foxglove.PoseInFrame"
    if drive.has("truth/actors.npz"):
        out["/truth/actors"] = "foxglove.SceneUpdate"
    if drive.has("truth/static_world.npz"):
        out["/truth/static_world"] = "foxglove.SceneUpdate"
    for cam in drive.camera_names:
        out[f"/{cam}/image"] = "foxglove.CompressedImage"
        out[f"/{cam}/calibration"] = "foxglove.CameraCalibration"
        for kind in overlays.kinds(cam):
            out[f"/{cam}/annotations/{kind}"] = "foxglove.ImageAnnotations"
    if drive.has("radar/scans.npz"):
        out["/radar/points"] = "foxglove.PointCloud"
    if drive.has("egomotion.npz"):
        out["/ego_motion/estimate"] = "foxglove.Odometry"
        if drive.has("truth/ego_poses.npz"):
            out["/ego_motion/truth"] = "foxglove.Odometry"
    return out


def select_topics(available: Sequence[str], patterns: Sequence[str] | None) -> tuple[str, ...]:
    """The topics of ``available`` that match any of ``patterns`` (shell patterns: ``/camera_a/*``); every
    pattern must match one (a UserError listing the topics otherwise). None: every topic."""
    if not patterns:
        return tuple(available)
    for p in patterns:
        if not fnmatch.filter(available, p):
            raise UserError(f"--topics: {p!r} matches no topic of this drive (topics: {', '.join(available)})")
    return tuple(t for t in available if any(fnmatch.fnmatchcase(t, p) for p in patterns))


# ------------------------------------------------------------------------------------------- sources


Event = tuple[int, int, str, Any]  # (log time ns, order within the instant, topic, message)


@dataclass
class _Sources:
    """The drive's message sources, each a generator of :data:`Event` in time order (module docstring)."""

    drive: Drive
    overlays: Overlays
    topics: frozenset[str]
    t_from_ns: int
    t_to_ns: int
    _image_times: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        times = [self.drive.camera_timestamps_ns(c)[self.drive.rendered_frames(c)] for c in self.drive.camera_names]
        t = np.unique(np.concatenate(times)) if times else np.zeros(0, np.int64)
        self._image_times = t[(t >= self.t_from_ns) & (t <= self.t_to_ns)]

    def wants(self, *topics: str) -> bool:
        return any(t in self.topics for t in topics)

    def _in_range(self, t: np.ndarray) -> np.ndarray:
        return (t >= self.t_from_ns) & (t <= self.t_to_ns)

    def all(self) -> Iterator[Event]:
        gens = [self.truth(), self.static_world(), self.radar(), self.ego_motion(),
                *(self.camera(c) for c in self.drive.camera_names)]
        return heapq.merge(*gens, key=lambda e: (e[0], e[1]))

    # -- transforms and truth --------------------------------------------------------------------
    def _static_transforms(self, t_ns: int) -> list[FrameTransform]:
        rig = self.drive.rig
        out = [_transform(t_ns, EGO, c.name, c.T_ego_from_sensor_array) for c in rig.cameras
               if c.name in self.drive.camera_names]
        return [*out, _transform(t_ns, EGO, rig.radar.name, rig.radar.T_ego_from_sensor_array)]

    def truth_times(self) -> np.ndarray:
        """(N,) int64: the traffic ticks and the image times in the range, sorted, each once."""
        ticks = self.drive.truth_ego_poses().t_ns if self.drive.has("truth/ego_poses.npz") else np.zeros(0, np.int64)
        return np.union1d(ticks[self._in_range(ticks)], self._image_times).astype(np.int64)

    def truth(self) -> Iterator[Event]:
        if not self.wants("/tf", "/truth/ego_pose", "/truth/actors"):
            return
        has_poses = self.drive.has("truth/ego_poses.npz")
        poses = self.drive.truth_ego_poses() if has_poses else None
        actors = self.drive.truth_actors() if self.drive.has("truth/actors.npz") else None
        for t in self.truth_times().tolist():
            ego = ego_state_at(poses, t) if poses is not None else None
            if "/tf" in self.topics:
                tfs = self._static_transforms(t)
                if ego is not None:
                    tfs.insert(0, _transform(t, WORLD, EGO, ego.T_world_from_ego))
                yield t, _ORDER_TRUTH, "/tf", FrameTransforms(transforms=tfs)
            if ego is not None and "/truth/ego_pose" in self.topics:
                T = ego.T_world_from_ego
                yield t, _ORDER_TRUTH, "/truth/ego_pose", PoseInFrame(
                    timestamp=_ts(t), frame_id=WORLD, pose=_pose(T[:3, 3], quaternion_from_matrix(T[:3, :3])))
            if actors is not None and "/truth/actors" in self.topics:
                yield t, _ORDER_TRUTH, "/truth/actors", self._actors_update(t, actors_at(actors, t))

    def _actors_update(self, t: int, at: dict[str, np.ndarray]) -> SceneUpdate:
        names = self.drive.actor_classes
        quats = quaternions_from_yaw(at["pose"][:, 3]).tolist()
        centres = (at["pose"][:, :3] + np.column_stack([np.zeros((len(quats), 2)), at["size_m"][:, 2] / 2])).tolist()
        stamp = _ts(t)
        entities = []
        for k, (actor, cls) in enumerate(zip(at["actor_id"].tolist(), at["actor_class"].tolist(), strict=True)):
            name = names[cls] if 0 <= cls < len(names) else str(cls)
            cube = CubePrimitive(pose=_pose(centres[k], quats[k]), size=_vec(at["size_m"][k]),
                                 color=self._class_colour(name))
            entities.append(SceneEntity(timestamp=stamp, frame_id=WORLD, id=f"actor {actor}", cubes=[cube],
                                        metadata=[KeyValuePair(key="actor_class", value=name)]))
        ego_size = self.drive.meta.get("truth", {}).get("ego_size_m")
        if ego_size:
            cube = CubePrimitive(pose=_pose((0.0, 0.0, ego_size[2] / 2), (0, 0, 0, 1)), size=_vec(ego_size),
                                 color=_rgba(CLASS_RGBA["ego"][:3], CLASS_RGBA["ego"][3]))
            entities.append(SceneEntity(timestamp=_ts(t), frame_id=EGO, id="ego", frame_locked=True, cubes=[cube]))
        return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=_ts(t), type=SceneEntityDeletion.ALL)],
                           entities=entities)

    def _class_colour(self, name: str) -> Color:
        rgba = CLASS_RGBA.get(name, CLASS_RGBA["car"])
        return _rgba(rgba[:3], rgba[3])

    def static_world(self) -> Iterator[Event]:
        if "/truth/static_world" not in self.topics:
            return
        times = self.truth_times()
        if times.size == 0:
            return
        t = int(times[0])
        world = self.drive.truth_static_world()
        kinds = self.drive.meta.get("truth", {}).get("roadside_kinds", [])
        quats = quaternions_from_yaw(world.pose[:, 3])
        colour = _rgba(CLASS_RGBA["static"][:3], CLASS_RGBA["static"][3])
        entities = []
        for k in range(world.n_objects):
            x, y, z, _ = world.pose[k]
            size = world.size_m[k]
            kind = int(world.kind[k])
            entities.append(SceneEntity(
                timestamp=_ts(t), frame_id=WORLD, id=f"object {k}", metadata=_kv(
                    kind=kinds[kind] if 0 <= kind < len(kinds) else kind, rcs_dbsm=f"{world.rcs_dbsm[k]:.1f}"),
                cubes=[CubePrimitive(pose=_pose((x, y, z + size[2] / 2), quats[k]), size=_vec(size), color=colour)]))
        lines = [LinePrimitive(type=LinePrimitive.LINE_STRIP, thickness=max(width, 0.05), points=[
            Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]) + 0.01) for p in pts], color=_rgba((1, 1, 1), 0.9))
            for pts, width, _ in world.markings()]
        lines += [LinePrimitive(type=LinePrimitive.LINE_LOOP, thickness=0.1, points=[
            Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in pts], color=_rgba((0.5, 0.5, 0.5), 1.0))
            for pts in world.polygons("road")]
        entities.append(SceneEntity(timestamp=_ts(t), frame_id=WORLD, id="road", lines=lines))
        yield t, _ORDER_TRUTH, "/truth/static_world", SceneUpdate(entities=entities)

    # -- cameras ----------------------------------------------------------------------------------
    def camera(self, cam: str) -> Iterator[Event]:
        image, calib = f"/{cam}/image", f"/{cam}/calibration"
        kinds = [k for k in self.overlays.kinds(cam) if f"/{cam}/annotations/{k}" in self.topics]
        if not (self.wants(image, calib) or kinds):
            return
        frames = self.drive.rendered_frames(cam)
        t_all = self.drive.camera_timestamps_ns(cam)
        frames = frames[self._in_range(t_all[frames])]
        c = self.drive.rig.camera(cam)
        pngs = _ahead(lambda i: self.drive.frame_png(cam, i), frames.tolist() if image in self.topics else [])
        for i in frames.tolist():
            t = int(t_all[i])
            if image in self.topics:
                yield t, _ORDER_IMAGE, image, CompressedImage(timestamp=_ts(t), frame_id=cam,
                                                              data=next(pngs), format="png")
            if calib in self.topics:
                yield t, _ORDER_IMAGE, calib, _calibration(c, t)
            for kind in kinds:
                yield t, _ORDER_IMAGE, f"/{cam}/annotations/{kind}", _annotations(
                    t, kind, self.overlays.boxes(kind, cam, i), i)

    # -- radar ------------------------------------------------------------------------------------
    def radar(self) -> Iterator[Event]:
        if "/radar/points" not in self.topics:
            return
        scans = self.drive.radar_scans()
        points = np.zeros(scans.n_targets, dtype=POINT_DTYPE)
        az = scans.azimuth_rad.astype(np.float64)
        points["x"] = scans.range_m * np.cos(az)
        points["y"] = scans.range_m * np.sin(az)
        for name in ("range_m", "azimuth_rad", "range_rate_mps", "amplitude_db", "beam"):
            points[name] = getattr(scans, name)
        points["range_rate_compensated_mps"] = self._compensated(scans)
        points["source"], points["source_actor_id"] = SOURCE_UNKNOWN, -1
        if self.drive.has("truth/radar.npz"):
            truth = self.drive.truth_radar()
            points["source"], points["source_actor_id"] = truth.source, truth.source_actor_id
        fields = [PackedElementField(name=n, offset=POINT_DTYPE.fields[n][1], type=kind)
                  for n, _, kind in (*_XYZ, *POINT_FIELDS)]
        frame = self.drive.rig.radar.name
        for s in np.flatnonzero(self._in_range(scans.t_ns)).tolist():
            t = int(scans.t_ns[s])
            rows = scans.rows_of_scan(s)
            yield t, _ORDER_SENSOR, "/radar/points", PointCloud(
                timestamp=_ts(t), frame_id=frame, pose=_pose((0, 0, 0), (0, 0, 0, 1)),
                point_stride=POINT_DTYPE.itemsize, fields=fields, data=points[rows].tobytes())

    def _compensated(self, scans: Any) -> np.ndarray:
        """Ego-motion compensated range rates (M,) as labelling computes them (NaN without the estimates)."""
        if not self.drive.has("egomotion.npz") or scans.n_targets == 0:
            return np.full(scans.n_targets, np.nan)
        ego = self.drive.egomotion()
        if ego.t_ns.size == 0:
            return np.full(scans.n_targets, np.nan)
        return compensate_range_rate(self.drive.rig, scans.azimuth_rad, scans.range_rate_mps,
                                     scans.t_ns[scans.scan_index], ego.t_ns, ego.velocity_mps, ego.yaw_rate_rad_s)

    # -- ego motion -------------------------------------------------------------------------------
    def ego_motion(self) -> Iterator[Event]:
        if not self.wants("/ego_motion/estimate", "/ego_motion/truth"):
            return
        ego = self.drive.egomotion()
        poses = self.drive.truth_ego_poses() if self.drive.has("truth/ego_poses.npz") else None
        start = ego_state_at(poses, int(ego.t_ns[0])).pose if poses is not None and ego.t_ns.size else np.zeros(4)
        reckoned = dead_reckoning(ego.t_ns, ego.velocity_mps, ego.yaw_rate_rad_s, start)
        for k in np.flatnonzero(self._in_range(ego.t_ns)).tolist():
            t = int(ego.t_ns[k])
            if "/ego_motion/estimate" in self.topics:
                yield t, _ORDER_SENSOR, "/ego_motion/estimate", _odometry(
                    t, reckoned[k], ego.velocity_mps[k], float(ego.yaw_rate_rad_s[k]))
            if poses is not None and "/ego_motion/truth" in self.topics:
                state = ego_state_at(poses, t)
                yield t, _ORDER_SENSOR, "/ego_motion/truth", _odometry(
                    t, state.pose, state.velocity_ego_mps, state.yaw_rate_rad_s)


def dead_reckoning(t_ns: np.ndarray, velocity_ego_mps: np.ndarray, yaw_rate_rad_s: np.ndarray,
                   start_pose: np.ndarray) -> np.ndarray:
    """Poses (E, 4) ``x, y, z, yaw`` (world frame) reached by integrating ego-frame velocities (E, 3) m/s and yaw
    rates (E,) rad/s at times (E,) ns from ``start_pose`` (4,) at the first time: Euler steps, each sample held
    until the next (``p_(k+1) = p_k + R(yaw_k) v_k dt``, ``yaw_(k+1) = yaw_k + omega_k dt``)."""
    n = t_ns.shape[0]
    out = np.zeros((n, 4))
    if n == 0:
        return out
    dt = np.diff(t_ns.astype(np.float64)) / 1e9
    yaw = start_pose[3] + np.concatenate([[0.0], np.cumsum(yaw_rate_rad_s[:-1] * dt)])
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    v = velocity_ego_mps[:-1]
    step = np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]]) * dt[:, None]
    out[:, :3] = start_pose[:3] + np.concatenate([np.zeros((1, 3)), np.cumsum(step, axis=0)])
    out[:, 3] = yaw
    return out


def _odometry(t: int, pose: np.ndarray, velocity_ego_mps: np.ndarray, yaw_rate_rad_s: float) -> Odometry:
    return Odometry(timestamp=_ts(t), frame_id=WORLD, body_frame_id=EGO,
                    pose=_pose(pose[:3], quaternions_from_yaw(pose[3])[0]), linear_velocity=_vec(velocity_ego_mps),
                    angular_velocity=_vec((0.0, 0.0, yaw_rate_rad_s)))


def _calibration(c: Any, t: int) -> CameraCalibration:
    fx, fy, cx, cy = c.intrinsics.fx_px, c.intrinsics.fy_px, c.intrinsics.cx_px, c.intrinsics.cy_px
    return CameraCalibration(timestamp=_ts(t), frame_id=c.name, width=c.image_size.width_px,
                             height=c.image_size.height_px, distortion_model="plumb_bob",
                             D=[float(v) for v in c.intrinsics.dist_coeffs],  # k1 k2 p1 p2 k3 (0: a pinhole)
                             K=[fx, 0, cx, 0, fy, cy, 0, 0, 1], R=[1, 0, 0, 0, 1, 0, 0, 0, 1],
                             P=[fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0])


def _annotations(t: int, kind: str, boxes: Boxes | None, frame: int) -> ImageAnnotations:
    """One image's boxes of ``kind`` as closed outlines in the kind's colour (empty, ``covered`` false, when the
    kind did not look at the frame); each outline's metadata holds its class, score and note."""
    colour = _rgba(np.array(COLOURS[kind]) / 255.0)
    stamp = _ts(t)
    out = ImageAnnotations(timestamp=stamp, metadata=_kv(kind=TITLES[kind], frame=frame,
                                                         covered=str(boxes is not None).lower()))
    if boxes is None:
        return out
    scores = boxes.scores.tolist() if boxes.scores is not None else None
    for k, ((x1, y1, x2, y2), cls) in enumerate(zip(boxes.boxes_xyxy_px.tolist(), boxes.class_id.tolist(),
                                                   strict=True)):
        p = out.points.add(type=PointsAnnotation.LINE_LOOP, thickness=2.0)
        p.timestamp.CopyFrom(stamp)
        p.outline_color.CopyFrom(colour)
        for x, y in ((x1, y1), (x2, y1), (x2, y2), (x1, y2)):
            p.points.add(x=x, y=y)
        p.metadata.add(key="class", value=class_name(cls))
        if scores is not None:
            p.metadata.add(key="score", value=f"{scores[k]:.3f}")
        if boxes.notes[k]:
            p.metadata.add(key="note", value=boxes.notes[k])
    return out


# ------------------------------------------------------------------------------------------- export


@dataclass(frozen=True)
class McapSummary:
    """What :func:`export_mcap` wrote: ``path``; ``counts`` messages per topic; ``schemas`` per topic; the first
    and last log times (ns, the drive's clock)."""

    path: Path
    counts: dict[str, int]
    schemas: dict[str, str]
    first_ns: int
    last_ns: int

    @property
    def n_messages(self) -> int:
        return sum(self.counts.values())


def export_mcap(drive: Drive, out: str | Path, *, overlays: Overlays | None = None,
                topics: Sequence[str] | None = None, t_from_ns: int | None = None, t_to_ns: int | None = None,
                compression: str = "zstd", progress: bool = False) -> McapSummary:
    """Write ``drive`` as one MCAP file at ``out`` (the module docstring), atomically; ``progress``: a bar over
    the seconds of driving written (a line every 30 s in a log, :mod:`rvd.progress`).

    ``topics``: shell patterns choosing topics (None: all of :func:`topics_of`); ``t_from_ns`` / ``t_to_ns``: the
    time range kept, inclusive (None: the whole drive); ``compression``: of the MCAP's chunks, zstd, lz4 or none.
    """
    if compression not in COMPRESSIONS:
        raise UserError(f"--compression: must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")
    overlays = overlays or Overlays(drive)
    available = topics_of(drive, overlays)
    chosen = select_topics(list(available), topics)
    lo = 0 if t_from_ns is None else int(t_from_ns)
    hi = np.iinfo(np.int64).max if t_to_ns is None else int(t_to_ns)
    if hi < lo:
        raise UserError(f"--from/--to: the range ends ({hi / 1e9:g} s) before it starts ({lo / 1e9:g} s)")
    sources = _Sources(drive, overlays, frozenset(chosen), lo, hi)
    counts = dict.fromkeys(chosen, 0)
    first = last = None
    out = Path(out)
    with atomic_path(out) as tmp, open(tmp, "wb") as stream:
        writer = Writer(stream, compression=COMPRESSIONS[compression])
        writer.add_metadata("rvd", _metadata(drive))
        driven_s = max(0, round((min(hi, int(drive.meta.get("duration_ns") or 0)) - lo) / 1e9))
        with progress_bar(total=driven_s, desc=f"mcap {drive.path.name}, seconds of driving", unit="s",
                          enabled=progress) as bar:
            for t, _, topic, message in sources.all():
                writer.write_message(topic, message, log_time=t, publish_time=t)
                counts[topic] += 1
                first = t if first is None else first
                last = t
                bar.update(max(0, min(driven_s, (t - lo) // 1_000_000_000) - bar.n))
        if first is None:  # raised inside the block: the temporary file is removed, nothing is left at out
            raise UserError(f"--from/--to: nothing of {drive.path} on the chosen topics in that time range")
        writer.finish()
    return McapSummary(out, counts, {t: available[t] for t in chosen}, int(first), int(last))


def _metadata(drive: Drive) -> dict[str, str]:
    meta = drive.meta
    scenario = meta.get("scenario")
    return {"source": "rvd drive", "drive": drive.path.name, "software_version": __version__,
            "drive_software_version": str(meta.get("software_version")), "seed": str(meta.get("seed")),
            "scenario": str(scenario.get("name") if isinstance(scenario, dict) else scenario),
            "duration_ns": str(meta.get("duration_ns")), "clock": "ns from the start of the drive",
            "radar_sources": ", ".join(f"{k} {v}" for k, v in RADAR_SOURCES.items()) + f", {SOURCE_UNKNOWN} unknown",
            "overlays": ", ".join(f"{k}: {TITLES[k]}" for k in KINDS)}
