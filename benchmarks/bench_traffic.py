"""Traffic throughput: simulated seconds per wall second, per backend and shipped scenario.

For each scenario, at the scenario's tick, three numbers:

* bare: the backend stepping the same scenario (same network, demand, seed) without the
  adapter: ``libsumo.simulationStep()`` alone, or highway-env's ``road.act(); road.step(dt)``.
  For SUMO the bare run is started by the same :class:`~sim.sumo_backend.SumoBackend`
  constructor, so it runs the very command line (``SumoBackend.command``: sublane model,
  options, routes file) the adapter runs, and steps as many times as the adapter did;
* adapter: ``sim.backend.record_run`` over the same backend (subscriptions / attribute reads,
  world-frame conversion, velocities, gathering into a TrafficRun), without and with the
  static world;
* end to end: ``sim.run_traffic`` as a caller sees it (for SUMO: child process, network
  build with netgenerate/netconvert, demand, start-up).

The ratio adapter / bare is the adapter's overhead. Bare and adapter runs alternate
``--repeat`` times and the best of each is kept (a shared machine's noise only ever adds
time). All SUMO runs of a scenario share one child process, one simulation after the other
(libsumo allows one at a time per process).

    python benchmarks/bench_traffic.py [--seconds 20] [--repeat 3] [--scenarios ci-tiny sumo-urban ...]
"""

from __future__ import annotations

import argparse
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from harness.drive_tables import actor_truth_table, static_world_table
from harness.scenario import load_scenario, shipped_scenarios
from rvd.drive import npz_bytes
from sim import TrafficRun, run_traffic
from sim.backend import record_run


def _backend(name: str, seconds: float):
    s = load_scenario(name)
    traffic = s.traffic
    if traffic.backend == "sumo":
        from sim.sumo_backend import SumoBackend as Backend
    else:
        from sim.highway_env_backend import HighwayEnvBackend as Backend
    return s, Backend(traffic, s.ego, s.world, s.seed, seconds)


def _bare(name: str, seconds: float, steps: int) -> float:
    """Wall seconds of ``steps`` bare simulator steps (after the same start-up as the adapter's)."""
    _, backend = _backend(name, seconds)
    try:
        if backend.name == "sumo":
            import libsumo

            t0 = time.perf_counter()
            for _ in range(steps):
                libsumo.simulationStep()
        else:
            road = backend._road
            t0 = time.perf_counter()
            for _ in range(steps):
                road.act()
                road.step(backend.tick_s)
        return time.perf_counter() - t0
    finally:
        backend.close()


def _adapter(name: str, seconds: float) -> tuple[float, float, int]:
    """(wall seconds of record_run without the static world, static-world seconds, simulator steps)."""
    s, backend = _backend(name, seconds)
    try:
        world, extents = backend.static_world, []
        backend.static_world = extents.append  # built and timed on its own below, for the same extent
        t0 = time.perf_counter()
        record_run(backend, seconds, s.seed)
        wall = time.perf_counter() - t0
        t1 = time.perf_counter()
        world(extents[0])
        world_s = time.perf_counter() - t1
        steps = backend._tick + 1 if backend.name == "sumo" else round(seconds / backend.tick_s) + 1
        return wall, world_s, steps
    finally:
        backend.close()


def measure(name: str, seconds: float, repeat: int) -> tuple[float, float, float, int]:
    """(best bare seconds, best adapter seconds, static-world seconds, steps), in this process."""
    bare, adapter, world = [], [], []
    for _ in range(repeat):
        wall, world_s, steps = _adapter(name, seconds)
        adapter.append(wall)
        world.append(world_s)
        bare.append(_bare(name, seconds, steps))
    return min(bare), min(adapter), min(world), steps


def _in_child(name: str, seconds: float, repeat: int) -> tuple[float, float, float, int]:
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(measure, name, seconds, repeat).result()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per measurement")
    parser.add_argument("--repeat", type=int, default=3, help="alternating bare / adapter runs; the best counts")
    parser.add_argument("--scenarios", nargs="*", default=None, help="shipped scenario names (default: all)")
    args = parser.parse_args()
    names = args.scenarios or [p.stem for p in shipped_scenarios()]
    print(f"simulated {args.seconds:g} s per measurement, best of {args.repeat}; rates in simulated s per wall s")
    print(f"{'scenario':<14} {'backend':<11} {'bare':>8} {'adapter':>8} {'ratio':>6} {'ratio+w':>7} {'world_s':>8} "
          f"{'end2end':>8} {'actors':>6} {'MB/min':>7} {'world MB':>8}")
    for name in names:
        s = load_scenario(name)
        sumo = s.traffic.backend == "sumo"
        bare_s, step_s, world_s, _ = (_in_child if sumo else measure)(name, args.seconds, args.repeat)
        t0 = time.perf_counter()
        run = run_traffic(s.traffic, s.ego, s.world, args.seconds, s.seed)
        e2e_s = time.perf_counter() - t0
        sec = args.seconds
        actors_mb, world_mb = truth_size_mb(run)
        print(f"{name:<14} {s.traffic.backend:<11} {sec / bare_s:8.1f} {sec / step_s:8.1f} {step_s / bare_s:6.2f} "
              f"{(step_s + world_s) / bare_s:7.2f} {world_s:8.2f} {sec / e2e_s:8.1f} {len(run.actor_ids):6d} "
              f"{actors_mb * 60.0 / sec:7.2f} {world_mb:8.2f}")
    print("adapter: record_run's stepping (without the static world); ratio = adapter / bare wall time;")
    print("ratio+w: the same with the static world build (world_s seconds, once per run) included;")
    print("MB/min: truth/actors.npz per simulated minute (every actor at every tick); world MB: truth/static_world.npz")


def truth_size_mb(run: TrafficRun) -> tuple[float, float]:
    """Bytes of the drive's new truth for ``run``, MB: the actor table and the static world table."""
    actors = npz_bytes(actor_truth_table(run).arrays())
    world = npz_bytes(static_world_table(run.static_world, np.zeros(len(run.static_world.object_kinds))).arrays())
    return len(actors) / 1e6, len(world) / 1e6


if __name__ == "__main__":
    main()
