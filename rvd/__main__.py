"""``python -m rvd``: the ``rvd`` command (so that ``torchrun ... -m rvd train ...`` starts it in each process)."""

from __future__ import annotations

import sys

from rvd.cli import main

if __name__ == "__main__":
    sys.exit(main())
