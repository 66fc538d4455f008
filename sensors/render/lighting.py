"""Light beyond the day's sun and sky: twilight and night, street lamps, the ego's headlights, the vehicles'
lamps (tail, brake, indicators, head), and the glare of a low sun. Used by the renderer when a look sets
``solar_elevation_deg`` (docs/cameras.md, "Dusk and night"); pure numpy / OpenCV on one camera's arrays.

Units. Illuminance in lux; luminous intensity in candela. The renderer's light levels are relative: an
ambient level of 1.0 stands for :data:`REFERENCE_LUX` on the ground, so a lamp adds ``E / REFERENCE_LUX``
to a pixel's light level. Colours are linear RGB. Frames: world z up; the OpenCV camera frame.

Approximations, stated: every surface takes a lamp's light as the flat ground would (incidence from the
vertical), vertical faces at a fixed 0.7 of the horizontal share; no lamp casts a shadow; a lamp's glow is a
Gaussian spot with a wider glare halo, drawn where the depth buffer shows the lamp unoccluded.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sensors.render.effects import linear as to_linear
from sensors.render.effects import to_srgb8
from sensors.render.look import blackbody_rgb

#: Ground illuminance (lux) that an ambient level of 1.0 stands for (an overcast-to-clear day's diffuse light).
REFERENCE_LUX = 25_000.0
#: A street lamp: luminous intensity (cd) straight down, and the half-angle (deg) of its cosine-power beam.
STREET_LAMP_CD = 2500.0
STREET_LAMP_HALF_ANGLE_DEG = 65.0
#: Low-beam headlights: intensity (cd) on the axis, horizontal and vertical half-angles (deg), the cut-off
#: above which they give no light (deg above the axis), and the aim below the horizontal (deg).
HEADLIGHT_CD = 20_000.0
HEADLIGHT_HALF_ANGLES_DEG = (20.0, 6.0)
HEADLIGHT_CUTOFF_DEG = 0.6
HEADLIGHT_DOWN_DEG = 1.0
#: Lamps are lit below this solar elevation (deg): civil twilight's start, when cars switch their lights on.
LAMPS_ON_BELOW_DEG = 2.0
#: Below this solar elevation (deg) a frame is made in linear light (dimmed light, dusk sky, the low sun's
#: glare); above it, and with no lamps on, the day's 8-bit path with the sun's direction and colour.
LIT_BELOW_DEG = 15.0
#: Deceleration (m/s^2) above which a vehicle's brake lamps light; lateral speed (m/s) of an indicated move.
BRAKE_DECELERATION_MPS2 = 1.0
INDICATOR_LATERAL_MPS = 0.35
INDICATOR_HZ = 1.5


def twilight_scale(elevation_deg: float) -> float:
    """Diffuse (sky) light on the ground at this solar elevation against a day's, in (0, 1].

    A piecewise log-linear fit to measured horizontal illuminance: about 1/20 of the day's at sunset,
    1/3000 at the end of civil twilight (-6 deg, a few lux), then moonlight's 0.1 lux below -12 deg."""
    e = float(elevation_deg)
    if e >= 10.0:
        return 1.0
    if e >= 0.0:
        return float(0.05 ** ((10.0 - e) / 10.0))
    if e >= -6.0:
        return float(0.05 * 10.0 ** (0.37 * e))
    night = 0.1 / REFERENCE_LUX
    return float(max(0.05 * 10.0 ** (-2.22 + 0.42 * (e + 6.0)), night))


def sun_scale(elevation_deg: float) -> float:
    """The sun's direct light against a high sun's: fading over the last 10 degrees, none below the horizon."""
    return float(np.clip(elevation_deg / 10.0, 0.0, 1.0))


def sun_colour(elevation_deg: float) -> tuple[float, float, float]:
    """The sun's colour (linear RGB, largest channel 1): a black body from 2500 K at the horizon to
    5800 K from 20 deg up (the longer path through the air reddens it)."""
    kelvin = float(np.interp(elevation_deg, [0.0, 20.0], [2500.0, 5800.0]))
    rgb = blackbody_rgb(kelvin) / blackbody_rgb(5800.0)
    rgb /= rgb.max()
    return (float(rgb[0]), float(rgb[1]), float(rgb[2]))


