"""Stress tests of small-object detection against the truth (``rvd stress SPEC --out DIR``).

A stress SPEC names one scenario, one or two *knobs* (dotted scenario keys) with their levels,
the seeds, and what to score; docs/stress.md has the format::

    scenario = "ci-tiny"
    seconds = 10.0
    seeds = "1-3"
    score = ["detector", "labels"]       # the emulated detector (camera A), the automatic labels
    [overrides]                          # optional: fixed dotted scenario keys, as in a generation SPEC
    "detector.contrast_50" = 0.1
    [knobs]
    "cameras.haze_visibility_m" = [[400.0, 400.0], [1500.0, 1500.0], [5000.0, 5000.0]]
    [metrics]                            # optional
    precision = 0.5                      # recall is read at this precision
    resamples = 500                      # bootstrap resamples over images (0: no intervals)
    seed = 0                             # the bootstrap's seed
    distance_edges_m = [0, 25, 50, 75, 100, 125, 150, 175, 200]
    height_edges_px = [2, 4, 8, 16, 32, 64, inf]

For each level (matrix point ``k`` of the knobs) its drives are made on the engine exactly as
``rvd generate`` makes them (``DIR/drives/stress-m{k}-s{seed}``), labelled into one dataset per
level (``DIR/levels/m{k}/dataset``, whole drives to each split), and every scored system's boxes
on all of the level's frames are scored against the truth with :mod:`rvd.evaluation.binned`: AP
and recall at a fixed precision per class, binned by distance and by box height, each with its
95 % image-level bootstrap interval; truth that is not perceivable is counted apart, never scored.
Systems: ``detector`` (the emulated labelling detector on camera A: the dataset's ``wide``
detections), ``combined`` (A's and B's detections combined, before the score threshold),
``labels`` (the automatic labels, scored by their scores) and each ``--model RUN`` (a trained
run, run over the level's frames). Results: ``DIR/stress.json``, ``DIR/report.md`` and the plots in
``DIR/plots/``. Rerunning resumes: complete drives and datasets are kept.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.generation import generate, label_once
from harness.generation_spec import (
    GenerationPlan,
    entry_units,
    flatten_keys,
    load_spec_table,
    matrix_points,
    spec_retries,
)
from rvd.atomic import write_json_atomic, write_text_atomic
from rvd.dataset import SPLITS, Dataset, open_dataset
from rvd.engine import Engine
from rvd.errors import ConfigError, DataError, UserError
from rvd.evaluation.binned import (
    DISTANCE_EDGES_M,
    HEIGHT_EDGES_PX,
    Binning,
    binned_metrics,
    binned_paired_differences,
    tables_from_coco,
)

_TOP_KEYS = ("scenario", "seconds", "seeds", "score", "knobs", "overrides", "metrics", "retries")
_METRIC_KEYS = ("precision", "resamples", "seed", "distance_edges_m", "height_edges_px")
SYSTEMS = ("detector", "combined", "labels")
_DETECTION_KIND = {"detector": "wide", "combined": "combined"}
_RUN_NAME = re.compile(r"[^a-z0-9_-]+")


@dataclass(frozen=True)
class MetricSettings:
    precision: float = 0.5
    resamples: int = 500
    seed: int = 0
    distance_edges_m: tuple[float, ...] = tuple(DISTANCE_EDGES_M)
    height_edges_px: tuple[float, ...] = tuple(HEIGHT_EDGES_PX)

    def binnings(self) -> tuple[Binning, Binning]:
        return Binning("depth_m", self.distance_edges_m, "m"), Binning("height_px", self.height_edges_px, "px")


@dataclass(frozen=True)
class StressPlan:
    """A stress SPEC, validated and expanded: the knobs and their levels, the drives, what to score."""

    source: str
    knobs: dict[str, list[Any]]
    levels: list[dict[str, Any]]
    generation: GenerationPlan
    systems: tuple[str, ...]
    metrics: MetricSettings

    def drives_of(self, k: int) -> list[str]:
        return [u.name for u in self.generation.units if u.name.startswith(f"stress-m{k}-")]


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
        raise ConfigError(file, "knobs", "expected a table of one or two dotted scenario keys, each a list of levels")
    score = data.get("score", ["detector", "labels"])
    if not isinstance(score, list) or any(s not in SYSTEMS for s in score):
        raise ConfigError(file, "score", f"expected a list of {', '.join(SYSTEMS)}, got {score!r}")
    entry = {"scenario": data["scenario"], "name": "stress", "seeds": data["seeds"], "matrix": knobs}
    if "overrides" in data:
        entry["overrides"] = data["overrides"]
    if "seconds" in data:
        entry["seconds"] = data["seconds"]
    try:
        units = entry_units(entry, 0, spec, file, None)
    except ConfigError as exc:  # name the stress SPEC's own keys, not the entry's
        raise ConfigError(file, exc.key.replace("drives[0].matrix", "knobs").replace("drives[0].", ""),
                          exc.reason) from None
    levels = matrix_points(knobs, file, "knobs")  # the drives' matrix points, k = 0, 1, ...
    metrics = _metrics(data.get("metrics", {}), file)
    return StressPlan(file, flatten_keys(knobs), levels, GenerationPlan(file, retries, tuple(units)), tuple(score),
                      metrics)


# --------------------------------------------------------------------------------------------------
# Scoring one level
# --------------------------------------------------------------------------------------------------

def level_truth(ds: Dataset) -> dict[str, Any]:
    """The truth of every split of a dataset as one COCO dict (image ids are unique across splits)."""
    images, annotations, categories = [], [], None
    for split in SPLITS:
        if not ds.manifest["splits"].get(split):
            continue
        coco = json.loads(ds.truth_path(split).read_text())
        images += coco["images"]
        annotations += coco["annotations"]
        categories = coco["categories"]
    if categories is None:
        raise DataError(f"{ds.path}: no frames with truth")
    return {"images": images, "annotations": annotations, "categories": categories}


def system_results(system: str, ds: Dataset) -> list[dict[str, Any]]:
    """A system's scored boxes on every split of the dataset, as COCO results."""
    out: list[dict[str, Any]] = []
    for split in SPLITS:
        if not ds.manifest["splits"].get(split):
            continue
        if system in _DETECTION_KIND:
            out += json.loads(ds.detections_path(split, _DETECTION_KIND[system]).read_text())
        elif system == "labels":
            labels = json.loads(ds.labels_path(split).read_text())
            out += [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
                     "score": a["score"]} for a in labels["annotations"]]
        else:
            out += model_results(Path(system), ds.path, split)
    return out


