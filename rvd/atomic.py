"""Atomic file writes: every file the project writes goes through here.

A file is written under a temporary name in the same folder and renamed over its target
with ``os.replace``, so a reader sees the old file or the whole new one, never a part;
an interrupted writer leaves at most a ``.tmp`` file, which the next write replaces.
(Renames are atomic against a killed process, which is what an interrupted run is; no
fsync is done, so a power cut may still lose the newest files.)
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def _tmp_name(path: Path) -> Path:
    # Keep the suffix last so that tools choosing a format by suffix (savefig, torch) still work.
    return path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """``with atomic_path(p) as tmp: write tmp`` -- ``tmp`` becomes ``p`` when the block succeeds.

    The parent folder is created. On an exception the temporary file is removed.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_name(target)
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | Path, obj: Any, *, indent: int | None = None, sort_keys: bool = False) -> Path:
    """``obj`` as JSON (compact unless ``indent``), written atomically."""
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, separators=None if indent else (",", ":"))
    return write_text_atomic(path, text)
