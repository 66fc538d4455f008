"""``[radar]`` of a scenario: the dual-beam Doppler radar after the Delphi ESR 2.5 (paper section III).

Every field has a default near the ESR 2.5's published figures (paper III: 20 Hz, two beams
scanned together, at most 64 targets per beam; the data sheet: medium range +-45 deg to 60 m,
long range +-10 deg to 174 m, range accuracy 0.5 m, range-rate accuracy 0.12 m/s, azimuth
accuracy 0.5 deg long / 1 deg medium, range-rate discrimination 0.25 m/s). The scan *rate* and
timing live in ``[clocks]`` (:mod:`sensors.clocks`), because every sensor's clock is configured
there. The model that uses these settings is :mod:`sensors.radar`; docs/radar.md explains each one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rvd.typed_config import FieldError, bounded, check_fields
from sim.state import ACTOR_CLASSES, ROADSIDE_KINDS

#: Radar cross-section per actor class, dBsm (order of magnitude values from the automotive radar
#: literature: a car ~10 dBsm, a truck ~20, a pedestrian ~-5).
DEFAULT_ACTOR_RCS_DBSM: dict[str, float] = {
    "car": 10.0, "van": 13.0, "truck": 20.0, "bus": 20.0, "motorcycle": 3.0, "bicycle": 0.0, "pedestrian": -5.0,
}
#: Radar cross-section per roadside kind, dBsm. A guard rail's value is per scatterer point (it gives
#: one point every ``guard_rail_spacing_m`` along its length).
DEFAULT_STATIC_RCS_DBSM: dict[str, float] = {
    "guard_rail": 2.0, "pole": 5.0, "sign": 12.0, "tree": -3.0, "building": 20.0, "parked_vehicle": 10.0,
}


def _check_table(name: str, table: dict[str, float], allowed: tuple[str, ...]) -> None:
    for key in table:
        if key not in allowed:
            raise FieldError(name, f"unknown key {key!r} (allowed: {', '.join(allowed)})")


@dataclass(frozen=True)
class BeamSettings:
    """One beam (``[radar.medium]`` or ``[radar.long]``): its field of view, reach, resolution and noise.

    ``half_fov_deg``: the beam covers azimuths in [-half_fov_deg, +half_fov_deg]. ``max_range_m``:
    no target is reported beyond it. ``detection_range_m``: the range at which a 10 dBsm target on
    the beam's axis has a signal-to-noise ratio equal to the threshold (probability of detection
    50 %); the radar equation makes SNR fall as 40 log10(R). ``edge_loss_db``: two-way antenna
    gain loss at the edge of the field of view (quadratic in azimuth). ``range_resolution_m`` /
    ``azimuth_resolution_deg``: returns closer than both (and closer than the radar's
    ``merge_range_rate_resolution_mps`` in range rate) merge into one target.
    ``azimuth_noise_deg``: 1-sigma azimuth noise. ``max_targets``: at most this many per scan.
    ``false_alarms_per_scan``: mean of the Poisson number of false alarms per scan in this beam.
    """

    half_fov_deg: float = bounded(gt=0.0, le=90.0)
    max_range_m: float = bounded(ge=1.0, le=1000.0)
    detection_range_m: float = bounded(ge=1.0, le=5000.0)
    azimuth_noise_deg: float = bounded(ge=0.0, le=10.0)
    azimuth_resolution_deg: float = bounded(ge=0.0, le=45.0)
    range_resolution_m: float = bounded(ge=0.0, le=50.0)
    false_alarms_per_scan: float = bounded(ge=0.0, le=64.0)
    edge_loss_db: float = bounded(3.0, ge=0.0, le=30.0)
    max_targets: int = bounded(64, ge=1, le=1024)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class MediumBeamSettings(BeamSettings):
    """``[radar.medium]``: the wide, medium-range beam (ESR 2.5: +-45 deg, 60 m). Any key may be left out.

    Only the defaults are new; the bounds are :class:`BeamSettings`'s.
    """

    half_fov_deg: float = 45.0
    max_range_m: float = 60.0
    detection_range_m: float = 80.0
    azimuth_noise_deg: float = 1.0
    azimuth_resolution_deg: float = 4.0
    range_resolution_m: float = 1.0
    false_alarms_per_scan: float = 1.0


@dataclass(frozen=True)
class LongBeamSettings(BeamSettings):
    """``[radar.long]``: the narrow, long-range beam (ESR 2.5: +-10 deg, 174 m). Any key may be left out.

    Only the defaults are new; the bounds are :class:`BeamSettings`'s.
    """

    half_fov_deg: float = 10.0
    max_range_m: float = 174.0
    detection_range_m: float = 200.0
    azimuth_noise_deg: float = 0.5
    azimuth_resolution_deg: float = 2.0
    range_resolution_m: float = 1.5
    false_alarms_per_scan: float = 0.5


@dataclass(frozen=True)
class DropoutBurstSettings:
    """``[radar.dropout_bursts]``: spells in which the radar loses most of its targets (interference,
    spray, a dirty radome). Time is cut into windows of ``duration_s``; each window is a burst with
    probability ``rate_per_min * duration_s / 60``, decided from the scenario seed and the window's
    index alone (so a scan's burst state does not depend on which other scans were evaluated).
    In a burst every real return (actor, clutter, ghost) is dropped with ``drop_probability``.
    """

    enabled: bool = False
    rate_per_min: float = bounded(2.0, ge=0.0, le=600.0)
    duration_s: float = bounded(1.0, ge=0.05, le=600.0)
    drop_probability: float = bounded(0.9, ge=0.0, le=1.0)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.rate_per_min * self.duration_s / 60.0 > 1.0:
            raise FieldError("rate_per_min", f"{self.rate_per_min} bursts/min of {self.duration_s} s "
                             "would cover more than all the time")


@dataclass(frozen=True)
class RadarSettings:
    """``[radar]``: the radar model's parameters (docs/radar.md). Noise values are 1-sigma.

    Detection: SNR (dB) = threshold + (RCS - 10 dBsm) + 40 log10(detection_range / R) - edge loss;
    a return is detected when SNR plus a zero-mean normal fluctuation of ``rcs_fluctuation_db``
    exceeds ``threshold_snr_db`` (a Swerling-like fluctuating target), so P_d = Phi((SNR - thr) / sigma).
    ``amplitude_db`` reported is that fluctuated SNR. Then, independently: a moving actor (speed above
    ``moving_speed_mps``) is dropped with ``dropout_probability``; a return shadowed in azimuth by a
    nearer box is kept only with ``shadowed_detection_probability``.
    """

    medium: MediumBeamSettings = field(default_factory=MediumBeamSettings)
    long: LongBeamSettings = field(default_factory=LongBeamSettings)
    threshold_snr_db: float = bounded(10.0, ge=-20.0, le=60.0)
    rcs_fluctuation_db: float = bounded(4.0, ge=0.0, le=20.0)
    #: RCS per actor class / roadside kind, dBsm; a scenario's table overrides the defaults it names.
    #: The bounds hold for each value. (RUF009: ``bounded`` returns a ``dataclasses.field``.)
    actor_rcs_dbsm: dict[str, float] = bounded(default_factory=dict, ge=-50.0, le=60.0)  # noqa: RUF009
    static_rcs_dbsm: dict[str, float] = bounded(default_factory=dict, ge=-50.0, le=60.0)  # noqa: RUF009
    #: Spread (1-sigma, dB) of a static scatterer's RCS about its kind's value, fixed per scatterer.
    static_rcs_spread_db: float = bounded(3.0, ge=0.0, le=20.0)
    guard_rail_spacing_m: float = bounded(4.0, ge=0.5, le=100.0)
    range_noise_m: float = bounded(0.5, ge=0.0, le=10.0)
    range_rate_noise_mps: float = bounded(0.12, ge=0.0, le=10.0)
    min_range_m: float = bounded(0.5, ge=0.0, le=10.0)
    dropout_probability: float = bounded(0.1, ge=0.0, le=1.0)
    moving_speed_mps: float = bounded(0.5, ge=0.0, le=50.0)
    shadowed_detection_probability: float = bounded(0.1, ge=0.0, le=1.0)
    #: Range-rate (Doppler) resolution, m/s: two returns merge only when they are closer than this in
    #: range rate *and* closer than the beam's resolution in range *and* in azimuth (a pulse-Doppler
    #: radar resolves targets in range, azimuth or Doppler, so they separate when any one of the three
    #: differs by more than its resolution). 0.25 m/s is the ESR 2.5's range-rate discrimination for
    #: two targets at the same range and angle (data sheet, both beams), about twice its 0.12 m/s
    #: range-rate accuracy as a resolution cell must be (the companion Delphi MRR sheet: 0.5 m/s
    #: against 0.3 m/s accuracy); above the coherent-dwell limit lambda / (2 T) = 0.08 m/s of a
    #: 76.5 GHz radar dwelling 25 ms per mode. 0 turns it off: merging then looks at range and
    #: azimuth only, and a car beside a guard rail reports a range rate mixed from both.
    merge_range_rate_resolution_mps: float = bounded(0.25, ge=0.0, le=100.0)
    #: Shadowing needs the occluder to be at least this much nearer, metres.
    shadow_margin_m: float = bounded(1.0, ge=0.0, le=50.0)
    #: Per detected-or-not actor return: chance of a ghost mirrored through the nearest guard rail.
    mirror_ghost_probability: float = bounded(0.05, ge=0.0, le=1.0)
    #: Per actor return: chance of a double-bounce ghost at twice the range and range rate.
    double_ghost_probability: float = bounded(0.03, ge=0.0, le=1.0)
    #: How much weaker a ghost's return is than its source's, dB.
    ghost_loss_db: float = bounded(8.0, ge=0.0, le=60.0)
    #: Fraction of false alarms with a spurious high range rate (paper III-D: "occasional high
    #: range-rate targets ... without any apparent relation to the environment").
    high_range_rate_fraction: float = bounded(0.25, ge=0.0, le=1.0)
    high_range_rate_min_mps: float = bounded(15.0, ge=0.0, le=200.0)
    #: At least ``high_range_rate_min_mps``.
    high_range_rate_max_mps: float = bounded(60.0, ge=0.0, le=200.0)
    #: Ordinary false alarms have range rate ~ N(-ego speed, this) (they look like ground clutter).
    false_alarm_range_rate_spread_mps: float = bounded(1.0, ge=0.0, le=50.0)
    dropout_bursts: DropoutBurstSettings = field(default_factory=DropoutBurstSettings)

    def __post_init__(self) -> None:
        check_fields(self)
        _check_table("actor_rcs_dbsm", self.actor_rcs_dbsm, ACTOR_CLASSES)
        _check_table("static_rcs_dbsm", self.static_rcs_dbsm, ROADSIDE_KINDS)
        # Complete the tables, so the scenario as run (a drive's meta) shows every value used.
        object.__setattr__(self, "actor_rcs_dbsm", {**DEFAULT_ACTOR_RCS_DBSM, **self.actor_rcs_dbsm})
        object.__setattr__(self, "static_rcs_dbsm", {**DEFAULT_STATIC_RCS_DBSM, **self.static_rcs_dbsm})
        if self.high_range_rate_max_mps < self.high_range_rate_min_mps:
            raise FieldError("high_range_rate_max_mps", f"must be >= high_range_rate_min_mps "
                             f"({self.high_range_rate_min_mps}), got {self.high_range_rate_max_mps}")
        if self.min_range_m >= min(self.medium.max_range_m, self.long.max_range_m):
            raise FieldError("min_range_m", f"{self.min_range_m} must be below both beams' max_range_m")

    @property
    def beams(self) -> tuple[BeamSettings, BeamSettings]:
        """(medium, long): index 0 and 1, the ``beam`` code of a target."""
        return (self.medium, self.long)

    def actor_rcs_table_dbsm(self) -> tuple[float, ...]:
        """RCS per class index of ``sim.state.ACTOR_CLASSES`` (defaults overridden by the scenario)."""
        return tuple(self.actor_rcs_dbsm[name] for name in ACTOR_CLASSES)

    def static_rcs_table_dbsm(self) -> tuple[float, ...]:
        """RCS per kind index of ``sim.state.ROADSIDE_KINDS`` (defaults overridden by the scenario)."""
        return tuple(self.static_rcs_dbsm[name] for name in ROADSIDE_KINDS)
