"""``rvd traffic SCENARIO [--seconds S] [--seed N]``: run a scenario's traffic alone and
print a summary (actors by class, the ego's distance and mean speed, the static world,
simulated seconds per wall second). See docs/traffic.md."""

from __future__ import annotations

import argparse
import time

import numpy as np

from harness.scenario import load_scenario
from rvd.errors import UserError
from sim import TrafficError, TrafficRun, run_traffic
from sim.state import ACTOR_CLASSES, ROADSIDE_KINDS


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("traffic", help="run a scenario's traffic alone and summarise it",
                              description="Run the traffic of SCENARIO (a file, or a shipped scenario's name) "
                                          "without sensors and print a summary.")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file or shipped scenario name (e.g. ci-tiny)")
    p.add_argument("--seconds", type=float, default=None, help="simulated seconds (default: the scenario's)")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the scenario's)")
    p.set_defaults(func=run)


def summarise(run: TrafficRun, wall_s: float) -> list[str]:
    """The summary lines for a run that took ``wall_s`` seconds."""
    counts = np.bincount(run.classes, minlength=len(ACTOR_CLASSES))
    by_class = ", ".join(f"{name} {int(c)}" for name, c in zip(ACTOR_CLASSES, counts, strict=True) if c)
    duration_s = run.duration_ns / 1e9
    step = np.linalg.norm(np.diff(run.ego_pose[:, :2], axis=0), axis=1)
    distance_m = float(step.sum())
    speed = np.linalg.norm(run.ego_velocity_mps[:, :2], axis=1)
    present = run.present.sum(axis=1)
    world = run.static_world
    kinds = np.bincount(world.object_kinds, minlength=len(ROADSIDE_KINDS))
    objects = ", ".join(f"{name} {int(c)}" for name, c in zip(ROADSIDE_KINDS, kinds, strict=True) if c) or "none"
    rate = duration_s / wall_s if wall_s > 0 else float("inf")
    return [
        f"actors: {len(run.actor_ids)} ({by_class or 'none'}); present per tick {int(present.min())}"
        f"..{int(present.max())}",
        f"ego: {distance_m:.1f} m in {duration_s:.1f} s, mean speed {float(speed.mean()):.2f} m/s "
        f"(min {float(speed.min()):.2f}, max {float(speed.max()):.2f})",
        f"static world: {len(world.road_polygons)} road polygons, {len(world.lane_markings)} lane markings, "
        f"roadside objects: {objects}",
        f"speed: {duration_s:.1f} simulated s in {wall_s:.2f} wall s = {rate:.1f} simulated s per wall s",
    ]


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario).with_overrides(seconds=args.seconds, seed=args.seed)
    traffic = scenario.traffic
    print(f"scenario {scenario.name} ({traffic.backend}), seed {scenario.seed}, {scenario.duration_s:g} s "
          f"at a {traffic.tick_s:g} s tick")
    start = time.perf_counter()
    try:
        result = run_traffic(traffic, scenario.ego, scenario.world, scenario.duration_s, scenario.seed,
                             horizon_s=scenario.horizon_s)
    except TrafficError as exc:
        raise UserError(f"{scenario.source}: traffic: {exc}") from None
    wall_s = time.perf_counter() - start
    for line in summarise(result, wall_s):
        print(line)
    return 0
