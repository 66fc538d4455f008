"""The same scenario and seed give the same drive, byte for byte, while other processes load the cores: the
regression gate's "the world changed" test and its paired comparisons rest on it (docs/ci.md). The renderer's
draw order was the cause of the differences once (tests/sensors/test_render_draw_order.py forces both orders)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def test_three_recordings_under_load_have_identical_manifests(tmp_path: Path) -> None:
    """Three recordings at once (each loading the cores for the others) beside a busy loop, on 2 cores."""
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        runs = [subprocess.Popen([sys.executable, "-m", "rvd", "simulate", "ci-tiny", "--seconds", "2", "--seed", "21",
                                  "--out", str(tmp_path / f"d{k}")], env=env, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE, text=True) for k in range(3)]
        for p in runs:
            _, err = p.communicate(timeout=600)
            assert p.returncode == 0, err
    finally:
        busy.kill()
        busy.wait()
    manifests = [(tmp_path / f"d{k}" / "manifest.json").read_bytes() for k in range(3)]
    assert manifests[0] == manifests[1] == manifests[2]
    assert b"cameras/camera_b/frames/" in manifests[0]  # frames were rendered and are in the comparison
