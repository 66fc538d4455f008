"""Benchmark ``rvd simulate`` end to end: frame sets per second and each stage's share.

A frame set is one instant rendered by every camera of the rig (A, B and, with stereo, the right
camera), with its truth, detections and PNGs written. The run goes through
:func:`harness.recording.record_drive`, exactly what ``rvd simulate`` does (without the progress bar).

Baseline: the render stage alone (the same renders, counted without the renderer's one-off setup,
traffic, radar, ego-motion, detector and writing); the ratio end-to-end / render-only throughput
says how much the rest costs on top.

    python benchmarks/bench_simulate.py                      # ci-tiny, 3 s, every frame
    python benchmarks/bench_simulate.py --render-frames selected --seconds 10
    python benchmarks/bench_simulate.py --scenario highway-env --seconds 2
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

from harness.recording import STAGES, StageTimes, record_drive
from harness.scenario import load_scenario


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="ci-tiny", help="scenario file or shipped name (default ci-tiny)")
    parser.add_argument("--seconds", type=float, default=3.0, help="seconds of driving (default 3)")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--render-frames", choices=("all", "selected"), default="all")
    parser.add_argument("--scale", type=float, default=None, help="override the rig's scale")
    args = parser.parse_args(argv)

    scenario = load_scenario(args.scenario).with_overrides(seconds=args.seconds, seed=args.seed)
    scenario = dataclasses.replace(
        scenario, recording=dataclasses.replace(scenario.recording, render_frames=args.render_frames))
    if args.scale is not None:
        scenario = dataclasses.replace(scenario, rig=dataclasses.replace(scenario.rig, scale=args.scale))
    times = StageTimes()
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        out = record_drive(scenario, Path(tmp) / "drive", times=times)
        wall = time.perf_counter() - start
        size_mb = sum(p.stat().st_size for p in out.rglob("*") if p.is_file()) / 1e6
        frames_mb = sum(p.stat().st_size for p in (out / "cameras").rglob("*.npy.zst")) / 1e6

    n = max(times.frame_sets, 1)
    render_s = max(times.seconds["render"], 1e-9)
    print(f"scenario {scenario.name}  {args.seconds:g} s of driving  render_frames={args.render_frames}  "
          f"rig scale {scenario.rig.scale:g}")
    print(f"frame sets {times.frame_sets}  radar scans {times.radar_scans}  drive {size_mb:.1f} MB  wall {wall:.2f} s")
    print(f"size per second of driving: {size_mb / args.seconds:.2f} MB, of which the frames "
          f"{frames_mb / args.seconds:.2f} MB")
    print(f"end to end      {times.frame_sets / wall:8.2f} frame sets/s   "
          f"({args.seconds / wall:.3f} s of driving per second)")
    print(f"render only     {times.frame_sets / render_s:8.2f} frame sets/s (baseline)")
    print(f"ratio           {render_s / wall:8.2f} (end to end / render-only throughput)")
    print("stage shares:")
    for stage in STAGES:
        s = times.seconds.get(stage, 0.0)
        print(f"  {stage:<12} {s:8.3f} s  {100 * s / wall:5.1f} %  {1000 * s / n:8.2f} ms per frame set")
    other = wall - times.total_s
    print(f"  {'other':<12} {other:8.3f} s  {100 * other / wall:5.1f} %  (clocks, setup, finishing the drive)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
