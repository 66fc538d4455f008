"""The image operations of a look (:mod:`sensors.render.look`): sun shadows, exposure, white balance,
vignetting and JPEG compression. Pure numpy / OpenCV on one camera's arrays; the renderer calls them
(docs/cameras.md, "The look").

Colour domain: the renderer's images are 8-bit values of ``linear ** (1 / 2.2)`` (the same pure power
law the meshes' colours go through), so a linear gain ``g`` is the factor ``g ** (1 / 2.2)`` on the
8-bit values, exactly (until a value saturates at 255).

Frames: world frame z up; ``T_cam_from_world`` (4, 4) to the OpenCV camera frame; ``K`` (3, 3) pixels,
pixel centres at +0.5 (the project's convention).
"""

from __future__ import annotations

import cv2
import numpy as np

from rvd import geometry

#: 8-bit values are linear ** (1 / GAMMA).
GAMMA = 2.2
#: Below this sun elevation (sin of it) the actors cast no shadow (it would reach the horizon).
_MIN_SUN_SIN = np.sin(np.deg2rad(2.0))
_LUMA = np.array([0.2126, 0.7152, 0.0722])
_LINEAR_LUT = ((np.arange(256) / 255.0) ** GAMMA).astype(np.float32)


# --------------------------------------------------------------------------- gains


def vignetting_gain(K: np.ndarray, width_px: int, height_px: int, k: float) -> np.ndarray:
    """Linear gain (H, W) float32 of ``cos(theta)^(4 k)`` at each pixel centre, theta its angle off the
    optical axis: ``cos^2 theta = 1 / (1 + ((u - cx) / fx)^2 + ((v - cy) / fy)^2)``."""
    u = (np.arange(width_px, dtype=np.float64) + 0.5 - K[0, 2]) / K[0, 0]
    v = (np.arange(height_px, dtype=np.float64) + 0.5 - K[1, 2]) / K[1, 1]
    cos2 = 1.0 / (1.0 + u[None, :] ** 2 + v[:, None] ** 2)
    return (cos2 ** (2.0 * k)).astype(np.float32)


def gain_map(K: np.ndarray, width_px: int, height_px: int, exposure_ev: float,
             white_balance_gains: tuple[float, float, float], vignetting: float) -> np.ndarray:
    """The fixed part of a camera's gains on the 8-bit values, (H, W, 3) float32: exposure ``2^ev``,
    white balance per channel and vignetting, as the factor ``(linear gain) ** (1 / 2.2)``."""
    linear = vignetting_gain(K, width_px, height_px, vignetting)[..., None] * (
        2.0 ** exposure_ev * np.asarray(white_balance_gains, dtype=np.float32))
    return np.power(linear, 1.0 / GAMMA, dtype=np.float32)


def metered_luma(rgb: np.ndarray, step: int = 4) -> float:
    """Mean linear Rec. 709 luma of ``rgb`` (H, W, 3) uint8 over every ``step``-th row and column."""
    sub = rgb[::step, ::step]
    return float(np.tensordot(_LINEAR_LUT[sub], _LUMA.astype(np.float32), axes=([2], [0])).mean())


def metered_linear(linear: np.ndarray, step: int = 4) -> float:
    """As :func:`metered_luma`, on a linear float image (H, W, 3)."""
    sub = linear[::step, ::step]
    return float(np.tensordot(sub, _LUMA.astype(np.float32), axes=([2], [0])).mean())


def linear(rgb: np.ndarray) -> np.ndarray:
    """The linear light (H, W, 3) float32 of 8-bit values (a lookup)."""
    return _LINEAR_LUT[rgb]


def to_srgb8(linear_rgb: np.ndarray) -> np.ndarray:
    """8-bit values (H, W, 3) uint8 of linear light, saturated at 1: ``round(255 min(x, 1) ** (1 / 2.2))``."""
    x = np.clip(linear_rgb, 0.0, 1.0, out=linear_rgb)
    return cv2.convertScaleAbs(cv2.pow(x, 1.0 / GAMMA), alpha=255.0)


