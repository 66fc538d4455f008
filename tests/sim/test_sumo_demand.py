"""SUMO demand: valid by construction, prefix-stable in the horizon, and SUMO's route errors.

The demand writer runs here without SUMO itself (networks from netgenerate / netconvert,
read with sumolib); the route-error test starts libsumo in a child process of its own.
"""

from __future__ import annotations

import dataclasses
import itertools
import multiprocessing
import tempfile
import xml.etree.ElementTree as ET
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harness.scenario import load_scenario
from sim import TrafficError
from sim.config import SumoConfig, TrafficConfig
from sim.sumo_backend import build_network, read_net, write_demand

#: (scenario the settings come from, changes to its [traffic.sumo]): every network kind, and
#: the grid with and without sidewalks, traffic lights and several lanes.
KINDS = {
    "highway": ("sumo-highway", {}),
    "highway-2-lanes-cyclists": ("sumo-highway", {"lanes": 2, "length_m": 1500.0, "bicycles_per_hour": 600.0}),
    "suburban": ("sumo-suburban", {}),
    "urban": ("sumo-urban", {}),
    "urban-3-lanes-no-lights": ("sumo-urban", {"lanes": 3, "traffic_lights": False, "grid_blocks": 3}),
}
HORIZON_S = 60.0


@pytest.fixture(scope="module")
def networks(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Per kind: (traffic, ego, the network read with sumolib, a folder for routes files)."""
    out = {}
    for kind, (name, changes) in KINDS.items():
        s = load_scenario(name)
        traffic = dataclasses.replace(s.traffic, sumo=dataclasses.replace(s.traffic.sumo, **changes))
        if "cyclists" in kind:  # and a class mix that asks for bicycles too
            traffic = dataclasses.replace(traffic, class_mix=dataclasses.replace(traffic.class_mix, bicycle=0.3))
        folder = tmp_path_factory.mktemp(kind)
        out[kind] = (traffic, s.ego, read_net(build_network(traffic.sumo, folder, 0.0)), folder)
    return out


def _routes(path: Path) -> tuple[dict[str, str], list[ET.Element], list[ET.Element]]:
    """(vType id -> vClass, vehicles, persons) of a routes file."""
    root = ET.parse(path).getroot()
    vclass = {t.get("id"): t.get("vClass") for t in root.iter("vType")}
    return vclass, list(root.iter("vehicle")), list(root.iter("person"))


def _check_valid(kind: str, traffic: TrafficConfig, n, path: Path) -> int:
    """Assert that every route of the file is drivable; return how many vehicles it has."""
    net = n.net
    vclass, vehicles, persons = _routes(path)
    assert not list(ET.parse(path).getroot().iter("trip")), "trips left for SUMO to route"
    highway = traffic.sumo.network == "highway"
    for v in vehicles:
        cls = vclass[v.get("type")]
        route = v.find("route")
        assert route is not None, v.get("id")
        edges = [net.getEdge(e) for e in route.get("edges").split()]
        first = edges[0]
        assert any(ln.allows(cls) for ln in first.getLanes()), (kind, v.get("id"), cls, first.getID())
        for a, b in itertools.pairwise(edges):
            assert b in a.getAllowedOutgoing(cls), (kind, v.get("id"), cls, a.getID(), b.getID())
        lane = v.get("departLane")
        if lane.isdigit():
            assert first.getLanes()[int(lane)].allows(cls), (kind, v.get("id"))
            if v.get("id") != "ego" and len(edges) > 1:  # placed at t = 0 on a lane that leads on
                assert edges[1] in first.getLanes()[int(lane)].getOutgoingEdges(), (kind, v.get("id"))
        pos = v.get("departPos")
        if pos[0].isdigit():
            assert 0.0 <= float(pos) <= first.getLength(), (kind, v.get("id"), pos)
        if highway:
            assert cls != "bicycle", (kind, v.get("id"))
            assert len({e.getID()[0] for e in edges}) == 1, (kind, v.get("id"), "changes carriageway")
    if highway:
        assert not persons
    for p in persons:
        walk = p.find("walk")
        a, b = net.getEdge(walk.get("from")), net.getEdge(walk.get("to"))
        assert net.getShortestPath(a, b, vClass="pedestrian", ignoreDirection=True)[0], (kind, p.get("id"))
    return len(vehicles)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(min_value=0, max_value=2**63 - 1))
def test_every_route_of_every_network_kind_is_drivable(networks: dict, seed: int) -> None:
    for kind, (traffic, ego, n, folder) in networks.items():
        path = folder / f"{seed}.rou.xml"
        write_demand(n, traffic, ego, HORIZON_S, seed, path)
        assert _check_valid(kind, traffic, n, path) > 10, kind


def test_many_seeds_give_valid_routes(networks: dict) -> None:
    """A plain loop over consecutive seeds besides hypothesis's spread-out ones."""
    for seed in range(12):
        for kind in ("highway", "urban"):
            traffic, ego, n, folder = networks[kind]
            path = folder / f"loop{seed}.rou.xml"
            write_demand(n, traffic, ego, HORIZON_S, seed, path)
            _check_valid(kind, traffic, n, path)


def test_highway_trips_keep_to_one_carriageway_in_both_directions(networks: dict) -> None:
    traffic, ego, n, folder = networks["highway"]
    path = folder / "directions.rou.xml"
    write_demand(n, traffic, ego, HORIZON_S, 5, path)
    _, vehicles, _ = _routes(path)
    ways = [v.find("route").get("edges").split() for v in vehicles if v.get("id") != "ego"]
    starts = {w[0][0] for w in ways}
    assert starts == {"f", "b"}
    for w in ways:  # from where it starts to the carriageway's end, edge after edge
        idx = [int(e[1:]) for e in w]
        assert np.all(np.diff(idx) == (1 if w[0][0] == "f" else -1))


def test_grid_vehicles_of_t0_have_their_own_places(networks: dict) -> None:
    traffic, ego, n, folder = networks["urban"]
    path = folder / "places.rou.xml"
    types = write_demand(n, traffic, ego, HORIZON_S, 3, path)
    _, vehicles, _ = _routes(path)
    spans: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for v in vehicles:
        if float(v.get("depart")) > 0 or v.get("id") == "ego":
            continue
        first = v.find("route").get("edges").split()[0]
        front = float(v.get("departPos"))
        length = float(types[v.get("type")][1][0])
        assert front <= 0.6 * n.net.getEdge(first).getLength() + 1e-6
        spans.setdefault((first, v.get("departLane")), []).append((front - length, front))
    assert sum(len(s) for s in spans.values()) > 20
    for s in spans.values():
        s.sort()
        for (_, f0), (b1, _) in itertools.pairwise(s):
            assert b1 > f0, "two vehicles placed on each other at t = 0"


@pytest.mark.parametrize("kind", ["highway", "urban"])
def test_the_first_seconds_do_not_depend_on_the_horizon(networks: dict, kind: str) -> None:
    traffic, ego, n, folder = networks[kind]
    short, long = folder / "h30.rou.xml", folder / "h90.rou.xml"
    write_demand(n, traffic, ego, 30.0, 11, short)
    write_demand(n, traffic, ego, 90.0, 11, long)

    def early(path: Path) -> list[bytes]:
        root = ET.parse(path).getroot()
        return [ET.tostring(el) for el in root if el.tag != "vType" and el.get("id") != "ego"
                and float(el.get("depart")) < 30.0]

    a, b = early(short), early(long)
    assert len(a) > 20 and a == b
    ego_a = next(v for v in ET.parse(short).getroot().iter("vehicle") if v.get("id") == "ego")
    ego_b = next(v for v in ET.parse(long).getroot().iter("vehicle") if v.get("id") == "ego")
    route_a, route_b = ego_a.find("route").get("edges").split(), ego_b.find("route").get("edges").split()
    where = ("departPos", "departLane")
    assert {k: ego_a.get(k) for k in where} == {k: ego_b.get(k) for k in where}
    assert route_b[:len(route_a)] == route_a  # the walk for the longer horizon extends the shorter one
    if kind == "urban":
        assert len(route_b) > len(route_a)


def test_grid_networks_keep_their_traffic_lights_and_sidewalks(networks: dict) -> None:
    def tls(kind: str) -> int:
        return sum(node.getType() == "traffic_light" for node in networks[kind][2].net.getNodes())

    assert tls("urban") >= 25  # every junction of the 5 x 5 blocks
    assert tls("suburban") == 0 and tls("urban-3-lanes-no-lights") == 0
    assert len(networks["urban"][2].walk_edges) > 50 and not networks["suburban"][2].walk_edges
    crossings = [e for e in networks["urban"][2].net.getEdges(withInternal=True) if e.getFunction() == "crossing"]
    assert crossings


def _run_with_a_broken_route(net_kind: str) -> str:
    """In a child process: the shipped scenario with one vehicle whose route SUMO cannot drive."""
    import sim.sumo_backend as sb
    from sim.backend import record_run

    original = sb.write_demand

    def broken(n, traffic, ego, horizon_s, seed, path):
        types = original(n, traffic, ego, horizon_s, seed, path)
        root = ET.parse(path).getroot()
        bad = ET.Element("vehicle", {"id": "broken", "type": "car_0", "depart": "0.50"})
        ET.SubElement(bad, "route", edges="f0 b0")  # from one carriageway onto the other: no connection
        at = next(i for i, el in enumerate(root) if el.tag == "vehicle" and float(el.get("depart")) > 0.5)
        root.insert(at, bad)
        ET.ElementTree(root).write(path)
        return types

    sb.write_demand = broken
    s = load_scenario(net_kind)
    backend = sb.SumoBackend(s.traffic, s.ego, s.world, 1, 5.0)
    try:
        record_run(backend, 5.0, 1)
    except TrafficError as exc:
        return str(exc)
    finally:
        backend.close()
    return "no error"


def test_a_route_sumo_cannot_drive_is_one_line_traffic_error() -> None:
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        said = pool.submit(_run_with_a_broken_route, "sumo-highway").result()
    assert said.startswith("sumo: ") and "\n" not in said, said
    assert "route" in said and "broken" in said, said


def _run_with_a_route_warning(steps_after: int) -> str:
    """In a child process: SUMO's error log reports a route problem half way through a run;
    the run then goes on for ``steps_after`` ticks and stops."""
    import sim.sumo_backend as sb

    s = load_scenario("sumo-suburban")
    backend = sb.SumoBackend(s.traffic, s.ego, s.world, 1, 10.0)
    try:
        for _ in range(5):
            backend.step()
        with backend._errlog.open("a") as log:
            log.write("Warning: No connection between edge 'A0A1' and edge 'B1B0' found.\n")
        for _ in range(steps_after):
            backend.step()
        backend.close()  # reads what SUMO had not yet written out
    except TrafficError as exc:
        return str(exc)
    finally:
        backend.close()
    return "no error"


@pytest.mark.parametrize("steps_after", [60, 2])  # seen during the run / only when it closes
def test_a_route_warning_in_sumos_log_is_one_line_traffic_error(steps_after: int) -> None:
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        said = pool.submit(_run_with_a_route_warning, steps_after).result()
    assert said == "sumo: Warning: No connection between edge 'A0A1' and edge 'B1B0' found.", said


def test_no_route_options_hide_errors() -> None:
    from sim.sumo_backend import sumo_command

    with tempfile.TemporaryDirectory() as tmp:
        cmd = sumo_command(Path(tmp) / "n.net.xml", Path(tmp) / "r.rou.xml", 0.1, 1, Path(tmp) / "e.log")
    assert "--ignore-route-errors" not in cmd
    assert cmd[cmd.index("--error-log") + 1].endswith("e.log")
    assert "--lateral-resolution" in cmd
    assert SumoConfig().network == "highway"  # the default network is built by the same code
