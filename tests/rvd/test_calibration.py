"""The rig: JSON round trip, the default rig after the paper, the joint region."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rvd import geometry as g
from rvd.calibration import CameraCalibration, CameraIntrinsics, ImageSize, matrix4, rig_from_json, rig_to_json
from rvd.errors import DataError
from sensors.rig import RigConfig, build_rig


def test_rig_json_round_trip() -> None:
    rig = build_rig(RigConfig(stereo=True, scale=0.5))
    back = rig_from_json(rig_to_json(rig))
    assert back == rig
    np.testing.assert_allclose(back.H_AB, rig.H_AB)


def test_corrupt_rig_json_names_the_source_and_field() -> None:
    data = json.loads(rig_to_json(build_rig()))
    del data["camera_b"]["intrinsics"]
    with pytest.raises(DataError, match=r"calibration.json: missing field 'intrinsics'"):
        rig_from_json(json.dumps(data), source="calibration.json")
    with pytest.raises(DataError, match="not valid JSON"):
        rig_from_json("{", source="calibration.json")


def test_non_rigid_extrinsics_are_rejected() -> None:
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(ValueError, match="T_ego_from_sensor: rotation part"):
        CameraCalibration("c", ImageSize(10, 10), CameraIntrinsics(5, 5, 5, 5), matrix4(T))


def test_default_rig_follows_the_paper() -> None:
    rig = build_rig()
    a, b = rig.camera_a, rig.camera_b
    assert (a.image_size.width_px, a.image_size.height_px) == (1280, 960)
    assert a.intrinsics.fx_px == 625.0
    assert 3.0 <= b.intrinsics.fx_px / a.intrinsics.fx_px <= 4.0
    assert rig.baseline_AB_m == pytest.approx(0.032)
    # B sits beside A: the offset is perpendicular to A's optical axis (paper eq. 3 applies as is).
    t = rig.T_camA_from_camB[:3, 3]
    assert abs(t[2]) < 1e-12 and abs(t[1]) < 1e-12
    # A small, known rotation.
    angle = np.degrees(np.arccos((np.trace(rig.R_AB) - 1) / 2))
    assert 0.05 < angle < 1.0
    # Both cameras look forward: the optical axis is the ego's x axis.
    np.testing.assert_allclose(a.T_ego_from_sensor_array[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-12)


def test_long_camera_field_of_view_lies_inside_the_wide_one() -> None:
    rig = build_rig()
    poly = rig.joint_region_polygon()
    W, H = rig.camera_a.image_size.width_px, rig.camera_a.image_size.height_px
    # Unclipped: B's outline through H_AB stays strictly inside A's image.
    corners = np.array([[0, 0], [1280, 0], [1280, 960], [0, 960]], dtype=float)
    raw = g.apply_homography(rig.H_AB, corners)
    assert (raw[:, 0] > 0).all() and (raw[:, 0] < W).all() and (raw[:, 1] > 0).all() and (raw[:, 1] < H).all()
    np.testing.assert_allclose(poly, raw)
    # Its size is B's image scaled by f_A / f_B, around A's centre (up to the small rotation).
    box = rig.joint_region_box()
    s = 625 / rig.camera_b.intrinsics.fx_px
    assert box[2] - box[0] == pytest.approx(1280 * s, rel=0.02)
    assert box[3] - box[1] == pytest.approx(960 * s, rel=0.02)
    assert abs((box[0] + box[2]) / 2 - 640) < 10 and abs((box[1] + box[3]) / 2 - 480) < 10


def test_joint_region_box_is_seen_by_b() -> None:
    rig = build_rig()
    box = rig.joint_region_box()
    inv = np.linalg.inv(rig.H_AB)
    pts_b = g.apply_homography(inv, g.box_corners(box[None])[0])
    assert (pts_b >= -1e-6).all() and (pts_b[:, 0] <= 1280 + 1e-6).all() and (pts_b[:, 1] <= 960 + 1e-6).all()


def test_scaling_the_rig_scales_intrinsics_and_keeps_geometry() -> None:
    full, quarter = build_rig(), build_rig(RigConfig(scale=0.25))
    assert quarter.camera_a.image_size == ImageSize(320, 240)
    assert quarter.camera_a.intrinsics.fx_px == pytest.approx(625 / 4)
    np.testing.assert_allclose(quarter.joint_region_box(), full.joint_region_box() / 4)
    np.testing.assert_allclose(quarter.R_AB, full.R_AB)
    assert (quarter.crop_top_px, quarter.bonnet_rows_px) == (56, 56)


def test_projection_through_the_rig_matches_geometry() -> None:
    # A point 20 m ahead on the ego's axis, at camera height, lands at A's principal point.
    rig = build_rig()
    p_ego = np.array([[0.8 + 20.0, 0.0, 1.45]])
    uv, depth = g.project_points(rig.camera_a.K, g.transform_points(rig.camera_a.T_sensor_from_ego, p_ego))
    np.testing.assert_allclose(uv[0], [640, 480], atol=1e-9)
    assert depth[0] == pytest.approx(20.0)
