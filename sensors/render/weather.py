"""Rain (a look's ``rain_mm_h``): its extinction and overcast, the wet road and its mirror, and the streaks of
falling drops. Pure numpy / OpenCV on one camera's arrays, in linear light (docs/cameras.md, "Rain").

Frames and units: rain rate in mm/h; extinction per metre; a camera's rays from its calibration (the ego
moves in the plane, so a pixel's elevation depends on the mounting only); colours linear RGB.
"""

from __future__ import annotations

import cv2
import numpy as np

from rvd.calibration import CameraCalibration

#: A wet road's albedo against a dry one's (a water film darkens asphalt to about half), and wet grass's.
WET_PAVED_ALBEDO = 0.5
WET_TERRAIN_ALBEDO = 0.8
#: Water's reflectance at normal incidence (n = 1.33), Schlick's approximation's R0.
WATER_R0 = 0.02
#: A lamp's image in a wet road against the lamp (water's reflectance near grazing incidence, the film rough).
LAMP_REFLECTANCE = 0.15
#: A ground pixel is paved (road, sidewalk, marking) when it lies more than this above the terrain's sheet: half
#: the height the paved surfaces stand above it (:data:`sensors.render.meshes.TERRAIN_BELOW_PAVED_M`).
PAVED_ABOVE_TERRAIN_M = 0.075


def rain_extinction_per_m(rain_mm_h: float) -> float:
    """Extinction (1/m) of visible light by rain of this rate: ``0.25 R^0.63`` per km (the empirical fit used
    for visibility in rain; 10 mm/h alone leaves 3.7 km of meteorological visibility, 50 mm/h 1.3 km)."""
    return 0.25 * max(float(rain_mm_h), 0.0) ** 0.63 / 1000.0


def rain_overcast(rain_mm_h: float) -> float:
    """The overcast under rain of this rate: 0.75 for a drizzle, rising to 1 at 20 mm/h."""
    return float(0.75 + 0.25 * min(float(rain_mm_h) / 20.0, 1.0)) if rain_mm_h > 0 else 0.0


