"""The recorder: one scenario in, one Drive out (``rvd simulate``; DESIGN.md, Data flow).

Stages, each timed (``StageTimes``):

1. **traffic**: :func:`sim.run_traffic` gives every tick of the run (a :class:`sim.state.TrafficRun`).
2. **clocks**: camera and radar timestamps from :mod:`sensors.clocks` (never in sync).
3. **radar**: one :class:`sensors.radar.RadarModel` scan per radar tick of the world interpolated at
   that instant (``TrafficRun.state_at``), each with its own Generator (``sensors.radar.scan_rng``).
4. **egomotion**: the simulated stereo VO (:mod:`sensors.egomotion`) at every camera timestamp.
5. **render**: every camera of the rig renders the frames chosen by ``[recording] render_frames``:
   ``"all"``, or ``"selected"``: only the frames :func:`rvd.frame_selection.select_frames` keeps
   (paper III-E: within 10 ms of a radar scan, then every 5th), about 1 in 15 of the camera frames,
   since rendering dominates the cost. Timestamps of every frame are recorded either way and meta
   says which mode was used. Each render gives the frame and its truth (visible box, visibility,
   truncation, 3D box per actor).
6. **detector**: the emulated labelling detector (:mod:`sensors.detector_emulation`) on the rendered
   frames of the ``[detector] cameras``.
7. **write**: a :class:`rvd.drive.DriveWriter`: atomic files, manifest last. PNG encoding runs in a
   worker thread while the next frame set renders; the stage's time is what the main thread spends
   on writing and waiting for encodes.

``render_setup`` (building the meshes and GL contexts, once per drive) is timed apart from ``render``.

Randomness: every stage draws from its own Generator seeded by ``[scenario seed, stream id, ...]``,
so the same scenario and seed give the same drive, byte for byte.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np

import sim
from rvd import drive as rd
from rvd import geometry
from rvd.calibration import Rig
from rvd.frame_selection import select_frames
from rvd.typed_config import check_range, to_dict
from sensors import radar as rm
from sensors.clocks import sensor_timestamps_ns
from sensors.detector_emulation import emulate_frames
from sensors.egomotion import build_estimator, egomotion_rng, true_motion_sequence
from sensors.render.truth import box_corners_world, projected_rects
from sensors.rig import build_rig
from sim.state import ACTOR_CLASSES, ROADSIDE_KINDS, StaticWorld, TrafficRun, WorldState
from sim.streams import Stream, stream_rng

if TYPE_CHECKING:
    from sensors.scenario import Scenario

_CAMERA_NUMBER = {"camera_a": 0, "camera_b": 1, "camera_right": 2}


def detector_rng(seed: int, camera: str) -> Callable[[int], np.random.Generator]:
    """The emulated detector's Generator for each frame of ``camera`` (``Stream.DETECTOR``, camera, frame),
    so a frame's detections do not depend on which other frames were rendered."""
    number = _CAMERA_NUMBER[camera]
    return lambda frame: stream_rng(seed, Stream.DETECTOR, number, frame)


@dataclass(frozen=True)
class RecordingSettings:
    """``[recording]``: what the recorder renders and writes.

    ``render_frames``: ``"all"`` renders every camera frame; ``"selected"`` only those
    :func:`rvd.frame_selection.select_frames` keeps against the radar timestamps with
    ``selection_max_offset_ms`` and ``selection_every`` (the values labelling will use; the paper's
    10 ms and 5). Unrendered frames keep their timestamps; meta records the mode.
    ``png_compression``: zlib level of the lossless PNGs (0-9; 1 is fast and near the smallest).
    """

    render_frames: Literal["all", "selected"] = "all"
    selection_max_offset_ms: float = 10.0
    selection_every: int = 5
    png_compression: int = 1

    def __post_init__(self) -> None:
        check_range("selection_max_offset_ms", self.selection_max_offset_ms, 0.0, 1000.0)
        if not isinstance(self.selection_every, int) or self.selection_every < 1:
            raise ValueError(f"selection_every: must be an integer >= 1, got {self.selection_every!r}")
        if not isinstance(self.png_compression, int) or not 0 <= self.png_compression <= 9:
            raise ValueError(f"png_compression: must be an integer in [0, 9], got {self.png_compression!r}")


