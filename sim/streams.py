"""The registry of the harness's random streams: every Generator of ``sim``, ``sensors`` and
``harness`` is ``stream_rng(seed, Stream.X, *keys)`` = ``np.random.default_rng([seed, X, *keys])``.

One id per named stream, written once here, so that no two parts of the world draw from the same
stream by accident (before this registry, roadside placement and the renderer's mesh colours were both
``default_rng([seed, 2])``, and so correlated). Ids are four ASCII letters read as a big-endian
integer ("SWLD" -> 0x53574C44), which makes them unique by eye and keeps them clear of small
integers a caller might pass as keys.

``keys`` say what a stream draws for: a scan index, a frame index, an actor id, a trip number. A stream
is never keyed by a running count, so what one thing draws does not depend on how many other things
were drawn before it (a shorter drive is the first part of a longer one; docs/architecture.md).

``sim`` holds the registry because every package of the harness may import ``sim`` and ``sim`` may
import nothing of the others. ``rvd`` keeps its own streams (training's per-sample augmentation in
``rvd.training.data``), which a real car's recordings would not share.
"""

from __future__ import annotations

from enum import IntEnum, unique

import numpy as np


def _code(letters: str) -> int:
    if len(letters) != 4 or not letters.isascii():
        raise ValueError(f"stream code: four ASCII letters, got {letters!r}")
    return int.from_bytes(letters.encode("ascii"), "big")


@unique
class Stream(IntEnum):
    """The named streams (value: the id that goes into the seed sequence)."""

    #: sim.sumo_backend: the demand (vehicle types, trips, the ego's route, pedestrians), sub-keyed.
    SUMO_DEMAND = _code("SDEM")
    #: highway-env: each vehicle's class and size (highway-env's own seeded RNG places them).
    HIGHWAY_ENV_CLASSES = _code("HCLS")
    #: sim.placed_backend: each placed vehicle's class, size, lateral offset and relative speed.
    PLACED_TRAFFIC = _code("PLCD")
    #: sim.static_world: where roadside objects stand and how big they are.
    STATIC_WORLD = _code("SWLD")
    #: sensors.render: the light, haze and noise level of a drive.
    RENDER_CONDITIONS = _code("RCND")
    #: sensors.render: the static world's mesh colours and shapes.
    RENDER_STATIC_MESHES = _code("RSTM")
    #: sensors.render: a roadside object's mesh (shape and paint), keyed by its row in the static world.
    RENDER_ROADSIDE_MESH = _code("RRSM")
    #: sensors.render: an actor's mesh (shape and colour), keyed by actor id.
    RENDER_ACTOR_MESH = _code("RACT")
    #: sensors.render.look: a drive's look (key 0), an actor's random paint (key 1, actor id), rain streaks
    #: (key 2, camera, time), an actor's body style (key 3, actor id), a pedestrian's gait offset (key 4, actor
    #: id), the static world's textures (key 5: sensors.render.textures).
    RENDER_LOOK = _code("RLOK")
    #: sensors.render: a camera's sensor-noise bank, keyed by camera number.
    RENDER_NOISE = _code("RNOI")
    #: sensors.render: where a frame's noise is cut from its camera's bank, keyed by camera and time.
    RENDER_NOISE_OFFSET = _code("RNOF")
    #: sensors.radar: one scan, keyed by scan index.
    RADAR_SCAN = _code("RSCN")
    #: sensors.radar: the fixed RCS spread of the static scatterers.
    RADAR_STATIC_RCS = _code("RRCS")
    #: sensors.radar: whether a time window is a dropout burst, keyed by the window.
    RADAR_BURSTS = _code("RBUR")
    #: sensors.egomotion: the visual odometry's errors.
    EGOMOTION = _code("EGOM")
    #: sensors.clocks: the cameras' clock jitter.
    CAMERA_CLOCK = _code("CCLK")
    #: sensors.clocks: the radar's clock jitter.
    RADAR_CLOCK = _code("RCLK")
    #: sensors.detector_emulation: the emulated detector, keyed by camera number and frame index.
    DETECTOR = _code("DETE")


def stream_rng(seed: int, stream: Stream, *keys: int) -> np.random.Generator:
    """The Generator of ``stream`` for ``seed`` and ``keys`` (each a non-negative int)."""
    if not isinstance(stream, Stream):
        raise TypeError(f"stream: a sim.streams.Stream, got {stream!r}")
    return np.random.default_rng([int(seed), int(stream), *(int(k) for k in keys)])
