"""``rvd stress``: knob levels x seeds made, labelled and scored against the truth, binned with intervals;
the shipped haze SPEC shows the dose-response it is built for."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from harness.stress import load_stress_spec, run_stress
from rvd.cli import main

SPECS = Path(__file__).resolve().parents[2] / "specs" / "stress"
STRESS_SPECS = sorted(SPECS.glob("*.toml"))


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
    assert "### labels: vehicle by distance" in report and "recall@0.5" in report
    assert "## Headline" in report and "**labels**, vehicle, recall at precision 0.5:" in report
    assert (out / "plots" / "ap_by_level.png").stat().st_size > 1000
    assert json.loads((out / "stress.json").read_text()) == json.loads(json.dumps(result))


def _strict(text: str):
    def refuse(name: str):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_stress_json_is_strict_and_holds_no_absolute_path(haze):
    _, out = haze
    text = (out / "stress.json").read_text()
    result = _strict(text)
    assert result["levels"][0]["systems"]["labels"]["classes"]["vehicle"]["all"]["lo"] is None
    for path in [out / "stress.json", out / "plan.json", *out.glob("levels/*/dataset/manifest.json")]:
        assert str(out) not in path.read_text() and str(out.resolve()) not in path.read_text(), path


def test_a_moved_stress_folder_is_rescored_to_the_same_stress_json(haze, tmp_path):
    """Moved (the original is gone meanwhile, so nothing can be read through an old path), rescored: the same
    bytes, and nothing made again."""
    import shutil

    _, out = haze
    before = (out / "stress.json").read_bytes()
    moved = tmp_path / "moved"
    shutil.move(out, moved)
    try:
        plan = load_stress_spec(SPECS / "haze.toml")
        run_stress(plan, moved, workers=2, say=lambda _: None)
        assert (moved / "stress.json").read_bytes() == before
        assert json.loads((moved / "summary.json").read_text())["made"] == 0
    finally:
        shutil.move(moved, out)


def test_a_failed_rerun_leaves_no_older_results(haze, capsys):
    """A rerun whose scoring fails (a detector command that exits 3) leaves no stress.json or report.md of the
    run before beside the new files."""
    import sys

    _, out = haze
    assert (out / "stress.json").exists()
    toy = Path(__file__).resolve().parents[1] / "toy_detector.py"
    before = (out / "stress.json").read_bytes()
    try:
        code = main(["stress", str(SPECS / "haze.toml"), "--out", str(out), "--workers", "2", "--detector-cmd",
                     f"{sys.executable} {toy} {{images}} {{out}} {out}/levels/m0/dataset 2 fail"])
        assert code != 0
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert "exited with status 3: toy: the model file is missing" in err
        assert not (out / "stress.json").exists() and not (out / "report.md").exists()
        assert not (out / "plots").exists()
    finally:  # the module's other tests read the results: score again, and it is the same
        run_stress(load_stress_spec(SPECS / "haze.toml"), out, workers=2, say=lambda _: None)
        assert (out / "stress.json").read_bytes() == before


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


@pytest.fixture(scope="module")
def radar(tmp_path_factory, ray_session):
    """The shipped radar-dropout SPEC, then two tiny runs trained on its first level (RGB only and
    concatenation, 3 iterations: a smoke of the model path, not a trained detector) scored on every
    level by a second run of the SPEC, which reuses the drives and datasets."""
    from dataclasses import replace

    from rvd.training.config import load_train_config
    from rvd.training.loop import train

    out = tmp_path_factory.mktemp("stress") / "radar"
    plan = load_stress_spec(SPECS / "radar-dropout.toml")
    run_stress(plan, out, workers=2, say=lambda _: None)
    runs = []
    for fusion in ("none", "concat"):
        config = replace(load_train_config("cpu", fusion=fusion, iterations=3), batch_size=2, num_workers=0,
                         checkpoint_every=3, log_every=1, device="cpu")
        run = tmp_path_factory.mktemp("runs") / fusion
        train(out / "levels" / "m0" / "dataset", run, config, progress=False)
        runs.append(str(run))
    messages: list[str] = []
    return run_stress(plan, out, models=runs, workers=2, say=messages.append), out, messages


def test_radar_spec_scores_models_and_their_paired_advantage_by_distance(radar):
    result, out, _ = radar
    assert result["scenario"] == "stress-distance"
    assert [lv["values"]["radar.dropout_probability"] for lv in result["levels"]] == [0.1, 0.5, 0.9]
    assert result["systems"] == ["labels", "model:none", "model:concat"]
    for level in result["levels"]:
        # the stress scenario puts vehicles in every 25 m bin from 25 m to 250 m
        depth = level["systems"]["labels"]["classes"]["vehicle"]["bins"]["depth_m"]
        assert sum(r["n_truth"] + r["n_nonperceivable"] > 0 for r in depth) >= 7
        d = level["differences"]["model:concat - model:none"]["vehicle"]
        concat = level["systems"]["model:concat"]["classes"]["vehicle"]["all"]["ap"]
        none = level["systems"]["model:none"]["classes"]["vehicle"]["all"]["ap"]
        assert d["all"]["difference"] == pytest.approx(concat - none)
        assert len(d["bins"]) == len(depth) and {"ci", "established", "verdict"} <= set(d["all"])
    report = (out / "report.md").read_text()
    assert "## Advantage model:concat - model:none: AP difference by distance (vehicle)" in report
    # both runs were trained on the first level's drives: the same traffic as every level's
    for level in result["levels"]:
        shared = level["leakage"]["model:none"]["shared"]
        assert {"scenario": "stress-distance", "seed": 1} in shared
        assert level["leakage"]["labels"] == {"known": True, "shared": []}
    assert "**Leakage:** model:none was trained on drives of the same traffic" in report


def test_hog_people_spec_a_third_party_detector_finds_taller_people_and_more_when_upsampled(tmp_path,
                                                                                           ray_session):
    """OpenCV's HOG people detector on pedestrians of the urban scenario, upsampling 1, 2, 3 (the shipped SPEC at
    its CI size): nobody under 8 px is found at any factor; at 3x it finds people of 16-64 px; and recall over
    all pedestrians grows with the factor. One drive serves every level (the knob is the detector's)."""
    out = tmp_path / "hog"
    result = run_stress(load_stress_spec(SPECS / "hog-people.toml"), out, workers=2, say=lambda _: None)
    assert [lv["values"]["detectors.hog.upsample"] for lv in result["levels"]] == [1.0, 2.0, 3.0]
    assert {lv["dataset"] for lv in result["levels"]} == {"levels/m0/dataset"}
    assert result["systems"] == ["detector", "hog"]
    rows = []
    for level in result["levels"]:
        ped = level["systems"]["hog"]["classes"]["pedestrian_cyclist"]
        rows.append({r["bin"]: r for r in ped["bins"]["height_px"]})
        assert level["systems_used"][1]["detector"]["settings"]["upsample"] == level["values"]["detectors.hog.upsample"]
        assert level["leakage"]["hog"] == {"known": True, "shared": []}
        for small in ("2-4 px", "4-8 px"):
            assert rows[-1][small]["n_truth"] > 0 and rows[-1][small]["recall_at_precision"] == 0.0
    tall = max(rows[2][b]["recall_at_precision"] or 0.0 for b in ("16-32 px", "32-64 px"))
    assert tall > 0.2
    recall = [lv["systems"]["hog"]["classes"]["pedestrian_cyclist"]["all"]["recall_at_precision"]
              for lv in result["levels"]]
    assert recall[0] <= recall[1] <= recall[2] and recall[0] < recall[2]
    report = (out / "report.md").read_text()
    assert "hog made no detection of vehicle at any level" in report
    assert (out / "plots" / "hog_pedestrian_cyclist_recall_by_height.png").stat().st_size > 1000


def test_osc_stopped_distance_spec_puts_the_stopped_truck_at_each_level_s_distance():
    """The OpenSCENARIO SPEC (docs/openscenario.md): its knob is an .xosc parameter; each level's drives
    have the truck that many metres ahead (between reference points; the whole `rvd stress` of it takes
    about 40 s here, so CI runs each level's traffic, where the knob lands)."""
    import numpy as np

    import sim

    plan = load_stress_spec(SPECS / "osc-stopped-distance.toml")
    assert plan.knobs == {"traffic.sumo.openscenario_parameters.StopDistance": [150.0, 200.0, 250.0]}
    for level, unit in zip(plan.levels, plan.generation.units, strict=True):
        sc = unit.scenario
        assert sc.openscenario_parameters()["StopDistance"] == level[next(iter(plan.knobs))]
        run = sim.run_traffic(sc.traffic, sc.ego, sc.world, 0.2, sc.seed, horizon_s=sc.horizon_s)
        heading = np.array([np.cos(run.ego_pose[0, 3]), np.sin(run.ego_pose[0, 3])])
        ahead = (run.pose[0, 0, :2] - run.ego_pose[0, :2]) @ heading - (4.0 - 1.4)  # the boxes' Center offsets
        assert ahead == pytest.approx(level[next(iter(plan.knobs))], abs=0.05)
        assert np.linalg.norm(run.velocity_mps[:, 0, :2], axis=1).max() < 1e-9  # it stands


def test_every_shipped_stress_spec_is_run_here():
    """A new SPEC under specs/stress/ must get a run in this file (what ships, runs)."""
    assert [p.name for p in STRESS_SPECS] == ["haze.toml", "hog-people.toml", "osc-stopped-distance.toml",
                                              "radar-dropout.toml"]
