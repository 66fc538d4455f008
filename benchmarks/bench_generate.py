"""Benchmark ``rvd generate``: drives per hour and simulated seconds per wall second, at 1 and 2 workers.

A SPEC of ``--drives`` small drives (``--scenario``, ``--seconds`` each, seeds 1..N) is made three ways:

* **baseline**: a plain sequential loop of :func:`harness.recording.record_drive` in this process
  (what a user would write by hand; the renderer's set-up is reused between drives here too);
* **generate, 1 worker**: :func:`harness.generation.generate` with a local Ray instance of one CPU,
  Ray's start and shutdown included: its overhead against the baseline (aim <= 10 %);
* **generate, N workers** (``--workers``, default 2): the speed-up over one worker (aim on this
  2-core machine: >= 1.7x).

Each run writes into a fresh temporary folder; the figures are wall-clock and include everything a
user waits for. Other jobs on the machine change them: run it on an idle machine. With ``--repeats N``
the three are made N times, interleaved (loop, 1 worker, N workers, loop, ...), so that a slow spell of
the machine falls on all three alike; the table gives each one's median and range, and the ratios are
those of the medians.

    python benchmarks/bench_generate.py                        # 6 drives of ci-tiny, 4 s each
    python benchmarks/bench_generate.py --drives 8 --seconds 6 --workers 2
    python benchmarks/bench_generate.py --drives 8 --seconds 10 --repeats 3   # issue 28's figure
    python benchmarks/bench_generate.py --drives 6 --seconds 4 --long-drives 1 --long-seconds 24 --repeats 2

``--long-drives K --long-seconds S`` puts K longer drives (seeds N+1..N+K) after the short ones in the SPEC, and
adds a fourth run: the N workers given the drives in SPEC order instead of longest first
(``harness.generation.longest_first``), which is what that order costs.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import tempfile
import time
from pathlib import Path

from harness import generation
from harness.generation import generate
from harness.generation_spec import load_spec
from harness.recording import record_drive


def _spec(folder: Path, scenario: str, seconds: float, drives: int, long_drives: int = 0,
          long_seconds: float = 0.0) -> Path:
    path = folder / "spec.toml"
    text = f"seconds = {seconds}\n[[drives]]\nscenario = \"{scenario}\"\nseeds = \"1-{drives}\"\n"
    if long_drives:
        text += (f"[[drives]]\nscenario = \"{scenario}\"\nname = \"long\"\n"
                 f"seeds = \"{drives + 1}-{drives + long_drives}\"\nseconds = {long_seconds}\n")
    path.write_text(text)
    return path


@contextlib.contextmanager
def _spec_order():
    """generate with the drives given to the engine in SPEC order (not longest first)."""
    before = generation.longest_first
    generation.longest_first = list
    try:
        yield
    finally:
        generation.longest_first = before


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="ci-tiny", help="scenario file or shipped name (default ci-tiny)")
    parser.add_argument("--seconds", type=float, default=4.0, help="seconds of driving per drive (default 4)")
    parser.add_argument("--drives", type=int, default=6, help="drives in the SPEC (default 6)")
    parser.add_argument("--workers", type=int, default=2, help="workers of the parallel run (default 2)")
    parser.add_argument("--long-drives", type=int, default=0,
                        help="longer drives after the short ones in the SPEC (default 0)")
    parser.add_argument("--long-seconds", type=float, default=0.0, help="seconds of each longer drive")
    parser.add_argument("--repeats", type=int, default=1,
                        help="interleaved rounds of the runs; medians are reported (default 1)")
    args = parser.parse_args(argv)

    if args.repeats < 1:
        parser.error("--repeats: must be at least 1")
    if args.long_drives < 0 or (args.long_drives and args.long_seconds <= 0):
        parser.error("--long-drives needs a count >= 0 and --long-seconds > 0")
    names = ["baseline: sequential record_drive loop", "rvd generate, 1 worker(s)",
             f"rvd generate, {args.workers} worker(s)"]
    if args.long_drives:
        names.append(f"rvd generate, {args.workers} worker(s), SPEC order")
    walls: dict[str, list[float]] = {name: [] for name in names}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        plan = load_spec(_spec(root, args.scenario, args.seconds, args.drives, args.long_drives, args.long_seconds))
        simulated = sum(u.scenario.duration_s for u in plan.units)
        n_drives = len(plan.units)
        for r in range(args.repeats):
            t0 = time.perf_counter()
            for unit in plan.units:
                record_drive(unit.scenario, root / f"loop{r}" / unit.name)
            walls[names[0]].append(time.perf_counter() - t0)
            runs = [(names[1], 1, contextlib.nullcontext), (names[2], args.workers, contextlib.nullcontext)]
            if args.long_drives:
                runs.append((names[3], args.workers, _spec_order))
            for k, (name, workers, order) in enumerate(runs):
                t0 = time.perf_counter()
                with order():
                    summary = generate(plan, root / f"gen{k}-{r}", workers=workers)
                if summary.failed:
                    raise SystemExit(f"generate with {workers} worker(s): {summary.failed} drives failed")
                walls[name].append(time.perf_counter() - t0)
            if args.repeats > 1:
                print(f"round {r + 1}/{args.repeats}: " + ", ".join(f"{walls[n][-1]:.1f} s" for n in names)
                      + f" ({args.workers} workers over 1: {walls[names[1]][-1] / walls[names[2]][-1]:.2f}x)",
                      flush=True)

    median = {name: statistics.median(values) for name, values in walls.items()}
    base = median[names[0]]
    longer = f" and {args.long_drives} of {args.long_seconds:g} s after them" if args.long_drives else ""
    print(f"{args.drives} drives of {args.scenario}, {args.seconds:g} s each{longer} ({simulated:g} simulated s)"
          + (f", median of {args.repeats} interleaved rounds" if args.repeats > 1 else ""))
    print(f"{'run':<42}{'wall s':>9}{'range s':>14}{'drives/h':>10}{'sim s/s':>9}{'vs baseline':>13}")
    for name in names:
        wall, spread = median[name], f"{min(walls[name]):.1f}-{max(walls[name]):.1f}"
        print(f"{name:<42}{wall:>9.1f}{spread:>14}{3600 * n_drives / wall:>10.0f}{simulated / wall:>9.2f}"
              f"{wall / base:>12.2f}x")
    one, many = median[names[1]], median[names[2]]
    print(f"Ray overhead at 1 worker: {100 * (one / base - 1):+.1f} % of the loop's wall time (aim <= 10 %)")
    print(f"speed-up, {args.workers} workers over 1: {one / many:.2f}x (aim >= 1.7x on 2 cores)")
    if args.long_drives:
        print(f"longest first against SPEC order at {args.workers} workers: {median[names[3]] / many:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
