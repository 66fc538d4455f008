"""Scenarios: TOML files in scenarios/, loaded strictly into typed, frozen objects.

A scenario names the traffic backend and its parameters, the duration, the seed, the
ego's behaviour, the rig and the sensors' settings. Each table maps to a frozen
dataclass defined beside the code it configures (``sim.config`` for traffic, ego and
world; ``sensors.rig`` for the rig; the sensor modules for theirs). Unknown keys, wrong
types, out-of-range values and missing required fields are a
:class:`rvd.errors.ConfigError`: one line ``FILE: KEY: REASON``. The format is in
docs/scenarios.md.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from rvd import typed_config
from rvd.errors import ConfigError, UserError
from rvd.typed_config import FieldError, bounded, check_fields
from sensors.clocks import ClockSettings
from sensors.detector_emulation import DetectorSettings
from sensors.egomotion import EgoMotionSettings
from sensors.radar_config import RadarSettings
from sensors.render.config import CameraSettings
from sensors.render.look import LookSettings, check_lenses, distorts
from sensors.rig import RigConfig, build_rig
from sim.config import EgoConfig, TrafficConfig, WorldConfig
from sim.openscenario import OpenScenario, OpenScenarioError, load_openscenario
from sim.openscenario.xosc import uses_lane_positions


@dataclass(frozen=True)
class RecordingSettings:
    """``[recording]``: what the recorder renders and writes.

    ``render_frames``: ``"all"`` renders every camera frame; ``"selected"`` only those
    :func:`rvd.frame_selection.select_frames` keeps against the radar timestamps with
    ``selection_max_offset_ms`` and ``selection_every`` (the values labelling will use; the paper's
    10 ms and 5). Unrendered frames keep their timestamps; meta records the mode.
    ``frame_compression``: Zstandard level of the frame files (1-22, all lossless; 1 is the fastest,
    :mod:`rvd.frame_codec`).
    """

    render_frames: Literal["all", "selected"] = "all"
    selection_max_offset_ms: float = bounded(10.0, ge=0.0, le=1000.0)
    selection_every: int = bounded(5, ge=1)
    frame_compression: int = bounded(1, ge=1, le=22)

    def __post_init__(self) -> None:
        check_fields(self)


_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]*$")

#: Scenario keys that name a file the world is made from (relative to the scenario file; the loader
#: makes them absolute), and the role each has in a drive's ``meta.sources``.
SOURCE_KEYS: dict[str, str] = {"traffic.sumo.net_file": "network", "traffic.sumo.openscenario": "openscenario"}


@dataclass(frozen=True)
class Scenario:
    """One scenario as loaded. ``source`` is the file it came from (not a TOML key)."""

    name: str
    description: str
    seed: int = bounded(ge=0, lt=2**63)
    duration_s: float = bounded(ge=0.1, le=36_000)
    traffic: TrafficConfig
    #: The world (network, demand, the ego's route, static world) is built for this many seconds;
    #: default: the scenario file's ``duration_s``. ``--seconds`` changes only how much of it is
    #: recorded, so runs no longer than the horizon are prefixes of one another (docs/scenarios.md).
    world_horizon_s: float | None = bounded(None, ge=0.1, le=36_000)
    ego: EgoConfig = field(default_factory=EgoConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    rig: RigConfig = field(default_factory=RigConfig)
    cameras: CameraSettings = field(default_factory=CameraSettings)
    #: ``[look]`` (sensors.render.look): None, the table absent, renders the plain look.
    look: LookSettings | None = None
    radar: RadarSettings = field(default_factory=RadarSettings)
    egomotion: EgoMotionSettings = field(default_factory=EgoMotionSettings)
    clocks: ClockSettings = field(default_factory=ClockSettings)
    detector: DetectorSettings = field(default_factory=DetectorSettings)
    recording: RecordingSettings = field(default_factory=RecordingSettings)
    source: str = field(default="", compare=False, metadata={"toml": False})

    def __post_init__(self) -> None:
        check_fields(self)
        if not _NAME.match(self.name):
            raise FieldError("name", f"must be lower-case letters, digits, '-' or '_', got {self.name!r}")
        if self.world_horizon_s is None:
            object.__setattr__(self, "world_horizon_s", float(self.duration_s))
        if self.look is not None and distorts(self.look):  # a lens must suit the rig's cameras
            check_lenses(build_rig(self.rig), self.look)

    @property
    def horizon_s(self) -> float:
        """Seconds the world is built for: ``world_horizon_s``, or the duration when that is longer."""
        return max(float(self.duration_s), float(self.world_horizon_s or 0.0))

    def with_overrides(self, *, seconds: float | None = None, seed: int | None = None) -> Scenario:
        """The scenario with the command line's ``--seconds`` / ``--seed`` applied (validated)."""
        changes: dict[str, object] = {}
        if seconds is not None:
            changes["duration_s"] = float(seconds)
        if seed is not None:
            changes["seed"] = int(seed)
        try:
            return dataclasses.replace(self, **changes)
        except FieldError as exc:
            flag = {"duration_s": "--seconds", "seed": "--seed"}.get(exc.field, exc.field)
            raise UserError(f"{flag}: {exc.reason}") from None

    def resolve_path(self, relative: str) -> Path:
        """A path written in the scenario, relative to the scenario file's folder."""
        return (Path(self.source).parent / relative).resolve()

    def to_dict(self) -> dict[str, object]:
        """The scenario as run, as plain data (for a drive's meta). The files it names (``net_file``)
        are given relative to the scenario's folder, as written, never as this machine's paths."""
        data = typed_config.to_dict(self)
        data.pop("source", None)
        for key in SOURCE_KEYS:
            parts = key.split(".")
            table: Any = data
            for part in parts[:-1]:
                table = table.get(part) if isinstance(table, dict) else None
            if isinstance(table, dict) and isinstance(table.get(parts[-1]), str):
                table[parts[-1]] = self.relative_path(table[parts[-1]])
        return data

    def relative_path(self, path: str) -> str:
        """A path the loader made absolute, relative to the scenario file's folder again (posix form)."""
        if not self.source or not os.path.isabs(path):
            return Path(path).as_posix()
        return Path(os.path.relpath(path, Path(self.source).resolve().parent)).as_posix()

    def sources(self) -> list[dict[str, str]]:
        """The files the scenario's world is made from, beside the scenario itself: per file its role
        (``"network"``: ``[traffic.sumo] net_file``), its path relative to the scenario's folder and the
        SHA-256 of its bytes (a drive's ``meta.sources``, docs/drive-format.md)."""
        out = []
        for key, role in SOURCE_KEYS.items():
            value: Any = self
            for part in key.split("."):
                value = getattr(value, part, None)
            if isinstance(value, str):
                try:
                    digest = hashlib.sha256(Path(value).read_bytes()).hexdigest()
                except OSError as exc:
                    raise ConfigError(self.source or self.name, key, f"cannot be read: {exc.strerror or exc}") from None
                out.append({"role": role, "file": self.relative_path(value), "sha256": digest})
        osc = self.openscenario()
        if osc is not None:  # the catalogs its entities come from (docs/openscenario.md)
            out += [{"role": src.role, "file": self.relative_path(src.path), "sha256": src.sha256}
                    for src in osc.sources if src.role != "openscenario"]
        return out

    def openscenario(self) -> OpenScenario | None:
        """The ``[traffic.sumo] openscenario`` file as parsed with its parameters (None without one)."""
        sumo = self.traffic.sumo
        if sumo is None or sumo.openscenario is None:
            return None
        return _load_openscenario(self.source or self.name, sumo.openscenario, sumo.openscenario_parameters)

    def openscenario_parameters(self) -> dict[str, object] | None:
        """Every parameter the .xosc declares with the value this scenario runs it with (its
        ``[traffic.sumo.openscenario_parameters]`` applied), or None without an .xosc."""
        osc = self.openscenario()
        return None if osc is None else dict(osc.parameters)