@dataclass(frozen=True)
class Shot:
    """One camera's output for one instant.

    ``rgb`` (H, W, 3) uint8; ``truth`` a dict of the :class:`rvd.drive.CameraTruth` row columns
    (``actor_id``, ``actor_class``, ``class_id``, ``boxes_xyxy_px``, ``visibility``, ``visible_px``,
    ``truncation``, ``center_cam_m``, ``size_m``, ``yaw_ego_rad``, ``range_m``), one row per visible actor;
    ``clutter_boxes_xyxy_px`` (C, 4) boxes of static roadside objects in view (where the emulated
    detector puts some of its false positives).
    """

    rgb: np.ndarray
    truth: dict[str, np.ndarray]
    clutter_boxes_xyxy_px: np.ndarray


class CameraStage(Protocol):
    """The cameras of a rig for one run: ``render(world)`` gives a :class:`Shot` per camera name."""

    def render(self, world: WorldState) -> Mapping[str, Shot]: ...

    def conditions(self) -> dict[str, Any]: ...

    def close(self) -> None: ...


CameraFactory = Callable[["Scenario", Rig, TrafficRun], CameraStage]

STAGES = ("traffic", "radar", "egomotion", "render_setup", "render", "detector", "write")


@dataclass
class StageTimes:
    """Wall-clock seconds per stage of one recording, and how many frame sets were rendered."""

    seconds: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))
    frame_sets: int = 0
    radar_scans: int = 0

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start

    @property
    def total_s(self) -> float:
        return sum(self.seconds.values())


def frames_to_render(camera_t_ns: np.ndarray, radar_t_ns: np.ndarray, settings: RecordingSettings) -> np.ndarray:
    """Indices (K,) int64 of the camera frames to render under ``settings``."""
    if settings.render_frames == "all":
        return np.arange(len(camera_t_ns), dtype=np.int64)
    return select_frames(camera_t_ns, radar_t_ns, max_offset_ns=round(settings.selection_max_offset_ms * 1e6),
                         every=settings.selection_every)


