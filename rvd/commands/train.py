"""``rvd train DATASET --out RUN [--fusion none|concat|add] [--config FILE] [--iterations N]``."""

from __future__ import annotations

import argparse

from rvd.errors import UserError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train", help="train the SSD detector (RGB, or RGB + radar) on a dataset",
        description="Train the detector of the paper (section IV) on the train split of DATASET into the run "
                    "folder RUN. A RUN that already holds a run of the same config is resumed from its last "
                    "checkpoint. Configs: 'paper' (640x256, 50k iterations; the default) and 'cpu' (320x128, "
                    "a few hundred iterations), or a TOML file.")
    p.add_argument("dataset", metavar="DATASET", help="dataset folder written by `rvd label`")
    p.add_argument("--out", required=True, metavar="RUN", help="run folder (created, or resumed)")
    p.add_argument("--fusion", choices=("none", "concat", "add"), help="override the config's model.fusion")
    p.add_argument("--config", metavar="FILE", default="paper",
                   help="training config: a TOML file or a shipped name (paper, cpu); default paper")
    p.add_argument("--iterations", type=int, metavar="N", help="override the config's iterations")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # torch loads only when this command runs, not for `rvd --help` and the other commands.
    from rvd.training import load_train_config, train

    if args.iterations is not None and args.iterations < 1:
        raise UserError(f"--iterations: must be >= 1, got {args.iterations}")
    config = load_train_config(args.config, fusion=args.fusion, iterations=args.iterations)
    final = train(args.dataset, args.out, config, progress=not args.no_progress)
    print(f"trained {config.model.fusion} for {config.iterations} iterations: {final}")
    return 0
