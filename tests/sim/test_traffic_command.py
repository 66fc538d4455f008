"""``rvd traffic``, and every shipped scenario running a few seconds on its backend."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from traffic_helpers import run_scenario

from harness.scenario import load_scenario, shipped_scenarios
from rvd.cli import main
from sim.static_world import on_road


@pytest.mark.parametrize("path", shipped_scenarios(), ids=lambda p: p.stem)
def test_every_shipped_scenario_runs_on_its_backend(path: Path) -> None:
    s = load_scenario(path)
    run = run_scenario(s.name, 3.0)
    assert run.backend == s.traffic.backend
    assert run.times_ns[-1] == 3_000_000_000 and run.tick_ns == round(s.traffic.tick_s * 1e9)
    assert run.present.sum(axis=1).min() > 0  # there is traffic all along
    assert np.isfinite(run.pose[run.present]).all()
    assert on_road(run.static_world, run.ego_pose[:, :2]).all()
    assert len(run.static_world.object_kinds) > 0 and run.static_world.lane_markings


def test_rvd_traffic_prints_a_summary(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["traffic", "ci-tiny", "--seconds", "2", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "scenario ci-tiny (highway-env), seed 3, 2 s" in out
    assert "actors: 25 (car" in out
    assert "ego: " in out and "mean speed" in out
    assert "simulated s per wall s" in out


def test_rvd_traffic_scenario_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["traffic", "ci-tiny", "--seconds", "0"]) == 2
    assert "--seconds" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\ndescription = "x"\nseed = 1\nduration_s = 1.0\n[traffic]\nbackend = "sumo"\n'
                   '[traffic.sumo]\nnetwork = "file"\nnet_file = "bad.net.xml"\n')
    (tmp_path / "bad.net.xml").write_text("not xml at all")
    assert main(["traffic", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith(f"rvd traffic: error: {bad}: traffic: sumo:")
