"""The parsed OpenSCENARIO subset: frozen dataclasses, every value resolved (parameters substituted).

docs/openscenario.md describes each element. Units are those of OpenSCENARIO (metres, seconds,
m/s, radians); ``path`` fields are XPath-like element paths (``Storyboard/Story[cut-in]/...``) that
the parser and the executor put into their one-line errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

Rule = Literal["greaterThan", "lessThan", "equalTo", "greaterOrEqual", "lessOrEqual", "notEqualTo"]
Shape = Literal["step", "linear", "cubic", "sinusoidal"]
Dimension = Literal["time", "rate", "distance"]


@dataclass(frozen=True)
class Entity:
    """A ScenarioObject: ``actor_class`` one of ``sim.state.ACTOR_CLASSES``; ``size_m`` (length, width,
    height) of the BoundingBox; ``centre_m`` (x, y) its Center relative to the entity's reference point."""

    name: str
    actor_class: str
    size_m: tuple[float, float, float]
    centre_m: tuple[float, float]
    is_ego: bool
    path: str


@dataclass(frozen=True)
class LanePosition:
    road_id: str
    lane_id: int
    s: float
    offset: float
    path: str


@dataclass(frozen=True)
class WorldPosition:
    x: float
    y: float
    h: float | None
    path: str


Position = LanePosition | WorldPosition


@dataclass(frozen=True)
class Dynamics:
    """TransitionDynamics: ``shape`` over ``value`` of ``dimension`` (seconds, m/s^2 or metres)."""

    shape: Shape
    dimension: Dimension
    value: float


@dataclass(frozen=True)
class SpeedAction:
    """Absolute (``ref`` None) or relative target speed; ``relative`` "delta" or "factor"."""

    dynamics: Dynamics
    value: float
    ref: str | None
    relative: Literal["delta", "factor"] | None
    continuous: bool
    path: str


@dataclass(frozen=True)
class LaneChangeAction:
    """To the lane ``value`` lanes left of ``ref``'s (RelativeTargetLane) or to OpenDRIVE lane ``value``
    (AbsoluteTargetLane, ``ref`` None), ``target_offset`` metres beside its centre."""

    dynamics: Dynamics
    value: int
    ref: str | None
    target_offset: float
    path: str


@dataclass(frozen=True)
class LaneOffsetAction:
    """To ``value`` metres left of the lane's centre (plus ``ref``'s offset when relative), the
    lateral acceleration peaking at ``max_lateral_acc``."""

    shape: Shape
    max_lateral_acc: float
    value: float
    ref: str | None
    continuous: bool
    path: str


Action = SpeedAction | LaneChangeAction | LaneOffsetAction


@dataclass(frozen=True)
class Init:
    """One entity's Init: where it stands at t = 0 and its speed then (None: not given)."""

    entity: str
    position: Position
    speed_mps: float | None
    path: str


@dataclass(frozen=True)
class SimulationTimeCondition:
    value: float
    rule: Rule


@dataclass(frozen=True)
class _RelativeCondition:
    """A condition between the ``triggering`` entities and ``ref``: the gap measured as ``distance_type``
    (bumper to bumper with ``freespace``) compared with ``value`` by ``rule``."""

    triggering: tuple[str, ...]
    rule_all: bool
    ref: str
    distance_type: Literal["longitudinal", "lateral", "euclidean"]
    freespace: bool
    value: float
    rule: Rule


@dataclass(frozen=True)
class RelativeDistanceCondition(_RelativeCondition):
    """``value`` in metres."""


@dataclass(frozen=True)
class TimeHeadwayCondition(_RelativeCondition):
    """``value`` in seconds: the gap over the triggering entity's speed."""


@dataclass(frozen=True)
class ReachPositionCondition:
    triggering: tuple[str, ...]
    rule_all: bool
    position: Position
    tolerance: float


ConditionKind = SimulationTimeCondition | RelativeDistanceCondition | TimeHeadwayCondition | ReachPositionCondition


@dataclass(frozen=True)
class Condition:
    name: str
    delay_s: float
    edge: Literal["none", "rising", "falling", "risingOrFalling"]
    kind: ConditionKind
    path: str


@dataclass(frozen=True)
class Trigger:
    """ConditionGroups: true when every condition of some group is (an OR of ANDs). ``groups`` empty:
    no trigger given (an element without a StartTrigger starts at once; without a StopTrigger never stops)."""

    groups: tuple[tuple[Condition, ...], ...] = ()


@dataclass(frozen=True)
class Event:
    name: str
    priority: Literal["overwrite", "override", "parallel", "skip"]
    actions: tuple[Action, ...]
    start: Trigger
    path: str


@dataclass(frozen=True)
class Maneuver:
    name: str
    events: tuple[Event, ...]


@dataclass(frozen=True)
class ManeuverGroup:
    name: str
    actors: tuple[str, ...]
    maneuvers: tuple[Maneuver, ...]


@dataclass(frozen=True)
class Act:
    name: str
    groups: tuple[ManeuverGroup, ...]
    start: Trigger
    stop: Trigger
    path: str


@dataclass(frozen=True)
class Story:
    name: str
    acts: tuple[Act, ...]


@dataclass(frozen=True)
class Source:
    """A file the scenario was made from: ``role`` ("openscenario", "openscenario_catalog",
    "opendrive"), its path as the parser opened it and its sha256."""

    role: str
    path: str
    sha256: str


@dataclass(frozen=True)
class OpenScenario:
    """A parsed, validated .xosc. ``parameters``: every declared parameter's value as used (overrides
    applied); ``road_network``: the OpenDRIVE file its RoadNetwork/LogicFile names (absolute), or None."""

    file: str
    parameters: dict[str, float | int | str | bool]
    entities: tuple[Entity, ...]
    init: tuple[Init, ...]
    stories: tuple[Story, ...]
    stop: Trigger
    road_network: str | None
    sources: tuple[Source, ...] = field(default=())

    def entity(self, name: str) -> Entity:
        return next(e for e in self.entities if e.name == name)

    @property
    def ego(self) -> Entity | None:
        return next((e for e in self.entities if e.is_ego), None)
