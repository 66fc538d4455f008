"""The study over several seeds (``rvd run --seeds 1-5``, the reproduction benchmark), on the engine.

One study folder per seed (``OUT/seed-<N>/``, exactly what ``rvd run --seed N --out OUT/seed-<N>``
writes: drive, dataset, runs, report), made in three parallel stages on :class:`rvd.engine.Engine`:

1. every seed's drive, one worker process each;
2. every seed's dataset, one worker each;
3. every (seed, variant) training run, one worker each, with ``torch.set_num_threads`` set so that
   the workers together use the CPUs they were given and no more (with a GPU in this process,
   training runs here instead, one run after another: a task Ray gives no GPU sees none);

then each seed's :func:`harness.study.run_study` in this process, which finds its drive, dataset and
runs complete and only evaluates and writes its report. The paper's three tables come out as mean
+- standard deviation over the seeds (``OUT/summary.md`` and ``OUT/summary.json``), with how many
seeds had a value (an AP is undefined where the test split has no object of that size).

The paired differences (each radar variant minus RGB only, "all" and "small", against the
automatic labels and the truth) come twice: per seed with the interval of a bootstrap over that
seed's test images (the seed's study computes it), and over seeds as the mean of the seeds'
differences with a 95 % Student t interval (:func:`rvd.evaluation.bootstrap.seed_interval`: the
seeds are independent replications of the whole experiment, drive and training included, so their
spread is the one that matters; a bootstrap over two to five seeds would understate it). Each says
in words whether the difference is established (its interval excludes zero).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.scenario import Scenario
from harness.study import FUSIONS, VARIANT_TITLES, StudySettings, run_study, simulate_stage
from rvd.atomic import write_json_atomic, write_text_atomic
from rvd.engine import Engine
from rvd.errors import UserError
from rvd.evaluation.bootstrap import seed_interval

SIZES = ("all", "small", "medium", "large")


def parse_seed_list(text: str) -> list[int]:
    """``--seeds``: ``"1-5"``, ``"1,3,7"`` or both (``"1-3,9"``); duplicates refused."""
    # The SPEC's seed grammar, one place for both.
    from harness.generation_spec import parse_seeds
    from rvd.errors import ConfigError

    items: list[int | str] = [int(t) if t.strip().isdigit() else t.strip() for t in text.split(",") if t.strip()]
    try:
        return parse_seeds(items, "--seeds", "-")
    except ConfigError as exc:
        raise UserError(f"--seeds: {exc.reason}") from None


def _silent(_: str) -> None:
    pass


# --------------------------------------------------------------------------------------------------
# Units of work (module-level: the workers import them)
# --------------------------------------------------------------------------------------------------

def simulate_unit(scenario: Scenario, drive_dir: str) -> str:
    simulate_stage(scenario, Path(drive_dir), progress=False, say=_silent)
    return drive_dir


def label_unit(drive_dir: str, dataset_dir: str) -> str:
    from rvd.dataset import open_dataset
    from rvd.errors import DataError
    from rvd.labelling.pipeline import label_drives

    try:
        open_dataset(dataset_dir)
    except DataError:
        label_drives([drive_dir], dataset_dir, force=Path(dataset_dir).exists())
    return dataset_dir


def train_unit(dataset_dir: str, run_dir: str, config: Any, threads: int) -> str:
    import torch

    from rvd.training import train

    torch.set_num_threads(max(1, threads))
    train(dataset_dir, run_dir, config, progress=False)
    return run_dir


# --------------------------------------------------------------------------------------------------
# Mean and spread
# --------------------------------------------------------------------------------------------------

def mean_sd(values: Sequence[float | None]) -> tuple[float | None, float | None, int]:
    """Mean, sample standard deviation (0 for one value) and count of the values that are not None."""
    v = [x for x in values if x is not None]
    if not v:
        return None, None, 0
    return statistics.fmean(v), (statistics.stdev(v) if len(v) > 1 else 0.0), len(v)


def _cell(values: Sequence[float | None]) -> str:
    m, sd, n = mean_sd(values)
    return "n/a" if m is None else f"{m:.3f} +- {sd:.3f}" + ("" if n == len(values) else f" (n={n})")


def collect(per_seed: dict[int, dict[str, Any]], key: str) -> dict[str, dict[str, list[float | None]]]:
    """One table over the seeds: row -> size -> the seeds' APs (Tables II and III: vehicles)."""
    rows: dict[str, dict[str, list[float | None]]] = {}
    for r in per_seed.values():
        for name, table in r[key].items():
            aps = table.get("vehicle", table)  # Tables II and III are per class, Table I is not
            for s in SIZES:
                rows.setdefault(name, {z: [] for z in SIZES})[s].append(aps.get(s))
    return rows


