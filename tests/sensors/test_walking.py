"""Pedestrians that walk (issue 29 item 1, ``bodies = "varied"``): the gait model's closed forms
(sensors.render.gait) and the renderer's walkers: the pose of a frame's time, truth inside the 3-D box in
every pose, each pose built once, and ``bodies = "classic"`` untouched. Small images (rig scale 0.25) on
the synthetic road of test_render.py."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from rvd import geometry
from sensors.render import gait
from sensors.render.look import LookSettings
from sensors.render.meshes import actor_mesh
from sensors.rig import RigConfig, build_rig
from sim.state import CLASS_INDEX
from sim.streams import Stream, stream_rng
from tests.sensors.test_render import CAR, CAR_SIZE, CLEAN, road_world, state_of

PED = CLASS_INDEX["pedestrian"]
SIZE = (0.35, 0.5, 1.75)
SEED = 5
WALKER = 7
SPEED = 1.4


def walking(actors, speeds, t_ns: int):
    """``state_of(actors, t_ns)`` with each actor moving along its heading at ``speeds`` (m/s)."""
    s = state_of(actors, t_ns=t_ns)
    yaw = s.pose[:, 3]
    v = np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros(len(yaw))]) * np.asarray(speeds, float)[:, None]
    return dataclasses.replace(s, velocity_mps=v)


def centred_t_ns(pose: int, speed: float = SPEED, size=SIZE, seed: int = SEED, actor_id: int = WALKER) -> int:
    """A time (ns) at which the walker's phase is exactly that of ``pose``: speed t / stride + offset = pose / N."""
    offset = stream_rng(seed, Stream.RENDER_LOOK, 4, actor_id).uniform()
    cycles = (pose / gait.N_PHASES - offset) % 1.0
    return round(cycles * 0.78 * size[2] / speed * 1e9)


def sole_x(leg) -> float:
    """The x of the middle of a leg's sole (body frame): the mean of its bottom face's four corners, the four
    lowest of the box's eight."""
    v = np.asarray(leg.vertices)
    assert len(v) == 8
    return float(v[np.argsort(v[:, 2], kind="stable")[:4], 0].mean())


@pytest.fixture(scope="module")
def rig():
    return build_rig(RigConfig(scale=0.25))


@pytest.fixture(scope="module")
def varied(rig):
    from sensors.render.renderer import CameraRenderer

    r = CameraRenderer(rig, road_world(with_objects=False), CLEAN, seed=SEED, look=LookSettings(bodies="varied"))
    yield r
    r.close()


# --------------------------------------------------------------------------- the model's closed forms


def test_the_feet_alternate_half_a_stride_apart_and_the_stride_is_078_h():
    h = SIZE[2]
    stride = gait.stride_m(h)
    assert stride == pytest.approx(0.78 * h) and 1.2 < stride < 1.5  # a normal walk's stride at 1.75 m
    offset = gait.phase_offset(SEED, WALKER)
    t0 = centred_t_ns(2)  # a quarter cycle on: the right foot forward
    t_half = t0 + round(stride / 2 / SPEED * 1e9)
    t_full = t0 + round(stride / SPEED * 1e9)
    k0, k_half, k_full = (gait.phase_index(SPEED, t, h, offset) for t in (t0, t_half, t_full))
    assert (k0, k_half, k_full) == (2, 6, 2)  # one stride walked: the same pose again
    a = gait.pedestrian_parts(np.array(SIZE), np.random.default_rng(1), gait.phase_rad(k0))
    b = gait.pedestrian_parts(np.array(SIZE), np.random.default_rng(1), gait.phase_rad(k_half))
    (a_right, a_left), (b_right, b_left) = a[:2], b[:2]
    # Fore and aft swap: the right leg half a stride on is where the left one was, and the other way round.
    np.testing.assert_allclose(a_right.bounds[:, [0, 2]], b_left.bounds[:, [0, 2]], atol=1e-12)
    np.testing.assert_allclose(a_left.bounds[:, [0, 2]], b_right.bounds[:, [0, 2]], atol=1e-12)
    leg_len = gait.LEG_FRACTION * h
    amp = gait.amplitudes(np.array(SIZE))[0]
    assert sole_x(a_right) == pytest.approx(leg_len * np.sin(amp), abs=1e-9) and leg_len * np.sin(amp) > 0.1
    assert sole_x(a_left) == pytest.approx(-leg_len * np.sin(amp), abs=1e-9)
    assert sole_x(b_right) == pytest.approx(-leg_len * np.sin(amp), abs=1e-9)
    # The arms counter-swing: the right hand back while the right foot is forward.
    assert a[3].bounds[0, 0] < -0.05 and b[3].bounds[1, 0] > 0.05


