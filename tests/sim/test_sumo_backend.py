"""SUMO (libsumo) behind the traffic interface: determinism, conversions, isolation."""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from traffic_helpers import assert_runs_equal, run_scenario

from harness.scenario import load_scenario
from sim import TrafficError, run_traffic
from sim.actors import CLASS_SIZE_RANGES_M, EGO_SIZE_M
from sim.config import SumoConfig, TrafficConfig
from sim.state import ACTOR_CLASSES, CLASS_INDEX, ROADSIDE_KINDS
from sim.static_world import box_corners, on_road, points_in_polygons
from sim.sumo_backend import MEDIAN_WIDTH_M, highway_centreline

SECONDS = 3.0


def test_same_seed_identical_other_seed_different() -> None:
    a = run_scenario("sumo-urban", SECONDS)
    s = load_scenario("sumo-urban")
    b = run_traffic(s.traffic, s.ego, s.world, SECONDS, s.seed)
    assert_runs_equal(a, b)
    c = run_traffic(s.traffic, s.ego, s.world, SECONDS, s.seed + 1)
    assert c.pose.shape != a.pose.shape or not np.array_equal(c.pose, a.pose)
    assert not np.array_equal(c.ego_pose, a.ego_pose)


def test_a_longer_horizon_keeps_the_first_seconds() -> None:
    """Demand and the ego's walk for a longer horizon extend those for a shorter one, so the
    first seconds of the run are the same arrays (the world itself is built for the horizon)."""
    s = load_scenario("sumo-urban")
    short = run_traffic(s.traffic, s.ego, s.world, SECONDS, s.seed, horizon_s=10.0)
    long = run_traffic(s.traffic, s.ego, s.world, SECONDS, s.seed, horizon_s=40.0)
    assert_runs_equal(short, long)


