"""highway-env's highway behind :class:`sim.backend.TrafficBackend`.

highway-env (Leurent, 2018) simulates a straight multi-lane road with IDM/MOBIL traffic.
Here the ego is one of its IDM/MOBIL vehicles too (``IDMVehicle``, target speed from
``[ego]``), so it drives under highway-env's own behaviour model; we step the road
directly (``road.act(); road.step(dt)``) at the scenario's tick instead of going through
``env.step``, which would build observations and rewards nobody reads.

highway-env's vehicles are flat 5 x 2 m shapes: each actor gets a class and a 3-D size
drawn from the seeded :class:`~sim.config.ClassMix` (road classes only: bicycles and
pedestrians have no place on a motorway), and its length and width are written back into
the simulated vehicle (its bicycle model and collision shape; IDM's gaps are highway-env's,
centre to centre).

Frames (docs/architecture.md): highway-env's y points to the right of the road, so world y = -y(hw),
yaw = -heading, and lanes are numbered from the left; ``[ego] start_lane`` counts from
the right-most lane. Positions are highway-env's vehicle centre (its footprint centre).

Motion. highway-env's own lane keeping (``ControlledVehicle.steering_control``) is a cascade
of proportional controllers with time constants of 0.6 s (lateral position) and 0.2 s
(heading) whose steering angle, up to 60 degrees, is applied at once: a 4 m lane change asks
for some 30 m/s^2 in its first tick, and as the kinematic bicycle moves along heading plus
the steering's slip angle, the lateral speed jumps by metres per second from one tick to the
next (over 100 m/s^2 and 3 rad/s measured at the tick). IDM's acceleration, too, can jump
from +1 to -6 m/s^2 between ticks. Every vehicle here, the ego too, is a
:func:`smooth_vehicle_class` vehicle instead: highway-env's IDM and MOBIL decisions and its
kinematic bicycle, with a lateral controller that commands a bounded lateral acceleration,
actuators that reach the lateral and the longitudinal commands at a bounded jerk, and the
heading's equation solved over the step (Euler overshoots it for short vehicles at speed).
The road is stepped :data:`SUBSTEPS` times per tick: with the actuators bounding every
change, 4 substeps gave the same maxima (within 10 %) at 3.5 times the cost.

Velocities. The backend runs one tick ahead and records at tick k the mean velocity over
[k, k+1], ``(x(k+1) - x(k)) / dt``: the velocity that moves the actor from tick k to tick
k+1, so positions and recorded velocities agree to rounding.
"""

from __future__ import annotations

import functools

import numpy as np

from sim.actors import EGO_SIZE_M, ROAD_VEHICLE_CLASSES, sample_classes, sample_sizes
from sim.backend import Tick
from sim.config import EgoConfig, TrafficConfig, WorldConfig
from sim.errors import TrafficError
from sim.state import CLASS_INDEX, StaticWorld
from sim.static_world import RoadGeometry, build_static_world
from sim.streams import Stream, stream_rng

#: Road kept behind the rearmost start and beyond the farthest reach (sensor range and then
#: some), metres.
ROAD_MARGIN_M = 300.0
#: The static world reaches this factor times the fastest speed times the horizon ahead.
REACH_FACTOR = 1.2
#: Road steps per tick (each ``road.act(); road.step(tick / SUBSTEPS)``).
SUBSTEPS = 1

