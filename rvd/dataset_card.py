"""The dataset card: ``README.md`` in every dataset (``rvd label``: written into it before its manifest, so it is
listed and hashed like the dataset's other files) and every export, in the style of the dataset
cards people publish with their data.

What it says, from the dataset itself (its manifest, its COCO files) and, where they are found beside it,
its drives' meta (docs/dataset-format.md, "The dataset card"):

1. **What it is**: frames, image size, classes, the label source, the format and its version.
2. **Where it came from**: per drive its scenario, seed, duration, traffic identity, split and frames;
   the overrides of the generation SPEC that made it, where its ``plan.json`` is beside the drives.
3. **Counts**: frames and boxes per split; truth boxes per split, class, distance bin (0-25, ..., 200+ m)
   and box-height bin (2-4, ..., 64+ px); the share of truth no person could see (not perceivable).
4. **Label quality**: the automatic labels against the truth per split (the paper's Table I,
   :func:`rvd.labelling.quality.label_quality`: VOC2012 AP at IoU 0.5, vehicles, all sizes).
5. **The rig and the radar**: camera A's size and focal lengths, the crop and downscale, the radar
   channels' encoding, the labelling settings.
6. **How to reproduce and cite**: the commands, the paper.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping
from typing import Any

from rvd.dataset import SPLITS, Dataset

DISTANCE_EDGES_M = (0.0, 25.0, 50.0, 75.0, 100.0, 125.0, 150.0, 175.0, 200.0, math.inf)
HEIGHT_EDGES_PX = (2.0, 4.0, 8.0, 16.0, 32.0, 64.0, math.inf)
CITATION = ("Chadwick, S., Maddern, W., Newman, P.: Distant Vehicle Detection Using Radar and Vision. "
            "IEEE International Conference on Robotics and Automation (ICRA), 2019.")


def _bin(value: float | None, edges: tuple[float, ...]) -> int:
    if value is None or not math.isfinite(value):
        return -1
    for k in range(len(edges) - 1):
        if edges[k] <= value < edges[k + 1]:
            return k
    return -1


def _labels(edges: tuple[float, ...], unit: str) -> list[str]:
    return [f"{lo:g}+ {unit}" if math.isinf(hi) else f"{lo:g}-{hi:g} {unit}" for lo, hi in itertools.pairwise(edges)]


def truth_counts(ds: Dataset) -> dict[str, Any]:
    """Truth boxes per split and class: total, not perceivable, by distance bin and by box-height bin."""
    names = {int(c["id"]): str(c["name"]) for c in ds.classes}
    out: dict[str, Any] = {}
    for split in SPLITS:
        path = ds.truth_path(split)
        anns = json.loads(path.read_text()).get("annotations", []) if path.is_file() else []
        per: dict[str, Any] = {}
        for name in names.values():
            per[name] = {"boxes": 0, "not_perceivable": 0, "by_distance": [0] * (len(DISTANCE_EDGES_M) - 1),
                         "by_height": [0] * (len(HEIGHT_EDGES_PX) - 1)}
        for a in anns:
            c = per[names.get(int(a["category_id"]), str(a["category_id"]))]
            c["boxes"] += 1
            c["not_perceivable"] += a.get("perceivable") is False
            k = _bin(a.get("depth_m"), DISTANCE_EDGES_M)
            if k >= 0:
                c["by_distance"][k] += 1
            k = _bin(float(a["bbox"][3]), HEIGHT_EDGES_PX)
            if k >= 0:
                c["by_height"][k] += 1
        out[split] = per
    return out


def _drive_rows(ds: Dataset) -> list[str]:
    rows = ["| drive | scenario | seed | duration | traffic | split | frames |", "|---|---|---:|---:|---|---|---:|"]
    for k, d in enumerate(ds.manifest.get("drives", [])):
        duration = "?"
        path = ds.drive_path(k)
        meta_file = path / "meta.json"
        if meta_file.is_file():
            meta = json.loads(meta_file.read_text())
            duration = f"{meta.get('duration_ns', 0) / 1e9:g} s"
        split = ", ".join(s for s, n in d.get("splits", {}).items() if n) or "-"
        rows.append(f"| {d.get('name')} | {d.get('scenario')} | {d.get('seed')} | {duration} | "
                    f"{str(d.get('traffic', '?'))[:8]} | {split} | {d.get('used_frames')} |")
    return rows


def _overrides(ds: Dataset) -> list[str]:
    """The generation SPEC's overrides of each drive, from a ``plan.json`` beside the drives' folder."""
    if not ds.manifest.get("drives"):
        return []
    plan = ds.drive_path(0).parent.parent / "plan.json"
    if not plan.is_file():
        return []
    units = {u["name"]: u for u in json.loads(plan.read_text()).get("drives", [])}
    lines = []
    for d in ds.manifest["drives"]:
        u = units.get(d.get("name"))
        if u and u.get("overrides"):
            shown = ", ".join(f"`{k}` = {json.dumps(v)}" for k, v in sorted(u["overrides"].items()))
            lines.append(f"- {d.get('name')}: {shown}")
    if lines:
        return [f"Overrides (from the generation SPEC `{json.loads(plan.read_text()).get('spec')}`):", "", *lines, ""]
    return []


def _quality_rows(ds: Dataset) -> list[str]:
    from rvd.labelling.quality import COMPARISONS, label_quality

    rows = ["| split | " + " | ".join(title for _, title, *_ in COMPARISONS) + " |",
            "|---|" + "---:|" * len(COMPARISONS)]
    for split in SPLITS:
        if not ds.manifest["splits"].get(split):
            continue
        try:
            q = label_quality(ds, split)
        except Exception as exc:  # a card is written whatever the quality code thinks of a split
            rows.append(f"| {split} | not computed: {str(exc).splitlines()[0]} |")
            continue
        cells = []
        for key, *_ in COMPARISONS:
            ap = q.ap(key, "vehicle", "all") if "vehicle" in q.curves[key] else None
            cells.append("n/a" if ap is None else f"{ap:.3f}")
        rows.append(f"| {split} | " + " | ".join(cells) + " |")
    return rows


def dataset_card(ds: Dataset, *, export: Mapping[str, Any] | None = None) -> str:
    """The card of ``ds`` (module docstring); ``export``: the export it goes with (format, labels, frames, boxes)."""
    m = ds.manifest
    s = ds.settings
    has_truth = all(d.get("has_truth") for d in m.get("drives", []))
    # No folder name (nor path) in the card: a dataset's bytes do not depend on where it is written.
    drives = [str(d.get("name")) for d in m.get("drives", [])]
    title = "# Dataset card" + (f" ({export['format']} export of dataset {ds.name})" if export else "")
    classes = ", ".join(f"{c['id']} {c['name']}" for c in ds.classes)
    lines = [title, "",
             f"Synthetic driving frames for distant vehicle detection with radar and vision, made by rvd's simulation "
             f"harness and labelled automatically (rvd label). {sum(m['splits'].values())} frames of "
             f"{ds.width_px} x {ds.height_px} px (camera A cropped and downscaled) with two radar channels (range, "
             f"range rate); classes {classes}. Dataset format "
             f"`{m.get('format')}` version {m.get('version')}, rvd {m.get('software_version')}.", ""]
    if export:
        lines += [f"This export: format `{export['format']}`, labels `{export['labels']}`; frames "
                  + ", ".join(f"{k} {v}" for k, v in export["frames"].items()) + "; boxes "
                  + ", ".join(f"{k} {v}" for k, v in export["boxes"].items()) + " (docs/export.md).", ""]
    rule = m.get("split_rule", {}).get("rule", "?")
    lines += ["## Where it came from", "", f"Splits by **{rule}** (docs/labelling.md).", "", *_drive_rows(ds), "",
              *_overrides(ds)]
    stats = m.get("statistics", {})
    lines += ["## Counts", "", "| split | frames | automatic labels | truth boxes |", "|---|---:|---:|---:|"]
    counts = truth_counts(ds) if has_truth else {}
    for split in SPLITS:
        n_truth = sum(c["boxes"] for c in counts.get(split, {}).values())
        lines.append(f"| {split} | {m['splits'].get(split, 0)} | {stats.get(split, {}).get('labels', 0)} | "
                     f"{n_truth if has_truth else 'no truth'} |")
    lines.append("")
    if has_truth:
        dist, height = _labels(DISTANCE_EDGES_M, "m"), _labels(HEIGHT_EDGES_PX, "px")
        lines += ["Truth boxes by distance (the box's depth in camera A) and by box height (dataset pixels), and the "
                  "share no person could see (not perceivable: scored as ignore regions):", "",
                  "| split | class | boxes | not perceivable | " + " | ".join(dist) + " | " + " | ".join(height) + " |",
                  "|---|---|---:|---:|" + "---:|" * (len(dist) + len(height))]
        for split in SPLITS:
            for name, c in counts[split].items():
                n = c["not_perceivable"]
                share = f"{n} ({100 * n / c['boxes']:.0f} %)" if c["boxes"] else "0"
                lines.append(f"| {split} | {name} | {c['boxes']} | {share} | "
                             + " | ".join(map(str, c["by_distance"])) + " | " + " | ".join(map(str, c["by_height"]))
                             + " |")
        lines += ["", "## Label quality", "",
                  "The automatic labels against the truth (the paper's Table I: VOC2012 AP at IoU 0.5, vehicles, all "
                  "sizes; paper: 0.118, 0.360, 0.308):", "", *_quality_rows(ds), ""]
    radar = s.get("radar", {}) if isinstance(s.get("radar"), dict) else {}
    focal = s.get("camera_a_focal_px")
    lines += ["## The rig and the radar", "",
              f"- Camera A: {s.get('camera_a_size_px', ['?', '?'])[0]} x {s.get('camera_a_size_px', ['?', '?'])[1]} px"
              + (f", focal lengths {focal[0]:.1f} / {focal[1]:.1f} px" if focal else "")
              + f"; rows {s.get('crop_rows_px')} kept, downscaled by {s.get('downscale_factor')}.",
              f"- Radar channels: range 1 + round(254 min(r, {radar.get('range_max_m')}) / {radar.get('range_max_m')})"
              f" (0: no target), range rate 127 + {s.get('range_rate_scale_per_mps')} per m/s (+-"
              f"{radar.get('range_rate_max_mps')} m/s), circles of {radar.get('circle_radius_px')} px.",
              f"- Labelling: frames within {s.get('max_offset_ns', 0) / 1e6:g} ms of a radar scan, every "
              f"{s.get('every')}-th; split fractions {s.get('split_fractions')}; the combination's settings "
              f"{json.dumps(s.get('combine'), sort_keys=True)}.", "",
              "## Reproduce and cite", "",
              "Each drive is made by `rvd simulate SCENARIO --seed SEED --seconds S` (or `rvd generate SPEC`) and the "
              "dataset by `rvd label " + " ".join(drives) + " --out DATASET` (in that order: it sets the splits); "
              "the same scenario and seed give the same "
              "bytes. The method:", "", f"> {CITATION}", ""]
    return "\n".join(lines)

