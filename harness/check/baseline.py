"""The baseline file of a check: what a paired comparison needs, compressed, with where it came from.

One file (a zip of ``.npy`` arrays, deflated, every entry dated 1980-01-01 so that the bytes depend only on
the content; readable with ``numpy.load``):

- ``baseline.json``: ``{"format": "rvd-check-baseline", "version": 1, "suite": NAME, "suite_sha256": ...,
  "code": {git commit, rvd version, source and drive-code sha256}, "settings": the suite's [check],
  "cases": {CASE: {"drives": [{"name", "scenario", "seed", "parts": {PART: sha256}}], "meta": {...}}}}``;
- ``CASE/NAME.npy``: the case's evidence arrays (:mod:`harness.check.evidence`): per image and per scan.

A drive's **parts** (:func:`drive_parts`) are the sha256 of the manifest entries of each: ``traffic``
(``truth/actors.npz``, ``truth/ego_poses.npz``, ``egomotion.npz``), ``radar`` (``radar/``,
``truth/radar.npz``), ``frames`` (``cameras/``), ``truth`` (``truth/cameras/``, ``truth/static_world.npz``),
``detections`` (``detections/``) and ``meta`` (``meta.json``, ``calibration.json``). The drive format's
manifest already holds every file's sha256, so no file is read again.

A file that is not such a baseline, of another format version, of another suite, or missing a case is one
line naming the file and the key, exit status 2 (:class:`CheckInputError`).
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from harness.check.metrics import CaseEvidence
from rvd.atomic import write_bytes_atomic
from rvd.errors import UserError

FORMAT = "rvd-check-baseline"
VERSION = 1
PARTS = ("traffic", "radar", "frames", "truth", "detections", "meta")
_DATE = (1980, 1, 1, 0, 0, 0)


class CheckInputError(UserError):
    """Bad input to a check (a suite, a baseline): exit status 2."""

    exit_code = 2


def part_of(relpath: str) -> str:
    """The part of a drive a file belongs to (module docstring)."""
    if relpath.startswith("cameras/"):
        return "frames"
    if relpath.startswith("radar/") or relpath == "truth/radar.npz":
        return "radar"
    if relpath in ("truth/actors.npz", "truth/ego_poses.npz", "egomotion.npz"):
        return "traffic"
    if relpath.startswith("truth/"):
        return "truth"
    if relpath.startswith("detections/"):
        return "detections"
    return "meta"


def drive_parts(drive: str | Path) -> dict[str, str]:
    """{part: sha256} of a complete drive, from its manifest."""
    files = json.loads((Path(drive) / "manifest.json").read_text())["files"]
    lines: dict[str, list[str]] = {p: [] for p in PARTS}
    for rel in sorted(files):
        lines[part_of(rel)].append(f"{rel} {files[rel]['sha256']}")
    return {p: hashlib.sha256("\n".join(v).encode()).hexdigest() for p, v in lines.items()}


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(a), allow_pickle=False)
    return buf.getvalue()


def baseline_bytes(header: Mapping[str, Any], evidence: Mapping[str, CaseEvidence]) -> bytes:
    """The baseline file's bytes: ``header`` (the JSON, without the evidence) and each case's arrays."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as z:
        info = zipfile.ZipInfo("baseline.json", _DATE)
        info.compress_type = zipfile.ZIP_DEFLATED
        z.writestr(info, json.dumps(header, sort_keys=True, indent=1, allow_nan=False).encode())
        for case in sorted(evidence):
            for name in sorted(evidence[case].arrays):
                info = zipfile.ZipInfo(f"{case}/{name}.npy", _DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                z.writestr(info, _npy(evidence[case].arrays[name]))
    return buf.getvalue()


def write_baseline(path: str | Path, header: Mapping[str, Any], evidence: Mapping[str, CaseEvidence]) -> Path:
    """Write the baseline atomically (a temporary file renamed into place)."""
    p = Path(path)
    write_bytes_atomic(p, baseline_bytes(header, evidence))
    return p


def read_baseline(path: str | Path, *, suite_name: str, suite_sha256: str, cases: list[str]
                  ) -> tuple[dict[str, Any], dict[str, CaseEvidence]]:
    """The header and each case's evidence of the baseline at ``path``, checked against the suite."""
    p = Path(path)
    if not p.is_file():
        raise CheckInputError(f"{p}: no baseline there (make one with --update)")
    try:
        with zipfile.ZipFile(p) as z:
            names = z.namelist()
            if "baseline.json" not in names:
                raise CheckInputError(f"{p}: baseline.json: missing: not a check baseline")
            header = json.loads(z.read("baseline.json"))
            arrays: dict[str, dict[str, np.ndarray]] = {}
            for n in names:
                if n.endswith(".npy") and "/" in n:
                    case, name = n.split("/", 1)
                    arrays.setdefault(case, {})[name[:-4]] = np.load(io.BytesIO(z.read(n)), allow_pickle=False)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, zipfile.LargeZipFile) as exc:
        raise CheckInputError(f"{p}: not a readable check baseline ({type(exc).__name__}: {exc})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        got = header.get("format") if isinstance(header, dict) else header
        raise CheckInputError(f"{p}: format: expected {FORMAT!r}, got {got!r}")
    if header.get("version") != VERSION:
        raise CheckInputError(f"{p}: version: format version {header.get('version')!r}; this rvd reads {VERSION} "
                              "(refresh the baseline with --update)")
    if header.get("suite") != suite_name:
        raise CheckInputError(f"{p}: suite: a baseline of suite {header.get('suite')!r}, not of {suite_name!r}")
    if header.get("suite_sha256") != suite_sha256:
        raise CheckInputError(f"{p}: suite_sha256: made for other cases or systems of suite {suite_name!r} "
                              "(the suite changed); refresh it deliberately with --update")
    out = {}
    for case in cases:
        meta = header.get("cases", {}).get(case)
        if meta is None or case not in arrays:
            raise CheckInputError(f"{p}: cases.{case}: missing from the baseline")
        try:
            out[case] = CaseEvidence(arrays[case], meta["meta"])
        except (KeyError, TypeError):
            raise CheckInputError(f"{p}: cases.{case}.meta: missing or malformed") from None
    return header, out
