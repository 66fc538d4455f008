"""Radar targets as two image channels of camera A: range and range rate (paper section III-C).

Per radar scan:

1. **Ego-motion subtraction.** The radar reports range rate relative to the moving ego. The
   estimate of the ego's motion nearest in time to the scan (the radar and the cameras are not
   synchronised, paper III-C) gives the radar's own velocity, ``v_R = v + omega x r_R`` (ego
   frame: ``v`` the ego's velocity, ``omega`` its yaw rate about z, ``r_R`` the radar's
   position). The radar's motion alone makes a target at azimuth ``az`` appear with
   range rate ``-v_R . u`` (``u`` the unit line of sight in the horizontal plane), so::

       range_rate_compensated = range_rate + v_R . u

   which is the target's own radial velocity over the ground: 0 for anything standing still
   (the background), the target's speed along the line of sight for moving actors. (A target
   moving exactly with the ego measures 0 and reads ``v_R . u`` after compensation.)
2. **Projection (eq. 5).** ``x_A = P_A T_AR X_R``. The radar measures no elevation, so a
   target is placed at ``target_height_m`` above the ground (default 0.5 m: bumper height,
   where a car's strongest return is and where the default rig's radar sits) on the line of
   sight at its azimuth; the flat ground is z = 0 of the ego frame. Targets behind A or outside
   the image are dropped.
3. **Drawing.** Each target is a filled circle of ``circle_radius_px`` (pixels of the image the
   channels are drawn in: the dataset's cropped and downscaled image; a pixel is inside when
   its centre is within the radius). Where circles overlap, the nearer target wins (smaller
   range; ties to the earlier target).

Channel values (uint8):

* range: ``1 + round(254 * min(range_m, range_max_m) / range_max_m)``; 0 where there is no target;
* range rate: ``clip(round(127 + range_rate_scale * rr_mps), 0, 255)``, 127 = 0 m/s (paper III-C),
  ``range_rate_scale`` = 127 / ``range_rate_max_mps`` values per m/s (default +-40 m/s over the
  full range: 3.175 per m/s); 127 where there is no target, like anything standing still.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rvd import geometry
from rvd.calibration import Rig
from rvd.dataset import RANGE_RATE_ZERO_VALUE
from rvd.frame_selection import nearest_index


@dataclass(frozen=True)
class RadarChannelSettings:
    """How radar targets become image channels (module docstring)."""

    circle_radius_px: float = 3.0
    target_height_m: float = 0.5
    range_max_m: float = 200.0
    range_rate_max_mps: float = 40.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.circle_radius_px <= 50.0:
            raise ValueError(f"circle_radius_px: must be in [0, 50], got {self.circle_radius_px}")
        if not -1.0 <= self.target_height_m <= 5.0:
            raise ValueError(f"target_height_m: must be in [-1, 5], got {self.target_height_m}")
        if not self.range_max_m > 0:
            raise ValueError(f"range_max_m: must be > 0, got {self.range_max_m}")
        if not self.range_rate_max_mps > 0:
            raise ValueError(f"range_rate_max_mps: must be > 0, got {self.range_rate_max_mps}")

    @property
    def range_rate_scale(self) -> float:
        """Channel values per m/s of range rate."""
        return 127.0 / self.range_rate_max_mps


def radar_velocity_ego(velocity_mps: ArrayLike, yaw_rate_rad_s: ArrayLike, radar_position_ego_m: ArrayLike,
                       ) -> NDArray[np.float64]:
    """The radar's velocity (N, 3) m/s, ego frame: ``v + omega z x r`` for ego velocities (N, 3)
    and yaw rates (N,) at a radar mounted at ``radar_position_ego_m`` (3,)
    (:func:`rvd.geometry.point_velocity_on_rigid_body`, the lever arm the radar model uses too)."""
    v = np.asarray(velocity_mps, dtype=np.float64).reshape(-1, 3)
    w = np.asarray(yaw_rate_rad_s, dtype=np.float64).reshape(-1)
    return geometry.point_velocity_on_rigid_body(v, w, radar_position_ego_m)


def compensate_range_rate(rig: Rig, azimuth_rad: ArrayLike, range_rate_mps: ArrayLike, scan_t_ns: ArrayLike,
                          ego_t_ns: ArrayLike, ego_velocity_mps: ArrayLike, ego_yaw_rate_rad_s: ArrayLike,
                          ) -> NDArray[np.float64]:
    """Ego-motion-compensated range rate (M,) m/s of targets (M,) seen at times ``scan_t_ns`` (M,).

    For each target the ego-motion estimate nearest in time (``ego_t_ns`` (E,) sorted, with
    velocities (E, 3) ego frame and yaw rates (E,)) is used: ``rr + v_R . u`` (module docstring).
    """
    az = np.asarray(azimuth_rad, dtype=np.float64).reshape(-1)
    rr = np.asarray(range_rate_mps, dtype=np.float64).reshape(-1)
    if az.size == 0:
        return rr.copy()
    k = nearest_index(ego_t_ns, np.asarray(scan_t_ns, dtype=np.int64).reshape(-1))
    T = rig.radar.T_ego_from_sensor_array
    v_radar_ego = radar_velocity_ego(np.asarray(ego_velocity_mps)[k], np.asarray(ego_yaw_rate_rad_s)[k], T[:3, 3])
    v_radar = v_radar_ego @ T[:3, :3]  # into the radar frame: R^T v
    u = np.column_stack([np.cos(az), np.sin(az), np.zeros_like(az)])
    return rr + np.einsum("ij,ij->i", v_radar, u)


def project_targets(rig: Rig, range_m: ArrayLike, azimuth_rad: ArrayLike, target_height_m: float,
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pixels (M, 2) in A's full image and depths (M,) m of radar targets (paper eq. 5).

    The target is on the horizontal line of sight at ``azimuth_rad`` from the radar, at
    ``range_m``, lifted to ``target_height_m`` above the ground (ego z = 0). Points behind the
    camera get NaN pixels; through a distorting lens (A's coefficients) the pixel is where the lens images
    the target, NaN beyond its field.
    """
    r = np.asarray(range_m, dtype=np.float64).reshape(-1)
    az = np.asarray(azimuth_rad, dtype=np.float64).reshape(-1)
    X_R = np.column_stack([r * np.cos(az), r * np.sin(az), np.zeros_like(r)])
    X_ego = geometry.transform_points(rig.radar.T_ego_from_sensor_array, X_R)
    X_ego[:, 2] = target_height_m
    X_cam = geometry.transform_points(rig.camera_a.T_sensor_from_ego, X_ego)
    return rig.camera_a.project(X_cam)


