"""Making many drives (``rvd generate``): a SPEC's drives on the engine, resumable, one lock per folder.

Layout of the output folder ``DIR`` (docs/generation.md)::

    DIR/.lock              held (flock, :func:`rvd.locks.folder_lock`) by the run writing here; a second run
                           is refused with one line naming its pid
    DIR/plan.json          the SPEC expanded: every drive's name, scenario, seed and overrides
    DIR/drives/<name>/     one drive each, written by :func:`harness.recording.record_drive` exactly as
                           ``rvd simulate`` writes it (atomic: ``<name>.partial/`` until complete)
    DIR/running/<name>.json  while a drive is being made: the worker's host, pid and start time
    DIR/failures.json      the drives that failed in the last run, each with its one-line reason
    DIR/summary.json       the last run's figures (what :func:`format_summary` prints) and ``runs``: every
                           run's, in order

A drive already complete, verified (every file hashed against its manifest) and made from the
same scenario is skipped; a partial one is made again; a complete one from another scenario is
refused unless ``force``. Each drive is one unit of :class:`rvd.engine.Engine` work in a worker
process; a worker that dies has its drive retried by Ray (the SPEC's ``retries``), a drive that
fails by itself is recorded in ``failures.json`` and the others go on. The engine gets the drives longest
first (:func:`longest_first`), so that a long one does not run alone at the end.
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.generation_spec import DriveUnit, GenerationPlan
from harness.recording import StageTimes, record_drive
from harness.scenario import Scenario
from rvd.atomic import write_json_atomic
from rvd.drive import DRIVE_KIND, Drive
from rvd.engine import Engine, Outcome
from rvd.errors import DataError, UserError
from rvd.locks import folder_lock
from rvd.manifest import is_complete, open_folder
from sim.errors import TrafficError


@dataclass
class GenerationSummary:
    """What one ``rvd generate`` run did."""

    drives: int = 0
    made: int = 0
    reused: int = 0
    failed: int = 0
    frames: int = 0
    rendered_frame_sets: int = 0
    simulated_s: float = 0.0
    made_simulated_s: float = 0.0
    wall_s: float = 0.0
    #: the workers the run used (0: nothing to make, no engine started) and those asked for (None: the machine's)
    workers: int = 0
    requested_workers: int | None = None
    failures: list[dict[str, Any]] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        rate = self.made_simulated_s / self.wall_s if self.wall_s > 0 else 0.0
        per_hour = 3600.0 * self.made / self.wall_s if self.wall_s > 0 else 0.0
        return {"drives": self.drives, "made": self.made, "reused": self.reused, "failed": self.failed,
                "camera_frames": self.frames, "rendered_frame_sets": self.rendered_frame_sets,
                "simulated_hours": self.simulated_s / 3600.0, "wall_s": self.wall_s, "workers": self.workers,
                "requested_workers": self.requested_workers, "simulated_s_per_wall_s": rate,
                "drives_per_hour": per_hour}


def format_summary(summary: GenerationSummary, out: Path) -> str:
    """The summary ``rvd generate`` prints (a few lines)."""
    d = summary.as_dict()
    lines = [f"{out}: {d['drives']} drives: {d['made']} made, {d['reused']} already complete, {d['failed']} failed",
             f"frames: {d['camera_frames']} camera frames ({d['rendered_frame_sets']} frame sets rendered); "
             f"simulated {summary.simulated_s / 3600:.3f} h ({summary.simulated_s:.0f} s)",
             (f"wall time {summary.wall_s:.1f} s on {summary.workers} worker(s): "
              f"{d['simulated_s_per_wall_s']:.2f} simulated s per wall s, {d['drives_per_hour']:.0f} drives/hour"
              if summary.workers else f"wall time {summary.wall_s:.1f} s: nothing to make, no worker started")]
    if summary.failures:
        lines.append(f"failures ({out / 'failures.json'}):")
        lines += [f"  {f['drive']}: {f['reason']}" for f in summary.failures]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# One drive (runs in a worker process)
# --------------------------------------------------------------------------------------------------

def drive_state(path: Path, scenario: Scenario) -> str:
    """``"absent"`` (nothing complete there), ``"complete"`` (verified, same scenario, made from the same files:
    a network or an .xosc edited in place is another world) or ``"other"``."""
    if not is_complete(path):
        return "absent"
    try:
        drive = Drive(open_folder(path, DRIVE_KIND, verify_all=True))
    except DataError:
        return "absent"  # corrupt: made again (the writer replaces it under force)
    same = drive.meta.get("scenario") == json.loads(json.dumps(scenario.to_dict())) and \
        drive.meta.get("sources", []) == json.loads(json.dumps(scenario.sources()))
    return "complete" if same else "other"


def render_threads(workers: int, address: str | None) -> int:
    """llvmpipe rasteriser threads per drive unit: the cores of this machine shared among the workers of a
    local instance (one worker on 2 cores renders on both, as a plain loop of ``record_drive`` does); 1 on a
    cluster, whose nodes' cores this process cannot see."""
    if address is not None:
        return 1
    return max(1, (os.cpu_count() or 1) // max(workers, 1))


def expected_work(scenario: Scenario) -> float:
    """A drive's work, relative: seconds of driving times the pixels a frame set renders (the rig's cameras at
    its scale), a quarter of it where only the frames selection keeps are rendered (about 2 of a camera's
    frames a second, besides the traffic and the radar, which every drive pays). Only its order matters:
    :func:`longest_first`."""
    rig = scenario.rig
    pixels = (3 if rig.stereo else 2) * rig.scale ** 2
    return scenario.duration_s * pixels * (1.0 if scenario.recording.render_frames == "all" else 0.25)


def longest_first(units: list[DriveUnit]) -> list[DriveUnit]:
    """``units`` in the order the engine is given them: the most :func:`expected_work` first, ties in SPEC order.

    With one worker per core and units of unequal length, a long drive submitted last runs alone at the end
    while the other workers idle; longest first (the LPT rule) leaves the short ones to fill the tail. Each
    drive is made from its own seed, so the order changes no drive, only when each is done."""
    return sorted(units, key=lambda u: -expected_work(u.scenario))  # (sorted is stable: ties keep SPEC order)


def make_drive(scenario: Scenario, path: str, running_dir: str, force: bool, threads: int = 1) -> dict[str, Any]:
    """Record one drive at ``path`` (a worker's unit of work); returns its figures, ``render_contexts`` among
    them: how many GL context sets the drive ``built`` and how many it ``reused`` from the worker's pool (a
    worker's drives after its first build none).

    While it runs, ``running_dir/<name>.json`` names the worker (host, pid); it is removed at the end.
    ``threads``: Mesa llvmpipe's rasteriser threads (:func:`render_threads`), set before the worker's
    first render (a worker keeps the number its first drive set).
    """
    # The worker's share of the cores: llvmpipe would otherwise start a rasteriser thread per core of the
    # node in every worker, and two workers on 2 cores would each run two.
    os.environ.setdefault("LP_NUM_THREADS", str(max(1, int(threads))))
    out = Path(path)
    marker = Path(running_dir) / f"{out.name}.json"
    write_json_atomic(marker, {"drive": out.name, "host": socket.gethostname(), "pid": os.getpid(),
                               "started_unix_s": time.time()})
    from sensors.render.contexts import render_cache_info  # the worker's pool of GL contexts (warm across drives)

    times = StageTimes()
    pool_before = render_cache_info()
    try:
        record_drive(scenario, out, force=force, times=times)
    except TrafficError as exc:  # as `rvd simulate` says it
        raise UserError(f"{scenario.source or scenario.name}: traffic: {exc}") from None
    finally:
        marker.unlink(missing_ok=True)
    pool_after = render_cache_info()
    return {"frame_sets": times.frame_sets, "radar_scans": times.radar_scans, "wall_s": times.total_s,
            "stage_s": dict(times.seconds), "pid": os.getpid(), "host": socket.gethostname(),
            "render_contexts": {"built": pool_after.misses - pool_before.misses,
                                "reused": pool_after.hits - pool_before.hits}}


def _drive_frames(path: Path) -> int:
    return _meta_frames(json.loads((path / "meta.json").read_text()))


# --------------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------------

#: Where else a complete drive may be (``rvd generate --out URL``: on the store): for a unit, ("complete",
#: its meta), ("other", None) for a drive of another scenario there, or ("absent", None).
Elsewhere = Callable[[DriveUnit], tuple[str, dict[str, Any] | None]]


def _meta_frames(meta: dict[str, Any]) -> int:
    return int(sum(c["n_frames"] for c in meta["sensors"]["cameras"].values()))


def _triage(plan: GenerationPlan, drives_dir: Path, force: bool, summary: GenerationSummary,
            elsewhere: Elsewhere | None = None) -> list[DriveUnit]:
    """The units still to make; complete ones (here, or ``elsewhere``) are counted as reused."""
    todo: list[DriveUnit] = []
    for unit in plan.units:
        state, meta = drive_state(drives_dir / unit.name, unit.scenario), None
        if state == "absent" and elsewhere is not None and not force:
            state, meta = elsewhere(unit)
        if state == "complete" and not force:
            summary.reused += 1
            summary.frames += _meta_frames(meta) if meta is not None else _drive_frames(drives_dir / unit.name)
            summary.simulated_s += unit.scenario.duration_s
        elif state == "other" and not force:
            raise UserError(f"{drives_dir / unit.name}: holds a drive of another scenario, seed or override "
                            "than the SPEC's; use another --out or --force")
        else:
            todo.append(unit)
    return todo


def generate(plan: GenerationPlan, out: str | Path, *, workers: int | None = None, address: str | None = None,
             force: bool = False, on_outcome: Callable[[Outcome, int, int], None] | None = None,
             elsewhere: Elsewhere | None = None) -> GenerationSummary:
    """Make every drive of ``plan`` under ``out/drives/`` (module docstring); returns the summary.

    ``workers`` / ``address``: the engine's (:class:`rvd.engine.Engine`; with neither, a local Ray
    instance with a worker per core). ``on_outcome(outcome, done, total)`` is called per drive made.
    ``elsewhere``: where else a complete drive counts as made (:data:`Elsewhere`).
    """
    out = Path(out)
    t0 = time.perf_counter()
    with folder_lock(out, "generate"):
        drives_dir, running = out / "drives", out / "running"
        drives_dir.mkdir(exist_ok=True)
        for stale in running.glob("*.json") if running.exists() else ():  # from a run that was killed
            stale.unlink()
        running.mkdir(exist_ok=True)
        write_json_atomic(out / "plan.json", {"spec": Path(plan.source).name, "retries": plan.retries,
                                              "drives": [u.describe() for u in plan.units]}, indent=1)
        summary = GenerationSummary(drives=len(plan.units), requested_workers=workers)
        todo = _triage(plan, drives_dir, force, summary, elsewhere)
        by_name = {u.name: u for u in todo}
        engine = Engine(workers=workers, address=address, retries=plan.retries) if todo else None
        units: list[tuple[str, tuple[Any, ...]]] = []
        try:
            if engine is not None:
                engine.start()
                summary.workers = engine.workers
                threads = render_threads(engine.workers, address)
                units = [(u.name, (u.scenario, str(drives_dir / u.name), str(running), True, threads))
                         for u in longest_first(todo)]
            outcomes = engine.map_unordered(make_drive, units) if engine is not None else iter(())
            for done, outcome in enumerate(outcomes, start=1):
                unit = by_name[outcome.key]
                if outcome.ok:
                    summary.made += 1
                    summary.rendered_frame_sets += int(outcome.value["frame_sets"])
                    summary.frames += _drive_frames(drives_dir / unit.name)
                    summary.simulated_s += unit.scenario.duration_s
                    summary.made_simulated_s += unit.scenario.duration_s
                else:
                    summary.failed += 1
                    summary.failures.append({"drive": unit.name, "scenario": unit.scenario.name, "seed": unit.seed,
                                             "overrides": unit.overrides, "reason": outcome.error})
                    write_json_atomic(out / "failures.json", {"failures": summary.failures}, indent=1)
                if on_outcome is not None:
                    on_outcome(outcome, done, len(units))
        finally:
            if engine is not None:
                engine.close()
        summary.wall_s = time.perf_counter() - t0
        summary.failures.sort(key=lambda f: f["drive"])
        write_json_atomic(out / "failures.json", {"failures": summary.failures}, indent=1)
        write_json_atomic(out / "summary.json", _summary_json(out / "summary.json", summary), indent=1)
    return summary


def _summary_json(path: Path, summary: GenerationSummary) -> dict[str, Any]:
    """``summary.json``: this run's figures at the top (what :func:`format_summary` prints) and ``runs``, every
    run's figures in order (an earlier file's figures are kept, never overwritten)."""
    runs: list[dict[str, Any]] = []
    try:
        earlier = json.loads(path.read_text())
        if isinstance(earlier, dict):
            runs = earlier.get("runs") or [{k: v for k, v in earlier.items() if k != "runs"}]
    except (OSError, ValueError):
        pass
    now = summary.as_dict()
    return {**now, "runs": [*runs, now]}


def label_generated(out: str | Path, *, workers: int | None = None, address: str | None = None,
                    quiet: bool = False) -> dict[str, Any]:
    """``rvd generate --label``: label every complete drive of ``out/drives`` (in plan order) into
    ``out/dataset`` on the engine (whole drives to each split); returns the dataset's manifest.

    A complete dataset of exactly these drives is kept; any other is replaced."""
    # Labelling loads the label pipeline, which generation alone never needs.
    from rvd.labelling.pipeline import format_manifest_statistics

    out = Path(out)
    plan = json.loads((out / "plan.json").read_text())
    drives = [out / "drives" / d["name"] for d in plan["drives"] if is_complete(out / "drives" / d["name"])]
    if not drives:
        raise UserError(f"{out / 'drives'}: no complete drive to label")
    dataset_dir = out / "dataset"
    engine = Engine(workers=workers, address=address)  # started only if there is labelling to do
    with folder_lock(out, "generate --label"):
        t0 = time.perf_counter()
        try:
            manifest, labelled = label_once(drives, dataset_dir, engine)
        finally:
            engine.close()
        dt = time.perf_counter() - t0
    if not labelled:
        if not quiet:
            print(f"{dataset_dir}: complete, of these {len(drives)} drives: kept")
        return manifest
    if not quiet:
        n = sum(manifest["splits"].values())
        print(f"wrote {dataset_dir}: {n} frames from {len(drives)} drives in {dt:.1f} s ({n / dt:.1f} frames/s)")
        print(format_manifest_statistics(manifest))
    return manifest


def label_once(drives: list[Path], dataset_dir: Path, engine: Engine) -> tuple[dict[str, Any], bool]:
    """The dataset of ``drives`` (in this order) at ``dataset_dir``: kept when a complete one of exactly
    these drives is there, else labelled on ``engine`` (started here if it is not yet; any other dataset
    there is replaced). Returns (manifest, whether it was labelled now)."""
    # The dataset reader and the label pipeline load only when something is labelled.
    from rvd.dataset import open_dataset
    from rvd.labelling.pipeline import label_drives

    try:
        manifest = open_dataset(dataset_dir).manifest
        if [d["name"] for d in manifest["drives"]] == [d.name for d in drives]:
            return manifest, False
    except UserError:
        pass
    engine.start()
    return label_drives(drives, dataset_dir, force=dataset_dir.exists(), engine=engine), True
