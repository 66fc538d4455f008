"""An OpenSCENARIO storyboard inside :class:`sim.sumo_backend.SumoBackend`: where its entities start on
the SUMO network, their vehicles in the routes file, and the commands of every tick.

Where a LanePosition lies (docs/openscenario.md): netconvert turns OpenDRIVE road ``R``'s lane
section ``k`` into edge ``-R#k`` (its lanes right of the reference line, negative lane ids, driven
along it) and ``R#k`` (the left lanes, driven against it); each edge's raw shape is the section's
reference line, from its first node to its last, and with ``--output.original-names`` each SUMO
lane carries ``origId`` ``"R_laneId"``. (roadId, laneId, s) is then: the edge of the section
holding ``s`` on the lane's side, the point at ``s`` on that edge's reference line (the fraction of
the section's length, the xodr's laneSection starts), projected onto the SUMO lane with that
``origId`` (without ``origId``: the lanes counted from the reference line, laneId -1 the left-most
SUMO lane of ``-R#k``), and the projection's length along the lane in SUMO's lane metres.
``offset`` is metres to the left of the reference line's direction (OpenDRIVE's t), so to the
right of travel on the left lanes. A WorldPosition is the nearest lane within 3 m, plus SUMO's
``netOffset``.

Every scripted entity is a SUMO vehicle of a type of its own (the entity's box; pedestrians of
vClass ``ignoring``, class pedestrian in the truth), inserted at t = 0 without SUMO's insertion
checks, and driven with speed mode 0 and lane-change mode 0: it does what the script says and
nothing else (no car following, no lane changes of its own), at the speed it was last given.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import sim.openscenario.model as m
from sim.actors import EGO_SIZE_M
from sim.errors import TrafficError
from sim.openscenario.opendrive import OpenDriveError, read_roads
from sim.openscenario.runtime import (
    MAX_ACCEL_LAT_MPS2,
    MAX_SPEED_LAT_MPS,
    MAX_SPEED_MPS,
    EntityState,
    ScriptError,
    StoryRunner,
    boxes_overlap,
)
from sim.openscenario.xosc import OpenScenarioError, load_openscenario
from sim.state import CLASS_INDEX

#: SUMO vehicle class of a scripted entity's actor class.
_VCLASS = {"car": "passenger", "van": "delivery", "truck": "truck", "bus": "bus", "motorcycle": "motorcycle",
           "bicycle": "bicycle", "pedestrian": "ignoring"}
#: A WorldPosition must lie this close to a lane's centre line, metres (beyond half the lane's width).
_WORLD_SNAP_M = 3.0
#: The SUMO id of a scripted entity (the ego is "ego").
PREFIX = "osc."
#: A SUMO edge netconvert made from an OpenDRIVE road: "-R" / "R" (one lane section), "-R#k" / "R#k".
_EDGE = re.compile(r"^(-?)([^#]+)(?:#(\d+))?$")


@dataclass(frozen=True)
class Placement:
    """Where an entity starts: SUMO lane, its reference point's place along it (SUMO's lane metres)
    and sideways (metres left of travel), the world point and heading."""

    lane: Any
    pos: float
    lat: float
    xy: tuple[float, float]
    yaw: float


def _cumulative(shape: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(shape, axis=0), axis=1))])


def _at(shape: np.ndarray, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Point and unit tangent at ``offset`` metres along the polyline ``shape`` (clipped to it)."""
    cum = _cumulative(shape)
    offset = min(max(offset, 0.0), float(cum[-1]))
    i = int(np.clip(np.searchsorted(cum, offset, side="right") - 1, 0, len(shape) - 2))
    seg = shape[i + 1] - shape[i]
    length = float(np.linalg.norm(seg))
    tangent = seg / length if length > 0 else np.array([1.0, 0.0])
    return shape[i] + tangent * (offset - cum[i]), tangent


