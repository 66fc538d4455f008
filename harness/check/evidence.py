"""A case's evidence: everything its metrics are computed from, per image (and per radar scan), as flat arrays.

What a paired comparison needs, and what the baseline stores (:mod:`harness.check.baseline`):

- ``images.drive``, ``images.frame`` (N,): each dataset image's drive (index into the case's drives) and
  camera A frame: the units images are resampled as, and the keys they are paired by.
- ``truth.*`` (T,): the dataset's truth boxes (``image``, ``boxes`` xyxy px, ``category``,
  ``perceivable``, ``depth_m``).
- ``det.SYSTEM.*`` (D,): each system's COCO results on every image (``image``, ``boxes``, ``category``,
  ``score``, ``depth_m``: its distance from the box height, :mod:`rvd.detectors.scoring`). ``detector``,
  ``combined`` and ``labels`` are always there (Table I's rows are made of them).
- ``transfer.*`` (K,): each actor seen whole by both cameras in an image's frame (visibility >= 0.99, not
  truncated): B's truth box moved into A by labelling's own transfer
  (:func:`rvd.labelling.combine.transfer_b_to_a`), its largest corner error against A's truth box
  (``error_px``, camera A pixels) and the bound it must keep (``bound_px``: eq. 3's ``f_A d / Z`` plus
  the pixel quantisation of the two tight boxes, 1 + 1 / (f_B / f_A) px).
- ``radar.*`` (M,): every radar target that came from an actor: reported minus noise-free range (m),
  range rate (m/s) and azimuth (deg); ``radar.scan`` its unit (``scans.drive``, ``scans.index`` the keys).
- ``channels.*`` (V,): each perceivable truth vehicle of an image: whether the dataset's range channel
  has a return of its own inside its box (a pixel within 5 m of its distance), and that pixel's range
  and range rate minus the truth (its distance; its velocity over the ground along the line of sight,
  from the actors' truth at the nearest tick).
- ``targets.*`` (R,): each radar target of the scan nearest in time to an image's frame (the pairing found
  here from the drive's clocks, not by labelling), inside the image: whether the range channel holds its
  range (within one code) at its pixel (``drawn``). Circles overlap (the nearer target wins), so not all are.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from harness.check.metrics import CaseEvidence
from rvd import geometry
from rvd.dataset import SPLITS, Dataset
from rvd.detectors.scoring import NOMINAL_HEIGHT_M, dataset_truth, focal_px
from rvd.drive import Drive, open_drive
from rvd.evaluation.binned import DISTANCE_EDGES_M, HEIGHT_EDGES_PX
from rvd.labelling.combine import transfer_b_to_a
from rvd.labelling.crop import Crop
from rvd.labelling.radar_channels import decode_range_rate, encode_range, project_targets

#: A truth box's own return lies within this of its distance (m); the box's centre depth and the
#: radar's nearest surface differ by up to half a vehicle's length.
OWN_RETURN_M = 5.0
#: Whole in both cameras: at least this visible, and not cut by the image border.
WHOLE_VISIBILITY = 0.99


def _xyxy(bbox: Sequence[Sequence[float]]) -> np.ndarray:
    b = np.asarray(bbox, dtype=np.float64).reshape(-1, 4)
    return np.concatenate([b[:, :2], b[:, :2] + b[:, 2:]], axis=1)


def _frames(ds: Dataset) -> dict[int, dict[str, Any]]:
    out = {}
    for split in SPLITS:
        if ds.manifest["splits"].get(split):
            for f in ds.split(split).frames:
                out[int(f["image_id"])] = {**f, "split": split}
    return out


def _detections(results: Sequence[Mapping[str, Any]], index: Mapping[int, int], f_px: float) -> dict[str, np.ndarray]:
    boxes = _xyxy([r["bbox"] for r in results])
    cat = np.array([int(r["category_id"]) for r in results], dtype=np.int64)
    nominal = np.array([NOMINAL_HEIGHT_M.get(int(c), 1.5) for c in cat], dtype=np.float64)
    return {"image": np.array([index[int(r["image_id"])] for r in results], dtype=np.int64), "boxes": boxes,
            "category": cat, "score": np.array([float(r["score"]) for r in results], dtype=np.float64),
            "depth_m": f_px * nominal / np.maximum(boxes[:, 3] - boxes[:, 1], 1e-9)}


def _transfer(drive: Drive, frame: int, image: int) -> list[tuple[int, float, float]]:
    rig = drive.rig
    a, b = rig.camera_a.name, rig.camera_b.name
    ta, tb = drive.truth_camera(a).for_frame(frame), drive.truth_camera(b).for_frame(frame)
    whole_a = {int(i): k for k, i in enumerate(ta["actor_id"])
               if ta["visibility"][k] >= WHOLE_VISIBILITY and ta["truncation"][k] == 0}
    ratio = rig.camera_b.intrinsics.fx_px / rig.camera_a.intrinsics.fx_px
    f_a = rig.camera_a.intrinsics.f_max_px
    out = []
    for kb, actor in enumerate(tb["actor_id"].tolist()):
        ka = whole_a.get(int(actor))
        if ka is None or tb["visibility"][kb] < WHOLE_VISIBILITY or tb["truncation"][kb] != 0:
            continue
        moved = transfer_b_to_a(rig, tb["boxes_xyxy_px"][kb][None])[0]
        err = float(np.abs(moved - ta["boxes_xyxy_px"][ka]).max())
        z = float(ta["center_cam_m"][ka, 2])
        bound = float(geometry.transfer_error_bound_px(f_a, rig.baseline_AB_m, z)) + 1.0 + 1.0 / ratio
        out.append((image, err, bound))
    return out


def _radar(drives: Sequence[Drive]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("scan", "range_error_m", "range_rate_error_mps",
                                                          "azimuth_error_deg")}
    keys: dict[str, list[np.ndarray]] = {"drive": [], "index": []}
    offset = 0
    for k, d in enumerate(drives):
        scans, truth = d.radar_scans(), d.truth_radar()
        own = truth.source == 0
        cols["scan"].append(scans.scan_index[own] + offset)
        cols["range_error_m"].append(scans.range_m[own].astype(np.float64) - truth.true_range_m[own])
        cols["range_rate_error_mps"].append(scans.range_rate_mps[own].astype(np.float64)
                                            - truth.true_range_rate_mps[own])
        daz = np.angle(np.exp(1j * (scans.azimuth_rad[own].astype(np.float64) - truth.true_azimuth_rad[own])))
        cols["azimuth_error_deg"].append(np.degrees(daz))
        keys["drive"].append(np.full(scans.n_scans, k, dtype=np.int64))
        keys["index"].append(np.arange(scans.n_scans, dtype=np.int64))
        offset += scans.n_scans
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}
    cat["scan"] = cat["scan"].astype(np.int64)
    return cat, {k: np.concatenate(v) for k, v in keys.items()}


def _ground_range_rate(drive: Drive, t_ns: int, actor_ids: np.ndarray) -> np.ndarray:
    """Each actor's velocity over the ground along the ego's line of sight to it (m/s), at the nearest tick."""
    ego = drive.truth_ego_poses()
    k = int(np.argmin(np.abs(ego.t_ns - t_ns)))
    actors = drive.truth_actors().at_tick(k)
    where = {int(a): j for j, a in enumerate(actors["actor_id"].tolist())}
    out = np.full(actor_ids.shape, np.nan)
    for n, a in enumerate(actor_ids.tolist()):
        j = where.get(int(a))
        if j is None:
            continue
        los = actors["pose"][j, :2] - ego.pose[k, :2]
        out[n] = float(actors["velocity_mps"][j, :2] @ los / max(np.linalg.norm(los), 1e-9))
    return out


def _channels(ds: Dataset, truth: Mapping[str, Any], index: Mapping[int, int], frames: Mapping[int, Any],
              drives: Mapping[str, Drive]) -> dict[str, np.ndarray]:
    radar_settings = ds.settings.get("radar", {})
    range_max = float(radar_settings.get("range_max_m", 200.0))
    rr_max = float(radar_settings.get("range_rate_max_mps", 40.0))
    per_image: dict[int, list[dict[str, Any]]] = {}
    for ann in truth["annotations"]:
        if ann["category_id"] == 1 and ann.get("perceivable", True) and ann.get("depth_m") is not None:
            per_image.setdefault(int(ann["image_id"]), []).append(ann)
    rows: list[tuple[int, bool, float, float]] = []
    for image_id, anns in sorted(per_image.items(), key=lambda x: index[x[0]]):
        f = frames[image_id]
        split = ds.split(f["split"])
        radar = np.asarray(split.radar[int(np.flatnonzero(split.image_ids == image_id)[0])])
        ground_rr = _ground_range_rate(drives[f["drive"]], int(f["t_ns"]),
                                       np.array([a["actor_id"] for a in anns], dtype=np.int64))
        for ann, rr_true in zip(anns, ground_rr, strict=True):
            x, y, w, h = ann["bbox"]
            x1, y1 = int(np.floor(x)), int(np.floor(y))
            patch = radar[max(y1, 0):int(np.ceil(y + h)), max(x1, 0):int(np.ceil(x + w))]
            ranges = patch[..., 0].astype(np.float64)
            present = ranges > 0
            if not present.any():
                rows.append((index[image_id], False, np.nan, np.nan))
                continue
            decoded = (ranges - 1.0) * range_max / 254.0
            err = np.where(present, decoded - float(ann["depth_m"]), np.inf)
            k = np.unravel_index(int(np.argmin(np.abs(err))), err.shape)
            own = abs(err[k]) <= OWN_RETURN_M
            rr = float(decode_range_rate(patch[k][1], rr_max))
            rows.append((index[image_id], bool(own), float(err[k]) if own else np.nan,
                         rr - rr_true if own and np.isfinite(rr_true) else np.nan))
    has = np.array([r[1] for r in rows], dtype=bool)
    rr_err = np.array([r[3] for r in rows], dtype=np.float64)
    return {"image": np.array([r[0] for r in rows], dtype=np.int64), "has_return": has,
            "range_error_m": np.array([r[2] for r in rows], dtype=np.float64), "range_rate_error_mps": rr_err}


def _targets_drawn(ds: Dataset, frames: Mapping[int, Any], index: Mapping[int, int], drives: Mapping[str, Drive]
                   ) -> dict[str, np.ndarray]:
    """Per radar target of the scan nearest in time to each image's frame (found here from the drive's clocks,
    not by labelling): whether the dataset's range channel holds its range (within one code) at its pixel."""
    radar_settings = ds.settings.get("radar", {})
    range_max = float(radar_settings.get("range_max_m", 200.0))
    height = float(radar_settings.get("target_height_m", 0.5))
    image_rows, drawn = [], []
    for image_id, f in sorted(frames.items(), key=lambda x: index[x[0]]):
        drive = drives[f["drive"]]
        scans = drive.radar_scans()
        if not scans.n_scans:
            continue
        rows = scans.rows_of_scan(int(np.argmin(np.abs(scans.t_ns - int(f["t_ns"])))))
        r = scans.range_m[rows].astype(np.float64)
        uv_full, depth = project_targets(drive.rig, r, scans.azimuth_rad[rows], height)
        uv = Crop.for_rig(drive.rig).transform.apply(uv_full)
        split = ds.split(f["split"])
        channel = np.asarray(split.radar[int(np.flatnonzero(split.image_ids == image_id)[0])])[..., 0]
        h, w = channel.shape
        col, row = np.floor(uv[:, 0]), np.floor(uv[:, 1])
        inside = (depth > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h) & np.isfinite(uv).all(axis=1)
        got = channel[row[inside].astype(np.int64), col[inside].astype(np.int64)].astype(np.int64)
        drawn.append(np.abs(got - encode_range(r[inside], range_max).astype(np.int64)) <= 1)
        image_rows.append(np.full(int(inside.sum()), index[image_id], dtype=np.int64))
    return {"image": np.concatenate(image_rows) if image_rows else np.zeros(0, np.int64),
            "drawn": np.concatenate(drawn) if drawn else np.zeros(0, bool)}


