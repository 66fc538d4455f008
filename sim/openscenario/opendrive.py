"""What rvd's OpenSCENARIO subset needs of an OpenDRIVE file: its roads, their lane sections and lanes.

Only enough to check a ``LanePosition`` before any simulator runs (the road exists, ``s`` lies on it,
the lane exists in the lane section at ``s`` and is one vehicles drive on). Where a LanePosition
lies in the world is SUMO's business: ``sim.openscenario.sumo`` maps it onto the network netconvert
made from the same file (docs/openscenario.md, "Where a LanePosition lies").
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

#: OpenDRIVE lane types netconvert imports as lanes vehicles may use (its default type map).
DRIVABLE_LANE_TYPES = frozenset({"driving", "entry", "exit", "onRamp", "offRamp", "connectingRamp", "bidirectional",
                                 "mwyEntry", "mwyExit"})


@dataclass(frozen=True)
class LaneSection:
    """A lane section from ``s`` on: lane id -> lane type (the centre lane 0 left out)."""

    s: float
    lanes: dict[int, str]


@dataclass(frozen=True)
class Road:
    road_id: str
    length_m: float
    sections: tuple[LaneSection, ...]

    def section_at(self, s: float) -> LaneSection:
        """The lane section holding ``s`` (the last one whose start is <= s)."""
        found = self.sections[0]
        for sec in self.sections:
            if sec.s <= s + 1e-9:
                found = sec
        return found


class OpenDriveError(ValueError):
    """The OpenDRIVE file cannot be read; ``str`` is one line."""


def read_roads(path: str | Path) -> dict[str, Road]:
    """Road id -> :class:`Road` of the OpenDRIVE file at ``path``."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise OpenDriveError(f"{path.name}: file not found") from None
    except (ET.ParseError, OSError, UnicodeDecodeError) as exc:
        raise OpenDriveError(f"{path.name}: not a readable XML file: {exc}") from None
    if root.tag != "OpenDRIVE":
        raise OpenDriveError(f"{path.name}: the root element is <{root.tag}>, not <OpenDRIVE>")
    roads: dict[str, Road] = {}
    for road in root.iter("road"):
        rid = road.get("id", "")
        try:
            length = float(road.get("length", "nan"))
            sections = []
            for sec in road.iter("laneSection"):
                lanes = {int(ln.get("id", "")): ln.get("type", "none")
                         for side in ("left", "right") for part in sec.findall(side) for ln in part.findall("lane")}
                sections.append(LaneSection(float(sec.get("s", "0")), lanes))
        except ValueError as exc:
            raise OpenDriveError(f"{path.name}: road {rid!r}: {exc}") from None
        if not sections:
            raise OpenDriveError(f"{path.name}: road {rid!r} has no laneSection")
        roads[rid] = Road(rid, length, tuple(sorted(sections, key=lambda x: x.s)))
    return roads
