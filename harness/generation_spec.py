"""Generation SPECs: TOML files naming scenarios, seeds and overrides; expanded into drive units.

A SPEC (docs/generation.md) is strict like a scenario: unknown keys, wrong types, bad seed ranges
and overrides that do not validate against their scenario are a :class:`rvd.errors.ConfigError`,
one line ``SPEC: KEY: REASON``::

    seconds = 6.0                  # optional: duration_s of every drive (an entry may set its own)
    retries = 2                    # optional: attempts after a worker process dies (0-10)

    [[drives]]
    scenario = "ci-tiny"           # a shipped scenario's name, or a file relative to the SPEC
    name = "haze"                  # optional (default: the scenario's name)
    seeds = [1, 2, "10-19"]        # integers and inclusive "A-B" ranges
    seconds = 4.0                  # optional
    [drives.overrides]             # optional: dotted scenario keys, one value each
    "recording.render_frames" = "selected"
    [drives.matrix]                # optional: dotted scenario keys, a list of levels each;
    "cameras.haze_visibility_m" = [[300.0, 300.0], [3000.0, 3000.0]]   # every combination is run
    "radar.range_rate_noise_mps" = [0.12, 1.0]

:func:`load_spec` gives a :class:`GenerationPlan`: one :class:`DriveUnit` per (entry, matrix point,
seed), each with its drive's name (``{name}-s{seed}``, or ``{name}-m{k}-s{seed}`` with ``k`` the
matrix point, numbered in the order the keys and levels are written) and its validated scenario.
"""

from __future__ import annotations

import itertools
import re
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.scenario import Scenario, load_scenario, scenario_path
from rvd import typed_config
from rvd.errors import ConfigError

_TOP_KEYS = ("seconds", "retries", "drives")
_ENTRY_KEYS = ("scenario", "name", "seeds", "seconds", "overrides", "matrix")
_RANGE = re.compile(r"^\s*(\d+)\s*-\s*(\d+)\s*$")
_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]*$")
#: Keys an override may not set: the SPEC has its own keys for them.
_RESERVED = {"seed": "seeds", "name": "name", "duration_s": "seconds"}
MAX_SEED = 2**63 - 1
MAX_DRIVES = 1_000_000


@dataclass(frozen=True)
class DriveUnit:
    """One drive to make: its folder name, the scenario as it will run, and where it came from."""

    name: str
    scenario: Scenario
    entry: int
    seed: int
    overrides: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        """The unit as plain data (``plan.json``; the scenario's file by its name only: no absolute path is
        written into an output)."""
        return {"name": self.name, "scenario": self.scenario.name,
                "scenario_file": Path(self.scenario.source).name if self.scenario.source else None,
                "entry": self.entry, "seed": self.seed, "duration_s": self.scenario.duration_s,
                "overrides": self.overrides}


@dataclass(frozen=True)
class GenerationPlan:
    """A SPEC expanded: its file, the retry count and the drives, in SPEC order."""

    source: str
    retries: int
    units: tuple[DriveUnit, ...]


