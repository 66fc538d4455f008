"""Recording a drive: one scenario in, one Drive out (``rvd simulate``; docs/architecture.md, Data flow).

:func:`record_drive` runs the stages in order, each a function of its own and each timed
(:class:`StageTimes`):

1. **traffic**: :func:`sim.run_traffic` gives every tick of the run (a :class:`sim.state.TrafficRun`),
   the world built for the scenario's horizon.
2. **clocks**: camera and radar timestamps from :mod:`sensors.clocks` (never in sync).
3. **radar** (:func:`record_radar`): one :class:`sensors.radar.RadarModel` scan per radar tick of the
   world interpolated at that instant (``TrafficRun.state_at``), each with its own Generator.
4. **egomotion** (:func:`estimate_egomotion`): the simulated stereo VO at every camera timestamp.
5. **render** (:func:`render_frames`): every camera of the rig renders the frames chosen by
   ``[recording] render_frames``: ``"all"``, or ``"selected"``: only the frames
   :func:`rvd.frame_selection.select_frames` keeps (paper III-E: within 10 ms of a radar scan, then
   every 5th), about 1 in 15, since rendering dominates the cost. Timestamps of every frame are
   recorded either way and meta says which mode was used. Frame encoding runs in a worker thread while
   the next frame set renders. ``render_setup`` (scene and meshes, once per drive; the GL contexts are
   pooled per process by ``default_cameras``, so a worker's following drives skip them) is timed apart.
6. **detector** (:func:`emulate_detector`): the emulated labelling detector on the rendered frames of
   the ``[detector] cameras``, each frame from its own Generator.
7. **write**: a :class:`rvd.drive.DriveWriter`: atomic files, manifest last.

Randomness: every stage draws from its own named stream (:mod:`sim.streams`), keyed by what it draws
for, so the same scenario and seed give the same drive byte for byte, a shorter drive is the first
part of a longer one, and ``"selected"`` agrees with ``"all"`` on the frames both render.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, overload

import numpy as np

import sim
from harness.camera_stage import CameraFactory, CameraStage, default_cameras
from harness.drive_tables import (
    actor_truth_table,
    camera_truth_table,
    ego_pose_table,
    radar_tables,
    stack_clutter,
    static_world_table,
)
from harness.scenario import RecordingSettings, Scenario
from rvd import drive as rd
from rvd.calibration import Rig
from rvd.frame_codec import frame_bytes
from rvd.frame_selection import select_frames
from rvd.host_memory import release_freed_memory
from rvd.locks import folder_lock, running_command
from rvd.progress import progress as progress_bar
from rvd.timing import StageTimer
from rvd.typed_config import to_dict
from sensors import radar as rm
from sensors.clocks import sensor_timestamps_ns
from sensors.detector_emulation import contrast_factor, emulate_frames
from sensors.egomotion import build_estimator, egomotion_rng, true_motion_sequence
from sensors.render.look import lens_rig
from sensors.rig import build_rig
from sim.state import ACTOR_CLASSES, ROADSIDE_KINDS, TrafficRun, WorldState
from sim.streams import Stream, stream_rng

_CAMERA_NUMBER = {"camera_a": 0, "camera_b": 1, "camera_right": 2}
#: Radar scans stacked at a time (:func:`record_radar`); any number gives the same tables.
_RADAR_CHUNK_SCANS = 200
STAGES = ("traffic", "radar", "egomotion", "render_setup", "render", "detector", "write")


class StageTimes(StageTimer):
    """:class:`rvd.timing.StageTimer` over :data:`STAGES`, with the counts of frame sets rendered and
    radar scans made."""

    def __init__(self) -> None:
        super().__init__(STAGES)
        self.frame_sets = 0
        self.radar_scans = 0


def detector_rng(seed: int, camera: str) -> Callable[[int], np.random.Generator]:
    """The emulated detector's Generator for each frame of ``camera`` (``Stream.DETECTOR``, camera, frame),
    so a frame's detections do not depend on which other frames were rendered."""
    number = _CAMERA_NUMBER[camera]
    return lambda frame: stream_rng(seed, Stream.DETECTOR, number, frame)


def frames_to_render(camera_t_ns: np.ndarray, radar_t_ns: np.ndarray, settings: RecordingSettings) -> np.ndarray:
    """Indices (K,) int64 of the camera frames to render under ``settings``."""
    if settings.render_frames == "all":
        return np.arange(len(camera_t_ns), dtype=np.int64)
    return select_frames(camera_t_ns, radar_t_ns, max_offset_ns=round(settings.selection_max_offset_ms * 1e6),
                         every=settings.selection_every)


