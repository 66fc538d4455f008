"""Manifest-last folders: the one mechanism that writes and reads drives, datasets and training runs.

A folder of one *kind* (:class:`FolderKind`: its format name, version, version history, which files
are hashed lazily) holds its files and ``manifest.json``, written last::

    {"format": "rvd-dataset", "version": 2,
     "files": {"<relative path>": {"size": <bytes>, "sha256": "<hex digest>"}, ...},
     ...further keys of the kind (a dataset's image size, splits, statistics, ...)}

Writing (:class:`FolderWriter`): every file goes into ``FOLDER.partial/``, each atomically (a temporary
name, then ``os.replace``), and its ``size`` and ``sha256`` are recorded (of the bytes given, as they are
written: :meth:`FolderWriter.put` whole, :meth:`FolderWriter.stream` piece by piece; a file placed by the
caller is hashed from disk); :meth:`FolderWriter.close`
writes the manifest last and only then renames the folder to ``FOLDER`` (an existing one is replaced
only when the writer was told ``force``). An interrupted writer leaves at most ``FOLDER.partial/``,
which the next writer removes, or, for a kind that resumes (a training run), carries on in.

A writer given ``lock`` (the command's name) holds ``PARENT/FOLDER.lock`` (:func:`rvd.locks.folder_lock`,
beside the folder because ``FOLDER.partial`` is removed and renamed) from before it looks at the folder
until it is closed or aborted, so a second writer of the same folder is refused in one line naming the
first's pid instead of deleting its ``.partial``. An OS error while writing (a full disk, a read-only file
system, no permission) is an :class:`~rvd.errors.OutputError` of one line naming the file.

Reading (:func:`open_folder`): a folder without its manifest is incomplete and refused; a manifest of
another format or version is refused in one line naming both versions and what changed
(:meth:`FolderKind.version_message`); every listed file must exist with its listed size. Small files
are hashed on open; large ones (the kind's ``lazy_suffixes``: a drive's PNGs, a dataset's arrays, a
run's weights) when they are first read. Every failure is a :class:`~rvd.errors.DataError` of one line
naming the file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import shutil
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from rvd.atomic import (
    atomic_path,
    is_temporary,
    make_folder,
    parse_json,
    read_json,
    temporary_path,
    write_bytes_atomic,
)
from rvd.errors import DataError, OutputError, UserError
from rvd.locks import folder_lock

MANIFEST = "manifest.json"
PARTIAL_SUFFIX = ".partial"
#: The keys of the manifest that the mechanism owns (a kind's further keys may not use them).
OWN_KEYS = ("format", "version", "files")
_CHUNK = 1 << 22


# --------------------------------------------------------------------------------------------------
# Bytes
# --------------------------------------------------------------------------------------------------

def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def json_bytes(data: Any) -> bytes:
    """JSON with sorted keys, two-space indent, no NaN, a final newline (deterministic)."""
    return (json.dumps(data, indent=2, sort_keys=True, allow_nan=False, default=_json_default) + "\n").encode()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | Path) -> tuple[int, str]:
    """The size in bytes and the sha256 hex digest of a file, read in 4 MiB chunks."""
    h = hashlib.sha256()
    size = 0
    with Path(path).open("rb") as fh:
        while chunk := fh.read(_CHUNK):
            h.update(chunk)
            size += len(chunk)
    return size, h.hexdigest()


def _entry(size: int, sha256: str) -> dict[str, Any]:
    return {"size": int(size), "sha256": sha256}


def _check_relpath(relpath: str) -> str:
    p = PurePosixPath(relpath)
    if not relpath or p.is_absolute() or ".." in p.parts or str(p) != relpath or relpath == MANIFEST:
        raise ValueError(f"relpath: {relpath!r} is not a plain relative path inside the folder")
    return relpath


# --------------------------------------------------------------------------------------------------
# Kinds
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FolderKind:
    """One kind of manifest-last folder.

    ``format`` and ``version``: what its manifest says; ``what``: its name in messages ("drive");
    ``history``: version -> what that version changed (for :meth:`version_message`); ``fix_old``:
    how to get a folder of this version from an older one ("record it again with this rvd (rvd
    simulate)"); ``lazy_suffixes``: files hashed when first read rather than on open; ``markers``:
    files that mark a folder of this kind even without a manifest (the first with a ``version`` is
    checked, so a folder of an older layout that had no manifest is refused by its version);
    ``entries``: when given, the only top-level names a folder of this kind holds (a writer refuses
    to replace a folder holding anything else, naming it).
    """

    format: str
    version: int
    what: str
    history: Mapping[int, str] = field(default_factory=dict)
    fix_old: str = "write it again with this rvd"
    lazy_suffixes: tuple[str, ...] = ()
    markers: tuple[str, ...] = ()
    entries: frozenset[str] | None = None

    def version_message(self, file: str | Path, found: Any) -> str:
        """One line refusing a folder of another format version, naming both versions."""
        newer = isinstance(found, int) and not isinstance(found, bool) and found > self.version
        fix = "use the rvd that wrote it, or a newer one" if newer else self.fix_old
        changed = self.history.get(self.version, "")
        return (f"{file}: version: the {self.what} is of format version {found!r}; this rvd reads version "
                f"{self.version}" + (f" ({changed})" if changed else "") + f": {fix}")

    def is_lazy(self, relpath: str) -> bool:
        return relpath.endswith(self.lazy_suffixes) if self.lazy_suffixes else False


def partial_path(path: str | Path) -> Path:
    """Where a folder is written before it is complete: ``FOLDER.partial``."""
    p = Path(path)
    return p.with_name(p.name + PARTIAL_SUFFIX)


def is_complete(path: str | Path) -> bool:
    """Whether ``path`` is a folder holding a manifest (it may still be corrupt)."""
    return (Path(path) / MANIFEST).is_file()


# --------------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------------

class FolderWriter:
    """Writes one folder of ``kind`` at ``path`` through ``path.partial/`` (module docstring).

    ``force``: an existing folder of this kind at ``path`` is replaced once the new one is complete
    (without it, that is a :class:`UserError`); a folder that is not of this kind is never replaced.
    ``resume``: an existing ``path.partial/`` is kept and carried on in (its files are hashed at
    :meth:`close`); without it a stale one is removed.

    ``lock``: the command writing (``"simulate"``, ``"label"``): ``PARENT/FOLDER.lock`` is held from now
    until :meth:`close` or :meth:`abort` (module docstring); a folder another process is writing is a
    :class:`~rvd.errors.LockedError`.

    As a context manager, leaving the block by an exception removes the partial folder (:meth:`abort`)
    and leaving it normally closes the folder. A writer whose partial folder must survive an error (a
    training run, to resume) is used without ``with``.
    """

    def __init__(self, path: str | Path, kind: FolderKind, *, force: bool = False, resume: bool = False,
                 lock: str | None = None) -> None:
        self.path = Path(path)
        self.kind = kind
        self.force = force
        if self.path.name.endswith(PARTIAL_SUFFIX):
            raise UserError(f"{self.path}: a {kind.what}'s name may not end with {PARTIAL_SUFFIX}")
        self._lock = contextlib.ExitStack()
        if lock is not None:  # before anything is looked at: the folder may be another writer's
            self._lock.enter_context(folder_lock(self.path, lock, sibling=True))
        try:
            check_replaceable(self.path, kind, force=force)
            self.partial = partial_path(self.path)
            self._make_partial(resume)
        except BaseException:
            self._lock.close()
            raise
        self._files: dict[str, dict[str, Any]] = {}
        self._closed = False
        self.manifest: dict[str, Any] | None = None

    def _make_partial(self, resume: bool) -> None:
        try:
            if self.partial.exists() and not resume:
                shutil.rmtree(self.partial)
        except OSError as exc:
            raise OutputError.from_os(exc, self.partial, "cannot be removed (a stale partial folder)") from None
        make_folder(self.partial.parent)
        try:
            self.partial.mkdir(exist_ok=resume)
        except OSError as exc:
            raise OutputError.from_os(exc, self.partial, "cannot be created") from None

    # -- context manager --------------------------------------------------------------------------
    def __enter__(self) -> FolderWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is not None:
            self.abort()
        elif not self._closed:
            self.close()

    def abort(self) -> None:
        """Remove everything written and release the lock; the folder at ``path`` (if any) is untouched."""
        self._closed = True
        shutil.rmtree(self.partial, ignore_errors=True)
        self._lock.close()

    # -- files ------------------------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def files(self) -> dict[str, dict[str, Any]]:
        """The files recorded so far: relpath -> ``{"size", "sha256"}``."""
        return dict(self._files)

    def _open(self) -> None:
        if self._closed:
            raise RuntimeError(f"{self.partial}: the {self.kind.what} writer is already closed")

    def put(self, relpath: str, data: bytes) -> None:
        """Write ``data`` to ``relpath`` (atomically) and record its size and sha256."""
        self._open()
        write_bytes_atomic(self.partial / _check_relpath(relpath), data)
        self._files[relpath] = _entry(len(data), sha256_bytes(data))

    @contextlib.contextmanager
    def writing(self, relpath: str) -> Iterator[Path]:
        """``with w.writing(rel) as tmp: <write the file at tmp>``: for writers that take a path (torch.save,
        a memmap); ``tmp`` becomes ``relpath`` when the block succeeds and is then hashed from disk."""
        self._open()
        target = self.partial / _check_relpath(relpath)
        with atomic_path(target) as tmp:
            yield tmp
        self.record(relpath)

    def stream(self, relpath: str, tmp: str | Path | None = None) -> StreamedFile:
        """A file written piece by piece (:meth:`StreamedFile.write`) and hashed as it is written, so it is
        never read back; :meth:`StreamedFile.commit` renames it to ``relpath`` and records it,
        :meth:`StreamedFile.abort` removes it. ``tmp``: the temporary path (default: the atomic writes' name
        beside the target); it must be a temporary name (:func:`rvd.atomic.is_temporary`), so that a killed
        writer's leftover is never taken for a result."""
        self._open()
        target = self.partial / _check_relpath(relpath)
        tmp_path = Path(tmp) if tmp is not None else temporary_path(target)
        if not is_temporary(tmp_path.name):
            raise ValueError(f"tmp: {tmp_path.name!r} is not a temporary name")
        return StreamedFile(self, relpath, target, tmp_path)

    def _record_entry(self, relpath: str, size: int, digest: str) -> None:
        self._open()
        self._files[_check_relpath(relpath)] = _entry(size, digest)

    def record(self, relpath: str) -> None:
        """Record a file the caller placed in the partial folder itself (hashed from disk)."""
        self._open()
        size, digest = sha256_file(self.partial / _check_relpath(relpath))
        self._files[relpath] = _entry(size, digest)

    def close(self, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Hash any file not yet recorded, write the manifest (with ``extra`` keys) last, move the folder
        into place; returns the manifest."""
        self._open()
        extra = dict(extra or {})
        clash = [k for k in OWN_KEYS if k in extra]
        if clash:
            raise ValueError(f"extra: {clash[0]!r} is a key of the manifest itself")
        for f in sorted(self.partial.rglob("*")):
            if not f.is_file():
                continue
            rel = f.relative_to(self.partial).as_posix()
            if rel == MANIFEST:
                continue
            if is_temporary(f.name):  # left by a writer killed before a resume
                f.unlink()
                continue
            if rel not in self._files:
                self.record(rel)
        missing = [rel for rel in self._files if not (self.partial / rel).is_file()]
        if missing:
            raise RuntimeError(f"{self.partial / missing[0]}: recorded but no longer there")
        manifest = {"format": self.kind.format, "version": self.kind.version, **extra,
                    "files": {k: self._files[k] for k in sorted(self._files)}}
        write_bytes_atomic(self.partial / MANIFEST, json_bytes(manifest))
        self._closed = True
        try:
            self._move_into_place()
        finally:
            self._lock.close()
        self.manifest = manifest
        return manifest

    def _move_into_place(self) -> None:
        """Rename the partial folder to ``path`` (an existing folder there is moved aside, then removed)."""
        try:
            if self.path.exists():
                old = self.path.with_name(f".{self.path.name}.old-{os.getpid()}")
                os.replace(self.path, old)
                os.replace(self.partial, self.path)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(self.partial, self.path)
        except OSError as exc:
            raise OutputError.from_os(exc, self.path, f"cannot be moved into place from {self.partial.name}") from None


class StreamedFile:
    """One file of a :class:`FolderWriter` being written in pieces (:meth:`FolderWriter.stream`).

    The bytes go to a temporary file and into a running sha256; :meth:`commit` closes it, renames it over
    its target and records its size and digest, so a large file written frame by frame is hashed while
    it is written instead of being read back. No fsync (as :mod:`rvd.atomic`): the rename is what makes
    it atomic against a killed process.
    """

    def __init__(self, owner: FolderWriter, relpath: str, target: Path, tmp: Path) -> None:
        self.relpath = relpath
        self.path = target
        self.tmp = tmp
        self._owner = owner
        make_folder(target.parent)
        try:
            self._fh: Any = tmp.open("wb")
        except OSError as exc:
            raise OutputError.from_os(exc, target) from None
        self._hash = hashlib.sha256()
        self.size = 0

    @property
    def closed(self) -> bool:
        return self._fh is None

    def write(self, data: bytes | bytearray | memoryview | np.ndarray) -> None:
        """Append ``data`` (bytes, or a C-contiguous array, whose bytes are taken without a copy)."""
        if self._fh is None:
            raise RuntimeError(f"{self.tmp}: already committed or aborted")
        view = memoryview(data).cast("B") if not isinstance(data, bytes) else data
        try:
            self._fh.write(view)
        except OSError as exc:  # a full disk: ENOSPC here (plain writes, never a memory map: no SIGBUS)
            raise OutputError.from_os(exc, self.path) from None
        self._hash.update(view)
        self.size += len(view)

    def commit(self) -> None:
        """Close the file, rename it to its target and record its size and sha256 with the writer."""
        if self._fh is None:
            raise RuntimeError(f"{self.tmp}: already committed or aborted")
        fh, self._fh = self._fh, None
        try:
            fh.close()
            os.replace(self.tmp, self.path)
        except OSError as exc:  # the buffered tail cannot be flushed (a full disk), or the rename fails
            with contextlib.suppress(OSError):
                self.tmp.unlink(missing_ok=True)
            raise OutputError.from_os(exc, self.path) from None
        except BaseException:
            self.tmp.unlink(missing_ok=True)
            raise
        self._owner._record_entry(self.relpath, self.size, self._hash.hexdigest())

    def abort(self) -> None:
        """Close and remove the temporary file; nothing is recorded (a second call does nothing)."""
        fh, self._fh = self._fh, None
        if fh is not None:
            with contextlib.suppress(OSError):  # the buffered tail of a full disk cannot be flushed: dropped
                fh.close()
        with contextlib.suppress(OSError):
            self.tmp.unlink(missing_ok=True)


def check_replaceable(path: Path, kind: FolderKind, *, force: bool) -> None:
    """Refuse (:class:`UserError`) to write a folder of ``kind`` over what is at ``path``.

    Nothing there, or an empty folder: fine. A folder of this kind: only with ``force``. Anything else
    (a file, a folder of something else): never. For a kind that lists its ``entries``, a folder holding
    only those and no manifest is an incomplete one of this kind (a skeleton an interrupted writer left):
    it is replaced without ``force``, since it holds no result.
    """
    if not path.exists():
        return
    if not path.is_dir():
        raise UserError(f"{path}: exists and is not a folder")
    names = sorted(e.name for e in path.iterdir())
    if not names:
        return
    if kind.entries is not None:
        foreign = [n for n in names if n not in kind.entries and not is_temporary(n)]
        if foreign:
            raise UserError(f"{path}: exists and is not a {kind.what} ({foreign[0]!r} is not part of one); "
                            "refusing to replace it")
        if not is_complete(path) and not any((path / m).is_file() for m in kind.markers):
            return  # a skeleton of this kind: no result to lose
    elif not (is_complete(path) or any((path / m).is_file() for m in kind.markers)):
        raise UserError(f"{path}: exists and is not a {kind.what}; refusing to replace it")
    if not force:
        raise UserError(f"{path}: a {kind.what} exists here (use --force to replace it)")


def reopen(path: str | Path, kind: FolderKind) -> FolderWriter:
    """Turn the complete folder at ``path`` back into a partial one and return a writer carrying on in it
    (a training run that is extended). The folder is moved first, so an interruption leaves ``path.partial``."""
    p = Path(path)
    partial = partial_path(p)
    if partial.exists():
        shutil.rmtree(partial)
    os.replace(p, partial)
    (partial / MANIFEST).unlink(missing_ok=True)
    return FolderWriter(p, kind, resume=True)


# --------------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------------

class Folder:
    """A folder opened and checked against its manifest. Use :func:`open_folder`."""

    def __init__(self, path: Path, kind: FolderKind, manifest: dict[str, Any]) -> None:
        self.path = path
        self.kind = kind
        self.manifest = manifest
        self.files: dict[str, dict[str, Any]] = manifest["files"]
        self._verified: set[str] = set()

    def __repr__(self) -> str:
        return f"Folder({str(self.path)!r}, {self.kind.format!r})"

    def has(self, relpath: str) -> bool:
        return relpath in self.files

    def _entry(self, relpath: str) -> dict[str, Any]:
        entry = self.files.get(relpath)
        if entry is None:
            raise DataError(f"{self.path / relpath}: not in the {self.kind.what}'s manifest")
        return entry

    def read_bytes(self, relpath: str) -> bytes:
        """The bytes of one file, checked against the manifest (size and sha256) as they are read."""
        entry = self._entry(relpath)
        full = self.path / relpath
        try:
            data = full.read_bytes()
        except FileNotFoundError:
            raise DataError(f"{full}: missing (listed in the manifest)") from None
        _check(full, entry, len(data), sha256_bytes(data))
        return data

    def read_json(self, relpath: str) -> Any:
        """One JSON file of the folder, checked against the manifest."""
        return parse_json(self.read_bytes(relpath), source=self.path / relpath)

    def file(self, relpath: str) -> Path:
        """The path of one file, hashed from disk first if it has not been (for readers that take a path:
        a memory-mapped array, torch.load)."""
        self.verify(relpath)
        return self.path / relpath

    def verify(self, relpath: str | None = None) -> None:
        """Hash one file (or, with no argument, every file) from disk against the manifest."""
        for rel in ([relpath] if relpath is not None else list(self.files)):
            if rel in self._verified:
                continue
            entry = self._entry(rel)
            full = self.path / rel
            try:
                size, digest = sha256_file(full)
            except FileNotFoundError:
                raise DataError(f"{full}: missing (listed in the manifest)") from None
            _check(full, entry, size, digest)
            self._verified.add(rel)


def _check(full: Path, entry: Mapping[str, Any], size: int, digest: str) -> None:
    if size != entry["size"]:
        raise DataError(f"{full}: size {size} bytes, the manifest says {entry['size']} (truncated?)")
    if digest != entry["sha256"]:
        raise DataError(f"{full}: sha256 does not match the manifest (corrupt)")


def open_folder(path: str | Path, kind: FolderKind, *, verify_all: bool = False) -> Folder:
    """Open the folder of ``kind`` at ``path``, checked against its manifest (module docstring).

    Every listed file's size is checked, and every file that is not lazy is hashed (``verify_all``:
    every file). Raises :class:`DataError` naming the file when the folder is missing, incomplete (no
    manifest), of another format or version, or holds a missing, truncated or corrupt file.
    """
    p = Path(path)
    _check_location(p, kind)
    manifest = _read_manifest(p, kind)
    files = manifest["files"]
    _check_listed(p, kind, files)
    folder = Folder(p, kind, manifest)
    for relpath in files:
        if verify_all or not kind.is_lazy(relpath):
            folder.verify(relpath)
    return folder


def _check_location(p: Path, kind: FolderKind) -> None:
    """Refuse a path that is not a folder (naming an interrupted one beside it) or is an interrupted one."""
    what = kind.what
    if not p.is_dir():
        partial = partial_path(p)
        hint = f" (an incomplete {partial.name} exists: the run that wrote it was interrupted)" \
            if partial.exists() else ""
        raise DataError(f"{p}: no such {what}{hint}")
    if p.name.endswith(PARTIAL_SUFFIX):
        raise DataError(f"{p}: an incomplete {what} (its writer was interrupted)")


def _read_manifest(p: Path, kind: FolderKind) -> dict[str, Any]:
    """The folder's manifest, checked for its format, version and a ``files`` object."""
    what = kind.what
    mpath = p / MANIFEST
    if not mpath.is_file():
        _refuse_old_layout(p, kind)
    manifest = read_json(mpath, what=f"the {what} is incomplete (its writer did not finish)")
    if not isinstance(manifest, dict) or manifest.get("format") != kind.format:
        found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise DataError(f"{mpath}: format: expected {kind.format!r}, got {found!r}")
    if manifest.get("version") != kind.version:
        raise DataError(kind.version_message(mpath, manifest.get("version")))
    if not isinstance(manifest.get("files"), dict):
        raise DataError(f"{mpath}: files: expected an object of {{\"size\", \"sha256\"}} entries")
    return manifest