def flatten_keys(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` and ``{"a.b": 1}`` alike become ``{"a.b": 1}``."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        full = f"{prefix}.{key}" if prefix else key
        if isinstance(value, Mapping):
            out.update(flatten_keys(value, full))
        else:
            out[full] = value
    return out


def parse_seeds(value: Any, file: str, key: str) -> list[int]:
    """Seeds as written: an integer, an ``"A-B"`` range, or a list of those; duplicates refused."""
    items = value if isinstance(value, list) else [value]
    if not items:
        raise ConfigError(file, key, "needs at least one seed")
    seeds: list[int] = []
    for i, item in enumerate(items):
        where = f"{key}[{i}]" if isinstance(value, list) else key
        if isinstance(item, bool) or not isinstance(item, int | str):
            raise ConfigError(file, where, f"expected an integer or a range \"A-B\", got {item!r}")
        if isinstance(item, int):
            lo = hi = item
        else:
            m = _RANGE.match(item)
            if not m:
                raise ConfigError(file, where, f"expected an integer or a range \"A-B\", got {item!r}")
            lo, hi = int(m.group(1)), int(m.group(2))
            if hi < lo:
                raise ConfigError(file, where, f"range {item!r} ends before it starts")
        if lo < 0 or hi > MAX_SEED:
            raise ConfigError(file, where, f"seeds must be in [0, 2**63), got {item!r}")
        if hi - lo + 1 + len(seeds) > MAX_DRIVES:
            raise ConfigError(file, where, f"more than {MAX_DRIVES} seeds")
        seeds.extend(range(lo, hi + 1))
    dup = sorted(s for s, n in Counter(seeds).items() if n > 1)
    if dup:
        raise ConfigError(file, key, f"seed {dup[0]} is given more than once")
    return seeds


def matrix_points(matrix: Mapping[str, Any], file: str, where: str) -> list[dict[str, Any]]:
    """Every combination of a matrix's levels, in the order its keys and levels are written."""
    flat = flatten_keys(matrix)
    for key, levels in flat.items():
        if not isinstance(levels, list) or not levels:
            raise ConfigError(file, f"{where}.matrix.{key}", "expected a non-empty list of levels")
    keys = list(flat)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(flat[k] for k in keys))] or [{}]


def _check_override_keys(keys: list[str], file: str, where: str) -> None:
    for key in keys:
        top = key.split(".")[0]
        if key in _RESERVED or top == "source":
            raise ConfigError(file, f"{where}.{key}", f"set by the SPEC's own key {_RESERVED.get(key, '-')!r}"
                              if key in _RESERVED else "set by the loader")


def _scenario_for(entry_scenario: str, spec: Path, overrides: dict[str, Any], file: str, where: str,
                  kinds: dict[str, str]) -> Scenario:
    """The entry's scenario with ``overrides`` applied; an override's error names the SPEC and its key."""
    target = entry_scenario
    relative = spec.parent / entry_scenario
    if relative.suffix == ".toml" and relative.exists():
        target = str(relative)
    try:
        path = scenario_path(target)
    except ConfigError as exc:
        raise ConfigError(file, f"{where}.scenario", exc.reason) from None
    try:
        return load_scenario(path, overrides)
    except ConfigError as exc:
        for key in overrides:
            if exc.key == key or exc.key.startswith(key + ".") or key.startswith(exc.key + "."):
                raise ConfigError(file, f"{where}.{kinds[key]}.{key}", exc.reason) from None
        raise


def entry_units(entry: Any, index: int, spec: Path, file: str, default_seconds: float | None) -> list[DriveUnit]:
    """The drives of one ``[[drives]]`` entry (validated; errors name ``file`` and ``drives[index]``)."""
    where = f"drives[{index}]"
    if not isinstance(entry, Mapping):
        raise ConfigError(file, where, "expected a table ([[drives]])")
    unknown = sorted(set(entry) - set(_ENTRY_KEYS))
    if unknown:
        raise ConfigError(file, f"{where}.{unknown[0]}", f"unknown key (allowed: {', '.join(_ENTRY_KEYS)})")
    for required in ("scenario", "seeds"):
        if required not in entry:
            raise ConfigError(file, f"{where}.{required}", "required key is missing")
    if not isinstance(entry["scenario"], str):
        raise ConfigError(file, f"{where}.scenario", "expected a string (a shipped name or a file)")
    seeds = parse_seeds(entry["seeds"], file, f"{where}.seeds")
    seconds = _seconds(entry.get("seconds", default_seconds), file, f"{where}.seconds")
    for table in ("overrides", "matrix"):
        if table in entry and not isinstance(entry[table], Mapping):
            raise ConfigError(file, f"{where}.{table}", "expected a table of dotted scenario keys")
    fixed = flatten_keys(entry.get("overrides", {}))
    points = matrix_points(entry.get("matrix", {}), file, where)
    _check_override_keys(list(fixed), file, f"{where}.overrides")
    _check_override_keys(list(points[0]), file, f"{where}.matrix")
    clash = sorted(set(fixed) & set(points[0]))
    if clash:
        raise ConfigError(file, f"{where}.matrix.{clash[0]}", "also set in overrides; set it in one of them")
    name = entry.get("name")
    units: list[DriveUnit] = []
    width = len(str(len(points) - 1))
    for k, point in enumerate(points):
        overrides = {**fixed, **point}
        kinds = {**dict.fromkeys(fixed, "overrides"), **dict.fromkeys(point, "matrix")}
        base = _scenario_for(entry["scenario"], spec, overrides, file, where, kinds)
        stem = name if name is not None else base.name
        if not isinstance(stem, str) or not _NAME.match(stem):
            raise ConfigError(file, f"{where}.name", f"must be lower-case letters, digits, '-' or '_', got {stem!r}")
        for seed in seeds:
            label = f"{stem}-m{k:0{width}d}-s{seed}" if len(points) > 1 else f"{stem}-s{seed}"
            # As `rvd simulate --seconds S --seed N`: the world is still built for the file's horizon.
            scenario = base.with_overrides(seconds=seconds, seed=seed)
            units.append(DriveUnit(name=label, scenario=scenario, entry=index, seed=seed, overrides=overrides))
    return units


def _seconds(value: Any, file: str, key: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.1 <= float(value) <= 36_000:
        raise ConfigError(file, key, f"expected a number of seconds in [0.1, 36000], got {value!r}")
    return float(value)


def load_spec_table(spec: Path, allowed: tuple[str, ...]) -> dict[str, Any]:
    """A SPEC file's top-level table, refusing keys not in ``allowed`` (one line naming file and key)."""
    data = typed_config.load_toml(spec)
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise ConfigError(str(spec), unknown[0], f"unknown key (allowed: {', '.join(allowed)})")
    return data


def spec_retries(data: Mapping[str, Any], file: str) -> int:
    """The SPEC's ``retries`` (default 2, 0-10)."""
    retries = data.get("retries", 2)
    if isinstance(retries, bool) or not isinstance(retries, int) or not 0 <= retries <= 10:
        raise ConfigError(file, "retries", f"expected an integer in [0, 10], got {retries!r}")
    return retries


def load_spec(path: str | Path) -> GenerationPlan:
    """Read and validate the SPEC at ``path`` and expand it (module docstring)."""
    spec = Path(path)
    file = str(spec)
    data = load_spec_table(spec, _TOP_KEYS)
    retries = spec_retries(data, file)
    entries = data.get("drives")
    if not isinstance(entries, list) or not entries:
        raise ConfigError(file, "drives", "needs at least one [[drives]] table")
    default_seconds = _seconds(data.get("seconds"), file, "seconds")
    units: list[DriveUnit] = []
    seen: dict[str, int] = {}
    for index, entry in enumerate(entries):
        for unit in entry_units(entry, index, spec, file, default_seconds):
            if unit.name in seen:
                raise ConfigError(file, f"drives[{index}].name", f"drive {unit.name!r} is also made by "
                                  f"drives[{seen[unit.name]}]; give the entries different names")
            seen[unit.name] = index
            units.append(unit)
        if len(units) > MAX_DRIVES:
            raise ConfigError(file, "drives", f"more than {MAX_DRIVES} drives")
    return GenerationPlan(source=file, retries=retries, units=tuple(units))
