"""Per-camera-frame ground truth: what each actor looks like in one camera's image.

:class:`CameraTruth` holds one row per actor that is visible enough (see
:class:`~sensors.render.config.CameraSettings`): the tight box around its visible pixels
(from the instance render), its visibility and truncation, class, actor id and its 3-D
box in the camera frame. The pure-numpy helpers here (box corners, the near-plane
clipped projection of a 3-D box, truncation) are what the renderer uses; they need no
OpenGL. Frames and units as in :mod:`rvd.geometry`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from rvd import geometry
from sim.state import ACTOR_CLASSES

#: Corner signs of a box about its footprint centre (x forward, y left, z up; z from 0 to h).
_CORNER_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (0, 1)], dtype=np.float64)
#: The 12 edges of a box as pairs of indices into :data:`_CORNER_SIGNS` order.
_EDGES = np.array([[i, j] for i in range(8) for j in range(i + 1, 8)
                   if np.sum(_CORNER_SIGNS[i] != _CORNER_SIGNS[j]) == 1], dtype=np.int64)


@dataclass(frozen=True)
class CameraTruth:
    """Truth of one camera frame; arrays over the M actors that got a box.

    ``actor_ids`` (M,) int64 (negative: parked vehicles of the static world);
    ``classes`` (M,) int64 indices into ``sim.state.ACTOR_CLASSES``;
    ``boxes_xyxy_px`` (M, 4) float64, the tight box of the actor's visible pixels in the
    image's convention (edges at integers, 0 <= x1 < x2 <= W);
    ``visibility`` (M,) float64 in (0, 1], visible pixels over the pixels the actor would
    cover inside the image if nothing occluded it; ``visible_px`` (M,) int64;
    ``truncation`` (M,) float64 in [0, 1), the share of the projected 3-D box's bounding
    rectangle that lies outside the image (the box is first clipped to the near plane);
    ``box3d_centre_cam_m`` (M, 3) centre of the 3-D box (footprint centre lifted by h/2),
    OpenCV camera frame; ``box3d_size_m`` (M, 3) length, width, height;
    ``box3d_yaw_rad`` (M,) the actor's heading in the ego frame (counter-clockwise seen from
    above, 0 = the ego's heading; the box's up axis is world z); ``box3d_corners_cam_m``
    (M, 8, 3) its corners in the camera frame; ``range_m`` (M,) distance from the camera
    centre to the box centre; ``depth_m`` (M,) the box centre's depth (z) in the camera.
    """

    actor_ids: np.ndarray
    classes: np.ndarray
    boxes_xyxy_px: np.ndarray
    visibility: np.ndarray
    visible_px: np.ndarray
    truncation: np.ndarray
    box3d_centre_cam_m: np.ndarray
    box3d_size_m: np.ndarray
    box3d_yaw_rad: np.ndarray
    box3d_corners_cam_m: np.ndarray
    range_m: np.ndarray
    depth_m: np.ndarray

    def __len__(self) -> int:
        return int(self.actor_ids.shape[0])

    def index_of(self, actor_id: int) -> int | None:
        """The row of ``actor_id``, or None when it has no box in this frame."""
        hits = np.flatnonzero(self.actor_ids == actor_id)
        return int(hits[0]) if len(hits) else None

    @staticmethod
    def empty() -> CameraTruth:
        z = np.zeros(0)
        return CameraTruth(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 4)), z, np.zeros(0, np.int64),
                           z, np.zeros((0, 3)), np.zeros((0, 3)), z, np.zeros((0, 8, 3)), z, z)


def box_corners_world(pose: np.ndarray, size_m: np.ndarray) -> np.ndarray:
    """Corners (N, 8, 3), world frame, of boxes on footprint-centre poses (N, 4) x, y, z, yaw
    with sizes (N, 3) l, w, h."""
    pose = np.asarray(pose, dtype=np.float64).reshape(-1, 4)
    size = np.asarray(size_m, dtype=np.float64).reshape(-1, 3)
    local = _CORNER_SIGNS[None] * np.concatenate([size[:, :2] / 2, size[:, 2:]], axis=1)[:, None, :]
    c, s = np.cos(pose[:, 3])[:, None], np.sin(pose[:, 3])[:, None]
    x = c * local[..., 0] - s * local[..., 1] + pose[:, 0:1]
    y = s * local[..., 0] + c * local[..., 1] + pose[:, 1:2]
    z = local[..., 2] + pose[:, 2:3]
    return np.stack([x, y, z], axis=-1)


def projected_rects(K: np.ndarray, corners_cam: np.ndarray, znear_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounding rectangles (N, 4) x1, y1, x2, y2 px of boxes' corners (N, 8, 3) in a camera
    (OpenCV frame), after clipping each box to the plane z = ``znear_m``: the rectangle is
    that of the corners in front of the plane plus the points where the box's edges cross
    it. Returns ``(rects, valid)``; ``valid`` (N,) is False for boxes wholly behind it."""
    c = np.asarray(corners_cam, dtype=np.float64)
    n = c.shape[0]
    a, b = c[:, _EDGES[:, 0]], c[:, _EDGES[:, 1]]  # (N, 12, 3)
    za, zb = a[..., 2] - znear_m, b[..., 2] - znear_m
    crosses = (za * zb) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(crosses, za / (za - zb), 0.0)
    cut = a + t[..., None] * (b - a)
    cut[..., 2] = znear_m
    points = np.concatenate([c, cut], axis=1)  # (N, 20, 3)
    ok = np.concatenate([c[..., 2] >= znear_m, crosses], axis=1)
    uv, _ = geometry.project_points(K, points.reshape(-1, 3))
    uv = uv.reshape(n, 20, 2)
    uv[~ok] = np.nan
    valid = ok.any(axis=1)
    rects = np.full((n, 4), np.nan)
    if valid.any():
        with np.errstate(invalid="ignore"):
            rects[valid, :2] = np.nanmin(uv[valid], axis=1)
            rects[valid, 2:] = np.nanmax(uv[valid], axis=1)
    return rects, valid


