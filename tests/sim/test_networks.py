"""Networks from files (sim.networks): the shipped OpenDRIVE and OSM networks convert, carry valid demand
on every seed, and give a static world whose lines lie on the lanes' borders; the conversion cache; bad
files are one line and exit 2, with nothing written.

The demand checks run without SUMO itself (the converted network read with sumolib); one short run per
network starts libsumo in a child process (``sim.run_traffic``)."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harness.scenario import load_scenario, scenarios_dir, shipped_scenarios
from rvd.cli import main
from sim import TrafficError, networks, run_traffic
from sim.config import SettingError, SumoConfig
from sim.state import ROADSIDE_KINDS
from sim.static_world import box_corners, points_in_polygons, polyline_length, resample
from sim.sumo_backend import _ego_route, build_network, read_net, road_geometry, write_demand

SHIPPED = ("opendrive-motorway", "osm-town")
HORIZON_S = 60.0


@pytest.fixture(scope="module")
def nets(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Per shipped scenario: (scenario, the converted network read with sumolib, a folder for routes)."""
    out = {}
    for name in SHIPPED:
        s = load_scenario(name)
        folder = tmp_path_factory.mktemp(name)
        out[name] = (s, read_net(build_network(s.traffic.sumo, folder, 0.0)), folder)
    return out


def _check_demand(name: str, s, n, path: Path) -> tuple[int, int]:
    """Assert that every vehicle's route is connected for its class and every walk is walkable, and that
    the ego's route is long enough, without U-turns; return (vehicles, persons)."""
    net = n.net
    root = ET.parse(path).getroot()
    assert not list(root.iter("trip")), "trips left for SUMO to route"
    vclass = {t.get("id"): t.get("vClass") for t in root.iter("vType")}
    vehicles, persons = list(root.iter("vehicle")), list(root.iter("person"))
    for v in vehicles:
        cls = vclass[v.get("type")]
        edges = [net.getEdge(e) for e in v.find("route").get("edges").split()]
        assert any(ln.allows(cls) for ln in edges[0].getLanes()), (name, v.get("id"), cls)
        for a, b in itertools.pairwise(edges):
            assert b in a.getAllowedOutgoing(cls), (name, v.get("id"), cls, a.getID(), b.getID())
        lane = v.get("departLane")
        if lane.isdigit():
            assert edges[0].getLanes()[int(lane)].allows(cls), (name, v.get("id"))
            if len(edges) > 1:  # on a lane that leads on along the route (the ego too, on a file's network)
                assert edges[1] in edges[0].getLanes()[int(lane)].getOutgoingEdges(), (name, v.get("id"))
        pos = v.get("departPos")
        if pos[0].isdigit():
            assert 0.0 <= float(pos) <= edges[0].getLength(), (name, v.get("id"), pos)
        if v.get("id") == "ego":
            assert all(b.getToNode() != a.getFromNode() for a, b in itertools.pairwise(edges)), "a U-turn"
            left = sum(e.getLength() for e in edges) - float(pos)
            assert left >= s.ego.target_speed_mps * HORIZON_S, (name, left)
    for p in persons:  # on sidewalks, between two that are joined
        walk = p.find("walk")
        a, b = net.getEdge(walk.get("from")), net.getEdge(walk.get("to"))
        for e in (a, b):
            assert any(ln.allows("pedestrian") and not ln.allows("passenger") for ln in e.getLanes())
        assert net.getShortestPath(a, b, vClass="pedestrian", ignoreDirection=True)[0], (name, p.get("id"))
    return len(vehicles), len(persons)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(min_value=0, max_value=2**63 - 1))
def test_every_route_on_every_shipped_network_is_drivable(nets: dict, seed: int) -> None:
    for name, (s, n, folder) in nets.items():
        path = folder / f"{seed}.rou.xml"
        write_demand(n, s.traffic, s.ego, HORIZON_S, seed, path)
        vehicles, persons = _check_demand(name, s, n, path)
        assert vehicles > 10, name
        assert (persons > 10) == (name == "osm-town"), name  # the town has sidewalks and walkers


