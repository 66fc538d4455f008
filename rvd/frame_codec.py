"""The drive's frame files: an (H, W, 3) uint8 RGB frame as a Zstandard-compressed ``.npy`` (docs/drive-format.md).

A frame file (``cameras/<name>/frames/<i:06d>.npy.zst``, drive format version 4) is one Zstandard frame
(level :data:`FRAME_ZSTD_LEVEL`, content size in its header, no checksum: the manifest's sha256 covers
the file) whose content is a NumPy ``.npy`` file (format 1.0, ``|u1``, C order, shape (H, W, 3), RGB).
Any tool reads it: ``zstd -d 000000.npy.zst`` then ``numpy.load``, or in Python
``numpy.load(io.BytesIO(zstandard.ZstdDecompressor().decompress(data)))``.

Why not PNG (drive versions 1-3): labelling decodes every frame it keeps, and PNG's inflate cost about
24 ms of labelling's 36 ms a frame at 1280 x 960 whatever the library (OpenCV, libspng, Pillow);
Zstandard level 1 of the raw pixels decodes in about 3 ms and encodes in about 5 ms (against 111 ms for
PNG at zlib level 1), for about 13 % more bytes. The figures and the other codecs measured are in
docs/labelling.md ("The frame codec"; ``benchmarks/bench_frame_codecs.py``). PNG stays where people look
at frames: exports (:func:`rvd.drive.png_bytes`), ``rvd show``, the renderer's files.

Both directions are byte-exact and deterministic: the same pixels give the same file (single-threaded
Zstandard at a fixed level, a fixed ``.npy`` header), and decoding gives the pixels back exactly. The
codec releases the GIL while it works, so the drive's read-ahead threads decode in parallel.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from rvd.errors import DataError

#: The suffix of a frame file.
FRAME_SUFFIX = ".npy.zst"
#: The shape field of a .npy header: ``'shape': (H, W, C)``.
_SHAPE_FIELD = re.compile(rb"'shape': \(([^()]*)\)")
#: Zstandard level of the frame files: 1 is the fastest of the levels that compress well (docs/labelling.md).
FRAME_ZSTD_LEVEL = 1
#: The .npy magic and version this module writes (format 1.0).
_NPY_MAGIC = b"\x93NUMPY\x01\x00"
#: The first bytes of a Zstandard frame.
_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"


def _npy_header(shape: tuple[int, ...]) -> bytes:
    """The .npy 1.0 header of a C-ordered uint8 array of ``shape``, as :func:`numpy.lib.format.write_array`
    writes it (padded so that the data start on a 64-byte boundary)."""
    text = f"{{'descr': '|u1', 'fortran_order': False, 'shape': {tuple(int(n) for n in shape)!r}, }}"
    pad = 64 - (len(_NPY_MAGIC) + 2 + len(text) + 1) % 64
    text = text + " " * (pad % 64) + "\n"
    return _NPY_MAGIC + len(text).to_bytes(2, "little") + text.encode("latin1")


def frame_bytes(rgb: np.ndarray, level: int = FRAME_ZSTD_LEVEL) -> bytes:
    """The frame file of an (H, W, 3) uint8 RGB image: Zstandard(level) of its ``.npy``.

    ``level`` is a Zstandard level (1-22; every level is lossless). ValueError for another array.
    """
    import zstandard

    img = np.asarray(rgb)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"rgb: expected (H, W, 3) uint8, got {img.shape} {img.dtype}")
    if not 1 <= int(level) <= 22:
        raise ValueError(f"level: must be a Zstandard level in [1, 22], got {level}")
    img = np.ascontiguousarray(img)
    header = _npy_header(img.shape)
    cobj = zstandard.ZstdCompressor(level=int(level), write_checksum=False,
                                    write_content_size=True).compressobj(size=len(header) + img.nbytes)
    return cobj.compress(header) + cobj.compress(memoryview(img).cast("B")) + cobj.flush()


def frame_rgb(data: bytes | bytearray | memoryview, *, source: str | Path = "<frame>",
              shape: tuple[int, int] | None = None) -> np.ndarray:
    """The (H, W, 3) uint8 RGB image of a frame file (the inverse of :func:`frame_bytes`): a fresh,
    writeable, C-contiguous array, decompressed straight into it (no copy).

    ``shape`` (H, W), when given, is the size the image must have (the camera's). A DataError naming
    ``source`` when the bytes are not a frame file: not Zstandard, truncated, not a ``.npy`` of
    uint8 (H, W, 3) in C order, another size than ``shape``, or anything after the pixels.
    """
    import zstandard

    def bad(why: str) -> DataError:
        return DataError(f"{source}: not a valid frame file ({why})")

    try:
        reader = zstandard.ZstdDecompressor().stream_reader(bytes(data) if isinstance(data, bytearray) else data,
                                                             read_across_frames=False)
        with reader:
            head = reader.read(10)
            if len(head) < 10 and bytes(data[:4]) == _ZSTD_MAGIC:
                raise bad("truncated: no .npy header")
            if len(head) < 10 or head[:6] != _NPY_MAGIC[:6]:
                raise bad("no .npy header")
            if head[6:8] != _NPY_MAGIC[6:8]:
                raise bad(f".npy version {head[6]}.{head[7]}, expected 1.0")
            n = int.from_bytes(head[8:10], "little")
            text = reader.read(n)
            if len(text) != n:
                raise bad("truncated .npy header")
            h, w, c = _header_shape(text, bad)
            if head + text != _npy_header((h, w, c)):
                raise bad("expected a C-ordered |u1 array")
            if shape is not None and (h, w) != tuple(shape):
                raise bad(f"{h}x{w} pixels, the camera's images are {shape[0]}x{shape[1]}")
            img = np.empty((h, w, c), dtype=np.uint8)
            view, got = memoryview(img).cast("B"), 0
            while got < img.nbytes:
                k = reader.readinto(view[got:])
                if k == 0:
                    raise bad(f"truncated: {got} of {img.nbytes} pixel bytes")
                got += k
            if reader.read(1):
                raise bad("bytes after the pixels")
    except zstandard.ZstdError as e:
        raise bad(f"Zstandard: {e}") from None
    return img


def _header_shape(text: bytes, bad) -> tuple[int, int, int]:
    """The (H, W, 3) shape a .npy header names; ``bad(why)`` is the error to raise otherwise.

    Read by pattern, not by ``ast.literal_eval``: CPython 3.11's AST constructor is not safe on several
    threads at once (python/cpython#106905: "SystemError: AST constructor recursion depth mismatch", seen
    in CI when a drive's read-ahead threads decoded frames side by side). The caller checks the whole header
    against the one this shape gives, byte for byte, so nothing the pattern lets through goes unchecked."""
    found = _SHAPE_FIELD.search(text)
    try:
        shape = tuple(int(n) for n in found.group(1).split(b",") if n.strip()) if found else None
    except ValueError:
        shape = None
    if shape is None:
        raise bad("unreadable .npy header")
    if len(shape) != 3 or shape[2] != 3 or min(shape) <= 0:
        raise bad(f"shape {shape}, expected (H, W, 3)")
    return shape  # type: ignore[return-value]
