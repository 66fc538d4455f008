"""Textures of the static world (issue 29 item 2, ``[look] textures``): plain untouched, byte for byte; procedural
asphalt that still reads as (grey) asphalt, facades with a window grid, worn markings on the same quads; random
textures fixed by the seed; truth that no texture moves. Images on arrays; the renderer on the small road of
test_render.py (rig scale 0.25) with a building beside it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rvd import geometry
from rvd.errors import ConfigError
from rvd.typed_config import from_dict
from sensors.render.look import PRESET_VALUES, LookSettings, draw_look
from sensors.render.meshes import RoadsideTiles, static_ground_parts
from sensors.render.textures import (
    ASPHALT_LANES,
    ASPHALT_PX,
    FACADE_CELLS,
    FACADE_PX,
    FACADE_STYLES,
    StaticTextures,
    asphalt_image,
    facade_image,
)
from sensors.rig import RigConfig, build_rig
from sim.state import ROADSIDE_KINDS, StaticWorld
from sim.streams import Stream, stream_rng
from tests.sensors.test_look import SCENE
from tests.sensors.test_render import CLEAN, T_cam_from_world, road_world

#: The road's mean under procedural textures stays within this share of plain's (it still reads as asphalt).
ROAD_MEAN_BAND = 0.08


def textured_world() -> StaticWorld:
    """test_render's road with a 30 m x 12 m x 15 m building 8 m right of it (its long side to the road)."""
    w = road_world()
    return StaticWorld(road_polygons=w.road_polygons, lane_markings=w.lane_markings,
                       object_kinds=np.append(w.object_kinds, ROADSIDE_KINDS.index("building")),
                       object_pose=np.vstack([w.object_pose, [40.0, -5.4 - 8.0 - 6.0, 0.0, 0.0]]),
                       object_size_m=np.vstack([w.object_size_m, [30.0, 12.0, 15.0]]), bounds_m=w.bounds_m)


# --------------------------------------------------------------------------- settings and images


@dataclasses.dataclass(frozen=True)
class _Holder:
    look: LookSettings | None = None


def test_the_textures_key_defaults_to_plain_and_each_preset_has_its_own():
    assert LookSettings().value("textures") == "plain"
    assert [PRESET_VALUES[p]["textures"] for p in ("plain", "varied", "randomised")] == ["plain", "procedural",
                                                                                         "random"]
    plain = draw_look(LookSettings(), np.random.default_rng(0))
    assert plain.textures == "plain" and plain.is_plain and plain.to_dict()["textures"] == "plain"
    textured = draw_look(LookSettings(textures="procedural"), np.random.default_rng(0))
    assert not textured.is_plain and textured.to_dict()["textures"] == "procedural"
    assert textured == dataclasses.replace(plain, textures="procedural")  # no draw: the rest is plain's
    assert draw_look(LookSettings(preset="randomised"), np.random.default_rng(1)).textures == "random"
    with pytest.raises(ConfigError, match=r"look\.textures"):
        from_dict(_Holder, {"look": {"textures": "photo"}}, file="s.toml")


def _autocorrelation_peak(profile: np.ndarray, lo: int, hi: int) -> int:
    x = profile - profile.mean()
    ac = np.fft.irfft(np.abs(np.fft.rfft(x)) ** 2, n=len(x))
    return lo + int(np.argmax(ac[lo:hi]))


