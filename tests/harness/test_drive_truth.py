"""A recorded drive's truth against itself and against the world it came from (real traffic, pyrender
cameras, radar, detector on ci-tiny at a quarter of the paper's resolution):

* the duration does not change the world: a 2 s drive is exactly the first 2 s of a 4 s drive of the same
  scenario, seed and horizon (traffic, static world, radar scans and their truth, frames, camera truth,
  detections, ego-motion);
* ``render_frames = "selected"`` and ``"all"`` give the same frames, truth, detections and labels on the
  frames both render;
* the truth is complete and consistent: every actor at every tick, the static world with its RCS; a
  camera's 3-D box of an actor is that actor's pose; a radar target's noise-free values are its source's
  geometry.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harness.recording import record_drive
from harness.scenario import RecordingSettings, Scenario, load_scenario
from rvd import drive as rd
from rvd import geometry
from rvd.labelling.pipeline import LabelSettings, label_drives
from sim.state import hermite, wrap_angle


def _scenario(seconds: float, mode: str = "selected") -> Scenario:
    base = load_scenario("ci-tiny")  # its horizon: the file's duration_s, 20 s
    s = base.with_overrides(seconds=seconds)
    return dataclasses.replace(s, rig=dataclasses.replace(s.rig, scale=0.25),
                               recording=RecordingSettings(render_frames=mode))  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> dict[str, rd.Drive]:
    root = tmp_path_factory.mktemp("truth")
    out = {}
    for key, seconds, mode in (("short", 2.0, "selected"), ("long", 4.0, "selected"), ("all", 4.0, "all")):
        out[key] = rd.open_drive(record_drive(_scenario(seconds, mode), root / key))
    return out


def _prefix(a: np.ndarray, b: np.ndarray) -> None:
    """``a`` equals the first rows of ``b``, bit for bit."""
    assert a.shape[0] <= b.shape[0]
    assert a.tobytes() == b[: a.shape[0]].tobytes()


def test_a_shorter_drive_is_the_first_part_of_a_longer_one(drives: dict[str, rd.Drive]) -> None:
    short, long = drives["short"], drives["long"]
    assert short.meta["traffic"]["horizon_s"] == long.meta["traffic"]["horizon_s"] == 20.0
    # Traffic: every actor row of the short drive's ticks.
    a, b = short.truth_actors(), long.truth_actors()
    _prefix(a.t_ns, b.t_ns)
    rows_b = b.tick_index < a.t_ns.shape[0]
    ids_a, ids_b = a.actor_id[a.actor_index], b.actor_id[b.actor_index[rows_b]]
    np.testing.assert_array_equal(ids_a, ids_b)
    for name in ("pose", "velocity_mps"):
        assert getattr(a, name).tobytes() == getattr(b, name)[rows_b].tobytes()
    # Yaw rates are central differences: the last tick of the short run has no successor, so skip it.
    inner = a.tick_index < a.t_ns.shape[0] - 1
    np.testing.assert_array_equal(a.yaw_rate_rad_s[inner], b.yaw_rate_rad_s[rows_b][inner])
    assert short.truth_static_world() == long.truth_static_world()
    _prefix(short.truth_ego_poses().pose[:-1], long.truth_ego_poses().pose)
    # Radar: the short drive's scans and their truth are the long drive's first scans.
    sa, sb = short.radar_scans(), long.radar_scans()
    _prefix(sa.t_ns, sb.t_ns)
    n = sa.n_targets
    assert n > 0 and np.all(sb.scan_index[:n] < sa.n_scans) and np.all(sb.scan_index[n:] >= sa.n_scans)
    for name in ("scan_index", "beam", "range_m", "azimuth_rad", "range_rate_mps", "amplitude_db"):
        _prefix(getattr(sa, name), getattr(sb, name))
    ta, tb = short.truth_radar(), long.truth_radar()
    for name in ("source", "source_actor_id", "source_object", "true_range_m", "true_range_rate_mps"):
        _prefix(getattr(ta, name), getattr(tb, name))
    # Cameras: timestamps, the frames rendered, their pixels, truth and detections; ego-motion.
    for cam in short.camera_names:
        _prefix(short.camera_timestamps_ns(cam), long.camera_timestamps_ns(cam))
        _prefix(short.rendered_frames(cam), long.rendered_frames(cam))
        for i in short.rendered_frames(cam):
            assert short.frame(cam, int(i)).tobytes() == long.frame(cam, int(i)).tobytes()
            for key, value in short.truth_camera(cam).for_frame(int(i)).items():
                assert value.tobytes() == long.truth_camera(cam).for_frame(int(i))[key].tobytes(), key
            for x, y in zip(short.detections(cam).for_frame(int(i)), long.detections(cam).for_frame(int(i)),
                            strict=True):
                assert x.tobytes() == y.tobytes()
    _prefix(short.egomotion().velocity_mps, long.egomotion().velocity_mps)


def test_selected_and_all_agree_on_the_frames_both_render(drives: dict[str, rd.Drive], tmp_path: Path) -> None:
    sel, every = drives["long"], drives["all"]
    for cam in sel.camera_names:
        frames = sel.rendered_frames(cam)
        assert set(frames.tolist()) < set(every.rendered_frames(cam).tolist())
        for i in frames:
            assert sel.frame(cam, int(i)).tobytes() == every.frame(cam, int(i)).tobytes()
            for x, y in zip(sel.detections(cam).for_frame(int(i)), every.detections(cam).for_frame(int(i)),
                            strict=True):
                assert x.tobytes() == y.tobytes()
    # Labelling keeps the same frames of either drive and gives the same labels.
    labels = {}
    for key, drive in (("selected", sel), ("all", every)):
        label_drives([drive.path], tmp_path / key, LabelSettings())
        labels[key] = {p.name: json.loads(p.read_text()) for p in sorted((tmp_path / key).rglob("*.json"))
                       if p.name != "manifest.json"}
    assert labels["selected"] and labels["selected"] == labels["all"]


def _interp_pose(track: dict[str, np.ndarray], t_ns: int) -> np.ndarray:
    """The pose at ``t_ns`` from the drive's truth alone, by the rule of docs/drive-format.md ("Between
    ticks"): the cubic Hermite curve through the two ticks' poses with their ``tangent_mps`` and yaw rates."""
    t = track["t_ns"]
    i = int(np.clip(np.searchsorted(t, t_ns, side="right") - 1, 0, len(t) - 2))
    h = (t[i + 1] - t[i]) / 1e9
    alpha = (t_ns - t[i]) / (t[i + 1] - t[i])
    p0, p1 = track["pose"][i], track["pose"][i + 1]
    xyz, _ = hermite(p0[:3], track["tangent_mps"][i], p1[:3], track["tangent_mps"][i + 1], alpha, h)
    dyaw, _ = hermite(np.zeros(()), track["yaw_rate_rad_s"][i], wrap_angle(p1[3] - p0[3]),
                      track["yaw_rate_rad_s"][i + 1], alpha, h)
    return np.append(xyz, wrap_angle(p0[3] + dyaw))