def _project(shape: np.ndarray, p: np.ndarray) -> tuple[float, float, bool]:
    """(offset along ``shape`` of the point nearest ``p``, signed distance left of it, whether the
    nearest point is a perpendicular foot rather than an end of the polyline)."""
    cum = _cumulative(shape)
    best = (math.inf, 0.0, 0.0, False)
    for i in range(len(shape) - 1):
        a, seg = shape[i], shape[i + 1] - shape[i]
        ll = float(np.dot(seg, seg))
        if ll <= 0:
            continue
        t = float(np.dot(p - a, seg) / ll)
        inside = 0.0 <= t <= 1.0
        t = min(max(t, 0.0), 1.0)
        foot = a + t * seg
        d = float(np.linalg.norm(p - foot))
        if d < best[0] - 1e-12:
            side = float(np.cross(seg, p - a)) / math.sqrt(ll)
            best = (d, float(cum[i] + t * math.sqrt(ll)), side, inside or (0 < i < len(shape) - 2) or d < 1e-6)
    return best[1], best[2], best[3]


def _shape(obj: Any) -> np.ndarray:
    return np.asarray(obj.getShape(), dtype=np.float64)[:, :2]


def _centre(edge: Any, index: int) -> float:
    """Metres from an edge's right-hand side to the centre of its lane ``index``."""
    lanes = sorted(edge.getLanes(), key=lambda ln: ln.getIndex())
    return sum(ln.getWidth() for ln in lanes[:index]) + lanes[index].getWidth() / 2


def _orig_id(lane: Any) -> str | None:
    try:
        return lane.getParam("origId")
    except Exception:  # sumolib versions without lane params
        return None


