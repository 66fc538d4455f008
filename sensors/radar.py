"""A dual-beam pulse-Doppler radar after the Delphi ESR 2.5 (paper section III, III-D).

The real sensor does its own target identification and reports, per scan, at most 64 targets
per beam, each with range, bearing (azimuth), range rate and amplitude (paper III-D). This
model produces the same output from a :class:`sim.state.WorldState` and a
:class:`sim.state.StaticWorld`, with the imperfections the paper describes: sparse and
inconsistent ("no guarantee that a moving vehicle will be detected"), clutter and multipath,
and "occasional high range-rate targets ... without any apparent relation to the environment".

One scan, all vectorised over candidate returns (the only Python loop is over the two beams):

1. **Candidates.** Each actor gives one reflection point: the point of its footprint rectangle
   nearest the sensor, at ``min(h / 2, 1 m)`` above its base. Parked vehicles and buildings are
   boxes treated the same way (stationary). Guard rails give a point every
   ``guard_rail_spacing_m`` along their length; poles, signs and trees give one point each.
   Static scatterers have a fixed RCS per scatterer (the kind's value plus a spread drawn once
   from the seed).
2. **Ghosts.** An actor return spawns, with ``mirror_ghost_probability``, a ghost mirrored through
   the nearest guard rail whose specular point lies on the rail (sensor and actor on the same
   side), and, with ``double_ghost_probability``, a double-bounce ghost at twice the range and
   range rate along the same azimuth. Ghosts are ``ghost_loss_db`` weaker.
3. **Measurement geometry.** range = |p - s| (slant range, metres); azimuth = atan2(y, x) in the
   radar frame (positive left); range rate = (p - s) . (v_p - v_s) / |p - s|, positive when the range
   grows, with v_s the radar's own velocity including the yaw-rate lever arm
   (v_s = v_ego + omega z x r_mount). Not ego-motion compensated, as the real sensor.
4. **Detection**, per beam: SNR = threshold + (RCS - 10) + 40 log10(detection_range / R)
   - edge_loss (az / half_fov)^2 (radar equation, 1/R^4 in power); detected when SNR plus a
   N(0, rcs_fluctuation_db) fluctuation exceeds the threshold; moving actors further dropped with
   ``dropout_probability``; returns shadowed in azimuth by a nearer box (actor, parked vehicle,
   building) kept only with ``shadowed_detection_probability``; in a dropout burst every real
   return dropped with the burst's ``drop_probability``.
5. **Merging**: among a beam's detections, a return with a stronger one closer than the range
   resolution, the azimuth resolution and the range-rate resolution
   ``merge_range_rate_resolution_mps`` (default 0.25 m/s, the ESR 2.5's range-rate discrimination;
   0 leaves range rate out) is merged into its strongest such neighbour: a pulse-Doppler radar
   resolves targets in range, azimuth or Doppler, so two returns stay apart when any one of the
   three differs by more than its resolution (a car passing a guard rail keeps its own range
   rate). The survivor reports the power-weighted mean range, azimuth and range rate of itself
   and the returns merged into it, the summed power as amplitude, and its own truth; the
   returns merged into it are listed in the scan's ``merged_*`` arrays.
6. **Noise**: N(0, range_noise_m), N(0, azimuth_noise_deg of the beam), N(0, range_rate_noise_mps).
   A target whose noisy range or azimuth leaves the beam's coverage is not reported.
7. **False alarms**, per beam: Poisson(``false_alarms_per_scan``), uniform in range and azimuth
   over the beam, amplitude threshold + Exp(2 dB); a fraction ``high_range_rate_fraction`` has a
   spurious range rate of random sign and magnitude U(high_range_rate_min_mps, _max_mps), the
   rest the range rate of ground clutter (minus the radar's speed along the line of sight) plus
   N(0, false_alarm_range_rate_spread_mps).
8. **At most ``max_targets`` per beam**: when more are left, the strongest (highest amplitude_db)
   are reported; ties go to the nearer. Reported targets are ordered by beam, then range.

Truth per target (``truth_source``): the source actor's id (>= 0), or
:data:`TRUTH_STATIC_CLUTTER`, :data:`TRUTH_GHOST`, :data:`TRUTH_FALSE_ALARM`; ``truth_object``
(the actor, or the static object's index); the noise-free range, azimuth and range rate of the
target's own return (``true_*``); and the returns merged into it (``merged_*``), see :class:`RadarScan`.
Randomness: :meth:`RadarModel.scan` takes its Generator explicitly; :func:`scan_rng` gives the
one for scan ``i`` of a drive from the seed alone, so a scan does not depend on evaluation order.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rvd import geometry
from rvd.calibration import RadarMounting
from sensors.radar_config import BeamSettings, RadarSettings
from sim.state import ROADSIDE_KINDS, StaticWorld, WorldState
from sim.streams import Stream, stream_rng

#: ``truth_source`` codes for targets that come from no actor.
TRUTH_STATIC_CLUTTER = -1
TRUTH_GHOST = -2
TRUTH_FALSE_ALARM = -3
#: ``beam`` codes.
BEAM_MEDIUM = 0
BEAM_LONG = 1

_KIND = {name: i for i, name in enumerate(ROADSIDE_KINDS)}
_POINT_KINDS = (_KIND["pole"], _KIND["sign"], _KIND["tree"])
_BOX_KINDS = (_KIND["parked_vehicle"], _KIND["building"])
#: Reflection height above an object's base: half its height, at most this (bumper/body height).
_MAX_REFLECTION_HEIGHT_M = 1.0
#: False alarms' amplitude above the threshold: exponential with this mean, dB.
_FALSE_ALARM_EXCESS_DB = 2.0


def scan_rng(seed: int, scan_index: int) -> np.random.Generator:
    """The Generator for scan ``scan_index`` of a drive with ``seed`` (independent of other scans)."""
    return stream_rng(seed, Stream.RADAR_SCAN, scan_index)


@dataclass(frozen=True)
class RadarScan:
    """One scan: K targets over both beams, and the J returns merged into them.

    Per target, (K,): ``t_ns`` the scan's timestamp (int64 ns from the drive's start). ``beam``
    int64, 0 = medium range, 1 = long range. ``range_m``, ``azimuth_rad`` (radar frame, positive
    left), ``range_rate_mps`` (positive when the range grows, relative to the moving radar),
    ``amplitude_db`` (the return's SNR), all float64: what the radar reports.

    Truth per target: ``truth_source`` int64 (actor id, or a ``TRUTH_*`` code); ``truth_object``
    int64: the actor id for actor targets and for ghosts of an actor, the index into the
    StaticWorld's ``object_kinds`` / ``object_pose`` for clutter (a guard-rail point gives its
    rail's index), -1 for false alarms. ``true_range_m``, ``true_azimuth_rad``,
    ``true_range_rate_mps`` float64: the noise-free values of the target's own return, before
    merging and before noise (a ghost's are its geometric values; a false alarm's are the values
    drawn for it, which it reports).

    The returns merged into a reported target (step 5; the target's own return is not among them,
    and returns merged into a target that is not reported are not listed), (J,), sorted by
    ``merged_target``: ``merged_target`` int64, the row of the target within this scan;
    ``merged_truth_source``, ``merged_truth_object`` int64 (the codes of ``truth_source`` and
    ``truth_object``); ``merged_true_range_m``, ``merged_true_azimuth_rad``,
    ``merged_true_range_rate_mps`` float64, their noise-free values.
    """

    t_ns: int
    beam: np.ndarray
    range_m: np.ndarray
    azimuth_rad: np.ndarray
    range_rate_mps: np.ndarray
    amplitude_db: np.ndarray
    truth_source: np.ndarray
    truth_object: np.ndarray
    true_range_m: np.ndarray
    true_azimuth_rad: np.ndarray
    true_range_rate_mps: np.ndarray
    merged_target: np.ndarray
    merged_truth_source: np.ndarray
    merged_truth_object: np.ndarray
    merged_true_range_m: np.ndarray
    merged_true_azimuth_rad: np.ndarray
    merged_true_range_rate_mps: np.ndarray

    @property
    def n_targets(self) -> int:
        return int(self.beam.shape[0])

    @property
    def n_merged(self) -> int:
        return int(self.merged_target.shape[0])

    def __len__(self) -> int:
        return self.n_targets


#: Per-target fields of :class:`RadarScan` (K,) and their dtypes, as :func:`stack_scans` writes them.
TARGET_FIELDS: dict[str, type] = {
    "beam": np.int64, "range_m": np.float64, "azimuth_rad": np.float64, "range_rate_mps": np.float64,
    "amplitude_db": np.float64, "truth_source": np.int64, "truth_object": np.int64,
    "true_range_m": np.float64, "true_azimuth_rad": np.float64, "true_range_rate_mps": np.float64,
}
#: Per-merged-return fields of :class:`RadarScan` (J,) but ``merged_target``, as :func:`stack_scans` writes them.
MERGED_FIELDS: dict[str, type] = {
    "merged_truth_source": np.int64, "merged_truth_object": np.int64, "merged_true_range_m": np.float64,
    "merged_true_azimuth_rad": np.float64, "merged_true_range_rate_mps": np.float64,
}


def stack_scans(scans: Sequence[RadarScan]) -> dict[str, np.ndarray]:
    """Scans as flat arrays, for writing a drive.

    ``t_ns`` (S,) int64 per scan; per target (K = all scans' targets, scan after scan)
    ``scan_index`` (K,) int64 and every per-target field of :class:`RadarScan` (``TARGET_FIELDS``);
    per merged return (J) ``merged_row`` (J,) int64, the row among the K stacked targets that it
    was merged into, sorted ascending, and the ``MERGED_FIELDS`` (J,) in the same order.
    """
    counts = np.array([s.n_targets for s in scans], dtype=np.int64)
    out: dict[str, np.ndarray] = {
        "t_ns": np.array([s.t_ns for s in scans], dtype=np.int64),
        "scan_index": np.repeat(np.arange(len(scans), dtype=np.int64), counts),
    }
    for name, dtype in TARGET_FIELDS.items():
        parts = [getattr(s, name) for s in scans]
        out[name] = np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype=dtype)
    first_row = np.cumsum(counts) - counts
    parts = [np.asarray(s.merged_target, dtype=np.int64) + first_row[i] for i, s in enumerate(scans)]
    merged_row = np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)
    order = np.argsort(merged_row, kind="stable")
    out["merged_row"] = merged_row[order]
    for name, dtype in MERGED_FIELDS.items():
        parts = [getattr(s, name) for s in scans]
        out[name] = (np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype=dtype))[order]
    return out


def concat_stacked(parts: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The :func:`stack_scans` of consecutive runs of scans, joined: ``concat_stacked([stack_scans(a),
    stack_scans(b)])`` equals ``stack_scans(a + b)``, array for array and bit for bit (``scan_index``
    and ``merged_row`` shifted by the scans and targets before; each part's merged returns are sorted
    and the parts' rows are disjoint and ascending, so the whole stays sorted).

    A recorder stacks its scans a chunk at a time so that a long drive never holds a list of every
    scan's small arrays (a few kB of overhead each) beside their stacked copy."""
    if not parts:
        return stack_scans([])
    n_scans = np.cumsum([0] + [len(p["t_ns"]) for p in parts[:-1]])
    n_rows = np.cumsum([0] + [len(p["scan_index"]) for p in parts[:-1]])
    out = {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}
    out["scan_index"] = np.concatenate([p["scan_index"] + k for p, k in zip(parts, n_scans, strict=True)])
    out["merged_row"] = np.concatenate([p["merged_row"] + k for p, k in zip(parts, n_rows, strict=True)])
    return out


def _nearest_box_points(sensor_xy: np.ndarray, pose: np.ndarray, size_m: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest point of each oriented footprint rectangle to the sensor.

    ``pose`` (N, 4) x, y, z, yaw of the footprint centre; ``size_m`` (N, 3) l, w, h.
    Returns (points (N, 3) world, with z = base + min(h / 2, 1 m); offsets (N, 2) of the point from
    the box centre, world frame; half-widths (N,) of the box seen from the sensor, metres,
    perpendicular to the line of sight to its centre).
    """
    c, s = np.cos(pose[:, 3]), np.sin(pose[:, 3])
    d = sensor_xy - pose[:, :2]
    half_l, half_w = 0.5 * size_m[:, 0], 0.5 * size_m[:, 1]
    local_x = np.clip(c * d[:, 0] + s * d[:, 1], -half_l, half_l)
    local_y = np.clip(-s * d[:, 0] + c * d[:, 1], -half_w, half_w)
    offset = np.column_stack([c * local_x - s * local_y, s * local_x + c * local_y])
    z = pose[:, 2] + np.minimum(0.5 * size_m[:, 2], _MAX_REFLECTION_HEIGHT_M)
    points = np.column_stack([pose[:, :2] + offset, z])
    # The box's extent across the line of sight: |n . e_l| l/2 + |n . e_w| w/2, n normal to the LOS.
    dist = np.hypot(d[:, 0], d[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        nx, ny = -d[:, 1] / dist, d[:, 0] / dist
    half_across = np.abs(nx * c + ny * s) * half_l + np.abs(-nx * s + ny * c) * half_w
    return points, offset, np.nan_to_num(half_across)


@dataclass(frozen=True)
class _Sensor:
    """The radar in the world frame at scan time: position (3,), velocity (3,), R_world_from_radar (3, 3)."""

    position: np.ndarray
    velocity: np.ndarray
    R_world_from_radar: np.ndarray


@dataclass(frozen=True)
class _Candidates:
    """Step 1's reflection points, world frame, (C,) each: boxes (actors, then static boxes), then static points.

    ``own_box`` the box of each point (-1: a static point); ``box_pose`` (B, 4) and ``box_half`` (B,)
    the boxes' poses and half-widths across the line of sight; ``actor_velocity`` (A, 3).
    """

    positions: np.ndarray
    velocities: np.ndarray
    rcs: np.ndarray
    source: np.ndarray
    obj: np.ndarray
    moving: np.ndarray
    own_box: np.ndarray
    n_actor: int
    actor_velocity: np.ndarray
    box_pose: np.ndarray
    box_half: np.ndarray


@dataclass(frozen=True)
class _Returns:
    """Steps 2 and 3's returns (ghosts included) inside either beam's coverage, (N,) each, noise-free.

    ``box_range_m`` (B,) the slant range of each box's reflection point (before the coverage cull).
    """

    range_m: np.ndarray
    azimuth_rad: np.ndarray
    range_rate_mps: np.ndarray
    rcs: np.ndarray
    source: np.ndarray
    obj: np.ndarray
    moving: np.ndarray
    own_box: np.ndarray
    box_range_m: np.ndarray


@dataclass(frozen=True)
class _BeamTargets:
    """One beam's reported targets (T,) each, ordered by range; ``candidate`` the row in :class:`_Returns`
    of each target's own return (-1: a false alarm); ``merged`` (scan rows (J,), returns (J,)) of the
    returns merged into a reported target, None when none was merged."""

    range_m: np.ndarray
    azimuth_rad: np.ndarray
    range_rate_mps: np.ndarray
    amplitude_db: np.ndarray
    candidate: np.ndarray
    merged: tuple[np.ndarray, np.ndarray] | None


def _assemble_scan(t_ns: int, beams: Sequence[_BeamTargets], ret: _Returns) -> RadarScan:
    """The scan of the beams' targets, beam after beam, with their truth from ``ret``."""
    r_out, az_out, rr_out, amp_out, cand = (
        np.concatenate([getattr(bt, name) for bt in beams])
        for name in ("range_m", "azimuth_rad", "range_rate_mps", "amplitude_db", "candidate"))
    beam_out = np.repeat(np.arange(len(beams), dtype=np.int64), [bt.range_m.shape[0] for bt in beams])
    # Truth of each row: its own return's noise-free values; a false alarm's are what it reports.
    real = np.flatnonzero(cand >= 0)
    c_real = cand[real]
    true_r, true_az, true_rr = r_out.copy(), az_out.copy(), rr_out.copy()
    true_r[real], true_az[real] = ret.range_m[c_real], ret.azimuth_rad[c_real]
    true_rr[real] = ret.range_rate_mps[c_real]
    truth_source = np.full(cand.shape[0], TRUTH_FALSE_ALARM, dtype=np.int64)
    truth_source[real] = ret.source[c_real]
    truth_object = np.full(cand.shape[0], -1, dtype=np.int64)
    truth_object[real] = ret.obj[c_real]
    merged = [bt.merged for bt in beams if bt.merged is not None]
    m_row = np.concatenate([m[0] for m in merged]) if merged else np.zeros(0, dtype=np.int64)
    m_cand = np.concatenate([m[1] for m in merged]) if merged else np.zeros(0, dtype=np.int64)
    if m_row.shape[0] > 1:
        order = np.argsort(m_row, kind="stable")
        m_row, m_cand = m_row[order], m_cand[order]
    return RadarScan(t_ns=t_ns, beam=beam_out, range_m=r_out, azimuth_rad=az_out,
                     range_rate_mps=rr_out, amplitude_db=amp_out, truth_source=truth_source,
                     truth_object=truth_object, true_range_m=true_r, true_azimuth_rad=true_az,
                     true_range_rate_mps=true_rr, merged_target=m_row,
                     merged_truth_source=ret.source[m_cand].astype(np.int64),
                     merged_truth_object=ret.obj[m_cand].astype(np.int64), merged_true_range_m=ret.range_m[m_cand],
                     merged_true_azimuth_rad=ret.azimuth_rad[m_cand],
                     merged_true_range_rate_mps=ret.range_rate_mps[m_cand])


class RadarModel:
    """The radar of :mod:`sensors.radar` for one rig and one static world.

    ``settings`` the scenario's ``[radar]``; ``mounting`` the rig's radar (``T_ego_from_sensor``);
    ``static_world`` the roadside objects (precomputed into scatterers once, here); ``seed`` the
    scenario seed, used for the fixed per-scatterer RCS spread and the dropout-burst schedule.
    """

    def __init__(self, settings: RadarSettings, mounting: RadarMounting, static_world: StaticWorld,
                 *, seed: int) -> None:
        self.settings = settings
        self.seed = int(seed)
        T = mounting.T_ego_from_sensor_array
        self._R_ego_from_radar = T[:3, :3].copy()
        self._t_ego_radar = T[:3, 3].copy()
        self._actor_rcs = np.asarray(settings.actor_rcs_table_dbsm(), dtype=np.float64)
        static_rcs = np.asarray(settings.static_rcs_table_dbsm(), dtype=np.float64)
        rng = stream_rng(self.seed, Stream.RADAR_STATIC_RCS)

        kinds = np.asarray(static_world.object_kinds, dtype=np.int64).reshape(-1)
        self._object_kinds = kinds
        pose = np.asarray(static_world.object_pose, dtype=np.float64).reshape(-1, 4)
        size = np.asarray(static_world.object_size_m, dtype=np.float64).reshape(-1, 3)
        index = np.arange(kinds.shape[0], dtype=np.int64)

        # Guard rails: one scatterer every spacing along the rail's length (yaw), centred.
        rail = kinds == _KIND["guard_rail"]
        rail_pose, rail_size, rail_index = pose[rail], size[rail], index[rail]
        n_per_rail = np.maximum(1, np.floor(rail_size[:, 0] / settings.guard_rail_spacing_m).astype(np.int64))
        owner = np.repeat(np.arange(rail_pose.shape[0]), n_per_rail)
        first = np.cumsum(n_per_rail) - n_per_rail
        k = np.arange(owner.shape[0]) - first[owner]
        along = (k + 0.5) * settings.guard_rail_spacing_m - 0.5 * n_per_rail[owner] * settings.guard_rail_spacing_m
        yaw = rail_pose[owner, 3]
        rail_points = np.column_stack([
            rail_pose[owner, 0] + along * np.cos(yaw),
            rail_pose[owner, 1] + along * np.sin(yaw),
            rail_pose[owner, 2] + np.minimum(0.5 * rail_size[owner, 2], _MAX_REFLECTION_HEIGHT_M),
        ])
        point = np.isin(kinds, _POINT_KINDS)
        single_points = np.column_stack([
            pose[point, :2], pose[point, 2] + np.minimum(0.5 * size[point, 2], _MAX_REFLECTION_HEIGHT_M)])
        self._static_points = np.concatenate([rail_points, single_points]).reshape(-1, 3)
        self._static_point_object = np.concatenate([rail_index[owner], index[point]]).astype(np.int64)
        point_kinds = kinds[self._static_point_object]
        self._static_point_rcs = static_rcs[point_kinds] + settings.static_rcs_spread_db * rng.standard_normal(
            point_kinds.shape[0])

        box = np.isin(kinds, _BOX_KINDS)
        self._static_box_pose, self._static_box_size = pose[box], size[box]
        self._static_box_object = index[box]
        self._static_box_rcs = static_rcs[kinds[box]] + settings.static_rcs_spread_db * rng.standard_normal(
            int(box.sum()))

        # Guard rails as mirrors: centre (x, y), unit direction, unit normal, half length.
        self._rail_xy = rail_pose[:, :2]
        self._rail_dir = np.column_stack([np.cos(rail_pose[:, 3]), np.sin(rail_pose[:, 3])])
        self._rail_normal = np.column_stack([-self._rail_dir[:, 1], self._rail_dir[:, 0]])
        self._rail_half_length = 0.5 * rail_size[:, 0]

        beams = settings.beams
        self._half_fov = np.array([np.deg2rad(b.half_fov_deg) for b in beams])
        self._max_range = np.array([b.max_range_m for b in beams])
        self._cull_range_m = float(self._max_range.max()) + 1.0

    # ------------------------------------------------------------------ public

    def object_rcs_dbsm(self) -> np.ndarray:
        """(K,) float64 dBsm: each static object's radar cross-section as this model gives it, the mean
        over its scatterers (a guard rail segment has several, a pole one); the kind's table value for
        an object with no scatterer (road furniture the radar does not model is none)."""
        rcs = np.asarray(self.settings.static_rcs_table_dbsm(), dtype=np.float64)[self._object_kinds].copy()
        obj = np.concatenate([self._static_point_object, self._static_box_object])
        val = np.concatenate([self._static_point_rcs, self._static_box_rcs])
        count = np.bincount(obj, minlength=rcs.shape[0])
        total = np.bincount(obj, weights=val, minlength=rcs.shape[0])
        has = count > 0
        rcs[has] = total[has] / count[has]
        return rcs

    def scan_rng(self, scan_index: int) -> np.random.Generator:
        """:func:`scan_rng` for this model's seed."""
        return scan_rng(self.seed, scan_index)

    def in_dropout_burst(self, t_ns: int) -> bool:
        """Whether ``t_ns`` falls in a dropout burst (a function of the seed and the time only)."""
        bursts = self.settings.dropout_bursts
        if not bursts.enabled or bursts.rate_per_min <= 0.0:
            return False
        window = int(t_ns) // round(bursts.duration_s * 1e9)
        p = bursts.rate_per_min * bursts.duration_s / 60.0
        return bool(stream_rng(self.seed, Stream.RADAR_BURSTS, window).random() < p)

    def sensor_state(self, world: WorldState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The radar's position (3,) and velocity (3,) in the world frame, and R_world_from_radar (3, 3).

        The velocity includes the lever arm of the ego's yaw rate: v_s = v_ego + omega z x (R r_mount).
        """
        yaw = float(world.ego_pose[3])
        c, s = np.cos(yaw), np.sin(yaw)
        R_world_from_ego = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        arm = R_world_from_ego @ self._t_ego_radar
        position = np.asarray(world.ego_pose[:3], dtype=np.float64) + arm
        velocity = geometry.point_velocity_on_rigid_body(world.ego_velocity_mps, float(world.ego_yaw_rate_rad_s), arm)
        return position, velocity, R_world_from_ego @ self._R_ego_from_radar

    def scan(self, world: WorldState, rng: np.random.Generator) -> RadarScan:
        """One scan of ``world`` at ``world.t_ns`` (see the module docstring for each step)."""
        sensor = _Sensor(*self.sensor_state(world))
        cands = self._candidates(world, sensor.position[:2])  # 1.
        returns = self._polar_returns(cands, sensor, rng)  # 2. and 3.
        shadowed = self._shadowed(cands, returns, sensor)  # 4. (the beam-independent geometry)
        burst = self.in_dropout_burst(world.t_ns)
        beams: list[_BeamTargets] = []
        n_rows = 0
        for b, beam in enumerate(self.settings.beams):  # 4. to 8., per beam
            beams.append(self._beam_targets(b, beam, returns, shadowed, burst, sensor, n_rows, rng))
            n_rows += beams[-1].candidate.shape[0]
        return _assemble_scan(int(world.t_ns), beams, returns)

    # ------------------------------------------------------------------ steps

    def _candidates(self, world: WorldState, s_xy: np.ndarray) -> _Candidates:
        """Step 1: actor boxes, static boxes, static points (culled to the radar's reach), world frame."""
        a_pose = np.asarray(world.pose, dtype=np.float64).reshape(-1, 4)
        a_size = np.asarray(world.size_m, dtype=np.float64).reshape(-1, 3)
        a_vel = np.asarray(world.velocity_mps, dtype=np.float64).reshape(-1, 3)
        a_yaw_rate = np.asarray(world.yaw_rate_rad_s, dtype=np.float64).reshape(-1)
        n_actor = a_pose.shape[0]
        box_pose = np.concatenate([a_pose, self._static_box_pose])
        box_size = np.concatenate([a_size, self._static_box_size])
        box_points, box_offset, box_half = _nearest_box_points(s_xy, box_pose, box_size)
        # A point on a turning body moves with v + omega z x offset.
        box_vel = np.zeros((box_pose.shape[0], 3))
        box_vel[:n_actor] = geometry.point_velocity_on_rigid_body(a_vel, a_yaw_rate, box_offset[:n_actor])
        n_box = box_pose.shape[0]

        d = self._static_points[:, :2] - s_xy
        near = (d[:, 0] ** 2 + d[:, 1] ** 2) < self._cull_range_m ** 2
        pts = self._static_points[near]

        ids = np.asarray(world.actor_ids, dtype=np.int64)
        moving = np.zeros(n_box + pts.shape[0], dtype=bool)
        moving[:n_actor] = np.linalg.norm(a_vel, axis=1) > self.settings.moving_speed_mps
        # The box that casts no shadow on a return: its own (-1: none).
        own_box = np.full(n_box + pts.shape[0], -1, dtype=np.int64)
        own_box[:n_box] = np.arange(n_box)
        return _Candidates(
            positions=np.concatenate([box_points, pts]),
            velocities=np.concatenate([box_vel, np.zeros_like(pts)]),
            rcs=np.concatenate([self._actor_rcs[np.asarray(world.classes, dtype=np.int64)], self._static_box_rcs,
                                self._static_point_rcs[near]]),
            source=np.concatenate([ids, np.full(self._static_box_object.shape[0] + pts.shape[0],
                                                TRUTH_STATIC_CLUTTER)]),
            obj=np.concatenate([ids, self._static_box_object, self._static_point_object[near]]),
            moving=moving, own_box=own_box, n_actor=n_actor, actor_velocity=a_vel,
            box_pose=box_pose, box_half=box_half)

    def _polar_returns(self, cands: _Candidates, sensor: _Sensor, rng: np.random.Generator) -> _Returns:
        """Steps 2 and 3: the ghosts, every return's range, azimuth and range rate, culled to the beams' coverage."""
        st = self.settings
        s_pos, n_actor, n_box = sensor.position, cands.n_actor, cands.box_pose.shape[0]
        # 2. Mirror ghosts through guard rails (actor returns only), in Cartesian form.
        m_idx, m_pos, m_vel = self._mirror_ghosts(s_pos[:2], cands.positions[:n_actor], cands.actor_velocity, rng)
        positions = np.concatenate([cands.positions, m_pos])
        velocities = np.concatenate([cands.velocities, m_vel])

        # 3. Polar measurement geometry.
        rel = positions - s_pos
        rng_m = np.linalg.norm(rel, axis=1)
        local = rel @ sensor.R_world_from_radar
        az = np.arctan2(local[:, 1], local[:, 0])
        with np.errstate(invalid="ignore", divide="ignore"):
            rr = np.einsum("ij,ij->i", rel, velocities - sensor.velocity) / rng_m
        rr = np.nan_to_num(rr)

        # Double-bounce ghosts: same azimuth, twice range and range rate.
        dbl = np.flatnonzero(rng.random(n_actor) < st.double_ghost_probability)
        rng_m = np.concatenate([rng_m, 2.0 * rng_m[dbl]])
        az = np.concatenate([az, az[dbl]])
        rr = np.concatenate([rr, 2.0 * rr[dbl]])
        ghost_src = np.concatenate([m_idx, dbl])
        rcs = np.concatenate([cands.rcs, cands.rcs[ghost_src] - st.ghost_loss_db])
        source = np.concatenate([cands.source, np.full(ghost_src.shape[0], TRUTH_GHOST)])
        obj = np.concatenate([cands.obj, cands.obj[ghost_src]])
        moving = np.concatenate([cands.moving, np.zeros(ghost_src.shape[0], dtype=bool)])
        own_box = np.concatenate([cands.own_box, ghost_src])
        # Only returns inside either beam's coverage go on (the rest cannot be reported).
        hf, mr = self._half_fov, self._max_range
        abs_az = np.abs(az)
        cover = (((abs_az <= hf[0]) & (rng_m <= mr[0])) | ((abs_az <= hf[1]) & (rng_m <= mr[1]))) & (
            rng_m >= st.min_range_m)
        c = np.flatnonzero(cover)
        return _Returns(range_m=rng_m[c], azimuth_rad=az[c], range_rate_mps=rr[c], rcs=rcs[c], source=source[c],
                        obj=obj[c], moving=moving[c], own_box=own_box[c], box_range_m=rng_m[:n_box])

    def _shadowed(self, cands: _Candidates, ret: _Returns, sensor: _Sensor) -> np.ndarray:
        """Step 4's shadowing, (N,) bool: a nearer box (not the return's own) covers the return's azimuth."""
        n_box, n = cands.box_pose.shape[0], ret.range_m.shape[0]
        if not (n_box and n):
            return np.zeros(n, dtype=bool)
        hf, mr, b_range = self._half_fov, self._max_range, ret.box_range_m
        b_rel = cands.box_pose[:, :2] - sensor.position[:2]
        b_local = np.column_stack([b_rel, np.zeros(n_box)]) @ sensor.R_world_from_radar
        b_az = np.arctan2(b_local[:, 1], b_local[:, 0])
        b_half_ang = np.arctan2(cands.box_half, np.maximum(np.hypot(b_rel[:, 0], b_rel[:, 1]), 1e-6))
        # Occluders that can reach into the coverage; own_box is re-indexed to them.
        occ = np.flatnonzero((b_range < mr.max()) & (np.abs(b_az) - b_half_ang < hf.max()))
        lookup = np.full(n_box + 1, -1, dtype=np.int64)
        lookup[occ] = np.arange(occ.shape[0])
        own = lookup[ret.own_box]  # own_box == -1 reads lookup[-1] == -1
        covers = (np.abs(ret.azimuth_rad[:, None] - b_az[occ][None, :]) < b_half_ang[occ][None, :]) & (
            b_range[occ][None, :] + self.settings.shadow_margin_m < ret.range_m[:, None])
        has_own = own >= 0
        covers[np.flatnonzero(has_own), own[has_own]] = False
        return covers.any(axis=1)

    def _detect(self, b: int, beam: BeamSettings, ret: _Returns, shadowed: np.ndarray, burst: bool,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Step 4 for beam ``b``: (the detected returns' positions (D,) into ``ret``, their amplitudes (N,))."""
        st = self.settings
        rng_m, az, n = ret.range_m, ret.azimuth_rad, ret.range_m.shape[0]
        half_fov = self._half_fov[b]
        in_cov = (np.abs(az) <= half_fov) & (rng_m <= self._max_range[b])
        with np.errstate(divide="ignore"):
            snr = (st.threshold_snr_db + (ret.rcs - 10.0) + 40.0 * np.log10(beam.detection_range_m / rng_m)
                   - beam.edge_loss_db * (az / half_fov) ** 2)
        amp = snr + st.rcs_fluctuation_db * rng.standard_normal(n)
        keep = in_cov & (amp > st.threshold_snr_db)
        keep &= ~(ret.moving & (rng.random(n) < st.dropout_probability))
        keep &= ~(shadowed & (rng.random(n) >= st.shadowed_detection_probability))
        if burst:
            keep &= rng.random(n) >= st.dropout_bursts.drop_probability
        return np.flatnonzero(keep), amp

    def _beam_targets(self, b: int, beam: BeamSettings, ret: _Returns, shadowed: np.ndarray, burst: bool,
                      sensor: _Sensor, first_row: int, rng: np.random.Generator) -> _BeamTargets:
        """Steps 4 to 8 for beam ``b``, whose targets start at row ``first_row`` of the scan."""
        st = self.settings
        half_fov, max_range = self._half_fov[b], self._max_range[b]
        idx, amp = self._detect(b, beam, ret, shadowed, burst, rng)  # 4.
        kept, owner, t_rng, t_az, t_rr, t_amp = self._merge(  # 5.
            ret.range_m[idx], ret.azimuth_rad[idx], ret.range_rate_mps[idx], amp[idx], beam.range_resolution_m,
            np.deg2rad(beam.azimuth_resolution_deg))
        k = kept.shape[0]
        t_rng = t_rng + st.range_noise_m * rng.standard_normal(k)  # 6.
        t_az = t_az + np.deg2rad(beam.azimuth_noise_deg) * rng.standard_normal(k)
        t_rr = t_rr + st.range_rate_noise_mps * rng.standard_normal(k)
        ok = (np.abs(t_az) <= half_fov) & (t_rng <= max_range) & (t_rng >= st.min_range_m)
        fa = self._false_alarms(beam.false_alarms_per_scan, half_fov, max_range, sensor.R_world_from_radar,
                                sensor.velocity, rng)  # 7.
        # The last column: the row's position among this beam's detections (-1: a false alarm).
        cols = self._select((np.concatenate([t_rng[ok], fa[0]]), np.concatenate([t_az[ok], fa[1]]),  # 8.
                             np.concatenate([t_rr[ok], fa[2]]), np.concatenate([t_amp[ok], fa[3]]),
                             np.concatenate([kept[ok], np.full(fa[0].shape[0], -1, dtype=np.int64)])),
                            beam.max_targets)
        det = cols[4]
        real = np.flatnonzero(det >= 0)
        merged = None
        if k < idx.shape[0]:  # some returns were merged: those merged into a reported row
            row_of_det = np.full(idx.shape[0], -1, dtype=np.int64)
            row_of_det[det[real]] = first_row + real
            j = np.flatnonzero((owner != np.arange(owner.shape[0])) & (owner >= 0))  # not lost in a chain
            target = row_of_det[owner[j]]
            reported = target >= 0
            merged = (target[reported], idx[j[reported]])
        cand = np.full(det.shape[0], -1, dtype=np.int64)
        cand[real] = idx[det[real]]
        return _BeamTargets(range_m=cols[0], azimuth_rad=cols[1], range_rate_mps=cols[2], amplitude_db=cols[3],
                            candidate=cand, merged=merged)

    def _mirror_ghosts(self, s_xy: np.ndarray, points: np.ndarray, vel: np.ndarray, rng: np.random.Generator
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ghosts of actor returns mirrored through the nearest guard rail with a valid specular point.

        Returns (source index (G,) into the actor returns, positions (G, 3), velocities (G, 3), world).
        """
        n_actor, n_rail = points.shape[0], self._rail_xy.shape[0]
        draw = rng.random(n_actor) < self.settings.mirror_ghost_probability
        empty = (np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3)))
        if n_rail == 0 or not draw.any():
            return empty
        cand = np.flatnonzero(draw)
        p = points[cand, :2]
        ds = np.einsum("rk,rk->r", s_xy - self._rail_xy, self._rail_normal)  # (R,) signed distance of the sensor
        dp = np.einsum("grk,rk->gr", p[:, None, :] - self._rail_xy[None], self._rail_normal)  # (G, R)
        same_side = ds[None, :] * dp > 0.0
        with np.errstate(invalid="ignore", divide="ignore"):
            t = ds[None, :] / (ds[None, :] + dp)  # along sensor -> mirrored point, where it meets the rail
        mirrored = p[:, None, :] - 2.0 * dp[..., None] * self._rail_normal[None]  # (G, R, 2)
        q = s_xy + t[..., None] * (mirrored - s_xy)
        along = np.einsum("grk,rk->gr", q - self._rail_xy[None], self._rail_dir)
        valid = same_side & (np.abs(along) <= self._rail_half_length[None, :])
        dist = np.where(valid, np.abs(dp), np.inf)
        best = np.argmin(dist, axis=1)
        ok = np.isfinite(dist[np.arange(cand.shape[0]), best])
        cand, best = cand[ok], best[ok]
        if cand.shape[0] == 0:
            return empty
        normal = self._rail_normal[best]
        dpb = dp[ok, best]
        pos = points[cand].copy()
        pos[:, :2] -= 2.0 * dpb[:, None] * normal
        v = vel[cand].copy()
        v[:, :2] -= 2.0 * np.einsum("gk,gk->g", v[:, :2], normal)[:, None] * normal
        return cand, pos, v

    def _merge(self, r: np.ndarray, az: np.ndarray, rr: np.ndarray, amp: np.ndarray, res_r: float, res_az: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Merge unresolved returns (module docstring, step 5).

        Two returns are unresolved when they are closer than ``res_r`` in range, ``res_az`` in
        azimuth and (when ``merge_range_rate_resolution_mps`` > 0) that in range rate: differing by
        more than its resolution in any one of the three separates them.
        Returns (survivors (S,) int64 positions into the inputs; owner (N,) int64, for each input the
        position of the survivor it is reported in (a survivor's own), -1 when lost in a chain; and
        the survivors' merged range, azimuth, range rate and amplitude, each (S,)).
        """
        n = r.shape[0]
        if n == 0:
            z = np.zeros(0)
            e = np.zeros(0, dtype=np.int64)
            return e, e, z, z, z, z
        close = (np.abs(r[:, None] - r[None, :]) < res_r) & (np.abs(az[:, None] - az[None, :]) < res_az)
        res_rr = self.settings.merge_range_rate_resolution_mps
        if res_rr > 0.0:
            close &= np.abs(rr[:, None] - rr[None, :]) < res_rr
        if np.count_nonzero(close) <= n:  # every return resolved from every other (at most i ~ i is close)
            every = np.arange(n)
            return every, every, r, az, rr, amp
        order = np.lexsort((np.arange(n), -amp))  # strongest first, ties to the lower index
        rank = np.empty(n, dtype=np.int64)
        rank[order] = np.arange(n)
        # stronger[i, j]: j outranks i and is within resolution of it.
        stronger = close & (rank[None, :] < rank[:, None])
        merged = stronger.any(axis=1)
        # The owner of a merged return: its strongest close neighbour (lowest rank).
        owner = np.where(merged, np.argmin(np.where(stronger, rank[None, :], n), axis=1), np.arange(n))
        weight = 10.0 ** (amp / 10.0)
        keep = ~merged
        owner_ok = keep[owner]  # returns merged into a survivor (a chain's lost ones are dropped)
        own = np.where(owner_ok, owner, n)
        wsum = np.bincount(own, weights=weight, minlength=n + 1)[:n]
        survivors = np.flatnonzero(keep)
        ws = wsum[survivors]

        def mean(x: np.ndarray) -> np.ndarray:
            return np.bincount(own, weights=weight * x, minlength=n + 1)[:n][survivors] / ws

        return survivors, np.where(owner_ok, owner, -1), mean(r), mean(az), mean(rr), 10.0 * np.log10(ws)

    def _false_alarms(self, rate: float, half_fov: float, max_range: float, R_wr: np.ndarray, s_vel: np.ndarray,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """False alarms of one beam: (range, azimuth, range rate, amplitude), each (F,)."""
        st = self.settings
        f = int(rng.poisson(rate))
        r = rng.uniform(st.min_range_m, max_range, f)
        az = rng.uniform(-half_fov, half_fov, f)
        # Ground clutter's range rate: minus the radar's velocity along the line of sight.
        los = np.column_stack([np.cos(az), np.sin(az), np.zeros(f)]) @ R_wr.T
        rr = -(los @ s_vel) + st.false_alarm_range_rate_spread_mps * rng.standard_normal(f)
        high = rng.random(f) < st.high_range_rate_fraction
        magnitude = rng.uniform(st.high_range_rate_min_mps, st.high_range_rate_max_mps, f)
        sign = np.where(rng.random(f) < 0.5, -1.0, 1.0)
        rr = np.where(high, sign * magnitude, rr)
        amp = st.threshold_snr_db + rng.exponential(_FALSE_ALARM_EXCESS_DB, f)
        return r, az, rr, amp

    @staticmethod
    def _select(cols: tuple[np.ndarray, ...], max_targets: int) -> tuple[np.ndarray, ...]:
        """At most ``max_targets``: the strongest, ties to the nearer; then ordered by range.

        ``cols`` (range, azimuth, range rate, amplitude, ...), each (N,)."""
        r, amp = cols[0], cols[3]
        n = r.shape[0]
        chosen = np.lexsort((r, -amp))[:max_targets] if n > max_targets else np.arange(n)
        chosen = chosen[np.lexsort((chosen, r[chosen]))]
        return tuple(c[chosen] for c in cols)
