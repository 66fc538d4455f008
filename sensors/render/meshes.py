"""Procedural, low-poly trimesh meshes for the actors and the static world.

Every actor mesh is in the actor's body frame (x forward, y left, z up, origin on the
ground under the centre of the footprint, as ``sim.state`` poses are) and fills its box
exactly: its vertices span ``[-l/2, l/2] x [-w/2, w/2] x [0, h]`` for the size
``(l, w, h)`` the traffic gives, so the 3-D truth box is tight around what is drawn.
Shapes (cabin length and position, clearance, wheel size, lights) and paint vary with a
``numpy.random.Generator``; paints favour the colours that are hard against road and
sky (white, black, greys, silver), as real traffic does.

Meshes carry per-face colours (``mesh.visual.face_colors``, RGBA uint8); the renderer
draws them flat-shaded. The static world is the ground (terrain, road, sidewalks, lane
markings; one merged mesh), which never occludes an actor, and the roadside objects (guard
rails, poles, signs, trees, buildings), which may: those are grouped into square tiles
(:class:`RoadsideTiles`), each built on demand, so a renderer holds only the tiles within its
far clip plane and a long drive's road costs no more memory than a short one's.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import trimesh

from sim.state import ACTOR_CLASSES, ROADSIDE_KINDS, StaticWorld
from sim.streams import Stream, stream_rng

#: Car paints (RGB 0..1) and their weights: white, black, greys and silver dominate.
PAINTS: tuple[tuple[tuple[float, float, float], float], ...] = (
    ((0.90, 0.90, 0.90), 0.22),  # white
    ((0.05, 0.05, 0.06), 0.18),  # black
    ((0.42, 0.43, 0.45), 0.15),  # grey
    ((0.68, 0.69, 0.71), 0.15),  # silver
    ((0.10, 0.14, 0.32), 0.07),  # dark blue
    ((0.58, 0.07, 0.06), 0.07),  # red
    ((0.22, 0.36, 0.64), 0.05),  # blue
    ((0.12, 0.28, 0.17), 0.03),  # green
    ((0.68, 0.60, 0.46), 0.03),  # beige
    ((0.36, 0.24, 0.14), 0.03),  # brown
    ((0.85, 0.68, 0.12), 0.02),  # yellow
)
GLASS_RGB = (0.07, 0.08, 0.10)
TYRE_RGB = (0.04, 0.04, 0.04)
PLASTIC_RGB = (0.12, 0.12, 0.13)
TAIL_LIGHT_RGB = (0.55, 0.04, 0.04)
HEAD_LIGHT_RGB = (0.85, 0.85, 0.80)


def paint(rng: np.random.Generator) -> np.ndarray:
    """One paint (3,) RGB in [0, 1], drawn from :data:`PAINTS` with a small jitter."""
    weights = np.array([w for _, w in PAINTS])
    i = int(rng.choice(len(PAINTS), p=weights / weights.sum()))
    return np.clip(np.array(PAINTS[i][0]) + rng.uniform(-0.03, 0.03, 3), 0.0, 1.0)


# --------------------------------------------------------------------------- building blocks


def _rgba(rgb: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """An RGB colour in [0, 1] (clipped) as a face colour (4,) uint8 RGBA, opaque (as :func:`_coloured` paints)."""
    colour = np.empty(4, dtype=np.uint8)
    colour[:3] = np.round(np.clip(np.asarray(rgb, dtype=np.float64), 0, 1) * 255)
    colour[3] = 255
    return colour


def _coloured(mesh: trimesh.Trimesh, rgb: np.ndarray | tuple[float, ...]) -> trimesh.Trimesh:
    colours = np.empty((len(mesh.faces), 4), dtype=np.uint8)
    colours[:, :3] = np.round(np.clip(np.asarray(rgb, dtype=np.float64), 0, 1) * 255)
    colours[:, 3] = 255
    mesh.visual = trimesh.visual.ColorVisuals(mesh=mesh, face_colors=colours)
    return mesh


def box(lo: tuple[float, float, float], hi: tuple[float, float, float], rgb: np.ndarray | tuple[float, ...],
        ) -> trimesh.Trimesh:
    """Axis-aligned box from corner ``lo`` to corner ``hi`` (metres), one colour."""
    lo_a, hi_a = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    m = trimesh.creation.box(extents=hi_a - lo_a)
    m.apply_translation((lo_a + hi_a) / 2)
    return _coloured(m, rgb)


def tapered_box(x_bottom: tuple[float, float], x_top: tuple[float, float], y_half_bottom: float,
                y_half_top: float, z: tuple[float, float], side_rgb: np.ndarray | tuple[float, ...],
                top_rgb: np.ndarray | tuple[float, ...]) -> trimesh.Trimesh:
    """A cabin: a box whose top face is smaller (sloped windscreens). Faces pointing up get
    ``top_rgb`` (the roof), the others ``side_rgb`` (glass)."""
    (xb0, xb1), (xt0, xt1), (z0, z1) = x_bottom, x_top, z
    v = np.array([[xb0, -y_half_bottom, z0], [xb1, -y_half_bottom, z0], [xb1, y_half_bottom, z0],
                  [xb0, y_half_bottom, z0], [xt0, -y_half_top, z1], [xt1, -y_half_top, z1],
                  [xt1, y_half_top, z1], [xt0, y_half_top, z1]])
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5],
                  [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])
    m = trimesh.Trimesh(v, f, process=False)
    colours = np.where(m.face_normals[:, 2:3] > 0.9, np.asarray(top_rgb), np.asarray(side_rgb))
    rgba = np.empty((len(f), 4), dtype=np.uint8)
    rgba[:, :3] = np.round(np.clip(colours, 0, 1) * 255)
    rgba[:, 3] = 255
    m.visual = trimesh.visual.ColorVisuals(mesh=m, face_colors=rgba)
    return m


def wheel(x: float, y: float, radius: float, width: float, rgb: tuple[float, ...] = TYRE_RGB,
          sections: int = 8) -> trimesh.Trimesh:
    """A wheel: a low-poly cylinder along y, centred at (x, y, radius), touching the ground."""
    m = trimesh.creation.cylinder(radius=radius, height=width, sections=sections)
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    m.apply_translation([x, y, radius])
    return _coloured(m, rgb)


def _merge(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    merged = trimesh.util.concatenate(parts)
    assert isinstance(merged, trimesh.Trimesh)
    return merged


def _fit(mesh: trimesh.Trimesh, size_m: np.ndarray) -> trimesh.Trimesh:
    """Scale and shift a mesh so its bounds are exactly [-l/2, l/2] x [-w/2, w/2] x [0, h]."""
    lo, hi = mesh.bounds
    ext = np.where(hi - lo > 1e-9, hi - lo, 1.0)
    scale = np.asarray(size_m, dtype=np.float64) / ext
    v = (mesh.vertices - lo) * scale + np.array([-size_m[0] / 2, -size_m[1] / 2, 0.0])
    out = trimesh.Trimesh(v, mesh.faces, process=False)
    out.visual = trimesh.visual.ColorVisuals(mesh=out, face_colors=mesh.visual.face_colors.copy())
    return out


# --------------------------------------------------------------------------- actors


def _car(size_m: np.ndarray, rng: np.random.Generator) -> list[trimesh.Trimesh]:
    ln, w, h = size_m
    body = paint(rng)
    clearance = rng.uniform(0.12, 0.17) * h
    belt = rng.uniform(0.50, 0.60) * h
    r = rng.uniform(0.19, 0.23) * h
    hood = rng.uniform(0.22, 0.32) * ln
    rear = rng.uniform(0.04, 0.20) * ln  # hatchback (short) to saloon (long boot)
    x0, x1 = -ln / 2, ln / 2
    parts = [
        box((x0 + 0.06, -w / 2, clearance), (x1 - 0.06, w / 2, belt), body),
        box((x0, -w / 2, clearance), (x0 + 0.06, w / 2, clearance + 0.18 * h), PLASTIC_RGB),
        box((x0, -w / 2, clearance + 0.18 * h), (x0 + 0.06, w / 2, belt), body),
        box((x1 - 0.06, -w / 2, clearance), (x1, w / 2, clearance + 0.12 * h), PLASTIC_RGB),
        box((x1 - 0.06, -w / 2, clearance + 0.12 * h), (x1, w / 2, belt), body),
        # Lights stand 1 cm proud of the end caps (no coplanar faces); _fit restores the length.
        box((x0 - 0.01, -w / 2 + 0.05, belt - 0.14), (x0 + 0.05, -w / 2 + 0.35, belt - 0.03), TAIL_LIGHT_RGB),
        box((x0 - 0.01, w / 2 - 0.35, belt - 0.14), (x0 + 0.05, w / 2 - 0.05, belt - 0.03), TAIL_LIGHT_RGB),
        box((x1 - 0.05, -w / 2 + 0.08, belt - 0.15), (x1 + 0.01, -w / 2 + 0.35, belt - 0.06), HEAD_LIGHT_RGB),
        box((x1 - 0.05, w / 2 - 0.35, belt - 0.15), (x1 + 0.01, w / 2 - 0.08, belt - 0.06), HEAD_LIGHT_RGB),
        tapered_box((x0 + rear, x1 - hood), (x0 + rear + 0.10 * ln, x1 - hood - 0.16 * ln), 0.47 * w, 0.40 * w,
                    (belt, h), GLASS_RGB, body),
    ]
    wx = 0.5 * ln - rng.uniform(0.14, 0.17) * ln
    for x in (wx, -wx):
        for y in (w / 2 - 0.12, -w / 2 + 0.12):
            parts.append(wheel(x, y, r, 0.2))
    return parts


def _van(size_m: np.ndarray, rng: np.random.Generator) -> list[trimesh.Trimesh]:
    ln, w, h = size_m
    body = paint(rng) if rng.uniform() < 0.5 else np.array([0.90, 0.90, 0.90])
    clearance = 0.16
    belt = rng.uniform(0.40, 0.48) * h
    hood = rng.uniform(0.10, 0.17) * ln
    r = 0.33
    x0, x1 = -ln / 2, ln / 2
    parts = [
        box((x0, -w / 2, clearance), (x1, w / 2, belt), body),
        box((x1 - 0.05, -w / 2, clearance), (x1, w / 2, clearance + 0.2), PLASTIC_RGB),
        box((x0 - 0.01, -w / 2 + 0.05, belt - 0.25), (x0 + 0.03, -w / 2 + 0.25, belt - 0.02), TAIL_LIGHT_RGB),
        box((x0 - 0.01, w / 2 - 0.25, belt - 0.25), (x0 + 0.03, w / 2 - 0.05, belt - 0.02), TAIL_LIGHT_RGB),
        # Cargo box (body colour all round) and the sloped windscreen in front of it.
        box((x0, -w / 2, belt), (x1 - hood - 0.45, w / 2, h), body),
        tapered_box((x1 - hood - 0.45, x1 - hood), (x1 - hood - 0.45, x1 - hood - 0.40), w / 2 - 0.01,
                    w / 2 - 0.06, (belt, h - 0.01), GLASS_RGB, body),
    ]
    wx = 0.5 * ln - 0.75
    for x in (wx, -wx):
        for y in (w / 2 - 0.13, -w / 2 + 0.13):
            parts.append(wheel(x, y, r, 0.22))
    return parts


def _truck(size_m: np.ndarray, rng: np.random.Generator) -> list[trimesh.Trimesh]:
    ln, w, h = size_m
    cab_rgb = paint(rng)
    cargo_rgb = np.array([0.88, 0.88, 0.88]) if rng.uniform() < 0.5 else paint(rng)
    cab_len = rng.uniform(2.0, 2.4)
    cab_h = rng.uniform(0.72, 0.85) * h
    r = 0.5
    x0, x1 = -ln / 2, ln / 2
    parts = [
        box((x1 - cab_len, -w / 2 + 0.02, 0.45), (x1, w / 2 - 0.02, 0.55 * cab_h), cab_rgb),
        box((x1 - cab_len, -w / 2 + 0.02, 0.55 * cab_h), (x1 - 0.05, w / 2 - 0.02, cab_h), cab_rgb),
        box((x1 - 0.05, -w / 2 + 0.08, 0.60 * cab_h), (x1, w / 2 - 0.08, 0.92 * cab_h), GLASS_RGB),
        box((x0 + 0.3, -w / 2 + 0.3, 0.55), (x1 - cab_len, w / 2 - 0.3, 1.05), PLASTIC_RGB),  # chassis
        box((x0, -w / 2, 1.05), (x1 - cab_len - 0.35, w / 2, h), cargo_rgb),
        box((x0, -w / 2, 0.55), (x0 + 0.1, w / 2, 0.75), PLASTIC_RGB),  # under-run bar
        box((x0 - 0.01, -w / 2 + 0.1, 0.62), (x0 + 0.05, -w / 2 + 0.35, 0.72), TAIL_LIGHT_RGB),
        box((x0 - 0.01, w / 2 - 0.35, 0.62), (x0 + 0.05, w / 2 - 0.1, 0.72), TAIL_LIGHT_RGB),
    ]
    axles = [x1 - 0.6 * cab_len, x0 + 1.2, x0 + 2.5] + ([x0 + ln * 0.45] if ln > 11 else [])
    for x in axles:
        for y in (w / 2 - 0.2, -w / 2 + 0.2):
            parts.append(wheel(x, y, r, 0.35, sections=10))
    return parts


def _bus(size_m: np.ndarray, rng: np.random.Generator) -> list[trimesh.Trimesh]:
    ln, w, h = size_m
    livery = [np.array([0.90, 0.90, 0.88]), np.array([0.85, 0.70, 0.10]), np.array([0.65, 0.08, 0.07]),
              np.array([0.15, 0.30, 0.60]), np.array([0.15, 0.45, 0.25])][int(rng.integers(0, 5))]
    lower, upper = 0.40 * h, 0.86 * h
    x0, x1 = -ln / 2, ln / 2
    parts = [
        box((x0, -w / 2, 0.30), (x1, w / 2, lower), livery),
        box((x0, -w / 2, lower), (x1, w / 2, upper), GLASS_RGB),
        box((x0, -w / 2, upper), (x1, w / 2, h), livery),
        box((x0 + 0.3, -w / 2, upper - 0.02), (x0 + 0.31, w / 2, upper), livery),
    ]
    for x in (x1 - 2.6, x0 + 3.0):
        for y in (w / 2 - 0.2, -w / 2 + 0.2):
            parts.append(wheel(x, y, 0.5, 0.35, sections=10))
    return parts


def _rider(x: float, seat_z: float, h: float, w: float, rng: np.random.Generator) -> list[trimesh.Trimesh]:
    jacket = [np.array([0.08, 0.08, 0.09]), np.array([0.25, 0.25, 0.28]), np.array([0.60, 0.10, 0.08]),
              np.array([0.15, 0.20, 0.45]), np.array([0.85, 0.80, 0.15])][int(rng.integers(0, 5))]
    head = 0.24
    return [
        box((x - 0.15, -0.18, seat_z), (x + 0.12, 0.18, h - head), jacket),
        box((x - 0.11, -0.11, h - head), (x + 0.11, 0.11, h), np.array([0.1, 0.1, 0.1]) if rng.uniform() < 0.6
            else np.array([0.8, 0.8, 0.8])),
        box((x + 0.10, -w / 2, h - head - 0.30), (x + 0.35, w / 2, h - head - 0.22), jacket),  # arms to the bars
    ]


def _motorcycle(size_m: np.ndarray, rng: np.random.Generator) -> list[trimesh.Trimesh]:
    ln, w, h = size_m
    r = 0.30
    body = paint(rng)
    parts = [wheel(ln / 2 - r, 0.0, r, 0.14, sections=10), wheel(-ln / 2 + r, 0.0, r, 0.16, sections=10),
             box((-0.30 * ln, -0.17, 0.30), (0.32 * ln, 0.17, 0.72), body),
             box((0.30 * ln, -w / 2, 0.95), (0.34 * ln, w / 2, 1.0), PLASTIC_RGB)]
    parts += _rider(-0.05 * ln, 0.72, h, min(w, 0.7), rng)
    return parts


def _bicycle(size_m: np.ndarray, rng: np.random.Generator) -> list[trimesh.Trimesh]:
    ln, w, h = size_m
    r = 0.34
    frame = paint(rng)
    parts = [wheel(ln / 2 - r, 0.0, r, 0.05, sections=10), wheel(-ln / 2 + r, 0.0, r, 0.05, sections=10),
             box((-ln / 2 + r, -0.03, r), (ln / 2 - r, 0.03, 0.85), frame),
             box((0.25 * ln, -w / 2, 0.98), (0.29 * ln, w / 2, 1.02), PLASTIC_RGB)]
    parts += _rider(-0.08 * ln, 0.85, h, min(w, 0.55), rng)
    return parts


def _pedestrian(size_m: np.ndarray, rng: np.random.Generator) -> list[trimesh.Trimesh]:
    ln, w, h = size_m
    shirt = np.clip(rng.uniform(0.05, 0.8) * np.ones(3) + rng.uniform(-0.1, 0.1, 3), 0, 1)
    trousers = [np.array([0.08, 0.09, 0.12]), np.array([0.15, 0.18, 0.32]), np.array([0.35, 0.33, 0.30])][
        int(rng.integers(0, 3))]
    skin = np.array([0.85, 0.65, 0.50]) * rng.uniform(0.45, 1.05)
    legs, head = 0.47 * h, 0.13 * h
    return [
        box((-ln / 2 + 0.03, -0.18 * w / 0.5, 0.0), (ln / 2 - 0.03, -0.02, legs), trousers),
        box((-ln / 2 + 0.03, 0.02, 0.0), (ln / 2 - 0.03, 0.18 * w / 0.5, legs), trousers),
        box((-ln / 2, -0.36 * w, legs), (ln / 2, 0.36 * w, h - head), shirt),
        box((-ln / 2 + 0.05, -w / 2, legs + 0.1), (ln / 2 - 0.05, -0.36 * w, h - head - 0.05), shirt),
        box((-ln / 2 + 0.05, 0.36 * w, legs + 0.1), (ln / 2 - 0.05, w / 2, h - head - 0.05), shirt),
        box((-0.1, -0.09, h - head), (0.1, 0.09, h), skin),
    ]


_BUILDERS = {"car": _car, "van": _van, "truck": _truck, "bus": _bus, "motorcycle": _motorcycle,
             "bicycle": _bicycle, "pedestrian": _pedestrian}


# --------------------------------------------------------------------------- body styles (a look's ``bodies``)

#: The body styles of each class a varied look draws from, with their shares (a European fleet's mix of
#: new registrations, rounded: hatchbacks and saloons, the classic car, half; SUVs a quarter). A style
#: not listed for a class is its classic body.
BODY_STYLES: dict[str, tuple[tuple[str, float], ...]] = {
    "car": (("classic", 0.50), ("estate", 0.15), ("suv", 0.28), ("pickup", 0.07)),
    "truck": (("classic", 0.55), ("articulated", 0.45)),
    "bus": (("classic", 0.6), ("coach", 0.4)),
}


def body_style(class_name: str, size_m: np.ndarray, rng: np.random.Generator) -> str:
    """One body style for an actor of this class and size; an articulated truck needs 12 m or more."""
    styles = BODY_STYLES.get(class_name)
    if styles is None:
        return "classic"
    names = [n for n, _ in styles]
    weights = np.array([w for n, w in styles])
    if class_name == "truck" and size_m[0] < 12.0:
        weights = weights * (np.array(names) != "articulated")
    return str(names[int(rng.choice(len(names), p=weights / weights.sum()))])


def _car_style(size_m: np.ndarray, rng: np.random.Generator, style: str) -> list[trimesh.Trimesh]:
    """An estate (the roof to the tail, an upright tailgate), an SUV (higher, upright, a tall glasshouse
    over a high belt) or a pickup (a cab and an open bed) of the car's size."""
    ln, w, h = size_m
    body = paint(rng)
    clearance = rng.uniform(0.17, 0.22) * h if style == "suv" else rng.uniform(0.12, 0.17) * h
    belt = rng.uniform(0.56, 0.63) * h if style == "suv" else rng.uniform(0.50, 0.60) * h
    r = rng.uniform(0.20, 0.24) * h
    hood = rng.uniform(0.20, 0.28) * ln
    x0, x1 = -ln / 2, ln / 2
    parts = [
        box((x1 - 0.06, -w / 2, clearance), (x1, w / 2, clearance + 0.12 * h), PLASTIC_RGB),
        box((x1 - 0.06, -w / 2, clearance + 0.12 * h), (x1, w / 2, belt), body),
        box((x1 - 0.05, -w / 2 + 0.08, belt - 0.15), (x1 + 0.01, -w / 2 + 0.35, belt - 0.06), HEAD_LIGHT_RGB),
        box((x1 - 0.05, w / 2 - 0.35, belt - 0.15), (x1 + 0.01, w / 2 - 0.08, belt - 0.06), HEAD_LIGHT_RGB),
        box((x0, -w / 2, clearance), (x0 + 0.06, w / 2, clearance + 0.18 * h), PLASTIC_RGB),
        box((x0 - 0.01, -w / 2 + 0.05, belt - 0.14), (x0 + 0.05, -w / 2 + 0.30, belt - 0.03), TAIL_LIGHT_RGB),
        box((x0 - 0.01, w / 2 - 0.30, belt - 0.14), (x0 + 0.05, w / 2 - 0.05, belt - 0.03), TAIL_LIGHT_RGB),
    ]
    if style == "pickup":
        cab_back = x1 - hood - rng.uniform(0.28, 0.34) * ln
        bed_top = belt - 0.05 * h
        parts += [
            box((cab_back, -w / 2, clearance), (x1 - 0.06, w / 2, belt), body),
            box((x0 + 0.06, -w / 2, clearance), (cab_back, w / 2, bed_top - 0.35 * (bed_top - clearance)), body),
            box((x0 + 0.06, -w / 2, clearance), (cab_back, -w / 2 + 0.06, bed_top), body),  # bed walls
            box((x0 + 0.06, w / 2 - 0.06, clearance), (cab_back, w / 2, bed_top), body),
            box((x0, -w / 2, clearance + 0.18 * h), (x0 + 0.06, w / 2, bed_top), body),  # tailgate
            tapered_box((cab_back, x1 - hood), (cab_back, x1 - hood - 0.12 * ln), 0.47 * w, 0.42 * w, (belt, h),
                        GLASS_RGB, body),
        ]
    else:
        parts += [
            box((x0 + 0.06, -w / 2, clearance), (x1 - 0.06, w / 2, belt), body),
            box((x0, -w / 2, clearance + 0.18 * h), (x0 + 0.06, w / 2, belt), body),
            # The roof to the tail: an upright tailgate; an SUV's screen stands more upright too.
            tapered_box((x0 + 0.02 * ln, x1 - hood), (x0 + 0.04 * ln, x1 - hood - (0.10 if style == "suv" else 0.15)
                                                      * ln), 0.48 * w, 0.44 * w, (belt, h), GLASS_RGB, body),
        ]
    wx = 0.5 * ln - rng.uniform(0.14, 0.17) * ln
    for x in (wx, -wx):
        for y in (w / 2 - 0.12, -w / 2 + 0.12):
            parts.append(wheel(x, y, r, 0.22))
    return parts


