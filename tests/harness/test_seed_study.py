"""``rvd run --seeds``: the study per seed on the engine, and the tables as mean and spread over seeds."""

from __future__ import annotations

import json
import statistics

import numpy as np
import pytest

from harness.report import paired_markdown as report_paired_markdown
from harness.report import write_report
from harness.seed_study import mean_sd, paired_markdown, paired_over_seeds, parse_seed_list
from harness.study import pair_title, paired_differences
from rvd.atomic import write_json_atomic
from rvd.cli import main
from rvd.errors import UserError
from rvd.evaluation.coco import parse_results

CONCAT = "RGB + radar, concatenation - RGB only"


@pytest.mark.parametrize(("text", "seeds"), [("1-3", [1, 2, 3]), ("4,2", [4, 2]), ("1-2,9", [1, 2, 9]), ("7", [7])])
def test_seed_lists(text, seeds):
    assert parse_seed_list(text) == seeds


@pytest.mark.parametrize(("text", "reason"), [("3-1", "ends before it starts"), ("1,1", "more than once"),
                                              ("a", "expected an integer"), ("", "at least one seed")])
def test_bad_seed_lists_are_one_line(text, reason):
    with pytest.raises(UserError, match=reason):
        parse_seed_list(text)


@pytest.mark.parametrize(("flag", "value", "reason"), [("--ci-resamples", "0", "must be >= 1"),
                                                      ("--ci-seed", "-1", "must be >= 0")])