def scenarios_dir() -> Path:
    """The folder of shipped scenarios (``RVD_SCENARIOS_DIR`` overrides it)."""
    override = os.environ.get("RVD_SCENARIOS_DIR")
    return Path(override) if override else Path(__file__).resolve().parents[1] / "scenarios"


def shipped_scenarios() -> list[Path]:
    """Every shipped scenario file, sorted by name."""
    return sorted(scenarios_dir().glob("*.toml"))


def scenario_path(path_or_name: str | Path) -> Path:
    """The file of a scenario given as a path or as the name of a shipped one (``ci-tiny``); a name that is
    also a folder of the working directory is the shipped scenario."""
    path = Path(path_or_name)
    # A name that is also a folder here (``rvd simulate sumo-highway --out sumo-highway``) is the shipped
    # scenario: a folder is never a scenario file.
    if not path.is_file() and path.suffix != ".toml" and _NAME.match(str(path_or_name)):
        candidate = scenarios_dir() / f"{path_or_name}.toml"
        if candidate.exists():
            path = candidate
        else:
            known = ", ".join(p.stem for p in shipped_scenarios())
            raise ConfigError(str(path_or_name), "-",
                              f"no such file, nor a shipped scenario (shipped: {known})")
    return path


def set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    """Set ``data["a"]["b"]["c"] = value`` for ``key = "a.b.c"``, making the tables on the way.

    Raises ``KeyError(part)`` when a part on the way is a value, not a table."""
    parts = key.split(".")
    table = data
    for i, part in enumerate(parts[:-1]):
        nxt = table.setdefault(part, {})
        if not isinstance(nxt, dict):
            raise KeyError(".".join(parts[:i + 1]))
        table = nxt
    table[parts[-1]] = value