def _articulated(size_m: np.ndarray, rng: np.random.Generator) -> list[trimesh.Trimesh]:
    """A tractor unit (cab, chassis, its axles) and a semi-trailer on it (a box over the rear 80 %, its
    axles at the back, a gap behind the cab)."""
    ln, w, h = size_m
    cab_rgb = paint(rng)
    trailer_rgb = np.array([0.88, 0.88, 0.88]) if rng.uniform() < 0.6 else paint(rng)
    cab_len = rng.uniform(2.2, 2.5)
    cab_h = rng.uniform(0.78, 0.88) * h
    x0, x1 = -ln / 2, ln / 2
    gap = rng.uniform(0.6, 1.0)
    parts = [
        box((x1 - cab_len, -w / 2 + 0.02, 0.45), (x1, w / 2 - 0.02, 0.55 * cab_h), cab_rgb),
        box((x1 - cab_len, -w / 2 + 0.02, 0.55 * cab_h), (x1 - 0.05, w / 2 - 0.02, cab_h), cab_rgb),
        box((x1 - 0.05, -w / 2 + 0.08, 0.60 * cab_h), (x1, w / 2 - 0.08, 0.92 * cab_h), GLASS_RGB),
        box((x1 - cab_len - 3.0, -w / 2 + 0.35, 0.55), (x1 - cab_len, w / 2 - 0.35, 1.0), PLASTIC_RGB),
        box((x0, -w / 2, 1.15), (x1 - cab_len - gap, w / 2, h), trailer_rgb),
        box((x0, -w / 2 + 0.2, 0.55), (x0 + 0.1, w / 2 - 0.2, 0.75), PLASTIC_RGB),  # under-run bar
        box((x0 - 0.01, -w / 2 + 0.1, 0.62), (x0 + 0.05, -w / 2 + 0.35, 0.72), TAIL_LIGHT_RGB),
        box((x0 - 0.01, w / 2 - 0.35, 0.62), (x0 + 0.05, w / 2 - 0.1, 0.72), TAIL_LIGHT_RGB),
    ]
    for x in (x1 - 0.6 * cab_len, x1 - cab_len - 1.6, x0 + 1.3, x0 + 2.6, x0 + 3.9):
        for y in (w / 2 - 0.2, -w / 2 + 0.2):
            parts.append(wheel(x, y, 0.5, 0.35, sections=10))
    return parts


