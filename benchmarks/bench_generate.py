"""Benchmark ``rvd generate``: drives per hour and simulated seconds per wall second, at 1 and 2 workers.

A SPEC of ``--drives`` small drives (``--scenario``, ``--seconds`` each, seeds 1..N) is made three ways:

* **baseline**: a plain sequential loop of :func:`harness.recording.record_drive` in this process
  (what a user would write by hand; the renderer's set-up is reused between drives here too);
* **generate, 1 worker**: :func:`harness.generation.generate` with a local Ray instance of one CPU,
  Ray's start and shutdown included: its overhead against the baseline (aim <= 10 %);
* **generate, N workers** (``--workers``, default 2): the speed-up over one worker (aim on this
  2-core machine: >= 1.7x).

Each run writes into a fresh temporary folder; the figures are wall-clock and include everything a
user waits for. Other jobs on the machine change them: run it on an idle machine.

    python benchmarks/bench_generate.py                        # 6 drives of ci-tiny, 4 s each
    python benchmarks/bench_generate.py --drives 8 --seconds 6 --workers 2
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from harness.generation import generate
from harness.generation_spec import load_spec
from harness.recording import record_drive


def _spec(folder: Path, scenario: str, seconds: float, drives: int) -> Path:
    path = folder / "spec.toml"
    path.write_text(f"seconds = {seconds}\n[[drives]]\nscenario = \"{scenario}\"\nseeds = \"1-{drives}\"\n")
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="ci-tiny", help="scenario file or shipped name (default ci-tiny)")
    parser.add_argument("--seconds", type=float, default=4.0, help="seconds of driving per drive (default 4)")
    parser.add_argument("--drives", type=int, default=6, help="drives in the SPEC (default 6)")
    parser.add_argument("--workers", type=int, default=2, help="workers of the parallel run (default 2)")
    args = parser.parse_args(argv)

    rows: list[tuple[str, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        plan = load_spec(_spec(root, args.scenario, args.seconds, args.drives))
        simulated = sum(u.scenario.duration_s for u in plan.units)

        t0 = time.perf_counter()
        for unit in plan.units:
            record_drive(unit.scenario, root / "loop" / unit.name)
        rows.append(("baseline: sequential record_drive loop", time.perf_counter() - t0))

        for workers in (1, args.workers):
            t0 = time.perf_counter()
            summary = generate(plan, root / f"gen{workers}", workers=workers)
            if summary.failed:
                raise SystemExit(f"generate with {workers} worker(s): {summary.failed} drives failed")
            rows.append((f"rvd generate, {workers} worker(s)", time.perf_counter() - t0))

    base = rows[0][1]
    print(f"{args.drives} drives of {args.scenario}, {args.seconds:g} s each ({simulated:g} simulated s)")
    print(f"{'run':<42}{'wall s':>9}{'drives/h':>10}{'sim s/s':>9}{'vs baseline':>13}")
    for name, wall in rows:
        print(f"{name:<42}{wall:>9.1f}{3600 * args.drives / wall:>10.0f}{simulated / wall:>9.2f}"
              f"{wall / base:>12.2f}x")
    one, many = rows[1][1], rows[2][1]
    print(f"Ray overhead at 1 worker: {100 * (one / base - 1):+.1f} % of the loop's wall time (aim <= 10 %)")
    print(f"speed-up, {args.workers} workers over 1: {one / many:.2f}x (aim >= 1.7x on 2 cores)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
