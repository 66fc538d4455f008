"""The reader refuses a drive whose hashes match its manifest but whose content breaks an invariant the
format promises (docs/drive-format.md, "Invariants"), naming the file and the field."""

from __future__ import annotations

import hashlib
import io
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from rvd import drive as d
from rvd.cli import main
from rvd.errors import DataError
from sensors.rig import RigConfig, build_rig

RIG = build_rig(RigConfig(scale=0.125))  # 160 x 120 images
W, H = 160, 120
N_FRAMES, N_SCANS = 12, 6
RENDERED = [0, 5, 10]
CAMERAS = ("camera_a", "camera_b")
BEAMS = {"medium": {"half_fov_deg": 45.0, "max_range_m": 60.0, "max_targets": 64},
         "long": {"half_fov_deg": 10.0, "max_range_m": 174.0, "max_targets": 64}}


def _meta() -> dict:
    return {"seed": 1, "scenario": {"name": "invariants"},
            "sensors": {"cameras": {c: {"n_frames": N_FRAMES, "rate_hz": 30.0, "width_px": W, "height_px": H}
                                    for c in CAMERAS},
                        "radar": {"n_scans": N_SCANS, "rate_hz": 20.0, "settings": BEAMS}},
            "rendering": {"mode": "selected", "n_rendered": len(RENDERED)}}


def _radar(scan_index, beam, range_m, azimuth_rad) -> d.RadarScans:
    n = len(scan_index)
    return d.RadarScans(t_ns=np.arange(N_SCANS, dtype=np.int64) * 50_000_000 + 7_000_000, scan_index=scan_index,
                        beam=beam, range_m=range_m, azimuth_rad=azimuth_rad, range_rate_mps=np.zeros(n),
                        amplitude_db=np.full(n, 10.0))


def _radar_at_the_edges() -> d.RadarScans:
    """Targets on the edges of their beams: the float64 limits, stored as float32 (rounding may go either way)."""
    return _radar(scan_index=[0, 0, 1, 1, 2], beam=[0, 1, 0, 1, 1],
                  range_m=[60.0, 174.0, 0.5, 100.0, 30.0],
                  azimuth_rad=[np.deg2rad(45.0), -np.deg2rad(10.0), -np.deg2rad(45.0), np.deg2rad(10.0), 0.0])


def _detections(boxes: np.ndarray, frames=RENDERED) -> d.Detections:
    k = len(boxes)
    return d.Detections(frames=frames, frame_index=np.sort(np.resize(RENDERED, k)), boxes_xyxy_px=boxes,
                        p_object=np.full(k, 0.9), class_id=np.ones(k, np.int64), p_class_given_object=np.full(k, 0.8))


def _truth(boxes: np.ndarray) -> d.CameraTruth:
    k = len(boxes)
    zeros = np.zeros(k)
    return d.CameraTruth(frames=RENDERED, frame_index=np.sort(np.resize(RENDERED, k)), actor_id=np.arange(k),
                         actor_class=np.zeros(k, np.int64), class_id=np.ones(k, np.int64), boxes_xyxy_px=boxes,
                         visibility=np.ones(k), visible_px=np.full(k, 10), truncation=zeros,
                         center_cam_m=np.zeros((k, 3)), size_m=np.ones((k, 3)), yaw_ego_rad=zeros, range_m=zeros + 9,
                         contrast=zeros, background_luma=zeros, perceivable=np.ones(k, bool))