def model_results(run_dir: Path, dataset_dir: Path, split: str) -> list[dict[str, Any]]:
    # Trained runs load torch and the model only when a --model is scored.
    from rvd.evaluation.coco import results_to_json
    from rvd.evaluation.run_scoring import predict_split

    dets, _ = predict_split(run_dir, dataset_dir, split)
    return results_to_json(dets.image_ids, dets.category_ids, dets.boxes_xyxy_px, dets.scores)


#: Nominal heights (m) by dataset class id, for the distance of a detection that matches no truth box.
NOMINAL_HEIGHT_M = {1: 1.5, 2: 1.7}


def focal_px(ds: Dataset) -> float:
    """Camera A's vertical focal length in the dataset's pixels (the drive's K, over the downscale)."""
    from rvd.drive import open_drive

    rig = open_drive(ds.manifest["drives"][0]["path"]).rig
    return float(rig.camera_a.K[1, 1]) / float(ds.settings["downscale_factor"])


def score_level(dataset_dir: Path, systems: Sequence[str], metrics: MetricSettings,
                compare: Sequence[tuple[str, str]] = ()) -> dict[str, Any]:
    """Binned metrics (JSON) of each system on the level's frames, and the paired differences asked for.

    A detection that matches no truth box is put in the distance bin of a pinhole estimate from its
    box height (:func:`rvd.evaluation.binned.distance_from_height_m`, camera A's focal length, the
    class's nominal height: 1.5 m vehicles, 1.7 m pedestrians and cyclists). ``compare`` lists
    (a, b) pairs of systems: AP(a) - AP(b) by distance with the interval of the difference
    (:func:`rvd.evaluation.binned.binned_paired_differences`, the same resamples for both), returned
    under ``"differences"`` as ``{"a - b": {class: {"all": ..., "bins": [...]}}}``."""
    ds = open_dataset(dataset_dir)
    truth = level_truth(ds)
    f = focal_px(ds)
    out: dict[str, Any] = {}
    tables = {}
    for system in systems:
        results = system_results(system, ds)
        height = np.array([r["bbox"][3] for r in results], dtype=np.float64)
        nominal = np.array([NOMINAL_HEIGHT_M.get(int(r["category_id"]), 1.5) for r in results], dtype=np.float64)
        depth = f * nominal / np.maximum(height, 1e-9)
        gt, det, n_images, names = tables_from_coco(truth, results, det_attributes={"depth_m": depth})
        tables[system] = det
        out[system_name(system)] = binned_metrics(
            gt, det, n_images=n_images, binnings=metrics.binnings(), precision_level=metrics.precision,
            class_names=names, resamples=metrics.resamples, seed=metrics.seed).to_json()
    differences = {}
    for a, b in compare:
        differences[f"{system_name(a)} - {system_name(b)}"] = binned_paired_differences(
            gt, tables[a], tables[b], n_images=n_images, binning=metrics.binnings()[0], class_names=names,
            resamples=max(metrics.resamples, 1), seed=metrics.seed)
    return {"systems": out, "differences": differences}


