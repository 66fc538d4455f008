"""Frame selection (paper section III-D): keep camera frames close in time to a radar scan.

Frames whose nearest radar scan is within ``max_offset_ns`` (10 ms in the paper) are
kept, then every ``every``-th (5) of those, giving about 1:10 of the radar rate. The
harness uses this same function when it renders only the frames labelling will use.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

DEFAULT_MAX_OFFSET_NS = 10_000_000
DEFAULT_EVERY = 5


def nearest_index(sorted_t_ns: ArrayLike, query_t_ns: ArrayLike) -> NDArray[np.int64]:
    """For each query time (K,), the index of the nearest time in ``sorted_t_ns`` (S,), S >= 1."""
    s = np.asarray(sorted_t_ns, dtype=np.int64)
    q = np.asarray(query_t_ns, dtype=np.int64)
    if s.size == 0:
        raise ValueError("sorted_t_ns: needs at least one time")
    right = np.clip(np.searchsorted(s, q), 1, s.size - 1) if s.size > 1 else np.zeros(q.shape, np.int64)
    if s.size == 1:
        return right.astype(np.int64)
    left = right - 1
    pick_left = np.abs(q - s[left]) <= np.abs(s[right] - q)
    return np.where(pick_left, left, right).astype(np.int64)


def select_frames(camera_t_ns: ArrayLike, radar_t_ns: ArrayLike, *,
                  max_offset_ns: int = DEFAULT_MAX_OFFSET_NS, every: int = DEFAULT_EVERY,
                  ) -> NDArray[np.int64]:
    """Indices (K,) into ``camera_t_ns`` (F,) of the frames kept, in time order.

    ``radar_t_ns`` (S,) must be sorted. A frame is a candidate when its nearest scan is
    within ``max_offset_ns`` (inclusive); the first candidate and every ``every``-th after
    it are kept.
    """
    if max_offset_ns < 0:
        raise ValueError(f"max_offset_ns: must be >= 0, got {max_offset_ns}")
    if every < 1:
        raise ValueError(f"every: must be >= 1, got {every}")
    cam = np.asarray(camera_t_ns, dtype=np.int64)
    radar = np.asarray(radar_t_ns, dtype=np.int64)
    if cam.size == 0 or radar.size == 0:
        return np.zeros(0, dtype=np.int64)
    nearest = radar[nearest_index(radar, cam)]
    candidates = np.flatnonzero(np.abs(cam - nearest) <= max_offset_ns)
    return candidates[::every].astype(np.int64)
