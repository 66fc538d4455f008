"""Run a scenario's traffic on its backend: :func:`run_traffic`.

highway-env runs in this process. SUMO runs in a fresh child process ('spawn' context):
libsumo allows one simulation per process, and a child keeps each run's libsumo state,
temporary network files and crashes to itself; the :class:`~sim.state.TrafficRun` comes
back pickled. A child that dies without an answer is reported as a one-line
:class:`~sim.errors.TrafficError`.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from sim.backend import record_run
from sim.config import EgoConfig, TrafficConfig, WorldConfig
from sim.errors import TrafficError
from sim.placed_backend import PlacedBackend
from sim.state import TrafficRun


def backend_class(name: str) -> type:
    """The backend class of ``TrafficConfig.backend`` ``name``; its simulator loads only now."""
    if name == "highway-env":
        from sim.highway_env_backend import HighwayEnvBackend
        return HighwayEnvBackend
    if name == "placed":
        return PlacedBackend  # closed-form, nothing heavy to load
    if name == "sumo":
        from sim.sumo_backend import SumoBackend
        return SumoBackend
    # TrafficConfig's Literal and the loader stop this earlier
    raise TrafficError(f"traffic.backend: unknown backend {name!r}")  # pragma: no cover


def _run_here(traffic: TrafficConfig, ego: EgoConfig, world: WorldConfig, duration_s: float,
              seed: int, horizon_s: float) -> TrafficRun:
    """Run in this process (for SUMO: only in a process that runs nothing else)."""
    Backend = backend_class(traffic.backend)
    backend = Backend(traffic, ego, world, seed, horizon_s)
    try:
        return record_run(backend, duration_s, seed)
    finally:
        backend.close()


def run_traffic(traffic: TrafficConfig, ego: EgoConfig, world: WorldConfig, duration_s: float,
                seed: int, *, horizon_s: float | None = None) -> TrafficRun:
    """The traffic of a scenario for ``duration_s`` seconds with ``seed``.

    The world (network, demand, the ego's route, the static world) is built for
    ``max(duration_s, horizon_s)`` seconds (``horizon_s`` None: ``duration_s``), and nothing in it
    depends on ``duration_s`` itself: two runs with the same horizon and seed agree tick for tick
    on their common prefix, and have the same static world.

    Returns a :class:`TrafficRun` with round(duration_s / tick_s) + 1 ticks (t = 0 first).
    Same arguments give identical arrays. Raises :class:`TrafficError` (one line) when the
    backend cannot start or run.
    """
    if duration_s <= 0:
        raise TrafficError(f"duration_s: must be > 0, got {duration_s}")
    horizon = max(float(duration_s), float(horizon_s if horizon_s is not None else duration_s))
    if traffic.backend != "sumo":
        return _run_here(traffic, ego, world, duration_s, seed, horizon)
    context = multiprocessing.get_context("spawn")
    try:
        with ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
            return pool.submit(_run_here, traffic, ego, world, duration_s, seed, horizon).result()
    except BrokenProcessPool:
        raise TrafficError("sumo: the SUMO process died without an answer (see its output above)") from None
