"""``rvd check``: run a suite's cases, gather the evidence, compare it with the baseline, and say the verdict.

The steps (docs/ci.md):

1. The baseline is read and checked against the suite first (unless ``--update``): a bad one stops the check
   before anything runs, and nothing is written.
2. The results of an earlier check in ``OUT`` (``check.json``, ``check.md``) are removed, so a failed check
   never leaves older results that look current.
3. Each case's drives come from the drive cache (:mod:`harness.check.cache`: made once per scenario as run
   and drive code); each case is labelled into ``OUT/work/CASE/dataset`` (every time: labelling is under
   test); a ``train`` system is trained on its training case into ``OUT/work/runs/NAME``; every system is
   run on every scored case through the detector interface (:mod:`rvd.detectors.systems`).
4. **The world first.** Each drive's parts (traffic, radar, frames, truth, detections, meta) are hashed from
   its manifest and compared with the baseline's. Where any differ, the check says so before any metric,
   naming the drives and the parts; then, by the suite's ``world`` rule, compares unpaired (``unpaired``,
   the default) or refuses (``strict``: exit 2).
5. Every metric row is compared (:mod:`harness.check.compare`); ``check.json`` and ``check.md`` are written.
   Exit 0: no regression; 1: a regression established; 2: bad input, a missing baseline, or the world
   changed under ``strict``. ``--update`` writes the baseline instead (atomically) and says what moved.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harness.check.baseline import (
    FORMAT,
    VERSION,
    CheckInputError,
    drive_parts,
    read_baseline,
    write_baseline,
)
from harness.check.cache import cached_drive, code_identity
from harness.check.compare import REGRESSION, Comparison, compare_case, gate_level
from harness.check.evidence import case_evidence
from harness.check.metrics import CaseEvidence, parse_metric_key, rows_of
from harness.check.report import check_markdown
from harness.check.suite import Case, Suite, SuiteSystem
from rvd.atomic import write_json_atomic, write_text_atomic
from rvd.dataset import SPLITS, open_dataset
from rvd.detectors.systems import BUILTIN, BuiltinSystem, PythonSystem, System

RESULTS = ("check.json", "check.md")
EXIT_OK, EXIT_REGRESSION, EXIT_INPUT = 0, 1, 2


@dataclass
class CaseRun:
    """One case as run now: its drives (paths and parts), its dataset and its evidence (scored cases)."""

    case: Case
    drives: list[Path]
    parts: list[dict[str, str]]
    dataset: Path
    timings: dict[str, float] = field(default_factory=dict)
    evidence: CaseEvidence | None = None
    seconds: dict[str, float] = field(default_factory=dict)

    def drives_json(self) -> list[dict[str, Any]]:
        return [{"name": u.name, "scenario": u.scenario.name, "seed": u.seed, "seconds": u.scenario.duration_s,
                 "parts": p} for u, p in zip(self.case.units, self.parts, strict=True)]


@dataclass
class CheckResult:
    exit_code: int
    comparisons: list[Comparison]
    world: dict[str, Any]
    out: Path
    summary: dict[str, Any]


def _label(case: Case, drives: list[Path], out: Path, say: Callable[[str], None]) -> tuple[Path, dict[str, float]]:
    from rvd.drive import open_drive
    from rvd.labelling.pipeline import label_drives

    dataset = out / "work" / case.name / "dataset"
    t0 = time.perf_counter()
    label_drives(drives, dataset, force=dataset.exists())
    label_s = time.perf_counter() - t0
    ds = open_dataset(dataset)
    opened = {x["name"]: open_drive(drives[k]) for k, x in enumerate(ds.manifest["drives"])}
    wanted = [(opened[f["drive"]], int(f["frame_index"])) for split in SPLITS if ds.manifest["splits"].get(split)
              for f in ds.split(split).frames]
    n = len(wanted)
    t0 = time.perf_counter()
    for d, i in wanted:  # the bare baseline: read, hash and decode the same frames, nothing else
        d.frame(d.rig.camera_a.name, i)
    read_s = time.perf_counter() - t0
    say(f"check: {case.name}: labelled {n} frames in {label_s:.1f} s")
    return dataset, {"label_s_per_frame": label_s / max(n, 1), "frame_read_s_per_frame": read_s / max(n, 1)}


def _system(s: SuiteSystem, runs: Mapping[str, Path], suite_dir: Path) -> System:
    from rvd.detectors.command import CommandSystem
    from rvd.detectors.interface import load_factory
    from rvd.detectors.ssd_run import RunDetector

    if s.route == "builtin":
        return BuiltinSystem(s.value)
    if s.route in ("model", "train"):
        run = runs[s.name] if s.route == "train" else suite_dir / s.value  # a model's folder: relative to the suite
        return PythonSystem(RunDetector(run), name=s.name)
    if s.route == "factory":
        return PythonSystem(load_factory(s.value, s.args), factory=s.value, args=s.args, name=s.name)
    return CommandSystem(s.value, name=s.name, input_kind=s.input)


def _train(s: SuiteSystem, dataset: Path, out: Path, say: Callable[[str], None]) -> Path:
    from rvd.training import train
    from rvd.training.config import load_train_config

    run = out / "work" / "runs" / s.name
    config = load_train_config(s.value["config"], fusion=s.value["fusion"], iterations=s.value["iterations"])
    say(f"check: training {s.name} ({s.value['fusion']}, {config.iterations} iterations) on case {s.train_case}")
    train(dataset, run, config, progress=False)
    return run


def run_cases(suite: Suite, out: Path, say: Callable[[str], None]) -> dict[str, CaseRun]:
    """Step 3 of the module docstring: every case's drives, dataset and (scored cases) evidence."""
    runs: dict[str, CaseRun] = {}
    for case in suite.cases:
        t0 = time.perf_counter()
        drives = [cached_drive(u.scenario, say=say) for u in case.units]
        t1 = time.perf_counter()
        dataset, timings = _label(case, drives, out, say)
        runs[case.name] = CaseRun(case, drives, [drive_parts(d) for d in drives], dataset, timings,
                                  seconds={"drives_s": t1 - t0, "label_s": time.perf_counter() - t1})
    trained = {s.name: _train(s, runs[s.train_case].dataset, out, say) for s in suite.systems if s.route == "train"}
    for name, cr in runs.items():
        if not cr.case.score:
            continue
        t0 = time.perf_counter()
        ds = open_dataset(cr.dataset)
        results = {b: BuiltinSystem(b).results(ds, SPLITS) for b in BUILTIN}
        work = out / "work" / name / "systems"
        for s in suite.systems:
            results[s.name] = _system(s, trained, Path(suite.source).parent).results(ds, SPLITS, work_dir=work)
        cr.evidence = case_evidence(ds, results, timings=cr.timings)
        cr.seconds["score_s"] = time.perf_counter() - t0
        say(f"check: {name}: {cr.evidence.meta['n_images']} images, {len(suite.systems)} systems scored")
    return runs


