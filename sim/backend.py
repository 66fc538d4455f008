"""The interface every traffic backend implements, and the one recorder that turns its
ticks into a :class:`~sim.state.TrafficRun`.

A backend (``sim.sumo_backend``, ``sim.highway_env_backend``) owns the simulator and its
conversions to the world frame (docs/architecture.md, "Frames, units, time"): it reports each tick as a
:class:`Tick` whose poses are already footprint centres on the ground with yaw counter-
clockwise from world +x. :func:`record_run` is backend-independent: it steps the backend,
gathers actors by id over the run into (T, N) arrays and derives yaw rates. Heavy imports
(libsumo, highway-env) live only inside the backend modules.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import repeat
from typing import Protocol

import numpy as np

from sim.state import CLASS_INDEX, StaticWorld, TrafficRun, central_tangents, wrap_angle


@dataclass(frozen=True)
class Tick:
    """One tick as a backend reports it, world frame. n actors (the ego excluded).

    ``keys`` (n,) str, the backend's own actor names, stable over the run;
    ``classes`` (n,) int64 indices into ACTOR_CLASSES; ``size_m`` (n, 3) length, width,
    height; ``pose`` (n, 4) x_m, y_m, z_m, yaw_rad of the footprint centre;
    ``velocity_mps`` (n, 3). ``ego_pose`` (4,), ``ego_velocity_mps`` (3,).
    """

    keys: list[str]
    classes: np.ndarray
    size_m: np.ndarray
    pose: np.ndarray
    velocity_mps: np.ndarray
    ego_pose: np.ndarray
    ego_velocity_mps: np.ndarray


class TrafficBackend(Protocol):
    """A traffic simulator seen through the adapter. Construction starts it (seeded).

    Constructors take ``(traffic, ego, world, seed, horizon_s)``: the world is built for
    ``horizon_s`` seconds, and nothing a backend builds or draws may depend on how many ticks
    are then stepped (a shorter run is a prefix of a longer one with the same horizon).

    A backend may also define ``step_many(n) -> list[Tick]``: the next ``n`` ticks, the same
    as ``n`` calls of :meth:`step` (SUMO's converts a batch in one numpy pass);
    :func:`record_run` then asks for ticks in chunks of ``_CHUNK_TICKS``.

    A backend whose vehicles' velocity at a tick is their displacement over the tick before it,
    and whose own motion may step a velocity within one tick (SUMO), sets
    ``smooth_vehicle_ticks = True``: :func:`record_run` then passes its road vehicles and the
    ego through :func:`smooth_vehicle_ticks`.
    """

    #: Backend name as in ``TrafficConfig.backend``.
    name: str
    #: Seconds per tick.
    tick_s: float

    def ego_size_m(self) -> np.ndarray:
        """(3,) length, width, height of the ego, metres."""
        ...

    def step(self) -> Tick:
        """Advance one tick and report it. The first call reports t = 0."""
        ...

    def static_world(self, extent_m: tuple[float, float, float, float]) -> StaticWorld:
        """Road, markings and roadside objects; ``extent_m`` (x_min, y_min, x_max, y_max)
        bounds the part the run used (a backend with an endless road cuts it there)."""
        ...

    def close(self) -> None:
        """Stop the simulator; idempotent."""
        ...


def footprint_centre_from_front(front_xy_m: np.ndarray, length_m: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """(n, 2) footprint centres from (n, 2) front-bumper centres (SUMO's position).

    The centre lies half a length behind the front bumper along the heading:
    ``c = f - L/2 (cos yaw, sin yaw)``.
    """
    front_xy_m = np.asarray(front_xy_m, dtype=np.float64).reshape(-1, 2)
    half = 0.5 * np.asarray(length_m, dtype=np.float64).reshape(-1)
    yaw = np.asarray(yaw_rad, dtype=np.float64).reshape(-1)
    return front_xy_m - half[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], axis=1)


def yaw_from_sumo_angle(angle_deg: np.ndarray | float) -> np.ndarray:
    """Yaw in [-pi, pi), counter-clockwise from world +x, from SUMO's angle (degrees
    clockwise from north, i.e. from +y): ``yaw = pi/2 - radians(angle)``."""
    return wrap_angle(0.5 * np.pi - np.radians(np.asarray(angle_deg, dtype=np.float64)))


def yaw_rates(yaw_rad: np.ndarray, present: np.ndarray, tick_s: float) -> np.ndarray:
    """(T, N) yaw rates in rad/s from (T, N) yaws: the mean of the wrapped backward and
    forward differences that exist (both neighbours present), zero where none does."""
    T = yaw_rad.shape[0]
    out = np.zeros_like(yaw_rad, dtype=np.float64)
    if T < 2:
        return out
    d = wrap_angle(yaw_rad[1:] - yaw_rad[:-1]) / tick_s  # (T-1, ...)
    m = (present[1:] & present[:-1]).astype(np.float64)
    d = np.where(m > 0, d, 0.0)
    num = np.zeros_like(out)
    den = np.zeros_like(out)
    num[1:] += d
    den[1:] += m
    num[:-1] += d
    den[:-1] += m
    np.divide(num, den, out=out, where=den > 0)
    return out


def smooth_vehicle_ticks(pose: np.ndarray, velocity: np.ndarray, present: np.ndarray, which: np.ndarray,
                         tick_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A 3-tap binomial filter (1/4, 1/2, 1/4) over the ticks of the actors ``which`` selects.

    ``pose`` (T, N, 4) x, y, z, yaw; ``velocity`` (T, N, 3), each tick's the displacement over the
    tick before it; ``present`` (T, N) bool; ``which`` (N,) bool. Returns new (pose, velocity).

    Where an actor is present at ticks k - 1, k and k + 1, its position and yaw at k become the
    filter's (the yaw's through wrapped differences), ``p'(k) = p(k) + (p(k+1) - 2 p(k) + p(k-1)) / 4``;
    elsewhere (an actor's first and last tick) they stay. Each velocity then moves with the
    displacement it is: ``v'(k) = v(k) + (d(k) - d(k-1)) / dt`` with ``d = p' - p``, where the
    actor is present at k - 1 and k (a first tick's velocity, SUMO's speed, stays).

    Why: SUMO's sublane model ends some lateral moves by stopping sideways within one tick, and a
    heading kink at a junction swings a vehicle's centre sideways within one tick: a step of the
    velocity that any curve through the tick positions turns into an acceleration at least that
    step over a tick (up to 3.9 m/s^2 per tick, 5.5 at 30 Hz). The filter spreads such a step over
    two ticks, halving it, and moves a vehicle by a quarter of its second difference: under 2 cm
    for those steps, a few millimetres on a curve. Constant velocity passes unchanged. Tick k's
    result needs tick k + 1, so the recorder steps such a backend two ticks past the run instead of
    one (docs/traffic.md, "Motion").
    """
    T = pose.shape[0]
    pose = np.array(pose, dtype=np.float64, copy=True)
    velocity = np.array(velocity, dtype=np.float64, copy=True)
    if T < 3 or not which.any():
        return pose, velocity
    inner = present[:-2] & present[1:-1] & present[2:] & which[None]  # (T-2, N): ticks 1 .. T-2
    shift = np.zeros((*pose.shape[:2], 3))  # (T, N, 3): x, y and yaw moves
    xy = pose[..., :2]
    shift[1:-1, :, :2] = 0.25 * (xy[2:] - 2.0 * xy[1:-1] + xy[:-2])
    yaw = pose[..., 3]
    shift[1:-1, :, 2] = 0.25 * (wrap_angle(yaw[2:] - yaw[1:-1]) - wrap_angle(yaw[1:-1] - yaw[:-2]))
    shift[1:-1][~inner] = 0.0
    shift[0] = shift[-1] = 0.0
    pose[..., :2] += shift[..., :2]
    pose[..., 3] = wrap_angle(yaw + shift[..., 2])
    moved = present[1:] & present[:-1] & which[None]  # (T-1, N): ticks 1 .. T-1 and their previous
    dv = (shift[1:, :, :2] - shift[:-1, :, :2]) / tick_s
    velocity[1:, :, :2] += np.where(moved[..., None], dv, 0.0)
    return pose, velocity


def _smooth_vehicles_and_ego(pose: np.ndarray, vel: np.ndarray, present: np.ndarray, classes: list[int],
                             ego_pose: np.ndarray, ego_vel: np.ndarray, tick_s: float) -> tuple[np.ndarray, ...]:
    """:func:`smooth_vehicle_ticks` of the road vehicles and the ego (as actor 0); people walk
    (their velocity is the backend's walking speed, not a displacement) and stay as they are."""
    T = pose.shape[0]
    vehicles = np.asarray(classes, dtype=np.int64).reshape(pose.shape[1]) != CLASS_INDEX["pedestrian"]
    both_pose, both_vel = smooth_vehicle_ticks(
        np.concatenate([ego_pose[:, None], pose], axis=1), np.concatenate([ego_vel[:, None], vel], axis=1),
        np.concatenate([np.ones((T, 1), dtype=bool), present], axis=1), np.concatenate([[True], vehicles]), tick_s)
    return both_pose[:, 1:], both_vel[:, 1:], both_pose[:, 0], both_vel[:, 0]


#: Ticks :func:`record_run` asks a backend with ``step_many`` for at once (the backend converts a
#: batch in one go; chunks keep its buffers small on long runs, and do not change the result).
_CHUNK_TICKS = 100


def _gather_ticks(backend: TrafficBackend, n_ticks: int
                  ) -> tuple[list[Tick], list[np.ndarray], list[int], list[np.ndarray]]:
    """Step ``backend`` ``n_ticks`` times; return the ticks, each tick's actor columns (n,) (ids - 1:
    in order of first appearance, ties by the backend's name) and each actor's class and size."""
    index: dict[str, int] = {}
    classes: list[int] = []
    sizes: list[np.ndarray] = []
    all_cols: list[np.ndarray] = []
    all_ticks: list[Tick] = []
    step_many = getattr(backend, "step_many", None)
    while len(all_ticks) < n_ticks:
        want = min(_CHUNK_TICKS, n_ticks - len(all_ticks))
        got = step_many(want) if step_many is not None else [backend.step() for _ in range(want)]
        for tick in got:
            keys = tick.keys
            cols = np.fromiter(map(index.get, keys, repeat(-1)), dtype=np.int64, count=len(keys))
            for j in sorted(np.flatnonzero(cols < 0).tolist(), key=keys.__getitem__):  # newcomers: ids in name order
                col = index.get(keys[j])
                if col is None:
                    col = index[keys[j]] = len(index)
                    classes.append(int(tick.classes[j]))
                    sizes.append(np.asarray(tick.size_m[j], dtype=np.float64))
                cols[j] = col
            all_cols.append(cols)
        all_ticks += got
    return all_ticks, all_cols, classes, sizes


def record_run(backend: TrafficBackend, duration_s: float, seed: int) -> TrafficRun:
    """Step ``backend`` for ``duration_s`` (round(duration_s / tick) + 1 ticks, t = 0
    first) and gather a :class:`TrafficRun`. Actor ids are 1..N in order of first
    appearance (ties broken by the backend's name), so equal runs give equal arrays.

    The backend is stepped one tick further than recorded, so that the yaw rate and the
    interpolation velocity (``tangent_mps``) of the last recorded tick are central differences
    like every other: a shorter run is then exactly the first ticks of a longer one, these
    included. A backend with ``smooth_vehicle_ticks`` is stepped two ticks further: the filter
    (:func:`smooth_vehicle_ticks`) at a tick needs the tick after it."""
    tick_ns = round(backend.tick_s * 1e9)
    n_keep = round(duration_s / backend.tick_s) + 1
    smooth = bool(getattr(backend, "smooth_vehicle_ticks", False))
    n_ticks = n_keep + 1 + int(smooth)
    all_ticks, all_cols, classes, sizes = _gather_ticks(backend, n_ticks)
    n = len(classes)
    counts = np.array([len(c) for c in all_cols], dtype=np.int64)
    at_tick = np.repeat(np.arange(n_ticks), counts)
    cols = np.concatenate(all_cols) if n_ticks else np.zeros(0, dtype=np.int64)
    present = np.zeros((n_ticks, n), dtype=bool)
    pose = np.zeros((n_ticks, n, 4))
    vel = np.zeros((n_ticks, n, 3))
    present[at_tick, cols] = True
    pose[at_tick, cols] = np.concatenate([np.asarray(t.pose, dtype=np.float64).reshape(-1, 4) for t in all_ticks])
    vel[at_tick, cols] = np.concatenate([np.asarray(t.velocity_mps, dtype=np.float64).reshape(-1, 3)
                                         for t in all_ticks])
    ego_pose = np.array([t.ego_pose for t in all_ticks], dtype=np.float64).reshape(n_ticks, 4)
    ego_vel = np.array([t.ego_velocity_mps for t in all_ticks], dtype=np.float64).reshape(n_ticks, 3)
    pose[..., 3] = wrap_angle(pose[..., 3])
    ego_pose[:, 3] = wrap_angle(ego_pose[:, 3])
    if smooth:
        pose, vel, ego_pose, ego_vel = _smooth_vehicles_and_ego(pose, vel, present, classes, ego_pose, ego_vel,
                                                                backend.tick_s)
    yaw_rate = yaw_rates(pose[..., 3], present, backend.tick_s)
    ego_yaw_rate = yaw_rates(ego_pose[:, 3:4], np.ones((n_ticks, 1), dtype=bool), backend.tick_s)[:, 0]
    # state_at's interpolation velocities: central differences, the look-ahead tick included
    tangent = central_tangents(pose[..., :3], present, vel, backend.tick_s)
    ego_tangent = central_tangents(ego_pose[:, :3], np.ones(n_ticks, dtype=bool), ego_vel, backend.tick_s)
    # Drop the look-ahead tick, and the actors that appeared only then (they have the last ids).
    n = int(present[:n_keep].any(axis=0).sum()) if n else 0
    present, pose, vel, yaw_rate = present[:n_keep, :n], pose[:n_keep, :n], vel[:n_keep, :n], yaw_rate[:n_keep, :n]
    ego_pose, ego_vel, ego_yaw_rate = ego_pose[:n_keep], ego_vel[:n_keep], ego_yaw_rate[:n_keep]
    tangent, ego_tangent = tangent[:n_keep, :n], ego_tangent[:n_keep]
    classes, sizes = classes[:n], sizes[:n]
    n_ticks = n_keep
    allxy = np.concatenate([ego_pose[:, :2], pose[..., :2][present]], axis=0)
    extent = (float(allxy[:, 0].min()), float(allxy[:, 1].min()), float(allxy[:, 0].max()), float(allxy[:, 1].max()))
    return TrafficRun(
        backend=backend.name,
        seed=int(seed),
        tick_ns=tick_ns,
        times_ns=np.arange(n_ticks, dtype=np.int64) * tick_ns,
        actor_ids=np.arange(1, n + 1, dtype=np.int64),
        classes=np.asarray(classes, dtype=np.int64).reshape(n),
        size_m=np.asarray(sizes, dtype=np.float64).reshape(n, 3),
        present=present,
        pose=pose,
        velocity_mps=vel,
        yaw_rate_rad_s=yaw_rate,
        ego_size_m=np.asarray(backend.ego_size_m(), dtype=np.float64),
        ego_pose=ego_pose,
        ego_velocity_mps=ego_vel,
        ego_yaw_rate_rad_s=ego_yaw_rate,
        static_world=backend.static_world(extent),
        tangent_mps=tangent,
        ego_tangent_mps=ego_tangent,
    )
