"""The look (issue 29): presets, their draws, the camera effects' closed forms, sun shadows, and truth that
no look moves. Effects are checked on arrays (no GL); the renderer on the small synthetic road of
test_render.py (rig scale 0.25)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rvd import geometry
from rvd.errors import ConfigError
from rvd.typed_config import from_dict
from sensors.render import effects
from sensors.render.config import CameraSettings
from sensors.render.look import (
    NEUTRAL_WHITE_K,
    PRESETS,
    LookSettings,
    draw_look,
    white_balance_gains,
)
from sensors.rig import RigConfig, build_rig
from sim.state import CLASS_INDEX
from tests.sensors.test_render import CAR, CAR_SIZE, road_world, state_of

# --------------------------------------------------------------------------- settings and draws


def test_plain_is_the_default_and_draws_nothing():
    look = draw_look(LookSettings(), np.random.default_rng(0))
    assert look.is_plain and not look.has_gains
    assert look.colour_matrix is None and look.sun_rgb is None
    assert draw_look(LookSettings(preset="plain"), np.random.default_rng(7)).is_plain


def test_presets_draw_within_their_ranges_and_keys_override_them():
    for preset in PRESETS:
        settings = LookSettings(preset=preset)
        for seed in range(20):
            look = draw_look(settings, np.random.default_rng(seed))
            lo, hi = settings.value("exposure_ev")
            assert lo <= look.exposure_ev <= hi
            lo, hi = settings.value("jpeg_quality")
            assert lo <= look.jpeg_quality <= hi
            assert (look.colour_matrix is not None) == (preset == "randomised")
        assert draw_look(settings, np.random.default_rng(3)) == draw_look(settings, np.random.default_rng(3))
    varied = draw_look(LookSettings(preset="varied", shadows=False, jpeg_quality=(0, 0)), np.random.default_rng(1))
    assert not varied.shadows and varied.jpeg_quality == 0 and varied.auto_exposure
    assert not draw_look(LookSettings(preset="varied"), np.random.default_rng(1)).is_plain


def test_bad_look_keys_are_refused_naming_the_key():
    with pytest.raises(ConfigError, match=r"s\.toml: look\.preset: must be one of"):
        from_dict(_Holder, {"look": {"preset": "noir"}}, file="s.toml")
    with pytest.raises(ConfigError, match=r"look\.exposure_ev.*above the upper end"):
        from_dict(_Holder, {"look": {"exposure_ev": [1.0, -1.0]}}, file="s.toml")
    with pytest.raises(ConfigError, match=r"look\.vignetting"):
        from_dict(_Holder, {"look": {"vignetting": [0.0, 9.0]}}, file="s.toml")
    with pytest.raises(ConfigError, match=r"look\.jpeg_quality"):
        from_dict(_Holder, {"look": {"jpeg_quality": [0, 90]}}, file="s.toml")


@__import__("dataclasses").dataclass(frozen=True)
class _Holder:
    look: LookSettings | None = None


def test_a_scenario_takes_a_look_table_and_overrides_of_it(tmp_path):
    from harness.scenario import load_scenario

    assert load_scenario("ci-tiny").look is None
    sc = load_scenario("ci-tiny", {"look.preset": "randomised", "look.jpeg_quality": [90, 90]})
    assert sc.look == LookSettings(preset="randomised", jpeg_quality=(90, 90))
    assert sc.to_dict()["look"] == {"preset": "randomised", "jpeg_quality": [90, 90]}


# --------------------------------------------------------------------------- effects, closed forms


def test_white_balance_is_neutral_at_6500_k_luma_neutral_and_blue_below():
    np.testing.assert_allclose(white_balance_gains(NEUTRAL_WHITE_K), 1.0, atol=1e-12)
    for kelvin in (3000.0, 5000.0, 9000.0, 14000.0):
        g = np.array(white_balance_gains(kelvin))
        assert np.dot([0.2126, 0.7152, 0.0722], g) == pytest.approx(1.0)
        assert (g[2] > g[0]) == (kelvin < NEUTRAL_WHITE_K)


def test_vignetting_follows_the_cos4_law_of_the_field_angle():
    K = np.array([[400.0, 0, 320], [0, 400.0, 240], [0, 0, 1]])
    for k in (0.0, 1.0, 2.5):
        g = effects.vignetting_gain(K, 640, 480, k)
        for u, v in ((320, 240), (0, 0), (639, 100), (50, 470)):
            theta = np.arctan(np.hypot((u + 0.5 - 320) / 400.0, (v + 0.5 - 240) / 400.0))
            assert g[v, u] == pytest.approx(np.cos(theta) ** (4 * k), rel=1e-5)
    # On an image, in the 8-bit domain: the linearised ratio corner / centre is the same law.
    flat = np.full((480, 640, 3), 200, np.uint8)
    out = effects.apply_gains(flat, effects.gain_map(K, 640, 480, 0.0, (1.0, 1.0, 1.0), 1.0))
    theta = np.arctan(np.hypot(319.5 / 400.0, 239.5 / 400.0))
    measured = (out[0, 0, 1] / 200.0) ** effects.GAMMA
    assert measured == pytest.approx(np.cos(theta) ** 4, abs=0.01)
    assert out[240, 320, 1] == 200


def test_exposure_is_a_power_of_two_in_linear_light():
    flat = np.full((8, 8, 3), 100, np.uint8)
    gains = effects.gain_map(np.diag([1e6, 1e6, 1.0]), 8, 8, 1.0, (1.0, 1.0, 1.0), 0.0)
    out = effects.apply_gains(flat, gains)
    assert ((out[0, 0, 0] / 255.0) ** 2.2) / ((100 / 255.0) ** 2.2) == pytest.approx(2.0, rel=0.02)
    assert effects.auto_exposure_gain(0.06, 0.24, (0.25, 4.0)) == pytest.approx(4.0)
    assert effects.auto_exposure_gain(0.48, 0.24, (0.25, 4.0)) == pytest.approx(0.5)
    assert effects.auto_exposure_gain(0.0, 0.24, (0.25, 4.0)) == pytest.approx(4.0)


def test_jpeg_round_trip_is_lossy_and_near_lossless_at_100():
    # A colour gradient with grey noise (4:2:0 chroma would blur independent per-channel noise at any quality).
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:64, 0:96]
    base = np.stack([60 + xx, 80 + yy, 140 - xx / 2], axis=-1)
    img = np.clip(base + rng.normal(0, 12, (64, 96, 1)), 0, 255).astype(np.uint8)
    low, high = effects.jpeg_round_trip(img, 30), effects.jpeg_round_trip(img, 100)
    err_low = np.abs(low.astype(int) - img).mean()
    err_high = np.abs(high.astype(int) - img).mean()
    assert err_high < err_low and err_high < 3.0 and err_low > 5.0


def test_a_shadow_falls_away_from_the_sun_as_long_as_the_sun_is_low():
    h, length, width = 1.5, 4.0, 2.0
    corners = np.array([[x, y, z] for x in (-length / 2, length / 2) for y in (-width / 2, width / 2) for z in (0, h)])
    for elevation_deg, azimuth_deg in ((30.0, 90.0), (50.0, 200.0), (15.0, -30.0)):
        e, a = np.deg2rad(elevation_deg), np.deg2rad(azimuth_deg)
        sun = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        outline = effects.shadow_outline_world(corners, np.array([10.0, 5.0, 0.2, 0.3]), sun)
        assert np.allclose(outline[:, 2], 0.2)
        rel = outline[:, :2] - [10.0, 5.0]
        towards_sun = rel @ sun[:2] / np.linalg.norm(sun[:2])
        # The far edge lies h / tan(e) beyond the footprint's, on the side away from the sun.
        c, s = np.cos(0.3), np.sin(0.3)
        foot = np.array([[c * x - s * y, s * x + c * y] for x in (-length / 2, length / 2) for y in (-width / 2,
                                                                                                      width / 2)])
        foot_far = (foot @ sun[:2] / np.linalg.norm(sun[:2])).min()
        assert towards_sun.min() == pytest.approx(foot_far - h / np.tan(e), abs=1e-4)
        assert towards_sun.max() == pytest.approx((foot @ sun[:2] / np.linalg.norm(sun[:2])).max(), abs=1e-4)
    assert effects.shadow_outline_world(corners, np.zeros(4), np.array([1.0, 0.0, 0.01])) is None


def test_the_shadow_mask_is_the_projected_outline():
    K = np.array([[200.0, 0, 160], [0, 200.0, 120], [0, 0, 1]])
    T = np.eye(4)  # camera = world here; a square 10 m ahead, facing the camera
    square = np.array([[-1.0, -1.0, 10.0], [1.0, -1.0, 10.0], [1.0, 1.0, 10.0], [-1.0, 1.0, 10.0]])
    mask = effects.shadow_mask([square], T, K, 320, 240, 0.5)
    # 2 m at 10 m and f = 200 px: 40 x 40 px from (140, 100) to (180, 140).
    assert mask.sum() == pytest.approx(1600, rel=0.06)
    ys, xs = np.nonzero(mask)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (140, 179, 100, 139)
    behind = square * [1, 1, -1]
    assert effects.shadow_mask([behind], T, K, 320, 240, 0.5).sum() == 0
    straddling = np.array([[-1.0, 1.0, -5.0], [1.0, 1.0, -5.0], [1.0, 1.0, 20.0], [-1.0, 1.0, 20.0]])
    part = effects.shadow_mask([straddling], T, K, 320, 240, 0.5)
    assert part.sum() > 0 and np.nonzero(part)[0].min() >= 120 + 200 * 1.0 / 20.0 - 1


# --------------------------------------------------------------------------- the renderer under a look


@pytest.fixture(scope="module")
def rig():
    return build_rig(RigConfig(scale=0.25))


SUNNY = CameraSettings(sun_elevation_deg=(30.0, 30.0), sun_azimuth_deg=(90.0, 90.0), haze_visibility_m=(3000.0, 3000.0))
SCENE = state_of([(1, CAR, (20.0, 0.0, 0.0), CAR_SIZE), (2, CLASS_INDEX["truck"], (45.0, 3.6, 0.0), (12.0, 2.5, 3.8)),
                  (3, CAR, (80.0, -3.6, 0.1), CAR_SIZE), (4, CLASS_INDEX["pedestrian"], (30.0, 7.0, 1.0),
                                                          (0.3, 0.5, 1.75))])


def _render(rig, look, settings=SUNNY, seed=5, camera="camera_a", state=SCENE):
    from sensors.render.renderer import CameraRenderer

    with CameraRenderer(rig, road_world(), settings, seed=seed, look=look) as r:
        return r.render(camera, state), r


def test_plain_look_renders_exactly_what_no_look_does(rig):
    none, _ = _render(rig, None)
    plain, plain_renderer = _render(rig, LookSettings(preset="plain"))
    assert plain_renderer.look.is_plain
    assert np.array_equal(none.rgb, plain.rgb)
    assert np.array_equal(none.truth.contrast, plain.truth.contrast)


@pytest.mark.parametrize("preset", ["varied", "randomised"])
def test_no_look_moves_a_truth_box_and_each_box_lies_in_its_projected_3d_box(rig, preset):
    """Everything but the body shapes and the lens (surfaces, light, weather, camera effects) leaves every box
    where it was (a distorting lens moves the boxes with the pixels: tests/sensors/test_distortion.py)."""
    plain, _ = _render(rig, None)
    frame, _ = _render(rig, LookSettings(preset=preset, bodies="classic", lens_distortion=(0.0, 0.0),
                                        lens_k2=(0.0, 0.0), lens_tangential=(0.0, 0.0)))
    assert not np.array_equal(frame.rgb, plain.rgb)
    a, b = plain.truth, frame.truth
    assert np.array_equal(a.actor_ids, b.actor_ids) and len(a.actor_ids) >= 3
    assert np.array_equal(a.boxes_xyxy_px, b.boxes_xyxy_px)
    assert np.array_equal(a.visible_px, b.visible_px) and np.array_equal(a.visibility, b.visibility)
    K = rig.camera("camera_a").K
    for box, corners in zip(b.boxes_xyxy_px, b.box3d_corners_cam_m, strict=True):
        uv, _ = geometry.project_points(K, corners)
        assert box[0] >= uv[:, 0].min() - 1 and box[2] <= uv[:, 0].max() + 1
        assert box[1] >= uv[:, 1].min() - 1 and box[3] <= uv[:, 1].max() + 1
    # The same look, seed and state: the same bytes.
    again, _ = _render(rig, LookSettings(preset=preset, bodies="classic", lens_distortion=(0.0, 0.0),
                                        lens_k2=(0.0, 0.0), lens_tangential=(0.0, 0.0)))
    assert np.array_equal(again.rgb, frame.rgb)


def test_a_rendered_car_sits_on_its_shadow_on_the_side_away_from_the_sun(rig):
    # Sun from world +y (azimuth 90 deg), 30 deg up: a car 20 m ahead of the camera casts its shadow
    # towards -y, about h / tan(30 deg) = 2.6 m beyond its right side.
    state = state_of([(1, CAR, (20.0, 0.0, 0.0), CAR_SIZE)])
    lit, _ = _render(rig, LookSettings(shadows=True), settings=CLEAN_SUNNY, state=state)
    flat, r = _render(rig, None, settings=CLEAN_SUNNY, state=state)
    darker = (lit.rgb.astype(int) - flat.rgb).sum(axis=2) < 0
    assert darker.sum() > 20
    assert np.array_equal(lit.truth.boxes_xyxy_px, flat.truth.boxes_xyxy_px)
    # Back-project the darkened pixels onto the ground (z = 0).
    cam = rig.camera("camera_a")
    T_world_from_cam = cam.T_ego_from_sensor_array
    v, u = np.nonzero(darker)
    rays = np.linalg.solve(cam.K, np.stack([u + 0.5, v + 0.5, np.ones_like(u, dtype=float)]))
    rays_w = T_world_from_cam[:3, :3] @ rays
    origin = T_world_from_cam[:3, 3]
    t = -origin[2] / rays_w[2]
    ground = origin[:, None] + t * rays_w
    half_w = CAR_SIZE[1] / 2
    assert ground[1].max() < half_w + 0.05  # never on the sun's side of the car
    assert ground[1].min() == pytest.approx(-half_w - CAR_SIZE[2] / np.tan(np.deg2rad(30.0)), abs=0.35)
    assert 20.0 - CAR_SIZE[0] / 2 - 0.3 < ground[0].min() and ground[0].max() < 20.0 + CAR_SIZE[0] / 2 + 0.3
    # In shadow the ground keeps only its ambient light.
    factor = effects.shadow_darkening(r.conditions.ambient, r.conditions.sun_intensity, (1.0, 0.98, 0.94), 0.5)
    ratio = lit.rgb[darker].astype(float) / np.maximum(flat.rgb[darker], 1)
    np.testing.assert_allclose(np.median(ratio, axis=0), factor, atol=0.03)


CLEAN_SUNNY = CameraSettings(sun_elevation_deg=(30.0, 30.0), sun_azimuth_deg=(90.0, 90.0), noise_sigma=(0.0, 0.0),
                             blur_sigma_px=0.0, haze_visibility_m=(1e6, 1e6))


def test_random_paint_changes_colours_not_shapes(rig):
    _, fleet = _render(rig, None)
    _, random = _render(rig, LookSettings(paint="random"))
    a, b = fleet.actor_trimesh(1), random.actor_trimesh(1)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert not np.array_equal(a.visual.face_colors, b.visual.face_colors)


# --------------------------------------------------------------------------- the contrast estimator on small objects


def test_small_objects_contrast_is_unbiased_under_noise_and_within_koschmieders_bound(rig):
    """Issue 29 item 6: a car 4-16 px in camera B against the sky, 40 frames of noise (sigma 3.5) against the
    noise-free frame: the mean estimate within 10 % of the noise-free value; and the noise-free value never
    above what Koschmieder's law leaves of the near car's contrast (blur and partly covered pixels only lower
    a small object's contrast)."""
    from sensors.render.renderer import CameraRenderer

    base = {"blur_sigma_px": 0.5, "haze_visibility_m": (2000.0, 2000.0), "sun_elevation_deg": (40.0, 40.0),
            "sun_azimuth_deg": (200.0, 200.0)}
    world = road_world(2000.0, with_objects=False)
    clean = CameraRenderer(rig, world, CameraSettings(noise_sigma=(0.0, 0.0), **base), seed=3)
    noisy = CameraRenderer(rig, world, CameraSettings(noise_sigma=(3.5, 3.5), **base), seed=3)
    try:
        def car_at(x: float, t_ns: int = 0):
            return state_of([(1, CAR, (x, 0.0, 0.0), CAR_SIZE)], t_ns=t_ns)

        near = clean.render("camera_b", car_at(150.0)).truth
        c0 = near.contrast[0] / np.exp(-3.912 * 150.0 / 2000.0)  # the car's contrast with no haze
        sizes = []
        for x in (250.0, 300.0, 400.0):
            truth = clean.render("camera_b", car_at(x)).truth
            px, c_clean = int(truth.visible_px[0]), float(truth.contrast[0])
            sizes.append(px)
            estimates = [noisy.render("camera_b", car_at(x, k * 33_000_000)).truth.contrast[0] for k in range(40)]
            assert np.mean(estimates) == pytest.approx(c_clean, rel=0.10), (x, px)
            assert c_clean <= 1.02 * c0 * np.exp(-3.912 * x / 2000.0), (x, px)
        assert min(sizes) >= 4 and max(sizes) <= 16
    finally:
        clean.close()
        noisy.close()


def test_the_contrast_estimator_on_synthetic_small_objects():
    """object_contrast on a uniform object of 4-16 px on a uniform background, blurred, noise of 1.5-3.5 DN:
    the mean over 120 noise draws is within 10 % of the noise-free value wherever the signal is at least
    1.5 sigma_L (the perceivability rule's noise limit for 4 px); below it, sqrt and the clamp at 0 bias it low
    (measured: -16 % at 4 px, contrast 0.05 on luma 0.3, sigma 3.5)."""
    import cv2

    from sensors.render.truth import luma_noise_sigma, object_contrast

    rng = np.random.default_rng(0)
    for side in ((2, 2), (2, 4), (3, 3), (4, 4)):
        for contrast in (0.1, 0.2, 0.5, -0.3):
            for sigma in (1.5, 2.5, 3.5):
                bg = 0.3 * 255
                img = np.full((48, 48, 3), bg, np.float32)
                img[20:20 + side[0], 20:20 + side[1]] = bg * (1 + contrast)
                slots = np.full((48, 48), 2, np.int32)
                slots[20:20 + side[0], 20:20 + side[1]] = 1
                img = np.clip(np.round(cv2.GaussianBlur(img, (0, 0), 0.5)), 0, 255)
                box = np.array([[20, 20, 20 + side[1], 20 + side[0]]])

                def estimate(noise: np.ndarray, s: float, img: np.ndarray = img, slots: np.ndarray = slots,
                             box: np.ndarray = box) -> float:
                    frame = np.clip(img + noise, 0, 255).astype(np.uint8)
                    return float(object_contrast(frame, slots, np.array([1]), box, 1, 0.5, s)[0][0])

                free = estimate(np.zeros_like(img), 0.0)
                signal = abs(free * 0.3)
                if signal < 1.5 * luma_noise_sigma(sigma):
                    continue
                noisy = [estimate(np.round(sigma * rng.standard_normal(img.shape)), sigma) for _ in range(120)]
                assert np.mean(noisy) == pytest.approx(free, rel=0.10), (side, contrast, sigma)


# --------------------------------------------------------------------------- dusk, night and lamps


def test_twilight_falls_from_day_to_moonlight_and_the_sun_reddens():
    from sensors.render import lighting

    levels = [lighting.twilight_scale(e) for e in (30.0, 10.0, 5.0, 0.0, -3.0, -6.0, -9.0, -12.0, -18.0)]
    assert levels[0] == levels[1] == 1.0
    assert all(a >= b for a, b in itertools.pairwise(levels))
    assert levels[3] == pytest.approx(0.05)
    assert levels[5] * lighting.REFERENCE_LUX == pytest.approx(7.5, rel=0.05)  # end of civil twilight: a few lux
    assert levels[-1] * lighting.REFERENCE_LUX == pytest.approx(0.1)  # moonlight
    assert lighting.sun_scale(-1.0) == 0.0 and lighting.sun_scale(5.0) == 0.5 and lighting.sun_scale(40.0) == 1.0
    low, high = lighting.sun_colour(1.0), lighting.sun_colour(40.0)
    assert low[2] / low[0] < 0.5 * high[2] / high[0]


def test_a_street_lamp_lights_the_ground_by_the_inverse_square_law():
    from sensors.render import lighting

    lamps = lighting.street_lamps(np.array([[0.0, 0.0, 0.0, 0.0]]), np.array([[0.25, 0.25, 8.2]]))
    below = lighting.illuminance(lamps, np.array([[0.0, 0.0, 0.0]]), np.array([False]))
    # Straight below, 8 m down: E = I / d^2, per channel times the lamp's colour.
    np.testing.assert_allclose(below[0], lighting.STREET_LAMP_CD / 64.0 * lamps.rgb[0], rtol=1e-6)
    aside = lighting.illuminance(lamps, np.array([[8.0, 0.0, 0.0]]), np.array([False]))[0, 1]
    # 45 deg off: cos 45 / (2 d^2) times the beam's share there.
    beam = np.cos(np.pi / 4) ** (np.log(0.5) / np.log(np.cos(np.deg2rad(lighting.STREET_LAMP_HALF_ANGLE_DEG))))
    assert aside == pytest.approx(lighting.STREET_LAMP_CD * beam * np.cos(np.pi / 4) / 128.0 * lamps.rgb[0, 1])


def test_brake_lamps_and_indicators_follow_the_traffic():
    from sensors.render import lighting

    ids = np.array([1, 2, 3])
    pose = np.zeros((3, 4))
    now = np.array([[20.0, 0, 0], [25.0, 0, 0], [20.0, 1.0, 0]])
    before = np.array([[20.0, 0, 0], [25.5, 0, 0], [20.0, 1.0, 0]])
    flags = lighting.vehicle_signals(ids, pose, now, ids, before, 0.25, t_ns=0)
    assert flags[0] == 0 and flags[1] == lighting.BRAKE  # 2 m/s^2 of braking
    assert flags[2] == lighting.LEFT  # moving left at 1 m/s, the blinker on at t = 0
    off = lighting.vehicle_signals(ids, pose, now, ids, before, 0.25, t_ns=400_000_000)  # 1.5 Hz: off at 0.4 s
    assert off[2] == 0 and off[1] == lighting.BRAKE
    positions, radiance, _, facing = lighting.vehicle_lamps(np.array([CAR]), np.array([[10.0, 0.0, 0.0, 0.0]]),
                                                           np.array([CAR_SIZE]), np.array([lighting.BRAKE]), False)
    assert len(positions) == 2 and np.all(positions[:, 0] < 10.0 - CAR_SIZE[0] / 2)  # both at the rear
    assert np.all(facing[:, 0] < 0) and np.all(radiance[:, 0] > radiance[:, 1])  # facing back, red


NIGHT = {"solar_elevation_deg": (-12.0, -12.0), "auto_exposure": True}


def test_at_night_an_unlit_car_is_not_perceivable_and_a_lit_one_is(rig):
    state = state_of([(1, CAR, (30.0, 0.0, 0.0), CAR_SIZE)])
    day, _ = _render(rig, None, state=state)
    dark, renderer = _render(rig, LookSettings(lamps=False, **NIGHT), state=state)
    lit, _ = _render(rig, LookSettings(lamps=True, **NIGHT), state=state)
    assert renderer.look.solar_elevation_deg == -12.0 and renderer._lit is not None
    assert day.truth.perceivable.tolist() == [True]
    assert dark.truth.perceivable.tolist() == [False]  # no sun, no lamps: a car on an unlit road
    assert lit.truth.perceivable.tolist() == [True]  # its tail lamps
    assert np.array_equal(day.truth.boxes_xyxy_px, dark.truth.boxes_xyxy_px)
    assert np.array_equal(day.truth.boxes_xyxy_px, lit.truth.boxes_xyxy_px)
    # The ego's low beams light the road ahead: the lower middle of the lit frame is brighter than the unlit one.
    h = lit.rgb.shape[0]
    assert lit.rgb[int(0.75 * h):, :, :].mean() > dark.rgb[int(0.75 * h):, :, :].mean() + 5


# --------------------------------------------------------------------------- rain


def test_rain_lowers_the_visibility_by_its_extinction_and_wets_the_road():
    from sensors.render import weather

    assert weather.rain_extinction_per_m(0.0) == 0.0
    assert 3.912 / weather.rain_extinction_per_m(10.0) == pytest.approx(3660.0, rel=0.01)
    assert 3.912 / weather.rain_extinction_per_m(50.0) == pytest.approx(1330.0, rel=0.02)
    assert weather.rain_overcast(1.0) < weather.rain_overcast(30.0) == 1.0
    # Wet asphalt: half the albedo, plus the sky by Fresnel's reflectance.
    linear = np.full((1, 2, 3), 0.04, np.float32)
    mask, is_paved = np.array([[True, True]]), np.array([[True, False]])
    weather.wet_ground(linear, mask, is_paved, np.full((1, 2), 0.2, np.float32), np.full((1, 2, 3), 0.5, np.float32))
    np.testing.assert_allclose(linear[0, 0], 0.8 * 0.5 * 0.04 + 0.2 * 0.5, rtol=1e-6)
    np.testing.assert_allclose(linear[0, 1], 0.8 * 0.04, rtol=1e-6)


def test_paved_is_what_lies_above_the_terrain_seen_from_a_moving_tilted_camera():
    """A camera 1.4 m up, pitched down 3 deg and turned 20 deg, over a road (z = 0 for |y| < 5.4 m) and the
    terrain 0.15 m below it: each pixel's depth by ray casting; paved is exactly the pixels that hit the road."""
    from sensors.render import weather

    h, w = 96, 128
    K = np.array([[100.0, 0, 64.0], [0, 100.0, 48.0], [0, 0, 1]])
    yaw, pitch = np.deg2rad(20.0), np.deg2rad(3.0)
    fwd = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)])
    left = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    down = np.cross(fwd, left)  # camera +y (image down) = forward x left
    T = np.eye(4)
    T[:3, :3] = np.column_stack([-left, down, fwd])  # OpenCV: x right, y down, z forward
    T[:3, 3] = [12.0, -1.0, 1.4]
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([(u - 64.0) / 100.0, (v - 48.0) / 100.0, np.ones_like(u)], -1) @ T[:3, :3].T
    t_road = -1.4 / rays[..., 2]  # depth (the ray's camera z is 1) to the road's plane
    y_road = -1.0 + t_road * rays[..., 1]
    on_road = (rays[..., 2] < 0) & (np.abs(y_road) < 5.4)
    t_terrain = -(1.4 + 0.15) / rays[..., 2]
    depth = np.where(on_road, t_road, np.where(rays[..., 2] < 0, t_terrain, 0.0)).astype(np.float32)
    assert on_road.sum() > 1000 and (~on_road & (depth > 0)).sum() > 1000  # both in view
    assert np.array_equal(weather.paved(depth, K, T, -0.15), on_road)
    assert not weather.paved(depth, K, T, -0.15)[depth == 0].any()  # the sky