def system_name(system: str) -> str:
    """``detector`` / ``labels`` as they are; a run folder as ``model:<folder name>``."""
    return system if system in SYSTEMS else "model:" + _RUN_NAME.sub("-", Path(system).name.lower())


# --------------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------------

def run_stress(plan: StressPlan, out: str | Path, *, models: Sequence[str] = (), workers: int | None = None,
               address: str | None = None, force: bool = False, say: Callable[[str], None] = print,
               times: dict[str, float] | None = None) -> dict[str, Any]:
    """Generate, label and score every level of ``plan`` into ``out`` (module docstring); the results.

    ``times``, when given, receives the wall-clock seconds of each step ("generate", "label",
    "score"; benchmarks/bench_stress.py); they are not written into ``stress.json``, which stays the
    same for the same SPEC."""
    out = Path(out)
    times = times if times is not None else {}
    clock = time.perf_counter()
    for run in models:
        if not (Path(run) / "manifest.json").is_file():
            raise UserError(f"--model {run}: not a complete training run (no manifest.json)")
    say(f"[1/3] {len(plan.generation.units)} drives for {len(plan.levels)} levels")
    summary = generate(plan.generation, out, workers=workers, address=address, force=force)
    if summary.failed:
        raise UserError(f"{out / 'failures.json'}: {summary.failed} drive(s) failed; the stress test needs all")
    times["generate"] = time.perf_counter() - clock
    clock = time.perf_counter()
    say(f"[2/3] labelling {len(plan.levels)} levels")
    datasets = []
    with Engine(workers=workers, address=address) as engine:
        for k in range(len(plan.levels)):
            drives = [out / "drives" / n for n in plan.drives_of(k)]
            dataset_dir = out / "levels" / f"m{k}" / "dataset"
            label_once(drives, dataset_dir, engine)
            datasets.append(dataset_dir)
    times["label"] = time.perf_counter() - clock
    clock = time.perf_counter()
    say(f"[3/3] scoring {', '.join([*plan.systems, *models])} against the truth")
    systems = [*plan.systems, *models]
    # Each further model against the first (e.g. --model RGB-only --model concatenation): its advantage.
    compare = [(m, models[0]) for m in models[1:]]
    levels = []
    for k, values in enumerate(plan.levels):
        levels.append({"k": k, "values": values, "drives": plan.drives_of(k), "dataset": str(datasets[k]),
                       **score_level(datasets[k], systems, plan.metrics, compare)})
    times["score"] = time.perf_counter() - clock
    result = {"spec": plan.source, "knobs": plan.knobs, "seeds": sorted({u.seed for u in plan.generation.units}),
              "duration_s": plan.generation.units[0].scenario.duration_s,
              "scenario": plan.generation.units[0].scenario.name,
              "metrics": {"precision": plan.metrics.precision, "resamples": plan.metrics.resamples,
                          "seed": plan.metrics.seed}, "systems": [system_name(s) for s in systems], "levels": levels}
    write_json_atomic(out / "stress.json", result, indent=1)
    write_text_atomic(out / "report.md", report_markdown(result, plots(result, out / "plots")))
    return result


