"""Score a trained run on a dataset split: predict once, then score against labels or truth.

``rvd evaluate RUN DATASET`` and the end-to-end study (``rvd run``) both use this, so a
run's numbers are the same whichever way it is evaluated. Files written under the run, filed by the
dataset's identity ``<DS>`` = ``<dataset folder name>-<first 12 hex digits of the sha256 of its
manifest.json>`` (:func:`eval_dir`), so that evaluating one run on two datasets keeps both, and a
dataset labelled again (another manifest) does not mix with the results of the one before::

    RUN/eval/<DS>/dataset.json                     which dataset: its path, name and manifest sha256
    RUN/eval/<DS>/<split>/detections.json          COCO results of the model on the split
    RUN/eval/<DS>/<split>-<against>/ap.json        {"<class>": {"all", "small", "medium", "large"}}
    RUN/eval/<DS>/<split>-<against>/curves.json    the PR curves behind it
    RUN/eval/<DS>/<split>-<against>/pr.png         PR curves per size category
    RUN/eval/<DS>/<split>-<against>/ci.json        with ``rvd evaluate --ci``: the AP table with its
                                                   bootstrap intervals (rvd.evaluation.bootstrap)
    RUN/eval/<DS>/.lock                            held by the evaluation writing here (:func:`evaluation_lock`)
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from rvd.atomic import write_json_atomic
from rvd.dataset import open_dataset
from rvd.errors import DataError
from rvd.evaluation.ap import PRCurve, ap_table, evaluate_arrays
from rvd.evaluation.bootstrap import DEFAULT_RESAMPLES, Estimate, bootstrap_coco, with_intervals
from rvd.evaluation.coco import CocoDetections, load_truth, results_to_json
from rvd.evaluation.plots import plot_pr_curves
from rvd.evaluation.predict import predict_source
from rvd.locks import folder_lock, running_command
from rvd.manifest import MANIFEST
from rvd.training import FrameSource, load_trained_model, resolve_device

Against = Literal["auto", "truth"]


@dataclass(frozen=True)
class RunScore:
    """The AP table and PR curves of one run against one reference, and where they were written."""

    table: dict[str, dict[str, float | None]]
    curves: dict[str, dict[str, PRCurve]]
    out_dir: Path


@dataclass(frozen=True)
class RunIntervals:
    """AP with bootstrap intervals of one run against one reference: estimates, the JSON table, images."""

    estimates: dict[str, dict[str, Estimate]]
    table: dict[str, dict[str, object]]
    n_images: int
    path: Path


def _identity(dataset_path: str | Path) -> tuple[Path, str]:
    """The dataset's folder (resolved) and the sha256 of its manifest; it is opened (checked) first."""
    ds = open_dataset(dataset_path)
    return Path(ds.path).resolve(), hashlib.sha256((ds.path / MANIFEST).read_bytes()).hexdigest()


def dataset_key(dataset_path: str | Path) -> str:
    """The dataset's identity in a run's ``eval/`` folder: ``<folder name>-<12 hex of its manifest's sha256>``.

    The dataset is opened (checked against its manifest) first, so a missing or incomplete one is refused."""
    path, digest = _identity(dataset_path)
    return f"{path.name}-{digest[:12]}"


def eval_dir(run_dir: str | Path, dataset_path: str | Path, root: str | Path | None = None) -> Path:
    """``ROOT/<DS>``: where the results of ``run_dir`` on the dataset at ``dataset_path`` are written; ``root``
    defaults to ``RUN/eval`` (the study's own runs: ``rvd run`` made them); ``rvd evaluate`` passes its
    ``--out`` and never writes into the run it scores."""
    return (Path(run_dir) / "eval" if root is None else Path(root)) / dataset_key(dataset_path)


@contextlib.contextmanager
def evaluation_lock(run_dir: str | Path, dataset_path: str | Path, root: str | Path | None = None) -> Iterator[Path]:
    """Hold ``ROOT/<DS>/.lock`` (:func:`rvd.locks.folder_lock`, ``ROOT`` as :func:`eval_dir`) and write
    ``dataset.json`` there (the dataset's name and manifest sha256, and its path relative to that folder: no
    absolute path); yields the folder. A second evaluation of the same run on the same dataset into the same
    folder is refused, naming this one's pid."""
    path, digest = _identity(dataset_path)
    out = (Path(run_dir) / "eval" if root is None else Path(root)) / f"{path.name}-{digest[:12]}"
    with folder_lock(out, running_command("evaluate")):
        rel = os.path.relpath(path, Path(out).resolve())
        write_json_atomic(out / "dataset.json", {"path": rel, "name": path.name, "manifest_sha256": digest},
                          indent=2)
        yield out


