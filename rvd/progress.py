"""The one progress-bar style: a tqdm bar on stderr, and nothing at all when stderr is not a terminal.

Every command that shows progress (``rvd label``, ``rvd train``, ``rvd evaluate``, the harness's
recording) makes its bar here::

    with progress(total=n, desc="label train", unit="frame") as bar:
        for ...:
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.3f}")      # optional

    for batch in progress(loader, total=len(batches), desc="evaluate", unit="batch"):
        ...

A bar redraws itself with carriage returns, which is right in a terminal and garbage in a log
file or a CI transcript; so the bar is disabled (tqdm's ``disable=True``: every method a no-op,
iteration passes through) unless ``enabled`` and stderr is a terminal. The style: ``desc``,
``unit``, width following the terminal (``dynamic_ncols``), left on screen when done.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any, TextIO


def is_terminal(stream: TextIO | None = None) -> bool:
    """Whether ``stream`` (default: the current ``sys.stderr``) is an interactive terminal."""
    s = sys.stderr if stream is None else stream
    try:
        return bool(s.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def progress(iterable: Iterable[Any] | None = None, *, total: int | None = None, desc: str = "",
             unit: str = "it", initial: int = 0, enabled: bool = True, stream: TextIO | None = None) -> Any:
    """A tqdm bar (module docstring): over ``iterable`` if given, else updated by hand (``bar.update(n)``).

    ``enabled=False`` (a ``--quiet`` or ``--no-progress``) or a ``stream`` (default stderr) that is
    not a terminal gives a disabled bar: the same object, drawing nothing.
    """
    from tqdm import tqdm  # imported when a bar is made: commands that show none never load it

    out = sys.stderr if stream is None else stream
    return tqdm(iterable, total=total, desc=desc or None, unit=unit, initial=initial, file=out,
                dynamic_ncols=True, leave=True, disable=not (enabled and is_terminal(out)))
