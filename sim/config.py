"""Typed settings of the traffic: the ``[traffic]``, ``[ego]`` and ``[world]`` tables of a scenario.

Frozen dataclasses; the scenario loader (``harness.scenario``, through ``rvd.typed_config``) reads
TOML into them strictly. Units are in the field names.

A numeric field's range is declared beside it (``_bounded``: field metadata ``{"bounds": {...}}``,
the plain-data form ``rvd.typed_config`` reads, as sim may not import rvd). The loader checks
those bounds, and refuses NaN and infinities, before the class is built, naming the file and the
key; an object built in code checks the same bounds in ``__post_init__`` (:class:`_Bounded`) and
raises :class:`SettingError`, as it does for the checks that cover more than one field.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, fields
from typing import Any, Literal

from sim.state import ACTOR_CLASSES


class SettingError(ValueError):
    """A setting is refused: ``field`` names it, ``reason`` says why; ``str`` is ``"field: reason"``.

    The shape of ``rvd.typed_config.FieldError``, which the scenario loader turns into
    ``FILE: KEY: REASON`` (sim may not import rvd, so it has its own).
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.field, self.reason))


def _bounded(default: Any, **bounds: float) -> Any:
    """A field with its bounds beside it: ``ge``/``gt`` (lower end), ``le``/``lt`` (upper end)."""
    return field(default=default, metadata={"bounds": bounds})


_ENDS = (("ge", ">=", lambda v, e: v < e), ("gt", ">", lambda v, e: v <= e),
         ("le", "<=", lambda v, e: v > e), ("lt", "<", lambda v, e: v >= e))


class _Bounded:
    """Checks the declared bounds of an object built in code (the loader checks the same bounds with
    the file and the key; the wording is ``rvd.typed_config.Bounds``'s)."""

    def __post_init__(self) -> None:
        for spec in fields(self):  # type: ignore[arg-type]
            ends = spec.metadata.get("bounds")
            value = getattr(self, spec.name)
            if ends is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise SettingError(spec.name, f"must be a number, got {value!r}")
            if not math.isfinite(value):
                raise SettingError(spec.name, f"must be a finite number, got {value}")
            for key, word, outside in _ENDS:
                if key in ends and outside(value, ends[key]):
                    raise SettingError(spec.name, f"must be {word} {ends[key]!r}, got {value}")


