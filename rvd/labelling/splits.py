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

**By traffic** (:func:`traffic_splits`): drives that share their traffic (the same traffic settings, ego
and seed, whatever the sensor, look or world overrides and the duration: :func:`traffic_identity`) are
near-copies of each other too (the same vehicles in the same places), so whole *traffic groups* go to
each split, by the rule above applied to the groups in the order their first drive is given. A plan in
which one traffic would still be on both sides (several drives, all of one traffic) is refused unless
shared traffic is allowed (then whole drives go to each split as before, and the manifest says so).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from typing import Any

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


#: The scenario tables that make the traffic: what two drives must share to be near-copies of each other.
TRAFFIC_KEYS = ("traffic", "ego")


def traffic_identity(meta: Mapping[str, Any]) -> str:
    """A drive's traffic identity: 16 hex digits of the sha256 of its scenario's traffic and ego tables and
    its seed (meta.json: ``scenario``, ``seed``); drives of equal identity drive among the same vehicles.
    A drive whose meta has no scenario (a real car's) is its own traffic: its name stands in."""
    scenario = meta.get("scenario")
    if not isinstance(scenario, Mapping):
        return "drive:" + str(meta.get("name", id(meta)))
    key = {k: scenario.get(k) for k in TRAFFIC_KEYS}
    key["seed"] = meta.get("seed", scenario.get("seed"))
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


class SharedTrafficError(ValueError):
    """Several drives, all of one traffic: no split keeps it on one side (:func:`traffic_splits`)."""


def traffic_splits(identities: Sequence[str], fractions: Sequence[float] = PAPER_FRACTIONS, *,
                   allow_shared: bool = False) -> list[str]:
    """The split of each drive (in the order given) such that drives of one traffic share a split.

    Groups of equal identity are split like drives (:func:`drive_splits`), in the order of their first
    drive. Several drives of one traffic only: :class:`SharedTrafficError`, unless ``allow_shared`` (then
    :func:`drive_splits` of the drives themselves)."""
    groups = list(dict.fromkeys(identities))
    if len(groups) == 1 and len(identities) > 1:
        if not allow_shared:
            raise SharedTrafficError(f"all {len(identities)} drives share one traffic ({groups[0]}): whole "
                                     "traffic to each split leaves no test split")
        return drive_splits(len(identities), fractions)
    of_group = dict(zip(groups, drive_splits(len(groups), fractions), strict=True))
    return [of_group[i] for i in identities]
