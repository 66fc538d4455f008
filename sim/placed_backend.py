"""The stress-test traffic: vehicles at controlled distances ahead of the ego on a straight road.

``backend = "placed"`` (:class:`~sim.config.PlacedConfig`, docs/stress.md "The stress scenarios").
Nothing here is simulated: every pose is closed-form, so the truth of a stress drive is known by
construction and its distances are the ones the scenario asked for.

World frame (docs/architecture.md, "Frames, units, time"): the road runs along +x; lane ``l``
(0 the right-most) has its centre at ``y = l * lane_width_m``; the ego starts at
``x = [ego] start_offset_m`` in lane ``[ego] start_lane`` and drives at ``target_speed_mps``. The
vehicles of distance ``i`` stand at ``x_ego(0) + distances_m[i]``, each in the lane where the
nearer vehicles hide it least as seen from the ego (:func:`choose_lanes`), offset sideways by a
uniform draw in ``[-lateral_jitter_m, lateral_jitter_m]``, and move at the ego's speed plus a
uniform draw from ``relative_speed_mps``. Classes and sizes come from ``[traffic] class_mix`` (road
vehicles only). All draws come from :data:`~sim.streams.Stream.PLACED_TRAFFIC`, so the same seed
gives the same vehicles for every duration.
"""

from __future__ import annotations

import numpy as np

from sim.actors import EGO_SIZE_M, ROAD_VEHICLE_CLASSES, sample_classes, sample_sizes
from sim.backend import Tick
from sim.config import EgoConfig, TrafficConfig, WorldConfig
from sim.errors import TrafficError
from sim.state import StaticWorld
from sim.static_world import RoadGeometry, build_static_world
from sim.streams import Stream, stream_rng

#: Road behind the ego's start and beyond the farthest vehicle's reach, metres.
ROAD_BEHIND_M = 100.0
ROAD_BEYOND_M = 400.0
#: The smallest bumper-to-bumper gap allowed over the horizon (ego to a vehicle, or two vehicles of one lane), m.
MIN_GAP_M = 4.0


def _covered(interval: tuple[float, float], nearer: list[tuple[float, float]]) -> float:
    """The fraction of the bearing ``interval`` (lo, hi) covered by the union of ``nearer`` intervals."""
    lo, hi = interval
    cuts = sorted((max(a, lo), min(b, hi)) for a, b in nearer if b > lo and a < hi)
    covered, reach = 0.0, lo
    for a, b in cuts:
        if b > reach:
            covered += b - max(a, reach)
            reach = b
    return covered / (hi - lo)


def choose_lanes(distance_m: np.ndarray, width_m: np.ndarray, lanes: int, lane_width_m: float,
                 ego_lane: int) -> np.ndarray:
    """(n,) the lane of each vehicle, greedily in order of distance: the lane in which it is hidden
    least, seen from the ego's centre line, by the vehicles nearer than it (bearing intervals
    ``(y - w/2) / d .. (y + w/2) / d``), no two vehicles of one distance in one lane; ties go to the
    lane farthest from the ego's (so the near vehicles leave the middle of the view to the far ones),
    then to the right-most.

    ``distance_m`` (n,) in increasing order (the vehicles of one distance together), ``width_m`` (n,).
    """
    out = np.empty(len(distance_m), dtype=np.int64)
    placed: list[tuple[float, float]] = []
    taken: dict[float, set[int]] = {}
    for j, (d, w) in enumerate(zip(distance_m, width_m, strict=True)):
        used = taken.setdefault(float(d), set())
        offsets = (np.arange(lanes) - ego_lane) * lane_width_m
        nearer = [iv for iv, dd in placed if dd < d]
        cost = [(_covered(((y - w / 2) / d, (y + w / 2) / d), nearer), -abs(lane - ego_lane), lane)
                for lane, y in enumerate(offsets) if lane not in used]
        lane = min(cost)[2]
        used.add(lane)
        y = offsets[lane]
        placed.append((((y - w / 2) / d, (y + w / 2) / d), float(d)))
        out[j] = lane
    return out


