"""Closed-form checks of the traffic interface: interpolation, yaw rates, SUMO conversions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.backend import (
    Tick,
    footprint_centre_from_front,
    record_run,
    smooth_vehicle_ticks,
    yaw_from_sumo_angle,
    yaw_rates,
)
from sim.state import StaticWorld, TrafficRun, central_tangents, hermite, interpolate_yaw, wrap_angle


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


def _sideways_stop(n_ticks: int = 12, dt: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """(T, 1, 4) poses and (T, 1, 3) velocities (the displacement over the tick before) of a
    vehicle at 30 m/s along x that drifts sideways at 0.66 m/s and stops drifting within one
    tick at tick 6 (SUMO's sublane model giving up a lane change), yaw near pi."""
    vy = np.where(np.arange(n_ticks) < 6, 0.66, 0.0)  # over the interval [k, k+1]
    xy = np.zeros((n_ticks, 2))
    xy[1:, 0] = np.cumsum(np.full(n_ticks - 1, 30.0 * dt))
    xy[1:, 1] = np.cumsum(vy[:-1] * dt)
    pose = np.zeros((n_ticks, 1, 4))
    pose[:, 0, :2] = xy
    pose[:, 0, 3] = wrap_angle(np.pi - 0.01 + 0.004 * np.arange(n_ticks))  # crosses +-pi
    vel = np.zeros((n_ticks, 1, 3))
    vel[1:, 0, :2] = np.diff(xy, axis=0) / dt
    vel[0, 0] = 30.0, 0.66, 0.0
    return pose, vel


def test_smoothing_halves_a_one_tick_velocity_step_and_keeps_velocity_the_displacement() -> None:
    dt = 0.1
    pose, vel = _sideways_stop(dt=dt)
    present = np.ones((len(pose), 1), dtype=bool)
    new_pose, new_vel = smooth_vehicle_ticks(pose, vel, present, np.array([True]), dt)
    second = lambda y: (y[2:] - 2 * y[1:-1] + y[:-2]) / dt**2  # noqa: E731
    before, after = np.abs(second(pose[:, 0, 1])).max(), np.abs(second(new_pose[:, 0, 1])).max()
    assert before == pytest.approx(6.6) and after == pytest.approx(3.3)  # the 0.66 m/s step, halved
    # a quarter of the second difference: 0.66 m/s x 0.1 s / 4 = 1.65 cm, at the step only
    moved = np.abs(new_pose[..., :2] - pose[..., :2]).max(axis=(1, 2))
    assert moved.max() == pytest.approx(0.0165) and np.flatnonzero(moved > 1e-12).tolist() == [6]
    np.testing.assert_allclose(new_pose[:, 0, 0], pose[:, 0, 0], atol=1e-12)  # constant along x: unchanged
    # velocity is still the displacement over the tick before; the first tick's (SUMO's speed) stays
    np.testing.assert_allclose(new_vel[1:, 0, :2], np.diff(new_pose[:, 0, :2], axis=0) / dt, atol=1e-9)
    np.testing.assert_array_equal(new_vel[0], vel[0])
    # a steady turn through +-pi: wrapped, and unchanged (its second difference is zero)
    np.testing.assert_allclose(wrap_angle(new_pose[:, 0, 3] - pose[:, 0, 3]), 0.0, atol=1e-12)
    assert np.all((-np.pi <= new_pose[..., 3]) & (new_pose[..., 3] < np.pi))


def test_smoothing_leaves_first_last_absent_and_unselected_ticks_alone() -> None:
    dt = 0.1
    pose, vel = _sideways_stop(dt=dt)
    two_pose, two_vel = np.concatenate([pose, pose], axis=1), np.concatenate([vel, vel], axis=1)
    present = np.ones((len(pose), 2), dtype=bool)
    present[5, 0] = False  # actor 0 absent at tick 5 (teleporting): ticks 4 and 6 have one neighbour
    new_pose, new_vel = smooth_vehicle_ticks(two_pose, two_vel, present, np.array([True, False]), dt)
    np.testing.assert_array_equal(new_pose[:, 1], two_pose[:, 1])  # not selected (a person)
    np.testing.assert_array_equal(new_vel[:, 1], two_vel[:, 1])
    np.testing.assert_array_equal(new_pose[[0, 4, 5, 6, -1], 0], two_pose[[0, 4, 5, 6, -1], 0])
    np.testing.assert_array_equal(new_vel[[5, 6], 0], two_vel[[5, 6], 0])  # no tick before: not moved
    np.testing.assert_array_equal(new_pose[:, 0], two_pose[:, 0])  # the step at tick 6 has no tick 5


class _SmoothedBackend(_ScriptedBackend):
    """The scripted backend with the SUMO recorder option, its ego accelerating sideways at one
    tick (so the filter moves it)."""

    smooth_vehicle_ticks = True

    def step(self) -> Tick:
        tick = super().step()
        k = self.k - 1
        return dataclasses.replace(tick, ego_pose=tick.ego_pose + np.array([0.0, 0.3 * max(k - 3, 0), 0, 0]))


def test_a_smoothed_backend_is_stepped_two_ticks_ahead_and_its_prefix_holds() -> None:
    backend = _SmoothedBackend()
    short = record_run(backend, duration_s=1.0, seed=3)
    assert backend.k == len(short.times_ns) + 2
    long = record_run(_SmoothedBackend(), duration_s=3.0, seed=3)
    n = len(short.times_ns)
    np.testing.assert_array_equal(long.pose[:n, :short.pose.shape[1]], short.pose)
    np.testing.assert_array_equal(long.tangent_mps[:n, :short.pose.shape[1]], short.tangent_mps)
    np.testing.assert_array_equal(long.ego_tangent_mps[:n], short.ego_tangent_mps)
    np.testing.assert_array_equal(long.ego_pose[:n], short.ego_pose)
    assert long.ego_pose[3, 1] == pytest.approx(0.3 / 4)  # the kink at tick 3, a quarter of it


@settings(max_examples=60, deadline=None)
@given(yaw0=st.floats(-np.pi, np.pi - 1e-9), turn=st.floats(-3.1, 3.1), alpha=st.floats(0.0, 1.0))
def test_yaw_interpolation_takes_the_short_way(yaw0: float, turn: float, alpha: float) -> None:
    yaw1 = float(wrap_angle(yaw0 + turn))
    got = float(interpolate_yaw(np.float64(yaw0), np.float64(yaw1), alpha))
    assert -np.pi <= got < np.pi
    # on the circle, the result is alpha of the way along the short arc
    assert abs(float(wrap_angle(got - (yaw0 + alpha * turn)))) < 1e-9


def _accelerating_run(n_ticks: int = 11, tick_ns: int = 100_000_000) -> tuple[TrafficRun, float, np.ndarray]:
    """One actor on a circle-free quadratic path, x = x0 + v0 t + a t^2 / 2 (a constant
    acceleration with a sideways part), recorded as SUMO records it (velocity: the displacement
    over the tick before); tangents left to TrafficRun (central differences)."""
    dt = tick_ns / 1e9
    t = np.arange(n_ticks) * dt
    v0, a = np.array([12.0, 0.5]), np.array([1.0, 2.0])
    xy = np.array([3.0, -1.0]) + t[:, None] * v0 + 0.5 * t[:, None] ** 2 * a
    pose = np.zeros((n_ticks, 1, 4))
    pose[:, 0, :2] = xy
    pose[:, 0, 3] = 0.1 + 0.05 * t  # turning at 0.05 rad/s
    vel = np.zeros((n_ticks, 1, 3))
    vel[1:, 0, :2] = np.diff(xy, axis=0) / dt
    vel[0, 0, :2] = v0
    present = np.ones((n_ticks, 1), dtype=bool)
    run = TrafficRun(
        backend="test", seed=0, tick_ns=tick_ns, times_ns=np.arange(n_ticks, dtype=np.int64) * tick_ns,
        actor_ids=np.array([1]), classes=np.array([0]), size_m=np.array([[4.5, 1.8, 1.5]]), present=present,
        pose=pose, velocity_mps=vel, yaw_rate_rad_s=yaw_rates(pose[..., 3], present, dt),
        ego_size_m=np.array([4.6, 1.85, 1.5]), ego_pose=pose[:, 0].copy(), ego_velocity_mps=vel[:, 0].copy(),
        ego_yaw_rate_rad_s=np.full(n_ticks, 0.05), static_world=StaticWorld())
    return run, dt, a


def test_constant_acceleration_is_interpolated_exactly_and_c1() -> None:
    """A cubic Hermite curve with central-difference tangents reproduces a quadratic path: positions,
    velocities and the acceleration between ticks are the closed form's (on the inner ticks, whose
    tangents are central), and the velocity is continuous across a tick (linear interpolation made
    it jump by a tick's change of velocity, a dt)."""
    run, dt, a = _accelerating_run()
    v0 = np.array([12.0, 0.5])
    for t_ns in (100_000_000, 137_000_000, 250_000_000, 512_345_678, 899_999_999):
        s = run.state_at(t_ns)
        t = t_ns / 1e9
        np.testing.assert_allclose(s.pose[0, :2], [3.0, -1.0] + v0 * t + 0.5 * a * t**2, atol=1e-9)
        np.testing.assert_allclose(s.velocity_mps[0, :2], v0 + a * t, atol=1e-9)
        np.testing.assert_allclose(s.ego_pose[:2], s.pose[0, :2], atol=1e-12)
        assert s.yaw_rate_rad_s[0] == pytest.approx(0.05, abs=1e-9)
        assert s.pose[0, 3] == pytest.approx(0.1 + 0.05 * t, abs=1e-12)
    # second differences at 30 Hz between the inner ticks: the acceleration itself
    h = 1 / 30
    ts = np.round(np.arange(0.2, 0.8, h) * 1e9).astype(np.int64)
    xy = np.array([run.state_at(int(t)).pose[0, :2] for t in ts])
    np.testing.assert_allclose((xy[2:] - 2 * xy[1:-1] + xy[:-2]) / h**2, np.broadcast_to(a, (len(ts) - 2, 2)),
                               atol=1e-4)
    # C1 at a tick: the velocity just before equals the velocity just after (and at) it
    before, at, after = (run.state_at(t).velocity_mps[0] for t in (499_999_999, 500_000_000, 500_000_001))
    np.testing.assert_allclose(before, at, atol=1e-6)
    np.testing.assert_allclose(after, at, atol=1e-6)
    # ... while the recorded velocity (the tick before's displacement) lags by half a tick
    np.testing.assert_allclose(run.velocity_mps[5, 0, :2], v0 + a * (0.5 - dt / 2), atol=1e-9)
    np.testing.assert_allclose(at[:2], v0 + a * 0.5, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(0, 9))
def test_on_a_tick_the_state_is_the_tick_to_the_bit(seed: int, k: int) -> None:
    """Whatever the motion, state_at(t_k) is tick k's pose (yaw included), tangent and yaw rate
    exactly: the radar and the cameras see the recorded poses at the ticks."""
    rng = np.random.default_rng(seed)
    run = _constant_velocity_run(np.array([[20.0, 0.0, 0.0], [-3.0, 4.0, 0.0]]))
    pose = run.pose + rng.normal(0.0, 0.3, run.pose.shape)
    pose[..., 3] = wrap_angle(pose[..., 3] * 10.0)
    run = TrafficRun(**{**run.__dict__, "pose": pose, "tangent_mps": None, "ego_tangent_mps": None,
                        "yaw_rate_rad_s": rng.normal(0.0, 1.0, run.yaw_rate_rad_s.shape)})
    s = run.state_at(int(run.times_ns[k]))
    assert s.pose.tobytes() == run.pose[k].tobytes()
    assert s.velocity_mps.tobytes() == run.tangent_mps[k].tobytes()
    assert s.yaw_rate_rad_s.tobytes() == run.yaw_rate_rad_s[k].tobytes()
    assert s.ego_pose.tobytes() == run.ego_pose[k].tobytes()
    # and between ticks the yaw goes the short way round, staying in [-pi, pi)
    mid = run.state_at(int(run.times_ns[k]) + 50_000_000)
    assert np.all(mid.pose[:, 3] >= -np.pi) and np.all(mid.pose[:, 3] < np.pi)


def test_central_tangents_and_their_one_sided_ends() -> None:
    x = np.array([0.0, 1.0, 3.0, 6.0, 10.0, 15.0])[:, None]  # displacements 1, 2, 3, 4, 5 per 0.5 s
    present = np.array([True, True, True, False, True, True])
    got = central_tangents(x, present, np.full((6, 1), -9.0), 0.5)[:, 0]
    # central where both neighbours are there; one-sided next to the gap and at the ends; the
    # recorded velocity (-9) nowhere, as every tick has a neighbour
    np.testing.assert_allclose(got, [2.0, 3.0, 4.0, -9.0, 10.0, 10.0])
    alone = central_tangents(x[:1], present[:1], np.full((1, 1), -9.0), 0.5)
    assert alone[0, 0] == -9.0


def test_hermite_ends_and_derivative() -> None:
    p0, m0, p1, m1 = np.array([1.0]), np.array([2.0]), np.array([4.0]), np.array([-1.0])
    value, rate = hermite(p0, m0, p1, m1, 0.0, 0.5)
    assert value.tobytes() == p0.tobytes() and rate[0] == pytest.approx(2.0)
    value, rate = hermite(p0, m0, p1, m1, 1.0, 0.5)
    assert value[0] == pytest.approx(4.0) and rate[0] == pytest.approx(-1.0)
    eps = 1e-6  # the derivative is the value's, per second
    v_lo, _ = hermite(p0, m0, p1, m1, 0.3 - eps, 0.5)
    v_hi, _ = hermite(p0, m0, p1, m1, 0.3 + eps, 0.5)
    _, rate = hermite(p0, m0, p1, m1, 0.3, 0.5)
    assert rate[0] == pytest.approx((v_hi[0] - v_lo[0]) / (2 * eps * 0.5), rel=1e-6)


def test_record_run_takes_the_last_ticks_tangent_with_the_look_ahead() -> None:
    """record_run steps one tick further than it keeps: the last kept tick's tangent is central,
    so a shorter run's tangents are the first of a longer one's."""
    short = record_run(_ScriptedBackend(), duration_s=1.0, seed=3)
    long = record_run(_ScriptedBackend(), duration_s=1.5, seed=3)
    n = len(short.times_ns)
    np.testing.assert_array_equal(short.ego_tangent_mps, long.ego_tangent_mps[:n])
    np.testing.assert_array_equal(short.tangent_mps[:, 0], long.tangent_mps[:n, 0])
    np.testing.assert_allclose(short.tangent_mps[:, 0, 0], 2.0)  # "a" moves 1 m per 0.5 s tick
    np.testing.assert_allclose(short.ego_tangent_mps[:, 0], 4.0)
