"""SUMO through libsumo behind :class:`sim.backend.TrafficBackend`.

Networks are built at run time with SUMO's own tools from the ``[traffic.sumo]``
parameters (or read from a shipped .net.xml):

* ``highway``: a divided motorway, one carriageway each way either side of a 3 m median
  with a guard rail, with long S-curves
  (heading ``0.35 sin(2 pi s / 2000 m)`` rad, radii >= 900 m), split into ~500 m edges;
  plain nodes/edges written here, joined by ``netconvert``. It is made at least as long
  as the ego needs for the run.
* ``suburban`` / ``urban``: ``netgenerate --grid`` (blocks x blocks, ``block_length_m``,
  ``lanes`` per direction, entry/exit streets attached at the border); with
  ``traffic_lights`` every junction is signalised; with ``pedestrians_per_hour > 0``
  ``netconvert`` adds sidewalks and crossings.

Demand is seeded: vehicle types per class (three size variants each, sizes from
:data:`sim.actors.CLASS_SIZE_RANGES_M`), an initial fill at t = 0 spread over the network
(``departPos="random_free"``) so the road is not empty when the recording starts, then
Poisson arrivals at the entries for the run's duration; ``vehicles_per_hour`` is split by the
class mix (pedestrian weight ignored), ``bicycles_per_hour`` adds cyclists and
``pedestrians_per_hour`` adds walkers on the sidewalks. The ego is a SUMO vehicle
(``vType`` "ego", max speed ``[ego] target_speed_mps``) on a route longer than the run needs:
along the motorway, or a seeded random walk over the grid without U-turns.

Conversions (DESIGN.md): SUMO reports the front-bumper centre and an angle in degrees
clockwise from north; the adapter gives the footprint centre ``front - L/2 (cos yaw, sin yaw)``
and ``yaw = pi/2 - radians(angle)``. libsumo allows one simulation per process:
construct :class:`SumoBackend` only in a process of its own (``sim.run_traffic`` does).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.actors import CLASS_SIZE_RANGES_M, EGO_SIZE_M, class_probabilities
from sim.backend import Tick, footprint_centre_from_front, yaw_from_sumo_angle
from sim.config import EgoConfig, SumoConfig, TrafficConfig, WorldConfig
from sim.errors import TrafficError
from sim.state import ACTOR_CLASSES, CLASS_INDEX, StaticWorld
from sim.static_world import RoadGeometry, build_static_world, ccw, offset_polyline

#: SUMO vehicle class, max speed (m/s), min gap (m) per actor class.
_VCLASS = {"car": ("passenger", 50.0, 2.5), "van": ("delivery", 42.0, 2.5), "truck": ("truck", 25.0, 3.0),
           "bus": ("bus", 27.0, 3.0), "motorcycle": ("motorcycle", 45.0, 2.0),
           "bicycle": ("bicycle", 6.5, 0.5)}
_VARIANTS = 3
_HIGHWAY_EDGE_M = 500.0
#: Width of the motorway's central reservation (a guard rail runs down its middle), metres.
MEDIAN_WIDTH_M = 3.0
_HIGHWAY_STEP_M = 25.0
_MAX_INSERT_STEPS = 50

# libsumo variable ids (libsumo.constants): position, angle, speed
_VAR_POSITION, _VAR_ANGLE, _VAR_SPEED = 0x42, 0x43, 0x40


def sumo_home() -> Path:
    """SUMO's install folder: the ``eclipse-sumo`` package's, else ``$SUMO_HOME``."""
    try:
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
    """(M, 2) points every 25 m along the motorway's S-curved centre line, from (0, 0)."""
    n = int(np.ceil(length_m / _HIGHWAY_STEP_M))
    s = np.arange(n + 1) * _HIGHWAY_STEP_M
    heading = 0.35 * np.sin(2.0 * np.pi * s / 2000.0)
    mid = 0.5 * (heading[1:] + heading[:-1])
    steps = _HIGHWAY_STEP_M * np.stack([np.cos(mid), np.sin(mid)], axis=1)
    return np.concatenate([[[0.0, 0.0]], np.cumsum(steps, axis=0)])


