"""The whole study end to end (``rvd run``): simulate, label, train the variants, evaluate, report.

Stages, each writing into ``OUT`` and skipped when its output is already complete, so an
interrupted run is resumed by running the same command again (training resumes from its
last checkpoint)::

    OUT/drive/                 the simulated drive (rvd simulate)
    OUT/dataset/               the labelled dataset (rvd label)
    OUT/dataset/label_quality/ Table I (rvd label-quality)
    OUT/runs/<fusion>/         one training run per variant (rvd train), evaluated on the test
                               split against the automatic labels and the truth (rvd evaluate)
    OUT/report/report.md       the report (rvd.report)

This lives in the harness because it needs the simulator; every stage after the first is
``rvd``'s own code, run exactly as the commands run it.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rvd.errors import UserError

FUSIONS: tuple[str, ...] = ("none", "concat", "add")
VARIANT_TITLES = {"none": "RGB only", "concat": "RGB + radar, concatenation", "add": "RGB + radar, element-wise"}


@dataclass(frozen=True)
class StudySettings:
    """What ``rvd run`` does besides the scenario: the training config and the variants."""

    train_config: str = "cpu"
    variants: tuple[str, ...] = FUSIONS
    iterations: int | None = None
    split: str = "test"

    def __post_init__(self) -> None:
        unknown = [v for v in self.variants if v not in FUSIONS]
        if unknown or not self.variants:
            raise ValueError(f"variants: each must be one of {', '.join(FUSIONS)}, got {list(self.variants)}")
        if self.iterations is not None and self.iterations < 1:
            raise ValueError(f"iterations: must be >= 1, got {self.iterations}")


@dataclass(frozen=True)
class StudyResult:
    """Where everything went, and the numbers of the three tables."""

    out: Path
    report: Path
    table_i: dict[str, dict[str, float | None]]
    table_ii: dict[str, dict[str, dict[str, float | None]]]
    table_iii: dict[str, dict[str, dict[str, float | None]]]
    seconds: dict[str, float]


def _say(message: str) -> None:
    print(message, flush=True)


def _check_drive_matches(drive_dir: Path, scenario_dict: dict[str, Any]) -> bool:
    """Whether the complete drive in ``drive_dir`` was recorded from this very scenario (as run)."""
    from rvd.drive import is_complete_drive, open_drive

    if not is_complete_drive(drive_dir):
        return False
    meta = open_drive(drive_dir).meta
    if meta.get("scenario") != json.loads(json.dumps(scenario_dict)):
        raise UserError(f"{drive_dir}: holds a drive of another scenario or seed; use another --out or --force")
    return True


def run_study(scenario: Any, out: str | Path, settings: StudySettings | None = None, *, force: bool = False,
              progress: bool = True, say: Callable[[str], None] = _say) -> StudyResult:
    """Run the study of ``scenario`` (a :class:`sensors.scenario.Scenario`) into ``out``."""
    import shutil

    from rvd.dataset import open_dataset
    from rvd.errors import DataError
    from rvd.evaluation.run_scoring import predict_split, score_detections
    from rvd.labelling.pipeline import label_drives
    from rvd.labelling.quality import COMPARISONS, label_quality, write_quality
    from rvd.report import example_frames, label_size_histogram, write_report
    from rvd.training import train
    from rvd.training.config import load_train_config
    from sensors.recorder import record_drive

    settings = settings or StudySettings()
    # Every training config is read before anything runs, so a bad one fails in a second, not after simulating.
    train_configs = {f: load_train_config(settings.train_config, fusion=f, iterations=settings.iterations)
                     for f in settings.variants}
    out = Path(out)
    if force and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    seconds: dict[str, float] = {}
    n_stages = 3 + len(settings.variants)
    stage = 0

    def begin(name: str) -> float:
        nonlocal stage
        stage += 1
        say(f"[{stage}/{n_stages}] {name}")
        return time.perf_counter()

    # 1. simulate
    t0 = begin(f"simulate {scenario.name} ({scenario.duration_s:g} s, seed {scenario.seed})")
    drive_dir = out / "drive"
    if _check_drive_matches(drive_dir, scenario.to_dict()):
        say(f"      {drive_dir}: complete, reused")
    else:
        record_drive(scenario, drive_dir, force=False, progress=progress)
    seconds["simulate"] = time.perf_counter() - t0

    # 2. label (+ Table I)
    t0 = begin("label")
    dataset_dir = out / "dataset"
    try:
        dataset = open_dataset(dataset_dir)
        say(f"      {dataset_dir}: complete, reused")
    except DataError:
        label_drives([drive_dir], dataset_dir, force=dataset_dir.exists())
        dataset = open_dataset(dataset_dir)
    splits = dataset.manifest["splits"]
    say("      frames: " + ", ".join(f"{k} {v}" for k, v in splits.items()))
    quality = label_quality(dataset, settings.split)
    quality_files = write_quality(quality, dataset_dir / "label_quality")
    titles = {key: title for key, title, *_ in COMPARISONS}
    table_i = {titles[key]: {s: c.ap for s, c in quality.curves[key]["vehicle"].items()} for key in titles}
    seconds["label"] = time.perf_counter() - t0

    # 3. train and evaluate each variant
    table_ii: dict[str, dict[str, dict[str, float | None]]] = {}
    table_iii: dict[str, dict[str, dict[str, float | None]]] = {}
    figures: dict[str, Path] = {}
    configs: dict[str, Any] = {}
    detections_for_examples: list[dict[str, Any]] = []
    compare: dict[str, dict[str, dict[str, Any]]] = {"auto": {}, "truth": {}}
    for fusion in settings.variants:
        t0 = begin(f"train and evaluate: {VARIANT_TITLES[fusion]}")
        config = train_configs[fusion]
        configs[fusion] = dataclasses.asdict(config)
        run_dir = out / "runs" / fusion
        train(dataset_dir, run_dir, config, progress=progress)
        dets, cats = predict_split(run_dir, dataset_dir, settings.split)
        auto = score_detections(run_dir, dataset_dir, settings.split, "auto", dets, cats)
        truth = score_detections(run_dir, dataset_dir, settings.split, "truth", dets, cats)
        compare["auto"][VARIANT_TITLES[fusion]] = auto.curves["vehicle"]
        compare["truth"][VARIANT_TITLES[fusion]] = truth.curves["vehicle"]
        table_ii[VARIANT_TITLES[fusion]] = auto.table
        table_iii[VARIANT_TITLES[fusion]] = truth.table
        figures[f"PR curves, {VARIANT_TITLES[fusion]}, against the automatic labels"] = auto.out_dir / "pr.png"
        figures[f"PR curves, {VARIANT_TITLES[fusion]}, against the truth"] = truth.out_dir / "pr.png"
        if fusion == "concat" or not detections_for_examples:
            from rvd.evaluation.coco import results_to_json

            detections_for_examples = results_to_json(dets.image_ids, dets.category_ids, dets.boxes_xyxy_px,
                                                      dets.scores)
        seconds[f"train+evaluate {fusion}"] = time.perf_counter() - t0

    # 4. report
    t0 = begin("report")
    report_dir = out / "report"
    if "vehicle" in quality_files:
        figures = {"Label quality PR curves (Table I)": quality_files["vehicle"], **figures}
    from rvd.evaluation.plots import plot_compare_runs

    for against, words in (("auto", "the automatic labels"), ("truth", "the truth")):
        figures[f"The variants compared against {words} (cf. paper Figs. 7-8)"] = plot_compare_runs(
            compare[against], report_dir / f"compare_{against}.png", title=f"vehicles, test split vs {words}")
    figures["Example frames: image with labels (red), truth (blue) and detections (yellow); range; range rate"] = \
        example_frames(dataset, settings.split, report_dir / "examples.png", detections=detections_for_examples)
    figures["Label sizes, automatic against true (paper Fig. 9)"] = label_size_histogram(
        dataset, ("train", "val", "test"), report_dir / "label_sizes.png")
    run_settings = {
        "scenario": scenario.to_dict(), "scenario_file": scenario.source, "seed": scenario.seed,
        "study": dataclasses.asdict(settings), "train_configs": configs,
        "dataset": {"splits": splits, "statistics": dataset.statistics, "settings": dataset.settings},
        "drive_meta": {k: v for k, v in json.loads((drive_dir / "meta.json").read_text()).items()
                       if k != "scenario"},
    }
    notes = [f"Evaluated on the {settings.split} split ({splits.get(settings.split)} frames). "
             "AP is VOC2012 at IoU 0.5; size categories by box area: small < 0.25 %, medium < 2.5 %, "
             "large >= 2.5 % of the image.",
             "The truth is the tight box of each actor's visible pixels from the renderer's instance pass, "
             "cropped and scaled like the images: the simulation's counterpart of the paper's hand labels."]
    report = write_report(report_dir / "report.md", title=f"rvd study: {scenario.name}", settings=run_settings,
                          table_i=table_i, table_ii=table_ii, table_iii=table_iii, figures=figures, notes=notes)
    seconds["report"] = time.perf_counter() - t0
    return StudyResult(out=out, report=report, table_i=table_i, table_ii=table_ii, table_iii=table_iii,
                       seconds=seconds)


def variants_from_text(text: str) -> Sequence[str]:
    """``"none,concat"`` -> ("none", "concat")."""
    return tuple(v.strip() for v in text.split(",") if v.strip())