class SumoScript:
    """The script of one run: built before SUMO starts (placements, vehicle types, routes), then
    :meth:`tick` at every tick from t = 0 (``k`` = 0, 1, ...)."""

    def __init__(self, xosc: str, parameters: dict[str, Any], net: Any, tick_s: float, horizon_s: float) -> None:
        self.file = Path(xosc).name
        try:
            self.sc = load_openscenario(xosc, parameters)
        except OpenScenarioError as exc:
            raise TrafficError(str(exc)) from None
        self.net = net
        self.tick_s = tick_s
        self.horizon_s = horizon_s
        self._sections: dict[str, list[float]] = {}
        self._road_lengths: dict[str, float] = {}
        if self.sc.road_network is not None:
            try:
                roads = read_roads(self.sc.road_network)
            except OpenDriveError as exc:
                raise TrafficError(f"{self.file}: RoadNetwork/LogicFile: {exc}") from None
            self._sections = {rid: [s.s for s in r.sections] for rid, r in roads.items()}
            self._road_lengths = {rid: r.length_m for rid, r in roads.items()}
        self.place = {i.entity: self._place(i.position, self.sc.entity(i.entity)) for i in self.sc.init}
        self._positions: dict[int, tuple[float, float]] = {}
        self.init_speed = {i.entity: (i.speed_mps if i.speed_mps is not None else 0.0) for i in self.sc.init}
        #: vType id -> (class index, (3,) size) of every scripted entity, for the backend's table.
        self.types = {self.sumo_id(e.name): (CLASS_INDEX[e.actor_class], np.asarray(e.size_m, dtype=np.float64))
                      for e in self.sc.entities if not e.is_ego}
        self._ls: Any = None
        self._runner: StoryRunner | None = None
        self._lateral: dict[str, tuple[str, float]] = {}
        self._last_edge: dict[str, str] = {}

    def fail(self, element: str, reason: str) -> TrafficError:
        return TrafficError(f"{self.file}: {element}: {reason}")

    @staticmethod
    def sumo_id(name: str) -> str:
        return PREFIX + name

    def _id(self, name: str) -> str:
        ent = self.sc.entity(name)
        return "ego" if ent.is_ego else self.sumo_id(name)

    # ------------------------------------------------------------------ placement

    def _place(self, pos: m.Position, ent: m.Entity | None) -> Placement:
        if isinstance(pos, m.LanePosition):
            return self._lane_place(pos)
        return self._world_place(pos, ent)

    def _lane_place(self, pos: m.LanePosition) -> Placement:
        forward = pos.lane_id < 0
        prefix = "-" if forward else ""
        edges = {}
        for e in self.net.getEdges():
            hit = _EDGE.match(e.getID())
            if hit and hit.group(2) == pos.road_id and e.getFunction() != "internal":
                edges.setdefault(int(hit.group(3) or 0), {})[hit.group(1)] = e
        if not edges:
            raise self.fail(pos.path, f"the SUMO network has no edge of OpenDRIVE road {pos.road_id!r} "
                            "(is the scenario's network made from the .xosc's RoadNetwork/LogicFile?)")
        starts = self._sections.get(pos.road_id)
        count = max(edges) + 1
        if starts is None or len(starts) != count:  # sections netconvert kept: their reference lines' lengths
            lengths = []
            for k in range(count):
                e = edges.get(k, {}).get("-") or edges.get(k, {}).get("")
                if e is None:
                    raise self.fail(pos.path, f"cannot tell where lane section {k} of road {pos.road_id} starts")
                lengths.append(float(_cumulative(np.asarray(e.getRawShape())[:, :2])[-1]))
            starts = list(np.concatenate([[0.0], np.cumsum(lengths)[:-1]]))
            end = float(sum(lengths))
        else:
            end = self._road_lengths[pos.road_id]
        k = max(i for i, s0 in enumerate(starts) if s0 <= pos.s + 1e-9)
        s0, s1 = starts[k], (starts[k + 1] if k + 1 < len(starts) else end)
        edge = edges.get(k, {}).get(prefix)
        if edge is None:
            raise self.fail(pos.path, f"road {pos.road_id} has no SUMO lanes for lane {pos.lane_id} at s = {pos.s}")
        raw = np.asarray(edge.getRawShape(), dtype=np.float64)[:, :2]
        frac = (pos.s - s0) / (s1 - s0) if s1 > s0 else 0.0
        frac = frac if forward else 1.0 - frac
        p, _ = _at(raw, frac * float(_cumulative(raw)[-1]))
        want = f"{pos.road_id}_{pos.lane_id}"
        lanes = sorted(edge.getLanes(), key=lambda ln: ln.getIndex())
        tagged = [ln for ln in lanes if _orig_id(ln) is not None]
        if tagged:
            match = [ln for ln in lanes if _orig_id(ln) == want]
        else:  # no origId: count from the reference line (laneId -1 / 1 is the left-most SUMO lane)
            i = len(lanes) - abs(pos.lane_id)
            match = [lanes[i]] if 0 <= i < len(lanes) else []
        if not match:
            raise self.fail(pos.path, f"lane {pos.lane_id} of road {pos.road_id} is not a SUMO lane at s = {pos.s} "
                            f"(edge {edge.getID()} has {len(lanes)} lanes)")
        lane = match[0]
        shape = _shape(lane)
        along, _, perpendicular = _project(shape, p)
        geometric = float(_cumulative(shape)[-1])
        if not perpendicular:
            raise self.fail(pos.path, f"s = {pos.s} lies where netconvert joins lane sections or ends the road: "
                            f"no SUMO lane there (lane {lane.getID()} is {geometric:.1f} m long); move it a few metres")
        lane_pos = along * lane.getLength() / geometric if geometric > 0 else 0.0
        lat = pos.offset if forward else -pos.offset
        xy, tangent = _at(shape, along)
        normal = np.array([-tangent[1], tangent[0]])
        xy = xy + lat * normal
        return Placement(lane, lane_pos, lat, (float(xy[0]), float(xy[1])), math.atan2(tangent[1], tangent[0]))

    def _world_place(self, pos: m.WorldPosition, ent: m.Entity | None) -> Placement:
        ox, oy = self.net.getLocationOffset()
        x, y = pos.x + ox, pos.y + oy
        best = None
        for lane, _ in self.net.getNeighboringLanes(x, y, _WORLD_SNAP_M + 4.0, includeJunctions=False):
            shape = _shape(lane)
            along, side, _ = _project(shape, np.array([x, y]))
            if abs(side) > lane.getWidth() / 2 + _WORLD_SNAP_M:
                continue
            _, tangent = _at(shape, along)
            yaw = math.atan2(tangent[1], tangent[0])
            if pos.h is not None and abs((pos.h - yaw + math.pi) % (2 * math.pi) - math.pi) > math.pi / 2:
                continue  # a lane of the other direction
            key = (abs(side), lane.getID())
            if best is None or key < best[0]:
                geometric = float(_cumulative(shape)[-1])
                best = (key, Placement(lane, along * lane.getLength() / geometric, side, (x, y), yaw))
        if best is None:
            raise self.fail(pos.path, f"no SUMO lane within {_WORLD_SNAP_M} m of ({pos.x}, {pos.y})"
                            + (" heading that way" if pos.h is not None else ""))
        return best[1]

    # ------------------------------------------------------------------ the routes file

    def _route(self, lane: Any, vclass: str, need_m: float, follow_lanes: bool) -> list[str]:
        """Edges from ``lane``'s on: the straightest way on (along the lane's own connections when
        ``follow_lanes``: a scripted vehicle changes lanes only when told), at least ``need_m`` long
        or to the network's end."""
        edges = [lane.getEdge()]
        length = lane.getLength()
        seen = {edges[0].getID()}
        while length < need_m and len(edges) < 10_000:
            here = edges[-1]
            if follow_lanes:
                options = [(c.getToLane(), c.getTo()) for c in lane.getOutgoing()]
                options = [(tl, te) for tl, te in options if vclass == "ignoring" or tl.allows(vclass)]
            else:
                options = [(None, e) for e in here.getOutgoing() if vclass == "ignoring" or e.allows(vclass)]
            if not options:
                break
            direction = _at(_shape(here.getLanes()[0]), 1e9)[1]

            def turn(option: tuple[Any, Any], direction: np.ndarray = direction) -> tuple[float, str]:
                t = _at(_shape(option[1].getLanes()[0]), 0.0)[1]
                return (-float(np.dot(direction, t)), option[1].getID())

            lane_next, edge_next = min(options, key=turn)
            if edge_next.getID() in seen:
                break
            seen.add(edge_next.getID())
            edges.append(edge_next)
            length += edge_next.getLength()
            if follow_lanes:
                lane = lane_next
        return [e.getID() for e in edges]

    def write_into(self, routes: Path) -> None:
        """Put the scripted entities' vehicle types and vehicles into the routes file, right after the
        ego's vehicle (so nothing else takes their places at t = 0), and move the ego to its Init
        position when the .xosc has an ego entity."""
        tree = ET.parse(routes)
        root = tree.getroot()
        ego_el = next((el for el in root if el.tag == "vehicle" and el.get("id") == "ego"), None)
        if ego_el is None:
            raise TrafficError("sumo: the demand has no ego vehicle")
        at = list(root).index(ego_el)
        need_m = MAX_SPEED_MPS * self.horizon_s * 1.1 + 300.0
        new: list[ET.Element] = []
        for ent in self.sc.entities:
            place = self.place[ent.name]
            init = next(i for i in self.sc.init if i.entity == ent.name)
            front = place.pos + ent.centre_m[0] + (EGO_SIZE_M[0] if ent.is_ego else ent.size_m[0]) / 2
            length = place.lane.getLength()
            if not 0.0 <= front <= length:
                raise self.fail(f"{init.path}/PrivateAction/TeleportAction", f"{ent.name!r} does not fit on SUMO lane "
                                f"{place.lane.getID()}: its front would be at {front:.1f} m of {length:.1f}")
            lat = place.lat + ent.centre_m[1]
            if ent.is_ego:
                ego_el.set("departLane", str(place.lane.getIndex()))
                ego_el.set("departPos", f"{front:.3f}")
                ego_el.set("departPosLat", f"{lat:.3f}")
                if init.speed_mps is not None:
                    limit = float(place.lane.getSpeed())
                    if init.speed_mps > limit + 1e-6:  # SUMO refuses it (the ego keeps to the limit)
                        raise self.fail(f"{init.path}/PrivateAction/LongitudinalAction", f"the ego's speed at t = 0, "
                                        f"{init.speed_mps} m/s, is above the speed limit of its SUMO lane "
                                        f"{place.lane.getID()} ({limit:.2f} m/s)")
                    ego_el.set("departSpeed", f"{init.speed_mps:.3f}")
                route_el = ego_el.find("route")
                assert route_el is not None
                route_el.set("edges", " ".join(self._route(place.lane, "passenger", need_m, False)))
                continue
            vclass = _VCLASS[ent.actor_class]
            length_m, width_m, height_m = ent.size_m
            new.append(ET.Element("vType", {
                "id": self.sumo_id(ent.name), "vClass": vclass, "length": f"{length_m:.3f}", "width": f"{width_m:.3f}",
                "height": f"{height_m:.3f}", "maxSpeed": f"{MAX_SPEED_MPS}", "accel": "20", "decel": "20",
                "emergencyDecel": "20", "carFollowModel": "Krauss", "sigma": "0", "speedDev": "0", "minGap": "0.5",
                "maxSpeedLat": f"{MAX_SPEED_LAT_MPS}", "lcAccelLat": f"{MAX_ACCEL_LAT_MPS2}",
                "latAlignment": "center"}))
            veh = ET.Element("vehicle", {
                "id": self.sumo_id(ent.name), "type": self.sumo_id(ent.name), "depart": "0.00",
                "departLane": str(place.lane.getIndex()), "departPos": f"{front:.3f}", "departPosLat": f"{lat:.3f}",
                "departSpeed": f"{self.init_speed[ent.name]:.3f}", "insertionChecks": "none"})
            ET.SubElement(veh, "route", edges=" ".join(self._route(place.lane, vclass, need_m, True)))
            new.append(veh)
        types = [el for el in new if el.tag == "vType"]
        vehicles = [el for el in new if el.tag == "vehicle"]
        root.remove(ego_el)  # the types first (SUMO reads a type before a vehicle uses it), then the ego
        for i, el in enumerate([*types, ego_el, *vehicles]):
            root.insert(at + i, el)
        tree.write(routes)

    # ------------------------------------------------------------------ running

    def _state(self, name: str) -> EntityState | None:
        ls = self._ls
        vid = self._id(name)
        ent = self.sc.entity(name)
        try:
            fx, fy = ls.vehicle.getPosition(vid)
        except Exception:  # not (or no longer) in the simulation
            return None
        yaw = math.pi / 2 - math.radians(ls.vehicle.getAngle(vid))
        length, width = (EGO_SIZE_M[0], EGO_SIZE_M[1]) if ent.is_ego else ent.size_m[:2]
        c, s = math.cos(yaw), math.sin(yaw)
        cx, cy = fx - c * length / 2, fy - s * length / 2  # the box's centre
        ox, oy = ent.centre_m
        return EntityState(cx - c * ox + s * oy, cy - s * ox - c * oy, yaw, float(ls.vehicle.getSpeed(vid)),
                           float(length), float(width), (float(ox), float(oy)))

    def tick(self, ls: Any, k: int) -> None:
        """Tick ``k`` of the run: at k = 0 check every entity is in and none overlaps another, then run
        the storyboard for the step to tick k + 1."""
        self._ls = ls
        names = [e.name for e in self.sc.entities]
        if k == 0:
            self._begin(names)
        states = {n: st for n in names if (st := self._state(n)) is not None}
        assert self._runner is not None
        try:
            self._runner.tick(k, states)
        except ScriptError as exc:
            raise TrafficError(str(exc)) from None
        for n in names:
            if not self.sc.entity(n).is_ego and n in states:
                vid = self._id(n)
                self._lateral[n] = (ls.vehicle.getLaneID(vid), self._u(vid))

    def _begin(self, names: list[str]) -> None:
        ls = self._ls
        present = set(ls.vehicle.getIDList())
        for n in names:
            if self._id(n) not in present:
                init = next(i for i in self.sc.init if i.entity == n)
                raise self.fail(f"{init.path}/PrivateAction/TeleportAction", f"SUMO could not put {n!r} on the road "
                                "at t = 0")
        states: dict[str, EntityState | None] = {n: self._state(n) for n in names}
        order = list(names)
        if self.sc.ego is None:  # the rig's ego, placed by [ego], must be clear of them too
            fx, fy = ls.vehicle.getPosition("ego")
            yaw = math.pi / 2 - math.radians(ls.vehicle.getAngle("ego"))
            half = EGO_SIZE_M[0] / 2
            states["the ego"] = EntityState(fx - math.cos(yaw) * half, fy - math.sin(yaw) * half, yaw, 0.0,
                                            EGO_SIZE_M[0], EGO_SIZE_M[1], (0.0, 0.0))
            order.insert(0, "the ego")
        for i, a in enumerate(order):
            for b in order[i + 1:]:
                sa, sb = states[a], states[b]
                assert sa is not None and sb is not None
                if boxes_overlap(sa, sb):
                    init = next(x for x in self.sc.init if x.entity == b)
                    who = a if a == "the ego" else repr(a)
                    raise self.fail(f"{init.path}/PrivateAction/TeleportAction", f"{b!r} starts overlapping {who} "
                                    f"(centres {math.hypot(sa.x - sb.x, sa.y - sb.y):.2f} m apart)")
        for n in names:
            if not self.sc.entity(n).is_ego:
                ls.vehicle.setSpeedMode(self._id(n), 0)
                ls.vehicle.setLaneChangeMode(self._id(n), 0)
        self._runner = StoryRunner(self.sc, self.tick_s, _World(self))
        self._runner.start({n: self.init_speed[n] for n in names if not self.sc.entity(n).is_ego})

    @property
    def log(self) -> list[tuple[float, str, str]]:
        return self._runner.log if self._runner is not None else []

    def _u(self, vid: str) -> float:
        """Metres from the right-hand side of the vehicle's edge to its centre line."""
        ls = self._ls
        lane_id = ls.vehicle.getLaneID(vid)
        if lane_id.startswith(":"):
            return float(ls.vehicle.getLateralLanePosition(vid))
        lane = self.net.getLane(lane_id)
        return _centre(lane.getEdge(), lane.getIndex()) + float(ls.vehicle.getLateralLanePosition(vid))

    def edge_of(self, name: str) -> Any | None:
        """The vehicle's current normal edge (its last one while it crosses a junction)."""
        lane_id = self._ls.vehicle.getLaneID(self._id(name))
        if not lane_id.startswith(":"):
            self._last_edge[name] = lane_id
        last = self._last_edge.get(name)
        return self.net.getLane(last).getEdge() if last else None


