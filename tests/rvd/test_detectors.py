"""The detector interface (docs/detectors.md): three routes give the same figures; boxes reach the dataset's frame;
refusals are one line and write nothing; scoring writes into no input; results are strict JSON.

One 3 s ci-tiny drive and its dataset serve the file. The toy detector (tests/toy_detector.py) moves the
truth's boxes by k px, so its recall by box height has a closed form: a 2 px move of both corners keeps IoU
>= 0.5 for boxes of 32 px and more and drops it below 0.5 for boxes of 2-4 px.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import pytest

from rvd.cli import main

TOY = Path(__file__).resolve().parents[1] / "toy_detector.py"


def _strict(text: str) -> Any:
    def refuse(name: str) -> Any:
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("detectors")
    drives = root / "drives"
    drive, dataset = drives / "tiny", root / "dataset"
    assert main(["simulate", "ci-tiny", "--out", str(drive), "--seconds", "3", "--seed", "8", "--quiet"]) == 0
    assert main(["label", str(drive), "--out", str(dataset), "--quiet"]) == 0
    results = root / "toy.json"
    sys.path.insert(0, str(TOY.parent))
    from toy_detector import shifted_results

    results.write_text(json.dumps(shifted_results(dataset, 2.0)))
    return {"root": root, "drives": drives, "drive": drive, "dataset": dataset, "results": results}


def _evaluate(work: dict[str, Path], out: Path, *extra: str) -> dict[str, Any]:
    args = ["evaluate", str(work["dataset"]), "--binned", "--ci", "--resamples", "50", "--split", "all",
            "--out", str(out), *extra]
    assert main(args) == 0
    return _strict((out / "evaluation.json").read_text())


def test_the_three_routes_give_identical_figures_and_the_closed_form(work, tmp_path):
    ds = str(work["dataset"])
    cmd = f"{sys.executable} {TOY} {{images}} {{out}} {ds} 2"
    ev = _evaluate(work, tmp_path / "ev",
                   "--detector", "tests.toy_detector:shifted_truth", "--detector-arg", f"dataset='{ds}'",
                   "--detector-arg", "k=2", "--detector-cmd", cmd, "--detections", f"toy-file={work['results']}")
    systems = ev["systems"]
    assert set(systems) == {"toy-shift", "command", "toy-file"}
    assert systems["toy-shift"] == systems["command"] == systems["toy-file"]
    vehicle = systems["toy-shift"]["classes"]["vehicle"]
    rows = {r["bin"]: r for r in vehicle["bins"]["height_px"]}
    assert vehicle["all"]["n_truth"] > 20
    for label in ("32-64 px", "64+ px"):
        if rows[label]["n_truth"]:
            assert rows[label]["recall_at_precision"] == 1.0
    if rows["2-4 px"]["n_truth"]:
        assert rows["2-4 px"]["recall_at_precision"] == 0.0
    # the paired difference of two identical systems is exactly zero, never established
    d = ev["differences"]["command - toy-shift"]["vehicle"]["all"]
    assert d["difference"] == 0.0 and not d["established"]
    assert ev["leakage"]["toy-shift"] == {"known": True, "shared": []}
    assert ev["leakage"]["toy-file"] == {"known": False, "shared": []}


def test_camera_a_frames_reach_the_dataset_frame(work, tmp_path, monkeypatch):
    """A detector on camera A's full frames that returns the drive's own truth boxes finds every truth box of the
    dataset: the crop and downscale of its boxes are the dataset's."""
    monkeypatch.setenv("TOY_DRIVES", str(work["drives"]))
    ev = _evaluate(work, tmp_path / "ev", "--detector", "tests.toy_detector:camera_a_truth")
    vehicle = ev["systems"]["toy-camera-a"]["classes"]["vehicle"]["all"]
    assert vehicle["n_truth"] > 20 and vehicle["n_tp"] == vehicle["n_truth"]


def test_the_command_route_sees_the_camera_frames_too(work, tmp_path):
    """--detector-input camera_a writes A's full frames; the manifest names them with their calibration."""
    seen = tmp_path / "seen.json"
    script = tmp_path / "copy_manifest.py"
    script.write_text("import json, shutil, sys\nshutil.copy(sys.argv[1] + '/manifest.json', sys.argv[3])\n"
                      "open(sys.argv[2], 'w').write('[]')\n")
    ev = _evaluate(work, tmp_path / "ev", "--detector-cmd", f"{sys.executable} {script} {{images}} {{out}} {seen}",
                   "--detector-input", "camera_a")
    manifest = json.loads(seen.read_text())
    assert manifest["input"] == "camera_a" and manifest["images"]
    assert {e["camera"] for e in manifest["images"]} == {"A"}
    assert manifest["images"][0]["width"] == 640  # ci-tiny's camera A at half resolution: 1280 / 2
    assert set(manifest["calibration"]) == {"tiny"}
    assert ev["systems"]["command"]["classes"]["vehicle"]["all"]["n_tp"] == 0


