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


#: The lens distortion coefficients, OpenCV's order (``cv2.undistortPoints``' ``distCoeffs``).
DISTORTION_FIELDS = ("k1", "k2", "p1", "p2", "k3")


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels (no skew) and the lens's distortion, OpenCV's Brown-Conrady model.

    ``k1, k2, k3`` radial, ``p1, p2`` tangential (decentring) coefficients, in normalised image
    coordinates ``x = X / Z, y = Y / Z`` (so a resized image keeps them): the lens images the ray ``(x, y)``
    at ``(x_d, y_d) = (x g + 2 p1 x y + p2 (r^2 + 2 x^2), y g + p1 (r^2 + 2 y^2) + 2 p2 x y)``,
    ``g = 1 + k1 r^2 + k2 r^4 + k3 r^6``, then at pixel ``(fx x_d + cx, fy y_d + cy)``. All zero (the
    default): a pinhole camera, frames rectified. ``calibration.json`` holds them only when one is not zero.
    """

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in DISTORTION_FIELDS:
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not np.isfinite(value):
                raise ValueError(f"intrinsics.{name}: must be a finite number, got {value!r}")

    @property
    def K(self) -> np.ndarray:
        """3x3 float64 intrinsic matrix."""
        return geometry.intrinsic_matrix(self.fx_px, self.fy_px, self.cx_px, self.cy_px)

    @property
    def f_max_px(self) -> float:
        return max(self.fx_px, self.fy_px)

    @property
    def dist_coeffs(self) -> np.ndarray:
        """(5,) float64 ``k1, k2, p1, p2, k3``: OpenCV's ``distCoeffs``."""
        return np.array([float(getattr(self, n)) for n in DISTORTION_FIELDS])

    @property
    def has_distortion(self) -> bool:
        return any(getattr(self, n) != 0.0 for n in DISTORTION_FIELDS)

    def without_distortion(self) -> CameraIntrinsics:
        """The pinhole intrinsics alone (the distortion coefficients zero)."""
        return CameraIntrinsics(self.fx_px, self.fy_px, self.cx_px, self.cy_px)

    def scaled(self, factor: float) -> CameraIntrinsics:
        """Intrinsics of the same camera with its image resized by ``factor`` (pixel edges scale; the
        distortion, in normalised coordinates, stays)."""
        return dataclasses.replace(self, fx_px=self.fx_px * factor, fy_px=self.fy_px * factor,
                                   cx_px=self.cx_px * factor, cy_px=self.cy_px * factor)

    def max_radius(self) -> float:
        """The largest undistorted radius ``r`` (normalised) the radial map ``r g(r)`` still grows at (inf
        when it always grows): beyond it the lens's model folds back and images nothing."""
        if not (self.k1 or self.k2 or self.k3):
            return float("inf")
        # d(r g)/dr = 1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6: its smallest positive root in r^2.
        roots = np.roots([7.0 * self.k3, 5.0 * self.k2, 3.0 * self.k1, 1.0])
        real = [float(z.real) for z in roots if abs(z.imag) < 1e-12 and z.real > 0]
        return float(np.sqrt(min(real))) if real else float("inf")

    def distort_normalized(self, xy: Any) -> np.ndarray:
        """Normalised rays (N, 2) -> the lens's normalised image points (N, 2) (the model above); rays beyond
        :meth:`max_radius` get NaN (the lens images them nowhere)."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        x, y = p[:, 0], p[:, 1]
        r2 = x * x + y * y
        g = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xd = x * g + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
        yd = y * g + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
        out = np.column_stack([xd, yd])
        with np.errstate(invalid="ignore"):
            out[~(r2 < self.max_radius() ** 2)] = np.nan
        return out

    def undistort_normalized(self, xy_d: Any, iterations: int = 30) -> np.ndarray:
        """The inverse of :meth:`distort_normalized`: the rays (N, 2) the lens images at ``xy_d`` (N, 2), by
        Newton's method on the full model (converged to 1e-14 within the image)."""
        t = np.asarray(xy_d, dtype=np.float64).reshape(-1, 2)
        k1, k2, k3, p1, p2 = self.k1, self.k2, self.k3, self.p1, self.p2
        x, y = t[:, 0].copy(), t[:, 1].copy()
        for _ in range(iterations):
            r2 = x * x + y * y
            g = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dg = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))  # d g / d(r^2), times 2
            fx = x * g + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - t[:, 0]
            fy = y * g + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - t[:, 1]
            a = g + x * x * dg + 2.0 * p1 * y + 6.0 * p2 * x
            b = x * y * dg + 2.0 * p1 * x + 2.0 * p2 * y
            c = x * y * dg + 2.0 * p1 * x + 2.0 * p2 * y
            d = g + y * y * dg + 6.0 * p1 * y + 2.0 * p2 * x
            det = a * d - b * c
            with np.errstate(divide="ignore", invalid="ignore"):
                dx, dy = (d * fx - b * fy) / det, (a * fy - c * fx) / det
            x, y = x - dx, y - dy
            if not np.any(np.abs(dx) + np.abs(dy) > 1e-14):
                break
        return np.column_stack([x, y])

    def distort_px(self, uv: Any) -> np.ndarray:
        """Pinhole pixels (N, 2) (``K`` times the ray) -> the pixels the lens images them at (N, 2); as they
        are (float64) without distortion."""
        p = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion:
            return p
        xy = self.distort_normalized(np.column_stack([(p[:, 0] - self.cx_px) / self.fx_px,
                                                      (p[:, 1] - self.cy_px) / self.fy_px]))
        return np.column_stack([xy[:, 0] * self.fx_px + self.cx_px, xy[:, 1] * self.fy_px + self.cy_px])

    def undistort_px(self, uv: Any) -> np.ndarray:
        """Image pixels (N, 2) -> the pinhole pixels of their rays (N, 2) (the inverse of :meth:`distort_px`)."""
        p = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion:
            return p
        xy = self.undistort_normalized(np.column_stack([(p[:, 0] - self.cx_px) / self.fx_px,
                                                        (p[:, 1] - self.cy_px) / self.fy_px]))
        return np.column_stack([xy[:, 0] * self.fx_px + self.cx_px, xy[:, 1] * self.fy_px + self.cy_px])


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
        i = self.intrinsics
        if i.has_distortion:  # every pixel of the image must be the image of one ray
            w, h = self.image_size.width_px, self.image_size.height_px
            corner = max(np.hypot((u - i.cx_px) / i.fx_px, (v - i.cy_px) / i.fy_px) for u in (0, w) for v in (0, h))
            limit = i.max_radius()
            reach = float("inf") if np.isinf(limit) else limit * (1.0 + limit ** 2 * (i.k1 + limit ** 2 * (
                i.k2 + limit ** 2 * i.k3)))
            if not reach > corner * 1.001:
                raise ValueError(f"intrinsics.k1: the radial distortion (k1 {i.k1}, k2 {i.k2}, k3 {i.k3}) folds back "
                                 f"at a normalised radius of {reach:.3f}, inside {self.name}'s image (its corner at "
                                 f"{corner:.3f}): not a lens")

    def distort_px(self, uv: Any) -> np.ndarray:
        """Pinhole pixels (N, 2) -> image pixels (N, 2) through the lens (:meth:`CameraIntrinsics.distort_px`)."""
        return self.intrinsics.distort_px(uv)

    def undistort_px(self, uv: Any) -> np.ndarray:
        """Image pixels (N, 2) -> pinhole pixels (N, 2) (:meth:`CameraIntrinsics.undistort_px`)."""
        return self.intrinsics.undistort_px(uv)

    def distort_boxes(self, boxes_xyxy_px: Any, samples_per_edge: int = 5) -> np.ndarray:
        """Boxes of pinhole pixels (N, 4) -> the boxes (N, 4) around their outlines through the lens (NaN where
        a part lies beyond the lens's field); as they are without distortion."""
        if not self.intrinsics.has_distortion:
            return np.asarray(boxes_xyxy_px, dtype=np.float64).reshape(-1, 4)
        return _moved_boxes(boxes_xyxy_px, self.distort_px, samples_per_edge)

    def project(self, points_cam: Any) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame points (N, 3) -> image pixels (N, 2) through the lens, and depths (N,): NaN pixels
        behind the camera (:func:`rvd.geometry.project_points`) and beyond the lens's field."""
        uv, z = geometry.project_points(self.K, points_cam)
        return (self.distort_px(uv) if self.intrinsics.has_distortion else uv), z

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


