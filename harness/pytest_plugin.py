"""rvd's pytest plugin (registered through the ``pytest11`` entry point ``rvd``): cached drives, datasets and checks.

Installed with rvd, it is active in every pytest run of that environment (``-p no:rvd`` turns it off). The
fixtures are factories, session-scoped, backed by the drive cache (:mod:`harness.check.cache`: keyed by the
scenario as run and the code that makes it, so the same drive is recorded once across test files, test
sessions and pytest-xdist workers)::

    def test_my_labelling_change_keeps_the_labels_on_the_truth(rvd_dataset):
        ds = open_dataset(rvd_dataset("ci-tiny", seeds=[8], seconds=10))
        ...

- ``rvd_drive(scenario, seed=None, seconds=None, overrides=None) -> Path``: a complete drive (read-only by
  convention: it is shared);
- ``rvd_dataset(scenario, seeds=None, seconds=None, overrides=None, settings=None) -> Path``: those drives
  labelled (``settings`` a :class:`rvd.labelling.pipeline.LabelSettings`), cached by the drives, the settings
  and all of rvd's source;
- ``rvd_check(suite, baseline, update=False) -> CheckOutcome``: ``rvd check`` run into a fresh temporary folder
  (``exit_code``, ``payload`` the parsed ``check.json``, ``markdown`` the text of ``check.md``, ``out``);
- ``rvd_cache_dir``: the cache folder: ``--rvd-cache DIR``, else ``$RVD_CACHE_DIR``, else
  ``$XDG_CACHE_HOME/rvd`` or ``~/.cache/rvd``.

docs/ci.md has a complete example test.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("rvd", "rvd's drive cache")
    group.addoption("--rvd-cache", metavar="DIR", default=None,
                    help="the drive cache of the rvd_drive / rvd_dataset fixtures (default $RVD_CACHE_DIR, else "
                         "~/.cache/rvd)")


@dataclass(frozen=True)
class CheckOutcome:
    """What ``rvd_check`` gives: the exit code ``rvd check`` would have, ``check.json`` parsed, ``check.md``."""

    exit_code: int
    payload: dict[str, Any]
    markdown: str
    out: Path

    def metric(self, name: str, case: str | None = None) -> dict[str, Any]:
        """The ``check.json`` row of metric ``name`` (of ``case``, when the suite has several)."""
        for row in self.payload["metrics"]:
            if row["metric"] == name and (case is None or row["case"] == case):
                return row
        raise KeyError(f"no metric {name!r} in the check of {self.payload['suite']!r}")


@pytest.fixture(scope="session")
def rvd_cache_dir(pytestconfig: pytest.Config) -> Path:
    """The drive cache folder (module docstring)."""
    from harness.check.cache import cache_root

    opt = pytestconfig.getoption("--rvd-cache")
    path = Path(opt) if opt else cache_root()
    path.mkdir(parents=True, exist_ok=True)
    return path


def _scenario(scenario: str | Path, seed: int | None, seconds: float | None, overrides: Mapping[str, Any] | None
              ) -> Any:
    from harness.scenario import load_scenario

    base = load_scenario(scenario, dict(overrides or {}))
    return base.with_overrides(seconds=seconds, seed=seed)


@pytest.fixture(scope="session")
def rvd_drive(rvd_cache_dir: Path) -> Callable[..., Path]:
    """``rvd_drive(scenario, seed=None, seconds=None, overrides=None)``: the cached drive (module docstring)."""
    from harness.check.cache import cached_drive

    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

    def make(scenario: str | Path, seed: int | None = None, seconds: float | None = None,
             overrides: Mapping[str, Any] | None = None) -> Path:
        return cached_drive(_scenario(scenario, seed, seconds, overrides), root=rvd_cache_dir)

    return make


@pytest.fixture(scope="session")
def rvd_dataset(rvd_cache_dir: Path, rvd_drive: Callable[..., Path]) -> Callable[..., Path]:
    """``rvd_dataset(scenario, seeds=None, seconds=None, overrides=None, settings=None)``: the cached dataset."""
    from harness.check.cache import cached_dataset

    def make(scenario: str | Path, seeds: Sequence[int] | None = None, seconds: float | None = None,
             overrides: Mapping[str, Any] | None = None, settings: Any = None) -> Path:
        drives = [rvd_drive(scenario, s, seconds, overrides) for s in (seeds or [None])]
        return cached_dataset(drives, settings, root=rvd_cache_dir)

    return make


@pytest.fixture(scope="session")
def rvd_check(tmp_path_factory: pytest.TempPathFactory, rvd_cache_dir: Path) -> Callable[..., CheckOutcome]:
    """``rvd_check(suite, baseline, update=False)``: the check's outcome (module docstring)."""
    from harness.check.run import run_check
    from harness.check.suite import load_suite

    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

    def run(suite: str | Path, baseline: str | Path, update: bool = False) -> CheckOutcome:
        out = tmp_path_factory.mktemp("rvd-check")
        previous = os.environ.get("RVD_CACHE_DIR")
        os.environ["RVD_CACHE_DIR"] = str(rvd_cache_dir)
        try:
            result = run_check(load_suite(suite), baseline, out, update=update, say=lambda _m: None)
        finally:
            if previous is None:
                os.environ.pop("RVD_CACHE_DIR", None)
            else:
                os.environ["RVD_CACHE_DIR"] = previous
        payload = json.loads((out / "check.json").read_text())
        return CheckOutcome(result.exit_code, payload, (out / "check.md").read_text(), out)

    return run
