"""Frames, units and the geometry every part of the project uses.

Pure, vectorised functions over arrays; nothing mutates its input. The harness
(``sensors``) uses these same functions, so the simulated sensors and the system
under test agree by construction; they live in ``rvd`` because ``rvd`` may not
import the harness (docs/architecture.md, "The packages and the arrows").

Frames (docs/architecture.md, "Frames, units, time")
-----------------------------------------
world
    x and y on the ground, z up, metres. SUMO network coordinates as they are;
    highway-env's y points to the right of the road, so world y = -y(highway-env).
ego
    ISO 8855: x forward, y left, z up; origin on the ground under the centre of the
    vehicle's footprint.
camera
    OpenCV: x right, y down, z forward along the optical axis. pyrender/OpenGL uses
    x right, y up, z backward; convert once, at the renderer's boundary, with
    :data:`T_CV_FROM_GL` / :func:`opengl_pose_from_opencv`.
radar
    x forward, y left, z up; azimuth positive to the left (counter-clockwise seen from
    above); range rate positive when the range grows.
image
    u right, v down; an image spans [0, W] x [0, H], pixel centres at +0.5.
    Boxes are ``x1, y1, x2, y2`` in pixels with 0 <= x1 < x2 <= W.
time
    int64 nanoseconds from the start of the drive; each sensor has its own clock.
transforms
    4x4 float64 arrays named ``T_a_from_b``: ``p_a = T_a_from_b @ p_b``; names chain,
    ``T_cam_from_radar = T_cam_from_ego @ T_ego_from_radar``. The paper's T_AR is
    ``T_camA_from_radar``.

Units are in names: ``_m``, ``_s``, ``_ns``, ``_px``, ``_rad``, ``_deg``, ``_mps``, ``_db``.

The camera-to-camera transfer (paper section III-B)
---------------------------------------------------
Two cameras A and B whose centres nearly coincide are related, for image points, by
the homography ``H_AB = K_A R_AB K_B^-1`` (paper eq. 1-2), with ``R_AB`` the rotation
part of ``T_camA_from_camB``. It is exact only when the centres coincide. With B's
centre at ``t = (t_x, t_y, t_z)`` in A's frame and a point at depth ``Z`` in A with
normalised coordinates ``n = (X/Z, Y/Z)``, the transferred point misses the true
projection by (derivation in :func:`transfer_error_bound_px`)::

    e = | F (t_xy - t_z n) | / (Z - t_z),      F = diag(f_x, f_y)

so, with ``f_A = max(f_x, f_y)``, ``d_perp = |t_xy|`` and ``d_axial = |t_z|``::

    e <= f_A (d_perp + d_axial |n|) / (Z - t_z)

which for an offset perpendicular to A's axis (t_z = 0) is the paper's eq. 3,
``epsilon = f_A d / Z``, with equality when f_x = f_y.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: OpenCV camera frame from OpenGL camera frame (x right, y up, z backward): flip y and z.
T_CV_FROM_GL: FloatArray = np.diag([1.0, -1.0, -1.0, 1.0])
T_CV_FROM_GL.setflags(write=False)


# --------------------------------------------------------------------------- rigid-body motion


def point_velocity_on_rigid_body(velocity_mps: ArrayLike, yaw_rate_rad_s: ArrayLike, lever_arm_m: ArrayLike,
                                 ) -> FloatArray:
    """Velocity (..., 3) m/s of a point of a body that moves with ``velocity_mps`` (..., 3) at its reference
    point and turns about z at ``yaw_rate_rad_s`` (...): ``v + omega z x r`` (the lever arm).

    ``lever_arm_m`` (..., 2) or (..., 3) is the point's offset from the reference point, in the frame of
    ``velocity_mps`` (only x and y matter for a turn about z): the radar's mounting position for the
    radar's own velocity (ego frame, or world frame rotated by the ego's yaw), a box's nearest point
    for a turning actor. Inputs broadcast; z of the velocity is unchanged.
    """
    v = np.asarray(velocity_mps, dtype=np.float64)
    w = np.asarray(yaw_rate_rad_s, dtype=np.float64)
    r = np.asarray(lever_arm_m, dtype=np.float64)
    shape = (*np.broadcast_shapes(v.shape[:-1], w.shape, r.shape[:-1]), 3)
    out = np.array(np.broadcast_to(v, shape), dtype=np.float64)
    out[..., 0] -= w * r[..., 1]
    out[..., 1] += w * r[..., 0]
    return out


# --------------------------------------------------------------------------- rigid transforms


def make_transform(R: ArrayLike, t: ArrayLike) -> FloatArray:
    """4x4 transform from a 3x3 rotation and a translation (3,), both float64."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64)
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def invert_transform(T: ArrayLike) -> FloatArray:
    """Inverse of a rigid 4x4 transform: ``T_b_from_a`` from ``T_a_from_b``."""
    T = np.asarray(T, dtype=np.float64)
    R = T[:3, :3]
    t = T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def transform_points(T_a_from_b: ArrayLike, points_b: ArrayLike) -> FloatArray:
    """Apply ``T_a_from_b`` to points (N, 3) float64 in frame b; returns (N, 3) in frame a."""
    T = np.asarray(T_a_from_b, dtype=np.float64)
    p = np.asarray(points_b, dtype=np.float64).reshape(-1, 3)
    return p @ T[:3, :3].T + T[:3, 3]


