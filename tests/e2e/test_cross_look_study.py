"""The cross-look study's smoke run (issue 29): the shipped SPECs (specs/looks/) at 1 s a drive, the first
seed of each entry, one training iteration per look, 20 resamples: every step runs, the report has a table per
held-out condition with a row per distance bin, and the summary is strict JSON whose truth counts are the test
datasets' own."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _study_main():
    """The study script's ``main`` (scripts/ is not a package: loaded from its file)."""
    spec = importlib.util.spec_from_file_location("cross_look_study", ROOT / "scripts" / "cross_look_study.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_the_cross_look_study_runs_every_step_on_the_shipped_specs(tmp_path, ray_session, capsys):
    """In this process, on the test run's Ray instance (rvd's commands use one that is running), as the script's
    own command line would run it."""
    out = tmp_path / "study"
    assert _study_main()(["--out", str(out), "--seconds", "1", "--test-seconds", "1", "--seeds", "1",
                          "--iterations", "1", "--resamples", "20"]) == 0
    assert "cross-look study: " in capsys.readouterr().out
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
    # The training drives of the three looks are one traffic: the same actors in the same frames (a varied body
    # is another shape, so its tight box may differ), in other images.
    from rvd.drive import open_drive

    a, b = (open_drive(out / "train" / "drives" / f"{look}-s1") for look in ("plain", "randomised"))
    ta, tb = a.truth_camera("camera_a"), b.truth_camera("camera_a")
    assert len(ta.actor_id) > 0
    assert (ta.frame_index == tb.frame_index).all() and (ta.actor_id == tb.actor_id).all()
    i = int(a.rendered_frames("camera_a")[0])
    assert not (a.frame("camera_a", i) == b.frame("camera_a", i)).all()
