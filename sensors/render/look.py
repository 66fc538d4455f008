"""The ``[look]`` table of a scenario: how varied a drive looks, beyond ``[cameras]``' light and haze.

A look is a preset with keys that override it (docs/cameras.md, "The look"):

* ``plain`` is the renderer as it was before looks existed: no shadows, no camera effects, the fleet's
  paints and the world's own colours. A scenario without a ``[look]`` table renders exactly this, and
  so does ``preset = "plain"`` (byte for byte: the effects below are skipped, not applied at unity).
* ``varied`` draws each effect from a realistic range: sun shadows, an exposure error about a metered
  (auto) exposure, a white-balance error, natural vignetting, JPEG compression, procedural textures of the
  static world (:mod:`sensors.render.textures`).
* ``randomised`` draws in the manner of domain randomisation (Tremblay et al., CVPR workshops 2018):
  random colours for every part of every actor, a random colour transform of the static world and random
  textures on it, a random sky and sun colour, wide exposure, white-balance and compression ranges.

:class:`LookSettings` is the validated table; :class:`LookConditions` is one drive's draw (through the
stream registry, ``Stream.RENDER_LOOK``), recorded in the drive's meta (``rendering.conditions.look``).
The image operations live in :mod:`sensors.render.effects`; truth boxes never depend on them (they come
from the instance render), while ``contrast`` and ``perceivable`` are measured on the final image.

Importing this module does not import pyrender (the scenario loader imports it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from rvd.calibration import Rig
from rvd.typed_config import FieldError, bounded, check_fields
from sim.streams import Stream, stream_rng

Preset = Literal["plain", "varied", "randomised"]
PRESETS: tuple[str, ...] = ("plain", "varied", "randomised")

#: Colour temperature (K) the renderer's sun and sky are white at; a camera white-balanced for it is neutral.
NEUTRAL_WHITE_K = 6500.0

#: Each preset's value of every key (ranges are ``(lo, hi)``, one value per drive drawn from each).
PRESET_VALUES: dict[str, dict[str, Any]] = {
    "plain": {
        "solar_elevation_deg": None, "rain_mm_h": (0.0, 0.0), "lamps": False, "shadows": False,
        "exposure_ev": (0.0, 0.0), "auto_exposure": False, "white_balance_k": (NEUTRAL_WHITE_K, NEUTRAL_WHITE_K),
        "vignetting": (0.0, 0.0), "jpeg_quality": (0, 0), "paint": "fleet", "colours": "natural",
        "bodies": "classic", "exposure_time_ms": (0.0, 0.0), "rolling_shutter_ms": (0.0, 0.0),
        "lens_distortion": (0.0, 0.0), "lens_k2": (0.0, 0.0), "lens_tangential": (0.0, 0.0), "textures": "plain"},
    "varied": {
        "solar_elevation_deg": (3.0, 65.0), "rain_mm_h": (0.0, 0.0), "lamps": True, "shadows": True,
        "exposure_ev": (-0.7, 0.7), "auto_exposure": True, "white_balance_k": (4500.0, 8500.0),
        "vignetting": (0.5, 1.5), "jpeg_quality": (75, 95), "paint": "fleet", "colours": "natural",
        "bodies": "varied", "exposure_time_ms": (0.5, 2.0), "rolling_shutter_ms": (10.0, 30.0),
        "lens_distortion": (-0.06, -0.02), "lens_k2": (0.0, 0.01), "lens_tangential": (-0.001, 0.001),
        "textures": "procedural"},
    "randomised": {
        "solar_elevation_deg": (3.0, 90.0), "rain_mm_h": (0.0, 0.0), "lamps": True, "shadows": True,
        "exposure_ev": (-1.5, 1.0), "auto_exposure": True, "white_balance_k": (2500.0, 15000.0),
        "vignetting": (0.0, 3.0), "jpeg_quality": (40, 95), "paint": "random", "colours": "random",
        "bodies": "varied", "exposure_time_ms": (0.0, 8.0), "rolling_shutter_ms": (0.0, 40.0),
        "lens_distortion": (-0.08, 0.03), "lens_k2": (0.0, 0.02), "lens_tangential": (-0.003, 0.003),
        "textures": "random"},
}

#: Auto-exposure: the metered mean of the frame's linear luma is brought to this (a plain day's frames
#: meter about this already, so a plain-lit frame keeps its brightness), within the gain limits below.
AUTO_EXPOSURE_TARGET = 0.24
#: Auto-exposure's gain limits (a camera's range of exposure time and gain against a day's), linear factors:
#: a night frame can take 512x a day's light (30 ms instead of 1 ms, and 16x the sensor's gain).
AUTO_EXPOSURE_GAIN_RANGE = (0.25, 512.0)
#: The share of the auto-exposure gain that longer exposure gives; beyond it the sensor's analog gain
#: amplifies the noise too (its sigma grows as the square root of that excess gain).
NOISE_FREE_GAIN = 8.0


#: The keys that are [lo, hi] ranges.
_RANGES = ("solar_elevation_deg", "rain_mm_h", "exposure_ev", "white_balance_k", "vignetting", "jpeg_quality",
           "exposure_time_ms", "rolling_shutter_ms", "lens_distortion", "lens_k2", "lens_tangential")

#: The keys of a lens (radial ``k1``, ``k2``; tangential ``p1``, ``p2``): a drive whose every range is [0, 0] has
#: pinholes.
LENS_KEYS = ("lens_distortion", "lens_k2", "lens_tangential")


@dataclass(frozen=True)
class LookSettings:
    """``[look]``: the preset and the keys that override it (None: the preset's value).

    ``preset``: ``"plain"`` | ``"varied"`` | ``"randomised"`` (module docstring).
    ``solar_elevation_deg``: the sun's elevation, [lo, hi] in [-18, 90], replacing ``[cameras]
    sun_elevation_deg`` (which stops at 1 deg): below 10 deg the light dims and reddens and the sky turns to
    dusk, below 0 there is no direct sun, twilight fades to moonlight by -12 deg (docs/cameras.md, "Dusk
    and night"). None: ``[cameras]``' value, the day as before.
    ``rain_mm_h``: rain rate, [lo, hi] in [0, 100] mm/h: the sky overcast, the visibility lowered by the
    rain's extinction, the road wet (darker, mirroring the sky and the lamps by Fresnel's law) and streaks
    of falling drops near the lens (docs/cameras.md, "Rain"). No preset rains: rain, like night, is a
    condition the cross-look study holds out.
    ``lamps``: vehicles' brake lamps and indicators light from the traffic (braking, moving sideways), and
    below 2 deg of solar elevation their head and tail lamps, the street lamps on the poles and the ego's
    low beams.
    ``shadows``: the actors cast the sun's shadows on the ground.
    ``exposure_ev``: exposure error in stops (EV) against the metered exposure, [lo, hi] in [-4, 4].
    ``auto_exposure``: meter every frame (its mean linear luma to :data:`AUTO_EXPOSURE_TARGET`, gain within
    :data:`AUTO_EXPOSURE_GAIN_RANGE`); off: the exposure is fixed for the drive.
    ``white_balance_k``: the colour temperature (K) the camera balances for, [lo, hi] in [2000, 15000];
    6500 is neutral, lower gives a bluer image, higher a warmer one.
    ``vignetting``: the exponent ``k`` of the radial falloff ``cos(theta)^(4 k)`` (theta: a pixel's
    angle off the optical axis), [lo, hi] in [0, 4]: 0 none, 1 the natural cos^4 law of a thin lens,
    more an optical vignetting on top.
    ``jpeg_quality``: JPEG quality of the recorded image, [lo, hi] in [0, 100] (0: not compressed).
    ``paint``: ``"fleet"`` (the fleet's paint distribution, docs/cameras.md) or ``"random"`` (every part
    of every actor a uniformly random colour). ``colours``: ``"natural"`` or ``"random"`` (a random hue
    rotation, saturation and brightness of the static world; random sky and sun colours).
    ``bodies``: ``"classic"`` (one body per class) or ``"varied"`` (cars as hatchbacks and saloons, estates,
    SUVs and pickups; trucks rigid or articulated; buses or coaches; in the shares of
    :data:`sensors.render.meshes.BODY_STYLES`).
    ``exposure_time_ms``: the shutter's open time by day, [lo, hi] in [0, 100] ms, the length of the motion
    blur (0: none); with ``auto_exposure`` it grows with the metered gain up to :data:`NOISE_FREE_GAIN` x
    (a night frame's longer exposure). ``rolling_shutter_ms``: the readout time from the top row to the
    bottom one, [lo, hi] in [0, 100] ms (0: a global shutter); it moves the pixels and the truth boxes with
    them (:mod:`sensors.render.motion`, docs/cameras.md "Motion blur and rolling shutter").
    ``lens_distortion``: the radial distortion ``k1`` of each camera's lens (OpenCV's Brown-Conrady model in
    normalised image coordinates, ``r_d = r (1 + k1 r^2)``), [lo, hi] in [-0.5, 0.5], drawn for every camera of
    the rig on its own: negative barrel, positive pincushion, 0 a pinhole. The same ``k1`` bends a wide
    camera's image far more than a long one's (at the default rig's corners ``k1 r^2`` is 1.64 ``k1`` in A,
    0.13 ``k1`` in B); it must leave the lens's radial map growing over the whole image (A: ``k1 >= -0.09``
    with ``k2 = 0``). ``lens_k2``: the next radial term, ``r_d = r (1 + k1 r^2 + k2 r^4)``, [lo, hi] in
    [-0.5, 0.5] (at A's corners ``k2 r^4`` is 2.69 ``k2``); every corner of the two ranges must leave A's map
    growing. ``lens_tangential``: the decentring coefficients ``p1`` and ``p2`` (a lens tilted or off the
    sensor's centre), each drawn from [lo, hi] in [-0.01, 0.01] (a real lens: a few 1e-4).
    Recorded in the drive's ``calibration.json`` (docs/calibration.md); the truth boxes follow the pixels
    (docs/cameras.md, "Lens distortion").
    ``textures``: the static world's surfaces (:mod:`sensors.render.textures`): ``"plain"`` (flat colours),
    ``"procedural"`` (asphalt grain, repairs and wheel-path wear, worn lane markings, paving slabs, grass and
    soil, facades with windows, varied greens per tree) or ``"random"`` (random stripes, checkers and noise of
    random hues on every static surface); drawn once per drive (``Stream.RENDER_LOOK``, key 5), never a truth box.
    """

    preset: Preset = "plain"
    solar_elevation_deg: tuple[float, float] | None = bounded(None, ge=-18.0, le=90.0)
    rain_mm_h: tuple[float, float] | None = bounded(None, ge=0.0, le=100.0)
    lamps: bool | None = None
    shadows: bool | None = None
    exposure_ev: tuple[float, float] | None = bounded(None, ge=-4.0, le=4.0)
    auto_exposure: bool | None = None
    white_balance_k: tuple[float, float] | None = bounded(None, ge=2000.0, le=15000.0)
    vignetting: tuple[float, float] | None = bounded(None, ge=0.0, le=4.0)
    jpeg_quality: tuple[int, int] | None = bounded(None, ge=0, le=100)
    paint: Literal["fleet", "random"] | None = None
    colours: Literal["natural", "random"] | None = None
    bodies: Literal["classic", "varied"] | None = None
    exposure_time_ms: tuple[float, float] | None = bounded(None, ge=0.0, le=100.0)
    rolling_shutter_ms: tuple[float, float] | None = bounded(None, ge=0.0, le=100.0)
    lens_distortion: tuple[float, float] | None = bounded(None, ge=-0.5, le=0.5)
    lens_k2: tuple[float, float] | None = bounded(None, ge=-0.5, le=0.5)
    lens_tangential: tuple[float, float] | None = bounded(None, ge=-0.01, le=0.01)
    textures: Literal["plain", "procedural", "random"] | None = None

    def __post_init__(self) -> None:
        check_fields(self)
        for name in _RANGES:
            pair = getattr(self, name)
            if pair is not None and pair[0] > pair[1]:
                raise FieldError(name, f"lower end {pair[0]} is above the upper end {pair[1]}")
        q = self.jpeg_quality
        if q is not None and q[0] == 0 and q[1] > 0:
            raise FieldError("jpeg_quality", f"0 (no compression) cannot be the end of a range of qualities: {list(q)}")

    def value(self, name: str) -> Any:
        """The key's value: the table's own, else the preset's."""
        own = getattr(self, name)
        return PRESET_VALUES[self.preset][name] if own is None else own


@dataclass(frozen=True)
class LookConditions:
    """One drive's look, drawn from :class:`LookSettings` (``Stream.RENDER_LOOK``).

    ``exposure_ev`` stops; ``white_balance_k`` kelvin and its ``white_balance_gains`` (R, G, B linear
    factors, luma-neutral); ``vignetting`` the falloff exponent k; ``jpeg_quality`` 0 (none) to 100;
    ``colour_matrix`` (3 x 3, applied to the static world's sRGB colours) or None; ``sky_zenith_rgb``,
    ``sky_horizon_rgb``, ``sun_rgb`` the random colours of ``colours = "random"``, else None;
    ``exposure_time_ms`` the day's exposure (motion blur), ``rolling_shutter_ms`` the readout time;
    ``lens_k1``, ``lens_k2``, ``lens_p1``, ``lens_p2`` the distortion coefficients of cameras A, B and the right
    stereo camera (all 0: pinholes);
    ``textures`` the static world's textures (``"plain"``, ``"procedural"``, ``"random"``: drawn by
    :mod:`sensors.render.textures` when the scene is built).
    """

    preset: str
    solar_elevation_deg: float | None
    rain_mm_h: float
    lamps: bool
    shadows: bool
    exposure_ev: float
    auto_exposure: bool
    white_balance_k: float
    white_balance_gains: tuple[float, float, float]
    vignetting: float
    jpeg_quality: int
    paint: str
    colours: str
    bodies: str
    colour_matrix: tuple[tuple[float, float, float], ...] | None
    sky_zenith_rgb: tuple[float, float, float] | None
    sky_horizon_rgb: tuple[float, float, float] | None
    sun_rgb: tuple[float, float, float] | None
    exposure_time_ms: float = 0.0
    rolling_shutter_ms: float = 0.0
    lens_k1: tuple[float, float, float] = (0.0, 0.0, 0.0)
    textures: str = "plain"
    lens_k2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lens_p1: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lens_p2: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def lenses(self) -> tuple[dict[str, float], dict[str, float], dict[str, float]]:
        """Cameras A's, B's and the right camera's lens: ``{"k1", "k2", "p1", "p2"}`` each."""
        return tuple({"k1": k1, "k2": k2, "p1": p1, "p2": p2}  # type: ignore[return-value]
                     for k1, k2, p1, p2 in zip(self.lens_k1, self.lens_k2, self.lens_p1, self.lens_p2, strict=True))

    @property
    def distorts(self) -> bool:
        """Whether any camera's lens distorts."""
        return any(any(v) for v in (self.lens_k1, self.lens_k2, self.lens_p1, self.lens_p2))

    @property
    def is_plain(self) -> bool:
        """Nothing to do: the image is the plain renderer's, byte for byte."""
        return (self.solar_elevation_deg is None and self.rain_mm_h == 0.0 and not self.lamps and not self.shadows
                and self.exposure_ev == 0.0 and not self.auto_exposure and self.white_balance_k == NEUTRAL_WHITE_K
                and self.vignetting == 0.0 and self.jpeg_quality == 0 and self.paint == "fleet"
                and self.colours == "natural" and self.bodies == "classic" and self.exposure_time_ms == 0.0
                and self.rolling_shutter_ms == 0.0 and not self.distorts and self.textures == "plain")

    @property
    def has_gains(self) -> bool:
        """Whether exposure, white balance or vignetting change the image."""
        return (self.exposure_ev != 0.0 or self.auto_exposure or self.white_balance_k != NEUTRAL_WHITE_K
                or self.vignetting != 0.0)

    def to_dict(self) -> dict[str, Any]:
        """Plain data for the drive's meta (None entries dropped; each ``lens_*`` only when it is not all 0)."""
        data = dataclasses.asdict(self)
        for key in ("lens_k1", "lens_k2", "lens_p1", "lens_p2"):
            if not any(data[key]):
                del data[key]
        return {k: ([list(r) for r in v] if k == "colour_matrix" and v is not None
                    else list(v) if isinstance(v, tuple) else v) for k, v in data.items() if v is not None}


def blackbody_rgb(kelvin: float) -> np.ndarray:
    """Linear RGB (3,) of a black body at ``kelvin`` (1000-40000 K), normalised to its largest channel.

    Tanner Helland's fit to the CIE 1964 blackbody colours (sRGB primaries); good to a few per cent in
    1500-15000 K, which is all white balance needs."""
    t = float(np.clip(kelvin, 1000.0, 40000.0)) / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = 99.4708025861 * np.log(t) - 161.1195681661 if t <= 66 else 288.1221695283 * (t - 60) ** -0.0755148492
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * np.log(t - 10) - 305.0447927307)
    srgb = np.clip(np.array([r, g, b]) / 255.0, 1e-3, 1.0)
    linear = srgb ** 2.2
    return linear / linear.max()


def white_balance_gains(kelvin: float) -> tuple[float, float, float]:
    """Linear per-channel gains of a camera balanced for ``kelvin`` under the renderer's 6500 K light:
    ``rgb(6500) / rgb(kelvin)``, scaled to leave Rec. 709 luma unchanged. Below 6500 K the image turns
    blue (the camera expects warmer light and removes red), above it warm."""
    g = blackbody_rgb(NEUTRAL_WHITE_K) / blackbody_rgb(kelvin)
    g /= float(np.dot([0.2126, 0.7152, 0.0722], g))
    return (float(g[0]), float(g[1]), float(g[2]))


def random_colour_matrix(rng: np.random.Generator) -> np.ndarray:
    """A random colour transform (3, 3) for sRGB colours: a hue rotation about the grey axis (any
    angle), a saturation scale in [0.3, 2] and a brightness scale in [0.6, 1.4]."""
    angle = rng.uniform(0.0, 2 * np.pi)
    saturation = rng.uniform(0.3, 2.0)
    brightness = rng.uniform(0.6, 1.4)
    axis = np.ones(3) / np.sqrt(3.0)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rotation = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)  # Rodrigues
    grey = np.full((3, 3), 1.0 / 3.0)
    saturate = saturation * np.eye(3) + (1.0 - saturation) * grey
    return brightness * saturate @ rotation


