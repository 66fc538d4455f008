"""The camera renderer: geometry against the pinhole model, the A/B transfer, occlusion,
truncation, determinism (issue 4). Small images (rig scale 0.25) on a synthetic road."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rvd import geometry
from rvd.errors import ConfigError
from rvd.typed_config import from_dict
from sensors.render.config import CameraSettings
from sensors.render.meshes import actor_mesh, triangulate_polygon
from sensors.rig import RigConfig, build_rig
from sim.state import ACTOR_CLASSES, CLASS_INDEX, ROADSIDE_KINDS, LaneMarking, StaticWorld, WorldState

CAR = CLASS_INDEX["car"]
TRUCK = CLASS_INDEX["truck"]
CAR_SIZE = (4.5, 1.8, 1.5)
CLEAN = CameraSettings(noise_sigma=(0.0, 0.0), blur_sigma_px=0.0, haze_visibility_m=(1e6, 1e6))


def road_world(length_m: float = 400.0, with_objects: bool = True) -> StaticWorld:
    """A straight 3-lane road along world x, lanes 3.6 m, centre lane on y = 0."""
    w = 3 * 3.6
    road = np.array([[-50, -w / 2, 0], [length_m, -w / 2, 0], [length_m, w / 2, 0], [-50, w / 2, 0]], float)
    marks = [LaneMarking(np.array([[-50, y, 0], [length_m, y, 0]]), 0.15, abs(y) < 5)
             for y in (-w / 2, -w / 2 + 3.6, w / 2 - 3.6, w / 2)]
    kinds, pose, size = [], [], []
    if with_objects:
        for x in (30.0, 70.0, 120.0):  # trees beside the road, clear of the lanes
            kinds.append(ROADSIDE_KINDS.index("tree"))
            pose.append([x, w / 2 + 8.0, 0.0, 0.0])
            size.append([4.0, 4.0, 8.0])
        kinds.append(ROADSIDE_KINDS.index("sign"))
        pose.append([25.0, -(w / 2 + 2.0), 0.0, 0.0])
        size.append([0.12, 1.0, 2.8])
    return StaticWorld(road_polygons=[road], lane_markings=marks,
                       object_kinds=np.array(kinds, dtype=np.int64), object_pose=np.array(pose, float).reshape(-1, 4),
                       object_size_m=np.array(size, float).reshape(-1, 3), bounds_m=(-50.0, -20.0, length_m, 20.0))


def state_of(actors: list[tuple[int, int, tuple[float, float, float], tuple[float, float, float]]],
             t_ns: int = 0, ego_pose: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)) -> WorldState:
    """WorldState from (id, class, (x, y, yaw), (l, w, h)) tuples."""
    n = len(actors)
    return WorldState(
        t_ns=t_ns, actor_ids=np.array([a[0] for a in actors], dtype=np.int64),
        classes=np.array([a[1] for a in actors], dtype=np.int64),
        size_m=np.array([a[3] for a in actors], float).reshape(-1, 3),
        pose=np.array([[a[2][0], a[2][1], 0.0, a[2][2]] for a in actors], float).reshape(-1, 4),
        velocity_mps=np.zeros((n, 3)), yaw_rate_rad_s=np.zeros(n), ego_size_m=np.array([4.6, 1.85, 1.5]),
        ego_pose=np.array(ego_pose, float), ego_velocity_mps=np.zeros(3), ego_yaw_rate_rad_s=0.0)


@pytest.fixture(scope="module")
def rig():
    return build_rig(RigConfig(scale=0.25))


@pytest.fixture(scope="module")
def renderer(rig):
    from sensors.render.renderer import CameraRenderer

    r = CameraRenderer(rig, road_world(), CLEAN, seed=11)
    yield r
    r.close()


def T_cam_from_world(rig, name: str, ego_pose=(0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    x, y, z, yaw = ego_pose
    T_world_from_ego = geometry.pose_2d(x, y, yaw, z)[0]
    return geometry.invert_transform(T_world_from_ego @ rig.camera(name).T_ego_from_sensor_array)


def projected_mesh_rect(renderer, rig, name: str, actor_id: int, pose_xyyaw) -> np.ndarray:
    """Bounding rectangle (4,) of the actor mesh's projected vertices: where the pinhole says it is."""
    mesh = renderer.actor_trimesh(actor_id)
    x, y, yaw = pose_xyyaw
    world = geometry.transform_points(geometry.pose_2d(x, y, yaw)[0], mesh.vertices)
    uv, z = geometry.project_points(rig.camera(name).K, geometry.transform_points(T_cam_from_world(rig, name), world))
    assert np.all(z > 0)
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


