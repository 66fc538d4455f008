"""Geometry: round trips and the camera-to-camera transfer against exact projection (paper eq. 1-3)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rvd import geometry as g

finite = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)
angle = st.floats(-np.pi, np.pi, allow_nan=False)
small_angle = st.floats(-0.05, 0.05, allow_nan=False)  # radians: a few degrees of mounting error


@st.composite
def rigid_transforms(draw: st.DrawFn) -> np.ndarray:
    R = g.rotation_from_rpy(draw(angle), draw(st.floats(-1.5, 1.5)), draw(angle))
    return g.make_transform(R, [draw(finite), draw(finite), draw(finite)])


@st.composite
def intrinsics(draw: st.DrawFn) -> np.ndarray:
    fx = draw(st.floats(100.0, 5000.0))
    fy = draw(st.floats(100.0, 5000.0))
    return g.intrinsic_matrix(fx, fy, draw(st.floats(0.0, 2000.0)), draw(st.floats(0.0, 2000.0)))


points = st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=20).map(np.array)


@given(rigid_transforms(), points)
def test_transform_then_inverse_is_identity(T: np.ndarray, p: np.ndarray) -> None:
    back = g.transform_points(g.invert_transform(T), g.transform_points(T, p))
    np.testing.assert_allclose(back, p, atol=1e-9)


@given(rigid_transforms(), rigid_transforms(), points)
def test_transforms_chain_by_name(T_a_from_b: np.ndarray, T_b_from_c: np.ndarray, p_c: np.ndarray) -> None:
    T_a_from_c = T_a_from_b @ T_b_from_c
    np.testing.assert_allclose(g.transform_points(T_a_from_c, p_c),
                               g.transform_points(T_a_from_b, g.transform_points(T_b_from_c, p_c)), atol=1e-9)


@given(intrinsics(), st.lists(st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(0.5, 200)),
                              min_size=1, max_size=20).map(np.array))
def test_project_then_back_project_at_known_depth(K: np.ndarray, p: np.ndarray) -> None:
    uv, depth = g.project_points(K, p)
    np.testing.assert_allclose(depth, p[:, 2])
    np.testing.assert_allclose(g.back_project(K, uv, depth), p, rtol=1e-9, atol=1e-9)


@given(rigid_transforms(), points)
def test_opencv_opengl_round_trip(T_world_from_cam: np.ndarray, p: np.ndarray) -> None:
    np.testing.assert_allclose(g.points_opencv_from_opengl(g.points_opengl_from_opencv(p)), p)
    np.testing.assert_allclose(g.opencv_pose_from_opengl(g.opengl_pose_from_opencv(T_world_from_cam)),
                               T_world_from_cam)


def test_opengl_camera_looks_down_its_negative_z() -> None:
    # A point straight ahead of an OpenCV camera (z forward) is at -z in OpenGL, above it is +y.
    p_gl = g.points_opengl_from_opencv(np.array([[0.0, -1.0, 10.0]]))  # 1 m up (OpenCV y down)
    np.testing.assert_allclose(p_gl, [[0.0, 1.0, -10.0]])


def test_points_behind_the_camera_do_not_project() -> None:
    uv, depth = g.project_points(g.intrinsic_matrix(500, 500, 320, 240), [[0, 0, -5.0], [0, 0, 5.0]])
    assert np.isnan(uv[0]).all() and np.allclose(uv[1], [320, 240])
    assert depth.tolist() == [-5.0, 5.0]


def test_ego_to_camera_axes() -> None:
    # Forward in ISO 8855 (x) is the optical axis (z) in OpenCV; left (y) is -x; up (z) is -y.
    np.testing.assert_allclose(g.R_CV_FROM_ISO @ [1, 0, 0], [0, 0, 1])
    np.testing.assert_allclose(g.R_CV_FROM_ISO @ [0, 1, 0], [-1, 0, 0])
    np.testing.assert_allclose(g.R_CV_FROM_ISO @ [0, 0, 1], [0, -1, 0])


# --------------------------------------------------------------------------- the transfer


def _two_cameras(draw: st.DrawFn, axial: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """K_A, K_B, R_AB and t (B's centre in A's frame)."""
    K_A = draw(intrinsics())
    K_B = draw(intrinsics())
    R_AB = g.rotation_from_rpy(draw(small_angle), draw(small_angle), draw(small_angle))
    d = draw(st.floats(0.001, 0.5))
    phi = draw(angle)
    t = np.array([d * np.cos(phi), d * np.sin(phi), 0.0])
    if axial:
        t[2] = draw(st.floats(-0.5, 0.5))
    return K_A, K_B, R_AB, t


@st.composite
def perpendicular_setups(draw: st.DrawFn) -> tuple:
    K_A, K_B, R_AB, t = _two_cameras(draw, axial=False)
    Z = draw(st.floats(1.0, 300.0))
    n = np.array([draw(st.floats(-1.0, 1.0)), draw(st.floats(-1.0, 1.0))])
    return K_A, K_B, R_AB, t, Z, n


@st.composite
def axial_setups(draw: st.DrawFn) -> tuple:
    K_A, K_B, R_AB, t = _two_cameras(draw, axial=True)
    Z = draw(st.floats(1.0, 300.0))
    n = np.array([draw(st.floats(-1.0, 1.0)), draw(st.floats(-1.0, 1.0))])
    return K_A, K_B, R_AB, t, Z, n


def _transfer_error(K_A: np.ndarray, K_B: np.ndarray, R_AB: np.ndarray, t: np.ndarray, Z: float,
                    n: np.ndarray) -> float:
    """Project a point through both real cameras, transfer B's pixel into A, compare with A's pixel."""
    P_A = np.array([[n[0] * Z, n[1] * Z, Z]])
    T_A_from_B = g.make_transform(R_AB, t)
    P_B = g.transform_points(g.invert_transform(T_A_from_B), P_A)
    uv_A, _ = g.project_points(K_A, P_A)
    uv_B, _ = g.project_points(K_B, P_B)
    uv_A_transferred = g.apply_homography(g.transfer_homography(K_A, R_AB, K_B), uv_B)
    return float(np.linalg.norm(uv_A_transferred - uv_A))


@settings(max_examples=300)
@given(perpendicular_setups())
def test_transfer_error_is_bounded_by_f_d_over_z(setup: tuple) -> None:
    K_A, K_B, R_AB, t, Z, n = setup
    err = _transfer_error(K_A, K_B, R_AB, t, Z, n)
    bound = float(g.transfer_error_bound_px(max(K_A[0, 0], K_A[1, 1]), np.linalg.norm(t), Z))
    assert err <= bound * (1 + 1e-6) + 1e-6


@settings(max_examples=100)
@given(perpendicular_setups())
def test_transfer_error_equals_bound_when_fx_equals_fy(setup: tuple) -> None:
    K_A, K_B, _, t, Z, n = setup
    K_A = g.intrinsic_matrix(K_A[0, 0], K_A[0, 0], K_A[0, 2], K_A[1, 2])
    err = _transfer_error(K_A, K_B, np.eye(3), t, Z, n)
    bound = float(g.transfer_error_bound_px(K_A[0, 0], np.linalg.norm(t), Z))
    np.testing.assert_allclose(err, bound, rtol=1e-6, atol=1e-7)


@settings(max_examples=300)
@given(axial_setups())
def test_transfer_error_with_axial_offset_is_bounded_exactly(setup: tuple) -> None:
    K_A, K_B, R_AB, t, Z, n = setup
    err = _transfer_error(K_A, K_B, R_AB, t, Z, n)
    bound = float(g.transfer_error_bound_general_px(max(K_A[0, 0], K_A[1, 1]), t, [Z], n[None])[0])
    assert err <= bound * (1 + 1e-6) + 1e-6


def test_axial_bound_is_attained_when_offsets_align() -> None:
    # fx = fy and t_xy pointing against t_z * n: the triangle inequality is an equality.
    K = g.intrinsic_matrix(800, 800, 640, 480)
    n = np.array([0.3, 0.0])
    t = np.array([-0.02, 0.0, 0.1])  # t_xy = -0.02 x, t_z n = +0.03 x: opposite directions
    err = _transfer_error(K, K, np.eye(3), t, 15.0, n)
    bound = float(g.transfer_error_bound_general_px(800, t, [15.0], n[None])[0])
    np.testing.assert_allclose(err, bound, rtol=1e-9)


def test_paper_case_is_one_pixel() -> None:
    # Paper III-B: f_A = 625 px, d = 0.032 m, Z = 20 m gives epsilon = 1 px.
    assert float(g.transfer_error_bound_px(625.0, 0.032, 20.0)) == 1.0


def test_box_transfers_as_box_around_transferred_corners() -> None:
    K_A = g.intrinsic_matrix(625, 625, 640, 480)
    K_B = g.intrinsic_matrix(2187.5, 2187.5, 640, 480)
    R = g.rotation_from_rpy(0.0, 0.0, 0.02)
    H = g.transfer_homography(K_A, R, K_B)
    box_B = np.array([[600.0, 400.0, 700.0, 500.0]])
    corners_A = g.apply_homography(H, g.box_corners(box_B)[0])
    expected = np.concatenate([corners_A.min(axis=0), corners_A.max(axis=0)])
    np.testing.assert_allclose(g.transfer_boxes(H, box_B)[0], expected)
    # With R = I the transfer is a pure scaling about the principal points by f_A / f_B.
    box_A = g.transfer_boxes(g.transfer_homography(K_A, np.eye(3), K_B), box_B)[0]
    s = 625 / 2187.5
    np.testing.assert_allclose(box_A, [640 + (600 - 640) * s, 480 + (400 - 480) * s,
                                       640 + (700 - 640) * s, 480 + (500 - 480) * s])


@given(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), angle, st.floats(-1.0, 1.0))
def test_pose_2d_places_body_origin_and_heading(x: float, y: float, yaw: float, z: float) -> None:
    T = g.pose_2d(x, y, yaw, z)[0]
    np.testing.assert_allclose(g.transform_points(T, [[0, 0, 0]])[0], [x, y, z], atol=1e-9)
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [np.cos(yaw), np.sin(yaw), 0], atol=1e-12)
