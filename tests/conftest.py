"""Test-suite settings shared by every package's tests."""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

# CI must be repeatable: the same commit gives the same examples. Locally, hypothesis explores
# afresh on every run (and remembers failures in .hypothesis/).
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("dev", deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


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