BOXES = np.array([[0.0, 0.0, 10.0, 10.0], [150.0, 100.0, 160.0, 120.0], [20.0, 30.0, 40.0, 60.0]])  # one at W, H


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small drive that keeps every invariant, some values right on their limits."""
    path = tmp_path_factory.mktemp("inv") / "drive"
    rng = np.random.default_rng(0)
    with d.DriveWriter(path) as w:
        w.write_meta(_meta())
        w.write_calibration(RIG)
        for cam in CAMERAS:
            w.write_camera_timestamps(cam, np.arange(N_FRAMES, dtype=np.int64) * 33_333_333 + 1_000_000)
            for i in RENDERED:
                w.write_frame(cam, i, rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
            w.write_detections(cam, _detections(BOXES))
            w.write_truth_camera(cam, _truth(BOXES))
        w.write_radar(_radar_at_the_edges())
    return path


def _copy(good: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(good, tmp_path / "drive"))


def _rehash(path: Path, relpath: str, data: bytes | None) -> None:
    """Put ``data`` at ``relpath`` (None: remove it) and make the manifest agree, as a careless tool would."""
    manifest = json.loads((path / "manifest.json").read_text())
    if data is None:
        (path / relpath).unlink()
        del manifest["files"][relpath]
    else:
        (path / relpath).write_bytes(data)
        manifest["files"][relpath] = {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    (path / "manifest.json").write_text(json.dumps(manifest))


def _edit_meta(path: Path, edit: Callable[[dict], None]) -> None:
    meta = json.loads((path / "meta.json").read_text())
    edit(meta)
    _rehash(path, "meta.json", json.dumps(meta).encode())


def _refused(path: Path, read: Callable[[d.Drive], object] | None = None) -> str:
    """The one-line message refusing the drive (on open, or by ``read`` of the opened drive)."""
    with pytest.raises(DataError) as err:
        drive = d.open_drive(path)
        if read is not None:
            read(drive)
    message = str(err.value)
    assert "\n" not in message and str(path) in message
    return message


def test_a_drive_keeping_every_invariant_opens_and_verifies(good: Path) -> None:
    drive = d.open_drive(good)
    drive.verify()  # every table read, so every invariant checked
    scans = drive.radar_scans()
    # float32 storage kept the edges where they were asked (or rounded inwards past the check's float32 limit)
    assert scans.range_m[1] == np.float32(174.0) and abs(scans.azimuth_rad[0]) == np.float32(np.deg2rad(45.0))
    assert drive.detections("camera_b").boxes_xyxy_px[1].tolist() == [150.0, 100.0, 160.0, 120.0]


def test_decreasing_camera_timestamps_are_refused(good: Path, tmp_path: Path) -> None:
    path = _copy(good, tmp_path)
    t = np.arange(N_FRAMES, dtype=np.int64) * 33_333_333
    t[7] = t[5]  # frame 7 before frame 6
    _rehash(path, "cameras/camera_b/timestamps_ns.npy", d.npy_bytes(t))
    message = _refused(path)
    assert "cameras/camera_b/timestamps_ns.npy: t_ns: must be strictly increasing, but frame 7" in message


def test_float_timestamps_are_refused(good: Path, tmp_path: Path) -> None:
    path = _copy(good, tmp_path)
    _rehash(path, "cameras/camera_a/timestamps_ns.npy", d.npy_bytes(np.arange(N_FRAMES, dtype=np.float64)))
    assert "timestamps_ns.npy: t_ns: expected a (N,) int64 array, got shape (12,) float64" in _refused(path)


@pytest.mark.parametrize(("key", "value", "expected"), [
    ("sensors.cameras.camera_a.n_frames", 13,
     "meta.json: sensors.cameras.camera_a.n_frames: says 13, but timestamps_ns.npy holds 12"),
    ("sensors.cameras.camera_b.height_px", 240, "sensors.cameras.camera_b.height_px: says 240, but calibration.json"),
    ("rendering.n_rendered", 4, "meta.json: rendering.n_rendered: says 4, but cameras/camera_a/rendered.npy lists 3"),
    ("rendering.mode", "all", 'rendering.mode: "all", but cameras/camera_a has images of 3 of its 12 frames'),
    ("sensors.cameras.camera_a.n_frames", "12", "sensors.cameras.camera_a.n_frames: expected a count"),
    ("sensors.cameras.camera_a.n_frames", True, "sensors.cameras.camera_a.n_frames: expected a count"),
    ("sensors.cameras", [1], "meta.json: sensors.cameras: expected a table, got list"),
])
def test_meta_that_disagrees_with_the_files_is_refused(good: Path, tmp_path: Path, key: str, value: object,
                                                       expected: str) -> None:
    path = _copy(good, tmp_path)

    def edit(meta: dict) -> None:
        *tables, last = key.split(".")
        for t in tables:
            meta = meta[t]
        meta[last] = value
    _edit_meta(path, edit)
    assert expected in _refused(path)


def test_rendered_list_and_images_must_agree(good: Path, tmp_path: Path) -> None:
    path = _copy(good, tmp_path)
    _rehash(path, "cameras/camera_a/rendered.npy", d.npy_bytes(np.array([0, 5, 7, 10])))
    assert "rendered.npy: rendered: frame 7 is listed but cameras/camera_a/frames/000007.npy.zst is not in" in \
        _refused(path)
    _rehash(path, "cameras/camera_a/rendered.npy", d.npy_bytes(np.array([0, 10])))
    assert "cameras/camera_a/frames/000005.npy.zst: frame 5 has an image but is not listed in rendered.npy" in \
        _refused(path)
    _rehash(path, "cameras/camera_a/rendered.npy", d.npy_bytes(np.array([0, 10, 5])))
    assert "rendered: must be strictly increasing, but entry 2 (5) follows 10" in _refused(path)


def test_boxes_outside_the_image_are_refused(good: Path, tmp_path: Path) -> None:
    path = _copy(good, tmp_path)
    wide = BOXES.copy()
    wide[2, 2] = W + 0.5
    _rehash(path, "detections/camera_a.npz", d.npz_bytes(_detections(wide).arrays()))
    drive = d.open_drive(path)  # tables are checked when read
    with pytest.raises(DataError, match=r"detections/camera_a\.npz: boxes_xyxy_px: row 2 .* reaches outside the "
                                        r"160 x 120 image"):
        drive.detections("camera_a")
    tall = BOXES.copy()
    tall[0, 3] = H + 1
    _rehash(path, "truth/cameras/camera_b.npz", d.npz_bytes(_truth(tall).arrays()))
    message = _refused(path, lambda dr: dr.truth_camera("camera_b"))
    assert "truth/cameras/camera_b.npz: boxes_xyxy_px: row 0 [0.0, 0.0, 10.0, 121.0]" in message
    with pytest.raises(DataError, match=r"detections/camera_a\.npz"):
        d.open_drive(path).verify()


def test_detections_of_frames_the_camera_did_not_take_are_refused(good: Path, tmp_path: Path) -> None:
    path = _copy(good, tmp_path)
    det = _detections(BOXES[:1], frames=[0, N_FRAMES])
    _rehash(path, "detections/camera_b.npz", d.npz_bytes(det.arrays()))
    assert "detections/camera_b.npz: frames: frame 12 is not one the camera took" in \
        _refused(path, lambda dr: dr.detections("camera_b"))


def test_radar_scan_count_must_match_meta(good: Path, tmp_path: Path) -> None:
    path = _copy(good, tmp_path)
    _edit_meta(path, lambda m: m["sensors"]["radar"].update(n_scans=N_SCANS + 1))
    assert "meta.json: sensors.radar.n_scans: says 7, but scans.npz holds 6" in _refused(path, d.Drive.radar_scans)


def test_more_targets_than_a_beam_reports_are_refused(good: Path, tmp_path: Path) -> None:
    path = _copy(good, tmp_path)
    n = 65  # scan 3's long beam
    scans = _radar(scan_index=np.full(n, 3), beam=np.ones(n, np.int64), range_m=np.linspace(10, 150, n),
                   azimuth_rad=np.zeros(n))
    _rehash(path, "radar/scans.npz", d.npz_bytes(scans.arrays()))
    assert "radar/scans.npz: beam: scan 3 has 65 long-range targets, more than the beam's 64 (max_targets)" in \
        _refused(path, d.Drive.radar_scans)
    # meta says what the radar was set to report: a beam of 100 may hold 65
    _edit_meta(path, lambda m: m["sensors"]["radar"]["settings"]["long"].update(max_targets=100))
    assert d.open_drive(path).radar_scans().n_targets == n


@pytest.mark.parametrize(("beam", "range_m", "azimuth_deg", "expected"), [
    (1, 100.0, 10.01, "azimuth_rad: target 0 (scan 2, long range) at 100.00 m, 10.01 deg lies outside its beam "
                      "(+-10 deg, 174 m)"),
    (0, 60.05, 0.0, "range_m: target 0 (scan 2, medium range) at 60.05 m"),
    (0, 10.0, -45.5, "azimuth_rad: target 0 (scan 2, medium range)"),
])
def test_targets_outside_their_beam_are_refused(good: Path, tmp_path: Path, beam: int, range_m: float,
                                                azimuth_deg: float, expected: str) -> None:
    path = _copy(good, tmp_path)
    scans = _radar(scan_index=[2], beam=[beam], range_m=[range_m], azimuth_rad=[np.deg2rad(azimuth_deg)])
    _rehash(path, "radar/scans.npz", d.npz_bytes(scans.arrays()))
    assert expected in _refused(path, d.Drive.radar_scans)


def test_without_the_radar_settings_in_meta_the_format_s_bounds_hold(good: Path, tmp_path: Path) -> None:
    path = _copy(good, tmp_path)
    _edit_meta(path, lambda m: m["sensors"]["radar"].pop("settings"))
    scans = _radar(scan_index=[2], beam=[1], range_m=[300.0], azimuth_rad=[np.deg2rad(60.0)])
    _rehash(path, "radar/scans.npz", d.npz_bytes(scans.arrays()))
    assert d.open_drive(path).radar_scans().range_m[0] == 300.0  # no beam to hold it to but a forward one
    behind = _radar(scan_index=[2], beam=[0], range_m=[5.0], azimuth_rad=[np.deg2rad(95.0)])
    _rehash(path, "radar/scans.npz", d.npz_bytes(behind.arrays()))
    assert "(+-90 deg, inf m)" in _refused(path, d.Drive.radar_scans)


def test_rvd_label_refuses_a_broken_drive_in_one_line_and_writes_nothing(good: Path, tmp_path: Path,
                                                                          capsys: pytest.CaptureFixture) -> None:
    path = _copy(good, tmp_path)
    buf = io.BytesIO()
    np.save(buf, np.arange(N_FRAMES, dtype=np.int64)[::-1])
    _rehash(path, "cameras/camera_a/timestamps_ns.npy", buf.getvalue())
    out = tmp_path / "ds"
    assert main(["label", str(path), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("rvd label: error: ") and err.count("\n") == 1
    assert "timestamps_ns.npy: t_ns: must be strictly increasing, but frame 1" in err
    assert not out.exists() and not (tmp_path / "ds.partial").exists()
