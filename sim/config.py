"""Typed settings of the traffic: the ``[traffic]``, ``[ego]`` and ``[world]`` tables of a scenario.

Frozen dataclasses validated in ``__post_init__`` with ``ValueError("field: reason")``;
the scenario loader (``sensors.scenario``) reads TOML into them strictly. Units are
in the field names.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from sim.state import ACTOR_CLASSES


def _check(name: str, value: float, lo: float | None = None, hi: float | None = None,
           *, lo_open: bool = False) -> None:
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ValueError(f"{name}: must be {'>' if lo_open else '>='} {lo}, got {value}")
    if hi is not None and value > hi:
        raise ValueError(f"{name}: must be <= {hi}, got {value}")


@dataclass(frozen=True)
class ClassMix:
    """Relative weights of the actor classes in the demand (need not sum to 1)."""

    car: float = 0.70
    van: float = 0.12
    truck: float = 0.08
    bus: float = 0.03
    motorcycle: float = 0.04
    bicycle: float = 0.03
    pedestrian: float = 0.0

    def __post_init__(self) -> None:
        for name in ACTOR_CLASSES:
            _check(name, getattr(self, name), 0.0)
        if sum(getattr(self, n) for n in ACTOR_CLASSES) <= 0:
            raise ValueError("car: at least one class weight must be > 0")

    def weights(self) -> dict[str, float]:
        return {n: getattr(self, n) for n in ACTOR_CLASSES}


@dataclass(frozen=True)
class SumoConfig:
    """SUMO settings. ``network`` is a kind generated at run time with netgenerate, or
    ``"file"`` with ``net_file`` a .net.xml path relative to the scenario file."""

    network: Literal["highway", "suburban", "urban", "file"] = "highway"
    net_file: str | None = None
    lanes: int = 3
    length_m: float = 3000.0
    grid_blocks: int = 4
    block_length_m: float = 120.0
    speed_limit_mps: float = 30.0
    traffic_lights: bool = False
    vehicles_per_hour: float = 2400.0
    bicycles_per_hour: float = 0.0
    pedestrians_per_hour: float = 0.0

    def __post_init__(self) -> None:
        if (self.network == "file") != (self.net_file is not None):
            raise ValueError("net_file: give net_file exactly when network = \"file\"")
        _check("lanes", self.lanes, 1, 8)
        _check("length_m", self.length_m, 200.0, 50_000.0)
        _check("grid_blocks", self.grid_blocks, 2, 20)
        _check("block_length_m", self.block_length_m, 30.0, 1000.0)
        _check("speed_limit_mps", self.speed_limit_mps, 1.0, 70.0)
        _check("vehicles_per_hour", self.vehicles_per_hour, 0.0, 20_000.0)
        _check("bicycles_per_hour", self.bicycles_per_hour, 0.0, 5_000.0)
        _check("pedestrians_per_hour", self.pedestrians_per_hour, 0.0, 20_000.0)


@dataclass(frozen=True)
class HighwayEnvConfig:
    """highway-env's highway: lanes, traffic count and density (its own config keys)."""

    lanes_count: int = 4
    vehicles_count: int = 40
    vehicles_density: float = 1.0
    speed_limit_mps: float = 30.0

    def __post_init__(self) -> None:
        _check("lanes_count", self.lanes_count, 1, 8)
        _check("vehicles_count", self.vehicles_count, 0, 500)
        _check("vehicles_density", self.vehicles_density, 0.05, 5.0)
        _check("speed_limit_mps", self.speed_limit_mps, 1.0, 70.0)


@dataclass(frozen=True)
class TrafficConfig:
    """``[traffic]``: which backend, its tick and its parameters, and the class mix."""

    backend: Literal["sumo", "highway-env"]
    tick_s: float = 0.1
    class_mix: ClassMix = field(default_factory=ClassMix)
    sumo: SumoConfig | None = None
    highway_env: HighwayEnvConfig | None = None

    def __post_init__(self) -> None:
        _check("tick_s", self.tick_s, 0.01, 1.0)
        if self.backend == "sumo" and self.highway_env is not None:
            raise ValueError("highway_env: given, but backend is \"sumo\"")
        if self.backend == "highway-env" and self.sumo is not None:
            raise ValueError("sumo: given, but backend is \"highway-env\"")
        # Fill in the chosen backend's defaults so the scenario as run is explicit.
        if self.backend == "sumo" and self.sumo is None:
            object.__setattr__(self, "sumo", SumoConfig())
        if self.backend == "highway-env" and self.highway_env is None:
            object.__setattr__(self, "highway_env", HighwayEnvConfig())


@dataclass(frozen=True)
class EgoConfig:
    """``[ego]``: how the ego drives. ``start_lane`` counts from the right-most lane, 0."""

    target_speed_mps: float = 25.0
    start_lane: int = 1
    start_offset_m: float = 50.0

    def __post_init__(self) -> None:
        _check("target_speed_mps", self.target_speed_mps, 0.0, 60.0)
        _check("start_lane", self.start_lane, 0, 7)
        _check("start_offset_m", self.start_offset_m, 0.0, 10_000.0)


@dataclass(frozen=True)
class WorldConfig:
    """``[world]``: roadside objects placed from the network and the seed (per km of road)."""

    guard_rails: bool = True
    poles_per_km: float = 20.0
    signs_per_km: float = 6.0
    trees_per_km: float = 30.0
    buildings_per_km: float = 0.0
    parked_vehicles_per_km: float = 0.0

    def __post_init__(self) -> None:
        for name in ("poles_per_km", "signs_per_km", "trees_per_km", "buildings_per_km",
                     "parked_vehicles_per_km"):
            _check(name, getattr(self, name), 0.0, 1000.0)
