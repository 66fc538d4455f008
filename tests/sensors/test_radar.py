"""The radar model (sensors.radar): coverage, the 64-target cap, range rates against closed-form
truth, clutter, dropout and false-alarm rates, shadowing, merging (with Doppler), ghosts, the
truth per target and per merged return, stack_scans, determinism."""

from __future__ import annotations

import dataclasses
from math import erf, sqrt

import numpy as np
import pytest

from rvd.errors import ConfigError
from sensors import radar
from sensors.radar import TRUTH_FALSE_ALARM, TRUTH_GHOST, TRUTH_STATIC_CLUTTER, RadarModel, scan_rng
from sensors.radar_config import BeamSettings, RadarSettings
from sensors.rig import RADAR_POSITION_M, RigConfig, build_rig
from sim.state import ACTOR_CLASSES, ROADSIDE_KINDS, StaticWorld, WorldState

RIG = build_rig(RigConfig(scale=0.5))
EMPTY = StaticWorld()
#: No ghosts, no false alarms: only real returns.
QUIET = {"mirror_ghost_probability": 0.0, "double_ghost_probability": 0.0,
         "medium": dataclasses.replace(RadarSettings().medium, false_alarms_per_scan=0.0),
         "long": dataclasses.replace(RadarSettings().long, false_alarms_per_scan=0.0)}
#: Crowded: many false alarms and no shadowing, so more than 64 candidates reach the cap.
CROWDED = {"threshold_snr_db": 0.0, "shadowed_detection_probability": 1.0,
           "medium": dataclasses.replace(RadarSettings().medium, false_alarms_per_scan=40.0),
           "long": dataclasses.replace(RadarSettings().long, false_alarms_per_scan=40.0)}




def world(x_m, y_m, *, yaw_rad=0.0, speed_mps=0.0, classes=None, size_m=(4.5, 1.8, 1.5), yaw_rate_rad_s=0.0,
          ego_pose=(0.0, 0.0, 0.0, 0.0), ego_speed_mps=0.0, ego_yaw_rate_rad_s=0.0, t_ns=0) -> WorldState:
    """Actors at (x_m, y_m) heading ``yaw_rad`` at ``speed_mps``; the ego moving along its heading."""
    x, y, yaw, speed, yaw_rate = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in
                                                      (x_m, y_m, yaw_rad, speed_mps, yaw_rate_rad_s)))
    n = x.shape[0]
    cls = np.zeros(n, dtype=np.int64) if classes is None else np.asarray(classes, dtype=np.int64)
    ego_yaw = ego_pose[3]
    return WorldState(
        t_ns=t_ns, actor_ids=np.arange(n, dtype=np.int64) + 100, classes=cls,
        size_m=np.tile(np.asarray(size_m, dtype=np.float64), (n, 1)),
        pose=np.column_stack([x, y, np.zeros(n), yaw]),
        velocity_mps=np.column_stack([speed * np.cos(yaw), speed * np.sin(yaw), np.zeros(n)]),
        yaw_rate_rad_s=yaw_rate.copy(), ego_size_m=np.array([4.6, 1.9, 1.5]),
        ego_pose=np.asarray(ego_pose, dtype=np.float64),
        ego_velocity_mps=np.array([ego_speed_mps * np.cos(ego_yaw), ego_speed_mps * np.sin(ego_yaw), 0.0]),
        ego_yaw_rate_rad_s=float(ego_yaw_rate_rad_s))


def random_traffic(n: int, seed: int, **ego) -> WorldState:
    """``n`` cars on a 5-lane road around the ego, both directions."""
    r = np.random.default_rng(seed)
    lane = r.integers(-2, 3, n)
    yaw = np.where(lane < 0, np.pi, 0.0)
    return world(r.uniform(-40.0, 200.0, n), lane * 3.6 + r.normal(0.0, 0.2, n), yaw_rad=yaw,
                 speed_mps=r.uniform(10.0, 35.0, n), classes=r.integers(0, len(ACTOR_CLASSES), n), **ego)