class _World:
    """:class:`sim.openscenario.runtime.World` over libsumo."""

    def __init__(self, script: SumoScript) -> None:
        self.s = script

    def set_speed(self, name: str, speed_mps: float) -> None:
        self.s._ls.vehicle.setSpeed(self.s._id(name), float(speed_mps))

    def move_sideways(self, name: str, metres: float) -> None:
        self.s._ls.vehicle.changeSublane(self.s._id(name), float(metres))

    def moved_sideways(self, name: str) -> float | None:
        before = self.s._lateral.get(name)
        vid = self.s._id(name)
        lane_id = self.s._ls.vehicle.getLaneID(vid)
        if before is None:
            return None
        same_edge = lane_id.rsplit("_", 1)[0] == before[0].rsplit("_", 1)[0] and not lane_id.startswith(":")
        return self.s._u(vid) - before[1] if same_edge else None

    def lane_offset(self, name: str) -> float:
        return float(self.s._ls.vehicle.getLateralLanePosition(self.s._id(name)))

    def t_sign(self, name: str) -> float:
        edge = self.s.edge_of(name)
        hit = _EDGE.match(edge.getID()) if edge is not None else None
        return -1.0 if hit and hit.group(1) == "" else 1.0

    def lane_change_distance(self, name: str, action: m.LaneChangeAction, ref: str | None) -> float:
        s, ls = self.s, self.s._ls
        vid = s._id(name)
        lane_id = ls.vehicle.getLaneID(vid)
        if lane_id.startswith(":"):
            raise ScriptError(f"{s.file}: {action.path}: {name!r} is on a junction (SUMO lane {lane_id}); "
                              "start lane changes between junctions")
        lane = s.net.getLane(lane_id)
        edge = lane.getEdge()
        lanes = sorted(edge.getLanes(), key=lambda ln: ln.getIndex())
        if ref is not None:
            ref_lane = ls.vehicle.getLaneID(s._id(ref))
            base = s.net.getLane(ref_lane).getIndex() if not ref_lane.startswith(":") else lane.getIndex()
            target = base + action.value
        else:
            hit = _EDGE.match(edge.getID())
            want = f"{hit.group(2)}_{action.value}" if hit else None
            tagged = [ln for ln in lanes if _orig_id(ln) == want]
            if tagged:
                target = tagged[0].getIndex()
            elif hit and not any(_orig_id(ln) for ln in lanes) and (action.value < 0) == (hit.group(1) == "-"):
                target = len(lanes) - abs(action.value)
            else:
                target = -1
        if not 0 <= target < len(lanes):
            raise ScriptError(f"{s.file}: {action.path}: no such lane beside {name!r} on SUMO edge {edge.getID()} "
                              f"({len(lanes)} lanes)")
        offset = action.target_offset * self.t_sign(name)
        return _centre(edge, target) + offset - (_centre(edge, lane.getIndex()) + self.lane_offset(name))

    def position_xy(self, position: m.Position) -> tuple[float, float]:
        key = id(position)
        if key not in self.s._positions:
            self.s._positions[key] = self.s._place(position, None).xy
        return self.s._positions[key]
