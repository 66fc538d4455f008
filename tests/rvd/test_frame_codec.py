"""The drive's frame files (rvd.frame_codec): lossless, deterministic, readable by numpy and zstandard as
docs/drive-format.md says, and every file that is not a frame of the camera's size refused in one line."""

from __future__ import annotations

import io

import numpy as np
import pytest
import zstandard

from rvd import drive as d
from rvd.errors import DataError
from rvd.frame_codec import FRAME_SUFFIX, frame_bytes, frame_rgb

SHAPES = [(1, 1, 3), (37, 53, 3), (120, 160, 3), (480, 640, 3)]


def _image(shape: tuple[int, ...], seed: int = 3) -> np.ndarray:
    """A frame with flat areas, gradients and noise, as a render has."""
    rng = np.random.default_rng(seed)
    h, w = shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack([xx * 255 // max(w, 1), yy * 255 // max(h, 1), np.full_like(xx, 90)], -1).astype(np.uint8)
    img[: h // 2, : w // 3] = rng.integers(0, 256, img[: h // 2, : w // 3].shape, dtype=np.uint8)
    return img


@pytest.mark.parametrize("shape", SHAPES)
def test_round_trip_is_exact_and_the_file_is_zstandard_of_the_npy(shape: tuple[int, ...]) -> None:
    img = _image(shape)
    data = frame_bytes(img)
    back = frame_rgb(data, shape=shape[:2])
    np.testing.assert_array_equal(back, img)
    assert back.dtype == np.uint8 and back.flags.c_contiguous and back.flags.writeable
    # What the docs promise a user: zstd -d gives a .npy that numpy.load reads, the same bytes numpy writes.
    raw = zstandard.ZstdDecompressor().decompress(data)
    want = io.BytesIO()
    np.lib.format.write_array(want, img, allow_pickle=False)
    assert raw == want.getvalue()
    np.testing.assert_array_equal(np.load(io.BytesIO(raw)), img)


def test_the_same_pixels_give_the_same_bytes_and_other_pixels_other_bytes() -> None:
    img = _image((120, 160, 3))
    assert frame_bytes(img) == frame_bytes(img.copy())
    assert frame_bytes(np.asfortranarray(img)) == frame_bytes(img)  # the order in memory does not matter
    other = img.copy()
    other[60, 80, 1] ^= 1
    assert frame_bytes(other) != frame_bytes(img)
    np.testing.assert_array_equal(frame_rgb(frame_bytes(other)), other)


def test_a_rendered_like_frame_compresses() -> None:
    img = _image((480, 640, 3))
    img[:, :, :] = img[:, :1, :]  # rows of one colour: a sky, a road
    assert len(frame_bytes(img)) < img.nbytes / 20


def _npy_zst(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, array, allow_pickle=False)
    return zstandard.ZstdCompressor(level=1).compress(buf.getvalue())


def _edited_header(old: bytes, new: bytes) -> bytes:
    """A (12, 16, 3) frame whose .npy header has ``old`` replaced by ``new`` (the same length)."""
    raw = zstandard.ZstdDecompressor().decompress(frame_bytes(_image((12, 16, 3))))
    assert old in raw and len(old) == len(new)
    return zstandard.ZstdCompressor(level=1).compress(raw.replace(old, new, 1))


def _refusals() -> dict[str, tuple[bytes, str]]:
    good = frame_bytes(_image((12, 16, 3)))
    return {
        "empty": (b"", "no .npy header"),
        "not zstandard": (b"\x89PNG\r\n\x1a\n" + b"\0" * 40, "Zstandard"),
        "truncated in the pixels": (good[: len(good) // 2], "truncated"),
        "last byte cut": (good[:-1], "truncated"),
        "bytes after": (good + b"\0\0\0\0", "Zstandard"),
        "not an npy": (zstandard.ZstdCompressor().compress(b"hello world, not an array"), "no .npy header"),
        "uint16": (_npy_zst(np.zeros((12, 16, 3), np.uint16)), "C-ordered |u1"),
        "fortran order": (_npy_zst(np.asfortranarray(np.zeros((12, 16, 3), np.uint8))), "C-ordered |u1"),
        "grey": (_npy_zst(np.zeros((12, 16), np.uint8)), "expected (H, W, 3)"),
        "rgba": (_npy_zst(np.zeros((12, 16, 4), np.uint8)), "expected (H, W, 3)"),
        "another size": (frame_bytes(np.zeros((16, 12, 3), np.uint8)), "16x12 pixels, the camera's images are 12x16"),
        "no shape field": (_edited_header(b"'shape'", b"'shope'"), "unreadable .npy header"),
        "a shape not of numbers": (_edited_header(b"(12, 16, 3)", b"(12, 1x, 3)"), "unreadable .npy header"),
        "a header changed beside its shape": (_edited_header(b"False", b"Fals3"), "C-ordered |u1"),
    }


@pytest.mark.parametrize("case", sorted(_refusals()))
def test_what_is_not_a_frame_of_the_camera_is_one_line_naming_the_file(case: str) -> None:
    data, why = _refusals()[case]
    with pytest.raises(DataError) as err:
        frame_rgb(data, source="DRIVE/cameras/camera_a/frames/000001" + FRAME_SUFFIX, shape=(12, 16))
    message = str(err.value)
    assert message.startswith("DRIVE/cameras/camera_a/frames/000001.npy.zst: not a valid frame file (")
    assert why in message and "\n" not in message


def test_frames_decode_on_many_threads_without_the_ast_module(monkeypatch) -> None:
    """The header is read without ``ast.literal_eval``, which CPython 3.11 does not make safe on several threads
    at once (python/cpython#106905: a SystemError in CI when a drive's read-ahead threads decoded side by
    side): with it broken, eight threads still decode every frame exactly."""
    import ast
    from concurrent.futures import ThreadPoolExecutor

    def refuse(*_args, **_kwargs):
        raise AssertionError("the frame codec called ast.literal_eval")

    monkeypatch.setattr(ast, "literal_eval", refuse)
    frames = [_image((37, 53, 3), seed=k) for k in range(64)]
    files = [frame_bytes(f) for f in frames]
    with ThreadPoolExecutor(8) as pool:
        decoded = list(pool.map(lambda b: frame_rgb(b, shape=(37, 53)), files))
    for got, want in zip(decoded, frames, strict=True):
        np.testing.assert_array_equal(got, want)


def test_the_encoder_refuses_what_is_not_rgb8() -> None:
    for bad in (np.zeros((4, 4), np.uint8), np.zeros((4, 4, 3), np.float32), np.zeros((4, 4, 4), np.uint8)):
        with pytest.raises(ValueError, match="expected \\(H, W, 3\\) uint8"):
            frame_bytes(bad)
    with pytest.raises(ValueError, match="Zstandard level in \\[1, 22\\]"):
        frame_bytes(np.zeros((4, 4, 3), np.uint8), level=0)


def test_a_drive_stores_frame_files_and_gives_pngs_where_asked(tmp_path) -> None:
    from sensors.rig import RigConfig, build_rig

    rig = build_rig(RigConfig(scale=0.125))
    size = rig.camera_a.image_size
    img = _image((size.height_px, size.width_px, 3))
    with d.DriveWriter(tmp_path / "drive") as w:
        w.write_meta({"seed": 1, "scenario": {"name": "t"}, "rendering": {"mode": "selected"}})
        w.write_calibration(rig)
        for cam in (rig.camera_a.name, rig.camera_b.name):
            w.write_camera_timestamps(cam, np.arange(3, dtype=np.int64))
        w.write_frame(rig.camera_a.name, 1, img)
    drive = d.open_drive(tmp_path / "drive")
    f = tmp_path / "drive" / d.frame_path(rig.camera_a.name, 1)
    assert f.name == "000001.npy.zst" and f.read_bytes() == frame_bytes(img)
    np.testing.assert_array_equal(drive.frame(rig.camera_a.name, 1), img)
    np.testing.assert_array_equal(d.png_rgb(drive.frame_png(rig.camera_a.name, 1)), img)
    assert drive.meta["version"] == d.DRIVE_VERSION == 4