def auto_exposure_gain(metered: float, target: float, gain_range: tuple[float, float]) -> float:
    """Linear gain that brings a frame metered at ``metered`` to ``target``, within ``gain_range``."""
    return float(np.clip(target / max(metered, 1e-6), gain_range[0], gain_range[1]))


def apply_gains(rgb: np.ndarray, gains: np.ndarray, linear_scalar: float = 1.0) -> np.ndarray:
    """``rgb`` (H, W, 3) uint8 times ``gains`` (H, W, 3) (8-bit domain factors) and a linear gain
    ``linear_scalar``, rounded and saturated to uint8."""
    scale = float(linear_scalar) ** (1.0 / GAMMA)
    return cv2.multiply(rgb, gains, scale=scale, dtype=cv2.CV_8U)  # in float, rounded and saturated to [0, 255]


# --------------------------------------------------------------------------- shadows


def shadow_darkening(ambient: float, sun_intensity: float, sun_rgb: tuple[float, float, float],
                     sun_sin_elevation: float) -> np.ndarray:
    """Factor (3,) on the 8-bit values of flat ground in an actor's shadow: the ground's baked light is
    ``ambient + 0.92 I cos / pi`` per channel (the renderer's bake, ``cos`` the sun's elevation sine on
    flat ground); in shadow only the ambient is left."""
    sun = 0.92 * sun_intensity * max(sun_sin_elevation, 0.0) / np.pi * np.asarray(sun_rgb)
    return ((ambient / (ambient + sun)) ** (1.0 / GAMMA)).astype(np.float32)


def shadow_outline_world(points_body: np.ndarray, pose: np.ndarray, sun_dir_world: np.ndarray) -> np.ndarray | None:
    """The outline (M, 3) world of the shadow an actor casts on the flat ground it stands on.

    ``points_body`` (P, 3) the actor's convex-hull vertices in its body frame (origin on the ground);
    ``pose`` (4,) x, y, z, yaw of its footprint centre; ``sun_dir_world`` (3,) unit vector towards the
    sun. Each point is moved along the sun's rays to the plane ``z = pose z``; the outline is the convex
    hull of what lands there (counter-clockwise), or None for a sun lower than 2 degrees."""
    return shadow_outlines_world([points_body], np.asarray(pose, dtype=np.float64)[None], sun_dir_world)[0]


def shadow_outlines_world(points_body: list[np.ndarray], poses: np.ndarray,
                          sun_dir_world: np.ndarray) -> list[np.ndarray | None]:
    """:func:`shadow_outline_world` of many actors at once: ``points_body`` one (P_i, 3) array per actor,
    ``poses`` (N, 4); the points of all of them moved in one go, each outline's hull on its own."""
    d = np.asarray(sun_dir_world, dtype=np.float64)
    if d[2] < _MIN_SUN_SIN or not len(points_body):
        return [None] * len(points_body)
    counts = [len(p) for p in points_body]
    p = np.concatenate([np.asarray(q, dtype=np.float64).reshape(-1, 3) for q in points_body])
    pose = np.repeat(np.asarray(poses, dtype=np.float64).reshape(-1, 4), counts, axis=0)
    c, s = np.cos(pose[:, 3]), np.sin(pose[:, 3])
    x = c * p[:, 0] - s * p[:, 1] + pose[:, 0]
    y = s * p[:, 0] + c * p[:, 1] + pose[:, 1]
    along = p[:, 2] / d[2]  # height above the ground over the sun's sine: the run to the ground
    xy = np.column_stack([x - d[0] * along, y - d[1] * along]).astype(np.float32)
    out: list[np.ndarray | None] = []
    for part, z in zip(np.split(xy, np.cumsum(counts)[:-1]), np.asarray(poses).reshape(-1, 4)[:, 2], strict=True):
        hull = cv2.convexHull(part).reshape(-1, 2).astype(np.float64)
        out.append(np.column_stack([hull, np.full(len(hull), z)]))
    return out