def _write_highway(cfg: SumoConfig, length_m: float, folder: Path) -> Path:
    pts = highway_centreline(length_m)
    per_edge = round(_HIGHWAY_EDGE_M / _HIGHWAY_STEP_M)
    cuts = [*range(0, len(pts) - 1, per_edge), len(pts) - 1]
    if cuts[-1] - cuts[-2] < per_edge // 2 and len(cuts) > 2:
        cuts.pop(-2)
    nodes = ET.Element("nodes")
    for i, c in enumerate(cuts):
        ET.SubElement(nodes, "node", id=f"n{i}", x=f"{pts[c, 0]:.3f}", y=f"{pts[c, 1]:.3f}", type="priority")
    edges = ET.Element("edges")
    for i in range(len(cuts) - 1):
        seg = pts[cuts[i]:cuts[i + 1] + 1]
        # each carriageway's lanes lie right of its shape: shift the shapes apart to leave the median
        fwd = offset_polyline(seg, -MEDIAN_WIDTH_M / 2)
        bwd = offset_polyline(seg, +MEDIAN_WIDTH_M / 2)[::-1]
        shape = " ".join(f"{x:.3f},{y:.3f}" for x, y in fwd)
        rshape = " ".join(f"{x:.3f},{y:.3f}" for x, y in bwd)
        common = {"numLanes": str(cfg.lanes), "speed": f"{cfg.speed_limit_mps:.3f}", "priority": "10"}
        ET.SubElement(edges, "edge", id=f"f{i}", attrib={"from": f"n{i}", "to": f"n{i + 1}", "shape": shape,
                                                          **common})
        ET.SubElement(edges, "edge", id=f"b{i}", attrib={"from": f"n{i + 1}", "to": f"n{i}", "shape": rshape,
                                                          **common})
    ET.ElementTree(nodes).write(folder / "hw.nod.xml")
    ET.ElementTree(edges).write(folder / "hw.edg.xml")
    out = folder / "net.net.xml"
    _run_tool([_tool("netconvert"), "--node-files", "hw.nod.xml", "--edge-files", "hw.edg.xml",
               "--no-turnarounds", "true", "--offset.disable-normalization", "true", "-o", out.name], folder)
    return out


def _write_grid(cfg: SumoConfig, folder: Path) -> Path:
    grid = folder / "grid.net.xml"
    junction = "traffic_light" if cfg.traffic_lights else "priority"
    _run_tool([_tool("netgenerate"), "--grid", "--grid.number", str(cfg.grid_blocks + 1),
               "--grid.length", f"{cfg.block_length_m:.3f}", "--grid.attach-length", f"{cfg.block_length_m:.3f}",
               "-L", str(cfg.lanes), "--default.speed", f"{cfg.speed_limit_mps:.3f}", "-j", junction,
               "--no-turnarounds", "true", "--seed", "1", "-o", grid.name], folder)
    if cfg.pedestrians_per_hour <= 0:
        return grid
    out = folder / "net.net.xml"
    _run_tool([_tool("netconvert"), "-s", grid.name, "--sidewalks.guess", "true", "--crossings.guess", "true",
               "--sidewalks.guess.max-speed", f"{cfg.speed_limit_mps + 1.0:.3f}",
               "--no-turnarounds", "true", "-o", out.name], folder)
    return out


def build_network(cfg: SumoConfig, folder: Path, min_length_m: float) -> Path:
    """The .net.xml for ``cfg`` (built in ``folder``, or ``cfg.net_file`` as given)."""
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


def _read_net(path: Path) -> _Net:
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
    return _Net(net, road, entries or road, exits or road, walk)


def _attr(**kw: object) -> dict[str, str]:
    return {k: (f"{v:.3f}" if isinstance(v, float) else str(v)) for k, v in kw.items()}