def rotation_x(angle_rad: float) -> FloatArray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_y(angle_rad: float) -> FloatArray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_z(angle_rad: float) -> FloatArray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_from_rpy(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Rotation R = Rz(yaw) Ry(pitch) Rx(roll) (intrinsic z-y'-x'', ISO 8855 angles)."""
    return rotation_z(yaw_rad) @ rotation_y(pitch_rad) @ rotation_x(roll_rad)


def pose_2d(x_m: ArrayLike, y_m: ArrayLike, yaw_rad: ArrayLike, z_m: ArrayLike = 0.0) -> FloatArray:
    """Transforms (N, 4, 4) ``T_world_from_body`` for planar poses, yaw about world z."""
    x, y, z, yaw = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=np.float64))
                                         for a in (x_m, y_m, z_m, yaw_rad)))
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.zeros((x.shape[0], 4, 4))
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 2, 2] = T[:, 3, 3] = 1.0
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = x, y, z
    return T


#: The OpenCV camera frame (x right, y down, z forward) from the ego/radar frame
#: (x forward, y left, z up) for a camera looking straight ahead: a pure axis permutation.
R_CV_FROM_ISO: FloatArray = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
R_CV_FROM_ISO.setflags(write=False)


# --------------------------------------------------------------------------- OpenCV <-> OpenGL


def opengl_pose_from_opencv(T_world_from_cam_cv: ArrayLike) -> FloatArray:
    """Camera pose for pyrender (OpenGL axes) from the pose of the OpenCV camera frame."""
    return np.asarray(T_world_from_cam_cv, dtype=np.float64) @ T_CV_FROM_GL


def opencv_pose_from_opengl(T_world_from_cam_gl: ArrayLike) -> FloatArray:
    """Inverse of :func:`opengl_pose_from_opencv` (T_CV_FROM_GL is its own inverse)."""
    return np.asarray(T_world_from_cam_gl, dtype=np.float64) @ T_CV_FROM_GL


def points_opengl_from_opencv(points_cv: ArrayLike) -> FloatArray:
    """Points (N, 3) from the OpenCV camera frame into the OpenGL camera frame."""
    return transform_points(T_CV_FROM_GL, points_cv)


def points_opencv_from_opengl(points_gl: ArrayLike) -> FloatArray:
    """Points (N, 3) from the OpenGL camera frame into the OpenCV camera frame."""
    return transform_points(T_CV_FROM_GL, points_gl)


# --------------------------------------------------------------------------- pinhole camera


def intrinsic_matrix(fx_px: float, fy_px: float, cx_px: float, cy_px: float) -> FloatArray:
    """3x3 pinhole matrix K (no skew)."""
    return np.array([[fx_px, 0.0, cx_px], [0.0, fy_px, cy_px], [0.0, 0.0, 1.0]])


