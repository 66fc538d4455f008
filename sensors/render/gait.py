"""A walking pedestrian (``bodies = "varied"``): legs that swing about the hips and arms that counter-swing
about the shoulders, in a gait phase that follows the pedestrian's motion.

The model
---------
*Phase.* One gait cycle (a stride: two steps, the left foot back where it was) per ``stride_m = 0.78 h``
walked (h the pedestrian's height; about 1.4 m for a 1.75 m adult, a normal walk's stride at 1.2-1.5 m/s).
A :class:`sim.state.WorldState` holds no history, so the distance walked is taken as ``speed t`` (the
state's horizontal speed and time): ``cycles = speed t / stride_m + offset``, ``offset`` a per-actor draw in
[0, 1) (``stream_rng(seed, Stream.RENDER_LOOK, 4, actor_id)``: pedestrians do not walk in step). At a constant
speed the feet keep pace with the ground exactly; while the speed changes the phase runs ``t dv / stride_m``
cycles ahead of (or behind) the distance walked. The phase is rounded to one of :data:`N_PHASES` poses,
``phase_k = 2 pi k / N_PHASES``; a pedestrian slower than :data:`STANDING_BELOW_MPS` stands, in pose 0.

*Pose at phase phi.* The right leg (y < 0) swings forward by ``A_leg sin(phi)`` about its hip (at the top of
the leg, height ``0.47 h``), the left leg by ``-A_leg sin(phi)``; the arms counter-swing about the shoulders,
the right arm by ``-A_arm sin(phi)``, the left by ``A_arm sin(phi)``. Phase 0 (and pi): legs and arms
vertical, the rest pose; a quarter stride on: the right foot ``L sin(A_leg)`` ahead of the hip (L = 0.47 h,
the leg's length, measured at the middle of the sole). Limbs are rigid boxes (no knees or elbows); a swung
leg is lifted so its lowest corner stands on the ground. ``A_leg`` is :data:`LEG_SWING_DEG` and ``A_arm``
:data:`ARM_SWING_DEG`, each capped so the swung limb stays inside the traffic's box: the traffic's pedestrians
are 0.25-0.40 m long (a standing person's depth), which allows about 4-12 degrees of leg swing and 8-15 of
arm swing; a longer box shows the full swing. Every pose lies inside ``[-l/2, l/2] x [-w/2, w/2] x [0, h]``;
the rest pose fills it exactly (the torso spans the length, the arms the width, the head the height).

*Colours.* A pose is built from the actor's own Generator (``Stream.RENDER_ACTOR_MESH``) with the classic
pedestrian's draws (shirt, trousers, skin), so every pose of one pedestrian has the same colours, and the
same as its classic body.
"""

from __future__ import annotations

import numpy as np
import trimesh

from sensors.render.meshes import box
from sim.streams import Stream, stream_rng

#: Gait poses a cycle is rounded to (each built once per pedestrian, on first use).
N_PHASES = 8
#: Stride (one full gait cycle) per metre of height.
STRIDE_PER_HEIGHT = 0.78
#: Below this horizontal speed (m/s) a pedestrian stands, in the rest pose.
STANDING_BELOW_MPS = 0.2
#: Nominal swing amplitudes (degrees either side of vertical): hips and shoulders in a normal walk.
LEG_SWING_DEG = 20.0
ARM_SWING_DEG = 15.0
#: Depth (along x) of a leg and of an arm (metres), capped at 0.8 of the box's length.
LEG_DEPTH_M = 0.12
ARM_DEPTH_M = 0.08
#: The figure's proportions (fractions of the height; the classic pedestrian's).
LEG_FRACTION = 0.47
HEAD_FRACTION = 0.13


def stride_m(height_m: float | np.ndarray) -> float | np.ndarray:
    """The length of one gait cycle (metres) of a pedestrian ``height_m`` tall."""
    return STRIDE_PER_HEIGHT * height_m


def phase_offset(seed: int, actor_id: int) -> float:
    """A pedestrian's gait offset, cycles in [0, 1): ``stream_rng(seed, Stream.RENDER_LOOK, 4, actor_id)``."""
    return float(stream_rng(int(seed), Stream.RENDER_LOOK, 4, int(actor_id) & ((1 << 64) - 1)).uniform())


def phase_index(speed_mps: float, t_ns: int, height_m: float, offset: float) -> int:
    """The pose (0 .. N_PHASES - 1) of a pedestrian ``height_m`` tall moving at ``speed_mps`` at ``t_ns``
    with gait ``offset`` (cycles): the nearest of the quantised phases; 0 when it stands."""
    if not speed_mps >= STANDING_BELOW_MPS:
        return 0
    cycles = float(speed_mps) * (int(t_ns) * 1e-9) / float(stride_m(height_m)) + float(offset)
    return int(np.floor((cycles % 1.0) * N_PHASES + 0.5)) % N_PHASES


def phase_rad(index: int) -> float:
    """The gait phase (radians) of pose ``index``."""
    return 2.0 * np.pi * (int(index) % N_PHASES) / N_PHASES


def _depths(size_m: np.ndarray) -> tuple[float, float]:
    ln = float(size_m[0])
    return min(LEG_DEPTH_M, 0.8 * ln), min(ARM_DEPTH_M, 0.8 * ln)


