"""``rvd evaluate DATASET --detector ... [--binned] [--ci]``: any detectors scored on a dataset (docs/detectors.md).

The systems are named as for ``rvd stress`` (:class:`rvd.detectors.SystemChoice`: ``--system`` built-in
ones, ``--model RUN``, ``--detector MODULE:FACTORY`` with ``--detector-arg``, ``--detector-cmd``,
``--detections NAME=FILE``), run or read over the split (``--split all``: every split), and scored by the
one code path of :mod:`rvd.detectors.scoring`: without ``--binned``, VOC2012 AP by object size
(:mod:`rvd.evaluation.ap`) against the truth or the automatic labels; with ``--binned``, AP and recall at
a fixed precision by distance and box height against the truth, the stress test's metrics. ``--ci`` adds
95 % image-level bootstrap intervals, and each further system's paired AP difference against the first
(``--pair A,B`` for others). ``--out DIR`` keeps ``evaluation.json`` (strict JSON) and each system's COCO
results (``results/<system>.json``); nothing is written into the dataset or any run.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

from rvd.atomic import write_json_atomic
from rvd.dataset import SPLITS, open_dataset
from rvd.detectors import SystemChoice, build_systems, compare_pairs
from rvd.detectors.scoring import MetricSettings, leakage, score_dataset
from rvd.detectors.systems import safe_name
from rvd.errors import UserError
from rvd.evaluation import format_table
from rvd.evaluation.ap import ap_table, evaluate_arrays
from rvd.evaluation.bootstrap import DEFAULT_RESAMPLES, bootstrap_coco, format_interval_table, with_intervals
from rvd.evaluation.coco import parse_results, parse_truth


def _fmt(v: float | None, ci: list[float] | None) -> str:
    if v is None:
        return "n/a"
    return f"{v:.3f}" + ("" if ci is None else f" [{ci[0]:.3f}, {ci[1]:.3f}]")


def _binned_lines(name: str, metrics: dict[str, Any], precision: float) -> list[str]:
    lines = []
    for cls, c in metrics["classes"].items():
        a = c["all"]
        if not a["n_truth"]:
            continue
        lines.append(f"{name}, {cls}: AP {_fmt(a['ap'], a['ap_ci'])}, recall@{precision:g} "
                     f"{_fmt(a['recall_at_precision'], a['recall_ci'])}, {a['n_truth']} truth boxes")
        for attribute, title in (("depth_m", "distance"), ("height_px", "box height")):
            cells = [f"{r['bin']}: {_fmt(r['recall_at_precision'], r['recall_ci'])} (n={r['n_truth']})"
                     for r in c["bins"][attribute] if r["n_truth"]]
            lines.append(f"  recall by {title}: " + "; ".join(cells))
    return lines


def _settings(args: argparse.Namespace, ds: Any) -> tuple[tuple[str, ...], str]:
    """The splits and the reference, checked; warnings for empty splits."""
    against = args.against or "truth"
    if args.binned and against != "truth":
        raise UserError("--against auto: --binned scores against the truth (its distances and visibility)")
    if (args.resamples is not None or args.ci_seed is not None) and not args.ci:
        raise UserError("--resamples and --ci-seed: only with --ci")
    splits = SPLITS if args.split == "all" else (args.split,)
    for split in splits:
        if not ds.manifest["splits"].get(split):
            print(f"rvd evaluate: {ds.path}: split {split} is empty: nothing to score there", file=sys.stderr)
    if args.model:
        from rvd.evaluation.run_scoring import check_run_fits

        for run in args.model:
            check_run_fits(run, ds.path, splits[0])
    return splits, against


def _print(scored: dict[str, Any], names: list[str], metrics: MetricSettings, binned: bool) -> None:
    for name, leak in scored.get("leakage", {}).items():
        if leak["shared"]:
            shared = ", ".join(f"{x['scenario']} seed {x['seed']}" for x in leak["shared"])
            print(f"rvd evaluate: leakage: {name} was trained on the traffic of these frames ({shared})",
                  file=sys.stderr)
    if not binned:
        return
    for name in names:
        print("\n".join(_binned_lines(name, scored["systems"][name], metrics.precision)))
    for pair, d in scored["differences"].items():
        for cls, row in d.items():
            a = row["all"]
            if a["difference"] is not None:
                print(f"{pair}, {cls}: AP difference {_fmt(a['difference'], a['ci'])} ({a['verdict']})")


def evaluate_detectors(args: argparse.Namespace) -> int:
    """The command (module docstring)."""
    if not args.run or args.dataset:
        raise UserError("DATASET: give exactly one dataset (rvd evaluate DATASET --detector ...)")
    ds = open_dataset(args.run)
    splits, against = _settings(args, ds)
    choice = SystemChoice(builtin=args.system, models=args.model, detectors=args.detector,
                          detector_args=args.detector_arg, detector_cmds=args.detector_cmd,
                          detector_input=args.detector_input, detections=args.detections, compare=args.pair)
    systems = build_systems(choice)
    names = [s.name for s in systems]
    pairs = compare_pairs(names, choice)
    if args.ci and not pairs:
        pairs = [(n, names[0]) for n in names[1:]]
    resamples = (DEFAULT_RESAMPLES if args.resamples is None else args.resamples) if args.ci else 0
    metrics = MetricSettings(resamples=resamples, seed=args.ci_seed or 0)
    results: dict[str, list[dict[str, Any]]] = {}
    try:
        with tempfile.TemporaryDirectory(prefix=".rvd-evaluate-") as tmp:
            if args.binned:
                scored = score_dataset(ds, systems, metrics, splits=splits, compare=pairs, work_dir=Path(tmp),
                                       results_out=results)
            else:
                scored = _by_size(ds, systems, splits, against, resamples, metrics.seed, results, Path(tmp))
    finally:
        for s in systems:
            s.close()
    _print(scored, names, metrics, args.binned)
    out = {"format": "rvd-evaluation", "version": 1, "dataset": ds.path.name, "splits": list(splits),
           "against": against, "binned": bool(args.binned), "metrics": metrics.to_json(),
           "systems_used": [s.describe() for s in systems], **scored}
    if args.json:
        write_json_atomic(args.json, out, indent=1)
    if args.out is not None:
        write_json_atomic(args.out / "evaluation.json", out, indent=1)
        for name, res in results.items():
            write_json_atomic(args.out / "results" / f"{safe_name(name)}.json", res)
        print(f"wrote {args.out / 'evaluation.json'}")
    return 0


def _by_size(ds: Any, systems: list[Any], splits: tuple[str, ...], against: str, resamples: int, seed: int,
             results: dict[str, list[dict[str, Any]]], work_dir: Path) -> dict[str, Any]:
    """AP by object size of each system against the truth or the labels of ``splits``, printed; the JSON."""
    from rvd.detectors.scoring import dataset_truth

    if against == "truth":
        reference = dataset_truth(ds, splits)
    else:
        import json

        images, anns = [], []
        for split in splits:
            if ds.manifest["splits"].get(split):
                coco = json.loads(ds.labels_path(split).read_text())
                images += coco["images"]
                anns += coco["annotations"]
        reference = {"images": images, "annotations": anns, "categories": list(ds.classes)}
    truth = parse_truth(reference)
    tables: dict[str, Any] = {}
    leaks = {}
    for system in systems:
        res = system.results(ds, splits, work_dir=work_dir)
        results[system.name] = res
        dets = parse_results(res)
        by_id = evaluate_arrays(truth, dets)
        curves = {truth.categories.get(c, str(c)): v for c, v in by_id.items()}
        table = ap_table(curves)
        print(f"{system.name} (against the {against}):")
        print(format_table(table))
        if resamples:
            est = bootstrap_coco(truth, dets, resamples=resamples, seed=seed)
            print(format_interval_table(est))
            table = with_intervals(table, est, n_images=len(truth.image_ids), resamples=resamples, seed=seed)
        tables[system.name] = table
        leaks[system.name] = leakage(ds, system)
    return {"systems": tables, "leakage": leaks, "n_images": len(truth.image_ids)}
