"""Ctrl-C in rvd's commands: exit 130 whenever it came, and never an interrupt that half-starts Ray.

Python raises ``KeyboardInterrupt`` wherever the main thread happens to be when SIGINT arrives. Raised
inside a finaliser (``__del__``, a weakref callback, a logging lock's release during an import), it is
printed as "Exception ignored ..." and dropped, and the command would go on to its end and exit 0: seen
with ``rvd generate`` signalled while Ray was importing. So :func:`handling` installs a handler that
records the signal as well as raising it: :func:`check`, called at the engine's safe points, raises it
again, and ``rvd.cli`` exits 130 whenever one arrived, even if the work had finished meanwhile.

:func:`deferred` holds SIGINT back over a block that must not be cut in the middle (Ray's start and
shutdown: an interrupted ``ray.init`` leaves half-started daemons and threads, an interrupted
``ray.shutdown`` leaves them running); the caller asks afterwards whether one came.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType

_received = threading.Event()


def _raise(signum: int, frame: FrameType | None) -> None:
    _received.set()
    raise KeyboardInterrupt


def _can_handle() -> bool:
    """In the main thread, with SIGINT not ignored (a background job) and handled by Python."""
    if threading.current_thread() is not threading.main_thread():
        return False
    current = signal.getsignal(signal.SIGINT)
    return current not in (signal.SIG_IGN, signal.SIG_DFL, None)


@contextmanager
def handling() -> Iterator[None]:
    """Within the block SIGINT raises ``KeyboardInterrupt`` and is recorded (:func:`received`); the previous
    handler is restored afterwards and the record cleared (a later command in this process starts afresh).
    Outside the main thread, or with SIGINT ignored, only the record is kept."""
    _received.clear()
    previous = signal.signal(signal.SIGINT, _raise) if _can_handle() else None
    try:
        yield
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        _received.clear()


def received() -> bool:
    """Whether SIGINT arrived since :func:`handling` began (or during a :func:`deferred` block)."""
    return _received.is_set()


def check() -> None:
    """Raise ``KeyboardInterrupt`` if SIGINT arrived: one that a finaliser swallowed is raised again here."""
    if _received.is_set():
        raise KeyboardInterrupt


@contextmanager
def deferred() -> Iterator[Callable[[], bool]]:
    """SIGINT held back over the block: it is recorded, not raised; the yielded function tells whether one
    came (the caller then finishes cleanly and raises). Outside the main thread, or with SIGINT ignored,
    the block runs as it is."""
    if not _can_handle():
        yield lambda: False
        return
    came = threading.Event()

    def record(signum: int, frame: FrameType | None) -> None:
        came.set()
        _received.set()

    previous = signal.signal(signal.SIGINT, record)
    try:
        yield came.is_set
    finally:
        signal.signal(signal.SIGINT, previous)