def dusk_sky(elevation_deg: float, zenith_rgb: np.ndarray, horizon_rgb: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """Sky colours (sRGB, [0, 1]) at this solar elevation from the day's: an orange horizon and a deep
    blue zenith towards sunset, both darkening with :func:`twilight_scale` (linear light)."""
    w = float(np.clip((12.0 - elevation_deg) / 14.0, 0.0, 1.0))  # 0 from 12 deg up, 1 at -2 deg
    horizon = (1 - w) * np.asarray(horizon_rgb) + w * np.array([0.95, 0.55, 0.30])
    zenith = (1 - w) * np.asarray(zenith_rgb) + w * np.array([0.18, 0.26, 0.52])
    scale = twilight_scale(elevation_deg) ** (1.0 / 2.2)
    return np.clip(zenith * scale, 0, 1), np.clip(horizon * scale, 0, 1)


@dataclass(frozen=True)
class Lamps:
    """Point lights of one frame, world frame: ``position`` (L, 3) m, ``axis`` (L, 3) unit beam axes,
    ``cd`` (L,) intensity on the axis, ``kind`` (L,) 0 street lamp, 1 headlight;
    ``rgb`` (L, 3) linear colours."""

    position: np.ndarray
    axis: np.ndarray
    cd: np.ndarray
    kind: np.ndarray
    rgb: np.ndarray

    @staticmethod
    def empty() -> Lamps:
        return Lamps(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3)))


def street_lamps(pole_pose: np.ndarray, pole_size_m: np.ndarray) -> Lamps:
    """A lamp on top of each pole (N, 4 poses x, y, z, yaw; N, 3 sizes), shining down, sodium-white."""
    pose = np.asarray(pole_pose, dtype=np.float64).reshape(-1, 4)
    size = np.asarray(pole_size_m, dtype=np.float64).reshape(-1, 3)
    position = pose[:, :3] + np.column_stack([np.zeros((len(pose), 2)), size[:, 2] - 0.2])
    axis = np.tile([0.0, 0.0, -1.0], (len(pose), 1))
    rgb = np.tile(blackbody_rgb(3500.0), (len(pose), 1))
    return Lamps(position, axis, np.full(len(pose), STREET_LAMP_CD), np.zeros(len(pose), np.int64), rgb)


def headlights(pose: np.ndarray, size_m: np.ndarray) -> Lamps:
    """The two low-beam headlights of each vehicle (N, 4 poses; N, 3 sizes): at the front corners,
    0.65 m up (0.3 of the height for taller vehicles), aimed ahead and slightly down."""
    pose = np.asarray(pose, dtype=np.float64).reshape(-1, 4)
    size = np.asarray(size_m, dtype=np.float64).reshape(-1, 3)
    c, s = np.cos(pose[:, 3]), np.sin(pose[:, 3])
    out = []
    for side in (-1.0, 1.0):
        dx, dy = size[:, 0] / 2, side * (size[:, 1] / 2 - 0.3)
        z = np.minimum(0.65, 0.3 * size[:, 2]) + pose[:, 2]
        out.append(np.column_stack([pose[:, 0] + c * dx - s * dy, pose[:, 1] + s * dx + c * dy, z]))
    position = np.concatenate(out)
    down = np.deg2rad(HEADLIGHT_DOWN_DEG)
    axis1 = np.column_stack([np.cos(down) * c, np.cos(down) * s, np.full(len(pose), -np.sin(down))])
    axis = np.concatenate([axis1, axis1])
    n = len(position)
    return Lamps(position, axis, np.full(n, HEADLIGHT_CD), np.ones(n, np.int64), np.tile(blackbody_rgb(4300.0),
                                                                                          (n, 1)))


