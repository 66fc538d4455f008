"""The renderer's draw order, and so its pixels, depend on the scene alone, not on the order of the
Python sets pyrender keeps its nodes in (which follows memory addresses, so it changed from run to run:
a recorded drive's pixels where the ground and a roadside tile meet differed by a few DN)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pyrender
import pytest

from harness.camera_stage import PyrenderCameras
from sensors.render.config import CameraSettings
from sensors.rig import RigConfig, build_rig


def _set_order(monkeypatch: pytest.MonkeyPatch, reverse: bool) -> None:
    """``Scene.mesh_nodes`` in a fixed order (by id, or its reverse): two orders a set may have."""
    monkeypatch.setattr(pyrender.Scene, "mesh_nodes",
                        property(lambda s: sorted(s._mesh_nodes, key=id, reverse=reverse)))


def _frames(monkeypatch: pytest.MonkeyPatch, rig: Any, run: Any, times_ns: list[int]
            ) -> tuple[list[list[int]], list[dict[str, np.ndarray]]]:
    """Per set order: the draw order (node ids) of each frame's last render, and every camera's RGB."""
    orders, images = [], []
    stage = PyrenderCameras(rig, run, CameraSettings(), run.seed)
    try:
        renderer = stage._renderer
        for reverse in (False, True):
            _set_order(monkeypatch, reverse)
            for t in times_ns:
                shots = stage.render(run.state_at(t))
                images.append({n: s.rgb.copy() for n, s in shots.items()})
                inner = renderer._renderer._renderer
                orders.append([id(n) for n in inner._sorted_mesh_nodes(renderer._scene)])
    finally:
        monkeypatch.undo()
        stage.close()
    half = len(times_ns)
    return [orders[:half], orders[half:]], [images[:half], images[half:]]


def test_draw_order_does_not_follow_the_node_sets_order(monkeypatch: pytest.MonkeyPatch) -> None:
    """Ground and roadside tiles all sit at the origin (equal distance): their order must still be fixed."""
    from test_render_reuse import FRAMES_NS, RUN_X  # the synthetic drive with roadside objects

    (fwd, rev), (img_fwd, img_rev) = _frames(monkeypatch, build_rig(RigConfig(scale=0.25)), RUN_X, list(FRAMES_NS))
    assert fwd == rev
    for a, b in zip(img_fwd, img_rev, strict=True):
        for name in a:
            assert a[name].tobytes() == b[name].tobytes(), name


@pytest.mark.slow
def test_sumo_highway_frames_do_not_follow_the_node_sets_order(monkeypatch: pytest.MonkeyPatch) -> None:
    """camera_b frames 17 and 32 of sumo-highway seed 21 showed the tie (a pixel 3-4 DN off before the blur)."""
    import sim
    from harness.scenario import load_scenario
    from sensors.clocks import sensor_timestamps_ns

    sc = load_scenario("sumo-highway").with_overrides(seconds=1.2, seed=21)
    run = sim.run_traffic(sc.traffic, sc.ego, sc.world, sc.duration_s, sc.seed, horizon_s=sc.horizon_s)
    t = sensor_timestamps_ns(sc.clocks, run.duration_ns, sc.seed)["camera"]
    _, (img_fwd, img_rev) = _frames(monkeypatch, build_rig(sc.rig), run, [int(t[17]), int(t[32])])
    for a, b in zip(img_fwd, img_rev, strict=True):
        assert a["camera_b"].tobytes() == b["camera_b"].tobytes()
