"""Helper processes of training that die with it: loader workers, the forkserver, DDP ranks (Linux).

``kill -9`` of a training process runs none of its clean-up, and its helpers do not notice on their
own: the DataLoader's forkserver waits for a client that never comes, a loader worker's watchdog looks
at its parent, which is the forkserver, not the trainer, and the resource tracker stays while any of
them holds its pipe. So each helper is tied to the process it serves:

* the forkserver gets the parent-death signal (``prctl(PR_SET_PDEATHSIG, SIGKILL)``, through ctypes)
  as it starts (:mod:`rvd.training.forkserver_preload`): the kernel kills it when the trainer dies;
* each loader worker gets the parent-death signal for the forkserver, its parent, and a watch thread
  on the trainer's PID (for a forkserver started before rvd could tie it, by another user of
  multiprocessing in the same process);
* a DDP rank started by torchrun or ``rvd train --nproc`` watches its parent, the launcher.

When these are gone, the resource tracker sees the end of its pipe and exits by itself. The
parent-death signal is a Linux feature; elsewhere only the watch threads work.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time

_PR_SET_PDEATHSIG = 1  # linux/prctl.h
#: How often a watch thread looks for the process it serves (s).
WATCH_INTERVAL_S = 0.25


def die_with_parent(sig: int = signal.SIGKILL) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent (the thread that forked it) exits.

    Returns False where it is not available (not Linux, no libc). If the parent is already gone (it
    died before the call), the process exits at once, as the signal would have made it.
    """
    if not sys.platform.startswith("linux"):
        return False
    parent = os.getppid()
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    libc = ctypes.CDLL(name, use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, sig, 0, 0, 0) != 0:
        return False
    if parent == 1 or not _alive(parent):
        os._exit(1)
    return True


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, under another user (a reused PID)
        return True
    return True


def _watch(check: object, what: str) -> None:
    while check():  # type: ignore[operator]
        time.sleep(WATCH_INTERVAL_S)
    os._exit(1)  # no clean-up: the process it served is gone, and with it whoever would read the results


def exit_with_process(pid: int) -> None:
    """A daemon thread that ends this process (``os._exit(1)``) once the process ``pid`` is gone."""
    threading.Thread(target=_watch, args=(lambda: _alive(pid), f"process {pid}"), daemon=True,
                     name=f"rvd-watch-{pid}").start()


def exit_with_parent() -> None:
    """A daemon thread that ends this process once its parent changes (the parent died; the process was
    re-parented to init or a subreaper)."""
    parent = os.getppid()
    threading.Thread(target=_watch, args=(lambda: os.getppid() == parent, "parent"), daemon=True,
                     name="rvd-watch-parent").start()


__all__ = ["WATCH_INTERVAL_S", "die_with_parent", "exit_with_parent", "exit_with_process"]