def _moved_boxes(boxes_xyxy_px: Any, move: Any, samples_per_edge: int) -> np.ndarray:
    """The boxes (N, 4) around each box's outline (``samples_per_edge`` points on each edge, corners included)
    moved by ``move`` ((K, 2) pixels -> (K, 2)); NaN where a moved point is."""
    b = np.asarray(boxes_xyxy_px, dtype=np.float64).reshape(-1, 4)
    if not len(b):
        return np.zeros((0, 4))
    t = np.linspace(0.0, 1.0, samples_per_edge)
    xs = b[:, [0]] + t[None] * (b[:, [2]] - b[:, [0]])  # (N, m)
    ys = b[:, [1]] + t[None] * (b[:, [3]] - b[:, [1]])
    n, m = xs.shape
    x1, y1, x2, y2 = (np.repeat(b[:, [c]], m, 1) for c in range(4))
    pts = np.concatenate([np.stack([xs, y1], -1), np.stack([xs, y2], -1), np.stack([x1, ys], -1),
                          np.stack([x2, ys], -1)], axis=1)  # (N, 4m, 2): the four edges
    moved = np.asarray(move(pts.reshape(-1, 2))).reshape(n, 4 * m, 2)
    return np.column_stack([moved[..., 0].min(1), moved[..., 1].min(1), moved[..., 0].max(1), moved[..., 1].max(1)])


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
        """``K_A R_AB K_B^-1``: B's pixels to A's (paper eq. 2); pinhole pixels when a lens distorts
        (:meth:`transfer_points_b_to_a` goes through the lenses)."""
        return geometry.transfer_homography(self.camera_a.K, self.R_AB, self.camera_b.K)

    @property
    def has_distortion(self) -> bool:
        """Whether camera A's or B's lens distorts (their intrinsics have a distortion coefficient)."""
        return self.camera_a.intrinsics.has_distortion or self.camera_b.intrinsics.has_distortion

    def transfer_points_b_to_a(self, uv_b: Any) -> np.ndarray:
        """B's image pixels (N, 2) -> A's (N, 2): undistorted through B's lens, ``H_AB``, distorted through
        A's (only ``H_AB`` without distortion)."""
        pinhole_b = self.camera_b.undistort_px(uv_b)
        return self.camera_a.distort_px(geometry.apply_homography(self.H_AB, pinhole_b))

    def transfer_boxes_b_to_a(self, boxes_b_xyxy_px: Any, samples_per_edge: int = 5) -> np.ndarray:
        """B's boxes (N, 4) in A's pixels (N, 4), unclipped. Without distortion the box around the four
        corners through ``H_AB`` (:func:`rvd.geometry.transfer_boxes`); through a lens, the box around the
        box's outline (``samples_per_edge`` points on each edge, corners included: a lens bends its edges)
        through :meth:`transfer_points_b_to_a`."""
        if not self.has_distortion:
            return geometry.transfer_boxes(self.H_AB, boxes_b_xyxy_px)
        return _moved_boxes(boxes_b_xyxy_px, self.transfer_points_b_to_a, samples_per_edge)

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
        wa, ha = self.camera_a.image_size.width_px, self.camera_a.image_size.height_px
        if self.has_distortion:  # the lenses bend B's outline: its edges sampled, in order
            poly = np.concatenate(self._joint_edges())
            return np.column_stack([np.clip(poly[:, 0], 0, wa), np.clip(poly[:, 1], 0, ha)])
        corners = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
        poly = geometry.apply_homography(self.H_AB, corners)
        return np.column_stack([np.clip(poly[:, 0], 0, wa), np.clip(poly[:, 1], 0, ha)])

    def _joint_edges(self, m: int = 65) -> list[np.ndarray]:
        """B's image outline in A's pixels through the lenses: the top, right, bottom and left edges, each (m, 2),
        running clockwise (TL -> TR -> BR -> BL -> TL)."""
        w, h = self.camera_b.image_size.width_px, self.camera_b.image_size.height_px
        t = np.linspace(0.0, 1.0, m)
        edges = [np.column_stack([t * w, 0 * t]), np.column_stack([0 * t + w, t * h]),
                 np.column_stack([(1 - t) * w, 0 * t + h]), np.column_stack([0 * t, (1 - t) * h])]
        return [self.transfer_points_b_to_a(e) for e in edges]

    def joint_region_box(self) -> np.ndarray:
        """The joint region as a box (4,) ``x1, y1, x2, y2`` in A's pixels: the largest axis-aligned
        box inside :meth:`joint_region_polygon`, so every pixel in it is seen by B. Through a lens (the
        outline's edges bend) the box inside the sampled edges: the innermost point of each."""
        if self.has_distortion:
            top, right, bottom, left = self._joint_edges()
            wa, ha = self.camera_a.image_size.width_px, self.camera_a.image_size.height_px
            return np.array([max(left[:, 0].max(), 0.0), max(top[:, 1].max(), 0.0),
                             min(right[:, 0].min(), wa), min(bottom[:, 1].min(), ha)])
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
    """The rig as JSON-ready data (``dataclasses.asdict`` plus a version). A camera's distortion
    coefficients are written only when one of them is not zero (a pinhole camera's entry is as it was
    before lenses distorted)."""
    data = {"version": RIG_JSON_VERSION, **dataclasses.asdict(rig)}
    for cam in rig.cameras:
        if not cam.intrinsics.has_distortion:
            intrinsics = data[_camera_key(rig, cam)]["intrinsics"]
            for name in DISTORTION_FIELDS:
                del intrinsics[name]
    return data