def check_run_fits(run_dir: str | Path, dataset_path: str | Path, split: str | None = None) -> list[str]:
    """Refuse (one :class:`DataError` line naming both) a dataset the run was not trained for: another image
    size, classes the run's model predicts that the dataset does not have, another radar encoding. Returns
    warnings (an empty split). The run is opened first, so a missing run is refused before anything is made."""
    from rvd.training.loop import radar_encoding, read_run

    info = read_run(run_dir)
    ds = open_dataset(dataset_path)
    trained = info.dataset
    where = f"{run_dir} on {dataset_path}"
    if trained.get("image_size") and trained["image_size"] != ds.manifest.get("image_size"):
        size, got = trained["image_size"], ds.manifest.get("image_size", {})
        raise DataError(f"{where}: image_size: the run was trained on {size.get('width_px')}x{size.get('height_px')} "
                        f"images, the dataset's are {got.get('width_px')}x{got.get('height_px')}")
    ids = {int(c["id"]): c["name"] for c in ds.classes}
    names = {int(c["id"]): c["name"] for c in trained.get("classes") or []}
    for cid in info.category_ids:
        if cid not in ids or (names and names.get(cid) != ids[cid]):
            raise DataError(f"{where}: classes: the run predicts category {cid} ({names.get(cid, '?')}), which the "
                            f"dataset does not have as such ({', '.join(f'{k} = {v}' for k, v in ids.items())})")
    enc = trained.get("radar_encoding")
    if enc is not None and enc != radar_encoding(ds.settings):
        mine = radar_encoding(ds.settings)
        key = next(k for k in enc if enc.get(k) != mine.get(k))
        raise DataError(f"{where}: radar_encoding.{key}: the run was trained on {enc.get(key)!r}, the dataset has "
                        f"{mine.get(key)!r}")
    warnings = []
    if split is not None and not ds.manifest["splits"].get(split):
        warnings.append(f"{dataset_path}: split {split} is empty: nothing to score")
    return warnings


def _reference(dataset_path: str | Path, split: str, against: Against) -> Path:
    ds = open_dataset(dataset_path)
    return ds.labels_path(split) if against == "auto" else ds.truth_path(split)


def predict_split(run_dir: str | Path, dataset_path: str | Path, split: str, *, batch_size: int = 16,
                  num_workers: int = 0, progress: bool = False, root: str | Path | None = None
                  ) -> tuple[CocoDetections, Sequence[int]]:
    """Run the trained model over ``split``; write and return its detections (and its category ids)."""
    device = resolve_device("auto")
    model, info = load_trained_model(run_dir, device=device)
    source = FrameSource.from_split(open_dataset(dataset_path).split(split), info.category_ids)
    dets = predict_source(model, source, info.normalisation, info.category_ids, batch_size=batch_size,
                          num_workers=num_workers, device=device, progress=progress)
    write_json_atomic(eval_dir(run_dir, dataset_path, root) / split / "detections.json",
                      results_to_json(dets.image_ids, dets.category_ids, dets.boxes_xyxy_px, dets.scores))
    return dets, info.category_ids


def score_detections(run_dir: str | Path, dataset_path: str | Path, split: str, against: Against,
                     detections: CocoDetections, category_ids: Sequence[int], root: str | Path | None = None
                     ) -> RunScore:
    """Score ``detections`` against the split's automatic labels or its truth; write ap/curves/pr.png."""
    truth_path = _reference(dataset_path, split, against)
    truth = load_truth(truth_path)
    try:
        by_id = evaluate_arrays(truth, detections, category_ids=category_ids)
    except ValueError as exc:
        raise DataError(f"{truth_path}: {exc}") from None
    curves = {truth.categories.get(c, str(c)): v for c, v in by_id.items()}
    table = ap_table(curves)
    out_dir = eval_dir(run_dir, dataset_path, root) / f"{split}-{against}"
    write_json_atomic(out_dir / "ap.json", table, indent=2)
    write_json_atomic(out_dir / "curves.json",
                      {name: {size: c.to_json() for size, c in by_size.items()} for name, by_size in curves.items()})
    for name, by_size in curves.items():
        plot_pr_curves(by_size, out_dir / ("pr.png" if len(curves) == 1 else f"pr_{name}.png"),
                       title=f"{Path(run_dir).name}: {name}, {split} vs {against}")
    return RunScore(table, curves, out_dir)



def interval_detections(run_dir: str | Path, dataset_path: str | Path, split: str, against: Against,
                        detections: CocoDetections, category_ids: Sequence[int], *,
                        resamples: int = DEFAULT_RESAMPLES, seed: int = 0, root: str | Path | None = None
                        ) -> RunIntervals:
    """AP by size with its 95 % image-bootstrap interval; writes ``RUN/eval/<DS>/<split>-<against>/ci.json``."""
    truth_path = _reference(dataset_path, split, against)
    truth = load_truth(truth_path)
    try:
        by_id = evaluate_arrays(truth, detections, category_ids=category_ids)
        estimates = bootstrap_coco(truth, detections, category_ids=category_ids, resamples=resamples, seed=seed)
    except ValueError as exc:
        raise DataError(f"{truth_path}: {exc}") from None
    table = ap_table({truth.categories.get(c, str(c)): v for c, v in by_id.items()})
    n_images = len(truth.image_ids)
    out = with_intervals(table, estimates, n_images=n_images, resamples=resamples, seed=seed)
    path = write_json_atomic(eval_dir(run_dir, dataset_path, root) / f"{split}-{against}" / "ci.json", out, indent=2)
    return RunIntervals(estimates, out, n_images, Path(path))