@dataclass(frozen=True)
class SensorTimes:
    """Every camera frame's and radar scan's timestamp, (F,) and (S,) int64 ns."""

    camera_t_ns: np.ndarray
    radar_t_ns: np.ndarray


@dataclass
class Rendered:
    """What the render stage gives: the frames rendered (K,), per camera the truth rows of each frame
    and the clutter boxes in view, and the conditions the renderer drew."""

    frames: np.ndarray
    truth_rows: dict[str, list[dict[str, np.ndarray]]] = field(default_factory=dict)
    clutter_rows: dict[str, list[tuple[int, np.ndarray]]] = field(default_factory=dict)
    conditions: dict[str, Any] = field(default_factory=dict)


def record_radar(scenario: Scenario, rig: Rig, traffic: TrafficRun, radar_t_ns: np.ndarray
                 ) -> tuple[rd.RadarScans, rd.RadarTruth, np.ndarray]:
    """Stage 3: one scan per radar timestamp; the drive's radar tables and each static object's RCS (K,)."""
    model = rm.RadarModel(scenario.radar, rig.radar, traffic.static_world, seed=scenario.seed)
    parts = []  # stacked a chunk at a time: a long drive never holds every scan's small arrays at once
    for start in range(0, len(radar_t_ns), _RADAR_CHUNK_SCANS):
        chunk = range(start, min(start + _RADAR_CHUNK_SCANS, len(radar_t_ns)))
        parts.append(rm.stack_scans([model.scan(traffic.state_at(int(radar_t_ns[i])), model.scan_rng(i))
                                     for i in chunk]))
    stacked = rm.concat_stacked(parts)
    del parts
    radar_scans, radar_truth = radar_tables(stacked)
    return radar_scans, radar_truth, model.object_rcs_dbsm()


class StatesAt(Sequence[WorldState]):
    """The world at each of ``t_ns`` (F,) int64, made on demand (``TrafficRun.state_at``), never kept.

    A drive's camera frames are tens of thousands on a long drive and a state is a few kB, so the
    list of them all grew the recorder by about 0.1 MB per simulated second; the ego-motion stage
    reads each state once and the render stage only the frames it renders."""

    def __init__(self, traffic: TrafficRun, t_ns: np.ndarray) -> None:
        self._traffic = traffic
        self._t_ns = np.asarray(t_ns, dtype=np.int64)

    def __len__(self) -> int:
        return int(self._t_ns.shape[0])

    @overload
    def __getitem__(self, index: int) -> WorldState: ...

    @overload
    def __getitem__(self, index: slice) -> list[WorldState]: ...

    def __getitem__(self, index: int | slice) -> WorldState | list[WorldState]:
        if isinstance(index, slice):
            return [self._traffic.state_at(int(t)) for t in self._t_ns[index]]
        return self._traffic.state_at(int(self._t_ns[index]))


def estimate_egomotion(scenario: Scenario, states: Sequence[WorldState]) -> rd.EgoMotion:
    """Stage 4: the ego-motion estimate at every camera frame's world state (read once, in order)."""
    estimator = build_estimator(scenario.egomotion)
    est = estimator.estimate(true_motion_sequence(states), egomotion_rng(scenario.seed))
    return rd.EgoMotion(t_ns=est.t_ns, velocity_mps=est.velocity_mps, yaw_rate_rad_s=est.yaw_rate_rad_s)


def render_frames(cameras: CameraStage, names: tuple[str, ...], states: Sequence[WorldState], frames: np.ndarray,
                  writer: rd.DriveWriter, settings: RecordingSettings, times: StageTimes, *, show_progress: bool,
                  desc: str, on_frame: Callable[[int, int], None] | None) -> Rendered:
    """Stage 5: render ``frames`` on every camera and write their frame files; gather their truth.

    Frame encoding (Zstandard releases the GIL) runs in a worker thread while the next frame set renders; at
    most a few frame sets wait, so memory stays bounded. File bytes do not depend on write order.
    """
    out = Rendered(frames=frames, truth_rows={n: [] for n in names}, clutter_rows={n: [] for n in names},
                   conditions=cameras.conditions())
    encoder = ThreadPoolExecutor(max_workers=1, thread_name_prefix="frame-encode")
    pending: deque[tuple[str, int, Future[bytes]]] = deque()
    bar = progress_bar(total=len(frames), desc=desc, unit="frame set", enabled=show_progress)

    def drain(keep: int) -> None:
        while len(pending) > keep:
            name, index, future = pending.popleft()
            writer.write_frame_file(name, index, future.result())

    try:
        for done, i in enumerate(frames, start=1):
            with times.stage("render"):
                shots = cameras.render(states[int(i)])
            with times.stage("write"):
                for name in names:
                    shot = shots[name]
                    pending.append((name, int(i), encoder.submit(frame_bytes, shot.rgb, settings.frame_compression)))
                    n = len(np.asarray(shot.truth["actor_id"]))
                    out.truth_rows[name].append({"frame_index": np.full(n, i, np.int64), **shot.truth})
                    out.clutter_rows[name].append((int(i), shot.clutter_boxes_xyxy_px))
                drain(keep=2 * len(names))
            times.frame_sets += 1
            bar.update(1)
            if on_frame is not None:
                on_frame(done, len(frames))
        with times.stage("write"):
            drain(keep=0)
    finally:
        encoder.shutdown(wait=True, cancel_futures=True)
        bar.close()
    return out


