"""Reproduction benchmark (not in CI): the whole study over several seeds, with the spread.

Runs ``harness.study.run_study`` (simulate, label, train the three fusion variants,
evaluate, report) once per seed and prints the paper's three tables as mean +- standard
deviation across seeds, and whether radar fusion improves small-object AP as in the paper
(Table II: 0.287 with RGB only against 0.346 with concatenation, on the generated labels).

Settings:

* ``--setting cpu`` (default without a GPU): a larger CPU setting than CI's, e.g. ci-tiny's
  world for 60 s per seed and the CPU training config;
* ``--setting paper`` (default with a GPU): the paper's training config (640x256 input,
  50k iterations, batch 16) on a full-resolution scenario.

Usage::

    python benchmarks/bench_reproduction.py [--scenario ci-tiny] [--seconds 60] [--seeds 1,2,3]
        [--setting cpu|paper] [--iterations N] [--out out/reproduction]

Writes ``OUT/summary.json`` and ``OUT/summary.md`` beside each seed's study folder.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from typing import Any

from harness.scenario import load_scenario
from harness.study import FUSIONS, VARIANT_TITLES, StudySettings, run_study
from rvd.atomic import write_json_atomic, write_text_atomic

SIZES = ("all", "small", "medium", "large")


def _mean_sd(values: list[float | None]) -> tuple[float | None, float | None, int]:
    v = [x for x in values if x is not None]
    if not v:
        return None, None, 0
    return statistics.fmean(v), (statistics.stdev(v) if len(v) > 1 else 0.0), len(v)


def _cell(values: list[float | None]) -> str:
    m, sd, n = _mean_sd(values)
    return "n/a" if m is None else f"{m:.3f} +- {sd:.3f}" + ("" if n == len(values) else f" (n={n})")


def _table(rows: dict[str, dict[str, list[float | None]]], first: str) -> str:
    lines = [f"| {first} | " + " | ".join(SIZES) + " |", "|---|" + "---:|" * len(SIZES)]
    lines += [f"| {name} | " + " | ".join(_cell(cells[s]) for s in SIZES) + " |" for name, cells in rows.items()]
    return "\n".join(lines)


def main() -> None:
    import torch

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="ci-tiny")
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--seeds", default="1,2,3")
    p.add_argument("--setting", choices=("cpu", "paper"), default="paper" if torch.cuda.is_available() else "cpu")
    p.add_argument("--iterations", type=int, default=None)
    p.add_argument("--out", default="out/reproduction")
    args = p.parse_args()
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    out = Path(args.out)
    base = load_scenario(args.scenario)

    per_seed: dict[int, Any] = {}
    t0 = time.perf_counter()
    for seed in seeds:
        scenario = base.with_overrides(seconds=args.seconds, seed=seed)
        print(f"=== seed {seed}: {scenario.name}, {scenario.duration_s:g} s, training config {args.setting}",
              flush=True)
        result = run_study(scenario, out / f"seed-{seed}",
                           StudySettings(train_config=args.setting, variants=FUSIONS, iterations=args.iterations),
                           progress=False)
        per_seed[seed] = {"table_i": result.table_i, "table_ii": result.table_ii, "table_iii": result.table_iii,
                          "seconds": result.seconds, "report": str(result.report)}
    wall = time.perf_counter() - t0

    def collect(key: str) -> dict[str, dict[str, list[float | None]]]:
        rows: dict[str, dict[str, list[float | None]]] = {}
        for r in per_seed.values():
            for name, table in r[key].items():
                aps = table.get("vehicle", table)  # Tables II and III are per class, Table I is not
                for s in SIZES:
                    rows.setdefault(name, {z: [] for z in SIZES})[s].append(aps.get(s))
        return rows

    t1, t2, t3 = collect("table_i"), collect("table_ii"), collect("table_iii")
    rgb, concat = VARIANT_TITLES["none"], VARIANT_TITLES["concat"]
    wins = sum(1 for r in per_seed.values()
               if (r["table_ii"][concat]["vehicle"]["small"] or 0) > (r["table_ii"][rgb]["vehicle"]["small"] or 0))
    m_rgb, _, _ = _mean_sd(t2[rgb]["small"])
    m_cat, _, _ = _mean_sd(t2[concat]["small"])
    verdict = (f"Radar fusion (concatenation) against RGB only, small objects, automatic test labels: "
               f"{m_cat if m_cat is None else round(m_cat, 3)} against {m_rgb if m_rgb is None else round(m_rgb, 3)} "
               f"(mean over {len(seeds)} seeds); concatenation higher in {wins} of {len(seeds)} seeds. "
               "Paper: 0.346 against 0.287.")
    md = "\n\n".join([
        f"# Reproduction: {base.name}, {args.seconds:g} s per seed, seeds {seeds}, setting {args.setting}",
        "## Table I: label quality (mean +- sd over seeds)", _table(t1, "comparison"),
        "## Table II: against the automatic test labels", _table(t2, "variant"),
        "## Table III: against the truth", _table(t3, "variant"),
        verdict, f"Wall time: {wall / 60:.1f} min.", ""])
    write_text_atomic(out / "summary.md", md)
    write_json_atomic(out / "summary.json", {"args": vars(args), "per_seed": per_seed, "verdict": verdict,
                                             "wall_s": wall}, indent=2)
    print(md)


if __name__ == "__main__":
    main()