def _coach(size_m: np.ndarray, rng: np.random.Generator) -> list[trimesh.Trimesh]:
    """A coach: a high floor over luggage bays, a deep window band, a raked windscreen."""
    ln, w, h = size_m
    livery = [np.array([0.92, 0.92, 0.90]), np.array([0.12, 0.12, 0.14]), np.array([0.55, 0.60, 0.66]),
              np.array([0.15, 0.30, 0.60])][int(rng.integers(0, 4))]
    lower, upper = 0.50 * h, 0.90 * h
    x0, x1 = -ln / 2, ln / 2
    parts = [
        box((x0, -w / 2, 0.35), (x1 - 0.3, w / 2, lower), livery),
        box((x0, -w / 2, lower), (x1 - 0.3, w / 2, upper), GLASS_RGB),
        box((x0, -w / 2, upper), (x1 - 0.3, w / 2, h), livery),
        tapered_box((x1 - 0.3, x1), (x1 - 0.3, x1 - 0.05), w / 2, w / 2 - 0.02, (0.35, h - 0.05), GLASS_RGB,
                    livery),
        box((x0 - 0.01, -w / 2 + 0.1, 0.8), (x0 + 0.05, -w / 2 + 0.35, 1.0), TAIL_LIGHT_RGB),
        box((x0 - 0.01, w / 2 - 0.35, 0.8), (x0 + 0.05, w / 2 - 0.1, 1.0), TAIL_LIGHT_RGB),
    ]
    for x in (x1 - 2.4, x0 + 2.6, x0 + 3.8):
        for y in (w / 2 - 0.2, -w / 2 + 0.2):
            parts.append(wheel(x, y, 0.5, 0.35, sections=10))
    return parts