def _check_listed(p: Path, kind: FolderKind, files: Mapping[str, Any]) -> None:
    """Every listed file: a path inside the folder, a well-formed entry, present with the listed size."""
    mpath = p / MANIFEST
    for relpath, entry in files.items():
        try:
            _check_relpath(relpath)
        except ValueError:
            raise DataError(f"{mpath}: files: {relpath!r} is not a path inside the {kind.what}") from None
        if not (isinstance(entry, dict) and isinstance(entry.get("size"), int)
                and isinstance(entry.get("sha256"), str)):
            raise DataError(f"{mpath}: files.{relpath}: expected {{\"size\": <bytes>, \"sha256\": <hex>}}")
        full = p / relpath
        try:
            size = full.stat().st_size
        except FileNotFoundError:
            raise DataError(f"{full}: missing (listed in the manifest)") from None
        if size != entry["size"]:
            raise DataError(f"{full}: size {size} bytes, the manifest says {entry['size']} (truncated?)")


def _refuse_old_layout(p: Path, kind: FolderKind) -> None:
    """A folder without a manifest whose marker file names another version: refused by that version."""
    for marker in kind.markers:
        f = p / marker
        if f.is_file():
            try:
                data = read_json(f)
            except DataError:
                return
            if isinstance(data, dict) and "version" in data and data.get("version") != kind.version:
                raise DataError(kind.version_message(f, data.get("version")))
            return
