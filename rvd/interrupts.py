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

Two ways CPython itself can lose or misplace a Ctrl-C, both seen in the interrupt tests of issue 28:

* A signal that comes while another thread holds the interpreter (torch's and Ray's imports start threads)
  can wait, unhandled, until the interpreter happens to check again, as late as its finalisation, where the
  ``KeyboardInterrupt`` it raises kills the process by SIGINT (exit -2, not 130). :func:`pending` asks for
  it at once (``PyErr_CheckSignals``, what CPython's own blocking calls do).
* A ``KeyboardInterrupt`` raised inside code that C runs through ``PyRun_String`` (pybind11 does, during
  torch's import) marks the interpreter as interrupted for good, even once Python code caught it, and
  ``Py_Main`` then ends the process by SIGINT whatever ``sys.exit`` asked for.

So the ``rvd`` executable leaves through :func:`exit_with`: atexit handlers run, the streams are flushed,
and the process ends with exactly the status the command chose (130 if a Ctrl-C came on the way out).
"""

from __future__ import annotations

import atexit
import ctypes
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import NoReturn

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


def pending() -> bool:
    """Run the handler of a signal that arrived but has not been handled yet; then whether SIGINT came.

    Under :func:`handling` a waiting SIGINT raises ``KeyboardInterrupt`` here (and is recorded)."""
    if threading.current_thread() is threading.main_thread():
        ctypes.pythonapi.PyErr_CheckSignals()  # a PyDLL function: the handler's exception is raised here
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


def _join_other_threads() -> None:
    """What the interpreter's finalisation does first: wait for the threads that are not daemons."""
    for thread in threading.enumerate():
        if thread is not threading.main_thread() and not thread.daemon:
            thread.join()


def exit_with(code: int) -> NoReturn:
    """End the process with status ``code`` (130 if a Ctrl-C arrives meanwhile): the other threads joined,
    atexit handlers run and the standard streams flushed, as a normal exit does, then ``os._exit``, so that
    neither a late signal nor an interpreter marked as interrupted (module docstring) changes the status.

    Only the ``rvd`` executable calls this; :func:`rvd.cli.main` returns its status to callers in process."""
    came_late = False
    with deferred() as came:
        try:
            _join_other_threads()
            atexit._run_exitfuncs()
            pending()
        except KeyboardInterrupt:
            came_late = True
        came_late = came_late or came()
        for stream in (sys.stdout, sys.stderr):
            try:
                if stream is not None:
                    stream.flush()
            except (OSError, ValueError):  # a closed pipe: nothing more can be said on it
                pass
    os._exit(130 if came_late and code == 0 else code)