def draw_look(settings: LookSettings, rng: np.random.Generator) -> LookConditions:
    """One drive's look: every range drawn uniformly, in a fixed order whatever the preset."""
    v = settings.value

    def u(pair: tuple[float, float]) -> float:
        return float(rng.uniform(pair[0], pair[1]))

    elevation = v("solar_elevation_deg")
    solar_draw = u(elevation if elevation is not None else (0.0, 0.0))  # drawn always: a fixed order
    solar = solar_draw if elevation is not None else None
    rain = u(v("rain_mm_h"))
    exposure = u(v("exposure_ev"))
    kelvin = u(v("white_balance_k"))
    vignetting = u(v("vignetting"))
    q_lo, q_hi = v("jpeg_quality")
    quality = int(rng.integers(q_lo, q_hi + 1))
    matrix = random_colour_matrix(rng)
    zenith, horizon = rng.uniform(0.1, 1.0, 3), rng.uniform(0.1, 1.0, 3)
    sun = rng.uniform(0.6, 1.0, 3)
    exposure_time = u(v("exposure_time_ms"))  # drawn after the draws above, which keep their values
    readout = u(v("rolling_shutter_ms"))
    lens = (u(v("lens_distortion")), u(v("lens_distortion")), u(v("lens_distortion")))  # A, B, right
    k2 = (u(v("lens_k2")), u(v("lens_k2")), u(v("lens_k2")))  # drawn after k1, which keeps its values: last
    p1 = (u(v("lens_tangential")), u(v("lens_tangential")), u(v("lens_tangential")))
    p2 = (u(v("lens_tangential")), u(v("lens_tangential")), u(v("lens_tangential")))
    random_colours = v("colours") == "random"

    def rgb(a: np.ndarray) -> tuple[float, float, float]:
        return (float(a[0]), float(a[1]), float(a[2]))

    return LookConditions(
        preset=settings.preset, solar_elevation_deg=solar, rain_mm_h=rain, lamps=bool(v("lamps")),
        shadows=bool(v("shadows")), exposure_ev=exposure,
        auto_exposure=bool(v("auto_exposure")),
        white_balance_k=kelvin, white_balance_gains=white_balance_gains(kelvin), vignetting=vignetting,
        jpeg_quality=quality, paint=str(v("paint")), colours=str(v("colours")), bodies=str(v("bodies")),
        colour_matrix=tuple(rgb(r) for r in matrix) if random_colours else None,  # type: ignore[arg-type]
        sky_zenith_rgb=rgb(zenith) if random_colours else None,
        sky_horizon_rgb=rgb(horizon) if random_colours else None,
        sun_rgb=rgb(sun / sun.max()) if random_colours else None, exposure_time_ms=exposure_time,
        rolling_shutter_ms=readout, lens_k1=lens, textures=str(v("textures")),  # no draw: key 5 draws them
        lens_k2=k2, lens_p1=p1, lens_p2=p2)