# The lateral controller of :func:`smooth_vehicle_class` (straight lanes):
#: lateral offset from the target lane's centre -> lateral speed command, 1/s;
LATERAL_GAIN = 0.5
#: lateral speed command bound, m/s, and as a heading offset from the lane, rad;
MAX_LATERAL_SPEED_MPS = 1.2
MAX_HEADING_OFFSET_RAD = 0.2
#: MOBIL considers the next lane change within this distance of the lane's centre, m;
LANE_SETTLED_M = 0.3
#: lateral speed error -> lateral acceleration command, 1/s;
LATERAL_SPEED_GAIN = 1.5
#: lateral acceleration bound, m/s^2 (a comfortable lane change), and its rate bound, m/s^3;
MAX_LATERAL_ACCEL_MPS2 = 1.0
MAX_LATERAL_JERK_MPS3 = 1.0
#: IDM's acceleration command reaches the wheels at this rate at most, m/s^3;
MAX_LONGITUDINAL_JERK_MPS3 = 15.0
#: course (and so yaw) rate bound, rad/s, and slip angle (course - heading) bound, rad.
MAX_YAW_RATE_RAD_S = 0.3
MAX_SLIP_ANGLE_RAD = 0.1
#: Classes that keep to lower target speeds on the motorway, and that speed's cap (m/s).
_SLOW_CLASSES = {"truck": 24.0, "bus": 26.0}


def make_env(traffic: TrafficConfig, ego: EgoConfig, seed: int):
    """The reset highway-env environment for the scenario (the bare backend, no adapter)."""
    try:
        # highway-env loads only when its backend runs (an optional backend).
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


