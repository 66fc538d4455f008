"""The whole study end to end (``rvd run``): simulate, label, train the variants, evaluate, report.

Stages, each writing into ``OUT`` and skipped when its output is already complete, so an
interrupted run is resumed by running the same command again (training resumes from its
last checkpoint)::

    OUT/drive/                 the simulated drive (rvd simulate)
    OUT/dataset/               the labelled dataset (rvd label)
    OUT/dataset/label_quality/ Table I (rvd label-quality)
    OUT/runs/<fusion>/         one training run per variant (rvd train), evaluated on the test
                               split against the automatic labels and the truth (rvd evaluate)
    OUT/report/report.md       the report (harness.report)
    OUT/report/paired.json     each radar variant minus RGB only, "all" and "small", with its
                               bootstrap interval over the test images (rvd.evaluation.bootstrap)

This lives in the harness because it needs the simulator; every stage after the first is
``rvd``'s own code, run exactly as the commands run it.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.export.overlays import Overlays
from harness.export.video import write_preview
from harness.recording import record_drive
from harness.report import example_frames, label_size_histogram, write_report
from harness.scenario import Scenario
from harness.study_estimate import SpeedRecord, estimate_study, iterations_done, stage_key
from rvd.atomic import write_json_atomic
from rvd.dataset import Dataset, open_dataset
from rvd.drive import is_complete_drive, open_drive
from rvd.errors import DataError, UserError
from rvd.evaluation.bootstrap import DEFAULT_RESAMPLES, Estimate, interval_table, paired_difference_coco
from rvd.evaluation.coco import CocoDetections, load_truth, results_to_json
from rvd.evaluation.plots import plot_compare_runs
from rvd.evaluation.run_scoring import evaluation_lock, interval_detections, predict_split, score_detections
from rvd.labelling.pipeline import label_drives
from rvd.labelling.quality import COMPARISONS, label_quality, label_quality_intervals, write_quality
from rvd.training import train
from rvd.training.config import TrainConfig, load_train_config
from rvd.typed_config import FieldError

FUSIONS: tuple[str, ...] = ("none", "concat", "add")
VARIANT_TITLES = {"none": "RGB only", "concat": "RGB + radar, concatenation", "add": "RGB + radar, element-wise"}
#: The paired comparisons the report makes: each radar variant against RGB only.
PAIRS: tuple[tuple[str, str], ...] = (("concat", "none"), ("add", "none"))
#: The size categories the paired differences are given for (the paper's headline and its small objects).
PAIRED_SIZES: tuple[str, ...] = ("all", "small")


@dataclass(frozen=True)
class StudySettings:
    """What ``rvd run`` does besides the scenario: the training config and the variants."""

    train_config: str = "cpu"
    variants: tuple[str, ...] = FUSIONS
    iterations: int | None = None
    #: The global batch instead of the config's (None: the config's).
    batch_size: int | None = None
    split: str = "test"
    #: Bootstrap resamples and their seed for the paired differences (docs/evaluation.md).
    ci_resamples: int = DEFAULT_RESAMPLES
    ci_seed: int = 0

    def __post_init__(self) -> None:
        unknown = [v for v in self.variants if v not in FUSIONS]
        if unknown or not self.variants:
            raise FieldError("variants", f"each must be one of {', '.join(FUSIONS)}, got {list(self.variants)}")
        if self.iterations is not None and self.iterations < 1:
            raise FieldError("iterations", f"must be >= 1, got {self.iterations}")
        if self.batch_size is not None and self.batch_size < 1:
            raise FieldError("batch_size", f"must be >= 1, got {self.batch_size}")
        if self.ci_resamples < 1:
            raise FieldError("ci_resamples", f"must be >= 1, got {self.ci_resamples}")
        if self.ci_seed < 0:
            raise FieldError("ci_seed", f"must be >= 0, got {self.ci_seed}")

    @property
    def train_key(self) -> str:
        """The training config's name in the speed record: a batch other than the config's is another speed."""
        return self.train_config if self.batch_size is None else f"{self.train_config}@batch{self.batch_size}"


@dataclass(frozen=True)
class StudyResult:
    """Where everything went, and the numbers of the three tables."""

    out: Path
    report: Path
    table_i: dict[str, dict[str, float | None]]
    table_ii: dict[str, dict[str, dict[str, float | None]]]
    table_iii: dict[str, dict[str, dict[str, float | None]]]
    seconds: dict[str, float]
    #: :func:`paired_differences`' JSON: "<variant> - RGB only" -> against -> class -> size -> difference
    paired: dict[str, Any] = field(default_factory=dict)
    #: vehicles' 95 % image-bootstrap intervals: "table_i" / "table_ii" / "table_iii" -> row -> size -> [lo, hi]
    intervals: dict[str, dict[str, dict[str, list[float] | None]]] = field(default_factory=dict)
    #: frames per split of the dataset
    frames: dict[str, int] = field(default_factory=dict)


@dataclass
class _Evaluations:
    """What the train-and-evaluate stage gathers over the variants, for the report."""

    table_ii: dict[str, dict[str, dict[str, float | None]]] = field(default_factory=dict)
    table_iii: dict[str, dict[str, dict[str, float | None]]] = field(default_factory=dict)
    figures: dict[str, Path] = field(default_factory=dict)
    configs: dict[str, Any] = field(default_factory=dict)
    examples: list[dict[str, Any]] = field(default_factory=list)
    compare: dict[str, dict[str, dict[str, Any]]] = field(default_factory=lambda: {"auto": {}, "truth": {}})
    #: each variant's detections on the split (predicted once, scored against both references)
    detections: dict[str, CocoDetections] = field(default_factory=dict)
    category_ids: list[int] = field(default_factory=list)
    paired: dict[str, Any] = field(default_factory=dict)
    #: fusion -> (training seconds, evaluation seconds) of this call
    seconds: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: "table_ii" / "table_iii" -> variant title -> size -> the vehicles' interval
    intervals: dict[str, dict[str, dict[str, list[float] | None]]] = field(
        default_factory=lambda: {"table_ii": {}, "table_iii": {}})


def _say(message: str) -> None:
    print(message, flush=True)


def _check_drive_matches(drive_dir: Path, scenario_dict: dict[str, Any]) -> bool:
    """Whether the complete drive in ``drive_dir`` was recorded from this very scenario (as run)."""
    if not is_complete_drive(drive_dir):
        return False
    meta = open_drive(drive_dir).meta
    if meta.get("scenario") != json.loads(json.dumps(scenario_dict)):
        raise UserError(f"{drive_dir}: holds a drive of another scenario or seed; use another --out or --force")
    return True


def simulate_stage(scenario: Scenario, drive_dir: Path, *, progress: bool, say: Callable[[str], None]) -> None:
    """1. The drive, recorded unless a complete drive of this very scenario is already there."""
    if _check_drive_matches(drive_dir, scenario.to_dict()):
        say(f"      {drive_dir}: complete, reused")
    else:
        record_drive(scenario, drive_dir, force=False, progress=progress)


def vehicle_intervals(estimates: dict[str, dict[str, Estimate]]) -> dict[str, list[float] | None]:
    """The vehicles' intervals by size of :func:`rvd.evaluation.bootstrap.bootstrap_coco`'s estimates."""
    return interval_table(estimates).get("vehicle", {})


def label_stage(drive_dir: Path, dataset_dir: Path, split: str, say: Callable[[str], None],
                settings: StudySettings | None = None
                ) -> tuple[Dataset, dict[str, dict[str, float | None]], dict[str, Path],
                           dict[str, dict[str, list[float] | None]]]:
    """2. The dataset (reused when complete) and Table I: (dataset, table I, label-quality figures, Table I's
    vehicle intervals by row title)."""
    settings = settings or StudySettings()
    try:
        dataset = open_dataset(dataset_dir)
        say(f"      {dataset_dir}: complete, reused")
    except DataError:
        label_drives([drive_dir], dataset_dir, force=dataset_dir.exists())
        dataset = open_dataset(dataset_dir)
    say("      frames: " + ", ".join(f"{k} {v}" for k, v in dataset.manifest["splits"].items()))
    quality = label_quality(dataset, split)
    quality_files = write_quality(quality, dataset_dir / "label_quality")
    titles = {key: title for key, title, *_ in COMPARISONS}
    table_i = {titles[key]: {s: c.ap for s, c in quality.curves[key]["vehicle"].items()} for key in titles}
    intervals = label_quality_intervals(dataset, split, resamples=settings.ci_resamples, seed=settings.ci_seed)
    table_i_ci = {titles[key]: vehicle_intervals(est) for key, est in intervals.items()}
    return dataset, table_i, quality_files, table_i_ci


def train_evaluate_stage(fusion: str, config: TrainConfig, dataset_dir: Path, run_dir: Path, split: str,
                         found: _Evaluations, *, progress: bool, settings: StudySettings | None = None) -> None:
    """3. One variant: train it (resuming), score it against the automatic labels and the truth, with the
    image-bootstrap intervals of its AP (``settings``' resamples and seed; ``RUN/eval/<DS>/<split>-*/ci.json``)."""
    settings = settings or StudySettings()
    found.configs[fusion] = dataclasses.asdict(config)
    t0 = time.perf_counter()
    train(dataset_dir, run_dir, config, progress=progress)
    t1 = time.perf_counter()
    with evaluation_lock(run_dir, dataset_dir):  # RUN/eval/<DS>/, filed by the dataset's identity
        dets, cats = predict_split(run_dir, dataset_dir, split)
        auto = score_detections(run_dir, dataset_dir, split, "auto", dets, cats)
        truth = score_detections(run_dir, dataset_dir, split, "truth", dets, cats)
        title = VARIANT_TITLES[fusion]
        for table, against in (("table_ii", "auto"), ("table_iii", "truth")):
            ci = interval_detections(run_dir, dataset_dir, split, against, dets, cats,
                                     resamples=settings.ci_resamples, seed=settings.ci_seed)
            found.intervals[table][title] = vehicle_intervals(ci.estimates)
    found.seconds[fusion] = (t1 - t0, time.perf_counter() - t1)
    found.detections[fusion] = dets
    found.category_ids = list(cats)
    found.compare["auto"][title] = auto.curves["vehicle"]
    found.compare["truth"][title] = truth.curves["vehicle"]
    found.table_ii[title] = auto.table
    found.table_iii[title] = truth.table
    found.figures[f"PR curves, {title}, against the automatic labels"] = auto.out_dir / "pr.png"
    found.figures[f"PR curves, {title}, against the truth"] = truth.out_dir / "pr.png"
    if fusion == "concat" or not found.examples:
        found.examples = results_to_json(dets.image_ids, dets.category_ids, dets.boxes_xyxy_px, dets.scores)


def pair_title(a: str, b: str) -> str:
    """``"RGB + radar, concatenation - RGB only"``."""
    return f"{VARIANT_TITLES[a]} - {VARIANT_TITLES[b]}"


def paired_differences(dataset: Dataset, split: str, detections: dict[str, CocoDetections],
                       category_ids: Sequence[int], *, resamples: int, seed: int) -> dict[str, Any]:
    """Each radar variant minus RGB only on ``split``, "all" and "small", against both references.

    The detections are those the variants' evaluation made (predicted once); every pair and
    reference uses the same resamples of the split's images (``resamples``, ``seed``). Returns
    JSON: pair title -> "auto"/"truth" -> class -> size -> :class:`PairedDifference` as JSON;
    empty when RGB only or both radar variants are missing.
    """
    out: dict[str, Any] = {}
    for a, b in PAIRS:
        if a not in detections or b not in detections:
            continue
        by_ref = {}
        for against in ("auto", "truth"):
            path = dataset.labels_path(split) if against == "auto" else dataset.truth_path(split)
            truth = load_truth(path)
            try:
                diffs = paired_difference_coco(truth, detections[a], detections[b], category_ids=category_ids,
                                               sizes=PAIRED_SIZES, resamples=resamples, seed=seed)
            except ValueError as exc:
                raise DataError(f"{path}: {exc}") from None
            by_ref[against] = {name: {size: d.to_json() for size, d in row.items()} for name, row in diffs.items()}
        out[pair_title(a, b)] = by_ref
    return out


def report_stage(scenario: Scenario, settings: StudySettings, out: Path, dataset: Dataset,
                 table_i: dict[str, dict[str, float | None]], quality_files: dict[str, Path],
                 found: _Evaluations, intervals: dict[str, dict[str, dict[str, list[float] | None]]] | None = None
                 ) -> Path:
    """4. The report with the paper's tables and figures; returns its path."""
    report_dir = out / "report"
    figures = dict(found.figures)
    if "vehicle" in quality_files:
        figures = {"Label quality PR curves (Table I)": quality_files["vehicle"], **figures}
    for against, words in (("auto", "the automatic labels"), ("truth", "the truth")):
        figures[f"The variants compared against {words} (cf. paper Figs. 7-8)"] = plot_compare_runs(
            found.compare[against], report_dir / f"compare_{against}.png", title=f"vehicles, test split vs {words}")
    figures["Example frames: image with labels (red), truth (blue) and detections (yellow); range; range rate"] = \
        example_frames(dataset, settings.split, report_dir / "examples.png", detections=found.examples)
    figures["Label sizes, automatic against true (paper Fig. 9)"] = label_size_histogram(
        dataset, ("train", "val", "test"), report_dir / "label_sizes.png")
    drive = open_drive(out / "drive")
    figures["The drive's first seconds (rvd show): cameras A and B, truth (blue), detector (magenta), automatic "
            "labels (red), radar targets by range rate"] = write_preview(
        drive, report_dir / "drive_preview.gif", overlays=Overlays(drive, dataset=dataset)).path
    splits = dataset.manifest["splits"]
    run_settings = {
        "scenario": scenario.to_dict(), "scenario_file": Path(scenario.source).name if scenario.source else None,
        "seed": scenario.seed,
        "study": dataclasses.asdict(settings), "train_configs": found.configs,
        "dataset": {"splits": splits, "statistics": dataset.statistics, "settings": dataset.settings},
        "drive_meta": {k: v for k, v in drive.meta.items() if k != "scenario"},
    }
    notes = [f"Evaluated on the {settings.split} split ({splits.get(settings.split)} frames). "
             "AP is VOC2012 at IoU 0.5; size categories by box area: small < 0.25 %, medium < 2.5 %, "
             "large >= 2.5 % of the image.",
             "The truth is the tight box of each actor's visible pixels from the renderer's instance pass, "
             "cropped and scaled like the images: the simulation's counterpart of the paper's hand labels.",
             "To look at the whole drive, from the study's folder (the report's parent): `rvd show drive --out "
             "drive.mp4` writes the video; `rvd export drive --format mcap --out drive.mcap --dataset dataset` "
             "writes an MCAP file that Foxglove opens as it is (Open local file, or drop it on the window): "
             "the 3-D panel shows the cars, radar points and cameras together, the Image panel each camera with "
             "its boxes "
             "(docs/export.md)."]
    found.paired = paired_differences(dataset, settings.split, found.detections, found.category_ids,
                                      resamples=settings.ci_resamples, seed=settings.ci_seed)
    write_json_atomic(report_dir / "paired.json", found.paired, indent=2)
    paired_note = (f"Paired differences: both variants' detections on the same {splits.get(settings.split)} "
                   f"{settings.split} frames, resampled together (image-level bootstrap, {settings.ci_resamples} "
                   f"resamples, seed {settings.ci_seed}, 95 % percentile interval); a difference is established "
                   "only when its interval excludes zero (docs/evaluation.md).")
    return write_report(report_dir / "report.md", title=f"rvd study: {scenario.name}", settings=run_settings,
                        table_i=table_i, table_ii=found.table_ii, table_iii=found.table_iii, figures=figures,
                        notes=notes, paired=found.paired, paired_note=paired_note, intervals=intervals)


def _complete_before(out: Path) -> dict[str, bool]:
    """Which of the first stages' outputs are complete in ``out`` already (the run will reuse them)."""
    try:
        open_dataset(out / "dataset")
        dataset_done = True
    except DataError:
        dataset_done = False
    return {"simulate": is_complete_drive(out / "drive"), "label": dataset_done}


def _say_estimate(scenario: Scenario, settings: StudySettings, train_configs: dict[str, TrainConfig], out: Path,
                  record: SpeedRecord, reused: dict[str, bool], say: Callable[[str], None]) -> None:
    """Print how long the run will take (:mod:`harness.study_estimate`)."""
    estimate = estimate_study(scenario.name, scenario.duration_s, settings.train_key, train_configs, out, record,
                              drive_done=reused["simulate"], dataset_done=reused["label"], titles=VARIANT_TITLES)
    for line in estimate.lines():
        say(line)


def _record_speeds(record: SpeedRecord, scenario: Scenario, settings: StudySettings,
                   train_configs: dict[str, TrainConfig], seconds: dict[str, float], found: _Evaluations,
                   reused: dict[str, bool], iterations_before: dict[str, int]) -> None:
    """Keep this run's speeds for the next run's estimate: only stages that did their whole work here."""
    name, driven = scenario.name, scenario.duration_s
    for stage in ("simulate", "label"):
        if stage in seconds and not reused[stage]:
            record.put(stage_key(stage, name), seconds[stage] / driven, "second of driving")
    for fusion, (train_s, eval_s) in found.seconds.items():
        if iterations_before.get(fusion, 0) == 0:
            record.put(stage_key("train", config=settings.train_key, fusion=fusion),
                       train_s / train_configs[fusion].iterations, "iteration")
        record.put(stage_key("evaluate", name), eval_s / driven, "second of driving")
    if "report" in seconds:
        record.put(stage_key("report", name), seconds["report"], "run")


def run_study(scenario: Scenario, out: str | Path, settings: StudySettings | None = None, *, force: bool = False,
              progress: bool = True, say: Callable[[str], None] = _say, estimate: bool = True) -> StudyResult:
    """Run the study of ``scenario`` into ``out`` (the module docstring's stages, in order).

    ``estimate``: first say how long it will take, from the speeds earlier runs measured on this machine and
    training steps timed now (:mod:`harness.study_estimate`); every run keeps its stages' speeds for the next.
    """
    settings = settings or StudySettings()
    # Every training config is read before anything runs, so a bad one fails in a second, not after simulating.
    train_configs = {f: load_train_config(settings.train_config, fusion=f, iterations=settings.iterations,
                                          batch_size=settings.batch_size) for f in settings.variants}
    out = Path(out)
    if force and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    record, reused = SpeedRecord.load(), _complete_before(out)
    if estimate:
        _say_estimate(scenario, settings, train_configs, out, record, reused, say)
    iterations_before = {f: iterations_done(out / "runs" / f) for f in settings.variants}
    seconds: dict[str, float] = {}
    names = [f"simulate {scenario.name} ({scenario.duration_s:g} s, seed {scenario.seed})", "label",
             *(f"train and evaluate: {VARIANT_TITLES[f]}" for f in settings.variants), "report"]

    def timed(key: str, index: int, work: Callable[[], Any]) -> Any:
        say(f"[{index + 1}/{len(names)}] {names[index]}")
        t0 = time.perf_counter()
        result = work()
        seconds[key] = time.perf_counter() - t0
        return result

    drive_dir, dataset_dir = out / "drive", out / "dataset"
    timed("simulate", 0, lambda: simulate_stage(scenario, drive_dir, progress=progress, say=say))
    dataset, table_i, quality_files, table_i_ci = timed("label", 1, lambda: label_stage(
        drive_dir, dataset_dir, settings.split, say, settings))
    found = _Evaluations()
    for k, fusion in enumerate(settings.variants):
        timed(f"train+evaluate {fusion}", 2 + k, lambda f=fusion: train_evaluate_stage(
            f, train_configs[f], dataset_dir, out / "runs" / f, settings.split, found, progress=progress,
            settings=settings))
    intervals = {"table_i": table_i_ci, **found.intervals}
    report = timed("report", len(names) - 1,
                   lambda: report_stage(scenario, settings, out, dataset, table_i, quality_files, found, intervals))
    _record_speeds(record, scenario, settings, train_configs, seconds, found, reused, iterations_before)
    return StudyResult(out=out, report=report, table_i=table_i, table_ii=found.table_ii, table_iii=found.table_iii,
                       seconds=seconds, paired=found.paired, intervals=intervals,
                       frames=dict(dataset.manifest["splits"]))


def variants_from_text(text: str) -> Sequence[str]:
    """``"none,concat"`` -> ("none", "concat")."""
    return tuple(v.strip() for v in text.split(",") if v.strip())
