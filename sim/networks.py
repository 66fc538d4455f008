"""Networks from files: an OpenDRIVE road network (.xodr) or an OpenStreetMap extract (.osm) made
into a SUMO network with SUMO's own ``netconvert`` (docs/scenarios.md, "Networks from files").

:func:`convert` runs ``netconvert`` (and, for OSM, ``polyconvert`` for the buildings and trees) on a
copy of the file's bytes in a folder of its own, and keeps the result in the network cache
(:func:`cache_dir`): one file per conversion, named by the SHA-256 of the kind, the input's bytes,
the options (:func:`netconvert_options`) and SUMO's version, written under a temporary name and
renamed into place, so a reader sees a whole network or none and a second conversion of the same
bytes runs no tool. A conversion that fails is one :class:`~sim.errors.TrafficError` line naming the
file and what the tool said.

What the static world takes from the file besides the lanes (``sim.sumo_backend.road_geometry``):

* OpenDRIVE: the road marks of the lanes' borders (:func:`opendrive_lane_marks`): ``solid``,
  ``broken`` or none, per lane section, matched to the SUMO lanes through the ``origId`` each
  lane keeps (``--output.original-names``). netconvert keeps lane types (through its type map:
  ``driving``, ``entry``, ``onRamp``... become lanes that vehicles use, ``sidewalk`` a pedestrian lane,
  ``biking`` a bicycle lane; ``shoulder``, ``border``, ``median`` and ``none`` are dropped), widths,
  speeds and links, but not the road marks, which it does not import.
* OSM: ``building=*`` ways and ``natural=tree`` nodes (:func:`osm_objects`, from ``polyconvert``
  with SUMO's ``osmPolyconvert.typ.xml`` in the network's own projection): each building as the
  smallest rectangle around its footprint, ``height`` or ``building:levels`` x 3 m tall (9 m where
  the file says neither); each tree as a 4 m crown 8 m tall (or its ``height`` /
  ``diameter_crown`` tags).

``sim`` imports nothing of ``rvd`` (docs/architecture.md), so this module does its own atomic
rename (``rvd.atomic``'s rule: a temporary name in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from sim.config import NET_FILE_SUFFIXES
from sim.errors import TrafficError

#: ``[traffic.sumo] network`` kinds read from a file, and the suffixes their ``net_file`` may have.
FILE_SUFFIXES: dict[str, tuple[str, ...]] = NET_FILE_SUFFIXES
#: The kinds this module converts (``"file"`` is a SUMO network already).
CONVERTED = ("opendrive", "osm")
#: Bumped when what a conversion writes changes in a way the options do not say.
_CACHE_VERSION = "rvd-network-1"

#: Options of every conversion: 4 decimals (2 leave 1 cm steps in the shapes, which jolt vehicles),
#: 40 points per junction curve, turn speeds limited to 1.5 m/s^2 sideways (as the generated grids,
#: ``sim.sumo_backend._JUNCTION_OPTIONS``), no U-turn connections (the demand never asks for one;
#: dead ends are where traffic comes and goes), the lanes' original ids kept (``origId``: the
#: OpenDRIVE road marks are matched through them).
_COMMON = ["--precision", "4", "--junctions.internal-link-detail", "40", "--junctions.limit-turn-speed", "1.5",
           "--no-turnarounds", "true", "--output.original-names", "true"]
#: OpenDRIVE: keep the file's own coordinates (an OpenSCENARIO world position means the same point
#: in SUMO), sample curves every metre (as the generated motorway), take sidewalk and biking lanes
#: too (SUMO's pedestrian type map beside its default one). Lanes of other types (shoulder, border,
#: median, none) are dropped: ``--opendrive.import-all-lanes`` would make them lanes no one may use.
_OPENDRIVE = ["--offset.disable-normalization", "true", "--opendrive.curve-resolution", "1"]
_OPENDRIVE_TYPEMAPS = ("opendriveNetconvert.typ.xml", "opendriveNetconvertPedestrians.typ.xml")
#: OSM: SUMO's road type map; nodes that only shape a road removed (fewer, longer edges); ramps
#: guessed (acceleration lanes where a link joins a motorway); clusters of close junctions joined
#: (OSM draws a dual carriageway's crossing as four); traffic signals of the file placed on their
#: junctions (``--tls.guess-signals``), simple ones dropped and neighbours joined; roundabouts
#: guessed; the file's sidewalk tags imported (``--osm.sidewalks``); 10 m kerb radii; isolated
#: pieces removed.
_OSM = ["--geometry.remove", "true", "--ramps.guess", "true", "--junctions.join", "true",
        "--tls.guess-signals", "true", "--tls.discard-simple", "true", "--tls.join", "true",
        "--roundabouts.guess", "true", "--osm.sidewalks", "true", "--default.junctions.radius", "10",
        "--remove-edges.isolated", "true"]
_OSM_TYPEMAP = "osmNetconvert.typ.xml"
_OSM_POLY_TYPEMAP = "osmPolyconvert.typ.xml"
#: Where pedestrians are wanted (``pedestrians_per_hour > 0``): sidewalks guessed on roads up to
#: 70 km/h that have none, and crossings at the junctions.
_SIDEWALKS = ["--sidewalks.guess", "true", "--sidewalks.guess.max-speed", "19.5", "--crossings.guess", "true"]
#: With ``traffic_lights``: junctions signalised by netconvert's own guess, beside the file's signals.
_GUESS_TLS = ["--tls.guess", "true"]

#: Sizes of OSM objects where the file gives none, metres.
BUILDING_LEVEL_M = 3.0
BUILDING_HEIGHT_M = 9.0
TREE_CROWN_M = 4.0
TREE_HEIGHT_M = 8.0


def cache_dir() -> Path:
    """The network cache: ``$RVD_CACHE_DIR/networks``, else ``$XDG_CACHE_HOME/rvd/networks``, else
    ``~/.cache/rvd/networks`` (the drive cache's folder, docs/ci.md, with a folder of its own)."""
    if os.environ.get("RVD_CACHE_DIR"):
        return Path(os.environ["RVD_CACHE_DIR"]) / "networks"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rvd" / "networks"


@dataclass(frozen=True)
class Converted:
    """A converted network: ``net`` the cached .net.xml, ``polygons`` polyconvert's buildings and trees
    (OSM only), ``key`` the cache key, ``hit`` whether it came from the cache (no tool ran)."""

    net: Path
    polygons: Path | None
    key: str
    hit: bool


def _sumo_home() -> Path:
    # imported here: sim.sumo_backend imports this module
    from sim.sumo_backend import sumo_home

    return sumo_home()


@lru_cache(maxsize=4)
def _sumo_version(home: str) -> str:
    """SUMO's version, as ``netconvert --version`` says it (part of the cache key)."""
    tool = Path(home) / "bin" / "netconvert"
    if not tool.exists():
        raise TrafficError(f"sumo backend: netconvert not found in {tool.parent}")
    proc = subprocess.run([str(tool), "--version"], capture_output=True, text=True, check=False,
                          env=_tool_env(Path(home)))
    line = next((ln.strip() for ln in proc.stdout.splitlines() if ln.strip()), "")
    return line or f"unknown (exit status {proc.returncode})"


def _tool_env(home: Path) -> dict[str, str]:
    env = dict(os.environ, SUMO_HOME=str(home))
    proj = home / "data" / "proj"
    if (proj / "proj.db").exists():  # where PROJ finds its database (OSM's UTM projection)
        env["PROJ_DATA"] = env["PROJ_LIB"] = str(proj)
    return env


def netconvert_options(kind: str, *, sidewalks: bool, traffic_lights: bool) -> list[str]:
    """The options of a conversion, beside the input and output files and the type maps (module
    constants: why each is there)."""
    if kind == "opendrive":
        return [*_COMMON, *_OPENDRIVE]
    if kind == "osm":
        return [*_COMMON, *_OSM, *(_SIDEWALKS if sidewalks else []), *(_GUESS_TLS if traffic_lights else [])]
    raise TrafficError(f"traffic.sumo.network: {kind!r} is not converted from a file")


def _typemaps(kind: str) -> tuple[str, ...]:
    return _OPENDRIVE_TYPEMAPS if kind == "opendrive" else (_OSM_TYPEMAP,)


def cache_key(kind: str, data: bytes, options: list[str], version: str) -> str:
    """SHA-256 (hex) of what a conversion's result depends on: the kind, the input's bytes, the options,
    the type maps' names and SUMO's version (whose type maps they are)."""
    h = hashlib.sha256()
    head = {"cache": _CACHE_VERSION, "kind": kind, "options": options, "typemaps": list(_typemaps(kind)),
            "sumo": version}
    h.update(json.dumps(head, sort_keys=True).encode() + b"\0")
    h.update(data)
    return h.hexdigest()


def _tool_message(proc: subprocess.CompletedProcess) -> str:
    """One line of what a failed SUMO tool said: its first error, with the line and column it names."""
    lines = [ln.strip() for ln in (proc.stderr + "\n" + proc.stdout).splitlines()
             if ln.strip() and "SUMO_HOME" not in ln and "proj.db" not in ln]
    if proc.returncode < 0:
        return f"it crashed (signal {-proc.returncode})"
    error = next((ln for ln in lines if ln.startswith("Error")), None)
    if error is None:
        return lines[-1] if lines else f"exit status {proc.returncode} without a message"
    said = error.removeprefix("Error:").strip()
    where = next((ln for ln in lines if ln.startswith("At line/column")), None)
    if where is not None:
        m = re.search(r"(\d+)/(\d+)", where)
        if m:
            said += f" (line {m.group(1)}, column {m.group(2)})"
    return said


def _run(args: list[str], cwd: Path, home: Path, source: Path) -> None:
    proc = subprocess.run(args, cwd=cwd, env=_tool_env(home), capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise TrafficError(f"{source}: {Path(args[0]).name} failed: {_tool_message(proc)}")


def convert(kind: str, source: str | Path, *, sidewalks: bool = False, traffic_lights: bool = False) -> Converted:
    """The SUMO network of the OpenDRIVE (``kind = "opendrive"``) or OSM (``"osm"``) file ``source``:
    from the cache when these bytes were converted with these options by this SUMO before, else
    converted now and put there. Raises :class:`TrafficError` (one line naming ``source``)."""
    source = Path(source)
    try:
        data = source.read_bytes()
    except FileNotFoundError:
        raise TrafficError(f"traffic.sumo.net_file: file not found: {source}") from None
    except OSError as exc:
        raise TrafficError(f"{source}: cannot be read: {exc.strerror or exc}") from None
    home = _sumo_home()
    options = netconvert_options(kind, sidewalks=sidewalks, traffic_lights=traffic_lights)
    key = cache_key(kind, data, options, _sumo_version(str(home)))
    folder = cache_dir()
    net = folder / f"{key}.net.xml"
    polygons = folder / f"{key}.poly.xml" if kind == "osm" else None
    if net.is_file() and (polygons is None or polygons.is_file()):
        return Converted(net, polygons, key, hit=True)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".{key[:16]}-", dir=folder))
    except OSError as exc:
        raise TrafficError(f"{folder}: the network cache cannot be written: {exc.strerror or exc}") from None
    try:
        # convert a copy of exactly the bytes hashed, under a fixed name: the network's header then names
        # no folder of this machine, and a file changed meanwhile cannot slip in under the old key
        suffix = ".xodr" if kind == "opendrive" else ".osm"
        (work / f"input{suffix}").write_bytes(data)
        typemaps = ",".join(str(home / "data" / "typemap" / t) for t in _typemaps(kind))
        flag = "--opendrive-files" if kind == "opendrive" else "--osm-files"
        _run([str(home / "bin" / "netconvert"), flag, f"input{suffix}", "--type-files", typemaps, *options,
              "-o", "net.net.xml"], work, home, source)
        if polygons is not None:
            _run([str(home / "bin" / "polyconvert"), "--osm-files", f"input{suffix}", "--net-file", "net.net.xml",
                  "--type-file", str(home / "data" / "typemap" / _OSM_POLY_TYPEMAP), "--osm.keep-full-type", "true",
                  "--all-attributes", "true", "-o", "poly.xml"], work, home, source)
            _replace(work / "poly.xml", polygons)
        _replace(work / "net.net.xml", net)  # last: the network's presence says the conversion is whole
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return Converted(net, polygons, key, hit=False)


