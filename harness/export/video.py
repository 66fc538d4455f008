"""``rvd show``: a drive as a video a person can open anywhere, or one frame as a PNG (docs/export.md).

Each picture is camera A and camera B side by side (B scaled to A's height), with

* the boxes of every overlay kind the drive (and a dataset, a run) has (:mod:`harness.export.overlays`), each
  in its colour (:mod:`harness.export.drawing`): on A all of them, on B the truth and the detector's boxes;
* the radar targets of the scan nearest in time, projected into A as labelling projects them (paper eq. 5,
  at ``target_height_m`` above the ground: :func:`rvd.labelling.radar_channels.project_targets`) and coloured
  by their ego-motion compensated range rate (:func:`rvd.labelling.radar_channels.compensate_range_rate`,
  the estimate nearest in time), with the colour scale;
* the time stamp (seconds from the start of the drive, the camera's clock) and the frame index.

Pictures come at the cameras' rate for a drive that rendered every frame (``meta.rendering.mode`` "all"),
and at the rendered frames' mean rate (rendered frames / duration) for one that rendered only the selected
frames; every rendered frame of A in the chosen time range is one picture. Videos are MPEG-4 Part 2 in an
``.mp4`` (OpenCV's ``mp4v``, the encoder its wheels carry: VLC, QuickTime, Windows and ffmpeg play it) or an
animated GIF (``.gif``, every browser and Markdown viewer; short clips, the frames are held until written);
frames are read ahead on threads and written as they are drawn, so a video's memory does not grow with
its length. Every file is written atomically (a temporary name, then renamed).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from harness.export.drawing import (
    COLOURS,
    draw_boxes,
    draw_legend,
    draw_radar,
    draw_range_rate_scale,
    draw_text,
    line_thickness,
)
from harness.export.overlays import TITLES, Overlays
from rvd.atomic import atomic_path, write_bytes_atomic
from rvd.drive import Drive, png_bytes
from rvd.errors import DataError, OutputError, UserError
from rvd.frame_selection import nearest_index
from rvd.labelling.radar_channels import compensate_range_rate, project_targets
from rvd.progress import progress as progress_bar

#: Formats ``rvd show`` writes, by suffix.
VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".gif")
#: The most pictures a GIF may hold (they are kept in memory until it is written).
GIF_MAX_FRAMES = 600
#: Height above the ground (m) a radar target is drawn at: labelling's default (docs/labelling.md).
RADAR_TARGET_HEIGHT_M = 0.5
#: The order boxes are drawn in on A (the truth last, on top).
DRAW_ORDER: tuple[str, ...] = ("detections", "labels", "model", "truth")


@dataclass(frozen=True)
class RadarView:
    """Every radar target of a drive projected into camera A once: ``scan_t_ns`` (S,), ``scan_index`` (M,),
    ``uv_px`` (M, 2) A's full-image pixels (NaN behind the camera), ``range_rate_mps`` (M,) ego-motion
    compensated where the drive has the estimates (else as the radar reported them: ``compensated`` False)."""

    scan_t_ns: np.ndarray
    scan_index: np.ndarray
    uv_px: np.ndarray
    range_rate_mps: np.ndarray
    compensated: bool

    def nearest(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """(uv (n, 2), range rate (n,)) of the scan nearest in time to ``t_ns``."""
        if self.scan_t_ns.size == 0:
            return np.zeros((0, 2)), np.zeros(0)
        s = int(nearest_index(self.scan_t_ns, np.array([t_ns], dtype=np.int64))[0])
        lo, hi = np.searchsorted(self.scan_index, [s, s + 1])
        return self.uv_px[lo:hi], self.range_rate_mps[lo:hi]


def radar_view(drive: Drive, target_height_m: float = RADAR_TARGET_HEIGHT_M) -> RadarView | None:
    """The drive's :class:`RadarView`, or None when it has no radar scans."""
    if not drive.has("radar/scans.npz"):
        return None
    scans = drive.radar_scans()
    rig = drive.rig
    uv, _ = project_targets(rig, scans.range_m, scans.azimuth_rad, target_height_m)
    rr = scans.range_rate_mps.astype(np.float64)
    compensated = drive.has("egomotion.npz") and drive.egomotion().t_ns.size > 0
    if compensated and scans.n_targets:
        ego = drive.egomotion()
        rr = compensate_range_rate(rig, scans.azimuth_rad, scans.range_rate_mps, scans.t_ns[scans.scan_index],
                                   ego.t_ns, ego.velocity_mps, ego.yaw_rate_rad_s)
    return RadarView(scans.t_ns, scans.scan_index, uv, rr, compensated)