def test_rendered_legs_swap_half_a_stride_apart(varied):
    ped = [(WALKER, PED, (6.0, 1.0, 0.8), SIZE)]
    t0 = centred_t_ns(2)
    t1 = t0 + round(gait.stride_m(SIZE[2]) / 2 / SPEED * 1e9)
    varied.render("camera_a", walking(ped, [SPEED], t0))
    before = varied.actor_trimesh(WALKER)
    varied.render("camera_a", walking(ped, [SPEED], t1))
    after = varied.actor_trimesh(WALKER)
    assert varied._walkers[WALKER].pose == 6
    # The drawn mesh is pedestrian_mesh's: six boxes of 12 faces, the right leg first, then the left.
    right, left = slice(0, 12), slice(12, 24)
    fore = [float(np.asarray(m.vertices)[m.faces[part].ravel(), 0].max()) for m in (before, after)
            for part in (right, left)]
    assert fore[0] > fore[1] and fore[3] > fore[2]  # right leg forward, then the left one


def test_at_constant_speed_the_phase_advances_by_speed_dt_over_stride():
    h = 1.62
    offset = gait.phase_offset(3, 11)
    stride = gait.stride_m(h)
    for speed in (0.5, 1.1, 1.9):
        t = np.linspace(0.0, 7.3, 401)
        poses = np.array([gait.phase_index(speed, round(x * 1e9), h, offset) for x in t])
        cycles = speed * t / stride + offset
        expected = np.floor((cycles % 1.0) * gait.N_PHASES + 0.5).astype(int) % gait.N_PHASES
        near_edge = np.abs(((cycles % 1.0) * gait.N_PHASES + 0.5) % 1.0 - 0.5) > 0.5 - 1e-6
        assert np.array_equal(poses[~near_edge], expected[~near_edge])
        # From a pose's centre, every 1 / N_PHASES of a stride walked is one pose on.
        t_centre = ((0.0 - offset) % 1.0) * stride / speed
        for m in range(3 * gait.N_PHASES):
            t_m = t_centre + m * stride / gait.N_PHASES / speed
            assert gait.phase_index(speed, round(t_m * 1e9), h, offset) == m % gait.N_PHASES
    # Pedestrians do not walk in step: the offsets spread over the cycle.
    offsets = np.array([gait.phase_offset(3, aid) for aid in range(200)])
    assert np.all((offsets >= 0) & (offsets < 1)) and np.histogram(offsets, 4, (0, 1))[0].min() > 30
    assert gait.phase_offset(3, 5) == stream_rng(3, Stream.RENDER_LOOK, 4, 5).uniform()


def test_a_standing_pedestrian_is_in_the_rest_pose(varied):
    for t in (0, 123_456_789, 9_876_543_210):
        for speed in (0.0, 0.1, gait.STANDING_BELOW_MPS - 1e-9):
            assert gait.phase_index(speed, t, SIZE[2], 0.37) == 0
    assert any(gait.phase_index(gait.STANDING_BELOW_MPS, t, SIZE[2], 0.37) != 0 for t in range(0, 10**10, 10**9))
    ped = [(WALKER, PED, (6.0, 1.0, 0.8), SIZE)]
    varied.render("camera_a", walking(ped, [SPEED], centred_t_ns(3)))
    assert varied._walkers[WALKER].pose == 3
    varied.render("camera_a", walking(ped, [0.1], centred_t_ns(3)))
    assert varied._walkers[WALKER].pose == 0
    rest = gait.pedestrian_mesh(np.array(SIZE), stream_rng(SEED, Stream.RENDER_ACTOR_MESH, WALKER), 0.0)
    mesh = varied.actor_trimesh(WALKER)
    assert np.array_equal(mesh.vertices, rest.vertices) and np.array_equal(mesh.visual.face_colors,
                                                                           rest.visual.face_colors)


