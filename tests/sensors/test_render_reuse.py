"""GL contexts reused between the drives of one process (issue 14): a drive renders the same images
and truth, byte for byte, whether it is the process's first or follows drives of other seeds, worlds
and rigs; the pool is hit by the same rig and missed by another; releasing it frees the contexts and
rendering goes on. Small images (rig scale 0.25), synthetic traffic, a few frames."""

from __future__ import annotations

import dataclasses
from collections.abc import Hashable
from typing import Any

import numpy as np
import pytest

from harness.camera_stage import PyrenderCameras, default_cameras
from sensors.render.config import CameraSettings
from sensors.render.contexts import ContextPool, release_cached_renderers, render_cache_info
from sensors.rig import RigConfig, build_rig
from sim.state import CLASS_INDEX, ROADSIDE_KINDS, LaneMarking, StaticWorld, TrafficRun

CAR, TRUCK, VAN = CLASS_INDEX["car"], CLASS_INDEX["truck"], CLASS_INDEX["van"]
TICK_NS = 100_000_000
FRAMES_NS = (0, 330_000_000, 660_000_000)


def world(length_m: float, objects: list[tuple[str, tuple[float, float], tuple[float, float, float]]]
          ) -> StaticWorld:
    """A straight 3-lane road along world x with roadside ``objects`` (kind, (x, y), size (l, w, h) m)."""
    w = 3 * 3.6
    road = np.array([[-50, -w / 2, 0], [length_m, -w / 2, 0], [length_m, w / 2, 0], [-50, w / 2, 0]], float)
    marks = [LaneMarking(np.array([[-50, y, 0], [length_m, y, 0]]), 0.15, abs(y) < 5)
             for y in (-w / 2, -w / 2 + 3.6, w / 2 - 3.6, w / 2)]
    return StaticWorld(road_polygons=[road], lane_markings=marks,
                       object_kinds=np.array([ROADSIDE_KINDS.index(k) for k, _, _ in objects], dtype=np.int64),
                       object_pose=np.array([[x, y, 0.0, 0.0] for _, (x, y), _ in objects], float).reshape(-1, 4),
                       object_size_m=np.array([s for _, _, s in objects], float).reshape(-1, 3),
                       bounds_m=(-50.0, -20.0, length_m, 20.0))


#: Drive X: trees, a sign and a parked van beside the road; drive Y: a longer, bare road.
WORLD_X = world(400.0, [("tree", (30.0, 13.4), (4.0, 4.0, 8.0)), ("tree", (70.0, 13.4), (4.0, 4.0, 8.0)),
                        ("sign", (25.0, -7.4), (0.12, 1.0, 2.8)), ("parked_vehicle", (40.0, -7.5), (5.4, 2.0, 2.2))])
WORLD_Y = world(900.0, [("pole", (50.0, -8.0), (0.25, 0.25, 8.0))])


def traffic(seed: int, static_world: StaticWorld, actors: list[tuple[int, int, float, float, tuple]]) -> TrafficRun:
    """One second of traffic: the ego at 20 m/s along x, each actor (id, class, x0, y, size) at 15 m/s."""
    t = np.arange(11, dtype=np.int64) * TICK_NS
    s = t / 1e9
    n = len(actors)
    pose = np.zeros((len(t), n, 4))
    for k, (_, _, x0, y, _) in enumerate(actors):
        pose[:, k, 0], pose[:, k, 1] = x0 + 15.0 * s, y
    ego_pose = np.column_stack([20.0 * s, np.zeros_like(s), np.zeros_like(s), np.zeros_like(s)])
    return TrafficRun(
        backend="synthetic", seed=seed, tick_ns=TICK_NS, times_ns=t,
        actor_ids=np.array([a[0] for a in actors], dtype=np.int64),
        classes=np.array([a[1] for a in actors], dtype=np.int64),
        size_m=np.array([a[4] for a in actors], float).reshape(-1, 3),
        present=np.ones((len(t), n), bool), pose=pose,
        velocity_mps=np.tile([15.0, 0.0, 0.0], (len(t), n, 1)), yaw_rate_rad_s=np.zeros((len(t), n)),
        ego_size_m=np.array([4.6, 1.85, 1.5]), ego_pose=ego_pose,
        ego_velocity_mps=np.tile([20.0, 0.0, 0.0], (len(t), 1)), ego_yaw_rate_rad_s=np.zeros(len(t)),
        static_world=static_world)


