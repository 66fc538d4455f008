"""COCO input and output with clear errors, the file form of `rvd evaluate`, the plots."""

from __future__ import annotations

import json

import numpy as np
import pytest
from coco_cases import LARGE, SMALL, coco_det, coco_truth

from rvd.atomic import write_json_atomic
from rvd.cli import main
from rvd.errors import DataError
from rvd.evaluation import evaluate_coco, pr_curves_coco
from rvd.evaluation.coco import load_results, parse_results, parse_truth, results_to_json
from rvd.evaluation.plots import plot_compare_runs


def test_coco_errors_name_the_field():
    with pytest.raises(DataError, match=r"annotations\[0\]\.bbox: width and height must be > 0"):
        parse_truth(coco_truth({1: [[0, 0, 0, 5]]}))
    bad = coco_truth({1: [LARGE]})
    del bad["images"][0]["height"]
    with pytest.raises(DataError, match=r"images\[0\]\.height: missing"):
        parse_truth(bad)
    with pytest.raises(DataError, match=r"results\[1\]\.score: missing"):
        parse_results([coco_det(1, LARGE, 0.5), {"image_id": 1, "category_id": 1, "bbox": LARGE}])
    with pytest.raises(DataError, match=r"results\[0\]\.bbox: expected 4 number"):
        parse_results([coco_det(1, [1, 2, 3], 0.5)])
    with pytest.raises(DataError, match="not among the truth's images"):
        evaluate_coco(coco_truth({1: [LARGE]}), [coco_det(7, LARGE, 0.5)])


def test_evaluate_command_prints_and_writes_the_table(tmp_path, capsys):
    gt = tmp_path / "gt.json"
    res = tmp_path / "res.json"
    out = tmp_path / "ap.json"
    gt.write_text(json.dumps(coco_truth({1: [LARGE, SMALL]})))
    res.write_text(json.dumps([coco_det(1, [60, 60, 30, 30], 0.9), coco_det(1, LARGE, 0.8)]))
    assert main(["evaluate", "--labels", str(gt), "--detections", str(res), "--json", str(out),
                 "--plot", str(tmp_path / "pr.png")]) == 0
    table = json.loads(out.read_text())
    assert table["vehicle"] == {"all": pytest.approx(0.25), "small": 0.0, "medium": None, "large": 0.5}
    assert table["pedestrian_cyclist"]["all"] is None
    printed = capsys.readouterr().out
    assert "vehicle" in printed and "0.250" in printed
    assert (tmp_path / "pr_vehicle.png").stat().st_size > 1000
    res.write_text("[{")
    assert main(["evaluate", "--labels", str(gt), "--detections", str(res)]) == 1
    assert "res.json: not valid JSON" in capsys.readouterr().err


def test_results_round_trip_through_json(tmp_path):
    boxes = np.array([[1.0, 2.0, 11.5, 7.25], [3.0, 3.0, 4.0, 9.0]])
    results = results_to_json([5, 6], [1, 2], boxes, [0.75, 0.5])
    assert results[0] == {"image_id": 5, "category_id": 1, "bbox": [1.0, 2.0, 10.5, 5.25], "score": 0.75}
    path = write_json_atomic(tmp_path / "r.json", results)
    parsed = load_results(path)
    np.testing.assert_allclose(parsed.boxes_xyxy_px, boxes)
    assert parsed.image_ids.tolist() == [5, 6] and parsed.scores.tolist() == [0.75, 0.5]
    with pytest.raises(DataError, match=r"nope\.json: missing"):
        load_results(tmp_path / "nope.json")


def test_compare_plot_is_written(tmp_path):
    truth = coco_truth({1: [LARGE, SMALL]})
    a = pr_curves_coco(truth, [coco_det(1, LARGE, 0.9)])["vehicle"]
    b = pr_curves_coco(truth, [coco_det(1, LARGE, 0.9), coco_det(1, SMALL, 0.8)])["vehicle"]
    out = plot_compare_runs({"RGB": a, "RGB + radar": b}, tmp_path / "cmp.png", title="vehicle")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_empty_truth_and_results_parse_and_score_as_null() -> None:
    from rvd.evaluation import evaluate_coco
    from rvd.evaluation.coco import parse_results, parse_truth

    truth = {"images": [{"id": 1, "width": 10, "height": 10}], "annotations": [],
             "categories": [{"id": 1, "name": "vehicle"}]}
    assert parse_truth(truth).ann_boxes_xyxy_px.shape == (0, 4)
    assert parse_results([]).boxes_xyxy_px.shape == (0, 4)
    # No truth in any category: AP is null, with or without detections.
    assert evaluate_coco(truth, [])["vehicle"]["all"] is None
    one = [{"image_id": 1, "category_id": 1, "bbox": [1, 1, 2, 2], "score": 0.5}]
    assert evaluate_coco(truth, one)["vehicle"]["small"] is None


