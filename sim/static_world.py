"""The static world the cameras and the radar see: road surface, lane markings and
roadside objects, placed from a network's geometry and a seed (per :class:`WorldConfig`).

Backends describe their road as :class:`RoadGeometry` (polygons, marking polylines and
roadside lines, all world frame, metres); :func:`build_static_world` scatters roadside
objects along the roadside lines at the configured densities and keeps only those whose
footprint stays clear of every road and sidewalk polygon and of the objects placed
before them. A rasterised occupancy mask (0.5 m cells, coarser beyond ~50 M cells) makes those tests cheap.

Roadside objects are the cameras' visual clutter and the radar's stationary clutter
(issue 3). Their boxes: a guard rail is a run of 8 m segments; a sign's length is its
plate's thickness along its yaw (the plate faces traffic); a tree's box bounds trunk
and crown. Sizes and distances from the road edge are in :data:`ROADSIDE_SPECS`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.actors import CLASS_SIZE_RANGES_M
from sim.config import WorldConfig
from sim.state import ROADSIDE_KINDS, LaneMarking, StaticWorld

#: Raster cell of the occupancy mask, metres.
_CELL_M = 0.5
#: Clearance kept between a roadside object and any road or other object, metres.
_CLEARANCE_M = 0.3
#: Guard-rail segment length, metres.
GUARD_RAIL_SEGMENT_M = 8.0


@dataclass(frozen=True)
class RoadsideSpec:
    """Where and how big one kind of roadside object is. Ranges are (lo, hi), metres:
    ``gap_m`` from the road edge to the object's near side; ``size_m`` per axis
    (length along the object's yaw, width, height). ``along_road``: yaw follows the road
    (else it is drawn uniformly)."""

    gap_m: tuple[float, float]
    size_m: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
    along_road: bool


ROADSIDE_SPECS: dict[str, RoadsideSpec] = {
    "guard_rail": RoadsideSpec((0.8, 0.8), ((GUARD_RAIL_SEGMENT_M, GUARD_RAIL_SEGMENT_M), (0.3, 0.3),
                                            (0.75, 0.75)), True),
    "pole": RoadsideSpec((1.5, 3.0), ((0.25, 0.25), (0.25, 0.25), (6.0, 10.0)), True),
    "sign": RoadsideSpec((1.8, 3.5), ((0.12, 0.12), (0.6, 1.2), (2.2, 3.2)), True),
    "tree": RoadsideSpec((2.0, 8.0), ((2.5, 6.0), (2.5, 6.0), (4.0, 12.0)), False),
    "building": RoadsideSpec((4.0, 12.0), ((10.0, 25.0), (8.0, 16.0), (5.0, 18.0)), True),
    "parked_vehicle": RoadsideSpec((0.1, 0.4), CLASS_SIZE_RANGES_M["car"], True),
}

#: Kinds in the order they are placed (big and constrained first).
_PLACE_ORDER: tuple[str, ...] = ("building", "parked_vehicle", "sign", "pole", "tree")
_DENSITY_FIELD = {"pole": "poles_per_km", "sign": "signs_per_km", "tree": "trees_per_km",
                  "building": "buildings_per_km", "parked_vehicle": "parked_vehicles_per_km"}


@dataclass(frozen=True)
class RoadGeometry:
    """A backend's road, world frame, metres (x, y; the ground is z = 0).

    ``road_polygons`` and ``sidewalk_polygons``: (M, 2) simple polygons.
    ``markings``: (polyline (M, 2), dashed). ``roadside``: (M, 2) polylines along a road
    edge with the outside of the road on their right; objects are placed there.
    ``guard_rail_lines``: the roadside lines (same convention) that get guard rails.
    ``fixed_objects``: objects the network's file places (an OSM file's buildings and trees), each
    (kind, pose (4,) x y z yaw, size (3,)); they come before the drawn ones.
    """

    road_polygons: list[np.ndarray]
    markings: list[tuple[np.ndarray, bool]] = field(default_factory=list)
    roadside: list[np.ndarray] = field(default_factory=list)
    sidewalk_polygons: list[np.ndarray] = field(default_factory=list)
    guard_rail_lines: list[np.ndarray] = field(default_factory=list)
    fixed_objects: list[tuple[str, np.ndarray, np.ndarray]] = field(default_factory=list)


# ----------------------------------------------------------------------------- geometry

def ccw(polygon: np.ndarray) -> np.ndarray:
    """The polygon (M, 2+) counter-clockwise seen from above (shoelace sign)."""
    p = np.asarray(polygon, dtype=np.float64)
    x, y = p[:, 0], p[:, 1]
    area2 = np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    return p if area2 >= 0 else p[::-1].copy()


def offset_polyline(points: np.ndarray, offset_m: float) -> np.ndarray:
    """(M, 2) polyline shifted by ``offset_m`` to its left (negative: right), mitred joints."""
    p = np.asarray(points, dtype=np.float64)[:, :2]
    d = np.diff(p, axis=0)
    seg = np.linalg.norm(d, axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    p = p[keep]
    d = np.diff(p, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)  # left normals per segment
    vn = np.empty_like(p)
    vn[0], vn[-1] = n[0], n[-1]
    if len(p) > 2:
        m = n[:-1] + n[1:]
        m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-9)
        cos_half = np.maximum(np.sum(m * n[1:], axis=1, keepdims=True), 0.3)  # cap sharp mitres
        vn[1:-1] = m / cos_half
    return p + offset_m * vn


def resample(points: np.ndarray, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (K, 2) and headings (K,) rad at arc lengths ``s_m`` along a polyline."""
    p = np.asarray(points, dtype=np.float64)[:, :2]
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.clip(s_m, 0.0, cum[-1])
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    t = (s - cum[i]) / np.maximum(seg[i], 1e-12)
    xy = p[i] + t[:, None] * (p[i + 1] - p[i])
    d = p[i + 1] - p[i]
    return xy, np.arctan2(d[:, 1], d[:, 0])


