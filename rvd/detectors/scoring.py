"""Score systems on a dataset against its truth: binned metrics, intervals, paired differences, leakage.

What ``rvd stress`` does for each level and ``rvd evaluate DATASET --binned`` does for one dataset, for
every system alike (:mod:`rvd.detectors.systems`): each system's COCO results on the splits scored,
against the truth of those frames, by :func:`rvd.evaluation.binned.binned_metrics` (AP and recall at a
fixed precision per class, by distance and by box height, each with its 95 % image-level bootstrap
interval), and for each pair asked for, AP(a) - AP(b) by distance with the interval of the difference
(the same resamples for both).

A detection that matches no truth box is put in the distance bin of a pinhole estimate from its box
height (:func:`rvd.evaluation.binned.distance_from_height_m`: camera A's vertical focal length in dataset
pixels, as labelling recorded it in the dataset, and the class's nominal height, 1.5 m for vehicles and
1.7 m for pedestrians and cyclists).

**Leakage.** A system whose training saw drives of the same traffic as the scored frames (the same
scenario and seed: the overrides of a stress level change the look or the sensors, not the traffic) is
flagged: :func:`leakage` lists the shared (scenario, seed) pairs.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rvd.dataset import SPLITS, Dataset
from rvd.detectors.systems import System
from rvd.errors import DataError
from rvd.evaluation.binned import (
    DISTANCE_EDGES_M,
    HEIGHT_EDGES_PX,
    Binning,
    binned_metrics,
    binned_paired_differences,
    tables_from_coco,
)

#: Nominal heights (m) by dataset class id, for the distance of a detection that matches no truth box.
NOMINAL_HEIGHT_M = {1: 1.5, 2: 1.7}


@dataclass(frozen=True)
class MetricSettings:
    """How the binned metrics are computed: recall is read at ``precision``; ``resamples`` bootstrap
    resamples over images (0: no intervals) from ``seed``; the bin edges (m, px)."""

    precision: float = 0.5
    resamples: int = 500
    seed: int = 0
    distance_edges_m: tuple[float, ...] = tuple(DISTANCE_EDGES_M)
    height_edges_px: tuple[float, ...] = tuple(HEIGHT_EDGES_PX)

    def binnings(self) -> tuple[Binning, Binning]:
        return Binning("depth_m", self.distance_edges_m, "m"), Binning("height_px", self.height_edges_px, "px")

    def to_json(self) -> dict[str, Any]:
        return {"precision": self.precision, "resamples": self.resamples, "seed": self.seed}


def dataset_truth(ds: Dataset, splits: Sequence[str] = SPLITS) -> dict[str, Any]:
    """The truth of ``splits`` of a dataset as one COCO dict (image ids are unique across splits)."""
    images, annotations, categories = [], [], None
    for split in splits:
        if not ds.manifest["splits"].get(split):
            continue
        coco = json.loads(ds.truth_path(split).read_text())
        images += coco["images"]
        annotations += coco["annotations"]
        categories = coco["categories"]
    if categories is None:
        raise DataError(f"{ds.path}: no frames with truth in {', '.join(splits)}")
    return {"images": images, "annotations": annotations, "categories": categories}


def focal_px(ds: Dataset) -> float:
    """Camera A's vertical focal length in the dataset's pixels: as labelling recorded it, or (an older
    dataset) from its first drive's calibration."""
    f = ds.camera_a_focal_px()
    if f is None:
        from rvd.drive import open_drive

        f = (0.0, float(open_drive(ds.drive_path(0)).rig.camera_a.K[1, 1]))
    return float(f[1]) / float(ds.settings.get("downscale_factor", 1))


def traffic_of(ds: Dataset) -> list[dict[str, Any]]:
    """The traffic identities of the dataset's drives: ``{"scenario", "seed"}`` each, sorted, unique."""
    seen = {(str(d.get("scenario")), d.get("seed")) for d in ds.manifest.get("drives", [])}
    return [{"scenario": s, "seed": k} for s, k in sorted(seen, key=lambda x: (x[0], str(x[1])))]


def leakage(ds: Dataset, system: System) -> dict[str, Any]:
    """Whether ``system`` was trained on the traffic of the dataset's frames (module docstring).

    ``{"known": bool, "shared": [{"scenario", "seed"}, ...]}``; ``known`` False when the system does not say
    what it was trained on."""
    trained = system.trained_on()
    if trained is None:
        return {"known": False, "shared": []}
    mine = {(t["scenario"], t["seed"]) for t in traffic_of(ds)}
    theirs = {(str(t.get("scenario")), t.get("seed")) for t in trained}
    shared = sorted(mine & theirs, key=lambda x: (x[0], str(x[1])))
    return {"known": True, "shared": [{"scenario": s, "seed": k} for s, k in shared]}


def score_dataset(ds: Dataset, systems: Sequence[System], metrics: MetricSettings, *,
                  splits: Sequence[str] = SPLITS, compare: Sequence[tuple[str, str]] = (), level: int = 0,
                  work_dir: Path | None = None, results_out: dict[str, list[dict[str, Any]]] | None = None
                  ) -> dict[str, Any]:
    """Every system's binned metrics on ``splits`` of ``ds`` and the paired differences ``compare`` asks for.

    ``compare`` lists (a, b) pairs of system names: AP(a) - AP(b) by distance, under ``"differences"`` as
    ``{"a - b": {class: {"all": ..., "bins": [...]}}}``. ``level`` is passed to systems whose files are
    per level; ``work_dir`` holds a command's temporary inputs. ``results_out``, when given, receives each
    system's COCO results. Returns ``{"systems": {name: BinnedMetrics JSON}, "differences": ...,
    "leakage": {name: ...}, "n_images": int}``."""
    truth = dataset_truth(ds, splits)
    f = focal_px(ds)
    out: dict[str, Any] = {}
    tables = {}
    leaks = {}
    gt = n_images = names = None
    for system in systems:
        results = system.results(ds, splits, level=level, work_dir=work_dir)
        if results_out is not None:
            results_out[system.name] = results
        height = np.array([r["bbox"][3] for r in results], dtype=np.float64)
        nominal = np.array([NOMINAL_HEIGHT_M.get(int(r["category_id"]), 1.5) for r in results], dtype=np.float64)
        depth = f * nominal / np.maximum(height, 1e-9)
        gt, det, n_images, names = tables_from_coco(truth, results, det_attributes={"depth_m": depth})
        tables[system.name] = det
        out[system.name] = binned_metrics(
            gt, det, n_images=n_images, binnings=metrics.binnings(), precision_level=metrics.precision,
            class_names=names, resamples=metrics.resamples, seed=metrics.seed).to_json()
        leaks[system.name] = leakage(ds, system)
    differences = {}
    for a, b in compare:
        differences[f"{a} - {b}"] = binned_paired_differences(
            gt, tables[a], tables[b], n_images=n_images, binning=metrics.binnings()[0], class_names=names,
            resamples=max(metrics.resamples, 1), seed=metrics.seed)
    return {"systems": out, "differences": differences, "leakage": leaks,
            "n_images": int(n_images) if n_images is not None else 0}


def results_identical(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    """Whether two systems' metrics are the same in every cell (JSON equality)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