def roadside(length_m: float = 2000.0, rails: bool = True, poles: int = 40) -> StaticWorld:
    """Guard rails at y = +-9 m along world x, poles at y = 11 m every 50 m, signs at y = -11 m."""
    kinds, pose, size = [], [], []
    if rails:
        for y in (9.0, -9.0):
            kinds.append(ROADSIDE_KINDS.index("guard_rail"))
            pose.append([0.0, y, 0.0, 0.0])
            size.append([length_m, 0.3, 0.8])
    for i in range(poles):
        kinds.append(ROADSIDE_KINDS.index("pole"))
        pose.append([-500.0 + 50.0 * i, 11.0, 0.0, 0.0])
        size.append([0.3, 0.3, 8.0])
    for i in range(poles // 4):
        kinds.append(ROADSIDE_KINDS.index("sign"))
        pose.append([-475.0 + 100.0 * i, -11.0, 0.0, 0.0])
        size.append([0.1, 2.0, 3.0])
    return StaticWorld(object_kinds=np.array(kinds, dtype=np.int64), object_pose=np.array(pose).reshape(-1, 4),
                       object_size_m=np.array(size).reshape(-1, 3))


def model(static: StaticWorld = EMPTY, seed: int = 3, **changes) -> RadarModel:
    return RadarModel(RadarSettings(**changes), RIG.radar, static, seed=seed)


def scans(m: RadarModel, w: WorldState, n: int, first: int = 0) -> list[radar.RadarScan]:
    return [m.scan(dataclasses.replace(w, t_ns=w.t_ns + 50_000_000 * i), m.scan_rng(first + i)) for i in range(n)]


def sensor_truth(w: WorldState) -> tuple[np.ndarray, np.ndarray]:
    """The radar's position and velocity in the world, written out independently of the model."""
    x, y, z, yaw = w.ego_pose
    mx, my, mz = RADAR_POSITION_M
    arm = np.array([np.cos(yaw) * mx - np.sin(yaw) * my, np.sin(yaw) * mx + np.cos(yaw) * my])
    pos = np.array([x + arm[0], y + arm[1], z + mz])
    vel = w.ego_velocity_mps + w.ego_yaw_rate_rad_s * np.array([-arm[1], arm[0], 0.0])
    return pos, vel


def nearest_point_brute_force(sensor_xy: np.ndarray, pose: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Nearest point of a footprint rectangle to the sensor by dense sampling of its outline."""
    t = np.linspace(-0.5, 0.5, 4001)
    ln, wd = size[0], size[1]
    local = np.concatenate([np.column_stack([t * ln, np.full_like(t, s * wd / 2)]) for s in (-1, 1)]
                           + [np.column_stack([np.full_like(t, s * ln / 2), t * wd]) for s in (-1, 1)])
    c, s = np.cos(pose[3]), np.sin(pose[3])
    pts = pose[:2] + local @ np.array([[c, s], [-s, c]])
    return pts[np.argmin(np.hypot(*(pts - sensor_xy).T))], local[np.argmin(np.hypot(*(pts - sensor_xy).T))]


# --------------------------------------------------------------------------- coverage and the cap


def test_every_target_lies_inside_its_beam_and_no_beam_exceeds_64() -> None:
    # Dense traffic, clutter, ghosts and false alarms, with a low threshold so the cap bites.
    m = model(roadside(), **CROWDED, mirror_ghost_probability=0.5, double_ghost_probability=0.5)
    counts = []
    for i, s in enumerate(scans(m, random_traffic(300, seed=1, ego_speed_mps=20.0), 10)):
        assert s.t_ns == 50_000_000 * i
        for b, beam in enumerate(RadarSettings().beams):
            sel = s.beam == b
            counts.append(int(sel.sum()))
            assert np.all(np.abs(s.azimuth_rad[sel]) <= np.deg2rad(beam.half_fov_deg))
            assert np.all(s.range_m[sel] <= beam.max_range_m)
            assert np.all(s.range_m[sel] >= 0.5)
        assert set(np.unique(s.beam)) <= {0, 1}
        assert s.truth_source.dtype == np.int64
        kinds = set(np.unique(s.truth_source[s.truth_source < 0]))
        assert kinds <= {TRUTH_STATIC_CLUTTER, TRUTH_GHOST, TRUTH_FALSE_ALARM}
    assert max(counts) == 64  # the cap was reached, and never passed


def test_the_cap_keeps_the_strongest() -> None:
    w = random_traffic(300, seed=2, ego_speed_mps=20.0)
    capped = model(roadside(), **CROWDED).scan(w, scan_rng(5, 0))
    wide = {b: dataclasses.replace(CROWDED[b], max_targets=1024) for b in ("medium", "long")}
    full = model(roadside(), **{**CROWDED, **wide}).scan(w, scan_rng(5, 0))
    for b in (0, 1):
        amp_full = np.sort(full.amplitude_db[full.beam == b])[::-1]
        assert amp_full.shape[0] > 64
        np.testing.assert_array_equal(np.sort(capped.amplitude_db[capped.beam == b])[::-1], amp_full[:64])
        assert np.all(np.diff(capped.range_m[capped.beam == b]) >= 0)  # reported in range order


# --------------------------------------------------------------------------- range rate against truth


def test_actor_range_rate_is_the_relative_radial_velocity() -> None:
    # Well separated cars (no merging, no shadowing), an ego that turns and is rotated in the world.
    n = 12
    r = np.random.default_rng(0)
    ego_pose = (30.0, -20.0, 0.0, 0.4)
    rng_m = np.linspace(15.0, 150.0, n)
    az = np.where(rng_m < 55.0, r.uniform(-0.6, 0.6, n), r.uniform(-0.12, 0.12, n))
    az[::2] *= -1
    x = ego_pose[0] + rng_m * np.cos(ego_pose[3] + az)
    y = ego_pose[1] + rng_m * np.sin(ego_pose[3] + az)
    w = world(x, y, yaw_rad=r.uniform(-np.pi, np.pi, n), speed_mps=r.uniform(0.0, 30.0, n),
              yaw_rate_rad_s=r.uniform(-0.3, 0.3, n), ego_pose=ego_pose, ego_speed_mps=22.0,
              ego_yaw_rate_rad_s=0.25, classes=np.full(n, ACTOR_CLASSES.index("truck")))
    st = RadarSettings(**QUIET, dropout_probability=0.0)
    m = RadarModel(st, RIG.radar, EMPTY, seed=1)
    s_pos, s_vel = sensor_truth(w)
    expected = {}
    for i in range(n):
        p_xy, offset = nearest_point_brute_force(s_pos[:2], w.pose[i], w.size_m[i])
        c, s = np.cos(w.pose[i, 3]), np.sin(w.pose[i, 3])
        off_world = np.array([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]])
        v = w.velocity_mps[i] + w.yaw_rate_rad_s[i] * np.array([-off_world[1], off_world[0], 0.0])
        p = np.array([p_xy[0], p_xy[1], 0.75])
        u = (p - s_pos) / np.linalg.norm(p - s_pos)
        expected[int(w.actor_ids[i])] = (np.linalg.norm(p - s_pos), float(u @ (v - s_vel)))
    res_rr, res_r, seen = [], [], set()
    for s in scans(m, w, 40):
        actor = s.truth_source >= 0
        for aid, r_m, rr in zip(s.truth_source[actor], s.range_m[actor], s.range_rate_mps[actor], strict=True):
            seen.add(int(aid))
            res_r.append(r_m - expected[int(aid)][0])
            res_rr.append(rr - expected[int(aid)][1])
    res_rr, res_r = np.array(res_rr), np.array(res_rr and res_r)
    assert len(seen) == n
    assert np.max(np.abs(res_rr)) < 5 * 0.12 + 0.01  # the brute-force point is good to ~1 cm
    assert abs(res_rr.mean()) < 0.03 and 0.09 < res_rr.std() < 0.15
    assert abs(res_r.mean()) < 0.1 and 0.4 < res_r.std() < 0.6


def test_stationary_clutter_has_minus_the_ego_radial_speed() -> None:
    w = world(np.zeros(0), np.zeros(0), ego_pose=(0.0, 0.5, 0.0, 0.05), ego_speed_mps=27.0,
              ego_yaw_rate_rad_s=-0.1)
    static = roadside(rails=False, poles=40)
    m = model(static, **QUIET)
    s_pos, s_vel = sensor_truth(w)
    res = []
    for s in scans(m, dataclasses.replace(w, t_ns=0), 30):
        sel = s.truth_source == TRUTH_STATIC_CLUTTER
        p = static.object_pose[s.truth_object[sel], :3].copy()
        p[:, 2] = 0.75
        u = (p - s_pos) / np.linalg.norm(p - s_pos, axis=1, keepdims=True)
        res.append(s.range_rate_mps[sel] - (-(u @ s_vel)))
    res = np.concatenate(res)
    assert res.shape[0] > 60
    assert np.max(np.abs(res)) < 5 * 0.12
    assert 0.09 < res.std() < 0.15


def test_the_radar_model_and_the_labelling_share_one_lever_arm() -> None:
    """The velocity the model gives the radar (world frame) is, in the ego frame, what the labelling's
    ego-motion subtraction assumes: v_s = v_ego + omega z x r_mount, written once."""
    from rvd.labelling.radar_channels import radar_velocity_ego

    w = world(np.zeros(0), np.zeros(0), ego_pose=(3.0, -1.0, 0.0, 0.7), ego_speed_mps=20.0, ego_yaw_rate_rad_s=0.3)
    _, s_vel, _ = model().sensor_state(w)
    np.testing.assert_allclose(s_vel, sensor_truth(w)[1], atol=1e-12)
    yaw = w.ego_pose[3]
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    v_ego = R.T @ np.asarray(w.ego_velocity_mps)
    in_ego = radar_velocity_ego(v_ego[None], [w.ego_yaw_rate_rad_s], RIG.radar.T_ego_from_sensor_array[:3, 3])[0]
    np.testing.assert_allclose(R @ in_ego, s_vel, atol=1e-12)
    assert abs(s_vel[1] - w.ego_velocity_mps[1]) > 0.1  # the lever arm is really there


# --------------------------------------------------------------------------- rates


def _binomial_ok(k: int, n: int, p: float, sigmas: float = 4.0) -> bool:
    return abs(k - n * p) <= sigmas * sqrt(n * p * (1 - p)) + 1


def test_dropout_rate_matches_its_parameter_and_spares_stationary_actors() -> None:
    # A strong car 30 m ahead, no fluctuation: only dropout can lose it.
    common = dict(**QUIET, rcs_fluctuation_db=0.0, dropout_probability=0.2)
    n = 1500
    for speed, p_loss in ((25.0, 0.2), (0.0, 0.0)):
        m = model(**common)
        seen = sum(int(np.any((s.truth_source == 100) & (s.beam == 1)))
                   for s in scans(m, world(30.0, 0.0, speed_mps=speed), n))
        assert _binomial_ok(n - seen, n, p_loss), (speed, n - seen)


def test_dropout_bursts_follow_their_schedule() -> None:
    bursts = radar.RadarSettings().dropout_bursts
    bursts = dataclasses.replace(bursts, enabled=True, rate_per_min=12.0, duration_s=2.0, drop_probability=0.9)
    m = model(**QUIET, rcs_fluctuation_db=0.0, dropout_probability=0.1, dropout_bursts=bursts)
    w = world(30.0, 0.0, speed_mps=20.0)
    windows = np.array([m.in_dropout_burst(int(k * 2e9)) for k in range(3000)])
    assert _binomial_ok(int(windows.sum()), 3000, 12.0 * 2.0 / 60.0)
    assert m.in_dropout_burst(int(4e9)) == m.in_dropout_burst(int(5.9e9))  # one window, one state
    out = scans(m, w, 2400)
    in_burst = np.array([m.in_dropout_burst(s.t_ns) for s in out])
    seen = np.array([np.any((s.truth_source == 100) & (s.beam == 1)) for s in out])
    assert 200 < in_burst.sum() < 2200
    assert _binomial_ok(int(seen[in_burst].sum()), int(in_burst.sum()), 0.9 * 0.1)
    assert _binomial_ok(int(seen[~in_burst].sum()), int((~in_burst).sum()), 0.9)
    assert not model(**QUIET).in_dropout_burst(int(4e9))  # off by default


def test_false_alarm_rates_match_their_parameters() -> None:
    m = model()
    w = world(np.zeros(0), np.zeros(0), ego_speed_mps=5.0)
    n = 3000
    out = scans(m, w, n)
    fa = [np.concatenate([s.range_rate_mps[(s.truth_source == TRUTH_FALSE_ALARM) & (s.beam == b)] for s in out])
          for b in (0, 1)]
    for b, lam in ((0, 1.0), (1, 0.5)):
        assert abs(fa[b].shape[0] / n - lam) < 4 * sqrt(lam / n)
    rr = np.concatenate(fa)
    high = np.abs(rr) >= 15.0
    assert _binomial_ok(int(high.sum()), rr.shape[0], 0.25)
    assert np.all(np.abs(rr[high]) <= 60.0)
    assert np.any(rr[high] > 0) and np.any(rr[high] < 0)
    # The others look like ground clutter: -5 cos(az) m/s, spread 1 m/s.
    assert np.all(np.abs(rr[~high] + 4.3) < 5.5)
    assert rr[~high].mean() < -3.0
    assert all(np.all(s.truth_source == TRUTH_FALSE_ALARM) for s in out)
    assert all(np.all(s.truth_object == -1) for s in out)


def test_detection_probability_follows_the_radar_equation() -> None:
    # A stationary car on the long beam's axis: P_d = Phi((SNR - threshold) / sigma), SNR - thr =
    # 40 log10(R_det / R); with R_det = 100 m, at 100 m P_d = 0.5; at 79.43 m (+4 dB = 1 sigma) 0.841.
    long = dataclasses.replace(RadarSettings().long, detection_range_m=100.0, false_alarms_per_scan=0.0)
    n = 1200
    for rng_m, p in ((100.0, 0.5), (100.0 / 10 ** 0.1, 0.5 * (1 + erf(1 / sqrt(2)))), (175.0 / 1.0, None)):
        x = rng_m + 2.25 + RADAR_POSITION_M[0]  # the nearest point (the rear) at rng_m from the radar
        m = model(**{**QUIET, "long": long}, dropout_probability=0.0)
        seen = sum(int(np.any((s.truth_source == 100) & (s.beam == 1))) for s in scans(m, world(x, 0.0), n))
        if p is None:
            assert seen == 0  # beyond max_range_m
        else:
            assert _binomial_ok(seen, n, p), (rng_m, seen / n, p)


def test_pedestrians_fade_sooner_than_trucks() -> None:
    n = 300
    seen = {}
    for name in ("pedestrian", "truck"):
        w = world(120.0, 0.0, classes=[ACTOR_CLASSES.index(name)])
        seen[name] = sum(int(np.any(s.truth_source == 100)) for s in scans(model(**QUIET), w, n))
    assert seen["pedestrian"] < 0.3 * n < 0.95 * n < seen["truck"]


# --------------------------------------------------------------------------- shadowing, merging, ghosts


def test_a_car_hidden_behind_another_is_seldom_seen() -> None:
    n = 1000
    w = world([25.0, 45.0], [0.0, 0.0], speed_mps=0.0)
    m = model(**QUIET, rcs_fluctuation_db=0.0)
    out = scans(m, w, n)
    front = sum(int(np.any((s.truth_source == 100) & (s.beam == 1))) for s in out)
    behind = sum(int(np.any((s.truth_source == 101) & (s.beam == 1))) for s in out)
    assert front == n
    assert _binomial_ok(behind, n, 0.1)
    # Side by side in different lanes neither shadows the other.
    out = scans(m, world([25.0, 45.0], [0.0, 3.6]), 50)
    assert all(np.any(s.truth_source == 101) for s in out)


def test_returns_closer_than_the_resolution_merge() -> None:
    long = dataclasses.replace(RadarSettings().long, false_alarms_per_scan=0.0)
    m = model(**{**QUIET, "long": long}, rcs_fluctuation_db=0.0, range_noise_m=0.0, range_rate_noise_mps=0.0)
    # Two stationary poles 0.5 m apart in range at 100 m: one target, between the two, with summed power.
    ids = [ROADSIDE_KINDS.index("pole")] * 2
    static = StaticWorld(object_kinds=np.array(ids), object_pose=np.array([[100.0, 0.0, 0, 0], [100.5, 0.0, 0, 0]]),
                         object_size_m=np.array([[0.3, 0.3, 4.0]] * 2))
    m = RadarModel(m.settings, RIG.radar, static, seed=9)
    s = m.scan(world(np.zeros(0), np.zeros(0)), scan_rng(9, 0))
    long_t = s.beam == 1
    assert long_t.sum() == 1
    assert 100.0 - RADAR_POSITION_M[0] - 0.1 < s.range_m[long_t][0] < 100.5 - RADAR_POSITION_M[0] + 0.1
    # 20 m apart they are resolved.
    static = dataclasses.replace(static, object_pose=np.array([[100.0, 0.0, 0, 0], [120.0, 0.0, 0, 0]]))
    s = RadarModel(m.settings, RIG.radar, static, seed=9).scan(world(np.zeros(0), np.zeros(0)), scan_rng(9, 0))
    assert (s.beam == 1).sum() == 2


def test_ghosts_mirror_through_the_guard_rail_and_double_the_range() -> None:
    static = roadside(rails=True, poles=0)
    w = world(40.0, 3.0, speed_mps=15.0, ego_speed_mps=25.0)
    m = model(static, mirror_ghost_probability=1.0, double_ghost_probability=0.0, rcs_fluctuation_db=0.0,
              ghost_loss_db=0.0, dropout_probability=0.0, static_rcs_dbsm={"guard_rail": -40.0})
    s_pos, s_vel = sensor_truth(w)
    # The rail at y = 9: the mirror image of the rear-centre point (37.75, 3) is at (37.75, 15).
    p = np.array([37.75, 15.0, 0.75])
    expected_r = np.linalg.norm(p - s_pos)
    expected_rr = float((p - s_pos) @ (np.array([15.0, 0.0, 0.0]) - s_vel)) / expected_r
    ghosts = [s for s in scans(m, w, 20) if np.any(s.truth_source == TRUTH_GHOST)]
    assert len(ghosts) >= 18
    for s in ghosts:
        g = (s.truth_source == TRUTH_GHOST) & (s.beam == 0)
        assert np.all(s.truth_object[g] == 100)
        assert np.all(np.abs(s.range_m[g] - expected_r) < 2.5)
        assert np.all(np.abs(s.range_rate_mps[g] - expected_rr) < 1.0)
        assert np.all(s.azimuth_rad[g] > 0.2)  # beyond the rail, to the left
    m = model(mirror_ghost_probability=0.0, double_ghost_probability=1.0, rcs_fluctuation_db=0.0, ghost_loss_db=0.0,
              dropout_probability=0.0)
    for s in scans(m, world(60.0, 0.0, speed_mps=35.0, ego_speed_mps=25.0), 10):
        real = (s.truth_source == 100) & (s.beam == 1)
        ghost = (s.truth_source == TRUTH_GHOST) & (s.beam == 1)
        assert real.sum() == 1 and ghost.sum() == 1
        assert abs(s.range_m[ghost][0] - 2 * s.range_m[real][0]) < 3.0
        assert abs(s.range_rate_mps[ghost][0] - 2 * s.range_rate_mps[real][0]) < 1.0


def test_a_car_beside_a_guard_rail_keeps_its_own_range_rate() -> None:
    # A car 100 m ahead, 25 m/s faster than the ego, beside a guard rail: its nearest point (the rear
    # face, y = 1.4) and the rail point at (102.8, 3.5) are 0.55 m apart in range and 1.2 deg in
    # azimuth, inside one long-beam range-azimuth cell (1.5 m, 2 deg), equally bright.
    rail = StaticWorld(object_kinds=np.array([ROADSIDE_KINDS.index("guard_rail")]),
                       object_pose=np.array([[100.8, 3.5, 0.0, 0.0]]), object_size_m=np.array([[40.0, 0.3, 0.8]]))
    w = world(RADAR_POSITION_M[0] + 100.0 + 2.25, 2.3, speed_mps=35.0, ego_speed_mps=10.0)
    s_pos, s_vel = sensor_truth(w)
    car_p = np.array([RADAR_POSITION_M[0] + 100.0, 1.4, 0.75])
    car_r = np.linalg.norm(car_p - s_pos)
    car_rr = float((car_p - s_pos) @ (w.velocity_mps[0] - s_vel)) / car_r
    car_az = np.arctan2(car_p[1] - s_pos[1], car_p[0] - s_pos[0])
    assert car_rr > 24.9
    exact = {"medium": dataclasses.replace(QUIET["medium"], azimuth_noise_deg=0.0),
             "long": dataclasses.replace(QUIET["long"], azimuth_noise_deg=0.0)}
    common = {**QUIET, **exact, "range_noise_m": 0.0, "range_rate_noise_mps": 0.0, "rcs_fluctuation_db": 0.0,
              "dropout_probability": 0.0, "shadowed_detection_probability": 1.0, "static_rcs_spread_db": 0.0,
              "static_rcs_dbsm": {"guard_rail": 10.0}}

    def near_car(s: radar.RadarScan) -> int:
        return int(np.argmin(np.abs(s.range_m - car_r) + np.abs(s.azimuth_rad - car_az)))

    # The default resolves the two by Doppler: the car keeps its range rate, the rail is stationary.
    assert RadarSettings().merge_range_rate_resolution_mps == 0.25
    for s in scans(model(rail, **common), w, 5):
        i = near_car(s)
        assert s.truth_source[i] == 100 and abs(s.range_rate_mps[i] - car_rr) < 1e-9
        assert abs(s.true_range_rate_mps[i] - car_rr) < 1e-9 and abs(s.true_range_m[i] - car_r) < 1e-9
        clutter = np.flatnonzero(s.truth_source == TRUTH_STATIC_CLUTTER)
        assert clutter.shape[0] == 10  # every rail point (4 m apart, resolved in range)
        p = np.column_stack([82.8 + 4.0 * np.arange(10), np.full(10, 3.5), np.full(10, 0.4)])
        u = (p - s_pos) / np.linalg.norm(p - s_pos, axis=1, keepdims=True)
        np.testing.assert_allclose(np.sort(s.range_m[clutter]), np.linalg.norm(p - s_pos, axis=1), atol=1e-9)
        np.testing.assert_allclose(s.range_rate_mps[clutter][np.argsort(s.range_m[clutter])], -(u @ s_vel),
                                   atol=1e-9)
        assert s.n_merged == 0
    # Range and azimuth alone (the old rule) merge the rail point into the car: a mixed range rate.
    for s in scans(model(rail, **common, merge_range_rate_resolution_mps=0.0), w, 5):
        i = near_car(s)
        assert s.truth_source[i] == 100 and abs(s.true_range_rate_mps[i] - car_rr) < 1e-9
        assert abs(s.range_rate_mps[i] - car_rr) > 15.0
        assert (s.truth_source == TRUTH_STATIC_CLUTTER).sum() == 9
        np.testing.assert_array_equal(s.merged_target, [i])
        assert s.merged_truth_source[0] == TRUTH_STATIC_CLUTTER and s.merged_truth_object[0] == 0
        assert abs(s.merged_true_range_rate_mps[0] - car_rr) > 30.0


# --------------------------------------------------------------------------- truth per target


#: No noise anywhere: reported values are the noise-free ones (merged means for merged targets).
NOISELESS = {"range_noise_m": 0.0, "range_rate_noise_mps": 0.0,
             "medium": dataclasses.replace(RadarSettings().medium, azimuth_noise_deg=0.0),
             "long": dataclasses.replace(RadarSettings().long, azimuth_noise_deg=0.0)}


def nearest_box_point(sensor_xy: np.ndarray, pose: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact nearest point of a footprint rectangle (world xy) and its offset from the centre (world)."""
    c, s = np.cos(pose[3]), np.sin(pose[3])
    R = np.array([[c, -s], [s, c]])  # world from box
    local = R.T @ (sensor_xy - pose[:2])
    local = np.clip(local, -0.5 * size[:2], 0.5 * size[:2])
    return pose[:2] + R @ local, R @ local


def test_actor_truth_is_the_noise_free_return_and_reported_minus_true_is_the_noise() -> None:
    n = 12
    r = np.random.default_rng(7)
    ego_pose = (-15.0, 40.0, 0.0, -0.7)
    rng_m = np.linspace(12.0, 150.0, n)
    az = np.where(rng_m < 55.0, r.uniform(-0.6, 0.6, n), r.uniform(-0.12, 0.12, n))
    az[1::2] *= -1
    w = world(ego_pose[0] + rng_m * np.cos(ego_pose[3] + az), ego_pose[1] + rng_m * np.sin(ego_pose[3] + az),
              yaw_rad=r.uniform(-np.pi, np.pi, n), speed_mps=r.uniform(0.0, 30.0, n),
              yaw_rate_rad_s=r.uniform(-0.4, 0.4, n), ego_pose=ego_pose, ego_speed_mps=18.0,
              ego_yaw_rate_rad_s=-0.3, classes=np.full(n, ACTOR_CLASSES.index("truck")))
    s_pos, s_vel = sensor_truth(w)
    truth = {}
    for i in range(n):
        p_xy, off = nearest_box_point(s_pos[:2], w.pose[i], w.size_m[i])
        brute, _ = nearest_point_brute_force(s_pos[:2], w.pose[i], w.size_m[i])
        assert np.linalg.norm(p_xy - brute) < 0.01
        p = np.array([p_xy[0], p_xy[1], 0.75])
        v = w.velocity_mps[i] + w.yaw_rate_rad_s[i] * np.array([-off[1], off[0], 0.0])  # lever arm on the actor
        d = p - s_pos
        c, s = np.cos(ego_pose[3]), np.sin(ego_pose[3])
        truth[int(w.actor_ids[i])] = (np.linalg.norm(d), np.arctan2(-s * d[0] + c * d[1], c * d[0] + s * d[1]),
                                      float(d @ (v - s_vel)) / np.linalg.norm(d))
    m = model(**QUIET, dropout_probability=0.0)
    res: dict[str, list] = {"r": [], "rr": [], "az0": [], "az1": []}
    seen = set()
    for sc in scans(m, w, 200):
        assert sc.n_merged == 0  # well separated
        for k in np.flatnonzero(sc.truth_source >= 0):
            t = truth[int(sc.truth_source[k])]
            seen.add(int(sc.truth_source[k]))
            assert abs(sc.true_range_m[k] - t[0]) < 1e-9
            assert abs(sc.true_azimuth_rad[k] - t[1]) < 1e-9
            assert abs(sc.true_range_rate_mps[k] - t[2]) < 1e-9
            res["r"].append(sc.range_m[k] - sc.true_range_m[k])
            res["rr"].append(sc.range_rate_mps[k] - sc.true_range_rate_mps[k])
            res[f"az{sc.beam[k]}"].append(sc.azimuth_rad[k] - sc.true_azimuth_rad[k])
    assert len(seen) == n
    st = RadarSettings()
    sigmas = {"r": st.range_noise_m, "rr": st.range_rate_noise_mps,
              "az0": np.deg2rad(st.medium.azimuth_noise_deg), "az1": np.deg2rad(st.long.azimuth_noise_deg)}
    for key, sigma in sigmas.items():
        x = np.array(res[key])
        assert x.shape[0] > 400, key
        assert abs(x.mean()) < 4 * sigma / np.sqrt(x.shape[0]), key
        assert 0.85 < x.std() / sigma < 1.15, (key, x.std() / sigma)  # ~4.5 standard errors


def busy_scans(n: int, **changes) -> tuple[WorldState, StaticWorld, list[radar.RadarScan]]:
    """Dense traffic, a finely sampled guard rail, ghosts: many returns merge."""
    static = roadside()
    w = random_traffic(200, seed=8, ego_speed_mps=22.0, ego_yaw_rate_rad_s=0.02)
    m = model(static, guard_rail_spacing_m=0.5, mirror_ghost_probability=0.3, double_ghost_probability=0.2,
              **changes)
    return w, static, scans(m, w, n)


@pytest.mark.parametrize("res_rr", [0.25, 0.0])
def test_merged_returns_point_to_reported_targets_and_come_from_the_scene(res_rr: float) -> None:
    w, static, out = busy_scans(30, merge_range_rate_resolution_mps=res_rr)
    beams = RadarSettings().beams
    clutter_kinds = {ROADSIDE_KINDS.index(k) for k in ("guard_rail", "pole", "sign")}
    n_merged = 0
    for s in out:
        j = s.merged_target
        n_merged += j.shape[0]
        assert j.dtype == np.int64 and s.merged_truth_source.dtype == np.int64
        assert np.all((j >= 0) & (j < s.n_targets)) and np.all(np.diff(j) >= 0)
        assert np.all(s.truth_source[j] != TRUTH_FALSE_ALARM)
        src, obj = s.merged_truth_source, s.merged_truth_object
        actor = src >= 0
        assert np.all(np.isin(src[actor], w.actor_ids)) and np.all(obj[actor] == src[actor])
        clutter = src == TRUTH_STATIC_CLUTTER
        assert np.all(np.isin(static.object_kinds[obj[clutter]], list(clutter_kinds)))
        assert np.all(np.isin(obj[src == TRUTH_GHOST], w.actor_ids))
        assert np.all(actor | clutter | (src == TRUTH_GHOST))
        # Each merged return lies within the resolution of the reported target's own return.
        res_r = np.array([b.range_resolution_m for b in beams])[s.beam[j]]
        res_az = np.deg2rad(np.array([b.azimuth_resolution_deg for b in beams]))[s.beam[j]]
        assert np.all(np.abs(s.merged_true_range_m - s.true_range_m[j]) < res_r)
        assert np.all(np.abs(s.merged_true_azimuth_rad - s.true_azimuth_rad[j]) < res_az)
        if res_rr > 0:
            assert np.all(np.abs(s.merged_true_range_rate_mps - s.true_range_rate_mps[j]) < res_rr)
    assert n_merged > 100


def test_without_noise_unmerged_targets_report_their_true_values() -> None:
    w, static, out = busy_scans(20, **NOISELESS, merge_range_rate_resolution_mps=0.0)
    s_pos, _ = sensor_truth(w)
    pole = ROADSIDE_KINDS.index("pole")
    n_plain = n_pole = n_rail = 0
    for s in out:
        merged = np.zeros(s.n_targets, dtype=bool)
        merged[s.merged_target] = True
        plain = ~merged
        n_plain += int(plain.sum())
        for name in ("range_m", "azimuth_rad", "range_rate_mps"):
            np.testing.assert_allclose(getattr(s, name)[plain], getattr(s, "true_" + name)[plain], rtol=1e-12,
                                       atol=1e-12)
        # A merged target reports a power-weighted mean: between its own and its merged returns' values.
        for name in ("range_m", "azimuth_rad", "range_rate_mps"):
            own, rep, part = getattr(s, "true_" + name), getattr(s, name), getattr(s, "merged_true_" + name)
            for k in np.unique(s.merged_target):
                vals = np.concatenate([[own[k]], part[s.merged_target == k]])
                assert vals.min() - 1e-9 <= rep[k] <= vals.max() + 1e-9
        # Poles' truth is the distance to the pole, written out here.
        p_idx = np.flatnonzero(s.truth_source == TRUTH_STATIC_CLUTTER)
        p_idx = p_idx[static.object_kinds[s.truth_object[p_idx]] == pole]
        p = static.object_pose[s.truth_object[p_idx], :3].copy()
        p[:, 2] = np.minimum(0.5 * static.object_size_m[s.truth_object[p_idx], 2], 1.0)  # 8 m poles: 1 m
        np.testing.assert_allclose(s.true_range_m[p_idx], np.linalg.norm(p - s_pos, axis=1), atol=1e-9)
        n_pole += p_idx.shape[0]
        # Rail points' truth puts them on their rail (y = +-9 m, 0.4 m high) on the 0.5 m grid.
        r_idx = np.flatnonzero(s.truth_source == TRUTH_STATIC_CLUTTER)
        r_idx = r_idx[static.object_kinds[s.truth_object[r_idx]] == ROADSIDE_KINDS.index("guard_rail")]
        flat = np.sqrt(s.true_range_m[r_idx] ** 2 - (0.4 - s_pos[2]) ** 2)
        x = s_pos[0] + flat * np.cos(s.true_azimuth_rad[r_idx])  # the ego's yaw is 0
        y = s_pos[1] + flat * np.sin(s.true_azimuth_rad[r_idx])
        np.testing.assert_allclose(y, static.object_pose[s.truth_object[r_idx], 1], atol=1e-9)
        k = (x + 1000.0) / 0.5 - 0.5
        np.testing.assert_allclose(k, np.round(k), atol=1e-7)
        n_rail += r_idx.shape[0]
    assert n_plain > 500 and n_pole >= 3 and n_rail > 100


def test_stack_scans_gives_merged_returns_their_global_rows() -> None:
    _, _, out = busy_scans(6, merge_range_rate_resolution_mps=0.0)
    flat = radar.stack_scans(out)
    k, j = sum(s.n_targets for s in out), sum(s.n_merged for s in out)
    expected = {"t_ns": (6,), "scan_index": (k,), **dict.fromkeys(radar.TARGET_FIELDS, (k,)),
                "merged_row": (j,), **dict.fromkeys(radar.MERGED_FIELDS, (j,))}
    assert {key: v.shape for key, v in flat.items()} == expected
    for key, dtype in {**radar.TARGET_FIELDS, **radar.MERGED_FIELDS, "merged_row": np.int64}.items():
        assert flat[key].dtype == dtype, key
    assert j > 10 and np.all(np.diff(flat["merged_row"]) >= 0) and np.all(flat["merged_row"] < k)
    first = np.cumsum([0] + [s.n_targets for s in out])
    np.testing.assert_array_equal(flat["merged_row"], np.concatenate([s.merged_target + first[i]
                                                                      for i, s in enumerate(out)]))
    for i, s in enumerate(out):
        sel = flat["scan_index"][flat["merged_row"]] == i
        np.testing.assert_array_equal(flat["merged_true_range_m"][sel], s.merged_true_range_m)
        np.testing.assert_array_equal(flat["merged_truth_source"][sel], s.merged_truth_source)
        np.testing.assert_array_equal(flat["true_range_rate_mps"][first[i]:first[i + 1]], s.true_range_rate_mps)
    empty = radar.stack_scans([])
    assert empty["merged_row"].shape == (0,) and empty["true_range_m"].dtype == np.float64


def test_scans_stacked_in_chunks_and_joined_are_the_scans_stacked_at_once() -> None:
    # The recorder stacks its scans a chunk at a time (harness.recording.record_radar): the same tables, bit for bit.
    _, _, out = busy_scans(6, merge_range_rate_resolution_mps=0.0)
    whole = radar.stack_scans(out)
    for cut in ([2, 4], [1], [3, 3, 5]):
        bounds = [0, *cut, len(out)]
        joined = radar.concat_stacked([radar.stack_scans(out[bounds[i]:bounds[i + 1]]) for i in range(len(cut) + 1)])
        assert joined.keys() == whole.keys()
        for key in whole:
            assert joined[key].dtype == whole[key].dtype and joined[key].tobytes() == whole[key].tobytes(), key
    assert sum(s.n_merged for s in out) > 10
    assert radar.concat_stacked([]).keys() == radar.stack_scans([]).keys()


# --------------------------------------------------------------------------- determinism, config


def test_same_seed_same_scan_and_order_does_not_matter() -> None:
    w = random_traffic(100, seed=4, ego_speed_mps=25.0)
    a = [model(roadside()).scan(w, scan_rng(11, i)) for i in range(5)]
    b = [model(roadside()).scan(w, scan_rng(11, i)) for i in reversed(range(5))][::-1]
    flat_a, flat_b = radar.stack_scans(a), radar.stack_scans(b)
    for key in flat_a:
        assert flat_a[key].tobytes() == flat_b[key].tobytes(), key
    assert flat_a["t_ns"].shape == (5,)
    assert flat_a["scan_index"].shape == flat_a["range_m"].shape
    assert not np.array_equal(a[0].range_m, a[1].range_m) or a[0].n_targets != a[1].n_targets


def test_settings_are_validated_with_the_key_named(tmp_path) -> None:
    with pytest.raises(ValueError, match=r"^half_fov_deg: "):
        BeamSettings(half_fov_deg=0.0, max_range_m=60.0, detection_range_m=80.0, azimuth_noise_deg=1.0,
                     azimuth_resolution_deg=4.0, range_resolution_m=1.0, false_alarms_per_scan=1.0)
    with pytest.raises(ValueError, match=r"^actor_rcs_dbsm: unknown key 'tank'"):
        RadarSettings(actor_rcs_dbsm={"tank": 30.0})
    assert RadarSettings(actor_rcs_dbsm={"car": 12.0}).actor_rcs_table_dbsm()[0] == 12.0
    from harness.scenario import load_scenario
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\ndescription = ""\nseed = 1\nduration_s = 1.0\n[traffic]\nbackend = "highway-env"\n'
                   "[radar.long]\nhalf_fov_deg = 120.0\n")
    with pytest.raises(ConfigError, match=r"radar\.long\.half_fov_deg: must be <= 90"):
        load_scenario(bad)
    bad.write_text(bad.read_text().replace("120.0", "12.0"))
    loaded = load_scenario(bad).radar
    assert loaded.long.half_fov_deg == 12.0 and loaded.long.max_range_m == 174.0  # the rest keep defaults
    assert loaded.medium == RadarSettings().medium
