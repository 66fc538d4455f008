"""SUMO (libsumo) behind the traffic interface: determinism, conversions, isolation."""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from traffic_helpers import assert_runs_equal, run_scenario

from sensors.scenario import load_scenario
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
        assert speed.max() <= s.ego.target_speed_mps + 1e-6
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


def test_velocity_agrees_with_displacement_over_a_tick() -> None:
    run = run_scenario("sumo-highway", SECONDS)
    dt = run.tick_ns / 1e9
    both = run.present[1:] & run.present[:-1]
    disp = run.pose[1:, :, :2] - run.pose[:-1, :, :2]
    # SUMO's Euler update moves by the new speed: x(k) = x(k-1) + v(k) dt along the lane
    err = np.linalg.norm(disp - run.velocity_mps[1:, :, :2] * dt, axis=-1)[both]
    assert np.median(err) < 0.01
    assert np.quantile(err, 0.99) < 0.25  # lane changes move sideways too
    e_err = np.linalg.norm(np.diff(run.ego_pose[:, :2], axis=0) - run.ego_velocity_mps[1:, :2] * dt, axis=1)
    assert np.max(e_err) < 0.25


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
