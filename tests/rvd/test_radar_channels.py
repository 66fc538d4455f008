"""Radar targets as image channels (paper III-C): projection, circles, ego-motion subtraction."""

from __future__ import annotations

import numpy as np
import pytest

from rvd.labelling.crop import Crop
from rvd.labelling.radar_channels import (
    RadarChannelSettings,
    compensate_range_rate,
    decode_range_rate,
    draw_circles,
    encode_range,
    encode_range_rate,
    radar_channels,
)
from sensors.rig import RigConfig, build_rig

RIG = build_rig(RigConfig())
CROP = Crop.for_rig(RIG)


def _expected_pixel(range_m, az, height_m=0.5):
    """By hand for the default rig: radar at (2.3, 0, 0.5) ego, camera A at (0.8, 0, 1.45) looking
    straight ahead (f 625, centre 640, 480); then crop 224 rows off the top and halve."""
    x = 2.3 + range_m * np.cos(az)
    y = range_m * np.sin(az)
    zc = x - 0.8  # depth
    u = 625 * (-y) / zc + 640
    v = 625 * (1.45 - height_m) / zc + 480
    return u / 2, (v - 224) / 2


@pytest.mark.parametrize(("range_m", "az"), [(30.0, 0.05), (80.0, -0.1), (12.0, 0.3)])
def test_circle_lands_on_projected_pixel(range_m, az):
    s = RadarChannelSettings(circle_radius_px=3.0)
    img = radar_channels(RIG, [range_m], [az], [0.0], CROP.transform, s)
    assert img.shape == (256, 640, 2) and img.dtype == np.uint8
    u, v = _expected_pixel(range_m, az)
    assert img[int(v), int(u), 0] == encode_range([range_m], s.range_max_m)[0]
    rows, cols = np.nonzero(img[..., 0])
    assert abs((cols + 0.5).mean() - u) < 0.25 and abs((rows + 0.5).mean() - v) < 0.25
    assert abs(rows.size - np.pi * 9) < 8  # a filled disc of radius 3
    assert np.all(img[..., 1][img[..., 0] == 0] == 127)  # no target: range rate 0


def test_nearer_target_wins_where_circles_overlap():
    uv = np.array([[20.0, 10.0], [22.0, 10.0], [24.0, 10.0]])
    ranges = np.array([50.0, 20.0, 80.0])
    values = np.array([[1, 1], [2, 2], [3, 3]], np.uint8)
    img = draw_circles(uv, ranges, values, 40, 20, 3.0, background=(0, 127))
    assert img[10, 21, 0] == 2  # covered by all three: the 20 m one wins
    assert img[10, 17, 0] == 1  # only the first
    assert img[10, 26, 0] == 3  # only the third (and the second, 4.5 px away, is outside r = 3)
    # order does not matter
    perm = [2, 0, 1]
    img2 = draw_circles(uv[perm], ranges[perm], values[perm], 40, 20, 3.0, background=(0, 127))
    np.testing.assert_array_equal(img, img2)


def test_circle_at_border_is_clipped():
    img = draw_circles([[0.2, 0.2]], [10.0], [[9, 9]], 10, 10, 2.0, background=(0, 127))
    assert img[0, 0, 0] == 9 and img[..., 0].sum() > 0
    empty = draw_circles([[-30.0, 5.0], [np.nan, 1.0]], [10.0, 5.0], [[9, 9], [8, 8]], 10, 10, 2.0, (0, 127))
    assert not empty[..., 0].any()


def _radar_velocity(v, yaw_rate):
    # radar at (2.3, 0) in the ego frame, axes aligned with the ego: v + w z x r
    return np.array([v[0] - yaw_rate * 0.0, v[1] + yaw_rate * 2.3, 0.0])


def test_stationary_target_reads_127_after_ego_motion_subtraction():
    """A target standing still shows only the ego's motion; subtracting it leaves 0 m/s = 127."""
    v_ego = np.array([20.0, 0.5, 0.0])
    yaw_rate = 0.1
    az = np.array([0.3, -0.2, 0.0])
    u = np.column_stack([np.cos(az), np.sin(az), np.zeros(3)])
    measured = -(u @ _radar_velocity(v_ego, yaw_rate))  # range shrinks as we drive at it
    # two estimates: the one at 1.00 s is nearest to the scan at 1.02 s
    ego_t = np.array([0, 1_000_000_000, 2_000_000_000])
    ego_v = np.array([[5.0, 0, 0], v_ego, [30.0, 0, 0]])
    ego_w = np.array([0.0, yaw_rate, -0.2])
    scan_t = np.full(3, 1_020_000_000)
    rr = compensate_range_rate(RIG, az, measured, scan_t, ego_t, ego_v, ego_w)
    np.testing.assert_allclose(rr, 0.0, atol=1e-9)
    img = radar_channels(RIG, [40.0], [0.05], rr[:1], CROP.transform, RadarChannelSettings())
    assert np.all(img[..., 1][img[..., 0] > 0] == 127)


def test_target_moving_with_ego_reads_its_ground_speed():
    """A car driving exactly like the ego measures range rate 0; after subtraction it reads the
    ego's (and its own) speed along the line of sight, not 127: moving things stand out."""
    v_ego = np.array([25.0, 0.0, 0.0])
    rr = compensate_range_rate(RIG, [0.0], [0.0], [0], [0], [v_ego], [0.0])
    np.testing.assert_allclose(rr, [25.0])
    s = RadarChannelSettings(range_rate_max_mps=40.0)
    img = radar_channels(RIG, [40.0], [0.0], rr, CROP.transform, s)
    value = img[..., 1][img[..., 0] > 0]
    assert np.all(value == 127 + round(25 * 127 / 40))
    assert abs(decode_range_rate(value[0], 40.0) - 25.0) < 0.2


def test_encodings():
    np.testing.assert_array_equal(encode_range_rate([0.0, 40.0, -40.0, 100.0], 40.0), [127, 254, 0, 255])
    np.testing.assert_array_equal(encode_range([0.0, 100.0, 200.0, 500.0], 200.0), [1, 128, 255, 255])


def test_target_behind_camera_is_dropped():
    img = radar_channels(RIG, [30.0], [np.pi], [0.0], CROP.transform, RadarChannelSettings())
    assert not img[..., 0].any()