def actor_mesh(class_index: int, size_m: np.ndarray, rng: np.random.Generator, style: str = "classic"
               ) -> trimesh.Trimesh:
    """The mesh of one actor of class ``ACTOR_CLASSES[class_index]`` and size (l, w, h) metres.

    Body frame (x forward, y left, z up; origin on the ground under the footprint centre);
    the mesh's bounds are exactly the box ``[-l/2, l/2] x [-w/2, w/2] x [0, h]``. ``style``: one of the
    class's :data:`BODY_STYLES` (:func:`body_style` draws one); ``"classic"`` is the body every plain look
    draws, from the same draws of ``rng``.
    """
    size = np.asarray(size_m, dtype=np.float64)
    if size.shape != (3,) or not np.all(size > 0):
        raise ValueError(f"size_m: must be three positive lengths, got {size_m!r}")
    name = ACTOR_CLASSES[int(class_index)]
    if style == "classic":
        return _fit(_merge(_BUILDERS[name](size, rng)), size)
    known = [n for n, _ in BODY_STYLES.get(name, ())]
    if style not in known:
        raise ValueError(f"style: {name} has no body style {style!r} (known: {', '.join(known) or 'classic'})")
    if name == "car":
        parts = _car_style(size, rng, style)
    else:
        parts = {"articulated": _articulated, "coach": _coach}[style](size, rng)
    return _fit(_merge(parts), size)