def _beam(lamps: Lamps, to_point: np.ndarray) -> np.ndarray:
    """Relative intensity (L, P) of each lamp towards points at offsets ``to_point`` (L, P, 3) (unit vectors)."""
    cos_axis = np.einsum("lpk,lk->lp", to_point, lamps.axis)
    out = np.zeros(cos_axis.shape)
    street = lamps.kind == 0
    if street.any():
        half = np.deg2rad(STREET_LAMP_HALF_ANGLE_DEG)
        # A cosine-power beam: 1/2 of the axis intensity at the half-angle.
        power = np.log(0.5) / np.log(np.cos(half))
        out[street] = np.clip(cos_axis[street], 0.0, None) ** power
    head = lamps.kind == 1
    if head.any():
        axis = lamps.axis[head]
        horizontal = np.column_stack([axis[:, 0], axis[:, 1], np.zeros(len(axis))])
        horizontal /= np.linalg.norm(horizontal, axis=1, keepdims=True)
        d = to_point[head]
        along = np.einsum("lpk,lk->lp", d, horizontal)
        side = np.einsum("lpk,lk->lp", d, np.column_stack([-horizontal[:, 1], horizontal[:, 0],
                                                           np.zeros(len(axis))]))
        yaw = np.degrees(np.arctan2(side, along))
        pitch = np.degrees(np.arctan2(d[..., 2], np.hypot(along, side))) + HEADLIGHT_DOWN_DEG
        ha, va = HEADLIGHT_HALF_ANGLES_DEG
        beam = np.exp(-0.693 * ((yaw / ha) ** 2 + (pitch / va) ** 2))
        beam *= (pitch < HEADLIGHT_CUTOFF_DEG) & (along > 0)
        out[head] = beam
    return out


def illuminance(lamps: Lamps, points_world: np.ndarray, vertical: np.ndarray) -> np.ndarray:
    """Illuminance (P, 3) in lux, per colour channel, at points (P, 3) world from every lamp: ``I beam cos /
    d^2``, the incidence taken from the vertical for the ground (``vertical`` False) and 0.7 of the
    horizontal share for vertical faces (``vertical`` True)."""
    if len(lamps.cd) == 0 or len(points_world) == 0:
        return np.zeros((len(points_world), 3))
    offset = points_world[None, :, :] - lamps.position[:, None, :]  # lamp -> point
    d2 = np.maximum(np.einsum("lpk,lpk->lp", offset, offset), 0.25)
    d = np.sqrt(d2)
    unit = offset / d[..., None]
    cos_ground = np.clip(-unit[..., 2], 0.0, None)
    cos_vertical = 0.7 * np.hypot(unit[..., 0], unit[..., 1])
    cos = np.where(vertical[None, :], cos_vertical, cos_ground)
    e = lamps.cd[:, None] * _beam(lamps, unit) * cos / d2  # (L, P)
    return np.einsum("lp,lc->pc", e, lamps.rgb)


