"""Benchmark ``rvd export --format mcap`` and ``rvd show``: frame sets per second, and the ratio to reading.

A frame set is one instant's images of every camera (A and B). Baselines, on the same drive:

* for the MCAP: every rendered frame read from the drive and encoded as PNG, one at a time
  (:meth:`rvd.drive.Drive.frame_png`: file read, sha256 against the manifest, decode, PNG encode), which the
  export does for each image (on threads, a few frames ahead) before it writes it with everything else
  (annotations, radar, truth, transforms);
* for the video: reading and decoding every frame of A and B (:meth:`rvd.drive.Drive.frames`, read ahead on
  threads), which drawing and encoding add to.

The ratio is export / bare throughput (1.0: the export costs nothing beyond reading). Also printed: the peak
of Python's traced memory while exporting half the drive and the whole of it (flat when the export streams).

    python benchmarks/bench_export.py                         # ci-tiny, 3 s, every frame rendered
    python benchmarks/bench_export.py --seconds 10 --repeat 3
    python benchmarks/bench_export.py --drive DRIVE           # an existing drive
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

from harness.export.mcap_export import export_mcap
from harness.export.overlays import Overlays
from harness.export.video import write_video
from harness.recording import record_drive
from harness.scenario import load_scenario
from rvd.drive import Drive, open_drive


def _best(repeat: int, work: Callable[[], object]) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        work()
        best = min(best, time.perf_counter() - t0)
    return best


def _read_pngs(drive: Drive) -> None:
    for cam in drive.camera_names:
        for i in drive.rendered_frames(cam):
            drive.frame_png(cam, int(i))


def _read_decode(drive: Drive) -> None:
    for cam in drive.camera_names:
        for _ in drive.frames(cam):
            pass


def _peak_mb(work: Callable[[], object]) -> float:
    tracemalloc.start()
    try:
        work()
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drive", type=Path, help="benchmark this drive (default: simulate one)")
    parser.add_argument("--scenario", default="ci-tiny", help="scenario to simulate (default ci-tiny)")
    parser.add_argument("--seconds", type=float, default=3.0, help="seconds of driving to simulate (default 3)")
    parser.add_argument("--render-frames", choices=("all", "selected"), default="all")
    parser.add_argument("--repeat", type=int, default=2, help="time each this many times, report the best")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        if args.drive is None:
            scenario = load_scenario(args.scenario).with_overrides(seconds=args.seconds)
            scenario = dataclasses.replace(
                scenario, recording=dataclasses.replace(scenario.recording, render_frames=args.render_frames))
            t0 = time.perf_counter()
            record_drive(scenario, root / "drive", progress=False)
            print(f"simulated {scenario.name}, {args.seconds:g} s, render_frames={args.render_frames} "
                  f"in {time.perf_counter() - t0:.1f} s")
        drive = open_drive(args.drive or root / "drive")
        n = int(drive.rendered_frames(drive.rig.camera_a.name).size)
        cams = len(drive.camera_names)
        duration_ns = int(drive.meta.get("duration_ns", 0))
        print(f"drive {drive.path.name}: {n} frame sets ({cams} cameras), {drive.radar_scans().n_scans} radar scans, "
              f"{duration_ns / 1e9:g} s")
        overlays = Overlays(drive)
        read = _best(args.repeat, lambda: _read_pngs(drive))
        mcap = _best(args.repeat, lambda: export_mcap(drive, root / "drive.mcap", overlays=overlays))
        size_mb = (root / "drive.mcap").stat().st_size / 1e6
        decode = _best(args.repeat, lambda: _read_decode(drive))
        video = _best(args.repeat, lambda: write_video(drive, root / "drive.mp4", overlays))
        print(f"read + PNG (bare)    {n / read:8.1f} frame sets/s")
        print(f"export mcap         {n / mcap:8.1f} frame sets/s   ratio {read / mcap:5.2f} of the bare read "
              f"({size_mb:.1f} MB, {size_mb / max(duration_ns / 1e9, 1e-9):.1f} MB per second of driving)")
        print(f"read + decode       {n / decode:8.1f} frame sets/s")
        print(f"show (mp4)          {n / video:8.1f} frame sets/s   ratio {decode / video:5.2f} of read + decode")
        half = _peak_mb(lambda: export_mcap(drive, root / "half.mcap", overlays=overlays, t_to_ns=duration_ns // 2))
        whole = _peak_mb(lambda: export_mcap(drive, root / "whole.mcap", overlays=overlays))
        print(f"peak traced memory of the mcap export: half the drive {half:.1f} MB, all of it {whole:.1f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
