"""The gate's power: injected faults (mutations) in a copy of the code, each run through a suite.

A mutation replaces one exact piece of source text in one file of a copy of the packages (``rvd``, ``sim``,
``sensors``, ``harness``) and the scenarios; ``rvd check SUITE --baseline FILE`` then runs on that copy
(``PYTHONPATH`` puts it first). The suite *catches* the mutation when the check exits non-zero. The unchanged
code must pass (exit 0) on the same baseline: that run is the control. A mutation whose text is no longer in its
file is an error naming it (the study must be kept true to the code, never silently pass).

These mutate labelling only, so the drives (keyed by the code that makes them: :mod:`harness.check.cache`)
come from the cache and the comparison is paired. docs/ci.md reports which the smoke suite catches, at which
size and in what time; ``benchmarks/bench_check.py --mutations`` measures it; the tests run three.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from harness.check.cache import REPO

COPIED = ("rvd", "sim", "sensors", "harness", "scenarios")


@dataclass(frozen=True)
class Mutation:
    """One injected fault: ``old`` (exactly once in ``file``) becomes ``new``."""

    name: str
    description: str
    file: str
    old: str
    new: str


MUTATIONS: tuple[Mutation, ...] = (
    Mutation("focal-2pct", "the long camera's focal length 2 % too long in the transfer B -> A",
             "rvd/labelling/combine.py",
             "    return geometry.transfer_boxes(rig.H_AB, boxes_b_xyxy_px)",
             "    K = rig.camera_b.K.copy()\n    K[0, 0] *= 1.02\n    K[1, 1] *= 1.02\n"
             "    return geometry.transfer_boxes(rig.H_AB @ rig.camera_b.K @ np.linalg.inv(K), boxes_b_xyxy_px)"),
    Mutation("range-rate-sign", "the radar's range rate with the wrong sign in the range-rate channel",
             "rvd/labelling/radar_channels.py",
             "encode_range_rate(range_rate_compensated_mps, settings.range_rate_max_mps)",
             "encode_range_rate(-np.asarray(range_rate_compensated_mps), settings.range_rate_max_mps)"),
    Mutation("labels-shift-3px", "the automatic labels shifted 3 px right and down (dataset pixels)",
             "rvd/labelling/pipeline.py",
             '        label_boxes = _to_frame_boxes(labels, crop, settings, "labels_outside_crop", dropped)\n',
             '        label_boxes = _to_frame_boxes(labels, crop, settings, "labels_outside_crop", dropped)\n'
             "        label_boxes = dataclasses.replace(label_boxes, boxes_xyxy_px=label_boxes.boxes_xyxy_px + 3.0)\n"),
    Mutation("range-channel-dropped", "the range channel left empty (the radar branch sees range rate only)",
             "rvd/labelling/radar_channels.py",
             "    values = np.column_stack([encode_range(r, settings.range_max_m),",
             "    values = np.column_stack([0 * encode_range(r, settings.range_max_m),"),
    Mutation("scan-off-by-one", "frame selection's radar pairing off by one: each frame gets the next scan",
             "rvd/labelling/pipeline.py",
             "    scan_of_frame = nearest_index(scans.t_ns, t_a[frames]) if scans.n_scans else np.zeros(0, np.int64)",
             "    scan_of_frame = (np.minimum(nearest_index(scans.t_ns, t_a[frames]) + 1, scans.n_scans - 1)\n"
             "                     if scans.n_scans else np.zeros(0, np.int64))"),
)

#: A change to the simulator (not the system under test): the drives differ, and the check says so first.
WORLD_MUTATIONS: tuple[Mutation, ...] = (
    Mutation("radar-noise-2x", "the radar simulator's range noise doubled", "sensors/radar.py",
             "        t_rng = t_rng + st.range_noise_m * rng.standard_normal(k)  # 6.",
             "        t_rng = t_rng + 2.0 * st.range_noise_m * rng.standard_normal(k)  # 6."),
)


def mutation(name: str) -> Mutation:
    for m in (*MUTATIONS, *WORLD_MUTATIONS):
        if m.name == name:
            return m
    raise KeyError(f"no mutation {name!r} (have {', '.join(m.name for m in MUTATIONS)})")


def mutated_copy(m: Mutation | None, dest: Path) -> Path:
    """A copy of the packages and scenarios under ``dest`` with ``m`` applied (None: unchanged)."""
    for d in COPIED:
        shutil.copytree(REPO / d, dest / d, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    if m is not None:
        target = dest / m.file
        text = target.read_text()
        if text.count(m.old) != 1:
            raise ValueError(f"mutation {m.name}: {m.file}: the text to replace is found {text.count(m.old)} times, "
                             "not once; update harness/check/mutations.py")
        target.write_text(text.replace(m.old, m.new))
    return dest


@dataclass(frozen=True)
class MutationRun:
    name: str
    exit_code: int
    seconds: float
    check_md: str

    @property
    def caught(self) -> bool:
        return self.exit_code != 0


def run_mutation(m: Mutation | None, suite: Path, baseline: Path, *, timeout_s: float = 900.0) -> MutationRun:
    """``rvd check`` of ``suite`` on a mutated copy of the code (``m`` None: the control, unchanged), with the drive
    cache of this environment (``$RVD_CACHE_DIR``)."""
    with tempfile.TemporaryDirectory(prefix="rvd-mutation-") as tmp:
        root = mutated_copy(m, Path(tmp) / "code")
        out = Path(tmp) / "out"
        env = {**os.environ, "PYTHONPATH": str(root), "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", "egl")}
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "rvd", "check", str(Path(suite).resolve()), "--baseline",
                               str(Path(baseline).resolve()), "--out", str(out)], cwd=tmp, env=env,
                              capture_output=True, text=True, timeout=timeout_s, check=False)
        seconds = time.perf_counter() - t0
        md = (out / "check.md").read_text() if (out / "check.md").is_file() else proc.stderr[-2000:]
    return MutationRun(m.name if m else "unchanged", proc.returncode, seconds, md)