def emulate_detector(scenario: Scenario, rig: Rig, rendered: Rendered,
                     camera_truth: dict[str, rd.CameraTruth]) -> dict[str, rd.Detections]:
    """Stage 6: the emulated labelling detector on every ``[detector] cameras`` camera of the rig."""
    det = scenario.detector
    names = {c.name for c in rig.cameras}
    out: dict[str, rd.Detections] = {}
    for name in (c for c in det.cameras if c in names) if det.enabled else ():
        size = rig.camera(name).image_size
        t = camera_truth[name]
        cfi, cbox = stack_clutter(rendered.clutter_rows[name])
        # The contrast term (off by default: a factor of exactly 1) scales the visibility the detector sees.
        seen = t.visibility * contrast_factor(t.contrast, det)
        out[name] = emulate_frames(rendered.frames, t.frame_index, t.boxes_xyxy_px, t.class_id, seen,
                                   width_px=size.width_px, height_px=size.height_px, settings=det,
                                   frame_rng=detector_rng(scenario.seed, name), clutter_frame_index=cfi,
                                   clutter_boxes_xyxy_px=cbox).detections
    return out


def record_drive(scenario: Scenario, out: str | Path, *, force: bool = False, progress: bool = False,
                 times: StageTimes | None = None, on_frame: Callable[[int, int], None] | None = None,
                 camera_factory: CameraFactory | None = None) -> Path:
    """Run ``scenario`` and write its drive to ``out`` (see the module docstring); returns ``out``.

    ``force`` replaces an existing drive. While it runs, ``OUT.lock`` beside the drive is held
    (:func:`rvd.locks.folder_lock`): a second writer of the same drive is refused naming this pid.
    ``progress`` shows a bar over the frames rendered (on a terminal). ``times`` collects per-stage
    wall-clock times. ``on_frame(done, total)`` is called after each rendered frame set (tests use it
    to interrupt a run). ``camera_factory(rig, traffic,
    camera_settings, seed)`` builds the camera stage (default: the pyrender renderer); it also gets
    ``look=`` (a ``LookSettings``) when the scenario has a ``[look]`` table.
    """
    times = times if times is not None else StageTimes()
    rig = lens_rig(build_rig(scenario.rig), scenario.look, scenario.seed)  # with the look's lenses, if any
    names = tuple(c.name for c in rig.cameras)
    # The writer checks the destination first, so a refused --force costs nothing. The lock (OUT.lock, beside
    # the drive: rvd.locks) is taken before that, so a second writer is refused before it touches OUT.partial.
    with folder_lock(out, running_command("simulate"), sibling=True), rd.DriveWriter(Path(out), force=force) as writer:
        writer.write_calibration(rig)
        with times.stage("traffic"):
            traffic = sim.run_traffic(scenario.traffic, scenario.ego, scenario.world, scenario.duration_s,
                                      scenario.seed, horizon_s=scenario.horizon_s)
        # Each stage below builds its tables from many small pieces; glibc would keep the freed heap, so
        # a long drive's resident set would stay at every stage's peak (benchmarks/bench_memory.py).
        release_freed_memory()
        t = sensor_timestamps_ns(scenario.clocks, traffic.duration_ns, scenario.seed)
        clock = SensorTimes(camera_t_ns=t["camera"], radar_t_ns=t["radar"])
        with times.stage("radar"):
            radar_scans, radar_truth, rcs = record_radar(scenario, rig, traffic, clock.radar_t_ns)
            times.radar_scans = radar_scans.n_scans
        release_freed_memory()
        with times.stage("egomotion"):
            states = StatesAt(traffic, clock.camera_t_ns)
            egomotion = estimate_egomotion(scenario, states)
        frames = frames_to_render(clock.camera_t_ns, clock.radar_t_ns, scenario.recording)
        with times.stage("render_setup"):  # scene and meshes per drive; GL contexts pooled per process
            # A factory is called as (rig, traffic, cameras, seed) and gets look= only when the scenario has a [look].
            look = {} if scenario.look is None else {"look": scenario.look}
            cameras = (camera_factory or default_cameras)(rig, traffic, scenario.cameras, scenario.seed, **look)
        try:
            rendered = render_frames(cameras, names, states, frames, writer, scenario.recording, times,
                                     show_progress=progress, desc=f"simulate {scenario.name}", on_frame=on_frame)
        finally:
            cameras.close()
            del cameras  # its scene's meshes (the static world's, a long drive's largest arrays) go before writing
            release_freed_memory()
        with times.stage("write"):
            camera_truth = {n: camera_truth_table(frames, rendered.truth_rows[n]) for n in names}
        with times.stage("detector"):
            detections = emulate_detector(scenario, rig, rendered, camera_truth)
        with times.stage("write"):
            writer.write_meta(drive_meta(scenario, traffic, rig, clock, rendered, detections))
            for name in names:
                writer.write_camera_timestamps(name, clock.camera_t_ns)
                writer.write_truth_camera(name, camera_truth[name])
            for name, det in detections.items():
                writer.write_detections(name, det)
            writer.write_radar(radar_scans)
            writer.write_truth_radar(radar_truth)
            writer.write_egomotion(egomotion)
            writer.write_truth_ego_poses(ego_pose_table(traffic))
            writer.write_truth_actors(actor_truth_table(traffic))
            writer.write_truth_static_world(static_world_table(traffic.static_world, rcs))
            writer.close()
    return Path(out)


