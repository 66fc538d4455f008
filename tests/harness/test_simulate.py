"""``rvd simulate`` end to end on ci-tiny (real traffic, pyrender cameras, radar, detector, recorder)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from rvd.cli import main
from rvd.drive import VEHICLE, open_drive

SECONDS = "2"


def _simulate(out: Path, *extra: str) -> int:
    return main(["simulate", "ci-tiny", "--out", str(out), "--seconds", SECONDS, "--render-frames", "selected",
                 "--quiet", *extra])


@pytest.fixture(scope="module")
def drive_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "ci-tiny"
    assert _simulate(out) == 0
    return out


def _paired_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    iw = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = iw * ih
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / (area_a[:, None] + area_b[None, :] - inter)


def test_simulate_writes_a_complete_drive(drive_path: Path) -> None:
    drive = open_drive(drive_path)
    drive.verify()
    meta = drive.meta
    assert meta["scenario"]["name"] == "ci-tiny" and meta["scenario"]["duration_s"] == 2.0
    assert meta["rendering"]["mode"] == "selected" and meta["traffic"]["backend"] == "highway-env"
    assert drive.camera_names == ("camera_a", "camera_b")
    cam_t = drive.camera_timestamps_ns("camera_a")
    assert abs(len(cam_t) - 60) <= 1 and drive.radar_scans().n_scans == 40
    rendered = drive.rendered_frames("camera_a")
    assert 2 <= len(rendered) <= 8
    img = drive.frame("camera_b", int(rendered[0]))
    assert img.shape == (480, 640, 3) and img.std() > 5  # a real picture, not a blank
    # Sky at the top is bluer than red (RGB order kept through PNG).
    top = img[:40].reshape(-1, 3).mean(axis=0)
    assert top[2] > top[0]
    truth_a, truth_b = drive.truth_camera("camera_a"), drive.truth_camera("camera_b")
    assert len(truth_a.actor_id) > 0 and len(truth_b.actor_id) > 0
    # Camera B (3.5x focal length) sees the same actors taller.
    common = np.intersect1d(truth_a.actor_id[truth_a.frame_index == rendered[0]],
                            truth_b.actor_id[truth_b.frame_index == rendered[0]])
    assert common.size > 0


def test_detections_follow_the_truth(drive_path: Path) -> None:
    drive = open_drive(drive_path)
    found = n_big = 0
    for cam in ("camera_a", "camera_b"):
        det, truth = drive.detections(cam), drive.truth_camera(cam)
        np.testing.assert_array_equal(det.frames, drive.rendered_frames(cam))
        # Large, fully visible vehicles are found (IoU >= 0.5 with a detection in their frame).
        h = truth.boxes_xyxy_px[:, 3] - truth.boxes_xyxy_px[:, 1]
        big = np.flatnonzero((h > 40) & (truth.visibility > 0.9) & (truth.class_id == VEHICLE))
        n_big += big.size
        for r in big:
            d = det.for_frame(int(truth.frame_index[r]))
            if len(d.boxes_xyxy_px) and _paired_iou(truth.boxes_xyxy_px[r:r + 1].astype(float),
                                                    d.boxes_xyxy_px.astype(float)).max() >= 0.5:
                found += 1
    assert n_big >= 3 and found >= 0.7 * n_big  # P(detect) ~ 0.95 at 40 px, times box noise
    assert len(drive.detections("camera_b").frame_index) > 0


def test_same_scenario_and_seed_give_the_same_drive(drive_path: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    assert _simulate(again) == 0

    def digests(root: Path) -> dict[str, str]:
        return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(root.rglob("*")) if p.is_file()}

    assert digests(again) == digests(drive_path)


def test_existing_drive_is_not_overwritten_without_force(drive_path: Path, capsys: pytest.CaptureFixture) -> None:
    before = (drive_path / "manifest.json").read_bytes()
    assert _simulate(drive_path) == 2
    err = capsys.readouterr().err
    assert "use --force" in err and len(err.strip().splitlines()) == 1
    assert (drive_path / "manifest.json").read_bytes() == before


def test_scenario_errors_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\ndescription = ""\nseed = 1\nduration_s = 5.0\n[traffic]\nbackend = "highway-env"\n'
                   '[detector]\nheight_50_px = -3.0\n')
    assert main(["simulate", str(bad), "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "detector.height_50_px" in err and "bad.toml" in err
    assert main(["simulate", "ci-tiny", "--out", str(tmp_path / "d"), "--seconds", "-1"]) == 2
    assert "--seconds" in capsys.readouterr().err
    assert not (tmp_path / "d").exists() and not (tmp_path / "d.partial").exists()


def test_full_scenarios_render_the_selected_frames_and_all_says_its_cost_first() -> None:
    from harness.commands.simulate import render_cost_line
    from harness.scenario import load_scenario

    for name in ("highway-env", "sumo-highway", "sumo-suburban", "sumo-urban"):
        assert load_scenario(name).recording.render_frames == "selected", name
    # The case: a 4 s highway-env drive at full resolution, every frame: 120 frame sets, 82 s, 518 MB.
    line = render_cost_line(load_scenario("highway-env").with_overrides(seconds=4))
    assert "\n" not in line and line.startswith("render_frames all: 120 frame sets of 2 cameras (1280x960")
    seconds, mb = (float(line.split("about ")[1].split(" s and ")[0]), float(line.split(" s and ")[1].split(" MB")[0]))
    assert 60 < seconds < 110 and 400 < mb < 650
    assert line.endswith('"selected" would render 8')
