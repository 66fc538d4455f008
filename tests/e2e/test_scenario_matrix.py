"""The smoke matrix: every shipped scenario (found in scenarios/, so a new file is picked up with no edit
here), on its backend, through ``rvd traffic`` for a few simulated seconds on three seeds (the traffic is what
a seed changes) and ``rvd simulate`` on one (the sensors and the recorder on that traffic; CI time: a
simulate costs 2-20 s, mostly the network's build and the first render). What it guards against is a
shipped scenario or backend that only loads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from harness.scenario import load_scenario, shipped_scenarios
from rvd.cli import main
from rvd.drive import open_drive

SCENARIOS = [p.stem for p in shipped_scenarios()]
SEEDS = (1, 2, 3)
SIMULATE_SEEDS = (2,)


def test_the_matrix_covers_every_shipped_scenario_and_every_backend() -> None:
    assert len(SCENARIOS) >= 5
    assert {load_scenario(name).traffic.backend for name in SCENARIOS} == {"sumo", "highway-env", "placed"}


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", SCENARIOS)
def test_rvd_traffic_runs(name: str, seed: int, capsys: pytest.CaptureFixture) -> None:
    assert main(["traffic", name, "--seconds", "3", "--seed", str(seed)]) == 0
    out = capsys.readouterr().out
    assert f"seed {seed}" in out and "simulated s per wall s" in out
    assert "ego: " in out and " m in 3.0 s" in out


@pytest.mark.parametrize("seed", SIMULATE_SEEDS)
@pytest.mark.parametrize("name", SCENARIOS)
def test_rvd_simulate_runs(name: str, seed: int, tmp_path: Path) -> None:
    out = tmp_path / f"{name}-{seed}"
    assert main(["simulate", name, "--out", str(out), "--seconds", "2", "--seed", str(seed),
                 "--render-frames", "selected", "--quiet"]) == 0
    drive = open_drive(out)
    assert drive.meta["seed"] == seed and drive.meta["scenario"]["name"] == name
    assert drive.radar_scans().n_scans == 40
    rendered = drive.rendered_frames("camera_a")
    assert rendered.size >= 1
    img = drive.frame("camera_a", int(rendered[0]))
    assert img.std() > 5  # a picture, not a blank
    actors = drive.truth_actors()
    assert actors.t_ns.size == 21 and np.all(np.isfinite(actors.pose))
