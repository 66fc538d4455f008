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

from rvd.typed_config import check_range


def _check_pair(name: str, pair: tuple[float, float], lo: float, hi: float) -> None:
    a, b = pair
    check_range(name, a, lo, hi)
    check_range(name, b, lo, hi)
    if a > b:
        raise ValueError(f"{name}: lower end {a} is above the upper end {b}")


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

    min_visibility: float = 0.1
    min_visible_px: int = 1
    sun_elevation_deg: tuple[float, float] = (20.0, 65.0)
    sun_azimuth_deg: tuple[float, float] = (0.0, 360.0)
    sun_intensity: tuple[float, float] = (2.5, 4.5)
    ambient: tuple[float, float] = (0.30, 0.55)
    haze_visibility_m: tuple[float, float] = (700.0, 3000.0)
    noise_sigma: tuple[float, float] = (1.5, 3.5)
    overcast: tuple[float, float] = (0.0, 0.6)
    blur_sigma_px: float = 0.5
    znear_m: float = 0.5
    zfar_m: float = 2000.0
    solo_viewport_px: int = 160

    def __post_init__(self) -> None:
        check_range("min_visibility", self.min_visibility, 0.0, 1.0)
        if not isinstance(self.min_visible_px, int) or self.min_visible_px < 1:
            raise ValueError(f"min_visible_px: must be an integer >= 1, got {self.min_visible_px!r}")
        _check_pair("sun_elevation_deg", self.sun_elevation_deg, 1.0, 90.0)
        _check_pair("sun_azimuth_deg", self.sun_azimuth_deg, -360.0, 720.0)
        _check_pair("sun_intensity", self.sun_intensity, 0.0, 50.0)
        _check_pair("ambient", self.ambient, 0.0, 1.0)
        _check_pair("haze_visibility_m", self.haze_visibility_m, 50.0, 1e6)
        _check_pair("noise_sigma", self.noise_sigma, 0.0, 50.0)
        _check_pair("overcast", self.overcast, 0.0, 1.0)
        check_range("blur_sigma_px", self.blur_sigma_px, 0.0, 5.0)
        check_range("znear_m", self.znear_m, 0.01, 10.0)
        check_range("zfar_m", self.zfar_m, 50.0, 1e5)
        if self.zfar_m <= self.znear_m:
            raise ValueError(f"zfar_m: must be above znear_m ({self.znear_m}), got {self.zfar_m}")
        if not isinstance(self.solo_viewport_px, int) or not 16 <= self.solo_viewport_px <= 1024:
            raise ValueError(f"solo_viewport_px: must be an integer in [16, 1024], got {self.solo_viewport_px!r}")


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
