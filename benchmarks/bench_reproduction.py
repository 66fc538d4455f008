"""Reproduction benchmark (not in CI): the whole study over several seeds, with the spread.

Runs ``harness.seed_study.run_seed_study`` (what ``rvd run --seeds`` runs: every seed's
simulation, labelling and the three fusion variants' training in parallel on Ray workers, then
each seed's evaluation and report) and prints the paper's three tables as mean +- standard
deviation across seeds, and whether radar fusion improves small-object AP as in the paper
(Table II: 0.287 with RGB only against 0.346 with concatenation, on the generated labels).

Settings:

* ``--setting cpu`` (default without a GPU): a larger CPU setting than CI's, e.g. ci-tiny's
  world for 60 s per seed and the CPU training config;
* ``--setting paper`` (default with a GPU): the paper's training config (640x256 input,
  50k iterations, batch 16) on a full-resolution scenario.

Usage::

    python benchmarks/bench_reproduction.py [--scenario ci-tiny] [--seconds 60] [--seeds 1,2,3]
        [--setting cpu|paper] [--iterations N] [--out out/reproduction] [--workers N]

Writes ``OUT/summary.json`` and ``OUT/summary.md`` beside each seed's study folder.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from harness.scenario import load_scenario
from harness.seed_study import parse_seed_list, run_seed_study
from harness.study import FUSIONS, StudySettings
from rvd.engine import Engine


def main() -> None:
    import torch

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="ci-tiny")
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--seeds", default="1,2,3", help="'1,2,3' or '1-5'")
    p.add_argument("--setting", choices=("cpu", "paper"), default="paper" if torch.cuda.is_available() else "cpu")
    p.add_argument("--iterations", type=int, default=None)
    p.add_argument("--out", default="out/reproduction")
    p.add_argument("--workers", type=int, default=None, help="Ray workers (default: one per core)")
    args = p.parse_args()
    seeds = parse_seed_list(args.seeds)
    scenario = load_scenario(args.scenario).with_overrides(seconds=args.seconds)
    settings = StudySettings(train_config=args.setting, variants=FUSIONS, iterations=args.iterations)
    with Engine(workers=args.workers) as engine:
        result = run_seed_study(scenario, seeds, Path(args.out), settings, engine,
                                title=f"reproduction, {scenario.name}, {args.seconds:g} s per seed, seeds {seeds}, "
                                      f"setting {args.setting}")
    print(result.summary_md)


if __name__ == "__main__":
    main()