def test_bad_bootstrap_settings_of_rvd_run_are_one_line(tmp_path, capsys, flag, value, reason):
    assert main(["run", "ci-tiny", flag, value, "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.strip() == f"rvd run: error: {flag}: {reason}, got {value}"
    assert not (tmp_path / "out").exists()


def test_mean_sd_skips_undefined_values():
    assert mean_sd([None, None]) == (None, None, 0)
    assert mean_sd([0.5]) == (0.5, 0.0, 1)
    m, sd, n = mean_sd([0.2, None, 0.4])
    assert (round(m, 12), round(sd, 12), n) == (0.3, round(statistics.stdev([0.2, 0.4]), 12), 2)


def test_run_seeds_gives_one_study_per_seed_and_the_spread(tmp_path, ray_session, capsys):
    out = tmp_path / "study"
    assert main(["run", "ci-tiny", "--seeds", "1-2", "--seconds", "3", "--iterations", "1",
                 "--variants", "none,concat", "--ci-resamples", "300", "--ci-seed", "4", "--out", str(out),
                 "--quiet"]) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [1, 2]
    for seed in (1, 2):
        meta = json.loads((out / f"seed-{seed}" / "drive" / "meta.json").read_text())
        assert meta["seed"] == seed
        assert (out / f"seed-{seed}" / "report" / "report.md").is_file()
        for fusion in ("none", "concat"):
            assert (out / f"seed-{seed}" / "runs" / fusion / "manifest.json").is_file()
    # every cell of the summary is the mean +- sd of the seeds' own values
    per_seed = summary["per_seed"]
    md = (out / "summary.md").read_text()
    assert md in printed
    for variant in ("RGB only", "RGB + radar, concatenation"):
        values = [per_seed[str(s)]["table_iii"][variant]["vehicle"]["all"] for s in (1, 2)]
        defined = [v for v in values if v is not None]
        if len(defined) == 2:
            cell = f"{np.mean(defined):.3f} +- {statistics.stdev(defined):.3f}"
            assert f"| {variant} | {cell} |" in md.split("## Table III")[1]
    # the paired difference, per seed over its test images and over the seeds
    cell = summary["paired"][CONCAT]["auto"]["vehicle"]["small"]
    assert set(cell["per_seed"]) == {"1", "2"} and cell["over_seeds"]["n"] <= 2
    for seed in ("1", "2"):
        assert per_seed[seed]["paired"][CONCAT]["auto"]["vehicle"]["small"] == cell["per_seed"][seed]
        assert "## Paired differences" in (out / f"seed-{seed}" / "report" / "report.md").read_text()
    assert "## Paired differences: each radar variant minus RGB only" in md
    assert summary["settings"]["ci_resamples"] == 300 and summary["settings"]["ci_seed"] == 4
    assert cell["per_seed"]["1"]["resamples"] == 300 and cell["per_seed"]["1"]["seed"] == 4


class _Split:
    """What paired_differences needs of a dataset: where a split's labels and truth are."""

    def __init__(self, folder):
        self.folder = folder

    def labels_path(self, split):
        return self.folder / f"{split}-labels.json"

    def truth_path(self, split):
        return self.folder / f"{split}-truth.json"


def _coco(images):
    return {"images": [{"id": i, "width": 100, "height": 100} for i in images],
            "annotations": [{"id": k, "image_id": i, "category_id": 1, "bbox": b}
                            for k, (i, b) in enumerate(((i, b) for i, bs in images.items() for b in bs), 1)],
            "categories": [{"id": 1, "name": "vehicle"}]}


def test_paired_differences_of_the_study_and_their_report(tmp_path):
    big, small = [10, 10, 40, 20], [80, 10, 4, 4]
    images = {i: [big, small] for i in range(1, 11)}
    write_json_atomic(tmp_path / "test-labels.json", _coco(images))
    write_json_atomic(tmp_path / "test-truth.json", _coco(images))
    rgb = parse_results([{"image_id": i, "category_id": 1, "bbox": big, "score": 0.1 * i} for i in images])
    fused = parse_results([*({"image_id": i, "category_id": 1, "bbox": small, "score": 0.95} for i in images),
                           *({"image_id": i, "category_id": 1, "bbox": big, "score": 0.1 * i} for i in images)])
    paired = paired_differences(_Split(tmp_path), "test", {"none": rgb, "concat": fused}, [1], resamples=200, seed=0)
    assert list(paired) == [CONCAT] == [pair_title("concat", "none")]  # no "add": no second pair
    small_auto = paired[CONCAT]["auto"]["vehicle"]["small"]
    assert small_auto["difference"] == 1.0 and small_auto["established"] and small_auto["ci"][0] > 0
    assert set(paired[CONCAT]["truth"]["vehicle"]) == {"all", "small"}
    assert paired_differences(_Split(tmp_path), "test", {"concat": fused}, [1], resamples=10, seed=0) == {}
    # itself against itself: exactly zero, not established
    same = paired_differences(_Split(tmp_path), "test", {"none": rgb, "concat": rgb}, [1], resamples=50, seed=0)
    assert same[CONCAT]["auto"]["vehicle"]["all"]["ci"] == [0.0, 0.0]
    assert not same[CONCAT]["auto"]["vehicle"]["all"]["established"]
    md = report_paired_markdown(paired)
    assert "| RGB + radar, concatenation - RGB only | automatic labels | vehicle | small | +1.000 |" in md
    assert "the difference is established: higher" in md
    report = write_report(tmp_path / "report.md", title="t", settings={}, table_i={}, table_ii={}, table_iii={},
                          figures={}, paired=paired, paired_note="how it was done")
    text = report.read_text()
    assert "## Paired differences: each radar variant minus RGB only" in text and "how it was done" in text


def _difference(d, lo, hi):
    return {"a": None, "b": None, "difference": d, "ci": [lo, hi], "level": 0.95, "resamples": 100,
            "n_defined": 100, "seed": 0, "established": lo > 0 or hi < 0, "verdict": "v"}


def test_paired_differences_over_seeds_are_a_t_interval_of_the_seeds_differences():
    per_seed = {s: {"paired": {CONCAT: {"auto": {"vehicle": {"all": _difference(d, d - 0.1, d + 0.1),
                                                              "small": _difference(d, d - 0.01, d + 0.01)}}}}}
                for s, d in ((1, 0.10), (2, 0.12), (3, 0.11))}
    over = paired_over_seeds(per_seed)
    cell = over[CONCAT]["auto"]["vehicle"]["small"]
    assert list(cell["per_seed"]) == ["1", "2", "3"]
    o = cell["over_seeds"]
    half = 4.3027 * statistics.stdev([0.10, 0.12, 0.11]) / np.sqrt(3)
    assert o["mean"] == pytest.approx(0.11) and o["ci"] == [pytest.approx(0.11 - half), pytest.approx(0.11 + half)]
    assert o["established"] and o["n"] == 3
    md = paired_markdown(over)
    assert "seed 1: +0.100 [+0.090, +0.110]" in md
    assert "established on its own test images in 3 of 3 seed(s)" in md
    assert paired_markdown({}).startswith("No pair")
    one = paired_over_seeds({1: per_seed[1]})[CONCAT]["auto"]["vehicle"]["all"]["over_seeds"]
    assert one["ci"] is None and not one["established"]