def playback_fps(drive: Drive) -> float:
    """Pictures per second: camera A's rate when every frame was rendered, else the rendered frames' mean rate
    over the drive (rendered frames / duration)."""
    meta = drive.meta
    a = drive.rig.camera_a.name
    if meta.get("rendering", {}).get("mode", "all") == "all":
        rate = meta.get("sensors", {}).get("cameras", {}).get(a, {}).get("rate_hz")
        if rate:
            return float(rate)
    n = drive.rendered_frames(a).size
    duration_s = float(meta.get("duration_ns", 0)) / 1e9
    if duration_s <= 0:
        t = drive.camera_timestamps_ns(a)
        duration_s = max(float(t[-1] - t[0]) / 1e9, 1e-3) if t.size > 1 else 1.0
    return max(n / duration_s, 0.1)


def frames_in_range(drive: Drive, t_from_ns: int | None = None, t_to_ns: int | None = None) -> np.ndarray:
    """(K,) int64: camera A's rendered frames whose time lies in ``[t_from_ns, t_to_ns]`` (None: open)."""
    a = drive.rig.camera_a.name
    frames = drive.rendered_frames(a)
    t = drive.camera_timestamps_ns(a)[frames]
    keep = np.ones(frames.shape, dtype=bool)
    if t_from_ns is not None:
        keep &= t >= t_from_ns
    if t_to_ns is not None:
        keep &= t <= t_to_ns
    return frames[keep]


