"""Folder locks: one writer at a time for a drive, a dataset, a training run or a generation folder.

:func:`folder_lock` holds an exclusive ``flock`` (``LOCK_EX | LOCK_NB``) on a lock file and writes the
holder's process id, host and command into it. A second writer, in this process's host or another
sharing the file system, is refused at once with a :class:`LockedError` (exit code 1) of one line::

    FOLDER: locked by rvd COMMAND (pid N); wait for it or stop it

Where the lock file lives (``sibling``):

- ``FOLDER/.lock`` (the default) for a folder written in place that outlives its writer: a generation
  output folder ``DIR``. The lock file is left there (it is not part of any manifest).
- ``PARENT/FOLDER.lock`` (``sibling=True``) for a folder written through ``FOLDER.partial/`` and renamed
  into place (:class:`rvd.manifest.FolderWriter`: drives, datasets, evaluation outputs; and training
  runs, whose folder is renamed when training finishes): a lock inside
  ``FOLDER.partial`` would be deleted by the very rmtree it must prevent and moved into the finished
  folder by the rename, and ``FOLDER`` itself is replaced (``--force``) while the lock must hold. The
  sibling file is removed when the lock is released, so the parent does not fill with lock files.

A stale lock file (its holder died, even by ``kill -9``) is simply taken over: the kernel drops a flock
when the last descriptor of its holder is closed, so the file's old contents are only a name. A lock
file removed by its releasing holder while a second process was opening it is detected (the descriptor
no longer names the file at the path) and opened again, so two processes never both believe they hold it.

A flock belongs to an open file, not to a process: the same folder locked twice in one process is refused
too (the message names this process's own pid), which is what lets a test stand in for a second writer. ``flock``
needs a local file system or NFSv4; where the file system refuses locks the command stops with an
:class:`~rvd.errors.OutputError` naming the lock file.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rvd.errors import LockedError, OutputError

LOCK_NAME = ".lock"
LOCK_SUFFIX = ".lock"

# The rvd command this process runs (set by rvd.cli.main), so that a library writer's lock names it.
_RUNNING: dict[str, str | None] = {"command": None}


def set_running_command(command: str | None) -> None:
    """Record which ``rvd`` command this process runs (``rvd.cli.main`` does), for :func:`running_command`."""
    _RUNNING["command"] = command


def running_command(default: str) -> str:
    """The ``rvd`` command this process runs (``"run"`` for a dataset that ``rvd run`` labels), else ``default``."""
    return _RUNNING["command"] or default

def lock_path(folder: Path | str, *, sibling: bool = False) -> Path:
    """The lock file of ``folder``: ``FOLDER/.lock``, or ``PARENT/FOLDER.lock`` with ``sibling``."""
    p = Path(folder)
    return p.with_name(p.name + LOCK_SUFFIX) if sibling else p / LOCK_NAME


def read_holder(path: Path | str) -> dict[str, Any] | None:
    """What the lock file at ``path`` says of its (last) holder: ``{"pid", "command", "host", ...}``, or None."""
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return None
    try:
        holder = json.loads(text)
    except json.JSONDecodeError:
        return None
    return holder if isinstance(holder, dict) else None


def _command_name(command: str) -> str:
    command = command.strip()
    return command[4:] if command.startswith("rvd ") else command


def _open_lock_file(path: Path, folder: Path) -> int:
    try:
        return os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise OutputError(folder, f"cannot be written (its lock file {path.name}: {exc.strerror or exc})") from None


def _holder_of(fd: int) -> str:
    """'rvd COMMAND (pid N)' from the lock file held by another process (it may be writing it just now)."""
    for _ in range(20):
        try:
            holder = json.loads(os.pread(fd, 4096, 0).decode(errors="replace"))
        except (OSError, json.JSONDecodeError):
            holder = None
        if isinstance(holder, dict) and "pid" in holder:
            host = holder.get("host")
            where = f" on {host}" if host and host != socket.gethostname() else ""
            return f"rvd {holder.get('command', '?')} (pid {holder['pid']}{where})"
        time.sleep(0.01)
    return "another rvd process (pid unknown)"


def _acquire(path: Path, folder: Path, command: str) -> int:
    """An open descriptor of ``path`` holding its flock, with this process written into it."""
    while True:
        fd = _open_lock_file(path, folder)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder_of(fd)
            os.close(fd)
            raise LockedError(f"{folder}: locked by {holder}; wait for it or stop it") from None
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                raise OutputError(path, f"the file system does not support locks: {exc.strerror}") from None
            raise OutputError.from_os(exc, path, "cannot be locked") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the releasing holder removed the file between our open and our flock: open it again
    record = {"pid": os.getpid(), "command": _command_name(command), "host": socket.gethostname(),
              "started_unix_s": round(time.time(), 3)}
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(record) + "\n").encode(), 0)
    except OSError as exc:  # a full disk: the lock holds all the same; only the name of its holder is lost
        if exc.errno != errno.ENOSPC:
            os.close(fd)
            raise OutputError.from_os(exc, path) from None
    return fd


@contextlib.contextmanager
def folder_lock(folder: Path | str, command: str, *, sibling: bool = False) -> Iterator[Path]:
    """Hold the lock of ``folder`` for the block (module docstring); yields the lock file's path.

    ``command``: what holds it, as the refusal names it (``"simulate"``, ``"label"``; a leading ``"rvd "``
    is dropped). ``sibling``: the lock file is ``PARENT/FOLDER.lock`` (for folders written through
    ``FOLDER.partial`` and renamed), else ``FOLDER/.lock``. The folder (default) or its parent (sibling)
    is created. Raises :class:`LockedError` when another process holds it, :class:`OutputError` when the
    lock file cannot be made (a missing or read-only parent, a file in the way, no permission).
    """
    p = Path(folder)
    path = lock_path(p, sibling=sibling)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError:  # FOLDER (or, for a sibling lock, its parent) exists as a file
        why = "Not a directory" if sibling else "a file is in the way"
        raise OutputError(p, f"cannot be created: {why}") from None
    except OSError as exc:
        raise OutputError.from_os(exc, p, "cannot be created") from None
    fd = _acquire(path, p, command)
    try:
        yield path
    finally:
        if sibling:  # remove it while still holding it, so that no one locks a file about to vanish
            with contextlib.suppress(OSError):
                os.unlink(path)
        os.close(fd)