def world_changes(runs: Mapping[str, CaseRun], header: Mapping[str, Any]) -> dict[str, Any]:
    """{case: [{"drive", "parts": [differing parts]}]} for every case whose drives differ from the baseline's."""
    out: dict[str, Any] = {}
    for name, cr in runs.items():
        base = header["cases"].get(name, {}).get("drives", [])
        now = cr.drives_json()
        changes = []
        for k, d in enumerate(now):
            b = base[k] if k < len(base) else None
            if b is None or b.get("name") != d["name"]:
                changes.append({"drive": d["name"], "parts": ["all (no such drive in the baseline)"]})
                continue
            parts = [p for p in d["parts"] if b.get("parts", {}).get(p) != d["parts"][p]]
            if parts:
                changes.append({"drive": d["name"], "parts": parts})
        if len(base) > len(now):
            changes += [{"drive": b.get("name"), "parts": ["all (not made now)"]} for b in base[len(now):]]
        if changes:
            out[name] = changes
    return out


def _header(suite: Suite, runs: Mapping[str, CaseRun]) -> dict[str, Any]:
    return {"format": FORMAT, "version": VERSION, "suite": suite.name, "suite_sha256": suite.identity(),
            "code": code_identity(), "settings": vars(suite.settings),
            "cases": {n: {"drives": cr.drives_json(), "meta": cr.evidence.meta}
                      for n, cr in runs.items() if cr.case.score}}


def _specs(suite: Suite, case: str) -> list[Any]:
    systems = {s.name: s for s in suite.systems}
    return [(parse_metric_key(m.key, systems), m) for m in suite.metrics if case in m.cases]


