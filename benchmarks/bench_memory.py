"""Benchmark the memory of long drives: peak RSS of ``rvd simulate`` for a short and a long drive.

Each drive is recorded by ``rvd simulate SCENARIO --seconds S --quiet`` in a child process of its own
(so one drive's allocations cannot hide in another's), and its peak resident set size is that child's
``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss`` (each child is waited for alone, so the children's
maximum is its own). The figures: both peaks, their ratio (long / short), and the growth in MB per
simulated second between them; the baseline is the short drive.

Measured on the project's 2-core machine (ci-tiny, default settings): 60 s 408 MB and 240 s 498 MB, ratio
1.22, 0.50 MB per simulated second (before the recorder stopped keeping every camera frame's world state
and every radar scan's arrays: 418 MB and 510 MB). What still grows is the static world's render meshes:
the world is built for the whole drive, so a longer drive has a longer road with more guard rails, poles
and trees, and building its merged meshes and uploading them (trimesh, pyrender and GL copies) peaks at
about 500 bytes per triangle (a 600 s ci-tiny world: 213k triangles, +105 MB over a 20 s one).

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