def radar_tables(stacked: dict[str, np.ndarray]) -> tuple[rd.RadarScans, rd.RadarTruth]:
    """The drive's radar tables from :func:`sensors.radar.stack_scans`' flat arrays.

    ``truth_source`` (actor id >= 0, or -1 clutter, -2 ghost, -3 false alarm) becomes the drive's
    ``source`` code, ``source_actor_id`` (a ghost keeps the actor it mirrors: ``truth_object``) and
    ``source_object`` (clutter: the static object's row); the merged returns likewise.
    """
    def codes(src: np.ndarray, obj: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        source = np.select([src >= 0, src == rm.TRUTH_STATIC_CLUTTER, src == rm.TRUTH_GHOST],
                           [rd.SOURCE_ACTOR, rd.SOURCE_CLUTTER, rd.SOURCE_GHOST], rd.SOURCE_FALSE_ALARM)
        actor = np.where(src >= 0, src, np.where(src == rm.TRUTH_GHOST, obj, -1))
        static = np.where(src == rm.TRUTH_STATIC_CLUTTER, obj, -1)
        return source, actor, static

    scans = rd.RadarScans(t_ns=stacked["t_ns"], scan_index=stacked["scan_index"], beam=stacked["beam"],
                          range_m=stacked["range_m"], azimuth_rad=stacked["azimuth_rad"],
                          range_rate_mps=stacked["range_rate_mps"], amplitude_db=stacked["amplitude_db"])
    source, actor, static = codes(stacked["truth_source"], stacked["truth_object"])
    m_source, m_actor, m_static = codes(stacked["merged_truth_source"], stacked["merged_truth_object"])
    truth = rd.RadarTruth(
        source=source, source_actor_id=actor, source_object=static, true_range_m=stacked["true_range_m"],
        true_azimuth_rad=stacked["true_azimuth_rad"], true_range_rate_mps=stacked["true_range_rate_mps"],
        merged_row=stacked["merged_row"], merged_source=m_source, merged_actor_id=m_actor, merged_object=m_static,
        merged_true_range_m=stacked["merged_true_range_m"], merged_true_azimuth_rad=stacked["merged_true_azimuth_rad"],
        merged_true_range_rate_mps=stacked["merged_true_range_rate_mps"])
    return scans, truth


def actor_truth_table(traffic: TrafficRun) -> rd.ActorTruth:
    """Every actor of the traffic run at every tick it is present, as the drive's flat table."""
    tick, actor = np.nonzero(traffic.present)  # row-major: sorted by tick, then actor
    return rd.ActorTruth(t_ns=traffic.times_ns, actor_id=traffic.actor_ids, actor_class=traffic.classes,
                         size_m=traffic.size_m, tick_index=tick, actor_index=actor,
                         pose=traffic.pose[tick, actor], velocity_mps=traffic.velocity_mps[tick, actor],
                         yaw_rate_rad_s=traffic.yaw_rate_rad_s[tick, actor])


def static_world_table(world: StaticWorld, rcs_dbsm: np.ndarray) -> rd.StaticWorldTruth:
    """The static world as the drive's table; ``rcs_dbsm`` (K,) the radar's RCS of each object."""
    def flat(polylines: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        pts = [np.asarray(p, dtype=np.float64).reshape(-1, np.asarray(p).shape[-1]) for p in polylines]
        pts = [np.column_stack([p[:, :2], p[:, 2] if p.shape[1] > 2 else np.zeros(len(p))]) for p in pts]
        index = np.repeat(np.arange(len(pts), dtype=np.int64), [len(p) for p in pts])
        return index, (np.concatenate(pts) if pts else np.zeros((0, 3)))

    road_i, road_p = flat(world.road_polygons)
    side_i, side_p = flat(world.sidewalk_polygons)
    mark_i, mark_p = flat([m.points_m for m in world.lane_markings])
    return rd.StaticWorldTruth(
        kind=np.asarray(world.object_kinds, dtype=np.int64).reshape(-1),
        pose=np.asarray(world.object_pose, dtype=np.float64).reshape(-1, 4),
        size_m=np.asarray(world.object_size_m, dtype=np.float64).reshape(-1, 3), rcs_dbsm=rcs_dbsm,
        road_polygon=road_i, road_points_m=road_p, sidewalk_polygon=side_i, sidewalk_points_m=side_p,
        marking_line=mark_i, marking_points_m=mark_p,
        marking_width_m=np.array([m.width_m for m in world.lane_markings], dtype=np.float64),
        marking_dashed=np.array([m.dashed for m in world.lane_markings], dtype=bool))


def ego_pose_table(traffic: Any) -> rd.EgoPoses:
    """The true ego trajectory at the traffic ticks."""
    return rd.EgoPoses(t_ns=traffic.times_ns, pose=traffic.ego_pose, velocity_mps=traffic.ego_velocity_mps,
                       yaw_rate_rad_s=traffic.ego_yaw_rate_rad_s)


def _detector_cameras(scenario: Scenario, rig_names: tuple[str, ...]) -> tuple[str, ...]:
    det = scenario.detector
    if not det.enabled:
        return ()
    return tuple(c for c in det.cameras if c in rig_names)


def record_drive(scenario: Scenario, out: str | Path, *, force: bool = False, progress: bool = False,
                 times: StageTimes | None = None, on_frame: Callable[[int, int], None] | None = None,
                 camera_factory: CameraFactory | None = None) -> Path:
    """Run ``scenario`` and write its drive to ``out`` (see the module docstring); returns ``out``.

    ``force`` replaces an existing drive. ``progress`` shows a tqdm bar over the frames rendered.
    ``times`` collects per-stage wall-clock times. ``on_frame(done, total)`` is called after each
    rendered frame set (tests use it to interrupt a run). ``camera_factory(scenario, rig, traffic)``
    builds the camera stage (default: :func:`default_cameras`, the pyrender renderer).
    """
    times = times if times is not None else StageTimes()
    seed = scenario.seed
    rig = build_rig(scenario.rig)
    names = tuple(c.name for c in rig.cameras)
    recording: RecordingSettings = scenario.recording
    out = Path(out)

    # The writer checks the destination first, so a refused --force costs nothing.
    with rd.DriveWriter(out, force=force) as writer:
        writer.write_calibration(rig)
        with times.stage("traffic"):
            traffic = sim.run_traffic(scenario.traffic, scenario.ego, scenario.world, scenario.duration_s, seed,
                                      horizon_s=scenario.horizon_s)
        duration_ns = traffic.duration_ns
        clock = sensor_timestamps_ns(scenario.clocks, duration_ns, seed)
        cam_t, radar_t = clock["camera"], clock["radar"]

        with times.stage("radar"):
            model = rm.RadarModel(scenario.radar, rig.radar, traffic.static_world, seed=seed)
            scans = [model.scan(traffic.state_at(int(t)), model.scan_rng(i)) for i, t in enumerate(radar_t)]
            radar_scans, radar_truth = radar_tables(rm.stack_scans(scans))
            times.radar_scans = len(scans)

        with times.stage("egomotion"):
            states = [traffic.state_at(int(t)) for t in cam_t]
            estimator = build_estimator(scenario.egomotion)
            est = estimator.estimate(true_motion_sequence(states), egomotion_rng(seed))
            egomotion = rd.EgoMotion(t_ns=est.t_ns, velocity_mps=est.velocity_mps, yaw_rate_rad_s=est.yaw_rate_rad_s)

        render_idx = frames_to_render(cam_t, radar_t, recording)
        truth_rows: dict[str, list[dict[str, np.ndarray]]] = {n: [] for n in names}
        clutter_rows: dict[str, list[tuple[int, np.ndarray]]] = {n: [] for n in names}
        with times.stage("render_setup"):  # meshes and GL contexts, once per drive
            cameras = (camera_factory or default_cameras)(scenario, rig, traffic)
        conditions = cameras.conditions()
        bar = _progress(len(render_idx), progress, f"simulate {scenario.name}")
        # PNG encoding (cv2 releases the GIL) runs in a worker thread while the next frame set
        # renders; at most a few frame sets wait, so memory stays bounded. File bytes do not
        # depend on the order in which they are written.
        encoder = ThreadPoolExecutor(max_workers=1, thread_name_prefix="png")
        pending: deque[tuple[str, int, Future[bytes]]] = deque()

        def drain(keep: int) -> None:
            while len(pending) > keep:
                name, index, future = pending.popleft()
                writer.write_frame_png(name, index, future.result())

        try:
            for done, i in enumerate(render_idx, start=1):
                with times.stage("render"):
                    shots = cameras.render(states[int(i)])
                with times.stage("write"):
                    for name in names:
                        shot = shots[name]
                        pending.append((name, int(i), encoder.submit(rd.png_bytes, shot.rgb,
                                                                     recording.png_compression)))
                        n = len(np.asarray(shot.truth["actor_id"]))
                        truth_rows[name].append({"frame_index": np.full(n, i, np.int64), **shot.truth})
                        clutter_rows[name].append((int(i), shot.clutter_boxes_xyxy_px))
                    drain(keep=2 * len(names))
                times.frame_sets += 1
                bar.update(1)
                if on_frame is not None:
                    on_frame(done, len(render_idx))
            with times.stage("write"):
                drain(keep=0)
        finally:
            encoder.shutdown(wait=True, cancel_futures=True)
            bar.close()
            cameras.close()

        with times.stage("write"):
            camera_truth = {n: _camera_truth_table(render_idx, truth_rows[n]) for n in names}

        detections: dict[str, rd.Detections] = {}
        with times.stage("detector"):
            for name in _detector_cameras(scenario, names):
                size = rig.camera(name).image_size
                t = camera_truth[name]
                cfi, cbox = _stack_clutter(clutter_rows[name])
                detections[name] = emulate_frames(
                    render_idx, t.frame_index, t.boxes_xyxy_px, t.class_id, t.visibility,
                    width_px=size.width_px, height_px=size.height_px, settings=scenario.detector,
                    frame_rng=detector_rng(seed, name), clutter_frame_index=cfi,
                    clutter_boxes_xyxy_px=cbox).detections

        with times.stage("write"):
            writer.write_meta(_meta(scenario, traffic, rig, cam_t, radar_t, render_idx, detections, conditions,
                                    ACTOR_CLASSES, ROADSIDE_KINDS))
            for name in names:
                writer.write_camera_timestamps(name, cam_t)
                writer.write_truth_camera(name, camera_truth[name])
            for name, det in detections.items():
                writer.write_detections(name, det)
            writer.write_radar(radar_scans)
            writer.write_truth_radar(radar_truth)
            writer.write_egomotion(egomotion)
            writer.write_truth_ego_poses(ego_pose_table(traffic))
            writer.write_truth_actors(actor_truth_table(traffic))
            writer.write_truth_static_world(static_world_table(traffic.static_world, model.object_rcs_dbsm()))
            writer.close()
    return out


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, enabled: bool, desc: str) -> Any:
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="frame set", dynamic_ncols=True)


