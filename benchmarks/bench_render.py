"""Benchmark the camera renderer (issue 4): frames per second per camera, the cost of a full
camera frame against one bare pyrender colour render of the same scene, and frame sets per
second.

A full camera frame is what ``CameraRenderer.render`` does: colour render, instance (SEG)
render, sky/haze/blur/noise, truth extraction with the solo renders for occluded actors.
The bare baseline is one ``OffscreenRenderer.render(scene)`` (colour + depth, as pyrender
returns it) of exactly the same scene, camera and node poses. A frame set is one instant
seen by every camera of the rig (A and B, plus the right camera with ``--stereo``), each
at its own timestamp (a fixed 7 ms offset here), with truth.

Per-drive setup (issue 14), first: what ``record_drive`` times as ``render_setup`` (building the
camera stage, ``harness.camera_stage.PyrenderCameras``: scene, meshes, GL contexts) for the
process's first drive (which also imports pyrender, builds the pooled GL contexts and the
guard-rail shapes), then for ``--setup-drives`` following drives of other seeds, each built twice:
on GL contexts of its own and on the pooled ones (``default_cameras``), both with the guard-rail
shapes the process has built already; with each, the first frame set rendered after it (compiled
shaders live in the contexts). Medians; the ratios following / first and pooled / own.

    python benchmarks/bench_render.py                       # ci-tiny traffic at 1280x960
    python benchmarks/bench_render.py --scenario highway-env --frames 20 --save /tmp/render
    python benchmarks/bench_render.py --scale 0.5 --frames 0 --setup-drives 4   # setup only, ci-tiny's rig
    python benchmarks/bench_render.py --looks plain,varied,randomised,dusk,night --setup-drives 0   # per look

Per look (``--looks``, issue 29): frame sets per second with each ``[look] preset`` on the same states,
the ratio to ``plain`` (aim: ``varied`` at most 1.5x the time of ``plain``), and where the extra time goes:
the milliseconds per frame set spent in each of the look's steps (shadows, gains, JPEG, the image flow, motion
blur, the rolling shutter's maps and warps, the lens's remaps; the rest of a frame is the plain renderer's work,
on a lens's larger pinhole canvas where the look distorts). Each step's time leaves out the steps it calls
(``blur`` is the exposure, ``sensors.render.motion.expose``, less the shutter's warp of the image, which
``rs-warp`` counts with those of the segmentation and the depth and their fills).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np


def _time_frame_sets(renderer: Any, run: Any, names: list[str], times_ns: list[int], offsets_ns: dict[str, int]
                     ) -> tuple[dict[str, list[float]], dict[str, list[float]], dict[str, int], list[float], dict]:
    """Render every camera at each time (full frames with truth), then once more bare (colour only).

    Returns (full render seconds per camera, bare render seconds per camera, boxes per camera,
    seconds per frame set, the last frame set's frames by camera).
    """
    per_camera = {name: [] for name in names}
    bare = {name: [] for name in names}
    boxes = dict.fromkeys(names, 0)
    set_times = []
    frames = {}
    for t in times_ns:
        t_set = time.perf_counter()
        for name in names:
            state = run.state_at(min(t + offsets_ns[name], run.duration_ns))
            t1 = time.perf_counter()
            frames[name] = renderer.render(name, state)
            per_camera[name].append(time.perf_counter() - t1)
            boxes[name] += len(frames[name].truth)
        set_times.append(time.perf_counter() - t_set)
        # The baseline: one bare colour render of the scene exactly as the last frame left it, per camera.
        for name in names:
            state = run.state_at(min(t + offsets_ns[name], run.duration_ns))
            renderer.render(name, state)  # poses the nodes and the camera for this camera
            t1 = time.perf_counter()
            renderer._renderer.render(renderer._scene)
            bare[name].append(time.perf_counter() - t1)
    return per_camera, bare, boxes, set_times, frames


def _time_drive_setup(rig: Any, run: Any, settings: Any, seed: int, *, reuse: bool) -> tuple[float, float]:
    """Seconds to build one drive's camera stage (``render_setup``) and to render its first frame set."""
    from harness.camera_stage import PyrenderCameras

    t0 = time.perf_counter()
    stage = PyrenderCameras(rig, run, settings, seed, reuse_contexts=reuse)
    t1 = time.perf_counter()
    stage.render(run.state_at(min(int(1.0e9), run.duration_ns)))
    t2 = time.perf_counter()
    stage.close()
    return t1 - t0, t2 - t1


def _print_setup(rig: Any, run: Any, settings: Any, seed: int, n_following: int) -> None:
    """The ``render_setup`` of the process's first drive, then of ``n_following`` drives (seeds
    ``seed + 1 ...``) without and with the pooled GL contexts, with their first frame sets."""
    first_setup, first_frames = _time_drive_setup(rig, run, settings, seed, reuse=True)
    own: list[tuple[float, float]] = []
    pooled: list[tuple[float, float]] = []
    for k in range(1, n_following + 1):  # the same seed both ways, alternating, so drift hits both alike
        own.append(_time_drive_setup(rig, run, settings, seed + k, reuse=False))
        pooled.append(_time_drive_setup(rig, run, settings, seed + k, reuse=True))
    own_setup, own_frames = (float(np.median(v)) for v in zip(*own, strict=True))
    pooled_setup, pooled_frames = (float(np.median(v)) for v in zip(*pooled, strict=True))
    print(f"render_setup per drive (median of {n_following} following drives; first frame set after it):")
    print(f"  {'drive':<40}{'setup s':>9}{'1st set s':>11}")
    print(f"  {'first in the process (imports, builds)':<40}{first_setup:9.3f}{first_frames:11.3f}")
    print(f"  {'following, GL contexts of its own':<40}{own_setup:9.3f}{own_frames:11.3f}")
    print(f"  {'following, pooled GL contexts (default)':<40}{pooled_setup:9.3f}{pooled_frames:11.3f}")
    print(f"  following / first: {pooled_setup / first_setup:.3f}   pooled / own: setup {pooled_setup / own_setup:.3f},"
          f" setup + first frame set {(pooled_setup + pooled_frames) / (own_setup + own_frames):.3f}")


def _print_table(names: list[str], per_camera: dict[str, list[float]], bare: dict[str, list[float]],
                 boxes: dict[str, int], set_times: list[float], n_times: int) -> None:
    """Per camera: full fps and ms, bare ms, their ratio and boxes per frame; then frame sets per second."""
    print(f"{'camera':<14}{'full fps':>10}{'full ms':>10}{'bare ms':>10}{'ratio':>8}{'boxes/frame':>13}")
    for name in names:
        full_ms, bare_ms = 1e3 * np.median(per_camera[name]), 1e3 * np.median(bare[name])
        print(f"{name:<14}{1e3 / full_ms:10.2f}{full_ms:10.1f}{bare_ms:10.1f}{full_ms / bare_ms:8.2f}"
              f"{boxes[name] / n_times:13.1f}")
    print(f"frame sets ({'+'.join(names)} with truth): {1.0 / np.median(set_times):.2f} per second "
          f"(median of {len(set_times)})")


#: Each step: the owner and the names of the functions whose time (less their timed calls') it counts.
_LOOK_STEPS = {"shadows": ("renderer", "_cast_shadows"), "metering": ("effects", "metered_luma"),
               "gains": ("effects", "apply_gains"), "jpeg": ("effects", "jpeg_round_trip"),
               "to-linear": ("effects", "linear"), "to-8bit": ("effects", "to_srgb8"),
               "lamplight": ("lighting", "lamp_light"), "glare": ("lighting", "veiling_glare"),
               "glows": ("lighting", "add_glows"), "flow": ("render", "pixel_flow"), "blur": ("render", "expose"),
               "rs-maps": ("render", "rolling_shutter"), "rs-warp": ("shutter", "apply", "place"),
               "lens": ("lens", "apply"), "paved": ("weather", "paved"), "wet": ("weather", "wet_ground")}


#: Looks the benchmark knows beside the presets: the plain look at dusk, at night and in 20 mm/h of rain by day
#: (lamps, auto-exposure).
_CONDITIONS = {"dusk": {"solar_elevation_deg": (3.0, 3.0)}, "night": {"solar_elevation_deg": (-12.0, -12.0)},
               "rain": {"solar_elevation_deg": (30.0, 30.0), "rain_mm_h": (20.0, 20.0)}}


def _look(name: str) -> Any:
    from sensors.render.look import LookSettings

    if name in _CONDITIONS:
        return LookSettings(lamps=True, auto_exposure=True, **_CONDITIONS[name])
    return LookSettings(preset=name)


def _one_look(rig: Any, run: Any, settings: Any, seed: int, preset: str, times_ns: list[int],
              offsets_ns: dict[str, int], spent: dict[str, float]) -> list[float]:
    """Seconds per frame set with ``preset``; ``spent`` holds the seconds in each look step after it."""
    from sensors.render.renderer import CameraRenderer

    names = [c.name for c in rig.cameras]
    set_times = []
    with CameraRenderer(rig, run.static_world, settings, seed=seed, actor_ids=run.actor_ids,
                        actor_classes=run.classes, actor_sizes_m=run.size_m, look=_look(preset)) as r:
        for name in names:  # warm up: uploads and compiles
            r.render(name, run.state_at(times_ns[0]))
        spent.update(dict.fromkeys(spent, 0.0))
        for t in times_ns:
            t0 = time.perf_counter()
            for name in names:
                r.render(name, run.state_at(min(t + offsets_ns[name], run.duration_ns)))
            set_times.append(time.perf_counter() - t0)
    return set_times


def _time_looks(rig: Any, run: Any, settings: Any, seed: int, presets: list[str], times_ns: list[int],
                offsets_ns: dict[str, int]) -> None:
    """Frame sets per second with each look preset, its ratio to plain, and the time in each look step."""
    from sensors.render import effects, lighting, weather
    from sensors.render import renderer as renderer_module
    from sensors.render.renderer import CameraRenderer

    spent: dict[str, float] = dict.fromkeys(_LOOK_STEPS, 0.0)
    from sensors.render.motion import RollingShutter

    owners = {"renderer": CameraRenderer, "effects": effects, "lighting": lighting, "render": renderer_module,
              "shutter": RollingShutter, "lens": renderer_module._Lens, "weather": weather}
    hooks = [(step, owner, name) for step, (owner, *names) in _LOOK_STEPS.items() for name in names]
    originals = {(owner, name): getattr(owners[owner], name) for _, owner, name in hooks}

    inside: list[float] = []  # per timed call now running: the seconds its own timed calls took

    def timed(step: str, fn: Any) -> Any:
        def wrapper(*args: Any, **kwargs: Any) -> Any:  # a step's time less its timed steps' (no double count)
            t0 = time.perf_counter()
            inside.append(0.0)
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed, nested = time.perf_counter() - t0, inside.pop()
                spent[step] += elapsed - nested
                if inside:
                    inside[-1] += elapsed
        return wrapper

    set_times: dict[str, list[float]] = {p: [] for p in presets}
    step_s: dict[str, dict[str, float]] = {p: dict.fromkeys(_LOOK_STEPS, 0.0) for p in presets}
    try:
        for step, owner, name in hooks:
            setattr(owners[owner], name, timed(step, originals[owner, name]))
        assert renderer_module.effects is effects and renderer_module.lighting is lighting
        assert renderer_module.weather is weather
        # Two rounds over the presets, in turn, so that a drift of the machine hits them alike; before them,
        # one uncounted pass of the first preset (the process's first look renderer pays for warming up).
        _one_look(rig, run, settings, seed, presets[0], times_ns, offsets_ns, spent)
        for _ in range(2):
            for preset in presets:
                set_times[preset] += _one_look(rig, run, settings, seed, preset, times_ns, offsets_ns, spent)
                for k, v in spent.items():
                    step_s[preset][k] += v / (2 * len(times_ns))
    finally:
        for _, owner, name in hooks:
            setattr(owners[owner], name, originals[owner, name])
    rows = [(p, float(np.median(set_times[p])), step_s[p]) for p in presets]
    base = next((r[1] for r in rows if r[0] == "plain"), rows[0][1])
    print(f"per look ({2 * len(times_ns)} frame sets each over two rounds, medians; ms per frame set in each look "
          "step):")
    print(f"  {'preset':<12}{'sets/s':>8}{'ms/set':>9}{'vs plain':>10}" + "".join(f"{k:>10}" for k in _LOOK_STEPS))
    for preset, seconds, steps in rows:
        print(f"  {preset:<12}{1.0 / seconds:8.2f}{1e3 * seconds:9.1f}{seconds / base:9.2f}x"
              + "".join(f"{1e3 * steps[k]:10.1f}" for k in _LOOK_STEPS))
    if any(r[0] == "varied" for r in rows):
        varied = next(r[1] for r in rows if r[0] == "varied")
        print(f"  varied / plain: {varied / base:.2f}x the time (aim <= 1.5x)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="ci-tiny", help="shipped scenario name or TOML path")
    parser.add_argument("--scale", type=float, default=1.0, help="rig scale (1.0 = 1280x960)")
    parser.add_argument("--frames", type=int, default=8, help="frame sets to time")
    parser.add_argument("--seconds", type=float, default=6.0, help="seconds of traffic to simulate")
    parser.add_argument("--stereo", action="store_true", help="also render the right camera")
    parser.add_argument("--save", type=Path, default=None, help="write the last frame set's PNGs and quick-looks here")
    parser.add_argument("--looks", default="",
                        help="comma-separated [look] presets to time on the same states (plain,varied,randomised)")
    parser.add_argument("--setup-drives", type=int, default=2,
                        help="following drives whose render_setup is timed without and with pooled contexts (0: none)")
    args = parser.parse_args()
    from sensors.render.look import PRESETS

    looks = list(dict.fromkeys(p.strip() for p in args.looks.split(",") if p.strip()))
    unknown = [p for p in looks if p not in PRESETS and p not in _CONDITIONS]
    if unknown:
        parser.error(f"--looks: unknown look {unknown[0]!r} (known: {', '.join([*PRESETS, *_CONDITIONS])})")

    from harness.scenario import load_scenario
    from sensors.rig import build_rig
    from sim import run_traffic

    scenario = load_scenario(args.scenario)
    t0 = time.perf_counter()
    run = run_traffic(scenario.traffic, scenario.ego, scenario.world, args.seconds, scenario.seed)
    traffic_s = time.perf_counter() - t0
    rig = build_rig(dataclasses.replace(scenario.rig, scale=args.scale, stereo=args.stereo or scenario.rig.stereo))
    size = rig.camera_a.image_size
    print(f"scenario {scenario.name}  {run.backend}  {len(run.actor_ids)} actors  {size.width_px}x{size.height_px}  "
          f"cameras {', '.join(c.name for c in rig.cameras)}   traffic {traffic_s:.2f} s")
    if args.setup_drives > 0:  # first: the first drive of the process is the one that imports pyrender
        _print_setup(rig, run, scenario.cameras, scenario.seed, args.setup_drives)
    if args.frames <= 0:
        return 0

    from sensors.render.renderer import CameraRenderer, write_png, write_quicklook

    t0 = time.perf_counter()
    renderer = CameraRenderer(rig, run.static_world, scenario.cameras, seed=scenario.seed, actor_ids=run.actor_ids,
                              actor_classes=run.classes, actor_sizes_m=run.size_m)
    build_s = time.perf_counter() - t0
    names = [c.name for c in rig.cameras]
    print(f"scene build {build_s:.2f} s")

    start_ns = int(1.0e9)
    step_ns = max((run.duration_ns - start_ns) // max(args.frames, 1), 1)
    times_ns = [start_ns + i * step_ns for i in range(args.frames)]
    offsets_ns = {name: 7_000_000 * k for k, name in enumerate(names)}
    # Warm up: first renders compile shaders and upload meshes.
    for name in names:
        renderer.render(name, run.state_at(times_ns[0]))

    per_camera, bare, boxes, set_times, frames = _time_frame_sets(renderer, run, names, times_ns, offsets_ns)
    _print_table(names, per_camera, bare, boxes, set_times, len(times_ns))
    if looks:
        _time_looks(rig, run, scenario.cameras, scenario.seed, looks, times_ns, offsets_ns)
    if args.save is not None:
        args.save.mkdir(parents=True, exist_ok=True)
        for name, frame in frames.items():
            write_png(args.save / f"{name}.png", frame.rgb)
            write_quicklook(args.save / f"{name}_truth.png", frame)
        print(f"wrote {args.save}")
    renderer.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
