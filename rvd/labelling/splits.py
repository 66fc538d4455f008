"""Train / validation / test splits in time order (paper section III-E).

The paper splits 25076 images into 17553 / 2508 / 5015 (70 / 10 / 20 %) without shuffling, so
that consecutive, nearly identical frames do not land on both sides of the split and the test
set holds places the network has not seen. Here each drive is split on its own, in time
order: its first 70 % of selected frames go to train, the next 10 % to val, the last 20 % to
test, so every split holds part of every drive and no split mixes a drive's frames out of
order. Sizes use cumulative rounding: ``n_train = round(0.7 n)``, ``n_train + n_val =
round(0.8 n)``, the rest is test (25076 frames give exactly the paper's 17553 / 2508 / 5015).

With several drives (:func:`drive_splits`) whole drives go to each split instead, in the order they
are given: frames of one drive a few tenths of a second apart are near-copies, so a drive split in
time would still put near-copies of its last training frames at the start of its test frames, and
with many drives the splits can be drive-disjoint at no cost. Counts of drives use the same
cumulative rounding, then at least one drive goes to test (two drives or more) and to val (three or
more), taken from train: 2 drives give 1 / 0 / 1, 3 give 1 / 1 / 1, 5 give 3 / 1 / 1, 10 give 7 / 1 / 2.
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


def drive_splits(n_drives: int, fractions: Sequence[float] = PAPER_FRACTIONS) -> list[str]:
    """The split of each of ``n_drives`` drives, in the order given (module docstring)."""
    if n_drives < 1:
        raise ValueError(f"n_drives: must be >= 1, got {n_drives}")
    sizes = split_sizes(n_drives, fractions)
    for split, needed_from in (("test", 2), ("val", 3)):
        if n_drives >= needed_from and sizes[split] == 0 and check_fractions(fractions)[SPLITS.index(split)] > 0:
            donor = "train" if sizes["train"] > 1 else "val"
            sizes[donor] -= 1
            sizes[split] += 1
    return [name for name in SPLITS for _ in range(sizes[name])]