def test_in_rain_under_random_colours_and_textures_the_road_is_wet_and_the_fields_are_not(rig, monkeypatch):
    """The wet road is found by its height, not its colour: under the randomised look's random colours and
    textures every road pixel of the frame (the truth of the scene: its road polygon) mirrors the sky and no
    field pixel does."""
    from sensors.render import weather

    seen = {}
    wet = weather.wet_ground

    def spy(linear, ground, is_paved, fresnel, sky_mirror):
        seen.update(ground=ground.copy(), paved=is_paved.copy())
        return wet(linear, ground, is_paved, fresnel, sky_mirror)

    monkeypatch.setattr(weather, "wet_ground", spy)
    look = LookSettings(preset="randomised", rain_mm_h=(20.0, 20.0), lens_distortion=(0.0, 0.0), lens_k2=(0.0, 0.0),
                        lens_tangential=(0.0, 0.0), rolling_shutter_ms=(0.0, 0.0), exposure_time_ms=(0.0, 0.0))
    frame, renderer = _render(rig, look, state=state_of([]))
    assert renderer.look.colours == "random" and renderer.look.textures == "random"
    ground, paved = seen["ground"], seen["paved"]
    # Each ground pixel's world point from the frame's depth: on the road polygon (|y| < 5.4 m) or not.
    cam = renderer.rig.camera("camera_a")
    h, w = ground.shape
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    K = cam.K
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    T = cam.T_ego_from_sensor_array  # the ego at the world's origin, heading along x
    world_x = T[0, 3] + frame.depth_m * (rays @ T[0, :3])
    world_y = T[1, 3] + frame.depth_m * (rays @ T[1, :3])
    road = ground & (np.abs(world_y) < 5.4 - 0.05) & (world_x < 400.0 - 1.0)  # the road ends 400 m ahead
    fields = ground & ((np.abs(world_y) > 5.4 + 0.1) | (world_x > 400.0 + 1.0))  # the edge line: 7.5 cm out
    assert road.sum() > 5000 and fields.sum() > 5000
    assert paved[road].all() and not paved[fields].any()


