"""COCO input decoded strictly by type (issue 16): numbers as strings, booleans, NaN and infinity, ids that do
not fit, duplicate categories, unknown categories and images in the results are refused in one line naming
the file, the entry and the field; ``--ignore-unknown-categories`` leaves unknown categories out, counted."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from coco_cases import LARGE, MEDIUM, SMALL, coco_det, coco_truth

from rvd.cli import main
from rvd.errors import DataError
from rvd.evaluation import evaluate_coco
from rvd.evaluation.coco import check_results, load_results, load_truth, parse_results, parse_truth


def _truth_text() -> str:
    return json.dumps(coco_truth({1: [LARGE, SMALL], 2: [MEDIUM]}))


def _results_text() -> str:
    return json.dumps([coco_det(1, LARGE, 0.9), coco_det(1, SMALL, 0.8), coco_det(2, MEDIUM, 0.7)])


def _evaluate(tmp_path: Path, capsys: pytest.CaptureFixture, truth: str | bytes, results: str | bytes,
              *extra: str) -> tuple[int, str, Path]:
    """``rvd evaluate --labels --detections --json`` in process: (exit status, stderr, the JSON path)."""
    gt, res, out = tmp_path / "gt.json", tmp_path / "res.json", tmp_path / "ap.json"
    for path, data in ((gt, truth), (res, results)):
        path.write_bytes(data.encode() if isinstance(data, str) else data)
    rc = main(["evaluate", "--labels", str(gt), "--detections", str(res), "--json", str(out), *extra])
    return rc, capsys.readouterr().err, out


# (which file, old text, new text, the message after "FILE: ")
CASES = [
    ("gt", "[10, 10, 40, 20]", '["11", "10", "50", "40"]', "annotations[0].bbox[0]: expected a number, got str"),
    ("gt", '"width": 100', '"width": "100"', "images[0].width: expected a number, got str"),
    ("gt", '"height": 100', '"height": true', "images[0].height: expected a number, got bool"),
    ("gt", '"image_id": 2', '"image_id": 2.0', "annotations[2].image_id: expected an integer, got float"),
    ("gt", '"id": 2, "name"', '"id": false, "name"', "categories[1].id: expected an integer, got bool"),
    ("gt", '"name": "pedestrian_cyclist"', '"name": 7', "categories[1].name: expected a string, got int"),
    ("gt", "[60, 60, 10, 10]", "[60, 60, Infinity, 10]", "annotations[2].bbox: not finite: [60.0, 60.0, inf, 10.0]"),
    ("gt", "[60, 60, 10, 10]", "[60, 60, 1e999, 10]", "annotations[2].bbox: not finite: [60.0, 60.0, inf, 10.0]"),
    ("gt", '"width": 100', '"width": NaN', "images[0]: not finite: [nan, 100.0]"),
    ("gt", '"id": 2, "width"', '"id": 99999999999999999999, "width"',
     "images[1].id: expected an integer that fits in 64 bits"),
    ("gt", '"id": 2, "name": "pedestrian_cyclist"', '"id": 1, "name": "pedestrian_cyclist"',
     "categories[1].id: category id 1 appears more than once (also categories[0])"),
    ("gt", '"name": "pedestrian_cyclist"', '"name": "vehicle"', "categories[1].name: 'vehicle' is also the name of "
                                                                "categories[0]"),
    ("gt", '"id": 2, "width"', '"id": 1, "width"', "images[1].id: image id 1 appears more than once (also images[0])"),
    ("gt", '"bbox": [10, 10, 40, 20]', '"box": [10, 10, 40, 20]', "annotations[0].bbox: missing"),
    ("gt", '"images": [', '"images": {"a": 1}, "x": [', "images: expected an array, got object"),
    ("res", '"score": 0.8', '"score": "0.8"', "results[1].score: expected a number, got str"),
    ("res", '"score": 0.7', '"score": true', "results[2].score: expected a number, got bool"),
    ("res", '"score": 0.7', '"score": null', "results[2].score: expected a number, got null"),
    ("res", '"score": 0.8', '"score": NaN', "results[1].score: not finite: nan"),
    ("res", '"score": 0.9', '"score": -Infinity', "results[0].score: not finite: -inf"),
    ("res", "[80, 10, 4, 4]", "[80, 10, 4]", "results[1].bbox: expected 4 numbers (an array [x, y, w, h])"),
    ("res", "[80, 10, 4, 4]", "[80, 10, 4, 0]", "results[1].bbox: width and height must be > 0"),
    ("res", '"category_id": 1, "bbox": [60', '"category_id": "1", "bbox": [60',
     "results[2].category_id: expected an integer, got str"),
    ("res", '"image_id": 2', '"image_id": 7', "results[2].image_id: image 7 is not among the truth's images "
                                              "(1 of 3 results are of images not in the truth)"),
    ("res", '"image_id": 1, "category_id": 1, "bbox": [80', '"image_id": 1, "category_id": 5, "bbox": [80',
     "results[1].category_id: 1 of 3 results are of categories not in the truth (ids 5); give "
     "--ignore-unknown-categories to leave them out"),
    ("res", '"score": 0.9}', '"score": 0.9', "not valid JSON (corrupt?)"),
]


@pytest.mark.parametrize(("which", "old", "new", "expected"), CASES, ids=[c[3][:40] for c in CASES])
def test_malformed_coco_is_one_line_naming_file_entry_and_field(tmp_path, capsys, which, old, new, expected):
    truth, results = _truth_text(), _results_text()
    if which == "gt":
        assert old in truth
        truth = truth.replace(old, new, 1)
    else:
        assert old in results
        results = results.replace(old, new, 1)
    rc, err, out = _evaluate(tmp_path, capsys, truth, results)
    assert rc == 1 and err.count("\n") == 1 and "Traceback" not in err
    assert f"{tmp_path / (which + '.json')}: {expected}" in err, err
    assert not out.exists()


def test_bytes_that_are_not_utf8_json_are_one_line(tmp_path, capsys):
    latin = _truth_text().replace("vehicle", "v\u00e9hicle").encode("latin-1")
    rc, err, _ = _evaluate(tmp_path, capsys, latin, _results_text())
    assert rc == 1 and "gt.json: not UTF-8 text (corrupt?): byte" in err and err.count("\n") == 1
    rc, err, _ = _evaluate(tmp_path, capsys, _truth_text(), b"\xef\xbb\xbf" + _results_text().encode())
    assert rc == 1 and "res.json: not valid JSON (corrupt?): Unexpected UTF-8 BOM" in err
    rc, err, _ = _evaluate(tmp_path, capsys, _truth_text(), b"")
    assert rc == 1 and "res.json: not valid JSON (corrupt?)" in err
    lone = _truth_text().replace("vehicle", "v\\ud800")  # valid JSON, not valid Unicode
    rc, err, _ = _evaluate(tmp_path, capsys, lone, _results_text())
    assert rc == 1 and "gt.json: categories[0].name: not valid Unicode" in err


def test_unknown_categories_are_left_out_and_counted_when_asked(tmp_path, capsys):
    known = [coco_det(1, LARGE, 0.9), coco_det(1, SMALL, 0.8), coco_det(2, MEDIUM, 0.7)]
    strays = [coco_det(1, LARGE, 0.95, cat=9), coco_det(2, MEDIUM, 0.99, cat=4), coco_det(2, SMALL, 0.5, cat=9)]
    mixed = [strays[0], known[0], strays[1], known[1], strays[2], known[2]]
    rc, err, out = _evaluate(tmp_path, capsys, _truth_text(), json.dumps(mixed))
    assert rc == 1 and "res.json: results[0].category_id: 3 of 6 results are of categories not in the truth " \
                       "(ids 9, 4)" in err
    assert not out.exists()
    rc, err, out = _evaluate(tmp_path, capsys, _truth_text(), json.dumps(mixed), "--ignore-unknown-categories")
    assert rc == 0 and err == f"rvd evaluate: {tmp_path / 'res.json'}: left out 3 of 6 results of categories " \
                              "not in the truth (ids 9, 4)\n"
    # What is scored is exactly the known results: every truth box found, first -> AP 1.
    table = json.loads(out.read_text())
    assert table == evaluate_coco(json.loads(_truth_text()), known)
    assert table["vehicle"] == {"all": 1.0, "small": 1.0, "medium": 1.0, "large": 1.0}


def test_check_results_keeps_the_file_order_of_what_it_keeps():
    truth = parse_truth(json.loads(_truth_text()))
    dets = parse_results([coco_det(2, MEDIUM, 0.7), coco_det(1, LARGE, 0.9, cat=3), coco_det(1, SMALL, 0.8)])
    kept, note = check_results(truth, dets, source="r.json", ignore_unknown_categories=True)
    assert note == "r.json: left out 1 of 3 results of categories not in the truth (ids 3)"
    assert kept.scores.tolist() == [0.7, 0.8] and kept.image_ids.tolist() == [2, 1]
    same, none = check_results(truth, kept, source="r.json")
    assert same is kept and none is None


def test_objects_in_memory_are_checked_as_strictly_as_files():
    truth = json.loads(_truth_text())
    truth["annotations"][1]["bbox"] = [80, 10, float("nan"), 4]
    with pytest.raises(DataError, match=r"^<truth>: annotations\[1\]\.bbox: not finite: \[80\.0, 10\.0, nan, 4\.0\]$"):
        parse_truth(truth)
    with pytest.raises(DataError, match=r"^<results>: results\[0\]\.score: expected a number, got numpy\.float32$"):
        parse_results([coco_det(1, LARGE, np.float32(0.5))])
    with pytest.raises(DataError, match=r"^<results>: results\[0\]\.image_id: expected an integer, got bool$"):
        parse_results([coco_det(True, LARGE, 0.5)])
    with pytest.raises(DataError, match=r"^<results>: results: expected an array, got object$"):
        parse_results({"image_id": 1})


def test_a_valid_file_decodes_to_the_same_arrays_as_its_objects(tmp_path):
    gt, res = tmp_path / "gt.json", tmp_path / "res.json"
    gt.write_text(_truth_text().replace('"width": 100', '"width": 100, "file_name": "a.png"', 1))  # extra keys pass
    res.write_text(_results_text())
    t_file, t_obj = load_truth(gt), parse_truth(json.loads(_truth_text()))
    assert t_file.categories == t_obj.categories == {1: "vehicle", 2: "pedestrian_cyclist"}
    np.testing.assert_array_equal(t_file.ann_boxes_xyxy_px, [[10, 10, 50, 30], [80, 10, 84, 14], [60, 60, 70, 70]])
    assert t_file.widths_px.dtype == np.float64 and t_file.image_ids.tolist() == [1, 2]
    d_file = load_results(res)
    assert d_file.scores.tolist() == [0.9, 0.8, 0.7] and d_file.category_ids.dtype == np.int64
    np.testing.assert_array_equal(d_file.boxes_xyxy_px, parse_results(json.loads(_results_text())).boxes_xyxy_px)
