"""``rvd check``: the shipped smoke suite passes on its committed baseline, catches injected faults, tells a changed
world from a worse system, and refuses bad input in one line (exit 2, nothing written)."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from harness.check.baseline import read_baseline
from harness.check.compare import IMPROVED, REGRESSION, UNCHANGED, verdict
from harness.check.metrics import weighted_stat
from harness.check.mutations import MUTATIONS, WORLD_MUTATIONS, mutated_copy, mutation, run_mutation
from harness.check.suite import load_suite
from rvd.cli import main
from rvd.evaluation.bootstrap import image_resamples

REPO = Path(__file__).resolve().parents[2]
SMOKE = REPO / "suites" / "smoke.toml"
SMOKE_BASELINE = REPO / "suites" / "smoke.baseline.npz"

TINY_SUITE = """
name = "tiny"
[check]
resamples = 1000
world = "{world}"
[cases.short]
scenario = "ci-tiny"
seeds = [8]
seconds = 4.0
[systems.labels]
builtin = "labels"
[metrics]
"ap/labels/vehicle/all" = {{ tolerance = 0.02 }}
"radar/range_error_m/p95" = {{ tolerance = 0.05 }}
"radar/range_rate_error_mps/p95" = {{ tolerance = 0.05 }}
"""


def _check(capsys, *args: str) -> tuple[int, str]:
    code = main(["check", *map(str, args)])
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    code = main(["check", str(SMOKE), "--baseline", str(SMOKE_BASELINE), "--out", str(out)])
    return code, json.loads((out / "check.json").read_text()), (out / "check.md").read_text()


def test_the_smoke_suite_passes_on_its_committed_baseline_with_paired_zero_differences(smoke):
    code, payload, md = smoke
    assert code == 0, md
    assert payload["world"]["changed"] == {}
    gated = [m for m in payload["metrics"] if m["gated"]]
    assert len(gated) >= 20 and payload["summary"]["gated_rows"] == len(gated)
    for m in gated:  # the same code on the same drives: every difference is exactly zero, every comparison paired
        assert m["paired"] and m["verdict"] in ("unchanged", "no value"), m
        assert m["difference"] in (0.0, None), m
    # the truth-based figures are what they must be on this drive: labels beat the wide camera (Table I)
    row = {m["metric"]: m for m in payload["metrics"]}
    assert row["label_quality/combined_vs_truth/vehicle/all"]["now"] > row["label_quality/wide_vs_truth/vehicle/all"][
        "now"] + 0.1
    assert row["transfer/within_bound"]["now"] >= 0.95  # eq. 3's bound holds on the truth
    assert "**PASS**" in md and "byte for byte" in md


@pytest.mark.parametrize("name", [m.name for m in MUTATIONS])
def test_the_smoke_suite_catches_each_injected_fault(name):
    run = run_mutation(mutation(name), SMOKE, SMOKE_BASELINE)
    assert run.exit_code == 1, run.check_md
    assert "**REGRESSION**" in run.check_md and "byte for byte" in run.check_md  # the world is the same: paired


def test_the_unchanged_copy_passes_as_the_control():
    run = run_mutation(None, SMOKE, SMOKE_BASELINE)
    assert run.exit_code == 0, run.check_md


def test_a_simulator_change_is_the_world_changing_named_by_part(tmp_path):
    for world in ("unpaired", "strict"):
        (tmp_path / f"{world}.toml").write_text(TINY_SUITE.format(world=world))
    baseline = tmp_path / "tiny.npz"
    assert main(["check", str(tmp_path / "unpaired.toml"), "--baseline", str(baseline), "--update", "--out",
                 str(tmp_path / "u")]) == 0
    m = WORLD_MUTATIONS[0]
    run = run_mutation(m, tmp_path / "unpaired.toml", baseline)
    assert run.exit_code == 1, run.check_md  # the radar's range error doubled: established, unpaired
    assert "THE WORLD CHANGED" in run.check_md
    line = next(ln for ln in run.check_md.splitlines() if ln.startswith("| short |") and "s8" in ln)
    assert line.endswith("| radar |")  # only the radar's files differ: traffic, frames and truth are the same
    regressed = [ln for ln in run.check_md.splitlines() if "**REGRESSION**" in ln]
    assert len(regressed) == 1 and "radar/range_error_m/p95" in regressed[0]
    strict = run_mutation(m, tmp_path / "strict.toml", baseline)
    assert strict.exit_code == 2 and "**REFUSED**" in strict.check_md


def test_update_writes_the_same_evidence_and_what_moved(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(TINY_SUITE.format(world="unpaired"))
    b1, b2 = tmp_path / "b1.npz", tmp_path / "b2.npz"

    def update(b: Path) -> int:
        return main(["check", str(tmp_path / "s.toml"), "--baseline", str(b), "--update", "--out", str(tmp_path / "o")])

    assert update(b1) == 0 and update(b2) == 0
    suite = load_suite(tmp_path / "s.toml")
    (h1, e1), (h2, e2) = (read_baseline(b, suite_name="tiny", suite_sha256=suite.identity(), cases=["short"])
                          for b in (b1, b2))
    assert h1["cases"]["short"]["drives"] == h2["cases"]["short"]["drives"]  # the same drive, part by part
    a1, a2 = e1["short"].arrays, e2["short"].arrays
    assert sorted(a1) == sorted(a2) and all(np.array_equal(a1[k], a2[k], equal_nan=True) for k in a1)
    assert not list(tmp_path.glob("*.tmp*"))  # written atomically: no temporary left
    capsys.readouterr()
    assert update(b1) == 0
    assert "0 metric rows moved" in capsys.readouterr().err  # nothing moved (the timings are not in this suite)


# --------------------------------------------------------------------------------------------------
# Bad input: one line, exit 2, nothing written
# --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("edit", "key"), [
    (('scenario = "ci-tiny"', 'scenario = "no-such-scenario"'), "cases.short.scenario"),
    (('builtin = "labels"', 'builtin = "lables"'), "systems.labels.builtin"),
    (('"ap/labels/vehicle/all"', '"ap/nobody/vehicle/all"'), "metrics.ap/nobody/vehicle/all"),
    (('"ap/labels/vehicle/all"', '"apx/labels/vehicle/all"'), "metrics.apx/labels/vehicle/all"),
    (("tolerance = 0.02", "tolerance = -1"), "tolerance"),
    (('world = "unpaired"', 'world = "lenient"'), "check.world"),
])
def test_a_bad_suite_is_one_line_naming_the_key(tmp_path, capsys, edit, key):
    text = TINY_SUITE.format(world="unpaired").replace(*edit)
    (tmp_path / "s.toml").write_text(text)
    code, err = _check(capsys, tmp_path / "s.toml", "--baseline", SMOKE_BASELINE, "--out", tmp_path / "o")
    assert code == 2 and len(err.strip().splitlines()) == 1 and key in err and "s.toml" in err, err
    assert not (tmp_path / "o").exists()


def _rewrite(src: Path, dst: Path, header_edit) -> None:
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(dst, "w") as out:
        for n in z.namelist():
            data = z.read(n)
            if n == "baseline.json":
                h = json.loads(data)
                header_edit(h)
                data = json.dumps(h).encode()
            out.writestr(n, data)


@pytest.mark.parametrize(("make", "key"), [
    ("missing", "no baseline there"),
    ("corrupt", "not a readable check baseline"),
    ("version", "version: format version 99"),
    ("suite", "suite: a baseline of suite 'other'"),
    ("cases", "suite_sha256"),
])
def test_a_bad_baseline_is_one_line_naming_the_file_and_key(tmp_path, capsys, make, key):
    bad = tmp_path / "bad.npz"
    if make == "corrupt":
        bad.write_bytes(SMOKE_BASELINE.read_bytes()[:5000])
    elif make != "missing":
        edits = {"version": lambda h: h.update(version=99), "suite": lambda h: h.update(suite="other"),
                 "cases": lambda h: h.update(suite_sha256="0" * 64)}
        _rewrite(SMOKE_BASELINE, bad, edits[make])
    code, err = _check(capsys, SMOKE, "--baseline", bad, "--out", tmp_path / "o")
    assert code == 2 and len(err.strip().splitlines()) == 1 and key in err and "bad.npz" in err, err
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------------------------------
# The rule
# --------------------------------------------------------------------------------------------------

def test_weighted_statistics_are_those_of_the_duplicated_data():
    rng = np.random.default_rng(3)
    v, unit = rng.normal(size=50), rng.integers(0, 10, size=50)
    w = image_resamples(10, 20, seed=1)
    for b in range(20):
        dup = np.repeat(v, w[b, unit])
        got = weighted_stat(v, unit, w[b:b + 1], "mean")[0]
        assert got == pytest.approx(dup.mean())
        assert weighted_stat(v, unit, w[b:b + 1], "p50")[0] == np.sort(dup)[int(np.ceil(0.5 * dup.size)) - 1]


def test_the_rule_needs_the_tolerance_and_the_interval():
    tight, wide = np.full(100, -0.2) + np.linspace(-0.01, 0.01, 100), np.linspace(-0.5, 0.1, 100)
    assert verdict(-0.2, tight, 0.05, 0.95)[0] == REGRESSION
    assert verdict(-0.2, tight, 0.3, 0.95)[0] == UNCHANGED  # within the tolerance
    assert verdict(-0.2, wide, 0.05, 0.95)[0] == UNCHANGED  # not established: the interval reaches zero
    assert verdict(0.2, -tight, 0.05, 0.95)[0] == IMPROVED  # reported, never failed
    assert verdict(-0.2, None, 0.05, 0.95)[0] == REGRESSION  # no resamples (a timing): the tolerance alone


def test_a_neutral_change_alarms_at_most_at_the_stated_rate():
    """Two independent samples of one distribution, compared unpaired, 400 times at a one-sided 2.5 %: the
    false-alarm rate stays near its bound (percentile bootstrap, 60 units)."""
    rng = np.random.default_rng(0)
    alarms = 0
    for trial in range(400):
        a, b = rng.normal(size=60), rng.normal(size=60)
        unit = np.arange(60)
        wa, wb = image_resamples(60, 400, seed=2 * trial), image_resamples(60, 400, seed=2 * trial + 1)
        g = weighted_stat(b, unit, np.ones((1, 60), np.int32), "mean")[0] - weighted_stat(
            a, unit, np.ones((1, 60), np.int32), "mean")[0]
        g_res = weighted_stat(b, unit, wb, "mean") - weighted_stat(a, unit, wa, "mean")
        alarms += verdict(float(g), g_res, 0.0, 0.95)[0] == REGRESSION
    assert alarms / 400 <= 0.05


def test_every_mutation_still_applies_to_the_code(tmp_path):
    for m in (*MUTATIONS, *WORLD_MUTATIONS):
        dest = mutated_copy(m, tmp_path / m.name)
        assert m.new in (dest / m.file).read_text()


def test_the_documented_suite_validates(tmp_path):
    text = (REPO / "docs" / "ci.md").read_text().split("```toml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "doc.toml").write_text(text)
    suite = load_suite(tmp_path / "doc.toml")
    assert [c.name for c in suite.cases] == ["tiny"] and suite.case("tiny").units[0].overrides
    assert [m.key for m in suite.metrics][-1] == "timing/label_ratio" and not suite.metrics[-1].gate


def test_the_ci_recipe_sets_up_as_the_readme_and_runs_the_committed_suite():
    yaml = pytest.importorskip("yaml", reason="the workflow is YAML (pyyaml comes with ray)")
    workflow = yaml.safe_load((REPO / "docs" / "examples" / "github-workflow.yml").read_text())
    runs = [s.get("run", "") for s in workflow["jobs"]["check"]["steps"]]
    assert "bash scripts/setup.sh" in runs and "bash scripts/setup.sh" in (REPO / "README.md").read_text()
    gate = next(r for r in runs if "rvd check" in r)
    suite, baseline = gate.split()[2], gate.split()[4]
    assert (REPO / suite).is_file() and (REPO / baseline).is_file()
    uses = [s.get("uses", "") for s in workflow["jobs"]["check"]["steps"]]
    assert any(u.startswith("actions/cache") for u in uses) and any(u.startswith("actions/upload-artifact")
                                                                     for u in uses)


ROUTES_SUITE = """
name = "routes"
[check]
resamples = 200
[cases.train]
scenario = "ci-tiny"
seeds = [9]
seconds = 4.0
score = false
[cases.short]
scenario = "ci-tiny"
seeds = [8]
seconds = 4.0
[systems.trained]
train = {{ fusion = "concat", config = "cpu", iterations = 2 }}
train_case = "train"
[systems.hog]
factory = "rvd.detectors.opencv_hog:people_detector"
args = {{ upsample = 1.0 }}
[systems.cmd]
command = "{python} -c 'import sys; open(sys.argv[2], \\"w\\").write(\\"[]\\")' {{images}} {{out}}"
[metrics]
"ap/trained/vehicle/all" = {{ tolerance = 0.02 }}
"ap/hog/pedestrian_cyclist/all" = {{ tolerance = 0.02 }}
"recall/cmd/vehicle/all" = {{ tolerance = 0.02 }}
"""


def test_every_system_route_runs_trained_in_process_and_command(tmp_path):
    import sys

    (tmp_path / "r.toml").write_text(ROUTES_SUITE.format(python=sys.executable))
    base = tmp_path / "r.npz"
    assert main(["check", str(tmp_path / "r.toml"), "--baseline", str(base), "--update", "--out", str(tmp_path / "u")]
                ) == 0
    assert (tmp_path / "u" / "work" / "runs" / "trained" / "model.pt").is_file()
    assert main(["check", str(tmp_path / "r.toml"), "--baseline", str(base), "--out", str(tmp_path / "o")]) == 0
    rows = {m["metric"]: m for m in json.loads((tmp_path / "o" / "check.json").read_text())["metrics"]}
    assert rows["recall/cmd/vehicle/all"]["now"] == 0.0  # the command reports nothing: recall 0, not an error
    assert rows["ap/trained/vehicle/all"]["now"] is not None and rows["ap/trained/vehicle/all"]["paired"]
    # the same run named as a model (a folder relative to the suite) scores the same on the same images
    shutil.copytree(tmp_path / "u" / "work" / "runs" / "trained", tmp_path / "runs" / "concat")
    (tmp_path / "m.toml").write_text(MODEL_SUITE)
    assert main(["check", str(tmp_path / "m.toml"), "--baseline", str(tmp_path / "m.npz"), "--update", "--out",
                 str(tmp_path / "mo")]) == 0
    m_id = load_suite(tmp_path / "m.toml").identity()
    ev = read_baseline(tmp_path / "m.npz", suite_name="model", suite_sha256=m_id, cases=["short"])[1]
    base = read_baseline(base, suite_name="routes", suite_sha256=load_suite(tmp_path / "r.toml").identity(),
                         cases=["short"])[1]
    for k in ("image", "boxes", "score"):
        assert np.array_equal(ev["short"].arrays[f"det.run.{k}"], base["short"].arrays[f"det.trained.{k}"])


MODEL_SUITE = """
name = "model"
[cases.short]
scenario = "ci-tiny"
seeds = [8]
seconds = 4.0
[systems.run]
model = "runs/concat"
[metrics]
"ap/run/vehicle/all" = { tolerance = 0.02 }
"""

GENERATION_SPEC = """
seconds = 3.0
[[drives]]
scenario = "ci-tiny"
name = "gen"
seeds = [8]
[drives.overrides]
"cameras.haze_visibility_m" = [800.0, 800.0]
"""


def test_a_case_may_be_a_generation_spec(tmp_path):
    (tmp_path / "gen.toml").write_text(GENERATION_SPEC)
    (tmp_path / "s.toml").write_text('[cases.g]\nspec = "gen.toml"\n[systems.labels]\nbuiltin = "labels"\n'
                                     '[metrics]\n"ap/labels/vehicle/all" = { tolerance = 0.02 }\n')
    suite = load_suite(tmp_path / "s.toml")
    assert [u.name for u in suite.case("g").units] == ["gen-s8"]
    assert suite.case("g").units[0].scenario.to_dict()["cameras"]["haze_visibility_m"] == [800.0, 800.0]
    base = tmp_path / "b.npz"
    for update in (True, False):
        args = ["check", str(tmp_path / "s.toml"), "--baseline", str(base), "--out", str(tmp_path / "o")]
        assert main(args + (["--update"] if update else [])) == 0
    payload = json.loads((tmp_path / "o" / "check.json").read_text())
    assert payload["metrics"][0]["paired"] and payload["metrics"][0]["difference"] == 0.0


def test_a_training_case_that_shares_traffic_with_a_scored_case_is_refused(tmp_path, capsys):
    import sys

    (tmp_path / "r.toml").write_text(ROUTES_SUITE.format(python=sys.executable).replace("seeds = [9]", "seeds = [8]"))
    code, err = _check(capsys, tmp_path / "r.toml", "--baseline", tmp_path / "r.npz", "--out", tmp_path / "o")
    assert code == 2 and "systems.trained.train_case" in err and "shares traffic" in err, err


def test_two_checks_give_the_same_rows_but_the_timings(smoke, tmp_path):
    _, first, _ = smoke
    assert main(["check", str(SMOKE), "--baseline", str(SMOKE_BASELINE), "--out", str(tmp_path)]) == 0
    again = json.loads((tmp_path / "check.json").read_text())

    def rows(p):
        return [m for m in p["metrics"] if not m["metric"].startswith("timing/")]

    assert rows(again) == rows(first) and again["world"] == first["world"]
