"""``rvd export DATASET --format kitti``: a dataset's splits in the KITTI object layout (docs/export.md, "KITTI").

::

    OUT/
      training/                the dataset's train, then val frames (KITTI's 6-digit indices from 000000)
        image_2/000000.png     the dataset image (camera A cropped and downscaled), RGB PNG
        label_2/000000.txt     one line per box: type truncated occluded alpha x1 y1 x2 y2 h w l x y z ry [score]
        calib/000000.txt       P0..P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo (and D2, the lens's distortion,
                               when it distorts)
        radar_2/000000.npy     the dataset's radar channels of the frame: (H, W, 2) uint8, range and range rate
        velodyne/000000.bin    RADAR points, not lidar: the radar scan nearest in time to the frame (the one its
                               radar channels were drawn from), float32 (N, 4): x, y, z in the radar frame (x
                               forward, y left, z up, m; z = 0: the radar measures no elevation) and the target's
                               amplitude (dB) as the fourth value, where a lidar has its reflectance; Tr_velo_to_cam
                               takes them into camera A, as KITTI's builders expect
      testing/                 the test split, the same four folders (with labels: the dataset has them)
      ImageSets/train.txt, val.txt, test.txt    the indices of each split (test's are testing/'s)
      rvd_kitti.json           per exported frame its split, image id, drive, frame index and time; the mapping
      README.md                the dataset card (rvd.dataset_card)
      manifest.json            written last (rvd.manifest): every file's size and sha256

Labels (``labels``): ``"truth"`` (default) the dataset's truth (``truth/<split>.json``) with the drive's 3-D boxes,
``"auto"`` its automatic labels (``<split>/labels.json``, what ``rvd train`` trains on). Fields:

* ``type``: truth by actor class (:data:`KITTI_TYPE_OF_ACTOR`: car Car, van Van, truck Truck, bus and motorcycle
  Misc, bicycle Cyclist, pedestrian Pedestrian); a truth box a person could not see (``perceivable`` false) is a
  ``DontCare`` line (KITTI's region "not labelled", its other fields KITTI's DontCare values); automatic labels by
  label class (vehicle Car, pedestrian_cyclist Pedestrian);
* ``truncated``: the truth's ``truncation`` (share of the projected 3-D box outside camera A's image), as it is;
  automatic labels -1 (not known);
* ``occluded``: from the truth's ``visibility`` v (visible pixels / pixels the actor would cover unoccluded):
  0 when v >= 0.8, 1 when v >= 0.4, else 2 (:func:`occlusion_level`); automatic labels 3 (KITTI's "unknown");
* ``x1 y1 x2 y2``: the dataset's box (COCO ``x, y, w, h`` -> ``x, y, x + w, y + h``), pixels of the dataset image,
  kept within ``[0, W-1] x [0, H-1]`` (a box reaching the right or bottom edge, ``x + w = W``, ends at the last
  pixel, ``W - 1``: :func:`kitti_box`), written with Python's shortest round-trip repr, so they parse back to the
  same float64;
* line order: the objects first, in the dataset's order, then the ``DontCare`` regions, as KITTI lists them;
* ``h w l``, ``x y z``, ``ry``, ``alpha`` (truth): the actor's 3-D box from the drive's camera truth (same frame,
  same actor id): height, width, length (m); the bottom centre of the box in camera A's frame (OpenCV axes, which
  are KITTI's: x right, y down, z forward; cropping and scaling change the intrinsics only, not this frame);
  ``ry`` the heading about camera y (0 along camera x, KITTI's convention), ``alpha = ry - atan2(x, z)``;
  automatic labels (no 3-D box): KITTI's unknown values -1 -1 -1, -1000 -1000 -1000, -10, alpha -10;
* ``score`` (automatic labels only, a 16th column): the label's score P(O) P(C|O).

calib: ``P2 = K' [I | 0]`` with ``K'`` camera A's intrinsics taken into the dataset image (``fx/f, fy/f, cx/f,
(cy - top)/f``, ``f`` the downscale factor, ``top`` the first crop row); ``P0``, ``P1``, ``P3`` the same (one
camera); ``R0_rect`` the identity; ``Tr_velo_to_cam`` the radar to camera A (``T_camA_from_radar``, the paper's
T_AR; the radar stands in for KITTI's Velodyne); ``Tr_imu_to_velo`` the ego frame to the radar. When camera A's
lens distorts (``calibration.json`` has its coefficients) the image and its 2-D boxes are exported as recorded,
distorted, ``P2`` is the pinhole part, and a last line ``D2: k1 k2 p1 p2 k3`` holds OpenCV's coefficients (in
normalised coordinates, so cropping and scaling leave them): ``cv2.undistort(image, P2[:, :3], D2)`` gives the
image ``P2`` projects into; without distortion there is no such line.

The drives the dataset was labelled from are needed for the calibration and the 3-D boxes: each is found at the
path the dataset's manifest records, or by its name under ``drives_dir``. The COCO files of the dataset are left
as they are. The folder is written through ``OUT.partial/`` with its manifest last (the drive's mechanism).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from harness.export.frames import ExportSummary
from rvd.atomic import read_json
from rvd.boxes import xywh_to_xyxy
from rvd.dataset import SPLITS, Dataset
from rvd.dataset_card import dataset_card
from rvd.drive import Drive, RadarScans, npy_bytes, open_drive, png_bytes
from rvd.errors import DataError, UserError
from rvd.frame_selection import nearest_index
from rvd.manifest import MANIFEST, FolderKind, FolderWriter, json_bytes
from rvd.progress import progress as progress_bar
from rvd.storage import shown

KITTI_KIND = FolderKind("rvd-kitti", 1, "KITTI export", {1: "the first layout"},
                        fix_old="export the dataset again (rvd export DATASET --format kitti --force)",
                        entries=frozenset({MANIFEST, "training", "testing", "ImageSets", "rvd_kitti.json",
                                           "README.md"}))
#: The KITTI folder of each split.
FOLDER_OF_SPLIT: dict[str, str] = {"train": "training", "val": "training", "test": "testing"}
KITTI_TYPE_OF_ACTOR: dict[str, str] = {"car": "Car", "van": "Van", "truck": "Truck", "bus": "Misc",
                                       "motorcycle": "Misc", "bicycle": "Cyclist", "pedestrian": "Pedestrian"}
KITTI_TYPE_OF_CLASS: dict[int, str] = {1: "Car", 2: "Pedestrian"}
#: The label class (1 vehicle, 2 pedestrian/cyclist) of each KITTI type written.
CLASS_OF_KITTI_TYPE: dict[str, int] = {"Car": 1, "Van": 1, "Truck": 1, "Misc": 1, "Cyclist": 2, "Pedestrian": 2}
#: What a truth box a person could not see (``perceivable`` false) is written as.
DONT_CARE = "DontCare"
#: Visibility at or above which a box is KITTI occlusion level 0 (fully visible), and level 1 (partly occluded).
OCCLUSION_VISIBILITY: tuple[float, float] = (0.8, 0.4)
LABEL_SOURCES: tuple[str, ...] = ("truth", "auto")
_UNKNOWN_3D = (-1.0, -1.0, -1.0, -1000.0, -1000.0, -1000.0, -10.0)


def occlusion_level(visibility: float) -> int:
    """KITTI's occlusion level of a box with ``visibility`` in [0, 1]: 0 fully visible, 1 partly, 2 largely."""
    hi, lo = OCCLUSION_VISIBILITY
    return 0 if visibility >= hi else 1 if visibility >= lo else 2


