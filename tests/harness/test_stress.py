"""``rvd stress``: knob levels x seeds made, labelled and scored against the truth, binned with intervals;
the shipped haze SPEC shows the dose-response it is built for."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from harness.stress import load_stress_spec, run_stress
from rvd.cli import main

STRESS_SPECS = sorted((Path(__file__).resolve().parents[2] / "specs" / "stress").glob("*.toml"))


@pytest.fixture(scope="module")
def haze(tmp_path_factory, ray_session):
    out = tmp_path_factory.mktemp("stress") / "haze"
    plan = load_stress_spec(Path(__file__).resolve().parents[2] / "specs" / "stress" / "haze.toml")
    return run_stress(plan, out, workers=2, say=lambda _: None), out


def test_every_level_and_system_is_scored_with_intervals(haze):
    result, out = haze
    assert [lv["values"]["cameras.haze_visibility_m"][0] for lv in result["levels"]] == [300.0, 1000.0, 5000.0]
    assert result["systems"] == ["detector", "combined", "labels"]
    for level in result["levels"]:
        assert len(level["drives"]) == 2 and all(f"-m{level['k']}-" in d for d in level["drives"])
        for system in result["systems"]:
            vehicle = level["systems"][system]["classes"]["vehicle"]
            assert [r["bin"] for r in vehicle["bins"]["height_px"]] == [
                "2-4 px", "4-8 px", "8-16 px", "16-32 px", "32-64 px", "64+ px"]
            row = vehicle["all"]
            assert row["n_truth"] > 0
            lo, hi = row["recall_ci"]
            assert lo <= row["recall_at_precision"] <= hi
            for r in vehicle["bins"]["depth_m"]:  # an empty bin is n/a, never 0
                assert (r["ap"] is None) == (r["n_truth"] == 0)
    report = (out / "report.md").read_text()
    assert "## labels: by distance" in report and "recall@0.5" in report
    assert (out / "plots" / "ap_by_level.png").stat().st_size > 1000
    assert json.loads((out / "stress.json").read_text()) == json.loads(json.dumps(result))


def test_haze_lowers_recall_of_the_labels_and_hides_more_of_the_truth(haze):
    """The dose-response: thicker haze, lower recall of the automatic labels (the emulated detector's
    contrast term), and more truth boxes that no person could see."""
    result, _ = haze
    recall = [lv["systems"]["labels"]["classes"]["vehicle"]["all"]["recall_at_precision"] for lv in result["levels"]]
    hidden = [lv["systems"]["labels"]["classes"]["vehicle"]["all"]["n_nonperceivable"] for lv in result["levels"]]
    assert recall[0] < recall[2] and recall[0] <= recall[1] + 1e-9
    assert hidden[0] >= hidden[2]


@pytest.mark.parametrize(("text", "key"), [
    ('scenario = "ci-tiny"\nseeds = [1]\n', "knobs: required key is missing"),
    ('scenario = "ci-tiny"\nseeds = [1]\nscore = ["yolo"]\n[knobs]\n"radar.dropout_probability" = [0.1]\n',
     "score: expected a list of"),
    ('scenario = "ci-tiny"\nseeds = [1]\n[knobs]\n"radar.dropout_probability" = [0.1, 2.0]\n',
     "knobs.radar.dropout_probability: must be <= 1"),
    ('scenario = "ci-tiny"\nseeds = [1]\n[knobs]\n"radar.dropout_probability" = [0.1]\n[metrics]\nprecision = 0\n',
     "metrics.precision: expected a number in (0, 1]"),
    ('scenario = "ci-tiny"\nseeds = [1]\nwhat = 1\n[knobs]\n"radar.dropout_probability" = [0.1]\n',
     "what: unknown key"),
])
def test_a_bad_stress_spec_is_one_line_naming_file_and_key(tmp_path, capsys, text, key):
    spec = tmp_path / "stress.toml"
    spec.write_text(text)
    assert main(["stress", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and f"{spec}: {key}" in err
    assert not (tmp_path / "out").exists()


def test_every_shipped_stress_spec_is_run_here():
    """A new SPEC under specs/stress/ must get a run in this file (what ships, runs)."""
    assert [p.name for p in STRESS_SPECS] == ["haze.toml"]
