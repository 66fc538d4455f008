"""The camera renderer: the rig's cameras drawn with pyrender (headless, EGL), with truth.

Public API
----------
``CameraRenderer(rig, static_world, settings=None, *, seed, actor_ids=None, actor_classes=None,
actor_sizes_m=None, reuse_contexts=False)``
    Builds the scene once: the static world (two merged meshes), one node per actor
    (meshes built once per actor id, seeded by ``(seed, Stream.RENDER_ACTOR_MESH, actor_id)``: before the first frame
    for the actors given, otherwise the first time an actor appears), one camera node per
    rig camera, the sun and the ambient light drawn from ``settings`` with ``seed``. Under a look's
    ``bodies = "varied"`` a pedestrian walks (:mod:`sensors.render.gait`): one node per gait pose,
    each built the first time the pedestrian takes it, and each frame shows the pose of the frame's time.
    With ``reuse_contexts`` the two EGL contexts (with their compiled shaders) and each
    camera's ray geometry come from the process's pool (:mod:`sensors.render.contexts`) and
    go back to it on ``close()``: the next drive of the same rig skips building them, and
    renders the same images, byte for byte, as it would in a fresh process.
``CameraRenderer.render(camera_name, state) -> CameraFrame``
    One frame of one camera with the actors where ``state`` (a ``sim.state.WorldState``)
    has them: pass the state at THAT camera's timestamp (``TrafficRun.state_at(t_ns)``),
    every camera runs on its own clock. Per frame only node poses and visibility change (and which
    gait pose of a walking pedestrian is shown).
``CameraFrame``: ``camera``, ``t_ns``, ``rgb`` (H, W, 3) uint8, ``truth`` (a
    :class:`~sensors.render.truth.CameraTruth`), ``depth_m`` (H, W) float32 (0 where sky).
``write_png(path, rgb)``, ``write_quicklook(path, frame)``: lossless PNG (atomic), and the
    frame with its truth boxes drawn (``sensors.render.truth.draw_truth``).
``CameraRenderer.close()`` (or use it as a context manager) frees the GL contexts, or hands
    them back to the pool (wiped of the drive's meshes) with ``reuse_contexts``.

How a frame is made
-------------------
1. Cull: the actors whose 3-D box (clipped to the near plane) projects into the image are
   drawn, the rest hidden.
2. Colour render (pyrender, 4x MSAA, sun + ambient, flat-shaded face colours). The static
   world never moves, so its light is baked into its colours and it is drawn with pyrender's
   unlit shader; the actors get pyrender's lit shader. Under a look's ``textures`` the static world's meshes
   carry textures too (:mod:`sensors.render.textures`: drawn and applied once per drive, one primitive per
   texture), which the unlit shader multiplies into the baked colours. The colour pass skips pyrender's depth
   readback (the instance render supplies depth).
3. Instance render (pyrender's SEG flag): each drawn actor gets a per-frame slot colour,
   the ground and the roadside objects one code each; its depth buffer gives the range of
   every pixel.
4. Sky and haze: sky pixels get a per-camera horizon-to-zenith gradient; the rest is
   blended towards the horizon colour with transmission ``exp(-beta range)`` (Koschmieder).
   Then optical blur and Gaussian sensor noise, seeded by ``(seed, camera, t_ns)``. A camera whose
   lens distorts (its intrinsics' ``k1 ... k3``, from the look's ``lens_distortion``) is drawn up to here
   on a larger pinhole canvas and bent into its image before the blur, with the instance render and the
   depth (:class:`_Lens`), so its truth is that of the distorted pixels.
5. Truth: from the slot image, per actor the visible pixel count and the tight box
   (``scipy.ndimage.find_objects``). Unoccluded pixel counts: an actor whose image
   rectangle overlaps no other drawn actor and holds no roadside-object pixel is wholly
   visible (the ground never occludes); the others are rendered alone in a small
   ``solo_viewport_px`` viewport with an off-centre camera over their rectangle (at the
   camera's own scale when the rectangle fits, else scaled down and counted back up), so
   visibility costs a fraction of a millisecond per occluded actor, not a full render.
   Last, from the finished image, each kept actor's contrast against the background beside
   its box and whether a person could see it (``sensors.render.truth.object_contrast``,
   ``perceivable``).

Pixel convention: pyrender's ``IntrinsicsCamera(fx, fy, cx, cy)`` maps a camera-frame point
to window coordinates ``u = fx X/Z + cx``, ``v = fy Y/Z + cy`` (after its y flip) with pixel
centres at +0.5, which is the project's convention (``rvd.geometry``), so K goes in as it
is; the tests check projected points land where ``rvd.geometry.project_points`` says.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import sys

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from dataclasses import dataclass
from pathlib import Path
from typing import cast

import cv2
import numpy as np
import pyrender
import trimesh
from scipy import ndimage

from rvd import geometry
from rvd.atomic import write_bytes_atomic
from rvd.calibration import CameraCalibration, CameraIntrinsics, ImageSize, Rig
from rvd.drive import PNG_COMPRESSION, png_bytes, png_rgb
from sensors.render import effects, gait, lighting, weather
from sensors.render.config import CameraConditions, CameraSettings, draw_conditions
from sensors.render.contexts import POOL
from sensors.render.look import (
    AUTO_EXPOSURE_GAIN_RANGE,
    AUTO_EXPOSURE_TARGET,
    NOISE_FREE_GAIN,
    LookConditions,
    LookSettings,
    draw_look,
    with_lens,
)
from sensors.render.meshes import (
    RoadsideTiles,
    actor_mesh,
    body_style,
    static_ground_parts,
    static_world_meshes,
    terrain_height_m,
)
from sensors.render.motion import (
    FrameFlow,
    Movers,
    Remap,
    RollingShutter,
    expose,
    pixel_flow,
    rolling_shutter,
    warp,
)
from sensors.render.textures import Skin, StaticTextures
from sensors.render.truth import (
    CameraTruth,
    box_corners_world,
    draw_truth,
    object_contrast,
    perceivable,
    projected_rects,
    truncation,
)
from sim.state import ACTOR_CLASSES, CLASS_INDEX, ROADSIDE_KINDS, StaticWorld, WorldState, wrap_angle
from sim.streams import Stream, stream_rng

_U64 = (1 << 64) - 1
#: Colour of the sun (times its intensity).
_SUN_RGB = (1.0, 0.98, 0.94)
#: Margin of the per-camera noise bank: frames take windows at offsets in [0, pad).
_NOISE_PAD = 256


@dataclass(frozen=True)
class CameraFrame:
    """One rendered frame: ``rgb`` (H, W, 3) uint8, ``truth``, ``depth_m`` (H, W) float32
    metres along the optical axis (0 where nothing was drawn: sky)."""

    camera: str
    t_ns: int
    rgb: np.ndarray
    truth: CameraTruth
    depth_m: np.ndarray


def _pyrender_mesh(mesh: trimesh.Trimesh, metallic: float, roughness: float,
                   baked: CameraConditions | None = None, sun_rgb: tuple[float, float, float] = _SUN_RGB,
                   recolour: np.ndarray | None = None) -> pyrender.Mesh:
    """Flat-shaded, opaque pyrender mesh with the trimesh's face colours as vertex colours.

    With ``baked``, the sun (of colour ``sun_rgb``) and ambient light of those conditions are baked
    into the colours (the mesh must not move: its normals are world normals) and the mesh is meant for
    pyrender's unlit FLAT shader, see :func:`_install_baked_shading`. ``recolour`` (3, 3) transforms the
    sRGB face colours first (a randomised look's colour matrix)."""
    positions = mesh.vertices[mesh.faces].reshape(-1, 3).astype(np.float32)
    normals = np.repeat(mesh.face_normals, 3, axis=0).astype(np.float32)
    colours = np.repeat(mesh.visual.face_colors[:, :4].astype(np.float32) / 255.0, 3, axis=0)
    _light_colours(colours, normals, baked, sun_rgb, recolour)
    material = pyrender.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=metallic,
                                                  roughnessFactor=roughness, alphaMode="OPAQUE")
    return pyrender.Mesh([pyrender.Primitive(positions=positions, normals=normals, color_0=colours,
                                             material=material, mode=pyrender.constants.GLTF.TRIANGLES)])


def _light_colours(colours: np.ndarray, normals: np.ndarray, baked: CameraConditions | None,
                   sun_rgb: tuple[float, float, float], recolour: np.ndarray | None) -> None:
    """:func:`_pyrender_mesh`'s vertex colours (N, 4) float32 sRGB in place: recoloured, made linear, with the
    light baked in (then sRGB again) when ``baked``, opaque."""
    if recolour is not None:
        colours[:, :3] = np.clip(colours[:, :3] @ np.asarray(recolour, dtype=np.float32).T, 0.0, 1.0)
    # Mesh colours are sRGB; pyrender shades vertex colours as linear and gamma-encodes the output.
    colours[:, :3] **= 2.2
    if baked is not None:
        # pyrender's lit shader for a rough dielectric: ambient + (1 - F)(1 - 0.04) I cos / pi, F ~ 0.04.
        sun = np.asarray(baked.sun_direction_world, dtype=np.float32)
        cos = np.clip(normals @ sun, 0.0, None)[:, None]
        light = baked.ambient + 0.92 * baked.sun_intensity * cos / np.pi * np.array(sun_rgb, dtype=np.float32)
        colours[:, :3] = np.clip(colours[:, :3] * light, 0.0, 1.0) ** (1.0 / 2.2)
    colours[:, 3] = 1.0  # opaque: pyrender would sort and blend anything with alpha < 1


def _skinned_mesh(mesh: trimesh.Trimesh, skins: list[Skin], textures: dict[int, pyrender.Texture],
                  baked: CameraConditions, sun_rgb: tuple[float, float, float] = _SUN_RGB,
                  recolour: np.ndarray | None = None) -> pyrender.Mesh:
    """A static mesh under a look's textures (:mod:`sensors.render.textures`): one primitive per skin, its
    colours lit as :func:`_pyrender_mesh` bakes them, times its texture in pyrender's unlit shader. ``textures``
    caches one pyrender texture per image (by ``id``), shared by every primitive that shows it; textures are
    sampled from the nearest mipmap level (bilinear within it: on llvmpipe about half the per-frame cost of
    trilinear filtering)."""
    primitives = []
    face_rgba = np.asarray(mesh.visual.face_colors)[:, :4].astype(np.float32) / 255.0
    for skin in skins:
        faces = np.asarray(skin.faces, dtype=np.int64)
        if len(faces) == 0:
            continue
        positions = mesh.vertices[mesh.faces[faces]].reshape(-1, 3).astype(np.float32)
        normals = np.repeat(mesh.face_normals[faces], 3, axis=0).astype(np.float32)
        rgba = face_rgba[faces]
        if skin.colours is not None:
            rgba[:, :3] = np.asarray(skin.colours, dtype=np.float32)
        colours = np.repeat(rgba, 3, axis=0)
        _light_colours(colours, normals, baked, sun_rgb, recolour)
        texture = None
        if skin.image is not None:
            texture = textures.get(id(skin.image))
            if texture is None:
                texture = textures[id(skin.image)] = pyrender.Texture(
                    source=skin.image, source_channels="RGB",
                    sampler=pyrender.Sampler(minFilter=pyrender.constants.GLTF.LINEAR_MIPMAP_NEAREST))
        material = pyrender.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=0.0,
                                                      roughnessFactor=1.0, alphaMode="OPAQUE",
                                                      baseColorTexture=texture)
        primitives.append(pyrender.Primitive(positions=positions, normals=normals, color_0=colours,
                                             texcoord_0=None if texture is None else skin.uv, material=material,
                                             mode=pyrender.constants.GLTF.TRIANGLES))
    return pyrender.Mesh(primitives)


