"""highway-env's highway behind :class:`sim.backend.TrafficBackend`.

highway-env (Leurent, 2018) simulates a straight multi-lane road with IDM/MOBIL traffic.
Here the ego is one of its IDM/MOBIL vehicles too (``IDMVehicle``, target speed from
``[ego]``), so it drives under highway-env's own behaviour model; we step the road
directly (``road.act(); road.step(dt)``) at the scenario's tick instead of going through
``env.step``, which would build observations and rewards nobody reads.

highway-env's vehicles are flat 5 x 2 m shapes: each actor gets a class and a 3-D size
drawn from the seeded :class:`~sim.config.ClassMix` (road classes only: bicycles and
pedestrians have no place on a motorway), and its length and width are written back into
the simulated vehicle so gaps and lane changes use the same body the sensors see.

Frames (DESIGN.md): highway-env's y points to the right of the road, so world y = -y(hw),
yaw = -heading, and lanes are numbered from the left; ``[ego] start_lane`` counts from
the right-most lane. Positions are highway-env's vehicle centre (its footprint centre).
"""

from __future__ import annotations

import numpy as np

from sim.actors import EGO_SIZE_M, ROAD_VEHICLE_CLASSES, sample_classes, sample_sizes
from sim.backend import Tick
from sim.config import EgoConfig, TrafficConfig, WorldConfig
from sim.errors import TrafficError
from sim.state import CLASS_INDEX, StaticWorld
from sim.static_world import RoadGeometry, build_static_world

#: Road kept either side of the part the run used (sensor range and then some), metres.
ROAD_MARGIN_M = 300.0
#: Classes that keep to lower target speeds on the motorway, and that speed's cap (m/s).
_SLOW_CLASSES = {"truck": 24.0, "bus": 26.0}


def make_env(traffic: TrafficConfig, ego: EgoConfig, seed: int):
    """The reset highway-env environment for the scenario (the bare backend, no adapter)."""
    try:
        import gymnasium as gym
        import highway_env  # noqa: F401  (registers the environments)
    except ImportError as exc:
        raise TrafficError(f"highway-env backend: cannot import {exc.name} (pip install highway-env)") from None
    cfg = traffic.highway_env
    assert cfg is not None  # filled in by TrafficConfig
    rate = round(1.0 / traffic.tick_s)
    lanes = cfg.lanes_count
    env = gym.make("highway-v0", config={
        "lanes_count": lanes,
        "vehicles_count": cfg.vehicles_count,
        "vehicles_density": cfg.vehicles_density,
        "initial_lane_id": lanes - 1 - min(ego.start_lane, lanes - 1),
        "simulation_frequency": rate,
        "policy_frequency": rate,
        "duration": 1e9,
        "offscreen_rendering": True,
    })
    env.reset(seed=int(seed))
    return env


