"""Drives, datasets and exports on object storage: ``s3://`` and any other fsspec URL (docs/storage.md).

The commands work on local folders; a URL given as an input or an output is **staged**:

* an input (a drive, a dataset) is downloaded into a staging folder, manifest first: a folder without
  ``manifest.json`` is refused ("incomplete"), and every file is then checked against the manifest by
  the folder's own reader (:func:`rvd.manifest.open_folder`), exactly as on local disk;
* an output is written into the staging folder by the command as usual (``.partial`` and manifest last,
  locally) and, when the command has succeeded, **published**: every file uploaded under the temporary
  prefix ``URL.partial/`` (its manifest last), then copied into ``URL/`` (server-side on S3) with the
  manifest last, then the temporary prefix removed. Readers refuse ``URL/`` until its manifest is
  there, so a writer killed at any moment leaves nothing readable that is not complete; the next run
  removes what it left. A replaced output (``--force``) loses its manifest first.
* A single-file output (an MCAP) is uploaded to ``URL.partial`` and moved to ``URL``.

Inputs and outputs are staged under one root that mirrors their URLs (``ROOT/<scheme>/<bucket>/<key>``),
so the relative paths a dataset records to its drives are the same on the store as on the staging disk.

**Locks.** An output URL is locked for the whole command by the object ``URL.lock``, created with an
exclusive create (``open(..., "xb")``: S3's conditional ``PutObject`` with ``If-None-Match: *``), holding
the writer's host, pid, command and start time. A second writer is refused in one line naming it; a lock
left by a dead process of this host is taken over; one of another host must be deleted by hand once that
writer is known to be gone (the store cannot tell). A filesystem without exclusive create is refused.

Credentials and endpoints are fsspec's and the backend's: for S3 (``s3fs``, the ``rvd[s3]`` extra) the
usual ``AWS_ACCESS_KEY_ID`` / ``AWS_SECRET_ACCESS_KEY`` / ``AWS_ENDPOINT_URL`` (an S3-compatible server),
or fsspec's ``FSSPEC_S3_*`` variables.
"""

from __future__ import annotations

import contextlib
import copy
import json
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rvd.atomic import write_bytes_atomic
from rvd.errors import DataError, LockedError, OutputError, UserError
from rvd.manifest import MANIFEST, PARTIAL_SUFFIX, FolderKind

#: Schemes that are the local file system (no staging).
LOCAL_SCHEMES = ("", "file", "local")
LOCK_SUFFIX = ".lock"


def is_url(target: str | Path) -> bool:
    """Whether ``target`` names object storage (``scheme://...`` other than ``file://``)."""
    text = str(target)
    return "://" in text and text.split("://", 1)[0].lower() not in LOCAL_SCHEMES


def path_or_url(text: str) -> str | Path:
    """An argparse type: a URL stays a string (``Path`` would fold ``s3://`` into ``s3:/``), a path is a Path."""
    return text.rstrip("/") if is_url(text) else Path(text)


def filesystem(url: str) -> tuple[Any, str]:
    """The fsspec filesystem of ``url`` and the path inside it; a UserError naming the URL when the scheme is
    unknown or its package is not installed."""
    import fsspec

    scheme = url.split("://", 1)[0]
    try:
        fs, path = fsspec.core.url_to_fs(url)
    except ImportError as e:
        extra = " (pip install 'rvd[s3]')" if scheme in ("s3", "s3a") else ""
        raise UserError(f"{url}: {scheme}:// needs a package that is not installed{extra}: {e}") from None
    except ValueError as e:
        raise UserError(f"{url}: not a storage URL fsspec knows: {e}") from None
    return fs, path.rstrip("/")


def _join(path: str, rel: str) -> str:
    return f"{path}/{rel}" if rel else path


def _fs_error(url: str, what: str, exc: BaseException) -> UserError:
    if isinstance(exc, PermissionError):
        return OutputError(url, f"{what}: permission denied ({exc})")
    if isinstance(exc, FileNotFoundError):
        return DataError(f"{url}: {what}: not found ({exc})")
    return OutputError(url, f"{what}: {type(exc).__name__}: {exc}")


# --------------------------------------------------------------------------------------------------
# Reading a manifest-last folder from a URL
# --------------------------------------------------------------------------------------------------

