"""Sensor calibration: intrinsics, extrinsics and the rig, as frozen dataclasses.

This is part of the recording schema: a drive's ``calibration.json`` is
:func:`rig_to_json` of the rig that recorded it, and ``rvd`` reads it back with
:func:`rig_from_json`. The JSON is documented in docs/calibration.md.

Extrinsics are ``T_ego_from_sensor`` (4x4, metres; docs/architecture.md, "Frames, units, time"), stored as a tuple of
four row tuples so that the dataclasses stay frozen, hashable and ``asdict``-able;
``.T_ego_from_sensor_array`` gives the numpy array. Camera frames are OpenCV's,
the radar frame is x forward, y left, z up (see :mod:`rvd.geometry`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from rvd import geometry
from rvd.atomic import parse_json
from rvd.errors import DataError

Matrix4 = tuple[tuple[float, float, float, float], ...]


def matrix4(T: Any) -> Matrix4:
    """A 4x4 array as the nested tuple the dataclasses store."""
    a = np.asarray(T, dtype=np.float64)
    if a.shape != (4, 4):
        raise ValueError(f"T_ego_from_sensor: expected a 4x4 matrix, got shape {a.shape}")
    return tuple(tuple(float(v) for v in row) for row in a)  # type: ignore[return-value]


def _check_rigid(name: str, T: Matrix4) -> None:
    a = np.asarray(T, dtype=np.float64)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be a finite 4x4 matrix")
    R = a[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: rotation part is not a proper rotation")
    if not np.allclose(a[3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"{name}: last row must be [0, 0, 0, 1]")


@dataclass(frozen=True)
class ImageSize:
    """Image size in pixels; the image spans [0, width_px] x [0, height_px]."""

    width_px: int
    height_px: int

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            value = getattr(self, name)
            if not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name}: must be a positive integer, got {value!r}")

    @property
    def area_px(self) -> int:
        return self.width_px * self.height_px


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels (no skew, no distortion: frames are rectified)."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")

    @property
    def K(self) -> np.ndarray:
        """3x3 float64 intrinsic matrix."""
        return geometry.intrinsic_matrix(self.fx_px, self.fy_px, self.cx_px, self.cy_px)

    @property
    def f_max_px(self) -> float:
        return max(self.fx_px, self.fy_px)

    def scaled(self, factor: float) -> CameraIntrinsics:
        """Intrinsics of the same camera with its image resized by ``factor`` (pixel edges scale)."""
        return CameraIntrinsics(self.fx_px * factor, self.fy_px * factor, self.cx_px * factor,
                                self.cy_px * factor)


@dataclass(frozen=True)
class CameraCalibration:
    """One camera: its name, image size, intrinsics and ``T_ego_from_sensor`` (OpenCV camera frame)."""

    name: str
    image_size: ImageSize
    intrinsics: CameraIntrinsics
    T_ego_from_sensor: Matrix4

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("name: must not be empty")
        _check_rigid("T_ego_from_sensor", self.T_ego_from_sensor)

    @property
    def T_ego_from_sensor_array(self) -> np.ndarray:
        return np.array(self.T_ego_from_sensor, dtype=np.float64)

    @property
    def T_sensor_from_ego(self) -> np.ndarray:
        return geometry.invert_transform(self.T_ego_from_sensor_array)

    @property
    def K(self) -> np.ndarray:
        return self.intrinsics.K

    @property
    def centre_ego_m(self) -> np.ndarray:
        """The optical centre (3,), metres, ego frame."""
        return self.T_ego_from_sensor_array[:3, 3].copy()

    def scaled(self, factor: float) -> CameraCalibration:
        """The same camera with its resolution scaled by ``factor`` (integer sizes required)."""
        w, h = self.image_size.width_px * factor, self.image_size.height_px * factor
        if abs(w - round(w)) > 1e-9 or abs(h - round(h)) > 1e-9:
            raise ValueError(f"scale: {factor} gives a non-integer image size {w} x {h} for {self.name}")
        return dataclasses.replace(self, image_size=ImageSize(round(w), round(h)),
                                   intrinsics=self.intrinsics.scaled(factor))


@dataclass(frozen=True)
class RadarMounting:
    """The radar's name and ``T_ego_from_sensor`` (radar frame: x forward, y left, z up)."""

    name: str
    T_ego_from_sensor: Matrix4

    def __post_init__(self) -> None:
        _check_rigid("T_ego_from_sensor", self.T_ego_from_sensor)

    @property
    def T_ego_from_sensor_array(self) -> np.ndarray:
        return np.array(self.T_ego_from_sensor, dtype=np.float64)