def test_the_truth_holds_every_actor_and_the_cameras_boxes_are_their_poses(drives: dict[str, rd.Drive]) -> None:
    drive = drives["long"]
    actors, poses, world = drive.truth_actors(), drive.truth_ego_poses(), drive.truth_static_world()
    assert actors.t_ns.tolist() == poses.t_ns.tolist()
    # Every actor of the world (ci-tiny: 25 on the road), not only those a camera sees.
    assert actors.actor_id.size == drive.meta["traffic"]["n_actors"] == 25
    assert actors.pose.shape[0] == 25 * actors.t_ns.size
    seen = set(drive.truth_camera("camera_a").actor_id.tolist())
    assert 0 < len(seen) < 25
    # The static world: roadside objects with their RCS, the road and markings.
    assert world.n_objects > 0 and np.all(np.isfinite(world.rcs_dbsm))
    assert len(world.polygons("road")) >= 1 and len(world.markings()) >= 2
    kinds = drive.meta["truth"]["roadside_kinds"]
    rail = world.kind == kinds.index("guard_rail")
    assert rail.any() and np.ptp(world.rcs_dbsm[rail]) < 20.0
    # A camera's 3-D box of an actor is where the actor's truth track puts it at the frame's time.
    cam = drive.rig.camera("camera_a")
    cam_t = drive.camera_timestamps_ns("camera_a")
    truth = drive.truth_camera("camera_a")
    ego_track = {"t_ns": poses.t_ns, "pose": poses.pose, "tangent_mps": poses.tangent_mps,
                 "yaw_rate_rad_s": poses.yaw_rate_rad_s}
    checked = 0
    for row in range(truth.actor_id.size):
        t_ns = int(cam_t[truth.frame_index[row]])
        pose = _interp_pose(actors.track(int(truth.actor_id[row])), t_ns)
        ego = _interp_pose(ego_track, t_ns)
        T_world_from_ego = geometry.pose_2d(ego[0], ego[1], ego[3], ego[2])[0]
        T_cam_from_world = cam.T_sensor_from_ego @ geometry.invert_transform(T_world_from_ego)
        j = int(np.searchsorted(actors.actor_id, truth.actor_id[row]))
        centre_world = pose[:3] + np.array([0.0, 0.0, actors.size_m[j, 2] / 2])
        centre_cam = geometry.transform_points(T_cam_from_world, centre_world[None])[0]
        np.testing.assert_allclose(truth.center_cam_m[row], centre_cam, atol=1e-6)
        np.testing.assert_allclose(truth.size_m[row], actors.size_m[j], atol=1e-9)
        checked += 1
    assert checked > 0
    # The perceivable flag is there, and a near, large, fully visible car in daylight is perceivable.
    big = (truth.boxes_xyxy_px[:, 3] - truth.boxes_xyxy_px[:, 1] > 20) & (truth.visibility > 0.9)
    assert big.any() and truth.perceivable[big].all() and truth.contrast.dtype == np.float32