def _max_swing(length_m: float, depth_m: float, half_room_m: float) -> float:
    """The largest angle (rad) a box ``depth_m`` deep and ``length_m`` long, pivoting at the middle of one end,
    may swing while its far corners stay within ``half_room_m`` of the pivot: L sin a + d/2 cos a <= room."""
    r = np.hypot(length_m, depth_m / 2)
    if half_room_m >= r:
        return np.pi / 2
    return max(0.0, float(np.arcsin(half_room_m / r) - np.arctan2(depth_m / 2, length_m)))


def amplitudes(size_m: np.ndarray) -> tuple[float, float]:
    """The swing amplitudes (leg, arm) in radians of a pedestrian of size ``(l, w, h)``: the nominal ones
    capped by the box's length."""
    size = np.asarray(size_m, dtype=np.float64)
    ln, h = float(size[0]), float(size[2])
    leg_d, arm_d = _depths(size)
    legs, arm_len = LEG_FRACTION * h, _arm_span(h)[1] - _arm_span(h)[0]
    return (min(np.deg2rad(LEG_SWING_DEG), _max_swing(legs, leg_d, ln / 2)),
            min(np.deg2rad(ARM_SWING_DEG), _max_swing(arm_len, arm_d, ln / 2)))


def _arm_span(h: float) -> tuple[float, float]:
    """The arm's bottom and top (its shoulder) heights, metres: the classic pedestrian's."""
    legs, head = LEG_FRACTION * h, HEAD_FRACTION * h
    return legs + 0.1, h - head - 0.05


def limb_angles(phase: float, size_m: np.ndarray) -> tuple[float, float, float, float]:
    """Forward swing (rad; positive: the far end forward, +x) of the right leg, left leg, right arm and left arm
    at gait ``phase`` (radians)."""
    leg, arm = amplitudes(size_m)
    s = float(np.sin(phase))
    return leg * s, -leg * s, -arm * s, arm * s


def _swung(part: trimesh.Trimesh, pivot_x: float, pivot_z: float, angle: float, stand: bool) -> trimesh.Trimesh:
    """``part`` rotated about the y axis through (pivot_x, ., pivot_z) so its far end moves forward by
    ``angle``; with ``stand``, lifted (or lowered) so its lowest point is on the ground."""
    v = np.array(part.vertices, dtype=np.float64)
    dx, dz = v[:, 0] - pivot_x, v[:, 2] - pivot_z
    c, s = np.cos(angle), np.sin(angle)
    v[:, 0] = pivot_x + dx * c - dz * s
    v[:, 2] = pivot_z + dx * s + dz * c
    if stand:
        v[:, 2] -= v[:, 2].min()
    out = trimesh.Trimesh(v, part.faces, process=False)
    out.visual = trimesh.visual.ColorVisuals(mesh=out, face_colors=part.visual.face_colors.copy())
    return out


def pedestrian_parts(size_m: np.ndarray, rng: np.random.Generator, phase: float = 0.0) -> list[trimesh.Trimesh]:
    """A walking pedestrian's boxes at gait ``phase`` (radians), body frame (x forward, y left, z up): right
    leg, left leg, torso, right arm, left arm, head. Colours from ``rng`` with the classic pedestrian's draws."""
    size = np.asarray(size_m, dtype=np.float64)
    ln, w, h = (float(v) for v in size)
    shirt = np.clip(rng.uniform(0.05, 0.8) * np.ones(3) + rng.uniform(-0.1, 0.1, 3), 0, 1)
    trousers = [np.array([0.08, 0.09, 0.12]), np.array([0.15, 0.18, 0.32]), np.array([0.35, 0.33, 0.30])][
        int(rng.integers(0, 3))]
    skin = np.array([0.85, 0.65, 0.50]) * rng.uniform(0.45, 1.05)
    legs, head = LEG_FRACTION * h, HEAD_FRACTION * h
    leg_d, arm_d = _depths(size)
    arm_lo, shoulder = _arm_span(h)
    head_d, head_w = min(0.2, ln), min(0.18, 0.72 * w)
    right_leg, left_leg, right_arm, left_arm = limb_angles(phase, size)
    return [
        _swung(box((-leg_d / 2, -0.36 * w, 0.0), (leg_d / 2, -0.02, legs), trousers), 0.0, legs, right_leg, True),
        _swung(box((-leg_d / 2, 0.02, 0.0), (leg_d / 2, 0.36 * w, legs), trousers), 0.0, legs, left_leg, True),
        box((-ln / 2, -0.36 * w, legs), (ln / 2, 0.36 * w, h - head), shirt),
        _swung(box((-arm_d / 2, -w / 2, arm_lo), (arm_d / 2, -0.36 * w, shoulder), shirt), 0.0, shoulder, right_arm,
               False),
        _swung(box((-arm_d / 2, 0.36 * w, arm_lo), (arm_d / 2, w / 2, shoulder), shirt), 0.0, shoulder, left_arm,
               False),
        box((-head_d / 2, -head_w / 2, h - head), (head_d / 2, head_w / 2, h), skin),
    ]


def pedestrian_mesh(size_m: np.ndarray, rng: np.random.Generator, phase: float = 0.0) -> trimesh.Trimesh:
    """A walking pedestrian at gait ``phase`` (radians) as one mesh (see :func:`pedestrian_parts`)."""
    size = np.asarray(size_m, dtype=np.float64)
    if size.shape != (3,) or not np.all(size > 0):
        raise ValueError(f"size_m: must be three positive lengths, got {size_m!r}")
    merged = trimesh.util.concatenate(pedestrian_parts(size, rng, phase))
    assert isinstance(merged, trimesh.Trimesh)
    return merged
