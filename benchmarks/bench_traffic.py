"""Traffic throughput: simulated seconds per wall second, per backend and shipped scenario.

For each scenario, at the scenario's tick, three numbers:

* bare: the backend stepping the same scenario (same network, demand, seed) without the
  adapter: ``libsumo.simulationStep()`` alone, or highway-env's ``road.act(); road.step(dt)``;
* adapter: ``sim.backend.record_run`` over the same backend (subscriptions / attribute reads,
  world-frame conversion, gathering into a TrafficRun, the static world);
* end to end: ``sim.run_traffic`` as a caller sees it (for SUMO: child process, network
  build with netgenerate/netconvert, demand, start-up).

The ratio adapter / bare is the adapter's overhead. Each SUMO measurement runs in its own
child process (libsumo allows one simulation per process).

    python benchmarks/bench_traffic.py [--seconds 20] [--scenarios ci-tiny sumo-urban ...]
"""

from __future__ import annotations

import argparse
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor

from sensors.scenario import load_scenario, shipped_scenarios
from sim import run_traffic
from sim.backend import record_run


def _backend(name: str, seconds: float):
    s = load_scenario(name)
    traffic = s.traffic
    if traffic.backend == "sumo":
        from sim.sumo_backend import SumoBackend as Backend
    else:
        from sim.highway_env_backend import HighwayEnvBackend as Backend
    return s, Backend(traffic, s.ego, s.world, s.seed, seconds)


def measure(name: str, seconds: float, mode: str) -> tuple[float, float]:
    """(wall seconds of the measured part, static-world seconds) for one mode, in this process."""
    s, backend = _backend(name, seconds)
    n_ticks = round(seconds / backend.tick_s) + 1
    try:
        if mode == "bare":
            if backend.name == "sumo":
                import libsumo

                t0 = time.perf_counter()
                for _ in range(n_ticks):
                    libsumo.simulationStep()
            else:
                road = backend._road
                t0 = time.perf_counter()
                for _ in range(n_ticks):
                    road.act()
                    road.step(backend.tick_s)
            return time.perf_counter() - t0, 0.0
        t0 = time.perf_counter()
        run = record_run(backend, seconds, s.seed)
        wall = time.perf_counter() - t0
        t1 = time.perf_counter()
        backend.static_world(run.static_world.bounds_m)
        return wall, time.perf_counter() - t1
    finally:
        backend.close()


def _in_child(name: str, seconds: float, mode: str) -> tuple[float, float]:
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(measure, name, seconds, mode).result()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per measurement")
    parser.add_argument("--scenarios", nargs="*", default=None, help="shipped scenario names (default: all)")
    args = parser.parse_args()
    names = args.scenarios or [p.stem for p in shipped_scenarios()]
    print(f"simulated {args.seconds:g} s per measurement; rates in simulated s per wall s")
    print(f"{'scenario':<14} {'backend':<11} {'bare':>8} {'adapter':>8} {'ratio':>6} {'ratio+w':>7} {'world_s':>8} "
          f"{'end2end':>8}  actors")
    for name in names:
        s = load_scenario(name)
        sumo = s.traffic.backend == "sumo"
        bare_s, _ = _in_child(name, args.seconds, "bare") if sumo else measure(name, args.seconds, "bare")
        ad_s, world_s = _in_child(name, args.seconds, "adapter") if sumo else measure(name, args.seconds, "adapter")
        t0 = time.perf_counter()
        run = run_traffic(s.traffic, s.ego, s.world, args.seconds, s.seed)
        e2e_s = time.perf_counter() - t0
        sec = args.seconds
        step_s = ad_s - world_s
        print(f"{name:<14} {s.traffic.backend:<11} {sec / bare_s:8.1f} {sec / step_s:8.1f} {step_s / bare_s:6.2f} "
              f"{ad_s / bare_s:7.2f} {world_s:8.2f} {sec / e2e_s:8.1f}  {len(run.actor_ids)}")
    print("adapter: record_run's stepping (without the static world); ratio = adapter / bare wall time;")
    print("ratio+w: the same with the static world build (world_s seconds, once per run) included")


if __name__ == "__main__":
    main()
