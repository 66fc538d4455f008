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


def test_the_documented_example_runs_under_xdist_with_one_cache(pytester, rvd_cache_dir, monkeypatch):
    """The example, as a user runs it: two xdist workers, the suite's own drive cache (its 20 s drive is the smoke
    suite's, shared with the other test files). Its 10 s drive is recorded once, then served."""
    from harness.check.cache import drive_key
    from harness.scenario import load_scenario

    shutil.copy(EXAMPLE, pytester.path / "test_example.py")
    shutil.copytree(REPO / "suites", pytester.path / "suites")  # the gate test reads the suite from the rootdir
    pytester.makeini("[pytest]\n")  # the rootdir: a user's repository
    monkeypatch.setenv("RVD_CACHE_DIR", str(rvd_cache_dir))
    result = pytester.runpytest_subprocess("-p", "xdist", "-n", "2", "-q")
    result.assert_outcomes(passed=3)
    scenario = load_scenario("ci-tiny").with_overrides(seconds=10, seed=8)
    drive = rvd_cache_dir / "drives" / f"ci-tiny-s8-{drive_key(scenario)[:16]}"
    assert (drive / "manifest.json").is_file()
    stamp = (drive / "manifest.json").stat().st_mtime_ns
    monkeypatch.delenv("RVD_CACHE_DIR")  # the option instead of the environment
    again = pytester.runpytest_subprocess(f"--rvd-cache={rvd_cache_dir}", f"--rootdir={pytester.path}", "-q", "-k",
                                          "long_camera")
    again.assert_outcomes(passed=1)
    assert (drive / "manifest.json").stat().st_mtime_ns == stamp  # served, not recorded again
    assert not list((rvd_cache_dir / "drives").glob("*.partial"))  # two workers, one maker per entry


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
