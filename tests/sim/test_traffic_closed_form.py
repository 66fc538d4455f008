"""Closed-form checks of the traffic interface: interpolation, yaw rates, SUMO conversions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.backend import Tick, footprint_centre_from_front, record_run, yaw_from_sumo_angle, yaw_rates
from sim.state import StaticWorld, TrafficRun, interpolate_yaw, wrap_angle


def _constant_velocity_run(v_mps: np.ndarray, tick_ns: int = 100_000_000, n_ticks: int = 11) -> TrafficRun:
    t_s = np.arange(n_ticks) * tick_ns / 1e9
    p0 = np.array([[10.0, -3.0], [0.0, 5.0]])
    pose = np.zeros((n_ticks, 2, 4))
    pose[..., :2] = p0[None] + t_s[:, None, None] * v_mps[None, :, :2]
    pose[..., 3] = np.arctan2(v_mps[:, 1], v_mps[:, 0])[None]
    vel = np.broadcast_to(v_mps, (n_ticks, 2, 3)).copy()
    return TrafficRun(
        backend="test", seed=0, tick_ns=tick_ns, times_ns=np.arange(n_ticks, dtype=np.int64) * tick_ns,
        actor_ids=np.array([1, 2]), classes=np.array([0, 2]), size_m=np.array([[4.5, 1.8, 1.5], [12.0, 2.5, 3.5]]),
        present=np.ones((n_ticks, 2), dtype=bool), pose=pose, velocity_mps=vel,
        yaw_rate_rad_s=np.zeros((n_ticks, 2)), ego_size_m=np.array([4.6, 1.85, 1.5]),
        ego_pose=np.column_stack([20.0 * t_s, np.zeros(n_ticks), np.zeros(n_ticks), np.zeros(n_ticks)]),
        ego_velocity_mps=np.tile([20.0, 0.0, 0.0], (n_ticks, 1)), ego_yaw_rate_rad_s=np.zeros(n_ticks),
        static_world=StaticWorld())


def test_constant_velocity_interpolation_is_exact() -> None:
    v = np.array([[20.0, 0.0, 0.0], [-3.0, 4.0, 0.0]])
    run = _constant_velocity_run(v)
    for t_ns in (0, 37_000_000, 150_000_000, 999_999_999, 1_000_000_000):
        s = run.state_at(t_ns)
        t_s = t_ns / 1e9
        expect = np.array([[10.0, -3.0], [0.0, 5.0]]) + t_s * v[:, :2]
        np.testing.assert_allclose(s.pose[:, :2], expect, atol=1e-9)
        np.testing.assert_allclose(s.velocity_mps, v, atol=1e-12)
        # 20 m/s for t seconds is 20 t metres (HighwayEnv's closed-form check)
        assert s.ego_pose[0] == pytest.approx(20.0 * t_s, abs=1e-9)
    with pytest.raises(ValueError, match="t_ns"):
        run.state_at(1_000_000_001)


def test_yaw_is_interpolated_on_the_circle() -> None:
    run = _constant_velocity_run(np.array([[20.0, 0.0, 0.0], [-3.0, 4.0, 0.0]]), n_ticks=2)
    pose = run.pose.copy()
    pose[0, 0, 3], pose[1, 0, 3] = np.pi - 0.1, -np.pi + 0.1  # crosses +-pi: the short way is 0.2 rad
    run2 = TrafficRun(**{**run.__dict__, "pose": pose})
    yaw_mid = run2.state_at(50_000_000).pose[0, 3]
    assert abs(abs(yaw_mid) - np.pi) < 1e-9


def test_yaw_rate_of_a_constant_turn() -> None:
    tick_s = 0.1
    rate = 0.3  # rad/s, crossing +-pi on the way
    yaw = (np.pi - 0.5 + rate * tick_s * np.arange(40) + np.pi) % (2 * np.pi) - np.pi
    present = np.ones((40, 1), dtype=bool)
    np.testing.assert_allclose(yaw_rates(yaw[:, None], present, tick_s), rate, atol=1e-9)
    present[20] = False  # a gap: neighbours use one side only, the absent tick is 0
    r = yaw_rates(yaw[:, None], present, tick_s)[:, 0]
    np.testing.assert_allclose(np.delete(r, 20), rate, atol=1e-9)
    assert r[20] == 0.0


def test_sumo_angle_to_yaw() -> None:
    # SUMO: degrees clockwise from north. North (0) is +y: yaw pi/2; east (90) is +x: yaw 0.
    np.testing.assert_allclose(yaw_from_sumo_angle(np.array([0.0, 90.0, 180.0, 45.0])),
                               [np.pi / 2, 0.0, -np.pi / 2, np.pi / 4], atol=1e-12)
    assert float(yaw_from_sumo_angle(270.0)) == pytest.approx(-np.pi)


def test_front_bumper_to_footprint_centre() -> None:
    # A 12 m bus heading north-east (SUMO angle 45): the centre is 6 m behind the front bumper.
    yaw = float(yaw_from_sumo_angle(45.0))
    c = footprint_centre_from_front(np.array([[100.0, 50.0]]), np.array([12.0]), np.array([yaw]))
    np.testing.assert_allclose(c, [[100.0 - 6.0 / np.sqrt(2), 50.0 - 6.0 / np.sqrt(2)]], atol=1e-12)
    # A 4 m car heading west (angle 270): centre 2 m east of the bumper.
    c = footprint_centre_from_front(np.array([[0.0, 0.0]]), np.array([4.0]), yaw_from_sumo_angle(270.0))
    np.testing.assert_allclose(c, [[2.0, 0.0]], atol=1e-12)


class _ScriptedBackend:
    """A backend whose actors come and go: checks record_run's bookkeeping."""

    name = "scripted"
    tick_s = 0.5

    def __init__(self) -> None:
        self.k = 0

    def ego_size_m(self) -> np.ndarray:
        return np.array([4.6, 1.85, 1.5])

    def step(self) -> Tick:
        k = self.k
        self.k += 1
        keys = ["b", "a"] if k < 2 else ["c", "a"]
        x = {"a": 1.0 * k, "b": 100.0 + k, "c": -5.0 - k}
        n = len(keys)
        return Tick(keys=keys, classes=np.array([{"a": 0, "b": 1, "c": 5}[kk] for kk in keys]),
                    size_m=np.ones((n, 3)), pose=np.array([[x[kk], 0.0, 0.0, 0.1 * k] for kk in keys]),
                    velocity_mps=np.zeros((n, 3)), ego_pose=np.array([2.0 * k, 0, 0, 0]),
                    ego_velocity_mps=np.array([4.0, 0, 0]))

    def static_world(self, extent_m: tuple[float, float, float, float]) -> StaticWorld:
        return StaticWorld(bounds_m=extent_m)

    def close(self) -> None:
        pass


