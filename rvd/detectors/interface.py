"""The detector interface: what a detector is given, what it returns, and how one is named on a command line.

A *detector* is any object with (docs/detectors.md)::

    name: str                      # how it is shown in results ("hog", "yolo-v8n", ...)
    input: str                     # what it wants to see: one of INPUTS
    def detect(self, batch) -> Sequence[Detections]: ...   # one Detections per image of the batch, in order

and, optionally, ``classes`` (a mapping from the detector's own labels to the dataset's class names,
``{"person": "pedestrian_cyclist", 0: "vehicle"}``: labels it does not map are left out and counted),
``batch_size`` (frames per :meth:`detect` call, default :data:`DEFAULT_BATCH`), ``trained_on`` (the
drives its training saw, ``[{"scenario": ..., "seed": ...}]``, for the leakage check), ``describe()``
(a JSON-able dict of its settings, kept with the results) and ``close()``.

The inputs (:data:`INPUTS`):

``"crop"``
    the dataset's image as rvd's own model sees it: :class:`CropBatch`, RGB (N, H, W, 3) uint8 and the
    two radar channels (N, H, W, 2) uint8 (channel 0 range, channel 1 range rate, the dataset's encoding,
    docs/dataset-format.md); boxes come back in those pixels.
``"camera_a"``, ``"camera_b"``, ``"cameras"``
    the full camera frames a dataset frame was made from, with their calibration: :class:`FramesBatch`.
    Boxes come back in the pixels of the camera they were found in (``"camera_a"``: A, ``"camera_b"``: B;
    ``"cameras"``: each :class:`Detections` says which, per box).

Without ``classes`` a detector's labels must be the dataset's class names or category ids.

A detector is named on the command line as ``module:factory`` (:func:`load_factory`): an importable
module and a callable in it that returns the object, called with the keyword arguments given
(``--detector-arg KEY=VALUE`` or a SPEC's ``args`` table).
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rvd.calibration import Rig
from rvd.errors import UserError

#: What a detector may ask to see.
INPUTS = ("crop", "camera_a", "camera_b", "cameras")
#: Frames per detect() call when the detector does not say.
DEFAULT_BATCH = 8
#: A detector's name: shown in results, used in file names.
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$")
#: The camera a box was found in, for the "cameras" input.
CAMERAS = ("A", "B")


@dataclass(frozen=True)
class FrameRef:
    """Where a dataset frame came from: its image id, the drive (its folder name), camera A's frame index and time."""

    image_id: int
    drive: str
    frame_index: int
    t_ns: int


class _Batch:
    """What every batch has: ``frames`` (N,) and their image ids."""

    frames: tuple[FrameRef, ...]

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def image_ids(self) -> NDArray[np.int64]:
        return np.array([f.image_id for f in self.frames], dtype=np.int64)


@dataclass(frozen=True)
class CropBatch(_Batch):
    """N dataset frames as rvd's own model sees them.

    ``rgb`` (N, H, W, 3) uint8; ``radar`` (N, H, W, 2) uint8, channel 0 range and channel 1 range rate
    in the dataset's encoding; ``frames`` (N,) where each came from. Boxes are returned in these pixels.
    """

    frames: tuple[FrameRef, ...]
    rgb: NDArray[np.uint8]
    radar: NDArray[np.uint8]


@dataclass(frozen=True)
class FramesBatch(_Batch):
    """N dataset frames as the full camera images they were made from.

    ``camera_a[i]`` (H_A, W_A, 3) uint8 RGB: camera A's frame ``frames[i].frame_index``; ``camera_b[i]``
    (H_B, W_B, 3) uint8: camera B's frame nearest in time to it (None where B has no rendered frame within
    the labelling's A-B offset, or where the input does not include B); ``b_frame_index[i]`` its index (-1
    for none); ``rigs[i]`` the calibration of the frame's drive (:class:`rvd.calibration.Rig`: K, image
    sizes, the transforms between the cameras; docs/calibration.md). With input ``"camera_b"`` the A images
    are None.
    """

    frames: tuple[FrameRef, ...]
    camera_a: tuple[NDArray[np.uint8] | None, ...]
    camera_b: tuple[NDArray[np.uint8] | None, ...]
    b_frame_index: tuple[int, ...]
    rigs: tuple[Rig, ...]


@dataclass(frozen=True)
class Detections:
    """One image's detections: boxes (n, 4) x1 y1 x2 y2 in pixels of the input image, scores (n,), labels (n,).

    ``labels`` are the detector's own (ints or strings; :attr:`Detector.classes` maps them to the dataset's
    classes). ``camera`` is for the ``"cameras"`` input only: (n,) of ``"A"`` / ``"B"``, the image each box
    is in.
    """

    boxes_xyxy_px: ArrayLike
    scores: ArrayLike
    labels: ArrayLike
    camera: ArrayLike | None = None

    @staticmethod
    def empty() -> Detections:
        return Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=np.int64))


@runtime_checkable
class Detector(Protocol):
    """The protocol of the module docstring (``classes``, ``batch_size``, ``trained_on``, ``describe`` and
    ``close`` are optional)."""

    name: str
    input: str

    def detect(self, batch: Any) -> Sequence[Detections]: ...


@dataclass(frozen=True)
class CheckedDetections:
    """One image's detections, validated: boxes (n, 4) float64, scores (n,) float64, labels (n,) object,
    camera (n,) of "A"/"B" or None."""

    boxes_xyxy_px: NDArray[np.float64]
    scores: NDArray[np.float64]
    labels: NDArray[Any]
    camera: NDArray[np.str_] | None = field(default=None)