class FrameComposer:
    """Draws the pictures of one drive (the module docstring): ``compose(i, rgb_a, rgb_b)``."""

    def __init__(self, drive: Drive, overlays: Overlays, radar: RadarView | None, *, max_width_px: int | None = None
                 ) -> None:
        self.drive = drive
        self.overlays = overlays
        self.radar = radar
        rig = drive.rig
        self.a, self.b = rig.camera_a.name, rig.camera_b.name
        self.has_b = self.b in drive.camera_names
        wa, ha = rig.camera_a.image_size.width_px, rig.camera_a.image_size.height_px
        wb, hb = rig.camera_b.image_size.width_px, rig.camera_b.image_size.height_px
        self.b_scale = ha / hb
        self.b_width = round(wb * self.b_scale) if self.has_b else 0
        self.t_a = drive.camera_timestamps_ns(self.a)
        self._period_ns = float(np.median(np.diff(self.t_a))) if self.t_a.size > 1 else np.inf
        if self.has_b:
            rendered_b = drive.rendered_frames(self.b)
            self._b_frames = rendered_b
            self._b_times = drive.camera_timestamps_ns(self.b)[rendered_b]
        width = wa + self.b_width
        self.out_scale = 1.0 if max_width_px is None or width <= max_width_px else max_width_px / width
        w, h = round(width * self.out_scale), round(ha * self.out_scale)
        self.size = (w + w % 2, h + h % 2)  # (width, height), even for the video encoders
        self.thickness = line_thickness(wa)
        self.text_scale = 0.5 * max(wa / 640, 0.6)

    def b_frame(self, i: int) -> int:
        """B's rendered frame nearest in time to A's frame ``i`` (within half a frame period), or -1."""
        if not self.has_b or self._b_frames.size == 0:
            return -1
        k = int(nearest_index(self._b_times, np.array([self.t_a[i]], dtype=np.int64))[0])
        return int(self._b_frames[k]) if abs(int(self._b_times[k]) - int(self.t_a[i])) <= self._period_ns / 2 else -1

    def _panel_a(self, i: int, rgb: np.ndarray) -> np.ndarray:
        img = np.array(rgb, dtype=np.uint8, copy=True)
        if self.radar is not None:
            uv, rr = self.radar.nearest(int(self.t_a[i]))
            draw_radar(img, uv, rr, radius_px=max(2, self.thickness + 1))
        for kind in DRAW_ORDER:
            found = self.overlays.boxes(kind, self.a, i)
            if found is not None and len(found):
                draw_boxes(img, found.boxes_xyxy_px, COLOURS[kind], self.thickness)
        s = self.text_scale
        h, w = img.shape[:2]
        draw_text(img, f"t {self.t_a[i] / 1e9:8.3f} s   frame {i}   camera A", (8, round(22 * s / 0.5)), scale=s)
        legend = [(TITLES[k], COLOURS[k]) for k in DRAW_ORDER if k in self.overlays.kinds(self.a)]
        draw_legend(img, legend, (8, h - 10), scale=0.9 * s)
        if self.radar is not None:
            draw_range_rate_scale(img, (w - 150, h - 60), width_px=130, scale=0.8 * s)
        return img

    def _panel_b(self, j: int, rgb: np.ndarray | None) -> np.ndarray:
        ha = self.drive.rig.camera_a.image_size.height_px
        if rgb is None:
            img = np.zeros((ha, self.b_width, 3), np.uint8)
            draw_text(img, "camera B: no image at this time", (8, 30), scale=self.text_scale)
            return img
        img = rgb if self.b_scale == 1.0 else cv2.resize(rgb, (self.b_width, ha), interpolation=cv2.INTER_AREA)
        img = np.array(img, dtype=np.uint8, copy=True)
        for kind in ("detections", "truth"):
            found = self.overlays.boxes(kind, self.b, j)
            if found is not None and len(found):
                draw_boxes(img, found.boxes_xyxy_px * self.b_scale, COLOURS[kind], self.thickness)
        draw_text(img, f"camera B   frame {j}", (8, round(22 * self.text_scale / 0.5)), scale=self.text_scale)
        return img

    def compose(self, i: int, rgb_a: np.ndarray, j: int = -1, rgb_b: np.ndarray | None = None) -> np.ndarray:
        """The picture (H, W, 3) uint8 RGB of A's frame ``i`` (image ``rgb_a``) beside B's frame ``j``."""
        panels = [self._panel_a(i, rgb_a)]
        if self.has_b:
            panels.append(self._panel_b(j, rgb_b))
        canvas = np.concatenate(panels, axis=1)
        if self.out_scale != 1.0:
            canvas = cv2.resize(canvas, (round(canvas.shape[1] * self.out_scale),
                                         round(canvas.shape[0] * self.out_scale)), interpolation=cv2.INTER_AREA)
        w, h = self.size
        if canvas.shape[:2] != (h, w):
            canvas = np.pad(canvas, ((0, h - canvas.shape[0]), (0, w - canvas.shape[1]), (0, 0)))
        return canvas

    def pictures(self, frames: np.ndarray) -> Iterator[tuple[int, np.ndarray]]:
        """(A's frame index, picture) for each of A's ``frames`` in order, the images read ahead on threads."""
        pairs = [(int(i), self.b_frame(int(i))) for i in frames]
        b_wanted = [j for _, j in pairs if j >= 0]
        if b_wanted:
            self.drive.prefetch(self.b, b_wanted)
        try:
            for (i, j), (_, rgb_a) in zip(pairs, self.drive.frames(self.a, [i for i, _ in pairs]), strict=True):
                rgb_b = self.drive.frame(self.b, j) if j >= 0 else None
                yield i, self.compose(i, rgb_a, j, rgb_b)
        finally:
            self.drive.cancel_prefetch()


@dataclass(frozen=True)
class VideoInfo:
    """What :func:`write_video` wrote: ``path``, ``n_frames`` pictures of ``width`` x ``height`` px at ``fps``."""

    path: Path
    n_frames: int
    fps: float
    width: int
    height: int


def composer(drive: Drive, overlays: Overlays | None = None, *, max_width_px: int | None = None) -> FrameComposer:
    """The :class:`FrameComposer` of ``drive`` (its own overlays when none are given)."""
    return FrameComposer(drive, overlays or Overlays(drive), radar_view(drive), max_width_px=max_width_px)


def write_frame_png(drive: Drive, frame: int, out: str | Path, overlays: Overlays | None = None, *,
                    max_width_px: int | None = None) -> Path:
    """One picture, of A's frame ``frame``, as a lossless PNG at ``out`` (atomically), at most ``max_width_px``
    wide."""
    a = drive.rig.camera_a.name
    rendered = drive.rendered_frames(a)
    if int(frame) not in set(rendered.tolist()):
        shown = ", ".join(str(int(i)) for i in rendered[:12]) + (", ..." if rendered.size > 12 else "")
        raise UserError(f"--frame: camera A has no image for frame {frame} (rendered frames: {shown or 'none'})")
    comp = composer(drive, overlays, max_width_px=max_width_px)
    i = int(frame)
    j = comp.b_frame(i)
    picture = comp.compose(i, drive.frame(a, i), j, drive.frame(comp.b, j) if j >= 0 else None)
    return write_bytes_atomic(out, png_bytes(picture))


