"""Label statistics: counts per class, per size and per source camera (paper sections III-E, V-B).

Sizes are by the fraction of the image area a box covers (paper V-B): small below 0.25 %,
medium 0.25 % to 2.5 %, large above 2.5 % (of the dataset image: 640 x 256 for the default
rig, so small is under about 410 px^2 and large over 4096 px^2). A box exactly at a threshold
belongs to the larger category. The thresholds are those of :mod:`rvd.evaluation.ap`, so
the counts here and the AP by size there use the same categories.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rvd.dataset import CLASSES
from rvd.evaluation.ap import MEDIUM_MAX_FRACTION, SMALL_MAX_FRACTION

SIZE_NAMES: tuple[str, ...] = ("small", "medium", "large")
CLASS_NAMES: dict[int, str] = {int(c["id"]): str(c["name"]) for c in CLASSES}


def size_category(area_px: ArrayLike, image_area_px: float) -> NDArray[np.int64]:
    """Size category (n,) int64 of box areas (n,) px^2: 0 small, 1 medium, 2 large."""
    frac = np.asarray(area_px, dtype=np.float64).reshape(-1) / float(image_area_px)
    return np.digitize(frac, [SMALL_MAX_FRACTION, MEDIUM_MAX_FRACTION]).astype(np.int64)


class LabelCounter:
    """Accumulates label counts frame by frame; :meth:`as_dict` is what the manifest keeps."""

    def __init__(self, image_area_px: float) -> None:
        self.image_area_px = float(image_area_px)
        self.frames = 0
        self.frames_with_b = 0
        self.by_class_size = np.zeros((len(CLASS_NAMES), len(SIZE_NAMES)), dtype=np.int64)
        self.by_source: dict[str, int] = {"A": 0, "B": 0}
        self.by_source_size: dict[str, list[int]] = {"A": [0, 0, 0], "B": [0, 0, 0]}
        self.dropped: dict[str, int] = {}

    def add(self, areas_px: ArrayLike, category_ids: ArrayLike, sources: Iterable[str], *, has_b: bool = True,
            dropped: Mapping[str, int] | None = None) -> None:
        """Count one frame's labels: areas (n,) px^2 in the dataset image, classes (n,), sources (n,)."""
        self.frames += 1
        self.frames_with_b += int(has_b)
        size = size_category(areas_px, self.image_area_px)
        cats = np.asarray(category_ids, dtype=np.int64).reshape(-1)
        class_pos = np.searchsorted(sorted(CLASS_NAMES), cats)
        np.add.at(self.by_class_size, (class_pos, size), 1)
        for src, s in zip(sources, size, strict=True):
            self.by_source[src] += 1
            self.by_source_size[src][int(s)] += 1
        for k, v in (dropped or {}).items():
            self.dropped[k] = self.dropped.get(k, 0) + int(v)

    def as_dict(self) -> dict[str, Any]:
        names = [CLASS_NAMES[c] for c in sorted(CLASS_NAMES)]
        return {
            "frames": self.frames,
            "frames_with_camera_b": self.frames_with_b,
            "labels": int(self.by_class_size.sum()),
            "by_class": {n: int(self.by_class_size[i].sum()) for i, n in enumerate(names)},
            "by_size": {s: int(self.by_class_size[:, j].sum()) for j, s in enumerate(SIZE_NAMES)},
            "by_class_and_size": {n: {s: int(self.by_class_size[i, j]) for j, s in enumerate(SIZE_NAMES)}
                                  for i, n in enumerate(names)},
            "by_source": dict(self.by_source),
            "by_source_and_size": {src: dict(zip(SIZE_NAMES, v, strict=True))
                                   for src, v in self.by_source_size.items()},
            "dropped": dict(sorted(self.dropped.items())),
        }


def merge(stats: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Sum several :meth:`LabelCounter.as_dict` results (e.g. the three splits)."""
    out: dict[str, Any] = {}
    for s in stats:
        _add_into(out, s)
    return out


def _add_into(out: dict[str, Any], s: Mapping[str, Any]) -> None:
    for k, v in s.items():
        if isinstance(v, Mapping):
            _add_into(out.setdefault(k, {}), v)
        else:
            out[k] = out.get(k, 0) + v


def format_statistics(stats: Mapping[str, Any], title: str = "labels") -> str:
    """A small text table of a statistics dict, for printing."""
    lines = [f"{title}: {stats.get('labels', 0)} in {stats.get('frames', 0)} frames "
             f"(camera B available in {stats.get('frames_with_camera_b', 0)})"]
    lines.append(f"  {'class':<20}" + "".join(f"{s:>8}" for s in SIZE_NAMES) + f"{'all':>8}")
    for name, row in stats.get("by_class_and_size", {}).items():
        lines.append(f"  {name:<20}" + "".join(f"{row[s]:>8}" for s in SIZE_NAMES) + f"{sum(row.values()):>8}")
    for src, row in stats.get("by_source_and_size", {}).items():
        lines.append(f"  {'from camera ' + src:<20}" + "".join(f"{row[s]:>8}" for s in SIZE_NAMES)
                     + f"{sum(row.values()):>8}")
    if stats.get("dropped"):
        lines.append("  dropped: " + ", ".join(f"{k} {v}" for k, v in stats["dropped"].items()))
    return "\n".join(lines)