def _num(v: float) -> str:
    return repr(float(v))


#: What :func:`export_kitti` wrote (frames and label lines per split): the summary every dataset export gives.
KittiSummary = ExportSummary


def _drives(dataset: Dataset, drives_dir: Path | None) -> dict[str, Drive]:
    """The dataset's drives by name (module docstring), each opened and checked."""
    out: dict[str, Drive] = {}
    for k, info in enumerate(dataset.manifest.get("drives", [])):
        name = str(info.get("name"))
        candidates = [dataset.drive_path(k)] if info.get("path") else []
        if drives_dir is not None:
            candidates.insert(0, drives_dir / name)
        found = next((c for c in candidates if (c / MANIFEST).is_file()), None)
        if found is None:
            where = " or ".join(str(c) for c in candidates) or "no path recorded"
            raise DataError(f"{dataset.path / MANIFEST}: drives[{k}]: drive {name!r} not found ({where}): the "
                            "calibration and 3-D boxes come from it; give the folder holding it with --drives")
        out[name] = open_drive(found)
    return out


def calib_text(drive: Drive, factor: float, top_px: float) -> str:
    """The KITTI calib file of a dataset image cut from camera A of ``drive``'s rig (module docstring)."""
    rig = drive.rig
    i = rig.camera_a.intrinsics
    P = np.array([[i.fx_px / factor, 0.0, i.cx_px / factor, 0.0], [0.0, i.fy_px / factor, (i.cy_px - top_px) / factor,
                  0.0], [0.0, 0.0, 1.0, 0.0]])
    T_cam_from_radar = rig.T_camA_from_radar
    T_radar_from_ego = np.linalg.inv(rig.radar.T_ego_from_sensor_array)

    def row(name: str, m: np.ndarray) -> str:
        return f"{name}: " + " ".join(_num(v) for v in np.asarray(m, dtype=np.float64).reshape(-1))

    lines = [row(f"P{k}", P) for k in range(4)]
    lines += [row("R0_rect", np.eye(3)), row("Tr_velo_to_cam", T_cam_from_radar[:3]),
              row("Tr_imu_to_velo", T_radar_from_ego[:3])]
    if i.has_distortion:  # the image is as the lens recorded it: its OpenCV coefficients, after KITTI's lines
        lines.append(row("D2", i.dist_coeffs))
    return "\n".join(lines) + "\n"


