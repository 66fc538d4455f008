"""The whole study on the tiny CI scenario, on the real code path, checked against the truth.

simulate (sim + sensors; the drive from the test run's drive cache, shared with the smoke suite's check)
-> label (rvd) -> train the RGB + radar (concatenation) detector for a hundred iterations at batch 4 -> evaluate
against the automatic labels and the truth -> report.
Nothing is mocked and nothing is skipped. It takes about a minute and a half on one of 2 cores.

The floors are documented in docs/end-to-end.md: measured with the CPU setting (ci-tiny, seed 8) at batch 4,
the concatenation model scores AP 0.308 against the truth and 0.446 against the automatic labels
after 100 iterations (0.292 and 0.339 after 60 at batch 8; 0.391 and 0.501 after 100 at the config's batch 16);
the floors sit at about two thirds of that, so the test fails when the pipeline breaks, not when a number moves
a little.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from harness.scenario import load_scenario
from harness.study import StudySettings, run_study

ITERATIONS = 100
#: The global batch: a quarter of the cpu config's 16, for a study of about 2 minutes in CI (docs/end-to-end.md).
BATCH = 4
SETTINGS = StudySettings(variants=("concat",), iterations=ITERATIONS, batch_size=BATCH)
#: AP (vehicles, all sizes, IoU 0.5, test split) the trained RGB + radar model must reach.
FLOOR_AP_AGAINST_TRUTH = 0.20
FLOOR_AP_AGAINST_AUTO_LABELS = 0.30

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory, rvd_drive) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("study")
    scenario = load_scenario("ci-tiny")
    # The drive from the suite's drive cache (the smoke suite's very drive: recorded once per test run); the
    # study finds it complete and of this scenario, and labels, trains and evaluates on it.
    shutil.copytree(rvd_drive("ci-tiny"), out / "drive")
    result = run_study(scenario, out, SETTINGS, progress=False, say=SAID.append)
    return out, result


#: What the study's first run said (its expected duration first, then its stages).
SAID: list[str] = []


def test_the_study_says_its_expected_duration_first_and_keeps_its_speeds(study: tuple[Path, object]) -> None:
    from harness.study_estimate import SpeedRecord, stage_key

    assert SAID[0].startswith("expected duration: "), SAID[:3]
    assert "simulate: 0 s (already complete)" in SAID[1]  # the drive came from the cache
    assert "train RGB + radar, concatenation" in SAID[3] and " s, " in SAID[3]
    assert next(i for i, m in enumerate(SAID) if m.startswith("[1/")) > 3  # before the stages
    speeds = SpeedRecord.load().speeds  # CACHE/speeds.json, shared by the suite: present, not compared
    for key in ("label/ci-tiny", stage_key("train", config=f"cpu@batch{BATCH}", fusion="concat"), "evaluate/ci-tiny",
                "report/ci-tiny"):
        assert speeds.get(key, 0) > 0, key


def test_combined_labels_beat_wide_only_against_the_truth(study: tuple[Path, object]) -> None:
    _, result = study
    wide = result.table_i["(a) wide-angle detections vs truth"]
    combined = result.table_i["(b) combined detections vs truth"]
    assert combined["all"] > wide["all"] + 0.1
    # Most of all on small objects, which the wide camera's detector misses (paper VI-A).
    assert combined["small"] > wide["small"] + 0.1
    assert combined["small"] - wide["small"] >= combined["all"] - wide["all"] - 0.05


def test_trained_radar_model_is_above_its_floor(study: tuple[Path, object]) -> None:
    _, result = study
    variant = "RGB + radar, concatenation"
    assert result.table_iii[variant]["vehicle"]["all"] >= FLOOR_AP_AGAINST_TRUTH
    assert result.table_ii[variant]["vehicle"]["all"] >= FLOOR_AP_AGAINST_AUTO_LABELS


def test_every_table_gives_its_interval_as_computed_and_written(study: tuple[Path, object]) -> None:
    out, result = study
    variant = "RGB + radar, concatenation"
    text = result.report.read_text()
    for key, rows in (("table_i", result.table_i), ("table_ii", {variant: result.table_ii[variant]["vehicle"]}),
                      ("table_iii", {variant: result.table_iii[variant]["vehicle"]})):
        for row, aps in rows.items():
            lo, hi = result.intervals[key][row]["all"]
            assert 0.0 <= lo <= hi <= 1.0 and hi - lo < 0.5
            assert f"{aps['all']:.3f} [{lo:.3f}, {hi:.3f}]" in text
    written = json.loads(next((out / "runs" / "concat" / "eval").glob("*/test-truth/ci.json")).read_text())
    assert written["vehicle"]["ci95"]["all"] == result.intervals["table_iii"][variant]["all"]


def test_report_holds_the_tables_figures_and_settings(study: tuple[Path, object]) -> None:
    out, result = study
    text = result.report.read_text()
    for heading in ("Table I", "Table II", "Table III", "Settings and seeds", "Example frames", "Label sizes"):
        assert heading in text
    assert f"{result.table_iii['RGB + radar, concatenation']['vehicle']['all']:.3f}" in text
    assert f'"seed": {load_scenario("ci-tiny").seed}' in text
    for line in text.splitlines():
        if line.startswith("!["):
            figure = (result.report.parent / line.split("](")[1].rstrip(")")).resolve()
            assert figure.is_file() and figure.stat().st_size > 1000, figure
    assert (out / "runs" / "concat" / "model.pt").is_file()
    # Portable outputs: no text the study wrote names the folder it ran in (the report, run.json, manifests...).
    where = [str(out), str(out.resolve())]
    for f in out.rglob("*"):
        if f.is_file() and f.suffix in (".json", ".md", ".jsonl", ".txt", ".toml"):
            text = f.read_text(errors="replace")
            assert not any(w in text for w in where), f"{f.relative_to(out)} holds an absolute path"


def test_rerun_resumes_every_stage_and_gives_the_same_numbers(study: tuple[Path, object]) -> None:
    out, first = study
    messages: list[str] = []
    again = run_study(load_scenario("ci-tiny"), out, SETTINGS, progress=False, say=messages.append)
    assert sum("complete, reused" in m for m in messages) == 2  # the drive and the dataset
    assert again.table_i == first.table_i
    assert again.table_ii == first.table_ii
    assert again.table_iii == first.table_iii