def check_detector(obj: Any, where: str) -> Any:
    """``obj`` if it is a detector (module docstring), else a one-line :class:`UserError` naming ``where``."""
    name = getattr(obj, "name", None)
    if not isinstance(name, str) or not _NAME.match(name):
        raise UserError(f"{where}: name: expected a short name (letters, digits, '_', '.', '+', '-'), got {name!r}")
    kind = getattr(obj, "input", None)
    if kind not in INPUTS:
        raise UserError(f"{where}: input: expected one of {', '.join(INPUTS)}, got {kind!r}")
    if not callable(getattr(obj, "detect", None)):
        raise UserError(f"{where}: detect: the detector has no detect(batch) method")
    batch = getattr(obj, "batch_size", DEFAULT_BATCH)
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise UserError(f"{where}: batch_size: expected a positive integer, got {batch!r}")
    classes = getattr(obj, "classes", None)
    if classes is not None and not isinstance(classes, Mapping):
        raise UserError(f"{where}: classes: expected a mapping of the detector's labels to dataset class names")
    return obj


def check_detections(out: Any, n: int, where: str, *, with_camera: bool) -> list[CheckedDetections]:
    """The return value of ``detect`` for a batch of ``n`` images, checked (one-line UserError naming ``where``)."""
    if isinstance(out, Detections) or not isinstance(out, Sequence) or len(out) != n:
        got = type(out).__name__ if not isinstance(out, Sequence) else f"{len(out)} entries"
        raise UserError(f"{where}: detect: expected a sequence of {n} Detections (one per image), got {got}")
    checked = []
    for i, d in enumerate(out):
        if not isinstance(d, Detections):
            raise UserError(f"{where}: detect: entry {i}: expected a Detections, got {type(d).__name__}")
        try:
            boxes = np.asarray(d.boxes_xyxy_px, dtype=np.float64).reshape(-1, 4)
            scores = np.asarray(d.scores, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise UserError(f"{where}: detect: entry {i}: boxes or scores are not numbers: {exc}") from None
        labels = np.asarray(d.labels, dtype=object).reshape(-1)
        if not (boxes.shape[0] == scores.shape[0] == labels.shape[0]):
            raise UserError(f"{where}: detect: entry {i}: {boxes.shape[0]} boxes, {scores.shape[0]} scores and "
                            f"{labels.shape[0]} labels")
        if not (np.isfinite(boxes).all() and np.isfinite(scores).all()):
            raise UserError(f"{where}: detect: entry {i}: a box or score is not finite")
        if (boxes[:, 2] < boxes[:, 0]).any() or (boxes[:, 3] < boxes[:, 1]).any():
            raise UserError(f"{where}: detect: entry {i}: a box has x2 < x1 or y2 < y1 (boxes are x1 y1 x2 y2)")
        camera = None
        if with_camera:
            if d.camera is None:
                raise UserError(f"{where}: detect: entry {i}: camera: the 'cameras' input needs the camera "
                                "(A or B) of each box")
            camera = np.asarray(d.camera, dtype=str).reshape(-1)
            if camera.shape[0] != boxes.shape[0] or not np.isin(camera, CAMERAS).all():
                raise UserError(f"{where}: detect: entry {i}: camera: expected one of A, B per box")
        checked.append(CheckedDetections(boxes, scores, labels, camera))
    return checked


def parse_args(items: Sequence[str], where: str) -> dict[str, Any]:
    """``KEY=VALUE`` strings as keyword arguments: VALUE as a TOML value if it parses as one, else a string."""
    import tomllib

    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.isidentifier():
            raise UserError(f"{where}: expected KEY=VALUE with KEY a Python name, got {item!r}")
        try:
            out[key] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = value
    return out


def load_factory(spec: str, args: Mapping[str, Any] | None = None, *, where: str = "--detector") -> Any:
    """The detector ``module:factory(**args)`` returns, checked (:func:`check_detector`).

    Every failure is one :class:`UserError` line naming ``where`` and ``spec``: not of the form
    ``module:factory``, a module that does not import (with the import's own message), no such callable,
    a factory that raises or that returns something that is not a detector.
    """
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise UserError(f"{where} {spec}: expected module:factory (an importable module and a callable in it)")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # any import failure of the user's module is their error, in one line
        raise UserError(f"{where} {spec}: module {module_name!r} does not import: "
                        f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
    factory: Callable[..., Any] | None = module
    for part in attr.split("."):
        factory = getattr(factory, part, None)
    if not callable(factory):
        raise UserError(f"{where} {spec}: {module_name} has no callable {attr!r}")
    try:
        detector = factory(**dict(args or {}))
    except Exception as exc:  # the factory is the user's code: its failure is one line, not a traceback
        raise UserError(f"{where} {spec}: the factory failed: {type(exc).__name__}: "
                        f"{str(exc).splitlines()[0] if str(exc) else ''}") from None
    return check_detector(detector, f"{where} {spec}")


def describe(detector: Any) -> dict[str, Any]:
    """What is known of a detector for the results: name, input, batch size, and its own ``describe()``."""
    out: dict[str, Any] = {"name": detector.name, "input": detector.input,
                           "batch_size": int(getattr(detector, "batch_size", DEFAULT_BATCH))}
    own = getattr(detector, "describe", None)
    if callable(own):
        out["settings"] = own()
    return out
