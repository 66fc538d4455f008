"""Benchmark the memory of long drives: peak RSS of ``rvd simulate`` for a short and a long drive.

Each drive is recorded by ``rvd simulate SCENARIO --seconds S --quiet`` in a child process of its own
(so one drive's allocations cannot hide in another's), and its peak resident set size is that child's
``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss`` (each child is waited for alone, so the children's
maximum is its own). The figures: both peaks, their ratio (long / short), and the growth in MB per
simulated second between them; the baseline is the short drive.

Measured on the project's 2-core machine (ci-tiny, default settings), 2026-12-16:
``--short 60 --long 600`` (the issue's 1 min against 10 min): 389.2 MB and 494.7 MB, **ratio 1.27**
(aim <= 1.3), 0.195 MB per simulated second; the 600 s drive took 867 s. Before the roadside tiles
and the heap trims: 60 s 408 MB and 240 s 498 MB (0.50 MB per simulated second; 10 min would have
been about 1.66x). What was growing, stage by stage (VmRSS at each stage's end, 60 s against 240 s):

* the static world's render meshes (+37 MB): the world is built for the whole drive, and its merged
  roadside mesh was built and uploaded at once at about 500 bytes per triangle (a 600 s world has
  213k roadside triangles). Now the roadside objects are 250 m tiles built when a camera comes
  within the far clip plane of them and dropped behind it (sensors.render.meshes.RoadsideTiles),
  so a renderer holds about 4 km of roadside whatever the road's length;
* the radar stage (+25 MB beyond its 15 MB of tables): the scans are stacked a chunk at a time,
  and glibc kept the freed pieces in its heap, so the resident set stayed at the stage's peak for
  the rest of the run. The recorder now returns the freed heap after the traffic, radar and
  render stages (rvd.host_memory.release_freed_memory);
* what is left grows with the drive's own data: its radar tables (about 50 kB per simulated
  second), the actors' truth (27 kB/s), the traffic run (25 actors x every tick) and the camera
  truth, which the drive writes at the end.

    python benchmarks/bench_memory.py                          # ci-tiny, 60 s against 240 s
    python benchmarks/bench_memory.py --short 60 --long 600    # the issue's 1 min against 10 min
    python benchmarks/bench_memory.py --short 1 --long 2       # a smoke run (tests/test_benchmarks.py)
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def peak_rss_mb(scenario: str, seconds: float, out: Path) -> tuple[float, float]:
    """(peak RSS in MB, wall seconds) of one ``rvd simulate`` of ``seconds`` into ``out``, in a child process.

    RUSAGE_CHILDREN's ru_maxrss is the largest of the waited-for children's peaks; this process starts
    nothing else, and each drive is measured in a fresh interpreter (see main) so the figure is this child's."""
    cmd = [sys.executable, "-m", "rvd.cli", "simulate", scenario, "--out", str(out), "--seconds", f"{seconds:g}",
           "--quiet"]
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False,
                          env={**os.environ, "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", "egl")})
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"bench_memory: rvd simulate {scenario} --seconds {seconds:g} failed: "
                         f"{proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else proc.returncode}")
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0, wall  # kB on Linux


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="ci-tiny", help="scenario file or shipped name (default ci-tiny)")
    parser.add_argument("--short", type=float, default=60.0, help="seconds of the short drive (default 60)")
    parser.add_argument("--long", type=float, default=240.0, help="seconds of the long drive (default 240)")
    parser.add_argument("--measure-one", type=float, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.measure_one is not None:  # the child of main: one drive, its peak printed for the parent
        peak, wall = peak_rss_mb(args.scenario, args.measure_one, args.out)
        print(f"{peak:.3f} {wall:.3f}")
        return 0
    if not 0 < args.short < args.long:
        parser.error("--short and --long: need 0 < short < long")

    figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        for seconds in (args.short, args.long):
            # A fresh measuring process per drive: RUSAGE_CHILDREN keeps the largest child's peak so far.
            proc = subprocess.run([sys.executable, __file__, "--scenario", args.scenario, "--measure-one",
                                   f"{seconds:g}", "--out", str(Path(tmp) / f"drive-{seconds:g}")],
                                  capture_output=True, text=True, check=False)
            if proc.returncode != 0:
                print(proc.stderr.strip() or proc.stdout.strip(), file=sys.stderr)
                return 1
            peak, wall = (float(v) for v in proc.stdout.split())
            figures[seconds] = (peak, wall)
            print(f"{args.scenario} {seconds:8g} s of driving   peak RSS {peak:8.1f} MB   wall {wall:7.1f} s")
    (p0, _), (p1, _) = figures[args.short], figures[args.long]
    print(f"ratio           {p1 / p0:8.3f} (peak RSS long / short; the baseline is the short drive)")
    print(f"growth          {(p1 - p0) / (args.long - args.short):8.3f} MB per simulated second")
    return 0


if __name__ == "__main__":
    sys.exit(main())
