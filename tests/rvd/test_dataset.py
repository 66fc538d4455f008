"""The dataset schema: write/read round trip, atomicity, refusal of incomplete datasets."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rvd.dataset import DatasetWriter, FrameBoxes, open_dataset
from rvd.errors import DataError, UserError

W, H = 32, 16


def _write(path, n_train=3, n_val=1, n_test=2, force=False):
    rng = np.random.default_rng(0)
    writer = DatasetWriter(path, width_px=W, height_px=H, force=force)
    frames = {}
    for name, n in (("train", n_train), ("val", n_val), ("test", n_test)):
        with writer.split(name, n) as s:
            for i in range(n):
                rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
                radar = rng.integers(0, 256, (H, W, 2), dtype=np.uint8)
                labels = FrameBoxes(np.array([[1.0, 2.0, 5.5, 9.0], [10, 3, 20, 12]])[: i % 3],
                                    np.array([1, 2])[: i % 3], np.array([0.9, 0.7])[: i % 3],
                                    {"source": ["A", "B"][: i % 3]})
                truth = FrameBoxes(np.array([[1.0, 2.0, 5.0, 9.0]]), [1], attributes={"actor_id": [7]})
                iid = s.add(rgb, radar, drive="d0", frame_index=10 * i, t_ns=1000 * i, labels=labels, truth=truth,
                            detections={"wide": labels})
                frames[iid] = (name, rgb, radar, labels)
    manifest = writer.finish(statistics={"labels": 3}, settings={"tau": 0.5}, drives=["d0"], seed=1)
    return manifest, frames


def test_round_trip(tmp_path):
    out = tmp_path / "ds"
    manifest, frames = _write(out)
    assert manifest["splits"] == {"train": 3, "val": 1, "test": 2}
    ds = open_dataset(out, verify_checksums=True)
    assert (ds.width_px, ds.height_px) == (W, H)
    assert [c["name"] for c in ds.classes] == ["vehicle", "pedestrian_cyclist"]
    ids = []
    for name in ("train", "val", "test"):
        sp = ds.split(name)
        assert len(sp) == manifest["splits"][name]
        assert isinstance(sp.rgb, np.memmap)
        for i, iid in enumerate(sp.image_ids):
            split_name, rgb, radar, labels = frames[int(iid)]
            assert split_name == name
            np.testing.assert_array_equal(sp.rgb[i], rgb)
            np.testing.assert_array_equal(sp.radar[i], radar)
            np.testing.assert_allclose(sp.boxes_xyxy_px(i), labels.boxes_xyxy_px, atol=1e-5)
            assert sp.boxes_xyxy_px(i).dtype == np.float32 and sp.boxes_xyxy_px(i).shape == (len(labels), 4)
            np.testing.assert_array_equal(sp.category_ids(i), labels.category_ids)
            assert sp.sources(i) == list(labels.attributes["source"])
            assert sp.frames[i]["frame_index"] == 10 * i
        ids += sp.image_ids.tolist()
        truth = json.loads(ds.truth_path(name).read_text())
        assert len(truth["annotations"]) == len(sp) and truth["annotations"][0]["actor_id"] == 7
        assert truth["annotations"][0]["bbox"] == [1.0, 2.0, 4.0, 7.0]
        coco = json.loads(sp.labels_path.read_text())
        assert {a["source"] for a in coco["annotations"]} <= {"A", "B"}
        assert all(a["area"] == pytest.approx(a["bbox"][2] * a["bbox"][3]) for a in coco["annotations"])
    assert sorted(ids) == list(range(1, 7))  # unique across splits
    assert not list(out.rglob("*.tmp"))


def test_refuses_without_manifest(tmp_path):
    out = tmp_path / "ds"
    _write(out)
    (out / "manifest.json").unlink()
    with pytest.raises(DataError, match=r"manifest\.json"):
        open_dataset(out)


def test_refuses_truncated_file(tmp_path):
    out = tmp_path / "ds"
    _write(out)
    f = out / "train" / "radar.npy"
    f.write_bytes(f.read_bytes()[:-10])
    with pytest.raises(DataError, match=r"radar\.npy"):
        open_dataset(out)


def test_existing_output_needs_force(tmp_path):
    out = tmp_path / "ds"
    _write(out)
    with pytest.raises(UserError, match="--force"):
        _write(out)
    _write(out, n_train=1, n_val=0, n_test=0, force=True)
    assert open_dataset(out).manifest["splits"] == {"train": 1, "val": 0, "test": 0}
    (out / "mine.txt").write_text("precious")
    with pytest.raises(UserError, match=r"mine\.txt"):
        _write(out, force=True)
    assert (out / "mine.txt").exists()


def test_split_failure_leaves_no_temp_files(tmp_path):
    out = tmp_path / "ds"
    writer = DatasetWriter(out, width_px=W, height_px=H)
    with pytest.raises(ValueError, match="rgb"), writer.split("train", 2) as s:
        s.add(np.zeros((H, W + 1, 3), np.uint8), np.zeros((H, W, 2), np.uint8), drive="d", frame_index=0, t_ns=0,
              labels=FrameBoxes(np.zeros((0, 4)), [], []))
    assert not list(out.rglob("*.tmp"))
    assert not (out / "manifest.json").exists()