def drive_look(settings: LookSettings | None, seed: int) -> LookConditions:
    """The look of the drive of ``seed`` (the renderer's draw: ``Stream.RENDER_LOOK``, key 0); plain without
    ``settings``."""
    return draw_look(settings or LookSettings(), stream_rng(seed, Stream.RENDER_LOOK, 0))


def lens_rig(rig: Rig, settings: LookSettings | None, seed: int) -> Rig:
    """The rig a drive of ``seed`` under ``settings`` records (its ``calibration.json``): :func:`with_lens` of
    the drive's look; ``rig`` itself without lens distortion."""
    if settings is None or not distorts(settings):
        return rig
    return with_lens(rig, drive_look(settings, seed))


def distorts(settings: LookSettings) -> bool:
    """Whether a drive under ``settings`` may have a distorting lens (a lens key's range is not [0, 0])."""
    return any(any(settings.value(key)) for key in LENS_KEYS)


def check_lenses(rig: Rig, settings: LookSettings) -> None:
    """Refuse (a FieldError of ``look.lens_distortion``) ranges whose corners fold one of ``rig``'s cameras' images
    (the radial map's growth depends on ``k1`` and ``k2`` only)."""
    for k1 in settings.value("lens_distortion"):
        for k2 in settings.value("lens_k2"):
            lens = {"k1": k1, "k2": k2, "p1": 0.0, "p2": 0.0}
            try:
                _with_lenses(rig, (lens, lens, lens))
            except FieldError as exc:
                raise FieldError("look.lens_distortion", exc.reason) from None


