"""The study's report: the paper's tables and figures, reproduced on a run's own numbers.

:func:`write_report` writes one Markdown file with

* Table I, label quality (paper VI-A): AP of the wide-only detections and of the combined
  labels against the truth, and of the wide-only detections against the combined labels;
* Table II, each trained variant against the automatic test labels, AP by size (paper VI-B);
* Table III, each variant against the truth, the simulation's counterpart of the paper's
  hand-labelled set (paper VI-C);
* the precision-recall figures, example frames like the paper's Fig. 4 (image with boxes,
  then the range and range-rate channels coloured for viewing) and the histogram of label
  sizes, automatic against true (the paper's Fig. 9);
* the paired differences of each radar variant against RGB only ("all" and "small"), with their
  bootstrap intervals over the test images and whether each is established;
* the settings and seeds the run used.

Every number comes from the arguments: nothing here is computed from constants.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rvd.atomic import read_json, write_bytes_atomic, write_text_atomic
from rvd.dataset import RANGE_RATE_ZERO_VALUE, Dataset
from rvd.drive import png_bytes
from rvd.evaluation.plots import save_figure_png

APTable = Mapping[str, Mapping[str, float | None]]
SIZES: tuple[str, ...] = ("all", "small", "medium", "large")

#: The paper's own figures, printed beside ours for orientation (Tables I-III).
PAPER_TABLE_I = {"wide vs truth": 0.118, "combined vs truth": 0.360, "wide vs combined": 0.308}
PAPER_TABLE_II = {"none": {"all": 0.460, "small": 0.287, "medium": 0.588, "large": 0.816},
                  "concat": {"all": 0.506, "small": 0.346, "medium": 0.644, "large": 0.833},
                  "add": {"all": 0.461, "small": 0.327, "medium": 0.599, "large": 0.723}}
PAPER_TABLE_III = {"none": {"all": 0.263, "small": 0.178, "medium": 0.541, "large": 0.526},
                   "concat": {"all": 0.265, "small": 0.170, "medium": 0.558, "large": 0.542},
                   "add": {"all": 0.279, "small": 0.188, "medium": 0.577, "large": 0.544}}


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def _cell(value: float | None, interval: Sequence[float] | None) -> str:
    return _fmt(value) if interval is None or value is None else f"{value:.3f} [{interval[0]:.3f}, {interval[1]:.3f}]"


def ap_markdown_table(rows: APTable, *, first_column: str = "",
                      intervals: Mapping[str, Mapping[str, Sequence[float] | None]] | None = None) -> str:
    """A Markdown table: one row per entry of ``rows``, columns all/small/medium/large.

    ``intervals`` (row -> size -> [lo, hi]): each cell with its 95 % interval beside it, ``0.452 [0.381, 0.520]``.
    """
    lines = [f"| {first_column} | " + " | ".join(SIZES) + " |", "|---|" + "---:|" * len(SIZES)]
    for name, aps in rows.items():
        ci = (intervals or {}).get(name, {})
        lines.append(f"| {name} | " + " | ".join(_cell(aps.get(s), ci.get(s)) for s in SIZES) + " |")
    return "\n".join(lines)


def _signed(value: float | None) -> str:
    return "n/a" if value is None else f"{value:+.3f}"


def _interval(ci: Sequence[float] | None) -> str:
    return "n/a" if ci is None else f"[{ci[0]:+.3f}, {ci[1]:+.3f}]"


AGAINST_WORDS = {"auto": "automatic labels", "truth": "truth"}


def paired_markdown(paired: Mapping[str, Any]) -> str:
    """The paired differences (``harness.study.paired_differences``' JSON) as a Markdown table and sentences.

    One row per pair, reference, class and size: a - b on the data, the bootstrap interval of
    the difference, the resamples that had a value, and the finding in words; then one
    sentence per pair and reference on small objects, the paper's headline.
    """
    if not paired:
        return "No pair to compare: RGB only and a radar variant are both needed."
    lines = ["| comparison | against | class | size | difference | 95 % interval | resamples | finding |",
             "|---|---|---|---|---:|---:|---:|---|"]
    sentences = []
    for pair, by_ref in paired.items():
        for against, by_class in by_ref.items():
            for cls, by_size in by_class.items():
                for size, d in by_size.items():
                    lines.append(f"| {pair} | {AGAINST_WORDS.get(against, against)} | {cls} | {size} | "
                                 f"{_signed(d['difference'])} | {_interval(d['ci'])} | "
                                 f"{d['n_defined']}/{d['resamples']} | {d['verdict']} |")
                d = by_size.get("small")
                if d is not None:
                    words = AGAINST_WORDS.get(against, against)
                    sentences.append(f"- {pair}, {cls}, small objects, against the {words}: "
                                     f"{_signed(d['difference'])}, 95 % interval {_interval(d['ci'])}: the difference "
                                     f"is {d['verdict']}.")
    return "\n".join(lines) + ("\n\n" + "\n".join(sentences) if sentences else "")


def colour_radar_channels(radar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range and range-rate channels (H, W, 2) uint8 as RGB images for viewing.

    Range: a colour map over the pixels that hold a target, black elsewhere. Range rate:
    grey at 127 (0 m/s after ego-motion), red for receding, blue for approaching targets.
    """

    rng, rate = radar[..., 0], radar[..., 1].astype(np.int16)
    has_target = rng > 0
    range_rgb = cv2.applyColorMap(rng, cv2.COLORMAP_TURBO)[..., ::-1].copy()
    range_rgb[~has_target] = 0
    dev = np.clip((rate - RANGE_RATE_ZERO_VALUE) * 4, -127, 127)
    rate_rgb = np.zeros((*rate.shape, 3), np.uint8)
    rate_rgb[..., 0] = np.clip(128 + dev, 0, 255)
    rate_rgb[..., 1] = 128 - np.abs(dev)
    rate_rgb[..., 2] = np.clip(128 - dev, 0, 255)
    rate_rgb[~has_target] = 0
    return range_rgb, rate_rgb


def _draw_boxes(image: np.ndarray, boxes_xyxy: np.ndarray, colour: tuple[int, int, int]) -> np.ndarray:

    out = image.copy()
    for x1, y1, x2, y2 in np.asarray(boxes_xyxy).reshape(-1, 4):
        cv2.rectangle(out, (int(np.floor(x1)), int(np.floor(y1))), (int(np.ceil(x2)) - 1, int(np.ceil(y2)) - 1),
                      colour, 1)
    return out


def _truth_boxes_by_image(truth: Mapping[str, Any], category_id: int) -> dict[int, np.ndarray]:
    out: dict[int, list[list[float]]] = {}
    for a in truth.get("annotations", []):
        if a["category_id"] == category_id:
            x, y, w, h = a["bbox"]
            out.setdefault(int(a["image_id"]), []).append([x, y, x + w, y + h])
    return {k: np.array(v) for k, v in out.items()}


def example_frames(dataset: Dataset, split: str, path: Path, *, n: int = 3, category_id: int = 1,
                   detections: Sequence[Mapping[str, Any]] | None = None) -> Path:
    """The paper's Fig. 4: per example, the image with boxes, then range and range rate.

    Automatic labels are drawn in red, truth in blue, a model's detections (score >= 0.5)
    in yellow. The examples are the ``n`` frames of ``split`` with the most truth boxes.
    """

    s = dataset.split(split)
    truth = read_json(dataset.truth_path(split))
    truth_by_image = _truth_boxes_by_image(truth, category_id)
    det_by_image: dict[int, list[list[float]]] = {}
    for d in detections or []:
        if d["category_id"] == category_id and d["score"] >= 0.5:
            x, y, w, h = d["bbox"]
            det_by_image.setdefault(int(d["image_id"]), []).append([x, y, x + w, y + h])
    counts = np.array([len(truth_by_image.get(int(i), ())) for i in s.image_ids])
    order = np.argsort(-counts, kind="stable")[:n]
    tiles = []
    for i in sorted(int(k) for k in order):
        image_id = int(s.image_ids[i])
        img = np.ascontiguousarray(s.rgb[i])
        img = _draw_boxes(img, truth_by_image.get(image_id, np.zeros((0, 4))), (60, 120, 255))
        img = _draw_boxes(img, s.boxes_xyxy_px(i)[s.category_ids(i) == category_id], (255, 40, 40))
        img = _draw_boxes(img, np.array(det_by_image.get(image_id, np.zeros((0, 4)))), (255, 230, 0))
        rng, rate = colour_radar_channels(np.asarray(s.radar[i]))
        tiles.append(np.concatenate([img, rng, rate], axis=0))
    sheet = np.concatenate([np.pad(t, ((0, 0), (2, 2), (0, 0)), constant_values=255) for t in tiles], axis=1)
    return write_bytes_atomic(path, png_bytes(np.ascontiguousarray(sheet)))


def label_size_histogram(dataset: Dataset, splits: Sequence[str], path: Path, *, category_id: int = 1) -> Path:
    """The paper's Fig. 9: how many labels of each height (px), automatic against true."""
    # matplotlib loads only when a figure is drawn (a heavy import); Agg before pyplot, for no display.
    import matplotlib

    matplotlib.use("Agg")
    # matplotlib loads only when a figure is drawn (a heavy import).
    import matplotlib.pyplot as plt

    def heights(coco: Mapping[str, Any]) -> np.ndarray:
        return np.array([a["bbox"][3] for a in coco.get("annotations", []) if a["category_id"] == category_id])

    auto = np.concatenate([heights(read_json(dataset.split(s).labels_path)) for s in splits])
    true = np.concatenate([heights(read_json(dataset.truth_path(s))) for s in splits])
    top = max(float(np.max(auto, initial=1.0)), float(np.max(true, initial=1.0)))
    bins = np.geomspace(1.0, max(top, 2.0) * 1.01, 25)
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=120)
    ax.hist(true, bins=bins, alpha=0.6, label=f"truth ({true.size})", color="tab:blue")
    ax.hist(auto, bins=bins, alpha=0.6, label=f"automatic labels ({auto.size})", color="tab:red")
    ax.set_xscale("log")
    ax.set_xlabel("box height in the dataset image (px)")
    ax.set_ylabel("labels")
    ax.set_title("Label sizes, automatic against true (cf. paper Fig. 9)")
    ax.legend()
    fig.tight_layout()
    save_figure_png(fig, path, dpi=120)
    plt.close(fig)
    return path