def load_scenario(path_or_name: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Load a scenario from a file, or a shipped one by name (``ci-tiny``).

    ``overrides`` maps dotted scenario keys (``"radar.range_rate_noise_std_mps"``, ``"duration_s"``)
    to values put into the file's data before it is validated, so an override is checked exactly
    as the same key written in the file (errors name the scenario file and the key).
    """
    path = scenario_path(path_or_name)
    data = typed_config.load_toml(path)
    if "source" in data:
        raise ConfigError(str(path), "source", "unknown key (it is set by the loader)")
    for key, value in (overrides or {}).items():
        try:
            set_dotted(data, key, copy.deepcopy(value))
        except KeyError as exc:
            raise ConfigError(str(path), key, f"{exc.args[0]} is a value in the scenario, not a table") from None
    scenario = typed_config.from_dict(Scenario, data, file=str(path))
    scenario = dataclasses.replace(scenario, source=str(path))
    if scenario.traffic.sumo is not None and scenario.traffic.sumo.net_file is not None:
        net = scenario.resolve_path(scenario.traffic.sumo.net_file)
        if not net.is_file():
            raise ConfigError(str(path), "traffic.sumo.net_file", f"file not found: {net}")
        # Made absolute here, once: sim cannot know where the scenario file was.
        sumo = dataclasses.replace(scenario.traffic.sumo, net_file=str(net))
        scenario = dataclasses.replace(scenario, traffic=dataclasses.replace(scenario.traffic, sumo=sumo))
    if scenario.traffic.sumo is not None and scenario.traffic.sumo.openscenario is not None:
        scenario = _with_openscenario(scenario, path)
    return scenario


def _load_openscenario(file: str, xosc: str, parameters: Mapping[str, Any], display: str | None = None
                       ) -> OpenScenario:
    """The .xosc parsed with ``parameters``; a refusal is one line: the .xosc's own
    (``FILE.xosc: ELEMENT: REASON``), or, for a parameter the scenario sets, the scenario's key."""
    try:
        return load_openscenario(xosc, parameters, display=display)
    except OpenScenarioError as exc:
        if exc.parameter is not None:
            raise ConfigError(file, f"traffic.sumo.openscenario_parameters.{exc.parameter}",
                              f"{exc.reason} in {Path(xosc).name}") from None
        raise ConfigError(exc.file, exc.element, exc.reason) from None


def _with_openscenario(scenario: Scenario, path: Path) -> Scenario:
    """``[traffic.sumo] openscenario`` made absolute and the file validated with its parameters
    (docs/openscenario.md): errors before any simulator starts, naming the .xosc and its element."""
    sumo = scenario.traffic.sumo
    assert sumo is not None and sumo.openscenario is not None
    xosc = scenario.resolve_path(sumo.openscenario)
    display = str(Path(scenario.source).parent / sumo.openscenario)
    if not xosc.is_file():
        raise ConfigError(str(path), "traffic.sumo.openscenario", f"file not found: {display}")
    osc = _load_openscenario(str(path), str(xosc), sumo.openscenario_parameters, display)
    if osc.road_network is not None and uses_lane_positions(osc):
        same = sumo.network == "opendrive" and sumo.net_file is not None and \
            Path(sumo.net_file).resolve() == Path(osc.road_network).resolve()
        if not same:
            raise ConfigError(str(path), "traffic.sumo.openscenario", f"{Path(xosc).name} places entities on the "
                              f"lanes of {Path(osc.road_network).name} (RoadNetwork/LogicFile): the scenario's network "
                              "must be that file (network = \"opendrive\", net_file)")
    sumo = dataclasses.replace(sumo, openscenario=str(xosc))
    return dataclasses.replace(scenario, traffic=dataclasses.replace(scenario.traffic, sumo=sumo))