def _ego_route(n: _Net, cfg: SumoConfig, need_m: float, rng: np.random.Generator) -> list:
    """Edges of the ego's route: the motorway's forward chain, or a seeded random walk over
    the grid's interior (never into a dead end, no U-turns) at least ``need_m`` long."""
    if cfg.network == "highway":
        chain = sorted((e for e in n.road_edges if e.getID().startswith("f")), key=lambda e: int(e.getID()[1:]))
        return chain
    exits = {e.getID() for e in n.exits}
    interior = [e for e in n.road_edges if e.getID() not in exits and e not in n.entries]
    pool = interior or n.road_edges
    edge = pool[int(rng.integers(len(pool)))]
    route, length = [edge], edge.getLength()
    while length < need_m and len(route) < 10_000:
        nxt = [e for e in edge.getOutgoing() if e.allows("passenger") and e.getID() not in exits
               and e.getToNode() != edge.getFromNode()]
        if not nxt:
            nxt = [e for e in edge.getOutgoing() if e.allows("passenger")]
        if not nxt:
            break
        nxt.sort(key=lambda e: e.getID())
        edge = nxt[int(rng.integers(len(nxt)))]
        route.append(edge)
        length += edge.getLength()
    return route


def write_demand(n: _Net, traffic: TrafficConfig, ego: EgoConfig, duration_s: float, rng: np.random.Generator,
                 path: Path) -> dict[str, tuple[int, np.ndarray]]:
    """Write the routes file; return vType id -> (class index, (3,) size) for every type."""
    cfg = traffic.sumo
    assert cfg is not None
    root = ET.Element("routes")
    types: dict[str, tuple[int, np.ndarray]] = {}
    ET.SubElement(root, "vType", _attr(id="ego", vClass="passenger", length=EGO_SIZE_M[0], width=EGO_SIZE_M[1],
                                       height=EGO_SIZE_M[2], maxSpeed=float(max(ego.target_speed_mps, 0.5)),
                                       speedFactor=1.0, speedDev=0.0, minGap=2.5, sigma=0.0))
    # Cyclists have no place on the motorway's carriageway; pedestrians come from pedestrians_per_hour.
    allowed = [c for c in _VCLASS if not (cfg.network == "highway" and c == "bicycle")]
    p = class_probabilities(traffic.class_mix, allowed) \
        if any(traffic.class_mix.weights()[c] > 0 for c in allowed) else None
    for cname, (vclass, vmax, gap) in _VCLASS.items():
        for k in range(_VARIANTS):
            lo, hi = np.array(CLASS_SIZE_RANGES_M[cname]).T
            size = lo + rng.random(3) * (hi - lo)
            tid = f"{cname}_{k}"
            types[tid] = (CLASS_INDEX[cname], size)
            ET.SubElement(root, "vType", _attr(id=tid, vClass=vclass, length=float(size[0]), width=float(size[1]),
                                               height=float(size[2]), maxSpeed=vmax, minGap=gap, speedDev=0.1))
    if cfg.pedestrians_per_hour > 0:
        for k in range(_VARIANTS):
            lo, hi = np.array(CLASS_SIZE_RANGES_M["pedestrian"]).T
            size = lo + rng.random(3) * (hi - lo)
            tid = f"pedestrian_{k}"
            types[tid] = (CLASS_INDEX["pedestrian"], size)
            ET.SubElement(root, "vType", _attr(id=tid, vClass="pedestrian", length=float(size[0]),
                                               width=float(size[1]), height=float(size[2])))

    # The ego first, so nothing takes its place at t = 0.
    need_m = ego.start_offset_m + ego.target_speed_mps * duration_s * 1.3 + 300.0
    route = _ego_route(n, cfg, need_m, rng)
    first = route[0]
    lanes = [ln for ln in first.getLanes() if ln.allows("passenger")]
    lane = lanes[min(ego.start_lane, len(lanes) - 1)]
    pos = min(ego.start_offset_m, max(first.getLength() - 5.0, 0.0)) if cfg.network == "highway" else \
        float(rng.uniform(0.2, 0.6) * first.getLength())
    pos = max(pos, EGO_SIZE_M[0] + 0.5)
    entries: list[tuple[float, str, ET.Element]] = []
    ego_el = ET.Element("vehicle", _attr(id="ego", type="ego", depart=0.0, departLane=lane.getIndex(),
                                         departPos=pos, departSpeed="max"))
    ET.SubElement(ego_el, "route", edges=" ".join(e.getID() for e in route))
    root.append(ego_el)

    def pick_type(cls: str) -> str:
        return f"{cls}_{int(rng.integers(_VARIANTS))}"

    span_m = (cfg.length_m if cfg.network == "highway" else 1.5 * cfg.grid_blocks * cfg.block_length_m)
    travel_s = span_m / (0.8 * cfg.speed_limit_mps)
    count = 0

    def add_trip(t: float, cls: str, src, dst, initial: bool) -> None:
        nonlocal count
        count += 1
        attrs = _attr(id=f"v{count}", type=pick_type(cls), depart=t, departLane="best" if cls != "bicycle" else
                      "first", departSpeed="max", departPos="random_free" if initial else "base")
        attrs["from"], attrs["to"] = src.getID(), dst.getID()
        entries.append((t, f"v{count}", ET.Element("trip", attrs)))

    def od(initial: bool):
        if cfg.network == "highway":
            chain = [e for e in n.road_edges if e.getID()[0] == ("f" if rng.random() < 0.5 else "b")]
            chain.sort(key=lambda e: int(e.getID()[1:]))
            if chain[0].getID()[0] == "b":
                chain = chain[::-1]
            return (chain[int(rng.integers(len(chain)))] if initial else chain[0]), chain[-1]
        src_pool = n.road_edges if initial else n.entries
        src = src_pool[int(rng.integers(len(src_pool)))]
        dst = n.exits[int(rng.integers(len(n.exits)))]
        if dst.getToNode() == src.getFromNode() and len(n.exits) > 1:
            dst = n.exits[(n.exits.index(dst) + 1) % len(n.exits)]
        return src, dst

    classes_all = list(ACTOR_CLASSES)
    for rate_ph, fixed in ((cfg.vehicles_per_hour, None), (cfg.bicycles_per_hour, "bicycle")):
        if rate_ph <= 0 or (fixed is None and p is None):
            continue
        rate = rate_ph / 3600.0
        n0 = int(rng.poisson(rate * travel_s))
        times = [0.0] * n0
        t = float(rng.exponential(1.0 / rate))
        while t < duration_s + 5.0:
            times.append(t)
            t += float(rng.exponential(1.0 / rate))
        for i, t in enumerate(times):
            cls = fixed or classes_all[int(rng.choice(len(classes_all), p=p))]
            src, dst = od(initial=i < n0)
            add_trip(t, cls, src, dst, initial=i < n0)

    if cfg.pedestrians_per_hour > 0 and len(n.walk_edges) >= 2:
        rate = cfg.pedestrians_per_hour / 3600.0
        n0 = int(rng.poisson(rate * 300.0))
        times = [0.0] * n0
        t = float(rng.exponential(1.0 / rate))
        while t < duration_s + 5.0:
            times.append(t)
            t += float(rng.exponential(1.0 / rate))
        for i, t in enumerate(times):
            a, b = rng.choice(len(n.walk_edges), size=2, replace=False)
            count += 1
            person = ET.Element("person", _attr(id=f"p{count}", type=f"pedestrian_{int(rng.integers(_VARIANTS))}",
                                                depart=t, departPos="random" if i < n0 else "0"))
            ET.SubElement(person, "walk", attrib={"from": n.walk_edges[a].getID(), "to": n.walk_edges[b].getID()})
            entries.append((t, f"p{count}", person))

    entries.sort(key=lambda e: e[0])  # stable: ties keep creation order
    for _, _, el in entries:
        root.append(el)
    ET.ElementTree(root).write(path)
    return types