def test_evaluate_ci_prints_and_writes_intervals_beside_the_values(tmp_path, capsys):
    gt = tmp_path / "gt.json"
    res = tmp_path / "res.json"
    gt.write_text(json.dumps(coco_truth({1: [LARGE, SMALL], 2: [LARGE], 3: [SMALL], 4: [LARGE]})))
    res.write_text(json.dumps([coco_det(1, [60, 60, 30, 30], 0.9), coco_det(1, LARGE, 0.8),
                               coco_det(2, LARGE, 0.7), coco_det(3, SMALL, 0.6)]))
    plain = tmp_path / "plain.json"
    assert main(["evaluate", "--labels", str(gt), "--detections", str(res), "--json", str(plain)]) == 0
    plain_out = capsys.readouterr().out
    out = tmp_path / "ci.json"
    assert main(["evaluate", "--labels", str(gt), "--detections", str(res), "--json", str(out), "--ci",
                 "--resamples", "300", "--ci-seed", "5"]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith(plain_out.rstrip("\n"))  # the table as before, then the intervals
    assert "95 % intervals (bootstrap over 4 images, 300 resamples, seed 5, percentile)" in printed
    table, before = json.loads(out.read_text()), json.loads(plain.read_text())
    for name, row in before.items():
        assert {s: table[name][s] for s in row} == row  # the values are where they were
    ci = table["vehicle"]["ci95"]
    assert ci["medium"] is None and ci["all"][0] <= table["vehicle"]["all"] <= ci["all"][1]
    assert table["vehicle"]["ci"]["resamples"] == 300 and table["vehicle"]["ci"]["seed"] == 5
    assert table["vehicle"]["ci"]["images"] == 4
    assert f"[{ci['all'][0]:.3f}, {ci['all'][1]:.3f}]" in printed
    assert table["pedestrian_cyclist"]["ci95"]["all"] is None
    # the same seed gives the same intervals
    again = tmp_path / "again.json"
    assert main(["evaluate", "--labels", str(gt), "--detections", str(res), "--json", str(again), "--ci",
                 "--resamples", "300", "--ci-seed", "5"]) == 0
    assert json.loads(again.read_text()) == table
    capsys.readouterr()


@pytest.mark.parametrize(("extra", "message"), [(["--resamples", "10"], "only with --ci"),
                                                (["--ci-seed", "1"], "only with --ci"),
                                                (["--ci", "--resamples", "0"], "--resamples: must be >= 1")])
def test_evaluate_ci_options_are_checked(tmp_path, capsys, extra, message):
    gt = tmp_path / "gt.json"
    res = tmp_path / "res.json"
    gt.write_text(json.dumps(coco_truth({1: [LARGE]})))
    res.write_text(json.dumps([coco_det(1, LARGE, 0.8)]))
    assert main(["evaluate", "--labels", str(gt), "--detections", str(res), *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


@pytest.mark.usefixtures("one_torch_thread")
def test_evaluate_run_with_ci_writes_the_intervals_beside_the_table(tmp_path, capsys):
    # A trained run loads torch: the tiny dataset and training of tests/rvd/test_train.py.
    from test_train import H, W, write_dataset

    dataset = write_dataset(tmp_path / "ds", n=(2, 1, 3))
    cfg = tmp_path / "tiny.toml"
    cfg.write_text('iterations = 1\nbatch_size = 2\nnum_workers = 0\ncheckpoint_every = 1\nlog_every = 1\n'
                   f'device = "cpu"\n[model]\ninput_width_px = {W}\ninput_height_px = {H}\n')
    run = tmp_path / "run"
    assert main(["train", str(dataset), "--out", str(run), "--fusion", "none", "--config", str(cfg)]) == 0
    out = tmp_path / "ap.json"
    root = tmp_path / "evaluations"
    assert main(["evaluate", str(run), str(dataset), "--against", "truth", "--json", str(out), "--ci",
                 "--resamples", "50", "--out", str(root)]) == 0
    printed = capsys.readouterr().out
    assert "95 % intervals (bootstrap over 3 images, 50 resamples, seed 0, percentile)" in printed
    table = json.loads(out.read_text())
    from rvd.evaluation.run_scoring import eval_dir

    plain = json.loads((eval_dir(run, dataset, root) / "test-truth" / "ap.json").read_text())
    assert {s: table["vehicle"][s] for s in plain["vehicle"]} == plain["vehicle"]
    assert json.loads((eval_dir(run, dataset, root) / "test-truth" / "ci.json").read_text()) == table
    assert set(table["vehicle"]["ci95"]) == {"all", "small", "medium", "large"}