@functools.cache
def smooth_vehicle_class():
    """highway-env's ``IDMVehicle`` with bounded lateral acceleration, jerk and yaw rate.

    IDM (longitudinal) and MOBIL (lane choice) decide as in highway-env, and highway-env's
    kinematic bicycle moves the vehicle (``Vehicle.step``: the centre moves along the course,
    heading plus the slip angle ``beta = atan(tan(steering) / 2)``, then the speed changes by
    the acceleration). What differs is how the commands reach it:

    * Lateral, at every ``act``, from the offset to the target lane's centre and the lateral
      speed (speed times the sine of course minus lane heading): the lateral speed command
      ``clip(-LATERAL_GAIN * offset, +-min(MAX_LATERAL_SPEED, v sin MAX_HEADING_OFFSET))`` and
      the lateral acceleration command ``clip(LATERAL_SPEED_GAIN * (command - lateral speed),
      +-MAX_LATERAL_ACCEL)``. At every ``step(dt)`` the applied lateral acceleration ``a``
      moves towards the command by at most ``MAX_LATERAL_JERK * dt``, the course turns by
      ``a / max(v, 1 m/s) * dt`` (at most ``MAX_YAW_RATE * dt``, and at most 90 % of the yaw
      rate ``v sin(MAX_SLIP_ANGLE) / (L / 2)`` of the largest slip angle) and the steering is the one
      whose slip angle puts the direction of motion there (``beta = course - heading``, at
      most ``MAX_SLIP_ANGLE``): the centre's lateral acceleration is ``a``, continuous.
    * Heading: ``d(heading)/dt = v sin(beta) / (L / 2)`` solved over the step with the course
      held (an exponential approach to the course, time constant ``L / (2 v)``) instead of
      highway-env's Euler step, so the yaw rate is a smoothed course rate at any step.
    * Longitudinal: the applied acceleration moves towards IDM's command by at most
      ``MAX_LONGITUDINAL_JERK * dt`` (a brake's build-up).
    * Lane choice: MOBIL is asked only once the vehicle is within ``LANE_SETTLED`` of its
      lane's centre, not half-way through a lane change.

    Made on first use so that importing this module does not import highway-env.
    """
    # highway-env loads only when its backend runs (an optional backend).
    from highway_env import utils
    from highway_env.vehicle.behavior import IDMVehicle

    class SmoothIDMVehicle(IDMVehicle):
        #: applied lateral acceleration (the actuator's state) and its command, m/s^2
        lateral_accel_mps2 = 0.0
        lateral_accel_command_mps2 = 0.0
        #: applied longitudinal acceleration, m/s^2 (IDM's command, rate-limited)
        longitudinal_accel_mps2 = 0.0
        #: direction of motion, rad (None: the heading, as for a vehicle just placed)
        course_rad: float | None = None

        def _course(self) -> float:
            return float(self.heading) if self.course_rad is None else self.course_rad

        def change_lane_policy(self) -> None:
            # MOBIL picks the next lane only once the vehicle is in its lane: highway-env counts
            # it in the new lane half-way through a lane change, and would start the next one
            # (or one back) from there.
            if self.lane_index == self.target_lane_index:
                lane = self.road.network.get_lane(self.target_lane_index)
                if abs(lane.local_coordinates(self.position)[1]) > LANE_SETTLED_M:
                    return
            super().change_lane_policy()

        def steering_control(self, target_lane_index) -> float:
            lane = self.road.network.get_lane(target_lane_index)
            s, offset = lane.local_coordinates(self.position)
            v = float(self.speed)
            lateral_speed = v * np.sin(utils.wrap_to_pi(self._course() - lane.heading_at(s)))
            bound = min(MAX_LATERAL_SPEED_MPS, abs(v) * np.sin(MAX_HEADING_OFFSET_RAD))
            command = float(np.clip(-LATERAL_GAIN * offset, -bound, bound))
            self.lateral_accel_command_mps2 = float(np.clip(
                LATERAL_SPEED_GAIN * (command - lateral_speed), -MAX_LATERAL_ACCEL_MPS2, MAX_LATERAL_ACCEL_MPS2))
            return float(self.action.get("steering", 0.0))  # step() sets the steering applied

        def step(self, dt: float) -> None:
            if self.crashed:  # highway-env's crash handling: straight, braking to a stop
                self.course_rad = None
                super().step(dt)
                return
            v = float(self.speed)
            # Lateral: the applied lateral acceleration follows its command at a bounded jerk
            # and turns the course; the slip angle puts the direction of motion there.
            jerk = MAX_LATERAL_JERK_MPS3 * dt
            self.lateral_accel_mps2 += float(np.clip(self.lateral_accel_command_mps2 - self.lateral_accel_mps2,
                                                     -jerk, jerk))
            # at most the yaw rate bound, and (slow, long vehicles) 90 % of the yaw rate of the
            # largest slip angle, so that the heading keeps up and the slip is never clipped
            max_rate = min(MAX_YAW_RATE_RAD_S, 0.9 * abs(v) * np.sin(MAX_SLIP_ANGLE_RAD) / (0.5 * self.LENGTH))
            course_rate = float(np.clip(self.lateral_accel_mps2 / max(abs(v), 1.0), -max_rate, max_rate))
            heading = float(self.heading)
            beta = float(np.clip(utils.wrap_to_pi(self._course() + course_rate * dt - heading),
                                 -MAX_SLIP_ANGLE_RAD, MAX_SLIP_ANGLE_RAD))
            self.course_rad = heading + beta
            self.action["steering"] = float(np.arctan(2.0 * np.tan(beta)))
            # Longitudinal: IDM's acceleration, reached at a bounded jerk.
            jerk = MAX_LONGITUDINAL_JERK_MPS3 * dt
            self.longitudinal_accel_mps2 += float(np.clip(
                float(self.action["acceleration"]) - self.longitudinal_accel_mps2, -jerk, jerk))
            self.action["acceleration"] = self.longitudinal_accel_mps2
            super().step(dt)
            # The heading's equation, d(heading)/dt = v sin(course - heading) / (L / 2), solved
            # over the step with the course held (linearised: an exponential approach) instead
            # of highway-env's Euler step, which overshoots the course when dt exceeds L / (2 v)
            # (a motorcycle at 25 m/s: 0.04 s) and makes the yaw rate oscillate.
            if not self.crashed:
                gain = max(v, 0.0) / (0.5 * self.LENGTH)
                self.heading = self.course_rad - beta * float(np.exp(-gain * dt))

    return SmoothIDMVehicle


