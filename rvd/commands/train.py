"""``rvd train DATASET --out RUN [--fusion none|concat|add] [--config FILE] [--iterations N] [--nproc N]``.

Without ``--config`` the setting follows the machine: the paper's (``paper``: 640x256, 50 000 iterations)
where CUDA is present, the CPU one (``cpu``: 320x128, 300 iterations) where it is not (the paper's takes
about 40 h on a 2-core CPU); one line says which and why. Started by torchrun (its environment names
the rank), it is one process of a data-parallel run; ``--nproc N`` starts N such processes on this
machine with torch's elastic launcher (:mod:`rvd.training.distributed`).
"""

from __future__ import annotations

import argparse

from rvd.errors import UserError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train", help="train the SSD detector (RGB, or RGB + radar) on a dataset",
        description="Train the detector of the paper (section IV) on the train split of DATASET into the run "
                    "folder RUN. A RUN that already holds a run of the same config and dataset is resumed from its "
                    "last checkpoint. Configs: 'paper' (640x256, 50k iterations) and 'cpu' (320x128, a few hundred "
                    "iterations), or a TOML file; without --config, 'paper' where CUDA is present and 'cpu' where "
                    "it is not. Data-parallel: --nproc N, or torchrun --nproc-per-node N -m rvd train ...")
    p.add_argument("dataset", metavar="DATASET", help="dataset folder written by `rvd label`")
    p.add_argument("--out", required=True, metavar="RUN", help="run folder (created, or resumed)")
    p.add_argument("--fusion", choices=("none", "concat", "add"), help="override the config's model.fusion")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="training config: a TOML file or a shipped name (paper, cpu); default: paper with CUDA, "
                        "cpu without")
    p.add_argument("--iterations", type=int, metavar="N", help="override the config's iterations")
    p.add_argument("--nproc", type=int, metavar="N",
                   help="data-parallel processes on this machine (one per GPU on CUDA; gloo on the CPU); the "
                        "config's batch_size is the global batch")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def default_config() -> tuple[str, str]:
    """The shipped setting ``rvd train`` takes without --config, and the line that says why."""
    import torch

    if torch.cuda.is_available():
        return "paper", (f"rvd train: CUDA device {torch.cuda.get_device_name(0)}: the paper setting (paper: "
                         "640x256, 50000 iterations); --config cpu for the short CPU setting")
    return "cpu", ("rvd train: no CUDA device: the CPU setting (cpu: 320x128, 300 iterations); --config paper "
                   "for the paper's 640x256 and 50000 iterations (about 40 h on 2 CPU cores)")


def rank_argv(args: argparse.Namespace) -> list[str]:
    """The ``rvd`` arguments each rank of ``--nproc`` runs: this command without --nproc, its config named."""
    argv = ["train", args.dataset, "--out", args.out, "--config", args.config]
    if args.fusion is not None:
        argv += ["--fusion", args.fusion]
    if args.iterations is not None:
        argv += ["--iterations", str(args.iterations)]
    if args.no_progress:
        argv.append("--no-progress")
    return argv


def _launch(args: argparse.Namespace) -> int:
    """``--nproc N``: check the config here (one line, before any process starts), then start the ranks."""
    from rvd.training import load_train_config
    from rvd.training.distributed import env_world, launch

    if args.nproc < 1:
        raise UserError(f"--nproc: must be >= 1, got {args.nproc}")
    if env_world().distributed:
        raise UserError("--nproc: this process is already a rank of a distributed run (torchrun); drop --nproc")
    config = load_train_config(args.config, fusion=args.fusion, iterations=args.iterations)
    if config.batch_size % args.nproc:
        raise UserError(f"--nproc: {args.nproc} processes cannot split batch_size {config.batch_size} evenly")
    return launch(args.nproc, rank_argv(args))


def run(args: argparse.Namespace) -> int:
    # torch loads only when this command runs, not for `rvd --help` and the other commands.
    from rvd.training import load_train_config, train
    from rvd.training.distributed import AllRanksError, env_world, finish, init_from_env
    from rvd.training.loop import resolve_device

    if args.iterations is not None and args.iterations < 1:
        raise UserError(f"--iterations: must be >= 1, got {args.iterations}")
    main_rank = env_world().main
    if args.config is None:
        args.config, why = default_config()
        if main_rank:
            print(why, flush=True)
    if args.nproc is not None:
        return _launch(args)
    config = load_train_config(args.config, fusion=args.fusion, iterations=args.iterations)
    world = init_from_env(resolve_device(config.device).type)
    try:
        final = train(args.dataset, args.out, config, progress=not args.no_progress)
    except AllRanksError as exc:
        if world.main:
            raise
        return exc.exit_code  # rank 0 prints the line
    finish(world)
    if world.main:
        print(f"trained {config.model.fusion} for {config.iterations} iterations"
              + (f" on {world.size} processes" if world.distributed else "") + f": {final}")
    return 0
