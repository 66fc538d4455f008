"""Scenario files: every shipped one loads; each kind of error is one line naming file and key."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from harness.scenario import Scenario, load_scenario, scenarios_dir, shipped_scenarios
from rvd.cli import main
from rvd.errors import ConfigError, UserError

SHIPPED = shipped_scenarios()


def test_the_shipped_set_covers_the_issue() -> None:
    by_name = {p.stem: load_scenario(p) for p in SHIPPED}
    assert {"ci-tiny", "highway-env", "sumo-highway", "sumo-suburban", "sumo-urban"} <= set(by_name)
    assert by_name["highway-env"].traffic.backend == "highway-env"
    kinds = {s.traffic.sumo.network for s in by_name.values() if s.traffic.backend == "sumo"}
    assert {"highway", "suburban", "urban"} <= kinds
    urban = by_name["sumo-urban"].traffic.sumo
    assert urban.pedestrians_per_hour > 0 and urban.bicycles_per_hour > 0 and urban.traffic_lights


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_scenario_loads(path: Path) -> None:
    scenario = load_scenario(path)
    assert isinstance(scenario, Scenario)
    assert scenario.name == path.stem  # the file is named after the scenario
    assert scenario.source == str(path)
    # The as-run dict round-trips through the loader.
    assert load_scenario(path) == scenario


def test_load_by_name() -> None:
    assert load_scenario("ci-tiny").source == str(scenarios_dir() / "ci-tiny.toml")
    with pytest.raises(ConfigError, match=r"no-such: -: no such file, nor a shipped scenario"):
        load_scenario("no-such")


BASE = """
name = "t"
description = "test"
seed = 1
duration_s = 5.0
[traffic]
backend = "highway-env"
"""


@pytest.mark.parametrize(("text", "key", "reason"), [
    (BASE + "colour = 'red'\n", "traffic.colour", "unknown key"),
    (BASE.replace('seed = 1', 'seed = "one"'), "seed", "expected an integer, got str 'one'"),
    (BASE.replace("duration_s = 5.0", "duration_s = -5.0"), "duration_s", "must be >= 0.1, got -5.0"),
    (BASE.replace('seed = 1\n', ''), "seed", "required key is missing"),
    (BASE.replace('"highway-env"', '"carla"'), "traffic.backend", "must be one of 'sumo', 'highway-env'"),
    (BASE + "[rig]\nscale = 0.3\n", "rig.scale", "non-integer"),
    (BASE + "[ego]\ntarget_speed_mps = 99.0\n", "ego.target_speed_mps", "must be <= 60.0"),
    (BASE + "[traffic.highway_env]\nlanes_count = 0\n", "traffic.highway_env.lanes_count", "must be >= 1"),
    (BASE + "[traffic.class_mix]\ncar = -1.0\n", "traffic.class_mix.car", "must be >= 0.0"),
    (BASE.replace('[traffic]', 'x = [1,\n[traffic]'), "-", "not valid TOML"),
])
def test_bad_scenario_message(tmp_path: Path, text: str, key: str, reason: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}: "), message
    assert reason in message
    assert "\n" not in message


def test_sumo_table_with_highway_backend_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(BASE + "[traffic.sumo]\nlanes = 3\n")
    with pytest.raises(ConfigError, match=r"traffic.sumo: given, but backend is \"highway-env\""):
        load_scenario(path)


def test_missing_net_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "net.toml"
    sumo = '[traffic.sumo]\nnetwork = "file"\nnet_file = "x.net.xml"\n'
    path.write_text(BASE.replace('"highway-env"', '"sumo"') + sumo)
    with pytest.raises(ConfigError, match=r"traffic.sumo.net_file: file not found"):
        load_scenario(path)


def test_overrides_are_validated() -> None:
    s = load_scenario("ci-tiny")
    assert s.with_overrides(seconds=3, seed=5).duration_s == 3.0
    with pytest.raises(UserError, match=r"--seconds: must be >= 0.1, got 0.0"):
        s.with_overrides(seconds=0)


def test_the_world_horizon_is_the_files_duration_and_seconds_leave_it(tmp_path: Path) -> None:
    s = load_scenario("ci-tiny")
    assert s.world_horizon_s == s.duration_s == 20.0
    short, longer = s.with_overrides(seconds=5), s.with_overrides(seconds=40)
    assert short.horizon_s == 20.0 and short.to_dict()["world_horizon_s"] == 20.0
    assert longer.horizon_s == 40.0  # longer than the horizon: the world grows with it
    path = tmp_path / "h.toml"
    path.write_text(BASE.replace("duration_s = 5.0", "duration_s = 5.0\nworld_horizon_s = 120.0"))
    assert load_scenario(path).horizon_s == 120.0
    path.write_text(BASE.replace("duration_s = 5.0", "duration_s = 5.0\nworld_horizon_s = 0.0"))
    with pytest.raises(ConfigError, match=r"world_horizon_s: must be >= 0.1, got 0.0"):
        load_scenario(path)


def test_cli_lists_and_checks(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == len(SHIPPED)
    assert lines[0].split()[:2] == ["ci-tiny", "highway-env"]
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE + "colour = 1\n")
    assert main(["scenarios", "--check", str(SHIPPED[0]), str(bad)]) == 2
    captured = capsys.readouterr()
    assert f"ok  {SHIPPED[0]}" in captured.out
    assert captured.err.strip() == f"rvd scenarios: error: {bad}: traffic.colour: unknown key (allowed: " \
        "backend, class_mix, highway_env, placed, sumo, tick_s)"


def test_console_command_exits_2_without_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    proc = subprocess.run([sys.executable, "-m", "rvd.cli", "scenarios", "--check", str(bad)],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_a_folder_named_like_a_shipped_scenario_does_not_shadow_it(tmp_path, monkeypatch):
    """``rvd simulate sumo-highway --out sumo-highway`` leaves a folder of that name; the name still means the
    shipped scenario."""
    (tmp_path / "ci-tiny").mkdir()
    monkeypatch.chdir(tmp_path)
    assert load_scenario("ci-tiny").name == "ci-tiny"