def test_every_pose_lies_inside_the_box_and_the_rest_pose_fills_it():
    lengths, widths, heights = (0.25, 0.32, 0.40, 1.0), (0.45, 0.60), (1.50, 1.75, 1.95)
    for ln, w, h in itertools.product(lengths, widths, heights):
        size = np.array([ln, w, h])
        leg, arm = gait.amplitudes(size)
        assert 0 < leg <= np.deg2rad(gait.LEG_SWING_DEG) and 0 < arm <= np.deg2rad(gait.ARM_SWING_DEG)
        if ln <= 0.40:  # the traffic's pedestrians (0.25-0.40 m long): about 4-12 degrees of leg swing
            assert 4.0 < np.rad2deg(leg) < 12.0 and 7.5 < np.rad2deg(arm) <= 15.0
        else:  # a longer box shows the full swing
            assert np.rad2deg(leg) == pytest.approx(gait.LEG_SWING_DEG)
        for k in range(gait.N_PHASES):
            m = gait.pedestrian_mesh(size, np.random.default_rng(0), gait.phase_rad(k))
            lo, hi = m.bounds
            assert np.all(lo >= np.array([-ln / 2, -w / 2, 0.0]) - 1e-12), (size, k, lo)
            assert np.all(hi <= np.array([ln / 2, w / 2, h]) + 1e-12), (size, k, hi)
            assert lo[2] == pytest.approx(0.0, abs=1e-12)  # standing on the ground
            if k == 0:
                np.testing.assert_allclose(m.bounds, [[-ln / 2, -w / 2, 0], [ln / 2, w / 2, h]], atol=1e-12)
    # The colours are the classic pedestrian's (the same draws of the actor's Generator), in every pose.
    size = np.array(SIZE)
    classic = actor_mesh(PED, size, np.random.default_rng(9))
    colours = {tuple(c) for c in np.asarray(classic.visual.face_colors)}
    for k in range(gait.N_PHASES):
        m = gait.pedestrian_mesh(size, np.random.default_rng(9), gait.phase_rad(k))
        assert {tuple(c) for c in np.asarray(m.visual.face_colors)} == colours


# --------------------------------------------------------------------------- the renderer


def test_walking_truth_stays_in_the_3d_box_and_moves_with_the_limbs(rig, varied):
    from sensors.render.renderer import CameraRenderer

    ped = [(WALKER, PED, (5.0, 1.0, 0.8), SIZE)]
    K = rig.camera("camera_a").K
    frames = {}
    for k in range(gait.N_PHASES):
        frame = varied.render("camera_a", walking(ped, [SPEED], centred_t_ns(k)))
        assert varied._walkers[WALKER].pose == k
        t = frame.truth
        assert list(t.actor_ids) == [WALKER]
        uv, _ = geometry.project_points(K, t.box3d_corners_cam_m[0])
        box = t.boxes_xyxy_px[0]
        assert box[0] >= np.floor(uv[:, 0].min()) and box[2] <= np.ceil(uv[:, 0].max())
        assert box[1] >= np.floor(uv[:, 1].min()) and box[3] <= np.ceil(uv[:, 1].max())
        frames[k] = frame
    # The limbs move: a quarter stride on, the legs spread and the box grows (seen at 0.8 rad, 5 m).
    a, b = frames[0].truth, frames[2].truth
    assert not np.array_equal(a.boxes_xyxy_px, b.boxes_xyxy_px)
    assert b.boxes_xyxy_px[0][2] - b.boxes_xyxy_px[0][0] > a.boxes_xyxy_px[0][2] - a.boxes_xyxy_px[0][0]
    assert a.visible_px[0] != b.visible_px[0] and not np.array_equal(frames[0].rgb, frames[2].rgb)
    # The same seed and state: the same bytes, from a fresh renderer (which builds the poses anew).
    with CameraRenderer(rig, road_world(with_objects=False), CLEAN, seed=SEED,
                        look=LookSettings(bodies="varied")) as again:
        for k in (2, 5):
            f = again.render("camera_a", walking(ped, [SPEED], centred_t_ns(k)))
            assert np.array_equal(f.rgb, frames[k].rgb) and np.array_equal(f.depth_m, frames[k].depth_m)
            assert np.array_equal(f.truth.boxes_xyxy_px, frames[k].truth.boxes_xyxy_px)


def test_an_occluded_walker_is_counted_alone_in_its_own_pose(varied):
    """The solo render of a partly hidden walker shows its current pose only: visibility is its visible pixels
    over those of the same pose with nothing in front."""
    ped = (WALKER, PED, (9.0, 0.0, 0.8), SIZE)
    near = (1, CAR, (4.5, 0.9, 0.0), CAR_SIZE)  # covers part of the walker
    for k in (2, 6, 2):
        t_ns = centred_t_ns(k)
        hidden = varied.render("camera_a", walking([ped, near], [SPEED, 0.0], t_ns)).truth
        alone = varied.render("camera_a", walking([ped], [SPEED], t_ns)).truth
        i, j = hidden.index_of(WALKER), alone.index_of(WALKER)
        assert 0.2 < hidden.visibility[i] < 0.95
        assert hidden.visibility[i] == pytest.approx(hidden.visible_px[i] / alone.visible_px[j], rel=0.02)
        shown = [n for n in varied._solo_scene.mesh_nodes if n.mesh.is_visible]
        assert shown == [varied._walkers[WALKER].solo[k]]


