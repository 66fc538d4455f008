"""Test-suite settings shared by every package's tests."""

from __future__ import annotations

import os

from hypothesis import settings

# CI must be repeatable: the same commit gives the same examples. Locally, hypothesis explores
# afresh on every run (and remembers failures in .hypothesis/).
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("dev", deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")