def fetch_folder(url: str, dest: Path, kind: FolderKind) -> Path:
    """Download the complete folder at ``url`` (a ``kind`` folder: a drive, a dataset) into ``dest``.

    The manifest is read first: without it the folder is incomplete and refused (DataError naming
    ``url``); then every file it lists is downloaded and the manifest written last, so ``dest`` is
    complete or absent. Sizes and hashes are checked by the caller's reader (``open_drive``,
    ``open_dataset``) on ``dest``, as for any local folder.
    """
    fs, root = filesystem(url)
    manifest_key = _join(root, MANIFEST)
    try:
        if not fs.exists(manifest_key):
            if fs.exists(root) and fs.ls(root):
                raise DataError(f"{url}: no {MANIFEST}: the {kind.what} is incomplete (its writer was stopped, "
                                "or is still writing)")
            raise DataError(f"{url}: no {kind.what} here")
        raw = fs.cat_file(manifest_key)
    except UserError:
        raise
    except Exception as e:  # the backend's errors: network, credentials
        raise _fs_error(url, f"reading {MANIFEST}", e) from None
    try:
        listed = json.loads(raw)["files"]
        names = sorted(listed)
    except (ValueError, KeyError, TypeError):
        raise DataError(f"{url}/{MANIFEST}: not a {kind.what} manifest (no \"files\" table)") from None
    partial = dest.with_name(dest.name + PARTIAL_SUFFIX)
    shutil.rmtree(partial, ignore_errors=True)
    shutil.rmtree(dest, ignore_errors=True)
    partial.mkdir(parents=True)
    for rel in names:
        if rel.startswith("/") or ".." in rel.split("/"):
            raise DataError(f"{url}/{MANIFEST}: files: {rel!r} is not a path inside the {kind.what}")
        local = partial / rel
        local.parent.mkdir(parents=True, exist_ok=True)
        try:
            fs.get_file(_join(root, rel), str(local))
        except FileNotFoundError:
            raise DataError(f"{url}/{rel}: missing (listed in the manifest)") from None
        except Exception as e:
            raise _fs_error(f"{url}/{rel}", "download", e) from None
    (partial / MANIFEST).write_bytes(raw)
    partial.rename(dest)
    return dest


# --------------------------------------------------------------------------------------------------
# Publishing a local folder or file to a URL
# --------------------------------------------------------------------------------------------------

def remote_complete(url: str) -> bool:
    """Whether ``url`` holds a complete manifest-last folder (its manifest is there)."""
    fs, root = filesystem(url)
    return bool(fs.exists(_join(root, MANIFEST)))


def remote_manifest(url: str) -> bytes | None:
    fs, root = filesystem(url)
    try:
        return fs.cat_file(_join(root, MANIFEST))
    except FileNotFoundError:
        return None


def publish_folder(local: Path, url: str, *, force: bool) -> int | None:
    """Upload the complete local folder ``local`` to ``url``: through ``URL.partial/`` (manifest last), then
    into ``URL/`` (manifest last), replacing what was there only with ``force`` (its manifest goes first).
    Returns the bytes uploaded; None when an identical complete folder is already at ``url`` (left as it is)."""
    fs, root = filesystem(url)
    manifest = (local / MANIFEST).read_bytes()
    names = sorted(json.loads(manifest)["files"])
    partial = root + PARTIAL_SUFFIX
    sent = 0
    try:
        if remote_manifest(url) == manifest:
            return None
        if fs.exists(partial):
            fs.rm(partial, recursive=True)
        for rel in names:
            fs.put_file(str(local / rel), _join(partial, rel))
            sent += (local / rel).stat().st_size
        fs.pipe_file(_join(partial, MANIFEST), manifest)
        if fs.exists(_join(root, MANIFEST)):
            if not force:
                raise UserError(f"{url}: another complete folder is here (use --force to replace it)")
            fs.rm_file(_join(root, MANIFEST))  # from here on readers refuse it: incomplete
        if fs.exists(root):
            fs.rm(root, recursive=True)
        for rel in names:
            fs.copy(_join(partial, rel), _join(root, rel))
        fs.copy(_join(partial, MANIFEST), _join(root, MANIFEST))
        fs.rm(partial, recursive=True)
    except UserError:
        raise
    except Exception as e:
        raise _fs_error(url, "upload", e) from None
    fs.invalidate_cache()
    return sent


def publish_file(local: Path, url: str) -> int:
    """Upload one file to ``URL.partial``, then move it to ``url``; returns its bytes."""
    fs, key = filesystem(url)
    try:
        fs.put_file(str(local), key + PARTIAL_SUFFIX)
        fs.mv(key + PARTIAL_SUFFIX, key)
    except Exception as e:
        raise _fs_error(url, "upload", e) from None
    return local.stat().st_size


def remove_partial(url: str) -> None:
    """Remove what an interrupted writer left at ``URL.partial`` (a prefix or an object)."""
    fs, root = filesystem(url)
    with contextlib.suppress(FileNotFoundError):
        if fs.exists(root + PARTIAL_SUFFIX):
            fs.rm(root + PARTIAL_SUFFIX, recursive=True)


# --------------------------------------------------------------------------------------------------
# Locks on object storage
# --------------------------------------------------------------------------------------------------