def _truth_3d(drive: Drive, frame: int, actor_id: int) -> tuple[float, ...]:
    """``h w l x y z ry alpha`` of actor ``actor_id`` in camera A's frame ``frame`` (module docstring)."""
    truth = drive.truth_camera(drive.rig.camera_a.name)
    r = truth.rows_of_frame(frame)
    hits = np.flatnonzero(truth.actor_id[r] == actor_id)
    if hits.size == 0:
        return (*_UNKNOWN_3D, -10.0)
    k = r.start + int(hits[0])
    length, width, height = (float(v) for v in truth.size_m[k])
    centre = truth.center_cam_m[k]
    R = drive.rig.camera_a.T_sensor_from_ego[:3, :3]
    up = R @ np.array([0.0, 0.0, 1.0])  # the box's up axis (world z ~ ego z) in camera axes
    x, y, z = (float(v) for v in centre - 0.5 * height * up)  # the bottom centre
    yaw = float(truth.yaw_ego_rad[k])
    d = R @ np.array([math.cos(yaw), math.sin(yaw), 0.0])  # the heading in camera axes
    ry = -math.atan2(d[2], d[0])
    alpha = (ry - math.atan2(x, z) + math.pi) % (2 * math.pi) - math.pi
    return height, width, length, x, y, z, ry, alpha


def kitti_box(box_xyxy: Sequence[float], width_px: int, height_px: int) -> list[float]:
    """A dataset box (continuous, in [0, W] x [0, H]) as KITTI's pixel box: within [0, W-1] x [0, H-1], the
    index range of the image's pixels that KITTI's devkit and its consumers assume (x2 and y2 are clipped
    to the last pixel; nothing else changes)."""
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    w1, h1 = float(width_px - 1), float(height_px - 1)
    return [min(max(x1, 0.0), w1), min(max(y1, 0.0), h1), min(max(x2, 0.0), w1), min(max(y2, 0.0), h1)]


