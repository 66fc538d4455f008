"""``rvd run [SCENARIO] [--out DIR]``: the main job, the whole study end to end (harness.study).

While it runs, ``DIR.lock`` beside the output folder is held (:func:`rvd.locks.folder_lock`; beside it,
since ``--force`` deletes ``DIR``): a second ``rvd run`` into the same ``DIR`` is refused in one line naming
the first's pid. An output that cannot be written is one line ``PATH: REASON``, exit status 1.
"""

from __future__ import annotations

import argparse
from typing import Any

from harness.report import ap_markdown_table
from harness.scenario import load_scenario
from rvd.atomic import make_folder
from rvd.errors import UserError
from rvd.locks import folder_lock
from rvd.typed_config import FieldError

DEFAULT_SCENARIO = "study-highway"
DEFAULT_OUT = "out/study"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run", help="the whole study end to end: simulate, label, train three variants, evaluate, report",
        description="Simulate a drive of SCENARIO, label it, train the RGB-only, concatenation and addition "
                    "variants, evaluate them against the automatic labels and the truth, and write a report "
                    "with the paper's Tables I-III. Rerunning the same command resumes an interrupted run.")
    p.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                   help=f"scenario file or shipped name (default {DEFAULT_SCENARIO})")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--config", default="cpu", help="training config: a TOML file or 'cpu' / 'paper' (default cpu)")
    p.add_argument("--variants", default="none,concat,add", help="fusion variants to train (default all three)")
    p.add_argument("--iterations", type=int, help="override the config's training iterations")
    p.add_argument("--seconds", type=float, help="override the scenario's duration")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--seeds", help="run the study for each of these seeds ('1-5', '1,3,7') on Ray, into OUT/seed-N, "
                                   "and give the tables as mean +- sd over seeds (OUT/summary.md)")
    p.add_argument("--workers", help="with --seeds: worker processes (default: the machine's or the cluster's CPUs)")
    p.add_argument("--address", metavar="ADDR", help="with --seeds: join a running Ray cluster")
    p.add_argument("--ci-resamples", type=int, help="bootstrap resamples of the paired differences' intervals "
                   "(default 1000; docs/evaluation.md)")
    p.add_argument("--ci-seed", type=int, help="seed of the bootstrap's draws (default 0)")
    p.add_argument("--force", action="store_true", help="start again: delete OUT first")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # The study loads torch, which `rvd --help` and the other commands never need.
    from harness.study import StudySettings, run_study, variants_from_text

    scenario = load_scenario(args.scenario).with_overrides(seconds=args.seconds, seed=args.seed)
    try:
        bootstrap = {k: v for k, v in (("ci_resamples", args.ci_resamples), ("ci_seed", args.ci_seed)) if v is not None}
        settings = StudySettings(train_config=args.config, variants=variants_from_text(args.variants),
                                 iterations=args.iterations, **bootstrap)
    except FieldError as exc:
        raise UserError(f"--{exc.field.replace('_', '-')}: {exc.reason}") from None
    if args.seeds is None and (args.workers is not None or args.address is not None):
        raise UserError("--workers and --address: only with --seeds (one study runs in this process)")
    make_folder(args.out)  # "OUT: cannot be created: REASON" before anything runs
    if args.seeds is not None:
        with folder_lock(args.out, "run --seeds", sibling=True):
            return _run_seeds(args, scenario, settings)
    with folder_lock(args.out, "run", sibling=True):
        result = run_study(scenario, args.out, settings, force=args.force, progress=not args.quiet)
    n_frames = result.frames.get(settings.split)
    print(f"\nAP at IoU 0.5, vehicles, on the {settings.split} split ({n_frames} frame{'' if n_frames == 1 else 's'}), "
          "each with its 95 % interval (image-level bootstrap):")
    print("\nTable I (label quality):")
    print(ap_markdown_table(result.table_i, first_column="comparison", intervals=result.intervals.get("table_i")))
    for key, title, table in (("table_ii", "Table II (against the automatic labels)", result.table_ii),
                              ("table_iii", "Table III (against the truth)", result.table_iii)):
        print(f"\n{title}:")
        print(ap_markdown_table({k: v.get("vehicle", {}) for k, v in table.items()}, first_column="variant",
                                intervals=result.intervals.get(key)))
    total = sum(result.seconds.values())
    print("\n" + ", ".join(f"{k} {v:.0f} s" for k, v in result.seconds.items()) + f"; total {total:.0f} s")
    print(f"report: {result.report}")
    return 0


def _run_seeds(args: argparse.Namespace, scenario: Any, settings: Any) -> int:
    import shutil
    from pathlib import Path

    from harness.seed_study import parse_seed_list, run_seed_study
    from rvd.engine import Engine, parse_workers

    if args.seed is not None:
        raise UserError("--seed and --seeds: give one of them")
    seeds = parse_seed_list(args.seeds)
    workers = parse_workers(args.workers)
    out = Path(args.out)
    if args.force and out.exists():
        shutil.rmtree(out)
    with Engine(workers=workers, address=args.address) as engine:
        result = run_seed_study(scenario, seeds, out, settings, engine)
    print(result.summary_md)
    print(f"summary: {out / 'summary.md'}; per seed: " + ", ".join(r["report"] for r in result.per_seed.values()))
    return 0