def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def remote_lock(url: str, command: str) -> Iterator[str]:
    """Hold the lock object ``URL.lock`` for the block (module docstring): LockedError in one line when another
    writer holds it; taken over when its holder was a process of this host that is gone."""
    fs, root = filesystem(url)
    key = root + LOCK_SUFFIX
    body = json.dumps({"command": command, "pid": os.getpid(), "host": socket.gethostname(),
                       "started_unix_s": round(time.time(), 3)}, sort_keys=True).encode()
    for _ in range(3):
        try:
            with fs.open(key, "xb") as f:
                f.write(body)
            break
        except FileExistsError:
            try:
                holder = json.loads(fs.cat_file(key))
            except FileNotFoundError:
                continue  # released meanwhile: try again
            except ValueError:
                holder = {}
            if holder.get("host") == socket.gethostname() and isinstance(holder.get("pid"), int) \
                    and not _alive(holder["pid"]):
                with contextlib.suppress(FileNotFoundError):
                    fs.rm_file(key)  # its holder died on this host: take it over
                continue
            since = holder.get("started_unix_s")
            when = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(since)) if isinstance(since, int | float) \
                else "?"
            raise LockedError(f"{url}: locked by rvd {holder.get('command', '?')} (pid {holder.get('pid', '?')} on "
                              f"{holder.get('host', '?')}, since {when}); wait for it, or delete {url}{LOCK_SUFFIX} "
                              "if that writer is gone") from None
        except (NotImplementedError, ValueError) as e:
            raise OutputError(url, f"this storage cannot create an object exclusively, so it cannot be "
                                   f"locked: {e}") from None
        except Exception as e:
            raise _fs_error(url, "taking the lock", e) from None
    else:
        raise LockedError(f"{url}: the lock {url}{LOCK_SUFFIX} changed hands while this took it; try again")
    try:
        yield key
    finally:
        with contextlib.suppress(Exception):
            if fs.cat_file(key) == body:
                fs.rm_file(key)


# --------------------------------------------------------------------------------------------------
# Staging: what a command uses
# --------------------------------------------------------------------------------------------------

def renamed(exc: UserError, replacements: dict[str, str]) -> UserError:
    """``exc`` (a copy, of the same class) with each key of ``replacements`` in its message replaced by its value,
    longest first; ``exc`` itself when none occurs."""
    text = changed = str(exc)
    for old, new in sorted(replacements.items(), key=lambda kv: -len(kv[0])):
        changed = changed.replace(old, new)
    if changed == text:
        return exc
    out = copy.copy(exc)
    out.args = (changed,)
    return out


#: Staged local paths -> their URLs, for messages that name a path (:func:`shown`).
_SHOWN: dict[str, str] = {}


def shown(path: str | Path) -> str:
    """How to name ``path`` in a message: its URL when it is (inside) a staged folder, else the path."""
    text = str(path)
    for local, url in sorted(_SHOWN.items(), key=lambda kv: -len(kv[0])):
        if text == local or text.startswith(local + "/"):
            return url + text[len(local):]
    return text


def _mirror(url: str) -> Path:
    """A URL's place under a staging root: ``<scheme>/<netloc>/<path>``."""
    scheme, rest = url.split("://", 1)
    parts = [p for p in rest.split("/") if p not in ("", ".", "..")]
    return Path(scheme, *parts)


@dataclass
class _Output:
    url: str
    local: Path
    kind: FolderKind | None  # None: one file
    force: bool


