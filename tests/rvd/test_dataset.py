"""The dataset schema: write/read round trip, atomicity, refusal of incomplete, corrupt and old datasets."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest

from rvd.dataset import VERSION, DatasetWriter, FrameBoxes, open_dataset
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


def test_manifest_lists_every_file_with_the_drives_keys(tmp_path):
    out = tmp_path / "ds"
    manifest, _ = _write(out)
    assert (manifest["format"], manifest["version"]) == ("rvd-dataset", VERSION) and VERSION == 2
    on_disk = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()} - {"manifest.json"}
    assert set(manifest["files"]) == on_disk
    for rel, entry in manifest["files"].items():
        data = (out / rel).read_bytes()
        assert entry == {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}  # as a drive's
    assert json.loads((out / "manifest.json").read_text()) == manifest


def test_a_corrupt_array_is_refused_naming_the_file(tmp_path):
    out = tmp_path / "ds"
    _write(out)
    f = out / "train" / "rgb.npy"
    data = bytearray(f.read_bytes())
    data[-5] ^= 0xFF  # same size: only its hash tells
    f.write_bytes(bytes(data))
    with pytest.raises(DataError, match=r"train/rgb\.npy: sha256 does not match the manifest"):
        open_dataset(out, verify_checksums=True)
    ds = open_dataset(out)  # the arrays are hashed when their split is opened
    ds.split("val")
    with pytest.raises(DataError, match=r"train/rgb\.npy: sha256 does not match the manifest"):
        ds.split("train")


def test_a_corrupt_json_file_is_refused_on_open(tmp_path):
    out = tmp_path / "ds"
    _write(out)
    f = out / "test" / "labels.json"
    f.write_text(f.read_text().replace('"A"', '"Z"'))
    with pytest.raises(DataError, match=r"test/labels\.json: sha256 does not match the manifest"):
        open_dataset(out)


def test_a_dataset_of_the_old_version_is_refused_in_one_line(tmp_path):
    out = tmp_path / "ds"
    _write(out)
    mpath = out / "manifest.json"
    manifest = json.loads(mpath.read_text())
    manifest["version"] = 1
    manifest["files"] = {k: {"size_bytes": v["size"], "sha256": v["sha256"]} for k, v in manifest["files"].items()}
    mpath.write_text(json.dumps(manifest, indent=2))
    with pytest.raises(DataError) as err:
        open_dataset(out)
    message = str(err.value)
    assert "\n" not in message and message.startswith(f"{mpath}: version: ")
    assert "the dataset is of format version 1; this rvd reads version 2" in message
    assert "size_bytes" in message and "rvd label --force" in message  # what changed, what to do


def test_an_interrupted_dataset_is_only_a_partial_folder(tmp_path):
    out = tmp_path / "ds"
    writer = DatasetWriter(out, width_px=W, height_px=H)
    with writer.split("train", 0):
        pass
    assert not out.exists() and (tmp_path / "ds.partial" / "train" / "rgb.npy").exists()
    with pytest.raises(DataError, match=r"no such dataset \(an incomplete ds\.partial exists"):
        open_dataset(out)
    with pytest.raises(DataError, match="an incomplete dataset"):
        open_dataset(tmp_path / "ds.partial")
    del writer  # interrupted: its process, and so its lock (ds.lock, rvd.locks), are gone
    _write(out)  # the next writer clears it
    assert not (tmp_path / "ds.partial").exists() and open_dataset(out).manifest["splits"]["train"] == 3
    shutil.rmtree(out)
    writer = DatasetWriter(out, width_px=W, height_px=H)
    writer.abort()
    assert not out.exists() and not (tmp_path / "ds.partial").exists()


def test_split_failure_leaves_no_temp_files(tmp_path):
    out = tmp_path / "ds"
    writer = DatasetWriter(out, width_px=W, height_px=H)
    with pytest.raises(ValueError, match="rgb"), writer.split("train", 2) as s:
        s.add(np.zeros((H, W + 1, 3), np.uint8), np.zeros((H, W, 2), np.uint8), drive="d", frame_index=0, t_ns=0,
              labels=FrameBoxes(np.zeros((0, 4)), [], []))
    assert not list(out.rglob("*.tmp"))
    assert not (out / "manifest.json").exists()


def _np_save_bytes(array):
    import io

    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def test_arrays_are_streamed_as_the_npy_bytes_np_save_writes_and_deterministic(tmp_path):
    # The split's arrays are written frame by frame and hashed as written (no memmap, no read-back):
    # the files must still be exactly the .npy np.save writes, the manifest's hashes theirs, every byte
    # the same on a second write.
    out = tmp_path / "ds"
    manifest, frames = _write(out, n_train=3, n_val=0, n_test=2)
    for name in ("train", "val", "test"):
        ids = sorted(i for i, f in frames.items() if f[0] == name)
        rgb = np.stack([frames[i][1] for i in ids]) if ids else np.zeros((0, H, W, 3), np.uint8)
        radar = np.stack([frames[i][2] for i in ids]) if ids else np.zeros((0, H, W, 2), np.uint8)
        for array, want in (("rgb.npy", rgb), ("radar.npy", radar)):
            data = (out / name / array).read_bytes()
            assert data == _np_save_bytes(want), f"{name}/{array}"
            assert manifest["files"][f"{name}/{array}"] == {"size": len(data),
                                                            "sha256": hashlib.sha256(data).hexdigest()}
    sp = open_dataset(out, verify_checksums=True).split("val")
    assert len(sp) == 0 and sp.rgb.shape == (0, H, W, 3)
    again, _ = _write(tmp_path / "again", n_train=3, n_val=0, n_test=2)
    assert again["files"] == manifest["files"]


def test_a_split_failing_after_frames_were_written_leaves_nothing_of_it(tmp_path):
    out = tmp_path / "ds"
    writer = DatasetWriter(out, width_px=W, height_px=H)
    frame = {"drive": "d", "frame_index": 0, "t_ns": 0, "labels": FrameBoxes(np.zeros((0, 4)), [], [])}
    with pytest.raises(RuntimeError, match="interrupted"), writer.split("train", 3) as s:
        s.add(np.zeros((H, W, 3), np.uint8), np.zeros((H, W, 2), np.uint8), **frame)
        raise RuntimeError("interrupted")
    assert not list((tmp_path / "ds.partial").rglob("*.npy*"))
    s = writer.split("val", 2)
    s.add(np.zeros((H, W, 3), np.uint8), np.zeros((H, W, 2), np.uint8), **frame)
    with pytest.raises(ValueError, match="declared 2 frames, wrote 1"):
        s.close()
    assert not list((tmp_path / "ds.partial").rglob("*.npy*"))
    writer.abort()
    assert not (tmp_path / "ds.partial").exists()


def test_a_streamed_file_is_hashed_as_written_and_atomic(tmp_path):
    from rvd.manifest import FolderKind, FolderWriter

    kind = FolderKind("rvd-test", 1, "test folder")
    w = FolderWriter(tmp_path / "f", kind)
    with pytest.raises(ValueError, match="not a temporary name"):
        w.stream("a.bin", w.partial / "a.bin.part")
    s = w.stream("sub/a.bin")
    s.write(b"abc")
    s.write(np.arange(6, dtype=np.uint8).reshape(2, 3))  # an array's bytes, without a copy
    s.write(bytearray(b"z"))
    assert not (w.partial / "sub" / "a.bin").exists() and s.tmp.exists()  # only the temporary name so far
    s.commit()
    data = (w.partial / "sub" / "a.bin").read_bytes()
    assert data == b"abc" + bytes(range(6)) + b"z" and not s.tmp.exists()
    assert w.files["sub/a.bin"] == {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    with pytest.raises(RuntimeError, match="already committed"):
        s.write(b"more")
    dropped = w.stream("b.bin")
    dropped.write(b"gone")
    dropped.abort()
    dropped.abort()
    assert not dropped.tmp.exists() and "b.bin" not in w.files
    manifest = w.close()
    assert set(manifest["files"]) == {"sub/a.bin"}
