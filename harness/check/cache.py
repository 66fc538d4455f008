"""The drive cache: drives (and datasets) made once and kept between runs, keyed by what makes them.

Where: ``$RVD_CACHE_DIR``, else ``$XDG_CACHE_HOME/rvd``, else ``~/.cache/rvd`` (docs/ci.md)::

    CACHE/drives/<scenario>-s<seed>-<key16>/     a drive (rvd's drive format, complete or absent)
    CACHE/datasets/<key16>/                      a dataset of cached drives (the pytest plugin's)
    CACHE/locks/<key16>.lock                     held while one process makes that entry

**The key** of a drive is the sha256 of the scenario as run (every key, after overrides, with its seed and
duration), the source of the code that makes drives (:func:`drive_code_files`: the packages ``sim``,
``sensors``, ``harness`` and the parts of ``rvd`` the recorder imports, not labelling, training, evaluation
or the check itself; ``tests/test_import_boundaries.py`` checks that the recorder never imports those),
the shipped scenarios' files, and the versions of the libraries that shape a drive (numpy, trimesh,
pyrender, PyOpenGL, libsumo, highway-env, gymnasium, opencv). A change to any of them is a new key: a
stale drive is never served. A change to labelling is not: the same drives serve it, which is what lets the
gate compare a labelling change on the very same images.

**Safe under concurrency** (pytest-xdist workers, parallel CI jobs on one cache): the maker of an entry
holds a blocking ``flock`` on its lock file; another process that wants the same entry waits for it and
then finds it complete. Entries are written through ``.partial`` folders and renamed (the drive and
dataset writers' own atomicity), so a killed maker leaves nothing that looks complete.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import importlib.metadata
import json
import os
import subprocess
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
#: The parts of the packages that never make a drive (downstream of the recording).
DOWNSTREAM = ("rvd/labelling/", "rvd/model/", "rvd/training/", "rvd/evaluation/", "rvd/detectors/", "rvd/commands/",
              "rvd/dataset.py", "rvd/dataset_card.py", "rvd/cli.py", "harness/check/", "harness/commands/",
              "harness/stress.py", "harness/stress_report.py", "harness/study.py", "harness/seed_study.py",
              "harness/report.py", "harness/export/", "harness/pytest_plugin.py")
PACKAGES = ("rvd", "sim", "sensors", "harness")
DRIVE_LIBRARIES = ("numpy", "trimesh", "pyrender", "PyOpenGL", "libsumo", "highway-env", "gymnasium",
                   "opencv-python-headless")


def cache_root() -> Path:
    """The cache folder (module docstring)."""
    if os.environ.get("RVD_CACHE_DIR"):
        return Path(os.environ["RVD_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rvd"


def _source_files(packages: Sequence[str] = PACKAGES) -> list[Path]:
    return sorted(p for pkg in packages for p in (REPO / pkg).rglob("*.py") if "__pycache__" not in p.parts)


def drive_code_files() -> list[Path]:
    """The source files a drive's key covers (module docstring)."""
    files = [p for p in _source_files() if not p.relative_to(REPO).as_posix().startswith(DOWNSTREAM)]
    return files + sorted(p for p in (REPO / "scenarios").rglob("*") if p.is_file())


def _hash_files(files: Sequence[Path]) -> str:
    h = hashlib.sha256()
    for p in files:
        h.update(p.relative_to(REPO).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


@functools.lru_cache(maxsize=1)
def drive_code_identity() -> str:
    """sha256 of the code, scenario files and library versions that make a drive."""
    versions = {}
    for lib in DRIVE_LIBRARIES:
        try:
            versions[lib] = importlib.metadata.version(lib)
        except importlib.metadata.PackageNotFoundError:
            versions[lib] = "absent"
    return hashlib.sha256((_hash_files(drive_code_files()) + json.dumps(versions, sort_keys=True)).encode()
                          ).hexdigest()


@functools.lru_cache(maxsize=1)
def source_identity() -> str:
    """sha256 of every source file of the four packages (the code identity of everything downstream too)."""
    return _hash_files(_source_files())


def code_identity() -> dict[str, Any]:
    """What a baseline records of the code it came from: the git commit (with whether the tree had changes),
    rvd's version, the source's sha256 and the drive code's."""
    from rvd import __version__

    commit = dirty = None
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        if (REPO / ".git").exists():
            commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                                    timeout=10, check=True).stdout.strip() or None
            status = subprocess.run(["git", "status", "--porcelain", "--", *PACKAGES], cwd=REPO, capture_output=True,
                                    text=True, timeout=10, check=True).stdout
            dirty = bool(status.strip())
    return {"git_commit": commit, "git_dirty": dirty, "rvd_version": __version__,
            "source_sha256": source_identity(), "drive_code_sha256": drive_code_identity()}


def drive_key(scenario: Any) -> str:
    """The cache key (sha256 hex) of the drive ``scenario`` (a :class:`harness.scenario.Scenario`) makes: its
    settings, the bytes of the files its world is made from (a network, an .xosc: ``Scenario.sources``) and
    the code's identity."""
    text = json.dumps({"scenario": scenario.to_dict(), "sources": scenario.sources(), "code": drive_code_identity()},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


@contextlib.contextmanager
def _waiting_lock(root: Path, key: str) -> Iterator[None]:
    locks = root / "locks"
    locks.mkdir(parents=True, exist_ok=True)
    fd = os.open(locks / f"{key[:16]}.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # blocking: another maker of this entry finishes first
        yield
    finally:
        os.close(fd)


def cached_drive(scenario: Any, *, root: Path | None = None, say: Callable[[str], None] | None = None) -> Path:
    """The drive of ``scenario``, from the cache or recorded into it now (module docstring)."""
    from harness.recording import record_drive
    from rvd.drive import is_complete_drive

    root = root or cache_root()
    key = drive_key(scenario)
    path = root / "drives" / f"{scenario.name}-s{scenario.seed}-{key[:16]}"
    if is_complete_drive(path):
        return path
    with _waiting_lock(root, key):
        if not is_complete_drive(path):
            if say:
                say(f"cache: recording {path.name} ({scenario.name}, seed {scenario.seed}, "
                    f"{scenario.duration_s:g} s)")
            os.environ.setdefault("LP_NUM_THREADS", "1")
            record_drive(scenario, path, force=path.exists())
    return path


def dataset_key(drives: Sequence[Path], settings: Any) -> str:
    """A dataset's key: its drives (their manifests' sha256), the labelling settings and all the source."""
    h = hashlib.sha256(source_identity().encode())
    for d in drives:
        h.update(hashlib.sha256((Path(d) / "manifest.json").read_bytes()).digest())
    from rvd.typed_config import to_dict

    h.update(json.dumps(to_dict(settings), sort_keys=True).encode())
    return h.hexdigest()


def cached_dataset(drives: Sequence[Path], settings: Any = None, *, root: Path | None = None) -> Path:
    """The dataset of ``drives`` labelled with ``settings`` (default :class:`rvd.labelling.pipeline.LabelSettings`),
    from the cache or labelled into it now."""
    from rvd.dataset import open_dataset
    from rvd.errors import DataError
    from rvd.labelling.pipeline import LabelSettings, label_drives

    settings = settings or LabelSettings()
    root = root or cache_root()
    key = dataset_key(drives, settings)
    path = root / "datasets" / key[:16]
    with _waiting_lock(root, key):
        try:
            open_dataset(path)
        except DataError:
            label_drives(list(drives), path, settings, force=path.exists())
    return path
