"""Ego-motion estimates as a stereo visual odometry system would give them (paper III-D).

The paper subtracts the platform's ego-motion from each radar target's range rate, taking the
ego-motion from a conventional stereo visual odometry (Churchill's VO) and, because radar and
cameras are not synchronised, the estimate closest in time to each radar scan. So the harness
records, at every camera frame, the ego's velocity (ego frame: x forward, y left, z up; m/s) and
yaw rate (rad/s, positive counter-clockwise seen from above) *with VO's errors*:

* white noise per frame: velocity N(0, velocity_noise_mps + velocity_noise_fraction |v|) per
  axis; yaw rate N(0, yaw_rate_noise_rad_s);
* slow drift: a bias per velocity axis and on the yaw rate that wanders as a first-order
  Gauss-Markov process (a random walk pulled back to zero with time constant
  ``drift_time_constant_s``, so it stays bounded over hours), stationary 1-sigma
  ``velocity_drift_mps`` / ``yaw_rate_drift_rad_s``. Its increments over a short time dt have
  sigma ~ drift sigma * sqrt(2 dt / tau): a random walk at the time scales of a few scans.

Estimate_k = truth_k + drift_k + white_k, at the camera timestamps.

The interface is :class:`EgoMotionEstimator`: ``estimate(sequence, rng)`` over a
:class:`StereoSequence` (camera timestamps, a way to fetch the left/right images of frame i, and,
in simulation only, the true motion). :class:`SimulatedStereoVO` reads the truth; a real stereo VO
would implement the same Protocol from ``frame_pair`` and ignore the truth and the Generator.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from rvd.frame_selection import nearest_index
from rvd.typed_config import bounded, check_fields
from sim.state import WorldState
from sim.streams import Stream, stream_rng


@dataclass(frozen=True)
class EgoMotionSettings:
    """``[egomotion]``: the simulated VO's errors (1-sigma values; module docstring).

    Defaults: velocity white noise 0.05 m/s + 1 % of the speed per axis per frame, yaw rate
    white noise 0.003 rad/s (0.17 deg/s), drift 0.05 m/s and 0.001 rad/s with a 20 s time constant.
    """

    estimator: Literal["simulated_vo"] = "simulated_vo"
    velocity_noise_mps: float = bounded(0.05, ge=0.0, le=10.0)
    velocity_noise_fraction: float = bounded(0.01, ge=0.0, le=1.0)
    yaw_rate_noise_rad_s: float = bounded(0.003, ge=0.0, le=1.0)
    velocity_drift_mps: float = bounded(0.05, ge=0.0, le=10.0)
    yaw_rate_drift_rad_s: float = bounded(0.001, ge=0.0, le=1.0)
    drift_time_constant_s: float = bounded(20.0, ge=0.01, le=1e6)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class EgoMotionEstimates:
    """Timestamped estimates: ``t_ns`` (M,) int64; ``velocity_mps`` (M, 3) float64, ego frame, m/s;
    ``yaw_rate_rad_s`` (M,) float64."""

    t_ns: np.ndarray
    velocity_mps: np.ndarray
    yaw_rate_rad_s: np.ndarray

    def nearest(self, t_ns: np.ndarray) -> np.ndarray:
        """Index (K,) int64 of the estimate closest in time to each of ``t_ns`` (paper III-D)."""
        return nearest_index(self.t_ns, t_ns)


@dataclass(frozen=True)
class StereoSequence:
    """What an ego-motion estimator may look at, per camera frame (M frames).

    ``t_ns`` (M,) int64 camera timestamps. ``frame_pair(i)`` -> (left, right) images (H, W, 3) uint8
    of frame i, for a real VO (None when not rendered). ``true_velocity_mps`` (M, 3) ego frame and
    ``true_yaw_rate_rad_s`` (M,): the truth, which only a simulated estimator reads.
    """

    t_ns: np.ndarray
    frame_pair: Callable[[int], tuple[np.ndarray, np.ndarray]] | None = None
    true_velocity_mps: np.ndarray | None = None
    true_yaw_rate_rad_s: np.ndarray | None = None


class EgoMotionEstimator(Protocol):
    """Anything that turns a stereo sequence into ego-motion estimates at its timestamps."""

    def estimate(self, sequence: StereoSequence, rng: np.random.Generator) -> EgoMotionEstimates: ...


def ego_frame_velocity(world: WorldState) -> np.ndarray:
    """The ego's velocity (3,) float64 in its own frame (world velocity rotated by -yaw), m/s."""
    yaw = float(world.ego_pose[3])
    c, s = np.cos(yaw), np.sin(yaw)
    v = np.asarray(world.ego_velocity_mps, dtype=np.float64)
    return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])


