"""Benchmark: frames labelled per second by ``rvd.labelling.label_drives`` (the detector not counted).

Writes a synthetic drive at the default rig's resolution (1280x960, frames rendered at the
selected frames only, as `rvd simulate` does by default), with ``--boxes`` detections per camera
frame and ``--targets`` radar targets per scan (the Delphi ESR gives up to 64 per beam), then
labels it and prints:

* frames labelled per second, end to end (open + plan + label + write), by the wall clock and per
  CPU-second (the process's CPU time, all threads: frames per second per core, which other jobs on
  the machine disturb far less than the wall clock);
* the share of each stage: read (file read, sha256, frame decode; with the drive's read-ahead, the wait
  for the frame), combine, radar (ego-motion subtraction is per drive; projection and circles per
  frame), crop (crop, downscale, box transform), write (arrays streamed and hashed + COCO);
* the ratio to a bare baseline: reading the same frames from the drive and nothing else, one at a
  time (``Drive.frame``) and read ahead on threads (``Drive.frames``).

Usage: ``python benchmarks/bench_label.py [--frames 40] [--boxes 12] [--targets 128] [--scale 1.0]
[--repeat 2] [--frame-compression 1]``
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from rvd import drive as d
from rvd.drive import open_drive
from rvd.frame_codec import FRAME_SUFFIX, FRAME_ZSTD_LEVEL, frame_bytes
from rvd.frame_selection import select_frames
from rvd.labelling.pipeline import LabelSettings, Timings, label_drives
from sensors.rig import RigConfig, build_rig


def _table(cls, **given):
    n = {"rows": len(given["frame_index"]), "frames": len(given["frames"])}
    return cls(**{name: given.get(name, np.zeros((n[group], *tail), dtype=dtype))
                  for name, (dtype, tail, group) in cls._COLUMNS.items()})


def _boxes(rng: np.random.Generator, n: int, w: int, h: int) -> np.ndarray:
    size = rng.uniform(4, 0.25 * h, (n, 1)) * np.array([[1.5, 1.0]])
    x1y1 = rng.uniform([0, 0], [w - 1, h - 1], (n, 2))
    x2y2 = np.minimum(x1y1 + size, [w, h])
    return np.hstack([x1y1, x2y2])


def write_drive(path: Path, n_rendered: int, boxes: int, targets: int, scale: float, seed: int = 0,
                frame_compression: int = FRAME_ZSTD_LEVEL) -> Path:
    rng = np.random.default_rng(seed)
    rig = build_rig(RigConfig(scale=scale))
    w, h = rig.camera_a.image_size.width_px, rig.camera_a.image_size.height_px
    n_cam = n_rendered * 15 + 10
    cam_t = np.arange(n_cam, dtype=np.int64) * 33_333_333 + 4_700_000
    scan_t = np.arange(int(n_cam * 2 / 3) + 2, dtype=np.int64) * 50_000_000 + 18_300_000
    rendered = select_frames(cam_t, scan_t)[:n_rendered]
    k = rendered.size

    def det() -> d.Detections:
        rows = np.repeat(rendered, boxes)
        return d.Detections(frames=rendered, frame_index=rows, boxes_xyxy_px=_boxes(rng, rows.size, w, h),
                            p_object=rng.uniform(0, 1, rows.size), class_id=rng.integers(1, 3, rows.size),
                            p_class_given_object=rng.uniform(0.5, 1, rows.size))

    rows = np.repeat(rendered, boxes)
    truth = _table(d.CameraTruth, frames=rendered, frame_index=rows, actor_id=np.tile(np.arange(boxes), k),
                   actor_class=np.zeros(rows.size, int), class_id=np.ones(rows.size, int),
                   boxes_xyxy_px=_boxes(rng, rows.size, w, h), visibility=np.ones(rows.size))
    m = scan_t.size * targets
    radar = d.RadarScans(t_ns=scan_t, scan_index=np.repeat(np.arange(scan_t.size), targets),
                         beam=np.tile(np.arange(targets) % 2, scan_t.size), range_m=rng.uniform(1, 170, m),
                         azimuth_rad=rng.uniform(-0.7, 0.7, m), range_rate_mps=rng.normal(-20, 10, m),
                         amplitude_db=rng.normal(10, 5, m))
    ego_t = np.arange(0, int(cam_t[-1]) + 100_000_000, 33_333_333, dtype=np.int64)
    ego = d.EgoMotion(t_ns=ego_t, velocity_mps=np.tile([25.0, 0.0, 0.0], (ego_t.size, 1)),
                      yaw_rate_rad_s=np.zeros(ego_t.size))
    # a smooth image with a little noise compresses like a rendered frame
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([(xx * 255 // w), (yy * 255 // h), ((xx + yy) * 127 // (w + h))], -1).astype(np.uint8)
    with d.DriveWriter(path, force=True) as wr:
        wr.write_meta({"seed": seed, "scenario": {"name": "bench"}, "rendering": {"mode": "selected"},
                       "truth": {"actor_classes": ["car"]}})
        wr.write_calibration(rig)
        for cam in ("camera_a", "camera_b"):
            wr.write_camera_timestamps(cam, cam_t)
            wr.write_detections(cam, det())
        for i in rendered:
            rgb = base + rng.integers(0, 4, base.shape, dtype=np.uint8)
            wr.write_frame_file("camera_a", int(i), frame_bytes(rgb, frame_compression))
        wr.write_truth_camera("camera_a", truth)
        wr.write_radar(radar)
        wr.write_egomotion(ego)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40, help="frames to label (rendered frames in the drive)")
    ap.add_argument("--boxes", type=int, default=12, help="detections per camera frame")
    ap.add_argument("--targets", type=int, default=128, help="radar targets per scan (both beams)")
    ap.add_argument("--scale", type=float, default=1.0, help="rig scale (1.0: 1280x960 -> 640x256)")
    ap.add_argument("--repeat", type=int, default=2, help="label this many times, report the best")
    ap.add_argument("--frame-compression", type=int, default=FRAME_ZSTD_LEVEL,
                    help="Zstandard level of the drive's frame files (the scenario's [recording] frame_compression)")
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench_label_"))
    try:
        t0 = time.perf_counter()
        drive_path = write_drive(root / "drive", args.frames, args.boxes, args.targets, args.scale,
                                 frame_compression=args.frame_compression)
        size_mb = sum(f.stat().st_size for f in (drive_path / "cameras").rglob("*" + FRAME_SUFFIX)) / 1e6 / args.frames
        print(f"synthetic drive: {args.frames} frames ({size_mb:.2f} MB each, Zstandard level "
              f"{args.frame_compression}), {args.boxes} boxes/camera/frame, {args.targets} targets/scan, "
              f"scale {args.scale} (written in {time.perf_counter() - t0:.1f} s)")
        # baselines: read every frame to be labelled from the drive, nothing else (one at a time; read ahead)
        base: dict[str, tuple[float, float]] = {}
        for how in ("frame", "frames"):
            for _ in range(args.repeat):
                t0, c0 = time.perf_counter(), time.process_time()
                drive = open_drive(drive_path)
                if how == "frame":
                    for i in drive.rendered_frames("camera_a"):
                        drive.frame("camera_a", int(i))
                else:
                    for _ in drive.frames("camera_a"):
                        pass
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                base[how] = min(base.get(how, (np.inf, np.inf)), (wall, cpu))
        best, best_cpu, best_timings, n = np.inf, np.inf, None, 0
        for _ in range(args.repeat):
            timings = Timings()
            t0, c0 = time.perf_counter(), time.process_time()
            manifest = label_drives([drive_path], root / "ds", LabelSettings(), force=True, timings=timings)
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            n = sum(manifest["splits"].values())
            best_cpu = min(best_cpu, dc)
            if dt < best:
                best, best_timings = dt, timings
        assert best_timings is not None
        k = args.frames
        print(f"labelled {n} frames in {best:.3f} s: {n / best:.1f} frames/s, {n / best_cpu:.1f} frames per "
              f"CPU-second (bare read of the same frames: {n / base['frame'][0]:.1f} frames/s; ratio "
              f"labelled/bare {base['frame'][0] / best:.2f})")
        print(f"bare read, one at a time: {k / base['frame'][0]:.1f} frames/s, {k / base['frame'][1]:.1f} per "
              f"CPU-second; read ahead on threads: {k / base['frames'][0]:.1f} frames/s, "
              f"{k / base['frames'][1]:.1f} per CPU-second")
        accounted = sum(best_timings.seconds.values())
        for stage, s in best_timings.seconds.items():
            print(f"  {stage:<8} {1000 * s / n:7.2f} ms/frame  {100 * s / best:5.1f} %")
        print(f"  {'other':<8} {1000 * (best - accounted) / n:7.2f} ms/frame  {100 * (best - accounted) / best:5.1f} %"
              "  (open, plan, ego-motion subtraction, manifest hashes)")
        radar_share = best_timings.seconds.get("radar", 0) / best
        csw = sum(best_timings.seconds.get(s, 0) for s in ("crop", "write")) / best
        print(f"share of radar projection: {100 * radar_share:.1f} %; of crop, scale and write: {100 * csw:.1f} %")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
