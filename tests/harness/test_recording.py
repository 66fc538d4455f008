"""The recorder on ci-tiny's real traffic, radar, clocks and ego-motion, with a cheap stand-in camera
stage (flat boxes, no pyrender) so the pipeline's own behaviour is tested quickly: the drive reads back,
radar truth and targets line up, 'selected' renders only what frame selection keeps, same seed gives
the same bytes, an interrupted run leaves no complete drive and a rerun succeeds."""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness.camera_stage import Shot
from harness.recording import StageTimes, frames_to_render, record_drive
from harness.scenario import RecordingSettings, load_scenario
from rvd import geometry
from rvd.drive import LABEL_CLASS_OF_ACTOR, SOURCE_ACTOR, open_drive
from rvd.errors import UserError
from rvd.frame_selection import select_frames
from sim.state import ACTOR_CLASSES, TrafficRun, WorldState

_UNIT_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (0.0, 1.0)])


class BoxCameras:
    """Paints each actor's projected 3D box as a flat rectangle, far to near; truth from the same boxes."""

    def __init__(self, rig: Any, traffic: TrafficRun, settings: Any, seed: int) -> None:
        self.rig = rig
        self.renders = 0

    def conditions(self) -> dict[str, Any]:
        return {"stand_in": True}

    def close(self) -> None:
        pass

    def render(self, world: WorldState) -> Mapping[str, Shot]:
        self.renders += 1
        T_world_from_ego = geometry.pose_2d(world.ego_pose[0], world.ego_pose[1], world.ego_pose[3])[0]
        out = {}
        for cam in self.rig.cameras:
            w, h = cam.image_size.width_px, cam.image_size.height_px
            T_cam_from_world = cam.T_sensor_from_ego @ geometry.invert_transform(T_world_from_ego)
            n = world.n_actors
            corners_world = []
            for k in range(n):  # a test stand-in: clarity over speed
                T = geometry.pose_2d(world.pose[k, 0], world.pose[k, 1], world.pose[k, 3], world.pose[k, 2])[0]
                corners_world.append(geometry.transform_points(T, _UNIT_CORNERS * world.size_m[k]))
            rgb = np.full((h, w, 3), 90, np.uint8)
            rows: dict[str, list] = {c: [] for c in ("actor_id", "actor_class", "class_id", "boxes_xyxy_px",
                                                      "visibility", "visible_px", "truncation", "center_cam_m",
                                                      "size_m", "yaw_ego_rad", "range_m", "contrast",
                                                      "background_luma", "perceivable")}
            order = []
            for k in range(n):
                pc = geometry.transform_points(T_cam_from_world, corners_world[k])
                if np.any(pc[:, 2] < 1.0):
                    continue
                uv, _ = geometry.project_points(cam.K, pc)
                full = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
                box = np.clip(full, 0, [w, h, w, h])
                if box[2] - box[0] < 1 or box[3] - box[1] < 1:
                    continue
                order.append((float(pc[:, 2].mean()), k, box, full, pc.mean(axis=0)))
            for _depth, k, box, full, centre in sorted(order, key=lambda o: -o[0]):
                x1, y1, x2, y2 = (int(v) for v in np.round(box))
                rgb[y1:y2, x1:x2] = (40 * (world.classes[k] + 1)) % 256
                area_full = (full[2] - full[0]) * (full[3] - full[1])
                rows["actor_id"].append(world.actor_ids[k])
                rows["actor_class"].append(world.classes[k])
                rows["class_id"].append(LABEL_CLASS_OF_ACTOR[ACTOR_CLASSES[world.classes[k]]])
                rows["boxes_xyxy_px"].append(box)
                rows["visibility"].append(1.0)
                rows["visible_px"].append(int((x2 - x1) * (y2 - y1)))
                rows["truncation"].append(1.0 - (box[2] - box[0]) * (box[3] - box[1]) / area_full)
                rows["center_cam_m"].append(centre + np.array([0, -world.size_m[k, 2] / 2, 0]))
                rows["size_m"].append(world.size_m[k])
                rows["yaw_ego_rad"].append(world.pose[k, 3] - world.ego_pose[3])
                rows["range_m"].append(float(np.linalg.norm(centre)))
                contrast = abs(float(rgb[y1, x1, 0]) - 90.0) / 90.0  # the flat box against the flat background
                rows["contrast"].append(contrast)
                rows["background_luma"].append(90.0 / 255.0)
                rows["perceivable"].append(contrast >= 0.05 and box[3] - box[1] >= 2.0)
            truth = {key: np.array(v) for key, v in rows.items()}
            out[cam.name] = Shot(rgb=rgb, truth=truth, clutter_boxes_xyxy_px=np.zeros((0, 4)))
        return out