def drive_meta(scenario: Scenario, traffic: TrafficRun, rig: Rig, clock: SensorTimes, rendered: Rendered,
               detections: dict[str, rd.Detections]) -> dict[str, Any]:
    """meta.json of the drive (docs/drive-format.md): the scenario as run and what was recorded."""
    rec = scenario.recording
    cam_t, radar_t, render_idx = clock.camera_t_ns, clock.radar_t_ns, rendered.frames
    return {
        "scenario": scenario.to_dict(),
        "scenario_file": Path(scenario.source).name if scenario.source else None,
        # the files the world is made from (a network, an .xosc): relative to the scenario's folder, with their
        # SHA-256; absent when there are none (a drive of a built-in network keeps its meta of before)
        **({"sources": sources} if (sources := scenario.sources()) else {}),
        # an .xosc's parameters as run, every declared one (docs/openscenario.md); absent without an .xosc
        **({} if (osc_params := scenario.openscenario_parameters()) is None else
           {"openscenario_parameters": osc_params}),
        "seed": scenario.seed,
        "duration_ns": int(traffic.duration_ns),
        "traffic": {"backend": traffic.backend, "tick_ns": int(traffic.tick_ns),
                    "n_actors": len(traffic.actor_ids), "horizon_s": scenario.horizon_s},
        "sensors": {
            "cameras": {c.name: {"n_frames": len(cam_t), "rate_hz": scenario.clocks.camera.rate_hz,
                                 "width_px": c.image_size.width_px, "height_px": c.image_size.height_px}
                        for c in rig.cameras},
            "radar": {"n_scans": len(radar_t), "rate_hz": scenario.clocks.radar.rate_hz,
                      "model": "delphi-esr-2.5-like", "settings": to_dict(scenario.radar)},
            "egomotion": {"estimator": scenario.egomotion.estimator, "rate": "camera frames",
                          "settings": to_dict(scenario.egomotion)},
            "clocks": to_dict(scenario.clocks),
        },
        "rendering": {
            "mode": rec.render_frames,
            "selection_max_offset_ns": round(rec.selection_max_offset_ms * 1e6),
            "selection_every": rec.selection_every,
            "n_rendered": len(render_idx),
            "conditions": rendered.conditions,
        },
        "detections": {
            "detector": "emulated-yolo-kitti",
            "cameras": sorted(detections),
            "settings": to_dict(scenario.detector),
        },
        "truth": {
            "actor_classes": list(ACTOR_CLASSES),
            "roadside_kinds": list(ROADSIDE_KINDS),
            "label_classes": {str(k): v for k, v in rd.LABEL_CLASSES.items()},
            "radar_sources": {str(k): v for k, v in rd.RADAR_SOURCES.items()},
            "ego_size_m": [float(v) for v in traffic.ego_size_m],
        },
    }
