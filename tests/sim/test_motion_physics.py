"""Physical motion of highway-env's traffic, the ego included, over many seeds (issue 12).

Each bound, and why it is physical:

* Lateral acceleration in the actor's own frame (the acceleration vector turned by the yaw),
  ``|a_lat| <= 4 m/s^2`` (0.4 g: a brisk evasive lane change; normal lane changes stay near
  1 m/s^2), both per tick (second differences of the tick positions) and at the camera rate
  (positions from ``TrafficRun.state_at`` at 30 Hz, as the cameras sample them). ``state_at``
  interpolates C1 (a cubic through the tick positions with the velocities at the ticks), so the
  30 Hz value follows the per-tick one, within ``CAMERA_OVER_TICK`` of it (linear interpolation
  showed a tick's whole change of velocity in the one 30 Hz second difference that straddles
  the tick: up to three times the per-tick value). The backend caps its lateral acceleration
  command at 1 m/s^2, so both hold.
* Yaw rate ``|yaw_rate| <= 0.5 rad/s``: on a straight motorway a vehicle turns only to change
  lanes, at a yaw rate of about its lateral acceleration over its speed: 4 m/s^2 at 8 m/s
  (slow, congested traffic) is 0.5 rad/s, and a lane change at 25 m/s turns at some 0.05.
* Lateral jerk ``|j_lat| <= 5 m/s^3`` per tick (third differences): ride-comfort limits for
  automated driving are 1-2 m/s^3, an evasive steer reaches about 5.
* Longitudinal acceleration ``|a_lon| <= 6.5 m/s^2`` (IDM brakes at up to 6 m/s^2, below the
  ~9 m/s^2 a tyre gives on a dry road) and jerk ``|j_lon| <= 20 m/s^3`` (a brake system takes
  at least 0.3 s to build up 6 m/s^2; the backend rate-limits IDM's command to 15 m/s^3).
* Positions and speeds agree: the displacement over a tick equals the recorded speed times the
  tick within 1 %. The velocity recorded at tick k is the mean velocity over [k, k+1], the one
  that moves the actor from tick k to tick k+1 (so it holds to rounding).

And the world does not depend on the run's duration: with the same horizon, a 10 s run is
exactly the first 10 s of a 20 s run, static world included.
"""

from __future__ import annotations

import numpy as np
import pytest

from harness.scenario import load_scenario
from sim import TrafficRun, run_traffic
from sim.state import wrap_angle

A_LAT_MAX = 4.0
YAW_RATE_MAX = 0.5
J_LAT_MAX = 5.0
A_LON_MAX = 6.5
J_LON_MAX = 20.0
SPEED_AGREEMENT = 0.01
CAMERA_HZ = 30
#: The 30 Hz lateral acceleration over the per-tick one, per run (measured 1.0-1.1).
CAMERA_OVER_TICK = 1.2

#: (scenario, seeds, seconds): ci-tiny (25 vehicles, 3 lanes) and highway-env (50, 4 lanes,
#: trucks and buses); the file takes about 45 s on one core.
CASES = [("ci-tiny", range(14), 20.0), ("highway-env", range(6), 20.0)]