def world_points(depth_m: np.ndarray, K: np.ndarray, T_world_from_cam: np.ndarray, step: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """World points (h, w, 3) of every ``step``-th pixel's centre at its depth (the OpenCV camera's z), and
    which of them show something (depth > 0)."""
    sub = depth_m[step // 2::step, step // 2::step]
    h, w = sub.shape
    u = (np.arange(w) * step + step // 2 + 0.5 - K[0, 2]) / K[0, 0]
    v = (np.arange(h) * step + step // 2 + 0.5 - K[1, 2]) / K[1, 1]
    cam = np.stack([u[None, :] * sub, v[:, None] * sub, sub], axis=-1)
    world = cam @ T_world_from_cam[:3, :3].T + T_world_from_cam[:3, 3]
    return world, sub > 0


def lamp_light(lamps: Lamps, depth_m: np.ndarray, vertical_px: np.ndarray, K: np.ndarray,
               T_world_from_cam: np.ndarray, step: int = 8) -> np.ndarray:
    """The lamps' light level (H, W, 3) float32 on every pixel (lux / :data:`REFERENCE_LUX`), computed on
    every ``step``-th pixel and interpolated (light pools are smooth); 0 on the sky."""
    H, W = depth_m.shape
    world, solid = world_points(depth_m, K, T_world_from_cam, step)
    vert = vertical_px[step // 2::step, step // 2::step]
    light = np.zeros(world.shape, np.float32)
    if solid.any():
        light[solid] = illuminance(lamps, world[solid], vert[solid]) / REFERENCE_LUX
    return cv2.resize(light, (W, H), interpolation=cv2.INTER_LINEAR)


def _glow_windows(depth_m: np.ndarray, K: np.ndarray, T_cam_from_world: np.ndarray, positions_world: np.ndarray,
                  size_m: np.ndarray, znear_m: float, stretch: float = 1.0, only: np.ndarray | None = None
                  ) -> list[tuple[int, int, int, int, np.ndarray, int]]:
    """For each lamp (P, 3 world positions, P sizes in m) that the depth buffer shows: its window (y0, y1,
    x0, x1), the spot's shape there (a Gaussian core of the lamp's own size, at least 0.6 px, and a glare
    halo four times wider at 0.3 % of its height: a saturated lamp at night still shows it) and its row.
    ``stretch`` draws the spot out vertically by that factor; with ``only`` (H, W) bool, the spot is drawn
    where that mask holds, and the depth test is left out (a lamp's reflection lies below the ground)."""
    H, W = depth_m.shape
    cam = positions_world @ T_cam_from_world[:3, :3].T + T_cam_from_world[:3, 3]
    out = []
    for row in np.flatnonzero(cam[:, 2] > znear_m):
        p, size = cam[row], size_m[row]
        u = K[0, 0] * p[0] / p[2] + K[0, 2]
        v = K[1, 1] * p[1] / p[2] + K[1, 2]
        if not (0 <= u < W and 0 <= v < H):
            continue
        if only is None:
            seen = depth_m[int(v), int(u)]
            if 0 < seen < p[2] - 0.6:  # something nearer hides the lamp
                continue
        sigma = max(0.6, 0.5 * K[0, 0] * size / p[2])
        halo = 4.0 * sigma
        r = int(np.ceil(4 * halo))
        x0, x1, y0, y1 = max(0, int(u) - r), min(W, int(u) + r + 1), max(0, int(v) - r), min(H, int(v) + r + 1)
        xs = np.arange(x0, x1) + 0.5 - u
        ys = np.arange(y0, y1)[:, None] + 0.5 - v
        if stretch != 1.0:
            r_y = int(np.ceil(4 * halo * stretch))
            y0, y1 = max(0, int(v) - r_y), min(H, int(v) + r_y + 1)
            ys = (np.arange(y0, y1)[:, None] + 0.5 - v) / stretch
        d2 = xs[None, :] ** 2 + ys ** 2
        spot = (np.exp(-d2 / (2 * sigma ** 2)) + 0.003 * np.exp(-d2 / (2 * halo ** 2))).astype(np.float32)
        if only is not None:
            spot *= only[y0:y1, x0:x1]
        out.append((y0, y1, x0, x1, spot, int(row)))
    return out


def add_glows(linear: np.ndarray, depth_m: np.ndarray, K: np.ndarray, T_cam_from_world: np.ndarray,
              positions_world: np.ndarray, radiance: np.ndarray, size_m: np.ndarray, znear_m: float,
              stretch: float = 1.0, only: np.ndarray | None = None) -> None:
    """Add (in place) each visible lamp's glowing spot (:func:`_glow_windows`) to a linear float image
    (H, W, 3); ``radiance`` (P, 3) linear, at the spot's centre."""
    for y0, y1, x0, x1, spot, row in _glow_windows(depth_m, K, T_cam_from_world, positions_world, size_m, znear_m,
                                                   stretch, only):
        linear[y0:y1, x0:x1] += spot[..., None] * radiance[row].astype(np.float32)


def add_glows_srgb8(rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, T_cam_from_world: np.ndarray,
                    positions_world: np.ndarray, radiance: np.ndarray, size_m: np.ndarray, znear_m: float) -> None:
    """As :func:`add_glows` on an 8-bit image (H, W, 3) uint8, in linear light over each lamp's window only."""
    for y0, y1, x0, x1, spot, row in _glow_windows(depth_m, K, T_cam_from_world, positions_world, size_m, znear_m):
        window = to_linear(rgb[y0:y1, x0:x1]) + spot[..., None] * radiance[row].astype(np.float32)
        rgb[y0:y1, x0:x1] = to_srgb8(window)


def veiling_glare(K: np.ndarray, width_px: int, height_px: int, R_cam_from_world: np.ndarray,
                  sun_dir_world: np.ndarray, sun_intensity: float) -> np.ndarray | None:
    """Veiling luminance (H, W) float32 (linear, relative to a white surface's) of a sun near the view.

    Stiles-Holladay's ``L_veil = k E / theta^2`` (theta in degrees from the sun, floored at 1.5), with ``E``
    the sun's illuminance on the lens (``0.92 I / pi`` of the renderer's sun intensity ``I``, in ambient
    units) and ``k = 2``: a fifth of the eye's 10, for a car camera's coated lens (2 % of white at 10 deg
    from a full sun). None when the sun is below the horizon or more than 60 deg off every pixel."""
    d = R_cam_from_world @ np.asarray(sun_dir_world, dtype=np.float64)
    if d[2] <= 0 or sun_dir_world[2] <= 0 or sun_intensity <= 0:
        return None
    # On every 8th pixel, then interpolated: the veil is smooth away from the 1.5 deg core.
    step = 8
    u = (np.arange(0, width_px, step) + step / 2 - K[0, 2]) / K[0, 0]
    v = (np.arange(0, height_px, step) + step / 2 - K[1, 2]) / K[1, 1]
    rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((len(v), len(u)))), axis=-1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    theta = np.degrees(np.arccos(np.clip(rays @ d, -1.0, 1.0)))
    if theta.min() > 60.0:
        return None
    e = 0.92 * sun_intensity / np.pi
    coarse = (GLARE_K * e / np.maximum(theta, 1.5) ** 2).astype(np.float32)
    return cv2.resize(coarse, (width_px, height_px), interpolation=cv2.INTER_LINEAR)


#: Stiles-Holladay's constant for the camera (the eye's is 10).
GLARE_K = 2.0


# --------------------------------------------------------------------------- the vehicles' own lamps

#: Bit flags of a vehicle's signals (:func:`vehicle_signals`).
BRAKE, LEFT, RIGHT = 1, 2, 4
#: Lamp radiance (linear RGB, relative to a white surface under REFERENCE_LUX) and size (m) of each kind.
TAIL_RADIANCE = np.array([0.02, 0.0015, 0.001])
BRAKE_RADIANCE = np.array([0.12, 0.008, 0.006])
INDICATOR_RADIANCE = np.array([0.10, 0.045, 0.004])
HEAD_RADIANCE = np.array([1.0, 0.95, 0.85])
STREET_LAMP_RADIANCE = np.array([0.6, 0.45, 0.25])
LAMP_SIZE_M = {"tail": 0.25, "head": 0.2, "street": 0.45}
#: Classes with lamps (index into sim.state.ACTOR_CLASSES order: car, van, truck, bus, motorcycle, bicycle).
VEHICLE_CLASSES = (0, 1, 2, 3, 4, 5)


def vehicle_signals(ids: np.ndarray, pose: np.ndarray, velocity: np.ndarray, before_ids: np.ndarray,
                    before_velocity: np.ndarray, dt_s: float, t_ns: int) -> np.ndarray:
    """Signal flags (N,) int64 of the actors ``ids`` from their velocity now and ``dt_s`` before:
    :data:`BRAKE` when slowing by more than 1 m/s^2, :data:`LEFT` / :data:`RIGHT` while the indicator is lit
    (moving sideways faster than 0.35 m/s, blinking at 1.5 Hz)."""
    ids = np.asarray(ids, dtype=np.int64)
    flags = np.zeros(len(ids), np.int64)
    if len(ids) == 0:
        return flags
    speed = np.linalg.norm(np.asarray(velocity)[:, :2], axis=1)
    before_ids = np.asarray(before_ids, dtype=np.int64)
    if len(before_ids):
        order = np.argsort(before_ids)
        where = np.clip(np.searchsorted(before_ids[order], ids), 0, len(order) - 1)
        known = before_ids[order][where] == ids
        before_speed = np.linalg.norm(np.asarray(before_velocity)[order][where][:, :2], axis=1)
        flags |= np.where(known & ((before_speed - speed) / dt_s > BRAKE_DECELERATION_MPS2), BRAKE, 0)
    yaw = np.asarray(pose)[:, 3]
    lateral = -np.sin(yaw) * velocity[:, 0] + np.cos(yaw) * velocity[:, 1]  # body y: left
    blink_on = int(t_ns * 2 * INDICATOR_HZ // 1_000_000_000) % 2 == 0
    if blink_on:
        flags |= np.where(lateral > INDICATOR_LATERAL_MPS, LEFT, 0)
        flags |= np.where(lateral < -INDICATOR_LATERAL_MPS, RIGHT, 0)
    return flags


def vehicle_lamps(classes: np.ndarray, pose: np.ndarray, size_m: np.ndarray, signals: np.ndarray,
                  lamps_on: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The lit lamps of N actors: (positions (P, 3) world, radiance (P, 3), sizes (P,) m, facing (P, 3)
    unit normals). Tail lamps (and brake lamps, brighter) at the rear corners, head lamps at the front when
    ``lamps_on``; indicators at the corner of their side, front and rear; one lamp each end for two-wheelers."""
    out_p, out_r, out_s, out_n = [], [], [], []
    for cls, p, size, flag in zip(classes, pose, size_m, signals, strict=True):
        if int(cls) not in VEHICLE_CLASSES:
            continue
        ln, w, h = size
        c, s = np.cos(p[3]), np.sin(p[3])
        two_wheel = int(cls) in (4, 5)
        sides = (0.0,) if two_wheel else (-1.0, 1.0)
        z = p[2] + min(0.9, 0.45 * h) if not two_wheel else p[2] + 0.55 * h

        def at(dx: float, dy: float, p: np.ndarray = p, c: float = c, s: float = s, z: float = z) -> np.ndarray:
            return np.array([p[0] + c * dx - s * dy, p[1] + s * dx + c * dy, z])
        rear_n, front_n = np.array([-c, -s, 0.0]), np.array([c, s, 0.0])
        for side in sides:
            dy = side * max(w / 2 - 0.2, 0.0)
            tail = (BRAKE_RADIANCE if flag & BRAKE else np.zeros(3)) + (TAIL_RADIANCE if lamps_on else 0.0)
            indicated = bool((side >= 0 and flag & LEFT) or (side <= 0 and flag & RIGHT))
            if tail.any():
                out_p.append(at(-ln / 2 - 0.02, dy))
                out_r.append(tail)
                out_s.append(LAMP_SIZE_M["tail"])
                out_n.append(rear_n)
            if indicated:
                for dx, n in ((-ln / 2 - 0.02, rear_n), (ln / 2 + 0.02, front_n)):
                    out_p.append(at(dx, dy + side * 0.1))
                    out_r.append(INDICATOR_RADIANCE)
                    out_s.append(0.15)
                    out_n.append(n)
            if lamps_on:
                out_p.append(at(ln / 2 + 0.02, dy))
                out_r.append(HEAD_RADIANCE * (0.3 if int(cls) == 5 else 1.0))
                out_s.append(LAMP_SIZE_M["head"])
                out_n.append(front_n)
    if not out_p:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3))
    return np.array(out_p), np.array(out_r), np.array(out_s), np.array(out_n)


__all__ = ["BRAKE", "BRAKE_DECELERATION_MPS2", "GLARE_K", "INDICATOR_HZ", "INDICATOR_LATERAL_MPS", "LAMPS_ON_BELOW_DEG",
           "LEFT", "LIT_BELOW_DEG", "REFERENCE_LUX", "RIGHT", "Lamps", "add_glows", "add_glows_srgb8", "dusk_sky",
           "headlights", "illuminance", "lamp_light", "street_lamps", "sun_colour", "sun_scale", "twilight_scale",
           "vehicle_lamps", "vehicle_signals", "veiling_glare", "world_points"]
