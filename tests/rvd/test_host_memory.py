"""rvd.host_memory: freed host memory is reused instead of being faulted in again.

Each case runs in a fresh interpreter because the setting is process-wide and cannot be undone.
"""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                                reason="the setting exists for glibc on Linux only")

# Ten forward + backward steps of a small conv net on a 4 x 3 x 256 x 256 batch (about 170k
# pages of activations each); print the minor page faults of each of the last six steps.
_SCRIPT = """
import resource, sys
import torch
from rvd.host_memory import retain_freed_memory
applied = retain_freed_memory() if sys.argv[1] == "retain" else False
torch.manual_seed(0)
net = torch.nn.Sequential(torch.nn.Conv2d(3, 32, 3, padding=1), torch.nn.BatchNorm2d(32), torch.nn.ReLU(),
                          torch.nn.Conv2d(32, 32, 3, padding=1))
x = torch.randn(4, 3, 256, 256)
faults = []
for _ in range(10):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    net(x).square().mean().backward()
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(applied, *faults[-6:])
"""


def _faults(mode: str) -> tuple[bool, list[int]]:
    out = subprocess.run([sys.executable, "-c", _SCRIPT, mode], capture_output=True, text=True, check=True)
    applied, *faults = out.stdout.split()
    return applied == "True", [int(f) for f in faults]


def test_without_it_every_step_faults_its_activations_in_again() -> None:
    applied, faults = _faults("system")
    assert not applied
    assert min(faults) > 50_000  # measured about 164k every step


def test_retained_memory_is_reused_without_page_faults() -> None:
    applied, faults = _faults("retain")
    assert applied
    # Once the heap has grown to a step's peak most steps fault nothing. Torch's worker threads
    # allocate from glibc arenas of their own, and now and then one touches a fresh 32 MB of its
    # heap (8192 pages) a few steps late: measured over six runs, 0-2 such steps in the last six, and once
    # (a CI run of 2026-12-23) one step of five at once, 40 960 pages.
    assert sorted(faults)[len(faults) // 2] < 100
    assert sum(faults) < 100_000  # a tenth of the about 6 x 164k without it
