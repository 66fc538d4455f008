"""Every benchmark still imports and parses its arguments (they are not run here: not timed tests)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = sorted((Path(__file__).resolve().parents[1] / "benchmarks").glob("bench_*.py"))


def test_every_stage_has_a_benchmark() -> None:
    names = {p.stem for p in BENCHMARKS}
    assert {"bench_traffic", "bench_render", "bench_radar", "bench_simulate", "bench_label", "bench_train",
            "bench_eval", "bench_reproduction", "bench_export", "bench_stress", "bench_memory",
            "bench_detectors", "bench_check"} <= names


@pytest.mark.parametrize("path", BENCHMARKS, ids=[p.stem for p in BENCHMARKS])
def test_benchmark_help_runs(path: Path) -> None:
    proc = subprocess.run([sys.executable, str(path), "--help"], capture_output=True, text=True, check=False,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage:")


def test_traffic_benchmark_runs_the_closed_form_and_highway_env_backends() -> None:
    """A short run of bench_traffic (its default takes every shipped scenario, the placed stress
    scenario among them; SUMO's path is the same code with a child process)."""
    bench = next(p for p in BENCHMARKS if p.stem == "bench_traffic")
    proc = subprocess.run([sys.executable, str(bench), "--seconds", "1", "--repeat", "1",
                           "--scenarios", "stress-distance", "ci-tiny"], capture_output=True, text=True, check=False,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    rows = {line.split()[0]: line.split() for line in proc.stdout.splitlines()[2:4]}
    assert rows["stress-distance"][1] == "placed" and rows["ci-tiny"][1] == "highway-env"
    assert all(float(rows[n][5]) > 0 for n in rows)  # adapter / bare


def test_detector_interface_benchmark_runs_every_route() -> None:
    """A short run of bench_detectors: HOG bare and through the interface, the zero-cost detector, the command."""
    bench = next(p for p in BENCHMARKS if p.stem == "bench_detectors")
    proc = subprocess.run([sys.executable, str(bench), "--seconds", "1.5", "--repeat", "1"], capture_output=True,
                          text=True, check=False, timeout=300, env={**os.environ, "PYOPENGL_PLATFORM": "egl"})
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    ratio = float(out.split("ratio ")[1].split()[0])
    assert ratio > 0.5  # the same detector on the same frames: the interface cannot make it twice as fast
    assert "interface's fixed cost" in out and "command route" in out


def test_dataset_export_benchmark_times_every_format() -> None:
    """A short run of bench_dataset_export: every format's throughput and its ratio to reading the arrays."""
    bench = next(p for p in BENCHMARKS if p.stem == "bench_dataset_export")
    proc = subprocess.run([sys.executable, str(bench), "--seconds", "1.5", "--repeat", "1"], capture_output=True,
                          text=True, check=False, timeout=300, env={**os.environ, "PYOPENGL_PLATFORM": "egl"})
    assert proc.returncode == 0, proc.stderr
    rows = [ln.split() for ln in proc.stdout.splitlines() if ln.strip().startswith("export ")]
    assert [r[1] for r in rows] == ["kitti", "coco", "yolo", "webdataset"]
    assert all(float(r[-5]) >= 1.0 for r in rows)  # an export reads the arrays and writes more: never cheaper


def test_check_benchmark_times_the_suite_cold_and_warm() -> None:
    """A short run of bench_check: the smoke suite's cases shortened to 3 s, cold (recorded) and warm (served)."""
    bench = next(p for p in BENCHMARKS if p.stem == "bench_check")
    proc = subprocess.run([sys.executable, str(bench), "--length", "3"], capture_output=True, text=True, check=False,
                          timeout=300, env={**os.environ, "PYOPENGL_PLATFORM": "egl"})
    assert proc.returncode == 0, proc.stderr
    cold = float(proc.stdout.split("cold cache ")[1].split()[0])
    warm = float(proc.stdout.split("warm cache ")[1].split()[0])
    assert warm < cold  # the drive is recorded once, then served
    assert "exit 0" in proc.stdout and "the check itself: comparison" in proc.stdout