def markdown_table(rows: dict[str, dict[str, list[float | None]]], first: str) -> str:
    lines = [f"| {first} | " + " | ".join(SIZES) + " |", "|---|" + "---:|" * len(SIZES)]
    lines += [f"| {name} | " + " | ".join(_cell(cells[s]) for s in SIZES) + " |" for name, cells in rows.items()]
    return "\n".join(lines)


@dataclass(frozen=True)
class SeedStudyResult:
    """Where everything went; per seed its tables; the summary's markdown."""

    out: Path
    per_seed: dict[int, dict[str, Any]]
    summary_md: str
    wall_s: float
    seconds: dict[str, float]


def _stage(engine: Engine, fn: Callable[..., Any], units: list[tuple[str, tuple[Any, ...]]], what: str,
           say: Callable[[str], None], num_cpus: float = 1.0) -> None:
    failures = []
    for outcome in engine.map_unordered(fn, units, num_cpus=num_cpus):
        say(f"      {what} {outcome.key}: " + ("done" if outcome.ok else f"failed: {outcome.error}")
            + f" ({outcome.seconds:.0f} s)")
        if not outcome.ok:
            failures.append(f"{outcome.key}: {outcome.error}")
    if failures:
        raise UserError(f"{what}: {failures[0]}" + (f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""))


def run_seed_study(scenario: Scenario, seeds: Sequence[int], out: str | Path, settings: StudySettings, engine: Engine,
                   *, say: Callable[[str], None] = print, title: str | None = None) -> SeedStudyResult:
    """The study of ``scenario`` for each of ``seeds`` into ``out/seed-<N>`` (module docstring)."""
    from rvd.training.config import load_train_config

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    configs = {f: load_train_config(settings.train_config, fusion=f, iterations=settings.iterations,
                                     batch_size=settings.batch_size) for f in settings.variants}
    dirs = {s: out / f"seed-{s}" for s in seeds}
    scenarios = {s: scenario.with_overrides(seed=s) for s in seeds}
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()

    def timed(key: str, work: Callable[[], None]) -> None:
        say(f"[{key}] {len(seeds)} seeds on {engine.workers} worker(s)")
        t = time.perf_counter()
        work()
        seconds[key] = time.perf_counter() - t

    timed("simulate", lambda: _stage(engine, simulate_unit, [
        (f"seed {s}", (scenarios[s], str(dirs[s] / "drive"))) for s in seeds], "simulate", say))
    timed("label", lambda: _stage(engine, label_unit, [
        (f"seed {s}", (str(dirs[s] / "drive"), str(dirs[s] / "dataset"))) for s in seeds], "label", say))
    train_units = [(f"seed {s} {f}", (str(dirs[s] / "dataset"), str(dirs[s] / "runs" / f), configs[f],
                                      1)) for s in seeds for f in settings.variants]
    if _cuda_here(configs):
        timed("train", lambda: [train_unit(*args[:3], 0) for _, args in train_units])
    else:
        # Each worker gets one CPU and one torch thread: the workers together fill the machine.
        timed("train", lambda: _stage(engine, train_unit, train_units, "train", say))
    per_seed: dict[int, dict[str, Any]] = {}

    def evaluate() -> None:
        for s in seeds:
            r = run_study(scenarios[s], dirs[s], settings, progress=False, say=_silent, estimate=False)
            per_seed[s] = {"table_i": r.table_i, "table_ii": r.table_ii, "table_iii": r.table_iii,
                           "paired": r.paired, "report": str(r.report)}

    timed("evaluate", evaluate)
    wall = time.perf_counter() - t0
    md = summary_markdown(per_seed, title or f"{scenario.name}: {scenario.duration_s:g} s per seed, seeds "
                          f"{list(seeds)}, training config {settings.train_config}", wall)
    write_text_atomic(out / "summary.md", md)
    write_json_atomic(out / "summary.json", {"scenario": scenario.name, "seeds": list(seeds),
                                             "settings": {"train_config": settings.train_config,
                                                          "variants": list(settings.variants),
                                                          "iterations": settings.iterations,
                                                          "ci_resamples": settings.ci_resamples,
                                                          "ci_seed": settings.ci_seed},
                                             "per_seed": per_seed, "paired": paired_over_seeds(per_seed),
                                             "wall_s": wall, "stage_s": seconds}, indent=2)
    return SeedStudyResult(out=out, per_seed=per_seed, summary_md=md, wall_s=wall, seconds=seconds)


def _cuda_here(configs: dict[str, Any]) -> bool:
    import torch

    return torch.cuda.is_available() and any(getattr(c, "device", "auto") in ("auto", "cuda") for c in configs.values())


