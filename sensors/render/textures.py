"""Textures of the static world: a look's ``textures`` key (docs/cameras.md, "Textures").

``"plain"`` is the renderer without textures (flat face colours; nothing here runs). ``"procedural"`` gives the
ground and the roadside objects realistic surface detail; ``"random"`` covers every static surface with random
patterns of random hues, in the manner of domain randomisation. Everything is drawn once per drive, when the
scene is built (:class:`StaticTextures`, from ``stream_rng(seed, Stream.RENDER_LOOK, 5, ...)``): the images
(periodic, so they tile without seams) and, per mesh, its :class:`Skin` list, one pyrender primitive each
(the renderer's ``_skinned_mesh``). A frame pays only the texture lookups of the unlit shader that draws
the static world.

Procedural content (image sizes and periods are module constants below):

* asphalt (the road polygons): grain (texel noise, 4 cm noise and sparse light aggregate), 1.5-2.5 m blotches,
  repairs (darker rectangles of newer asphalt, a dark sealed seam round them) and sealed cracks; on a road
  polygon that carries a lane marking the texture runs along that marking (``u`` its arc length, ``v`` the
  offset from it) and adds the wheel paths of every lane (lighter bands 0.85 m either side of the lane centre,
  a darker oil strip between them), lanes taken at the pitch of the polygon's markings. Other polygons
  (junctions) get the same asphalt without wheel paths, in world coordinates.
* lane markings: cut into 0.5 m pieces, each faded towards the asphalt by a wear of the line, of the dash and
  of the piece (no alpha: the paint's colour is mixed with the road's).
* sidewalks: paving slabs (0.3-0.6 m, darker joints, slab-to-slab brightness) with grain.
* terrain: grass noise at two scales and patches of bare soil (browner).
* buildings: facades with a grid of windows (darker glass with a reflection gradient and frames), one of three
  styles a drive, its window pitch and floor height drawn per building; the roof and cornice stay plain.
* trees: a green drawn per tree (yellow-green to blue-green, light to dark) and per-face jitter of the crown.

The textures multiply the face colours (pyrender's unlit shader: texture x vertex colour), and the ground's face
colours under a procedural texture are divided by the texture's mean, so terrain, road and sidewalks keep plain's
mean colour (a facade is darker by its windows): the asphalt still reads as asphalt, and stays grey.
Random textures replace the face colours (white under the texture).

Textures change no geometry the instance render sees other than the markings' cut into pieces (the same
quads, in the same plane), so the truth boxes are those of plain (tests/sensors/test_textures.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from sensors.render.meshes import RoadsideTiles, _merge, _place, _rgba, roadside_mesh
from sim.state import ROADSIDE_KINDS, StaticWorld
from sim.streams import Stream, stream_rng

TEXTURE_MODES: tuple[str, ...] = ("plain", "procedural", "random")
#: The key of ``Stream.RENDER_LOOK`` the textures draw from (0 the look, 1 paint, 2 rain, 4 gait).
STREAM_KEY = 5

#: Asphalt: the texture's period along the road (m) and its size (rows across, columns along).
ASPHALT_PERIOD_M = 32.0
ASPHALT_PX = (512, 1024)
#: Lanes across one asphalt period (its lateral period is this many lane pitches).
ASPHALT_LANES = 3
#: Wheel paths: their offset either side of a lane's centre, and their half-width (1 sigma), metres.
WHEEL_PATH_OFFSET_M = 0.85
WHEEL_PATH_SIGMA_M = 0.22
#: Terrain and sidewalk textures: period (m) and size (square).
TERRAIN_PERIOD_M, TERRAIN_PX = 24.0, 512
PAVING_PERIOD_M, PAVING_PX = 4.8, 512
#: Facades: window cells per image side, image side (px), facade styles per drive.
FACADE_CELLS, FACADE_PX, FACADE_STYLES = 4, 512, 3
#: A lane marking's pieces (m).
MARKING_PIECE_M = 0.5
#: Random textures: image side (px), and the range of a repeat's size on the surface (m).
RANDOM_PX = 256
RANDOM_REPEAT_M = (0.4, 8.0)

_KIND = {name: i for i, name in enumerate(ROADSIDE_KINDS)}
_TRUNK_RGB = _rgba((0.30, 0.22, 0.14))[:3]  # meshes.roadside_mesh's trunk colour


@dataclass(frozen=True)
class Skin:
    """One primitive of a static mesh: ``faces`` (K,) int64 rows of the mesh's faces; ``image`` (H, W, 3) uint8
    (pyrender's row order: row 0 is the top, ``v = 1``) or None for no texture; ``uv`` (3K, 2) float32 per face
    corner (texture repeats; None without an image); ``colours`` (K, 3) float sRGB in [0, 1] that replace the
    faces' own colours, or None."""

    faces: np.ndarray
    image: np.ndarray | None = None
    uv: np.ndarray | None = None
    colours: np.ndarray | None = None


# --------------------------------------------------------------------------- images


def _noise(rng: np.random.Generator, shape: tuple[int, int], sigma_px: tuple[float, float] | float) -> np.ndarray:
    """Periodic Gaussian noise (H, W) float32, zero mean and unit std: white noise blurred by a Gaussian of
    ``sigma_px`` (rows, columns) with wrap-around (an FFT), so the image tiles seamlessly."""
    sy, sx = (sigma_px, sigma_px) if np.isscalar(sigma_px) else sigma_px  # type: ignore[misc]
    white = rng.standard_normal(shape).astype(np.float32)
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.rfftfreq(shape[1])[None, :]
    filt = np.exp(-2.0 * np.pi ** 2 * ((fy * sy) ** 2 + (fx * sx) ** 2)).astype(np.float32)
    out = np.fft.irfft2(np.fft.rfft2(white) * filt, s=shape).astype(np.float32)
    out -= out.mean()
    return out / max(float(out.std()), 1e-12)


def _rgb8(field: np.ndarray) -> np.ndarray:
    """A field (H, W) or (H, W, 3) in [0, 1] (clipped) as an image (H, W, 3) uint8 in pyrender's row order."""
    u8 = np.round(np.clip(field[::-1], 0.0, 1.0) * 255.0).astype(np.uint8)
    return np.ascontiguousarray(u8 if u8.ndim == 3 else np.repeat(u8[..., None], 3, axis=2))


def _wrap_rect(mask: np.ndarray, r0: int, c0: int, nr: int, nc: int) -> None:
    h, w = mask.shape
    mask[np.ix_(np.arange(r0, r0 + nr) % h, np.arange(c0, c0 + nc) % w)] = True


def asphalt_image(rng: np.random.Generator, lane_pitch_m: float, wheel_paths: bool) -> tuple[np.ndarray, np.ndarray]:
    """The asphalt modulation (H, W) float32 (rows across the road, ``v`` up; columns along it) and, when
    ``wheel_paths``, the same with the wheel paths of :data:`ASPHALT_LANES` lanes of ``lane_pitch_m``
    (else the first again). Mean about 0.8; grey."""
    h, w = ASPHALT_PX
    across_m = ASPHALT_LANES * lane_pitch_m
    px_row, px_col = across_m / h, ASPHALT_PERIOD_M / w  # metres per texel
    grain = 0.07 * rng.standard_normal((h, w)).astype(np.float32)
    grain += 0.04 * _noise(rng, (h, w), (0.04 / px_row, 0.04 / px_col))
    blotch = 0.05 * _noise(rng, (h, w), (1.5 / px_row, 2.5 / px_col))
    field = 1.0 + grain + blotch
    specks = rng.uniform(size=(h, w)) < 0.012
    field[specks] += 0.22
    # Repairs: darker rectangles of newer asphalt, a darker sealed seam round them.
    for _ in range(int(rng.integers(3, 8))):
        nr = int(rng.uniform(0.6, min(2.8, 0.9 * lane_pitch_m)) / px_row)
        nc = int(rng.uniform(0.8, 6.0) / px_col)
        r0, c0 = int(rng.integers(0, h)), int(rng.integers(0, w))
        inner = np.zeros((h, w), dtype=bool)
        outer = np.zeros((h, w), dtype=bool)
        e = 2
        _wrap_rect(outer, r0 - e, c0 - e, nr + 2 * e, nc + 2 * e)
        _wrap_rect(inner, r0, c0, nr, nc)
        field[outer & ~inner] *= 0.62
        field[inner] = field[inner] * rng.uniform(0.8, 0.92) - 0.6 * grain[inner]  # newer: finer, darker
    # Sealed cracks: random walks of dark tar, 2 texels wide.
    for _ in range(int(rng.integers(2, 6))):
        n = int(rng.integers(150, 600))
        heading = rng.uniform(0, 2 * np.pi) + np.cumsum(rng.normal(0, 0.15, n))
        rr = (rng.uniform(0, h) + np.cumsum(np.sin(heading))).astype(np.int64) % h
        cc = (rng.uniform(0, w) + np.cumsum(np.cos(heading))).astype(np.int64) % w
        for dr, dc in ((0, 0), (1, 0), (0, 1)):
            field[(rr + dr) % h, (cc + dc) % w] *= 0.65
    plain = (0.8 * field).astype(np.float32)
    if not wheel_paths:
        return plain, plain
    t = (np.arange(h) + 0.5) * px_row  # metres across from the reference marking
    lane_t = np.mod(t, lane_pitch_m) - lane_pitch_m / 2  # offset from the lane's centre
    paths = (np.exp(-0.5 * ((np.abs(lane_t) - WHEEL_PATH_OFFSET_M) / WHEEL_PATH_SIGMA_M) ** 2))[:, None]
    oil = np.exp(-0.5 * (lane_t / 0.3) ** 2)[:, None]
    strength = 1.0 + 0.4 * _noise(rng, (h, w), (0.5 / px_row, 6.0 / px_col))
    tracked = field * (1.0 + 0.10 * paths * strength - 0.07 * oil * strength) - 0.5 * paths * grain
    return plain, (0.8 * tracked).astype(np.float32)


def terrain_image(rng: np.random.Generator) -> np.ndarray:
    """Grass and soil: a colour modulation (H, W, 3) float32, about 0.65 on average."""
    n = TERRAIN_PX
    px = TERRAIN_PERIOD_M / n
    fine = 0.16 * rng.standard_normal((n, n)).astype(np.float32) + 0.10 * _noise(rng, (n, n), 0.08 / px)
    tufts = 0.12 * _noise(rng, (n, n), 0.6 / px)
    soil = np.clip((_noise(rng, (n, n), 1.6 / px) - 1.1) * 2.5, 0.0, 1.0)[..., None]
    grass = (1.0 + fine + tufts)[..., None] * np.ones(3, dtype=np.float32)
    dirt = (1.0 + 0.5 * fine)[..., None] * np.array([1.25, 1.0, 0.72], dtype=np.float32)
    return (0.62 * (grass * (1 - soil) + dirt * soil)).astype(np.float32)


def paving_image(rng: np.random.Generator) -> np.ndarray:
    """Paving slabs: a grey modulation (H, W) float32 (joints darker, each slab its own shade), about 0.8."""
    n = PAVING_PX
    px = PAVING_PERIOD_M / n
    kr, kc = (int(k) for k in rng.choice([8, 16], 2))  # slabs of 0.3 or 0.6 m each way (n / k texels)
    idx = np.arange(n)
    shade = 1.0 + rng.normal(0.0, 0.045, (kr, kc)).astype(np.float32)
    field = shade[(idx // (n // kr))[:, None], (idx // (n // kc))[None, :]]
    field = field + 0.05 * rng.standard_normal((n, n)).astype(np.float32) + 0.03 * _noise(rng, (n, n), 0.05 / px)
    joint = max(1, round(0.008 / px))
    field[(idx % (n // kr)) < joint, :] *= 0.72
    field[:, (idx % (n // kc)) < joint] *= 0.72
    return (0.8 * field).astype(np.float32)


def facade_image(rng: np.random.Generator, style: int) -> np.ndarray:
    """A facade of :data:`FACADE_CELLS` x :data:`FACADE_CELLS` window cells (H, W) float32 (``v`` up): wall at
    about 0.95, glass 0.2-0.4 with a reflection gradient and a frame. Style 0 punched windows, 1 tall
    windows, 2 ribbons (office: glass bands with mullions)."""
    n, k = FACADE_PX, FACADE_CELLS
    cell = n // k
    field = 0.95 + 0.03 * _noise(rng, (n, n), 1.5) + 0.02 * rng.standard_normal((n, n)).astype(np.float32)
    win_w = {0: rng.uniform(0.35, 0.55), 1: rng.uniform(0.3, 0.45), 2: 0.9}[style]
    win_h = {0: rng.uniform(0.40, 0.55), 1: rng.uniform(0.5, 0.6), 2: rng.uniform(0.45, 0.6)}[style]
    sill = rng.uniform(0.22, 0.3)
    glass = rng.uniform(0.2, 0.34)
    w_px, h_px = int(win_w * cell), int(win_h * cell)
    r_off, c_off = int(sill * cell), (cell - w_px) // 2
    frame = max(1, min(int(0.06 * cell), c_off))
    grad = np.linspace(-0.06, 0.08, h_px, dtype=np.float32)[:, None]  # sky reflected in the top of the pane
    for i in range(k):
        for j in range(k):
            r0, c0 = i * cell + r_off, j * cell + c_off
            field[r0 - frame:r0 + h_px + frame, c0 - frame:c0 + w_px + frame] = 0.82
            pane = glass + rng.normal(0.0, 0.05) + grad
            if rng.uniform() < 0.25:  # blinds or curtains: a lighter pane, part-way down
                drop = int(rng.uniform(0.2, 0.8) * h_px)
                pane = pane.copy() * np.ones((1, w_px), dtype=np.float32)
                pane[h_px - drop:] += 0.25
            field[r0:r0 + h_px, c0:c0 + w_px] = pane
    return field.astype(np.float32)


def random_image(rng: np.random.Generator) -> np.ndarray:
    """A random pattern (H, W, 3) float32 in [0, 1] of random hues: stripes, checkers or noise, periodic."""
    n = RANDOM_PX
    colours = rng.uniform(0.0, 1.0, (4, 3)).astype(np.float32)
    kind = int(rng.integers(0, 3))
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32) / n
    if kind == 0:  # stripes: an integer wave vector, so they tile
        kx, ky = 0, 0
        while kx == 0 and ky == 0:
            kx, ky = int(rng.integers(-8, 9)), int(rng.integers(-8, 9))
        m = int(rng.integers(2, 5))
        band = np.floor(np.mod(kx * xx + ky * yy, 1.0) * m).astype(np.int64)
        return colours[band % 4]
    if kind == 1:  # checkers
        cells = int(2 ** rng.integers(1, 6))
        parity = (np.floor(xx * cells) + np.floor(yy * cells)).astype(np.int64) % 2
        return colours[parity]
    t = _noise(rng, (n, n), float(rng.uniform(2.0, 24.0)))  # noise through a random three-colour ramp
    t = np.clip((t + 2.0) / 4.0, 0.0, 1.0)[..., None]
    return np.where(t < 0.5, colours[0] + (colours[1] - colours[0]) * 2 * t,
                    colours[1] + (colours[2] - colours[1]) * (2 * t - 1)).astype(np.float32)


# --------------------------------------------------------------------------- texture coordinates


def _corners(mesh: trimesh.Trimesh, faces: np.ndarray) -> np.ndarray:
    return np.asarray(mesh.vertices)[np.asarray(mesh.faces)[faces]].reshape(-1, 3)


def _planar_uv(corners: np.ndarray, period_u_m: float, period_v_m: float) -> np.ndarray:
    return np.column_stack([corners[:, 0] / period_u_m, corners[:, 1] / period_v_m]).astype(np.float32)


def _triplanar_uv(mesh: trimesh.Trimesh, faces: np.ndarray, repeat_m: float, offset: np.ndarray) -> np.ndarray:
    """Per corner: (x, y) on faces that face up or down, (along the face, z) on the others; / ``repeat_m``."""
    p = _corners(mesh, faces)
    n = np.repeat(np.asarray(mesh.face_normals)[faces], 3, axis=0)
    up = np.abs(n[:, 2]) >= 0.5
    along = np.column_stack([-n[:, 1], n[:, 0]])
    norm = np.linalg.norm(along, axis=1, keepdims=True)
    along = np.where(norm > 1e-9, along / np.maximum(norm, 1e-9), np.array([1.0, 0.0]))
    s = np.einsum("ij,ij->i", p[:, :2], along)
    uv = np.where(up[:, None], p[:, :2], np.column_stack([s, p[:, 2]]))
    return ((uv + offset) / repeat_m).astype(np.float32)


def _polyline_frame(points_xy: np.ndarray, q: np.ndarray, chunk: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """Arc length ``s`` and signed lateral offset ``t`` (left positive) of points ``q`` (N, 2) against a
    polyline (P, 2): on its nearest segment, extended past the ends (in chunks of ``chunk`` points)."""
    if len(q) > chunk:
        parts = [_polyline_frame(points_xy, q[i:i + chunk], chunk) for i in range(0, len(q), chunk)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    a, b = points_xy[:-1], points_xy[1:]
    d = b - a
    ln = np.linalg.norm(d, axis=1)
    keep = ln > 1e-9
    a, d, ln = a[keep], d[keep] / ln[keep, None], ln[keep]
    s0 = np.concatenate([[0.0], np.cumsum(ln)[:-1]])
    rel = q[:, None, :] - a[None, :, :]
    along = np.einsum("nsk,sk->ns", rel, d)
    clamped = np.clip(along, 0.0, ln[None, :])
    dist = np.linalg.norm(rel - clamped[..., None] * d[None], axis=2)
    k = np.argmin(dist, axis=1)
    idx = np.arange(len(q))
    s = s0[k] + along[idx, k]
    t = d[k, 0] * rel[idx, k, 1] - d[k, 1] * rel[idx, k, 0]
    return s, t


def _resample(points_xy: np.ndarray, n: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points_xy, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    at = np.linspace(0.0, cum[-1], n + 2)[1:-1]
    return np.column_stack([np.interp(at, cum, points_xy[:, 0]), np.interp(at, cum, points_xy[:, 1])])


def _near_polygon(points: np.ndarray, poly: np.ndarray, tol_m: float = 0.3) -> np.ndarray:
    """(N,) bool: inside the polygon (even-odd) or within ``tol_m`` of its edges."""
    p = poly[:, :2]
    a, b = p, np.roll(p, -1, axis=0)
    x, y = points[:, 0:1], points[:, 1:2]
    crosses = ((a[:, 1] > y) != (b[:, 1] > y)) & (
        x < (b[:, 0] - a[:, 0]) * (y - a[:, 1]) / np.where(b[:, 1] != a[:, 1], b[:, 1] - a[:, 1], 1e-12) + a[:, 0])
    inside = np.count_nonzero(crosses, axis=1) % 2 == 1
    d = b - a
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    tt = np.clip(((points[:, None, :] - a[None]) * d[None]).sum(axis=2) / dd, 0.0, 1.0)
    dist = np.linalg.norm(points[:, None, :] - (a[None] + tt[..., None] * d[None]), axis=2).min(axis=1)
    return inside | (dist <= tol_m)


@dataclass(frozen=True)
class _RoadFrame:
    """A road polygon's reference marking (polyline (P, 2)) and the lane pitch of its markings (m): the lane
    centres lie at ``pitch (k + 1/2)`` from the reference (a lane line)."""

    ref_xy: np.ndarray
    pitch_m: float


@dataclass
class _Markings:
    """The world's lane markings as polylines (P, 2), 9 points sampled along each and their bounds (M, 2) lo and
    hi; the frames found so far, by polygon."""

    lines: tuple[np.ndarray, ...]
    samples: tuple[np.ndarray, ...]
    lo: np.ndarray
    hi: np.ndarray
    found: dict[bytes, tuple[_RoadFrame | None, np.ndarray]]

    @classmethod
    def of(cls, world: StaticWorld) -> _Markings:
        marks = [np.asarray(lm.points_m, dtype=np.float64)[:, :2] for lm in world.lane_markings]
        marks = [m for m in marks if len(m) >= 2 and np.linalg.norm(np.diff(m, axis=0), axis=1).sum() > 1.0]
        samples = [_resample(m, 9) for m in marks]
        lo = np.array([smp.min(axis=0) for smp in samples]).reshape(-1, 2)
        hi = np.array([smp.max(axis=0) for smp in samples]).reshape(-1, 2)
        return cls(tuple(marks), tuple(samples), lo, hi, {})

    def frame(self, polygon: np.ndarray) -> tuple[_RoadFrame | None, np.ndarray]:
        """The polygon's frame (None: no marking runs on it) and the gaps between its markings (m)."""
        poly = np.asarray(polygon, dtype=np.float64)[:, :2]
        if len(poly) > 3 and np.allclose(poly[0], poly[-1]):
            poly = poly[:-1]
        key = poly.tobytes()
        if key not in self.found:
            self.found[key] = self._frame(poly)
        return self.found[key]

    def _frame(self, poly: np.ndarray) -> tuple[_RoadFrame | None, np.ndarray]:
        p_lo, p_hi = poly.min(axis=0) - 0.3, poly.max(axis=0) + 0.3
        near = np.flatnonzero(np.all((self.hi >= p_lo) & (self.lo <= p_hi), axis=1))  # bounds overlap
        on = [int(i) for i in near if np.count_nonzero(_near_polygon(self.samples[i], poly)) >= 7]
        if not on:
            return None, np.zeros(0)
        lengths = [np.linalg.norm(np.diff(self.lines[i], axis=0), axis=1).sum() for i in on]
        ref = self.lines[on[int(np.argmax(lengths))]]
        offs = np.sort(np.array([float(np.median(_polyline_frame(ref, self.samples[i])[1])) for i in on]))
        gaps = np.diff(offs)
        gaps = gaps[(gaps > 2.4) & (gaps < 5.0)]
        return _RoadFrame(ref, float(np.median(gaps)) if len(gaps) else 3.5), gaps


def _lane_pitch(world: StaticWorld, marks: _Markings) -> float:
    """The world's lane pitch (m): the median gap between neighbouring markings of a road polygon (3.5 without)."""
    gaps = [marks.frame(np.asarray(p))[1] for p in world.road_polygons]
    flat = np.concatenate(gaps) if gaps else np.zeros(0)
    return float(np.median(flat)) if len(flat) else 3.5


# --------------------------------------------------------------------------- per drive


@dataclass
class StaticTextures:
    """One drive's textures (:func:`draw`) and the skins of its static meshes (:meth:`ground`, :meth:`tile`)."""

    mode: str
    seed: int
    world: StaticWorld
    images: dict[str, np.ndarray]
    means: dict[str, np.ndarray]
    repeats: dict[str, float]
    markings: _Markings
    lane_pitch_m: float

    @classmethod
    def draw(cls, seed: int, mode: str, world: StaticWorld) -> StaticTextures:
        """The drive's images: ``stream_rng(seed, Stream.RENDER_LOOK, 5, 0)``, in a fixed order."""
        if mode not in TEXTURE_MODES or mode == "plain":
            raise ValueError(f"mode: 'procedural' or 'random', got {mode!r}")
        rng = stream_rng(int(seed), Stream.RENDER_LOOK, STREAM_KEY, 0)
        marks = _Markings.of(world)
        pitch = _lane_pitch(world, marks) if mode == "procedural" else 3.5
        images: dict[str, np.ndarray] = {}
        means: dict[str, np.ndarray] = {}
        repeats: dict[str, float] = {}
        if mode == "procedural":
            fields: dict[str, np.ndarray] = {}
            fields["asphalt"], fields["asphalt_paths"] = asphalt_image(rng, pitch, True)
            fields["terrain"] = terrain_image(rng)
            fields["paving"] = paving_image(rng)
            for k in range(FACADE_STYLES):
                fields[f"facade {k}"] = facade_image(rng, k)
            for name, f in fields.items():
                img = _rgb8(f)
                images[name] = img
                means[name] = img.reshape(-1, 3).mean(axis=0) / 255.0
        else:
            for name in ("terrain", "road", "sidewalk", "marking", *ROADSIDE_KINDS):
                images[name] = _rgb8(random_image(rng))
                repeats[name] = float(np.exp(rng.uniform(*np.log(RANDOM_REPEAT_M))))
        return cls(mode=mode, seed=int(seed), world=world, images=images, means=means, repeats=repeats,
                   markings=marks, lane_pitch_m=pitch)

    # ------------------------------------------------------------------ ground

    def ground(self, parts: list[tuple[str, trimesh.Trimesh]]) -> tuple[trimesh.Trimesh, list[Skin]]:
        """The ground mesh (``sensors.render.meshes.static_ground_parts``' parts merged; a procedural look cuts
        the markings into pieces) and its skins."""
        if self.mode == "random":
            return self._random_ground(parts)
        road_rgb = np.mean([m.visual.face_colors[0, :3] for k, m in parts if k == "road"], axis=0) / 255.0 \
            if any(k == "road" for k, _ in parts) else np.array([0.24, 0.24, 0.25])
        out: list[trimesh.Trimesh] = []
        plans: list[tuple[str, _RoadFrame | None, np.ndarray | None]] = []  # (skin name, road frame, colours)
        mark_i = 0
        for kind, m in parts:
            if kind == "marking":
                worn, colours = self._worn_marking(m, road_rgb, mark_i)
                mark_i += 1
                out.append(worn)
                plans.append(("marking", None, colours))
                continue
            out.append(m)
            if kind == "road":
                frame = self.markings.frame(np.asarray(m.vertices))[0]
                plans.append(("asphalt" if frame is None else "asphalt_paths", frame, None))
            else:
                plans.append(("terrain" if kind == "terrain" else "paving", None, None))
        mesh = _merge(out)
        groups: dict[str, list[tuple[np.ndarray, _RoadFrame | None, np.ndarray | None]]] = {}
        start = 0
        for m, (name, road, colours) in zip(out, plans, strict=True):
            groups.setdefault(name, []).append((np.arange(start, start + len(m.faces)), road, colours))
            start += len(m.faces)
        skins = []
        face_rgb = np.asarray(mesh.visual.face_colors)[:, :3] / 255.0
        for name, items in groups.items():
            faces = np.concatenate([f for f, _, _ in items])
            if name == "marking":
                skins.append(Skin(faces, colours=np.concatenate([c for _, _, c in items if c is not None])))
                continue
            if name == "asphalt_paths":
                uv = np.concatenate([self._road_uv(mesh, f, frame) for f, frame, _ in items])
            elif name == "asphalt":
                uv = _planar_uv(_corners(mesh, faces), ASPHALT_PERIOD_M, ASPHALT_LANES * self.lane_pitch_m)
            elif name == "terrain":
                uv = _planar_uv(_corners(mesh, faces), TERRAIN_PERIOD_M, TERRAIN_PERIOD_M)
            else:
                uv = _planar_uv(_corners(mesh, faces), PAVING_PERIOD_M, PAVING_PERIOD_M)
            colours = np.clip(face_rgb[faces] / self.means[name], 0.0, 1.0)
            skins.append(Skin(faces, image=self.images[name], uv=uv, colours=colours))
        return mesh, skins

    def _random_ground(self, parts: list[tuple[str, trimesh.Trimesh]]) -> tuple[trimesh.Trimesh, list[Skin]]:
        mesh = _merge([m for _, m in parts])
        start = 0
        by_kind: dict[str, list[np.ndarray]] = {}
        for kind, m in parts:
            by_kind.setdefault(kind, []).append(np.arange(start, start + len(m.faces)))
            start += len(m.faces)
        return mesh, [self._random_skin(mesh, np.concatenate(rows), kind, np.zeros(2))
                      for kind, rows in by_kind.items()]

    def _road_uv(self, mesh: trimesh.Trimesh, faces: np.ndarray, frame: _RoadFrame | None) -> np.ndarray:
        assert frame is not None
        p = _corners(mesh, faces)
        s, t = _polyline_frame(frame.ref_xy, p[:, :2])
        # Rows across are the asphalt's lanes at the world's pitch: rescale this polygon's lanes onto them.
        return np.column_stack([s / ASPHALT_PERIOD_M, t / (ASPHALT_LANES * frame.pitch_m)]).astype(np.float32)

    def _worn_marking(self, m: trimesh.Trimesh, road_rgb: np.ndarray, index: int
                      ) -> tuple[trimesh.Trimesh, np.ndarray]:
        """A marking's quads cut into pieces of at most :data:`MARKING_PIECE_M`, each faded towards the asphalt."""
        rng = stream_rng(self.seed, Stream.RENDER_LOOK, STREAM_KEY, 2, index)
        v = np.asarray(m.vertices).reshape(-1, 4, 3)  # per quad: pa - n, pb - n, pb + n, pa + n
        paint = np.asarray(m.visual.face_colors)[0, :3] / 255.0
        length = np.linalg.norm(v[:, 1] - v[:, 0], axis=1)
        pieces = np.maximum(1, np.ceil(length / MARKING_PIECE_M).astype(np.int64))
        q = np.repeat(np.arange(len(v)), pieces)
        j = np.concatenate([np.arange(k) for k in pieces])
        f0, f1 = (j / pieces[q])[:, None], ((j + 1) / pieces[q])[:, None]
        left0, left1 = v[q, 0] + f0 * (v[q, 1] - v[q, 0]), v[q, 0] + f1 * (v[q, 1] - v[q, 0])
        right0, right1 = v[q, 3] + f0 * (v[q, 2] - v[q, 3]), v[q, 3] + f1 * (v[q, 2] - v[q, 3])
        verts = np.stack([left0, left1, right1, right0], axis=1).reshape(-1, 3)
        base = np.arange(len(q))[:, None] * 4
        faces = np.concatenate([base + np.array([0, 1, 2]), base + np.array([0, 2, 3])], axis=0)
        line_wear = rng.uniform(0.0, 0.3)
        dash_wear = rng.uniform(0.0, 0.25, len(v))
        dash_wear[rng.uniform(size=len(v)) < 0.12] += rng.uniform(0.3, 0.5)
        smooth = np.convolve(rng.standard_normal(len(q) + 8), np.ones(5) / np.sqrt(5), mode="same")[4:4 + len(q)]
        wear = np.clip(line_wear + dash_wear[q] + 0.12 * smooth + 0.05 * rng.standard_normal(len(q)), 0.0, 0.85)
        rgb = paint * (1 - wear[:, None]) + road_rgb * wear[:, None]
        out = trimesh.Trimesh(verts, faces, process=False)
        return out, np.concatenate([rgb, rgb], axis=0)

    # ------------------------------------------------------------------ roadside tiles

    def tile(self, tiles: RoadsideTiles, tile: int) -> tuple[trimesh.Trimesh, list[Skin]]:
        """Tile ``tile``'s mesh (the same as ``tiles.mesh(tile)``) and its skins; each object's draws come from
        ``stream_rng(seed, Stream.RENDER_LOOK, 5, 1, row)``."""
        w = tiles.world
        parts, rows = [], []
        for row in tiles.members[tile]:
            rng = stream_rng(tiles.seed, Stream.RENDER_ROADSIDE_MESH, int(row))
            parts.append(_place(roadside_mesh(int(w.object_kinds[row]), np.asarray(w.object_size_m[row]), rng),
                                np.asarray(w.object_pose[row], dtype=np.float64)))
            rows.append(int(row))
        mesh = _merge(parts)
        starts = np.concatenate([[0], np.cumsum([len(p.faces) for p in parts])])
        if self.mode == "random":
            by_kind: dict[int, list[np.ndarray]] = {}
            skins = []
            for i, row in enumerate(rows):
                by_kind.setdefault(int(w.object_kinds[row]), []).append(np.arange(starts[i], starts[i + 1]))
            for kind, ranges in sorted(by_kind.items()):
                offset = stream_rng(self.seed, Stream.RENDER_LOOK, STREAM_KEY, 3, kind).uniform(0, 100, 2)
                skins.append(self._random_skin(mesh, np.concatenate(ranges), ROADSIDE_KINDS[kind], offset))
            return mesh, skins
        colours = np.asarray(mesh.visual.face_colors)[:, :3].astype(np.float64) / 255.0
        plain = np.ones(len(mesh.faces), dtype=bool)
        facades: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
        normals = np.asarray(mesh.face_normals)
        for i, row in enumerate(rows):
            kind = int(w.object_kinds[row])
            a, b = int(starts[i]), int(starts[i + 1])
            if kind not in (_KIND["tree"], _KIND["building"]):
                continue
            rng = stream_rng(self.seed, Stream.RENDER_LOOK, STREAM_KEY, 1, row)
            if kind == _KIND["tree"]:
                crown = np.flatnonzero(np.any(np.asarray(mesh.visual.face_colors)[a:b, :3] != _TRUNK_RGB, axis=1)) + a
                tint = [np.array([1.0, 1.0, 1.0]), np.array([1.25, 1.12, 0.7]), np.array([0.72, 0.9, 0.95]),
                        np.array([1.1, 1.0, 0.78]), np.array([0.8, 0.95, 0.7])][int(rng.integers(0, 5))]
                tint = tint * rng.uniform(0.75, 1.2)
                jitter = rng.normal(1.0, 0.09, (len(crown), 1)) + rng.normal(0.0, 0.02, (len(crown), 3))
                colours[crown] = np.clip(colours[crown] * tint * jitter, 0.0, 1.0)
            elif kind == _KIND["building"]:
                wall = np.arange(a, min(a + 12, b))  # the wall box's faces (roadside_mesh: wall, then cornice)
                wall = wall[np.abs(normals[wall, 2]) < 0.5]
                style = int(rng.integers(0, FACADE_STYLES))
                pitch, floor = rng.uniform(2.6, 3.8), rng.uniform(2.9, 3.5)
                z0 = float(w.object_pose[row][2])
                p = _corners(mesh, wall)
                n = np.repeat(normals[wall], 3, axis=0)
                along = np.column_stack([-n[:, 1], n[:, 0]])
                along /= np.maximum(np.linalg.norm(along, axis=1, keepdims=True), 1e-9)
                # Along each wall from its left corner, at the pitch that fits a whole number of windows on it.
                along_m = np.einsum("ij,ij->i", p[:, :2], along).reshape(-1, 3)
                start, span = along_m.min(axis=1, keepdims=True), np.ptp(along_m, axis=1, keepdims=True)
                cell_m = span / np.maximum(1.0, np.round(span / pitch))
                u = ((along_m - start) / np.maximum(cell_m, 1e-6)).reshape(-1) / FACADE_CELLS
                v = (p[:, 2] - z0) / (FACADE_CELLS * floor)
                facades.setdefault(style, []).append((wall, np.column_stack([u, v]).astype(np.float32)))
                plain[wall] = False
        skins = [Skin(np.flatnonzero(plain), colours=colours[plain])]
        for style, items in sorted(facades.items()):
            faces = np.concatenate([f for f, _ in items])
            skins.append(Skin(faces, image=self.images[f"facade {style}"], uv=np.concatenate([uv for _, uv in items]),
                              colours=colours[faces]))
        return mesh, skins

    def _random_skin(self, mesh: trimesh.Trimesh, faces: np.ndarray, kind: str, offset: np.ndarray) -> Skin:
        uv = _triplanar_uv(mesh, faces, self.repeats[kind], offset)
        return Skin(faces, image=self.images[kind], uv=uv, colours=np.ones((len(faces), 3)))


__all__ = ["TEXTURE_MODES", "Skin", "StaticTextures", "asphalt_image", "facade_image", "paving_image",
           "random_image", "terrain_image"]
