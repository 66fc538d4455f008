"""Motion in one frame: the image flow of every pixel, motion blur over the exposure, and a rolling shutter.

A camera integrates light over its exposure time ``T`` and, with a rolling shutter, exposes its rows one
after another over the readout time ``R``. Both are drawn from the scene's motion at the frame's time:
every pixel's image velocity (px/s) follows from its depth, what it shows (the static world, or a drawn
actor moving rigidly with its velocity and yaw rate) and the camera's own motion (the ego's velocity and
yaw rate), to first order (docs/cameras.md, "Motion blur and rolling shutter").

* Motion blur: the exposure is centred on the frame's time, ``[t - T/2, t + T/2]``. The static world is
  blurred by gathering along its flow (a box filter of length ``flow T``, built as ``log2`` passes of a
  two-tap filter, exact for a locally uniform flow); each moving actor's pixels are spread along their own
  flow (bilinear splats), over the background with the actor's own silhouette filled in (so the ends of a
  streak are part transparent, as in a camera). A point moving at ``v`` px/s leaves a streak ``v T`` px
  long, centred on where it is at ``t``.
* Rolling shutter: row ``y`` (of ``H``) is exposed at ``t + R ((y + 0.5) / H - 1/2)``: the top row first,
  the middle row at the frame's time. The static world is warped backwards along its (smooth) flow; each
  moving actor's pixels are carried forwards along their own flow to where their rows saw them, over the
  background with the actor's old pixels filled in (:class:`RollingShutter`). The image, the segmentation
  and the depth go through the same shutter (colour bilinear, segmentation and depth nearest), so truth
  boxes follow the pixels: a rolling shutter is geometry, it moves what it moves in the image.

Frames: world z up; ``R_cam_from_world`` (3, 3) to the OpenCV camera frame (x right, y down, z forward);
``K`` (3, 3) pixels with pixel centres at +0.5. Flows are (H, W, 2) float32 (du, dv) in px/s.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass, field

import cv2
import numpy as np

#: The most passes of the two-tap gather (2^passes taps: 16, one a pixel for a streak of 16 px; a longer one is
#: sampled every |d| / 16 px) and splat samples per moving actor pixel (likewise).
MAX_GATHER_PASSES = 4
MAX_SPLAT_SAMPLES = 16
#: Below this displacement (px) a pixel is not blurred.
MIN_STREAK_PX = 0.25
#: Bands of rows the gather works in, each on the columns its pixels need.
GATHER_BANDS = 16


@dataclass(frozen=True)
class Movers:
    """The drawn actors' rigid motion, one row per segmentation slot 1..n: ``centre_w`` (n, 3) m (a point on
    the yaw axis), ``velocity_w`` (n, 3) m/s, ``yaw_rate`` (n,) rad/s (about world z)."""

    centre_w: np.ndarray
    velocity_w: np.ndarray
    yaw_rate: np.ndarray


@dataclass(frozen=True)
class FrameFlow:
    """One frame's image flow (px/s): ``static`` (H, W, 2), every pixel as part of the static world (a view of
    (2, H, W) planes, so that each component is contiguous for OpenCV), and at the drawn actors' pixels
    (``rows``, ``cols`` (M,) int64, row-major; ``slots`` 1..n) their own flow ``actor`` (M, 2) float32 with
    ``own`` (M,) float32 its speed against the static world's, ``|actor - static|``."""

    static: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    actor: np.ndarray
    own: np.ndarray

    @classmethod
    def from_arrays(cls, static: np.ndarray, full: np.ndarray, slots: np.ndarray, n: int) -> FrameFlow:
        """The flow of ``static`` and ``full`` (H, W, 2) px/s, ``full`` read at the pixels of ``slots`` 1..n."""
        rows, cols = _actor_pixels(slots, n)
        actor = np.asarray(full, dtype=np.float32)[rows, cols]
        own = _length(actor - np.asarray(static, dtype=np.float32)[rows, cols])
        return cls(static=_planar(*_planes(static)), rows=rows, cols=cols, actor=actor, own=own)

    @property
    def full(self) -> np.ndarray:
        """The flow of every pixel (H, W, 2): the static world's, the actors' own at their pixels."""
        out = self.static.copy()
        out[self.rows, self.cols] = self.actor
        return out

    def moving(self, seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The actor pixels (rows, cols (K,)) that move against the static world by at least
        :data:`MIN_STREAK_PX` over ``seconds``, and their flow (K, 2) px/s."""
        keep = self.own * np.float32(seconds) >= MIN_STREAK_PX
        return self.rows[keep], self.cols[keep], self.actor[keep]


def _rays(K: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    x = ((np.arange(w, dtype=np.float32) + 0.5 - np.float32(K[0, 2])) / np.float32(K[0, 0]))[None, :]
    y = ((np.arange(h, dtype=np.float32) + 0.5 - np.float32(K[1, 2])) / np.float32(K[1, 1]))[:, None]
    return x, y


def _planes(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two components (H, W) of a field ``v`` (H, W, 2), each contiguous (no copy for a planar field:
    :func:`pixel_flow` returns its flows as views of (2, H, W) planes)."""
    return (np.ascontiguousarray(v[..., 0], dtype=np.float32), np.ascontiguousarray(v[..., 1], dtype=np.float32))


def _planar(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The field (H, W, 2) of components ``u`` and ``v`` (H, W), stored as planes (a view of (2, H, W))."""
    planes = np.empty((2, *u.shape), np.float32)
    planes[0], planes[1] = u, v
    return planes.transpose(1, 2, 0)


def _length(v: np.ndarray) -> np.ndarray:
    """|v| (...) float32 of vectors ``v`` (..., 2) (``cv2.magnitude``: a sum over a last axis of two is slow)."""
    if v.ndim == 3:
        return cv2.magnitude(*_planes(v))
    return np.hypot(v[..., 0], v[..., 1]).astype(np.float32)


def pixel_flow(depth: np.ndarray, slots: np.ndarray, K: np.ndarray, T_world_from_cam: np.ndarray,
               ego_position_w: np.ndarray, ego_velocity_w: np.ndarray, ego_yaw_rate: float,
               movers: Movers | None) -> FrameFlow:
    """The image flow of every pixel, px/s (:class:`FrameFlow`).

    ``static`` treats every pixel as part of the static world (the camera's motion alone; sky pixels,
    ``depth == 0``, at infinity: the camera's rotation alone); at the pixels of drawn actors (``slots`` 1..n,
    n the rows of ``movers``) ``actor`` adds each actor's rigid motion. ``depth`` (H, W) m along the
    optical axis; ``ego_position_w`` (3,) the point the ego's yaw rate turns about; velocities world frame.

    A static point at normalised image position ``(x, y)`` and depth ``Z``, seen from a camera moving at ``v``
    and turning at ``omega`` (camera frame), moves at ``f (x v_z - v_x) / Z + f (-omega_y (1 + x^2) + omega_z y
    + omega_x x y)`` px/s in u (and likewise in v): a part in inverse depth and a rotational part that does not
    depend on depth, each a few operations on rows and columns (the classical decomposition of the flow).
    """
    h, w = depth.shape
    x, y = _rays(K, h, w)
    fx, fy = np.float32(K[0, 0]), np.float32(K[1, 1])
    R_wc = np.asarray(T_world_from_cam, dtype=np.float64)[:3, :3]
    R_cw = R_wc.T
    C_w = np.asarray(T_world_from_cam, dtype=np.float64)[:3, 3]
    e = np.asarray(ego_position_w, dtype=np.float64)
    w_ego = float(ego_yaw_rate)
    v_cam_w = np.asarray(ego_velocity_w, dtype=np.float64) + w_ego * np.array([-(C_w[1] - e[1]), C_w[0] - e[0], 0.0])
    o0, o1, o2 = (np.float32(c) for c in R_cw @ np.array([0.0, 0.0, w_ego]))
    v0, v1, v2 = (np.float32(c) for c in R_cw @ v_cam_w)
    depth = np.asarray(depth, dtype=np.float32)
    # 1 / Z; 0 for the sky (depth 0, infinite 1 / Z: at infinity, no translational flow) and for any depth under
    # 1 mm (none: the near plane is at least 1 cm away).
    inv = cv2.threshold(cv2.divide(1.0, depth), 1e3, 0.0, cv2.THRESH_TOZERO_INV)[1]
    planes = np.empty((2, h, w), np.float32)  # the flows are (H, W, 2) views of planes (for cv2, per component)
    du, dv = planes
    # The rotational parts, each the product of an (H, 2) and a (2, W) matrix:
    # u: y (fx o0 x + fx o2) - fx o1 (1 + x^2);  v: x (-fy o1 y - fy o2) + fy o0 (1 + y^2).
    ones_w, ones_h = np.ones_like(x), np.ones_like(y)
    np.matmul(np.hstack([y, ones_h]), np.vstack([fx * o0 * x + fx * o2, fx * -o1 * (1.0 + x * x)]), out=du)
    np.matmul(np.hstack([-fy * o1 * y - fy * o2, fy * o0 * (1.0 + y * y)]), np.vstack([x, ones_w]), out=dv)
    # The translational parts: inverse depth times a row (u) or a column (v).
    translation = np.multiply(inv, fx * (x * v2 - v0))
    du += translation
    np.multiply(inv, fy * (y * v2 - v1), out=translation)
    dv += translation
    static = planes.transpose(1, 2, 0)
    n = 0 if movers is None else len(movers.yaw_rate)
    rows, cols = _actor_pixels(slots, n)
    actor = np.zeros((len(rows), 2), np.float32)
    if len(rows):
        # A point P (camera frame, P = Z r, r = (x, y, 1)) of actor j turning at yaw rate w_j about its centre c_j
        # moves against the camera at b_j + (w_j - w_ego) (a x P): a = R_cw e_z the world's up in the camera
        # frame, b_j = R_cw (v_j + w_j e_z x (C - c_j)) - v_cam one vector per actor (the camera's own turn is
        # w_ego a, about the same axis). Its image moves at f (V_x - x V_z) / Z (and likewise in v).
        j = slots[rows, cols] - 1
        a = R_cw[:, 2]
        om = np.asarray(movers.yaw_rate, dtype=np.float64)
        arm = C_w[None, :] - np.asarray(movers.centre_w, dtype=np.float64)
        v_w = np.asarray(movers.velocity_w, dtype=np.float64) + om[:, None] * np.stack(
            [-arm[:, 1], arm[:, 0], np.zeros_like(om)], axis=1)
        b = (v_w @ R_cw.T - np.array([v0, v1, v2], np.float64)).astype(np.float32)[j]  # (M, 3)
        turn = (om - w_ego).astype(np.float32)[j]
        Z = np.maximum(depth[rows, cols], np.float32(1e-3))
        xs, ys = x[0, cols], y[rows, 0]
        a0, a1, a2 = (np.float32(c) for c in a)
        # turn (a x r) Z, whose division by Z cancels: the rotation's image motion does not depend on depth.
        rx, ry, rz = turn * (a1 - a2 * ys), turn * (a2 * xs - a0), turn * (a0 * ys - a1 * xs)
        actor[:, 0] = fx * ((b[:, 0] - xs * b[:, 2]) / Z + (rx - xs * rz))
        actor[:, 1] = fy * ((b[:, 1] - ys * b[:, 2]) / Z + (ry - ys * rz))
    own = _length(actor - np.stack([du[rows, cols], dv[rows, cols]], axis=1))
    return FrameFlow(static=static, rows=rows, cols=cols, actor=actor, own=own)


@functools.lru_cache(maxsize=8)
def _grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Every pixel's column and row (H, W) float32, read-only (shared by every frame of a size)."""
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    gx.flags.writeable = gy.flags.writeable = False
    return gx, gy


def _actor_pixels(slots: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns (M,) int64, in row-major order, of the pixels of drawn actors (``slots`` 1..n)."""
    if n <= 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    points = cv2.findNonZero(cv2.inRange(np.asarray(slots, dtype=np.int32), 1, int(n)))
    if points is None:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return points[:, 0, 1].astype(np.int64), points[:, 0, 0].astype(np.int64)


def _span(along: np.ndarray) -> tuple[int, int] | None:
    """First and one past the last index of a 1-D bool array's True values, or None."""
    where = np.flatnonzero(along)
    return (int(where[0]), int(where[-1]) + 1) if len(where) else None


def gather_blur(image: np.ndarray, displacement: np.ndarray) -> np.ndarray:
    """``image`` (H, W, C) float32 or uint8 averaged along ``displacement`` (H, W, 2) px (the path over the
    exposure, centred): ``2^p`` taps at the midpoints of ``[-1/2, 1/2] d``, as ``p`` passes of a two-tap
    filter. Each pixel gets the passes its own displacement needs (``p = max(1, ceil(log2 |d|))``: taps at most
    a pixel apart, each bilinear, which is the box filter of the streak over the pixel's own footprint; at most
    :data:`MAX_GATHER_PASSES`; none up to :data:`MIN_STREAK_PX`): pass ``i`` reaches the pixels longer than
    :data:`MIN_STREAK_PX` (i = 1) or ``2^(i - 1)`` px, computed in :data:`GATHER_BANDS` bands of rows, each on
    the span of columns its pixels need (a camera's fast pixels fill the bottom rows and the sides, not a
    rectangle), every band of a pass reading the pass before."""
    if not displacement.size:
        return image
    mag = _length(displacement)
    h, w = image.shape[:2]
    edges = np.linspace(0, h, min(GATHER_BANDS, h) + 1).astype(np.int64)
    # Per band of rows: each column's longest displacement (bands x W), and each band's longest.
    band_cols = np.stack([mag[r0:r1].max(axis=0) for r0, r1 in itertools.pairwise(edges)])
    if float(band_cols.max()) < MIN_STREAK_PX:
        return image
    gx, gy = _grid(h, w)
    dx, dy = _planes(displacement)
    out = image
    for i in range(1, MAX_GATHER_PASSES + 1):
        threshold = MIN_STREAK_PX if i == 1 else 2.0 ** (i - 1)
        boxes = []
        for b in range(len(edges) - 1):
            cols = _span(band_cols[b] > threshold)
            if cols is None:
                continue
            rows = _span(mag[edges[b]:edges[b + 1], cols[0]:cols[1]].max(axis=1) > threshold)
            if rows is not None:
                boxes.append((slice(edges[b] + rows[0], edges[b] + rows[1]), slice(*cols)))
        if not boxes:
            break
        done = []  # every band of the pass reads the pass before: written once all are computed
        for box in boxes:
            # The pass's half step, zero where a pixel needs no more passes: its two taps then both fall on the
            # pixel itself, which the average keeps exactly (no mask to copy through).
            todo = cv2.threshold(mag[box], threshold, 2.0 ** -(i + 1), cv2.THRESH_BINARY)[1]
            sx, sy = cv2.multiply(dx[box], todo), cv2.multiply(dy[box], todo)
            bx, by = gx[box], gy[box]
            a = cv2.remap(out, cv2.add(bx, sx), cv2.add(by, sy), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            b_ = cv2.remap(out, cv2.subtract(bx, sx), cv2.subtract(by, sy), cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
            done.append((box, cv2.addWeighted(a, 0.5, b_, 0.5, 0.0)))
        out = image.copy() if out is image else out
        for box, values in done:
            out[box] = values.reshape(out[box].shape)
    return out


def splat_streaks(colours: np.ndarray, rows: np.ndarray, cols: np.ndarray, displacement: np.ndarray,
                  h: int, w: int) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Spread the pixels (``rows``, ``cols``; ``colours`` (M, C) float32) each along its ``displacement``
    (M, 2) px, in equal shares at the midpoints of ``[-1/2, 1/2] d`` (bilinear; ``ceil(|d|) + 1`` samples or
    more, at most :data:`MAX_SPLAT_SAMPLES`), accumulated on the bounding box of the samples. Returns the
    colour (h', w', C) and coverage (h', w') float32 there (a pixel wholly covered over the exposure has 1)
    and the box's top-left pixel (row, col) in the (``h``, ``w``) image."""
    c = colours.shape[1]
    if not len(rows):
        return np.zeros((0, 0, c), np.float32), np.zeros((0, 0), np.float32), (0, 0)
    # Each pixel's samples: ceil(|d|) + 1 (at most MAX_SPLAT_SAMPLES), up to a power of two, so that the
    # pixels fall into a few groups of one sample count each.
    need = np.clip(np.ceil(_length(displacement)) + 1, 1, MAX_SPLAT_SAMPLES)
    counts = np.minimum(2 ** np.ceil(np.log2(need)).astype(np.int64), MAX_SPLAT_SAMPLES)
    total = int(counts.sum())
    x, y, share = (np.empty(total, np.float32) for _ in range(3))
    sample_colours = np.empty((c, total), np.float32)  # each sample's colour, one plane per channel
    planes = np.ascontiguousarray(np.asarray(colours, dtype=np.float32).T)
    at = 0
    for count in np.unique(counts):
        group = np.flatnonzero(counts == count)
        n, k = len(group), int(count)
        s = (np.arange(k, dtype=np.float32) + 0.5) / k - 0.5
        x[at:at + k * n].reshape(k, n)[:] = cols[group][None, :].astype(np.float32) + s[:, None] * displacement[
            group, 0][None, :]
        y[at:at + k * n].reshape(k, n)[:] = rows[group][None, :].astype(np.float32) + s[:, None] * displacement[
            group, 1][None, :]
        share[at:at + k * n] = 1.0 / k
        sample_colours[:, at:at + k * n].reshape(c, k, n)[:] = planes[:, None, group]
        at += k * n
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    # Accumulated on the samples' box grown by the bilinear corners (no corner falls outside it), then cut to
    # the image.
    ax0, ay0 = int(x0.min()), int(y0.min())
    aw, ah = int(x0.max()) + 2 - ax0, int(y0.max()) + 2 - ay0
    bx0, by0 = max(ax0, 0), max(ay0, 0)
    bx1, by1 = min(ax0 + aw, w), min(ay0 + ah, h)
    if bx1 <= bx0 or by1 <= by0:
        return np.zeros((0, 0, c), np.float32), np.zeros((0, 0), np.float32), (0, 0)
    idx = np.empty((4, total), np.int64)  # the four bilinear corners of every sample, and their weights
    np.multiply(y0 - ay0, aw, out=idx[0])
    idx[0] += x0 - ax0
    np.add(idx[0], 1, out=idx[1])
    np.add(idx[0], aw, out=idx[2])
    np.add(idx[0], aw + 1, out=idx[3])
    right = fx * share  # each sample's share to the column right of it, and to its own
    left = share - right
    weight = np.empty((4, total), np.float32)
    np.multiply(left, fy, out=weight[2])
    np.subtract(left, weight[2], out=weight[0])
    np.multiply(right, fy, out=weight[3])
    np.subtract(right, weight[3], out=weight[1])
    idx, weight = idx.reshape(-1), weight.reshape(4, total)
    cut = (slice(by0 - ay0, by1 - ay0), slice(bx0 - ax0, bx1 - ax0))
    cov = np.bincount(idx, weight.reshape(-1), minlength=ah * aw).reshape(ah, aw)[cut].astype(np.float32)
    acc = np.empty((by1 - by0, bx1 - bx0, c), np.float32)
    for ch in range(c):
        acc[..., ch] = np.bincount(idx, (weight * sample_colours[ch][None, :]).reshape(-1),
                                   minlength=ah * aw).reshape(ah, aw)[cut]
    return acc, cov, (by0, bx0)


def fill_holes(image: np.ndarray, holes: np.ndarray, margin: int = 4) -> np.ndarray:
    """``image`` (H, W, C) float32 or uint8 with the pixels of ``holes`` (H, W) bool filled from their surroundings: the
    background an actor hides, for the parts of its streak where it does not cover it all the exposure.

    Push-pull on each cluster of holes (:func:`_hole_boxes`: the holes' bounding box, split where a run of
    columns with no hole is wider than two margins) with ``margin``: the known pixels are averaged down an
    image pyramid (each level the weighted mean of the one below), and every hole takes the value of the
    finest level that knows its place, the coarser levels blended up bilinearly. A hole's value is a weighted
    mean of the known pixels around it (within their range: no overshoot), smooth across the hole; a few ms
    where inpainting (OpenCV's Navier-Stokes) took tens."""
    boxes = _hole_boxes(holes, margin)
    if not boxes:
        return image
    out = image.copy()
    for y0, y1, x0, x1 in boxes:
        inside = holes[y0:y1, x0:x1]
        known = (~inside).astype(np.float32)
        crop = np.ascontiguousarray(image[y0:y1, x0:x1], dtype=np.float32).reshape(y1 - y0, x1 - x0, -1)
        hh, ww = known.shape
        size = ((ww + 1) // 2, (hh + 1) // 2)  # the known pixels stay; the holes take the coarser levels' mean
        coarse = _push_pull(cv2.resize(crop * known[..., None], size, interpolation=cv2.INTER_AREA).reshape(
            size[1], size[0], -1), cv2.resize(known, size, interpolation=cv2.INTER_AREA))
        up = cv2.resize(coarse, (ww, hh), interpolation=cv2.INTER_LINEAR).reshape(hh, ww, -1)
        if image.dtype == np.uint8:
            up = np.clip(np.rint(up), 0, 255).astype(np.uint8)
        np.copyto(out[y0:y1, x0:x1].reshape(hh, ww, -1), up, where=inside[..., None])
    return out


def _hole_boxes(holes: np.ndarray, margin: int) -> list[tuple[int, int, int, int]]:
    """Boxes ``(y0, y1, x0, x1)`` that hold every hole of ``holes`` (H, W) bool with ``margin`` px around it, none
    holding another's holes: the holes' columns in runs apart by more than ``2 margin``, each run's rows."""
    x, y, bw, bh = cv2.boundingRect(np.ascontiguousarray(holes).view(np.uint8))
    if not bw:
        return []
    h, w = holes.shape
    crop = holes[y:y + bh, x:x + bw]
    cols = np.flatnonzero(crop.any(axis=0))
    breaks = np.flatnonzero(np.diff(cols) > 2 * margin + 1)
    boxes = []
    for c0, c1 in zip(cols[np.r_[0, breaks + 1]], cols[np.r_[breaks, len(cols) - 1]], strict=True):
        rows = np.flatnonzero(crop[:, c0:c1 + 1].any(axis=1))
        boxes.append((max(y + int(rows[0]) - margin, 0), min(y + int(rows[-1]) + 1 + margin, h),
                      max(x + int(c0) - margin, 0), min(x + int(c1) + 1 + margin, w)))
    return boxes


def _push_pull(weighted: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """The weighted mean image (h, w, C) of ``weighted`` (values times ``weight``) with ``weight`` (h, w) 0 at
    the holes: known pixels as they are, holes from the coarser levels (recursively, halving each time)."""
    h, w = weight.shape
    weighted = weighted.reshape(h, w, -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = weighted / weight[..., None]
    if weight.min() > 0 or min(h, w) <= 1:
        return np.nan_to_num(mean, nan=0.0)
    size = ((w + 1) // 2, (h + 1) // 2)
    coarse = _push_pull(cv2.resize(weighted, size, interpolation=cv2.INTER_AREA).reshape(size[1], size[0], -1),
                        cv2.resize(weight, size, interpolation=cv2.INTER_AREA))
    up = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR).reshape(h, w, -1)
    keep = np.minimum(weight, np.float32(1.0))[..., None]
    return (np.nan_to_num(mean, nan=0.0) * keep + up * (1.0 - keep)).astype(np.float32)


def motion_blur(linear: np.ndarray, flow: FrameFlow, exposure_s: float) -> np.ndarray:
    """The image (H, W, 3) integrated over an exposure of ``exposure_s`` centred on its time: float32 linear
    light, or uint8 8-bit values (averaged as they are: the day's frames, where the steps of the 8-bit
    encoding's power law over a few pixels' streak are small beside the conversions' cost; the same type back).

    The static world (every pixel, with the moving actors' pixels filled from their surroundings) is
    gathered along ``flow.static``; the pixels of drawn actors that move against it are splatted along their
    own flow and laid over it by their coverage."""
    if exposure_s <= 0:
        return linear
    T = np.float32(exposure_s)
    rows, cols, actor = flow.moving(exposure_s)
    h, w = linear.shape[:2]
    if len(rows):
        holes = np.zeros((h, w), bool)
        holes[rows, cols] = True
        background = fill_holes(linear, holes)
    else:
        background = linear
    out = gather_blur(background, flow.static * T)
    if not len(rows):
        return out
    streaks = _streaks_over(linear, out, rows, cols, actor * T)
    if streaks is None:
        return out
    box, mixed = streaks
    out = out.copy() if out is linear else out
    out[box] = mixed
    return out


def _streaks_over(image: np.ndarray, background: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                  displacement: np.ndarray) -> tuple[tuple[slice, slice], np.ndarray] | None:
    """The pixels (``rows``, ``cols``) of ``image`` splatted along ``displacement`` (M, 2) px over
    ``background`` (H, W, C) by their coverage: the box they cover and its pixels (``background``'s type), or
    None where they cover nothing."""
    h, w = image.shape[:2]
    acc, cov, (r0, c0) = splat_streaks(image[rows, cols].astype(np.float32), rows, cols, displacement, h, w)
    if not cov.size:
        return None
    box = (slice(r0, r0 + cov.shape[0]), slice(c0, c0 + cov.shape[1]))
    c = cov[..., None]
    mixed = acc / np.maximum(c, np.float32(1.0)) + (1.0 - np.minimum(c, np.float32(1.0))) * background[box]
    return box, (np.clip(np.rint(mixed), 0, 255).astype(np.uint8) if background.dtype == np.uint8 else mixed)


def expose(image: np.ndarray, flow: FrameFlow, exposure_s: float, shutter: RollingShutter | None) -> np.ndarray:
    """``image`` (H, W, 3) float32 or uint8 through the exposure: :func:`motion_blur` over ``exposure_s``, then
    the rolling ``shutter`` (None: a global shutter), as the camera integrates and reads it out.

    With both, the background behind the actors the shutter moves is filled once and serves both: it is
    gathered along the static flow; each such actor pixel whose own streak over the exposure reaches
    :data:`MIN_STREAK_PX` is splatted along it over that background, the others keep their pixel; and the
    shutter warps the gathered background, the actors' old places taken from it, before it writes the actor
    pixels where their rows saw them."""
    if shutter is None:
        return motion_blur(image, flow, exposure_s)
    if exposure_s <= 0 or not cv2.countNonZero(shutter.moving.view(np.uint8)):
        return shutter.apply(motion_blur(image, flow, exposure_s))
    T = np.float32(exposure_s)
    h, w = image.shape[:2]
    rows, cols, actor = shutter.movers
    base = gather_blur(fill_holes(image, shutter.moving), flow.static * T)  # (a new array: fill_holes copies)
    streak = _length(actor * T) >= MIN_STREAK_PX
    streaks = _streaks_over(image, base, rows[streak], cols[streak], actor[streak] * T)
    # The actor pixels the shutter carries: their own pixel, or their streak's where it reaches the exposure.
    carried = image.reshape(h * w, -1)[shutter.src]
    if streaks is not None:
        box, mixed = streaks
        r0, c0 = box[0].start, box[1].start
        streaking = np.zeros((h, w), bool)
        streaking[rows[streak], cols[streak]] = True
        sr, sc = np.divmod(shutter.src, w)
        on = streaking[sr, sc]
        carried[on] = mixed[sr[on] - r0, sc[on] - c0].reshape(int(on.sum()), -1)
        # The streaks beyond the actors' old places lie over the background; their old places keep it.
        region = base[box]  # a view: cv2.copyTo writes into it
        cv2.copyTo(mixed, np.ascontiguousarray(~shutter.moving[box]).view(np.uint8), region)
    return shutter.place(base, carried)


@dataclass(frozen=True)
class RollingShutter:
    """One frame's rolling shutter: the static world's backward ``maps`` (two (H, W) float32 for
    ``cv2.remap``), and the moving actors' pixels forward-mapped: source ``src`` and destination ``dst`` flat
    indices (M,), in drawing order (farthest first, so the nearest is written last), with ``moving`` (H, W)
    bool the moving actors' pixels at the frame's time (the holes their motion opens in the background): those
    that move against the static world by at least :data:`MIN_STREAK_PX` over the readout, ``movers`` their
    rows, columns (K,) and flow (K, 2) px/s."""

    maps: tuple[np.ndarray, np.ndarray]
    src: np.ndarray
    dst: np.ndarray
    moving: np.ndarray
    movers: tuple[np.ndarray, np.ndarray, np.ndarray]
    remap: Remap = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "remap", Remap(self.maps))  # the maps in fixed point, for every array of the frame

    def apply(self, array: np.ndarray, nearest: bool = False) -> np.ndarray:
        """``array`` (H, W[, C]) as the rolling shutter exposes it: the background warped (bilinear, or nearest
        for labels and depth) with the moving actors' old pixels filled from their surroundings, the moving
        actors' pixels written where their rows saw them."""
        base = array
        if cv2.countNonZero(self.moving.view(np.uint8)):  # (an actor that left the image leaves a hole too)
            if array.dtype == np.int32:  # labels: the background behind a moving actor holds none
                base = np.where(self.moving, 0, array).astype(np.int32)
            else:
                base = fill_holes(array, self.moving)
        h, w = array.shape[:2]
        return self.place(base, array.reshape(h * w, -1)[self.src], nearest)

    def place(self, background: np.ndarray, carried: np.ndarray, nearest: bool = False) -> np.ndarray:
        """``background`` (H, W[, C]: the actors' old places filled) warped, and the moving actors' pixels
        ``carried`` (M, C), in the order of ``src``, written at ``dst``."""
        out = warp(background, self.remap, nearest)
        if len(self.dst):
            h, w = background.shape[:2]
            out.reshape(h * w, -1)[self.dst] = carried  # later (nearer) writes win
        return out


#: The static world's shutter maps: fixed-point steps on a grid this many times coarser, then one at full size.
SHUTTER_COARSE = 4
SHUTTER_COARSE_STEPS = 8


def _row_delays(h: int, readout_s: float) -> np.ndarray:
    """Each row's exposure time (h, 1) s after the frame's time, ``R ((y + 0.5) / h - 1/2)``."""
    return (np.float32(readout_s) * ((np.arange(h, dtype=np.float32) + 0.5) / h - 0.5))[:, None]


def _static_shutter_maps(fx: np.ndarray, fy: np.ndarray, readout_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The backward maps (two (H, W) float32) of the static world's rolling shutter: for each pixel ``q`` the
    point ``p`` with ``p = q - f(p) d(q)``, ``f = (fx, fy)`` (H, W) px/s.

    The fixed-point step ``p <- q - f(p) d`` contracts by about ``|grad f| d``, which near a fast camera's
    bottom corners is 0.3-0.4 (the road a few metres ahead moves thousands of px/s): two steps at full size
    leave pixels off by several. So :data:`SHUTTER_COARSE_STEPS` steps run on a grid :data:`SHUTTER_COARSE`
    times coarser (the flow averaged), and one full-size step from there brings back the full-size flow's
    detail (at depth edges): 99 % of the pixels within 0.03 px of the converged maps on a motorway frame of
    the varied look, at the cost of about three full-size steps."""
    h, w = fx.shape
    k = SHUTTER_COARSE
    hc, wc = -(-h // k), -(-w // k)
    # The coarse grid: blocks of k x k pixels (the flow padded to whole blocks by replication and averaged over
    # each), in coarse px/s; its pixel j is the full-size point k j + (k - 1) / 2, which is where cv2.resize's
    # bilinear upsampling to (k hc, k wc) puts it.
    pad = (0, k * hc - h, 0, k * wc - w)
    cfx, cfy = (cv2.resize(cv2.copyMakeBorder(f, *pad, cv2.BORDER_REPLICATE), (wc, hc),
                           interpolation=cv2.INTER_AREA) * np.float32(1.0 / k) for f in (fx, fy))
    gxc, gyc = _grid(hc, wc)
    dc = (np.float32(readout_s) * ((k * np.arange(hc, dtype=np.float32) + k / 2) / h - 0.5))[:, None]
    dx, dy = cfx * dc, cfy * dc  # each coarse pixel's displacement q - p, coarse px
    for _ in range(SHUTTER_COARSE_STEPS):
        mx, my = gxc - dx, gyc - dy
        dx = cv2.remap(cfx, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE) * dc
        dy = cv2.remap(cfy, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE) * dc
    gx, gy = _grid(h, w)
    delay = _row_delays(h, readout_s)
    # Scaled to full-size px before the (bilinear, so linear) upsampling: exact, k being a power of two.
    mx = cv2.subtract(gx, cv2.resize(dx * np.float32(k), (k * wc, k * hc), interpolation=cv2.INTER_LINEAR)[:h, :w])
    my = cv2.subtract(gy, cv2.resize(dy * np.float32(k), (k * wc, k * hc), interpolation=cv2.INTER_LINEAR)[:h, :w])
    at = Remap((mx, my))  # both components through the same maps: converted to fixed point once
    ax, ay = warp(fx, at), warp(fy, at)
    # The maps in place of the samples (no new arrays: a frame's allocations cost page faults).
    np.multiply(ax, delay, out=ax)
    np.multiply(ay, delay, out=ay)
    return cv2.subtract(gx, ax, dst=ax), cv2.subtract(gy, ay, dst=ay)


def rolling_shutter(flow: FrameFlow, depth: np.ndarray, readout_s: float) -> RollingShutter | None:
    """The rolling shutter of readout ``readout_s`` (None: a global shutter) for a frame's flows.

    Row ``y`` is exposed at ``d(y) = R ((y + 0.5) / H - 1/2)`` after the frame's time. The static world's
    flow is smooth, so its pixel ``q`` is found backwards: the point ``p = q - f(p) d`` (by fixed-point steps,
    :func:`_static_shutter_maps`). A moving actor's pixel ``p`` (moving against the static world by at least
    :data:`MIN_STREAK_PX` over the readout) is carried forwards to ``p + f(p) d(y')``, ``y'`` its own new row
    (one fixed-point step), rounded to a pixel; where two land on one pixel the nearer (``depth``) wins."""
    if readout_s <= 0:
        return None
    h, w = flow.static.shape[:2]
    delay = _row_delays(h, readout_s)
    mx, my = _static_shutter_maps(*_planes(flow.static), readout_s)
    rows, cols, f = flow.moving(readout_s)
    moving = np.zeros((h, w), bool)
    moving[rows, cols] = True
    src = rows * w + cols
    ty = rows + f[:, 1] * delay[rows, 0]
    row_delay = np.float32(readout_s) * ((np.clip(np.rint(ty), 0, h - 1) + 0.5) / h - 0.5)
    x = np.rint(cols + f[:, 0] * row_delay).astype(np.int64)
    y = np.rint(rows + f[:, 1] * row_delay).astype(np.int64)
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    src, x, y = src[inside], x[inside], y[inside]
    order = np.argsort(-depth.reshape(-1)[src], kind="stable")  # farthest first: the nearest written last
    return RollingShutter(maps=(mx, my), src=src[order], dst=(y * w + x)[order], moving=moving, movers=(rows, cols, f))


class Remap:
    """Maps (two (H, W) float32, source column and row of each output pixel) prepared once for every array
    that goes through them: ``cv2.remap`` turns float maps into its fixed-point form (1/32 px) on every call,
    so the same maps given already in that form (``cv2.convertMaps``, for bilinear and for nearest, each made
    on first use) give the same pixels for less."""

    def __init__(self, maps: tuple[np.ndarray, np.ndarray]) -> None:
        self.maps = maps
        self._fixed: dict[bool, tuple[np.ndarray, np.ndarray | None]] = {}

    def fixed(self, nearest: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The fixed-point maps for nearest or bilinear sampling (made once)."""
        if nearest not in self._fixed:
            m1, m2 = cv2.convertMaps(self.maps[0], self.maps[1], cv2.CV_16SC2, nninterpolation=nearest)
            self._fixed[nearest] = (m1, None if nearest else m2)
        return self._fixed[nearest]


def warp(array: np.ndarray, maps: tuple[np.ndarray, np.ndarray] | Remap, nearest: bool = False) -> np.ndarray:
    """``array`` (H, W[, C]) resampled through ``maps`` (bilinear, or nearest for labels and depth): float maps,
    or a :class:`Remap` (the same result)."""
    if array.dtype == np.int32:  # slots
        if nearest:  # nearest sampling copies each value whole: its 32 bits go through as a float32's
            return warp(np.ascontiguousarray(array).view(np.float32), maps, True).view(np.int32)
        return warp(array.astype(np.float32), maps, nearest).astype(np.int32)  # (< 2^24: exact through float32)
    interpolation = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    if isinstance(maps, Remap):
        m1, m2 = maps.fixed(nearest)
        return cv2.remap(array, m1, m2, interpolation, borderMode=cv2.BORDER_REPLICATE)
    return cv2.remap(array, maps[0], maps[1], interpolation, borderMode=cv2.BORDER_REPLICATE)


__all__ = [
    "GATHER_BANDS",
    "MAX_GATHER_PASSES",
    "MAX_SPLAT_SAMPLES",
    "MIN_STREAK_PX",
    "SHUTTER_COARSE",
    "SHUTTER_COARSE_STEPS",
    "FrameFlow",
    "Movers",
    "Remap",
    "RollingShutter",
    "expose",
    "fill_holes",
    "gather_blur",
    "motion_blur",
    "pixel_flow",
    "rolling_shutter",
    "splat_streaks",
    "warp",
]
