"""The stress-test traffic (``backend = "placed"``): vehicles stand where the scenario puts them.

Everything is closed-form, so the checks are exact: the distances ahead of the ego, the number of
vehicles at each, their lanes and speeds; the lane choice hides far vehicles least; bad placements are
refused in one line naming the field.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from harness.scenario import load_scenario, scenario_path
from rvd.cli import main
from sim.config import PlacedConfig, SettingError
from sim.placed_backend import PlacedBackend, _covered, choose_lanes
from sim.run import run_traffic


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("stress-distance")


def _backend(scenario, **placed) -> PlacedBackend:
    traffic = dataclasses.replace(scenario.traffic, placed=dataclasses.replace(scenario.traffic.placed, **placed))
    return PlacedBackend(traffic, scenario.ego, scenario.world, scenario.seed, scenario.duration_s)


def test_vehicles_stand_at_the_scenario_distances_for_the_whole_run(scenario) -> None:
    cfg = scenario.traffic.placed
    run = run_traffic(scenario.traffic, scenario.ego, scenario.world, 5.0, scenario.seed)
    assert run.pose.shape[1] == len(cfg.distances_m) * cfg.per_distance
    ahead = run.pose[:, :, 0] - run.ego_pose[:, None, 0]  # (T, N) metres along the road
    # relative speed 0 in the shipped scenario: every tick, the same distances, per_distance at each
    np.testing.assert_allclose(ahead, np.broadcast_to(ahead[0], ahead.shape), atol=1e-9)
    values, counts = np.unique(np.round(ahead[0], 9), return_counts=True)
    np.testing.assert_allclose(values, cfg.distances_m)
    assert set(counts.tolist()) == {cfg.per_distance}
    # lanes: centres at lane * width, inside the jitter; never two vehicles of one distance in one lane
    lane = np.round(run.pose[0, :, 1] / cfg.lane_width_m)
    assert np.all(np.abs(run.pose[0, :, 1] - lane * cfg.lane_width_m) <= cfg.lateral_jitter_m + 1e-12)
    assert np.all((lane >= 0) & (lane < cfg.lanes_count))
    for d in cfg.distances_m:
        at = np.isclose(ahead[0], d)
        assert len(set(lane[at].tolist())) == cfg.per_distance
    ego_speed = np.linalg.norm(run.ego_velocity_mps, axis=1)
    np.testing.assert_allclose(ego_speed, scenario.ego.target_speed_mps)
    np.testing.assert_allclose(run.ego_pose[:, 1], scenario.ego.start_lane * cfg.lane_width_m)


def test_relative_speeds_move_each_vehicle_at_its_drawn_speed(scenario) -> None:
    traffic = dataclasses.replace(scenario.traffic, placed=dataclasses.replace(
        scenario.traffic.placed, distances_m=(40.0, 120.0, 200.0), per_distance=1, relative_speed_mps=(-1.0, 1.0)))
    run = run_traffic(traffic, scenario.ego, scenario.world, 4.0, scenario.seed)
    ahead = run.pose[:, :, 0] - run.ego_pose[:, None, 0]
    rel = run.velocity_mps[0, :, 0] - run.ego_velocity_mps[0, 0]
    assert np.all(np.abs(rel) <= 1.0) and np.ptp(rel) > 0
    np.testing.assert_allclose(ahead[-1] - ahead[0], rel * 4.0, atol=1e-9)


def test_the_same_seed_gives_the_same_run_and_a_shorter_run_is_a_prefix(scenario) -> None:
    a = run_traffic(scenario.traffic, scenario.ego, scenario.world, 3.0, 5, horizon_s=6.0)
    b = run_traffic(scenario.traffic, scenario.ego, scenario.world, 6.0, 5)
    np.testing.assert_array_equal(a.pose, b.pose[: a.pose.shape[0]])
    np.testing.assert_array_equal(a.classes, b.classes)
    c = run_traffic(scenario.traffic, scenario.ego, scenario.world, 3.0, 6, horizon_s=6.0)
    assert not np.array_equal(a.size_m, c.size_m)


def test_lanes_are_chosen_so_that_far_vehicles_are_hidden_least() -> None:
    # one vehicle at each of 20, 40 and 80 m on 3 lanes, the ego in the middle one
    lanes = choose_lanes(np.array([20.0, 40.0, 80.0]), np.full(3, 2.0), 3, 3.5, 1)
    assert lanes[0] != 1  # the nearest leaves the middle of the view to the far ones (tie: farthest lane)
    intervals = [((y - 1.0) / d, (y + 1.0) / d) for y, d in zip((lanes - 1) * 3.5, (20.0, 40.0, 80.0), strict=True)]
    for j in range(1, 3):
        assert _covered(intervals[j], intervals[:j]) == 0.0
    # a wall: the ego's lane and both neighbours taken at 20 m; at 200 m the least covered lane wins
    wall = choose_lanes(np.array([20.0, 20.0, 20.0, 200.0]), np.full(4, 2.0), 3, 3.5, 1)
    assert sorted(wall[:3].tolist()) == [0, 1, 2]
    assert _covered((0.0, 1.0), [(0.25, 0.5), (0.4, 0.75)]) == pytest.approx(0.5)


def test_bad_placements_are_refused_naming_the_field(scenario) -> None:
    with pytest.raises(SettingError, match="per_distance"):
        PlacedConfig(lanes_count=2, per_distance=3)
    with pytest.raises(SettingError, match="distances_m"):
        PlacedConfig(distances_m=(50.0, 40.0))
    with pytest.raises(SettingError, match="relative_speed_mps"):
        PlacedConfig(relative_speed_mps=(1.0, -1.0))
    with pytest.raises(Exception, match=r"traffic\.placed\.distances_m: .*in the ego's lane"):
        _backend(scenario, distances_m=(12.0,), per_distance=5, relative_speed_mps=(-1.0, -1.0))


@pytest.mark.parametrize(("name", "value", "field"), [
    ("per_distance", "9", "traffic.placed.per_distance"),
    ("distances_m", '[30.0, "far"]', "traffic.placed.distances_m[1]"),
    ("lane_width_m", "1.0", "traffic.placed.lane_width_m"),
    ("start_lane", "6", "ego.start_lane"),
])
def test_a_bad_stress_scenario_exits_with_one_line(tmp_path, capsys, name: str, value: str, field: str) -> None:
    text = Path(scenario_path("stress-distance")).read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(re.sub(rf"(?m)^{name} = .*$", f"{name} = {value}", text))
    assert bad.read_text() != text
    # the loader refuses bad values; a lane the road does not have is found when the traffic starts
    argv = ["traffic", str(bad), "--seconds", "1"] if name == "start_lane" else ["scenarios", "--check", str(bad)]
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1, err
    assert str(bad) in err[0] and field in err[0], err[0]
