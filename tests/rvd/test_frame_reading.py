"""Reading frames fast must not read them differently: the RGB decode gives exactly the array of the former
BGR decode and channel flip, the read-ahead (``Drive.prefetch``, ``Drive.frames``) gives exactly the arrays
of plain reads, in the order asked, and a missing, truncated or corrupt frame raises the same one-line
DataError naming the file, when its turn comes."""

from __future__ import annotations

import io
import shutil
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from rvd import drive as d
from rvd.errors import DataError
from sensors.rig import RigConfig, build_rig

RIG = build_rig(RigConfig(scale=0.125))  # 160 x 120 images
RENDERED = (0, 3, 4, 7, 9, 12)


def _former_png_rgb(data: bytes) -> np.ndarray:
    """What png_rgb did before it decoded straight to RGB."""
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return np.ascontiguousarray(img[..., ::-1])


def _pil_png(array: np.ndarray, mode: str | None = None) -> bytes:
    buf = io.BytesIO()
    (Image.fromarray(array) if mode is None else Image.fromarray(array).convert(mode)).save(buf, format="PNG")
    return buf.getvalue()


def _pngs() -> dict[str, bytes]:
    """PNGs of every colour type a drive could hold: RGB 8 and 16 bit, grey, grey+alpha, RGBA, palette."""
    rng = np.random.default_rng(5)
    rgb = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    bgr16 = rng.integers(0, 65536, (21, 30, 3), dtype=np.uint16)
    bgra = rng.integers(0, 256, (19, 23, 4), dtype=np.uint8)
    return {
        "rgb8": d.png_bytes(rgb),
        "rgb8_level9": d.png_bytes(rgb, compression=9),
        "rgb16": cv2.imencode(".png", bgr16)[1].tobytes(),
        "rgba8": cv2.imencode(".png", bgra)[1].tobytes(),
        "grey8": cv2.imencode(".png", rgb[..., 0])[1].tobytes(),
        "grey_alpha": _pil_png(rgb[..., :2].copy(), "LA"),
        "palette": _pil_png(rgb, "P"),
    }


@pytest.mark.parametrize("kind", sorted(_pngs()))
def test_rgb_decode_gives_exactly_the_former_array(kind: str, monkeypatch: pytest.MonkeyPatch) -> None:
    data = _pngs()[kind]
    want = _former_png_rgb(data)
    got = d.png_rgb(data)
    assert got.dtype == np.uint8 and got.shape == want.shape and got.ndim == 3 and got.shape[2] == 3
    assert got.flags.c_contiguous and got.flags.writeable
    np.testing.assert_array_equal(got, want)
    # An OpenCV without IMREAD_COLOR_RGB (before 4.10) decodes BGR and swaps with cvtColor: the same array.
    monkeypatch.delattr(cv2, "IMREAD_COLOR_RGB", raising=False)
    older = d.png_rgb(data)
    assert older.flags.c_contiguous and older.flags.writeable
    np.testing.assert_array_equal(older, want)


def test_rgb_decode_keeps_the_channel_order_of_the_encoder() -> None:
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200  # red
    rgb[1, 2] = (1, 2, 3)
    out = d.png_rgb(d.png_bytes(rgb))
    np.testing.assert_array_equal(out, rgb)
    assert out[0, 0].tolist() == [200, 0, 0] and out[1, 2].tolist() == [1, 2, 3]


@pytest.mark.parametrize("data", [b"", b"x", b"\x89PNG\r\n\x1a\n", b"\x89PNG\r\n\x1a\n" + b"\0" * 40])
def test_what_is_not_a_png_is_one_line_naming_the_source(data: bytes) -> None:
    with pytest.raises(DataError) as err:
        d.png_rgb(data, source="DRIVE/cameras/camera_a/frames/000001.png")
    assert str(err.value) == "DRIVE/cameras/camera_a/frames/000001.png: not a valid PNG"