def projected_box_rect(rig, name: str, pose_xyyaw, size) -> np.ndarray:
    from sensors.render.truth import box_corners_world

    x, y, yaw = pose_xyyaw
    corners = box_corners_world(np.array([[x, y, 0.0, yaw]]), np.array([size]))[0]
    uv, _ = geometry.project_points(rig.camera(name).K, geometry.transform_points(T_cam_from_world(rig, name),
                                                                                  corners))
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


# --------------------------------------------------------------------------- meshes and settings


def test_actor_meshes_fill_their_boxes_exactly():
    rng = np.random.default_rng(0)
    sizes = {"car": (4.4, 1.8, 1.5), "van": (5.2, 2.0, 2.3), "truck": (12.0, 2.5, 3.8), "bus": (12.0, 2.5, 3.2),
             "motorcycle": (2.1, 0.8, 1.4), "bicycle": (1.8, 0.6, 1.75), "pedestrian": (0.3, 0.5, 1.75)}
    for name, size in sizes.items():
        m = actor_mesh(CLASS_INDEX[name], np.array(size), rng)
        ln, w, h = size
        np.testing.assert_allclose(m.bounds, [[-ln / 2, -w / 2, 0.0], [ln / 2, w / 2, h]], atol=1e-9, err_msg=name)
        assert len(m.visual.face_colors) == len(m.faces)
    assert set(sizes) == set(ACTOR_CLASSES)


def test_car_paints_vary_with_the_seed_and_include_hard_colours():
    from sensors.render.meshes import paint

    rng = np.random.default_rng(5)
    paints = np.array([paint(rng) for _ in range(300)])
    grey = np.ptp(paints, axis=1) < 0.08  # achromatic: white, black, greys, silver
    assert 0.5 < grey.mean() < 0.9
    assert paints.max(axis=1).max() > 0.85 and paints.max(axis=1).min() < 0.1  # white and black both occur


def test_ear_clipping_covers_a_non_convex_polygon():
    poly = np.array([[0, 0], [10, 0], [10, 10], [6, 10], [6, 4], [4, 4], [4, 10], [0, 10]], float)  # a "U"
    tris = triangulate_polygon(poly)
    a, b, c = poly[tris[:, 0]], poly[tris[:, 1]], poly[tris[:, 2]]
    areas = 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    assert len(tris) == 6 and np.all(areas > 0)  # counter-clockwise: faces up
    assert np.isclose(areas.sum(), 100 - 12)


def test_camera_settings_validate_and_load_from_toml():
    with pytest.raises(ValueError, match=r"^min_visibility:"):
        CameraSettings(min_visibility=1.5)
    with pytest.raises(ValueError, match=r"^haze_visibility_m:"):
        CameraSettings(haze_visibility_m=(3000.0, 1000.0))
    s = from_dict(CameraSettings, {"min_visibility": 0.25, "noise_sigma": [0.0, 1.0]}, file="x.toml", prefix="cameras")
    assert s.min_visibility == 0.25 and s.noise_sigma == (0.0, 1.0)
    with pytest.raises(ConfigError, match=r"x.toml: cameras.haze_m: unknown key"):
        from_dict(CameraSettings, {"haze_m": 3.0}, file="x.toml", prefix="cameras")
    from harness.scenario import load_scenario

    assert load_scenario("ci-tiny").cameras == CameraSettings()


# --------------------------------------------------------------------------- geometry