SECONDS = 2.0


@pytest.fixture(scope="module")
def scenario() -> Any:
    s = load_scenario("ci-tiny").with_overrides(seconds=SECONDS)
    return dataclasses.replace(s, rig=dataclasses.replace(s.rig, scale=0.25),
                               recording=RecordingSettings(render_frames="selected", selection_every=1))


@pytest.fixture(scope="module")
def recorded(scenario: Any, tmp_path_factory: pytest.TempPathFactory) -> Path:
    times = StageTimes()
    out = record_drive(scenario, tmp_path_factory.mktemp("rec") / "drive", camera_factory=BoxCameras, times=times)
    assert times.frame_sets > 0 and times.radar_scans == 40 and set(times.seconds) >= {"traffic", "radar"}
    return out


def test_recorded_drive_reads_back_consistently(recorded: Path, scenario: Any) -> None:
    drive = open_drive(recorded)
    assert drive.meta["seed"] == scenario.seed and drive.meta["rendering"]["mode"] == "selected"
    assert drive.meta["scenario"]["name"] == "ci-tiny"
    cam_t = drive.camera_timestamps_ns("camera_a")
    scans = drive.radar_scans()
    assert abs(len(cam_t) - 30 * SECONDS) <= 1 and scans.n_scans == 40
    # Rendered frames are exactly those frame selection keeps; each has a PNG, truth and detections.
    want = select_frames(cam_t, scans.t_ns, max_offset_ns=10_000_000, every=1)
    np.testing.assert_array_equal(drive.rendered_frames("camera_b"), want)
    assert 0 < len(want) < len(cam_t)
    np.testing.assert_array_equal(drive.detections("camera_a").frames, want)
    np.testing.assert_array_equal(drive.truth_camera("camera_b").frames, want)
    img = drive.frame("camera_a", int(want[0]))
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    # Radar truth lines up with the targets, and actor targets name actors of the run.
    truth = drive.truth_radar()
    assert len(truth.source) == scans.n_targets > 0
    actor_ids = set(drive.truth_camera("camera_a").actor_id.tolist())
    from_actor = truth.source_actor_id[truth.source == SOURCE_ACTOR]
    assert from_actor.size > 0 and set(from_actor.tolist()) & actor_ids
    # Ego-motion at every camera frame, close to the true speed; true poses at traffic ticks.
    ego = drive.egomotion()
    np.testing.assert_array_equal(ego.t_ns, cam_t)
    poses = drive.truth_ego_poses()
    assert len(poses.t_ns) == round(SECONDS / 0.1) + 1
    true_speed = np.linalg.norm(poses.velocity_mps, axis=1).mean()
    assert abs(np.linalg.norm(ego.velocity_mps, axis=1).mean() - true_speed) < 1.0
    assert drive.meta["rendering"]["conditions"] == {"stand_in": True}


def test_same_scenario_and_seed_give_identical_bytes(recorded: Path, scenario: Any, tmp_path: Path) -> None:
    again = record_drive(scenario, tmp_path / "again", camera_factory=BoxCameras)

    def digests(root: Path) -> dict[str, str]:
        return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(root.rglob("*")) if p.is_file()}

    assert digests(recorded) == digests(again)
    other = record_drive(dataclasses.replace(scenario, seed=scenario.seed + 1), tmp_path / "other",
                         camera_factory=BoxCameras)
    assert digests(other)["radar/scans.npz"] != digests(recorded)["radar/scans.npz"]


def test_interrupted_run_leaves_no_drive_and_a_rerun_succeeds(scenario: Any, tmp_path: Path) -> None:
    out = tmp_path / "drive"

    def interrupt(done: int, total: int) -> None:
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        record_drive(scenario, out, camera_factory=BoxCameras, on_frame=interrupt)
    assert not out.exists() and not (tmp_path / "drive.partial").exists()
    record_drive(scenario, out, camera_factory=BoxCameras)
    assert open_drive(out).meta["seed"] == scenario.seed
    with pytest.raises(UserError, match="use --force"):
        record_drive(scenario, out, camera_factory=BoxCameras)
    record_drive(scenario, out, camera_factory=BoxCameras, force=True)
    open_drive(out).verify()


def test_frames_to_render_modes() -> None:
    cam = np.arange(90) * 33_333_333
    radar = np.arange(60) * 50_000_000 + 3_000_000
    np.testing.assert_array_equal(frames_to_render(cam, radar, RecordingSettings()), np.arange(90))
    sel = frames_to_render(cam, radar, RecordingSettings(render_frames="selected"))
    np.testing.assert_array_equal(sel, select_frames(cam, radar))
    assert 0 < len(sel) < 15
    with pytest.raises(ValueError, match="selection_every"):
        RecordingSettings(selection_every=0)