# ----------------------------------------------------------------------------- static world

def road_geometry(n: _Net, cfg: SumoConfig | None) -> RoadGeometry:
    """Road and sidewalk polygons, markings and roadside lines of a SUMO network."""
    polys, sidewalks, markings, roadside, median = [], [], [], [], []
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
        markings.append((right, False))
        for a in drive[:-1]:
            markings.append((bound(a, +1.0), True))
        opposite = by_nodes.get((e.getToNode().getID(), e.getFromNode().getID()))
        shared = False  # does the opposite direction's left edge run along ours (a centre line)?
        if opposite is not None:
            o_drive = [ln for ln in opposite.getLanes() if ln.allows("passenger") or ln.allows("bicycle")]
            o_left = bound(max(o_drive, key=lambda ln: ln.getIndex()), +1.0) if o_drive else None
            shared = o_left is not None and float(np.linalg.norm(o_left[-1] - left[0])) < 0.5
        if not shared:
            markings.append((left, False))
            if opposite is not None and cfg is not None and cfg.network == "highway" \
                    and e.getID() < opposite.getID():
                # one rail per pair, down the median's middle: rails stand 0.8 m + half their
                # 0.3 m width right of their line, so the line runs that far left of the middle
                median.append(offset_polyline(left, +(MEDIAN_WIDTH_M / 2 + 0.95)))
        elif e.getID() < opposite.getID():
            markings.append((left, len(drive) == 1))
        for ln in lanes:
            if ln.allows("pedestrian") and not ln.allows("passenger"):
                lo, hi = bound(ln, -1.0), bound(ln, +1.0)
                sidewalks.append(np.concatenate([lo, hi[::-1]]))
        roadside.append(bound(lanes[0], -1.0))
    for node in n.net.getNodes():
        shape = np.asarray(node.getShape(), dtype=np.float64)
        if shape.ndim == 2 and len(shape) >= 3:
            polys.append(ccw(shape[:, :2]))
    return RoadGeometry(road_polygons=polys, markings=markings, roadside=roadside, sidewalk_polygons=sidewalks,
                        guard_rail_lines=roadside + median)