def truncation(rects: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    """Share (N,) of each rectangle (N, 4) outside the image [0, W] x [0, H]."""
    r = np.asarray(rects, dtype=np.float64).reshape(-1, 4)
    area = np.maximum(r[:, 2] - r[:, 0], 0) * np.maximum(r[:, 3] - r[:, 1], 0)
    iw = np.clip(np.minimum(r[:, 2], width_px) - np.maximum(r[:, 0], 0), 0, None)
    ih = np.clip(np.minimum(r[:, 3], height_px) - np.maximum(r[:, 1], 0), 0, None)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(area > 0, 1.0 - iw * ih / area, 1.0)
    return np.clip(out, 0.0, 1.0)


#: Quick-look colours (RGB) per class.
_CLASS_RGB = {"car": (255, 60, 60), "van": (255, 160, 40), "truck": (255, 230, 40), "bus": (200, 80, 255),
              "motorcycle": (40, 220, 255), "bicycle": (60, 255, 120), "pedestrian": (40, 120, 255)}


def draw_truth(rgb: np.ndarray, truth: CameraTruth, *, label: bool = True) -> np.ndarray:
    """A copy of ``rgb`` (H, W, 3) uint8 with each truth box drawn in its class colour and,
    where ``label`` and the box is at least 10 px tall, ``id class visibility`` above it."""
    out = np.ascontiguousarray(rgb).copy()
    thick = 1 if out.shape[1] < 800 else 2
    for i in range(len(truth)):
        x1, y1, x2, y2 = truth.boxes_xyxy_px[i]
        name = ACTOR_CLASSES[int(truth.classes[i])]
        colour = _CLASS_RGB[name]
        # Box edges lie on pixel edges; the outline goes through the outermost box pixels.
        cv2.rectangle(out, (int(x1), int(y1)), (int(x2) - 1, int(y2) - 1), colour, thick)
        if label and y2 - y1 >= 10:  # tiny boxes stay unlabelled, or labels bury the horizon
            text = f"{int(truth.actor_ids[i])} {name} {truth.visibility[i]:.2f}"
            cv2.putText(out, text, (int(x1), max(int(y1) - 3, 8)), cv2.FONT_HERSHEY_SIMPLEX, 0.3 * thick,
                        colour, 1, cv2.LINE_AA)
    return out
