"""Combining the wide camera's and the long camera's detections (paper section III-B).

Camera A (wide) is the camera the dataset is made for; camera B (long focal length) sits
next to it with nearly the same optical axis. B's detections are transferred into A with
``H_AB = K_A R_AB K_B^-1`` (paper eq. 1-2: the centres are taken as coincident, which moves
a point at depth Z by at most ``f_A d / Z``, eq. 3). The *joint region* is the part of A's
image that B sees; there B's detections are used, since B resolves it 3.5 times finer.

The rules, in the order they are applied to one frame:

1. **Score threshold.** A detection's score is ``P(O) * P(C|O)``; detections with a score
   below ``score_threshold`` are dropped (in both cameras) before anything else.
2. **B's boxes cut by B's border.** A B box with an edge within ``border_margin_px`` (B's
   pixels) or within ``border_margin_frac`` of its own width (x edges) or height (y edges) of
   B's image border, whichever is larger, is *cut* (the relative part allows for the
   detector's box noise, which grows with the box): the object goes on beyond what B sees, so the box
   is only part of it. If one of A's detections of the same class covers most of the
   transferred cut box (intersection / area of the transferred box >= ``cut_match_fraction``),
   that A box is used instead (it sees the whole object) and the cut B box is dropped; the
   A box is kept even when rule 3 would discard it. Without such an A box the cut B box is
   kept (it is the best label there is), clipped to the joint region.
3. **A's boxes at the border (paper eq. 4).** An A box is discarded when
   ``overlap = area(box AND J) / min(area(box), area(J)) > tau`` (default 0.5), J the joint
   region. The paper writes the box's area as Phi_B, but the rule it states discards
   *A's* detections, so here it is applied to A's boxes: those mostly inside the joint
   region are left to B, those mostly outside are kept.
4. **Transfer.** Every remaining B box goes through ``H_AB`` (the box around its four
   transferred corners) and is clipped to A's image. Through distorting lenses the box's outline is
   undistorted with B's coefficients, moved by ``H_AB`` and distorted with A's (the same holds for the
   joint region, B's image outline in A).

The joint region J is :meth:`rvd.calibration.Rig.joint_region_box`, the largest
axis-aligned box inside B's outline in A (B's outline is a near-rectangle for the small
R_AB of a real mount; the box misses at most a pixel or two along its edges).

Both classes are kept (1 vehicle, 2 pedestrian/cyclist); each output box records its
source camera, "A" or "B".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rvd import boxes as bx
from rvd import geometry
from rvd.calibration import Rig

SOURCE_A, SOURCE_B = "A", "B"


@dataclass(frozen=True)
class CombineSettings:
    """Settings of :func:`combine_detections` (see the module docstring for each rule).

    ``tau``: eq. 4's overlap threshold; ``score_threshold``: minimum P(O) P(C|O);
    ``border_margin_px`` / ``border_margin_frac``: how close to B's image border (B pixels, or a
    fraction of the box's size) an edge makes a B box cut;
    ``cut_match_fraction``: how much of a transferred cut B box an A box must cover to replace it.
    """

    tau: float = 0.5
    score_threshold: float = 0.3
    border_margin_px: float = 2.0
    border_margin_frac: float = 0.05
    cut_match_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.tau <= 1.0:
            raise ValueError(f"tau: must be in [0, 1], got {self.tau}")
        if not 0.0 <= self.score_threshold <= 1.0:
            raise ValueError(f"score_threshold: must be in [0, 1], got {self.score_threshold}")
        if self.border_margin_px < 0:
            raise ValueError(f"border_margin_px: must be >= 0, got {self.border_margin_px}")
        if not 0.0 <= self.border_margin_frac <= 0.5:
            raise ValueError(f"border_margin_frac: must be in [0, 0.5], got {self.border_margin_frac}")
        if not 0.0 < self.cut_match_fraction <= 1.0:
            raise ValueError(f"cut_match_fraction: must be in (0, 1], got {self.cut_match_fraction}")


@dataclass(frozen=True)
class CameraDetections:
    """One frame's detections in one camera: ``boxes_xyxy_px`` (n, 4) float64 in that camera's
    pixels, ``class_id`` (n,) int64, ``p_object`` (n,) and ``p_class_given_object`` (n,) float64."""

    boxes_xyxy_px: NDArray[np.float64]
    class_id: NDArray[np.int64]
    p_object: NDArray[np.float64]
    p_class_given_object: NDArray[np.float64]

    def __post_init__(self) -> None:
        b = bx.as_boxes(self.boxes_xyxy_px)
        object.__setattr__(self, "boxes_xyxy_px", b)
        for name, dtype in (("class_id", np.int64), ("p_object", np.float64), ("p_class_given_object", np.float64)):
            a = np.asarray(getattr(self, name), dtype=dtype).reshape(-1)
            if a.shape[0] != b.shape[0]:
                raise ValueError(f"{name}: {a.shape[0]} values for {b.shape[0]} boxes")
            object.__setattr__(self, name, a)

    @staticmethod
    def from_arrays(boxes_xyxy_px: ArrayLike, class_id: ArrayLike, p_object: ArrayLike,
                    p_class_given_object: ArrayLike) -> CameraDetections:
        return CameraDetections(np.asarray(boxes_xyxy_px, np.float64), np.asarray(class_id),
                                np.asarray(p_object, np.float64), np.asarray(p_class_given_object, np.float64))

    @staticmethod
    def empty() -> CameraDetections:
        return CameraDetections(np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0), np.zeros(0))

    def __len__(self) -> int:
        return int(self.boxes_xyxy_px.shape[0])

    @property
    def scores(self) -> NDArray[np.float64]:
        """P(O) * P(C|O), (n,)."""
        return self.p_object * self.p_class_given_object

    def take(self, keep: NDArray[np.bool_] | NDArray[np.int64]) -> CameraDetections:
        return CameraDetections(self.boxes_xyxy_px[keep], self.class_id[keep], self.p_object[keep],
                                self.p_class_given_object[keep])


@dataclass(frozen=True)
class CombinedLabels:
    """Labels in A's (full-resolution) pixels: ``boxes_xyxy_px`` (n, 4) float64, ``class_id`` (n,)
    int64, ``scores`` (n,) float64 = P(O) P(C|O), ``sources`` (n,) str array of "A" / "B"."""

    boxes_xyxy_px: NDArray[np.float64]
    class_id: NDArray[np.int64]
    scores: NDArray[np.float64]
    sources: NDArray[np.str_]

    def __len__(self) -> int:
        return int(self.boxes_xyxy_px.shape[0])

    def take(self, keep: NDArray[np.bool_] | NDArray[np.int64]) -> CombinedLabels:
        return CombinedLabels(self.boxes_xyxy_px[keep], self.class_id[keep], self.scores[keep], self.sources[keep])


def joint_overlap(boxes_xyxy_px: ArrayLike, joint_xyxy_px: ArrayLike) -> NDArray[np.float64]:
    """Paper eq. 4: ``area(box AND J) / min(area(box), area(J))`` for each box (n,) against J (4,)."""
    b = bx.as_boxes(boxes_xyxy_px)
    j = bx.as_boxes(joint_xyxy_px)
    inter = bx.intersection(b, j)[:, 0]
    denom = np.minimum(bx.area(b), bx.area(j)[0])
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(denom > 0, inter / denom, 0.0)


def cut_by_border(boxes_xyxy_px: ArrayLike, width_px: float, height_px: float, margin_px: float,
                  margin_frac: float = 0.0) -> NDArray[np.bool_]:
    """Whether each box (n, 4) has an edge near the image border (n,) bool: within
    ``max(margin_px, margin_frac * box width)`` for x edges, the same with the height for y edges."""
    b = bx.as_boxes(boxes_xyxy_px)
    mx = np.maximum(margin_px, margin_frac * (b[:, 2] - b[:, 0]))
    my = np.maximum(margin_px, margin_frac * (b[:, 3] - b[:, 1]))
    return (b[:, 0] <= mx) | (b[:, 1] <= my) | (b[:, 2] >= width_px - mx) | (b[:, 3] >= height_px - my)


def transfer_b_to_a(rig: Rig, boxes_b_xyxy_px: ArrayLike) -> NDArray[np.float64]:
    """B's boxes (N, 4) in A's pixels (N, 4), unclipped: the box around the four corners moved by
    ``H_AB = K_A R_AB K_B^-1`` (rule 4). The one transfer labelling uses (the regression gate measures it
    against the truth: docs/ci.md). Through distorting lenses (``calibration.json``'s coefficients) the box
    around B's box outline undistorted by B's lens, moved by ``H_AB`` and distorted by A's
    (:meth:`rvd.calibration.Rig.transfer_boxes_b_to_a`)."""
    if rig.has_distortion:
        return rig.transfer_boxes_b_to_a(boxes_b_xyxy_px)
    return geometry.transfer_boxes(rig.H_AB, boxes_b_xyxy_px)


def combine_detections(rig: Rig, det_a: CameraDetections, det_b: CameraDetections | None,
                       settings: CombineSettings) -> CombinedLabels:
    """Combine one frame's detections of A and B into labels in A's pixels (module docstring).

    ``det_b`` None (no B frame at this time) gives A's detections above the threshold alone.
    """
    wa, ha = rig.camera_a.image_size.width_px, rig.camera_a.image_size.height_px
    a = det_a.take(det_a.scores >= settings.score_threshold)
    if det_b is None:
        return _labels(a, None, np.ones(len(a), bool), wa, ha)
    b = det_b.take(det_b.scores >= settings.score_threshold)
    joint = rig.joint_region_box()
    boxes_b_in_a = bx.clip(transfer_b_to_a(rig, b.boxes_xyxy_px), wa, ha)
    wb, hb = rig.camera_b.image_size.width_px, rig.camera_b.image_size.height_px
    cut = cut_by_border(b.boxes_xyxy_px, wb, hb, settings.border_margin_px, settings.border_margin_frac)

    keep_a = joint_overlap(a.boxes_xyxy_px, joint) <= settings.tau
    keep_b = np.ones(len(b), bool)
    if cut.any() and len(a):
        # Rule 2: a cut B box is replaced by the A box of its class that covers most of it.
        cut_idx = np.flatnonzero(cut)
        cover = bx.intersection(boxes_b_in_a[cut_idx], a.boxes_xyxy_px)
        with np.errstate(divide="ignore", invalid="ignore"):
            cover = np.where(bx.area(boxes_b_in_a[cut_idx])[:, None] > 0,
                             cover / bx.area(boxes_b_in_a[cut_idx])[:, None], 0.0)
        cover[b.class_id[cut_idx][:, None] != a.class_id[None, :]] = 0.0
        best = cover.argmax(axis=1)
        matched = cover[np.arange(cut_idx.size), best] >= settings.cut_match_fraction
        keep_b[cut_idx[matched]] = False
        keep_a[best[matched]] = True
    # Cut B boxes kept: only the part inside the joint region is B's to say.
    clip_idx = np.flatnonzero(cut & keep_b)
    if clip_idx.size:
        jb = boxes_b_in_a[clip_idx]
        jb[:, [0, 2]] = np.clip(jb[:, [0, 2]], joint[0], joint[2])
        jb[:, [1, 3]] = np.clip(jb[:, [1, 3]], joint[1], joint[3])
        boxes_b_in_a[clip_idx] = jb
    b_out = CameraDetections(boxes_b_in_a, b.class_id, b.p_object, b.p_class_given_object)
    valid_b = (boxes_b_in_a[:, 2] > boxes_b_in_a[:, 0]) & (boxes_b_in_a[:, 3] > boxes_b_in_a[:, 1])
    return _labels(a.take(keep_a), b_out.take(keep_b & valid_b), None, wa, ha)


def _labels(a: CameraDetections, b: CameraDetections | None, keep_a: NDArray[np.bool_] | None,
            wa: int, ha: int) -> CombinedLabels:
    if keep_a is not None:
        a = a.take(keep_a)
    parts = [a] + ([b] if b is not None else [])
    boxes = bx.clip(np.concatenate([p.boxes_xyxy_px for p in parts]), wa, ha)
    sources = np.array([SOURCE_A] * len(a) + [SOURCE_B] * (len(b) if b is not None else 0), dtype="<U1")
    return CombinedLabels(boxes, np.concatenate([p.class_id for p in parts]),
                          np.concatenate([p.scores for p in parts]), sources)


def wide_only(rig: Rig, det_a: CameraDetections, score_threshold: float = 0.0) -> CombinedLabels:
    """A's detections alone (the paper's "wide angle detections"), scored, above ``score_threshold``."""
    a = det_a.take(det_a.scores >= score_threshold)
    return _labels(a, None, None, rig.camera_a.image_size.width_px, rig.camera_a.image_size.height_px)
