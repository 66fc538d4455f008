"""How long ``rvd run`` will take, said before it starts, from speeds measured on this machine.

Each stage's time is its work times a speed measured here:

- training, per variant: the iterations still to train times the seconds per iteration an earlier
  ``rvd run`` of the same training config and variant measured on this machine, else one warm-up and
  two training steps timed now (:func:`rvd.training.step_timing.seconds_per_iteration`, about 5 s
  per variant on 2 cores; the step alone, without the loader beside it);
- simulate, label, evaluate and report: the seconds per second of driving (per run for the report)
  that an earlier ``rvd run`` of the same scenario measured on this machine; a stage without such a
  record is "not yet measured", and the total is then a lower bound (said so);
- a stage whose output is already complete costs nothing (the run resumes).

The speeds are kept in ``CACHE/speeds.json`` (the drive cache's folder, docs/ci.md: ``$RVD_CACHE_DIR``,
else ``$XDG_CACHE_HOME/rvd``, else ``~/.cache/rvd``), keyed by the machine (CPU model, CPU count,
torch's threads, the training device), written atomically after each stage. A missing or unreadable
file is an empty record: an estimate never stops a run.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rvd.atomic import write_json_atomic
from rvd.manifest import partial_path
from rvd.training.config import TrainConfig

SPEEDS_FILE = "speeds.json"
FORMAT = "rvd-speeds"
VERSION = 1


def speeds_path(root: Path | None = None) -> Path:
    """``CACHE/speeds.json`` (the module docstring)."""
    from harness.check.cache import cache_root

    return (root or cache_root()) / SPEEDS_FILE


def machine_key() -> str:
    """This machine as far as speed goes: CPU model and count, torch's threads, CUDA's device name or the CPU."""
    import torch

    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    device = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu"
    return f"{model} x{os.cpu_count()}, torch {torch.get_num_threads()} threads, {device}"


@dataclass
class SpeedRecord:
    """The speeds measured on one machine: ``key`` -> seconds per unit (see :func:`stage_key`)."""

    path: Path
    machine: str
    speeds: dict[str, float]

    @staticmethod
    def load(path: Path | None = None, machine: str | None = None) -> SpeedRecord:
        p = path or speeds_path()
        m = machine or machine_key()
        try:
            data = json.loads(p.read_text())
            entries = data["machines"][m] if data.get("format") == FORMAT and data.get("version") == VERSION else {}
            speeds = {str(k): float(v["seconds_per_unit"]) for k, v in entries.items()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            speeds = {}
        return SpeedRecord(p, m, speeds)

    def get(self, key: str) -> float | None:
        return self.speeds.get(key)

    def put(self, key: str, seconds_per_unit: float, unit: str) -> None:
        """Record a speed (atomically; a file that cannot be written is left as it is: it is only a cache)."""
        if not seconds_per_unit > 0:
            return
        self.speeds[key] = seconds_per_unit
        try:
            data = json.loads(self.path.read_text())
            if data.get("format") != FORMAT or data.get("version") != VERSION:
                raise ValueError
        except (OSError, ValueError):
            data = {"format": FORMAT, "version": VERSION, "machines": {}}
        entries = data.setdefault("machines", {}).setdefault(self.machine, {})
        entries[key] = {"seconds_per_unit": round(seconds_per_unit, 6), "unit": unit,
                        "measured": datetime.date.today().isoformat()}
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(self.path, data, indent=1, sort_keys=True)
        except (OSError, ValueError):
            pass


def stage_key(stage: str, scenario: str = "", config: str = "", fusion: str = "") -> str:
    """``simulate/SCENARIO``, ``label/SCENARIO``, ``evaluate/SCENARIO``, ``report/SCENARIO`` (seconds per
    second of driving; per run for the report) or ``train/CONFIG/FUSION`` (seconds per iteration)."""
    return f"train/{config}/{fusion}" if stage == "train" else f"{stage}/{scenario}"


@dataclass(frozen=True)
class StageEstimate:
    """One stage: its name, expected seconds (None: not yet measured) and where the figure comes from."""

    name: str
    seconds: float | None
    basis: str


@dataclass(frozen=True)
class Estimate:
    stages: tuple[StageEstimate, ...]

    @property
    def known_seconds(self) -> float:
        return sum(s.seconds for s in self.stages if s.seconds is not None)

    @property
    def complete(self) -> bool:
        return all(s.seconds is not None for s in self.stages)

    def lines(self) -> list[str]:
        """What ``rvd run`` prints: the total, then each stage with its basis."""
        total = format_minutes(self.known_seconds)
        head = (f"expected duration: {total}" if self.complete else
                f"expected duration: at least {total} (stages not yet measured on this machine are not counted)")
        rows = [f"      {s.name}: {format_minutes(s.seconds) if s.seconds is not None else '?'} ({s.basis})"
                for s in self.stages]
        return [head, *rows]


def format_minutes(seconds: float | None) -> str:
    """``"42 s"`` under two minutes, else ``"12.5 min"``."""
    if seconds is None:
        return "?"
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def iterations_done(run_dir: Path) -> int:
    """The iterations a run folder (complete or ``.partial``) already holds, from its log (0 when none)."""
    for folder in (run_dir, partial_path(run_dir)):
        log = folder / "log.jsonl"
        try:
            lines = [ln for ln in log.read_text().splitlines() if ln.strip()]
            return int(json.loads(lines[-1])["iteration"]) if lines else 0
        except (OSError, ValueError, KeyError, TypeError, IndexError):
            continue
    return 0


def _recorded(record: SpeedRecord, key: str, units: float, what: str) -> tuple[float | None, str]:
    speed = record.get(key)
    if speed is None:
        return None, "not yet measured on this machine"
    return speed * units, f"{speed:.3g} s per {what}, measured here by an earlier run"


def estimate_study(scenario_name: str, duration_s: float, train_config_name: str,
                   train_configs: Mapping[str, TrainConfig], out: Path, record: SpeedRecord, *,
                   drive_done: bool, dataset_done: bool, titles: Mapping[str, str],
                   calibrate: Any = None) -> Estimate:
    """The expected time of each stage of ``rvd run`` (module docstring).

    ``train_configs``: fusion -> its config; ``drive_done`` / ``dataset_done``: those outputs are already
    complete in ``out``; ``calibrate(config) -> seconds per iteration`` times training now where no
    record is (default :func:`rvd.training.step_timing.seconds_per_iteration`).
    """
    if calibrate is None:
        from rvd.training.step_timing import seconds_per_iteration as calibrate
    stages = []
    for stage, done in (("simulate", drive_done), ("label", dataset_done)):
        if done:
            stages.append(StageEstimate(stage, 0.0, "already complete"))
        else:
            stages.append(StageEstimate(stage, *_recorded(record, stage_key(stage, scenario_name), duration_s,
                                                          "second of driving")))
    for fusion, config in train_configs.items():
        run_dir = out / "runs" / fusion
        left = max(0, config.iterations - iterations_done(run_dir))
        key = stage_key("train", config=train_config_name, fusion=fusion)
        per_it = record.get(key)
        basis = f"{left} iterations x {{:.2f}} s, measured here by an earlier run"
        if per_it is None and left:
            per_it = float(calibrate(config))
            basis = f"{left} iterations x {{:.2f}} s, two training steps timed now"
        train_s = left * (per_it or 0.0)
        basis = basis.format(per_it or 0.0) if left else "complete"
        stages.append(StageEstimate(f"train {titles.get(fusion, fusion)}", train_s, basis))
        stages.append(StageEstimate(f"evaluate {titles.get(fusion, fusion)}", *_recorded(
            record, stage_key("evaluate", scenario_name), duration_s, "second of driving")))
    stages.append(StageEstimate("report", *_recorded(record, stage_key("report", scenario_name), 1, "run")))
    return Estimate(tuple(stages))

