"""Radar scans per second on one core, with the ratio to a bare baseline.

The world: ``--actors`` cars on a 5-lane road around a moving ego, both directions, and
roadside clutter along ``--road-km`` of road (guard rails on both sides, poles, signs, trees,
parked vehicles). The baseline is the least any radar model must do per scan: put the same
points (actor centres and static scatterers) into the radar frame and take range, azimuth and
range rate. Run: ``python benchmarks/bench_radar.py [--scans N] [--actors N]``.
"""

from __future__ import annotations

import os

# One core: set before numpy loads its BLAS.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402 (after the thread settings)
import time  # noqa: E402

import numpy as np  # noqa: E402

from sensors.radar import RadarModel, scan_rng  # noqa: E402
from sensors.radar_config import RadarSettings  # noqa: E402
from sensors.rig import RigConfig, build_rig  # noqa: E402
from sim.state import ROADSIDE_KINDS, StaticWorld, WorldState  # noqa: E402


def make_world(n_actors: int, seed: int) -> WorldState:
    r = np.random.default_rng(seed)
    lane = r.integers(-2, 3, n_actors)
    yaw = np.where(lane < 0, np.pi, 0.0)
    speed = r.uniform(10.0, 35.0, n_actors)
    return WorldState(
        t_ns=0, actor_ids=np.arange(n_actors, dtype=np.int64), classes=r.integers(0, 7, n_actors),
        size_m=np.tile([4.5, 1.8, 1.5], (n_actors, 1)),
        pose=np.column_stack([r.uniform(-60.0, 250.0, n_actors), lane * 3.6, np.zeros(n_actors), yaw]),
        velocity_mps=np.column_stack([speed * np.cos(yaw), speed * np.sin(yaw), np.zeros(n_actors)]),
        yaw_rate_rad_s=np.zeros(n_actors), ego_size_m=np.array([4.6, 1.9, 1.5]),
        ego_pose=np.array([0.0, 1.8, 0.0, 0.0]), ego_velocity_mps=np.array([25.0, 0.0, 0.0]),
        ego_yaw_rate_rad_s=0.01)


def make_static(road_km: float, seed: int) -> StaticWorld:
    r = np.random.default_rng(seed)
    length = road_km * 1000.0
    kinds, pose, size = [], [], []
    for y in (10.0, -10.0):
        kinds.append(ROADSIDE_KINDS.index("guard_rail"))
        pose.append([0.0, y, 0.0, 0.0])
        size.append([length, 0.3, 0.8])
    for kind, per_km, dims in (("pole", 20, (0.3, 0.3, 8.0)), ("sign", 6, (0.1, 2.0, 3.0)),
                               ("tree", 30, (1.0, 1.0, 6.0)), ("parked_vehicle", 5, (4.5, 1.8, 1.5))):
        n = int(per_km * road_km)
        kinds += [ROADSIDE_KINDS.index(kind)] * n
        x = r.uniform(-length / 2, length / 2, n)
        y = np.where(r.random(n) < 0.5, 1.0, -1.0) * r.uniform(11.0, 20.0, n)
        pose += np.column_stack([x, y, np.zeros(n), np.zeros(n)]).tolist()
        size += [list(dims)] * n
    return StaticWorld(object_kinds=np.array(kinds, dtype=np.int64), object_pose=np.array(pose),
                       object_size_m=np.array(size))


def baseline(model: RadarModel, world: WorldState, static_xyz: np.ndarray) -> np.ndarray:
    """The bare minimum: every point into the radar frame, with range, azimuth and range rate."""
    s_pos, s_vel, R_wr = model.sensor_state(world)
    pts = np.concatenate([world.pose[:, :3], static_xyz])
    vel = np.concatenate([world.velocity_mps, np.zeros_like(static_xyz)])
    rel = pts - s_pos
    local = rel @ R_wr
    rng_m = np.linalg.norm(rel, axis=1)
    az = np.arctan2(local[:, 1], local[:, 0])
    rr = np.einsum("ij,ij->i", rel, vel - s_vel) / rng_m
    return np.column_stack([rng_m, az, rr])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=2000)
    parser.add_argument("--actors", type=int, default=100)
    parser.add_argument("--road-km", type=float, default=2.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    world = make_world(args.actors, args.seed)
    static = make_static(args.road_km, args.seed)
    model = RadarModel(RadarSettings(), build_rig(RigConfig()).radar, static, seed=args.seed)
    static_xyz = model._static_points  # the same scatterers the model culls each scan

    for i in range(20):  # warm up
        model.scan(world, scan_rng(args.seed, i))
        baseline(model, world, static_xyz)

    targets = merged = 0
    t0 = time.perf_counter()
    for i in range(args.scans):
        scan = model.scan(world, scan_rng(args.seed, i))
        targets += scan.n_targets
        merged += scan.n_merged
    t_model = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(args.scans):
        baseline(model, world, static_xyz)
    t_base = time.perf_counter() - t0

    print(f"actors {args.actors}, static scatterers {static_xyz.shape[0]} "
          f"({args.road_km} km of road), {args.scans} scans, 1 thread")
    print(f"radar model: {args.scans / t_model:8.0f} scans/s  ({1e6 * t_model / args.scans:7.1f} us/scan, "
          f"{targets / args.scans:.1f} targets/scan, {merged / args.scans:.2f} returns merged into them)")
    print(f"baseline   : {args.scans / t_base:8.0f} scans/s  ({1e6 * t_base / args.scans:7.1f} us/scan)")
    print(f"ratio model/baseline time: {t_model / t_base:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
