"""``[clocks]``: each sensor's clock, so the cameras and the radar are never synchronised by construction.

The paper's cameras are synchronised with each other and run at 30 Hz; its radar runs at 20 Hz on
its own clock, so labelling keeps only frames whose camera and radar timestamps lie within 10 ms
(paper III-D/E, :func:`rvd.frame_selection.select_frames`). Here every clock has a rate, a phase
offset (the nominal time of its first tick), a rate error (``drift_ppm``: the clock runs this many
parts per million fast against drive time, so the camera-radar offset wanders slowly) and jitter
(each tick displaced by N(0, jitter_s), clipped to +-3 sigma so ticks stay in order).

Tick k of a clock is at ``phase_offset_s + k / (rate_hz * (1 + drift_ppm 1e-6)) + jitter_k`` seconds,
rounded to int64 nanoseconds; only ticks in [0, duration_ns] are returned.

Defaults (all three cameras share the camera clock, as the paper's are synchronised):

======== ======= ============== ========== ==========
clock    rate_hz phase_offset_s jitter_s   drift_ppm
======== ======= ============== ========== ==========
camera   30      0.0047         0.0002     +15
radar    20      0.0183         0.0010     -40
======== ======= ============== ========== ==========
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rvd.typed_config import FieldError, bounded, check_fields
from sim.streams import Stream, stream_rng


@dataclass(frozen=True)
class SensorClock:
    """One sensor's clock (``[clocks.camera]``, ``[clocks.radar]``); see the module docstring."""

    rate_hz: float = bounded(gt=0.0, le=1000.0)
    #: Below one period, ``1 / rate_hz``.
    phase_offset_s: float = bounded(0.0, ge=0.0)
    #: At most a twelfth of a period, ``0.25 / rate_hz / 3``.
    jitter_s: float = bounded(0.0, ge=0.0)
    drift_ppm: float = bounded(0.0, ge=-1000.0, le=1000.0)

    def __post_init__(self) -> None:
        check_fields(self)
        period_s = 1.0 / self.rate_hz
        if self.phase_offset_s >= period_s:
            raise FieldError("phase_offset_s", f"must be < 1 / rate_hz ({period_s}), got {self.phase_offset_s}")
        # 3 sigma below a quarter period: consecutive ticks can never swap.
        max_jitter_s = 0.25 / self.rate_hz / 3.0
        if self.jitter_s > max_jitter_s:
            raise FieldError("jitter_s", f"must be <= 0.25 / rate_hz / 3 ({max_jitter_s}), got {self.jitter_s}")

    @property
    def period_s(self) -> float:
        """The actual tick period, seconds (nominal period corrected by the rate error)."""
        return 1.0 / (self.rate_hz * (1.0 + 1e-6 * self.drift_ppm))

    def timestamps_ns(self, duration_ns: int, rng: np.random.Generator) -> np.ndarray:
        """Tick times in [0, duration_ns]: (M,) int64 nanoseconds, strictly increasing."""
        if duration_ns < 0:
            raise ValueError(f"duration_ns: must be >= 0, got {duration_ns}")
        n = int(np.floor((duration_ns * 1e-9 - self.phase_offset_s) / self.period_s)) + 2
        k = np.arange(max(n, 0), dtype=np.float64)
        jitter = np.clip(rng.standard_normal(k.shape[0]), -3.0, 3.0) * self.jitter_s
        t = np.rint((self.phase_offset_s + k * self.period_s + jitter) * 1e9).astype(np.int64)
        return t[(t >= 0) & (t <= duration_ns)]


def _camera_clock() -> SensorClock:
    return SensorClock(rate_hz=30.0, phase_offset_s=0.0047, jitter_s=0.0002, drift_ppm=15.0)


def _radar_clock() -> SensorClock:
    return SensorClock(rate_hz=20.0, phase_offset_s=0.0183, jitter_s=0.0010, drift_ppm=-40.0)


@dataclass(frozen=True)
class ClockSettings:
    """``[clocks]``: the cameras' shared clock and the radar's. They may not be set up in sync: equal
    phase offsets with equal rate errors would line the radar's ticks up with camera ticks."""

    camera: SensorClock = field(default_factory=_camera_clock)
    radar: SensorClock = field(default_factory=_radar_clock)

    def __post_init__(self) -> None:
        if abs(self.camera.phase_offset_s - self.radar.phase_offset_s) < 1e-4 and \
                self.camera.drift_ppm == self.radar.drift_ppm:
            raise FieldError("radar", "the radar's clock must not be synchronised with the cameras' "
                             "(give it another phase_offset_s or drift_ppm)")


def sensor_timestamps_ns(settings: ClockSettings, duration_ns: int, seed: int) -> dict[str, np.ndarray]:
    """Both clocks' ticks for a drive: ``{"camera": (M,) int64, "radar": (S,) int64}``, each seeded
    from the scenario seed and its own stream, so either is reproducible alone."""
    return {
        "camera": settings.camera.timestamps_ns(duration_ns, stream_rng(seed, Stream.CAMERA_CLOCK)),
        "radar": settings.radar.timestamps_ns(duration_ns, stream_rng(seed, Stream.RADAR_CLOCK)),
    }