def test_many_seeds_give_valid_demand_and_the_ego_starts_everywhere(nets: dict) -> None:
    """Consecutive seeds beside hypothesis's spread-out ones; on the motorway the ego starts at each entry
    (both carriageways and the on-ramp) for some seed."""
    starts = set()
    for seed in range(12):
        for name, (s, n, folder) in nets.items():
            path = folder / f"loop{seed}.rou.xml"
            write_demand(n, s.traffic, s.ego, HORIZON_S, seed, path)
            _check_demand(name, s, n, path)
            if name == "opendrive-motorway":
                ego = next(v for v in ET.parse(path).getroot().iter("vehicle") if v.get("id") == "ego")
                starts.add(ego.find("route").get("edges").split()[0])
    assert starts == {"-1", "-2", "4"}  # forward carriageway, on-ramp, back carriageway


@pytest.mark.parametrize("name", SHIPPED)
def test_the_ego_route_for_a_longer_horizon_extends_the_shorter(nets: dict, name: str) -> None:
    s, n, _ = nets[name]
    cfg = s.traffic.sumo
    short, pos_a = _ego_route(n, cfg, 1000.0, s.ego.start_offset_m, 5, drive_m=300.0)
    long, pos_b = _ego_route(n, cfg, 4000.0, s.ego.start_offset_m, 5, drive_m=1200.0)
    assert pos_a == pos_b and [e.getID() for e in long[:len(short)]] == [e.getID() for e in short]


def test_a_network_too_short_for_the_drive_is_one_line(nets: dict) -> None:
    s, n, _ = nets["opendrive-motorway"]
    with pytest.raises(TrafficError, match=r"no route long enough for the ego") as info:
        _ego_route(n, s.traffic.sumo, 1e5, s.ego.start_offset_m, 1, drive_m=50_000.0)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", SHIPPED)
def test_a_short_run_drives_on_the_converted_network(name: str) -> None:
    s = load_scenario(name)
    run = run_traffic(s.traffic, s.ego, s.world, 1.5, 7, horizon_s=s.horizon_s)
    moved = float(np.linalg.norm(run.ego_pose[-1, :2] - run.ego_pose[0, :2]))
    assert moved > 3.0 and run.present.any(axis=0).sum() > 10


# ----------------------------------------------------------------------------- the static world

def _distance_to_polylines(points: np.ndarray, lines: list[np.ndarray]) -> np.ndarray:
    """(K,) distance of each point to the nearest segment of any of the polylines."""
    a = np.concatenate([ln[:-1] for ln in lines])
    b = np.concatenate([ln[1:] for ln in lines])
    d = b - a
    out = np.empty(len(points))
    for i, p in enumerate(points):
        t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12), 0.0, 1.0)
        out[i] = np.min(np.linalg.norm(a + t[:, None] * d - p, axis=1))
    return out


