"""``rvd export`` (MCAP, KITTI) and ``rvd show`` (video, PNG) on one small ci-tiny drive and its dataset.

Everything exported is read back with the tools people use (the ``mcap`` reader and Foxglove's protobuf
schemas, OpenCV for the video) and compared with the drive, the dataset and the truth.
"""

from __future__ import annotations

import json
import shutil
from collections import defaultdict
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from harness.export.drawing import COLOURS, box_outline_pixels
from harness.export.kitti import CLASS_OF_KITTI_TYPE, DONT_CARE, KITTI_TYPE_OF_ACTOR, occlusion_level
from harness.export.poses import matrix_from_quaternion
from harness.export.video import playback_fps, write_preview
from rvd.atomic import is_temporary, read_json
from rvd.boxes import xywh_to_xyxy
from rvd.cli import main
from rvd.dataset import SPLITS, open_dataset
from rvd.drive import open_drive, png_rgb

FOXGLOVE_SCHEMAS = {"foxglove.CompressedImage", "foxglove.CameraCalibration", "foxglove.ImageAnnotations",
                    "foxglove.PointCloud", "foxglove.SceneUpdate", "foxglove.FrameTransforms",
                    "foxglove.PoseInFrame", "foxglove.Odometry"}
NUMPY_OF_FIELD = {1: "u1", 2: "i1", 3: "<u2", 4: "<i2", 5: "<u4", 6: "<i4", 7: "<f4", 8: "<f8"}


# ------------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A 2 s ci-tiny drive (selected frames), its dataset, a run 'evaluated' on it, and the full MCAP export."""
    root = tmp_path_factory.mktemp("export")
    drive, dataset = root / "drive", root / "dataset"
    assert main(["simulate", "ci-tiny", "--out", str(drive), "--seconds", "2", "--quiet"]) == 0
    assert main(["label", str(drive), "--out", str(dataset), "--quiet"]) == 0
    run = _fake_run(root / "run", dataset)
    mcap = root / "drive.mcap"
    assert main(["export", str(drive), "--format", "mcap", "--out", str(mcap), "--dataset", str(dataset),
                 "--run", str(run), "--quiet"]) == 0
    return {"root": root, "drive": drive, "dataset": dataset, "run": run, "mcap": mcap}


def _fake_run(run: Path, dataset: Path) -> Path:
    """A run folder holding what ``rvd evaluate`` leaves of a model: its test-split detections (each truth box
    moved by 0.5 px at score 0.9, and one at score 0.2 that is below the drawn threshold)."""
    from rvd.evaluation.run_scoring import eval_dir  # loads torch: only this fixture needs it

    ds = open_dataset(dataset)
    truth = read_json(ds.truth_path("test"))
    results = [{"image_id": a["image_id"], "category_id": a["category_id"],
                "bbox": [a["bbox"][0] + 0.5, a["bbox"][1] + 0.5, a["bbox"][2], a["bbox"][3]], "score": 0.9}
               for a in truth["annotations"]]
    results.append({**results[0], "bbox": [1.0, 1.0, 5.0, 5.0], "score": 0.2})
    out = eval_dir(run, dataset) / "test" / "detections.json"
    out.parent.mkdir(parents=True)
    out.write_text(json.dumps(results))
    return run


