"""The recorder's camera stage: the rig's cameras over one traffic run, each render a :class:`Shot`
(the image, its truth in the drive's columns, and the clutter boxes the emulated detector may mistake
for objects).

:class:`PyrenderCameras` is the stage on the pyrender renderer (:mod:`sensors.render`); tests pass a
cheap stand-in with the same :class:`CameraStage` protocol. A camera factory takes the rig, the
traffic run, the ``[cameras]`` settings and the seed, never the whole scenario, and ``look=`` (the
``[look]`` table) when the scenario has one.

:func:`default_cameras` (what ``record_drive`` uses) reuses the renderer's GL contexts between the
drives of one process (:mod:`sensors.render.contexts`): a worker recording many drives of one rig
builds them once; each drive still builds its own scene, meshes, light and noise, so a drive's
images and truth are the same whether it is the process's first or follows others.
``release_cached_renderers()`` (re-exported here) frees them; it also runs at exit.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from rvd import drive as rd
from rvd import geometry
from rvd.calibration import Rig
from sensors.render.config import CameraSettings
from sensors.render.contexts import release_cached_renderers
from sensors.render.look import LookSettings
from sensors.render.truth import box_corners_world, projected_rects
from sim.state import ACTOR_CLASSES, ROADSIDE_KINDS, TrafficRun, WorldState


@dataclass(frozen=True)
class Shot:
    """One camera's output for one instant.

    ``rgb`` (H, W, 3) uint8; ``truth`` a dict of the :class:`rvd.drive.CameraTruth` row columns
    (``actor_id``, ``actor_class``, ``class_id``, ``boxes_xyxy_px``, ``visibility``, ``visible_px``,
    ``truncation``, ``center_cam_m``, ``size_m``, ``yaw_ego_rad``, ``range_m``, ``contrast``,
    ``background_luma``, ``perceivable``), one row per visible actor;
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


#: Builds the camera stage of one run: ``factory(rig, traffic, camera_settings, seed)``.
CameraFactory = Callable[[Rig, TrafficRun, CameraSettings, int], CameraStage]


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
    ``reuse_contexts``: borrow the renderer's GL contexts from the process's pool and give them back
    on :meth:`close` (see the module docstring), rather than build and destroy them.
    """

    def __init__(self, rig: Rig, traffic: TrafficRun, settings: CameraSettings, seed: int, *,
                 reuse_contexts: bool = False, look: LookSettings | None = None) -> None:
        # pyrender and its EGL context load only when a drive is rendered (tests use stand-in cameras).
        from sensors.render.renderer import CameraRenderer

        self.rig = rig
        self._renderer = CameraRenderer(rig, traffic.static_world, settings, seed=seed, actor_ids=traffic.actor_ids,
                                        actor_classes=traffic.classes, actor_sizes_m=traffic.size_m,
                                        reuse_contexts=reuse_contexts, look=look)
        self._look_given = look is not None
        self._traffic = traffic
        self._signals = look is not None and self._renderer.look.lamps
        sw = traffic.static_world
        kinds = np.asarray(sw.object_kinds, dtype=np.int64).reshape(-1)
        keep = np.isin(kinds, [ROADSIDE_KINDS.index(k) for k in CLUTTER_KINDS])
        pose = np.asarray(sw.object_pose, dtype=np.float64).reshape(-1, 4)[keep]
        size = np.asarray(sw.object_size_m, dtype=np.float64).reshape(-1, 3)[keep]
        self._clutter_corners_world = box_corners_world(pose, size)  # (C, 8, 3)
        self._clutter_centre_world = pose[:, :3] + np.column_stack([np.zeros((len(pose), 2)), size[:, 2] / 2])

    def conditions(self) -> dict[str, Any]:
        drawn = dataclasses.asdict(self._renderer.conditions)
        if self._look_given:  # a scenario with a [look] table records its draw; one without stays as it was
            drawn["look"] = self._renderer.look.to_dict()
        return drawn

    def close(self) -> None:
        """Release the drive's renderer: its scene and meshes go; its GL contexts are destroyed, or
        handed back to the pool with ``reuse_contexts``."""
        try:
            self._renderer.close()
        except Exception as exc:  # GL teardown cannot spoil frames already written; say so and go on
            warnings.warn(f"camera renderer: closing the GL contexts failed: {exc!r}", RuntimeWarning, stacklevel=2)

    def render(self, world: WorldState) -> dict[str, Shot]:
        label = np.array([rd.LABEL_CLASS_OF_ACTOR[c] for c in ACTOR_CLASSES], dtype=np.int64)
        T_world_from_ego = geometry.pose_2d(world.ego_pose[0], world.ego_pose[1], world.ego_pose[3],
                                            world.ego_pose[2])[0]
        signals = self._vehicle_signals(world) if self._signals else None
        shots = {}
        for cam in self.rig.cameras:
            frame = self._renderer.render(cam.name, world, signals)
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

    def _vehicle_signals(self, world: WorldState) -> np.ndarray:
        """Brake and indicator flags of the world's actors (sensors.render.lighting.vehicle_signals), from the
        traffic's velocities now and a quarter of a second before."""
        from sensors.render.lighting import vehicle_signals

        dt_ns = 250_000_000
        before = self._traffic.state_at(max(0, int(world.t_ns) - dt_ns))
        dt_s = (int(world.t_ns) - int(before.t_ns)) / 1e9
        if dt_s <= 0:
            return np.zeros(len(world.actor_ids), np.int64)
        return vehicle_signals(world.actor_ids, world.pose, world.velocity_mps, before.actor_ids,
                               before.velocity_mps, dt_s, int(world.t_ns))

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
        if cam.intrinsics.has_distortion:  # through the lens (NaN beyond its field: dropped)
            rects = cam.distort_boxes(rects)
            rects = rects[np.isfinite(rects).all(axis=1)]
        boxes = np.column_stack([np.clip(rects[:, 0], 0, w), np.clip(rects[:, 1], 0, h),
                                 np.clip(rects[:, 2], 0, w), np.clip(rects[:, 3], 0, h)])
        ok = (boxes[:, 2] - boxes[:, 0] >= 1.0) & (boxes[:, 3] - boxes[:, 1] >= _CLUTTER_MIN_HEIGHT_PX)
        return boxes[ok]


def default_cameras(rig: Rig, traffic: TrafficRun, settings: CameraSettings, seed: int, *,
                    look: LookSettings | None = None) -> CameraStage:
    """The pyrender camera stage (:class:`PyrenderCameras`) for this run, on GL contexts reused between
    the drives of this process (``reuse_contexts=True``), with the scenario's ``[look]``."""
    return PyrenderCameras(rig, traffic, settings, seed, reuse_contexts=True, look=look)


__all__ = ["CLUTTER_KINDS", "CameraFactory", "CameraStage", "PyrenderCameras", "Shot", "default_cameras",
           "release_cached_renderers"]
