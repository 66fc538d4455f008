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
    """The one Ray instance of the test run: local, 2 CPUs, bound to 127.0.0.1, no dashboard.

    :class:`rvd.engine.Engine` finds it initialised and uses it as it is (never shuts it down)."""
    import ray  # a dependency of the package; imported here so that test runs without Ray-tests do not load it
    ray.init(address="local", num_cpus=2, _node_ip_address="127.0.0.1", include_dashboard=False,
             log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()
