"""Emulation of the paper's labelling detector (section III-A): YOLO trained on KITTI.

The paper labels its data with an off-the-shelf YOLO detector: accurate on large objects and
missing most small, distant ones, which is why it adds the long-focal-length camera B (III-B).
The harness cannot run that detector (no weights can be downloaded), so it emulates one from
the camera truth, per image. Everything below is a pure function of (truth arrays, image size,
settings, rng); the model and its defaults are documented in docs/drive-format.md
("detections/") and here.

Detection probability (a logistic curve in the height of the actor's visible box, h px)::

    P(detect) = p_max * sigmoid((h - height_50_px) / height_scale_px) * visibility ** visibility_exponent

and 0 when ``visibility < min_visibility``. Optionally (``contrast_50`` > 0; off by default) a
term in the object's contrast against its background after haze, light and noise (the camera
truth's ``contrast``, docs/cameras.md) multiplies it: ``sigmoid((contrast - contrast_50) /
contrast_scale)``, so that a detector that sees the images misses low-contrast objects in haze
(where the contrast was not measured, the term is 1). With the defaults (h50 = 24 px, scale 5 px) an object
10 px high is found 6% of the time, 16 px 17%, 24 px half the time, 40 px 94% and anything taller
about ``p_max`` = 0.98. The paper's "small" objects (< 0.25% of a 1280x960 image, about 20 x 20 px)
are therefore mostly missed in the wide camera and found in the long one, whose 3.5x focal length
makes them 3.5x taller.

Box noise: each edge of a found box moves by Normal(0, sigma) with
``sigma = box_noise_frac * (1 + box_noise_ref_px / h)`` times the box's width (x edges) or height
(y edges), so relative noise grows as objects shrink (3% plus 0.6 px at the defaults). Boxes are
clipped to the image and kept at least 1 px wide and high.

Class confusion: a found object is reported as the other class with probability
``class_confusion`` (vehicle <-> pedestrian/cyclist).

False positives: Poisson(``fp_per_image``) per image. Of them a share ``fp_clutter_fraction``
sits on clutter (jittered boxes of static roadside objects in view, when the caller gives them),
the rest are boxes of log-uniform height in [fp_min_height_px, fp_max_height_px] at uniform
positions, with a vehicle-like (w/h 1.0-2.0) or pedestrian-like (0.3-0.6) aspect ratio.

Scores: P(O) is the sigmoid of a normal logit, mean ``tp_logit_mean + tp_logit_per_scale * z``
(z = (h - height_50_px) / height_scale_px clipped to [-3, 3]: larger objects are more confident) for
true detections and ``fp_logit_mean`` for false ones, std ``logit_std`` for both; true detections
outrank false ones on average. P(C|O) is that of the reported class, in [0.5, 1] (two classes):
``0.5 + 0.5 * Beta`` with Beta(5, 1.5) when the class is right, Beta(1.5, 3) when confused and
Beta(2, 2) for false positives.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rvd.boxes import clip as clip_boxes
from rvd.drive import LABEL_CLASSES, PEDESTRIAN_CYCLIST, VEHICLE, Detections
from rvd.typed_config import FieldError, bounded, check_fields


@dataclass(frozen=True)
class DetectorSettings:
    """``[detector]`` of a scenario: the emulated labelling detector (module docstring).

    ``cameras``: the cameras it runs on (A and B, as in the paper). Pixel sizes are pixels of the
    image the detector is given, whatever the rig's scale.
    """

    enabled: bool = True
    cameras: tuple[str, ...] = ("camera_a", "camera_b")
    height_50_px: float = bounded(24.0, gt=0.0)
    height_scale_px: float = bounded(5.0, gt=0.0)
    p_max: float = bounded(0.98, ge=0.0, le=1.0)
    min_visibility: float = bounded(0.1, ge=0.0, le=1.0)
    visibility_exponent: float = bounded(1.0, ge=0.0, le=100.0)
    box_noise_frac: float = bounded(0.03, ge=0.0, le=100.0)
    box_noise_ref_px: float = bounded(20.0, ge=0.0, le=100.0)
    class_confusion: float = bounded(0.05, ge=0.0, le=1.0)
    #: The contrast term (module docstring): 0 turns it off.
    contrast_50: float = bounded(0.0, ge=0.0, le=10.0)
    contrast_scale: float = bounded(0.03, gt=0.0, le=10.0)
    fp_per_image: float = bounded(0.5, ge=0.0, le=100.0)
    fp_clutter_fraction: float = bounded(0.3, ge=0.0, le=1.0)
    fp_min_height_px: float = bounded(8.0, gt=0.0)
    #: At least ``fp_min_height_px``.
    fp_max_height_px: float = 80.0
    fp_vehicle_fraction: float = bounded(0.7, ge=0.0, le=1.0)
    tp_logit_mean: float = 1.5
    tp_logit_per_scale: float = bounded(0.4, ge=0.0, le=100.0)
    fp_logit_mean: float = -0.5
    logit_std: float = bounded(1.0, gt=0.0)

    def __post_init__(self) -> None:
        check_fields(self)
        known = ("camera_a", "camera_b", "camera_right")
        for cam in self.cameras:
            if cam not in known:
                raise FieldError("cameras", f"unknown camera {cam!r} (known: {', '.join(known)})")
        if len(set(self.cameras)) != len(self.cameras):
            raise FieldError("cameras", "listed twice")
        if not self.fp_max_height_px >= self.fp_min_height_px:
            raise FieldError("fp_max_height_px", f"must be >= fp_min_height_px ({self.fp_min_height_px}), "
                             f"got {self.fp_max_height_px}")

    def p_detect(self, height_px: np.ndarray, visibility: np.ndarray | float = 1.0) -> np.ndarray:
        """P(detect) (N,) for visible-box heights (N,) px and visibilities (N,) in [0, 1]."""
        h = np.asarray(height_px, dtype=np.float64)
        v = np.broadcast_to(np.asarray(visibility, dtype=np.float64), h.shape)
        p = self.p_max / (1.0 + np.exp(-(h - self.height_50_px) / self.height_scale_px))
        p = p * np.clip(v, 0.0, 1.0) ** self.visibility_exponent
        return np.where(v < self.min_visibility, 0.0, p)


def contrast_factor(contrast: np.ndarray, settings: DetectorSettings) -> np.ndarray:
    """The contrast term (N,) in (0, 1] of P(detect) for contrasts (N,); exactly 1 where the term is
    off (``contrast_50`` = 0) or the contrast was not measured (negative or NaN)."""
    c = np.asarray(contrast, dtype=np.float64)
    if settings.contrast_50 <= 0.0:
        return np.ones(c.shape)
    known = np.isfinite(c) & (c >= 0.0)
    return np.where(known, _sigmoid((np.where(known, c, 0.0) - settings.contrast_50) / settings.contrast_scale), 1.0)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def _fix_boxes(boxes: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    """Clip (N, 4) boxes to the image and keep them at least 1 px wide and high."""
    b = clip_boxes(boxes, width_px, height_px)
    w_min, h_min = min(1.0, width_px), min(1.0, height_px)
    x1 = np.minimum(b[:, 0], width_px - w_min)
    y1 = np.minimum(b[:, 1], height_px - h_min)
    x2 = np.maximum(b[:, 2], x1 + w_min)
    y2 = np.maximum(b[:, 3], y1 + h_min)
    return np.column_stack([x1, y1, x2, y2])


@dataclass(frozen=True)
class EmulatedDetections:
    """The detector's output with what only the harness knows: which truth row each box came from.

    ``detections`` as written to the drive; ``truth_row`` (M,) int64, per detection row the row of
    the truth it came from, -1 for a false positive.
    """

    detections: Detections
    truth_row: np.ndarray


def emulate_detections(frames: np.ndarray, frame_index: np.ndarray, boxes_xyxy_px: np.ndarray,
                       class_id: np.ndarray, visibility: np.ndarray, *, width_px: int, height_px: int,
                       settings: DetectorSettings, rng: np.random.Generator,
                       clutter_frame_index: np.ndarray | None = None,
                       clutter_boxes_xyxy_px: np.ndarray | None = None) -> EmulatedDetections:
    """Emulated detections for the images ``frames`` (K,) int64 of one camera.

    Truth, one row per visible actor (N rows): ``frame_index`` (N,) int64 (each in ``frames``),
    ``boxes_xyxy_px`` (N, 4) the tight box of the visible pixels, ``class_id`` (N,) 1 vehicle or 2
    pedestrian/cyclist, ``visibility`` (N,) in [0, 1]. Optional clutter (C rows): boxes (C, 4) of
    static roadside objects in view and their frame indices (C,), where some false positives land.
    Image size ``width_px`` x ``height_px``. Vectorised over all frames; deterministic in ``rng``.
    The steps: the true detections (:func:`_true_detections`), the false positives
    (:func:`_false_positives`), both merged and ordered by frame.
    """
    frames = np.asarray(frames, dtype=np.int64)
    fi = np.asarray(frame_index, dtype=np.int64)
    boxes = np.asarray(boxes_xyxy_px, dtype=np.float64).reshape(-1, 4)
    cls = np.asarray(class_id, dtype=np.int64)
    vis = np.asarray(visibility, dtype=np.float64)
    if not (fi.shape[0] == boxes.shape[0] == cls.shape[0] == vis.shape[0]):
        raise ValueError("frame_index: truth arrays must have the same number of rows")
    tp = _true_detections(fi, boxes, cls, vis, width_px, height_px, settings, rng)
    clutter = None
    if clutter_boxes_xyxy_px is not None and clutter_frame_index is not None and len(clutter_frame_index):
        clutter = (np.asarray(clutter_frame_index, dtype=np.int64),
                   np.asarray(clutter_boxes_xyxy_px, dtype=np.float64).reshape(-1, 4))
    fp = _false_positives(frames, clutter, width_px, height_px, settings, rng)

    # Merge, ordered by frame (stable: true detections first within a frame).
    order = np.argsort(np.concatenate([tp.frame_index, fp.frame_index]), kind="stable")

    def merged(name: str) -> np.ndarray:
        return np.concatenate([getattr(tp, name), getattr(fp, name)])[order]

    det = Detections(frames=frames, frame_index=merged("frame_index"), boxes_xyxy_px=merged("boxes_xyxy_px"),
                     p_object=merged("p_object"), class_id=merged("class_id"),
                     p_class_given_object=merged("p_class_given_object"))
    return EmulatedDetections(detections=det, truth_row=merged("truth_row").astype(np.int64))


@dataclass(frozen=True)
class _Rows:
    """Detections of one kind (true or false), (M,) each (boxes (M, 4)), with their truth rows (-1: none)."""

    frame_index: np.ndarray
    boxes_xyxy_px: np.ndarray
    p_object: np.ndarray
    class_id: np.ndarray
    p_class_given_object: np.ndarray
    truth_row: np.ndarray


def _true_detections(fi: np.ndarray, boxes: np.ndarray, cls: np.ndarray, vis: np.ndarray, width_px: int,
                     height_px: int, s: DetectorSettings, rng: np.random.Generator) -> _Rows:
    """The truth rows the detector finds: noisy boxes, some with the other class, and their confidences."""
    h = boxes[:, 3] - boxes[:, 1]
    w = boxes[:, 2] - boxes[:, 0]
    found = rng.random(fi.shape[0]) < s.p_detect(h, vis)
    rows = np.flatnonzero(found)
    bh, bw = h[rows], w[rows]
    sigma = s.box_noise_frac * (1.0 + s.box_noise_ref_px / np.maximum(bh, 1e-6))
    noise = rng.standard_normal((rows.size, 4)) * (sigma[:, None] * np.column_stack([bw, bh, bw, bh]))
    tp_boxes = _fix_boxes(boxes[rows] + noise, width_px, height_px)
    confused = rng.random(rows.size) < s.class_confusion
    tp_cls = np.where(confused, np.where(cls[rows] == VEHICLE, PEDESTRIAN_CYCLIST, VEHICLE), cls[rows])
    z = np.clip((bh - s.height_50_px) / s.height_scale_px, -3.0, 3.0)
    tp_p_obj = _sigmoid(s.tp_logit_mean + s.tp_logit_per_scale * z + s.logit_std * rng.standard_normal(rows.size))
    tp_p_cls = 0.5 + 0.5 * np.where(confused, rng.beta(1.5, 3.0, rows.size), rng.beta(5.0, 1.5, rows.size))
    return _Rows(frame_index=fi[rows], boxes_xyxy_px=tp_boxes, p_object=tp_p_obj, class_id=tp_cls,
                 p_class_given_object=tp_p_cls, truth_row=rows)


def _false_positives(frames: np.ndarray, clutter: tuple[np.ndarray, np.ndarray] | None, width_px: int,
                     height_px: int, s: DetectorSettings, rng: np.random.Generator) -> _Rows:
    """A Poisson count per image, anywhere, some on clutter ((frame indices (C,), boxes (C, 4)) or None)."""
    counts = rng.poisson(s.fp_per_image, frames.size)
    fp_frame = np.repeat(frames, counts)
    n_fp = fp_frame.size
    fp_h = np.exp(rng.uniform(np.log(s.fp_min_height_px), np.log(s.fp_max_height_px), n_fp))
    fp_vehicle = rng.random(n_fp) < s.fp_vehicle_fraction
    aspect = np.where(fp_vehicle, rng.uniform(1.0, 2.0, n_fp), rng.uniform(0.3, 0.6, n_fp))
    fp_w = fp_h * aspect
    cx = rng.uniform(0.0, width_px, n_fp)
    cy = rng.uniform(0.0, height_px, n_fp)
    fp_boxes = np.column_stack([cx - fp_w / 2, cy - fp_h / 2, cx + fp_w / 2, cy + fp_h / 2])
    on_clutter = rng.random(n_fp) < s.fp_clutter_fraction
    pick = rng.random(n_fp)
    jitter = rng.standard_normal((n_fp, 4)) * 0.1
    if clutter is not None:
        cfi, cbox = clutter
        order = np.argsort(cfi, kind="stable")
        cfi, cbox = cfi[order], cbox[order]
        lo = np.searchsorted(cfi, fp_frame, side="left")
        hi = np.searchsorted(cfi, fp_frame, side="right")
        has = on_clutter & (hi > lo)
        j = np.minimum(lo + (pick * (hi - lo)).astype(np.int64), np.maximum(hi - 1, 0))[has]
        cb = cbox[j]
        size = np.column_stack([cb[:, 2] - cb[:, 0], cb[:, 3] - cb[:, 1]] * 2)
        fp_boxes[has] = cb + jitter[has] * size
    fp_boxes = _fix_boxes(fp_boxes, width_px, height_px)
    fp_cls = np.where(fp_vehicle, VEHICLE, PEDESTRIAN_CYCLIST)
    fp_p_obj = _sigmoid(s.fp_logit_mean + s.logit_std * rng.standard_normal(n_fp))
    fp_p_cls = 0.5 + 0.5 * rng.beta(2.0, 2.0, n_fp)
    return _Rows(frame_index=fp_frame, boxes_xyxy_px=fp_boxes, p_object=fp_p_obj, class_id=fp_cls,
                 p_class_given_object=fp_p_cls, truth_row=np.full(n_fp, -1, dtype=np.int64))


def emulate_frames(frames: np.ndarray, frame_index: np.ndarray, boxes_xyxy_px: np.ndarray, class_id: np.ndarray,
                   visibility: np.ndarray, *, width_px: int, height_px: int, settings: DetectorSettings,
                   frame_rng: Callable[[int], np.random.Generator],
                   clutter_frame_index: np.ndarray | None = None,
                   clutter_boxes_xyxy_px: np.ndarray | None = None) -> EmulatedDetections:
    """:func:`emulate_detections` frame by frame, frame ``i`` drawing from ``frame_rng(i)`` alone.

    Same arguments as :func:`emulate_detections` (rows sorted by frame or not); the detections of a
    frame depend only on that frame's truth and Generator, never on which other frames are given,
    so a drive that renders every frame and one that renders only the selected frames get the
    same detections on the frames both have. ``truth_row`` indexes the given truth rows.
    """
    frames = np.asarray(frames, dtype=np.int64)
    fi = np.asarray(frame_index, dtype=np.int64)
    boxes = np.asarray(boxes_xyxy_px, dtype=np.float64).reshape(-1, 4)
    cls, vis = np.asarray(class_id, dtype=np.int64), np.asarray(visibility, dtype=np.float64)
    order = np.argsort(fi, kind="stable")
    lo, hi = np.searchsorted(fi[order], frames, "left"), np.searchsorted(fi[order], frames, "right")
    cfi = np.zeros(0, np.int64) if clutter_frame_index is None else np.asarray(clutter_frame_index, np.int64)
    cbox = np.zeros((0, 4)) if clutter_boxes_xyxy_px is None else \
        np.asarray(clutter_boxes_xyxy_px, dtype=np.float64).reshape(-1, 4)
    c_order = np.argsort(cfi, kind="stable")
    c_lo, c_hi = np.searchsorted(cfi[c_order], frames, "left"), np.searchsorted(cfi[c_order], frames, "right")
    parts: list[Detections] = []
    truth_rows: list[np.ndarray] = []
    for k, f in enumerate(frames):
        rows = order[lo[k]:hi[k]]
        crow = c_order[c_lo[k]:c_hi[k]]
        one = emulate_detections(frames[k:k + 1], fi[rows], boxes[rows], cls[rows], vis[rows], width_px=width_px,
                                 height_px=height_px, settings=settings, rng=frame_rng(int(f)),
                                 clutter_frame_index=cfi[crow], clutter_boxes_xyxy_px=cbox[crow])
        parts.append(one.detections)
        truth_rows.append(np.where(one.truth_row >= 0, rows[np.maximum(one.truth_row, 0)], -1) if rows.size
                          else one.truth_row)
    def cat(name: str, tail: tuple[int, ...] = ()) -> np.ndarray:
        arrays = [getattr(d, name) for d in parts]
        return np.concatenate(arrays) if arrays else np.zeros((0, *tail))

    det = Detections(frames=frames, frame_index=cat("frame_index"), boxes_xyxy_px=cat("boxes_xyxy_px", (4,)),
                     p_object=cat("p_object"), class_id=cat("class_id"),
                     p_class_given_object=cat("p_class_given_object"))
    return EmulatedDetections(detections=det, truth_row=np.concatenate(truth_rows).astype(np.int64)
                              if truth_rows else np.zeros(0, np.int64))


def emulate_image(boxes_xyxy_px: np.ndarray, class_id: np.ndarray, visibility: np.ndarray, *, width_px: int,
                  height_px: int, settings: DetectorSettings, rng: np.random.Generator,
                  clutter_boxes_xyxy_px: np.ndarray | None = None) -> EmulatedDetections:
    """:func:`emulate_detections` for one image (its frame index is 0)."""
    n = np.asarray(class_id).shape[0]
    clutter = None if clutter_boxes_xyxy_px is None else np.asarray(clutter_boxes_xyxy_px).reshape(-1, 4)
    return emulate_detections(np.zeros(1, np.int64), np.zeros(n, np.int64), boxes_xyxy_px, class_id, visibility,
                              width_px=width_px, height_px=height_px, settings=settings, rng=rng,
                              clutter_frame_index=None if clutter is None else np.zeros(len(clutter), np.int64),
                              clutter_boxes_xyxy_px=clutter)


__all__ = ["LABEL_CLASSES", "DetectorSettings", "EmulatedDetections", "emulate_detections", "emulate_frames",
           "emulate_image"]