RUN_X = traffic(11, WORLD_X, [(1, CAR, 22.0, 0.0, (4.5, 1.8, 1.5)), (2, TRUCK, 35.0, 3.6, (12.0, 2.5, 3.8)),
                              (3, CAR, 48.0, -3.6, (4.4, 1.8, 1.45))])
RUN_Y = traffic(12, WORLD_Y, [(1, VAN, 18.0, -3.6, (5.2, 2.0, 2.3)), (7, CAR, 30.0, 0.0, (4.2, 1.7, 1.4))])


@pytest.fixture(scope="module")
def rig() -> Any:
    return build_rig(RigConfig(scale=0.25))


def record(factory: Any, rig: Any, run: TrafficRun, settings: CameraSettings | None = None
           ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The camera stage of one drive from ``factory``: every camera's shots at :data:`FRAMES_NS`, and the
    conditions; closed afterwards."""
    stage = factory(rig, run, settings or CameraSettings(), run.seed)
    try:
        shots = [stage.render(run.state_at(t)) for t in FRAMES_NS]
        return shots, stage.conditions()
    finally:
        stage.close()


def assert_same_drive(a: tuple[list[dict[str, Any]], dict[str, Any]], b: tuple[list[dict[str, Any]], dict[str, Any]]
                      ) -> None:
    """Byte for byte: every camera's RGB, truth columns and clutter boxes of every frame; the conditions."""
    (shots_a, cond_a), (shots_b, cond_b) = a, b
    assert cond_a == cond_b
    assert len(shots_a) == len(shots_b)
    for frame_a, frame_b in zip(shots_a, shots_b, strict=True):
        assert frame_a.keys() == frame_b.keys()
        for name, sa in frame_a.items():
            sb = frame_b[name]
            assert sa.rgb.dtype == sb.rgb.dtype == np.uint8 and sa.rgb.shape == sb.rgb.shape
            assert sa.rgb.tobytes() == sb.rgb.tobytes(), name
            assert sa.truth.keys() == sb.truth.keys()
            for col, va in sa.truth.items():
                vb = sb.truth[col]
                assert va.dtype == vb.dtype and va.shape == vb.shape and va.tobytes() == vb.tobytes(), (name, col)
            assert sa.clutter_boxes_xyxy_px.tobytes() == sb.clutter_boxes_xyxy_px.tobytes()


def test_a_drive_renders_the_same_after_other_drives_in_the_process(rig: Any) -> None:
    """Drive X in a fresh pool, then Y (other seed, world and actors), a drive of another rig, and X again
    on the reused contexts: X's images and truth are the same bytes, and so are Y's against Y on fresh
    contexts; and all of it equals the renderer on contexts of its own (``reuse_contexts=False``)."""
    release_cached_renderers()
    hits0 = render_cache_info().hits
    x_fresh = record(default_cameras, rig, RUN_X)
    y_after_x = record(default_cameras, rig, RUN_Y)
    record(default_cameras, build_rig(RigConfig(scale=0.125, stereo=True)), RUN_Y)  # another rig in between
    x_after = record(default_cameras, rig, RUN_X)
    # Y, the other rig's drive (its sizes on framebuffers of their own) and the second X drew on X's contexts.
    assert render_cache_info().hits - hits0 == 3
    assert_same_drive(x_after, x_fresh)
    release_cached_renderers()
    assert_same_drive(y_after_x, record(default_cameras, rig, RUN_Y))
    own = record(lambda *a: PyrenderCameras(*a, reuse_contexts=False), rig, RUN_X)
    assert_same_drive(own, x_fresh)
    # The drives differ where they should: the test would not pass on an image left over from another drive.
    assert x_fresh[0][0]["camera_a"].rgb.tobytes() != y_after_x[0][0]["camera_a"].rgb.tobytes()
    assert sorted(x_fresh[0][0]["camera_a"].truth["actor_id"].tolist()) == [-4, 1, 2, 3]  # the parked van: -1 - 3


def test_the_pool_is_hit_by_any_rig_and_missed_by_another_solo_viewport(rig: Any) -> None:
    from sensors.render.renderer import CameraRenderer

    release_cached_renderers()
    info0 = render_cache_info()
    r1 = CameraRenderer(rig, WORLD_X, seed=1, reuse_contexts=True)
    contexts = r1._contexts
    r1.render("camera_a", RUN_X.state_at(0))
    r1.close()
    assert contexts is not None and contexts.main is not None
    # Closing wiped the drive from the contexts: no mesh of it stays uploaded, none is drawn unlit.
    assert contexts.main._renderer._meshes == set() and contexts.solo._renderer._meshes == set()
    assert contexts.main._renderer.baked_primitive_ids == frozenset()
    info = render_cache_info()
    assert (info.misses - info0.misses, info.hits - info0.hits, info.idle, info.lent) == (1, 0, 1, 0)

    # Same rig and solo viewport, other seed, world and settings that do not shape the contexts: the same entry.
    with CameraRenderer(rig, WORLD_Y, CameraSettings(zfar_m=1500.0, noise_sigma=(0.0, 0.0)), seed=2,
                        reuse_contexts=True) as r2:
        assert r2._contexts is contexts and render_cache_info().lent == 1
        # A second renderer alive at the same time never shares them: it gets an entry of its own.
        with CameraRenderer(rig, WORLD_X, seed=3, reuse_contexts=True) as r3:
            assert r3._contexts is not contexts
    # Another image size, another rig (a stereo one): the same entry (framebuffers per size, rays per
    # calibration), each frame the size of its camera; another solo viewport: a new entry.
    for other_rig in (build_rig(RigConfig(scale=0.125)), build_rig(RigConfig(scale=0.25, stereo=True))):
        with CameraRenderer(other_rig, WORLD_X, seed=1, reuse_contexts=True) as r:
            assert r._contexts is contexts
            for cam in other_rig.cameras:
                size = cam.image_size
                assert r.render(cam.name, RUN_X.state_at(0)).rgb.shape == (size.height_px, size.width_px, 3)
    with CameraRenderer(rig, WORLD_X, CameraSettings(solo_viewport_px=64), seed=1, reuse_contexts=True) as r:
        assert r._contexts is not contexts and r._solo_renderer.viewport_width == 64
    info = render_cache_info()
    assert (info.misses - info0.misses, info.hits - info0.hits) == (1 + 1 + 1, 1 + 2)
    # A renderer of its own does not touch the pool.
    with CameraRenderer(rig, WORLD_X, seed=1) as own:
        assert own._contexts is not contexts
    assert render_cache_info().misses == info.misses
    release_cached_renderers()


def test_release_frees_the_contexts_and_rendering_goes_on(rig: Any) -> None:
    from sensors.render.renderer import CameraRenderer

    state = RUN_X.state_at(330_000_000)
    release_cached_renderers()
    with CameraRenderer(rig, WORLD_X, seed=4, reuse_contexts=True) as r:
        before = r.render("camera_b", state)
        contexts = r._contexts
    assert render_cache_info().idle == 1
    assert release_cached_renderers() == 1
    assert render_cache_info().idle == 0
    assert contexts is not None and contexts.main is None and contexts.solo is None  # destroyed
    # Released while a renderer holds its contexts: that renderer goes on, and hands them back on close.
    with CameraRenderer(rig, WORLD_X, seed=4, reuse_contexts=True) as r:
        assert r._contexts is not contexts
        assert release_cached_renderers() == 0
        after = r.render("camera_b", state)
    assert before.rgb.tobytes() == after.rgb.tobytes()
    assert before.depth_m.tobytes() == after.depth_m.tobytes()
    assert before.truth.boxes_xyxy_px.tobytes() == after.truth.boxes_xyxy_px.tobytes()
    assert render_cache_info().idle == 1
    release_cached_renderers()


@dataclasses.dataclass(eq=False)
class FakeContexts:
    key: Hashable
    cleared: int = 0
    destroyed: bool = False

    def clear(self) -> None:
        self.cleared += 1

    def destroy(self) -> None:
        self.destroyed = True


def test_pool_bookkeeping_eviction_closing_and_fork() -> None:
    """Without GL: entries are lent one at a time, wiped when given back, the oldest idle one is destroyed
    past the limit, a closed pool destroys what comes back, and after a fork nothing inherited is touched."""
    pool = ContextPool(max_idle=2)
    a = pool.acquire("k", lambda: FakeContexts("k"))
    b = pool.acquire("k", lambda: FakeContexts("k"))
    assert a is not b
    for e in (a, b):
        pool.give_back(e)
    assert a.cleared == b.cleared == 1 and pool.info().idle == 2
    assert pool.acquire("k", lambda: FakeContexts("k")) is b  # the most recently returned first
    c = pool.acquire("other", lambda: FakeContexts("other"))
    pool.give_back(c)
    pool.give_back(b)  # three idle: the oldest (a) goes
    assert a.destroyed and not b.destroyed and not c.destroyed and pool.info().idle == 2
    pool.give_back(b)  # twice: ignored
    assert b.cleared == 2
    assert pool.release(close=True) == 2 and b.destroyed and c.destroyed
    d = pool.acquire("k", lambda: FakeContexts("k"))
    pool.give_back(d)
    assert d.destroyed and pool.info().idle == 0  # closed: nothing is kept any more
    # A forked child forgets what it inherited without destroying it (the EGL state is the parent's).
    child = ContextPool()
    e = child.acquire("k", lambda: FakeContexts("k"))
    f = child.acquire("k", lambda: FakeContexts("k"))
    child.give_back(f)
    child.forget_inherited()
    child.give_back(e)
    assert child.info() == dataclasses.replace(child.info(), idle=0, lent=0)
    assert not e.destroyed and not f.destroyed and e.cleared == 0


def test_guard_rail_segments_are_built_once_per_size_and_bit_for_bit_as_from_their_boxes() -> None:
    """A rail segment's shape depends on its size alone, so it is built once per process and painted per
    object: vertices, faces and face colours equal, to the bit, the segment built from its boxes, and the
    generator is drawn exactly as before (the next draw agrees)."""
    from sensors.render.meshes import _fit, _guard_rail_shape, _merge, box, roadside_mesh

    kind = ROADSIDE_KINDS.index("guard_rail")
    hits0 = _guard_rail_shape.cache_info().hits
    for k, size in enumerate([(7.994492620873, 0.3, 0.75), (8.0, 0.3, 0.75), (7.994492620873, 0.3, 0.75),
                              (3.1, 0.25, 0.8)]):
        ln, w, h = size
        rng_ref = np.random.default_rng([k, 1])
        steel = np.array([0.62, 0.63, 0.65]) * rng_ref.uniform(0.85, 1.1)
        parts = [box((-ln / 2, -w / 2, h - 0.33), (ln / 2, w / 2, h), steel)]
        parts += [box((x - 0.06, -0.06, 0.0), (x + 0.06, 0.06, h - 0.33), steel * 0.7)
                  for x in np.arange(-ln / 2 + 0.5, ln / 2, 2.0)]
        ref = _fit(_merge(parts), np.array([ln, w, h]))
        rng = np.random.default_rng([k, 1])
        got = roadside_mesh(kind, np.array(size), rng)
        for a, b in ((got.vertices, ref.vertices), (got.faces, ref.faces),
                     (got.visual.face_colors, ref.visual.face_colors)):
            assert np.asarray(a).dtype == np.asarray(b).dtype and np.asarray(a).tobytes() == np.asarray(b).tobytes()
        assert rng.uniform() == rng_ref.uniform()
        got.apply_translation([1.0, 0.0, 0.0])  # a caller moving its copy does not move the shape built once
    assert _guard_rail_shape.cache_info().hits - hits0 >= 1  # the repeated size
    assert np.asarray(roadside_mesh(kind, np.array([8.0, 0.3, 0.75]), rng).vertices).min(axis=0)[0] == -4.0


def test_drives_of_a_look_that_draws_each_its_own_lens_share_the_pooled_contexts(rig: Any) -> None:
    """The varied look draws each drive's lens (so each drive's canvases have their own sizes): a worker's
    following drives still draw on the contexts its first built."""
    from sensors.render.look import LookSettings
    from sensors.render.renderer import CameraRenderer

    release_cached_renderers()
    info0 = render_cache_info()
    sizes = set()
    for seed in (1, 2, 3):
        with CameraRenderer(rig, WORLD_X, seed=seed, reuse_contexts=True, look=LookSettings(preset="varied")) as r:
            r.render("camera_a", RUN_X.state_at(0))
            sizes.add(tuple(r._renderer._renderer._main_fb_dims))
    info = render_cache_info()
    assert len(sizes) >= 2  # lenses of their own: canvases of other sizes
    assert (info.misses - info0.misses, info.hits - info0.hits) == (1, 2)
    release_cached_renderers()