def _read(path: Path) -> list[tuple[str, int, str, Any]]:
    """Every message of an MCAP file, decoded: (topic, log time, schema name, message), in log-time order."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(ch.topic, msg.log_time, schema.name, dec)
                for schema, ch, msg, dec in reader.iter_decoded_messages(log_time_order=True)]


@pytest.fixture(scope="module")
def messages(work: dict[str, Path]) -> list[tuple[str, int, str, Any]]:
    return _read(work["mcap"])


def _by_topic(messages: list[tuple[str, int, str, Any]]) -> dict[str, list[tuple[int, Any]]]:
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    for topic, t, _, msg in messages:
        out[topic].append((t, msg))
    return out


def _boxes(annotations: Any) -> np.ndarray:
    return np.array([[p.points[0].x, p.points[0].y, p.points[2].x, p.points[2].y] for p in annotations.points],
                    dtype=np.float64).reshape(-1, 4)


def _matrix(translation: Any, rotation: Any) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = matrix_from_quaternion([rotation.x, rotation.y, rotation.z, rotation.w])
    T[:3, 3] = [translation.x, translation.y, translation.z]
    return T


# ------------------------------------------------------------------------------------------- MCAP


def test_mcap_holds_every_sample_of_the_drive_on_foxglove_schemas(work: dict[str, Path], messages: list) -> None:
    drive = open_drive(work["drive"])
    by_topic = _by_topic(messages)
    schemas = {topic: name for topic, _, name, _ in messages}
    assert set(schemas.values()) == FOXGLOVE_SCHEMAS
    rendered = {c: drive.rendered_frames(c) for c in drive.camera_names}
    for cam in drive.camera_names:
        for topic in (f"/{cam}/image", f"/{cam}/calibration", f"/{cam}/annotations/truth",
                      f"/{cam}/annotations/detections"):
            assert len(by_topic[topic]) == rendered[cam].size, topic
    for kind in ("labels", "model"):  # A's, every image (empty where the dataset or run did not look)
        assert len(by_topic[f"/camera_a/annotations/{kind}"]) == rendered["camera_a"].size
    assert "/camera_b/annotations/labels" not in by_topic
    scans, ego, poses = drive.radar_scans(), drive.egomotion(), drive.truth_ego_poses()
    assert len(by_topic["/radar/points"]) == scans.n_scans == 40
    assert len(by_topic["/ego_motion/estimate"]) == len(by_topic["/ego_motion/truth"]) == ego.t_ns.size
    image_times = np.unique(np.concatenate([drive.camera_timestamps_ns(c)[rendered[c]] for c in rendered]))
    truth_times = np.union1d(poses.t_ns, image_times)
    for topic in ("/tf", "/truth/ego_pose", "/truth/actors"):
        assert [t for t, _ in by_topic[topic]] == truth_times.tolist(), topic
    assert len(by_topic["/truth/static_world"]) == 1
    # Log times are the drive's clock: its first sample (the first traffic tick) to its last.
    everything = np.concatenate([poses.t_ns, image_times, scans.t_ns, ego.t_ns])
    times = [t for _, t, _, _ in messages]
    assert times == sorted(times)
    assert times[0] == everything.min() == 0 and times[-1] == everything.max() == drive.meta["duration_ns"]
    assert [t for t, _ in by_topic["/radar/points"]] == scans.t_ns.tolist()
    a_times = drive.camera_timestamps_ns("camera_a")[rendered["camera_a"]]
    assert [t for t, _ in by_topic["/camera_a/image"]] == a_times.tolist()
    assert all(m.timestamp.ToNanoseconds() == t for t, m in by_topic["/camera_a/image"])


def test_mcap_images_are_the_recorded_pngs_and_calibrations_the_rig(work: dict[str, Path], messages: list) -> None:
    drive = open_drive(work["drive"])
    by_topic = _by_topic(messages)
    for cam in drive.camera_names:
        frames = drive.rendered_frames(cam)
        for (_, image), i in zip(by_topic[f"/{cam}/image"], frames, strict=True):
            assert image.format == "png" and image.frame_id == cam
            assert image.data == drive.frame_png(cam, int(i))
        _, image = by_topic[f"/{cam}/image"][0]
        np.testing.assert_array_equal(png_rgb(image.data), drive.frame(cam, int(frames[0])))
        _, calib = by_topic[f"/{cam}/calibration"][0]
        c = drive.rig.camera(cam)
        np.testing.assert_array_equal(np.reshape(calib.K, (3, 3)), c.K)
        assert (calib.width, calib.height) == (c.image_size.width_px, c.image_size.height_px)
        np.testing.assert_array_equal(np.reshape(calib.P, (3, 4))[:, :3], c.K)


def test_mcap_radar_points_carry_the_scans_fields_and_their_truth(work: dict[str, Path], messages: list) -> None:
    drive = open_drive(work["drive"])
    scans, truth = drive.radar_scans(), drive.truth_radar()
    clouds = _by_topic(messages)["/radar/points"]
    s = int(np.argmax(np.bincount(scans.scan_index)))  # the scan with the most targets
    _, cloud = clouds[s]
    assert cloud.frame_id == drive.rig.radar.name
    dtype = np.dtype({"names": [f.name for f in cloud.fields],
                      "formats": [NUMPY_OF_FIELD[f.type] for f in cloud.fields],
                      "offsets": [f.offset for f in cloud.fields], "itemsize": cloud.point_stride})
    points = np.frombuffer(cloud.data, dtype=dtype)
    rows = scans.rows_of_scan(s)
    assert points.size == rows.stop - rows.start > 10
    for name in ("range_m", "azimuth_rad", "range_rate_mps", "amplitude_db", "beam"):
        np.testing.assert_array_equal(points[name], getattr(scans, name)[rows], err_msg=name)
    np.testing.assert_array_equal(points["source"], truth.source[rows])
    np.testing.assert_array_equal(points["source_actor_id"], truth.source_actor_id[rows])
    r, az = scans.range_m[rows].astype(float), scans.azimuth_rad[rows].astype(float)
    np.testing.assert_allclose(points["x"], r * np.cos(az), rtol=1e-6)
    np.testing.assert_allclose(points["y"], r * np.sin(az), rtol=1e-6, atol=1e-5)
    assert np.all(points["z"] == 0)
    # Stationary clutter reads about 0 m/s once the ego's motion is taken out (the radar reports -25 m/s).
    clutter = points["source"] == 1
    assert clutter.sum() >= 3
    assert np.median(np.abs(points["range_rate_compensated_mps"][clutter])) < 1.0
    assert np.median(points["range_rate_mps"][clutter]) < -15


def test_mcap_transforms_and_boxes_put_the_actors_where_the_cameras_saw_them(work: dict[str, Path],
                                                                           messages: list) -> None:
    drive = open_drive(work["drive"])
    by_topic = _by_topic(messages)
    tf = {t: {m.child_frame_id: (m.parent_frame_id, _matrix(m.translation, m.rotation)) for m in msg.transforms}
          for t, msg in by_topic["/tf"]}
    scenes = dict(by_topic["/truth/actors"])
    rig = drive.rig
    checked = 0
    for cam in drive.camera_names:
        truth = drive.truth_camera(cam)
        times = drive.camera_timestamps_ns(cam)
        for i in drive.rendered_frames(cam).tolist():
            chain = tf[int(times[i])]  # every transform from the camera to the world, at the image's very time
            assert chain["ego"][0] == "world" and chain[cam][0] == "ego" and chain[rig.radar.name][0] == "ego"
            np.testing.assert_allclose(chain[cam][1], rig.camera(cam).T_ego_from_sensor_array, atol=1e-12)
            T_cam_from_world = np.linalg.inv(chain["ego"][1] @ chain[cam][1])
            cubes = {e.id: e.cubes[0] for e in scenes[int(times[i])].entities}
            r = truth.rows_of_frame(i)
            for actor, centre in zip(truth.actor_id[r], truth.center_cam_m[r], strict=True):
                if actor < 0:  # a parked vehicle: the static world's
                    continue
                p = cubes[f"actor {actor}"].pose.position
                got = T_cam_from_world @ [p.x, p.y, p.z, 1.0]
                np.testing.assert_allclose(got[:3], centre, atol=1e-6)
                checked += 1
    assert checked >= 20
    # At a traffic tick a box is the truth's own pose, and the ego pose is the truth's.
    actors, poses = drive.truth_actors(), drive.truth_ego_poses()
    k = 7
    at = actors.at_tick(k)
    cubes = {e.id: e.cubes[0] for e in scenes[int(actors.t_ns[k])].entities}
    for actor, pose, size in zip(at["actor_id"], at["pose"], at["size_m"], strict=True):
        cube = cubes[f"actor {actor}"]
        p, q = cube.pose.position, cube.pose.orientation
        np.testing.assert_allclose([p.x, p.y, p.z], pose[:3] + np.array([0, 0, size[2] / 2]), atol=1e-9)
        assert abs(np.angle(np.exp(1j * (2 * np.arctan2(q.z, q.w) - pose[3])))) < 1e-9
        np.testing.assert_allclose([cube.size.x, cube.size.y, cube.size.z], size)
    ego_pose = dict(by_topic["/truth/ego_pose"])[int(poses.t_ns[k])].pose
    np.testing.assert_allclose([ego_pose.position.x, ego_pose.position.y], poses.pose[k, :2], atol=1e-9)


def test_mcap_annotations_are_the_truth_the_detector_the_labels_and_the_model(work: dict[str, Path],
                                                                            messages: list) -> None:
    drive = open_drive(work["drive"])
    ds = open_dataset(work["dataset"])
    by_topic = _by_topic(messages)
    frames = drive.rendered_frames("camera_a")
    for topic, kind in (("/camera_a/annotations/truth", "truth"), ("/camera_a/annotations/detections", "det")):
        for (_, ann), i in zip(by_topic[topic], frames, strict=True):
            want = (drive.truth_camera("camera_a").for_frame(int(i))["boxes_xyxy_px"] if kind == "truth"
                    else drive.detections("camera_a").for_frame(int(i)).boxes_xyxy_px)
            np.testing.assert_array_equal(_boxes(ann), want.astype(np.float64))
    # The dataset's labels and the model's detections, taken back from dataset pixels into A's.
    f, top = ds.settings["downscale_factor"], ds.settings["crop_rows_px"][0]
    image_of_frame = {r["frame_index"]: (s, r["image_id"]) for s in SPLITS
                      for r in read_json(ds.path / s / "frames.json")}
    run_results = read_json(next(work["run"].glob("eval/*/test/detections.json")))
    covered = {"labels": 0, "model": 0}
    for kind in ("labels", "model"):
        for (_, ann), i in zip(by_topic[f"/camera_a/annotations/{kind}"], frames, strict=True):
            meta = {m.key: m.value for m in ann.metadata}
            split, image_id = image_of_frame.get(int(i), (None, None))
            in_scope = split is not None and (kind == "labels" or split == "test")
            assert meta["covered"] == str(in_scope).lower()
            if not in_scope:
                assert len(ann.points) == 0
                continue
            covered[kind] += 1
            items = (read_json(ds.labels_path(split))["annotations"] if kind == "labels"
                     else [r for r in run_results if r["score"] >= 0.5])
            want = xywh_to_xyxy([a["bbox"] for a in items if a["image_id"] == image_id]) * f
            want[:, [1, 3]] += top
            np.testing.assert_allclose(_boxes(ann), want, atol=1e-9)
    assert covered["labels"] == sum(ds.manifest["splits"].values())
    assert covered["model"] == ds.manifest["splits"]["test"] >= 1


def test_mcap_topics_and_time_range_are_chosen(work: dict[str, Path]) -> None:
    drive = open_drive(work["drive"])
    out = work["root"] / "part.mcap"
    assert main(["export", str(work["drive"]), "--format", "mcap", "--out", str(out), "--topics",
                 "/camera_a/image,/radar/*", "--from", "0.5", "--to", "1.5", "--compression", "none", "--quiet"]) == 0
    got = _read(out)
    assert {topic for topic, *_ in got} == {"/camera_a/image", "/radar/points"}
    t_cam = drive.camera_timestamps_ns("camera_a")[drive.rendered_frames("camera_a")]
    t_scan = drive.radar_scans().t_ns
    inside = [(t >= 500_000_000) & (t <= 1_500_000_000) for t in (t_cam, t_scan)]
    assert sum(topic == "/camera_a/image" for topic, *_ in got) == inside[0].sum() >= 1
    assert sum(topic == "/radar/points" for topic, *_ in got) == inside[1].sum() == 20
    assert all(500_000_000 <= t <= 1_500_000_000 for _, t, _, _ in got)


# ------------------------------------------------------------------------------------------- video


def test_show_writes_a_video_of_every_rendered_frame_with_the_boxes_drawn(work: dict[str, Path]) -> None:
    drive = open_drive(work["drive"])
    video, png = work["root"] / "drive.mp4", work["root"] / "first.png"
    frames = drive.rendered_frames("camera_a")
    assert main(["show", str(work["drive"]), "--out", str(video), "--quiet"]) == 0
    assert main(["show", str(work["drive"]), "--frame", str(frames[0]), "--out", str(png), "--quiet"]) == 0
    cap = cv2.VideoCapture(str(video))
    decoded = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        decoded.append(bgr[..., ::-1])
    fps = cap.get(cv2.CAP_PROP_FPS)
    cap.release()
    assert len(decoded) == frames.size == 4
    assert decoded[0].shape == (480, 640 + 640, 3)  # A and B side by side, ci-tiny's half-resolution rig
    assert fps == pytest.approx(playback_fps(drive)) and playback_fps(drive) == pytest.approx(2.0)
    picture = png_rgb(png.read_bytes())
    assert abs(picture.astype(int) - decoded[0].astype(int)).mean() < 4  # the video is the PNG, lossily coded
    # The largest truth box of A's first frame is outlined in the truth's colour: exactly in the PNG, nearly in the
    # video, and not in the camera's own image.
    truth = drive.truth_camera("camera_a").for_frame(int(frames[0]))["boxes_xyxy_px"]
    box = truth[np.argmax((truth[:, 2] - truth[:, 0]) * (truth[:, 3] - truth[:, 1]))]
    u1, v1, u2, v2 = box_outline_pixels(box)
    assert u2 - u1 >= 10
    rows = np.r_[np.full(u2 - u1 + 1, v1), np.full(u2 - u1 + 1, v2)]
    cols = np.r_[np.arange(u1, u2 + 1), np.arange(u1, u2 + 1)]
    colour = np.array(COLOURS["truth"])
    assert np.all(picture[rows, cols] == colour)
    raw = drive.frame("camera_a", int(frames[0]))[rows, cols].astype(float)
    in_video = decoded[0][rows, cols].astype(float)
    assert np.linalg.norm(in_video.mean(0) - colour) < 0.5 * np.linalg.norm(raw.mean(0) - colour)
    # B's half shows B's truth too.
    b_truth = drive.truth_camera("camera_b").for_frame(int(frames[0]))["boxes_xyxy_px"]
    bu1, bv1, bu2, _ = box_outline_pixels(b_truth[np.argmax(b_truth[:, 2] - b_truth[:, 0])])
    assert np.all(picture[bv1, 640 + bu1:640 + bu2 + 1] == colour)


def test_the_reports_preview_is_a_short_gif_of_the_first_seconds(work: dict[str, Path]) -> None:
    drive = open_drive(work["drive"])
    info = write_preview(drive, work["root"] / "preview.gif", seconds=1.0, max_width_px=640)
    t = drive.camera_timestamps_ns("camera_a")[drive.rendered_frames("camera_a")]
    ok, animation = cv2.imreadanimation(str(info.path))
    assert ok and len(animation.frames) == info.n_frames == int((t <= t[0] + 1_000_000_000).sum()) == 2
    assert animation.frames[0].shape == (240, 640, 3)


# ------------------------------------------------------------------------------------------- KITTI


def _label_rows(path: Path) -> list[list[str]]:
    return [line.split() for line in path.read_text().splitlines()]


def _check_truth_rows(rows: list[list[str]], want: list[dict[str, Any]], width: int, height: int) -> None:
    """One label_2 file against the truth: objects then DontCare, boxes exact within [0, W-1] x [0, H-1]."""
    kinds = [r[0] == DONT_CARE for r in rows]
    assert kinds == sorted(kinds)
    for row, a in zip(rows, want, strict=True):
        x1, y1, x2, y2 = xywh_to_xyxy([a["bbox"]])[0]
        np.testing.assert_array_equal([float(v) for v in row[4:8]], [x1, y1, min(x2, width - 1), min(y2, height - 1)])
        assert 0 <= float(row[4]) <= float(row[6]) <= width - 1 and 0 <= float(row[5]) <= float(row[7]) <= height - 1
        if not a["perceivable"]:
            assert row[0] == DONT_CARE
            continue
        assert row[0] == KITTI_TYPE_OF_ACTOR[a["actor_class"]]
        assert CLASS_OF_KITTI_TYPE[row[0]] == a["category_id"]
        assert float(row[1]) == a["truncation"] and int(row[2]) == occlusion_level(a["visibility"])


def test_kitti_export_parses_back_to_the_datasets_boxes(work: dict[str, Path]) -> None:
    ds = open_dataset(work["dataset"])
    drive = open_drive(work["drive"])
    out_truth, out_auto = work["root"] / "kitti", work["root"] / "kitti-auto"
    assert main(["export", str(work["dataset"]), "--format", "kitti", "--out", str(out_truth), "--quiet"]) == 0
    assert main(["export", str(work["dataset"]), "--format", "kitti", "--out", str(out_auto), "--labels", "auto",
                 "--quiet"]) == 0
    mapping = read_json(out_truth / "rvd_kitti.json")["frames"]
    assert len(mapping) == sum(ds.manifest["splits"].values())
    n_boxes = 0
    for split in SPLITS:
        names = (out_truth / "ImageSets" / f"{split}.txt").read_text().split()
        sp = ds.split(split)
        truth = read_json(ds.truth_path(split))["annotations"]
        labels = read_json(ds.labels_path(split))["annotations"]
        assert len(names) == len(sp)
        for i, name in enumerate(names):
            folder = "testing" if split == "test" else "training"
            image_id = sp.frames[i]["image_id"]
            np.testing.assert_array_equal(png_rgb((out_truth / folder / "image_2" / f"{name}.png").read_bytes()),
                                          sp.rgb[i])
            np.testing.assert_array_equal(np.load(out_truth / folder / "radar_2" / f"{name}.npy"), sp.radar[i])
            want = [a for a in truth if a["image_id"] == image_id]
            # KITTI lists the DontCare regions last (its consumers take the first N rows as the N objects)
            want = [a for a in want if a["perceivable"]] + [a for a in want if not a["perceivable"]]
            rows = _label_rows(out_truth / folder / "label_2" / f"{name}.txt")
            assert len(rows) == len(want)
            _check_truth_rows(rows, want, ds.width_px, ds.height_px)
            n_boxes += len(rows)
            auto = [a for a in labels if a["image_id"] == image_id]
            rows = _label_rows(out_auto / folder / "label_2" / f"{name}.txt")
            assert [CLASS_OF_KITTI_TYPE[r[0]] for r in rows] == [a["category_id"] for a in auto]
            want_auto = xywh_to_xyxy([a["bbox"] for a in auto]).reshape(-1, 4)
            want_auto[:, 2] = np.minimum(want_auto[:, 2], ds.width_px - 1)
            want_auto[:, 3] = np.minimum(want_auto[:, 3], ds.height_px - 1)
            np.testing.assert_array_equal(np.array([[float(v) for v in r[4:8]] for r in rows]).reshape(-1, 4),
                                          want_auto)
            assert [float(r[15]) for r in rows] == [a["score"] for a in auto]
            assert all(r[1] == "-1.0" and r[2] == "3" for r in rows)
    assert n_boxes >= 10
    # calib's P2 takes a truth box's 3-D centre (KITTI's bottom centre lifted by half its height) into its 2-D box.
    first = mapping[0]
    calib = {line.split(":")[0]: np.array(line.split()[1:], dtype=float)
             for line in (out_truth / first["folder"] / "calib" / f"{first['index']}.txt").read_text().splitlines()}
    P2 = calib["P2"].reshape(3, 4)
    assert set(calib) == {"P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"}
    np.testing.assert_allclose(calib["Tr_velo_to_cam"].reshape(3, 4), drive.rig.T_camA_from_radar[:3], atol=1e-12)
    hit = 0
    for row in _label_rows(out_truth / first["folder"] / "label_2" / f"{first['index']}.txt"):
        h, x, y, z = float(row[8]), float(row[11]), float(row[12]), float(row[13])
        x1, y1, x2, y2 = (float(v) for v in row[4:8])
        if int(row[2]) == 0 and float(row[1]) == 0 and y2 - y1 > 4:
            uvw = P2 @ [x, y - h / 2, z, 1.0]
            u, v = uvw[:2] / uvw[2]
            assert x1 - 1 <= u <= x2 + 1 and y1 - 1 <= v <= y2 + 1
            hit += 1
    assert hit >= 2


# ------------------------------------------------------------------------------------------- errors


def _one_line_error(capsys: pytest.CaptureFixture[str], *names: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for name in names:
        assert name in err, err
    return err


def test_a_missing_or_corrupt_drive_or_an_unwritable_output_is_one_line_and_exit_1(
        work: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    root = work["root"] / "errors"
    root.mkdir()
    out = root / "x.mcap"
    assert main(["export", str(root / "nothing"), "--format", "mcap", "--out", str(out)]) == 1
    _one_line_error(capsys, "nothing")
    assert main(["show", str(root / "nothing"), "--out", str(root / "x.mp4")]) == 1
    _one_line_error(capsys, "nothing")
    # A drive whose last frame of camera A is corrupt: the export fails at that frame, and leaves nothing.
    bad = root / "corrupt"
    shutil.copytree(work["drive"], bad)
    png = sorted((bad / "cameras" / "camera_a" / "frames").glob("*.npy.zst"))[-1]
    data = bytearray(png.read_bytes())
    data[len(data) // 2] ^= 0xFF
    png.write_bytes(bytes(data))
    assert main(["export", str(bad), "--format", "mcap", "--out", str(out)]) == 1
    _one_line_error(capsys, png.name, "sha256")
    assert main(["show", str(bad), "--out", str(root / "x.mp4")]) == 1
    _one_line_error(capsys, png.name)
    assert [p.name for p in root.iterdir() if p.is_file()] == []
    assert not any(is_temporary(p.name) for p in root.iterdir())
    # Outputs that cannot be written: below a file.
    blocker = root / "a-file"
    blocker.write_text("x")
    assert main(["export", str(work["drive"]), "--format", "mcap", "--out", str(blocker / "x.mcap")]) == 1
    _one_line_error(capsys, "a-file")
    assert main(["show", str(work["drive"]), "--out", str(blocker / "x.mp4")]) == 1
    _one_line_error(capsys, "a-file")
    assert main(["export", str(work["dataset"]), "--format", "kitti", "--out", str(blocker / "k")]) == 1
    _one_line_error(capsys, "a-file")
    assert sorted(p.name for p in root.iterdir()) == ["a-file", "corrupt"]


def test_kitti_lists_dont_care_last_and_keeps_boxes_on_the_pixels() -> None:
    """A DontCare region given first is written after the objects; a box reaching the image's right and bottom
    edges ends at the last pixel (W-1, H-1), as KITTI's consumers read it."""
    from harness.export.kitti import label_lines

    hidden = {"bbox": [10.0, 5.0, 4.0, 3.0], "category_id": 1, "perceivable": False}
    car = {"bbox": [300.0, 100.0, 20.0, 28.0], "category_id": 1, "perceivable": True, "actor_class": "car",
           "truncation": 0.25, "visibility": 0.9}
    lines = label_lines([hidden, car], "truth", None, 0, (320, 128))
    assert [ln.split()[0] for ln in lines] == ["Car", DONT_CARE]
    assert [float(v) for v in lines[0].split()[4:8]] == [300.0, 100.0, 319.0, 127.0]
    assert [float(v) for v in lines[1].split()[4:8]] == [10.0, 5.0, 14.0, 8.0]