def test_record_run_gathers_actors_by_first_appearance() -> None:
    run = record_run(_ScriptedBackend(), duration_s=1.5, seed=3)
    assert run.times_ns.tolist() == [0, 500_000_000, 1_000_000_000, 1_500_000_000]
    assert run.actor_ids.tolist() == [1, 2, 3]
    assert run.classes.tolist() == [0, 1, 5]  # a, b (sorted within tick 0), then c
    assert run.present.tolist() == [[True, True, False], [True, True, False], [True, False, True],
                                    [True, False, True]]
    np.testing.assert_allclose(run.pose[:, 0, 0], [0, 1, 2, 3])
    np.testing.assert_allclose(run.yaw_rate_rad_s[:, 0], 0.2)  # 0.1 rad per 0.5 s tick
    assert run.static_world.bounds_m == (-8.0, 0.0, 101.0, 0.0)
    s = run.state_at(750_000_000)  # between ticks 1 and 2: b leaves, c arrives: neither is in
    assert s.actor_ids.tolist() == [1]


@settings(max_examples=60, deadline=None)
@given(yaw0=st.floats(-np.pi, np.pi - 1e-9), turn=st.floats(-3.1, 3.1), alpha=st.floats(0.0, 1.0))
def test_yaw_interpolation_takes_the_short_way(yaw0: float, turn: float, alpha: float) -> None:
    yaw1 = float(wrap_angle(yaw0 + turn))
    got = float(interpolate_yaw(np.float64(yaw0), np.float64(yaw1), alpha))
    assert -np.pi <= got < np.pi
    # on the circle, the result is alpha of the way along the short arc
    assert abs(float(wrap_angle(got - (yaw0 + alpha * turn)))) < 1e-9
