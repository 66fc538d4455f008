"""``label_drives`` / ``rvd label`` / ``rvd label-quality`` on small synthetic drives with placed truth.

The drive holds two cars: a near one left of the joint region, which only A detects, and a far
one in the centre, a few pixels in A, which only B detects (its B box is A's truth box mapped
through H_AB^-1). A radar target sits on the far car. So the combined labels must find both
cars (one from each camera), the wide camera only the near one, and the quality table must say
so: combined labels beat wide-only, on small objects above all.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rvd import drive as d
from rvd import geometry
from rvd.cli import main
from rvd.dataset import open_dataset
from rvd.errors import DataError
from rvd.frame_selection import select_frames
from rvd.labelling.pipeline import STAGES, LabelSettings, label_drives
from rvd.labelling.quality import label_quality
from rvd.labelling.splits import split_sizes
from rvd.timing import StageTimer
from sensors.rig import RigConfig, build_rig

RIG = build_rig(RigConfig(scale=0.25))  # A 320 x 240, dataset 160 x 64
N_FRAMES = 150
CAM_T = np.arange(N_FRAMES, dtype=np.int64) * 33_333_333 + 4_700_000
SCAN_T = np.arange(110, dtype=np.int64) * 50_000_000 + 18_300_000
NEAR_A = np.array([20.0, 110.0, 80.0, 150.0])  # left of the joint region, 60 x 40 px
FAR_A = np.array([158.0, 118.0, 164.0, 122.0])  # centre, 6 x 4 px: 3 x 2 in the dataset


def _table(cls, **given):
    """A drive table with the given columns; any other column of the schema filled with zeros."""
    n = {"rows": len(given["frame_index"]), "frames": len(given["frames"])}
    cols = {name: given.get(name, np.zeros((n[group], *tail), dtype=dtype))
            for name, (dtype, tail, group) in cls._COLUMNS.items()}
    return cls(**cols)


def _write_drive(path: Path, *, detections: bool = True, truth: bool = True, seed: int = 11) -> Path:
    rng = np.random.default_rng(5 if seed == 11 else seed)
    rendered = select_frames(CAM_T, SCAN_T)
    H_BA = np.linalg.inv(RIG.H_AB)
    far_b = geometry.transfer_boxes(H_BA, FAR_A[None])[0]
    k = rendered.size
    det_a = d.Detections(frames=rendered, frame_index=rendered, boxes_xyxy_px=np.tile(NEAR_A, (k, 1)),
                         p_object=np.full(k, 0.9), class_id=np.ones(k, int), p_class_given_object=np.full(k, 0.95))
    det_b = d.Detections(frames=rendered, frame_index=rendered, boxes_xyxy_px=np.tile(far_b, (k, 1)),
                         p_object=np.full(k, 0.8), class_id=np.ones(k, int), p_class_given_object=np.full(k, 0.9))
    rows = np.repeat(rendered, 2)
    truth_table = _table(d.CameraTruth, frames=rendered, frame_index=rows, actor_id=np.tile([1, 2], k),
                   actor_class=np.zeros(2 * k, int), class_id=np.ones(2 * k, int),
                   boxes_xyxy_px=np.tile(np.stack([NEAR_A, FAR_A]), (k, 1)),
                   visibility=np.ones(2 * k), truncation=np.zeros(2 * k),
                   center_cam_m=np.tile([[-5.0, 0.5, 12.0], [0.0, 0.5, 60.0]], (k, 1)),
                   size_m=np.tile([4.5, 1.8, 1.5], (2 * k, 1)))
    radar = d.RadarScans(t_ns=SCAN_T, scan_index=np.arange(SCAN_T.size), beam=np.ones(SCAN_T.size, int),
                         range_m=np.full(SCAN_T.size, 60.0), azimuth_rad=np.zeros(SCAN_T.size),
                         range_rate_mps=np.full(SCAN_T.size, -5.0), amplitude_db=np.full(SCAN_T.size, 10.0))
    ego_t = np.arange(0, 5_600_000_000, 10_000_000, dtype=np.int64)
    ego = d.EgoMotion(t_ns=ego_t, velocity_mps=np.tile([20.0, 0.0, 0.0], (ego_t.size, 1)),
                      yaw_rate_rad_s=np.zeros(ego_t.size))
    base = np.linspace(0, 255, 320, dtype=np.uint8)[None, :, None].repeat(240, 0).repeat(3, 2)
    with d.DriveWriter(path) as w:
        w.write_meta({"seed": seed, "scenario": {"name": "synthetic"}, "rendering": {"mode": "selected"},
                      "truth": {"actor_classes": ["car"]}})
        w.write_calibration(RIG)
        for cam in ("camera_a", "camera_b"):
            w.write_camera_timestamps(cam, CAM_T)
        for i in rendered:
            w.write_frame("camera_a", int(i), base + rng.integers(0, 3, base.shape, dtype=np.uint8))
        if detections:
            w.write_detections("camera_a", det_a)
            w.write_detections("camera_b", det_b)
        if truth:
            w.write_truth_camera("camera_a", truth_table)
        w.write_radar(radar)
        w.write_egomotion(ego)
    return path


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict]:
    root = tmp_path_factory.mktemp("label")
    drive = _write_drive(root / "drive0")
    timings = StageTimer()
    manifest = label_drives([drive], root / "ds", LabelSettings(), timings=timings)
    assert tuple(timings.seconds) == STAGES and all(s > 0 for s in timings.seconds.values())
    assert sum(timings.shares().values()) == pytest.approx(1.0)
    return drive, root / "ds", manifest


def test_dataset_has_selected_frames_split_in_time_order(labelled):
    _drive, out, manifest = labelled
    expected = select_frames(CAM_T, SCAN_T)
    assert sum(manifest["splits"].values()) == expected.size
    assert manifest["splits"] == split_sizes(expected.size)
    ds = open_dataset(out, verify_checksums=True)
    assert (ds.width_px, ds.height_px) == (160, 64)
    order = [f["frame_index"] for s in ("train", "val", "test") for f in ds.split(s).frames]
    np.testing.assert_array_equal(order, expected)  # time order, train then val then test
    ts = [f["t_ns"] for s in ("train", "val", "test") for f in ds.split(s).frames]
    assert np.all(np.diff(ts) > 0)


def test_labels_come_from_both_cameras(labelled):
    _, out, manifest = labelled
    sp = open_dataset(out).split("train")
    boxes, sources = sp.boxes_xyxy_px(0), sp.sources(0)
    assert sorted(sources) == ["A", "B"]
    near = boxes[sources.index("A")]
    far = boxes[sources.index("B")]
    # crop 56 rows off the top at this scale, then halve
    np.testing.assert_allclose(near, [10, 27, 40, 47], atol=1e-4)
    np.testing.assert_allclose(far, [79, 31, 82, 33], atol=0.05)
    stats = manifest["statistics"]["all"]
    n = sum(manifest["splits"].values())
    assert stats["by_source"] == {"A": n, "B": n}
    assert stats["by_source_and_size"]["B"]["small"] == n  # 3 x 2 px of 160 x 64
    assert stats["by_class"]["vehicle"] == 2 * n


def test_radar_channel_on_far_car(labelled):
    _, out, manifest = labelled
    sp = open_dataset(out).split("test")
    radar = np.asarray(sp.radar[0])
    hit = radar[..., 0] > 0
    assert hit.any()
    _rows, cols = np.nonzero(hit)
    assert abs(cols.mean() + 0.5 - 80) < 1.5  # the radar is on A's axis: u = W / 2
    # measured -5 m/s while driving at 20 m/s: the car moves away from the ground at 15 m/s
    scale = manifest["settings"]["range_rate_scale_per_mps"]
    assert np.all(radar[..., 1][hit] == 127 + round(15 * scale))
    assert np.all(radar[..., 1][~hit] == 127)


def test_truth_written_beside_and_quality_table(labelled):
    _, out, _ = labelled
    ds = open_dataset(out)
    truth = json.loads(ds.truth_path("test").read_text())
    assert len(truth["annotations"]) == 2 * len(truth["images"])
    assert {a["actor_id"] for a in truth["annotations"]} == {1, 2}
    result = label_quality(ds, "all")
    assert result.ap("wide_vs_truth", "vehicle", "all") == pytest.approx(0.5)
    assert result.ap("combined_vs_truth", "vehicle", "all") == pytest.approx(1.0)
    assert result.ap("wide_vs_truth", "vehicle", "small") == pytest.approx(0.0)
    assert result.ap("combined_vs_truth", "vehicle", "small") == pytest.approx(1.0)
    assert result.ap("wide_vs_combined", "vehicle", "all") == pytest.approx(0.5)


def test_cli_label_and_label_quality(labelled, tmp_path, capsys):
    drive, _, _ = labelled
    out = tmp_path / "ds"
    assert main(["label", str(drive), "--out", str(out), "--quiet"]) == 0
    assert main(["label", str(drive), "--out", str(out), "--quiet"]) == 2  # exists: needs --force
    assert "--force" in capsys.readouterr().err
    assert main(["label", str(drive), "--out", str(out), "--force", "--every", "1", "--quiet"]) == 0
    # every=1 asks for frames the drive has no image of (it was rendered at every 5th): they are skipped
    m = open_dataset(out).manifest
    assert sum(m["splits"].values()) == select_frames(CAM_T, SCAN_T).size
    assert m["drives"][0]["selected_frames"] == select_frames(CAM_T, SCAN_T, every=1).size
    assert main(["label-quality", str(out), "--split", "all", "--out", str(tmp_path / "q")]) == 0
    printed = capsys.readouterr().out
    assert "(b) combined detections vs truth" in printed
    report = json.loads((tmp_path / "q" / "label_quality.json").read_text())
    assert report["rows"]["combined_vs_truth"]["ap"]["vehicle"]["all"] == pytest.approx(1.0)
    png = (tmp_path / "q" / "label_quality_vehicle.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_drive_without_detections_fails_clearly(tmp_path):
    drive = _write_drive(tmp_path / "nodet", detections=False)
    with pytest.raises(DataError, match=r"detections/camera_a\.npz: missing"):
        label_drives([drive], tmp_path / "ds")
    assert main(["label", str(drive), "--out", str(tmp_path / "ds2")]) == 1
    assert not (tmp_path / "ds" / "manifest.json").exists()
    assert not (tmp_path / "ds.partial").exists() and not (tmp_path / "ds2.partial").exists()


def test_label_command_writes_no_carriage_returns_into_a_log(labelled, tmp_path):
    """Progress bars are for terminals: with stderr going to a file, nothing but lines reach it."""
    import subprocess
    import sys

    drive, _, _ = labelled
    log = tmp_path / "label.log"
    with log.open("wb") as fh:
        proc = subprocess.run([sys.executable, "-m", "rvd.cli", "label", str(drive), "--out", str(tmp_path / "ds")],
                              stdout=fh, stderr=subprocess.STDOUT, check=False, timeout=120)
    text = log.read_bytes()
    assert proc.returncode == 0, text.decode()
    assert b"\r" not in text
    assert b"wrote " in text and b"time: read " in text  # the summary, and the stage shares of one timer


def test_drive_without_truth_labels_and_quality_says_what_it_can(tmp_path):
    drive = _write_drive(tmp_path / "notruth", truth=False)
    label_drives([drive], tmp_path / "ds")
    ds = open_dataset(tmp_path / "ds")
    assert json.loads(ds.truth_path("train").read_text())["annotations"] == []
    assert len(ds.split("train")) > 0 and len(ds.split("train").boxes_xyxy_px(0)) == 2
    q = label_quality(ds, "all")
    assert q.ap("wide_vs_truth") is None and q.ap("combined_vs_truth") is None
    assert q.ap("wide_vs_combined") == pytest.approx(0.5)