def test_radar_targets_noise_free_values_are_their_sources_geometry(drives: dict[str, rd.Drive]) -> None:
    drive = drives["long"]
    scans, truth, actors = drive.radar_scans(), drive.truth_radar(), drive.truth_actors()
    poses = drive.truth_ego_poses()
    ego_track = {"t_ns": poses.t_ns, "pose": poses.pose, "tangent_mps": poses.tangent_mps,
                 "yaw_rate_rad_s": poses.yaw_rate_rad_s}
    T_ego_from_radar = drive.rig.radar.T_ego_from_sensor_array
    actor_rows = np.flatnonzero(truth.source == rd.SOURCE_ACTOR)
    assert actor_rows.size > 10
    for row in actor_rows:
        t_ns = int(scans.t_ns[scans.scan_index[row]])
        track = actors.track(int(truth.source_actor_id[row]))
        pose = _interp_pose(track, t_ns)
        ego = _interp_pose(ego_track, t_ns)
        T_world_from_radar = geometry.pose_2d(ego[0], ego[1], ego[3], ego[2])[0] @ T_ego_from_radar
        centre = geometry.transform_points(geometry.invert_transform(T_world_from_radar), pose[None, :3])[0]
        j = int(np.searchsorted(actors.actor_id, truth.source_actor_id[row]))
        half_diagonal = 0.5 * float(np.hypot(actors.size_m[j, 0], actors.size_m[j, 1]))
        # The reflection is the box's nearest point, at most half a diagonal (and the height) from the centre.
        assert abs(truth.true_range_m[row] - np.linalg.norm(centre[:2])) <= half_diagonal + 1.0
    # Reported minus noise-free is the noise (and any merging): small for targets that merged nothing.
    alone = np.setdiff1d(np.flatnonzero(truth.source != rd.SOURCE_FALSE_ALARM), truth.merged_row)
    err_r = scans.range_m[alone] - truth.true_range_m[alone]
    err_rr = scans.range_rate_mps[alone] - truth.true_range_rate_mps[alone]
    settings: dict[str, Any] = drive.meta["sensors"]["radar"]["settings"]
    assert np.std(err_r) == pytest.approx(settings["range_noise_m"], rel=0.3)
    assert np.std(err_rr) == pytest.approx(settings["range_rate_noise_mps"], rel=0.3)
    # Merged returns point at reported targets; clutter names a static object.
    if truth.merged_row.size:
        assert truth.merged_row.max() < scans.n_targets
    clutter = truth.source == rd.SOURCE_CLUTTER
    assert clutter.any() and truth.source_object[clutter].max() < drive.truth_static_world().n_objects