def _random_paint(mesh: trimesh.Trimesh, rng: np.random.Generator) -> trimesh.Trimesh:
    """The mesh with each of its distinct face colours replaced by a uniformly random sRGB colour
    (domain randomisation's random object colours); the shape is untouched."""
    colours = np.asarray(mesh.visual.face_colors)
    unique, inverse = np.unique(colours[:, :3], axis=0, return_inverse=True)
    new = np.round(rng.uniform(0.0, 255.0, (len(unique), 3))).astype(np.uint8)
    faces = colours.copy()
    faces[:, :3] = new[inverse.reshape(-1)]
    out = mesh.copy()
    out.visual.face_colors = faces
    return out


def _install_baked_shading(renderer: pyrender.OffscreenRenderer) -> None:
    """Draw the primitives of ``renderer._renderer.baked_primitive_ids`` (a set of ``id()``;
    set per drive by :meth:`_RenderContexts.bake`) with pyrender's unlit FLAT shader in colour
    renders (their light is baked in), everything else with its lit shader.

    The static world covers most of the image and never moves, so its lighting is exact when
    baked, and the per-pixel PBR shader (most of a colour render's cost on llvmpipe) runs
    only on the actors. pyrender picks one shader per render call; this wraps its (private,
    pinned: pyrender < 0.2) per-primitive program choice. Installed once per context."""
    inner = renderer._renderer
    original = inner._get_primitive_program
    inner.baked_primitive_ids = frozenset()

    def program(primitive: pyrender.Primitive, flags: int, program_flags: int) -> object:
        if (id(primitive) in inner.baked_primitive_ids
                and not flags & (pyrender.RenderFlags.SEG | pyrender.RenderFlags.DEPTH_ONLY)):
            flags |= pyrender.RenderFlags.FLAT
        return original(primitive, flags, program_flags)

    inner._get_primitive_program = program


def _install_colour_only_readback(renderer: pyrender.OffscreenRenderer) -> None:
    """Let colour renders skip pyrender's depth readback (and its per-pixel linearisation in
    numpy) while ``renderer._renderer.colour_only`` is set: the frame's depth comes from the
    instance render instead. Same blit and colour read as pyrender's own (pyrender < 0.2); instance renders
    through :func:`_read_seg_and_depth`. (PyOpenGL, a heavy import, loads with pyrender, only where a renderer
    exists: the helpers import it where they run.)"""
    inner = renderer._renderer
    original = inner._read_main_framebuffer
    inner.colour_only = False

    def read(scene: pyrender.Scene, flags: int) -> object:
        if not inner.colour_only or flags & (pyrender.RenderFlags.DEPTH_ONLY | pyrender.RenderFlags.SEG):
            if (flags & pyrender.RenderFlags.SEG and not flags & (pyrender.RenderFlags.DEPTH_ONLY
                                                                  | pyrender.RenderFlags.RGBA)
                    and scene.main_camera_node.camera.zfar is not None and sys.platform != "darwin"):
                return _read_seg_and_depth(inner, scene)
            return original(scene, flags)
        _resolve_main_framebuffer(inner, depth=False)
        return _read_main_colour(inner), None

    inner._read_main_framebuffer = read


#: Framebuffer sets of other sizes a context keeps besides its current one (a rig's cameras differ in size
#: when a lens grows their canvases; a stereo rig has three cameras).
_PARKED_FRAMEBUFFERS = 2
_FRAMEBUFFER_FIELDS = ("_main_fb", "_main_cb", "_main_db", "_main_fb_ms", "_main_cb_ms", "_main_db_ms")


def _install_framebuffer_per_size(renderer: pyrender.OffscreenRenderer) -> None:
    """Keep one set of framebuffers per viewport size instead of one: pyrender (< 0.2) deletes its main
    framebuffers and makes new ones whenever the viewport's size changes, which a rig whose cameras differ in
    size (a distorting lens's canvas) did twice per frame set, at about 7 ms each on llvmpipe. The others stay
    bound to the context (at most :data:`_PARKED_FRAMEBUFFERS`, the oldest deleted) and come back when their
    size does; what a render draws and reads is the same."""
    from OpenGL import GL

    inner = renderer._renderer
    original = inner._configure_main_framebuffer
    parked: dict[tuple[int, int], tuple[int, ...]] = {}

    def configure() -> None:
        size = (inner.viewport_width, inner.viewport_height)
        if inner._main_fb is not None and tuple(inner._main_fb_dims) == size:
            return
        if inner._main_fb is not None:
            parked[tuple(inner._main_fb_dims)] = tuple(getattr(inner, f) for f in _FRAMEBUFFER_FIELDS)
        for f in _FRAMEBUFFER_FIELDS:
            setattr(inner, f, None)
        inner._main_fb_dims = (None, None)
        if size in parked:
            for f, v in zip(_FRAMEBUFFER_FIELDS, parked.pop(size), strict=True):
                setattr(inner, f, v)
            inner._main_fb_dims = size
        else:
            original()
        while len(parked) > _PARKED_FRAMEBUFFERS:
            fb, cb, db, fb_ms, cb_ms, db_ms = parked.pop(next(iter(parked)))
            GL.glDeleteFramebuffers(2, [fb, fb_ms])
            GL.glDeleteRenderbuffers(4, [cb, cb_ms, db, db_ms])

    inner._configure_main_framebuffer = configure


def _read_seg_and_depth(inner: object, scene: pyrender.Scene) -> tuple[np.ndarray, np.ndarray]:
    """pyrender's (< 0.2) read of an instance render, (colour (H, W, 3) uint8, depth (H, W) float32 m, 0 where
    nothing was drawn), the same bytes, with the depth buffer linearised over the whole image in place instead
    of through boolean gathers and scatters (half the time of a frame's largest numpy step)."""
    from OpenGL import GL

    width, height = _resolve_main_framebuffer(inner, depth=True)
    buf = GL.glReadPixels(0, 0, width, height, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT)
    window = np.flip(np.frombuffer(buf, dtype=np.float32).reshape((height, width)), axis=0)
    z_near, z_far = scene.main_camera_node.camera.znear, scene.main_camera_node.camera.zfar
    # pyrender's arithmetic, step for step in float32: 2 n f / (f + n - (2 w - 1) (f - n)); the far plane 0.
    depth = 2.0 * window - 1.0
    depth *= z_far - z_near
    np.subtract(z_far + z_near, depth, out=depth)
    np.divide(2.0 * z_near * z_far, depth, out=depth)
    depth[window == 1.0] = 0.0
    return _read_main_colour(inner), depth


def _resolve_main_framebuffer(inner: object, depth: bool) -> tuple[int, int]:
    """Blit pyrender's (< 0.2) multisampled main framebuffer into its plain one (colour, and the depth too when
    ``depth``) and bind that for reading, as pyrender's own read does; returns its (width, height)."""
    from OpenGL import GL

    width, height = inner._main_fb_dims[0], inner._main_fb_dims[1]
    GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, inner._main_fb_ms)
    GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, inner._main_fb)
    GL.glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, GL.GL_COLOR_BUFFER_BIT, GL.GL_LINEAR)
    if depth:
        GL.glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, GL.GL_DEPTH_BUFFER_BIT, GL.GL_NEAREST)
    GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, inner._main_fb)
    return width, height