_TRUTH_COLUMNS = ("actor_id", "actor_class", "class_id", "boxes_xyxy_px", "visibility", "visible_px", "truncation",
                  "center_cam_m", "size_m", "yaw_ego_rad", "range_m", "contrast", "background_luma",
                  "perceivable")
_TRUTH_TAILS = {"boxes_xyxy_px": (4,), "center_cam_m": (3,), "size_m": (3,)}


def _camera_truth_table(frames: np.ndarray, rows: list[dict[str, np.ndarray]]) -> rd.CameraTruth:
    def cat(name: str) -> np.ndarray:
        parts = [np.asarray(r[name]) for r in rows]
        tail = _TRUTH_TAILS.get(name, ())
        return np.concatenate(parts).reshape(-1, *tail) if parts else np.zeros((0, *tail))

    return rd.CameraTruth(frames=frames, frame_index=cat("frame_index"), **{c: cat(c) for c in _TRUTH_COLUMNS})


def _stack_clutter(rows: list[tuple[int, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    boxes = [np.asarray(b, dtype=np.float64).reshape(-1, 4) for _, b in rows]
    index = [np.full(len(b), i, np.int64) for (i, _), b in zip(rows, boxes, strict=True)]
    if not boxes:
        return np.zeros(0, np.int64), np.zeros((0, 4))
    return np.concatenate(index), np.concatenate(boxes)


def _meta(scenario: Scenario, traffic: Any, rig: Any, cam_t: np.ndarray, radar_t: np.ndarray,
          render_idx: np.ndarray, detections: dict[str, rd.Detections], conditions: dict[str, Any],
          actor_classes: tuple[str, ...], roadside_kinds: tuple[str, ...]) -> dict[str, Any]:
    rec: RecordingSettings = scenario.recording
    return {
        "scenario": scenario.to_dict(),
        "scenario_file": Path(scenario.source).name if scenario.source else None,
        "seed": scenario.seed,
        "duration_ns": int(traffic.duration_ns),
        "traffic": {"backend": traffic.backend, "tick_ns": int(traffic.tick_ns),
                    "n_actors": len(traffic.actor_ids), "horizon_s": scenario.horizon_s},
        "sensors": {
            "cameras": {c.name: {"n_frames": len(cam_t), "rate_hz": scenario.clocks.camera.rate_hz,
                                 "width_px": c.image_size.width_px, "height_px": c.image_size.height_px}
                        for c in rig.cameras},
            "radar": {"n_scans": len(radar_t), "rate_hz": scenario.clocks.radar.rate_hz,
                      "model": "delphi-esr-2.5-like", "settings": to_dict(scenario.radar)},
            "egomotion": {"estimator": scenario.egomotion.estimator, "rate": "camera frames",
                          "settings": to_dict(scenario.egomotion)},
            "clocks": to_dict(scenario.clocks),
        },
        "rendering": {
            "mode": rec.render_frames,
            "selection_max_offset_ns": round(rec.selection_max_offset_ms * 1e6),
            "selection_every": rec.selection_every,
            "n_rendered": len(render_idx),
            "conditions": conditions,
        },
        "detections": {
            "detector": "emulated-yolo-kitti",
            "cameras": sorted(detections),
            "settings": to_dict(scenario.detector),
        },
        "truth": {
            "actor_classes": list(actor_classes),
            "roadside_kinds": list(roadside_kinds),
            "label_classes": {str(k): v for k, v in rd.LABEL_CLASSES.items()},
            "radar_sources": {str(k): v for k, v in rd.RADAR_SOURCES.items()},
            "ego_size_m": [float(v) for v in traffic.ego_size_m],
        },
    }


#: Roadside kinds the emulated detector may mistake for objects (some of its false positives land on them).
CLUTTER_KINDS = ("pole", "sign", "tree")
#: Clutter farther than this, or smaller than this in the image, draws no false positive.
_CLUTTER_MAX_RANGE_M = 150.0
_CLUTTER_MIN_HEIGHT_PX = 4.0


class PyrenderCameras:
    """The camera stage on :class:`sensors.render.CameraRenderer` (pyrender, EGL).

    Every camera renders the same world state (the rig's cameras share one clock, as the paper's
    are synchronised). Truth is converted to the drive's columns; clutter boxes are the projected
    3D boxes of the static world's poles, signs and trees in front of the camera (no occlusion).
    """

    def __init__(self, scenario: Scenario, rig: Rig, traffic: TrafficRun) -> None:
        # pyrender and its EGL context load only when a drive is rendered (tests use stand-in cameras).
        from sensors.render.renderer import CameraRenderer

        self.rig = rig
        self._renderer = CameraRenderer(rig, traffic.static_world, scenario.cameras,
                                        seed=scenario.seed, actor_ids=traffic.actor_ids,
                                        actor_classes=traffic.classes, actor_sizes_m=traffic.size_m)
        sw = traffic.static_world
        kinds = np.asarray(sw.object_kinds, dtype=np.int64).reshape(-1)
        keep = np.isin(kinds, [ROADSIDE_KINDS.index(k) for k in CLUTTER_KINDS])
        pose = np.asarray(sw.object_pose, dtype=np.float64).reshape(-1, 4)[keep]
        size = np.asarray(sw.object_size_m, dtype=np.float64).reshape(-1, 3)[keep]
        self._clutter_corners_world = box_corners_world(pose, size)  # (C, 8, 3)
        self._clutter_centre_world = pose[:, :3] + np.column_stack([np.zeros((len(pose), 2)), size[:, 2] / 2])

    def conditions(self) -> dict[str, Any]:
        import dataclasses

        return dataclasses.asdict(self._renderer.conditions)

    def close(self) -> None:
        try:
            self._renderer.close()
        except Exception as exc:  # GL teardown cannot spoil frames already written; say so and go on
            import warnings

            warnings.warn(f"camera renderer: closing the GL contexts failed: {exc!r}", RuntimeWarning, stacklevel=2)

    def render(self, world: WorldState) -> dict[str, Shot]:
        label = np.array([rd.LABEL_CLASS_OF_ACTOR[c] for c in ACTOR_CLASSES], dtype=np.int64)
        T_world_from_ego = geometry.pose_2d(world.ego_pose[0], world.ego_pose[1], world.ego_pose[3],
                                            world.ego_pose[2])[0]
        shots = {}
        for cam in self.rig.cameras:
            frame = self._renderer.render(cam.name, world)
            t = frame.truth
            truth = {"actor_id": t.actor_ids, "actor_class": t.classes, "class_id": label[t.classes],
                     "boxes_xyxy_px": t.boxes_xyxy_px, "visibility": t.visibility, "visible_px": t.visible_px,
                     "truncation": t.truncation, "center_cam_m": t.box3d_centre_cam_m, "size_m": t.box3d_size_m,
                     "yaw_ego_rad": t.box3d_yaw_rad, "range_m": t.range_m,
                     # No background beside the box (NaN in the renderer's truth) is stored as -1.
                     "contrast": np.nan_to_num(t.contrast, nan=rd.NOT_MEASURED),
                     "background_luma": np.nan_to_num(t.background_luma, nan=rd.NOT_MEASURED),
                     "perceivable": t.perceivable}
            T_cam_from_world = cam.T_sensor_from_ego @ geometry.invert_transform(T_world_from_ego)
            shots[cam.name] = Shot(rgb=frame.rgb, truth=truth,
                                   clutter_boxes_xyxy_px=self._clutter_boxes(cam, T_cam_from_world, world))
        return shots

    def _clutter_boxes(self, cam: Any, T_cam_from_world: np.ndarray, world: WorldState) -> np.ndarray:
        if not len(self._clutter_corners_world):
            return np.zeros((0, 4))
        near = np.linalg.norm(self._clutter_centre_world[:, :2] - np.asarray(world.ego_pose[:2]), axis=1) \
            < _CLUTTER_MAX_RANGE_M
        if not near.any():
            return np.zeros((0, 4))
        c = self._clutter_corners_world[near]
        corners_cam = (c @ T_cam_from_world[:3, :3].T) + T_cam_from_world[:3, 3]
        rects, valid = projected_rects(cam.K, corners_cam, 0.5)
        w, h = cam.image_size.width_px, cam.image_size.height_px
        rects = rects[valid]
        boxes = np.column_stack([np.clip(rects[:, 0], 0, w), np.clip(rects[:, 1], 0, h),
                                 np.clip(rects[:, 2], 0, w), np.clip(rects[:, 3], 0, h)])
        ok = (boxes[:, 2] - boxes[:, 0] >= 1.0) & (boxes[:, 3] - boxes[:, 1] >= _CLUTTER_MIN_HEIGHT_PX)
        return boxes[ok]


def default_cameras(scenario: Scenario, rig: Rig, traffic: TrafficRun) -> CameraStage:
    """The pyrender camera stage (:class:`PyrenderCameras`) for this run."""
    return PyrenderCameras(scenario, rig, traffic)