def test_a_truncated_png_is_not_decoded_in_part() -> None:
    data = _pngs()["rgb8"]
    for cut in (len(data) // 2, len(data) - 12, len(data) - 1):
        with pytest.raises(DataError, match=r"f\.png: not a valid PNG"):
            d.png_rgb(data[:cut], source="f.png")


# -- the drive's read-ahead ------------------------------------------------------------------------

def _write_drive(path: Path) -> tuple[Path, dict[int, np.ndarray]]:
    rng = np.random.default_rng(11)
    images = {i: rng.integers(0, 256, (120, 160, 3), dtype=np.uint8) for i in RENDERED}
    with d.DriveWriter(path) as w:
        w.write_meta({"seed": 1, "scenario": {"name": "frames"}, "rendering": {"mode": "selected"}})
        w.write_calibration(RIG)
        for cam in ("camera_a", "camera_b"):
            w.write_camera_timestamps(cam, np.arange(14, dtype=np.int64) * 33_333_333)
        for i, img in images.items():
            w.write_frame("camera_a", i, img)
    return path, images


@pytest.fixture(scope="module")
def drive_and_images(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[int, np.ndarray]]:
    return _write_drive(tmp_path_factory.mktemp("frames") / "drive")


def _no_reader_threads_left() -> bool:
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        if not any(t.name.startswith("rvd-frame-read") and t.is_alive() for t in threading.enumerate()):
            return True
        time.sleep(0.01)
    return False


@pytest.mark.parametrize("read_ahead", [0, 1, 2, 5])
def test_frames_read_ahead_gives_the_arrays_of_plain_reads_in_the_order_asked(
        drive_and_images: tuple[Path, dict[int, np.ndarray]], read_ahead: int) -> None:
    path, images = drive_and_images
    drive = d.open_drive(path)
    got = list(drive.frames("camera_a", read_ahead=read_ahead))
    assert [i for i, _ in got] == list(RENDERED)  # default: every rendered frame, in order
    for i, img in got:
        np.testing.assert_array_equal(img, images[i])
        np.testing.assert_array_equal(img, drive.frame("camera_a", i))
    order = [9, 0, 9, 4, 12, 3]  # any order, repeats included
    assert [i for i, _ in drive.frames("camera_a", order, read_ahead=read_ahead)] == order
    for i, img in drive.frames("camera_a", np.array(order), read_ahead=read_ahead):
        np.testing.assert_array_equal(img, images[i])
    assert [i for i, img in drive.iter_frames("camera_a")] == list(RENDERED)
    assert _no_reader_threads_left()


def test_prefetch_hands_over_the_same_arrays_and_tolerates_another_order(
        drive_and_images: tuple[Path, dict[int, np.ndarray]]) -> None:
    path, images = drive_and_images
    drive = d.open_drive(path)
    drive.prefetch("camera_a", RENDERED)
    for i in RENDERED:
        np.testing.assert_array_equal(drive.frame("camera_a", i), images[i])
    assert _no_reader_threads_left()  # a drained plan lets its threads go
    # Out of the planned order: a frame skipped is dropped, one not planned is read plainly, the rest still fit.
    drive.prefetch("camera_a", [0, 3, 4, 7, 9], depth=2)
    np.testing.assert_array_equal(drive.frame("camera_a", 3), images[3])  # 0 dropped
    np.testing.assert_array_equal(drive.frame("camera_a", 0), images[0])  # plain read
    np.testing.assert_array_equal(drive.frame("camera_a", 12), images[12])  # not planned
    for i in (4, 7, 9):
        np.testing.assert_array_equal(drive.frame("camera_a", i), images[i])
    drive.prefetch("camera_a", RENDERED)
    drive.frame("camera_a", 0)
    drive.cancel_prefetch()
    np.testing.assert_array_equal(drive.frame("camera_a", 3), images[3])
    drive.prefetch("camera_a", RENDERED, depth=0)  # nothing read ahead
    np.testing.assert_array_equal(drive.frame("camera_a", 7), images[7])
    with pytest.raises(DataError, match="no camera named 'camera_x'"):
        drive.prefetch("camera_x", [0])
    assert _no_reader_threads_left()


def test_closing_frames_early_leaves_no_threads(drive_and_images: tuple[Path, dict[int, np.ndarray]]) -> None:
    drive = d.open_drive(drive_and_images[0])
    it = drive.frames("camera_a", read_ahead=4)
    next(it)
    it.close()
    assert _no_reader_threads_left()


def _errors(drive: d.Drive, i: int, how: str) -> str:
    """The message of reading frame ``i`` one way (plain, prefetch, frames), the frames before it read first;
    checks that the error comes at frame ``i``'s turn, after the frames before it were handed over."""
    before = [j for j in RENDERED if j < i]
    after = [j for j in RENDERED if j > i]
    seen: list[int] = []
    with pytest.raises(DataError) as err:
        if how == "frames":
            for j, _ in drive.frames("camera_a", [*before, i, *after], read_ahead=3):
                seen.append(j)
        else:
            if how == "prefetch":
                drive.prefetch("camera_a", RENDERED)
            for j in [*before, i]:
                drive.frame("camera_a", j)
                seen.append(j)
    assert seen == before
    message = str(err.value)
    assert "\n" not in message
    return message


def _damaged_copy(src: Path, dst: Path, i: int, damage: str) -> Path:
    path = Path(shutil.copytree(src, dst))
    f = path / d.frame_path("camera_a", i)
    data = bytearray(f.read_bytes())
    if damage == "flip":
        data[len(data) // 2] ^= 0x04  # same size: only the hash tells
        f.write_bytes(bytes(data))
    return path


@pytest.mark.parametrize("damage", ["flip", "truncate", "delete"])
def test_a_bad_frame_read_ahead_raises_the_plain_reads_one_line_error(
        tmp_path: Path, drive_and_images: tuple[Path, dict[int, np.ndarray]], damage: str) -> None:
    src, _ = drive_and_images
    path = _damaged_copy(src, tmp_path / "bad", 7, damage)
    drive = d.open_drive(path)  # sizes are checked on open; damage it after, as a disk going bad would
    f = path / d.frame_path("camera_a", 7)
    if damage == "truncate":
        f.write_bytes(f.read_bytes()[:-100])
    elif damage == "delete":
        f.unlink()
    messages = {how: _errors(drive, 7, how) for how in ("plain", "prefetch", "frames")}
    assert len(set(messages.values())) == 1, messages
    message = messages["plain"]
    assert message.startswith(str(f) + ": ")
    want = {"flip": "sha256 does not match the manifest (corrupt)", "truncate": "(truncated?)",
            "delete": "missing (listed in the manifest)"}[damage]
    assert want in message
    # The good frames still read, the same way on every path.
    for i in (4, 9):
        np.testing.assert_array_equal(drive.frame("camera_a", i), drive_and_images[1][i])
    drive.cancel_prefetch()  # frame 12 is still planned: the read-ahead lives until drained or cancelled
    assert _no_reader_threads_left()


def test_a_frame_without_an_image_raises_the_same_error_read_ahead(
        drive_and_images: tuple[Path, dict[int, np.ndarray]]) -> None:
    drive = d.open_drive(drive_and_images[0])
    with pytest.raises(DataError) as plain:
        drive.frame("camera_a", 5)
    drive.prefetch("camera_a", [4, 5, 7])
    drive.frame("camera_a", 4)
    with pytest.raises(DataError) as ahead:
        drive.frame("camera_a", 5)
    np.testing.assert_array_equal(drive.frame("camera_a", 7), drive_and_images[1][7])
    with pytest.raises(DataError) as listed:
        list(drive.frames("camera_a", [4, 5]))
    assert str(plain.value) == str(ahead.value) == str(listed.value)
    assert "camera camera_a has no image for frame 5 (rendering: selected)" in str(plain.value)


def test_a_read_ahead_inherited_by_a_forked_child_reads_plainly(
        drive_and_images: tuple[Path, dict[int, np.ndarray]], monkeypatch: pytest.MonkeyPatch) -> None:
    # A forked child has none of the parent's threads; waiting on their futures would hang it.
    path, images = drive_and_images
    drive = d.open_drive(path)
    drive.prefetch("camera_a", RENDERED)
    it = drive.frames("camera_a", read_ahead=2)
    first = next(it)  # its read-ahead started in the parent
    parent = d.os.getpid()
    monkeypatch.setattr(d.os, "getpid", lambda: parent + 1)
    for i in RENDERED:
        np.testing.assert_array_equal(drive.frame("camera_a", i), images[i])
    rest = list(it)
    assert [i for i, _ in [first, *rest]] == list(RENDERED)
    for i, img in rest:
        np.testing.assert_array_equal(img, images[i])
    monkeypatch.undo()
    drive.cancel_prefetch()
    assert _no_reader_threads_left()
