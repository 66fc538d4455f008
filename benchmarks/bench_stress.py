"""Stress-test throughput: one stress point (generate, label, score) of a small SPEC, and what scoring costs.

    python benchmarks/bench_stress.py [--spec specs/stress/radar-dropout.toml] [--seconds 1.5]
        [--seeds 1-2] [--workers 2] [--resamples 200] [--out DIR]

Runs the SPEC (every level x seed) with ``harness.stress.run_stress`` into a temporary folder (or
``--out``) and prints the wall-clock seconds and frames per second of each step, and scoring's
share of the whole. Scoring's bare baseline is ap.py's AP of the same systems on the same frames,
unbinned and without intervals (one matching and one curve per class): the ratio says what the
distance and height bins add (all bins of a binning come from one vectorised pass) and what the
bootstrap adds on top.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from harness.generation_spec import parse_seeds
from harness.stress import level_truth, load_stress_spec, run_stress
from rvd.dataset import SPLITS, open_dataset
from rvd.detectors import BuiltinSystem
from rvd.evaluation.ap import evaluate_arrays
from rvd.evaluation.binned import binned_metrics, tables_from_coco
from rvd.evaluation.coco import parse_results, parse_truth

ROOT = Path(__file__).resolve().parents[1]


def _plan(args: argparse.Namespace):
    plan = load_stress_spec(args.spec)
    units = plan.generation.units
    if args.seconds is not None:
        units = tuple(dataclasses.replace(u, scenario=u.scenario.with_overrides(seconds=args.seconds)) for u in units)
    if args.seeds is not None:
        keep = set(parse_seeds(args.seeds, "--seeds", "--seeds"))
        units = tuple(u for u in units if u.seed in keep)
    metrics = dataclasses.replace(plan.metrics, resamples=args.resamples)
    return dataclasses.replace(plan, generation=dataclasses.replace(plan.generation, units=units), metrics=metrics)


def _scoring_baseline(result: dict, metrics, out: Path) -> tuple[float, float, int]:
    """Seconds of bare AP and of binned metrics without the bootstrap, over every level and system."""
    bare = binned = 0.0
    frames = 0
    for level in result["levels"]:
        ds = open_dataset(out / level["dataset"])
        frames += sum(len(ds.split(s)) for s in SPLITS if ds.manifest["splits"].get(s))
        truth = level_truth(ds)
        for system in result["systems"]:
            results = BuiltinSystem(system).results(ds)
            t = time.perf_counter()
            evaluate_arrays(parse_truth(truth), parse_results(results))
            bare += time.perf_counter() - t
            t = time.perf_counter()
            gt, det, n_images, names = tables_from_coco(truth, results)
            binned_metrics(gt, det, n_images=n_images, binnings=metrics.binnings(), class_names=names)
            binned += time.perf_counter() - t
    return bare, binned, frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=str(ROOT / "specs" / "stress" / "radar-dropout.toml"))
    ap.add_argument("--seconds", type=float, default=None, help="seconds per drive (default: the SPEC's)")
    ap.add_argument("--seeds", default=None, help="a subset of the SPEC's seeds, e.g. 1-2")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--resamples", type=int, default=200, help="bootstrap resamples of the scoring")
    ap.add_argument("--out", default=None, help="keep the stress folder here (default: a temporary one)")
    args = ap.parse_args()
    plan = _plan(args)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp) / "stress"
        times: dict[str, float] = {}
        t0 = time.perf_counter()
        result = run_stress(plan, out, workers=args.workers, say=lambda _m: None, times=times)
        total = time.perf_counter() - t0
        bare, binned, frames = _scoring_baseline(result, plan.metrics, out)
    drives = len(plan.generation.units)
    simulated = sum(u.scenario.duration_s for u in plan.generation.units)
    print(f"stress point: {Path(args.spec).name}, {len(plan.levels)} levels x {drives // len(plan.levels)} seeds, "
          f"{simulated:g} s of driving, {frames} labelled frames, systems {', '.join(result['systems'])}")
    for step in ("generate", "label", "score"):
        print(f"  {step:9s} {times[step]:7.2f} s  {frames / times[step]:8.1f} frames/s  "
              f"{100 * times[step] / total:5.1f} % of {total:.1f} s")
    print(f"scoring, {len(result['systems'])} systems x {len(plan.levels)} levels: bare AP (ap.py, unbinned) "
          f"{bare * 1e3:.1f} ms; binned, no intervals {binned * 1e3:.1f} ms (ratio {binned / max(bare, 1e-9):.2f}); "
          f"binned with {plan.metrics.resamples} resamples, dataset reading included {times['score'] * 1e3:.0f} ms "
          f"(ratio {times['score'] / max(bare, 1e-9):.1f})")


if __name__ == "__main__":
    main()
