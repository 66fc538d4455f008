"""``rvd scenarios``: list the shipped scenarios, or validate scenario files (``--check``)."""

from __future__ import annotations

import argparse
import sys

from harness.scenario import load_scenario, shipped_scenarios
from rvd.errors import UserError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("scenarios", help="list the shipped scenarios, or validate scenario files",
                              description="List the shipped scenarios (name, backend, description), "
                                          "or validate scenario files with --check.")
    p.add_argument("--check", nargs="+", metavar="FILE", help="validate these scenario files")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.check:
        failures = 0
        for path in args.check:
            try:
                scenario = load_scenario(path)
            except UserError as exc:
                print(f"rvd scenarios: error: {exc}", file=sys.stderr)
                failures += 1
            else:
                print(f"ok  {path}  ({scenario.name}, {scenario.traffic.backend})")
        return 2 if failures else 0
    paths = shipped_scenarios()
    scenarios = [load_scenario(p) for p in paths]
    width = max((len(s.name) for s in scenarios), default=4)
    for s in scenarios:
        print(f"{s.name:<{width}}  {s.traffic.backend:<11}  {s.description}")
    return 0
