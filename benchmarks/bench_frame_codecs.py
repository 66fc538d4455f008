"""Benchmark: lossless codecs for the recorded camera frames, against a bare copy of the raw pixels.

    python benchmarks/bench_frame_codecs.py [--drive DRIVE] [--frames 20] [--repeat 3] [--threads 1]

Labelling decodes every frame it keeps, and with OpenCV's PNG at zlib level 1 (drive versions 1-3) that
decode was most of its time at 1280 x 960; these figures chose drive version 4's codec (``rvd.frame_codec``,
docs/labelling.md "The frame codec"), which this measures beside the others. This prints,
per codec and setting that is installed, on real rendered frames: the decode time per frame in CPU
milliseconds (the process's CPU time: what a core spends, whatever else runs), the encode time, the
bytes per frame and per second of driving (both cameras at the drive's rendered frame rate), each
decode checked to give the very pixels back. The baseline is a bare copy of the raw (H, W, 3) array.

The frames: ``--drive DRIVE``'s (both cameras), else a 3 s ci-tiny drive at the full rig (1280 x 960)
made through the drive cache (docs/ci.md). Codecs beyond OpenCV's are measured when their package is
importable (``pyspng``, ``qoi``, ``imagecodecs``: none is a dependency of rvd; install them beside it to
measure them). ``--threads``: OpenCV's and imagecodecs' threads (1: one core's figure).
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np


def _cpu_ms(fn: Callable[[], object], repeat: int) -> float:
    """The median CPU time of ``fn`` in ms over ``repeat`` calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(repeat):
        t = time.process_time()
        fn()
        times.append((time.process_time() - t) * 1e3)
    return statistics.median(times)


def _codecs(threads: int) -> list[tuple[str, Callable[[np.ndarray], bytes], Callable[[bytes], np.ndarray]]]:
    """(name, encode RGB -> bytes, decode bytes -> RGB) of every codec installed."""
    import cv2

    cv2.setNumThreads(threads)
    rgb_flag = getattr(cv2, "IMREAD_COLOR_RGB", cv2.IMREAD_COLOR)

    def cv_png(level: int, strategy: int | None = None) -> Callable[[np.ndarray], bytes]:
        params = [cv2.IMWRITE_PNG_COMPRESSION, level]
        if strategy is not None:
            params += [cv2.IMWRITE_PNG_STRATEGY, strategy]
        return lambda rgb: cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]), params)[1].tobytes()

    def cv_decode(data: bytes) -> np.ndarray:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), rgb_flag)
        return img if rgb_flag != cv2.IMREAD_COLOR else img[..., ::-1]

    out = [(f"opencv png level {lv}", cv_png(lv), cv_decode) for lv in (0, 1, 3, 6)]
    out.append(("opencv png level 1, huffman only", cv_png(1, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY), cv_decode))
    out.append(("opencv png level 1, rle", cv_png(1, cv2.IMWRITE_PNG_STRATEGY_RLE), cv_decode))
    from rvd.frame_codec import frame_bytes, frame_rgb

    out.append(("rvd.frame_codec (the drive's: zstandard level 1 of the .npy)", frame_bytes, frame_rgb))
    try:
        pyspng = importlib.import_module("pyspng")
        out.append(("pyspng decode (of opencv png level 1)", cv_png(1), pyspng.load))
    except ImportError:
        print("pyspng: not installed (pip install pyspng to measure it)")
    try:
        qoi = importlib.import_module("qoi")
        out.append(("qoi (qoi package)", lambda rgb: bytes(qoi.encode(np.ascontiguousarray(rgb))), qoi.decode))
    except ImportError:
        print("qoi: not installed (pip install qoi to measure it)")
    try:
        ic = importlib.import_module("imagecodecs")
    except ImportError:
        print("imagecodecs: not installed (pip install imagecodecs to measure its codecs)")
        return out
    candidates = [
        ("imagecodecs qoi", "QOI", ic.qoi_encode, getattr(ic, "qoi_decode", None)),
        ("imagecodecs spng level 1", "SPNG", lambda rgb: ic.spng_encode(rgb, level=1),
         getattr(ic, "spng_decode", None)),
        ("imagecodecs webp lossless", "WEBP", lambda rgb: ic.webp_encode(rgb, lossless=True, level=0),
         getattr(ic, "webp_decode", None)),
        ("imagecodecs jpeg-xl lossless effort 1", "JPEGXL",
         lambda rgb: ic.jpegxl_encode(rgb, lossless=True, effort=1, numthreads=threads),
         (lambda b: ic.jpegxl_decode(b, numthreads=threads)) if hasattr(ic, "jpegxl_decode") else None),
        ("imagecodecs lz4 (raw pixels)", "LZ4", lambda rgb: ic.lz4_encode(np.ascontiguousarray(rgb).tobytes()),
         None),
        ("imagecodecs zstd level 1 (raw pixels)", "ZSTD",
         lambda rgb: ic.zstd_encode(np.ascontiguousarray(rgb).tobytes(), level=1), None),
    ]
    for name, codec, enc, dec in candidates:
        if not getattr(getattr(ic, codec, None), "available", False):
            print(f"{name}: not available in this imagecodecs build")
            continue
        if codec in ("LZ4", "ZSTD"):
            raw_decode = ic.lz4_decode if codec == "LZ4" else ic.zstd_decode
            out.append((name, enc, _raw_decoder(raw_decode)))
        elif dec is not None:
            out.append((name, enc, dec))
    return out