def test_vehicles_appear_where_the_pinhole_projection_says(renderer, rig):
    """Truth boxes against the projected mesh and 3-D box; the colour image changes exactly there."""
    poses = [(20.8, 0.0, 0.0), (30.8, 3.6, 0.0), (45.0, -3.6, 0.3), (60.0, 1.2, -0.2), (25.0, -2.0, 1.2)]
    errors = []
    for k, pose in enumerate(poses):
        aid = 100 + k
        state = state_of([(aid, CAR, pose, CAR_SIZE)])
        frame = renderer.render("camera_a", state)
        i = frame.truth.index_of(aid)
        assert i is not None
        box = frame.truth.boxes_xyxy_px[i]
        mesh_rect = projected_mesh_rect(renderer, rig, "camera_a", aid, pose)
        np.testing.assert_allclose(box, mesh_rect, atol=1.0)
        errors.append(box - mesh_rect)
        np.testing.assert_allclose(box, projected_box_rect(rig, "camera_a", pose, CAR_SIZE), atol=2.0)
        assert frame.truth.visibility[i] == 1.0 and frame.truth.truncation[i] == 0.0
        # The colour image: where the car is drawn differs from the empty road, nowhere else.
        empty = renderer.render("camera_a", state_of([]))
        diff = np.abs(frame.rgb.astype(int) - empty.rgb.astype(int)).max(axis=2) > 0
        rows, cols = np.flatnonzero(diff.any(axis=1)), np.flatnonzero(diff.any(axis=0))
        colour_box = np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], float)
        np.testing.assert_allclose(colour_box, box, atol=1.0)
        # 3-D truth: centre in the camera frame and its range.
        centre = geometry.transform_points(T_cam_from_world(rig, "camera_a"), [[pose[0], pose[1], CAR_SIZE[2] / 2]])
        np.testing.assert_allclose(frame.truth.box3d_centre_cam_m[i], centre[0], atol=1e-9)
        assert np.isclose(frame.truth.range_m[i], np.linalg.norm(centre))
        assert np.isclose(frame.truth.box3d_yaw_rad[i], pose[2])
    # A half-pixel slip in the pixel-centre convention would move box centres by 0.5 px on average.
    e = np.array(errors)
    centre_shift = np.array([(e[:, 0] + e[:, 2]).mean() / 2, (e[:, 1] + e[:, 3]).mean() / 2])
    print("mean centre shift u, v (px):", centre_shift)
    assert np.all(np.abs(centre_shift) < 0.2)


def test_long_camera_sees_the_centre_magnified_and_transfers_into_A(renderer, rig):
    """B's box through H_AB lands on A's box within f_A d / Z plus pixelisation (paper eq. 3)."""
    f_a = rig.camera_a.intrinsics.f_max_px
    ratio = rig.camera_b.intrinsics.fx_px / rig.camera_a.intrinsics.fx_px
    for k, pose in enumerate([(20.8, 0.0, 0.0), (40.8, 1.5, 0.0), (80.8, -2.0, 0.0)]):
        aid = 200 + k
        state = state_of([(aid, CAR, pose, CAR_SIZE)])
        fa, fb = renderer.render("camera_a", state), renderer.render("camera_b", state)
        ia, ib = fa.truth.index_of(aid), fb.truth.index_of(aid)
        assert ia is not None and ib is not None
        box_a, box_b = fa.truth.boxes_xyxy_px[ia], fb.truth.boxes_xyxy_px[ib]
        width_a, width_b = box_a[2] - box_a[0], box_b[2] - box_b[0]
        assert abs(width_b / width_a - ratio) < 0.15 * ratio + 2.0 / width_a  # magnified 3.5x
        np.testing.assert_allclose(box_b, projected_mesh_rect(renderer, rig, "camera_b", aid, pose), atol=1.0)
        transferred = geometry.transfer_boxes(rig.H_AB, box_b[None])[0]
        Z = fa.truth.depth_m[ia]
        bound = geometry.transfer_error_bound_px(f_a, rig.baseline_AB_m, Z)
        assert np.all(np.abs(transferred - box_a) <= bound + 1.0 + 1.0 / ratio), (transferred, box_a)


