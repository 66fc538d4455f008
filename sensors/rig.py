"""The default sensor rig after the paper (section III, Fig. 2) and its scenario settings.

Camera A is the wide camera: 1280x960, f = 625 px (paper III-B). Camera B, the long
focal length camera, sits ``baseline_ab_m`` = 3.2 cm to the right of A with a focal
length ``long_focal_ratio`` (3.5) times A's, so its field of view lies inside the centre
of A's, and is turned by a small known rotation R_AB. The right stereo camera sits
24 cm to the right of A. The radar is at the front bumper, 0.5 m above the ground.
All frames and units as in :mod:`rvd.geometry`; extrinsics are ``T_ego_from_sensor``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rvd import geometry
from rvd.calibration import CameraCalibration, CameraIntrinsics, ImageSize, RadarMounting, Rig, matrix4
from rvd.typed_config import FieldError, bounded, check_fields

#: Where the default rig's cameras sit: behind the windscreen, ego frame, metres.
CAMERA_A_POSITION_M = (0.8, 0.0, 1.45)
#: The front-bumper radar, ego frame, metres (ego length 4.6 m: bumper at +2.3 m).
RADAR_POSITION_M = (2.3, 0.0, 0.5)
STEREO_BASELINE_M = 0.24


@dataclass(frozen=True)
class RigConfig:
    """``[rig]`` of a scenario. ``scale`` resizes every camera (intrinsics scale with it).

    ``rotation_ab_deg`` is B's small mounting error relative to A (roll, pitch, yaw in
    B's ego-aligned axes, degrees): this is the R_AB the labelling must know.
    """

    preset: str = "default"
    scale: float = bounded(1.0, ge=0.05, le=2.0)
    stereo: bool = False
    long_focal_ratio: float = bounded(3.5, ge=1.5, le=8.0)
    baseline_ab_m: float = bounded(0.032, ge=0.0, le=0.5)
    rotation_ab_deg: tuple[float, float, float] = bounded((0.1, 0.2, -0.3), ge=-5.0, le=5.0)
    camera_pitch_deg: float = bounded(0.0, ge=-10.0, le=10.0)
    crop_top_px: int = bounded(224, ge=0)
    bonnet_rows_px: int = bounded(224, ge=0)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.preset != "default":
            raise FieldError("preset", f"unknown rig preset {self.preset!r} (known: 'default')")
        for name, value in (("width", 1280 * self.scale), ("height", 960 * self.scale),
                            ("crop_top_px", self.crop_top_px * self.scale),
                            ("bonnet_rows_px", self.bonnet_rows_px * self.scale)):
            if abs(value - round(value)) > 1e-9:
                raise FieldError("scale", f"{self.scale} gives a non-integer {name} ({value})")
        # Twice: the dataset halves the cropped image.
        rows = (960 - self.crop_top_px - self.bonnet_rows_px) * self.scale
        half_width = 640 * self.scale
        if rows <= 0 or abs(rows / 2 - round(rows / 2)) > 1e-9 or abs(half_width - round(half_width)) > 1e-9:
            raise FieldError("scale", f"{self.scale} with crop rows {self.crop_top_px}/{self.bonnet_rows_px} "
                             "does not give an even, positive crop")


def _camera_pose(position_m: tuple[float, float, float], roll_deg: float, pitch_deg: float,
                 yaw_deg: float) -> np.ndarray:
    """``T_ego_from_cam`` (OpenCV axes) for a camera at ``position_m`` turned by roll/pitch/yaw
    (ISO 8855 angles of the ego frame; pitch positive nose down as ISO's y axis points left)."""
    R_ego_from_body = geometry.rotation_from_rpy(*np.deg2rad([roll_deg, pitch_deg, yaw_deg]))
    return geometry.make_transform(R_ego_from_body @ geometry.R_CV_FROM_ISO.T, position_m)


def build_rig(config: RigConfig | None = None) -> Rig:
    """The rig a scenario asks for (the default rig when ``config`` is None)."""
    c = config or RigConfig()
    w, h, f_a = 1280, 960, 625.0
    f_b = f_a * c.long_focal_ratio
    xa, ya, za = CAMERA_A_POSITION_M
    roll_b, pitch_b, yaw_b = c.rotation_ab_deg
    camera_a = CameraCalibration(
        name="camera_a", image_size=ImageSize(w, h),
        intrinsics=CameraIntrinsics(f_a, f_a, w / 2, h / 2),
        T_ego_from_sensor=matrix4(_camera_pose((xa, ya, za), 0.0, c.camera_pitch_deg, 0.0)))
    camera_b = CameraCalibration(
        name="camera_b", image_size=ImageSize(w, h),
        intrinsics=CameraIntrinsics(f_b, f_b, w / 2, h / 2),
        T_ego_from_sensor=matrix4(_camera_pose((xa, ya - c.baseline_ab_m, za), roll_b,
                                               c.camera_pitch_deg + pitch_b, yaw_b)))
    camera_right = None
    if c.stereo:
        camera_right = CameraCalibration(
            name="camera_right", image_size=ImageSize(w, h),
            intrinsics=CameraIntrinsics(f_a, f_a, w / 2, h / 2),
            T_ego_from_sensor=matrix4(_camera_pose((xa, ya - STEREO_BASELINE_M, za), 0.0,
                                                   c.camera_pitch_deg, 0.0)))
    radar = RadarMounting(name="radar", T_ego_from_sensor=matrix4(geometry.make_transform(
        np.eye(3), RADAR_POSITION_M)))
    rig = Rig(camera_a=camera_a, camera_b=camera_b, radar=radar, camera_right=camera_right,
              crop_top_px=c.crop_top_px, bonnet_rows_px=c.bonnet_rows_px)
    return rig.scaled(c.scale) if c.scale != 1.0 else rig