def _read_main_colour(inner: object) -> np.ndarray:
    """The resolved main framebuffer's colour (H, W, 3) uint8, top row first (a read-only view)."""
    from OpenGL import GL

    width, height = inner._main_fb_dims[0], inner._main_fb_dims[1]
    buf = GL.glReadPixels(0, 0, width, height, GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
    return np.flip(np.frombuffer(buf, dtype=np.uint8).reshape((height, width, 3)), axis=0)


def _install_stable_draw_order(renderer: pyrender.OffscreenRenderer) -> None:
    """Draw the scene's mesh nodes in an order fixed by the scene alone: pyrender's own (opaque, then
    transparent, each far to near by node position), with ties broken by node name.

    pyrender (< 0.2) sorts ``scene.mesh_nodes``, a set, with a stable sort, so nodes at the same
    distance keep the set's order, which follows their ``id()`` (memory addresses: it changes from
    process to process and with what was allocated before). The ground and every roadside tile sit at
    the world origin, so they always tie; where two of them meet at the same depth, the one drawn first
    wins the 4x-MSAA samples there, and a recording's pixels there changed by a few DN from run to run.
    Every mesh node of the renderer's scenes is named (``ground``, ``tile <t>``, ``actor <id>``, ``actor <id>
    pose <k>``). Hidden nodes are left out before the sort (every pass of pyrender's skips them anyway, and
    leaving them out of a stable sort keeps the others' order): the actors out of view and a walking
    pedestrian's other gait poses cost nothing per render. Installed once per context."""
    inner = renderer._renderer

    def sorted_mesh_nodes(scene: pyrender.Scene) -> list[pyrender.Node]:
        cam = scene.get_pose(scene.main_camera_node)[:3, 3]
        return sorted((n for n in scene.mesh_nodes if n.mesh.is_visible),
                      key=lambda n: (bool(n.mesh.is_transparent),
                                     -float(np.linalg.norm(scene.get_pose(n)[:3, 3] - cam)), n.name or ""))

    inner._sorted_mesh_nodes = sorted_mesh_nodes


def _slots_of(seg: np.ndarray) -> np.ndarray:
    """The slot numbers (H, W) int32 of an instance render's colours ``seg`` (H, W, 3) uint8, R + 256 G + 65536 B:
    the three bytes and a fourth (OpenCV's alpha, then cleared) read as one little-endian int32 each (3 ms a
    frame at 1280x960; shifts and ors on int32 copies took 10-17)."""
    h, w = seg.shape[:2]
    packed = cv2.cvtColor(seg, cv2.COLOR_RGB2RGBA).view("<i4").reshape(h, w)
    packed &= 0xFFFFFF
    return packed.astype(np.int32, copy=False)


def _slot_colours(slots: np.ndarray) -> np.ndarray:
    """Slot numbers (N,) as SEG colours (N, 3) 0..255: R + 256 G + 65536 B."""
    s = np.asarray(slots, dtype=np.int64)
    return np.stack([s & 255, (s >> 8) & 255, (s >> 16) & 255], axis=1)


@functools.lru_cache(maxsize=8)
def _camera_rays(cam: CameraCalibration) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel ray geometry of one camera (computed once per calibration and process; read-only), from its
    calibration alone: the ray-length factor
    (H, W) float32 (range / depth of each pixel) and the sky gradient's position (H, W, 1)
    float32 in [0, 1] (0 at the horizon, 1 from 35 degrees elevation up).

    The ego moves in the plane, so a pixel's elevation depends on the camera's mounting only."""
    h, w = cam.image_size.height_px, cam.image_size.width_px
    k = cam.intrinsics
    # Normalised ray (x, y, 1) of each pixel centre, separable in u and v.
    x = ((np.arange(w, dtype=np.float32) + 0.5 - k.cx_px) / k.fx_px)[None, :]
    y = ((np.arange(h, dtype=np.float32) + 0.5 - k.cy_px) / k.fy_px)[:, None]
    ray_len = np.sqrt(x * x + y * y + 1.0).astype(np.float32)
    R = cam.T_ego_from_sensor_array[:3, :3].astype(np.float32)
    up = (R[2, 0] * x + R[2, 1] * y + R[2, 2]) / ray_len  # sine of the elevation
    t = (np.clip(np.arcsin(np.clip(up, -1, 1)) / np.float32(np.deg2rad(35.0)), 0.0, 1.0) ** 0.7)[..., None]
    ray_len.flags.writeable = False
    t.flags.writeable = False
    return ray_len, t


#: Pixels of pinhole canvas kept beyond what a distorting lens's image needs (for the bilinear samples).
_LENS_MARGIN_PX = 2


@dataclass(frozen=True)
class _Lens:
    """A camera's distorting lens (docs/cameras.md, "Lens distortion"). The frame is drawn as before on the
    pinhole ``canvas`` (the camera without distortion, its image grown by whole pixels on each side so that
    it holds every ray the lens's image sees) and bent into the image by one ``cv2.remap``: ``maps`` (two
    (H, W) float32, canvas pixel indices) give each image pixel's ray on the canvas. ``footprint`` (Hc, Wc)
    bool: the canvas pixels whose rays the image shows; ``shown`` its integral image."""

    canvas: CameraCalibration
    maps: tuple[np.ndarray, np.ndarray]
    footprint: np.ndarray
    shown: np.ndarray
    remap: Remap = dataclasses.field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "remap", Remap(self.maps))  # fixed-point maps, made once per calibration

    def apply(self, array: np.ndarray, nearest: bool = False) -> np.ndarray:
        """A canvas-sized ``array`` (Hc, Wc[, C]) as the image shows it (H, W[, C]): bilinear, or nearest for
        the segmentation and the depth."""
        return warp(array, self.remap, nearest)

    def truncation(self, rects: np.ndarray) -> np.ndarray:
        """Share (N,) of each projected rectangle (N, 4, canvas pixels) the image does not show: of the
        pixels it touches, those outside the footprint."""
        r = np.nan_to_num(np.asarray(rects, dtype=np.float64).reshape(-1, 4), nan=0.0)
        hc, wc = self.footprint.shape
        lo, hi = np.floor(r[:, :2]), np.ceil(r[:, 2:])
        area = np.prod(np.clip(hi - lo, 0, None), axis=1)
        x0, x1 = (np.clip(v, 0, wc).astype(np.int64) for v in (lo[:, 0], hi[:, 0]))
        y0, y1 = (np.clip(v, 0, hc).astype(np.int64) for v in (lo[:, 1], hi[:, 1]))
        s = self.shown
        inside = (s[y1, x1] - s[y0, x1] - s[y1, x0] + s[y0, x0]).astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(area > 0, 1.0 - inside / area, 1.0)
        return np.clip(out, 0.0, 1.0)


@functools.lru_cache(maxsize=16)
def _lens(cam: CameraCalibration) -> _Lens | None:
    """The camera's lens (its canvas, maps and footprint; computed once per calibration and process), or None
    for a pinhole camera."""
    i = cam.intrinsics
    if not i.has_distortion:
        return None
    w, h = cam.image_size.width_px, cam.image_size.height_px
    # The image's outline (pixel edges) as pinhole pixels: a lens maps the inside to the inside, so the
    # canvas that holds the outline's rays holds all of the image's.
    xs, ys = np.arange(w + 1, dtype=np.float64), np.arange(h + 1, dtype=np.float64)
    outline = np.concatenate([np.column_stack([xs, 0 * xs]), np.column_stack([xs, 0 * xs + h]),
                              np.column_stack([0 * ys, ys]), np.column_stack([0 * ys + w, ys])])
    pin = cam.undistort_px(outline)
    m = _LENS_MARGIN_PX
    left, top = (max(0, int(np.ceil(-pin[:, a].min()))) + m for a in (0, 1))
    right = max(0, int(np.ceil(pin[:, 0].max() - w))) + m
    bottom = max(0, int(np.ceil(pin[:, 1].max() - h))) + m
    canvas = dataclasses.replace(cam, image_size=ImageSize(w + left + right, h + top + bottom),
                                 intrinsics=CameraIntrinsics(i.fx_px, i.fy_px, i.cx_px + left, i.cy_px + top))
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float64) + 0.5, np.arange(h, dtype=np.float64) + 0.5)
    src = cam.undistort_px(np.column_stack([gx.ravel(), gy.ravel()]))
    maps = ((src[:, 0] + (left - 0.5)).reshape(h, w).astype(np.float32),
            (src[:, 1] + (top - 0.5)).reshape(h, w).astype(np.float32))
    hc, wc = canvas.image_size.height_px, canvas.image_size.width_px
    cx, cy = np.meshgrid(np.arange(wc, dtype=np.float64) + (0.5 - left), np.arange(hc, dtype=np.float64) + (0.5 - top))
    seen = cam.distort_px(np.column_stack([cx.ravel(), cy.ravel()]))
    with np.errstate(invalid="ignore"):
        footprint = ((seen[:, 0] >= 0) & (seen[:, 0] < w) & (seen[:, 1] >= 0) & (seen[:, 1] < h)).reshape(hc, wc)
    for a in (*maps, footprint):
        a.flags.writeable = False
    return _Lens(canvas=canvas, maps=maps, footprint=footprint, shown=cv2.integral(footprint.astype(np.uint8)))


def _canvas(cam: CameraCalibration) -> CameraCalibration:
    """The calibration a camera's frame is drawn with: its own, or its lens's pinhole canvas."""
    lens = _lens(cam)
    return cam if lens is None else lens.canvas


def _contexts_key(rig: Rig, settings: CameraSettings) -> tuple[object, ...]:
    """What the pooled contexts depend on: the solo viewport's side alone. The main context keeps a set of
    framebuffers per image size (:func:`_install_framebuffer_per_size`) and the cameras' ray geometry is kept
    per calibration (:func:`_camera_rays`), so drives of other rigs, and of a look that draws each drive its own
    lens (other canvas sizes), draw on the same contexts."""
    return (settings.solo_viewport_px,)


class _RenderContexts:
    """The parts of a :class:`CameraRenderer` that depend on neither the static world nor the
    seed, which the process-wide pool (:mod:`sensors.render.contexts`) keeps between drives.

    ``main``: the offscreen renderer (EGL context, framebuffers, compiled shaders) of the colour
    and instance renders, with the baked-shading and colour-only hooks installed; ``solo``: the
    small one of the solo renders (``solo_viewport_px`` square). A drive's state goes in through the
    scenes it renders and :meth:`bake`; :meth:`clear` takes it out again."""

    def __init__(self, rig: Rig, settings: CameraSettings) -> None:
        self.key = _contexts_key(rig, settings)
        first = rig.cameras[0].image_size
        self.main = pyrender.OffscreenRenderer(first.width_px, first.height_px)
        _install_baked_shading(self.main)
        _install_colour_only_readback(self.main)
        _install_framebuffer_per_size(self.main)
        n_solo = settings.solo_viewport_px
        self.solo = pyrender.OffscreenRenderer(n_solo, n_solo)
        for r in (self.main, self.solo):
            _install_stable_draw_order(r)

    def bake(self, meshes: list[pyrender.Mesh]) -> None:
        """Draw ``meshes`` (parts of this drive's static world) with the unlit shader in colour renders."""
        inner = self.main._renderer
        inner.baked_primitive_ids = inner.baked_primitive_ids | {id(p) for m in meshes for p in m.primitives}

    def unbake(self, meshes: list[pyrender.Mesh]) -> None:
        """Forget ``meshes`` (leaving the scene): their ``id()`` may be reused by a later mesh."""
        inner = self.main._renderer
        inner.baked_primitive_ids = frozenset(inner.baked_primitive_ids - {id(p) for m in meshes for p in m.primitives})

    def clear(self) -> None:
        """Forget the drive: free every mesh and texture uploaded to either context (pyrender
        would otherwise hold them until the next scene's first render) and the baked set, so the
        next drive starts from compiled shaders and empty buffers only."""
        self.main._renderer.baked_primitive_ids = frozenset()
        self.main._renderer.colour_only = False
        for r in (self.main, self.solo):
            inner = r._renderer
            r._platform.make_current()
            for mesh in inner._meshes:
                for p in mesh.primitives:
                    p.delete()
            for texture in inner._mesh_textures:
                texture.delete()
            inner._meshes, inner._mesh_textures = set(), set()

    def destroy(self) -> None:
        """Free both GL contexts (without terminating the shared EGL display)."""
        for r in ("main", "solo"):
            renderer = getattr(self, r, None)
            if renderer is not None:
                _delete_offscreen(renderer)
                setattr(self, r, None)


@dataclass
class _CameraView:
    calib: CameraCalibration
    node: pyrender.Node
    index: int
    sky_rgb: np.ndarray  # (H, W, 3) uint8
    ray_len: np.ndarray  # (H, W) float32: range / depth per pixel
    noise: np.ndarray  # (H + pad, W + pad, 3) int16 noise bank
    gains: np.ndarray | None = None  # (H, W, 3) float32: the look's fixed gains on 8-bit values, or None
    gains_linear: np.ndarray | None = None  # the same as linear factors (the lit path)
    sky_linear: np.ndarray | None = None  # (H, W, 3) float32: the sky's linear light (the lit path)
    wet_fresnel: np.ndarray | None = None  # (H, W) float32: a water film's reflectance along each ray (rain)
    sky_mirror: np.ndarray | None = None  # (H, W, 3) float32: the mirrored sky's linear light (rain)
    lens: _Lens | None = None  # the lens's distortion (``calib`` is then its pinhole canvas), or None


@dataclass(frozen=True)
class _Lit:
    """A look with its own sun (``solar_elevation_deg``): the scene is rendered at a day's level of light
    (the sun's and the ambient's ratio kept) and scaled by ``scale`` in linear light; ``lamps_on`` below
    :data:`sensors.render.lighting.LAMPS_ON_BELOW_DEG`; ``street`` the poles' lamps; ``ambient`` the true
    ambient level; ``elevation_deg`` the sun's."""

    scale: float
    lamps_on: bool
    street: lighting.Lamps
    ambient: float
    sun: float
    elevation_deg: float


@dataclass(frozen=True)
class _FrameMotion:
    """One frame's motion (a look with ``exposure_time_ms`` or ``rolling_shutter_ms``): the image ``flow``
    (:func:`sensors.render.motion.pixel_flow`) and the rolling ``shutter`` (None: a global shutter)."""

    flow: FrameFlow
    shutter: RollingShutter | None


@dataclass(frozen=True)
class _FrameActors:
    """The actors of one frame (moving, then parked), N rows: ``ids``, ``classes``, ``sizes`` (N, 3),
    ``poses`` (N, 4), box corners in the camera frame ``corners_c`` (N, 8, 3), their projected rectangles
    ``rects`` (N, 4); ``sel`` the rows drawn (in view), in the order of the segmentation slots."""

    ids: np.ndarray
    classes: np.ndarray
    sizes: np.ndarray
    poses: np.ndarray
    corners_c: np.ndarray
    rects: np.ndarray
    sel: np.ndarray


@dataclass
class _Walker:
    """A pedestrian drawn walking (``bodies = "varied"``, :mod:`sensors.render.gait`): its ``size`` (3,) and
    gait ``offset`` (cycles), and for each gait pose drawn so far (``0 .. gait.N_PHASES - 1``, each built on
    first use and kept) its mesh, its node in the main scene, its node in the solo scene (built on the
    first solo render in that pose) and its convex hull's vertices (shadows, on the first shadow in that
    pose); ``pose`` the pose it is drawn in now (its actor's ``_nodes`` and ``_trimeshes`` entries)."""

    size: np.ndarray
    offset: float
    meshes: dict[int, trimesh.Trimesh] = dataclasses.field(default_factory=dict)
    nodes: dict[int, pyrender.Node] = dataclasses.field(default_factory=dict)
    solo: dict[int, pyrender.Node] = dataclasses.field(default_factory=dict)
    hulls: dict[int, np.ndarray] = dataclasses.field(default_factory=dict)
    pose: int = 0


class CameraRenderer:
    """Renders the rig's cameras over one static world and a changing set of actors.

    ``actor_ids`` (N,), ``actor_classes`` (N,) and ``actor_sizes_m`` (N, 3) (a
    ``TrafficRun``'s) build every actor's mesh up front; actors not given are built the
    first time a state contains them. Parked vehicles of the static world are drawn as
    actors with ids ``-1 - k`` (k their index among the world's objects) so they get truth
    boxes like any vehicle. ``seed`` fixes meshes, paints, lighting, haze and noise:
    the same seed and states give the same images, byte for byte.

    ``reuse_contexts``: borrow the GL contexts from the process's pool (keyed by the rig's
    camera calibrations and ``settings.solo_viewport_px``) instead of building them, and give
    them back on :meth:`close`; everything else (scene, meshes, light, sky colours, noise) is
    built for this renderer alone, so the images do not depend on what the contexts drew
    before. ``sensors.render.contexts.release_cached_renderers()`` frees the pool.
    """

    def __init__(self, rig: Rig, static_world: StaticWorld, settings: CameraSettings | None = None, *, seed: int,
                 actor_ids: np.ndarray | None = None, actor_classes: np.ndarray | None = None,
                 actor_sizes_m: np.ndarray | None = None, reuse_contexts: bool = False,
                 look: LookSettings | None = None) -> None:
        if actor_ids is not None and (actor_classes is None or actor_sizes_m is None):
            raise ValueError("actor_classes: give actor_ids, actor_classes and actor_sizes_m together")
        self.rig = rig
        self.settings = settings or CameraSettings()
        self.seed = int(seed)
        self.conditions: CameraConditions = draw_conditions(self.settings,
                                                            stream_rng(self.seed, Stream.RENDER_CONDITIONS))
        self._draw_look(look)
        rig = self.rig = with_lens(rig, self.look)  # the look's lenses (docs/cameras.md, "Lens distortion")
        s, c = self.settings, self.conditions

        self._scene = pyrender.Scene(bg_color=[*c.sky_horizon_rgb, 1.0], ambient_light=[c.ambient] * 3)
        baked = [self._ground_mesh(static_world)]
        self._terrain_z_m = terrain_height_m(static_world)  # rain's wet road: what lies above it is paved
        self._ground_node = self._scene.add(baked[0], name="ground")
        self._tile_nodes: dict[int, pyrender.Node] = {}  # the roadside tiles in the scene (_show_tiles)

        sun = np.asarray(c.sun_direction_world)
        # A directional light shines along its node's -z axis: point +z at the sun.
        z = sun / np.linalg.norm(sun)
        x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        self._scene.add(pyrender.DirectionalLight(color=list(self._sun_rgb), intensity=c.sun_intensity),
                        pose=geometry.make_transform(np.column_stack([x, np.cross(z, x), z]), [0, 0, 0]))

        # The GL contexts and the cameras' ray geometry: lent by the process's pool, or this renderer's own.
        self._pooled = bool(reuse_contexts)
        self._contexts: _RenderContexts | None = cast(_RenderContexts, POOL.acquire(
            _contexts_key(rig, s), lambda: _RenderContexts(rig, s))) if self._pooled else _RenderContexts(rig, s)
        self._views: dict[str, _CameraView] = {}
        for i, cam in enumerate(rig.cameras):
            self._views[cam.name] = self._view(i, cam)
        self._contexts.bake(baked)
        self._renderer = self._contexts.main

        # Unoccluded-pixel counts: a second, small renderer with its own copy of the actor meshes.
        self._solo_scene = pyrender.Scene(bg_color=[0, 0, 0, 1])
        self._solo_camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0, znear=s.znear_m, zfar=s.zfar_m)
        self._solo_camera_node = self._solo_scene.add(self._solo_camera)
        self._solo_renderer = self._contexts.solo

        self._trimeshes: dict[int, trimesh.Trimesh] = {}
        self._nodes: dict[int, pyrender.Node] = {}
        self._keys: dict[int, tuple[int, np.ndarray]] = {}
        self._solo_nodes: dict[int, pyrender.Node] = {}
        self._shown: set[int] = set()
        self._solo_shown: pyrender.Node | None = None  # the node the solo scene shows
        self._walkers: dict[int, _Walker] = {}  # pedestrians drawn walking (bodies = "varied"), by actor id

        # Parked vehicles: static actors with negative ids.
        parked = np.flatnonzero(np.asarray(static_world.object_kinds) == ROADSIDE_KINDS.index("parked_vehicle"))
        self._parked_ids = -1 - parked.astype(np.int64)
        self._parked_pose = np.asarray(static_world.object_pose, dtype=np.float64).reshape(-1, 4)[parked]
        self._parked_size = np.asarray(static_world.object_size_m, dtype=np.float64).reshape(-1, 3)[parked]
        self._parked_classes = np.where(self._parked_size[:, 0] > 5.0, CLASS_INDEX["van"], CLASS_INDEX["car"])
        for aid, cls, size in zip(self._parked_ids, self._parked_classes, self._parked_size, strict=True):
            self._node(int(aid), int(cls), size)
        self._light_poles(static_world)
        if actor_ids is not None:
            for aid, cls, size in zip(np.asarray(actor_ids), np.asarray(actor_classes),
                                      np.asarray(actor_sizes_m, dtype=np.float64).reshape(-1, 3), strict=True):
                self._node(int(aid), int(cls), size)

    def _ground_mesh(self, static_world: StaticWorld) -> pyrender.Mesh:
        """The ground's pyrender mesh, its light baked in, and ``self._tiles``; the look's textures
        (:mod:`sensors.render.textures`) are drawn here, once per drive (plain draws none)."""
        c, rng = self.conditions, stream_rng(self.seed, Stream.RENDER_STATIC_MESHES)
        self._textures: StaticTextures | None = None
        self._gl_textures: dict[int, pyrender.Texture] = {}
        if self.look.textures == "plain":
            ground, self._tiles = static_world_meshes(static_world, rng, self.seed, far_m=self.settings.zfar_m)
            return _pyrender_mesh(ground, 0.0, 1.0, baked=c, sun_rgb=self._sun_rgb, recolour=self._recolour)
        self._textures = StaticTextures.draw(self.seed, self.look.textures, static_world)
        ground, skins = self._textures.ground(static_ground_parts(static_world, rng, far_m=self.settings.zfar_m))
        self._tiles = RoadsideTiles.of(static_world, self.seed)
        return _skinned_mesh(ground, skins, self._gl_textures, c, sun_rgb=self._sun_rgb, recolour=self._recolour)

    def _view(self, i: int, calib: CameraCalibration) -> _CameraView:
        """Camera ``i``'s node in the scene and what its frames need; through a distorting lens everything
        before the lens is drawn on its pinhole canvas (:class:`_Lens`)."""
        s = self.settings
        lens = _lens(calib)
        cam = calib if lens is None else lens.canvas
        k = cam.intrinsics
        node = self._scene.add(pyrender.IntrinsicsCamera(k.fx_px, k.fy_px, k.cx_px, k.cy_px, znear=s.znear_m,
                                                         zfar=s.zfar_m), name=cam.name)
        ray_len, sky_t = _camera_rays(cam)
        h, w = calib.image_size.height_px, calib.image_size.width_px  # the noise is the sensor's, after the lens
        gains = self._gains(cam)
        return _CameraView(
            cam, node, i, self._sky(sky_t), ray_len, self._noise_bank(i, h, w), gains,
            None if self._lit is None or gains is None else np.power(gains, effects.GAMMA, dtype=np.float32),
            None if self._lit is None else self._sky_linear(sky_t), *self._wet(cam), lens=lens)

    def _draw_look(self, look: LookSettings | None) -> None:
        """The drive's look (:mod:`sensors.render.look`, plain unless ``look`` says otherwise): ``self.look``,
        and what it changes before the scene is built (sky and sun colours, the static world's colours)."""
        self.look: LookConditions = draw_look(look or LookSettings(), stream_rng(self.seed, Stream.RENDER_LOOK, 0))
        if self.look.rain_mm_h > 0:  # an overcast sky, and the rain's extinction on top of the haze's
            rain = self.look.rain_mm_h
            overcast = max(self.conditions.overcast, weather.rain_overcast(rain))
            redrawn = draw_conditions(dataclasses.replace(self.settings, overcast=(overcast, overcast)),
                                      stream_rng(self.seed, Stream.RENDER_CONDITIONS))
            beta = redrawn.haze_extinction_per_m + weather.rain_extinction_per_m(rain)
            self.conditions = dataclasses.replace(redrawn, haze_visibility_m=3.912 / beta)
        if self.look.sky_zenith_rgb is not None and self.look.sky_horizon_rgb is not None:
            self.conditions = dataclasses.replace(self.conditions, sky_zenith_rgb=self.look.sky_zenith_rgb,
                                                  sky_horizon_rgb=self.look.sky_horizon_rgb)
        self._sun_rgb = self.look.sun_rgb or _SUN_RGB
        self._recolour = None if self.look.colour_matrix is None else np.asarray(self.look.colour_matrix)
        elevation = self.look.solar_elevation_deg
        if elevation is not None or self.look.rain_mm_h > 0:
            sun_up = float(np.degrees(np.arcsin(np.clip(self.conditions.sun_direction_world[2], -1.0, 1.0))))
            self._lit = self._solar(sun_up if elevation is None else elevation)
        else:
            self._lit = None
        c = self.conditions
        self._shadow_points: dict[int, np.ndarray] = {}  # actor id -> its convex hull's vertices, body frame
        self._shadow_factor = effects.shadow_darkening(c.ambient, c.sun_intensity, self._sun_rgb,
                                                       c.sun_direction_world[2])

    def _solar(self, elevation_deg: float) -> _Lit | None:
        """The conditions under a sun at ``elevation_deg`` (same azimuth): its light and colour, the dusk sky,
        and the rendering's scale (module :mod:`sensors.render.lighting`)."""
        c = self.conditions
        sun = np.asarray(c.sun_direction_world)
        azimuth, e = float(np.arctan2(sun[1], sun[0])), np.deg2rad(elevation_deg)
        direction = (float(np.cos(e) * np.cos(azimuth)), float(np.cos(e) * np.sin(azimuth)), float(np.sin(e)))
        if self.look.sun_rgb is None:
            self._sun_rgb = lighting.sun_colour(elevation_deg)
        lamps_on = self.look.lamps and elevation_deg < lighting.LAMPS_ON_BELOW_DEG
        if elevation_deg >= lighting.LIT_BELOW_DEG and not lamps_on and self.look.rain_mm_h == 0:
            # a dry day: only the sun moves
            self.conditions = dataclasses.replace(c, sun_direction_world=direction)
            return None
        ambient = c.ambient * lighting.twilight_scale(elevation_deg)
        sun_light = c.sun_intensity * lighting.sun_scale(elevation_deg)
        # Render at a day's level of light on a face turned to the sun (at most 1: no albedo clips in the
        # sunless render), the sun's share kept; the scale takes it back in linear light.
        day = min(c.ambient + 0.92 * c.sun_intensity / np.pi, 1.0)
        k = day / (ambient + 0.92 * sun_light / np.pi)
        zenith, horizon = lighting.dusk_sky(elevation_deg, np.asarray(c.sky_zenith_rgb), np.asarray(c.sky_horizon_rgb))
        self.conditions = dataclasses.replace(
            c, sun_direction_world=direction, sun_intensity=sun_light * k, ambient=ambient * k,
            sky_zenith_rgb=tuple(float(v) for v in zenith), sky_horizon_rgb=tuple(float(v) for v in horizon))
        return _Lit(scale=1.0 / k, lamps_on=lamps_on,
                    street=lighting.Lamps.empty(), ambient=ambient, sun=sun_light, elevation_deg=float(elevation_deg))

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        """Release the GL contexts (the renderer is unusable afterwards). With
        ``reuse_contexts`` they go back to the process's pool, wiped of this renderer's meshes
        (:mod:`sensors.render.contexts`); otherwise both are destroyed. Other renderers in the
        process keep working (pyrender's own ``delete`` would terminate the shared EGL display)."""
        contexts = getattr(self, "_contexts", None)
        if contexts is None:
            return
        self._contexts = self._renderer = self._solo_renderer = None  # type: ignore[assignment]
        if self._pooled:
            POOL.give_back(contexts)
        else:
            contexts.destroy()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # interpreter shutdown: GL may be gone already
            self.close()

    def __enter__(self) -> CameraRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ scene building (once)

    def _sky(self, sky_t: np.ndarray) -> np.ndarray:
        """Per-camera sky gradient (H, W, 3) uint8 from the horizon to the zenith colour of the
        run's conditions, at the gradient positions ``sky_t`` (H, W, 1) float32 of
        :func:`_camera_rays` (computed once per camera: they depend on its calibration only)."""
        c = self.conditions
        horizon = np.asarray(c.sky_horizon_rgb, dtype=np.float32)
        zenith = np.asarray(c.sky_zenith_rgb, dtype=np.float32)
        sky = horizon + sky_t * (zenith - horizon)
        return np.round(np.clip(sky, 0, 1) * 255).astype(np.uint8)

    def _gains(self, cam: CameraCalibration) -> np.ndarray | None:
        """The look's fixed gains on a camera's 8-bit values (H, W, 3), or None when it has none."""
        if not self.look.has_gains:
            return None
        w, h = cam.image_size.width_px, cam.image_size.height_px
        return effects.gain_map(cam.K, w, h, self.look.exposure_ev, self.look.white_balance_gains,
                                self.look.vignetting)

    def _light_poles(self, world: StaticWorld) -> None:
        """Street lamps on the static world's poles, when the look's lamps are on."""
        if self._lit is not None and self._lit.lamps_on:
            poles = np.flatnonzero(np.asarray(world.object_kinds) == ROADSIDE_KINDS.index("pole"))
            self._lit = dataclasses.replace(self._lit, street=lighting.street_lamps(
                np.asarray(world.object_pose, dtype=np.float64).reshape(-1, 4)[poles],
                np.asarray(world.object_size_m, dtype=np.float64).reshape(-1, 3)[poles]))

    def _wet(self, cam: CameraCalibration) -> tuple[np.ndarray | None, np.ndarray | None]:
        """A camera's wet-road mirror (its Fresnel reflectance and the mirrored sky), when it rains."""
        if self.look.rain_mm_h <= 0:
            return None, None
        fresnel, t = weather.wet_mirror(cam)
        return fresnel, self._sky_linear(t)

    def _sky_linear(self, sky_t: np.ndarray) -> np.ndarray:
        """The sky's linear light (H, W, 3) float32 at the gradient positions ``sky_t`` (the lit path)."""
        c = self.conditions
        horizon = np.asarray(c.sky_horizon_rgb, dtype=np.float32) ** effects.GAMMA
        zenith = np.asarray(c.sky_zenith_rgb, dtype=np.float32) ** effects.GAMMA
        return (horizon + sky_t * (zenith - horizon)).astype(np.float32)

    def _noise_bank(self, camera_index: int, h: int, w: int) -> np.ndarray:
        """Gaussian noise (H + 256, W + 256, 3) int16 with the run's sigma, drawn once per camera;
        each frame adds the window at a seeded offset (drawing fresh noise for every pixel of
        every frame would cost about as much as the instance render)."""
        rng = stream_rng(self.seed, Stream.RENDER_NOISE, camera_index)
        sigma = self.conditions.noise_sigma
        return np.round(sigma * rng.standard_normal((h + _NOISE_PAD, w + _NOISE_PAD, 3),
                                                    dtype=np.float32)).astype(np.int16)

    def actor_trimesh(self, actor_id: int) -> trimesh.Trimesh:
        """The mesh an actor is drawn with (body frame; see ``sensors.render.meshes``); a pedestrian drawn
        walking (``bodies = "varied"``): its gait pose of the last frame (``sensors.render.gait``)."""
        return self._trimeshes[int(actor_id)]

    def _node(self, actor_id: int, class_index: int, size_m: np.ndarray) -> pyrender.Node:
        """The actor's node, its mesh built on first sight. An id that comes back with another
        class or size (ids reused by a caller) gets a new mesh; a real run never does that.
        A pedestrian under ``bodies = "varied"`` walks (:meth:`_walk`): this is its node in the pose
        it was drawn in last (the rest pose, 0, when new)."""
        size = np.asarray(size_m, dtype=np.float64)
        node = self._nodes.get(actor_id)
        key = self._keys.get(actor_id)
        if node is not None and key is not None and (key[0] != class_index or not np.allclose(key[1], size)):
            self._forget(actor_id)
            node = None
        if node is None:
            if self.look.bodies == "varied" and ACTOR_CLASSES[class_index] == "pedestrian":
                self._walkers[actor_id] = _Walker(size=size.copy(), offset=gait.phase_offset(self.seed, actor_id))
                self._keys[actor_id] = (class_index, size.copy())
                return self._walk(actor_id, 0)
            rng = stream_rng(self.seed, Stream.RENDER_ACTOR_MESH, actor_id & _U64)
            style = "classic"
            if self.look.bodies == "varied":
                style = body_style(ACTOR_CLASSES[class_index], size,
                                   stream_rng(self.seed, Stream.RENDER_LOOK, 3, actor_id & _U64))
            mesh = actor_mesh(class_index, size, rng, style)
            if self.look.paint == "random":
                mesh = _random_paint(mesh, stream_rng(self.seed, Stream.RENDER_LOOK, 1, actor_id & _U64))
            self._trimeshes[actor_id] = mesh
            self._keys[actor_id] = (class_index, size.copy())
            pm = _pyrender_mesh(mesh, 0.3, 0.55)
            pm.is_visible = False
            node = self._scene.add(pm, name=f"actor {actor_id}")
            self._nodes[actor_id] = node
        return node

    def _forget(self, actor_id: int) -> None:
        """Take an actor's nodes (every pose of a walker's) out of both scenes, and its cached shadow hull."""
        walker = self._walkers.pop(actor_id, None)
        main = list(walker.nodes.values()) if walker is not None else [self._nodes[actor_id]]
        solo = list(walker.solo.values()) if walker is not None else []
        if actor_id in self._solo_nodes:
            solo.append(self._solo_nodes.pop(actor_id))
        for node in main:
            self._scene.remove_node(node)
        for node in solo:
            self._solo_scene.remove_node(node)
            if self._solo_shown is node:
                self._solo_shown = None
        self._nodes.pop(actor_id, None)
        self._trimeshes.pop(actor_id, None)
        self._shadow_points.pop(actor_id, None)
        self._shown.discard(actor_id)

    def _walk(self, actor_id: int, pose: int) -> pyrender.Node:
        """A walker's node in gait pose ``pose`` (:mod:`sensors.render.gait`), its mesh and node built the
        first time the walker takes that pose and kept: the node it was drawn with until now is hidden, and
        the actor's ``_nodes`` and ``_trimeshes`` entries follow the pose. Every pose is built from the
        actor's own Generator (``Stream.RENDER_ACTOR_MESH``), so all have its classic body's colours."""
        walker = self._walkers[actor_id]
        node = walker.nodes.get(pose)
        if node is None:
            rng = stream_rng(self.seed, Stream.RENDER_ACTOR_MESH, actor_id & _U64)
            mesh = gait.pedestrian_mesh(walker.size, rng, gait.phase_rad(pose))
            if self.look.paint == "random":  # the same distinct colours in every pose: the same random ones
                mesh = _random_paint(mesh, stream_rng(self.seed, Stream.RENDER_LOOK, 1, actor_id & _U64))
            walker.meshes[pose] = mesh
            pm = _pyrender_mesh(mesh, 0.3, 0.55)
            pm.is_visible = False
            node = self._scene.add(pm, name=f"actor {actor_id} pose {pose}")
            walker.nodes[pose] = node
        before = self._nodes.get(actor_id)
        if before is not None and before is not node:
            node.mesh.is_visible, before.mesh.is_visible = before.mesh.is_visible, False
        walker.pose = pose
        self._nodes[actor_id] = node
        self._trimeshes[actor_id] = walker.meshes[pose]
        return node

    def _gait_pose(self, actor_id: int, velocity_mps: np.ndarray, t_ns: int) -> int:
        """The gait pose of walker ``actor_id`` moving at ``velocity_mps`` (3,) world at ``t_ns``: from its
        horizontal speed (:func:`sensors.render.gait.phase_index`; 0 when it stands)."""
        walker = self._walkers[actor_id]
        speed = float(np.hypot(velocity_mps[0], velocity_mps[1]))
        return gait.phase_index(speed, t_ns, float(walker.size[2]), walker.offset)

    def _solo_node(self, actor_id: int) -> pyrender.Node:
        """The actor's node in the solo scene (a walker's in its current pose), built on first use."""
        walker = self._walkers.get(actor_id)
        if walker is not None:
            node = walker.solo.get(walker.pose)
            if node is None:
                pm = _pyrender_mesh(walker.meshes[walker.pose], 0.0, 1.0)
                pm.is_visible = False
                node = self._solo_scene.add(pm, name=f"actor {actor_id} pose {walker.pose}")
                walker.solo[walker.pose] = node
            return node
        node = self._solo_nodes.get(actor_id)
        if node is None:
            pm = _pyrender_mesh(self._trimeshes[actor_id], 0.0, 1.0)
            pm.is_visible = False
            node = self._solo_scene.add(pm, name=f"actor {actor_id}")
            self._solo_nodes[actor_id] = node
        return node

    def _shadow_hull(self, actor_id: int) -> np.ndarray:
        """The vertices (K, 3) of the convex hull of the mesh the actor is drawn with (body frame), computed
        once per actor (per pose of a walker)."""
        walker = self._walkers.get(actor_id)
        cache, key = (walker.hulls, walker.pose) if walker is not None else (self._shadow_points, actor_id)
        points = cache.get(key)
        if points is None:
            points = np.asarray(self._trimeshes[actor_id].convex_hull.vertices, dtype=np.float64)
            cache[key] = points
        return points

    # ------------------------------------------------------------------ per frame

    def render(self, camera_name: str, state: WorldState, signals: np.ndarray | None = None) -> CameraFrame:
        """Render camera ``camera_name`` of the rig with the world as ``state`` has it.

        ``state`` must be the world at this camera's own timestamp. Returns the frame:
        colour with haze and noise, the truth, and the depth map. ``signals`` (N,) the actors' lamp flags
        (:func:`sensors.render.lighting.vehicle_signals`, aligned with ``state.actor_ids``) for a look with
        ``lamps``; None: no brake lamps or indicators.
        """
        if camera_name not in self._views:
            raise KeyError(f"camera_name: no camera {camera_name!r} in the rig ({', '.join(self._views)})")
        view = self._views[camera_name]
        cam, s = view.calib, self.settings
        W, H = cam.image_size.width_px, cam.image_size.height_px

        ids = np.concatenate([np.asarray(state.actor_ids, dtype=np.int64), self._parked_ids])
        classes = np.concatenate([np.asarray(state.classes, dtype=np.int64), self._parked_classes])
        sizes = np.concatenate([np.asarray(state.size_m, dtype=np.float64).reshape(-1, 3), self._parked_size])
        poses = np.concatenate([np.asarray(state.pose, dtype=np.float64).reshape(-1, 4), self._parked_pose])

        ego = np.asarray(state.ego_pose, dtype=np.float64)
        T_world_from_ego = geometry.pose_2d(ego[0], ego[1], ego[3], ego[2])[0]
        T_world_from_cam = T_world_from_ego @ cam.T_ego_from_sensor_array
        T_cam_from_world = geometry.invert_transform(T_world_from_cam)

        corners_w = box_corners_world(poses, sizes)  # (N, 8, 3)
        n_all = len(ids)
        corners_c = geometry.transform_points(T_cam_from_world, corners_w.reshape(-1, 3)).reshape(n_all, 8, 3)
        rects, valid = projected_rects(cam.K, corners_c, s.znear_m)
        with np.errstate(invalid="ignore"):
            in_view = (valid & (rects[:, 2] > 0) & (rects[:, 0] < W) & (rects[:, 3] > 0) & (rects[:, 1] < H)
                       & (corners_c[..., 2].min(axis=1) < s.zfar_m))
        sel = np.flatnonzero(in_view)

        drawn = self._show_actors(sel, ids, classes, sizes, poses, state)
        colour, seg, depth = self._render_passes(view, T_world_from_cam, drawn)
        slots = _slots_of(seg)
        if self.look.shadows:
            colour = self._cast_shadows(view, colour, slots, T_cam_from_world, ids[sel], poses[sel])
        lamps = None
        if self.look.lamps:
            flags = np.zeros(len(ids), np.int64)
            if signals is not None:
                flags[:len(signals)] = np.asarray(signals, dtype=np.int64)
            moving = sel[ids[sel] >= 0]  # parked vehicles (negative ids) stand unlit
            lamps = lighting.vehicle_lamps(classes[moving], poses[moving], sizes[moving], flags[moving],
                                           self._lit is not None and self._lit.lamps_on)
        motion = self._frame_motion(view, state, depth, slots, sel, ids, poses, T_world_from_cam)
        if self._lit is None:
            rgb, noise_sigma = self._finish(view, colour, depth, state.t_ns, T_world_from_cam, T_cam_from_world, lamps,
                                            motion)
        else:
            rgb, noise_sigma = self._finish_lit(view, colour, depth, slots, len(sel), state, T_world_from_cam,
                                                T_cam_from_world, lamps, motion)
        if motion is not None and motion.shutter is not None:  # the rolling shutter moves the truth with the pixels
            slots, depth = motion.shutter.apply(slots, nearest=True), motion.shutter.apply(depth, nearest=True)
        actors = _FrameActors(ids=ids, classes=classes, sizes=sizes, poses=poses, corners_c=corners_c, rects=rects,
                              sel=sel)
        seen, depth_out = None, depth
        if view.lens is not None:  # the lens bends the instance render and the depth with the image (_sensor)
            seen, depth_out = view.lens.apply(slots, nearest=True), view.lens.apply(depth, nearest=True)
        truth = self._truth(view, T_cam_from_world, ego[3], actors, slots, depth, rgb, noise_sigma, seen)
        return CameraFrame(camera=camera_name, t_ns=int(state.t_ns), rgb=rgb, truth=truth, depth_m=depth_out)

    def _show_actors(self, sel: np.ndarray, ids: np.ndarray, classes: np.ndarray, sizes: np.ndarray,
                     poses: np.ndarray, state: WorldState | None = None) -> list[pyrender.Node]:
        """Move the nodes of the actors ``sel`` (rows of ``ids`` ...) into place, hide the rest (meshes are
        never rebuilt); return the drawn nodes in the order of ``sel``. A walker (``bodies = "varied"``) is
        shown in its gait pose at ``state``'s time and velocity (the rest pose without a ``state``)."""
        T_world_from_actor = geometry.pose_2d(poses[sel, 0], poses[sel, 1], poses[sel, 3], poses[sel, 2])
        velocity = None if state is None else np.asarray(state.velocity_mps, dtype=np.float64).reshape(-1, 3)
        drawn: list[pyrender.Node] = []
        for j, i in enumerate(sel):
            aid = int(ids[i])
            node = self._node(aid, int(classes[i]), sizes[i])
            if aid in self._walkers:  # a pedestrian (a moving actor: parked ones are vehicles)
                gait_pose = 0
                if state is not None and velocity is not None and i < len(velocity):
                    gait_pose = self._gait_pose(aid, velocity[i], int(state.t_ns))
                node = self._walk(aid, gait_pose)
            self._scene.set_pose(node, T_world_from_actor[j])
            node.mesh.is_visible = True
            drawn.append(node)
        now = {int(ids[i]) for i in sel}
        for aid in self._shown - now:
            self._nodes[aid].mesh.is_visible = False
        self._shown = now
        return drawn

    def _show_tiles(self, camera_m: np.ndarray) -> None:
        """Put every roadside tile within the far clip plane of a camera at ``camera_m`` (3,) world into
        the scene, and take out those more than one tile beyond it (pyrender frees their GL buffers on
        the next render).

        What a frame shows does not depend on which tiles earlier frames left in the scene: every
        tile that can be drawn (some part nearer than ``zfar_m``) is there, and the rest lie wholly
        beyond the far plane. The memory held is the tiles within about ``zfar_m`` of the camera,
        however long the road."""
        zfar = self.settings.zfar_m
        wanted = self._tiles.near(camera_m, zfar)
        keep = set(self._tiles.near(camera_m, zfar + self._tiles.tile_m).tolist())
        gone = [t for t in self._tile_nodes if t not in keep]
        if gone:
            nodes = [self._tile_nodes.pop(t) for t in gone]
            self._contexts.unbake([node.mesh for node in nodes])
            for node in nodes:
                self._scene.remove_node(node)
        new = [int(t) for t in wanted if int(t) not in self._tile_nodes]
        if new:
            meshes = [self._tile_mesh(t) for t in new]
            for t, mesh in zip(new, meshes, strict=True):
                self._tile_nodes[t] = self._scene.add(mesh, name=f"tile {t}")
            self._contexts.bake(meshes)

    def _tile_mesh(self, tile: int) -> pyrender.Mesh:
        """Roadside tile ``tile``'s pyrender mesh, its light baked in (and the look's textures on it)."""
        if self._textures is None:
            return _pyrender_mesh(self._tiles.mesh(tile), 0.0, 1.0, baked=self.conditions, sun_rgb=self._sun_rgb,
                                  recolour=self._recolour)
        mesh, skins = self._textures.tile(self._tiles, tile)
        return _skinned_mesh(mesh, skins, self._gl_textures, self.conditions, sun_rgb=self._sun_rgb,
                             recolour=self._recolour)

    def _render_passes(self, view: _CameraView, T_world_from_cam: np.ndarray, drawn: list[pyrender.Node]
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The raw colour pass, then the segmentation pass with depth: (colour, seg, depth).

        Segmentation slots: 1 .. n the drawn actors in order, n + 1 the ground, n + 2 the roadside objects.
        """
        cam = view.calib
        W, H = cam.image_size.width_px, cam.image_size.height_px
        self._show_tiles(T_world_from_cam[:3, 3])
        self._scene.main_camera_node = view.node
        self._scene.set_pose(view.node, geometry.opengl_pose_from_opencv(T_world_from_cam))
        if (self._renderer.viewport_width, self._renderer.viewport_height) != (W, H):
            self._renderer.viewport_width, self._renderer.viewport_height = W, H

        self._renderer._renderer.colour_only = True
        try:
            colour, _ = self._renderer.render(self._scene)
        finally:
            self._renderer._renderer.colour_only = False
        n = len(drawn)
        slot_ground, slot_objects = n + 1, n + 2
        slot_rgb = _slot_colours(np.arange(1, n + 3))
        seg_map = {node: slot_rgb[j] for j, node in enumerate(drawn)}
        seg_map[self._ground_node] = slot_rgb[slot_ground - 1]
        for node in self._tile_nodes.values():
            seg_map[node] = slot_rgb[slot_objects - 1]
        seg, depth = self._renderer.render(self._scene, flags=pyrender.RenderFlags.SEG, seg_node_map=seg_map)
        return colour, seg, depth

    def _frame_motion(self, view: _CameraView, state: WorldState, depth: np.ndarray, slots: np.ndarray,
                      sel: np.ndarray, ids: np.ndarray, poses: np.ndarray,
                      T_world_from_cam: np.ndarray) -> _FrameMotion | None:
        """The frame's image flows and rolling-shutter maps, when the look blurs or rolls; else None. Drawn
        actors move with the traffic's velocity and yaw rate at the frame's time; parked ones stand."""
        if self.look.exposure_time_ms <= 0 and self.look.rolling_shutter_ms <= 0:
            return None
        n_moving = len(np.asarray(state.actor_ids))
        velocity = np.zeros((len(sel), 3))
        yaw_rate = np.zeros(len(sel))
        rows = sel < n_moving
        velocity[rows] = np.asarray(state.velocity_mps, dtype=np.float64).reshape(-1, 3)[sel[rows]]
        yaw_rate[rows] = np.asarray(state.yaw_rate_rad_s, dtype=np.float64)[sel[rows]]
        movers = Movers(centre_w=poses[sel, :3], velocity_w=velocity, yaw_rate=yaw_rate)
        ego = np.asarray(state.ego_pose, dtype=np.float64)
        flow = pixel_flow(depth, slots, view.calib.K, T_world_from_cam, ego[:3],
                          np.asarray(state.ego_velocity_mps, dtype=np.float64), float(state.ego_yaw_rate_rad_s),
                          movers)
        return _FrameMotion(flow=flow, shutter=rolling_shutter(flow, depth, self.look.rolling_shutter_ms * 1e-3))

    def _exposure_s(self, gain: float) -> float:
        """The frame's exposure time (s): the look's, grown with an auto-exposure gain up to NOISE_FREE_GAIN."""
        t = self.look.exposure_time_ms * 1e-3
        if self.look.auto_exposure:
            t *= float(np.clip(gain, AUTO_EXPOSURE_GAIN_RANGE[0], NOISE_FREE_GAIN))
        return t

    def _move(self, image: np.ndarray, motion: _FrameMotion | None, gain: float) -> np.ndarray:
        """Motion blur over the frame's exposure, then the rolling shutter, on an 8-bit or a linear image."""
        if motion is None:
            return image
        # In linear light on the lit path; on the day's 8-bit values on the other.
        return expose(image, motion.flow, self._exposure_s(gain), motion.shutter)

    def _finish(self, view: _CameraView, colour: np.ndarray, depth: np.ndarray, t_ns: int,
                T_world_from_cam: np.ndarray | None = None, T_cam_from_world: np.ndarray | None = None,
                lamps: tuple[np.ndarray, ...] | None = None,
                motion: _FrameMotion | None = None) -> tuple[np.ndarray, float]:
        """Sky, haze, the look's gains, blur, noise and JPEG on the raw colour render; returns the image and
        its noise sigma (8-bit DN: the run's, grown with an auto-exposure gain beyond NOISE_FREE_GAIN)."""
        c = self.conditions
        rng_len = cv2.multiply(depth, view.ray_len, scale=-c.haze_extinction_per_m)
        trans = cv2.exp(rng_len)
        trans *= depth > 0  # sky pixels: all sky
        out = cv2.blendLinear(np.ascontiguousarray(colour), view.sky_rgb, trans, 1.0 - trans)
        metered = 1.0
        if view.gains is not None:  # the look's exposure, white balance and vignetting (optics, then sensor)
            if self.look.auto_exposure:
                metered = effects.auto_exposure_gain(effects.metered_luma(out), AUTO_EXPOSURE_TARGET,
                                                     AUTO_EXPOSURE_GAIN_RANGE)
            out = effects.apply_gains(out, view.gains, metered)
        if lamps is not None and len(lamps[0]) and T_world_from_cam is not None and T_cam_from_world is not None:
            positions, radiance, sizes, facing = lamps  # brake lamps and indicators by day
            seen = np.einsum("pk,pk->p", facing, T_world_from_cam[:3, 3] - positions) > 0
            distance = np.linalg.norm(T_world_from_cam[:3, 3] - positions, axis=1)
            radiance = radiance * (metered * np.exp(-c.haze_extinction_per_m * distance))[:, None]
            out = np.ascontiguousarray(out)
            lighting.add_glows_srgb8(out, depth, view.calib.K, T_cam_from_world, positions[seen], radiance[seen],
                                     sizes[seen], self.settings.znear_m)
        return self._sensor(view, self._move(out, motion, metered), t_ns, metered)

    def _sensor(self, view: _CameraView, out: np.ndarray, t_ns: int, gain: float) -> tuple[np.ndarray, float]:
        """Optical blur, sensor noise (its sigma grown by ``sqrt(gain / NOISE_FREE_GAIN)`` beyond that gain)
        and the look's JPEG on an 8-bit image; returns it and the noise sigma it got. A distorting lens first
        bends the pinhole canvas into the sensor's image (the optics act before the sensor)."""
        c = self.conditions
        if view.lens is not None:
            out = view.lens.apply(out)
        if c.blur_sigma_px > 0:
            out = cv2.GaussianBlur(out, (0, 0), c.blur_sigma_px)
        grow = float(np.sqrt(max(1.0, gain / NOISE_FREE_GAIN)))
        if c.noise_sigma > 0:
            h, w = out.shape[:2]
            offsets = stream_rng(self.seed, Stream.RENDER_NOISE_OFFSET, view.index, int(t_ns) & _U64)
            dy, dx = (int(v) for v in offsets.integers(0, _NOISE_PAD, 2))
            window = view.noise[dy:dy + h, dx:dx + w]
            if grow > 1.0:
                window = np.rint(window * np.float32(grow)).astype(np.int16)
            out = cv2.add(out, window, dtype=cv2.CV_8U)  # saturating
        if self.look.jpeg_quality > 0:
            out = effects.jpeg_round_trip(out, self.look.jpeg_quality)
        return out, c.noise_sigma * grow

    def _finish_lit(self, view: _CameraView, colour: np.ndarray, depth: np.ndarray, slots: np.ndarray, n: int,
                    state: WorldState, T_world_from_cam: np.ndarray, T_cam_from_world: np.ndarray,
                    lamps: tuple[np.ndarray, ...] | None,
                    motion: _FrameMotion | None = None) -> tuple[np.ndarray, float]:
        """The lit path (a look with ``solar_elevation_deg``), in linear light: the scene's scale and the
        street lamps' and the ego's low beams' light, haze towards the (dusk or night) sky, a low sun's
        veiling glare, the lamps' glows, the gains with auto-exposure; then blur, noise and JPEG."""
        lit, c, cam = self._lit, self.conditions, view.calib
        assert lit is not None and view.sky_linear is not None
        linear = effects.linear(colour)
        light: np.ndarray | float = lit.scale
        if lit.lamps_on:
            camera_xy = T_world_from_cam[:2, 3]
            street = lit.street
            near = np.linalg.norm(street.position[:, :2] - camera_xy, axis=1) < 250.0
            ego = np.asarray(state.ego_pose, dtype=np.float64)
            beams = lighting.headlights(ego[None], np.asarray(state.ego_size_m, dtype=np.float64)[None])
            sources = lighting.Lamps(*(np.concatenate([getattr(street, f)[near], getattr(beams, f)])
                                       for f in ("position", "axis", "cd", "kind", "rgb")))
            vertical = (slots >= 1) & (slots != n + 1)  # actors and roadside objects: mostly vertical faces
            lamp = lighting.lamp_light(sources, depth, vertical, cam.K, T_world_from_cam)
            light = lit.scale + lamp / max(c.ambient, 1e-6)
        linear *= light
        ground = slots == n + 1
        wet_road = None
        if view.wet_fresnel is not None and view.sky_mirror is not None:
            is_paved = weather.paved(depth, cam.K, T_world_from_cam, self._terrain_z_m)
            wet_road = ground & is_paved
            weather.wet_ground(linear, ground, is_paved, view.wet_fresnel, view.sky_mirror)
        trans = cv2.exp(cv2.multiply(depth, view.ray_len, scale=-c.haze_extinction_per_m))
        trans *= depth > 0
        linear = cv2.blendLinear(linear, view.sky_linear, trans, 1.0 - trans)
        if self.look.rain_mm_h > 0:
            rng = stream_rng(self.seed, Stream.RENDER_LOOK, 2, view.index, int(state.t_ns) & _U64)
            brightness = float(view.sky_linear[0].mean())
            linear += weather.rain_streaks(rng, *linear.shape[:2], self.look.rain_mm_h, brightness)[..., None]
        veil = lighting.veiling_glare(cam.K, cam.image_size.width_px, cam.image_size.height_px,
                                      T_cam_from_world[:3, :3], np.asarray(c.sun_direction_world), lit.sun)
        if veil is not None:
            linear += veil[..., None] * np.asarray(self._sun_rgb, dtype=np.float32)
        self._lamp_glows(view, linear, depth, lamps, T_world_from_cam, T_cam_from_world, wet_road)
        gain = 1.0
        if self.look.auto_exposure:
            gain = effects.auto_exposure_gain(effects.metered_linear(linear), AUTO_EXPOSURE_TARGET,
                                              AUTO_EXPOSURE_GAIN_RANGE)
        if view.gains_linear is not None:
            linear *= view.gains_linear
        if gain != 1.0:
            linear *= np.float32(gain)
        return self._sensor(view, effects.to_srgb8(self._move(linear, motion, gain)), state.t_ns, gain)

    def _cast_shadows(self, view: _CameraView, colour: np.ndarray, slots: np.ndarray, T_cam_from_world: np.ndarray,
                      ids: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """The raw colour render with the drawn actors' sun shadows on the ground's pixels: each actor's
        convex hull cast along the sun's rays onto the flat ground under it (:mod:`sensors.render.effects`);
        where the ground shows inside it, the sun's share of the ground's baked light is taken out."""
        sun = np.asarray(self.conditions.sun_direction_world, dtype=np.float64)
        hulls = [self._shadow_hull(int(aid)) for aid in ids]
        outlines = [o for o in effects.shadow_outlines_world(hulls, poses, sun) if o is not None]
        if not outlines:
            return colour
        cam = view.calib
        mask = effects.shadow_mask(outlines, T_cam_from_world, cam.K, cam.image_size.width_px,
                                   cam.image_size.height_px, self.settings.znear_m)
        ground = cv2.bitwise_and(mask.view(np.uint8), cv2.compare(slots, len(ids) + 1, cv2.CMP_EQ))
        return effects.darken(colour, ground.view(bool), self._shadow_factor) if cv2.countNonZero(ground) else colour

    def _lamp_glows(self, view: _CameraView, linear: np.ndarray, depth: np.ndarray,
                    lamps: tuple[np.ndarray, ...] | None, T_world_from_cam: np.ndarray, T_cam_from_world: np.ndarray,
                    wet_road: np.ndarray | None) -> None:
        """The visible lamps' glows (vehicles', and the street lamps' heads when lit) on the linear image, in
        place, attenuated by the haze; on a wet road (``wet_road`` (H, W) bool) also their reflections."""
        lit, c, cam = self._lit, self.conditions, view.calib
        assert lit is not None
        positions, radiance, sizes, facing = lamps if lamps is not None else (
            np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)))
        if lit.lamps_on and len(lit.street.cd):
            heads = lit.street.position + np.array([0.0, 0.0, 0.1])
            positions = np.concatenate([positions, heads])
            radiance = np.concatenate([radiance, np.tile(lighting.STREET_LAMP_RADIANCE, (len(heads), 1))])
            sizes = np.concatenate([sizes, np.full(len(heads), lighting.LAMP_SIZE_M["street"])])
            facing = np.concatenate([facing, np.tile([0.0, 0.0, -1.0], (len(heads), 1))])
        if len(positions):
            to_camera = T_world_from_cam[:3, 3] - positions
            seen = np.einsum("pk,pk->p", facing, to_camera) > 0
            distance = np.linalg.norm(to_camera, axis=1)
            radiance = radiance * np.exp(-c.haze_extinction_per_m * distance)[:, None]
            lighting.add_glows(linear, depth, cam.K, T_cam_from_world, positions[seen], radiance[seen], sizes[seen],
                               self.settings.znear_m)
            if wet_road is not None:  # each lamp's image in the wet road: below it, drawn out downwards
                mirrored = positions[seen] * np.array([1.0, 1.0, -1.0])
                lighting.add_glows(linear, depth, cam.K, T_cam_from_world, mirrored,
                                   radiance[seen] * weather.LAMP_REFLECTANCE, sizes[seen], self.settings.znear_m,
                                   stretch=3.0, only=wet_road)

    def _truth(self, view: _CameraView, T_cam_from_world: np.ndarray, ego_yaw: float, actors: _FrameActors,
               slots: np.ndarray, depth: np.ndarray, rgb: np.ndarray, noise_sigma: float,
               seen: np.ndarray | None = None) -> CameraTruth:
        """The truth of the drawn actors from the segmentation ``slots`` and ``depth``, and ``rgb`` (contrast).

        Through a distorting lens ``seen`` is the segmentation as the image shows it (``slots`` and ``depth``
        the pinhole canvas's): boxes, visible pixels and contrast come from it; visibility (against the solo
        renders, drawn on the canvas) and truncation from the canvas, over the part of it the image shows."""
        sel, ids, classes, sizes = actors.sel, actors.ids, actors.classes, actors.sizes
        poses, corners_c, rects = actors.poses, actors.corners_c, actors.rects
        n = len(sel)
        cam, s = view.calib, self.settings
        W, H = cam.image_size.width_px, cam.image_size.height_px
        if n == 0:
            return CameraTruth.empty()
        lens = view.lens if seen is not None else None
        if lens is not None:  # the canvas's pixels the image does not show count for nothing
            slots = np.where(lens.footprint, slots, 0).astype(np.int32)
        counts = np.bincount(slots.ravel(), minlength=n + 3)
        visible = counts[1:n + 1].astype(np.int64)
        boxes = np.zeros((n, 4))
        for j, sl in enumerate(ndimage.find_objects(slots if seen is None else seen, max_label=n)):
            if sl is not None:
                boxes[j] = (sl[1].start, sl[0].start, sl[1].stop, sl[0].stop)

        # Which actors might be occluded: their in-image rectangle overlaps another drawn
        # actor's or holds roadside-object pixels. The rest are wholly visible.
        r = rects[sel]
        roi = np.column_stack([np.floor(np.clip(r[:, 0], 0, W)), np.floor(np.clip(r[:, 1], 0, H)),
                               np.ceil(np.clip(r[:, 2], 0, W)), np.ceil(np.clip(r[:, 3], 0, H))]).astype(np.int64)
        overlap = ((roi[:, None, 0] < roi[None, :, 2]) & (roi[None, :, 0] < roi[:, None, 2])
                   & (roi[:, None, 1] < roi[None, :, 3]) & (roi[None, :, 1] < roi[:, None, 3]))
        np.fill_diagonal(overlap, False)
        suspect = overlap.any(axis=1)
        if self._tile_nodes:
            occ = cv2.integral((slots == n + 2).astype(np.uint8))
            occ_px = occ[roi[:, 3], roi[:, 2]] - occ[roi[:, 1], roi[:, 2]] - occ[roi[:, 3], roi[:, 0]] + occ[
                roi[:, 1], roi[:, 0]]
            suspect |= occ_px > 0
        unoccluded = visible.astype(np.float64)
        T_gl = geometry.opengl_pose_from_opencv(geometry.invert_transform(T_cam_from_world))
        z_far_side = corners_c[sel, :, 2].max(axis=1)
        for j in np.flatnonzero(suspect & (visible > 0)):
            # Occluded only if some other actor or roadside object is drawn in its rectangle
            # nearer than the far side of its box (the ground never occludes).
            x0, y0, x1, y1 = roi[j]
            sub, sub_depth = slots[y0:y1, x0:x1], depth[y0:y1, x0:x1]
            nearer = (sub != j + 1) & (sub != n + 1) & (sub != 0) & (sub_depth < z_far_side[j])
            if nearer.any():
                unoccluded[j] = max(self._unoccluded_px(int(ids[sel[j]]), poses[sel[j]], cam, T_gl, roi[j],
                                                        None if lens is None else lens.footprint), float(visible[j]))
        with np.errstate(divide="ignore", invalid="ignore"):
            visibility = np.where(unoccluded > 0, visible / unoccluded, 0.0)
        if seen is not None:  # the image's own pixels, from here on
            visible = np.bincount(seen.ravel(), minlength=n + 3)[1:n + 1].astype(np.int64)
            slots = seen

        keep = (visible >= s.min_visible_px) & (visibility >= s.min_visibility) & (visible > 0)
        k = sel[keep]
        # Could a person see it: contrast in the finished image against the background beside the box.
        kept_boxes = boxes[keep]
        contrast, background = object_contrast(rgb, slots, np.flatnonzero(keep) + 1, kept_boxes, n,
                                               self.conditions.blur_sigma_px, noise_sigma)
        seen = perceivable(contrast, kept_boxes[:, 3] - kept_boxes[:, 1], visible[keep], noise_sigma, background)
        centre_w = poses[k, :3] + np.column_stack([np.zeros((len(k), 2)), sizes[k, 2] / 2])
        centre_c = geometry.transform_points(T_cam_from_world, centre_w)
        return CameraTruth(
            actor_ids=ids[k].copy(), classes=classes[k].copy(), boxes_xyxy_px=boxes[keep],
            visibility=visibility[keep], visible_px=visible[keep],
            truncation=truncation(rects[k], W, H) if lens is None else lens.truncation(rects[k]),
            box3d_centre_cam_m=centre_c, box3d_size_m=sizes[k].copy(),
            box3d_yaw_rad=np.asarray(wrap_angle(poses[k, 3] - ego_yaw), dtype=np.float64),
            box3d_corners_cam_m=corners_c[k].copy(), range_m=np.linalg.norm(centre_c, axis=1),
            depth_m=centre_c[:, 2].copy(), contrast=contrast, background_luma=background, perceivable=seen)

    def _unoccluded_px(self, actor_id: int, pose: np.ndarray, cam: CameraCalibration, T_world_from_cam_gl: np.ndarray,
                       roi: np.ndarray, footprint: np.ndarray | None = None) -> float:
        """Pixels the actor covers inside ``roi`` (x1, y1, x2, y2 px, in the image) with nothing
        else drawn: an off-centre camera whose image is the ROI, scaled to fit the viewport. With a
        ``footprint`` (a lens's canvas: the pixels the image shows) only those pixels count."""
        x0, y0, x1, y1 = (int(v) for v in roi)
        w, h = x1 - x0, y1 - y0
        if w <= 0 or h <= 0:
            return 0.0
        side = self.settings.solo_viewport_px
        scale = min(1.0, side / max(w, h))
        k = cam.intrinsics
        self._solo_camera.fx, self._solo_camera.fy = k.fx_px * scale, k.fy_px * scale
        self._solo_camera.cx, self._solo_camera.cy = (k.cx_px - x0) * scale, (k.cy_px - y0) * scale
        self._solo_scene.set_pose(self._solo_camera_node, T_world_from_cam_gl)
        node = self._solo_node(actor_id)
        if self._solo_shown is not None and self._solo_shown is not node:
            self._solo_shown.mesh.is_visible = False
        node.mesh.is_visible = True
        self._solo_shown = node
        self._solo_scene.set_pose(node, geometry.pose_2d(pose[0], pose[1], pose[3], pose[2])[0])
        seg, _ = self._solo_renderer.render(self._solo_scene, flags=pyrender.RenderFlags.SEG,
                                            seg_node_map={node: (255, 255, 255)})
        # Pixels of the scaled ROI: those whose centres fall inside it.
        cols, rows = int(np.ceil(w * scale - 0.5)), int(np.ceil(h * scale - 0.5))
        drawn = seg[:rows, :cols, 0]
        if footprint is not None:
            shown = footprint[y0:y1, x0:x1].astype(np.uint8)
            if shown.shape != drawn.shape:
                shown = cv2.resize(shown, (drawn.shape[1], drawn.shape[0]), interpolation=cv2.INTER_NEAREST)
            drawn = drawn * shown
        count = np.count_nonzero(drawn)
        return float(count) / (scale * scale)


def _delete_offscreen(renderer: pyrender.OffscreenRenderer) -> None:
    """Free one OffscreenRenderer's GL objects and EGL context without ``eglTerminate``.

    Every EGL context of the process shares one display; pyrender's ``delete`` terminates
    it, which kills every other renderer's context too."""
    platform = renderer._platform
    display = getattr(platform, "_egl_display", None)
    if display is None:
        renderer.delete()
        return
    # PyOpenGL loads with pyrender, only where a renderer exists (a heavy import).
    from OpenGL.EGL import EGL_NO_CONTEXT, EGL_NO_SURFACE, eglDestroyContext, eglMakeCurrent

    platform.make_current()
    renderer._renderer.delete()
    eglMakeCurrent(display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT)
    eglDestroyContext(display, platform._egl_context)
    platform._egl_context = None
    platform._egl_display = None
    # Its __del__ then finds nothing to delete (and cannot terminate the display).
    renderer._renderer = None
    renderer._platform = None


def write_png(path: str | Path, rgb: np.ndarray, compression: int = PNG_COMPRESSION) -> None:
    """Write an (H, W, 3) uint8 RGB image as a lossless PNG, atomically (temp name + rename), with the
    drive's encoder (:func:`rvd.drive.png_bytes`)."""
    write_bytes_atomic(path, png_bytes(rgb, compression))


def read_png(path: str | Path) -> np.ndarray:
    """Read a PNG written by :func:`write_png` back as (H, W, 3) uint8 RGB (:func:`rvd.drive.png_rgb`)."""
    return png_rgb(Path(path).read_bytes(), source=path)


def write_quicklook(path: str | Path, frame: CameraFrame) -> None:
    """The frame with its truth boxes drawn (class colour, ``id class visibility``), as PNG."""
    write_png(path, draw_truth(frame.rgb, frame.truth))
