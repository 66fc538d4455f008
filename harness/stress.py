"""Stress tests of small-object detection against the truth (``rvd stress SPEC --out DIR``).

A stress SPEC names one scenario, one or two *knobs* with their levels, the seeds, what to score and,
optionally, detectors of its own; docs/stress.md has the format::

    scenario = "ci-tiny"
    seconds = 10.0
    seeds = "1-3"
    score = ["detector", "labels"]       # built-in systems: detector, combined, labels
    [overrides]                          # optional: fixed dotted scenario keys, as in a generation SPEC
    "detector.contrast_50" = 0.1
    [detectors.hog]                      # optional: a detector of the interface (docs/detectors.md)
    factory = "rvd.detectors.opencv_hog:people_detector"     # or command = "CMD {images} {out}" (+ input)
    args = {upsample = 1.0}                                  # or results = "FILE" ({level}: the level)
    [knobs]                              # dotted scenario keys, or detectors.NAME.ARG: a detector's argument
    "cameras.haze_visibility_m" = [[400.0, 400.0], [1500.0, 1500.0], [5000.0, 5000.0]]
    [metrics]                            # optional
    precision = 0.5                      # recall is read at this precision
    resamples = 500                      # bootstrap resamples over images (0: no intervals)
    seed = 0                             # the bootstrap's seed
    distance_edges_m = [0, 25, 50, 75, 100, 125, 150, 175, 200]
    height_edges_px = [2, 4, 8, 16, 32, 64, inf]

Each level (matrix point ``k`` of all the knobs) has the drives of its scenario knobs' point ``j``, made on
the engine exactly as ``rvd generate`` makes them (``DIR/drives/stress-m{j}-s{seed}``, or
``stress-s{seed}`` when no knob is a scenario key), labelled into one dataset per point
(``DIR/levels/m{j}/dataset``, whole drives to each split); levels that differ only in detector arguments
share them. Every scored system's boxes on all of the level's frames are scored against the truth by
:func:`rvd.detectors.scoring.score_dataset`. Systems (:mod:`rvd.detectors.systems`, one code path for
all): the built-in ones, each ``--model RUN``, ``--detector module:factory``, ``--detector-cmd``,
``--detections NAME=FILE`` and the SPEC's ``[detectors]``. Results: ``DIR/stress.json``,
``DIR/report.md`` (:mod:`harness.stress_report`) and the plots in ``DIR/plots/``; the results of an
earlier run are removed before anything else is done, so a failed rerun never leaves them beside new
files. No absolute path is written. Rerunning resumes: complete drives and datasets are kept.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.generation import generate, label_once
from harness.generation_spec import (
    GenerationPlan,
    entry_units,
    flatten_keys,
    load_spec_table,
    matrix_points,
    spec_retries,
)
from harness.stress_report import plots, report_markdown
from rvd.atomic import write_json_atomic, write_text_atomic
from rvd.dataset import open_dataset
from rvd.detectors import SystemChoice, build_systems, compare_pairs
from rvd.detectors.command import CommandSystem
from rvd.detectors.interface import INPUTS, load_factory
from rvd.detectors.scoring import MetricSettings, dataset_truth, traffic_of
from rvd.detectors.scoring import score_dataset as _score_dataset
from rvd.detectors.systems import BUILTIN, FileSystem, PythonSystem, System, check_names
from rvd.engine import Engine
from rvd.errors import ConfigError, UserError
from rvd.evaluation.binned import Binning

_TOP_KEYS = ("scenario", "seconds", "seeds", "score", "knobs", "overrides", "metrics", "retries", "detectors")
_METRIC_KEYS = ("precision", "resamples", "seed", "distance_edges_m", "height_edges_px")
_DETECTOR_KEYS = ("factory", "args", "command", "input", "results")
SYSTEMS = BUILTIN
#: Knobs of this prefix vary a SPEC detector's argument: ``detectors.NAME.ARG``.
DETECTOR_KNOB = "detectors."
#: What an earlier run's results are: removed first, written last.
RESULTS = ("stress.json", "report.md", "plots")


@dataclass(frozen=True)
class SpecDetector:
    """A ``[detectors.NAME]`` table: one route (factory + args, a command + input, or a results file)."""

    name: str
    factory: str | None = None
    args: dict[str, Any] = field(default_factory=dict)
    command: str | None = None
    input: str = "crop"
    results: str | None = None

    def system(self, level_args: Mapping[str, Any]) -> System:
        """The system at a level whose knobs set ``level_args`` (this detector's arguments)."""
        if self.factory is not None:
            args = {**self.args, **level_args}
            det = load_factory(self.factory, args, where=f"detectors.{self.name}")
            return PythonSystem(det, factory=self.factory, args=args, name=self.name)
        if self.command is not None:
            return CommandSystem(self.command, name=self.name, input_kind=self.input)
        return FileSystem(self.name, str(self.results))


@dataclass(frozen=True)
class StressPlan:
    """A stress SPEC, validated and expanded: the knobs and their levels, the drives, what to score.

    ``levels[k]`` are the knob values of level k; ``scenario_point[k]`` the index j of its scenario knobs'
    point, whose drives are ``point_drives[j]``."""

    source: str
    knobs: dict[str, list[Any]]
    levels: list[dict[str, Any]]
    generation: GenerationPlan
    systems: tuple[str, ...]
    metrics: MetricSettings
    scenario_point: tuple[int, ...] = ()
    point_drives: tuple[tuple[str, ...], ...] = ()
    detectors: tuple[SpecDetector, ...] = ()

    def drives_of(self, k: int) -> list[str]:
        """The drives of level ``k``."""
        return list(self.point_drives[self.scenario_point[k]])

    def detector_args(self, k: int) -> dict[str, dict[str, Any]]:
        """{detector name: {arg: value}} that level ``k``'s knobs set."""
        out: dict[str, dict[str, Any]] = {}
        for key, value in self.levels[k].items():
            if key.startswith(DETECTOR_KNOB):
                name, arg = key[len(DETECTOR_KNOB):].split(".", 1)
                out.setdefault(name, {})[arg] = value
        return out


def _metrics(data: Any, file: str) -> MetricSettings:
    if not isinstance(data, Mapping):
        raise ConfigError(file, "metrics", "expected a table")
    unknown = sorted(set(data) - set(_METRIC_KEYS))
    if unknown:
        raise ConfigError(file, f"metrics.{unknown[0]}", f"unknown key (allowed: {', '.join(_METRIC_KEYS)})")
    m = MetricSettings()
    precision = data.get("precision", m.precision)
    if isinstance(precision, bool) or not isinstance(precision, int | float) or not 0 < precision <= 1:
        raise ConfigError(file, "metrics.precision", f"expected a number in (0, 1], got {precision!r}")
    resamples = data.get("resamples", m.resamples)
    if isinstance(resamples, bool) or not isinstance(resamples, int) or not 0 <= resamples <= 100_000:
        raise ConfigError(file, "metrics.resamples", f"expected an integer in [0, 100000], got {resamples!r}")
    seed = data.get("seed", m.seed)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(file, "metrics.seed", f"expected a non-negative integer, got {seed!r}")
    edges = {}
    for key in ("distance_edges_m", "height_edges_px"):
        value = data.get(key, getattr(m, key))
        try:
            e = tuple(float(v) for v in value)
            Binning(key, e)
        except (TypeError, ValueError):
            raise ConfigError(file, f"metrics.{key}", "expected two or more increasing numbers (the last may be "
                              f"inf), got {value!r}") from None
        edges[key] = e
    return MetricSettings(float(precision), resamples, seed, **edges)


def _detectors(data: Any, file: str, spec: Path) -> tuple[SpecDetector, ...]:
    """The SPEC's ``[detectors.NAME]`` tables, validated (exactly one route each)."""
    if not isinstance(data, Mapping):
        raise ConfigError(file, "detectors", "expected a table of [detectors.NAME] tables")
    out = []
    for name, table in data.items():
        where = f"detectors.{name}"
        if name in BUILTIN or not isinstance(table, Mapping):
            raise ConfigError(file, where, "expected a table (factory, args | command, input | results), named "
                              "unlike the built-in systems")
        unknown = sorted(set(table) - set(_DETECTOR_KEYS))
        if unknown:
            raise ConfigError(file, f"{where}.{unknown[0]}", f"unknown key (allowed: {', '.join(_DETECTOR_KEYS)})")
        routes = [k for k in ("factory", "command", "results") if k in table]
        if len(routes) != 1:
            raise ConfigError(file, where, "give exactly one of factory, command, results")
        for key in routes:
            if not isinstance(table[key], str) or not table[key]:
                raise ConfigError(file, f"{where}.{key}", "expected a string")
        args = table.get("args", {})
        if not isinstance(args, Mapping) or (args and routes[0] != "factory"):
            raise ConfigError(file, f"{where}.args", "expected a table of keyword arguments (with factory only)")
        kind = table.get("input", "crop")
        if kind not in INPUTS or ("input" in table and routes[0] != "command"):
            raise ConfigError(file, f"{where}.input", f"expected one of {', '.join(INPUTS)} (with command only)")
        results = table.get("results")
        if results is not None and not Path(results).is_absolute():
            results = str(spec.parent / results)
        out.append(SpecDetector(name, table.get("factory"), dict(args), table.get("command"), kind, results))
    return tuple(out)


def load_stress_spec(path: str | Path) -> StressPlan:
    """Read and validate a stress SPEC (module docstring); errors are one line naming file and key."""
    spec = Path(path)
    file = str(spec)
    data = load_spec_table(spec, _TOP_KEYS)
    retries = spec_retries(data, file)
    for key in ("scenario", "seeds", "knobs"):
        if key not in data:
            raise ConfigError(file, key, "required key is missing")
    knobs = data["knobs"]
    if not isinstance(knobs, Mapping) or not 1 <= len(flatten_keys(knobs)) <= 2:
        raise ConfigError(file, "knobs", "expected a table of one or two dotted keys, each a list of levels")
    score = data.get("score", ["detector", "labels"])
    if not isinstance(score, list) or any(s not in SYSTEMS for s in score):
        raise ConfigError(file, "score", f"expected a list of {', '.join(SYSTEMS)}, got {score!r}")
    detectors = _detectors(data.get("detectors", {}), file, spec)
    flat = flatten_keys(knobs)
    names = {d.name for d in detectors}
    for key in flat:
        if key.startswith(DETECTOR_KNOB):
            parts = key.split(".")
            if len(parts) != 3 or parts[1] not in names:
                raise ConfigError(file, f"knobs.{key}", "a detector knob is detectors.NAME.ARG, NAME one of the "
                                  f"SPEC's [detectors] ({', '.join(sorted(names)) or 'none'})")
            if next(d for d in detectors if d.name == parts[1]).factory is None:
                raise ConfigError(file, f"knobs.{key}", "only a factory detector takes arguments")
    scenario_knobs = {k: v for k, v in flat.items() if not k.startswith(DETECTOR_KNOB)}
    entry = {"scenario": data["scenario"], "name": "stress", "seeds": data["seeds"]}
    if scenario_knobs:
        entry["matrix"] = scenario_knobs
    if "overrides" in data:
        entry["overrides"] = data["overrides"]
    if "seconds" in data:
        entry["seconds"] = data["seconds"]
    try:
        units = entry_units(entry, 0, spec, file, None)
    except ConfigError as exc:  # name the stress SPEC's own keys, not the entry's
        raise ConfigError(file, exc.key.replace("drives[0].matrix", "knobs").replace("drives[0].", ""),
                          exc.reason) from None
    levels = matrix_points(knobs, file, "knobs")  # every knob's levels, k = 0, 1, ...
    points = matrix_points(scenario_knobs, file, "knobs")
    per_point = len(units) // len(points)
    point_drives = tuple(tuple(u.name for u in units[j * per_point:(j + 1) * per_point]) for j in range(len(points)))
    keys = list(scenario_knobs)
    index = {json.dumps([p[k] for k in keys]): j for j, p in enumerate(points)}
    scenario_point = tuple(index[json.dumps([lv[k] for k in keys])] for lv in levels)
    metrics = _metrics(data.get("metrics", {}), file)
    return StressPlan(file, flat, levels, GenerationPlan(file, retries, tuple(units)), tuple(score), metrics,
                      scenario_point, point_drives, detectors)


# --------------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------------

level_truth = dataset_truth


def score_dataset(dataset_dir: Path, systems: Sequence[System], metrics: MetricSettings,
                  compare: Sequence[tuple[str, str]] = (), *, level: int = 0, work_dir: Path | None = None
                  ) -> dict[str, Any]:
    """:func:`rvd.detectors.scoring.score_dataset` of the level's dataset, every split scored (a stress level
    is a test set of its own)."""
    return _score_dataset(open_dataset(dataset_dir), systems, metrics, compare=compare, level=level,
                          work_dir=work_dir)


def _remove_results(out: Path) -> None:
    """Remove an earlier run's results (:data:`RESULTS`) before anything else is done."""
    for name in RESULTS:
        p = out / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()


def _level_systems(plan: StressPlan, k: int, fixed: Sequence[System], cache: dict[str, System]) -> list[System]:
    """The systems of level ``k``: the command line's (the same at every level), then the SPEC's detectors
    with the level's arguments (built once per distinct set of arguments)."""
    systems = list(fixed)
    args = plan.detector_args(k)
    for d in plan.detectors:
        key = json.dumps([d.name, args.get(d.name, {})], sort_keys=True)
        if key not in cache:
            cache[key] = d.system(args.get(d.name, {}))
        systems.append(cache[key])
    check_names(systems)
    return systems


def _systems_json(level_systems: Sequence[System]) -> list[dict[str, Any]]:
    return [s.describe() for s in level_systems]


def run_stress(plan: StressPlan, out: str | Path, *, models: Sequence[str] = (), choice: SystemChoice | None = None,
               workers: int | None = None, address: str | None = None, force: bool = False,
               say: Callable[[str], None] = print, times: dict[str, float] | None = None) -> dict[str, Any]:
    """Generate, label and score every level of ``plan`` into ``out`` (module docstring); the results.

    ``choice`` names the command line's systems (:class:`rvd.detectors.SystemChoice`; its ``builtin`` is the
    SPEC's ``score``); ``models`` is a shorthand for ``choice.models``.

    ``times``, when given, receives the wall-clock seconds of each step ("generate", "label",
    "score"; benchmarks/bench_stress.py); they are not written into ``stress.json``, which stays the
    same for the same SPEC, wherever ``out`` is."""
    out = Path(out)
    times = times if times is not None else {}
    clock = time.perf_counter()
    # Every system the command line names is checked (and loaded) before anything is made.
    choice = dataclasses.replace(choice or SystemChoice(), builtin=plan.systems)
    if models:
        choice = dataclasses.replace(choice, models=[*choice.models, *models])
    fixed = build_systems(choice)
    cache: dict[str, System] = {}
    level_systems = [_level_systems(plan, k, fixed, cache) for k in range(len(plan.levels))]
    names = [s.name for s in level_systems[0]]
    pairs = compare_pairs(names, choice)
    if out.is_dir():
        _remove_results(out)
    say(f"[1/3] {len(plan.generation.units)} drives for {len(plan.levels)} levels")
    summary = generate(plan.generation, out, workers=workers, address=address, force=force)
    if summary.failed:
        raise UserError(f"{out / 'failures.json'}: {summary.failed} drive(s) failed; the stress test needs all")
    times["generate"] = time.perf_counter() - clock
    clock = time.perf_counter()
    n_points = len(plan.point_drives)
    say(f"[2/3] labelling {n_points} dataset(s) for {len(plan.levels)} levels")
    datasets = []
    with Engine(workers=workers, address=address) as engine:
        for j in range(n_points):
            drives = [out / "drives" / n for n in plan.point_drives[j]]
            dataset_dir = out / "levels" / f"m{j}" / "dataset"
            label_once(drives, dataset_dir, engine)
            datasets.append(dataset_dir)
    times["label"] = time.perf_counter() - clock
    clock = time.perf_counter()
    say(f"[3/3] scoring {', '.join(names)} against the truth")
    if choice.models:  # a run is scored only on datasets it was trained for (image size, classes, radar)
        from rvd.evaluation.run_scoring import check_run_fits

        for run in choice.models:
            for dataset_dir in datasets:
                check_run_fits(run, dataset_dir)
    levels = []
    try:
        for k, values in enumerate(plan.levels):
            j = plan.scenario_point[k]
            scored = score_dataset(datasets[j], level_systems[k], plan.metrics, pairs, level=k, work_dir=out)
            ds = open_dataset(datasets[j])
            levels.append({"k": k, "values": values, "drives": plan.drives_of(k),
                           "dataset": os.path.relpath(datasets[j], out), "traffic": traffic_of(ds),
                           "systems_used": _systems_json(level_systems[k]), **scored})
    finally:
        for s in {id(s): s for ss in level_systems for s in ss}.values():
            s.close()
    times["score"] = time.perf_counter() - clock
    result = {"format": "rvd-stress", "version": 2, "spec": Path(plan.source).name, "knobs": plan.knobs,
              "seeds": sorted({u.seed for u in plan.generation.units}),
              "duration_s": plan.generation.units[0].scenario.duration_s,
              "scenario": plan.generation.units[0].scenario.name, "metrics": plan.metrics.to_json(),
              "systems": names, "levels": levels}
    write_json_atomic(out / "stress.json", result, indent=1)
    figures = plots(result, out / "plots")
    write_text_atomic(out / "report.md", report_markdown(result, figures))
    return result
