"""Actor classes and their 3-D sizes, drawn from a seeded :class:`~sim.config.ClassMix`.

Sizes are (length_m, width_m, height_m) of the actor's bounding box; an actor keeps its
size for the whole run, so the renderer and the radar see the same body. The ranges
below are the documented bounds (docs/traffic.md); sizes are drawn uniformly inside them.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from sim.config import ClassMix
from sim.state import ACTOR_CLASSES, CLASS_INDEX

#: Per class: ((length lo, hi), (width lo, hi), (height lo, hi)), metres.
#: Motorcycles, bicycles and pedestrians include their rider / body.
CLASS_SIZE_RANGES_M: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "car": ((3.8, 4.9), (1.65, 1.95), (1.40, 1.65)),
    "van": ((4.8, 6.0), (1.90, 2.10), (1.90, 2.60)),
    "truck": ((7.5, 16.5), (2.40, 2.55), (3.20, 4.00)),
    "bus": ((10.5, 13.5), (2.45, 2.55), (2.90, 3.40)),
    "motorcycle": ((1.9, 2.3), (0.70, 0.90), (1.20, 1.50)),
    "bicycle": ((1.6, 1.9), (0.50, 0.70), (1.60, 1.90)),
    "pedestrian": ((0.25, 0.40), (0.45, 0.60), (1.50, 1.95)),
}

#: The ego's footprint and height (a mid-size estate car, as the paper's platform), metres.
EGO_SIZE_M: tuple[float, float, float] = (4.6, 1.85, 1.5)

#: Classes that drive on the carriageway (highway-env has no place for the others).
ROAD_VEHICLE_CLASSES: tuple[str, ...] = ("car", "van", "truck", "bus", "motorcycle")

_RANGES = np.array([CLASS_SIZE_RANGES_M[c] for c in ACTOR_CLASSES], dtype=np.float64)  # (C, 3, 2)


def class_probabilities(mix: ClassMix, allowed: Iterable[str] = ACTOR_CLASSES) -> np.ndarray:
    """(C,) float64 probabilities over ACTOR_CLASSES, zero outside ``allowed``.

    Raises ``ValueError("class_mix: ...")`` when no allowed class has weight.
    """
    allowed = set(allowed)
    w = np.array([mix.weights()[c] if c in allowed else 0.0 for c in ACTOR_CLASSES], dtype=np.float64)
    if w.sum() <= 0:
        raise ValueError(f"class_mix: no weight on any of {sorted(allowed)}")
    return w / w.sum()


def sample_classes(mix: ClassMix, n: int, rng: np.random.Generator,
                   allowed: Iterable[str] = ACTOR_CLASSES) -> np.ndarray:
    """(n,) int64 class indices drawn from the mix (restricted to ``allowed``)."""
    p = class_probabilities(mix, allowed)
    return rng.choice(len(ACTOR_CLASSES), size=n, p=p).astype(np.int64)


def sample_sizes(classes: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) float64 length, width, height in metres, uniform in each class's range."""
    classes = np.asarray(classes, dtype=np.int64)
    lo = _RANGES[classes, :, 0]
    hi = _RANGES[classes, :, 1]
    return lo + rng.random((classes.shape[0], 3)) * (hi - lo)


def class_index(name: str) -> int:
    """Index of a class name in ACTOR_CLASSES."""
    return CLASS_INDEX[name]