# --------------------------------------------------------------------------- static world


def triangulate_polygon(xy: np.ndarray) -> np.ndarray:
    """Triangles (T, 3) int64 of a simple polygon (M, 2) by ear clipping (either orientation).

    Collinear vertices are dropped; a closing vertex equal to the first is ignored.
    """
    p = np.asarray(xy, dtype=np.float64)
    if len(p) > 3 and np.allclose(p[0], p[-1]):
        p = p[:-1]
    n = len(p)
    if n < 3:
        return np.zeros((0, 3), dtype=np.int64)
    area2 = np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    idx = list(range(n)) if area2 > 0 else list(range(n))[::-1]
    tris: list[tuple[int, int, int]] = []
    i, stall = 0, 0
    while len(idx) > 3 and stall <= len(idx):
        m = len(idx)
        a, b, c = idx[(i - 1) % m], idx[i % m], idx[(i + 1) % m]
        pa, pb, pc = p[a], p[b], p[c]
        cross = (pb[0] - pa[0]) * (pc[1] - pa[1]) - (pb[1] - pa[1]) * (pc[0] - pa[0])
        if abs(cross) < 1e-12:
            idx.pop(i % m)  # collinear: no triangle, just drop the vertex
            stall = 0
            continue
        if cross > 0:
            others = np.array([k for k in idx if k not in (a, b, c)], dtype=np.int64)
            inside = False
            if len(others):
                q = p[others]
                d1 = (pb[0] - pa[0]) * (q[:, 1] - pa[1]) - (pb[1] - pa[1]) * (q[:, 0] - pa[0])
                d2 = (pc[0] - pb[0]) * (q[:, 1] - pb[1]) - (pc[1] - pb[1]) * (q[:, 0] - pb[0])
                d3 = (pa[0] - pc[0]) * (q[:, 1] - pc[1]) - (pa[1] - pc[1]) * (q[:, 0] - pc[0])
                inside = bool(np.any((d1 >= 0) & (d2 >= 0) & (d3 >= 0)))
            if not inside:
                tris.append((a, b, c))
                idx.pop(i % m)
                stall = 0
                i = max(i - 1, 0)
                continue
        i += 1
        stall += 1
    if len(idx) == 3:
        tris.append((idx[0], idx[1], idx[2]))
    return np.array(tris, dtype=np.int64).reshape(-1, 3)


