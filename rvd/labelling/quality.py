"""Label quality, the paper's Table I and Fig. 6 (section VI-A), on drives with known truth.

Three comparisons, each as VOC2012 AP at IoU 0.5 overall and by size, with the one AP
implementation of :mod:`rvd.evaluation.ap`:

(a) the wide camera's detections alone against the truth (paper: 0.118);
(b) the combined detections against the truth (paper: 0.360);
(c) the wide camera's detections against the combined labels (paper: 0.275 on the
    hand-labelled frames, 0.308 on the whole test set); here every frame has truth, so (c)
    runs on the same frames as (a) and (b).

As in the paper, the detector's own scores P(O) P(C|O) rank the detections for the
precision-recall curves: (a) and (c) use all of A's detections, (b) the combined detections
before the score threshold (``detections/{split}_*.json``); the "truth" of (c) is the
dataset's labels (after the threshold). The truth (``truth/{split}.json``) is the tight box
of each actor's visible pixels, cropped and scaled like the images.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rvd.atomic import read_json, write_json_atomic
from rvd.dataset import SPLITS, Dataset
from rvd.errors import DataError
from rvd.evaluation.ap import SIZE_CATEGORIES, PRCurve, pr_curves_coco, size_category_masks
from rvd.evaluation.bootstrap import DEFAULT_RESAMPLES, Estimate, bootstrap_coco
from rvd.evaluation.coco import parse_results, parse_truth
from rvd.evaluation.plots import save_figure_png

#: (key, title, reference, detections) per row of Table I.
COMPARISONS: tuple[tuple[str, str, str, str], ...] = (
    ("wide_vs_truth", "(a) wide-angle detections vs truth", "truth", "wide"),
    ("combined_vs_truth", "(b) combined detections vs truth", "truth", "combined"),
    ("wide_vs_combined", "(c) wide-angle detections vs combined labels", "labels", "wide"),
)
PAPER_TABLE_I: dict[str, float] = {"wide_vs_truth": 0.118, "combined_vs_truth": 0.360, "wide_vs_combined": 0.308}


@dataclass(frozen=True)
class QualityResult:
    """AP tables and curves: ``curves[row][class name][size] -> PRCurve``."""

    split: str
    n_images: int
    curves: dict[str, dict[str, dict[str, PRCurve]]]

    def ap(self, row: str, class_name: str = "vehicle", size: str = "all") -> float | None:
        return self.curves[row][class_name][size].ap

    def to_json(self) -> dict[str, Any]:
        rows = {}
        for key, title, ref, det in COMPARISONS:
            rows[key] = {
                "title": title, "reference": ref, "detections": det,
                "ap": {c: {s: cv[s].ap for s in SIZE_CATEGORIES} for c, cv in self.curves[key].items()},
                "n_reference": {c: {s: cv[s].n_truth for s in SIZE_CATEGORIES} for c, cv in self.curves[key].items()},
                "n_tp": {c: {s: cv[s].n_tp for s in SIZE_CATEGORIES} for c, cv in self.curves[key].items()},
                "n_fp": {c: {s: cv[s].n_fp for s in SIZE_CATEGORIES} for c, cv in self.curves[key].items()},
            }
        return {"split": self.split, "n_images": self.n_images, "iou_threshold": 0.5,
                "ap_definition": "VOC2012 (rvd.evaluation.ap)", "paper_table_i_all": PAPER_TABLE_I, "rows": rows}


def _load(path: Path) -> Any:
    return read_json(path, what="was the dataset written by `rvd label`?")


def _merge_coco(parts: list[dict[str, Any]]) -> dict[str, Any]:
    out = {"images": [], "annotations": [], "categories": parts[0]["categories"]}
    next_id = 1
    for p in parts:
        out["images"] += p["images"]
        for a in p["annotations"]:
            out["annotations"].append({**a, "id": next_id})
            next_id += 1
    return out


def _references_and_detections(dataset: Dataset, split: str
                               ) -> tuple[dict[str, dict[str, Any]], dict[str, list[dict[str, Any]]]]:
    """Table I's references (COCO "truth" and "labels") and detections ("wide", "combined") on ``split``."""
    splits = list(SPLITS) if split == "all" else [split]
    if split != "all" and split not in SPLITS:
        raise DataError(f"{dataset.path}: split: must be one of {', '.join(SPLITS)} or all, got {split!r}")
    refs = {
        "truth": _merge_coco([_load(dataset.truth_path(s)) for s in splits]),
        "labels": _merge_coco([_load(dataset.labels_path(s)) for s in splits]),
    }
    dets = {k: [r for s in splits for r in _load(dataset.detections_path(s, k))] for k in ("wide", "combined")}
    return refs, dets


def label_quality_intervals(dataset: Dataset, split: str = "test", *, resamples: int = DEFAULT_RESAMPLES,
                            seed: int = 0) -> dict[str, dict[str, dict[str, Estimate]]]:
    """Table I's AP with its 95 % image-bootstrap interval: ``{row key: {class name: {size: Estimate}}}``.

    Every row resamples the same images (``resamples``, ``seed``; :mod:`rvd.evaluation.bootstrap`). A row
    with no reference boxes or no detections has no interval (left out).
    """
    refs, dets = _references_and_detections(dataset, split)
    out: dict[str, dict[str, dict[str, Estimate]]] = {}
    for key, _, ref, det in COMPARISONS:
        if refs[ref]["annotations"] and dets[det]:
            truth = parse_truth(refs[ref], source=f"{dataset.path} {split} {ref}")
            results = parse_results(dets[det], source=f"{dataset.path} {split} {det}")
            out[key] = bootstrap_coco(truth, results, resamples=resamples, seed=seed)
    return out


