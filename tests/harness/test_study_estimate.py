"""``rvd run``'s expected duration: the speeds it keeps, the estimate it prints, the training steps it times."""

from __future__ import annotations

import dataclasses
import json
import math

import torch

from harness.study_estimate import SpeedRecord, estimate_study, iterations_done, stage_key
from rvd.training.config import load_train_config
from rvd.training.step_timing import seconds_per_iteration

TITLES = {"none": "RGB only", "concat": "concat"}


def _configs(iterations=300):
    return {f: load_train_config("cpu", fusion=f, iterations=iterations) for f in ("none", "concat")}


def test_a_speed_is_kept_per_machine_and_read_back(tmp_path):
    path = tmp_path / "cache" / "speeds.json"
    record = SpeedRecord.load(path, machine="m1")
    assert record.speeds == {}
    record.put("simulate/ci-tiny", 0.8, "second of driving")
    record.put("label/ci-tiny", float("nan"), "second of driving")  # never a speed: not kept
    assert SpeedRecord.load(path, machine="m1").speeds == {"simulate/ci-tiny": 0.8}
    assert SpeedRecord.load(path, machine="another").speeds == {}
    data = json.loads(path.read_text())  # strict JSON, one entry per machine
    assert data["machines"]["m1"]["simulate/ci-tiny"]["unit"] == "second of driving"


def test_an_unreadable_record_is_empty_and_is_replaced(tmp_path):
    path = tmp_path / "speeds.json"
    path.write_text("{not json")
    record = SpeedRecord.load(path, machine="m")
    assert record.speeds == {}
    record.put("report/ci-tiny", 12.0, "run")
    assert SpeedRecord.load(path, machine="m").speeds == {"report/ci-tiny": 12.0}


def test_a_first_run_times_training_now_and_says_what_it_does_not_know(tmp_path):
    record = SpeedRecord.load(tmp_path / "speeds.json", machine="m")
    timed = []

    def calibrate(config):
        timed.append(config.model.fusion)
        return 1.5

    est = estimate_study("ci-tiny", 250.0, "cpu", _configs(), tmp_path / "out", record, drive_done=False,
                         dataset_done=False, titles=TITLES, calibrate=calibrate)
    assert timed == ["none", "concat"]
    train = [s for s in est.stages if s.name.startswith("train")]
    assert [s.seconds for s in train] == [450.0, 450.0]
    assert "300 iterations x 1.50 s, two training steps timed now" in train[0].basis
    assert not est.complete and est.known_seconds == 900.0
    lines = est.lines()
    assert lines[0].startswith("expected duration: at least 15.0 min")
    assert any(line.strip() == "simulate: ? (not yet measured on this machine)" for line in lines)


def test_an_estimate_from_an_earlier_run_is_its_speeds_times_the_work_left(tmp_path):
    record = SpeedRecord.load(tmp_path / "speeds.json", machine="m")
    for key, speed in (("simulate/ci-tiny", 0.8), ("label/ci-tiny", 0.05), ("evaluate/ci-tiny", 0.1),
                       ("report/ci-tiny", 20.0), (stage_key("train", config="cpu", fusion="none"), 1.0),
                       (stage_key("train", config="cpu", fusion="concat"), 2.0)):
        record.put(key, speed, "unit")
    out = tmp_path / "out"
    log = out / "runs" / "concat.partial" / "log.jsonl"  # concat was interrupted at iteration 100
    log.parent.mkdir(parents=True)
    log.write_text("".join(json.dumps({"iteration": i, "loss": 1.0}) + "\n" for i in (10, 50, 100)))
    assert iterations_done(out / "runs" / "concat") == 100 and iterations_done(out / "runs" / "none") == 0

    def calibrate(config):
        raise AssertionError("nothing is timed when every speed is known")

    est = estimate_study("ci-tiny", 250.0, "cpu", _configs(), out, SpeedRecord.load(record.path, "m"),
                         drive_done=True, dataset_done=False, titles=TITLES, calibrate=calibrate)
    seconds = {s.name: s.seconds for s in est.stages}
    assert seconds == {"simulate": 0.0, "label": 0.05 * 250, "train RGB only": 300 * 1.0,
                       "evaluate RGB only": 0.1 * 250, "train concat": 200 * 2.0, "evaluate concat": 0.1 * 250,
                       "report": 20.0}
    assert est.complete
    assert math.isclose(est.known_seconds, sum(seconds.values()))
    assert est.lines()[0] == f"expected duration: {sum(seconds.values()) / 60:.1f} min"


def test_a_training_step_is_timed_on_this_machine_and_leaves_the_random_state(tmp_path):
    config = load_train_config("cpu", fusion="concat", iterations=1)
    small = dataclasses.replace(config, batch_size=2,
                                model=dataclasses.replace(config.model, input_width_px=128, input_height_px=64))
    torch.manual_seed(123)
    state = torch.random.get_rng_state()
    seconds = seconds_per_iteration(small)
    assert torch.equal(torch.random.get_rng_state(), state)
    assert 0.0 < seconds < 30.0


def test_the_main_jobs_default_drive_gives_a_test_split_of_over_a_hundred_frames():
    """The frames labelling keeps follow from the clocks alone (rvd.frame_selection), without simulating."""
    from harness.commands.run import DEFAULT_SCENARIO
    from harness.recording import frames_to_render
    from harness.scenario import load_scenario
    from rvd.labelling.splits import split_sizes
    from sensors.clocks import sensor_timestamps_ns

    scenario = load_scenario(DEFAULT_SCENARIO)
    t = sensor_timestamps_ns(scenario.clocks, round(scenario.duration_s * 1e9), scenario.seed)
    sizes = split_sizes(len(frames_to_render(t["camera"], t["radar"], scenario.recording)))
    assert sizes["test"] >= 100 and sizes["train"] >= 400
    # the same road, traffic and rig as the CI scenario, only longer: the CI figures speak for it
    tiny = load_scenario("ci-tiny").to_dict()
    study = scenario.to_dict()
    assert {k for k in tiny if tiny[k] != study[k]} == {"name", "description", "duration_s", "world_horizon_s"}
