"""The metrics a check gates: their keys, and their values on a case's evidence under bootstrap weights.

A metric key is ``FAMILY/...`` (docs/ci.md has the table):

===============================================  ===========================================  =========
key                                              what                                         better
===============================================  ===========================================  =========
``ap/SYSTEM/CLASS/BIN``                          VOC2012 AP at IoU 0.5 against the truth       higher
``recall/SYSTEM/CLASS/BIN``                      recall at the suite's precision               higher
``label_quality/ROW/CLASS/SIZE``                 Table I: ROW wide_vs_truth, combined_vs_truth, higher
                                                 wide_vs_combined; SIZE all, small, medium,
                                                 large
``transfer/error_px/STAT``                       B's truth boxes moved into A by labelling's   lower
                                                 ``H_AB``, against A's truth boxes (px)
``transfer/within_bound``                        fraction within eq. 3's bound + quantisation  higher
``radar/QTY/STAT``                               the radar's targets against their noise-free  lower
                                                 truth: ``range_error_m``,
                                                 ``range_rate_error_mps``, ``azimuth_error_deg``
``radar_channels/boxes_with_return``             truth vehicles with a return of their own in  higher
                                                 the dataset's range channel
``radar_channels/QTY/STAT``                      that return against the truth: range (m),     lower
                                                 range rate over the ground (m/s)
``radar_channels/targets_drawn``                 the targets of the scan nearest in time to    higher
                                                 each frame drawn with their range at their
                                                 pixel (pairing, projection, encoding)
``timing/label_ratio``                           labelling's seconds per frame over a bare     lower
                                                 read (and decode) of the same frames
===============================================  ===========================================  =========

BIN is ``all``, ``depth_m`` or ``height_px`` (each bin of the binning a metric of its own); CLASS is a
dataset class (``vehicle``, ``pedestrian_cyclist``); STAT is ``mean``, ``p50`` or ``p95`` of the absolute
error. AP, recall and Table I are resampled over the dataset's images, the radar's statistics over its
scans; a value under weights ``W`` (B, units) is the metric of the data in which unit ``u`` appears
``W[b, u]`` times (:mod:`rvd.evaluation.bootstrap`). Timings have no resamples: one number each.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvd.evaluation.ap import IOU_THRESHOLD, SIZE_CATEGORIES, Counted, counted_by_size
from rvd.evaluation.binned import Binning, DetectionTable, TruthTable, _class_counts
from rvd.evaluation.bootstrap import recall_at_precision, resampled_metrics

CLASSES = {"vehicle": 1, "pedestrian_cyclist": 2}
BINS = ("all", "depth_m", "height_px")
ROWS = {"wide_vs_truth": ("truth", "detector"), "combined_vs_truth": ("truth", "combined"),
        "wide_vs_combined": ("labels", "detector")}
STATS = ("mean", "p50", "p95")
RADAR_QTY = ("range_error_m", "range_rate_error_mps", "azimuth_error_deg")
CHANNEL_QTY = ("range_error_m", "range_rate_error_mps")


@dataclass(frozen=True)
class MetricSpec:
    """A parsed key: its family, the parts it names, which way is better and what it resamples over."""

    key: str
    family: str
    higher_is_better: bool
    units: str | None  # "images", "scans" or None (no resamples)
    system: str | None = None
    class_name: str | None = None
    bin: str | None = None
    row: str | None = None
    size: str | None = None
    quantity: str | None = None
    stat: str | None = None


def _one_of(value: str, allowed: Any, what: str) -> str:
    if value not in allowed:
        raise ValueError(f"{what} {value!r}: expected one of {', '.join(allowed)}")
    return value


def _detection_key(key: str, parts: list[str], systems: Mapping[str, Any]) -> MetricSpec:
    family = parts[0]
    if family in ("ap", "recall"):
        if len(parts) != 4:
            raise ValueError(f"expected {family}/SYSTEM/CLASS/BIN")
        _one_of(parts[1], list(systems), "system")
        return MetricSpec(key, family, True, "images", system=parts[1], class_name=_one_of(parts[2], CLASSES, "class"),
                          bin=_one_of(parts[3], BINS, "bin"))
    if len(parts) != 4:
        raise ValueError("expected label_quality/ROW/CLASS/SIZE")
    return MetricSpec(key, family, True, "images", row=_one_of(parts[1], ROWS, "row"),
                      class_name=_one_of(parts[2], CLASSES, "class"), size=_one_of(parts[3], SIZE_CATEGORIES, "size"))


def _radar_key(key: str, parts: list[str]) -> MetricSpec:
    family = parts[0]
    if family == "radar":
        if len(parts) != 3:
            raise ValueError("expected radar/QUANTITY/STAT")
        return MetricSpec(key, family, False, "scans", quantity=_one_of(parts[1], RADAR_QTY, "quantity"),
                          stat=_one_of(parts[2], STATS, "stat"))
    if parts[1:] in (["boxes_with_return"], ["targets_drawn"]):
        return MetricSpec(key, family, True, "images", quantity=parts[1])
    if len(parts) != 3:
        raise ValueError("expected radar_channels/boxes_with_return, radar_channels/targets_drawn or "
                         "radar_channels/QUANTITY/STAT")
    return MetricSpec(key, family, False, "images", quantity=_one_of(parts[1], CHANNEL_QTY, "quantity"),
                      stat=_one_of(parts[2], STATS, "stat"))


def parse_metric_key(key: str, systems: Mapping[str, Any]) -> MetricSpec:
    """The :class:`MetricSpec` of ``key`` (module docstring); ``ValueError`` naming the bad part."""
    parts = key.split("/")
    family = parts[0]
    families = ("ap", "recall", "label_quality", "transfer", "radar", "radar_channels", "timing")
    _one_of(family, families, "metric family")
    if family in ("ap", "recall", "label_quality"):
        return _detection_key(key, parts, systems)
    if family in ("radar", "radar_channels"):
        return _radar_key(key, parts)
    if family == "transfer":
        if parts[1:] == ["within_bound"]:
            return MetricSpec(key, family, True, "images", quantity="within_bound")
        if len(parts) != 3 or parts[1] != "error_px":
            raise ValueError("expected transfer/error_px/STAT or transfer/within_bound")
        return MetricSpec(key, family, False, "images", quantity="error_px", stat=_one_of(parts[2], STATS, "stat"))
    if parts[1:] != ["label_ratio"]:
        raise ValueError("expected timing/label_ratio")
    return MetricSpec(key, family, False, None, quantity="label_ratio")


# --------------------------------------------------------------------------------------------------
# Values under weights
# --------------------------------------------------------------------------------------------------


#: Elements of one block of resamples x samples (bounds the memory of :func:`weighted_stat`).
_BLOCK_ELEMENTS = 1 << 21


def weighted_stat(values: NDArray[np.float64], unit: NDArray[np.int64], weights: NDArray[np.integer], stat: str
                  ) -> NDArray[np.float64]:
    """(B,) ``stat`` ("mean", "p50", "p95") of ``values`` (K,) when sample k counts ``weights[b, unit[k]]``
    times; NaN where a row weighs nothing. A percentile is the lowest value whose cumulative weight reaches
    the fraction (no interpolation). Computed in blocks of rows (memory bounded whatever B and K)."""
    v = np.asarray(values, dtype=np.float64)
    u = np.asarray(unit, dtype=np.int64)
    b = weights.shape[0]
    if v.size == 0:
        return np.full(b, np.nan)
    order = np.argsort(v, kind="stable")
    vs, us = v[order], u[order]
    q = {"mean": None, "p50": 0.5, "p95": 0.95}[stat]
    out = np.empty(b)
    rows = max(1, _BLOCK_ELEMENTS // v.size)
    for start in range(0, b, rows):
        w = weights[start:start + rows][:, us].astype(np.float64)
        total = w.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            if q is None:
                res = (w * vs[None, :]).sum(axis=1) / total
            else:
                cw = np.cumsum(w, axis=1)
                res = vs[np.minimum((cw < q * total[:, None] - 1e-9).sum(axis=1), v.size - 1)]
        out[start:start + rows] = np.where(total > 0, res, np.nan)
    return out


class CaseEvidence:
    """A case's evidence (flat arrays, as the baseline stores them) and the metrics computed from it.

    ``arrays`` holds ``truth.*``, ``det.SYSTEM.*``, ``transfer.*``, ``radar.*``, ``channels.*`` (module
    :mod:`harness.check.evidence`); ``meta`` the counts (``n_images``, ``n_scans``), the image size, the bin
    edges and the timings."""

    def __init__(self, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
        self.arrays = dict(arrays)
        self.meta = dict(meta)
        self._counted: dict[tuple[str, ...], Any] = {}

    @property
    def n_units(self) -> dict[str, int]:
        return {"images": int(self.meta["n_images"]), "scans": int(self.meta["n_scans"])}

    def binnings(self) -> dict[str, Binning]:
        return {"depth_m": Binning("depth_m", tuple(float(e) for e in self.meta["distance_edges_m"]), "m"),
                "height_px": Binning("height_px", tuple(float(e) for e in self.meta["height_edges_px"]), "px")}

    def systems(self) -> list[str]:
        return sorted({k.split(".")[1] for k in self.arrays if k.startswith("det.")})

    def _truth(self) -> TruthTable:
        a = self.arrays
        return TruthTable(a["truth.image"], a["truth.boxes"], a["truth.category"], a["truth.perceivable"],
                          {"depth_m": a["truth.depth_m"]})

    def _detections(self, system: str) -> DetectionTable:
        a = self.arrays
        p = f"det.{system}."
        if p + "image" not in a:
            raise KeyError(system)
        return DetectionTable(a[p + "image"], a[p + "boxes"], a[p + "category"], a[p + "score"],
                              {"depth_m": a[p + "depth_m"]})

    def class_counts(self, system: str, class_name: str) -> Any:
        key = ("binned", system, class_name)
        if key not in self._counted:
            b = self.binnings()
            self._counted[key] = _class_counts(self._truth(), self._detections(system), CLASSES[class_name],
                                               (b["depth_m"], b["height_px"]), self.n_units["images"], IOU_THRESHOLD)
        return self._counted[key]

    def bin_labels(self, binning: str) -> list[str]:
        return self.binnings()[binning].labels()

    def quality_counts(self, row: str, class_name: str) -> dict[str, Counted]:
        key = ("quality", row, class_name)
        if key not in self._counted:
            ref, det = ROWS[row]
            a = self.arrays
            cid = CLASSES[class_name]
            area = float(self.meta["image_width_px"] * self.meta["image_height_px"])
            if ref == "truth":
                gi, gb, gc = a["truth.image"], a["truth.boxes"], a["truth.category"]
            else:
                gi, gb, gc = a[f"det.{ref}.image"], a[f"det.{ref}.boxes"], a[f"det.{ref}.category"]
            di, db, dc, ds = (a[f"det.{det}.{k}"] for k in ("image", "boxes", "category", "score"))
            g, d = gc == cid, dc == cid
            self._counted[key] = counted_by_size(di[d], db[d], ds[d], _area(db[d]) / area, gi[g], gb[g],
                                                 _area(gb[g]) / area, n_images=self.n_units["images"])
        return self._counted[key]


def _area(b: NDArray[np.float64]) -> NDArray[np.float64]:
    return (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])


def rows_of(spec: MetricSpec, ev: CaseEvidence) -> list[str]:
    """The rows a key expands to on ``ev``: one, or one per bin (``"50-75 m"``)."""
    if spec.bin in ("depth_m", "height_px"):
        return ev.bin_labels(spec.bin)
    return [""]


def values(spec: MetricSpec, row: str, ev: CaseEvidence, weights: NDArray[np.integer] | None, *, precision: float
           ) -> tuple[float | None, NDArray[np.float64] | None]:
    """The metric's value on the data and (B,) under ``weights`` (None: no resamples asked or possible).

    The value is None where it is undefined (no truth in the bin, no samples)."""
    n = ev.n_units["images"] if spec.units == "images" else ev.n_units["scans"] if spec.units == "scans" else 0
    ones = np.ones((1, n), dtype=np.int32)
    if spec.family in ("ap", "recall", "label_quality"):
        c = _counted(spec, row, ev)
        curve = c.curve()
        if curve.ap is None:
            return None, None if weights is None else np.full(weights.shape[0], np.nan)
        point = curve.ap if spec.family != "recall" else float(recall_at_precision(curve.recall, curve.precision,
                                                                                   precision))
        if weights is None:
            return float(point), None
        ap_b, rec_b = resampled_metrics(c, weights, precision_level=precision)
        return float(point), (rec_b if spec.family == "recall" else ap_b)
    if spec.family == "timing":
        t = ev.meta.get("timings", {})
        label_s, bare_s = t.get("label_s_per_frame"), t.get("frame_read_s_per_frame")
        return (float(label_s / bare_s) if label_s and bare_s else None), None
    v, unit, stat = _samples(spec, ev)
    point = weighted_stat(v, unit, ones, stat)[0]
    point_v = None if not np.isfinite(point) else float(point)
    return point_v, (None if weights is None else weighted_stat(v, unit, weights, stat))


def _counted(spec: MetricSpec, row: str, ev: CaseEvidence) -> Counted:
    if spec.family == "label_quality":
        return ev.quality_counts(spec.row, spec.class_name)[spec.size]
    cc = ev.class_counts(spec.system, spec.class_name)
    if spec.bin == "all":
        return cc.all
    k = ev.bin_labels(spec.bin).index(row)
    return cc.bins[spec.bin][k][0]


def _samples(spec: MetricSpec, ev: CaseEvidence) -> tuple[NDArray[np.float64], NDArray[np.int64], str]:
    a = ev.arrays
    if spec.family == "transfer":
        err, bound = a["transfer.error_px"], a["transfer.bound_px"]
        if spec.quantity == "within_bound":
            return (err <= bound).astype(np.float64), a["transfer.image"], "mean"
        return err, a["transfer.image"], spec.stat
    if spec.family == "radar":
        return np.abs(a[f"radar.{spec.quantity}"]), a["radar.scan"], spec.stat
    if spec.quantity == "targets_drawn":
        return a["targets.drawn"].astype(np.float64), a["targets.image"], "mean"
    has = a["channels.has_return"]
    if spec.quantity == "boxes_with_return":
        return has.astype(np.float64), a["channels.image"], "mean"
    v = a[f"channels.{spec.quantity}"]
    ok = has & np.isfinite(v)  # NaN: no return of its own, or (range rate) the actor's truth has no tick there
    return np.abs(v[ok]), a["channels.image"][ok], spec.stat