def label_quality(dataset: Dataset, split: str = "test") -> QualityResult:
    """Table I on ``split`` (train, val, test, or "all" for the three together)."""
    splits = list(SPLITS) if split == "all" else [split]
    refs, dets = _references_and_detections(dataset, split)
    if not refs["truth"]["annotations"] and not refs["labels"]["annotations"]:
        raise DataError(f"{dataset.truth_path(splits[0])}: no truth and no labels in split {split}: nothing to "
                        "measure (label quality needs drives recorded with truth/)")
    curves = {key: _curves(refs[ref], dets[det]) for key, _, ref, det in COMPARISONS}
    return QualityResult(split, len(refs["truth"]["images"]), curves)


def _curves(reference: dict[str, Any], results: list[dict[str, Any]]) -> dict[str, dict[str, PRCurve]]:
    """:func:`pr_curves_coco`, with the empty cases answered directly (no reference: AP None;
    no detections: AP 0), which the COCO parser does not accept."""
    if reference["annotations"] and results:
        return pr_curves_coco(reference, results)
    n_ref: dict[int, dict[str, int]] = {}
    if reference["annotations"]:

        for c in reference["categories"]:
            anns = [a for a in reference["annotations"] if a["category_id"] == c["id"]]
            size = {im["id"]: im["width"] * im["height"] for im in reference["images"]}
            masks = size_category_masks([a["bbox"][2] * a["bbox"][3] / size[a["image_id"]] for a in anns])
            n_ref[c["id"]] = {k: int(m.sum()) for k, m in masks.items()}
    empty = np.zeros(0)
    out: dict[str, dict[str, PRCurve]] = {}
    for c in reference["categories"]:
        counts = n_ref.get(c["id"], dict.fromkeys(SIZE_CATEGORIES, 0))
        n_fp = sum(1 for r in results if r["category_id"] == c["id"])  # no reference: every detection is an FP
        out[c["name"]] = {s: PRCurve(empty, empty, empty, counts[s], 0, n_fp if s == "all" else 0,
                                     0.0 if counts[s] else None) for s in SIZE_CATEGORIES}
    return out


def format_quality(result: QualityResult, class_names: tuple[str, ...] | None = None) -> str:
    """Table I as text: one row per comparison and class, AP overall and by size."""
    names = class_names or tuple(next(iter(result.curves.values())).keys())
    lines = [f"Label quality (paper Table I), split {result.split}, {result.n_images} images, VOC2012 AP @ IoU 0.5"]
    head = f"{'comparison':<48}{'class':<20}" + "".join(f"{s:>8}" for s in SIZE_CATEGORIES) + f"{'paper':>8}"
    lines.append(head)
    for key, title, _, _ in COMPARISONS:
        for name in names:
            cv = result.curves[key].get(name)
            if cv is None:
                continue
            cells = "".join("       -" if cv[s].ap is None else f"{cv[s].ap:8.3f}" for s in SIZE_CATEGORIES)
            paper = f"{PAPER_TABLE_I[key]:8.3f}" if name == "vehicle" else ""
            lines.append(f"{title:<48}{name:<20}{cells}{paper}")
    lines.append("reference counts (vehicle): " + ", ".join(
        f"{key} {result.curves[key]['vehicle']['all'].n_truth}" for key, *_ in COMPARISONS
        if "vehicle" in result.curves[key]))
    return "\n".join(lines)


def plot_quality(result: QualityResult, path: str | Path, class_name: str = "vehicle") -> Path:
    """Fig. 6: one panel per comparison, a precision-recall curve per size category (PNG)."""
    # matplotlib loads only when a figure is drawn (a heavy import).
    import matplotlib

    matplotlib.use("Agg")
    # matplotlib loads only when a figure is drawn (a heavy import).
    import matplotlib.pyplot as plt

    colours = {"all": "black", "small": "tab:red", "medium": "tab:orange", "large": "tab:blue"}
    fig, axes = plt.subplots(1, len(COMPARISONS), figsize=(4.2 * len(COMPARISONS), 4.2), squeeze=False)
    for ax, (key, title, _, _) in zip(axes[0], COMPARISONS, strict=True):
        cv: Mapping[str, PRCurve] = result.curves[key].get(class_name, {})
        for size in SIZE_CATEGORIES:
            c = cv.get(size)
            if c is None or c.ap is None:
                continue
            ax.plot(c.recall, c.precision, color=colours[size], label=f"{size} AP {c.ap:.3f} (n={c.n_truth})")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(loc="lower left", fontsize=7)
        else:
            ax.text(0.5, 0.5, "no reference boxes", ha="center", va="center", transform=ax.transAxes)
    fig.suptitle(f"Label quality, {class_name}, split {result.split}", fontsize=10)
    fig.tight_layout()
    p = save_figure_png(fig, path, dpi=110)
    plt.close(fig)
    return p


def write_quality(result: QualityResult, out_dir: str | Path) -> dict[str, Path]:
    """Write ``label_quality.json`` and a PNG per class with reference boxes into ``out_dir``."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    paths = {"json": write_json_atomic(d / "label_quality.json", result.to_json(), indent=2)}
    names = sorted({c for row in result.curves.values() for c in row})
    for name in names:
        if any(result.curves[k].get(name, {}).get("all") and result.curves[k][name]["all"].n_truth
               for k, *_ in COMPARISONS):
            paths[name] = plot_quality(result, d / f"label_quality_{name}.png", name)
    return paths