def test_occlusion_gives_partial_visibility_and_hidden_actors_no_box(renderer):
    front = (1, CAR, (20.8, 0.0, 0.0), CAR_SIZE)
    behind = (2, CAR, (35.0, 1.1, 0.0), CAR_SIZE)  # half behind the first car
    truck = (3, TRUCK, (25.0, 3.6, 0.0), (12.0, 2.5, 3.8))
    hidden = (4, CAR, (60.0, 0.0, 0.0), CAR_SIZE)  # right behind the first car, smaller in the image
    frame = renderer.render("camera_a", state_of([front, behind, truck, hidden]))
    t = frame.truth
    assert t.index_of(4) is None
    i1, i2 = t.index_of(1), t.index_of(2)
    assert t.visibility[i1] == 1.0
    assert 0.15 < t.visibility[i2] < 0.9
    # Visibility is visible pixels over the pixels it covers alone.
    alone = renderer.render("camera_a", state_of([behind]))
    j = alone.truth.index_of(2)
    assert alone.truth.visibility[j] == 1.0
    assert np.isclose(t.visibility[i2], t.visible_px[i2] / alone.truth.visible_px[j], atol=1e-9)
    # The tight box covers only the visible part.
    assert t.boxes_xyxy_px[i2][0] >= alone.truth.boxes_xyxy_px[j][0]
    assert (t.boxes_xyxy_px[i2][2] - t.boxes_xyxy_px[i2][0]) < (alone.truth.boxes_xyxy_px[j][2]
                                                                 - alone.truth.boxes_xyxy_px[j][0])


def test_scaled_solo_viewport_counts_large_actors_closely(rig, renderer):
    """An occluded actor larger than the solo viewport is counted scaled down: visibility stays
    close to the exact ratio against the actor rendered alone at full resolution (and is that
    ratio when it fits the viewport)."""
    from sensors.render.renderer import CameraRenderer

    near = (1, CAR, (9.0, 0.0, 0.0), CAR_SIZE)
    walker = (2, CLASS_INDEX["pedestrian"], (5.0, 0.3, 0.0), (0.3, 0.5, 1.75))  # in front of the car
    f, alone = renderer.render("camera_a", state_of([near, walker])), renderer.render("camera_a", state_of([near]))
    i, j = f.truth.index_of(1), alone.truth.index_of(1)
    assert np.isclose(f.truth.visibility[i], f.truth.visible_px[i] / alone.truth.visible_px[j], atol=1e-12)
    with CameraRenderer(rig, road_world(with_objects=False), dataclasses.replace(CLEAN, solo_viewport_px=16),
                        seed=11) as small:
        f = small.render("camera_a", state_of([near, walker]))
        alone = small.render("camera_a", state_of([near]))
        i, j = f.truth.index_of(1), alone.truth.index_of(1)
        assert alone.truth.boxes_xyxy_px[j][2] - alone.truth.boxes_xyxy_px[j][0] > 2.5 * 16  # scaled by < 0.4
        exact = f.truth.visible_px[i] / alone.truth.visible_px[j]
        assert 0.3 < exact < 0.95
        # Counting at a scale below 0.4 misplaces about the actor's outline: over mesh seeds 0-11 the
        # relative error is 0-5.2 % (measured), so 6 % bounds it.
        assert abs(f.truth.visibility[i] - exact) < 0.06 * exact


def test_truncation_at_the_image_border(renderer, rig):
    W = rig.camera_a.image_size.width_px
    # At 10 m ahead A sees +-10.2 m sideways at scale-free f = 625 and W = 1280; put the car across the edge.
    half_fov = 10.0 * (W / 2) / rig.camera_a.intrinsics.fx_px
    pose = (10.8, half_fov, 0.0)
    frame = renderer.render("camera_a", state_of([(7, CAR, pose, CAR_SIZE), (8, CAR, (30.8, 0.0, 0.0), CAR_SIZE)]))
    t = frame.truth
    i = t.index_of(7)
    assert t.boxes_xyxy_px[i][0] == 0.0
    rect = projected_box_rect(rig, "camera_a", pose, CAR_SIZE)
    expected = 1 - (rect[2] - 0) / (rect[2] - rect[0])
    assert 0.2 < t.truncation[i] < 0.8
    assert np.isclose(t.truncation[i], expected, atol=1e-6)
    assert t.truncation[t.index_of(8)] == 0.0
    # Behind the camera: nothing, and no error.
    assert len(renderer.render("camera_a", state_of([(9, CAR, (-20.0, 0.0, 0.0), CAR_SIZE)])).truth) == 0


