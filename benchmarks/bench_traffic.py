"""Traffic throughput: simulated seconds per wall second, per backend and shipped scenario.

For each scenario, at the scenario's tick, these numbers:

* bare: the backend stepping the same scenario (same network, demand, seed) and nothing else:
  ``libsumo.simulationStep()`` alone, or highway-env's ``road.act(); road.step(dt)``. For SUMO
  the bare run is started by the same :class:`~sim.sumo_backend.SumoBackend` constructor, so it
  runs the very command line (``SumoBackend.command``: sublane model, options, routes file) the
  adapter runs, and steps as many times as the adapter did (the insertion steps before t = 0
  and the look-ahead tick included). Nothing is read from the simulator, so this is the
  simulation's own cost, the floor no adapter can go below;
* read: the bare stepping plus reading, every tick, what the adapter needs from the simulator
  and nothing more, the cheapest way the adapter knows: for SUMO every vehicle's and person's
  id, position and angle (people also their speed) through libsumo's getters, one C-level pass
  per variable; for highway-env every vehicle's position and heading; the placed backend
  (stress scenarios) is closed form, so its bare and read runs are its own ``step()`` calls. read / bare is what the
  simulator charges for answering (on a town with ~120 pedestrians, ~25 %), adapter / read the
  adapter's own work on top (conversions, velocities, gathering into a TrafficRun);
* adapter: ``sim.backend.record_run`` over the same backend, without and with the static world;
* end to end: ``sim.run_traffic`` as a caller sees it (for SUMO: child process, network
  build with netgenerate/netconvert, demand, start-up).

The ratio adapter / bare is the adapter's overhead (the issue's target: 1.2). Bare, read and
adapter runs alternate ``--repeat`` times and the best of each is kept (a shared machine's noise
only ever adds time). ``--clock cpu`` times with the process's CPU time instead of the wall
clock: on a machine shared with other jobs it is much steadier (SUMO runs single-threaded in
this process). All SUMO runs of a scenario share one child process, one simulation after the
other (libsumo allows one at a time per process).

    python benchmarks/bench_traffic.py [--seconds 20] [--repeat 3] [--clock wall|cpu] [--scenarios ci-tiny ...]
"""

from __future__ import annotations

import argparse
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from itertools import chain

import numpy as np

from harness.drive_tables import actor_truth_table, static_world_table
from harness.scenario import load_scenario, shipped_scenarios
from rvd.drive import npz_bytes
from sim import TrafficRun, run_traffic
from sim.backend import record_run
from sim.run import backend_class


def _backend(name: str, seconds: float):
    s = load_scenario(name)
    return s, backend_class(s.traffic.backend)(s.traffic, s.ego, s.world, s.seed, seconds)


#: The clocks runs are timed with (``--clock``): the wall clock or this process's CPU time.
_CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def _bare(name: str, seconds: float, steps: int, read: bool = False, clock: str = "wall") -> float:
    """Seconds of ``steps`` bare simulator steps (after the same start-up as the adapter's); with
    ``read``, each followed by reading what the adapter needs (see the module docstring)."""
    now = _CLOCKS[clock]
    _, backend = _backend(name, seconds)
    try:
        if backend.name == "sumo":
            # SUMO's packages load only where SUMO runs (an optional backend).
            import libsumo

            get, step = backend._get, libsumo.simulationStep
            t0 = now()
            for _ in range(steps):
                step()
                if read:
                    vids, pids = get.vehicle_ids(), get.person_ids()
                    xy = [*chain.from_iterable(map(get.vehicle_position, vids)),
                          *chain.from_iterable(map(get.person_position, pids))]
                    angle = [*map(get.vehicle_angle, vids), *map(get.person_angle, pids)]
                    speed = [*map(get.person_speed, pids)]
                    del xy, angle, speed
        elif backend.name == "placed":  # closed form: its own step is the simulator, read included
            t0 = now()
            for _ in range(steps):
                backend.step()
        else:
            road = backend._road
            t0 = now()
            for _ in range(steps):
                road.act()
                road.step(backend.tick_s)
                if read:
                    backend._snapshot()
        return now() - t0
    finally:
        backend.close()