def test_a_pose_is_built_once_and_reused(varied, monkeypatch):
    ped = [(WALKER + 1, PED, (6.0, -1.0, 2.0), SIZE)]
    aid = WALKER + 1
    built = []
    real = gait.pedestrian_mesh
    monkeypatch.setattr(gait, "pedestrian_mesh", lambda *a, **k: built.append(a) or real(*a, **k))
    t3 = centred_t_ns(3, actor_id=aid)
    varied.render("camera_a", walking(ped, [SPEED], t3))
    walker = varied._walkers[aid]
    n_nodes = len(varied._scene.mesh_nodes)
    assert walker.pose == 3 and sorted(walker.meshes) == [0, 3] and len(built) == 2  # rest pose on first sight
    node = walker.nodes[3]
    for camera in ("camera_a", "camera_b", "camera_a"):  # the same pose again: nothing new
        varied.render(camera, walking(ped, [SPEED], t3 + 1_000_000))
        assert len(built) == 2 and walker.nodes[3] is node and len(varied._scene.mesh_nodes) == n_nodes
    # Another pose: one more mesh and node, and only the pose of the frame is visible.
    varied.render("camera_a", walking(ped, [SPEED], centred_t_ns(4, actor_id=aid)))
    assert len(built) == 3 and sorted(walker.meshes) == [0, 3, 4] and len(varied._scene.mesh_nodes) == n_nodes + 1
    assert [k for k, n in walker.nodes.items() if n.mesh.is_visible] == [4]
    assert sorted(walker.hulls) == []  # no shadows in this look: no hulls computed
    varied.render("camera_a", walking([], [], 0))  # out of the frame: hidden
    assert not any(n.mesh.is_visible for n in walker.nodes.values())


def test_classic_bodies_never_walk(rig, monkeypatch):
    """bodies = "classic" (and the plain look) draws the classic pedestrian whatever its speed and time: the
    gait model is never asked, and the frames are those of a standing pedestrian, byte for byte."""
    from sensors.render.renderer import CameraRenderer

    def refuse(*a, **k):
        raise AssertionError("the gait model was used under classic bodies")

    for name in ("pedestrian_mesh", "pedestrian_parts", "phase_index", "phase_offset"):
        monkeypatch.setattr(gait, name, refuse)
    ped = [(WALKER, PED, (5.0, 1.0, 0.8), SIZE), (1, CAR, (20.0, 0.0, 0.0), CAR_SIZE)]
    for look in (None, LookSettings(preset="plain"), LookSettings(bodies="classic", shadows=True)):
        with CameraRenderer(rig, road_world(with_objects=False), CLEAN, seed=SEED, look=look) as r:
            frames = [r.render("camera_a", walking(ped, [v, 0.0], t)) for v, t in
                      ((0.0, centred_t_ns(0)), (SPEED, centred_t_ns(2)), (SPEED, centred_t_ns(5)))]
            assert r._walkers == {}
            classic = actor_mesh(PED, np.array(SIZE), stream_rng(SEED, Stream.RENDER_ACTOR_MESH, WALKER))
            assert np.array_equal(r.actor_trimesh(WALKER).vertices, classic.vertices)
        for f in frames[1:]:
            assert np.array_equal(f.rgb, frames[0].rgb) and np.array_equal(f.depth_m, frames[0].depth_m)
            assert np.array_equal(f.truth.boxes_xyxy_px, frames[0].truth.boxes_xyxy_px)


def test_walkers_cast_their_poses_shadows(rig):
    from sensors.render.renderer import CameraRenderer
    from tests.sensors.test_look import CLEAN_SUNNY

    ped = [(WALKER, PED, (6.0, 1.0, 0.8), SIZE)]
    with CameraRenderer(rig, road_world(with_objects=False), CLEAN_SUNNY, seed=SEED,
                        look=LookSettings(bodies="varied", shadows=True)) as r:
        a = r.render("camera_a", walking(ped, [SPEED], centred_t_ns(0)))
        b = r.render("camera_a", walking(ped, [SPEED], centred_t_ns(2)))
        walker = r._walkers[WALKER]
        assert sorted(walker.hulls) == [0, 2]
        np.testing.assert_allclose(walker.hulls[2], walker.meshes[2].convex_hull.vertices)
    assert not np.array_equal(a.rgb, b.rgb)