@dataclass(frozen=True)
class ClassMix(_Bounded):
    """Relative weights of the actor classes in the demand (need not sum to 1)."""

    car: float = _bounded(0.70, ge=0.0)
    van: float = _bounded(0.12, ge=0.0)
    truck: float = _bounded(0.08, ge=0.0)
    bus: float = _bounded(0.03, ge=0.0)
    motorcycle: float = _bounded(0.04, ge=0.0)
    bicycle: float = _bounded(0.03, ge=0.0)
    pedestrian: float = _bounded(0.0, ge=0.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if sum(getattr(self, n) for n in ACTOR_CLASSES) <= 0:
            raise SettingError("car", "at least one class weight must be > 0")

    def weights(self) -> dict[str, float]:
        return {n: getattr(self, n) for n in ACTOR_CLASSES}


#: The networks read from ``net_file``, and the suffixes its file may have (``sim.networks.FILE_SUFFIXES``).
NET_FILE_SUFFIXES: dict[str, tuple[str, ...]] = {"file": (".net.xml",), "opendrive": (".xodr",),
                                                  "osm": (".osm", ".osm.xml")}


@dataclass(frozen=True)
class SumoConfig(_Bounded):
    """SUMO settings. ``network`` is a kind generated at run time with netgenerate, or one read from
    ``net_file`` (a path relative to the scenario file): ``"file"`` a SUMO .net.xml, ``"opendrive"``
    an OpenDRIVE .xodr, ``"osm"`` an OpenStreetMap .osm, both converted with netconvert
    (:mod:`sim.networks`; docs/scenarios.md, "Networks from files")."""

    network: Literal["highway", "suburban", "urban", "file", "opendrive", "osm"] = "highway"
    net_file: str | None = None
    lanes: int = _bounded(3, ge=1, le=8)
    length_m: float = _bounded(3000.0, ge=200.0, le=50_000.0)
    grid_blocks: int = _bounded(4, ge=2, le=20)
    block_length_m: float = _bounded(120.0, ge=30.0, le=1000.0)
    speed_limit_mps: float = _bounded(30.0, ge=1.0, le=70.0)
    traffic_lights: bool = False
    vehicles_per_hour: float = _bounded(2400.0, ge=0.0, le=20_000.0)
    bicycles_per_hour: float = _bounded(0.0, ge=0.0, le=5_000.0)
    pedestrians_per_hour: float = _bounded(0.0, ge=0.0, le=20_000.0)
    #: An OpenSCENARIO 1.x file (.xosc, relative to the scenario file) whose entities and storyboard run
    #: inside the SUMO run beside the demand (docs/openscenario.md), and values for its declared
    #: parameters (``[traffic.sumo.openscenario_parameters]``; a SPEC sweeps them by dotted key).
    openscenario: str | None = None
    openscenario_parameters: dict[str, float | bool | str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.openscenario is None and self.openscenario_parameters:
            raise SettingError("openscenario_parameters", "given without openscenario")
        if self.openscenario is not None and not str(self.openscenario).lower().endswith(".xosc"):
            raise SettingError("openscenario", f"an OpenSCENARIO file ends in .xosc, got {self.openscenario!r}")
        from_file = self.network in NET_FILE_SUFFIXES
        if from_file != (self.net_file is not None):
            raise SettingError("net_file", "give net_file exactly when network is \"file\", \"opendrive\" "
                                           "or \"osm\"")
        if from_file and not str(self.net_file).lower().endswith(NET_FILE_SUFFIXES[self.network]):
            raise SettingError("net_file", f"network = \"{self.network}\" reads a "
                               f"{' or '.join(NET_FILE_SUFFIXES[self.network])} file, got {self.net_file!r}")


@dataclass(frozen=True)
class HighwayEnvConfig(_Bounded):
    """highway-env's highway: lanes, traffic count and density (its own config keys)."""

    lanes_count: int = _bounded(4, ge=1, le=8)
    vehicles_count: int = _bounded(40, ge=0, le=500)
    vehicles_density: float = _bounded(1.0, ge=0.05, le=5.0)
    speed_limit_mps: float = _bounded(30.0, ge=1.0, le=70.0)


@dataclass(frozen=True)
class PlacedConfig(_Bounded):
    """``[traffic.placed]``: a straight road on which vehicles keep controlled distances ahead of the ego.

    The stress-test traffic (docs/stress.md, "The stress scenarios"): at each distance of
    ``distances_m`` (metres ahead of the ego, centre to centre along the road, at t = 0) stand
    ``per_distance`` vehicles, side by side in different lanes, each in the lane where the nearer
    vehicles hide it least as seen from the ego (``sim.placed_backend.choose_lanes``). Each vehicle
    moves at the ego's speed plus a relative speed drawn uniformly from ``relative_speed_mps``
    (lo, hi) m/s, and keeps its lane, offset sideways by up to ``lateral_jitter_m``. Lanes count
    from the right-most, 0; the ego drives in ``[ego] start_lane`` at its target speed.
    """

    lanes_count: int = _bounded(3, ge=1, le=8)
    lane_width_m: float = _bounded(3.5, ge=2.5, le=5.0)
    distances_m: tuple[float, ...] = (25.0, 50.0, 75.0, 100.0, 125.0, 150.0, 175.0, 200.0, 225.0)
    per_distance: int = _bounded(2, ge=1, le=8)
    lateral_jitter_m: float = _bounded(0.3, ge=0.0, le=1.0)
    relative_speed_mps: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        d = self.distances_m
        if not d or any(isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) for v in d):
            raise SettingError("distances_m", f"expected one or more finite numbers, got {d!r}")
        if min(d) < 10.0 or max(d) > 1000.0:
            raise SettingError("distances_m", f"each must be in [10, 1000] m, got {min(d)} .. {max(d)}")
        if any(b <= a for a, b in itertools.pairwise(d)):
            raise SettingError("distances_m", "must increase")
        if self.per_distance > self.lanes_count:
            raise SettingError("per_distance", f"at most one vehicle per lane at a distance: must be <= "
                               f"lanes_count ({self.lanes_count}), got {self.per_distance}")
        lo, hi = self.relative_speed_mps
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi or max(abs(lo), abs(hi)) > 10.0:
            raise SettingError("relative_speed_mps", f"expected [lo, hi] with lo <= hi inside [-10, 10] m/s, "
                               f"got {list(self.relative_speed_mps)}")


@dataclass(frozen=True)
class TrafficConfig(_Bounded):
    """``[traffic]``: which backend, its tick and its parameters, and the class mix."""

    backend: Literal["sumo", "highway-env", "placed"]
    tick_s: float = _bounded(0.1, ge=0.01, le=1.0)
    class_mix: ClassMix = field(default_factory=ClassMix)
    sumo: SumoConfig | None = None
    highway_env: HighwayEnvConfig | None = None
    placed: PlacedConfig | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        tables = {"sumo": ("sumo", SumoConfig), "highway-env": ("highway_env", HighwayEnvConfig),
                  "placed": ("placed", PlacedConfig)}
        for backend, (name, _) in tables.items():
            if backend != self.backend and getattr(self, name) is not None:
                raise SettingError(name, f"given, but backend is \"{self.backend}\"")
        # Fill in the chosen backend's defaults so the scenario as run is explicit.
        name, default = tables[self.backend]
        if getattr(self, name) is None:
            object.__setattr__(self, name, default())


@dataclass(frozen=True)
class EgoConfig(_Bounded):
    """``[ego]``: how the ego drives. ``start_lane`` counts from the right-most lane, 0."""

    target_speed_mps: float = _bounded(25.0, ge=0.0, le=60.0)
    start_lane: int = _bounded(1, ge=0, le=7)
    start_offset_m: float = _bounded(50.0, ge=0.0, le=10_000.0)


@dataclass(frozen=True)
class WorldConfig(_Bounded):
    """``[world]``: roadside objects placed from the network and the seed (per km of road)."""

    guard_rails: bool = True
    poles_per_km: float = _bounded(20.0, ge=0.0, le=1000.0)
    signs_per_km: float = _bounded(6.0, ge=0.0, le=1000.0)
    trees_per_km: float = _bounded(30.0, ge=0.0, le=1000.0)
    buildings_per_km: float = _bounded(0.0, ge=0.0, le=1000.0)
    parked_vehicles_per_km: float = _bounded(0.0, ge=0.0, le=1000.0)