def polyline_length(points: np.ndarray) -> float:
    p = np.asarray(points, dtype=np.float64)[:, :2]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def box_corners(pose: np.ndarray, size_m: np.ndarray) -> np.ndarray:
    """(K, 4, 2) footprint corners of boxes with pose (K, >=4: x, y, z, yaw), size (K, >=2)."""
    pose = np.atleast_2d(pose)
    size_m = np.atleast_2d(size_m)
    c, s = np.cos(pose[:, 3]), np.sin(pose[:, 3])
    hl, hw = 0.5 * size_m[:, 0], 0.5 * size_m[:, 1]
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)  # CCW
    lx = local[None, :, 0] * hl[:, None]
    ly = local[None, :, 1] * hw[:, None]
    x = pose[:, None, 0] + c[:, None] * lx - s[:, None] * ly
    y = pose[:, None, 1] + s[:, None] * lx + c[:, None] * ly
    return np.stack([x, y], axis=2)


def points_in_polygons(xy: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """(n,) bool: which points lie inside any of the polygons (even-odd rule)."""
    # matplotlib loads only when a figure is drawn (a heavy import).
    from matplotlib.path import Path

    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    inside = np.zeros(len(xy), dtype=bool)
    for poly in polygons:
        p = np.asarray(poly)[:, :2]
        lo, hi = p.min(axis=0), p.max(axis=0)
        cand = np.all((xy >= lo) & (xy <= hi), axis=1) & ~inside
        if cand.any():
            inside[cand] = Path(p).contains_points(xy[cand])
    return inside


def on_road(world: StaticWorld, xy_m: np.ndarray) -> np.ndarray:
    """(n,) bool: which world points (n, 2+) lie on the road surface of ``world``."""
    return points_in_polygons(np.asarray(xy_m)[..., :2], world.road_polygons)


# ----------------------------------------------------------------------------- occupancy

class _Occupancy:
    """A boolean raster over the world: road, sidewalks and placed objects."""

    def __init__(self, bounds: tuple[float, float, float, float]) -> None:
        margin = 50.0
        self.x0, self.y0 = bounds[0] - margin, bounds[1] - margin
        span_x, span_y = bounds[2] - bounds[0] + 2 * margin, bounds[3] - bounds[1] + 2 * margin
        # coarser cells for very large networks, so the mask stays under ~50 M cells
        self.cell_m = max(_CELL_M, float(np.sqrt(span_x * span_y / 50e6)))
        w = int(np.ceil(span_x / self.cell_m)) + 1
        h = int(np.ceil(span_y / self.cell_m)) + 1
        self.mask = np.zeros((h, w), dtype=np.uint8)

    def _px(self, xy: np.ndarray) -> np.ndarray:
        # 4 fractional bits for cv2's sub-pixel fill
        return np.round((np.asarray(xy)[..., :2] - [self.x0, self.y0]) / self.cell_m * 16).astype(np.int32)

    def fill(self, polygons: list[np.ndarray], grow_m: float = 0.0) -> None:
        # OpenCV loads only when an image is encoded, decoded or drawn (a heavy import).
        import cv2

        if not polygons:
            return
        cv2.fillPoly(self.mask, [self._px(p) for p in polygons], 1, lineType=cv2.LINE_8, shift=4)
        if grow_m > 0:
            r = int(np.ceil(grow_m / self.cell_m))
            self.mask = cv2.dilate(self.mask, np.ones((2 * r + 1, 2 * r + 1), np.uint8))

    def free(self, corners: np.ndarray) -> bool:
        """True if a box (4, 2 corners), grown by the clearance, covers no occupied cell."""
        # OpenCV loads only when an image is encoded, decoded or drawn (a heavy import).
        import cv2

        c = corners.mean(axis=0)
        grown = corners + np.sign(corners - c) * _CLEARANCE_M
        px = self._px(grown)
        x0, y0 = np.maximum(px.min(axis=0) >> 4, 0)
        x1, y1 = (px.max(axis=0) >> 4) + 2
        h, w = self.mask.shape
        if x1 <= 0 or y1 <= 0 or x0 >= w or y0 >= h:
            return False
        x1, y1 = min(x1, w), min(y1, h)
        window = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
        cv2.fillPoly(window, [px - [x0 << 4, y0 << 4]], 1, lineType=cv2.LINE_8, shift=4)
        return not np.any(window & self.mask[y0:y1, x0:x1])


# ----------------------------------------------------------------------------- placement

def _sample_along(lines: list[np.ndarray], per_km: float, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poisson-many positions uniformly along the lines: (K, 2) points, (K,) heading,
    (K,) line index."""
    pts, yaws, which = [], [], []
    for li, line in enumerate(lines):
        length = polyline_length(line)
        k = int(rng.poisson(per_km * length / 1000.0)) if per_km > 0 else 0
        if k == 0:
            continue
        s = np.sort(rng.uniform(0.0, length, size=k))
        xy, yaw = resample(line, s)
        pts.append(xy)
        yaws.append(yaw)
        which.append(np.full(k, li))
    if not pts:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.int64)
    return np.concatenate(pts), np.concatenate(yaws), np.concatenate(which)


def _guard_rails(lines: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Poses (K, 4) and sizes (K, 3) of guard-rail segments along the lines (outside on
    the right), each about GUARD_RAIL_SEGMENT_M long, following curves chord by chord."""
    spec = ROADSIDE_SPECS["guard_rail"]
    poses, sizes = [], []
    width, height = spec.size_m[1][0], spec.size_m[2][0]
    for line in lines:
        rail = offset_polyline(line, -(spec.gap_m[0] + width / 2))
        length = polyline_length(rail)
        n = max(int(np.ceil(length / GUARD_RAIL_SEGMENT_M)), 1)
        ends, _ = resample(rail, np.linspace(0.0, length, n + 1))
        mid = 0.5 * (ends[1:] + ends[:-1])
        d = ends[1:] - ends[:-1]
        seg = np.linalg.norm(d, axis=1)
        ok = seg > 0.5
        yaw = np.arctan2(d[:, 1], d[:, 0])
        poses.append(np.column_stack([mid, np.zeros(n), yaw])[ok])
        sizes.append(np.column_stack([seg, np.full(n, width), np.full(n, height)])[ok])
    if not poses:
        return np.zeros((0, 4)), np.zeros((0, 3))
    return np.concatenate(poses), np.concatenate(sizes)


def _place_kind(kind: str, road: RoadGeometry, per_km: float, occ: _Occupancy, rng: np.random.Generator
                ) -> tuple[np.ndarray, np.ndarray] | None:
    """Objects of ``kind`` drawn along the roadside at ``per_km``, kept where ``occ`` is free (and
    then marked taken, one after the other): (poses (M, 4), sizes (M, 3)), or None when none was drawn."""
    spec = ROADSIDE_SPECS[kind]
    xy, heading, _ = _sample_along(road.roadside, per_km, rng)
    k = len(xy)
    if k == 0:
        return None
    lo = np.array([r[0] for r in spec.size_m])
    hi = np.array([r[1] for r in spec.size_m])
    size = lo + rng.random((k, 3)) * (hi - lo)
    if kind == "tree":
        size[:, 1] = size[:, 0]  # round crowns
    gap = rng.uniform(spec.gap_m[0], spec.gap_m[1], size=k)
    yaw = heading if spec.along_road else rng.uniform(-np.pi, np.pi, size=k)
    # distance from the road edge to the centre: the gap plus half the extent across the road
    across = 0.5 * size[:, 1] if spec.along_road else 0.5 * size[:, 0]
    out = gap + across
    right = np.stack([np.sin(heading), -np.cos(heading)], axis=1)
    centre = xy + out[:, None] * right
    pose = np.column_stack([centre, np.zeros(k), yaw])
    corners = box_corners(pose, size)
    keep = np.zeros(k, dtype=bool)
    for i in range(k):  # sequential: each accepted object blocks the next ones
        if occ.free(corners[i]):
            keep[i] = True
            occ.fill([corners[i]])
    return pose[keep], size[keep]


def build_static_world(road: RoadGeometry, config: WorldConfig, rng: np.random.Generator) -> StaticWorld:
    """The :class:`StaticWorld` of ``road``, roadside objects drawn with ``rng``.

    Every object's footprint (grown by 0.3 m) is clear of the road, the sidewalks and
    the objects placed before it; candidates that are not are dropped, so densities
    are upper bounds near junctions. Deterministic for a given ``rng`` state.
    """
    road_polys = [ccw(np.column_stack([p[:, 0], p[:, 1], np.zeros(len(p))])) for p in road.road_polygons]
    side_polys = [ccw(np.column_stack([p[:, 0], p[:, 1], np.zeros(len(p))])) for p in road.sidewalk_polygons]
    all_xy = np.concatenate([p[:, :2] for p in road_polys + side_polys]) if road_polys else np.zeros((1, 2))
    bounds = (float(all_xy[:, 0].min()) - 40, float(all_xy[:, 1].min()) - 40,
              float(all_xy[:, 0].max()) + 40, float(all_xy[:, 1].max()) + 40)
    occ = _Occupancy(bounds)
    occ.fill([p[:, :2] for p in road_polys + side_polys])

    kinds: list[np.ndarray] = []
    poses: list[np.ndarray] = []
    sizes: list[np.ndarray] = []
    if road.fixed_objects:
        # the file's own objects first, each kept where it stays clear of the road, the sidewalks and those before it
        fk = np.array([ROADSIDE_KINDS.index(k) for k, _, _ in road.fixed_objects], dtype=np.int64)
        fp = np.array([p for _, p, _ in road.fixed_objects], dtype=np.float64).reshape(-1, 4)
        fs = np.array([z for _, _, z in road.fixed_objects], dtype=np.float64).reshape(-1, 3)
        keep = np.zeros(len(fk), dtype=bool)
        for i, corners in enumerate(box_corners(fp, fs)):
            if occ.free(corners):
                keep[i] = True
                occ.fill([corners])
        kinds.append(fk[keep])
        poses.append(fp[keep])
        sizes.append(fs[keep])
    if config.guard_rails and road.guard_rail_lines:
        gp, gs = _guard_rails(road.guard_rail_lines)
        keep = np.array([occ.free(c) for c in box_corners(gp, gs)], dtype=bool)
        # rails are placed at a fixed gap on purpose, so they only avoid the road
        kinds.append(np.full(int(keep.sum()), ROADSIDE_KINDS.index("guard_rail"), dtype=np.int64))
        poses.append(gp[keep])
        sizes.append(gs[keep])
        occ.fill(list(box_corners(gp[keep], gs[keep])))

    for kind in _PLACE_ORDER:
        placed = _place_kind(kind, road, float(getattr(config, _DENSITY_FIELD[kind])), occ, rng)
        if placed is None:
            continue
        kinds.append(np.full(placed[0].shape[0], ROADSIDE_KINDS.index(kind), dtype=np.int64))
        poses.append(placed[0])
        sizes.append(placed[1])

    object_pose = np.concatenate(poses) if poses else np.zeros((0, 4))
    object_pose[:, 3] = (object_pose[:, 3] + np.pi) % (2 * np.pi) - np.pi
    object_size = np.concatenate(sizes) if sizes else np.zeros((0, 3))
    markings = [LaneMarking(points_m=np.column_stack([m[:, 0], m[:, 1], np.zeros(len(m))]),
                            width_m=0.15, dashed=bool(dashed)) for m, dashed in road.markings]
    pts = [all_xy]
    if len(object_pose):
        pts.append(box_corners(object_pose, object_size).reshape(-1, 2))
    allp = np.concatenate(pts)
    return StaticWorld(
        road_polygons=road_polys,
        lane_markings=markings,
        object_kinds=np.concatenate(kinds) if kinds else np.zeros(0, dtype=np.int64),
        object_pose=object_pose,
        object_size_m=object_size,
        bounds_m=(float(allp[:, 0].min()), float(allp[:, 1].min()),
                  float(allp[:, 0].max()), float(allp[:, 1].max())),
        sidewalk_polygons=side_polys,
    )