def case_evidence(ds: Dataset, results: Mapping[str, Sequence[Mapping[str, Any]]], *,
                  timings: Mapping[str, float] | None = None) -> CaseEvidence:
    """The evidence of a case from its dataset (every split), its drives and each system's COCO results."""
    truth = dataset_truth(ds, SPLITS)
    index = {int(im["id"]): k for k, im in enumerate(truth["images"])}
    frames = _frames(ds)
    names = [d["name"] for d in ds.manifest["drives"]]
    drives = {name: open_drive(ds.drive_path(k)) for k, name in enumerate(names)}
    arrays: dict[str, np.ndarray] = {
        "images.drive": np.array([names.index(frames[int(im["id"])]["drive"]) for im in truth["images"]], np.int64),
        "images.frame": np.array([int(frames[int(im["id"])]["frame_index"]) for im in truth["images"]], np.int64),
    }
    anns = truth["annotations"]
    arrays.update({
        "truth.image": np.array([index[int(a["image_id"])] for a in anns], dtype=np.int64),
        "truth.boxes": _xyxy([a["bbox"] for a in anns]),
        "truth.category": np.array([int(a["category_id"]) for a in anns], dtype=np.int64),
        "truth.perceivable": np.array([bool(a.get("perceivable", True)) for a in anns], dtype=bool),
        "truth.depth_m": np.array([np.nan if a.get("depth_m") is None else float(a["depth_m"]) for a in anns]),
    })
    f_px = focal_px(ds)
    for name, res in results.items():
        for k, v in _detections(res, index, f_px).items():
            arrays[f"det.{name}.{k}"] = v
    transfer = [row for im in truth["images"] for row in _transfer(
        drives[frames[int(im["id"])]["drive"]], int(frames[int(im["id"])]["frame_index"]), index[int(im["id"])])]
    arrays["transfer.image"] = np.array([t[0] for t in transfer], dtype=np.int64)
    arrays["transfer.error_px"] = np.array([t[1] for t in transfer], dtype=np.float64)
    arrays["transfer.bound_px"] = np.array([t[2] for t in transfer], dtype=np.float64)
    radar, scan_keys = _radar([drives[n] for n in names])
    arrays.update({f"radar.{k}": v for k, v in radar.items()})
    arrays.update({f"scans.{k}": v for k, v in scan_keys.items()})
    arrays.update({f"channels.{k}": v for k, v in _channels(ds, truth, index, frames, drives).items()})
    arrays.update({f"targets.{k}": v for k, v in _targets_drawn(ds, frames, index, drives).items()})
    meta = {"n_images": len(truth["images"]), "n_scans": int(scan_keys["index"].size),
            "image_width_px": int(ds.width_px), "image_height_px": int(ds.height_px),
            # strict JSON: an open last edge is the string "inf" (float("inf") reads it back)
            "distance_edges_m": [e if np.isfinite(e) else "inf" for e in DISTANCE_EDGES_M],
            "height_edges_px": [e if np.isfinite(e) else "inf" for e in HEIGHT_EDGES_PX],
            "timings": dict(timings or {})}
    return CaseEvidence(arrays, meta)