def _camera_key(rig: Rig, cam: CameraCalibration) -> str:
    return next(k for k in ("camera_a", "camera_b", "camera_right") if getattr(rig, k) is cam)


def rig_to_json(rig: Rig) -> str:
    return json.dumps(rig_to_dict(rig), indent=2, sort_keys=True)


def _number(field: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{field}: expected a number, got {value!r}")
    return float(value)


_INTRINSICS_FIELDS = ("fx_px", "fy_px", "cx_px", "cy_px", *DISTORTION_FIELDS)


def _intrinsics_fields(d: Any) -> dict[str, float]:
    """An ``intrinsics`` entry's numbers: the pinhole's four and any of the distortion's (absent: 0)."""
    if not isinstance(d, dict):
        raise ValueError(f"intrinsics: expected an object, got {d!r}")
    unknown = sorted(set(d) - set(_INTRINSICS_FIELDS))
    if unknown:
        raise ValueError(f"intrinsics.{unknown[0]}: not a field (fields: {', '.join(_INTRINSICS_FIELDS)})")
    return {k: _number(f"intrinsics.{k}", v) for k, v in d.items()}


def _camera_from_dict(d: dict[str, Any]) -> CameraCalibration:
    return CameraCalibration(
        name=str(d["name"]),
        image_size=ImageSize(int(d["image_size"]["width_px"]), int(d["image_size"]["height_px"])),
        intrinsics=CameraIntrinsics(**_intrinsics_fields(d["intrinsics"])),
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