def label_lines(annotations: Sequence[Mapping[str, Any]], source: str, drive: Drive | None, frame: int,
                size_px: tuple[int, int] | None = None) -> list[str]:
    """The label_2 lines of one image's COCO annotations (``source`` "truth" or "auto"; module docstring):
    the objects in the order of the annotations, then the ``DontCare`` regions, last, as KITTI lists them
    (OpenPCDet's and mmdet3d's info builders take the first N rows as the N objects). ``size_px`` (W, H) of
    the image: boxes are kept within [0, W-1] x [0, H-1] (:func:`kitti_box`)."""
    lines, dont_care = [], []
    boxes = xywh_to_xyxy([a["bbox"] for a in annotations])
    if size_px is not None:
        boxes = [kitti_box(b, *size_px) for b in boxes]
    for a, box in zip(annotations, boxes, strict=True):
        if source == "truth" and a.get("perceivable") is False:  # in the truth, marked: KITTI's DontCare region
            dont_care.append(" ".join([DONT_CARE, "-1", "-1", "-10", *(_num(v) for v in box), "-1", "-1", "-1",
                                       "-1000", "-1000", "-1000", "-10"]))
            continue
        if source == "truth":
            kitti_type = KITTI_TYPE_OF_ACTOR.get(str(a.get("actor_class")),
                                                 KITTI_TYPE_OF_CLASS.get(int(a["category_id"]), "Misc"))
            truncated, occluded = float(a.get("truncation", -1.0)), occlusion_level(float(a.get("visibility", 0.0)))
            h, w, length, x, y, z, ry, alpha = (_truth_3d(drive, frame, int(a["actor_id"]))
                                                if drive is not None and "actor_id" in a else (*_UNKNOWN_3D, -10.0))
            extra = ""
        else:
            kitti_type = KITTI_TYPE_OF_CLASS.get(int(a["category_id"]), "Misc")
            truncated, occluded = -1.0, 3
            h, w, length, x, y, z, ry = _UNKNOWN_3D
            alpha = -10.0
            extra = " " + _num(a.get("score", 1.0))
        fields = [kitti_type, _num(truncated), str(occluded), _num(alpha), *(_num(v) for v in box),
                  *(_num(v) for v in (h, w, length, x, y, z, ry))]
        lines.append(" ".join(fields) + extra)
    return lines + dont_care


def radar_points(scans: RadarScans, t_ns: int) -> np.ndarray:
    """The radar scan nearest in time to ``t_ns`` as KITTI velodyne points (module docstring): (N, 4) float32."""
    if scans.n_scans == 0:
        return np.zeros((0, 4), dtype=np.float32)
    s = int(nearest_index(scans.t_ns, np.array([t_ns], dtype=np.int64))[0])
    rows = scans.rows_of_scan(s)
    r = scans.range_m[rows].astype(np.float64)
    az = scans.azimuth_rad[rows].astype(np.float64)
    return np.stack([r * np.cos(az), r * np.sin(az), np.zeros_like(r), scans.amplitude_db[rows].astype(np.float64)],
                    axis=1).astype(np.float32)


def _grouped(coco: Mapping[str, Any]) -> dict[int, list[dict[str, Any]]]:
    out: dict[int, list[dict[str, Any]]] = {}
    for a in coco.get("annotations", []):
        out.setdefault(int(a["image_id"]), []).append(a)
    return out


def _crop(dataset: Dataset) -> tuple[float, float]:
    try:
        return float(dataset.settings["downscale_factor"]), float(dataset.settings["crop_rows_px"][0])
    except (KeyError, IndexError, TypeError, ValueError):
        raise DataError(f"{dataset.path / MANIFEST}: settings: no downscale_factor and crop_rows_px "
                        "(needed for the calibration of the dataset images)") from None