def write_report(path: Path, *, title: str, settings: Mapping[str, Any], table_i: APTable,
                 table_ii: Mapping[str, APTable], table_iii: Mapping[str, APTable],
                 figures: Mapping[str, Path], notes: Sequence[str] = (), paired: Mapping[str, Any] | None = None,
                 paired_note: str = "",
                 intervals: Mapping[str, Mapping[str, Mapping[str, Sequence[float] | None]]] | None = None) -> Path:
    """Write the Markdown report to ``path`` (atomically); figures are linked relative to it.

    ``table_i`` maps a comparison ("wide vs truth", ...) to AP by size; ``table_ii`` and
    ``table_iii`` map a fusion variant to {class name: AP by size}; ``figures`` maps a caption
    to a PNG path; ``paired`` (when given) the paired differences (:func:`paired_markdown`),
    explained by ``paired_note``; ``intervals`` ("table_i" / "table_ii" / "table_iii" -> row or variant -> size
    -> [lo, hi]: the vehicles' 95 % intervals) beside the values.
    """
    ci = intervals or {}

    def rel(p: Path) -> str:
        return os.path.relpath(p, path.parent)

    def variant_rows(table: Mapping[str, APTable]) -> dict[str, Mapping[str, float | None]]:
        return {f"{variant} ({cls})": aps for variant, per_class in table.items() for cls, aps in per_class.items()}

    def variant_intervals(key: str) -> dict[str, Mapping[str, Sequence[float] | None]]:
        return {f"{variant} (vehicle)": by_size for variant, by_size in ci.get(key, {}).items()}

    parts = [f"# {title}", ""]
    parts += ["Every number below was computed by this run; the paper's figures are given for orientation only.", ""]
    if ci:
        parts += ["Vehicles' AP is given with its 95 % interval (image-level bootstrap over the split's images, "
                  "percentile interval; docs/evaluation.md).", ""]
    parts += ["## Table I: label quality (AP at IoU 0.5)", "",
              ap_markdown_table(table_i, first_column="comparison", intervals=ci.get("table_i")),
              "", "Paper (overall AP): " + ", ".join(f"{k} {v:.3f}" for k, v in PAPER_TABLE_I.items()), ""]
    parts += ["## Table II: trained variants against the automatic test labels", "",
              ap_markdown_table(variant_rows(table_ii), first_column="fusion (class)",
                                intervals=variant_intervals("table_ii")), "",
              "Paper: " + "; ".join(f"{k}: " + ", ".join(f"{s} {v:.3f}" for s, v in aps.items())
                                    for k, aps in PAPER_TABLE_II.items()), ""]
    parts += ["## Table III: trained variants against the truth", "",
              ap_markdown_table(variant_rows(table_iii), first_column="fusion (class)",
                                intervals=variant_intervals("table_iii")), "",
              "Paper (hand-labelled subset): " + "; ".join(f"{k}: " + ", ".join(f"{s} {v:.3f}" for s, v in aps.items())
                                                           for k, aps in PAPER_TABLE_III.items()), ""]
    if paired is not None:
        parts += ["## Paired differences: each radar variant minus RGB only", "", paired_markdown(paired), ""]
        if paired_note:
            parts += [paired_note, ""]
    if notes:
        parts += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    parts += ["## Figures", ""]
    for caption, fig in figures.items():
        parts += [f"### {caption}", "", f"![{caption}]({rel(Path(fig))})", ""]
    parts += ["## Settings and seeds", "", "```json", json.dumps(settings, indent=2, sort_keys=True, default=str),
              "```", ""]
    return write_text_atomic(path, "\n".join(parts))
