"""SUMO through libsumo behind :class:`sim.backend.TrafficBackend`.

Networks are built at run time with SUMO's own tools from the ``[traffic.sumo]``
parameters, read from a .net.xml, or converted from an OpenDRIVE or OSM file with netconvert
into the network cache (:mod:`sim.networks`; on those the ego's route is :func:`_ego_walk`):

* ``highway``: a divided motorway, one carriageway each way either side of a 3 m median
  with a guard rail, with long S-curves (heading ``0.35 sin(2 pi s / 2000 m)`` rad at every
  100 m, each 100 m edge a circular arc, radii >= 900 m, shape points every metre);
  plain nodes/edges written here, joined by ``netconvert``. It is made at least as long
  as the ego needs for the run.
* ``suburban`` / ``urban``: ``netgenerate --grid`` (blocks x blocks, ``block_length_m``,
  ``lanes`` per direction, entry/exit streets attached at the border, 10 m kerb radii, turn
  speeds limited); with ``traffic_lights`` every junction is signalised; with
  ``pedestrians_per_hour > 0`` ``netconvert`` adds sidewalks and crossings.

Demand is seeded and valid by construction: vehicle types per class (three size variants
each, sizes from :data:`sim.actors.CLASS_SIZE_RANGES_M`), every vehicle with an explicit
route that its class can drive (sumolib's shortest path; origin/destination pairs without
one are drawn again or dropped), an initial fill at t = 0 spread over the network so the
road is not empty when the recording starts, then Poisson arrivals at the entries for the
horizon. Each trip draws from a generator of its own, so the first T seconds of demand do
not depend on the horizon. ``vehicles_per_hour`` is split by the class mix (pedestrian
weight ignored), ``bicycles_per_hour`` adds cyclists and ``pedestrians_per_hour`` adds
walkers on the sidewalks. The ego is a SUMO vehicle (``vType`` "ego", max speed ``[ego]
target_speed_mps``) on a route longer than the run needs: along the motorway, or a seeded,
prefix-stable random walk over the grid without U-turns.

Motion: SUMO's sublane model (lane changes move sideways at <= 0.6 m/s, accelerating at
1 m/s^2) and the Extended IDM for every vehicle; vehicles placed at t = 0 start on a lane that
leads on along their route; a route SUMO cannot use stops the run
with a one-line :class:`~sim.errors.TrafficError` (no ``--ignore-route-errors``).

Conversions (docs/architecture.md, "Frames, units, time"): SUMO reports the front-bumper centre and an angle in degrees
clockwise from north; the adapter gives the footprint centre ``front - L/2 (cos yaw, sin yaw)``
and ``yaw = pi/2 - radians(angle)``; a vehicle's velocity is its footprint centre's
displacement over the tick. libsumo allows one simulation per process: construct
:class:`SumoBackend` only in a process of its own (``sim.run_traffic`` does).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from itertools import chain
from pathlib import Path

import numpy as np

from sim import networks
from sim.actors import CLASS_SIZE_RANGES_M, EGO_SIZE_M, class_probabilities
from sim.backend import Tick, footprint_centre_from_front, yaw_from_sumo_angle
from sim.config import EgoConfig, SumoConfig, TrafficConfig, WorldConfig
from sim.errors import TrafficError
from sim.openscenario.sumo import SumoScript
from sim.state import ACTOR_CLASSES, CLASS_INDEX, StaticWorld
from sim.static_world import RoadGeometry, build_static_world, ccw, offset_polyline
from sim.streams import Stream, stream_rng

#: SUMO vehicle class, max speed (m/s), min gap (m) per actor class.
_VCLASS = {"car": ("passenger", 50.0, 2.5), "van": ("delivery", 42.0, 2.5), "truck": ("truck", 25.0, 3.0),
           "bus": ("bus", 27.0, 3.0), "motorcycle": ("motorcycle", 45.0, 2.0),
           "bicycle": ("bicycle", 6.5, 0.5)}
_VARIANTS = 3
#: The motorway is cut into edges of this length, each a circular arc (see highway_centreline).
_HIGHWAY_EDGE_M = 100.0
#: Width of the motorway's central reservation (a guard rail runs down its middle), metres.
MEDIAN_WIDTH_M = 3.0
#: Spacing of the motorway's shape points, metres: a vehicle crosses a few per tick, so its
#: direction changes smoothly (25 m points turned it by 0.03 rad at once, ~5 m/s^2 sideways at speed).
_HIGHWAY_STEP_M = 1.0
#: Each motorway edge ends this far short of its nodes, so the junction's internal lanes have a
#: real length (a zero-length one counts 0.1 m in SUMO: a 0.1 m stutter at every node), metres.
_HIGHWAY_NODE_GAP_M = 0.25
#: Steps SUMO gets to put the ego on the road before the run fails.
_MAX_INSERT_STEPS = 50
#: Ticks between two looks at SUMO's error log during a run (and one more at the end).
_LOG_CHECK_TICKS = 50
#: Sublane model (SL2015): lateral resolution (m); every vehicle's lateral acceleration
#: (m/s^2) and lateral speed (m/s): a lane change of 3.2 m takes about 6 s, and an aborted
#: one stops sideways at no more than 0.6 m/s per tick.
_LATERAL_RESOLUTION_M = 0.8
_LC_ACCEL_LAT = 1.0
_MAX_SPEED_LAT = 0.6
#: Driver and vehicle model of every vehicle type (the ego included): the Extended IDM
#: (jerk-limited, smooth approach to stops), gaps on the target lane twice SUMO's default
#: before a lane change (fewer changes aborted half way), the sublane dynamics above.
_DRIVER = {"carFollowModel": "EIDM", "lcAssertive": "0.5", "lcAccelLat": f"{_LC_ACCEL_LAT}",
           "maxSpeedLat": f"{_MAX_SPEED_LAT}"}
#: Speed factors (desired speed / speed limit) of the traffic: normal, sd 0.1, within [0.8, 1.15].
_SPEED_FACTOR = "normc(1,0.1,0.8,1.15)"
#: netgenerate / netconvert options of the grids: 4 decimals (not 2: 1 cm steps in the shapes
#: jolt vehicles), 40 points per junction curve (not 5: 20 degree corners), 10 m kerb radius,
#: and turn speeds limited to an average lateral acceleration of 1.5 m/s^2 (SUMO's junction
#: curves bend about 1.5 x harder in their middle than on average, and drivers go up to 15 %
#: faster than the limit: ~3.5 m/s^2 sideways in a turn at most; 1.7 gave 4.36 per tick on
#: suburban seed 6, a motorcycle at 5.8 m/s on an 8.4 m radius).
_JUNCTION_OPTIONS = ["--precision", "4", "--junctions.internal-link-detail", "40", "--default.junctions.radius", "10",
                     "--junctions.limit-turn-speed", "1.5"]



def sumo_home() -> Path:
    """SUMO's install folder: the ``eclipse-sumo`` package's, else ``$SUMO_HOME``."""
    try:
        # SUMO's packages load only where SUMO runs (an optional backend).
        import sumo

        return Path(sumo.SUMO_HOME)
    except ImportError:
        pass
    env = os.environ.get("SUMO_HOME")
    if env:
        return Path(env)
    exe = shutil.which("sumo")
    if exe:
        return Path(exe).resolve().parents[1]
    raise TrafficError("sumo backend: SUMO is not installed (pip install eclipse-sumo libsumo sumolib)")


def _tool(name: str) -> str:
    path = sumo_home() / "bin" / name
    if not path.exists():
        raise TrafficError(f"sumo backend: {name} not found in {path.parent}")
    return str(path)


def _run_tool(args: list[str], cwd: Path) -> None:
    env = dict(os.environ, SUMO_HOME=str(sumo_home()))
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip() and "SUMO_HOME" not in ln]
        quiet = f"it crashed (signal {-proc.returncode}) without a message" if proc.returncode < 0 else \
            f"exit status {proc.returncode} without a message"
        said = next((ln for ln in lines if ln.startswith("Error")), lines[-1] if lines else quiet)
        raise TrafficError(f"sumo: {Path(args[0]).name} failed: {said}")


# ----------------------------------------------------------------------------- networks

def highway_centreline(length_m: float) -> np.ndarray:
    """(M, 2) points every 5 m along the motorway's S-curved centre line, from (0, 0).

    The heading is ``0.35 sin(2 pi s / 2000 m)`` at every 100 m (the edge ends) and changes
    linearly in between: each 100 m edge is a circular arc, so the lanes of an edge are
    concentric and a lane change keeps the vehicle's place along the road (SUMO maps a
    position on every lane of an edge by one common length)."""
    n = int(np.ceil(length_m / _HIGHWAY_STEP_M))
    s = np.arange(n + 1) * _HIGHWAY_STEP_M
    knots = np.arange(0.0, s[-1] + _HIGHWAY_EDGE_M, _HIGHWAY_EDGE_M)
    heading = np.interp(s, knots, 0.35 * np.sin(2.0 * np.pi * knots / 2000.0))
    mid = 0.5 * (heading[1:] + heading[:-1])
    steps = _HIGHWAY_STEP_M * np.stack([np.cos(mid), np.sin(mid)], axis=1)
    return np.concatenate([[[0.0, 0.0]], np.cumsum(steps, axis=0)])


def _write_highway(cfg: SumoConfig, length_m: float, folder: Path) -> Path:
    # whole edges only: the road is a whole number of 100 m arcs
    pts = highway_centreline(np.ceil(length_m / _HIGHWAY_EDGE_M) * _HIGHWAY_EDGE_M)
    per_edge = round(_HIGHWAY_EDGE_M / _HIGHWAY_STEP_M)
    cuts = list(range(0, len(pts), per_edge))
    gap = _HIGHWAY_NODE_GAP_M
    nodes = ET.Element("nodes")
    for i, c in enumerate(cuts):
        ET.SubElement(nodes, "node", id=f"n{i}", x=f"{pts[c, 0]:.4f}", y=f"{pts[c, 1]:.4f}", type="priority")
    edges = ET.Element("edges")
    for i in range(len(cuts) - 1):
        seg = pts[cuts[i]:cuts[i + 1] + 1].copy()
        # end each edge a little short of its nodes: the junction's internal lanes then have a real
        # length (SUMO gives a zero-length one 0.1 m, a stutter of 0.1 m at every node)
        if i > 0:
            seg[0] += gap * (seg[1] - seg[0]) / np.linalg.norm(seg[1] - seg[0])
        if i < len(cuts) - 2:
            seg[-1] -= gap * (seg[-1] - seg[-2]) / np.linalg.norm(seg[-1] - seg[-2])
        # each carriageway's lanes lie right of its shape: shift the shapes apart to leave the median
        fwd = offset_polyline(seg, -MEDIAN_WIDTH_M / 2)
        bwd = offset_polyline(seg, +MEDIAN_WIDTH_M / 2)[::-1]
        shape = " ".join(f"{x:.4f},{y:.4f}" for x, y in fwd)
        rshape = " ".join(f"{x:.4f},{y:.4f}" for x, y in bwd)
        common = {"numLanes": str(cfg.lanes), "speed": f"{cfg.speed_limit_mps:.3f}", "priority": "10"}
        ET.SubElement(edges, "edge", id=f"f{i}", attrib={"from": f"n{i}", "to": f"n{i + 1}", "shape": shape,
                                                          **common})
        ET.SubElement(edges, "edge", id=f"b{i}", attrib={"from": f"n{i + 1}", "to": f"n{i}", "shape": rshape,
                                                          **common})
    ET.ElementTree(nodes).write(folder / "hw.nod.xml")
    ET.ElementTree(edges).write(folder / "hw.edg.xml")
    out = folder / "net.net.xml"
    _run_tool([_tool("netconvert"), "--node-files", "hw.nod.xml", "--edge-files", "hw.edg.xml",
               "--no-turnarounds", "true", "--offset.disable-normalization", "true", "--precision", "4",
               "-o", out.name], folder)
    return out


def _write_grid(cfg: SumoConfig, folder: Path) -> Path:
    grid = folder / "grid.net.xml"
    junction = "traffic_light" if cfg.traffic_lights else "priority"
    _run_tool([_tool("netgenerate"), "--grid", "--grid.number", str(cfg.grid_blocks + 1),
               "--grid.length", f"{cfg.block_length_m:.3f}", "--grid.attach-length", f"{cfg.block_length_m:.3f}",
               "-L", str(cfg.lanes), "--default.speed", f"{cfg.speed_limit_mps:.3f}", "-j", junction,
               "--no-turnarounds", "true", "--seed", "1", *_JUNCTION_OPTIONS, "-o", grid.name], folder)
    if cfg.pedestrians_per_hour <= 0:
        return grid
    out = folder / "net.net.xml"
    _run_tool([_tool("netconvert"), "-s", grid.name, "--sidewalks.guess", "true", "--crossings.guess", "true",
               "--sidewalks.guess.max-speed", f"{cfg.speed_limit_mps + 1.0:.3f}",
               "--no-turnarounds", "true", *_JUNCTION_OPTIONS, "-o", out.name], folder)
    return out


def build_network(cfg: SumoConfig, folder: Path, min_length_m: float) -> Path:
    """The .net.xml for ``cfg`` (built in ``folder``, ``cfg.net_file`` as given, or converted from it into
    the network cache: :func:`sim.networks.convert`)."""
    if cfg.network in networks.CONVERTED:
        assert cfg.net_file is not None
        return networks.convert(cfg.network, cfg.net_file, sidewalks=cfg.pedestrians_per_hour > 0,
                                traffic_lights=cfg.traffic_lights).net
    if cfg.network == "file":
        assert cfg.net_file is not None
        path = Path(cfg.net_file)
        if not path.is_file():
            raise TrafficError(f"traffic.sumo.net_file: file not found: {path}")
        # Let SUMO itself judge a given network first, so a bad one is reported in SUMO's words.
        _run_tool([_tool("sumo"), "-n", str(path.resolve()), "--begin", "0", "--end", "0", "--no-step-log", "true",
                   "--no-warnings", "true"], folder)
        return path
    if cfg.network == "highway":
        return _write_highway(cfg, max(cfg.length_m, min_length_m), folder)
    return _write_grid(cfg, folder)


# ----------------------------------------------------------------------------- demand

@dataclass(frozen=True)
class _Net:
    """What the demand and the static world need from a network (read with sumolib)."""

    net: object
    road_edges: list  # non-internal edges with a lane vehicles may use
    entries: list      # edges starting at a dead end (where traffic comes in)
    exits: list        # edges ending at a dead end
    walk_edges: list   # edges with a sidewalk
    path: Path | None = None  # the .net.xml it was read from


def read_net(path: Path) -> _Net:
    """The network at ``path`` as the demand and the static world need it."""
    # SUMO's packages load only where SUMO runs (an optional backend).
    import sumolib

    try:
        net = sumolib.net.readNet(str(path), withPedestrianConnections=True)
    except Exception as exc:  # sumolib raises whatever the XML parser says
        raise TrafficError(f"sumo: cannot read network {path}: {type(exc).__name__}: {exc}") from None
    edges = [e for e in net.getEdges() if e.getFunction() != "internal"]
    road = [e for e in edges if e.allows("passenger")]
    if not road:
        raise TrafficError(f"sumo: network {path} has no edge that cars may use")

    def dead_end(node) -> bool:
        return len({e.getID() for e in node.getIncoming() + node.getOutgoing() if e.allows("passenger")}) <= 2 \
            and len(node.getIncoming()) <= 2 and len([e for e in node.getOutgoing() if e.allows("passenger")]) <= 1

    entries = [e for e in road if dead_end(e.getFromNode())]
    exits = [e for e in road if dead_end(e.getToNode())]
    walk = [e for e in edges if any(ln.allows("pedestrian") and not ln.allows("passenger") for ln in e.getLanes())]
    return _Net(net, road, entries or road, exits or road, walk, Path(path))


def _attr(**kw: object) -> dict[str, str]:
    return {k: (f"{v:.3f}" if isinstance(v, float) else str(v)) for k, v in kw.items()}


#: Generator streams of the demand: ``stream_rng(seed, Stream.SUMO_DEMAND, stream, ...)``.
_STREAM_TYPES, _STREAM_EGO, _STREAM_VEHICLES, _STREAM_BICYCLES, _STREAM_PEDESTRIANS = range(5)
#: Extra length of the ego's grid route beyond what the horizon needs, metres: SUMO plans lanes
#: along the route up to ~3 km ahead, so the ego's behaviour in the first T seconds never
#: depends on where a route for a longer horizon would go on.
_EGO_ROUTE_LOOKAHEAD_M = 3000.0
#: Tries per trip to draw an origin and destination with a path before the trip is dropped.
_OD_TRIES = 8
#: Gap kept between the vehicles placed at t = 0 on a grid (front of one to back of the next), metres.
_PLACE_GAP_M = 8.0


def _trip_rng(seed: int, stream: int, k: int) -> np.random.Generator:
    """The generator of trip ``k`` of ``stream``: one per trip, so trip k is the same whatever
    the horizon and however many trips come before or after it."""
    return stream_rng(seed, Stream.SUMO_DEMAND, stream, k)


def _arrival_times(seed: int, stream: int, rate_per_s: float, until_s: float) -> list[float]:
    """Poisson arrival times in (0, until_s) from the stream's own generator (prefix-stable:
    a longer ``until_s`` only appends times)."""
    rng = stream_rng(seed, Stream.SUMO_DEMAND, stream, 2**32)
    times, t = [], float(rng.exponential(1.0 / rate_per_s))
    while t < until_s:
        times.append(t)
        t += float(rng.exponential(1.0 / rate_per_s))
    return times


def _ego_route(n: _Net, cfg: SumoConfig, need_m: float, start_m: float, seed: int,
               drive_m: float = 0.0) -> tuple[list, float]:
    """Edges of the ego's route and its depart position (front bumper, m along the first edge).

    The motorway's forward carriageway from ``start_m`` on; on a grid, a seeded random walk over the interior (never
    into a dead end, no U-turns) at least ``need_m`` + 3 km long, drawing one choice per
    junction from its own generator, so a walk for a longer horizon extends a shorter one. On a
    network from a file: :func:`_ego_walk` (``drive_m``: metres the ego may drive in the horizon)."""
    if cfg.network in networks.FILE_SUFFIXES:
        return _ego_walk(n, need_m, start_m, drive_m, seed)
    if cfg.network == "highway":  # from the edge holding start_offset_m to the carriageway's end
        chain = _highway_chain(n, "f")
        before = np.cumsum([0.0] + [e.getLength() for e in chain])
        i = int(np.clip(np.searchsorted(before, start_m, side="right") - 1, 0, len(chain) - 1))
        return chain[i:], min(start_m - before[i], max(chain[i].getLength() - 5.0, 0.0))
    rng = stream_rng(seed, Stream.SUMO_DEMAND, _STREAM_EGO)
    exits = {e.getID() for e in n.exits}
    entries = {e.getID() for e in n.entries}
    interior = [e for e in n.road_edges if e.getID() not in exits and e.getID() not in entries]
    pool = interior or n.road_edges
    edge = pool[int(rng.integers(len(pool)))]
    pos = float(rng.uniform(0.2, 0.6) * edge.getLength())
    walk = stream_rng(seed, Stream.SUMO_DEMAND, _STREAM_EGO, 1)
    route, length = [edge], edge.getLength() - pos
    while length < need_m + _EGO_ROUTE_LOOKAHEAD_M and len(route) < 100_000:
        out = edge.getAllowedOutgoing("passenger")
        nxt = [e for e in out if e.getID() not in exits and e.getToNode() != edge.getFromNode()]
        nxt = nxt or list(out)
        if not nxt:
            break
        nxt.sort(key=lambda e: e.getID())
        edge = nxt[int(walk.integers(len(nxt)))]
        route.append(edge)
        length += edge.getLength()
    return route, pos


def _onward(edge, allowed: set[str]) -> list:
    """The edges a car may take after ``edge`` (sorted by id), among ``allowed``, without U-turns."""
    out = [e for e in edge.getAllowedOutgoing("passenger") if e.getID() in allowed
           and e.getToNode() != edge.getFromNode()]
    return sorted(out, key=lambda e: e.getID())


def _endless_edges(n: _Net) -> set[str]:
    """The car edges from which a walk without U-turns can go on for ever (it never meets a dead end):
    every car edge, less those whose every way on leads, sooner or later, only to a dead end."""
    ids = {e.getID() for e in n.road_edges}
    onward = {e.getID(): [x.getID() for x in _onward(e, ids)] for e in n.road_edges}
    core = set(ids)
    changed = True
    while changed:
        dead = {eid for eid in core if not any(x in core for x in onward[eid])}
        core -= dead
        changed = bool(dead)
    return core


def _ego_walk(n: _Net, need_m: float, start_m: float, drive_m: float, seed: int) -> tuple[list, float]:
    """The ego's route on any network (from a file): a seeded random walk without U-turns over the edges
    cars may use, one choice per junction from its own generator (so the walk for a longer horizon
    extends a shorter one).

    Where the network has edges from which a walk can go on for ever (:func:`_endless_edges`: blocks,
    loops), the walk starts on one of them (drawn; 20 % to 60 % along it) and stays among them, at
    least ``need_m`` + 3 km long. Otherwise (a motorway, a tree of roads) it starts at an entry (a
    dead end), drawn in a seeded order, and runs to an exit; the ego departs ``start_m`` along it, and
    the first entry whose walk has ``drive_m`` + 30 m left after that is taken. None has: one line."""
    rng = stream_rng(seed, Stream.SUMO_DEMAND, _STREAM_EGO)
    core = _endless_edges(n)
    if core:
        pool = sorted((e for e in n.road_edges if e.getID() in core), key=lambda e: e.getID())
        pool = [e for e in pool if e.getLength() >= 20.0] or pool
        edge = pool[int(rng.integers(len(pool)))]
        pos = float(rng.uniform(0.2, 0.6) * edge.getLength())
        walk = stream_rng(seed, Stream.SUMO_DEMAND, _STREAM_EGO, 1)
        route, length = [edge], edge.getLength() - pos
        while length < need_m + _EGO_ROUTE_LOOKAHEAD_M and len(route) < 100_000:
            nxt = _onward(edge, core)
            edge = nxt[int(walk.integers(len(nxt)))]
            route.append(edge)
            length += edge.getLength()
        return route, pos
    ids = {e.getID() for e in n.road_edges}
    entries = sorted(n.entries, key=lambda e: e.getID())
    best = 0.0
    for j in rng.permutation(len(entries)):
        walk = stream_rng(seed, Stream.SUMO_DEMAND, _STREAM_EGO, 1, int(j))
        edge = entries[int(j)]
        route, seen = [edge], {edge.getID()}
        while len(route) < 100_000:
            nxt = [e for e in _onward(edge, ids) if e.getID() not in seen]
            if not nxt:
                break
            edge = nxt[int(walk.integers(len(nxt)))]
            route.append(edge)
            seen.add(edge.getID())
        before = np.cumsum([0.0] + [e.getLength() for e in route])
        i = int(np.clip(np.searchsorted(before, start_m, side="right") - 1, 0, len(route) - 1))
        pos = min(start_m - before[i], max(route[i].getLength() - 5.0, 0.0))
        left = float(before[-1] - before[i] - pos)
        best = max(best, left)
        if left >= drive_m + 30.0:
            return route[i:], float(pos)
    raise TrafficError(f"sumo: the network has no route long enough for the ego: at most {best:.0f} m from "
                       f"[ego] start_offset_m to a dead end, {drive_m + 30.0:.0f} m needed for the horizon at "
                       "[ego] target_speed_mps (shorten duration_s / world_horizon_s or lower the speed)")


def _highway_chain(n: _Net, direction: str) -> list:
    chain = sorted((e for e in n.road_edges if e.getID()[0] == direction), key=lambda e: int(e.getID()[1:]))
    return chain if direction == "f" else chain[::-1]


class _Router:
    """Shortest paths by vehicle class (sumolib), cached; None where there is none."""

    def __init__(self, n: _Net) -> None:
        self._net = n.net
        self._cache: dict[tuple[str, str, str], tuple | None] = {}

    def path(self, src, dst, vclass: str) -> tuple | None:
        key = (src.getID(), dst.getID(), vclass)
        if key not in self._cache:
            edges, _ = self._net.getShortestPath(src, dst, vClass=vclass)
            self._cache[key] = tuple(edges) if edges else None
        return self._cache[key]


def _departable(edge, vclass: str) -> bool:
    return any(ln.allows(vclass) for ln in edge.getLanes())


def write_demand(n: _Net, traffic: TrafficConfig, ego: EgoConfig, horizon_s: float, seed: int,
                 path: Path) -> dict[str, tuple[int, np.ndarray]]:
    """Write the routes file; return vType id -> (class index, (3,) size) for every type.

    Every vehicle gets an explicit, connected route for its class (sumolib's shortest path on
    the grid, its carriageway's chain on the motorway); an origin/destination pair without a
    path is drawn again (up to 8 times) and otherwise dropped, so SUMO is never handed an
    impossible trip. Each trip draws from a generator of its own, and arrival times from their
    stream's, so the demand of the first T seconds does not depend on ``horizon_s``.

    The parts, in the file's order: the vehicle types (:func:`_write_types`); the ego's route and
    departure (:func:`_write_ego`); the vehicles' trips per stream (:func:`_vehicle_trips`); the
    pedestrians (:func:`_pedestrian_walks`); then every trip sorted by departure time."""
    cfg = traffic.sumo
    assert cfg is not None
    seed = int(seed)
    root = ET.Element("routes")
    types = _write_types(root, cfg, ego, seed)
    # The ego first, so nothing takes its place at t = 0.
    planner = _TripPlanner(n, cfg)
    _write_ego(root, n, cfg, ego, horizon_s, seed, planner)
    trips = _vehicle_trips(n, traffic, horizon_s, seed, types, planner) + _pedestrian_walks(n, cfg, horizon_s, seed)
    # Creation order breaks ties between equal departure times.
    for _, _, el in sorted(((t, order, el) for order, (t, el) in enumerate(trips)), key=lambda e: (e[0], e[1])):
        root.append(el)
    ET.ElementTree(root).write(path)
    return types


def _write_types(root: ET.Element, cfg: SumoConfig, ego: EgoConfig, seed: int) -> dict[str, tuple[int, np.ndarray]]:
    """The ego's vType, ``_VARIANTS`` sizes per vehicle class and (with pedestrians) per pedestrian."""
    types: dict[str, tuple[int, np.ndarray]] = {}
    ET.SubElement(root, "vType", {**_attr(id="ego", vClass="passenger", length=EGO_SIZE_M[0], width=EGO_SIZE_M[1],
                                          height=EGO_SIZE_M[2], maxSpeed=float(max(ego.target_speed_mps, 0.5)),
                                          speedFactor=1.0, speedDev=0.0, minGap=2.5, sigma=0.0), **_DRIVER})
    size_rng = stream_rng(seed, Stream.SUMO_DEMAND, _STREAM_TYPES)
    for cname, (vclass, vmax, gap) in _VCLASS.items():
        for k in range(_VARIANTS):
            lo, hi = np.array(CLASS_SIZE_RANGES_M[cname]).T
            size = lo + size_rng.random(3) * (hi - lo)
            tid = f"{cname}_{k}"
            types[tid] = (CLASS_INDEX[cname], size)
            # cyclists ride in the middle of their lane: SUMO offsets a vehicle from its lane's polyline
            # along each segment's normal, so a cyclist kept right jolts forward at every corner point
            # of a junction curve (0.05 m at each of 40 points: jerks of 100 m/s^3)
            align = {"latAlignment": "center"} if cname == "bicycle" else {}
            ET.SubElement(root, "vType", {**_attr(id=tid, vClass=vclass, length=float(size[0]), width=float(size[1]),
                                                  height=float(size[2]), maxSpeed=vmax, minGap=gap),
                                          "speedFactor": _SPEED_FACTOR, **_DRIVER, **align})
    if cfg.pedestrians_per_hour > 0:
        for k in range(_VARIANTS):
            lo, hi = np.array(CLASS_SIZE_RANGES_M["pedestrian"]).T
            size = lo + size_rng.random(3) * (hi - lo)
            tid = f"pedestrian_{k}"
            types[tid] = (CLASS_INDEX["pedestrian"], size)
            ET.SubElement(root, "vType", _attr(id=tid, vClass="pedestrian", length=float(size[0]),
                                               width=float(size[1]), height=float(size[2])))
    return types


def _write_ego(root: ET.Element, n: _Net, cfg: SumoConfig, ego: EgoConfig, horizon_s: float, seed: int,
               planner: _TripPlanner) -> None:
    """The ego's vehicle: a route long enough for the drive, departing at t = 0 (its place taken on a grid)."""
    need_m = ego.start_offset_m + ego.target_speed_mps * horizon_s * 1.3 + 300.0
    route, pos = _ego_route(n, cfg, need_m, ego.start_offset_m, seed, drive_m=ego.target_speed_mps * horizon_s)
    first = route[0]
    lanes = [ln for ln in first.getLanes() if ln.allows("passenger")]
    if cfg.network in networks.FILE_SUFFIXES and len(route) > 1:
        # a lane that leads on along the route (a converted network's turn lanes, an ending acceleration lane)
        lanes = [ln for ln in lanes if route[1] in ln.getOutgoingEdges()] or lanes
    lane = lanes[min(ego.start_lane, len(lanes) - 1)]
    pos = max(pos, EGO_SIZE_M[0] + 0.5)
    ego_el = ET.Element("vehicle", _attr(id="ego", type="ego", depart=0.0, departLane=lane.getIndex(),
                                         departPos=pos, departSpeed="max"))
    ET.SubElement(ego_el, "route", edges=" ".join(e.getID() for e in route))
    root.append(ego_el)
    if cfg.network != "highway":
        planner.place(f"{first.getID()}_{lane.getIndex()}", pos, EGO_SIZE_M[0])


class _TripPlanner:
    """Origins, destinations and routes of the vehicles' trips, and their places at t = 0.

    On a grid the vehicles of t = 0 get explicit, non-overlapping places along the first 60 % of
    an edge: SUMO's random_free also puts them at an edge's very end (too fast for the junction
    just ahead: EIDM then crosses it at up to 1.7 x its speed limit) or with a long body reaching
    back into the junction behind (bent: yaw and centre jump while it straightens out).
    """

    def __init__(self, n: _Net, cfg: SumoConfig) -> None:
        self._n, self._cfg = n, cfg
        self._router = _Router(n)
        self._occupied: dict[str, list[tuple[float, float]]] = {}

    def place(self, lane_id: str, front: float, length: float) -> bool:
        """Take [front - length, front] on the lane, unless it overlaps (with a gap) a place taken."""
        back = front - length
        if any(front + _PLACE_GAP_M > b and back - _PLACE_GAP_M < f for b, f in self._occupied.get(lane_id, [])):
            return False
        self._occupied.setdefault(lane_id, []).append((back, front))
        return True

    def od(self, rng: np.random.Generator, vclass: str, length: float, initial: bool) -> tuple | None:
        """(route edges, depart lane index or None, depart position or None), or None."""
        n = self._n
        if self._cfg.network == "highway":
            chain = _highway_chain(n, "f" if rng.random() < 0.5 else "b")  # one carriageway per trip
            start = int(rng.integers(len(chain))) if initial else 0
            return tuple(chain[start:]), None, None
        src_pool = [e for e in (n.road_edges if initial else n.entries) if _departable(e, vclass)]
        dst_pool = [e for e in n.exits if e.allows(vclass)]
        if not src_pool or not dst_pool:
            return None
        for _ in range(_OD_TRIES):
            src = src_pool[int(rng.integers(len(src_pool)))]
            dst = dst_pool[int(rng.integers(len(dst_pool)))]
            if dst.getToNode() == src.getFromNode() and len(dst_pool) > 1:
                continue  # straight back out where it came in
            edges = self._router.path(src, dst, vclass)
            if edges is None:
                continue
            if not initial:
                return edges, None, None
            lanes = [ln for ln in src.getLanes() if ln.allows(vclass) and not
                     (ln.allows("pedestrian") and not ln.allows("passenger"))]
            # a lane that leads on along the route: placed on another, a vehicle must change lanes
            # within the edge, at speed, close to the junction (a motorcycle then entered its turn
            # at 1.4 x the turn's limit, SUMO planning its speed for the lane it had left)
            if len(edges) > 1:
                lanes = [ln for ln in lanes if edges[1] in ln.getOutgoingEdges()] or lanes
            lo, hi = length + 2.0, 0.6 * src.getLength()
            if not lanes or hi <= lo:
                continue
            ln = lanes[0] if vclass == "bicycle" else lanes[int(rng.integers(len(lanes)))]
            front = float(rng.uniform(lo, hi))
            if self.place(ln.getID(), front, length):
                return edges, ln.getIndex(), front
        return None


def _vehicle_trips(n: _Net, traffic: TrafficConfig, horizon_s: float, seed: int,
                   types: dict[str, tuple[int, np.ndarray]], planner: _TripPlanner) -> list[tuple[float, ET.Element]]:
    """(departure time, vehicle element) of every vehicle trip, stream after stream, in creation order."""
    cfg = traffic.sumo
    assert cfg is not None
    # Cyclists have no place on the motorway's carriageway; pedestrians come from pedestrians_per_hour.
    allowed = [c for c in _VCLASS if not (cfg.network == "highway" and c == "bicycle")]
    p = class_probabilities(traffic.class_mix, allowed) \
        if any(traffic.class_mix.weights()[c] > 0 for c in allowed) else None
    if cfg.network in networks.FILE_SUFFIXES:  # the network's own size and speeds
        (x0, y0), (x1, y1) = n.net.getBBoxXY()
        span_m = float(np.hypot(x1 - x0, y1 - y0))
        speed = float(np.median([e.getSpeed() for e in n.road_edges]))
    else:
        span_m = (cfg.length_m if cfg.network == "highway" else 1.5 * cfg.grid_blocks * cfg.block_length_m)
        speed = cfg.speed_limit_mps
    travel_s = span_m / (0.8 * speed)
    classes_all = list(ACTOR_CLASSES)
    trips: list[tuple[float, ET.Element]] = []
    for stream, rate_ph, fixed, prefix in ((_STREAM_VEHICLES, cfg.vehicles_per_hour, None, "v"),
                                           (_STREAM_BICYCLES, cfg.bicycles_per_hour, "bicycle", "c")):
        if rate_ph <= 0 or (fixed is None and p is None) or (fixed == "bicycle" and cfg.network == "highway"):
            continue  # (cyclists have no place on the motorway, whatever bicycles_per_hour says)
        rate = rate_ph / 3600.0
        n0 = int(stream_rng(seed, Stream.SUMO_DEMAND, stream, 2**32 + 1).poisson(rate * travel_s))
        times = [0.0] * n0 + _arrival_times(seed, stream, rate, horizon_s + 5.0)
        for k, t in enumerate(times):
            rng = _trip_rng(seed, stream, k)
            cls = fixed or classes_all[int(rng.choice(len(classes_all), p=p))]
            tid = f"{cls}_{int(rng.integers(_VARIANTS))}"
            initial = k < n0
            trip = planner.od(rng, _VCLASS[cls][0], float(types[tid][1][0]), initial)
            if trip is None:
                continue  # no path (or no place) for this class: never hand SUMO an impossible trip
            edges, lane_index, front = trip
            if front is not None:
                depart_lane, depart_pos = str(lane_index), f"{front:.2f}"
            else:
                depart_lane = "best" if cls != "bicycle" else "first"
                depart_pos = "random_free" if initial else "base"
            el = ET.Element("vehicle", {**_attr(id=f"{prefix}{k}", type=tid, depart=t), "departLane": depart_lane,
                                        "departSpeed": "max", "departPos": depart_pos})
            ET.SubElement(el, "route", edges=" ".join(e.getID() for e in edges))
            trips.append((t, el))
    return trips


def _pedestrian_walks(n: _Net, cfg: SumoConfig, horizon_s: float, seed: int) -> list[tuple[float, ET.Element]]:
    """(departure time, person element) of every pedestrian, in creation order (none without sidewalks)."""
    if not (cfg.pedestrians_per_hour > 0 and len(n.walk_edges) >= 2):
        return []
    rate = cfg.pedestrians_per_hour / 3600.0
    n0 = int(stream_rng(seed, Stream.SUMO_DEMAND, _STREAM_PEDESTRIANS, 2**32 + 1).poisson(rate * 300.0))
    times = [0.0] * n0 + _arrival_times(seed, _STREAM_PEDESTRIANS, rate, horizon_s + 5.0)
    walks: list[tuple[float, ET.Element]] = []
    for k, t in enumerate(times):
        rng = _trip_rng(seed, _STREAM_PEDESTRIANS, k)
        tid = f"pedestrian_{int(rng.integers(_VARIANTS))}"
        for _ in range(_OD_TRIES):
            a, b = rng.choice(len(n.walk_edges), size=2, replace=False)
            src, dst = n.walk_edges[a], n.walk_edges[b]
            if n.net.getShortestPath(src, dst, vClass="pedestrian", ignoreDirection=True)[0]:
                break
        else:
            continue
        person = ET.Element("person", _attr(id=f"p{k}", type=tid, depart=t,
                                            departPos="random" if k < n0 else "0"))
        ET.SubElement(person, "walk", attrib={"from": src.getID(), "to": dst.getID()})
        walks.append((t, person))
    return walks


# ----------------------------------------------------------------------------- static world

def _file_extras(n: _Net, cfg: SumoConfig | None) -> tuple[dict[str, tuple[str, str]], list]:
    """What a network's file says beside its lanes: an OpenDRIVE file's road marks (lane id -> styles of its
    right and left borders), an OSM file's buildings and trees (from polyconvert, cached beside the network)."""
    if cfg is not None and cfg.network == "opendrive" and cfg.net_file is not None:
        return networks.opendrive_lane_marks(cfg.net_file, [ln for e in n.road_edges for ln in e.getLanes()]), []
    if cfg is not None and cfg.network == "osm" and n.path is not None:
        polygons = n.path.with_name(n.path.name.removesuffix(".net.xml") + ".poly.xml")
        if polygons.is_file():
            return {}, networks.osm_objects(polygons)
    return {}, []


def road_geometry(n: _Net, cfg: SumoConfig | None) -> RoadGeometry:
    """Road and sidewalk polygons, markings and roadside lines of a SUMO network.

    Lines: solid along a carriageway's edges, dashed between its lanes; a centre line shared by the
    two directions is dashed where each has one lane. On an OpenDRIVE network the file's road marks
    decide instead (solid, broken, none: :func:`sim.networks.opendrive_lane_marks`); an OSM
    network's buildings and trees are fixed objects of the static world (:func:`sim.networks.osm_objects`)."""
    polys, sidewalks, markings, roadside, median = [], [], [], [], []
    marks, fixed = _file_extras(n, cfg)

    def line(points: np.ndarray, lane_id: str, side: int, dashed: bool) -> None:
        """A marking along ``points``, the border on ``side`` (0 right, 1 left) of the lane: as the
        file marks it where it does (``"none"``: no line), else ``dashed``."""
        style = marks[lane_id][side] if lane_id in marks else ("dashed" if dashed else "solid")
        if style != "none":
            markings.append((points, style == "dashed"))

    by_nodes = {(e.getFromNode().getID(), e.getToNode().getID()): e for e in n.road_edges}
    for e in n.road_edges:
        lanes = sorted(e.getLanes(), key=lambda ln: ln.getIndex())
        drive = [ln for ln in lanes if ln.allows("passenger") or ln.allows("bicycle")]
        drive = [ln for ln in drive if not (ln.allows("pedestrian") and not ln.allows("passenger"))]
        if not drive:
            continue
        def bound(ln, side: float) -> np.ndarray:
            return offset_polyline(np.asarray(ln.getShape())[:, :2], side * ln.getWidth() / 2)

        right = bound(drive[0], -1.0)
        left = bound(drive[-1], +1.0)
        polys.append(np.concatenate([right, left[::-1]]))
        line(right, drive[0].getID(), 0, False)
        for a in drive[:-1]:
            line(bound(a, +1.0), a.getID(), 1, True)
        opposite = by_nodes.get((e.getToNode().getID(), e.getFromNode().getID()))
        shared = False  # does the opposite direction's left edge run along ours (a centre line)?
        if opposite is not None:
            o_drive = [ln for ln in opposite.getLanes() if ln.allows("passenger") or ln.allows("bicycle")]
            o_left = bound(max(o_drive, key=lambda ln: ln.getIndex()), +1.0) if o_drive else None
            shared = o_left is not None and float(np.linalg.norm(o_left[-1] - left[0])) < 0.5
        if not shared:
            line(left, drive[-1].getID(), 1, False)
            if opposite is not None and cfg is not None and cfg.network == "highway" \
                    and e.getID() < opposite.getID():
                # one rail per pair, down the median's middle: rails stand 0.8 m + half their
                # 0.3 m width right of their line, so the line runs that far left of the middle
                median.append(offset_polyline(left, +(MEDIAN_WIDTH_M / 2 + 0.95)))
        elif e.getID() < opposite.getID():
            line(left, drive[-1].getID(), 1, len(drive) == 1)
        for ln in lanes:
            if ln.allows("pedestrian") and not ln.allows("passenger"):
                lo, hi = bound(ln, -1.0), bound(ln, +1.0)
                sidewalks.append(np.concatenate([lo, hi[::-1]]))
        roadside.append(bound(lanes[0], -1.0))
    for node in n.net.getNodes():
        shape = np.asarray(node.getShape(), dtype=np.float64)
        if shape.ndim == 2 and len(shape) >= 3:
            polys.append(ccw(shape[:, :2]))
    if cfg is not None and cfg.network == "highway":
        markings = _join_lines(markings)
    return RoadGeometry(road_polygons=polys, markings=markings, roadside=roadside, sidewalk_polygons=sidewalks,
                        guard_rail_lines=roadside + median, fixed_objects=fixed)


def _join_lines(markings: list[tuple[np.ndarray, bool]], gap_m: float = 2 * _HIGHWAY_NODE_GAP_M + 0.1
                ) -> list[tuple[np.ndarray, bool]]:
    """The motorway's lines joined across its nodes (each edge stops short of its nodes), so a
    line runs unbroken, and a dashed one keeps its rhythm, along the whole carriageway."""
    lines = [(np.asarray(pts, dtype=np.float64), dashed) for pts, dashed in markings]
    starts = np.array([pts[0] for pts, _ in lines])
    used = np.zeros(len(lines), dtype=bool)
    nxt = np.full(len(lines), -1)
    has_prev = np.zeros(len(lines), dtype=bool)
    for i, (pts, dashed) in enumerate(lines):
        d = np.linalg.norm(starts - pts[-1], axis=1)
        d[i] = np.inf
        j = int(np.argmin(d))
        if d[j] < gap_m and lines[j][1] == dashed and not has_prev[j]:
            nxt[i], has_prev[j] = j, True
    out = []
    for i in range(len(lines)):
        if has_prev[i] or used[i]:
            continue
        chain, j = [lines[i][0]], i
        used[i] = True
        while nxt[j] >= 0 and not used[nxt[j]]:
            j = int(nxt[j])
            used[j] = True
            chain.append(lines[j][0])
        out.append((np.concatenate(chain), lines[i][1]))
    out += [lines[i] for i in range(len(lines)) if not used[i]]  # closed loops, if any
    return out


# ----------------------------------------------------------------------------- backend

def sumo_command(net: Path, routes: Path, tick_s: float, seed: int, errlog: Path) -> list[str]:
    """SUMO's command line for a run: the sublane model, explicit routes that must all be valid
    (no --ignore-route-errors: SUMO stops on a bad one), warnings only into ``errlog``."""
    return ["sumo", "-n", str(net), "-r", str(routes), "--step-length", f"{tick_s}",
            "--seed", str(seed % 2**31), "--begin", "0", "--no-step-log", "true",
            "--no-warnings", "true", "--error-log", str(errlog), "--time-to-teleport", "300",
            "--lateral-resolution", f"{_LATERAL_RESOLUTION_M}", "--collision.action", "warn",
            "--device.rerouting.probability", "0", "--threads", "1"]


def _one_line(text: str) -> str:
    lines = [ln.strip() for ln in str(text).splitlines() if ln.strip()]
    return lines[0] if lines else ""


#: Lines of SUMO's error log that mean a route it could not use (a teleport for being on the
#: wrong lane is one: the vehicle could not reach the lane its route goes on from).
_ROUTE_PROBLEM = re.compile(r"^Error|route|connection|wrong lane", re.IGNORECASE)


class _Getters:
    """The libsumo getters read per actor and tick. libsumo's Python layer (``libsumo.py``) wraps
    each SWIG function in a Python function of its own, half the cost of a call; where the SWIG
    function is there (``libsumo._libsumo.<domain>_<getter>``), it is called directly: the same
    C++ function, so the same values."""

    def __init__(self, libsumo) -> None:
        raw = getattr(libsumo, "_libsumo", None)

        def pick(domain: str, name: str):
            return getattr(raw, f"{domain}_{name}", None) or getattr(getattr(libsumo, domain), name)

        self.vehicle_ids, self.person_ids = pick("vehicle", "getIDList"), pick("person", "getIDList")
        self.vehicle_position, self.vehicle_angle = pick("vehicle", "getPosition"), pick("vehicle", "getAngle")
        self.vehicle_speed = pick("vehicle", "getSpeed")
        self.person_position, self.person_angle = pick("person", "getPosition"), pick("person", "getAngle")
        self.person_speed = pick("person", "getSpeed")
        self.departed, self.departed_people = pick("simulation", "getDepartedIDList"), \
            pick("simulation", "getDepartedPersonIDList")
        self.teleports_starting, self.teleports_ending = pick("simulation", "getStartingTeleportIDList"), \
            pick("simulation", "getEndingTeleportIDList")


class SumoBackend:
    """A libsumo simulation of the scenario. One per process (libsumo's limit).

    Each tick reads every road user's front-bumper position and angle with libsumo's getters
    (:class:`_Getters`; per-actor subscriptions cost as much again inside ``simulationStep``);
    :meth:`step_many` converts a batch of ticks at once with numpy and keeps, per actor, the
    footprint centre of its latest tick: the velocity is the centre's displacement over the
    tick (SUMO's Euler update moves a vehicle by its new speed, so this is that speed, along
    the actual path, lane-change drift and lane length scaling included); a vehicle on its
    first tick (or just back from a teleport) gets SUMO's speed along its yaw, read on that
    tick, and people always their walking speed along it.

    ``smooth_vehicle_ticks``: SUMO's own motion steps some lateral velocities within one tick (a
    lane change given up, a heading kink at a junction), so the recorder filters the vehicles'
    ticks (:func:`sim.backend.smooth_vehicle_ticks`).
    """

    name = "sumo"
    smooth_vehicle_ticks = True

    def __init__(self, traffic: TrafficConfig, ego: EgoConfig, world: WorldConfig, seed: int,
                 horizon_s: float = 3600.0) -> None:
        try:
            # SUMO's packages load only where SUMO runs (an optional backend).
            import libsumo
        except ImportError:
            raise TrafficError("sumo backend: cannot import libsumo (pip install libsumo)") from None
        self._ls = libsumo
        self._get = _Getters(libsumo)
        cfg = traffic.sumo
        assert cfg is not None
        self.tick_s = float(traffic.tick_s)
        self._cfg = cfg
        self._world = world
        self._seed = int(seed)
        self._tmp = tempfile.TemporaryDirectory(prefix="rvd-sumo-")
        folder = Path(self._tmp.name)
        need_m = ego.start_offset_m + ego.target_speed_mps * horizon_s * 1.2 + 500.0
        net_path = build_network(cfg, folder, need_m)
        self._net = read_net(net_path)
        routes = folder / "demand.rou.xml"
        self._types = write_demand(self._net, traffic, ego, horizon_s, self._seed, routes)
        # [traffic.sumo] openscenario (docs/openscenario.md): its entities join the demand at t = 0, right
        # after the ego, and its storyboard runs at every tick (step_many)
        self._script: SumoScript | None = None
        if cfg.openscenario is not None:
            self._script = SumoScript(cfg.openscenario, dict(cfg.openscenario_parameters), self._net.net,
                                      self.tick_s, horizon_s)
            self._script.write_into(routes)
            self._types.update(self._script.types)
        self._errlog = folder / "sumo.err"
        #: The SUMO command line (the traffic benchmark's bare baseline starts the same one).
        self.command = sumo_command(net_path, routes, self.tick_s, self._seed, self._errlog)
        try:
            libsumo.start(self.command)
        except Exception as exc:
            said = self._errlog.read_text().strip().splitlines() if self._errlog.exists() else []
            said = [ln for ln in said if ln.startswith("Error")] or said or [str(exc)]
            self._tmp.cleanup()
            raise TrafficError(f"sumo: could not start: {_one_line(said[0])}") from None
        self._running = True
        self._failed = False
        self._started = False
        self._tick = -1
        self._tick0 = 0  # the step in which the ego is on the road: t = 0
        self._errlog_size = 0
        # per actor (vehicles, persons and the ego), by row: class, size, is a person, the last
        # tick it was seen and its footprint centre then
        self._row: dict[str, int] = {}
        self._cls = np.zeros(256, dtype=np.int64)
        self._size = np.zeros((256, 3))
        self._prev = np.zeros((256, 2))
        self._seen: set[str] = set()  # the vehicles (the ego too) of the tick before
        self._teleporting: set[str] = set()
        # people only where the demand has them; no person query before the first sets out
        self._may_walk = any(c == CLASS_INDEX["pedestrian"] for c, _ in self._types.values())
        self._walkers = False

    def ego_size_m(self) -> np.ndarray:
        return np.array(EGO_SIZE_M, dtype=np.float64)

    def _add(self, key: str, type_id: str, person: bool) -> None:
        row = len(self._row)
        if row == len(self._cls):
            grow = len(self._cls)
            self._cls = np.concatenate([self._cls, np.zeros(grow, dtype=np.int64)])
            self._size = np.concatenate([self._size, np.zeros((grow, 3))])
            self._prev = np.concatenate([self._prev, np.zeros((grow, 2))])
        self._row[key] = row
        if key == "ego":
            cls, size = CLASS_INDEX["car"], np.asarray(EGO_SIZE_M, dtype=np.float64)
        elif type_id in self._types:
            cls, size = self._types[type_id]
        else:
            raise TrafficError(f"sumo: {'person' if person else 'vehicle'} {key!r} has type {type_id!r}, "
                               "which the demand did not write")
        self._cls[row], self._size[row] = cls, size

    def _advance(self) -> None:
        ls = self._ls
        try:
            ls.simulationStep()
        except Exception as exc:  # libsumo raises on a route it cannot use, with SUMO's message
            raise TrafficError(f"sumo: {_one_line(str(exc)) or type(exc).__name__}") from None
        self._tick += 1
        get = self._get
        for vid in get.departed():
            self._add(vid, ls.vehicle.getTypeID(vid), False)
        if self._may_walk:
            for pid in get.departed_people():
                self._add(pid, ls.person.getTypeID(pid), True)
                self._walkers = True
        started = get.teleports_starting()
        if started:
            if "ego" in started:
                raise TrafficError(f"sumo: the ego was teleported at t = {ls.simulation.getTime():.1f} s "
                                   "(it was stuck)")
            self._teleporting.update(started)
        for vid in get.teleports_ending():
            self._teleporting.discard(vid)
            self._seen.discard(vid)  # back on the road somewhere else: a fresh start
        if self._tick % _LOG_CHECK_TICKS == 0:  # SUMO writes its log buffered; close() reads the rest
            self._check_log()

    def _check_log(self) -> None:
        """Fail on any route problem SUMO's error log reports (the demand is valid by construction)."""
        try:
            size = os.stat(self._errlog).st_size
        except OSError:
            return
        if size == self._errlog_size:
            return
        with self._errlog.open("rb") as f:
            f.seek(self._errlog_size)
            text = f.read(size - self._errlog_size).decode("utf-8", "replace")
        self._errlog_size = size
        for line in text.splitlines():
            if _ROUTE_PROBLEM.search(line):
                raise TrafficError(f"sumo: {_one_line(line)}")

    def step(self) -> Tick:
        return self.step_many(1)[0]

    def step_many(self, n_ticks: int) -> list[Tick]:
        """The next ``n_ticks`` ticks, as that many calls of :meth:`step` would report them.

        Per tick only libsumo is asked (the actors' ids, then position and angle, for people also
        speed, each in one C-level pass over the ids: cheaper than subscriptions, whose upkeep
        inside ``simulationStep`` cost as much again) and the vehicles new this tick are found,
        because their speed must be read now; the conversions (yaw, footprint centre, velocity
        from the displacement) then run once over every actor-tick of the batch."""
        ls, get = self._ls, self._get
        self._failed = True  # until these ticks are done: close() then leaves the error log alone
        keys: list[str] = []          # per actor-tick, tick after tick: the ego, vehicles, people
        xy: list[float] = []          # their front-bumper (people: SUMO's) points, x and y
        angle: list[float] = []       # SUMO's angles
        walking: list[float] = []     # people's walking speeds
        counts, people = [], []
        fresh_at, fresh_speed = [], []  # vehicles on their first tick: actor-tick index, speed
        for _ in range(n_ticks):
            if not self._started:  # first tick: run until the ego is on the road; that is t = 0
                for _ in range(_MAX_INSERT_STEPS):
                    self._advance()
                    if "ego" in self._row:
                        break
                else:
                    raise TrafficError("sumo: the ego could not be inserted at its start position")
                self._started = True
                self._tick0 = self._tick
            else:
                self._advance()
            if self._script is not None:  # the storyboard at this tick, commanding the step to the next
                self._script.tick(ls, self._tick - self._tick0)
            vids = list(get.vehicle_ids())
            if self._teleporting:
                vids = [v for v in vids if v not in self._teleporting]
            try:
                vids.remove("ego")
            except ValueError:
                raise TrafficError(f"sumo: the ego left the simulation at t = {ls.simulation.getTime():.1f} s "
                                   "(its route ended or it was teleported)") from None
            vids.insert(0, "ego")
            pids = get.person_ids() if self._walkers else ()
            start = len(keys)
            keys += vids
            keys += pids
            xy.extend(chain.from_iterable(map(get.vehicle_position, vids)))
            xy.extend(chain.from_iterable(map(get.person_position, pids)))
            angle.extend(map(get.vehicle_angle, vids))
            angle.extend(map(get.person_angle, pids))
            walking.extend(map(get.person_speed, pids))
            # vehicles not on the tick before (new, or back from a teleport): SUMO's speed, read now
            seen = set(vids)
            for vid in sorted(seen.difference(self._seen)):
                fresh_at.append(start + vids.index(vid))
                fresh_speed.append(get.vehicle_speed(vid))
            self._seen = seen
            counts.append(len(keys) - start)
            people.append(len(pids))
        ticks_out = self._convert(keys, xy, angle, walking, counts, people, fresh_at, fresh_speed)
        self._failed = False
        return ticks_out

    def _convert(self, keys: list[str], xy: list[float], angle: list[float], walking: list[float],
                 counts: list[int], people: list[int], fresh_at: list[int], fresh_speed: list[float]) -> list[Tick]:
        """Ticks from what :meth:`step_many` read: every actor-tick converted at once."""
        n = len(keys)
        row = np.fromiter(map(self._row.__getitem__, keys), dtype=np.int64, count=n)
        yaw = yaw_from_sumo_angle(np.array(angle, dtype=np.float64))
        centre = footprint_centre_from_front(np.array(xy, dtype=np.float64).reshape(n, 2), self._size[row, 0], yaw)
        # the velocity is the centre's displacement since the actor's previous tick: in the batch,
        # the actor's previous actor-tick (sorted by actor, then time), else the batch before's
        order = np.argsort(row, kind="stable")
        sorted_row = row[order]
        first = np.ones(n, dtype=bool)
        first[1:] = sorted_row[1:] != sorted_row[:-1]
        before = np.empty((n, 2))
        before[order[first]] = self._prev[sorted_row[first]]
        before[order[~first]] = centre[order[np.flatnonzero(~first) - 1]]
        vel = (centre - before) / self.tick_s
        # a vehicle's first tick (or its first back from a teleport): SUMO's speed along its yaw
        for i, speed in zip(fresh_at, fresh_speed, strict=True):
            vel[i] = speed * np.cos(yaw[i]), speed * np.sin(yaw[i])
        # people: SUMO's walking speed along their yaw. Their reported point jumps where a sidewalk
        # meets a walking area, and a person turns on the spot, which swings a centre half a body
        # behind it around: displacements would read up to 4 m/s.
        ends = np.cumsum(counts)
        walk = np.zeros(n, dtype=bool)
        for end, k in zip(ends.tolist(), people, strict=True):
            walk[end - k:end] = True
        if walking:
            speed = np.array(walking, dtype=np.float64)
            vel[walk] = speed[:, None] * np.stack([np.cos(yaw[walk]), np.sin(yaw[walk])], axis=1)
        last = order[np.append(first[1:], True)]  # each actor's latest actor-tick
        self._prev[row[last]] = centre[last]
        pose = np.zeros((n, 4))
        pose[:, :2] = centre
        pose[:, 3] = yaw
        vel3 = np.zeros((n, 3))
        vel3[:, :2] = vel
        cls, size = self._cls[row], self._size[row]
        out = []
        for end, count in zip(ends.tolist(), counts, strict=True):
            s0 = end - count
            out.append(Tick(keys=keys[s0 + 1:end], classes=cls[s0 + 1:end], size_m=size[s0 + 1:end],
                            pose=pose[s0 + 1:end], velocity_mps=vel3[s0 + 1:end], ego_pose=pose[s0],
                            ego_velocity_mps=vel3[s0]))
        return out

    def road_geometry(self) -> RoadGeometry:
        return road_geometry(self._net, self._cfg)

    def static_world(self, extent_m: tuple[float, float, float, float]) -> StaticWorld:
        rng = stream_rng(self._seed, Stream.STATIC_WORLD)
        return build_static_world(self.road_geometry(), self._world, rng)

    def close(self) -> None:
        """Stop SUMO; then fail (one line) on a route problem its error log reports, unless a
        tick has already failed (SUMO writes its log buffered: closing flushes it)."""
        if self._running:
            self._running = False
            try:
                self._ls.close()
                if not self._failed:
                    self._check_log()
            finally:
                self._tmp.cleanup()
