"""The suite's order (tests/conftest.py): the longest files first, and each named one still exists."""

from __future__ import annotations

import pytest

from tests.conftest import LONGEST_FIRST, TESTS_DIR


def test_every_file_run_first_exists_and_is_named_once() -> None:
    missing = [name for name in LONGEST_FIRST if not (TESTS_DIR / name).is_file()]
    assert not missing, f"tests/conftest.py LONGEST_FIRST names files that are gone: {missing}"
    assert len(set(LONGEST_FIRST)) == len(LONGEST_FIRST)


def test_the_collection_starts_with_the_longest_files(request: pytest.FixtureRequest) -> None:
    items = request.session.items
    if not any(item.path.relative_to(TESTS_DIR).as_posix() == LONGEST_FIRST[0] for item in items):
        pytest.skip(f"a run without {LONGEST_FIRST[0]}: the order of the whole suite is not in it")
    seen = []
    for item in items:
        name = item.path.relative_to(TESTS_DIR).as_posix()
        if not seen or seen[-1] != name:
            seen.append(name)
    present = [name for name in LONGEST_FIRST if any(name == s for s in seen)]
    assert seen[:len(present)] == present