def test_haze_lowers_contrast_with_range(rig):
    from sensors.render.renderer import CameraRenderer

    car = [(1, CAR, (80.8, 0.0, 0.0), CAR_SIZE)]
    stds = []
    for vis in (1e6, 150.0):
        hazy = dataclasses.replace(CLEAN, haze_visibility_m=(vis, vis))
        with CameraRenderer(rig, road_world(with_objects=False), hazy, seed=11) as r:
            f = r.render("camera_b", state_of(car))
            x1, y1, x2, y2 = f.truth.boxes_xyxy_px[0].astype(int)
            stds.append(f.rgb[y1:y2, x1:x2].astype(float).std())
            far_sky = f.rgb[2, 2].astype(float)
    assert stds[1] < 0.5 * stds[0]
    assert far_sky.max() > 150  # the sky stays sky


def test_same_seed_same_images_and_noise_per_frame(rig):
    from sensors.render.renderer import CameraRenderer

    stereo = build_rig(RigConfig(scale=0.25, stereo=True))
    state = state_of([(1, CAR, (20.8, 0.0, 0.0), CAR_SIZE), (2, TRUCK, (40.0, 3.6, 0.0), (12.0, 2.5, 3.8))],
                     t_ns=33_000_000)
    world = road_world()
    with CameraRenderer(stereo, world, seed=5) as r1:
        a1 = [r1.render(name, state).rgb for name in ("camera_a", "camera_b", "camera_right")]
        later = r1.render("camera_a", dataclasses.replace(state, t_ns=66_000_000)).rgb
    with CameraRenderer(stereo, world, seed=5) as r2:
        a2 = [r2.render(name, state).rgb for name in ("camera_right", "camera_b", "camera_a")][::-1]
    with CameraRenderer(stereo, world, seed=6) as r3:
        a3 = r3.render("camera_a", state).rgb
    for x, y in zip(a1, a2, strict=True):
        assert x.dtype == np.uint8 and x.shape == (240, 320, 3)
        assert np.array_equal(x, y)
    assert not np.array_equal(a1[0], a3)
    assert not np.array_equal(a1[0], later)  # fresh noise every frame
    assert not np.array_equal(a1[0], a1[2])  # the right camera sees from elsewhere


