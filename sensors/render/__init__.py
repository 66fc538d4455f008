"""The rig's cameras rendered with pyrender + trimesh (headless, EGL), with ground truth.

- :mod:`sensors.render.config`: ``CameraSettings`` (the scenario's ``[cameras]`` table),
  ``CameraConditions`` and ``draw_conditions`` (one run's sun, haze, noise, sky).
- :mod:`sensors.render.meshes`: procedural per-class actor meshes and the static world.
- :mod:`sensors.render.truth`: ``CameraTruth`` and the box-projection helpers, ``draw_truth``.
- :mod:`sensors.render.renderer`: ``CameraRenderer``, ``CameraFrame``, ``write_png``,
  ``read_png``, ``write_quicklook`` (imports pyrender; imported lazily from here).
- :mod:`sensors.render.contexts`: the process's pool of GL contexts reused between drives,
  ``release_cached_renderers``, ``render_cache_info`` (does not import pyrender).

See docs/cameras.md.
"""

from __future__ import annotations

from typing import Any

from sensors.render.config import CameraConditions, CameraSettings, draw_conditions
from sensors.render.contexts import RenderCacheInfo, release_cached_renderers, render_cache_info

_LAZY = {"CameraRenderer", "CameraFrame", "write_png", "read_png", "write_quicklook"}

__all__ = ["CameraConditions", "CameraFrame", "CameraRenderer", "CameraSettings", "RenderCacheInfo", "draw_conditions",
           "read_png", "release_cached_renderers", "render_cache_info", "write_png", "write_quicklook"]


def __getattr__(name: str) -> Any:
    # pyrender (and its EGL setup) only loads when a renderer is asked for.
    if name in _LAZY:
        # pyrender and its EGL context load only when a renderer is asked for.
        from sensors.render import renderer

        return getattr(renderer, name)
    raise AttributeError(f"module 'sensors.render' has no attribute {name!r}")