def compare_all(suite: Suite, runs: Mapping[str, CaseRun], base: Mapping[str, CaseEvidence], world: Mapping[str, Any]
                ) -> list[Comparison]:
    n_gated = sum(len(rows_of(spec, runs[c].evidence)) for c in base for spec, m in _specs(suite, c) if m.gate)
    level = gate_level(suite.settings, n_gated)
    out = []
    for case, ev in base.items():
        now = runs[case].evidence
        paired = case not in world and all(
            np.array_equal(ev.arrays.get(k, np.zeros(0)), now.arrays[k])
            for k in ("images.drive", "images.frame", "scans.drive", "scans.index"))
        out += compare_case(case, _specs(suite, case), ev, now, paired=paired, settings=suite.settings, level=level)
    return out


def _remove_results(out: Path) -> None:
    for name in RESULTS:
        (out / name).unlink(missing_ok=True)


def _write(out: Path, suite: Suite, payload: dict[str, Any], comparisons: list[Comparison]) -> None:
    write_json_atomic(out / "check.json", payload, indent=2, sort_keys=True)
    write_text_atomic(out / "check.md", check_markdown(suite, payload, comparisons))


def run_check(suite: Suite, baseline: str | Path, out: str | Path, *, update: bool = False,
              say: Callable[[str], None] = print) -> CheckResult:
    """The check (module docstring); returns its result (the exit code in it). Bad input raises
    :class:`CheckInputError` (exit 2) before anything is written."""
    out, baseline = Path(out), Path(baseline)
    scored = [c.name for c in suite.scored_cases]
    old: tuple[dict[str, Any], dict[str, CaseEvidence]] | None = None
    if not update:
        old = read_baseline(baseline, suite_name=suite.name, suite_sha256=suite.identity(), cases=scored)
    elif baseline.is_file():
        try:
            old = read_baseline(baseline, suite_name=suite.name, suite_sha256=suite.identity(), cases=scored)
        except CheckInputError as exc:
            say(f"check: the old baseline is not comparable ({exc}); writing a new one")
    out.mkdir(parents=True, exist_ok=True)
    _remove_results(out)
    t0 = time.perf_counter()
    runs = run_cases(suite, out, say)
    header = _header(suite, runs)
    world = world_changes(runs, old[0]) if old else {}
    for case, changes in world.items():
        for c in changes:
            say(f"check: THE WORLD CHANGED: case {case}, drive {c['drive']}: {', '.join(c['parts'])} differ "
                "from the baseline's")
    t1 = time.perf_counter()
    comparisons = compare_all(suite, runs, old[1], world) if old else []
    compare_s = time.perf_counter() - t1
    regressions = [c for c in comparisons if c.gated and c.verdict == REGRESSION]
    strict_refusal = bool(world) and suite.settings.world == "strict" and not update
    exit_code = EXIT_INPUT if strict_refusal else EXIT_REGRESSION if regressions and not update else EXIT_OK
    summary = {"exit_code": exit_code, "regressions": len(regressions),
               "improvements": sum(c.verdict == "improved" for c in comparisons),
               "gated_rows": sum(c.gated for c in comparisons), "level": gate_level(
                   suite.settings, sum(c.gated for c in comparisons)) if comparisons else None,
               "seconds": {"total": round(time.perf_counter() - t0, 3), "compare": round(compare_s, 3),
                           "cases": {n: {k: round(v, 3) for k, v in cr.seconds.items()} for n, cr in runs.items()}}}
    payload = {"format": "rvd-check", "version": 1, "suite": suite.name, "baseline": baseline.name,
               "update": update, "world": {"rule": suite.settings.world, "changed": world},
               "code": {"now": header["code"], "baseline": old[0].get("code") if old else None},
               "summary": summary, "metrics": [] if strict_refusal else [c.to_json() for c in comparisons]}
    if update:
        write_baseline(baseline, header, {n: cr.evidence for n, cr in runs.items() if cr.case.score})
        moved = [c for c in comparisons if c.difference not in (None, 0.0) or c.verdict == "not comparable"]
        say(f"check: wrote the baseline {baseline} ({len(moved)} metric rows moved against the old one)")
        for c in moved:
            say(f"  {c.case} {c.metric}: {c.baseline} -> {c.now}")
    _write(out, suite, payload, [] if strict_refusal else comparisons)
    return CheckResult(exit_code, comparisons, world, out, summary)
