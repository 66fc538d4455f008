"""The world state the traffic backends produce and the sensors sample.

Frames and units follow :mod:`rvd.geometry`'s docstring (docs/architecture.md): world frame x, y on
the ground, z up, metres; poses are the centre of the actor's footprint on the ground
and its heading ``yaw_rad`` (counter-clockwise from world x); velocities in m/s in the
world frame. Time is int64 nanoseconds from the start of the drive.

Everything is stored as arrays (struct of arrays), so sensors can work vectorised:
a :class:`TrafficRun` holds every tick of a run, ``state_at(t_ns)`` interpolates a
:class:`WorldState` at any time inside it, because every sensor samples on its own clock.

The interpolation is a cubic Hermite curve per actor between two ticks (:func:`hermite`): it
passes through both ticks' poses with the velocities at the ticks' instants (``tangent_mps``,
central differences of the tick positions) and, for the yaw, the yaw rates; position, velocity,
yaw and yaw rate are continuous (C1). Linear interpolation made the velocity a step function,
so a tick's whole change of velocity showed in the one camera frame pair that straddles it
(up to three times the tick's lateral acceleration at 30 Hz, 12 m/s^2 on SUMO's grids).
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


def hermite(p0: np.ndarray, m0: np.ndarray, p1: np.ndarray, m1: np.ndarray, alpha: float,
            h: float) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Hermite interpolation over one interval of ``h`` seconds, ``alpha`` in [0, 1) of the
    way along: values ``p0``, ``p1`` at its ends with derivatives ``m0``, ``m1`` (per second).

    Returns (value, derivative per second) at ``alpha``; at ``alpha = 0`` exactly ``p0`` and
    ``m0``. Written as ``p0 + ...`` so the value at the start is ``p0`` to the bit, and the end's
    is ``p0 + (p1 - p0)``. Arrays broadcast; ``p1 - p0`` may be passed as ``p1`` with ``p0 = 0``
    (the yaw's wrapped difference)."""
    s = float(alpha)
    s2, s3 = s * s, s * s * s
    h10, h01, h11 = s3 - 2.0 * s2 + s, 3.0 * s2 - 2.0 * s3, s3 - s2
    d10, d01, d11 = 3.0 * s2 - 4.0 * s + 1.0, 6.0 * s - 6.0 * s2, 3.0 * s2 - 2.0 * s
    step = p1 - p0
    value = p0 + (h10 * h) * m0 + h01 * step + (h11 * h) * m1
    rate = d10 * m0 + d01 * (step / h) + d11 * m1
    return value, rate


def central_tangents(position: np.ndarray, present: np.ndarray, fallback: np.ndarray, tick_s: float) -> np.ndarray:
    """(T, ..., D) velocities at the ticks' instants from (T, ..., D) tick positions: the central
    difference ``(x(k+1) - x(k-1)) / 2 dt`` where both neighbours are present, the one-sided
    difference where one is, ``fallback`` (the recorded velocity) where none is.

    ``present`` is (T, ...) bool. These are the derivatives :meth:`TrafficRun.state_at`
    interpolates with (the yaw's are :func:`sim.backend.yaw_rates`, the same differences)."""
    out = np.array(fallback, dtype=np.float64, copy=True)
    T = position.shape[0]
    if T < 2:
        return out
    d = (position[1:] - position[:-1]) / tick_s  # (T-1, ...): over each interval
    both = present[1:] & present[:-1]
    back = np.zeros(present.shape, dtype=bool)
    fwd = np.zeros(present.shape, dtype=bool)
    back[1:], fwd[:-1] = both, both
    central = back & fwd
    out[1:][back[1:]] = d[back[1:]]
    out[:-1][fwd[:-1] & ~central[:-1]] = d[fwd[:-1] & ~central[:-1]]
    inner = central[1:-1]
    out[1:-1][inner] = 0.5 * (d[:-1][inner] + d[1:][inner])
    return out