def _to_frame(vec: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(longitudinal, lateral) components of world-frame 2-D vectors in the frame of ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    return c * vec[..., 0] + s * vec[..., 1], -s * vec[..., 0] + c * vec[..., 1]


def motion_maxima(run: TrafficRun) -> dict[str, float]:
    """The largest absolute value of each measured quantity over every actor and the ego."""
    dt = run.tick_ns / 1e9
    pose = np.concatenate([run.ego_pose[:, None], run.pose], axis=1)  # (T, 1 + N, 4), the ego first
    vel = np.concatenate([run.ego_velocity_mps[:, None], run.velocity_mps], axis=1)
    present = np.concatenate([np.ones((len(run.times_ns), 1), dtype=bool), run.present], axis=1)
    xy, yaw = pose[..., :2], pose[..., 3]

    def both(*shifts: int) -> np.ndarray:  # present at tick k + shift for every shift
        T = len(present) - max(shifts)
        return np.logical_and.reduce([present[s:s + T] for s in shifts])

    out: dict[str, float] = {}
    # per tick: velocity, acceleration and jerk from differences of the tick positions
    step = xy[1:] - xy[:-1]
    moved, recorded = np.linalg.norm(step, axis=-1), np.linalg.norm(vel[:-1, :, :2], axis=-1) * dt
    m = both(0, 1)
    out["speed_agreement"] = float(np.max(np.abs(moved - recorded)[m] / np.maximum(recorded[m], 1e-6)))
    out["yaw_rate"] = float(np.max(np.abs(wrap_angle(yaw[1:] - yaw[:-1]) / dt)[m]))
    acc = (step[1:] - step[:-1]) / dt**2  # at tick k = 1 .. T-2
    a_lon, a_lat = _to_frame(acc, yaw[1:-1])
    m = both(0, 1, 2)
    out["a_lat_tick"] = float(np.max(np.abs(a_lat[m])))
    out["a_lon_tick"] = float(np.max(np.abs(a_lon[m])))
    jerk = (acc[1:] - acc[:-1]) / dt  # between ticks k and k + 1, in the frame half-way
    j_lon, j_lat = _to_frame(jerk, yaw[1:-2] + 0.5 * wrap_angle(yaw[2:-1] - yaw[1:-2]))
    m = both(0, 1, 2, 3)
    out["j_lat_tick"] = float(np.max(np.abs(j_lat[m])))
    out["j_lon_tick"] = float(np.max(np.abs(j_lon[m])))
    # at the camera rate, through state_at as the sensors sample the run
    times = np.round(np.arange(0, run.duration_ns * CAMERA_HZ / 1e9 + 1e-9) * (1e9 / CAMERA_HZ)).astype(np.int64)
    cam_xy = np.full((len(times), pose.shape[1], 2), np.nan)
    cam_yaw = np.full((len(times), pose.shape[1]), np.nan)
    col = {int(a): i + 1 for i, a in enumerate(run.actor_ids)}
    for i, t in enumerate(times):
        state = run.state_at(int(t))
        cols = [0] + [col[int(a)] for a in state.actor_ids]
        cam_xy[i, cols] = np.concatenate([state.ego_pose[None, :2], state.pose[:, :2]])
        cam_yaw[i, cols] = np.concatenate([[state.ego_pose[3]], state.pose[:, 3]])
    h = 1.0 / CAMERA_HZ
    cam_acc = (cam_xy[2:] - 2.0 * cam_xy[1:-1] + cam_xy[:-2]) / h**2
    _, cam_lat = _to_frame(cam_acc, cam_yaw[1:-1])
    out["a_lat_30hz"] = float(np.nanmax(np.abs(cam_lat)))
    return out


@pytest.mark.parametrize(("name", "seeds", "seconds"), CASES, ids=[c[0] for c in CASES])
def test_motion_is_physical_for_every_actor_and_the_ego(name: str, seeds: range, seconds: float) -> None:
    s = load_scenario(name)
    worst: dict[str, tuple[float, int]] = {}
    for seed in seeds:
        run = run_traffic(s.traffic, s.ego, s.world, seconds, seed)
        assert run.backend == "highway-env"
        maxima = motion_maxima(run)
        assert maxima["a_lat_30hz"] <= CAMERA_OVER_TICK * maxima["a_lat_tick"], (name, seed, maxima)
        for key, value in maxima.items():
            if value > worst.get(key, (-1.0, 0))[0]:
                worst[key] = (value, seed)
    print(f"\n{name}, {len(seeds)} seeds x {seconds:g} s, maxima: "
          + ", ".join(f"{k} {v:.3g} (seed {sd})" for k, (v, sd) in worst.items()))
    bounds = {"a_lat_tick": A_LAT_MAX, "a_lat_30hz": A_LAT_MAX, "yaw_rate": YAW_RATE_MAX,
              "j_lat_tick": J_LAT_MAX, "a_lon_tick": A_LON_MAX, "j_lon_tick": J_LON_MAX,
              "speed_agreement": SPEED_AGREEMENT}
    for key, bound in bounds.items():
        value, seed = worst[key]
        assert value <= bound, f"{name} seed {seed}: {key} = {value:.4g} > {bound}"


def test_a_shorter_run_is_the_first_part_of_a_longer_one_with_the_same_horizon() -> None:
    s = load_scenario("highway-env")
    short = run_traffic(s.traffic, s.ego, s.world, 10.0, s.seed, horizon_s=20.0)
    long = run_traffic(s.traffic, s.ego, s.world, 20.0, s.seed, horizon_s=20.0)
    n = len(short.times_ns)
    assert n == 101 and len(long.times_ns) == 201
    assert np.array_equal(short.actor_ids, long.actor_ids)
    for field in ("times_ns", "present", "pose", "velocity_mps", "yaw_rate_rad_s", "ego_pose",
                  "ego_velocity_mps", "ego_yaw_rate_rad_s", "tangent_mps", "ego_tangent_mps"):
        assert np.array_equal(getattr(short, field), getattr(long, field)[:n]), field
    # so what the sensors sample is the same too, up to and at the short run's last tick
    for t_ns in (0, 3_333_333, 9_950_000_000, 9_999_999_999, 10_000_000_000):
        a, b = short.state_at(t_ns), long.state_at(t_ns)
        for field in ("actor_ids", "pose", "velocity_mps", "yaw_rate_rad_s", "ego_pose", "ego_velocity_mps"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), (t_ns, field)
    for field in ("actor_ids", "classes", "size_m", "ego_size_m"):
        assert np.array_equal(getattr(short, field), getattr(long, field)), field
    a, b = short.static_world, long.static_world
    assert a.bounds_m == b.bounds_m
    assert all(np.array_equal(p, q) for p, q in zip(a.road_polygons, b.road_polygons, strict=True))
    assert [(m.dashed, m.width_m) for m in a.lane_markings] == [(m.dashed, m.width_m) for m in b.lane_markings]
    assert all(np.array_equal(p.points_m, q.points_m) for p, q in zip(a.lane_markings, b.lane_markings, strict=True))
    for field in ("object_kinds", "object_pose", "object_size_m"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