def project_points(K: ArrayLike, points_cam: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Pinhole projection of points (N, 3), metres, OpenCV camera frame.

    Returns ``(uv_px (N, 2), depth_m (N,))``; depth is z along the optical axis. Points
    with depth <= 0 get NaN pixel coordinates (they are behind the camera).
    """
    K = np.asarray(K, dtype=np.float64)
    p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        n = p[:, :2] / z[:, None]
    uv = n @ K[:2, :2].T + K[:2, 2]
    uv[z <= 0] = np.nan
    return uv, z.copy()


def back_project(K: ArrayLike, uv_px: ArrayLike, depth_m: ArrayLike) -> FloatArray:
    """Points (N, 3), OpenCV camera frame, at depth ``depth_m`` (N,) along the axis behind ``uv_px``."""
    K = np.asarray(K, dtype=np.float64)
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    z = np.broadcast_to(np.asarray(depth_m, dtype=np.float64), (uv.shape[0],))
    n = (uv - K[:2, 2]) @ np.linalg.inv(K[:2, :2]).T
    return np.column_stack([n * z[:, None], z])


def projection_matrix(K: ArrayLike, T_cam_from_x: ArrayLike) -> FloatArray:
    """3x4 projective matrix ``P = K [R | t]`` taking homogeneous points of frame x to pixels."""
    return np.asarray(K, dtype=np.float64) @ np.asarray(T_cam_from_x, dtype=np.float64)[:3, :]


# --------------------------------------------------------------------------- camera-to-camera transfer


def transfer_homography(K_A: ArrayLike, R_AB: ArrayLike, K_B: ArrayLike) -> FloatArray:
    """``H_AB = K_A R_AB K_B^-1`` (paper eq. 2): B's pixels to A's, assuming coincident centres."""
    return np.asarray(K_A, dtype=np.float64) @ np.asarray(R_AB, dtype=np.float64) @ np.linalg.inv(
        np.asarray(K_B, dtype=np.float64))


def apply_homography(H: ArrayLike, uv_px: ArrayLike) -> FloatArray:
    """Map pixel points (N, 2) through a 3x3 homography with w = 1 (paper eq. 1)."""
    H = np.asarray(H, dtype=np.float64)
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    x = uv @ H[:, :2].T + H[:, 2]
    return x[:, :2] / x[:, 2:3]


def box_corners(boxes_xyxy_px: ArrayLike) -> FloatArray:
    """Corners (N, 4, 2) of boxes (N, 4) in the order (x1,y1), (x2,y1), (x2,y2), (x1,y2)."""
    b = np.asarray(boxes_xyxy_px, dtype=np.float64).reshape(-1, 4)
    return np.stack([b[:, [0, 1]], b[:, [2, 1]], b[:, [2, 3]], b[:, [0, 3]]], axis=1)


def transfer_boxes(H: ArrayLike, boxes_xyxy_px: ArrayLike) -> FloatArray:
    """Boxes (N, 4) from B's image into A's: the box around the four transferred corners."""
    corners = box_corners(boxes_xyxy_px)
    n = corners.shape[0]
    mapped = apply_homography(H, corners.reshape(-1, 2)).reshape(n, 4, 2)
    return np.concatenate([mapped.min(axis=1), mapped.max(axis=1)], axis=1)


def transfer_error_bound_px(f_A_px: ArrayLike, d_m: ArrayLike, Z_m: ArrayLike) -> FloatArray:
    """The paper's eq. 3, ``epsilon = f_A d / Z`` (pixels), for an offset perpendicular to A's axis.

    The derivation: let B's centre sit at t in A's frame and let a point sit at P_A in A,
    depth Z = P_A,z. The transfer assumes the ray through B's pixel leaves A's centre,
    i.e. it projects Q = P_A - t (R_AB maps directions exactly). With t_z = 0, Q has the
    same depth Z and the pixel shift is ``F t_xy / Z``, whose length is at most
    ``max(f_x, f_y) |t| / Z`` and exactly ``f |t| / Z`` when f_x = f_y = f, for any R_AB.
    """
    return np.asarray(f_A_px, dtype=np.float64) * np.asarray(d_m, dtype=np.float64) / np.asarray(
        Z_m, dtype=np.float64)


def transfer_error_bound_general_px(f_A_px: float, t_AB_m: ArrayLike, Z_m: ArrayLike,
                                    n_A: ArrayLike) -> FloatArray:
    """Exact bound on the transfer error when B's centre is at ``t_AB_m`` (3,) in A's frame.

    ``Z_m`` (N,) is the point's depth in A and ``n_A`` (N, 2) its normalised coordinates
    (X/Z, Y/Z) in A. With Q = P_A - t as in :func:`transfer_error_bound_px`::

        n_A - Q_xy / Q_z = (t_xy - t_z n_A) / (Z - t_z)

    so the error is ``|F (t_xy - t_z n_A)| / (Z - t_z)`` and, by the triangle inequality,

        e <= f_A (|t_xy| + |t_z| |n_A|) / (Z - t_z),   f_A = max(f_x, f_y), Z > t_z,

    with equality when f_x = f_y and t_xy points against t_z n_A. For t_z = 0 this is
    eq. 3. Returns (N,) pixels.
    """
    t = np.asarray(t_AB_m, dtype=np.float64)
    Z = np.asarray(Z_m, dtype=np.float64)
    n = np.asarray(n_A, dtype=np.float64).reshape(-1, 2)
    d_perp = np.hypot(t[0], t[1])
    return f_A_px * (d_perp + abs(t[2]) * np.linalg.norm(n, axis=1)) / (Z - t[2])
