"""``python -m rvd``: the ``rvd`` command (so that ``torchrun ... -m rvd train ...`` starts it in each process)."""

from __future__ import annotations

from rvd.cli import entry

if __name__ == "__main__":
    entry()
