"""The Drive: written then read gives the same arrays; bytes are deterministic; incomplete, truncated
and corrupt drives are refused naming the file; an interrupted write leaves no complete-looking drive."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvd import drive as d
from rvd.errors import DataError, UserError
from sensors.rig import RigConfig, build_rig

RIG = build_rig(RigConfig(scale=0.125))  # 160 x 120 images


def _tables(seed: int) -> dict[str, object]:
    rng = np.random.default_rng(seed)
    n_frames, n_scans, n_targets = 12, 8, 40
    cam_t = np.arange(n_frames, dtype=np.int64) * 33_333_333 + 1_234_567
    scan_idx = np.sort(rng.integers(0, n_scans, n_targets))
    radar = d.RadarScans(
        t_ns=np.arange(n_scans, dtype=np.int64) * 50_000_000 + 7_000_000, scan_index=scan_idx,
        beam=rng.integers(0, 2, n_targets), range_m=rng.uniform(1, 170, n_targets),
        azimuth_rad=rng.uniform(-0.7, 0.7, n_targets), range_rate_mps=rng.normal(0, 10, n_targets),
        amplitude_db=rng.normal(10, 5, n_targets))
    source = rng.integers(0, 4, n_targets)
    merged_row = np.sort(rng.choice(n_targets, 5))
    merged_source = np.array([0, 1, 0, 3, 2])
    radar_truth = d.RadarTruth(
        source=source, source_actor_id=np.where(source == 0, rng.integers(0, 9, n_targets), -1),
        source_object=np.where(source == 1, rng.integers(0, 3, n_targets), -1),
        true_range_m=rng.uniform(1, 170, n_targets), true_azimuth_rad=rng.uniform(-0.7, 0.7, n_targets),
        true_range_rate_mps=rng.normal(0, 10, n_targets), merged_row=merged_row, merged_source=merged_source,
        merged_actor_id=np.where(merged_source == 0, 4, -1), merged_object=np.where(merged_source == 1, 2, -1),
        merged_true_range_m=rng.uniform(1, 170, 5), merged_true_azimuth_rad=rng.uniform(-0.7, 0.7, 5),
        merged_true_range_rate_mps=rng.normal(0, 10, 5))
    present = rng.random((5, 4)) < 0.7
    tick, actor = np.nonzero(present)
    actors = d.ActorTruth(t_ns=np.arange(5, dtype=np.int64) * 100_000_000, actor_id=np.arange(1, 5),
                          actor_class=rng.integers(0, 7, 4), size_m=rng.uniform(1, 5, (4, 3)), tick_index=tick,
                          actor_index=actor, pose=rng.normal(0, 50, (tick.size, 4)),
                          velocity_mps=rng.normal(0, 10, (tick.size, 3)), yaw_rate_rad_s=rng.normal(0, 0.1, tick.size),
                          tangent_mps=rng.normal(0, 10, (tick.size, 3)))
    world = d.StaticWorldTruth(
        kind=[0, 1, 3], pose=rng.normal(0, 30, (3, 4)), size_m=rng.uniform(0.2, 8, (3, 3)),
        rcs_dbsm=[10.0, 5.0, -5.0], road_polygon=[0, 0, 0, 0, 1, 1, 1], road_points_m=rng.normal(0, 9, (7, 3)),
        sidewalk_polygon=np.zeros(0, np.int64), sidewalk_points_m=np.zeros((0, 3)), marking_line=[0, 0, 1, 1, 1],
        marking_points_m=rng.normal(0, 9, (5, 3)), marking_width_m=[0.15, 0.12], marking_dashed=[False, True])
    rendered = np.array([0, 5, 10])
    rows = np.sort(rng.choice(rendered, 7))
    x1y1 = rng.uniform(0, 100, (7, 2))
    boxes = np.minimum(np.hstack([x1y1, x1y1 + rng.uniform(1, 50, (7, 2))]), [160, 120, 160, 120])  # in the image
    det = d.Detections(frames=rendered, frame_index=rows, boxes_xyxy_px=boxes, p_object=rng.uniform(0, 1, 7),
                       class_id=rng.integers(1, 3, 7), p_class_given_object=rng.uniform(0.5, 1, 7))
    truth = d.CameraTruth(frames=rendered, frame_index=rows, actor_id=rng.integers(0, 9, 7),
                          actor_class=rng.integers(0, 7, 7), class_id=rng.integers(1, 3, 7), boxes_xyxy_px=boxes,
                          visibility=rng.uniform(0, 1, 7), visible_px=rng.integers(1, 500, 7),
                          truncation=rng.uniform(0, 1, 7), center_cam_m=rng.normal(0, 10, (7, 3)),
                          size_m=rng.uniform(1, 5, (7, 3)), yaw_ego_rad=rng.uniform(-3, 3, 7),
                          range_m=rng.uniform(1, 100, 7), contrast=rng.uniform(0, 2, 7),
                          background_luma=rng.uniform(0, 1, 7), perceivable=rng.random(7) < 0.5)
    ego = d.EgoMotion(t_ns=cam_t, velocity_mps=rng.normal(0, 1, (n_frames, 3)),
                      yaw_rate_rad_s=rng.normal(0, 0.1, n_frames))
    poses = d.EgoPoses(t_ns=np.arange(5, dtype=np.int64) * 100_000_000, pose=rng.normal(0, 1, (5, 4)),
                       velocity_mps=rng.normal(0, 1, (5, 3)), yaw_rate_rad_s=rng.normal(0, 1, 5),
                       tangent_mps=rng.normal(0, 1, (5, 3)))
    images = {i: rng.integers(0, 256, (120, 160, 3), dtype=np.uint8) for i in rendered}
    return {"cam_t": cam_t, "radar": radar, "radar_truth": radar_truth, "det": det, "truth": truth, "ego": ego,
            "poses": poses, "images": images, "actors": actors, "world": world}


def _write(path: Path, t: dict, *, force: bool = False) -> Path:
    with d.DriveWriter(path, force=force) as w:
        w.write_meta({"seed": 3, "scenario": {"name": "synthetic"}, "rendering": {"mode": "selected"},
                      "truth": {"actor_classes": ["car", "van", "truck", "bus", "motorcycle", "bicycle",
                                                  "pedestrian"]}})
        w.write_calibration(RIG)
        for cam in ("camera_a", "camera_b"):
            w.write_camera_timestamps(cam, t["cam_t"])
            for i, img in t["images"].items():
                w.write_frame(cam, int(i), img)
            w.write_detections(cam, t["det"])
            w.write_truth_camera(cam, t["truth"])
        w.write_radar(t["radar"])
        w.write_truth_radar(t["radar_truth"])
        w.write_egomotion(t["ego"])
        w.write_truth_ego_poses(t["poses"])
        w.write_truth_actors(t["actors"])
        w.write_truth_static_world(t["world"])
    return path


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    t = _tables(1)
    return _write(tmp_path_factory.mktemp("drive") / "drive", t), t


def test_round_trip_gives_back_the_same_arrays(written: tuple[Path, dict]) -> None:
    path, t = written
    drive = d.open_drive(path)
    assert drive.rig == RIG
    assert drive.meta["format"] == "rvd-drive" and drive.meta["seed"] == 3
    assert drive.camera_names == ("camera_a", "camera_b")
    np.testing.assert_array_equal(drive.camera_timestamps_ns("camera_a"), t["cam_t"])
    np.testing.assert_array_equal(drive.rendered_frames("camera_b"), [0, 5, 10])
    for i, img in t["images"].items():
        np.testing.assert_array_equal(drive.frame("camera_a", int(i)), img)  # lossless, RGB order kept
    assert drive.radar_scans() == t["radar"]
    assert drive.truth_radar() == t["radar_truth"]
    assert drive.detections("camera_b") == t["det"]
    assert drive.truth_camera("camera_a") == t["truth"]
    assert drive.egomotion() == t["ego"]
    assert drive.truth_ego_poses() == t["poses"]
    assert drive.truth_actors() == t["actors"]
    assert drive.truth_static_world() == t["world"]
    assert drive.actor_classes[-1] == "pedestrian"
    # The truth's views: actors at a tick and over the drive, merges of a target, polylines.
    actors = drive.truth_actors()
    at2 = actors.at_tick(2)
    assert at2["actor_id"].tolist() == (actors.actor_index[actors.tick_index == 2] + 1).tolist()  # ids 1..4
    track = actors.track(int(actors.actor_id[actors.actor_index[0]]))
    assert track["pose"].shape[1] == 4 and np.all(np.diff(track["t_ns"]) > 0)
    with pytest.raises(KeyError, match="no actor 99"):
        actors.track(99)
    rt = drive.truth_radar()
    row = int(rt.merged_row[0])
    assert rt.merged_into(row).stop - rt.merged_into(row).start == int(np.sum(rt.merged_row == row))
    world = drive.truth_static_world()
    assert [p.shape for p in world.polygons("road")] == [(4, 3), (3, 3)] and world.polygons("sidewalk") == []
    assert [(m[0].shape[0], m[2]) for m in world.markings()] == [(2, False), (3, True)]
    # Dtypes are the documented ones and float32 columns round-trip exactly.
    scans = drive.radar_scans()
    assert scans.range_m.dtype == np.float32 and scans.scan_index.dtype == np.int64
    np.testing.assert_array_equal(scans.range_m, t["radar"].range_m)
    # Per-frame / per-scan views of the flat tables.
    f5 = drive.detections("camera_a").for_frame(5)
    assert len(f5.boxes_xyxy_px) == int(np.sum(t["det"].frame_index == 5))
    assert drive.detections("camera_a").for_frame(1).boxes_xyxy_px.shape == (0, 4)
    s = scans.rows_of_scan(3)
    assert np.all(scans.scan_index[s] == 3) and s.stop - s.start == int(np.sum(scans.scan_index == 3))
    with pytest.raises(DataError, match="no image for frame 1"):
        drive.frame("camera_a", 1)


def test_same_content_gives_identical_bytes(tmp_path: Path, written: tuple[Path, dict]) -> None:
    first, _ = written
    second = _write(tmp_path / "again", _tables(1))

    def digests(root: Path) -> dict[str, str]:
        return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(root.rglob("*")) if p.is_file()}

    a, b = digests(first), digests(second)
    assert a == b and len(a) > 15
    assert "creat" not in (first / "meta.json").read_text()  # no creation time anywhere
    other = _write(tmp_path / "other", _tables(2))
    assert digests(other)["radar/scans.npz"] != a["radar/scans.npz"]


def test_manifest_lists_every_file_with_size_and_sha256(written: tuple[Path, dict]) -> None:
    path, _ = written
    manifest = json.loads((path / "manifest.json").read_text())
    on_disk = {str(p.relative_to(path)) for p in path.rglob("*") if p.is_file()} - {"manifest.json"}
    assert set(manifest["files"]) == on_disk
    entry = manifest["files"]["radar/scans.npz"]
    data = (path / "radar/scans.npz").read_bytes()
    assert entry == {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def _copy(src: Path, dst: Path) -> Path:
    import shutil
    shutil.copytree(src, dst)
    return dst


def test_truncated_file_is_refused_naming_it(tmp_path: Path, written: tuple[Path, dict]) -> None:
    path = _copy(written[0], tmp_path / "t")
    f = path / "radar" / "scans.npz"
    f.write_bytes(f.read_bytes()[:-10])
    with pytest.raises(DataError, match=r"radar/scans\.npz: size .*truncated"):
        d.open_drive(path)


def test_corrupt_file_is_refused_naming_it(tmp_path: Path, written: tuple[Path, dict]) -> None:
    path = _copy(written[0], tmp_path / "c")
    f = path / "detections" / "camera_a.npz"
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(DataError, match=r"detections/camera_a\.npz: sha256 does not match"):
        d.open_drive(path)


def test_corrupt_image_is_refused_when_read(tmp_path: Path, written: tuple[Path, dict]) -> None:
    path = _copy(written[0], tmp_path / "i")
    f = path / d.frame_path("camera_b", 5)
    data = bytearray(f.read_bytes())
    data[-20] ^= 0x01
    f.write_bytes(bytes(data))
    drive = d.open_drive(path)  # images are hashed lazily
    drive.frame("camera_b", 0)
    with pytest.raises(DataError, match=r"camera_b/frames/000005\.npy\.zst: sha256"):
        drive.frame("camera_b", 5)
    with pytest.raises(DataError, match=r"000005\.npy\.zst"):
        drive.verify()


def test_missing_manifest_or_file_is_refused(tmp_path: Path, written: tuple[Path, dict]) -> None:
    path = _copy(written[0], tmp_path / "m")
    (path / "truth" / "radar.npz").unlink()
    with pytest.raises(DataError, match=r"truth/radar\.npz: missing"):
        d.open_drive(path)
    (path / "manifest.json").unlink()
    with pytest.raises(DataError, match=r"manifest\.json: missing: the drive is incomplete"):
        d.open_drive(path)
    with pytest.raises(DataError, match="no such drive"):
        d.open_drive(tmp_path / "nothing")


def test_interrupted_write_leaves_no_complete_looking_drive_and_rerun_succeeds(tmp_path: Path) -> None:
    t = _tables(1)
    path = tmp_path / "drive"
    with pytest.raises(KeyboardInterrupt), d.DriveWriter(path) as w:
        w.write_meta({"seed": 1})
        w.write_calibration(RIG)
        w.write_camera_timestamps("camera_a", t["cam_t"])
        raise KeyboardInterrupt
    assert not path.exists() and not (tmp_path / "drive.partial").exists()
    # A hard kill leaves the partial folder: not a drive, and the next writer clears it.
    w = d.DriveWriter(path)
    w.write_meta({"seed": 1})
    assert not path.exists() and not d.is_complete_drive(tmp_path / "drive.partial")
    with pytest.raises(DataError, match="incomplete"):
        d.open_drive(path)
    with pytest.raises(DataError, match="incomplete"):
        d.open_drive(tmp_path / "drive.partial")
    _write(path, t)
    assert d.open_drive(path).radar_scans() == t["radar"]
    assert not (tmp_path / "drive.partial").exists()


def test_existing_drive_needs_force(tmp_path: Path) -> None:
    path = _write(tmp_path / "drive", _tables(1))
    with pytest.raises(UserError, match="use --force"):
        d.DriveWriter(path)
    _write(path, _tables(2), force=True)
    assert d.open_drive(path).radar_scans() == _tables(2)["radar"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive"]
    stranger = tmp_path / "home"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("keep me")
    with pytest.raises(UserError, match="not a drive"):
        d.DriveWriter(stranger, force=True)


def test_writer_requires_the_core_files(tmp_path: Path) -> None:
    w = d.DriveWriter(tmp_path / "x")
    w.write_meta({})
    with pytest.raises(ValueError, match=r"calibration\.json: was not written"):
        w.close()
    w.write_calibration(RIG)
    w.write_camera_timestamps("camera_a", np.arange(3))
    with pytest.raises(ValueError, match=r"cameras/camera_b/timestamps_ns\.npy"):
        w.close()
    with pytest.raises(ValueError, match="rgb: camera_a images are 120x160"):
        w.write_frame("camera_a", 0, np.zeros((10, 10, 3), np.uint8))
    w.abort()


def test_schema_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="scan_index: values must lie in"):
        d.RadarScans(t_ns=[0, 1], scan_index=[0, 2], beam=[0, 1], range_m=[1, 2], azimuth_rad=[0, 0],
                     range_rate_mps=[0, 0], amplitude_db=[0, 0])
    with pytest.raises(ValueError, match="beam: must be 0"):
        d.RadarScans(t_ns=[0], scan_index=[0], beam=[2], range_m=[1], azimuth_rad=[0], range_rate_mps=[0],
                     amplitude_db=[0])
    with pytest.raises(ValueError, match="range_m: has 2 rows but scan_index has 1"):
        d.RadarScans(t_ns=[0], scan_index=[0], beam=[0], range_m=[1, 2], azimuth_rad=[0], range_rate_mps=[0],
                     amplitude_db=[0])
    with pytest.raises(ValueError, match="class_id: must be 1"):
        d.Detections(frames=[0], frame_index=[0], boxes_xyxy_px=[[0, 0, 1, 1]], p_object=[0.5], class_id=[0],
                     p_class_given_object=[0.5])
    with pytest.raises(ValueError, match="frame_index: every row's frame must be listed"):
        d.Detections(frames=[1], frame_index=[0], boxes_xyxy_px=[[0, 0, 1, 1]], p_object=[0.5], class_id=[1],
                     p_class_given_object=[0.5])
    with pytest.raises(ValueError, match="boxes_xyxy_px: every box needs"):
        d.Detections(frames=[0], frame_index=[0], boxes_xyxy_px=[[2, 0, 1, 1]], p_object=[0.5], class_id=[1],
                     p_class_given_object=[0.5])
    def radar_truth(**kw: object) -> d.RadarTruth:
        cols = {"source": [0], "source_actor_id": [3], "source_object": [-1], "true_range_m": [5.0],
                "true_azimuth_rad": [0.0], "true_range_rate_mps": [0.0], "merged_row": [], "merged_source": [],
                "merged_actor_id": [], "merged_object": [], "merged_true_range_m": [],
                "merged_true_azimuth_rad": [], "merged_true_range_rate_mps": []}
        return d.RadarTruth(**{**cols, **kw})

    radar_truth()
    with pytest.raises(ValueError, match="source_actor_id"):
        radar_truth(source_actor_id=[-1])
    with pytest.raises(ValueError, match="source_object: clutter needs"):
        radar_truth(source=[1], source_actor_id=[-1])
    with pytest.raises(ValueError, match="merged_row: values must lie in"):
        radar_truth(merged_row=[1], merged_source=[3], merged_actor_id=[-1], merged_object=[-1],
                    merged_true_range_m=[1.0], merged_true_azimuth_rad=[0.0], merged_true_range_rate_mps=[0.0])
    with pytest.raises(ValueError, match="actor_index: rows must be sorted by tick, then actor"):
        d.ActorTruth(t_ns=[0, 1], actor_id=[1, 2], actor_class=[0, 0], size_m=[[4, 2, 1.5]] * 2, tick_index=[0, 0],
                     actor_index=[1, 1], pose=np.zeros((2, 4)), velocity_mps=np.zeros((2, 3)), yaw_rate_rad_s=[0, 0],
                     tangent_mps=np.zeros((2, 3)))


def test_a_drive_of_another_format_version_is_refused_in_one_line(tmp_path: Path, written: tuple[Path, dict]) -> None:
    path = _copy(written[0], tmp_path / "old")
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["version"] = 1
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DataError) as err:
        d.open_drive(path)
    message = str(err.value)
    assert "\n" not in message and "manifest.json" in message
    assert f"format version 1; this rvd reads version {d.DRIVE_VERSION}" in message
    assert "record it again" in message


def test_npz_bytes_do_not_depend_on_time_and_load_back() -> None:
    import io
    import zipfile
    arrays = {"b": np.arange(5, dtype=np.int64), "a": np.ones((2, 3), np.float32)}
    first = d.npz_bytes(arrays)
    with zipfile.ZipFile(io.BytesIO(first)) as zf:  # np.savez would stamp the current time here
        assert [i.date_time for i in zf.infolist()] == [(1980, 1, 1, 0, 0, 0)] * 2
    assert d.npz_bytes(dict(reversed(arrays.items()))) == first
    with np.load(io.BytesIO(first)) as z:
        assert sorted(z.files) == ["a", "b"]
        np.testing.assert_array_equal(z["b"], arrays["b"])


def test_corrupt_manifest_is_refused(tmp_path: Path, written: tuple[Path, dict]) -> None:
    path = _copy(written[0], tmp_path / "mf")
    text = (path / "manifest.json").read_text()
    (path / "manifest.json").write_text(text[: len(text) // 2])
    with pytest.raises(DataError, match=r"manifest\.json: not valid JSON"):
        d.open_drive(path)
    (path / "manifest.json").write_text(text.replace('"rvd-drive"', '"other"'))
    with pytest.raises(DataError, match=r"manifest\.json: format"):
        d.open_drive(path)


@settings(max_examples=30, deadline=None)
@given(n_scans=st.integers(1, 6), n_targets=st.integers(0, 30), seed=st.integers(0, 2**32 - 1))
def test_radar_table_round_trips_through_npz(n_scans: int, n_targets: int, seed: int) -> None:
    import io
    rng = np.random.default_rng(seed)
    scans = d.RadarScans(t_ns=np.cumsum(rng.integers(1, 10**8, n_scans)), scan_index=np.sort(
        rng.integers(0, n_scans, n_targets)), beam=rng.integers(0, 2, n_targets),
        range_m=rng.uniform(0, 200, n_targets), azimuth_rad=rng.uniform(-1, 1, n_targets),
        range_rate_mps=rng.normal(0, 30, n_targets), amplitude_db=rng.normal(0, 20, n_targets))
    data = d.npz_bytes(scans.arrays())
    with np.load(io.BytesIO(data)) as z:
        back = d.RadarScans.from_arrays({k: z[k] for k in z.files}, source="x")
    assert back == scans and d.npz_bytes(back.arrays()) == data
    total = sum(back.rows_of_scan(s).stop - back.rows_of_scan(s).start for s in range(n_scans))
    assert total == n_targets
