"""rvd's pytest plugin: the documented example test runs as a user's would (the entry point, two xdist workers, one
drive cache), drives are recorded once and served from the cache afterwards, and the recorder never imports the
code the cache key leaves out."""

from __future__ import annotations

import ast
import shutil
from pathlib import Path

from harness.check.cache import DOWNSTREAM, REPO

pytest_plugins = ["pytester"]
EXAMPLE = REPO / "docs" / "examples" / "test_my_labelling.py"


def test_the_documented_example_runs_under_xdist_with_one_cache(pytester, tmp_path):
    cache = tmp_path / "cache"
    shutil.copy(EXAMPLE, pytester.path / "test_example.py")
    for d in ("suites",):  # the example's gate test reads the suite from the rootdir
        shutil.copytree(REPO / d, pytester.path / d)
    result = pytester.runpytest_subprocess("-p", "xdist", "-n", "2", "--rvd-cache", str(cache), "-q")
    result.assert_outcomes(passed=3)
    drives = sorted(p.name for p in (cache / "drives").iterdir())
    assert len([d for d in drives if d.startswith("ci-tiny-s8-")]) == 2  # 10 s (the example) and 20 s (the suite)
    datasets = list((cache / "datasets").iterdir())
    assert len(datasets) == 2  # the default settings and the stricter threshold, the same drive
    again = pytester.runpytest_subprocess("--rvd-cache", str(cache), "-q", "-k", "long_camera")
    again.assert_outcomes(passed=1)
    assert sorted(p.name for p in (cache / "drives").iterdir()) == drives  # served, not recorded again


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return {n for n in out if n.split(".")[0] in ("rvd", "sim", "sensors", "harness")}


def _file_of(module: str) -> Path | None:
    p = REPO / Path(*module.split("."))
    if p.with_suffix(".py").is_file():
        return p.with_suffix(".py")
    if (p / "__init__.py").is_file():
        return p / "__init__.py"
    return None


def test_the_recorder_never_imports_what_the_drive_key_leaves_out():
    """Every module reachable from the recorder by any import (also inside functions) is covered by the drive
    cache's key: none is one of harness.check.cache.DOWNSTREAM."""
    todo = ["harness.recording", "harness.scenario"]  # what cached_drive runs
    seen: set[str] = set()
    while todo:
        f = _file_of(todo.pop())
        if f is None or str(f) in seen:
            continue
        seen.add(str(f))
        for module in _imports(f):
            todo.append(module)
    reached = sorted(Path(f).relative_to(REPO).as_posix() for f in seen)
    assert "sensors/radar.py" in reached and "rvd/drive.py" in reached
    assert [f for f in reached if f.startswith(DOWNSTREAM)] == []