@pytest.mark.parametrize("style", range(FACADE_STYLES))
def test_a_facade_is_a_grid_of_darker_windows_at_its_pitch(style):
    img = facade_image(np.random.default_rng(3), style)
    cell = FACADE_PX // FACADE_CELLS
    assert _autocorrelation_peak(img.mean(axis=0), cell // 2, 3 * cell // 2) == pytest.approx(cell, abs=2)
    assert _autocorrelation_peak(img.mean(axis=1), cell // 2, 3 * cell // 2) == pytest.approx(cell, abs=2)
    wall = np.percentile(img, 90)
    assert 0.85 < wall < 1.0
    glass = img < 0.5 * wall
    assert 0.1 < glass.mean() < 0.6  # windows: a good share of the facade, not all of it


def test_asphalt_is_grey_about_08_and_the_wheel_paths_run_in_every_lane():
    pitch = 3.6
    plain, paths = asphalt_image(np.random.default_rng(5), pitch, True)
    assert plain.shape == paths.shape == ASPHALT_PX
    assert 0.7 < plain.mean() < 0.9 and 0.05 < plain.std() < 0.2  # grain: a spread of +- 10 %
    rows_m = (np.arange(ASPHALT_PX[0]) + 0.5) * ASPHALT_LANES * pitch / ASPHALT_PX[0]
    off = np.abs(np.mod(rows_m, pitch) - pitch / 2)
    ratio = paths.mean(axis=1) / plain.mean(axis=1)
    wheels, centre = ratio[np.abs(off - 0.85) < 0.1], ratio[off < 0.1]
    assert wheels.mean() > 1.05 and centre.mean() < 0.97  # lighter wheel paths, a darker oil strip between
    for lane in range(ASPHALT_LANES):
        in_lane = (rows_m >= lane * pitch) & (rows_m < (lane + 1) * pitch) & (np.abs(off - 0.85) < 0.1)
        assert ratio[in_lane].mean() > 1.05


def test_random_textures_are_fixed_by_the_seed_and_differ_across_seeds():
    world = textured_world()
    a = StaticTextures.draw(7, "random", world)
    b = StaticTextures.draw(7, "random", world)
    c = StaticTextures.draw(8, "random", world)
    assert a.images.keys() == b.images.keys() == c.images.keys()
    for name in a.images:
        assert a.images[name].tobytes() == b.images[name].tobytes()
        assert a.images[name].tobytes() != c.images[name].tobytes()
        assert a.images[name].reshape(-1, 3).std(axis=0).max() > 20  # a pattern, not one colour
    assert a.repeats == b.repeats != c.repeats


@pytest.mark.parametrize("mode", ["procedural", "random"])
def test_every_face_is_in_exactly_one_skin_and_the_markings_keep_their_outline(mode):
    world = textured_world()
    parts = static_ground_parts(world, stream_rng(3, Stream.RENDER_STATIC_MESHES))
    tex = StaticTextures.draw(3, mode, world)
    mesh, skins = tex.ground(parts)
    faces = np.sort(np.concatenate([s.faces for s in skins]))
    assert np.array_equal(faces, np.arange(len(mesh.faces)))
    for s in skins:
        assert s.uv is None or (s.uv.shape == (3 * len(s.faces), 2) and np.isfinite(s.uv).all())
        assert s.colours is None or s.colours.shape == (len(s.faces), 3)
    marked = sum(m.area for k, m in parts if k == "marking")
    others = sum(m.area for k, m in parts if k != "marking")
    assert mesh.area == pytest.approx(marked + others, rel=1e-9)  # the same surface, cut into pieces
    tiles = RoadsideTiles.of(world, 3)
    for t in range(len(tiles)):
        tile_mesh, tile_skins = tex.tile(tiles, t)
        assert np.array_equal(tile_mesh.vertices, tiles.mesh(t).vertices)
        assert np.array_equal(np.sort(np.concatenate([s.faces for s in tile_skins])), np.arange(len(tile_mesh.faces)))
    if mode == "procedural":
        marking = next(s for s in skins if s.image is None)
        paint = next(m for k, m in parts if k == "marking").visual.face_colors[0, :3] / 255.0
        road = next(m for k, m in parts if k == "road").visual.face_colors[0, :3] / 255.0
        assert np.all(marking.colours <= np.maximum(paint, road) + 1e-9)
        assert np.all(marking.colours >= np.minimum(paint, road) - 1e-9)
        assert marking.colours[:, 0].std() > 0.02  # worn unevenly


# --------------------------------------------------------------------------- the renderer


@pytest.fixture(scope="module")
def rig():
    return build_rig(RigConfig(scale=0.25))


@pytest.fixture(scope="module")
def frames(rig):
    """One frame of camera A per texture setting (None: no look), of one state and seed."""
    from sensors.render.renderer import CameraRenderer

    out = {}
    for key, look in (("none", None), ("plain", LookSettings(textures="plain")),
                      ("procedural", LookSettings(textures="procedural")), ("random", LookSettings(textures="random")),
                      ("random again", LookSettings(textures="random"))):
        with CameraRenderer(rig, textured_world(), CLEAN, seed=5, look=look) as r:
            out[key] = r.render("camera_a", SCENE)
    return out


def _pixels(rig, frame, points_world: np.ndarray) -> np.ndarray:
    """The RGB (N, 3) of the pixels where world points (N, 3) show (those in the image and not hidden)."""
    uv, z = geometry.project_points(rig.camera("camera_a").K,
                                    geometry.transform_points(T_cam_from_world(rig, "camera_a"), points_world))
    h, w = frame.rgb.shape[:2]
    c, r = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    ok = (z > 0) & (c >= 0) & (c < w) & (r >= 0) & (r < h)
    c, r, z = c[ok], r[ok], z[ok]
    shown = np.abs(frame.depth_m[r, c] - z) < 0.05 * z
    return frame.rgb[r[shown], c[shown]]


def _road_points() -> np.ndarray:
    """Asphalt of the three lanes clear of the markings and the scene's actors."""
    pts = []
    for y0, x1 in ((0.0, 16.0), (3.6, 36.0), (-3.6, 36.0)):
        x, y = np.meshgrid(np.linspace(6.0, x1, 120), np.linspace(y0 - 1.3, y0 + 1.3, 40))
        pts.append(np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)]))
    return np.concatenate(pts)