# --------------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------------

def _fmt(value: float | None, ci: Sequence[float] | None) -> str:
    if value is None:
        return "n/a"
    return f"{value:.2f}" + ("" if ci is None else f" [{ci[0]:.2f}, {ci[1]:.2f}]")


def _level_name(values: Mapping[str, Any]) -> str:
    return ", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in values.items())


def report_markdown(result: Mapping[str, Any], figures: Mapping[str, Path], cls: str = "vehicle") -> str:
    """The report: per system and binning, recall at the precision and AP (95 % CI) by bin and level."""
    p = result["metrics"]["precision"]
    lines = [f"# Stress test: {result['scenario']}, knobs {', '.join(result['knobs'])}",
             f"Seeds {result['seeds']}, {result['duration_s']:g} s per drive; {len(result['levels'])} levels. "
             f"Class {cls!r}. Recall at precision {p:g} and VOC2012 AP at IoU 0.5 against the truth, with "
             f"95 % image-level bootstrap intervals ({result['metrics']['resamples']} resamples, seed "
             f"{result['metrics']['seed']}). Truth that is not perceivable is not scored; its count is shown "
             "as `np` (found by the system: `found`).", ""]
    for system in result["systems"]:
        for attribute, title in (("depth_m", "distance"), ("height_px", "box height")):
            first = result["levels"][0]["systems"][system]["classes"].get(cls)
            if first is None:
                continue
            bins = [r["bin"] for r in first["bins"][attribute]]
            lines += [f"## {system}: by {title}", "",
                      "| level | metric | " + " | ".join(bins) + " | all |",
                      "|---|---|" + "---:|" * (len(bins) + 1)]
            for level in result["levels"]:
                c = level["systems"][system]["classes"][cls]
                rows = c["bins"][attribute]
                name = _level_name(level["values"])
                lines.append(f"| {name} | recall@{p:g} | " + " | ".join(
                    _fmt(r["recall_at_precision"], r["recall_ci"]) for r in rows)
                    + f" | {_fmt(c['all']['recall_at_precision'], c['all']['recall_ci'])} |")
                lines.append(f"| {name} | AP | " + " | ".join(_fmt(r["ap"], r["ap_ci"]) for r in rows)
                             + f" | {_fmt(c['all']['ap'], c['all']['ap_ci'])} |")
                lines.append(f"| {name} | truth (np/found) | " + " | ".join(
                    f"{r['n_truth']} ({r['n_nonperceivable']}/{r['n_nonperceivable_found']})" for r in rows)
                    + f" | {c['all']['n_truth']} ({c['all']['n_nonperceivable']}/"
                      f"{c['all']['n_nonperceivable_found']}) |")
            lines.append("")
    lines += _differences_markdown(result, cls)
    for title, path in figures.items():
        lines += [f"![{title}]({path.parent.name}/{path.name})", ""]
    return "\n".join(lines)


