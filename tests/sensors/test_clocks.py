"""Sensor clocks (sensors.clocks): rates, phase, jitter, drift, never in sync, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from rvd.frame_selection import nearest_index
from sensors.clocks import ClockSettings, SensorClock, sensor_timestamps_ns

DURATION_NS = 60_000_000_000


def test_cameras_and_radar_tick_at_their_rates() -> None:
    ts = sensor_timestamps_ns(ClockSettings(), DURATION_NS, seed=5)
    for name, rate, drift_ppm in (("camera", 30.0, 15.0), ("radar", 20.0, -40.0)):
        t = ts[name]
        assert t.dtype == np.int64
        assert np.all(np.diff(t) > 0)
        assert t[0] >= 0 and t[-1] <= DURATION_NS
        assert abs(t.shape[0] - 60.0 * rate) <= 1
        # The mean period is the rate corrected by the clock's rate error (drift_ppm fast).
        slope = np.polyfit(np.arange(t.shape[0]), t.astype(np.float64), 1)[0]
        assert slope == pytest.approx(1e9 / (rate * (1 + 1e-6 * drift_ppm)), rel=2e-6)
    assert ts["camera"][0] == pytest.approx(4.7e6, abs=1e6)
    assert ts["radar"][0] == pytest.approx(18.3e6, abs=4e6)


def test_jitter_has_its_documented_size() -> None:
    clock = SensorClock(rate_hz=20.0, phase_offset_s=0.01, jitter_s=0.001)
    t = clock.timestamps_ns(DURATION_NS, np.random.default_rng(0))
    nominal = 0.01e9 + np.arange(t.shape[0]) * 5e7
    err = t - nominal
    assert 0.9e6 < err.std() < 1.1e6
    assert np.max(np.abs(err)) <= 3e6 + 1  # clipped at 3 sigma


def test_camera_and_radar_are_not_synchronised() -> None:
    ts = sensor_timestamps_ns(ClockSettings(), DURATION_NS, seed=5)
    cam, rad = ts["camera"], ts["radar"]
    offset = rad - cam[nearest_index(cam, rad)]
    # Never a constant offset, never all coincident; some scans close enough for the 10 ms selection.
    assert np.mean(np.abs(offset) < 100_000) < 0.05
    assert offset.std() > 1e6
    assert np.any(np.abs(offset) < 10_000_000)
    # The drift makes the offset wander: its pattern at the start and after a minute differ.
    assert not np.allclose(offset[:30], offset[-30:], atol=1e5)
    with pytest.raises(ValueError, match=r"^radar: "):
        ClockSettings(camera=SensorClock(rate_hz=30.0, phase_offset_s=0.002),
                      radar=SensorClock(rate_hz=20.0, phase_offset_s=0.002))


def test_clocks_are_deterministic_and_validated() -> None:
    a = sensor_timestamps_ns(ClockSettings(), DURATION_NS, seed=5)
    b = sensor_timestamps_ns(ClockSettings(), DURATION_NS, seed=5)
    c = sensor_timestamps_ns(ClockSettings(), DURATION_NS, seed=6)
    assert all(a[k].tobytes() == b[k].tobytes() for k in a)
    assert not np.array_equal(a["radar"], c["radar"])
    for kwargs, key in (({"rate_hz": 0.0}, "rate_hz"), ({"rate_hz": 20.0, "phase_offset_s": 0.06}, "phase_offset_s"),
                        ({"rate_hz": 20.0, "jitter_s": 0.005}, "jitter_s")):
        with pytest.raises(ValueError, match=rf"^{key}: "):
            SensorClock(**kwargs)
    assert SensorClock(rate_hz=10.0).timestamps_ns(0, np.random.default_rng(0)).tolist() == [0]
