"""The cross-look study's smoke run (issue 29): the shipped SPECs (specs/looks/) at 1.5 s a drive, the first
seed of each entry, one training iteration per look, 50 resamples: every step runs, the report has a table per
held-out condition with a row per distance bin, and the summary is strict JSON whose truth counts are the test
datasets' own."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_the_cross_look_study_runs_every_step_on_the_shipped_specs(tmp_path):
    out = tmp_path / "study"
    cmd = [sys.executable, str(ROOT / "scripts" / "cross_look_study.py"), "--out", str(out), "--seconds", "1.5",
           "--test-seconds", "1.5", "--seeds", "1", "--iterations", "1", "--resamples", "50"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text(), parse_constant=lambda c: (_ for _ in ()).throw(
        ValueError(f"not strict JSON: {c}")))
    assert summary["looks"] == ["plain", "varied", "randomised"]
    assert list(summary["conditions"]) == ["plain", "night", "rain", "paint", "scenario"]
    report = (out / "report.md").read_text()
    for cond, rows in summary["conditions"].items():
        assert f"## Held out: {cond}" in report
        trained = {r["trained_on"] for r in rows}
        assert trained == {"plain", "varied", "randomised"}
        total = next(r["n_truth"] for r in rows if r["distance"] == "all")
        assert total == sum(r["n_truth"] for r in rows if r["distance"] != "all" and r["trained_on"] == "plain")
        annotations = 0
        for split in ("train", "val", "test"):  # every split of the test dataset is scored
            coco = json.loads((out / "datasets" / f"test-{cond}" / "truth" / f"{split}.json").read_text())
            vehicle = {c["id"] for c in coco["categories"] if c["name"] == "vehicle"}
            annotations += sum(a["category_id"] in vehicle for a in coco["annotations"])
        assert 0 < total <= annotations
        assert all(r["vs_plain"] is None for r in rows if r["trained_on"] == "plain")
    # The training drives of the three looks are one traffic: their truth is the same, their frames are not.
    from rvd.drive import open_drive

    a, b = (open_drive(out / "train" / "drives" / f"{look}-s1") for look in ("plain", "randomised"))
    assert (a.truth_camera("camera_a").boxes_xyxy_px == b.truth_camera("camera_a").boxes_xyxy_px).all()
    # A rerun resumes: nothing is made again, the report is written again.
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    assert again.returncode == 0 and "kept" in again.stdout
