"""`rvd generate` hands the engine its drives longest first (harness.generation.longest_first): a long drive
given last would run alone at the end while the other workers idle."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from harness import generation
from harness.generation import expected_work, generate, longest_first
from harness.generation_spec import load_spec
from rvd.engine import Outcome

SPEC = """
seconds = 2.0
[[drives]]
scenario = "ci-tiny"
name = "short"
seeds = "1-3"
[[drives]]
scenario = "ci-tiny"
name = "long"
seeds = [7, 8]
seconds = 8.0
[[drives]]
scenario = "ci-tiny"
name = "every"
seeds = [9]
seconds = 8.0
[drives.overrides]
"recording.render_frames" = "all"
[[drives]]
scenario = "ci-tiny"
name = "stereo"
seeds = [4]
[drives.overrides]
"rig.stereo" = true
"""


def _plan(tmp_path: Path):
    path = tmp_path / "spec.toml"
    path.write_text(SPEC)
    return load_spec(path)


def test_expected_work_grows_with_seconds_cameras_and_rendered_frames(tmp_path):
    units = {u.name: u for u in _plan(tmp_path).units}
    work = {name: expected_work(u.scenario) for name, u in units.items()}
    assert units["long-s7"].scenario.recording.render_frames == "selected"  # ci-tiny's own
    assert work["long-s7"] == 4 * work["short-s1"]  # 8 s against 2 s of the same rig
    assert work["stereo-s4"] == 1.5 * work["short-s1"]  # three cameras against two
    assert work["every-s9"] == 4 * work["long-s7"]  # every frame rendered, against the selected ones


def test_longest_first_keeps_the_spec_order_among_equals(tmp_path):
    units = _plan(tmp_path).units
    ordered = [u.name for u in longest_first(list(units))]
    work = [expected_work(u.scenario) for u in longest_first(list(units))]
    assert work == sorted(work, reverse=True)
    assert ordered[:3] == ["every-s9", "long-s7", "long-s8"]  # the most work, then equals in SPEC order
    assert [n for n in ordered if n.startswith("short")] == ["short-s1", "short-s2", "short-s3"]
    assert sorted(ordered) == sorted(u.name for u in units)  # nothing lost or repeated


class _RecordingEngine:
    """The engine's interface, recording the order it is given units in (no Ray: the order is the point)."""

    given: ClassVar[list[str]] = []

    def __init__(self, workers=None, address=None, retries=2):
        self.workers = workers or 1

    def start(self):
        pass

    def close(self):
        pass

    def map_unordered(self, fn, units, **_):
        _RecordingEngine.given = [key for key, _ in units]
        for key, _ in units:
            yield Outcome(key, error="not made: the test records the order only")


def test_generate_submits_the_drives_longest_first(tmp_path, monkeypatch):
    plan = _plan(tmp_path)
    monkeypatch.setattr(generation, "Engine", _RecordingEngine)
    summary = generate(plan, tmp_path / "out", workers=2)
    assert summary.failed == len(plan.units)  # every unit reached the engine
    assert _RecordingEngine.given == [u.name for u in longest_first(list(plan.units))]
    assert _RecordingEngine.given != [u.name for u in plan.units]  # the SPEC's order was not the one used
