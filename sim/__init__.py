"""sim: traffic for the harness (SUMO through libsumo, or highway-env), behind one interface.

The one entry point is :func:`run_traffic`; it returns a :class:`~sim.state.TrafficRun`
(every tick of the run as arrays, with its :class:`~sim.state.StaticWorld`). SUMO runs in a
child process of its own (libsumo allows one simulation per process), so runs in tests and
parallel generation never collide. Failures raise :class:`~sim.errors.TrafficError` with one
line. See docs/traffic.md.

``sim`` imports none of the other packages (docs/architecture.md, "The packages and the arrows"); the backends'
heavy imports (libsumo, highway-env) happen only when a run starts.
"""

from __future__ import annotations

from sim.config import EgoConfig, TrafficConfig, WorldConfig
from sim.errors import TrafficError
from sim.run import run_traffic
from sim.state import StaticWorld, TrafficRun, WorldState

__all__ = ["EgoConfig", "StaticWorld", "TrafficConfig", "TrafficError", "TrafficRun", "WorldConfig",
           "WorldState", "run_traffic"]
