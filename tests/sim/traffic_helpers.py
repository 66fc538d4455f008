"""Shared helpers for the traffic tests: runs of shipped scenarios, made once per session."""

from __future__ import annotations

import numpy as np

from harness.scenario import load_scenario
from sim import TrafficRun, run_traffic

_CACHE: dict[tuple[str, float, int | None], TrafficRun] = {}


def run_scenario(name: str, seconds: float, seed: int | None = None) -> TrafficRun:
    """The traffic of a shipped scenario for ``seconds`` (cached per session)."""
    key = (name, seconds, seed)
    if key not in _CACHE:
        s = load_scenario(name)
        _CACHE[key] = run_traffic(s.traffic, s.ego, s.world, seconds,
                                  s.seed if seed is None else seed)
    return _CACHE[key]


def assert_runs_equal(a: TrafficRun, b: TrafficRun) -> None:
    for name in ("times_ns", "actor_ids", "classes", "size_m", "present", "pose", "velocity_mps",
                 "yaw_rate_rad_s", "ego_pose", "ego_velocity_mps", "ego_yaw_rate_rad_s", "tangent_mps",
                 "ego_tangent_mps"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        assert np.array_equal(x, y), name
    wa, wb = a.static_world, b.static_world
    assert np.array_equal(wa.object_kinds, wb.object_kinds)
    assert np.array_equal(wa.object_pose, wb.object_pose)
    assert len(wa.road_polygons) == len(wb.road_polygons)
