"""The world state the traffic backends produce and the sensors sample.

Frames and units follow :mod:`rvd.geometry`'s docstring (docs/architecture.md): world frame x, y on
the ground, z up, metres; poses are the centre of the actor's footprint on the ground
and its heading ``yaw_rad`` (counter-clockwise from world x); velocities in m/s in the
world frame. Time is int64 nanoseconds from the start of the drive.

Everything is stored as arrays (struct of arrays), so sensors can work vectorised:
a :class:`TrafficRun` holds every tick of a run, ``state_at(t_ns)`` interpolates a
:class:`WorldState` at any time inside it (linear in position and velocity, yaw on the
circle), because every sensor samples on its own clock.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Actor classes; an actor's class is an index into this tuple.
ACTOR_CLASSES: tuple[str, ...] = ("car", "van", "truck", "bus", "motorcycle", "bicycle", "pedestrian")
CLASS_INDEX: dict[str, int] = {name: i for i, name in enumerate(ACTOR_CLASSES)}

#: Roadside object kinds in a :class:`StaticWorld`.
ROADSIDE_KINDS: tuple[str, ...] = ("guard_rail", "pole", "sign", "tree", "building", "parked_vehicle")


@dataclass(frozen=True)
class WorldState:
    """Every actor and the ego at one instant. Arrays are (N,) unless said otherwise.

    ``actor_ids`` int64, stable over a run; ``classes`` int64 indices into ACTOR_CLASSES;
    ``size_m`` (N, 3) length, width, height; ``pose`` (N, 4) x_m, y_m, z_m, yaw_rad of
    the footprint centre; ``velocity_mps`` (N, 3) world frame; ``yaw_rate_rad_s`` (N,).
    The ego's fields are the same for one vehicle, without the leading N axis.
    """

    t_ns: int
    actor_ids: np.ndarray
    classes: np.ndarray
    size_m: np.ndarray
    pose: np.ndarray
    velocity_mps: np.ndarray
    yaw_rate_rad_s: np.ndarray
    ego_size_m: np.ndarray
    ego_pose: np.ndarray
    ego_velocity_mps: np.ndarray
    ego_yaw_rate_rad_s: float

    @property
    def n_actors(self) -> int:
        return int(self.actor_ids.shape[0])


@dataclass(frozen=True)
class LaneMarking:
    """A painted line: polyline (M, 3) metres in the world frame, its width and style."""

    points_m: np.ndarray
    width_m: float
    dashed: bool


@dataclass(frozen=True)
class StaticWorld:
    """What does not move: road surface, lane markings and roadside objects.

    ``road_polygons``: list of (M, 3) arrays, world frame, each a simple polygon of road
    surface (counter-clockwise seen from above, z the road height). Roadside objects are
    arrays (K,): ``object_kinds`` int64 indices into ROADSIDE_KINDS, ``object_pose``
    (K, 4) x, y, z, yaw of the footprint centre, ``object_size_m`` (K, 3) length, width,
    height (a guard rail is a long thin box along its yaw).
    """

    road_polygons: list[np.ndarray] = field(default_factory=list)
    lane_markings: list[LaneMarking] = field(default_factory=list)
    object_kinds: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    object_pose: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    object_size_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    #: Axis-aligned bounds (x_min, y_min, x_max, y_max) of everything, metres.
    bounds_m: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    #: Sidewalks (pedestrian-only surface beside the road), (M, 3) polygons like road_polygons.
    sidewalk_polygons: list[np.ndarray] = field(default_factory=list)


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


def interpolate_yaw(yaw0: np.ndarray, yaw1: np.ndarray, alpha: np.ndarray | float) -> np.ndarray:
    """Interpolate headings on the circle: the short way from yaw0 to yaw1, result in [-pi, pi)."""
    return wrap_angle(yaw0 + alpha * wrap_angle(np.asarray(yaw1) - yaw0))


@dataclass(frozen=True)
class TrafficRun:
    """A whole run at the backend's tick: T ticks, N actors ever present.

    ``times_ns`` (T,) int64, evenly spaced by ``tick_ns``, starting at 0. Per actor:
    ``actor_ids`` (N,), ``classes`` (N,), ``size_m`` (N, 3). Per tick and actor:
    ``present`` (T, N) bool, ``pose`` (T, N, 4), ``velocity_mps`` (T, N, 3),
    ``yaw_rate_rad_s`` (T, N); values where not present are undefined. The ego:
    ``ego_size_m`` (3,), ``ego_pose`` (T, 4), ``ego_velocity_mps`` (T, 3),
    ``ego_yaw_rate_rad_s`` (T,). ``seed`` is the seed the run was made with.
    """

    backend: str
    seed: int
    tick_ns: int
    times_ns: np.ndarray
    actor_ids: np.ndarray
    classes: np.ndarray
    size_m: np.ndarray
    present: np.ndarray
    pose: np.ndarray
    velocity_mps: np.ndarray
    yaw_rate_rad_s: np.ndarray
    ego_size_m: np.ndarray
    ego_pose: np.ndarray
    ego_velocity_mps: np.ndarray
    ego_yaw_rate_rad_s: np.ndarray
    static_world: StaticWorld

    @property
    def duration_ns(self) -> int:
        return int(self.times_ns[-1])

    def state_at(self, t_ns: int) -> WorldState:
        """The world at ``t_ns`` (0 <= t_ns <= duration_ns), interpolated between ticks.

        An actor is in the state when it is present at both neighbouring ticks, so actors
        never pop into view half-way between ticks.
        """
        t_ns = int(t_ns)
        if t_ns < 0 or t_ns > self.duration_ns:
            raise ValueError(f"t_ns: {t_ns} is outside the run [0, {self.duration_ns}]")
        i0 = min(t_ns // self.tick_ns, len(self.times_ns) - 1)
        i1 = min(i0 + 1, len(self.times_ns) - 1)
        alpha = 0.0 if i1 == i0 else (t_ns - int(self.times_ns[i0])) / self.tick_ns
        keep = self.present[i0] & self.present[i1]

        def lerp(a: np.ndarray) -> np.ndarray:
            return a[i0] + alpha * (a[i1] - a[i0])

        pose = lerp(self.pose)
        pose[..., 3] = interpolate_yaw(self.pose[i0, ..., 3], self.pose[i1, ..., 3], alpha)
        ego_pose = lerp(self.ego_pose)
        ego_pose[3] = float(interpolate_yaw(self.ego_pose[i0, 3], self.ego_pose[i1, 3], alpha))
        return WorldState(
            t_ns=t_ns,
            actor_ids=self.actor_ids[keep],
            classes=self.classes[keep],
            size_m=self.size_m[keep],
            pose=pose[keep],
            velocity_mps=lerp(self.velocity_mps)[keep],
            yaw_rate_rad_s=lerp(self.yaw_rate_rad_s)[keep],
            ego_size_m=self.ego_size_m,
            ego_pose=ego_pose,
            ego_velocity_mps=lerp(self.ego_velocity_mps),
            ego_yaw_rate_rad_s=float(lerp(self.ego_yaw_rate_rad_s)),
        )
