"""Per-camera-frame ground truth: what each actor looks like in one camera's image.

:class:`CameraTruth` holds one row per actor that is visible enough (see
:class:`~sensors.render.config.CameraSettings`): the tight box around its visible pixels
(from the instance render), its visibility and truncation, class, actor id and its 3-D
box in the camera frame, and whether a person could see it in the final image (its
contrast against the local background and the :func:`perceivable` rule, constants in
:data:`PERCEPTION`). The pure-numpy helpers here (box corners, the near-plane clipped
projection of a 3-D box, truncation, contrast, the perceivability rule) are what the renderer
uses; they need no OpenGL. Frames and units as in :mod:`rvd.geometry`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from rvd import boxes, geometry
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

    Whether a person could see it, measured in the returned image (after haze, lighting,
    blur and noise), see :func:`object_contrast`: ``contrast`` (M,) float32, the RMS Weber
    contrast of the luma of the actor's visible pixels against the background beside its
    box, sensor noise taken out (``|L_obj - L_bg| / L_bg`` for a uniform object), the
    largest over sky, ground and roadside objects (NaN when there is no pixel beside the
    box); ``background_luma`` (M,) float32, that ``L_bg`` in [0, 1]; ``perceivable`` (M,)
    bool, :func:`perceivable` on these (False where contrast is NaN).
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
    contrast: np.ndarray
    background_luma: np.ndarray
    perceivable: np.ndarray

    def __len__(self) -> int:
        return int(self.actor_ids.shape[0])

    def index_of(self, actor_id: int) -> int | None:
        """The row of ``actor_id``, or None when it has no box in this frame."""
        hits = np.flatnonzero(self.actor_ids == actor_id)
        return int(hits[0]) if len(hits) else None

    @staticmethod
    def empty() -> CameraTruth:
        z, z32 = np.zeros(0), np.zeros(0, np.float32)
        return CameraTruth(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 4)), z, np.zeros(0, np.int64),
                           z, np.zeros((0, 3)), np.zeros((0, 3)), z, np.zeros((0, 8, 3)), z, z, z32, z32.copy(),
                           np.zeros(0, bool))


# --------------------------------------------------------------------------- can a person see it


@dataclass(frozen=True)
class PerceptionRule:
    """The constants of :func:`perceivable` and :func:`object_contrast` (docs/cameras.md).

    ``min_contrast``: 0.05, the contrast threshold with which WMO defines the meteorological
    optical range (MOR; Koschmieder's original 0.02 is the idealised threshold the renderer's
    visibility ``V`` uses, so a black object against the horizon sky falls below 0.05 at
    ``V ln 20 / ln 50 = 0.77 V``). ``min_height_px``, ``min_visible_px``: an object one pixel
    tall, or of fewer than a 2 x 2 block of pixels, cannot be told from a speck of noise or
    a road marking however strong its contrast. ``noise_k``: the object's mean-square
    difference from its background must exceed what the sensor noise leaves by ``noise_k``
    standard errors (see :func:`perceivable`; 3: an object with no contrast at all passes by
    chance 1.4 % of the time at 4 pixels, 0.3 % at 100). ``eps_luma``: floor of the
    Weber denominator.
    ``ring_frac``, ``ring_min_px``, ``ring_max_px``: width of the background strips left and
    right of a box, ``ring_frac`` of the box's longer side clipped to
    ``[ring_min_px, ring_max_px]``; they start ``max(1, ceil(2 blur_sigma_px))`` px outside
    the box so that the object's own blurred and antialiased edge does not count as
    background. ``min_background_px``: the fewest strip pixels of one kind of background
    (sky, ground, roadside objects) that :func:`object_contrast` compares the object with.
    """

    min_contrast: float = 0.05
    min_height_px: float = 2.0
    min_visible_px: int = 4
    noise_k: float = 3.0
    eps_luma: float = 0.01
    ring_frac: float = 0.25
    ring_min_px: int = 3
    ring_max_px: int = 16
    min_background_px: int = 4


#: The rule the renderer's truth uses.
PERCEPTION = PerceptionRule()
#: Rec. 709 luma weights, applied to the 8-bit image values / 255 (gamma-encoded, which is
#: what the renderer's haze blends as radiance, so Koschmieder's law holds for this luma).
LUMA_WEIGHTS = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
#: Per-pixel luma noise / per-channel noise for independent channel noise: |LUMA_WEIGHTS|.
_LUMA_NOISE_GAIN = float(np.sqrt(np.sum(LUMA_WEIGHTS.astype(np.float64) ** 2)))


def luma_noise_sigma(noise_sigma_dn: float | np.ndarray) -> np.ndarray:
    """Standard deviation of one pixel's luma (0..1) under independent Gaussian noise of
    ``noise_sigma_dn`` 8-bit digital numbers per channel (``CameraConditions.noise_sigma``)."""
    return np.asarray(noise_sigma_dn, dtype=np.float64) * (_LUMA_NOISE_GAIN / 255.0)


def perceivable(contrast: np.ndarray, height_px: np.ndarray, visible_px: np.ndarray,
                noise_sigma: float | np.ndarray, background_luma: np.ndarray,
                rule: PerceptionRule = PERCEPTION) -> np.ndarray:
    """Whether a person could see each object (N,) bool: all of

    - ``contrast >= rule.min_contrast`` (see :func:`object_contrast`);
    - ``height_px >= rule.min_height_px`` and ``visible_px >= rule.min_visible_px``;
    - the signal stands out of the sensor noise: with ``S = contrast * background_luma``
      (the RMS luma difference, noise taken out) and ``sigma_L`` the per-pixel luma noise of
      ``noise_sigma`` 8-bit digital numbers per channel (:func:`luma_noise_sigma`),
      ``S^2 >= rule.noise_k * sigma_L^2 * sqrt(2 / visible_px)``: ``noise_k`` standard
      errors of what pure noise leaves in a mean of ``visible_px`` squares. For a uniform
      object that is ``|L_obj - L_bg| >= sqrt(noise_k sqrt(2 / n)) sigma_L``: 1.5 sigma_L
      for 4 pixels, 1.0 for 16, 0.65 for 100.

    Arguments broadcast (``noise_sigma`` is usually the run's scalar). NaN contrast (no
    background to compare with) is not perceivable.
    """
    c = np.asarray(contrast, dtype=np.float64)
    h = np.asarray(height_px, dtype=np.float64)
    n = np.asarray(visible_px, dtype=np.float64)
    bg = np.asarray(background_luma, dtype=np.float64)
    sigma = luma_noise_sigma(noise_sigma)
    with np.errstate(divide="ignore", invalid="ignore"):
        signal = c * np.maximum(bg, rule.eps_luma)
        above_noise = signal**2 >= rule.noise_k * sigma**2 * np.sqrt(2.0 / np.maximum(n, 1.0))
        out = (c >= rule.min_contrast) & (h >= rule.min_height_px) & (n >= rule.min_visible_px) & above_noise
    return np.asarray(out, dtype=bool)


def object_contrast(rgb: np.ndarray, slots: np.ndarray, slot_of: np.ndarray, boxes_xyxy_px: np.ndarray,
                    n_actor_slots: int, blur_sigma_px: float, noise_sigma: float,
                    rule: PerceptionRule = PERCEPTION) -> tuple[np.ndarray, np.ndarray]:
    """Contrast (N,) float32 and background luma (N,) float32 of N objects in an image.

    ``rgb`` (H, W, 3) uint8, the final image; ``slots`` (H, W) the instance image: actors at
    slots ``1..n_actor_slots``, then the ground (``n_actor_slots + 1``) and the roadside
    objects (``+ 2``); 0 is sky. ``slot_of`` (N,) each object's slot; ``boxes_xyxy_px``
    (N, 4) its tight box (integer edges); ``noise_sigma`` the image's sensor noise, 8-bit
    digital numbers per channel. Luma ``L = LUMA_WEIGHTS . rgb / 255``.

    The contrast is the RMS Weber contrast of the object's visible pixels ``L_i`` against a
    background luma ``L_bg``, with the sensor noise's variance ``sigma_L^2``
    (:func:`luma_noise_sigma`) taken out::

        C = sqrt(max(mean_i (L_i - L_bg)^2 - sigma_L^2, 0)) / max(L_bg, rule.eps_luma)

    that is ``sqrt((L_obj - L_bg)^2 + var_i L_i)`` without the noise: the Weber contrast
    ``|L_obj - L_bg| / L_bg`` for a uniform object, and more for one with a pattern (a white
    car with a black cabin can average to the road's grey and still stand out).

    The background lies beside the box: two strips left and right of it over its rows
    (``rule.ring_*`` wide, starting ``max(1, ceil(2 blur_sigma_px))`` px out, clipped to the
    image). Not above and below: near the horizon the background changes fast with the row
    (the sky's gradient above, the ground's range and so its haze below), and a vehicle lost
    in fog would get the contrast of that gradient. The strips are split by what their
    pixels show: sky, ground, roadside objects. Each kind with at least
    ``rule.min_background_px`` pixels gives a contrast against its mean; the object's
    contrast is the largest, ``background_luma`` that kind's mean (a distant car on the
    horizon has sky beside its roof and road beside its wheels: against the mean of both it
    can vanish while it stands out against the sky). Where no kind has enough pixels, the
    strips' pixels of other actors and of any kind are taken together (the object is seen
    against them); with no strip pixel at all (a box as wide as the image), NaN. Per object,
    the work is over its box and strips only.
    """
    n = len(slot_of)
    contrast = np.full(n, np.nan, dtype=np.float32)
    background = np.full(n, np.nan, dtype=np.float32)
    if n == 0:
        return contrast, background
    W = slots.shape[1]
    b = np.asarray(boxes_xyxy_px, dtype=np.float64).reshape(-1, 4)
    gap = max(1, int(np.ceil(2.0 * blur_sigma_px)))
    ring = np.clip(np.ceil(rule.ring_frac * np.maximum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1])),
                   rule.ring_min_px, rule.ring_max_px)
    # The strips left and right of the box over its rows, from the box widened by the gap.
    x_out = np.clip(b[:, [0, 2]] + (gap + ring)[:, None] * np.array([-1.0, 1.0]), 0, W).astype(np.int64)
    x_in = np.clip(b[:, [0, 2]] + gap * np.array([-1.0, 1.0]), 0, W).astype(np.int64)
    box = b.astype(np.int64)
    weights = LUMA_WEIGHTS.astype(np.float64) / 255.0
    to_luma = (LUMA_WEIGHTS / np.float32(255.0)).reshape(1, 3)
    noise_var = float(luma_noise_sigma(noise_sigma)) ** 2
    # What each slot shows, for the strips: 0 sky, 1 ground, 2 roadside objects, 3 an actor.
    kind = np.full(n_actor_slots + 3, 3, dtype=np.int64)
    kind[0], kind[n_actor_slots + 1], kind[n_actor_slots + 2] = 0, 1, 2
    for j in range(n):
        x0, y0, x1, y1 = box[j]
        own = slots[y0:y1, x0:x1] == slot_of[j]
        if not own.any():
            continue
        lum = cv2.transform(rgb[y0:y1, x0:x1].astype(np.float32), to_luma)
        mean, std = cv2.meanStdDev(lum, mask=own.view(np.uint8))
        l_obj, var_obj = float(mean[0, 0]), float(std[0, 0]) ** 2
        strips = [(x_out[j, 0], x_in[j, 0]), (x_in[j, 1], x_out[j, 1])]
        ring_slots = np.concatenate([slots[y0:y1, a:e].ravel() for a, e in strips])
        ring_lum = np.concatenate([rgb[y0:y1, a:e].reshape(-1, 3) for a, e in strips]) @ weights
        other = ring_slots != slot_of[j]
        code = kind[ring_slots[other]]
        if code.size == 0:
            continue
        count = np.bincount(code, minlength=4)
        total = np.bincount(code, weights=ring_lum[other], minlength=4)
        # Each kind of background with enough pixels; else all it is seen against, actors too.
        enough = count[:3] >= rule.min_background_px
        l_bg = total[:3][enough] / count[:3][enough] if enough.any() else np.array([total.sum() / code.size])
        signal = np.sqrt(np.maximum((l_obj - l_bg) ** 2 + var_obj - noise_var, 0.0))
        c = signal / np.maximum(l_bg, rule.eps_luma)
        best = int(np.argmax(c))
        contrast[j], background[j] = c[best], l_bg[best]
    return contrast, background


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
    area = boxes.area(r)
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
    where ``label`` and the box is at least 10 px tall, ``id class visibility contrast``
    above it. Boxes of actors that are not perceivable are drawn thin, in half the colour."""
    out = np.ascontiguousarray(rgb).copy()
    thick = 1 if out.shape[1] < 800 else 2
    for i in range(len(truth)):
        x1, y1, x2, y2 = truth.boxes_xyxy_px[i]
        name = ACTOR_CLASSES[int(truth.classes[i])]
        seen = bool(truth.perceivable[i])
        colour = _CLASS_RGB[name] if seen else tuple(v // 2 for v in _CLASS_RGB[name])
        # Box edges lie on pixel edges; the outline goes through the outermost box pixels.
        cv2.rectangle(out, (int(x1), int(y1)), (int(x2) - 1, int(y2) - 1), colour, thick if seen else 1)
        if label and y2 - y1 >= 10:  # tiny boxes stay unlabelled, or labels bury the horizon
            text = f"{int(truth.actor_ids[i])} {name} {truth.visibility[i]:.2f} c{truth.contrast[i]:.2f}"
            cv2.putText(out, text, (int(x1), max(int(y1) - 3, 8)), cv2.FONT_HERSHEY_SIMPLEX, 0.3 * thick,
                        colour, 1, cv2.LINE_AA)
    return out
