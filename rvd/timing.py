"""Wall-clock seconds per stage, and each stage's share of the whole: the one stage timer.

``rvd label``'s stages (read, combine, radar, crop, write), the benchmarks and the harness's
recording stages are all timed with it::

    timer = StageTimer()
    with timer.stage("radar"):
        ...
    timer.seconds        # {"radar": 0.012, ...} seconds per stage, in the order stages first ran
    timer.total_s        # their sum
    timer.shares()       # {"radar": 0.4, ...}: each stage's fraction of total_s (or of a given wall time)
    timer.summary()      # "radar 0.01 s (40 %), crop 0.02 s (60 %)"

A stage entered again adds to its seconds (``with`` blocks of the same name accumulate). Stages
named up front (``StageTimer(("read", "write"))``) start at 0 s, so they are listed even when
they never ran. ``perf_counter`` clock; nesting stages is allowed but then they overlap and their
shares no longer add up to one.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager


class StageTimer:
    """Seconds per named stage (module docstring). ``seconds`` is a plain dict and may be read or
    extended directly (a stage timed elsewhere: ``timer.add("render", 1.5)``)."""

    def __init__(self, stages: Iterable[str] = ()) -> None:
        self.seconds: dict[str, float] = dict.fromkeys(stages, 0.0)

    def __repr__(self) -> str:
        return f"StageTimer({self.summary()})"

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the ``with`` block as stage ``name`` (added to what the stage already has)."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - start)

    def add(self, name: str, seconds: float) -> None:
        """Add ``seconds`` to stage ``name``."""
        if seconds < 0:
            raise ValueError(f"seconds: must be >= 0, got {seconds}")
        self.seconds[name] = self.seconds.get(name, 0.0) + float(seconds)

    @property
    def total_s(self) -> float:
        """The seconds of all stages together."""
        return sum(self.seconds.values())

    def shares(self, wall_s: float | None = None) -> dict[str, float]:
        """Each stage's fraction of ``wall_s`` (default: of :attr:`total_s`); 0 where there is no time at all.

        Against a measured wall time the shares add up to less than one by the untimed rest.
        """
        whole = self.total_s if wall_s is None else float(wall_s)
        return {name: (s / whole if whole > 0 else 0.0) for name, s in self.seconds.items()}

    def summary(self, wall_s: float | None = None) -> str:
        """One line: every stage with its seconds and share, e.g. ``"read 1.20 s (60 %), write 0.80 s (40 %)"``;
        with ``wall_s`` the untimed rest is added as ``other``."""
        parts = [f"{name} {s:.2f} s ({100 * share:.0f} %)"
                 for (name, s), share in zip(self.seconds.items(), self.shares(wall_s).values(), strict=True)]
        if wall_s is not None:
            rest = max(float(wall_s) - self.total_s, 0.0)
            parts.append(f"other {rest:.2f} s ({100 * rest / wall_s if wall_s > 0 else 0:.0f} %)")
        return ", ".join(parts) if parts else "no stages timed"
