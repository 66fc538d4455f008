"""An OpenSCENARIO storyboard inside the SUMO run (sim.openscenario.sumo, docs/openscenario.md), against
closed-form expectations on a straight OpenDRIVE road: a linear speed change reaches its target when its
rate says, a time trigger fires at its time, a distance trigger within one tick of its distance, a lane
change finishes within its duration at the sublane model's lateral speeds; overrides change the drive,
the same file and seed give the same bytes, entities that start overlapping are refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_openscenario import (
    BASE_ENTITIES,
    BASE_INIT,
    lane_init,
    speed_action,
    story,
    time_condition,
    vehicle,
    write_case,
    xosc,
)

import sim
from harness.scenario import load_scenario
from rvd.cli import main
from sim.openscenario.runtime import MAX_SPEED_LAT_MPS

TICK = 0.1
LANE_Y = {-1: -1.75, -2: -5.25, -3: -8.75}  # the straight road's right lanes (centre lines)

PARAMETERS = ('<ParameterDeclaration name="BrakeTime" parameterType="double" value="1.0"/>'
              '<ParameterDeclaration name="CutDistance" parameterType="double" value="40.0"/>')
LANE_CHANGE = """<LateralAction><LaneChangeAction>
  <LaneChangeActionDynamics dynamicsShape="cubic" value="4.0" dynamicsDimension="time"/>
  <LaneChangeTarget><RelativeTargetLane entityRef="Cutter" value="1"/></LaneChangeTarget>
  </LaneChangeAction></LateralAction>"""
DISTANCE = """<Condition name="d" delay="0" conditionEdge="none"><ByEntityCondition>
  <TriggeringEntities triggeringEntitiesRule="any"><EntityRef entityRef="Cutter"/></TriggeringEntities>
  <EntityCondition><RelativeDistanceCondition entityRef="Ego" relativeDistanceType="longitudinal" freespace="false"
    value="$CutDistance" rule="lessThan"/></EntityCondition></ByEntityCondition></Condition>"""
#: The ego (20 m/s, lane -2, s = 50); a lead 100 m ahead braking from 20 to 10 m/s at 2 m/s^2 from
#: BrakeTime; a slower car (15 m/s) in the lane right of the ego, 60 m ahead, moving into the ego's lane
#: over 4 s (cubic) once the ego is within CutDistance of it.
CASE = xosc(BASE_ENTITIES + vehicle("Cutter"),
            BASE_INIT.replace('s="100"', 's="150"') + lane_init("Cutter", -3, 110, 15),
            story("Lead", speed_action(10, "linear", 2.0, "rate"), time_condition("$BrakeTime"), name="brake")
            + story("Cutter", LANE_CHANGE, DISTANCE, name="cut"), parameters=PARAMETERS)


def _run(toml: Path, seconds: float, overrides: dict | None = None) -> sim.TrafficRun:
    sc = load_scenario(toml, overrides)
    return sim.run_traffic(sc.traffic, sc.ego, sc.world, seconds, sc.seed, horizon_s=sc.horizon_s)


@pytest.fixture(scope="module")
def case(tmp_path_factory) -> Path:
    return write_case(tmp_path_factory.mktemp("osc"), CASE, duration_s=9.0)


@pytest.fixture(scope="module")
def run(case) -> sim.TrafficRun:
    return _run(case, 9.0)


def _actor(run: sim.TrafficRun, x0: float) -> int:
    """The column of the actor that starts at x = x0 (its footprint centre)."""
    return int(np.argmin(np.abs(run.pose[0, :, 0] - x0)))


def test_a_linear_speed_change_reaches_its_target_when_its_rate_says_and_a_time_trigger_fires_at_its_time(run):
    t = run.times_ns / 1e9
    lead = _actor(run, 150.0)
    speed = np.linalg.norm(run.velocity_mps[:, lead, :2], axis=1)
    # 20 m/s until BrakeTime = 1 s, then 2 m/s^2 down to 10 m/s: 5 s later, at 6 s
    want = np.clip(20.0 - 2.0 * np.clip(t - 1.0, 0.0, None), 10.0, None)
    assert np.abs(speed - want).max() < 0.06  # the recorder's 3-tap filter moves a kink by a/4 tick
    assert np.abs(speed[t < 0.95] - 20.0).max() < 1e-6  # untouched before the trigger
    assert t[np.argmax(speed < 19.9)] == pytest.approx(1.1)  # fired at 1.0 s: the step from 1.0 on brakes
    reached = t[np.argmax(speed < 10.06)]
    assert abs(reached - 6.0) <= TICK + 1e-9
    assert np.abs(speed[t > 6.15] - 10.0).max() < 1e-6  # then held


def test_a_distance_trigger_fires_within_one_tick_and_the_lane_change_keeps_its_duration_and_lateral_limits(run):
    t = run.times_ns / 1e9
    cutter = _actor(run, 110.0)
    # SUMO moves a vehicle's front along the lane change and reports its heading of motion, so the
    # footprint centre, half a length behind along it, trails the front sideways by L/2 x v_lat / v
    # (0.2 m here) until it settles: the front is where the shape is executed (docs/openscenario.md)
    half = run.size_m[cutter, 0] / 2
    y = run.pose[:, cutter, 1] + half * np.sin(run.pose[:, cutter, 3])
    gap = run.pose[:, cutter, 0] - run.ego_pose[:, 0]  # longitudinal, the road runs along +x
    fire = int(np.argmax(gap < 40.0))
    assert 2.0 < t[fire] < 6.0 and np.all(np.abs(y[:fire] - LANE_Y[-3]) < 1e-9)
    start = int(np.argmax(np.abs(y - LANE_Y[-3]) > 1e-4))
    assert start - fire in (0, 1)  # within one tick of the distance
    t0 = t[fire]
    # cubic over 4 s: y0 + 3.5 (3 tau^2 - 2 tau^3); done within its duration (one tick), then in lane
    tau = np.clip((t - t0) / 4.0, 0.0, 1.0)
    path = LANE_Y[-3] + 3.5 * tau * tau * (3.0 - 2.0 * tau)
    assert np.abs(y - path).max() < 0.02
    assert np.all(np.abs(y[t >= t0 + 4.0 + TICK - 1e-9] - LANE_Y[-2]) < 0.01)
    # the lateral speed peaks at the shape's 1.5 x 3.5 m / 4 s, within the sublane model's limit
    vy = np.diff(y) / TICK
    assert 1.25 < vy.max() < 1.5 * 3.5 / 4.0 + 0.02 <= MAX_SPEED_LAT_MPS
    assert np.abs(np.diff(vy)).max() / TICK < 6.0 * 3.5 / 16.0 + 0.3  # and its acceleration 6 x 3.5 / 4^2
    centre_vy = run.velocity_mps[:, cutter, 1]  # the body's centre: no faster sideways than its front
    assert centre_vy.max() < 1.5 * 3.5 / 4.0 + 0.02
    assert np.abs(run.pose[t >= t0 + 5.0, cutter, 1] - LANE_Y[-2]).max() < 0.01  # settled a second later
    front_x = run.pose[:, cutter, 0] + half * np.cos(run.pose[:, cutter, 3])
    assert np.abs(np.diff(front_x) / TICK - 15.0).max() < 1e-3  # the lane change leaves its speed alone


def test_overrides_change_the_drive_and_the_same_file_and_seed_give_the_same_bytes(case):
    a, b = _run(case, 1.5), _run(case, 1.5)
    for field in ("present", "pose", "velocity_mps", "ego_pose", "ego_velocity_mps", "size_m", "classes"):
        assert getattr(a, field).tobytes() == getattr(b, field).tobytes(), field
    early = _run(case, 1.5, {"traffic.sumo.openscenario_parameters.BrakeTime": 0.5})
    lead = _actor(a, 150.0)
    at_1s = round(1.0 / TICK)
    assert np.linalg.norm(a.velocity_mps[at_1s, lead, :2]) == pytest.approx(20.0, abs=0.06)
    assert np.linalg.norm(early.velocity_mps[at_1s, lead, :2]) == pytest.approx(19.0, abs=0.06)


def test_entities_only_sumo_sees_overlapping_are_exit_2_one_line_and_nothing_written(tmp_path, capsys):
    # a WorldPosition 2 m ahead of the ego and 1.65 m to its left: the boxes overlap in the world
    world = ('<Private entityRef="Lead"><PrivateAction><TeleportAction><Position><WorldPosition x="52" y="-3.6" h="0"/>'
             '</Position></TeleportAction></PrivateAction></Private>')
    toml = write_case(tmp_path, xosc(BASE_ENTITIES, lane_init("Ego", -2, 50, 20) + world))
    out = tmp_path / "drive"
    assert main(["simulate", str(toml), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "case.xosc: Storyboard/Init/Actions/Private[Lead]/PrivateAction/TeleportAction: 'Lead' starts overlapping " \
           "'Ego'" in err
    assert not out.exists() and not Path(f"{out}.partial").exists()


def test_a_drive_records_its_xosc_catalogs_and_parameters_relative_with_hashes(tmp_path):
    out = tmp_path / "drive"
    repo = Path(__file__).resolve().parents[2]
    assert main(["simulate", str(repo / "scenarios" / "osc-stopped-vehicle.toml"), "--out", str(out), "--seconds",
                 "0.5", "--quiet"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert [(s["role"], s["file"]) for s in meta["sources"]] == [
        ("network", "networks/motorway-onramp.xodr"), ("openscenario", "openscenario/stopped-vehicle.xosc"),
        ("openscenario_catalog", "openscenario/catalogs/vehicles.xosc")]
    for src in meta["sources"]:
        import hashlib
        assert src["sha256"] == hashlib.sha256((repo / "scenarios" / src["file"]).read_bytes()).hexdigest()
    assert meta["openscenario_parameters"] == {"EgoSpeed": 25.0, "StopDistance": 200.0}
    assert meta["scenario"]["traffic"]["sumo"]["openscenario"] == "openscenario/stopped-vehicle.xosc"
    assert str(tmp_path) not in (out / "meta.json").read_text() and str(repo) not in (out / "meta.json").read_text()
