"""The registry of random streams (sim.streams): ids are distinct, and the harness draws from nowhere else."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from sim.streams import Stream, stream_rng

ROOT = Path(__file__).resolve().parents[1]


def test_stream_ids_are_distinct_and_keys_separate_streams() -> None:
    assert len({int(s) for s in Stream}) == len(Stream)
    a = stream_rng(7, Stream.RADAR_SCAN, 3).random(4)
    assert np.array_equal(a, stream_rng(7, Stream.RADAR_SCAN, 3).random(4))
    assert not np.array_equal(a, stream_rng(7, Stream.RADAR_SCAN, 4).random(4))
    assert not np.array_equal(a, stream_rng(7, Stream.DETECTOR, 3).random(4))
    with pytest.raises(TypeError, match=r"sim\.streams\.Stream"):
        stream_rng(7, 2, 3)  # type: ignore[arg-type]


def test_the_harness_makes_generators_only_through_the_registry() -> None:
    calls = re.compile(r"default_rng\(")
    offences = [f"{p.relative_to(ROOT)}:{i}" for package in ("sim", "sensors", "harness")
                for p in sorted((ROOT / package).rglob("*.py")) if p.name != "streams.py"
                for i, line in enumerate(p.read_text().splitlines(), 1) if calls.search(line)]
    assert not offences, "default_rng outside sim/streams.py: " + ", ".join(offences)
