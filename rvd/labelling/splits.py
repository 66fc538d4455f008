"""Train / validation / test splits in time order (paper section III-E).

The paper splits 25076 images into 17553 / 2508 / 5015 (70 / 10 / 20 %) without shuffling, so
that consecutive, nearly identical frames do not land on both sides of the split and the test
set holds places the network has not seen. Here each drive is split on its own, in time
order: its first 70 % of selected frames go to train, the next 10 % to val, the last 20 % to
test, so every split holds part of every drive and no split mixes a drive's frames out of
order. Sizes use cumulative rounding: ``n_train = round(0.7 n)``, ``n_train + n_val =
round(0.8 n)``, the rest is test (25076 frames give exactly the paper's 17553 / 2508 / 5015).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from rvd.dataset import SPLITS

PAPER_FRACTIONS: tuple[float, float, float] = (0.7, 0.1, 0.2)


def check_fractions(fractions: Sequence[float]) -> tuple[float, float, float]:
    f = tuple(float(x) for x in fractions)
    if len(f) != 3 or any(x < 0 for x in f) or abs(sum(f) - 1.0) > 1e-9:
        raise ValueError(f"split_fractions: need three non-negative fractions summing to 1, got {list(fractions)}")
    return f  # type: ignore[return-value]


def split_sizes(n: int, fractions: Sequence[float] = PAPER_FRACTIONS) -> dict[str, int]:
    """How many of ``n`` frames (in time order) go to train, val and test."""
    f = check_fractions(fractions)
    if n < 0:
        raise ValueError(f"n: must be >= 0, got {n}")
    # round half up, not to even: 0.5 of a frame goes to the earlier split
    c1 = min(n, int(np.floor(n * f[0] + 0.5)))
    c2 = min(n, max(c1, int(np.floor(n * (f[0] + f[1]) + 0.5))))
    return {"train": c1, "val": c2 - c1, "test": n - c2}


def split_indices(n: int, fractions: Sequence[float] = PAPER_FRACTIONS) -> dict[str, NDArray[np.int64]]:
    """The positions (in time order) of ``n`` frames of one drive that go to each split."""
    sizes = split_sizes(n, fractions)
    out, start = {}, 0
    for name in SPLITS:
        out[name] = np.arange(start, start + sizes[name], dtype=np.int64)
        start += sizes[name]
    return out