class PlacedBackend:
    """Closed-form traffic of :class:`~sim.config.PlacedConfig`; the :class:`~sim.backend.TrafficBackend` API."""

    name = "placed"

    def __init__(self, traffic: TrafficConfig, ego: EgoConfig, world: WorldConfig, seed: int,
                 horizon_s: float = 0.0) -> None:
        cfg = traffic.placed
        assert cfg is not None  # TrafficConfig fills the default in
        if ego.start_lane >= cfg.lanes_count:
            raise TrafficError(f"ego.start_lane: {ego.start_lane} is not a lane of the placed road "
                               f"(traffic.placed.lanes_count = {cfg.lanes_count})")
        self.tick_s = float(traffic.tick_s)
        self._world = world
        self._seed = int(seed)
        self._speed = float(ego.target_speed_mps)
        self._lane_width = float(cfg.lane_width_m)
        self._lanes = int(cfg.lanes_count)
        self._ego_xy0 = np.array([float(ego.start_offset_m), ego.start_lane * self._lane_width])
        distances = np.asarray(cfg.distances_m, dtype=np.float64)
        i, k = np.meshgrid(np.arange(len(distances)), np.arange(cfg.per_distance), indexing="ij")
        i, k = i.ravel(), k.ravel()
        n = i.size
        rng = stream_rng(self._seed, Stream.PLACED_TRAFFIC)
        try:
            self._classes = sample_classes(traffic.class_mix, n, rng, ROAD_VEHICLE_CLASSES)
        except ValueError as exc:
            raise TrafficError(f"traffic.{exc} (the placed road has only {', '.join(ROAD_VEHICLE_CLASSES)})") from None
        self._sizes = sample_sizes(self._classes, rng)
        jitter = rng.uniform(-cfg.lateral_jitter_m, cfg.lateral_jitter_m, n)
        lo, hi = cfg.relative_speed_mps
        self._relative_mps = rng.uniform(lo, hi, n)
        self.lane_of = choose_lanes(distances[i], self._sizes[:, 1], self._lanes, self._lane_width, ego.start_lane)
        #: (n,) the distance ahead of the ego each vehicle was placed at (t = 0), metres.
        self.placed_distance_m = distances[i]
        self._xy0 = np.column_stack([self._ego_xy0[0] + distances[i], self.lane_of * self._lane_width + jitter])
        self._keys = [f"pl{j}" for j in range(n)]
        self._horizon_s = max(float(horizon_s), 0.0)
        self._check_gaps()
        self._tick = 0

    def _check_gaps(self) -> None:
        """Refuse a placement in which a vehicle would reach the ego or another vehicle of its lane
        within the horizon (motion is linear, so the ends of the horizon are enough)."""
        half = self._sizes[:, 0] / 2
        ego_half = EGO_SIZE_M[0] / 2
        for t in (0.0, self._horizon_s):
            x = self._xy0[:, 0] + self._relative_mps * t - self._ego_xy0[0]
            same_lane = self.lane_of == round(self._ego_xy0[1] / self._lane_width)
            gap_ego = x - half - ego_half
            if np.any(same_lane & (gap_ego < MIN_GAP_M)):
                raise TrafficError("traffic.placed.distances_m: a vehicle in the ego's lane comes closer than "
                                   f"{MIN_GAP_M} m to the ego within {self._horizon_s} s (nearest distance or "
                                   "relative_speed_mps too small)")
            for lane in range(self._lanes):
                idx = np.flatnonzero(self.lane_of == lane)
                order = idx[np.argsort(x[idx])]
                gaps = np.diff(x[order]) - half[order][1:] - half[order][:-1]
                if np.any(gaps < MIN_GAP_M):
                    raise TrafficError("traffic.placed.distances_m: two vehicles of one lane come closer than "
                                       f"{MIN_GAP_M} m within {self._horizon_s} s (distances too close for the "
                                       "vehicles' lengths, or relative_speed_mps too wide)")

    def ego_size_m(self) -> np.ndarray:
        return np.array(EGO_SIZE_M, dtype=np.float64)

    def step(self) -> Tick:
        t = self._tick * self.tick_s
        self._tick += 1
        n = len(self._keys)
        x = self._xy0[:, 0] + (self._speed + self._relative_mps) * t
        pose = np.column_stack([x, self._xy0[:, 1], np.zeros(n), np.zeros(n)])
        velocity = np.column_stack([self._speed + self._relative_mps, np.zeros(n), np.zeros(n)])
        ego_pose = np.array([self._ego_xy0[0] + self._speed * t, self._ego_xy0[1], 0.0, 0.0])
        return Tick(keys=self._keys, classes=self._classes, size_m=self._sizes, pose=pose, velocity_mps=velocity,
                    ego_pose=ego_pose, ego_velocity_mps=np.array([self._speed, 0.0, 0.0]))

    def road_geometry(self) -> RoadGeometry:
        """The straight road over the horizon's reach, world frame: one polygon, the lane markings
        (dashed between lanes, solid at the edges) and the two edges as roadside lines."""
        reach = (self._speed + max(0.0, float(self._relative_mps.max(initial=0.0)))) * self._horizon_s
        x0 = float(self._ego_xy0[0]) - ROAD_BEHIND_M
        x1 = float(self._xy0[:, 0].max(initial=self._ego_xy0[0])) + reach + ROAD_BEYOND_M
        w = self._lane_width
        y_lo, y_hi = -w / 2, (self._lanes - 0.5) * w
        road = np.array([[x0, y_lo], [x1, y_lo], [x1, y_hi], [x0, y_hi]])
        markings = [(np.array([[x0, y], [x1, y]]), 0.0 < j < self._lanes)
                    for j, y in enumerate(y_lo + w * np.arange(self._lanes + 1))]
        right_edge = np.array([[x0, y_lo], [x1, y_lo]])   # outside (world -y) on the right of travel
        left_edge = np.array([[x1, y_hi], [x0, y_hi]])    # driven backwards: outside on its right
        return RoadGeometry(road_polygons=[road], markings=markings, roadside=[right_edge, left_edge],
                            guard_rail_lines=[right_edge, left_edge])

    def static_world(self, extent_m: tuple[float, float, float, float]) -> StaticWorld:
        """The road over the extent fixed at construction (start and horizon), whatever part a run used."""
        del extent_m
        return build_static_world(self.road_geometry(), self._world, stream_rng(self._seed, Stream.STATIC_WORLD))

    def close(self) -> None:
        """Nothing to stop."""
