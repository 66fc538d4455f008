"""Motion blur and the rolling shutter (issue 29, docs/cameras.md "Motion blur and rolling shutter"): the
closed forms on arrays (a moving point's streak is speed x exposure long; a moving edge ramps over it; a
rolling shutter slants a moving vertical line by speed x readout / rows), the image flow of a rendered car
against its depth, and truth: a blur never moves a box, a rolling shutter moves it with the pixels."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sensors.render import motion
from sensors.render.config import CameraSettings
from sensors.render.look import LookSettings, draw_look
from sensors.render.motion import (
    FrameFlow,
    Movers,
    Remap,
    expose,
    fill_holes,
    gather_blur,
    motion_blur,
    pixel_flow,
    rolling_shutter,
    warp,
)
from sensors.rig import RigConfig, build_rig
from tests.sensors.test_render import CAR, CAR_SIZE, road_world, state_of

# --------------------------------------------------------------------------- arrays, closed forms


def _streak_length(profile: np.ndarray) -> float:
    """The length of a box-shaped streak from its second moment: var = L^2 / 12 + 1/6 (the bilinear splat)."""
    x = np.arange(len(profile), dtype=float)
    w = profile / profile.sum()
    mean = (w * x).sum()
    var = (w * (x - mean) ** 2).sum()
    return float(np.sqrt(12.0 * (var - 1.0 / 6.0)))


@pytest.mark.parametrize(("speed", "exposure", "axis"), [(300.0, 0.05, 0), (120.0, 0.1, 0), (400.0, 0.02, 1)])
def test_a_moving_point_leaves_a_streak_of_speed_times_exposure(speed, exposure, axis):
    h, w = 60, 80
    bg = 0.02
    image = np.full((h, w, 3), bg, np.float32)
    image[30, 40] = 1.0
    slots = np.zeros((h, w), np.int32)
    slots[30, 40] = 1
    static = np.zeros((h, w, 2), np.float32)
    full = static.copy()
    full[30, 40, axis] = speed
    out = motion_blur(image, FrameFlow.from_arrays(static, full, slots, 1), exposure)
    excess = out[..., 1] - bg
    profile = excess[30] if axis == 0 else excess[:, 40]
    assert _streak_length(profile) == pytest.approx(speed * exposure, abs=0.3)
    assert excess.sum() == pytest.approx(1.0 - bg, rel=0.02)  # the point's light is spread, not lost
    centre = (np.arange(len(profile)) * profile).sum() / profile.sum()
    assert centre == pytest.approx(40.0 if axis == 0 else 30.0, abs=0.05)  # centred on where it is at the frame's time
    assert out[0, 0, 0] == pytest.approx(bg)  # the background elsewhere untouched


def test_holes_are_filled_within_the_range_of_their_surroundings():
    rng = np.random.default_rng(4)
    image = (0.1 + 0.05 * rng.random((60, 90, 3))).astype(np.float32)
    holes = np.zeros((60, 90), bool)
    holes[20:40, 30:50] = True
    image[holes] = 1.0  # what the actor covered
    out = fill_holes(image, holes)
    assert out[holes].min() >= 0.1 - 1e-4 and out[holes].max() <= 0.15 + 1e-4
    assert np.array_equal(out[~holes], image[~holes])


def test_the_static_world_ramps_over_its_flow_times_the_exposure():
    h, w = 10, 100
    image = np.zeros((h, w, 3), np.float32)
    image[:, 50:] = 1.0
    displacement = np.zeros((h, w, 2), np.float32)
    displacement[..., 0] = 16.0  # 320 px/s over 50 ms
    out = gather_blur(image, displacement)[5, :, 0]
    ramp = np.flatnonzero((out > 0.01) & (out < 0.99))
    assert ramp.min() >= 50 - 8 - 1 and ramp.max() <= 50 + 8
    # A box filter of 16 px on a step: a straight ramp of slope 1/16 across the middle.
    assert np.polyfit(np.arange(44, 56), out[44:56], 1)[0] == pytest.approx(1.0 / 16.0, rel=0.08)


def test_a_rolling_shutter_slants_the_static_world_by_its_flow_times_the_row_delay():
    h, w = 120, 160
    image = np.zeros((h, w), np.float32)
    image[:, 80] = 1.0
    flow = np.zeros((h, w, 2), np.float32)
    flow[..., 0] = 200.0  # px/s: the ego turning, every pixel moving alike
    nobody, depth = np.zeros((h, w), np.int32), np.full((h, w), 50.0, np.float32)
    flows = FrameFlow.from_arrays(flow, flow, nobody, 0)
    shutter = rolling_shutter(flows, depth, 0.03)
    assert shutter is not None and rolling_shutter(flows, depth, 0.0) is None
    out = shutter.apply(image)
    cols = np.array([(np.arange(w) * row).sum() / row.sum() for row in out])
    delay = 0.03 * ((np.arange(h) + 0.5) / h - 0.5)
    np.testing.assert_allclose(cols, 80 + 200.0 * delay, atol=0.05)
    assert np.polyfit(np.arange(h), cols, 1)[0] == pytest.approx(200.0 * 0.03 / h, rel=1e-3)


def _rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _forward_camera(h: int, w: int, f: float = 700.0) -> tuple[np.ndarray, np.ndarray]:
    """K and T_world_from_cam of a camera 1.4 m up, looking along world +x, pitched 3 deg down."""
    K = np.array([[f, 0.0, w / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]])
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera (x right, y down, z fwd) -> world
    pitch = np.deg2rad(3.0)
    tilt = np.array([[np.cos(pitch), 0.0, np.sin(pitch)], [0.0, 1.0, 0.0], [-np.sin(pitch), 0.0, np.cos(pitch)]])
    T = np.eye(4)
    T[:3, :3] = tilt @ base
    T[:3, 3] = [1.5, 0.3, 1.4]
    return K, T


def _ground_depth(K: np.ndarray, T: np.ndarray, h: int, w: int) -> np.ndarray:
    """Depth (h, w) along the optical axis of the ground plane z = 0 (0 above the horizon: the sky)."""
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    down = -(rays @ T[:3, :3].T)[..., 2]
    with np.errstate(divide="ignore"):
        z = np.where(down > 1e-3, T[2, 3] / np.maximum(down, 1e-3), 0.0)
    return np.where(z < 500.0, z, 0.0).astype(np.float32)


def test_the_static_flow_is_the_derivative_of_each_point_s_projection():
    """The closed form of the static world's flow against finite differences of projecting each pixel's point
    (a random depth, the sky at infinity) from a camera that moves and turns with the ego about its own point."""
    h, w = 48, 64
    K, T = _forward_camera(h, w, f=60.0)
    rng = np.random.default_rng(7)
    depth = rng.uniform(3.0, 80.0, (h, w)).astype(np.float32)
    depth[:10] = 0.0  # sky
    ego, v, yaw_rate = np.array([0.2, -0.1, 0.0]), np.array([22.0, 3.0, 0.5]), 0.35
    flow = pixel_flow(depth, np.zeros((h, w), np.int32), K, T, ego, v, yaw_rate, None)
    u, vv = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays_c = np.stack([(u - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    R, C = T[:3, :3], T[:3, 3]
    points = C + (rays_c * depth[..., None]) @ R.T
    far = depth == 0

    def project(t: float) -> np.ndarray:
        turn = _rotation_z(yaw_rate * t)
        R_t, C_t = turn @ R, ego + v * t + turn @ (C - ego)
        rel = np.where(far[..., None], rays_c @ R.T, points - C_t)  # the sky: a direction, no translation
        cam = rel @ R_t
        return (cam[..., :2] / cam[..., 2:]) * np.diag(K)[:2] + K[:2, 2]

    dt = 1e-4
    expected = (project(dt) - project(-dt)) / (2 * dt)
    np.testing.assert_allclose(flow.static, expected, rtol=2e-3, atol=0.02)
    assert np.abs(expected[far]).max() > 1.0 and np.abs(expected[~far]).max() > 10.0  # both parts move


def test_an_actor_s_flow_is_the_derivative_of_its_points_projection():
    """The closed form of a drawn actor's flow (its own velocity and yaw rate about its centre, seen from a
    camera that moves and turns with the ego) against finite differences of projecting its points."""
    h, w = 48, 64
    K, T = _forward_camera(h, w, f=60.0)
    rng = np.random.default_rng(11)
    depth = rng.uniform(4.0, 60.0, (h, w)).astype(np.float32)
    slots = np.zeros((h, w), np.int32)
    slots[10:30, 5:30], slots[20:45, 35:60] = 1, 2
    movers = Movers(centre_w=np.array([[20.0, 2.0, 0.0], [35.0, -4.0, 0.5]]),
                    velocity_w=np.array([[15.0, -2.0, 0.0], [-8.0, 6.0, 0.3]]), yaw_rate=np.array([0.4, -0.7]))
    ego, v, yaw_rate = np.array([0.2, -0.1, 0.0]), np.array([22.0, 3.0, 0.0]), 0.35
    flow = pixel_flow(depth, slots, K, T, ego, v, yaw_rate, movers)
    u, vv = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays_c = np.stack([(u - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    R, C = T[:3, :3], T[:3, 3]
    rows, cols = flow.rows, flow.cols
    j = slots[rows, cols] - 1
    points = C + (rays_c[rows, cols] * depth[rows, cols, None]) @ R.T

    def project(t: float) -> np.ndarray:
        turn = _rotation_z(yaw_rate * t)
        R_t, C_t = turn @ R, ego + v * t + turn @ (C - ego)
        own = np.stack([_rotation_z(a) for a in movers.yaw_rate[j] * t])  # each point turns about its centre
        c = movers.centre_w[j]
        moved = c + movers.velocity_w[j] * t + np.einsum("nij,nj->ni", own, points - c)
        cam = (moved - C_t) @ R_t
        return (cam[:, :2] / cam[:, 2:]) * np.diag(K)[:2] + K[:2, 2]

    dt = 1e-4
    expected = (project(dt) - project(-dt)) / (2 * dt)
    assert len(rows) == 25 * 20 + 25 * 25
    np.testing.assert_allclose(flow.actor, expected, rtol=2e-3, atol=0.05)
    np.testing.assert_allclose(flow.own, np.hypot(*(expected - flow.static[rows, cols]).T), rtol=2e-3, atol=0.05)


def test_a_remap_made_once_gives_the_float_maps_pixels_and_copies_labels_bit_for_bit():
    """:class:`Remap` (the maps in OpenCV's fixed point, made once per frame or lens) gives exactly what the float
    maps give, bilinear and nearest; int32 labels go through nearest whole, whatever their bits."""
    rng = np.random.default_rng(5)
    h, w = 90, 120
    mx = rng.uniform(-4.0, w + 4.0, (h, w)).astype(np.float32)
    my = rng.uniform(-4.0, h + 4.0, (h, w)).astype(np.float32)
    image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.0, 90.0, (h, w)).astype(np.float32)
    remap = Remap((mx, my))
    for array in (image, depth):
        for nearest in (False, True):
            np.testing.assert_array_equal(warp(array, remap, nearest), warp(array, (mx, my), nearest))
    labels = rng.integers(-2**31, 2**31 - 1, (h, w), dtype=np.int64).astype(np.int32)
    labels[:5] = np.arange(5 * w).reshape(5, w)  # small values: float32 denormals as bits
    ix = np.clip(np.floor(mx + 0.5).astype(int), 0, w - 1)
    iy = np.clip(np.floor(my + 0.5).astype(int), 0, h - 1)
    for maps in (remap, (mx, my)):
        out = warp(labels, maps, nearest=True)
        assert out.dtype == np.int32
        near_half = (np.abs(mx - np.floor(mx) - 0.5) < 1e-3) | (np.abs(my - np.floor(my) - 0.5) < 1e-3)
        np.testing.assert_array_equal(out[~near_half], labels[iy, ix][~near_half])


def _gather_everywhere(image: np.ndarray, displacement: np.ndarray) -> np.ndarray:
    """The gather's definition, every pass on the whole image: pass ``i`` moves the taps of the pixels longer
    than its threshold by ``d / 2^(i + 1)`` each way and leaves the others' taps on themselves."""
    import cv2

    h, w = image.shape[:2]
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    mag = np.hypot(displacement[..., 0], displacement[..., 1])
    out = image.copy()
    for i in range(1, motion.MAX_GATHER_PASSES + 1):
        threshold = motion.MIN_STREAK_PX if i == 1 else 2.0 ** (i - 1)
        step = np.where(mag > threshold, np.float32(2.0 ** -(i + 1)), np.float32(0.0))
        sx, sy = (np.ascontiguousarray(displacement[..., k] * step) for k in (0, 1))
        a = cv2.remap(out, gx + sx, gy + sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        b = cv2.remap(out, gx - sx, gy - sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        out = cv2.addWeighted(a, 0.5, b, 0.5, 0.0)
    return out


def test_the_gather_in_bands_is_the_gather_everywhere():
    """The blur's gather, done in bands of rows each on the columns it needs, gives the pixels of every pass
    done on the whole image: a camera's flow, fast at the bottom and the sides."""
    h, w = 240, 320
    K, T = _forward_camera(h, w, f=175.0)
    depth = _ground_depth(K, T, h, w)
    flow = pixel_flow(depth, np.zeros((h, w), np.int32), K, T, np.zeros(3), np.array([30.0, 0.0, 0.0]), 0.2, None)
    image = np.random.default_rng(2).integers(0, 256, (h, w, 3), dtype=np.uint8)
    displacement = flow.static * np.float32(0.004)
    mag = np.hypot(*displacement.reshape(-1, 2).T)
    assert mag.max() > 8.0 and (mag < motion.MIN_STREAK_PX).mean() > 0.1  # every pass has pixels, some have none
    banded = gather_blur(image, displacement)
    np.testing.assert_array_equal(banded, _gather_everywhere(image, displacement))
    assert np.abs(banded.astype(int) - image).max() > 20


def test_holes_far_apart_are_filled_as_each_alone():
    """Each cluster of holes is filled from its own surroundings: a hole far from another gets the values it
    gets alone, and those lie in the range of the pixels around it."""
    rng = np.random.default_rng(9)
    image = rng.uniform(0.0, 1.0, (60, 200, 3)).astype(np.float32)
    image[:, 100:] += 5.0
    a, b = np.zeros((60, 200), bool), np.zeros((60, 200), bool)
    a[20:30, 10:25] = True
    b[15:40, 150:180] = True
    both = fill_holes(image, a | b)
    np.testing.assert_array_equal(both[a], fill_holes(image, a)[a])
    np.testing.assert_array_equal(both[b], fill_holes(image, b)[b])
    assert both[a].min() >= 0.0 and both[a].max() <= 1.0 and both[b].min() >= 5.0 and both[b].max() <= 6.0


def test_the_shutter_maps_solve_their_fixed_point_where_the_road_moves_fastest():
    """A fast forward camera over a road: the pixels near the bottom corners move thousands of px/s, so a row
    read 15 ms late sees the road tens of pixels away; every pixel's map ``p`` still satisfies
    ``p = q - f(p) d(q)`` (the row delay of ``q``) within a tenth of a pixel for 99 % of them (two plain
    fixed-point steps at full size leave 7 px)."""
    import cv2

    h, w = 480, 640
    K, T = _forward_camera(h, w, f=350.0)
    depth = _ground_depth(K, T, h, w)
    flow = pixel_flow(depth, np.zeros((h, w), np.int32), K, T, np.zeros(3), np.array([35.0, 0.0, 0.0]), 0.0, None)
    readout = 0.03
    shutter = rolling_shutter(flow, depth, readout)
    mx, my = shutter.maps
    fx, fy = np.ascontiguousarray(flow.static[..., 0]), np.ascontiguousarray(flow.static[..., 1])
    delay = readout * ((np.arange(h) + 0.5) / h - 0.5)[:, None]
    qx, qy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    at_x = cv2.remap(fx, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    at_y = cv2.remap(fy, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    residual = np.hypot(qx - at_x * delay - mx, qy - at_y * delay - my)
    inside = (mx > 1) & (mx < w - 2) & (my > 1) & (my < h - 2)  # the replicated border is no solution
    assert np.hypot(mx - qx, my - qy).max() > 30.0  # a hard case: the bottom rows move tens of pixels
    assert np.percentile(residual[inside], 90) < 0.02 and np.percentile(residual[inside], 99) < 0.1


def test_a_rolling_shutter_carries_a_moving_actor_and_its_labels_over_a_still_background():
    h, w = 120, 160
    image = np.full((h, w), 0.2, np.float32)
    image[:, 100:] = 0.6  # a still background with an edge
    image[20:100, 60:70] = 1.0  # the actor: a bar 10 px wide moving right at 300 px/s
    slots = np.zeros((h, w), np.int32)
    slots[20:100, 60:70] = 1
    depth = np.full((h, w), 50.0, np.float32)
    depth[slots == 1] = 10.0
    static = np.zeros((h, w, 2), np.float32)
    full = static.copy()
    full[slots == 1, 0] = 300.0
    shutter = rolling_shutter(FrameFlow.from_arrays(static, full, slots, 1), depth, 0.04)
    out, labels, far = shutter.apply(image), shutter.apply(slots, nearest=True), shutter.apply(depth, nearest=True)
    for y in range(20, 100):
        shift = int(np.rint(300.0 * 0.04 * ((y + 0.5) / h - 0.5)))
        assert np.array_equal(np.flatnonzero(labels[y] == 1), np.arange(60 + shift, 70 + shift)), y
        assert np.all(out[y, 60 + shift:70 + shift] == 1.0) and np.all(far[y, 60 + shift:70 + shift] == 10.0)
    # Where the bar was and no longer is, the background shows again (filled from around it); the rest is still.
    assert np.all(labels[:20] == 0) and np.all(labels[100:] == 0)
    assert abs(float(out[25, 68]) - 0.2) < 0.05 and float(far[25, 68]) == pytest.approx(50.0, abs=0.5)  # bar at 57..66
    assert np.array_equal(out[:, 110:], image[:, 110:])


def test_an_exposure_with_a_rolling_shutter_streaks_the_fast_actor_carries_both_and_leaves_no_ghost():
    """Blur and shutter together (:func:`expose`): a bar moving right at 3000 px/s streaks over 3 px in a 1 ms
    exposure and is carried by its rows' delay; a bar at 100 px/s (a 0.1 px streak) keeps its pixels and is
    carried too; where either was and no longer is, the background shows; the still background is untouched."""
    h, w = 120, 200
    image = np.full((h, w, 3), 0.2, np.float32)
    image[:, 150:] = 0.6
    slots = np.zeros((h, w), np.int32)
    image[20:100, 40:50], slots[20:100, 40:50] = 1.0, 1  # fast
    image[20:100, 100:110], slots[20:100, 100:110] = 0.9, 2  # slow
    depth = np.full((h, w), 50.0, np.float32)
    depth[slots > 0] = 10.0
    static = np.zeros((h, w, 2), np.float32)
    full = static.copy()
    full[slots == 1, 0], full[slots == 2, 0] = 3000.0, 100.0
    flow = FrameFlow.from_arrays(static, full, slots, 2)
    readout, exposure = 0.02, 0.001
    shutter = rolling_shutter(flow, depth, readout)
    out = expose(image, flow, exposure, shutter)
    labels = shutter.apply(slots, nearest=True)
    for y in range(22, 98):
        delay = readout * ((y + 0.5) / h - 0.5)
        fast, slow = int(np.rint(3000.0 * delay)), int(np.rint(100.0 * delay))
        assert np.array_equal(np.flatnonzero(labels[y] == 1), np.arange(40 + fast, 50 + fast)), y
        assert np.array_equal(np.flatnonzero(labels[y] == 2), np.arange(100 + slow, 110 + slow)), y
        assert np.all(out[y, 100 + slow:110 + slow] == 0.9)  # the slow bar's own pixels
        row = out[y, :, 0]
        # The fast bar's middle is its own light; its ends ramp over its 3 px streak (part bar, part background).
        assert np.all(np.abs(row[43 + fast:47 + fast] - 1.0) < 1e-5)
        assert 0.25 < row[40 + fast] < 0.95 and 0.25 < row[49 + fast] < 0.95
    # Where the fast bar was at the frame's time and no longer is (row 25 is read 8 ms early: 24 px to the left),
    # the background shows again.
    assert abs(float(out[25, 45, 0]) - 0.2) < 0.05 and labels[25, 45] == 0
    assert np.array_equal(out[:, 170:], image[:, 170:])


# --------------------------------------------------------------------------- the renderer


@pytest.fixture(scope="module")
def rig():
    return build_rig(RigConfig(scale=0.25))


CLEAN = CameraSettings(noise_sigma=(0.0, 0.0), blur_sigma_px=0.0, haze_visibility_m=(1e6, 1e6),
                       sun_elevation_deg=(40.0, 40.0))
SPEED = 12.0  # m/s, the car crossing to the left (world +y)


def _crossing(speed: float = SPEED, t_ns: int = 0, ahead_m: float = 20.0):
    state = state_of([(1, CAR, (ahead_m, 0.0, 0.0), CAR_SIZE)], t_ns=t_ns)
    return dataclasses.replace(state, velocity_mps=np.array([[0.0, speed, 0.0]]))


def _render(rig, look, state):
    from sensors.render.renderer import CameraRenderer

    with CameraRenderer(rig, road_world(with_objects=False), CLEAN, seed=3, look=look) as r:
        return r.render("camera_a", state), r


def test_the_image_flow_of_a_rendered_car_is_its_speed_over_its_depth(rig):
    frame, _ = _render(rig, None, _crossing())
    cam = rig.camera("camera_a")
    K = cam.K
    slots = np.zeros(frame.depth_m.shape, np.int32)
    x0, y0, x1, y1 = frame.truth.boxes_xyxy_px[0].astype(int)
    car = np.zeros_like(slots, bool)
    car[y0:y1, x0:x1] = True
    car &= (frame.depth_m > 0) & (frame.depth_m < 25.0)
    slots[car] = 1
    from sensors.render.motion import Movers

    movers = Movers(centre_w=np.array([[20.0, 0.0, 0.0]]), velocity_w=np.array([[0.0, SPEED, 0.0]]),
                    yaw_rate=np.zeros(1))
    flow = pixel_flow(frame.depth_m, slots, K, cam.T_ego_from_sensor_array, np.zeros(3), np.zeros(3), 0.0, movers)
    static, full = flow.static, flow.full
    assert np.array_equal(flow.actor, full[flow.rows, flow.cols]) and np.array_equal(flow.rows, np.nonzero(car)[0])
    assert np.abs(static).max() == 0.0  # the ego stands: the static world does not move in the image
    # World +y is the camera's -x; the car moves across the line of sight: du = -fx v / Z, dv ~ 0.
    expected = -K[0, 0] * SPEED / frame.depth_m[car]
    np.testing.assert_allclose(full[car][:, 0], expected, rtol=0.02)
    assert np.abs(full[car][:, 1]).max() < 0.05 * np.abs(expected).max()


def test_motion_blur_streaks_a_crossing_car_by_its_speed_and_never_moves_its_box(rig):
    state = _crossing()
    sharp, _ = _render(rig, None, state)
    exposure_ms = 20.0
    look = LookSettings(exposure_time_ms=(exposure_ms, exposure_ms))
    blurred, r = _render(rig, look, state)
    assert r.look.exposure_time_ms == exposure_ms and not r.look.is_plain
    assert np.array_equal(sharp.truth.boxes_xyxy_px, blurred.truth.boxes_xyxy_px)
    assert np.array_equal(sharp.truth.visible_px, blurred.truth.visible_px)
    x0, y0, x1, y1 = sharp.truth.boxes_xyxy_px[0].astype(int)
    K = rig.camera("camera_a").K
    rear = 20.0 - CAR_SIZE[0] / 2
    streak = K[0, 0] * SPEED / rear * exposure_ms * 1e-3  # px: the rear face's streak
    row = (y0 + y1) // 2
    changed = np.flatnonzero(np.abs(blurred.rgb[row].astype(int) - sharp.rgb[row]).sum(axis=1) > 6)
    # The smear reaches half a streak beyond each side of the sharp box (the exposure is centred).
    assert changed.min() == pytest.approx(x0 - streak / 2, abs=1.5)
    assert changed.max() == pytest.approx(x1 - 1 + streak / 2, abs=1.5)
    # Nothing moves (the car and the ego stand): the exposure changes nothing, byte for byte.
    standing, _ = _render(rig, look, _crossing(speed=0.0))
    assert np.array_equal(standing.rgb, _render(rig, None, _crossing(speed=0.0))[0].rgb)


def test_a_rolling_shutter_shears_a_crossing_car_and_its_box_with_it(rig):
    readout_ms, speed, ahead = 80.0, 20.0, 10.0  # the car near, fast and low in the image: a shear of pixels
    state = _crossing(speed=speed, ahead_m=ahead)
    glob, _ = _render(rig, None, state)
    look = LookSettings(rolling_shutter_ms=(readout_ms, readout_ms))
    rolled, r = _render(rig, look, state)
    assert r.look.rolling_shutter_ms == readout_ms
    a, b = glob.truth.boxes_xyxy_px[0], rolled.truth.boxes_xyxy_px[0]
    h = rig.camera("camera_a").image_size.height_px
    K = rig.camera("camera_a").K
    # Rows are read top to bottom around the middle row's time: a row's content is where the car was (or will
    # be) at its own time. Each of the car's rows moves by -px_s x delay(row); its left edge (on the depth
    # image, which the shutter moves with the pixels) shows it.
    box = glob.depth_m[int(a[1]):int(a[3]), int(a[0]):int(a[2])]
    body = float(box[box > 0].min())  # the rear face's depth (flat: one depth)

    def left_edge(frame, row):  # the car's rear face: the pixels at its depth
        return np.flatnonzero(np.abs(frame.depth_m[row] - body) < 0.05).min()

    rows = np.array([y for y in range(int(a[1]), int(a[3])) if (np.abs(glob.depth_m[y] - body) < 0.05).sum() > 10])
    assert len(rows) >= 10
    px_s = K[0, 0] * speed / body  # the rear face's image speed, -u
    moved = np.array([left_edge(rolled, y) - left_edge(glob, y) for y in rows])
    expected = -px_s * readout_ms * 1e-3 * ((rows + 0.5) / h - 0.5)
    np.testing.assert_allclose(moved, expected, atol=1.01)
    assert np.abs(expected).max() > 3.0 and np.ptp(moved) >= 1  # pixels moved by several, rows by differing shifts
    # The box is the moved pixels' box: it widens by the shear across its rows; its rows stay.
    assert b[1] == a[1] and b[3] == a[3]
    # (by the spread of the shifts over the rows where the car is widest: its body, not its roof)
    assert (b[2] - b[0]) - (a[2] - a[0]) == pytest.approx(np.ptp(expected), abs=1.0)
    assert b[0] < a[0]  # and sits where its pixels went: left, the way the car moves
    # The same look, seed and state: the same bytes.
    again, _ = _render(rig, look, state)
    assert np.array_equal(again.rgb, rolled.rgb) and np.array_equal(again.truth.boxes_xyxy_px[0], b)
    # Global shutter, no exposure blur: the plain frame.
    assert np.array_equal(_render(rig, LookSettings(), state)[0].rgb, glob.rgb)


def test_the_presets_draw_exposure_and_readout_within_their_ranges():
    for preset in ("plain", "varied", "randomised"):
        settings = LookSettings(preset=preset)
        for seed in range(10):
            look = draw_look(settings, np.random.default_rng(seed))
            lo, hi = settings.value("exposure_time_ms")
            assert lo <= look.exposure_time_ms <= hi
            lo, hi = settings.value("rolling_shutter_ms")
            assert lo <= look.rolling_shutter_ms <= hi
            assert "exposure_time_ms" in look.to_dict()
    assert draw_look(LookSettings(), np.random.default_rng(0)).exposure_time_ms == 0.0


def test_an_actor_the_rolling_shutter_carries_out_of_the_image_leaves_no_ghost():
    h, w = 60, 80
    image = np.full((h, w), 0.3, np.float32)
    slots = np.zeros((h, w), np.int32)
    image[40:50, 74:78] = 1.0  # low in the image (read late) and near the right edge, moving right fast
    slots[40:50, 74:78] = 1
    depth = np.where(slots == 1, 8.0, 40.0).astype(np.float32)
    static = np.zeros((h, w, 2), np.float32)
    full = static.copy()
    full[slots == 1, 0] = 2000.0
    shutter = rolling_shutter(FrameFlow.from_arrays(static, full, slots, 1), depth, 0.04)
    assert len(shutter.src) == 0 and shutter.moving.sum() == 40  # every pixel of it lands beyond the border
    out, labels = shutter.apply(image), shutter.apply(slots, nearest=True)
    assert not (labels == 1).any()
    np.testing.assert_allclose(out[40:50, 74:78], 0.3, atol=1e-5)  # its old place shows the background