def test_png_round_trip_and_quicklook(renderer, tmp_path):
    from sensors.render.renderer import read_png, write_png, write_quicklook

    frame = renderer.render("camera_a", state_of([(1, CAR, (20.8, 0.0, 0.0), CAR_SIZE)]))
    write_png(tmp_path / "a.png", frame.rgb)
    assert np.array_equal(read_png(tmp_path / "a.png"), frame.rgb)
    from rvd.drive import png_bytes

    assert (tmp_path / "a.png").read_bytes() == png_bytes(frame.rgb)  # the drive's encoder, the same bytes
    write_quicklook(tmp_path / "q.png", frame)
    q = read_png(tmp_path / "q.png")
    x1, y1, x2, _ = frame.truth.boxes_xyxy_px[0].astype(int)
    assert tuple(q[y1, (x1 + x2) // 2]) == (255, 60, 60)  # the car's box is drawn in the car colour
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "q.png"]  # no temp files left


def test_sensor_noise_has_the_drawn_sigma_in_every_channel(rig):
    from sensors.render.renderer import CameraRenderer

    state = state_of([(1, CAR, (20.8, 0.0, 0.0), CAR_SIZE)])
    images = []
    for sigma in (0.0, 2.5):
        with CameraRenderer(rig, road_world(), dataclasses.replace(CLEAN, noise_sigma=(sigma, sigma)), seed=3) as r:
            assert r.conditions.noise_sigma == sigma
            images.append(r.render("camera_a", state).rgb.astype(float))
    diff = (images[1] - images[0]).reshape(-1, 3)
    assert np.all(np.abs(diff.mean(axis=0)) < 0.1)
    np.testing.assert_allclose(diff.std(axis=0), 2.5, rtol=0.05)


def test_parked_vehicles_are_drawn_as_actors_with_negative_ids(rig):
    from sensors.render.renderer import CameraRenderer

    world = road_world(with_objects=False)
    parked = ROADSIDE_KINDS.index("parked_vehicle")
    world = dataclasses.replace(world, object_kinds=np.array([ROADSIDE_KINDS.index("pole"), parked]),
                                object_pose=np.array([[40.0, -8.0, 0.0, 0.0], [30.0, -7.5, 0.0, 0.0]]),
                                object_size_m=np.array([[0.25, 0.25, 8.0], [4.4, 1.8, 1.5]]))
    with CameraRenderer(rig, world, CLEAN, seed=2) as r:
        t = r.render("camera_a", state_of([(5, CAR, (20.8, 0.0, 0.0), CAR_SIZE)])).truth
    assert sorted(t.actor_ids.tolist()) == [-2, 5]  # object index 1 -> id -1 - 1
    i = t.index_of(-2)
    assert t.classes[i] == CAR and t.visibility[i] == 1.0
    np.testing.assert_allclose(t.box3d_size_m[i], [4.4, 1.8, 1.5])


# --------------------------------------------------------------------------- can a person see it (issue 12)

CLEAR_NOISY = dataclasses.replace(CLEAN, noise_sigma=(2.5, 2.5), blur_sigma_px=0.5)
THICK_HAZE = dataclasses.replace(CLEAR_NOISY, haze_visibility_m=(300.0, 300.0))


def test_near_car_on_a_clear_day_is_perceivable_with_high_contrast(rig):
    from sensors.render.renderer import CameraRenderer

    with CameraRenderer(rig, road_world(), CLEAR_NOISY, seed=11) as r:
        t = r.render("camera_a", state_of([(1, CAR, (20.8, 0.0, 0.0), CAR_SIZE)])).truth
        empty = r.render("camera_a", state_of([])).truth
    assert t.contrast.dtype == np.float32 and t.background_luma.dtype == np.float32 and t.perceivable.dtype == bool
    assert t.contrast.shape == t.perceivable.shape == (1,)
    assert t.contrast[0] > 0.3 and 0.05 < t.background_luma[0] < 1.0
    assert bool(t.perceivable[0])
    assert empty.contrast.dtype == np.float32 and empty.perceivable.dtype == bool and len(empty.perceivable) == 0


def test_far_car_in_thick_haze_keeps_its_box_but_is_not_perceivable(rig, tmp_path):
    """450 m ahead in camera B: 2 px tall. On a clear day it is perceivable; at a meteorological
    visibility of 300 m it is still in the truth, with contrast below 5 %, not perceivable."""
    from sensors.render.renderer import CameraRenderer, read_png, write_quicklook

    state = state_of([(1, CAR, (450.0, 0.0, 0.0), CAR_SIZE)])
    world = road_world(length_m=1500.0, with_objects=False)
    with CameraRenderer(rig, world, CLEAR_NOISY, seed=11) as r:
        clear = r.render("camera_b", state).truth
    with CameraRenderer(rig, world, THICK_HAZE, seed=11) as r:
        frame = r.render("camera_b", state)
    hazy = frame.truth
    assert len(clear) == len(hazy) == 1
    assert bool(clear.perceivable[0]) and clear.contrast[0] > 0.3
    np.testing.assert_array_equal(hazy.boxes_xyxy_px, clear.boxes_xyxy_px)  # same pixels: only the haze differs
    assert hazy.contrast[0] < 0.05 and not hazy.perceivable[0]
    # The quick-look draws it thin, in half the class colour.
    write_quicklook(tmp_path / "q.png", frame)
    x1, y1 = hazy.boxes_xyxy_px[0, :2].astype(int)
    assert tuple(read_png(tmp_path / "q.png")[y1, x1]) == (127, 30, 30)


def test_contrast_falls_with_distance_in_haze(rig):
    from sensors.render.renderer import CameraRenderer

    distances = (15.0, 30.0, 60.0, 120.0, 200.0, 300.0, 450.0)
    world = road_world(length_m=1500.0, with_objects=False)
    contrast = {}
    for name, settings in (("clear", CLEAN), ("haze", dataclasses.replace(THICK_HAZE, noise_sigma=(0.0, 0.0)))):
        with CameraRenderer(rig, world, settings, seed=11) as r:
            frames = [r.render("camera_b", state_of([(1, CAR, (x, 0.0, 0.0), CAR_SIZE)])) for x in distances]
        contrast[name] = np.array([f.truth.contrast[0] for f in frames])
        range_m = np.array([f.truth.range_m[0] for f in frames])
    print("contrast clear", np.round(contrast["clear"], 3), "haze", np.round(contrast["haze"], 3))
    assert np.all(np.diff(contrast["haze"]) < 0)
    assert contrast["haze"][0] > 0.3 and contrast["haze"][-1] < 0.05
    assert contrast["clear"].min() > 0.5  # without haze, distance alone barely lowers it
    # Against the sky beside its roof, Koschmieder: C = C_0 exp(-3.912 range / V).
    np.testing.assert_allclose(contrast["haze"], contrast["clear"] * np.exp(-3.912 * range_m / 300.0),
                               rtol=0.1, atol=0.005)


def test_perceivable_rule_and_its_edge_cases():
    from sensors.render.truth import PERCEPTION, luma_noise_sigma, perceivable

    assert (PERCEPTION.min_contrast, PERCEPTION.min_height_px, PERCEPTION.min_visible_px) == (0.05, 2.0, 4)
    with pytest.raises(dataclasses.FrozenInstanceError):
        PERCEPTION.min_contrast = 0.1  # type: ignore[misc]
    # Contrast threshold (no noise, a big object): 5 % is in, just below is out, NaN is out.
    c = np.array([0.05, 0.0499, np.nan, 0.8])
    np.testing.assert_array_equal(perceivable(c, 10.0, 100, 0.0, 0.5), [True, False, False, True])
    # Size: at least 2 px tall and 4 visible pixels.
    np.testing.assert_array_equal(perceivable(0.5, [1.99, 2.0, 2.0, 2.0], [4, 4, 3, 2000], 0.0, 0.5),
                                  [False, True, False, True])
    # Noise: the mean-square difference must exceed 3 standard errors of pure noise's, sqrt(2 / n) sigma_L^2.
    bg, con, sigma_dn = 0.15, 0.1, 5.0
    n_min = 2.0 * (PERCEPTION.noise_k * luma_noise_sigma(sigma_dn) ** 2 / (con * bg) ** 2) ** 2
    assert 10 < n_min < 30
    got = perceivable(con, 10.0, [int(np.floor(n_min)), int(np.ceil(n_min))], sigma_dn, bg)
    np.testing.assert_array_equal(got, [False, True])
    assert perceivable(con, 10.0, int(np.floor(n_min)), 0.0, bg)  # without noise, contrast alone decides
    # Per-actor noise and background broadcast.
    got = perceivable(np.full(3, 0.2), 5.0, 50, np.array([0.0, 2.0, 40.0]), np.full(3, 0.1))
    np.testing.assert_array_equal(got, [True, True, False])
    assert np.isclose(luma_noise_sigma(255.0), np.sqrt(0.2126**2 + 0.7152**2 + 0.0722**2))


def test_object_contrast_takes_the_background_beside_the_box_by_kind():
    """Synthetic image: a grey object on the horizon, road-grey like the ground beside its lower
    rows, much darker than the sky beside its top row: it stands out against the sky. Rows
    above and below the box do not count; a second actor beside it is not background; a
    pattern counts even where its mean matches the background; noise does not count."""
    from sensors.render.truth import object_contrast

    H, W, n = 40, 60, 2
    sky, ground, obj = 200, 100, 100
    rgb = np.full((H, W, 3), ground, np.uint8)
    slots = np.full((H, W), n + 1, np.int32)
    rgb[:20], slots[:20] = sky, 0  # sky above row 20
    slots[19:26, 20:30] = 1  # the object, rows 19..25: its top row beside the sky
    rgb[19:26, 20:30] = obj
    rgb[18, :], rgb[26, :] = 255, 0  # rows just above and below the box: not looked at
    slots[19:26, 32:40], rgb[19:26, 32:40] = 2, 10  # another actor, right beside it
    box = np.array([[20, 19, 30, 26]], float)
    contrast, bg = object_contrast(rgb, slots, np.array([1]), box, n, blur_sigma_px=0.0, noise_sigma=0.0)
    assert np.isclose(bg[0], sky / 255, atol=1e-6)  # the sky part: (200 - 100) / 200
    assert np.isclose(contrast[0], 0.5, atol=1e-5)
    # No sky beside it: against the ground it has no contrast at all.
    rgb[19] = np.where(slots[19, :, None] == 0, ground, rgb[19])
    slots[19][slots[19] == 0] = n + 1
    contrast, bg = object_contrast(rgb, slots, np.array([1]), box, n, blur_sigma_px=0.0, noise_sigma=0.0)
    assert np.isclose(contrast[0], 0.0, atol=1e-6) and np.isclose(bg[0], ground / 255, atol=1e-6)
    # A pattern with the ground's mean (half 50, half 150): RMS contrast 50 / 100.
    rgb[19:26, 20:25], rgb[19:26, 25:30] = 50, 150
    contrast, _ = object_contrast(rgb, slots, np.array([1]), box, n, blur_sigma_px=0.0, noise_sigma=0.0)
    assert np.isclose(contrast[0], 0.5, atol=1e-5)
    # Noise of sigma per channel is taken out: sqrt(50^2 - (0.749 sigma)^2) / 100.
    contrast, _ = object_contrast(rgb, slots, np.array([1]), box, n, blur_sigma_px=0.0, noise_sigma=40.0)
    assert np.isclose(contrast[0], np.sqrt(50**2 - (0.7494 * 40) ** 2) / 100, atol=1e-3)
    rgb[19:26, 20:30] = obj
    # Nothing beside it but other actors: measured against them; nothing at all: NaN.
    slots[19:26, 10:20], rgb[19:26, 10:20] = 2, 10
    slots[19:26, 30:32], slots[19:26, 40:50] = 2, 2
    rgb[19:26, 30:32], rgb[19:26, 40:50] = 10, 10
    contrast, bg = object_contrast(rgb, slots, np.array([1]), box, n, blur_sigma_px=0.0, noise_sigma=0.0)
    assert np.isclose(bg[0], 10 / 255, atol=1e-6)
    full = np.array([[0, 19, W, 26]], float)
    slots[19:26, :] = 1
    contrast, bg = object_contrast(rgb, slots, np.array([1]), full, n, blur_sigma_px=0.0, noise_sigma=0.0)
    assert np.isnan(contrast[0]) and np.isnan(bg[0])


def test_the_instance_render_s_read_gives_pyrender_s_bytes(renderer):
    """The renderer reads its instance render (colours and the depth buffer, linearised to metres along the
    optical axis; 0 where nothing was drawn) with its own, faster linearisation: the same bytes as pyrender's
    read of the same framebuffer, sky pixels included."""
    import pyrender

    from sensors.render.renderer import _read_seg_and_depth

    state = state_of([(1, CAR, (15.0, 0.0, 0.0), CAR_SIZE), (2, CAR, (60.0, 3.5, 0.1), CAR_SIZE)])
    renderer.render("camera_a", state)
    main = renderer._renderer
    main._platform.make_current()
    inner = main._renderer
    seg_a, depth_a = _read_seg_and_depth(inner, renderer._scene)
    seg_b, depth_b = pyrender.renderer.Renderer._read_main_framebuffer(inner, renderer._scene, pyrender.RenderFlags.SEG)
    assert np.array_equal(seg_a, seg_b)
    assert depth_a.dtype == depth_b.dtype == np.float32
    assert np.array_equal(depth_a.view(np.uint32), depth_b.view(np.uint32))
    assert (depth_a == 0).any() and (depth_a > 10.0).any()  # sky and a drawn scene, both compared


def test_slots_are_the_instance_colours_bytes_as_one_number():
    """R + 256 G + 65536 B of every pixel, from pyrender's (bottom-up, so flipped) colour array."""
    from sensors.render.renderer import _slot_colours, _slots_of

    rng = np.random.default_rng(3)
    slots = rng.integers(0, 1 << 24, (37, 53))
    seg = np.flip(np.flip(_slot_colours(slots.ravel()).reshape(37, 53, 3).astype(np.uint8), axis=0).copy(), axis=0)
    out = _slots_of(seg)
    assert out.dtype == np.int32 and np.array_equal(out, slots)