def encode_range(range_m: ArrayLike, range_max_m: float) -> NDArray[np.uint8]:
    r = np.clip(np.asarray(range_m, dtype=np.float64), 0.0, range_max_m)
    return (1 + np.round(254.0 * r / range_max_m)).astype(np.uint8)


def encode_range_rate(range_rate_mps: ArrayLike, range_rate_max_mps: float) -> NDArray[np.uint8]:
    v = RANGE_RATE_ZERO_VALUE + np.round(np.asarray(range_rate_mps, dtype=np.float64) * 127.0 / range_rate_max_mps)
    return np.clip(v, 0, 255).astype(np.uint8)


def decode_range_rate(value: ArrayLike, range_rate_max_mps: float) -> NDArray[np.float64]:
    """Inverse of :func:`encode_range_rate` (to the channel's resolution)."""
    return (np.asarray(value, dtype=np.float64) - RANGE_RATE_ZERO_VALUE) * range_rate_max_mps / 127.0


def draw_circles(uv_px: ArrayLike, range_m: ArrayLike, values: ArrayLike, width_px: int, height_px: int,
                 radius_px: float, background: ArrayLike) -> NDArray[np.uint8]:
    """Draw filled circles into a (H, W, C) uint8 image, the nearest target winning (vectorised).

    ``uv_px`` (M, 2) circle centres in the image's pixels; ``range_m`` (M,) decides who wins
    where circles overlap (smaller wins; ties go to the lower index); ``values`` (M, C) uint8
    per target; ``background`` (C,) the value where no circle is. Pixel (col, row) is inside a
    circle when its centre (col + 0.5, row + 0.5) is within ``radius_px`` of the target.
    """
    bg = np.asarray(background, dtype=np.uint8).reshape(-1)
    # One row, then the rows: numpy broadcasts a (C,) value over (H, W, C) a pixel at a time (1.1 ms at
    # 640 x 256 x 2), a (W, C) row over H as whole rows (0.01 ms).
    row = np.empty((width_px, bg.size), dtype=np.uint8)
    row[...] = bg
    img = np.empty((height_px, width_px, bg.size), dtype=np.uint8)
    img[...] = row
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    vals = np.asarray(values, dtype=np.uint8).reshape(uv.shape[0], bg.size)
    rng = np.asarray(range_m, dtype=np.float64).reshape(-1)
    ok = np.isfinite(uv).all(axis=1)
    ok &= (uv[:, 0] > -radius_px) & (uv[:, 0] < width_px + radius_px)
    ok &= (uv[:, 1] > -radius_px) & (uv[:, 1] < height_px + radius_px)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return img
    reach = int(np.ceil(radius_px)) + 1
    offsets = np.arange(-reach, reach + 1)
    dc, dr = np.meshgrid(offsets, offsets, indexing="xy")
    dc, dr = dc.ravel(), dr.ravel()
    base = np.floor(uv[idx]).astype(np.int64)  # (T, 2) col, row of the centre pixel
    cols = base[:, 0:1] + dc[None, :]  # (T, S)
    rows = base[:, 1:2] + dr[None, :]
    inside = ((cols + 0.5 - uv[idx, 0:1]) ** 2 + (rows + 0.5 - uv[idx, 1:2]) ** 2) <= radius_px ** 2
    inside &= (cols >= 0) & (cols < width_px) & (rows >= 0) & (rows < height_px)
    t_of, s_of = np.nonzero(inside)
    if t_of.size == 0:
        return img
    pix = rows[t_of, s_of] * width_px + cols[t_of, s_of]
    target = idx[t_of]
    # The nearest target per pixel: sort by (pixel, range, index) and take each pixel's first.
    order = np.lexsort((target, rng[target], pix))
    pix, target = pix[order], target[order]
    first = np.ones(pix.size, bool)
    first[1:] = pix[1:] != pix[:-1]
    flat = img.reshape(-1, bg.size)
    flat[pix[first]] = vals[target[first]]
    return img