def wet_mirror(cam: CameraCalibration) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel of a camera: the Fresnel reflectance (H, W) float32 of a level water film seen along its
    ray (Schlick: ``R0 + (1 - R0)(1 - cos i)^5``, ``cos i`` the sine of the ray's depression), and the sky
    gradient's position (H, W, 1) float32 of the mirrored ray (the renderer's sky law: 0 at the horizon, 1 from
    35 deg up). Rays above the horizon get reflectance 0."""
    h, w = cam.image_size.height_px, cam.image_size.width_px
    k = cam.intrinsics
    x = ((np.arange(w, dtype=np.float64) + 0.5 - k.cx_px) / k.fx_px)[None, :]
    y = ((np.arange(h, dtype=np.float64) + 0.5 - k.cy_px) / k.fy_px)[:, None]
    R = cam.T_ego_from_sensor_array[:3, :3]
    up = (R[2, 0] * x + R[2, 1] * y + R[2, 2]) / np.sqrt(x * x + y * y + 1.0)
    down = np.clip(-up, 0.0, 1.0)
    fresnel = np.where(up < 0, WATER_R0 + (1 - WATER_R0) * (1 - down) ** 5, 0.0).astype(np.float32)
    t = (np.clip(np.arcsin(down) / np.deg2rad(35.0), 0.0, 1.0) ** 0.7)[..., None].astype(np.float32)
    return fresnel, t


def paved(depth_m: np.ndarray, K: np.ndarray, T_world_from_cam: np.ndarray, terrain_z_m: float) -> np.ndarray:
    """(H, W) bool: the pixels whose surface point lies more than :data:`PAVED_ABOVE_TERRAIN_M` above the terrain
    at world height ``terrain_z_m``: roads, sidewalks and markings, never the fields, whatever their colours or
    textures (a look's random ones included). ``depth_m`` (H, W) float32 metres along the optical axis (0: sky),
    ``K`` the camera's (3, 3) intrinsics, ``T_world_from_cam`` its (4, 4) pose (OpenCV camera frame).

    A pixel's point is ``depth (x, y, 1)`` in the camera frame, ``(x, y)`` its centre's normalised coordinates,
    so its world height is ``t_z + depth (R_zx x + R_zy y + R_zz)``: two planes and a product per frame."""
    h, w = depth_m.shape
    x = ((np.arange(w, dtype=np.float32) + 0.5 - K[0, 2]) / K[0, 0])[None, :]
    y = ((np.arange(h, dtype=np.float32) + 0.5 - K[1, 2]) / K[1, 1])[:, None]
    r = np.asarray(T_world_from_cam, dtype=np.float64)[2]
    rise = (np.float32(r[0]) * x + np.float32(r[1]) * y) + np.float32(r[2])  # world z per metre of depth
    above = cv2.multiply(depth_m, rise, dtype=cv2.CV_32F)
    return (above > np.float32(terrain_z_m + PAVED_ABOVE_TERRAIN_M - r[3])) & (depth_m > 0)


def wet_ground(linear: np.ndarray, ground: np.ndarray, is_paved: np.ndarray, fresnel: np.ndarray,
               sky_mirror: np.ndarray) -> None:
    """Wet the ground in place: paved pixels darken to :data:`WET_PAVED_ALBEDO` and mirror the sky by their
    Fresnel reflectance, the rest darken to :data:`WET_TERRAIN_ALBEDO` (``linear`` (H, W, 3) float32, the
    masks (H, W) bool, ``sky_mirror`` (H, W, 3) the mirrored sky's linear light).

    As one gain and one mirror weight per pixel over the whole image (no masked gathers: a tenth of the time)."""
    road = ground & is_paved
    f = np.where(road, fresnel, np.float32(0.0)).astype(np.float32, copy=False)
    gain = np.where(road, (np.float32(1.0) - f) * np.float32(WET_PAVED_ALBEDO),
                    np.where(ground, np.float32(WET_TERRAIN_ALBEDO), np.float32(1.0))).astype(np.float32, copy=False)
    linear *= gain[..., None]
    linear += f[..., None] * sky_mirror


def rain_streaks(rng: np.random.Generator, height_px: int, width_px: int, rain_mm_h: float,
                 brightness: float) -> np.ndarray:
    """Streaks (H, W) float32 of drops falling close to the lens over the exposure, to add in linear light
    (times the sky's brightness ``brightness``): their number grows with the rate (about 60 per megapixel
    per mm/h, at most 4000 per megapixel), each 2-6 % of the image height long, within 12 deg of the vertical,
    of linear level 0.03-0.10 times ``brightness``, antialiased and softened by a 1 px blur."""
    area = height_px * width_px / 1e6
    n = int(min(60.0 * rain_mm_h, 4000.0) * area)
    layer = np.zeros((height_px, width_px), np.float32)
    if n == 0:
        return layer
    x = rng.uniform(0, width_px, n)
    y = rng.uniform(0, height_px, n)
    length = rng.uniform(0.02, 0.06, n) * height_px
    angle = np.deg2rad(rng.uniform(-12.0, 12.0, n))
    level = rng.uniform(0.03, 0.10, n) * brightness
    x1, y1 = x + np.sin(angle) * length, y + np.cos(angle) * length
    for a, b, c, d, v in zip(x, y, x1, y1, level, strict=True):
        cv2.line(layer, (int(a * 16), int(b * 16)), (int(c * 16), int(d * 16)), float(v), 1, cv2.LINE_AA, 4)
    return cv2.GaussianBlur(layer, (0, 0), 0.7)


__all__ = ["LAMP_REFLECTANCE", "PAVED_ABOVE_TERRAIN_M", "WATER_R0", "WET_PAVED_ALBEDO", "WET_TERRAIN_ALBEDO", "paved",
           "rain_extinction_per_m", "rain_overcast", "rain_streaks", "wet_ground", "wet_mirror"]
