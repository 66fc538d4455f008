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

from dataclasses import dataclass

import cv2
import numpy as np

#: The most passes of the two-tap gather (2^passes taps: 16) and splat samples per moving actor pixel (a longer
#: streak is sampled every |d| / 16 px).
MAX_GATHER_PASSES = 4
MAX_SPLAT_SAMPLES = 16
#: Below this displacement (px) a pixel is not blurred.
MIN_STREAK_PX = 0.25


@dataclass(frozen=True)
class Movers:
    """The drawn actors' rigid motion, one row per segmentation slot 1..n: ``centre_w`` (n, 3) m (a point on
    the yaw axis), ``velocity_w`` (n, 3) m/s, ``yaw_rate`` (n,) rad/s (about world z)."""

    centre_w: np.ndarray
    velocity_w: np.ndarray
    yaw_rate: np.ndarray


def _rays(K: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    x = ((np.arange(w, dtype=np.float32) + 0.5 - np.float32(K[0, 2])) / np.float32(K[0, 0]))[None, :]
    y = ((np.arange(h, dtype=np.float32) + 0.5 - np.float32(K[1, 2])) / np.float32(K[1, 1]))[:, None]
    return x, y


def _image_velocity(K: np.ndarray, P: tuple[np.ndarray, np.ndarray, np.ndarray],
                    V: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """d(u, v)/dt (..., 2) of camera-frame points ``P`` moving at ``V`` (camera frame)."""
    X, Y, Z = P
    Vx, Vy, Vz = V
    inv = 1.0 / np.maximum(Z, np.float32(1e-3))
    du = np.float32(K[0, 0]) * (Vx - X * inv * Vz) * inv
    dv = np.float32(K[1, 1]) * (Vy - Y * inv * Vz) * inv
    return np.stack([du, dv], axis=-1).astype(np.float32)


def pixel_flow(depth: np.ndarray, slots: np.ndarray, K: np.ndarray, T_world_from_cam: np.ndarray,
               ego_position_w: np.ndarray, ego_velocity_w: np.ndarray, ego_yaw_rate: float,
               movers: Movers | None) -> tuple[np.ndarray, np.ndarray]:
    """The image flow of every pixel, px/s: ``(static, full)``, each (H, W, 2) float32.

    ``static`` treats every pixel as part of the static world (the camera's motion alone; sky pixels,
    ``depth == 0``, at infinity: the camera's rotation alone); ``full`` adds, at the pixels of drawn actors
    (``slots`` 1..n, n the rows of ``movers``), each actor's rigid motion. ``depth`` (H, W) m along the
    optical axis; ``ego_position_w`` (3,) the point the ego's yaw rate turns about; velocities world frame.
    """
    h, w = depth.shape
    x, y = _rays(K, h, w)
    R_wc = np.asarray(T_world_from_cam, dtype=np.float64)[:3, :3]
    R_cw = R_wc.T
    C_w = np.asarray(T_world_from_cam, dtype=np.float64)[:3, 3]
    e = np.asarray(ego_position_w, dtype=np.float64)
    w_ego = float(ego_yaw_rate)
    v_cam_w = np.asarray(ego_velocity_w, dtype=np.float64) + w_ego * np.array([-(C_w[1] - e[1]), C_w[0] - e[0], 0.0])
    omega_c = (R_cw @ np.array([0.0, 0.0, w_ego])).astype(np.float32)
    v_cam_c = (R_cw @ v_cam_w).astype(np.float32)
    sky = depth <= 0
    Z = np.where(sky, np.float32(1.0), depth).astype(np.float32)
    X, Y = x * Z, y * Z
    # A static point seen from a moving, turning camera: dP/dt = -v_cam - omega x P (camera frame).
    trans = np.where(sky, np.float32(0.0), np.float32(1.0))
    Vx = -v_cam_c[0] * trans - (omega_c[1] * Z - omega_c[2] * Y)
    Vy = -v_cam_c[1] * trans - (omega_c[2] * X - omega_c[0] * Z)
    Vz = -v_cam_c[2] * trans - (omega_c[0] * Y - omega_c[1] * X)
    static = _image_velocity(K, (X, Y, Z), (Vx, Vy, Vz))
    full = static
    if movers is not None and len(movers.yaw_rate):
        n = len(movers.yaw_rate)
        rows, cols = np.nonzero((slots >= 1) & (slots <= n))
        if len(rows):
            full = static.copy()
            j = slots[rows, cols] - 1
            P_c = np.stack([X[rows, cols], Y[rows, cols], Z[rows, cols]], axis=1).astype(np.float64)
            P_w = P_c @ R_wc.T + C_w
            c = np.asarray(movers.centre_w, dtype=np.float64)[j]
            om = np.asarray(movers.yaw_rate, dtype=np.float64)[j]
            v_w = np.asarray(movers.velocity_w, dtype=np.float64)[j] + np.stack(
                [-om * (P_w[:, 1] - c[:, 1]), om * (P_w[:, 0] - c[:, 0]), np.zeros_like(om)], axis=1)
            extra = (v_w @ R_cw.T).astype(np.float32)  # the point's own velocity, camera frame
            P = (P_c[:, 0].astype(np.float32), P_c[:, 1].astype(np.float32), P_c[:, 2].astype(np.float32))
            V = (Vx[rows, cols] + extra[:, 0], Vy[rows, cols] + extra[:, 1], Vz[rows, cols] + extra[:, 2])
            full[rows, cols] = _image_velocity(K, P, V)
    return static, full


def _grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return gx, gy


def gather_blur(image: np.ndarray, displacement: np.ndarray) -> np.ndarray:
    """``image`` (H, W, C) float32 or uint8 averaged along ``displacement`` (H, W, 2) px (the path over the
    exposure, centred): ``2^p`` taps at the midpoints of ``[-1/2, 1/2] d``, as ``p`` passes of a two-tap
    filter. Each pixel gets the passes its own displacement needs (``p = ceil(log2 |d|) + 1``, at most
    :data:`MAX_GATHER_PASSES`; none below :data:`MIN_STREAK_PX`), each pass computed on the bounding box of
    the pixels that still need it."""
    mag = np.sqrt((displacement ** 2).sum(axis=-1)) if displacement.size else np.zeros(displacement.shape[:2])
    if not mag.size or float(mag.max()) < MIN_STREAK_PX:
        return image
    need = np.clip(np.ceil(np.log2(np.maximum(mag, 1.0))) + 1, 1, MAX_GATHER_PASSES).astype(np.int8)
    need[mag < MIN_STREAK_PX] = 0
    h, w = image.shape[:2]
    out = image.copy()
    for i in range(1, int(need.max()) + 1):
        todo = need >= i
        rows, cols = np.flatnonzero(todo.any(axis=1)), np.flatnonzero(todo.any(axis=0))
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        step = displacement[r0:r1, c0:c1] / np.float32(2 ** (i + 1))
        reach = int(np.ceil(np.abs(step).max())) + 2
        R0, R1, C0, C1 = max(r0 - reach, 0), min(r1 + reach, h), max(c0 - reach, 0), min(c1 + reach, w)
        gx, gy = _grid(r1 - r0, c1 - c0)
        gx += np.float32(c0 - C0)
        gy += np.float32(r0 - R0)
        source = np.ascontiguousarray(out[R0:R1, C0:C1])
        a = cv2.remap(source, gx + step[..., 0], gy + step[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        b = cv2.remap(source, gx - step[..., 0], gy - step[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mixed = cv2.addWeighted(a, 0.5, b, 0.5, 0.0).reshape(r1 - r0, c1 - c0, -1)
        target = out[r0:r1, c0:c1].reshape(r1 - r0, c1 - c0, -1)
        np.copyto(target, mixed, where=todo[r0:r1, c0:c1, None])
    return out


def splat_streaks(colours: np.ndarray, rows: np.ndarray, cols: np.ndarray, displacement: np.ndarray,
                  h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Spread the pixels (``rows``, ``cols``; ``colours`` (M, C) float32) each along its ``displacement``
    (M, 2) px, in equal shares at the midpoints of ``[-1/2, 1/2] d`` (bilinear). Returns the accumulated
    colour (H, W, C) and coverage (H, W) float32: a pixel wholly covered over the exposure has 1."""
    longest = float(np.sqrt((displacement ** 2).sum(axis=1)).max()) if len(rows) else 0.0
    k = int(np.clip(np.ceil(longest) + 1, 1, MAX_SPLAT_SAMPLES))
    s = (np.arange(k, dtype=np.float32) + 0.5) / k - 0.5
    x = cols[None, :].astype(np.float32) + s[:, None] * displacement[None, :, 0]
    y = rows[None, :].astype(np.float32) + s[:, None] * displacement[None, :, 1]
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    c = colours.shape[1]
    acc = np.zeros((c, h * w), dtype=np.float64)
    cov = np.zeros(h * w, dtype=np.float64)
    share = np.float32(1.0 / k)
    for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xi, yi = x0 + dx, y0 + dy
        ok = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        idx = (yi * w + xi)[ok]
        weight = (wgt * share)[ok]
        cov += np.bincount(idx, weight, minlength=h * w)
        for ch in range(c):
            acc[ch] += np.bincount(idx, (weight * np.broadcast_to(colours[:, ch], wgt.shape)[ok]), minlength=h * w)
    return (acc.T.reshape(h, w, c).astype(np.float32), cov.reshape(h, w).astype(np.float32))


def fill_holes(image: np.ndarray, holes: np.ndarray, margin: int = 4) -> np.ndarray:
    """``image`` (H, W, C) float32 or uint8 with the pixels of ``holes`` (H, W) bool filled from their surroundings: the
    background an actor hides, for the parts of its streak where it does not cover it all the exposure.

    Push-pull on the holes' bounding box with ``margin``: the known pixels are averaged down an image pyramid
    (each level the weighted mean of the one below), and every hole takes the value of the finest level that
    knows its place, the coarser levels blended up bilinearly. A hole's value is a weighted mean of the known
    pixels around it (within their range: no overshoot), smooth across the hole; a few ms where inpainting
    (OpenCV's Navier-Stokes) took tens."""
    rows, cols = np.nonzero(holes)
    if not len(rows):
        return image
    h, w = holes.shape
    y0, y1 = max(int(rows.min()) - margin, 0), min(int(rows.max()) + margin + 1, h)
    x0, x1 = max(int(cols.min()) - margin, 0), min(int(cols.max()) + margin + 1, w)
    known = (~holes[y0:y1, x0:x1]).astype(np.float32)
    crop = np.ascontiguousarray(image[y0:y1, x0:x1], dtype=np.float32)
    out = image.copy()
    filled = _push_pull(crop * known[..., None], known)
    out[y0:y1, x0:x1] = np.clip(np.rint(filled), 0, 255) if image.dtype == np.uint8 else filled
    return out


def _push_pull(weighted: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """The weighted mean image (h, w, C) of ``weighted`` (values times ``weight``) with ``weight`` (h, w) 0 at
    the holes: known pixels as they are, holes from the coarser levels (recursively, halving each time)."""
    h, w = weight.shape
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


def motion_blur(linear: np.ndarray, slots: np.ndarray, n: int, static_flow: np.ndarray, full_flow: np.ndarray,
                exposure_s: float) -> np.ndarray:
    """The image (H, W, 3) integrated over an exposure of ``exposure_s`` centred on its time: float32 linear
    light, or uint8 8-bit values (averaged as they are: the day's frames, where the steps of the 8-bit
    encoding's power law over a few pixels' streak are small beside the conversions' cost; the same type back).

    The static world (every pixel, with the moving actors' pixels filled from their surroundings) is
    gathered along ``static_flow``; the pixels of drawn actors (``slots`` 1..n) that move against it are
    splatted along ``full_flow`` and laid over it by their coverage."""
    if exposure_s <= 0:
        return linear
    T = np.float32(exposure_s)
    actor = (slots >= 1) & (slots <= n)
    own = np.sqrt(((full_flow - static_flow) ** 2).sum(axis=-1)) * T
    moving = actor & (own >= MIN_STREAK_PX)
    background = fill_holes(linear, moving) if moving.any() else linear
    out = gather_blur(background, static_flow * T)
    if not moving.any():
        return out if out is not background else linear
    rows, cols = np.nonzero(moving)
    acc, cov = splat_streaks(linear[rows, cols].astype(np.float32), rows, cols, full_flow[rows, cols] * T,
                             *slots.shape)
    covered_rows, covered_cols = np.flatnonzero(cov.any(axis=1)), np.flatnonzero(cov.any(axis=0))
    r0, r1 = int(covered_rows[0]), int(covered_rows[-1]) + 1
    c0, c1 = int(covered_cols[0]), int(covered_cols[-1]) + 1
    c = cov[r0:r1, c0:c1, None]
    mixed = acc[r0:r1, c0:c1] / np.maximum(c, np.float32(1.0)) + (1.0 - np.minimum(c, 1.0)) * out[r0:r1, c0:c1]
    out = out.copy() if out is background else out
    out[r0:r1, c0:c1] = np.clip(np.rint(mixed), 0, 255) if out.dtype == np.uint8 else mixed
    return out


@dataclass(frozen=True)
class RollingShutter:
    """One frame's rolling shutter: the static world's backward ``maps`` (two (H, W) float32 for
    ``cv2.remap``), and the moving actors' pixels forward-mapped: source ``src`` and destination ``dst`` flat
    indices (M,), in drawing order (farthest first, so the nearest is written last), with ``moving`` (H, W)
    bool the moving actors' pixels at the frame's time (the holes their motion opens in the background)."""

    maps: tuple[np.ndarray, np.ndarray]
    src: np.ndarray
    dst: np.ndarray
    moving: np.ndarray

    def apply(self, array: np.ndarray, nearest: bool = False) -> np.ndarray:
        """``array`` (H, W[, C]) as the rolling shutter exposes it: the background warped (bilinear, or nearest
        for labels and depth) with the moving actors' old pixels filled from their surroundings, the moving
        actors' pixels written where their rows saw them."""
        base = array
        if self.moving.any():
            if array.dtype == np.int32:  # labels: the background behind a moving actor holds none
                base = np.where(self.moving, 0, array).astype(np.int32)
            else:
                stack = array[..., None] if array.ndim == 2 else array
                base = fill_holes(np.ascontiguousarray(stack, dtype=np.float32), self.moving)
                base = (base[..., 0] if array.ndim == 2 else base).astype(array.dtype)
        out = warp(base, self.maps, nearest)
        if len(self.src):
            h, w = array.shape[:2]
            flat_out = out.reshape(h * w, -1)
            flat_out[self.dst] = array.reshape(h * w, -1)[self.src]  # later (nearer) writes win
        return out


def rolling_shutter(static_flow: np.ndarray, full_flow: np.ndarray, slots: np.ndarray, n: int, depth: np.ndarray,
                    readout_s: float) -> RollingShutter | None:
    """The rolling shutter of readout ``readout_s`` (None: a global shutter) for a frame's flows.

    Row ``y`` is exposed at ``d(y) = R ((y + 0.5) / H - 1/2)`` after the frame's time. The static world's
    flow is smooth, so its pixel ``q`` is found backwards: the point at ``q - f d`` (two fixed-point steps
    from ``f(q)``). A moving actor's pixel ``p`` (``slots`` 1..n, moving against the static world by at least
    :data:`MIN_STREAK_PX` over the readout) is carried forwards to ``p + f(p) d(y')``, ``y'`` its own new row
    (one fixed-point step), rounded to a pixel; where two land on one pixel the nearer (``depth``) wins."""
    if readout_s <= 0:
        return None
    h, w = static_flow.shape[:2]
    gx, gy = _grid(h, w)
    delay = (np.float32(readout_s) * ((np.arange(h, dtype=np.float32) + 0.5) / h - 0.5))[:, None]
    mx, my = gx - static_flow[..., 0] * delay, gy - static_flow[..., 1] * delay
    for _ in range(2):
        at = cv2.remap(static_flow, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mx, my = gx - at[..., 0] * delay, gy - at[..., 1] * delay
    own = np.sqrt(((full_flow - static_flow) ** 2).sum(axis=-1)) * np.float32(readout_s)
    moving = (slots >= 1) & (slots <= n) & (own >= MIN_STREAK_PX)
    rows, cols = np.nonzero(moving)
    src = rows * w + cols
    f = full_flow[rows, cols]
    ty = rows + f[:, 1] * delay[rows, 0]
    row_delay = np.float32(readout_s) * ((np.clip(np.rint(ty), 0, h - 1) + 0.5) / h - 0.5)
    x = np.rint(cols + f[:, 0] * row_delay).astype(np.int64)
    y = np.rint(rows + f[:, 1] * row_delay).astype(np.int64)
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    src, x, y = src[inside], x[inside], y[inside]
    order = np.argsort(-depth.reshape(-1)[src], kind="stable")  # farthest first: the nearest written last
    return RollingShutter(maps=(mx, my), src=src[order], dst=(y * w + x)[order], moving=moving)


def warp(array: np.ndarray, maps: tuple[np.ndarray, np.ndarray], nearest: bool = False) -> np.ndarray:
    """``array`` (H, W[, C]) resampled through ``maps`` (bilinear, or nearest for labels and depth)."""
    if array.dtype == np.int32:  # slots (< 2^24): exact through float32
        return warp(array.astype(np.float32), maps, nearest).astype(np.int32)
    return cv2.remap(array, maps[0], maps[1], cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)


__all__ = [
    "MAX_GATHER_PASSES",
    "MAX_SPLAT_SAMPLES",
    "MIN_STREAK_PX",
    "Movers",
    "RollingShutter",
    "fill_holes",
    "gather_blur",
    "motion_blur",
    "pixel_flow",
    "rolling_shutter",
    "splat_streaks",
    "warp",
]
