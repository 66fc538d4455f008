"""highway-env behind the traffic interface (ci-tiny's backend)."""

from __future__ import annotations

import numpy as np
from traffic_helpers import assert_runs_equal, run_scenario

from sim.actors import CLASS_SIZE_RANGES_M, ROAD_VEHICLE_CLASSES
from sim.state import ACTOR_CLASSES, CLASS_INDEX, ROADSIDE_KINDS
from sim.static_world import box_corners, on_road, points_in_polygons

SECONDS = 4.0


def test_same_seed_identical_other_seed_different() -> None:
    a = run_scenario("ci-tiny", SECONDS)
    b = run_scenario("ci-tiny", SECONDS, seed=None)
    from harness.scenario import load_scenario
    from sim import run_traffic

    s = load_scenario("ci-tiny")
    again = run_traffic(s.traffic, s.ego, s.world, SECONDS, s.seed)
    assert_runs_equal(a, again)
    assert_runs_equal(a, b)
    other = run_traffic(s.traffic, s.ego, s.world, SECONDS, s.seed + 1)
    assert not np.array_equal(a.pose[0], other.pose[0]) or not np.array_equal(a.classes, other.classes)
    assert not np.allclose(a.pose[:, :, :2].mean(), other.pose[:, :, :2].mean())


def test_shape_tick_and_world_frame() -> None:
    run = run_scenario("ci-tiny", SECONDS)
    T = round(SECONDS / 0.1) + 1
    assert run.backend == "highway-env"
    assert run.tick_ns == 100_000_000 and run.times_ns.shape == (T,)
    assert run.pose.shape == (T, 25, 4) and run.present.all()
    # highway-env's lanes are at y(hw) = 0, 4, 8: world y = 0, -4, -8; start_lane 1 from the right is -4
    assert run.ego_pose[0, 1] == -4.0
    lane_y = -np.round(run.pose[0, :, 1] / 4.0) * 4.0
    assert set(np.unique(-lane_y)) <= {0.0, -4.0, -8.0}
    assert np.all(run.pose[..., 2] == 0.0)
    # everyone drives towards +x
    assert np.all(run.velocity_mps[..., 0] > 0) and np.all(run.ego_velocity_mps[:, 0] > 0)


def test_velocity_agrees_with_displacement_over_a_tick() -> None:
    run = run_scenario("ci-tiny", SECONDS)
    dt = run.tick_ns / 1e9
    disp = run.pose[1:, :, :2] - run.pose[:-1, :, :2]
    # the velocity recorded at tick k is the mean over [k, k+1]: x(k+1) = x(k) + v(k) dt
    err = np.linalg.norm(disp - run.velocity_mps[:-1, :, :2] * dt, axis=-1)
    assert np.max(err) < 1e-9
    e_err = np.linalg.norm(np.diff(run.ego_pose[:, :2], axis=0) - run.ego_velocity_mps[:-1, :2] * dt, axis=1)
    assert np.max(e_err) < 1e-9
    # highway-env's initial speed: its Euler step moves by the speed at the start of the step
    assert abs(np.linalg.norm(run.ego_velocity_mps[0]) - 25.0) < 1e-9


def test_classes_and_sizes_in_documented_ranges() -> None:
    run = run_scenario("ci-tiny", SECONDS)
    names = {ACTOR_CLASSES[c] for c in run.classes}
    assert names <= set(ROAD_VEHICLE_CLASSES)
    assert "car" in names
    for c, size in zip(run.classes, run.size_m, strict=True):
        lo, hi = np.array(CLASS_SIZE_RANGES_M[ACTOR_CLASSES[c]]).T
        assert np.all(size >= lo) and np.all(size <= hi)
    assert len(set(map(tuple, run.size_m))) == len(run.size_m)  # drawn, not a fixed 5 x 2 m


def test_ego_and_traffic_stay_on_the_road() -> None:
    run = run_scenario("ci-tiny", SECONDS)
    world = run.static_world
    assert on_road(world, run.ego_pose[:, :2]).all()
    assert on_road(world, run.pose[..., :2].reshape(-1, 2)).all()
    # roadside objects stand off the road, the right kinds for a motorway
    corners = box_corners(world.object_pose, world.object_size_m).reshape(-1, 2)
    assert not points_in_polygons(corners, world.road_polygons).any()
    kinds = {ROADSIDE_KINDS[k] for k in world.object_kinds}
    assert {"guard_rail", "pole", "tree"} <= kinds and "building" not in kinds
    dashed = [m.dashed for m in world.lane_markings]
    assert sorted(dashed) == [False, False, True, True]  # 3 lanes: 2 edge lines, 2 lane lines
    x0, _, x1, _ = world.bounds_m
    assert x0 <= run.ego_pose[:, 0].min() - 200 and x1 >= run.ego_pose[:, 0].max() + 200


def test_static_world_is_built_for_the_horizon_not_the_duration() -> None:
    from harness.scenario import load_scenario
    from sim import run_traffic

    s = load_scenario("ci-tiny")
    short = run_traffic(s.traffic, s.ego, s.world, 2.0, s.seed, horizon_s=20.0)
    full = run_scenario("ci-tiny", 20.0)  # horizon = duration = 20 s
    assert short.static_world.bounds_m == full.static_world.bounds_m
    assert np.array_equal(short.static_world.object_pose, full.static_world.object_pose)
    # the 2 s run's world already holds everyone's whole 20 s, with room to spare ahead
    assert on_road(short.static_world, full.ego_pose[:, :2]).all()
    assert on_road(short.static_world, full.pose[..., :2].reshape(-1, 2)).all()
    assert short.static_world.bounds_m[2] >= full.pose[..., 0].max() + 200


def test_trucks_are_bigger_than_cars_in_a_dense_mix() -> None:
    run = run_scenario("highway-env", 1.0)
    cls = run.classes
    assert (cls == CLASS_INDEX["truck"]).any() and (cls == CLASS_INDEX["car"]).any()
    assert run.size_m[cls == CLASS_INDEX["truck"], 0].min() > run.size_m[cls == CLASS_INDEX["car"], 0].max()
