"""A check SUITE (TOML): the cases, the systems scored on them and the metrics gated (docs/ci.md).

::

    name = "smoke"                     # optional: the file's stem
    description = "..."                # optional
    [check]                            # optional
    false_alarm_rate = 0.05            # family-wise, over the gated metrics (Bonferroni)
    resamples = 4000                   # bootstrap resamples over images (and radar scans)
    seed = 0                           # the bootstrap's seed
    precision = 0.5                    # recall is read at this precision
    world = "unpaired"                 # drives differ from the baseline's: compare unpaired, or "strict": refuse
    [cases.tiny]                       # a scenario x seeds x seconds (+ overrides), or a generation SPEC
    scenario = "ci-tiny"               #   spec = "specs/x.toml" instead of scenario/seeds/seconds/overrides
    seeds = [8]
    seconds = 20.0
    overrides = {"radar.dropout" = 0.1}
    score = true                       # false: a case only systems train on
    [systems.labels]                   # exactly one route each:
    builtin = "labels"                 #   builtin = detector | combined | labels
                                       #   model = "RUN"  (a trained run's folder)
                                       #   train = {fusion, config, iterations}, train_case = "CASE"
                                       #   factory = "module:function", args = {...}
                                       #   command = "CMD {images} {out}", input = "crop"
    [metrics]                          # "FAMILY/..." = {tolerance = T, gate = true, cases = [...]}
    "ap/labels/vehicle/all" = {tolerance = 0.03}

Every key is checked; an error is one line naming the file and the key (:class:`rvd.errors.ConfigError`).
The metric keys are :mod:`harness.check.metrics`'.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.generation_spec import DriveUnit, entry_units, load_spec, load_spec_table
from rvd.detectors.interface import INPUTS
from rvd.detectors.systems import BUILTIN
from rvd.errors import ConfigError, UserError

_TOP = ("name", "description", "check", "cases", "systems", "metrics")
_CHECK = ("false_alarm_rate", "resamples", "seed", "precision", "world")
_CASE = ("scenario", "seeds", "seconds", "overrides", "spec", "score")
_SYSTEM = ("builtin", "model", "train", "train_case", "factory", "args", "command", "input")
_ROUTES = ("builtin", "model", "train", "factory", "command")
_TRAIN = ("fusion", "config", "iterations")
_METRIC = ("tolerance", "gate", "cases")
WORLD_RULES = ("unpaired", "strict")


@dataclass(frozen=True)
class CheckSettings:
    """``[check]``: the statistics of the gate (module docstring)."""

    false_alarm_rate: float = 0.05
    resamples: int = 4000
    seed: int = 0
    precision: float = 0.5
    world: str = "unpaired"


@dataclass(frozen=True)
class Case:
    """One case: its drives (scenario as run, one per seed or SPEC drive) and whether it is scored."""

    name: str
    units: tuple[DriveUnit, ...]
    score: bool = True
    source: dict[str, Any] = field(default_factory=dict)

    def traffic(self) -> set[tuple[str, int]]:
        return {(u.scenario.name, u.seed) for u in self.units}


@dataclass(frozen=True)
class SuiteSystem:
    """One system: ``route`` (builtin, model, train, factory, command) and its settings."""

    name: str
    route: str
    value: Any
    args: dict[str, Any] = field(default_factory=dict)
    train_case: str | None = None
    input: str = "crop"

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "route": self.route, "value": self.value, "args": self.args,
                "train_case": self.train_case, "input": self.input}


@dataclass(frozen=True)
class MetricRule:
    """A ``[metrics]`` entry: the key, its tolerance (the metric's units), whether it gates, its cases."""

    key: str
    tolerance: float
    gate: bool = True
    cases: tuple[str, ...] = ()


@dataclass(frozen=True)
class Suite:
    source: str
    name: str
    description: str
    settings: CheckSettings
    cases: tuple[Case, ...]
    systems: tuple[SuiteSystem, ...]
    metrics: tuple[MetricRule, ...]

    def case(self, name: str) -> Case:
        return next(c for c in self.cases if c.name == name)

    @property
    def scored_cases(self) -> tuple[Case, ...]:
        return tuple(c for c in self.cases if c.score)

    def identity(self) -> str:
        """sha256 of what the suite asks for: its cases as written (scenario or SPEC names, seeds, seconds,
        overrides) and its systems. Not the scenarios' contents (a changed scenario file is the world changing,
        which the drives' hashes show), nor the metrics or tolerances (those may change against one baseline)."""
        cases = [{"name": c.name, "score": c.score, "source": c.source, "drives": [u.name for u in c.units]}
                 for c in self.cases]
        text = json.dumps({"cases": cases, "systems": [s.to_json() for s in self.systems]}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()


def _number(data: Mapping[str, Any], key: str, default: float, lo: float, hi: float, file: str, where: str) -> float:
    v = data.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= float(v) <= hi:
        raise ConfigError(file, f"{where}.{key}", f"expected a number in [{lo:g}, {hi:g}], got {v!r}")
    return float(v)


def _check_keys(data: Any, allowed: tuple[str, ...], file: str, where: str) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise ConfigError(file, where, "expected a table")
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise ConfigError(file, f"{where}.{unknown[0]}", f"unknown key (allowed: {', '.join(allowed)})")
    return data


def _settings(data: Any, file: str) -> CheckSettings:
    data = _check_keys(data, _CHECK, file, "check")
    d = CheckSettings()
    rate = _number(data, "false_alarm_rate", d.false_alarm_rate, 1e-6, 0.5, file, "check")
    resamples = data.get("resamples", d.resamples)
    if isinstance(resamples, bool) or not isinstance(resamples, int) or not 100 <= resamples <= 100_000:
        raise ConfigError(file, "check.resamples", f"expected an integer in [100, 100000], got {resamples!r}")
    seed = data.get("seed", d.seed)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(file, "check.seed", f"expected a non-negative integer, got {seed!r}")
    precision = _number(data, "precision", d.precision, 0.01, 1.0, file, "check")
    world = data.get("world", d.world)
    if world not in WORLD_RULES:
        raise ConfigError(file, "check.world", f"expected one of {', '.join(WORLD_RULES)}, got {world!r}")
    return CheckSettings(rate, resamples, seed, precision, world)


def _case(name: str, data: Any, path: Path, file: str) -> Case:
    where = f"cases.{name}"
    data = _check_keys(data, _CASE, file, where)
    score = data.get("score", True)
    if not isinstance(score, bool):
        raise ConfigError(file, f"{where}.score", f"expected true or false, got {score!r}")
    if "spec" in data:
        extra = sorted(set(data) & {"scenario", "seeds", "seconds", "overrides"})
        if extra:
            raise ConfigError(file, f"{where}.{extra[0]}", "a case is a scenario or a generation SPEC, not both")
        spec = path.parent / str(data["spec"])
        if not isinstance(data["spec"], str) or not spec.is_file():
            raise ConfigError(file, f"{where}.spec", f"no generation SPEC at {data['spec']!r} (relative to the suite)")
        units = load_spec(spec).units
        return Case(name, tuple(units), score, {"spec": str(data["spec"])})
    if "scenario" not in data or "seeds" not in data:
        raise ConfigError(file, where, "needs scenario and seeds (or spec)")
    entry = {k: data[k] for k in ("scenario", "seeds", "seconds", "overrides") if k in data}
    entry["name"] = name
    try:
        units = entry_units(entry, 0, path, file, None)
    except ConfigError as exc:  # the entry's keys are the case's
        raise ConfigError(file, exc.key.replace("drives[0]", where), exc.reason) from None
    return Case(name, tuple(units), score, {k: v for k, v in entry.items() if k != "name"})


def _system(name: str, data: Any, cases: Mapping[str, Case], file: str) -> SuiteSystem:
    where = f"systems.{name}"
    data = _check_keys(data, _SYSTEM, file, where)
    routes = [r for r in _ROUTES if r in data]
    if len(routes) != 1:
        raise ConfigError(file, where, f"give exactly one of {', '.join(_ROUTES)}")
    route = routes[0]
    value = data[route]
    if route == "builtin" and value not in BUILTIN:
        raise ConfigError(file, f"{where}.builtin", f"unknown system {value!r} (built in: {', '.join(BUILTIN)})")
    if route in ("model", "factory", "command") and (not isinstance(value, str) or not value):
        raise ConfigError(file, f"{where}.{route}", "expected a non-empty string")
    if "args" in data and (route != "factory" or not isinstance(data["args"], Mapping)):
        raise ConfigError(file, f"{where}.args", "expected a table of keyword arguments (with factory only)")
    kind = data.get("input", "crop")
    if kind not in INPUTS or ("input" in data and route != "command"):
        raise ConfigError(file, f"{where}.input", f"expected one of {', '.join(INPUTS)} (with command only)")
    train_case = None
    if route == "train":
        value = dict(_check_keys(value, _TRAIN, file, f"{where}.train"))
        from rvd.training.config import load_train_config  # the recipe is validated as `rvd train` does
        config = value.get("config", "cpu")
        try:
            load_train_config(config)
        except UserError as exc:
            raise ConfigError(file, f"{where}.train.config", str(exc)) from None
        if value.get("fusion", "concat") not in ("none", "concat", "add"):
            raise ConfigError(file, f"{where}.train.fusion", f"expected none, concat or add, got {value['fusion']!r}")
        it = value.get("iterations")
        if it is not None and (isinstance(it, bool) or not isinstance(it, int) or it < 1):
            raise ConfigError(file, f"{where}.train.iterations", f"expected a positive integer, got {it!r}")
        value = {"fusion": value.get("fusion", "concat"), "config": config, "iterations": it}
        train_case = data.get("train_case")
        if train_case not in cases:
            raise ConfigError(file, f"{where}.train_case", f"expected one of the cases ({', '.join(cases)}), "
                              f"got {train_case!r}")
    elif "train_case" in data:
        raise ConfigError(file, f"{where}.train_case", "only with train")
    return SuiteSystem(name, route, value, dict(data.get("args", {})), train_case, kind)


def _metric(key: str, data: Any, cases: Mapping[str, Case], systems: Mapping[str, SuiteSystem], file: str
            ) -> MetricRule:
    from harness.check.metrics import parse_metric_key

    where = f"metrics.{key}"
    data = _check_keys(data, _METRIC, file, f'metrics."{key}"')
    try:
        parse_metric_key(key, systems)
    except ValueError as exc:
        raise ConfigError(file, where, str(exc)) from None
    if "tolerance" not in data:
        raise ConfigError(file, f"{where}.tolerance", "required key is missing")
    tol = _number(data, "tolerance", 0.0, 0.0, 1e9, file, where)
    gate = data.get("gate", True)
    if not isinstance(gate, bool):
        raise ConfigError(file, f"{where}.gate", f"expected true or false, got {gate!r}")
    names = data.get("cases", [c.name for c in cases.values() if c.score])
    if not isinstance(names, list) or any(n not in cases or not cases[n].score for n in names):
        raise ConfigError(file, f"{where}.cases", f"expected a list of scored cases, got {names!r}")
    return MetricRule(key, tol, gate, tuple(names))


def load_suite(path: str | Path) -> Suite:
    """Read and validate a check SUITE (module docstring)."""
    p = Path(path)
    file = str(p)
    if not p.is_file():
        raise ConfigError(file, "suite", "no such file")
    data = load_spec_table(p, _TOP)
    name = data.get("name", p.stem)
    if not isinstance(name, str) or not name:
        raise ConfigError(file, "name", "expected a non-empty string")
    settings = _settings(data.get("check", {}), file)
    raw_cases = _check_keys(data.get("cases"), tuple(data.get("cases") or ()), file, "cases")
    if not raw_cases:
        raise ConfigError(file, "cases", "needs at least one [cases.NAME] table")
    cases = {n: _case(n, c, p, file) for n, c in raw_cases.items()}
    if not any(c.score for c in cases.values()):
        raise ConfigError(file, "cases", "no case is scored (score = true)")
    raw_systems = _check_keys(data.get("systems"), tuple(data.get("systems") or ()), file, "systems")
    if not raw_systems:
        raise ConfigError(file, "systems", "needs at least one [systems.NAME] table")
    systems = {n: _system(n, s, cases, file) for n, s in raw_systems.items()}
    for s in systems.values():  # splits never share traffic: a trained system is never scored on its own traffic
        if s.train_case is not None:
            trained = cases[s.train_case].traffic()
            for c in cases.values():
                if c.score and c.name != s.train_case and trained & c.traffic():
                    shared = sorted(trained & c.traffic())[0]
                    raise ConfigError(file, f"systems.{s.name}.train_case", f"case {s.train_case} shares traffic "
                                      f"({shared[0]}, seed {shared[1]}) with the scored case {c.name}")
            if cases[s.train_case].score:
                raise ConfigError(file, f"systems.{s.name}.train_case", f"case {s.train_case} is scored; a training "
                                  "case has score = false")
    raw_metrics = _check_keys(data.get("metrics"), tuple(data.get("metrics") or ()), file, "metrics")
    if not raw_metrics:
        raise ConfigError(file, "metrics", "needs at least one metric")
    metrics = tuple(_metric(k, v, cases, systems, file) for k, v in raw_metrics.items())
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ConfigError(file, "description", "expected a string")
    return Suite(file, name, desc, settings, tuple(cases.values()), tuple(systems.values()), metrics)