def _replace(tmp: Path, target: Path) -> None:
    """``tmp`` renamed over ``target`` (same folder: atomic)."""
    if not tmp.is_file():
        raise TrafficError(f"{target.name}: the SUMO tool wrote no output")
    try:
        os.replace(tmp, target)
    except OSError as exc:
        raise TrafficError(f"{target}: cannot be written: {exc.strerror or exc}") from None


# ----------------------------------------------------------------------------- OpenDRIVE road marks

#: OpenDRIVE roadMark types as the static world draws them (anything else: no line).
_MARK_STYLE = {"solid": "solid", "solid solid": "solid", "solid broken": "solid", "broken solid": "solid",
               "broken": "dashed", "broken broken": "dashed", "botts dots": "dashed"}


def _opendrive_marks(path: Path) -> dict[tuple[str, int, int], str]:
    """(road id, lane section index, lane id) -> the style of that lane's outer border (the centre
    lane, id 0: the centre line): ``"solid"``, ``"dashed"`` or ``"none"``; the first roadMark of the
    lane in its section."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise TrafficError(f"{path}: cannot be read as OpenDRIVE: {exc}") from None
    marks: dict[tuple[str, int, int], str] = {}
    for road in root.iter("road"):
        rid = road.get("id", "")
        for k, section in enumerate(road.iter("laneSection")):
            for lane in section.iter("lane"):
                try:
                    lid = int(lane.get("id", ""))
                except ValueError:
                    continue
                mark = lane.find("roadMark")
                kind = (mark.get("type", "none") if mark is not None else "none").strip().lower()
                marks[(rid, k, lid)] = _MARK_STYLE.get(kind, "none")
    return marks


def opendrive_lane_marks(path: str | Path, lanes: list) -> dict[str, tuple[str, str]]:
    """SUMO lane id -> (its right border's style, its left border's style) in its direction of travel,
    from the OpenDRIVE file ``path``, for the sumolib ``lanes`` that keep an ``origId`` ("ROAD_LANE").

    A lane's right border is its outer one (OpenDRIVE marks a lane's outer border); its left border
    is the outer border of the lane next to it towards the centre (the centre line for lane +-1).
    The lane section is the SUMO edge's ``#k`` (netconvert splits a road at its sections; where it
    splits further, the last section stands)."""
    marks = _opendrive_marks(Path(path))
    sections: dict[str, int] = {}
    for rid, k, _ in marks:
        sections[rid] = max(sections.get(rid, 0), k)
    out: dict[str, tuple[str, str]] = {}
    for ln in lanes:
        orig = ln.getParam("origId") if hasattr(ln, "getParam") else None
        if not orig or "_" not in orig:
            continue
        rid, _, lid_s = orig.rpartition("_")
        try:
            lid = int(lid_s)
        except ValueError:
            continue
        m = re.search(r"#(\d+)$", ln.getEdge().getID())
        k = min(int(m.group(1)) if m else 0, sections.get(rid, 0))
        inner = lid - 1 if lid > 0 else lid + 1
        right = marks.get((rid, k, lid))
        left = marks.get((rid, k, inner))
        if right is None or left is None:
            continue
        out[ln.getID()] = (right, left)
    return out


# ----------------------------------------------------------------------------- OSM buildings and trees

def _number(text: str | None) -> float | None:
    m = re.match(r"\s*([0-9]+(?:\.[0-9]+)?)", text or "")
    value = float(m.group(1)) if m else None
    return value if value is not None and math.isfinite(value) and value > 0 else None


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _min_area_rectangle(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(centre (2,), (length, width, yaw)) of the smallest rectangle around ``points`` (M, 2)."""
    p = np.unique(np.round(np.asarray(points, dtype=np.float64)[:, :2], 6), axis=0)
    if len(p) < 3:
        return None
    # convex hull (monotone chain)
    p = p[np.lexsort((p[:, 1], p[:, 0]))]

    def half(pts: np.ndarray) -> list:
        h: list = []
        for q in pts:
            while len(h) >= 2 and _cross(h[-1] - h[-2], q - h[-2]) <= 0:
                h.pop()
            h.append(q)
        return h

    hull = np.array(half(p)[:-1] + half(p[::-1])[:-1])
    if len(hull) < 3:
        return None
    best = None
    for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
        d = b - a
        n = float(np.hypot(*d))
        if n < 1e-9:
            continue
        u = d / n
        v = np.array([-u[1], u[0]])
        su, sv = hull @ u, hull @ v
        area = (su.max() - su.min()) * (sv.max() - sv.min())
        if best is None or area < best[0] - 1e-9:
            cu, cv = 0.5 * (su.max() + su.min()), 0.5 * (sv.max() + sv.min())
            best = (area, cu * u + cv * v, su.max() - su.min(), sv.max() - sv.min(), math.atan2(u[1], u[0]))
    if best is None:
        return None
    _, centre, length, width, yaw = best
    if width > length:  # the yaw along the longer side
        length, width, yaw = width, length, yaw + math.pi / 2
    yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
    return np.asarray(centre), np.array([length, width, yaw])