def with_lens(rig: Rig, look: LookConditions) -> Rig:
    """``rig`` with the look's lenses: camera A's, B's and the right camera's ``k1``, ``k2``, ``p1`` and ``p2``
    the look's (``k3`` as it is); ``rig`` itself when the look's lenses are pinholes. A lens that folds the
    image of a camera back on itself is a :class:`~rvd.typed_config.FieldError` of ``lens_distortion``."""
    if not look.distorts:
        return rig
    return _with_lenses(rig, look.lenses)


def _with_lenses(rig: Rig, lenses: tuple[dict[str, float], ...]) -> Rig:
    changes = {}
    for key, lens in zip(("camera_a", "camera_b", "camera_right"), lenses, strict=True):
        cam = getattr(rig, key)
        if cam is None:
            continue
        try:
            changes[key] = dataclasses.replace(cam, intrinsics=dataclasses.replace(cam.intrinsics, **lens))
        except ValueError as exc:
            what = ", ".join(f"{k} {v:.4g}" for k, v in lens.items() if v)
            raise FieldError("lens_distortion", f"{what} for {cam.name}: {exc}") from None
    return dataclasses.replace(rig, **changes)


__all__ = ["AUTO_EXPOSURE_GAIN_RANGE", "AUTO_EXPOSURE_TARGET", "LENS_KEYS", "NEUTRAL_WHITE_K", "NOISE_FREE_GAIN",
           "PRESETS", "PRESET_VALUES",
           "LookConditions", "LookSettings", "blackbody_rgb", "check_lenses", "distorts", "draw_look", "drive_look",
           "lens_rig",
           "random_colour_matrix", "white_balance_gains", "with_lens"]