# ----------------------------------------------------------------------------- backend

class SumoBackend:
    """A libsumo simulation of the scenario. One per process (libsumo's limit)."""

    name = "sumo"

    def __init__(self, traffic: TrafficConfig, ego: EgoConfig, world: WorldConfig, seed: int,
                 horizon_s: float = 3600.0) -> None:
        try:
            import libsumo
        except ImportError:
            raise TrafficError("sumo backend: cannot import libsumo (pip install libsumo)") from None
        self._ls = libsumo
        cfg = traffic.sumo
        assert cfg is not None
        self.tick_s = float(traffic.tick_s)
        self._cfg = cfg
        self._world = world
        self._seed = int(seed)
        self._tmp = tempfile.TemporaryDirectory(prefix="rvd-sumo-")
        folder = Path(self._tmp.name)
        rng = np.random.default_rng([self._seed, 3])
        need_m = ego.start_offset_m + ego.target_speed_mps * horizon_s * 1.2 + 500.0
        net_path = build_network(cfg, folder, need_m)
        self._net = _read_net(net_path)
        routes = folder / "demand.rou.xml"
        self._types = write_demand(self._net, traffic, ego, horizon_s, rng, routes)
        errlog = folder / "sumo.err"
        cmd = ["sumo", "-n", str(net_path), "-r", str(routes), "--step-length", f"{self.tick_s}",
               "--seed", str(self._seed % 2**31), "--begin", "0", "--no-step-log", "true",
               "--no-warnings", "true", "--error-log", str(errlog), "--time-to-teleport", "300",
               "--ignore-route-errors", "true", "--collision.action", "warn", "--device.rerouting.probability",
               "0", "--threads", "1"]
        try:
            libsumo.start(cmd)
        except Exception as exc:
            said = errlog.read_text().strip().splitlines() if errlog.exists() else []
            said = [ln for ln in said if ln.startswith("Error")] or said or [str(exc)]
            self._tmp.cleanup()
            raise TrafficError(f"sumo: could not start: {said[0]}") from None
        self._running = True
        self._subscribed: set[str] = set()
        self._person_type: dict[str, str] = {}
        self._vehicle_type: dict[str, str] = {}

    def ego_size_m(self) -> np.ndarray:
        return np.array(EGO_SIZE_M, dtype=np.float64)

    def _advance(self) -> None:
        ls = self._ls
        ls.simulationStep()
        for vid in ls.simulation.getDepartedIDList():
            ls.vehicle.subscribe(vid, [_VAR_POSITION, _VAR_ANGLE, _VAR_SPEED])
            self._vehicle_type[vid] = ls.vehicle.getTypeID(vid)
        for pid in ls.simulation.getDepartedPersonIDList():
            ls.person.subscribe(pid, [_VAR_POSITION, _VAR_ANGLE, _VAR_SPEED])
            self._person_type[pid] = ls.person.getTypeID(pid)

    def step(self) -> Tick:
        ls = self._ls
        if not self._subscribed:  # first tick: run until the ego is on the road; that is t = 0
            for _ in range(_MAX_INSERT_STEPS):
                self._advance()
                if "ego" in self._vehicle_type:
                    break
            else:
                raise TrafficError("sumo: the ego could not be inserted at its start position")
            self._subscribed.add("ego")
        else:
            self._advance()
        res = dict(ls.vehicle.getAllSubscriptionResults())
        ego = res.pop("ego", None)
        if ego is None:
            raise TrafficError(f"sumo: the ego left the simulation at t = {ls.simulation.getTime():.1f} s "
                               "(its route ended or it was teleported)")
        keys, types, raw = [], [], []
        for vid, r in res.items():
            keys.append(vid)
            types.append(self._vehicle_type[vid])
            raw.append((*r[_VAR_POSITION][:2], r[_VAR_ANGLE], r[_VAR_SPEED]))
        for pid, r in ls.person.getAllSubscriptionResults().items():
            keys.append(pid)
            types.append(self._person_type[pid])
            raw.append((*r[_VAR_POSITION][:2], r[_VAR_ANGLE], r[_VAR_SPEED]))
        arr = np.asarray(raw, dtype=np.float64).reshape(-1, 4)
        classes = np.array([self._types[t][0] for t in types], dtype=np.int64)
        sizes = np.array([self._types[t][1] for t in types], dtype=np.float64).reshape(-1, 3)
        yaw = yaw_from_sumo_angle(arr[:, 2])
        centre = footprint_centre_from_front(arr[:, :2], sizes[:, 0], yaw)
        n = len(keys)
        e_yaw = float(yaw_from_sumo_angle(ego[_VAR_ANGLE]))
        e_c = footprint_centre_from_front(np.array(ego[_VAR_POSITION][:2]), np.array([EGO_SIZE_M[0]]),
                                          np.array([e_yaw]))[0]
        e_v = float(ego[_VAR_SPEED])
        return Tick(
            keys=keys, classes=classes, size_m=sizes,
            pose=np.column_stack([centre, np.zeros(n), yaw]),
            velocity_mps=np.column_stack([arr[:, 3] * np.cos(yaw), arr[:, 3] * np.sin(yaw), np.zeros(n)]),
            ego_pose=np.array([e_c[0], e_c[1], 0.0, e_yaw]),
            ego_velocity_mps=np.array([e_v * np.cos(e_yaw), e_v * np.sin(e_yaw), 0.0]),
        )

    def road_geometry(self) -> RoadGeometry:
        return road_geometry(self._net, self._cfg)

    def static_world(self, extent_m: tuple[float, float, float, float]) -> StaticWorld:
        rng = np.random.default_rng([self._seed, 2])
        return build_static_world(self.road_geometry(), self._world, rng)

    def close(self) -> None:
        if self._running:
            self._running = False
            try:
                self._ls.close()
            finally:
                self._tmp.cleanup()
