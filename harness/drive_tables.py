"""The drive's tables from what the harness simulated: the radar's scans and their truth, every actor
of the traffic run, the static world, the ego's poses, the cameras' truth. Each function turns one
simulation output into one :mod:`rvd.drive` table (the schema is defined there, once).
"""

from __future__ import annotations

import numpy as np

from rvd import drive as rd
from sensors import radar as rm
from sim.state import StaticWorld, TrafficRun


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
                         yaw_rate_rad_s=traffic.yaw_rate_rad_s[tick, actor],
                         tangent_mps=traffic.tangent_mps[tick, actor])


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


def ego_pose_table(traffic: TrafficRun) -> rd.EgoPoses:
    """The true ego trajectory at the traffic ticks."""
    return rd.EgoPoses(t_ns=traffic.times_ns, pose=traffic.ego_pose, velocity_mps=traffic.ego_velocity_mps,
                       yaw_rate_rad_s=traffic.ego_yaw_rate_rad_s, tangent_mps=traffic.ego_tangent_mps)


_TRUTH_COLUMNS = ("actor_id", "actor_class", "class_id", "boxes_xyxy_px", "visibility", "visible_px", "truncation",
                  "center_cam_m", "size_m", "yaw_ego_rad", "range_m", "contrast", "background_luma",
                  "perceivable")
_TRUTH_TAILS = {"boxes_xyxy_px": (4,), "center_cam_m": (3,), "size_m": (3,)}


def camera_truth_table(frames: np.ndarray, rows: list[dict[str, np.ndarray]]) -> rd.CameraTruth:
    """One camera's truth table from the rendered frames (K,) and a dict of columns per frame (with
    ``frame_index``), as :class:`harness.camera_stage.Shot` gives them."""
    def cat(name: str) -> np.ndarray:
        parts = [np.asarray(r[name]) for r in rows]
        tail = _TRUTH_TAILS.get(name, ())
        return np.concatenate(parts).reshape(-1, *tail) if parts else np.zeros((0, *tail))

    return rd.CameraTruth(frames=frames, frame_index=cat("frame_index"), **{c: cat(c) for c in _TRUTH_COLUMNS})


def stack_clutter(rows: list[tuple[int, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """(frame index (C,) int64, boxes (C, 4)) from (frame index, boxes) per frame."""
    boxes = [np.asarray(b, dtype=np.float64).reshape(-1, 4) for _, b in rows]
    index = [np.full(len(b), i, np.int64) for (i, _), b in zip(rows, boxes, strict=True)]
    if not boxes:
        return np.zeros(0, np.int64), np.zeros((0, 4))
    return np.concatenate(index), np.concatenate(boxes)


