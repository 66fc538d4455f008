"""The regression gate's cost and power: the smoke suite cold and warm, the check against the scoring, mutations.

    python benchmarks/bench_check.py [--suite suites/smoke.toml] [--length S] [--mutations] [--seconds 20,5]

* **cold / warm**: ``rvd check SUITE`` (a child process, as CI runs it; the suite's cases shortened to
  ``--length`` seconds when given) with an empty drive cache (every drive recorded; this run writes the baseline
  with ``--update``) and again with the cache it left (drives served, the check against that baseline): wall
  seconds each, and warm / cold.
* **the check itself**: from ``check.json``, the seconds of the comparison (every metric row, baseline and now,
  under the bootstrap's resamples) against the seconds of scoring the systems and gathering the evidence it
  compares: the ratio is the gate's own cost.
* ``--mutations``: every injected fault of :mod:`harness.check.mutations` (and the unchanged control) run through
  the suite at each case length of ``--seconds`` (the suite rewritten with that ``seconds``, its baseline made
  first): caught or not, and the seconds per check.

Measured 2026-12-22 on the 2-core machine: docs/ci.md, "Cost" and "Power".
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harness.check.mutations import MUTATIONS, run_mutation  # noqa: E402


def timed_check(suite: Path, baseline: Path, out: Path, cache: Path, *, update: bool = False) -> tuple[float, dict]:
    env = {**os.environ, "RVD_CACHE_DIR": str(cache), "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", "egl")}
    cmd = [sys.executable, "-m", "rvd", "check", str(suite), "--baseline", str(baseline), "--out", str(out)]
    t0 = time.perf_counter()
    proc = subprocess.run([*cmd, *(["--update"] if update else [])], env=env, capture_output=True, text=True,
                          check=False)
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 1):
        raise SystemExit(f"bench_check: rvd check failed ({proc.returncode}): {proc.stderr.strip()[-500:]}")
    return wall, json.loads((out / "check.json").read_text())


def suite_of_length(suite: Path, seconds: float, dest: Path) -> Path:
    text = re.sub(r"(?m)^seconds = .*$", f"seconds = {seconds}", suite.read_text())
    dest.write_text(text)
    return dest


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--suite", type=Path, default=ROOT / "suites" / "smoke.toml")
    p.add_argument("--length", type=float, help="shorten every case to this many seconds")
    p.add_argument("--mutations", action="store_true", help="also the mutation study")
    p.add_argument("--seconds", default="20", help="case lengths of the mutation study, comma-separated")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-check-") as tmp:
        t = Path(tmp)
        suite = suite_of_length(args.suite, args.length, t / "suite.toml") if args.length else args.suite
        cold, _ = timed_check(suite, t / "baseline.npz", t / "cold", t / "cache", update=True)
        warm, payload = timed_check(suite, t / "baseline.npz", t / "warm", t / "cache")
        secs = payload["summary"]["seconds"]
        score = sum(c.get("score_s", 0.0) for c in secs["cases"].values())
        summary = payload["summary"]
        print(f"suite {payload['suite']}: cold cache {cold:.1f} s, warm cache {warm:.1f} s (warm / cold "
              f"{warm / cold:.2f}); exit {summary['exit_code']}, {summary['gated_rows']} gated rows")
        print(f"the check itself: comparison {secs['compare']:.2f} s against scoring and evidence {score:.2f} s "
              f"(ratio {secs['compare'] / max(score, 1e-9):.2f}); in-process total {secs['total']:.1f} s")
        if not args.mutations:
            return
        os.environ["RVD_CACHE_DIR"] = str(t / "cache")
        for seconds in [float(s) for s in args.seconds.split(",")]:
            suite = suite_of_length(args.suite, seconds, t / f"suite-{seconds:g}.toml")
            base = t / f"base-{seconds:g}.npz"
            timed_check(suite, base, t / f"u{seconds:g}", t / "cache", update=True)
            caught = 0
            for m in (None, *MUTATIONS):
                run = run_mutation(m, suite, base)
                rows = [ln.split("|")[2].split("`")[1] for ln in run.check_md.splitlines() if "**REGRESSION**" in ln]
                ok = run.exit_code == 0 if m is None else run.caught
                caught += bool(m is not None and run.caught)
                verdict = "as it must" if ok else "MISSED"
                print(f"  {seconds:g} s case: {run.name:22s} exit {run.exit_code} ({verdict}) in {run.seconds:.1f} s; "
                      f"regressions: {', '.join(rows) or '-'}")
            print(f"{seconds:g} s case: {caught} of {len(MUTATIONS)} mutations caught")


if __name__ == "__main__":
    main()
