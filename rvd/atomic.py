"""Atomic file writes (every file the project writes goes through here), and the one JSON reader.

A file is written under a temporary name in the same folder and renamed over its target
with ``os.replace``, so a reader sees the old file or the whole new one, never a part;
an interrupted writer leaves at most a ``.tmp`` file, which the next write replaces.
(Renames are atomic against a killed process, which is what an interrupted run is; no
fsync is done, so a power cut may still lose the newest files.)

:func:`read_json` (a file) and :func:`parse_json` (bytes already read) are how rvd reads JSON:
a missing file, bytes that are not UTF-8 and text that is not valid JSON are each a
:class:`~rvd.errors.DataError` of one line naming the file.

An output that cannot be written (its parent cannot be made, a read-only file system, a full disk, no
permission, a file where a folder should be) is an :class:`~rvd.errors.OutputError` of one line
``PATH: cannot be written: REASON`` (:func:`make_folder`: ``PATH: cannot be created: REASON``), exit
code 1; the temporary file is removed, so nothing that looks complete is left behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rvd.errors import DataError, OutputError

# The temporary names of _tmp_name (".stem.tmp-PID.suffix") and of memory-mapped arrays being built ("x.npy.tmp").
_TEMPORARY = re.compile(r"^\..*\.tmp-\d+(\.[^.]*)?$|\.tmp$")


def _tmp_name(path: Path) -> Path:
    # Keep the suffix last so that tools choosing a format by suffix (savefig, torch) still work.
    return path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")


def temporary_path(path: str | Path) -> Path:
    """The temporary name a write of ``path`` goes through before it is renamed (``.stem.tmp-PID.suffix``)."""
    return _tmp_name(Path(path))


def is_temporary(name: str) -> bool:
    """Whether a file name is one of the temporary names a write in progress uses (never a result)."""
    return bool(_TEMPORARY.search(name))


def make_folder(path: str | Path) -> Path:
    """Create the folder ``path`` and its parents (an existing one is fine); an :class:`OutputError` naming
    ``path`` when it cannot be (``/proc/x``, a read-only file system, a file in the way)."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except FileExistsError:  # exists, and not as a folder
        raise OutputError(p, "cannot be created: a file is in the way") from None
    except OSError as exc:
        raise OutputError.from_os(exc, p, "cannot be created") from None
    return p


def _is_about(exc: OSError, *paths: Path) -> bool:
    """Whether an OS error raised inside an ``atomic_path`` block is about writing its file (not, say, a
    failed read of an input by the caller's code): it names no file, or one of ``paths``."""
    return exc.filename is None or str(exc.filename) in {str(p) for p in paths}


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """``with atomic_path(p) as tmp: write tmp`` -- ``tmp`` becomes ``p`` when the block succeeds.

    The parent folder is created. On an exception the temporary file is removed; an OS error of the
    write or the rename (a full disk, a read-only file system) becomes an :class:`OutputError` naming ``p``.
    """
    target = Path(path)
    make_folder(target.parent)
    tmp = _tmp_name(target)
    try:
        yield tmp
        os.replace(tmp, target)
    except OSError as exc:
        if not _is_about(exc, tmp, target):
            raise
        raise OutputError.from_os(exc, target) from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | Path, obj: Any, *, indent: int | None = None, sort_keys: bool = False) -> Path:
    """``obj`` as strict JSON (RFC 8259: no NaN or Infinity; compact unless ``indent``), written atomically.

    A NaN or infinite number in ``obj`` is a bug of the writer, never written: ValueError naming the file."""
    try:
        text = json.dumps(obj, indent=indent, sort_keys=sort_keys, separators=None if indent else (",", ":"),
                          allow_nan=False)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc} (strict JSON has no NaN or Infinity)") from None
    return write_text_atomic(path, text)


def parse_json(data: bytes | str, *, source: str | Path) -> Any:
    """The JSON value in ``data`` (UTF-8 bytes or text) read from ``source``.

    A :class:`DataError` naming ``source`` when the bytes are not UTF-8 or the text is not JSON.
    """
    if isinstance(data, bytes | bytearray | memoryview):
        try:
            text = bytes(data).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise DataError(f"{source}: not UTF-8 text (corrupt?): byte {exc.start}: {exc.reason}") from None
    else:
        text = data
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(f"{source}: not valid JSON (corrupt?): {exc.msg} at line {exc.lineno} "
                        f"column {exc.colno}") from None


def read_json(path: str | Path, *, what: str | None = None) -> Any:
    """The JSON value in the file at ``path``; every failure is one :class:`DataError` line naming it.

    Missing (``what``, when given, is added: what the file is or how to make it, e.g.
    ``"not a training run"``), a folder, unreadable, not UTF-8, not valid JSON.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{p}: missing" + (f": {what}" if what else "")) from None
    except IsADirectoryError:
        raise DataError(f"{p}: is a folder, not a JSON file") from None
    except OSError as exc:
        raise DataError(f"{p}: cannot be read: {exc.strerror or exc}") from None
    return parse_json(data, source=p)