@dataclass(frozen=True)
class TrafficRun:
    """A whole run at the backend's tick: T ticks, N actors ever present.

    ``times_ns`` (T,) int64, evenly spaced by ``tick_ns``, starting at 0. Per actor:
    ``actor_ids`` (N,), ``classes`` (N,), ``size_m`` (N, 3). Per tick and actor:
    ``present`` (T, N) bool, ``pose`` (T, N, 4), ``velocity_mps`` (T, N, 3),
    ``yaw_rate_rad_s`` (T, N); values where not present are undefined. The ego:
    ``ego_size_m`` (3,), ``ego_pose`` (T, 4), ``ego_velocity_mps`` (T, 3),
    ``ego_yaw_rate_rad_s`` (T,). ``seed`` is the seed the run was made with.

    ``velocity_mps`` is the velocity the backend recorded at the tick (SUMO: the displacement over
    the tick before it; highway-env: over the tick after it). ``tangent_mps`` (T, N, 3) and
    ``ego_tangent_mps`` (T, 3) are the velocities at the ticks' instants that :meth:`state_at`
    interpolates with: :func:`central_tangents` of the tick positions, taken by
    :func:`sim.backend.record_run` with its look-ahead tick, so the last tick's is central too
    and a shorter run's are the first of a longer one's. Left out (None), they are taken from
    the positions here, one-sided at the last tick.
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
    tangent_mps: np.ndarray | None = None
    ego_tangent_mps: np.ndarray | None = None

    def __post_init__(self) -> None:
        dt = self.tick_ns / 1e9
        if self.tangent_mps is None:
            object.__setattr__(self, "tangent_mps", central_tangents(self.pose[..., :3], self.present,
                                                                     self.velocity_mps, dt))
        if self.ego_tangent_mps is None:
            always = np.ones(self.ego_pose.shape[:1], dtype=bool)
            object.__setattr__(self, "ego_tangent_mps", central_tangents(self.ego_pose[:, :3], always,
                                                                         self.ego_velocity_mps, dt))

    @property
    def duration_ns(self) -> int:
        return int(self.times_ns[-1])

    def state_at(self, t_ns: int) -> WorldState:
        """The world at ``t_ns`` (0 <= t_ns <= duration_ns), interpolated between ticks.

        Between ticks k and k+1 every actor follows the cubic Hermite curve (:func:`hermite`)
        through its two tick poses with its tick velocities ``tangent_mps`` (x, y, z) and yaw
        rates (yaw, on the circle: the short way round); the state's velocity and yaw rate are
        that curve's derivatives. At a tick the state is the tick's pose, tangent and yaw rate
        exactly. An actor is in the state when it is present at both neighbouring ticks, so
        actors never pop into view half-way between ticks.
        """
        t_ns = int(t_ns)
        if t_ns < 0 or t_ns > self.duration_ns:
            raise ValueError(f"t_ns: {t_ns} is outside the run [0, {self.duration_ns}]")
        i0 = min(t_ns // self.tick_ns, len(self.times_ns) - 1)
        i1 = min(i0 + 1, len(self.times_ns) - 1)
        alpha = 0.0 if i1 == i0 else (t_ns - int(self.times_ns[i0])) / self.tick_ns
        keep = self.present[i0] & self.present[i1]
        tangent, ego_tangent = self.tangent_mps, self.ego_tangent_mps
        assert tangent is not None and ego_tangent is not None  # set in __post_init__
        if alpha == 0.0:  # on a tick: its values, to the bit
            pose, velocity, yaw_rate = self.pose[i0][keep], tangent[i0][keep], self.yaw_rate_rad_s[i0][keep]
            ego_pose, ego_velocity = self.ego_pose[i0].copy(), ego_tangent[i0].copy()
            ego_yaw_rate = float(self.ego_yaw_rate_rad_s[i0])
        else:
            h = self.tick_ns / 1e9
            p0, p1 = self.pose[i0][keep], self.pose[i1][keep]
            xyz, velocity = hermite(p0[:, :3], tangent[i0][keep], p1[:, :3], tangent[i1][keep], alpha, h)
            dyaw, yaw_rate = hermite(np.zeros(len(p0)), self.yaw_rate_rad_s[i0][keep],
                                     wrap_angle(p1[:, 3] - p0[:, 3]), self.yaw_rate_rad_s[i1][keep], alpha, h)
            pose = np.concatenate([xyz, wrap_angle(p0[:, 3] + dyaw)[:, None]], axis=1)
            e0, e1 = self.ego_pose[i0], self.ego_pose[i1]
            ego_xyz, ego_velocity = hermite(e0[:3], ego_tangent[i0], e1[:3], ego_tangent[i1], alpha, h)
            ego_dyaw, ego_rate = hermite(0.0, float(self.ego_yaw_rate_rad_s[i0]), float(wrap_angle(e1[3] - e0[3])),
                                         float(self.ego_yaw_rate_rad_s[i1]), alpha, h)
            ego_pose = np.append(ego_xyz, float(wrap_angle(e0[3] + ego_dyaw)))
            ego_yaw_rate = float(ego_rate)
        return WorldState(
            t_ns=t_ns,
            actor_ids=self.actor_ids[keep],
            classes=self.classes[keep],
            size_m=self.size_m[keep],
            pose=pose,
            velocity_mps=velocity,
            yaw_rate_rad_s=yaw_rate,
            ego_size_m=self.ego_size_m,
            ego_pose=ego_pose,
            ego_velocity_mps=ego_velocity,
            ego_yaw_rate_rad_s=ego_yaw_rate,
        )