class HighwayEnvBackend:
    """highway-env's highway, seeded; see the module docstring for the conventions."""

    name = "highway-env"

    def __init__(self, traffic: TrafficConfig, ego: EgoConfig, world: WorldConfig, seed: int,
                 horizon_s: float = 0.0) -> None:
        self.tick_s = float(traffic.tick_s)
        self._world = world
        self._seed = int(seed)
        self._env = make_env(traffic, ego, seed)
        smooth = smooth_vehicle_class()
        env = self._env.unwrapped
        self._road = env.road
        cfg = traffic.highway_env
        for lane in self._road.network.lanes_list():
            lane.speed_limit = cfg.speed_limit_mps
        # The ego under highway-env's own behaviour model: replace the agent's vehicle by an
        # IDM/MOBIL vehicle in the same place.
        agent = env.vehicle
        ego_vehicle = smooth(self._road, agent.position, agent.heading, agent.speed,
                             target_speed=float(ego.target_speed_mps))
        self._road.vehicles[self._road.vehicles.index(agent)] = ego_vehicle
        self._ego = ego_vehicle
        self._others = [v for v in self._road.vehicles if v is not ego_vehicle]
        for v in self._others:
            # highway-env made them IDMVehicles; the same objects (its drawn DELTA, timer and
            # target speed kept) under the smooth control.
            v.__class__ = smooth
        ego_vehicle.LENGTH, ego_vehicle.WIDTH = EGO_SIZE_M[0], EGO_SIZE_M[1]
        rng = stream_rng(self._seed, Stream.HIGHWAY_ENV_CLASSES)  # not highway-env's own RNG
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
        # The static world's extent, from the start and the horizon alone (not the duration):
        # from behind the rearmost start to beyond what the fastest could reach in horizon_s.
        lane = self._road.network.lanes_list()[0]
        start_x = [float(v.position[0]) for v in self._road.vehicles]
        fastest = max(float(ego.target_speed_mps), float(cfg.speed_limit_mps),
                      *(float(v.speed) for v in self._road.vehicles))
        self._x_range_m = (max(min(start_x) - ROAD_MARGIN_M, float(lane.start[0])),
                           min(max(start_x) + REACH_FACTOR * fastest * max(float(horizon_s), 0.0)
                               + ROAD_MARGIN_M, float(lane.end[0])))
        self._next: tuple[np.ndarray, np.ndarray] | None = None  # the tick after the one reported

    def ego_size_m(self) -> np.ndarray:
        return np.array(EGO_SIZE_M, dtype=np.float64)

    def _snapshot(self) -> tuple[np.ndarray, np.ndarray]:
        """highway-env positions (n + 1, 2) and headings (n + 1,) now, the ego last."""
        vs = [*self._others, self._ego]
        return (np.array([v.position for v in vs], dtype=np.float64).reshape(-1, 2),
                np.array([v.heading for v in vs], dtype=np.float64))

    def _advance(self) -> None:
        """One tick: SUBSTEPS times decide (``road.act``) and move (``road.step``)."""
        dt = self.tick_s / SUBSTEPS
        for _ in range(SUBSTEPS):
            self._road.act()
            self._road.step(dt)

    def step(self) -> Tick:
        # Run one tick ahead: tick k is reported with the mean velocity over [k, k+1], so
        # x(k+1) = x(k) + v(k) dt. Nothing here depends on how many ticks will be asked for.
        now = self._snapshot() if self._next is None else self._next
        self._advance()
        self._next = self._snapshot()
        (pos, heading), (pos1, _) = now, self._next
        vel = (pos1 - pos) / self.tick_s
        n = len(pos)
        pose = np.column_stack([pos[:, 0], -pos[:, 1], np.zeros(n), -heading])
        velocity = np.column_stack([vel[:, 0], -vel[:, 1], np.zeros(n)])
        return Tick(keys=self._keys, classes=self._classes, size_m=self._sizes, pose=pose[:-1],
                    velocity_mps=velocity[:-1], ego_pose=pose[-1], ego_velocity_mps=velocity[-1])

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
        """The road over the extent fixed at construction (start and horizon); ``extent_m``,
        the part a run of some duration used, is not used, so every duration with the same
        horizon gets the same world."""
        del extent_m
        rng = stream_rng(self._seed, Stream.STATIC_WORLD)
        return build_static_world(self.road_geometry(self._x_range_m), self._world, rng)

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


_CLASS_NAMES = {i: n for n, i in CLASS_INDEX.items()}