def test_kitti_velodyne_holds_the_radar_scan_nearest_each_frame(work: dict[str, Path]) -> None:
    """velodyne/*.bin: radar points (not lidar), the scan nearest in time, x = r cos az, y = r sin az, z = 0 in the
    radar frame, amplitude (dB) fourth: what Tr_velo_to_cam takes into camera A."""
    out = work["root"] / "kitti-velodyne"
    assert main(["export", str(work["dataset"]), "--format", "kitti", "--out", str(out), "--quiet"]) == 0
    scans = open_drive(work["drive"]).radar_scans()
    n_points = 0
    for f in read_json(out / "rvd_kitti.json")["frames"]:
        pts = np.fromfile(out / f["folder"] / "velodyne" / f"{f['index']}.bin", dtype=np.float32).reshape(-1, 4)
        s = int(np.argmin(np.abs(scans.t_ns - f["t_ns"])))
        rows = scans.rows_of_scan(s)
        r, az = scans.range_m[rows].astype(np.float64), scans.azimuth_rad[rows].astype(np.float64)
        np.testing.assert_allclose(pts[:, 0], r * np.cos(az), rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(pts[:, 1], r * np.sin(az), rtol=1e-6, atol=1e-5)
        assert (pts[:, 2] == 0).all()
        np.testing.assert_array_equal(pts[:, 3], scans.amplitude_db[rows])
        n_points += len(pts)
    assert n_points > 10
    assert (out / "README.md").read_text().startswith("# Dataset card (kitti export of dataset dataset)")
