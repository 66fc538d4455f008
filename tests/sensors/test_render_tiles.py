"""The static world's roadside objects in tiles (issue 16, memory): a renderer holds only the tiles
within its far clip plane, a tile's mesh is the same whichever were built before it, and a frame
renders the same bytes whatever frames came before it. A straight 6 km road with rails, poles and
trees on both sides (48 tiles of 250 m), small images (rig scale 0.25)."""

from __future__ import annotations

import numpy as np
import pytest

from sensors.render.config import CameraSettings
from sensors.render.meshes import ROADSIDE_TILE_M, RoadsideTiles
from sensors.render.renderer import CameraRenderer
from sensors.rig import RigConfig, build_rig
from sim.state import CLASS_INDEX, ROADSIDE_KINDS, LaneMarking, StaticWorld, TrafficRun

LENGTH_M = 6000.0
#: Ego positions along the road of the three ticks (one second apart).
EGO_X = (0.0, 2500.0, 5000.0)


def long_world() -> StaticWorld:
    """The road along world x, objects every 50 m each side (a rail, a pole, a tree in turn) and one
    parked van (drawn as an actor, never part of a tile)."""
    half = 5.4
    road = np.array([[-50, -half, 0], [LENGTH_M, -half, 0], [LENGTH_M, half, 0], [-50, half, 0]], float)
    marks = [LaneMarking(np.array([[-50, y, 0], [LENGTH_M, y, 0]]), 0.15, False) for y in (-half, half)]
    kinds, poses, sizes = [], [], []
    shapes = {"guard_rail": (8.0, 0.3, 0.75), "pole": (0.25, 0.25, 8.0), "tree": (4.0, 4.0, 8.0)}
    for i, x in enumerate(np.arange(0.0, LENGTH_M, 50.0)):
        for side in (-1, 1):
            kind = ("guard_rail", "pole", "tree")[(i + (side > 0)) % 3]
            kinds.append(ROADSIDE_KINDS.index(kind))
            poses.append([x, side * (half + 2.0 + (kind == "tree") * 4.0), 0.0, 0.0])
            sizes.append(shapes[kind])
    kinds.append(ROADSIDE_KINDS.index("parked_vehicle"))
    poses.append([40.0, -half - 2.0, 0.0, 0.0])
    sizes.append((5.4, 2.0, 2.2))
    return StaticWorld(road_polygons=[road], lane_markings=marks, object_kinds=np.array(kinds, dtype=np.int64),
                       object_pose=np.array(poses, float), object_size_m=np.array(sizes, float),
                       bounds_m=(-50.0, -30.0, LENGTH_M, 30.0))


def long_run(world: StaticWorld) -> TrafficRun:
    """Three ticks: the ego at :data:`EGO_X`, one car 30 m ahead of it in the next lane."""
    t = np.arange(3, dtype=np.int64) * 1_000_000_000
    ego_pose = np.array([[x, 0.0, 0.0, 0.0] for x in EGO_X])
    pose = (ego_pose + np.array([30.0, 3.6, 0.0, 0.0]))[:, None, :]
    v = np.tile([2500.0, 0.0, 0.0], (3, 1))
    return TrafficRun(backend="synthetic", seed=5, tick_ns=1_000_000_000, times_ns=t,
                      actor_ids=np.array([1]), classes=np.array([CLASS_INDEX["car"]]),
                      size_m=np.array([[4.5, 1.8, 1.5]]), present=np.ones((3, 1), bool), pose=pose,
                      velocity_mps=v[:, None, :], yaw_rate_rad_s=np.zeros((3, 1)),
                      ego_size_m=np.array([4.6, 1.85, 1.5]),
                      ego_pose=ego_pose, ego_velocity_mps=v, ego_yaw_rate_rad_s=np.zeros(3), static_world=world)


@pytest.fixture(scope="module")
def world() -> StaticWorld:
    return long_world()


def test_tiles_partition_the_roadside_objects_and_bound_their_meshes(world: StaticWorld) -> None:
    tiles = RoadsideTiles.of(world, seed=3)
    rows = np.concatenate(tiles.members)
    parked = ROADSIDE_KINDS.index("parked_vehicle")
    expected = np.flatnonzero(world.object_kinds != parked)
    assert np.array_equal(np.sort(rows), expected)  # every scenery object once, the parked van in none
    assert len(tiles) == 48  # 24 cells of 250 m along x, on either side of y = 0
    for t in range(len(tiles)):
        lo, hi = tiles.mesh(t).bounds
        assert np.all(lo >= tiles.lo[t] - 1e-9) and np.all(hi <= tiles.hi[t] + 1e-9), t
        cells = np.floor(world.object_pose[tiles.members[t], :2] / ROADSIDE_TILE_M)
        assert np.all(cells == tiles.keys[t]), t
    near = tiles.near(np.array([0.0, 0.0, 1.5]), 600.0)
    assert set(near.tolist()) == {t for t in range(len(tiles)) if tiles.keys[t][0] in (-1, 0, 1, 2)}


def test_a_tile_mesh_does_not_depend_on_what_was_built_before(world: StaticWorld) -> None:
    first = RoadsideTiles.of(world, seed=3).mesh(7)
    tiles = RoadsideTiles.of(world, seed=3)
    for t in range(len(tiles)):
        tiles.mesh(t)
    again = tiles.mesh(7)
    assert np.array_equal(first.vertices, again.vertices) and np.array_equal(first.faces, again.faces)
    assert np.array_equal(first.visual.face_colors, again.visual.face_colors)
    other = RoadsideTiles.of(world, seed=4).mesh(7)
    assert not np.array_equal(first.visual.face_colors, other.visual.face_colors)  # the seed paints


def test_a_frame_is_the_same_whatever_came_before_and_far_tiles_leave_the_scene(world: StaticWorld) -> None:
    rig = build_rig(RigConfig(scale=0.25))
    run = long_run(world)
    settings = CameraSettings()
    states = [run.state_at(int(t)) for t in run.times_ns]
    camera = rig.cameras[1].name  # the long-focal camera: it sees furthest
    with CameraRenderer(rig, world, settings, seed=9) as sequence:
        for state in states:
            last = sequence.render(camera, state)
        held = sorted(sequence._tile_nodes)
        cam_m = np.array([EGO_X[-1], 0.0, 1.5])
        total = len(sequence._tiles)
        gap = np.maximum(np.maximum(sequence._tiles.lo[held] - cam_m, cam_m - sequence._tiles.hi[held]), 0.0)
    # Only the tiles near the last camera remain, none of the first kilometres'
    assert np.all(np.linalg.norm(gap, axis=1) <= settings.zfar_m + ROADSIDE_TILE_M + 5.0)
    assert 0 < len(held) < total
    with CameraRenderer(rig, world, settings, seed=9) as alone:
        only = alone.render(camera, states[-1])
    assert np.array_equal(last.rgb, only.rgb)
    assert np.array_equal(last.depth_m, only.depth_m)
    assert np.array_equal(last.truth.boxes_xyxy_px, only.truth.boxes_xyxy_px)
    assert len(last.truth.actor_ids) == 1  # the car ahead is drawn and has its truth