def test_the_wet_mirror_follows_fresnel_from_grazing_to_straight_down(rig):
    from sensors.render import weather

    fresnel, t = weather.wet_mirror(rig.camera("camera_a"))
    h = fresnel.shape[0]
    assert fresnel[: h // 3].max() == 0.0  # the sky half reflects nothing
    column = fresnel[:, fresnel.shape[1] // 2]
    below = column[column > 0]
    assert below[0] > 0.3 and below[-1] < below[0]  # near the horizon grazing and bright, nearer the car less
    assert below.min() >= weather.WATER_R0
    assert t.shape == (*fresnel.shape, 1) and t.min() >= 0.0 and t.max() <= 1.0


def test_rain_streaks_grow_with_the_rate_and_are_the_same_for_the_same_key():
    from sensors.render import weather

    light = weather.rain_streaks(np.random.default_rng([1, 2]), 240, 320, 2.0, 1.0)
    heavy = weather.rain_streaks(np.random.default_rng([1, 2]), 240, 320, 40.0, 1.0)
    again = weather.rain_streaks(np.random.default_rng([1, 2]), 240, 320, 40.0, 1.0)
    assert np.array_equal(heavy, again)
    assert (heavy > 0.005).sum() > 5 * (light > 0.005).sum() > 0
    assert heavy.max() <= 0.10 + 1e-6
    assert not weather.rain_streaks(np.random.default_rng(0), 240, 320, 0.0, 1.0).any()


def test_in_rain_the_boxes_stay_and_a_far_car_loses_contrast(rig):
    state = state_of([(1, CAR, (20.0, 3.6, 0.0), CAR_SIZE), (3, CAR, (150.0, 0.0, 0.1), CAR_SIZE)])
    dry, _ = _render(rig, None, camera="camera_b", state=state)
    wet, renderer = _render(rig, LookSettings(rain_mm_h=(40.0, 40.0)), camera="camera_b", state=state)
    assert renderer.conditions.overcast == 1.0
    assert renderer.conditions.haze_visibility_m < 1500.0  # 40 mm/h on top of the 3 km haze
    assert np.array_equal(dry.truth.boxes_xyxy_px, wet.truth.boxes_xyxy_px)
    far = int(np.flatnonzero(dry.truth.actor_ids == 3)[0])
    assert wet.truth.contrast[far] < 0.8 * dry.truth.contrast[far]


# --------------------------------------------------------------------------- body styles


def test_every_body_style_fills_its_box_and_the_fleet_shares_hold():
    from sensors.render.meshes import BODY_STYLES, actor_mesh, body_style

    sizes = {"car": (4.6, 1.85, 1.6), "truck": (16.5, 2.5, 4.0), "bus": (12.5, 2.5, 3.4)}
    for name, styles in BODY_STYLES.items():
        for style, _ in styles:
            m = actor_mesh(CLASS_INDEX[name], np.array(sizes[name]), np.random.default_rng(1), style)
            ln, w, h = sizes[name]
            np.testing.assert_allclose(m.bounds, [[-ln / 2, -w / 2, 0], [ln / 2, w / 2, h]], atol=1e-9)
    with pytest.raises(ValueError, match="car has no body style 'coach'"):
        actor_mesh(CLASS_INDEX["car"], np.array(sizes["car"]), np.random.default_rng(1), "coach")
    rng = np.random.default_rng(0)
    drawn = [body_style("car", np.array(sizes["car"]), rng) for _ in range(4000)]
    for style, share in BODY_STYLES["car"]:
        assert drawn.count(style) / len(drawn) == pytest.approx(share, abs=0.03)
    short = {body_style("truck", np.array([9.0, 2.5, 3.5]), rng) for _ in range(200)}
    assert short == {"classic"}  # an articulated truck needs 12 m
    assert body_style("pedestrian", np.array([0.3, 0.5, 1.7]), rng) == "classic"


def test_varied_bodies_keep_each_box_inside_its_projected_3d_box(rig):
    frame, renderer = _render(rig, LookSettings(bodies="varied"))
    plain, _ = _render(rig, None)
    assert np.array_equal(frame.truth.actor_ids, plain.truth.actor_ids)
    K = rig.camera("camera_a").K
    for box, corners in zip(frame.truth.boxes_xyxy_px, frame.truth.box3d_corners_cam_m, strict=True):
        uv, _ = geometry.project_points(K, corners)
        assert box[0] >= uv[:, 0].min() - 1 and box[2] <= uv[:, 0].max() + 1
        assert box[1] >= uv[:, 1].min() - 1 and box[3] <= uv[:, 1].max() + 1
    assert renderer.look.bodies == "varied"