_SHAPE: list[tuple[int, ...]] = []


def _raw_decoder(decode: Callable[[bytes], bytes]) -> Callable[[bytes], np.ndarray]:
    """A raw-pixel codec's decoder: the bytes back into the frames' (H, W, 3) shape."""
    return lambda b: np.frombuffer(decode(b), np.uint8).reshape(_SHAPE[0])


def _frames(args: argparse.Namespace) -> tuple[list[np.ndarray], float]:
    """Up to ``--frames`` frames of both cameras, and the rendered frames per second of driving per camera."""
    from rvd.drive import open_drive

    if args.drive:
        drive_dir = Path(args.drive)
    else:
        from harness.check.cache import cached_drive
        from harness.scenario import load_scenario

        scenario = load_scenario("ci-tiny", {"rig.scale": 1.0, "duration_s": 3.0, "world_horizon_s": 3.0})
        drive_dir = cached_drive(scenario, say=print)
    drive = open_drive(drive_dir)
    frames = []
    for camera in ("camera_a", "camera_b"):
        indices = list(drive.rendered_frames(camera))[: args.frames // 2]
        frames += [img for _, img in drive.frames(camera, indices)]
    seconds = float(drive.meta.get("duration_s") or drive.meta["scenario"]["duration_s"])
    return frames, len(drive.rendered_frames("camera_a")) / seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drive", help="a recorded drive whose frames to use (default: a 3 s ci-tiny drive, full rig)")
    ap.add_argument("--frames", type=int, default=20, help="frames to time (half from each camera)")
    ap.add_argument("--repeat", type=int, default=3, help="timed calls per frame (median)")
    ap.add_argument("--threads", type=int, default=1, help="codec threads (1: one core's figures)")
    args = ap.parse_args()
    frames, per_s = _frames(args)
    _SHAPE.append(frames[0].shape)
    h, w = frames[0].shape[:2]
    base = statistics.median(_cpu_ms(lambda f=f: f.copy(), args.repeat) for f in frames)
    print(f"{len(frames)} frames of {w} x {h}; {per_s:.2f} rendered frames per second of driving per camera")
    print(f"baseline, a copy of the raw pixels: {base:.2f} CPU ms per frame")
    print(f"{'codec':<42} {'decode ms':>9} {'x base':>7} {'frames/CPU-s':>12} {'encode ms':>9} "
          f"{'kB/frame':>9} {'MB per s driven':>15}")
    for name, encode, decode in _codecs(args.threads):
        blobs = [encode(f) for f in frames]
        for f, b in zip(frames, blobs, strict=True):
            if not np.array_equal(np.asarray(decode(b)), f):
                raise SystemExit(f"{name}: not lossless on these frames")
        dec = statistics.median(_cpu_ms(lambda b=b, d=decode: d(b), args.repeat) for b in blobs)
        enc = statistics.median(_cpu_ms(lambda f=f, e=encode: e(f), 1) for f in frames[:4])
        kb = statistics.mean(len(b) for b in blobs) / 1e3
        print(f"{name:<42} {dec:9.2f} {dec / base:7.1f} {1e3 / dec:12.1f} {enc:9.2f} {kb:9.1f} "
              f"{kb * 2 * per_s / 1e3:15.2f}")


if __name__ == "__main__":
    main()