def export_kitti(dataset: Dataset, out: str | Path, *, labels: str = "truth", drives_dir: str | Path | None = None,
                 force: bool = False, progress: bool = False) -> KittiSummary:
    """Write ``dataset`` in the KITTI object layout at ``out`` (the module docstring); ``progress``: a bar over
    the frames (a line every 30 s in a log, :mod:`rvd.progress`)."""
    if labels not in LABEL_SOURCES:
        raise UserError(f"--labels: must be one of {', '.join(LABEL_SOURCES)}, got {labels!r}")
    if labels == "truth" and not all(d.get("has_truth") for d in dataset.manifest.get("drives", [])):
        raise UserError(f"{dataset.path}: --labels truth: the dataset was labelled from drives without truth "
                        "(use --labels auto)")
    drives = _drives(dataset, Path(drives_dir) if drives_dir is not None else None)
    factor, top = _crop(dataset)
    calibs = {name: calib_text(d, factor, top).encode() for name, d in drives.items()}
    scans = {name: d.radar_scans() for name, d in drives.items()}
    index = {"training": 0, "testing": 0}
    frames_out: list[dict[str, Any]] = []
    image_sets: dict[str, list[str]] = {s: [] for s in SPLITS}
    n_boxes = dict.fromkeys(SPLITS, 0)
    with FolderWriter(out, KITTI_KIND, force=force) as writer:  # the output is checked first, then the warnings
        for split in SPLITS:
            if not dataset.manifest["splits"].get(split):
                print(f"rvd export: {shown(dataset.path)}: split {split} is empty: ImageSets/{split}.txt will list no "
                      "frame", file=sys.stderr)
        bar = progress_bar(total=sum(int(dataset.manifest["splits"].get(s) or 0) for s in SPLITS),
                           desc=f"kitti {dataset.path.name}", unit="frame", enabled=progress)
        for split in SPLITS:
            sp = dataset.split(split)
            coco_path = dataset.truth_path(split) if labels == "truth" else dataset.labels_path(split)
            by_image = _grouped(read_json(coco_path))
            folder = FOLDER_OF_SPLIT[split]
            for i in range(len(sp)):
                record = sp.frames[i]
                drive_name, frame = str(record["drive"]), int(record["frame_index"])
                if drive_name not in drives:
                    raise DataError(f"{sp.dir / 'frames.json'}: frame {i}: drive {drive_name!r} is not among the "
                                    f"dataset's drives ({', '.join(drives)})")
                name = f"{index[folder]:06d}"
                index[folder] += 1
                lines = label_lines(by_image.get(int(record["image_id"]), []), labels, drives[drive_name], frame,
                                    (dataset.width_px, dataset.height_px))
                n_boxes[split] += len(lines)
                writer.put(f"{folder}/image_2/{name}.png", png_bytes(np.ascontiguousarray(sp.rgb[i])))
                writer.put(f"{folder}/label_2/{name}.txt", "".join(f"{line}\n" for line in lines).encode())
                writer.put(f"{folder}/calib/{name}.txt", calibs[drive_name])
                writer.put(f"{folder}/radar_2/{name}.npy", npy_bytes(np.ascontiguousarray(sp.radar[i])))
                points = radar_points(scans[drive_name], int(record["t_ns"]))
                writer.put(f"{folder}/velodyne/{name}.bin", points.tobytes())
                image_sets[split].append(name)
                frames_out.append({"folder": folder, "index": name, "split": split, **record})
                bar.update(1)
        bar.close()
        for split, names in image_sets.items():
            writer.put(f"ImageSets/{split}.txt", "".join(f"{n}\n" for n in names).encode())
        writer.put("rvd_kitti.json", json_bytes({
            "dataset": dataset.path.name, "labels": labels, "frames": frames_out,
            "radar_2": "(H, W, 2) uint8 per frame: channel 0 range, channel 1 range rate (docs/dataset-format.md)",
            "velodyne": "RADAR points, not lidar: float32 (N, 4) x, y, z (radar frame: x forward, y left, z up, m; "
                        "z = 0) and amplitude (dB), of the scan nearest in time (docs/export.md)",
        }))
        frames_by_split = {s: len(v) for s, v in image_sets.items()}
        writer.put("README.md", dataset_card(dataset, export={"format": "kitti", "labels": labels,
                                                               "frames": frames_by_split, "boxes": n_boxes}).encode())
        writer.close({"labels": labels, "frames": frames_by_split})
    return KittiSummary(Path(out), {s: len(v) for s, v in image_sets.items()}, n_boxes, labels)