@dataclass
class Staging:
    """The staging of one command's URLs (module docstring). Use as a context manager::

        with Staging("label") as st:
            drives = [st.input(x, DRIVE_KIND) for x in args.drives]   # local paths
            out = st.output(args.out, DATASET_KIND, force=args.force)  # local path, published on success
            ...

    Local paths pass through untouched. Errors raised in the block that name a staged path are raised again
    naming its URL. The staging folder (``RVD_STAGING_DIR``, else the system's temporary folder) is removed
    at the end.
    """

    command: str
    root: Path | None = None
    say: Any = None
    _outputs: list[_Output] = field(default_factory=list)
    _names: dict[str, str] = field(default_factory=dict)
    _stack: contextlib.ExitStack = field(default_factory=contextlib.ExitStack)

    def __enter__(self) -> Staging:
        return self

    def _root(self) -> Path:
        if self.root is None:
            base = os.environ.get("RVD_STAGING_DIR") or tempfile.gettempdir()
            Path(base).mkdir(parents=True, exist_ok=True)
            self.root = Path(tempfile.mkdtemp(prefix="rvd-staging-", dir=base))
            self._stack.callback(shutil.rmtree, self.root, True)
        return self.root

    def local(self, url: str) -> Path:
        path = self._root() / _mirror(url)
        self._names[str(path)] = url
        _SHOWN[str(path)] = url
        self._stack.callback(_SHOWN.pop, str(path), None)
        return path

    def input(self, target: str | Path, kind: FolderKind) -> Path:
        """``target`` as a local path: downloaded (and its manifest required) when it is a URL."""
        if not is_url(target):
            return Path(target)
        url = str(target).rstrip("/")
        local = self.local(url)
        if (local / MANIFEST).is_file():
            return local  # staged already in this command
        t0 = time.perf_counter()
        fetch_folder(url, local, kind)
        if self.say is not None:
            size = sum(p.stat().st_size for p in local.rglob("*") if p.is_file())
            self.say(f"fetched {url}: {size / 1e6:.1f} MB in {time.perf_counter() - t0:.1f} s")
        return local

    def output(self, target: str | Path, kind: FolderKind | None, *, force: bool = False) -> Path:
        """``target`` as a local path to write: for a URL, a staging path published when the block succeeds.
        Refused at once: an existing complete output without ``force``, or a URL another writer holds."""
        if not is_url(target):
            return Path(target)
        url = str(target).rstrip("/")
        self._stack.enter_context(remote_lock(url, self.command))
        fs, root = filesystem(url)
        exists = remote_complete(url) if kind is not None else fs.exists(root)
        if exists and not force:
            what = kind.what if kind is not None else "file"
            raise UserError(f"{url}: a {what} exists here (use --force to replace it)")
        remove_partial(url)
        local = self.local(url)
        local.parent.mkdir(parents=True, exist_ok=True)
        self._outputs.append(_Output(url, local, kind, force))
        return local

    def publish(self) -> None:
        for out in self._outputs:
            t0 = time.perf_counter()
            if out.kind is None:
                sent: int | None = publish_file(out.local, out.url)
            else:
                sent = publish_folder(out.local, out.url, force=out.force)
            if self.say is not None:
                self.say(f"{out.url}: the same {out.kind.what} is there already: kept" if sent is None else
                         f"published {out.url}: {sent / 1e6:.1f} MB in {time.perf_counter() - t0:.1f} s")

    def rename(self, exc: UserError) -> UserError:
        """``exc`` with every staged path in its message replaced by its URL."""
        names = {**{local + PARTIAL_SUFFIX: url for local, url in self._names.items()}, **self._names}
        if self.root is not None:
            names[str(self.root) + "/"] = ""
        return renamed(exc, names)

    def __exit__(self, kind, exc, tb) -> bool:
        try:
            if exc is None:
                self.publish()
        except UserError as e:
            raise self.rename(e) from None
        finally:
            self._stack.close()  # the locks released, the staging folder removed, whatever happened
        if isinstance(exc, UserError):
            renamed = self.rename(exc)
            if renamed is not exc:
                raise renamed from None
        return False


# --------------------------------------------------------------------------------------------------
# A folder of folders (rvd generate's DIR) on object storage
# --------------------------------------------------------------------------------------------------

def tree_staging_dir(url: str) -> Path:
    """Where ``rvd generate --out URL`` makes its drives: one folder per URL that outlives a stopped run
    (``RVD_STAGING_DIR``, else the system's temporary folder), so that the next run resumes there."""
    import hashlib

    base = Path(os.environ.get("RVD_STAGING_DIR") or tempfile.gettempdir())
    return base / f"rvd-generate-{hashlib.sha256(url.encode()).hexdigest()[:16]}"


def fetch_bytes(url: str) -> bytes:
    """One object's bytes; a DataError naming ``url`` when it is not there."""
    fs, key = filesystem(url)
    try:
        return fs.cat_file(key)
    except FileNotFoundError:
        raise DataError(f"{url}: missing") from None
    except Exception as e:
        raise _fs_error(url, "download", e) from None


def fetch_file(url: str, local: Path) -> bool:
    """Download one object to ``local`` (atomically, :func:`rvd.atomic.write_bytes_atomic`); False when there
    is none."""
    try:
        data = fetch_bytes(url)
    except DataError:
        return False
    local.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(local, data)
    return True


def publish_tree(local: Path, url: str, folders: list[str], files: list[str], *, force: bool,
                 say: Any = None) -> None:
    """Publish the complete manifest-last folders ``folders`` (relative to ``local``; each skipped when the
    same complete folder is already at the URL) and then the plain files ``files`` of ``local`` to ``url``."""
    sent, t0 = 0, time.perf_counter()
    for rel in folders:
        if (local / rel / MANIFEST).is_file():
            sent += publish_folder(local / rel, _join(url, rel), force=force) or 0
    for rel in files:
        if (local / rel).is_file():
            sent += publish_file(local / rel, _join(url, rel))
    if say is not None:
        say(f"published {url}: {len(folders)} folders and {len(files)} files, {sent / 1e6:.1f} MB uploaded in "
            f"{time.perf_counter() - t0:.1f} s")