def _adapter(name: str, seconds: float, clock: str = "wall") -> tuple[float, float, int]:
    """(seconds of record_run without the static world, static-world seconds, simulator steps)."""
    now = _CLOCKS[clock]
    s, backend = _backend(name, seconds)
    try:
        world, extents = backend.static_world, []
        backend.static_world = extents.append  # built and timed on its own below, for the same extent
        t0 = now()
        record_run(backend, seconds, s.seed)
        wall = now() - t0
        t1 = now()
        world(extents[0])
        world_s = now() - t1
        steps = backend._tick + 1 if backend.name == "sumo" else round(seconds / backend.tick_s) + 1
        return wall, world_s, steps
    finally:
        backend.close()


def measure(name: str, seconds: float, repeat: int, clock: str = "wall") -> tuple[float, float, float, float, int]:
    """(best bare seconds, best read seconds, best adapter seconds, static-world seconds, steps),
    in this process."""
    bare, read, adapter, world = [], [], [], []
    for _ in range(repeat):
        wall, world_s, steps = _adapter(name, seconds, clock)
        adapter.append(wall)
        world.append(world_s)
        bare.append(_bare(name, seconds, steps, clock=clock))
        read.append(_bare(name, seconds, steps, read=True, clock=clock))
    return min(bare), min(read), min(adapter), min(world), steps


def _in_child(name: str, seconds: float, repeat: int, clock: str) -> tuple[float, float, float, float, int]:
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(measure, name, seconds, repeat, clock).result()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per measurement")
    parser.add_argument("--repeat", type=int, default=3, help="alternating bare / read / adapter runs; the best counts")
    parser.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                        help="time with the wall clock or with the process's CPU time (steadier on a shared machine)")
    parser.add_argument("--scenarios", nargs="*", default=None, help="shipped scenario names (default: all)")
    args = parser.parse_args()
    names = args.scenarios or [p.stem for p in shipped_scenarios()]
    print(f"simulated {args.seconds:g} s per measurement, best of {args.repeat}, {args.clock} clock; "
          "rates in simulated s per second")
    print(f"{'scenario':<14} {'backend':<11} {'bare':>8} {'read':>8} {'adapter':>8} {'ratio':>6} {'/read':>6} "
          f"{'ratio+w':>7} {'world_s':>8} {'end2end':>8} {'actors':>6} {'MB/min':>7} {'world MB':>8}")
    for name in names:
        s = load_scenario(name)
        sumo = s.traffic.backend == "sumo"
        bare_s, read_s, step_s, world_s, _ = (_in_child if sumo else measure)(name, args.seconds, args.repeat,
                                                                               args.clock)
        t0 = time.perf_counter()
        run = run_traffic(s.traffic, s.ego, s.world, args.seconds, s.seed)
        e2e_s = time.perf_counter() - t0
        sec = args.seconds
        actors_mb, world_mb = truth_size_mb(run)
        print(f"{name:<14} {s.traffic.backend:<11} {sec / bare_s:8.1f} {sec / read_s:8.1f} {sec / step_s:8.1f} "
              f"{step_s / bare_s:6.2f} {step_s / read_s:6.2f} {(step_s + world_s) / bare_s:7.2f} {world_s:8.2f} "
              f"{sec / e2e_s:8.1f} {len(run.actor_ids):6d} {actors_mb * 60.0 / sec:7.2f} {world_mb:8.2f}")
    print("bare: the simulator stepping alone; read: the same plus reading every actor's pose the cheapest way;")
    print("adapter: record_run's stepping (without the static world); ratio = adapter / bare, /read = adapter / read;")
    print("ratio+w: the same with the static world build (world_s seconds, once per run) included;")
    print("end2end: run_traffic on the wall clock;")
    print("MB/min: truth/actors.npz per simulated minute (every actor at every tick); world MB: truth/static_world.npz")


def truth_size_mb(run: TrafficRun) -> tuple[float, float]:
    """Bytes of the drive's new truth for ``run``, MB: the actor table and the static world table."""
    actors = npz_bytes(actor_truth_table(run).arrays())
    world = npz_bytes(static_world_table(run.static_world, np.zeros(len(run.static_world.object_kinds))).arrays())
    return len(actors) / 1e6, len(world) / 1e6


if __name__ == "__main__":
    main()