@dataclass(frozen=True)
class Rig:
    """The sensor rig: wide camera A, long camera B, optional right stereo camera, radar.

    ``crop_top_px`` and ``bonnet_rows_px`` are the rows of A's image removed at the top
    (sky) and the bottom (the bonnet) before the dataset's downscale (paper III-E gives
    640x256 from 1280x960: 960 - 224 - 224 = 512 rows, halved).
    """

    camera_a: CameraCalibration
    camera_b: CameraCalibration
    radar: RadarMounting
    camera_right: CameraCalibration | None = None
    crop_top_px: int = 0
    bonnet_rows_px: int = 0

    def __post_init__(self) -> None:
        h = self.camera_a.image_size.height_px
        if self.crop_top_px < 0 or self.bonnet_rows_px < 0 or self.crop_top_px + self.bonnet_rows_px >= h:
            raise ValueError(f"bonnet_rows_px: crop rows {self.crop_top_px} + {self.bonnet_rows_px} must "
                             f"leave some of camera A's {h} rows")

    @property
    def cameras(self) -> tuple[CameraCalibration, ...]:
        extra = (self.camera_right,) if self.camera_right is not None else ()
        return (self.camera_a, self.camera_b, *extra)

    def camera(self, name: str) -> CameraCalibration:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"no camera named {name!r} in the rig ({', '.join(c.name for c in self.cameras)})")

    @property
    def T_camA_from_camB(self) -> np.ndarray:
        return self.camera_a.T_sensor_from_ego @ self.camera_b.T_ego_from_sensor_array

    @property
    def R_AB(self) -> np.ndarray:
        """Rotation from B's camera frame to A's (paper eq. 2)."""
        return self.T_camA_from_camB[:3, :3].copy()

    @property
    def baseline_AB_m(self) -> float:
        """Distance d between the optical centres of A and B (paper eq. 3)."""
        return float(np.linalg.norm(self.T_camA_from_camB[:3, 3]))

    @property
    def H_AB(self) -> np.ndarray:
        """``K_A R_AB K_B^-1``: B's pixels to A's (paper eq. 2)."""
        return geometry.transfer_homography(self.camera_a.K, self.R_AB, self.camera_b.K)

    @property
    def T_camA_from_radar(self) -> np.ndarray:
        """The paper's T_AR (eq. 5)."""
        return self.camera_a.T_sensor_from_ego @ self.radar.T_ego_from_sensor_array

    def joint_region_polygon(self) -> np.ndarray:
        """The part of A's image that B sees: B's image outline transferred into A, (4, 2) pixels.

        It is the quadrilateral of B's four image corners through ``H_AB``, clipped to A's
        image. With a small R_AB it is nearly a rectangle.
        """
        w, h = self.camera_b.image_size.width_px, self.camera_b.image_size.height_px
        corners = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
        poly = geometry.apply_homography(self.H_AB, corners)
        wa, ha = self.camera_a.image_size.width_px, self.camera_a.image_size.height_px
        return np.column_stack([np.clip(poly[:, 0], 0, wa), np.clip(poly[:, 1], 0, ha)])

    def joint_region_box(self) -> np.ndarray:
        """The joint region as a box (4,) ``x1, y1, x2, y2`` in A's pixels: the largest axis-aligned
        box inside :meth:`joint_region_polygon`, so every pixel in it is seen by B."""
        p = self.joint_region_polygon()  # corners in order TL, TR, BR, BL
        x1 = max(p[0, 0], p[3, 0])
        x2 = min(p[1, 0], p[2, 0])
        y1 = max(p[0, 1], p[1, 1])
        y2 = min(p[2, 1], p[3, 1])
        return np.array([x1, y1, x2, y2])

    def scaled(self, factor: float) -> Rig:
        """The rig with every camera's resolution (and the crop rows) scaled by ``factor``."""
        top, bonnet = self.crop_top_px * factor, self.bonnet_rows_px * factor
        if abs(top - round(top)) > 1e-9 or abs(bonnet - round(bonnet)) > 1e-9:
            raise ValueError(f"scale: {factor} gives non-integer crop rows {top}, {bonnet}")
        return dataclasses.replace(
            self,
            camera_a=self.camera_a.scaled(factor),
            camera_b=self.camera_b.scaled(factor),
            camera_right=self.camera_right.scaled(factor) if self.camera_right else None,
            crop_top_px=round(top), bonnet_rows_px=round(bonnet),
        )


RIG_JSON_VERSION = 1


def rig_to_dict(rig: Rig) -> dict[str, Any]:
    """The rig as JSON-ready data (``dataclasses.asdict`` plus a version)."""
    return {"version": RIG_JSON_VERSION, **dataclasses.asdict(rig)}


def rig_to_json(rig: Rig) -> str:
    return json.dumps(rig_to_dict(rig), indent=2, sort_keys=True)


def _camera_from_dict(d: dict[str, Any]) -> CameraCalibration:
    return CameraCalibration(
        name=str(d["name"]),
        image_size=ImageSize(int(d["image_size"]["width_px"]), int(d["image_size"]["height_px"])),
        intrinsics=CameraIntrinsics(**{k: float(v) for k, v in d["intrinsics"].items()}),
        T_ego_from_sensor=matrix4(d["T_ego_from_sensor"]),
    )


def rig_from_dict(d: dict[str, Any], *, source: str = "calibration") -> Rig:
    """Read a rig written by :func:`rig_to_dict`; a malformed one is a DataError naming ``source``."""
    try:
        if d.get("version") != RIG_JSON_VERSION:
            raise ValueError(f"version: expected {RIG_JSON_VERSION}, got {d.get('version')!r}")
        right = d.get("camera_right")
        return Rig(
            camera_a=_camera_from_dict(d["camera_a"]),
            camera_b=_camera_from_dict(d["camera_b"]),
            radar=RadarMounting(name=str(d["radar"]["name"]),
                                T_ego_from_sensor=matrix4(d["radar"]["T_ego_from_sensor"])),
            camera_right=_camera_from_dict(right) if right else None,
            crop_top_px=int(d.get("crop_top_px", 0)),
            bonnet_rows_px=int(d.get("bonnet_rows_px", 0)),
        )
    except KeyError as exc:
        raise DataError(f"{source}: missing field {exc.args[0]!r}") from None
    except (TypeError, ValueError, AttributeError) as exc:
        raise DataError(f"{source}: {exc}") from None


def rig_from_json(text: str | bytes, *, source: str = "calibration") -> Rig:
    """A rig from the JSON text (or UTF-8 bytes) of :func:`rig_to_json`; a DataError naming ``source`` otherwise."""
    data = parse_json(text, source=source)
    if not isinstance(data, dict):
        raise DataError(f"{source}: expected a JSON object")
    return rig_from_dict(data, source=source)