def _clip_near(points_cam: np.ndarray, znear: float) -> np.ndarray:
    """Sutherland-Hodgman: the convex polygon (M, 3) cut to ``z >= znear``."""
    if points_cam[:, 2].min() >= znear:  # wholly in front (most outlines): as it is
        return points_cam
    out = []
    n = len(points_cam)
    for i in range(n):
        a, b = points_cam[i], points_cam[(i + 1) % n]
        a_in, b_in = a[2] >= znear, b[2] >= znear
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (znear - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.asarray(out).reshape(-1, 3)


def shadow_mask(outlines_world: list[np.ndarray], T_cam_from_world: np.ndarray, K: np.ndarray,
                width_px: int, height_px: int, znear_m: float) -> np.ndarray:
    """(H, W) bool, True where a pixel's centre lies inside some shadow outline's image (each outline
    cut at the near plane, then projected: a convex polygon, tested against the pixel centres of its
    bounding rectangle, edges included).

    A convex polygon meets each row of pixel centres in one span: every edge bounds the span's left or right
    end (or, level, keeps or drops the whole row), so each row's span is the tightest of those bounds, and
    a pixel is inside when its centre lies within its row's span."""
    mask = np.zeros((height_px, width_px), bool)
    for outline in outlines_world:
        cam = _clip_near(geometry.transform_points(T_cam_from_world, outline), znear_m)
        if len(cam) < 3:
            continue
        uv = cam[:, :2] / cam[:, 2:3] * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])
        x0, y0 = (max(0, int(np.floor(v - 0.5))) for v in uv.min(axis=0))
        x1, y1 = int(np.ceil(min(uv[:, 0].max(), width_px))), int(np.ceil(min(uv[:, 1].max(), height_px)))
        if x0 >= x1 or y0 >= y1:
            continue
        py = np.arange(y0, y1) + 0.5
        nxt = np.roll(uv, -1, axis=0)
        edges = nxt - uv
        area = float(np.sum(uv[:, 0] * nxt[:, 1] - nxt[:, 0] * uv[:, 1]))
        sign = 1.0 if area >= 0 else -1.0
        # Inside an edge (a, e): sign (ex (py - ay) - ey (px - ax)) >= 0, that is c px <= c ax + sign ex (py - ay)
        # with c = sign ey: a right bound where c > 0, a left one where c < 0, the whole row or none where 0.
        c = sign * edges[:, 1]
        run = sign * edges[:, 0, None] * (py[None, :] - uv[:, 1, None])  # (edges, rows)
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = uv[:, 0, None] + run / c[:, None]
        hi = np.min(np.where(c[:, None] > 0, bound, np.inf), axis=0, initial=np.inf)
        lo = np.max(np.where(c[:, None] < 0, bound, -np.inf), axis=0, initial=-np.inf)
        hi[np.any((c[:, None] == 0) & (run < 0), axis=0)] = -np.inf  # a level edge with the row outside it
        px = np.arange(x0, x1) + 0.5
        mask[y0:y1, x0:x1] |= (px >= lo[:, None]) & (px <= hi[:, None])
    return mask


def darken(rgb: np.ndarray, where: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """``rgb`` (H, W, 3) uint8 with the pixels of ``where`` (H, W) bool multiplied by ``factor`` (3,), rounded."""
    out = rgb.copy()
    f = np.asarray(factor, dtype=np.float64).reshape(3)
    x, y, w, h = cv2.boundingRect(np.ascontiguousarray(where).view(np.uint8))  # only where the shadows are
    if w:
        box = (slice(y, y + h), slice(x, x + w))
        region = out[box]  # a view: cv2.copyTo writes into it
        cv2.copyTo(cv2.multiply(rgb[box], (float(f[0]), float(f[1]), float(f[2]), 0.0)),
                   np.ascontiguousarray(where[box]).view(np.uint8), region)
    return out


# --------------------------------------------------------------------------- compression


def jpeg_round_trip(rgb: np.ndarray, quality: int) -> np.ndarray:
    """``rgb`` (H, W, 3) uint8 through a baseline JPEG of ``quality`` (1-100, 4:2:0 chroma, OpenCV's
    libjpeg) and back: what a camera that records JPEG would have given."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("jpeg_quality: OpenCV could not encode the frame as JPEG")
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


__all__ = ["GAMMA", "apply_gains", "auto_exposure_gain", "darken", "gain_map", "jpeg_round_trip", "metered_luma",
           "shadow_darkening", "shadow_mask", "shadow_outline_world",
           "shadow_outlines_world", "vignetting_gain"]
