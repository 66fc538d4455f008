"""Test-suite settings shared by every package's tests."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# CI must be repeatable: the same commit gives the same examples. Locally, hypothesis explores
# afresh on every run (and remembers failures in .hypothesis/).
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("dev", deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")

#: The test files that take longest (seconds on the 2-core CI machine, pytest's ``--durations`` of a fresh-clone
#: ``.ci/run``, two runs of 2026-12-24), run first: pytest-xdist hands each worker whole files in the order collected
#: (scripts/test.sh turns off its reordering by test count, which put these few-test files last and left one
#: worker alone on them for minutes at the end). The rest keep their order. tests/test_suite_order.py checks
#: that each still exists.
LONGEST_FIRST = (
    "e2e/test_end_to_end.py",  # the study: 131-135 s
    "sim/test_motion_physics.py",  # 43-48 + 35-42 s
    "harness/test_stress.py",  # 75-79 + 28-35 s and more
    "harness/test_seed_study.py",  # 58-63 s
    "e2e/test_cross_look_study.py",  # 58-82 s
    "harness/test_generate.py",  # 33-45 + 28-30 s and more
    "rvd/test_train.py",  # 45-46 s and more
    "sim/test_sumo_backend.py",  # 41-43 s and more
    "rvd/test_ddp.py",  # 33-38 s and more
    "harness/test_check.py",
    "harness/test_drive_truth.py",
    "harness/test_pytest_plugin.py",
)
TESTS_DIR = Path(__file__).parent


def pytest_collection_modifyitems(session: pytest.Session, config: pytest.Config, items: list[pytest.Item]) -> None:
    """The files of :data:`LONGEST_FIRST` first, in its order; every other test where it was (a stable sort)."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}

    def key(item: pytest.Item) -> int:
        try:
            return rank.get(item.path.relative_to(TESTS_DIR).as_posix(), len(rank))
        except ValueError:  # a test from outside tests/ (a doctest, a plugin's example): where it was
            return len(rank)

    items.sort(key=key)


@pytest.fixture(scope="session")
def ray_session():
    """The one Ray instance of the test run, started as rvd starts its own (rvd.engine.Engine): local,
    2 CPUs, every socket on 127.0.0.1, no dashboard.

    :class:`rvd.engine.Engine` finds it initialised and uses it as it is (never shuts it down)."""
    from rvd.engine import Engine  # imports Ray when started: test runs without Ray-tests do not load it

    engine = Engine(workers=2)
    engine.start()
    yield engine._ray
    engine.close()
