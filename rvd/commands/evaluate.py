"""``rvd evaluate``: VOC2012 AP by object size (paper V-B).

Two forms:

* ``rvd evaluate --labels GT.json --detections RESULTS.json [--json OUT.json] [--plot PR.png]``
  scores any detector's COCO results against COCO truth, both decoded strictly
  (:mod:`rvd.evaluation.coco`; ``--ignore-unknown-categories`` leaves out, and counts, results of
  categories the truth does not have, which are refused otherwise);
* ``rvd evaluate RUN DATASET [--split test] [--against auto|truth] [--out DIR] [--json OUT.json]`` runs a
  trained model over a split (refusing a dataset the run was not trained for: image size, classes,
  radar encoding), writes its results and PR curves under ``DIR`` (default ``eval/<run folder name>``
  in the working folder; never into the run, which may be on read-only storage), filed by the
  dataset's identity ``<DS>`` (its folder name and its manifest's sha256, so two datasets keep two
  sets of results: ``DIR/<DS>/<split>/detections.json``, ``DIR/<DS>/<split>-<against>/``, through
  :mod:`rvd.evaluation.run_scoring`, which ``rvd run`` uses too for its own runs, under ``RUN/eval``;
  ``DIR/<DS>/.lock`` is held meanwhile) and scores them against the split's automatic labels or its truth;
* ``rvd evaluate DATASET --detector M:F | --detector-cmd CMD | --detections NAME=FILE | --model RUN |
  --system detector|combined|labels ... [--binned] [--ci] [--split test|all] [--out DIR]`` scores any
  detectors (docs/detectors.md) on a dataset against its truth: AP by object size, or with ``--binned``
  the stress test's metrics by distance and box height (:mod:`rvd.detectors.scoring`), and each
  further system's paired difference against the first.

Both print the table and write ``{"<category>": {"all", "small", "medium", "large"}}``.
``--ci [--resamples N] [--ci-seed S]`` adds each AP's 95 % bootstrap interval over images
(:mod:`rvd.evaluation.bootstrap`): printed as a second table of the same shape, and written
beside the values as ``"ci95": {"all": [lo, hi], ...}`` and ``"ci": {how}`` in each category's
row (and, for RUN DATASET, in ``RUN/eval/<split>-<against>/ci.json``).
``--compare RUN_OR_CURVES ...`` draws the PR curves of several runs in one plot (``--plot``); a run
folder stands for its ``eval/<DS>/<split>-<against>/curves.json`` and must have been evaluated on one
dataset only (else give the curves.json file).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rvd.atomic import read_json, write_json_atomic
from rvd.detectors.interface import INPUTS
from rvd.detectors.systems import BUILTIN
from rvd.errors import DataError, UserError
from rvd.evaluation import format_table
from rvd.evaluation.ap import PRCurve, ap_table, evaluate_arrays
from rvd.evaluation.bootstrap import (
    DEFAULT_LEVEL,
    DEFAULT_RESAMPLES,
    Estimate,
    bootstrap_coco,
    format_interval_table,
    with_intervals,
)
from rvd.evaluation.coco import check_results, load_results, load_truth
from rvd.evaluation.plots import plot_compare_runs, plot_pr_curves


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "evaluate", help="average precision by object size (VOC2012, IoU 0.5)",
        description="Score detections by object size (small < 0.25 %, medium < 2.5 %, large of the image area). "
                    "Either --labels GT.json --detections RESULTS.json (COCO files), or RUN DATASET to run a "
                    "trained model over a split, or DATASET with --detector/--detector-cmd/--detections NAME=FILE/"
                    "--model/--system to score any detectors (--binned: by distance and box height; "
                    "docs/detectors.md), or --compare to plot several evaluated runs together.")
    p.add_argument("run", nargs="?", metavar="RUN", help="training run folder (or, with detectors, the DATASET)")
    p.add_argument("dataset", nargs="?", metavar="DATASET", help="dataset folder")
    p.add_argument("--split", default="test", choices=("train", "val", "test", "all"),
                   help="split (default test; all: every split, with detectors only)")
    p.add_argument("--against", default=None, choices=("auto", "truth"),
                   help="score against the automatic labels (auto) or the truth (default: auto for RUN DATASET, "
                        "truth for detectors on a DATASET)")
    p.add_argument("--labels", metavar="GT.json", help="COCO truth file")
    p.add_argument("--detections", action="append", default=[], metavar="RESULTS.json | NAME=FILE",
                   help="with --labels: the COCO results file; with DATASET: NAME=FILE, precomputed results "
                        "against the dataset's image ids (repeatable)")
    p.add_argument("--model", action="append", default=[], metavar="RUN",
                   help="with DATASET: a trained run to score as a detector (repeatable)")
    p.add_argument("--system", action="append", default=[], choices=BUILTIN,
                   help="with DATASET: a built-in system (the emulated detector, combined, labels)")
    p.add_argument("--detector", action="append", default=[], metavar="MODULE:FACTORY",
                   help="with DATASET: an in-process detector (docs/detectors.md; repeatable)")
    p.add_argument("--detector-arg", action="append", default=[], metavar="KEY=VALUE",
                   help="a keyword argument for every --detector factory (VALUE read as TOML, else a string)")
    p.add_argument("--detector-cmd", action="append", default=[], metavar="CMD",
                   help="with DATASET: a detector outside Python, a command with {images} and {out}")
    p.add_argument("--detector-input", default="crop", choices=INPUTS, help="what --detector-cmd sees")
    p.add_argument("--pair", action="append", default=[], metavar="A,B",
                   help="with DATASET: also the paired AP difference A - B (system names)")
    p.add_argument("--binned", action="store_true",
                   help="with DATASET: AP and recall by distance and box height (the stress test's metrics)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="where results go (RUN DATASET: default eval/<run folder name>; DATASET: evaluation.json "
                        "and each system's results)")
    p.add_argument("--ignore-unknown-categories", action="store_true",
                   help="leave out results of categories the truth does not have (say how many) instead of "
                        "refusing the file")
    p.add_argument("--json", metavar="OUT.json", help="write the AP table as JSON")
    p.add_argument("--plot", metavar="PR.png", help="write the PR curves (per size category) as PNG")
    p.add_argument("--compare", nargs="+", metavar="CURVES",
                   help="curves.json files (or evaluation folders: a study's run, an --out folder; with "
                        "--split/--against) to plot together (--plot)")
    p.add_argument("--ci", action="store_true",
                   help="add each AP's 95%% confidence interval: bootstrap over images (docs/evaluation.md)")
    p.add_argument("--resamples", type=int, metavar="N",
                   help=f"with --ci: bootstrap resamples (default {DEFAULT_RESAMPLES})")
    p.add_argument("--ci-seed", type=int, metavar="S", help="with --ci: seed of the resamples (default 0)")
    p.add_argument("--batch-size", type=int, default=16, help="frames per forward pass (default 16)")
    p.add_argument("--num-workers", type=int, default=0, help="loader processes (default 0)")
    p.set_defaults(func=run)


def _ci_settings(args: argparse.Namespace) -> tuple[int, int] | None:
    """(resamples, seed) with --ci, None without; --resamples or --ci-seed without --ci is an error."""
    if not args.ci:
        if args.resamples is not None or args.ci_seed is not None:
            raise UserError("--resamples and --ci-seed: only with --ci")
        return None
    resamples = DEFAULT_RESAMPLES if args.resamples is None else args.resamples
    if resamples < 1:
        raise UserError(f"--resamples: must be >= 1, got {resamples}")
    return resamples, 0 if args.ci_seed is None else args.ci_seed


def _print_intervals(estimates: dict[str, dict[str, Estimate]], n_images: int, resamples: int, seed: int) -> None:
    print(f"\n{100 * DEFAULT_LEVEL:g} % intervals (bootstrap over {n_images} images, {resamples} resamples, "
          f"seed {seed}, percentile):")
    print(format_interval_table(estimates))


def _write_outputs(table: dict, curves: dict, args: argparse.Namespace,
                   ci: tuple[dict[str, dict[str, Estimate]], int, int, int] | None = None) -> None:

    print(format_table(table))
    if ci is not None:
        _print_intervals(*ci)
        table = with_intervals(table, ci[0], n_images=ci[1], resamples=ci[2], seed=ci[3])
    if args.json:
        write_json_atomic(args.json, table, indent=2)
    if args.plot:
        for name, by_size in curves.items():
            path = Path(args.plot)
            if len(curves) > 1:
                path = path.with_name(f"{path.stem}_{name}{path.suffix}")
            plot_pr_curves(by_size, path, title=name)


def _files(args: argparse.Namespace) -> int:

    if not args.labels or len(args.detections) != 1:
        raise UserError("--labels and --detections: one of each is needed (or give RUN DATASET)")
    ci_settings = _ci_settings(args)
    truth = load_truth(args.labels)
    results_file = args.detections[0]
    dets, note = check_results(truth, load_results(results_file), source=results_file,
                               ignore_unknown_categories=args.ignore_unknown_categories)
    if note:
        print(f"rvd evaluate: {note}", file=sys.stderr)
    try:
        by_id = evaluate_arrays(truth, dets)
        ci = None
        if ci_settings is not None:
            resamples, seed = ci_settings
            ci = (bootstrap_coco(truth, dets, resamples=resamples, seed=seed), len(truth.image_ids), resamples, seed)
    except ValueError as exc:
        raise DataError(f"{results_file}: {exc}") from None
    curves = {truth.categories.get(c, str(c)): v for c, v in by_id.items()}
    _write_outputs(ap_table(curves), curves, args, ci)
    return 0


def _run(args: argparse.Namespace) -> int:
    # Scoring a run loads torch, which evaluating COCO files never needs.
    from rvd.evaluation.run_scoring import (
        check_run_fits,
        evaluation_lock,
        interval_detections,
        predict_split,
        score_detections,
    )

    if not args.dataset:
        raise UserError("DATASET: missing (rvd evaluate RUN DATASET)")
    if args.split == "all":
        raise UserError("--split all: only with detectors (rvd evaluate DATASET --detector ...)")
    ci_settings = _ci_settings(args)
    # The run and the dataset are checked before anything is made: a missing run creates nothing.
    for warning in check_run_fits(args.run, args.dataset, args.split):
        print(f"rvd evaluate: {warning}", file=sys.stderr)
    root = args.out if args.out is not None else Path("eval") / Path(args.run).resolve().name
    with evaluation_lock(args.run, args.dataset, root):
        dets, category_ids = predict_split(args.run, args.dataset, args.split, batch_size=args.batch_size,
                                           num_workers=args.num_workers, progress=True, root=root)
        score = score_detections(args.run, args.dataset, args.split, args.against, dets, category_ids, root)
        table = score.table
        print(format_table(table))
        if ci_settings is not None:
            resamples, seed = ci_settings
            iv = interval_detections(args.run, args.dataset, args.split, args.against, dets, category_ids,
                                     resamples=resamples, seed=seed, root=root)
            _print_intervals(iv.estimates, iv.n_images, resamples, seed)
            table = iv.table
    if args.json:
        write_json_atomic(args.json, table, indent=2)
    print(f"wrote {score.out_dir}")
    return 0


def _run_curves(run: Path, scored: str) -> Path:
    """The ``curves.json`` for ``scored`` (``<split>-<against>``) of a folder of evaluations: a study's run
    (``RUN/eval/<DS>/``) or an ``rvd evaluate --out`` folder (``DIR/<DS>/``), scored on one dataset only."""
    found = sorted(run.glob(f"eval/*/{scored}/curves.json")) + sorted(run.glob(f"*/{scored}/curves.json"))
    if len(found) > 1:
        names = ", ".join(f.parent.parent.name for f in found)
        raise UserError(f"{run}: {scored} was scored on {len(found)} datasets ({names}); "
                        "give the curves.json of the one to plot")
    return found[0] if found else run / "<DS>" / scored / "curves.json"


def _compare(args: argparse.Namespace) -> int:

    if not args.plot:
        raise UserError("--plot: needed with --compare (the PNG to write)")
    runs: dict[str, dict[str, dict[str, PRCurve]]] = {}
    for item in args.compare:
        p = Path(item)
        label = p.stem
        if p.is_dir():
            label = p.name
            p = _run_curves(p, f"{args.split}-{args.against}")
        data = read_json(p, what="run `rvd evaluate RUN DATASET` first")
        if not isinstance(data, dict):
            raise DataError(f"{p}: expected an object of PR curves by category")
        for name, by_size in data.items():
            runs.setdefault(name, {})[label] = {s: PRCurve.from_json(c) for s, c in by_size.items()}
    for name, by_run in runs.items():
        path = Path(args.plot)
        if len(runs) > 1:
            path = path.with_name(f"{path.stem}_{name}{path.suffix}")
        plot_compare_runs(by_run, path, title=name)
        print(f"wrote {path}")
    return 0


def _detector_route(args: argparse.Namespace) -> bool:
    """``rvd evaluate DATASET --detector ...``: systems named, no --labels."""
    named = args.model or args.system or args.detector or args.detector_cmd
    return not args.labels and bool(named or (args.detections and all("=" in d for d in args.detections)))


def run(args: argparse.Namespace) -> int:
    if _detector_route(args) and not args.compare:
        from rvd.commands.evaluate_detectors import evaluate_detectors

        return evaluate_detectors(args)
    if args.binned or args.pair:
        raise UserError("--binned, --pair: with detectors on a DATASET (rvd evaluate DATASET --detector ...)")
    args.against = args.against or "auto"
    if args.compare:
        if args.ci:
            raise UserError("--ci: not with --compare (it plots curves; give RUN DATASET or --labels/--detections)")
        return _compare(args)
    if args.labels or args.detections:
        if args.run:
            raise UserError("RUN: give either RUN DATASET or --labels/--detections, not both")
        return _files(args)
    if not args.run:
        raise UserError("RUN: missing: give RUN DATASET, or --labels GT.json --detections RESULTS.json")
    return _run(args)