def test_plain_textures_render_exactly_what_no_look_does(frames):
    assert np.array_equal(frames["none"].rgb, frames["plain"].rgb)


def test_procedural_asphalt_has_grain_and_keeps_its_mean(rig, frames):
    plain = _pixels(rig, frames["plain"], _road_points()).astype(np.float64)
    tex = _pixels(rig, frames["procedural"], _road_points()).astype(np.float64)
    assert len(plain) > 2000 and len(tex) > 2000
    luma_p, luma_t = plain.mean(axis=1), tex.mean(axis=1)
    assert luma_t.std() > luma_p.std() + 2.0  # grain, repairs and wheel paths (plain: one flat colour)
    assert abs(luma_t.mean() / luma_p.mean() - 1.0) < ROAD_MEAN_BAND


def test_a_procedural_facade_shows_dark_windows(rig, frames):
    x, z = np.meshgrid(np.linspace(27.0, 53.0, 80), np.linspace(1.0, 13.5, 40))
    face = np.column_stack([x.ravel(), np.full(x.size, -5.4 - 8.0 + 0.05), z.ravel()])
    plain = _pixels(rig, frames["plain"], face).mean(axis=1)
    tex = _pixels(rig, frames["procedural"], face).mean(axis=1)
    assert len(plain) > 500 and len(tex) > 500
    def flat(v: np.ndarray) -> float:
        return float(np.mean(np.abs(v - np.median(v)) < 3.0))

    assert flat(plain) > 0.95  # one wall colour (but at its edges)
    assert flat(tex) < 0.5 and np.mean(tex < 0.6 * np.median(tex)) > 0.08  # the wall and its glass


def test_random_textures_are_the_same_bytes_for_one_seed(frames):
    assert np.array_equal(frames["random"].rgb, frames["random again"].rgb)
    assert not np.array_equal(frames["random"].rgb, frames["plain"].rgb)


def test_no_texture_moves_a_truth_box(frames):
    a = frames["plain"].truth
    assert len(a.actor_ids) >= 3
    for key in ("procedural", "random"):
        b = frames[key].truth
        assert np.array_equal(a.actor_ids, b.actor_ids)
        assert np.array_equal(a.boxes_xyxy_px, b.boxes_xyxy_px)
        assert np.array_equal(a.visible_px, b.visible_px) and np.array_equal(a.visibility, b.visibility)
        assert np.array_equal(a.truncation, b.truncation)


def test_textured_drives_on_pooled_contexts_render_the_bytes_of_fresh_ones(rig, frames):
    """A pooled context keeps its compiled (textured) shaders, never a drive's textures."""
    from sensors.render.contexts import release_cached_renderers
    from sensors.render.renderer import CameraRenderer

    try:
        for key, seed in (("random", 9), ("procedural", 5)):  # another drive on the pool first, then this one
            with CameraRenderer(rig, textured_world(), CLEAN, seed=seed, look=LookSettings(textures=key),
                                reuse_contexts=True) as r:
                pooled = r.render("camera_a", SCENE)
        assert np.array_equal(pooled.rgb, frames["procedural"].rgb)
    finally:
        release_cached_renderers()
