"""The truth's poses at any instant, and rotations as quaternions, for the exports.

A drive's truth holds the ego (``truth/ego_poses.npz``) and every actor (``truth/actors.npz``) at the
traffic ticks. Between two ticks a pose is the cubic Hermite curve of docs/drive-format.md ("Between ticks"):
position through the ticks' positions with their ``tangent_mps``, yaw through the wrapped yaw difference with
the ticks' ``yaw_rate_rad_s`` (:func:`sim.state.hermite`, the rule the cameras and the radar sampled the world
by). At a tick the pose is the tick's, bit for bit.

Poses are ``x_m, y_m, z_m, yaw_rad`` of a footprint centre, world frame (z up, yaw counter-clockwise from
world x); quaternions are ``x, y, z, w`` (Foxglove's and ROS's order) of the rotation ``R`` in
``p_parent = R p_child + t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rvd.drive import ActorTruth, EgoPoses
from sim.state import hermite, wrap_angle

FloatArray = NDArray[np.float64]


def quaternion_from_matrix(R: ArrayLike) -> FloatArray:
    """The unit quaternion (4,) ``x, y, z, w`` (w >= 0) of a 3x3 rotation matrix (Shepperd's method: the largest
    of the four squared components is taken first, so no division by a small number)."""
    m = np.asarray(R, dtype=np.float64)[:3, :3]
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    out = np.array(q, dtype=np.float64)
    out /= np.linalg.norm(out)
    return -out if out[3] < 0 else out  # q and -q are the same rotation: the one with w >= 0


def matrix_from_quaternion(q: ArrayLike) -> FloatArray:
    """The 3x3 rotation of a quaternion ``x, y, z, w`` (the inverse of :func:`quaternion_from_matrix`)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def quaternions_from_yaw(yaw_rad: ArrayLike) -> FloatArray:
    """Quaternions (N, 4) ``x, y, z, w`` of turns by ``yaw_rad`` (N,) about z."""
    half = 0.5 * np.asarray(yaw_rad, dtype=np.float64).reshape(-1)
    return np.column_stack([np.zeros_like(half), np.zeros_like(half), np.sin(half), np.cos(half)])


def T_world_from_body(pose: ArrayLike) -> FloatArray:
    """The 4x4 ``T_world_from_body`` of one pose (4,) ``x_m, y_m, z_m, yaw_rad`` (yaw about world z)."""
    x, y, z, yaw = (float(v) for v in np.asarray(pose, dtype=np.float64).reshape(4))
    c, s = np.cos(yaw), np.sin(yaw)  # rvd.geometry.pose_2d of one pose, without its broadcasting (a hot path)
    return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z], [0.0, 0.0, 0.0, 1.0]])


def _interval(t_ticks: np.ndarray, t_ns: int) -> tuple[int, float, float, bool]:
    """``(k, alpha, h_s, exact)``: the tick interval ``[t_k, t_(k+1))`` holding ``t_ns`` (clamped to the first
    and last interval), how far along it ``t_ns`` is, its length in seconds, and whether ``t_ns`` is tick k."""
    n = t_ticks.shape[0]
    k = int(np.searchsorted(t_ticks, t_ns, side="right")) - 1
    if 0 <= k < n and t_ticks[k] == t_ns:
        return k, 0.0, 0.0, True
    k = min(max(k, 0), n - 2)
    span = int(t_ticks[k + 1] - t_ticks[k])
    alpha = min(max((t_ns - int(t_ticks[k])) / span, 0.0), 1.0)
    return k, alpha, span / 1e9, False


@dataclass(frozen=True)
class EgoState:
    """The ego at one instant: ``pose`` (4,) world frame; ``velocity_mps`` (3,) world frame, m/s;
    ``yaw_rate_rad_s``, counter-clockwise seen from above."""

    pose: FloatArray
    velocity_mps: FloatArray
    yaw_rate_rad_s: float

    @property
    def T_world_from_ego(self) -> FloatArray:
        return T_world_from_body(self.pose)

    @property
    def velocity_ego_mps(self) -> FloatArray:
        """The velocity (3,) m/s in the ego frame (ISO 8855: x forward, y left, z up)."""
        return self.T_world_from_ego[:3, :3].T @ self.velocity_mps


def ego_state_at(poses: EgoPoses, t_ns: int) -> EgoState:
    """The true ego at ``t_ns`` (the module docstring's rule; a tick's own pose at a tick, its tangent as the
    velocity). Times before the first or after the last tick are clamped to them."""
    t = poses.t_ns
    if t.shape[0] == 1 or t_ns <= t[0] or t_ns >= t[-1]:
        k = 0 if t.shape[0] == 1 or t_ns <= t[0] else t.shape[0] - 1
        return EgoState(poses.pose[k].copy(), poses.tangent_mps[k].copy(), float(poses.yaw_rate_rad_s[k]))
    k, alpha, h, exact = _interval(t, int(t_ns))
    if exact:
        return EgoState(poses.pose[k].copy(), poses.tangent_mps[k].copy(), float(poses.yaw_rate_rad_s[k]))
    p0, p1 = poses.pose[k], poses.pose[k + 1]
    xyz, v = hermite(p0[:3], poses.tangent_mps[k], p1[:3], poses.tangent_mps[k + 1], alpha, h)
    dyaw, w = hermite(np.zeros(()), poses.yaw_rate_rad_s[k], wrap_angle(p1[3] - p0[3]), poses.yaw_rate_rad_s[k + 1],
                      alpha, h)
    return EgoState(np.append(xyz, wrap_angle(p0[3] + dyaw)), np.asarray(v, dtype=np.float64), float(w))


def actors_at(actors: ActorTruth, t_ns: int) -> dict[str, np.ndarray]:
    """The actors in the world at ``t_ns``: ``actor_id`` (n,) int64, ``actor_class`` (n,) int64, ``size_m`` (n, 3)
    length, width, height, and ``pose`` (n, 4) of the footprint centre, world frame.

    At a tick: the tick's rows as they are. Between ticks k and k+1: the actors present at tick k, each on the
    Hermite curve to its pose at tick k+1 (held at its tick-k pose if it is gone at tick k+1).
    """
    t = actors.t_ns
    if t.shape[0] == 1:
        k, alpha, h, exact = 0, 0.0, 0.0, True
    else:
        k, alpha, h, exact = _interval(t, int(t_ns))
        if not exact and alpha == 0.0:
            exact = True
    lo, hi = np.searchsorted(actors.tick_index, [k, k + 1])
    a0 = actors.actor_index[lo:hi]
    pose = actors.pose[lo:hi].copy()
    if not exact:
        lo1, hi1 = np.searchsorted(actors.tick_index, [k + 1, k + 2])
        _, i0, i1 = np.intersect1d(a0, actors.actor_index[lo1:hi1], assume_unique=True, return_indices=True)
        r0, r1 = lo + i0, lo1 + i1
        p0, p1 = actors.pose[r0], actors.pose[r1]
        xyz, _ = hermite(p0[:, :3], actors.tangent_mps[r0], p1[:, :3], actors.tangent_mps[r1], alpha, h)
        dyaw, _ = hermite(np.zeros(r0.shape[0]), actors.yaw_rate_rad_s[r0], wrap_angle(p1[:, 3] - p0[:, 3]),
                          actors.yaw_rate_rad_s[r1], alpha, h)
        pose[i0, :3] = xyz
        pose[i0, 3] = wrap_angle(p0[:, 3] + dyaw)
    return {"actor_id": actors.actor_id[a0], "actor_class": actors.actor_class[a0], "size_m": actors.size_m[a0],
            "pose": pose}