def _check_suffix(out: Path) -> str:
    suffix = out.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise UserError(f"--out: {out}: a video must end in {' or '.join(VIDEO_SUFFIXES)} (one frame: --frame N "
                        "with a .png)")
    return suffix


def write_video(drive: Drive, out: str | Path, overlays: Overlays | None = None, *, t_from_ns: int | None = None,
                t_to_ns: int | None = None, fps: float | None = None, max_width_px: int | None = None,
                progress: bool = False) -> VideoInfo:
    """The drive's pictures of A's rendered frames in ``[t_from_ns, t_to_ns]`` as a video at ``out`` (``.mp4``
    or ``.gif``, by its suffix), at ``fps`` (default :func:`playback_fps`), at most ``max_width_px`` wide;
    ``progress``: a bar (a line every 30 s in a log, :mod:`rvd.progress`) over the pictures drawn."""
    out = Path(out)
    suffix = _check_suffix(out)
    frames = frames_in_range(drive, t_from_ns, t_to_ns)
    if frames.size == 0:
        raise UserError(f"--from/--to: no rendered frame of camera A in that time range ({drive.path})")
    if suffix == ".gif" and frames.size > GIF_MAX_FRAMES:
        raise UserError(f"--out: a GIF holds at most {GIF_MAX_FRAMES} pictures, the range has {frames.size}: "
                        "choose a shorter range (--from/--to) or an .mp4")
    comp = composer(drive, overlays, max_width_px=max_width_px)
    rate = float(fps) if fps is not None else playback_fps(drive)
    width, height = comp.size
    with atomic_path(out) as tmp, progress_bar(total=int(frames.size), desc=f"show {drive.path.name}",
                                               unit="picture", enabled=progress) as bar:
        n = (_write_gif if suffix == ".gif" else _write_mp4)(comp, frames, tmp, rate, bar)
    return VideoInfo(out, n, rate, width, height)


def _write_mp4(comp: FrameComposer, frames: np.ndarray, tmp: Path, fps: float, bar: Any) -> int:
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, comp.size)
    if not writer.isOpened():
        raise OutputError(tmp, "cannot be written: OpenCV could not open an mp4v video there")
    n = 0
    try:
        for _, picture in comp.pictures(frames):
            writer.write(np.ascontiguousarray(picture[..., ::-1]))
            n += 1
            bar.update(1)
    finally:
        writer.release()
    if not tmp.is_file() or tmp.stat().st_size == 0:
        raise OutputError(tmp, "cannot be written: the video encoder wrote nothing")
    return n


def _write_gif(comp: FrameComposer, frames: np.ndarray, tmp: Path, fps: float, bar: Any) -> int:
    animation = cv2.Animation()
    pictures = []
    for _, p in comp.pictures(frames):
        pictures.append(np.ascontiguousarray(p[..., ::-1]))
        bar.update(1)
    animation.frames = pictures
    animation.durations = [max(20, round(1000 / fps))] * len(pictures)
    animation.loop_count = 0
    try:
        ok = cv2.imwriteanimation(str(tmp), animation)
    except cv2.error as exc:
        raise OutputError(tmp, f"cannot be written: {exc.err}") from None
    if not ok:
        raise OutputError(tmp, "cannot be written: OpenCV could not write a GIF there")
    return len(pictures)


def write_preview(drive: Drive, out: str | Path, *, seconds: float = 5.0, overlays: Overlays | None = None,
                  max_width_px: int = 960) -> VideoInfo:
    """The drive's first ``seconds`` as a small animated GIF (the report's preview): :func:`write_video`, from
    the first rendered frame on, at most ``max_width_px`` wide."""
    a = drive.rig.camera_a.name
    rendered = drive.rendered_frames(a)
    if rendered.size == 0:
        raise DataError(f"{drive.path}: camera A has no rendered frame to preview")
    t0 = int(drive.camera_timestamps_ns(a)[rendered[0]])
    return write_video(drive, out, overlays, t_from_ns=t0, t_to_ns=t0 + round(seconds * 1e9),
                       max_width_px=max_width_px)