def osm_objects(polygons: str | Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The buildings and trees of polyconvert's output, as (kind, pose (4,) x y z yaw, size (3,)):
    ``building`` for every polygon of a ``building.*`` type, ``tree`` for every ``natural.tree`` point,
    in the file's order (module docstring: their sizes)."""
    try:
        root = ET.parse(polygons).getroot()
    except (ET.ParseError, OSError) as exc:
        raise TrafficError(f"{polygons}: cannot be read: {exc}") from None
    out: list[tuple[str, np.ndarray, np.ndarray]] = []
    for el in root:
        params = {p.get("key", ""): p.get("value", "") for p in el.iter("param")}
        kind = el.get("type", "")
        if el.tag == "poly" and kind.startswith("building"):
            try:
                pts = np.array([[float(v) for v in xy.split(",")[:2]] for xy in el.get("shape", "").split()])
            except ValueError:
                continue
            rect = _min_area_rectangle(pts) if pts.ndim == 2 and len(pts) >= 3 else None
            if rect is None:
                continue
            centre, (length, width, yaw) = rect
            levels = _number(params.get("building:levels"))
            height = _number(params.get("height")) or (levels * BUILDING_LEVEL_M if levels else BUILDING_HEIGHT_M)
            out.append(("building", np.array([centre[0], centre[1], 0.0, yaw]), np.array([length, width, height])))
        elif el.tag == "poi" and kind == "natural.tree":
            try:
                x, y = float(el.get("x", "")), float(el.get("y", ""))
            except ValueError:
                continue
            crown = _number(params.get("diameter_crown")) or TREE_CROWN_M
            height = _number(params.get("height")) or TREE_HEIGHT_M
            out.append(("tree", np.array([x, y, 0.0, 0.0]), np.array([crown, crown, height])))
    return out


def sha256_file(path: str | Path) -> str:
    """The SHA-256 (hex) of a file's bytes (a drive's record of where its network came from)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()