def _flat_polygon(points_m: np.ndarray, rgb: np.ndarray, dz: float) -> trimesh.Trimesh | None:
    pts = np.asarray(points_m, dtype=np.float64)
    tris = triangulate_polygon(pts[:, :2])
    if len(tris) == 0:
        return None
    v = pts.copy()
    if len(v) > 3 and np.allclose(v[0], v[-1]):
        v = v[:-1]
    v[:, 2] += dz
    # Wind every triangle counter-clockwise seen from above so it faces up (back faces are culled).
    m = trimesh.Trimesh(v, tris, process=False)
    return _coloured(m, rgb)


def _marking_quads(points_m: np.ndarray, width_m: float, dashed: bool, rgb: np.ndarray,
                   dash_m: float = 3.0, gap_m: float = 9.0) -> trimesh.Trimesh | None:
    """Quads along a polyline (dashes 3 m on, 9 m off where dashed), 2 cm above the road."""
    p = np.asarray(points_m, dtype=np.float64)
    if len(p) < 2:
        return None
    seg = np.diff(p, axis=0)
    seg_len = np.linalg.norm(seg[:, :2], axis=1)
    keep = seg_len > 1e-6
    starts, seg, seg_len = p[:-1][keep], seg[keep], seg_len[keep]
    if len(seg) == 0:
        return None
    s0 = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
    total = float(seg_len.sum())
    if dashed:
        on0 = np.arange(0.0, total, dash_m + gap_m)
        on = np.column_stack([on0, np.minimum(on0 + dash_m, total)])
    else:
        on = np.array([[0.0, total]])
    # Cut every "on" interval at the polyline's vertices: pieces (a, b) on one segment each.
    cuts = np.sort(np.concatenate([s0, [total], on.ravel()]))
    a, b = cuts[:-1], cuts[1:]
    mid = (a + b) / 2
    on_mask = np.zeros(len(mid), dtype=bool)
    j = np.searchsorted(on[:, 0], mid, side="right") - 1
    ok = j >= 0
    on_mask[ok] = mid[ok] < on[j[ok], 1]
    on_mask &= (b - a) > 1e-6
    a, b, mid = a[on_mask], b[on_mask], mid[on_mask]
    if len(a) == 0:
        return None
    k = np.clip(np.searchsorted(s0, mid, side="right") - 1, 0, len(seg) - 1)
    d = seg[k] / seg_len[k, None]
    normal = np.column_stack([-d[:, 1], d[:, 0], np.zeros(len(d))]) * (width_m / 2)
    pa = starts[k] + d * (a - s0[k])[:, None]
    pb = starts[k] + d * (b - s0[k])[:, None]
    v = np.stack([pa - normal, pb - normal, pb + normal, pa + normal], axis=1).reshape(-1, 3)
    v[:, 2] += 0.02
    base = np.arange(len(a))[:, None] * 4
    f = np.concatenate([base + np.array([0, 1, 2]), base + np.array([0, 2, 3])], axis=0)
    return _coloured(trimesh.Trimesh(v, f, process=False), rgb)


def _terrain(bounds: tuple[float, float, float, float], z_m: float, rng: np.random.Generator,
             far_m: float) -> trimesh.Trimesh:
    """Ground around the road: 40 m fields of seeded colour near it, one plain sheet beyond."""
    x0, y0, x1, y1 = bounds
    near = 400.0
    base = np.array([0.30, 0.38, 0.18]) if rng.uniform() < 0.6 else np.array([0.45, 0.42, 0.26])
    tile = 40.0
    xs = np.arange(x0 - near, x1 + near, tile)
    ys = np.arange(y0 - near, y1 + near, tile)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    gx, gy = gx.ravel(), gy.ravel()
    n = len(gx)
    v = np.stack([np.column_stack([gx, gy]), np.column_stack([gx + tile, gy]),
                  np.column_stack([gx + tile, gy + tile]), np.column_stack([gx, gy + tile])], axis=1)
    v = np.concatenate([v.reshape(-1, 2), np.full((4 * n, 1), z_m)], axis=1)
    base_idx = np.arange(n)[:, None] * 4
    f = np.concatenate([base_idx + np.array([0, 1, 2]), base_idx + np.array([0, 2, 3])], axis=0)
    jitter = base * rng.uniform(0.75, 1.25, (n, 1)) + rng.uniform(-0.04, 0.04, (n, 3))
    colours = np.concatenate([jitter, jitter], axis=0)
    fields = trimesh.Trimesh(v, f, process=False)
    rgba = np.empty((len(f), 4), dtype=np.uint8)
    rgba[:, :3] = np.round(np.clip(colours, 0, 1) * 255)
    rgba[:, 3] = 255
    fields.visual = trimesh.visual.ColorVisuals(mesh=fields, face_colors=rgba)
    # The far sheet is a frame around the fields (never under them: no z-fighting).
    X0, Y0, X1, Y1 = x0 - near, y0 - near, xs[-1] + tile, ys[-1] + tile
    F0, G0, F1, G1 = X0 - far_m, Y0 - far_m, X1 + far_m, Y1 + far_m
    sheets = [box((F0, G0, z_m - 0.01), (F1, Y0, z_m), base), box((F0, Y1, z_m - 0.01), (F1, G1, z_m), base),
              box((F0, Y0, z_m - 0.01), (X0, Y1, z_m), base), box((X1, Y0, z_m - 0.01), (F1, Y1, z_m), base)]
    return _merge([fields, *sheets])


