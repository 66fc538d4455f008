"""Ego-motion estimates (sensors.egomotion): the VO error model's sizes, drift, frames, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sensors.clocks import ClockSettings
from sensors.egomotion import (
    EgoMotionEstimates,
    EgoMotionEstimator,
    EgoMotionSettings,
    SimulatedStereoVO,
    StereoSequence,
    build_estimator,
    ego_frame_velocity,
    egomotion_rng,
    true_motion_sequence,
)
from sim.state import WorldState


def _state(t_ns: int, yaw: float, speed: float, yaw_rate: float) -> WorldState:
    empty = np.zeros((0, 3))
    return WorldState(t_ns=t_ns, actor_ids=np.zeros(0, np.int64), classes=np.zeros(0, np.int64), size_m=empty,
                      pose=np.zeros((0, 4)), velocity_mps=empty, yaw_rate_rad_s=np.zeros(0),
                      ego_size_m=np.array([4.6, 1.9, 1.5]), ego_pose=np.array([5.0, 2.0, 0.0, yaw]),
                      ego_velocity_mps=np.array([speed * np.cos(yaw + 0.1), speed * np.sin(yaw + 0.1), 0.0]),
                      ego_yaw_rate_rad_s=yaw_rate)


def _sequence(seconds: float, speed: float = 20.0) -> StereoSequence:
    t = ClockSettings().camera.timestamps_ns(int(seconds * 1e9), np.random.default_rng(0))
    return StereoSequence(t_ns=t, true_velocity_mps=np.tile([speed, 0.0, 0.0], (t.shape[0], 1)),
                          true_yaw_rate_rad_s=np.full(t.shape[0], 0.05))


def test_ego_frame_velocity_rotates_world_velocity_by_minus_yaw() -> None:
    # Moving 0.1 rad to the left of the heading: forward speed cos(0.1), leftward sin(0.1).
    v = ego_frame_velocity(_state(0, 1.2, 10.0, 0.0))
    np.testing.assert_allclose(v, [10 * np.cos(0.1), 10 * np.sin(0.1), 0.0], atol=1e-12)
    seq = true_motion_sequence([_state(0, 0.3, 5.0, 0.2), _state(33_000_000, 0.31, 5.0, 0.2)])
    assert seq.t_ns.tolist() == [0, 33_000_000]
    np.testing.assert_allclose(seq.true_yaw_rate_rad_s, [0.2, 0.2])


def test_white_noise_has_its_documented_size() -> None:
    st = EgoMotionSettings(velocity_drift_mps=0.0, yaw_rate_drift_rad_s=0.0)
    seq = _sequence(120.0)
    est = SimulatedStereoVO(st).estimate(seq, egomotion_rng(1))
    assert est.t_ns.tolist() == seq.t_ns.tolist()  # at the camera rate
    err = est.velocity_mps - seq.true_velocity_mps
    sigma_v = 0.05 + 0.01 * 20.0
    assert np.all(np.abs(err.mean(axis=0)) < 0.02)
    np.testing.assert_allclose(err.std(axis=0), sigma_v, rtol=0.05)
    yaw_err = est.yaw_rate_rad_s - 0.05
    assert yaw_err.std() == pytest.approx(0.003, rel=0.05)


def test_drift_is_slow_bounded_and_correlated_over_its_time_constant() -> None:
    st = EgoMotionSettings(velocity_noise_mps=0.0, velocity_noise_fraction=0.0, yaw_rate_noise_rad_s=0.0,
                           drift_time_constant_s=1.0)
    seq = _sequence(1200.0)
    est = SimulatedStereoVO(st).estimate(seq, egomotion_rng(2))
    drift = est.velocity_mps[:, 0] - 20.0
    assert drift.std() == pytest.approx(0.05, rel=0.15)
    lag = 30  # 1 s at 30 Hz: autocorrelation e^-1
    rho = np.corrcoef(drift[:-lag], drift[lag:])[0, 1]
    assert rho == pytest.approx(np.exp(-1.0), abs=0.1)
    # Frame to frame it moves by sqrt(2 (1 - exp(-dt / tau))) of its sigma: a random walk, not white noise
    # (white noise would give sqrt(2)).
    assert np.diff(drift).std() / drift.std() == pytest.approx(np.sqrt(2 * (1 - np.exp(-1 / 30 / 1.0))), rel=0.1)
    assert (est.yaw_rate_rad_s - 0.05).std() == pytest.approx(0.001, rel=0.15)


def test_estimates_are_deterministic_and_nearest_finds_the_closest() -> None:
    seq = _sequence(5.0)
    vo: EgoMotionEstimator = build_estimator(EgoMotionSettings())
    a, b = vo.estimate(seq, egomotion_rng(3)), vo.estimate(seq, egomotion_rng(3))
    c = vo.estimate(seq, egomotion_rng(4))
    assert a.velocity_mps.tobytes() == b.velocity_mps.tobytes()
    assert a.yaw_rate_rad_s.tobytes() == b.yaw_rate_rad_s.tobytes()
    assert not np.array_equal(a.velocity_mps, c.velocity_mps)
    est = EgoMotionEstimates(t_ns=np.array([0, 100, 200]), velocity_mps=np.zeros((3, 3)), yaw_rate_rad_s=np.zeros(3))
    assert est.nearest(np.array([-5, 49, 51, 160, 999])).tolist() == [0, 0, 1, 2, 2]


def test_a_shorter_drive_gets_the_first_frames_of_a_longer_drives_estimates() -> None:
    long_seq, vo = _sequence(10.0), build_estimator(EgoMotionSettings())
    m = long_seq.t_ns.shape[0] // 2
    short_seq = StereoSequence(t_ns=long_seq.t_ns[:m], true_velocity_mps=long_seq.true_velocity_mps[:m],
                               true_yaw_rate_rad_s=long_seq.true_yaw_rate_rad_s[:m])
    long_est, short_est = vo.estimate(long_seq, egomotion_rng(5)), vo.estimate(short_seq, egomotion_rng(5))
    assert short_est.velocity_mps.tobytes() == long_est.velocity_mps[:m].tobytes()
    assert short_est.yaw_rate_rad_s.tobytes() == long_est.yaw_rate_rad_s[:m].tobytes()


def test_a_real_vo_fits_the_same_protocol_and_bad_input_is_refused() -> None:
    class ConstantVO:
        """What a real VO looks like from outside: it reads images, not truth."""

        def estimate(self, sequence: StereoSequence, rng: np.random.Generator) -> EgoMotionEstimates:
            assert sequence.frame_pair is not None
            left, right = sequence.frame_pair(0)
            n = sequence.t_ns.shape[0]
            return EgoMotionEstimates(sequence.t_ns, np.full((n, 3), float(left.mean() - right.mean())), np.zeros(n))

    images = StereoSequence(t_ns=np.array([0, 33]), frame_pair=lambda i: (np.ones((2, 2, 3)), np.zeros((2, 2, 3))))
    vo: EgoMotionEstimator = ConstantVO()
    assert vo.estimate(images, egomotion_rng(0)).velocity_mps[0, 0] == 1.0
    with pytest.raises(ValueError, match=r"^sequence: "):
        SimulatedStereoVO(EgoMotionSettings()).estimate(images, egomotion_rng(0))
    unordered = dataclasses.replace(_sequence(1.0), t_ns=_sequence(1.0).t_ns[::-1].copy())
    with pytest.raises(ValueError, match=r"^sequence: t_ns"):
        SimulatedStereoVO(EgoMotionSettings()).estimate(unordered, egomotion_rng(0))
    with pytest.raises(ValueError, match=r"^drift_time_constant_s: "):
        EgoMotionSettings(drift_time_constant_s=0.0)
