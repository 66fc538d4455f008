"""The one progress style: a tqdm bar on a terminal, a line every 30 s in a log.

Every command that shows progress (``rvd label``, ``rvd train``, ``rvd evaluate``, ``rvd generate``,
the harness's recording, detectors run through the interface) makes it here::

    with progress(total=n, desc="label train", unit="frame") as bar:
        for ...:
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.3f}")      # optional

    for batch in progress(loader, total=len(batches), desc="evaluate", unit="batch"):
        ...

On a terminal it is a tqdm bar on stderr (``desc``, ``unit``, width following the terminal, left on
screen when done). A bar redraws itself with carriage returns, which is garbage in a log file or a CI
transcript; so when stderr is not a terminal it is a :class:`LogProgress` instead: one plain line at
least every :data:`LOG_INTERVAL_S` seconds (``RVD_PROGRESS_INTERVAL`` overrides it), from a timer thread,
so that a step that takes minutes (a first training step, Ray starting) still shows the command alive::

    train concat: 120/3000 it (4 %), 1.93 it/s, ETA 25 min, elapsed 62 s [loss=3.412, img_s=15.4]

and, if it printed any, a last line when it ends. A command that ends within the interval prints
nothing. ``enabled=False`` (``--quiet``) prints nothing either way.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
import weakref
from collections.abc import Iterable, Iterator
from typing import Any, TextIO

#: Seconds between two lines of a :class:`LogProgress` (stderr not a terminal).
LOG_INTERVAL_S = 30.0
INTERVAL_VARIABLE = "RVD_PROGRESS_INTERVAL"


def is_terminal(stream: TextIO | None = None) -> bool:
    """Whether ``stream`` (default: the current ``sys.stderr``) is an interactive terminal."""
    s = sys.stderr if stream is None else stream
    try:
        return bool(s.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def log_interval_s() -> float:
    """:data:`LOG_INTERVAL_S`, or ``$RVD_PROGRESS_INTERVAL`` (seconds, > 0) where set."""
    text = os.environ.get(INTERVAL_VARIABLE)
    if not text:
        return LOG_INTERVAL_S
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value > 0):
        from rvd.errors import UserError

        raise UserError(f"{INTERVAL_VARIABLE}: must be a positive number of seconds, got {text!r}")
    return value


def format_duration(seconds: float) -> str:
    """``42 s``, ``7.5 min``, ``2.3 h``: two significant figures are what a progress line needs."""
    if seconds < 100:
        return f"{seconds:.0f} s"
    if seconds < 6000:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def _plural(unit: str) -> str:
    if unit in ("it", "") or unit.endswith("s"):
        return unit
    return unit + ("es" if unit.endswith(("sh", "ch", "x")) else "s")


class LogProgress:
    """A progress for a log: tqdm's surface as rvd uses it (``update``, ``set_postfix``, ``set_description``,
    ``total``, ``n``, ``close``, a context manager, iteration) printing :meth:`line` to ``stream`` every
    ``interval`` seconds from a daemon thread (module docstring)."""

    def __init__(self, iterable: Iterable[Any] | None, *, total: int | None, desc: str, unit: str, initial: int,
                 stream: TextIO, interval: float) -> None:
        self.iterable, self.total, self.n = iterable, total, initial
        if self.total is None and iterable is not None and hasattr(iterable, "__len__"):
            self.total = len(iterable)  # type: ignore[arg-type]
        self.desc, self.unit, self.interval = desc, unit, interval
        self._initial, self._postfix, self._stream = initial, "", stream
        self._t0 = time.monotonic()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.lines = 0
        # The thread holds the bar weakly: one dropped without close() stops printing when it is collected.
        self._thread = threading.Thread(target=_beat, args=(weakref.ref(self), self._stop, interval),
                                        name=f"progress {desc}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ tqdm's surface
    def update(self, n: int = 1) -> None:
        with self._lock:
            self.n += n

    def set_postfix(self, ordered_dict: dict[str, Any] | None = None, refresh: bool = True, **kwargs: Any) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        with self._lock:
            self._postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        with self._lock:
            self._postfix = s

    def set_description(self, desc: str | None = None, refresh: bool = True) -> None:
        with self._lock:
            self.desc = desc or ""

    def refresh(self) -> None:
        """tqdm redraws here; a log line waits for its interval."""

    def close(self) -> None:
        """Stop the timer; if it printed any line, print the last one (the final count and rate)."""
        if self._stop.is_set():
            return
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join()
        if self.lines:
            self._print(final=True)

    def __enter__(self) -> LogProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[Any]:
        try:
            for item in self.iterable or ():
                yield item
                self.update(1)
        finally:
            self.close()

    def __len__(self) -> int:
        return int(self.total or 0)

    # ------------------------------------------------------------------ the line
    def line(self, *, final: bool = False) -> str:
        """``DESC: N/TOTAL UNITS (P %), RATE UNIT/s, ETA T, elapsed T [POSTFIX]`` (``done`` at the end)."""
        with self._lock:
            n, total, desc, postfix = self.n, self.total, self.desc, self._postfix
        elapsed = time.monotonic() - self._t0
        rate = (n - self._initial) / elapsed if elapsed > 0 else 0.0
        count = f"{n}/{total} {_plural(self.unit)}" if total else f"{n} {_plural(self.unit)}"
        if total:
            count += f" ({100 * n / total:.0f} %)"
        parts = [count, f"{rate:.3g} {self.unit}/s" if rate > 0 else f"no {self.unit} done yet"]
        if final:
            parts.append(f"done in {format_duration(elapsed)}")
        else:
            if total and rate > 0:
                parts.append(f"ETA {format_duration(max(total - n, 0) / rate)}")
            parts.append(f"elapsed {format_duration(elapsed)}")
        text = f"{desc}: " if desc else ""
        return text + ", ".join(parts) + (f" [{postfix}]" if postfix else "")

    def _print(self, *, final: bool = False) -> None:
        try:
            print(self.line(final=final), file=self._stream, flush=True)
        except (OSError, ValueError):  # a closed or broken stream: progress is never worth an error
            return
        self.lines += 1

    def __del__(self) -> None:
        stop = getattr(self, "_stop", None)
        if stop is not None:
            stop.set()


def _beat(ref: weakref.ref[LogProgress], stop: threading.Event, interval: float) -> None:
    """The timer of a :class:`LogProgress`: a line every ``interval`` s until it is closed or collected."""
    while not stop.wait(interval):
        bar = ref()
        if bar is None:
            return
        bar._print()
        del bar


def progress(iterable: Iterable[Any] | None = None, *, total: int | None = None, desc: str = "",
             unit: str = "it", initial: int = 0, enabled: bool = True, stream: TextIO | None = None) -> Any:
    """A tqdm bar on a terminal, a :class:`LogProgress` elsewhere (module docstring): over ``iterable`` if
    given, else updated by hand (``bar.update(n)``).

    ``enabled=False`` (a ``--quiet`` or ``--no-progress``) gives a disabled tqdm bar: the same surface,
    printing nothing. ``stream``: default the current stderr.
    """
    from tqdm import tqdm  # imported when a bar is made: commands that show none never load it

    out = sys.stderr if stream is None else stream
    if enabled and not is_terminal(out):
        return LogProgress(iterable, total=total, desc=desc, unit=unit, initial=initial, stream=out,
                           interval=log_interval_s())
    return tqdm(iterable, total=total, desc=desc or None, unit=unit, initial=initial, file=out,
                dynamic_ncols=True, leave=True, disable=not enabled)
