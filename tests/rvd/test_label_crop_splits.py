"""Crop and downscale, splits in time order, frame selection on hand-made timestamps, statistics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rvd.frame_selection import select_frames
from rvd.labelling.crop import Crop, CropSettings, crop_image, transform_boxes
from rvd.labelling.splits import SharedTrafficError, split_indices, split_sizes, traffic_identity, traffic_splits
from rvd.labelling.stats import LabelCounter, size_category
from sensors.rig import RigConfig, build_rig


def test_default_rig_gives_640x256():
    crop = Crop.for_rig(build_rig(RigConfig()))
    assert (crop.out_width_px, crop.out_height_px) == (640, 256)
    half = Crop.for_rig(build_rig(RigConfig(scale=0.5)))
    assert (half.out_width_px, half.out_height_px) == (320, 128)


def test_crop_image_averages_blocks():
    crop = Crop(top_px=2, bottom_px=6, width_px=4, factor=2)
    img = np.arange(8 * 4 * 3, dtype=np.uint8).reshape(8, 4, 3)
    out = crop_image(img, crop)
    assert out.shape == (2, 2, 3)
    block = img[2:4, 0:2, 0].astype(float)
    assert out[0, 0, 0] == int(np.floor(block.mean() + 0.5))
    block = img[4:6, 2:4, 2].astype(float)
    assert out[1, 1, 2] == int(np.floor(block.mean() + 0.5))


def test_boxes_cropped_and_scaled():
    crop = Crop.for_rig(build_rig(RigConfig()))  # rows 224..736 of 960, halved
    boxes = np.array([
        [100, 300, 200, 400],  # inside: -> (50, 38, 100, 88)
        [100, 700, 200, 800],  # 36 of 100 rows left above the bonnet: < 50 % -> dropped
        [100, 200, 200, 260],  # 36 of 60 rows below the sky crop: 60 % -> kept, clipped
        [600, 500, 601, 501],  # 1 px -> 0.5 px: too small -> dropped
        [600, 500, 602, 502],  # 2 px -> 1 px: kept
        [10, 10, 50, 100],  # entirely in the sky rows -> dropped
    ], float)
    out, keep = transform_boxes(boxes, crop, CropSettings())
    np.testing.assert_array_equal(keep, [True, False, True, False, True, False])
    np.testing.assert_allclose(out, [[50, 38, 100, 88], [50, 0, 100, 18], [300, 138, 301, 139]])


def test_split_sizes_paper():
    assert split_sizes(25076) == {"train": 17553, "val": 2508, "test": 5015}
    assert split_sizes(10) == {"train": 7, "val": 1, "test": 2}
    assert split_sizes(0) == {"train": 0, "val": 0, "test": 0}
    idx = split_indices(13)
    allpos = np.concatenate([idx["train"], idx["val"], idx["test"]])
    np.testing.assert_array_equal(allpos, np.arange(13))  # time order, no shuffling
    assert idx["train"].max() < idx["val"].min() < idx["test"].min()
    with pytest.raises(ValueError, match="split_fractions"):
        split_sizes(10, (0.5, 0.5, 0.5))


def test_frame_selection_on_hand_made_timestamps():
    ms = 1_000_000
    camera = np.arange(0, 30) * 33 * ms + 4 * ms  # 30 Hz-ish, 4 ms phase
    radar = np.arange(0, 20) * 50 * ms + 18 * ms  # 20 Hz, 18 ms phase
    # by hand: frame k at 33k + 4 ms, scans at 50j + 18 ms. Frame 0 (4 ms) is 14 ms from the
    # first scan: out. Frame 2 (70) is 2 ms from 68: in; then every third frame drifts 1 ms
    # further (5: 169 vs 168, ..., 29: 961 vs 968), and frame 28 (928) is exactly 10 ms from 918.
    cand = [2, 5, 8, 11, 14, 17, 20, 23, 26, 28, 29]
    np.testing.assert_array_equal(select_frames(camera, radar, max_offset_ns=10 * ms, every=1), cand)
    np.testing.assert_array_equal(select_frames(camera, radar, max_offset_ns=10 * ms, every=5), [2, 17, 29])
    np.testing.assert_array_equal(select_frames(camera, radar, max_offset_ns=9 * ms, every=1),
                                  [c for c in cand if c != 28])


def test_statistics_sizes_and_sources():
    area = 640 * 256
    assert size_category([0.0024 * area, 0.0025 * area, 0.02 * area, 0.025 * area, 0.5 * area],
                         area).tolist() == [0, 1, 1, 2, 2]
    c = LabelCounter(area)
    c.add([100.0, 1000.0, 10000.0], [1, 1, 2], ["B", "A", "A"])
    c.add([50.0], [2], ["B"], has_b=False)
    d = c.as_dict()
    assert d["labels"] == 4 and d["frames"] == 2 and d["frames_with_camera_b"] == 1
    assert d["by_class"] == {"vehicle": 2, "pedestrian_cyclist": 2}
    assert d["by_size"] == {"small": 2, "medium": 1, "large": 1}
    assert d["by_source"] == {"A": 2, "B": 2}
    assert d["by_source_and_size"]["B"] == {"small": 2, "medium": 0, "large": 0}


# ------------------------------------------------------------------------------ splits by traffic identity


@given(st.lists(st.integers(0, 5), min_size=2, max_size=40), st.sampled_from([(0.7, 0.1, 0.2), (0.5, 0.0, 0.5),
                                                                              (0.34, 0.33, 0.33)]))
def test_drives_of_one_traffic_always_share_a_split(groups, fractions):
    """Any plan (SPEC matrices give many drives per seed): one traffic never lands on two sides, and with two
    traffics or more there is a test split."""
    ids = [f"t{g}" for g in groups]
    if len(set(ids)) == 1:
        with pytest.raises(SharedTrafficError):
            traffic_splits(ids, fractions)
        assert len(traffic_splits(ids, fractions, allow_shared=True)) == len(ids)
        return
    splits = traffic_splits(ids, fractions)
    by_traffic: dict[str, set[str]] = {}
    for i, s in zip(ids, splits, strict=True):
        by_traffic.setdefault(i, set()).add(s)
    assert all(len(v) == 1 for v in by_traffic.values())
    assert "test" in splits and "train" in splits


def test_traffic_identity_ignores_the_look_and_the_duration_not_the_seed():
    base = {"seed": 1, "scenario": {"traffic": {"backend": "sumo", "vehicles_per_hour": 900}, "ego": {"lane": 0},
                                    "cameras": {"haze_visibility_m": [400, 400]}, "duration_s": 10.0}}
    hazier = {**base, "scenario": {**base["scenario"], "cameras": {"haze_visibility_m": [3000, 3000]},
                                   "duration_s": 20.0}}
    assert traffic_identity(base) == traffic_identity(hazier)
    assert traffic_identity(base) != traffic_identity({**base, "seed": 2})
    denser = {**base, "scenario": {**base["scenario"], "traffic": {"backend": "sumo", "vehicles_per_hour": 1800}}}
    assert traffic_identity(base) != traffic_identity(denser)