def test_a_shorter_run_is_the_first_part_of_a_longer_one() -> None:
    """With the same horizon, a 3 s run is the first 3 s of a 6 s run, the interpolation's tick
    velocities (central differences with the look-ahead tick) included, so the sensors sample
    the same world up to the short run's last tick (at that tick itself an actor that leaves at
    the next one is still in the short run's state: it has no next tick to leave at)."""
    s = load_scenario("sumo-urban")
    short = run_traffic(s.traffic, s.ego, s.world, SECONDS, s.seed, horizon_s=10.0)
    long = run_traffic(s.traffic, s.ego, s.world, 2 * SECONDS, s.seed, horizon_s=10.0)
    n, m = len(short.times_ns), len(short.actor_ids)
    assert np.array_equal(short.actor_ids, long.actor_ids[:m])
    for name in ("present", "pose", "velocity_mps", "yaw_rate_rad_s", "tangent_mps"):
        a, b = getattr(short, name), getattr(long, name)[:n, :m]
        assert np.array_equal(a[short.present], b[short.present]), name
        assert not long.present[:n, m:].any()  # later ids appear only later
    for name in ("ego_pose", "ego_velocity_mps", "ego_yaw_rate_rad_s", "ego_tangent_mps"):
        assert np.array_equal(getattr(short, name), getattr(long, name)[:n]), name
    for t_ns in (0, 1_234_567_890, short.duration_ns - 1):
        a, b = short.state_at(t_ns), long.state_at(t_ns)
        for name in ("actor_ids", "pose", "velocity_mps", "yaw_rate_rad_s", "ego_pose", "ego_velocity_mps"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (t_ns, name)


def test_two_runs_at_once_do_not_interfere() -> None:
    alone = [run_scenario("sumo-suburban", SECONDS), run_scenario("sumo-highway", SECONDS)]
    jobs = []
    for name in ("sumo-suburban", "sumo-highway"):
        s = load_scenario(name)
        jobs.append((s.traffic, s.ego, s.world, SECONDS, s.seed))
    with ThreadPoolExecutor(max_workers=2) as pool:
        together = list(pool.map(lambda j: run_traffic(*j), jobs))
    for x, y in zip(alone, together, strict=True):
        assert_runs_equal(x, y)


def test_ego_is_a_sumo_vehicle_on_the_road() -> None:
    for name in ("sumo-highway", "sumo-suburban", "sumo-urban"):
        run = run_scenario(name, SECONDS)
        s = load_scenario(name)
        assert run.backend == "sumo"
        np.testing.assert_allclose(run.ego_size_m, EGO_SIZE_M)
        assert on_road(run.static_world, run.ego_pose[:, :2]).all(), name
        speed = np.linalg.norm(run.ego_velocity_mps, axis=1)
        # the velocity is the displacement over the tick: sideways drift (sublane model, up to
        # 0.6 m/s) and SUMO's per-edge lane-length scaling add a little to the target speed
        assert speed.max() <= 1.02 * s.ego.target_speed_mps
        assert speed.max() > 0.5 * s.ego.target_speed_mps, name


def test_highway_ego_starts_where_asked() -> None:
    run = run_scenario("sumo-highway", SECONDS)
    s = load_scenario("sumo-highway")
    # forward carriageway starts at (0, 0) heading +x; lane 1 of 3 (3.2 m lanes) is 4.8 m right of the
    # carriageway's left edge, which is half the 3 m median right of the centre line
    x, y, _, yaw = run.ego_pose[0]
    centre = highway_centreline(4000.0)
    yc = np.interp(x, centre[:, 0], centre[:, 1])
    heading = np.arctan2(*np.diff(centre[:2], axis=0)[0][::-1])
    assert abs(yaw - heading) < 0.1
    assert (y - yc) * np.cos(yaw) == pytest.approx(-4.8 - MEDIAN_WIDTH_M / 2, abs=0.2)
    # SUMO puts the front bumper at departPos (t = 0 is the insertion step): the footprint
    # centre is half a length behind it (arc length ~ x on this gentle start of the curve)
    assert x == pytest.approx(s.ego.start_offset_m - EGO_SIZE_M[0] / 2, abs=0.1)


def test_velocity_is_the_displacement_over_the_tick() -> None:
    # 12 s: past the first batch of ticks the backend converts at once (sim.backend._CHUNK_TICKS)
    run = run_scenario("sumo-urban", 12.0)
    assert len(run.times_ns) > 100
    dt = run.tick_ns / 1e9
    vehicles = run.classes != CLASS_INDEX["pedestrian"]
    both = run.present[1:] & run.present[:-1] & vehicles[None]
    disp = run.pose[1:, :, :2] - run.pose[:-1, :, :2]
    # SUMO's Euler update moves a vehicle by its new speed over the tick; the adapter reports the
    # footprint centre's displacement over the tick, so x(k) = x(k-1) + v(k) dt holds exactly
    np.testing.assert_allclose(disp[both], run.velocity_mps[1:, :, :2][both] * dt, atol=1e-9)
    np.testing.assert_allclose(np.diff(run.ego_pose[:, :2], axis=0), run.ego_velocity_mps[1:, :2] * dt, atol=1e-9)
    # a vehicle's first tick has SUMO's speed along its yaw (there is no tick before it)
    first = np.argmax(run.present, axis=0)
    v0 = run.velocity_mps[first, np.arange(len(first)), :2]
    yaw0 = run.pose[first, np.arange(len(first)), 3]
    np.testing.assert_allclose(np.cos(yaw0) * v0[:, 1] - np.sin(yaw0) * v0[:, 0], 0.0, atol=1e-9)


def test_classes_and_sizes_in_documented_ranges() -> None:
    urban = run_scenario("sumo-urban", SECONDS)
    highway = run_scenario("sumo-highway", SECONDS)
    for run in (urban, highway):
        for c, size in zip(run.classes, run.size_m, strict=True):
            lo, hi = np.array(CLASS_SIZE_RANGES_M[ACTOR_CLASSES[c]]).T
            assert np.all(size >= lo - 1e-3) and np.all(size <= hi + 1e-3)
    names_urban = {ACTOR_CLASSES[c] for c in urban.classes}
    assert {"car", "pedestrian", "bicycle"} <= names_urban
    assert not {"bicycle", "pedestrian"} & {ACTOR_CLASSES[c] for c in highway.classes}
    # pedestrians walk slowly on sidewalks; cars drive on the road
    ped = urban.classes == CLASS_INDEX["pedestrian"]
    assert np.linalg.norm(urban.velocity_mps[:, ped], axis=-1)[urban.present[:, ped]].max() < 3.0
    car = urban.classes == CLASS_INDEX["car"]
    xy = urban.pose[:, car, :2][urban.present[:, car]]
    assert on_road(urban.static_world, xy).mean() > 0.97


def test_static_worlds_match_their_scenarios() -> None:
    hw = run_scenario("sumo-highway", SECONDS).static_world
    sub = run_scenario("sumo-suburban", SECONDS).static_world
    urb = run_scenario("sumo-urban", SECONDS).static_world
    kinds = {n: {ROADSIDE_KINDS[k] for k in w.object_kinds} for n, w in (("hw", hw), ("sub", sub), ("urb", urb))}
    assert "guard_rail" in kinds["hw"] and "building" not in kinds["hw"]
    assert "guard_rail" not in kinds["sub"] and {"building", "parked_vehicle", "tree"} <= kinds["sub"]
    assert urb.sidewalk_polygons and not sub.sidewalk_polygons
    for w in (hw, sub, urb):
        corners = box_corners(w.object_pose, w.object_size_m).reshape(-1, 2)
        assert not points_in_polygons(corners, w.road_polygons + w.sidewalk_polygons).any()
        # solid edge lines; dashed lane lines (motorway, urban) or centre lines (suburban, one lane each way)
        assert {m.dashed for m in w.lane_markings} == {True, False}
    # the motorway curves: its heading changes along the road
    x0, y0, x1, y1 = hw.bounds_m
    assert y1 - y0 > 100.0 and x1 - x0 > 3000.0


def test_a_bad_network_gives_one_line_with_what_sumo_said(tmp_path: Path) -> None:
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge id='x'><lane id='x_0' index='0' speed='1' length='-5' shape='0,0 1,0'/></edge></net>")
    traffic = TrafficConfig(backend="sumo", sumo=SumoConfig(network="file", net_file=str(bad)))
    s = load_scenario("sumo-highway")
    with pytest.raises(TrafficError) as info:
        run_traffic(traffic, s.ego, s.world, 1.0, 1)
    message = str(info.value)
    assert "\n" not in message and message.startswith("sumo:")
    missing = dataclasses.replace(traffic, sumo=SumoConfig(network="file", net_file=str(tmp_path / "no.net.xml")))
    with pytest.raises(TrafficError, match="net_file: file not found"):
        run_traffic(missing, s.ego, s.world, 1.0, 1)


# ----------------------------------------------------------------------------- motion physics
#
# Measured from the recorded positions (footprint centres) in each actor's own frame, only where
# the actor is present at every tick a difference needs (vehicles enter and leave the network;
# an actor back from a teleport would start a new stretch). Road users only: walking people
# stop and turn on the spot. Bounds (docs/traffic.md, "Motion"):

#: Lateral acceleration, per tick and at the camera rate, m/s^2 (what a driver pulls in a brisk
#: lane change or junction turn; SUMO's turn speeds are limited to 1.5 m/s^2 on average). Every
#: class, motorcycles included: they used to reach 4.6 per tick when placed at t = 0 on a lane
#: that did not lead on along their route (a late lane change at speed, then a turn at 1.4 x its
#: limit); vehicles of t = 0 now start on a lane that does.
A_LAT_MAX = 4.0
#: The same bound at the camera rate (second differences over +-1/30 s of ``state_at``'s C1
#: interpolation), for every actor-frame. SUMO's sublane model ends some lateral moves by
#: stopping sideways within one tick, and some junction lanes start at a heading kink: a one-tick
#: step of the velocity that any curve through the raw tick positions turns into an acceleration
#: at least as large as the tick's (the cubic showed up to 5.46 m/s^2). The recorder's 3-tap filter
#: (``sim.backend.smooth_vehicle_ticks``) spreads such a step over two ticks: measured at most
#: 3.3 m/s^2 (docs/traffic.md, "Motion").
#: Yaw rate of a road vehicle, rad/s: |w| = |a_lat| / v and |w| = v k with a curvature k of at
#: most 1 / 4 m, so |w| <= sqrt(4 m/s^2 / 4 m) = 1 rad/s at any speed.
YAW_RATE_MAX = 1.0
#: Longitudinal jerk, m/s^3: 99 % of vehicle-ticks within 10 on the motorway (brisk driving) and
#: within 25 in the towns (stops for lights and crossings, start-up in queues), all within 75
#: (SUMO's car-following may still go from accelerating to hard braking within one tick; the
#: recorder's filter spreads that over two ticks: measured at most 45, 97 before it).
JERK_P99 = {"sumo-highway": 10.0, "sumo-suburban": 25.0, "sumo-urban": 25.0}
JERK_MAX = 75.0
CAMERA_HZ = 30.0


def _road(run) -> np.ndarray:
    return run.classes != CLASS_INDEX["pedestrian"]


def _lateral(a: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    return -a[..., 0] * np.sin(yaw) + a[..., 1] * np.cos(yaw)


def tick_lateral_accel(run) -> np.ndarray:
    """|a_lat| (m/s^2) from second differences of the positions over one tick, where defined."""
    dt = run.tick_ns / 1e9
    p, ok = run.pose[..., :2], run.present
    a = (p[2:] - 2 * p[1:-1] + p[:-2]) / dt**2
    valid = ok[2:] & ok[1:-1] & ok[:-2] & _road(run)[None]
    return np.abs(_lateral(a, run.pose[1:-1, :, 3]))[valid]


def camera_samples(run, hz: float = CAMERA_HZ) -> dict[str, np.ndarray]:
    """Every actor at ``hz`` through ``TrafficRun.state_at`` (what the cameras sample): (S, N, 2)
    ``xy``, (S, N) ``yaw``, ``yaw_rate``, ``speed`` and ``ok`` (in the state)."""
    times = np.arange(0, run.duration_ns + 1, round(1e9 / hz), dtype=np.int64)
    n = len(run.actor_ids)
    out = {"xy": np.zeros((len(times), n, 2)), "yaw": np.zeros((len(times), n)), "yaw_rate": np.zeros((len(times), n)),
           "speed": np.zeros((len(times), n)), "ok": np.zeros((len(times), n), dtype=bool)}
    for i, t in enumerate(times):
        s = run.state_at(int(t))
        col = s.actor_ids - 1
        out["xy"][i, col], out["yaw"][i, col], out["ok"][i, col] = s.pose[:, :2], s.pose[:, 3], True
        out["yaw_rate"][i, col] = s.yaw_rate_rad_s
        out["speed"][i, col] = np.linalg.norm(s.velocity_mps[:, :2], axis=1)
    return out


def camera_lateral_accel(run, baseline_s: float, samples: dict | None = None) -> np.ndarray:
    """|a_lat| at every camera instant from second differences over +-``baseline_s``."""
    cam = samples if samples is not None else camera_samples(run)
    xy, yaw, ok = cam["xy"], cam["yaw"], cam["ok"]
    h = round(baseline_s * CAMERA_HZ)
    a = (xy[2 * h:] - 2 * xy[h:-h] + xy[:-2 * h]) / (h / CAMERA_HZ) ** 2
    valid = ok[2 * h:] & ok[h:-h] & ok[:-2 * h] & _road(run)[None]
    return np.abs(_lateral(a, yaw[h:-h]))[valid]


def speed_agreement(run) -> np.ndarray:
    """| |step| - |v| dt | / |step| over every tick a road vehicle moves (> 0.5 m/s) on, the ego's too."""
    dt = run.tick_ns / 1e9
    step = np.linalg.norm(np.diff(run.pose[..., :2], axis=0), axis=-1)
    speed = np.linalg.norm(run.velocity_mps[1:, :, :2], axis=-1)
    valid = run.present[1:] & run.present[:-1] & _road(run)[None] & (step > 0.5 * dt)
    e_step = np.linalg.norm(np.diff(run.ego_pose[:, :2], axis=0), axis=-1)
    e_speed = np.linalg.norm(run.ego_velocity_mps[1:, :2], axis=-1)
    e_valid = e_step > 0.5 * dt
    return np.concatenate([np.abs(step - speed * dt)[valid] / step[valid],
                           np.abs(e_step - e_speed * dt)[e_valid] / e_step[e_valid]])


def heading_slip(run) -> np.ndarray:
    """|yaw - direction of motion| (rad) of road vehicles moving faster than 2 m/s."""
    v = run.velocity_mps[..., :2]
    moving = run.present & _road(run)[None] & (np.linalg.norm(v, axis=-1) > 2.0)
    slip = np.arctan2(v[..., 1], v[..., 0]) - run.pose[..., 3]
    return np.abs((slip + np.pi) % (2 * np.pi) - np.pi)[moving]


def yaw_rate(run) -> np.ndarray:
    """|yaw rate| (rad/s) of road vehicles moving faster than 1 m/s, the ego's too."""
    moving = run.present & _road(run)[None] & (np.linalg.norm(run.velocity_mps[..., :2], axis=-1) > 1.0)
    return np.concatenate([np.abs(run.yaw_rate_rad_s[moving]), np.abs(run.ego_yaw_rate_rad_s)])


def longitudinal_jerk(run) -> np.ndarray:
    """|jerk| along the heading (m/s^3) from third differences of the positions."""
    dt = run.tick_ns / 1e9
    p, ok = run.pose[..., :2], run.present
    j = (p[3:] - 3 * p[2:-1] + 3 * p[1:-2] - p[:-3]) / dt**3
    yaw = run.pose[1:-2, :, 3]
    valid = ok[3:] & ok[2:-1] & ok[1:-2] & ok[:-3] & _road(run)[None]
    return np.abs(j[..., 0] * np.cos(yaw) + j[..., 1] * np.sin(yaw))[valid]


HIGHWAY_SEEDS, HIGHWAY_S = range(1, 11), 60.0
GRID_SEEDS, GRID_S = (1, 2, 3), 20.0


@pytest.fixture(scope="module")
def highway_runs() -> list:
    return [run_scenario("sumo-highway", HIGHWAY_S, seed) for seed in HIGHWAY_SEEDS]


@pytest.fixture(scope="module")
def grid_runs() -> dict:
    return {name: [run_scenario(name, GRID_S, seed) for seed in GRID_SEEDS] for name in ("sumo-suburban", "sumo-urban")}


def _all(highway_runs: list, grid_runs: dict) -> list[tuple[str, object]]:
    return [("sumo-highway", r) for r in highway_runs] + [(n, r) for n, runs in grid_runs.items() for r in runs]


def test_the_motorway_has_no_phantom_queues(highway_runs: list) -> None:
    """Acceptance of issue 12: under 1 % of the vehicle-seconds on the motorway below 1 m/s."""
    shares = []
    for run in highway_runs:
        speed = np.linalg.norm(run.velocity_mps[..., :2], axis=-1)[run.present]
        shares.append(float(np.mean(speed < 1.0)))
        assert run.present.sum() > 50_000  # a busy road: ~125 vehicles over the minute
    assert max(shares) < 0.01, shares


def test_lateral_acceleration_per_tick_and_at_the_camera_rate(highway_runs: list, grid_runs: dict) -> None:
    for name, run in _all(highway_runs, grid_runs):
        tick = tick_lateral_accel(run)
        assert tick.max() <= A_LAT_MAX, (name, run.seed, tick.max())
    # what the cameras see: 30 Hz samples of state_at, C1 between ticks (three seeds each)
    for name, run in _all(highway_runs[:3], grid_runs):
        cam = camera_samples(run)
        camera = camera_lateral_accel(run, baseline_s=1 / CAMERA_HZ, samples=cam)
        assert camera.size > 10_000
        assert camera.max() <= A_LAT_MAX, (name, run.seed, camera.max())
        # over a tick's length the interpolation's own curvature averages out: the tick bound holds
        assert camera_lateral_accel(run, baseline_s=0.1, samples=cam).max() <= A_LAT_MAX, (name, run.seed)
        # and so do the yaw rate and speed state_at gives between the ticks (its curve's derivatives)
        moving = cam["ok"] & _road(run)[None] & (cam["speed"] > 1.0)
        assert np.abs(cam["yaw_rate"][moving]).max() <= YAW_RATE_MAX, (name, run.seed)


def test_recorded_speed_agrees_with_the_position_change(highway_runs: list, grid_runs: dict) -> None:
    for name, run in _all(highway_runs, grid_runs):
        err = speed_agreement(run)
        assert err.size > 1000 and err.max() <= 0.01, (name, run.seed, err.max())


def test_yaw_follows_the_direction_of_motion(highway_runs: list, grid_runs: dict) -> None:
    for run in highway_runs:  # lane changes at 0.6 m/s sideways: under 0.03 rad at motorway speeds
        assert heading_slip(run).max() <= 0.03, run.seed
    long = (CLASS_INDEX["truck"], CLASS_INDEX["bus"])
    for name, runs in grid_runs.items():
        for run in runs:
            short = dataclasses.replace(run, present=run.present & ~np.isin(run.classes, long)[None])
            # a long body's centre swings out in a junction turn: a kinematic slip angle
            assert heading_slip(short).max() <= 0.15, (name, run.seed)
            assert heading_slip(run).max() <= 0.3, (name, run.seed)


def test_yaw_rate_is_physical(highway_runs: list, grid_runs: dict) -> None:
    for name, run in _all(highway_runs, grid_runs):
        assert yaw_rate(run).max() <= YAW_RATE_MAX, (name, run.seed)
    for run in highway_runs:  # the motorway's radii are 900 m and more: 0.04 rad/s at 33 m/s
        assert np.quantile(yaw_rate(run), 0.99) <= 0.06, run.seed


def test_jerk_is_bounded(highway_runs: list, grid_runs: dict) -> None:
    for name, run in _all(highway_runs, grid_runs):
        jerk = longitudinal_jerk(run)
        assert np.quantile(jerk, 0.99) <= JERK_P99[name], (name, run.seed, np.quantile(jerk, 0.99))
        assert jerk.max() <= JERK_MAX, (name, run.seed, jerk.max())


def test_motorway_lane_changes_take_seconds(highway_runs: list) -> None:
    """Offsets from the centre line: vehicles change lanes, sideways at most ~0.6 m/s."""
    centre = highway_centreline(20_000.0)
    heading = np.arctan2(*np.diff(centre, axis=0).T[::-1])
    changes, fastest = 0, 0.0
    for run in highway_runs:
        x, y = run.pose[..., 0], run.pose[..., 1]
        i = np.clip(np.searchsorted(centre[:, 0], x) - 1, 0, len(heading) - 1)
        offset = -(x - centre[i, 0]) * np.sin(heading[i]) + (y - centre[i, 1]) * np.cos(heading[i])
        dt = run.tick_ns / 1e9
        both = run.present[1:] & run.present[:-1]
        fastest = max(fastest, float(np.abs(np.diff(offset, axis=0) / dt)[both].max()))
        for j in range(offset.shape[1]):
            o = offset[run.present[:, j], j]
            if len(o) > 50 and np.ptp(o) > 2.5:  # moved across at least most of a 3.2 m lane
                changes += 1
    assert changes >= 50  # about 5 per seed-minute and more
    assert fastest <= 0.75, fastest  # 0.6 m/s of lateral speed plus the curve's geometry


def test_urban_run_has_pedestrians_walking(grid_runs: dict) -> None:
    for run in grid_runs["sumo-urban"]:
        ped = run.classes == CLASS_INDEX["pedestrian"]
        assert ped.sum() > 50
        speed = np.linalg.norm(run.velocity_mps[:, ped, :2], axis=-1)[run.present[:, ped]]
        assert 0.5 < np.median(speed[speed > 0.1]) < 2.0
    for run in grid_runs["sumo-suburban"]:
        assert not (run.classes == CLASS_INDEX["pedestrian"]).any()
