"""Fixtures for rvd's tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch


@pytest.fixture(scope="module")
def one_torch_thread() -> Iterator[None]:
    """One intra-op thread for the module's tests, restored afterwards.

    CI has 2 cores and the training tests run a loader worker beside the trainer; oversubscribed
    OpenMP threads are several times slower. Restoring matters: the end-to-end test trains with
    every core.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
