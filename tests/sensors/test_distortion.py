"""Lens distortion (issue 29): the coefficients in calibration.json, the renderer bending image, instance render
and depth together, and everything that projects (the B -> A transfer, the joint region, the radar's targets,
the exports) going through the same lenses. Small images (rig scale 0.25)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import types

import cv2
import numpy as np
import pytest

from rvd import boxes as bx
from rvd import geometry
from rvd.calibration import rig_from_json, rig_to_json
from rvd.errors import ConfigError, DataError
from rvd.labelling.combine import transfer_b_to_a
from rvd.labelling.radar_channels import project_targets
from sensors.render.look import PRESET_VALUES, LookSettings, draw_look, lens_rig, with_lens
from sensors.rig import RigConfig, build_rig
from sim.state import CLASS_INDEX
from tests.sensors.test_render import CAR, CAR_SIZE, CLEAN, road_world, state_of

BARREL = -0.08  # camera A's corner 21 % nearer the centre than a pinhole's: the randomised look's strongest


def _lensed(rig, k1_a=BARREL, k1_b=BARREL, **more):
    def lens(cam, k1):
        return dataclasses.replace(cam, intrinsics=dataclasses.replace(cam.intrinsics, k1=k1, **more))

    return dataclasses.replace(rig, camera_a=lens(rig.camera_a, k1_a), camera_b=lens(rig.camera_b, k1_b))


@pytest.fixture(scope="module")
def rig():
    return build_rig(RigConfig(scale=0.25))


def _grid(cam, n=41):
    w, h = cam.image_size.width_px, cam.image_size.height_px
    return np.stack(np.meshgrid(np.linspace(0, w, n), np.linspace(0, h, n)), -1).reshape(-1, 2)


def test_the_coefficients_round_trip_through_calibration_json_and_invert_over_the_image(rig, tmp_path):
    lensed = _lensed(rig, k1_a=-0.05, k1_b=-0.02, k2=0.004, p1=2e-4, p2=-1e-4)
    path = tmp_path / "calibration.json"
    path.write_text(rig_to_json(lensed) + "\n")
    intrinsics = json.loads(path.read_text())["camera_a"]["intrinsics"]
    assert intrinsics["k1"] == -0.05 and intrinsics["k2"] == 0.004 and intrinsics["p1"] == 2e-4
    back = rig_from_json(path.read_bytes(), source=str(path))
    assert back == lensed
    for cam in (back.camera_a, back.camera_b):
        image = _grid(cam)
        assert np.abs(cam.distort_px(cam.undistort_px(image)) - image).max() < 1e-3
        pinhole = cam.undistort_px(image)  # every ray the image sees, through the lens and back
        assert np.abs(cam.undistort_px(cam.distort_px(pinhole)) - pinhole).max() < 1e-3
    # The direction is OpenCV's: cv2.projectPoints with the same K and distCoeffs puts a ray where distort_px does.
    cam = back.camera_a
    rays = np.column_stack([cam.undistort_px(_grid(cam, 9)) @ np.linalg.inv(cam.K)[:2, :2].T
                            + np.linalg.inv(cam.K)[:2, 2], np.ones(81)])
    uv_cv, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), cam.K, cam.intrinsics.dist_coeffs)
    assert np.abs(uv_cv.reshape(-1, 2) - cam.project(rays)[0]).max() < 1e-6


def test_plain_calibration_json_is_byte_identical_and_readers_take_both(rig, tmp_path):
    plain = build_rig(RigConfig())
    text = rig_to_json(plain)
    # The SHA-256 of the default rig's calibration.json as written before lenses could distort.
    assert hashlib.sha256(text.encode()).hexdigest() == (
        "4d32fce36f8d36d7dee4e609ef2fe3d54378dc2e7af9ceb0c1354c3d9f88cb3a")
    assert set(json.loads(text)["camera_a"]["intrinsics"]) == {"fx_px", "fy_px", "cx_px", "cy_px"}
    assert rig_from_json(text) == plain and not rig_from_json(text).has_distortion
    # A plain look leaves the rig as it is (no lens_k1 in its meta either).
    assert lens_rig(plain, LookSettings(preset="plain"), 3) is plain and lens_rig(plain, None, 3) is plain
    assert "lens_k1" not in draw_look(LookSettings(), np.random.default_rng(0)).to_dict()


def test_malformed_or_folding_coefficients_are_refused_in_one_line(rig, tmp_path):
    data = json.loads(rig_to_json(_lensed(rig)))
    path = tmp_path / "calibration.json"
    for field, value, message in (("k1", -0.3, r"intrinsics\.k1: the radial distortion .* folds back"),
                                  ("k2", "x", r"intrinsics\.k2: expected a number"),
                                  ("k9", 0.1, r"intrinsics\.k9: not a field")):
        bad = json.loads(json.dumps(data))
        bad["camera_a"]["intrinsics"][field] = value
        path.write_text(json.dumps(bad))
        with pytest.raises(DataError, match=rf"^{path}: {message}") as info:
            rig_from_json(path.read_text(), source=str(path))
        assert "\n" not in str(info.value)
    from harness.scenario import load_scenario

    with pytest.raises(ConfigError, match=r"look\.lens_distortion: .*folds back"):
        load_scenario("ci-tiny", {"look.lens_distortion": [-0.3, -0.1]})


def test_the_presets_draw_each_camera_its_own_lens_within_their_ranges(rig):
    assert PRESET_VALUES["plain"]["lens_distortion"] == (0.0, 0.0)
    for preset in ("varied", "randomised"):
        settings = LookSettings(preset=preset)
        lo, hi = settings.value("lens_distortion")
        looks = [draw_look(settings, np.random.default_rng(s)) for s in range(10)]
        assert all(lo <= k1 <= hi for look in looks for k1 in look.lens_k1)
        assert len({look.lens_k1[0] for look in looks}) == 10 and looks[0].lens_k1[0] != looks[0].lens_k1[1]
        lensed = with_lens(rig, looks[0])
        assert (lensed.camera_a.intrinsics.k1, lensed.camera_b.intrinsics.k1) == looks[0].lens_k1[:2]
    # The lens's draws come last, k1 before k2, p1 and p2: every earlier draw keeps its value.
    zero = (0.0, 0.0, 0.0)
    drawn = draw_look(LookSettings(preset="varied"), np.random.default_rng(4))
    assert dataclasses.replace(drawn, lens_k2=zero, lens_p1=zero, lens_p2=zero) == draw_look(
        LookSettings(preset="varied", lens_k2=(0.0, 0.0), lens_tangential=(0.0, 0.0)), np.random.default_rng(4))
    assert dataclasses.replace(drawn, lens_k1=zero, lens_k2=zero, lens_p1=zero, lens_p2=zero) == draw_look(
        LookSettings(preset="varied", lens_distortion=(0.0, 0.0), lens_k2=(0.0, 0.0), lens_tangential=(0.0, 0.0)),
        np.random.default_rng(4))


def test_the_presets_draw_k2_and_the_tangential_terms_and_the_rig_records_them(rig, tmp_path):
    for preset in ("varied", "randomised"):
        settings = LookSettings(preset=preset)
        (k2_lo, k2_hi), (p_lo, p_hi) = settings.value("lens_k2"), settings.value("lens_tangential")
        assert k2_hi > k2_lo and p_hi > p_lo
        looks = [draw_look(settings, np.random.default_rng(s)) for s in range(10)]
        assert all(k2_lo <= k <= k2_hi for look in looks for k in look.lens_k2)
        assert all(p_lo <= p <= p_hi for look in looks for p in (*look.lens_p1, *look.lens_p2))
        assert len({look.lens_p1[0] for look in looks}) == 10 and looks[0].lens_p1[0] != looks[0].lens_p2[0]
        lensed = with_lens(rig, looks[0])
        for cam, lens in zip((lensed.camera_a, lensed.camera_b), looks[0].lenses, strict=False):
            i = cam.intrinsics
            assert (i.k1, i.k2, i.p1, i.p2, i.k3) == (lens["k1"], lens["k2"], lens["p1"], lens["p2"], 0.0)
        meta = looks[0].to_dict()
        assert meta["lens_k2"] == list(looks[0].lens_k2) and meta["lens_p2"] == list(looks[0].lens_p2)
        # calibration.json carries all four, and reading it back gives the same lenses.
        path = tmp_path / f"{preset}.json"
        path.write_text(rig_to_json(lensed) + "\n")
        assert rig_from_json(path.read_bytes(), source=str(path)) == lensed
        cam = lensed.camera_a
        image = _grid(cam)
        assert np.abs(cam.distort_px(cam.undistort_px(image)) - image).max() < 1e-3
    assert not any(k in draw_look(LookSettings(), np.random.default_rng(0)).to_dict()
                   for k in ("lens_k1", "lens_k2", "lens_p1", "lens_p2"))


def test_a_k2_that_folds_camera_a_with_k1_is_refused_at_the_scenario():
    from harness.scenario import load_scenario

    # k1 = -0.05 alone is a lens camera A can have; with k2 = -0.05 its radial map turns before A's corner.
    load_scenario("ci-tiny", {"look.lens_distortion": [-0.05, -0.05]})
    with pytest.raises(ConfigError, match=r"look\.lens_distortion: k1 -0\.05, k2 -0\.05 for camera_a: .*folds back"):
        load_scenario("ci-tiny", {"look.lens_distortion": [-0.05, -0.05], "look.lens_k2": [-0.05, 0.0]})


def _render_spy(rig, look, state, camera="camera_a"):
    """The frame, and the segmentation the image shows (the distorted one through a lens)."""
    from sensors.render.renderer import CameraRenderer

    with CameraRenderer(rig, road_world(with_objects=False), CLEAN, seed=3, look=look) as r:
        seen = {}
        truth = r._truth

        def spy(*args, **kwargs):
            seen["slots"] = args[8] if len(args) > 8 and args[8] is not None else args[4]
            return truth(*args, **kwargs)

        r._truth = spy
        return r.render(camera, state), seen["slots"], r.rig


def test_a_straight_3d_line_renders_curved_as_the_coefficients_bend_it(rig):
    # A long, tall bus side-on 9 m ahead: its roof's near edge, 6 m up, is a straight line across the image.
    state = state_of([(1, CLASS_INDEX["bus"], (9.0, 0.0, np.pi / 2), (30.0, 2.5, 6.0))])
    look = LookSettings(lens_distortion=(BARREL, BARREL))
    _, pin_slots, _ = _render_spy(rig, None, state)
    frame, slots, lensed = _render_spy(rig, look, state)
    cam = lensed.camera_a
    assert frame.rgb.shape == (240, 320, 3) and frame.depth_m.shape == (240, 320)
    # The edge in the ego frame: x = 9 - 1.25 m, z = 6 m, along y; its rows where each column sees it.
    ys = np.linspace(-15.0, 15.0, 3001)
    edge_cam = geometry.transform_points(cam.T_sensor_from_ego, np.column_stack([0 * ys + 7.75, ys, 0 * ys + 6.0]))
    pin_uv, _ = geometry.project_points(cam.K, edge_cam)
    lens_uv, _ = cam.project(edge_cam)
    cols = np.arange(8, 312)

    def first_rows(s):
        return np.array([np.argmax(s[:, u] == 1) for u in cols])

    def predicted(uv):
        order = np.argsort(uv[:, 0])
        v = np.interp(cols + 0.5, uv[order, 0], uv[order, 1])
        return np.ceil(v - 0.5)  # the first row whose centre lies below the edge

    pin, bent = first_rows(pin_slots), first_rows(slots)
    assert np.ptp(pin) <= 1 and np.abs(pin - predicted(pin_uv)).max() <= 1  # straight in a pinhole
    assert np.abs(bent - predicted(lens_uv)).max() <= 1  # bent as the coefficients say
    sag = bent[[0, -1]].mean() - bent[len(cols) // 2]
    assert sag >= 8 and abs(sag - (predicted(lens_uv)[[0, -1]].mean() - predicted(lens_uv)[len(cols) // 2])) <= 1


def test_a_cars_truth_box_is_its_distorted_pixels_box_where_the_lens_puts_the_pinhole_box(rig):
    state = state_of([(1, CAR, (10.0, 5.5, 0.3), CAR_SIZE), (2, CAR, (30.0, -3.6, 0.0), CAR_SIZE)])
    plain, _, _ = _render_spy(rig, None, state)
    frame, slots, lensed = _render_spy(rig, LookSettings(lens_distortion=(BARREL, BARREL)), state)
    t = frame.truth
    assert np.array_equal(t.actor_ids, plain.truth.actor_ids) and len(t) == 2
    for j, box in enumerate(t.boxes_xyxy_px):
        v, u = np.nonzero(slots == j + 1)  # the drawn actors' slots follow the state's order here
        assert np.array_equal(box, [u.min(), v.min(), u.max() + 1, v.max() + 1])
        assert t.visible_px[j] == len(u)
    moved = lensed.camera_a.distort_boxes(plain.truth.boxes_xyxy_px, samples_per_edge=9)
    assert np.abs(moved - t.boxes_xyxy_px).max() <= 1.5
    assert np.abs(plain.truth.boxes_xyxy_px - t.boxes_xyxy_px).max() >= 4  # the lens did move the near car
    assert np.allclose(t.visibility, plain.truth.visibility, atol=0.02) and np.all(t.truncation == 0)


def test_b_to_a_transfer_through_the_lenses_lands_on_as_truth_box(rig):
    state = state_of([(1, CAR, (16.0, 1.2, 0.0), CAR_SIZE), (2, CAR, (40.0, -1.5, 0.0), CAR_SIZE)])
    look = LookSettings(lens_distortion=(BARREL, BARREL))
    a, _, lensed = _render_spy(rig, look, state, "camera_a")
    b, _, _ = _render_spy(rig, look, state, "camera_b")
    assert lensed.has_distortion and np.array_equal(a.truth.actor_ids, b.truth.actor_ids)
    moved = transfer_b_to_a(lensed, b.truth.boxes_xyxy_px)
    iou = np.diag(bx.iou(moved, a.truth.boxes_xyxy_px))
    assert np.all(iou > 0.8), iou
    # The joint region is B's image outline through the lenses: the transferred boxes lie in it, B sees every
    # point of it (A's pixels taken back through A's lens, H_AB^-1 and B's lens) and it is tight (2 px more
    # on any side and B does not).
    joint = lensed.joint_region_box()
    assert bx.intersection(moved, joint[None]).ravel() == pytest.approx(bx.area(moved))

    def in_b(points_a):
        pin_b = geometry.apply_homography(np.linalg.inv(lensed.H_AB), lensed.camera_a.undistort_px(points_a))
        uv = lensed.camera_b.distort_px(pin_b)
        return (uv[:, 0] >= -1e-6) & (uv[:, 0] <= 320 + 1e-6) & (uv[:, 1] >= -1e-6) & (uv[:, 1] <= 240 + 1e-6)

    t = np.linspace(0.0, 1.0, 25)
    for grow in (0.0, 2.0):
        x1, y1, x2, y2 = joint + grow * np.array([-1, -1, 1, 1])
        outline = np.concatenate([np.column_stack([x1 + t * (x2 - x1), 0 * t + y1]),
                                  np.column_stack([x1 + t * (x2 - x1), 0 * t + y2]),
                                  np.column_stack([0 * t + x1, y1 + t * (y2 - y1)]),
                                  np.column_stack([0 * t + x2, y1 + t * (y2 - y1)])])
        assert in_b(outline).all() == (grow == 0.0)
    assert len(lensed.joint_region_polygon()) > 4


def test_radar_targets_project_to_the_distorted_pixel_of_the_target(rig):
    lensed = _lensed(rig)
    r, az = np.array([10.0, 25.0, 60.0, 8.0]), np.radians([0.0, 20.0, -10.0, 35.0])
    uv, depth = project_targets(lensed, r, az, 0.5)
    uv_pin, depth_pin = project_targets(rig, r, az, 0.5)
    assert np.array_equal(depth, depth_pin)
    assert np.allclose(uv, lensed.camera_a.distort_px(uv_pin))
    # The target's 3-D point through OpenCV's projection with A's coefficients.
    X_R = np.column_stack([r * np.cos(az), r * np.sin(az), 0 * r])
    X_ego = geometry.transform_points(rig.radar.T_ego_from_sensor_array, X_R)
    X_ego[:, 2] = 0.5
    X_cam = geometry.transform_points(rig.camera_a.T_sensor_from_ego, X_ego)
    cam = lensed.camera_a
    uv_cv, _ = cv2.projectPoints(X_cam, np.zeros(3), np.zeros(3), cam.K, cam.intrinsics.dist_coeffs)
    assert np.abs(uv_cv.reshape(-1, 2) - uv).max() < 1e-6
    assert np.abs(uv - uv_pin).max() > 2  # the lens moved the wide ones
    # Without distortion: the pinhole projection, to the bit.
    assert np.array_equal(uv_pin, geometry.project_points(rig.camera_a.K, X_cam)[0])


def test_kitti_calib_carries_the_coefficients_only_when_the_lens_distorts(rig):
    from harness.export.kitti import calib_text

    plain = calib_text(types.SimpleNamespace(rig=rig), 2.0, 56.0)
    assert "D2" not in plain and plain.count("\n") == 7
    text = calib_text(types.SimpleNamespace(rig=_lensed(rig)), 2.0, 56.0)
    assert text.startswith(plain) and text.splitlines()[-1] == f"D2: {BARREL!r} 0.0 0.0 0.0 0.0"


def test_cameras_of_different_canvas_sizes_keep_their_own_framebuffers_and_pixels(rig):
    """A lens grows each camera's canvas by its own margins, so A and B draw at different sizes in one context:
    each size keeps its framebuffers (pyrender alone made new ones at every change of size), and a camera's
    frame is the same whether the other camera drew in between or not."""
    from sensors.render.renderer import CameraRenderer

    lensed = _lensed(rig, k1_a=BARREL, k1_b=-0.02)
    state = state_of([(1, CLASS_INDEX["car"], (12.0, 0.5, 0.2), CAR_SIZE)])
    with CameraRenderer(lensed, road_world(with_objects=False), CLEAN, seed=3) as r:
        alone = r.render("camera_a", state).rgb
    with CameraRenderer(lensed, road_world(with_objects=False), CLEAN, seed=3) as r:
        inner = r._renderer._renderer
        sizes, framebuffers = set(), {}
        for camera in ("camera_a", "camera_b", "camera_a", "camera_b"):
            frame = r.render(camera, state)
            size = tuple(inner._main_fb_dims)
            sizes.add(size)
            assert framebuffers.setdefault(size, inner._main_fb) == inner._main_fb  # the same framebuffer again
            if camera == "camera_a":
                np.testing.assert_array_equal(frame.rgb, alone)
    assert len(sizes) == 2