def true_motion_sequence(states: Iterable[WorldState]) -> StereoSequence:
    """A :class:`StereoSequence` (no images) carrying the true ego motion of ``states``.

    ``states`` is read once, in order, so it may be a lazy sequence (the recorder's states at every
    camera frame are made one at a time and not kept: a long drive has tens of thousands)."""
    t_ns: list[int] = []
    velocity: list[np.ndarray] = []
    yaw_rate: list[float] = []
    for w in states:
        t_ns.append(w.t_ns)
        velocity.append(ego_frame_velocity(w))
        yaw_rate.append(w.ego_yaw_rate_rad_s)
    return StereoSequence(
        t_ns=np.array(t_ns, dtype=np.int64),
        true_velocity_mps=np.array(velocity, dtype=np.float64).reshape(-1, 3),
        true_yaw_rate_rad_s=np.array(yaw_rate, dtype=np.float64),
    )


def egomotion_rng(seed: int) -> np.random.Generator:
    """The Generator for a drive's ego-motion errors."""
    return stream_rng(seed, Stream.EGOMOTION)


class SimulatedStereoVO:
    """Truth plus the stereo-VO error model of the module docstring."""

    def __init__(self, settings: EgoMotionSettings) -> None:
        self.settings = settings

    def estimate(self, sequence: StereoSequence, rng: np.random.Generator) -> EgoMotionEstimates:
        if sequence.true_velocity_mps is None or sequence.true_yaw_rate_rad_s is None:
            raise ValueError("sequence: the simulated VO needs true_velocity_mps and true_yaw_rate_rad_s")
        st = self.settings
        t = np.asarray(sequence.t_ns, dtype=np.int64)
        v = np.asarray(sequence.true_velocity_mps, dtype=np.float64).reshape(-1, 3)
        w = np.asarray(sequence.true_yaw_rate_rad_s, dtype=np.float64).reshape(-1)
        m = t.shape[0]
        if v.shape[0] != m or w.shape[0] != m:
            raise ValueError(f"sequence: {m} timestamps but {v.shape[0]} velocities and {w.shape[0]} yaw rates")
        if m > 1 and np.any(np.diff(t) <= 0):
            raise ValueError("sequence: t_ns must be strictly increasing")
        # White noise and drift innovations come from two children of ``rng`` (spawned, so they
        # depend on its seed, not on m): the estimates of the first m frames are the same however
        # many frames follow, and a shorter drive's ego-motion is a prefix of a longer one's.
        white_rng, drift_rng = rng.spawn(2)
        white = white_rng.standard_normal((m, 4))
        innovations = drift_rng.standard_normal((m, 4))
        sigma = np.array([st.velocity_drift_mps] * 3 + [st.yaw_rate_drift_rad_s])
        dt_s = np.diff(t, prepend=t[:1]) * 1e-9
        a = np.exp(-dt_s / st.drift_time_constant_s)
        b = np.sqrt(1.0 - a * a)
        drift = np.empty((m, 4))
        state = innovations[0] * sigma if m else np.zeros(4)
        # A recursion over frames (not targets): exact for uneven timestamps and stable for long drives.
        for k in range(m):
            if k:
                state = a[k] * state + b[k] * sigma * innovations[k]
            drift[k] = state
        speed = np.linalg.norm(v, axis=1)
        v_sigma = st.velocity_noise_mps + st.velocity_noise_fraction * speed
        velocity = v + drift[:, :3] + v_sigma[:, None] * white[:, :3]
        yaw_rate = w + drift[:, 3] + st.yaw_rate_noise_rad_s * white[:, 3]
        return EgoMotionEstimates(t_ns=t.copy(), velocity_mps=velocity, yaw_rate_rad_s=yaw_rate)


def build_estimator(settings: EgoMotionSettings) -> EgoMotionEstimator:
    """The estimator ``settings.estimator`` names (only ``simulated_vo`` exists so far)."""
    if settings.estimator == "simulated_vo":
        return SimulatedStereoVO(settings)
    raise ValueError(f"estimator: unknown ego-motion estimator {settings.estimator!r}")
