"""Combining A's and B's detections (paper III-B): transfer, the overlap rule, cut boxes, threshold."""

from __future__ import annotations

import numpy as np
import pytest

from rvd import geometry
from rvd.labelling.combine import CameraDetections, CombineSettings, combine_detections, joint_overlap
from sensors.rig import RigConfig, build_rig

RIG = build_rig(RigConfig())


def _project_box(cam, corners_ego):
    uv, z = geometry.project_points(cam.K, geometry.transform_points(cam.T_sensor_from_ego, corners_ego))
    assert (z > 0).all()
    return np.concatenate([uv.min(0), uv.max(0)]), z.mean()


def _car_corners(x_m, y_m, length=4.5, width=1.8, height=1.5):
    dx, dy = length / 2, width / 2
    return np.array([[x_m + sx * dx, y_m + sy * dy, z] for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, height)])


def _det(boxes, classes=None, p_o=None, p_c=None):
    b = np.asarray(boxes, float).reshape(-1, 4)
    n = b.shape[0]
    return CameraDetections.from_arrays(b, classes if classes is not None else np.ones(n, int),
                                        p_o if p_o is not None else np.full(n, 0.9),
                                        p_c if p_c is not None else np.full(n, 0.9))


@pytest.mark.parametrize("x_m", [10.8, 20.8, 60.8])
def test_box_from_b_lands_on_truth_in_a(x_m):
    """B's detection of a car, transferred, lies on the car's box in A within f_A d / Z + noise."""
    rng = np.random.default_rng(3)
    corners = _car_corners(x_m, 0.4)
    box_a, z_a = _project_box(RIG.camera_a, corners)
    box_b, _ = _project_box(RIG.camera_b, corners)
    noise_b = 0.5  # px in B: the detector's box noise
    noisy_b = box_b + rng.normal(0, noise_b, 4)
    out = combine_detections(RIG, _det([]), _det([noisy_b]), CombineSettings())
    assert len(out) == 1 and out.sources.tolist() == ["B"]
    err = np.abs(out.boxes_xyxy_px[0] - box_a).max()
    d = RIG.baseline_AB_m
    # the nearest corner's depth bounds the parallax; B's noise shrinks by the focal ratio in A
    z_min = x_m - 2.25 - RIG.camera_a.centre_ego_m[0]
    # the box around the four transferred corners of a box turned by R_AB grows by about
    # size * angle(R_AB) (a tenth of a pixel here)
    angle = np.arccos(np.clip((np.trace(RIG.R_AB) - 1) / 2, -1, 1))
    turn = (box_a[2:] - box_a[:2]).max() * angle
    parallax = geometry.transfer_error_bound_px(625.0, d, z_min)
    assert err <= parallax + turn + 4 * noise_b / 3.5 + 0.05
    # and the parallax is really there: without noise the transfer misses by about f_A d / Z
    exact = combine_detections(RIG, _det([]), _det([box_b]), CombineSettings()).boxes_xyxy_px[0]
    shift = np.abs(exact[[0, 2]] - box_a[[0, 2]]).max()
    assert 0.5 * 625 * d / z_a < shift <= parallax + turn + 0.01


def test_overlap_by_hand():
    J = np.array([100.0, 100.0, 300.0, 200.0])  # area 20000
    boxes = np.array([
        [150, 120, 170, 140],  # inside: 400 / 400 = 1
        [90, 120, 110, 140],  # half in: 200 / 400 = 0.5
        [80, 120, 110, 140],  # a third in: 200 / 600
        [0, 0, 400, 300],  # contains J: 20000 / min(120000, 20000) = 1
        [300, 100, 320, 120],  # touches J's edge: 0
    ], float)
    np.testing.assert_allclose(joint_overlap(boxes, J), [1.0, 0.5, 1 / 3, 1.0, 0.0])


def test_border_rule_discards_a_boxes_mostly_in_joint_region():
    J = RIG.joint_region_box()
    x1, y1, _x2, y2 = J
    cy = (y1 + y2) / 2
    a_boxes = [
        [x1 + 50, cy - 10, x1 + 70, cy + 10],  # inside J: B's to label -> discarded
        [x1 - 6, cy - 10, x1 + 14, cy + 10],  # 70 % inside -> overlap 0.7 > 0.5 -> discarded
        [x1 - 10, cy - 10, x1 + 10, cy + 10],  # exactly half: 0.5 is not > tau -> kept
        [x1 - 15, cy - 10, x1 + 5, cy + 10],  # 25 % inside -> kept
        [10, 10, 40, 30],  # far outside -> kept
    ]
    out = combine_detections(RIG, _det(a_boxes), _det([]), CombineSettings(tau=0.5))
    np.testing.assert_allclose(out.boxes_xyxy_px, np.array(a_boxes[2:]))
    assert out.sources.tolist() == ["A", "A", "A"]
    loose = combine_detections(RIG, _det(a_boxes), _det([]), CombineSettings(tau=0.75))
    assert len(loose) == 4  # the 0.7 box is kept with tau 0.75


def test_b_box_cut_by_b_border_is_replaced_by_a_box():
    wb, hb = RIG.camera_b.image_size.width_px, RIG.camera_b.image_size.height_px
    cut_b = [0.0, hb / 2 - 40, 60.0, hb / 2 + 40]  # touches B's left edge
    whole_b = [wb / 2 - 50, hb / 2 - 30, wb / 2 + 50, hb / 2 + 30]
    t_cut = geometry.transfer_boxes(RIG.H_AB, np.array([cut_b]))[0]
    # A sees the whole object: a box covering the transferred cut box and reaching out of J
    a_box = [t_cut[0] - 5, t_cut[1] - 2, t_cut[2] + 1, t_cut[3] + 2]
    assert joint_overlap(np.array([a_box]), RIG.joint_region_box())[0] > 0.5  # eq. 4 alone would drop it
    out = combine_detections(RIG, _det([a_box]), _det([cut_b, whole_b]), CombineSettings())
    assert sorted(out.sources.tolist()) == ["A", "B"]
    np.testing.assert_allclose(out.boxes_xyxy_px[out.sources == "A"][0], a_box)
    # without a matching A box the cut B box is kept, clipped to the joint region
    out2 = combine_detections(RIG, _det([]), _det([cut_b]), CombineSettings())
    assert len(out2) == 1
    J = RIG.joint_region_box()
    b = out2.boxes_xyxy_px[0]
    assert b[0] >= J[0] - 1e-9 and b[2] <= J[2] + 1e-9
    # a class mismatch does not replace
    out3 = combine_detections(RIG, _det([a_box], classes=[2]), _det([cut_b]), CombineSettings())
    assert sorted(out3.sources.tolist()) == ["B"]


def test_score_threshold_on_product():
    a = _det([[10, 10, 40, 30], [50, 10, 80, 30]], p_o=[0.5, 0.9], p_c=[0.5, 0.5])  # scores 0.25, 0.45
    out = combine_detections(RIG, a, None, CombineSettings(score_threshold=0.3))
    np.testing.assert_allclose(out.scores, [0.45])
    np.testing.assert_allclose(out.boxes_xyxy_px, [[50, 10, 80, 30]])


def test_both_classes_kept():
    a = _det([[10, 10, 40, 30], [50, 10, 60, 40]], classes=[1, 2])
    out = combine_detections(RIG, a, _det([[600, 400, 700, 500]], classes=[2]), CombineSettings())
    assert sorted(out.class_id.tolist()) == [1, 2, 2]