def _differences_markdown(result: Mapping[str, Any], cls: str) -> list[str]:
    """Per compared pair: AP(a) - AP(b) by distance and level, with the interval and a verdict."""
    lines: list[str] = []
    pairs = list(result["levels"][0].get("differences", {})) if result["levels"] else []
    for pair in pairs:
        first = result["levels"][0]["differences"][pair].get(cls)
        if first is None:
            continue
        bins = [r["bin"] for r in first["bins"]]
        lines += [f"## Advantage {pair}: AP difference by distance", "",
                  "Paired over the same images and resamples; **bold** where the 95 % interval excludes zero.", "",
                  "| level | " + " | ".join(bins) + " | all |", "|---|" + "---:|" * (len(bins) + 1)]
        for level in result["levels"]:
            d = level["differences"][pair][cls]
            cells = [_fmt_difference(r) for r in [*d["bins"], d["all"]]]
            lines.append(f"| {_level_name(level['values'])} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _fmt_difference(row: Mapping[str, Any]) -> str:
    d, ci = row["difference"], row["ci"]
    if d is None:
        return "n/a"
    text = f"{d:+.2f}" if ci is None else f"{d:+.2f} [{ci[0]:+.2f}, {ci[1]:+.2f}]"
    return f"**{text}**" if row.get("established") else text


def plots(result: Mapping[str, Any], folder: Path, cls: str = "vehicle") -> dict[str, Path]:
    """Per system: recall at the precision against distance, one line per level (95 % CI bars); and
    every system's overall AP against the levels."""
    from rvd.evaluation.plots import _figure, save_figure_png

    plt = _figure()
    out: dict[str, Path] = {}
    p = result["metrics"]["precision"]
    for system in result["systems"]:
        fig, ax = plt.subplots(figsize=(7, 4))
        for level in result["levels"]:
            c = level["systems"][system]["classes"].get(cls)
            if c is None:
                continue
            rows = c["bins"]["depth_m"]
            x = [r["lo"] + ((r["hi"] if r["hi"] is not None else r["lo"] + 25) - r["lo"]) / 2 for r in rows]
            y = [math.nan if r["recall_at_precision"] is None else r["recall_at_precision"] for r in rows]
            lo = [0 if r["recall_ci"] is None else max(0.0, y[i] - r["recall_ci"][0]) for i, r in enumerate(rows)]
            hi = [0 if r["recall_ci"] is None else max(0.0, r["recall_ci"][1] - y[i]) for i, r in enumerate(rows)]
            ax.errorbar(x, y, yerr=[lo, hi], marker="o", capsize=3, label=_level_name(level["values"]))
        ax.set_xlabel("distance (m)")
        ax.set_ylabel(f"recall at precision {p:g}")
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(f"{system}: {cls} recall against distance")
        ax.legend(fontsize=8)
        path = save_figure_png(fig, folder / f"{system.replace(':', '_')}_recall_by_distance.png")
        plt.close(fig)
        out[f"{system}: recall against distance, per level"] = path
    fig, ax = plt.subplots(figsize=(7, 4))
    names = [_level_name(level["values"]) for level in result["levels"]]
    for system in result["systems"]:
        ys, lo, hi = [], [], []
        for level in result["levels"]:
            a = level["systems"][system]["classes"].get(cls, {}).get("all", {})
            v = a.get("ap")
            ys.append(math.nan if v is None else v)
            ci = a.get("ap_ci")
            lo.append(0 if ci is None or v is None else max(0.0, v - ci[0]))
            hi.append(0 if ci is None or v is None else max(0.0, ci[1] - v))
        ax.errorbar(range(len(names)), ys, yerr=[lo, hi], marker="o", capsize=3, label=system)
    ax.set_xticks(range(len(names)), names, rotation=20, fontsize=7)
    ax.set_ylabel("AP (all distances)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{cls} AP against the knob's levels")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out["AP against the levels"] = save_figure_png(fig, folder / "ap_by_level.png")
    plt.close(fig)
    return out
