"""Malformed scenario files and COCO files, generated: each is refused in one line naming the file and the key
or the entry, with a non-zero exit, no traceback and nothing written (issue 16, item 8).

The commands run in process (``rvd.cli.main``), so a traceback would be an exception failing the test;
one subprocess proves that what reaches stderr of the real command is the one line.
"""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harness.scenario import load_scenario, scenario_path
from rvd.cli import main

# function-scoped capsys is read out (and so reset) in every example
PROPERTY = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

#: ci-tiny as run (every table, defaults filled in): a valid scenario, as plain data.
BASE: dict[str, Any] = load_scenario("ci-tiny").to_dict()


def _numeric_leaves(data: dict[str, Any], prefix: str = "") -> list[tuple[str, int | None, Any]]:
    """(dotted key, list index or None, value) of every number in the scenario data."""
    out: list[tuple[str, int | None, Any]] = []
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out += _numeric_leaves(v, key)
        elif isinstance(v, list):
            out += [(key, i, x) for i, x in enumerate(v) if isinstance(x, int | float) and not isinstance(x, bool)]
        elif isinstance(v, int | float) and not isinstance(v, bool):
            out.append((key, None, v))
    return out


LEAVES = _numeric_leaves(BASE)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)  # JSON's escapes are TOML's basic-string escapes
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"


def _toml(data: dict[str, Any], header: str = "") -> str:
    """``data`` as TOML (scalars and arrays first, then a [table] per dict), enough for scenario data."""
    lines = [f"[{header}]"] if header else []
    lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    text = "\n".join(lines) + "\n"
    for k, v in data.items():
        if isinstance(v, dict):
            text += _toml(v, f"{header}.{json.dumps(k)}" if header else json.dumps(k))
    return text


def test_the_toml_writer_gives_back_the_scenario(tmp_path: Path) -> None:
    path = tmp_path / "again.toml"
    path.write_text(_toml(BASE))
    assert load_scenario(path).to_dict() == BASE
    assert len(LEAVES) > 100 and ("traffic.tick_s", None, 0.1) in LEAVES


#: A wrong value for a number, and a word of the reason (int fields, float fields).
WRONG: dict[str, Any] = {
    "string": (str, "got str"),
    "boolean": (lambda v: True, "got boolean"),
    "nan": (lambda v: math.nan, "nan"),
    "infinity": (lambda v: math.inf, "inf"),
    "-infinity": (lambda v: -math.inf, "-inf"),
    "table": (lambda v: {"value": v}, "a table"),
    "array": (lambda v: [v, v], "an array"),
}


def _set(data: dict[str, Any], key: str, index: int | None, value: Any) -> None:
    *tables, last = key.split(".")
    for t in tables:
        data = data[t]
    if index is None:
        data[last] = value
    else:
        data[last][index] = value


@PROPERTY
@given(leaf=st.sampled_from(LEAVES), kind=st.sampled_from(sorted(WRONG)))
def test_a_scenario_with_a_wrong_number_is_refused_naming_the_key(tmp_path_factory: pytest.TempPathFactory,
                                                                   capsys: pytest.CaptureFixture,
                                                                   leaf: tuple[str, int | None, Any],
                                                                   kind: str) -> None:
    key, index, value = leaf
    if kind == "array" and index is not None:
        kind = "table"  # an array in an array is a TOML array of arrays; a table is as wrong
    make, word = WRONG[kind]
    data = copy.deepcopy(BASE)
    _set(data, key, index, make(value))
    folder = tmp_path_factory.mktemp("scenario")
    path = folder / "bad.toml"
    path.write_text(_toml(data))
    assert main(["scenarios", "--check", str(path)]) == 2
    out, err = capsys.readouterr()
    name = key if index is None else f"{key}[{index}]"
    assert out == "" and err.count("\n") == 1, err
    assert err.startswith(f"rvd scenarios: error: {path}: {name}: ") and word in err, err
    # Recording it fails the same way, before anything is written.
    drive = folder / "drive"
    assert main(["simulate", str(path), "--out", str(drive), "--seconds", "1", "--quiet"]) == 2
    _, err = capsys.readouterr()
    assert err.startswith(f"rvd simulate: error: {path}: {name}: ") and err.count("\n") == 1, err
    assert sorted(p.name for p in folder.iterdir()) == ["bad.toml"]