def paired_over_seeds(per_seed: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """Pair -> against -> class -> size -> {"per_seed": {seed: difference JSON}, "over_seeds": t interval JSON}.

    The seeds' own paired differences (each with its interval over its test images) and, over
    the seeds, the mean of their differences with its 95 % t interval.
    """
    out: dict[str, Any] = {}
    for seed, r in per_seed.items():
        for pair, by_ref in r.get("paired", {}).items():
            for against, by_class in by_ref.items():
                for cls, by_size in by_class.items():
                    for size, d in by_size.items():
                        cell = out.setdefault(pair, {}).setdefault(against, {}).setdefault(cls, {}).setdefault(
                            size, {"per_seed": {}})
                        cell["per_seed"][str(seed)] = d
    for by_ref in out.values():
        for by_class in by_ref.values():
            for by_size in by_class.values():
                for cell in by_size.values():
                    diffs = [d["difference"] for d in cell["per_seed"].values()]
                    cell["over_seeds"] = seed_interval(diffs).to_json()
    return out


def _signed(v: float | None) -> str:
    return "n/a" if v is None else f"{v:+.3f}"


def _ci(ci: Sequence[float] | None) -> str:
    return "n/a" if ci is None else f"[{ci[0]:+.3f}, {ci[1]:+.3f}]"


def paired_markdown(paired: dict[str, Any]) -> str:
    """:func:`paired_over_seeds` as a Markdown table and one sentence per pair on small objects."""
    if not paired:
        return "No pair to compare: RGB only and a radar variant are both needed."
    words = {"auto": "automatic labels", "truth": "truth"}
    lines = ["| comparison | against | class | size | per seed: difference [95 % interval over test images] | "
             "over seeds: mean [95 % t interval] | finding over seeds |", "|---|---|---|---|---|---:|---|"]
    sentences = []
    for pair, by_ref in paired.items():
        for against, by_class in by_ref.items():
            for cls, by_size in by_class.items():
                for size, cell in by_size.items():
                    seeds = "; ".join(f"seed {k}: {_signed(d['difference'])} {_ci(d['ci'])}"
                                      for k, d in cell["per_seed"].items())
                    o = cell["over_seeds"]
                    lines.append(f"| {pair} | {words.get(against, against)} | {cls} | {size} | {seeds} | "
                                 f"{_signed(o['mean'])} {_ci(o['ci'])} | {o['verdict']} |")
                cell = by_size.get("small")
                if cell is not None:
                    o = cell["over_seeds"]
                    est = sum(1 for d in cell["per_seed"].values() if d["established"])
                    sentences.append(
                        f"- {pair}, {cls}, small objects, against the {words.get(against, against)}: mean "
                        f"{_signed(o['mean'])} over {o['n']} seed(s), 95 % t interval {_ci(o['ci'])}: "
                        f"{o['verdict']}; established on its own test images in {est} of {len(cell['per_seed'])} "
                        "seed(s).")
    return "\n".join(lines) + ("\n\n" + "\n".join(sentences) if sentences else "")


def summary_markdown(per_seed: dict[int, dict[str, Any]], title: str, wall_s: float) -> str:
    """The three tables as mean +- sd over seeds, and the paper's comparison in words."""
    t1, t2, t3 = collect(per_seed, "table_i"), collect(per_seed, "table_ii"), collect(per_seed, "table_iii")
    parts = [f"# Study over seeds: {title}",
             "## Table I: label quality (mean +- sd over seeds)", markdown_table(t1, "comparison"),
             "## Table II: against the automatic test labels", markdown_table(t2, "variant"),
             "## Table III: against the truth", markdown_table(t3, "variant")]
    rgb, concat = VARIANT_TITLES["none"], VARIANT_TITLES["concat"]
    if rgb in t2 and concat in t2:
        wins = sum(1 for r in per_seed.values()
                   if (r["table_ii"][concat]["vehicle"]["small"] or 0) > (r["table_ii"][rgb]["vehicle"]["small"] or 0))
        m_rgb, _, _ = mean_sd(t2[rgb]["small"])
        m_cat, _, _ = mean_sd(t2[concat]["small"])
        parts.append("Radar fusion (concatenation) against RGB only, small objects, automatic test labels: "
                     f"{'n/a' if m_cat is None else round(m_cat, 3)} against "
                     f"{'n/a' if m_rgb is None else round(m_rgb, 3)} (mean over {len(per_seed)} seeds); "
                     f"concatenation higher in {wins} of {len(per_seed)} seeds. Paper: 0.346 against 0.287.")
    parts += ["## Paired differences: each radar variant minus RGB only", paired_markdown(paired_over_seeds(per_seed)),
              "Per seed: both variants' detections on that seed's test frames, resampled together (image-level "
              "bootstrap, percentile interval). Over seeds: the mean of the seeds' differences and its Student t "
              "interval. Established only where the interval excludes zero (docs/evaluation.md)."]
    parts += [f"Wall time: {wall_s / 60:.1f} min.", ""]
    return "\n\n".join(parts)


__all__ = ["FUSIONS", "SeedStudyResult", "collect", "markdown_table", "mean_sd", "paired_markdown", "paired_over_seeds",
           "parse_seed_list", "run_seed_study", "summary_markdown"]