def _place(mesh: trimesh.Trimesh, pose: np.ndarray) -> trimesh.Trimesh:
    x, y, z, yaw = pose
    T = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
    T[:3, 3] = [x, y, z]
    mesh.apply_transform(T)
    return mesh


def roadside_mesh(kind: int, size_m: np.ndarray, rng: np.random.Generator) -> trimesh.Trimesh:
    """A roadside object of kind ``ROADSIDE_KINDS[kind]`` in its own frame (footprint centre,
    x along its yaw), bounds ``[-l/2, l/2] x [-w/2, w/2] x [0, h]``."""
    ln, w, h = (float(s) for s in size_m)
    name = ROADSIDE_KINDS[int(kind)]
    steel = np.array([0.62, 0.63, 0.65]) * rng.uniform(0.85, 1.1)
    if name == "guard_rail":
        # Most roadside objects are rail segments of a few sizes: built once per size, painted per object.
        vertices, faces, post = _guard_rail_shape(ln, w, h)
        rail = trimesh.Trimesh(vertices.copy(), faces.copy(), process=False)
        rail.visual = trimesh.visual.ColorVisuals(mesh=rail, face_colors=np.where(post[:, None], _rgba(steel * 0.7),
                                                                                  _rgba(steel)))
        return rail
    if name == "pole":
        m = trimesh.creation.cylinder(radius=min(ln, w) / 2, height=h, sections=6)
        m.apply_translation([0, 0, h / 2])
        parts = [_coloured(m, steel * 0.8)]
    elif name == "sign":
        plate = [np.array([0.10, 0.25, 0.60]), np.array([0.10, 0.45, 0.20]), np.array([0.90, 0.90, 0.90]),
                 np.array([0.80, 0.10, 0.10])][int(rng.integers(0, 4))]
        ph = min(0.9 * w, 0.4 * h)
        parts = [box((-ln / 2, -w / 2, h - ph), (ln / 2, w / 2, h), plate),
                 box((-ln / 2, -0.04, 0.0), (ln / 2, 0.04, h - ph), steel * 0.8)]
    elif name == "tree":
        trunk_h = rng.uniform(0.25, 0.4) * h
        trunk = trimesh.creation.cylinder(radius=min(ln, w) * 0.06, height=trunk_h + 0.3, sections=6)
        trunk.apply_translation([0, 0, (trunk_h + 0.3) / 2])
        crown = trimesh.creation.icosphere(subdivisions=1)
        crown.apply_scale([ln / 2, w / 2, (h - trunk_h) / 2])
        crown.apply_translation([0, 0, trunk_h + (h - trunk_h) / 2])
        leaf = np.array([0.16, 0.30, 0.10]) * rng.uniform(0.7, 1.3) + rng.uniform(-0.03, 0.03, 3)
        parts = [_coloured(trunk, np.array([0.30, 0.22, 0.14])), _coloured(crown, leaf)]
    elif name == "building":
        wall = [np.array([0.72, 0.66, 0.55]), np.array([0.55, 0.30, 0.22]), np.array([0.60, 0.60, 0.62]),
                np.array([0.85, 0.82, 0.75])][int(rng.integers(0, 4))]
        parts = [box((-ln / 2, -w / 2, 0.0), (ln / 2, w / 2, h - 0.3), wall),
                 box((-ln / 2, -w / 2, h - 0.3), (ln / 2, w / 2, h), wall * 0.5)]
    else:  # parked vehicles are drawn as actors (they get truth boxes), not as scenery
        raise ValueError(f"kind: {name} is not drawn as scenery")
    return _fit(_merge(parts), np.array([ln, w, h]))


