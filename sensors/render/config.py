"""The ``[cameras]`` table of a scenario: how the cameras render and what truth they keep.

:class:`CameraSettings` is the frozen, validated config (ranges are ``(lo, hi)`` pairs
from which one value per run is drawn with the scenario's seed); :class:`CameraConditions`
is what was drawn for one run (sun, ambient light, haze, noise, sky), recorded so a drive
says under which conditions it was rendered. See docs/cameras.md.

Importing this module does not import pyrender (the scenario loader imports it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rvd.typed_config import FieldError, bounded, check_fields


@dataclass(frozen=True)
class CameraSettings:
    """``[cameras]``: rendering and ground-truth settings shared by every camera of the rig.

    Ground truth
        ``min_visibility``: an actor whose visible fraction (visible pixels over the pixels
        it would cover unoccluded, inside the image) is below this gets no truth box;
        ``min_visible_px``: nor does one with fewer visible pixels. A wholly hidden actor
        never gets a box.
    Appearance (one value per run drawn from each ``(lo, hi)`` range)
        ``sun_elevation_deg``, ``sun_azimuth_deg`` (world frame, counter-clockwise from x),
        ``sun_intensity`` (pyrender directional-light units), ``ambient`` (0..1 grey level of
        the ambient light), ``haze_visibility_m`` (meteorological visibility: contrast falls
        as exp(-3.912 range / V), Koschmieder's law, so a vehicle at V keeps 2 % contrast),
        ``noise_sigma`` (sensor noise, standard deviation in 8-bit digital numbers),
        ``overcast`` (0 clear blue sky, 1 grey overcast sky with a weak sun).
        ``blur_sigma_px``: Gaussian optical blur (0 turns it off), in each camera's pixels.
    Rendering
        ``znear_m``, ``zfar_m``: clip planes; ``solo_viewport_px``: side of the small
        viewport in which an occluded actor is re-rendered alone to count its unoccluded
        pixels (larger actors are rendered scaled down into it, see docs/cameras.md).
    """

    min_visibility: float = bounded(0.1, ge=0.0, le=1.0)
    min_visible_px: int = bounded(1, ge=1)
    sun_elevation_deg: tuple[float, float] = bounded((20.0, 65.0), ge=1.0, le=90.0)
    sun_azimuth_deg: tuple[float, float] = bounded((0.0, 360.0), ge=-360.0, le=720.0)
    sun_intensity: tuple[float, float] = bounded((2.5, 4.5), ge=0.0, le=50.0)
    ambient: tuple[float, float] = bounded((0.30, 0.55), ge=0.0, le=1.0)
    haze_visibility_m: tuple[float, float] = bounded((700.0, 3000.0), ge=50.0, le=1e6)
    noise_sigma: tuple[float, float] = bounded((1.5, 3.5), ge=0.0, le=50.0)
    overcast: tuple[float, float] = bounded((0.0, 0.6), ge=0.0, le=1.0)
    blur_sigma_px: float = bounded(0.5, ge=0.0, le=5.0)
    znear_m: float = bounded(0.5, ge=0.01, le=10.0)
    zfar_m: float = bounded(2000.0, ge=50.0, le=1e5)
    solo_viewport_px: int = bounded(160, ge=16, le=1024)

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("sun_elevation_deg", "sun_azimuth_deg", "sun_intensity", "ambient", "haze_visibility_m",
                     "noise_sigma", "overcast"):
            a, b = getattr(self, name)
            if a > b:
                raise FieldError(name, f"lower end {a} is above the upper end {b}")
        if self.zfar_m <= self.znear_m:
            raise FieldError("zfar_m", f"must be above znear_m ({self.znear_m}), got {self.zfar_m}")


@dataclass(frozen=True)
class CameraConditions:
    """The conditions of one run, drawn from :class:`CameraSettings` with a seed.

    ``sun_direction_world`` (3,) unit vector from the scene towards the sun (world frame,
    z up); colours are RGB floats in [0, 1]; ``haze_visibility_m`` metres;
    ``noise_sigma`` 8-bit digital numbers.
    """

    sun_direction_world: tuple[float, float, float]
    sun_intensity: float
    ambient: float
    haze_visibility_m: float
    noise_sigma: float
    overcast: float
    sky_zenith_rgb: tuple[float, float, float]
    sky_horizon_rgb: tuple[float, float, float]
    blur_sigma_px: float

    @property
    def haze_extinction_per_m(self) -> float:
        """Koschmieder: beta = 3.912 / V (2 % contrast left at the visibility distance)."""
        return 3.912 / self.haze_visibility_m


def draw_conditions(settings: CameraSettings, rng: np.random.Generator) -> CameraConditions:
    """One run's lighting, haze, noise and sky, drawn uniformly from the settings' ranges."""

    def u(pair: tuple[float, float]) -> float:
        return float(rng.uniform(pair[0], pair[1]))

    elevation = np.deg2rad(u(settings.sun_elevation_deg))
    azimuth = np.deg2rad(u(settings.sun_azimuth_deg))
    intensity = u(settings.sun_intensity)
    ambient = u(settings.ambient)
    haze = u(settings.haze_visibility_m)
    noise = u(settings.noise_sigma)
    overcast = u(settings.overcast)
    direction = (float(np.cos(elevation) * np.cos(azimuth)), float(np.cos(elevation) * np.sin(azimuth)),
                 float(np.sin(elevation)))
    clear_zenith, clear_horizon = np.array([0.33, 0.52, 0.85]), np.array([0.72, 0.80, 0.90])
    grey_zenith, grey_horizon = np.array([0.62, 0.64, 0.67]), np.array([0.78, 0.79, 0.80])
    zenith = (1 - overcast) * clear_zenith + overcast * grey_zenith
    horizon = (1 - overcast) * clear_horizon + overcast * grey_horizon
    return CameraConditions(
        sun_direction_world=direction,
        # An overcast sky dims the sun and brightens the ambient (diffuse) light.
        sun_intensity=intensity * (1.0 - 0.7 * overcast),
        ambient=min(1.0, ambient * (1.0 + 0.5 * overcast)),
        haze_visibility_m=haze,
        noise_sigma=noise,
        overcast=overcast,
        sky_zenith_rgb=tuple(float(v) for v in zenith),  # type: ignore[arg-type]
        sky_horizon_rgb=tuple(float(v) for v in horizon),  # type: ignore[arg-type]
        blur_sigma_px=settings.blur_sigma_px,
    )