@PROPERTY
@given(position=st.floats(0, 1), junk=st.binary(min_size=1, max_size=6), cut=st.integers(0, 12))
def test_a_scenario_file_with_broken_bytes_is_one_line_or_still_valid(tmp_path_factory: pytest.TempPathFactory,
                                                                        capsys: pytest.CaptureFixture,
                                                                        position: float, junk: bytes, cut: int) -> None:
    text = scenario_path("ci-tiny").read_bytes()
    at = int(position * len(text))
    path = tmp_path_factory.mktemp("bytes") / "broken.toml"
    path.write_bytes(text[:at] + junk + text[at + cut:])
    rc = main(["scenarios", "--check", str(path)])
    out, err = capsys.readouterr()
    if rc == 0:  # the bytes landed in a comment or a string: a valid scenario still
        assert out.startswith(f"ok  {path}") and err == ""
    else:
        assert rc == 2 and out == "" and err.count("\n") == 1, err
        assert err.startswith(f"rvd scenarios: error: {path}: "), err


# --------------------------------------------------------------------------------------------------
# COCO files
# --------------------------------------------------------------------------------------------------

@st.composite
def _coco(draw: st.DrawFn) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Valid COCO truth (1-4 images of 100 x 80 px, 0-3 boxes each, two categories) and 1-6 results on it."""
    n = draw(st.integers(1, 4))
    box = st.tuples(st.integers(0, 60), st.integers(0, 50), st.integers(1, 40), st.integers(1, 30)).map(list)
    images = [{"id": 10 + i, "width": 100, "height": 80, "file_name": f"{i}.png"} for i in range(n)]
    anns = [{"id": k, "image_id": 10 + i, "category_id": draw(st.sampled_from([1, 2])), "bbox": draw(box)}
            for k, i in enumerate(draw(st.lists(st.integers(0, n - 1), max_size=3 * n)))]
    truth = {"images": images, "annotations": anns,
             "categories": [{"id": 1, "name": "vehicle"}, {"id": 2, "name": "pedestrian_cyclist"}]}
    results = [{"image_id": 10 + draw(st.integers(0, n - 1)), "category_id": draw(st.sampled_from([1, 2])),
                "bbox": draw(box), "score": draw(st.floats(0, 1))} for _ in range(draw(st.integers(1, 6)))]
    return truth, results


#: kind -> (the wrong value given the right one, a word of the reason); for numbers and for ids.
NUMBER_WRONG = {"string": (str, "expected a number, got str"),
                "boolean": (lambda v: False, "expected a number, got bool"),
                "null": (lambda v: None, "expected a number, got null"),
                "nan": (lambda v: math.nan, "not finite"), "infinity": (lambda v: -math.inf, "not finite"),
                "missing": (None, "missing")}
ID_WRONG = {"string": (str, "expected an integer, got str"),
            "boolean": (lambda v: True, "expected an integer, got bool"),
            "float": (float, "expected an integer, got float"),
            "huge": (lambda v: 2**64 + v, "expected an integer that fits in 64 bits"),
            "missing": (None, "missing")}


def _mutations(truth: dict[str, Any], results: list[dict[str, Any]]) -> list[tuple[str, str, int, str, int | None]]:
    """Every place a value can be made wrong: (file, list, entry, field, item of bbox or None)."""
    places = [("gt", "images", k, f, None) for k in range(len(truth["images"])) for f in ("id", "width", "height")]
    places += [("gt", "annotations", k, f, None) for k in range(len(truth["annotations"]))
               for f in ("image_id", "category_id")]
    places += [("gt", "annotations", k, "bbox", j) for k in range(len(truth["annotations"])) for j in range(4)]
    places += [("gt", "categories", k, "id", None) for k in range(2)]
    places += [("res", "results", k, f, None) for k in range(len(results))
               for f in ("image_id", "category_id", "score")]
    places += [("res", "results", k, "bbox", j) for k in range(len(results)) for j in range(4)]
    return places


def _run_evaluate(folder: Path, capsys: pytest.CaptureFixture, truth: Any, results: Any) -> tuple[int, str, Path]:
    gt, res, out = folder / "gt.json", folder / "res.json", folder / "ap.json"
    gt.write_text(json.dumps(truth))  # NaN and Infinity as the literals Python's json writes
    res.write_text(json.dumps(results))
    rc = main(["evaluate", "--labels", str(gt), "--detections", str(res), "--json", str(out)])
    captured = capsys.readouterr()
    return rc, captured.err, out


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=_coco(), data=st.data())
def test_a_coco_file_with_a_wrong_value_is_refused_naming_the_entry(tmp_path_factory: pytest.TempPathFactory,
                                                                    capsys: pytest.CaptureFixture,
                                                                    case: tuple[dict, list],
                                                                    data: st.DataObject) -> None:
    truth, results = case
    folder = tmp_path_factory.mktemp("coco")
    rc, err, out = _run_evaluate(folder, capsys, truth, results)
    assert rc == 0 and out.exists(), err  # the valid pair is scored
    out.unlink()
    file, table, k, field, item = data.draw(st.sampled_from(_mutations(truth, results)))
    is_id = field in ("id", "image_id", "category_id")
    kind = data.draw(st.sampled_from(sorted(ID_WRONG if is_id else NUMBER_WRONG)))
    make, reason = (ID_WRONG if is_id else NUMBER_WRONG)[kind]
    truth, results = copy.deepcopy(truth), copy.deepcopy(results)
    entry = (truth[table] if file == "gt" else results)[k]
    if make is None:
        del entry[field]
    elif item is None:
        entry[field] = make(entry[field])
    else:
        entry[field][item] = make(entry[field][item])
    rc, err, out = _run_evaluate(folder, capsys, truth, results)
    assert rc == 1 and err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{folder / (file + '.json')}: {table}[{k}]" in err and reason in err, err
    assert not out.exists()


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=_coco(), data=st.data())
def test_coco_results_or_categories_that_do_not_match_the_truth_are_refused(
        tmp_path_factory: pytest.TempPathFactory, capsys: pytest.CaptureFixture, case: tuple[dict, list],
        data: st.DataObject) -> None:
    truth, results = copy.deepcopy(case[0]), copy.deepcopy(case[1])
    k = data.draw(st.integers(0, len(results) - 1))
    wrong = data.draw(st.sampled_from(["image", "category", "duplicate name", "duplicate id"]))
    if wrong == "image":
        results[k]["image_id"] = 99
        expected = f"res.json: results[{k}].image_id: image 99 is not among the truth's images"
    elif wrong == "category":
        results[k]["category_id"] = 7
        expected = f"res.json: results[{k}].category_id: 1 of {len(results)} results are of categories not in the truth"
        for other in results[:k] + results[k + 1:]:
            other["category_id"] = 1
    elif wrong == "duplicate name":
        truth["categories"][1]["name"] = "vehicle"
        expected = "gt.json: categories[1].name: 'vehicle' is also the name of categories[0]"
    else:
        truth["categories"][1]["id"] = 1
        truth["annotations"] = [a for a in truth["annotations"] if a["category_id"] == 1]
        expected = "gt.json: categories[1].id: category id 1 appears more than once (also categories[0])"
    folder = tmp_path_factory.mktemp("match")
    rc, err, out = _run_evaluate(folder, capsys, truth, results)
    assert rc == 1 and err.count("\n") == 1 and expected in err, err
    assert not out.exists()


def test_no_traceback_reaches_the_real_command_s_stderr(tmp_path: Path) -> None:
    nan = tmp_path / "nan.toml"
    nan.write_text(scenario_path("ci-tiny").read_text().replace("tick_s = 0.1", "tick_s = nan"))
    latin = tmp_path / "latin.toml"
    latin_bytes = scenario_path("ci-tiny").read_bytes().replace(b"CI: 3-lane", b"CI: 3-l\xe9ne")
    latin.write_bytes(latin_bytes)
    at = latin_bytes.index(0xE9)
    proc = subprocess.run([sys.executable, "-m", "rvd", "scenarios", "--check", str(nan), str(latin)],
                          capture_output=True, text=True, check=False, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [
        f"rvd scenarios: error: {nan}: traffic.tick_s: must be a finite number, got nan",
        f"rvd scenarios: error: {latin}: -: not UTF-8 text: byte {at}: "
        "invalid continuation byte"]