@functools.lru_cache(maxsize=64)
def _guard_rail_shape(ln: float, w: float, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A guard-rail segment of size ``(ln, w, h)`` metres (a beam on posts every 2 m, fitted to its
    box like every roadside mesh): vertices (V, 3) float64, faces (F, 3) int64 and which faces are the
    posts' (F,) bool (the rest are the beam's), all read-only.

    The shape depends on the size alone (the paint is drawn per object), and a road's rails are runs
    of equal segments (about 8 m; a handful of sizes a world), so a process builds it once per size:
    the same arrays, to the bit, as building every segment from its boxes
    (tests/sensors/test_render_reuse.py)."""
    white = (1.0, 1.0, 1.0)
    parts = [box((-ln / 2, -w / 2, h - 0.33), (ln / 2, w / 2, h), white)]
    for x in np.arange(-ln / 2 + 0.5, ln / 2, 2.0):
        parts.append(box((x - 0.06, -0.06, 0.0), (x + 0.06, 0.06, h - 0.33), white))
    fitted = _fit(_merge(parts), np.array([ln, w, h]))
    post = np.ones(len(fitted.faces), dtype=bool)
    post[:len(parts[0].faces)] = False
    vertices = np.array(fitted.vertices, dtype=np.float64)
    faces = np.array(fitted.faces, dtype=np.int64)
    for a in (vertices, faces, post):
        a.flags.writeable = False
    return vertices, faces, post


#: Side of a roadside tile (metres): a few hundred metres of road, a few thousand triangles.
ROADSIDE_TILE_M = 250.0


@dataclass(frozen=True)
class RoadsideTiles:
    """The roadside objects of a static world other than parked vehicles, in square tiles of
    ``tile_m`` metres on the ground plane (world frame), each tile's mesh built on demand.

    ``keys`` (T, 2) int64 the tiles' grid cells; ``lo``, ``hi`` (T, 3) the world-frame bounds of
    each tile's objects (metres; a conservative box: every object's footprint circle and height);
    ``members`` the rows of the world's objects in each tile (T arrays of int64). Each object
    is painted from its own Generator (``stream_rng(seed, Stream.RENDER_ROADSIDE_MESH, row)``), so a
    tile's mesh is the same whichever tiles were built before it, and the same bytes every time.
    """

    world: StaticWorld
    seed: int
    tile_m: float
    keys: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    members: tuple[np.ndarray, ...]

    @classmethod
    def of(cls, world: StaticWorld, seed: int, tile_m: float = ROADSIDE_TILE_M) -> RoadsideTiles:
        kinds = np.asarray(world.object_kinds, dtype=np.int64).reshape(-1)
        pose = np.asarray(world.object_pose, dtype=np.float64).reshape(-1, 4)
        size = np.asarray(world.object_size_m, dtype=np.float64).reshape(-1, 3)
        rows = np.flatnonzero(kinds != ROADSIDE_KINDS.index("parked_vehicle"))
        cells = np.floor(pose[rows, :2] / tile_m).astype(np.int64)
        keys, inverse = np.unique(cells, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        radius = np.hypot(size[rows, 0], size[rows, 1]) / 2
        lo_obj = np.column_stack([pose[rows, :2] - radius[:, None], pose[rows, 2]])
        hi_obj = np.column_stack([pose[rows, :2] + radius[:, None], pose[rows, 2] + size[rows, 2]])
        n = len(keys)
        lo, hi = np.full((n, 3), np.inf), np.full((n, 3), -np.inf)
        np.minimum.at(lo, inverse, lo_obj)
        np.maximum.at(hi, inverse, hi_obj)
        order = np.argsort(inverse, kind="stable")
        members = tuple(np.split(rows[order], np.cumsum(np.bincount(inverse, minlength=n))[:-1])) if n else ()
        return cls(world=world, seed=int(seed), tile_m=float(tile_m), keys=keys, lo=lo, hi=hi, members=members)

    def __len__(self) -> int:
        return len(self.keys)

    def near(self, point_m: np.ndarray, radius_m: float) -> np.ndarray:
        """The tiles (indices, ascending) whose bounds come within ``radius_m`` of ``point_m`` (3,) world."""
        p = np.asarray(point_m, dtype=np.float64).reshape(3)
        gap = np.maximum(np.maximum(self.lo - p, p - self.hi), 0.0)
        return np.flatnonzero(np.einsum("ij,ij->i", gap, gap) <= radius_m * radius_m)

    def mesh(self, tile: int) -> trimesh.Trimesh:
        """The merged mesh of tile ``tile``'s objects in the world frame."""
        w = self.world
        parts = []
        for row in self.members[tile]:
            rng = stream_rng(self.seed, Stream.RENDER_ROADSIDE_MESH, int(row))
            parts.append(_place(roadside_mesh(int(w.object_kinds[row]), np.asarray(w.object_size_m[row]), rng),
                                np.asarray(w.object_pose[row], dtype=np.float64)))
        return _merge(parts)


#: The terrain's sheet lies this far below the lowest road or sidewalk (no z-fighting with the paved surfaces,
#: which are all at least this much above it: rain's wet-road test, :func:`sensors.render.weather.paved`).
TERRAIN_BELOW_PAVED_M = 0.15


def terrain_height_m(world: StaticWorld) -> float:
    """The world z (m) of the flat terrain around the roads: :data:`TERRAIN_BELOW_PAVED_M` below the lowest
    point of any road or sidewalk polygon (0 m less that without any)."""
    zs = [float(np.asarray(p)[:, 2].min()) for p in [*world.road_polygons, *getattr(world, "sidewalk_polygons", [])]
          if len(p)]
    return (min(zs) if zs else 0.0) - TERRAIN_BELOW_PAVED_M


def static_ground_parts(world: StaticWorld, rng: np.random.Generator, far_m: float = 2000.0
                        ) -> list[tuple[str, trimesh.Trimesh]]:
    """The parts of the ground, in the order :func:`static_world_meshes` merges them, each with its kind:
    ``"terrain"`` (one mesh: the fields and the far sheet), ``"road"`` (one a road polygon), ``"sidewalk"``,
    ``"marking"`` (one a lane marking's quads). The colours come from ``rng``, in a fixed order."""
    polys = [np.asarray(p, dtype=np.float64) for p in world.road_polygons]
    sidewalks = [np.asarray(p, dtype=np.float64) for p in getattr(world, "sidewalk_polygons", [])]
    z_ground = terrain_height_m(world)
    bounds = world.bounds_m
    if bounds == (0.0, 0.0, 0.0, 0.0) and polys:
        allp = np.concatenate(polys)
        bounds = (allp[:, 0].min(), allp[:, 1].min(), allp[:, 0].max(), allp[:, 1].max())
    ground: list[tuple[str, trimesh.Trimesh]] = [("terrain", _terrain(bounds, z_ground, rng, far_m))]
    asphalt = np.array([0.24, 0.24, 0.25]) * rng.uniform(0.8, 1.15)
    for p in polys:
        m = _flat_polygon(p, asphalt * rng.uniform(0.95, 1.05), 0.0)
        if m is not None:
            ground.append(("road", m))
    for p in sidewalks:
        m = _flat_polygon(p, np.array([0.55, 0.54, 0.52]) * rng.uniform(0.9, 1.1), 0.01)
        if m is not None:
            ground.append(("sidewalk", m))
    paint_rgb = np.array([0.85, 0.85, 0.82]) * rng.uniform(0.8, 1.0)
    for lm in world.lane_markings:
        m = _marking_quads(lm.points_m, lm.width_m, lm.dashed, paint_rgb)
        if m is not None:
            ground.append(("marking", m))
    return ground


def static_world_meshes(world: StaticWorld, rng: np.random.Generator, seed: int,
                        far_m: float = 2000.0) -> tuple[trimesh.Trimesh, RoadsideTiles]:
    """The ground (terrain, roads, sidewalks, lane markings) merged into one mesh in the world
    frame (its colours from ``rng``; :func:`static_ground_parts`), and the roadside objects other than
    parked vehicles as :class:`RoadsideTiles` of the drive's ``seed``."""
    return _merge([m for _, m in static_ground_parts(world, rng, far_m)]), RoadsideTiles.of(world, seed)
