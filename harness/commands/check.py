"""``rvd check SUITE --baseline FILE [--update] [--out DIR]``: the regression gate (:mod:`harness.check`, docs/ci.md).

Exit status: 0 no regression, 1 a regression established, 2 bad input (a suite or a baseline that does not
validate, a missing baseline) or the world changed under the suite's ``strict`` rule.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.check.baseline import CheckInputError
from rvd.errors import UserError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "check", help="the regression gate: run a suite and compare it with a stored baseline (exit 1 on a regression)",
        description="Run the SUITE's cases (drives from the drive cache), score its systems, and compare every "
                    "metric with the baseline: a regression is a drop beyond the metric's tolerance whose bootstrap "
                    "interval excludes zero. Drives that differ from the baseline's are reported first (the world "
                    "changed). Writes OUT/check.json and OUT/check.md. Exit 0: no regression; 1: a regression; 2: "
                    "bad input, a missing baseline, or the world changed under a strict suite (docs/ci.md).")
    p.add_argument("suite", type=Path, metavar="SUITE", help="the suite (TOML)")
    p.add_argument("--baseline", required=True, type=Path, metavar="FILE", help="the baseline file to compare with")
    p.add_argument("--update", action="store_true",
                   help="write a new baseline (atomically) from this run instead of gating, and print what moved")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="where check.json, check.md and the work folders go (default: check/<suite name>)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from harness.check.run import run_check
    from harness.check.suite import load_suite

    try:
        suite = load_suite(args.suite)
    except UserError as exc:  # a suite that does not validate is bad input: exit 2 whatever the error's kind
        raise CheckInputError(str(exc)) from None
    out = args.out or Path("check") / suite.name
    result = run_check(suite, args.baseline, out, update=args.update, say=lambda m: print(m, file=sys.stderr,
                                                                                         flush=True))
    s = result.summary
    verdict = {0: "no regression", 1: f"{s['regressions']} regression(s)", 2: "refused: the world changed"}
    print(f"rvd check: {suite.name}: {verdict[result.exit_code]} ({s['gated_rows']} gated rows); "
          f"{out / 'check.md'}")
    return result.exit_code