class HighwayEnvBackend:
    """highway-env's highway, seeded; see the module docstring for the conventions."""

    name = "highway-env"

    def __init__(self, traffic: TrafficConfig, ego: EgoConfig, world: WorldConfig, seed: int,
                 horizon_s: float = 0.0) -> None:
        # The highway is 10 km long either way; horizon_s bounds the static world's extent.
        from highway_env.vehicle.behavior import IDMVehicle

        self.tick_s = float(traffic.tick_s)
        self._world = world
        self._seed = int(seed)
        self._env = make_env(traffic, ego, seed)
        env = self._env.unwrapped
        self._road = env.road
        cfg = traffic.highway_env
        for lane in self._road.network.lanes_list():
            lane.speed_limit = cfg.speed_limit_mps
        # The ego under highway-env's own behaviour model: replace the agent's vehicle by an
        # IDM/MOBIL vehicle in the same place.
        agent = env.vehicle
        ego_vehicle = IDMVehicle(self._road, agent.position, agent.heading, agent.speed,
                                 target_speed=float(ego.target_speed_mps))
        ego_vehicle.LENGTH, ego_vehicle.WIDTH = EGO_SIZE_M[0], EGO_SIZE_M[1]
        self._road.vehicles[self._road.vehicles.index(agent)] = ego_vehicle
        self._ego = ego_vehicle
        self._others = [v for v in self._road.vehicles if v is not ego_vehicle]
        rng = np.random.default_rng([self._seed, 1])  # class mix: its own stream, not highway-env's
        try:
            self._classes = sample_classes(traffic.class_mix, len(self._others), rng, ROAD_VEHICLE_CLASSES)
        except ValueError as exc:
            raise TrafficError(f"traffic.{exc} (highway-env has only {', '.join(ROAD_VEHICLE_CLASSES)})") from None
        self._sizes = sample_sizes(self._classes, rng)
        for v, c, size in zip(self._others, self._classes, self._sizes, strict=True):
            v.LENGTH, v.WIDTH = float(size[0]), float(size[1])
            cap = _SLOW_CLASSES.get(_CLASS_NAMES[c])
            if cap is not None:
                v.target_speed = min(v.target_speed, cap)
        self._keys = [f"hw{i}" for i in range(len(self._others))]
        self._started = False

    def ego_size_m(self) -> np.ndarray:
        return np.array(EGO_SIZE_M, dtype=np.float64)

    @staticmethod
    def _kinematics(vs: list) -> tuple[np.ndarray, np.ndarray]:
        """World poses (n, 4) and velocities (n, 3) of highway-env vehicles.

        The velocity is the direction of motion of highway-env's kinematic bicycle model,
        heading plus slip angle ``beta = atan(tan(steering) / 2)`` of the action about to be
        applied, so ``x(k+1) = x(k) + v(k) dt`` holds exactly as highway-env integrates it.
        """
        pos = np.array([v.position for v in vs], dtype=np.float64).reshape(-1, 2)
        heading = np.array([v.heading for v in vs], dtype=np.float64)
        speed = np.array([v.speed for v in vs], dtype=np.float64)
        steer = np.array([float(v.action.get("steering", 0.0)) if v.action else 0.0 for v in vs])
        steer = np.clip(steer, -vs[0].MAX_STEERING_ANGLE, vs[0].MAX_STEERING_ANGLE) if vs else steer
        course = heading + np.arctan(0.5 * np.tan(steer))
        n = len(vs)
        pose = np.column_stack([pos[:, 0], -pos[:, 1], np.zeros(n), -heading])
        vel = np.column_stack([speed * np.cos(course), -speed * np.sin(course), np.zeros(n)])
        return pose, vel

    def _state(self) -> Tick:
        pose, vel = self._kinematics(self._others)
        ego_pose, ego_vel = self._kinematics([self._ego])
        return Tick(keys=self._keys, classes=self._classes, size_m=self._sizes, pose=pose, velocity_mps=vel,
                    ego_pose=ego_pose[0], ego_velocity_mps=ego_vel[0])

    def step(self) -> Tick:
        # Decide the actions right after a step rather than right before the next: the
        # behaviour models read only the current state, so the dynamics are highway-env's,
        # and the recorded velocity can include the action's slip angle.
        if self._started:
            self._road.step(self.tick_s)
        self._road.act()
        self._started = True
        return self._state()

    def road_geometry(self, x_range_m: tuple[float, float]) -> RoadGeometry:
        """The straight road between ``x_range_m`` (world x), in the world frame."""
        lanes = self._road.network.lanes_list()
        x0, x1 = x_range_m
        polys, markings = [], []
        edges_y = []
        for lane in lanes:
            s0 = lane.local_coordinates(np.array([x0, lane.start[1]]))[0]
            s1 = lane.local_coordinates(np.array([x1, lane.start[1]]))[0]
            s = np.linspace(max(s0, 0.0), min(s1, lane.length), 2)
            w = lane.width_at(s[0])
            left = np.array([lane.position(si, -w / 2) for si in s])   # highway-env frame
            right = np.array([lane.position(si, w / 2) for si in s])
            left[:, 1] *= -1
            right[:, 1] *= -1
            # world: highway-env's "right" (+lateral) is world -y, i.e. the right of travel
            polys.append(np.concatenate([right, left[::-1]]))
            for boundary, line_type in ((left, lane.line_types[0]), (right, lane.line_types[1])):
                if int(line_type) == 0:  # LineType.NONE
                    continue
                markings.append((boundary, int(line_type) == 1))  # STRIPED -> dashed
            edges_y.extend([left[0, 1], right[0, 1]])
        y_lo, y_hi = min(edges_y), max(edges_y)
        right_edge = np.array([[x0, y_lo], [x1, y_lo]])          # outside (world -y) on the right
        left_edge = np.array([[x1, y_hi], [x0, y_hi]])           # driven backwards: outside on the right
        road = np.array([[x0, y_lo], [x1, y_lo], [x1, y_hi], [x0, y_hi]])
        # markings de-duplicated: neighbouring lanes share a boundary
        seen, uniq = set(), []
        for m, dashed in markings:
            key = round(float(m[0, 1]), 3)
            if key not in seen:
                seen.add(key)
                uniq.append((m, dashed))
        return RoadGeometry(road_polygons=[road], markings=uniq, roadside=[right_edge, left_edge],
                            guard_rail_lines=[right_edge, left_edge])

    def static_world(self, extent_m: tuple[float, float, float, float]) -> StaticWorld:
        lane = self._road.network.lanes_list()[0]
        x0 = max(extent_m[0] - ROAD_MARGIN_M, float(lane.start[0]))
        x1 = min(extent_m[2] + ROAD_MARGIN_M, float(lane.end[0]))
        rng = np.random.default_rng([self._seed, 2])
        return build_static_world(self.road_geometry((x0, x1)), self._world, rng)

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


_CLASS_NAMES = {i: n for n, i in CLASS_INDEX.items()}