@dataclass(frozen=True)
class ImageTransform:
    """Maps A's full-image pixels to the output image: ``(u, v - top_px) * scale``, size W x H."""

    top_px: float
    scale: float
    width_px: int
    height_px: int

    def apply(self, uv_px: ArrayLike) -> NDArray[np.float64]:
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        return np.column_stack([uv[:, 0] * self.scale, (uv[:, 1] - self.top_px) * self.scale])


def radar_channels(rig: Rig, range_m: ArrayLike, azimuth_rad: ArrayLike, range_rate_compensated_mps: ArrayLike,
                   transform: ImageTransform, settings: RadarChannelSettings) -> NDArray[np.uint8]:
    """The two radar channels (H, W, 2) uint8 of one scan's targets (M,), drawn in the output image.

    ``range_rate_compensated_mps`` is after :func:`compensate_range_rate`; ``transform`` maps A's
    full pixels into the output image (the dataset's crop and downscale).
    """
    r = np.asarray(range_m, dtype=np.float64).reshape(-1)
    uv_full, depth = project_targets(rig, r, azimuth_rad, settings.target_height_m)
    uv = transform.apply(uv_full)
    uv[~(depth > 0)] = np.nan
    values = np.column_stack([encode_range(r, settings.range_max_m),
                              encode_range_rate(range_rate_compensated_mps, settings.range_rate_max_mps)])
    return draw_circles(uv, r, values, transform.width_px, transform.height_px, settings.circle_radius_px,
                        background=(0, RANGE_RATE_ZERO_VALUE))