@pytest.mark.parametrize("name", SHIPPED)
def test_the_markings_lie_on_the_lane_borders(nets: dict, name: str) -> None:
    """Every marking within 3 cm of a lane border as sumolib draws it (the lane's shape moved sideways by
    half its width: ``sumolib.geomhelper.move2side``), and every car lane's border between lanes marked."""
    from sumolib.geomhelper import move2side

    s, n, _ = nets[name]
    geometry = road_geometry(n, s.traffic.sumo)
    borders = []
    for e in n.road_edges:
        for ln in e.getLanes():
            if ln.allows("passenger") or ln.allows("bicycle"):
                shape = [tuple(p[:2]) for p in ln.getShape()]
                borders += [np.asarray(move2side(shape, side * ln.getWidth() / 2)) for side in (-1.0, 1.0)]
    assert len(geometry.markings) > 20
    for pts, _ in geometry.markings:
        assert float(_distance_to_polylines(pts[::5], borders).max()) < 0.03, name
    lines = [pts for pts, _ in geometry.markings]
    for e in n.road_edges:
        drive = sorted((ln for ln in e.getLanes() if ln.allows("passenger")), key=lambda ln: ln.getIndex())
        for a in drive[:-1]:  # the line between two car lanes is there (the motorway's are all marked)
            mid = np.asarray(move2side([tuple(p[:2]) for p in a.getShape()], a.getWidth() / 2))
            probe = mid[len(mid) // 2][None]
            assert _distance_to_polylines(probe, lines)[0] < 0.03, (name, a.getID())


def _lines_at(geometry, y: float, x0: float, x1: float) -> set[bool]:
    """The dashed flags of the markings running along y = ``y`` between x0 and x1 (the motorway's straights)."""
    found = set()
    for line, dashed in geometry.markings:
        pts, _ = resample(line, np.arange(0.0, polyline_length(line), 1.0))  # a straight is two points
        inside = (pts[:, 0] > x0) & (pts[:, 0] < x1)
        if inside.sum() > 5 and np.all(np.abs(pts[inside, 1] - y) < 0.02):
            found.add(bool(dashed))
    return found


def test_the_opendrive_road_marks_decide_solid_and_dashed(nets: dict) -> None:
    """On the file's own coordinates (kept: no offset): the upstream straight (road 1, x -480..-20, its
    reference line y = 0) and the merge section (road 3: acceleration lane to x = 320)."""
    s, n, _ = nets["opendrive-motorway"]
    g = road_geometry(n, s.traffic.sumo)
    assert _lines_at(g, 0.0, -480, -20) == {False}  # the centre line: solid
    for y in (-3.5, -7.0, 3.5, 7.0):
        assert _lines_at(g, y, -480, -20) == {True}, y  # between the lanes: broken
    for y in (-10.5, 10.5):
        assert _lines_at(g, y, -480, -20) == {False}, y  # the carriageway's edge: solid
    assert _lines_at(g, -10.5, 40, 300) == {True}  # lane -3 | acceleration lane: broken
    assert _lines_at(g, -14.0, 40, 300) == {False}  # the acceleration lane's edge: solid
    assert _lines_at(g, -10.5, 340, 400) == {False}  # after it ends, the edge again: solid


def test_the_osm_buildings_and_trees_stand_in_the_static_world(nets: dict) -> None:
    s, n, _ = nets["osm-town"]
    geometry = road_geometry(n, s.traffic.sumo)
    fixed = geometry.fixed_objects
    kinds = [k for k, _, _ in fixed]
    osm = Path(s.traffic.sumo.net_file).read_text()
    assert kinds.count("building") == osm.count('k="building"') == 14
    assert kinds.count("tree") == osm.count('v="tree"') > 10
    levels = [z[2] for k, _, z in fixed if k == "building"]
    assert min(levels) == 2 * networks.BUILDING_LEVEL_M and max(levels) == 5 * networks.BUILDING_LEVEL_M
    from sim.static_world import build_static_world
    from sim.streams import Stream, stream_rng

    world = build_static_world(geometry, s.world, stream_rng(1, Stream.STATIC_WORLD))
    got = world.object_kinds[:len(fixed)]
    assert [ROADSIDE_KINDS[k] for k in got] == kinds  # first, every one kept: none is on the road
    assert np.allclose(world.object_pose[:len(fixed)], np.array([p for _, p, _ in fixed]))
    corners = box_corners(world.object_pose, world.object_size_m).reshape(-1, 2)
    assert not points_in_polygons(corners, world.road_polygons + world.sidewalk_polygons).any()
    assert world.sidewalk_polygons


# ----------------------------------------------------------------------------- the cache

def test_a_second_conversion_comes_from_the_cache_and_new_bytes_convert_again(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RVD_CACHE_DIR", str(tmp_path / "cache"))
    source = tmp_path / "m.xodr"
    source.write_bytes((scenarios_dir() / "networks" / "motorway-onramp.xodr").read_bytes())
    first = networks.convert("opendrive", source)
    assert not first.hit and first.net.parent == tmp_path / "cache" / "networks"
    ran = []
    real = networks._run
    monkeypatch.setattr(networks, "_run", lambda *a, **k: ran.append(a) or real(*a, **k))
    again = networks.convert("opendrive", source)
    assert again.hit and again.net == first.net and not ran  # netconvert did not run
    source.write_bytes(source.read_bytes() + b"<!-- changed -->\n")
    changed = networks.convert("opendrive", source)
    assert not changed.hit and changed.net != first.net and len(ran) == 1
    def network(path: Path) -> bytes:  # without netconvert's header comment (it says when it ran)
        return re.sub(rb"<!--.*?-->", b"", path.read_bytes(), flags=re.S)

    assert network(changed.net) == network(first.net)  # a comment changes nothing in the network
    # only whole results in the cache: no temporary folders or files left
    assert sorted(p.name for p in (tmp_path / "cache" / "networks").iterdir()) == \
        sorted([first.net.name, changed.net.name])
    # other options (sidewalks on an OSM town) are another entry
    osm = scenarios_dir() / "networks" / "town-blocks.osm"
    a, b = networks.convert("osm", osm, sidewalks=False), networks.convert("osm", osm, sidewalks=True)
    assert a.key != b.key and a.polygons is not None and a.polygons.is_file()


# ----------------------------------------------------------------------------- settings, errors, records

def test_the_network_keys_are_checked() -> None:
    assert SumoConfig(network="opendrive", net_file="a/b.XODR").net_file == "a/b.XODR"
    assert SumoConfig(network="osm", net_file="t.osm.xml").network == "osm"
    with pytest.raises(SettingError, match=r"net_file: network = \"opendrive\" reads a .xodr file, got 'x.osm'"):
        SumoConfig(network="opendrive", net_file="x.osm")
    with pytest.raises(SettingError, match="give net_file exactly when"):
        SumoConfig(network="osm")
    with pytest.raises(SettingError, match="give net_file exactly when"):
        SumoConfig(network="urban", net_file="x.osm")


def test_shipped_scenarios_are_the_toml_files_beside_the_networks_folder() -> None:
    shipped = shipped_scenarios()
    assert {"opendrive-motorway", "osm-town"} <= {p.stem for p in shipped}
    assert all(p.suffix == ".toml" and p.parent == scenarios_dir() for p in shipped)


def test_the_scenario_records_its_network_relative_with_its_hash() -> None:
    s = load_scenario("opendrive-motorway")
    assert Path(s.traffic.sumo.net_file).is_absolute()  # for sim, which cannot know the scenario's folder
    assert s.to_dict()["traffic"]["sumo"]["net_file"] == "networks/motorway-onramp.xodr"
    data = (scenarios_dir() / "networks" / "motorway-onramp.xodr").read_bytes()
    assert s.sources() == [{"role": "network", "file": "networks/motorway-onramp.xodr",
                            "sha256": hashlib.sha256(data).hexdigest()}]
    assert load_scenario("sumo-urban").sources() == []


def _scenario(tmp_path: Path, kind: str, net: str) -> Path:
    path = tmp_path / "net.toml"
    path.write_text('name = "net"\ndescription = "x"\nseed = 1\nduration_s = 2.0\n[traffic]\nbackend = "sumo"\n'
                    f'[traffic.sumo]\nnetwork = "{kind}"\nnet_file = "{net}"\n[ego]\ntarget_speed_mps = 10.0\n')
    return path


@pytest.mark.parametrize(("kind", "net", "said"), [
    ("opendrive", "missing.xodr", "traffic.sumo.net_file: file not found"),
    ("opendrive", "bad.xodr", "netconvert failed: unexpected end of input"),
    ("osm", "bad.osm", "netconvert failed: "),
])
def test_a_bad_network_file_is_one_line_exit_2_and_nothing_written(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        kind: str, net: str, said: str) -> None:
    monkeypatch.setenv("RVD_CACHE_DIR", str(tmp_path / "cache"))
    good = scenarios_dir() / "networks" / ("motorway-onramp.xodr" if kind == "opendrive" else "town-blocks.osm")
    if net.startswith("bad"):  # a truncated file
        (tmp_path / net).write_bytes(good.read_bytes()[:2500])
    scenario = _scenario(tmp_path, kind, net)
    out = tmp_path / "drive"
    assert main(["simulate", str(scenario), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and said in err and net in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted({"net.toml", net} - {"missing.xodr"}
                                                                | ({"cache"} if net.startswith("bad") else set()))
    if net.startswith("bad"):  # the failed conversion left nothing in the cache
        assert not any((tmp_path / "cache" / "networks").iterdir())


def test_a_network_without_roads_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RVD_CACHE_DIR", str(tmp_path / "cache"))
    empty = tmp_path / "empty.osm"
    empty.write_text('<?xml version="1.0"?>\n<osm version="0.6"><node id="1" lat="52" lon="13"/></osm>\n')
    s = load_scenario("osm-town")
    traffic = dataclasses.replace(s.traffic, sumo=dataclasses.replace(s.traffic.sumo, net_file=str(empty)))
    with pytest.raises(TrafficError) as info:
        run_traffic(traffic, s.ego, s.world, 1.0, 1)
    assert "\n" not in str(info.value) and "empty.osm" in str(info.value)