@pytest.mark.parametrize(("extra", "message"), [
    ("bad-image", "command: results: results[9].image_id: image 987654 is not in the input manifest"),
    ("bad-class", "category 7 is not one of the manifest's categories"),
    ("fail", "exited with status 3: toy: the model file is missing"),
])
def test_a_command_with_bad_results_is_refused_in_one_line_and_writes_nothing(work, tmp_path, capsys, extra,
                                                                                message):
    ds = str(work["dataset"])
    cmd = f"{sys.executable} {TOY} {{images}} {{out}} {ds} 2 {extra}"
    out = tmp_path / "ev"
    assert main(["evaluate", ds, "--binned", "--detector-cmd", cmd, "--out", str(out)]) != 0
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and message in err
    assert not out.exists()


@pytest.mark.parametrize(("args", "message"), [
    (["--detector", "no_such_module_xyz:make"], "module 'no_such_module_xyz' does not import"),
    (["--detector", "json:no_such_factory"], "json has no callable 'no_such_factory'"),
    (["--detector", "json:dumps"], "the factory failed"),
    (["--detector", "collections:OrderedDict"], "name: expected a short name"),
    (["--detector", "nocolon"], "expected module:factory"),
    (["--detections", "toy=/nonexistent/results.json"], "/nonexistent/results.json: missing"),
    (["--detector-cmd", "echo {images}"], "must contain {images} and {out}"),
    (["--detector-cmd", "/nonexistent/detect {images} {out}"], "command not found"),
])
def test_a_bad_detector_is_one_line_and_writes_nothing(work, tmp_path, capsys, args, message):
    out = tmp_path / "ev"
    assert main(["evaluate", str(work["dataset"]), "--binned", *args, "--out", str(out)]) != 0
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and message in err
    assert not out.exists()


def test_results_naming_images_the_dataset_lacks_are_refused(work, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"image_id": 99999, "category_id": 1, "bbox": [0, 0, 4, 4], "score": 0.5}]))
    assert main(["evaluate", str(work["dataset"]), "--detections", f"x={bad}"]) != 0
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "results[0].image_id: image 99999 is not one of the dataset's images" in err


def _tree(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(folder.rglob("*"))}


@pytest.fixture(scope="module")
def run(work, tmp_path_factory):
    """A 2-iteration RGB-only run on the dataset: enough to score, not to detect."""
    from dataclasses import replace

    from rvd.training.config import load_train_config
    from rvd.training.loop import train

    config = replace(load_train_config("cpu", fusion="none", iterations=2), batch_size=2, num_workers=0,
                     checkpoint_every=2, log_every=1, device="cpu")
    out = tmp_path_factory.mktemp("run") / "none"
    train(work["dataset"], out, config, progress=False)
    return out


def test_a_run_is_scored_without_writing_into_it(work, run, tmp_path, monkeypatch):
    before = _tree(run)
    for path in run.rglob("*"):
        path.chmod(0o555 if path.is_dir() else 0o444)
    run.chmod(0o555)
    try:
        monkeypatch.chdir(tmp_path)
        assert main(["evaluate", str(run), str(work["dataset"]), "--against", "truth"]) == 0
        ev = _evaluate(work, tmp_path / "ev", "--model", str(run))
    finally:
        for path in [run, *run.rglob("*")]:
            path.chmod(0o755 if path.is_dir() else 0o644)
    assert _tree(run) == before
    assert list((tmp_path / "eval" / run.name).glob("*/test-truth/ap.json"))
    # trained on this very drive: its traffic is the scored frames'
    assert ev["leakage"]["model:none"]["shared"] == [{"scenario": "ci-tiny", "seed": 8}]
    # no absolute path in what evaluation writes
    assert not [p for p in (tmp_path / "eval").rglob("*.json") if str(tmp_path) in p.read_text()]


def test_evaluate_on_a_missing_run_says_so_and_creates_nothing(work, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    missing = tmp_path / "no-such-run"
    assert main(["evaluate", str(missing), str(work["dataset"])]) != 0
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(missing) in err
    assert not missing.exists() and not (tmp_path / "eval").exists()


def test_evaluate_refuses_a_dataset_of_another_radar_encoding(work, run, tmp_path, capsys, monkeypatch):
    from rvd.labelling.pipeline import LabelSettings, label_drives
    from rvd.labelling.radar_channels import RadarChannelSettings

    other = tmp_path / "other"
    label_drives([work["drive"]], other, LabelSettings(radar=RadarChannelSettings(range_max_m=100.0)))
    monkeypatch.chdir(tmp_path)
    assert main(["evaluate", str(run), str(other)]) != 0
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "radar_encoding.range_max_m: the run was trained on 200.0" in err
    assert str(run) in err and str(other) in err
    assert not (tmp_path / "eval").exists()


def test_a_dataset_records_its_drives_relative_to_itself(work, tmp_path):
    """Moved together, a dataset still finds its drives (the camera-frame detectors and KITTI need them)."""
    import shutil

    from rvd.dataset import open_dataset

    moved = tmp_path / "moved"
    shutil.copytree(work["root"] / "drives", moved / "drives")
    shutil.copytree(work["dataset"], moved / "dataset")
    ds = open_dataset(moved / "dataset")
    assert ds.manifest["drives"][0]["path"] == "../drives/tiny"
    assert ds.drive_path(0) == moved / "drives" / "tiny"
    assert str(tmp_path) not in (moved / "dataset" / "manifest.json").read_text()

